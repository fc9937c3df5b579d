//! The rig's configuration: one TOML format, the paper's rig as the embedded default.
//!
//! Everything inside is SI and every field name carries its unit. The paper's own units
//! (Table 4 is partly in kgf-based units) are converted here, once, in [`RigConfig::paper`];
//! `docs/model.md` records where the paper's units are ambiguous and what was chosen.
//! Loading is strict: unknown keys and wrong types are refused by the parser, non-physical
//! values by [`RigConfig::validate`], each with the key, the value and what was expected.

use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

/// Standard gravity, for the paper's kgf-based units (kgf = 9.80665 N).
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// The paper rig's encoder: a 1000-line encoder on the motor, ×4 quadrature, ×110 gear
/// (counts per joint revolution).
pub const PAPER_COUNTS_PER_REV: u32 = 440_000;
/// The paper rig's JR3 67M25 torque range: 39 in·lb (N·m).
pub const PAPER_TORQUE_RANGE_NM: f64 = 39.0 * 0.112_984_829;

/// Why a configuration was refused.
#[derive(Debug, Error)]
pub enum ConfigError {
    // `cause`, not `source`: the message already says it, and an error chain would say it
    // twice.
    /// The file could not be read.
    #[error("cannot read configuration file {path}: {cause}")]
    Io {
        /// The configuration file.
        path: String,
        /// The operating system's error.
        cause: std::io::Error,
    },
    /// Syntax, unknown key or wrong type; the parser's message names the key and the line.
    #[error("invalid configuration{origin}: {message}")]
    Parse {
        /// Where the text came from (" in FILE", or empty for embedded text).
        origin: String,
        /// The TOML parser's message.
        message: String,
    },
    /// A value of the right type but outside its physical domain.
    #[error("invalid configuration: {key} = {value}: expected {expected}")]
    Invalid {
        /// The key, with its table (`model.sample_rate_hz`).
        key: String,
        /// The value it was given, as text.
        value: String,
        /// Its domain, in words.
        expected: String,
    },
}

/// Table 1: the aluminium beam.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeamConfig {
    /// Table 1: the beam's length from the clamp to the free end (m).
    pub length_m: f64,
    /// Table 1 "length in z".
    pub width_m: f64,
    /// Table 1 "length in y" (printed 1.321×10³ m, a typo for 1.321×10⁻³ m).
    pub thickness_m: f64,
    /// Table 1: the aluminium's density (kg/m³).
    pub density_kg_m3: f64,
    /// Young's modulus is not in the paper: it is chosen so that the first clamped-free mode
    /// has this frequency (Table 5: 2.912 Hz).
    pub first_mode_hz: f64,
    /// Modal damping ratio of every beam mode (Section 3.2: ζ = 0.045, measured).
    pub damping_ratio: f64,
}

/// Table 3: rigid components between the beam and the motor, about the joint axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HubConfig {
    /// The JR3 sensor; counted on the motor side of the measured torque.
    pub force_sensor_inertia_kg_m2: f64,
    /// The gripper; beyond the sensor, so its inertia shows in the measured torque.
    pub gripper_inertia_kg_m2: f64,
}

/// Table 4: the wrist-pitch motor (Sanyo Denki R-402) and its gear, in SI.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorConfig {
    /// Kᵢ. Table 4 prints 4.1×10⁻⁴ kg·m/A; taken as 4.1×10⁻³ kgf·m/A = 0.0402 N·m/A so that it
    /// equals the voltage constant, as it must for a DC motor in SI (docs/model.md).
    pub torque_constant_nm_per_a: f64,
    /// Kₘ (Table 4: 0.0401 V/(rad/s)).
    pub back_emf_v_s_per_rad: f64,
    /// The armature's resistance Rₘ (Ω).
    pub resistance_ohm: f64,
    /// Iₘ. Table 4 prints 4.3×10⁻⁷ with a garbled unit; taken as kgf·m·s² → 4.217×10⁻⁶ kg·m².
    pub rotor_inertia_kg_m2: f64,
    /// Bₘ of eq (26); not in the paper, 0 by default.
    pub viscous_friction_nm_s_per_rad: f64,
    /// At the motor shaft (Table 4: 1.2×10⁻³ kgf·m = 0.01177 N·m). Used by the truth plant.
    pub static_friction_nm: f64,
    /// η (Table 4: 110).
    pub gear_ratio: f64,
    /// Rated armature voltage (Section 3.3: 23 V): the amplifier's output limit.
    pub rated_voltage_v: f64,
}

/// The laboratory amplifier between the DAC and the motor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AmplifierConfig {
    /// Motor volts per commanded (DAC) volt (Table 4: 4.32).
    pub gain: f64,
}

/// The design model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Beam modes in the design model, 1 ≤ modes ≤ 8 (the paper designs with 1).
    pub modes: usize,
    /// Mass at the free end (kg); the paper's robustness tests add 0.030, 0.060, 0.100.
    pub tip_mass_kg: f64,
    /// Controller sampling rate (the paper: 200 Hz).
    pub sample_rate_hz: f64,
}

/// LQR + Kalman weights (Section 4.2), on y = [θ (rad), τ (N·m)] and u (DAC volts).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LqrConfig {
    /// diag(Q) of eq (8), on y = [θ, τ] (paper: 10⁵, 2×10⁴).
    pub q_output: [f64; 2],
    /// R of eq (8) (paper: 3.2).
    pub r: f64,
    /// diag of the process-noise covariance W on [θ, q₁, θ̇, q̇₁]; further modes take q₁'s and
    /// q̇₁'s values (paper: 10⁶, 3×10⁶, 1.5×10⁶, 2×10⁶, printed as "R_v").
    pub process_noise: [f64; 4],
    /// diag of the measurement-noise covariance V on [θ, τ] (paper: identity, printed as
    /// "B_wᵀ R_wp B_w").
    pub measurement_noise: [f64; 2],
    /// Variance (V²) of a disturbance voltage entering with u — friction and unmodelled
    /// torque look like this — added to W as σ² B_d B_dᵀ (paper: 0).
    pub input_disturbance: f64,
    /// Whether eq (8)'s cost on y = C x + D u keeps the D u term (MATLAB's `dlqry`; default
    /// true). False weighs y = C x only, a reading of the paper that docs/model.md §7 item 13
    /// tests (`tools/paper_readings.py`).
    #[serde(default = "default_true")]
    pub cost_feedthrough: bool,
}

