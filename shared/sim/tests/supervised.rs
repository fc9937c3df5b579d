//! The loop stages under a supervisor: modes and instances switch at the sample the state
//! names, OFF and SAFE_HOLD are answered at once, moves and the tare come from the state.

use flexdamp_control::pipeline::{ActuatorStage, EstimatorStage};
use flexdamp_model::config::RigConfig;
use flexdamp_model::presets::preset_design;
use flexdamp_msg::{ActuatorStatus, RigMode, SensorSample, Source, SupervisorState};

const PERIOD: u64 = 5_000_000;

fn sample(seq: u64, angle: f64) -> SensorSample {
    SensorSample {
        seq,
        t_sample_ns: seq * PERIOD,
        t_woke_ns: seq * PERIOD,
        angle_rad: angle,
        ..Default::default()
    }
}

#[test]
fn mode_and_instance_switch_at_the_named_sample() {
    let st = SupervisorState {
        mode: RigMode::Pd as u32,
        next_mode: RigMode::Damping as u32,
        mode_switch_ns: 100 * PERIOD,
        active_instance: 1,
        next_instance: 2,
        instance_switch_seq: 150,
        ..Default::default()
    };
    assert_eq!(st.mode_at(99 * PERIOD), RigMode::Pd);
    assert_eq!(st.mode_at(100 * PERIOD), RigMode::Damping);
    assert_eq!(st.instance_at(149), 1);
    assert_eq!(st.instance_at(150), 2);
    // A mode this binary does not know is the safe hold.
    assert_eq!(RigMode::from_wire(77), RigMode::SafeHold);
}

#[test]
fn supervised_actuator_is_off_until_told_and_follows_the_state() {
    let cfg = RigConfig::paper();
    let mut act = ActuatorStage::new(&cfg);
    // No state yet: 0 V at once, no command accepted.
    assert!(act.on_sample(&sample(1, 0.0), 1).is_none());
    let d = act.immediate(2).expect("OFF answers at once");
    assert_eq!((d.source, d.applied_v), (Source::Zero, 0.0));
    let mut st = SupervisorState {
        mode: RigMode::Damping as u32,
        next_mode: RigMode::Damping as u32,
        active_instance: 3,
        next_instance: 4,
        instance_switch_seq: 5,
        ..Default::default()
    };
    act.on_state(&st);
    for seq in 2..8u64 {
        act.on_sample(&sample(seq, 0.0), seq * PERIOD);
        assert!(
            act.immediate(seq * PERIOD).is_none(),
            "DAMPING waits for a command"
        );
        let cmd = |instance_id| flexdamp_msg::ControlCommand {
            instance_id,
            seq,
            u_request_v: 1.0,
            ..Default::default()
        };
        let (right, wrong) = if seq < 5 { (3, 4) } else { (4, 3) };
        assert!(act.on_command(&cmd(wrong)).is_none(), "sample {seq}");
        let d = act
            .on_command(&cmd(right))
            .expect("the active instance's command");
        assert_eq!((d.source, d.instance_id), (Source::Controller, right));
    }
    st.mode = RigMode::SafeHold as u32;
    st.next_mode = RigMode::SafeHold as u32;
    act.on_state(&st);
    act.on_sample(&sample(8, 0.1), 8 * PERIOD);
    let d = act
        .immediate(8 * PERIOD)
        .expect("SAFE_HOLD answers at once");
    assert_eq!(d.source, Source::SafeHold);
    let c = flexdamp_msg::ControlCommand {
        instance_id: 4,
        seq: 8,
        ..Default::default()
    };
    assert!(
        act.on_command(&c).is_none(),
        "no command applied in SAFE_HOLD"
    );
}

