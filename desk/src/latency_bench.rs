//! `rig bench latency`: the deployed pipeline's sensor→DAC latency beside, in the same run, a
//! single-process baseline running the same stages with no IPC. Both run as the deployment
//! says (the embedded one, or `--config FILE`): each process at its priority and CPU, memory
//! locked; the baseline at sensor-proc's. All latencies count from the loop's deadline (the
//! instant the inputs are converted); each hop of the pipeline is measured on its own.
//!
//! The pipeline is the deployment as `rig up` brings it up (the one bring-up path), in a
//! folder and prefix of its own. On EtherCAT (`--io ethercat:IFACE`, or `--ethercat` for a
//! simulated segment of its own), the bus is a hop of its own: the bridge reports each
//! exchange's times ([`BusExchange`]), from the instant or the DAC write to the frame back.

use anyhow::{anyhow, Result};
use flexdamp_control::pipeline::{ActuatorStage, EstimatorStage, Loop, SensorStage};
use flexdamp_model::config::RigIoKind;
use flexdamp_msg::operator::Request;
use flexdamp_msg::{ControlCommand, ExchangeKind, ProcessKind, SensorSample, Source};
use flexdamp_runtime::ipc::{services, subscriber_with_buffer, Domain, RECORDER_BUFFER};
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

/// The bus's hops, from the bridge's exchanges.
struct BusHops {
    /// Grid instant → its frame sent.
    grid_sent: Histogram<u64>,
    /// The grid frame's round trip.
    grid_rtt: Histogram<u64>,
    /// The DAC write → its frame sent.
    write_sent: Histogram<u64>,
    /// The write frame's round trip.
    write_rtt: Histogram<u64>,
    /// The loop's deadline → the command's frame back (it passed the EL4132).
    pipeline: Histogram<u64>,
    /// Exchanges that did not come back.
    lost: u64,
}

impl BusHops {
    fn new() -> Result<Self> {
        Ok(BusHops {
            grid_sent: histogram()?,
            grid_rtt: histogram()?,
            write_sent: histogram()?,
            write_rtt: histogram()?,
            pipeline: histogram()?,
            lost: 0,
        })
    }

    fn json(&self) -> Value {
        json!({
            "deadline_to_grid_frame_sent": percentiles(&self.grid_sent),
            "grid_frame_round_trip": percentiles(&self.grid_rtt),
            "dac_write_to_frame_sent": percentiles(&self.write_sent),
            "write_frame_round_trip": percentiles(&self.write_rtt),
            "deadline_to_command_frame_back": percentiles(&self.pipeline),
            "frames_lost": self.lost,
        })
    }

    fn rows(&self) -> [(&'static str, &Histogram<u64>); 5] {
        [
            ("  bus: deadline → grid frame sent", &self.grid_sent),
            ("  bus: grid frame round trip", &self.grid_rtt),
            ("  bus: DAC write → frame sent", &self.write_sent),
            ("  bus: write frame round trip", &self.write_rtt),
            ("pipeline sensor→terminal (frame back)", &self.pipeline),
        ]
    }
}

/// What `rig bench latency` is asked.
#[derive(Debug, Clone, Default)]
pub struct LatencyOptions<'a> {
    /// The deployment whose priorities, CPUs and memory locking are measured.
    pub config: Option<&'a Path>,
    /// The loop rate (Hz); default the deployment's.
    pub rate: Option<f64>,
    /// Seconds each side runs.
    pub seconds: f64,
    /// Print the report as JSON.
    pub json: bool,
    /// Where the loop's I/O is (default the deployment's `io`).
    pub io: Option<RigIoKind>,
    /// A simulated EtherCAT segment of the benchmark's own (a veth pair; root).
    pub ethercat: bool,
}

