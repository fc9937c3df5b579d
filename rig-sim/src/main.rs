//! `rig-sim`: the simulated rig. Runs the truth plant in real time and exposes what a DAQ card
//! would — encoder counts, raw wrist torque, the DAC register — over iceoryx2. Like a
//! hardware-timed card it converts on the loop's grid and publishes registers stamped tₙ, as
//! soon as they are known (once the write answering sample n − 1 is in: usually well before
//! tₙ), so sensor-proc reads them at tₙ without a round trip. A DAC write takes effect when it
//! arrives (the plant is advanced to that instant first); a latch request, the fallback for
//! registers missing at tₙ, is answered with the inputs converted at that instant. At
//! least every 1/`deployment.sim_rate_hz` it steps and publishes anyway. The amplifier's
//! hardware watchdog drops the output to 0 V when the DAC is not refreshed for
//! `deployment.dac_watchdog_s`. Strikes the tip or changes the payload on command.
//!
//! With `--ethercat IFACE` the same rig stands behind a simulated EtherCAT segment (EK1100,
//! EL5101, EL4132, EL3102; `flexdamp_ethercat`) on that interface instead of the DAQ over
//! iceoryx2: any MainDevice on the other end of the link (ethercrab, SOEM) configures it and
//! exchanges process data; the EL4132 is the DAC, its SyncManager watchdog the amplifier's.
//! Commands, the truth and the heartbeat stay on iceoryx2, and bus faults are injected by
//! `SimCommand` (kinds `BUS_*`).
//! Must not know about controllers: it is the hardware.

use anyhow::{Context, Result};
use clap::Parser;
use flexdamp_control::rig_io::RawReading;
use flexdamp_msg::Heartbeat;
use flexdamp_msg::{RawHardware, SimCommand};
use flexdamp_runtime::health::HeartbeatClock;
use flexdamp_runtime::ipc::{attach, listener, notifier, publisher, services, subscriber, waitset};
use flexdamp_runtime::process::{CommonArgs, ProcessContext};
use flexdamp_runtime::rt::now_ns;
use flexdamp_sim::rig::{SimCommandError, SimEvent, SimRig};
use iceoryx2::prelude::*;
use std::time::Duration;

mod ethercat;

#[derive(Parser)]
#[command(about = "The simulated rig (truth plant in real time)")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Added mass at truth.added_mass_position (g).
    #[arg(long, default_value_t = 0.0)]
    added_mass_g: f64,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Serve the simulated EtherCAT segment on this network interface (one end of a veth
    /// pair, say) instead of the DAQ registers over iceoryx2. Needs CAP_NET_RAW.
    #[arg(long, value_name = "IFACE")]
    ethercat: Option<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let ctx = ProcessContext::start("rig-sim", args.common.config.as_deref())?;
    // The plant is built (and so checked) before the process takes real-time priority; the
    // rig's clock restarts once it has it, as the loop's does.
    let rig = SimRig::new(&ctx.cfg, args.added_mass_g * 1e-3, args.seed, now_ns())
        .context("building the truth plant")?;
    match args.ethercat.as_deref() {
        Some(iface) => ethercat::run(&ctx, &args, rig, iface),
        None => run_daq(&ctx, &args, rig),
    }
}

