//! `rig up` (the supervisor in the foreground, with its report) and the operator's commands
//! that talk to a running supervisor through [`supervisor::client`]: `rig status`, `rig mode`,
//! `rig move`, `rig impulse`, `rig kill`, `rig down`.

use anyhow::{anyhow, bail, Result};
use flexdamp_msg::operator::{ControllerRef, ProcessTarget, Request};
use flexdamp_msg::RigMode;
use std::path::Path;
use supervisor::client::{message, swap_and_wait, OperatorClient};
use supervisor::up::{Supervisor, UpOptions};

/// What `rig up --json` prints.
#[derive(serde::Serialize)]
struct UpReport<'a> {
    run: &'a supervisor::up::UpReport,
    /// The live tip's settling time (s), when it settled.
    settling_s: Option<f64>,
    settling: Option<flexdamp_sim::metrics::Settling>,
    /// The live tip's way to rest.
    rest: Option<flexdamp_sim::experiment::TipRest>,
    pd_alone_settling_s: Option<f64>,
    pd_alone: Option<flexdamp_sim::metrics::Settling>,
    pd_alone_rest: flexdamp_sim::experiment::TipRest,
    peak_voltage: Option<f64>,
    recording: &'a str,
    recorder: Option<recorder::RecorderSummary>,
}

/// `rig up`.
pub fn up(opts: &UpOptions) -> Result<()> {
    let term = flexdamp_runtime::process::termination_flag()?;
    let mut sup = Supervisor::new(opts, term)?;
    if !opts.json {
        println!(
            "rig up: deployment {:?}, {} Hz, run folder {}",
            sup.config().deployment.prefix,
            sup.config().model.sample_rate_hz,
            sup.run_dir().display()
        );
        if let Some(url) = sup.live_view() {
            println!(
                "rig up: live view on {url} (Foxglove, Lichtblick, PlotJuggler: open a Foxglove \
                 WebSocket connection)"
            );
        }
    }
    let outcome = sup.launch().and_then(|()| sup.run());
    let leftovers = sup.shutdown();
    outcome?;
    let report = sup.report(leftovers);
    let recording = report
        .recordings
        .first()
        .cloned()
        .ok_or_else(|| anyhow!("no recording was made"))?;
    // The whole run: every recorder incarnation's file, restarts noted.
    let rec = recorder::Recording::read_partial(sup.run_dir())?;
    let summary = rec
        .all::<recorder::RecorderSummary>()
        .ok()
        .and_then(|s| s.last().copied());
    let cfg = sup.config().clone();
    let dep = sup.deployment().clone();
    let live = desk::recording::live_run(&rec, &report.controller, dep.added_mass_g).ok();
    let pd = flexdamp_sim::experiment::run(&cfg, None, dep.added_mass_g, dep.seed)
        .map_err(|e| anyhow!("the offline PD-alone run: {e}"))?;
    let seconds =
        |s: Option<flexdamp_sim::metrics::Settling>| s.filter(|s| s.settled).map(|s| s.seconds);
    let doc = UpReport {
        run: &report,
        settling_s: seconds(live.as_ref().and_then(|r| r.settling)),
        settling: live.as_ref().and_then(|r| r.settling),
        rest: live.as_ref().map(|r| r.rest),
        pd_alone_settling_s: seconds(pd.settling),
        pd_alone: pd.settling,
        pd_alone_rest: pd.rest,
        peak_voltage: live.as_ref().map(|r| r.peak_voltage_v),
        recording: &recording,
        recorder: summary,
    };
    if opts.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        let fmt = |s: Option<flexdamp_sim::metrics::Settling>| match s {
            Some(s) if s.settled => format!("{:.2} s", s.seconds),
            Some(s) => format!("> {:.1} s (not settled)", s.seconds),
            None => "-".into(),
        };
        for t in &report.transitions {
            println!("  {t}");
        }
        println!(
            "  tip settling: {} (live, {}) | PD alone {} (offline, same rig)",
            fmt(live.as_ref().and_then(|r| r.settling)),
            report.controller,
            fmt(pd.settling)
        );
        if let Some(r) = live.as_ref().map(|r| r.rest) {
            let o = |v: Option<f64>| v.map_or("not at rest".into(), |v| format!("{v:.2} s"));
            println!(
                "  tip at rest (±2 mm for good): {} [±1 mm: {}]; peak |tip| {:.0} mm during the \
                 move, {:.0} mm after",
                o(r.rest_s),
                o(r.rest_1mm_s),
                r.peak_tip_move_m * 1e3,
                r.peak_tip_after_m * 1e3
            );
            println!(
                "  at rest from {} s after the move's start (±0.5 mm for good / tip p-p mm / \
                 joint off its setpoint mrad / voltage RMS [about its mean] mV): {}",
                flexdamp_sim::experiment::AT_REST_FROM_S,
                desk::experiment::at_rest_cell(&r)
            );
        }
        let n = |f: fn(&recorder::RecorderSummary) -> u64| {
            summary.as_ref().map_or("?".into(), |s| f(s).to_string())
        };
        println!(
            "  recording: {} ({} records, {} write errors, {} samples missing)",
            recording,
            n(|s| s.records_written),
            n(|s| s.write_errors),
            n(|s| s.samples_missing),
        );
        for r in &rec.restarts {
            println!("  {}", r.describe());
        }
        println!(
            "  runtime assurance: {} fallbacks{}",
            report.fallbacks.len(),
            report
                .fallbacks
                .iter()
                .map(|f| format!("; {} at {:.1} s → {}", f.monitor, f.time_s, f.to))
                .collect::<String>()
        );
        if !report.leftover_files.is_empty() {
            println!("  left behind: {:?}", report.leftover_files);
        }
    }
    if !report.leftover_files.is_empty() {
        bail!(
            "{} files of the deployment were left behind",
            report.leftover_files.len()
        );
    }
    Ok(())
}

