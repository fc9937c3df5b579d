//! Runtime assurance: the supervisor guards the closed loop, not only the processes. Two
//! monitors judge the live samples while the damping controller is applied, and trip when the
//! loop leaves its safe region; the shell then falls back (to the replaced instance while it
//! is on probation in shadow, else SAFE_HOLD).
//!
//! - **Vibration growth** (model-free): the wrist torque about its own mean, as an RMS over
//!   windows of `window_s`. A damped loop's vibration decays after any excitation; a loop
//!   with a wrong model (or a wrong sign) pumps energy in. It trips when the RMS, above
//!   `floor_nm` (a multiple of the sensor's noise), grows window after window for
//!   `growth_windows` windows by at least `growth_ratio` each and by `growth_total` in all.
//!   A strike is one jump followed by decay; a move runs under PD, which is not judged.
//! - **Persistent vibration**: the same RMS, above `persist_floor_nm` (75× the sensor's
//!   noise, about a 10 mm swing of the paper's tip), not halved over `persist_windows`
//!   windows (2 s). A restarted estimator still converging damps a vibration of 0.12 N·m
//!   slowly (seen in the fault campaign): below the floor, it is not judged. Every preset damps a strike by far more than that (75 % within 0.6 s); a loop
//!   on a wrong model can hold a steady limit cycle (36 mm at 0.7 V, seen live) that neither
//!   grows nor saturates.
//! - **Sustained saturation**: the applied voltage at the limit for more than
//!   `saturation_fraction` of each of `saturation_windows` windows in a row, or of one
//!   window in which the vibration did not decay (to less than `saturated_decay` of the
//!   window before). A good damping
//!   design stays far from it (1.1 V peak after a 0.05 N·s strike on the paper's rig,
//!   against 5.32 V); a diverging or limit-cycling one reaches it every cycle (a design for a
//!   beam 40 % softer than the rig's: a 370 mm limit cycle at the limit 13–19 % of the time).
//!
//! Pure: fed samples, applied voltages and the mode; returns a [`Trip`]. It is re-armed
//! ([`Assurance::rearm`]) whenever the applied instance or the mode changes, and judges a
//! window only when the whole window ran in DAMPING under the same instance.

use flexdamp_msg::{RigMode, SensorSample};

/// The monitors' thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    pub window_s: f64,
    /// RMS below this (N·m) is noise: never judged as growth.
    pub floor_nm: f64,
    pub growth_ratio: f64,
    pub growth_windows: u32,
    pub growth_total: f64,
    /// RMS above this (N·m) must halve within `persist_windows` windows.
    pub persist_floor_nm: f64,
    pub persist_windows: usize,
    /// |u| at or above this (V) counts as saturated.
    pub saturated_v: f64,
    pub saturation_fraction: f64,
    pub saturation_windows: u32,
    /// A saturated window whose RMS is at least this fraction of the previous one's trips at
    /// once (the loop is at its limit and not damping).
    pub saturated_decay: f64,
}

impl Thresholds {
    /// From the rig: the floor at 5× the torque sensor's noise (a window's RMS of pure noise
    /// is the noise's standard deviation), saturation at 98 % of the voltage limit.
    pub fn for_rig(torque_noise_std_nm: f64, voltage_limit_v: f64) -> Self {
        Thresholds {
            window_s: 0.5,
            floor_nm: (5.0 * torque_noise_std_nm).max(1e-4),
            growth_ratio: 1.05,
            growth_windows: 4,
            growth_total: 1.5,
            persist_floor_nm: (75.0 * torque_noise_std_nm).max(1e-3),
            persist_windows: 4,
            saturated_v: 0.98 * voltage_limit_v,
            saturation_fraction: 0.1,
            saturation_windows: 2,
            saturated_decay: 0.8,
        }
    }
}

/// Why the loop is judged unsafe.
#[derive(Debug, Clone, PartialEq)]
pub struct Trip {
    pub monitor: &'static str,
    pub reason: String,
    /// From the onset the monitor saw (the start of the first bad window) to the trip (ms).
    pub detect_ms: f64,
}

