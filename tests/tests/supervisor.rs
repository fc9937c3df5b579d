//! The supervisor across processes (issue 5): `rig up` launching the real processes over real
//! iceoryx2 shared memory, the operator commands over request-response, real SIGKILL and
//! SIGSTOP, and the MCAP recording read back with the `mcap` crate.

use flexdamp_msg::operator::ProcessState;
use flexdamp_msg::Source;
use flexdamp_msg::{ActuatorStatus, ControlCommand, Heartbeat, SensorSample, SimTruth};
use flexdamp_msg::{EventKind, RigMode};
use recorder::{topics, FoxgloveLog, RecorderSummary, Recording};
use std::path::Path;
use std::time::Duration;
use tests::{stalled_between, TestDeployment};

/// `rig up --duration 3 --json` on the test's deployment, with `extra` arguments; its report.
/// The run must succeed and its shutdown sweep nothing.
fn rig_up_json(dep: &TestDeployment, extra: &[&str]) -> serde_json::Value {
    let deployment = dep.deployment_file("");
    let mut args = vec!["up", "--config", deployment.to_str().unwrap()];
    args.extend_from_slice(extra);
    args.extend(["--duration", "3", "--json"]);
    let out = dep.rig(&args);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "rig up {extra:?} failed: {stdout}\n{stderr}\n{}",
        dep.logs()
    );
    // Nothing was killed: the shutdown's sweep for services a process killed mid-cleanup
    // left must find none (the supervisor's own ports are closed before it looks).
    assert!(
        !stderr.contains("killed mid-cleanup left"),
        "a clean rig up {extra:?} swept services at its shutdown:\n{stderr}"
    );
    serde_json::from_str(&stdout).expect("rig up --json")
}

