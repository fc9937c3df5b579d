//! A third-party MainDevice accepts the simulated EtherCAT segment: SOEM (through pysoem)
//! on one end of a real veth pair, the real `rig-sim --ethercat` on the other, real frames.
//!
//! Needs root (a veth pair, raw sockets, SOEM's promiscuous mode) and `ip`; without them the
//! tests fail saying so. pysoem is installed into a virtual environment cached under the
//! target directory on first use (PyPI must be reachable then).

use flexdamp_runtime::ipc::{pubsub, services, Domain};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tests::ethercat::{start_rig_sim, Veth};
use tests::TestDeployment;

/// One SubDevice as pysoem's `config_init` found it.
#[derive(Debug, Deserialize)]
struct Found {
    name: String,
    vendor: u32,
    product: u32,
    revision: u32,
}

/// What the script reports (tests/python/pysoem_segment.py).
#[derive(Debug, Deserialize)]
struct Report {
    error: Option<String>,
    found: Option<i64>,
    #[serde(default)]
    slaves: Vec<Found>,
    io_bytes: Option<i64>,
    expected_wkc: Option<i64>,
    reached_op: Option<bool>,
    states: Option<Vec<i64>>,
    cycles: Option<usize>,
    wkc_min: Option<i64>,
    wkc_max: Option<i64>,
    wkc_mismatches: Option<usize>,
    cycle_seconds: Option<f64>,
    counts_moved_at_rest: Option<i64>,
    counts_moved_driven: Option<i64>,
    pause_start_ns: Option<u64>,
    pause_end_ns: Option<u64>,
    resumed_until_ns: Option<u64>,
    watchdog_ms: Option<f64>,
    wd_status_0440: Option<u32>,
    wd_counter_0442: Option<u32>,
}

