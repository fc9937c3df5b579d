//! The loop outlives its supervisor (real processes, real signals, real shared memory):
//! SIGKILL of `rig up` during damping after a strike leaves every loop process running, past
//! `orphan_hold_s` too (the loop then holds safe on its own, damping kept while healthy); a
//! new `rig up --keep-running` on the same deployment adopts it — the same pids, the same
//! instance, no safe action, one recording — and `rig move` and `rig swap` work on it.

use flexdamp_msg::{ActuatorStatus, RigMode, Source, SupervisorState};
use std::time::Duration;
use tests::TestDeployment;

/// Whether `pid` is a live process (not a zombie that nobody reaped yet).
fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the command name's closing parenthesis.
        Ok(stat) => stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state != "Z" && state != "X"),
        Err(_) => false,
    }
}

#[test]
fn a_killed_supervisor_leaves_the_loop_running_and_a_new_one_adopts_it() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("adopt", |_| {});
    let deployment = dep.start_supervisor("orphan_hold_s = 1.0\n");
    let cfg = deployment.to_str().unwrap();
    dep.wait_status(&deployment, Duration::from_secs(5), |s| {
        s.latency_us.p50 > 0.0
    })
    .expect("a running loop");
    dep.rig_ok(&deployment, &["impulse"]);
    std::thread::sleep(Duration::from_millis(300));
    let before = dep.status(&deployment).expect("status before the kill");
    assert_eq!(before.mode, RigMode::Damping);
    assert!(!before.adopted);

    dep.signal("rig", libc::SIGKILL);
    // Twice the orphan hold with no supervisor.
    std::thread::sleep(Duration::from_millis(2500));
    for p in &before.processes {
        assert!(
            alive(p.pid),
            "{} (pid {}) did not outlive its supervisor\n{}",
            p.name,
            p.pid,
            dep.logs()
        );
    }

    dep.spawn_rig(&["up", "--config", cfg, "--keep-running"]);
    let after = dep
        .wait_status(&deployment, Duration::from_secs(20), |s| {
            s.adoption
                .as_ref()
                .is_some_and(|a| a.without_supervisor_s.is_some())
        })
        .unwrap_or_else(|| panic!("no adoption\n{}", dep.logs()));
    assert!(after.adopted);
    assert_ne!(after.supervisor_pid, before.supervisor_pid);
    let pids = |s: &flexdamp_msg::operator::StatusReport| {
        let mut v: Vec<(String, u32)> = s
            .processes
            .iter()
            .map(|p| (p.name.clone(), p.pid))
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        pids(&after),
        pids(&before),
        "the same processes, none restarted"
    );
    assert_eq!(
        after.active_controller.instance_id,
        before.active_controller.instance_id
    );
    assert_eq!(
        after.mode,
        RigMode::Damping,
        "damping kept: it stayed healthy"
    );
    let a = after.adoption.clone().unwrap();
    assert!(a.restarted.is_empty(), "{a:?}");
    assert!(
        a.orphaned,
        "past orphan_hold_s the loop held safe on its own: {a:?}"
    );
    assert!(
        a.without_supervisor_s.unwrap() >= 2.0,
        "{:?}",
        a.without_supervisor_s
    );

    // The adopted loop is this supervisor's: a move, then a live swap.
    dep.rig_ok(&deployment, &["move", "--to", "30"]);
    dep.wait_status(&deployment, Duration::from_secs(10), |s| {
        s.mode == RigMode::Damping && (s.setpoint_deg - 30.0).abs() < 1e-6
    })
    .expect("the move ended in damping");
    dep.rig_ok(&deployment, &["swap", "--controller", "lqr-tuned"]);
    let swapped = dep.status(&deployment).expect("status after the swap");
    assert_eq!(swapped.active_controller.controller, "lqr-tuned");

    let rec = dep.down(&deployment);
    // One recording for the whole run, the kill and the takeover included, and the loop
    // never stopped: every state after the first damping damps or moves (no OFF, no
    // SAFE_HOLD), and the DAC was never driven to 0 V before the shutdown's OFF.
    let states = rec.all::<SupervisorState>().expect("states");
    let first_damping = states
        .iter()
        .position(|s| RigMode::from_wire(s.mode) == RigMode::Damping)
        .expect("damping");
    let off = states
        .iter()
        .position(|s| RigMode::from_wire(s.mode) == RigMode::Off && s.revision > 1)
        .unwrap_or(states.len());
    for s in &states[first_damping..off] {
        let m = RigMode::from_wire(s.mode);
        assert!(
            m == RigMode::Damping || m == RigMode::Pd,
            "revision {} of pid {}: {m:?}",
            s.revision,
            s.supervisor_pid
        );
    }
    let t_damping = states[first_damping].t_published_ns;
    // The shutdown's OFF also answers, with 0 V, a sample taken just before it whose answer
    // was still due (within the command deadline, later on a stalled machine): the window
    // ends 50 ms before the OFF.
    let t_off = states
        .get(off)
        .map_or(u64::MAX, |s| s.t_published_ns.saturating_sub(50_000_000));
    let zero = rec
        .all::<ActuatorStatus>()
        .expect("statuses")
        .into_iter()
        .filter(|s| s.t_sample_ns > t_damping && s.t_sample_ns < t_off)
        .filter(|s| s.source() == Ok(Source::Zero))
        .count();
    assert_eq!(zero, 0, "0 V written while the loop ran");
    assert!(dep.leftovers().is_empty(), "{:?}", dep.leftovers());
}
