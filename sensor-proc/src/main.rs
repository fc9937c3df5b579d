//! `sensor-proc`: the loop clock. On absolute deadlines (CLOCK_MONOTONIC, TIMER_ABSTIME) at
//! `model.sample_rate_hz`, on the global grid of the period (so a sample's sequence number is
//! its deadline divided by the period, continuous across a restart), it reads the rig through
//! `RigIo`, converts to SI, validates (flagged values are never passed on as data),
//! timestamps, publishes a `SensorSample` and notifies; a heartbeat ten times a second.
//! Must not run a controller or touch the DAC.

use anyhow::Result;
use clap::Parser;
use flexdamp_control::pipeline::SensorStage;
use flexdamp_control::rig_io::RigIo;
use flexdamp_msg::Heartbeat;
use flexdamp_runtime::health::HeartbeatClock;
use flexdamp_runtime::ipc::{notifier, publisher, services};
use flexdamp_runtime::process::{CommonArgs, ProcessContext};
use flexdamp_runtime::rt::PeriodicClock;
use flexdamp_runtime::sim_io::SimRigIo;

#[derive(Parser)]
#[command(about = "Acquisition and the loop clock")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let ctx = ProcessContext::start("sensor-proc", args.common.config.as_deref())?;
    let mut io = SimRigIo::new(&ctx.node, flexdamp_runtime::sim_io::grid_wait_ns(&ctx.cfg))?;
    run(&ctx, &args, &mut io)
}

/// The loop on any rig: only [`RigIo`] is asked of it.
fn run<R: RigIo>(ctx: &ProcessContext, args: &Args, io: &mut R) -> Result<()> {
    let cfg = &ctx.cfg;
    let samples = publisher(&ctx.node, services::SENSOR)?;
    let heartbeats = publisher(&ctx.node, services::HEARTBEAT)?;
    let notifier = notifier(&ctx.node, services::SENSOR)?;
    let mut stage = SensorStage::new(cfg);
    let mut beat = HeartbeatClock::new(flexdamp_msg::ProcessKind::Sensor, 0);
    ctx.enter_realtime_from(&args.common);
    let period_ns = (1e9 / cfg.model.sample_rate_hz).round() as u64;
    let mut clock = PeriodicClock::aligned(period_ns);
    tracing::info!(rate_hz = cfg.model.sample_rate_hz, "sensor-proc running");
    let mut published = 0u64;
    let mut last_seq = 0u64;
    while !ctx.terminating() {
        // The index from time zero: the sample's number on the global grid.
        let tick = clock.wait(0);
        // One timestamp per cycle: the deadline, the instant the DAQ converts at.
        let mut sample = stage.acquire(io, tick.deadline_ns, tick.index);
        sample.t_woke_ns = tick.woke_ns;
        sample.t_published_ns = flexdamp_runtime::rt::now_ns();
        if samples.send_copy(sample).is_ok() {
            published += 1;
            last_seq = tick.index;
        }
        let _ = notifier.notify();
        if let Some(hb) = beat.due(tick.woke_ns) {
            let _ = heartbeats.send_copy(Heartbeat {
                loops: published,
                missed: clock.missed,
                refused: io.latch_reads(),
                last_seq,
                ..hb
            });
        }
    }
    let _ = heartbeats.send_copy(Heartbeat {
        loops: published,
        missed: clock.missed,
        last_seq,
        ..beat.now(flexdamp_runtime::rt::now_ns())
    });
    tracing::info!(
        published,
        missed_periods = clock.missed,
        stale_reads = io.stale_reads(),
        latch_reads = io.latch_reads(),
        "sensor-proc stopped"
    );
    Ok(())
}
