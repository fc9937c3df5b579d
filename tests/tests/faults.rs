//! The fault-injection campaign, short (issue 7): `rig faults` runs its own deployment and
//! injects every fault class once — real SIGKILL and SIGSTOP of every process and of the
//! supervisor, a kill during a swap, two faults at once, corrupt samples on the sensor bus, a
//! CPU load burst — and must survive every trial, leaving nothing behind.

use std::process::Command;

#[test]
fn every_fault_class_is_survived() {
    let _serial = tests::serial();
    let n = tests::FAULT_CLASSES;
    let out = Command::new(tests::binary("rig"))
        .args([
            "faults",
            "--trials",
            &n.to_string(),
            "--seed",
            "7",
            "--json",
        ])
        .output()
        .expect("running rig faults");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap_or_else(|e| {
        panic!(
            "rig faults --json: {e}\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    for c in v["classes"].as_array().unwrap() {
        eprintln!(
            "{:<22} safe {:>6} ms  recovered {:>6} ms  |u| {:.2} V  tip {:.3} m",
            c["fault"].as_str().unwrap(),
            c["safe_ms_max"],
            c["recover_ms_max"],
            c["max_abs_u_v"].as_f64().unwrap(),
            c["max_tip_m"].as_f64().unwrap()
        );
    }
    assert!(
        out.status.success(),
        "lost trials: {:#}; unannotated recording gaps: {}; files left: {:#}\n{}",
        v["lost"],
        v["recording_gaps_unannotated"],
        v["leftover_files"],
        String::from_utf8_lossy(&out.stderr)
    );
    let classes = v["classes"].as_array().unwrap();
    assert_eq!(classes.len(), n, "every class ran");
    for c in classes {
        assert_eq!(c["survived"], c["trials"], "{c}");
        for k in [
            "fault",
            "trials",
            "survived",
            "safe_ms_p50",
            "safe_ms_max",
            "recover_ms_p50",
            "recover_ms_max",
            "false_alarms",
        ] {
            assert!(!c[k].is_null(), "{k} missing in {c}");
        }
        assert!(
            c["max_abs_u_v"].as_f64().unwrap() <= v["voltage_limit_v"].as_f64().unwrap() + 1e-9
        );
    }
    assert!(v["leftover_files"].as_array().unwrap().is_empty());
    assert_eq!(v["recording_gaps_unannotated"], 0);
    assert_eq!(v["false_alarms"], 0, "{}", v["false_alarm_events"]);
}
