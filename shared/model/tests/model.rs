//! The physical model and the paper's designs on it (issue 2): Table 5, the mode-shape
//! closed forms, the tip mass, the output equations, and the paper's estimator.
#![allow(clippy::needless_range_loop)] // index loops mirror the matrix subscripts

use flexdamp_design::spectral_radius;
use flexdamp_model::config::RigConfig;
use flexdamp_model::physical::{clamped_free_roots, ModeShape, PhysicalModel};
use flexdamp_model::synthesis::DesignSet;
use nalgebra::DMatrix;

#[test]
fn table5_clamped_free_frequencies() {
    let cfg = RigConfig::paper();
    let m = PhysicalModel::new(&cfg, 4, 0.0).unwrap();
    println!(
        "Young's modulus chosen from the first mode: {:.6e} Pa",
        m.youngs_modulus_pa
    );
    let paper = [2.912, 18.249, 51.097, 100.130];
    for (f, p) in m.clamped_frequencies_hz.iter().zip(paper) {
        assert!(((f - p) / p).abs() <= 5e-4, "{f} Hz vs paper {p} Hz");
    }
    // Aluminium: 65–75 GPa.
    assert!(m.youngs_modulus_pa > 65e9 && m.youngs_modulus_pa < 75e9);
}

#[test]
fn characteristic_equation_roots() {
    let known = [
        1.875104068711961,
        4.694091132974175,
        7.854757438237613,
        10.99554073487547,
    ];
    let r = clamped_free_roots(8);
    for (b, k) in r.iter().zip(known) {
        assert!((b - k).abs() < 1e-12, "{b} vs {k}");
    }
    for b in r {
        assert!((b.cos() * b.cosh() + 1.0).abs() < 1e-12 * b.cosh());
    }
}

#[test]
fn mode_shapes_are_clamped_free_and_normalized() {
    for (k, beta) in clamped_free_roots(8).into_iter().enumerate() {
        let s = ModeShape::new(beta);
        assert!(s.phi(0.0).abs() < 1e-12);
        let h = 1e-5;
        assert!(
            ((s.phi(h) - s.phi(0.0)) / h).abs() < 1e-3 * beta,
            "φ'(0) ≠ 0"
        );
        let tip = if k % 2 == 0 { 2.0 } else { -2.0 };
        assert!((s.phi(1.0) - tip).abs() < 1e-9, "φ(1) = {}", s.phi(1.0));
    }
}

#[test]
fn mass_matrix_closed_forms_and_tip_mass() {
    let cfg = RigConfig::paper();
    let b = &cfg.beam;
    let m_beam = b.density_kg_m3 * b.width_m * b.thickness_m * b.length_m;
    assert!((m_beam - 0.358).abs() < 5e-4, "Table 1 mass: {m_beam}");
    let l = b.length_m;
    let m = PhysicalModel::new(&cfg, 8, 0.0).unwrap();
    let roots = clamped_free_roots(8);
    for k in 0..8 {
        // a_k = ρA L² ∫ ξ φ_k dξ = m L · 2/β_k²
        let expect = m_beam * l * 2.0 / (roots[k] * roots[k]);
        assert!(
            (m.coupling[k] - expect).abs() <= 1e-9 * expect.abs(),
            "a_{k}"
        );
        for j in 0..8 {
            let expect = if j == k { m_beam } else { 0.0 };
            assert!((m.mass[(k + 1, j + 1)] - expect).abs() < 1e-9, "M[{k},{j}]");
        }
    }
    // A tip mass lowers the first frequency (Rayleigh–Ritz, converging from above in modes).
    let f0 = PhysicalModel::new(&cfg, 4, 0.0)
        .unwrap()
        .locked_joint_frequencies_hz()[0];
    let mut last = f64::INFINITY;
    for modes in [1, 2, 4, 8] {
        let f = PhysicalModel::new(&cfg, modes, 0.1)
            .unwrap()
            .locked_joint_frequencies_hz()[0];
        assert!(f < f0 && f <= last + 1e-12, "{modes} modes: {f}");
        last = f;
    }
    // Point-mass-on-cantilever estimate: f ≈ f0 / √(1 + m_t / (0.2427 m_beam)).
    let approx = f0 / (1.0 + 0.1 / (0.2427 * m_beam)).sqrt();
    assert!((last - approx).abs() / approx < 0.02, "{last} vs {approx}");
}