/// `rig status [--json]`.
pub fn status(config: Option<&Path>, json: bool) -> Result<()> {
    let v = OperatorClient::connect(config)?.status()?;
    if json {
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "mode {}  active instance {} ({})  loop {:.1} Hz (nominal {})  uptime {:.1} s",
        v.mode.name(),
        v.active_controller.instance_id,
        v.active_controller.controller,
        v.loop_rate_hz,
        v.nominal_rate_hz,
        v.uptime_s,
    );
    println!(
        "latency sensor→DAC p50 {:.0} µs  p99 {:.0} µs  max {:.0} µs;  missed periods {}, safe actions {}, refused commands {}",
        v.latency_us.p50,
        v.latency_us.p99,
        v.latency_us.max,
        v.deadline_misses.sensor_missed_periods,
        v.deadline_misses.actuator_safe_actions,
        v.deadline_misses.refused_commands,
    );
    match &v.bus {
        Some(b) => println!(
            "io {}: bus {:?}, {} devices, AL {:?}, wkc {}/{}; round trip {:.0} µs (max {:.0}); {} exchanges, {} lost, {} wkc errors, {} grid instants missed, {} OP requests, {} re-inits",
            v.io,
            b.state,
            b.devices,
            b.al_states,
            b.last_wkc,
            b.expected_wkc,
            b.last_rtt_us,
            b.max_rtt_us,
            b.exchanges,
            b.lost,
            b.wkc_errors,
            b.missed_grid,
            b.op_requests,
            b.reinits
        ),
        None => println!("io {}", v.io),
    }
    if let Some(url) = &v.live_view {
        match &v.live_clients {
            Some(l) => println!(
                "live view {url}: {} foxglove.sdk.v1 and {} foxglove.websocket.v1 clients; {} + {} messages sent, {} dropped by slow clients, {} connections refused",
                l.sdk_clients,
                l.classic_clients,
                l.sdk_messages,
                l.classic_messages,
                l.classic_dropped,
                l.refused
            ),
            None => println!("live view {url}: no report from the recorder yet"),
        }
    }
    println!(
        "{:<16} {:>8} {:>11} {:>9} {:>9} {:>10}",
        "process", "pid", "state", "restarts", "instance", "beat (ms)"
    );
    for p in &v.processes {
        println!(
            "{:<16} {:>8} {:>11} {:>9} {:>9} {:>10}",
            p.name,
            p.pid,
            serde_json::to_value(p.state)
                .ok()
                .and_then(|s| s.as_str().map(str::to_string))
                .unwrap_or_default(),
            p.restarts,
            p.instance_id,
            p.heartbeat_age_ms.map_or("-".into(), |a| format!("{a:.0}")),
        );
    }
    for f in &v.foreign {
        println!(
            "FOREIGN {:<8} {:>8}  not launched by this supervisor, seen at {:.1} s: {}",
            f.node, f.pid, f.seen_s, f.action
        );
    }
    if let Some(f) = v.fallbacks.last() {
        println!(
            "fallbacks {}; last at {:.1} s: {} (instance {}) → {}: {} ({:.0} ms)",
            v.fallbacks_total,
            f.time_s,
            f.from_controller,
            f.from_instance,
            f.to,
            f.monitor,
            f.detect_ms
        );
    }
    let r = &v.reengage;
    println!(
        "re-engagement: policy {}, {}{}{}; {} so far",
        r.policy,
        r.state,
        r.instance
            .map_or(String::new(), |i| format!(" (instance {i})")),
        if r.detail.is_empty() {
            String::new()
        } else {
            format!(": {}", r.detail)
        },
        r.reengaged_total
    );
    Ok(())
}

