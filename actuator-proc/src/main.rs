//! `actuator-proc`: the only writer of the DAC. Event-driven on the sensor and command events.
//! It applies a command only from the active controller instance and only for the newest
//! sample, once; adds the friction compensation, saturates, writes the DAC, publishes an
//! `ActuatorStatus`. Its own watchdog: no valid command within `deployment.command_deadline_s`
//! of a sample → hold the joint by a local PD on the newest encoder sample; 0 V when the sensor
//! data are stale too. Under a supervisor, the mode (OFF → 0 V, SAFE_HOLD → the local hold)
//! and the active instance come from its state, switching at a sample boundary.
//! Never beyond the voltage limit. Keeps the sensor→DAC latency histogram, reported in its
//! heartbeat. With `--spin-us` it polls for the command around the grid instant instead of
//! waiting for the wake-up; the deadline bounds the spin. Must not run the estimator.

use anyhow::Result;
use clap::Parser;
use flexdamp_control::pipeline::{ActuatorStage, Answer, Decision};
use flexdamp_control::rig_io::RigIo;
use flexdamp_msg::{ActuatorStatus, Heartbeat};
use flexdamp_runtime::health::{with_latency, HeartbeatClock};
use flexdamp_runtime::ipc::{attach, listener, notifier, publisher, services, subscriber, waitset};
use flexdamp_runtime::process::{CommonArgs, ProcessContext, SpinArgs};
use flexdamp_runtime::rt::{now_ns, sleep_until, spin_until, Wait};
use flexdamp_runtime::sim_io::SimRigIo;
use iceoryx2::prelude::*;
use std::time::Duration;

#[derive(Parser)]
#[command(about = "Saturation, friction compensation and the last-line watchdog")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    spin: SpinArgs,
    /// The controller instance to accept when not supervised (default:
    /// deployment.active_instance).
    #[arg(long)]
    active: Option<u64>,
}

/// The actuator's heartbeat: DAC writes, safe actions, refused commands, the newest sample,
/// the active instance, the latency percentiles. Real-time: yes.
fn heartbeat(
    hb: Heartbeat,
    stage: &ActuatorStage,
    writes: u64,
    last_seq: u64,
    hist: &hdrhistogram::Histogram<u64>,
) -> Heartbeat {
    with_latency(
        Heartbeat {
            loops: writes,
            missed: stage.safe_actions,
            refused: stage.refused,
            last_seq,
            instance_id: stage.active_instance,
            ..hb
        },
        hist,
    )
}

fn main() -> Result<()> {
    let args = Args::parse();
    let ctx = ProcessContext::start("actuator-proc", args.common.config.as_deref())?;
    let mut io = SimRigIo::new(&ctx.node, flexdamp_runtime::sim_io::grid_wait_ns(&ctx.cfg))?;
    run(&ctx, &args, &mut io)
}

