//! The paper's two damping designs on the rig model: LQR + Kalman (Section 4.2) and H2
//! (Section 4.3), both with the paper's current estimator, both evaluated the same way.
//!
//! Design-time code (allocates); the real-time controller only consumes a [`ControllerDesign`].

use crate::config::RigConfig;
use crate::physical::{PhysicalModel, StateSpace};
use flexdamp_design::{
    c2d_zoh, closed_loop, closed_loop_h2_norm, dlqry, eigenvalues, h2syn, kalman_current,
    DesignError, GeneralizedPlant,
};
use nalgebra::{Complex, DMatrix};
use serde::{Deserialize, Serialize};

/// The design model sampled with a zero-order hold: x[n+1] = A_d x[n] + B_d u[n], and the
/// measurement y[n+1] = C x[n+1] + D u[n], taken at t[n+1] just before u[n+1] is written, while
/// u[n] still acts (this is what makes the −D u[n] of eq 6 exact).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiscreteModel {
    pub ts_s: f64,
    pub ad: DMatrix<f64>,
    pub bd: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
    pub c_tip: DMatrix<f64>,
}

impl DiscreteModel {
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
    Lqr,
    H2,
}

/// A damping controller ready to run: the model it was designed on and its gains.
/// Runs as x̂[n+1] = A x̂ + B u + L (y[n+1] − C (A x̂ + B u) − D u), u = −K x̂ (eq 5–6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerDesign {
    pub name: String,
    pub kind: DesignKind,
    pub model: DiscreteModel,
    /// State feedback, 1 × 2(n+1).
    pub k: DMatrix<f64>,
    /// Current-estimator gain, 2(n+1) × 2.
    pub l: DMatrix<f64>,
}

/// How a design performs on its own model.
#[derive(Debug, Clone, Serialize)]
pub struct DesignReport {
    /// Eigenvalues of the closed loop (plant and estimator), as (re, im).
    pub closed_loop_poles: Vec<(f64, f64)>,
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
    let k = dlqry(&dm.ad, &dm.bd, &dm.c, &dm.d, &q, &r)?;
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
    })
}

/// Why a design file cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum DesignFileError {
    #[error("reading design file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} is not a design file (written by `rig design --out FILE`): {detail}")]
    Format { path: String, detail: String },
}

impl ControllerDesign {
    /// Reads a design file written by `rig design --out FILE`. Not real-time.
    pub fn load(path: &std::path::Path) -> Result<Self, DesignFileError> {
        let bytes = std::fs::read(path).map_err(|source| DesignFileError::Read {
            path: path.display().to_string(),
            source,
        })?;
        bincode::deserialize(&bytes).map_err(|e| DesignFileError::Format {
            path: path.display().to_string(),
            detail: e.to_string(),
        })
    }

    /// The spectral radius of this controller — its estimator running on its own model —
    /// closed around another plant, `rig`: does a design made for one beam stabilize
    /// another? With x̂ the controller's state, u = −K x̂, the rig x⁺ = A x + B u measured as
    /// y⁺ = C x⁺ + D u, and the current estimator of eq (6) on (Aₖ, Bₖ, Cₖ, Dₖ):
    ///
    /// ```text
    /// [x⁺]   [ A        −B K                                      ] [x]
    /// [x̂⁺] = [ L C A    (I − L Cₖ)(Aₖ − Bₖ K) + L (Dₖ − C B − D) K ] [x̂]
    /// ```
    ///
    /// which is A − B K, A − L C A (the separation principle) when the models agree.
    pub fn spectral_radius_on(&self, rig: &DiscreteModel) -> Result<f64, DesignError> {
        let m = &self.model;
        let n = m.ad.nrows();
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
        let (k, l) = (&self.k, &self.l);
        let eye = DMatrix::<f64>::identity(n, n);
        let mut a = DMatrix::<f64>::zeros(2 * n, 2 * n);
        a.view_mut((0, 0), (n, n)).copy_from(&rig.ad);
        a.view_mut((0, n), (n, n)).copy_from(&(-(&rig.bd * k)));
        a.view_mut((n, 0), (n, n))
            .copy_from(&(l * &rig.c * &rig.ad));
        let est =
            (&eye - l * &m.c) * (&m.ad - &m.bd * k) + l * (&m.d - &rig.c * &rig.bd - &rig.d) * k;
        a.view_mut((n, n), (n, n)).copy_from(&est);
        flexdamp_design::spectral_radius(&a)
    }

    /// Poles, spectral radius and H2 norm on the discretized generalized plant `plant`.
    pub fn report(&self, plant: &GeneralizedPlant) -> Result<DesignReport, DesignError> {
        let [a, ..] = closed_loop(plant, &self.k, &self.l)?;
        let poles = eigenvalues(&a)?;
        let rho = poles.iter().fold(0.0_f64, |m, p| m.max(p.norm()));
        let h2 = closed_loop_h2_norm(plant, &self.k, &self.l).unwrap_or(f64::INFINITY);
        let m = &self.model;
        let est = eigenvalues(&(&m.ad - &self.l * &m.c * &m.ad))?;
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
    pub model: PhysicalModel,
    pub continuous: StateSpace,
    pub discrete: DiscreteModel,
    pub plant: GeneralizedPlant,
    pub lqr: ControllerDesign,
    pub h2: ControllerDesign,
}

/// Why a design set could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum DesignSetError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("{stage}: {source}")]
    Design {
        stage: &'static str,
        source: DesignError,
    },
}

impl DesignSet {
    pub fn new(cfg: &RigConfig) -> Result<Self, DesignSetError> {
        let model = PhysicalModel::from_config(cfg)?;
        let continuous = model.state_space();
        let ts = 1.0 / cfg.model.sample_rate_hz;
        let stage = |stage| move |source| DesignSetError::Design { stage, source };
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
