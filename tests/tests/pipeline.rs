//! The real-time pipeline across processes (issue 4): rig-sim, sensor-proc, estimator-proc
//! and actuator-proc as separate OS processes over real iceoryx2 shared memory.

use flexdamp_model::presets::preset_design;
use flexdamp_msg::{ActuatorStatus, ControlCommand, SensorSample, SimTruth, Source};
use flexdamp_runtime::ipc::{pubsub, services, Domain};
use flexdamp_sim::experiment::run;
use flexdamp_sim::metrics::settling_time;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use tests::TestDeployment;

/// What the test process observed over IPC.
#[derive(Default)]
struct Observed {
    truth: Vec<SimTruth>,
    statuses: Vec<ActuatorStatus>,
    samples: Vec<SensorSample>,
    commands: Vec<ControlCommand>,
}

/// Subscribes to the deployment's services and records for `seconds`, calling `during` once
/// per millisecond with the time since the start (so a test can inject faults).
fn observe(
    dep: &mut TestDeployment,
    seconds: f64,
    mut during: impl FnMut(f64, &Observed, &mut TestDeployment) -> bool,
) -> Observed {
    let d = Domain::new(&dep.cfg.deployment).unwrap();
    let node = d.node("test-observer").unwrap();
    let truth = pubsub(&node, services::SIM_TRUTH)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let status = pubsub(&node, services::ACTUATOR)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let sample = pubsub(&node, services::SENSOR)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let cmd = pubsub(&node, services::COMMAND)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let mut obs = Observed::default();
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        while let Ok(Some(s)) = truth.receive() {
            obs.truth.push(*s);
        }
        while let Ok(Some(s)) = status.receive() {
            obs.statuses.push(*s);
        }
        while let Ok(Some(s)) = sample.receive() {
            obs.samples.push(*s);
        }
        while let Ok(Some(s)) = cmd.receive() {
            obs.commands.push(*s);
        }
        if !during(start.elapsed().as_secs_f64(), &obs, dep) {
            break;
        }
        std::thread::sleep(Duration::from_millis(4));
    }
    obs
}

/// The loop's processes without a supervisor (what these tests watch is the loop alone), in
/// the supervisor's launch order: the loop clock last, so that every subscriber is there for
/// the first sample.
fn start_all(dep: &mut TestDeployment, controller: &str) {
    use flexdamp_msg::ProcessKind as K;
    for kind in K::LAUNCH_ORDER {
        match kind {
            K::Recorder => {}
            K::Estimator => {
                dep.spawn(
                    kind.name(),
                    &["--controller", controller, "--instance", "1"],
                );
            }
            K::Sensor => {
                std::thread::sleep(Duration::from_millis(300));
                dep.spawn(kind.name(), &[]);
            }
            _ => {
                dep.spawn(kind.name(), &[]);
            }
        }
    }
}

/// Settling of the tip from the move's start (the first damping command minus the move time).
fn pipeline_settling(dep: &TestDeployment, obs: &Observed) -> Option<f64> {
    let switch = obs
        .commands
        .iter()
        .find(|c| c.law == flexdamp_msg::ControlLaw::Damping as u32)?
        .t_sample_ns;
    let t0 = switch.saturating_sub((dep.cfg.pd.move_duration_s * 1e9) as u64);
    let (t, s): (Vec<f64>, Vec<f64>) = obs
        .truth
        .iter()
        .filter(|x| x.t_ns >= t0)
        .map(|x| ((x.t_ns - t0) as f64 * 1e-9, x.tip_deflection_m))
        .unzip();
    let st = settling_time(&t, &s, 0.25, 0.05)?;
    st.settled.then_some(st.seconds)
}

/// Whether the machine stalled during a run: a gap of more than three periods between
/// samples, or a safe action (a command later than its deadline) after the move started.
fn machine_stalled(obs: &Observed, period_ns: u64) -> Option<String> {
    let gap = obs
        .samples
        .windows(2)
        .map(|w| w[1].t_sample_ns.saturating_sub(w[0].t_sample_ns))
        .max()
        .unwrap_or(0);
    let safe = obs
        .statuses
        .iter()
        .filter(|s| s.seq > 0 && s.source() != Ok(Source::Controller))
        .count();
    (gap > 3 * period_ns || safe > 0).then(|| {
        format!(
            "largest sample gap {} ms, {safe} safe actions",
            gap / 1_000_000
        )
    })
}

