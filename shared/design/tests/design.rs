//! Acceptance tests of `flexdamp_design` (issue 2): closed forms, random problems, scipy
//! reference vectors, the benchmark collection, optimality, and every error variant.
#![allow(clippy::needless_range_loop)] // index loops mirror the matrix subscripts

mod common_rand;
use common_rand::*;
use flexdamp_design::*;
use nalgebra::{dmatrix, DMatrix};

fn close(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64) -> bool {
    (a - b).norm() <= tol * (1.0 + b.norm())
}

#[test]
fn c2d_double_integrator_closed_form() {
    for &t in &[1e-3, 5e-3, 0.1, 1.0, 3.0] {
        let (ad, bd) = c2d_zoh(&dmatrix![0.0, 1.0; 0.0, 0.0], &dmatrix![0.0; 1.0], t).unwrap();
        let ad_ref = dmatrix![1.0, t; 0.0, 1.0];
        let bd_ref = dmatrix![t * t / 2.0; t];
        assert!((ad - ad_ref).amax() < 1e-12, "A_d at T={t}");
        assert!((bd - bd_ref).amax() < 1e-12, "B_d at T={t}");
    }
}

#[test]
fn c2d_first_order_lag_closed_form() {
    // ẋ = −x/τ + (k/τ) u: A_d = e^{−T/τ}, B_d = k (1 − e^{−T/τ}).
    for &(tau, k, t) in &[
        (0.02, 3.0, 0.005),
        (1.0, 1.0, 0.1),
        (5e-4, 2.0, 1e-3),
        (10.0, 0.5, 2.0),
    ] {
        let (ad, bd) = c2d_zoh(&dmatrix![-1.0 / tau], &dmatrix![k / tau], t).unwrap();
        let e = (-t / tau).exp();
        assert!((ad[(0, 0)] - e).abs() < 1e-12);
        assert!((bd[(0, 0)] - k * (1.0 - e)).abs() < 1e-12);
    }
    // An undamped oscillator: A_d is the rotation by ωT.
    let w = 2.0 * std::f64::consts::PI * 3.0;
    let t = 0.005;
    let (ad, bd) = c2d_zoh(&dmatrix![0.0, 1.0; -w * w, 0.0], &dmatrix![0.0; 1.0], t).unwrap();
    let (s, c) = (w * t).sin_cos();
    assert!((ad.clone() - dmatrix![c, s / w; -w * s, c]).amax() < 1e-12);
    assert!((bd - dmatrix![(1.0 - c) / (w * w); s / w]).amax() < 1e-12);
}

#[test]
fn dlyap_residual_and_symmetry() {
    let mut g = rng(11);
    for n in [1, 2, 3, 5, 10, 40] {
        let a = with_radius(&mut g, n, 0.97);
        let q = spd(&mut g, n, 0.1);
        let x = dlyap(&a, &q).unwrap();
        let res = &a * &x * a.transpose() - &x + &q;
        assert!(
            res.norm() <= 1e-11 * x.norm(),
            "n={n}: {}",
            res.norm() / x.norm()
        );
        assert!((&x - x.transpose()).norm() == 0.0);
    }
    // Unstable but non-resonant A is fine too (MATLAB accepts it).
    let a = dmatrix![2.0, 0.0; 1.0, 0.3];
    let q = dmatrix![1.0, 0.2; 0.2, 1.0];
    let x = dlyap(&a, &q).unwrap();
    assert!((&a * &x * a.transpose() - &x + &q).norm() < 1e-12);
}

#[test]
fn h2_norm_matches_impulse_response_energy() {
    let mut g = rng(12);
    let (n, m, p) = (6, 2, 3);
    let a = with_radius(&mut g, n, 0.8);
    let b = randn(&mut g, n, m);
    let c = randn(&mut g, p, n);
    let d = randn(&mut g, p, m);
    let h = h2_norm(&a, &b, &c, &d).unwrap();
    // Σ_k ‖G_k‖_F²: G_0 = D, G_k = C A^{k-1} B.
    let mut sum = d.norm_squared();
    let mut ak = DMatrix::identity(n, n);
    for _ in 0..400 {
        sum += (&c * &ak * &b).norm_squared();
        ak = &ak * &a;
    }
    assert!((h * h - sum).abs() <= 1e-10 * sum, "{} vs {}", h * h, sum);
}

