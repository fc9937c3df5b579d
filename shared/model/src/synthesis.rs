//! The paper's two damping designs on the rig model: LQR + Kalman (Section 4.2) and H2
//! (Section 4.3), both with the paper's current estimator, both evaluated the same way.
//!
//! Design-time code (allocates); the real-time controller only consumes a [`ControllerDesign`].

use crate::config::RigConfig;
use crate::physical::{PhysicalModel, StateSpace};
use flexdamp_design::{
    c2d_zoh, dlqry, eigenvalues, h2syn, kalman_current, DesignError, GeneralizedPlant,
};
use nalgebra::{Complex, DMatrix};
use serde::{Deserialize, Serialize};

/// The design model sampled with a zero-order hold: x[n+1] = A_d x[n] + B_d u[n], and the
/// measurement y[n+1] = C x[n+1] + D u[n], taken at t[n+1] just before u[n+1] is written, while
/// u[n] still acts (this is what makes the −D u[n] of eq 6 exact).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiscreteModel {
    /// Sample period T (s): 1 / the loop's rate.
    pub ts_s: f64,
    /// A_d = e^{A T}, over the continuous model's state.
    pub ad: DMatrix<f64>,
    /// B_d = ∫₀ᵀ e^{A s} ds · B: the held voltage's effect over one period.
    pub bd: DMatrix<f64>,
    /// Rows: joint angle θ (rad), wrist torque τ (N·m), as in the continuous model.
    pub c: DMatrix<f64>,
    /// The measurement's direct dependence on u (the wrist torque's, through the joint's
    /// acceleration).
    pub d: DMatrix<f64>,
    /// Tip deflection v(L) (m), for evaluation only: never fed back.
    pub c_tip: DMatrix<f64>,
}

impl DiscreteModel {
    /// The zero-order-hold discretization of `ss` at period `ts_s` (s); C, D and the tip row
    /// are kept as they are.
    pub fn from_continuous(ss: &StateSpace, ts_s: f64) -> Result<Self, DesignError> {
        let (ad, bd) = c2d_zoh(&ss.a, &ss.b, ts_s)?;
        Ok(DiscreteModel {
            ts_s,
            ad,
            bd,
            c: ss.c.clone(),
            d: ss.d.clone(),
            c_tip: ss.c_tip.clone(),
        })
    }
}

/// Which synthesis produced a design.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DesignKind {
    /// LQR state feedback with the current Kalman estimator (the paper's Section 4.2).
    Lqr,
    /// H2 synthesis on the weighted generalized plant (Section 4.3).
    H2,
    /// Discrete H∞ synthesis with the payload as an uncertainty (`hinf-robust`).
    Hinf,
}

/// A damping controller ready to run: the model it was designed on and its gains.
/// Runs as x̂[n+1] = A x̂ + B u + L (y[n+1] − C (A x̂ + B u) − D u), u = −K x̂ (eq 5–6);
/// an H∞ design adds the worst-case disturbance terms of [`WorstCase`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerDesign {
    /// The preset's or the file's name ("lqr-paper", "h2-tuned", …).
    pub name: String,
    /// Which synthesis produced it.
    pub kind: DesignKind,
    /// The discrete model it was designed on and whose states its estimator tracks.
    pub model: DiscreteModel,
    /// State feedback, 1 × 2(n+1).
    pub k: DMatrix<f64>,
    /// Current-estimator gain, 2(n+1) × 2.
    pub l: DMatrix<f64>,
    /// The H∞ central controller's estimate of the worst-case disturbance (None for LQR and
    /// H2 designs, whose observer assumes none).
    pub worst_case: Option<WorstCase>,
}

