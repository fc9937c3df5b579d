//! Live controller swap across processes (issue 6): a new estimator-proc instance in shadow,
//! the switch at a sample boundary, real SIGKILL of the shadow, 20 swaps in a row.

use flexdamp_model::presets::preset_design;
use flexdamp_msg::operator::SwapPhase;
use flexdamp_msg::{ActuatorStatus, ControlCommand, Heartbeat, SimTruth, SupervisorState};
use flexdamp_msg::{RigMode, Source};
use recorder::Recording;
use std::path::Path;
use std::process::Command;
use std::time::Duration;
use tests::{stalled_between, TestDeployment};

/// The active instance id (ids start at a base of the supervisor's own).
fn active(dep: &TestDeployment, deployment: &Path) -> u64 {
    dep.status(deployment)
        .unwrap()
        .active_controller
        .instance_id
}

fn down(dep: &mut TestDeployment, deployment: &Path) -> Recording {
    let rec = dep.down(deployment);
    let left = dep.leftovers();
    assert!(left.is_empty(), "left behind: {left:?}");
    rec
}

#[test]
fn swap_during_damping_is_bumpless_and_the_vibration_keeps_settling() {
    let _serial = tests::serial();
    // A VM stall after the switch disturbs the settling (the amplifier's watchdog drops the
    // output, the estimator coasts): such a run is repeated, up to 3 runs.
    for attempt in 1..=4 {
        if swap_once(attempt, attempt == 4) {
            return;
        }
        eprintln!("run {attempt}: the machine stalled around the switch; again");
    }
}

/// One run; returns false if a stall made a check meaningless (and `last` is not set).
fn swap_once(attempt: u32, last: bool) -> bool {
    let mut dep = TestDeployment::new(&format!("swp{attempt}x"), |_| {});
    let deployment = dep.start_supervisor("controller = \"lqr-tuned\"");
    let cfg = deployment.to_str().unwrap().to_string();
    let first = active(&dep, &deployment);
    let second = first + 1;
    let out = dep.rig(&["impulse", "--impulse", "0.05", "--config", &cfg]);
    assert!(out.status.success());
    // To the H∞ central controller: its worst-case terms run in the real estimator-proc.
    let out = dep.rig(&["swap", "--controller", "hinf-robust", "--config", &cfg]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "swap failed: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(&format!("switched to instance {second} (hinf-robust)")),
        "{stdout}"
    );
    let s = dep.status(&deployment).unwrap();
    assert_eq!(s.active_controller.instance_id, second);
    assert_eq!(s.active_controller.controller, "hinf-robust");
    assert_eq!(s.swaps.len(), 1, "swap history: {s:#?}");
    assert!(s.swap.is_none());
    std::thread::sleep(Duration::from_millis(2500));
    let rec = down(&mut dep, &deployment);

    let limit = dep.cfg.voltage_limit_v();
    let at = rec
        .all::<SupervisorState>()
        .unwrap()
        .iter()
        .map(|s| s.instance_switch_seq)
        .find(|&s| s != 0)
        .expect("a scheduled switch");
    let applied: std::collections::BTreeMap<u64, (f64, u64, Result<Source, u32>)> = rec
        .all::<ActuatorStatus>()
        .unwrap()
        .iter()
        .map(|a| (a.seq, (a.applied_v, a.instance_id, a.source())))
        .collect();
    let period_ns = (1e9 / dep.cfg.model.sample_rate_hz) as u64;
    let t_switch = at * period_ns;
    let stalled = stalled_between(
        &rec,
        t_switch - 3 * period_ns,
        t_switch + 1_100_000_000,
        period_ns,
    );
    let measurable = [at, at - 1, at - 2].iter().all(|s| applied.contains_key(s));
    if !measurable && !last {
        // The loop missed a period next to the switch: nothing to measure.
        return false;
    }
    let (u0, by, src) = applied[&at];
    if (by, src) != (second, Ok(Source::Controller)) && stalled && !last {
        // The machine stalled at the switch and the actuator's deadline action answered the
        // switch sample: the transfer cannot be judged in this run.
        return false;
    }
    assert_eq!((by, src), (second, Ok(Source::Controller)), "sample {at}");
    let (u1, by1, _) = applied[&(at - 1)];
    assert_eq!(
        by1, first,
        "the old instance answered the sample before the switch"
    );
    let (u2, _, _) = applied[&(at - 2)];
    let (jump, before) = ((u0 - u1).abs(), (u1 - u2).abs());
    eprintln!("switch at sample {at}: jump {jump:.4} V, step before {before:.4} V");
    assert!(
        jump - before <= 0.05 * limit,
        "jump {jump} V exceeds the step before ({before} V) by more than 5 % of {limit} V"
    );
    let unanswered = rec.samples_without_dac_write().unwrap();
    assert!(unanswered.is_empty(), "{unanswered:?}");
    // After the switch only the new instance drives the DAC.
    let late_old = applied
        .range(at..)
        .filter(|(_, (_, i, s))| *s == Ok(Source::Controller) && *i != second)
        .count();
    assert_eq!(late_old, 0);
    // The vibration keeps settling: the tip's amplitude in the last half second is well below
    // its amplitude just after the switch.
    let tip: Vec<(u64, f64)> = rec
        .decoded::<SimTruth>()
        .unwrap()
        .iter()
        .map(|(t, s)| (*t, s.tip_deflection_m.abs()))
        .collect();
    let peak = |a: u64, b: u64| {
        tip.iter()
            .filter(|(t, _)| *t >= a && *t < b)
            .map(|p| p.1)
            .fold(0.0_f64, f64::max)
    };
    let after = peak(t_switch, t_switch + 300_000_000);
    let later = peak(t_switch + 800_000_000, t_switch + 1_100_000_000);
    eprintln!("tip after the switch {after:.4} m, 0.8 s later {later:.4} m");
    let settling = later < 0.5 * after.max(2e-3);
    if !settling && stalled && !last {
        // A stall re-excites the beam (the amplifier's watchdog drops the output mid-swing).
        return false;
    }
    assert!(
        settling,
        "tip {after} m after the switch, {later} m 0.8 s later (stalled: {stalled})"
    );
    true
}

