//! `rig-sim`: the simulated rig. Runs the truth plant in real time and exposes what a DAQ card
//! would — encoder counts, raw wrist torque, the DAC register — over iceoryx2. Like hardware it
//! reacts at once: a DAC write takes effect when it arrives (the plant is advanced to that
//! instant first), a latch request is answered with the inputs converted at that instant. At
//! least every 1/`deployment.sim_rate_hz` it steps and publishes anyway. The amplifier's
//! hardware watchdog drops the output to 0 V when the DAC is not refreshed for
//! `deployment.dac_watchdog_s`. Strikes the tip or changes the payload on command.
//! Must not know about controllers: it is the hardware.

use anyhow::{Context, Result};
use clap::Parser;
use flexdamp_control::rig_io::{IoScaling, RawReading, RigIo};
use flexdamp_msg::{process_kind, Heartbeat};
use flexdamp_msg::{sim_command, DacWrite, LatchRequest, RawHardware, SimCommand, SimTruth};
use flexdamp_runtime::health::HeartbeatClock;
use flexdamp_runtime::ipc::{attach, listener, names, notifier, publisher, subscriber, waitset};
use flexdamp_runtime::process::{CommonArgs, ProcessContext};
use flexdamp_runtime::rt::now_ns;
use flexdamp_sim::plant::TruthPlant;
use iceoryx2::prelude::*;
use std::time::Duration;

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
}

/// The inputs at `t` from the stored conversions that bracket it, linearly interpolated
/// (encoder and torque counts both vary smoothly between two steps of the simulation).
fn interpolate(history: &[(u64, RawReading)], t: u64) -> Option<RawReading> {
    let before = history
        .iter()
        .filter(|(ti, _)| *ti > 0 && *ti <= t)
        .max_by_key(|(ti, _)| *ti)?;
    let after = history
        .iter()
        .filter(|(ti, _)| *ti >= t)
        .min_by_key(|(ti, _)| *ti);
    let Some(after) = after else {
        return Some(before.1);
    };
    if after.0 == before.0 {
        return Some(before.1);
    }
    let w = (t - before.0) as f64 / (after.0 - before.0) as f64;
    let lerp = |a: f64, b: f64| a + w * (b - a);
    Some(RawReading {
        encoder_counts: lerp(
            before.1.encoder_counts as f64,
            after.1.encoder_counts as f64,
        )
        .round() as i64,
        torque_counts: lerp(before.1.torque_counts as f64, after.1.torque_counts as f64).round()
            as i32,
    })
}

