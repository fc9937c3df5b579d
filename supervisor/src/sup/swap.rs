//! Live controller swap: a new estimator-proc instance runs in shadow (its estimator fed the
//! live samples and the applied voltages, its commands published but not applied) until it is
//! ready; then the active instance changes at a sample boundary and the old one is stopped.
//!
//! Readiness, judged on the command stream, sample by sample, against the active instance's
//! command for the same sample: the shadow's command and innovation are finite, its request
//! is within `swap_request_limit_factor` × the voltage limit, and its innovation is at most
//! `swap_innovation_ratio` × the active one's + `swap_innovation_floor` (it has converged as
//! far as the running estimator has) — for `swap_ready_samples` samples in a row.

//!
//! The phases are a pure machine: [`Swap::tick`] takes the newest sample number and the time
//! and says what to do (schedule the switch, commit it, give up); the supervisor's shell does
//! it. A failure of either instance mid-swap is judged by [`Swap::on_failure`].

use flexdamp_msg::operator::{SwapPhase, SwapReason, SwapRecord, SwapStatus};
use flexdamp_msg::{ControlCommand, ControlLaw};
use std::collections::BTreeMap;

/// Samples between the newest sample and the switch: far enough ahead that the state reaches
/// every process before that sample.
pub const SWITCH_LEAD_SAMPLES: u64 = 3;
/// Samples between a swap's switch and the old instance's stop (100 ms at 200 Hz).
pub const RETIRE_AFTER_SAMPLES: u64 = 20;

/// When a swap's shadow instance counts as ready, from the deployment's `swap_*` keys.
#[derive(Debug, Clone, Copy)]
pub struct Criteria {
    /// Good samples in a row that make the shadow ready (`swap_ready_samples`).
    pub ready_samples: u64,
    /// The shadow's innovation may be at most this many times the active instance's …
    pub innovation_ratio: f64,
    /// … plus this much (the norm of the angle (rad) and torque (N·m) residuals).
    pub innovation_floor: f64,
    /// The largest |request| a shadow's command may have (V): `swap_request_limit_factor` × the
    /// voltage limit.
    pub max_request_v: f64,
    /// A swap not ready within this long is abandoned (ns).
    pub timeout_ns: u64,
}

/// A swap in progress.
#[derive(Debug, Clone)]
pub struct Swap {
    /// The swap's id (+1 per swap of the supervisor).
    pub id: u64,
    /// The instance it replaces.
    pub old_instance: u64,
    /// The instance it installs, in shadow until the switch.
    pub new_instance: u64,
    /// The replaced instance's controller.
    pub from_controller: String,
    /// The new instance's controller.
    pub to_controller: String,
    /// When it was requested (supervisor time, ns).
    pub requested_ns: u64,
    /// Consecutive samples that met the criteria.
    pub good: u64,
    /// The first sample the new instance answers, once scheduled.
    pub switch_seq: Option<u64>,
    /// Why the last sample did not count.
    pub last_reason: String,
    /// A fallback to the instance on probation: ready at once (it has run in shadow all
    /// along), and the instance it replaces is stopped, not put on probation.
    pub rollback: bool,
    /// Who asked for it (the operator unless said otherwise).
    pub reason: SwapReason,
    pending: BTreeMap<u64, (Option<ControlCommand>, Option<ControlCommand>)>,
}

/// What the shell does next for a swap in progress.
#[derive(Debug, Clone, PartialEq)]
pub enum SwapStep {
    /// Not ready yet: keep judging.
    Wait,
    /// Ready: the new instance answers from sample `at_seq` on (publish it).
    ScheduleSwitch {
        /// The first sample the new instance answers.
        at_seq: u64,
    },
    /// Sample `at_seq` has passed: the new instance is the active one; the old one is
    /// retired and stopped [`RETIRE_AFTER_SAMPLES`] later.
    Commit {
        /// The first sample the new instance answered.
        at_seq: u64,
    },
    /// Not ready in time: abandoned, nothing changed.
    Abort(String),
}

/// How a process failure bears on the swap in progress.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SwapFailure {
    /// The shadow failed before the switch: the swap is abandoned and the failure is not the
    /// rig's (no restart, no SAFE_HOLD).
    ShadowLost,
    /// The active instance failed: the swap is abandoned and the failure takes its usual
    /// path (SAFE_HOLD, restart).
    ActiveLost,
}

