//! The shell's processes: spawning with the plan's arguments, heartbeats, reaping, hangs,
//! restarts after the table's backoff, stopping, and loop processes it did not launch. The
//! table ([`crate::sup::procs`]) and its policies decide; this performs.

use super::{Supervisor, FOREIGN_EVERY_NS};
use crate::sup::host::{Host, Signal};
use crate::sup::procs::{Failure, ProcState};
use crate::sup::swap::SwapFailure;
use anyhow::{Context, Result};
use flexdamp_msg::{EventKind, ProcessKind};
use flexdamp_runtime::launch::Launch;

impl<H: Host> Supervisor<H> {
    pub(super) fn spawn(&mut self, i: usize) -> Result<()> {
        let p = &self.table.rows[i];
        let kind = p.kind;
        let name = kind.name();
        let mut args: Vec<String> = vec![
            "--config".into(),
            p.config_path.display().to_string(),
            "--supervised".into(),
        ];
        args.extend(p.spec.placement_args());
        let mut instance = 0;
        match kind {
            ProcessKind::Estimator => {
                instance = self.table.next_instance;
                self.table.next_instance += 1;
                args.extend(["--instance".into(), instance.to_string()]);
                args.extend(p.controller.controller.args());
                if self.plan.dep.fault_injection {
                    args.push("--fault-injection".into());
                }
            }
            // The simulated rig's payload and seed; the bridge to a real segment has neither.
            ProcessKind::RigSim
                if self.plan.cfg.deployment.io == flexdamp_model::config::RigIoKind::Sim =>
            {
                args.extend([
                    "--added-mass-g".into(),
                    self.plan.dep.added_mass_g.to_string(),
                    "--seed".into(),
                    self.plan.dep.seed.to_string(),
                ]);
            }
            ProcessKind::Recorder => {
                let n = self.view.recordings.len();
                let file = if n == 0 {
                    self.plan.run_dir.join("recording.mcap")
                } else {
                    self.plan.run_dir.join(format!("recording-{n}.mcap"))
                };
                args.extend(["--out".into(), file.display().to_string()]);
                args.extend([
                    "--run-info".into(),
                    self.plan.run_dir.join("run.json").display().to_string(),
                ]);
                if !self.plan.dep.foxglove.is_empty() {
                    args.extend(["--foxglove".into(), self.plan.dep.foxglove.clone()]);
                }
                // A restart: the new file says how the previous recorder ended.
                if n > 0 {
                    args.extend(["--previous-exit".into(), p.exit.clone()]);
                }
                self.view.recordings.push(file);
            }
            ProcessKind::RigSim | ProcessKind::Sensor | ProcessKind::Actuator => {}
        }
        let p = &self.table.rows[i];
        let log = self.plan.run_dir.join(format!("{name}-{}.log", p.spawned));
        let launch = Launch::new(&p.spec.binary, log).args(args).supervised();
        let pid = self
            .host
            .spawn(&launch)
            .with_context(|| format!("starting {name}"))?;
        let now = self.host.now_ns();
        self.table.rows[i].started(pid, instance, now);
        let text = if instance > 0 {
            format!("{name} started, pid {pid}, instance {instance}")
        } else {
            format!("{name} started, pid {pid}")
        };
        self.event(EventKind::Started, &text);
        Ok(())
    }

    pub(super) fn drain_heartbeats(&mut self) {
        let now = self.host.now_ns();
        let mut beats = Vec::new();
        self.host.heartbeats(&mut beats);
        let mut trip = None;
        for h in beats {
            if h.process == ProcessKind::Estimator as u32 {
                let active = h.instance_id == self.schedule.active_instance();
                if let Some(t) = self.monitors.assurance.on_estimator_beat(
                    h.instance_id,
                    active,
                    h.innovation,
                    h.t_ns,
                ) {
                    trip = Some(t);
                }
            }
            let prev = self.table.on_heartbeat(&h, now);
            if let (Some(prev), Ok(ProcessKind::Sensor)) = (prev, ProcessKind::try_from(h.process))
            {
                self.view.sensor_rate_hz =
                    crate::sup::health::loop_rate_ema(self.view.sensor_rate_hz, &prev, &h);
            }
        }
        if let Some(t) = trip {
            self.fall_back(t);
        }
    }

