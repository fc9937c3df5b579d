//! Heartbeats: each loop process proves its progress from inside its loop, about ten times a
//! second, so that the supervisor sees a hung process (SIGSTOPped, spinning, blocked), not
//! only a dead one.

use flexdamp_msg::Heartbeat;

/// Heartbeats per second of each process.
pub const HEARTBEAT_HZ: f64 = 10.0;

/// When the next heartbeat is due, and the heartbeat's fixed fields.
#[derive(Debug, Clone)]
pub struct HeartbeatClock {
    every_ns: u64,
    next_ns: u64,
    template: Heartbeat,
}

impl HeartbeatClock {
    /// Not real-time.
    pub fn new(process: flexdamp_msg::ProcessKind, instance_id: u64) -> Self {
        HeartbeatClock {
            every_ns: (1e9 / HEARTBEAT_HZ) as u64,
            next_ns: 0,
            template: Heartbeat {
                process: process as u32,
                pid: u64::from(std::process::id()),
                instance_id,
                ..Heartbeat::default()
            },
        }
    }

    /// A heartbeat to fill and send if one is due at `now_ns`. Real-time: yes.
    pub fn due(&mut self, now_ns: u64) -> Option<Heartbeat> {
        if now_ns < self.next_ns {
            return None;
        }
        self.next_ns = now_ns + self.every_ns;
        self.template.beat += 1;
        Some(Heartbeat {
            t_ns: now_ns,
            ..self.template
        })
    }

    /// A heartbeat now, due or not (the last one, at shutdown). Real-time: yes.
    pub fn now(&mut self, now_ns: u64) -> Heartbeat {
        self.next_ns = 0;
        self.due(now_ns).unwrap_or(self.template)
    }
}

/// Fills the latency fields of `hb` from a histogram (ns). Real-time: yes (hdrhistogram's
/// quantile walk reads the counts in place).
pub fn with_latency(mut hb: Heartbeat, hist: &hdrhistogram::Histogram<u64>) -> Heartbeat {
    if !hist.is_empty() {
        hb.latency_p50_ns = hist.value_at_quantile(0.5);
        hb.latency_p99_ns = hist.value_at_quantile(0.99);
        hb.latency_max_ns = hist.max();
    }
    hb
}
