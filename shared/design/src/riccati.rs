//! The discrete algebraic Riccati equation and the LQR designs built on it.

use super::{check, DesignError};
use nalgebra::{Complex, DMatrix};

/// Closed-loop spectral radius at or beyond which a Riccati solution is refused: nearer the
/// unit circle than this, X is too ill-conditioned to be trusted and the loop has no margin.
pub const UNIT_CIRCLE_MARGIN: f64 = 1e-9;

/// Everything [`dare_solve`] learns, in MATLAB's `[X, K, L] = dare(...)` order plus diagnostics.
#[derive(Debug, Clone)]
pub struct DareSolution {
    /// The stabilizing solution X (n × n, symmetric).
    pub x: DMatrix<f64>,
    /// The gain K = (BᵀXB + R)⁻¹ (BᵀXA + Sᵀ) (m × n).
    pub k: DMatrix<f64>,
    /// Eigenvalues of A − B K.
    pub closed_loop_poles: Vec<Complex<f64>>,
    /// max |λ(A − B K)|, < 1.
    pub spectral_radius: f64,
    /// ‖residual‖_F / (‖Q‖_F + ‖AᵀXA‖_F + ‖X‖_F).
    pub relative_residual: f64,
    /// Doubling steps taken (each doubles the horizon of the underlying recursion).
    pub doubling_steps: usize,
    /// Newton (Hewer) refinement steps taken after the doubling.
    pub newton_steps: usize,
}

/// Solves the discrete algebraic Riccati equation
/// AᵀXA − X − (AᵀXB + S)(BᵀXB + R)⁻¹(BᵀXA + Sᵀ) + Q = 0
/// for the stabilizing X (ρ(A − BK) < 1), as MATLAB's `dare(A, B, Q, R, S)` and
/// `scipy.linalg.solve_discrete_are(a, b, q, r, s=s)`. Shapes: A n × n, B n × m, Q n × n
/// symmetric, R m × m symmetric positive definite, S n × m.
///
/// See [`dare_solve`] for the method and the errors.
///
/// ```
/// use nalgebra::dmatrix;
/// use flexdamp_design::dare;
/// // Scalar a = 2, b = q = r = 1: x² − 4x − 1 = 0, stabilizing root 2 + √5.
/// let x = dare(&dmatrix![2.0], &dmatrix![1.0], &dmatrix![1.0], &dmatrix![1.0], None).unwrap();
/// assert!((x[(0, 0)] - (2.0 + 5f64.sqrt())).abs() < 1e-12);
/// ```
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    s: Option<&DMatrix<f64>>,
) -> Result<DMatrix<f64>, DesignError> {
    dare_core(a, b, q, r, s, false, Kernels::Auto).map(|sol| sol.x)
}

/// [`dare`] with the gain, closed-loop poles and accuracy diagnostics.
///
/// Method, and why:
/// 1. The inputs are rescaled by D = diag(R)^{-1/2} (u = D ũ), which leaves X unchanged and
///    makes a badly scaled R (entries 10⁻⁸ and 10⁸, say) harmless to the Cholesky factor that
///    forms B R⁻¹ Bᵀ.
/// 2. The cross term is removed (Â = A − B R⁻¹ Sᵀ, Q̂ = Q − S R⁻¹ Sᵀ), and the structure-
///    preserving doubling algorithm (SDA; Chu, Fan & Lin 2005) iterates
///    A⁺ = A (I + G H)⁻¹ A, G⁺ = G + A (I + G H)⁻¹ G Aᵀ, H⁺ = H + Aᵀ H (I + G H)⁻¹ A
///    from (Â, B R⁻¹ Bᵀ, Q̂) until H stops changing; H → X. It needs no invertible A (unlike
///    the symplectic-matrix methods), works on n × n matrices only (the Schur/QZ method works
///    on the 2n-pencil and needs an ordered QZ), and converges quadratically with rate
///    ρ(A − BK)^{2^k}: a closed loop at radius 1 − 10⁻⁶ costs about 25 doublings, not 10⁶
///    steps, which is why it stays usable near the unit circle.
/// 3. Up to three Newton (Hewer) corrections, each one Stein equation
///    (A − BK)ᵀ E (A − BK) − E + Res(X) = 0, polish X until the residual stops falling,
///    recovering the digits that doubling loses on ill-conditioned problems. They run only
///    when the relative residual exceeds 10⁻¹³·n: below it a correction (a complex Schur
///    form, half the solver's time at n = 20) was measured to gain nothing.
/// 4. The answer is checked, not assumed: ρ(A − BK) < 1 − [`UNIT_CIRCLE_MARGIN`], else an
///    error. When the iteration fails, the PBH test says whether (A, B) was not stabilizable.
pub fn dare_solve(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    s: Option<&DMatrix<f64>>,
) -> Result<DareSolution, DesignError> {
    dare_core(a, b, q, r, s, true, Kernels::Auto)
}

