//! The real-time logic of the loop, IPC-free: the controllers (the PD joint controller with
//! its move, the paper's current estimator with state feedback, the per-sample step that
//! switches between them), the actuator law (saturation, friction compensation), the three
//! per-process stages ([`pipeline`]) and the hardware boundary ([`rig_io`]). The same code runs
//! in the offline experiment and in the processes.
//!
//! Must not touch IPC, clocks or the file system, and must not allocate after construction:
//! lifecycle `new` (validates, allocates) → `step` (real-time: never allocates, never panics)
//! → drop. A controller sees only y = [encoder angle, wrist torque] and the voltage actually
//! applied (less the friction compensation, [`estimator_input_v`]), never the plant's state.

// `!(x > 0.0)` is how this crate says "not a positive number, NaN included": the negated
// comparison is the point, not an accident.
#![warn(missing_docs)]
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod pipeline;
pub mod rig_io;
pub mod shaping;

use flexdamp_model::config::RigConfig;
use flexdamp_model::synthesis::{ControllerDesign, WorstCase};
use nalgebra::{DMatrix, DVector};
use thiserror::Error;

/// Why a design cannot be run.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ControllerError {
    /// A gain or model matrix has the wrong shape for the rig's design.
    #[error("design {name}: {what} has shape {found:?}, expected {expected:?}")]
    Dimension {
        /// The design's name.
        name: String,
        /// The matrix ("K", "L", "A", …).
        what: &'static str,
        /// The (rows, columns) the design's model calls for.
        expected: (usize, usize),
        /// The (rows, columns) it has.
        found: (usize, usize),
    },
    /// A gain or model matrix holds NaN or an infinity.
    #[error("design {name}: {what} holds a non-finite number")]
    NonFinite {
        /// The design's name.
        name: String,
        /// The matrix ("K", "L", "A", …).
        what: &'static str,
    },
    /// The closed loop of plant and estimator is unstable on the design's own model.
    #[error("design {name}: its closed loop is unstable (spectral radius {rho}) on its own model")]
    Unstable {
        /// The design's name.
        name: String,
        /// Spectral radius of the closed loop (≥ 1).
        rho: f64,
    },
    /// The design's model is not the rig's shape: [θ, q₁..qₙ, θ̇, q̇₁..q̇ₙ] with n ≥ 1.
    #[error(
        "design {name}: its model has {found} states but the rig's design needs an even count ≥ 4"
    )]
    States {
        /// The design's name.
        name: String,
        /// The number of states its model has.
        found: usize,
    },
    /// The design was made for another sample rate than the loop's.
    #[error("design {name} was made for {design_hz} Hz but the loop runs at {loop_hz} Hz (model.sample_rate_hz)")]
    SampleRate {
        /// The design's name.
        name: String,
        /// The rate its model was discretized at (Hz).
        design_hz: f64,
        /// The loop's rate, `model.sample_rate_hz` (Hz).
        loop_hz: f64,
    },
    /// The configuration's design model, which PD's feed-forward inverts, cannot be built.
    #[error("PD's feed-forward: {detail}")]
    FeedForward {
        /// Why the model could not be built.
        detail: String,
    },
}

/// The move of Section 4: a cubic polynomial from `start` to `end` in `duration`, starting at
/// `t0`. Zero velocity at both ends; the acceleration jumps to ±6Δ/T² at start and stop, which
/// is what excites the beam ("the fast start and stop of the motion").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CubicMove {
    /// Joint angle at the start (rad).
    pub start_rad: f64,
    /// Joint angle at the end (rad).
    pub end_rad: f64,
    /// When the move starts, on the loop's sample clock (s).
    pub t0_s: f64,
    /// How long it lasts (s).
    pub duration_s: f64,
}

impl CubicMove {
    /// Reference angle and speed at time `t_s`. Real-time: yes.
    pub fn reference(&self, t_s: f64) -> (f64, f64) {
        let d = self.end_rad - self.start_rad;
        let s = ((t_s - self.t0_s) / self.duration_s).clamp(0.0, 1.0);
        let pos = self.start_rad + d * (3.0 * s * s - 2.0 * s * s * s);
        let vel = if s > 0.0 && s < 1.0 {
            d * (6.0 * s - 6.0 * s * s) / self.duration_s
        } else {
            0.0
        };
        (pos, vel)
    }

    /// Reference acceleration at `t_s` (rad/s²): 6Δ/T² at the start falling linearly to
    /// −6Δ/T² at the end, zero outside the move. Real-time: yes.
    pub fn acceleration(&self, t_s: f64) -> f64 {
        let s = (t_s - self.t0_s) / self.duration_s;
        if (0.0..1.0).contains(&s) {
            (self.end_rad - self.start_rad) * (6.0 - 12.0 * s) / (self.duration_s * self.duration_s)
        } else {
            0.0
        }
    }

