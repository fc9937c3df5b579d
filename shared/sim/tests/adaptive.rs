//! The adaptive rig offline (issues 17 and 28), with the supervisor's own identification,
//! shaping and scheduling code (`experiment::run_adaptive`): the bare beam's move, a payload
//! put on (the rig told only that it changed), the first move with it — shaped for the whole
//! payload band, which the bank of payload models identifies it from — and the move after,
//! shaped for what was identified. Every move's end is held by PD with torque feedback.

use flexdamp_model::config::RigConfig;
use flexdamp_sim::experiment::run_adaptive;

/// Issue 28's offline acceptance, at the payloads of its table and between them, one seed (the
/// seeds 1–6 are in docs/benchmarks.md): the first move with the payload unknown, the payload
/// identified from it, the move after it, and the rig at rest after both.
#[test]
fn the_first_move_identifies_the_payload_and_every_move_rests_fast_and_still() {
    let cfg = RigConfig::paper();
    for m in [0.0, 25.0, 45.0, 100.0, 150.0, 200.0] {
        let r = run_adaptive(&cfg, Some("h2-tuned"), m, 1).unwrap();
        let (first, second) = (&r.first, &r.second);
        eprintln!("{m} g: first {:?}\n  second {:?}", first.rest, second.rest);
        // The first move knew nothing of the payload: the SI shaper over 0–200 g.
        assert_eq!(first.shaping.kind, flexdamp_msg::ShaperKind::Si, "{m} g");
        assert_eq!(first.shaping.hold, flexdamp_msg::HoldLaw::TorqueFeedback);
        // Identified from that move by the bank (measured within 3 g from 0 to 300 g).
        let e = r
            .identified
            .expect("the payload identified by its first move");
        assert!((e.added_mass_g - m).abs() <= 10.0, "{m} g: {e:?}");
        // The first move rests (±2 mm) about 1 s after its start: measured 0.83–1.03 s,
        // the target 1.0 s (docs/model.md §13 says where the last 30 ms go).
        assert!(
            first.rest.rest_s.is_some_and(|t| t <= 1.1),
            "{m} g: {:?}",
            first.rest
        );
        // The move after it, a ZVD for the payload identified: the issue's ≤ 0.8 s, and
        // within ±1 mm in ≤ 1.0 s (measured 0.68–0.75 s and 0.72–0.75 s).
        assert_eq!(second.shaping.kind, flexdamp_msg::ShaperKind::Zvd);
        assert!(
            second.rest.rest_s.is_some_and(|t| t <= 0.8),
            "{m} g: {:?}",
            second.rest
        );
        assert!(
            second.rest.rest_1mm_s.is_some_and(|t| t <= 1.0),
            "{m} g: {:?}",
            second.rest
        );
        // At rest from 1.5 s on: the tip within ±0.5 mm, the joint within ±1 mrad.
        let at_rest = |x: &flexdamp_sim::experiment::TipRest| {
            x.tip_dev_at_rest_m.is_some_and(|d| d <= 0.5e-3)
                && x.joint_dev_at_rest_rad.is_some_and(|d| d <= 1e-3)
        };
        assert!(at_rest(&second.rest), "{m} g: {:?}", second.rest);
        for run in [first, second] {
            assert!(run.peak_voltage_v < cfg.voltage_limit_v(), "{m} g");
        }
        // No damping design takes over at rest (its limit cycle is what the hold removes).
        assert!(r.damping_from_s.is_empty(), "{m} g: {:?}", r.damping_from_s);
    }
}
