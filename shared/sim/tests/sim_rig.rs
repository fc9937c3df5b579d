//! The simulated rig's hardware as a pure step, without IPC: the amplifier's watchdog trips at
//! the exact timeout, a late latch is interpolated, a latch for an instant not yet simulated
//! is converted at it, and the operator's commands act on the plant or are refused.

use flexdamp_control::rig_io::{IoScaling, RawReading};
use flexdamp_model::config::RigConfig;
use flexdamp_msg::SimCommand;
use flexdamp_sim::plant::TruthPlant;
use flexdamp_sim::rig::{SimCommandError, SimEvent, SimRig};

const T0: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;

fn cfg() -> RigConfig {
    RigConfig::paper()
}

fn code(cfg: &RigConfig, volts: f64) -> i32 {
    IoScaling::from_config(cfg).dac_code(volts)
}

#[test]
fn watchdog_trips_at_last_write_plus_timeout_and_not_before() {
    let cfg = cfg();
    let wd = (cfg.deployment.dac_watchdog_s * 1e9) as u64;
    let drive = code(&cfg, 3.0);
    let mut rig = SimRig::new(&cfg, 0.0, 7, T0).unwrap();
    // No write yet: the amplifier is at 0 V and has nothing to time out.
    rig.advance_to(T0 + 3 * wd);
    assert_eq!(rig.watchdog_trips(), 0);
    let t_write = T0 + 3 * wd;
    rig.on_dac_write(drive, t_write);
    rig.advance_to(t_write + wd);
    assert_eq!(rig.watchdog_trips(), 0, "tripped at the timeout itself");
    assert!(rig.plant().dac_voltage_v() > 2.9);
    rig.advance_to(t_write + wd + 1);
    assert_eq!(rig.watchdog_trips(), 1, "not tripped past the timeout");
    assert!(rig.watchdog_active());
    assert_eq!(rig.plant().dac_voltage_v(), 0.0);
    assert_eq!(rig.truth(t_write + wd + 1).watchdog_trips, 1);
    // A write rearms it: refreshed within the timeout, it does not trip.
    let t = t_write + wd + 1;
    rig.on_dac_write(drive, t);
    rig.on_dac_write(drive, t + wd - 1);
    rig.advance_to(t + wd + MS);
    assert_eq!(rig.watchdog_trips(), 1);
    assert!(!rig.watchdog_active());
}

/// rig-sim descheduled for longer than the timeout: the output fell to 0 V at the timeout,
/// inside the interval simulated at once, not when the simulator woke.
#[test]
fn watchdog_trip_inside_a_long_gap_happens_at_the_timeout_instant() {
    let cfg = cfg();
    let wd = (cfg.deployment.dac_watchdog_s * 1e9) as u64;
    let drive = code(&cfg, 4.0);
    let mut rig = SimRig::new(&cfg, 0.0, 7, T0).unwrap();
    rig.on_dac_write(drive, T0);
    rig.advance_to(T0 + wd + 37 * MS);
    assert_eq!(rig.watchdog_trips(), 1);

    let mut reference = TruthPlant::new(&cfg, 0.0, 7).unwrap();
    reference.write_dac(drive);
    reference.advance(wd as f64 * 1e-9);
    reference.write_dac(code(&cfg, 0.0));
    reference.advance((37 * MS) as f64 * 1e-9);
    assert_eq!(
        rig.plant().joint_angle_rad(),
        reference.joint_angle_rad(),
        "the drive stopped at another instant than last write + timeout"
    );
    // And the plant did move under the drive: the comparison above is not of two rests.
    assert!(reference.joint_angle_rad().abs() > 1e-4);
}

