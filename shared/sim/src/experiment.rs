//! The offline experiment of Section 4: PD move, then damping, on the truth plant, for every
//! preset and payload; and the identification of Table 6. The loop here is the loop the
//! real-time processes run ([`Loop`]), one sample at a time, on the simulated rig
//! ([`SimRig`]) in the same process.

use crate::metrics::{identify_free_decay, settling_time, FreeDecay, Settling};
use crate::rig::SimRig;
use flexdamp_control::pipeline::{ActuatorStage, EstimatorStage, Loop, SensorStage};
use flexdamp_control::rig_io::IoScaling;
use flexdamp_model::config::RigConfig;
use flexdamp_model::presets::{preset_design, preset_design_for_payload, PRESETS};
use flexdamp_model::synthesis::{ControllerDesign, DiscreteModel};
use flexdamp_msg::{PayloadEstimate, RigMode, SupervisorState};
use serde::Serialize;

/// The window at the end of a run over which [`RunResult::residual_tip_m`] is taken (s).
pub const RESIDUAL_WINDOW_S: f64 = 2.0;

/// The largest excursion of `v` from its mean over its last `n` entries.
pub fn residual_swing(v: &[f64], n: usize) -> f64 {
    let tail = &v[v.len().saturating_sub(n)..];
    if tail.is_empty() {
        return 0.0;
    }
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    tail.iter().map(|x| (x - mean).abs()).fold(0.0, f64::max)
}

/// The tip's way to rest, measured from the move's start (issue 17): what a user of a flexible
/// payload waits for, where the paper's settling time (75 % attenuation) is near its floor.
/// And what the rig does once at rest (issue 28): the tip's and the joint's swing, the joint's
/// distance from its setpoint and the voltage, from [`AT_REST_FROM_S`] to the record's end.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct TipRest {
    /// From then on the tip stays within ±[`REST_BAND_M`] of its final position (the mean over
    /// the last [`RESIDUAL_WINDOW_S`]) (s); None: not at rest [`REST_HOLD_S`] before the
    /// record's end.
    pub rest_s: Option<f64>,
    /// The same within ±1 mm.
    pub rest_1mm_s: Option<f64>,
    /// The same within ±0.5 mm.
    #[serde(default)]
    pub rest_half_mm_s: Option<f64>,
    /// The largest |tip deflection| until the move (shaped or not) ends (m).
    pub peak_tip_move_m: f64,
    /// The largest |tip deflection| after it (m).
    pub peak_tip_after_m: f64,
    /// The tip's peak-to-peak from [`AT_REST_FROM_S`] to the record's end (m).
    #[serde(default)]
    pub tip_p2p_at_rest_m: Option<f64>,
    /// The tip's largest distance from its final position over the same stretch (m).
    #[serde(default)]
    pub tip_dev_at_rest_m: Option<f64>,
    /// The joint's (encoder's) peak-to-peak over the same stretch (rad).
    #[serde(default)]
    pub joint_p2p_at_rest_rad: Option<f64>,
    /// The joint's largest distance from its setpoint (the move's end) over it (rad).
    #[serde(default)]
    pub joint_dev_at_rest_rad: Option<f64>,
    /// The applied voltage's RMS over it (V), the steady voltage that holds the joint against
    /// a bias included.
    #[serde(default)]
    pub voltage_rms_at_rest_v: Option<f64>,
    /// The chatter: the applied voltage's RMS about its own mean over it (V).
    #[serde(default)]
    pub voltage_ac_rms_at_rest_v: Option<f64>,
}

/// The band of [`TipRest::rest_s`] (m).
pub const REST_BAND_M: f64 = 2e-3;
/// How long a record must show the tip within its band after a rest time for it to count
/// (s): a limit cycle passing through the band at the record's end is not at rest.
pub const REST_HOLD_S: f64 = 1.0;
/// From this long after a move's start the rig counts as at rest for [`TipRest`]'s figures
/// at rest (s): issue 28's window, "from 1.5 s after the move's start to the end of the record".
pub const AT_REST_FROM_S: f64 = 1.5;

impl TipRest {
    /// Measured on a trace whose move ends at `move_end_s` (from the move's start): the tip's
    /// figures only (the joint and the voltage: [`TipRest::of_trace`]).
    pub fn of(t_s: &[f64], tip_m: &[f64], move_end_s: f64) -> Self {
        let n = t_s.len().min(tip_m.len());
        let (t_s, tip_m) = (&t_s[..n], &tip_m[..n]);
        let dt = if n > 1 {
            (t_s[n - 1] - t_s[0]) / (n - 1) as f64
        } else {
            1.0
        };
        let final_m = tail_mean(tip_m, RESIDUAL_WINDOW_S / dt);
        let t_end = t_s.last().copied().unwrap_or(0.0);
        let rest = |band: f64| -> Option<f64> {
            let t = match tip_m.iter().rposition(|x| (x - final_m).abs() > band) {
                None => t_s.first().copied(),
                Some(i) if i + 1 < n => Some(t_s[i + 1]),
                Some(_) => None,
            }?;
            // Within the band only at the record's very end is a crossing, not rest.
            (t_end - t >= REST_HOLD_S).then_some(t)
        };
        let peak = |keep: &dyn Fn(f64) -> bool| {
            t_s.iter()
                .zip(tip_m)
                .filter(|(t, _)| keep(**t))
                .fold(0.0_f64, |m, (_, x)| m.max(x.abs()))
        };
        let at_rest: Vec<f64> = t_s
            .iter()
            .zip(tip_m)
            .filter(|(t, _)| **t >= AT_REST_FROM_S)
            .map(|(_, x)| *x)
            .collect();
        TipRest {
            rest_s: rest(REST_BAND_M),
            rest_1mm_s: rest(1e-3),
            rest_half_mm_s: rest(0.5e-3),
            peak_tip_move_m: peak(&|t| t <= move_end_s),
            peak_tip_after_m: peak(&|t| t > move_end_s),
            tip_p2p_at_rest_m: peak_to_peak(&at_rest),
            tip_dev_at_rest_m: max_deviation(&at_rest, final_m),
            ..TipRest::default()
        }
    }

