//! The truth plant: the rig as the simulation believes it is, richer than any design model.
//!
//! Beam modes (≥ 3) with the tip accelerometer and the added weights as point masses; the
//! motor through its gear with back-EMF and the amplifier's voltage limit; static, Coulomb and
//! Stribeck friction at the joint, with sticking (LuGre) or without (a smoothed sign); optional
//! gravity; encoder and torque-sensor quantization,
//! noise and bias; a DAC whose value is held between writes. Integrated by RK4 with steps of at
//! most `truth.integration_step_s`. Used offline by `rig experiment` and in real time by
//! `rig-sim`: one implementation.
//!
//! Allocation-free after [`TruthPlant::new`]: every buffer is sized there.

use flexdamp_control::rig_io::{IoScaling, RawReading};
use flexdamp_model::config::{ConfigError, RigConfig};
use flexdamp_model::physical::PhysicalModel;
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// LuGre's parameters at the joint (Canudas de Wit et al. 1995), σ₂ being the viscous
/// friction already in the damping matrix.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LuGre {
    sigma0: f64,
    sigma1: f64,
    /// At and above this joint speed (rad/s) the bristles are at their steady deflection
    /// g(v)/σ₀ (they reach it within a fraction of a step there: σ₀|v|/g ≥ 1/h), so the force
    /// is the Stribeck curve itself; below it z is integrated. Keeps the stiff bristle
    /// equation out of the explicit integration at speed.
    v_switch: f64,
}

/// The simulated rig.
#[derive(Debug, Clone)]
pub struct TruthPlant {
    nq: usize,
    minv: DMatrix<f64>,
    stiffness: DVector<f64>,
    damping: DMatrix<f64>,
    /// Joint torque per motor volt (N·m/V).
    torque_per_motor_volt: f64,
    amplifier_gain: f64,
    motor_limit_v: f64,
    static_friction_nm: f64,
    coulomb_friction_nm: f64,
    stribeck_rad_s: f64,
    smoothing_rad_s: f64,
    /// LuGre's bristles, or None for the smoothed-sign model.
    lugre: Option<LuGre>,
    /// The bristles' mean deflection z (rad), and its RK4 stages' start and slopes.
    z: f64,
    z0: f64,
    kz: [f64; 4],
    gravity_m_s2: f64,
    start_angle_rad: f64,
    gravity_modal: DVector<f64>,
    first_moment: f64,
    payload_row: DVector<f64>,
    tip_shape: DVector<f64>,
    length_m: f64,
    /// The tip accelerometer's reading at the end of the last [`TruthPlant::advance`].
    tip_acc_m_s2: f64,
    max_step_s: f64,
    scaling: IoScaling,
    noise_std_nm: f64,
    bias_nm: f64,
    rng: ChaCha8Rng,
    dac_code: i32,
    // state and scratch
    pos: DVector<f64>,
    vel: DVector<f64>,
    force: DVector<f64>,
    acc: DVector<f64>,
    k: [DVector<f64>; 8],
    p0: DVector<f64>,
    v0: DVector<f64>,
    time_s: f64,
}

