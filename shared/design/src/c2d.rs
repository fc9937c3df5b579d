//! Zero-order-hold discretization.

use super::{check, DesignError};
use nalgebra::DMatrix;

/// Zero-order-hold discretization of ẋ = A x + B u with sampling period `ts` (s), as MATLAB's
/// `c2d(sys, ts, 'zoh')` and python-control's `sample_system(..., method='zoh')`.
///
/// Returns (A_d, B_d) = (e^{A ts}, ∫₀^{ts} e^{A s} ds · B), both from one matrix exponential of
/// the block matrix [[A, B], [0, 0]]·ts (Van Loan), so that A may be singular (a rigid-body
/// mode, say). Shapes: A is n × n, B is n × m.
///
/// ```
/// use nalgebra::dmatrix;
/// use flexdamp_design::c2d_zoh;
/// // Double integrator: A_d = [[1, T], [0, 1]], B_d = [T²/2, T].
/// let (ad, bd) = c2d_zoh(&dmatrix![0.0, 1.0; 0.0, 0.0], &dmatrix![0.0; 1.0], 0.1).unwrap();
/// assert!((ad[(0, 1)] - 0.1).abs() < 1e-15 && (bd[(0, 0)] - 0.005).abs() < 1e-15);
/// ```
pub fn c2d_zoh(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    ts: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), DesignError> {
    let n = check::square("A", a)?;
    if b.nrows() != n {
        return Err(DesignError::DimensionMismatch {
            name: "B",
            expected: (n, b.ncols()),
            found: b.shape(),
        });
    }
    check::finite("A", a)?;
    check::finite("B", b)?;
    if !(ts.is_finite() && ts > 0.0) {
        return Err(DesignError::InvalidArgument {
            name: "ts",
            value: ts,
            expected: "a finite sampling period > 0 s",
        });
    }
    let m = b.ncols();
    let mut big = DMatrix::<f64>::zeros(n + m, n + m);
    big.view_mut((0, 0), (n, n)).copy_from(&(a * ts));
    big.view_mut((0, n), (n, m)).copy_from(&(b * ts));
    let e = big.exp();
    check::finite("e^{[A B; 0 0] ts}", &e).map_err(|_| DesignError::InvalidArgument {
        name: "ts",
        value: ts,
        expected: "a period for which e^{A ts} stays finite",
    })?;
    Ok((
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    ))
}
