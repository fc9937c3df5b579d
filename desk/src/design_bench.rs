//! `rig bench design`: our design numerics timed beside scipy on the same problems, in one run.
//! (`rig bench latency` is in `latency_bench.rs`, `rig bench swap` in `swap_bench.rs`.)

use anyhow::{bail, Context, Result};
use flexdamp_design::{
    c2d_zoh, dare, dare_solve, dare_solve_with, dare_with, dlqr, spectral_radius, Kernels,
    FAER_BUILT, FAER_FROM_N,
};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use std::time::Instant;

struct Problem {
    name: String,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
}

fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| {
        let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
        let u2: f64 = rng.gen();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    })
}

/// Seeded problems: a lightly damped, slightly unstable plant (ρ(A) = 1.02, like a rigid-body
/// mode plus flexible modes), m = max(1, n/10) inputs, Q = C Cᵀ/n + 10⁻² I, R = I.
fn problems() -> Result<Vec<Problem>> {
    let mut rng = ChaCha8Rng::seed_from_u64(20261212);
    let mut out = Vec::new();
    for n in [4usize, 8, 12, 16, 20, 30, 40, 50, 100] {
        let m = (n / 10).max(1);
        let a0 = randn(&mut rng, n, n);
        let a = &a0 * (1.02 / spectral_radius(&a0)?);
        let b = randn(&mut rng, n, m);
        let c = randn(&mut rng, n, n);
        let q = &c * c.transpose() / n as f64 + DMatrix::identity(n, n) * 1e-2;
        let q = (&q + q.transpose()) * 0.5;
        let r = DMatrix::identity(m, m);
        out.push(Problem {
            name: format!("n{n}_m{m}"),
            a,
            b,
            q,
            r,
        });
    }
    Ok(out)
}

/// Median and minimum seconds per call, over as many calls as fit in `seconds`.
fn time<F: FnMut() -> Result<()>>(seconds: f64, mut f: F) -> Result<(f64, f64, usize)> {
    f()?;
    let mut samples = Vec::new();
    let start = Instant::now();
    while samples.len() < 3 || (start.elapsed().as_secs_f64() < seconds && samples.len() < 100_000)
    {
        let t = Instant::now();
        f()?;
        samples.push(t.elapsed().as_secs_f64());
    }
    samples.sort_by(|a, b| a.total_cmp(b));
    Ok((samples[samples.len() / 2], samples[0], samples.len()))
}

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect()
}

