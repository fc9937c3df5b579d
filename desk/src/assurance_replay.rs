//! `rig assurance --replay PATH`: the runtime monitors run offline over a recording, so a
//! user tunes the `[assurance]` thresholds on their own rig's recordings, and a false alarm
//! becomes a regression test. The same code as `rig up`'s ([`supervisor::sup::assurance`]), fed
//! what the supervisor is fed: every sensor sample (in the mode and under the instance the
//! recorded supervisor state gives for it, with the tare it hands on), every applied voltage,
//! every command's innovation and every estimator heartbeat, in the order of their own
//! timestamps. A run folder's recordings (`recording.mcap`, `recording-1.mcap`, …, one per
//! recorder incarnation) are stitched in order; a file cut short by its recorder's kill is
//! read up to the cut.
//!
//! It prints each monitor's statistic over time beside its threshold, where it would trip
//! and why, and the fallbacks the live supervisor recorded, to compare. With `--plots DIR`
//! it draws the same as `assurance.png`. The replay does not act: after a trip the monitors
//! re-arm and go on judging what the recording holds (the live run, after its own fallback,
//! was in PD, which is not judged).
//!
//! Not real-time: reads whole files, allocates freely.

use anyhow::{bail, Context, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_msg::{ControlCommand, ProcessKind, RigMode, SensorSample, SupervisorState};
use recorder::{EventRecord, Recording};
use std::path::{Path, PathBuf};
use supervisor::sup::assurance::{Assurance, AssuranceConfig, GrowthTest, Statistics, Thresholds};

/// What `rig assurance --replay` was asked.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// A recording, or a run folder.
    pub path: PathBuf,
    /// A deployment (its `[assurance]` table) or a file with an `[assurance]` table, laid
    /// over the embedded defaults; default: `deployment.toml` beside the recordings.
    pub table: Option<PathBuf>,
    /// The rig configuration (the torque sensor's noise, range, the voltage limit, the
    /// rate); default: `rig.toml` beside the recordings, else the paper's rig.
    pub rig: Option<PathBuf>,
    /// The growth test to replay with, overriding the table's (`--growth-test`).
    pub growth_test: Option<GrowthTest>,
    /// Where to draw `assurance.png` (`--plots DIR`; None: no figure).
    pub plots: Option<PathBuf>,
    /// Print the report as JSON.
    pub json: bool,
    /// The printed trace's step (s).
    pub every_s: f64,
    /// Instead of a replay: an excerpt (file, from s, to s) of what the monitors are fed.
    pub excerpt: Option<(PathBuf, f64, f64)>,
}

/// One point of a monitor's trace.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct TracePoint {
    /// Since the first sample replayed (s).
    pub t_s: f64,
    /// The rig's mode for the sample ("pd", "damping", …).
    pub mode: &'static str,
    /// The instance whose commands answered it.
    pub instance: u64,
    /// Its wrist torque, tared (N·m).
    pub torque_nm: f64,
    /// Each monitor's statistic after it.
    pub stats: Statistics,
}

/// Where a monitor trips in the replay.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReplayTrip {
    /// Since the first sample replayed (s).
    pub t_s: f64,
    /// The sample, command or heartbeat time it is dated at (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// The monitor that tripped.
    pub monitor: &'static str,
    /// Its reaction ("rollback", "baseline", "restart").
    pub reaction: String,
    /// The statistic against its threshold, in words.
    pub reason: String,
    /// From the onset the monitor saw to the trip (ms).
    pub detect_ms: f64,
}

/// A fallback the live supervisor recorded.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LiveFallback {
    /// Since the first sample replayed (s).
    pub t_s: f64,
    /// When the live supervisor recorded it (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// The fallback event's text.
    pub text: String,
}

/// What `rig assurance --replay` found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReplayReport {
    /// The recordings replayed, in order.
    pub files: Vec<String>,
    /// The growth test replayed with.
    pub growth_test: GrowthTest,
    /// The thresholds replayed with, in the rig's units.
    pub thresholds: ThresholdsReport,
    /// Samples replayed.
    pub samples: usize,
    /// Time under DAMPING replayed (s).
    pub damping_s: f64,
    /// Every trip of the replay.
    pub trips: Vec<ReplayTrip>,
    /// The fallbacks the live run recorded, to compare.
    pub live_fallbacks: Vec<LiveFallback>,
    /// Each monitor's statistic over time, for the figure.
    #[serde(skip)]
    pub trace: Vec<TracePoint>,
}