#[test]
fn supervised_estimator_follows_the_move_and_takes_the_tare_it_is_given() {
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "h2-tuned").unwrap();
    let mut est = EstimatorStage::new(&cfg, Some(&design), 7).unwrap();
    // Before any state: OFF, holding where the joint is found.
    let mut first = sample(1, 0.2);
    first.torque_nm = 0.05;
    let c = est.on_sample(&first, 0);
    assert_eq!(est.mode(), RigMode::Off);
    assert!((c.setpoint_rad - 0.2).abs() < 1e-12);
    let st = SupervisorState {
        mode: RigMode::Pd as u32,
        next_mode: RigMode::Damping as u32,
        mode_switch_ns: 60 * PERIOD + 300_000_000,
        active_instance: 7,
        move_id: 1,
        move_from_rad: 0.2,
        move_to_rad: 0.9,
        move_t0_ns: 60 * PERIOD,
        move_duration_s: 0.3,
        ..Default::default()
    };
    est.on_state(&st);
    for seq in 2..60 {
        let mut s = sample(seq, 0.2);
        s.torque_nm = 0.05;
        est.on_sample(&s, 0);
    }
    assert_eq!(est.mode(), RigMode::Pd);
    let (tare, valid) = est.tare();
    assert!(
        (tare - 0.05).abs() < 1e-9 && !valid,
        "taring during the rest"
    );
    let c = est.on_sample(&sample(60, 0.2), 0);
    assert!(est.tare().1, "the tare is final when the move starts");
    assert!((c.setpoint_rad - 0.9).abs() < 1e-12);
    for seq in 61..140 {
        est.on_sample(&sample(seq, 0.9), 0);
    }
    assert_eq!(est.mode(), RigMode::Damping, "damping from the move's end");
    // A successor takes the tare from the state.
    let mut next = EstimatorStage::new(&cfg, Some(&design), 8).unwrap();
    next.on_state(&SupervisorState {
        torque_tare_nm: 0.05,
        tare_valid: 1,
        ..st
    });
    next.on_sample(&sample(200, 0.9), 0);
    assert_eq!(next.tare(), (0.05, true));
    next.on_status(&ActuatorStatus {
        seq: 200,
        applied_v: 0.0,
        ..Default::default()
    });
    let c = next.on_sample(&sample(201, 0.9), 0);
    assert!(c.u_request_v.is_finite());
}

/// The estimator is fed the applied voltage less its friction compensation, whichever way the
/// voltage reached it: a report with 1.0 V of which 0.116 V compensation drives it exactly as
/// a report of 0.884 V without any.
#[test]
fn estimator_is_fed_the_applied_voltage_less_the_compensation() {
    let cfg = RigConfig::paper();
    let d = preset_design(&cfg, "h2-paper").unwrap();
    let mut with = EstimatorStage::standalone(&cfg, Some(&d), 1).unwrap();
    let mut without = EstimatorStage::standalone(&cfg, Some(&d), 1).unwrap();
    let mut plain = EstimatorStage::standalone(&cfg, Some(&d), 1).unwrap();
    for seq in 1..200u64 {
        let s = sample(seq, 1e-3 * (seq as f64 * 0.1).sin());
        let a = with.on_sample(&s, s.t_sample_ns);
        let b = without.on_sample(&s, s.t_sample_ns);
        let c = plain.on_sample(&s, s.t_sample_ns);
        let x = |c: &flexdamp_msg::ControlCommand| (c.u_request_v, c.estimated_speed_rad_s);
        assert_eq!(x(&a), x(&b), "seq {seq}");
        if seq > 1 {
            assert_ne!(
                a.estimated_speed_rad_s, c.estimated_speed_rad_s,
                "seq {seq}: the report must count"
            );
        }
        with.on_status(&ActuatorStatus {
            seq,
            instance_id: 1,
            applied_v: 1.0,
            compensation_v: 0.116,
            ..Default::default()
        });
        without.on_status(&ActuatorStatus {
            seq,
            instance_id: 1,
            applied_v: 1.0 - 0.116,
            ..Default::default()
        });
        plain.on_status(&ActuatorStatus {
            seq,
            instance_id: 1,
            applied_v: 1.0,
            ..Default::default()
        });
    }
}

