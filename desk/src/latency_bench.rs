//! `rig bench latency`: the deployed pipeline's sensor→DAC latency beside, in the same run, a
//! single-process baseline running the same stages with no IPC. Both run as the deployment
//! says (the embedded one, or `--config FILE`): each process at its priority and CPU, memory
//! locked; the baseline at sensor-proc's. All latencies count from the loop's deadline (the
//! instant the inputs are converted); each hop of the pipeline is measured on its own.

use anyhow::{anyhow, Result};
use flexdamp_control::pipeline::{ActuatorStage, EstimatorStage, Loop, SensorStage};
use flexdamp_msg::{process_kind, source, ActuatorStatus, ControlCommand, Heartbeat, SensorSample};
use flexdamp_runtime::ipc::{names, subscriber_with_buffer, Domain, RECORDER_BUFFER};
use flexdamp_runtime::rt::{now_ns, PeriodicClock};
use hdrhistogram::Histogram;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// Percentiles of a latency histogram (ns values), in µs.
fn percentiles(h: &Histogram<u64>) -> Value {
    let us = |v: u64| v as f64 / 1e3;
    json!({
        "p50": us(h.value_at_quantile(0.5)),
        "p99": us(h.value_at_quantile(0.99)),
        "p999": us(h.value_at_quantile(0.999)),
        "max": us(h.max()),
        "count": h.len(),
    })
}

fn histogram() -> Result<Histogram<u64>> {
    Ok(Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?)
}

fn record(h: &mut Histogram<u64>, from_ns: u64, to_ns: u64) {
    if from_ns > 0 && to_ns >= from_ns {
        let _ = h.record((to_ns - from_ns).max(1));
    }
}

/// The hops of one sample through the pipeline.
struct Hops {
    wake: Histogram<u64>,
    acquire: Histogram<u64>,
    to_estimator: Histogram<u64>,
    estimate: Histogram<u64>,
    to_actuator: Histogram<u64>,
    write: Histogram<u64>,
}

impl Hops {
    fn new() -> Result<Self> {
        Ok(Hops {
            wake: histogram()?,
            acquire: histogram()?,
            to_estimator: histogram()?,
            estimate: histogram()?,
            to_actuator: histogram()?,
            write: histogram()?,
        })
    }

    fn json(&self) -> Value {
        json!({
            "deadline_to_wake": percentiles(&self.wake),
            "wake_to_sample_published": percentiles(&self.acquire),
            "published_to_estimator_received": percentiles(&self.to_estimator),
            "estimator_received_to_published": percentiles(&self.estimate),
            "estimator_published_to_actuator_received": percentiles(&self.to_actuator),
            "actuator_received_to_dac_written": percentiles(&self.write),
        })
    }