#[test]
fn pd_move_then_damping_settles_like_the_offline_experiment() {
    let _one_at_a_time = tests::serial();
    let offline = {
        let cfg = flexdamp_model::config::RigConfig::paper();
        let d = preset_design(&cfg, "h2-tuned").unwrap();
        run(&cfg, Some(&d), 0.0, 1)
            .unwrap()
            .settling
            .unwrap()
            .seconds
    };
    // This machine stalls for tens of milliseconds at random (its own single-process loop
    // shows p99.9 wake-ups of 50–100 ms); a stall in the damping phase holds a voltage for many
    // periods and kicks the payload, which a real rig would suffer too but which says nothing
    // about the pipeline. So: a run without a stall must settle within 25 % of the offline
    // time; a run with one is repeated (four runs at most); if every run stalled, the weaker
    // claim must still hold in each — the damping pipeline settles within the record.
    let pd_offline = run(&flexdamp_model::config::RigConfig::paper(), None, 0.0, 1)
        .unwrap()
        .settling
        .unwrap()
        .seconds;
    let mut attempt = 0;
    let (dep, obs, logs) = loop {
        attempt += 1;
        let mut dep = TestDeployment::new(&format!("pl{attempt}"), |_| {});
        start_all(&mut dep, "h2-tuned");
        let obs = observe(&mut dep, 5.0, |_, _, _| true);
        dep.stop();
        let logs = dep.logs();
        let period = (1e9 / dep.cfg.model.sample_rate_hz) as u64;
        let online = pipeline_settling(&dep, &obs);
        let close = online.is_some_and(|o| (o - offline).abs() <= 0.25 * offline);
        let stall = machine_stalled(&obs, period);
        match (close, stall) {
            (true, _) => break (dep, obs, logs),
            (false, None) => panic!(
                "pipeline settles in {online:?} s, offline {offline:.3} s, with no machine stall\n{logs}"
            ),
            (false, Some(why)) => {
                assert!(
                    online.is_some(),
                    "even with a machine stall ({why}) the damping pipeline must settle (PD alone: {pd_offline:.3} s)\n{logs}"
                );
                eprintln!("attempt {attempt}: settling {online:?} s vs offline {offline:.3} s after a machine stall ({why})");
                if attempt == 4 {
                    eprintln!("every run stalled: only the weaker claim (it settles) was checked");
                    break (dep, obs, logs);
                }
            }
        }
    };
    // Every sample gets exactly one DAC write (a controller command or the watchdog's action).
    let mut per_seq: BTreeMap<u64, usize> = BTreeMap::new();
    for s in &obs.statuses {
        *per_seq.entry(s.seq).or_default() += 1;
    }
    let seqs: Vec<u64> = obs.samples.iter().map(|s| s.seq).collect();
    assert!(seqs.len() > 500, "too few samples observed: {}", seqs.len());
    // Skip the edges of the observation window (a status may land after the window closes).
    for seq in &seqs[5..seqs.len() - 5] {
        assert_eq!(
            per_seq.get(seq).copied(),
            Some(1),
            "sample {seq}: DAC writes {:?}\n{logs}",
            per_seq.get(seq)
        );
    }
    let by_controller = obs
        .statuses
        .iter()
        .filter(|s| s.source() == Ok(Source::Controller))
        .count();
    assert!(
        by_controller as f64 > 0.9 * obs.statuses.len() as f64,
        "the controller, not the watchdog, drove the rig"
    );
    // rig-sim counted the writes too.
    let last = obs.truth.last().unwrap();
    assert!(last.dac_writes as usize >= obs.statuses.len() - 10);
    // The voltage never exceeded the limit.
    let limit = dep.cfg.voltage_limit_v();
    assert!(obs
        .statuses
        .iter()
        .all(|s| s.applied_v.abs() <= limit + 1e-9));
}

