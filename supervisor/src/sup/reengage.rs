//! Re-engagement after a fallback: a false alarm must not cost the user damping for good.
//!
//! The policy (`[assurance] reengage`, default `once`), the Simplex rule of switching back
//! once the state is safe again, bounded so that a loop that really misbehaves is not tried
//! over and over:
//!
//! - Only a fallback **to PD by a window monitor** (`vibration_growth`,
//!   `persistent_vibration`, `saturation`) is re-engaged: these judge behaviour, and
//!   behaviour has other causes than the design (a storm of knocks, a takeover's transient).
//!   A hard monitor's verdict is about the measurement or the estimate (a stuck or biased
//!   sensor, an innovation the model cannot explain, a non-finite estimate): re-trying the
//!   same loop on the same measurement would meet the same fault, so it is never re-engaged.
//!   Neither is a rollback to the instance on probation: the rig is damped by the replaced
//!   controller, no damping is lost, and the new design stays retired (the model check or a
//!   monitor rejected it).
//! - It waits `reengage_quiet_s` under PD with the beam quiet: the newest window's
//!   vibration under the persistent floor (about 10 mm at the tip) and no saturated output.
//!   A damping design re-engaged on a beam at rest starts inside its recoverable region.
//! - Then it re-engages the **same instance** (still running, still ready by its own
//!   checks) and puts it on probation for `reengage_probation_s`: a trip of any monitor
//!   within it is final (PD until the operator asks for damping), so a loop that really is
//!   unstable costs one more detection time (a few seconds of a growth the monitors stop
//!   at a few mm), never a cycle.
//! - The operator's word (a mode, a move, a swap) ends any re-engagement in progress.
//!
//! Pure: fed the fallbacks, the samples and voltages and the clock; returns the action.

use flexdamp_msg::operator::ReengageReport;
use flexdamp_msg::{RigMode, SensorSample};

/// `[assurance] reengage`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum ReengagePolicy {
    /// A fallback is final: damping again only on the operator's request.
    Never = 0,
    /// A window monitor's fallback to PD is re-tried once, after a quiet period, on probation.
    Once = 1,
}

impl ReengagePolicy {
    /// Its name in the `[assurance]` table ("never", "once").
    pub const fn name(self) -> &'static str {
        match self {
            ReengagePolicy::Never => "never",
            ReengagePolicy::Once => "once",
        }
    }
}

/// The monitors that judge behaviour over windows (re-engaged after a fallback); the others
/// judge the measurement or the estimate.
pub fn is_window_monitor(monitor: &str) -> bool {
    matches!(
        monitor,
        "vibration_growth" | "persistent_vibration" | "saturation"
    )
}

/// The re-engagement's settings, in the rig's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReengageConfig {
    /// Once or never.
    pub policy: ReengagePolicy,
    /// The quiet time under PD before damping is re-engaged (ns).
    pub quiet_ns: u64,
    /// After a re-engagement, a trip within this long is final (ns).
    pub probation_ns: u64,
    /// The window the quiet is judged over (ns).
    pub window_ns: u64,
    /// The newest window's RMS must be under this (N·m).
    pub quiet_rms_nm: f64,
    /// |u| at or above this (V) is saturated: not quiet.
    pub saturated_v: f64,
}

/// Where the re-engagement of a fallback stands.
#[derive(Debug, Clone, PartialEq)]
pub enum State {
    /// No fallback to re-engage.
    Idle,
    /// Waiting for quiet under PD after `monitor`'s fallback of `instance` at `since_ns`.
    Waiting {
        /// The instance that fell back.
        instance: u64,
        /// The monitor that tripped.
        monitor: String,
        /// When it fell back (ns).
        since_ns: u64,
    },
    /// Re-engaged at `since_ns`; a trip before `until_ns` is final.
    Probation {
        /// The re-engaged instance.
        instance: u64,
        /// When it was re-engaged (ns).
        since_ns: u64,
        /// The end of its probation (ns).
        until_ns: u64,
    },
    /// No re-engagement (why), until the operator asks for damping.
    Final {
        /// The instance that stays disengaged.
        instance: u64,
        /// Why, in words.
        why: String,
    },
}

/// Where a fallback sent the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fallen {
    /// Back to the instance on probation: still damped.
    Rollback,
    /// The PD baseline: no damping.
    Pd,
    /// The broken instance is restarted fresh, and the schedule resumes under it.
    Restart,
}