/// The dense kernels the doubling steps of [`dare_solve`] run on. The answer is the same
/// (the same iteration, the same checks); the time is not.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// nalgebra below [`FAER_FROM_N`], faer from it (in a build with faer, [`FAER_BUILT`]).
    Auto,
    /// nalgebra (matrixmultiply products, its LU): the cheaper set-up for small matrices.
    Nalgebra,
    /// faer (its blocked LU and SIMD products), sequential: faster on large matrices. Only
    /// in a build with the `faer` feature ([`FAER_BUILT`]); otherwise
    /// [`DesignError::KernelsNotBuilt`].
    Faer,
}

/// Whether this build has faer's kernels: flexdamp-design's `faer` feature, off by default.
/// The rig's models are of order 4–10, below [`FAER_FROM_N`], where nalgebra is the faster
/// set; faer and its kernels for four scalar types were a sixth of a fresh clone's build
/// (docs/benchmarks.md, "The build a newcomer waits for"), for designs of order 16 and up.
pub const FAER_BUILT: bool = cfg!(feature = "faer");

/// The order from which [`Kernels::Auto`] runs the doubling on faer: where faer's faster
/// products and LU outweigh its set-up and the copies in and out (measured by
/// `rig bench design`, both kernels at every n in one run; docs/benchmarks.md).
pub const FAER_FROM_N: usize = 16;

/// [`dare`] on the kernels given, for the benchmark that chose [`FAER_FROM_N`].
pub fn dare_with(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    s: Option<&DMatrix<f64>>,
    kernels: Kernels,
) -> Result<DMatrix<f64>, DesignError> {
    dare_core(a, b, q, r, s, false, kernels).map(|sol| sol.x)
}

/// [`dare_solve`] on the kernels given, for the benchmark that chose [`FAER_FROM_N`] and for
/// a user who wants one kernel set everywhere.
pub fn dare_solve_with(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    s: Option<&DMatrix<f64>>,
    kernels: Kernels,
) -> Result<DareSolution, DesignError> {
    dare_core(a, b, q, r, s, true, kernels)
}

