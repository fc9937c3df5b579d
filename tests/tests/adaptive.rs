//! Issue 17, live: the payload-aware rig (`rig up --adaptive`) with real processes and real
//! iceoryx2. The start's own move identifies the bare beam and damping takes over once it
//! has; `rig payload --add-g 150` changes the beam; the next move (shaped for the bare beam,
//! the estimate held) leaves it ringing, which is identified as about 150 g: damping takes
//! over and the supervisor swaps, live, to h2-tuned made for that payload, with reason
//! "payload". The move after it is shaped for the new payload, and its time to rest is within
//! 25 % of the offline adaptive experiment's for the same scenario (the same code).

use flexdamp_msg::operator::SwapReason;
use flexdamp_sim::experiment::TipRest;
use std::time::Duration;
use tests::TestDeployment;

#[test]
fn the_adaptive_rig_identifies_a_new_payload_and_swaps_to_its_design() {
    let _serial = tests::serial();
    let mut dep = TestDeployment::new("adaptive", |_| {});
    let deployment = dep.deployment_file("controller = \"h2-tuned\"\n");
    let cfg = deployment.to_str().unwrap();
    dep.spawn_rig(&["up", "--config", cfg, "--keep-running", "--adaptive"]);
    let s = dep.wait_status(&deployment, Duration::from_secs(30), |s| {
        s.payload.is_some_and(|p| p.confidence >= 0.5) && s.mode == flexdamp_msg::RigMode::Damping
    });
    let s = s.unwrap_or_else(|| {
        panic!(
            "the first move's ringing was not identified, or damping did not take over\n{}",
            dep.logs()
        )
    });
    let p0 = s.payload.unwrap();
    assert!(
        p0.added_mass_g.is_some_and(|m| m.abs() <= 25.0),
        "bare beam identified as {p0:?}"
    );
    assert!(
        s.swaps.is_empty(),
        "nothing to schedule for the bare beam: {:?}",
        s.swaps
    );
    let ok = |args: &[&str]| dep.rig_ok(&deployment, args);
    ok(&["payload", "--add-g", "150"]);
    std::thread::sleep(Duration::from_millis(1500));
    ok(&["move", "--to", "0", "--time", "0.3"]);
    let s = dep.wait_status(&deployment, Duration::from_secs(20), |s| {
        s.swaps
            .iter()
            .any(|w| w.reason == SwapReason::Payload && w.switched)
    });
    let s = s.unwrap_or_else(|| panic!("no payload swap after 150 g and a move\n{}", dep.logs()));
    let p = s.payload.unwrap();
    let swap = s
        .swaps
        .iter()
        .find(|w| w.reason == SwapReason::Payload)
        .unwrap();
    eprintln!("after 150 g and a move: {p:?}; {swap:?}");
    // The design was made for the estimate the adaptive rig took; the offline run of the
    // same code, the same scenario, took 158 g and made it for 160 g.
    let cfg_rig = flexdamp_model::config::RigConfig::paper();
    let offline =
        flexdamp_sim::experiment::run_adaptive(&cfg_rig, Some("h2-tuned"), 150.0, 1).unwrap();
    let offline_g = offline.swaps[0].added_mass_g;
    eprintln!(
        "design for {} g live, {offline_g} g offline",
        swap.to_controller
    );
    let live_g: f64 = swap
        .to_controller
        .trim_start_matches("h2-tuned@")
        .trim_end_matches('g')
        .parse()
        .unwrap();
    assert!(
        (live_g - 150.0).abs() <= 25.0 && (live_g - offline_g).abs() <= 25.0,
        "design made for {live_g} g live, {offline_g} g offline"
    );
    assert!(
        swap.to_controller.starts_with("h2-tuned@"),
        "{:?}",
        swap.to_controller
    );
    assert_eq!(
        s.mode,
        flexdamp_msg::RigMode::Damping,
        "damping took over once the ringing was identified"
    );
    assert!(s.fallbacks.is_empty(), "{:?}", s.fallbacks);
    // Damping calms the rest of the ringing; then the move shaped for the new payload.
    std::thread::sleep(Duration::from_secs(6));
    ok(&["move", "--to", "40", "--time", "0.3"]);
    std::thread::sleep(Duration::from_secs(7));
    let s = dep
        .wait_status(&deployment, Duration::from_secs(5), |_| true)
        .unwrap();
    assert!(s.fallbacks.is_empty(), "{:?}", s.fallbacks);
    let rec = dep.down(&deployment);
    let states = rec.all::<flexdamp_msg::SupervisorState>().unwrap();
    let last = states
        .iter()
        .rfind(|st| st.move_id == 3)
        .copied()
        .expect("the third move in the recording");
    assert_eq!(last.shaper(), flexdamp_msg::ShaperKind::Zvd, "{last:?}");
    assert!(
        (last.move_shaper_hz - p.first_mode_hz).abs() < 0.1,
        "shaped for the payload identified: {last:?} vs {p:?}"
    );
    let truth = rec.all::<flexdamp_msg::SimTruth>().unwrap();
    let t0 = last.move_t0_ns;
    let (t_s, tip): (Vec<f64>, Vec<f64>) = truth
        .iter()
        .filter(|t| t.t_ns >= t0 && t.t_ns < t0 + 6_000_000_000)
        .map(|t| ((t.t_ns - t0) as f64 * 1e-9, t.tip_deflection_m))
        .unzip();
    let live = TipRest::of(&t_s, &tip, (last.move_end_ns() - t0) as f64 * 1e-9);
    let offline = offline.second.rest;
    eprintln!("the move after the swap, live: {live:?}; offline: {offline:?}");
    // The target: within 25 % of offline (measured 0.861 s live, 0.860 s offline;
    // h2-tuned after the plain move: 3.03 s). The tip's swing during the move: 46 mm, where
    // the plain move's is 171 mm.
    let (l, o) = (live.rest_s.expect("rests live"), offline.rest_s.unwrap());
    assert!(
        (l / o - 1.0).abs() <= 0.25,
        "rest live {l} s, offline {o} s"
    );
    assert!(live.peak_tip_move_m < 0.1, "{live:?}");
}