    pub(super) fn clean_dead_nodes(&mut self) {
        let cleaned = self.host.clean_dead_nodes();
        if cleaned > 0 {
            tracing::info!(cleaned, "removed the iceoryx2 resources of dead nodes");
        }
    }

    /// A process of row `i` exited or hung. Returns whether its row was removed.
    pub(super) fn on_failure(&mut self, i: usize, why: String, failure: Failure) -> bool {
        let now = self.host.now_ns();
        let (event_kind, what) = match failure {
            Failure::Hung => (EventKind::Hung, "hung"),
            Failure::Exited => (EventKind::Exited, "exited"),
        };
        if self.table.rows[i].retired {
            // Replaced by a swap (or a swap abandoned) and stopped on purpose.
            let p = self.table.rows.remove(i);
            self.clean_dead_nodes();
            tracing::info!(
                "{} instance {} (pid {}) stopped: {why}",
                p.name(),
                p.instance,
                p.pid
            );
            return true;
        }
        let (kind, instance, pid) = {
            let p = &self.table.rows[i];
            (p.kind, p.instance, p.pid)
        };
        let active = self.schedule.active_instance();
        let swap_failure = (kind == ProcessKind::Estimator)
            .then(|| self.swaps.on_failure(instance, active))
            .flatten();
        match swap_failure {
            Some(SwapFailure::ShadowLost) => {
                self.event(
                    event_kind,
                    &format!("estimator-proc instance {instance} (pid {pid}) {why}"),
                );
                self.table.rows.remove(i);
                self.clean_dead_nodes();
                self.abort_swap(&format!(
                    "the new instance {what} before the switch ({why})"
                ));
                return true;
            }
            Some(SwapFailure::ActiveLost) => {
                self.abort_swap("the active instance failed during the swap")
            }
            None => {}
        }
        {
            let p = &mut self.table.rows[i];
            p.exit = why.clone();
            p.alive = false;
        }
        self.event(event_kind, &format!("{} (pid {pid}) {why}", kind.name()));
        // Its iceoryx2 resources (ports, node files) are removed now, not at the next start.
        self.clean_dead_nodes();
        match kind {
            ProcessKind::Estimator if instance == active => {
                self.with_schedule(|s, _, _, now, out| s.on_active_estimator_lost(now, out))
            }
            ProcessKind::RigSim => self.with_schedule(|s, _, _, now, out| s.on_rig_lost(now, out)),
            _ => {}
        }
        let p = &mut self.table.rows[i];
        p.state = p.after_failure(now);
        if p.state == ProcState::Failed {
            let text = format!(
                "{}: not restarted ({} restarts so far)",
                kind.name(),
                p.restarts
            );
            self.event(EventKind::GiveUp, &text);
        }
        false
    }

    pub(super) fn reap(&mut self) {
        let mut i = 0;
        while i < self.table.rows.len() {
            let p = &self.table.rows[i];
            let exited = if p.alive {
                self.host.try_wait(p.pid)
            } else {
                None
            };
            if let Some(why) = exited {
                if self.on_failure(i, why, Failure::Exited) {
                    // That entry is gone; the next one is at i now.
                    continue;
                }
            }
            i += 1;
        }
    }

    pub(super) fn check_hangs(&mut self, stalled: bool) {
        let now = self.host.now_ns();
        // Descheduled within this tick, after its heartbeats were read (a SIGSTOP landing
        // mid-tick): every process looks as silent as after a stall between ticks. Judged
        // at the tick's start only, that killed all five (`rig faults --seed 1`, trial 47).
        let stalled = stalled
            || now.saturating_sub(self.view.last_tick_ns) as f64
                > self.plan.heartbeat_timeout_ns as f64 * crate::sup::plan::STALL_FRACTION;
        if stalled {
            self.table.forgive_stall(now);
            return;
        }
        let (timeout, start_timeout) = (self.plan.heartbeat_timeout_ns, self.plan.start_timeout_ns);
        let mut i = 0;
        while i < self.table.rows.len() {
            if let Some(age_ms) = self.table.rows[i].silent_ms(now, timeout, start_timeout) {
                let pid = self.table.rows[i].pid;
                self.host.kill(pid);
                let why = format!("made no progress for {age_ms} ms (no heartbeat): killed");
                if self.on_failure(i, why, Failure::Hung) {
                    continue;
                }
            }
            i += 1;
        }
    }