    /// [`TipRest::of`], and the joint's and the voltage's figures at rest, on a trace whose
    /// move ends at `move_end_s` at the setpoint `setpoint_rad`.
    pub fn of_trace(trace: &Trace, move_end_s: f64, setpoint_rad: f64) -> Self {
        let mut r = TipRest::of(&trace.t_s, &trace.tip_deflection_m, move_end_s);
        let from = trace.t_s.partition_point(|t| *t < AT_REST_FROM_S);
        let joint = trace.joint_angle_rad.get(from..).unwrap_or(&[]);
        // A live recording may miss an actuator status: a sample without its voltage.
        let volts: Vec<f64> = trace
            .voltage_v
            .get(from..)
            .unwrap_or(&[])
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .collect();
        r.joint_p2p_at_rest_rad = peak_to_peak(joint);
        r.joint_dev_at_rest_rad = max_deviation(joint, setpoint_rad);
        if !volts.is_empty() {
            let n = volts.len() as f64;
            let mean = volts.iter().sum::<f64>() / n;
            r.voltage_rms_at_rest_v = Some((volts.iter().map(|v| v * v).sum::<f64>() / n).sqrt());
            r.voltage_ac_rms_at_rest_v =
                Some((volts.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt());
        }
        r
    }
}

/// max − min of `v`; None when empty.
fn peak_to_peak(v: &[f64]) -> Option<f64> {
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    (lo <= hi).then_some(hi - lo)
}

/// The largest |v − about|; None when empty.
fn max_deviation(v: &[f64], about: f64) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().fold(0.0_f64, |m, x| m.max((x - about).abs())))
}

pub use flexdamp_control::shaping::ShaperKind;

/// The move's input shaper for a run: the kind and the mode it is made for.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct MoveShaping {
    /// The shaper (none: the paper's cubic as it is).
    pub kind: flexdamp_control::shaping::ShaperKind,
    /// Frequency of the mode it is made for (Hz).
    pub mode_hz: f64,
    /// Damping ratio of that mode.
    pub damping_ratio: f64,
    /// The band's top for [`ShaperKind::Si`] (Hz; `mode_hz` its bottom), 0 otherwise.
    #[serde(skip_serializing_if = "is_zero")]
    pub mode_hz_high: f64,
    /// How PD holds the move's end (PD as it is, or with torque feedback).
    pub hold: flexdamp_msg::HoldLaw,
    /// Damping (with a design) acts from the move's start, following the move's reference
    /// ([`flexdamp_control::DampingController::command_tracking`]), instead of from its end.
    pub damping_during_move: bool,
    /// The base move's duration (s), when it is not the configuration's `pd.move_duration_s`
    /// (a speed-matched shaped move, [`crate::adaptive::AdaptiveConfig::speed_matched`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base_duration_s: Option<f64>,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl MoveShaping {
    /// A move shaped by `shaper`, the configuration's base, damping (if any) after it.
    pub fn of(shaper: &flexdamp_msg::MoveShaper) -> Self {
        MoveShaping {
            kind: shaper.kind,
            mode_hz: shaper.hz,
            damping_ratio: shaper.zeta,
            mode_hz_high: shaper.hz_high,
            ..MoveShaping::default()
        }
    }

    /// The shaper it names.
    pub fn spec(&self) -> flexdamp_msg::MoveShaper {
        flexdamp_msg::MoveShaper {
            kind: self.kind,
            hz: self.mode_hz,
            zeta: self.damping_ratio,
            hz_high: self.mode_hz_high,
        }
    }

    /// The time the shaper adds to the move (s).
    pub fn duration_s(&self) -> f64 {
        flexdamp_msg::shaper_duration_s(&self.spec())
    }

    /// The base move's duration (s) in `cfg`.
    pub fn base_s(&self, cfg: &RigConfig) -> f64 {
        self.base_duration_s.unwrap_or(cfg.pd.move_duration_s)
    }

    /// The shaped move's end, from its start (s).
    pub fn move_end_s(&self, cfg: &RigConfig) -> f64 {
        self.base_s(cfg) + self.duration_s()
    }
}

/// The record of one run, one entry per sample.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Trace {
    /// Sample times from the run's start (s).
    pub t_s: Vec<f64>,
    /// The encoder's joint angle (rad).
    pub joint_angle_rad: Vec<f64>,
    /// The truth plant's tip deflection (m): evaluation only.
    pub tip_deflection_m: Vec<f64>,
    /// The tip accelerometer (m/s²).
    pub tip_acceleration_m_s2: Vec<f64>,
    /// The wrist torque as the controller sees it, tared (N·m).
    pub wrist_torque_nm: Vec<f64>,
    /// The voltage the DAC applied (V).
    pub voltage_v: Vec<f64>,
    /// Whether the damping controller computed the sample's command.
    pub damping: Vec<bool>,
}

