//! The discrete-time H∞ norm: the peak over frequency of the largest singular value.
//!
//! Method (Boyd–Balakrishnan 1990, Bruinsma–Steinbuch 1990, on the bilinear image):
//! - the bilinear map z = (1 + s)/(1 − s) takes the stable discrete system to a stable
//!   continuous one with the same frequency response, the unit circle's e^{jω} landing on
//!   s = jν with ω = 2·atan(ν), so the two norms are equal exactly;
//! - γ is a singular value of G(jν) exactly when jν is an eigenvalue of the Hamiltonian H(γ)
//!   of the continuous image; so the imaginary eigenvalues of H(γ) at a level γ just above a
//!   lower bound give the intervals where σ_max(G) exceeds it, and the largest σ_max at their
//!   midpoints is the next lower bound (quadratic convergence);
//! - with no imaginary eigenvalue left at γ = (1 + 2·tol)·γ_lb, the norm lies in
//!   [γ_lb, γ]; a golden-section search on σ_max(G(e^{jω})) around the peak, evaluated on
//!   the discrete system itself, then sharpens the peak's frequency.
//!
//! The bilinear route is chosen over the symplectic pencil of the discrete system because it
//! needs only a standard eigenvalue problem (nalgebra's real Schur form), not a generalized
//! one; the map is well conditioned for ρ(A) < 1 away from z = −1.

use crate::check;
use crate::DesignError;
use nalgebra::{Complex, DMatrix};

/// Relative width of the final bracket [γ_lb, (1 + 2·TOL)·γ_lb] of the level-set iteration.
const TOL: f64 = 1e-10;
/// The level-set iteration converges quadratically: a handful of steps in practice.
const MAX_LEVELS: usize = 60;

/// `hinfnorm(sys)` for a discrete system x⁺ = A x + B w, z = C x + D w: the H∞ norm
/// ‖G‖∞ = max over ω ∈ [0, π] of σ_max(C (e^{jω} I − A)⁻¹ B + D), and the frequency of the
/// peak in rad/sample. Relative accuracy better than 1e-9 (the level-set bracket is 2e-10).
/// Errors with [`DesignError::Unstable`] unless ρ(A) < 1, as [`crate::h2_norm`] does.
/// Shapes: A n × n, B n × m, C p × n, D p × m.
///
/// ```
/// use nalgebra::dmatrix;
/// use flexdamp_design::hinf_norm;
/// // x⁺ = a x + w, z = x: the peak is at ω = 0, 1 / (1 − a).
/// let (g, w) = hinf_norm(&dmatrix![0.6], &dmatrix![1.0], &dmatrix![1.0], &dmatrix![0.0]).unwrap();
/// assert!((g - 2.5).abs() < 1e-9 && w.abs() < 1e-6);
/// ```
pub fn hinf_norm(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
) -> Result<(f64, f64), DesignError> {
    let (_, m, p) = check::state_space(a, b, c, d)?;
    let rho = check::spectral_radius(a)?;
    if rho >= 1.0 {
        return Err(DesignError::Unstable {
            spectral_radius: rho,
        });
    }
    if m == 0 || p == 0 {
        return Ok((0.0, 0.0));
    }
    let sigma = |w: f64| sigma_max_at(a, b, c, d, w);

    // The first lower bound: the band's edges and the angle of every pole, where a lightly
    // damped mode peaks.
    let mut candidates = vec![0.0, std::f64::consts::PI];
    candidates.extend(
        check::eigenvalues(a)?
            .iter()
            .map(|l| l.im.atan2(l.re).abs()),
    );
    let (mut peak_w, mut lb) = (0.0, -1.0);
    for w in candidates {
        let s = sigma(w)?;
        if s > lb {
            (lb, peak_w) = (s, w);
        }
    }
    if lb <= 0.0 {
        // G ≡ 0.
        return Ok((0.0, 0.0));
    }

    let image = Bilinear::of(a, b, c, d)?;
    // The interval of the crossings that holds the peak, for the final search.
    let mut bracket = (peak_w, peak_w);
    for _ in 0..MAX_LEVELS {
        let gamma = (1.0 + 2.0 * TOL) * lb;
        let crossings = image.crossings(gamma)?;
        if crossings.is_empty() {
            break;
        }
        let mut improved = false;
        for pair in crossings.windows(2) {
            let mid = 0.5 * (pair[0] + pair[1]);
            let s = sigma(mid)?;
            if s > lb * (1.0 + TOL) {
                (lb, peak_w, bracket, improved) = (s, mid, (pair[0], pair[1]), true);
            }
        }
        if !improved {
            break;
        }
    }

    // Golden section on the discrete response around the peak: the value is already within
    // the bracket above; this pins its frequency.
    let (lo, hi) = if bracket.1 > bracket.0 {
        bracket
    } else {
        let h = 1e-3 * std::f64::consts::PI;
        (
            (peak_w - h).max(0.0),
            (peak_w + h).min(std::f64::consts::PI),
        )
    };
    let (w, s) = golden_max(lo, hi, &sigma)?;
    if s > lb {
        (lb, peak_w) = (s, w);
    }
    Ok((lb, peak_w))
}

