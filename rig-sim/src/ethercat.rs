//! rig-sim behind a simulated EtherCAT segment: frames from the interface go through
//! `flexdamp_ethercat::Segment`, whose terminals read and drive the [`SimRig`].

use anyhow::{Context, Result};
use flexdamp_control::rig_io::IoScaling;
use flexdamp_ethercat::segment::al_code;
use flexdamp_ethercat::socket::RawSocket;
use flexdamp_ethercat::terminals::{position, ANALOG_FULL_SCALE_V};
use flexdamp_ethercat::{AlState, Segment, SegmentParams, SensorSignals, TerminalIo};
use flexdamp_model::config::RigConfig;
use flexdamp_msg::sim_command::bus_fault_args;
use flexdamp_msg::{Heartbeat, SimCommand, SimTruth};
use flexdamp_runtime::health::HeartbeatClock;
use flexdamp_runtime::ipc::{publisher, services, subscriber};
use flexdamp_runtime::process::ProcessContext;
use flexdamp_runtime::rt::now_ns;
use flexdamp_sim::rig::SimRig;
use std::time::Duration;

/// How long a receive waits for a frame: short, so that without frames the plant still
/// steps and the truth still publishes at the rig's rate.
const RECV_TIMEOUT: Duration = Duration::from_micros(250);

/// The EL4132 channel wired to the amplifier's input (channel 1).
const AMPLIFIER_CHANNEL: usize = 0;

/// A raw frame, the largest Ethernet frame with some room.
const FRAME_BUF: usize = 1536;

/// The terminals' wiring from the rig configuration: the joint encoder's counts per
/// revolution, and the torque sensor's full range on the amplifier's ±10 V output.
pub fn segment_params(cfg: &RigConfig) -> Result<SegmentParams> {
    SegmentParams::new(
        cfg.encoder.counts_per_rev,
        cfg.torque_sensor.range_nm / ANALOG_FULL_SCALE_V,
    )
    .context("the simulated EtherCAT terminals' wiring")
}

/// The plant as the terminals see it: SI at this boundary, the rig's own units inside.
struct PlantIo<'a> {
    rig: &'a mut SimRig,
    scaling: IoScaling,
}

impl TerminalIo for PlantIo<'_> {
    fn sample_inputs(&mut self, t_ns: u64) -> SensorSignals {
        let now = t_ns.max(self.rig.plant_ns());
        let raw = self.rig.on_latch(t_ns, now);
        SensorSignals {
            joint_angle_rad: self.scaling.joint_angle_rad(raw.encoder_counts),
            wrist_torque_nm: self.scaling.wrist_torque_nm(raw.torque_counts),
        }
    }

    fn set_output_v(&mut self, channel: usize, volts: f64, t_ns: u64) {
        // Channel 2 is wired to nothing.
        if channel == AMPLIFIER_CHANNEL {
            self.rig.on_dac_write(self.scaling.dac_code(volts), t_ns);
        }
    }
}