impl Trace {
    /// One sample of the offline loop at `t_s`: the plant's tip, the encoder, the torque as
    /// recorded (`torque_nm`, tared) and the voltage applied.
    fn record(
        &mut self,
        t_s: f64,
        rig: &SimRig,
        angle_rad: f64,
        torque_nm: f64,
        applied_v: f64,
        damping: bool,
    ) {
        self.t_s.push(t_s);
        self.joint_angle_rad.push(angle_rad);
        self.tip_deflection_m.push(rig.plant().tip_deflection_m());
        self.tip_acceleration_m_s2
            .push(rig.plant().tip_acceleration_m_s2());
        self.wrist_torque_nm.push(torque_nm);
        self.voltage_v.push(applied_v);
        self.damping.push(damping);
    }
}

/// One run's figures.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    /// "pd" or the design's name.
    pub controller: String,
    /// The payload added at the beam's tip (g).
    pub added_mass_g: f64,
    /// The paper's settling time of the tip deflection (None: no vibration to settle).
    pub settling: Option<Settling>,
    /// The same criterion on the wrist torque, the signal the rig itself measures.
    pub settling_torque: Option<Settling>,
    /// The largest |applied voltage| (V).
    pub peak_voltage_v: f64,
    /// Share of the samples whose voltage was clipped at the limit (0–1).
    pub saturation_share: f64,
    /// The tip's largest excursion from its mean over the last [`RESIDUAL_WINDOW_S`] (m): what
    /// the settling metric cannot see, a small limit cycle or a slow hunt of the joint.
    pub residual_tip_m: f64,
    /// When the tip came to rest, and its peaks during and after the move.
    #[serde(flatten)]
    pub rest: TipRest,
    /// The move's shaping (none: the paper's cubic).
    pub shaping: MoveShaping,
    /// The run's samples, for the figures (not serialized).
    #[serde(skip)]
    pub trace: Trace,
}

/// Runs the paper's experiment once: rest (sensor tared), the PD move, then — with a design —
/// the damping controller from the end of the move; PD holding the end point otherwise.
pub fn run(
    cfg: &RigConfig,
    design: Option<&ControllerDesign>,
    added_mass_g: f64,
    seed: u64,
) -> Result<RunResult, Box<dyn std::error::Error + Send + Sync>> {
    run_shaped(cfg, design, added_mass_g, seed, MoveShaping::default())
}

/// [`run`] with the move convolved with an input shaper; damping (with a design) starts when
/// the shaped move ends.
pub fn run_shaped(
    cfg: &RigConfig,
    design: Option<&ControllerDesign>,
    added_mass_g: f64,
    seed: u64,
    shaping: MoveShaping,
) -> Result<RunResult, Box<dyn std::error::Error + Send + Sync>> {
    let ts = 1.0 / cfg.model.sample_rate_hz;
    let period_ns = (1e9 / cfg.model.sample_rate_hz).round() as u64;
    // Sample n is number n + 1 on the grid: 0 means "no time" to the sensor stage.
    let t_ns = |n: usize| (n as u64 + 1) * period_ns;
    let mut rig = SimRig::new(cfg, added_mass_g * 1e-3, seed, t_ns(0))?;
    let scaling = IoScaling::from_config(cfg);
    let instance = 1;
    let mut plan = flexdamp_control::pipeline::LocalPlan::experiment(cfg, design.is_some());
    plan.shaper = shaping.spec();
    plan.hold = shaping.hold;
    plan.move_duration_s = shaping.base_s(cfg);
    plan.damping_during = shaping.damping_during_move && design.is_some();
    let mut lp = Loop::new(
        SensorStage::new(cfg),
        EstimatorStage::standalone_with_plan(cfg, design, instance, plan)?,
        ActuatorStage::standalone(cfg, instance),
    );
    let hold = (cfg.experiment.hold_before_s / ts).round() as usize;
    let total = hold + (cfg.experiment.duration_s / ts).round() as usize;
    let mut trace = Trace::default();
    let mut saturated = 0usize;
    for n in 0..=total {
        let t = (n as f64 - hold as f64) * ts;
        let rec = lp.run_sample(&mut rig, n as u64 + 1, t_ns(n), None);
        if t >= 0.0 {
            let (tare, _) = lp.estimator.tare();
            let answer = rec
                .answer
                .ok_or("a sample of the offline loop went unanswered")?;
            // The record is the sensor's reading, at full scale where it saturates; the
            // controllers were not fed it then.
            trace.record(
                t,
                &rig,
                rec.sample.angle_rad,
                scaling.wrist_torque_nm(rec.sample.torque_counts) - tare,
                answer.applied_v,
                lp.estimator.mode() == RigMode::Damping,
            );
            saturated += usize::from(answer.saturated);
        }
    }
    Ok(run_result(
        cfg,
        design.map_or("pd".into(), |d| d.name.clone()),
        added_mass_g,
        trace,
        saturated,
        shaping,
        cfg.pd.move_angle_deg.to_radians(),
    ))
}

/// One move's figures from its trace (`t_s` from the move's start).
fn run_result(
    cfg: &RigConfig,
    controller: String,
    added_mass_g: f64,
    trace: Trace,
    saturated: usize,
    shaping: MoveShaping,
    setpoint_rad: f64,
) -> RunResult {
    let ts = 1.0 / cfg.model.sample_rate_hz;
    let torque_final = tail_mean(&trace.wrist_torque_nm, 0.5 / ts);
    let torque_vib: Vec<f64> = trace
        .wrist_torque_nm
        .iter()
        .map(|v| v - torque_final)
        .collect();
    let samples = trace.t_s.len().max(1);
    RunResult {
        controller,
        added_mass_g,
        settling: tip_settling(&trace.t_s, &trace.tip_deflection_m),
        settling_torque: settling_time(&trace.t_s, &torque_vib, 0.25, 0.05),
        peak_voltage_v: trace.voltage_v.iter().fold(0.0_f64, |m, v| m.max(v.abs())),
        saturation_share: saturated as f64 / samples as f64,
        residual_tip_m: residual_swing(
            &trace.tip_deflection_m,
            (RESIDUAL_WINDOW_S / ts).round() as usize,
        ),
        rest: TipRest::of_trace(&trace, shaping.move_end_s(cfg), setpoint_rad),
        shaping,
        trace,
    }
}

