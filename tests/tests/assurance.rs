//! Runtime assurance across processes (issue 13): a valid design for a wrong model, swapped
//! in live and struck, is rolled back to the replaced instance (on probation in shadow) and
//! the tip is damped again; a good swap and a strike raise no fallback. Real processes, the
//! real swap, the real monitors.

use flexdamp_model::config::RigConfig;
use flexdamp_msg::{ActuatorStatus, SimTruth, Source};
use recorder::Recording;
use std::time::Duration;
use tests::{stalled_between, TestDeployment};

/// The largest |tip deflection| the truth shows between two instants (m).
fn tip_max(rec: &Recording, from_ns: u64, to_ns: u64) -> f64 {
    rec.all::<SimTruth>()
        .expect("the truth decodes")
        .iter()
        .filter(|t| t.t_ns >= from_ns && t.t_ns < to_ns)
        .map(|t| t.tip_deflection_m.abs())
        .fold(0.0, f64::max)
}

/// A design file that is valid and stable on its own model, made with `rig design` for a
/// beam whose first mode is 40 % below the rig's.
fn wrong_model_design(dep: &TestDeployment) -> std::path::PathBuf {
    let mut wrong = RigConfig::paper();
    wrong.beam.first_mode_hz *= 0.6;
    let wrong_toml = dep.dir.join("wrong.toml");
    std::fs::write(&wrong_toml, wrong.to_toml()).unwrap();
    let wrong_bin = dep.dir.join("wrong.bin");
    let out = dep.rig(&[
        "design",
        "--config",
        wrong_toml.to_str().unwrap(),
        "--out",
        wrong_bin.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    wrong_bin
}

#[test]
fn a_wrong_model_swapped_in_and_struck_is_rolled_back_and_the_tip_damped_again() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("asr", |_| {});
    // Past the pre-switch check (its own test below): the monitors must catch it live.
    let deployment = dep.start_supervisor("swap_model_check = false\n");
    let cfg = deployment.to_str().unwrap().to_string();
    let wrong_bin = wrong_model_design(&dep);
    let first = dep
        .status(&deployment)
        .unwrap()
        .active_controller
        .instance_id;
    // The move's vibration damped first: the swap happens at rest, as an operator's would.
    std::thread::sleep(Duration::from_secs(3));
    let out = dep.rig(&[
        "swap",
        "--design",
        wrong_bin.to_str().unwrap(),
        "--config",
        &cfg,
    ]);
    let switched = out.status.success();
    let mut t_strike = 0;
    if switched {
        let s = dep.status(&deployment).unwrap();
        assert_ne!(s.active_controller.instance_id, first);
        let p = s
            .probation
            .as_ref()
            .expect("the replaced instance on probation");
        assert_eq!(p.instance, first);
        let out = dep.rig(&["impulse", "--config", &cfg]);
        assert!(out.status.success());
        // The strike is done when `rig impulse` returns (CLOCK_MONOTONIC, the recording's
        // clock too).
        t_strike = flexdamp_runtime::rt::now_ns();
        let s = dep
            .wait_status(&deployment, Duration::from_secs(10), |s| {
                s.fallbacks_total > 0
                    && s.active_controller.instance_id == first
                    && s.swap.is_none()
            })
            .unwrap_or_else(|| panic!("no fallback to the replaced instance\n{}", dep.logs()));
        let f = &s.fallbacks[0];
        assert_eq!(f.to, "h2-tuned");
        assert_eq!(f.to_instance, Some(first));
        assert_ne!(f.from_instance, first);
        assert!(
            [
                "vibration_growth",
                "persistent_vibration",
                "saturation",
                "innovation"
            ]
            .contains(&f.monitor.as_str()),
            "{f:?}"
        );
        assert!(f.detect_ms > 0.0 && !f.reason.is_empty(), "{f:?}");
        assert_eq!(s.active_controller.controller, "h2-tuned");
        // Let the good controller damp the vibration, then look at the tip.
        std::thread::sleep(Duration::from_secs(7));
    } else {
        // Refused before the switch is the other acceptable outcome: nothing changed.
        let s = dep.status(&deployment).unwrap();
        assert_eq!(s.active_controller.instance_id, first);
    }
    let rec = dep.down(&deployment);
    if switched {
        let t_back = rec
            .event_time_of(flexdamp_msg::EventKind::Fallback)
            .expect("the fallback's event");
        assert!(t_back > t_strike);
        // The record says who drove the DAC: after the fallback's switch, the first instance.
        let late_bad = rec
            .decoded::<ActuatorStatus>()
            .unwrap()
            .iter()
            .filter(|(t, _)| *t > t_back + 500_000_000)
            .filter(|(_, a)| a.instance_id != first && a.source() == Ok(Source::Controller))
            .count();
        assert_eq!(late_bad, 0, "the rolled-back instance still drove the DAC");
        let period_ns = (1e9 / dep.cfg.model.sample_rate_hz) as u64;
        // The window counts from the rollback, not the strike: detection takes 3–4.5 s on a
        // wrong model (the monitors wait for growth to be proven), and what this test claims
        // is that the good controller damps the tip once it is back in control.
        let (from, to) = (t_back + 2_000_000_000, t_back + 4_000_000_000);
        if !stalled_between(&rec, t_back, to, period_ns) {
            let tip = tip_max(&rec, from, to);
            assert!(
                tip < 5e-3,
                "tip {:.1} mm 2–4 s after the rollback ({:.2} s after the strike)",
                tip * 1e3,
                (t_back - t_strike) as f64 * 1e-9
            );
        }
    }
}

#[test]
fn a_design_that_does_not_stabilize_the_rigs_model_is_refused_before_the_switch() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("asp", |_| {});
    let deployment = dep.start_supervisor("");
    let cfg = deployment.to_str().unwrap().to_string();
    let wrong_bin = wrong_model_design(&dep);
    let before = dep.status(&deployment).unwrap().active_controller;
    let out = dep.rig(&[
        "swap",
        "--design",
        wrong_bin.to_str().unwrap(),
        "--config",
        &cfg,
    ]);
    assert!(
        !out.status.success(),
        "the wrong-model design was swapped in"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("does not stabilize this rig's model") && err.contains("spectral radius"),
        "{err}"
    );
    let s = dep.status(&deployment).unwrap();
    assert_eq!(s.active_controller, before, "the running controller stays");
    assert!(s.swap.is_none() && s.fallbacks_total == 0);
    // A good design file passes the same check.
    let good_bin = dep.dir.join("good.bin");
    assert!(dep
        .rig(&["design", "--out", good_bin.to_str().unwrap()])
        .status
        .success());
    let out = dep.rig(&[
        "swap",
        "--design",
        good_bin.to_str().unwrap(),
        "--config",
        &cfg,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    dep.down(&deployment);
}

#[test]
fn a_good_swap_and_a_strike_raise_no_fallback() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("asg", |_| {});
    let deployment = dep.start_supervisor("");
    let cfg = deployment.to_str().unwrap().to_string();
    let out = dep.rig(&["swap", "--controller", "lqr-tuned", "--config", &cfg]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = dep.rig(&["impulse", "--impulse", "0.05", "--config", &cfg]);
    assert!(out.status.success());
    std::thread::sleep(Duration::from_secs(5));
    let s = dep.status(&deployment).unwrap();
    assert_eq!(s.fallbacks_total, 0, "false alarm: {:?}", s.fallbacks);
    assert_eq!(s.active_controller.controller, "lqr-tuned");
    let rec = dep.down(&deployment);
    assert!(rec
        .event_time_of(flexdamp_msg::EventKind::Fallback)
        .is_none());
}

#[test]
fn moves_and_payload_changes_raise_no_fallback_a_stuck_sensor_falls_back_to_pd() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("asf", |_| {});
    let deployment = dep.start_supervisor("fault_injection = true\n");
    let cfg = deployment.to_str().unwrap().to_string();
    let ok = |out: std::process::Output| {
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    // A sequence of moves, each damped at its end, and a strike.
    for to in ["30", "-10", "20", "0"] {
        ok(dep.rig(&["move", "--to", to, "--config", &cfg]));
        std::thread::sleep(Duration::from_millis(1500));
    }
    // The payload changes within the design range (the paper's 0–300 g) as the rig runs.
    let ipc = flexdamp_runtime::ipc::Domain::new(&dep.cfg.deployment).unwrap();
    let node = ipc.node("asf-payload").unwrap();
    let sim = flexdamp_runtime::ipc::publisher(&node, flexdamp_runtime::ipc::services::SIM_COMMAND)
        .unwrap();
    for grams in [150.0, 300.0] {
        sim.send_copy(flexdamp_msg::SimCommand::new(
            flexdamp_msg::SimCommandKind::AddedMass,
            grams * 1e-3,
        ))
        .unwrap();
        std::thread::sleep(Duration::from_millis(500));
        ok(dep.rig(&["impulse", "--impulse", "0.03", "--config", &cfg]));
        ok(dep.rig(&["move", "--to", "15", "--config", &cfg]));
        std::thread::sleep(Duration::from_secs(3));
    }
    drop(sim);
    drop(node);
    let s = dep.status(&deployment).unwrap();
    assert_eq!(s.fallbacks_total, 0, "false alarm: {:?}", s.fallbacks);
    assert_eq!(s.mode, flexdamp_msg::RigMode::Damping);
    // A stuck torque sensor during a vibration: the loop falls back to the encoder-only PD.
    ok(dep.rig(&["inject", "stuck", "--config", &cfg]));
    ok(dep.rig(&["impulse", "--impulse", "0.02", "--config", &cfg]));
    let s = dep.wait_status(&deployment, Duration::from_secs(5), |s| {
        s.fallbacks_total > 0
    });
    let s = s.unwrap_or_else(|| panic!("no fallback\n{}", dep.logs()));
    let f = &s.fallbacks[0];
    assert_eq!(
        (f.monitor.as_str(), f.to.as_str()),
        ("sensor_stuck", "pd"),
        "{f:?}"
    );
    assert_eq!(s.mode, flexdamp_msg::RigMode::Pd);
    // Repaired, damping again.
    ok(dep.rig(&["inject", "clear", "--config", &cfg]));
    ok(dep.rig(&["mode", "damping", "--config", &cfg]));
    let rec = dep.down(&deployment);
    assert!(rec
        .event_time_of(flexdamp_msg::EventKind::Fallback)
        .is_some());
}

#[test]
fn fault_injection_is_refused_unless_the_deployment_enables_it() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("asn", |_| {});
    let deployment = dep.start_supervisor("");
    let cfg = deployment.to_str().unwrap().to_string();
    for fault in ["stuck", "sign-flip", "bias:0.2", "estimator"] {
        let out = dep.rig(&["inject", fault, "--config", &cfg]);
        assert!(!out.status.success(), "{fault} was injected");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("fault_injection = true"), "{err}");
    }
    let out = dep.rig(&["inject", "bias:x", "--config", &cfg]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("bias:NM"));
    let s = dep.status(&deployment).unwrap();
    assert_eq!(
        (s.fallbacks_total, s.mode),
        (0, flexdamp_msg::RigMode::Damping)
    );
    dep.down(&deployment);
}

