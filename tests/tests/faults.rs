//! The fault-injection campaign, short (issue 7): `rig faults` runs its own deployment and
//! injects every fault class once — real SIGKILL and SIGSTOP of every process and of the
//! supervisor (whose successor adopts the running loop), a kill during a swap, two faults at once, corrupt samples on the sensor bus, a
//! CPU load burst — and must survive every trial, leaving nothing behind. On a simulated
//! EtherCAT segment (issue 26), the bus classes too: the link really down (`ip link`), lost
//! frames, a short working counter, a terminal out of OP.

use desk::faults::{CampaignReport, FaultClass};
use std::process::Command;

/// Runs `rig faults ARGS --json`; its typed report, and whether it exited successfully.
fn campaign(args: &[&str]) -> (CampaignReport, bool) {
    let out = Command::new(tests::binary("rig"))
        .arg("faults")
        .args(args)
        .arg("--json")
        .output()
        .expect("running rig faults");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report: CampaignReport = serde_json::from_str(&stdout).unwrap_or_else(|e| {
        panic!(
            "rig faults --json: {e}\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    for c in &report.classes {
        eprintln!(
            "{:<40} safe {:>6.0?} ms  recovered {:>6.0?} ms  |u| {:.2} V  tip {:.3} m",
            c.fault, c.safe_ms_max, c.recover_ms_max, c.max_abs_u_v, c.max_tip_m
        );
    }
    (report, out.status.success())
}

/// Every class ran, every trial survived, nothing was left behind or unannotated.
fn all_survived(r: &CampaignReport, ok: bool, classes: &[FaultClass]) {
    assert!(
        ok,
        "lost trials: {:#?}; unannotated recording gaps: {}; files left: {:#?}",
        r.lost, r.recording_gaps_unannotated, r.leftover_files
    );
    let ran: Vec<&str> = r.classes.iter().map(|c| c.fault.as_str()).collect();
    let expected: Vec<&str> = classes.iter().map(|c| c.name()).collect();
    assert_eq!(ran, expected, "every class ran, in order");
    for (c, class) in r.classes.iter().zip(classes) {
        assert_eq!(c.survived, c.trials, "{c:?}");
        assert_eq!(c.false_alarms, 0, "{c:?}");
        assert!(c.recover_ms_max.is_some(), "{c:?}");
        if class.is_supervisor_fault() {
            // The loop did not notice its supervisor's death or hang.
            assert!(c.safe_ms_max.is_none() && c.safe_actions == 0, "{c:?}");
        } else {
            assert!(c.safe_ms_max.is_some(), "{c:?}");
        }
        assert_eq!(class.adopts(), c.adopted_ms_max.is_some(), "{c:?}");
        assert!(c.max_abs_u_v <= r.voltage_limit_v + 1e-9, "{c:?}");
    }
    assert!(r.leftover_files.is_empty());
    assert_eq!(r.recording_gaps_unannotated, 0);
    assert_eq!(r.false_alarms, 0, "{:?}", r.false_alarm_events);
}

#[test]
fn every_fault_class_is_survived() {
    let _serial = tests::serial();
    let classes: Vec<FaultClass> = FaultClass::ALL
        .into_iter()
        .filter(|c| !c.is_bus_fault())
        .collect();
    let n = classes.len().to_string();
    let (r, ok) = campaign(&["--trials", &n, "--seed", "7"]);
    assert_eq!(r.io, "sim");
    all_survived(&r, ok, &classes);
}

#[test]
fn every_bus_fault_class_is_survived_on_a_simulated_segment() {
    let _serial = tests::serial();
    let classes: Vec<FaultClass> = FaultClass::ALL
        .into_iter()
        .filter(|c| c.is_bus_fault())
        .collect();
    let n = classes.len().to_string();
    let (r, ok) = campaign(&["--ethercat", "--only", "bus", "--trials", &n, "--seed", "7"]);
    assert_eq!(r.io, "ethercat");
    all_survived(&r, ok, &classes);
    // Each was seen in rig status: the campaign appends what the bus report showed.
    for t in &r.details {
        assert!(t.detail.contains("rig status:"), "{t:?}");
    }
}
