//! The whole shell, in-process, on the fake host: no process is spawned, no shared memory
//! is opened, time is the world's and advances only when a test says so.

use super::*;
use crate::deploy::Deployment;
use crate::sup::fake::{FakeHost, World};
use crate::sup::host::Signal;
use crate::sup::plan::PlannedProc;
use flexdamp_msg::operator::InjectedFault;
use flexdamp_msg::operator::{ControllerRef, Request, SwapReason};
use flexdamp_msg::ShaperKind;
use flexdamp_msg::SimCommandKind;
use std::cell::RefCell;
use std::rc::Rc;

const MS: u64 = 1_000_000;

struct Rig {
    sup: Supervisor<FakeHost>,
    world: Rc<RefCell<World>>,
    _dir: TempDir,
}

/// A folder of the test's own (a payload's design file is written into the run's folder).
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn rig_with(edit: impl FnOnce(&mut Deployment)) -> Rig {
    rig_on(edit, None)
}

/// A supervisor on a fresh world, or (`successor`) a second one, with its own pid, on the
/// world a first one left when it died.
fn rig_on(edit: impl FnOnce(&mut Deployment), successor: Option<(Rc<RefCell<World>>, u32)>) -> Rig {
    let mut dep = Deployment::load(None).expect("the embedded deployment");
    edit(&mut dep);
    dep.validate().expect("a valid deployment");
    let cfg = RigConfig::paper();
    let dir = std::env::temp_dir().join(format!(
        "flexdamp-shell-{}-{:?}-{}",
        std::process::id(),
        std::thread::current().id(),
        successor.as_ref().map_or(0, |(_, pid)| *pid)
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let procs = ProcessKind::LAUNCH_ORDER
        .into_iter()
        .map(|kind| PlannedProc {
            kind,
            spec: dep.spec(kind.name()).clone(),
            config_path: dir.join("rig.toml"),
        })
        .collect();
    let controller = crate::sup::procs::ControllerChoice::named(
        flexdamp_model::presets::Controller::from_name("controller", &dep.controller).unwrap(),
    );
    let period_ns = (1e9 / cfg.model.sample_rate_hz) as u64;
    let noise = cfg.torque_sensor.noise_std_nm;
    let mut plan = RunPlan::from_parts(dep, cfg, dir.clone(), controller, procs, Vec::new());
    plan.keep_running = true;
    let (host, world) = match successor {
        None => FakeHost::new(period_ns, noise),
        Some((world, pid)) => (FakeHost::successor(world.clone(), pid), world),
    };
    let sup = Supervisor::with_host(plan, host, Arc::new(AtomicBool::new(false)), None).unwrap();
    Rig {
        sup,
        world,
        _dir: TempDir(dir),
    }
}

fn rig() -> Rig {
    rig_with(|_| {})
}

impl Rig {
    /// Ticks for `ms` of the world's time.
    fn run_ms(&mut self, ms: u64) {
        let end = self.now() + ms * MS;
        while self.now() < end {
            self.world.borrow_mut().now_ns += TICK.as_nanos() as u64;
            assert_eq!(self.sup.tick().expect("a tick"), Flow::Continue);
        }
    }

    /// Ticks until `done` holds, at most `ms`; returns whether it did.
    fn run_until(&mut self, ms: u64, done: impl Fn(&World) -> bool) -> bool {
        let end = self.now() + ms * MS;
        while self.now() < end {
            if done(&self.world.borrow()) {
                return true;
            }
            self.run_ms(2);
        }
        done(&self.world.borrow())
    }

    fn now(&self) -> u64 {
        self.world.borrow().now_ns
    }

    fn up(&mut self) {
        self.sup.launch().expect("launch");
        assert!(
            self.run_until(3000, |w| w.state().move_id > 0),
            "the experiment never started: {:?}",
            self.events()
        );
    }

    fn mode(&self) -> RigMode {
        let w = self.world.borrow();
        w.state().mode_at(w.now_ns)
    }

    fn request(&mut self, r: Request) -> Reply {
        let token = self.world.borrow_mut().request(r);
        self.run_ms(4);
        self.world
            .borrow()
            .reply(token)
            .cloned()
            .expect("answered within a tick")
    }

    fn events(&self) -> Vec<String> {
        self.world
            .borrow()
            .events
            .iter()
            .map(|e| e.text().to_string())
            .collect()
    }

    fn status(&mut self) -> flexdamp_msg::operator::StatusReport {
        match self.request(Request::Status) {
            Reply::Status(s) => *s,
            other => panic!("{other:?}"),
        }
    }

    /// Runs the paper's experiment past its move.
    fn after_the_move(&mut self) {
        self.up();
        let end = self.world.borrow().state().move_end_ns();
        let wait = (end.saturating_sub(self.now()) / MS) + 50;
        self.run_ms(wait);
    }
}

#[test]
fn bring_up_starts_every_process_in_launch_order_the_loop_clock_last() {
    let mut r = rig();
    r.sup.launch().unwrap();
    let w = r.world.borrow();
    let kinds: Vec<ProcessKind> = w.procs.values().map(|p| p.kind).collect();
    assert_eq!(kinds, ProcessKind::LAUNCH_ORDER.to_vec());
    assert_eq!(*kinds.last().unwrap(), ProcessKind::Sensor);
    // The clock waited for the others' first heartbeats, not the whole of CLOCK_WAIT_S.
    assert!(
        w.now_ns < 1_000_000_000 + 500 * MS,
        "waited until {}",
        w.now_ns
    );
    let est = w
        .procs
        .values()
        .find(|p| p.kind == ProcessKind::Estimator)
        .unwrap();
    assert!(
        est.args
            .windows(2)
            .any(|a| a == ["--controller", "h2-tuned"]),
        "{:?}",
        est.args
    );
    assert!(est.instance > 0);
    assert!(
        w.state().revision > 0,
        "the state is published before anything starts"
    );
}

#[test]
fn the_experiment_moves_in_pd_and_damping_takes_over_at_the_moves_end() {
    let mut r = rig();
    r.up();
    let st = r.world.borrow().state();
    assert_eq!(RigMode::from_wire(st.mode), RigMode::Pd);
    assert_eq!(RigMode::from_wire(st.next_mode), RigMode::Damping);
    assert!(
        (st.move_to_rad - 40f64.to_radians()).abs() < 1e-6,
        "{}",
        st.move_to_rad
    );
    r.after_the_move();
    assert_eq!(r.mode(), RigMode::Damping);
    assert!(
        r.events()
            .iter()
            .any(|e| e.contains("pd → damping (the move ended)")),
        "{:?}",
        r.events()
    );
}

#[test]
fn a_crashed_estimator_holds_the_rig_safe_then_its_restart_takes_over_where_it_was() {
    let mut r = rig();
    r.after_the_move();
    let (pid, old) = r.world.borrow().estimators()[0];
    r.world.borrow_mut().crash(pid);
    r.run_ms(4);
    assert_eq!(r.mode(), RigMode::SafeHold);
    assert!(
        r.world.borrow().said("estimator-proc (pid"),
        "{:?}",
        r.events()
    );
    assert!(r.run_until(2000, |w| w.estimators().iter().any(|&(_, i)| i != old)));
    let new = r.world.borrow().estimators()[0].1;
    assert!(r.run_until(2000, |w| w.state().active_instance == new));
    assert_eq!(r.mode(), RigMode::Damping, "{:?}", r.events());
    let s = r.status();
    let est = s
        .processes
        .iter()
        .find(|p| p.name == "estimator-proc")
        .unwrap();
    assert_eq!(est.restarts, 1);
}

#[test]
fn a_hung_process_is_killed_at_its_heartbeat_deadline_and_restarted() {
    let mut r = rig();
    r.up();
    let pid = r.world.borrow().pid_of(ProcessKind::Actuator).unwrap();
    r.world.borrow_mut().procs.get_mut(&pid).unwrap().hung = true;
    // heartbeat_timeout_s = 0.3 s: not yet at 0.2 s, killed by 0.5 s.
    r.run_ms(200);
    assert!(r.world.borrow().procs[&pid].signals.is_empty());
    r.run_ms(300);
    assert_eq!(r.world.borrow().procs[&pid].signals, vec![Signal::Kill]);
    assert!(
        r.world.borrow().said("made no progress for"),
        "{:?}",
        r.events()
    );
    assert!(r.run_until(2000, |w| w
        .pid_of(ProcessKind::Actuator)
        .is_some_and(|p| p != pid)));
    assert!(r.world.borrow().said("actuator-proc restarted (restart 1)"));
}

/// A supervisor descheduled by `stall` (on the world) kills no process for the heartbeats it
/// could not see.
fn assert_stall_forgiven(stall: impl FnOnce(&mut World)) {
    let mut r = rig();
    r.up();
    stall(&mut r.world.borrow_mut());
    r.sup.tick().unwrap();
    r.run_ms(50);
    assert!(
        !r.world.borrow().said("made no progress"),
        "{:?}",
        r.events()
    );
}

#[test]
fn a_stalled_supervisor_forgives_the_heartbeats_it_could_not_see() {
    // The supervisor itself is descheduled for 1 s: every process looks silent.
    assert_stall_forgiven(|w| w.now_ns += 1_000_000_000);
}

#[test]
fn a_supervisor_stopped_within_a_tick_forgives_the_heartbeats_it_could_not_see() {
    // SIGSTOP for 4 s after this tick has read its heartbeats, before it judges them.
    assert_stall_forgiven(|w| w.stall_in_samples_ns = 4_000_000_000);
}

#[test]
fn a_swap_runs_in_shadow_switches_bumplessly_and_keeps_the_old_instance_on_probation() {
    let mut r = rig();
    r.after_the_move();
    let old = r.world.borrow().state().active_instance;
    let reply = r.request(Request::Swap {
        controller: ControllerRef::Preset("lqr-tuned".into()),
    });
    let Reply::SwapStarted { instance, .. } = reply else {
        panic!("{reply:?}");
    };
    assert!(
        r.run_until(1000, |w| w.state().active_instance == instance),
        "{:?}",
        r.events()
    );
    let s = r.status();
    assert_eq!(s.active_controller.controller, "lqr-tuned");
    assert_eq!(s.swaps_total, 1);
    assert!(s.swaps[0].switched);
    let p = s.probation.expect("the old instance is on probation");
    assert_eq!(p.instance, old);
    assert_eq!(p.controller, "h2-tuned");
    // Still running, in shadow.
    assert!(r.world.borrow().estimators().iter().any(|&(_, i)| i == old));
    // A second swap while one is in progress is refused.
    let again = r.request(Request::Swap {
        controller: ControllerRef::Preset("h2-paper".into()),
    });
    assert!(matches!(again, Reply::SwapStarted { .. }), "{again:?}");
    let third = r.request(Request::Swap {
        controller: ControllerRef::Preset("h2-tuned".into()),
    });
    assert!(
        matches!(third, Reply::Refused(Refusal::SwapInProgress { .. })),
        "{third:?}"
    );
}

#[test]
fn a_trip_during_probation_rolls_back_to_the_instance_on_probation() {
    let mut r = rig();
    r.after_the_move();
    let old = r.world.borrow().state().active_instance;
    let Reply::SwapStarted { instance, .. } = r.request(Request::Swap {
        controller: ControllerRef::Preset("lqr-tuned".into()),
    }) else {
        panic!("no swap")
    };
    assert!(r.run_until(1000, |w| w.state().active_instance == instance));
    // The new instance's estimate goes non-finite: the monitors trip, and the rig falls back
    // to the instance on probation, bumplessly.
    {
        let mut w = r.world.borrow_mut();
        let pid = w
            .estimators()
            .into_iter()
            .find(|&(_, i)| i == instance)
            .unwrap()
            .0;
        w.procs.get_mut(&pid).unwrap().innovation = f64::NAN;
    }
    assert!(
        r.run_until(1000, |w| w.state().active_instance == old),
        "{:?}",
        r.events()
    );
    let s = r.status();
    assert_eq!(s.fallbacks_total, 1, "{:?}", s.fallbacks);
    assert_eq!(s.fallbacks[0].to, "h2-tuned");
    assert_eq!(s.fallbacks[0].to_instance, Some(old));
    assert_eq!(s.swaps_total, 2);
    assert_eq!(s.swaps[1].reason, SwapReason::Fallback);
    assert!(s.swaps[1].switched);
    assert_eq!(s.active_controller.controller, "h2-tuned");
    // The bad instance is no one's probation: it is stopped soon after.
    assert!(s.probation.is_none());
    assert!(r.run_until(500, |w| !w.estimators().iter().any(|&(_, i)| i == instance)));
}

#[test]
fn fault_injection_is_refused_unless_the_deployment_allows_it() {
    let mut r = rig();
    r.up();
    let reply = r.request(Request::InjectFault {
        fault: InjectedFault::TorqueStuck,
    });
    assert_eq!(reply, Reply::Refused(Refusal::FaultInjectionOff));
    assert!(reply_text(&reply).contains("fault_injection = true"));
    let mut r = rig_with(|d| d.fault_injection = true);
    r.up();
    // The bias limit is the configured sensor's range.
    let range = r.sup.config().torque_sensor.range_nm;
    let too_big = r.request(Request::InjectFault {
        fault: InjectedFault::TorqueBias { nm: range * 1.5 },
    });
    assert!(
        matches!(too_big, Reply::Refused(Refusal::BiasOutOfRange { range_nm, .. }) if range_nm == range),
        "{too_big:?}"
    );
    let ok = r.request(Request::InjectFault {
        fault: InjectedFault::TorqueBias { nm: range * 0.5 },
    });
    assert!(matches!(ok, Reply::Done { .. }), "{ok:?}");
    let sims = r.world.borrow().sims.clone();
    assert_eq!(sims.last().unwrap().kind, SimCommandKind::TorqueBias as u32);
    // The estimator's state: SIGUSR1 to the active instance.
    let ok = r.request(Request::InjectFault {
        fault: InjectedFault::EstimatorState,
    });
    assert!(matches!(ok, Reply::Done { .. }), "{ok:?}");
    let (pid, _) = r.world.borrow().estimators()[0];
    assert_eq!(r.world.borrow().procs[&pid].signals, vec![Signal::Usr1]);
}

#[test]
fn operator_moves_strikes_and_payloads_are_checked_before_anything_is_sent() {
    let mut r = rig();
    r.after_the_move();
    let shaped = r.request(Request::Move {
        to_rad: 0.1,
        duration_s: 1.0,
        shaper: ShaperKind::Zvd,
    });
    assert!(
        matches!(shaped, Reply::Refused(Refusal::NoPayloadEstimate { ref detail }) if detail.contains("no payload estimate")),
        "{shaped:?}"
    );
    let strike = r.request(Request::Impulse { impulse_n_s: 5.0 });
    assert!(
        matches!(strike, Reply::Refused(Refusal::ImpulseOutOfRange { .. })),
        "{strike:?}"
    );
    assert!(r.world.borrow().sims.is_empty());
    let ok = r.request(Request::Impulse { impulse_n_s: 0.05 });
    assert!(matches!(ok, Reply::Done { .. }), "{ok:?}");
    let ok = r.request(Request::Payload {
        added_mass_g: 100.0,
    });
    assert!(matches!(ok, Reply::Done { .. }), "{ok:?}");
    let sims = r.world.borrow().sims.clone();
    assert_eq!(sims.len(), 2);
    assert_eq!(sims[1].kind, SimCommandKind::AddedMass as u32);
    assert!((sims[1].value - 0.1).abs() < 1e-12);
    let mv = r.request(Request::Move {
        to_rad: 0.2,
        duration_s: 1.0,
        shaper: ShaperKind::None,
    });
    assert!(matches!(mv, Reply::Done { .. }), "{mv:?}");
    assert!((r.world.borrow().state().move_to_rad - 0.2).abs() < 1e-12);
}

#[test]
fn a_restarted_rig_is_held_safe_then_rehomed() {
    let mut r = rig();
    r.after_the_move();
    let pid = r.world.borrow().pid_of(ProcessKind::RigSim).unwrap();
    r.world.borrow_mut().crash(pid);
    r.run_ms(4);
    assert_eq!(r.mode(), RigMode::SafeHold);
    assert!(
        r.run_until(3000, |w| w.said("re-homing after the rig restarted")),
        "{:?}",
        r.events()
    );
}

#[test]
fn a_foreign_loop_process_is_asked_to_stop_then_killed() {
    let mut r = rig();
    r.up();
    r.world
        .borrow_mut()
        .foreign
        .push(("estimator-proc".into(), 777_777));
    r.run_ms(600);
    assert!(r
        .world
        .borrow()
        .said("pid 777777) was not launched by this supervisor: SIGTERM"));
    r.run_ms(2600);
    assert!(r.world.borrow().said("SIGKILL"), "{:?}", r.events());
    assert_eq!(r.status().foreign.len(), 1);
}

#[test]
fn down_stops_the_actuator_first_and_the_recorder_last_then_closes_the_ports() {
    let mut r = rig();
    r.up();
    let token = r.world.borrow_mut().request(Request::Down);
    r.world.borrow_mut().now_ns += TICK.as_nanos() as u64;
    assert_eq!(r.sup.tick().unwrap(), Flow::Done);
    assert!(matches!(
        r.world.borrow().reply(token),
        Some(Reply::Done { .. })
    ));
    let leftovers = r.sup.shutdown();
    assert!(leftovers.is_empty());
    let w = r.world.borrow();
    assert!(w.closed);
    assert_eq!(RigMode::from_wire(w.state().mode), RigMode::Off);
    let mut stopped: Vec<_> = w
        .procs
        .values()
        .filter(|p| p.signals == [Signal::Term])
        .map(|p| p.kind)
        .collect();
    stopped.dedup();
    assert_eq!(stopped.len(), 5, "every process got SIGTERM: {stopped:?}");
    drop(w);
    let report = r.sup.report(leftovers);
    assert_eq!(report.restarts, 0);
    assert!(report.fallbacks.is_empty());
}

#[test]
fn a_deployment_that_never_beats_fails_at_the_bring_up_limit() {
    let mut r = rig();
    r.world.borrow_mut().mute = true;
    r.sup.launch().unwrap();
    let mut failed = None;
    for _ in 0..20_000 {
        r.world.borrow_mut().now_ns += 2 * MS;
        if let Err(e) = r.sup.tick() {
            failed = Some(e.to_string());
            break;
        }
    }
    let e = failed.expect("the bring-up limit");
    assert!(e.contains("did not come up within 20 s"), "{e}");
}

#[test]
fn a_payload_identified_after_a_move_schedules_its_design_and_the_hold_stays() {
    let mut r = rig_with(|d| d.adaptive = true);
    // The beam carries 150 g: after each move the wrist torque rings at its first mode.
    let cfg = RigConfig::paper();
    let map = flexdamp_model::payload::PayloadMap::new(&cfg, cfg.truth.modes, 1000.0, 5.0).unwrap();
    let hz = map.mode_hz(150.0);
    {
        let mut w = r.world.borrow_mut();
        w.ringing = Some((hz, 0.03));
        w.ringing_nm = 0.4;
    }
    r.up();
    // The adaptive rig holds every move's end with PD's torque feedback (issue 28), and no
    // damping design takes over at rest, identified or not.
    let st = r.world.borrow().state();
    assert_eq!(RigMode::from_wire(st.next_mode), RigMode::Pd);
    assert_eq!(st.hold(), flexdamp_msg::HoldLaw::TorqueFeedback);
    assert!(
        r.run_until(8000, |w| w.said("payload scheduling")),
        "{:?}",
        r.events()
    );
    assert_eq!(r.mode(), RigMode::Pd, "{:?}", r.events());
    let e = *r
        .world
        .borrow()
        .payloads
        .last()
        .expect("an estimate published");
    assert!(
        (e.first_mode_hz - hz).abs() < 0.05 * hz,
        "{} Hz against {hz}",
        e.first_mode_hz
    );
    assert!(
        r.run_until(2000, |w| w.state().active_instance != st.active_instance),
        "{:?}",
        r.events()
    );
    let s = r.status();
    assert_eq!(s.swaps_total, 1, "{:?}", s.swaps);
    assert_eq!(s.swaps[0].reason, SwapReason::Payload);
    assert!(
        s.active_controller.controller.starts_with("h2-tuned@"),
        "{}",
        s.active_controller.controller
    );
}

#[test]
fn a_bus_leaving_op_and_coming_back_is_an_event_and_in_the_status() {
    let mut r = rig();
    r.up();
    let mut b = flexdamp_msg::BusStatus {
        devices: 4,
        expected_wkc: 6,
        last_wkc: 6,
        state: flexdamp_msg::BusState::Op as u32,
        ..flexdamp_msg::BusStatus::default()
    };
    b.al_states[..4].copy_from_slice(&[8, 8, 8, 8]);
    r.world.borrow_mut().bus.push(b);
    r.run_ms(4);
    assert!(
        r.world.borrow().said("bus: 4 devices in OP"),
        "{:?}",
        r.events()
    );
    b.state = flexdamp_msg::BusState::Degraded as u32;
    b.al_states[2] = 4;
    b.last_wkc = 4;
    b.wkc_errors = 1;
    r.world.borrow_mut().bus.push(b);
    r.run_ms(4);
    assert!(
        r.world
            .borrow()
            .said("bus: Degraded: AL states [8, 8, 4, 8], working counter 4 of 6"),
        "{:?}",
        r.events()
    );
    let s = r.status();
    let bus = s.bus.expect("the bus in the status");
    assert_eq!(bus.state, flexdamp_msg::BusState::Degraded);
    assert_eq!(bus.al_states, vec![8, 8, 4, 8]);
    assert_eq!(s.io, "sim");
}

/// What the operator's terminal shows of a reply.
/// The first supervisor dies (SIGKILL: no shutdown, its record stays) and a second one comes
/// up on the same world.
fn successor(r: Rig) -> Rig {
    let Rig { sup, world, _dir } = r;
    drop(sup);
    let mut next = rig_on(|_| {}, Some((world, 5151)));
    next.sup.launch().expect("bring-up");
    next
}

fn spawned(r: &Rig) -> usize {
    r.world.borrow().procs.len()
}

#[test]
fn every_state_tells_the_loop_how_long_to_run_without_a_supervisor() {
    let mut r = rig();
    r.up();
    let st = r.world.borrow().state();
    assert_eq!(
        st.orphan_hold_ns, 3_000_000_000,
        "the default orphan_hold_s"
    );
    assert!(
        r.world.borrow().record.is_some(),
        "a record for a successor"
    );
}

#[test]
fn a_successor_adopts_the_running_loop_with_the_same_state_and_no_restart() {
    let mut r = rig();
    r.after_the_move();
    assert_eq!(r.mode(), RigMode::Damping);
    let before = r.world.borrow().state();
    let pids: Vec<u32> = r.status().processes.iter().map(|p| p.pid).collect();
    let n = spawned(&r);
    let mut r = successor(r);
    assert_eq!(spawned(&r), n, "nothing was started");
    let after = r.world.borrow().state();
    assert_eq!(after.revision, before.revision + 1);
    assert_eq!(after.supervisor_pid, 5151);
    for (what, a, b) in [
        ("mode", after.mode, before.mode),
        ("next_mode", after.next_mode, before.next_mode),
    ] {
        assert_eq!(a, b, "{what}");
    }
    assert_eq!(after.active_instance, before.active_instance);
    assert_eq!(after.move_id, before.move_id, "no new move: no bump");
    assert_eq!(after.move_to_rad, before.move_to_rad);
    assert_eq!(after.torque_tare_nm, before.torque_tare_nm);
    r.run_ms(1000);
    let s = r.status();
    assert!(s.adopted);
    let mut now: Vec<u32> = s.processes.iter().map(|p| p.pid).collect();
    let mut was = pids.clone();
    now.sort();
    was.sort();
    assert_eq!(now, was, "the same processes");
    let a = s.adoption.expect("the adoption report");
    assert_eq!(a.adopted.len(), 5);
    assert!(a.restarted.is_empty() && a.lost.is_empty(), "{a:?}");
    assert!(a.without_supervisor_s.is_some(), "{a:?}");
    assert_eq!(s.mode, RigMode::Damping, "{:?}", r.events());
    assert!(
        !r.world
            .borrow()
            .states
            .iter()
            .any(|st| RigMode::from_wire(st.mode) == RigMode::SafeHold),
        "no safe action at the takeover"
    );
    // The adopted loop is the supervisor's: a move and a shutdown work as usual.
    let reply = r.request(Request::Move {
        to_rad: 0.2,
        duration_s: 0.5,
        shaper: ShaperKind::None,
    });
    assert!(matches!(reply, Reply::Done { .. }), "{reply:?}");
    r.sup.shutdown();
    assert!(
        r.world.borrow().record.is_none(),
        "a clean stop leaves nothing to adopt"
    );
    assert!(r.world.borrow().estimators().is_empty());
}

#[test]
fn a_successor_restarts_an_estimator_that_died_with_no_supervisor() {
    let mut r = rig();
    r.after_the_move();
    let est = r.world.borrow().pid_of(ProcessKind::Estimator).unwrap();
    r.world.borrow_mut().crash(est);
    r.world.borrow_mut().procs.get_mut(&est).unwrap().alive = false;
    let n = spawned(&r);
    let mut r = successor(r);
    assert!(
        r.run_until(3000, |w| RigMode::from_wire(w.state().mode)
            == RigMode::Damping
            && w.estimators().len() == 1
            && w.procs.len() == n + 1),
        "{:?}",
        r.events()
    );
    let a = r.status().adoption.expect("adopted");
    assert_eq!(a.adopted.len(), 4);
    assert_eq!(a.restarted.len(), 1, "{a:?}");
}

#[test]
fn a_deployment_without_its_loop_clock_is_stopped_and_started_fresh() {
    let mut r = rig();
    r.after_the_move();
    let sensor = r.world.borrow().pid_of(ProcessKind::Sensor).unwrap();
    r.world.borrow_mut().crash(sensor);
    r.world.borrow_mut().procs.get_mut(&sensor).unwrap().alive = false;
    let old: Vec<u32> = r.world.borrow().procs.keys().copied().collect();
    let r = successor(r);
    let w = r.world.borrow();
    for pid in &old {
        assert!(
            w.procs[pid].exited.is_some(),
            "pid {pid} of the old deployment still runs"
        );
    }
    assert_eq!(w.procs.len(), old.len() + 5, "a fresh deployment");
    drop(w);
    assert!(r.world.borrow().said("sensor-proc"), "{:?}", r.events());
}

#[test]
fn a_swap_under_way_when_the_supervisor_died_is_aborted_and_the_old_controller_kept() {
    let mut r = rig();
    r.after_the_move();
    let old = r.world.borrow().state().active_instance;
    let Reply::SwapStarted { instance, .. } = r.request(Request::Swap {
        controller: ControllerRef::Preset("lqr-tuned".into()),
    }) else {
        panic!()
    };
    assert_eq!(r.world.borrow().estimators().len(), 2, "the shadow runs");
    let mut r = successor(r);
    r.run_ms(500);
    let w = r.world.borrow();
    assert_eq!(w.state().active_instance, old);
    assert_eq!(w.state().next_instance, 0);
    assert!(
        w.estimators().iter().all(|&(_, i)| i != instance),
        "the shadow is stopped"
    );
    drop(w);
    let a = r.status().adoption.unwrap();
    assert!(
        matches!(
            a.lost[..],
            [flexdamp_msg::operator::LostState::SwapAborted { .. }]
        ),
        "{a:?}"
    );
}

fn reply_text(r: &Reply) -> String {
    crate::client::message(r)
}
