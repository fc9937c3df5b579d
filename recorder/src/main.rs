//! `recorder`: writes everything the deployment's services carry — samples, commands, actuator
//! statuses, supervisor state and events, heartbeats, the simulated truth — into one MCAP file.
//! A process of its own, at normal priority, with deep subscriber buffers: it is off the
//! real-time path and a stall here costs the loop nothing. Holes in the sample and actuator
//! sequences are written into the recording as annotations and counted; a record that cannot
//! be written is counted; the counts go into the file's last message, the log and the
//! heartbeat. The processes' own warnings and errors (`rig/process/log`) and the supervisor's
//! events become `foxglove.Log` records. With `--foxglove HOST:PORT` the same channels are
//! served live over the Foxglove WebSocket protocol ([`recorder::live`]). Must not publish
//! anything the loop consumes.

use anyhow::{Context, Result};
use clap::Parser;
use flexdamp_msg::{
    ActuatorStatus, BusStatus, ControlCommand, Heartbeat, PayloadEstimate, SensorSample, SimTruth,
    SupervisorState,
};
use flexdamp_runtime::health::HeartbeatClock;
use flexdamp_runtime::ipc::{publisher, services, subscriber_with_buffer, RECORDER_BUFFER};
use flexdamp_runtime::process::{CommonArgs, ProcessContext};
use flexdamp_runtime::rt::now_ns;
use recorder::{
    flat_schema, topics, EventRecord, GapRecord, RecorderSummary, RecordingWriter, RunInfo,
};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(about = "Records the deployment's services into an MCAP file")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// The MCAP file to write.
    #[arg(long)]
    out: PathBuf,
    /// What ran (`recorder::RunInfo` as JSON, the supervisor's `run.json`): recorded as the
    /// file's `run` metadata, with the files it lists attached.
    #[arg(long)]
    run_info: Option<PathBuf>,
    /// Serve the recorded channels live over the Foxglove WebSocket protocol on HOST:PORT
    /// (`foxglove.sdk.v1`/`v1.1` and the classic `foxglove.websocket.v1`).
    #[arg(long)]
    foxglove: Option<recorder::live::LiveAddr>,
    /// This recorder restarts the run's recording: how the previous recorder ended (the
    /// supervisor's words), recorded as the file's `restart` metadata.
    #[arg(long, value_name = "TEXT")]
    previous_exit: Option<String>,
}

/// Holes in a sequence that should increase by one.
#[derive(Default)]
struct SeqTracker {
    last: Option<u64>,
    gaps: u64,
    missing: u64,
}

