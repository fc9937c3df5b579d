//! The physical model of the paper's rig (Section 3.2): an Euler–Bernoulli beam, clamped at the
//! wrist and free at the tip, on the rotating wrist joint driven by a geared DC motor.
//!
//! Assumed modes: v(x, t) = Σ φₖ(x/L) qₖ(t) with the clamped-free shapes
//! φₖ(ξ) = cosh βₖξ − cos βₖξ − σₖ (sinh βₖξ − sin βₖξ), cos β cosh β + 1 = 0, normalized so
//! that ∫₀¹ φₖφₗ dξ = δₖₗ and φₖ(1) = ±2. The paper's eq (24) prints a sin/sinh shape that does
//! not belong to this characteristic equation; Table 5 agrees with the clamped-free beam, so the
//! clamped-free shapes are used (docs/model.md). qₖ is then in metres; the tip deflection is
//! Σ φₖ(1) qₖ.
//!
//! Generalized coordinates [θ, q₁..qₙ], continuous state x = [θ, q, θ̇, q̇] (eq 27), input u =
//! the commanded (DAC) voltage, outputs y = [θ, τ_payload] (eq 28). This module owns only the
//! linear model; friction, saturation and sensors live in the truth plant.

use crate::config::{ConfigError, RigConfig};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// The first roots βₖ of cos β cosh β + 1 = 0 (clamped-free beam), by Newton's method from
/// the asymptotic guess (2k − 1)π/2.
pub fn clamped_free_roots(count: usize) -> Vec<f64> {
    (1..=count)
        .map(|k| {
            let mut b = (2.0 * k as f64 - 1.0) * std::f64::consts::FRAC_PI_2;
            if k == 1 {
                b = 1.875;
            }
            // f(β) = cos β + 1/cosh β (the equation divided by cosh β, well scaled for large β).
            for _ in 0..50 {
                let f = b.cos() + 1.0 / b.cosh();
                let df = -b.sin() - b.tanh() / b.cosh();
                let step = f / df;
                b -= step;
                if step.abs() < 1e-15 * b {
                    break;
                }
            }
            b
        })
        .collect()
}

/// The first `modes` clamped-free shapes at `xi` (0 at the root, 1 at the tip).
pub fn mode_shapes_at(modes: usize, xi: f64) -> Vec<f64> {
    clamped_free_roots(modes)
        .into_iter()
        .map(|beta| ModeShape::new(beta).phi(xi))
        .collect()
}

/// One clamped-free mode shape, evaluated without the cancellation of cosh − σ sinh.
#[derive(Debug, Clone, Copy)]
pub struct ModeShape {
    /// The dimensionless root βᵢ of the clamped-free characteristic equation cos β cosh β = −1
    /// (β₁ ≈ 1.875): the mode's wavenumber times the beam's length.
    pub beta: f64,
    sigma: f64,
    one_minus_sigma: f64,
}

impl ModeShape {
    /// The shape of root `beta`, with σ = (cosh β + cos β) / (sinh β + sin β) precomputed.
    pub fn new(beta: f64) -> Self {
        let den = beta.sinh() + beta.sin();
        ModeShape {
            beta,
            sigma: (beta.cosh() + beta.cos()) / den,
            one_minus_sigma: (beta.sin() - beta.cos() - (-beta).exp()) / den,
        }
    }

    /// φ(ξ) at ξ = x/L ∈ [0, 1].
    pub fn phi(&self, xi: f64) -> f64 {
        let y = self.beta * xi;
        // cosh y − σ sinh y = ((1 − σ) e^y + (1 + σ) e^{−y}) / 2
        0.5 * (self.one_minus_sigma * y.exp() + (1.0 + self.sigma) * (-y).exp()) - y.cos()
            + self.sigma * y.sin()
    }
}