/// The thresholds in the rig's units, as printed.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct ThresholdsReport {
    /// The window monitors' window (s).
    pub window_s: f64,
    /// The decay test's CUSUM limit (×).
    pub decay_growth_total: f64,
    /// Envelopes below this are not judged by the decay test (N·m).
    pub decay_floor_nm: f64,
    /// A block rising by this factor is an excitation.
    pub excitation_ratio: f64,
    /// The decay test's CUSUM must sum growth this long to trip (s).
    pub decay_min_s: f64,
    /// Issue 13's test: windows in a row that must grow.
    pub trend_windows: u32,
    /// Issue 13's test: the growth they must sum to (×).
    pub trend_growth_total: f64,
    /// Persistent vibration: the RMS floor (N·m).
    pub persist_floor_nm: f64,
    /// Persistent vibration: the ratio the RMS must fall to (½).
    pub persist_ratio: f64,
    /// Share of a window at the limit that counts as saturated.
    pub saturation_fraction: f64,
    /// The torque offset that counts (N·m).
    pub offset_nm: f64,
    /// Equal torque counts in a row that trip.
    pub stuck_samples: u32,
    /// The innovation limit.
    pub innovation_limit: f64,
    /// Innovations above the limit that trip.
    pub innovation_samples: u32,
}

impl ThresholdsReport {
    fn of(k: &Thresholds) -> Self {
        ThresholdsReport {
            window_s: k.window_s,
            decay_growth_total: k.decay.growth_total,
            decay_floor_nm: k.decay.floor_nm,
            excitation_ratio: k.decay.excitation_ratio,
            decay_min_s: k.decay.growth_min_ns as f64 * 1e-9,
            trend_windows: k.growth_windows,
            trend_growth_total: k.growth_total,
            persist_floor_nm: k.persist_floor_nm,
            persist_ratio: 0.5,
            saturation_fraction: k.saturation_fraction,
            offset_nm: k.offset_nm,
            stuck_samples: k.stuck_samples,
            innovation_limit: k.innovation_limit,
            innovation_samples: k.innovation_samples,
        }
    }
}

/// The recordings of `path`: the file itself, or a run folder's in the recorder's order.
pub use recorder::recordings_of;

/// The folder a replay's defaults are looked for in.
fn folder_of(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.to_path_buf()
    } else {
        path.parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
    }
}

/// The `[assurance]` table of `file` (a deployment, or any TOML with that table), over the
/// embedded defaults.
pub fn table_of(file: &Path) -> Result<AssuranceConfig> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let value: toml::Value =
        toml::from_str(&text).with_context(|| format!("{} is not TOML", file.display()))?;
    let Some(table) = value.get("assurance") else {
        bail!(
            "{} has no [assurance] table (expected a deployment or a file with one)",
            file.display()
        );
    };
    let over = toml::to_string(&toml::Value::Table(
        [("assurance".to_string(), table.clone())]
            .into_iter()
            .collect(),
    ))?;
    Ok(
        supervisor::deploy::Deployment::from_toml_str(&over, &file.display().to_string())?
            .assurance,
    )
}

/// The rig configuration of `file` without its `[deployment]` table: a replay needs the
/// sensor, the amplifier and the rate, not where the run's processes kept their files (a run
/// folder copied from another machine names paths that are not here).
pub fn rig_of(file: &Path) -> Result<RigConfig> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let mut table: toml::Table =
        toml::from_str(&text).with_context(|| format!("{} is not TOML", file.display()))?;
    table.remove("deployment");
    Ok(RigConfig::from_toml_str(
        &toml::to_string(&table)?,
        &file.display().to_string(),
    )?)
}

/// JSON has no NaN or infinity: serde_json writes a non-finite f64 as `null` (a corrupt
/// sample, a corrupted estimate). The monitors must see it as non-finite, as they did live.
fn non_finite_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    use serde::Deserialize;
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// The recorded fields the monitors read, each f64 with `null` read as NaN.
#[derive(serde::Deserialize)]
struct SampleRecord {
    seq: u64,
    t_sample_ns: u64,
    t_woke_ns: u64,
    t_published_ns: u64,
    #[serde(deserialize_with = "non_finite_if_null")]
    angle_rad: f64,
    #[serde(deserialize_with = "non_finite_if_null")]
    torque_nm: f64,
    encoder_counts: i64,
    torque_counts: i32,
    flags: flexdamp_msg::SampleFlags,
}

