//! The schedule: the one truth about what the rig does — its mode, the move it follows, the
//! scheduled PD → DAMPING switch at a move's end, which estimator instance answers, the torque
//! tare — and how it reacts to the loss of the active estimator (SAFE_HOLD, then the whole
//! schedule resumes when a restarted instance is ready), to a rig restart (SAFE_HOLD, then a
//! re-homing move), and to the operator.
//!
//! Pure: it owns a [`SupervisorState`] and changes it only when asked, with the time and the
//! facts about the processes handed in ([`ProcessView`]); it returns [`Action`]s (publish the
//! state, report an event) that the supervisor's shell performs. No clock, no IPC, no process.

use flexdamp_control::CubicMove;
use flexdamp_msg::operator::Refusal;
use flexdamp_msg::{EventKind, RigMode, SensorSample, SupervisorState};

/// Duration of the move that brings the joint back after a rig restart (s).
pub const REHOME_S: f64 = 1.0;
/// Delay before a re-homing move starts (s).
const REHOME_DELAY_S: f64 = 0.05;
/// Delay before an operator's move starts (s): the state reaches every process first.
const OPERATOR_MOVE_DELAY_S: f64 = 0.02;
/// The slowest move the operator may ask for (s): beyond it, a typo (ms for s) is likelier
/// than a wish.
const LONGEST_MOVE_S: f64 = 30.0;

/// What the shell does for the schedule.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Send this state (a new revision) to every process.
    Publish(SupervisorState),
    /// Report (log and record) an event.
    Event(EventKind, String),
}

/// What the schedule needs to know about the processes, from the process table.
pub trait ProcessView {
    /// Whether estimator instance `instance` runs, beats, has run `ready_samples` samples
    /// with a finite innovation and has seen the supervisor's state.
    fn ready(&self, instance: u64) -> bool;
    /// Whether instance `instance` has a damping design (`None`: no such instance).
    fn has_design(&self, instance: u64) -> Option<bool>;
    /// The torque tare instance `instance` measured, once complete.
    fn tare(&self, instance: u64) -> Option<f64>;
    /// Whether rig-sim runs and has beaten after `t_ns`.
    fn rig_beat_after(&self, t_ns: u64) -> bool;
    /// Whether actuator-proc has beaten at least once.
    fn actuator_up(&self) -> bool;
}

/// The paper's experiment, started once the loop runs: a rest (tare), then the move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExperimentPlan {
    /// The move's end angle from the rest angle (rad).
    pub move_angle_rad: f64,
    /// The move's duration before shaping (s).
    pub move_duration_s: f64,
    /// The rest before the move, during which the wrist torque is tared (s).
    pub hold_before_s: f64,
    /// PD → DAMPING at the move's end (the paper's); the adaptive rig holds PD and switches
    /// once the ringing has been identified (`flexdamp_sim::adaptive`).
    pub damping_at_end: bool,
    /// How PD holds every move's end (the adaptive rig: with torque feedback).
    pub hold: flexdamp_msg::HoldLaw,
    /// The move's shaper (the adaptive rig's plan for it; none: the paper's move).
    pub shaper: MoveShaper,
}

/// A move of the joint: to `to_rad` in `duration_s`, starting `delay_s` from now.
#[derive(Debug, Clone, Copy, PartialEq)]
struct MoveRequest {
    to_rad: f64,
    duration_s: f64,
    delay_s: f64,
    shaper: MoveShaper,
    damping_at_end: bool,
}

pub use flexdamp_sim::adaptive::{MoveShaper, UNSHAPED};

/// The schedule to resume when a restarted estimator is ready: the mode, and the switch the
/// interrupted move had planned.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Resume {
    mode: RigMode,
    next_mode: RigMode,
    switch_ns: u64,
}

/// The schedule of modes, moves and instances: the one truth the supervisor publishes
/// (`SupervisorState`), every transition at a sample boundary.
#[derive(Debug, Clone)]
pub struct Schedule {
    state: SupervisorState,
    /// Whether the deployment's controller has a damping design (for an instance the table
    /// no longer knows).
    default_has_design: bool,
    plan: ExperimentPlan,
    resume: Option<Resume>,
    /// An estimator instance started to take over, not yet ready.
    pending_instance: Option<u64>,
    /// The rig restarted at this instant: once it answers again, the joint is brought back
    /// to its setpoint from wherever the rig now says it is.
    rehome_after_ns: Option<u64>,
    experiment_started: bool,
    /// When the experiment's move starts (the run ends its duration later).
    experiment_t0_ns: Option<u64>,
    transitions: Vec<String>,
}

impl Schedule {
    /// OFF, instance `first_instance` active, nothing scheduled.
    pub fn new(
        supervisor_pid: u64,
        first_instance: u64,
        default_has_design: bool,
        plan: ExperimentPlan,
    ) -> Self {
        Schedule {
            state: SupervisorState {
                supervisor_pid,
                mode: RigMode::Off as u32,
                next_mode: RigMode::Off as u32,
                active_instance: first_instance,
                ..SupervisorState::default()
            },
            default_has_design,
            plan,
            resume: None,
            pending_instance: None,
            rehome_after_ns: None,
            experiment_started: false,
            experiment_t0_ns: None,
            transitions: Vec::new(),
        }
    }

    /// The state as published.
    pub fn state(&self) -> &SupervisorState {
        &self.state
    }

    /// How long the loop runs on without this supervisor, and when its damping counts as
    /// unhealthy then: carried by every state it publishes.
    pub fn set_orphan_policy(&mut self, hold_ns: u64, innovation_limit: f64) {
        self.state.orphan_hold_ns = hold_ns;
        self.state.orphan_innovation_limit = innovation_limit;
    }

