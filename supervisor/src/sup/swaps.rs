//! The swap manager: every swap of the run from request to record — its id, its phases
//! ([`Swap`]), the replaced instance's probation and retirement ([`Retiring`]), the rollback to
//! the instance on probation, and the records `rig status` shows. Pure: it takes the newest
//! sample, the time and the commands, and says what the shell must do ([`SwapAction`]); the
//! shell spawns, publishes and stops.

use crate::sup::swap::{Criteria, Retiring, Swap, SwapFailure, SwapStep, RETIRE_AFTER_SAMPLES};
use flexdamp_msg::operator::{SwapReason, SwapRecord};
use flexdamp_msg::ControlCommand;

/// What the shell does for the swaps, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum SwapAction {
    /// The instance's probation is over (or it was a rollback's bad instance): demote and
    /// stop it.
    Stop {
        /// The instance to stop.
        instance: u64,
    },
    /// The new instance answers from sample `at_seq` on: tell the schedule.
    ScheduleSwitch {
        /// The swap's id.
        id: u64,
        /// The new instance.
        instance: u64,
        /// The first sample it answers.
        at_seq: u64,
    },
    /// The switch happened: the schedule commits it; the old instance is retired (its exit
    /// is not a failure), the monitors are re-armed.
    Committed {
        /// The new instance.
        new_instance: u64,
        /// The instance it replaced.
        old_instance: u64,
        /// Who asked for the swap.
        reason: SwapReason,
        /// The event's text.
        text: String,
    },
    /// Abandoned, nothing changed: the schedule cancels the switch; the new instance is
    /// retired and killed.
    Abandoned {
        /// The new instance, to be killed.
        new_instance: u64,
        /// Who asked for the swap.
        reason: SwapReason,
        /// The event's text.
        text: String,
    },
}

/// The swaps of one run.
#[derive(Debug, Clone)]
pub struct SwapManager {
    swap: Option<Swap>,
    retiring: Option<Retiring>,
    records: Vec<SwapRecord>,
    next_id: u64,
    /// How long a replaced instance stays on probation (samples).
    probation_samples: u64,
    criteria: Criteria,
    /// The loop's sample period (ns): the sample grid is global, sample n was taken at n × T.
    period_ns: u64,
}

impl SwapManager {
    /// A manager with no swap yet: `criteria` judge a shadow, a replaced instance stays on
    /// probation `probation_samples`, on a loop of period `period_ns` (ns).
    pub fn new(criteria: Criteria, probation_samples: u64, period_ns: u64) -> Self {
        SwapManager {
            swap: None,
            retiring: None,
            records: Vec::new(),
            next_id: 1,
            probation_samples,
            criteria,
            period_ns,
        }
    }

    /// The swap in progress.
    pub fn current(&self) -> Option<&Swap> {
        self.swap.as_ref()
    }

    /// The instance on probation or retiring.
    pub fn retiring(&self) -> Option<&Retiring> {
        self.retiring.as_ref()
    }

    /// Every swap that ended, oldest first.
    pub fn records(&self) -> &[SwapRecord] {
        &self.records
    }

    /// The id the next swap gets (its shadow's log file is numbered by it).
    pub fn next_id(&self) -> u64 {
        self.next_id
    }

    /// Whether a new swap may start: (id, new instance) of the one in progress.
    pub fn in_progress(&self) -> Option<(u64, u64)> {
        self.swap.as_ref().map(|sw| (sw.id, sw.new_instance))
    }

    /// A new swap is about to start: one instance on probation at a time, so the one on
    /// probation is stopped now.
    pub fn before_start(&mut self) -> Vec<SwapAction> {
        self.retiring
            .take()
            .map(|r| SwapAction::Stop {
                instance: r.instance,
            })
            .into_iter()
            .collect()
    }