#[derive(serde::Deserialize)]
struct CommandRecord {
    instance_id: u64,
    seq: u64,
    t_sample_ns: u64,
    #[serde(deserialize_with = "non_finite_if_null")]
    innovation: f64,
    law: u32,
}

#[derive(serde::Deserialize)]
struct StatusRecord {
    seq: u64,
    #[serde(deserialize_with = "non_finite_if_null")]
    applied_v: f64,
    source: u32,
}

#[derive(serde::Deserialize)]
struct BeatRecord {
    process: u32,
    instance_id: u64,
    t_ns: u64,
    #[serde(deserialize_with = "non_finite_if_null")]
    innovation: f64,
}

/// The messages of `topic` decoded as `T`, with their log times; one that does not decode is
/// an error naming the topic, its index and why.
fn decoded<T: serde::de::DeserializeOwned>(rec: &Recording, topic: &str) -> Result<Vec<(u64, T)>> {
    rec.topic(topic)
        .enumerate()
        .map(|(i, m)| {
            T::deserialize(&m.value)
                .map(|v| (m.log_time_ns, v))
                .with_context(|| format!("{topic} message {i}: {}", m.value))
        })
        .collect()
}

enum Item {
    Sample(SensorSample),
    Command(ControlCommand),
    Status(StatusRecord),
    State(SupervisorState),
    Beat(BeatRecord),
}

/// Replays `files` (in order) through the monitors of `table` on rig `cfg`.
pub fn replay(files: &[PathBuf], table: &AssuranceConfig, cfg: &RigConfig) -> Result<ReplayReport> {
    if let Err((key, value, expected)) = table.validate() {
        bail!("{key} = {value}: expected {expected}");
    }
    let k = Thresholds::for_rig(
        table,
        cfg.torque_sensor.noise_std_nm,
        cfg.torque_sensor.resolution_nm,
        cfg.torque_sensor.range_nm,
        cfg.voltage_limit_v(),
        cfg.model.sample_rate_hz,
    );
    let mut m = Assurance::new(k);
    let mut state: Option<SupervisorState> = None;
    let mut trips = Vec::new();
    let mut live = Vec::new();
    let mut trace = Vec::new();
    let (mut samples, mut damping) = (0usize, 0usize);
    let mut t0_ns = None;
    let mut next_trace_ns = 0u64;
    const TRACE_STEP_NS: u64 = 50_000_000;
    for f in files {
        let rec = Recording::read_partial(f)?;
        if rec.truncated {
            eprintln!(
                "rig: {} was cut short (its recorder was killed): replaying its {} messages before the cut",
                f.display(),
                rec.messages.len()
            );
        }
        let mut items: Vec<(u64, Item)> = Vec::new();
        use recorder::topics;
        items.extend(
            decoded::<SampleRecord>(&rec, topics::SENSOR)?
                .into_iter()
                .map(|(t, v)| {
                    let s = SensorSample {
                        seq: v.seq,
                        t_sample_ns: v.t_sample_ns,
                        t_woke_ns: v.t_woke_ns,
                        t_published_ns: v.t_published_ns,
                        angle_rad: v.angle_rad,
                        torque_nm: v.torque_nm,
                        encoder_counts: v.encoder_counts,
                        torque_counts: v.torque_counts,
                        flags: v.flags,
                    };
                    (t, Item::Sample(s))
                }),
        );
        items.extend(
            decoded::<CommandRecord>(&rec, topics::COMMAND)?
                .into_iter()
                .map(|(t, v)| {
                    let c = ControlCommand {
                        instance_id: v.instance_id,
                        seq: v.seq,
                        t_sample_ns: v.t_sample_ns,
                        innovation: v.innovation,
                        law: v.law,
                        ..ControlCommand::default()
                    };
                    (t, Item::Command(c))
                }),
        );
        items.extend(
            decoded::<StatusRecord>(&rec, topics::ACTUATOR)?
                .into_iter()
                .map(|(t, v)| (t, Item::Status(v))),
        );
        items.extend(
            rec.decoded::<SupervisorState>()?
                .into_iter()
                .map(|(t, v)| (t, Item::State(v))),
        );
        items.extend(
            decoded::<BeatRecord>(&rec, topics::HEARTBEAT)?
                .into_iter()
                .map(|(t, v)| (t, Item::Beat(v))),
        );
        // Stable: what was recorded at one instant keeps the recorder's order.
        items.sort_by_key(|(t, _)| *t);
        for e in rec.all::<EventRecord>()? {
            if e.kind == flexdamp_msg::EventKind::Fallback.name() {
                live.push((e.t_ns, e.text));
            }
        }
        for (_, item) in items {
            // A verdict, and the time it is dated at (the sample, command or beat's own).
            let trip = match item {
                Item::State(s) => {
                    state = Some(s);
                    None
                }
                Item::Status(st) => {
                    if st.seq != 0 {
                        m.on_status(
                            st.seq,
                            st.applied_v,
                            flexdamp_msg::Source::try_from(st.source)
                                == Ok(flexdamp_msg::Source::Controller),
                        );
                    }
                    None
                }
                Item::Command(c) => state.and_then(|st| {
                    m.on_command(&c, st.mode_at(c.t_sample_ns), st.instance_at(c.seq))
                        .map(|t| (t, c.t_sample_ns))
                }),
                Item::Beat(h) if h.process == ProcessKind::Estimator as u32 => {
                    state.and_then(|st| {
                        m.on_estimator_beat(
                            h.instance_id,
                            h.instance_id == st.active_instance,
                            h.innovation,
                            h.t_ns,
                        )
                        .map(|t| (t, h.t_ns))
                    })
                }
                Item::Beat(_) => None,
                Item::Sample(s) => {
                    let Some(st) = state else { continue };
                    let t0 = *t0_ns.get_or_insert(s.t_sample_ns);
                    let mode = st.mode_at(s.t_sample_ns);
                    let instance = st.instance_at(s.seq);
                    samples += 1;
                    if mode == RigMode::Damping {
                        damping += 1;
                    }
                    let tare = (st.tare_valid != 0).then_some(st.torque_tare_nm);
                    let trip = m.on_sample(&s, mode, instance, tare);
                    if s.t_sample_ns >= next_trace_ns {
                        next_trace_ns = s.t_sample_ns + TRACE_STEP_NS;
                        trace.push(TracePoint {
                            t_s: s.t_sample_ns.saturating_sub(t0) as f64 * 1e-9,
                            mode: mode.name(),
                            instance,
                            torque_nm: s.torque_nm,
                            stats: m.statistics(),
                        });
                    }
                    trip.map(|t| (t, s.t_sample_ns))
                }
            };
            if let Some((t, t_ns)) = trip {
                trips.push(make_trip(&t, t_ns, t0_ns.unwrap_or(t_ns)));
            }
        }
    }
    let t0 = t0_ns.unwrap_or(0);
    let period_s = 1.0 / cfg.model.sample_rate_hz;
    Ok(ReplayReport {
        files: files.iter().map(|f| f.display().to_string()).collect(),
        growth_test: table.growth_test,
        thresholds: ThresholdsReport::of(&k),
        samples,
        damping_s: damping as f64 * period_s,
        trips,
        live_fallbacks: live
            .into_iter()
            .map(|(t_ns, text)| LiveFallback {
                t_s: t_ns.saturating_sub(t0) as f64 * 1e-9,
                t_ns,
                text,
            })
            .collect(),
        trace,
    })
}