    /// Whether the move is over at `t_s`.
    pub fn finished(&self, t_s: f64) -> bool {
        t_s >= self.t0_s + self.duration_s
    }
}

/// PD joint control on the encoder: u = Kp (θ_ref − θ) + Kd (θ̇_ref − θ̇_f), with θ̇_f the
/// backward difference of the encoder through a first-order low-pass filter.
#[derive(Debug, Clone)]
pub struct PdController {
    kp: f64,
    kd: f64,
    alpha: f64,
    last_theta: Option<f64>,
    speed: f64,
}

impl PdController {
    /// The PD of `cfg.pd` (gains, velocity filter) for a loop of period `ts_s` (s).
    pub fn new(cfg: &RigConfig, ts_s: f64) -> Self {
        let wc = 2.0 * std::f64::consts::PI * cfg.pd.velocity_filter_hz;
        PdController {
            kp: cfg.pd.kp_v_per_rad,
            kd: cfg.pd.kd_v_s_per_rad,
            alpha: 1.0 - (-wc * ts_s).exp(),
            last_theta: None,
            speed: 0.0,
        }
    }

    /// The last angle it saw (0 before the first). Real-time: yes.
    pub fn last_angle(&self) -> f64 {
        self.last_theta.unwrap_or(0.0)
    }

    /// The command on the last angle and speed, without a new measurement (the sample was
    /// unusable): the speed estimate holds. Real-time: yes.
    pub fn hold(&self, reference: (f64, f64)) -> f64 {
        let theta = self.last_angle();
        self.kp * (reference.0 - theta) + self.kd * (reference.1 - self.speed)
    }

    /// `ts_s`: the time since the previous measurement it was given. Real-time: yes.
    pub fn step(&mut self, theta: f64, reference: (f64, f64), ts_s: f64) -> f64 {
        if let Some(last) = self.last_theta {
            let raw = (theta - last) / ts_s;
            self.speed += self.alpha * (raw - self.speed);
        }
        self.last_theta = Some(theta);
        self.kp * (reference.0 - theta) + self.kd * (reference.1 - self.speed)
    }
}

/// PD's feed-forward along a shaped move: the voltage that drives the design model's joint
/// along the reference with the beam's first mode carried by it (the model inverted with its
/// root driven, the mode at the frequency the move is shaped for), plus the joint's dry
/// friction in the reference's direction.
///
/// Why: a shaper cancels the vibration of the motion it is given, and PD alone does not give
/// the joint the shaped motion. Measured (docs/model.md §12.5), its tracking error is mostly
/// the back-EMF's (1 V per rad/s) and the dry friction's, and the joint pausing between the
/// shaper's sub-moves sticks and stops short: at 100 g, 4–5 mm of first-mode ringing after a
/// ZVD move for a mode 3 % off, where the shaper alone leaves 0.5 mm. With it the joint follows
/// the shaped reference and the ringing left is the shaper's own.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MoveFeedForward {
    /// V per rad/s of reference speed (back-EMF and viscous friction).
    speed_v_per_rad_s: f64,
    /// V per rad/s² of reference acceleration: the joint's inertia, the beam rigid (M₀₀/b).
    acceleration_v_per_rad_s2: f64,
    /// The first mode's coupling over its modal mass (a/m) and per volt (a/b).
    coupling_per_mass: f64,
    coupling_v: f64,
    /// V against the joint's dry friction, in the reference speed's direction.
    friction_v: f64,
    /// The mode the move is shaped for (ω rad/s, ζ) and its state (q, q̇) driven by the
    /// reference, at `t_s`.
    omega: f64,
    zeta: f64,
    q: f64,
    qd: f64,
    t_s: f64,
}

/// The feed-forward's mode is integrated in steps of at most this (s).
const FF_STEP_S: f64 = 5e-4;

impl MoveFeedForward {
    /// From the configuration's design model (one mode) and the motor's static friction
    /// (Table 4). Not real-time.
    pub fn from_config(cfg: &RigConfig) -> Result<Self, flexdamp_model::config::ConfigError> {
        let m = flexdamp_model::physical::PhysicalModel::new(cfg, 1, cfg.model.tip_mass_kg)?;
        let per_volt = m.input[(0, 0)];
        Ok(MoveFeedForward {
            speed_v_per_rad_s: m.damping[(0, 0)] / per_volt,
            acceleration_v_per_rad_s2: m.mass[(0, 0)] / per_volt,
            coupling_per_mass: m.mass[(0, 1)] / m.mass[(1, 1)],
            coupling_v: m.mass[(0, 1)] / per_volt,
            friction_v: cfg.motor.static_friction_nm * cfg.motor.gear_ratio / per_volt,
            ..MoveFeedForward::default()
        })
    }

