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