/// σ_max(C (e^{jω} I − A)⁻¹ B + D).
fn sigma_max_at(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
    w: f64,
) -> Result<f64, DesignError> {
    let n = a.nrows();
    let z = Complex::new(w.cos(), w.sin());
    let zi_a = DMatrix::from_fn(n, n, |i, j| {
        let v = Complex::new(-a[(i, j)], 0.0);
        if i == j {
            v + z
        } else {
            v
        }
    });
    let bz = b.map(|v| Complex::new(v, 0.0));
    let x = zi_a.lu().solve(&bz).ok_or(DesignError::NoConvergence {
        what: "frequency response (e^{jω}I − A is singular)",
    })?;
    let g = c.map(|v| Complex::new(v, 0.0)) * x + d.map(|v| Complex::new(v, 0.0));
    let sv = g
        .try_svd(false, false, f64::EPSILON, 200)
        .ok_or(DesignError::NoConvergence {
            what: "SVD of the frequency response",
        })?
        .singular_values;
    let s = sv.iter().fold(0.0_f64, |m, &v| m.max(v));
    if s.is_finite() {
        Ok(s)
    } else {
        Err(DesignError::NoConvergence {
            what: "frequency response (not finite)",
        })
    }
}

/// The maximum of `f` on [lo, hi] by golden-section search (unimodal near a peak).
fn golden_max(
    mut lo: f64,
    mut hi: f64,
    f: &impl Fn(f64) -> Result<f64, DesignError>,
) -> Result<(f64, f64), DesignError> {
    let r = 0.5 * (5.0_f64.sqrt() - 1.0);
    let mut x1 = hi - r * (hi - lo);
    let mut x2 = lo + r * (hi - lo);
    let (mut f1, mut f2) = (f(x1)?, f(x2)?);
    for _ in 0..100 {
        if hi - lo <= 1e-12 * (1.0 + hi.abs()) {
            break;
        }
        if f1 < f2 {
            lo = x1;
            (x1, f1) = (x2, f2);
            x2 = lo + r * (hi - lo);
            f2 = f(x2)?;
        } else {
            hi = x2;
            (x2, f2) = (x1, f1);
            x1 = hi - r * (hi - lo);
            f1 = f(x1)?;
        }
    }
    Ok(if f1 > f2 { (x1, f1) } else { (x2, f2) })
}

/// The continuous image of the discrete system under z = (1 + s)/(1 − s):
/// Ac = (A + I)⁻¹(A − I), Bc = √2 (A + I)⁻¹ B, Cc = √2 C (A + I)⁻¹, Dc = D − C (A + I)⁻¹ B.
struct Bilinear {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    d: DMatrix<f64>,
}

impl Bilinear {
    fn of(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        c: &DMatrix<f64>,
        d: &DMatrix<f64>,
    ) -> Result<Self, DesignError> {
        let n = a.nrows();
        let eye = DMatrix::<f64>::identity(n, n);
        let lu = (a + &eye).lu();
        let singular = DesignError::NoConvergence {
            what: "bilinear map (A + I is singular: a pole at z = −1)",
        };
        let inv = lu.try_inverse().ok_or(singular)?;
        let s2 = std::f64::consts::SQRT_2;
        Ok(Bilinear {
            a: &inv * (a - &eye),
            b: s2 * &inv * b,
            c: s2 * c * &inv,
            d: d - c * &inv * b,
        })
    }

