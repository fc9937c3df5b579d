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
use flexdamp_msg::Heartbeat;
use flexdamp_runtime::health::HeartbeatClock;
use flexdamp_runtime::ipc::{publisher, services};
use flexdamp_runtime::process::{CommonArgs, ProcessContext};
use flexdamp_runtime::rt::now_ns;
use recorder::channels::{self, Sink};
use recorder::{topics, RecordingWriter, RunInfo};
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

fn main() -> Result<()> {
    let args = Args::parse();
    let ctx = ProcessContext::start("recorder", args.common.config.as_deref())?;
    let node = &ctx.node;
    // Every recorded service of the channel table, with its buffer.
    let mut taps = channels::subscribe(node)?;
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
    channels::declare(&mut rec)?;
    let mut sink = Sink::new(rec, run_info);
    tracing::info!(out = %args.out.display(), "recorder running");

    let mut draining_last = false;
    loop {
        let stop = ctx.terminating();
        for tap in &mut taps {
            tap.drain(&mut sink);
        }
        let now = now_ns();
        if let Some(hb) = beat.due(now) {
            let _ = heartbeats_out.send_copy(Heartbeat {
                loops: sink.writer.written,
                missed: sink.writer.write_errors
                    + sink
                        .samples
                        .missing
                        .saturating_sub(sink.sensor_missed_periods),
                last_seq: sink.samples.last.unwrap_or(0),
                ..hb
            });
        }
        if let (Some(out), Some(l)) = (&live_out, sink.writer.live_stats()) {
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
    let summary = sink.summary();
    let mut rec = sink.writer;
    rec.write(topics::SUMMARY, now_ns(), &summary);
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
