//! Discrete-time H∞ output-feedback synthesis on a [`GeneralizedPlant`] (MATLAB's `hinfsyn`
//! for a sampled plant), by the two-Riccati route of Green & Limebeer (Linear Robust Control,
//! 1995, Ch. 11), written out here as the code runs it.
//!
//! For the plant with D₂₂ = 0 (D₂₂ is put back by a loop transformation at the end):
//! 1. **Full information.** X solves the DARE of the game with v = [w; u], B̄ = [B₁ B₂],
//!    D̄ = [D₁₁ D₁₂], Q = C₁ᵀC₁, S = C₁ᵀD̄ and the indefinite R̄ = D̄ᵀD̄ − diag(γ²I, 0).
//!    With M = R̄ + B̄ᵀXB̄ and F = −M⁻¹(B̄ᵀXA + D̄ᵀC₁), every trajectory satisfies
//!    ‖z‖² − γ²‖w‖² + Δ(xᵀXx) = (v − Fx)ᵀM(v − Fx). The conditions: X ≥ 0 stabilizing,
//!    M₂₂ > 0 and ∇ = M₁₁ − M₁₂M₂₂⁻¹M₂₁ < 0. Factoring M₂₂ = L_uL_uᵀ and −∇ = L_wL_wᵀ, the
//!    sum becomes ‖r‖² − ‖s‖² with r = L_uᵀ(u − F₂x + M₂₂⁻¹M₂₁(w − F₁x)) and
//!    s = L_wᵀ(w − F₁x): ‖T_zw‖∞ < γ exactly when ‖T_rs‖∞ < 1.
//! 2. **Output estimation.** In s the plant is x⁺ = A_t x + B_t s + B₂u, y = C_t x + D_t s,
//!    with A_t = A + B₁F₁, B_t = B₁L_w⁻ᵀ, C_t = C₂ + D₂₁F₁, D_t = D₂₁L_w⁻ᵀ, and
//!    r = L_uᵀu − (C_e x + D_e s) with C_e = L_uᵀF₂, D_e = −L_u⁻¹M₂₁L_w⁻ᵀ. Choosing u makes
//!    this an a-posteriori H∞ filtering problem at level 1; its Riccati equation is the dual
//!    of step 1's: Z solves the DARE of (A_tᵀ, C̄ᵀ) with C̄ = [C_e; C_t], D̄ = [D_e; D_t],
//!    Q = B_tB_tᵀ, S = B_tD̄ᵀ, R = D̄D̄ᵀ − diag(I, 0). The conditions: Z ≥ 0 stabilizing,
//!    N₂₂ > 0 and N₁₁ − N₁₂N₂₂⁻¹N₂₁ < 0 for N = R + C̄ZC̄ᵀ. The coupling of the two Riccati
//!    equations (ρ(XY) < γ² in continuous time) is built into Z, which is solved on the plant
//!    that step 1 transformed.
//! 3. **The central controller**, an observer that also estimates the worst-case disturbance:
//!    with ν = y − C_t x̄ (x̄ the prediction; C_t, not C₂, because the worst-case disturbance
//!    F₁x̄ is expected in the measurement too), x̂ = x̄ + L ν, ŝ = D_tᵀN₂₂⁻¹ν,
//!    u = F₂x̂ − M₂₂⁻¹M₂₁L_w⁻ᵀŝ and x̄⁺ = A x̂ + B₂u + B₁ŵ, ŵ = F₁x̂ + L_w⁻ᵀŝ, where
//!    L = ZC_tᵀN₂₂⁻¹. The LQG/H2 observer-based controller is the case ŵ = 0.
//! 4. **Checked, not assumed**: the closed loop with the plant (D₂₂ included) must be stable
//!    with ‖T_zw‖∞ < γ by [`hinf_norm`]; otherwise an error.
//!
//! Why not the bilinear map to continuous time and back: the map makes D₁₁ and D₂₂ non-zero
//! for every plant, and the continuous formulas with D₁₁ ≠ 0 need the loop-shifting of
//! Safonov, Limebeer & Chiang (1989); the discrete game handles D₁₁ inside R̄ directly, on
//! the same doubling solver as every other DARE here.

use crate::check;
use crate::riccati::dare_indefinite;
use crate::{hinf_norm, DesignError, GeneralizedPlant};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// The relative width of the bracket on γ at which [`hinfsyn`] stops: the γ it returns is
/// within 0.2 % of the optimum (feasible at γ, infeasible at γ / 1.002).
pub const HINFSYN_TOLERANCE: f64 = 2e-3;