#[test]
fn a_late_latch_is_interpolated_between_stored_conversions() {
    let cfg = cfg();
    let mut rig = SimRig::new(&cfg, 0.0, 3, T0).unwrap();
    rig.on_dac_write(code(&cfg, 6.0), T0);
    let a = rig.record_conversion(T0 + 10 * MS);
    let b = rig.record_conversion(T0 + 14 * MS);
    assert!(
        b.encoder_counts - a.encoder_counts >= 4,
        "the joint moves between the two conversions: {a:?} {b:?}"
    );
    let simulated_to = rig.plant_ns();
    // Asked at T0 + 11 ms, handled at T0 + 15 ms: a quarter of the way from a to b.
    rig.advance_to(T0 + 15 * MS);
    let r = rig.on_latch(T0 + 11 * MS, T0 + 15 * MS);
    let lerp = |x: f64, y: f64| (x + 0.25 * (y - x)).round();
    assert_eq!(
        r,
        RawReading {
            encoder_counts: lerp(a.encoder_counts as f64, b.encoder_counts as f64) as i64,
            torque_counts: lerp(a.torque_counts as f64, b.torque_counts as f64) as i32,
        }
    );
    assert!(simulated_to <= rig.plant_ns(), "the plant was rewound");
    // Later than every stored conversion but already simulated: the newest stored one.
    assert_eq!(rig.on_latch(T0 + 14 * MS + 500_000, T0 + 15 * MS), b);
}

#[test]
fn a_latch_for_an_instant_not_yet_simulated_is_converted_at_that_instant() {
    let cfg = cfg();
    let drive = code(&cfg, 5.0);
    let mut rig = SimRig::new(&cfg, 0.0, 11, T0).unwrap();
    rig.on_dac_write(drive, T0);
    let r = rig.on_latch(T0 + 3 * MS, T0 + 5 * MS);
    assert_eq!(rig.plant_ns(), T0 + 3 * MS, "converted at another instant");

    let mut reference = TruthPlant::new(&cfg, 0.0, 11).unwrap();
    reference.write_dac(drive);
    reference.advance((3 * MS) as f64 * 1e-9);
    assert_eq!(r, reference.read_sensors());

    // An instant past `now` is not simulated ahead.
    let _ = rig.on_latch(T0 + 9 * MS, T0 + 5 * MS);
    assert_eq!(rig.plant_ns(), T0 + 3 * MS);
}

#[test]
fn a_payload_change_keeps_the_state() {
    let cfg = cfg();
    let mut rig = SimRig::new(&cfg, 0.0, 5, T0).unwrap();
    for k in 0..15 {
        rig.on_dac_write(code(&cfg, 4.0), T0 + k * 10 * MS);
    }
    rig.advance_to(T0 + 150 * MS);
    assert!(!rig.watchdog_active());
    let before = rig.truth(T0 + 150 * MS);
    let speed = rig.plant().joint_speed_rad_s();
    assert!(speed.abs() > 1e-3, "moving when the payload changes");
    let mut unchanged = rig.clone();
    let ev = rig
        .on_command(&SimCommand {
            kind: flexdamp_msg::SimCommandKind::AddedMass as u32,
            value: 0.06,
            ..Default::default()
        })
        .unwrap();
    assert_eq!(
        ev,
        SimEvent::PayloadChanged {
            added_mass_kg: 0.06
        }
    );
    assert_eq!(rig.added_mass_kg(), 0.06);
    let after = rig.truth(T0 + 150 * MS);
    assert_eq!(after.angle_rad, before.angle_rad);
    assert_eq!(after.sim_time_s, before.sim_time_s);
    assert_eq!(after.dac_v, before.dac_v);
    assert_eq!(after.dac_writes, before.dac_writes);
    assert_eq!(rig.plant().joint_speed_rad_s(), speed);
    // The new payload is on the beam: its first mode is slower than the unloaded one's.
    let (loaded, unloaded) = (half_period_ms(&mut rig), half_period_ms(&mut unchanged));
    assert!(loaded > unloaded + 10, "{loaded} ms vs {unloaded} ms");
}

/// The time (ms) between two zero crossings of the tip after a strike, once the joint has come
/// to rest: half a period of the beam's first mode, which the payload sets.
fn half_period_ms(rig: &mut SimRig) -> u64 {
    let t = rig.plant_ns() + 2_000 * MS;
    rig.advance_to(t);
    rig.on_command(&SimCommand {
        kind: flexdamp_msg::SimCommandKind::Strike as u32,
        value: 0.2,
        ..Default::default()
    })
    .unwrap();
    let mut crossings = [0u64; 2];
    let mut found = 0;
    let mut sign = 0.0;
    for k in 1..2_000 {
        rig.advance_to(t + k * MS);
        let s = rig.plant().tip_deflection_m().signum();
        if sign != 0.0 && s != sign {
            crossings[found] = k;
            found += 1;
            if found == 2 {
                return crossings[1] - crossings[0];
            }
        }
        sign = s;
    }
    panic!("the struck tip did not oscillate");
}