    /// Takes over the state a predecessor left (adoption): the loop runs on it, so it is
    /// published again unchanged but for the supervisor, the orphan policy and a new
    /// revision; the experiment, if it ran, is not started again.
    pub fn adopt(
        &mut self,
        state: SupervisorState,
        experiment_t0_ns: Option<u64>,
        now_ns: u64,
        out: &mut Vec<Action>,
    ) {
        self.state = SupervisorState {
            supervisor_pid: self.state.supervisor_pid,
            orphan_hold_ns: self.state.orphan_hold_ns,
            orphan_innovation_limit: self.state.orphan_innovation_limit,
            ..state
        };
        self.experiment_started = true;
        self.experiment_t0_ns = experiment_t0_ns.or(Some(now_ns));
        self.publish(now_ns, out);
    }

    /// The mode for a sample taken at `now_ns`.
    pub fn mode_at(&self, now_ns: u64) -> RigMode {
        self.state.mode_at(now_ns)
    }

    /// The instance whose commands are applied now.
    pub fn active_instance(&self) -> u64 {
        self.state.active_instance
    }

    /// An estimator instance started to take over, not ready yet.
    pub fn pending_instance(&self) -> Option<u64> {
        self.pending_instance
    }

    /// Whether the experiment's rest and move have been scheduled.
    pub fn experiment_started(&self) -> bool {
        self.experiment_started
    }

    /// When the experiment started (ns), once it has.
    pub fn experiment_t0_ns(&self) -> Option<u64> {
        self.experiment_t0_ns
    }

    /// Every mode transition so far, in words.
    pub fn transitions(&self) -> &[String] {
        &self.transitions
    }

    /// The state again, with a new revision: publish it.
    pub fn publish(&mut self, now_ns: u64, out: &mut Vec<Action>) {
        self.state.revision += 1;
        self.state.t_published_ns = now_ns;
        out.push(Action::Publish(self.state));
    }

    /// The state unchanged (same revision), to be sent again: a process that started since
    /// the last change gets it, and every process hears that the supervisor is alive.
    pub fn republish(&mut self, now_ns: u64) -> SupervisorState {
        self.state.t_published_ns = now_ns;
        self.state
    }

    fn transition(&mut self, text: String, out: &mut Vec<Action>) {
        self.transitions.push(text.clone());
        out.push(Action::Event(EventKind::Mode, text));
    }

    fn active_has_design(&self, view: &impl ProcessView) -> bool {
        view.has_design(self.state.active_instance)
            .unwrap_or(self.default_has_design)
    }

    /// The mode from now on, no switch planned.
    pub fn set_mode(&mut self, mode: RigMode, why: &str, now_ns: u64, out: &mut Vec<Action>) {
        let from = self.state.mode_at(now_ns);
        self.state.mode = mode as u32;
        self.state.next_mode = mode as u32;
        self.state.mode_switch_ns = 0;
        self.publish(now_ns, out);
        if from != mode {
            self.transition(
                format!("mode {} → {} ({why})", from.name(), mode.name()),
                out,
            );
        }
    }

    /// The active estimator instance failed. If it was applying commands the rig goes to
    /// SAFE_HOLD, and the whole schedule (a move's PD → DAMPING switch included) resumes when
    /// a restarted instance is ready.
    pub fn on_active_estimator_lost(&mut self, now_ns: u64, out: &mut Vec<Action>) {
        if !self.state.mode_at(now_ns).applies_commands() {
            return;
        }
        self.resume = Some(Resume {
            mode: RigMode::from_wire(self.state.mode),
            next_mode: RigMode::from_wire(self.state.next_mode),
            switch_ns: self.state.mode_switch_ns,
        });
        self.set_mode(
            RigMode::SafeHold,
            "the active estimator is lost",
            now_ns,
            out,
        );
    }

    /// The rig itself went away: whatever comes back is not where the controllers think it
    /// is. SAFE_HOLD until it answers again, then a re-homing move (unless the operator has
    /// decided otherwise meanwhile).
    pub fn on_rig_lost(&mut self, now_ns: u64, out: &mut Vec<Action>) {
        self.resume = None;
        if self.state.mode_at(now_ns) != RigMode::Off {
            self.set_mode(RigMode::SafeHold, "the rig restarted", now_ns, out);
            self.rehome_after_ns = Some(now_ns);
        }
    }

    /// A new estimator instance was started to take over from a lost one.
    pub fn on_estimator_restarted(&mut self, instance: u64) {
        self.pending_instance = Some(instance);
    }

    /// Once per supervisor tick, in this order: a pending instance takes over when ready,
    /// a scheduled switch that is due is committed, the first tare is handed on, the
    /// experiment starts, the rig is re-homed.
    pub fn tick(
        &mut self,
        now_ns: u64,
        last_sample: Option<&SensorSample>,
        view: &impl ProcessView,
        out: &mut Vec<Action>,
    ) {
        self.take_over(now_ns, view, out);
        self.commit_scheduled_switch(now_ns, out);
        self.hand_on_tare(now_ns, view, out);
        self.maybe_start_experiment(now_ns, last_sample, view, out);
        self.maybe_rehome(now_ns, last_sample, view, out);
    }

    fn take_over(&mut self, now_ns: u64, view: &impl ProcessView, out: &mut Vec<Action>) {
        let Some(id) = self.pending_instance else {
            return;
        };
        if !view.ready(id) {
            return;
        }
        self.pending_instance = None;
        self.state.active_instance = id;
        self.state.next_instance = 0;
        self.state.instance_switch_seq = 0;
        let text = format!("instance {id} is active");
        match self.resume.take() {
            Some(r) => {
                let pending_switch = r.switch_ns != 0 && now_ns < r.switch_ns;
                let resumed = if r.switch_ns != 0 && !pending_switch {
                    r.next_mode
                } else {
                    r.mode
                };
                self.set_mode(
                    resumed,
                    &format!("estimator recovered: {text}"),
                    now_ns,
                    out,
                );
                if pending_switch {
                    self.state.next_mode = r.next_mode as u32;
                    self.state.mode_switch_ns = r.switch_ns;
                    self.publish(now_ns, out);
                }
            }
            None => {
                self.publish(now_ns, out);
                out.push(Action::Event(EventKind::Mode, text));
            }
        }
    }