pub fn mode(config: Option<&Path>, mode: &str) -> Result<()> {
    let m = match mode {
        "off" => RigMode::Off,
        "pd" => RigMode::Pd,
        "damping" => RigMode::Damping,
        "hold" => RigMode::SafeHold,
        other => bail!("mode {other:?}: expected off, pd, damping or hold"),
    };
    simple(config, &Request::Mode { mode: m })
}

/// Sends one request that must be done and prints what was done.
pub fn simple(config: Option<&Path>, req: &Request) -> Result<()> {
    let r = OperatorClient::connect(config)?.done(req)?;
    println!("{}", message(&r));
    Ok(())
}

/// `rig down`: the supervisor shuts the deployment down in order; with no supervisor (it
/// died and nobody adopted its loop), the orphaned loop is stopped in the same order here.
pub fn down(config: Option<&Path>, supervisor_only: bool) -> Result<()> {
    if supervisor::client::supervisor_alive(config)? {
        return simple(config, &Request::Down);
    }
    if supervisor_only {
        println!("rig down: no supervisor; the loop is left for the next one to adopt");
        return Ok(());
    }
    let cfg = supervisor::client::deployment_config(config)?;
    let s = supervisor::orphans::stop(&cfg.deployment)?;
    if s.stopped.is_empty() {
        println!(
            "rig down: nothing of deployment {:?} runs",
            cfg.deployment.prefix
        );
    } else {
        let list: Vec<String> = s
            .stopped
            .iter()
            .map(|(n, pid)| format!("{n} ({pid})"))
            .collect();
        println!(
            "rig down: no supervisor; stopped the orphaned loop in order: {}",
            list.join(", ")
        );
    }
    if !s.leftovers.is_empty() {
        bail!(
            "{} files of the deployment were left behind: {:?}",
            s.leftovers.len(),
            s.leftovers
        );
    }
    Ok(())
}

/// `rig kill NAME[#INSTANCE]`.
pub fn kill(config: Option<&Path>, process: &str) -> Result<()> {
    let target = ProcessTarget::parse(process).map_err(|e| anyhow!("rig kill {e}"))?;
    simple(config, &Request::Kill { target })
}

/// `rig swap --controller PRESET | --design FILE`: starts the swap and waits for its outcome
/// (switched, or abandoned and why).
pub fn swap(config: Option<&Path>, controller: Option<&str>, design: Option<&Path>) -> Result<()> {
    let c = match (controller, design) {
        (Some(c), None) => ControllerRef::Preset(c.to_string()),
        (None, Some(d)) => {
            let abs = std::fs::canonicalize(d)
                .map_err(|e| anyhow!("design file {}: {e}", d.display()))?;
            ControllerRef::Design(abs.display().to_string())
        }
        _ => bail!("rig swap: give exactly one of --controller PRESET or --design FILE"),
    };
    let rec = swap_and_wait(config, &c, |started| println!("{started}"))?;
    println!(
        "swap {}: switched to instance {} ({}) at sample {}, {:.1} ms after the request",
        rec.id,
        rec.to_instance,
        rec.to_controller,
        rec.switch_seq.map_or("?".into(), |s| s.to_string()),
        rec.request_to_switch_ms.unwrap_or(f64::NAN)
    );
    Ok(())
}
