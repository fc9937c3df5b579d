//! Offline experiment (issue 3): the metrics on signals with known answers, the truth plant's
//! calibration to Table 6, the paper's qualitative result, beating the paper, determinism, and
//! the real-time step allocating nothing.

use flexdamp_model::config::RigConfig;
use flexdamp_model::presets::preset_design;
use flexdamp_sim::experiment::{identify_first_mode, run, run_grid};
use flexdamp_sim::metrics::{identify_free_decay, settling_time};

fn damped(t: f64, f: f64, zeta: f64) -> f64 {
    let wn = 2.0 * std::f64::consts::PI * f / (1.0 - zeta * zeta).sqrt();
    (-zeta * wn * t).exp() * (2.0 * std::f64::consts::PI * f * t).sin()
}

#[test]
fn settling_of_a_known_decay() {
    // e^{-σt} sin: the envelope falls to 25 % at ln 4 / σ; the last excursion above 25 % is the
    // last peak before that, within one half period.
    let (f, zeta) = (2.0, 0.05);
    let t: Vec<f64> = (0..6000).map(|i| i as f64 * 1e-3).collect();
    let s: Vec<f64> = t.iter().map(|&t| damped(t, f, zeta)).collect();
    let st = settling_time(&t, &s, 0.25, 0.05).unwrap();
    let sigma = zeta * 2.0 * std::f64::consts::PI * f / (1.0f64 - zeta * zeta).sqrt();
    // The envelope e^{-σt} reaches 25 % of the peak at ln(4 / peak) / σ.
    let envelope_end = (4.0 / st.peak).ln() / sigma;
    assert!(st.settled);
    assert!(
        st.seconds <= envelope_end && st.seconds > envelope_end - 0.5 / f,
        "{st:?} vs {envelope_end}"
    );
    // A step held at its peak never settles: reported as not settled, the record's length.
    let held: Vec<f64> = t.iter().map(|&t| if t > 1.0 { 1.0 } else { t }).collect();
    let st = settling_time(&t, &held, 0.25, 0.05).unwrap();
    assert!(!st.settled);
    // A rectangular burst from 1 s to 2 s: settling is exactly its length.
    let burst: Vec<f64> = t
        .iter()
        .map(|&t| if (1.0..2.0).contains(&t) { 3.0 } else { 0.0 })
        .collect();
    let st = settling_time(&t, &burst, 0.25, 0.05).unwrap();
    assert!((st.seconds - 1.0).abs() < 2e-3, "{st:?}");
    assert!(settling_time(&t, &vec![0.0; t.len()], 0.25, 0.05).is_none());
    assert!(settling_time(&t[..10], &s, 0.25, 0.05).is_none());
}

#[test]
fn identification_of_a_known_damped_sinusoid() {
    for (f, zeta) in [(2.55, 0.045), (1.95, 0.03), (10.0, 0.02)] {
        let t: Vec<f64> = (0..1000).map(|i| i as f64 * 5e-3).collect();
        let s: Vec<f64> = t.iter().map(|&t| 0.3 + damped(t, f, zeta)).collect();
        let id = identify_free_decay(&t, &s).unwrap();
        assert!((id.frequency_hz - f).abs() / f < 0.01, "{id:?} vs {f}");
        assert!(
            (id.damping_ratio - zeta).abs() / zeta < 0.15,
            "{id:?} vs {zeta}"
        );
    }
    assert!(identify_free_decay(&[0.0, 1.0], &[1.0, 2.0]).is_none());
}

#[test]
fn truth_plant_reproduces_table6_and_the_damping() {
    let cfg = RigConfig::paper();
    for (m, paper) in [(0.0, 2.55), (30.0, 2.34), (60.0, 2.09), (100.0, 1.95)] {
        let pd = run(&cfg, None, m, 7).unwrap();
        let id = identify_first_mode(&cfg, &pd).unwrap();
        assert!(
            (id.frequency_hz - paper).abs() / paper <= 0.03,
            "{m} g: {} Hz vs {paper}",
            id.frequency_hz
        );
        if m == 0.0 {
            assert!(
                (id.damping_ratio - 0.045).abs() < 0.005,
                "ζ = {}",
                id.damping_ratio
            );
        }
    }
}