/// What the shell does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReengageAction {
    /// Damping again under `instance`, with this text for the event.
    Damping {
        /// The instance that damps again.
        instance: u64,
        /// The event's text.
        text: String,
    },
}

/// The re-engagement machine: fed the fallbacks, the samples, the applied voltages and the
/// clock, it says when to damp again.
#[derive(Debug, Clone)]
pub struct Reengage {
    k: ReengageConfig,
    state: State,
    /// The window being summed: start, n, Σx, Σx², any saturated output.
    win: (u64, u32, f64, f64, bool),
    /// The newest complete window was quiet.
    quiet: bool,
    quiet_since_ns: Option<u64>,
    reengaged: u32,
}

impl Reengage {
    /// The machine of `k`, idle.
    pub fn new(k: ReengageConfig) -> Self {
        Reengage {
            k,
            state: State::Idle,
            win: (0, 0, 0.0, 0.0, false),
            quiet: false,
            quiet_since_ns: None,
            reengaged: 0,
        }
    }

    /// Where it stands (for the tests).
    #[cfg(test)]
    pub fn state(&self) -> &State {
        &self.state
    }

    /// A fallback of `instance` by `monitor`, to `fallen`; `proven` when the instance runs
    /// the deployment's own design (a swap's new design has no record yet: a window monitor
    /// rejecting it is the first verdict on it, and it is not re-tried). Returns what is
    /// decided, for the event log.
    pub fn on_fallback(
        &mut self,
        monitor: &str,
        fallen: Fallen,
        proven: bool,
        instance: u64,
        now_ns: u64,
    ) -> String {
        let on_probation = matches!(self.state,
            State::Probation { instance: i, until_ns, .. } if i == instance && now_ns <= until_ns);
        let (state, text) = if on_probation {
            (
                State::Final {
                    instance,
                    why: format!("a second fallback ({monitor}) while on probation"),
                },
                format!("re-engagement: a second fallback ({monitor}) on probation: final, PD until the operator asks for damping"),
            )
        } else if self.k.policy == ReengagePolicy::Never {
            (
                State::Final {
                    instance,
                    why: "the policy is never".into(),
                },
                "re-engagement: none (assurance.reengage = \"never\")".into(),
            )
        } else if fallen == Fallen::Rollback {
            (
                State::Idle,
                "re-engagement: none needed (the rig is damped by the instance on probation)"
                    .into(),
            )
        } else if fallen == Fallen::Restart {
            (
                State::Idle,
                "re-engagement: none needed (a fresh instance resumes the schedule)".into(),
            )
        } else if !proven {
            (
                State::Final {
                    instance,
                    why: format!("{monitor} rejected a design swapped in, not the deployment's"),
                },
                format!("re-engagement: none (a swapped-in design that {monitor} rejected)"),
            )
        } else if !is_window_monitor(monitor) {
            (
                State::Final {
                    instance,
                    why: format!("{monitor} judges the measurement or the estimate"),
                },
                format!("re-engagement: none ({monitor} is a hard monitor)"),
            )
        } else {
            (
                State::Waiting {
                    instance,
                    monitor: monitor.to_string(),
                    since_ns: now_ns,
                },
                format!(
                    "re-engagement: instance {instance} once more after {:.1} s of quiet under PD, on probation for {:.1} s",
                    self.k.quiet_ns as f64 * 1e-9,
                    self.k.probation_ns as f64 * 1e-9
                ),
            )
        };
        self.state = state;
        self.quiet = false;
        self.quiet_since_ns = None;
        self.win = (0, 0, 0.0, 0.0, false);
        text
    }

    /// The operator decided (a mode, a move, a swap): no automatic re-engagement.
    pub fn on_operator(&mut self) {
        if !matches!(self.state, State::Probation { .. }) {
            self.state = State::Idle;
        }
    }

    /// An applied voltage.
    pub fn on_applied(&mut self, applied_v: f64) {
        if !applied_v.is_finite() || applied_v.abs() >= self.k.saturated_v {
            self.win.4 = true;
        }
    }