fn make_trip(t: &supervisor::sup::assurance::Trip, t_ns: u64, t0: u64) -> ReplayTrip {
    ReplayTrip {
        t_s: t_ns.saturating_sub(t0) as f64 * 1e-9,
        t_ns,
        monitor: t.monitor,
        reaction: format!("{:?}", t.reaction).to_lowercase(),
        reason: t.reason.clone(),
        detect_ms: t.detect_ms,
    }
}

/// The topics the monitors are fed, and the events an excerpt keeps.
const EXCERPT_TOPICS: [&str; 6] = [
    recorder::topics::SENSOR,
    recorder::topics::COMMAND,
    recorder::topics::ACTUATOR,
    recorder::topics::STATE,
    recorder::topics::HEARTBEAT,
    recorder::topics::EVENT,
];

/// `--excerpt OUT --from S --to S`: what the monitors are fed between `from_s` and `to_s`
/// (from the first sample of `files`), and the supervisor state in force at `from_s`, as a
/// recording of its own: a false alarm filed as a test case, small enough to keep.
pub fn excerpt(files: &[PathBuf], from_s: f64, to_s: f64, out: &Path) -> Result<usize> {
    if !(from_s.is_finite() && to_s.is_finite() && from_s >= 0.0 && to_s > from_s) {
        bail!("--from {from_s} --to {to_s}: expected 0 ≤ from < to (s from the first sample)");
    }
    // A file its recorder's kill cut short has no summary, so no schemas: the same run's
    // other files (the same channels) have them.
    let mut schemas = std::collections::BTreeMap::new();
    for f in files {
        schemas.extend(Recording::read_partial(f)?.schemas);
    }
    let mut w = recorder::RecordingWriter::create(out)?;
    let mut declared = std::collections::BTreeSet::new();
    let mut t0_first: Option<u64> = None;
    let mut written = 0usize;
    for f in files {
        let rec = Recording::read_partial(f)?;
        let first = decoded::<SampleRecord>(&rec, recorder::topics::SENSOR)?
            .first()
            .map(|(_, s)| s.t_sample_ns);
        // The time base is the files' first sample, as the replay's; a file before it
        // (no sample) has nothing in the stretch.
        let Some(t0) = t0_first.or(first) else {
            continue;
        };
        t0_first.get_or_insert(t0);
        let (a, b) = (t0 + (from_s * 1e9) as u64, t0 + (to_s * 1e9) as u64);
        let state_before = rec
            .topic(recorder::topics::STATE)
            .filter(|m| m.log_time_ns < a)
            .last()
            .map(|m| m.log_time_ns);
        for m in &rec.messages {
            if !EXCERPT_TOPICS.contains(&m.topic.as_str()) {
                continue;
            }
            let inside = (a..=b).contains(&m.log_time_ns);
            if !(inside
                || (m.topic == recorder::topics::STATE && Some(m.log_time_ns) == state_before))
            {
                continue;
            }
            if declared.insert(m.topic.clone()) {
                let Some(schema) = rec.schemas.get(&m.topic).or(schemas.get(&m.topic)) else {
                    bail!(
                        "{}: no schema for {} in its summary nor in the other files'",
                        f.display(),
                        m.topic
                    );
                };
                let name = serde_json::from_str::<serde_json::Value>(schema)
                    .ok()
                    .and_then(|v| v["title"].as_str().map(str::to_string))
                    .unwrap_or_else(|| m.topic.clone());
                w.channel(&m.topic, &name, schema)?;
            }
            w.write(&m.topic, m.log_time_ns, &m.value);
            written += 1;
        }
    }
    let errors = w.write_errors;
    w.finish()?;
    if errors > 0 {
        bail!(
            "{errors} messages could not be written to {}",
            out.display()
        );
    }
    Ok(written)
}