fn default_true() -> bool {
    true
}

/// The seven H2 weights of Section 4.3 (constant, "all-pass" filters); the plant they build is
/// documented in `docs/model.md`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct H2Config {
    /// Disturbance entering with the motor input (paper: 900).
    pub wm: f64,
    /// Disturbance force on each beam mode (paper: 800).
    pub wb: f64,
    /// Encoder noise (paper: 0.3).
    pub we: f64,
    /// Force/torque sensor noise (paper: 1.2).
    pub wf: f64,
    /// Encoder output in the criterion z (paper: 3.5×10³).
    pub wze: f64,
    /// Wrist-torque output in the criterion z (paper: 1.75×10³).
    pub wzf: f64,
    /// Control effort in z (paper: 35).
    pub wu: f64,
    /// Whether the torque row of D₂₁ (and D₁₁) carries the instantaneous torque of w_m and
    /// w_b. Physically it should; the paper's design evidently does not (its Figure 4 feeds the
    /// weighted disturbances into the plant only), and without it the estimator stays fast and
    /// robust to the rig's friction (docs/model.md). Default false, the paper's reading.
    pub torque_feedthrough: bool,
}

/// The simulated rig's truth plant: what the real rig is beyond the design model. Calibrated to
/// the paper's measurements (Table 6 and the free-decay damping), see docs/model.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthConfig {
    /// Beam modes simulated (3..=8).
    pub modes: usize,
    /// Effective mass of the tip accelerometer, its mount and cable, at the free end (kg).
    pub accelerometer_mass_kg: f64,
    /// Where the added weights of Table 6 sit, as a fraction of the beam length.
    pub added_mass_position: f64,
    /// Coulomb (sliding) friction at the motor shaft (N·m); the static level is
    /// `motor.static_friction_nm`.
    pub coulomb_friction_nm: f64,
    /// Stribeck velocity at the joint (rad/s): static friction fades into Coulomb above it.
    pub stribeck_velocity_rad_s: f64,
    /// Width of the smoothed sign() of friction at the joint (rad/s) in the `tanh` model;
    /// keeps the explicit integration stable at `integration_step_s`.
    pub friction_smoothing_rad_s: f64,
    /// The friction model at the joint: `lugre` (the joint sticks: below the breakaway torque
    /// it deflects by at most a bristle's presliding displacement, and does not creep) or
    /// `tanh` (the smoothed-sign Stribeck curve, under which a joint with any torque below the
    /// breakaway creeps at a speed of about `friction_smoothing_rad_s` × atanh(τ/τ_s): kinder
    /// to a position loop than any real joint). docs/model.md §13.
    #[serde(default)]
    pub friction_model: FrictionModel,
    /// LuGre's bristle stiffness σ₀ at the joint (N·m/rad): the static friction level over it
    /// is the largest presliding displacement (1.294 N·m / 1.3×10⁴ N·m/rad ≈ 0.1 mrad).
    #[serde(default = "default_bristle_stiffness")]
    pub bristle_stiffness_nm_per_rad: f64,
    /// LuGre's bristle damping σ₁ at the joint (N·m·s/rad): about critical for the presliding
    /// oscillation of the joint's inertia on σ₀.
    #[serde(default = "default_bristle_damping")]
    pub bristle_damping_nm_s_per_rad: f64,
    /// Gravity on the joint and on the beam modes (the beam swings in a vertical plane).
    pub gravity: bool,
    /// Angle of the beam above the horizontal at θ = 0 (deg), for gravity.
    pub start_angle_deg: f64,
    /// Integration step (s), ≤ 1 ms; the input is held between DAC updates.
    pub integration_step_s: f64,
}

/// The truth plant's friction model at the joint ([`TruthConfig::friction_model`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrictionModel {
    /// LuGre (Canudas de Wit, Olsson, Åström & Lischinsky 1995): a bristle state z,
    /// ż = v − σ₀|v|z/g(v), F = σ₀z + σ₁ż, g the Stribeck curve.
    #[default]
    Lugre,
    /// The Stribeck curve times tanh(v / `friction_smoothing_rad_s`): no sticking.
    Tanh,
}

/// [`TruthConfig::bristle_stiffness_nm_per_rad`]'s default (N·m/rad).
pub fn default_bristle_stiffness() -> f64 {
    1.3e4
}

/// [`TruthConfig::bristle_damping_nm_s_per_rad`]'s default (N·m·s/rad).
pub fn default_bristle_damping() -> f64 {
    45.0
}

/// The DAC that drives the amplifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DacConfig {
    /// Output range ±range_v (V).
    pub range_v: f64,
    /// Resolution in bits over the whole range (the Datel PC-412C: 12).
    pub bits: u32,
}

/// The joint encoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Counts per joint revolution (motor-side encoder × quadrature × gear ratio).
    pub counts_per_rev: u32,
}

/// The JR3 wrist force/torque sensor, torque about the joint axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorqueSensorConfig {
    /// Full scale ±range_nm (JR3 67M25: 39 in·lb = 4.41 N·m).
    pub range_nm: f64,
    /// One count (N·m).
    pub resolution_nm: f64,
    /// Standard deviation of the white measurement noise (N·m).
    pub noise_std_nm: f64,
    /// Constant offset (N·m); removed by taring at rest before a run.
    pub bias_nm: f64,
}