    /// A sample (any mode): the quiet windows.
    pub fn on_sample(&mut self, s: &SensorSample) {
        if !matches!(self.state, State::Waiting { .. }) || !s.torque_nm.is_finite() {
            return;
        }
        if self.win.1 == 0 {
            self.win.0 = s.t_sample_ns;
        }
        if s.t_sample_ns.saturating_sub(self.win.0) >= self.k.window_ns && self.win.1 >= 2 {
            let n = f64::from(self.win.1);
            let mean = self.win.2 / n;
            let rms = (self.win.3 / n - mean * mean).max(0.0).sqrt();
            let quiet = rms < self.k.quiet_rms_nm && !self.win.4;
            if quiet && self.quiet_since_ns.is_none() {
                self.quiet_since_ns = Some(self.win.0);
            }
            if !quiet {
                self.quiet_since_ns = None;
            }
            self.quiet = quiet;
            self.win = (s.t_sample_ns, 0, 0.0, 0.0, false);
        }
        self.win.1 += 1;
        self.win.2 += s.torque_nm;
        self.win.3 += s.torque_nm * s.torque_nm;
    }

    /// The clock: re-engages when the wait is over. `mode` now, `moving` while a move (the
    /// fallback's re-homing) runs, the `active` instance and whether it is `ready`.
    pub fn tick(
        &mut self,
        now_ns: u64,
        mode: RigMode,
        moving: bool,
        active: u64,
        ready: bool,
    ) -> Option<ReengageAction> {
        match self.state.clone() {
            State::Waiting {
                instance,
                monitor,
                since_ns,
            } => {
                if active != instance || !(mode == RigMode::Pd || mode == RigMode::Damping) {
                    // Another instance took over, or the rig is held safe: the shell's own
                    // recovery, not this one's.
                    self.state = State::Idle;
                    return None;
                }
                if mode == RigMode::Damping {
                    self.state = State::Idle;
                    return None;
                }
                let waited = now_ns.saturating_sub(since_ns) >= self.k.quiet_ns;
                let quiet_long = self.quiet_since_ns.is_some_and(|t| {
                    now_ns.saturating_sub(t) >= self.k.quiet_ns.min(self.k.window_ns * 2)
                });
                if waited && quiet_long && self.quiet && !moving && ready {
                    self.reengaged += 1;
                    self.state = State::Probation {
                        instance,
                        since_ns: now_ns,
                        until_ns: now_ns + self.k.probation_ns,
                    };
                    return Some(ReengageAction::Damping {
                        instance,
                        text: format!(
                            "re-engaged: damping again under instance {instance} after {:.1} s under PD (fallback by {monitor}); on probation for {:.1} s",
                            now_ns.saturating_sub(since_ns) as f64 * 1e-9,
                            self.k.probation_ns as f64 * 1e-9
                        ),
                    });
                }
                None
            }
            State::Probation { until_ns, .. } if now_ns > until_ns => {
                self.state = State::Idle;
                None
            }
            _ => None,
        }
    }

