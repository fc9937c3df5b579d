//! Reading a recording back: the run it holds, on the offline experiment's time base (from the
//! move's start, one entry per sample), for `rig up`'s report and `rig plot`; and
//! `rig export --csv`. Each takes a file or a run folder (`runs/<run>/`), whose files are
//! read as one run ([`recorder::run`]), every restart of the recorder noted in the output and
//! shaded on the figure.

use anyhow::{anyhow, bail, Context, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_msg::{ActuatorStatus, ControlCommand, SensorSample, SimTruth, SupervisorState};
use flexdamp_sim::experiment::{tip_settling, RunResult, Trace};
use recorder::Recording;
use std::collections::BTreeMap;
use std::path::Path;

/// The first move of a recording and the run from its start: tip (the simulated truth), wrist
/// torque (tared as the controller tared it), applied voltage, damping or not, per sample.
pub fn live_run(rec: &Recording, controller: &str, added_mass_g: f64) -> Result<RunResult> {
    let states = rec.all::<SupervisorState>()?;
    let state = states
        .iter()
        .find(|s| s.move_id >= 1)
        .ok_or_else(|| anyhow!("the recording holds no move (no supervisor state with a move)"))?;
    let t0 = state.move_t0_ns;
    let tare = states
        .iter()
        .find(|s| s.tare_valid == 1)
        .map_or(0.0, |s| s.torque_tare_nm);
    let truth = rec.all::<SimTruth>()?;
    if truth.is_empty() {
        bail!("the recording holds no simulated truth (tip deflection)");
    }
    let applied: BTreeMap<u64, f64> = rec
        .all::<ActuatorStatus>()?
        .iter()
        .filter(|a| a.seq != 0)
        .map(|a| (a.seq, a.applied_v))
        .collect();
    let damping: BTreeMap<u64, bool> = rec
        .all::<ControlCommand>()?
        .iter()
        .map(|c| (c.seq, c.law == flexdamp_msg::ControlLaw::Damping as u32))
        .collect();
    let mut trace = Trace::default();
    let mut k = 0usize;
    let mut peak = 0.0_f64;
    for s in rec.all::<SensorSample>()? {
        if s.t_sample_ns < t0 {
            continue;
        }
        while k + 1 < truth.len() && truth[k + 1].t_ns <= s.t_sample_ns {
            k += 1;
        }
        let v = applied.get(&s.seq).copied().unwrap_or(f64::NAN);
        peak = peak.max(v.abs());
        trace.t_s.push((s.t_sample_ns - t0) as f64 * 1e-9);
        trace.joint_angle_rad.push(s.angle_rad);
        trace.tip_deflection_m.push(truth[k].tip_deflection_m);
        trace
            .tip_acceleration_m_s2
            .push(truth[k].tip_acceleration_m_s2);
        trace.wrist_torque_nm.push(s.torque_nm - tare);
        trace.voltage_v.push(v);
        trace
            .damping
            .push(damping.get(&s.seq).copied().unwrap_or(false));
    }
    if trace.t_s.len() < 10 {
        bail!(
            "the recording holds {} samples after the move's start",
            trace.t_s.len()
        );
    }
    let t_end = trace.t_s.last().copied().unwrap_or(0.0);
    let window = trace
        .t_s
        .iter()
        .filter(|&&t| t >= t_end - flexdamp_sim::experiment::RESIDUAL_WINDOW_S)
        .count();
    let shaping = flexdamp_sim::experiment::MoveShaping {
        kind: state.shaper(),
        mode_hz: state.move_shaper_hz,
        damping_ratio: state.move_shaper_zeta,
        mode_hz_high: state.move_shaper_hz_high,
        hold: state.hold(),
        // Damping from the move's start: the mode scheduled at its start.
        damping_during_move: state.next_mode == flexdamp_msg::RigMode::Damping as u32
            && state.mode_switch_ns != 0
            && state.mode_switch_ns <= state.move_t0_ns,
        base_duration_s: Some(state.move_duration_s),
    };
    let move_end_s = (state.move_end_ns() - t0) as f64 * 1e-9;
    Ok(RunResult {
        controller: controller.to_string(),
        added_mass_g,
        residual_tip_m: flexdamp_sim::experiment::residual_swing(&trace.tip_deflection_m, window),
        settling: tip_settling(&trace.t_s, &trace.tip_deflection_m),
        settling_torque: None,
        peak_voltage_v: peak,
        saturation_share: 0.0,
        rest: flexdamp_sim::experiment::TipRest::of_trace(&trace, move_end_s, state.move_to_rad),
        shaping,
        trace,
    })
}

/// The rig configuration a recording was made with: `rig.toml` beside it (in it, for a run
/// folder), or the paper's rig.
pub fn config_beside(file: &Path) -> Result<RigConfig> {
    let p = if file.is_dir() {
        file.join("rig.toml")
    } else {
        file.with_file_name("rig.toml")
    };
    if p.exists() {
        Ok(RigConfig::load(&p)?)
    } else {
        Ok(RigConfig::paper())
    }
}

/// Reads a file or a run folder, saying on stderr what a reader must know: each file cut
/// short (read up to the cut), the duplicates left out, each restart of the recorder.
fn read_noting_truncation(file: &Path) -> Result<Recording> {
    let rec = Recording::read_partial(file)?;
    for p in &rec.parts {
        if p.truncated {
            eprintln!(
                "rig: {} was cut short (its recorder was killed): using the {} messages before the cut",
                p.file.display(),
                p.messages
            );
        }
        if p.duplicates > 0 {
            eprintln!(
                "rig: {}: {} messages an earlier file of the run already holds (handed again \
                 to the restarted recorder) left out",
                p.file.display(),
                p.duplicates
            );
        }
    }
    for r in &rec.restarts {
        eprintln!("rig: {}", r.describe());
    }
    Ok(rec)
}

/// The recorder's restarts of `rec` on the time base of `run` (from the move's start at
/// `move_t0_ns`), for the figure.
pub fn restart_gaps(rec: &Recording, move_t0_ns: u64) -> Vec<crate::plots::Gap> {
    let s = |t: u64| (t as f64 - move_t0_ns as f64) * 1e-9;
    rec.restarts
        .iter()
        .filter_map(|r| {
            let (a, b) = (r.last_sample_ns?, r.next_sample_ns?);
            Some(crate::plots::Gap {
                from_s: s(a),
                to_s: s(b),
                label: format!(
                    "recorder restarted: {} samples missing ({})",
                    r.samples_missing,
                    r.why
                        .split(';')
                        .next()
                        .unwrap_or("")
                        .trim_start_matches("its recorder ")
                ),
            })
        })
        .collect()
}

/// `rig plot PATH --out DIR`: the live run beside the offline PD-alone run of its rig, at the
/// added mass the recording's metadata names. PATH is a recording or a run folder; each
/// restart of the recorder is shaded and labelled on the figure, and said on stdout.
pub fn plot(file: &Path, out: &Path) -> Result<()> {
    let rec = read_noting_truncation(file)?;
    let cfg = config_beside(file)?;
    // The label and the comparison's payload from what the recording says ran.
    let (label, added_mass_g) = match &rec.run {
        Some(r) => (format!("{} (live)", r.controller), r.added_mass_g),
        None => {
            eprintln!(
                "rig: {} does not say what ran (no `run` metadata): labelled \"live\", compared at 0 g",
                file.display()
            );
            ("live".to_string(), 0.0)
        }
    };
    let live = live_run(&rec, &label, added_mass_g)?;
    let t0 = rec
        .all::<SupervisorState>()?
        .iter()
        .find(|s| s.move_id >= 1)
        .map_or(0, |s| s.move_t0_ns);
    let gaps = restart_gaps(&rec, t0);
    let pd = flexdamp_sim::experiment::run(&cfg, None, added_mass_g, 1)
        .map_err(|e| anyhow!("the offline PD-alone run: {e}"))?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("live_vs_pd.png");
    let frame = crate::plots::FigureFrame::for_runs(&cfg, &[&pd, &live]);
    crate::plots::comparison_figure(&path, &pd, &live, &frame, &gaps)?;
    println!("{}", path.display());
    for g in &gaps {
        println!(
            "  marked on it: {:.3}–{:.3} s from the move's start: {}",
            g.from_s, g.to_s, g.label
        );
    }
    Ok(())
}

/// One CSV field: a string as itself (the csv crate quotes it if it must), null as empty,
/// anything else as its JSON text.
fn cell(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.clone(),
        serde_json::Value::Null => String::new(),
        other => other.to_string(),
    }
}