#[test]
fn outputs_follow_eq_28() {
    let cfg = RigConfig::paper();
    let m = PhysicalModel::new(&cfg, 3, 0.03).unwrap();
    let ss = m.state_space();
    let n = 4;
    // For any state and input, y₂ = −[I_p, aᵀ] ẍ with ẍ the acceleration rows of A x + B u.
    let x = DMatrix::from_fn(2 * n, 1, |i, _| (i as f64 * 0.37).sin());
    let u = 1.3;
    let xdot = &ss.a * &x + &ss.b * u;
    let acc = xdot.view((n, 0), (n, 1));
    let mut tau = -m.payload_inertia_kg_m2 * acc[0];
    for k in 0..3 {
        tau -= m.coupling[k] * acc[k + 1];
    }
    let y = &ss.c * &x + &ss.d * u;
    assert!((y[1] - tau).abs() < 1e-12 * tau.abs().max(1.0));
    assert_eq!(y[0], x[0]);
    // The tip output reads the elastic deflection only.
    let tip = (&ss.c_tip * &x)[0];
    let expect: f64 = (0..3).map(|k| m.tip_shape[k] * x[k + 1]).sum();
    assert!((tip - expect).abs() < 1e-15);
}

#[test]
fn rejects_out_of_range_modes() {
    let cfg = RigConfig::paper();
    assert!(PhysicalModel::new(&cfg, 0, 0.0).is_err());
    assert!(PhysicalModel::new(&cfg, 9, 0.0).is_err());
    assert!(PhysicalModel::new(&cfg, 2, f64::NAN).is_err());
}

/// The paper's estimator: the error dynamics of the running recursion (eq 6) equal A − L C A,
/// and are stable for both of the paper's designs, for 1 and 3 design modes.
#[test]
fn paper_estimator_error_dynamics() {
    for modes in [1, 3] {
        let mut cfg = RigConfig::paper();
        cfg.model.modes = modes;
        let set = DesignSet::new(&cfg).unwrap();
        for d in [&set.lqr, &set.h2] {
            let m = &d.model;
            let nx = m.ad.nrows();
            // Run eq (6) with an arbitrary input on the design model, noise-free: the error
            // e = x − x̂ must evolve as e⁺ = (A − L C A) e.
            let mut x = DMatrix::from_fn(nx, 1, |i, _| 0.01 * (i as f64 + 1.0));
            let mut xh = DMatrix::zeros(nx, 1);
            let err_dyn = &m.ad - &d.l * &m.c * &m.ad;
            for step in 0..50 {
                let u = DMatrix::from_element(1, 1, (step as f64 * 0.3).sin());
                let e = &x - &xh;
                let x_next = &m.ad * &x + &m.bd * &u;
                let y_next = &m.c * &x_next + &m.d * &u;
                let pred = &m.ad * &xh + &m.bd * &u;
                xh = &pred + &d.l * (y_next - &m.c * &pred - &m.d * &u);
                x = x_next;
                let predicted = &err_dyn * e;
                assert!((&x - &xh - predicted).norm() < 1e-9 * (1.0 + x.norm()));
            }
            let rho = spectral_radius(&err_dyn).unwrap();
            assert!(
                rho < 1.0,
                "{} with {modes} modes: estimator ρ = {rho}",
                d.name
            );
            let r = d.report(&set.plant).unwrap();
            assert!(r.closed_loop_spectral_radius < 1.0);
        }
        // The H2 design is H2-optimal on its own plant: it must beat the LQR design there.
        let hl = set.lqr.report(&set.plant).unwrap().h2_norm;
        let hh = set.h2.report(&set.plant).unwrap().h2_norm;
        assert!(hh < hl, "H2 {hh} vs LQR {hl}");
    }
}