    fn commit_scheduled_switch(&mut self, now_ns: u64, out: &mut Vec<Action>) {
        if self.state.mode_switch_ns != 0 && now_ns >= self.state.mode_switch_ns {
            let from = RigMode::from_wire(self.state.mode);
            let to = RigMode::from_wire(self.state.next_mode);
            self.state.mode = self.state.next_mode;
            self.state.mode_switch_ns = 0;
            self.publish(now_ns, out);
            self.transition(
                format!("mode {} → {} (the move ended)", from.name(), to.name()),
                out,
            );
        }
    }

    /// The first estimator's tare, measured at rest, handed to its successors (a restarted
    /// estimator finds the beam moving and cannot tare).
    fn hand_on_tare(&mut self, now_ns: u64, view: &impl ProcessView, out: &mut Vec<Action>) {
        if self.state.tare_valid != 0 {
            return;
        }
        if let Some(t) = view
            .tare(self.state.active_instance)
            .filter(|t| t.is_finite())
        {
            self.state.torque_tare_nm = t;
            self.state.tare_valid = 1;
            self.publish(now_ns, out);
        }
    }

    /// A move from the current setpoint to `to_rad` in `duration_s`, starting `delay_s` from
    /// now, PD during it; the damping controller takes over at its end if there is one.
    fn start_move(
        &mut self,
        m: MoveRequest,
        why: &str,
        now_ns: u64,
        last_sample: Option<&SensorSample>,
        view: &impl ProcessView,
        out: &mut Vec<Action>,
    ) {
        let from = if self.state.move_id == 0 || self.rehome_after_ns.is_some() {
            last_sample.map_or(0.0, |s| s.angle_rad)
        } else {
            // Where the current move's reference is now (its end once it is over), shaped as
            // the controllers shape it: a new move issued during the rest or mid-move starts
            // there, not with a step.
            flexdamp_control::shaping::Shaper::of_state(&self.state)
                .reference(
                    &CubicMove {
                        start_rad: self.state.move_from_rad,
                        end_rad: self.state.move_to_rad,
                        t0_s: self.state.move_t0_ns as f64 * 1e-9,
                        duration_s: self.state.move_duration_s.max(1e-3),
                    },
                    now_ns as f64 * 1e-9,
                )
                .0
        };
        let MoveRequest {
            to_rad,
            duration_s,
            delay_s,
            shaper,
            damping_at_end,
        } = m;
        // PD → DAMPING at the first sample at or after the reference's end.
        let then = if damping_at_end && self.active_has_design(view) {
            RigMode::Damping
        } else {
            RigMode::Pd
        };
        let t0 = now_ns + (delay_s * 1e9) as u64;
        self.begin_move(
            (from, to_rad),
            (t0, duration_s, shaper),
            then,
            why,
            why,
            now_ns,
            out,
        );
    }

    /// A PD move from `from_to.0` to `from_to.1` starting at `t0_ns`, then `then` at its
    /// end; the state published, the mode change and the move reported.
    #[allow(clippy::too_many_arguments)]
    fn begin_move(
        &mut self,
        (from, to_rad): (f64, f64),
        (t0, duration_s, shaper): (u64, f64, MoveShaper),
        then: RigMode,
        why: &str,
        move_why: &str,
        now_ns: u64,
        out: &mut Vec<Action>,
    ) {
        self.state.move_id += 1;
        self.state.move_from_rad = from;
        self.state.move_to_rad = to_rad;
        self.state.move_t0_ns = t0;
        self.state.move_duration_s = duration_s;
        self.state.set_move_shaper(&shaper);
        self.state.move_hold = self.plan.hold as u32;
        let before = self.state.mode_at(now_ns);
        self.state.mode = RigMode::Pd as u32;
        self.state.next_mode = then as u32;
        // At the shaped move's end.
        self.state.mode_switch_ns = if then == RigMode::Pd {
            0
        } else {
            self.state.move_end_ns()
        };
        self.publish(now_ns, out);
        if before != RigMode::Pd {
            self.transition(format!("mode {} → pd ({why})", before.name()), out);
        }
        out.push(Action::Event(
            EventKind::Move,
            if shaper.kind == flexdamp_msg::ShaperKind::None {
                format!(
                    "move {}: {:.2}° → {:.2}° in {duration_s} s ({move_why})",
                    self.state.move_id,
                    from.to_degrees(),
                    to_rad.to_degrees()
                )
            } else if shaper.kind == flexdamp_msg::ShaperKind::Si {
                format!(
                    "move {}: {:.2}° → {:.2}° in {duration_s} s, si for {:.3}–{:.3} Hz, ζ {:.3} ({move_why})",
                    self.state.move_id,
                    from.to_degrees(),
                    to_rad.to_degrees(),
                    shaper.hz,
                    shaper.hz_high,
                    shaper.zeta
                )
            } else {
                format!(
                    "move {}: {:.2}° → {:.2}° in {duration_s} s, {} for {:.3} Hz, ζ {:.3} ({move_why})",
                    self.state.move_id,
                    from.to_degrees(),
                    to_rad.to_degrees(),
                    shaper.kind.name(),
                    shaper.hz,
                    shaper.zeta
                )
            },
        ));
    }

