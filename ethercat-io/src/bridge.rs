//! The bridge's loop: rig-sim's services towards the loop processes, the EtherCAT segment
//! behind them.
//!
//! - At each grid instant tₙ (multiples of 1/`model.sample_rate_hz` on CLOCK_MONOTONIC, the
//!   grid of rig-sim and sensor-proc) one exchange; its inputs are published on `rig/hw/raw`
//!   stamped tₙ (+ event): the encoder's 16-bit counter unwrapped to i64, the torque input's
//!   INT16 code.
//! - A `DacWrite` on `rig/hw/dac` is sent at once, in an exchange of its own: the amplifier
//!   follows from the instant written, not from the next tₙ. With no write for
//!   `deployment.dac_watchdog_s` the output goes to 0 V (the cyclic exchanges would otherwise
//!   keep re-arming the terminal's own watchdog with a stale value).
//! - A `LatchRequest` on `rig/hw/latch` for an instant whose registers were not published is
//!   answered by an exchange, published stamped with the asked instant.
//! - An exchange that did not come back, came back with another working counter than
//!   `[ethercat]` implies, or with a device out of OP, publishes nothing; it is counted.
//!   Devices that fell to SAFE-OP are asked back to OP; after many lost exchanges in a row
//!   (the link is down), or a device back in INIT/PRE-OP, the group is initialised again —
//!   the bridge never exits for it.
//! - `rig/hw/bus` (`BusStatus`, 10 Hz), heartbeats like rig-sim's; every log line is written
//!   from the status tick, never from an exchange.

use crate::bus::{BringUpError, Bus, Exchange, ExchangeError};
use crate::image::{output_code, CounterUnwrap, RttStats};
use flexdamp_msg::{
    BusExchange, BusState, BusStatus, ExchangeKind, Heartbeat, RawHardware, BUS_MAX_DEVICES,
};
use flexdamp_runtime::health::HeartbeatClock;
use flexdamp_runtime::ipc::{
    attach, listener, notifier, publisher, services, subscriber, waitset, IpcError,
};
use flexdamp_runtime::process::ProcessContext;
use flexdamp_runtime::rt::{now_ns, sleep_until};
use iceoryx2::prelude::*;
use std::time::Duration;
use thiserror::Error;

/// Why the bridge stopped.
#[derive(Debug, Error)]
pub enum BridgeError {
    /// The segment could not be brought up.
    #[error(transparent)]
    BringUp(#[from] BringUpError),
    /// An iceoryx2 port could not be had.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The deployment's I/O is not an EtherCAT segment.
    #[error(
        "deployment.io is {io:?}: ethercat-io bridges the EtherCAT segment of \
         deployment.io = \"ethercat:IFACE\" (the loop processes scale the registers by it)"
    )]
    NotEthercat {
        /// The deployment's `deployment.io`.
        io: String,
    },
    /// Another process already owns the rig's registers.
    #[error(
        "deployment {prefix:?} already runs {role} (pid {pid}): one process owns the rig's \
         registers (rig/hw/*); stop it first"
    )]
    HardwareTaken {
        /// Its role ("rig-sim" or "ethercat-io").
        role: &'static str,
        /// Its pid.
        pid: i32,
        /// The deployment's prefix.
        prefix: String,
    },
}

/// The waits end this long before a grid instant; the rest is a precise absolute sleep.
const SLEEP_MARGIN_NS: u64 = 200_000;
/// The status (and heartbeat, and log) tick.
const STATUS_PERIOD_NS: u64 = 100_000_000;
/// Lost exchanges in a row after which the link counts as lost and the group is
/// initialised again.
const LINK_LOST_EXCHANGES: u32 = 20;
/// Between two attempts to bring the segment up again.
const REINIT_PERIOD_NS: u64 = 100_000_000;
/// How long the first bring-up is tried for when the segment does not answer.
const FIRST_BRING_UP_S: f64 = 5.0;
/// How often the counted bus events are reported in the log.
const REPORT_PERIOD_NS: u64 = 1_000_000_000;
/// Lost exchanges in a row from which the bus counts as down.
const DOWN_AFTER_LOST: u32 = 3;

/// What the loop counts (reported at the status tick).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Counts {
    exchanges: u64,
    wkc_errors: u64,
    lost: u64,
    missed_grid: u64,
    op_requests: u64,
    reinits: u64,
    dac_writes: u64,
    watchdog_trips: u64,
    latch_answers: u64,
}