/// The motor side of the wrist sensor, about the joint axis: what the hub's equation
/// J θ̈ + b θ̇ = G u + τ_wrist + d holds besides the wrist torque (no beam, no payload).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HubModel {
    /// The rotor through the gear and the force sensor's own inertia (kg·m²).
    pub inertia_kg_m2: f64,
    /// Back-EMF and viscous friction through the gear (N·m·s/rad).
    pub damping_nm_s_per_rad: f64,
    /// Joint torque per DAC volt at standstill (N·m/V).
    pub torque_per_volt: f64,
}

impl HubModel {
    /// The hub of a rig's motor, gear and joint.
    pub fn of(cfg: &RigConfig) -> Self {
        let mot = &cfg.motor;
        let eta = mot.gear_ratio;
        HubModel {
            inertia_kg_m2: eta * eta * mot.rotor_inertia_kg_m2 + cfg.hub.force_sensor_inertia_kg_m2,
            damping_nm_s_per_rad: eta
                * eta
                * (mot.torque_constant_nm_per_a * mot.back_emf_v_s_per_rad / mot.resistance_ohm
                    + mot.viscous_friction_nm_s_per_rad),
            torque_per_volt: eta * mot.torque_constant_nm_per_a * cfg.amplifier.gain
                / mot.resistance_ohm,
        }
    }
}

/// The rig's linear model in second-order form, M ẍ + D ẋ + K x = B u over [θ, q₁..qₙ].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PhysicalModel {
    /// Number of the beam's assumed modes n (the model has n + 1 degrees of freedom: the joint
    /// and the modes).
    pub modes: usize,
    /// Sum of the point masses at the free end (kg).
    pub tip_mass_kg: f64,
    /// Young's modulus chosen from the first clamped-free frequency (Pa).
    pub youngs_modulus_pa: f64,
    /// Clamped-free natural frequencies of the bare beam (Hz), lowest first (Table 5).
    pub clamped_frequencies_hz: Vec<f64>,
    /// Mass matrix, (n+1) × (n+1).
    pub mass: DMatrix<f64>,
    /// Damping matrix: back-EMF and viscous friction on θ, modal damping on q.
    pub damping: DMatrix<f64>,
    /// Stiffness matrix.
    pub stiffness: DMatrix<f64>,
    /// Generalized force per commanded volt, (n+1) × 1: η Kᵢ g_amp / R on θ (φ'(0) = 0 for a
    /// clamped root, so the beam rows are zero, unlike the paper's eq 27).
    pub input: DMatrix<f64>,
    /// Inertia beyond the force sensor about the joint axis (gripper, beam, tip mass).
    pub payload_inertia_kg_m2: f64,
    /// Coupling aₖ = ∫ ρA x φₖ dx + Σ mᵢ ξᵢ L φₖ(ξᵢ) over the point masses.
    pub coupling: DVector<f64>,
    /// φₖ(1): tip deflection per unit qₖ.
    pub tip_shape: DVector<f64>,
    /// ∫ ρA φₖ dx + Σ mᵢ φₖ(ξᵢ) (kg): the generalized gravity load on qₖ per unit g.
    pub gravity_modal: DVector<f64>,
    /// ∫ ρA x dx + Σ mᵢ ξᵢ L (kg·m): the joint's gravity moment per unit g.
    pub first_moment_kg_m: f64,
}

/// Continuous state space ẋ = A x + B u, y = C x + D u, and the evaluation-only tip output.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StateSpace {
    /// State matrix A over x = [θ, q₁..qₙ, θ̇, q̇₁..q̇ₙ] (SI: rad, modal coordinates, and their rates).
    pub a: DMatrix<f64>,
    /// Input matrix B: the motor voltage u (V) through the amplifier, motor and gear.
    pub b: DMatrix<f64>,
    /// Rows: joint angle θ (rad), wrist torque τ_payload (N·m).
    pub c: DMatrix<f64>,
    /// Feedthrough D: the wrist torque responds to u at once (the joint's acceleration).
    pub d: DMatrix<f64>,
    /// Tip deflection v(L) (m), for evaluation only: never fed back.
    pub c_tip: DMatrix<f64>,
}

