//! Issue 17, live: the supervisor identifies the payload from the running rig's wrist torque
//! and encoder (real processes, real iceoryx2). A `pd` deployment lets the beam ring after
//! each move; `rig payload --add-g 150` puts a payload on the simulated beam, and after the
//! next move `rig status --json` comes to show it within ±25 g, with the mode, damping,
//! confidence and time of the fit; the estimates are recorded on `/rig/payload`. A move then
//! shaped for it (`rig move --shaper zvd`) leaves the tip a fraction of the swing the plain
//! move before it left.

use std::time::Duration;
use tests::TestDeployment;

#[test]
fn the_payload_put_on_the_running_rig_is_identified_after_the_next_move() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("payload", |_| {});
    let deployment = dep.deployment_file("controller = \"pd\"\n");
    dep.spawn_rig(&[
        "up",
        "--config",
        deployment.to_str().unwrap(),
        "--keep-running",
    ]);
    // The start's own move identifies the bare beam.
    let s = dep.wait_status(&deployment, Duration::from_secs(30), |s| {
        s.payload.is_some_and(|p| p.confidence >= 0.5)
    });
    let s = s.unwrap_or_else(|| panic!("no payload estimate after the first move\n{}", dep.logs()));
    let p = s.payload.unwrap();
    let m0 = p.added_mass_g.expect("a mass within the map");
    assert!(m0.abs() <= 25.0, "bare beam identified as {p:?}");
    let ok = |args: &[&str]| dep.rig_ok(&deployment, args);
    ok(&["payload", "--add-g", "150"]);
    // The beam rings on from the first move: let it calm and the payload change pass, so
    // that the window after the next move holds that move and the new beam only.
    std::thread::sleep(Duration::from_millis(2000));
    ok(&["move", "--to", "0", "--time", "0.3"]);
    // The first fits after the move still hold the hold before it in their window; the
    // estimate settles as the window fills with the new beam's ringing.
    let s = dep.wait_status(&deployment, Duration::from_secs(15), |s| {
        s.payload.is_some_and(|p| {
            p.confidence >= 0.5 && p.added_mass_g.is_some_and(|m| (m - 150.0).abs() <= 25.0)
        })
    });
    let s = s.unwrap_or_else(|| panic!("150 g never identified\n{}", dep.logs()));
    let p = s.payload.unwrap();
    eprintln!("after 150 g and a move: {p:?}");
    assert!(p.first_mode_hz > 1.6 && p.first_mode_hz < 2.0, "{p:?}");
    // The next move shaped (ZVD) for the mode just identified, once PD alone has let the
    // plain move's ringing die down (ζ ≈ 0.035: ~10 s): the beam barely rings after it,
    // where the plain move before it left it swinging.
    std::thread::sleep(Duration::from_secs(10));
    ok(&["move", "--to", "40", "--time", "0.3", "--shaper", "zvd"]);
    std::thread::sleep(Duration::from_millis(3500));
    let rec = dep.down(&deployment);
    let states = rec.all::<flexdamp_msg::SupervisorState>().unwrap();
    let of = |id: u64| *states.iter().find(|s| s.move_id == id).unwrap();
    let (plain, shaped) = (of(2), of(3));
    assert_eq!(shaped.shaper(), flexdamp_msg::ShaperKind::Zvd);
    assert!(
        (shaped.move_shaper_hz - p.first_mode_hz).abs() < 0.2,
        "{shaped:?}"
    );
    let truth = rec.all::<flexdamp_msg::SimTruth>().unwrap();
    let swing_after = |st: &flexdamp_msg::SupervisorState| {
        let end = st.move_end_ns();
        truth
            .iter()
            .filter(|t| t.t_ns > end && t.t_ns < end + 1_500_000_000)
            .map(|t| t.tip_deflection_m.abs())
            .fold(0.0, f64::max)
    };
    let (a, b) = (swing_after(&plain), swing_after(&shaped));
    eprintln!(
        "tip swing after the move: plain {:.1} mm, shaped {:.1} mm",
        a * 1e3,
        b * 1e3
    );
    assert!(b < 0.2 * a, "plain {a} m, shaped {b} m");
    let recorded = rec.all::<flexdamp_msg::PayloadEstimate>().unwrap();
    assert!(
        recorded.len() >= 2
            && recorded
                .iter()
                .any(|e| (e.added_mass_g - 150.0).abs() <= 25.0),
        "{recorded:?}"
    );
}