    /// A shaped move for the mode `mode` (Hz, ζ) begins at `t0_s`, the beam at rest.
    /// Real-time: yes.
    pub fn start(&mut self, mode: (f64, f64), t0_s: f64) {
        self.omega = 2.0 * std::f64::consts::PI * mode.0;
        self.zeta = mode.1;
        self.q = 0.0;
        self.qd = 0.0;
        self.t_s = t0_s;
    }

    /// The voltage at `t_s` for the reference speed `speed` and acceleration `acceleration`,
    /// the mode driven by the acceleration since the last call (held over the interval;
    /// semi-implicit Euler, at most a second of it). Real-time: yes.
    pub fn voltage(&mut self, t_s: f64, speed: f64, acceleration: f64) -> f64 {
        let (w, z) = (self.omega, self.zeta);
        // No mode (ω = 0): the beam rigid, its mode's term left out.
        let carried = if w > 0.0 { 1.0 } else { 0.0 };
        let qdd = |q: f64, qd: f64| {
            carried * (-self.coupling_per_mass * acceleration - 2.0 * z * w * qd - w * w * q)
        };
        let dt = (t_s - self.t_s).clamp(0.0, 1.0);
        if dt > 0.0 {
            let steps = (dt / FF_STEP_S).ceil();
            let h = dt / steps;
            for _ in 0..steps as u32 {
                self.qd += h * qdd(self.q, self.qd);
                self.q += h * self.qd;
            }
            self.t_s = t_s;
        }
        let dry = if speed.abs() > 1e-3 {
            self.friction_v * speed.signum()
        } else {
            0.0
        };
        self.speed_v_per_rad_s * speed
            + self.acceleration_v_per_rad_s2 * acceleration
            + self.coupling_v * qdd(self.q, self.qd)
            + dry
    }
}

/// The paper's current estimator (eq 6) with state feedback u = −K x̂ (eq 5).
#[derive(Debug, Clone)]
pub struct DampingController {
    a: DMatrix<f64>,
    b: DVector<f64>,
    c: DMatrix<f64>,
    d: DVector<f64>,
    l: DMatrix<f64>,
    k: DVector<f64>,
    /// The H∞ central controller's worst-case terms (all zero for LQR and H2 designs).
    k_nu: DVector<f64>,
    w: DMatrix<f64>,
    v: DMatrix<f64>,
    e: DMatrix<f64>,
    xhat: DVector<f64>,
    pred: DVector<f64>,
    /// B₁ times the disturbance expected over the next period (zero for LQR and H2).
    dhat: DVector<f64>,
    /// The measurement residual y − C x̄ − D u, reported to the monitors.
    innov: DVector<f64>,
    /// The filter's innovation ν = innov − E x̄, which drives the estimate and the command.
    nu: DVector<f64>,
    velocity_index: usize,
}