/// The DAQ card over iceoryx2.
fn run_daq(ctx: &ProcessContext, args: &Args, mut rig: SimRig) -> Result<()> {
    let cfg = &ctx.cfg;
    let node = &ctx.node;
    let raw_pub = publisher(node, services::HW_RAW)?;
    let truth_pub = publisher(node, services::SIM_TRUTH)?;
    let dac_sub = subscriber(node, services::HW_DAC)?;
    let cmd_sub = subscriber(node, services::SIM_COMMAND)?;
    let latch_sub = subscriber(node, services::HW_LATCH)?;
    let raw_event = notifier(node, services::HW_RAW)?;
    let heartbeats = publisher(node, services::HEARTBEAT)?;
    let mut beat = HeartbeatClock::new(flexdamp_msg::ProcessKind::RigSim, 0);
    let dac_listener = listener(node, services::HW_DAC)?;
    let latch_listener = listener(node, services::HW_LATCH)?;
    let waitset = waitset()?;
    let _g1 = attach(&waitset, &dac_listener)?;
    let _g2 = attach(&waitset, &latch_listener)?;
    ctx.enter_realtime_from(&args.common);
    rig.restart_clock(now_ns());
    let period_ns = (1e9 / cfg.deployment.sim_rate_hz) as u64;
    let watchdog_ns = (cfg.deployment.dac_watchdog_s * 1e9) as u64;
    // The periodic steps fall between the loop's grid instants, never on one: at a grid
    // instant the loop runs, and a step there would take a core from it.
    let grid_ns = (1e9 / cfg.model.sample_rate_hz).round() as u64;
    let mut next_tick = (rig.plant_ns() / grid_ns + 1) * grid_ns + grid_ns / 2;
    let period_ns = period_ns.min(grid_ns).max(1);
    tracing::info!(
        rate_hz = cfg.deployment.sim_rate_hz,
        added_mass_g = args.added_mass_g,
        "rig-sim running"
    );
    let mut last_write_seq: Option<u64> = None;
    let publish_grid = |c: Option<(u64, RawReading)>| {
        if let Some((t_ns, raw)) = c {
            let _ = raw_pub.send_copy(RawHardware {
                t_ns,
                encoder_counts: raw.encoder_counts,
                torque_counts: raw.torque_counts,
                dac_code: 0,
            });
            let _ = raw_event.notify();
        }
    };
    while !ctx.terminating() {
        // Awake at the next grid instant too: the conversion is due then at the latest.
        let wait = next_tick
            .min(rig.next_grid_ns())
            .saturating_sub(now_ns())
            .max(1);
        let _ = waitset.wait_and_process_once_with_timeout(
            |_| {
                // The events only wake this loop; the samples are read below either way.
                let _ = latch_listener.try_wait(|_| {});
                let _ = dac_listener.try_wait(|_| {});
                CallbackProgression::Continue
            },
            Duration::from_nanos(wait),
        );
        let now = now_ns();
        let trips_before = rig.watchdog_trips();
        let mut requests = [0u64; 8];
        let mut n_requests = 0;
        while let Ok(Some(r)) = latch_sub.receive() {
            if n_requests < requests.len() {
                requests[n_requests] = r.t_ns;
                n_requests += 1;
            }
        }
        let mut answers = [(0u64, RawReading::default()); 8];
        for (i, &t_req) in requests[..n_requests].iter().enumerate() {
            answers[i] = (t_req, rig.on_latch(t_req, now));
        }
        rig.advance_to(now);
        if rig.watchdog_trips() > trips_before {
            tracing::warn!(
                "amplifier watchdog: DAC not refreshed for {} ms, output 0 V",
                watchdog_ns / 1_000_000
            );
        }
        // The grid conversion that came due before this wake's writes took effect.
        publish_grid(rig.convert_on_grid(now, None));
        while let Ok(Some(w)) = dac_sub.receive() {
            // The amplifier follows the register from the instant it was written, not from
            // when this process woke to see it.
            rig.on_dac_write(w.code, w.t_written_ns.clamp(1, now));
            if w.seq > 0 {
                last_write_seq = Some(w.seq);
            }
        }
        // The write answering the previous sample is in: the next conversion is known now.
        publish_grid(rig.convert_on_grid(now, last_write_seq));
        while let Ok(Some(c)) = cmd_sub.receive() {
            on_command(&mut rig, &c);
        }
        let tick = now >= next_tick;
        if tick {
            next_tick += period_ns * (1 + (now - next_tick) / period_ns);
        }
        for &(t, raw) in &answers[..n_requests] {
            let _ = raw_pub.send_copy(RawHardware {
                t_ns: t,
                encoder_counts: raw.encoder_counts,
                torque_counts: raw.torque_counts,
                dac_code: 0,
            });
        }
        if n_requests > 0 {
            let _ = raw_event.notify();
        }
        if tick {
            rig.record_conversion(now);
            let _ = truth_pub.send_copy(rig.truth(now));
        }
        if let Some(hb) = beat.due(now) {
            let _ = heartbeats.send_copy(Heartbeat {
                loops: rig.dac_writes(),
                refused: rig.watchdog_trips(),
                ..hb
            });
        }
    }
    tracing::info!(
        dac_writes = rig.dac_writes(),
        watchdog_trips = rig.watchdog_trips(),
        "rig-sim stopped"
    );
    Ok(())
}

/// A command for the rig itself (not for a bus), logged.
fn on_command(rig: &mut SimRig, c: &SimCommand) {
    match rig.on_command(c) {
        Ok(SimEvent::PayloadChanged { added_mass_kg }) => {
            tracing::info!(added_mass_kg, "payload changed")
        }
        Ok(SimEvent::Struck { .. }) => {}
        Ok(SimEvent::TorqueFault(f)) => tracing::warn!(
            sign_flip = f.sign_flip,
            stuck = f.stuck.is_some(),
            bias_counts = f.bias_counts,
            "fault injection: the wrist-torque channel"
        ),
        Err(SimCommandError::Payload(err)) => {
            tracing::error!("refused payload change: {err}")
        }
        Err(_) => tracing::warn!(kind = c.kind, "unknown or invalid sim command ignored"),
    }
}