/// The terms by which the H∞ central controller differs from the paper's observer
/// (`flexdamp_design::HinfObserver`): with x̄ the prediction and ν₀ = y − C x̄ − D u⁻,
///
/// ```text
/// x̄ = A x̂⁻ + B u⁻ + d̂⁻,  ν = ν₀ − E x̄,  x̂ = x̄ + L ν,  d̂ = W x̂ + V ν,  u = −K x̂ + K_ν ν
/// ```
///
/// d̂ is B₁ times the disturbance the game expects next; E x̄ its share in the measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorstCase {
    /// 1 × 2.
    pub k_nu: DMatrix<f64>,
    /// n × n.
    pub w: DMatrix<f64>,
    /// n × 2.
    pub v: DMatrix<f64>,
    /// 2 × n.
    pub e: DMatrix<f64>,
}

impl WorstCase {
    /// All-zero terms of a design's size: the paper's observer.
    pub fn none(n: usize) -> Self {
        WorstCase {
            k_nu: DMatrix::zeros(1, 2),
            w: DMatrix::zeros(n, n),
            v: DMatrix::zeros(n, 2),
            e: DMatrix::zeros(2, n),
        }
    }
}

/// How a design performs on its own model.
#[derive(Debug, Clone, Serialize)]
pub struct DesignReport {
    /// Eigenvalues of the closed loop (plant and estimator), as (re, im).
    pub closed_loop_poles: Vec<(f64, f64)>,
    /// Largest |eigenvalue| of the closed loop: below 1 for a stable loop.
    pub closed_loop_spectral_radius: f64,
    /// ‖T_zw‖₂ of the closed loop on the H2 generalized plant built from the configured
    /// weights, so LQR and H2 designs are compared on one criterion.
    pub h2_norm: f64,
    /// Eigenvalues of the estimator error dynamics A − L C A.
    pub estimator_poles: Vec<(f64, f64)>,
}

fn pairs(v: &[Complex<f64>]) -> Vec<(f64, f64)> {
    let mut p: Vec<(f64, f64)> = v.iter().map(|c| (c.re, c.im)).collect();
    p.sort_by(|a, b| {
        (b.0 * b.0 + b.1 * b.1)
            .total_cmp(&(a.0 * a.0 + a.1 * a.1))
            .then(a.1.total_cmp(&b.1))
    });
    p
}

/// The paper's LQR/Kalman design (Section 4.2): K = dlqry(A, B, C, D, Q, R) on y = [θ, τ]
/// (eq 8), L the current Kalman gain with W = diag(process_noise) and V =
/// diag(measurement_noise), plus `input_disturbance`·B_d B_dᵀ in W. For more than one mode, the
/// higher modes take q₁'s and q̇₁'s process noise.
pub fn lqr_design(cfg: &RigConfig, dm: &DiscreteModel) -> Result<ControllerDesign, DesignError> {
    let nx = dm.ad.nrows();
    let nq = nx / 2;
    let w = &cfg.lqr;
    let q = DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&w.q_output));
    let r = DMatrix::from_element(1, 1, w.r);
    let d = if w.cost_feedthrough {
        dm.d.clone()
    } else {
        DMatrix::zeros(dm.d.nrows(), dm.d.ncols())
    };
    let k = dlqry(&dm.ad, &dm.bd, &dm.c, &d, &q, &r)?;
    let mut wd = DMatrix::zeros(nx, nx);
    for i in 0..nq {
        wd[(i, i)] = if i == 0 {
            w.process_noise[0]
        } else {
            w.process_noise[1]
        };
        wd[(nq + i, nq + i)] = if i == 0 {
            w.process_noise[2]
        } else {
            w.process_noise[3]
        };
    }
    if w.input_disturbance > 0.0 {
        wd += &dm.bd * dm.bd.transpose() * w.input_disturbance;
    }
    let v = DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&w.measurement_noise));
    let l = kalman_current(&dm.ad, &dm.c, &wd, &v)?;
    Ok(ControllerDesign {
        name: "lqr".into(),
        kind: DesignKind::Lqr,
        model: dm.clone(),
        k,
        l,
        worst_case: None,
    })
}

