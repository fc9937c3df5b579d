//! Stein (discrete Lyapunov) equations and the discrete H2 norm.

use super::{check, DesignError};
use nalgebra::{Complex, DMatrix, Schur};

/// Solves the Stein equation A X Aᵀ − X + Q = 0 for X, as MATLAB's `dlyap(A, Q)` and
/// python-control's `dlyap`.
///
/// Method: Bartels–Stewart on the complex Schur form A = U T Uᴴ. With Y = Uᴴ X U the equation
/// becomes T Y Tᴴ − Y = −Uᴴ Q U, solved one column at a time from the last, each column one
/// triangular solve with (conj(t_jj) T − I): O(n³) in all. A unique solution exists iff no two
/// eigenvalues satisfy λᵢ·conj(λⱼ) = 1; otherwise [`DesignError::NoUniqueSolution`].
/// Shapes: A and Q are n × n; Q need not be symmetric (if it is, so is X).
///
/// ```
/// use nalgebra::dmatrix;
/// use flexdamp_design::dlyap;
/// // Scalar: a² x − x + q = 0 → x = q / (1 − a²).
/// let x = dlyap(&dmatrix![0.5], &dmatrix![3.0]).unwrap();
/// assert!((x[(0, 0)] - 4.0).abs() < 1e-14);
/// ```
pub fn dlyap(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, DesignError> {
    let n = check::square("A", a)?;
    check::matrix("A", a, (n, n))?;
    check::matrix("Q", q, (n, n))?;
    let q_symmetric = (q - q.transpose()).norm() <= 1e3 * f64::EPSILON * q.norm();
    let ac: DMatrix<Complex<f64>> = a.map(|v| Complex::new(v, 0.0));
    let schur =
        Schur::try_new(ac, f64::EPSILON, 100 * n.max(10)).ok_or(DesignError::NoConvergence {
            what: "complex Schur iteration",
        })?;
    let (u, t) = schur.unpack();
    let qc: DMatrix<Complex<f64>> = q.map(|v| Complex::new(v, 0.0));
    let qt = u.adjoint() * qc * &u;
    let scale = t.iter().fold(0.0_f64, |acc, v| acc.max(v.norm())).max(1.0);
    let mut y = DMatrix::<Complex<f64>>::zeros(n, n);
    let mut w = nalgebra::DVector::<Complex<f64>>::zeros(n);
    let mut rhs = nalgebra::DVector::<Complex<f64>>::zeros(n);
    for j in (0..n).rev() {
        // w = Σ_{l>j} Y(:, l) conj(T[j, l])
        w.fill(Complex::new(0.0, 0.0));
        for l in (j + 1)..n {
            let c = t[(j, l)].conj();
            for i in 0..n {
                w[i] += y[(i, l)] * c;
            }
        }
        // rhs = −Q̃(:, j) − T w
        for i in 0..n {
            let mut s = -qt[(i, j)];
            for k in i..n {
                s -= t[(i, k)] * w[k];
            }
            rhs[i] = s;
        }
        // (conj(t_jj) T − I) y = rhs, upper triangular.
        let tjj = t[(j, j)].conj();
        for i in (0..n).rev() {
            let mut s = rhs[i];
            for k in (i + 1)..n {
                s -= tjj * t[(i, k)] * y[(k, j)];
            }
            let d = tjj * t[(i, i)] - Complex::new(1.0, 0.0);
            if d.norm() <= 1e2 * f64::EPSILON * scale * scale {
                return Err(DesignError::NoUniqueSolution { distance: d.norm() });
            }
            y[(i, j)] = s / d;
        }
    }
    let x = (&u * y * u.adjoint()).map(|c| c.re);
    check::finite("X", &x).map_err(|_| DesignError::NoUniqueSolution { distance: 0.0 })?;
    Ok(if q_symmetric {
        check::symmetrize(&x)
    } else {
        x
    })
}

/// Discrete-time H2 norm of G(z) = C (zI − A)⁻¹ B + D (eq 11 of the paper), as MATLAB's
/// `norm(sys, 2)` for a discrete system: ‖G‖₂² = trace(DᵀD + Bᵀ L_o B) with the observability
/// Gramian Aᵀ L_o A − L_o + CᵀC = 0. Errors with [`DesignError::Unstable`] unless ρ(A) < 1.
/// Shapes: A n × n, B n × m, C p × n, D p × m.
///
/// ```
/// use nalgebra::dmatrix;
/// use flexdamp_design::h2_norm;
/// // x⁺ = a x + w, z = x: ‖G‖₂² = 1 / (1 − a²).
/// let g = h2_norm(&dmatrix![0.6], &dmatrix![1.0], &dmatrix![1.0], &dmatrix![0.0]).unwrap();
/// assert!((g * g - 1.0 / 0.64).abs() < 1e-13);
/// ```
pub fn h2_norm(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
) -> Result<f64, DesignError> {
    check::state_space(a, b, c, d)?;
    let rho = check::spectral_radius(a)?;
    if rho >= 1.0 {
        return Err(DesignError::Unstable {
            spectral_radius: rho,
        });
    }
    let lo = dlyap(&a.transpose(), &(c.transpose() * c))?;
    let g2 = (d.transpose() * d + b.transpose() * lo * b).trace();
    Ok(g2.max(0.0).sqrt())
}