#[test]
fn sigkill_of_the_estimator_puts_the_actuator_into_safe_hold() {
    let _one_at_a_time = tests::serial();
    let mut dep = TestDeployment::new("kl", |_| {});
    start_all(&mut dep, "h2-tuned");
    let mut kill_seq: Option<u64> = None;
    let obs = observe(&mut dep, 4.5, |_, obs, dep| {
        // SIGKILL during damping, 1.5 s after the damping controller took over.
        if kill_seq.is_none() {
            if let (Some(first), Some(last)) = (
                obs.commands
                    .iter()
                    .find(|c| c.law == flexdamp_msg::ControlLaw::Damping as u32),
                obs.samples.last(),
            ) {
                if last.t_sample_ns > first.t_sample_ns + 1_500_000_000 {
                    kill_seq = Some(last.seq);
                    dep.signal("estimator-proc", libc::SIGKILL);
                }
            }
        }
        true
    });
    dep.stop();
    let logs = dep.logs();
    let kill_seq = kill_seq.unwrap_or_else(|| panic!("never reached damping\n{logs}"));
    // The last sample the controller answered, and what answered the ones after it.
    let last_ctrl = obs
        .statuses
        .iter()
        .filter(|s| s.source() == Ok(Source::Controller))
        .map(|s| s.seq)
        .max()
        .unwrap();
    assert!(
        last_ctrl >= kill_seq.saturating_sub(2),
        "controller stopped before the kill"
    );
    // seq 0 are actuator-proc's 0 V keep-alives while sensor data are stale (a stall of the
    // machine), which answer no sample.
    let after: Vec<&ActuatorStatus> = obs.statuses.iter().filter(|s| s.seq > last_ctrl).collect();
    assert!(after.len() > 100, "too few samples after the kill\n{logs}");
    // Within two periods: the first sample the controller no longer answers gets the safe action.
    let first_safe = after.iter().map(|s| s.seq).min().unwrap();
    assert!(
        first_safe <= last_ctrl + 2,
        "first safe action at sample {first_safe}, controller's last {last_ctrl}"
    );
    // Safe hold on the newest encoder sample; 0 V only where the sensor data went stale (a
    // stall of this machine of more than deployment.sensor_stale_s).
    assert!(after.iter().all(|s| s.source() != Ok(Source::Controller)));
    let held = after
        .iter()
        .filter(|s| s.source() == Ok(Source::SafeHold))
        .count();
    assert!(
        held as f64 >= 0.9 * after.len() as f64,
        "{held} of {} safe holds\n{logs}",
        after.len()
    );
    // Every sample after the kill still has its one DAC write.
    let mut seqs: Vec<u64> = after.iter().map(|s| s.seq).collect();
    seqs.sort();
    seqs.dedup();
    assert_eq!(seqs.len(), after.len(), "a sample written twice");
    // The joint stays where the hold found it, near its setpoint (40°). The hold holds the
    // position at takeover (a jump back to the setpoint would strike the payload), and the
    // damping controller may have left the joint a few degrees off its setpoint.
    let setpoint = dep.cfg.pd.move_angle_deg.to_radians();
    let t_kill = obs
        .samples
        .iter()
        .find(|s| s.seq == kill_seq)
        .map(|s| s.t_sample_ns)
        .unwrap();
    let after_kill: Vec<f64> = obs
        .truth
        .iter()
        .filter(|x| x.t_ns > t_kill)
        .map(|x| x.angle_rad)
        .collect();
    let at_kill = after_kill[0];
    let drift = after_kill
        .iter()
        .map(|a| (a - at_kill).abs())
        .fold(0.0_f64, f64::max);
    let off = after_kill
        .iter()
        .map(|a| (a - setpoint).abs())
        .fold(0.0_f64, f64::max);
    assert!(
        drift < 1f64.to_radians(),
        "the hold let the joint move {:.2}°",
        drift.to_degrees()
    );
    assert!(
        off < 6f64.to_radians(),
        "joint {:.2}° away from its setpoint after the kill",
        off.to_degrees()
    );
}
