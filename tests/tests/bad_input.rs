//! Bad input, table-driven (issue 7): malformed rig configurations, deployment files and
//! designs, and a process meeting a service of another message layout. Each must be refused
//! with an error that names the field (or the cause), a non-zero exit, and nothing started.

use flexdamp_model::presets::preset_design;
use iceoryx2::prelude::ZeroCopySend;
use std::process::Command;
use tests::TestDeployment;

fn run(bin: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(tests::binary(bin))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running {bin}: {e}"));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn malformed_rig_configurations_are_refused_naming_the_field() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("badcfg", |_| {});
    let good = std::fs::read_to_string(&dep.config_path).unwrap();
    type Edit = Box<dyn Fn(&str) -> String>;
    let cases: [(&str, Edit, &str); 7] = [
        // A missing key is no error: a configuration file is an overlay on the default.
        (
            "a table for a number",
            Box::new(|t: &str| t.replace("length_m = 0.6096", "length_m = { value = 0.6 }")),
            "beam.length_m",
        ),
        (
            "wrong type",
            Box::new(|t: &str| t.replace("length_m = 0.6096", "length_m = \"long\"")),
            "length_m",
        ),
        (
            "NaN",
            Box::new(|t: &str| t.replace("length_m = 0.6096", "length_m = nan")),
            "beam.length_m",
        ),
        (
            "negative",
            Box::new(|t: &str| t.replace("density_kg_m3 = 2800.0", "density_kg_m3 = -1.0")),
            "beam.density_kg_m3",
        ),
        (
            "unknown key",
            Box::new(|t: &str| t.replace("[beam]\n", "[beam]\nlenght_m = 1.0\n")),
            "lenght_m",
        ),
        (
            "not TOML",
            Box::new(|_: &str| "this is [not toml".to_string()),
            "invalid configuration",
        ),
        (
            "bad prefix",
            Box::new(|t: &str| {
                let p = t
                    .lines()
                    .find(|l| l.starts_with("prefix = "))
                    .unwrap()
                    .to_string();
                t.replace(&p, "prefix = \"a/b\"")
            }),
            "deployment.prefix",
        ),
    ];
    for (what, edit, needle) in cases {
        let path = dep.dir.join("bad.toml");
        std::fs::write(&path, edit(&good)).unwrap();
        let p = path.to_str().unwrap();
        for (bin, args) in [
            ("rig", vec!["design", "--config", p]),
            ("sensor-proc", vec!["--config", p]),
            ("estimator-proc", vec!["--config", p]),
            ("actuator-proc", vec!["--config", p]),
            ("rig-sim", vec!["--config", p]),
        ] {
            let (ok, err) = run(bin, &args);
            assert!(!ok, "{bin} accepted a config with {what}");
            assert!(
                err.contains(needle),
                "{bin}, {what}: expected {needle:?} in: {err}"
            );
            assert!(!err.contains("panicked"), "{bin} panicked on {what}: {err}");
        }
    }
    assert!(dep.leftovers().is_empty(), "{:?}", dep.leftovers());
}

#[test]
fn malformed_deployment_files_are_refused_before_anything_starts() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("baddep", |_| {});
    let cases = [
        (
            "[process.estimator-proc]\npriority = 140\n",
            "process.estimator-proc.priority",
        ),
        (
            "[process.actuator-proc]\nrate_hz = 500.0\n",
            "process.actuator-proc.rate_hz",
        ),
        (
            "[process.sensor-proc]\nrate_hz = nan\n",
            "process.sensor-proc.rate_hz",
        ),
        ("[process.watchdog]\nbinary = \"x\"\n", "process.watchdog"),
        ("heartbeat_timeout_s = \"soon\"\n", "heartbeat_timeout_s"),
        ("controller = \"fastest\"\n", "controller"),
        (
            "design = \"/nonexistent/design.bin\"\n",
            "/nonexistent/design.bin",
        ),
        ("[process.rig-sim]\nrestart = \"sometimes\"\n", "sometimes"),
        ("swap_ready_samples = 0\n", "swap_ready_samples"),
    ];
    for (text, needle) in cases {
        let path = dep.deployment_file(text);
        let (ok, err) = run(
            "rig",
            &["up", "--config", path.to_str().unwrap(), "--duration", "1"],
        );
        assert!(!ok, "rig up accepted {text:?}");
        assert!(
            err.contains(needle),
            "{text:?}: expected {needle:?} in: {err}"
        );
        assert!(err.starts_with("rig: "), "{text:?}: {err}");
    }
    // Nothing was started: no run folder, no shared memory.
    let runs = dep.dir.join("runs");
    let started = std::fs::read_dir(&runs)
        .map(|r| r.flatten().count())
        .unwrap_or(0);
    assert_eq!(started, 0, "a run folder was made for a refused deployment");
    assert!(dep.leftovers().is_empty(), "{:?}", dep.leftovers());
}