/// One window being summed.
#[derive(Debug, Clone, Copy, Default)]
struct Window {
    t0_ns: u64,
    n: u32,
    sum: f64,
    sum_sq: f64,
    saturated: u32,
    statuses: u32,
}

impl Window {
    fn rms(&self) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let n = f64::from(self.n);
        let mean = self.sum / n;
        (self.sum_sq / n - mean * mean).max(0.0).sqrt()
    }
}

#[derive(Debug, Clone)]
pub struct Assurance {
    k: Thresholds,
    window_ns: u64,
    current: Option<Window>,
    /// The previous complete window's RMS.
    last_rms: Option<f64>,
    /// The RMS of the newest windows, oldest first, and when the oldest began.
    history: std::collections::VecDeque<(u64, f64)>,
    streak: u32,
    streak_growth: f64,
    streak_t0_ns: u64,
    saturated_windows: u32,
    saturated_t0_ns: u64,
    /// The instance and mode the current window runs under.
    under: Option<(u64, RigMode)>,
}

impl Assurance {
    pub fn new(k: Thresholds) -> Self {
        Assurance {
            window_ns: (k.window_s * 1e9) as u64,
            k,
            current: None,
            last_rms: None,
            history: std::collections::VecDeque::with_capacity(8),
            streak: 0,
            streak_growth: 1.0,
            streak_t0_ns: 0,
            saturated_windows: 0,
            saturated_t0_ns: 0,
            under: None,
        }
    }

    /// Forgets everything: a new instance, a new mode, a re-homing move.
    pub fn rearm(&mut self) {
        self.current = None;
        self.last_rms = None;
        self.history.clear();
        self.streak = 0;
        self.streak_growth = 1.0;
        self.saturated_windows = 0;
        self.under = None;
    }

    /// An applied voltage (actuator-proc's status for a sample).
    pub fn on_applied(&mut self, applied_v: f64) {
        if let Some(w) = self.current.as_mut() {
            w.statuses += 1;
            if !applied_v.is_finite() || applied_v.abs() >= self.k.saturated_v {
                w.saturated += 1;
            }
        }
    }

    /// A sample, in the mode and under the instance that answered it. Returns a trip when a
    /// window closes on a verdict.
    pub fn on_sample(&mut self, s: &SensorSample, mode: RigMode, instance: u64) -> Option<Trip> {
        if self.under != Some((instance, mode)) {
            self.rearm();
            self.under = Some((instance, mode));
        }
        if mode != RigMode::Damping || !flexdamp_control::pipeline::usable(s) {
            return None;
        }
        let w = self.current.get_or_insert(Window {
            t0_ns: s.t_sample_ns,
            ..Window::default()
        });
        if s.t_sample_ns.saturating_sub(w.t0_ns) < self.window_ns {
            w.n += 1;
            w.sum += s.torque_nm;
            w.sum_sq += s.torque_nm * s.torque_nm;
            return None;
        }
        let done = *w;
        *w = Window {
            t0_ns: s.t_sample_ns,
            n: 1,
            sum: s.torque_nm,
            sum_sq: s.torque_nm * s.torque_nm,
            ..Window::default()
        };
        self.judge(&done, s.t_sample_ns)
    }

