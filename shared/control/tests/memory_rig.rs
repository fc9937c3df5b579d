//! A second [`RigIo`], in memory: a joint whose speed follows the DAC voltage, with a DAQ that
//! can miss a conversion. The stages and the [`Loop`] drive it exactly as they drive the
//! simulated rig over iceoryx2 — the functions the process mains call (acquire, the
//! actuator's writes) are the ones exercised here — so a DAQ driver needs only the trait.

use flexdamp_control::pipeline::{
    ActuatorStage, Answer, CommandPath, EstimatorStage, Loop, SensorStage,
};
use flexdamp_control::rig_io::{DacTag, IoScaling, RawReading, Reading, RigIo};
use flexdamp_model::config::RigConfig;
use flexdamp_msg::{SampleFlags, Source};

const PERIOD: u64 = 5_000_000;

/// A motor joint with no beam: speed = gain · DAC volts, integrated between conversions.
struct MemoryRig {
    scaling: IoScaling,
    angle_rad: f64,
    volts: f64,
    rad_per_s_per_v: f64,
    t_ns: u64,
    last: Reading,
    /// Conversion instants at which the DAQ does not answer.
    miss_at: Vec<u64>,
    stale: u64,
    writes: Vec<(i32, DacTag)>,
}

impl MemoryRig {
    fn new(cfg: &RigConfig) -> Self {
        MemoryRig {
            scaling: IoScaling::from_config(cfg),
            angle_rad: 0.0,
            volts: 0.0,
            rad_per_s_per_v: 0.2,
            t_ns: 0,
            last: Reading::default(),
            miss_at: Vec::new(),
            stale: 0,
            writes: Vec::new(),
        }
    }
}

impl RigIo for MemoryRig {
    fn read_at(&mut self, t_convert_ns: u64) -> Reading {
        let dt = t_convert_ns.saturating_sub(self.t_ns) as f64 * 1e-9;
        self.angle_rad += self.rad_per_s_per_v * self.volts * dt;
        self.t_ns = self.t_ns.max(t_convert_ns);
        if self.miss_at.contains(&t_convert_ns) {
            self.stale += 1;
            return Reading {
                fresh: false,
                ..self.last
            };
        }
        self.last = Reading {
            raw: RawReading {
                encoder_counts: (self.angle_rad / self.scaling.rad_per_count).floor() as i64,
                torque_counts: 0,
            },
            t_converted_ns: t_convert_ns,
            fresh: true,
        };
        self.last
    }

    fn write_dac(&mut self, code: i32, tag: DacTag) {
        self.volts = self.scaling.dac_volts(code);
        self.writes.push((code, tag));
    }

    fn stale_reads(&self) -> u64 {
        self.stale
    }
}

fn pd_loop(cfg: &RigConfig) -> Loop {
    Loop::new(
        SensorStage::new(cfg),
        EstimatorStage::standalone(cfg, None, 4).unwrap(),
        ActuatorStage::standalone(cfg, 4),
    )
}

#[test]
fn the_loop_moves_a_joint_on_another_rig_io_one_tagged_write_per_sample() {
    let cfg = RigConfig::paper();
    let mut rig = MemoryRig::new(&cfg);
    let mut lp = pd_loop(&cfg);
    let n_samples = 600u64;
    for n in 1..=n_samples {
        let rec = lp.run_sample(&mut rig, n, n * PERIOD, None);
        assert_eq!(rec.writes(), 1, "sample {n}");
    }
    let target = cfg.pd.move_angle_deg.to_radians();
    assert!(
        (rig.angle_rad - target).abs() < 0.02 * target,
        "the joint is at {} rad, the move ends at {target} rad",
        rig.angle_rad
    );
    assert_eq!(rig.writes.len() as u64, n_samples);
    for (i, (_, tag)) in rig.writes.iter().enumerate() {
        assert_eq!(
            *tag,
            DacTag {
                seq: i as u64 + 1,
                source: Source::Controller
            }
        );
    }
}

#[test]
fn a_stale_read_is_flagged_counted_and_still_answered() {
    let cfg = RigConfig::paper();
    let mut rig = MemoryRig::new(&cfg);
    rig.miss_at.push(50 * PERIOD);
    let mut lp = pd_loop(&cfg);
    for n in 1..=60u64 {
        let rec = lp.run_sample(&mut rig, n, n * PERIOD, None);
        if n == 50 {
            // Stamped with the instant its registers belong to, a repeat of the previous one.
            assert_eq!(rec.sample.t_sample_ns, 49 * PERIOD);
            assert!(rec.sample.flags.contains(SampleFlags::TIME_INVALID));
        } else {
            assert_eq!(rec.sample.flags, SampleFlags::NONE, "sample {n}");
        }
        assert!(rec.answer.is_some(), "sample {n} unanswered");
    }
    assert_eq!(rig.stale_reads(), 1);
}