/// The PD joint controller and the move it performs (Section 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdConfig {
    /// Proportional gain (V/rad).
    pub kp_v_per_rad: f64,
    /// Derivative gain (V·s/rad), on the reference velocity minus the measured one.
    pub kd_v_s_per_rad: f64,
    /// Cut-off of the first-order filter on the encoder's backward difference (Hz).
    pub velocity_filter_hz: f64,
    /// The move: angle (deg) ...
    pub move_angle_deg: f64,
    /// ... in this time (s), on a cubic polynomial (zero velocity at both ends, acceleration
    /// jumping at start and stop: what excites the beam).
    pub move_duration_s: f64,
    /// The torque-feedback hold of a move's end (`HoldLaw::TorqueFeedback`, issue 28): the
    /// joint's reference shifted by this times the leaky integral of the tared wrist torque
    /// (rad per N·m·s).
    #[serde(default = "default_torque_feedback")]
    pub torque_feedback_rad_per_nm_s: f64,
    /// The integral's leak (Hz).
    #[serde(default = "default_torque_feedback_leak")]
    pub torque_feedback_leak_hz: f64,
    /// The wrist torque's low-pass before the feedback's integral (Hz) ...
    #[serde(default = "default_torque_feedback_filter")]
    pub torque_feedback_filter_hz: f64,
    /// ... and the dead band it is fed through (N·m): the sensor's noise at rest feeds
    /// nothing.
    #[serde(default = "default_torque_feedback_dead")]
    pub torque_feedback_dead_nm: f64,
    /// The hold's smooth Coulomb compensation in the direction of PD's error: none within
    /// this error (rad) ...
    #[serde(default = "default_hold_friction_dead")]
    pub hold_friction_dead_rad: f64,
    /// ... and a tanh of the excess over this (rad) beyond it.
    #[serde(default = "default_hold_friction_scale")]
    pub hold_friction_scale_rad: f64,
}

/// [`PdConfig::torque_feedback_filter_hz`]'s default (Hz).
pub fn default_torque_feedback_filter() -> f64 {
    10.0
}

/// [`PdConfig::torque_feedback_dead_nm`]'s default (N·m): one and a half times the paper's
/// sensor's noise (2 mN·m).
pub fn default_torque_feedback_dead() -> f64 {
    3e-3
}

/// [`PdConfig::hold_friction_dead_rad`]'s default (rad).
pub fn default_hold_friction_dead() -> f64 {
    2e-4
}

/// [`PdConfig::hold_friction_scale_rad`]'s default (rad).
pub fn default_hold_friction_scale() -> f64 {
    5e-4
}

/// [`PdConfig::torque_feedback_rad_per_nm_s`]'s default.
pub fn default_torque_feedback() -> f64 {
    2.0
}

/// [`PdConfig::torque_feedback_leak_hz`]'s default (Hz).
pub fn default_torque_feedback_leak() -> f64 {
    1.5
}

/// The damping controller's run-time settings (not its design).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DampingConfig {
    /// Constant voltage at the motor (amplifier output) in the direction of the estimated joint
    /// velocity (Section 3.3: 0.5 V, "determined experimentally for the robot wrist motor").
    /// The DAC adds it divided by the amplifier gain (0.116 V).
    pub friction_compensation_motor_v: f64,
    /// Below this estimated speed no compensation is added (rad/s), so that noise at rest
    /// does not chatter the joint.
    pub friction_deadband_rad_s: f64,
    /// Bumpless transfer: when a controller instance's commands start being applied (a swap,
    /// a recovered estimator, the end of a safe hold), the difference between the voltage
    /// applied just before and its own command is added to its command and fades out with
    /// this time constant (s).
    pub bumpless_tau_s: f64,
}

/// The offline experiment of Section 4 (`rig experiment`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Rest before the move (s); the torque sensor is tared during it.
    pub hold_before_s: f64,
    /// Length of each run after the move starts (s).
    pub duration_s: f64,
    /// The payload cases (g added at `truth.added_mass_position`).
    pub added_masses_g: Vec<f64>,
}

/// Weights and design model of the tuned presets (`lqr-tuned`, `h2-tuned`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TunedConfig {
    /// Beam modes in the tuned design model.
    pub modes: usize,
    /// Tip mass of the tuned design model (kg): the design point among the payloads.
    pub tip_mass_kg: f64,
    /// LQR + Kalman weights of `lqr-tuned`.
    pub lqr: LqrConfig,
    /// H2 weights of `h2-tuned`.
    pub h2: H2Config,
    /// The robust preset `hinf-robust` (absent in a configuration file: the defaults).
    #[serde(default)]
    pub hinf: HinfConfig,
}

/// The robust preset `hinf-robust`: H∞ synthesis on the tuned design model with the added
/// mass as an uncertainty (docs/model.md §11).
///
/// The added mass m at `truth.added_mass_position` ξ adds m c cᵀ to the mass matrix, with
/// c = [ξL, φ₁(ξ), …, φₙ(ξ)], and m ξL cᵀ to the torque row. Writing m = m₀ + δ·m_Δ with
/// |δ| ≤ 1 pulls δ out as a feedback w_Δ = −δ z_Δ around the nominal model (m₀ the centre):
/// a force c·w_Δ on the modes, z_Δ = m_Δ cᵀẍ. ‖T_{z_Δ w_Δ}‖∞ < 1 then guarantees stability
/// for every mass in the range (small gain; conservative for a real, constant δ).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HinfConfig {
    /// The centre m₀ of the added-mass range (g).
    pub mass_center_g: f64,
    /// Its half-width m_Δ (g): the design holds for m₀ ± m_Δ.
    pub mass_radius_g: f64,
    /// Weight on z_Δ: above 1 asks for margin beyond the range.
    pub uncertainty_weight: f64,
    /// Scale of the performance outputs (the tuned H2 criterion, `tuned.h2`) against the
    /// uncertainty channel.
    pub performance_weight: f64,
    /// The level designed for, as a multiple of the optimal γ: the central controller at the
    /// optimum itself has unbounded gains.
    pub gamma_backoff: f64,
}

impl Default for HinfConfig {
    fn default() -> Self {
        HinfConfig {
            mass_center_g: 50.0,
            mass_radius_g: 50.0,
            uncertainty_weight: 1.0,
            performance_weight: 1e-3,
            gamma_backoff: 1.1,
        }
    }
}