/// The loop on any rig: only [`RigIo`] is asked of it.
fn run<R: RigIo>(ctx: &ProcessContext, args: &Args, io: &mut R) -> Result<()> {
    let cfg = &ctx.cfg;
    let node = &ctx.node;
    let samples = subscriber(node, services::SENSOR)?;
    let commands = subscriber(node, services::COMMAND)?;
    let states = subscriber(node, services::SUPERVISOR_STATE)?;
    let status = publisher(node, services::ACTUATOR)?;
    let heartbeats = publisher(node, services::HEARTBEAT)?;
    let status_event = notifier(node, services::ACTUATOR)?;
    let sensor_listener = listener(node, services::SENSOR)?;
    let command_listener = listener(node, services::COMMAND)?;
    let waitset = waitset()?;
    let _g1 = attach(&waitset, &sensor_listener)?;
    let _g2 = attach(&waitset, &command_listener)?;
    let mut stage = if args.common.supervised {
        ActuatorStage::new(cfg)
    } else {
        ActuatorStage::standalone(cfg, args.active.unwrap_or(cfg.deployment.active_instance))
    };
    let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?;
    let mut beat = HeartbeatClock::new(flexdamp_msg::ProcessKind::Actuator, 0);
    ctx.enter_realtime_from(&args.common);
    let period_ns = (1e9 / cfg.model.sample_rate_hz) as u64;
    let mut last_write_ns = now_ns();
    let mut writes = 0u64;
    let mut last_seq = 0u64;
    // After each DAC write: its latency and its status, with the timestamps of the sample
    // it answers.
    let written =
        |d: &Decision, t_sample: u64, t_rx: u64, hist: &mut hdrhistogram::Histogram<u64>| {
            let t = now_ns();
            if t_sample > 0 && t >= t_sample {
                let _ = hist.record((t - t_sample).max(1));
            }
            let _ = status.send_copy(ActuatorStatus {
                t_sample_ns: t_sample,
                t_received_ns: t_rx,
                t_dac_written_ns: t,
                ..d.status()
            });
            let _ = status_event.notify();
            t
        };
    tracing::info!(
        supervised = args.common.supervised,
        active_instance = stage.active_instance,
        "actuator-proc running"
    );
    let mut newest_sample_t = 0u64;
    let mut newest_rx = 0u64;
    let spin = args.spin.window();
    // Spin windows entered, and those an input arrived in.
    let (mut spins, mut spin_hits) = (0u64, 0u64);
    while !ctx.terminating() {
        let now = now_ns();
        let timeout = stage
            .time_to_deadline(now)
            .unwrap_or(period_ns)
            .clamp(1, period_ns);
        // The input awaited next: the newest sample's command, else the next sample.
        // The input awaited next: the newest sample's command, else (with a lead) the next
        // sample. With no lead the window opens only once the sample is in: on a core shared
        // with sensor-proc, a spin before the sample would starve it.
        let expected = stage.awaited_grid_ns(now, period_ns, spin.lead_ns > 0);
        match spin.plan(now, expected, timeout) {
            Wait::Spin { until_ns } => {
                spins += 1;
                if spin_until(until_ns, || {
                    samples.has_samples().unwrap_or(false)
                        || commands.has_samples().unwrap_or(false)
                }) {
                    spin_hits += 1;
                }
                let _ = sensor_listener.try_wait(|_| {});
                let _ = command_listener.try_wait(|_| {});
            }
            Wait::Sleep { until_ns } => sleep_until(until_ns),
            Wait::Block { timeout_ns } => {
                let _ = waitset.wait_and_process_once_with_timeout(
                    |_| {
                        let _ = sensor_listener.try_wait(|_| {});
                        let _ = command_listener.try_wait(|_| {});
                        CallbackProgression::Continue
                    },
                    Duration::from_nanos(timeout_ns),
                );
            }
        }
        while let Ok(Some(st)) = states.receive() {
            stage.on_state(&st);
        }
        let now = now_ns();
        while let Ok(Some(s)) = samples.receive() {
            // The previous sample, if unanswered, gets the safe action before the new one.
            let (t_prev, rx_prev) = (newest_sample_t, newest_rx);
            newest_sample_t = s.t_sample_ns;
            newest_rx = now;
            last_seq = s.seq;
            stage.sample_arrived(io, &s, now, |d, a| {
                let (t_sample, t_rx) = match a {
                    Answer::Late => (t_prev, rx_prev),
                    _ => (newest_sample_t, newest_rx),
                };
                last_write_ns = written(d, t_sample, t_rx, &mut hist);
                writes += 1;
            });
        }
        while let Ok(Some(c)) = commands.receive() {
            stage.command_arrived(io, &c, |d, _| {
                last_write_ns = written(d, c.t_sample_ns, now, &mut hist);
                writes += 1;
            });
        }
        let now = now_ns();
        let since = last_write_ns;
        stage.time_passed(io, now, since, |d, a| {
            let (t_sample, t_rx) = match a {
                Answer::KeepAlive => (0, 0),
                _ => (newest_sample_t, newest_rx),
            };
            last_write_ns = written(d, t_sample, t_rx, &mut hist);
            writes += 1;
        });
        io.flush();
        if let Some(hb) = beat.due(now) {
            let _ = heartbeats.send_copy(heartbeat(hb, &stage, writes, last_seq, &hist));
        }
    }
    // The last word: the DAC at 0 V (seq 0: it answers no sample).
    stage.keepalive_zero().write_to(io);
    io.flush();
    let _ = status.send_copy(ActuatorStatus {
        t_dac_written_ns: now_ns(),
        source: flexdamp_msg::Source::Zero as u32,
        ..ActuatorStatus::default()
    });
    let _ = status_event.notify();
    let _ = heartbeats.send_copy(heartbeat(
        beat.now(now_ns()),
        &stage,
        writes,
        last_seq,
        &hist,
    ));
    tracing::info!(
        writes,
        spins,
        spin_hits,
        safe_actions = stage.safe_actions,
        refused = stage.refused,
        latency_p50_us = hist.value_at_quantile(0.5) as f64 / 1e3,
        latency_p99_us = hist.value_at_quantile(0.99) as f64 / 1e3,
        latency_max_us = hist.max() as f64 / 1e3,
        "actuator-proc stopped, DAC at 0 V"
    );
    Ok(())
}