/// A scheduled design's swap in an adaptive run.
#[derive(Debug, Clone, Serialize)]
pub struct AdaptiveSwap {
    /// The request (s from the start's move).
    pub requested_s: f64,
    /// The switch (s from the start's move).
    pub switched_s: f64,
    /// The design swapped in.
    pub to_controller: String,
    /// The payload it was scheduled for (g).
    pub added_mass_g: f64,
    /// Why it was swapped in ("payload").
    pub reason: &'static str,
}

/// An adaptive run, as `rig up --adaptive` then `rig payload --add-g G` and two moves live:
/// the start's move on the bare beam (nothing is known yet: the payload band's SI shaper),
/// which identifies it; the payload put on, the rig told it changed; a move back (the band's
/// SI again: the payload is unknown), which identifies the payload; the paper's move again,
/// made for it (ZVD). Every move's end held with PD's torque feedback.
#[derive(Debug, Clone, Serialize)]
pub struct AdaptiveRun {
    /// The payload put on before the second move (g).
    pub added_mass_g: f64,
    /// The start's move, on the bare beam.
    pub bare: RunResult,
    /// The move that identifies the payload (shaped for the bare beam).
    pub first: RunResult,
    /// The move after it, made for what was identified: the adaptive rig's figures.
    pub second: RunResult,
    /// The estimate the second move was planned with.
    pub identified: Option<PayloadEstimate>,
    /// From the start's move (s): when damping took over after a move.
    pub damping_from_s: Vec<f64>,
    /// The scheduled designs' swaps.
    pub swaps: Vec<AdaptiveSwap>,
    /// Every fit that counted (time from the start's move).
    #[serde(skip)]
    pub estimates: Vec<(f64, PayloadEstimate)>,
}

/// How long before the second move the payload goes on in [`run_adaptive`] (s).
pub const PAYLOAD_LEAD_S: f64 = 1.5;

/// Samples a scheduled design runs in shadow offline before it takes over: the default
/// deployment's `swap_ready_samples`.
pub const ADAPTIVE_SHADOW_SAMPLES: usize = 20;