fn main() -> Result<()> {
    let args = Args::parse();
    let ctx = ProcessContext::start("rig-sim", args.common.config.as_deref())?;
    let cfg = &ctx.cfg;
    let node = &ctx.node;
    let raw_pub = publisher::<RawHardware>(node, names::HW_RAW)?;
    let truth_pub = publisher::<SimTruth>(node, names::SIM_TRUTH)?;
    let dac_sub = subscriber::<DacWrite>(node, names::HW_DAC)?;
    let cmd_sub = subscriber::<SimCommand>(node, names::SIM_COMMAND)?;
    let latch_sub = subscriber::<LatchRequest>(node, names::HW_LATCH)?;
    let raw_event = notifier(node, names::HW_RAW)?;
    let heartbeats = publisher::<Heartbeat>(node, names::HEARTBEAT)?;
    let mut beat = HeartbeatClock::new(process_kind::RIG_SIM, 0);
    let dac_listener = listener(node, names::HW_DAC)?;
    let latch_listener = listener(node, names::HW_LATCH)?;
    let waitset = waitset()?;
    let _g1 = attach(&waitset, &dac_listener)?;
    let _g2 = attach(&waitset, &latch_listener)?;
    let mut plant = TruthPlant::new(cfg, args.added_mass_g * 1e-3, args.seed)
        .context("building the truth plant")?;
    let scaling = IoScaling::from_config(cfg);
    ctx.enter_realtime_from(&args.common);
    let period_ns = (1e9 / cfg.deployment.sim_rate_hz) as u64;
    let watchdog_ns = (cfg.deployment.dac_watchdog_s * 1e9) as u64;
    let mut plant_ns = now_ns(); // the wall time the plant's state belongs to
                                 // The inputs converted at each step, for conversions requested for an instant already
                                 // simulated (the process woke late; the DAQ's timer did not).
    let mut history = [(0u64, RawReading::default()); 64];
    let mut history_next = 0usize;
    let mut next_tick = plant_ns + period_ns;
    let (mut writes, mut trips, mut last_write_ns, mut watchdog_active) =
        (0u64, 0u64, plant_ns, true);
    tracing::info!(
        rate_hz = cfg.deployment.sim_rate_hz,
        added_mass_g = args.added_mass_g,
        "rig-sim running"
    );
    while !ctx.terminating() {
        let wait = next_tick.saturating_sub(now_ns()).max(1);
        let (mut latch, mut dac) = (false, false);
        let _ = waitset.wait_and_process_once_with_timeout(
            |_| {
                latch |= latch_listener.try_wait(|_| {}).unwrap_or(0) > 0;
                dac |= dac_listener.try_wait(|_| {}).unwrap_or(0) > 0;
                CallbackProgression::Continue
            },
            Duration::from_nanos(wait),
        );
        let now = now_ns();
        // Conversions asked for an instant not yet simulated are done at that instant.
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
            if t_req > plant_ns && t_req <= now {
                plant.advance((t_req - plant_ns) as f64 * 1e-9);
                plant_ns = t_req;
                answers[i] = (t_req, plant.read());
            } else {
                // Already simulated past it (the process woke late; a DAQ's timer does not):
                // interpolate between the two stored conversions around the instant.
                answers[i] = (
                    t_req,
                    interpolate(&history, t_req).unwrap_or_else(|| plant.read()),
                );
            }
        }
        // The plant runs up to this instant with the value the DAC held until now — but the
        // amplifier's watchdog is hardware: if the DAC went unrefreshed past its timeout during
        // the interval (this process stalled with the others), the output fell to 0 V at the
        // timeout, not when this process woke.
        if now > plant_ns {
            let trip_at = last_write_ns + watchdog_ns;
            if !watchdog_active && trip_at < now {
                if trip_at > plant_ns {
                    plant.advance((trip_at - plant_ns) as f64 * 1e-9);
                    plant_ns = trip_at;
                }
                plant.write_dac(scaling.dac_code(0.0));
                trips += 1;
                watchdog_active = true;
                tracing::warn!(
                    "amplifier watchdog: DAC not refreshed for {} ms, output 0 V",
                    watchdog_ns / 1_000_000
                );
            }
            plant.advance((now - plant_ns) as f64 * 1e-9);
            plant_ns = now;
        }
        let _ = dac;
        while let Ok(Some(w)) = dac_sub.receive() {
            plant.write_dac(w.code);
            writes += 1;
            last_write_ns = now;
            watchdog_active = false;
        }
        while let Ok(Some(c)) = cmd_sub.receive() {
            match c.kind {
                sim_command::STRIKE if c.value.is_finite() => {
                    plant.strike(c.value, cfg.beam.length_m)
                }
                sim_command::ADDED_MASS => match TruthPlant::new(cfg, c.value, args.seed) {
                    Ok(mut p) => {
                        p.take_state_from(&plant);
                        plant = p;
                        tracing::info!(added_mass_kg = c.value, "payload changed");
                    }
                    Err(err) => tracing::error!("refused payload change: {err}"),
                },
                other => tracing::warn!(kind = other, "unknown or invalid sim command ignored"),
            }
        }
        let tick = now >= next_tick;
        if tick {
            next_tick += period_ns * (1 + (now - next_tick) / period_ns);
        }
        let _ = latch;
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
            let raw = plant.read();
            history[history_next] = (now, raw);
            history_next = (history_next + 1) % history.len();
        }
        if tick {
            let _ = truth_pub.send_copy(SimTruth {
                t_ns: now,
                sim_time_s: plant.time_s(),
                angle_rad: plant.joint_angle_rad(),
                tip_deflection_m: plant.tip_deflection_m(),
                dac_v: plant.dac_voltage_v(),
                dac_writes: writes,
                watchdog_trips: trips,
                watchdog_active: u32::from(watchdog_active),
                _reserved: 0,
            });
        }
        if let Some(hb) = beat.due(now) {
            let _ = heartbeats.send_copy(Heartbeat {
                loops: writes,
                refused: trips,
                ..hb
            });
        }
    }
    tracing::info!(
        dac_writes = writes,
        watchdog_trips = trips,
        "rig-sim stopped"
    );
    Ok(())
}
