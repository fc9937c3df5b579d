//! [`RigIo`] for the simulated rig: the DAQ registers arrive from rig-sim over iceoryx2
//! (`rig/hw/raw`), DAC writes go back to it (`rig/hw/dac`). A real DAQ driver would implement
//! the same trait on the hardware and nothing else in the processes would change.

use crate::ipc::{listener, names, notifier, publisher, subscriber, IpcError, IpcNode};
use flexdamp_control::rig_io::{RawReading, RigIo};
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
    convert_at_ns: u64,
    last: RawHardware,
    /// Reads that found no new register values since the previous read.
    pub stale_reads: u64,
    tag_seq: u64,
    tag_source: u32,
}

impl SimRigIo {
    pub fn new(node: &IpcNode) -> Result<Self, IpcError> {
        Ok(SimRigIo {
            raw: subscriber::<RawHardware>(node, names::HW_RAW)?,
            dac: publisher::<DacWrite>(node, names::HW_DAC)?,
            dac_event: notifier(node, names::HW_DAC)?,
            latch: notifier(node, names::HW_LATCH)?,
            latch_pub: publisher::<LatchRequest>(node, names::HW_LATCH)?,
            raw_event: listener(node, names::HW_RAW)?,
            convert_at_ns: 0,
            last: RawHardware::default(),
            stale_reads: 0,
            tag_seq: 0,
            tag_source: 0,
        })
    }

    /// The sample number and source recorded with the next DAC write. Real-time: yes.
    pub fn tag(&mut self, seq: u64, source: u32) {
        self.tag_seq = seq;
        self.tag_source = source;
    }

    /// The instant the next [`RigIo::read`] asks the DAQ to convert at (the loop's deadline);
    /// 0 = now. Real-time: yes.
    pub fn convert_at(&mut self, t_ns: u64) {
        self.convert_at_ns = t_ns;
    }

    /// Time stamp of the newest register values (ns, rig-sim's clock = CLOCK_MONOTONIC).
    pub fn last_update_ns(&self) -> u64 {
        self.last.t_ns
    }
}

/// How long a read waits for rig-sim to answer a latch request before it takes the newest
/// registers it has (ns).
const LATCH_TIMEOUT_NS: u64 = 1_000_000;

impl RigIo for SimRigIo {
    /// Triggers a conversion (the latch event), then blocks on rig-sim's register event — at
    /// most [`LATCH_TIMEOUT_NS`] in all — for registers latched after the trigger; past that
    /// it takes the newest it has (counted as a stale read). Real-time: yes (no allocation; it
    /// blocks only as a DAQ's conversion does).
    fn read(&mut self) -> RawReading {
        let now = crate::rt::now_ns();
        let requested = if self.convert_at_ns > 0 {
            self.convert_at_ns.min(now)
        } else {
            now
        };
        // rig-sim publishes registers only to answer requests: whatever arrives after ours is
        // its answer (converted at `requested`, or at its newest step before it).
        while let Ok(Some(s)) = self.raw.receive() {
            self.last = *s;
        }
        let _ = self.raw_event.try_wait(|_| {});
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
        RawReading {
            encoder_counts: self.last.encoder_counts,
            torque_counts: self.last.torque_counts,
        }
    }

    fn write_dac(&mut self, code: i32) {
        let _ = self.dac.send_copy(DacWrite {
            seq: self.tag_seq,
            t_written_ns: crate::rt::now_ns(),
            code,
            source: self.tag_source,
        });
        let _ = self.dac_event.notify();
    }
}
