//! Real-time plumbing of the processes: the monotonic clock, a periodic loop on absolute
//! deadlines, memory locking, SCHED_FIFO and CPU pinning.
//!
//! Absolute deadlines (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), never a relative
//! sleep: a relative sleep adds each iteration's own run time and drifts.

use rustix::thread::ClockId;
use rustix::time::Timespec;

/// CLOCK_MONOTONIC now (ns). Real-time: yes.
pub fn now_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

fn timespec(ns: u64) -> Timespec {
    Timespec {
        tv_sec: (ns / 1_000_000_000) as _,
        tv_nsec: (ns % 1_000_000_000) as _,
    }
}

/// A periodic loop clock on absolute deadlines.
#[derive(Debug, Clone)]
pub struct PeriodicClock {
    period_ns: u64,
    next_ns: u64,
    /// Periods skipped because a wake-up came after the next deadline.
    pub missed: u64,
}

/// One tick of a [`PeriodicClock`].
#[derive(Debug, Clone, Copy)]
pub struct Tick {
    /// The deadline this tick was scheduled for (ns).
    pub deadline_ns: u64,
    /// When the thread actually woke (ns); minus the deadline, the wake-up jitter.
    pub woke_ns: u64,
    /// Periods since the clock started (counts skipped periods too).
    pub index: u64,
}

impl PeriodicClock {
    /// A clock whose first deadline is one period from now.
    pub fn new(period_ns: u64) -> Self {
        let period_ns = period_ns.max(1);
        PeriodicClock {
            period_ns,
            next_ns: now_ns() + period_ns,
            missed: 0,
        }
    }

    /// A clock on the global grid of its period: every deadline is a whole multiple of the
    /// period on CLOCK_MONOTONIC, so `deadline / period` numbers the samples the same way
    /// across a restart of the process (a restarted loop clock continues the numbering).
    pub fn aligned(period_ns: u64) -> Self {
        let period_ns = period_ns.max(1);
        let now = now_ns();
        PeriodicClock {
            period_ns,
            next_ns: (now / period_ns + 2) * period_ns,
            missed: 0,
        }
    }

    /// The period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Sleeps until the next deadline and returns it. If the caller overran (the deadline has
    /// passed by more than a period), whole periods are skipped and counted as missed, so the
    /// loop stays on its grid. Real-time: yes (one syscall, no allocation).
    pub fn wait(&mut self, start_ns: u64) -> Tick {
        let deadline = self.next_ns;
        while rustix::thread::clock_nanosleep_absolute(ClockId::Monotonic, &timespec(deadline))
            .is_err()
        {
            // EINTR: sleep again to the same absolute deadline.
        }
        let woke = now_ns();
        self.next_ns = deadline + self.period_ns;
        if woke > self.next_ns {
            let behind = (woke - self.next_ns) / self.period_ns + 1;
            self.missed += behind;
            self.next_ns += behind * self.period_ns;
        }
        Tick {
            deadline_ns: deadline,
            woke_ns: woke,
            index: (deadline.saturating_sub(start_ns)) / self.period_ns,
        }
    }
}

/// What [`apply_realtime`] could and could not do; not permitted is not an error.
#[derive(Debug, Clone, Default)]
pub struct RealtimeReport {
    /// What could not be done (no permission for SCHED_FIFO, the CPU absent, …), for the log.
    pub warnings: Vec<String>,
}

/// Locks memory (`mlockall`), and optionally sets SCHED_FIFO at `priority` (1–99, 0 = leave the
/// scheduler alone) and pins to `cpu` (negative = no pinning). Each step that is not permitted
/// gives one warning; the process runs on. Not real-time (call before the loop).
pub fn apply_realtime(lock_memory: bool, priority: i32, cpu: i32) -> RealtimeReport {
    let mut report = RealtimeReport::default();
    if lock_memory {
        if let Err(e) = rustix::mm::mlockall(
            rustix::mm::MlockAllFlags::CURRENT | rustix::mm::MlockAllFlags::FUTURE,
        ) {
            report.warnings.push(format!(
                "mlockall not permitted ({e}); running without locked memory"
            ));
        }
    }
    if priority > 0 {
        let param = libc::sched_param {
            sched_priority: priority.clamp(1, 99),
        };
        // SAFETY: sched_setscheduler with pid 0 (this thread's process) and a valid param.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc != 0 {
            report.warnings.push(format!(
                "SCHED_FIFO priority {priority} not permitted ({}); running with the default scheduler",
                std::io::Error::last_os_error()
            ));
        }
    }
    if cpu >= 0 {
        let mut set = rustix::thread::CpuSet::new();
        set.set(cpu as usize);
        if let Err(e) = rustix::thread::sched_setaffinity(None, &set) {
            report.warnings.push(format!(
                "pinning to CPU {cpu} not permitted ({e}); running unpinned"
            ));
        }
    }
    report
}

/// A bounded spin window around a grid instant: where the next input's arrival is
/// predictable from the sampling grid, a stage that polls from shortly before it until
/// shortly after it sees the input as soon as it is published, without a wake-up. Outside
/// the window it blocks. A spinning stage never spins on the core that feeds it (it would
/// starve it), so the window is a deployment choice, off by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SpinWindow {
    /// How long before the grid instant the window opens (ns).
    pub lead_ns: u64,
    /// How long after the grid instant it closes (ns); 0 = never spin.
    pub length_ns: u64,
}

