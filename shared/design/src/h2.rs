//! Discrete H2 synthesis from a generalized plant, the paper's Section 2.3.2.

use super::{c2d_zoh, check, dlqr, h2_estimator, h2_norm, DesignError};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// The generalized plant of eq (10):
/// x⁺ = A x + B₁ w + B₂ u,  z = C₁ x + D₁₁ w + D₁₂ u,  y = C₂ x + D₂₁ w + D₂₂ u.
/// (For a continuous plant, ẋ replaces x⁺ and [`GeneralizedPlant::c2d_zoh`] discretizes it.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneralizedPlant {
    /// State matrix A (n × n).
    pub a: DMatrix<f64>,
    /// Disturbance input B₁ (n × n_w): how the exogenous inputs w (process noise, sensor
    /// noise, references) enter the state.
    pub b1: DMatrix<f64>,
    /// Control input B₂ (n × n_u): how the actuator voltage u enters the state.
    pub b2: DMatrix<f64>,
    /// Performance output C₁ (n_z × n): the weighted signals z the design makes small.
    pub c1: DMatrix<f64>,
    /// Feedthrough D₁₁ (n_z × n_w) from w to z.
    pub d11: DMatrix<f64>,
    /// Feedthrough D₁₂ (n_z × n_u) from u to z: the control weighting.
    pub d12: DMatrix<f64>,
    /// Measurement output C₂ (n_y × n): what the sensors see of the state.
    pub c2: DMatrix<f64>,
    /// Feedthrough D₂₁ (n_y × n_w) from w to y: the measurement noise.
    pub d21: DMatrix<f64>,
    /// Feedthrough D₂₂ (n_y × n_u) from u to y.
    pub d22: DMatrix<f64>,
}

impl GeneralizedPlant {
    /// Checks that every block fits A, B₁, B₂, C₁ and C₂ and is finite.
    pub fn validate(&self) -> Result<(), DesignError> {
        let n = check::square("A", &self.a)?;
        let nw = self.b1.ncols();
        let nu = self.b2.ncols();
        let nz = self.c1.nrows();
        let ny = self.c2.nrows();
        check::matrix("A", &self.a, (n, n))?;
        check::matrix("B1", &self.b1, (n, nw))?;
        check::matrix("B2", &self.b2, (n, nu))?;
        check::matrix("C1", &self.c1, (nz, n))?;
        check::matrix("D11", &self.d11, (nz, nw))?;
        check::matrix("D12", &self.d12, (nz, nu))?;
        check::matrix("C2", &self.c2, (ny, n))?;
        check::matrix("D21", &self.d21, (ny, nw))?;
        check::matrix("D22", &self.d22, (ny, nu))?;
        Ok(())
    }

    /// Zero-order-hold discretization of a continuous generalized plant: w and u are both held
    /// over the period (the paper's "c2d" of the weighted plant, Section 2.3.2).
    pub fn c2d_zoh(&self, ts: f64) -> Result<GeneralizedPlant, DesignError> {
        self.validate()?;
        let nw = self.b1.ncols();
        let nu = self.b2.ncols();
        let n = self.a.nrows();
        let mut b = DMatrix::zeros(n, nw + nu);
        b.view_mut((0, 0), (n, nw)).copy_from(&self.b1);
        b.view_mut((0, nw), (n, nu)).copy_from(&self.b2);
        let (ad, bd) = c2d_zoh(&self.a, &b, ts)?;
        Ok(GeneralizedPlant {
            a: ad,
            b1: bd.view((0, 0), (n, nw)).into_owned(),
            b2: bd.view((0, nw), (n, nu)).into_owned(),
            ..self.clone()
        })
    }
}

/// An observer-based H2 controller: u = −K x̂ with the paper's current estimator gain L.
#[derive(Debug, Clone)]
pub struct H2Design {
    /// State feedback (eq 15), nu × n.
    pub k: DMatrix<f64>,
    /// Current-estimator gain (eq 20), n × ny.
    pub l: DMatrix<f64>,
    /// ‖T_zw‖₂ of the state-feedback loop (eq 13).
    pub state_feedback_norm: f64,
    /// ‖T_zw‖₂ of the estimation error (eq 18).
    pub estimator_norm: f64,
    /// ‖T_zw‖₂ of the whole closed loop, plant with controller.
    pub closed_loop_norm: f64,
}