#[test]
fn a_swap_to_an_invalid_design_is_refused_before_any_process_starts() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("swbad", |_| {});
    let good = preset_design(&dep.cfg, "h2-tuned").unwrap();
    let mut unstable = good.clone();
    unstable.k *= -50.0;
    let mut nan = good.clone();
    nan.l[(1, 0)] = f64::NAN;
    let mut wrong = good.clone();
    wrong.k = nalgebra::DMatrix::zeros(1, 3);
    let mut files = Vec::new();
    for (name, d, expect) in [
        ("unstable", &unstable, "unstable"),
        ("nan", &nan, "non-finite"),
        ("wrong", &wrong, "shape"),
    ] {
        let p = dep.dir.join(format!("{name}.design"));
        d.save(&p).unwrap();
        files.push((p, expect));
    }
    let garbage = dep.dir.join("garbage.design");
    std::fs::write(&garbage, b"not a design").unwrap();
    files.push((garbage, "not a design file"));
    let deployment = dep.start_supervisor("");
    let cfg = deployment.to_str().unwrap().to_string();
    let first = active(&dep, &deployment);
    for (path, expect) in &files {
        let out = dep.rig(&["swap", "--design", path.to_str().unwrap(), "--config", &cfg]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "accepted {}", path.display());
        assert!(err.contains(expect), "{}: {err}", path.display());
    }
    let out = dep.rig(&["swap", "--controller", "fastest", "--config", &cfg]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("fastest"));
    let s = dep.status(&deployment).unwrap();
    let estimators: Vec<_> = s.estimators().collect();
    assert_eq!(estimators.len(), 1, "a process was started: {s:#?}");
    assert_eq!(estimators[0].instance_id, first);
    assert_eq!(s.active_controller.instance_id, first);
    assert!(s.swaps.is_empty());
    let rec = down(&mut dep, &deployment);
    let started: std::collections::BTreeSet<u64> = rec
        .all::<Heartbeat>()
        .unwrap()
        .iter()
        .filter(|h| h.kind() == Some(flexdamp_msg::ProcessKind::Estimator))
        .map(|h| h.instance_id)
        .collect();
    assert_eq!(
        started.len(),
        1,
        "an estimator was started for a refused swap: instances {started:?}"
    );
}