/// An instance a swap replaced, stopped once the loop is `from_seq` samples on. Until then,
/// after a swap (not a fallback), it is on probation: a fallback may return to it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Retiring {
    /// The instance to stop.
    pub instance: u64,
    /// The first sample at which it is stopped.
    pub from_seq: u64,
    /// Its controller, while it is on probation.
    pub on_probation: Option<String>,
}

impl Retiring {
    /// The instance to stop now, given the newest sample.
    pub fn due(&self, newest_seq: Option<u64>) -> bool {
        newest_seq.is_some_and(|s| s >= self.from_seq)
    }

    /// Where a fallback goes: this instance and its controller if it is on probation and
    /// still running (`running`), else nowhere (SAFE_HOLD).
    pub fn fallback_target(&self, running: bool) -> Option<(u64, &str)> {
        self.on_probation
            .as_deref()
            .filter(|_| running)
            .map(|c| (self.instance, c))
    }
}

impl Swap {
    /// A swap requested at `requested_ns` from `old_instance` to `new_instance`, in shadow,
    /// nothing judged yet.
    pub fn new(
        id: u64,
        old_instance: u64,
        new_instance: u64,
        from_controller: String,
        to_controller: String,
        requested_ns: u64,
    ) -> Self {
        Swap {
            id,
            old_instance,
            new_instance,
            from_controller,
            to_controller,
            requested_ns,
            good: 0,
            switch_seq: None,
            last_reason: "no command from the new instance yet".into(),
            rollback: false,
            reason: SwapReason::Operator,
            pending: BTreeMap::new(),
        }
    }

    /// Feeds one command of either instance; judges a sample once both answered it.
    pub fn on_command(&mut self, c: &ControlCommand, k: &Criteria) {
        let slot = self.pending.entry(c.seq).or_insert((None, None));
        if c.instance_id == self.old_instance {
            slot.0 = Some(*c);
        } else if c.instance_id == self.new_instance {
            slot.1 = Some(*c);
        } else {
            return;
        }
        if let (Some(old), Some(new)) = *slot {
            self.pending.remove(&c.seq);
            match judge(&old, &new, k) {
                Ok(()) => self.good += 1,
                Err(why) => {
                    self.good = 0;
                    self.last_reason = format!("sample {}: {why}", c.seq);
                }
            }
        }
        // Samples one side never answered are forgotten after a while.
        while self.pending.len() > 64 {
            self.pending.pop_first();
        }
    }

    /// Whether the shadow is ready: good for `ready_samples` in a row, or a rollback.
    pub fn ready(&self, k: &Criteria) -> bool {
        self.rollback || self.good >= k.ready_samples
    }

    /// A fallback from `from_instance` to the instance on probation: it switches at the next
    /// sample boundary without a shadow phase.
    pub fn rollback(
        id: u64,
        from_instance: u64,
        to_instance: u64,
        from_controller: String,
        to_controller: String,
        now_ns: u64,
    ) -> Self {
        let mut s = Swap::new(
            id,
            from_instance,
            to_instance,
            from_controller,
            to_controller,
            now_ns,
        );
        s.rollback = true;
        s.reason = SwapReason::Fallback;
        s.last_reason = "a fallback: the instance on probation is ready".into();
        s
    }

    /// The next phase, given the newest sample number and the time.
    pub fn tick(&mut self, newest_seq: Option<u64>, now_ns: u64, k: &Criteria) -> SwapStep {
        match (self.switch_seq, newest_seq) {
            (None, Some(seq)) if self.ready(k) => {
                let at = seq + SWITCH_LEAD_SAMPLES;
                self.switch_seq = Some(at);
                SwapStep::ScheduleSwitch { at_seq: at }
            }
            (Some(at), Some(seq)) if seq >= at => SwapStep::Commit { at_seq: at },
            (None, _) if now_ns.saturating_sub(self.requested_ns) > k.timeout_ns => {
                SwapStep::Abort(format!(
                    "not ready within {:.1} s ({} good samples in a row; last: {})",
                    k.timeout_ns as f64 * 1e-9,
                    self.good,
                    self.last_reason
                ))
            }
            _ => SwapStep::Wait,
        }
    }

