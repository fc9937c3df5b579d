//! estimator-proc refuses a design it must not run — unstable closed loop, wrong dimensions,
//! non-finite numbers, not a design at all — before its loop starts, with a clear error.

use flexdamp_model::presets::preset_design;
use std::process::Command;
use tests::TestDeployment;

fn refuses(dep: &TestDeployment, bytes: &[u8], expect: &str) {
    let path = dep.dir.join(format!("design-{}.bin", expect.len()));
    std::fs::write(&path, bytes).unwrap();
    let out = Command::new(tests::binary("estimator-proc"))
        .arg("--config")
        .arg(&dep.config_path)
        .arg("--design")
        .arg(&path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "accepted a bad design ({expect})");
    assert!(err.contains(expect), "expected {expect:?} in: {err}");
}

#[test]
fn estimator_proc_refuses_bad_designs() {
    let dep = TestDeployment::new("bd", |_| {});
    let good = preset_design(&dep.cfg, "h2-tuned").unwrap();

    let mut unstable = good.clone();
    unstable.k *= -50.0;
    refuses(&dep, &bincode::serialize(&unstable).unwrap(), "unstable");

    let mut nan = good.clone();
    nan.l[(1, 0)] = f64::NAN;
    refuses(&dep, &bincode::serialize(&nan).unwrap(), "non-finite");

    let mut wrong = good.clone();
    wrong.k = nalgebra::DMatrix::zeros(1, 3);
    refuses(&dep, &bincode::serialize(&wrong).unwrap(), "shape");

    refuses(&dep, b"not a design", "not a design file");

    // A design sampled at another rate than the loop's.
    let mut fast = dep.cfg.clone();
    fast.model.sample_rate_hz = 1000.0;
    let other_rate = preset_design(&fast, "h2-tuned").unwrap();
    refuses(
        &dep,
        &bincode::serialize(&other_rate).unwrap(),
        "was made for 1000 Hz",
    );

    // The good one written by `rig design --out` is accepted (the process starts; stop it).
    let path = dep.dir.join("good.bin");
    let st = Command::new(tests::binary("rig"))
        .args(["design", "--preset", "h2-tuned", "--out"])
        .arg(&path)
        .arg("--config")
        .arg(&dep.config_path)
        .status()
        .unwrap();
    assert!(st.success());
    let mut child = Command::new(tests::binary("estimator-proc"))
        .arg("--config")
        .arg(&dep.config_path)
        .arg("--design")
        .arg(&path)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(500));
    assert!(
        child.try_wait().unwrap().is_none(),
        "the good design was refused"
    );
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    assert!(child.wait().unwrap().success(), "clean exit on SIGTERM");
}