/// The continuous generalized plant of the paper's H2 design, from its seven weights.
///
/// w = [w_m, w_b,1..w_b,n, v_e, v_f]: w_m enters with the input (B₁ column W_m·B), w_b,k is a
/// force on beam mode k (W_b·M⁻¹eₖ in the acceleration rows), v_e and v_f are encoder and
/// torque-sensor noise. z = [W_ze θ, W_zf τ, W_u u]: C₁ = [W_ze C_θ; W_zf C_τ; 0],
/// D₁₂ = [0; W_zf D_τ; W_u]. y = C x + D u + D₂₁ w. The wrist torque is −[I_p, aᵀ] ẍ, and ẍ
/// answers w_m and w_b at once, as it answers u through D: so D₂₁'s torque row (and D₁₁'s,
/// times W_zf) carries −[I_p, aᵀ] B₁,acc for those columns, besides W_e and W_f on the noises.
pub fn h2_plant(cfg: &RigConfig, model: &PhysicalModel, ss: &StateSpace) -> GeneralizedPlant {
    let h = &cfg.h2;
    let nx = ss.a.nrows();
    let nq = nx / 2;
    let modes = nq - 1;
    let nw = 1 + modes + 2;
    let minv = model
        .mass
        .clone()
        .try_inverse()
        .unwrap_or_else(|| DMatrix::zeros(nq, nq));
    let mut b1 = DMatrix::zeros(nx, nw);
    for i in 0..nx {
        b1[(i, 0)] = h.wm * ss.b[(i, 0)];
    }
    for k in 0..modes {
        for i in 0..nq {
            b1[(nq + i, 1 + k)] = h.wb * minv[(i, k + 1)];
        }
    }
    // Instantaneous torque per unit of each disturbance: −[I_p, aᵀ] (acceleration rows of B₁).
    let mut torque_row = DMatrix::zeros(1, nq);
    torque_row[(0, 0)] = model.payload_inertia_kg_m2;
    for k in 0..modes {
        torque_row[(0, k + 1)] = model.coupling[k];
    }
    let direct = -(&torque_row * b1.view((nq, 0), (nq, nw)));
    let mut d21 = DMatrix::zeros(2, nw);
    let mut d11 = DMatrix::zeros(3, nw);
    let ft = if h.torque_feedthrough { 1.0 } else { 0.0 };
    for j in 0..(1 + modes) {
        d21[(1, j)] = ft * direct[(0, j)];
        d11[(1, j)] = h.wzf * direct[(0, j)];
    }
    d21[(0, nw - 2)] = h.we;
    d21[(1, nw - 1)] = h.wf;
    let mut c1 = DMatrix::zeros(3, nx);
    let mut d12 = DMatrix::zeros(3, 1);
    for j in 0..nx {
        c1[(0, j)] = h.wze * ss.c[(0, j)];
        c1[(1, j)] = h.wzf * ss.c[(1, j)];
    }
    d12[(1, 0)] = h.wzf * ss.d[(1, 0)];
    d12[(2, 0)] = h.wu;
    GeneralizedPlant {
        a: ss.a.clone(),
        b1,
        b2: ss.b.clone(),
        c1,
        d11,
        d12,
        c2: ss.c.clone(),
        d21,
        d22: ss.d.clone(),
    }
}

/// The paper's H2 design (Section 2.3.2): [`h2syn`] on the ZOH-sampled [`h2_plant`].
pub fn h2_design(
    cfg: &RigConfig,
    model: &PhysicalModel,
    ss: &StateSpace,
    dm: &DiscreteModel,
) -> Result<ControllerDesign, DesignError> {
    let plant = h2_plant(cfg, model, ss).c2d_zoh(dm.ts_s)?;
    let d = h2syn(&plant)?;
    Ok(ControllerDesign {
        name: "h2".into(),
        kind: DesignKind::H2,
        model: dm.clone(),
        k: d.k,
        l: d.l,
        worst_case: None,
    })
}

