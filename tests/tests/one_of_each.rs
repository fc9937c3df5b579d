//! One loop has one clock, one DAQ and one actuator (issue 13): a second copy of sensor-proc,
//! rig-sim or actuator-proc, started by hand with the running deployment's configuration,
//! refuses to start, names the deployment and the process that holds the role, and the
//! running loop is not disturbed. Real processes, real iceoryx2.

use flexdamp_msg::ActuatorStatus;
use flexdamp_msg::Source;
use std::process::Command;
use std::time::{Duration, Instant};
use tests::{stalled_between, TestDeployment};

#[test]
fn a_second_copy_of_a_loop_process_refuses_to_start() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("one", |_| {});
    let deployment = dep.start_supervisor("");
    let s = dep.status(&deployment).unwrap();
    let rig_toml = std::path::Path::new(&s.run_dir).join("rig.toml");
    let t0 = flexdamp_runtime::rt::now_ns();
    for role in ["sensor-proc", "rig-sim", "actuator-proc"] {
        let owner = s.running(role).expect("the role's process").pid;
        let mut child = Command::new(tests::binary(role))
            .args(["--config", rig_toml.to_str().unwrap()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let start = Instant::now();
        let status = loop {
            if let Some(st) = child.try_wait().unwrap() {
                break Some(st);
            }
            if start.elapsed() > Duration::from_secs(10) {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut err = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
        let status = status.unwrap_or_else(|| panic!("a second {role} kept running: {err}"));
        assert!(!status.success(), "a second {role} started: {err}");
        assert!(
            err.contains(&format!("already runs {role} (pid {owner})"))
                && err.contains(&dep.cfg.deployment.prefix)
                && err.contains("refusing"),
            "{role}: {err}"
        );
    }
    let t1 = flexdamp_runtime::rt::now_ns();
    // The deployment is untouched: the same processes, no restart.
    let after = dep.status(&deployment).unwrap();
    for role in ["sensor-proc", "rig-sim", "actuator-proc"] {
        assert_eq!(
            after.running(role).unwrap().pid,
            s.running(role).unwrap().pid
        );
        assert_eq!(after.running(role).unwrap().restarts, 0);
    }
    let out = dep.rig(&["down", "--config", deployment.to_str().unwrap()]);
    assert!(out.status.success());
    assert!(dep.wait_output("rig", Duration::from_secs(30)).is_some());
    let (_, rec) = dep.recording();
    let period_ns = (1e9 / dep.cfg.model.sample_rate_hz) as u64;
    if !stalled_between(&rec, t0, t1, period_ns) {
        let safe = rec
            .all::<ActuatorStatus>()
            .unwrap()
            .iter()
            .filter(|a| (t0..t1).contains(&a.t_sample_ns))
            .filter(|a| a.source() != Ok(Source::Controller))
            .count();
        assert_eq!(
            safe, 0,
            "the running loop answered samples with its safe action"
        );
    }
    let left = dep.leftovers();
    assert!(left.is_empty(), "left behind: {left:?}");
}
