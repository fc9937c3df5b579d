//! The real-time path allocates nothing: the loop the processes run ([`Loop`]: sensor-proc's
//! acquisition, estimator-proc's controller step, actuator-proc's acceptance, law, watchdog
//! and DAC write) on the simulated rig (its conversions, its plant's advance, a strike) runs
//! thousands of times under a counting allocator.

use flexdamp_control::pipeline::{ActuatorStage, CommandPath, EstimatorStage, Loop, SensorStage};
use flexdamp_model::config::RigConfig;
use flexdamp_model::presets::preset_design;
use flexdamp_msg::{RigMode, SimCommand, SupervisorState};
use flexdamp_sim::rig::SimRig;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ARMED.try_with(|a| a.get()).unwrap_or(false) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ARMED.try_with(|a| a.get()).unwrap_or(false) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

// The counter is shared: the tests take turns.
static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());

const PERIOD: u64 = 5_000_000;

/// Standalone, with every tenth command lost: the actuator's deadline path runs too.
#[test]
fn each_process_step_allocates_nothing() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    ALLOCATIONS.store(0, Ordering::SeqCst);
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "h2-paper").unwrap();
    let mut lp = Loop::new(
        SensorStage::new(&cfg),
        EstimatorStage::standalone(&cfg, Some(&design), 1).unwrap(),
        ActuatorStage::standalone(&cfg, 1),
    );
    let mut rig = SimRig::new(&cfg, 0.0, 2, PERIOD).unwrap();
    let mut writes = 0;
    ARMED.with(|a| a.set(true));
    for n in 1..3000u64 {
        let path = if n % 10 == 0 {
            CommandPath::Lost
        } else {
            CommandPath::Delivered
        };
        writes += lp
            .run_sample_with(&mut rig, n, n * PERIOD, None, path)
            .writes();
    }
    ARMED.with(|a| a.set(false));
    assert!(writes >= 2990, "one write per sample: {writes}");
    assert!(lp.actuator.safe_actions > 250);
    assert_eq!(
        ALLOCATIONS.load(Ordering::SeqCst),
        0,
        "allocations in a process step"
    );
}

/// The offline experiment's loop: the move, the switch to damping, a strike of the tip.
#[test]
fn one_loop_iteration_allocates_nothing() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    ALLOCATIONS.store(0, Ordering::SeqCst);
    let cfg = RigConfig::paper();
    // The paper's observer and the H∞ central controller with its worst-case terms.
    for preset in ["h2-tuned", "hinf-robust"] {
        let design = preset_design(&cfg, preset).unwrap();
        let mut lp = Loop::new(
            SensorStage::new(&cfg),
            EstimatorStage::standalone(&cfg, Some(&design), 1).unwrap(),
            ActuatorStage::standalone(&cfg, 1),
        );
        let mut rig = SimRig::new(&cfg, 0.03, 1, PERIOD).unwrap();
        let mut damping_steps = 0;
        let strike = SimCommand {
            kind: flexdamp_msg::SimCommandKind::Strike as u32,
            value: 0.5,
            ..Default::default()
        };
        ARMED.with(|a| a.set(true));
        for n in 1..2000u64 {
            let rec = lp.run_sample(&mut rig, n, n * PERIOD, None);
            damping_steps +=
                usize::from(rec.command.law == flexdamp_msg::ControlLaw::Damping as u32);
            if n == 1000 {
                let _ = rig.on_command(&strike);
            }
            // rig-sim's hardware-timed conversion of the next grid instant, ahead of it.
            let _ = rig.convert_on_grid(n * PERIOD + PERIOD / 2, Some(n));
        }
        ARMED.with(|a| a.set(false));
        assert!(damping_steps > 1000, "{preset}: the damping path ran");
        assert_eq!(
            ALLOCATIONS.load(Ordering::SeqCst),
            0,
            "{preset}: allocations on the real-time path"
        );
    }
    // The counter itself counts: one deliberate allocation while armed.
    ARMED.with(|a| a.set(true));
    let v = std::hint::black_box(vec![1u8; 16]);
    ARMED.with(|a| a.set(false));
    drop(v);
    assert_eq!(ALLOCATIONS.load(Ordering::SeqCst), 1);
}