/// The bridge's state between exchanges.
struct Cycle {
    expected_wkc: u16,
    pdu_timeout_ns: u64,
    counts: Counts,
    rtt: RttStats,
    unwrap: CounterUnwrap,
    lost_in_row: u32,
    last_wkc: u16,
    last_states: [u8; BUS_MAX_DEVICES],
    last_good: bool,
    /// The newest exchange's times (sent, back; back 0 if lost), for [`BusExchange`].
    last_sent_ns: u64,
    last_back_ns: u64,
}

impl Cycle {
    /// One exchange carrying `out`: counted, checked; the registers if they are valid.
    /// Real-time: yes.
    fn exchange(&mut self, bus: &Bus, out: i16) -> Option<(i64, i32)> {
        if !bus.is_up() {
            return None;
        }
        self.counts.exchanges += 1;
        self.last_sent_ns = now_ns();
        self.last_back_ns = 0;
        match bus.exchange(out) {
            Ok(x) => {
                self.last_sent_ns = x.t_sent_ns;
                self.last_back_ns = x.t_sent_ns + x.rtt_ns;
                self.judge(x)
            }
            Err(ExchangeError::Lost) | Err(ExchangeError::NoGroup) => {
                self.counts.lost += 1;
                self.lost_in_row += 1;
                self.last_good = false;
                None
            }
        }
    }

    fn judge(&mut self, x: Exchange) -> Option<(i64, i32)> {
        self.lost_in_row = 0;
        self.rtt.record(x.rtt_ns);
        if x.rtt_ns > self.pdu_timeout_ns {
            // It came back only after a resend: a frame was lost.
            self.counts.lost += 1;
        }
        self.last_wkc = x.wkc;
        self.last_states = x.states;
        self.last_good = x.wkc == self.expected_wkc && x.all_op;
        if x.wkc != self.expected_wkc {
            self.counts.wkc_errors += 1;
        }
        // Unwrapped on every valid reading, so that no wrap is missed between two published.
        self.last_good
            .then(|| (self.unwrap.update(x.encoder_raw), x.torque_code as i32))
    }

    /// The newest exchange as the benchmark sees it.
    fn record(&self, kind: ExchangeKind, t_ns: u64, seq: u64) -> BusExchange {
        BusExchange {
            t_ns,
            seq,
            t_sent_ns: self.last_sent_ns,
            t_back_ns: self.last_back_ns,
            kind: kind as u32,
            wkc: u32::from(self.last_wkc),
        }
    }

    fn state(&self, bus: &Bus) -> BusState {
        if !bus.is_up() || self.lost_in_row >= DOWN_AFTER_LOST {
            BusState::Down
        } else if self.last_good {
            BusState::Op
        } else {
            BusState::Degraded
        }
    }
}

/// The interface of `deployment.io`.
pub fn interface(ctx: &ProcessContext) -> Result<String, BridgeError> {
    match &ctx.cfg.deployment.io {
        flexdamp_model::config::RigIoKind::Ethercat { iface } => Ok(iface.clone()),
        other => Err(BridgeError::NotEthercat {
            io: other.to_string(),
        }),
    }
}

/// Refuses to start beside another owner of the registers: a second bridge, or any other
/// publisher of `rig/hw/raw` (rig-sim with its simulated DAQ). A rig-sim that simulates the
/// segment on the far end of the wire publishes no registers and may run. Not real-time.
pub fn check_alone(ctx: &ProcessContext) -> Result<(), BridgeError> {
    let taken = |role: &'static str, pid: i32| BridgeError::HardwareTaken {
        role,
        pid,
        prefix: ctx.cfg.deployment.prefix.clone(),
    };
    if let Some(&pid) = ctx
        .deployment
        .alive_nodes_named("ethercat-io", &ctx.node)
        .first()
    {
        return Err(taken("ethercat-io", pid));
    }
    let raw = flexdamp_runtime::ipc::pubsub(&ctx.node, services::HW_RAW)?;
    if raw.dynamic_config().number_of_publishers() > 0 {
        let pid = ctx
            .deployment
            .alive_nodes_named("rig-sim", &ctx.node)
            .first()
            .copied()
            .unwrap_or(0);
        return Err(taken("a publisher of rig/hw/raw (rig-sim?)", pid));
    }
    Ok(())
}