impl DampingController {
    /// Validates and loads a design: shapes that fit its model, finite numbers, and a stable
    /// closed loop (plant and estimator) on its own model. Not real-time.
    pub fn new(design: &ControllerDesign) -> Result<Self, ControllerError> {
        let name = design.name.clone();
        let m = &design.model;
        let nx = m.ad.nrows();
        if nx < 4 || !nx.is_multiple_of(2) {
            return Err(ControllerError::States { name, found: nx });
        }
        let wc = design
            .worst_case
            .clone()
            .unwrap_or_else(|| WorstCase::none(nx));
        let shapes: [(&'static str, &DMatrix<f64>, (usize, usize)); 10] = [
            ("A", &m.ad, (nx, nx)),
            ("B", &m.bd, (nx, 1)),
            ("C", &m.c, (2, nx)),
            ("D", &m.d, (2, 1)),
            ("K", &design.k, (1, nx)),
            ("L", &design.l, (nx, 2)),
            ("K_nu", &wc.k_nu, (1, 2)),
            ("W", &wc.w, (nx, nx)),
            ("V", &wc.v, (nx, 2)),
            ("E", &wc.e, (2, nx)),
        ];
        for (what, mat, expected) in shapes {
            if mat.shape() != expected {
                return Err(ControllerError::Dimension {
                    name,
                    what,
                    expected,
                    found: mat.shape(),
                });
            }
            if !mat.iter().all(|v| v.is_finite()) {
                return Err(ControllerError::NonFinite { name, what });
            }
        }
        // The loop on its own model: A − BK and A − LCA for the paper's observer.
        let rho = design.spectral_radius_on(m).unwrap_or(f64::INFINITY);
        if !(rho < 1.0) {
            return Err(ControllerError::Unstable { name, rho });
        }
        Ok(DampingController {
            a: m.ad.clone(),
            b: m.bd.column(0).into_owned(),
            c: m.c.clone(),
            d: m.d.column(0).into_owned(),
            l: design.l.clone(),
            k: design.k.row(0).transpose(),
            k_nu: wc.k_nu.row(0).transpose(),
            w: wc.w,
            v: wc.v,
            e: wc.e,
            xhat: DVector::zeros(nx),
            pred: DVector::zeros(nx),
            dhat: DVector::zeros(nx),
            innov: DVector::zeros(2),
            nu: DVector::zeros(2),
            velocity_index: nx / 2,
        })
    }

    /// Sets the estimate (e.g. all zeros at rest). Real-time: yes.
    pub fn reset(&mut self) {
        self.xhat.fill(0.0);
        self.dhat.fill(0.0);
        self.nu.fill(0.0);
    }

    /// Starts the angle estimate at a measured offset from the setpoint (the other states at
    /// rest), so a controller that starts with the joint away from its setpoint — a restarted
    /// estimator, say — does not begin by estimating a phantom motion. Real-time: yes.
    pub fn start_at_angle(&mut self, angle_from_setpoint_rad: f64) {
        self.reset();
        self.xhat[0] = angle_from_setpoint_rad;
    }

    /// Shifts the angle coordinate when the setpoint moves by `delta_rad` (θ is a pure
    /// integrator in the model, so the shift is exact; d̂ = W x̂ + V ν shifts with x̂).
    /// Real-time: yes.
    pub fn shift_setpoint(&mut self, delta_rad: f64) {
        self.xhat[0] -= delta_rad;
        self.dhat.axpy(-delta_rad, &self.w.column(0), 1.0);
    }

    /// Eq (6): x̂ ← A x̂ + B u + L (y − C (A x̂ + B u) − D u), with `u_applied` the voltage that
    /// acted over the last period and `y` = [θ − θ_setpoint, τ] sampled at its end. An H∞
    /// design adds its worst-case terms ([`flexdamp_model::synthesis::WorstCase`]).
    /// Real-time: yes.
    pub fn update(&mut self, y: [f64; 2], u_applied: f64) {
        self.pred.copy_from(&self.dhat);
        self.pred.gemv(1.0, &self.a, &self.xhat, 1.0);
        self.pred.axpy(u_applied, &self.b, 1.0);
        self.innov[0] = y[0];
        self.innov[1] = y[1];
        self.innov.gemv(-1.0, &self.c, &self.pred, 1.0);
        self.innov.axpy(-u_applied, &self.d, 1.0);
        self.nu.copy_from(&self.innov);
        self.nu.gemv(-1.0, &self.e, &self.pred, 1.0);
        self.xhat.copy_from(&self.pred);
        self.xhat.gemv(1.0, &self.l, &self.nu, 1.0);
        self.dhat.gemv(1.0, &self.w, &self.xhat, 0.0);
        self.dhat.gemv(1.0, &self.v, &self.nu, 1.0);
    }

    /// Time update only, x̂ ← A x̂ + B u (+ d̂): for a period whose sample never came (the loop
    /// missed a deadline), so the model keeps step with the plant. Real-time: yes.
    pub fn predict(&mut self, u_applied: f64) {
        self.pred.copy_from(&self.dhat);
        self.pred.gemv(1.0, &self.a, &self.xhat, 1.0);
        self.pred.axpy(u_applied, &self.b, 1.0);
        self.xhat.copy_from(&self.pred);
        self.nu.fill(0.0);
        self.dhat.gemv(1.0, &self.w, &self.xhat, 0.0);
    }

    /// u = −K x̂ + K_ν ν (before friction compensation and saturation; K_ν = 0 but for H∞).
    /// Real-time: yes.
    pub fn command(&self) -> f64 {
        -self.k.dot(&self.xhat) + self.k_nu.dot(&self.nu)
    }

    /// [`DampingController::command`] about a moving reference: the joint's angle
    /// `angle_ref_rad` (from the setpoint) and speed `speed_ref_rad_s` in place of the
    /// setpoint at rest, the beam's modes still regulated to zero,
    /// u = −K (x̂ − x_ref) + K_ν ν. At rest on the setpoint it is `command()`. Damping during a
    /// move follows the move this way instead of pulling the joint to its end. Real-time: yes.
    pub fn command_tracking(&self, angle_ref_rad: f64, speed_ref_rad_s: f64) -> f64 {
        self.command() + self.k[0] * angle_ref_rad + self.k[self.velocity_index] * speed_ref_rad_s
    }

    /// The estimated joint speed θ̇̂ (rad/s), for friction compensation. Real-time: yes.
    pub fn estimated_joint_speed(&self) -> f64 {
        self.xhat[self.velocity_index]
    }

    /// The last innovation y − ŷ, for readiness checks. Real-time: yes.
    pub fn innovation(&self) -> [f64; 2] {
        [self.innov[0], self.innov[1]]
    }

    /// Fault injection only: the estimate x̂ overwritten with NaN, as a memory fault can leave
    /// it. NaN is sticky through the recursion, so every command after it is non-finite until
    /// the instance is restarted. Real-time: yes.
    pub fn corrupt_estimate(&mut self) {
        self.xhat.fill(f64::NAN);
        self.dhat.fill(f64::NAN);
    }

    /// The estimate x̂. Real-time: yes.
    pub fn state(&self) -> &[f64] {
        self.xhat.as_slice()
    }

    /// Number of estimated states.
    pub fn states(&self) -> usize {
        self.xhat.len()
    }
}

pub use flexdamp_msg::ControlLaw;

/// One sample's output of [`JointController::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Requested voltage, before friction compensation and saturation.
    pub u_request_v: f64,
    /// Which law computed it: PD (the move, or holding its end) or damping.
    pub law: ControlLaw,
    /// Estimated joint speed (rad/s), for the actuator's friction compensation.
    pub estimated_speed_rad_s: f64,
}

