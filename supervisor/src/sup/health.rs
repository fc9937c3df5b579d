//! Heartbeats and hang detection: each process proves its progress from inside its loop about
//! ten times a second; a process silent past `start_timeout_s` (before its first heartbeat)
//! or `heartbeat_timeout_s` (between two) has hung and is killed. A supervisor that was itself
//! descheduled forgives what it could not see. Pure functions of the table and the time.

use crate::sup::procs::{Proc, ProcState, ProcTable};
use flexdamp_msg::Heartbeat;

impl Proc {
    /// Pure: how long it has been silent (ms) if past its deadline: `start_timeout_ns` for
    /// its first heartbeat, `timeout_ns` between two.
    pub fn silent_ms(&self, now_ns: u64, timeout_ns: u64, start_timeout_ns: u64) -> Option<u64> {
        if self.state != ProcState::Running || !self.alive {
            return None;
        }
        let silent = if self.last_beat_ns == 0 {
            now_ns.saturating_sub(self.started_ns) > start_timeout_ns
        } else {
            now_ns.saturating_sub(self.last_beat_ns) > timeout_ns
        };
        silent.then(|| now_ns.saturating_sub(self.last_beat_ns.max(self.started_ns)) / 1_000_000)
    }
}

impl ProcTable {
    /// A heartbeat received at `now_ns`, credited to the running row of its pid.
    /// Returns the heartbeat it replaces (the row's previous one).
    pub fn on_heartbeat(&mut self, h: &Heartbeat, now_ns: u64) -> Option<Heartbeat> {
        let p = self
            .rows
            .iter_mut()
            .find(|p| u64::from(p.pid) == h.pid && p.state == ProcState::Running)?;
        p.last_beat_ns = now_ns;
        Some(std::mem::replace(&mut p.last_hb, *h))
    }

    /// The supervisor itself was descheduled: the heartbeats it missed say nothing, so every
    /// process that has beaten counts as having beaten now.
    pub fn forgive_stall(&mut self, now_ns: u64) {
        for p in &mut self.rows {
            if p.last_beat_ns > 0 {
                p.last_beat_ns = now_ns;
            }
        }
    }
}

/// The loop rate from two heartbeats of sensor-proc, smoothed (EMA, Hz).
pub fn loop_rate_ema(ema: f64, prev: &Heartbeat, h: &Heartbeat) -> f64 {
    if prev.t_ns == 0 || h.t_ns <= prev.t_ns {
        return ema;
    }
    let rate = h.loops.saturating_sub(prev.loops) as f64 / ((h.t_ns - prev.t_ns) as f64 * 1e-9);
    if ema == 0.0 {
        rate
    } else {
        0.8 * ema + 0.2 * rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deploy::Restart;
    use crate::sup::procs::tests::row;
    use flexdamp_msg::ProcessKind;

    const S: u64 = 1_000_000_000;

    #[test]
    fn silence_is_judged_against_the_start_deadline_then_the_heartbeat_deadline() {
        let mut p = row(ProcessKind::Estimator, Restart::Always, 3);
        // Not running (no incarnation alive): never hung.
        assert_eq!(p.silent_ms(100 * S, S, 5 * S), None);
        p.state = ProcState::Running;
        p.alive = true;
        p.started_ns = 10 * S;
        assert_eq!(p.silent_ms(14 * S, S, 5 * S), None);
        assert_eq!(p.silent_ms(16 * S, S, 5 * S), Some(6_000));
        p.last_beat_ns = 16 * S;
        assert_eq!(p.silent_ms(16 * S + S / 2, S, 5 * S), None);
        assert_eq!(p.silent_ms(17 * S + 1, S, 5 * S), Some(1_000));
        let mut t = ProcTable {
            rows: vec![p],
            ready_samples: 10,
            next_instance: 1,
        };
        t.forgive_stall(30 * S);
        assert_eq!(t.rows[0].silent_ms(30 * S + S / 2, S, 5 * S), None);
    }

    #[test]
    fn the_loop_rate_follows_the_heartbeats_smoothed() {
        let hb = |loops, t_ns| Heartbeat {
            loops,
            t_ns,
            ..Heartbeat::default()
        };
        // No earlier heartbeat, or time not advancing: nothing learned.
        assert_eq!(loop_rate_ema(0.0, &Heartbeat::default(), &hb(10, S)), 0.0);
        assert_eq!(loop_rate_ema(5.0, &hb(10, S), &hb(20, S)), 5.0);
        let r = loop_rate_ema(0.0, &hb(0, S), &hb(200, 2 * S));
        assert!((r - 200.0).abs() < 1e-9);
        let r = loop_rate_ema(r, &hb(200, 2 * S), &hb(300, 3 * S));
        assert!((r - (0.8 * 200.0 + 0.2 * 100.0)).abs() < 1e-9);
    }
}
