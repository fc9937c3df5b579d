//! Issue 28: the payload from a move under any controller, by the bank of payload models
//! (`flexdamp_sim::bank`), on the truth plant's measured signals: good data (a move, PD or
//! torque feedback holding it) identified, bad data (no move; a torque that is not the beam's)
//! refused.

use flexdamp_model::config::RigConfig;
use flexdamp_sim::bank::{BankConfig, PayloadBank};
use flexdamp_sim::experiment::{run_shaped, MoveShaping, RunResult};

/// The bank fed a run's measured angle and tared torque; its estimate `after_s` past the move's
/// end. `torque` maps each torque sample (the bad data).
fn identify(cfg: &RigConfig, r: &RunResult, after_s: f64, torque: impl Fn(f64) -> f64) -> f64 {
    let mut bank = PayloadBank::new(cfg, BankConfig::for_rig(cfg)).unwrap();
    let t_end = r.shaping.move_end_s(cfg) + after_s;
    let tr = &r.trace;
    let mut est = None;
    for i in 0..tr.t_s.len() {
        let tau = torque(tr.wrist_torque_nm[i]);
        bank.push(
            tr.joint_angle_rad[i],
            tau,
            tau.abs() < cfg.torque_sensor.range_nm,
        );
        if est.is_none() && tr.t_s[i] >= t_end {
            est = bank.estimate(0);
        }
    }
    let e = est.unwrap();
    if e.confidence >= 0.5 && e.mass_valid == 1 {
        e.added_mass_g
    } else {
        f64::NAN
    }
}

#[test]
fn a_move_identifies_its_payload_under_pd_and_under_torque_feedback() {
    let cfg = RigConfig::paper();
    let (lo, hi) = flexdamp_model::payload::payload_band_hz(&cfg).unwrap();
    for m in [0.0, 45.0, 150.0, 300.0] {
        // The paper's plain move under PD: the identification after 1 s of ringing.
        let plain = run_shaped(&cfg, None, m, 2, MoveShaping::default()).unwrap();
        let g = identify(&cfg, &plain, 1.0, |t| t);
        assert!((g - m).abs() <= 5.0, "{m} g, plain move under PD: {g}");
        // The first move with the payload unknown: the SI shaper over 0–200 g, its end held
        // with torque feedback (the ringing damped at ζ ≈ 0.4): identified at its end.
        let mut si = MoveShaping::of(&flexdamp_msg::MoveShaper::band(lo, hi, 0.035));
        si.hold = flexdamp_msg::HoldLaw::TorqueFeedback;
        si.base_duration_s = Some(0.12);
        let shaped = run_shaped(&cfg, None, m, 2, si).unwrap();
        let g = identify(&cfg, &shaped, 0.0, |t| t);
        assert!((g - m).abs() <= 5.0, "{m} g, SI move held: {g}");
    }
}

#[test]
fn no_move_and_a_torque_that_is_not_the_beams_identify_nothing() {
    let mut cfg = RigConfig::paper();
    // No move: the joint held at rest for the whole record.
    cfg.pd.move_angle_deg = 0.0;
    let rest = run_shaped(&cfg, None, 100.0, 2, MoveShaping::default()).unwrap();
    assert!(identify(&cfg, &rest, 1.0, |t| t).is_nan(), "at rest");
    let cfg = RigConfig::paper();
    let moved = run_shaped(&cfg, None, 100.0, 2, MoveShaping::default()).unwrap();
    // The torque channel's sign flipped (a wiring fault): no payload predicts it.
    assert!(identify(&cfg, &moved, 1.0, |t| -t).is_nan(), "sign flipped");
    // The torque channel stuck at a constant: nothing is explained.
    assert!(identify(&cfg, &moved, 1.0, |_| 0.3).is_nan(), "stuck");
}