fn settle(cfg: &RigConfig, preset: Option<&str>, m: f64) -> f64 {
    let d = preset.map(|p| preset_design(cfg, p).unwrap());
    let r = run(cfg, d.as_ref(), m, 3).unwrap();
    let s = r.settling.unwrap();
    assert!(r.peak_voltage_v <= cfg.voltage_limit_v() + 1e-12);
    if s.settled {
        s.seconds
    } else {
        f64::INFINITY
    }
}

/// The paper's qualitative result, as far as this model reproduces it: in the nominal case H2
/// settles before LQR and LQR before PD; H2 settles sooner than PD in every payload case. (The
/// paper's collapse of LQR at 100 g does not reproduce: docs/model.md, Section 9.)
#[test]
fn paper_presets_nominal_ordering_and_h2_beats_pd_everywhere() {
    let cfg = RigConfig::paper();
    let pd = settle(&cfg, None, 0.0);
    let lqr = settle(&cfg, Some("lqr-paper"), 0.0);
    let h2 = settle(&cfg, Some("h2-paper"), 0.0);
    assert!(h2 < lqr && lqr < pd, "0 g: h2 {h2}, lqr {lqr}, pd {pd}");
    for m in [30.0, 60.0, 100.0] {
        let pd = settle(&cfg, None, m);
        let h2 = settle(&cfg, Some("h2-paper"), m);
        assert!(h2 < pd, "{m} g: h2 {h2} vs pd {pd}");
    }
}

/// The friction compensation must not start a limit cycle: with the estimator fed the applied
/// voltage less the compensation, the beam comes to rest at every payload (before, both LQR
/// presets ended in a ±25–50 mm cycle at 2–4 Hz). lqr-tuned hunts slowly against the static
/// friction (±5–6 mm of tip, from the joint's motion: docs/model.md): it gets the looser bound.
#[test]
fn no_preset_ends_in_a_friction_limit_cycle() {
    let cfg = RigConfig::paper();
    for preset in flexdamp_model::presets::PRESETS {
        let d = preset_design(&cfg, preset).unwrap();
        let bound = if preset == "lqr-tuned" { 10e-3 } else { 2e-3 };
        for m in [0.0, 30.0, 60.0, 100.0] {
            let swing = run(&cfg, Some(&d), m, 5).unwrap().residual_tip_m;
            println!(
                "{preset} {m} g: last 2 s, tip within ±{:.2} mm",
                swing * 1e3
            );
            assert!(
                swing < bound,
                "{preset}, {m} g: the tip still swings ±{:.1} mm in the last 2 s",
                swing * 1e3
            );
        }
    }
}

/// Beyond the paper: one fixed preset settles within 30 % of the PD-alone time in every
/// payload case, within the voltage limit, seeing only encoder and wrist torque.
#[test]
fn h2_tuned_settles_within_30_percent_of_pd() {
    let cfg = RigConfig::paper();
    for m in [0.0, 30.0, 60.0, 100.0] {
        let pd = settle(&cfg, None, m);
        let tuned = settle(&cfg, Some("h2-tuned"), m);
        assert!(
            tuned <= 0.30 * pd,
            "{m} g: h2-tuned {tuned} vs PD {pd} ({:.0} %)",
            100.0 * tuned / pd
        );
    }
}