/// The solver; with `want_poles == false` the closed loop is certified stable by a cheap
/// norm bound when it can be (see [`stability_bound`]) and `closed_loop_poles` stays empty.
fn dare_core(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    s: Option<&DMatrix<f64>>,
    want_poles: bool,
    kernels: Kernels,
) -> Result<DareSolution, DesignError> {
    let n = check::square("A", a)?;
    check::finite("A", a)?;
    let m = b.ncols();
    if m == 0 {
        return Err(DesignError::DimensionMismatch {
            name: "B",
            expected: (n, 1),
            found: b.shape(),
        });
    }
    check::matrix("B", b, (n, m))?;
    check::matrix("Q", q, (n, n))?;
    check::matrix("R", r, (m, m))?;
    let q = check::symmetric("Q", q)?;
    let r = check::symmetric("R", r)?;
    let s = match s {
        Some(s) => {
            check::matrix("S", s, (n, m))?;
            s.clone()
        }
        None => DMatrix::zeros(n, m),
    };

    // 1. Input scaling u = D ũ, D = diag(R)^{-1/2}.
    let mut dscale = nalgebra::DVector::<f64>::zeros(m);
    for i in 0..m {
        let rii = r[(i, i)];
        if !(rii > 0.0) {
            return Err(DesignError::SingularR {
                name: "R",
                rcond: 0.0,
            });
        }
        dscale[i] = 1.0 / rii.sqrt();
    }
    let bs = scale_columns(b, &dscale);
    let ss = scale_columns(&s, &dscale);
    let rs = DMatrix::from_fn(m, m, |i, j| r[(i, j)] * dscale[i] * dscale[j]);
    check::positive_definite("R", &rs)?;
    let chol = rs.clone().cholesky().ok_or(DesignError::SingularR {
        name: "R",
        rcond: 0.0,
    })?;

    // 2. Remove the cross term; G = B R⁻¹ Bᵀ = ZᵀZ with Z = L⁻¹ Bᵀ (exactly symmetric PSD).
    let l = chol.l();
    let z = l
        .solve_lower_triangular(&bs.transpose())
        .ok_or(DesignError::SingularR {
            name: "R",
            rcond: 0.0,
        })?;
    let zs = l
        .solve_lower_triangular(&ss.transpose())
        .ok_or(DesignError::SingularR {
            name: "R",
            rcond: 0.0,
        })?;
    let a_hat = a - z.transpose() * &zs;
    let q_hat = check::symmetrize(&(&q - zs.transpose() * &zs));
    let g0 = z.transpose() * &z;

    let on_faer = match kernels {
        Kernels::Auto => FAER_BUILT && n >= FAER_FROM_N,
        Kernels::Nalgebra => false,
        Kernels::Faer if !FAER_BUILT => {
            return Err(DesignError::KernelsNotBuilt { kernels: "faer" })
        }
        Kernels::Faer => true,
    };
    #[cfg(feature = "faer")]
    let sda = if on_faer {
        sda_faer(&a_hat, &g0, &q_hat)
    } else {
        sda(a_hat, g0, q_hat)
    };
    #[cfg(not(feature = "faer"))]
    let sda = {
        debug_assert!(!on_faer);
        sda(a_hat, g0, q_hat)
    };
    let (mut x, doubling_steps) = match sda {
        Some(v) => v,
        None => return Err(diagnose_failure(a, b)?),
    };

    // 3. Newton refinement.
    let mut eval = match Evaluation::new(a, &bs, &q, &rs, &ss, &x) {
        Ok(v) => v,
        Err(_) => return Err(diagnose_failure(a, b)?),
    };
    let newton_steps = newton_polish(a, &bs, &q, &rs, &ss, &mut x, &mut eval, 1e-13 * n as f64);

    // 4. Check the answer.
    let ac = a - &bs * &eval.k;
    let (poles, rho) = match (want_poles, stability_bound(&ac)) {
        (false, Some(bound)) if bound < 1.0 - UNIT_CIRCLE_MARGIN => (Vec::new(), bound),
        _ => {
            let poles = check::eigenvalues(&ac)?;
            let rho = poles.iter().fold(0.0_f64, |acc, l| acc.max(l.norm()));
            (poles, rho)
        }
    };
    if !(rho < 1.0 - UNIT_CIRCLE_MARGIN) {
        let cause = diagnose_failure(a, b)?;
        if matches!(cause, DesignError::NotStabilizable { .. }) {
            return Err(cause);
        }
        return Err(DesignError::NoStabilizingSolution {
            reason: "the closed loop A − BK has eigenvalues on or too near the unit circle",
            spectral_radius: rho,
        });
    }
    if !(eval.relative_residual < 1e-8) {
        return Err(DesignError::NoStabilizingSolution {
            reason: "the Riccati residual could not be brought below 1e-8",
            spectral_radius: rho,
        });
    }
    let k = DMatrix::from_fn(m, n, |i, j| eval.k[(i, j)] * dscale[i]);
    Ok(DareSolution {
        x,
        k,
        closed_loop_poles: poles,
        spectral_radius: rho,
        relative_residual: eval.relative_residual,
        doubling_steps,
        newton_steps,
    })
}