#[test]
fn rig_up_runs_the_experiment_records_every_sample_and_leaves_nothing() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("up", |_| {});
    let doc = rig_up_json(&dep, &[]);
    let transitions: Vec<&str> = doc["run"]["transitions"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|t| t.as_str())
        .collect();
    assert!(
        transitions
            .iter()
            .any(|t| t.contains("pd → damping (the move ended)")),
        "no automatic switch to damping: {transitions:?}"
    );
    assert_eq!(
        doc["settling"]["settled"], true,
        "the tip did not settle: {doc:#}"
    );
    let live = doc["settling_s"].as_f64().unwrap();
    let pd = doc["pd_alone_settling_s"].as_f64().unwrap();
    eprintln!("settling: live {live:.2} s, PD alone {pd:.2} s");
    assert!(doc["run"]["leftover_files"].as_array().unwrap().is_empty());
    // The default run is a good one: a fallback of the runtime monitors is a false alarm.
    assert_eq!(
        doc["run"]["fallbacks"],
        serde_json::json!([]),
        "false alarm"
    );
    let left = dep.leftovers();
    assert!(
        left.is_empty(),
        "left behind after a clean shutdown: {left:?}"
    );

    // The recording: every sample sensor-proc published, in order.
    let (file, rec) = dep.recording();
    assert_eq!(doc["recording"].as_str().unwrap(), file.to_str().unwrap());
    let seqs: Vec<u64> = rec
        .all::<SensorSample>()
        .unwrap()
        .iter()
        .map(|s| s.seq)
        .collect();
    assert!(seqs.len() > 400, "{} samples recorded", seqs.len());
    assert!(
        seqs.windows(2).all(|w| w[1] > w[0]),
        "sample sequence numbers out of order"
    );
    let sensor_last = rec
        .all::<Heartbeat>()
        .unwrap()
        .into_iter()
        .rfind(|h| h.kind() == Some(flexdamp_msg::ProcessKind::Sensor))
        .expect("sensor-proc's heartbeats");
    assert_eq!(
        seqs.len() as u64,
        sensor_last.loops,
        "the recording holds every sample sensor-proc published"
    );
    assert_eq!(sensor_last.last_seq, *seqs.last().unwrap());
    // The holes in the numbering are exactly the periods sensor-proc itself missed.
    let holes: u64 = seqs.windows(2).map(|w| w[1] - w[0] - 1).sum();
    assert_eq!(holes, sensor_last.missed);
    let summary = *rec
        .all::<RecorderSummary>()
        .unwrap()
        .last()
        .expect("summary");
    assert_eq!(summary.write_errors, 0);
    // The recording says what ran, carries the run's configuration, and is compressed.
    let run = rec.run.as_ref().expect("the recording's `run` metadata");
    assert_eq!(run.controller, "h2-tuned");
    assert_eq!(run.added_mass_g, 0.0, "the default deployment adds no mass");
    assert_eq!(run.deployment_prefix, dep.cfg.deployment.prefix);
    assert_eq!(run.version, env!("CARGO_PKG_VERSION"));
    assert!(
        run.started_unix_s > 1.7e9 && run.started_monotonic_ns > 0,
        "{run:?}"
    );
    assert_eq!(rec.attachments, ["rig.toml", "deployment.toml"]);
    // Every channel's schema requires its fields and allows no other.
    assert!(rec.schemas.len() >= 9, "{:?}", rec.schemas.keys());
    for (topic, text) in &rec.schemas {
        let v: serde_json::Value = serde_json::from_str(text).unwrap();
        if topic == topics::LOG {
            assert_eq!(v["title"], "foxglove.Log");
        }
        assert!(
            v["required"].as_array().is_some_and(|r| !r.is_empty()),
            "{topic}: {text}"
        );
        assert_eq!(v["additionalProperties"], false, "{topic}");
    }
    // Every supervisor event is also a foxglove.Log, stamped with the wall clock (the
    // processes' own warnings, if any, are the other logs).
    let events = rec.all::<recorder::EventRecord>().unwrap();
    let logs: Vec<FoxgloveLog> = rec
        .all::<FoxgloveLog>()
        .unwrap()
        .into_iter()
        .filter(|l| l.name == "supervisor")
        .collect();
    assert!(
        events.len() > 3 && logs.len() == events.len(),
        "{} events, {} logs",
        events.len(),
        logs.len()
    );
    for (l, e) in logs.iter().zip(&events) {
        assert!(l.timestamp.sec as f64 > 1.7e9, "{l:?}");
        assert!([2, 3].contains(&l.level) && l.message == e.text, "{l:?}");
    }
    assert!(
        !rec.chunk_compression.is_empty() && rec.chunk_compression.iter().all(|c| c == "lz4"),
        "{:?}",
        rec.chunk_compression
    );
    // Every mode transition is recorded.
    for t in &transitions {
        assert!(
            rec.event_time(t).is_some(),
            "transition {t:?} not in the recording"
        );
    }
    // Voltage never beyond the limit.
    let limit = dep.cfg.voltage_limit_v();
    for a in rec.all::<ActuatorStatus>().unwrap() {
        assert!(a.applied_v.abs() <= limit + 1e-9);
    }

    // plot and export work on it.
    let figs = dep.dir.join("figs");
    let out = dep.rig(&[
        "plot",
        file.to_str().unwrap(),
        "--out",
        figs.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(figs.join("live_vs_pd.png").metadata().unwrap().len() > 10_000);
    let csv = dep.dir.join("csv");
    let out = dep.rig(&[
        "export",
        file.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sensor_csv = std::fs::read_to_string(csv.join("rig_sensor.csv")).unwrap();
    assert_eq!(sensor_csv.lines().count(), seqs.len() + 1);
}

#[test]
fn a_command_with_no_supervisor_says_so_and_fails() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("nosup", |_| {});
    let deployment = dep.deployment_file("");
    for args in [
        vec!["status"],
        vec!["mode", "damping"],
        vec!["move", "--to", "10"],
        vec!["impulse"],
        vec!["kill", "estimator-proc"],
    ] {
        let mut a = args.clone();
        a.extend(["--config", deployment.to_str().unwrap()]);
        let out = dep.rig(&a);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "{args:?} succeeded with no supervisor"
        );
        assert!(
            err.contains("no supervisor is running") && err.trim().lines().count() == 1,
            "{args:?}: {err}"
        );
    }
    // `rig down` with nothing to stop has nothing to do, and says so (a unit's ExecStop may
    // run it after everything stopped).
    let out = dep.rig(&["down", "--config", deployment.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("nothing of deployment"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(dep.leftovers().is_empty(), "{:?}", dep.leftovers());
}

/// `rig down`, or SIGTERM to `rig up` (as Ctrl-C would be): the supervisor exits, in order
/// (the DAC at 0 V before rig-sim stops), leaving no file of the deployment.
fn shut_down(dep: &mut TestDeployment, deployment: &Path, by_signal: bool) {
    if by_signal {
        dep.signal("rig", libc::SIGTERM);
    } else {
        let out = dep.rig(&["down", "--config", deployment.to_str().unwrap()]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = dep.wait_output("rig", Duration::from_secs(30));
    assert!(stdout.is_some(), "rig up did not exit");
    let left = dep.leftovers();
    assert!(left.is_empty(), "left behind: {left:?}");
    let (_, rec) = dep.recording();
    let last_truth = *rec.all::<SimTruth>().unwrap().last().expect("truth");
    assert_eq!(
        last_truth.dac_v, 0.0,
        "the amplifier was not at 0 V when the rig stopped"
    );
}

#[test]
fn status_reports_the_deployment_and_sigkill_of_the_estimator_recovers() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("kill", |_| {});
    let deployment = dep.start_supervisor("");
    let s = dep
        .wait_status(&deployment, Duration::from_secs(5), |s| {
            s.latency_us.p50 > 0.0
        })
        .expect("status with latencies");
    assert_eq!(s.processes.len(), 5);
    for p in &s.processes {
        assert!(p.pid > 0);
        assert_eq!(p.state, ProcessState::Running, "{p:?}");
        assert_eq!(p.restarts, 0);
    }
    for l in [s.latency_us.p50, s.latency_us.p99, s.latency_us.max] {
        assert!(l > 0.0, "{:?}", s.latency_us);
    }
    let rate = s.loop_rate_hz;
    assert!(rate > 50.0 && rate < 400.0, "loop rate {rate}");
    // Instance ids start at a base of this supervisor's own (its pid in the high bits).
    let first = s.active_controller.instance_id;
    assert!(first >= 1);
    assert_eq!(s.active_controller.controller, "h2-tuned");

    let out = dep.rig(&[
        "kill",
        "estimator-proc",
        "--config",
        deployment.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = dep.wait_status(&deployment, Duration::from_secs(10), |s| {
        s.mode == RigMode::Damping && s.active_controller.instance_id == first + 1
    });
    assert!(s.is_some(), "no recovery after SIGKILL\n{}", dep.logs());
    let s = s.unwrap();
    let est = s.estimators().next().unwrap();
    assert_eq!(est.restarts, 1);
    std::thread::sleep(Duration::from_millis(500));
    shut_down(&mut dep, &deployment, false);

    let (_, rec) = dep.recording();
    let t_kill = rec.event_time_of(EventKind::Operator).expect("kill event");
    let t_back = rec
        .state_time(|st| st.active_instance == first + 1)
        .expect("recovery: the restarted instance active");
    check_safe_then_recovered(&dep, &rec, t_kill, t_back, first + 1);
}

/// After the fault at `t_fault`: every sample answered (no sample without a DAC write), the
/// safe hold within 2 samples, the new instance in control after recovery, and damping back
/// within 1 s (asserted when the machine did not stall in that window).
fn check_safe_then_recovered(
    dep: &TestDeployment,
    rec: &Recording,
    t_fault: u64,
    t_back: u64,
    new_instance: u64,
) {
    let period_ns = (1e9 / dep.cfg.model.sample_rate_hz) as u64;
    let statuses: Vec<ActuatorStatus> = rec
        .all::<ActuatorStatus>()
        .unwrap()
        .into_iter()
        .filter(|a| a.seq != 0)
        .collect();
    let after: Vec<&ActuatorStatus> = statuses
        .iter()
        .filter(|a| a.t_sample_ns > t_fault)
        .collect();
    let first_seq = after[0].seq;
    let first_safe = after
        .iter()
        .find(|a| a.source() != Ok(Source::Controller))
        .expect("a safe action after the fault");
    let safe_seq = first_safe.seq;
    assert!(
        safe_seq <= first_seq + 2,
        "safe action at sample {safe_seq}, {} samples after the fault",
        safe_seq - first_seq
    );
    // No sample without a DAC write (up to the shutdown, which stops actuator-proc first).
    let unanswered = rec.samples_without_dac_write().unwrap();
    assert!(
        unanswered.len() <= 2,
        "samples without a DAC write: {unanswered:?}"
    );
    // After recovery, only the new instance's commands are applied.
    let wrong: Vec<u64> = statuses
        .iter()
        .filter(|a| a.t_sample_ns > t_back)
        .filter(|a| a.source() == Ok(Source::Controller))
        .map(|a| a.instance_id)
        .filter(|&i| i != new_instance)
        .collect();
    assert!(
        wrong.is_empty(),
        "commands of other instances applied: {wrong:?}"
    );
    let recovery_s = (t_back - t_fault) as f64 * 1e-9;
    eprintln!("fault → damping again: {recovery_s:.3} s");
    if !stalled_between(rec, t_fault, t_back, period_ns) {
        assert!(recovery_s < 1.0, "damping resumed after {recovery_s:.3} s");
    } else {
        assert!(recovery_s < 5.0, "damping resumed after {recovery_s:.3} s");
    }
}

#[test]
fn sigstop_of_the_estimator_is_a_failure_and_sigcont_gives_no_second_controller() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("stop", |_| {});
    let deployment = dep.start_supervisor("");
    let s = dep.status(&deployment).unwrap();
    let first = s.active_controller.instance_id;
    let old_pid = s.estimators().next().unwrap().pid as i32;
    // SAFETY: kill(2) on the estimator's pid (a grandchild of this test).
    unsafe {
        libc::kill(old_pid, libc::SIGSTOP);
    }
    let t_stop = flexdamp_runtime::rt::now_ns();
    let s = dep.wait_status(&deployment, Duration::from_secs(10), |s| {
        s.mode == RigMode::Damping && s.active_controller.instance_id == first + 1
    });
    assert!(s.is_some(), "no recovery after SIGSTOP\n{}", dep.logs());
    // SAFETY: as above; the old process must be gone or, if not, harmless.
    unsafe {
        libc::kill(old_pid, libc::SIGCONT);
    }
    std::thread::sleep(Duration::from_millis(800));
    shut_down(&mut dep, &deployment, true);
    let (_, rec) = dep.recording();
    assert!(
        rec.event_time_of(EventKind::Hung).is_some(),
        "the hang was not detected as such"
    );
    let t_back = rec
        .state_time(|st| st.active_instance == first + 1)
        .expect("recovery event");
    // The old instance never published again after the recovery.
    let late_old: usize = rec
        .decoded::<ControlCommand>()
        .unwrap()
        .iter()
        .filter(|(t, c)| c.instance_id == first && *t > t_back)
        .count();
    assert_eq!(late_old, 0, "the stopped instance published after SIGCONT");
    check_safe_then_recovered(&dep, &rec, t_stop, t_back, first + 1);
}

#[test]
fn operator_commands_move_strike_and_switch_modes() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("ops", |_| {});
    let deployment = dep.start_supervisor("");
    let cfg = deployment.to_str().unwrap().to_string();
    let ok = |dep: &TestDeployment, args: &[&str]| {
        let mut a: Vec<&str> = args.to_vec();
        a.extend(["--config", &cfg]);
        let out = dep.rig(&a);
        assert!(
            out.status.success(),
            "rig {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    ok(&dep, &["move", "--to", "10", "--time", "0.4"]);
    let s = dep.wait_status(&deployment, Duration::from_secs(5), |s| {
        s.mode == RigMode::Damping && (s.setpoint_deg - 10.0).abs() < 1e-9
    });
    assert!(s.is_some(), "the move to 10° did not end in damping");
    // A shaped move needs a confident payload estimate, which damping after every move does
    // not give (the beam stops ringing within a cycle or two): refused with the reason.
    let out = dep.rig(&["move", "--to", "10", "--shaper", "zvd", "--config", &cfg]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no payload estimate to shape the move for"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Let the damping settle the move's vibration, so the strike's own is seen.
    std::thread::sleep(Duration::from_millis(1500));
    ok(&dep, &["impulse", "--impulse", "0.05"]);
    std::thread::sleep(Duration::from_millis(300));
    ok(&dep, &["mode", "hold"]);
    let held = dep.wait_status(&deployment, Duration::from_secs(2), |s| {
        s.mode == RigMode::SafeHold
    });
    assert!(held.is_some());
    ok(&dep, &["mode", "damping"]);
    let damping = dep.wait_status(&deployment, Duration::from_secs(2), |s| {
        s.mode == RigMode::Damping
    });
    assert!(damping.is_some());
    // Bad operator input is refused with the reason, and changes nothing.
    let out = dep.rig(&["mode", "fast", "--config", &cfg]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected off, pd, damping or hold"));
    let out = dep.rig(&["move", "--to", "500", "--config", &cfg]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected within ±180°"));
    let out = dep.rig(&["kill", "nonsense", "--config", &cfg]);
    assert!(!out.status.success());
    // A new payload on the running rig (issue 17's `rig payload`); a mass out of range is
    // refused with its value.
    ok(&dep, &["payload", "--add-g", "150"]);
    let s = dep.status(&deployment).unwrap();
    assert_eq!(s.added_mass_g, 150.0);
    let out = dep.rig(&["payload", "--add-g", "5000", "--config", &cfg]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("5000 g: expected 0 to 2000 g"));
    assert_eq!(dep.status(&deployment).unwrap().added_mass_g, 150.0);
    std::thread::sleep(Duration::from_millis(300));
    shut_down(&mut dep, &deployment, false);
    let (_, rec) = dep.recording();
    for needle in [
        "operator: move to 10.00°",
        "operator: impulse 0.05",
        "mode damping → safe_hold (operator)",
        "mode safe_hold → damping (operator)",
        "operator: payload 150 g",
    ] {
        assert!(rec.event_time(needle).is_some(), "{needle:?} not recorded");
    }
    // The strike reached the beam: the tip's speed jumps (an impulse changes the velocity at
    // once), well beyond the speeds of the vibration just before.
    let t_hit = rec.event_time("operator: impulse").unwrap();
    let tip: Vec<(u64, f64)> = rec
        .decoded::<SimTruth>()
        .unwrap()
        .iter()
        .map(|(t, s)| (*t, s.tip_deflection_m))
        .collect();
    let speed = |from: u64, to: u64| {
        tip.windows(2)
            .filter(|w| w[0].0 >= from && w[1].0 < to && w[1].0 > w[0].0)
            .map(|w| ((w[1].1 - w[0].1) / ((w[1].0 - w[0].0) as f64 * 1e-9)).abs())
            .fold(0.0_f64, f64::max)
    };
    let before = speed(t_hit - 250_000_000, t_hit);
    let after = speed(t_hit, t_hit + 60_000_000);
    assert!(
        after > 1.5 * before.max(0.01),
        "tip speed {before} m/s before, {after} m/s after the strike"
    );
}

/// Issue 14: the loop at 1 kHz from one command, the presets designed for it; the live tip
/// settles within 25 % of the offline experiment at 1 kHz (a run that met a machine stall
/// in the damping phase is held only to settling at all).
#[test]
fn rig_up_at_1_khz_settles_like_the_offline_experiment_at_1_khz() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("up1k", |_| {});
    let doc = rig_up_json(&dep, &["--rate", "1000"]);
    assert_eq!(doc["settling"]["settled"], true, "not settled: {doc:#}");
    let live = doc["settling_s"].as_f64().unwrap();
    let mut cfg = dep.cfg.clone();
    cfg.model.sample_rate_hz = 1000.0;
    let d = flexdamp_model::presets::preset_design(&cfg, "h2-tuned").unwrap();
    let offline = flexdamp_sim::experiment::run(&cfg, Some(&d), 0.0, 1)
        .unwrap()
        .settling
        .unwrap()
        .seconds;
    let rec = Recording::read(Path::new(doc["recording"].as_str().unwrap())).unwrap();
    let samples: Vec<(u64, u64)> = rec
        .all::<SensorSample>()
        .unwrap()
        .iter()
        .map(|s| (s.seq, s.t_sample_ns))
        .collect();
    let (first, last) = (
        samples.first().copied().unwrap_or_default(),
        samples.last().copied().unwrap_or_default(),
    );
    let span = last.0.saturating_sub(first.0);
    assert!(
        span > 2500,
        "the loop ran at 1 kHz: {span} sample numbers over the run"
    );
    eprintln!("settling at 1 kHz: live {live:.3} s, offline {offline:.3} s");
    let stalled = stalled_between(&rec, first.1, last.1, 1_000_000);
    if !stalled {
        assert!(
            (live - offline).abs() <= 0.25 * offline,
            "live {live:.3} s against offline {offline:.3} s at 1 kHz"
        );
    }
    assert!(doc["run"]["leftover_files"].as_array().unwrap().is_empty());
}

/// `rig export` and `rig plot` refuse a file that is not a recording, before writing anything:
/// a text file, an empty file and random bytes each give a non-zero exit and one line naming
/// the file and what it begins with.
#[test]
fn a_file_that_is_not_a_recording_is_refused_by_export_and_plot() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("notrec", |_| {});
    let random: Vec<u8> = (0..8192u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 11) as u8)
        .collect();
    for (name, bytes) in [
        ("text.txt", b"this is not a recording\n".to_vec()),
        ("empty.mcap", Vec::new()),
        ("random.mcap", random),
    ] {
        let file = dep.dir.join(name);
        std::fs::write(&file, &bytes).unwrap();
        let out_dir = dep.dir.join(format!("{name}.out"));
        for cmd in ["export", "plot"] {
            let flag = if cmd == "export" { "--csv" } else { "--out" };
            let out = dep.rig(&[cmd, file.to_str().unwrap(), flag, out_dir.to_str().unwrap()]);
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(!out.status.success(), "rig {cmd} {name} succeeded: {err}");
            assert!(
                err.contains("is not an MCAP recording") && err.contains(name),
                "rig {cmd} {name}: {err}"
            );
            assert!(
                !out_dir.exists(),
                "rig {cmd} {name} wrote {}",
                out_dir.display()
            );
        }
    }
}

/// A row of `rig export`'s `restarts.csv`.
#[derive(Debug, serde::Deserialize)]
struct RestartRow {
    before: String,
    after: String,
    last_seq: u64,
    next_seq: u64,
    samples_missing: u64,
    gap_s: f64,
    why: String,
}

/// The columns of `rig_sensor.csv` this test reads.
#[derive(Debug, serde::Deserialize)]
struct SensorRow {
    seq: u64,
}

#[test]
fn a_run_whose_recorder_is_killed_is_one_export_and_one_figure_with_the_gap_annotated() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("reckill", |_| {});
    let deployment = dep.start_supervisor("");
    // Killed once its file holds samples (it writes its chunk out every second).
    let first = dep.dir.join("runs");
    let holds_samples = || {
        std::fs::read_dir(&first)
            .ok()
            .and_then(|rd| rd.flatten().map(|e| e.path()).max())
            .and_then(|run| Recording::read_partial(&run.join("recording.mcap")).ok())
            .is_some_and(|r| r.topic(topics::SENSOR).next().is_some())
    };
    let start = std::time::Instant::now();
    while !holds_samples() {
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "recording.mcap holds no sample after 15 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let s = dep.status(&deployment).expect("status");
    let recorder = s
        .processes
        .iter()
        .find(|p| p.name == "recorder")
        .expect("a recorder");
    // SAFETY: kill(2) on the recorder the supervisor started for this test's deployment.
    unsafe {
        libc::kill(recorder.pid as i32, libc::SIGKILL);
    }
    let first_pid = recorder.pid;
    // Restarted, and recording again: its heartbeat counts the records it wrote.
    let s = dep.wait_status(&deployment, Duration::from_secs(15), |s| {
        s.processes.iter().any(|p| {
            p.name == "recorder"
                && p.pid != first_pid
                && p.restarts == 1
                && p.state == ProcessState::Running
                && p.loops > 1000
        })
    });
    assert!(
        s.is_some(),
        "the recorder was not restarted\n{}",
        dep.logs()
    );
    let out = dep.rig(&["down", "--config", deployment.to_str().unwrap()]);
    assert!(out.status.success());
    assert!(dep.wait_output("rig", Duration::from_secs(30)).is_some());
    let run = std::fs::read_dir(dep.dir.join("runs"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .max()
        .expect("a run folder");
    assert!(run.join("recording-1.mcap").exists());
    let run_arg = run.to_str().unwrap();

    // One export of the whole run, the restart in restarts.csv and on stderr.
    let csv_dir = dep.dir.join("csv");
    let out = dep.rig(&["export", run_arg, "--csv", csv_dir.to_str().unwrap()]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(
        stdout.contains("restarts.csv (1 rows)"),
        "{stdout}\n{stderr}"
    );
    assert!(
        stderr.contains("recording.mcap was cut short")
            && stderr.contains("recorder restarted between recording.mcap and recording-1.mcap"),
        "{stderr}"
    );
    let restarts: Vec<RestartRow> = csv::Reader::from_path(csv_dir.join("restarts.csv"))
        .unwrap()
        .deserialize()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    let r = &restarts[0];
    assert_eq!(
        (r.before.as_str(), r.after.as_str()),
        ("recording.mcap", "recording-1.mcap")
    );
    assert!(
        r.why.contains("SIGKILL") && r.why.contains("cut short"),
        "{r:?}"
    );
    assert!(r.next_seq > r.last_seq + 1 && r.gap_s > 0.0, "{r:?}");
    assert_eq!(r.samples_missing, r.next_seq - r.last_seq - 1);
    let seqs: Vec<u64> = csv::Reader::from_path(csv_dir.join("rig_sensor.csv"))
        .unwrap()
        .deserialize::<SensorRow>()
        .map(|row| row.unwrap().seq)
        .collect();
    // No sample twice, none out of order; the hole is the restart's.
    assert!(
        seqs.windows(2).all(|w| w[1] > w[0]),
        "a sample exported twice or out of order"
    );
    let jump = seqs
        .windows(2)
        .max_by_key(|w| w[1] - w[0])
        .expect("samples");
    assert_eq!((jump[0], jump[1]), (r.last_seq, r.next_seq));
    // The typed reader of the folder agrees.
    let rec = Recording::read(&run).unwrap();
    assert_eq!(rec.parts.len(), 2);
    assert!(rec.parts[0].truncated && !rec.parts[1].truncated);
    assert_eq!(rec.restarts.len(), 1);
    assert_eq!(rec.restarts[0].samples_missing, r.samples_missing);
    let typed: Vec<u64> = rec
        .all::<SensorSample>()
        .unwrap()
        .iter()
        .map(|s| s.seq)
        .collect();
    assert_eq!(typed, seqs);

    // One figure of the whole run, the gap marked on it.
    let figs = dep.dir.join("figs");
    let out = dep.rig(&["plot", run_arg, "--out", figs.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(figs.join("live_vs_pd.png").exists());
    assert!(
        stdout.contains("marked on it:")
            && stdout.contains(&format!("{} samples missing", r.samples_missing)),
        "{stdout}"
    );
}