#[test]
fn same_seed_same_numbers() {
    let mut cfg = RigConfig::paper();
    cfg.experiment.added_masses_g = vec![0.0, 60.0];
    let a = run_grid(&cfg, &[], 42, |_, _| {}).unwrap();
    let b = run_grid(&cfg, &[], 42, |_, _| {}).unwrap();
    let c = run_grid(&cfg, &[], 43, |_, _| {}).unwrap();
    let key = |r: &flexdamp_sim::experiment::ExperimentReport| {
        r.settling
            .iter()
            .map(|s| {
                (
                    s.settling.map(|x| x.seconds.to_bits()),
                    s.peak_voltage_v.to_bits(),
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(key(&a), key(&b));
    let torque = |r: &flexdamp_sim::experiment::ExperimentReport| {
        r.settling[0].trace.wrist_torque_nm.clone()
    };
    assert_eq!(torque(&a), torque(&b));
    assert_ne!(
        torque(&a),
        torque(&c),
        "the seed must reach the sensor noise"
    );
}

/// Issue 17: the tip at rest. A synthetic decay: the rest time is where the envelope crosses
/// the band for good, and a record that ends outside the band has none.
#[test]
fn the_rest_time_is_where_the_tip_stays_within_its_band_for_good() {
    use flexdamp_sim::experiment::TipRest;
    let t: Vec<f64> = (0..1200).map(|i| i as f64 * 5e-3).collect();
    // 50 mm decaying at 1/s, 2.5 Hz: |x| ≤ 2 mm for good after ln(25) = 3.22 s.
    let x: Vec<f64> = t
        .iter()
        .map(|t| 0.05 * (-t).exp() * (2.0 * std::f64::consts::PI * 2.5 * t).cos())
        .collect();
    let r = TipRest::of(&t, &x, 0.3);
    let rest = r.rest_s.unwrap();
    assert!(
        rest <= 25f64.ln() + 1e-9 && rest > 25f64.ln() - 0.2,
        "{r:?}"
    );
    assert!(r.rest_1mm_s.unwrap() > rest);
    assert!((r.peak_tip_move_m - 0.05).abs() < 1e-12);
    assert!(r.peak_tip_after_m < 0.05);
    // A limit cycle of 3 mm never comes to rest within 2 mm, but does within 5.
    let cycle: Vec<f64> = t
        .iter()
        .map(|t| 3e-3 * (2.0 * std::f64::consts::PI * 2.5 * t).sin())
        .collect();
    let r = TipRest::of(&t, &cycle, 0.3);
    assert_eq!((r.rest_s, r.rest_1mm_s), (None, None));
}

/// Issue 28: the figures at rest, from 1.5 s after the move's start: the tip's and the joint's
/// swing, the joint's distance from its setpoint, the voltage's RMS and its chatter about its
/// mean, on a synthetic trace with known answers.
#[test]
fn the_figures_at_rest_are_taken_from_one_and_a_half_seconds_on() {
    use flexdamp_sim::experiment::{TipRest, Trace, AT_REST_FROM_S};
    let t: Vec<f64> = (0..1200).map(|i| i as f64 * 5e-3).collect();
    let setpoint = 0.7;
    let mut tr = Trace::default();
    for &t in &t {
        let rest = t >= AT_REST_FROM_S;
        tr.t_s.push(t);
        // Before the window: big; in it a 0.3 mm square wave on the tip, the joint 2 mrad
        // off its setpoint with 0.5 mrad of swing, the voltage 0.1 V ± 0.05 V.
        let square = if (t * 4.0).floor() as i64 % 2 == 0 {
            1.0
        } else {
            -1.0
        };
        tr.tip_deflection_m
            .push(if rest { 0.15e-3 * square } else { 0.05 });
        tr.joint_angle_rad.push(if rest {
            setpoint + 2e-3 + 0.25e-3 * square
        } else {
            0.0
        });
        tr.voltage_v
            .push(if rest { 0.1 + 0.05 * square } else { 5.0 });
        tr.damping.push(true);
    }
    let r = TipRest::of_trace(&tr, 0.3, setpoint);
    let near = |a: Option<f64>, b: f64| a.is_some_and(|a| (a - b).abs() < 1e-9);
    assert!(near(r.tip_p2p_at_rest_m, 0.3e-3), "{r:?}");
    assert!(near(r.joint_p2p_at_rest_rad, 0.5e-3), "{r:?}");
    assert!(near(r.joint_dev_at_rest_rad, 2.25e-3), "{r:?}");
    assert!(
        near(
            r.voltage_rms_at_rest_v,
            (0.15f64.powi(2) / 2.0 + 0.05f64.powi(2) / 2.0).sqrt()
        ),
        "{r:?}"
    );
    assert!(
        r.voltage_ac_rms_at_rest_v
            .is_some_and(|v| (v - 0.05).abs() < 1e-4),
        "{r:?}"
    );
    // At rest within ±0.5 mm from the window's start, within ±2 mm too.
    assert!(near(r.rest_half_mm_s, AT_REST_FROM_S), "{r:?}");
    assert_eq!(r.rest_s, r.rest_half_mm_s);
    // The tip alone knows nothing of the joint and the voltage.
    let tip_only = TipRest::of(&tr.t_s, &tr.tip_deflection_m, 0.3);
    assert_eq!(tip_only.joint_dev_at_rest_rad, None);
    assert_eq!(tip_only.voltage_rms_at_rest_v, None);
    assert_eq!(tip_only.tip_p2p_at_rest_m, r.tip_p2p_at_rest_m);
}

/// Issue 17: a move shaped (ZVD) for the first mode identified from the wrist torque's free
/// decay after a PD-alone move brings the tip to rest sooner than the best damping preset,
/// with half its swing or less during the move, within the voltage limit.
#[test]
fn a_move_shaped_for_the_mode_identified_from_the_wrist_torque_rests_sooner() {
    use flexdamp_sim::experiment::{
        identify_first_mode, identify_first_mode_from_torque, run, run_shaped, MoveShaping,
        ShaperKind,
    };
    let cfg = RigConfig::paper();
    let h2 = preset_design(&cfg, "h2-tuned").unwrap();
    for m in [0.0, 150.0] {
        let pd = run(&cfg, None, m, 1).unwrap();
        let tip = identify_first_mode(&cfg, &pd).unwrap();
        let tau = identify_first_mode_from_torque(&cfg, &pd).unwrap();
        assert!(
            (tau.frequency_hz / tip.frequency_hz - 1.0).abs() < 0.02,
            "{m} g: {} Hz from the torque, {} Hz from the tip",
            tau.frequency_hz,
            tip.frequency_hz
        );
        let zeta = tau.damping_ratio.clamp(0.0, 0.5);
        let shaping = MoveShaping {
            kind: ShaperKind::Zvd,
            mode_hz: tau.frequency_hz / (1.0 - zeta * zeta).sqrt(),
            damping_ratio: zeta,
            ..MoveShaping::default()
        };
        let shaped = run_shaped(&cfg, None, m, 1, shaping).unwrap();
        let damped = run(&cfg, Some(&h2), m, 1).unwrap();
        let (s, d) = (shaped.rest, damped.rest);
        eprintln!("{m} g: shaped {s:?}, h2-tuned {d:?}");
        assert!(s.rest_s.unwrap() < d.rest_s.unwrap(), "{m} g");
        assert!(s.peak_tip_move_m <= 0.5 * d.peak_tip_move_m, "{m} g");
        assert!(shaped.peak_voltage_v <= cfg.voltage_limit_v() + 1e-9);
        // The final position is the move's end: the shaped move lands where it should.
        let angle = *shaped.trace.joint_angle_rad.last().unwrap();
        assert!(
            (angle - cfg.pd.move_angle_deg.to_radians()).abs() < 0.01,
            "{angle}"
        );
    }
}

/// Issue 17's "damping during the move": the damping law from the move's start, following the
/// move's reference (`DampingController::command_tracking`), measured against the paper's
/// switch at the move's end. It takes a third off the swing during the move (h2-tuned at 0 g:
/// 116 → 78 mm, with 3.0 V against 4.7 V) and rests sooner (1.73 → 1.38 s) — and still far
/// behind PD with a ZVD-shaped move (0.68 s, 32 mm), which is why the adaptive rig shapes.
#[test]
fn damping_during_the_move_follows_it_and_swings_the_tip_less() {
    use flexdamp_sim::experiment::{run_shaped, MoveShaping};
    let cfg = RigConfig::paper();
    let h2 = preset_design(&cfg, "h2-tuned").unwrap();
    let after = run(&cfg, Some(&h2), 0.0, 1).unwrap();
    let during = run_shaped(
        &cfg,
        Some(&h2),
        0.0,
        1,
        MoveShaping {
            damping_during_move: true,
            ..MoveShaping::default()
        },
    )
    .unwrap();
    eprintln!("after: {:?}\nduring: {:?}", after.rest, during.rest);
    // Damping from the first sample of the move on.
    let t0 = during.trace.t_s.iter().position(|&t| t >= 0.0).unwrap();
    assert!(during.trace.damping[t0 + 1], "damping at the move's start");
    assert!(!after.trace.damping[t0 + 1]);
    assert!(
        during.rest.peak_tip_move_m < 0.8 * after.rest.peak_tip_move_m,
        "{:?} vs {:?}",
        during.rest,
        after.rest
    );
    assert!(during.peak_voltage_v < after.peak_voltage_v);
    // It follows the move: the joint ends where the move goes, as near as the law after the
    // move holds it (friction, no integral action).
    let target = cfg.pd.move_angle_deg.to_radians();
    let miss = |r: &flexdamp_sim::experiment::RunResult| {
        (r.trace.joint_angle_rad.last().unwrap() - target)
            .abs()
            .to_degrees()
    };
    eprintln!(
        "joint's miss: after {:.3}°, during {:.3}°",
        miss(&after),
        miss(&during)
    );
    assert!(miss(&during) < 1.0 && miss(&during) < 2.0 * miss(&after) + 0.1);
}

/// Issue 28: the torque-feedback hold's friction compensation on the sticking (LuGre) joint.
/// A move of 0.2° is smaller than PD's stuck band (its voltage at 3.5 mrad, 0.21 V, is below
/// the static friction's 0.23 V): PD alone leaves the joint where the friction holds it, the
/// hold's smooth Coulomb compensation on PD's error takes it into its dead band, and then
/// the voltage holds still (no chatter, no hunting).
#[test]
fn the_hold_takes_a_sticking_joint_onto_its_setpoint_and_holds_still() {
    use flexdamp_sim::experiment::{run_shaped, MoveShaping};
    let mut cfg = RigConfig::paper();
    assert_eq!(
        cfg.truth.friction_model,
        flexdamp_model::config::FrictionModel::Lugre
    );
    cfg.pd.move_angle_deg = 0.2;
    cfg.experiment.duration_s = 3.0;
    let setpoint = cfg.pd.move_angle_deg.to_radians();
    let off = |hold| {
        let r = run_shaped(
            &cfg,
            None,
            0.0,
            1,
            MoveShaping {
                hold,
                ..MoveShaping::default()
            },
        )
        .unwrap();
        (
            r.rest,
            (r.trace.joint_angle_rad.last().unwrap() - setpoint).abs(),
        )
    };
    let (pd, pd_off) = off(flexdamp_msg::HoldLaw::Pd);
    let (held, held_off) = off(flexdamp_msg::HoldLaw::TorqueFeedback);
    eprintln!("PD: {pd_off} rad {pd:?}\nhold: {held_off} rad {held:?}");
    assert!(
        pd_off > 1e-3,
        "PD alone is held short by the friction: {pd_off}"
    );
    // The dead band (0.2 mrad) and an encoder count or two.
    assert!(held_off < 0.3e-3, "the hold: {held_off}");
    assert!(
        held.joint_dev_at_rest_rad.is_some_and(|d| d < 0.3e-3),
        "{held:?}"
    );
    assert!(
        held.voltage_ac_rms_at_rest_v.is_some_and(|v| v < 5e-3),
        "the voltage at rest chatters: {held:?}"
    );
}

/// Issue 28: a strike at rest (`rig impulse`'s default 0.02 N·s, 3 s after a ZVD move for
/// the payload) under the torque-feedback hold: from 1.5 s after it the tip is within
/// ±0.5 mm and the joint within ±1 mrad, where PD alone still rings at 4 mm (measured
/// 0.08–0.41 mm and 0.14–0.63 mrad from 0 to 300 g; docs/benchmarks.md). `-- --nocapture`
/// prints every payload's figures.
#[test]
fn a_strike_at_rest_is_damped_by_the_hold_and_the_joint_comes_back() {
    use flexdamp_control::pipeline::{ActuatorStage, EstimatorStage, LocalPlan, Loop, SensorStage};
    use flexdamp_sim::experiment::{TipRest, Trace};
    use flexdamp_sim::rig::SimRig;
    let cfg = RigConfig::paper();
    let map = flexdamp_model::payload::PayloadMap::new(&cfg, cfg.truth.modes, 1000.0, 5.0).unwrap();
    let setpoint = cfg.pd.move_angle_deg.to_radians();
    let after = |m: f64, hold: flexdamp_msg::HoldLaw| {
        let period_ns = (1e9 / cfg.model.sample_rate_hz) as u64;
        let t_ns = |n: usize| (n as u64 + 1) * period_ns;
        let mut rig = SimRig::new(&cfg, m * 1e-3, 3, t_ns(0)).unwrap();
        let mut plan = LocalPlan::experiment(&cfg, false);
        plan.shaper =
            flexdamp_msg::MoveShaper::mode(flexdamp_msg::ShaperKind::Zvd, map.mode_hz(m), 0.03);
        plan.hold = hold;
        let mut lp = Loop::new(
            SensorStage::new(&cfg),
            EstimatorStage::standalone_with_plan(&cfg, None, 1, plan).unwrap(),
            ActuatorStage::standalone(&cfg, 1),
        );
        let (strike_n, samples) = (640, 1240);
        let mut tr = Trace::default();
        for n in 0..samples {
            if n == strike_n {
                rig.on_command(&flexdamp_msg::SimCommand::new(
                    flexdamp_msg::SimCommandKind::Strike,
                    0.02,
                ))
                .unwrap();
            }
            let rec = lp.run_sample(&mut rig, n as u64 + 1, t_ns(n), None);
            if n >= strike_n {
                tr.t_s
                    .push((n - strike_n) as f64 / cfg.model.sample_rate_hz);
                tr.joint_angle_rad.push(rec.sample.angle_rad);
                tr.tip_deflection_m.push(rig.plant().tip_deflection_m());
                tr.voltage_v.push(rec.answer.unwrap().applied_v);
            }
        }
        TipRest::of_trace(&tr, 0.0, setpoint)
    };
    for m in [0.0, 150.0, 300.0] {
        let r = after(m, flexdamp_msg::HoldLaw::TorqueFeedback);
        eprintln!("{m} g, the hold: {r:?}");
        assert!(
            r.tip_dev_at_rest_m.is_some_and(|d| d <= 0.5e-3),
            "{m} g: {r:?}"
        );
        assert!(
            r.joint_dev_at_rest_rad.is_some_and(|d| d <= 1e-3),
            "{m} g: {r:?}"
        );
    }
    let pd = after(150.0, flexdamp_msg::HoldLaw::Pd);
    eprintln!("150 g, PD: {pd:?}");
    assert!(pd.tip_dev_at_rest_m.is_some_and(|d| d > 2e-3), "{pd:?}");
}