/// How a stage waits for its next input ([`SpinWindow::plan`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// Poll until the input arrives or this instant passes (ns, CLOCK_MONOTONIC).
    Spin {
        /// The end of the window (ns, CLOCK_MONOTONIC).
        until_ns: u64,
    },
    /// Block on the stage's events for at most this long (ns).
    Block {
        /// The longest wait (ns).
        timeout_ns: u64,
    },
    /// Sleep to this instant, when the window opens (ns, CLOCK_MONOTONIC), on the clock
    /// alone: nothing is due before it, and a blocking wait's timeout wakes too late to open
    /// a window of tens of µs (measured: a WaitSet timeout came back 260 µs late here,
    /// after the sample it was to wait for).
    Sleep {
        /// When the window opens (ns, CLOCK_MONOTONIC).
        until_ns: u64,
    },
}

impl SpinWindow {
    /// From microseconds, as a deployment gives them; non-finite or negative is 0.
    pub fn from_us(lead_us: f64, length_us: f64) -> Self {
        let ns = |us: f64| {
            if us.is_finite() && us > 0.0 {
                (us * 1e3) as u64
            } else {
                0
            }
        };
        SpinWindow {
            lead_ns: ns(lead_us),
            length_ns: ns(length_us),
        }
    }

    /// How to wait at `now` for an input expected at the grid instant `expected_ns` (none
    /// known yet: block), blocking at most `timeout_ns` (the stage's own deadline).
    /// Real-time: yes.
    pub fn plan(&self, now: u64, expected_ns: Option<u64>, timeout_ns: u64) -> Wait {
        let Some(t) = expected_ns.filter(|_| self.length_ns > 0) else {
            return Wait::Block { timeout_ns };
        };
        let open = t.saturating_sub(self.lead_ns);
        let close = t.saturating_add(self.length_ns);
        if now < open {
            if open - now <= timeout_ns {
                Wait::Sleep { until_ns: open }
            } else {
                Wait::Block { timeout_ns }
            }
        } else if now < close {
            Wait::Spin {
                until_ns: close.min(now.saturating_add(timeout_ns)),
            }
        } else {
            Wait::Block { timeout_ns }
        }
    }
}

/// Sleeps to the absolute instant `until_ns` (CLOCK_MONOTONIC). Real-time: yes.
pub fn sleep_until(until_ns: u64) {
    while rustix::thread::clock_nanosleep_absolute(ClockId::Monotonic, &timespec(until_ns)).is_err()
    {
        // EINTR: sleep again to the same instant.
    }
}

/// Polls `ready` until it holds or `until_ns` passes (CLOCK_MONOTONIC); whether it held.
/// Real-time: yes (no syscall but the vDSO clock, no allocation).
pub fn spin_until(until_ns: u64, mut ready: impl FnMut() -> bool) -> bool {
    loop {
        if ready() {
            return true;
        }
        if now_ns() >= until_ns {
            return false;
        }
        core::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: SpinWindow = SpinWindow {
        lead_ns: 50_000,
        length_ns: 200_000,
    };

    #[test]
    fn off_or_without_a_grid_it_always_blocks() {
        let off = SpinWindow::default();
        assert_eq!(
            off.plan(1_000_000, Some(1_000_000), 500),
            Wait::Block { timeout_ns: 500 }
        );
        assert_eq!(
            W.plan(1_000_000, None, 500),
            Wait::Block { timeout_ns: 500 }
        );
    }

    #[test]
    fn before_the_window_it_sleeps_until_the_window_opens() {
        // Expected at 1 ms: the window opens at 0.95 ms.
        assert_eq!(
            W.plan(900_000, Some(1_000_000), 1_000_000),
            Wait::Sleep { until_ns: 950_000 }
        );
        // The stage's own deadline comes first.
        assert_eq!(
            W.plan(900_000, Some(1_000_000), 20_000),
            Wait::Block { timeout_ns: 20_000 }
        );
    }

    #[test]
    fn inside_the_window_it_spins_at_most_to_its_end_or_the_deadline() {
        assert_eq!(
            W.plan(960_000, Some(1_000_000), 1_000_000),
            Wait::Spin {
                until_ns: 1_200_000
            }
        );
        assert_eq!(
            W.plan(960_000, Some(1_000_000), 40_000),
            Wait::Spin {
                until_ns: 1_000_000
            }
        );
    }

    #[test]
    fn after_the_window_it_blocks_again() {
        assert_eq!(
            W.plan(1_200_000, Some(1_000_000), 700),
            Wait::Block { timeout_ns: 700 }
        );
    }

    #[test]
    fn microseconds_convert_and_nonsense_is_off() {
        assert_eq!(
            SpinWindow::from_us(50.0, 200.0),
            SpinWindow {
                lead_ns: 50_000,
                length_ns: 200_000
            }
        );
        assert_eq!(SpinWindow::from_us(f64::NAN, -3.0), SpinWindow::default());
    }
}
