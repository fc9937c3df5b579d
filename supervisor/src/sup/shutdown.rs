//! The order of a shutdown and how one process is stopped: SIGTERM, a grace period, then
//! SIGKILL. actuator-proc goes first (its last act writes 0 V, before anything it depends on
//! stops), the recorder last (it records the others' last words).

use flexdamp_msg::ProcessKind;
use std::process::{Child, ExitStatus};
use std::time::Duration;

/// Stopped in this order, before the recorder.
pub const ORDER_BEFORE_RECORDER: [ProcessKind; 4] = [
    ProcessKind::Actuator,
    ProcessKind::Estimator,
    ProcessKind::Sensor,
    ProcessKind::RigSim,
];
/// How long a process has to exit after SIGTERM (ms).
pub const GRACE_MS: u64 = 2000;
/// The recorder finishes its file: longer.
pub const RECORDER_GRACE_MS: u64 = 10_000;

/// SIGTERM, then SIGKILL if it has not exited within `grace_ms`; reaped either way. Returns
/// how it ended.
pub fn terminate(mut c: Child, grace_ms: u64, poll: Duration) -> Option<ExitStatus> {
    if let Some(pid) = rustix::process::Pid::from_raw(c.id() as i32) {
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
    }
    let deadline = std::time::Instant::now() + Duration::from_millis(grace_ms);
    loop {
        if let Ok(Some(st)) = c.try_wait() {
            return Some(st);
        }
        if std::time::Instant::now() > deadline {
            let _ = c.kill();
            return c.wait().ok();
        }
        std::thread::sleep(poll);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_actuator_stops_first_and_every_loop_process_is_stopped() {
        assert_eq!(ORDER_BEFORE_RECORDER[0], ProcessKind::Actuator);
        let mut all: Vec<_> = ORDER_BEFORE_RECORDER.to_vec();
        all.push(ProcessKind::Recorder);
        all.sort();
        let mut launched = ProcessKind::LAUNCH_ORDER.to_vec();
        launched.sort();
        assert_eq!(all, launched);
    }

    #[test]
    fn a_process_that_ignores_sigterm_is_killed_after_its_grace() {
        use std::io::BufRead;
        use std::os::unix::process::ExitStatusExt;
        // It says "ready" once SIGTERM is ignored (an ignored signal stays ignored across exec).
        let mut c = std::process::Command::new("sh")
            .args(["-c", "trap '' TERM; echo ready; exec sleep 30"])
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("sh starts");
        let mut line = String::new();
        std::io::BufReader::new(c.stdout.take().expect("piped"))
            .read_line(&mut line)
            .expect("reads");
        assert_eq!(line.trim(), "ready");
        let st = terminate(c, 100, Duration::from_millis(5)).expect("reaped");
        assert_eq!(st.signal(), Some(libc::SIGKILL));
        // One that stops on SIGTERM stops by it.
        let c = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .expect("sleep starts");
        let st = terminate(c, 10_000, Duration::from_millis(5)).expect("reaped");
        assert_eq!(st.signal(), Some(libc::SIGTERM));
    }
}