/// Issue 30: a storm of knocks on a good loop — strikes of either sign up to 0.05 N·s at
/// pseudo-random 0.2–1.5 s intervals for 10 s — raises no fallback.
#[test]
fn a_storm_of_strikes_raises_no_fallback() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("ass", |_| {});
    let deployment = dep.start_supervisor("");
    let cfg = deployment.to_str().unwrap().to_string();
    let start = std::time::Instant::now();
    let mut n = 30u64;
    let mut strikes = 0;
    while start.elapsed() < Duration::from_secs(10) {
        n = n
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let amplitude = 0.005 + 0.045 * ((n >> 40) & 0xff) as f64 / 255.0;
        let sign = if n >> 63 == 1 { "-" } else { "" };
        let out = dep.rig(&[
            "impulse",
            "--impulse",
            &format!("{sign}{amplitude:.3}"),
            "--config",
            &cfg,
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        strikes += 1;
        std::thread::sleep(Duration::from_millis(200 + (n >> 20) % 1300));
    }
    std::thread::sleep(Duration::from_secs(2));
    let s = dep.status(&deployment).unwrap();
    assert!(strikes >= 6, "{strikes} strikes");
    assert_eq!(s.fallbacks_total, 0, "false alarm: {:?}", s.fallbacks);
    assert_eq!(s.mode, flexdamp_msg::RigMode::Damping);
    assert_eq!(
        (s.reengage.policy.as_str(), s.reengage.state.as_str()),
        ("once", "idle")
    );
    let rec = dep.down(&deployment);
    assert!(rec
        .event_time_of(flexdamp_msg::EventKind::Fallback)
        .is_none());
}

/// Issue 30: a window monitor's false alarm does not cost damping for good. A table that
/// takes any growth of one window for instability (issue 13's test at its most sensitive)
/// falls back to PD at a strike; the same instance is re-engaged once the beam is quiet, on
/// probation, and a second trip within the probation is final. `rig status` shows each.
#[test]
fn a_window_monitors_false_alarm_is_re_engaged_once_and_a_second_is_final() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("asr", |_| {});
    let deployment = dep.start_supervisor(
        "[assurance]\ngrowth_test = \"window_trend\"\ngrowth_ratio = 1.0\ngrowth_windows = 1\n\
         growth_total = 1.0\nreengage_quiet_s = 2.0\nreengage_probation_s = 30.0\n",
    );
    let cfg = deployment.to_str().unwrap().to_string();
    let strike_until_fallback = |total: usize| {
        for _ in 0..10 {
            dep.rig_ok(&deployment, &["impulse", "--impulse", "0.03"]);
            if let Some(s) = dep.wait_status(&deployment, Duration::from_secs(3), |s| {
                s.fallbacks_total >= total
            }) {
                return s;
            }
        }
        panic!("no fallback\n{}", dep.logs());
    };
    let s = strike_until_fallback(1);
    let f = &s.fallbacks[0];
    assert_eq!(
        (f.monitor.as_str(), f.to.as_str()),
        ("vibration_growth", "pd"),
        "{f:?}"
    );
    let instance = f.from_instance;
    // Waiting for quiet under PD, then damping again under the same instance.
    let s = dep
        .wait_status(&deployment, Duration::from_secs(20), |s| {
            s.reengage.state == "probation" && s.mode == flexdamp_msg::RigMode::Damping
        })
        .unwrap_or_else(|| panic!("not re-engaged\n{}", dep.logs()));
    assert_eq!(s.active_controller.instance_id, instance);
    assert_eq!(s.reengage.reengaged_total, 1);
    assert_eq!(s.reengage.instance, Some(instance));
    // A second trip on probation: final, PD until the operator asks.
    let s = strike_until_fallback(2);
    assert_eq!(s.reengage.state, "final", "{:?}", s.reengage);
    std::thread::sleep(Duration::from_secs(5));
    let s = dep.status(&deployment).unwrap();
    assert_eq!(s.mode, flexdamp_msg::RigMode::Pd);
    assert_eq!(s.reengage.reengaged_total, 1);
    let out = dep.rig(&["status", "--config", &cfg]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("re-engagement: policy once, final"), "{text}");
    let rec = dep.down(&deployment);
    assert!(rec
        .event_time_of(flexdamp_msg::EventKind::Reengage)
        .is_some());
}

