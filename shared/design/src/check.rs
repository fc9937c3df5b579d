//! Input checks shared by the design functions: shapes, finiteness, symmetry, eigenvalues.

use super::DesignError;
use nalgebra::{Complex, DMatrix, Schur};

pub(crate) fn finite(name: &'static str, m: &DMatrix<f64>) -> Result<(), DesignError> {
    for c in 0..m.ncols() {
        for r in 0..m.nrows() {
            let v = m[(r, c)];
            if !v.is_finite() {
                return Err(DesignError::NonFinite {
                    name,
                    row: r,
                    col: c,
                    value: v,
                });
            }
        }
    }
    Ok(())
}

pub(crate) fn shape(
    name: &'static str,
    m: &DMatrix<f64>,
    expected: (usize, usize),
) -> Result<(), DesignError> {
    if m.shape() != expected {
        return Err(DesignError::DimensionMismatch {
            name,
            expected,
            found: m.shape(),
        });
    }
    Ok(())
}

pub(crate) fn square(name: &'static str, m: &DMatrix<f64>) -> Result<usize, DesignError> {
    if m.nrows() != m.ncols() || m.nrows() == 0 {
        let n = m.nrows().max(1);
        return Err(DesignError::DimensionMismatch {
            name,
            expected: (n, n),
            found: m.shape(),
        });
    }
    Ok(m.nrows())
}

/// Checks shape and finiteness together, the common case.
pub(crate) fn matrix(
    name: &'static str,
    m: &DMatrix<f64>,
    expected: (usize, usize),
) -> Result<(), DesignError> {
    shape(name, m, expected)?;
    finite(name, m)
}

/// The shapes and finiteness of a state-space quadruple (A n × n, B n × m, C p × n,
/// D p × m); returns (n, m, p).
pub(crate) fn state_space(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
) -> Result<(usize, usize, usize), DesignError> {
    let n = square("A", a)?;
    matrix("A", a, (n, n))?;
    let m = b.ncols();
    matrix("B", b, (n, m))?;
    let p = c.nrows();
    matrix("C", c, (p, n))?;
    matrix("D", d, (p, m))?;
    Ok((n, m, p))
}

/// Symmetry with a tolerance scaled by the matrix's norm (not bare machine epsilon), then the
/// symmetric part, so that rounding in the caller's arithmetic is forgiven but a real asymmetry
/// is not.
pub(crate) fn symmetric(name: &'static str, m: &DMatrix<f64>) -> Result<DMatrix<f64>, DesignError> {
    let norm = m.norm();
    let asym = (m - m.transpose()).norm();
    let n = m.nrows() as f64;
    if asym > 1e3 * f64::EPSILON * n * norm.max(f64::MIN_POSITIVE) {
        return Err(DesignError::NotSymmetric {
            name,
            asymmetry: asym / norm,
        });
    }
    Ok(symmetrize(m))
}

pub(crate) fn symmetrize(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}

/// Positive definiteness of a symmetric weight, by its eigenvalues; returns the reciprocal
/// condition number on success.
pub(crate) fn positive_definite(name: &'static str, m: &DMatrix<f64>) -> Result<f64, DesignError> {
    let eig = m.clone().symmetric_eigenvalues();
    let max = eig.iter().fold(0.0_f64, |a, &v| a.max(v.abs()));
    let min = eig.iter().fold(f64::INFINITY, |a, &v| a.min(v));
    let rcond = if max > 0.0 { min / max } else { 0.0 };
    if !(rcond > (m.nrows() as f64) * f64::EPSILON) {
        return Err(DesignError::SingularR {
            name,
            rcond: rcond.max(0.0),
        });
    }
    Ok(rcond)
}

/// Eigenvalues of a general real matrix by the real Schur form, without ever looping forever.
pub fn eigenvalues(m: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, DesignError> {
    eigenvalues_within(m, 100 * m.nrows().max(10))
}

/// [`eigenvalues`] with an explicit bound on the QR iterations.
pub(crate) fn eigenvalues_within(
    m: &DMatrix<f64>,
    max_iterations: usize,
) -> Result<Vec<Complex<f64>>, DesignError> {
    if m.nrows() == 0 {
        return Ok(Vec::new());
    }
    let schur = Schur::try_new(m.clone(), f64::EPSILON, max_iterations.max(1)).ok_or(
        DesignError::NoConvergence {
            what: "Schur (eigenvalue) iteration",
        },
    )?;
    Ok(schur.complex_eigenvalues().iter().copied().collect())
}

/// max |λ| over the eigenvalues of `m`.
pub fn spectral_radius(m: &DMatrix<f64>) -> Result<f64, DesignError> {
    Ok(eigenvalues(m)?.iter().fold(0.0_f64, |a, l| a.max(l.norm())))
}

/// Popov–Belevitch–Hautus test: the first eigenvalue λ of `a` with |λ| ≥ `radius` for which
/// [A − λI, B] loses rank (relative to ‖[A, B]‖), if any.
pub(crate) fn pbh_uncontrollable(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    radius: f64,
) -> Result<Option<Complex<f64>>, DesignError> {
    let n = a.nrows();
    let m = b.ncols();
    let scale = a.norm() + b.norm();
    for lambda in eigenvalues(a)? {
        if lambda.norm() < radius {
            continue;
        }
        let mut pencil = DMatrix::<Complex<f64>>::zeros(n, n + m);
        for r in 0..n {
            for c in 0..n {
                pencil[(r, c)] = Complex::new(a[(r, c)], 0.0);
            }
            pencil[(r, r)] -= lambda;
            for c in 0..m {
                pencil[(r, n + c)] = Complex::new(b[(r, c)], 0.0);
            }
        }
        let svd = nalgebra::SVD::try_new(pencil, false, false, f64::EPSILON, 1000).ok_or(
            DesignError::NoConvergence {
                what: "singular value decomposition",
            },
        )?;
        let smin = svd
            .singular_values
            .iter()
            .fold(f64::INFINITY, |acc, v| acc.min(*v));
        if smin <= 1e-10 * scale.max(1.0) {
            return Ok(Some(lambda));
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `NoConvergence` is what an iteration bound that is too small gives, instead of a wrong
    /// answer or an endless loop.
    #[test]
    fn schur_iteration_bound_gives_no_convergence() {
        let m = DMatrix::from_fn(12, 12, |i, j| {
            ((i * 7 + j * 3) % 11) as f64 - 5.0 + if i == j { 0.5 } else { 0.0 }
        });
        assert!(eigenvalues(&m).is_ok());
        let e = eigenvalues_within(&m, 1).unwrap_err();
        assert!(matches!(e, DesignError::NoConvergence { .. }), "{e}");
    }
}