/// Lays `over` onto `base` key by key; refuses a key `base` lacks (naming it in full, with the
/// keys it could have been) and a table where a value belongs or the reverse.
fn overlay(base: &mut toml::Table, over: toml::Table, prefix: &str) -> Result<(), String> {
    for (key, value) in over {
        let name = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        let Some(slot) = base.get_mut(&key) else {
            let known: Vec<&str> = base.keys().map(String::as_str).collect();
            return Err(format!(
                "unknown key `{name}`: expected one of {}",
                known.join(", ")
            ));
        };
        match (slot, value) {
            (toml::Value::Table(b), toml::Value::Table(o)) => overlay(b, o, &name)?,
            (toml::Value::Table(_), v) => {
                return Err(format!(
                    "`{name}`: expected a table (a [{name}] section), found the {} {v}",
                    v.type_str()
                ))
            }
            (slot, toml::Value::Table(_)) => {
                return Err(format!(
                    "`{name}`: expected {}, found a table",
                    with_article(slot.type_str())
                ))
            }
            // A whole number where a float belongs is that float (TOML writes 200 for 200.0).
            (slot @ toml::Value::Float(_), toml::Value::Integer(i)) => {
                *slot = toml::Value::Float(i as f64)
            }
            (slot, v) if std::mem::discriminant(slot) != std::mem::discriminant(&v) => {
                return Err(format!(
                    "`{name}`: expected {}, found the {} {v}",
                    with_article(slot.type_str()),
                    v.type_str()
                ))
            }
            (slot, v) => *slot = v,
        }
    }
    Ok(())
}

fn with_article(kind: &str) -> String {
    let article = if kind.starts_with(['a', 'e', 'i', 'o', 'u']) {
        "an"
    } else {
        "a"
    };
    format!("{article} {kind}")
}

/// How the processes of one deployment find each other and run (issue 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentConfig {
    /// Prefix of every iceoryx2 file of this deployment (letters, digits, '_', '-', '.').
    pub prefix: String,
    /// iceoryx2's root path for this deployment's management files (absolute).
    pub root_path: String,
    /// rig-sim's internal rate (Hz, ≥ 1000): the plant steps and the DAQ registers update.
    pub sim_rate_hz: f64,
    /// The amplifier's hardware watchdog: output 0 V when the DAC is not written for this long.
    pub dac_watchdog_s: f64,
    /// actuator-proc's watchdog: a valid command must follow a sample within this time.
    pub command_deadline_s: f64,
    /// actuator-proc outputs 0 V when the newest sensor sample is older than this.
    pub sensor_stale_s: f64,
    /// Lock the processes' memory (`mlockall`).
    pub lock_memory: bool,
    /// SCHED_FIFO priority of the loop processes (1–99), 0 for the default scheduler.
    pub realtime_priority: i32,
    /// CPU to pin the loop processes to, −1 for none.
    pub cpu: i32,
    /// The estimator-proc instance actuator-proc accepts at start.
    pub active_instance: u64,
    /// Where the rig's I/O is: `"sim"` (rig-sim, the simulated rig) or `"ethercat:IFACE"`
    /// (the real rig's EtherCAT segment on that network interface, through `ethercat-io`,
    /// laid out as `[ethercat]` says). The loop processes run unchanged on either; only the
    /// scaling of the registers ([`RigIoKind`]) differs.
    #[serde(default)]
    pub io: RigIoKind,
}

/// `deployment.io`, parsed: which hardware the registers on `rig/hw/*` come from.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum RigIoKind {
    /// rig-sim: the simulated DAQ card (`encoder`, `torque_sensor`, `dac` scale the registers).
    #[default]
    Sim,
    /// The EtherCAT segment on `iface`, bridged by `ethercat-io` (`[ethercat]` scales them).
    Ethercat {
        /// The network interface the segment is wired to (`eth1`, say).
        iface: String,
    },
}

impl RigIoKind {
    /// Parses `"sim"` or `"ethercat:IFACE"`; anything else is refused naming
    /// `deployment.io`, the value and the two forms.
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        let refuse = |why: &str| ConfigError::Invalid {
            key: "deployment.io".into(),
            value: format!("{text:?}"),
            expected: format!("\"sim\" or \"ethercat:IFACE\" (a network interface name){why}"),
        };
        if text == "sim" {
            return Ok(RigIoKind::Sim);
        }
        let Some(iface) = text.strip_prefix("ethercat:") else {
            return Err(refuse(""));
        };
        // Linux: at most IFNAMSIZ − 1 = 15 bytes, no '/', no whitespace, not "." or "..".
        if iface.is_empty()
            || iface.len() > 15
            || iface == "."
            || iface == ".."
            || iface
                .chars()
                .any(|c| c == '/' || c.is_whitespace() || c.is_control())
        {
            return Err(refuse(
                "; an interface name is 1 to 15 characters without '/' or whitespace",
            ));
        }
        Ok(RigIoKind::Ethercat {
            iface: iface.to_string(),
        })
    }
}

impl std::fmt::Display for RigIoKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RigIoKind::Sim => f.write_str("sim"),
            RigIoKind::Ethercat { iface } => write!(f, "ethercat:{iface}"),
        }
    }
}

impl TryFrom<String> for RigIoKind {
    type Error = ConfigError;
    fn try_from(text: String) -> Result<Self, ConfigError> {
        RigIoKind::parse(&text)
    }
}

impl From<RigIoKind> for String {
    fn from(kind: RigIoKind) -> String {
        kind.to_string()
    }
}

impl LqrConfig {
    /// The paper's LQR/Kalman weights (Section 4.2).
    pub fn paper() -> Self {
        LqrConfig {
            q_output: [1e5, 2e4],
            r: 3.2,
            process_noise: [1e6, 3e6, 1.5e6, 2e6],
            measurement_noise: [1.0, 1.0],
            input_disturbance: 0.0,
            cost_feedthrough: true,
        }
    }
}

impl H2Config {
    /// The paper's seven H2 weights (Section 4.3), in the paper's reading (no feedthrough).
    pub fn paper() -> Self {
        H2Config {
            wm: 900.0,
            wb: 800.0,
            we: 0.3,
            wf: 1.2,
            wze: 3.5e3,
            wzf: 1.75e3,
            wu: 35.0,
            torque_feedthrough: false,
        }
    }
}

