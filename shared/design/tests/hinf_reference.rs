//! `hinf_norm` against SLICOT's AB13DD (committed vectors from tools/gen_hinf_reference.py,
//! through slycot), an implementation independent of ours: random stable systems up to
//! n = 10, lightly damped modes a frequency grid misses, and peaks at both band edges.

use flexdamp_design::hinf_norm;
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

#[test]
fn hinf_norm_matches_slicot_ab13dd() {
    let path = format!("{}/tests/data/hinf_slicot.json", env!("CARGO_MANIFEST_DIR"));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let cases = v["cases"].as_array().unwrap();
    assert!(cases.len() >= 10);
    for c in cases {
        let name = c["name"].as_str().unwrap();
        let (a, b, cm, d) = (
            matrix(&c["a"]),
            matrix(&c["b"]),
            matrix(&c["c"]),
            matrix(&c["d"]),
        );
        let want = c["norm"].as_f64().unwrap();
        let want_w = c["peak_rad_per_sample"].as_f64().unwrap();
        let (g, w) = hinf_norm(&a, &b, &cm, &d).unwrap_or_else(|e| panic!("{name}: {e}"));
        let rel = (g - want).abs() / want;
        println!(
            "{name}: {g:.12e} against {want:.12e} (rel {rel:.1e}), peak {w:.6} against {want_w:.6}"
        );
        assert!(
            rel <= 1e-6,
            "{name}: {g} against SLICOT's {want} (rel {rel:e})"
        );
        // Our value is attained at our frequency, so it is never above the true peak by more
        // than rounding: it is a lower bound.
        assert!(g <= want * (1.0 + 1e-9), "{name}: {g} above {want}");
        assert!(
            (w - want_w).abs() <= 1e-3 * (1.0 + want_w),
            "{name}: peak at {w}, SLICOT {want_w}"
        );
    }
}