/// The stabilizing solution of the same DARE for a symmetric **indefinite** but invertible R
/// (the H∞ Riccati equations, whose R carries −γ² blocks), with K = (BᵀXB + R)⁻¹(BᵀXA + Sᵀ).
/// R⁻¹ comes from an LU factor, and G = B R⁻¹ Bᵀ is then indefinite. The doubling of
/// [`dare_solve`] is not used: its iterates are the finite-horizon game's Riccati recursion,
/// which can pass through a conjugate point (I + GH singular) at some horizon 2ᵏ even when
/// the infinite-horizon stabilizing solution exists; it did so on half of the SLICOT cases.
/// The stable deflating subspace of the symplectic pencil comes instead from the matrix sign
/// function of its Cayley transform ([`sign_function_dare`]), then the same Newton polish.
/// Internal: the caller has checked shapes and finiteness.
pub(crate) fn dare_indefinite(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    s: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), DesignError> {
    let n = a.nrows();
    let m = b.ncols();
    let q = check::symmetrize(q);
    let r = check::symmetrize(r);
    // Scale by |R_ii|^{-1/2} where it is not zero: the same conditioning reason as dare_solve.
    let dscale = nalgebra::DVector::<f64>::from_fn(m, |i, _| {
        let rii = r[(i, i)].abs();
        if rii > 0.0 {
            1.0 / rii.sqrt()
        } else {
            1.0
        }
    });
    let bs = scale_columns(b, &dscale);
    let ss = scale_columns(s, &dscale);
    let rs = DMatrix::from_fn(m, m, |i, j| r[(i, j)] * dscale[i] * dscale[j]);
    let singular = DesignError::SingularR {
        name: "R",
        rcond: 0.0,
    };
    let lu = rs.clone().lu();
    let rinv_bt = lu.solve(&bs.transpose()).ok_or(singular.clone())?;
    let rinv_st = lu.solve(&ss.transpose()).ok_or(singular)?;
    let a_hat = a - &bs * &rinv_st;
    let g0 = check::symmetrize(&(&bs * &rinv_bt));
    let q_hat = check::symmetrize(&(&q - &ss * &rinv_st));
    let mut x =
        sign_function_dare(&a_hat, &g0, &q_hat).ok_or(DesignError::NoStabilizingSolution {
            reason:
                "the sign iteration failed: the pencil has eigenvalues on or near the unit circle",
            spectral_radius: f64::NAN,
        })?;
    let mut eval = Evaluation::new(a, &bs, &q, &rs, &ss, &x)?;
    newton_polish(a, &bs, &q, &rs, &ss, &mut x, &mut eval, 1e-15 * n as f64);
    let rho = check::spectral_radius(&(a - &bs * &eval.k))?;
    if !(rho < 1.0 - UNIT_CIRCLE_MARGIN) {
        return Err(DesignError::NoStabilizingSolution {
            reason: "the closed loop A − BK has eigenvalues on or too near the unit circle",
            spectral_radius: rho,
        });
    }
    if !(eval.relative_residual < 1e-8) {
        return Err(DesignError::NoStabilizingSolution {
            reason: "the Riccati residual could not be brought below 1e-8",
            spectral_radius: rho,
        });
    }
    let k = DMatrix::from_fn(m, n, |i, j| eval.k[(i, j)] * dscale[i]);
    Ok((x, k))
}

