//! The adaptive rig offline (issue 17), with the supervisor's own identification, shaping and
//! scheduling code (`experiment::run_adaptive`): the bare beam's move, a payload put on, the
//! move that identifies it (shaped for the bare beam), and the move after it.

use flexdamp_model::config::RigConfig;
use flexdamp_model::presets::preset_design;
use flexdamp_sim::experiment::{run, run_adaptive};

#[test]
fn the_bare_beam_schedules_nothing_and_its_shaped_move_rests_at_once() {
    let cfg = RigConfig::paper();
    let r = run_adaptive(&cfg, Some("h2-tuned"), 0.0, 1).unwrap();
    assert!(r.swaps.is_empty(), "{:?}", r.swaps);
    let e = r
        .identified
        .expect("the bare beam identified by the start's move");
    assert!(e.added_mass_g.abs() <= 25.0, "{e:?}");
    // Damping took over once the start's ringing was identified, not at the move's end.
    assert!(
        r.damping_from_s[0] > cfg.pd.move_duration_s + 0.5,
        "{:?}",
        r.damping_from_s
    );
    assert_eq!(r.second.shaping.kind, flexdamp_msg::ShaperKind::Zvd);
    // Measured 0.68 s, against 1.73 s for h2-tuned after the plain move.
    assert!(
        r.second.rest.rest_s.is_some_and(|t| t <= 0.8),
        "{:?}",
        r.second.rest
    );
    assert!(
        r.second.peak_voltage_v < cfg.voltage_limit_v(),
        "{}",
        r.second.peak_voltage_v
    );
}

#[test]
fn a_payload_is_identified_scheduled_and_the_next_move_rests_fast() {
    let cfg = RigConfig::paper();
    // 45 g: the move shaped for the bare beam leaves too little ringing for the ARX fit; the
    // free-decay fit 1.5 s after the move's end identifies it (44 g). 100 g: the ARX fit
    // over a window holding that move reads 124 g; it is held for the free decay, 99 g.
    let h2 = preset_design(&cfg, "h2-tuned").unwrap();
    let map = flexdamp_model::payload::PayloadMap::new(&cfg, cfg.truth.modes, 1000.0, 5.0).unwrap();
    for m in [45.0, 100.0, 150.0, 200.0] {
        let r = run_adaptive(&cfg, Some("h2-tuned"), m, 1).unwrap();
        let e = r
            .identified
            .expect("identified after the stale-shaped move");
        assert!((e.added_mass_g - m).abs() <= 25.0, "{m} g: {e:?}");
        // Measured +0.4 / +0.15 / −2.2 / −1.0 % (45 / 100 / 150 / 200 g): the free decay at
        // 45 and 100 g, the ARX fit over a window still holding the move at 150 and 200 g
        // (the 2 % is for the identification after a plain move, tests/ident.rs:
        // within 1 %; after this move shaped for another payload, 150 g is 2.2 % low).
        let truth = map.mode_hz(m);
        assert!(
            (e.first_mode_hz / truth - 1.0).abs() <= 0.025,
            "{m} g: {e:?} against {truth} Hz"
        );
        assert_eq!(r.swaps.len(), 1, "{m} g: {:?}", r.swaps);
        let s = &r.swaps[0];
        assert_eq!(s.reason, "payload");
        assert!((s.added_mass_g - m).abs() <= 25.0, "{m} g: {s:?}");
        assert_eq!(s.to_controller, format!("h2-tuned@{:.0}g", s.added_mass_g));
        // The move after it, shaped for the payload taken, its base shortened to end within
        // the 0.75 s budget, PD feeding the model's inverse forward: measured 0.72 / 0.73 /
        // 0.735 / 0.75 s (45 / 100 / 150 / 200 g, seeds 1–6; with the requested 0.3 s base
        // the ZVD alone lasts 0.3 s + one period, 0.86 / 0.91 s at 150 / 200 g), against
        // 1.68 / 2.19 / 3.02 / 3.28 s for h2-tuned after the plain move. The target.
        let rest = r.second.rest;
        eprintln!("{m} g: {rest:?}");
        assert!(rest.rest_s.is_some_and(|t| t <= 0.8), "{m} g: {rest:?}");
        // The target: the tip's peak, during the move and after it, at most half of
        // h2-tuned's after the plain move (measured 38–80 mm against 116–186 mm).
        let plain = run(&cfg, Some(&h2), m, 1).unwrap().rest;
        let peak =
            |t: &flexdamp_sim::experiment::TipRest| t.peak_tip_move_m.max(t.peak_tip_after_m);
        assert!(
            peak(&rest) <= 0.5 * peak(&plain),
            "{m} g: {rest:?} against h2-tuned's {plain:?}"
        );
        assert!(r.second.peak_voltage_v < cfg.voltage_limit_v());
    }
}
