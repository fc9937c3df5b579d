//! The rig PC's service (issue 16): the unit `rig install --systemd` writes passes
//! `systemd-analyze verify`, and the supervisor speaks the notify protocol on a real
//! `NOTIFY_SOCKET` (a unix datagram socket this test binds): READY once the loop runs,
//! STATUS with the mode, WATCHDOG from its own tick — none while it is stopped (SIGSTOP),
//! which is what lets systemd restart a hung supervisor — and STOPPING at `rig down`. The
//! unit is hardened (`systemd-analyze security` rates it), and the deployment runs as the
//! unit runs it: as its unprivileged user with only its capabilities, where a SIGKILL of the
//! supervisor (`KillMode=process`: the main process alone) leaves the loop to its successor.

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};
use tests::TestDeployment;

/// `rig install --systemd --prefix UNITS --config DEPLOYMENT`: the unit file it wrote.
fn install(
    dep: &TestDeployment,
    units: &std::path::Path,
    deployment: &std::path::Path,
) -> std::path::PathBuf {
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
    std::path::PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

#[test]
fn the_unit_that_rig_install_writes_verifies() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("unit", |_| {});
    let deployment = dep.deployment_file("");
    let units = dep.dir.join("units");
    let path = install(&dep, &units, &deployment).display().to_string();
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
    std::fs::write(&bad, text.replace("KillMode=process", "KillMode=bogus")).unwrap();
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

/// `systemd-analyze security --offline=true UNIT`'s overall exposure (0 safest, 10 unsafe),
/// read from the last line it prints ("Overall exposure level for NAME: 1.9 OK"): the JSON
/// form lists the settings but not the total.
fn exposure(unit: &std::path::Path) -> f64 {
    let out = std::process::Command::new("systemd-analyze")
        .args(["security", "--offline=true", unit.to_str().unwrap()])
        .output()
        .expect("systemd-analyze security");
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines()
        .find_map(|l| {
            l.split_once("Overall exposure level for ")?
                .1
                .split_once(": ")
        })
        .and_then(|(_, v)| v.split_whitespace().next()?.parse().ok())
        .unwrap_or_else(|| panic!("no overall exposure in {text}"))
}

#[test]
fn the_installed_unit_is_hardened() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("sec", |_| {});
    let units = dep.dir.join("units");
    for (extra, wide) in [
        ("", false),
        (
            "io = \"ethercat:eth1\"\nfoxglove = \"0.0.0.0:8765\"\n",
            true,
        ),
    ] {
        let deployment = dep.deployment_file(extra);
        let path = install(&dep, &units, &deployment);
        let e = exposure(&path);
        assert!(e <= 3.0, "exposure {e} (wide: {wide})");
        // The measure can fail: the unit as it was before hardening rates UNSAFE.
        let text = std::fs::read_to_string(&path).unwrap();
        let open: String = text
            .lines()
            .filter(|l| {
                !l.starts_with("Protect")
                    && !l.starts_with("Private")
                    && !l.starts_with("Restrict")
                    && !l.starts_with("SystemCall")
                    && !l.starts_with("Capability")
                    && !l.starts_with("User=")
                    && !l.starts_with("NoNewPrivileges")
                    && !l.starts_with("IPAddress")
            })
            .map(|l| format!("{l}\n"))
            .collect();
        let loose = units.join("flexdamp-rig-loose.service");
        std::fs::write(&loose, open).unwrap();
        assert!(exposure(&loose) > 9.0);
        std::fs::remove_file(&loose).unwrap();
    }
}

/// The unit's user, made as `rig install` tells the operator to make it.
fn service_user() -> (u32, u32) {
    let id = |flag: &str| {
        std::process::Command::new("id")
            .args([flag, desk::install::SERVICE_USER])
            .output()
            .ok()
            .filter(|o| o.status.success())
            .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse().ok())
    };
    if id("-u").is_none() {
        let out = std::process::Command::new("useradd")
            .args([
                "--system",
                "--no-create-home",
                "--shell",
                "/usr/sbin/nologin",
                desk::install::SERVICE_USER,
            ])
            .output()
            .expect("useradd");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    (id("-u").expect("uid"), id("-g").expect("gid"))
}