/// The virtual environment with pysoem, created once and cached under the target directory.
fn python_with_pysoem() -> PathBuf {
    let venv = tests::release_dir()
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(std::env::temp_dir)
        .join("pysoem-venv");
    let python = venv.join("bin/python");
    let has_pysoem = |py: &Path| {
        Command::new(py)
            .args(["-c", "import pysoem"])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !has_pysoem(&python) {
        let out = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .output()
            .expect("python3 must be installed (python3 -m venv)");
        assert!(
            out.status.success(),
            "python3 -m venv {}: {}",
            venv.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let out = Command::new(venv.join("bin/pip"))
            .args(["install", "--quiet", "pysoem==1.1.*"])
            .output()
            .expect("running pip");
        assert!(
            out.status.success(),
            "pip install pysoem==1.1.*: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(has_pysoem(&python), "pysoem installed but not importable");
    }
    python
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/pysoem_segment.py")
}

fn run_script(python: &Path, iface: &str, mode: &str, dep: &TestDeployment) -> Report {
    let out = Command::new(python)
        .arg(script())
        .args(["--iface", iface, "--mode", mode])
        .output()
        .expect("running the pysoem script");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().unwrap_or("");
    let report: Report = serde_json::from_str(line).unwrap_or_else(|e| {
        panic!(
            "the pysoem script's report: {e}\nstdout: {stdout}\nstderr: {}\n{}",
            String::from_utf8_lossy(&out.stderr),
            dep.logs()
        )
    });
    assert!(
        report.error.is_none() && out.status.success(),
        "pysoem: {:?}\n{report:#?}\nstderr: {}\n{}",
        report.error,
        String::from_utf8_lossy(&out.stderr),
        dep.logs()
    );
    report
}

fn assert_configured(r: &Report) {
    assert_eq!(r.found, Some(4), "{r:#?}");
    let want = [
        ("EK1100", 0x044C_2C52),
        ("EL5101", 0x13ED_3052),
        ("EL4132", 0x1024_3052),
        ("EL3102", 0x0C1E_3052),
    ];
    assert_eq!(r.slaves.len(), 4);
    for (s, (name, product)) in r.slaves.iter().zip(want) {
        assert_eq!(s.name, name);
        assert_eq!(s.vendor, 2, "{s:?}");
        assert_eq!(s.product, product, "{s:?}");
        assert_ne!(s.revision, 0, "{s:?}");
    }
    assert_eq!(
        r.io_bytes,
        Some(18),
        "the legacy PDO layouts: 7 bytes out, 11 in"
    );
    assert_eq!(r.expected_wkc, Some(6));
    assert_eq!(r.reached_op, Some(true));
    assert_eq!(r.states.as_deref(), Some(&[8, 8, 8, 8][..]));
    assert_eq!(r.wkc_mismatches, Some(0), "{r:#?}");
    assert_eq!((r.wkc_min, r.wkc_max), (Some(6), Some(6)), "{r:#?}");
}

#[test]
fn pysoem_enumerates_maps_reaches_op_and_drives_the_joint() {
    let _serial = tests::serial();
    // Root and `ip` first: without them the test fails at once, saying so.
    let veth = Veth::new("x");
    let python = python_with_pysoem();
    let mut dep = TestDeployment::new("ecat", |_| {});
    start_rig_sim(&mut dep, &veth.b);
    let r = run_script(&python, &veth.a, "exchange", &dep);
    dep.stop();
    eprintln!("{r:#?}");
    assert_configured(&r);
    assert!(r.cycles.unwrap() >= 1900, "{r:#?}");
    assert!(r.cycle_seconds.unwrap() >= 1.0);
    // At rest the encoder reads the joint still; 3 V on the amplifier turns it by far more
    // than the noise-free encoder's one count (440 000 counts per revolution).
    let rest = r.counts_moved_at_rest.unwrap();
    let driven = r.counts_moved_driven.unwrap();
    assert!(rest.abs() <= 2, "the joint moved at rest: {rest} counts");
    assert!(
        driven.abs() > 1000,
        "the joint did not turn: {driven} counts"
    );
}

#[test]
fn el4132_watchdog_zeroes_the_amplifier_when_process_data_stop() {
    let _serial = tests::serial();
    let veth = Veth::new("w");
    let python = python_with_pysoem();
    let mut dep = TestDeployment::new("ecwd", |_| {});
    start_rig_sim(&mut dep, &veth.b);
    // The simulated truth, recorded while the script runs.
    let stop = Arc::new(AtomicBool::new(false));
    let deployment = dep.cfg.deployment.clone();
    let recorder = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let d = Domain::new(&deployment).unwrap();
            let node = d.node("ecat-truth").unwrap();
            let sub = pubsub(&node, services::SIM_TRUTH)
                .unwrap()
                .subscriber_builder()
                .create()
                .unwrap();
            let mut truth = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                while let Ok(Some(s)) = sub.receive() {
                    truth.push(*s);
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            truth
        })
    };
    let r = run_script(&python, &veth.a, "watchdog", &dep);
    stop.store(true, Ordering::Relaxed);
    let truth = recorder.join().unwrap();
    dep.stop();
    assert_configured(&r);
    let (p0, p1, resumed) = (
        r.pause_start_ns.unwrap(),
        r.pause_end_ns.unwrap(),
        r.resumed_until_ns.unwrap(),
    );
    // The EL4132's SM watchdog at its default, 100 ms (divider 2498, 1000 ticks).
    assert!((r.watchdog_ms.unwrap() - 100.0).abs() < 0.01, "{r:#?}");
    // Read back by SOEM after the pause: expired once, re-armed by the new writes.
    assert_eq!(r.wd_status_0440.map(|s| s & 1), Some(1), "{r:#?}");
    assert!(r.wd_counter_0442.unwrap() >= 1, "{r:#?}");
    let drive_v = 3.0;
    let near = |v: f64| (v - drive_v).abs() < 0.01;
    // Driven before the pause (any sample: the script itself may stall in a window).
    let before: Vec<_> = truth
        .iter()
        .filter(|t| t.t_ns + 100_000_000 > p0 && t.t_ns < p0)
        .collect();
    assert!(
        before.iter().any(|t| near(t.dac_v)),
        "not driven before the pause: {before:?}"
    );
    let trips_before = before.last().unwrap().watchdog_trips;
    // Late in the pause (well past the 100 ms watchdog) the amplifier is at 0 V and the
    // watchdog says it expired.
    let late: Vec<_> = truth
        .iter()
        .filter(|t| t.t_ns > p0 + 200_000_000 && t.t_ns < p1)
        .collect();
    assert!(!late.is_empty(), "no truth late in the pause");
    assert!(
        late.iter()
            .all(|t| t.dac_v == 0.0 && t.watchdog_active == 1 && t.watchdog_trips > trips_before),
        "{late:?}"
    );
    // Process data again: driven again.
    let after: Vec<_> = truth
        .iter()
        .filter(|t| t.t_ns > p1 + 100_000_000 && t.t_ns < resumed)
        .collect();
    assert!(
        after
            .iter()
            .any(|t| near(t.dac_v) && t.watchdog_active == 0),
        "not driven again after the pause: {after:?}"
    );
}