/// One restart of the recorder as a row of `restarts.csv`.
#[derive(serde::Serialize)]
struct RestartRow<'a> {
    before: &'a str,
    after: &'a str,
    last_seq: Option<u64>,
    next_seq: Option<u64>,
    samples_missing: u64,
    last_sample_ns: Option<u64>,
    next_sample_ns: Option<u64>,
    gap_s: Option<f64>,
    why: &'a str,
}

/// `rig export PATH --csv DIR`: one CSV per topic, a column per field, `log_time_ns` first.
/// PATH is a recording or a run folder (its files as one run: one CSV per topic for the whole
/// run, and `restarts.csv` with each restart of the recorder, its hole and why).
pub fn export_csv(file: &Path, dir: &Path) -> Result<()> {
    let rec = read_noting_truncation(file)?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    if !rec.restarts.is_empty() {
        let path = dir.join("restarts.csv");
        let writing = || format!("writing {}", path.display());
        let mut w = csv::Writer::from_path(&path).with_context(writing)?;
        for r in &rec.restarts {
            w.serialize(RestartRow {
                before: &r.before,
                after: &r.after,
                last_seq: r.last_seq,
                next_seq: r.next_seq,
                samples_missing: r.samples_missing,
                last_sample_ns: r.last_sample_ns,
                next_sample_ns: r.next_sample_ns,
                gap_s: r.gap_s(),
                why: &r.why,
            })
            .with_context(writing)?;
        }
        w.flush().with_context(writing)?;
        println!("{} ({} rows)", path.display(), rec.restarts.len());
    }
    for (topic, count) in rec.topics() {
        let mut columns: Vec<String> = Vec::new();
        for m in rec.topic(&topic) {
            if let serde_json::Value::Object(o) = &m.value {
                for k in o.keys() {
                    if !columns.contains(k) {
                        columns.push(k.clone());
                    }
                }
            }
        }
        let name = topic.trim_start_matches('/').replace('/', "_");
        let path = dir.join(format!("{name}.csv"));
        let writing = || format!("writing {}", path.display());
        let mut w = csv::Writer::from_path(&path).with_context(writing)?;
        w.write_record(std::iter::once("log_time_ns").chain(columns.iter().map(String::as_str)))
            .with_context(writing)?;
        for m in rec.topic(&topic) {
            let row = std::iter::once(m.log_time_ns.to_string()).chain(
                columns
                    .iter()
                    .map(|c| m.value.get(c).map(cell).unwrap_or_default()),
            );
            w.write_record(row).with_context(writing)?;
        }
        w.flush().with_context(writing)?;
        println!("{} ({count} rows)", path.display());
    }
    Ok(())
}