/// The adaptive rig offline (issues 17, 28), with the code the supervisor runs live: the online
/// identifiers ([`crate::ident`], [`crate::bank`]) fed every sample, the adaptive policy
/// ([`crate::adaptive`]) planning each move and scheduling the damping design for the
/// identified payload, and the scheduled design started as a shadow instance (its estimator
/// fed the live samples and statuses) that takes over at a sample boundary, bumplessly,
/// after [`ADAPTIVE_SHADOW_SAMPLES`]. `preset` is the deployment's damping preset (made
/// for the bare beam; `None`: PD, whose moves are shaped and nothing is scheduled).
/// What this does not run is the live swap's readiness test and runtime assurance's
/// probation (supervisor-only; the live test covers them).
pub fn run_adaptive(
    cfg: &RigConfig,
    preset: Option<&str>,
    added_mass_g: f64,
    seed: u64,
) -> Result<AdaptiveRun, Box<dyn std::error::Error + Send + Sync>> {
    use crate::adaptive::{Adaptive, AdaptiveConfig, SwapOutcome};
    use crate::ident::{IdentConfig, PayloadIdentifier};
    let ts = 1.0 / cfg.model.sample_rate_hz;
    let period_ns = (1e9 / cfg.model.sample_rate_hz).round() as u64;
    let t_ns = |n: usize| (n as u64 + 1) * period_ns;
    let design = preset.map(|p| preset_design(cfg, p)).transpose()?;
    let mut rig = SimRig::new(cfg, 0.0, seed, t_ns(0))?;
    let scaling = IoScaling::from_config(cfg);
    let ident_cfg = IdentConfig::for_rig(cfg.model.sample_rate_hz, cfg.torque_sensor.noise_std_nm);
    let map = flexdamp_model::payload::PayloadMap::new(cfg, cfg.truth.modes, 1000.0, 5.0)?;
    let mut ident = PayloadIdentifier::new(ident_cfg, map);
    let mut bank = crate::bank::PayloadBank::new(cfg, crate::bank::BankConfig::for_rig(cfg))?;
    let mut adaptive = Adaptive::new(
        AdaptiveConfig::for_payloads(&ident_cfg, cfg)?,
        0.0,
        design.is_some(),
    );
    let mut lp = Loop::new(
        SensorStage::new(cfg),
        EstimatorStage::new(cfg, design.as_ref(), 1)?,
        ActuatorStage::new(cfg),
    );
    let hold = (cfg.experiment.hold_before_s / ts).round() as usize;
    let per_move = (cfg.experiment.duration_s / ts).round() as usize;
    let angle = cfg.pd.move_angle_deg.to_radians();
    let mut state = SupervisorState {
        revision: 1,
        supervisor_pid: 1,
        mode: RigMode::Pd as u32,
        next_mode: RigMode::Pd as u32,
        active_instance: 1,
        ..SupervisorState::default()
    };
    let mut publish = true;
    let mut traces = [Trace::default(), Trace::default(), Trace::default()];
    let mut saturated = [0usize; 3];
    let mut shapings = [MoveShaping::default(); 3];
    // The payload goes on this long before the second move, the beam calmed by damping.
    let change = hold + per_move - (PAYLOAD_LEAD_S / ts).round() as usize;
    let mut identified = None;
    let mut damping_from_s = Vec::new();
    let mut swaps = Vec::new();
    let mut estimates = Vec::new();
    let mut shadow: Option<(EstimatorStage, u64, f64, String, f64)> = None;
    let mut next_instance = 2;
    for n in 0..=hold + 3 * per_move {
        let now = t_ns(n);
        let t = (n as f64 - hold as f64) * ts;
        if n == change {
            rig.on_command(&flexdamp_msg::SimCommand::new(
                flexdamp_msg::SimCommandKind::AddedMass,
                added_mass_g * 1e-3,
            ))?;
            // The rig knows it took another payload, not what it weighs.
            adaptive.payload_changed();
            bank.reset();
        }
        let move_k = (n >= hold && (n - hold).is_multiple_of(per_move))
            .then(|| (n - hold) / per_move)
            .filter(|&k| k < 3);
        if let Some(k) = move_k {
            {
                // A move, planned by the policy, starting now (the rest before the first is
                // the tare).
                let plan = adaptive.plan_move(cfg.pd.move_duration_s);
                if k == 2 {
                    identified = adaptive.estimate().copied();
                }
                shapings[k] = MoveShaping {
                    kind: plan.shaper.kind,
                    mode_hz: plan.shaper.hz,
                    damping_ratio: plan.shaper.zeta,
                    mode_hz_high: plan.shaper.hz_high,
                    hold: flexdamp_msg::HoldLaw::TorqueFeedback,
                    damping_during_move: false,
                    base_duration_s: Some(plan.duration_s),
                };
                let (from, to) = if k == 1 { (angle, 0.0) } else { (0.0, angle) };
                state.move_id += 1;
                state.move_from_rad = from;
                state.move_to_rad = to;
                state.move_t0_ns = now;
                state.move_duration_s = plan.duration_s;
                state.set_move_shaper(&plan.shaper);
                state.move_hold = flexdamp_msg::HoldLaw::TorqueFeedback as u32;
                state.mode = RigMode::Pd as u32;
                state.next_mode = RigMode::Pd as u32;
                state.mode_switch_ns = 0;
                if k == 0 {
                    let (tare, _) = lp.estimator.tare();
                    state.torque_tare_nm = tare;
                    state.tare_valid = 1;
                }
                if adaptive.move_started_shaped(
                    now,
                    state.move_end_ns(),
                    plan.shaper,
                    plan.duration_s,
                ) {
                    bank.reset();
                }
                publish = true;
            }
        }
        if publish {
            state.revision += 1;
        }
        let rec = lp.run_sample(&mut rig, n as u64 + 1, now, publish.then_some(&state));
        if let Some((sh, ..)) = shadow.as_mut() {
            if publish {
                sh.on_state(&state);
            }
            sh.on_sample(&rec.sample, now);
            for d in [rec.late, rec.answer].into_iter().flatten() {
                sh.on_status(&d.status());
            }
        }
        publish = false;
        let (tare, _) = lp.estimator.tare();
        let torque = scaling.wrist_torque_nm(rec.sample.torque_counts) - tare;
        // As the supervisor feeds it: the sample's untared torque, a clipped one marked.
        ident.push_clipped(
            now,
            rec.sample.angle_rad,
            rec.sample.torque_nm,
            rec.sample
                .flags
                .contains(flexdamp_msg::SampleFlags::TORQUE_SATURATED),
        );
        // As the supervisor feeds it: the angle and the tared torque, a clipped one not counted.
        bank.push(
            rec.sample.angle_rad,
            torque,
            flexdamp_control::pipeline::usable(&rec.sample),
        );
        // The newest fit, then the free-decay fit when it is due (or that it found none),
        // then the bank's estimate when one is awaited.
        let mut steps = [None, None, None];
        if let Some(est) = ident.take_latest() {
            estimates.push((t, est));
            steps[0] = Some(adaptive.on_estimate(now, &est));
        }
        if let Some(since) = adaptive.decay_fit_due(now) {
            let decay = ident.decay_estimate(since);
            if let Some(est) = decay {
                estimates.push((t, est));
            }
            steps[1] = Some(adaptive.on_decay(now, decay.as_ref()));
        }
        if adaptive.bank_due(now) {
            if let Some(est) = bank.estimate(now) {
                let step = adaptive.on_bank(now, &est);
                if adaptive.estimate().is_some_and(|e| e.t_ns == now) {
                    estimates.push((t, est));
                }
                steps[2] = Some(step);
            }
        }
        for step in steps.into_iter().flatten() {
            if let Some(r) = step.replan {
                state.set_move_replan(r.switch_ns, r.hz, r.zeta, r.span_s);
                publish = true;
            }
            if step.damp {
                state.mode = RigMode::Damping as u32;
                state.next_mode = RigMode::Damping as u32;
                publish = true;
                damping_from_s.push(t);
            }
            if let (Some(g), Some(p)) = (step.schedule_g, preset) {
                let mut d = preset_design_for_payload(cfg, p, g)?;
                d.name = format!("{p}@{g:.0}g");
                let mut sh = EstimatorStage::new(cfg, Some(&d), next_instance)?;
                sh.on_state(&state);
                shadow = Some((sh, next_instance, t, d.name, g));
                next_instance += 1;
            }
        }
        let due = shadow
            .as_ref()
            .is_some_and(|s| t - s.2 >= ADAPTIVE_SHADOW_SAMPLES as f64 * ts);
        if let Some((sh, instance, since, name, g)) = shadow.take_if(|_| due) {
            lp.estimator = sh;
            state.active_instance = instance;
            publish = true;
            adaptive.on_swap(now, SwapOutcome::Switched);
            adaptive.probation_over();
            swaps.push(AdaptiveSwap {
                requested_s: since,
                switched_s: t,
                to_controller: name,
                added_mass_g: g,
                reason: "payload",
            });
        }
        if t >= 0.0 {
            let k = ((n - hold) / per_move).min(2);
            let answer = rec
                .answer
                .ok_or("a sample of the offline loop went unanswered")?;
            traces[k].record(
                t - (k * per_move) as f64 * ts,
                &rig,
                rec.sample.angle_rad,
                torque,
                answer.applied_v,
                lp.estimator.mode() == RigMode::Damping,
            );
            saturated[k] += usize::from(answer.saturated);
        }
    }
    let name = preset.map_or("pd".to_string(), |p| format!("adaptive {p}"));
    let [bare, first, second] = traces;
    Ok(AdaptiveRun {
        added_mass_g,
        bare: run_result(
            cfg,
            name.clone(),
            0.0,
            bare,
            saturated[0],
            shapings[0],
            angle,
        ),
        first: run_result(
            cfg,
            name.clone(),
            added_mass_g,
            first,
            saturated[1],
            shapings[1],
            0.0,
        ),
        second: run_result(
            cfg,
            name,
            added_mass_g,
            second,
            saturated[2],
            shapings[2],
            angle,
        ),
        identified,
        damping_from_s,
        swaps,
        estimates,
    })
}