    fn judge(&mut self, w: &Window, now_ns: u64) -> Option<Trip> {
        let since = |t0: u64| now_ns.saturating_sub(t0) as f64 / 1e6;
        let rms = w.rms();
        // Saturated while the vibration does not decay: a damping loop at its limit that
        // is not winning. A good loop saturated by a hard strike decays at once (h2-tuned:
        // to a third within 0.5 s).
        let not_decaying = self
            .last_rms
            .is_some_and(|p| p > self.k.floor_nm && rms >= self.k.saturated_decay * p);
        if w.statuses > 0
            && f64::from(w.saturated) > self.k.saturation_fraction * f64::from(w.statuses)
        {
            if self.saturated_windows == 0 {
                self.saturated_t0_ns = w.t0_ns;
            }
            self.saturated_windows += 1;
            if self.saturated_windows >= self.k.saturation_windows || not_decaying {
                let why = if not_decaying {
                    format!("while the vibration did not decay ({:.4} N·m RMS)", rms)
                } else {
                    format!(
                        "in {} windows of {:.1} s in a row",
                        self.saturated_windows, self.k.window_s
                    )
                };
                let trip = Trip {
                    monitor: "saturation",
                    reason: format!(
                        "the applied voltage reached the limit ({:.2} V) in {} of {} samples of damping {why}",
                        self.k.saturated_v, w.saturated, w.statuses
                    ),
                    detect_ms: since(self.saturated_t0_ns),
                };
                self.rearm();
                return Some(trip);
            }
        } else {
            self.saturated_windows = 0;
        }
        let prev = self.last_rms.replace(rms);
        if self.history.len() > self.k.persist_windows {
            self.history.pop_front();
        }
        self.history.push_back((w.t0_ns, rms));
        if self.history.len() > self.k.persist_windows {
            let (t_old, old) = self.history[0];
            if self
                .history
                .iter()
                .all(|&(_, r)| r > self.k.persist_floor_nm)
                && rms > 0.5 * old
            {
                let trip = Trip {
                    monitor: "persistent_vibration",
                    reason: format!(
                        "the wrist torque's vibration stayed at {:.3} N·m RMS (from {:.3}) over {} windows of {:.1} s under damping: not damped",
                        rms, old, self.k.persist_windows, self.k.window_s
                    ),
                    detect_ms: since(t_old),
                };
                self.rearm();
                return Some(trip);
            }
        }
        match prev {
            Some(p) if rms > self.k.floor_nm && p > 0.0 && rms >= self.k.growth_ratio * p => {
                if self.streak == 0 {
                    self.streak_t0_ns = w.t0_ns;
                    self.streak_growth = 1.0;
                }
                self.streak += 1;
                self.streak_growth *= rms / p;
            }
            _ => {
                self.streak = 0;
                self.streak_growth = 1.0;
            }
        }
        if self.streak >= self.k.growth_windows && self.streak_growth >= self.k.growth_total {
            let trip = Trip {
                monitor: "vibration_growth",
                reason: format!(
                    "the wrist torque's vibration grew {:.2}× over {} windows of {:.1} s (now {:.4} N·m RMS) under damping",
                    self.streak_growth, self.streak, self.k.window_s, rms
                ),
                detect_ms: since(self.streak_t0_ns),
            };
            self.rearm();
            return Some(trip);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 5_000_000;

    fn k() -> Thresholds {
        Thresholds::for_rig(0.002, 5.32)
    }

    fn sample(n: u64, torque: f64) -> SensorSample {
        SensorSample {
            seq: n,
            t_sample_ns: n * P,
            t_woke_ns: n * P,
            torque_nm: torque,
            ..SensorSample::default()
        }
    }

    /// A 2.5 Hz vibration of amplitude `a(t)` on a tare, with deterministic noise; `u` applied.
    fn run(a: impl Fn(f64) -> f64, u: impl Fn(f64) -> f64, seconds: f64) -> Option<(Trip, f64)> {
        let mut m = Assurance::new(k());
        let n_max = (seconds * 200.0) as u64;
        for n in 1..=n_max {
            let t = n as f64 * 0.005;
            let noise = 0.002 * ((n * 7919 % 1000) as f64 / 500.0 - 1.0);
            let tq = 0.3 + a(t) * (2.0 * std::f64::consts::PI * 2.5 * t).sin() + noise;
            m.on_applied(u(t));
            if let Some(trip) = m.on_sample(&sample(n, tq), RigMode::Damping, 7) {
                return Some((trip, t));
            }
        }
        None
    }

    #[test]
    fn a_decaying_vibration_after_a_strike_never_trips() {
        // Struck at 1 s, decaying at the damped loop's rate; rest before it.
        let a = |t: f64| {
            if t < 1.0 {
                0.0
            } else {
                0.2 * (-(t - 1.0) / 0.4).exp()
            }
        };
        assert_eq!(run(a, |t| 1.0 * (-t).exp(), 10.0), None);
        // Noise alone, and a small steady limit cycle (a good loop's friction), neither.
        assert_eq!(run(|_| 0.0, |_| 0.3, 10.0), None);
        assert_eq!(run(|_| 0.02, |_| 0.3, 20.0), None);
        // The slowest preset's decay (75 % in 0.6 s) after a hard strike: no trip either.
        let slow = |t: f64| {
            if t < 1.0 {
                0.0
            } else {
                2.0 * (-(t - 1.0) / 0.43).exp()
            }
        };
        assert_eq!(run(slow, |_| 1.0, 10.0), None);
    }

    #[test]
    fn a_growing_vibration_trips_within_a_few_windows() {
        // 17 → 105 mm over 5 s, as a wrong-model design did live: ×1.4 per second.
        let (trip, t) = run(|t| 0.01 * 1.4f64.powf(t), |_| 1.0, 10.0).expect("a trip");
        assert_eq!(trip.monitor, "vibration_growth");
        assert!(trip.reason.contains("grew"), "{}", trip.reason);
        assert!(t < 4.0, "tripped at {t} s");
        assert!(
            trip.detect_ms >= 1500.0 && trip.detect_ms < 3000.0,
            "{}",
            trip.detect_ms
        );
    }

    #[test]
    fn a_steady_large_vibration_trips_as_not_damped() {
        // 36 mm at 0.7 V, neither growing nor saturated: what a wrong model held live.
        let (trip, t) = run(|_| 0.7, |_| 0.7, 10.0).expect("a trip");
        assert_eq!(trip.monitor, "persistent_vibration");
        assert!(t <= 2.6, "tripped at {t} s");
        assert!(trip.detect_ms >= 2000.0, "{}", trip.detect_ms);
        // A restarted estimator converging on a 0.12 N·m vibration: under the floor.
        assert_eq!(run(|t| 0.17 * (1.0 - 0.02 * t), |_| 0.7, 10.0), None);
    }

    #[test]
    fn sustained_saturation_trips_a_brief_one_does_not() {
        let (trip, t) = run(|_| 0.2, |_| 5.32, 5.0).expect("a trip");
        assert_eq!(trip.monitor, "saturation");
        assert!(t <= 1.55, "tripped at {t} s");
        // A limit cycle touching the limit 15 % of the time, as a wrong-model design does.
        let cycle = |t: f64| if (t * 2.5).fract() < 0.15 { 5.32 } else { 2.0 };
        let (trip, _) = run(|_| 0.2, cycle, 5.0).expect("a trip");
        assert_eq!(trip.monitor, "saturation");
        // 0.1 s at the limit in every second: never two windows in a row.
        let brief = |t: f64| if t.fract() < 0.1 { 5.32 } else { 0.5 };
        assert_eq!(run(|_| 0.0, brief, 10.0), None);
        // A hard strike on a good loop: at the limit for 0.15 s while the vibration decays.
        let a = |t: f64| {
            if t < 2.0 {
                0.0
            } else {
                2.0 * (-(t - 2.0) / 0.4).exp()
            }
        };
        let u = |t: f64| if (2.0..2.15).contains(&t) { 5.32 } else { 0.5 };
        assert_eq!(run(a, u, 10.0), None);
        // At the limit and not decaying: one window after the first saturated one.
        let (trip, t) = run(|_| 0.3, cycle, 5.0).expect("a trip");
        assert_eq!(trip.monitor, "saturation");
        assert!(t <= 1.05, "tripped at {t} s");
    }

    #[test]
    fn only_damping_under_one_instance_is_judged() {
        let mut m = Assurance::new(k());
        // Saturated under PD (a move): never judged.
        for n in 1..=600 {
            m.on_applied(5.32);
            assert_eq!(m.on_sample(&sample(n, 0.0), RigMode::Pd, 7), None);
        }
        // A change of instance every 0.4 s (a takeover) starts the window over each time.
        for n in 601..=1400 {
            m.on_applied(5.32);
            let instance = 7 + (n / 80);
            assert_eq!(
                m.on_sample(&sample(n, 0.0), RigMode::Damping, instance),
                None
            );
        }
    }
}