/// Opens the interface and brings the segment up; a segment that does not answer is tried
/// again for a few seconds, anything else is final. Not real-time.
pub fn bring_up(ctx: &ProcessContext, iface: &str) -> Result<Bus, BridgeError> {
    let cfg = &ctx.cfg.ethercat;
    let mut bus = Bus::open(iface, cfg)?;
    let give_up = now_ns() + (FIRST_BRING_UP_S * 1e9) as u64;
    loop {
        // No heartbeat yet: the supervisor waits for the first within its start timeout.
        match bus.bring_up(&mut || {}) {
            Ok(()) => break,
            Err(e) if e.is_transient() && now_ns() < give_up && !ctx.terminating() => {
                tracing::info!("bringing up the segment on {iface}: {e}; trying again");
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(e) => return Err(e.into()),
        }
    }
    for (i, d) in bus.found.iter().enumerate() {
        tracing::info!(
            position = i,
            name = %d.name,
            vendor = format!("{:#010x}", d.vendor_id),
            product = format!("{:#010x}", d.product_code),
            inputs = d.input_bytes,
            outputs = d.output_bytes,
            "device in OP"
        );
    }
    Ok(bus)
}

/// The loop, until SIGTERM/SIGINT. Not real-time itself; each exchange is.
pub fn run(ctx: &ProcessContext, mut bus: Bus) -> Result<(), BridgeError> {
    let cfg = &ctx.cfg;
    let node = &ctx.node;
    let raw_pub = publisher(node, services::HW_RAW)?;
    let raw_event = notifier(node, services::HW_RAW)?;
    let dac_sub = subscriber(node, services::HW_DAC)?;
    let latch_sub = subscriber(node, services::HW_LATCH)?;
    let bus_pub = publisher(node, services::HW_BUS)?;
    let heartbeats = publisher(node, services::HEARTBEAT)?;
    let dac_listener = listener(node, services::HW_DAC)?;
    let latch_listener = listener(node, services::HW_LATCH)?;
    let ws = waitset()?;
    let _g1 = attach(&ws, &dac_listener)?;
    let _g2 = attach(&ws, &latch_listener)?;
    // The role rig-sim holds towards the loop: the hardware.
    let mut beat = HeartbeatClock::new(flexdamp_msg::ProcessKind::RigSim, 0);

    let period_ns = ((1e9 / cfg.model.sample_rate_hz).round() as u64).max(1);
    let watchdog_ns = (cfg.deployment.dac_watchdog_s * 1e9) as u64;
    let mut cy = Cycle {
        expected_wkc: cfg.ethercat.expected_wkc(),
        pdu_timeout_ns: (cfg.ethercat.pdu_timeout_s * 1e9) as u64,
        counts: Counts::default(),
        rtt: RttStats::new(),
        unwrap: CounterUnwrap::default(),
        lost_in_row: 0,
        last_wkc: 0,
        last_states: [0; BUS_MAX_DEVICES],
        last_good: false,
        last_sent_ns: 0,
        last_back_ns: 0,
    };
    let exchanges = publisher(node, services::HW_EXCHANGE)?;
    let start = now_ns();
    let mut next_grid = (start / period_ns + 1) * period_ns;
    let mut next_status = start + STATUS_PERIOD_NS;
    let mut next_reinit = 0u64;
    let mut next_rtt_log = start + 10_000_000_000;
    let mut next_report = start + REPORT_PERIOD_NS;
    let mut reported = Counts::default();
    let mut reported_state = BusState::Op;
    let mut last_reinit_error = String::new();
    // The amplifier's command and when it was written (None: never, or the watchdog took it).
    let mut out: i16 = 0;
    let mut last_write_ns: Option<u64> = None;
    let mut last_published_grid = 0u64;
    tracing::info!(
        iface = %bus.iface,
        rate_hz = cfg.model.sample_rate_hz,
        expected_wkc = cy.expected_wkc,
        "ethercat-io running"
    );

    while !ctx.terminating() {
        let now = now_ns();
        let due = next_grid.min(next_status);
        if due > now {
            let mut woke = false;
            let early = due.saturating_sub(SLEEP_MARGIN_NS);
            if early > now {
                let _ = ws.wait_and_process_once_with_timeout(
                    |_| {
                        let _ = dac_listener.try_wait(|_| {});
                        let _ = latch_listener.try_wait(|_| {});
                        woke = true;
                        CallbackProgression::Continue
                    },
                    Duration::from_nanos(early - now),
                );
            }
            if !woke && !dac_sub.has_samples().unwrap_or(false) {
                sleep_until(due);
            }
        }
        let now = now_ns();

        // The command first: it is sent the moment it is known.
        let mut written = false;
        let mut write_tag = (0u64, 0u64);
        while let Ok(Some(w)) = dac_sub.receive() {
            out = output_code(w.code);
            last_write_ns = Some(now);
            written = true;
            write_tag = (w.t_written_ns, w.seq);
            cy.counts.dac_writes += 1;
        }
        if let Some(t) = last_write_ns {
            if now.saturating_sub(t) > watchdog_ns {
                out = 0;
                last_write_ns = None;
                cy.counts.watchdog_trips += 1;
                written = true;
            }
        }
        // After a lost frame, the grid's exchange carries the command: each lost one waits
        // out its timeouts, and one per instant is what the loop can afford.
        if written && cy.lost_in_row == 0 && bus.is_up() {
            let _ = cy.exchange(&bus, out);
            let _ = exchanges.send_copy(cy.record(ExchangeKind::Write, write_tag.0, write_tag.1));
        }

        // The grid instant: one exchange, its inputs stamped tₙ.
        if now >= next_grid {
            let t_n = now / period_ns * period_ns;
            cy.counts.missed_grid += (t_n - next_grid) / period_ns;
            next_grid = t_n + period_ns;
            let got = cy.exchange(&bus, out);
            if bus.is_up() {
                let _ = exchanges.send_copy(cy.record(ExchangeKind::Grid, t_n, 0));
            }
            match got {
                Some((enc, torque)) => {
                    let _ = raw_pub.send_copy(RawHardware {
                        t_ns: t_n,
                        encoder_counts: enc,
                        torque_counts: torque,
                        dac_code: out as i32,
                    });
                    let _ = raw_event.notify();
                    last_published_grid = t_n;
                }
                None => cy.counts.missed_grid += 1,
            }
        }

        // Latch requests: the grid's registers answer their own instant; any other is
        // converted now.
        let mut answered = false;
        let mut tried = false;
        while let Ok(Some(r)) = latch_sub.receive() {
            let t = r.t_ns;
            // One try per drain, and none while frames are lost: the requests queue up
            // while the bus is away, and each lost exchange waits out its timeouts.
            if t == last_published_grid || answered || tried || cy.lost_in_row > 0 {
                continue;
            }
            tried = true;
            let got = cy.exchange(&bus, out);
            if bus.is_up() {
                let _ = exchanges.send_copy(cy.record(ExchangeKind::Latch, t, 0));
            }
            if let Some((enc, torque)) = got {
                let _ = raw_pub.send_copy(RawHardware {
                    t_ns: t,
                    encoder_counts: enc,
                    torque_counts: torque,
                    dac_code: out as i32,
                });
                cy.counts.latch_answers += 1;
                answered = true;
            }
        }
        if answered {
            let _ = raw_event.notify();
        }

        // Every pass, not only at the status tick: a pass with lost frames takes their
        // timeouts, and the supervisor must not take a bridge waiting for its bus for hung.
        if let Some(hb) = beat.due(now_ns()) {
            let _ = heartbeats.send_copy(Heartbeat {
                loops: cy.counts.dac_writes,
                missed: cy.counts.missed_grid,
                refused: cy.counts.watchdog_trips,
                ..hb
            });
        }

        if now >= next_status {
            next_status += STATUS_PERIOD_NS * (1 + (now - next_status) / STATUS_PERIOD_NS);
            // A bring-up takes as long as the segment's answers: the process beats meanwhile,
            // alive and trying (a restart would only begin the same bring-up again).
            let (loops, missed, refused) = (
                cy.counts.dac_writes,
                cy.counts.missed_grid,
                cy.counts.watchdog_trips,
            );
            let mut alive = || {
                if let Some(hb) = beat.due(now_ns()) {
                    let _ = heartbeats.send_copy(Heartbeat {
                        loops,
                        missed,
                        refused,
                        ..hb
                    });
                }
            };
            recover(
                &mut bus,
                &mut cy,
                now,
                &mut next_reinit,
                &mut last_reinit_error,
                &mut alive,
            );
            let state = cy.state(&bus);
            let _ = bus_pub.send_copy(status(&bus, &cy, state, now));
            if state != reported_state {
                match state {
                    BusState::Op => tracing::info!("bus in OP"),
                    _ => tracing::warn!(
                        state = ?state,
                        wkc = cy.last_wkc,
                        expected_wkc = cy.expected_wkc,
                        states = ?&cy.last_states[..bus.found.len().min(BUS_MAX_DEVICES)],
                        "bus not in OP: no registers are published meanwhile"
                    ),
                }
                reported_state = state;
            }
            if now >= next_report {
                next_report = now + REPORT_PERIOD_NS;
                report(&cy.counts, &mut reported);
            }
            if now >= next_rtt_log {
                next_rtt_log = now + 10_000_000_000;
                log_rtt(&cy.rtt);
            }
        }
    }
    log_rtt(&cy.rtt);
    tracing::info!(
        exchanges = cy.counts.exchanges,
        wkc_errors = cy.counts.wkc_errors,
        lost = cy.counts.lost,
        missed_grid = cy.counts.missed_grid,
        reinits = cy.counts.reinits,
        dac_writes = cy.counts.dac_writes,
        watchdog_trips = cy.counts.watchdog_trips,
        "ethercat-io stopped"
    );
    Ok(())
}

/// At the status tick: devices in SAFE-OP are asked back to OP; a lost link or a device back
/// in INIT/PRE-OP drops the group, which is brought up again (checked against `[ethercat]`
/// again) every [`REINIT_PERIOD_NS`] until it is back. Not real-time.
fn recover(
    bus: &mut Bus,
    cy: &mut Cycle,
    now: u64,
    next_reinit: &mut u64,
    last_error: &mut String,
    alive: &mut dyn FnMut(),
) {
    if bus.is_up() {
        let n = bus.found.len().min(BUS_MAX_DEVICES);
        let states = &cy.last_states[..n];
        // A device back in INIT or PRE-OP has lost its mapping: only a new init restores it.
        let lost_config = states.iter().any(|&s| matches!(s & 0x0F, 1 | 2));
        if cy.lost_in_row >= LINK_LOST_EXCHANGES || lost_config {
            tracing::warn!(
                lost_in_row = cy.lost_in_row,
                states = ?states,
                "the segment was lost: bringing it up again"
            );
            bus.drop_group();
            *next_reinit = now;
        } else if !cy.last_good && cy.lost_in_row == 0 {
            let asked = bus.request_op(states);
            cy.counts.op_requests += asked as u64;
        }
    }
    if !bus.is_up() && now >= *next_reinit {
        *next_reinit = now + REINIT_PERIOD_NS;
        match bus.bring_up(alive) {
            Ok(()) => {
                cy.counts.reinits += 1;
                cy.lost_in_row = 0;
                last_error.clear();
                tracing::info!(devices = bus.found.len(), "the segment is back in OP");
            }
            Err(e) => {
                let text = e.to_string();
                if text != *last_error {
                    tracing::warn!("bringing the segment up again: {text}");
                    *last_error = text;
                }
            }
        }
    }
}

fn status(bus: &Bus, cy: &Cycle, state: BusState, now: u64) -> BusStatus {
    BusStatus {
        t_ns: now,
        exchanges: cy.counts.exchanges,
        wkc_errors: cy.counts.wkc_errors,
        lost: cy.counts.lost,
        missed_grid: cy.counts.missed_grid,
        op_requests: cy.counts.op_requests,
        reinits: cy.counts.reinits,
        last_rtt_ns: cy.rtt.last_ns,
        max_rtt_ns: cy.rtt.max_ns,
        state: state as u32,
        expected_wkc: cy.expected_wkc as u32,
        last_wkc: cy.last_wkc as u32,
        devices: if bus.is_up() {
            bus.found.len() as u32
        } else {
            0
        },
        al_states: cy.last_states,
    }
}

/// The events since the last report, as one warning.
fn report(now: &Counts, last: &mut Counts) {
    if now.wkc_errors > last.wkc_errors
        || now.lost > last.lost
        || now.watchdog_trips > last.watchdog_trips
    {
        tracing::warn!(
            wkc_errors = now.wkc_errors - last.wkc_errors,
            lost = now.lost - last.lost,
            missed_grid = now.missed_grid - last.missed_grid,
            watchdog_trips = now.watchdog_trips - last.watchdog_trips,
            "bus events since the last report"
        );
    }
    *last = *now;
}

fn log_rtt(rtt: &RttStats) {
    if let Some(median) = rtt.median_ns() {
        tracing::info!(
            exchanges = rtt.count,
            min_us = rtt.min_ns as f64 / 1e3,
            median_us = median as f64 / 1e3,
            max_us = rtt.max_ns as f64 / 1e3,
            "bus round trip"
        );
    }
}