/// The same loop under a supervisor — its state read every sample, the scheduled PD →
/// DAMPING switch, SAFE_HOLD and OFF answered at once, an instance switch — and each
/// process's heartbeat (the actuator's with its latency percentiles).
#[test]
fn supervised_steps_and_heartbeats_allocate_nothing() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    ALLOCATIONS.store(0, Ordering::SeqCst);

    use flexdamp_runtime::health::{with_latency, HeartbeatClock};
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "h2-tuned").unwrap();
    let mut lp = Loop::new(
        SensorStage::new(&cfg),
        EstimatorStage::new(&cfg, Some(&design), 1).unwrap(),
        ActuatorStage::new(&cfg),
    );
    let mut rig = SimRig::new(&cfg, 0.0, 3, PERIOD).unwrap();
    let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).unwrap();
    let mut beats = [
        HeartbeatClock::new(flexdamp_msg::ProcessKind::Sensor, 0),
        HeartbeatClock::new(flexdamp_msg::ProcessKind::Estimator, 1),
        HeartbeatClock::new(flexdamp_msg::ProcessKind::Actuator, 0),
    ];
    let mut st = SupervisorState {
        mode: RigMode::Pd as u32,
        next_mode: RigMode::Damping as u32,
        mode_switch_ns: 340 * PERIOD,
        active_instance: 1,
        move_id: 1,
        move_from_rad: 0.0,
        move_to_rad: 0.7,
        move_t0_ns: 280 * PERIOD,
        move_duration_s: 0.3,
        ..Default::default()
    };
    let (mut writes, mut sent, mut damping, mut off) = (0u64, 0u64, 0u64, 0u64);
    ARMED.with(|a| a.set(true));
    for n in 1..3000u64 {
        let t = n * PERIOD;
        match n {
            1500 => {
                st.mode = RigMode::SafeHold as u32;
                st.next_mode = RigMode::SafeHold as u32;
                st.mode_switch_ns = 0;
            }
            1700 => {
                st.mode = RigMode::Damping as u32;
                st.next_mode = RigMode::Damping as u32;
                st.next_instance = 1;
                st.instance_switch_seq = 1800;
            }
            2900 => {
                st.mode = RigMode::Off as u32;
                st.next_mode = RigMode::Off as u32;
            }
            _ => {}
        }
        let rec = lp.run_sample(&mut rig, n, t, Some(&st));
        writes += rec.writes();
        damping += u64::from(lp.estimator.mode() == RigMode::Damping);
        if let Some(d) = rec.answer {
            let _ = hist.record(30_000 + n);
            off += u64::from(d.source == flexdamp_msg::Source::Zero);
        }
        for b in &mut beats {
            if let Some(hb) = b.due(t) {
                let hb = with_latency(hb, &hist);
                sent += 1;
                std::hint::black_box(hb);
            }
        }
    }
    ARMED.with(|a| a.set(false));
    assert!(writes >= 2990, "one write per sample: {writes}");
    assert!(damping > 1000, "the damping path ran: {damping}");
    assert!(off >= 99, "OFF answered at once: {off}");
    assert!(sent > 200, "heartbeats sent: {sent}");
    assert_eq!(
        ALLOCATIONS.load(Ordering::SeqCst),
        0,
        "allocations in a supervised step or a heartbeat"
    );
}

/// Issue 28: a move shaped for the payload band (the SI shaper, designed from the state on
/// the loop), re-planned mid-move for an identified mode, its end held with PD's torque
/// feedback, a strike at rest, and a second move that a new state starts mid-hold: no
/// allocation either.
#[test]
fn the_band_shaped_move_and_the_torque_feedback_hold_allocate_nothing() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    ALLOCATIONS.store(0, Ordering::SeqCst);
    let cfg = RigConfig::paper();
    let mut lp = Loop::new(
        SensorStage::new(&cfg),
        EstimatorStage::new(&cfg, None, 1).unwrap(),
        ActuatorStage::new(&cfg),
    );
    let mut rig = SimRig::new(&cfg, 0.1, 3, PERIOD).unwrap();
    let mut st = SupervisorState {
        mode: RigMode::Pd as u32,
        next_mode: RigMode::Pd as u32,
        active_instance: 1,
        move_id: 1,
        move_from_rad: 0.0,
        move_to_rad: 0.7,
        move_t0_ns: 100 * PERIOD,
        move_duration_s: 0.12,
        move_hold: flexdamp_msg::HoldLaw::TorqueFeedback as u32,
        ..Default::default()
    };
    st.set_move_shaper(&flexdamp_msg::MoveShaper::band(1.64, 2.56, 0.035));
    let strike = SimCommand {
        kind: flexdamp_msg::SimCommandKind::Strike as u32,
        value: 0.05,
        ..Default::default()
    };
    let mut shifted = 0u64;
    let mut replanned = false;
    ARMED.with(|a| a.set(true));
    for n in 1..2000u64 {
        if n == 160 {
            // The payload identified 0.3 s into the first move: its shaper re-planned on the
            // loop ([`flexdamp_control::shaping::Shaper::replanned`]).
            st.move_replan_ns = (n + 4) * PERIOD;
            st.move_replan_hz = 1.45;
            st.move_replan_zeta = 0.035;
            st.move_replan_span_s = 1.2 * flexdamp_msg::replan_span_s(1.45, 0.035).unwrap();
            st.revision += 1;
        }
        if n == 200 {
            replanned = lp.estimator.controller().shaper().mode().0 == 1.45;
        }
        if n == 1200 {
            st.clear_replan();
            st.move_id = 2;
            st.move_from_rad = 0.7;
            st.move_to_rad = 0.0;
            st.move_t0_ns = n * PERIOD;
            st.revision += 1;
        }
        if n == 800 {
            let _ = rig.on_command(&strike);
        }
        lp.run_sample(&mut rig, n, n * PERIOD, Some(&st));
        shifted += u64::from(lp.estimator.controller().torque_feedback_hold().shift_rad() != 0.0);
    }
    ARMED.with(|a| a.set(false));
    assert!(lp.estimator.controller().shaper().is_shaped());
    assert!(replanned, "the first move was re-planned");
    assert!(shifted > 500, "the hold's feedback ran: {shifted}");
    assert_eq!(
        ALLOCATIONS.load(Ordering::SeqCst),
        0,
        "allocations in the band-shaped move or the hold"
    );
}
