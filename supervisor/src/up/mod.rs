//! `rig up`: the supervisor's shell. It launches the deployment's processes, reaps them (a
//! death is seen within one 2 ms tick), watches their heartbeats (a process silent for
//! `heartbeat_timeout_s` has failed: it is SIGKILLed), restarts a failed process with
//! exponential backoff up to `max_restarts`, and removes a dead process's iceoryx2 resources.
//! It owns the one truth about the rig — mode, active controller instance, moves — and
//! publishes it as [`SupervisorState`]; it answers the operator's requests; it shuts down in
//! order (actuator to 0 V first) and checks that nothing of its prefix is left.
//!
//! It decides nothing itself: the run plan ([`RunPlan`]), the schedule, the swap manager, the
//! payload machine, the monitors and the process table decide; the shell feeds them what its
//! [`Host`] receives and performs what they return. It runs against any host: the daemon's
//! ([`IpcHost`]) or the tests' in-memory one, with a clock they advance.
//!
//! Not real-time: the supervisor allocates, logs and sleeps. The loop never waits for it: a
//! stalled supervisor delays a restart, never a sample.

mod status;
#[cfg(test)]
mod tests;

use crate::host::IpcHost;
use crate::sup::assurance::{Assurance, Plan, Trip};
use crate::sup::foreign::Foreign;
use crate::sup::host::{Host, Signal};
use crate::sup::notify::{Notice, Notify};
use crate::sup::operator::{active_ready_for_swap, check_impulse, no_swap_in_progress};
use crate::sup::payload::{PayloadAction, PayloadMachine};
use crate::sup::plan::{RunPlan, BRING_UP_LIMIT_S, CLOCK_WAIT_S, STALL_FRACTION};
use crate::sup::procs::{Failure, Proc, ProcState, ProcTable};
use crate::sup::schedule::{Action, ProcessView, Schedule};
use crate::sup::swap::SwapFailure;
use crate::sup::swaps::{SwapAction, SwapManager};
use anyhow::{bail, Context, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_msg::operator::{ControllerRef, FallbackRecord, Reply, Request, SwapReason};
use flexdamp_msg::{
    EventKind, ProcessKind, RigMode, SensorSample, SimCommand, SimCommandKind, SupervisorEvent,
};
use flexdamp_runtime::launch::Launch;
use flexdamp_sim::adaptive::SwapOutcome;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

pub use crate::sup::plan::UpOptions;

/// The shell's tick.
pub const TICK: std::time::Duration = std::time::Duration::from_millis(2);
/// The state is sent at least this often (ns), changed or not.
const STATE_EVERY_NS: u64 = 100_000_000;
/// The deployment's nodes are listed for foreign loop processes this often (a look at the
/// shared-memory node directory; not every tick).
const FOREIGN_EVERY_NS: u64 = 500_000_000;
/// A foreign loop process still there this long after its SIGTERM is killed.
const FOREIGN_KILL_AFTER_NS: u64 = 2_000_000_000;
/// At shutdown, after OFF is published: the recorder takes in what the actuator published so
/// far (what a stopping publisher has not delivered is lost with it).
const OFF_SETTLE: std::time::Duration = std::time::Duration::from_millis(50);
/// After the loop processes stopped, before the recorder is: their last words reach it.
const LAST_WORDS: std::time::Duration = std::time::Duration::from_millis(80);

/// What `rig up` measured, for its report.
#[derive(Debug, Clone, serde::Serialize)]
pub struct UpReport {
    pub run_dir: String,
    pub recordings: Vec<String>,
    pub controller: String,
    pub added_mass_g: f64,
    pub transitions: Vec<String>,
    pub restarts: u32,
    /// The runtime monitors' fallbacks over the run: on a good run, false alarms.
    pub fallbacks: Vec<FallbackRecord>,
    pub leftover_files: Vec<String>,
}

/// A request's result as the operator's reply.
fn outcome(r: Result<String, String>) -> Reply {
    match r {
        Ok(message) => Reply::Done { message },
        Err(reason) => Reply::Refused { reason },
    }
}

/// The runtime monitors and what they did.
struct Monitors {
    assurance: Assurance,
    fallbacks: Vec<FallbackRecord>,
}

/// What the shell last saw of the loop.
#[derive(Default)]
struct LoopView {
    last_sample: Option<SensorSample>,
    /// The loop rate from sensor-proc's heartbeats (EMA, Hz).
    sensor_rate_hz: f64,
    /// The supervisor's start (ns).
    start_ns: u64,
    /// The recordings made, one per recorder incarnation.
    recordings: Vec<PathBuf>,
    down_requested: bool,
    /// The previous tick (ns), for the stall rule.
    last_tick_ns: u64,
}

/// Whether the run goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    /// Over: its duration, `rig down`, SIGTERM/SIGINT.
    Done,
}