impl TruthPlant {
    /// A plant with `added_mass_kg` at `truth.added_mass_position` (besides the accelerometer)
    /// and the noise generator seeded with `seed`. Not real-time (allocates).
    pub fn new(cfg: &RigConfig, added_mass_kg: f64, seed: u64) -> Result<Self, ConfigError> {
        cfg.validate()?;
        flexdamp_model::config::non_negative(
            "added_mass_kg",
            added_mass_kg,
            "a finite mass ≥ 0 kg",
        )?;
        let t = &cfg.truth;
        let model = PhysicalModel::with_payload(cfg, t.modes, added_mass_kg)?;
        let nq = t.modes + 1;
        let minv = model.mass.clone().try_inverse().ok_or_else(|| {
            flexdamp_model::config::invalid(
                "added_mass_kg",
                added_mass_kg,
                "a mass matrix that can be inverted",
            )
        })?;
        let eta = cfg.motor.gear_ratio;
        let mut payload_row = DVector::zeros(nq);
        payload_row[0] = model.payload_inertia_kg_m2;
        for k in 0..t.modes {
            payload_row[k + 1] = model.coupling[k];
        }
        let zeros = || DVector::<f64>::zeros(nq);
        let coulomb_friction_nm = eta * t.coulomb_friction_nm;
        let lugre = match t.friction_model {
            flexdamp_model::config::FrictionModel::Tanh => None,
            flexdamp_model::config::FrictionModel::Lugre => {
                // The joint's own inertia with the beam's modes free: what the bristles hold.
                let per_inertia = minv[(0, 0)];
                let h = t.integration_step_s;
                let sigma0 = t.bristle_stiffness_nm_per_rad;
                let sigma1 = t.bristle_damping_nm_s_per_rad;
                // The presliding oscillation (√(σ₀/J)) and the bristles' damping (σ₁/J) must be
                // resolved by the explicit integration at its step.
                if (sigma0 * per_inertia).sqrt() * h > 1.0 {
                    return Err(flexdamp_model::config::invalid(
                        "truth.bristle_stiffness_nm_per_rad",
                        sigma0,
                        &format!(
                            "a stiffness whose presliding oscillation the integration step \
                             resolves: at most {:.3e} N·m/rad at truth.integration_step_s = {h} s",
                            1.0 / (per_inertia * h * h)
                        ),
                    ));
                }
                if sigma1 * per_inertia * h > 1.0 {
                    return Err(flexdamp_model::config::invalid(
                        "truth.bristle_damping_nm_s_per_rad",
                        sigma1,
                        &format!(
                            "a damping the integration step resolves: at most {:.3e} N·m·s/rad \
                             at truth.integration_step_s = {h} s",
                            1.0 / (per_inertia * h)
                        ),
                    ));
                }
                let floor = coulomb_friction_nm.max(1e-9);
                Some(LuGre {
                    sigma0,
                    sigma1,
                    v_switch: floor / (sigma0 * h),
                })
            }
        };
        Ok(TruthPlant {
            nq,
            stiffness: DVector::from_iterator(nq, (0..nq).map(|i| model.stiffness[(i, i)])),
            damping: model.damping.clone(),
            torque_per_motor_volt: model.input[(0, 0)] / cfg.amplifier.gain,
            amplifier_gain: cfg.amplifier.gain,
            motor_limit_v: cfg.motor.rated_voltage_v,
            static_friction_nm: eta * cfg.motor.static_friction_nm,
            coulomb_friction_nm,
            stribeck_rad_s: t.stribeck_velocity_rad_s,
            smoothing_rad_s: t.friction_smoothing_rad_s,
            lugre,
            z: 0.0,
            z0: 0.0,
            kz: [0.0; 4],
            gravity_m_s2: if t.gravity { 9.80665 } else { 0.0 },
            start_angle_rad: t.start_angle_deg.to_radians(),
            gravity_modal: model.gravity_modal.clone(),
            first_moment: model.first_moment_kg_m,
            payload_row,
            tip_shape: model.tip_shape.clone(),
            length_m: cfg.beam.length_m,
            tip_acc_m_s2: 0.0,
            max_step_s: t.integration_step_s,
            scaling: IoScaling::from_config(cfg),
            noise_std_nm: cfg.torque_sensor.noise_std_nm,
            bias_nm: cfg.torque_sensor.bias_nm,
            rng: ChaCha8Rng::seed_from_u64(seed),
            dac_code: 0,
            minv,
            pos: zeros(),
            vel: zeros(),
            force: zeros(),
            acc: zeros(),
            k: std::array::from_fn(|_| zeros()),
            p0: zeros(),
            v0: zeros(),
            time_s: 0.0,
        })
    }

    /// The amplifier's output for the DAC value held now (V at the motor).
    pub fn motor_voltage_v(&self) -> f64 {
        (self.amplifier_gain * self.scaling.dac_volts(self.dac_code))
            .clamp(-self.motor_limit_v, self.motor_limit_v)
    }

    /// The DAC voltage held now.
    pub fn dac_voltage_v(&self) -> f64 {
        self.scaling.dac_volts(self.dac_code)
    }

    /// The Stribeck curve g(v): from the static level at rest to the Coulomb level above
    /// the Stribeck speed (N·m at the joint).
    fn stribeck(&self, speed: f64) -> f64 {
        let s = speed / self.stribeck_rad_s;
        self.coulomb_friction_nm
            + (self.static_friction_nm - self.coulomb_friction_nm) * (-s * s).exp()
    }

