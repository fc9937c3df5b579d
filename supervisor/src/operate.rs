//! `rig up` (the supervisor in the foreground, with its report) and the operator's commands
//! that talk to a running supervisor over iceoryx2 request-response: `rig status`, `rig mode`,
//! `rig move`, `rig impulse`, `rig kill`, `rig down`.

use crate::up::{Supervisor, UpOptions};
use anyhow::{anyhow, bail, Result};
use flexdamp_msg::operator::{
    ControllerRef, ProcessTarget, Reply, Request, StatusReport, SwapRecord,
};
use flexdamp_msg::{OperatorRequest, RigMode};
use std::path::Path;
use std::time::Duration;

/// What `rig up --json` prints.
#[derive(serde::Serialize)]
struct UpReport<'a> {
    run: &'a crate::up::UpReport,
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
            println!("rig up: live view on {url} (Foxglove → Open connection)");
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
    let rec = recorder::Recording::read_partial(Path::new(&recording))?;
    let summary = rec
        .all::<recorder::RecorderSummary>()
        .ok()
        .and_then(|s| s.last().copied());
    let cfg = sup.config().clone();
    let dep = sup.deployment().clone();
    let live = crate::recording_cmd::live_run(&rec, &report.controller, dep.added_mass_g).ok();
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

/// A connection to the running supervisor's operator service.
pub struct OperatorClient {
    prefix: String,
    client: flexdamp_runtime::ipc::OperatorClient,
    _node: flexdamp_runtime::ipc::IpcNode,
}

impl OperatorClient {
    /// Connects to the supervisor of the deployment `config` names. Errors in one line: no
    /// supervisor.
    pub fn connect(config: Option<&Path>) -> Result<Self> {
        let dep = crate::deploy::Deployment::load(config)?;
        let base = config
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_else(|| ".".into());
        let cfg = dep.rig_config(&base)?;
        let d = flexdamp_runtime::ipc::Domain::new(&cfg.deployment)?;
        let prefix = cfg.deployment.prefix.clone();
        let none = || {
            anyhow!(
                "no supervisor is running for deployment {prefix:?} (start one with `rig up --keep-running`)"
            )
        };
        if !flexdamp_runtime::ipc::operator_service_exists(&d) {
            return Err(none());
        }
        let node = d.node(&format!("rig-cli-{}", std::process::id()))?;
        let client = flexdamp_runtime::ipc::operator_client(&node).map_err(|_| none())?;
        Ok(OperatorClient {
            prefix,
            client,
            _node: node,
        })
    }

    /// One request, its answer (a refusal included).
    pub fn call(&self, req: &Request) -> Result<Reply> {
        let wire = OperatorRequest::new(req).map_err(|e| anyhow!("the request: {e}"))?;
        let pending = self
            .client
            .send_copy(wire)
            .map_err(|e| anyhow!("the request could not be sent: {e:?}"))?;
        let deadline = std::time::Instant::now() + Duration::from_secs(3);
        while std::time::Instant::now() < deadline {
            if let Ok(Some(r)) = pending.receive() {
                return r
                    .reply()
                    .map_err(|e| anyhow!("the supervisor's answer cannot be read: {e}"));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        bail!(
            "the supervisor of deployment {:?} did not answer within 3 s",
            self.prefix
        )
    }

    /// One request that must be done; a refusal is an error with its reason.
    pub fn done(&self, req: &Request) -> Result<Reply> {
        match self.call(req)? {
            Reply::Refused { reason } => bail!("{reason}"),
            r => Ok(r),
        }
    }

    pub fn status(&self) -> Result<StatusReport> {
        match self.done(&Request::Status)? {
            Reply::Status(s) => Ok(*s),
            other => bail!("expected a status report, got {other:?}"),
        }
    }
}

/// What a reply says, for the terminal.
pub fn message(r: &Reply) -> String {
    match r {
        Reply::Done { message } | Reply::SwapStarted { message, .. } => message.clone(),
        Reply::Refused { reason } => reason.clone(),
        Reply::Status(s) => serde_json::to_string_pretty(s).unwrap_or_default(),
    }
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

/// Sends a swap request and waits for its record in the supervisor's swap history; an
/// abandoned swap is an error with its reason.
pub fn swap_and_wait(
    config: Option<&Path>,
    controller: &ControllerRef,
    on_start: impl FnOnce(&str),
) -> Result<SwapRecord> {
    let client = OperatorClient::connect(config)?;
    let started = client.done(&Request::Swap {
        controller: controller.clone(),
    })?;
    let Reply::SwapStarted { id, message, .. } = started else {
        bail!("unexpected answer to a swap: {started:?}");
    };
    on_start(&message);
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while std::time::Instant::now() < deadline {
        if let Some(rec) = client.status()?.swap_record(id).cloned() {
            if rec.switched {
                return Ok(rec);
            }
            bail!("swap {id}: {}", rec.outcome);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    bail!("swap {id}: no outcome within 60 s")
}