/// The paper's settling time (Section 4.1) of the tip deflection, `t_s` from the move's start:
/// the same measure for the offline runs and for a recording of the real-time pipeline.
pub fn tip_settling(t_s: &[f64], tip_m: &[f64]) -> Option<Settling> {
    settling_time(t_s, tip_m, 0.25, 0.05)
}

fn tail_mean(v: &[f64], n: f64) -> f64 {
    let n = (n as usize).clamp(1, v.len().max(1));
    let tail = &v[v.len().saturating_sub(n)..];
    if tail.is_empty() {
        0.0
    } else {
        tail.iter().sum::<f64>() / tail.len() as f64
    }
}

/// The first mode identified from what the rig measures: the wrist torque's free decay
/// (less its final mean) after a PD-alone move, from 0.3 s after the move's end.
pub fn identify_first_mode_from_torque(cfg: &RigConfig, result: &RunResult) -> Option<FreeDecay> {
    let t0 = cfg.pd.move_duration_s + 0.3;
    let i0 = result.trace.t_s.iter().position(|&t| t >= t0)?;
    let tau = &result.trace.wrist_torque_nm[i0..];
    let dt = 1.0 / cfg.model.sample_rate_hz;
    let mean = tail_mean(tau, RESIDUAL_WINDOW_S / dt);
    let vib: Vec<f64> = tau.iter().map(|v| v - mean).collect();
    identify_free_decay(&result.trace.t_s[i0..], &vib)
}

/// The first mode identified from the free decay after a PD-alone move (Table 6): the tip
/// signal from 0.3 s after the move's end to the end of the record.
pub fn identify_first_mode(cfg: &RigConfig, result: &RunResult) -> Option<FreeDecay> {
    let t0 = cfg.pd.move_duration_s + 0.3;
    let i0 = result.trace.t_s.iter().position(|&t| t >= t0)?;
    identify_free_decay(
        &result.trace.t_s[i0..],
        &result.trace.tip_deflection_m[i0..],
    )
}

/// The paper's Table 6 and 7 values, for the side-by-side tables.
pub fn paper_table7(controller: &str, added_mass_g: f64) -> Option<f64> {
    let col = [0.0, 30.0, 60.0, 100.0]
        .iter()
        .position(|m| (m - added_mass_g).abs() < 1e-9)?;
    let row = match controller {
        "pd" => [2.18, 2.79, 3.45, 4.54],
        "lqr-paper" => [1.51, 2.47, 4.05, 6.0],
        "h2-paper" => [1.18, 1.57, 2.15, 2.58],
        _ => return None,
    };
    Some(row[col])
}

/// The paper's Table 6: the first mode measured at that added mass (Hz), for 0, 30, 60 and
/// 100 g; None for any other.
pub fn paper_table6(added_mass_g: f64) -> Option<f64> {
    let col = [0.0, 30.0, 60.0, 100.0]
        .iter()
        .position(|m| (m - added_mass_g).abs() < 1e-9)?;
    Some([2.55, 2.34, 2.09, 1.95][col])
}

/// Everything `rig experiment` reports.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentReport {
    /// One run per controller and payload (and shaping variant).
    pub settling: Vec<RunResult>,
    /// The first mode identified from each payload's PD run.
    pub frequencies: Vec<FrequencyResult>,
}

/// The first mode the PD run at one payload shows in its tip deflection (Table 6's column).
#[derive(Debug, Clone, Serialize)]
pub struct FrequencyResult {
    /// The payload (g).
    pub added_mass_g: f64,
    /// The identified frequency (Hz); None: no decay to fit.
    pub first_mode_hz: Option<f64>,
    /// The identified damping ratio.
    pub damping_ratio: Option<f64>,
}

/// Runs the whole grid: PD alone and every preset × every payload. `progress(done, total)` is
/// called after each run. Deterministic for a given seed: run i uses seed + i.
pub fn run_grid(
    cfg: &RigConfig,
    extra: &[ControllerDesign],
    seed: u64,
    progress: impl FnMut(usize, usize),
) -> Result<ExperimentReport, Box<dyn std::error::Error + Send + Sync>> {
    run_grid_shaped(cfg, extra, seed, GridOptions::default(), progress)
}