/// `rig assurance --replay PATH`.
pub fn run(o: &ReplayOptions) -> Result<()> {
    let files = recordings_of(&o.path)?;
    if let Some((out, from_s, to_s)) = &o.excerpt {
        let n = excerpt(&files, *from_s, *to_s, out)?;
        println!("{n} messages written to {}", out.display());
        return Ok(());
    }
    let folder = folder_of(&o.path);
    let table_file = o
        .table
        .clone()
        .or_else(|| Some(folder.join("deployment.toml")).filter(|p| p.exists()));
    let mut table = match &table_file {
        Some(f) => table_of(f)?,
        None => supervisor::deploy::Deployment::embedded()?.assurance,
    };
    if let Some(g) = o.growth_test {
        table.growth_test = g;
    }
    let rig_file = o
        .rig
        .clone()
        .or_else(|| Some(folder.join("rig.toml")).filter(|p| p.exists()));
    let cfg = match &rig_file {
        Some(f) => rig_of(f)?,
        None => RigConfig::paper(),
    };
    let r = replay(&files, &table, &cfg)?;
    if let Some(dir) = &o.plots {
        std::fs::create_dir_all(dir)?;
        let png = dir.join("assurance.png");
        plot(&r, &png)?;
        if !o.json {
            println!("figure: {}", png.display());
        }
    }
    if o.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    let k = &r.thresholds;
    println!(
        "replay of {} ({} samples, {:.1} s under damping); table: {}; rig: {}",
        r.files.join(" + "),
        r.samples,
        r.damping_s,
        table_file.map_or("the embedded default".into(), |p| p.display().to_string()),
        rig_file.map_or("the paper's rig".into(), |p| p.display().to_string()),
    );
    println!("thresholds:");
    match r.growth_test {
        GrowthTest::Decay => println!(
            "  vibration_growth (decay): CUSUM of the envelope's log-growth between excitations ≥ ×{:.2} for ≥ {:.1} s; envelopes under {:.4} N·m not judged; a block rising ×{:.2} is an excitation",
            k.decay_growth_total, k.decay_min_s, k.decay_floor_nm, k.excitation_ratio
        ),
        GrowthTest::WindowTrend => println!(
            "  vibration_growth (window_trend): {} windows of {:.1} s growing, ×{:.2} in all",
            k.trend_windows, k.window_s, k.trend_growth_total
        ),
    }
    println!(
        "  persistent_vibration: RMS above {:.3} N·m not halved (ratio > {:.2}) over the span\n  saturation: more than {:.0} % of a window at the limit\n  torque_offset: |mean − tare| beyond {:.3} N·m\n  sensor_stuck: {} equal readings\n  innovation: above {:.2} in {} samples of the window",
        k.persist_floor_nm,
        k.persist_ratio,
        k.saturation_fraction * 100.0,
        k.offset_nm,
        k.stuck_samples,
        k.innovation_limit,
        k.innovation_samples
    );
    println!(
        "{:>8} {:<9} {:>10} {:>9} {:>9} {:>5} {:>8} {:>8} {:>8} {:>6} {:>6} {:>5} {:>5} {:>4}",
        "t (s)",
        "mode",
        "instance",
        "growth×",
        "envelope",
        "exc",
        "RMS",
        "persist",
        "sat %",
        "offset",
        "innov",
        "high",
        "stuck",
        "open"
    );
    let step = o.every_s.max(0.05);
    let mut next = 0.0;
    for p in &r.trace {
        if p.t_s + 1e-9 < next {
            continue;
        }
        next = p.t_s + step;
        let s = &p.stats;
        let growth = match r.growth_test {
            GrowthTest::Decay => s.decay_growth,
            GrowthTest::WindowTrend => s.trend_growth,
        };
        println!(
            "{:>8.2} {:<9} {:>10} {:>9.2} {:>9.4} {:>5} {:>8.4} {:>8.2} {:>8.1} {:>6.3} {:>6.2} {:>5} {:>5} {:>4}",
            p.t_s,
            p.mode,
            p.instance,
            growth,
            s.envelope_nm,
            if s.excitation { "yes" } else { "" },
            s.window_rms_nm,
            s.persist_ratio,
            s.saturated_fraction * 100.0,
            s.offset_nm,
            s.innovation,
            s.innovation_high,
            s.stuck_samples,
            if s.loop_open { "yes" } else { "" }
        );
    }
    if r.trips.is_empty() {
        println!("no monitor trips over this replay");
    }
    for t in &r.trips {
        println!(
            "TRIP at {:.2} s: {} → {} ({}; detected in {:.0} ms)",
            t.t_s, t.monitor, t.reaction, t.reason, t.detect_ms
        );
    }
    for f in &r.live_fallbacks {
        println!("recorded live at {:.2} s: {}", f.t_s, f.text);
    }
    Ok(())
}