/// Standalone is not a second behaviour: a stage on its own schedule sends, sample for
/// sample, the commands of a stage fed the same schedule from outside (as a supervisor
/// would publish it), and the PD → DAMPING switch comes from the schedule alone.
#[test]
fn standalone_is_the_supervised_stage_on_a_local_schedule() {
    use flexdamp_control::pipeline::{ActuatorStage, LocalPlan, Loop, SensorStage};
    use flexdamp_sim::rig::SimRig;
    const PERIOD: u64 = 5_000_000;
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "h2-tuned").unwrap();
    let mut local = Loop::new(
        SensorStage::new(&cfg),
        EstimatorStage::standalone(&cfg, Some(&design), 1).unwrap(),
        ActuatorStage::standalone(&cfg, 1),
    );
    let mut fed = Loop::new(
        SensorStage::new(&cfg),
        EstimatorStage::new(&cfg, Some(&design), 1).unwrap(),
        ActuatorStage::new(&cfg),
    );
    let state = LocalPlan::experiment(&cfg, true).state(PERIOD, 1);
    let (mut rig_a, mut rig_b) = (
        SimRig::new(&cfg, 0.0, 3, PERIOD).unwrap(),
        SimRig::new(&cfg, 0.0, 3, PERIOD).unwrap(),
    );
    let mut laws = Vec::new();
    for n in 1..=600u64 {
        let t = n * PERIOD;
        let a = local.run_sample(&mut rig_a, n, t, None);
        let b = fed.run_sample(&mut rig_b, n, t, (n == 1).then_some(&state));
        assert_eq!(a.command, b.command, "sample {n}");
        assert_eq!(a.answer, b.answer, "sample {n}");
        laws.push(a.command.law);
    }
    // PD through the rest and the move, damping from the move's end on.
    let switch = laws
        .iter()
        .position(|&l| l == 1)
        .expect("damping after the move");
    let end_ns = state.mode_switch_ns;
    assert_eq!(
        (switch as u64 + 1) * PERIOD,
        end_ns.div_ceil(PERIOD) * PERIOD
    );
    assert!(laws[switch..].iter().all(|&l| l == 1));
}

#[test]
fn an_orphaned_estimator_keeps_damping_while_healthy_then_holds_with_pd() {
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "h2-tuned").unwrap();
    let mut est = EstimatorStage::new(&cfg, Some(&design), 1).unwrap();
    let hold_ns = 1_000_000_000;
    est.on_state(&SupervisorState {
        revision: 3,
        t_published_ns: 10 * PERIOD,
        mode: RigMode::Damping as u32,
        next_mode: RigMode::Damping as u32,
        active_instance: 1,
        orphan_hold_ns: hold_ns,
        ..Default::default()
    });
    let orphan_seq = 10 + hold_ns / PERIOD + 1;
    for seq in 11..orphan_seq + 20 {
        let cmd = est.on_sample(&sample(seq, 0.0), seq * PERIOD);
        assert_eq!(est.orphaned().0, seq >= orphan_seq, "sample {seq}");
        assert_eq!(
            est.mode(),
            RigMode::Damping,
            "a healthy estimate keeps damping"
        );
        assert!(cmd.u_request_v.is_finite());
    }
    // A broken estimate, with nobody to judge it: PD takes over after a run of unhealthy
    // samples, and stays (latched) until a supervisor speaks again.
    est.controller_mut()
        .damping_mut()
        .unwrap()
        .corrupt_estimate();
    let mut pd_from = None;
    for seq in orphan_seq + 20..orphan_seq + 40 {
        est.on_sample(&sample(seq, 0.0), seq * PERIOD);
        if est.mode() == RigMode::Pd && pd_from.is_none() {
            pd_from = Some(seq - (orphan_seq + 20));
        }
    }
    let after = pd_from.expect("PD holds the setpoint");
    assert!(
        after <= u64::from(flexdamp_control::pipeline::ORPHAN_UNHEALTHY_SAMPLES) + 1,
        "{after}"
    );
    assert_eq!(est.orphaned(), (true, true));
    // A supervisor again: its state rules.
    let seq = orphan_seq + 40;
    est.on_state(&SupervisorState {
        revision: 4,
        t_published_ns: seq * PERIOD,
        mode: RigMode::Pd as u32,
        next_mode: RigMode::Pd as u32,
        active_instance: 1,
        orphan_hold_ns: hold_ns,
        ..Default::default()
    });
    est.on_sample(&sample(seq + 1, 0.0), (seq + 1) * PERIOD);
    assert_eq!(est.orphaned(), (false, false));
}

