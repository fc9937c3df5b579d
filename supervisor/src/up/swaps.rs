//! The shell's swaps and monitors: a swap's shadow started, the swap manager's actions
//! performed, the monitors fed, and a trip's fallback (rollback, PD baseline, restart). The
//! swap manager ([`crate::sup::swaps`]) and the monitors ([`crate::sup::assurance`]) decide.

use super::Supervisor;
use crate::sup::assurance::{Plan, Trip};
use crate::sup::host::{Host, Signal};
use crate::sup::operator::{active_ready_for_swap, no_swap_in_progress};
use crate::sup::procs::Proc;
use crate::sup::schedule::ProcessView;
use crate::sup::swaps::SwapAction;
use flexdamp_msg::operator::{ControllerRef, FallbackRecord, Refusal, Reply, SwapReason};
use flexdamp_msg::{EventKind, ProcessKind, SensorSample};
use flexdamp_sim::adaptive::SwapOutcome;

impl<H: Host> Supervisor<H> {
    pub(super) fn active_controller(&self) -> &crate::sup::procs::ControllerChoice {
        self.table
            .estimator(self.schedule.active_instance())
            .map_or(&self.plan.controller, |p| &p.controller)
    }

    /// A swap to controller `c` (validated first), reason `reason`: its shadow started.
    pub(super) fn start_swap(&mut self, c: &ControllerRef, reason: SwapReason) -> Reply {
        let refuse = Reply::Refused;
        if let Err(why) = no_swap_in_progress(self.swaps.in_progress()) {
            return refuse(why);
        }
        let choice = match crate::sup::controllers::swap_controller(
            &self.plan.cfg,
            c,
            self.active_controller(),
            self.plan.dep.swap_model_check,
        ) {
            Ok(v) => v,
            Err(why) => {
                self.event(EventKind::Swap, &format!("swap refused: {why}"));
                return refuse(why);
            }
        };
        let old = self.schedule.active_instance();
        if let Err(why) = active_ready_for_swap(
            old,
            self.table.ready(old),
            self.schedule.pending_instance().is_some(),
        ) {
            return refuse(why);
        }
        let Some((spec, config_path)) = self
            .table
            .estimator(old)
            .map(|p| (p.spec.clone(), p.config_path.clone()))
        else {
            return refuse(Refusal::ActiveNotReady { instance: old });
        };
        let stops = self.swaps.before_start();
        self.perform_swaps(stops);
        let id = self.swaps.next_id();
        let name = choice.name.clone();
        let mut shadow = Proc::new(ProcessKind::Estimator, spec, config_path, choice);
        // Its log file must not overwrite another instance's.
        shadow.spawned = 100 * id as u32;
        self.table.rows.push(shadow);
        let i = self.table.rows.len() - 1;
        if let Err(e) = self.spawn(i) {
            self.table.rows.remove(i);
            return refuse(Refusal::SpawnFailed {
                reason: format!("{e:#}"),
            });
        }
        let new = self.table.rows[i].instance;
        let from = self.active_controller().name.clone();
        let now = self.host.now_ns();
        let id = self
            .swaps
            .start(old, new, from.clone(), name.clone(), reason, now);
        self.event(
            EventKind::Swap,
            &format!(
                "swap {id} started: {from} (instance {old}) → {name} (instance {new}), in shadow"
            ),
        );
        Reply::SwapStarted {
            id,
            instance: new,
            message: format!("swap {id} started: instance {new} ({name}) in shadow"),
        }
    }

