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

mod adopt;
mod operator;
mod procs;
mod status;
mod swaps;
#[cfg(test)]
mod tests;

use crate::host::IpcHost;
use crate::sup::assurance::Assurance;
use crate::sup::foreign::Foreign;
use crate::sup::host::Host;
use crate::sup::notify::{Notice, Notify};
use crate::sup::payload::PayloadMachine;
use crate::sup::plan::{RunPlan, BRING_UP_LIMIT_S, CLOCK_WAIT_S, STALL_FRACTION};
use crate::sup::procs::{Proc, ProcTable};
use crate::sup::schedule::{Action, Schedule};
use crate::sup::swaps::SwapManager;
use anyhow::{bail, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_msg::operator::{FallbackRecord, Refusal, Reply};
use flexdamp_msg::{EventKind, ProcessKind, RigMode, SensorSample, SupervisorEvent};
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
    /// The run's folder.
    pub run_dir: String,
    /// The recording files of the run, in order (`recording.mcap`, `recording-1.mcap`, …).
    pub recordings: Vec<String>,
    /// The controller the run started with.
    pub controller: String,
    /// The simulated rig's added mass (g).
    pub added_mass_g: f64,
    /// The mode transitions, in words, in order.
    pub transitions: Vec<String>,
    /// Restarts of failed processes over the run.
    pub restarts: u32,
    /// The runtime monitors' fallbacks over the run: on a good run, false alarms.
    pub fallbacks: Vec<FallbackRecord>,
    /// Files of the deployment left in shared memory or on disk after the shutdown (none on a
    /// clean run).
    pub leftover_files: Vec<String>,
}

/// A request's result as the operator's reply.
fn outcome(r: Result<String, Refusal>) -> Reply {
    match r {
        Ok(message) => Reply::Done { message },
        Err(refusal) => Reply::Refused(refusal),
    }
}

/// The runtime monitors and what they did.
struct Monitors {
    assurance: Assurance,
    fallbacks: Vec<FallbackRecord>,
    reengage: crate::sup::reengage::Reengage,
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
    /// The EtherCAT bridge's newest status, and the supervisor's time it came at (ns).
    bus: Option<(flexdamp_msg::BusStatus, u64)>,
    /// The recorder's live view's newest status, and the supervisor's time it came at (ns).
    live: Option<(flexdamp_msg::LiveViewStatus, u64)>,
}