/// Serves the segment on `iface` until SIGTERM.
pub fn run(ctx: &ProcessContext, args: &super::Args, mut rig: SimRig, iface: &str) -> Result<()> {
    let cfg = &ctx.cfg;
    let node = &ctx.node;
    let truth_pub = publisher(node, services::SIM_TRUTH)?;
    let cmd_sub = subscriber(node, services::SIM_COMMAND)?;
    let heartbeats = publisher(node, services::HEARTBEAT)?;
    let mut beat = HeartbeatClock::new(flexdamp_msg::ProcessKind::RigSim, 0);
    let params = segment_params(cfg)?;
    let socket = RawSocket::open(iface, RECV_TIMEOUT)
        .with_context(|| format!("serving the EtherCAT segment on {iface}"))?;
    let mut segment = Segment::new(params);
    let scaling = IoScaling::sim(cfg);
    // The EL4132's SyncManager watchdog is the amplifier's now.
    rig.disable_amplifier_watchdog();
    ctx.enter_realtime_from(&args.common);
    rig.restart_clock(now_ns());
    let period_ns = ((1e9 / cfg.deployment.sim_rate_hz) as u64).max(1);
    let mut next_tick = now_ns() + period_ns;
    tracing::info!(
        iface,
        encoder_counts_per_rev = params.encoder_counts_per_rev,
        torque_nm_per_volt = params.torque_nm_per_volt,
        added_mass_g = args.added_mass_g,
        "rig-sim serving the EtherCAT segment"
    );
    let mut rx = [0u8; FRAME_BUF];
    let mut tx = [0u8; FRAME_BUF];
    let mut send_errors = 0u64;
    while !ctx.terminating() {
        if let Some(n) = socket.recv(&mut rx)? {
            let now = now_ns();
            let mut io = PlantIo {
                rig: &mut rig,
                scaling,
            };
            if let Some(m) = segment.process_frame(now, &rx[..n], &mut tx, &mut io) {
                // A reply that cannot go out is a lost frame to the MainDevice, which retries
                // or reports it; logged once in a while, never fatal.
                if let Err(e) = socket.send(&tx[..m]) {
                    send_errors += 1;
                    if send_errors.is_power_of_two() {
                        tracing::warn!(send_errors, "EtherCAT reply not sent: {e}");
                    }
                }
            }
        }
        let now = now_ns();
        segment.poll(
            now,
            &mut PlantIo {
                rig: &mut rig,
                scaling,
            },
        );
        while let Ok(Some(c)) = cmd_sub.receive() {
            if !bus_fault(&mut segment, &mut rig, scaling, &c, now) {
                super::on_command(&mut rig, &c);
            }
        }
        if now >= next_tick {
            next_tick += period_ns * (1 + (now - next_tick) / period_ns);
            rig.record_conversion(now);
            let wd = position::EL4132;
            let _ = truth_pub.send_copy(SimTruth {
                watchdog_trips: segment.sm_watchdog_expiries(wd),
                watchdog_active: u32::from(segment.sm_watchdog_expired(wd)),
                ..rig.truth(now)
            });
        }
        if let Some(hb) = beat.due(now) {
            let _ = heartbeats.send_copy(Heartbeat {
                loops: rig.dac_writes(),
                refused: segment.sm_watchdog_expiries(position::EL4132),
                ..hb
            });
        }
    }
    tracing::info!(
        frames = segment.frames_answered(),
        dac_writes = rig.dac_writes(),
        watchdog_expiries = segment.sm_watchdog_expiries(position::EL4132),
        "rig-sim stopped"
    );
    Ok(())
}

/// A bus fault command, applied to the segment; false if `c` is not one.
fn bus_fault(
    segment: &mut Segment,
    rig: &mut SimRig,
    scaling: IoScaling,
    c: &SimCommand,
    now: u64,
) -> bool {
    let args = || bus_fault_args(c.value);
    use flexdamp_msg::SimCommandKind as K;
    let result = match c.kind() {
        Ok(K::BusDropFrames) => match args() {
            Some((0, n)) => {
                segment.fault_drop_frames(n);
                Ok(())
            }
            _ => Err("value must be a frame count".to_string()),
        },
        Ok(K::BusSkipProcessData) => match args() {
            Some((p, n)) => segment
                .fault_skip_process_data(p as usize, n)
                .map_err(|e| e.to_string()),
            None => Err("value must be bus_fault_value(position, frames)".to_string()),
        },
        Ok(kind @ (K::BusTerminalSafeOp | K::BusTerminalInit)) => {
            let state = if kind == K::BusTerminalInit {
                AlState::Init
            } else {
                AlState::SafeOp
            };
            match args() {
                Some((p, code)) => {
                    let code = u16::try_from(code).unwrap_or(al_code::UNSPECIFIED);
                    let mut io = PlantIo { rig, scaling };
                    segment
                        .fault_force_state(p as usize, state, code, now, &mut io)
                        .map_err(|e| e.to_string())
                }
                None => Err("value must be bus_fault_value(position, AL status code)".to_string()),
            }
        }
        _ => return false,
    };
    match result {
        Ok(()) => tracing::warn!(
            kind = c.kind,
            value = c.value,
            "fault injection: EtherCAT bus"
        ),
        Err(e) => tracing::warn!(kind = c.kind, "bus fault refused: {e}"),
    }
    true
}