/// What [`run_grid_shaped`] runs beside the paper's rows.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GridOptions {
    /// Every controller again with its move shaped for the mode identified from the PD-alone
    /// decay: rows `<controller>+<shaper>`.
    pub shaper: ShaperKind,
    /// Every design with damping during the move: rows `<controller>+during`.
    pub during: bool,
    /// PD with its torque-feedback hold (issue 28): the move shaped for the whole payload
    /// band (row `pd+si+hold`), and with a shaper for the identified mode
    /// (`pd+<shaper>+hold`).
    pub hold: bool,
}

/// [`run_grid`], and with a `shaper` each controller again, its move shaped for the first
/// mode identified from that payload's PD-alone free decay (Table 6's identification): the
/// move after the one that identified the mode. Those runs are named `<controller>+<shaper>`.
/// `during`: every design also with damping during the move (rows `<controller>+during`, and
/// `<controller>+<shaper>+during` with a shaper).
pub fn run_grid_shaped(
    cfg: &RigConfig,
    extra: &[ControllerDesign],
    seed: u64,
    options: GridOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<ExperimentReport, Box<dyn std::error::Error + Send + Sync>> {
    let GridOptions {
        shaper,
        during,
        hold,
    } = options;
    let band = {
        let (lo, hi) = flexdamp_model::payload::payload_band_hz(cfg)?;
        flexdamp_msg::MoveShaper::band(lo, hi, cfg.payload.damping_ratio)
    };
    let mut designs = Vec::new();
    for p in PRESETS {
        designs.push(preset_design(cfg, p)?);
    }
    designs.extend(extra.iter().cloned());
    let masses = &cfg.experiment.added_masses_g;
    let variants = if shaper == ShaperKind::None { 1 } else { 2 };
    let per_mass = (1 + designs.len()) * variants
        + usize::from(during) * designs.len() * variants
        + usize::from(hold) * variants;
    let total = masses.len() * per_mass;
    let mut settling = Vec::new();
    let mut frequencies = Vec::new();
    let mut i = 0;
    for &m in masses {
        let pd = run(cfg, None, m, seed.wrapping_add(i as u64))?;
        let fd = identify_first_mode(cfg, &pd);
        let measured = identify_first_mode_from_torque(cfg, &pd);
        frequencies.push(FrequencyResult {
            added_mass_g: m,
            first_mode_hz: fd.map(|f| f.frequency_hz),
            damping_ratio: fd.map(|f| f.damping_ratio),
        });
        settling.push(pd);
        i += 1;
        progress(i, total);
        for d in &designs {
            settling.push(run(cfg, Some(d), m, seed.wrapping_add(i as u64))?);
            i += 1;
            progress(i, total);
        }
        if during {
            let plain = MoveShaping {
                damping_during_move: true,
                ..MoveShaping::default()
            };
            for d in &designs {
                let mut r = run_shaped(cfg, Some(d), m, seed.wrapping_add(i as u64), plain)?;
                r.controller = format!("{}+during", r.controller);
                settling.push(r);
                i += 1;
                progress(i, total);
            }
        }
        if hold {
            // The move a payload not yet identified gets: the band's SI, its base no longer
            // than the unknown-payload budget allows (the adaptive rig's plan).
            let mut s = MoveShaping::of(&band);
            s.hold = flexdamp_msg::HoldLaw::TorqueFeedback;
            s.base_duration_s = Some(unknown_base_s(cfg, &band));
            let mut r = run_shaped(cfg, None, m, seed.wrapping_add(i as u64), s)?;
            r.controller = "pd+si+hold".into();
            settling.push(r);
            i += 1;
            progress(i, total);
        }
        if shaper == ShaperKind::None {
            continue;
        }
        let Some(fd) = measured else {
            return Err(format!(
                "{m} g: no first mode identified from PD alone's free decay to shape the move for"
            )
            .into());
        };
        let zeta = fd.damping_ratio.clamp(0.0, 0.5);
        let shaping = MoveShaping {
            kind: shaper,
            // The decay gives the damped frequency; a shaper is designed on the natural one.
            mode_hz: fd.frequency_hz / (1.0 - zeta * zeta).sqrt(),
            damping_ratio: zeta,
            ..MoveShaping::default()
        };
        for d in std::iter::once(None).chain(designs.iter().map(Some)) {
            let mut r = run_shaped(cfg, d, m, seed.wrapping_add(i as u64), shaping)?;
            r.controller = format!("{}+{}", r.controller, shaper.name());
            settling.push(r);
            i += 1;
            progress(i, total);
        }
        if hold {
            let s = MoveShaping {
                hold: flexdamp_msg::HoldLaw::TorqueFeedback,
                ..shaping
            };
            let mut r = run_shaped(cfg, None, m, seed.wrapping_add(i as u64), s)?;
            r.controller = format!("pd+{}+hold", shaper.name());
            settling.push(r);
            i += 1;
            progress(i, total);
        }
        if during {
            let shaping = MoveShaping {
                damping_during_move: true,
                ..shaping
            };
            for d in &designs {
                let mut r = run_shaped(cfg, Some(d), m, seed.wrapping_add(i as u64), shaping)?;
                r.controller = format!("{}+{}+during", r.controller, shaper.name());
                settling.push(r);
                i += 1;
                progress(i, total);
            }
        }
    }
    Ok(ExperimentReport {
        settling,
        frequencies,
    })
}

/// The base move the adaptive rig plans for a move with no payload identified (s): the
/// configuration's, shortened to end within [`crate::adaptive::UNKNOWN_BUDGET_S`], no faster
/// than it ([`crate::adaptive::Adaptive::plan_move`]).
fn unknown_base_s(cfg: &RigConfig, band: &flexdamp_msg::MoveShaper) -> f64 {
    let ident = crate::ident::IdentConfig::for_rig(
        cfg.model.sample_rate_hz,
        cfg.torque_sensor.noise_std_nm,
    );
    let a = crate::adaptive::AdaptiveConfig {
        unknown: *band,
        unknown_budget_s: Some(crate::adaptive::UNKNOWN_BUDGET_S),
        ..crate::adaptive::AdaptiveConfig::for_rig(&ident)
    };
    crate::adaptive::Adaptive::new(a, 0.0, false)
        .plan_move(cfg.pd.move_duration_s)
        .duration_s
}

/// One point of the robustness map ([`sweep_mass`]).
#[derive(Debug, Clone, Serialize)]
pub struct SweepPoint {
    /// "pd" or the design's name.
    pub controller: String,
    /// The payload (g).
    pub added_mass_g: f64,
    /// The paper's settling time of the tip (s from the move's start); None: never settled.
    pub settling_s: Option<f64>,
    /// The tip's largest excursion from its mean over the last [`RESIDUAL_WINDOW_S`] (m).
    pub residual_tip_m: f64,
    /// The largest |applied voltage| (V).
    pub peak_voltage_v: f64,
    /// Share of the samples clipped at the voltage limit (0–1).
    pub saturation_share: f64,
    /// ρ of the design's closed loop, its estimator on its own model, around the physical
    /// model of the design's order with the truth plant's masses at this payload
    /// ([`ControllerDesign::spectral_radius_on`]). None for PD alone, whose law has no
    /// state-space form here (its runs are the evidence).
    pub spectral_radius: Option<f64>,
}

/// Where one controller's closed loop first goes unstable along the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct StabilityEdge {
    /// "pd" or the design's name.
    pub controller: String,
    /// The first swept payload with ρ ≥ 1 (g); None: stable over the whole sweep.
    pub unstable_from_g: Option<f64>,
    /// The largest ρ over the sweep.
    pub max_spectral_radius: Option<f64>,
}