#[test]
fn a_state_without_an_orphan_hold_never_orphans() {
    let st = SupervisorState {
        t_published_ns: 1,
        ..Default::default()
    };
    assert!(!st.orphaned_at(u64::MAX));
    let st = SupervisorState {
        t_published_ns: 1_000,
        orphan_hold_ns: 500,
        ..Default::default()
    };
    assert!(!st.orphaned_at(1_500));
    assert!(st.orphaned_at(1_501));
}

/// Issue 30's seed-12 trial, in miniature: a fresh estimator instance starts while
/// actuator-proc hangs (nothing reports, the amplifier's watchdog holds 0 V), and the joint
/// stands 3° from its setpoint. The stage must not wind up on commands nobody applies: it
/// tracks the DAC (0 V), and when a restarted actuator-proc applies its commands again, the
/// first one is the voltage on the DAC, not a step.
#[test]
fn a_fresh_instance_during_an_actuator_hang_tracks_the_dac_and_takes_over_bumplessly() {
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "lqr-tuned").unwrap();
    let mut est = EstimatorStage::new(&cfg, Some(&design), 5).unwrap();
    let setpoint = 10f64.to_radians();
    let joint = 7f64.to_radians();
    est.on_state(&SupervisorState {
        mode: RigMode::Damping as u32,
        next_mode: RigMode::Damping as u32,
        active_instance: 5,
        next_instance: 5,
        move_id: 3,
        move_from_rad: setpoint,
        move_to_rad: setpoint,
        move_duration_s: 0.5,
        ..Default::default()
    });
    // 0.3 s of hang: no status at all.
    let mut worst = 0f64;
    for seq in 1..60u64 {
        let c = est.on_sample(&sample(seq, joint), seq * PERIOD);
        worst = worst.max(c.u_request_v.abs());
        assert!(est.tracking(), "sample {seq}: nobody applies our commands");
    }
    assert!(
        worst < 0.05,
        "the command tracks the 0 V on the DAC, got {worst} V"
    );
    // actuator-proc restarts: first 0 V of its own, then our commands.
    let status = |seq: u64, v: f64, source: Source| ActuatorStatus {
        seq,
        instance_id: if source == Source::Controller { 5 } else { 0 },
        t_sample_ns: seq * PERIOD,
        applied_v: v,
        source: source as u32,
        ..Default::default()
    };
    for seq in 60..80u64 {
        let c = est.on_sample(&sample(seq, joint), seq * PERIOD);
        assert!(
            c.u_request_v.abs() < 0.05,
            "sample {seq}: {}",
            c.u_request_v
        );
        est.on_status(&status(seq, 0.0, Source::Zero));
    }
    let law = flexdamp_control::ActuatorLaw::new(&cfg);
    let mut applied_prev = 0.0;
    let mut biggest_step = 0f64;
    for seq in 80..200u64 {
        let c = est.on_sample(&sample(seq, joint), seq * PERIOD);
        let a = law.apply(&flexdamp_control::ControlOutput {
            u_request_v: c.u_request_v,
            estimated_speed_rad_s: c.estimated_speed_rad_s,
            law: flexdamp_control::ControlLaw::Damping,
        });
        biggest_step = biggest_step.max((a.applied_v - applied_prev).abs());
        applied_prev = a.applied_v;
        est.on_status(&ActuatorStatus {
            compensation_v: a.compensation_v,
            ..status(seq, a.applied_v, Source::Controller)
        });
        if seq == 80 {
            assert!(
                a.applied_v.abs() < 0.15,
                "the first command applied: {} V",
                a.applied_v
            );
        }
    }
    assert!(!est.tracking());
    assert!(
        biggest_step < 0.6,
        "the takeover after the hang steps the DAC by {biggest_step} V"
    );
}