/// ≥ 50 random problems, n from 1 to 100, m ≥ 1, with and without S, some with open-loop
/// poles within 1e-4 of the unit circle: residual ≤ 1e-10 and a stable closed loop.
#[test]
fn dare_random_problems() {
    let mut g = rng(2024);
    let sizes = [
        1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80, 100,
    ];
    let mut count = 0;
    for (i, &n) in sizes.iter().cycle().take(54).enumerate() {
        let m = 1 + i % 3.min(n);
        let rho = match i % 3 {
            0 => 0.7,
            1 => 1.0 - 1e-4, // poles close to the unit circle
            _ => 1.3,
        };
        let a = with_radius(&mut g, n, rho);
        let b = randn(&mut g, n, m);
        let cq = randn(&mut g, n, n);
        let q = &cq * cq.transpose() / n as f64 + DMatrix::identity(n, n) * 1e-2;
        let r = spd(&mut g, m, 0.5);
        let s = if i % 2 == 0 {
            // Keep [Q S; Sᵀ R] ⪰ 0: S = Cᵀ D from a random output z = C x + D u.
            let cz = randn(&mut g, m, n) * 0.3;
            let dz = randn(&mut g, m, m) * 0.3;
            let q2 = &q + cz.transpose() * &cz;
            let r2 = &r + dz.transpose() * &dz;
            let s = cz.transpose() * &dz;
            Some((q2, r2, s))
        } else {
            None
        };
        let (q, r, s) = match s {
            Some((q2, r2, s)) => (q2, r2, s),
            None => (q, r, DMatrix::zeros(n, m)),
        };
        let sol = dare_solve(&a, &b, &q, &r, Some(&s))
            .unwrap_or_else(|e| panic!("case {i} (n={n}, m={m}, ρ={rho}): {e}"));
        let res = dare_residual(&a, &b, &q, &r, &s, &sol.x);
        assert!(res <= 1e-10, "case {i}: residual {res:e}");
        let ac = &a - &b * &sol.k;
        assert!(
            spectral_radius(&ac).unwrap() < 1.0,
            "case {i}: not stabilizing"
        );
        count += 1;
    }
    assert!(count >= 50);
}

#[test]
fn dare_badly_scaled_r() {
    let mut g = rng(7);
    let n = 6;
    let a = with_radius(&mut g, n, 1.1);
    let b = randn(&mut g, n, 2);
    let q = spd(&mut g, n, 0.1);
    let r = dmatrix![1e-8, 0.0; 0.0, 1e8];
    let s = DMatrix::zeros(n, 2);
    let sol = dare_solve(&a, &b, &q, &r, None).unwrap();
    assert!(dare_residual(&a, &b, &q, &r, &s, &sol.x) <= 1e-10);
    assert!(sol.spectral_radius < 1.0);
}

#[test]
fn dare_closed_loop_near_unit_circle() {
    // A lightly weighted, lightly damped mode: the closed loop stays within 1e-4 of the circle,
    // the regime where iterative solvers that step one sample at a time crawl.
    let th: f64 = 0.3;
    let rad = 1.0 - 1e-6;
    let a = dmatrix![rad * th.cos(), -rad * th.sin(); rad * th.sin(), rad * th.cos()];
    let b = dmatrix![0.0; 1.0];
    let q = DMatrix::identity(2, 2) * 1e-6;
    let r = dmatrix![1.0];
    let sol = dare_solve(&a, &b, &q, &r, None).unwrap();
    assert!(sol.spectral_radius < 1.0 && sol.spectral_radius > 1.0 - 1e-2);
    assert!(sol.relative_residual <= 1e-10, "{}", sol.relative_residual);
}

#[test]
fn dare_no_stabilizing_solution_is_an_error() {
    // Unobservable mode on the unit circle (Q = 0, A a rotation): no stabilizing X.
    let a = dmatrix![0.0, -1.0; 1.0, 0.0];
    let b = dmatrix![0.0; 1.0];
    let e = dare(&a, &b, &DMatrix::zeros(2, 2), &dmatrix![1.0], None).unwrap_err();
    assert!(
        matches!(e, DesignError::NoStabilizingSolution { .. }),
        "{e}"
    );
    // Uncontrollable unstable mode.
    let a = dmatrix![1.5, 0.0; 0.0, 0.5];
    let b = dmatrix![0.0; 1.0];
    let e = dare(&a, &b, &DMatrix::identity(2, 2), &dmatrix![1.0], None).unwrap_err();
    assert!(matches!(e, DesignError::NotStabilizable { .. }), "{e}");
}