    pub(super) fn restarts_due(&mut self) {
        let now = self.host.now_ns();
        for i in 0..self.table.rows.len() {
            if !self.table.rows[i].restart_due(now) {
                continue;
            }
            self.table.rows[i].restarts += 1;
            if let Err(e) = self.spawn(i) {
                // This process only: try again later, the rig runs on.
                let name = self.table.rows[i].name();
                self.event(
                    EventKind::Exited,
                    &format!("{name} could not be restarted: {e:#}"),
                );
                let p = &mut self.table.rows[i];
                p.state = p.after_failed_start(now);
                continue;
            }
            let p = &self.table.rows[i];
            let (kind, restarts, instance) = (p.kind, p.restarts, p.instance);
            self.event(
                EventKind::Restarted,
                &format!("{} restarted (restart {restarts})", kind.name()),
            );
            if kind == ProcessKind::Estimator {
                self.schedule.on_estimator_restarted(instance);
            }
        }
    }

    pub(super) fn stop(&mut self, kind: ProcessKind, grace_ms: u64) {
        for i in 0..self.table.rows.len() {
            if self.table.rows[i].kind != kind {
                continue;
            }
            let p = &mut self.table.rows[i];
            let pid = p.alive.then_some(p.pid);
            p.alive = false;
            p.state = ProcState::Stopped;
            if let Some(pid) = pid {
                self.host.terminate(pid, grace_ms);
            }
        }
    }

    /// Looks for loop processes the supervisor did not launch; asks them to stop, then kills.
    pub(super) fn foreign_tick(&mut self) {
        let now = self.host.now_ns();
        if !self.foreign.due(now, FOREIGN_EVERY_NS) {
            return;
        }
        let nodes = self.host.alive_nodes();
        let me = self.host.own_pid();
        let table = &self.table;
        let actions = self.foreign.on_nodes(
            &nodes,
            |pid| pid == me || table.rows.iter().any(|p| p.pid == pid && p.alive),
            now,
        );
        for a in actions {
            use crate::sup::foreign::Action;
            let (node, pid, sig, what) = match &a {
                Action::Term { node, pid } => (node, *pid, Signal::Term, "SIGTERM"),
                Action::Kill { node, pid } => (node, *pid, Signal::Kill, "SIGKILL"),
            };
            let _ = self.host.signal(pid, sig);
            let text = format!(
                "foreign process in the loop: node {node:?} (pid {pid}) was not launched by this supervisor: {what}"
            );
            self.event(EventKind::Foreign, &text);
        }
    }

    /// The EtherCAT bridge's statuses: a segment leaving OP, and coming back, is an event
    /// (recorded, and in `rig status`); the loop's safety does not wait for it (actuator-proc
    /// holds safe on stale samples, the EL4132's watchdog drops the output).
    pub(super) fn bus_tick(&mut self) {
        let mut statuses = Vec::new();
        self.host.bus(&mut statuses);
        let Some(newest) = statuses.last().copied() else {
            return;
        };
        let now = self.host.now_ns();
        let before = self.view.bus.map(|(b, _)| b.bus_state());
        self.view.bus = Some((newest, now));
        let state = newest.bus_state();
        if before == Some(state) {
            return;
        }
        let r = flexdamp_msg::operator::BusReport::of(&newest, 0.0);
        match state {
            flexdamp_msg::BusState::Op => self.event(
                EventKind::BusOp,
                &format!(
                    "bus: {} devices in OP, working counter {} (after {} lost exchanges, {} working-counter errors, {} re-initialisations)",
                    r.devices, r.last_wkc, r.lost, r.wkc_errors, r.reinits
                ),
            ),
            other => self.event(
                EventKind::BusFault,
                &format!(
                    "bus: {other:?}: AL states {:?}, working counter {} of {} ({} lost exchanges, {} working-counter errors so far)",
                    r.al_states, r.last_wkc, r.expected_wkc, r.lost, r.wkc_errors
                ),
            ),
        }
    }
}