/// Why a design file cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DesignFileError {
    // `cause`, not `source`: the message already says it, and an error chain would say it
    // twice.
    /// The file could not be read.
    #[error("reading design file {path}: {cause}")]
    Read {
        /// The design file.
        path: String,
        /// The operating system's error.
        cause: std::io::Error,
    },
    /// The file's content is not a design.
    #[error("{path} is not a design file (written by `rig design --out FILE`): {detail}")]
    Format {
        /// The design file.
        path: String,
        /// What the decoder found wrong.
        detail: String,
    },
    /// The file could not be written.
    #[error("writing design file {path}: {cause}")]
    Write {
        /// The design file.
        path: String,
        /// The operating system's error.
        cause: std::io::Error,
    },
    /// The design could not be serialized.
    #[error("encoding design {name}: {detail}")]
    Encode {
        /// The design's name.
        name: String,
        /// What the encoder refused.
        detail: String,
    },
}

impl ControllerDesign {
    /// Reads a design file written by `rig design --out FILE`. Not real-time.
    pub fn load(path: &std::path::Path) -> Result<Self, DesignFileError> {
        let bytes = std::fs::read(path).map_err(|cause| DesignFileError::Read {
            path: path.display().to_string(),
            cause,
        })?;
        bincode::deserialize(&bytes).map_err(|e| DesignFileError::Format {
            path: path.display().to_string(),
            detail: e.to_string(),
        })
    }

    /// Writes the design file [`ControllerDesign::load`] reads (bincode): the one writer, for
    /// `rig design --out`, the adaptive rig's scheduled designs and the fault campaign's.
    /// Not real-time.
    pub fn save(&self, path: &std::path::Path) -> Result<(), DesignFileError> {
        let bytes = bincode::serialize(self).map_err(|e| DesignFileError::Encode {
            name: self.name.clone(),
            detail: e.to_string(),
        })?;
        std::fs::write(path, bytes).map_err(|cause| DesignFileError::Write {
            path: path.display().to_string(),
            cause,
        })
    }

    /// The spectral radius of this controller — its estimator running on its own model —
    /// closed around another plant, `rig`: does a design made for one beam stabilize
    /// another? The rig x⁺ = A x + B u is measured as y⁺ = C x⁺ + D u, and the controller
    /// runs its own model (Aₖ, Bₖ, Cₖ, Dₖ) as [`crate::synthesis::WorstCase`] writes it; the
    /// loop's state is (x, x̂, d̂, u). With the paper's observer and agreeing models the
    /// eigenvalues are those of A − B K and A − L C A (the separation principle) and zeros.
    pub fn spectral_radius_on(&self, rig: &DiscreteModel) -> Result<f64, DesignError> {
        let m = &self.model;
        if rig.ad.shape() != m.ad.shape()
            || rig.bd.shape() != m.bd.shape()
            || rig.c.shape() != m.c.shape()
            || rig.d.shape() != m.d.shape()
        {
            return Err(DesignError::DimensionMismatch {
                name: "the rig's model",
                expected: m.ad.shape(),
                found: rig.ad.shape(),
            });
        }
        let n = m.ad.nrows();
        let zero_w = DMatrix::zeros(n, 0);
        let [a, ..] = self.loop_on(
            &rig.ad,
            &zero_w,
            &rig.bd,
            &rig.c,
            &DMatrix::zeros(2, 0),
            &rig.d,
        )?;
        flexdamp_design::spectral_radius(&a)
    }