/// The voltage at one controller switch of a recording.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct SwitchJump {
    /// The first sample the new instance answered.
    pub seq: u64,
    /// The instance that answered the sample before.
    pub from_instance: u64,
    /// The instance that answered from `seq` on.
    pub to_instance: u64,
    /// |u(seq) − u(seq − 1)| (V).
    pub jump_v: f64,
    /// |u(seq − 1) − u(seq − 2)|: the step-to-step change just before (V).
    pub before_v: f64,
    /// The instance whose command the actuator applied at `seq`.
    pub applied_instance: u64,
}

/// Every instance switch the supervisor scheduled and committed in a recording, with the
/// applied voltage around it; and how many switches could not be measured (a sample next to
/// the switch is missing: the loop itself missed that period).
pub fn switch_jumps(rec: &Recording) -> Result<(Vec<SwitchJump>, usize)> {
    let mut applied: BTreeMap<u64, f64> = BTreeMap::new();
    let mut by: BTreeMap<u64, u64> = BTreeMap::new();
    for a in rec.all::<ActuatorStatus>()? {
        if a.seq != 0 {
            applied.insert(a.seq, a.applied_v);
            by.insert(a.seq, a.instance_id);
        }
    }
    let states = rec.all::<SupervisorState>()?;
    let mut out = Vec::new();
    let mut unmeasured = 0;
    for (i, st) in states.iter().enumerate() {
        let (at, to) = (st.instance_switch_seq, st.next_instance);
        if at == 0 || to == 0 {
            continue;
        }
        let committed = states[i + 1..]
            .iter()
            .find(|s| s.instance_switch_seq != at)
            .is_some_and(|s| s.active_instance == to);
        if !committed {
            continue;
        }
        let (Some(&u0), Some(&u1), Some(&u2)) = (
            applied.get(&at),
            applied.get(&(at - 1)),
            applied.get(&(at - 2)),
        ) else {
            unmeasured += 1;
            continue;
        };
        out.push(SwitchJump {
            seq: at,
            from_instance: st.active_instance,
            to_instance: to,
            jump_v: (u0 - u1).abs(),
            before_v: (u1 - u2).abs(),
            applied_instance: by.get(&at).copied().unwrap_or(0),
        });
    }
    Ok((out, unmeasured))
}