    /// After a restart of the rig: once it is back (heartbeat, a sample taken since, a ready
    /// estimator), a slow PD move from where the joint is now to the setpoint it had, then
    /// damping — a drive reset is re-homed, not jumped.
    fn maybe_rehome(
        &mut self,
        now_ns: u64,
        last_sample: Option<&SensorSample>,
        view: &impl ProcessView,
        out: &mut Vec<Action>,
    ) {
        let Some(since) = self.rehome_after_ns else {
            return;
        };
        let fresh = last_sample
            .is_some_and(|s| s.t_sample_ns > since && flexdamp_control::pipeline::usable(s));
        if !(view.rig_beat_after(since) && fresh && view.ready(self.state.active_instance)) {
            return;
        }
        let to = self.state.move_to_rad;
        self.start_move(
            MoveRequest {
                to_rad: to,
                duration_s: REHOME_S,
                delay_s: REHOME_DELAY_S,
                shaper: UNSHAPED,
                damping_at_end: true,
            },
            "re-homing after the rig restarted",
            now_ns,
            last_sample,
            view,
            out,
        );
        self.rehome_after_ns = None;
    }

    /// The paper's experiment: once the loop runs and the estimator answers, a rest (tare),
    /// then the move; damping takes over at its end.
    fn maybe_start_experiment(
        &mut self,
        now_ns: u64,
        last_sample: Option<&SensorSample>,
        view: &impl ProcessView,
        out: &mut Vec<Action>,
    ) {
        let Some(sample) = last_sample else {
            return;
        };
        if self.experiment_started
            || !(view.actuator_up() && view.ready(self.state.active_instance))
        {
            return;
        }
        self.experiment_started = true;
        let to = sample.angle_rad + self.plan.move_angle_rad;
        self.start_move(
            MoveRequest {
                to_rad: to,
                duration_s: self.plan.move_duration_s,
                delay_s: self.plan.hold_before_s,
                shaper: self.plan.shaper,
                damping_at_end: self.plan.damping_at_end,
            },
            "the paper's experiment",
            now_ns,
            last_sample,
            view,
            out,
        );
        self.experiment_t0_ns = Some(self.state.move_t0_ns);
    }

    /// A fallback to the PD baseline (runtime assurance): PD from where the joint is now back
    /// to the setpoint in [`REHOME_S`], a cubic move, so the drift a bad torque channel caused
    /// is undone smoothly rather than snapped back at the voltage limit. Damping is not
    /// re-engaged at its end: after a fallback the operator decides. Any automatic recovery
    /// in progress ends.
    pub fn fall_to_baseline(
        &mut self,
        why: &str,
        now_ns: u64,
        last_sample: Option<&SensorSample>,
        out: &mut Vec<Action>,
    ) {
        self.resume = None;
        self.rehome_after_ns = None;
        let Some(s) = last_sample.filter(|s| flexdamp_control::pipeline::usable(s)) else {
            self.set_mode(RigMode::Pd, why, now_ns, out);
            return;
        };
        let to = if self.state.move_id == 0 {
            s.angle_rad
        } else {
            self.state.move_to_rad
        };
        self.begin_move(
            (s.angle_rad, to),
            (now_ns, REHOME_S, UNSHAPED),
            RigMode::Pd,
            why,
            &format!("{why}: back to the setpoint under PD"),
            now_ns,
            out,
        );
    }

    /// Runtime assurance re-engages damping under the active instance after a window
    /// monitor's fallback ([`crate::sup::reengage`]): as an operator's request for DAMPING
    /// would, with the same checks, and `why` in the transition.
    pub fn reengage_damping(
        &mut self,
        why: &str,
        now_ns: u64,
        view: &impl ProcessView,
        out: &mut Vec<Action>,
    ) -> Result<(), String> {
        if !self.active_has_design(view) || !view.ready(self.state.active_instance) {
            return Err(format!(
                "the active estimator (instance {}) is not ready with a design",
                self.state.active_instance
            ));
        }
        self.set_mode(RigMode::Damping, why, now_ns, out);
        Ok(())
    }

    /// The moving move's shaper re-planned for the mode identified during it, from
    /// `switch_ns` on (the adaptive rig's [`flexdamp_sim::adaptive::Replan`]): published if
    /// the move is still shaping and the re-plan applies to it
    /// ([`SupervisorState::move_replan`]), its end (and a mode switch planned there) moved.
    /// Returns whether it was taken.
    pub fn replan_move(
        &mut self,
        (switch_ns, hz, zeta, span_s): (u64, f64, f64, f64),
        why: &str,
        now_ns: u64,
        out: &mut Vec<Action>,
    ) -> bool {
        if self.state.move_id == 0 || self.state.move_replan_ns != 0 || switch_ns <= now_ns {
            return false;
        }
        let mut next = self.state;
        next.set_move_replan(switch_ns, hz, zeta, span_s);
        if next.move_replan().is_none() {
            return false;
        }
        let planned_end = self.state.move_end_ns();
        self.state = next;
        if self.state.mode_switch_ns == planned_end && self.state.mode_switch_ns != 0 {
            self.state.mode_switch_ns = self.state.move_end_ns();
        }
        self.publish(now_ns, out);
        out.push(Action::Event(
            EventKind::Move,
            format!(
                "move {} re-planned from {:.3} s for {hz:.3} Hz, ζ {zeta:.3} ({why}): it ends {:.3} s after its start",
                self.state.move_id,
                (switch_ns - self.state.move_t0_ns) as f64 * 1e-9,
                (self.state.move_end_ns() - self.state.move_t0_ns) as f64 * 1e-9,
            ),
        ));
        true
    }

    /// A move (a re-homing one included) is still running.
    pub fn moving(&self, now_ns: u64) -> bool {
        self.state.move_id != 0 && now_ns < self.state.move_end_ns()
    }

    /// The operator asks for a mode; DAMPING needs a ready active instance with a design.
    pub fn request_mode(
        &mut self,
        mode: RigMode,
        now_ns: u64,
        view: &impl ProcessView,
        out: &mut Vec<Action>,
    ) -> Result<String, Refusal> {
        if mode == RigMode::Damping {
            if !self.active_has_design(view) {
                return Err(Refusal::NoDampingController);
            }
            if !view.ready(self.state.active_instance) {
                return Err(Refusal::ActiveNotReady {
                    instance: self.state.active_instance,
                });
            }
        }
        // The operator's word ends any automatic recovery in progress.
        self.resume = None;
        self.rehome_after_ns = None;
        out.push(Action::Event(
            EventKind::Operator,
            format!("operator: mode {}", mode.name()),
        ));
        self.set_mode(mode, "operator", now_ns, out);
        Ok(format!("mode {}", mode.name()))
    }