/// Whether the run goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// The run goes on.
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
    takeover: crate::sup::adopt::Takeover,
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
        mut plan: RunPlan,
        mut host: H,
        term: Arc<AtomicBool>,
        watchdog_usec: Option<u64>,
    ) -> Result<Self> {
        let pid = host.own_pid();
        // A predecessor's loop may still run: adopt it, clean it, or start fresh.
        let live: Vec<(String, u32)> = host
            .alive_nodes()
            .into_iter()
            .filter(|(_, p)| *p != pid)
            .collect();
        plan.bring_up =
            crate::sup::adopt::decide(host.read_record(), &plan.cfg.deployment.prefix, &live);
        if let crate::sup::adopt::BringUp::Adopt(a) = &plan.bring_up {
            let dir = a.record.run_dir.clone();
            plan.rebase(&dir);
        }
        // Its pid in the high bits: an estimator left over from an earlier supervisor of the
        // deployment can never carry an id this one makes active.
        let instance_base = (u64::from(pid) << 16) + 1;
        let payload =
            PayloadMachine::new(&plan.cfg, plan.dep.adaptive, plan.controller.has_design())?;
        // The start's move too is the adaptive rig's to plan (it knows no payload yet: the
        // payload band's shaper), as offline.
        let mut experiment = plan.experiment;
        if plan.dep.adaptive {
            // (An unshaped request is never refused.)
            if let Ok(choice) =
                payload.choose_move(flexdamp_msg::ShaperKind::None, experiment.move_duration_s)
            {
                experiment.shaper = choice.shaper;
                experiment.move_duration_s = choice.duration_s;
            }
        }
        let mut schedule = Schedule::new(
            u64::from(pid),
            instance_base,
            plan.controller.has_design(),
            experiment,
        );
        let (hold_ns, innovation_limit) = plan.orphan_policy();
        schedule.set_orphan_policy(hold_ns, innovation_limit);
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
                reengage: crate::sup::reengage::Reengage::new(plan.reengage_config()),
            },
            foreign: match plan.cfg.deployment.io {
                flexdamp_model::config::RigIoKind::Sim => Foreign::new(FOREIGN_KILL_AFTER_NS),
                flexdamp_model::config::RigIoKind::Ethercat { .. } => {
                    Foreign::on_a_bus(FOREIGN_KILL_AFTER_NS)
                }
            },
            payload,
            notify: Notify::new(watchdog_usec),
            view: LoopView {
                start_ns: now,
                last_tick_ns: now,
                ..LoopView::default()
            },
            takeover: crate::sup::adopt::Takeover::default(),
            schedule,
            plan,
            host,
            term,
        })
    }

    /// The run's folder.
    pub fn run_dir(&self) -> &Path {
        &self.plan.run_dir
    }

    /// The rig configuration every process runs with.
    pub fn config(&self) -> &RigConfig {
        &self.plan.cfg
    }

    /// The live view's URL, when the deployment serves one.
    pub fn live_view(&self) -> Option<String> {
        (!self.plan.dep.foxglove.is_empty()).then(|| format!("ws://{}", self.plan.dep.foxglove))
    }

    /// The recorder's newest live-view status: its clients of each protocol.
    fn live_view_tick(&mut self) {
        let mut statuses = Vec::new();
        self.host.live_view(&mut statuses);
        if let Some(newest) = statuses.last().copied() {
            self.view.live = Some((newest, self.host.now_ns()));
        }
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

    /// Brings the deployment up as the plan says: adopts a predecessor's running loop, or
    /// stops what is left of one and launches, or launches. Not real-time.
    pub fn launch(&mut self) -> Result<()> {
        use crate::sup::adopt::BringUp;
        match std::mem::replace(&mut self.plan.bring_up, BringUp::Fresh { note: None }) {
            BringUp::Adopt(a) => {
                let r = self.adopt(*a);
                self.keep_record();
                return r;
            }
            BringUp::CleanFirst { stop, why } => self.clean_first(&stop, &why),
            BringUp::Fresh { note: Some(note) } => tracing::info!("starting fresh: {note}"),
            BringUp::Fresh { note: None } => {}
        }
        self.launch_fresh()?;
        self.keep_record();
        Ok(())
    }

    /// Launches every process, the loop clock last.
    fn launch_fresh(&mut self) -> Result<()> {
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

    /// One tick of the shell: receive, let the machines decide, perform.
    pub fn tick(&mut self) -> Result<Flow> {
        let now = self.host.now_ns();
        let stalled = now.saturating_sub(self.view.last_tick_ns) as f64
            > self.plan.heartbeat_timeout_ns as f64 * STALL_FRACTION;
        self.view.last_tick_ns = now;
        self.drain_heartbeats();
        let mut samples = Vec::new();
        self.host.samples(&mut samples);
        // Only new samples count, as in the loop's stages (a rogue copy is none).
        let mut newest = self.view.last_sample.map(|s| (s.seq, s.t_sample_ns));
        samples.retain(|s| {
            let new = flexdamp_control::pipeline::is_newer(s, newest);
            if new {
                newest = Some((s.seq, s.t_sample_ns));
            }
            new
        });
        self.identify(&samples);
        if let Some(s) = samples.last() {
            self.view.last_sample = Some(*s);
        }
        self.assurance_tick(&samples);
        self.bus_tick();
        self.live_view_tick();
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
        self.keep_record();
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

    /// Stops everything in order ([`crate::sup::shutdown::ORDER_BEFORE_RECORDER`]): OFF
    /// published, then actuator-proc first (its last act writes 0 V), the estimators, the
    /// loop clock, the rig, the recorder last (it records the others' last words); then the
    /// supervisor's own ports, dead nodes, and empty folders of the root path. Returns the
    /// files of the prefix that are still there.
    pub fn shutdown(&mut self) -> Vec<String> {
        send_notices(&self.notify.stopping());
        // Nothing is left to adopt: a successor starts fresh.
        self.host.remove_record();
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

    /// The run's report, with the files the shutdown left behind.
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

    /// The effective deployment.
    pub fn deployment(&self) -> &crate::deploy::Deployment {
        &self.plan.dep
    }
}
