//! `rig bench design`: our design numerics timed beside scipy on the same problems, in one run.

use anyhow::{bail, Context, Result};
use flexdamp_design::{c2d_zoh, dare, dare_solve, dlqr, spectral_radius};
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
    for n in [4usize, 8, 20, 50, 100] {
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

pub fn design(as_json: bool, with_scipy: bool, seconds: f64, only: Option<&str>) -> Result<()> {
    let mut problems = problems()?;
    if let Some(name) = only {
        problems.retain(|p| p.name == name);
        if problems.is_empty() {
            bail!("--only {name}: no such problem (n4_m1, n8_m1, n20_m2, n50_m5, n100_m10)");
        }
    }
    let mut cases = Vec::new();
    for p in &problems {
        let (dare_med, dare_min, calls) = time(seconds, || {
            dare(&p.a, &p.b, &p.q, &p.r, None)?;
            Ok(())
        })?;
        let sol = dare_solve(&p.a, &p.b, &p.q, &p.r, None)?;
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
            "dlqr_median_s": lqr_med,
            "c2d_zoh_median_s": c2d_med,
        }));
    }
    let scipy = if with_scipy {
        Some(scipy_side(&problems)?)
    } else {
        None
    };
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
        }
    }
    if as_json {
        let out = json!({
            "cases": cases,
            "scipy_version": scipy.as_ref().map(|s| s["scipy_version"].clone()),
            "numpy_version": scipy.as_ref().map(|s| s["numpy_version"].clone()),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{:<9} {:>12} {:>12} {:>9} {:>11} {:>11} {:>12} {:>12}",
        "problem", "dare", "scipy", "speedup", "resid", "scipy resid", "dlqr", "c2d_zoh"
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
        println!(
            "{:<9} {:>12} {:>12} {:>9} {:>11} {:>11} {:>12} {:>12}",
            c["name"].as_str().unwrap_or(""),
            us("dare_median_s"),
            us("scipy_dare_median_s"),
            c["speedup"]
                .as_f64()
                .map(|v| format!("{v:.1}×"))
                .unwrap_or("-".into()),
            sci("dare_rel_residual"),
            sci("scipy_rel_residual"),
            us("dlqr_median_s"),
            us("c2d_zoh_median_s"),
        );
    }
    Ok(())
}

/// Percentiles of a latency histogram (ns values), in µs.
fn percentiles(h: &hdrhistogram::Histogram<u64>) -> serde_json::Value {
    let us = |v: u64| v as f64 / 1e3;
    json!({
        "p50": us(h.value_at_quantile(0.5)),
        "p99": us(h.value_at_quantile(0.99)),
        "p999": us(h.value_at_quantile(0.999)),
        "max": us(h.max()),
        "count": h.len(),
    })
}

fn histogram() -> Result<hdrhistogram::Histogram<u64>> {
    Ok(hdrhistogram::Histogram::<u64>::new_with_bounds(
        1,
        60_000_000_000,
        3,
    )?)
}

/// `rig bench latency`: the pipeline's sensor→DAC latency beside, in the same run, a
/// single-process baseline running the same stages with no IPC, and the loop's own wake-up
/// jitter. All latencies count from the loop's deadline (the instant the inputs are converted).
pub fn latency(rate_hz: f64, seconds: f64, as_json: bool) -> Result<()> {
    use flexdamp_control::pipeline::{ActuatorStage, EstimatorStage, Loop, SensorStage};
    use flexdamp_msg::{source, ActuatorStatus, SensorSample};
    use flexdamp_runtime::ipc::{names, pubsub, Domain};
    let mut cfg = flexdamp_model::config::RigConfig::paper();
    cfg.model.sample_rate_hz = rate_hz;
    cfg.deployment.command_deadline_s = 1.5 / rate_hz;
    cfg.deployment.sim_rate_hz = cfg.deployment.sim_rate_hz.max(rate_hz);
    let tag = format!("bench{}_", std::process::id());
    let dir = std::env::temp_dir().join(format!("rig-{tag}"));
    cfg.deployment.prefix = tag;
    cfg.deployment.root_path = format!("{}/iox/", dir.display());
    cfg.validate()?;
    let design = flexdamp_sim::experiment::preset_design(&cfg, "h2-tuned")?;
    let period_ns = (1e9 / rate_hz).round() as u64;

    // (b) The single-process baseline: the same stages in the same order, no IPC.
    let mut base = histogram()?;
    let mut base_jitter = histogram()?;
    let start = flexdamp_runtime::rt::now_ns();
    let mut rig = flexdamp_sim::rig::SimRig::new(&cfg, 0.0, 1, start)?;
    let mut lp = Loop::new(
        SensorStage::new(&cfg),
        EstimatorStage::standalone(&cfg, Some(&design), 1)?,
        ActuatorStage::standalone(&cfg, 1),
    );
    let mut clock = flexdamp_runtime::rt::PeriodicClock::new(period_ns);
    let mut base_missed = 0u64;
    while flexdamp_runtime::rt::now_ns() < start + (seconds * 1e9) as u64 {
        let tick = clock.wait(start);
        let rec = lp.run_sample(&mut rig, tick.index, tick.deadline_ns, None);
        if rec.answer.is_some_and(|d| d.source == source::CONTROLLER) {
            let _ = base.record((flexdamp_runtime::rt::now_ns() - tick.deadline_ns).max(1));
        }
        let _ = base_jitter.record((tick.woke_ns - tick.deadline_ns).max(1));
        // The plant runs to the next deadline outside the measured span: the pipeline's
        // rig-sim does it in a process of its own.
        rig.advance_to(tick.deadline_ns + period_ns);
    }
    base_missed += clock.missed;

    // (a) The pipeline: four processes over iceoryx2.
    let mut launched = crate::launch::Launched::start(cfg.clone(), "h2-tuned", &dir)?;
    let dep = Domain::new(&cfg.deployment)?;
    let node = dep.node("bench-observer")?;
    let status = pubsub::<ActuatorStatus>(&node, names::ACTUATOR)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("subscriber: {e:?}"))?;
    let samples = pubsub::<SensorSample>(&node, names::SENSOR)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("subscriber: {e:?}"))?;
    let mut pipe = histogram()?;
    let mut jitter = histogram()?;
    let (mut last_seq, mut skipped, mut safe) = (None::<u64>, 0u64, 0u64);
    let t_end = std::time::Instant::now() + std::time::Duration::from_secs_f64(seconds + 0.5);
    let warmup = flexdamp_runtime::rt::now_ns() + 500_000_000;
    while std::time::Instant::now() < t_end {
        while let Ok(Some(s)) = samples.receive() {
            if s.t_sample_ns < warmup {
                continue;
            }
            let _ = jitter.record(s.t_woke_ns.saturating_sub(s.t_sample_ns).max(1));
            if let Some(l) = last_seq {
                skipped += s.seq.saturating_sub(l + 1);
            }
            last_seq = Some(s.seq);
        }
        while let Ok(Some(s)) = status.receive() {
            if s.t_sample_ns < warmup || s.seq == 0 {
                continue;
            }
            if s.source == source::CONTROLLER {
                let _ = pipe.record(s.t_dac_written_ns.saturating_sub(s.t_sample_ns).max(1));
            } else {
                safe += 1;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    launched.stop();
    let _ = std::fs::remove_dir_all(&dir);
    let p50 = |h: &hdrhistogram::Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1e3;
    let out = json!({
        "rate_hz": rate_hz,
        "seconds": seconds,
        "pipeline_us": percentiles(&pipe),
        "single_process_us": percentiles(&base),
        "wake_jitter_us": percentiles(&jitter),
        "single_process_wake_jitter_us": percentiles(&base_jitter),
        "deadline_misses": {
            "sensor_periods_skipped": skipped,
            "commands_late_safe_action": safe,
            "single_process_periods_skipped": base_missed,
        },
        "pipeline_minus_single_process_us": {
            "p50": p50(&pipe, 0.5) - p50(&base, 0.5),
            "p99": p50(&pipe, 0.99) - p50(&base, 0.99),
        },
    });
    if as_json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!("rate {rate_hz} Hz, {seconds} s each; latencies from the loop deadline (µs)");
    println!(
        "{:<28} {:>9} {:>9} {:>9} {:>9}",
        "", "p50", "p99", "p99.9", "max"
    );
    for (name, h) in [
        ("pipeline sensor→DAC", &pipe),
        ("single process, no IPC", &base),
        ("sensor-proc wake jitter", &jitter),
        ("baseline wake jitter", &base_jitter),
    ] {
        println!(
            "{:<28} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            name,
            p50(h, 0.5),
            p50(h, 0.99),
            p50(h, 0.999),
            h.max() as f64 / 1e3
        );
    }
    println!("deadline misses: {skipped} sensor periods skipped, {safe} late commands (safe action), baseline {base_missed} periods skipped");
    Ok(())
}