/// The LQR cost of the optimal K beats ≥ 100 random perturbations of it.
#[test]
fn dlqr_is_optimal_against_perturbations() {
    let mut g = rng(99);
    for case in 0..4 {
        let n = 2 + case * 2;
        let m = 1 + case % 2;
        let a = with_radius(&mut g, n, 1.05);
        let b = randn(&mut g, n, m);
        let q = spd(&mut g, n, 0.1);
        let r = spd(&mut g, m, 0.5);
        let k = dlqr(&a, &b, &q, &r, None).unwrap();
        // J(K) = trace(P), (A − BK)ᵀ P (A − BK) − P + Q + KᵀRK = 0 (cost from x0 ~ N(0, I)).
        let cost = |k: &DMatrix<f64>| -> f64 {
            let ac = &a - &b * k;
            if spectral_radius(&ac).unwrap() >= 1.0 {
                return f64::INFINITY;
            }
            dlyap(&ac.transpose(), &(&q + k.transpose() * &r * k))
                .unwrap()
                .trace()
        };
        let j0 = cost(&k);
        for _ in 0..100 {
            let dk = randn(&mut g, m, n) * (1e-3 * k.norm());
            let j = cost(&(&k + dk));
            assert!(j > j0, "case {case}: perturbed cost {j} ≤ optimal {j0}");
        }
    }
}

fn random_plant(g: &mut rand_chacha::ChaCha8Rng, n: usize) -> GeneralizedPlant {
    let (nw, nu, ny) = (3, 1, 2);
    let nz = 2;
    let a = with_radius(g, n, 1.02);
    let c1x = randn(g, nz, n);
    let mut c1 = DMatrix::zeros(nz + nu, n);
    c1.view_mut((0, 0), (nz, n)).copy_from(&c1x);
    let mut d12 = DMatrix::zeros(nz + nu, nu);
    d12[(nz, 0)] = 0.7;
    let b1x = randn(g, n, 1);
    let mut b1 = DMatrix::zeros(n, nw);
    b1.view_mut((0, 0), (n, 1)).copy_from(&b1x);
    let mut d21 = DMatrix::zeros(ny, nw);
    d21[(0, 1)] = 0.3;
    d21[(1, 2)] = 0.5;
    GeneralizedPlant {
        b2: randn(g, n, nu),
        c2: randn(g, ny, n),
        d11: DMatrix::zeros(nz + nu, nw),
        d22: DMatrix::zeros(ny, nu),
        a,
        b1,
        c1,
        d12,
        d21,
    }
}

/// The H2 norms of the designed K and L beat ≥ 100 random perturbations of each.
#[test]
fn h2syn_is_optimal_against_perturbations() {
    let mut g = rng(5);
    for n in [2, 4, 6] {
        let p = random_plant(&mut g, n);
        let d = h2syn(&p).unwrap();
        let sf = |k: &DMatrix<f64>| state_feedback_h2_norm(&p, k).unwrap_or(f64::INFINITY);
        let est = |l: &DMatrix<f64>| estimator_h2_norm(&p, l).unwrap_or(f64::INFINITY);
        assert!((sf(&d.k) - d.state_feedback_norm).abs() < 1e-12);
        for _ in 0..100 {
            let dk = randn(&mut g, d.k.nrows(), d.k.ncols()) * (1e-3 * d.k.norm());
            assert!(sf(&(&d.k + dk)) > d.state_feedback_norm);
            let dl = randn(&mut g, d.l.nrows(), d.l.ncols()) * (1e-3 * d.l.norm());
            assert!(est(&(&d.l + dl)) > d.estimator_norm);
        }
        assert!(d.closed_loop_norm.is_finite());
    }
}