#[test]
fn a_strike_moves_the_tip() {
    let cfg = cfg();
    let mut struck = SimRig::new(&cfg, 0.0, 9, T0).unwrap();
    let mut quiet = SimRig::new(&cfg, 0.0, 9, T0).unwrap();
    let ev = struck
        .on_command(&SimCommand {
            kind: flexdamp_msg::SimCommandKind::Strike as u32,
            value: 0.5,
            ..Default::default()
        })
        .unwrap();
    assert_eq!(ev, SimEvent::Struck { impulse_n_s: 0.5 });
    struck.advance_to(T0 + 20 * MS);
    quiet.advance_to(T0 + 20 * MS);
    let d = struck.plant().tip_deflection_m() - quiet.plant().tip_deflection_m();
    assert!(d.abs() > 1e-3, "the strike moved the tip by {d} m");
}

#[test]
fn unknown_or_invalid_commands_are_refused_with_a_reason() {
    let cfg = cfg();
    let mut rig = SimRig::new(&cfg, 0.0, 9, T0).unwrap();
    rig.advance_to(T0 + 10 * MS);
    let before = rig.truth(T0 + 10 * MS);
    let refuse = |rig: &mut SimRig, kind, value| {
        rig.on_command(&SimCommand {
            kind,
            value,
            ..Default::default()
        })
        .unwrap_err()
    };
    let e = refuse(&mut rig, 99, 1.0);
    assert!(matches!(e, SimCommandError::Unknown { kind: 99 }), "{e:?}");
    assert!(e.to_string().contains("99"), "{e}");
    const STRIKE: u32 = flexdamp_msg::SimCommandKind::Strike as u32;
    let e = refuse(&mut rig, STRIKE, f64::NAN);
    assert!(
        matches!(
            e,
            SimCommandError::InvalidValue { kind, .. } if kind == STRIKE
        ),
        "{e:?}"
    );
    let e = refuse(
        &mut rig,
        flexdamp_msg::SimCommandKind::AddedMass as u32,
        -0.1,
    );
    assert!(matches!(e, SimCommandError::Payload(_)), "{e:?}");
    assert!(e.to_string().contains("added_mass_kg"), "{e}");
    assert_eq!(rig.added_mass_kg(), 0.0);
    let after = rig.truth(T0 + 10 * MS);
    assert_eq!(
        (after.angle_rad, after.tip_deflection_m, after.sim_time_s),
        (before.angle_rad, before.tip_deflection_m, before.sim_time_s)
    );
}

#[test]
fn injected_torque_faults_change_the_reading_and_never_the_plant() {
    let cfg = cfg();
    let per_count = IoScaling::from_config(&cfg).nm_per_count;
    let mut faulty = SimRig::new(&cfg, 0.0, 9, T0).unwrap();
    let mut good = SimRig::new(&cfg, 0.0, 9, T0).unwrap();
    let cmd =
        |rig: &mut SimRig, kind, value| rig.on_command(&SimCommand::new(kind, value)).unwrap();
    for rig in [&mut faulty, &mut good] {
        cmd(rig, flexdamp_msg::SimCommandKind::Strike, 0.05);
    }
    let read = |rig: &mut SimRig, ms: u64| rig.record_conversion(T0 + ms * MS).torque_counts;
    // Same seed, same instants: the same readings until a fault.
    assert_eq!(read(&mut faulty, 5), read(&mut good, 5));
    cmd(
        &mut faulty,
        flexdamp_msg::SimCommandKind::TorqueSignFlip,
        0.0,
    );
    let (f, g) = (read(&mut faulty, 10), read(&mut good, 10));
    assert!(g != 0 && f == -g, "sign flip: {f} against {g}");
    cmd(
        &mut faulty,
        flexdamp_msg::SimCommandKind::ClearSensorFaults,
        0.0,
    );
    cmd(&mut faulty, flexdamp_msg::SimCommandKind::TorqueBias, 0.2);
    let (f, g) = (read(&mut faulty, 15), read(&mut good, 15));
    assert_eq!(f - g, (0.2 / per_count).round() as i32);
    cmd(
        &mut faulty,
        flexdamp_msg::SimCommandKind::ClearSensorFaults,
        0.0,
    );
    cmd(&mut faulty, flexdamp_msg::SimCommandKind::TorqueStuck, 0.0);
    let held = read(&mut faulty, 20);
    assert_eq!(held, read(&mut good, 20));
    let later: Vec<i32> = (21..60).map(|ms| read(&mut faulty, ms)).collect();
    assert!(
        later.iter().all(|&c| c == held),
        "stuck at {held}: {later:?}"
    );
    let moving: Vec<i32> = (21..60).map(|ms| read(&mut good, ms)).collect();
    assert!(moving.iter().any(|&c| c != held));
    // The plant is the same beam throughout.
    assert_eq!(
        faulty.truth(T0 + 60 * MS).tip_deflection_m,
        good.truth(T0 + 60 * MS).tip_deflection_m
    );
    // A bias beyond the sensor's range, or not finite, is refused.
    for v in [f64::NAN, 1e3] {
        let e = faulty
            .on_command(&SimCommand {
                kind: flexdamp_msg::SimCommandKind::TorqueBias as u32,
                value: v,
                ..Default::default()
            })
            .unwrap_err();
        assert!(matches!(e, SimCommandError::InvalidValue { .. }), "{e:?}");
    }
    cmd(
        &mut faulty,
        flexdamp_msg::SimCommandKind::ClearSensorFaults,
        0.0,
    );
    assert_eq!(read(&mut faulty, 61), read(&mut good, 61));
}