    fn rows(&self) -> [(&'static str, &Histogram<u64>); 6] {
        [
            ("  deadline → sensor wake", &self.wake),
            ("  wake → sample published", &self.acquire),
            ("  → estimator received", &self.to_estimator),
            ("  estimator computes", &self.estimate),
            ("  → actuator received", &self.to_actuator),
            ("  actuator → DAC written", &self.write),
        ]
    }
}

/// Runs `f` in a thread of its own at `priority` on `cpu` (the settings end with the thread).
fn placed_thread<T: Send + 'static>(
    lock_memory: bool,
    priority: i32,
    cpu: i32,
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<(T, Vec<String>)> {
    std::thread::spawn(move || {
        let report = flexdamp_runtime::rt::apply_realtime(lock_memory, priority, cpu);
        (f(), report.warnings)
    })
    .join()
    .map_err(|_| anyhow!("the baseline thread panicked"))
}

fn bar(hidden: bool, seconds: f64, what: &str) -> indicatif::ProgressBar {
    if hidden {
        return indicatif::ProgressBar::hidden();
    }
    let b = indicatif::ProgressBar::new((seconds * 10.0).round() as u64);
    b.set_style(
        indicatif::ProgressStyle::with_template("{msg:<24} {bar:40} {elapsed}/{duration}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b.set_message(what.to_string());
    b
}

pub fn latency(
    config: Option<&Path>,
    rate: Option<f64>,
    seconds: f64,
    as_json: bool,
) -> Result<()> {
    let dep = supervisor::deploy::Deployment::load(config)?;
    let base_dir = config
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| std::path::PathBuf::from("."));
    let mut cfg = dep.rig_config(&base_dir)?;
    if let Some(r) = rate {
        cfg.model.sample_rate_hz = r;
    }
    let rate_hz = cfg.model.sample_rate_hz;
    // The actuator's deadline and the simulation's step follow the loop's rate.
    cfg.deployment.command_deadline_s = cfg.deployment.command_deadline_s.min(1.5 / rate_hz);
    cfg.deployment.sim_rate_hz = cfg.deployment.sim_rate_hz.max(rate_hz);
    let tag = format!("bench{}_", std::process::id());
    let dir = std::env::temp_dir().join(format!("rig-{tag}"));
    cfg.deployment.prefix = tag;
    cfg.deployment.root_path = format!("{}/iox/", dir.display());
    cfg.validate()?;
    let design = flexdamp_model::presets::preset_design(&cfg, "h2-tuned")?;
    let period_ns = (1e9 / rate_hz).round() as u64;
    let placement: BTreeMap<String, supervisor::deploy::ProcessSpec> =
        ["rig-sim", "sensor-proc", "estimator-proc", "actuator-proc"]
            .iter()
            .map(|n| (n.to_string(), dep.spec(n).clone()))
            .collect();
    let lock = cfg.deployment.lock_memory;
    let (sensor_prio, sensor_cpu) = {
        let s = &placement["sensor-proc"];
        (s.priority, s.cpu)
    };

    // (b) The single-process baseline: the same stages in the same order, no IPC, at
    // sensor-proc's priority and CPU.
    let b = bar(as_json, seconds, "single process");
    let (baseline, warnings) = {
        let (cfg, design, b) = (cfg.clone(), design.clone(), b.clone());
        placed_thread(lock, sensor_prio, sensor_cpu, move || -> Result<_> {
            let mut base = histogram()?;
            let mut jitter = histogram()?;
            let start = now_ns();
            let mut rig = flexdamp_sim::rig::SimRig::new(&cfg, 0.0, 1, start)?;
            let mut lp = Loop::new(
                SensorStage::new(&cfg),
                EstimatorStage::standalone(&cfg, Some(&design), 1)?,
                ActuatorStage::standalone(&cfg, 1),
            );
            let mut clock = PeriodicClock::new(period_ns);
            let end = start + (seconds * 1e9) as u64;
            let mut shown = start;
            while now_ns() < end {
                let tick = clock.wait(start);
                let rec = lp.run_sample(&mut rig, tick.index, tick.deadline_ns, None);
                if rec.answer.is_some_and(|d| d.source == source::CONTROLLER) {
                    record(&mut base, tick.deadline_ns, now_ns());
                }
                record(&mut jitter, tick.deadline_ns, tick.woke_ns);
                // The plant runs to the next deadline outside the measured span: the
                // pipeline's rig-sim does it in a process of its own.
                rig.advance_to(tick.deadline_ns + period_ns);
                if tick.woke_ns > shown + 100_000_000 {
                    // Off the measured span too.
                    shown = tick.woke_ns;
                    b.set_position((tick.woke_ns - start) / 100_000_000);
                }
            }
            Ok((base, jitter, clock.missed))
        })?
    };
    b.finish_and_clear();
    let (base, base_jitter, base_missed) = baseline?;

    // (a) The pipeline: four processes over iceoryx2, placed as the deployment says.
    let placed = |name: &str| -> Vec<String> {
        placement
            .get(name)
            .map(supervisor::deploy::ProcessSpec::placement_args)
            .unwrap_or_default()
    };
    let mut launched = supervisor::launch::Launched::start(cfg.clone(), "h2-tuned", &dir, &placed)?;
    let ipc = Domain::new(&cfg.deployment)?;
    let node = ipc.node("bench-observer")?;
    let statuses =
        subscriber_with_buffer::<ActuatorStatus>(&node, names::ACTUATOR, RECORDER_BUFFER)?;
    let samples = subscriber_with_buffer::<SensorSample>(&node, names::SENSOR, RECORDER_BUFFER)?;
    let commands =
        subscriber_with_buffer::<ControlCommand>(&node, names::COMMAND, RECORDER_BUFFER)?;
    let heartbeats = subscriber_with_buffer::<Heartbeat>(&node, names::HEARTBEAT, RECORDER_BUFFER)?;
    // sensor-proc's reads that took the latch handshake: (at the warm-up's end, newest).
    let mut latch_reads: (Option<u64>, u64) = (None, 0);
    let mut pipe = histogram()?;
    let mut hops = Hops::new()?;
    let (mut last_seq, mut skipped, mut safe) = (None::<u64>, 0u64, 0u64);
    let mut sample_at: BTreeMap<u64, SensorSample> = BTreeMap::new();
    let mut command_at: BTreeMap<u64, ControlCommand> = BTreeMap::new();
    let warmup = now_ns() + 500_000_000;
    let end = warmup + (seconds * 1e9) as u64;
    let b = bar(as_json, seconds, "pipeline");
    while now_ns() < end + 100_000_000 {
        while let Ok(Some(s)) = samples.receive() {
            if s.t_sample_ns < warmup || s.t_sample_ns > end {
                continue;
            }
            record(&mut hops.wake, s.t_sample_ns, s.t_woke_ns);
            record(&mut hops.acquire, s.t_woke_ns, s.t_published_ns);
            if let Some(l) = last_seq {
                skipped += s.seq.saturating_sub(l + 1);
            }
            last_seq = Some(s.seq);
            sample_at.insert(s.seq, *s);
        }
        while let Ok(Some(c)) = commands.receive() {
            command_at.insert(c.seq, *c);
        }
        while let Ok(Some(h)) = heartbeats.receive() {
            if h.process == process_kind::SENSOR {
                if h.t_ns < warmup || latch_reads.0.is_none() {
                    latch_reads.0 = Some(h.refused);
                }
                if h.t_ns <= end {
                    latch_reads.1 = h.refused;
                }
            }
        }
        while let Ok(Some(st)) = statuses.receive() {
            if st.t_sample_ns < warmup || st.t_sample_ns > end || st.seq == 0 {
                continue;
            }
            if st.source != source::CONTROLLER {
                safe += 1;
                continue;
            }
            record(&mut pipe, st.t_sample_ns, st.t_dac_written_ns);
            record(&mut hops.write, st.t_received_ns, st.t_dac_written_ns);
            if let Some(c) = command_at.get(&st.seq) {
                record(&mut hops.estimate, c.t_received_ns, c.t_published_ns);
                record(&mut hops.to_actuator, c.t_published_ns, st.t_received_ns);
                if let Some(s) = sample_at.get(&st.seq) {
                    record(&mut hops.to_estimator, s.t_published_ns, c.t_received_ns);
                }
            }
        }
        // Only the newest second of samples and commands is kept for the join.
        if let Some(&newest) = sample_at.keys().next_back() {
            let keep = newest.saturating_sub((rate_hz as u64).max(1));
            sample_at = sample_at.split_off(&keep);
            command_at = command_at.split_off(&keep);
        }
        b.set_position(now_ns().saturating_sub(warmup) / 100_000_000);
        std::thread::sleep(Duration::from_millis(5));
    }
    b.finish_and_clear();
    let latch_reads = latch_reads.1.saturating_sub(latch_reads.0.unwrap_or(0));
    launched.stop();
    if std::env::var_os("RIG_BENCH_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    let q = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1e3;
    let out = json!({
        "rate_hz": rate_hz,
        "seconds": seconds,
        "deployment": config.map_or("embedded".to_string(), |p| p.display().to_string()),
        "placement": placement
            .iter()
            .map(|(n, s)| {
                let mut p = json!({"priority": s.priority, "cpu": s.cpu});
                if s.spin_us > 0.0 {
                    p["spin_us"] = json!(s.spin_us);
                    p["spin_lead_us"] = json!(s.spin_lead_us);
                }
                (n.clone(), p)
            })
            .collect::<serde_json::Map<_, _>>(),
        "lock_memory": lock,
        "baseline_warnings": warnings,
        "pipeline_us": percentiles(&pipe),
        "single_process_us": percentiles(&base),
        "hops_us": hops.json(),
        "wake_jitter_us": percentiles(&hops.wake),
        "single_process_wake_jitter_us": percentiles(&base_jitter),
        "deadline_misses": {
            "sensor_periods_skipped": skipped,
            "commands_late_safe_action": safe,
            "single_process_periods_skipped": base_missed,
        },
        // Registers missing at the deadline: sensor-proc took the latch handshake.
        "daq_latch_reads": latch_reads,
        "pipeline_minus_single_process_us": {
            "p50": q(&pipe, 0.5) - q(&base, 0.5),
            "p99": q(&pipe, 0.99) - q(&base, 0.99),
        },
    });
    if as_json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    for w in &warnings {
        println!("warning (baseline): {w}");
    }
    println!(
        "rate {rate_hz} Hz, {seconds} s each, deployment {}; latencies from the loop deadline (µs)",
        out["deployment"].as_str().unwrap_or("")
    );
    println!(
        "{:<32} {:>9} {:>9} {:>9} {:>9}",
        "", "p50", "p99", "p99.9", "max"
    );
    let row = |name: &str, h: &Histogram<u64>| {
        println!(
            "{:<32} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            name,
            q(h, 0.5),
            q(h, 0.99),
            q(h, 0.999),
            h.max() as f64 / 1e3
        );
    };
    row("pipeline sensor→DAC", &pipe);
    for (name, h) in hops.rows() {
        row(name, h);
    }
    row("single process, no IPC", &base);
    row("baseline wake jitter", &base_jitter);
    println!(
        "pipeline − single process: p50 {:+.1} µs, p99 {:+.1} µs",
        q(&pipe, 0.5) - q(&base, 0.5),
        q(&pipe, 0.99) - q(&base, 0.99)
    );
    println!("deadline misses: {skipped} sensor periods skipped, {safe} late commands (safe action), baseline {base_missed} periods skipped");
    println!("DAQ registers missing at the deadline (latch handshake instead): {latch_reads}");
    Ok(())
}