/// The shell: it owns the processes (through its host), feeds the pure machines with what it
/// receives, and performs what they decide.
pub struct Supervisor<H: Host = IpcHost> {
    plan: RunPlan,
    host: H,
    schedule: Schedule,
    table: ProcTable,
    swaps: SwapManager,
    monitors: Monitors,
    foreign: Foreign,
    payload: PayloadMachine,
    notify: Notify,
    view: LoopView,
    term: Arc<AtomicBool>,
}

/// Sends the notify protocol's decisions to systemd (`NOTIFY_SOCKET`); without the socket,
/// or if it is gone, nothing happens: the supervisor does not depend on a service manager.
fn send_notices(notices: &[Notice]) {
    use sd_notify::NotifyState;
    if notices.is_empty() {
        return;
    }
    let states: Vec<NotifyState> = notices
        .iter()
        .map(|n| match n {
            Notice::Ready => NotifyState::Ready,
            Notice::Status(s) => NotifyState::Status(s.as_str()),
            Notice::Watchdog => NotifyState::Watchdog,
            Notice::Stopping => NotifyState::Stopping,
        })
        .collect();
    let _ = sd_notify::notify(false, &states);
}

impl Supervisor<IpcHost> {
    /// Plans the run from the deployment, opens the IPC and writes the run's folder. Not
    /// real-time.
    pub fn new(opts: &UpOptions, term: Arc<AtomicBool>) -> Result<Self> {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let plan = RunPlan::resolve(opts, stamp, std::process::id())?;
        let host = IpcHost::open(&plan.cfg.deployment)?;
        let watchdog_usec = {
            let mut usec = 0;
            sd_notify::watchdog_enabled(false, &mut usec).then_some(usec)
        };
        let sup = Supervisor::with_host(plan, host, term, watchdog_usec)?;
        sup.plan.write(
            &sup.plan
                .run_info(sup.schedule.active_instance(), sup.view.start_ns),
        )?;
        Ok(sup)
    }
}

impl<H: Host> Supervisor<H> {
    /// The shell for a plan, on a host. Starts nothing.
    pub fn with_host(
        plan: RunPlan,
        host: H,
        term: Arc<AtomicBool>,
        watchdog_usec: Option<u64>,
    ) -> Result<Self> {
        let pid = host.own_pid();
        // Its pid in the high bits: an estimator left over from an earlier supervisor of the
        // deployment can never carry an id this one makes active.
        let instance_base = (u64::from(pid) << 16) + 1;
        let schedule = Schedule::new(
            u64::from(pid),
            instance_base,
            plan.controller.has_design(),
            plan.experiment,
        );
        let rows = plan
            .procs
            .iter()
            .map(|p| {
                Proc::new(
                    p.kind,
                    p.spec.clone(),
                    p.config_path.clone(),
                    plan.controller.clone(),
                )
            })
            .collect();
        let payload =
            PayloadMachine::new(&plan.cfg, plan.dep.adaptive, plan.controller.has_design())?;
        let now = host.now_ns();
        Ok(Supervisor {
            table: ProcTable {
                rows,
                ready_samples: plan.dep.ready_samples,
                next_instance: instance_base,
            },
            swaps: SwapManager::new(plan.criteria, plan.probation_samples, plan.period_ns()),
            monitors: Monitors {
                assurance: Assurance::new(plan.thresholds),
                fallbacks: Vec::new(),
            },
            foreign: Foreign::new(FOREIGN_KILL_AFTER_NS),
            payload,
            notify: Notify::new(watchdog_usec),
            view: LoopView {
                start_ns: now,
                last_tick_ns: now,
                ..LoopView::default()
            },
            schedule,
            plan,
            host,
            term,
        })
    }