    /// For `rig status`.
    pub fn report(&self, since_start_s: impl Fn(u64) -> f64) -> ReengageReport {
        let (state, instance, since_s, detail) = match &self.state {
            State::Idle => ("idle", None, None, String::new()),
            State::Waiting {
                instance,
                monitor,
                since_ns,
            } => (
                "waiting",
                Some(*instance),
                Some(since_start_s(*since_ns)),
                format!("for quiet under PD after a fallback by {monitor}"),
            ),
            State::Probation {
                instance,
                since_ns,
                until_ns,
            } => (
                "probation",
                Some(*instance),
                Some(since_start_s(*since_ns)),
                format!(
                    "re-engaged; a trip before {:.1} s is final",
                    since_start_s(*until_ns)
                ),
            ),
            State::Final { instance, why } => ("final", Some(*instance), None, why.clone()),
        };
        ReengageReport {
            policy: self.k.policy.name().to_string(),
            state: state.to_string(),
            instance,
            since_s,
            detail,
            reengaged_total: self.reengaged,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn k(policy: ReengagePolicy) -> ReengageConfig {
        ReengageConfig {
            policy,
            quiet_ns: 3 * S,
            probation_ns: 10 * S,
            window_ns: S / 2,
            quiet_rms_nm: 0.15,
            saturated_v: 5.2,
        }
    }

    /// Feeds `seconds` of a vibration of RMS `rms` from `t0` under PD; the first action.
    fn feed(
        r: &mut Reengage,
        t0: u64,
        seconds: f64,
        rms: f64,
        u: f64,
    ) -> Option<(ReengageAction, u64)> {
        for n in 0..(seconds * 200.0) as u64 {
            let t = t0 + n * 5_000_000;
            let s = SensorSample {
                seq: n,
                t_sample_ns: t,
                torque_nm: 0.3 + rms * std::f64::consts::SQRT_2 * (n as f64 * 0.08).sin(),
                ..SensorSample::default()
            };
            r.on_applied(u);
            r.on_sample(&s);
            if let Some(a) = r.tick(t, RigMode::Pd, false, 7, true) {
                return Some((a, t));
            }
        }
        None
    }

    #[test]
    fn a_window_monitors_fallback_is_re_engaged_once_after_quiet() {
        let mut r = Reengage::new(k(ReengagePolicy::Once));
        let text = r.on_fallback("vibration_growth", Fallen::Pd, true, 7, 10 * S);
        assert!(text.contains("once more"), "{text}");
        // Still vibrating for 4 s: not quiet, no re-engagement.
        assert_eq!(feed(&mut r, 10 * S, 4.0, 0.3, 0.5), None);
        // Quiet from 14 s: re-engaged 3 s after the fallback at the earliest, once quiet.
        let (a, t) = feed(&mut r, 14 * S, 5.0, 0.01, 0.2).expect("re-engaged");
        assert!(
            matches!(a, ReengageAction::Damping { instance: 7, .. }),
            "{a:?}"
        );
        assert!((15 * S..=16 * S).contains(&t), "{t}");
        assert!(matches!(r.state(), State::Probation { .. }));
        // A second trip within probation: final.
        let text = r.on_fallback("persistent_vibration", Fallen::Pd, true, 7, t + 5 * S);
        assert!(text.contains("final"), "{text}");
        assert_eq!(feed(&mut r, t + 5 * S, 20.0, 0.01, 0.2), None);
        assert_eq!(r.report(|t| t as f64 * 1e-9).state, "final");
    }

    #[test]
    fn after_probation_a_new_false_alarm_is_re_engaged_again() {
        let mut r = Reengage::new(k(ReengagePolicy::Once));
        r.on_fallback("saturation", Fallen::Pd, true, 7, 0);
        let (_, t) = feed(&mut r, 0, 10.0, 0.01, 0.2).expect("re-engaged");
        assert_eq!(r.tick(t + 11 * S, RigMode::Damping, false, 7, true), None);
        assert_eq!(r.state(), &State::Idle);
        r.on_fallback("vibration_growth", Fallen::Pd, true, 7, t + 20 * S);
        assert!(feed(&mut r, t + 20 * S, 10.0, 0.01, 0.2).is_some());
    }

    #[test]
    fn hard_monitors_rollbacks_and_the_never_policy_are_not_re_engaged() {
        for (monitor, fallen) in [
            ("sensor_stuck", Fallen::Pd),
            ("torque_offset", Fallen::Pd),
            ("innovation", Fallen::Pd),
            ("vibration_growth", Fallen::Rollback),
            ("estimate_not_finite", Fallen::Restart),
        ] {
            let mut r = Reengage::new(k(ReengagePolicy::Once));
            r.on_fallback(monitor, fallen, true, 7, 0);
            assert_eq!(feed(&mut r, 0, 20.0, 0.01, 0.2), None, "{monitor}");
        }
        let mut r = Reengage::new(k(ReengagePolicy::Once));
        r.on_fallback("vibration_growth", Fallen::Pd, false, 7, 0);
        assert_eq!(
            feed(&mut r, 0, 20.0, 0.01, 0.2),
            None,
            "a swapped-in design"
        );
        let mut r = Reengage::new(k(ReengagePolicy::Never));
        r.on_fallback("vibration_growth", Fallen::Pd, true, 7, 0);
        assert_eq!(feed(&mut r, 0, 20.0, 0.01, 0.2), None);
        assert_eq!(r.report(|_| 0.0).policy, "never");
    }

    #[test]
    fn saturation_the_operator_or_another_instance_stop_the_wait() {
        let mut r = Reengage::new(k(ReengagePolicy::Once));
        r.on_fallback("vibration_growth", Fallen::Pd, true, 7, 0);
        // Quiet torque but the output at the limit: not quiet.
        assert_eq!(feed(&mut r, 0, 10.0, 0.01, 5.32), None);
        r.on_operator();
        assert_eq!(feed(&mut r, 10 * S, 10.0, 0.01, 0.2), None);
        let mut r = Reengage::new(k(ReengagePolicy::Once));
        r.on_fallback("vibration_growth", Fallen::Pd, true, 7, 0);
        assert_eq!(r.tick(S, RigMode::Pd, false, 8, true), None);
        assert_eq!(r.state(), &State::Idle);
    }
}