    /// The shadow `new` runs: the swap from `old` starts. Returns its id.
    #[allow(clippy::too_many_arguments)]
    pub fn start(
        &mut self,
        old: u64,
        new: u64,
        from: String,
        to: String,
        reason: SwapReason,
        now_ns: u64,
    ) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        let mut sw = Swap::new(id, old, new, from, to, now_ns);
        sw.reason = reason;
        self.swap = Some(sw);
        id
    }

    /// Where a fallback can go: the instance on probation and its controller, if it still
    /// runs (`running`).
    pub fn rollback_target(&self, running: impl Fn(u64) -> bool) -> Option<(u64, String)> {
        self.retiring.as_ref().and_then(|r| {
            r.fallback_target(running(r.instance))
                .map(|(i, c)| (i, c.to_string()))
        })
    }

    /// Whether a rollback is already under way.
    pub fn rolling_back(&self) -> bool {
        self.swap.as_ref().is_some_and(|sw| sw.rollback)
    }

    /// A fallback from `from_instance` to the instance on probation: it switches at the next
    /// sample boundary, without a shadow phase. The instance leaves probation (it is the
    /// target now, not retiring).
    pub fn start_rollback(
        &mut self,
        from_instance: u64,
        to_instance: u64,
        from: String,
        to: String,
        now_ns: u64,
    ) {
        self.retiring = None;
        let id = self.next_id;
        self.next_id += 1;
        self.swap = Some(Swap::rollback(
            id,
            from_instance,
            to_instance,
            from,
            to,
            now_ns,
        ));
    }

    /// How a failure of estimator instance `instance` bears on the swap in progress.
    pub fn on_failure(&self, instance: u64, active: u64) -> Option<SwapFailure> {
        self.swap
            .as_ref()
            .and_then(|sw| sw.on_failure(instance, active))
    }

    /// Abandons the swap in progress, if any: recorded, nothing changed.
    pub fn abort(&mut self, why: &str) -> Option<SwapAction> {
        let sw = self.swap.take()?;
        self.records
            .push(sw.record(format!("abandoned: {why}"), None));
        Some(SwapAction::Abandoned {
            new_instance: sw.new_instance,
            reason: sw.reason,
            text: format!("swap {} abandoned, nothing changed: {why}", sw.id),
        })
    }

    /// The commands since the last tick, the newest sample and the time: the readiness
    /// judged, the probation's end, the next phase.
    pub fn tick(
        &mut self,
        cmds: &[ControlCommand],
        newest_seq: Option<u64>,
        now_ns: u64,
    ) -> Vec<SwapAction> {
        let mut out = Vec::new();
        if let Some(r) = self.retiring.as_ref().filter(|r| r.due(newest_seq)) {
            out.push(SwapAction::Stop {
                instance: r.instance,
            });
            self.retiring = None;
        }
        let crit = self.criteria;
        let Some(sw) = self.swap.as_mut() else {
            return out;
        };
        for c in cmds {
            sw.on_command(c, &crit);
        }
        match sw.tick(newest_seq, now_ns, &crit) {
            SwapStep::Wait => {}
            SwapStep::ScheduleSwitch { at_seq } => out.push(SwapAction::ScheduleSwitch {
                id: sw.id,
                instance: sw.new_instance,
                at_seq,
            }),
            SwapStep::Commit { at_seq } => {
                let sw = self.swap.take().expect("a swap in progress");
                out.push(self.commit(sw, at_seq));
            }
            SwapStep::Abort(why) => out.extend(self.abort(&why)),
        }
        out
    }

    fn commit(&mut self, sw: Swap, at_seq: u64) -> SwapAction {
        self.records
            .push(sw.record("switched".into(), Some(at_seq * self.period_ns)));
        // A fallback's bad instance is stopped; a swap's replaced one stays in shadow on
        // probation, so that a fallback to it is immediate. Either way not at once: the old
        // instance's exit (unmapping its locked memory) takes a core for milliseconds, and at
        // the same real-time priority as the new instance it would delay the new instance's
        // first commands. It is stopped at least RETIRE_AFTER_SAMPLES later, demoted first.
        let keep = if sw.rollback {
            RETIRE_AFTER_SAMPLES
        } else {
            self.probation_samples.max(RETIRE_AFTER_SAMPLES)
        };
        self.retiring = Some(Retiring {
            instance: sw.old_instance,
            from_seq: at_seq + keep,
            on_probation: (!sw.rollback).then(|| sw.from_controller.clone()),
        });
        SwapAction::Committed {
            new_instance: sw.new_instance,
            old_instance: sw.old_instance,
            reason: sw.reason,
            text: format!(
                "swap {}: switched to instance {} ({}) at sample {at_seq}; instance {} {}",
                sw.id,
                sw.new_instance,
                sw.to_controller,
                sw.old_instance,
                if sw.rollback {
                    "stops".to_string()
                } else {
                    format!("stays in shadow on probation for {keep} samples")
                }
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn manager() -> SwapManager {
        SwapManager::new(
            Criteria {
                ready_samples: 3,
                innovation_ratio: 2.0,
                innovation_floor: 0.5,
                max_request_v: 10.0,
                timeout_ns: 5 * S,
            },
            2000,
            5_000_000,
        )
    }

    fn cmd(instance: u64, seq: u64) -> ControlCommand {
        ControlCommand {
            instance_id: instance,
            seq,
            u_request_v: 0.1,
            innovation: 0.1,
            ..ControlCommand::default()
        }
    }

    /// Runs a swap from 1 to 2 to its commit; returns the actions of the commit's tick.
    fn switch(m: &mut SwapManager) -> Vec<SwapAction> {
        m.start(1, 2, "a".into(), "b".into(), SwapReason::Operator, 0);
        let mut seq = 10;
        loop {
            let cmds = [cmd(1, seq), cmd(2, seq)];
            let acts = m.tick(&cmds, Some(seq), seq * 5_000_000);
            if acts
                .iter()
                .any(|a| matches!(a, SwapAction::Committed { .. }))
            {
                return acts;
            }
            seq += 1;
            assert!(seq < 100, "never switched");
        }
    }

    #[test]
    fn a_swap_schedules_commits_and_puts_the_old_instance_on_probation() {
        let mut m = manager();
        let acts = switch(&mut m);
        assert!(matches!(
            &acts[0],
            SwapAction::Committed {
                new_instance: 2,
                old_instance: 1,
                ..
            }
        ));
        assert!(m.current().is_none());
        let r = m.retiring().expect("on probation");
        assert_eq!(r.instance, 1);
        assert_eq!(r.on_probation.as_deref(), Some("a"));
        assert_eq!(m.records().len(), 1);
        assert!(m.records()[0].switched);
        assert_eq!(m.rollback_target(|_| true), Some((1, "a".to_string())));
        assert_eq!(m.rollback_target(|_| false), None);
        // Its probation ends 2000 samples after the switch.
        let at = r.from_seq;
        assert!(m.tick(&[], Some(at - 1), 0).is_empty());
        assert_eq!(
            m.tick(&[], Some(at), 0),
            vec![SwapAction::Stop { instance: 1 }]
        );
        assert!(m.retiring().is_none());
    }

    #[test]
    fn a_rollback_switches_at_once_and_its_bad_instance_is_stopped_soon() {
        let mut m = manager();
        switch(&mut m);
        let (to, c) = m.rollback_target(|_| true).unwrap();
        m.start_rollback(2, to, "b".into(), c, 0);
        assert!(m.rolling_back());
        assert!(m.retiring().is_none(), "the target left probation");
        let acts = m.tick(&[], Some(500), 0);
        assert!(matches!(
            acts[0],
            SwapAction::ScheduleSwitch { instance: 1, .. }
        ));
        let acts = m.tick(&[], Some(503), 0);
        assert!(matches!(
            &acts[0],
            SwapAction::Committed {
                reason: SwapReason::Fallback,
                old_instance: 2,
                ..
            }
        ));
        let r = m.retiring().unwrap();
        assert_eq!(r.on_probation, None, "a bad instance is not on probation");
        assert_eq!(r.from_seq, 503 + RETIRE_AFTER_SAMPLES);
        assert_eq!(m.records().len(), 2);
        assert_eq!(m.next_id(), 3);
    }

    #[test]
    fn a_swap_not_ready_in_time_is_abandoned_and_recorded() {
        let mut m = manager();
        let id = m.start(1, 2, "a".into(), "b".into(), SwapReason::Payload, 0);
        assert_eq!(m.in_progress(), Some((id, 2)));
        assert!(m.tick(&[], Some(1), S).is_empty());
        let acts = m.tick(&[], Some(2), 6 * S);
        match &acts[0] {
            SwapAction::Abandoned {
                new_instance,
                reason,
                text,
            } => {
                assert_eq!(*new_instance, 2);
                assert_eq!(*reason, SwapReason::Payload);
                assert!(text.contains("not ready within 5.0 s"), "{text}");
            }
            other => panic!("{other:?}"),
        }
        assert!(m.in_progress().is_none());
        assert!(!m.records()[0].switched);
    }

    #[test]
    fn a_new_swap_ends_the_probation_and_failures_are_judged_against_the_swap() {
        let mut m = manager();
        switch(&mut m);
        assert_eq!(m.before_start(), vec![SwapAction::Stop { instance: 1 }]);
        assert!(m.before_start().is_empty());
        m.start(2, 3, "b".into(), "c".into(), SwapReason::Operator, 0);
        assert_eq!(m.on_failure(3, 2), Some(SwapFailure::ShadowLost));
        assert_eq!(m.on_failure(2, 2), Some(SwapFailure::ActiveLost));
        assert_eq!(m.on_failure(9, 2), None);
        assert!(m.abort("x").is_some());
        assert!(m.abort("x").is_none());
    }
}
