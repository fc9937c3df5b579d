//! The paper's "current" estimator: gains from covariances (Kalman) and from H2 weights.
//!
//! Every gain here is the L of the paper's eq (6):
//! x̂[n+1] = A x̂[n] + B u[n] + L (y[n+1] − C (A x̂[n] + B u[n]) − D u[n]),
//! with u[n] the input actually applied (after saturation). Its error dynamics are
//! e[n+1] = (A − L C A) e[n]. In Kalman terms, L is the innovation ("current", MATLAB's M)
//! gain; the predictor gain is A·L.

use super::{check, dare_solve, DesignError};
use nalgebra::DMatrix;

/// The current-form gain for a measurement ỹ[n] = C̃ x[n] + D̃ w[n] of the state one step ahead
/// (C̃ = C A): the dual Riccati equation of the paper's eq (19) and the gain of eq (20),
/// L = (A X C̃ᵀ + S)(C̃ X C̃ᵀ + R)⁻¹ with X = dare(Aᵀ, C̃ᵀ, Q, R, S).
/// Shapes: A n × n, C̃ p × n, Q n × n, R p × p, S n × p; L is n × p.
pub fn current_estimator_gain(
    a: &DMatrix<f64>,
    c_tilde: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    s: &DMatrix<f64>,
) -> Result<DMatrix<f64>, DesignError> {
    let sol = dare_solve(&a.transpose(), &c_tilde.transpose(), q, r, Some(s)).map_err(dual)?;
    Ok(sol.k.transpose())
}

/// Errors of the dual (filter) Riccati equation say "detectable" where the control one says
/// "stabilizable", and name the measurement matrices.
fn dual(e: DesignError) -> DesignError {
    match e {
        DesignError::NotStabilizable { re, im, magnitude } => {
            DesignError::NotDetectable { re, im, magnitude }
        }
        DesignError::SingularR { rcond, .. } => DesignError::SingularR {
            name: "the innovation covariance",
            rcond,
        },
        DesignError::DimensionMismatch {
            name,
            expected,
            found,
        } => DesignError::DimensionMismatch {
            name: match name {
                "B" => "C",
                "R" => "V",
                "Q" => "W",
                other => other,
            },
            expected: (expected.1, expected.0),
            found: (found.1, found.0),
        },
        other => other,
    }
}

/// Kalman design of the paper's current estimator from covariances, as MATLAB's
/// `[~, M] = dlqe(A, I, C, W, V)`: process noise w[n] (x[n+1] = A x[n] + B u[n] + w[n],
/// covariance W, n × n) and measurement noise v (y = C x + D u + v, covariance V, p × p,
/// positive definite). Returns L (n × p) minimizing the steady-state error covariance. (The
/// paper's Section 4.2 prints these two as "R_v" (4 × 4, the values of W) and "B_wᵀ R_wp B_w"
/// (2 × 2, the values of V): its labels are swapped, see docs/model.md.)
///
/// ```
/// use nalgebra::dmatrix;
/// use flexdamp_design::kalman_current;
/// let (a, c) = (dmatrix![1.0, 0.01; 0.0, 1.0], dmatrix![1.0, 0.0]);
/// let l = kalman_current(&a, &c, &dmatrix![1e-6, 0.0; 0.0, 1e-4], &dmatrix![1e-4]).unwrap();
/// let err = &a - &l * &c * &a; // error dynamics A − L C A, stable
/// assert!(flexdamp_design::spectral_radius(&err).unwrap() < 1.0);
/// ```
pub fn kalman_current(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    w: &DMatrix<f64>,
    v: &DMatrix<f64>,
) -> Result<DMatrix<f64>, DesignError> {
    let n = check::square("A", a)?;
    check::finite("A", a)?;
    let p = c.nrows();
    check::matrix("C", c, (p, n))?;
    check::matrix("W", w, (n, n))?;
    check::matrix("V", v, (p, p))?;
    let w = check::symmetric("W", w)?;
    let v = check::symmetric("V", v)?;
    check::positive_definite("V", &v)?;
    // y[n+1] = C A x[n] + (C w[n] + v[n+1]): Q = W, R = C W Cᵀ + V, S = W Cᵀ.
    let c_tilde = c * a;
    let r = check::symmetrize(&(c * &w * c.transpose() + &v));
    let s = &w * c.transpose();
    current_estimator_gain(a, &c_tilde, &w, &r, &s)
}

/// The paper's H2 estimator (eq 16–20): for x[n+1] = A x[n] + B₁ w[n],
/// y[n] = C₂ x[n] + D₂₁ w[n], the L minimizing the H2 norm from w to the estimation error
/// (eq 18), with Q_L = B₁B₁ᵀ, R_L = (C₂B₁ + D₂₁)(C₂B₁ + D₂₁)ᵀ, S_L = B₁(C₂B₁ + D₂₁)ᵀ.
/// Shapes: A n × n, B₁ n × q, C₂ p × n, D₂₁ p × q; L is n × p.
pub fn h2_estimator(
    a: &DMatrix<f64>,
    b1: &DMatrix<f64>,
    c2: &DMatrix<f64>,
    d21: &DMatrix<f64>,
) -> Result<DMatrix<f64>, DesignError> {
    let n = check::square("A", a)?;
    check::finite("A", a)?;
    let nw = b1.ncols();
    check::matrix("B1", b1, (n, nw))?;
    let p = c2.nrows();
    check::matrix("C2", c2, (p, n))?;
    check::matrix("D21", d21, (p, nw))?;
    let d_tilde = c2 * b1 + d21;
    let r = check::symmetrize(&(&d_tilde * d_tilde.transpose()));
    check::positive_definite("(C2 B1 + D21)(C2 B1 + D21)ᵀ", &r)?;
    let q = check::symmetrize(&(b1 * b1.transpose()));
    let s = b1 * d_tilde.transpose();
    current_estimator_gain(a, &(c2 * a), &q, &r, &s)
}

/// Error dynamics of the current estimator, A − L C A.
pub fn estimator_error_dynamics(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    l: &DMatrix<f64>,
) -> DMatrix<f64> {
    a - l * c * a
}