    /// Performs what the swap manager decided.
    pub(super) fn perform_swaps(&mut self, actions: Vec<SwapAction>) {
        let now = self.host.now_ns();
        for a in actions {
            match a {
                SwapAction::Stop { instance } => {
                    self.payload.probation_over();
                    if let Some(pid) = self
                        .table
                        .estimator(instance)
                        .filter(|p| p.alive)
                        .map(|p| p.pid)
                    {
                        self.host.demote(pid);
                        let _ = self.host.signal(pid, Signal::Term);
                    }
                }
                SwapAction::ScheduleSwitch {
                    id,
                    instance,
                    at_seq,
                } => {
                    self.with_schedule(|s, _, _, now, out| {
                        s.schedule_instance_switch(instance, at_seq, now, out)
                    });
                    self.event(
                        EventKind::Swap,
                        &format!(
                            "swap {id}: ready; instance {instance} answers from sample {at_seq} on"
                        ),
                    );
                }
                SwapAction::Committed {
                    new_instance,
                    old_instance,
                    reason,
                    text,
                } => {
                    self.with_schedule(|s, _, _, now, out| {
                        s.commit_instance_switch(new_instance, now, out)
                    });
                    self.payload.on_swap(reason, SwapOutcome::Switched, now);
                    self.event(EventKind::Swap, &text);
                    if let Some(p) = self.table.estimator_mut(old_instance) {
                        p.retired = true;
                    }
                    self.monitors.assurance.rearm();
                }
                SwapAction::Abandoned {
                    new_instance,
                    reason,
                    text,
                } => {
                    self.with_schedule(|s, _, _, now, out| s.cancel_instance_switch(now, out));
                    if let Some(p) = self.table.estimator_mut(new_instance) {
                        p.retired = true;
                        let pid = p.alive.then_some(p.pid);
                        if let Some(pid) = pid {
                            let _ = self.host.signal(pid, Signal::Kill);
                        }
                    }
                    self.event(EventKind::Swap, &text);
                    self.payload.on_swap(reason, SwapOutcome::NotReady, now);
                }
            }
        }
    }

    pub(super) fn abort_swap(&mut self, why: &str) {
        let acts: Vec<_> = self.swaps.abort(why).into_iter().collect();
        self.perform_swaps(acts);
    }

    /// The monitors judged the applied loop unsafe: the trip's reaction, planned with the
    /// instance on probation (if it still runs): a bumpless swap back to it, the encoder-only
    /// PD, or the broken instance restarted.
    pub(super) fn fall_back(&mut self, trip: Trip) {
        let now = self.host.now_ns();
        let from_instance = self.schedule.active_instance();
        let from_controller = self.active_controller().name.clone();
        // The deployment's own design has a record; a swap's new one does not yet.
        let proven = self.active_controller() == &self.plan.controller;
        if self.swaps.current().is_some() {
            if self.swaps.rolling_back() {
                return;
            }
            self.abort_swap(&format!("the loop was judged unsafe ({})", trip.monitor));
        }
        let table = &self.table;
        let probation = self
            .swaps
            .rollback_target(|i| table.estimator(i).is_some_and(|p| p.alive));
        let plan = crate::sup::assurance::plan(
            trip.reaction,
            probation.as_ref().map(|(i, c)| (*i, c.as_str())),
        );
        let why = format!("assurance: {}", trip.monitor);
        let (to, to_instance) = match plan {
            Plan::Rollback {
                instance,
                controller,
            } => {
                let controller = controller.to_string();
                if let Some(p) = self.table.estimator_mut(instance) {
                    p.retired = false;
                }
                self.swaps.start_rollback(
                    from_instance,
                    instance,
                    from_controller.clone(),
                    controller.clone(),
                    now,
                );
                (controller, Some(instance))
            }
            Plan::Baseline => {
                self.with_schedule(|s, _, last, now, out| s.fall_to_baseline(&why, now, last, out));
                (
                    flexdamp_model::presets::Controller::Pd.to_string(),
                    Some(from_instance),
                )
            }
            Plan::Restart => {
                // Its loss holds the rig safe; the restarted instance takes the schedule on.
                if let Some(pid) = self
                    .table
                    .estimator(from_instance)
                    .filter(|p| p.alive)
                    .map(|p| p.pid)
                {
                    let _ = self.host.signal(pid, Signal::Kill);
                }
                ("restart".to_string(), None)
            }
        };
        use crate::sup::reengage::Fallen;
        let fallen = match plan {
            Plan::Rollback { .. } => Fallen::Rollback,
            Plan::Baseline => Fallen::Pd,
            Plan::Restart => Fallen::Restart,
        };
        let text = format!(
            "fallback: {from_controller} (instance {from_instance}) → {to}: {} ({}; detected in {:.0} ms)",
            trip.monitor, trip.reason, trip.detect_ms
        );
        self.event(EventKind::Fallback, &text);
        let next =
            self.monitors
                .reengage
                .on_fallback(trip.monitor, fallen, proven, from_instance, now);
        self.event(EventKind::Reengage, &next);
        self.monitors.fallbacks.push(FallbackRecord {
            time_s: now.saturating_sub(self.view.start_ns) as f64 * 1e-9,
            from_controller,
            from_instance,
            to,
            to_instance,
            monitor: trip.monitor.to_string(),
            reason: trip.reason,
            detect_ms: trip.detect_ms,
        });
        self.monitors.assurance.rearm();
        // After a fallback the operator decides: the adaptive rig switches nothing on.
        self.payload.mode_changed();
    }