impl SeqTracker {
    fn see(&mut self, seq: u64) -> Option<(u64, u64)> {
        let gap = match self.last {
            Some(last) if seq > last + 1 => {
                self.gaps += 1;
                self.missing += seq - last - 1;
                Some((last, seq))
            }
            _ => None,
        };
        if self.last.is_none_or(|l| seq > l) {
            self.last = Some(seq);
        }
        gap
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    let ctx = ProcessContext::start("recorder", args.common.config.as_deref())?;
    let node = &ctx.node;
    let buf = RECORDER_BUFFER;
    let samples = subscriber_with_buffer(node, services::SENSOR, buf)?;
    let commands = subscriber_with_buffer(node, services::COMMAND, buf)?;
    let statuses = subscriber_with_buffer(node, services::ACTUATOR, buf)?;
    let states = subscriber_with_buffer(node, services::SUPERVISOR_STATE, buf)?;
    let events = subscriber_with_buffer(node, services::SUPERVISOR_EVENT, buf)?;
    let heartbeats_in = subscriber_with_buffer(node, services::HEARTBEAT, buf)?;
    let truth = subscriber_with_buffer(node, services::SIM_TRUTH, buf)?;
    let process_logs = subscriber_with_buffer(node, services::PROCESS_LOG, 256)?;
    let payloads = subscriber_with_buffer(node, services::PAYLOAD, 256)?;
    // 10 Hz, from ethercat-io on a real segment; silent with io = "sim".
    let buses = subscriber_with_buffer(node, services::HW_BUS, 256)?;
    let heartbeats_out = publisher(node, services::HEARTBEAT)?;
    let mut beat = HeartbeatClock::new(flexdamp_msg::ProcessKind::Recorder, 0);
    if let Some(dir) = args.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut rec = RecordingWriter::create(&args.out)?;
    if let Some(previous_exit) = &args.previous_exit {
        rec.restart_info(&recorder::RecorderRestart {
            previous_exit: previous_exit.clone(),
            started_ns: now_ns(),
        })?;
    }
    let mut live_out = None;
    if let Some(addr) = &args.foxglove {
        let view = recorder::live::LiveView::start(addr, "rig")?;
        tracing::info!(
            "live view: Foxglove, Lichtblick, PlotJuggler → ws://{}:{} (foxglove.sdk.v1, \
             foxglove.websocket.v1)",
            addr.host,
            view.port()
        );
        rec.serve_live(view);
        live_out = Some(publisher(node, services::LIVE_VIEW)?);
    }
    let mut next_live_ns = 0u64;
    let mut run_info: Option<RunInfo> = None;
    if let Some(path) = &args.run_info {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the run information {}", path.display()))?;
        let info: RunInfo = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a run information file", path.display()))?;
        rec.run_info(&info)?;
        for file in &info.attachments {
            let media = if file.ends_with(".toml") {
                "application/toml"
            } else {
                "application/octet-stream"
            };
            rec.attach_file(std::path::Path::new(file), media, now_ns())?;
        }
        run_info = Some(info);
    }
    rec.channel(
        topics::SENSOR,
        "rig.SensorSample",
        &flat_schema::<SensorSample>("SensorSample"),
    )?;
    rec.channel(
        topics::COMMAND,
        "rig.ControlCommand",
        &flat_schema::<ControlCommand>("ControlCommand"),
    )?;
    rec.channel(
        topics::ACTUATOR,
        "rig.ActuatorStatus",
        &flat_schema::<ActuatorStatus>("ActuatorStatus"),
    )?;
    rec.channel(
        topics::STATE,
        "rig.SupervisorState",
        &flat_schema::<SupervisorState>("SupervisorState"),
    )?;
    rec.channel(
        topics::HEARTBEAT,
        "rig.Heartbeat",
        &flat_schema::<Heartbeat>("Heartbeat"),
    )?;
    rec.channel(
        topics::TRUTH,
        "rig.SimTruth",
        &flat_schema::<SimTruth>("SimTruth"),
    )?;
    rec.channel(
        topics::EVENT,
        "rig.SupervisorEvent",
        &flat_schema::<EventRecord>("SupervisorEvent"),
    )?;
    rec.channel(topics::GAP, "rig.Gap", &flat_schema::<GapRecord>("Gap"))?;
    rec.channel(topics::LOG, "foxglove.Log", recorder::FOXGLOVE_LOG_SCHEMA)?;
    rec.channel(
        topics::PAYLOAD,
        "rig.PayloadEstimate",
        &flat_schema::<PayloadEstimate>("PayloadEstimate"),
    )?;
    rec.channel(
        topics::BUS,
        "rig.BusStatus",
        &flat_schema::<BusStatus>("BusStatus"),
    )?;
    rec.channel(
        topics::SUMMARY,
        "rig.RecorderSummary",
        &flat_schema::<RecorderSummary>("RecorderSummary"),
    )?;
    tracing::info!(out = %args.out.display(), "recorder running");

    let mut sample_seq = SeqTracker::default();
    let mut actuator_seq = SeqTracker::default();
    let mut summary = RecorderSummary::default();
    let mut draining_last = false;
    loop {
        let stop = ctx.terminating();
        while let Ok(Some(s)) = samples.receive() {
            if let Some((a, b)) = sample_seq.see(s.seq) {
                rec.write(
                    topics::GAP,
                    s.t_sample_ns,
                    &GapRecord {
                        topic: topics::SENSOR.into(),
                        after_seq: a,
                        next_seq: b,
                        missing: b - a - 1,
                    },
                );
            }
            rec.write(topics::SENSOR, s.t_sample_ns, &*s);
        }
        while let Ok(Some(c)) = commands.receive() {
            rec.write(topics::COMMAND, c.t_published_ns, &*c);
        }
        while let Ok(Some(st)) = statuses.receive() {
            if st.seq != 0 {
                if let Some((a, b)) = actuator_seq.see(st.seq) {
                    rec.write(
                        topics::GAP,
                        st.t_dac_written_ns,
                        &GapRecord {
                            topic: topics::ACTUATOR.into(),
                            after_seq: a,
                            next_seq: b,
                            missing: b - a - 1,
                        },
                    );
                }
            }
            rec.write(topics::ACTUATOR, st.t_dac_written_ns, &*st);
        }
        while let Ok(Some(st)) = states.receive() {
            rec.write(topics::STATE, st.t_published_ns, &*st);
        }
        while let Ok(Some(e)) = events.receive() {
            rec.write(
                topics::EVENT,
                e.t_ns,
                &EventRecord {
                    t_ns: e.t_ns,
                    kind: e.kind_name().into(),
                    text: e.text().into(),
                },
            );
            let failure = flexdamp_msg::EventKind::ALL
                .iter()
                .find(|k| **k as u32 == e.kind)
                .is_some_and(|k| k.is_failure());
            rec.write(
                topics::LOG,
                e.t_ns,
                &recorder::FoxgloveLog {
                    timestamp: recorder::FoxgloveTime::of(e.t_ns, run_info.as_ref()),
                    level: if failure { 3 } else { 2 },
                    message: e.text().into(),
                    name: "supervisor".into(),
                    file: e.kind_name().into(),
                    line: 0,
                },
            );
        }
        while let Ok(Some(p)) = payloads.receive() {
            rec.write(topics::PAYLOAD, p.t_ns, &*p);
        }
        while let Ok(Some(b)) = buses.receive() {
            rec.write(topics::BUS, b.t_ns, &*b);
        }
        while let Ok(Some(l)) = process_logs.receive() {
            rec.write(
                topics::LOG,
                l.t_ns,
                &recorder::FoxgloveLog {
                    timestamp: recorder::FoxgloveTime::of(l.t_ns, run_info.as_ref()),
                    level: l.level as u8,
                    message: l.text().into(),
                    name: l.process_name(),
                    file: l.source().into(),
                    line: l.line,
                },
            );
        }
        while let Ok(Some(h)) = heartbeats_in.receive() {
            if h.kind() == Some(flexdamp_msg::ProcessKind::Sensor) {
                summary.sensor_missed_periods = h.missed;
            }
            rec.write(topics::HEARTBEAT, h.t_ns, &*h);
        }
        while let Ok(Some(t)) = truth.receive() {
            rec.write(topics::TRUTH, t.t_ns, &*t);
        }
        summary.records_written = rec.written;
        summary.write_errors = rec.write_errors;
        summary.sample_gaps = sample_seq.gaps;
        summary.samples_missing = sample_seq.missing;
        summary.actuator_gaps = actuator_seq.gaps;
        summary.actuator_missing = actuator_seq.missing;
        let now = now_ns();
        if let Some(hb) = beat.due(now) {
            let _ = heartbeats_out.send_copy(Heartbeat {
                loops: rec.written,
                missed: rec.write_errors
                    + sample_seq
                        .missing
                        .saturating_sub(summary.sensor_missed_periods),
                last_seq: sample_seq.last.unwrap_or(0),
                ..hb
            });
        }
        if let (Some(out), Some(l)) = (&live_out, rec.live_stats()) {
            if now >= next_live_ns {
                next_live_ns = now + 1_000_000_000;
                let _ = out.send_copy(flexdamp_msg::LiveViewStatus {
                    t_ns: now,
                    port: u32::from(l.port),
                    sdk_clients: l.sdk_clients as u32,
                    classic_clients: l.classic_clients as u32,
                    _reserved: 0,
                    sdk_messages: l.sdk_messages,
                    classic_messages: l.classic_messages,
                    classic_dropped: l.classic_dropped,
                    refused: l.refused,
                });
            }
        }
        if draining_last {
            break;
        }
        if stop {
            // One more pass for what the others sent on their way out.
            draining_last = true;
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    rec.write(topics::SUMMARY, now_ns(), &summary);
    summary.records_written = rec.written;
    let written = rec.written;
    let errors = rec.write_errors;
    let live = rec.live_stats();
    rec.finish()?;
    tracing::info!(
        out = %args.out.display(),
        records = written,
        write_errors = errors,
        sample_gaps = summary.sample_gaps,
        samples_missing = summary.samples_missing,
        sensor_missed_periods = summary.sensor_missed_periods,
        live_messages_sdk = live.map_or(0, |l| l.sdk_messages),
        live_messages_classic = live.map_or(0, |l| l.classic_messages),
        live_dropped_classic = live.map_or(0, |l| l.classic_dropped),
        "recorder stopped"
    );
    Ok(())
}
