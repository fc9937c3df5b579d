//! `dare` against scipy's `solve_discrete_are` (committed vectors from
//! tools/gen_dare_reference.py) and against the known answers of the DAREX benchmark
//! collection (Benner, Laub & Mehrmann; SLICOT BB02AD).

mod common_rand;
use common_rand::dare_residual;
use flexdamp_design::{dare_solve, DesignError};
use nalgebra::DMatrix;
use serde_json::Value;

fn matrix(v: &Value) -> DMatrix<f64> {
    let rows = v.as_array().expect("matrix rows");
    let nr = rows.len();
    let nc = rows
        .first()
        .and_then(|r| r.as_array())
        .map_or(0, |r| r.len());
    DMatrix::from_fn(nr, nc, |i, j| rows[i][j].as_f64().expect("number"))
}

struct Case {
    name: String,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
    s: Option<DMatrix<f64>>,
    x: DMatrix<f64>,
    exact: bool,
}

fn load(file: &str) -> Vec<Case> {
    let path = format!("{}/tests/data/{file}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let v: Value = serde_json::from_str(&text).unwrap();
    v["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| Case {
            name: c["name"].as_str().unwrap().to_string(),
            a: matrix(&c["a"]),
            b: matrix(&c["b"]),
            q: matrix(&c["q"]),
            r: matrix(&c["r"]),
            s: if c["s"].is_null() {
                None
            } else {
                Some(matrix(&c["s"]))
            },
            x: matrix(&c["x"]),
            exact: c.get("exact").and_then(|e| e.as_bool()).unwrap_or(false),
        })
        .collect()
}

fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / b.norm().max(f64::MIN_POSITIVE)
}

#[test]
fn dare_agrees_with_scipy() {
    let cases = load("dare_scipy.json");
    assert!(cases.len() >= 40);
    for c in &cases {
        let sol = dare_solve(&c.a, &c.b, &c.q, &c.r, c.s.as_ref())
            .unwrap_or_else(|e| panic!("{}: {e}", c.name));
        let err = rel(&sol.x, &c.x);
        let s =
            c.s.clone()
                .unwrap_or_else(|| DMatrix::zeros(c.b.nrows(), c.b.ncols()));
        let ours = dare_residual(&c.a, &c.b, &c.q, &c.r, &s, &sol.x);
        let theirs = dare_residual(&c.a, &c.b, &c.q, &c.r, &s, &c.x);
        assert!(ours <= 1e-10, "{}: residual {ours:e}", c.name);
        // Agreement to 1e-8 relative; where scipy's own residual shows its X is less accurate
        // than that, ours must be at least as accurate as scipy's.
        assert!(
            err <= 1e-8 || ours <= theirs,
            "{}: ‖X − X_scipy‖/‖X_scipy‖ = {err:e} (residual ours {ours:e}, scipy {theirs:e})",
            c.name
        );
    }
}

#[test]
fn dare_reproduces_the_darex_collection() {
    let cases = load("dare_benchmarks.json");
    let mut solved = 0;
    for c in &cases {
        let r_pd = c.r.clone().symmetric_eigenvalues().iter().all(|&v| v > 0.0);
        let res = dare_solve(&c.a, &c.b, &c.q, &c.r, c.s.as_ref());
        if !r_pd {
            // 1.1, 1.2 and 1.4 have a singular R: refused clearly, never answered wrongly.
            assert!(
                matches!(res, Err(DesignError::SingularR { .. })),
                "{}: expected SingularR, got {res:?}",
                c.name
            );
            continue;
        }
        let sol = res.unwrap_or_else(|e| panic!("{}: {e}", c.name));
        let err = rel(&sol.x, &c.x);
        // Exact answers: 1e-8 relative except where the problem itself is ill-conditioned
        // (closed loop within 1e-6 of the unit circle), where the residual must still be tiny.
        let tol = if sol.spectral_radius > 1.0 - 1e-6 {
            1e-6
        } else {
            1e-8
        };
        assert!(
            err <= tol,
            "{} (exact={}): rel error {err:e}",
            c.name,
            c.exact
        );
        assert!(
            sol.relative_residual <= 1e-10,
            "{}: residual {:e}",
            c.name,
            sol.relative_residual
        );
        solved += 1;
    }
    assert!(solved >= 30, "solved {solved}");
}