    /// The operator asks for a move to `to_rad` in `duration_s`, shaped by `shaper`, PD →
    /// DAMPING at its end when `damping_at_end` (and the active instance has a design).
    #[allow(clippy::too_many_arguments)]
    pub fn request_move(
        &mut self,
        to_rad: f64,
        duration_s: f64,
        shaper: MoveShaper,
        damping_at_end: bool,
        now_ns: u64,
        last_sample: Option<&SensorSample>,
        view: &impl ProcessView,
        out: &mut Vec<Action>,
    ) -> Result<String, Refusal> {
        if !(to_rad.is_finite() && to_rad.abs() <= std::f64::consts::PI) {
            return Err(Refusal::MoveTargetOutOfRange {
                target_deg: to_rad.to_degrees(),
            });
        }
        let shortest = flexdamp_sim::adaptive::SHORTEST_MOVE_S;
        if !(duration_s.is_finite() && (shortest..=LONGEST_MOVE_S).contains(&duration_s)) {
            return Err(Refusal::MoveTimeOutOfRange {
                duration_s,
                min_s: shortest,
                max_s: LONGEST_MOVE_S,
            });
        }
        if !view.ready(self.state.active_instance) {
            return Err(Refusal::NoReadyEstimator);
        }
        self.resume = None;
        self.rehome_after_ns = None;
        out.push(Action::Event(
            EventKind::Operator,
            format!("operator: move to {:.2}°", to_rad.to_degrees()),
        ));
        self.start_move(
            MoveRequest {
                to_rad,
                duration_s,
                delay_s: OPERATOR_MOVE_DELAY_S,
                shaper,
                damping_at_end,
            },
            "operator",
            now_ns,
            last_sample,
            view,
            out,
        );
        Ok(format!(
            "moving to {:.2}° in {duration_s} s",
            to_rad.to_degrees()
        ))
    }

    /// A swap is ready: instance `instance` answers from sample `at_seq` on.
    pub fn schedule_instance_switch(
        &mut self,
        instance: u64,
        at_seq: u64,
        now_ns: u64,
        out: &mut Vec<Action>,
    ) {
        self.state.next_instance = instance;
        self.state.instance_switch_seq = at_seq;
        self.publish(now_ns, out);
    }

    /// The switch sample has passed: `instance` is the active one.
    pub fn commit_instance_switch(&mut self, instance: u64, now_ns: u64, out: &mut Vec<Action>) {
        self.state.active_instance = instance;
        self.state.next_instance = 0;
        self.state.instance_switch_seq = 0;
        self.publish(now_ns, out);
    }

