//! The rig PC's service (issue 16): the unit `rig install --systemd` writes passes
//! `systemd-analyze verify`, and the supervisor speaks the notify protocol on a real
//! `NOTIFY_SOCKET` (a unix datagram socket this test binds): READY once the loop runs,
//! STATUS with the mode, WATCHDOG from its own tick — none while it is stopped (SIGSTOP),
//! which is what lets systemd restart a hung supervisor — and STOPPING at `rig down`.

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};
use tests::TestDeployment;

#[test]
fn the_unit_that_rig_install_writes_verifies() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("unit", |_| {});
    let deployment = dep.deployment_file("");
    let units = dep.dir.join("units");
    let out = dep.rig(&[
        "install",
        "--systemd",
        "--prefix",
        units.to_str().unwrap(),
        "--config",
        deployment.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let path = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.contains("Restart=on-failure") && text.contains("Type=notify"),
        "{text}"
    );
    let v = std::process::Command::new("systemd-analyze")
        .args(["verify", &path])
        .output()
        .expect("systemd-analyze (systemd's own tools)");
    let err = String::from_utf8_lossy(&v.stderr);
    let file = std::path::Path::new(&path)
        .file_name()
        .unwrap()
        .to_string_lossy();
    // verify exits 0 on a bad setting too, naming the file and line on stderr: both count.
    assert!(
        v.status.success() && !err.contains(file.as_ref()),
        "systemd-analyze verify {path}: {err}"
    );
    // A unit with a wrong setting is caught the same way (the check can fail).
    let bad = units.join("flexdamp-rig-bad.service");
    std::fs::write(&bad, text.replace("KillMode=mixed", "KillMode=bogus")).unwrap();
    let v = std::process::Command::new("systemd-analyze")
        .args(["verify", bad.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&v.stderr).contains("flexdamp-rig-bad.service"));
}

/// Every datagram that arrives within `window`.
fn collect(sock: &UnixDatagram, window: Duration) -> Vec<String> {
    let mut out = Vec::new();
    let end = Instant::now() + window;
    let mut buf = [0u8; 4096];
    while Instant::now() < end {
        sock.set_read_timeout(Some(
            end.saturating_duration_since(Instant::now())
                .max(Duration::from_millis(1)),
        ))
        .unwrap();
        if let Ok(n) = sock.recv(&mut buf) {
            out.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
    }
    out
}

fn count(msgs: &[String], line: &str) -> usize {
    msgs.iter().filter(|m| m.lines().any(|l| l == line)).count()
}

#[test]
fn the_supervisor_says_ready_pings_the_watchdog_and_stops_pinging_when_hung() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("sdn", |_| {});
    let deployment = dep.deployment_file("");
    let sock_path = dep.dir.join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    // WatchdogSec=1s: a ping every 0.5 s.
    dep.spawn_rig_as_service(
        &[
            "up",
            "--config",
            deployment.to_str().unwrap(),
            "--keep-running",
        ],
        &[
            ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "1000000"),
        ],
    );
    // READY within the start-up, with a STATUS naming the mode.
    let mut msgs = Vec::new();
    let t = Instant::now();
    while count(&msgs, "READY=1") == 0 && t.elapsed() < Duration::from_secs(30) {
        msgs.extend(collect(&sock, Duration::from_millis(200)));
    }
    assert_eq!(count(&msgs, "READY=1"), 1, "{msgs:?}\n{}", dep.logs());
    assert!(
        msgs.iter()
            .any(|m| m.lines().any(|l| l.starts_with("STATUS=mode "))),
        "{msgs:?}"
    );
    // Pinging: about 6 in 3 s (the machine may stall; at least 3).
    let running = collect(&sock, Duration::from_secs(3));
    let pings = count(&running, "WATCHDOG=1");
    assert!(pings >= 3, "{pings} pings in 3 s: {running:?}");
    assert_eq!(count(&running, "READY=1"), 0, "READY twice: {running:?}");
    // Hung (SIGSTOP): silence. Then resumed: pings again.
    dep.signal("rig", libc::SIGSTOP);
    let _ = collect(&sock, Duration::from_millis(100)); // what was in flight
    let stopped = collect(&sock, Duration::from_secs(2));
    dep.signal("rig", libc::SIGCONT);
    assert_eq!(
        count(&stopped, "WATCHDOG=1"),
        0,
        "pinged while stopped: {stopped:?}"
    );
    let resumed = collect(&sock, Duration::from_secs(2));
    assert!(count(&resumed, "WATCHDOG=1") >= 1, "{resumed:?}");
    // rig down: STOPPING.
    let out = dep.rig(&["down", "--config", deployment.to_str().unwrap()]);
    assert!(out.status.success());
    let last = collect(&sock, Duration::from_secs(2));
    assert!(count(&last, "STOPPING=1") == 1, "{last:?}");
    assert!(dep.wait_output("rig", Duration::from_secs(30)).is_some());
}