fn scipy_side(problems: &[Problem]) -> Result<Value> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tools/bench_scipy.py");
    let input = json!({
        "repeats": 0,
        "cases": problems.iter().map(|p| json!({
            "name": p.name, "a": rows(&p.a), "b": rows(&p.b), "q": rows(&p.q), "r": rows(&p.r), "s": null,
        })).collect::<Vec<_>>(),
    });
    let path = std::env::temp_dir().join(format!("rig-bench-design-{}.json", std::process::id()));
    std::fs::write(&path, serde_json::to_vec(&input)?)?;
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg(&path)
        .env("OPENBLAS_NUM_THREADS", "1")
        .env("OMP_NUM_THREADS", "1")
        .env("MKL_NUM_THREADS", "1")
        .output()
        .context("running python3 tools/bench_scipy.py (pip install -r tools/requirements.txt)");
    let _ = std::fs::remove_file(&path);
    let out = out?;
    if !out.status.success() {
        bail!(
            "tools/bench_scipy.py failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}

/// One kernel set's figure of a case, for the table.
fn kern(c: &Value, kernels: &str, key: &str) -> String {
    match c["dare_by_kernels"][kernels][key].as_f64() {
        Some(v) if key == "median_s" => format!("{:.1} µs", v * 1e6),
        Some(v) => format!("{v:.1e}"),
        None => "-".into(),
    }
}

/// `rig bench design`: times the design numerics on the problems (`only`: one of them) for
/// `seconds` each, beside scipy's with `with_scipy`.
pub fn design(as_json: bool, with_scipy: bool, seconds: f64, only: Option<&str>) -> Result<()> {
    let mut problems = problems()?;
    if let Some(name) = only {
        problems.retain(|p| p.name == name);
        if problems.is_empty() {
            bail!("--only {name}: no such problem (n4_m1, n8_m1, n12_m1, n16_m1, n20_m2, n30_m3, n40_m4, n50_m5, n100_m10)");
        }
    }
    let mut cases = Vec::new();
    let bar = if as_json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(problems.len() as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("dare {bar:40} {pos}/{len} problems {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    for p in &problems {
        bar.set_message(p.name.clone());
        bar.inc(1);
        let (dare_med, dare_min, calls) = time(seconds, || {
            dare(&p.a, &p.b, &p.q, &p.r, None)?;
            Ok(())
        })?;
        let sol = dare_solve(&p.a, &p.b, &p.q, &p.r, None)?;
        // Both kernel sets on the same problem, in the same run: what chose FAER_FROM_N.
        let mut kernels = serde_json::Map::new();
        // faer only in a build with it (flexdamp-design's `faer` feature).
        let sets: &[(&str, Kernels)] = if FAER_BUILT {
            &[("nalgebra", Kernels::Nalgebra), ("faer", Kernels::Faer)]
        } else {
            &[("nalgebra", Kernels::Nalgebra)]
        };
        for &(name, k) in sets {
            let (med, _, _) = time(seconds / 2.0, || {
                dare_with(&p.a, &p.b, &p.q, &p.r, None, k)?;
                Ok(())
            })?;
            let s = dare_solve_with(&p.a, &p.b, &p.q, &p.r, None, k)?;
            kernels.insert(
                name.into(),
                json!({"median_s": med, "rel_residual": s.relative_residual}),
            );
        }
        let (lqr_med, _, _) = time(seconds / 2.0, || {
            dlqr(&p.a, &p.b, &p.q, &p.r, None)?;
            Ok(())
        })?;
        let (c2d_med, _, _) = time(seconds / 2.0, || {
            c2d_zoh(&p.a, &p.b, 0.005)?;
            Ok(())
        })?;
        cases.push(json!({
            "name": p.name,
            "n": p.a.nrows(),
            "m": p.b.ncols(),
            "dare_median_s": dare_med,
            "dare_min_s": dare_min,
            "dare_calls": calls,
            "dare_rel_residual": sol.relative_residual,
            "dare_doubling_steps": sol.doubling_steps,
            "dare_kernels": if FAER_BUILT && p.a.nrows() >= FAER_FROM_N { "faer" } else { "nalgebra" },
            "dare_by_kernels": kernels,
            "dlqr_median_s": lqr_med,
            "c2d_zoh_median_s": c2d_med,
        }));
    }
    bar.set_message("scipy");
    let scipy = if with_scipy {
        Some(scipy_side(&problems)?)
    } else {
        None
    };
    bar.finish_and_clear();
    if let Some(s) = &scipy {
        for (c, sc) in cases
            .iter_mut()
            .zip(s["cases"].as_array().into_iter().flatten())
        {
            let ours = c["dare_median_s"].as_f64().unwrap_or(f64::NAN);
            let theirs = sc["median_s"].as_f64().unwrap_or(f64::NAN);
            c["scipy_dare_median_s"] = json!(theirs);
            c["scipy_rel_residual"] = sc["rel_residual"].clone();
            c["speedup"] = json!(theirs / ours);
            // Also by the fastest call of each side: on a VM that stalls at random, the
            // minimum is the cost of the code itself (timeit's advice), the median is not.
            let ours_min = c["dare_min_s"].as_f64().unwrap_or(f64::NAN);
            let theirs_min = sc["min_s"].as_f64().unwrap_or(f64::NAN);
            c["scipy_dare_min_s"] = json!(theirs_min);
            c["speedup_min"] = json!(theirs_min / ours_min);
        }
    }
    if as_json {
        let out = json!({
            "cases": cases,
            "faer_from_n": FAER_FROM_N,
            "faer_built": FAER_BUILT,
            "scipy_version": scipy.as_ref().map(|s| s["scipy_version"].clone()),
            "numpy_version": scipy.as_ref().map(|s| s["numpy_version"].clone()),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{:<9} {:>12} {:>12} {:>9} {:>9} {:>11} {:>11} {:>12} {:>12} {:>12} {:>12} {:>10} {:>10}",
        "problem",
        "dare",
        "scipy",
        "speedup",
        "(by min)",
        "resid",
        "scipy resid",
        "dlqr",
        "c2d_zoh",
        "nalgebra",
        "faer",
        "resid nal.",
        "resid faer"
    );
    for c in &cases {
        let us = |k: &str| {
            c[k].as_f64()
                .map(|v| format!("{:.1} µs", v * 1e6))
                .unwrap_or("-".into())
        };
        let sci = |k: &str| {
            c[k].as_f64()
                .map(|v| format!("{v:.1e}"))
                .unwrap_or("-".into())
        };
        let times = |k: &str| {
            c[k].as_f64()
                .map(|v| format!("{v:.1}×"))
                .unwrap_or("-".into())
        };
        println!(
            "{:<9} {:>12} {:>12} {:>9} {:>9} {:>11} {:>11} {:>12} {:>12} {:>12} {:>12} {:>10} {:>10}",
            c["name"].as_str().unwrap_or(""),
            us("dare_median_s"),
            us("scipy_dare_median_s"),
            times("speedup"),
            times("speedup_min"),
            sci("dare_rel_residual"),
            sci("scipy_rel_residual"),
            us("dlqr_median_s"),
            us("c2d_zoh_median_s"),
            kern(c, "nalgebra", "median_s"),
            kern(c, "faer", "median_s"),
            kern(c, "nalgebra", "rel_residual"),
            kern(c, "faer", "rel_residual"),
        );
    }
    if FAER_BUILT {
        println!("dare runs its doubling on faer from n = {FAER_FROM_N} (nalgebra below)");
    } else {
        println!(
            "dare runs its doubling on nalgebra at every n: this build has no faer (build with --features flexdamp-design/faer for faer from n = {FAER_FROM_N})"
        );
    }
    Ok(())
}
