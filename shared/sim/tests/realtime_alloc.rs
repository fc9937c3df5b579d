//! The real-time path allocates nothing: one loop iteration of the rig's control — read the
//! rig, convert to SI, controller step (estimator + PD or damping), actuator law, DAC write,
//! and the simulated plant's advance — runs thousands of times under a counting allocator.

use flexdamp_control::rig_io::{IoScaling, RigIo};
use flexdamp_control::{ActuatorLaw, ControlMode, CubicMove, JointController};
use flexdamp_model::config::RigConfig;
use flexdamp_sim::experiment::preset_design;
use flexdamp_sim::plant::TruthPlant;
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

/// Each process's own step: sensor-proc's conversion and validation, estimator-proc's
/// controller step, actuator-proc's acceptance, law and watchdog — the code between the IPC
/// calls of each loop.
#[test]
fn each_process_step_allocates_nothing() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    ALLOCATIONS.store(0, Ordering::SeqCst);
    use flexdamp_control::pipeline::{ActuatorStage, EstimatorStage, SensorStage};
    use flexdamp_control::rig_io::RawReading;
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "h2-paper").unwrap();
    let mut sensor = SensorStage::new(&cfg);
    let mut estimator = EstimatorStage::new(&cfg, Some(&design), 1).unwrap();
    let mut actuator = ActuatorStage::new(&cfg, 1);
    let mut plant = TruthPlant::new(&cfg, 0.0, 2).unwrap();
    let period = 5_000_000u64;
    let mut writes = 0;
    ARMED.with(|a| a.set(true));
    for n in 1..3000u64 {
        let t = n * period;
        let raw: RawReading = plant.read();
        let sample = sensor.sample(raw, t, n);
        if let Some(d) = actuator.on_sample(&sample, t + 10_000) {
            plant.write_dac(d.dac_code);
            writes += 1;
        }
        let cmd = estimator.on_sample(&sample, t + 20_000);
        // Every tenth command is lost: the actuator's watchdog path runs too.
        let decision = if n % 10 == 0 {
            actuator.on_timeout(t + 20_000 + 10_000_000)
        } else {
            actuator.on_command(&cmd)
        };
        if let Some(d) = decision {
            plant.write_dac(d.dac_code);
            writes += 1;
            estimator.on_status(&d.status());
        }
        plant.advance(0.005);
    }
    ARMED.with(|a| a.set(false));
    assert!(writes >= 2990, "one write per sample: {writes}");
    assert!(actuator.safe_actions > 250);
    assert_eq!(
        ALLOCATIONS.load(Ordering::SeqCst),
        0,
        "allocations in a process step"
    );
}

#[test]
fn one_loop_iteration_allocates_nothing() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    ALLOCATIONS.store(0, Ordering::SeqCst);
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "h2-tuned").unwrap();
    let mut plant = TruthPlant::new(&cfg, 0.03, 1).unwrap();
    let scaling = IoScaling::from_config(&cfg);
    let law = ActuatorLaw::new(&cfg);
    let motion = CubicMove {
        start_rad: 0.0,
        end_rad: 0.7,
        t0_s: 0.0,
        duration_s: 0.3,
    };
    let mut ctl = JointController::new(&cfg, Some(&design), motion).unwrap();
    let ts = 1.0 / cfg.model.sample_rate_hz;
    let mut applied = 0.0;
    let mut damping_steps = 0;
    ARMED.with(|a| a.set(true));
    for n in 0..2000 {
        let t = n as f64 * ts;
        let raw = plant.read();
        let y = [
            scaling.joint_angle_rad(raw.encoder_counts),
            scaling.wrist_torque_nm(raw.torque_counts),
        ];
        let out = ctl.step(t, y, applied);
        let act = law.apply(&out);
        plant.write_dac(act.dac_code);
        applied = act.estimator_input_v();
        damping_steps += usize::from(out.mode == ControlMode::Damping);
        if n == 1000 {
            plant.strike(0.5, cfg.beam.length_m);
        }
        plant.advance(ts);
    }
    ARMED.with(|a| a.set(false));
    assert!(damping_steps > 1000, "the damping path ran");
    assert_eq!(
        ALLOCATIONS.load(Ordering::SeqCst),
        0,
        "allocations on the real-time path"
    );
    // The counter itself counts: one deliberate allocation while armed.
    ARMED.with(|a| a.set(true));
    let v = std::hint::black_box(vec![1u8; 16]);
    ARMED.with(|a| a.set(false));
    drop(v);
    assert_eq!(ALLOCATIONS.load(Ordering::SeqCst), 1);
}