/// The whole rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    /// Table 1: the beam.
    pub beam: BeamConfig,
    /// Table 3: the rigid parts between the motor and the beam.
    pub hub: HubConfig,
    /// Table 4: the motor and its gear.
    pub motor: MotorConfig,
    /// The amplifier between the DAC and the motor.
    pub amplifier: AmplifierConfig,
    /// The design model: modes, sample rate, tip mass.
    pub model: ModelConfig,
    /// The paper's LQR + Kalman weights (`lqr-paper`).
    pub lqr: LqrConfig,
    /// The paper's H2 weights (`h2-paper`).
    pub h2: H2Config,
    /// The simulated rig's truth plant, richer than any design model.
    pub truth: TruthConfig,
    /// The DAC that drives the amplifier.
    pub dac: DacConfig,
    /// The joint encoder.
    pub encoder: EncoderConfig,
    /// The wrist force/torque sensor.
    pub torque_sensor: TorqueSensorConfig,
    /// The PD joint controller and its move.
    pub pd: PdConfig,
    /// The damping controller's run-time settings.
    pub damping: DampingConfig,
    /// The offline experiment (`rig experiment`).
    pub experiment: ExperimentConfig,
    /// The tuned and robust presets.
    pub tuned: TunedConfig,
    /// How the processes of one deployment find each other and run.
    pub deployment: DeploymentConfig,
    /// The real rig's EtherCAT segment (used when `deployment.io` is `"ethercat:IFACE"`).
    #[serde(default)]
    pub ethercat: crate::ethercat::EthercatConfig,
    /// The payloads the rig is made to carry (issue 28).
    #[serde(default)]
    pub payload: PayloadConfig,
}

/// The payloads the rig is made to carry: a move made before the payload has been identified
/// is shaped for all of them (`ShaperKind::Si` over their first modes, docs/model.md §13).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PayloadConfig {
    /// The lightest and the heaviest payload (g, at `truth.added_mass_position`).
    pub range_g: [f64; 2],
    /// The damping ratio of the first mode that shaper is made for (the bare beam's is 4.5 %,
    /// 200 g's 3.4 %).
    pub damping_ratio: f64,
}

impl Default for PayloadConfig {
    fn default() -> Self {
        PayloadConfig {
            range_g: [0.0, 200.0],
            damping_ratio: 0.035,
        }
    }
}

impl Default for RigConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl RigConfig {
    /// The paper's rig, converted to SI here and nowhere else.
    pub fn paper() -> Self {
        let g = STANDARD_GRAVITY;
        RigConfig {
            beam: BeamConfig {
                length_m: 0.6096,
                width_m: 0.1588,
                thickness_m: 1.321e-3,
                density_kg_m3: 2.8e3,
                first_mode_hz: 2.912,
                damping_ratio: 0.047,
            },
            hub: HubConfig {
                force_sensor_inertia_kg_m2: 1.14e-3,
                gripper_inertia_kg_m2: 0.0132,
            },
            motor: MotorConfig {
                torque_constant_nm_per_a: 4.1e-3 * g,
                back_emf_v_s_per_rad: 0.0401,
                resistance_ohm: 3.4,
                rotor_inertia_kg_m2: 4.3e-7 * g,
                viscous_friction_nm_s_per_rad: 0.0,
                static_friction_nm: 1.2e-3 * g,
                gear_ratio: 110.0,
                rated_voltage_v: 23.0,
            },
            amplifier: AmplifierConfig { gain: 4.32 },
            model: ModelConfig {
                modes: 1,
                tip_mass_kg: 0.0,
                sample_rate_hz: 200.0,
            },
            lqr: LqrConfig::paper(),
            h2: H2Config::paper(),
            truth: TruthConfig {
                modes: 4,
                accelerometer_mass_kg: 0.026,
                added_mass_position: 0.93,
                coulomb_friction_nm: 1.0 * 1.2e-3 * g,
                stribeck_velocity_rad_s: 0.05,
                friction_smoothing_rad_s: 0.01,
                friction_model: FrictionModel::Lugre,
                bristle_stiffness_nm_per_rad: default_bristle_stiffness(),
                bristle_damping_nm_s_per_rad: default_bristle_damping(),
                gravity: false,
                start_angle_deg: 0.0,
                integration_step_s: 5e-4,
            },
            dac: DacConfig {
                range_v: 10.0,
                bits: 12,
            },
            encoder: EncoderConfig {
                counts_per_rev: PAPER_COUNTS_PER_REV,
            },
            torque_sensor: TorqueSensorConfig {
                range_nm: PAPER_TORQUE_RANGE_NM,
                resolution_nm: 1.1e-3,
                noise_std_nm: 2e-3,
                bias_nm: 0.02,
            },
            pd: PdConfig {
                kp_v_per_rad: 60.0,
                kd_v_s_per_rad: 1.0,
                velocity_filter_hz: 50.0,
                move_angle_deg: 40.0,
                move_duration_s: 0.3,
                torque_feedback_rad_per_nm_s: default_torque_feedback(),
                torque_feedback_leak_hz: default_torque_feedback_leak(),
                torque_feedback_filter_hz: default_torque_feedback_filter(),
                torque_feedback_dead_nm: default_torque_feedback_dead(),
                hold_friction_dead_rad: default_hold_friction_dead(),
                hold_friction_scale_rad: default_hold_friction_scale(),
            },
            damping: DampingConfig {
                friction_compensation_motor_v: 0.5,
                friction_deadband_rad_s: 0.02,
                bumpless_tau_s: 0.1,
            },
            experiment: ExperimentConfig {
                hold_before_s: 0.2,
                duration_s: 6.0,
                added_masses_g: vec![0.0, 30.0, 60.0, 100.0],
            },
            tuned: TunedConfig {
                modes: 2,
                tip_mass_kg: 0.06,
                lqr: LqrConfig {
                    q_output: [1e5, 2e4],
                    r: 3.2,
                    process_noise: [1e-8, 1e-6, 1e-4, 1e-4],
                    measurement_noise: [1e-9, 4e-6],
                    input_disturbance: 1.0,
                    cost_feedthrough: true,
                },
                h2: H2Config::paper(),
                hinf: HinfConfig::default(),
            },
            deployment: DeploymentConfig {
                prefix: "rig_".into(),
                root_path: "/tmp/iceoryx2/rig/".into(),
                sim_rate_hz: 1000.0,
                dac_watchdog_s: 0.02,
                command_deadline_s: 0.0075,
                sensor_stale_s: 0.02,
                lock_memory: true,
                realtime_priority: 0,
                cpu: -1,
                active_instance: 1,
                io: RigIoKind::Sim,
            },
            ethercat: crate::ethercat::EthercatConfig::default(),
            payload: PayloadConfig::default(),
        }
    }