/// An H∞ controller xₖ⁺ = ak·xₖ + bk·y, u = ck·xₖ + dk·y with ‖T_zw‖∞ < γ, and the same
/// controller in observer form.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HinfDesign {
    /// The controller's state matrix A_K.
    pub ak: DMatrix<f64>,
    /// The controller's input matrix B_K (from the measurements y).
    pub bk: DMatrix<f64>,
    /// The controller's output matrix C_K (to the control u).
    pub ck: DMatrix<f64>,
    /// The controller's feedthrough D_K from y to u.
    pub dk: DMatrix<f64>,
    /// The level the controller was designed for.
    pub gamma: f64,
    /// ‖T_zw‖∞ of the closed loop, measured (< γ).
    pub closed_loop_norm: f64,
    /// The same controller as an observer (step 3 of the module's method).
    pub observer: HinfObserver,
}

/// The central controller as an observer of x and of the worst-case disturbance, for
/// ỹ = y − D₂₂u (the controller subtracts D₂₂u itself, as the paper's estimator does):
///
/// ```text
/// x̄ = A x̂⁻ + B₂ u⁻ + d̂⁻          (prediction; ⁻ = the previous sample)
/// ν = ỹ − C₂ x̄ − E x̄              (innovation)
/// x̂ = x̄ + L ν                     (current estimate)
/// u = −K x̂ + K_ν ν
/// d̂ = W x̂ + V ν                   (B₁ times the estimated worst-case disturbance)
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HinfObserver {
    /// nu × n: −F₂.
    pub k: DMatrix<f64>,
    /// n × ny.
    pub l: DMatrix<f64>,
    /// nu × ny.
    pub k_nu: DMatrix<f64>,
    /// n × n: B₁F₁.
    pub w: DMatrix<f64>,
    /// n × ny: B₁L_w⁻ᵀD_tᵀN₂₂⁻¹.
    pub v: DMatrix<f64>,
    /// ny × n: D₂₁F₁, the worst-case disturbance's expected share of the measurement.
    pub e: DMatrix<f64>,
}

/// `hinfsyn(P, ny, nu)`: the H∞ controller of the smallest γ, found by bisection on
/// [`hinfsyn_gamma`] to within [`HINFSYN_TOLERANCE`] of the optimum. Requires D₁₂ of full
/// column rank and D₂₁ of full row rank (the regular problem).
pub fn hinfsyn(plant: &GeneralizedPlant) -> Result<HinfDesign, DesignError> {
    regular(plant)?;
    // A feasible level: from a scale of the plant's gains, doubling until feasible.
    let scale = [&plant.d11, &plant.c1, &plant.b1]
        .iter()
        .map(|m| m.norm())
        .fold(1.0_f64, f64::max);
    let mut hi = scale;
    let mut best = None;
    let mut lo = 0.0;
    for _ in 0..80 {
        match hinfsyn_gamma(plant, hi) {
            Ok(d) => {
                best = Some(d);
                break;
            }
            Err(DesignError::Infeasible { .. })
            | Err(DesignError::NoStabilizingSolution { .. }) => {
                lo = hi;
                hi *= 2.0;
            }
            Err(e) => return Err(e),
        }
    }
    let Some(mut best) = best else {
        return Err(DesignError::Infeasible {
            gamma: hi,
            condition: "no γ up to 2⁸⁰ times the plant's scale is feasible",
        });
    };
    if lo == 0.0 {
        // Halve down to an infeasible level.
        lo = hi;
        for _ in 0..80 {
            lo /= 2.0;
            match hinfsyn_gamma(plant, lo) {
                Ok(d) => {
                    best = d;
                    hi = lo;
                }
                Err(DesignError::Infeasible { .. })
                | Err(DesignError::NoStabilizingSolution { .. }) => break,
                Err(e) => return Err(e),
            }
        }
    }
    // Geometric bisection: the ratio hi/lo shrinks as its square root each step.
    while hi / lo > 1.0 + HINFSYN_TOLERANCE {
        let mid = (hi * lo).sqrt();
        match hinfsyn_gamma(plant, mid) {
            Ok(d) => {
                best = d;
                hi = mid;
            }
            Err(DesignError::Infeasible { .. })
            | Err(DesignError::NoStabilizingSolution { .. }) => lo = mid,
            Err(e) => return Err(e),
        }
    }
    Ok(best)
}