/// The whole control law of one loop: PD during the move; afterwards PD or damping as the
/// mode says; the estimator runs in every mode, fed the applied voltage.
#[derive(Debug, Clone)]
pub struct JointController {
    pd: PdController,
    damping: Option<DampingController>,
    motion: CubicMove,
    /// The move's input shaper (none: the cubic as it is).
    shaper: shaping::Shaper,
    /// PD's feed-forward along a shaped move.
    feed_forward: MoveFeedForward,
    ts_s: f64,
    /// Whole periods after the last DAC write at which the amplifier's watchdog drops the
    /// output to 0 V (`deployment.dac_watchdog_s`).
    watchdog_periods: u32,
    /// Periods since PD's last usable measurement (the speed's finite difference spans them).
    pd_periods: u32,
    law: ControlLaw,
    started: bool,
    /// How PD holds the move's end, and the torque-feedback hold's state.
    hold_law: HoldLaw,
    hold: TorqueFeedbackHold,
}

impl JointController {
    /// Not real-time.
    pub fn new(
        cfg: &RigConfig,
        design: Option<&ControllerDesign>,
        motion: CubicMove,
    ) -> Result<Self, ControllerError> {
        let ts_s = 1.0 / cfg.model.sample_rate_hz;
        if let Some(d) = design {
            if (d.model.ts_s - ts_s).abs() > 1e-9 * ts_s.max(1.0) {
                return Err(ControllerError::SampleRate {
                    name: d.name.clone(),
                    design_hz: 1.0 / d.model.ts_s,
                    loop_hz: cfg.model.sample_rate_hz,
                });
            }
        }
        Ok(JointController {
            pd: PdController::new(cfg, ts_s),
            damping: design.map(DampingController::new).transpose()?,
            motion,
            shaper: shaping::Shaper::none(),
            feed_forward: MoveFeedForward::from_config(cfg).map_err(|e| {
                ControllerError::FeedForward {
                    detail: e.to_string(),
                }
            })?,
            ts_s,
            watchdog_periods: ((cfg.deployment.dac_watchdog_s / ts_s).ceil() as u32).max(1),
            pd_periods: 0,
            law: ControlLaw::Pd,
            started: false,
            hold_law: HoldLaw::Pd,
            hold: TorqueFeedbackHold::new(cfg, ts_s),
        })
    }

    /// The move being followed (or whose end is held).
    pub fn motion(&self) -> &CubicMove {
        &self.motion
    }

    /// Follows a new move from its `t0_s`; the damping estimate is shifted to the new
    /// setpoint (the move's end). Real-time: yes.
    pub fn set_motion(&mut self, motion: CubicMove) {
        self.set_shaped_motion(motion, shaping::Shaper::none());
    }

    /// [`JointController::set_motion`] with the move convolved with `shaper`: it reaches
    /// its end `shaper.duration_s()` later. Real-time: yes.
    pub fn set_shaped_motion(&mut self, motion: CubicMove, shaper: shaping::Shaper) {
        let delta = motion.end_rad - self.motion.end_rad;
        if let Some(d) = self.damping.as_mut() {
            d.shift_setpoint(delta);
        }
        self.motion = motion;
        self.shaper = shaper;
        self.feed_forward.start(shaper.mode(), motion.t0_s);
    }

    /// The move goes on with `shaper` in place of its own (a re-plan mid-move: the same base,
    /// PD's feed-forward as it was). Real-time: yes.
    pub fn replace_shaper(&mut self, shaper: shaping::Shaper) {
        self.shaper = shaper;
    }

