//! The `rig` binary end to end: `rig design --json`, `rig config`, and bad input.

use std::process::Command;

fn rig(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(args)
        .output()
        .expect("run rig")
}

#[test]
fn design_json_reports_table5_and_both_designs() {
    let out = rig(&["design", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let f: Vec<f64> = v["clamped_frequencies_hz"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(f.len() >= 4);
    for (got, paper) in f.iter().zip([2.912, 18.249, 51.097, 100.130]) {
        assert!(((got - paper) / paper).abs() < 5e-4, "{got} vs {paper}");
    }
    assert!(f.windows(2).all(|w| w[0] < w[1]), "lowest first");
    for d in ["lqr", "h2"] {
        let k = v[d]["K"].as_array().unwrap();
        let l = v[d]["L"].as_array().unwrap();
        assert_eq!(
            (k.len(), k[0].as_array().unwrap().len()),
            (1, 4),
            "{d} K is 1×4"
        );
        assert_eq!(
            (l.len(), l[0].as_array().unwrap().len()),
            (4, 2),
            "{d} L is 4×2"
        );
        let rho = v[d]["closed_loop_spectral_radius"].as_f64().unwrap();
        assert!(rho > 0.0 && rho < 1.0, "{d}: ρ = {rho}");
    }
}

#[test]
fn config_prints_a_loadable_default() {
    let out = rig(&["config"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let dir = std::env::temp_dir().join(format!("rig-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("rig.toml");
    std::fs::write(&path, &text).unwrap();
    let again = rig(&["config", "--config", path.to_str().unwrap()]);
    assert!(again.status.success());
    assert_eq!(String::from_utf8(again.stdout).unwrap(), text);

    // A non-physical value: non-zero exit, one clear line naming key, value and expectation.
    std::fs::write(&path, text.replace("length_m = 0.6096", "length_m = -1.0")).unwrap();
    let bad = rig(&["design", "--config", path.to_str().unwrap()]);
    assert!(!bad.status.success());
    let err = String::from_utf8(bad.stderr).unwrap();
    assert!(
        err.contains("beam.length_m") && err.contains("-1") && err.contains("expected"),
        "{err}"
    );
    assert!(bad.stdout.is_empty());

    // An unknown key.
    std::fs::write(
        &path,
        text.replace("gear_ratio = 110.0", "gear_ratio = 110.0\ngear = 3"),
    )
    .unwrap();
    let bad = rig(&["design", "--config", path.to_str().unwrap()]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("gear"));

    // A missing file.
    let bad = rig(&["design", "--config", "/nonexistent/rig.toml"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("/nonexistent/rig.toml"));
    let _ = std::fs::remove_dir_all(&dir);
}