/// The stabilizing solution of X = Ĥ + ÂᵀX(I + GX)⁻¹Â from the symplectic pencil
/// L − λM, L = [Â 0; −Ĥ I], M = [I G; 0 Âᵀ], whose stable deflating subspace is the range of
/// [I; X]. The Cayley map s = (λ − 1)/(λ + 1) sends |λ| < 1 to Re s < 0, so with
/// 𝓗 = (L + M)⁻¹(L − M) the subspace is the kernel of sign(𝓗) + I (Roberts 1971, Gardiner &
/// Laub 1986). sign(𝓗) comes from Newton's iteration Z ← (Z/c + cZ⁻¹)/2 with determinant
/// scaling c = |det Z|^{1/2n}, and X from the least-squares solution of
/// [W₁₂; W₂₂] X = −[W₁₁; W₂₁], W = sign(𝓗) + I. `None` if a matrix on the way is singular or
/// the iteration does not converge (eigenvalues on or too near the unit circle).
fn sign_function_dare(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    h: &DMatrix<f64>,
) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let mut l = DMatrix::<f64>::zeros(2 * n, 2 * n);
    l.view_mut((0, 0), (n, n)).copy_from(a);
    l.view_mut((n, 0), (n, n)).copy_from(&-h);
    l.view_mut((n, n), (n, n)).fill_with_identity();
    let mut m = DMatrix::<f64>::zeros(2 * n, 2 * n);
    m.view_mut((0, 0), (n, n)).fill_with_identity();
    m.view_mut((0, n), (n, n)).copy_from(g);
    m.view_mut((n, n), (n, n)).copy_from(&a.transpose());
    let mut z = (&l + &m).lu().solve(&(&l - &m))?;
    let mut scaling = true;
    let mut converged = false;
    for _ in 0..100 {
        let lu = z.clone().lu();
        let zinv = lu.try_inverse()?;
        let c = if scaling {
            let u = z.clone().lu().u();
            let ln_det: f64 = (0..2 * n).map(|i| u[(i, i)].abs().ln()).sum();
            let c = (ln_det / (2 * n) as f64).exp();
            if c.is_finite() && c > 0.0 {
                c
            } else {
                1.0
            }
        } else {
            1.0
        };
        let next = (&z / c + &zinv * c) * 0.5;
        if !next.iter().all(|v| v.is_finite()) {
            return None;
        }
        let change = (&next - &z).norm() / next.norm().max(f64::MIN_POSITIVE);
        z = next;
        if change < 1e-2 {
            scaling = false; // near convergence the scaling would slow the quadratic phase
        }
        if change < 1e-13 {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    let w = z + DMatrix::<f64>::identity(2 * n, 2 * n);
    let mut lhs = DMatrix::<f64>::zeros(2 * n, n);
    lhs.copy_from(&w.view((0, n), (2 * n, n)));
    let rhs = -w.view((0, 0), (2 * n, n)).into_owned();
    let x = lhs.svd(true, true).solve(&rhs, 1e-14).ok()?;
    x.iter()
        .all(|v| v.is_finite())
        .then(|| check::symmetrize(&x))
}

/// An upper bound on ρ(M) from ρ(M) ≤ ‖M^(2^j)‖^(1/2^j), by normalized squarings until the
/// bound certifies ρ < 1 − margin (at most 12, i.e. 4096 steps of the recursion): a few matrix
/// products instead of a Schur decomposition. Rigorous (any norm bounds the spectral radius);
/// `None` if the powers overflow or vanish into denormals, in which case, as when the bound is
/// not conclusive, the caller computes eigenvalues.
fn stability_bound(m: &DMatrix<f64>) -> Option<f64> {
    let mut p = m.clone();
    let mut log_scale = 0.0; // ln of the factor divided out of p so far, per unit power
    let mut power = 1.0;
    let mut bound = f64::INFINITY;
    for _ in 0..12 {
        let norm = p.norm();
        if norm == 0.0 {
            return Some(0.0);
        }
        if !(norm.is_finite() && norm > 1e-250) {
            return None;
        }
        bound = bound.min((log_scale + norm.ln() / power).exp());
        if bound < 1.0 - UNIT_CIRCLE_MARGIN {
            break;
        }
        log_scale += norm.ln() / power;
        p /= norm;
        p = &p * &p;
        power *= 2.0;
    }
    Some(bound)
}

fn scale_columns(m: &DMatrix<f64>, d: &nalgebra::DVector<f64>) -> DMatrix<f64> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)] * d[j])
}

/// The structure-preserving doubling iteration; `None` when it breaks down (I + GH singular,
/// non-finite iterates, or no convergence), which happens when the symplectic pencil has
/// eigenvalues on the unit circle.
fn sda(
    mut ak: DMatrix<f64>,
    mut gk: DMatrix<f64>,
    mut hk: DMatrix<f64>,
) -> Option<(DMatrix<f64>, usize)> {
    let n = ak.nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    for step in 1..=64 {
        let w = &eye + &gk * &hk;
        let lu = w.lu();
        let v1 = lu.solve(&ak)?; // (I + GH)⁻¹ A
        let v2 = lu.solve(&gk)?; // (I + GH)⁻¹ G
        let h_next = check::symmetrize(&(&hk + ak.transpose() * &hk * &v1));
        let g_next = check::symmetrize(&(&gk + &ak * v2 * ak.transpose()));
        let a_next = &ak * v1;
        if !(h_next.iter().all(|v| v.is_finite()) && a_next.iter().all(|v| v.is_finite())) {
            return None;
        }

        let change = (&h_next - &hk).norm();
        let size = h_next.norm();
        hk = h_next;
        gk = g_next;
        ak = a_next;
        // The error of H after a step is about the square of the change in it (quadratic
        // convergence, error ~ ρ^(2^k)): a change of 1e-9 leaves ~1e-18. The caller checks the
        // residual and polishes by Newton if this ever falls short.
        if doubling_converged(change, size, ak.norm(), gk.norm()) {
            return Some((hk, step));
        }
    }
    None
}

