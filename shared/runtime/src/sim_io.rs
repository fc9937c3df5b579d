//! [`RigIo`] for the simulated rig: the DAQ registers arrive from rig-sim over iceoryx2
//! (`rig/hw/raw`), stamped with the grid instant they were converted at, before it; DAC
//! writes go back to it (`rig/hw/dac`). A real DAQ driver would implement
//! the same trait on the hardware and nothing else in the processes would change.

use crate::ipc::{listener, notifier, publisher, services, subscriber, IpcError, IpcNode};
use flexdamp_control::rig_io::{DacTag, RawReading, Reading, RigIo};
use flexdamp_msg::{DacWrite, LatchRequest, RawHardware};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;

/// The simulated rig's hardware, as a process sees it.
pub struct SimRigIo {
    raw: Subscriber<ipc::Service, RawHardware, ()>,
    dac: Publisher<ipc::Service, DacWrite, ()>,
    dac_event: Notifier<ipc::Service>,
    latch: Notifier<ipc::Service>,
    latch_pub: Publisher<ipc::Service, LatchRequest, ()>,
    raw_event: Listener<ipc::Service>,
    last: RawHardware,
    /// Reads that found no new register values since the previous read.
    stale_reads: u64,
    /// Reads whose registers were not there at the deadline: the latch handshake.
    latch_reads: u64,
    /// A DAC write rig-sim has not been told of.
    unflushed: bool,
    /// How long a read waits for the grid's registers before it takes the latch fallback
    /// (ns): 0 where they are there at the deadline (rig-sim's grid), the bus's answer time
    /// behind a MainDevice that exchanges at the instant ([`grid_wait_ns`]).
    grid_wait_ns: u64,
}

/// How long a read waits for the grid instant's registers before it takes the latch
/// fallback. rig-sim converts on its grid ahead of the instant: 0. A MainDevice exchanges at
/// the instant, and its registers come one bus round trip later: the PDU timeout (a frame
/// not back by then is lost), at most a fifth of the loop's period, so that a lost frame
/// still leaves the estimator its time.
pub fn grid_wait_ns(cfg: &flexdamp_model::config::RigConfig) -> u64 {
    match cfg.deployment.io {
        flexdamp_model::config::RigIoKind::Sim => 0,
        _ => {
            let period_s = 1.0 / cfg.model.sample_rate_hz;
            (cfg.ethercat.pdu_timeout_s.min(0.2 * period_s) * 1e9) as u64
        }
    }
}

impl SimRigIo {
    /// The ports, with the grid wait of [`grid_wait_ns`].
    pub fn new(node: &IpcNode, grid_wait_ns: u64) -> Result<Self, IpcError> {
        Ok(SimRigIo {
            raw: subscriber(node, services::HW_RAW)?,
            dac: publisher(node, services::HW_DAC)?,
            dac_event: notifier(node, services::HW_DAC)?,
            latch: notifier(node, services::HW_LATCH)?,
            latch_pub: publisher(node, services::HW_LATCH)?,
            raw_event: listener(node, services::HW_RAW)?,
            last: RawHardware::default(),
            stale_reads: 0,
            latch_reads: 0,
            unflushed: false,
            grid_wait_ns,
        })
    }
}

/// How long a read waits for rig-sim to answer a latch request before it takes the newest
/// registers it has (ns).
const LATCH_TIMEOUT_NS: u64 = 1_000_000;

impl SimRigIo {
    /// Takes every register set that arrived (the newest becomes `last`); the one converted
    /// at `requested`, if it came. Real-time: yes.
    fn drain_for(&mut self, requested: u64) -> Option<RawHardware> {
        let mut on_grid = None;
        while let Ok(Some(s)) = self.raw.receive() {
            if s.t_ns == requested {
                on_grid = Some(*s);
            }
            self.last = *s;
        }
        on_grid
    }
}

impl RigIo for SimRigIo {
    /// The registers rig-sim converted at `t_convert_ns` on its grid, read without waiting
    /// (a hardware-timed DAQ has them at the deadline); behind a MainDevice, waited for at
    /// most the grid wait (one bus round trip). Missing — rig-sim stalled, or the
    /// instant is off its grid — the fallback, counted: trigger a conversion (the latch
    /// event) and block on rig-sim's register event, at most [`LATCH_TIMEOUT_NS`] in all,
    /// for registers latched after the trigger; past that the newest it has (a stale read).
    /// Real-time: yes (no allocation; it blocks only as a DAQ's conversion does).
    fn read_at(&mut self, t_convert_ns: u64) -> Reading {
        let now = crate::rt::now_ns();
        // An instant not yet reached cannot have been converted: the DAQ converts now.
        let requested = if t_convert_ns > 0 {
            t_convert_ns.min(now)
        } else {
            now
        };
        let mut on_grid = self.drain_for(requested);
        let _ = self.raw_event.try_wait(|_| {});
        // Behind a MainDevice, the instant's registers are one round trip away.
        let wait_until = now + self.grid_wait_ns;
        while on_grid.is_none() && self.grid_wait_ns > 0 {
            let t = crate::rt::now_ns();
            if t >= wait_until {
                break;
            }
            let _ = self
                .raw_event
                .timed_wait(|_| {}, core::time::Duration::from_nanos(wait_until - t));
            on_grid = self.drain_for(requested).or(on_grid);
        }
        if let Some(r) = on_grid {
            self.last = r;
            return Reading {
                raw: RawReading {
                    encoder_counts: r.encoder_counts,
                    torque_counts: r.torque_counts,
                },
                t_converted_ns: r.t_ns,
                fresh: true,
            };
        }
        self.latch_reads += 1;
        // rig-sim answers the request after its grid registers: whatever arrives after ours
        // is its answer (converted at `requested`, or at its newest step before it).
        let _ = self.latch_pub.send_copy(LatchRequest { t_ns: requested });
        let _ = self.latch.notify();
        let mut fresh = false;
        loop {
            while let Ok(Some(s)) = self.raw.receive() {
                self.last = *s;
                fresh = true;
            }
            let t = crate::rt::now_ns();
            if fresh || t > now + LATCH_TIMEOUT_NS {
                break;
            }
            let left = now + LATCH_TIMEOUT_NS - t;
            let _ = self
                .raw_event
                .timed_wait(|_| {}, core::time::Duration::from_nanos(left));
        }
        if !fresh {
            self.stale_reads += 1;
        }
        Reading {
            raw: RawReading {
                encoder_counts: self.last.encoder_counts,
                torque_counts: self.last.torque_counts,
            },
            t_converted_ns: self.last.t_ns,
            fresh,
        }
    }

    fn write_dac(&mut self, code: i32, tag: DacTag) {
        let _ = self.dac.send_copy(DacWrite {
            seq: tag.seq,
            t_written_ns: crate::rt::now_ns(),
            code,
            source: tag.source as u32,
        });
        self.unflushed = true;
    }

    fn flush(&mut self) {
        if std::mem::take(&mut self.unflushed) {
            let _ = self.dac_event.notify();
        }
    }

    fn stale_reads(&self) -> u64 {
        self.stale_reads
    }

    fn latch_reads(&self) -> u64 {
        self.latch_reads
    }
}