/// A process's real uid and effective capabilities (from /proc/PID/status).
fn uid_and_caps(pid: u32) -> (u32, u64) {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .map(str::trim)
            .unwrap_or_default()
            .to_string()
    };
    let uid = field("Uid:")
        .split_whitespace()
        .next()
        .and_then(|u| u.parse().ok())
        .unwrap_or(u32::MAX);
    let caps = u64::from_str_radix(&field("CapEff:"), 16).unwrap_or(u64::MAX);
    (uid, caps)
}

#[test]
fn the_deployment_runs_as_the_units_user_and_its_restart_adopts_the_loop() {
    let _serial = tests::serial();
    let (uid, _) = service_user();
    let mut dep = TestDeployment::new("asuser", |_| {});
    let deployment = dep.deployment_file("");
    let spec = desk::install::UnitSpec::new(
        &tests::binary("rig"),
        Some(&deployment),
        &supervisor::deploy::Deployment::load(Some(&deployment)).unwrap(),
        &dep.cfg,
    );
    // The service's state: its own.
    let chown = std::process::Command::new("chown")
        .args(["-R", &format!("{}:{}", spec.user, spec.user)])
        .arg(&dep.dir)
        .status()
        .unwrap();
    assert!(chown.success());
    let cfg = deployment.to_str().unwrap();
    let start = |dep: &mut TestDeployment| {
        let mut cmd = std::process::Command::new("setpriv");
        cmd.args(spec.setpriv_args())
            .arg(tests::binary("rig"))
            .args(["up", "--keep-running", "--config", cfg]);
        dep.spawn_command_as_rig(cmd)
    };
    // The operator's commands run as the service's user too: the deployment's shared memory
    // is that user's (a client of another user could ask, and never hear the answer).
    let as_user = |args: &[&str]| {
        std::process::Command::new("setpriv")
            .args([
                format!("--reuid={}", spec.user),
                format!("--regid={}", spec.user),
                "--init-groups".into(),
            ])
            .arg(tests::binary("rig"))
            .args(args)
            .args(["--config", cfg])
            .output()
            .expect("setpriv rig")
    };
    let wait_status =
        |timeout: Duration, pred: &dyn Fn(&flexdamp_msg::operator::StatusReport) -> bool| {
            let t = Instant::now();
            while t.elapsed() < timeout {
                let out = as_user(&["status", "--json"]);
                if let Ok(s) =
                    serde_json::from_slice::<flexdamp_msg::operator::StatusReport>(&out.stdout)
                {
                    if pred(&s) {
                        return Some(s);
                    }
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            None
        };
    start(&mut dep);
    let s = wait_status(Duration::from_secs(30), &|s| {
        s.mode == flexdamp_msg::RigMode::Damping
    })
    .unwrap_or_else(|| panic!("never damped as {}\n{}", spec.user, dep.logs()));
    // CAP_IPC_LOCK is bit 14, CAP_SYS_NICE bit 23: nothing else.
    let wanted: u64 = (1 << 14) | (1 << 23);
    for p in &s.processes {
        assert_eq!(
            uid_and_caps(p.pid),
            (uid, wanted),
            "{} (pid {})",
            p.name,
            p.pid
        );
    }
    assert_eq!(
        uid_and_caps(s.supervisor_pid),
        (uid, wanted),
        "the supervisor"
    );
    // A restart as systemd makes it under KillMode=process: the main process alone killed,
    // the same command started again.
    dep.signal("rig", libc::SIGKILL);
    std::thread::sleep(Duration::from_millis(500));
    start(&mut dep);
    let after = wait_status(Duration::from_secs(20), &|s| s.adopted)
        .unwrap_or_else(|| panic!("no adoption\n{}", dep.logs()));
    let pids = |s: &flexdamp_msg::operator::StatusReport| {
        let mut v: Vec<u32> = s.processes.iter().map(|p| p.pid).collect();
        v.sort();
        v
    };
    assert_eq!(
        pids(&after),
        pids(&s),
        "the loop was adopted, not restarted"
    );
    assert_eq!(after.mode, flexdamp_msg::RigMode::Damping);
    // systemctl stop: ExecStop asks the live supervisor, which stops everything in order.
    let out = as_user(&["down", "--supervisor-only"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(dep.wait_output("rig", Duration::from_secs(30)).is_some());
    assert!(dep.leftovers().is_empty(), "{:?}", dep.leftovers());
}