    /// The loop of this controller with the plant x⁺ = A x + B₁ w + B₂ u,
    /// y⁺ = C₂ x⁺ + D₂₁ w + D₂₂ u (the paper's timing: the sample at n+1 sees w[n] and u[n]),
    /// in the state (x, x̂, d̂, u): the state matrix and the input matrix from w. One
    /// implementation for the model check of a swap and for the design report.
    fn loop_on(
        &self,
        a: &DMatrix<f64>,
        b1: &DMatrix<f64>,
        b2: &DMatrix<f64>,
        c2: &DMatrix<f64>,
        d21: &DMatrix<f64>,
        d22: &DMatrix<f64>,
    ) -> Result<[DMatrix<f64>; 2], DesignError> {
        let m = &self.model;
        let n = m.ad.nrows();
        let nw = b1.ncols();
        let wc = self
            .worst_case
            .clone()
            .unwrap_or_else(|| WorstCase::none(n));
        let shapes: [(&'static str, &DMatrix<f64>, (usize, usize)); 6] = [
            ("K", &self.k, (1, n)),
            ("L", &self.l, (n, 2)),
            ("K_nu", &wc.k_nu, (1, 2)),
            ("W", &wc.w, (n, n)),
            ("V", &wc.v, (n, 2)),
            ("E", &wc.e, (2, n)),
        ];
        for (name, mat, expected) in shapes {
            if mat.shape() != expected {
                return Err(DesignError::DimensionMismatch {
                    name,
                    expected,
                    found: mat.shape(),
                });
            }
        }
        // Block columns of the state s = (x, x̂, d̂, u) and of w.
        let big = 3 * n + 1;
        let block = |x: &DMatrix<f64>, xh: &DMatrix<f64>, dh: &DMatrix<f64>, u: &DMatrix<f64>| {
            let r = x.nrows();
            let mut out = DMatrix::zeros(r, big);
            out.view_mut((0, 0), (r, n)).copy_from(x);
            out.view_mut((0, n), (r, n)).copy_from(xh);
            out.view_mut((0, 2 * n), (r, n)).copy_from(dh);
            out.view_mut((0, 3 * n), (r, 1)).copy_from(u);
            out
        };
        let eye = DMatrix::<f64>::identity(n, n);
        let zn = DMatrix::<f64>::zeros(n, n);
        // pred = Aₖ x̂ + Bₖ u + d̂;   x⁺ = A x + B₂ u (+ B₁ w)
        let pred = block(&zn, &m.ad, &eye, &m.bd);
        let x_next = block(a, &zn, &zn, b2);
        // ν₀ = C₂ x⁺ + D₂₂ u − Cₖ pred − Dₖ u (+ (C₂B₁ + D₂₁) w);  ν = ν₀ − E pred
        let u_row = block(
            &DMatrix::zeros(1, n),
            &DMatrix::zeros(1, n),
            &DMatrix::zeros(1, n),
            &DMatrix::identity(1, 1),
        );
        let nu0 = c2 * &x_next + (d22 - &m.d) * &u_row - &m.c * &pred;
        let nu = &nu0 - &wc.e * &pred;
        let nu_w = c2 * b1 + d21;
        let xh = &pred + &self.l * &nu;
        let xh_w = &self.l * &nu_w;
        let dh = &wc.w * &xh + &wc.v * &nu;
        let dh_w = &wc.w * &xh_w + &wc.v * &nu_w;
        let u = -(&self.k * &xh) + &wc.k_nu * &nu;
        let u_w = -(&self.k * &xh_w) + &wc.k_nu * &nu_w;
        let mut acl = DMatrix::zeros(big, big);
        acl.view_mut((0, 0), (n, big)).copy_from(&x_next);
        acl.view_mut((n, 0), (n, big)).copy_from(&xh);
        acl.view_mut((2 * n, 0), (n, big)).copy_from(&dh);
        acl.view_mut((3 * n, 0), (1, big)).copy_from(&u);
        let mut bcl = DMatrix::zeros(big, nw);
        bcl.view_mut((0, 0), (n, nw)).copy_from(b1);
        bcl.view_mut((n, 0), (n, nw)).copy_from(&xh_w);
        bcl.view_mut((2 * n, 0), (n, nw)).copy_from(&dh_w);
        bcl.view_mut((3 * n, 0), (1, nw)).copy_from(&u_w);
        Ok([acl, bcl])
    }

    /// Poles, spectral radius and H2 norm on the discretized generalized plant `plant`, whose
    /// z = C₁ x + D₁₁ w + D₁₂ u.
    pub fn report(&self, plant: &GeneralizedPlant) -> Result<DesignReport, DesignError> {
        let [a, b] = self.loop_on(
            &plant.a, &plant.b1, &plant.b2, &plant.c2, &plant.d21, &plant.d22,
        )?;
        let n = plant.a.nrows();
        let big = a.nrows();
        let mut c = DMatrix::zeros(plant.c1.nrows(), big);
        c.view_mut((0, 0), (plant.c1.nrows(), n))
            .copy_from(&plant.c1);
        c.view_mut((0, 3 * n), (plant.c1.nrows(), 1))
            .copy_from(&plant.d12);
        // With the paper's observer d̂ ≡ 0 and u = −K x̂: n + 1 structural zeros, dropped so
        // that the poles are those of (x, e), as the paper lists them.
        let mut poles: Vec<Complex<f64>> = eigenvalues(&a)?;
        if self.worst_case.is_none() {
            poles.sort_by(|p, q| p.norm().total_cmp(&q.norm()));
            poles.drain(0..(n + 1).min(poles.len()));
        }
        let rho = poles.iter().fold(0.0_f64, |m, p| m.max(p.norm()));
        let h2 = flexdamp_design::h2_norm(&a, &b, &c, &plant.d11).unwrap_or(f64::INFINITY);
        let m = &self.model;
        let wc = self
            .worst_case
            .clone()
            .unwrap_or_else(|| WorstCase::none(n));
        // The observer's own homogeneous dynamics: the prediction error with u known,
        // (A + W)(I − L(C + E)) − V(C + E); A(I − LC) ~ A − LCA for the paper's observer.
        let ce = &m.c + &wc.e;
        let est_matrix = (&m.ad + &wc.w) * (DMatrix::identity(n, n) - &self.l * &ce) - &wc.v * &ce;
        let est = eigenvalues(&est_matrix)?;
        Ok(DesignReport {
            closed_loop_poles: pairs(&poles),
            closed_loop_spectral_radius: rho,
            h2_norm: h2,
            estimator_poles: pairs(&est),
        })
    }
}

/// Everything `rig design` computes for one configuration.
#[derive(Debug, Clone)]
pub struct DesignSet {
    /// The physical model of the wrist and beam.
    pub model: PhysicalModel,
    /// Its continuous state space.
    pub continuous: StateSpace,
    /// The state space sampled with a zero-order hold at the loop's period.
    pub discrete: DiscreteModel,
    /// The H2 design's generalized plant, discretized.
    pub plant: GeneralizedPlant,
    /// The paper's LQR + Kalman design.
    pub lqr: ControllerDesign,
    /// The paper's H2 design.
    pub h2: ControllerDesign,
}

/// Why a design set could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum DesignSetError {
    /// The configuration does not describe a rig.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// A stage of the design failed.
    #[error("{stage}: {cause}")]
    Design {
        /// The stage ("discretization", "LQR design", …).
        stage: &'static str,
        /// The numerics' error.
        cause: DesignError,
    },
}