    /// The torque-feedback hold (its state: the reference shift, the integral).
    pub fn torque_feedback_hold(&self) -> &TorqueFeedbackHold {
        &self.hold
    }

    /// How PD holds the move's end.
    pub fn hold_law(&self) -> HoldLaw {
        self.hold_law
    }

    /// Sets how PD holds the move's end (it applies from the move's end on). Real-time: yes.
    pub fn set_hold_law(&mut self, law: HoldLaw) {
        self.hold_law = law;
    }

    /// The move's shaper.
    pub fn shaper(&self) -> &shaping::Shaper {
        &self.shaper
    }

    /// The law in force: PD or damping.
    pub fn law(&self) -> ControlLaw {
        self.law
    }

    /// Requests a law; damping without a design stays PD. Real-time: yes.
    pub fn set_law(&mut self, law: ControlLaw) {
        self.law = if self.damping.is_some() {
            law
        } else {
            ControlLaw::Pd
        };
    }

    /// The damping controller, if the loop has a design; mutable, to reset its estimate or
    /// shift its setpoint.
    pub fn damping_mut(&mut self) -> Option<&mut DampingController> {
        self.damping.as_mut()
    }

    /// The damping controller, if the loop has a design.
    pub fn damping(&self) -> Option<&DampingController> {
        self.damping.as_ref()
    }

    /// One sample: `t_s` the sample time, `y` = [θ, τ] in SI, `u_applied_v` the voltage that
    /// acted over the period that just ended. Real-time: yes.
    pub fn step(&mut self, t_s: f64, y: [f64; 2], u_applied_v: f64) -> ControlOutput {
        self.step_after(t_s, y, u_applied_v, 1)
    }

    /// [`JointController::step`] when `periods` sampling periods (≥ 1) have passed since the
    /// previous sample with `u_applied_v` held: the estimator coasts through the missing ones.
    /// Real-time: yes.
    pub fn step_after(
        &mut self,
        t_s: f64,
        y: [f64; 2],
        u_applied_v: f64,
        periods: u32,
    ) -> ControlOutput {
        self.step_with(t_s, Some(y), u_applied_v, periods)
    }

    /// The general step: `y` is `None` when the sample was flagged unusable, and then the
    /// estimator only predicts (a bogus innovation would corrupt x̂) and PD acts on its last
    /// angle and speed, updating neither; its next speed estimate spans the whole gap.
    /// Real-time: yes.
    pub fn step_with(
        &mut self,
        t_s: f64,
        y: Option<[f64; 2]>,
        u_applied_v: f64,
        periods: u32,
    ) -> ControlOutput {
        self.step_measured(t_s, y.map(|y| y[0]), y, u_applied_v, periods)
    }

    /// [`JointController::step_with`] when the angle is good but the torque is not (the wrist
    /// sensor at full scale): PD, which needs only the angle, acts on `angle_rad`; the
    /// estimator, which needs both, gets `y` (`None`: it only predicts). Real-time: yes.
    pub fn step_measured(
        &mut self,
        t_s: f64,
        angle_rad: Option<f64>,
        y: Option<[f64; 2]>,
        u_applied_v: f64,
        periods: u32,
    ) -> ControlOutput {
        let setpoint = self.motion.end_rad;
        if let Some(d) = self.damping.as_mut() {
            if !self.started {
                if let Some(y) = y {
                    d.start_at_angle(y[0] - setpoint);
                    self.started = true;
                }
            }
            // Through a gap (the loop missed periods: the machine stalled) the voltage held
            // only until the amplifier's watchdog dropped it to 0 V, as the hardware does.
            let periods = periods.clamp(1, 100);
            let held = |k: u32| {
                if k <= self.watchdog_periods {
                    u_applied_v
                } else {
                    0.0
                }
            };
            for k in 1..periods {
                d.predict(held(k));
            }
            match y {
                Some(y) => d.update([y[0] - setpoint, y[1]], held(periods)),
                None => d.predict(held(periods)),
            }
        }
        let mut reference = self.shaper.reference(&self.motion, t_s);
        let ended = t_s >= self.motion.t0_s + self.motion.duration_s + self.shaper.duration_s();
        let holding = ended && self.hold_law == HoldLaw::TorqueFeedback;
        if holding {
            reference.0 += self.hold.shift(y.map(|y| y[1]));
        } else {
            self.hold.reset();
        }
        self.pd_periods = self.pd_periods.saturating_add(periods.clamp(1, 100));
        let u_pd = match angle_rad {
            Some(angle) => {
                let dt = self.ts_s * f64::from(self.pd_periods.min(100));
                self.pd_periods = 0;
                self.pd.step(angle, reference, dt)
            }
            None => self.pd.hold(reference),
        } + if self.shaper.is_shaped() {
            let acc = self.shaper.acceleration(&self.motion, t_s);
            self.feed_forward.voltage(t_s, reference.1, acc)
        } else {
            0.0
        } + if holding {
            angle_rad.map_or(0.0, |a| self.hold.friction_v(reference.0 - a))
        } else {
            0.0
        };
        match (self.law, self.damping.as_ref()) {
            (ControlLaw::Damping, Some(d)) => ControlOutput {
                u_request_v: d.command_tracking(reference.0 - setpoint, reference.1),
                law: ControlLaw::Damping,
                estimated_speed_rad_s: d.estimated_joint_speed(),
            },
            _ => ControlOutput {
                u_request_v: u_pd,
                law: ControlLaw::Pd,
                estimated_speed_rad_s: self
                    .damping
                    .as_ref()
                    .map_or(0.0, |d| d.estimated_joint_speed()),
            },
        }
    }
}