    pub fn run_dir(&self) -> &Path {
        &self.plan.run_dir
    }

    pub fn config(&self) -> &RigConfig {
        &self.plan.cfg
    }

    /// The live view's URL, when the deployment serves one.
    pub fn live_view(&self) -> Option<String> {
        (!self.plan.dep.foxglove.is_empty()).then(|| format!("ws://{}", self.plan.dep.foxglove))
    }

    fn event(&mut self, kind: EventKind, text: &str) {
        if kind.is_failure() {
            tracing::warn!(event = kind.name(), "{text}")
        } else {
            tracing::info!(event = kind.name(), "{text}")
        }
        let ev = SupervisorEvent::new(self.host.now_ns(), kind, text);
        self.host.publish_event(&ev);
    }

    /// Performs what the schedule decided.
    fn perform(&mut self, actions: Vec<Action>) {
        for a in actions {
            match a {
                Action::Publish(st) => self.host.publish_state(&st),
                Action::Event(kind, text) => self.event(kind, &text),
            }
        }
    }

    /// Runs `f` on the schedule and performs its actions.
    fn with_schedule<R>(
        &mut self,
        f: impl FnOnce(&mut Schedule, &ProcTable, Option<&SensorSample>, u64, &mut Vec<Action>) -> R,
    ) -> R {
        let mut out = Vec::new();
        let last = self.view.last_sample;
        let now = self.host.now_ns();
        let r = f(
            &mut self.schedule,
            &self.table,
            last.as_ref(),
            now,
            &mut out,
        );
        self.perform(out);
        self.payload.follow_move(self.schedule.state());
        r
    }

