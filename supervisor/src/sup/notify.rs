//! The systemd notify protocol's decisions (sd_notify(3)), pure: READY once the loop runs under
//! control, STATUS when the mode changes, WATCHDOG every half watchdog period from the
//! supervisor's own tick — so a hung supervisor (SIGSTOPped, stuck) stops pinging and systemd
//! restarts it — and STOPPING at the shutdown. The shell (`up.rs`) sends what this returns.

use flexdamp_msg::RigMode;

/// One notification to send.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Notice {
    /// `READY=1`: the deployment is up and the loop controls the joint.
    Ready,
    /// `STATUS=…`, for `systemctl status`.
    Status(String),
    /// `WATCHDOG=1`.
    Watchdog,
    /// `STOPPING=1`.
    Stopping,
}

/// What has been said so far.
#[derive(Debug, Clone)]
pub struct Notify {
    ready: bool,
    status: Option<RigMode>,
    /// Half the watchdog period (ns), if systemd asked for pings (`WATCHDOG_USEC`).
    every_ns: Option<u64>,
    last_ping_ns: Option<u64>,
}

impl Notify {
    /// `watchdog_usec`: systemd's `WATCHDOG_USEC`, if set for this process.
    pub fn new(watchdog_usec: Option<u64>) -> Self {
        Notify {
            ready: false,
            status: None,
            every_ns: watchdog_usec.filter(|u| *u > 0).map(|u| u * 1000 / 2),
            last_ping_ns: None,
        }
    }

    /// One supervisor tick at `now_ns` with the rig in `mode`. The loop runs under control in
    /// every mode but OFF: PD holding or moving the joint, damping, or actuator-proc's hold.
    pub fn tick(&mut self, now_ns: u64, mode: RigMode) -> Vec<Notice> {
        let mut out = Vec::new();
        if self.status != Some(mode) {
            self.status = Some(mode);
            out.push(Notice::Status(format!("mode {}", mode.name())));
        }
        if !self.ready && mode != RigMode::Off {
            self.ready = true;
            out.push(Notice::Ready);
        }
        if let Some(every) = self.every_ns {
            if self
                .last_ping_ns
                .is_none_or(|t| now_ns.saturating_sub(t) >= every)
            {
                self.last_ping_ns = Some(now_ns);
                out.push(Notice::Watchdog);
            }
        }
        out
    }

    /// At the shutdown.
    pub fn stopping(&mut self) -> Vec<Notice> {
        vec![
            Notice::Stopping,
            Notice::Status("shutting down: actuator first".into()),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn ready_once_when_the_loop_runs_and_status_on_each_change() {
        let mut n = Notify::new(None);
        assert_eq!(n.tick(0, RigMode::Off), [Notice::Status("mode off".into())]);
        assert!(n.tick(10 * MS, RigMode::Off).is_empty());
        assert_eq!(
            n.tick(20 * MS, RigMode::Pd),
            [Notice::Status("mode pd".into()), Notice::Ready]
        );
        assert_eq!(
            n.tick(30 * MS, RigMode::Damping),
            [Notice::Status("mode damping".into())]
        );
        // A safe hold or OFF later is a status, never a second READY.
        assert_eq!(
            n.tick(40 * MS, RigMode::SafeHold),
            [Notice::Status("mode safe_hold".into())]
        );
        assert_eq!(
            n.tick(50 * MS, RigMode::Off),
            [Notice::Status("mode off".into())]
        );
        assert!(!n.tick(60 * MS, RigMode::Pd).contains(&Notice::Ready));
    }

    #[test]
    fn watchdog_pings_every_half_period_and_only_when_asked() {
        let mut quiet = Notify::new(None);
        for t in 0..100 {
            assert!(!quiet
                .tick(t * 10 * MS, RigMode::Damping)
                .contains(&Notice::Watchdog));
        }
        // WatchdogSec=1s: a ping every 0.5 s of ticks.
        let mut n = Notify::new(Some(1_000_000));
        let pings: Vec<u64> = (0..=200)
            .filter(|t| {
                n.tick(t * 10 * MS, RigMode::Damping)
                    .contains(&Notice::Watchdog)
            })
            .collect();
        assert_eq!(pings, [0, 50, 100, 150, 200]);
    }

    #[test]
    fn a_supervisor_that_stops_ticking_stops_pinging_then_pings_at_once_when_it_resumes() {
        let mut n = Notify::new(Some(1_000_000));
        assert!(n.tick(0, RigMode::Damping).contains(&Notice::Watchdog));
        // No tick for 3 s (SIGSTOP): nothing is sent, because nothing runs. The first tick
        // after it pings at once.
        assert!(n
            .tick(3000 * MS, RigMode::Damping)
            .contains(&Notice::Watchdog));
        assert!(!n
            .tick(3010 * MS, RigMode::Damping)
            .contains(&Notice::Watchdog));
    }

    #[test]
    fn stopping_says_so() {
        let mut n = Notify::new(Some(1_000_000));
        assert_eq!(n.stopping()[0], Notice::Stopping);
    }
}