/// The doubling's stopping rule, on the Frobenius norms of the change in H, of H, of Aₖ and
/// of Gₖ after a step: the change fell below 10⁻⁹ of H, or the next step would add about
/// Aₖᵀ H (I + G H)⁻¹ Aₖ, below 10⁻¹⁵ (one step in seven saved at n = 50), or Aₖ vanished.
fn doubling_converged(change: f64, size: f64, a_norm: f64, g_norm: f64) -> bool {
    change <= 1e-9 * size.max(f64::MIN_POSITIVE)
        || a_norm * a_norm * (1.0 + g_norm * size) <= 1e-15
        || a_norm <= f64::EPSILON * 1e-3
}

/// Up to three Newton (Hewer) corrections of `x` while its relative residual exceeds
/// `threshold`, each one Stein equation (A − BK)ᵀ E (A − BK) − E + Res(X) = 0, kept only if
/// the residual falls. Returns the corrections tried. Shared by [`dare_solve`] and
/// [`dare_indefinite`].
#[allow(clippy::too_many_arguments)]
fn newton_polish(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    s: &DMatrix<f64>,
    x: &mut DMatrix<f64>,
    eval: &mut Evaluation,
    threshold: f64,
) -> usize {
    let mut steps = 0;
    while steps < 3 && eval.relative_residual > threshold {
        let ac = a - b * &eval.k;
        let Ok(e) = super::dlyap(&ac.transpose(), &eval.residual) else {
            break;
        };
        let candidate = check::symmetrize(&(&*x + e));
        let Ok(next) = Evaluation::new(a, b, q, r, s, &candidate) else {
            break;
        };
        steps += 1;
        if next.relative_residual < eval.relative_residual {
            *x = candidate;
            *eval = next;
        } else {
            break;
        }
    }
    steps
}

/// [`sda`] on faer's kernels: the same steps, the same stopping rule.
#[cfg(feature = "faer")]
fn sda_faer(
    a0: &DMatrix<f64>,
    g0: &DMatrix<f64>,
    h0: &DMatrix<f64>,
) -> Option<(DMatrix<f64>, usize)> {
    use faer::linalg::solvers::Solve;
    use faer::Mat;
    let n = a0.nrows();
    let to_faer = |m: &DMatrix<f64>| Mat::<f64>::from_fn(n, n, |i, j| m[(i, j)]);
    let symmetrize = |m: Mat<f64>| Mat::<f64>::from_fn(n, n, |i, j| 0.5 * (m[(i, j)] + m[(j, i)]));
    let finite = |m: &Mat<f64>| (0..n).all(|j| (0..n).all(|i| m[(i, j)].is_finite()));
    let (mut ak, mut gk, mut hk) = (to_faer(a0), to_faer(g0), to_faer(h0));
    let eye = Mat::<f64>::identity(n, n);
    for step in 1..=64 {
        let w = &eye + &gk * &hk;
        let lu = w.partial_piv_lu();
        let v1 = lu.solve(&ak); // (I + GH)⁻¹ A
        let v2 = lu.solve(&gk); // (I + GH)⁻¹ G
        let h_next = symmetrize(&hk + ak.transpose() * (&hk * &v1));
        let g_next = symmetrize(&gk + &ak * (&v2 * ak.transpose()));
        let a_next = &ak * &v1;
        if !(finite(&h_next) && finite(&a_next)) {
            return None;
        }
        let change = (&h_next - &hk).norm_l2();
        let size = h_next.norm_l2();
        hk = h_next;
        gk = g_next;
        ak = a_next;
        if doubling_converged(change, size, ak.norm_l2(), gk.norm_l2()) {
            return Some((DMatrix::from_fn(n, n, |i, j| hk[(i, j)]), step));
        }
    }
    None
}

/// Residual and gain of a candidate X on the scaled problem.
struct Evaluation {
    k: DMatrix<f64>,
    residual: DMatrix<f64>,
    relative_residual: f64,
}

impl Evaluation {
    fn new(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        s: &DMatrix<f64>,
        x: &DMatrix<f64>,
    ) -> Result<Self, DesignError> {
        let xb = x * b;
        let rbar = check::symmetrize(&(r + b.transpose() * &xb));
        let rhs = xb.transpose() * a + s.transpose(); // BᵀXA + Sᵀ
        let k = rbar
            .clone()
            .cholesky()
            .map(|c| c.solve(&rhs))
            .or_else(|| rbar.clone().lu().solve(&rhs))
            .ok_or(DesignError::SingularR {
                name: "BᵀXB + R",
                rcond: 0.0,
            })?;
        let axa = a.transpose() * x * a;
        let residual = check::symmetrize(&(&axa - x - rhs.transpose() * &k + q));
        let denom = q.norm() + axa.norm() + x.norm();
        let relative_residual = residual.norm() / denom.max(f64::MIN_POSITIVE);
        if !relative_residual.is_finite() {
            return Err(DesignError::NoStabilizingSolution {
                reason: "the iteration produced non-finite values",
                spectral_radius: f64::NAN,
            });
        }
        Ok(Evaluation {
            k,
            residual,
            relative_residual,
        })
    }
}