/// `rig bench latency`.
pub fn latency(o: &LatencyOptions) -> Result<()> {
    let (config, rate, seconds, as_json) = (o.config, o.rate, o.seconds, o.json);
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
    // The segment's pair first: the deployment names its MainDevice's end.
    let veth = if o.ethercat {
        Some(crate::veth::Veth::new("l")?)
    } else {
        None
    };
    if let Some(v) = &veth {
        cfg.deployment.io = RigIoKind::parse(&format!("ethercat:{}", v.a))?;
    } else if let Some(io) = &o.io {
        cfg.deployment.io = io.clone();
    }
    let on_bus = cfg.deployment.io != RigIoKind::Sim;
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
                if rec.answer.is_some_and(|d| d.source == Source::Controller) {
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

    // (a) The pipeline: the deployment as `rig up` brings it up, each process placed as the
    // deployment says.
    let mut d = dep.clone();
    d.controller = "h2-tuned".into();
    d.foxglove = String::new();
    d.adaptive = false;
    let scratch = supervisor::deploy::Scratch::with("bench", cfg.clone(), &d)?;
    let dir = scratch.dir.clone();
    let cfg = scratch.cfg.clone();
    let segment = match veth {
        Some(v) => Some(crate::veth::Segment::start(v, &dir, &dir.join("rig.toml"))?),
        None => None,
    };
    let mut up = Some(scratch.spawn_up("rig-up.log")?);
    let ipc = Domain::new(&cfg.deployment)?;
    let node = ipc.node("bench-observer")?;
    let statuses = subscriber_with_buffer(&node, services::ACTUATOR, RECORDER_BUFFER)?;
    let samples = subscriber_with_buffer(&node, services::SENSOR, RECORDER_BUFFER)?;
    let commands = subscriber_with_buffer(&node, services::COMMAND, RECORDER_BUFFER)?;
    let heartbeats = subscriber_with_buffer(&node, services::HEARTBEAT, RECORDER_BUFFER)?;
    let bus_exchanges = subscriber_with_buffer(&node, services::HW_EXCHANGE, RECORDER_BUFFER)?;
    let mut bus = BusHops::new()?;
    let mut write_back: BTreeMap<u64, u64> = BTreeMap::new();
    // Measured from the controller's first command on: `rig up` has brought the loop up.
    let bring_up_end = now_ns() + 60_000_000_000;
    loop {
        let mut controlling = false;
        while let Ok(Some(st)) = statuses.receive() {
            controlling |= st.source() == Ok(Source::Controller);
        }
        if controlling {
            break;
        }
        if now_ns() > bring_up_end
            || up
                .as_mut()
                .is_some_and(|c| c.try_wait().ok().flatten().is_some())
        {
            let log = std::fs::read_to_string(dir.join("rig-up.log")).unwrap_or_default();
            return Err(anyhow!(
                "the benchmark's deployment never came up to the controller: {}",
                log.lines().rev().take(5).collect::<Vec<_>>().join(" | ")
            ));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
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
        while let Ok(Some(x)) = bus_exchanges.receive() {
            if x.t_ns < warmup || x.t_ns > end {
                continue;
            }
            if x.t_back_ns == 0 {
                bus.lost += 1;
                continue;
            }
            let rtt = (x.t_sent_ns, x.t_back_ns);
            match ExchangeKind::try_from(x.kind) {
                Ok(ExchangeKind::Grid) => {
                    record(&mut bus.grid_sent, x.t_ns, rtt.0);
                    record(&mut bus.grid_rtt, rtt.0, rtt.1);
                }
                Ok(ExchangeKind::Write) => {
                    record(&mut bus.write_sent, x.t_ns, rtt.0);
                    record(&mut bus.write_rtt, rtt.0, rtt.1);
                    write_back.insert(x.seq, x.t_back_ns);
                }
                _ => {}
            }
        }
        while let Ok(Some(h)) = heartbeats.receive() {
            if h.process == ProcessKind::Sensor as u32 {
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
            if st.source() != Ok(Source::Controller) {
                safe += 1;
                continue;
            }
            record(&mut pipe, st.t_sample_ns, st.t_dac_written_ns);
            if let Some(back) = write_back.remove(&st.seq) {
                record(&mut bus.pipeline, st.t_sample_ns, back);
            }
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
            write_back = write_back.split_off(&keep);
        }
        b.set_position(now_ns().saturating_sub(warmup) / 100_000_000);
        std::thread::sleep(Duration::from_millis(5));
    }
    b.finish_and_clear();
    let latch_reads = latch_reads.1.saturating_sub(latch_reads.0.unwrap_or(0));
    if let Ok(c) = supervisor::client::OperatorClient::connect(Some(&scratch.file)) {
        let _ = c.call(&Request::Down);
    }
    if let Some(child) = up.take() {
        supervisor::deploy::wait_or_kill(child, Duration::from_secs(30));
    }
    drop(segment);
    drop(node);
    if std::env::var_os("RIG_BENCH_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    let q = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1e3;
    let out = json!({
        "rate_hz": rate_hz,
        "io": cfg.deployment.io.to_string(),
        "bus_hops_us": on_bus.then(|| bus.json()),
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
        "rate {rate_hz} Hz, {seconds} s each, deployment {}, io {}; latencies from the loop deadline (µs)",
        config.map_or("embedded".to_string(), |p| p.display().to_string()),
        cfg.deployment.io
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
    if on_bus {
        for (name, h) in bus.rows() {
            row(name, h);
        }
        println!("bus frames lost: {}", bus.lost);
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