/// Issue 30's false alarm, reproduced live and kept in `tests/data/`: `rig assurance
/// --replay` with today's table raises no trip; with issue 13's growth test (the run's own
/// table) it trips where the live supervisor did; `--plots` draws the figure; a wrong-model
/// run still trips.
#[test]
fn rig_assurance_replays_the_recorded_false_alarm_and_a_wrong_model_run() {
    let dep = TestDeployment::new("asp", |_| {});
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data");
    let run = |args: &[&str]| {
        let out = dep.rig(args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let alarm = data.join("false-alarm-reproduced");
    let alarm = alarm.to_str().unwrap();
    let plots = dep.dir.join("plots");
    let text = run(&[
        "assurance",
        "--replay",
        alarm,
        "--growth-test",
        "decay",
        "--plots",
        plots.to_str().unwrap(),
    ]);
    assert!(text.contains("no monitor trips over this replay"), "{text}");
    assert!(text.contains("recorded live at"), "{text}");
    let png = std::fs::read(plots.join("assurance.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG"), "{} bytes", png.len());
    let text = run(&["assurance", "--replay", alarm]);
    assert!(
        text.contains("TRIP at") && text.contains("vibration_growth"),
        "{text}"
    );
    let wrong = data.join("false-alarm-seed41");
    let text = run(&["assurance", "--replay", wrong.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["trips"][0]["monitor"], "vibration_growth", "{text}");
    // A wrong path is named.
    let out = dep.rig(&["assurance", "--replay", "/nonexistent/run"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/run"));
}