/// The same steps under a supervisor — its state read every sample, the scheduled PD →
/// DAMPING switch, SAFE_HOLD and OFF answered at once, an instance switch — and each
/// process's heartbeat (the actuator's with its latency percentiles).
#[test]
fn supervised_steps_and_heartbeats_allocate_nothing() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    ALLOCATIONS.store(0, Ordering::SeqCst);
    use flexdamp_control::pipeline::{ActuatorStage, EstimatorStage, SensorStage};
    use flexdamp_msg::{process_kind, RigMode, SupervisorState};
    use flexdamp_runtime::health::{with_latency, HeartbeatClock};
    let cfg = RigConfig::paper();
    let design = preset_design(&cfg, "h2-tuned").unwrap();
    let mut sensor = SensorStage::new(&cfg);
    let mut est = EstimatorStage::supervised(&cfg, Some(&design), 1).unwrap();
    let mut act = ActuatorStage::supervised(&cfg);
    let mut plant = TruthPlant::new(&cfg, 0.0, 3).unwrap();
    let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).unwrap();
    let mut beats = [
        HeartbeatClock::new(process_kind::SENSOR, 0),
        HeartbeatClock::new(process_kind::ESTIMATOR, 1),
        HeartbeatClock::new(process_kind::ACTUATOR, 0),
    ];
    let period = 5_000_000u64;
    let mut st = SupervisorState {
        mode: RigMode::Pd as u32,
        next_mode: RigMode::Damping as u32,
        mode_switch_ns: 340 * period,
        active_instance: 1,
        move_id: 1,
        move_from_rad: 0.0,
        move_to_rad: 0.7,
        move_t0_ns: 280 * period,
        move_duration_s: 0.3,
        ..Default::default()
    };
    let (mut writes, mut sent, mut damping) = (0u64, 0u64, 0u64);
    ARMED.with(|a| a.set(true));
    for n in 1..3000u64 {
        let t = n * period;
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
        est.on_state(&st);
        act.on_state(&st);
        let sample = sensor.sample(plant.read(), t, n);
        for d in [act.on_sample(&sample, t), act.immediate(t)]
            .into_iter()
            .flatten()
        {
            plant.write_dac(d.dac_code);
            writes += 1;
        }
        let cmd = est.on_sample(&sample, t + 20_000);
        damping += u64::from(est.mode() == RigMode::Damping);
        if let Some(d) = act
            .on_command(&cmd)
            .or_else(|| act.on_timeout(t + 10_000_000))
        {
            plant.write_dac(d.dac_code);
            writes += 1;
            let _ = hist.record(30_000 + n);
            est.on_status(&d.status());
        }
        for b in &mut beats {
            if let Some(hb) = b.due(t) {
                let hb = with_latency(hb, &hist);
                sent += 1;
                std::hint::black_box(hb);
            }
        }
        plant.advance(0.005);
    }
    ARMED.with(|a| a.set(false));
    assert!(writes >= 2990, "one write per sample: {writes}");
    assert!(damping > 1000, "the damping path ran: {damping}");
    assert!(sent > 200, "heartbeats sent: {sent}");
    assert_eq!(
        ALLOCATIONS.load(Ordering::SeqCst),
        0,
        "allocations in a supervised step or a heartbeat"
    );
}