/// The central H∞ controller at level γ: ‖T_zw‖∞ < γ with a stable closed loop, or
/// [`DesignError::Infeasible`] when no stabilizing controller achieves γ (a Riccati
/// condition fails). The closed loop is measured before the design is returned.
pub fn hinfsyn_gamma(plant: &GeneralizedPlant, gamma: f64) -> Result<HinfDesign, DesignError> {
    if !(gamma.is_finite() && gamma > 0.0) {
        return Err(DesignError::InvalidArgument {
            name: "gamma",
            value: gamma,
            expected: "a finite level > 0",
        });
    }
    let (m1, m2, p2) = regular(plant)?;
    let infeasible = |condition| DesignError::Infeasible { gamma, condition };
    let (a, b1, b2) = (&plant.a, &plant.b1, &plant.b2);
    let (c1, c2, d11, d12, d21) = (&plant.c1, &plant.c2, &plant.d11, &plant.d12, &plant.d21);

    // 1. Full information.
    let bbar = hcat(b1, b2);
    let dbar = hcat(d11, d12);
    let mut rbar = dbar.transpose() * &dbar;
    for i in 0..m1 {
        rbar[(i, i)] -= gamma * gamma;
    }
    let q = c1.transpose() * c1;
    let s = c1.transpose() * &dbar;
    let (x, kx) = dare_indefinite(a, &bbar, &q, &rbar, &s)
        .map_err(|_| infeasible("the X Riccati equation has no stabilizing solution"))?;
    if !positive_semidefinite(&x) {
        return Err(infeasible("X is not positive semidefinite"));
    }
    let f = -kx;
    let f1 = f.rows(0, m1).into_owned();
    let f2 = f.rows(m1, m2).into_owned();
    let mm = check::symmetrize(&(&rbar + bbar.transpose() * &x * &bbar));
    let m11 = mm.view((0, 0), (m1, m1)).into_owned();
    let m21 = mm.view((m1, 0), (m2, m1)).into_owned();
    let m22 = mm.view((m1, m1), (m2, m2)).into_owned();
    let lu_chol = m22
        .clone()
        .cholesky()
        .ok_or(infeasible("BᵀXB + D₁₂ᵀD₁₂ is not positive definite"))?;
    let m22_inv_m21 = lu_chol.solve(&m21);
    let neg_nabla = check::symmetrize(&-(&m11 - m21.transpose() * &m22_inv_m21));
    let lw = neg_nabla
        .cholesky()
        .ok_or(infeasible(
            "γ²I − D₁₁ᵀD₁₁ − B₁ᵀXB₁ + … is not positive definite",
        ))?
        .l();
    let lu = lu_chol.l();
    // L_w⁻ᵀ, by the triangular solve Lwᵀ Y = I.
    let lw_inv_t = lw
        .transpose()
        .solve_upper_triangular(&DMatrix::identity(m1, m1))
        .ok_or(infeasible("the disturbance factor is singular"))?;

    // 2. Output estimation on the transformed plant.
    let at = a + b1 * &f1;
    let bt = b1 * &lw_inv_t;
    let ct = c2 + d21 * &f1;
    let dt = d21 * &lw_inv_t;
    let ce = lu.transpose() * &f2;
    let de = -(lu
        .solve_lower_triangular(&(&m21 * &lw_inv_t))
        .ok_or(infeasible("the control factor is singular"))?);
    let cbar = vcat(&ce, &ct);
    let dbar_f = vcat(&de, &dt);
    let mut rf = &dbar_f * dbar_f.transpose();
    for i in 0..m2 {
        rf[(i, i)] -= 1.0;
    }
    let (z, _) = dare_indefinite(
        &at.transpose(),
        &cbar.transpose(),
        &(&bt * bt.transpose()),
        &rf,
        &(&bt * dbar_f.transpose()),
    )
    .map_err(|_| infeasible("the Z Riccati equation has no stabilizing solution"))?;
    if !positive_semidefinite(&z) {
        return Err(infeasible("Z is not positive semidefinite"));
    }
    let nn = check::symmetrize(&(&rf + &cbar * &z * cbar.transpose()));
    let n11 = nn.view((0, 0), (m2, m2)).into_owned();
    let n21 = nn.view((m2, 0), (p2, m2)).into_owned();
    let n22 = nn.view((m2, m2), (p2, p2)).into_owned();
    let n22_chol = n22
        .cholesky()
        .ok_or(infeasible("C_tZC_tᵀ + D_tD_tᵀ is not positive definite"))?;
    let schur = check::symmetrize(&(&n11 - n21.transpose() * n22_chol.solve(&n21)));
    if (-&schur).cholesky().is_none() {
        return Err(infeasible("the filter's estimation condition fails"));
    }

    // 3. The central controller, observer form (for ỹ = y − D₂₂u).
    let l = n22_chol.solve(&(&ct * &z)).transpose(); // Z C_tᵀ N₂₂⁻¹
    let ls = n22_chol.solve(&dt).transpose(); // D_tᵀ N₂₂⁻¹ (m1 × p2)
    let observer = HinfObserver {
        k: -&f2,
        k_nu: -(&m22_inv_m21 * &lw_inv_t * &ls),
        w: b1 * &f1,
        v: &bt * &ls,
        e: d21 * &f1,
        l,
    };
    let [ak, bk, ck, dk] = observer.controller(plant)?;
    let design = HinfDesign {
        ak,
        bk,
        ck,
        dk,
        gamma,
        closed_loop_norm: f64::NAN,
        observer,
    };

    // 4. Checked.
    let [acl, bcl, ccl, dcl] =
        closed_loop_general(plant, &design.ak, &design.bk, &design.ck, &design.dk)?;
    let norm = match hinf_norm(&acl, &bcl, &ccl, &dcl) {
        Ok((g, _)) => g,
        Err(DesignError::Unstable { .. }) => {
            return Err(infeasible(
                "the central controller does not stabilize the plant",
            ))
        }
        Err(e) => return Err(e),
    };
    if !(norm < gamma * (1.0 + 1e-9)) {
        return Err(infeasible(
            "the central controller misses γ (the Riccati solutions are too ill-conditioned this near the optimum)",
        ));
    }
    Ok(HinfDesign {
        closed_loop_norm: norm,
        ..design
    })
}