/// actuator-proc's own path, as its main runs it: a sample, a command lost, the deadline's
/// safe action, then 0 V once a period while the sensor is silent, and the shutdown write.
#[test]
fn the_actuators_writes_reach_any_rig_io_with_their_tags() {
    let cfg = RigConfig::paper();
    let mut rig = MemoryRig::new(&cfg);
    let mut sensor = SensorStage::new(&cfg);
    let mut act = ActuatorStage::standalone(&cfg, 4);
    let mut seen = Vec::new();
    let t = 10 * PERIOD;
    let s = sensor.acquire(&mut rig, t, 10);
    act.sample_arrived(&mut rig, &s, t, |d, a| seen.push((d.seq, a)));
    let deadline = t + (cfg.deployment.command_deadline_s * 1e9) as u64;
    act.time_passed(&mut rig, deadline - 1, t, |d, a| seen.push((d.seq, a)));
    assert!(seen.is_empty(), "answered before the deadline: {seen:?}");
    act.time_passed(&mut rig, deadline, t, |d, a| seen.push((d.seq, a)));
    assert_eq!(seen, [(10, Answer::Deadline)]);
    // The sensor falls silent: 0 V is rewritten once a period, answering no sample.
    let stale = t + (cfg.deployment.sensor_stale_s * 1e9) as u64 + 1;
    act.time_passed(&mut rig, stale, deadline, |d, a| seen.push((d.seq, a)));
    act.time_passed(&mut rig, stale + 1, stale, |d, a| seen.push((d.seq, a)));
    assert_eq!(seen[1..], [(0, Answer::KeepAlive)]);
    act.keepalive_zero().write_to(&mut rig);
    let tags: Vec<DacTag> = rig.writes.iter().map(|w| w.1).collect();
    assert_eq!(
        tags,
        [
            DacTag {
                seq: 10,
                source: Source::SafeHold
            },
            DacTag {
                seq: 0,
                source: Source::Zero
            },
            DacTag {
                seq: 0,
                source: Source::Zero
            },
        ]
    );
    assert_eq!(rig.volts, 0.0);
    // A lost command in the loop is the same deadline path.
    let mut lp = pd_loop(&cfg);
    let rec = lp.run_sample_with(&mut rig, 11, 11 * PERIOD, None, CommandPath::Lost);
    assert_eq!(rec.answer.map(|d| d.source), Some(Source::SafeHold));
}

#[test]
fn a_non_finite_command_is_refused_and_the_sample_held_safe() {
    let cfg = RigConfig::paper();
    let mut rig = MemoryRig::new(&cfg);
    let mut sensor = SensorStage::new(&cfg);
    let mut act = ActuatorStage::standalone(&cfg, 4);
    let mut seen = Vec::new();
    let t = 10 * PERIOD;
    let s = sensor.acquire(&mut rig, t, 10);
    act.sample_arrived(&mut rig, &s, t, |d, a| seen.push((d.seq, a, d.source)));
    for u in [f64::NAN, f64::INFINITY] {
        let c = flexdamp_msg::ControlCommand {
            instance_id: 4,
            seq: 10,
            t_sample_ns: t,
            u_request_v: u,
            ..Default::default()
        };
        act.command_arrived(&mut rig, &c, |d, a| seen.push((d.seq, a, d.source)));
    }
    assert!(
        seen.is_empty(),
        "a non-finite command was applied: {seen:?}"
    );
    let deadline = t + (cfg.deployment.command_deadline_s * 1e9) as u64;
    act.time_passed(&mut rig, deadline, t, |d, a| {
        seen.push((d.seq, a, d.source))
    });
    assert_eq!(seen, [(10, Answer::Deadline, Source::SafeHold)]);
}

/// What actuator-proc's spin window waits for: the newest sample's command from the active
/// instance. A shadow instance's command (a live swap runs two) must not end the wait, or the
/// actuator sleeps to the next window while the active command waits for it.
#[test]
fn the_awaited_input_is_the_active_instances_command_then_the_next_sample() {
    let cfg = RigConfig::paper();
    let mut rig = MemoryRig::new(&cfg);
    let mut sensor = SensorStage::new(&cfg);
    let mut act = ActuatorStage::standalone(&cfg, 4);
    assert_eq!(act.awaited_grid_ns(0, PERIOD, true), None, "no sample yet");
    let t = 10 * PERIOD;
    let s = sensor.acquire(&mut rig, t, 10);
    act.sample_arrived(&mut rig, &s, t, |_, _| {});
    assert_eq!(act.awaited_grid_ns(t + 1, PERIOD, true), Some(t));
    let command = |instance_id| flexdamp_msg::ControlCommand {
        instance_id,
        seq: 10,
        t_sample_ns: t,
        u_request_v: 0.5,
        ..Default::default()
    };
    act.command_arrived(&mut rig, &command(5), |_, _| {});
    assert_eq!(
        act.awaited_grid_ns(t + 2, PERIOD, true),
        Some(t),
        "a shadow's command answered the sample"
    );
    let mut written = 0;
    act.command_arrived(&mut rig, &command(4), |_, _| written += 1);
    assert_eq!(written, 1);
    assert_eq!(act.awaited_grid_ns(t + 3, PERIOD, true), Some(t + PERIOD));
    assert_eq!(act.awaited_grid_ns(t + 3, PERIOD, false), None);
}