/// Composite Simpson on [0, 1]: accurate to ~1e-12 for the mode products used here
/// (oscillation at most β₈ ≈ 25 rad over the interval, 4000 panels).
fn integrate(f: impl Fn(f64) -> f64) -> f64 {
    let n = 4000;
    let h = 1.0 / n as f64;
    let mut s = f(0.0) + f(1.0);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        s += w * f(i as f64 * h);
    }
    s * h / 3.0
}

/// A point mass on the beam: the tip accelerometer, or one of the weights of Table 6.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointMass {
    /// The point mass (kg).
    pub mass_kg: f64,
    /// Position along the beam as a fraction of its length, 0 (clamp) to 1 (free end).
    pub position: f64,
}

impl PhysicalModel {
    /// Builds the model with the configuration's design settings (`model.modes`,
    /// `model.tip_mass_kg`).
    pub fn from_config(cfg: &RigConfig) -> Result<Self, ConfigError> {
        Self::new(cfg, cfg.model.modes, cfg.model.tip_mass_kg)
    }

    /// Builds the model with `modes` beam modes (1..=8) and a mass at the free end (kg).
    pub fn new(cfg: &RigConfig, modes: usize, tip_mass_kg: f64) -> Result<Self, ConfigError> {
        crate::config::non_negative("tip_mass_kg", tip_mass_kg, "a finite mass ≥ 0 kg")?;
        Self::with_masses(
            cfg,
            modes,
            &[PointMass {
                mass_kg: tip_mass_kg,
                position: 1.0,
            }],
        )
    }

    /// The rig as the truth plant has it: `modes` beam modes, the accelerometer
    /// (`truth.accelerometer_mass_kg`) at the tip and `added_mass_kg` at
    /// `truth.added_mass_position`, where this rig's payloads are attached.
    pub fn with_payload(
        cfg: &RigConfig,
        modes: usize,
        added_mass_kg: f64,
    ) -> Result<Self, ConfigError> {
        let t = &cfg.truth;
        Self::with_masses(
            cfg,
            modes,
            &[
                PointMass {
                    mass_kg: t.accelerometer_mass_kg,
                    position: 1.0,
                },
                PointMass {
                    mass_kg: added_mass_kg,
                    position: t.added_mass_position,
                },
            ],
        )
    }