/// The rig converting on the loop's grid, against a reference rig stepped to the same
/// instants by hand: same seed, same writes at the same instants, one conversion each.
#[test]
fn grid_conversions_equal_the_plant_at_the_grid_instant_ahead_of_it_or_after_a_late_write() {
    let cfg = cfg();
    let grid = (1e9 / cfg.model.sample_rate_hz).round() as u64;
    let t0 = 1000 * grid;
    let mut rig = SimRig::new(&cfg, 0.0, 9, t0).unwrap();
    let mut reference = SimRig::new(&cfg, 0.0, 9, t0).unwrap();
    for r in [&mut rig, &mut reference] {
        r.on_command(&SimCommand {
            kind: flexdamp_msg::SimCommandKind::Strike as u32,
            value: 0.05,
            ..Default::default()
        })
        .unwrap();
    }
    // Nothing is due before the first grid instant without a write.
    assert_eq!(rig.next_grid_ns(), t0 + grid);
    assert!(rig.convert_on_grid(t0 + grid / 2, None).is_none());
    // Sample 1000's answer arrives 0.3 periods after it: the conversion at t₁₀₀₁ is known at
    // once, before t₁₀₀₁, and equals the plant there with the DAC held.
    let (t_w, code) = (t0 + 3 * grid / 10, code(&cfg, 2.0));
    rig.on_dac_write(code, t_w);
    let (t_n, raw) = rig.convert_on_grid(t_w, Some(1000)).expect("known ahead");
    assert_eq!(t_n, t0 + grid);
    reference.on_dac_write(code, t_w);
    reference.advance_to(t0 + grid);
    let expected = reference.record_conversion(t0 + grid);
    assert_eq!(raw, expected);
    assert_ne!(raw.torque_counts, 0, "the strike shows in the torque");
    // Converted once: nothing more is due until the next instant.
    assert!(rig.convert_on_grid(t0 + grid, Some(1000)).is_none());
    // Sample 1001's answer is late: it arrives after t₁₀₀₂. The conversion at t₁₀₀₂ comes
    // due first, with the DAC still at the old value, as on a card converting on its clock.
    let t_late = t0 + 2 * grid + grid / 10;
    let (t_n, raw) = rig.convert_on_grid(t_late, None).expect("due");
    assert_eq!(t_n, t0 + 2 * grid);
    reference.advance_to(t0 + 2 * grid);
    assert_eq!(raw, reference.record_conversion(t0 + 2 * grid));
    rig.on_dac_write(code, t_late);
    reference.on_dac_write(code, t_late);
    // After a stall of several periods, the newest instant due.
    let t_stall = t0 + 7 * grid + grid / 3;
    let (t_n, raw) = rig.convert_on_grid(t_stall, None).expect("due");
    assert_eq!(t_n, t0 + 7 * grid);
    reference.advance_to(t0 + 7 * grid);
    assert_eq!(raw, reference.record_conversion(t0 + 7 * grid));
    // The truth is stamped with the plant's own instant, even when it ran ahead.
    assert_eq!(rig.truth(t0).t_ns, rig.plant_ns());
}