    /// Feeds the monitors and the swap manager the command stream; performs the swap's step.
    pub(super) fn swap_tick(&mut self) {
        let mut cmds = Vec::new();
        self.host.commands(&mut cmds);
        let mut trip = None;
        for c in &cmds {
            let st = self.schedule.state();
            let (mode, applied) = (st.mode_at(c.t_sample_ns), st.instance_at(c.seq));
            if let Some(t) = self.monitors.assurance.on_command(c, mode, applied) {
                trip = Some(t);
            }
        }
        if let Some(t) = trip {
            self.fall_back(t);
        }
        let newest_seq = self.view.last_sample.map(|s| s.seq);
        let now = self.host.now_ns();
        let acts = self.swaps.tick(&cmds, newest_seq, now);
        self.perform_swaps(acts);
    }

    /// Feeds the monitors every sample and applied voltage since the last tick; re-engages
    /// damping when the policy says so.
    pub(super) fn assurance_tick(&mut self, samples: &[SensorSample]) {
        let mut statuses = Vec::new();
        self.host.statuses(&mut statuses);
        for st in statuses.iter().filter(|st| st.seq != 0) {
            let commanded = st.source() == Ok(flexdamp_msg::Source::Controller);
            self.monitors
                .assurance
                .on_status(st.seq, st.applied_v, commanded);
            self.monitors.reengage.on_applied(st.applied_v);
        }
        for s in samples {
            self.monitors.reengage.on_sample(s);
        }
        let now = self.host.now_ns();
        let active = self.schedule.active_instance();
        let action = self.monitors.reengage.tick(
            now,
            self.schedule.mode_at(now),
            self.schedule.moving(now),
            active,
            self.table.ready(active),
        );
        if let Some(crate::sup::reengage::ReengageAction::Damping { text, .. }) = action {
            match self.with_schedule(|s, t, _, now, out| s.reengage_damping(&text, now, t, out)) {
                Ok(()) => {
                    self.event(EventKind::Reengage, &text);
                    self.monitors.assurance.rearm();
                }
                Err(why) => self.event(
                    EventKind::Reengage,
                    &format!("re-engagement refused: {why}"),
                ),
            }
        }
        let mut trip = None;
        for s in samples {
            let st = self.schedule.state();
            let (mode, instance) = (st.mode_at(s.t_sample_ns), st.instance_at(s.seq));
            let tare = (st.tare_valid != 0).then_some(st.torque_tare_nm);
            if let Some(t) = self.monitors.assurance.on_sample(s, mode, instance, tare) {
                trip = Some(t);
            }
        }
        if let Some(t) = trip {
            self.fall_back(t);
        }
    }
}