    /// Builds the model with `modes` beam modes (1..=8) and point masses along the beam.
    pub fn with_masses(
        cfg: &RigConfig,
        modes: usize,
        masses: &[PointMass],
    ) -> Result<Self, ConfigError> {
        cfg.validate()?;
        if !(1..=8).contains(&modes) {
            return Err(crate::config::invalid(
                "modes",
                modes as f64,
                "an integer from 1 to 8",
            ));
        }
        for pm in masses {
            crate::config::non_negative("mass_kg", pm.mass_kg, "a finite mass ≥ 0 kg")?;
            if !(pm.position >= 0.0 && pm.position <= 1.0) {
                return Err(crate::config::invalid(
                    "position",
                    pm.position,
                    "a fraction of the beam length in [0, 1]",
                ));
            }
        }
        let b = &cfg.beam;
        let area = b.width_m * b.thickness_m;
        let rho_a = b.density_kg_m3 * area; // kg/m
        let second_moment = b.width_m * b.thickness_m.powi(3) / 12.0;
        let l = b.length_m;
        let roots = clamped_free_roots(modes);
        // f₁ = β₁² / (2π L²) √(EI / ρA)  ⇒  E = (2π f₁ L² / β₁²)² ρA / I.
        let e = (2.0 * std::f64::consts::PI * b.first_mode_hz * l * l / (roots[0] * roots[0]))
            .powi(2)
            * rho_a
            / second_moment;
        let ei = e * second_moment;
        let omega: Vec<f64> = roots
            .iter()
            .map(|&beta| beta * beta / (l * l) * (ei / rho_a).sqrt())
            .collect();
        let shapes: Vec<ModeShape> = roots.iter().map(|&beta| ModeShape::new(beta)).collect();
        let n = modes + 1;
        let m_beam = rho_a * l;

        let mut beam_inertia = m_beam * l * l / 3.0;
        for pm in masses {
            beam_inertia += pm.mass_kg * (pm.position * l).powi(2);
        }
        let payload_inertia = cfg.hub.gripper_inertia_kg_m2 + beam_inertia;
        let hub = HubModel::of(cfg);
        let hub_inertia = hub.inertia_kg_m2;

        let tip_shape = DVector::from_iterator(modes, shapes.iter().map(|s| s.phi(1.0)));
        let coupling = DVector::from_iterator(
            modes,
            shapes.iter().map(|s| {
                let mut a = rho_a * l * l * integrate(|xi| xi * s.phi(xi));
                for pm in masses {
                    a += pm.mass_kg * pm.position * l * s.phi(pm.position);
                }
                a
            }),
        );
        let mut mass = DMatrix::zeros(n, n);
        mass[(0, 0)] = hub_inertia + payload_inertia;
        for k in 0..modes {
            mass[(0, k + 1)] = coupling[k];
            mass[(k + 1, 0)] = coupling[k];
            for j in 0..modes {
                let mut v = if j == k {
                    m_beam
                } else {
                    m_beam * integrate(|xi| shapes[k].phi(xi) * shapes[j].phi(xi))
                };
                for pm in masses {
                    v += pm.mass_kg * shapes[k].phi(pm.position) * shapes[j].phi(pm.position);
                }
                mass[(k + 1, j + 1)] = v;
            }
        }
        let mut damping = DMatrix::zeros(n, n);
        damping[(0, 0)] = hub.damping_nm_s_per_rad;
        let mut stiffness = DMatrix::zeros(n, n);
        for k in 0..modes {
            stiffness[(k + 1, k + 1)] = omega[k] * omega[k] * m_beam;
            // The damping belongs to the beam (material and clamp), so it is modal on the bare
            // beam, 2ζωₖ m_beam; masses carried by the beam add inertia but no damping, and so
            // lower the damping ratio of the loaded beam (docs/model.md).
            damping[(k + 1, k + 1)] = 2.0 * b.damping_ratio * omega[k] * m_beam;
        }
        let mut input = DMatrix::zeros(n, 1);
        input[(0, 0)] = hub.torque_per_volt;
        let tip_mass_kg = masses
            .iter()
            .filter(|pm| pm.position == 1.0)
            .map(|pm| pm.mass_kg)
            .sum();
        let gravity_modal = DVector::from_iterator(
            modes,
            shapes.iter().map(|s| {
                let mut g = m_beam * integrate(|xi| s.phi(xi));
                for pm in masses {
                    g += pm.mass_kg * s.phi(pm.position);
                }
                g
            }),
        );
        let mut first_moment = m_beam * l / 2.0;
        for pm in masses {
            first_moment += pm.mass_kg * pm.position * l;
        }
        Ok(PhysicalModel {
            modes,
            tip_mass_kg,
            youngs_modulus_pa: e,
            clamped_frequencies_hz: omega
                .iter()
                .map(|w| w / (2.0 * std::f64::consts::PI))
                .collect(),
            mass,
            damping,
            stiffness,
            input,
            payload_inertia_kg_m2: payload_inertia,
            coupling,
            tip_shape,
            gravity_modal,
            first_moment_kg_m: first_moment,
        })
    }