    /// How the failure of estimator instance `instance` bears on this swap, `active` being
    /// the active instance.
    pub fn on_failure(&self, instance: u64, active: u64) -> Option<SwapFailure> {
        if instance == self.new_instance && instance != active {
            Some(SwapFailure::ShadowLost)
        } else if instance == self.old_instance {
            Some(SwapFailure::ActiveLost)
        } else {
            None
        }
    }

    /// The swap as `rig status` shows it, at supervisor time `now_ns`.
    pub fn status(&self, now_ns: u64) -> SwapStatus {
        SwapStatus {
            id: self.id,
            from_instance: self.old_instance,
            to_instance: self.new_instance,
            to_controller: self.to_controller.clone(),
            phase: if self.switch_seq.is_some() {
                SwapPhase::Switching
            } else {
                SwapPhase::Shadow
            },
            good_samples: self.good,
            last_reason: self.last_reason.clone(),
            elapsed_ms: now_ns.saturating_sub(self.requested_ns) as f64 / 1e6,
        }
    }

    /// Its record once it ended: `outcome` in words, and when it switched (None: it did not).
    pub fn record(&self, outcome: String, switched_ns: Option<u64>) -> SwapRecord {
        SwapRecord {
            id: self.id,
            from_instance: self.old_instance,
            to_instance: self.new_instance,
            from_controller: self.from_controller.clone(),
            to_controller: self.to_controller.clone(),
            switched: switched_ns.is_some(),
            outcome,
            request_to_switch_ms: switched_ns
                .map(|t| t.saturating_sub(self.requested_ns) as f64 / 1e6),
            switch_seq: self.switch_seq,
            reason: self.reason,
        }
    }
}

