//! `hinfsyn` against SLICOT's SB10DD (committed cases from tools/gen_hinfsyn_reference.py,
//! through slycot): the optimal level γ of random discrete plants, unstable ones, D₁₁ ≠ 0 and
//! D₂₂ ≠ 0 among them, and the properties every H∞ design must have whatever the plant.

use flexdamp_design::{
    closed_loop_general, h2syn, hinf_norm, hinfsyn, hinfsyn_gamma, spectral_radius, DesignError,
    GeneralizedPlant, HinfObserver, HINFSYN_TOLERANCE,
};
use nalgebra::DMatrix;
use serde_json::Value;

fn matrix(v: &Value) -> DMatrix<f64> {
    let rows = v.as_array().expect("matrix rows");
    let nc = rows
        .first()
        .and_then(|r| r.as_array())
        .map_or(0, |r| r.len());
    DMatrix::from_fn(rows.len(), nc, |i, j| rows[i][j].as_f64().expect("number"))
}

fn cases() -> Vec<(String, GeneralizedPlant, f64)> {
    let path = format!(
        "{}/tests/data/hinfsyn_slicot.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let p = GeneralizedPlant {
                a: matrix(&c["a"]),
                b1: matrix(&c["b1"]),
                b2: matrix(&c["b2"]),
                c1: matrix(&c["c1"]),
                d11: matrix(&c["d11"]),
                d12: matrix(&c["d12"]),
                c2: matrix(&c["c2"]),
                d21: matrix(&c["d21"]),
                d22: matrix(&c["d22"]),
            };
            (
                c["name"].as_str().unwrap().to_string(),
                p,
                c["gamma_opt"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn the_optimal_level_matches_slicot_sb10dd() {
    let cases = cases();
    assert!(cases.len() >= 8);
    for (name, p, want) in cases {
        let d = hinfsyn(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
        let rel = d.gamma / want - 1.0;
        println!(
            "{name}: γ = {:.8} against SB10DD's {want:.8} ({rel:+.1e})",
            d.gamma
        );
        // Ours stops within HINFSYN_TOLERANCE above its optimum; SB10DD's bisection is to 1e-5.
        assert!(
            rel > -1e-4 && rel < HINFSYN_TOLERANCE + 1e-4,
            "{name}: γ {} against {want}",
            d.gamma
        );
    }
}

#[test]
fn every_design_is_stable_within_its_level_and_infeasible_one_percent_below() {
    for (name, p, _) in cases() {
        let d = hinfsyn(&p).unwrap();
        let [a, b, c, dd] = closed_loop_general(&p, &d.ak, &d.bk, &d.ck, &d.dk).unwrap();
        let rho = spectral_radius(&a).unwrap();
        assert!(rho < 1.0, "{name}: closed loop ρ = {rho}");
        let (norm, _) = hinf_norm(&a, &b, &c, &dd).unwrap();
        assert!(
            norm <= d.gamma,
            "{name}: ‖T_zw‖∞ = {norm} > γ = {}",
            d.gamma
        );
        assert!((norm - d.closed_loop_norm).abs() <= 1e-9 * norm);
        match hinfsyn_gamma(&p, 0.99 * d.gamma) {
            Err(DesignError::Infeasible { gamma, .. }) => {
                assert_eq!(gamma, 0.99 * d.gamma)
            }
            other => panic!("{name}: 0.99 γ gave {other:?}"),
        }
        let above = hinfsyn_gamma(&p, 1.01 * d.gamma)
            .unwrap_or_else(|e| panic!("{name}: 1.01 γ infeasible: {e}"));
        assert!(above.closed_loop_norm < 1.01 * d.gamma);
    }
}

/// γ is never worse than the H2 controller's closed-loop H∞ norm on the same plant: the H2
/// controller (u = −K x̂, current estimator L) is one of the controllers the H∞ optimum is
/// taken over, closed here around the same plant in the same frame.
#[test]
fn the_level_is_no_worse_than_the_h2_controllers() {
    for (name, mut p, _) in cases() {
        p.d22 = DMatrix::zeros(p.d22.nrows(), p.d22.ncols());
        let hinf = hinfsyn(&p).unwrap();
        let h2 = h2syn(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
        let [ak, bk, ck, dk] = HinfObserver::lqg(&h2.k, &h2.l).controller(&p).unwrap();
        let [a, b, c, d] = closed_loop_general(&p, &ak, &bk, &ck, &dk).unwrap();
        let Ok((h2_inf, _)) = hinf_norm(&a, &b, &c, &d) else {
            continue; // an H2 design that does not stabilize can be no bound
        };
        println!(
            "{name}: H∞ γ = {:.6}, the H2 loop's H∞ norm {h2_inf:.6}",
            hinf.gamma
        );
        assert!(hinf.gamma <= h2_inf * (1.0 + HINFSYN_TOLERANCE), "{name}");
    }
}

#[test]
fn bad_levels_and_singular_d12_are_refused_with_their_names() {
    let (_, p, _) = cases().remove(0);
    for g in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            hinfsyn_gamma(&p, g),
            Err(DesignError::InvalidArgument { name: "gamma", .. })
        ));
    }
    let mut q = p.clone();
    q.d12.fill(0.0);
    let e = hinfsyn(&q).unwrap_err();
    assert!(e.to_string().contains("D12"), "{e}");
    let mut q = p;
    q.d21.fill(0.0);
    let e = hinfsyn(&q).unwrap_err();
    assert!(e.to_string().contains("D21"), "{e}");
}