    /// Eq (27)–(28): the continuous state space over x = [θ, q, θ̇, q̇].
    pub fn state_space(&self) -> StateSpace {
        let n = self.modes + 1;
        let minv = self
            .mass
            .clone()
            .cholesky()
            .map(|c| c.inverse())
            .unwrap_or_else(|| {
                self.mass
                    .clone()
                    .try_inverse()
                    .unwrap_or_else(|| DMatrix::zeros(n, n))
            });
        let mut a = DMatrix::zeros(2 * n, 2 * n);
        a.view_mut((0, n), (n, n))
            .copy_from(&DMatrix::identity(n, n));
        let a21 = -(&minv * &self.stiffness);
        let a22 = -(&minv * &self.damping);
        a.view_mut((n, 0), (n, n)).copy_from(&a21);
        a.view_mut((n, n), (n, n)).copy_from(&a22);
        let b2 = &minv * &self.input;
        let mut b = DMatrix::zeros(2 * n, 1);
        b.view_mut((n, 0), (n, 1)).copy_from(&b2);
        // y₂ = −[I_payload, aᵀ] ẍ: the torque the sensor feels from what it carries (eq 28).
        let mut row = DMatrix::zeros(1, n);
        row[(0, 0)] = self.payload_inertia_kg_m2;
        for k in 0..self.modes {
            row[(0, k + 1)] = self.coupling[k];
        }
        let mut c = DMatrix::zeros(2, 2 * n);
        c[(0, 0)] = 1.0;
        c.view_mut((1, 0), (1, n)).copy_from(&(-(&row * &a21)));
        c.view_mut((1, n), (1, n)).copy_from(&(-(&row * &a22)));
        let mut d = DMatrix::zeros(2, 1);
        d[(1, 0)] = -(&row * &b2)[(0, 0)];
        let mut c_tip = DMatrix::zeros(1, 2 * n);
        for k in 0..self.modes {
            c_tip[(0, k + 1)] = self.tip_shape[k];
        }
        StateSpace { a, b, c, d, c_tip }
    }

    /// The beam's rows and columns of M, D and K: its modal coordinates q with the joint
    /// held (θ fixed), the beam on its clamp with the tip mass.
    pub fn joint_held(&self) -> JointHeld {
        let n = self.modes;
        JointHeld {
            mass: self.mass.view((1, 1), (n, n)).into_owned(),
            damping: self.damping.view((1, 1), (n, n)).into_owned(),
            stiffness: self.stiffness.view((1, 1), (n, n)).into_owned(),
        }
    }

    /// Natural frequencies of the coupled rig with the joint locked (θ = 0), Hz, lowest first:
    /// the beam on its clamp with the tip mass, what the free-decay test measures after a move.
    pub fn locked_joint_frequencies_hz(&self) -> Vec<f64> {
        let b = self.joint_held();
        generalized_frequencies_hz(&b.mass, &b.stiffness)
    }
}

/// The beam's block of a [`PhysicalModel`] with the joint held ([`PhysicalModel::joint_held`]).
#[derive(Debug, Clone, PartialEq)]
pub struct JointHeld {
    /// The mass matrix's beam block M_qq, n × n.
    pub mass: DMatrix<f64>,
    /// The damping matrix's beam block D_qq, n × n.
    pub damping: DMatrix<f64>,
    /// The stiffness matrix's beam block K_qq, n × n.
    pub stiffness: DMatrix<f64>,
}

/// √eig(M⁻¹K)/(2π) for symmetric positive definite M and symmetric K, via M = LLᵀ.
fn generalized_frequencies_hz(m: &DMatrix<f64>, k: &DMatrix<f64>) -> Vec<f64> {
    let Some(chol) = m.clone().cholesky() else {
        return Vec::new();
    };
    let l = chol.l();
    let Some(linv) = l.clone().try_inverse() else {
        return Vec::new();
    };
    let s = &linv * k * linv.transpose();
    let s = (&s + s.transpose()) * 0.5;
    let mut f: Vec<f64> = s
        .symmetric_eigenvalues()
        .iter()
        .map(|&w2| w2.max(0.0).sqrt() / (2.0 * std::f64::consts::PI))
        .collect();
    f.sort_by(|a, b| a.total_cmp(b));
    f
}