/// The bank fed a strike's samples (0.1 N·s at the tip, 3 s after the paper's move, under
/// `design`'s damping from the move's end, or PD's hold), from the strike on: its estimate
/// 1 s after the strike (NaN: not sure).
fn after_strike(cfg: &RigConfig, design: Option<&str>, m: f64, seed: u64) -> f64 {
    use flexdamp_control::pipeline::{ActuatorStage, EstimatorStage, LocalPlan, Loop, SensorStage};
    let design = design.map(|p| flexdamp_model::presets::preset_design(cfg, p).unwrap());
    let period_ns = (1e9 / cfg.model.sample_rate_hz) as u64;
    let t_ns = |n: usize| (n as u64 + 1) * period_ns;
    let mut rig = flexdamp_sim::rig::SimRig::new(cfg, m * 1e-3, seed, t_ns(0)).unwrap();
    let plan = LocalPlan::experiment(cfg, design.is_some());
    let mut lp = Loop::new(
        SensorStage::new(cfg),
        EstimatorStage::standalone_with_plan(cfg, design.as_ref(), 1, plan).unwrap(),
        ActuatorStage::standalone(cfg, 1),
    );
    let scaling = flexdamp_control::rig_io::IoScaling::from_config(cfg);
    let mut bank = PayloadBank::new(cfg, BankConfig::for_rig(cfg)).unwrap();
    let strike_n = ((cfg.experiment.hold_before_s + cfg.pd.move_duration_s + 3.0)
        * cfg.model.sample_rate_hz) as usize;
    let fs = cfg.model.sample_rate_hz as usize;
    for n in 0..strike_n + fs {
        if n == strike_n {
            // The move's ringing forgotten: what the bank knows comes from the strike.
            bank.reset();
            rig.on_command(&flexdamp_msg::SimCommand::new(
                flexdamp_msg::SimCommandKind::Strike,
                0.1,
            ))
            .unwrap();
        }
        let rec = lp.run_sample(&mut rig, n as u64 + 1, t_ns(n), None);
        let (tare, _) = lp.estimator.tare();
        let torque = scaling.wrist_torque_nm(rec.sample.torque_counts) - tare;
        if n >= strike_n {
            bank.push(
                rec.sample.angle_rad,
                torque,
                flexdamp_control::pipeline::usable(&rec.sample),
            );
        }
    }
    match bank.estimate(0) {
        Some(e) if e.confidence >= 0.5 && e.mass_valid == 1 => e.added_mass_g,
        _ => f64::NAN,
    }
}

/// Under damping (issue 28: identification while damping runs, not only under PD): the
/// paper's move with h2-tuned (made for the bare beam) damping from its end is identified
/// 0.5 s after it within 2 g from 0 to 300 g (measured 0 / 44.2 / 98.6 / 148.7 / 198.4 /
/// 298.3 g): the damping design moves the hub, and the bank's input is the measured angle
/// whatever drives it. A strike at rest under that damping (0.1 N·s, the bank's memory of the
/// move cleared) is not identified: its ringing starts from the blow, not from the root's
/// motion, so no model explains 90 % of it and the bank is not sure (confidence 0), where a
/// reading would be wrong. Bad data under damping (the torque's sign flipped) is refused.
/// `-- --nocapture` prints every identification.
#[test]
fn a_move_identifies_the_payload_under_damping_and_a_strike_is_not_mistaken_for_one() {
    let cfg = RigConfig::paper();
    let h2 = flexdamp_model::presets::preset_design(&cfg, "h2-tuned").unwrap();
    for m in [0.0, 45.0, 100.0, 150.0, 200.0, 300.0] {
        let moved = run_shaped(&cfg, Some(&h2), m, 2, MoveShaping::default()).unwrap();
        let g = identify(&cfg, &moved, 0.5, |t| t);
        let s = after_strike(&cfg, Some("h2-tuned"), m, 2);
        eprintln!("{m} g under h2-tuned: the move {g:.1} g, the strike {s:.1} g");
        assert!((g - m).abs() <= 5.0, "{m} g, the move under damping: {g}");
        // A strike's ringing is not the beam's answer to its root's motion, which is all the
        // bank's models explain: the bank says it is not sure, rather than read a payload.
        assert!(s.is_nan(), "{m} g, a strike under damping: {s}");
        if m == 150.0 {
            assert!(identify(&cfg, &moved, 0.5, |t| -t).is_nan(), "sign flipped");
        }
    }
}