/// The observer form as a state-space controller from y (D₂₂ included), on the prediction
/// x̄ as its state: with ỹ = y − D₂₂u, C = C₂ + E, dₖ₀ = K_ν − K L, cₖ₀ = −K − dₖ₀C,
/// P = (A + W)L + V, aₖ₀ = A + W − P C + B₂cₖ₀, bₖ₀ = P + B₂dₖ₀; then the loop
/// u = cₖ₀x̄ + dₖ₀(y − D₂₂u) is solved with Ψ = (I + dₖ₀D₂₂)⁻¹.
impl HinfObserver {
    /// The observer-based controller (K, L, with W = V = E = 0 and K_ν = 0, is the LQG/H2 one)
    /// as [ak, bk, ck, dk] for `plant`'s A, B₂, C₂ and D₂₂; for comparing designs in one frame.
    pub fn controller(&self, plant: &GeneralizedPlant) -> Result<[DMatrix<f64>; 4], DesignError> {
        plant.validate()?;
        let n = plant.a.nrows();
        let (nu, ny) = (plant.b2.ncols(), plant.c2.nrows());
        check::matrix("K", &self.k, (nu, n))?;
        check::matrix("L", &self.l, (n, ny))?;
        check::matrix("K_nu", &self.k_nu, (nu, ny))?;
        check::matrix("W", &self.w, (n, n))?;
        check::matrix("V", &self.v, (n, ny))?;
        check::matrix("E", &self.e, (ny, n))?;
        observer_state_space(&plant.a, &plant.b2, &plant.c2, &plant.d22, self)
    }

    /// The plain observer-based controller u = −K x̂ with the current estimator gain L.
    pub fn lqg(k: &DMatrix<f64>, l: &DMatrix<f64>) -> Self {
        let (nu, n, ny) = (k.nrows(), k.ncols(), l.ncols());
        HinfObserver {
            k: k.clone(),
            l: l.clone(),
            k_nu: DMatrix::zeros(nu, ny),
            w: DMatrix::zeros(n, n),
            v: DMatrix::zeros(n, ny),
            e: DMatrix::zeros(ny, n),
        }
    }
}

fn observer_state_space(
    a: &DMatrix<f64>,
    b2: &DMatrix<f64>,
    c2: &DMatrix<f64>,
    d22: &DMatrix<f64>,
    o: &HinfObserver,
) -> Result<[DMatrix<f64>; 4], DesignError> {
    let c = c2 + &o.e;
    let dk0 = &o.k_nu - &o.k * &o.l;
    let ck0 = -&o.k - &dk0 * &c;
    let aw = a + &o.w;
    let p = &aw * &o.l + &o.v;
    let ak0 = &aw - &p * &c + b2 * &ck0;
    let bk0 = &p + b2 * &dk0;
    let nu = b2.ncols();
    let psi = (DMatrix::identity(nu, nu) + &dk0 * d22)
        .try_inverse()
        .ok_or(DesignError::SingularR {
            name: "I + DK·D22",
            rcond: 0.0,
        })?;
    let ck = &psi * &ck0;
    let dk = &psi * &dk0;
    let ak = &ak0 - &bk0 * d22 * &ck;
    let bk = &bk0 - &bk0 * d22 * &dk;
    Ok([ak, bk, ck, dk])
}