impl DesignSet {
    /// Computes the model, its discretization and both of the paper's designs for `cfg`.
    pub fn new(cfg: &RigConfig) -> Result<Self, DesignSetError> {
        let model = PhysicalModel::from_config(cfg)?;
        let continuous = model.state_space();
        let ts = 1.0 / cfg.model.sample_rate_hz;
        let stage = |stage| move |cause| DesignSetError::Design { stage, cause };
        let discrete =
            DiscreteModel::from_continuous(&continuous, ts).map_err(stage("discretization"))?;
        let plant = h2_plant(cfg, &model, &continuous)
            .c2d_zoh(ts)
            .map_err(stage("H2 generalized plant"))?;
        let lqr = lqr_design(cfg, &discrete).map_err(stage("LQR design"))?;
        let h2 = h2_design(cfg, &model, &continuous, &discrete).map_err(stage("H2 design"))?;
        Ok(DesignSet {
            model,
            continuous,
            discrete,
            plant,
            lqr,
            h2,
        })
    }
}

/// The generalized plant of the robust preset, continuous: [`h2_plant`]'s criterion (scaled by
/// `tuned.hinf.performance_weight`) on the nominal model `nominal` (the centre mass in
/// place), with the added-mass uncertainty of [`crate::config::HinfConfig`] as its first
/// input w_Δ and first output z_Δ. `unit_mass` is the same model with 1 kg more at ξ, from
/// which c cᵀ = Δ𝕄 is read. The payload's instantaneous torque (ξL − [I_p, aᵀ]𝕄⁻¹c per
/// unit w_Δ) enters z_τ always and the measured torque only with `torque_feedthrough`, as for
/// the other disturbances. D₂₂ is zero: the controller subtracts D u⁻ itself (eq 6).
pub fn hinf_plant(
    cfg: &RigConfig,
    nominal: &PhysicalModel,
    unit_mass: &PhysicalModel,
) -> GeneralizedPlant {
    let hc = &cfg.tuned.hinf;
    let ss = nominal.state_space();
    let perf = h2_plant(cfg, nominal, &ss);
    let nx = ss.a.nrows();
    let nq = nx / 2;
    let dm = &unit_mass.mass - &nominal.mass;
    let c0 = dm[(0, 0)].max(0.0).sqrt();
    let c = if c0 > 0.0 {
        dm.column(0) / c0
    } else {
        nalgebra::DVector::zeros(nq)
    };
    let xi_l = c0; // c₀ = ξL
    let minv = nominal
        .mass
        .clone()
        .try_inverse()
        .unwrap_or_else(|| DMatrix::zeros(nq, nq));
    let minv_c = &minv * &c;
    let mut row = DMatrix::zeros(1, nq);
    row[(0, 0)] = nominal.payload_inertia_kg_m2;
    for k in 0..nominal.modes {
        row[(0, k + 1)] = nominal.coupling[k];
    }
    let torque_per_w = xi_l - (&row * &minv_c)[(0, 0)];
    let m_delta = hc.mass_radius_g * 1e-3;
    let zw = hc.uncertainty_weight * m_delta;
    let pw = hc.performance_weight;
    let nwp = perf.b1.ncols();
    let nzp = perf.c1.nrows();
    let ct = c.transpose();
    let acc = |m: &DMatrix<f64>| m.rows(nq, nq).into_owned();

    let mut b1 = DMatrix::zeros(nx, 1 + nwp);
    b1.view_mut((nq, 0), (nq, 1)).copy_from(&minv_c);
    b1.view_mut((0, 1), (nx, nwp)).copy_from(&perf.b1);
    let mut c1 = DMatrix::zeros(1 + nzp, nx);
    c1.row_mut(0).copy_from(&(&ct * acc(&ss.a) * zw));
    c1.view_mut((1, 0), (nzp, nx)).copy_from(&(&perf.c1 * pw));
    let mut d11 = DMatrix::zeros(1 + nzp, 1 + nwp);
    d11[(0, 0)] = zw * (&ct * &minv_c)[(0, 0)];
    d11.view_mut((0, 1), (1, nwp))
        .copy_from(&(&ct * acc(&perf.b1) * zw));
    d11.view_mut((1, 1), (nzp, nwp))
        .copy_from(&(&perf.d11 * pw));
    // z_τ = W_zf τ: the payload's own inertial torque, per unit w_Δ.
    d11[(2, 0)] = pw * cfg.h2.wzf * torque_per_w;
    let mut d12 = DMatrix::zeros(1 + nzp, 1);
    d12[(0, 0)] = zw * (&ct * acc(&ss.b))[(0, 0)];
    d12.view_mut((1, 0), (nzp, 1)).copy_from(&(&perf.d12 * pw));
    let mut d21 = DMatrix::zeros(2, 1 + nwp);
    d21.view_mut((0, 1), (2, nwp)).copy_from(&perf.d21);
    if cfg.h2.torque_feedthrough {
        d21[(1, 0)] = torque_per_w;
    }
    GeneralizedPlant {
        a: ss.a.clone(),
        b1,
        b2: ss.b.clone(),
        c1,
        d11,
        d12,
        c2: ss.c.clone(),
        d21,
        d22: DMatrix::zeros(2, 1),
    }
}