fn judge(old: &ControlCommand, new: &ControlCommand, k: &Criteria) -> Result<(), String> {
    if !(new.u_request_v.is_finite() && new.innovation.is_finite()) {
        return Err("the new instance's command or innovation is not finite".into());
    }
    if new.law != old.law {
        return Err(format!(
            "the new instance runs {} where the active one runs {}",
            ControlLaw::from_wire(new.law).name(),
            ControlLaw::from_wire(old.law).name()
        ));
    }
    if (new.setpoint_rad - old.setpoint_rad).abs() > 1e-9 {
        return Err(format!(
            "the new instance regulates to {:.4} rad where the active one regulates to {:.4}",
            new.setpoint_rad, old.setpoint_rad
        ));
    }
    if new.u_request_v.abs() > k.max_request_v {
        return Err(format!(
            "the new instance asks {:.2} V (limit {:.2} V)",
            new.u_request_v, k.max_request_v
        ));
    }
    let bound = k.innovation_ratio * old.innovation.abs() + k.innovation_floor;
    if new.innovation > bound {
        return Err(format!(
            "innovation {:.4} above {:.4} (the active instance's: {:.4})",
            new.innovation, bound, old.innovation
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(instance_id: u64, seq: u64, u: f64, innovation: f64) -> ControlCommand {
        ControlCommand {
            instance_id,
            seq,
            u_request_v: u,
            innovation,
            ..Default::default()
        }
    }

    const K: Criteria = Criteria {
        ready_samples: 3,
        innovation_ratio: 2.0,
        innovation_floor: 0.01,
        max_request_v: 10.0,
        timeout_ns: 1,
    };

    #[test]
    fn ready_after_consecutive_good_samples_only() {
        let mut s = Swap::new(1, 1, 2, "a".into(), "b".into(), 0);
        for seq in 0..2 {
            s.on_command(&cmd(1, seq, 1.0, 0.1), &K);
            s.on_command(&cmd(2, seq, 1.0, 0.1), &K);
        }
        assert!(!s.ready(&K));
        // One bad sample (innovation far above the active one's) resets the count.
        s.on_command(&cmd(2, 2, 1.0, 5.0), &K);
        s.on_command(&cmd(1, 2, 1.0, 0.1), &K);
        assert_eq!(s.good, 0);
        assert!(s.last_reason.contains("innovation"), "{}", s.last_reason);
        for seq in 3..6 {
            s.on_command(&cmd(2, seq, 1.0, 0.1), &K);
            s.on_command(&cmd(1, seq, 1.0, 0.1), &K);
        }
        assert!(s.ready(&K));
    }

    #[test]
    fn phases_shadow_then_switch_a_few_samples_ahead_then_commit() {
        let k = Criteria {
            timeout_ns: 1_000,
            ..K
        };
        let mut s = Swap::new(1, 1, 2, "a".into(), "b".into(), 100);
        assert_eq!(s.tick(Some(10), 200, &k), SwapStep::Wait);
        assert_eq!(s.status(200).phase, SwapPhase::Shadow);
        for seq in 0..3 {
            s.on_command(&cmd(1, seq, 1.0, 0.1), &k);
            s.on_command(&cmd(2, seq, 1.0, 0.1), &k);
        }
        // Ready, but no sample seen yet: nothing to schedule against.
        assert_eq!(s.tick(None, 300, &k), SwapStep::Wait);
        assert_eq!(
            s.tick(Some(10), 300, &k),
            SwapStep::ScheduleSwitch {
                at_seq: 10 + SWITCH_LEAD_SAMPLES
            }
        );
        assert_eq!(s.status(300).phase, SwapPhase::Switching);
        assert_eq!(s.tick(Some(12), 400, &k), SwapStep::Wait);
        // Once scheduled, the timeout no longer applies: the switch is committed.
        assert_eq!(s.tick(Some(12), 10_000, &k), SwapStep::Wait);
        assert_eq!(
            s.tick(Some(13), 10_000, &k),
            SwapStep::Commit { at_seq: 13 }
        );
        let r = s.record("switched".into(), Some(1_100));
        assert!(r.switched);
        assert_eq!(r.switch_seq, Some(13));
        assert!((r.request_to_switch_ms.unwrap() - 0.001).abs() < 1e-12);
    }

    #[test]
    fn a_swap_not_ready_in_time_is_abandoned_with_the_last_reason() {
        let mut s = Swap::new(1, 1, 2, "a".into(), "b".into(), 100);
        s.on_command(&cmd(1, 0, 1.0, 0.1), &K);
        s.on_command(&cmd(2, 0, 99.0, 0.1), &K);
        match s.tick(Some(5), 100 + K.timeout_ns + 1, &K) {
            SwapStep::Abort(why) => {
                assert!(why.contains("0 good samples"), "{why}");
                assert!(why.contains("asks 99.00 V"), "{why}");
            }
            other => panic!("{other:?}"),
        }
        let r = s.record("abandoned".into(), None);
        assert!(!r.switched && r.request_to_switch_ms.is_none());
    }

    #[test]
    fn failures_mid_swap_abandon_it_and_a_retired_instance_stops_on_its_sample() {
        let s = Swap::new(1, 1, 2, "a".into(), "b".into(), 0);
        assert_eq!(s.on_failure(2, 1), Some(SwapFailure::ShadowLost));
        assert_eq!(s.on_failure(1, 1), Some(SwapFailure::ActiveLost));
        assert_eq!(s.on_failure(3, 1), None);
        // After the switch the new instance is the active one: its failure is the rig's.
        assert_eq!(s.on_failure(2, 2), None);
        let r = Retiring {
            instance: 1,
            from_seq: 33,
            on_probation: None,
        };
        assert!(!r.due(None) && !r.due(Some(32)) && r.due(Some(33)));
    }

    #[test]
    fn a_fallback_returns_to_the_instance_on_probation_or_nowhere() {
        let probation = Retiring {
            instance: 7,
            from_seq: 2000,
            on_probation: Some("h2-tuned".into()),
        };
        assert_eq!(probation.fallback_target(true), Some((7, "h2-tuned")));
        // It died meanwhile: nothing to return to (SAFE_HOLD).
        assert_eq!(probation.fallback_target(false), None);
        // The bad instance a fallback replaced is only being stopped.
        let stopping = Retiring {
            on_probation: None,
            ..probation
        };
        assert_eq!(stopping.fallback_target(true), None);
    }

    #[test]
    fn non_finite_or_excessive_commands_never_count() {
        let mut s = Swap::new(1, 1, 2, "a".into(), "b".into(), 0);
        for (seq, u, i) in [(0, f64::NAN, 0.1), (1, 50.0, 0.1), (2, 1.0, f64::INFINITY)] {
            s.on_command(&cmd(1, seq, 1.0, 0.1), &K);
            s.on_command(&cmd(2, seq, u, i), &K);
            assert_eq!(s.good, 0, "sample {seq} counted");
        }
        // Other instances' commands are ignored.
        s.on_command(&cmd(9, 3, 1.0, 0.0), &K);
        assert_eq!(s.good, 0);
    }
}