/// The Kalman current gain from covariances equals the eq-19/20 gain with B₁ = [W½ 0],
/// D₂₁ = [0 V½]: two derivations of the same estimator.
#[test]
fn kalman_current_matches_paper_estimator_form() {
    let mut g = rng(3);
    let n = 4;
    let a = with_radius(&mut g, n, 0.99);
    let c = randn(&mut g, 2, n);
    let wh = randn(&mut g, n, n) * 0.5;
    let vh = dmatrix![0.3, 0.0; 0.1, 0.2];
    let w = &wh * wh.transpose();
    let v = &vh * vh.transpose();
    let l1 = kalman_current(&a, &c, &w, &v).unwrap();
    let mut b1 = DMatrix::zeros(n, n + 2);
    b1.view_mut((0, 0), (n, n)).copy_from(&wh);
    let mut d21 = DMatrix::zeros(2, n + 2);
    d21.view_mut((0, n), (2, 2)).copy_from(&vh);
    let l2 = h2_estimator(&a, &b1, &c, &d21).unwrap();
    assert!(close(&l1, &l2, 1e-9), "{l1} vs {l2}");
    // Classic form: L = P Cᵀ (C P Cᵀ + V)⁻¹ with P the prior covariance, P = dare(Aᵀ, Cᵀ, W, V).
    let p = dare(&a.transpose(), &c.transpose(), &w, &v, None).unwrap();
    let l3 = &p * c.transpose() * (&c * &p * c.transpose() + &v).try_inverse().unwrap();
    assert!(close(&l1, &l3, 1e-9), "{l1} vs {l3}");
    assert!(spectral_radius(&estimator_error_dynamics(&a, &c, &l1)).unwrap() < 1.0);
}

// ---- every DesignError variant, provoked ----

#[test]
fn error_dimension_mismatch_names_the_matrix() {
    let e = dare(
        &DMatrix::identity(2, 2),
        &dmatrix![1.0; 0.0],
        &DMatrix::identity(2, 2),
        &dmatrix![1.0],
        Some(&dmatrix![1.0, 0.0]),
    )
    .unwrap_err();
    assert_eq!(
        e,
        DesignError::DimensionMismatch {
            name: "S",
            expected: (2, 1),
            found: (1, 2)
        }
    );
    assert!(e.to_string().contains("S") && e.to_string().contains("(2, 1)"));
    let e = c2d_zoh(&DMatrix::identity(2, 2), &dmatrix![1.0, 2.0, 3.0], 0.1).unwrap_err();
    assert!(matches!(
        e,
        DesignError::DimensionMismatch { name: "B", .. }
    ));
}

#[test]
fn error_non_finite() {
    let e = dlyap(&dmatrix![0.5, f64::NAN; 0.0, 0.1], &DMatrix::identity(2, 2)).unwrap_err();
    assert!(
        matches!(
            e,
            DesignError::NonFinite {
                name: "A",
                row: 0,
                col: 1,
                ..
            }
        ),
        "{e}"
    );
    let e = h2_norm(
        &dmatrix![0.5],
        &dmatrix![f64::INFINITY],
        &dmatrix![1.0],
        &dmatrix![0.0],
    )
    .unwrap_err();
    assert!(matches!(e, DesignError::NonFinite { name: "B", .. }));
}

#[test]
fn error_invalid_argument() {
    for ts in [0.0, -1.0, f64::NAN] {
        let e = c2d_zoh(&dmatrix![1.0], &dmatrix![1.0], ts).unwrap_err();
        assert!(matches!(e, DesignError::InvalidArgument { name: "ts", .. }));
    }
}

#[test]
fn error_not_symmetric() {
    let e = dare(
        &dmatrix![0.5, 0.0; 0.0, 0.5],
        &dmatrix![1.0; 1.0],
        &dmatrix![1.0, 0.5; 0.0, 1.0],
        &dmatrix![1.0],
        None,
    )
    .unwrap_err();
    assert!(
        matches!(e, DesignError::NotSymmetric { name: "Q", .. }),
        "{e}"
    );
}

#[test]
fn error_singular_r() {
    let a = DMatrix::identity(2, 2);
    let b = DMatrix::identity(2, 2);
    let q = DMatrix::identity(2, 2);
    for r in [
        dmatrix![1.0, 1.0; 1.0, 1.0],
        dmatrix![1.0, 0.0; 0.0, 0.0],
        dmatrix![1.0, 0.0; 0.0, -1.0],
    ] {
        let e = dare(&a, &b, &q, &r, None).unwrap_err();
        assert!(matches!(e, DesignError::SingularR { name: "R", .. }), "{e}");
    }
}