    fn spawn(&mut self, i: usize) -> Result<()> {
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
            ProcessKind::RigSim => {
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
                self.view.recordings.push(file);
            }
            ProcessKind::Sensor | ProcessKind::Actuator => {}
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

    /// Launches every process, the loop clock last. Not real-time.
    pub fn launch(&mut self) -> Result<()> {
        let mut out = Vec::new();
        self.schedule.publish(self.host.now_ns(), &mut out);
        self.perform(out);
        for i in 0..self.table.rows.len() {
            if self.table.rows[i].kind == ProcessKind::Sensor {
                // Every subscriber is there for the first sample.
                let deadline = self.host.now_ns() + (CLOCK_WAIT_S * 1e9) as u64;
                while self.host.now_ns() < deadline {
                    self.drain_heartbeats();
                    if self.table.all_but_clock_up() {
                        break;
                    }
                    self.host.sleep(TICK);
                }
            }
            self.spawn(i)?;
        }
        Ok(())
    }

    fn drain_heartbeats(&mut self) {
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

    fn clean_dead_nodes(&mut self) {
        let cleaned = self.host.clean_dead_nodes();
        if cleaned > 0 {
            tracing::info!(cleaned, "removed the iceoryx2 resources of dead nodes");
        }
    }

    /// A process of row `i` exited or hung. Returns whether its row was removed.
    fn on_failure(&mut self, i: usize, why: String, failure: Failure) -> bool {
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

    fn reap(&mut self) {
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

    fn check_hangs(&mut self, stalled: bool) {
        let now = self.host.now_ns();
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

    fn restarts_due(&mut self) {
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

    fn active_controller(&self) -> &crate::sup::procs::ControllerChoice {
        self.table
            .estimator(self.schedule.active_instance())
            .map_or(&self.plan.controller, |p| &p.controller)
    }

    /// A swap to controller `c` (validated first), reason `reason`: its shadow started.
    fn start_swap(&mut self, c: &ControllerRef, reason: SwapReason) -> Reply {
        let refuse = |reason: String| Reply::Refused { reason };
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
            return refuse("no active estimator".into());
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
            return refuse(format!("starting the new instance: {e:#}"));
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
    fn perform_swaps(&mut self, actions: Vec<SwapAction>) {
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

    fn abort_swap(&mut self, why: &str) {
        let acts: Vec<_> = self.swaps.abort(why).into_iter().collect();
        self.perform_swaps(acts);
    }

    /// The monitors judged the applied loop unsafe: the trip's reaction, planned with the
    /// instance on probation (if it still runs): a bumpless swap back to it, the encoder-only
    /// PD, or the broken instance restarted.
    fn fall_back(&mut self, trip: Trip) {
        let now = self.host.now_ns();
        let from_instance = self.schedule.active_instance();
        let from_controller = self.active_controller().name.clone();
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
        let text = format!(
            "fallback: {from_controller} (instance {from_instance}) → {to}: {} ({}; detected in {:.0} ms)",
            trip.monitor, trip.reason, trip.detect_ms
        );
        self.event(EventKind::Fallback, &text);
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

    /// Looks for loop processes the supervisor did not launch; asks them to stop, then kills.
    fn foreign_tick(&mut self) {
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

    /// `rig inject`: a fault of the loop, where the deployment allows it.
    fn inject(&mut self, fault: &flexdamp_msg::operator::InjectedFault) -> Reply {
        if !self.plan.dep.fault_injection {
            return Reply::Refused {
                reason: "fault injection is off in this deployment (set fault_injection = true in its file)".into(),
            };
        }
        match crate::sup::operator::sensor_fault(fault, self.plan.cfg.torque_sensor.range_nm) {
            Some(Ok((kind, value, what))) => {
                self.sim_command(kind, value, &format!("fault injection: {what}"))
            }
            Some(Err(reason)) => Reply::Refused { reason },
            None => {
                let active = self.schedule.active_instance();
                let Some(pid) = self
                    .table
                    .estimator(active)
                    .filter(|p| p.alive)
                    .map(|p| p.pid)
                else {
                    return Reply::Refused {
                        reason: format!("no running active instance ({active}) to corrupt"),
                    };
                };
                let sent = self.host.signal(pid, Signal::Usr1);
                let text = format!("fault injection: instance {active}'s estimate corrupted (NaN)");
                self.event(EventKind::Operator, &text);
                outcome(match sent {
                    Ok(()) => Ok(text),
                    Err(_) => Err(format!("could not signal instance {active} (pid {pid})")),
                })
            }
        }
    }

    /// The samples into the payload machine; what it decides, performed.
    fn identify(&mut self, samples: &[SensorSample]) {
        let now = self.host.now_ns();
        for a in self.payload.on_samples(samples, now) {
            match a {
                PayloadAction::Publish(e) => self.host.publish_payload(&e),
                PayloadAction::Damp { why } => {
                    if self.schedule.mode_at(now) == RigMode::Pd {
                        self.with_schedule(|s, _, _, now, out| {
                            s.set_mode(RigMode::Damping, &why, now, out)
                        });
                    }
                }
                PayloadAction::ScheduleDesign { g, estimate } => {
                    if let Err(why) = self.schedule_payload_design(g, &estimate) {
                        self.event(
                            EventKind::Swap,
                            &format!(
                                "payload scheduling: the design for {g:.0} g was not swapped in: {why}"
                            ),
                        );
                        self.payload.schedule_failed(now);
                    }
                }
            }
        }
    }

    /// The deployment's preset designed for `g` grams, written to the run's folder and
    /// swapped in live (shadow, readiness, probation: the operator's path), reason "payload".
    fn schedule_payload_design(
        &mut self,
        g: f64,
        e: &flexdamp_msg::PayloadEstimate,
    ) -> Result<(), String> {
        let preset = self.plan.dep.controller.clone();
        let mut d = flexdamp_model::presets::preset_design_for_payload(&self.plan.cfg, &preset, g)
            .map_err(|e| format!("designing {preset} for {g:.0} g: {e}"))?;
        d.name = format!("{preset}@{g:.0}g");
        let path = self
            .plan
            .run_dir
            .join(format!("design-{preset}-{g:.0}g.bin"));
        d.save(&path).map_err(|e| e.to_string())?;
        self.event(
            EventKind::Swap,
            &format!(
                "payload scheduling: {:.0} g identified ({:.3} Hz, {:.0} % sure); the active design \
                 is made for {:.0} g: swapping to {}",
                e.added_mass_g,
                e.first_mode_hz,
                100.0 * e.confidence,
                self.payload.active_g(),
                d.name
            ),
        );
        match self.start_swap(
            &ControllerRef::Design(path.display().to_string()),
            SwapReason::Payload,
        ) {
            Reply::SwapStarted { .. } => Ok(()),
            Reply::Refused { reason } => Err(reason),
            other => Err(format!("unexpected answer {other:?}")),
        }
    }

    /// Feeds the monitors every sample and applied voltage since the last tick.
    fn assurance_tick(&mut self, samples: &[SensorSample]) {
        let mut statuses = Vec::new();
        self.host.statuses(&mut statuses);
        for st in statuses.iter().filter(|st| st.seq != 0) {
            self.monitors.assurance.on_applied(st.applied_v);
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

    /// Feeds the monitors and the swap manager the command stream; performs the swap's step.
    fn swap_tick(&mut self) {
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

    /// An operator's command for rig-sim: sent, recorded as an event, answered.
    fn sim_command(&mut self, kind: SimCommandKind, value: f64, done: &str) -> Reply {
        let sent = self.host.send_sim(&SimCommand {
            kind: kind as u32,
            _reserved: 0,
            value,
        });
        self.event(EventKind::Operator, done);
        outcome(sent.map(|()| done.to_string()).map_err(|e| e.0))
    }

    fn kill(&mut self, target: &flexdamp_msg::operator::ProcessTarget) -> Reply {
        let rows: Vec<_> = self
            .table
            .rows
            .iter()
            .map(|p| crate::sup::operator::KillCandidate {
                name: p.name(),
                instance: p.instance,
                running: p.alive,
            })
            .collect();
        let i =
            match crate::sup::operator::kill_target(target, &rows, self.schedule.active_instance())
            {
                Ok(i) => i,
                Err(reason) => return Reply::Refused { reason },
            };
        let pid = self.table.rows[i].pid;
        self.event(
            EventKind::Operator,
            &format!("operator: SIGKILL {target} (pid {pid})"),
        );
        let _ = self.host.signal(pid, Signal::Kill);
        Reply::Done {
            message: format!("SIGKILL sent to {target} (pid {pid})"),
        }
    }

    fn handle(&mut self, req: &Request) -> Reply {
        match req {
            Request::Status => Reply::Status(Box::new(self.status_report())),
            Request::Mode { mode } => {
                let mode = *mode;
                self.payload.mode_changed();
                outcome(self.with_schedule(|s, t, _, now, out| s.request_mode(mode, now, t, out)))
            }
            Request::Move {
                to_rad,
                duration_s,
                shaper,
            } => {
                let to = *to_rad;
                let choice = match self.payload.choose_move(*shaper, *duration_s) {
                    Ok(c) => c,
                    Err(reason) => return Reply::Refused { reason },
                };
                outcome(self.with_schedule(|s, table, last, now, out| {
                    s.request_move(
                        to,
                        choice.duration_s,
                        choice.shaper,
                        choice.damping_at_end,
                        now,
                        last,
                        table,
                        out,
                    )
                }))
            }
            Request::Impulse { impulse_ns } => match check_impulse(*impulse_ns) {
                Ok(v) => self.sim_command(
                    SimCommandKind::Strike,
                    v,
                    &format!("operator: impulse {v} N·s at the tip"),
                ),
                Err(reason) => Reply::Refused { reason },
            },
            Request::Payload { added_mass_g } => {
                let g = *added_mass_g;
                match crate::sup::operator::check_payload(g) {
                    Ok(kg) => {
                        // A restarted rig-sim comes back with it.
                        self.plan.dep.added_mass_g = g;
                        self.sim_command(
                            SimCommandKind::AddedMass,
                            kg,
                            &format!("operator: payload {g} g added to the simulated beam"),
                        )
                    }
                    Err(reason) => Reply::Refused { reason },
                }
            }
            Request::Kill { target } => self.kill(target),
            Request::InjectFault { fault } => self.inject(fault),
            Request::Swap { controller } => {
                self.event(EventKind::Operator, &format!("operator: swap {controller}"));
                let reply = self.start_swap(controller, SwapReason::Operator);
                if matches!(reply, Reply::SwapStarted { .. }) {
                    self.payload.operator_swapped();
                }
                reply
            }
            Request::Down => {
                self.event(EventKind::Operator, "operator: down");
                self.view.down_requested = true;
                Reply::Done {
                    message: "shutting down".into(),
                }
            }
        }
    }

    fn serve(&mut self) {
        for r in self.host.requests() {
            let reply = match r.request {
                Ok(req) => self.handle(&req),
                Err(reason) => Reply::Refused { reason },
            };
            self.host.reply(r.token, &reply);
        }
    }

    /// One tick of the shell: receive, let the machines decide, perform.
    pub fn tick(&mut self) -> Result<Flow> {
        let now = self.host.now_ns();
        let stalled = now.saturating_sub(self.view.last_tick_ns) as f64
            > self.plan.heartbeat_timeout_ns as f64 * STALL_FRACTION;
        self.view.last_tick_ns = now;
        self.drain_heartbeats();
        let mut samples = Vec::new();
        self.host.samples(&mut samples);
        self.identify(&samples);
        if let Some(s) = samples.last() {
            self.view.last_sample = Some(*s);
        }
        self.assurance_tick(&samples);
        self.foreign_tick();
        self.reap();
        self.check_hangs(stalled);
        self.restarts_due();
        self.swap_tick();
        let now = self.host.now_ns();
        if now.saturating_sub(self.schedule.state().t_published_ns) > STATE_EVERY_NS {
            let st = self.schedule.republish(now);
            self.perform(vec![Action::Publish(st)]);
        }
        self.with_schedule(|s, table, last, now, out| s.tick(now, last, table, out));
        let notices = self.notify.tick(now, self.schedule.mode_at(now));
        send_notices(&notices);
        self.serve();
        if self.term.load(Ordering::Relaxed) || self.view.down_requested {
            return Ok(Flow::Done);
        }
        if !self.plan.keep_running
            && self
                .schedule
                .experiment_t0_ns()
                .is_some_and(|t0| now >= t0 + self.plan.duration_ns)
        {
            return Ok(Flow::Done);
        }
        if !self.schedule.experiment_started()
            && now.saturating_sub(self.view.start_ns) > (BRING_UP_LIMIT_S * 1e9) as u64
        {
            bail!(
                "the deployment did not come up within {BRING_UP_LIMIT_S} s (see the logs in {})",
                self.plan.run_dir.display()
            );
        }
        Ok(Flow::Continue)
    }

    /// The supervisor's loop until the run is over (its duration, `rig down`, SIGTERM/SIGINT).
    pub fn run(&mut self) -> Result<()> {
        loop {
            self.host.sleep(TICK);
            if self.tick()? == Flow::Done {
                return Ok(());
            }
        }
    }

    fn stop(&mut self, kind: ProcessKind, grace_ms: u64) {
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

    /// Stops everything in order ([`crate::sup::shutdown::ORDER_BEFORE_RECORDER`]): OFF
    /// published, then actuator-proc first (its last act writes 0 V), the estimators, the
    /// loop clock, the rig, the recorder last (it records the others' last words); then the
    /// supervisor's own ports, dead nodes, and empty folders of the root path. Returns the
    /// files of the prefix that are still there.
    pub fn shutdown(&mut self) -> Vec<String> {
        send_notices(&self.notify.stopping());
        self.event(EventKind::Shutdown, "shutting down: actuator first");
        if self.schedule.mode_at(self.host.now_ns()) != RigMode::Off {
            self.with_schedule(|s, _, _, now, out| s.set_mode(RigMode::Off, "shutdown", now, out));
        }
        self.host.sleep(OFF_SETTLE);
        for kind in crate::sup::shutdown::ORDER_BEFORE_RECORDER {
            self.stop(kind, crate::sup::shutdown::GRACE_MS);
        }
        self.event(
            EventKind::Shutdown,
            "processes stopped; closing the recording",
        );
        self.host.sleep(LAST_WORDS);
        self.stop(
            ProcessKind::Recorder,
            crate::sup::shutdown::RECORDER_GRACE_MS,
        );
        self.host.close()
    }

    pub fn report(&self, leftover_files: Vec<String>) -> UpReport {
        UpReport {
            run_dir: self.plan.run_dir.display().to_string(),
            recordings: self
                .view
                .recordings
                .iter()
                .map(|p| p.display().to_string())
                .collect(),
            controller: self.plan.controller.name.clone(),
            added_mass_g: self.plan.dep.added_mass_g,
            transitions: self.schedule.transitions().to_vec(),
            restarts: self.table.rows.iter().map(|p| p.restarts).sum(),
            fallbacks: self.monitors.fallbacks.clone(),
            leftover_files,
        }
    }

    pub fn deployment(&self) -> &crate::deploy::Deployment {
        &self.plan.dep
    }
}