    /// The largest command the amplifier can follow: its rated output over its gain (V at the
    /// DAC; 23 V / 4.32 ≈ 5.32 V on the paper's rig), never beyond the DAC's own range.
    pub fn voltage_limit_v(&self) -> f64 {
        (self.motor.rated_voltage_v / self.amplifier.gain).min(self.dac.range_v)
    }

    /// Parses and validates a TOML text. Every section and key must be present: a file is the
    /// whole rig, so a misspelt key can never silently fall back to a default.
    ///
    /// The text is an **overlay** on the paper's rig ([`RigConfig::paper`]), as deployment
    /// files are: every key is optional, and a key given replaces the default's. A key the
    /// configuration does not have, or a value of the wrong kind (a table for a number, say),
    /// is refused with its full dotted name; a syntax error with its line and column.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let origin = if origin.is_empty() {
            String::new()
        } else {
            format!(" in {origin}")
        };
        let parse = |message: String| ConfigError::Parse {
            origin: origin.clone(),
            message,
        };
        let over: toml::Table = toml::from_str(text).map_err(|e| parse(e.to_string()))?;
        let mut base = toml::Table::try_from(Self::paper())
            .map_err(|e| parse(format!("the embedded default does not serialize: {e}")))?;
        overlay(&mut base, over, "").map_err(parse)?;
        let cfg: RigConfig = toml::Value::Table(base)
            .try_into()
            .map_err(|e: toml::de::Error| parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|cause| ConfigError::Io {
            path: path.display().to_string(),
            cause,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The default, or the file if one is given.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            Some(p) => Self::load(p),
            None => Ok(Self::paper()),
        }
    }

    /// The configuration as TOML (what `rig config` prints).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialize: {e}\n"))
    }

    /// Refuses non-physical values: every length, mass, inertia, rate and constant must be
    /// finite and positive, ratios within their ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let b = &self.beam;
        positive("beam.length_m", b.length_m, "a finite length > 0 m")?;
        positive("beam.width_m", b.width_m, "a finite width > 0 m")?;
        positive(
            "beam.thickness_m",
            b.thickness_m,
            "a finite thickness > 0 m",
        )?;
        if b.thickness_m >= b.width_m || b.thickness_m >= b.length_m {
            return Err(invalid(
                "beam.thickness_m",
                b.thickness_m,
                "a thin beam: thickness below width and length",
            ));
        }
        positive(
            "beam.density_kg_m3",
            b.density_kg_m3,
            "a finite density > 0 kg/m³",
        )?;
        positive(
            "beam.first_mode_hz",
            b.first_mode_hz,
            "a finite frequency > 0 Hz",
        )?;
        within(
            "beam.damping_ratio",
            b.damping_ratio,
            0.0,
            1.0,
            "a damping ratio in [0, 1)",
        )?;
        non_negative(
            "hub.force_sensor_inertia_kg_m2",
            self.hub.force_sensor_inertia_kg_m2,
            "a finite inertia ≥ 0 kg·m²",
        )?;
        non_negative(
            "hub.gripper_inertia_kg_m2",
            self.hub.gripper_inertia_kg_m2,
            "a finite inertia ≥ 0 kg·m²",
        )?;
        let m = &self.motor;
        positive(
            "motor.torque_constant_nm_per_a",
            m.torque_constant_nm_per_a,
            "a finite constant > 0 N·m/A",
        )?;
        positive(
            "motor.back_emf_v_s_per_rad",
            m.back_emf_v_s_per_rad,
            "a finite constant > 0 V·s/rad",
        )?;
        positive(
            "motor.resistance_ohm",
            m.resistance_ohm,
            "a finite resistance > 0 Ω",
        )?;
        non_negative(
            "motor.rotor_inertia_kg_m2",
            m.rotor_inertia_kg_m2,
            "a finite inertia ≥ 0 kg·m²",
        )?;
        non_negative(
            "motor.viscous_friction_nm_s_per_rad",
            m.viscous_friction_nm_s_per_rad,
            "a finite coefficient ≥ 0 N·m·s/rad",
        )?;
        non_negative(
            "motor.static_friction_nm",
            m.static_friction_nm,
            "a finite torque ≥ 0 N·m",
        )?;
        positive("motor.gear_ratio", m.gear_ratio, "a finite gear ratio > 0")?;
        positive(
            "motor.rated_voltage_v",
            m.rated_voltage_v,
            "a finite voltage > 0 V",
        )?;
        positive(
            "amplifier.gain",
            self.amplifier.gain,
            "a finite gain > 0 V/V",
        )?;
        let md = &self.model;
        if !(1..=8).contains(&md.modes) {
            return Err(invalid(
                "model.modes",
                md.modes as f64,
                "an integer from 1 to 8",
            ));
        }
        non_negative("model.tip_mass_kg", md.tip_mass_kg, "a finite mass ≥ 0 kg")?;
        positive(
            "model.sample_rate_hz",
            md.sample_rate_hz,
            "a finite rate > 0 Hz",
        )?;
        // The design model must resolve its highest mode below Nyquist only loosely; what it must
        // not do is sample slower than the first mode.
        if md.sample_rate_hz < 4.0 * b.first_mode_hz {
            return Err(invalid(
                "model.sample_rate_hz",
                md.sample_rate_hz,
                "a rate of at least 4 × beam.first_mode_hz",
            ));
        }
        validate_lqr("lqr", &self.lqr)?;
        validate_h2("h2", &self.h2)?;
        let t = &self.truth;
        if !(3..=8).contains(&t.modes) {
            return Err(invalid(
                "truth.modes",
                t.modes as f64,
                "an integer from 3 to 8",
            ));
        }
        non_negative(
            "truth.accelerometer_mass_kg",
            t.accelerometer_mass_kg,
            "a finite mass ≥ 0 kg",
        )?;
        within(
            "truth.added_mass_position",
            t.added_mass_position,
            0.0,
            1.0 + 1e-12,
            "a fraction of the beam length in [0, 1]",
        )?;
        non_negative(
            "truth.coulomb_friction_nm",
            t.coulomb_friction_nm,
            "a finite torque ≥ 0 N·m",
        )?;
        if t.coulomb_friction_nm > self.motor.static_friction_nm {
            return Err(invalid(
                "truth.coulomb_friction_nm",
                t.coulomb_friction_nm,
                "a torque no larger than motor.static_friction_nm",
            ));
        }
        positive(
            "truth.stribeck_velocity_rad_s",
            t.stribeck_velocity_rad_s,
            "a finite speed > 0 rad/s",
        )?;
        positive(
            "truth.friction_smoothing_rad_s",
            t.friction_smoothing_rad_s,
            "a finite speed > 0 rad/s",
        )?;
        positive(
            "truth.bristle_stiffness_nm_per_rad",
            t.bristle_stiffness_nm_per_rad,
            "a finite stiffness > 0 N·m/rad",
        )?;
        non_negative(
            "truth.bristle_damping_nm_s_per_rad",
            t.bristle_damping_nm_s_per_rad,
            "a finite damping ≥ 0 N·m·s/rad",
        )?;
        within(
            "truth.start_angle_deg",
            t.start_angle_deg,
            -360.0,
            360.0,
            "an angle in (−360, 360) deg",
        )?;
        within(
            "truth.integration_step_s",
            t.integration_step_s,
            1e-6,
            1e-3 + 1e-15,
            "a step from 1 µs to 1 ms",
        )?;
        positive("dac.range_v", self.dac.range_v, "a finite range > 0 V")?;
        if !(8..=24).contains(&self.dac.bits) {
            return Err(invalid(
                "dac.bits",
                self.dac.bits as f64,
                "a resolution of 8 to 24 bits",
            ));
        }
        if self.encoder.counts_per_rev < 4 {
            return Err(invalid(
                "encoder.counts_per_rev",
                self.encoder.counts_per_rev as f64,
                "at least 4 counts per revolution",
            ));
        }
        let ts = &self.torque_sensor;
        positive(
            "torque_sensor.range_nm",
            ts.range_nm,
            "a finite range > 0 N·m",
        )?;
        positive(
            "torque_sensor.resolution_nm",
            ts.resolution_nm,
            "a finite resolution > 0 N·m",
        )?;
        if ts.resolution_nm >= ts.range_nm {
            return Err(invalid(
                "torque_sensor.resolution_nm",
                ts.resolution_nm,
                "a resolution below torque_sensor.range_nm",
            ));
        }
        non_negative(
            "torque_sensor.noise_std_nm",
            ts.noise_std_nm,
            "a finite standard deviation ≥ 0 N·m",
        )?;
        within(
            "torque_sensor.bias_nm",
            ts.bias_nm,
            -ts.range_nm,
            ts.range_nm,
            "an offset within the sensor's range",
        )?;
        let pd = &self.pd;
        non_negative(
            "pd.kp_v_per_rad",
            pd.kp_v_per_rad,
            "a finite gain ≥ 0 V/rad",
        )?;
        non_negative(
            "pd.kd_v_s_per_rad",
            pd.kd_v_s_per_rad,
            "a finite gain ≥ 0 V·s/rad",
        )?;
        positive(
            "pd.velocity_filter_hz",
            pd.velocity_filter_hz,
            "a finite cut-off > 0 Hz",
        )?;
        within(
            "pd.move_angle_deg",
            pd.move_angle_deg,
            -360.0,
            360.0,
            "an angle in (−360, 360) deg",
        )?;
        positive(
            "pd.move_duration_s",
            pd.move_duration_s,
            "a finite duration > 0 s",
        )?;
        non_negative(
            "damping.friction_compensation_motor_v",
            self.damping.friction_compensation_motor_v,
            "a finite voltage ≥ 0 V",
        )?;
        non_negative(
            "damping.friction_deadband_rad_s",
            self.damping.friction_deadband_rad_s,
            "a finite speed ≥ 0 rad/s",
        )?;
        let p = &self.payload;
        non_negative("payload.range_g[0]", p.range_g[0], "a finite mass ≥ 0 g")?;
        if !(p.range_g[1].is_finite() && p.range_g[1] >= p.range_g[0] && p.range_g[1] <= 2000.0) {
            return Err(invalid(
                "payload.range_g[1]",
                p.range_g[1],
                "a mass from payload.range_g[0] to 2000 g",
            ));
        }
        within(
            "payload.damping_ratio",
            p.damping_ratio,
            0.0,
            0.5,
            "a damping ratio from 0 to 0.5",
        )?;
        within(
            "pd.torque_feedback_rad_per_nm_s",
            pd.torque_feedback_rad_per_nm_s,
            0.0,
            100.0,
            "a gain from 0 to 100 rad/(N·m·s)",
        )?;
        within(
            "pd.torque_feedback_leak_hz",
            pd.torque_feedback_leak_hz,
            0.0,
            0.25 * md.sample_rate_hz,
            "a corner from 0 Hz to a quarter of model.sample_rate_hz",
        )?;
        positive(
            "pd.torque_feedback_filter_hz",
            pd.torque_feedback_filter_hz,
            "a finite corner > 0 Hz",
        )?;
        non_negative(
            "pd.torque_feedback_dead_nm",
            pd.torque_feedback_dead_nm,
            "a finite torque ≥ 0 N·m",
        )?;
        non_negative(
            "pd.hold_friction_dead_rad",
            pd.hold_friction_dead_rad,
            "a finite angle ≥ 0 rad",
        )?;
        positive(
            "pd.hold_friction_scale_rad",
            pd.hold_friction_scale_rad,
            "a finite angle > 0 rad",
        )?;

        within(
            "damping.bumpless_tau_s",
            self.damping.bumpless_tau_s,
            1e-3,
            10.0,
            "a time constant of 1 ms to 10 s",
        )?;
        let e = &self.experiment;
        non_negative(
            "experiment.hold_before_s",
            e.hold_before_s,
            "a finite time ≥ 0 s",
        )?;
        positive(
            "experiment.duration_s",
            e.duration_s,
            "a finite duration > 0 s",
        )?;
        if e.duration_s <= pd.move_duration_s {
            return Err(invalid(
                "experiment.duration_s",
                e.duration_s,
                "a run longer than pd.move_duration_s",
            ));
        }
        for (i, m) in e.added_masses_g.iter().enumerate() {
            non_negative(
                &format!("experiment.added_masses_g[{i}]"),
                *m,
                "a finite mass ≥ 0 g",
            )?;
        }
        let tu = &self.tuned;
        if !(1..=8).contains(&tu.modes) {
            return Err(invalid(
                "tuned.modes",
                tu.modes as f64,
                "an integer from 1 to 8",
            ));
        }
        non_negative("tuned.tip_mass_kg", tu.tip_mass_kg, "a finite mass ≥ 0 kg")?;
        validate_lqr("tuned.lqr", &tu.lqr)?;
        validate_h2("tuned.h2", &tu.h2)?;
        let hi = &tu.hinf;
        non_negative(
            "tuned.hinf.mass_center_g",
            hi.mass_center_g,
            "a finite mass ≥ 0 g",
        )?;
        positive(
            "tuned.hinf.mass_radius_g",
            hi.mass_radius_g,
            "a finite half-width > 0 g",
        )?;
        if !(hi.mass_radius_g <= hi.mass_center_g) {
            return Err(invalid(
                "tuned.hinf.mass_radius_g",
                hi.mass_radius_g,
                "at most tuned.hinf.mass_center_g (no negative mass in the range)",
            ));
        }
        positive(
            "tuned.hinf.uncertainty_weight",
            hi.uncertainty_weight,
            "a finite weight > 0",
        )?;
        positive(
            "tuned.hinf.performance_weight",
            hi.performance_weight,
            "a finite weight > 0",
        )?;
        if !(hi.gamma_backoff >= 1.01 && hi.gamma_backoff.is_finite()) {
            return Err(invalid(
                "tuned.hinf.gamma_backoff",
                hi.gamma_backoff,
                "a finite multiple of the optimal γ ≥ 1.01",
            ));
        }
        let d = &self.deployment;
        if d.prefix.is_empty()
            || d.prefix.len() > 64
            || !d
                .prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
        {
            return Err(ConfigError::Invalid {
                key: "deployment.prefix".into(),
                value: format!("{:?}", d.prefix),
                expected: "1 to 64 letters, digits, '_', '-' or '.'".into(),
            });
        }
        if !d.root_path.starts_with('/') || d.root_path.len() > 200 {
            return Err(ConfigError::Invalid {
                key: "deployment.root_path".into(),
                value: format!("{:?}", d.root_path),
                expected: "an absolute path of at most 200 characters".into(),
            });
        }
        within(
            "deployment.sim_rate_hz",
            d.sim_rate_hz,
            1000.0,
            100_000.0,
            "a rate from 1 kHz to 100 kHz",
        )?;
        positive(
            "deployment.dac_watchdog_s",
            d.dac_watchdog_s,
            "a finite time > 0 s",
        )?;
        positive(
            "deployment.command_deadline_s",
            d.command_deadline_s,
            "a finite time > 0 s",
        )?;
        positive(
            "deployment.sensor_stale_s",
            d.sensor_stale_s,
            "a finite time > 0 s",
        )?;
        if !(0..=99).contains(&d.realtime_priority) {
            return Err(invalid(
                "deployment.realtime_priority",
                d.realtime_priority as f64,
                "0 (off) or a SCHED_FIFO priority 1..=99",
            ));
        }
        if d.cpu < -1 {
            return Err(invalid(
                "deployment.cpu",
                d.cpu as f64,
                "−1 (no pinning) or a CPU index",
            ));
        }
        if d.active_instance == 0 {
            return Err(invalid(
                "deployment.active_instance",
                0.0,
                "an instance id ≥ 1",
            ));
        }
        self.ethercat.validate()?;
        if self.model.sample_rate_hz > d.sim_rate_hz {
            return Err(invalid(
                "model.sample_rate_hz",
                self.model.sample_rate_hz,
                "a loop rate no faster than deployment.sim_rate_hz",
            ));
        }
        Ok(())
    }
}