/// The campaign's "corrupt sensor data" on the bus: a rogue publisher's copies of the newest
/// sample with the next sequence number (an angle of 1e9, NaN, a frozen repeat, time going
/// backwards). No stage runs them: the estimator is not stepped twice in a period, and
/// actuator-proc does not take a command for the rogue's number as the answer to a sample.
#[test]
fn a_rogue_copy_with_the_next_number_is_no_sample() {
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "lqr-tuned").unwrap();
    let mut est = EstimatorStage::standalone(&cfg, Some(&design), 1).unwrap();
    let mut act = ActuatorStage::standalone(&cfg, 1);
    for seq in 1..50u64 {
        let s = sample(seq, 0.2);
        assert!(est.is_new(&s));
        act.on_sample(&s, s.t_sample_ns);
        let c = est.on_sample(&s, s.t_sample_ns);
        act.on_command(&c);
    }
    let real = sample(49, 0.2);
    let rogues = [
        SensorSample {
            seq: 50,
            angle_rad: 1e9,
            ..real
        },
        SensorSample {
            seq: 50,
            angle_rad: f64::NAN,
            ..real
        },
        SensorSample { seq: 50, ..real },
        SensorSample {
            seq: 50,
            t_sample_ns: real.t_sample_ns.saturating_sub(1_000_000_000),
            ..real
        },
        // After the real sample 50: the same number again.
        SensorSample {
            seq: 50,
            t_sample_ns: 50 * PERIOD - 1,
            ..real
        },
    ];
    for (i, r) in rogues.iter().enumerate().take(4) {
        assert!(!est.is_new(r), "rogue {i}");
        assert!(act.on_sample(r, r.t_sample_ns + 100).is_none(), "rogue {i}");
        let c = flexdamp_msg::ControlCommand {
            instance_id: 1,
            seq: 50,
            u_request_v: 4.0,
            ..Default::default()
        };
        assert!(
            act.on_command(&c).is_none(),
            "rogue {i}: a command for it is refused"
        );
    }
    let s = sample(50, 0.2);
    assert!(est.is_new(&s), "the real sample 50");
    act.on_sample(&s, s.t_sample_ns);
    let c = est.on_sample(&s, s.t_sample_ns);
    assert!(act.on_command(&c).is_some(), "its command is applied");
    assert!(!est.is_new(&rogues[4]));
    assert!(act.on_sample(&rogues[4], 50 * PERIOD + 10).is_none());
}

/// sensor-proc's stale read (the DAQ missed a conversion) repeats the previous instant,
/// flagged: it is a sample, answered, where an unflagged repeat is a rogue's copy.
#[test]
fn a_flagged_stale_read_is_a_sample_an_unflagged_repeat_is_not() {
    use flexdamp_control::pipeline::is_newer;
    let prev = sample(49, 0.2);
    let newest = Some((prev.seq, prev.t_sample_ns));
    let stale = SensorSample {
        seq: 50,
        flags: flexdamp_msg::SampleFlags::TIME_INVALID,
        ..prev
    };
    assert!(is_newer(&stale, newest));
    assert!(!is_newer(&SensorSample { seq: 50, ..prev }, newest));
    assert!(
        !is_newer(&SensorSample { seq: 49, ..stale }, newest),
        "the same number"
    );
}