/// What the robust preset's synthesis found, besides the design.
#[derive(Debug, Clone, Serialize)]
pub struct HinfReport {
    /// The optimal level of [`hinf_plant`] (within `flexdamp_design::HINFSYN_TOLERANCE`).
    pub gamma_opt: f64,
    /// The level designed for, `gamma_backoff` × the optimum.
    pub gamma: f64,
    /// ‖T_zw‖∞ of the closed loop.
    pub closed_loop_norm: f64,
    /// ‖T_{z_Δ w_Δ}‖∞ of the closed loop, unweighted: below 1, stability is guaranteed for
    /// every added mass in the range.
    pub uncertainty_gain: f64,
    /// The sampled generalized plant the controller was designed on.
    #[serde(skip)]
    pub plant: GeneralizedPlant,
}

/// The robust preset: [`flexdamp_design::hinfsyn`] on the ZOH-sampled [`hinf_plant`] of `cfg`
/// (the caller sets the tuned design model's modes and weights in it), then the central
/// controller at `gamma_backoff` × the optimum, in the observer form the real-time
/// controller runs. Returns the design on the nominal model and the synthesis figures.
pub fn hinf_design(cfg: &RigConfig) -> Result<(ControllerDesign, HinfReport), DesignSetError> {
    use flexdamp_design::{hinf_norm, hinfsyn, hinfsyn_gamma};
    let stage = |stage| move |cause| DesignSetError::Design { stage, cause };
    let hc = &cfg.tuned.hinf;
    let modes = cfg.model.modes;
    let center_kg = hc.mass_center_g * 1e-3;
    let nominal = PhysicalModel::with_payload(cfg, modes, center_kg)?;
    let unit = PhysicalModel::with_payload(cfg, modes, center_kg + 1.0)?;
    let ts = 1.0 / cfg.model.sample_rate_hz;
    let ss = nominal.state_space();
    let dm = DiscreteModel::from_continuous(&ss, ts).map_err(stage("discretization"))?;
    let plant = hinf_plant(cfg, &nominal, &unit)
        .c2d_zoh(ts)
        .map_err(stage("H∞ generalized plant"))?;
    let opt = hinfsyn(&plant).map_err(stage("H∞ synthesis"))?;
    let d = hinfsyn_gamma(&plant, opt.gamma * hc.gamma_backoff)
        .map_err(stage("H∞ synthesis at the backed-off level"))?;
    // The uncertainty channel alone: w_Δ (column 0) to z_Δ (row 0), unweighted.
    let [a, b, c, dd] = flexdamp_design::closed_loop_general(&plant, &d.ak, &d.bk, &d.ck, &d.dk)
        .map_err(stage("H∞ closed loop"))?;
    let (g_dd, _) = hinf_norm(
        &a,
        &b.columns(0, 1).into_owned(),
        &c.rows(0, 1).into_owned(),
        &dd.view((0, 0), (1, 1)).into_owned(),
    )
    .map_err(stage("H∞ closed loop"))?;
    let o = d.observer;
    let design = ControllerDesign {
        name: "hinf".into(),
        kind: DesignKind::Hinf,
        model: dm,
        k: o.k,
        l: o.l,
        worst_case: Some(WorstCase {
            k_nu: o.k_nu,
            w: o.w,
            v: o.v,
            e: o.e,
        }),
    };
    Ok((
        design,
        HinfReport {
            gamma_opt: opt.gamma,
            gamma: d.gamma,
            closed_loop_norm: d.closed_loop_norm,
            uncertainty_gain: g_dd / hc.uncertainty_weight,
            plant,
        },
    ))
}