    /// Friction torque at the joint for a joint speed and a bristle deflection `z`, and ż.
    /// LuGre: F = σ₀z + σ₁ż with ż = v − σ₀|v|z/g(v), the steady F = g(v)·sgn(v) at and above
    /// its switch speed. The smoothed-sign model: g(v)·tanh(v/width), ż = 0.
    fn friction(&self, speed: f64, z: f64) -> (f64, f64) {
        let g = self.stribeck(speed);
        match self.lugre {
            None => (g * (speed / self.smoothing_rad_s).tanh(), 0.0),
            Some(l) if speed.abs() >= l.v_switch => (g * speed.signum(), 0.0),
            Some(l) => {
                let zd = speed - l.sigma0 * speed.abs() * z / g.max(1e-12);
                (l.sigma0 * z + l.sigma1 * zd, zd)
            }
        }
    }

    /// Accelerations for a state into `self.acc`; returns ż. Real-time: yes.
    fn accelerations(&mut self, pos: &DVector<f64>, vel: &DVector<f64>, z: f64) -> f64 {
        let n = self.nq;
        let theta_dot = vel[0];
        let gravity = self.gravity_m_s2 * (pos[0] + self.start_angle_rad).cos();
        let (friction, zd) = self.friction(theta_dot, z);
        self.force[0] = self.torque_per_motor_volt * self.motor_voltage_v()
            - friction
            - gravity * self.first_moment;
        for i in 1..n {
            self.force[i] = -self.stiffness[i] * pos[i] - gravity * self.gravity_modal[i - 1];
        }
        // −D v (D holds the back-EMF on θ and the beam's modal damping).
        self.force.gemv(-1.0, &self.damping, vel, 1.0);
        self.acc.gemv(1.0, &self.minv, &self.force, 0.0);
        zd
    }

