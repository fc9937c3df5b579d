// Random test problems, shared by the design tests (included with `mod`).
#![allow(dead_code)]
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| {
        // Box–Muller
        let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
        let u2: f64 = rng.gen();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    })
}

/// A random A with spectral radius exactly `rho`.
pub fn with_radius(rng: &mut ChaCha8Rng, n: usize, rho: f64) -> DMatrix<f64> {
    let a = randn(rng, n, n);
    let r = flexdamp_design::spectral_radius(&a).unwrap();
    a * (rho / r)
}

pub fn spd(rng: &mut ChaCha8Rng, n: usize, floor: f64) -> DMatrix<f64> {
    let g = randn(rng, n, n);
    &g * g.transpose() / n as f64 + DMatrix::identity(n, n) * floor
}

pub fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    s: &DMatrix<f64>,
    x: &DMatrix<f64>,
) -> f64 {
    let axa = a.transpose() * x * a;
    let g = a.transpose() * x * b + s;
    let rb = b.transpose() * x * b + r;
    let res = &axa - x - &g * rb.lu().solve(&g.transpose()).unwrap() + q;
    res.norm() / (q.norm() + axa.norm() + x.norm())
}