/// Why no stabilizing solution was found: an uncontrollable mode outside the open unit disc
/// is the one cause the user can fix by the input matrix; otherwise the Hamiltonian-type
/// pencil has eigenvalues on the unit circle (an unobservable mode of (Q, A) on it, say).
fn diagnose_failure(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<DesignError, DesignError> {
    if let Some(l) = check::pbh_uncontrollable(a, b, 1.0 - UNIT_CIRCLE_MARGIN)? {
        return Ok(DesignError::NotStabilizable {
            re: l.re,
            im: l.im,
            magnitude: l.norm(),
        });
    }
    Ok(DesignError::NoStabilizingSolution {
        reason: "the doubling iteration broke down: the pencil has eigenvalues on the unit circle",
        spectral_radius: f64::NAN,
    })
}

/// Discrete LQR, as MATLAB's `dlqr(A, B, Q, R, N)`: the gain K of u[n] = −K x[n] minimizing
/// J = Σ x[n]ᵀQx[n] + u[n]ᵀRu[n] + 2 x[n]ᵀN u[n] subject to x[n+1] = A x[n] + B u[n];
/// K = (BᵀXB + R)⁻¹(BᵀXA + Nᵀ) with X from [`dare`]. Shapes: K is m × n.
///
/// ```
/// use nalgebra::dmatrix;
/// use flexdamp_design::dlqr;
/// let k = dlqr(&dmatrix![2.0], &dmatrix![1.0], &dmatrix![1.0], &dmatrix![1.0], None).unwrap();
/// let x = 2.0 + 5f64.sqrt();
/// assert!((k[(0, 0)] - 2.0 * x / (x + 1.0)).abs() < 1e-12);
/// ```
pub fn dlqr(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    n: Option<&DMatrix<f64>>,
) -> Result<DMatrix<f64>, DesignError> {
    dare_core(a, b, q, r, n, false, Kernels::Auto).map(|sol| sol.k)
}

/// Output-weighted discrete LQR (eq 8 of the paper), as MATLAB's `dlqry(A, B, C, D, Q, R)`:
/// minimizes J = Σ y[n]ᵀQy[n] + u[n]ᵀRu[n] with y = Cx + Du, which is [`dlqr`] with
/// Q̄ = CᵀQC, R̄ = R + DᵀQD, N̄ = CᵀQD. Shapes: C p × n, D p × m, Q p × p, R m × m.
///
/// ```
/// use nalgebra::dmatrix;
/// use flexdamp_design::{dlqr, dlqry};
/// let (a, b) = (dmatrix![1.0, 0.1; 0.0, 1.0], dmatrix![0.005; 0.1]);
/// let (c, d) = (dmatrix![1.0, 0.0], dmatrix![0.0]);
/// let k1 = dlqry(&a, &b, &c, &d, &dmatrix![10.0], &dmatrix![1.0]).unwrap();
/// let k2 = dlqr(&a, &b, &dmatrix![10.0, 0.0; 0.0, 0.0], &dmatrix![1.0], None).unwrap();
/// assert!((k1 - k2).norm() < 1e-10);
/// ```
pub fn dlqry(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, DesignError> {
    let n = check::square("A", a)?;
    let m = b.ncols();
    check::matrix("B", b, (n, m))?;
    let p = c.nrows();
    check::matrix("C", c, (p, n))?;
    check::matrix("D", d, (p, m))?;
    check::matrix("Q", q, (p, p))?;
    check::matrix("R", r, (m, m))?;
    let qs = check::symmetric("Q", q)?;
    let qbar = c.transpose() * &qs * c;
    let rbar = r + d.transpose() * &qs * d;
    let nbar = c.transpose() * &qs * d;
    dlqr(
        a,
        b,
        &check::symmetrize(&qbar),
        &check::symmetrize(&rbar),
        Some(&nbar),
    )
}