#[test]
fn a_design_closed_around_another_rig_model() {
    let cfg = RigConfig::paper();
    let rig = DesignSet::new(&cfg).unwrap();
    // On its own model: the separation principle, max(ρ(A − BK), ρ(A − LCA)).
    for d in [&rig.lqr, &rig.h2] {
        let m = &d.model;
        let sep = spectral_radius(&(&m.ad - &m.bd * &d.k))
            .unwrap()
            .max(spectral_radius(&(&m.ad - &d.l * &m.c * &m.ad)).unwrap());
        let on = d.spectral_radius_on(&rig.discrete).unwrap();
        assert!((on - sep).abs() < 1e-9, "{on} against {sep}");
    }
    for factor in [0.6, 0.8, 1.25] {
        let mut other = cfg.clone();
        other.beam.first_mode_hz *= factor;
        let d = DesignSet::new(&other).unwrap().h2;
        let rho = d.spectral_radius_on(&rig.discrete).unwrap();
        eprintln!("h2 for first mode ×{factor}: ρ on the rig's model {rho:.5}");
    }
}

#[test]
fn the_robust_preset_holds_its_level_and_is_stable_over_its_mass_range() {
    use flexdamp_model::physical::{PhysicalModel, PointMass};
    use flexdamp_model::synthesis::{hinf_design, DesignKind, DiscreteModel};
    let mut cfg = RigConfig::paper();
    cfg.model.modes = cfg.tuned.modes;
    cfg.h2 = cfg.tuned.h2.clone();
    let (d, r) = hinf_design(&cfg).unwrap();
    eprintln!(
        "hinf-robust: γ_opt {:.5}, designed at γ {:.5}, ‖T_zw‖∞ {:.5}, ‖T_ΔΔ‖∞ {:.4}",
        r.gamma_opt, r.gamma, r.closed_loop_norm, r.uncertainty_gain
    );
    assert_eq!(d.kind, DesignKind::Hinf);
    assert!(d.worst_case.is_some());
    let backoff = cfg.tuned.hinf.gamma_backoff;
    assert!((r.gamma / (r.gamma_opt * backoff) - 1.0).abs() < 1e-12);
    assert!(r.closed_loop_norm < r.gamma);
    // On the nominal model and on every added mass of the range (0–100 g, ξ as the truth's),
    // the controller running its own model keeps the loop stable.
    let own = d.spectral_radius_on(&d.model).unwrap();
    assert!(own < 1.0, "own model ρ = {own}");
    let ts = 1.0 / cfg.model.sample_rate_hz;
    for g in (0..=100).step_by(10) {
        let m = PhysicalModel::with_masses(
            &cfg,
            cfg.model.modes,
            &[
                PointMass {
                    mass_kg: cfg.truth.accelerometer_mass_kg,
                    position: 1.0,
                },
                PointMass {
                    mass_kg: g as f64 * 1e-3,
                    position: cfg.truth.added_mass_position,
                },
            ],
        )
        .unwrap();
        let dm = DiscreteModel::from_continuous(&m.state_space(), ts).unwrap();
        let rho = d.spectral_radius_on(&dm).unwrap();
        assert!(rho < 1.0, "{g} g: ρ = {rho}");
    }
    // The report closes the same loop on the H2 criterion: finite, stable.
    let set = DesignSet::new(&cfg).unwrap();
    let rep = d.report(&set.plant).unwrap();
    assert!(rep.closed_loop_spectral_radius < 1.0 && rep.h2_norm.is_finite());
}
