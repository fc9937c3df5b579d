//! Issues 17 and 28, live: the payload-aware rig (`rig up --adaptive`) with real processes and
//! real iceoryx2, against the offline adaptive experiment of the same code and scenario. The
//! start's own move knows nothing of the payload: it is shaped for the whole payload band
//! (SI), held with PD's torque feedback, and the bank of payload models identifies the bare
//! beam from it. `rig payload --add-g 150` changes the beam and tells the rig so; the first
//! move with it is again shaped for the band and identifies about 150 g, and the supervisor
//! swaps, live, to h2-tuned made for that payload (reason "payload"), which does not take over
//! (the hold stays: no damping design at rest). The move after it is a ZVD for 150 g. Each
//! move's time to rest is within 10 % of offline.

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
        s.payload.is_some_and(|p| p.confidence >= 0.5)
    });
    let s = s.unwrap_or_else(|| panic!("the first move identified nothing\n{}", dep.logs()));
    let p0 = s.payload.unwrap();
    assert!(
        p0.added_mass_g.is_some_and(|m| m.abs() <= 10.0),
        "bare beam identified as {p0:?}"
    );
    assert!(
        s.swaps.is_empty(),
        "nothing to schedule for the bare beam: {:?}",
        s.swaps
    );
    assert_eq!(s.mode, flexdamp_msg::RigMode::Pd, "the hold, not damping");
    let ok = |args: &[&str]| dep.rig_ok(&deployment, args);
    // As offline: the payload goes on 1.5 s before the next move, 6 s after the first's start.
    std::thread::sleep(Duration::from_secs(4));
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
    let cfg_rig = flexdamp_model::config::RigConfig::paper();
    let offline =
        flexdamp_sim::experiment::run_adaptive(&cfg_rig, Some("h2-tuned"), 150.0, 1).unwrap();
    let offline_g = offline.swaps[0].added_mass_g;
    let live_g: f64 = swap
        .to_controller
        .trim_start_matches("h2-tuned@")
        .trim_end_matches('g')
        .parse()
        .unwrap();
    assert!(
        (live_g - 150.0).abs() <= 10.0 && (live_g - offline_g).abs() <= 10.0,
        "design made for {live_g} g live, {offline_g} g offline"
    );
    assert_eq!(s.mode, flexdamp_msg::RigMode::Pd, "the hold, not damping");
    assert!(s.fallbacks.is_empty(), "{:?}", s.fallbacks);
    std::thread::sleep(Duration::from_secs(4));
    ok(&["move", "--to", "40", "--time", "0.3"]);
    std::thread::sleep(Duration::from_secs(7));
    let s = dep
        .wait_status(&deployment, Duration::from_secs(5), |_| true)
        .unwrap();
    assert!(s.fallbacks.is_empty(), "{:?}", s.fallbacks);
    let rec = dep.down(&deployment);
    let states = rec.all::<flexdamp_msg::SupervisorState>().unwrap();
    let truth = rec.all::<flexdamp_msg::SimTruth>().unwrap();
    let live_rest = |move_id: u64| {
        let st = states
            .iter()
            .rfind(|st| st.move_id == move_id)
            .copied()
            .unwrap_or_else(|| panic!("move {move_id} in the recording"));
        let t0 = st.move_t0_ns;
        let (t_s, tip): (Vec<f64>, Vec<f64>) = truth
            .iter()
            .filter(|t| t.t_ns >= t0 && t.t_ns < t0 + 4_000_000_000)
            .map(|t| ((t.t_ns - t0) as f64 * 1e-9, t.tip_deflection_m))
            .unzip();
        (
            st,
            TipRest::of(&t_s, &tip, (st.move_end_ns() - t0) as f64 * 1e-9),
        )
    };
    // The bare beam's move (0 g), the first move with 150 g, the move after it, against the
    // offline run's: the 10 %.
    for (id, off, kind) in [
        (1, &offline.bare, flexdamp_msg::ShaperKind::Si),
        (2, &offline.first, flexdamp_msg::ShaperKind::Si),
        (3, &offline.second, flexdamp_msg::ShaperKind::Zvd),
    ] {
        let (st, live) = live_rest(id);
        assert_eq!(st.shaper(), kind, "move {id}: {st:?}");
        assert_eq!(st.hold(), flexdamp_msg::HoldLaw::TorqueFeedback);
        // A move made for the band is re-planned for the payload the bank reads during it.
        assert_eq!(
            st.move_replan().is_some(),
            kind == flexdamp_msg::ShaperKind::Si,
            "move {id}: {st:?}"
        );
        eprintln!("move {id} live: {live:?}\n  offline: {:?}", off.rest);
        let (l, o) = (
            live.rest_s.expect("rests live"),
            off.rest.rest_s.expect("rests offline"),
        );
        assert!(
            (l / o - 1.0).abs() <= 0.10,
            "move {id}: rest live {l} s, offline {o} s"
        );
    }
    let (last, _) = live_rest(3);
    assert!(
        (last.move_shaper_hz - p.first_mode_hz).abs() < 0.1,
        "shaped for the payload identified: {last:?} vs {p:?}"
    );
}
