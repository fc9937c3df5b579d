//! `rig up`: the supervisor. It launches the deployment's processes, reaps them (a death is
//! seen within one 2 ms tick), watches their heartbeats (a process silent for
//! `heartbeat_timeout_s` has failed: it is SIGKILLed), restarts a failed process with
//! exponential backoff up to `max_restarts`, and removes a dead process's iceoryx2 resources.
//! It owns the one truth about the rig — mode, active controller instance, moves — and
//! publishes it as [`SupervisorState`]; it answers the operator's requests; it shuts down in
//! order (actuator to 0 V first) and checks that nothing of its prefix is left.
//!
//! Not real-time: the supervisor allocates, logs and sleeps. The loop never waits for it: a
//! stalled supervisor delays a restart, never a sample.

use crate::deploy::{resolve, Deployment, ProcessSpec};
use crate::sup::assurance::{Assurance, Plan, Thresholds, Trip};
use crate::sup::operator::{
    active_ready_for_swap, check_impulse, kill_target, no_swap_in_progress, swap_installs_damping,
    KillCandidate,
};
use crate::sup::procs::{ControllerChoice, Failure, Proc, ProcState, ProcTable};
use crate::sup::schedule::{Action, ExperimentPlan, ProcessView, Schedule};
use crate::sup::swap::{Criteria, Retiring, Swap, SwapFailure, SwapStep, RETIRE_AFTER_SAMPLES};
use anyhow::{bail, Context, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_msg::operator::{
    ActiveController, ControllerRef, DeadlineMisses, FallbackRecord, LatencyUs, ProbationStatus,
    ProcessTarget, Reply, Request, StatusReport, SwapRecord,
};
use flexdamp_msg::{
    ActuatorStatus, ControlCommand, EventKind, Heartbeat, OperatorResponse, ProcessKind, RigMode,
    SensorSample, SimCommand, SupervisorEvent, SupervisorState,
};
use flexdamp_runtime::ipc::{self, names, publisher};
use flexdamp_runtime::launch::Launch;
use flexdamp_runtime::rt::now_ns;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Options of `rig up`.
#[derive(Debug, Clone, Default)]
pub struct UpOptions {
    pub config: Option<PathBuf>,
    /// Run this long after the move starts, then shut down (default: the experiment's length).
    pub duration_s: Option<f64>,
    pub keep_running: bool,
    pub json: bool,
    /// Overrides of the deployment (the tests' own prefix, say).
    pub rig_config: Option<PathBuf>,
    pub runs_dir: Option<PathBuf>,
    /// The loop rate (Hz), overriding the deployment's.
    pub rate_hz: Option<f64>,
    /// The live view's address, overriding the deployment's `foxglove`.
    pub foxglove: Option<recorder::live::LiveAddr>,
    /// The payload-aware rig for this run, whatever the deployment's `adaptive` says.
    pub adaptive: bool,
}

const TICK: std::time::Duration = std::time::Duration::from_millis(2);
/// How many of the newest transitions and swaps `rig status` carries.
const STATUS_TAIL: usize = 20;
/// The state is sent at least this often (ns), changed or not.
const STATE_EVERY_NS: u64 = 100_000_000;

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

struct Ipc {
    deployment: ipc::Domain,
    node: ipc::IpcNode,
    state_pub: ipc::Publisher<SupervisorState>,
    event_pub: ipc::Publisher<SupervisorEvent>,
    sim_pub: ipc::Publisher<SimCommand>,
    payload_pub: ipc::Publisher<flexdamp_msg::PayloadEstimate>,
    heartbeats: ipc::Subscriber<Heartbeat>,
    samples: ipc::Subscriber<SensorSample>,
    statuses: ipc::Subscriber<ActuatorStatus>,
    commands: ipc::Subscriber<ControlCommand>,
    server: ipc::OperatorServer,
}

/// The deployment's nodes are listed for foreign loop processes this often (a look at the
/// shared-memory node directory; not every tick).
const FOREIGN_EVERY_NS: u64 = 500_000_000;
/// A foreign loop process still there this long after its SIGTERM is killed.
const FOREIGN_KILL_AFTER_NS: u64 = 2_000_000_000;

/// A request's result as the operator's reply.
fn outcome(r: Result<String, String>) -> Reply {
    match r {
        Ok(message) => Reply::Done { message },
        Err(reason) => Reply::Refused { reason },
    }
}

/// The shell: it owns the processes and the IPC, feeds the pure machines (the
/// [`Schedule`], the [`Swap`], the process table's policies) with what it receives, and
/// performs what they decide.
pub struct Supervisor {
    dep: Deployment,
    cfg: RigConfig,
    run_dir: PathBuf,
    controller: ControllerChoice,
    ipc: Option<Ipc>,
    schedule: Schedule,
    table: ProcTable,
    swap: Option<Swap>,
    /// The instance a swap replaced: on probation in shadow until `from_seq`, then stopped.
    retiring: Option<Retiring>,
    assurance: Assurance,
    fallbacks: Vec<FallbackRecord>,
    foreign: crate::sup::foreign::Foreign,
    /// The deployment's nodes are listed this often (ns); `foreign_next_ns` is the next.
    foreign_next_ns: u64,
    probation_samples: u64,
    swaps: Vec<SwapRecord>,
    next_swap_id: u64,
    criteria: Criteria,
    next_instance: u64,
    last_sample: Option<SensorSample>,
    /// The online identification of the payload, fed every sample (off the loop: here).
    payload_id: flexdamp_sim::ident::PayloadIdentifier,
    payload: Option<flexdamp_msg::PayloadEstimate>,
    /// The payload-aware rig's decisions (deployment `adaptive`), and the move it last
    /// planned for.
    adaptive: Option<flexdamp_sim::adaptive::Adaptive>,
    adaptive_move_id: u64,
    recordings: Vec<PathBuf>,
    start_ns: u64,
    down_requested: bool,
    /// The loop rate from sensor-proc's heartbeats (EMA, Hz).
    sensor_rate_hz: f64,
    term: Arc<AtomicBool>,
    /// The systemd notify protocol (a no-op without `NOTIFY_SOCKET`).
    notify: crate::sup::notify::Notify,
}

/// Sends the notify protocol's decisions to systemd (`NOTIFY_SOCKET`); without the socket,
/// or if it is gone, nothing happens: the supervisor does not depend on a service manager.
fn send_notices(notices: &[crate::sup::notify::Notice]) {
    use crate::sup::notify::Notice;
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

fn binary_path(spec: &ProcessSpec) -> Result<PathBuf> {
    if spec.binary.contains('/') {
        return Ok(PathBuf::from(&spec.binary));
    }
    crate::launch::sibling(&spec.binary)
}

impl Supervisor {
    /// Reads the deployment, prepares the run folder and the IPC. Not real-time.
    pub fn new(opts: &UpOptions, term: Arc<AtomicBool>) -> Result<Self> {
        let mut dep = Deployment::load(opts.config.as_deref())?;
        if let Some(addr) = &opts.foxglove {
            dep.foxglove = addr.to_string();
        }
        if opts.adaptive {
            dep.adaptive = true;
            dep.validate()
                .map_err(|e| anyhow::anyhow!("rig up --adaptive: {e}"))?;
        }
        let base = opts
            .config
            .as_deref()
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        let cfg = match &opts.rig_config {
            Some(p) => {
                let mut d = dep.clone();
                d.rig_config = p.display().to_string();
                d.rig_config(&base)?
            }
            None => dep.rig_config(&base)?,
        };
        let mut cfg = cfg;
        if let Some(r) = opts.rate_hz {
            // The simulation steps at least as often as the loop samples.
            cfg.model.sample_rate_hz = r;
            if r.is_finite() {
                cfg.deployment.sim_rate_hz = cfg.deployment.sim_rate_hz.max(r);
            }
        }
        cfg.validate()?;
        let runs = opts
            .runs_dir
            .clone()
            .unwrap_or_else(|| resolve(&base, &dep.runs_dir));
        let controller = if dep.design.is_empty() {
            ControllerChoice {
                args: vec!["--controller".to_string(), dep.controller.clone()],
                name: dep.controller.clone(),
                has_design: dep.controller != "pd",
            }
        } else {
            let path = resolve(&base, &dep.design);
            // Refused here, before any process starts, with the cause named.
            let design = flexdamp_model::synthesis::ControllerDesign::load(&path)?;
            flexdamp_control::JointController::new(&cfg, Some(&design), dummy_move())
                .with_context(|| format!("refusing the design file {}", path.display()))?;
            ControllerChoice {
                args: vec!["--design".to_string(), path.display().to_string()],
                name: design.name.clone(),
                has_design: true,
            }
        };
        if dep.design.is_empty() && controller.has_design {
            // The preset is designed here once, so a preset that does not design is an error
            // now, not a crash loop of estimator-proc.
            flexdamp_sim::experiment::preset_design(&cfg, &dep.controller)
                .with_context(|| format!("designing the preset {}", dep.controller))?;
        }
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let run_dir = runs.join(format!(
            "{stamp}-{}{}",
            cfg.deployment.prefix,
            std::process::id()
        ));
        std::fs::create_dir_all(&run_dir)
            .with_context(|| format!("creating the run folder {}", run_dir.display()))?;
        let config_path = run_dir.join("rig.toml");
        std::fs::write(&config_path, cfg.to_toml())?;
        // Per-process configurations: the process's own file with the deployment's IPC and
        // rates, so that every process is in the same deployment on the same loop.
        let mut rows = Vec::new();
        for kind in ProcessKind::LAUNCH_ORDER {
            let name = kind.name();
            let spec = dep.spec(name).clone();
            let config_path = if spec.config.is_empty() {
                config_path.clone()
            } else {
                let mut own = RigConfig::load(&resolve(&base, &spec.config))?;
                own.deployment.prefix = cfg.deployment.prefix.clone();
                own.deployment.root_path = cfg.deployment.root_path.clone();
                own.model.sample_rate_hz = cfg.model.sample_rate_hz;
                own.deployment.sim_rate_hz = cfg.deployment.sim_rate_hz;
                own.validate()?;
                let p = run_dir.join(format!("{name}.toml"));
                std::fs::write(&p, own.to_toml())?;
                p
            };
            rows.push(Proc::new(kind, spec, config_path, controller.clone()));
        }
        let deployment = ipc::Domain::new(&cfg.deployment)?;
        deployment.clean_dead_nodes();
        let node = deployment.node("supervisor")?;
        let server = ipc::operator_server(&node).map_err(|e| {
            anyhow::anyhow!(
                "{e}: a supervisor already runs for deployment prefix {:?}",
                cfg.deployment.prefix
            )
        })?;
        let ipc = Ipc {
            state_pub: publisher::<SupervisorState>(&node, names::SUPERVISOR_STATE)?,
            event_pub: publisher::<SupervisorEvent>(&node, names::SUPERVISOR_EVENT)?,
            sim_pub: publisher::<SimCommand>(&node, names::SIM_COMMAND)?,
            payload_pub: publisher::<flexdamp_msg::PayloadEstimate>(&node, names::PAYLOAD)?,
            heartbeats: ipc::subscriber_with_buffer::<Heartbeat>(
                &node,
                names::HEARTBEAT,
                ipc::RECORDER_BUFFER,
            )?,
            samples: ipc::subscriber_with_buffer::<SensorSample>(
                &node,
                names::SENSOR,
                ipc::RECORDER_BUFFER,
            )?,
            statuses: ipc::subscriber_with_buffer::<ActuatorStatus>(
                &node,
                names::ACTUATOR,
                ipc::RECORDER_BUFFER,
            )?,
            commands: ipc::subscriber_with_buffer::<ControlCommand>(
                &node,
                names::COMMAND,
                ipc::RECORDER_BUFFER,
            )?,
            server,
            deployment,
            node,
        };
        let schedule = Schedule::new(
            u64::from(std::process::id()),
            instance_base(),
            controller.has_design,
            ExperimentPlan {
                move_angle_rad: cfg.pd.move_angle_deg.to_radians(),
                move_duration_s: cfg.pd.move_duration_s,
                hold_before_s: cfg.experiment.hold_before_s,
                damping_at_end: !dep.adaptive,
            },
        );
        let criteria = Criteria {
            ready_samples: dep.swap_ready_samples,
            innovation_ratio: dep.swap_innovation_ratio,
            innovation_floor: dep.swap_innovation_floor,
            max_request_v: dep.swap_request_limit_factor * cfg.voltage_limit_v(),
            timeout_ns: (dep.swap_timeout_s * 1e9) as u64,
        };
        let assurance = Assurance::new(Thresholds::for_rig(
            &dep.assurance,
            cfg.torque_sensor.noise_std_nm,
            cfg.torque_sensor.resolution_nm,
            cfg.torque_sensor.range_nm,
            cfg.voltage_limit_v(),
            cfg.model.sample_rate_hz,
        ));
        // What ran, for the recording's metadata and attachments (`recorder --run-info`): the
        // effective deployment beside the rig.toml already written.
        let deployment_path = run_dir.join("deployment.toml");
        std::fs::write(
            &deployment_path,
            toml::to_string_pretty(&dep).context("writing the run's deployment file")?,
        )?;
        let run_info = recorder::RunInfo {
            controller: controller.name.clone(),
            instance: schedule.active_instance(),
            added_mass_g: dep.added_mass_g,
            deployment_prefix: cfg.deployment.prefix.clone(),
            sample_rate_hz: cfg.model.sample_rate_hz,
            version: env!("CARGO_PKG_VERSION").to_string(),
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs_f64())
                .unwrap_or(0.0),
            started_monotonic_ns: now_ns(),
            attachments: vec![
                config_path.display().to_string(),
                deployment_path.display().to_string(),
            ],
        };
        std::fs::write(
            run_dir.join("run.json"),
            serde_json::to_string_pretty(&run_info)?,
        )?;
        let probation_samples = (dep.swap_probation_s * cfg.model.sample_rate_hz).round() as u64;
        let ident_cfg = flexdamp_sim::ident::IdentConfig::for_rig(
            cfg.model.sample_rate_hz,
            cfg.torque_sensor.noise_std_nm,
        );
        let payload_id = flexdamp_sim::ident::PayloadIdentifier::new(
            ident_cfg,
            flexdamp_model::payload::PayloadMap::new(&cfg, cfg.truth.modes, 1000.0, 5.0)?,
        );
        // The deployment's presets are made for the bare beam.
        let adaptive = dep.adaptive.then(|| {
            flexdamp_sim::adaptive::Adaptive::new(
                flexdamp_sim::adaptive::AdaptiveConfig::for_rig(&ident_cfg),
                0.0,
                dep.controller != "pd",
            )
        });
        Ok(Supervisor {
            criteria,
            table: ProcTable {
                rows,
                ready_samples: dep.ready_samples,
            },
            dep,
            cfg,
            run_dir,
            controller,
            ipc: Some(ipc),
            schedule,
            swap: None,
            retiring: None,
            assurance,
            fallbacks: Vec::new(),
            foreign: crate::sup::foreign::Foreign::new(FOREIGN_KILL_AFTER_NS),
            foreign_next_ns: 0,
            probation_samples,
            swaps: Vec::new(),
            next_swap_id: 1,
            next_instance: instance_base(),
            last_sample: None,
            payload_id,
            payload: None,
            adaptive,
            adaptive_move_id: 0,
            recordings: Vec::new(),
            start_ns: now_ns(),
            down_requested: false,
            sensor_rate_hz: 0.0,
            term,
            notify: crate::sup::notify::Notify::new({
                let mut usec = 0;
                sd_notify::watchdog_enabled(false, &mut usec).then_some(usec)
            }),
        })
    }

    fn ipc(&self) -> &Ipc {
        self.ipc.as_ref().expect("the IPC lives until shutdown")
    }

    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    pub fn config(&self) -> &RigConfig {
        &self.cfg
    }

    fn event(&self, kind: EventKind, text: &str) {
        if kind.is_failure() {
            tracing::warn!(event = kind.name(), "{text}")
        } else {
            tracing::info!(event = kind.name(), "{text}")
        }
        if let Some(ipc) = &self.ipc {
            let _ = ipc
                .event_pub
                .send_copy(SupervisorEvent::new(now_ns(), kind, text));
        }
    }

    /// Performs what a machine decided.
    fn perform(&self, actions: Vec<Action>) {
        for a in actions {
            match a {
                Action::Publish(st) => {
                    if let Some(ipc) = &self.ipc {
                        let _ = ipc.state_pub.send_copy(st);
                    }
                }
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
        let last = self.last_sample;
        let r = f(
            &mut self.schedule,
            &self.table,
            last.as_ref(),
            now_ns(),
            &mut out,
        );
        self.perform(out);
        self.adaptive_follow_move();
        r
    }

    /// A new move in the schedule: the adaptive rig watches for the ringing after its end.
    fn adaptive_follow_move(&mut self) {
        let st = *self.schedule.state();
        if st.move_id == self.adaptive_move_id {
            return;
        }
        self.adaptive_move_id = st.move_id;
        if let Some(a) = self.adaptive.as_mut() {
            a.move_started(st.move_t0_ns, st.move_end_ns());
        }
    }

    /// The adaptive rig's answer to a published estimate: damping once the ringing after a
    /// move is identified, and the damping design scheduled for the identified payload.
    fn adapt(&mut self, e: &flexdamp_msg::PayloadEstimate) {
        let now = now_ns();
        if let Some(step) = self.adaptive.as_mut().map(|a| a.on_estimate(now, e)) {
            self.act(now, step, e);
        }
    }

    /// The free-decay fit the adaptive rig asked for (None: it found none).
    fn adapt_decay(&mut self, decay: Option<&flexdamp_msg::PayloadEstimate>) {
        let now = now_ns();
        let Some(a) = self.adaptive.as_mut() else {
            return;
        };
        let step = a.on_decay(now, decay);
        if let Some(e) = a.estimate().copied() {
            self.act(now, step, &e);
        }
    }

    /// Performs the adaptive rig's decision on the estimate it took, `e`.
    fn act(
        &mut self,
        now: u64,
        step: flexdamp_sim::adaptive::Step,
        e: &flexdamp_msg::PayloadEstimate,
    ) {
        if step.damp && self.schedule.mode_at(now) == RigMode::Pd {
            let why = format!(
                "payload identified: {:.3} Hz, {:.0} g ({:.0} % sure)",
                e.first_mode_hz,
                e.added_mass_g,
                100.0 * e.confidence
            );
            self.with_schedule(|s, _, _, now, out| s.set_mode(RigMode::Damping, &why, now, out));
        }
        if let Some(g) = step.schedule_g {
            if let Err(why) = self.schedule_payload_design(g, e) {
                self.event(
                    EventKind::Swap,
                    &format!(
                        "payload scheduling: the design for {g:.0} g was not swapped in: {why}"
                    ),
                );
                if let Some(a) = self.adaptive.as_mut() {
                    a.on_swap(now, flexdamp_sim::adaptive::SwapOutcome::NotReady);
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
        let preset = self.dep.controller.clone();
        let mut d = flexdamp_sim::experiment::preset_design_for_payload(&self.cfg, &preset, g)
            .map_err(|e| format!("designing {preset} for {g:.0} g: {e}"))?;
        d.name = format!("{preset}@{g:.0}g");
        let path = self.run_dir.join(format!("design-{preset}-{g:.0}g.bin"));
        d.save(&path).map_err(|e| e.to_string())?;
        self.event(
            EventKind::Swap,
            &format!(
                "payload scheduling: {:.0} g identified ({:.3} Hz, {:.0} % sure); the active design \
                 is made for {:.0} g: swapping to {}",
                e.added_mass_g,
                e.first_mode_hz,
                100.0 * e.confidence,
                self.adaptive.as_ref().map_or(0.0, |a| a.active_g()),
                d.name
            ),
        );
        match self.start_swap(&ControllerRef::Design(path.display().to_string())) {
            Reply::SwapStarted { .. } => {
                if let Some(sw) = self.swap.as_mut() {
                    sw.reason = flexdamp_msg::operator::SwapReason::Payload;
                }
                Ok(())
            }
            Reply::Refused { reason } => Err(reason),
            other => Err(format!("unexpected answer {other:?}")),
        }
    }

    /// What became of a swap, for the adaptive rig: only its own scheduled ones count.
    fn adaptive_swap_outcome(
        &mut self,
        reason: flexdamp_msg::operator::SwapReason,
        outcome: flexdamp_sim::adaptive::SwapOutcome,
    ) {
        use flexdamp_msg::operator::SwapReason;
        let now = now_ns();
        if let Some(a) = self.adaptive.as_mut() {
            match (reason, outcome) {
                (SwapReason::Payload, o) => a.on_swap(now, o),
                (SwapReason::Fallback, flexdamp_sim::adaptive::SwapOutcome::Switched) => {
                    a.on_swap(now, flexdamp_sim::adaptive::SwapOutcome::RolledBack)
                }
                _ => {}
            }
        }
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
                instance = self.next_instance;
                self.next_instance += 1;
                args.extend(["--instance".into(), instance.to_string()]);
                args.extend(p.controller.args.iter().cloned());
                if self.dep.fault_injection {
                    args.push("--fault-injection".into());
                }
            }
            ProcessKind::RigSim => {
                args.extend([
                    "--added-mass-g".into(),
                    self.dep.added_mass_g.to_string(),
                    "--seed".into(),
                    self.dep.seed.to_string(),
                ]);
            }
            ProcessKind::Recorder => {
                let file = if self.recordings.is_empty() {
                    self.run_dir.join("recording.mcap")
                } else {
                    self.run_dir
                        .join(format!("recording-{}.mcap", self.recordings.len()))
                };
                args.extend(["--out".into(), file.display().to_string()]);
                args.extend([
                    "--run-info".into(),
                    self.run_dir.join("run.json").display().to_string(),
                ]);
                if !self.dep.foxglove.is_empty() {
                    args.extend(["--foxglove".into(), self.dep.foxglove.clone()]);
                }
                self.recordings.push(file);
            }
            ProcessKind::Sensor | ProcessKind::Actuator => {}
        }
        let p = &self.table.rows[i];
        let log = self.run_dir.join(format!("{name}-{}.log", p.spawned));
        let child = Launch::new(binary_path(&p.spec)?, log)
            .args(args)
            .supervised()
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        let p = &mut self.table.rows[i];
        p.started(child, instance, now_ns());
        let text = if instance > 0 {
            format!("{name} started, pid {}, instance {instance}", p.pid)
        } else {
            format!("{name} started, pid {}", p.pid)
        };
        self.event(EventKind::Started, &text);
        Ok(())
    }

    /// Launches every process, the loop clock last. Not real-time.
    pub fn launch(&mut self) -> Result<()> {
        let mut out = Vec::new();
        self.schedule.publish(now_ns(), &mut out);
        self.perform(out);
        for i in 0..self.table.rows.len() {
            if self.table.rows[i].kind == ProcessKind::Sensor {
                // Every subscriber is there for the first sample.
                let deadline = now_ns() + 3_000_000_000;
                while now_ns() < deadline {
                    self.drain_heartbeats();
                    if self.table.all_but_clock_up() {
                        break;
                    }
                    std::thread::sleep(TICK);
                }
            }
            self.spawn(i)?;
        }
        Ok(())
    }

    fn drain_heartbeats(&mut self) {
        let now = now_ns();
        let mut beats = Vec::new();
        if let Some(ipc) = &self.ipc {
            while let Ok(Some(h)) = ipc.heartbeats.receive() {
                beats.push(*h);
            }
        }
        let mut trip = None;
        for h in beats {
            if h.process == flexdamp_msg::process_kind::ESTIMATOR {
                let active = h.instance_id == self.schedule.active_instance();
                if let Some(t) =
                    self.assurance
                        .on_estimator_beat(h.instance_id, active, h.innovation, h.t_ns)
                {
                    trip = Some(t);
                }
            }
            let prev = self.table.on_heartbeat(&h, now);
            if let (Some(prev), Ok(ProcessKind::Sensor)) = (prev, ProcessKind::try_from(h.process))
            {
                self.sensor_rate_hz =
                    crate::sup::health::loop_rate_ema(self.sensor_rate_hz, &prev, &h);
            }
        }
        if let Some(t) = trip {
            self.fall_back(t);
        }
    }

    /// A process of row `i` exited or hung. Returns whether its row was removed.
    fn on_failure(&mut self, i: usize, why: String, failure: Failure) -> bool {
        let now = now_ns();
        let (event_kind, what) = match failure {
            Failure::Hung => (EventKind::Hung, "hung"),
            Failure::Exited => (EventKind::Exited, "exited"),
        };
        if self.table.rows[i].retired {
            // Replaced by a swap (or a swap abandoned) and stopped on purpose.
            let p = self.table.rows.remove(i);
            self.ipc().deployment.clean_dead_nodes();
            tracing::info!(
                "{} instance {} (pid {}) stopped: {why}",
                p.name(),
                p.instance,
                p.pid
            );
            return true;
        }
        let instance = self.table.rows[i].instance;
        let active = self.schedule.active_instance();
        let is_estimator = self.table.rows[i].kind == ProcessKind::Estimator;
        let swap_failure = self
            .swap
            .as_ref()
            .filter(|_| is_estimator)
            .and_then(|sw| sw.on_failure(instance, active));
        match swap_failure {
            Some(SwapFailure::ShadowLost) => {
                self.event(
                    event_kind,
                    &format!(
                        "estimator-proc instance {instance} (pid {}) {why}",
                        self.table.rows[i].pid
                    ),
                );
                self.table.rows.remove(i);
                self.ipc().deployment.clean_dead_nodes();
                self.abort_swap(format!("the new instance {what} before the switch ({why})"));
                return true;
            }
            Some(SwapFailure::ActiveLost) => {
                self.abort_swap("the active instance failed during the swap".into())
            }
            None => {}
        }
        let kind = {
            let p = &mut self.table.rows[i];
            p.exit = why.clone();
            p.child = None;
            p.kind
        };
        self.event(
            event_kind,
            &format!("{} (pid {}) {why}", kind.name(), self.table.rows[i].pid),
        );
        // Its iceoryx2 resources (ports, node files) are removed now, not at the next start.
        let cleaned = self.ipc().deployment.clean_dead_nodes();
        if cleaned > 0 {
            tracing::info!(cleaned, "removed the iceoryx2 resources of dead nodes");
        }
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
            let status = match self.table.rows[i].child.as_mut() {
                Some(c) => c.try_wait(),
                None => {
                    i += 1;
                    continue;
                }
            };
            if let Ok(Some(st)) = status {
                if self.on_failure(i, format!("exited: {st}"), Failure::Exited) {
                    // That entry is gone; the next one is at i now.
                    continue;
                }
            }
            i += 1;
        }
    }

    fn check_hangs(&mut self, stalled: bool) {
        let now = now_ns();
        if stalled {
            self.table.forgive_stall(now);
            return;
        }
        let timeout = (self.dep.heartbeat_timeout_s * 1e9) as u64;
        let start_timeout = (self.dep.start_timeout_s * 1e9) as u64;
        let mut i = 0;
        while i < self.table.rows.len() {
            if let Some(age_ms) = self.table.rows[i].silent_ms(now, timeout, start_timeout) {
                if let Some(c) = self.table.rows[i].child.as_mut() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
                let why = format!("made no progress for {age_ms} ms (no heartbeat): killed");
                if self.on_failure(i, why, Failure::Hung) {
                    continue;
                }
            }
            i += 1;
        }
    }

    fn restarts_due(&mut self) {
        let now = now_ns();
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

    fn active_controller_name(&self) -> String {
        self.table
            .estimator(self.schedule.active_instance())
            .map_or(self.controller.name.clone(), |p| p.controller.name.clone())
    }

    /// Validates the controller of a swap request before any process starts: the preset
    /// designs, or the design file loads, and either runs on this loop (shapes, finite, stable
    /// closed loop, sample rate).
    fn swap_controller(&self, c: &ControllerRef) -> Result<ControllerChoice, String> {
        let (args, design) = match c {
            ControllerRef::Preset(name) => {
                swap_installs_damping(c)?;
                let d = flexdamp_sim::experiment::preset_design(&self.cfg, name)
                    .map_err(|e| format!("preset {name:?}: {e}"))?;
                (vec!["--controller".to_string(), name.to_string()], d)
            }
            ControllerRef::Design(path) => {
                let d = flexdamp_model::synthesis::ControllerDesign::load(Path::new(path))
                    .map_err(|e| e.to_string())?;
                (vec!["--design".to_string(), path.to_string()], d)
            }
        };
        flexdamp_control::JointController::new(&self.cfg, Some(&design), dummy_move())
            .map_err(|e| format!("refused: {e}"))?;
        if self.dep.swap_model_check {
            // The model the running controller works on (it is proven on this rig), else the
            // rig's own model of the design's order; with neither, the monitors judge it live.
            let shape = design.model.ad.shape();
            let active = self
                .table
                .estimator(self.schedule.active_instance())
                .map_or(&self.controller, |p| &p.controller);
            let reference = self
                .controller_model(active)
                .filter(|m| m.ad.shape() == shape)
                .or_else(|| {
                    ["h2-tuned", "h2-paper"]
                        .iter()
                        .filter_map(|p| flexdamp_sim::experiment::preset_design(&self.cfg, p).ok())
                        .map(|d| d.model)
                        .find(|m| m.ad.shape() == shape)
                });
            if let Some(rig) = reference {
                let rho = design.spectral_radius_on(&rig).map_err(|e| e.to_string());
                crate::sup::operator::stabilizes_the_rig(&design.name, rho)?;
            }
        }
        Ok(ControllerChoice {
            args,
            name: design.name.clone(),
            has_design: true,
        })
    }

    /// The model a controller's estimator runs on: its preset's or its design file's.
    fn controller_model(
        &self,
        c: &ControllerChoice,
    ) -> Option<flexdamp_model::synthesis::DiscreteModel> {
        match c.args.as_slice() {
            [flag, name] if flag == "--controller" && name != "pd" => {
                flexdamp_sim::experiment::preset_design(&self.cfg, name)
                    .ok()
                    .map(|d| d.model)
            }
            [flag, path] if flag == "--design" => {
                flexdamp_model::synthesis::ControllerDesign::load(Path::new(path))
                    .ok()
                    .map(|d| d.model)
            }
            _ => None,
        }
    }

    fn start_swap(&mut self, c: &ControllerRef) -> Reply {
        let refuse = |reason: String| Reply::Refused { reason };
        if let Err(why) = no_swap_in_progress(self.swap.as_ref().map(|sw| (sw.id, sw.new_instance)))
        {
            return refuse(why);
        }
        let choice = match self.swap_controller(c) {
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
        // One swap at a time, one instance on probation at a time: a new swap ends it.
        if let Some(instance) = self.retiring.as_ref().map(|r| r.instance) {
            self.end_probation(instance);
        }
        let id = self.next_swap_id;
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
        self.next_swap_id += 1;
        let new = self.table.rows[i].instance;
        let from = self.active_controller_name();
        self.swap = Some(Swap::new(
            id,
            old,
            new,
            from.clone(),
            name.clone(),
            now_ns(),
        ));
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

    /// Stops the instance on probation (its time is up, or another swap starts).
    fn end_probation(&mut self, instance: u64) {
        self.retiring = None;
        if let Some(a) = self.adaptive.as_mut() {
            a.probation_over();
        }
        self.stop_retired(instance);
    }

    /// The monitors judged the applied loop unsafe: the trip's reaction, planned with the
    /// instance on probation (if it still runs): a bumpless swap back to it, the encoder-only
    /// PD, or the broken instance restarted.
    fn fall_back(&mut self, trip: Trip) {
        let now = now_ns();
        let from_instance = self.schedule.active_instance();
        let from_controller = self.active_controller_name();
        if let Some(sw) = self.swap.as_ref() {
            if sw.rollback {
                // Already falling back.
                return;
            }
            self.abort_swap(format!("the loop was judged unsafe ({})", trip.monitor));
        }
        let probation = self.retiring.as_ref().and_then(|r| {
            r.fallback_target(self.table.estimator(r.instance).is_some())
                .map(|(i, c)| (i, c.to_string()))
        });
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
                self.retiring = None;
                if let Some(p) = self.table.estimator_mut(instance) {
                    p.retired = false;
                }
                let id = self.next_swap_id;
                self.next_swap_id += 1;
                self.swap = Some(Swap::rollback(
                    id,
                    from_instance,
                    instance,
                    from_controller.clone(),
                    controller.clone(),
                    now,
                ));
                (controller, Some(instance))
            }
            Plan::Baseline => {
                self.with_schedule(|s, _, last, now, out| s.fall_to_baseline(&why, now, last, out));
                ("pd".to_string(), Some(from_instance))
            }
            Plan::Restart => {
                // Its loss holds the rig safe; the restarted instance takes the schedule on.
                if let Some(c) = self
                    .table
                    .estimator_mut(from_instance)
                    .and_then(|p| p.child.as_mut())
                {
                    let _ = c.kill();
                }
                ("restart".to_string(), None)
            }
        };
        let text = format!(
            "fallback: {from_controller} (instance {from_instance}) → {to}: {} ({}; detected in {:.0} ms)",
            trip.monitor, trip.reason, trip.detect_ms
        );
        self.event(EventKind::Fallback, &text);
        self.fallbacks.push(FallbackRecord {
            time_s: now.saturating_sub(self.start_ns) as f64 * 1e-9,
            from_controller,
            from_instance,
            to,
            to_instance,
            monitor: trip.monitor.to_string(),
            reason: trip.reason,
            detect_ms: trip.detect_ms,
        });
        self.assurance.rearm();
        // After a fallback the operator decides: the adaptive rig switches nothing on.
        if let Some(a) = self.adaptive.as_mut() {
            a.mode_changed();
        }
    }

    /// Looks for loop processes the supervisor did not launch; asks them to stop, then kills.
    fn foreign_tick(&mut self) {
        let now = now_ns();
        if now < self.foreign_next_ns {
            return;
        }
        self.foreign_next_ns = now + FOREIGN_EVERY_NS;
        let Some(ipc) = &self.ipc else { return };
        let nodes = ipc.deployment.alive_nodes(&ipc.node);
        let me = std::process::id();
        let table = &self.table;
        let actions = self.foreign.on_nodes(
            &nodes,
            |pid| pid == me || table.rows.iter().any(|p| p.pid == pid && p.child.is_some()),
            now,
        );
        for a in actions {
            use crate::sup::foreign::Action;
            let (node, pid, sig, what) = match &a {
                Action::Term { node, pid } => {
                    (node, *pid, rustix::process::Signal::TERM, "SIGTERM")
                }
                Action::Kill { node, pid } => {
                    (node, *pid, rustix::process::Signal::KILL, "SIGKILL")
                }
            };
            if let Some(p) = rustix::process::Pid::from_raw(pid as i32) {
                let _ = rustix::process::kill_process(p, sig);
            }
            let text = format!(
                "foreign process in the loop: node {node:?} (pid {pid}) was not launched by this supervisor: {what}"
            );
            self.event(EventKind::Foreign, &text);
        }
    }

    /// `rig inject`: a fault of the loop, where the deployment allows it.
    fn inject(&mut self, fault: &flexdamp_msg::operator::InjectedFault) -> Reply {
        use flexdamp_msg::operator::InjectedFault as F;
        use flexdamp_msg::sim_command;
        if !self.dep.fault_injection {
            return Reply::Refused {
                reason: "fault injection is off in this deployment (set fault_injection = true in its file)".into(),
            };
        }
        let (kind, value, what) = match *fault {
            F::TorqueSignFlip => (
                sim_command::TORQUE_SIGN_FLIP,
                0.0,
                "the wrist-torque channel's sign flipped".to_string(),
            ),
            F::TorqueStuck => (
                sim_command::TORQUE_STUCK,
                0.0,
                "the wrist-torque reading stuck".to_string(),
            ),
            F::TorqueBias { nm } => {
                if !(nm.is_finite() && nm.abs() <= 4.41) {
                    return Reply::Refused {
                        reason: format!(
                            "bias {nm} N·m: expected a finite value within the sensor's ±4.41 N·m"
                        ),
                    };
                }
                (
                    sim_command::TORQUE_BIAS,
                    nm,
                    format!("a {nm:+} N·m bias on the wrist torque"),
                )
            }
            F::ClearSensor => (
                sim_command::CLEAR_SENSOR_FAULTS,
                0.0,
                "the sensor faults cleared".to_string(),
            ),
            F::EstimatorState => {
                let active = self.schedule.active_instance();
                let Some(pid) = self.table.estimator(active).map(|p| p.pid) else {
                    return Reply::Refused {
                        reason: format!("no running active instance ({active}) to corrupt"),
                    };
                };
                let sent = rustix::process::Pid::from_raw(pid as i32)
                    .map(|p| rustix::process::kill_process(p, rustix::process::Signal::USR1));
                let text = format!("fault injection: instance {active}'s estimate corrupted (NaN)");
                self.event(EventKind::Operator, &text);
                return outcome(match sent {
                    Some(Ok(())) => Ok(text),
                    _ => Err(format!("could not signal instance {active} (pid {pid})")),
                });
            }
        };
        let sent = self.ipc().sim_pub.send_copy(SimCommand {
            kind,
            _reserved: 0,
            value,
        });
        let text = format!("fault injection: {what}");
        self.event(EventKind::Operator, &text);
        outcome(match sent {
            Ok(_) => Ok(text),
            Err(e) => Err(format!("could not reach rig-sim: {e:?}")),
        })
    }

    /// The samples into the payload identifier; a fit that counts is published. A hole in
    /// the sequence or an unusable sample restarts its window (its model spans consecutive
    /// samples); a torque at the sensor's full scale is left out of the fit, without a
    /// reset (a fast move with a heavy payload reaches it).
    fn identify(&mut self, samples: &[SensorSample]) {
        use flexdamp_msg::flags;
        let mut last = self.last_sample.map(|s| s.seq);
        for s in samples {
            let clipped_ok = s.flags & flags::TORQUE_SATURATED != 0
                && flexdamp_control::pipeline::angle_usable(s)
                && s.torque_nm.is_finite();
            let ok = flexdamp_control::pipeline::usable(s) || clipped_ok;
            match last {
                _ if !ok => self.payload_id.reset(),
                // Out of order or repeated: the model spans consecutive samples only.
                Some(l) if s.seq <= l => self.payload_id.reset(),
                // A few lost samples are bridged (or the window reset, for a long gap).
                Some(l) => {
                    self.payload_id
                        .bridge(s.seq - l - 1, s.t_sample_ns, s.angle_rad, s.torque_nm);
                }
                None => {}
            }
            last = Some(s.seq);
            if !ok {
                continue;
            }
            if let Some(e) =
                self.payload_id
                    .push_clipped(s.t_sample_ns, s.angle_rad, s.torque_nm, clipped_ok)
            {
                self.payload = Some(e);
                if let Some(ipc) = &self.ipc {
                    let _ = ipc.payload_pub.send_copy(e);
                }
            }
            // The adaptive rig judges every fit by its own window (the one published is the
            // best recent evidence, which may hide the fits after it).
            if let Some(fit) = self.payload_id.take_latest() {
                self.adapt(&fit);
            }
            // The free-decay fit when it is due, or that it found none (an ARX fit may be
            // held for it).
            if let Some(since) = self
                .adaptive
                .as_mut()
                .and_then(|a| a.decay_fit_due(s.t_sample_ns))
            {
                let decay = self.payload_id.decay_estimate(since);
                self.adapt_decay(decay.as_ref());
            }
        }
    }

    /// Feeds the monitors every sample and applied voltage since the last tick.
    fn assurance_tick(&mut self, samples: &[SensorSample]) {
        let mut applied = Vec::new();
        if let Some(ipc) = &self.ipc {
            while let Ok(Some(st)) = ipc.statuses.receive() {
                if st.seq != 0 {
                    applied.push(st.applied_v);
                }
            }
        }
        for v in applied {
            self.assurance.on_applied(v);
        }
        let mut trip = None;
        for s in samples {
            let st = self.schedule.state();
            let (mode, instance) = (st.mode_at(s.t_sample_ns), st.instance_at(s.seq));
            let tare = (st.tare_valid != 0).then_some(st.torque_tare_nm);
            if let Some(t) = self.assurance.on_sample(s, mode, instance, tare) {
                trip = Some(t);
            }
        }
        if let Some(t) = trip {
            self.fall_back(t);
        }
    }

    fn abort_swap(&mut self, why: String) {
        let Some(sw) = self.swap.take() else {
            return;
        };
        self.with_schedule(|s, _, _, now, out| s.cancel_instance_switch(now, out));
        if let Some(p) = self.table.estimator_mut(sw.new_instance) {
            p.retired = true;
            if let Some(c) = p.child.as_mut() {
                let _ = c.kill();
            }
        }
        self.event(
            EventKind::Swap,
            &format!("swap {} abandoned, nothing changed: {why}", sw.id),
        );
        self.swaps
            .push(sw.record(format!("abandoned: {why}"), None));
        self.adaptive_swap_outcome(sw.reason, flexdamp_sim::adaptive::SwapOutcome::NotReady);
    }

    /// Stops an estimator instance a swap replaced: demoted to SCHED_OTHER, so that its exit
    /// competes with no real-time process, then SIGTERM.
    fn stop_retired(&mut self, instance: u64) {
        let Some(pid) = self
            .table
            .estimator(instance)
            .and_then(|p| p.child.as_ref())
            .and_then(|c| rustix::process::Pid::from_raw(c.id() as i32))
        else {
            return;
        };
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: sched_setscheduler(2) on our own child's pid with a valid parameter block;
        // lowering a policy needs no privilege, and a failure leaves it as it was.
        unsafe {
            libc::sched_setscheduler(pid.as_raw_nonzero().get(), libc::SCHED_OTHER, &param);
        }
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
    }

    /// Feeds the swap's readiness from the command stream and performs its next step.
    fn swap_tick(&mut self) {
        let mut cmds = Vec::new();
        if let Some(ipc) = &self.ipc {
            while let Ok(Some(c)) = ipc.commands.receive() {
                cmds.push(*c);
            }
        }
        let mut trip = None;
        for c in &cmds {
            let st = self.schedule.state();
            let (mode, applied) = (st.mode_at(c.t_sample_ns), st.instance_at(c.seq));
            if let Some(t) = self.assurance.on_command(c, mode, applied) {
                trip = Some(t);
            }
        }
        if let Some(t) = trip {
            self.fall_back(t);
        }
        let crit = self.criteria;
        let newest_seq = self.last_sample.map(|s| s.seq);
        let period_ns = (1e9 / self.cfg.model.sample_rate_hz) as u64;
        if let Some(instance) = self
            .retiring
            .as_ref()
            .filter(|r| r.due(newest_seq))
            .map(|r| r.instance)
        {
            self.end_probation(instance);
        }
        let Some(sw) = self.swap.as_mut() else {
            return;
        };
        for c in &cmds {
            sw.on_command(c, &crit);
        }
        match sw.tick(newest_seq, now_ns(), &crit) {
            SwapStep::Wait => {}
            SwapStep::ScheduleSwitch { at_seq } => {
                let (id, new) = (sw.id, sw.new_instance);
                self.with_schedule(|s, _, _, now, out| {
                    s.schedule_instance_switch(new, at_seq, now, out)
                });
                self.event(
                    EventKind::Swap,
                    &format!("swap {id}: ready; instance {new} answers from sample {at_seq} on"),
                );
            }
            SwapStep::Commit { at_seq } => {
                let sw = self.swap.take().expect("swap in progress");
                let new = sw.new_instance;
                self.with_schedule(|s, _, _, now, out| s.commit_instance_switch(new, now, out));
                // The sample grid is global: sample `at` was taken at at × period.
                self.swaps
                    .push(sw.record("switched".into(), Some(at_seq * period_ns)));
                self.adaptive_swap_outcome(
                    sw.reason,
                    flexdamp_sim::adaptive::SwapOutcome::Switched,
                );
                // A fallback's bad instance is stopped; a swap's replaced one stays in shadow on
                // probation, so that a fallback to it is immediate. Either way not at once: the
                // old instance's exit (unmapping its locked memory) takes a core for
                // milliseconds, and at the same real-time priority as the new instance it would
                // delay the new instance's first commands. It is stopped at least 20 samples
                // later, demoted to normal scheduling first.
                let keep = if sw.rollback {
                    RETIRE_AFTER_SAMPLES
                } else {
                    self.probation_samples.max(RETIRE_AFTER_SAMPLES)
                };
                self.event(
                    EventKind::Swap,
                    &format!(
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
                );
                if let Some(p) = self.table.estimator_mut(sw.old_instance) {
                    p.retired = true;
                }
                self.retiring = Some(Retiring {
                    instance: sw.old_instance,
                    from_seq: at_seq + keep,
                    on_probation: (!sw.rollback).then(|| sw.from_controller.clone()),
                });
                self.assurance.rearm();
            }
            SwapStep::Abort(why) => self.abort_swap(why),
        }
    }

    /// An operator's command for rig-sim: sent, recorded as an event, answered.
    fn sim_command(&mut self, kind: u32, value: f64, event: &str, done: String) -> Reply {
        let sent = self.ipc().sim_pub.send_copy(SimCommand {
            kind,
            _reserved: 0,
            value,
        });
        self.event(EventKind::Operator, event);
        outcome(match sent {
            Ok(_) => Ok(done),
            Err(e) => Err(format!("could not reach rig-sim: {e:?}")),
        })
    }

    /// The live view's URL, when the deployment serves one.
    pub fn live_view(&self) -> Option<String> {
        (!self.dep.foxglove.is_empty()).then(|| format!("ws://{}", self.dep.foxglove))
    }

    fn status_report(&self) -> StatusReport {
        let now = now_ns();
        let actuator = self.table.heartbeat(ProcessKind::Actuator);
        let sensor = self.table.heartbeat(ProcessKind::Sensor);
        let st = self.schedule.state();
        let transitions = self.schedule.transitions();
        StatusReport {
            prefix: self.cfg.deployment.prefix.clone(),
            supervisor_pid: std::process::id(),
            uptime_s: now.saturating_sub(self.start_ns) as f64 * 1e-9,
            mode: st.mode_at(now),
            next_mode: (st.mode_switch_ns != 0).then(|| RigMode::from_wire(st.next_mode)),
            active_controller: ActiveController {
                instance_id: st.active_instance,
                controller: self.active_controller_name(),
            },
            pending_instance: self.schedule.pending_instance(),
            loop_rate_hz: self.sensor_rate_hz,
            added_mass_g: self.dep.added_mass_g,
            payload: self.payload.map(|e| flexdamp_msg::operator::PayloadStatus {
                first_mode_hz: e.first_mode_hz,
                damping_ratio: e.damping_ratio,
                added_mass_g: (e.mass_valid == 1).then_some(e.added_mass_g),
                confidence: e.confidence,
                updated_s: e.t_ns.saturating_sub(self.start_ns) as f64 * 1e-9,
            }),
            nominal_rate_hz: self.cfg.model.sample_rate_hz,
            latency_us: LatencyUs {
                p50: actuator.latency_p50_ns as f64 / 1e3,
                p99: actuator.latency_p99_ns as f64 / 1e3,
                max: actuator.latency_max_ns as f64 / 1e3,
            },
            deadline_misses: DeadlineMisses {
                sensor_missed_periods: sensor.missed,
                actuator_safe_actions: actuator.missed,
                refused_commands: actuator.refused,
            },
            setpoint_deg: st.move_to_rad.to_degrees(),
            processes: self.table.rows.iter().map(|p| p.status(now)).collect(),
            transitions_total: transitions.len(),
            transitions: transitions[transitions.len().saturating_sub(STATUS_TAIL)..].to_vec(),
            swap: self.swap.as_ref().map(|sw| sw.status(now)),
            swaps_total: self.swaps.len(),
            swaps: self.swaps[self.swaps.len().saturating_sub(STATUS_TAIL)..].to_vec(),
            probation: self.retiring.as_ref().and_then(|r| {
                Some(ProbationStatus {
                    instance: r.instance,
                    controller: r.on_probation.clone()?,
                    samples_left: r
                        .from_seq
                        .saturating_sub(self.last_sample.map_or(0, |s| s.seq)),
                })
            }),
            foreign: self
                .foreign
                .seen
                .iter()
                .map(|(pid, f)| flexdamp_msg::operator::ForeignNode {
                    node: f.node.clone(),
                    pid: *pid,
                    seen_s: f.first_ns.saturating_sub(self.start_ns) as f64 * 1e-9,
                    action: if f.killed { "sigkill" } else { "sigterm" }.to_string(),
                })
                .collect(),
            fallbacks_total: self.fallbacks.len(),
            fallbacks: self.fallbacks[self.fallbacks.len().saturating_sub(STATUS_TAIL)..].to_vec(),
            recording: self.recordings.last().map(|p| p.display().to_string()),
            live_view: self.live_view(),
            run_dir: self.run_dir.display().to_string(),
        }
    }

    fn kill(&mut self, target: &ProcessTarget) -> Reply {
        let rows: Vec<_> = self
            .table
            .rows
            .iter()
            .map(|p| KillCandidate {
                name: p.name(),
                instance: p.instance,
                running: p.child.is_some(),
            })
            .collect();
        let i = match kill_target(target, &rows, self.schedule.active_instance()) {
            Ok(i) => i,
            Err(reason) => return Reply::Refused { reason },
        };
        let pid = self.table.rows[i].pid;
        self.event(
            EventKind::Operator,
            &format!("operator: SIGKILL {target} (pid {pid})"),
        );
        if let Some(c) = self.table.rows[i].child.as_mut() {
            let _ = c.kill();
        }
        Reply::Done {
            message: format!("SIGKILL sent to {target} (pid {pid})"),
        }
    }

    fn handle(&mut self, req: &Request) -> Reply {
        match req {
            Request::Status => Reply::Status(Box::new(self.status_report())),
            Request::Mode { mode } => {
                let mode = *mode;
                if let Some(a) = self.adaptive.as_mut() {
                    a.mode_changed();
                }
                outcome(self.with_schedule(|s, t, _, now, out| s.request_mode(mode, now, t, out)))
            }
            Request::Move {
                to_rad,
                duration_s,
                shaper,
            } => {
                let to = *to_rad;
                // The adaptive rig shapes an unshaped request itself (for the estimate it
                // took, its base sped up to the requested peak speed) and holds PD at its
                // end; an explicit shaper is the operator's, with the requested base.
                let (shaper, t, damping_at_end) = match (self.adaptive.as_ref(), *shaper) {
                    (Some(a), flexdamp_msg::ShaperKind::None) => {
                        let plan = a.plan_move(*duration_s);
                        (plan.shaper, plan.duration_s, false)
                    }
                    (a, kind) => {
                        match crate::sup::operator::shaper_for(kind, self.payload.as_ref()) {
                            Ok(s) => (s, *duration_s, a.is_none()),
                            Err(reason) => return Reply::Refused { reason },
                        }
                    }
                };
                outcome(self.with_schedule(|s, table, last, now, out| {
                    s.request_move(to, t, shaper, damping_at_end, now, last, table, out)
                }))
            }
            Request::Impulse { impulse_ns } => {
                let v = match check_impulse(*impulse_ns) {
                    Ok(v) => v,
                    Err(reason) => return Reply::Refused { reason },
                };
                self.sim_command(
                    flexdamp_msg::sim_command::STRIKE,
                    v,
                    &format!("operator: impulse {v} N·s at the tip"),
                    format!("struck the tip with {v} N·s"),
                )
            }
            Request::Payload { added_mass_g } => {
                let g = *added_mass_g;
                let kg = match crate::sup::operator::check_payload(g) {
                    Ok(kg) => kg,
                    Err(reason) => return Reply::Refused { reason },
                };
                // A restarted rig-sim comes back with it.
                self.dep.added_mass_g = g;
                self.sim_command(
                    flexdamp_msg::sim_command::ADDED_MASS,
                    kg,
                    &format!("operator: payload {g} g added to the simulated beam"),
                    format!("the simulated rig now carries {g} g"),
                )
            }
            Request::Kill { target } => self.kill(target),
            Request::InjectFault { fault } => self.inject(fault),
            Request::Swap { controller } => {
                self.event(EventKind::Operator, &format!("operator: swap {controller}"));
                let reply = self.start_swap(controller);
                if matches!(reply, Reply::SwapStarted { .. }) {
                    // The presets are made for the bare beam; the operator's choice stands
                    // until the identification settles elsewhere.
                    if let Some(a) = self.adaptive.as_mut() {
                        a.set_active(0.0);
                    }
                }
                reply
            }
            Request::Down => {
                self.event(EventKind::Operator, "operator: down");
                self.down_requested = true;
                Reply::Done {
                    message: "shutting down".into(),
                }
            }
        }
    }

    fn serve(&mut self) {
        let mut requests = Vec::new();
        if let Some(ipc) = &self.ipc {
            while let Ok(Some(r)) = ipc.server.receive() {
                requests.push(r);
            }
        }
        for r in requests {
            let reply = match r.request() {
                Ok(req) => self.handle(&req),
                Err(e) => Reply::Refused {
                    reason: format!("cannot read the request: {e}"),
                },
            };
            let _ = r.send_copy(OperatorResponse::new(&reply));
        }
    }

    /// The supervisor's loop until the run is over (its duration, `rig down`, SIGTERM/SIGINT).
    pub fn run(&mut self, opts: &UpOptions) -> Result<()> {
        let duration_ns = opts
            .duration_s
            .map(|d| (d * 1e9) as u64)
            .unwrap_or((self.cfg.experiment.duration_s * 1e9) as u64);
        let mut last_tick = now_ns();
        loop {
            std::thread::sleep(TICK);
            let now = now_ns();
            let stalled =
                now.saturating_sub(last_tick) as f64 * 1e-9 > self.dep.heartbeat_timeout_s * 0.5;
            last_tick = now;
            self.drain_heartbeats();
            let mut samples = Vec::new();
            if let Some(ipc) = &self.ipc {
                while let Ok(Some(s)) = ipc.samples.receive() {
                    samples.push(*s);
                }
            }
            self.identify(&samples);
            if let Some(s) = samples.last() {
                self.last_sample = Some(*s);
            }
            self.assurance_tick(&samples);
            self.foreign_tick();
            self.reap();
            self.check_hangs(stalled);
            self.restarts_due();
            self.swap_tick();
            if now.saturating_sub(self.schedule.state().t_published_ns) > STATE_EVERY_NS {
                let st = self.schedule.republish(now_ns());
                self.perform(vec![Action::Publish(st)]);
            }
            self.with_schedule(|s, table, last, now, out| s.tick(now, last, table, out));
            let notices = self.notify.tick(now, self.schedule.mode_at(now));
            send_notices(&notices);
            self.serve();
            if self.term.load(Ordering::Relaxed) || self.down_requested {
                break;
            }
            if !opts.keep_running
                && self
                    .schedule
                    .experiment_t0_ns()
                    .is_some_and(|t0| now >= t0 + duration_ns)
            {
                break;
            }
            if !self.schedule.experiment_started()
                && now.saturating_sub(self.start_ns) > 20_000_000_000
            {
                bail!(
                    "the deployment did not come up within 20 s (see the logs in {})",
                    self.run_dir.display()
                );
            }
        }
        Ok(())
    }

    fn stop(&mut self, kind: ProcessKind, grace_ms: u64) {
        for p in self.table.rows.iter_mut().filter(|p| p.kind == kind) {
            if let Some(c) = p.child.take() {
                let _ = crate::sup::shutdown::terminate(c, grace_ms, TICK);
            }
            p.state = ProcState::Stopped;
        }
    }

    /// Stops everything in order ([`crate::sup::shutdown::ORDER`]): OFF published, then
    /// actuator-proc first (its last act writes 0 V), the estimators, the loop clock, the
    /// rig, the recorder last (it records the others' last words); then the supervisor's own
    /// ports, dead nodes, and empty folders of the root path. Returns the files of the prefix
    /// that are still there.
    pub fn shutdown(&mut self) -> Vec<String> {
        send_notices(&self.notify.stopping());
        self.event(EventKind::Shutdown, "shutting down: actuator first");
        if self.schedule.mode_at(now_ns()) != RigMode::Off {
            self.with_schedule(|s, _, _, now, out| s.set_mode(RigMode::Off, "shutdown", now, out));
        }
        // OFF puts the DAC at 0 V from the next sample; meanwhile the recorder takes in what
        // the actuator published so far (what a stopping publisher has not yet delivered is
        // lost with it).
        std::thread::sleep(std::time::Duration::from_millis(50));
        for kind in crate::sup::shutdown::ORDER_BEFORE_RECORDER {
            self.stop(kind, crate::sup::shutdown::GRACE_MS);
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
        self.event(
            EventKind::Shutdown,
            "processes stopped; closing the recording",
        );
        std::thread::sleep(std::time::Duration::from_millis(30));
        self.stop(
            ProcessKind::Recorder,
            crate::sup::shutdown::RECORDER_GRACE_MS,
        );
        let ipc = self.ipc.take();
        let deployment = ipc.map(|i| {
            let Ipc {
                deployment,
                node: _node,
                ..
            } = i;
            // While our own node still exists: listing nodes with none left would create the
            // deployment's management files again.
            deployment.clean_dead_nodes();
            let swept = deployment.sweep_stale_services(&_node);
            if swept > 0 {
                tracing::info!(
                    swept,
                    "removed services that processes killed mid-cleanup left"
                );
            }
            deployment
        });
        deployment
            .map(|d| {
                d.remove_global_segment_after_shutdown();
                crate::cleanup::remove_and_list(&d)
            })
            .unwrap_or_default()
    }

    pub fn report(&self, leftover_files: Vec<String>) -> UpReport {
        UpReport {
            run_dir: self.run_dir.display().to_string(),
            recordings: self
                .recordings
                .iter()
                .map(|p| p.display().to_string())
                .collect(),
            controller: self.controller.name.clone(),
            added_mass_g: self.dep.added_mass_g,
            transitions: self.schedule.transitions().to_vec(),
            restarts: self.table.rows.iter().map(|p| p.restarts).sum(),
            fallbacks: self.fallbacks.clone(),
            leftover_files,
        }
    }

    pub fn deployment(&self) -> &Deployment {
        &self.dep
    }
}

/// The first instance id of this supervisor: its pid in the high bits, so that an estimator
/// left over from an earlier supervisor of the deployment can never carry an id this one
/// makes active.
fn instance_base() -> u64 {
    (u64::from(std::process::id()) << 16) + 1
}

fn dummy_move() -> flexdamp_control::CubicMove {
    flexdamp_control::CubicMove {
        start_rad: 0.0,
        end_rad: 0.0,
        t0_s: 0.0,
        duration_s: 1.0,
    }
}