/// `rig experiment --sweep-mass`: the robustness map.
#[derive(Debug, Clone, Serialize)]
pub struct MassSweep {
    /// The swept payloads (g).
    pub added_masses_g: Vec<f64>,
    /// Every controller at every payload.
    pub points: Vec<SweepPoint>,
    /// Where each controller goes unstable.
    pub edges: Vec<StabilityEdge>,
}

/// The discretized physical model of `modes` beam modes with the truth plant's point masses
/// (the accelerometer at the tip, `added_mass_g` at `truth.added_mass_position`).
pub fn truth_model_of_order(
    cfg: &RigConfig,
    modes: usize,
    added_mass_g: f64,
) -> Result<DiscreteModel, Box<dyn std::error::Error + Send + Sync>> {
    let model =
        flexdamp_model::physical::PhysicalModel::with_payload(cfg, modes, added_mass_g * 1e-3)?;
    Ok(DiscreteModel::from_continuous(
        &model.state_space(),
        1.0 / cfg.model.sample_rate_hz,
    )?)
}

/// PD alone and every preset at every payload of `masses_g`: the experiment's run and the
/// closed-loop spectral radius at each, and where each design first goes unstable.
/// `progress(done, total)` after each run. Deterministic for a seed: run i uses seed + i.
pub fn sweep_mass(
    cfg: &RigConfig,
    masses_g: &[f64],
    seed: u64,
    mut progress: impl FnMut(usize, usize),
) -> Result<MassSweep, Box<dyn std::error::Error + Send + Sync>> {
    let mut designs = Vec::new();
    for p in PRESETS {
        let d = preset_design(cfg, p)?;
        // The order of the design's model: the physical model whose shape it has.
        let modes = (1..=8)
            .find(|&k| {
                truth_model_of_order(cfg, k, 0.0).is_ok_and(|m| m.ad.shape() == d.model.ad.shape())
            })
            .ok_or_else(|| format!("the model of preset {p} has no physical order"))?;
        designs.push((d, modes));
    }
    let total = masses_g.len() * (1 + designs.len());
    let mut points = Vec::with_capacity(total);
    let mut i = 0usize;
    let point = |r: &RunResult, rho: Option<f64>| SweepPoint {
        controller: r.controller.clone(),
        added_mass_g: r.added_mass_g,
        settling_s: r.settling.filter(|s| s.settled).map(|s| s.seconds),
        residual_tip_m: r.residual_tip_m,
        peak_voltage_v: r.peak_voltage_v,
        saturation_share: r.saturation_share,
        spectral_radius: rho,
    };
    for &m in masses_g {
        let pd = run(cfg, None, m, seed.wrapping_add(i as u64))?;
        points.push(point(&pd, None));
        i += 1;
        progress(i, total);
        for (d, modes) in &designs {
            let rho = d.spectral_radius_on(&truth_model_of_order(cfg, *modes, m)?)?;
            let r = run(cfg, Some(d), m, seed.wrapping_add(i as u64))?;
            points.push(point(&r, Some(rho)));
            i += 1;
            progress(i, total);
        }
    }
    let edges = std::iter::once("pd")
        .chain(PRESETS)
        .map(|name| {
            let mine = points.iter().filter(|p| p.controller == name);
            StabilityEdge {
                controller: name.to_string(),
                unstable_from_g: mine
                    .clone()
                    .find(|p| p.spectral_radius.is_some_and(|r| r.is_nan() || r >= 1.0))
                    .map(|p| p.added_mass_g),
                max_spectral_radius: mine
                    .filter_map(|p| p.spectral_radius)
                    .fold(None, |a: Option<f64>, r| Some(a.map_or(r, |a| a.max(r)))),
            }
        })
        .collect();
    Ok(MassSweep {
        added_masses_g: masses_g.to_vec(),
        points,
        edges,
    })
}