#[test]
fn error_not_stabilizable_and_not_detectable() {
    let a = dmatrix![1.2, 0.0; 0.0, 0.3];
    let e = dlqr(
        &a,
        &dmatrix![0.0; 1.0],
        &DMatrix::identity(2, 2),
        &dmatrix![1.0],
        None,
    )
    .unwrap_err();
    assert!(matches!(e, DesignError::NotStabilizable { .. }), "{e}");
    assert!(
        (matches!(e, DesignError::NotStabilizable { magnitude, .. } if (magnitude - 1.2).abs() < 1e-12))
    );
    let e = kalman_current(
        &a,
        &dmatrix![0.0, 1.0],
        &DMatrix::identity(2, 2),
        &dmatrix![1.0],
    )
    .unwrap_err();
    assert!(matches!(e, DesignError::NotDetectable { .. }), "{e}");
}

#[test]
fn error_no_unique_solution_and_unstable() {
    let e = dlyap(&dmatrix![1.0], &dmatrix![1.0]).unwrap_err();
    assert!(matches!(e, DesignError::NoUniqueSolution { .. }), "{e}");
    let e = dlyap(&dmatrix![2.0, 0.0; 0.0, 0.5], &DMatrix::identity(2, 2)).unwrap_err();
    assert!(matches!(e, DesignError::NoUniqueSolution { .. }), "{e}");
    let e = h2_norm(
        &dmatrix![1.1],
        &dmatrix![1.0],
        &dmatrix![1.0],
        &dmatrix![0.0],
    )
    .unwrap_err();
    assert!(matches!(e, DesignError::Unstable { .. }));
}

// NoConvergence is provoked in shared/src/design/check.rs (`schur_iteration_bound_gives_no_convergence`),
// where the iteration bound can be set.

/// The doubling on faer's kernels and on nalgebra's is the same iteration: the same X to
/// rounding, the same number of steps, on either side of FAER_FROM_N, unstable plants with
/// cross terms included.
#[cfg(feature = "faer")]
#[test]
fn dare_on_faer_and_on_nalgebra_agree() {
    let mut g = rng(20261217);
    for (n, m) in [(3usize, 1usize), (12, 2), (FAER_FROM_N, 3), (60, 6)] {
        let a = with_radius(&mut g, n, 1.05);
        let b = randn(&mut g, n, m);
        let q = spd(&mut g, n, 1e-2);
        let r = spd(&mut g, m, 1e-1);
        let s = randn(&mut g, n, m) * 0.01;
        let on = |k| dare_solve_with(&a, &b, &q, &r, Some(&s), k).unwrap();
        let (x_n, x_f) = (on(Kernels::Nalgebra), on(Kernels::Faer));
        let rel = (&x_n.x - &x_f.x).norm() / x_n.x.norm();
        assert!(rel < 1e-10, "n = {n}: X differs by {rel:e}");
        assert_eq!(x_n.doubling_steps, x_f.doubling_steps, "n = {n}");
        assert!(
            x_f.relative_residual < 1e-12,
            "n = {n}: {}",
            x_f.relative_residual
        );
        // Auto takes faer from FAER_FROM_N: its answer is one of the two.
        let auto = dare(&a, &b, &q, &r, Some(&s)).unwrap();
        let want = if n >= FAER_FROM_N { &x_f.x } else { &x_n.x };
        assert!((&auto - want).norm() <= 1e-14 * want.norm(), "n = {n}");
    }
}

/// Without the `faer` feature, the faer kernels are refused by name and every order runs on
/// nalgebra (the answer is the same iteration's).
#[cfg(not(feature = "faer"))]
#[test]
fn without_faer_the_faer_kernels_are_refused_and_auto_runs_on_nalgebra() {
    const { assert!(!FAER_BUILT) };
    let mut g = rng(20261221);
    let n = FAER_FROM_N + 4;
    let a = with_radius(&mut g, n, 1.05);
    let b = randn(&mut g, n, 2);
    let q = spd(&mut g, n, 1e-2);
    let r = spd(&mut g, 2, 1e-1);
    let e = dare_solve_with(&a, &b, &q, &r, None, Kernels::Faer).unwrap_err();
    assert_eq!(e, DesignError::KernelsNotBuilt { kernels: "faer" });
    assert!(
        e.to_string().contains("--features flexdamp-design/faer"),
        "{e}"
    );
    let auto = dare(&a, &b, &q, &r, None).unwrap();
    let on_nalgebra = dare_solve_with(&a, &b, &q, &r, None, Kernels::Nalgebra).unwrap();
    assert_eq!(auto, on_nalgebra.x);
}