    /// A swap was abandoned: no switch is planned any more.
    pub fn cancel_instance_switch(&mut self, now_ns: u64, out: &mut Vec<Action>) {
        if self.state.instance_switch_seq != 0 {
            self.state.next_instance = 0;
            self.state.instance_switch_seq = 0;
            self.publish(now_ns, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    const S: u64 = 1_000_000_000;

    #[derive(Default)]
    struct View {
        ready: BTreeMap<u64, bool>,
        design: BTreeMap<u64, bool>,
        tare: Option<f64>,
        rig_beat_ns: u64,
        actuator_up: bool,
    }

    impl ProcessView for View {
        fn ready(&self, i: u64) -> bool {
            self.ready.get(&i).copied().unwrap_or(false)
        }
        fn has_design(&self, i: u64) -> Option<bool> {
            self.design.get(&i).copied()
        }
        fn tare(&self, _: u64) -> Option<f64> {
            self.tare
        }
        fn rig_beat_after(&self, t: u64) -> bool {
            self.rig_beat_ns > t
        }
        fn actuator_up(&self) -> bool {
            self.actuator_up
        }
    }

    fn plan() -> ExperimentPlan {
        ExperimentPlan {
            move_angle_rad: 40f64.to_radians(),
            move_duration_s: 0.3,
            hold_before_s: 1.0,
            damping_at_end: true,
            hold: flexdamp_msg::HoldLaw::Pd,
            shaper: UNSHAPED,
        }
    }

    fn view_ready(instance: u64) -> View {
        let mut v = View {
            actuator_up: true,
            ..View::default()
        };
        v.ready.insert(instance, true);
        v.design.insert(instance, true);
        v
    }

    fn sample(t_ns: u64, angle_rad: f64) -> SensorSample {
        SensorSample {
            seq: t_ns / 5_000_000,
            t_sample_ns: t_ns,
            t_woke_ns: t_ns,
            angle_rad,
            ..SensorSample::default()
        }
    }

    fn published(out: &[Action]) -> Vec<SupervisorState> {
        out.iter()
            .filter_map(|a| match a {
                Action::Publish(s) => Some(*s),
                _ => None,
            })
            .collect()
    }

    /// The experiment, started at 10 s with the joint at 0.1 rad.
    fn started() -> (Schedule, View, Vec<Action>) {
        let mut s = Schedule::new(42, 1, true, plan());
        let v = view_ready(1);
        let mut out = Vec::new();
        s.tick(10 * S, Some(&sample(10 * S, 0.1)), &v, &mut out);
        (s, v, out)
    }

    /// A move shaped for the payload band is re-planned once (the payload identified during
    /// it): published, its end and the PD → DAMPING switch planned there moved with it. A
    /// re-plan whose instant is not ahead, whose tail is shorter than a ZV's, or a second
    /// one is refused and publishes nothing.
    #[test]
    fn a_band_move_is_replanned_once_and_its_end_and_switch_move_with_it() {
        let mut p = plan();
        p.shaper = flexdamp_msg::MoveShaper::band(1.64, 2.56, 0.035);
        let mut s = Schedule::new(42, 1, true, p);
        let v = view_ready(1);
        let mut out = Vec::new();
        s.tick(10 * S, Some(&sample(10 * S, 0.1)), &v, &mut out);
        let planned = *s.state();
        assert!(planned.move_id > 0);
        assert_eq!(planned.mode_switch_ns, planned.move_end_ns());
        let t0 = planned.move_t0_ns;
        let span = flexdamp_msg::replan_span_s(2.0, 0.035).unwrap();
        let at = t0 + S / 4;
        out.clear();
        assert!(
            !s.replan_move((at, 2.0, 0.035, span), "test", at, &mut out),
            "not ahead"
        );
        assert!(!s.replan_move((at, 2.0, 0.035, 0.5 * span), "test", at - 1, &mut out));
        assert!(out.is_empty());
        assert!(s.replan_move((at, 2.0, 0.035, span), "identified", at - S / 50, &mut out));
        let st = published(&out);
        assert_eq!(st.len(), 1);
        let end = t0 + ((planned.move_duration_s + 0.25 + span) * 1e9).round() as u64;
        assert_eq!(st[0].move_end_ns(), end);
        assert!(end < planned.move_end_ns());
        assert_eq!(st[0].mode_switch_ns, end, "damping at the re-planned end");
        assert!(out
            .iter()
            .any(|a| matches!(a, Action::Event(EventKind::Move, _))));
        out.clear();
        assert!(!s.replan_move((at + S / 10, 2.0, 0.035, span), "again", at, &mut out));
        assert!(out.is_empty());
    }

    #[test]
    fn nothing_starts_before_a_sample_and_a_ready_estimator() {
        let mut s = Schedule::new(42, 1, true, plan());
        let mut out = Vec::new();
        let mut v = view_ready(1);
        s.tick(S, None, &v, &mut out);
        assert!(out.is_empty() && !s.experiment_started());
        v.ready.insert(1, false);
        s.tick(2 * S, Some(&sample(2 * S, 0.0)), &v, &mut out);
        assert!(out.is_empty() && !s.experiment_started());
        assert_eq!(s.mode_at(2 * S), RigMode::Off);
    }

    #[test]
    fn the_experiment_moves_pd_then_switches_to_damping_at_the_moves_end() {
        let (mut s, v, out) = started();
        assert!(s.experiment_started());
        let st = *s.state();
        assert_eq!(st.move_id, 1);
        assert!((st.move_from_rad - 0.1).abs() < 1e-12);
        assert!((st.move_to_rad - (0.1 + 40f64.to_radians())).abs() < 1e-12);
        assert_eq!(st.move_t0_ns, 11 * S);
        assert_eq!(st.mode_switch_ns, 11 * S + 300_000_000);
        assert_eq!(s.experiment_t0_ns(), Some(11 * S));
        assert_eq!(s.mode_at(10 * S), RigMode::Pd);
        assert_eq!(s.mode_at(st.mode_switch_ns), RigMode::Damping);
        assert_eq!(published(&out).len(), 1);
        assert!(out
            .iter()
            .any(|a| matches!(a, Action::Event(EventKind::Move, _))));
        // Committed only once its instant has passed; published with a new revision.
        let mut out = Vec::new();
        s.tick(st.mode_switch_ns - 1, None, &v, &mut out);
        assert!(published(&out).is_empty());
        s.tick(st.mode_switch_ns, None, &v, &mut out);
        let p = published(&out);
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].revision, st.revision + 1);
        assert_eq!(p[0].mode, RigMode::Damping as u32);
        assert_eq!(p[0].mode_switch_ns, 0);
        assert_eq!(
            s.transitions().last().unwrap(),
            "mode pd → damping (the move ended)"
        );
        // Once started, never again.
        let mut out = Vec::new();
        s.tick(20 * S, Some(&sample(20 * S, 0.5)), &v, &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn pd_alone_stays_pd_after_its_move() {
        let mut s = Schedule::new(42, 1, false, plan());
        let mut v = view_ready(1);
        v.design.insert(1, false);
        let mut out = Vec::new();
        s.tick(S, Some(&sample(S, 0.0)), &v, &mut out);
        assert_eq!(s.state().mode_switch_ns, 0);
        assert_eq!(s.mode_at(100 * S), RigMode::Pd);
    }

    #[test]
    fn losing_the_active_estimator_mid_move_holds_safe_and_resumes_the_whole_schedule() {
        let (mut s, mut v, _) = started();
        let switch_at = s.state().mode_switch_ns;
        let mut out = Vec::new();
        s.on_active_estimator_lost(11 * S, &mut out);
        assert_eq!(s.mode_at(11 * S), RigMode::SafeHold);
        assert_eq!(s.state().mode_switch_ns, 0);
        s.on_estimator_restarted(2);
        // Not ready: nothing changes.
        s.tick(11 * S + 100_000_000, None, &v, &mut out);
        assert_eq!(s.active_instance(), 1);
        assert_eq!(s.pending_instance(), Some(2));
        // Ready before the move's end: PD again, with the same switch to damping planned.
        v.ready.insert(2, true);
        let mut out = Vec::new();
        s.tick(11 * S + 200_000_000, None, &v, &mut out);
        assert_eq!(s.active_instance(), 2);
        assert_eq!(s.pending_instance(), None);
        assert_eq!(s.mode_at(11 * S + 200_000_000), RigMode::Pd);
        assert_eq!(s.state().mode_switch_ns, switch_at);
        assert_eq!(s.mode_at(switch_at), RigMode::Damping);
        assert!(s
            .transitions()
            .last()
            .unwrap()
            .contains("estimator recovered: instance 2 is active"));
    }

    #[test]
    fn an_estimator_back_after_the_moves_end_resumes_in_damping() {
        let (mut s, mut v, _) = started();
        let switch_at = s.state().mode_switch_ns;
        let mut out = Vec::new();
        s.on_active_estimator_lost(11 * S, &mut out);
        s.on_estimator_restarted(2);
        v.ready.insert(2, true);
        s.tick(switch_at + S, None, &v, &mut out);
        assert_eq!(s.mode_at(switch_at + S), RigMode::Damping);
        assert_eq!(s.state().mode_switch_ns, 0);
    }

    #[test]
    fn losing_an_estimator_that_applies_nothing_changes_no_mode() {
        let mut s = Schedule::new(42, 1, true, plan());
        let mut out = Vec::new();
        s.on_active_estimator_lost(S, &mut out);
        assert!(out.is_empty());
        assert_eq!(s.mode_at(S), RigMode::Off);
        // A replacement that becomes ready just becomes active.
        s.on_estimator_restarted(2);
        let mut v = View::default();
        v.ready.insert(2, true);
        s.tick(2 * S, None, &v, &mut out);
        assert_eq!(s.active_instance(), 2);
        assert_eq!(s.mode_at(2 * S), RigMode::Off);
        assert!(out
            .iter()
            .any(|a| *a == Action::Event(EventKind::Mode, "instance 2 is active".into())));
    }

    #[test]
    fn a_rig_restart_holds_safe_then_rehomes_from_where_the_joint_is() {
        let (mut s, mut v, _) = started();
        let setpoint = s.state().move_to_rad;
        let mut out = Vec::new();
        s.tick(13 * S, None, &v, &mut out); // damping now
        s.on_rig_lost(14 * S, &mut out);
        assert_eq!(s.mode_at(14 * S), RigMode::SafeHold);
        // The rig is back but no sample was taken since: still holding.
        v.rig_beat_ns = 15 * S;
        let mut out = Vec::new();
        s.tick(15 * S, Some(&sample(13 * S, 0.3)), &v, &mut out);
        assert_eq!(s.mode_at(15 * S), RigMode::SafeHold);
        // A fresh sample: a slow PD move from the joint's angle now back to the setpoint.
        s.tick(16 * S, Some(&sample(16 * S, 0.05)), &v, &mut out);
        let st = *s.state();
        assert_eq!(st.move_id, 2);
        assert!((st.move_from_rad - 0.05).abs() < 1e-12);
        assert!((st.move_to_rad - setpoint).abs() < 1e-12);
        assert!((st.move_duration_s - REHOME_S).abs() < 1e-12);
        assert_eq!(s.mode_at(16 * S), RigMode::Pd);
        assert_eq!(s.mode_at(st.mode_switch_ns), RigMode::Damping);
        // Once.
        let mut out = Vec::new();
        s.tick(16 * S + 1, Some(&sample(16 * S + 1, 0.05)), &v, &mut out);
        assert_eq!(s.state().move_id, 2);
    }

    #[test]
    fn the_operator_ends_a_pending_rehome_and_a_pending_resume() {
        let (mut s, mut v, _) = started();
        let mut out = Vec::new();
        s.on_rig_lost(12 * S, &mut out);
        s.request_mode(RigMode::Off, 12 * S + 1, &v, &mut out)
            .unwrap();
        v.rig_beat_ns = 13 * S;
        s.tick(14 * S, Some(&sample(14 * S, 0.0)), &v, &mut out);
        assert_eq!(s.mode_at(14 * S), RigMode::Off);
        assert_eq!(s.state().move_id, 1);
    }

    #[test]
    fn a_rig_restart_while_off_stays_off_and_plans_no_rehome() {
        let mut s = Schedule::new(42, 1, true, plan());
        let mut v = view_ready(1);
        v.actuator_up = false;
        let mut out = Vec::new();
        s.on_rig_lost(S, &mut out);
        assert!(out.is_empty());
        v.rig_beat_ns = 2 * S;
        s.tick(3 * S, Some(&sample(3 * S, 0.0)), &v, &mut out);
        assert_eq!(s.state().move_id, 0);
    }

    #[test]
    fn damping_is_refused_without_a_design_or_a_ready_estimator() {
        let mut s = Schedule::new(42, 1, false, plan());
        let mut v = View::default();
        let mut out = Vec::new();
        let e = s
            .request_mode(RigMode::Damping, S, &v, &mut out)
            .unwrap_err();
        assert_eq!(e, Refusal::NoDampingController);
        v.design.insert(1, true);
        let e = s
            .request_mode(RigMode::Damping, S, &v, &mut out)
            .unwrap_err();
        assert_eq!(e, Refusal::ActiveNotReady { instance: 1 });
        assert!(out.is_empty());
        v.ready.insert(1, true);
        assert_eq!(
            s.request_mode(RigMode::Damping, S, &v, &mut out).unwrap(),
            "mode damping"
        );
        assert_eq!(s.mode_at(S), RigMode::Damping);
    }

    #[test]
    fn moves_are_checked_and_start_from_the_current_reference() {
        let (mut s, v, _) = started();
        let mut out = Vec::new();
        for (to, t) in [(4.0, 1.0), (f64::NAN, 1.0), (0.1, 0.01), (0.1, 31.0)] {
            assert!(s
                .request_move(to, t, UNSHAPED, true, 12 * S, None, &v, &mut out)
                .is_err());
        }
        assert!(out.is_empty());
        let end = s.state().move_to_rad;
        // Mid-rest after the move: the new move starts at the old one's end, not at a sample.
        s.request_move(
            0.2,
            1.0,
            UNSHAPED,
            true,
            20 * S,
            Some(&sample(20 * S, 9.0)),
            &v,
            &mut out,
        )
        .unwrap();
        let st = *s.state();
        assert!((st.move_from_rad - end).abs() < 1e-12);
        assert_eq!(st.move_t0_ns, 20 * S + 20_000_000);
        assert_eq!(s.mode_at(20 * S), RigMode::Pd);
    }

    #[test]
    fn a_shaped_move_switches_to_damping_when_its_last_impulse_has_moved_the_joint() {
        let (mut s, v, _) = started();
        let mut out = Vec::new();
        let zvd = MoveShaper::mode(flexdamp_msg::ShaperKind::Zvd, 2.0, 0.0);
        s.request_move(
            0.2,
            0.3,
            zvd,
            true,
            20 * S,
            Some(&sample(20 * S, 9.0)),
            &v,
            &mut out,
        )
        .unwrap();
        let st = *s.state();
        assert_eq!(st.shaper(), flexdamp_msg::ShaperKind::Zvd);
        assert_eq!((st.move_shaper_hz, st.move_shaper_zeta), (2.0, 0.0));
        // A ZVD adds one damped period (0.5 s at 2 Hz) to the 0.3 s move.
        let end = st.move_t0_ns + 800_000_000;
        assert_eq!(st.move_end_ns(), end);
        assert_eq!(st.mode_switch_ns, end);
        assert_eq!(s.mode_at(end - 1), RigMode::Pd);
        assert_eq!(s.mode_at(end), RigMode::Damping);
        assert!(out.iter().any(|a| matches!(
            a,
            Action::Event(EventKind::Move, t) if t.contains("zvd for 2.000 Hz")
        )));
        // The next move, unshaped, clears it.
        s.request_move(0.0, 0.3, UNSHAPED, true, 30 * S, None, &v, &mut out)
            .unwrap();
        assert_eq!(s.state().shaper(), flexdamp_msg::ShaperKind::None);
    }

    #[test]
    fn a_move_held_by_pd_schedules_no_switch_to_damping() {
        let (mut s, v, _) = started();
        let mut out = Vec::new();
        let zvd = MoveShaper::mode(flexdamp_msg::ShaperKind::Zvd, 2.0, 0.0);
        s.request_move(0.2, 0.3, zvd, false, 20 * S, None, &v, &mut out)
            .unwrap();
        let st = *s.state();
        assert_eq!(
            (st.mode, st.next_mode),
            (RigMode::Pd as u32, RigMode::Pd as u32)
        );
        assert_eq!(st.mode_switch_ns, 0);
        assert_eq!(s.mode_at(st.move_end_ns() + 10 * S), RigMode::Pd);
        // The adaptive rig's switch once the ringing is identified is an ordinary one.
        s.set_mode(RigMode::Damping, "payload identified", 22 * S, &mut out);
        assert_eq!(s.mode_at(22 * S), RigMode::Damping);
    }

    #[test]
    fn the_first_complete_tare_is_handed_on_once() {
        let (mut s, mut v, _) = started();
        let mut out = Vec::new();
        v.tare = Some(f64::NAN);
        s.tick(10 * S + 1, None, &v, &mut out);
        assert_eq!(s.state().tare_valid, 0);
        v.tare = Some(0.25);
        s.tick(10 * S + 2, None, &v, &mut out);
        assert_eq!(s.state().tare_valid, 1);
        assert_eq!(s.state().torque_tare_nm, 0.25);
        v.tare = Some(0.5);
        let mut out = Vec::new();
        s.tick(10 * S + 3, None, &v, &mut out);
        assert!(out.is_empty());
        assert_eq!(s.state().torque_tare_nm, 0.25);
    }

    #[test]
    fn a_fall_to_the_baseline_moves_back_from_where_the_joint_drifted_and_stays_pd() {
        let (mut s, v, _) = started();
        let mut out = Vec::new();
        s.tick(20 * S, Some(&sample(20 * S, 0.70)), &v, &mut out);
        assert_eq!(s.mode_at(20 * S), RigMode::Damping);
        let setpoint = s.state().move_to_rad;
        let id = s.state().move_id;
        let mut out = Vec::new();
        // A bias drove the joint 8° off the setpoint.
        let drifted = sample(21 * S, setpoint + 0.14);
        s.fall_to_baseline("assurance: torque_offset", 21 * S, Some(&drifted), &mut out);
        let st = *s.state();
        assert_eq!(st.move_id, id + 1);
        assert_eq!(
            (st.move_from_rad, st.move_to_rad),
            (setpoint + 0.14, setpoint)
        );
        assert_eq!(st.move_duration_s, REHOME_S);
        for t in [21 * S, 23 * S, 60 * S] {
            assert_eq!(s.mode_at(t), RigMode::Pd, "never back to damping by itself");
        }
        assert!(published(&out).len() == 1);
        assert!(out.iter().any(
            |a| matches!(a, Action::Event(EventKind::Move, t) if t.contains("back to the setpoint"))
        ));
        // Without a usable sample: PD where it is.
        let (mut s, _, _) = started();
        let mut out = Vec::new();
        s.fall_to_baseline("x", 21 * S, None, &mut out);
        assert_eq!(s.mode_at(22 * S), RigMode::Pd);
    }

    #[test]
    fn instance_switches_are_scheduled_committed_or_cancelled() {
        let (mut s, _, _) = started();
        let mut out = Vec::new();
        s.schedule_instance_switch(7, 103, S, &mut out);
        assert_eq!(s.state().instance_at(102), 1);
        assert_eq!(s.state().instance_at(103), 7);
        s.cancel_instance_switch(S, &mut out);
        assert_eq!(s.state().instance_at(200), 1);
        let n = out.len();
        s.cancel_instance_switch(S, &mut out);
        assert_eq!(out.len(), n, "nothing to cancel: nothing published");
        s.schedule_instance_switch(7, 103, S, &mut out);
        s.commit_instance_switch(7, S, &mut out);
        assert_eq!(s.active_instance(), 7);
        assert_eq!(s.state().instance_switch_seq, 0);
    }
}