pub use flexdamp_msg::HoldLaw;

/// PD's hold of a move's end with torque feedback ([`HoldLaw::TorqueFeedback`], issue 28):
///
/// - **Integral force feedback** (Preumont's IFF): the joint's reference is shifted by
///   g·∫τ, the wrist torque's leaky integral. The wrist sensor sits between the PD-held hub
///   (a position actuator) and the beam, so this is the collocated force feedback whose
///   closed-loop poles stay in the left half-plane for any gain and any payload: the beam's
///   root moment makes the hub give way, in phase with the modal velocity. No model, no
///   payload: measured ζ ≈ 0.4 of the first mode from 0 to 300 g (docs/model.md §13). The
///   leak (a first-order high-pass on the feedback) returns the joint to its setpoint once
///   the beam is still.
/// - **A smooth Coulomb compensation on PD's error**: the static friction's voltage in the
///   error's direction, none within a dead band, a tanh of the excess beyond it. PD alone
///   stops the joint wherever its voltage falls below the static friction's (±3.8 mrad with
///   Kp = 60 V/rad on the paper's motor): the hub then cannot give way to a small root
///   moment, the feedback damps nothing, and the last millimetres ring at the beam's own
///   damping. Within the band the compensation is zero, so nothing hunts at rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueFeedbackHold {
    /// g·T (rad per N·m per sample) and the leak per sample.
    gain: f64,
    keep: f64,
    shift_rad: f64,
    /// The static friction at the DAC (V), and the errors of its smooth compensation (rad):
    /// none within `friction_dead_rad`, tanh((|e| − dead)/`friction_scale_rad`) beyond.
    friction_v: f64,
    friction_dead_rad: f64,
    friction_scale_rad: f64,
    /// The wrist torque low-passed before the integral (per-sample gain) and its state, and
    /// the dead band it is fed through (N·m).
    torque_alpha: f64,
    torque_f: f64,
    torque_dead_nm: f64,
}

impl TorqueFeedbackHold {
    /// From `pd.torque_feedback_*` and `pd.hold_friction_*`, at a sample period of `ts_s`.
    pub fn new(cfg: &RigConfig, ts_s: f64) -> Self {
        TorqueFeedbackHold {
            gain: cfg.pd.torque_feedback_rad_per_nm_s * ts_s,
            keep: (-2.0 * std::f64::consts::PI * cfg.pd.torque_feedback_leak_hz * ts_s).exp(),
            shift_rad: 0.0,
            friction_v: cfg.motor.static_friction_nm * cfg.motor.gear_ratio
                / flexdamp_model::physical::HubModel::of(cfg).torque_per_volt,
            friction_dead_rad: cfg.pd.hold_friction_dead_rad,
            friction_scale_rad: cfg.pd.hold_friction_scale_rad,
            torque_alpha: 1.0
                - (-2.0 * std::f64::consts::PI * cfg.pd.torque_feedback_filter_hz * ts_s).exp(),
            torque_f: 0.0,
            torque_dead_nm: cfg.pd.torque_feedback_dead_nm,
        }
    }

    /// Forgets its state (a new move). Real-time: yes.
    pub fn reset(&mut self) {
        self.shift_rad = 0.0;
        self.torque_f = 0.0;
    }

    /// The reference shift after one more sample of the tared wrist torque (N·m; None: an
    /// unusable sample, the shift only leaks). Real-time: yes.
    pub fn shift(&mut self, torque_nm: Option<f64>) -> f64 {
        if let Some(t) = torque_nm {
            self.torque_f += self.torque_alpha * (t - self.torque_f);
        }
        // The sensor's noise at rest feeds nothing: through the integral and the friction
        // compensation's slope it was a chatter of 16 mV RMS at rest (measured).
        let fed = (self.torque_f.abs() - self.torque_dead_nm).max(0.0) * self.torque_f.signum();
        self.shift_rad = self.keep * self.shift_rad + self.gain * fed;
        self.shift_rad
    }