#[test]
fn sigkill_of_the_new_instance_in_shadow_leaves_the_old_one_in_control() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("swkill", |_| {});
    // A long shadow phase (5 s of samples before ready), so the test can kill it in shadow.
    let deployment = dep.start_supervisor("swap_ready_samples = 1000\nswap_timeout_s = 30.0");
    let cfg = deployment.to_str().unwrap().to_string();
    let first = active(&dep, &deployment);
    let rig = tests::binary("rig");
    let cfg2 = cfg.clone();
    let swap = std::thread::spawn(move || {
        Command::new(rig)
            .args(["swap", "--controller", "lqr-tuned", "--config", &cfg2])
            .output()
            .unwrap()
    });
    let s = dep
        .wait_status(&deployment, Duration::from_secs(10), |s| {
            s.swap
                .as_ref()
                .is_some_and(|sw| sw.phase == SwapPhase::Shadow)
                && s.processes
                    .iter()
                    .any(|p| p.instance_id == first + 1 && p.heartbeat_age_ms.is_some())
        })
        .expect("a swap in its shadow phase");
    let shadow_pid = s
        .processes
        .iter()
        .find(|p| p.instance_id == first + 1)
        .unwrap()
        .pid as i32;
    // SAFETY: kill(2) on the shadow estimator (a grandchild of this test).
    unsafe {
        libc::kill(shadow_pid, libc::SIGKILL);
    }
    let t_kill = flexdamp_runtime::rt::now_ns();
    let out = swap.join().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the swap reported success");
    assert!(
        err.contains("abandoned") && err.contains("before the switch"),
        "{err}"
    );
    let s = dep.status(&deployment).unwrap();
    assert_eq!(s.active_controller.instance_id, first);
    assert_eq!(s.mode, RigMode::Damping);
    let est = s.estimators().count();
    assert_eq!(
        est, 1,
        "the dead shadow is still listed or restarted: {s:#?}"
    );
    std::thread::sleep(Duration::from_millis(500));
    let rec = down(&mut dep, &deployment);
    let unanswered = rec.samples_without_dac_write().unwrap();
    assert!(unanswered.is_empty(), "{unanswered:?}");
    // Instance 1 answered every sample around the kill: no safe action, nothing from 2.
    let around: Vec<(u64, Result<Source, u32>)> = rec
        .all::<ActuatorStatus>()
        .unwrap()
        .iter()
        .filter(|a| a.t_sample_ns > t_kill - 500_000_000 && a.t_sample_ns < t_kill + 500_000_000)
        .map(|a| (a.instance_id, a.source()))
        .collect();
    assert!(!around.is_empty());
    let others = around
        .iter()
        .filter(|(i, s)| *s == Ok(Source::Controller) && *i != first)
        .count();
    assert_eq!(others, 0, "the shadow's commands were applied");
    let safe = around
        .iter()
        .filter(|(_, s)| *s != Ok(Source::Controller))
        .count();
    // A VM stall can make the actuator's own deadline run out; the kill itself must not.
    let period_ns = (1e9 / dep.cfg.model.sample_rate_hz) as u64;
    if !stalled_between(&rec, t_kill - 500_000_000, t_kill + 500_000_000, period_ns) {
        assert_eq!(safe, 0, "safe actions around the kill");
    }
}

#[test]
fn twenty_swaps_in_a_row_miss_no_update_and_leak_nothing() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("sw20", |_| {});
    let out = dep.rig(&["bench", "swap", "--swaps", "20", "--json"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    eprintln!(
        "request → switch p50 {} max {} ms; jump over the step before: max {} V",
        v["request_to_switch_ms"]["p50"],
        v["request_to_switch_ms"]["max"],
        v["jump_over_previous_step_v"]["max"]
    );
    assert_eq!(v["switched"], 20);
    // A switch next to a period the loop itself missed (a VM stall) cannot be measured.
    let measured = v["switches"].as_array().unwrap().len() as u64;
    assert_eq!(measured + v["switches_unmeasured"].as_u64().unwrap(), 20);
    assert!(measured >= 15, "{measured} switches measured");
    // At each switch sample the new instance drives the DAC — never the old one. The one
    // excuse is timing: the new instance's command for that sample came after the actuator's
    // deadline (it was descheduled), or the loop itself missed periods there; then the
    // actuator's own deadline action (instance 0) answered it.
    let rec = Recording::read(Path::new(v["recording"].as_str().unwrap())).unwrap();
    let period_ns = (1e9 / dep.cfg.model.sample_rate_hz) as u64;
    let deadline_ns = (dep.cfg.deployment.command_deadline_s * 1e9) as u64;
    for j in v["switches"].as_array().unwrap() {
        let (seq, to) = (
            j["seq"].as_u64().unwrap(),
            j["to_instance"].as_u64().unwrap(),
        );
        let applied = j["applied_instance"].as_u64().unwrap();
        if applied == to {
            continue;
        }
        assert_eq!(applied, 0, "switch {j}: applied by instance {applied}");
        let late = rec.all::<ControlCommand>().unwrap().iter().any(|c| {
            c.seq == seq && c.instance_id == to && c.t_published_ns > c.t_sample_ns + deadline_ns
        });
        let t = seq * period_ns;
        assert!(
            late || stalled_between(&rec, t - 10 * period_ns, t + 10 * period_ns, period_ns),
            "switch {j}: the new instance's command was on time (or absent) and the loop did \
             not stall, yet the actuator answered with its deadline action"
        );
    }
    assert_eq!(v["missed_updates"], 0);
    assert_eq!(
        v["false_alarms"], 0,
        "the runtime monitors tripped on good presets"
    );
    assert!(v["processes_left_running"].as_array().unwrap().is_empty());
    assert!(v["leftover_files"].as_array().unwrap().is_empty());
    // Bumpless: at every switch the new instance answered, the voltage steps no more than it
    // did the sample before, within 5 % of the limit. (A switch sample the deadline action
    // answered, excused above, is the watchdog's output, not a transfer.)
    let limit = v["voltage_limit_v"].as_f64().unwrap();
    let by_new: Vec<&serde_json::Value> = v["switches"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|j| j["applied_instance"] == j["to_instance"])
        .collect();
    assert!(
        !by_new.is_empty(),
        "no switch was answered by the new instance"
    );
    for j in by_new {
        let excess = j["jump_v"].as_f64().unwrap() - j["before_v"].as_f64().unwrap();
        assert!(excess <= 0.05 * limit, "switch {j}: not bumpless");
    }
}