/// Discrete H2 synthesis by the paper's separation (eq 12–20): K from the control DARE (eq 14)
/// with Q = C₁ᵀC₁, R = D₁₂ᵀD₁₂, S = C₁ᵀD₁₂, and L from the estimator DARE (eq 19).
/// Requires D₁₂ of full column rank and C₂B₁ + D₂₁ of full row rank. D₂₂ needs no special
/// treatment: the estimator subtracts D u itself (eq 6).
pub fn h2syn(plant: &GeneralizedPlant) -> Result<H2Design, DesignError> {
    plant.validate()?;
    let q = check::symmetrize(&(plant.c1.transpose() * &plant.c1));
    let r = check::symmetrize(&(plant.d12.transpose() * &plant.d12));
    let s = plant.c1.transpose() * &plant.d12;
    let k = dlqr(&plant.a, &plant.b2, &q, &r, Some(&s))?;
    let l = h2_estimator(&plant.a, &plant.b1, &plant.c2, &plant.d21)?;
    Ok(H2Design {
        state_feedback_norm: state_feedback_h2_norm(plant, &k)?,
        estimator_norm: estimator_h2_norm(plant, &l)?,
        closed_loop_norm: closed_loop_h2_norm(plant, &k, &l)?,
        k,
        l,
    })
}

/// ‖T_zw‖₂ of eq (13): x⁺ = (A − B₂K) x + B₁ w, z = (C₁ − D₁₂K) x + D₁₁ w.
pub fn state_feedback_h2_norm(
    plant: &GeneralizedPlant,
    k: &DMatrix<f64>,
) -> Result<f64, DesignError> {
    plant.validate()?;
    check::matrix("K", k, (plant.b2.ncols(), plant.a.nrows()))?;
    h2_norm(
        &(&plant.a - &plant.b2 * k),
        &plant.b1,
        &(&plant.c1 - &plant.d12 * k),
        &plant.d11,
    )
}

/// ‖T_zw‖₂ of eq (18): e⁺ = (A − L C₂ A) e + (B₁ − L C₂ B₁ − L D₂₁) w, z = C₁ e.
pub fn estimator_h2_norm(plant: &GeneralizedPlant, l: &DMatrix<f64>) -> Result<f64, DesignError> {
    plant.validate()?;
    check::matrix("L", l, (plant.a.nrows(), plant.c2.nrows()))?;
    let a = &plant.a - l * &plant.c2 * &plant.a;
    let b = &plant.b1 - l * &plant.c2 * &plant.b1 - l * &plant.d21;
    let d = DMatrix::zeros(plant.c1.nrows(), plant.b1.ncols());
    h2_norm(&a, &b, &plant.c1, &d)
}

/// The closed loop of the plant with u = −K x̂ and the current estimator L, in the
/// coordinates (x, e = x − x̂): its state matrix, input matrix, output matrix and feedthrough.
pub fn closed_loop(
    plant: &GeneralizedPlant,
    k: &DMatrix<f64>,
    l: &DMatrix<f64>,
) -> Result<[DMatrix<f64>; 4], DesignError> {
    plant.validate()?;
    let n = plant.a.nrows();
    check::matrix("K", k, (plant.b2.ncols(), n))?;
    check::matrix("L", l, (n, plant.c2.nrows()))?;
    let nw = plant.b1.ncols();
    let nz = plant.c1.nrows();
    let bk = &plant.b2 * k;
    let mut a = DMatrix::zeros(2 * n, 2 * n);
    a.view_mut((0, 0), (n, n)).copy_from(&(&plant.a - &bk));
    a.view_mut((0, n), (n, n)).copy_from(&bk);
    a.view_mut((n, n), (n, n))
        .copy_from(&(&plant.a - l * &plant.c2 * &plant.a));
    let mut b = DMatrix::zeros(2 * n, nw);
    b.view_mut((0, 0), (n, nw)).copy_from(&plant.b1);
    b.view_mut((n, 0), (n, nw))
        .copy_from(&(&plant.b1 - l * &plant.c2 * &plant.b1 - l * &plant.d21));
    let dk = &plant.d12 * k;
    let mut c = DMatrix::zeros(nz, 2 * n);
    c.view_mut((0, 0), (nz, n)).copy_from(&(&plant.c1 - &dk));
    c.view_mut((0, n), (nz, n)).copy_from(&dk);
    Ok([a, b, c, plant.d11.clone()])
}

/// ‖T_zw‖₂ of the whole loop, plant and observer-based controller.
pub fn closed_loop_h2_norm(
    plant: &GeneralizedPlant,
    k: &DMatrix<f64>,
    l: &DMatrix<f64>,
) -> Result<f64, DesignError> {
    let [a, b, c, d] = closed_loop(plant, k, l)?;
    h2_norm(&a, &b, &c, &d)
}