    /// The frequencies ω ∈ [0, π] (rad/sample, sorted) where some singular value of G
    /// crosses `gamma`, with the band's edges 0 and π (a level set may reach them): the
    /// imaginary eigenvalues jν of the Hamiltonian of the image
    /// H = [A − B R⁻¹ Dᵀ C, −γ B R⁻¹ Bᵀ; γ Cᵀ S⁻¹ C, −Aᵀ + Cᵀ D R⁻¹ Bᵀ], R = DᵀD − γ²I,
    /// S = DDᵀ − γ²I (Boyd, Balakrishnan & Kabamba 1989), mapped back by ω = 2·atan(ν). `gamma` must exceed σ_max(Dc) = σ_max(G(−1)), which the caller's lower
    /// bound guarantees (ω = π is one of its candidates).
    fn crossings(&self, gamma: f64) -> Result<Vec<f64>, DesignError> {
        let (a, b, c, d) = (&self.a, &self.b, &self.c, &self.d);
        let n = a.nrows();
        let m = b.ncols();
        let p = c.nrows();
        // R = DᵀD − γ²I and S = DDᵀ − γ²I are negative definite for γ > σ_max(D).
        let r = d.transpose() * d - gamma * gamma * DMatrix::<f64>::identity(m, m);
        let s = d * d.transpose() - gamma * gamma * DMatrix::<f64>::identity(p, p);
        let singular = |name| DesignError::SingularR { name, rcond: 0.0 };
        let r_inv = r.try_inverse().ok_or(singular("DᵀD − γ²I"))?;
        let s_inv = s.try_inverse().ok_or(singular("DDᵀ − γ²I"))?;
        let mut h = DMatrix::<f64>::zeros(2 * n, 2 * n);
        h.view_mut((0, 0), (n, n))
            .copy_from(&(a - b * &r_inv * d.transpose() * c));
        h.view_mut((0, n), (n, n))
            .copy_from(&(-gamma * (b * &r_inv * b.transpose())));
        h.view_mut((n, 0), (n, n))
            .copy_from(&(gamma * (c.transpose() * &s_inv * c)));
        h.view_mut((n, n), (n, n))
            .copy_from(&(-a.transpose() + c.transpose() * d * &r_inv * b.transpose()));
        let scale = h.norm().max(f64::MIN_POSITIVE);
        let mut w: Vec<f64> = check::eigenvalues(&h)?
            .iter()
            // Imaginary within a tolerance generous enough to keep a crossing whose pair the
            // rounding pushed off the axis; a false one only costs an evaluation.
            .filter(|l| l.re.abs() <= 1e-8 * scale.max(l.norm()) && l.im >= 0.0)
            .map(|l| 2.0 * l.im.atan())
            .collect();
        if w.is_empty() {
            return Ok(w);
        }
        w.extend([0.0, std::f64::consts::PI]);
        w.sort_by(f64::total_cmp);
        w.dedup_by(|x, y| (*x - *y).abs() <= 1e-14);
        Ok(w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::dmatrix;

    #[test]
    fn a_first_order_lag_peaks_at_dc_and_a_high_pass_at_nyquist() {
        let (g, w) = hinf_norm(
            &dmatrix![0.8],
            &dmatrix![1.0],
            &dmatrix![1.0],
            &dmatrix![0.0],
        )
        .unwrap();
        assert!((g - 5.0).abs() < 1e-9 && w.abs() < 1e-6, "{g} {w}");
        let (g, w) = hinf_norm(
            &dmatrix![-0.7],
            &dmatrix![1.0],
            &dmatrix![1.0],
            &dmatrix![0.5],
        )
        .unwrap();
        // G(z) = 0.5 + 1/(z + 0.7): at z = −1, 0.5 − 1/0.3.
        assert!((g - (1.0 / 0.3 - 0.5)).abs() < 1e-9, "{g}");
        assert!((w - std::f64::consts::PI).abs() < 1e-6, "{w}");
    }

    #[test]
    fn a_lightly_damped_mode_is_found_between_the_grid_points() {
        // A pole pair at radius 0.999, angle 0.3: the peak is sharp (≈ 1/(1 − r) wide).
        let (r, th) = (0.999_f64, 0.3_f64);
        let a = dmatrix![r * th.cos(), -r * th.sin(); r * th.sin(), r * th.cos()];
        let (g, w) =
            hinf_norm(&a, &dmatrix![1.0; 0.0], &dmatrix![1.0, 0.0], &dmatrix![0.0]).unwrap();
        // A dense grid is a lower bound.
        let grid = (0..=20_000)
            .map(|k| {
                sigma_max_at(
                    &a,
                    &dmatrix![1.0; 0.0],
                    &dmatrix![1.0, 0.0],
                    &dmatrix![0.0],
                    std::f64::consts::PI * k as f64 / 20_000.0,
                )
                .unwrap()
            })
            .fold(0.0_f64, f64::max);
        assert!(g >= grid * (1.0 - 1e-12), "{g} < grid {grid}");
        assert!((w - th).abs() < 2e-3, "{w}");
    }

    #[test]
    fn unstable_and_non_finite_input_are_refused() {
        assert!(matches!(
            hinf_norm(
                &dmatrix![1.2],
                &dmatrix![1.0],
                &dmatrix![1.0],
                &dmatrix![0.0]
            ),
            Err(DesignError::Unstable { .. })
        ));
        assert!(matches!(
            hinf_norm(
                &dmatrix![0.2],
                &dmatrix![f64::NAN],
                &dmatrix![1.0],
                &dmatrix![0.0]
            ),
            Err(DesignError::NonFinite { name: "B", .. })
        ));
        assert!(matches!(
            hinf_norm(
                &dmatrix![0.2],
                &dmatrix![1.0],
                &dmatrix![1.0, 2.0],
                &dmatrix![0.0]
            ),
            Err(DesignError::DimensionMismatch { name: "C", .. })
        ));
    }
}
