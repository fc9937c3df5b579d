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