    /// The reference shift now (rad).
    pub fn shift_rad(&self) -> f64 {
        self.shift_rad
    }

    /// The smooth Coulomb compensation for PD's error `error_rad` (V): the static friction's
    /// voltage in the error's direction, none within the dead band, rising as a tanh of the
    /// excess beyond it (a dead-zone inverse of the friction on the position error).
    /// Real-time: yes.
    pub fn friction_v(&self, error_rad: f64) -> f64 {
        let excess = (error_rad.abs() - self.friction_dead_rad).max(0.0);
        if !(excess > 0.0) || !(self.friction_scale_rad > 0.0) {
            return 0.0;
        }
        self.friction_v * (excess / self.friction_scale_rad).tanh() * error_rad.signum()
    }
}

/// What the actuator did with a request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuation {
    /// The DAC code written: the applied voltage quantized.
    pub dac_code: i32,
    /// The voltage the DAC really outputs (after compensation, saturation, quantization).
    pub applied_v: f64,
    /// The friction compensation inside `applied_v` (V; 0 outside damping or in the dead band).
    pub compensation_v: f64,
    /// Whether the request was clipped at the voltage limit.
    pub saturated: bool,
}

impl Actuation {
    /// The input the estimator is fed: the applied voltage less the friction compensation.
    /// The compensation is there to cancel the joint's friction, and the linear model has
    /// neither; fed to the estimator it is a push the plant never shows, which the estimated
    /// joint speed follows, which keeps the compensation on: a limit cycle (docs/model.md,
    /// Section 9). Saturation and DAC rounding stay in: they are real.
    pub fn estimator_input_v(&self) -> f64 {
        estimator_input_v(self.applied_v, self.compensation_v)
    }
}

/// [`Actuation::estimator_input_v`] from an actuator's report of the two voltages.
pub fn estimator_input_v(applied_v: f64, compensation_v: f64) -> f64 {
    if compensation_v.is_finite() {
        applied_v - compensation_v
    } else {
        applied_v
    }
}

/// Saturation, friction compensation and DAC quantization: the actuator's law, used by
/// actuator-proc and by the offline experiment alike.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorLaw {
    /// Largest |voltage| the DAC is allowed to output (V, DAC side of the amplifier).
    pub limit_v: f64,
    /// The friction compensation's magnitude (V, DAC side): Section 3.3's constant motor voltage
    /// over the amplifier's gain.
    pub friction_compensation_v: f64,
    /// Estimated joint speeds below this (rad/s) get no compensation: no sign to push with.
    pub deadband_rad_s: f64,
    /// The conversion of volts to DAC codes.
    pub scaling: crate::rig_io::IoScaling,
}

impl ActuatorLaw {
    /// The law of `cfg`: its voltage limit, the friction compensation and its dead band, and the
    /// DAC's scaling of the deployment's I/O.
    pub fn new(cfg: &RigConfig) -> Self {
        ActuatorLaw {
            limit_v: cfg.voltage_limit_v(),
            friction_compensation_v: cfg.damping.friction_compensation_motor_v / cfg.amplifier.gain,
            deadband_rad_s: cfg.damping.friction_deadband_rad_s,
            scaling: crate::rig_io::IoScaling::from_config(cfg),
        }
    }

    /// Adds the friction compensation in damping mode (Section 3.3: a constant voltage in the
    /// direction of the estimated joint velocity), saturates at the limit and quantizes.
    /// A non-finite request gives 0 V. Real-time: yes.
    pub fn apply(&self, out: &ControlOutput) -> Actuation {
        let mut u = if out.u_request_v.is_finite() {
            out.u_request_v
        } else {
            0.0
        };
        let mut compensation_v = 0.0;
        if out.law == ControlLaw::Damping && out.estimated_speed_rad_s.abs() > self.deadband_rad_s {
            compensation_v = self.friction_compensation_v * out.estimated_speed_rad_s.signum();
            u += compensation_v;
        }
        let saturated = u.abs() > self.limit_v;
        let u = u.clamp(-self.limit_v, self.limit_v);
        let mut code = self.scaling.dac_code(u);
        // Rounding must never carry the output past the limit.
        while self.scaling.dac_volts(code).abs() > self.limit_v && code != 0 {
            code -= code.signum();
        }
        Actuation {
            dac_code: code,
            applied_v: self.scaling.dac_volts(code),
            compensation_v,
            saturated,
        }
    }
}