/// The figure: the wrist torque with the trips, and each monitor's statistic over its
/// threshold, on one time axis.
fn plot(r: &ReplayReport, png: &Path) -> Result<()> {
    use plotters::prelude::*;
    crate::plots::register_font()?;
    crate::plots::figure(png, (1400, 1100), |root| {
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let panels = root.split_evenly((4, 1));
        let t_end = r.trace.last().map_or(1.0, |p| p.t_s).max(1.0);
        let k = &r.thresholds;
        type Series<'a> = Vec<(&'a str, RGBColor, Box<dyn Fn(&TracePoint) -> f64 + 'a>)>;
        let growth_total = match r.growth_test {
            GrowthTest::Decay => k.decay_growth_total,
            GrowthTest::WindowTrend => k.trend_growth_total,
        };
        let specs: Vec<(&str, Series, Option<f64>)> = vec![
            (
                "wrist torque (N·m)",
                vec![("torque", BLUE, Box::new(|p: &TracePoint| p.torque_nm))],
                None,
            ),
            (
                "vibration growth (×) vs its threshold",
                vec![(
                    "growth",
                    RED,
                    Box::new(move |p: &TracePoint| match r.growth_test {
                        GrowthTest::Decay => p.stats.decay_growth,
                        GrowthTest::WindowTrend => p.stats.trend_growth,
                    }),
                )],
                Some(growth_total),
            ),
            (
                "window RMS / persistent floor; persistence ratio",
                vec![
                    (
                        "RMS / floor",
                        BLUE,
                        Box::new(|p: &TracePoint| p.stats.window_rms_nm / k.persist_floor_nm),
                    ),
                    (
                        "persist ratio",
                        MAGENTA,
                        Box::new(|p: &TracePoint| p.stats.persist_ratio),
                    ),
                ],
                Some(1.0),
            ),
            (
                "saturated fraction / threshold; |offset| / threshold; innovations / threshold",
                vec![
                    (
                        "saturation",
                        RED,
                        Box::new(|p: &TracePoint| {
                            p.stats.saturated_fraction / k.saturation_fraction
                        }),
                    ),
                    (
                        "offset",
                        GREEN,
                        Box::new(|p: &TracePoint| {
                            if k.offset_nm.is_finite() {
                                p.stats.offset_nm.abs() / k.offset_nm
                            } else {
                                0.0
                            }
                        }),
                    ),
                    (
                        "innovation",
                        BLACK,
                        Box::new(|p: &TracePoint| {
                            f64::from(p.stats.innovation_high) / f64::from(k.innovation_samples)
                        }),
                    ),
                ],
                Some(1.0),
            ),
        ];
        for (area, (title, series, threshold)) in panels.iter().zip(specs) {
            let mut lo = f64::INFINITY;
            let mut hi = f64::NEG_INFINITY;
            for (_, _, f) in &series {
                for p in &r.trace {
                    let v = f(p);
                    if v.is_finite() {
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
            }
            if let Some(t) = threshold {
                lo = lo.min(t);
                hi = hi.max(t);
            }
            if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
                (lo, hi) = (0.0, 1.0);
            }
            let pad = 0.05 * (hi - lo);
            let mut chart = ChartBuilder::on(area)
                .caption(title, ("sans-serif", 18))
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            chart
                .configure_mesh()
                .x_desc("t (s)")
                .label_style(("sans-serif", 13))
                .draw()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            for (name, color, f) in &series {
                chart
                    .draw_series(LineSeries::new(
                        r.trace.iter().map(|p| (p.t_s, f(p))),
                        color,
                    ))
                    .map_err(|e| anyhow::anyhow!("{e}"))?
                    .label(*name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
            }
            if let Some(t) = threshold {
                chart
                    .draw_series(LineSeries::new(
                        [(0.0, t), (t_end, t)],
                        ShapeStyle::from(&BLACK.mix(0.5)).stroke_width(1),
                    ))
                    .map_err(|e| anyhow::anyhow!("{e}"))?
                    .label("threshold")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.mix(0.5)));
            }
            for t in &r.trips {
                chart
                    .draw_series(LineSeries::new(
                        [(t.t_s, lo - pad), (t.t_s, hi + pad)],
                        ShapeStyle::from(&RED).stroke_width(2),
                    ))
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            for f in &r.live_fallbacks {
                chart
                    .draw_series(LineSeries::new(
                        [(f.t_s, lo - pad), (f.t_s, hi + pad)],
                        ShapeStyle::from(&CYAN).stroke_width(2),
                    ))
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 13))
                .draw()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recorded run kept in the repository (`tests/data/`).
    fn data(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data")
            .join(name)
    }

    /// The run folder replayed with its own table and rig, under `test`.
    fn replay_run(name: &str, test: GrowthTest) -> ReplayReport {
        let dir = data(name);
        let files = recordings_of(&dir).unwrap();
        let mut table = table_of(&dir.join("deployment.toml")).unwrap();
        table.growth_test = test;
        let cfg = rig_of(&dir.join("rig.toml")).unwrap();
        replay(&files, &table, &cfg).unwrap()
    }

    #[test]
    fn the_reproduced_false_alarm_trips_the_window_trend_and_not_the_decay_test() {
        // Issue 30's sequence made live with issue 13's test (growth_test = "window_trend"):
        // a strike, estimator-proc killed and taken over, strikes of 0.01 and 0.02 N·s,
        // actuator-proc killed, strikes of 0.03, 0.04 and 0.05 N·s half a second apart. The
        // live supervisor fell back to PD on vibration_growth: a false alarm.
        let old = replay_run("false-alarm-reproduced", GrowthTest::WindowTrend);
        assert_eq!(old.live_fallbacks.len(), 1, "{:?}", old.live_fallbacks);
        let live = &old.live_fallbacks[0];
        assert!(live.text.contains("vibration_growth"), "{}", live.text);
        // Replayed through the same monitors with that test: the same trip, at the same
        // sample (the replay's order within a tick may differ by a sample or two).
        assert_eq!(old.trips.len(), 1, "{:?}", old.trips);
        let trip = &old.trips[0];
        assert_eq!(trip.monitor, "vibration_growth");
        assert!(
            trip.t_ns.abs_diff(live.t_ns) < 100_000_000,
            "replayed at {} s, live at {} s",
            trip.t_s,
            live.t_s
        );
        assert!(
            old.damping_s > 5.0,
            "{} s of damping replayed",
            old.damping_s
        );
        // With the decay test: no monitor trips over the same samples.
        let new = replay_run("false-alarm-reproduced", GrowthTest::Decay);
        assert_eq!(new.samples, old.samples);
        assert!(new.trips.is_empty(), "{:?}", new.trips);
    }

    #[test]
    fn the_seed41_run_replays_its_five_control_faults_with_either_test_and_its_false_alarms_lead_up_trips_neither(
    ) {
        // tests/data/false-alarm-seed41: the control-fault trials of `rig faults --seed 41`
        // (a wrong-model design, a sign flip, a stuck sensor, a bias step, a corrupted
        // estimator; recording.mcap), and the false alarm's lead-up up to where its recorder's
        // SIGKILL cut the file (recording-1.mcap; the last 1.7 s before the live trip were
        // never written, README.md there).
        for test in [GrowthTest::Decay, GrowthTest::WindowTrend] {
            let r = replay_run("false-alarm-seed41", test);
            let monitors: Vec<&str> = r.trips.iter().map(|t| t.monitor).collect();
            assert_eq!(
                monitors,
                [
                    "vibration_growth",
                    "innovation",
                    "sensor_stuck",
                    "torque_offset",
                    "estimate_not_finite"
                ],
                "{test:?}: {:?}",
                r.trips
            );
            assert_eq!(r.live_fallbacks.len(), 5, "{:?}", r.live_fallbacks);
            for (t, live) in r.trips.iter().zip(&r.live_fallbacks) {
                assert!(live.text.contains(t.monitor), "{}", live.text);
                // The window monitors' verdicts fall on a window's end: a replay moves them
                // by no more than a window.
                assert!(
                    t.t_ns.abs_diff(live.t_ns) < 500_000_000,
                    "{test:?}: {} at {} s, live at {} s",
                    t.monitor,
                    t.t_s,
                    live.t_s
                );
            }
        }
    }

    #[test]
    fn a_wrong_model_run_still_trips_and_no_later_than_before_plus_a_fifth() {
        let r = replay_run("false-alarm-seed41", GrowthTest::Decay);
        let trip = r.trips.first().unwrap_or_else(|| panic!("no trip"));
        assert_eq!(
            (trip.monitor, trip.reaction.as_str()),
            ("vibration_growth", "rollback"),
            "{trip:?}"
        );
        let live = &r.live_fallbacks[0];
        // Detection as the campaign times it, from the swap request: within today's plus a
        // fifth (issue 30's bound).
        let files = recordings_of(&data("false-alarm-seed41")).unwrap();
        let swap_ns = files
            .iter()
            .find_map(|f| {
                Recording::read_partial(f)
                    .unwrap()
                    .event_time("operator: swap")
            })
            .expect("the swap's request recorded");
        let (live_s, new_s) = (
            live.t_ns.saturating_sub(swap_ns) as f64 * 1e-9,
            trip.t_ns.saturating_sub(swap_ns) as f64 * 1e-9,
        );
        assert!(
            trip.t_ns > swap_ns && new_s <= 1.2 * live_s,
            "tripped {new_s:.2} s after the swap, live {live_s:.2} s"
        );
    }

    #[test]
    fn the_actuator_hang_false_alarm_is_not_held_against_the_estimator() {
        // `rig faults --seed 3` in issue 30's campaign, trial "hang actuator-proc": while
        // actuator-proc was SIGSTOPped the estimator's innovation grew to 1.33 and the live
        // supervisor fell back to PD on it. The loop was open (no actuator status for 0.5 s):
        // today's monitors do not judge the innovation there.
        let r = replay_run("false-alarm-actuator-hang", GrowthTest::Decay);
        assert!(
            r.live_fallbacks
                .iter()
                .any(|f| f.text.contains("innovation")),
            "{:?}",
            r.live_fallbacks
        );
        assert!(r.trips.is_empty(), "{:?}", r.trips);
    }

    #[test]
    fn a_folder_is_replayed_in_the_recorders_order_and_a_bad_path_is_named() {
        let dir = std::env::temp_dir().join(format!("replay-order-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for name in [
            "recording-10.mcap",
            "recording.mcap",
            "recording-2.mcap",
            "notes.txt",
        ] {
            std::fs::write(dir.join(name), b"").unwrap();
        }
        let names: Vec<String> = recordings_of(&dir)
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            ["recording.mcap", "recording-2.mcap", "recording-10.mcap"]
        );
        let err = recordings_of(&dir.join("nowhere")).unwrap_err().to_string();
        assert!(err.contains("no such recording or run folder"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