#[test]
fn bad_designs_are_refused_by_the_estimator_and_by_rig_up() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("baddes", |_| {});
    let good = preset_design(&dep.cfg, "h2-tuned").unwrap();
    let mut unstable = good.clone();
    unstable.k *= -50.0;
    let mut nan = good.clone();
    nan.k[(0, 2)] = f64::NAN;
    let mut wrong = good.clone();
    wrong.l = nalgebra::DMatrix::zeros(3, 2);
    let mut other_rate = good.clone();
    other_rate.model.ts_s = 0.001;
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        (
            "unstable",
            bincode::serialize(&unstable).unwrap(),
            "unstable",
        ),
        ("nan", bincode::serialize(&nan).unwrap(), "non-finite"),
        (
            "wrong dimensions",
            bincode::serialize(&wrong).unwrap(),
            "shape",
        ),
        (
            "other rate",
            bincode::serialize(&other_rate).unwrap(),
            "1000 Hz",
        ),
        (
            "not a design",
            b"\x00\x01garbage".to_vec(),
            "not a design file",
        ),
    ];
    for (what, bytes, needle) in cases {
        let path = dep.dir.join(format!("{}.design", what.replace(' ', "_")));
        std::fs::write(&path, bytes).unwrap();
        let p = path.to_str().unwrap();
        let (ok, err) = run(
            "estimator-proc",
            &["--config", dep.config_path.to_str().unwrap(), "--design", p],
        );
        assert!(!ok && err.contains(needle), "estimator-proc, {what}: {err}");
        let deployment = dep.deployment_file(&format!("design = {p:?}"));
        let (ok, err) = run(
            "rig",
            &[
                "up",
                "--config",
                deployment.to_str().unwrap(),
                "--duration",
                "1",
            ],
        );
        assert!(!ok && err.contains(needle), "rig up, {what}: {err}");
    }
    assert!(dep.leftovers().is_empty(), "{:?}", dep.leftovers());
}

/// The sensor sample as an older build laid it out: same service, another layout.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_SensorSample_v1")]
struct OldSensorSample {
    seq: u64,
    t_sample_ns: u64,
    angle_rad: f64,
    torque_nm: f64,
}

#[test]
fn a_process_of_another_message_layout_is_refused_with_the_cause() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("layout", |_| {});
    let d = flexdamp_runtime::ipc::Domain::new(&dep.cfg.deployment).unwrap();
    let node = d.node("old-build").unwrap();
    // The "old build" owns the sensor service with its layout...
    let old = flexdamp_runtime::ipc::pubsub(
        &node,
        flexdamp_runtime::ipc::services::SENSOR.as_another_build::<OldSensorSample>(),
    )
    .unwrap();
    // ...a current process refuses it, naming the cause, and exits non-zero.
    for bin in ["sensor-proc", "estimator-proc", "actuator-proc"] {
        let (ok, err) = run(bin, &["--config", dep.config_path.to_str().unwrap()]);
        assert!(!ok, "{bin} ran against another message layout");
        assert!(
            err.contains("rig/sensor") && err.contains("another message type or layout"),
            "{bin}: {err}"
        );
    }
    // And in-process, the same error for a current type against the old service.
    let e =
        flexdamp_runtime::ipc::pubsub(&node, flexdamp_runtime::ipc::services::SENSOR).unwrap_err();
    assert!(
        e.to_string().contains("another message type or layout"),
        "{e}"
    );
    drop(old);
    drop(node);
}