fn validate_lqr(section: &str, l: &LqrConfig) -> Result<(), ConfigError> {
    for (i, v) in l.q_output.iter().enumerate() {
        non_negative(
            &format!("{section}.q_output[{i}]"),
            *v,
            "a finite weight ≥ 0",
        )?;
    }
    positive(&format!("{section}.r"), l.r, "a finite weight > 0")?;
    for (i, v) in l.process_noise.iter().enumerate() {
        non_negative(
            &format!("{section}.process_noise[{i}]"),
            *v,
            "a finite variance ≥ 0",
        )?;
    }
    for (i, v) in l.measurement_noise.iter().enumerate() {
        positive(
            &format!("{section}.measurement_noise[{i}]"),
            *v,
            "a finite variance > 0",
        )?;
    }
    Ok(())
}

fn validate_h2(section: &str, h: &H2Config) -> Result<(), ConfigError> {
    for (k, v) in [("wm", h.wm), ("wb", h.wb), ("wze", h.wze), ("wzf", h.wzf)] {
        non_negative(&format!("{section}.{k}"), v, "a finite weight ≥ 0")?;
    }
    for (k, v) in [("we", h.we), ("wf", h.wf), ("wu", h.wu)] {
        positive(
            &format!("{section}.{k}"),
            v,
            "a finite weight > 0 (it makes the H2 problem regular)",
        )?;
    }
    Ok(())
}

/// The refusal of `key = value`, with the domain it should lie in (`expected`, in words).
pub fn invalid(key: &str, value: f64, expected: &str) -> ConfigError {
    ConfigError::Invalid {
        key: key.to_string(),
        value: format_value(value),
        expected: expected.to_string(),
    }
}

fn format_value(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else {
        format!("{v}")
    }
}

/// `key = v` must be finite and > 0.
pub fn positive(key: &str, v: f64, expected: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, v, expected))
    }
}

/// `key = v` must be finite and ≥ 0.
pub fn non_negative(key: &str, v: f64, expected: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(key, v, expected))
    }
}

/// `key = v` must be finite and in [lo, hi).
pub fn within(key: &str, v: f64, lo: f64, hi: f64, expected: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v < hi {
        Ok(())
    } else {
        Err(invalid(key, v, expected))
    }
}