/// The closed loop of `plant` with the controller xₖ⁺ = ak xₖ + bk y, u = ck xₖ + dk y, in
/// the state (x, xₖ): its A, B, C, D from w to z. D₂₂ is the instantaneous u → y term.
pub fn closed_loop_general(
    plant: &GeneralizedPlant,
    ak: &DMatrix<f64>,
    bk: &DMatrix<f64>,
    ck: &DMatrix<f64>,
    dk: &DMatrix<f64>,
) -> Result<[DMatrix<f64>; 4], DesignError> {
    plant.validate()?;
    struct K<'a> {
        ak: &'a DMatrix<f64>,
        bk: &'a DMatrix<f64>,
        ck: &'a DMatrix<f64>,
        dk: &'a DMatrix<f64>,
    }
    let k = K { ak, bk, ck, dk };
    let n = plant.a.nrows();
    let nk = k.ak.nrows();
    let (nu, ny) = (plant.b2.ncols(), plant.c2.nrows());
    check::matrix("ak", k.ak, (nk, nk))?;
    check::matrix("bk", k.bk, (nk, ny))?;
    check::matrix("ck", k.ck, (nu, nk))?;
    check::matrix("dk", k.dk, (nu, ny))?;
    let phi = (DMatrix::identity(nu, nu) - k.dk * &plant.d22)
        .try_inverse()
        .ok_or(DesignError::SingularR {
            name: "I − DK·D22",
            rcond: 0.0,
        })?;
    // u = Ux x + Uk xk + Uw w.
    let ux = &phi * k.dk * &plant.c2;
    let uk = &phi * k.ck;
    let uw = &phi * k.dk * &plant.d21;
    let yx = &plant.c2 + &plant.d22 * &ux;
    let yk = &plant.d22 * &uk;
    let yw = &plant.d21 + &plant.d22 * &uw;
    let mut acl = DMatrix::zeros(n + nk, n + nk);
    acl.view_mut((0, 0), (n, n))
        .copy_from(&(&plant.a + &plant.b2 * &ux));
    acl.view_mut((0, n), (n, nk)).copy_from(&(&plant.b2 * &uk));
    acl.view_mut((n, 0), (nk, n)).copy_from(&(k.bk * &yx));
    acl.view_mut((n, n), (nk, nk))
        .copy_from(&(k.ak + k.bk * &yk));
    let bcl = vcat(&(&plant.b1 + &plant.b2 * &uw), &(k.bk * &yw));
    let ccl = hcat(&(&plant.c1 + &plant.d12 * &ux), &(&plant.d12 * &uk));
    let dcl = &plant.d11 + &plant.d12 * &uw;
    Ok([acl, bcl, ccl, dcl])
}

/// The regular problem's sizes (m₁, m₂, p₂), after checking D₁₂ has full column rank
/// and D₂₁ full row rank.
fn regular(plant: &GeneralizedPlant) -> Result<(usize, usize, usize), DesignError> {
    plant.validate()?;
    let d12 = &plant.d12;
    let d21 = &plant.d21;
    if d12.nrows() < d12.ncols() || full_rank_fails(&(d12.transpose() * d12)) {
        return Err(DesignError::SingularR {
            name: "D12ᵀD12 (D12 must have full column rank)",
            rcond: 0.0,
        });
    }
    if d21.ncols() < d21.nrows() || full_rank_fails(&(d21 * d21.transpose())) {
        return Err(DesignError::SingularR {
            name: "D21·D21ᵀ (D21 must have full row rank)",
            rcond: 0.0,
        });
    }
    Ok((plant.b1.ncols(), plant.b2.ncols(), plant.c2.nrows()))
}

fn full_rank_fails(gram: &DMatrix<f64>) -> bool {
    let e = check::symmetrize(gram).symmetric_eigenvalues();
    let max = e.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let min = e.iter().fold(f64::INFINITY, |m, v| m.min(*v));
    !(max > 0.0 && min > 1e-12 * max)
}

fn positive_semidefinite(x: &DMatrix<f64>) -> bool {
    let e = check::symmetrize(x).symmetric_eigenvalues();
    let max = e.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    e.iter().all(|v| *v >= -1e-9 * max.max(1e-300))
}

fn hcat(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(a.nrows(), a.ncols() + b.ncols());
    m.view_mut((0, 0), a.shape()).copy_from(a);
    m.view_mut((0, a.ncols()), b.shape()).copy_from(b);
    m
}

fn vcat(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(a.nrows() + b.nrows(), a.ncols());
    m.view_mut((0, 0), a.shape()).copy_from(a);
    m.view_mut((a.nrows(), 0), b.shape()).copy_from(b);
    m
}
