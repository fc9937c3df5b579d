//! The joint's friction taken out by a disturbance observer on the hub (issue 28).
//!
//! The wrist sensor sits between the hub and the beam, so the hub's own equation holds no
//! beam and no payload:
//!
//! ```text
//! J_hub θ̈ + b θ̇ = G u + τ + d
//! ```
//!
//! with J_hub the motor side's inertia (rotor through the gear, the sensor's own), b the
//! back-EMF (and viscous) damping, G the joint torque per DAC volt, τ the measured wrist
//! torque and d everything else on the hub: the friction, a torque bias, what the model gets
//! wrong. With the encoder's angle, the voltage the DAC held and τ, d is measured each sample
//! (Ohnishi's disturbance observer, the payload-free form the wrist sensor allows) and
//! low-passed; `−d̂/G` added to the command makes the hub the linear joint every design is
//! made for, whatever the friction's level, its Stribeck curve or a bias. While the joint
//! sticks (the encoder still), d̂ follows the voltage the friction holds, so the compensation
//! integrates the controller's request until the joint breaks away: integral action, which
//! is what takes the joint onto its setpoint against the last of the static friction. The
//! integration is dead-zone aware: within `hold_band_rad` of the setpoint, with the joint
//! still, d̂ is held, so nothing hunts at rest and the voltage does not chatter.
//!
//! Discrete form, on the mean over the last two periods, exact for a hub whose acceleration is
//! constant over each period (the DAC holds u): θₖ − 2θₖ₋₁ + θₖ₋₂ = T²(aₖ₋₁ + aₖ₋₂)/2, so
//!
//! ```text
//! d̄ = J (θₖ − 2θₖ₋₁ + θₖ₋₂)/T² + b (θₖ − θₖ₋₂)/(2T) − G (uₖ₋₁ + uₖ₋₂)/2 − (τₖ + τₖ₋₁)/2
//! ```
//!
//! then a first-order low-pass at `bandwidth_hz`. Each period's wrist torque is the one
//! sampled at its end, before the next voltage is written: the torque holds the payload's
//! share of the joint's acceleration, which jumps with the voltage, so a torque from the
//! other period would put part of the command itself into d̂ (measured: a 4 Hz limit cycle of
//! ±19 mm with τₖ₋₁ alone against the two periods' accelerations). Allocation-free.

/// The observer's settings, in SI units at the joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionObserverConfig {
    /// The motor side's inertia about the joint (kg·m²).
    pub hub_inertia_kg_m2: f64,
    /// The hub's linear damping (back-EMF, viscous) (N·m·s/rad).
    pub damping_nm_s_per_rad: f64,
    /// Joint torque per DAC volt at standstill (N·m/V).
    pub torque_per_volt: f64,
    /// The sampling period (s).
    pub period_s: f64,
    /// The low-pass's corner (Hz).
    pub bandwidth_hz: f64,
    /// The largest |d̂| it compensates (N·m at the joint).
    pub limit_nm: f64,
    /// Within this distance of the setpoint (rad), with the encoder still, d̂ is held.
    pub hold_band_rad: f64,
    /// The encoder counts as still when it moved no more than this over the last two
    /// periods (rad): a count or two of quantization.
    pub still_rad: f64,
}

/// The hub's disturbance observer. Real-time after [`FrictionObserver::new`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionObserver {
    cfg: FrictionObserverConfig,
    alpha: f64,
    /// The last three angles (θₖ₋₂, θₖ₋₁, θₖ) and the torque at tₖ₋₁, tₖ.
    theta: [f64; 3],
    tau: [f64; 2],
    /// The voltages the DAC held over the last two periods (uₖ₋₂, uₖ₋₁).
    volts: [f64; 2],
    /// Samples seen since the last reset (the difference needs three).
    seen: u32,
    d_hat: f64,
    /// The voltage written after the newest sample (it holds over the next period).
    pending_v: f64,
}

impl FrictionObserver {
    /// Not real-time.
    pub fn new(cfg: FrictionObserverConfig) -> Self {
        let wc = 2.0 * std::f64::consts::PI * cfg.bandwidth_hz;
        FrictionObserver {
            alpha: 1.0 - (-wc * cfg.period_s).exp(),
            cfg,
            theta: [0.0; 3],
            tau: [0.0; 2],
            volts: [0.0; 2],
            seen: 0,
            d_hat: 0.0,
            pending_v: 0.0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &FrictionObserverConfig {
        &self.cfg
    }

    /// Forgets the history and the estimate (a gap in the samples, a reset rig).
    /// Real-time: yes.
    pub fn reset(&mut self) {
        self.seen = 0;
        self.d_hat = 0.0;
    }

    /// The voltage the DAC was just given: it holds until the next sample. Real-time: yes.
    pub fn wrote(&mut self, applied_v: f64) {
        if applied_v.is_finite() {
            self.pending_v = applied_v;
        }
    }

    /// A new sample: the joint angle (rad), the wrist torque (N·m, tared) and the joint's
    /// distance from its setpoint (rad; NaN: none, never held). Real-time: yes.
    pub fn on_sample(&mut self, angle_rad: f64, torque_nm: f64, error_rad: f64) {
        if !(angle_rad.is_finite() && torque_nm.is_finite()) {
            self.reset();
            return;
        }
        self.theta = [self.theta[1], self.theta[2], angle_rad];
        self.tau = [self.tau[1], torque_nm];
        // The voltage that held over the period that just ended.
        self.volts = [self.volts[1], self.pending_v];
        self.seen = self.seen.saturating_add(1);
        if self.seen < 3 {
            return;
        }
        let c = &self.cfg;
        let t = c.period_s;
        let [t2, t1, t0] = self.theta;
        let still = (t0 - t1).abs() <= c.still_rad && (t1 - t2).abs() <= c.still_rad;
        if still && error_rad.abs() <= c.hold_band_rad {
            return;
        }
        let d = c.hub_inertia_kg_m2 * (t0 - 2.0 * t1 + t2) / (t * t)
            + c.damping_nm_s_per_rad * (t0 - t2) / (2.0 * t)
            - c.torque_per_volt * 0.5 * (self.volts[0] + self.volts[1])
            - 0.5 * (self.tau[0] + self.tau[1]);
        self.d_hat += self.alpha * (d - self.d_hat);
        self.d_hat = self.d_hat.clamp(-c.limit_nm, c.limit_nm);
    }

    /// The estimated disturbance torque on the hub (N·m).
    pub fn disturbance_nm(&self) -> f64 {
        self.d_hat
    }

    /// The voltage that cancels it (V at the DAC). Real-time: yes.
    pub fn compensation_v(&self) -> f64 {
        -self.d_hat / self.cfg.torque_per_volt
    }
}