    /// Advances the plant by `dt_s` with the DAC held, in RK4 steps of at most
    /// `truth.integration_step_s`. Real-time: yes.
    pub fn advance(&mut self, dt_s: f64) {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return;
        }
        let steps = (dt_s / self.max_step_s).ceil().max(1.0) as usize;
        let h = dt_s / steps as f64;
        for _ in 0..steps {
            self.rk4(h);
        }
        self.time_s += dt_s;
        self.tip_acc_m_s2 = self.tip_acceleration_now();
    }

    /// The accelerometer's reading for the state and DAC value of now: the tip's transverse
    /// acceleration L·θ̈ + v̈(L) (m/s²), the joint's rotation and the beam's bending together,
    /// as the paper's tip accelerometer (ideal: no noise, no bandwidth limit; gravity and the
    /// centripetal term, along the beam, are not in its axis). Real-time: yes.
    fn tip_acceleration_now(&mut self) -> f64 {
        let (p, v) = (std::mem::take(&mut self.pos), std::mem::take(&mut self.vel));
        self.accelerations(&p, &v, self.z);
        self.pos = p;
        self.vel = v;
        self.length_m * self.acc[0] + self.tip_shape.dot(&self.acc.rows(1, self.nq - 1))
    }

    /// The tip accelerometer's reading at the end of the last [`TruthPlant::advance`]
    /// (m/s²): what the paper's Figures 8–15 plot.
    pub fn tip_acceleration_m_s2(&self) -> f64 {
        self.tip_acc_m_s2
    }

    fn rk4(&mut self, h: f64) {
        self.p0.copy_from(&self.pos);
        self.v0.copy_from(&self.vel);
        self.z0 = self.z;
        // Stage i: k[2i] = dp, k[2i+1] = dv, evaluated at (p0 + c·h·dp_prev, v0 + c·h·dv_prev).
        let mut p = std::mem::take(&mut self.pos);
        let mut v = std::mem::take(&mut self.vel);
        let mut z = self.z0;
        for stage in 0..4 {
            if stage > 0 {
                let c = if stage == 3 { h } else { 0.5 * h };
                p.copy_from(&self.p0);
                p.axpy(c, &self.k[2 * stage - 2], 1.0);
                v.copy_from(&self.v0);
                v.axpy(c, &self.k[2 * stage - 1], 1.0);
                z = self.z0 + c * self.kz[stage - 1];
            }
            self.kz[stage] = self.accelerations(&p, &v, z);
            self.k[2 * stage].copy_from(&v);
            let acc = std::mem::take(&mut self.acc);
            self.k[2 * stage + 1].copy_from(&acc);
            self.acc = acc;
        }
        p.copy_from(&self.p0);
        v.copy_from(&self.v0);
        z = self.z0;
        for (stage, w) in [1.0, 2.0, 2.0, 1.0].into_iter().enumerate() {
            p.axpy(h * w / 6.0, &self.k[2 * stage], 1.0);
            v.axpy(h * w / 6.0, &self.k[2 * stage + 1], 1.0);
            z += h * w / 6.0 * self.kz[stage];
        }
        // At speed the bristles sit at their steady deflection (see `LuGre::v_switch`).
        if let Some(l) = self.lugre {
            if v[0].abs() >= l.v_switch {
                z = v[0].signum() * self.stribeck(v[0]) / l.sigma0;
            }
        }
        self.z = z;
        self.pos = p;
        self.vel = v;
    }

    /// The bristles' deflection z (rad; 0 in the smoothed-sign model).
    pub fn bristle_deflection_rad(&self) -> f64 {
        self.z
    }

    /// Strikes the beam at its tip with an impulse (N·s): the generalized momenta jump by
    /// [L, φ(1)]·J. Real-time: yes.
    pub fn strike(&mut self, impulse_n_s: f64, length_m: f64) {
        self.force[0] = length_m * impulse_n_s;
        for i in 1..self.nq {
            self.force[i] = self.tip_shape[i - 1] * impulse_n_s;
        }
        self.vel.gemv(1.0, &self.minv, &self.force, 1.0);
    }

    /// Continues from another plant's state (joint, modes, DAC, time): how rig-sim changes the
    /// payload while it runs. Not real-time.
    pub fn take_state_from(&mut self, other: &TruthPlant) {
        if other.nq == self.nq {
            self.pos.copy_from(&other.pos);
            self.vel.copy_from(&other.vel);
        }
        self.dac_code = other.dac_code;
        self.time_s = other.time_s;
        self.z = other.z;
    }

    /// Simulated time since creation (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// True joint angle (rad).
    pub fn joint_angle_rad(&self) -> f64 {
        self.pos[0]
    }

    /// True joint speed (rad/s).
    pub fn joint_speed_rad_s(&self) -> f64 {
        self.vel[0]
    }

    /// True elastic tip deflection v(L) (m), relative to the rigid beam.
    pub fn tip_deflection_m(&self) -> f64 {
        self.tip_shape.dot(&self.pos.rows(1, self.nq - 1))
    }

    /// True wrist torque −(I_p θ̈ + aᵀq̈) (N·m), without sensor effects. Real-time: yes.
    pub fn wrist_torque_nm(&mut self) -> f64 {
        let (p, v) = (std::mem::take(&mut self.pos), std::mem::take(&mut self.vel));
        self.accelerations(&p, &v, self.z);
        self.pos = p;
        self.vel = v;
        -self.payload_row.dot(&self.acc)
    }
}

impl TruthPlant {
    /// The sensors converted now, as the DAQ's registers hold them: the encoder's counts and
    /// the wrist torque with the sensor's bias, noise and quantization. Draws one noise sample,
    /// so the number of conversions is part of a seeded run. Real-time: yes.
    pub fn read_sensors(&mut self) -> RawReading {
        let counts = (self.pos[0] / self.scaling.rad_per_count).floor();
        let noise: f64 = StandardNormal.sample(&mut self.rng);
        let tau = self.wrist_torque_nm() + self.bias_nm + self.noise_std_nm * noise;
        let max = self.scaling.torque_max_counts as f64;
        let tc = (tau / self.scaling.nm_per_count).round().clamp(-max, max);
        RawReading {
            encoder_counts: counts.clamp(i64::MIN as f64, i64::MAX as f64) as i64,
            torque_counts: tc as i32,
        }
    }

    /// The DAC register, held until the next write. Real-time: yes.
    pub fn write_dac(&mut self, code: i32) {
        self.dac_code = code.clamp(self.scaling.dac_min_code, self.scaling.dac_max_code);
    }
}
