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

use crate::deploy::{resolve, Deployment, ProcessSpec, Restart, PROCESSES};
use crate::swap::{Criteria, Swap, SwapRecord};
use anyhow::{bail, Context, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_msg::{
    event_kind, process_kind, request_kind, ControlCommand, Heartbeat, OperatorRequest,
    OperatorResponse, RigMode, SensorSample, SimCommand, SupervisorEvent, SupervisorState,
};
use flexdamp_runtime::ipc::{self, names, publisher, subscriber};
use flexdamp_runtime::rt::now_ns;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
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
}

const TICK: std::time::Duration = std::time::Duration::from_millis(2);
/// How many of the newest transitions and swaps `rig status` carries.
const STATUS_TAIL: usize = 20;
/// Duration of the move that brings the joint back after a rig restart (s).
const REHOME_S: f64 = 1.0;
/// The state is sent at least this often (ns), changed or not.
const STATE_EVERY_NS: u64 = 100_000_000;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ProcState {
    Running,
    /// Waiting for its restart at this instant (ns).
    Backoff(u64),
    /// Restarts exhausted, or policy "never".
    Failed,
    Stopped,
}

impl ProcState {
    fn name(self) -> &'static str {
        match self {
            ProcState::Running => "running",
            ProcState::Backoff(_) => "restarting",
            ProcState::Failed => "failed",
            ProcState::Stopped => "stopped",
        }
    }
}

struct Proc {
    name: &'static str,
    spec: ProcessSpec,
    config_path: PathBuf,
    child: Option<Child>,
    pid: u32,
    instance: u64,
    started_ns: u64,
    /// Supervisor time of the last heartbeat (0 = none yet from this incarnation).
    last_beat_ns: u64,
    last_hb: Heartbeat,
    restarts: u32,
    spawned: u32,
    state: ProcState,
    exit: String,
    /// estimator-proc: its controller (`--controller X` or `--design F`), name, and whether
    /// it has a damping design.
    controller_args: Vec<String>,
    controller_name: String,
    has_design: bool,
    /// Stopped on purpose (replaced by a swap): its exit is not a failure.
    retired: bool,
}

impl Proc {
    /// A process not started yet; `controller` = (arguments, name, has a damping design),
    /// used by estimator-proc only.
    fn new(
        name: &'static str,
        spec: ProcessSpec,
        config_path: PathBuf,
        controller: (Vec<String>, String, bool),
    ) -> Self {
        let (controller_args, controller_name, has_design) = controller;
        Proc {
            name,
            spec,
            config_path,
            child: None,
            pid: 0,
            instance: 0,
            started_ns: 0,
            last_beat_ns: 0,
            last_hb: Heartbeat::default(),
            restarts: 0,
            spawned: 0,
            state: ProcState::Stopped,
            exit: String::new(),
            controller_args,
            controller_name,
            has_design,
            retired: false,
        }
    }
}

/// What `rig up` measured, for its report.
#[derive(Debug, Clone, serde::Serialize)]
pub struct UpReport {
    pub run_dir: String,
    pub recordings: Vec<String>,
    pub controller: String,
    pub added_mass_g: f64,
    pub transitions: Vec<String>,
    pub restarts: u32,
    pub leftover_files: Vec<String>,
}

struct Ipc {
    deployment: ipc::Deployment,
    _node: ipc::IpcNode,
    state_pub: ipc::Publisher<SupervisorState>,
    event_pub: ipc::Publisher<SupervisorEvent>,
    sim_pub: ipc::Publisher<SimCommand>,
    heartbeats: ipc::Subscriber<Heartbeat>,
    samples: ipc::Subscriber<SensorSample>,
    commands: ipc::Subscriber<ControlCommand>,
    server: ipc::OperatorServer,
}

/// Samples between a swap's switch and the old instance's stop (100 ms at 200 Hz).
const RETIRE_AFTER_SAMPLES: u64 = 20;

pub struct Supervisor {
    dep: Deployment,
    cfg: RigConfig,
    run_dir: PathBuf,
    controller_name: String,
    has_design: bool,
    ipc: Option<Ipc>,
    swap: Option<Swap>,
    /// The instance a swap replaced, and the sample from which it is stopped.
    retiring: Option<(u64, u64)>,
    swaps: Vec<SwapRecord>,
    next_swap_id: u64,
    criteria: Criteria,
    state: SupervisorState,
    procs: Vec<Proc>,
    next_instance: u64,
    /// The mode to resume when a restarted estimator is ready.
    resume_mode: Option<(u32, u32, u64)>,
    /// An estimator instance started to take over, not yet ready.
    pending_instance: Option<u64>,
    last_sample: Option<SensorSample>,
    transitions: Vec<String>,
    recordings: Vec<PathBuf>,
    start_ns: u64,
    experiment_started: bool,
    down_requested: bool,
    /// The rig restarted at this instant: once it answers again, the joint is brought back to
    /// its setpoint from wherever the rig now says it is.
    rehome_after_ns: Option<u64>,
    /// When the experiment's move starts (its run ends `--duration` later).
    experiment_t0_ns: Option<u64>,
    sensor_rate: (u64, u64, f64),
    term: Arc<AtomicBool>,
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
        let dep = Deployment::load(opts.config.as_deref())?;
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
        cfg.validate()?;
        let runs = opts
            .runs_dir
            .clone()
            .unwrap_or_else(|| resolve(&base, &dep.runs_dir));
        let (controller_args, controller_name, has_design) = if dep.design.is_empty() {
            (
                vec!["--controller".to_string(), dep.controller.clone()],
                dep.controller.clone(),
                dep.controller != "pd",
            )
        } else {
            let path = resolve(&base, &dep.design);
            // Refused here, before any process starts, with the cause named.
            let design = flexdamp_model::synthesis::ControllerDesign::load(&path)?;
            flexdamp_control::JointController::new(&cfg, Some(&design), dummy_move())
                .with_context(|| format!("refusing the design file {}", path.display()))?;
            (
                vec!["--design".to_string(), path.display().to_string()],
                design.name.clone(),
                true,
            )
        };
        if dep.design.is_empty() && has_design {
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
        let mut procs = Vec::new();
        for name in PROCESSES {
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
            procs.push(Proc::new(
                name,
                spec,
                config_path,
                (controller_args.clone(), controller_name.clone(), has_design),
            ));
        }
        let deployment = ipc::Deployment::new(&cfg.deployment)?;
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
            heartbeats: ipc::subscriber_with_buffer::<Heartbeat>(
                &node,
                names::HEARTBEAT,
                ipc::RECORDER_BUFFER,
            )?,
            samples: subscriber::<SensorSample>(&node, names::SENSOR)?,
            commands: ipc::subscriber_with_buffer::<ControlCommand>(
                &node,
                names::COMMAND,
                ipc::RECORDER_BUFFER,
            )?,
            server,
            deployment,
            _node: node,
        };
        let state = SupervisorState {
            supervisor_pid: u64::from(std::process::id()),
            mode: RigMode::Off as u32,
            next_mode: RigMode::Off as u32,
            active_instance: instance_base(),
            ..SupervisorState::default()
        };
        let criteria = Criteria {
            ready_samples: dep.swap_ready_samples,
            innovation_ratio: dep.swap_innovation_ratio,
            innovation_floor: dep.swap_innovation_floor,
            max_request_v: dep.swap_request_limit_factor * cfg.voltage_limit_v(),
            timeout_ns: (dep.swap_timeout_s * 1e9) as u64,
        };
        Ok(Supervisor {
            criteria,
            dep,
            cfg,
            run_dir,
            controller_name,
            has_design,
            ipc: Some(ipc),
            swap: None,
            retiring: None,
            swaps: Vec::new(),
            next_swap_id: 1,
            state,
            procs,
            next_instance: instance_base(),
            resume_mode: None,
            pending_instance: None,
            last_sample: None,
            transitions: Vec::new(),
            recordings: Vec::new(),
            start_ns: now_ns(),
            experiment_started: false,
            down_requested: false,
            rehome_after_ns: None,
            experiment_t0_ns: None,
            sensor_rate: (0, 0, 0.0),
            term,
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

    fn event(&mut self, kind: u32, text: String) {
        match kind {
            event_kind::EXITED | event_kind::HUNG | event_kind::GIVE_UP => {
                tracing::warn!(event = event_kind::name(kind), "{text}")
            }
            _ => tracing::info!(event = event_kind::name(kind), "{text}"),
        }
        if let Some(ipc) = &self.ipc {
            let _ = ipc
                .event_pub
                .send_copy(SupervisorEvent::new(now_ns(), kind, &text));
        }
    }

    /// Sends the current state again, unchanged: a process that started since the last
    /// change gets it now (iceoryx2 delivers the history to a new subscriber on the next
    /// send), and every process hears that the supervisor is alive.
    fn republish(&mut self) {
        self.state.t_published_ns = now_ns();
        let st = self.state;
        if let Some(ipc) = &self.ipc {
            let _ = ipc.state_pub.send_copy(st);
        }
    }

    fn publish(&mut self) {
        self.state.revision += 1;
        self.state.t_published_ns = now_ns();
        let st = self.state;
        if let Some(ipc) = &self.ipc {
            let _ = ipc.state_pub.send_copy(st);
        }
    }

    fn set_mode(&mut self, mode: RigMode, why: &str) {
        let from = self.state.mode_at(now_ns());
        self.state.mode = mode as u32;
        self.state.next_mode = mode as u32;
        self.state.mode_switch_ns = 0;
        self.publish();
        if from != mode {
            let text = format!("mode {} → {} ({why})", from.name(), mode.name());
            self.transitions.push(text.clone());
            self.event(event_kind::MODE, text);
        }
    }

    fn spawn(&mut self, i: usize) -> Result<()> {
        let name = self.procs[i].name;
        let p = &self.procs[i];
        let mut args: Vec<String> = vec![
            "--config".into(),
            p.config_path.display().to_string(),
            "--supervised".into(),
            "--priority".into(),
            p.spec.priority.to_string(),
            "--cpu".into(),
            p.spec.cpu.to_string(),
        ];
        let mut instance = 0;
        match name {
            "estimator-proc" => {
                instance = self.next_instance;
                self.next_instance += 1;
                args.extend(["--instance".into(), instance.to_string()]);
                args.extend(self.procs[i].controller_args.iter().cloned());
            }
            "rig-sim" => {
                args.extend([
                    "--added-mass-g".into(),
                    self.dep.added_mass_g.to_string(),
                    "--seed".into(),
                    self.dep.seed.to_string(),
                ]);
            }
            "recorder" => {
                let file = if self.recordings.is_empty() {
                    self.run_dir.join("recording.mcap")
                } else {
                    self.run_dir
                        .join(format!("recording-{}.mcap", self.recordings.len()))
                };
                args.extend(["--out".into(), file.display().to_string()]);
                self.recordings.push(file);
            }
            _ => {}
        }
        let p = &mut self.procs[i];
        let log_path = self.run_dir.join(format!("{name}-{}.log", p.spawned));
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("creating {}", log_path.display()))?;
        let mut cmd = Command::new(binary_path(&p.spec)?);
        cmd.args(&args).stdout(Stdio::null()).stderr(log);
        // Its own process group: a Ctrl-C at the terminal reaches the supervisor only, which
        // then stops the processes in order (actuator first).
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let supervisor_pid = std::process::id() as libc::pid_t;
        // SAFETY: between fork and exec only async-signal-safe calls (prctl, getppid).
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut cmd, move || {
                // If the supervisor dies (SIGKILL included), the process gets SIGTERM and
                // stops the way it stops on Ctrl-C: actuator-proc writes 0 V on its way out,
                // and the amplifier's watchdog covers the rest. No orphan drives the rig.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                if libc::getppid() != supervisor_pid {
                    libc::raise(libc::SIGTERM);
                }
                Ok(())
            });
        }
        let child = cmd.spawn().with_context(|| format!("starting {name}"))?;
        p.pid = child.id();
        p.child = Some(child);
        p.instance = instance;
        p.started_ns = now_ns();
        p.last_beat_ns = 0;
        p.last_hb = Heartbeat::default();
        p.spawned += 1;
        p.state = ProcState::Running;
        let text = if instance > 0 {
            format!("{name} started, pid {}, instance {instance}", p.pid)
        } else {
            format!("{name} started, pid {}", p.pid)
        };
        self.event(event_kind::STARTED, text);
        Ok(())
    }

    /// Launches every process, the loop clock last. Not real-time.
    pub fn launch(&mut self) -> Result<()> {
        self.publish();
        for i in 0..self.procs.len() {
            if self.procs[i].name == "sensor-proc" {
                // Every subscriber is there for the first sample.
                let deadline = now_ns() + 3_000_000_000;
                while now_ns() < deadline {
                    self.drain_heartbeats();
                    let ready = self
                        .procs
                        .iter()
                        .filter(|p| p.name != "sensor-proc")
                        .all(|p| p.last_beat_ns > 0);
                    if ready {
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
        for h in beats {
            if let Some(p) = self
                .procs
                .iter_mut()
                .find(|p| p.pid as u64 == h.pid && p.state == ProcState::Running)
            {
                if h.process == process_kind::SENSOR
                    && p.last_hb.t_ns > 0
                    && h.t_ns > p.last_hb.t_ns
                {
                    let rate = (h.loops.saturating_sub(p.last_hb.loops)) as f64
                        / ((h.t_ns - p.last_hb.t_ns) as f64 * 1e-9);
                    let (_, _, ema) = self.sensor_rate;
                    self.sensor_rate = (
                        h.loops,
                        h.t_ns,
                        if ema == 0.0 {
                            rate
                        } else {
                            0.8 * ema + 0.2 * rate
                        },
                    );
                }
                p.last_beat_ns = now;
                p.last_hb = h;
            }
        }
    }

    fn on_failure(&mut self, i: usize, why: String, hung: bool) {
        let now = now_ns();
        if self.procs[i].retired {
            // Replaced by a swap (or a swap abandoned) and stopped on purpose.
            let p = self.procs.remove(i);
            self.ipc().deployment.clean_dead_nodes();
            tracing::info!(
                "{} instance {} (pid {}) stopped: {why}",
                p.name,
                p.instance,
                p.pid
            );
            return;
        }
        let instance = self.procs[i].instance;
        if let Some(sw) = &self.swap {
            if instance == sw.new_instance && instance != self.state.active_instance {
                let what = if hung { "hung" } else { "exited" };
                let text = format!("the new instance {what} before the switch ({why})");
                self.event(
                    if hung {
                        event_kind::HUNG
                    } else {
                        event_kind::EXITED
                    },
                    format!(
                        "estimator-proc instance {instance} (pid {}) {why}",
                        self.procs[i].pid
                    ),
                );
                self.procs.remove(i);
                self.ipc().deployment.clean_dead_nodes();
                self.abort_swap(text);
                return;
            }
            if instance == sw.old_instance {
                self.abort_swap("the active instance failed during the swap".into());
            }
        }
        let (name, instance, spec) = {
            let p = &mut self.procs[i];
            p.exit = why.clone();
            p.child = None;
            (p.name, p.instance, p.spec.clone())
        };
        self.event(
            if hung {
                event_kind::HUNG
            } else {
                event_kind::EXITED
            },
            format!("{name} (pid {}) {why}", self.procs[i].pid),
        );
        // Its iceoryx2 resources (ports, node files) are removed now, not at the next start.
        let cleaned = self.ipc().deployment.clean_dead_nodes();
        if cleaned > 0 {
            tracing::info!(cleaned, "removed the iceoryx2 resources of dead nodes");
        }
        let mode = self.state.mode_at(now);
        match name {
            "estimator-proc"
                if instance == self.state.active_instance && mode.applies_commands() =>
            {
                // The whole schedule (a move's PD → DAMPING switch included) resumes.
                self.resume_mode = Some((
                    self.state.mode,
                    self.state.next_mode,
                    self.state.mode_switch_ns,
                ));
                self.set_mode(RigMode::SafeHold, "the active estimator is lost");
            }
            "rig-sim" => {
                // The rig itself went away: whatever comes back is not where the controllers
                // think it is. SAFE_HOLD until it answers again, then a re-homing move
                // (unless the operator has decided otherwise meanwhile).
                self.resume_mode = None;
                if mode != RigMode::Off {
                    self.set_mode(RigMode::SafeHold, "the rig restarted");
                    self.rehome_after_ns = Some(now);
                }
            }
            _ => {}
        }
        let p = &mut self.procs[i];
        if spec.restart == Restart::Never || p.restarts >= spec.max_restarts {
            p.state = ProcState::Failed;
            let text = format!("{name}: not restarted ({} restarts so far)", p.restarts);
            self.event(event_kind::GIVE_UP, text);
            return;
        }
        let delay = (spec.backoff_initial_s * 2f64.powi(p.restarts as i32)).min(spec.backoff_max_s);
        p.state = ProcState::Backoff(now + (delay * 1e9) as u64);
    }

    fn reap(&mut self) {
        let mut i = 0;
        while i < self.procs.len() {
            let status = match self.procs[i].child.as_mut() {
                Some(c) => c.try_wait(),
                None => {
                    i += 1;
                    continue;
                }
            };
            if let Ok(Some(st)) = status {
                let n = self.procs.len();
                self.on_failure(i, format!("exited: {st}"), false);
                if self.procs.len() < n {
                    // That entry is gone; the next one is at i now.
                    continue;
                }
            }
            i += 1;
        }
    }

    fn check_hangs(&mut self, stalled: bool) {
        let now = now_ns();
        let timeout = (self.dep.heartbeat_timeout_s * 1e9) as u64;
        let start_timeout = (self.dep.start_timeout_s * 1e9) as u64;
        if stalled {
            // The supervisor itself was descheduled: the heartbeats it missed say nothing.
            for p in &mut self.procs {
                if p.last_beat_ns > 0 {
                    p.last_beat_ns = now;
                }
            }
            return;
        }
        let mut i = 0;
        while i < self.procs.len() {
            let p = &self.procs[i];
            if p.state != ProcState::Running || p.child.is_none() {
                i += 1;
                continue;
            }
            let silent = if p.last_beat_ns == 0 {
                now.saturating_sub(p.started_ns) > start_timeout
            } else {
                now.saturating_sub(p.last_beat_ns) > timeout
            };
            if silent {
                let age_ms = now.saturating_sub(p.last_beat_ns.max(p.started_ns)) / 1_000_000;
                if let Some(c) = self.procs[i].child.as_mut() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
                let n = self.procs.len();
                self.on_failure(
                    i,
                    format!("made no progress for {age_ms} ms (no heartbeat): killed"),
                    true,
                );
                if self.procs.len() < n {
                    continue;
                }
            }
            i += 1;
        }
    }

    fn restarts_due(&mut self) -> Result<()> {
        let now = now_ns();
        for i in 0..self.procs.len() {
            if let ProcState::Backoff(at) = self.procs[i].state {
                if now >= at {
                    self.procs[i].restarts += 1;
                    if let Err(e) = self.spawn(i) {
                        // This process only: try again later, the rig runs on.
                        let name = self.procs[i].name;
                        self.event(
                            event_kind::EXITED,
                            format!("{name} could not be restarted: {e:#}"),
                        );
                        let p = &mut self.procs[i];
                        p.state = if p.restarts >= p.spec.max_restarts {
                            ProcState::Failed
                        } else {
                            ProcState::Backoff(now + (p.spec.backoff_max_s * 1e9) as u64)
                        };
                        continue;
                    }
                    let (name, restarts, instance) = {
                        let p = &self.procs[i];
                        (p.name, p.restarts, p.instance)
                    };
                    self.event(
                        event_kind::RESTARTED,
                        format!("{name} restarted (restart {restarts})"),
                    );
                    if name == "estimator-proc" {
                        self.pending_instance = Some(instance);
                    }
                }
            }
        }
        Ok(())
    }

    fn estimator(&self, instance: u64) -> Option<&Proc> {
        self.procs
            .iter()
            .find(|p| p.name == "estimator-proc" && p.instance == instance)
    }

    fn active_has_design(&self) -> bool {
        self.estimator(self.state.active_instance)
            .map_or(self.has_design, |p| p.has_design)
    }

    fn active_controller_name(&self) -> String {
        self.estimator(self.state.active_instance)
            .map_or(self.controller_name.clone(), |p| p.controller_name.clone())
    }

    fn ready(&self, instance: u64) -> bool {
        self.estimator(instance).is_some_and(|p| {
            p.state == ProcState::Running
                && p.last_beat_ns > 0
                && p.last_hb.loops >= self.dep.ready_samples
                && p.last_hb.innovation.is_finite()
                // It has the supervisor's state: it knows the mode, the move, the tare.
                && p.last_hb.state_revision != 0
        })
    }

    fn take_over(&mut self) {
        let Some(id) = self.pending_instance else {
            return;
        };
        if !self.ready(id) {
            return;
        }
        self.pending_instance = None;
        self.state.active_instance = id;
        self.state.next_instance = 0;
        self.state.instance_switch_seq = 0;
        let text = format!("instance {id} is active");
        match self.resume_mode.take() {
            Some((mode, next, at)) => {
                let resumed = if at != 0 && now_ns() >= at {
                    RigMode::from_wire(next)
                } else {
                    RigMode::from_wire(mode)
                };
                self.set_mode(resumed, &format!("estimator recovered: {text}"));
                if at != 0 && now_ns() < at {
                    self.state.next_mode = next;
                    self.state.mode_switch_ns = at;
                    self.publish();
                }
            }
            None => {
                self.publish();
                self.event(event_kind::MODE, text);
            }
        }
    }

    fn commit_scheduled_switch(&mut self) {
        let now = now_ns();
        if self.state.mode_switch_ns != 0 && now >= self.state.mode_switch_ns {
            let from = RigMode::from_wire(self.state.mode);
            let to = RigMode::from_wire(self.state.next_mode);
            self.state.mode = self.state.next_mode;
            self.state.mode_switch_ns = 0;
            self.publish();
            let text = format!("mode {} → {} (the move ended)", from.name(), to.name());
            self.transitions.push(text.clone());
            self.event(event_kind::MODE, text);
        }
    }

    fn hand_on_tare(&mut self) {
        if self.state.tare_valid != 0 {
            return;
        }
        let tare = self
            .estimator(self.state.active_instance)
            .filter(|p| p.last_hb.tare_valid != 0)
            .map(|p| p.last_hb.torque_tare_nm);
        if let Some(t) = tare.filter(|t| t.is_finite()) {
            self.state.torque_tare_nm = t;
            self.state.tare_valid = 1;
            self.publish();
        }
    }

    /// A move from the current setpoint to `to_rad` in `duration_s`, starting `delay_s` from
    /// now, PD during it; the damping controller takes over at its end if there is one.
    fn start_move(&mut self, to_rad: f64, duration_s: f64, delay_s: f64, why: &str) {
        let from = if self.state.move_id == 0 || self.rehome_after_ns.is_some() {
            self.last_sample.map_or(0.0, |s| s.angle_rad)
        } else {
            // Where the current move's reference is now (its end once it is over): a new
            // move issued during the rest or mid-move starts there, not with a step.
            flexdamp_control::CubicMove {
                start_rad: self.state.move_from_rad,
                end_rad: self.state.move_to_rad,
                t0_s: self.state.move_t0_ns as f64 * 1e-9,
                duration_s: self.state.move_duration_s.max(1e-3),
            }
            .reference(now_ns() as f64 * 1e-9)
            .0
        };
        let t0 = now_ns() + (delay_s * 1e9) as u64;
        self.state.move_id += 1;
        self.state.move_from_rad = from;
        self.state.move_to_rad = to_rad;
        self.state.move_t0_ns = t0;
        self.state.move_duration_s = duration_s;
        let before = self.state.mode_at(now_ns());
        self.state.mode = RigMode::Pd as u32;
        if self.active_has_design() {
            // PD → DAMPING at the first sample at or after the reference's end.
            self.state.next_mode = RigMode::Damping as u32;
            self.state.mode_switch_ns = t0 + (duration_s * 1e9) as u64;
        } else {
            self.state.next_mode = RigMode::Pd as u32;
            self.state.mode_switch_ns = 0;
        }
        self.publish();
        if before != RigMode::Pd {
            let text = format!("mode {} → pd ({why})", before.name());
            self.transitions.push(text.clone());
            self.event(event_kind::MODE, text);
        }
        self.event(
            event_kind::MOVE,
            format!(
                "move {}: {:.2}° → {:.2}° in {duration_s} s ({why})",
                self.state.move_id,
                from.to_degrees(),
                to_rad.to_degrees()
            ),
        );
    }

    /// After a restart of the rig: once it is back (heartbeat, a sample taken since, a ready
    /// estimator), a slow PD move from where the joint is now to the setpoint it had, then
    /// damping — a drive reset is re-homed, not jumped.
    fn maybe_rehome(&mut self) {
        let Some(since) = self.rehome_after_ns else {
            return;
        };
        let rig_back = self.procs.iter().any(|p| {
            p.name == "rig-sim" && p.state == ProcState::Running && p.last_beat_ns > since
        });
        let fresh = self
            .last_sample
            .is_some_and(|s| s.t_sample_ns > since && flexdamp_control::pipeline::usable(&s));
        if !(rig_back && fresh && self.ready(self.state.active_instance)) {
            return;
        }
        let to = self.state.move_to_rad;
        self.start_move(to, REHOME_S, 0.05, "re-homing after the rig restarted");
        self.rehome_after_ns = None;
    }

    /// The paper's experiment: once the loop runs and the estimator answers, a rest (tare),
    /// then the move; damping takes over at its end.
    fn maybe_start_experiment(&mut self) {
        if self.experiment_started || self.last_sample.is_none() {
            return;
        }
        let active = self.state.active_instance;
        let actuator_up = self
            .procs
            .iter()
            .any(|p| p.name == "actuator-proc" && p.last_beat_ns > 0);
        if !(actuator_up && self.ready(active)) {
            return;
        }
        self.experiment_started = true;
        let from = self.last_sample.map_or(0.0, |s| s.angle_rad);
        let to = from + self.cfg.pd.move_angle_deg.to_radians();
        self.start_move(
            to,
            self.cfg.pd.move_duration_s,
            self.cfg.experiment.hold_before_s,
            "the paper's experiment",
        );
        self.experiment_t0_ns = Some(self.state.move_t0_ns);
    }

    /// Validates the controller of a swap request before any process starts: the preset
    /// designs, or the design file loads, and either runs on this loop (shapes, finite, stable
    /// closed loop, sample rate).
    fn swap_controller(&self, text: &str) -> Result<(Vec<String>, String), String> {
        let (args, design) = if let Some(name) = text.strip_prefix("preset:") {
            if name == "pd" {
                return Err("a swap installs a damping controller; pd has none".into());
            }
            let d = flexdamp_sim::experiment::preset_design(&self.cfg, name)
                .map_err(|e| format!("preset {name:?}: {e}"))?;
            (vec!["--controller".to_string(), name.to_string()], d)
        } else if let Some(path) = text.strip_prefix("design:") {
            let d = flexdamp_model::synthesis::ControllerDesign::load(Path::new(path))
                .map_err(|e| e.to_string())?;
            (vec!["--design".to_string(), path.to_string()], d)
        } else {
            return Err(format!(
                "swap {text:?}: expected preset:NAME or design:PATH"
            ));
        };
        flexdamp_control::JointController::new(&self.cfg, Some(&design), dummy_move())
            .map_err(|e| format!("refused: {e}"))?;
        Ok((args, design.name.clone()))
    }

    fn start_swap(&mut self, text: &str) -> (bool, String) {
        if let Some(sw) = &self.swap {
            return (
                false,
                format!(
                    "swap {} is in progress (to instance {})",
                    sw.id, sw.new_instance
                ),
            );
        }
        let (args, name) = match self.swap_controller(text) {
            Ok(v) => v,
            Err(why) => {
                self.event(event_kind::SWAP, format!("swap refused: {why}"));
                return (false, why);
            }
        };
        let old = self.state.active_instance;
        if !self.ready(old) || self.pending_instance.is_some() {
            return (
                false,
                format!("the active instance {old} is not running and ready"),
            );
        }
        let Some((spec, config_path)) = self
            .estimator(old)
            .map(|p| (p.spec.clone(), p.config_path.clone()))
        else {
            return (false, "no active estimator".into());
        };
        let id = self.next_swap_id;
        let mut shadow = Proc::new(
            "estimator-proc",
            spec,
            config_path,
            (args, name.clone(), true),
        );
        // Its log file must not overwrite another instance's.
        shadow.spawned = 100 * id as u32;
        self.procs.push(shadow);
        let i = self.procs.len() - 1;
        if let Err(e) = self.spawn(i) {
            self.procs.remove(i);
            return (false, format!("starting the new instance: {e:#}"));
        }
        self.next_swap_id += 1;
        let new = self.procs[i].instance;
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
            event_kind::SWAP,
            format!(
                "swap {id} started: {from} (instance {old}) → {name} (instance {new}), in shadow"
            ),
        );
        (
            true,
            format!("swap {id} started: instance {new} ({name}) in shadow"),
        )
    }

    fn abort_swap(&mut self, why: String) {
        let Some(sw) = self.swap.take() else {
            return;
        };
        if self.state.instance_switch_seq != 0 {
            self.state.next_instance = 0;
            self.state.instance_switch_seq = 0;
            self.publish();
        }
        if let Some(p) = self
            .procs
            .iter_mut()
            .find(|p| p.name == "estimator-proc" && p.instance == sw.new_instance)
        {
            p.retired = true;
            if let Some(c) = p.child.as_mut() {
                let _ = c.kill();
            }
        }
        self.event(
            event_kind::SWAP,
            format!("swap {} abandoned, nothing changed: {why}", sw.id),
        );
        self.swaps
            .push(sw.record(format!("abandoned: {why}"), None));
    }

    /// Stops an estimator instance a swap replaced: demoted to SCHED_OTHER, so that its exit
    /// competes with no real-time process, then SIGTERM.
    fn stop_retired(&mut self, instance: u64) {
        let Some(p) = self
            .procs
            .iter()
            .find(|p| p.name == "estimator-proc" && p.instance == instance)
        else {
            return;
        };
        let Some(pid) = p
            .child
            .as_ref()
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

    /// Feeds the swap's readiness from the command stream, schedules the switch at a sample
    /// boundary when ready, commits it when that sample has passed, and gives up on time.
    fn swap_tick(&mut self) {
        let mut cmds = Vec::new();
        if let Some(ipc) = &self.ipc {
            while let Ok(Some(c)) = ipc.commands.receive() {
                cmds.push(*c);
            }
        }
        let crit = self.criteria;
        let newest_seq = self.last_sample.map(|s| s.seq);
        let period_ns = (1e9 / self.cfg.model.sample_rate_hz) as u64;
        if let (Some((old, from)), Some(seq)) = (self.retiring, newest_seq) {
            if seq >= from {
                self.retiring = None;
                self.stop_retired(old);
            }
        }
        let Some(sw) = self.swap.as_mut() else {
            return;
        };
        for c in &cmds {
            sw.on_command(c, &crit);
        }
        match (sw.switch_seq, newest_seq) {
            (None, Some(seq)) if sw.ready(&crit) => {
                // Far enough ahead that the state reaches every process before that sample.
                let at = seq + 3;
                sw.switch_seq = Some(at);
                let (id, new) = (sw.id, sw.new_instance);
                self.state.next_instance = new;
                self.state.instance_switch_seq = at;
                self.publish();
                self.event(
                    event_kind::SWAP,
                    format!("swap {id}: ready; instance {new} answers from sample {at} on"),
                );
            }
            (Some(at), Some(seq)) if seq >= at => {
                let sw = self.swap.take().expect("swap in progress");
                self.state.active_instance = sw.new_instance;
                self.state.next_instance = 0;
                self.state.instance_switch_seq = 0;
                self.publish();
                // The sample grid is global: sample `at` was taken at at × period.
                self.swaps
                    .push(sw.record("switched".into(), Some(at * period_ns)));
                self.event(
                    event_kind::SWAP,
                    format!(
                        "swap {}: switched to instance {} ({}) at sample {at}; instance {} stops",
                        sw.id, sw.new_instance, sw.to_controller, sw.old_instance
                    ),
                );
                // Not at once: the old instance's exit (unmapping its locked memory) takes a
                // core for milliseconds, and at the same real-time priority as the new
                // instance it would delay the new instance's first commands. It is stopped
                // 20 samples later, demoted to normal scheduling first.
                if let Some(p) = self
                    .procs
                    .iter_mut()
                    .find(|p| p.name == "estimator-proc" && p.instance == sw.old_instance)
                {
                    p.retired = true;
                }
                self.retiring = Some((sw.old_instance, at + RETIRE_AFTER_SAMPLES));
            }
            (None, _) if now_ns().saturating_sub(sw.requested_ns) > crit.timeout_ns => {
                let why = format!(
                    "not ready within {:.1} s ({} good samples in a row; last: {})",
                    crit.timeout_ns as f64 * 1e-9,
                    sw.good,
                    sw.last_reason
                );
                self.abort_swap(why);
            }
            _ => {}
        }
    }

    fn status_json(&self) -> serde_json::Value {
        let now = now_ns();
        let procs: Vec<_> = self
            .procs
            .iter()
            .map(|p| {
                serde_json::json!({
                    "name": p.name,
                    "pid": p.pid,
                    "state": p.state.name(),
                    "restarts": p.restarts,
                    "instance_id": p.instance,
                    "heartbeat_age_ms": if p.last_beat_ns > 0 {
                        Some(now.saturating_sub(p.last_beat_ns) as f64 / 1e6)
                    } else {
                        None
                    },
                    "loops": p.last_hb.loops,
                    "last_exit": p.exit,
                })
            })
            .collect();
        let actuator = self
            .procs
            .iter()
            .find(|p| p.name == "actuator-proc")
            .map(|p| p.last_hb)
            .unwrap_or_default();
        let sensor = self
            .procs
            .iter()
            .find(|p| p.name == "sensor-proc")
            .map(|p| p.last_hb)
            .unwrap_or_default();
        serde_json::json!({
            "prefix": self.cfg.deployment.prefix,
            "supervisor_pid": std::process::id(),
            "uptime_s": now.saturating_sub(self.start_ns) as f64 * 1e-9,
            "mode": self.state.mode_at(now).name(),
            "next_mode": if self.state.mode_switch_ns != 0 {
                Some(RigMode::from_wire(self.state.next_mode).name())
            } else {
                None
            },
            "active_controller": {
                "instance_id": self.state.active_instance,
                "controller": self.active_controller_name(),
            },
            "pending_instance": self.pending_instance,
            "loop_rate_hz": self.sensor_rate.2,
            "nominal_rate_hz": self.cfg.model.sample_rate_hz,
            "latency_us": {
                "p50": actuator.latency_p50_ns as f64 / 1e3,
                "p99": actuator.latency_p99_ns as f64 / 1e3,
                "max": actuator.latency_max_ns as f64 / 1e3,
            },
            "deadline_misses": {
                "sensor_missed_periods": sensor.missed,
                "actuator_safe_actions": actuator.missed,
                "refused_commands": actuator.refused,
            },
            "setpoint_deg": self.state.move_to_rad.to_degrees(),
            "processes": procs,
            // The newest entries only: the answer has a fixed size.
            "transitions_total": self.transitions.len(),
            "transitions": &self.transitions[self.transitions.len().saturating_sub(STATUS_TAIL)..],
            "swap": self.swap.as_ref().map(|sw| serde_json::json!({
                "id": sw.id,
                "from_instance": sw.old_instance,
                "to_instance": sw.new_instance,
                "to_controller": sw.to_controller,
                "phase": if sw.switch_seq.is_some() { "switching" } else { "shadow" },
                "good_samples": sw.good,
                "last_reason": sw.last_reason,
                "elapsed_ms": now.saturating_sub(sw.requested_ns) as f64 / 1e6,
            })),
            "swaps_total": self.swaps.len(),
            "swaps": &self.swaps[self.swaps.len().saturating_sub(STATUS_TAIL)..],
            "recording": self.recordings.last().map(|p| p.display().to_string()),
            "run_dir": self.run_dir.display().to_string(),
        })
    }

    fn handle(&mut self, req: &OperatorRequest) -> (bool, String) {
        match req.kind {
            request_kind::STATUS => {
                let text = self.status_json().to_string();
                if text.len() > flexdamp_msg::RESPONSE_TEXT_LEN {
                    (
                        false,
                        format!(
                            "the status ({} bytes) does not fit the {}-byte answer",
                            text.len(),
                            flexdamp_msg::RESPONSE_TEXT_LEN
                        ),
                    )
                } else {
                    (true, text)
                }
            }
            request_kind::MODE => {
                let mode = RigMode::from_wire(req.value as u32);
                if mode == RigMode::Damping {
                    if !self.active_has_design() {
                        return (
                            false,
                            "no damping controller in this deployment (controller = \"pd\")".into(),
                        );
                    }
                    if !self.ready(self.state.active_instance) {
                        return (
                            false,
                            format!(
                                "the active estimator (instance {}) is not ready",
                                self.state.active_instance
                            ),
                        );
                    }
                }
                self.resume_mode = None;
                self.rehome_after_ns = None;
                self.event(
                    event_kind::OPERATOR,
                    format!("operator: mode {}", mode.name()),
                );
                self.set_mode(mode, "operator");
                (true, format!("mode {}", mode.name()))
            }
            request_kind::MOVE => {
                let (to, t) = (req.value, req.value2);
                if !(to.is_finite() && to.abs() <= std::f64::consts::PI) {
                    return (
                        false,
                        format!("move target {:.1}°: expected within ±180°", to.to_degrees()),
                    );
                }
                if !(t.is_finite() && (0.05..=30.0).contains(&t)) {
                    return (false, format!("move time {t} s: expected 0.05 to 30 s"));
                }
                if !self.ready(self.state.active_instance) {
                    return (false, "no ready estimator to follow the move".into());
                }
                self.resume_mode = None;
                self.rehome_after_ns = None;
                self.event(
                    event_kind::OPERATOR,
                    format!("operator: move to {:.2}°", to.to_degrees()),
                );
                self.start_move(to, t, 0.02, "operator");
                (true, format!("moving to {:.2}° in {t} s", to.to_degrees()))
            }
            request_kind::IMPULSE => {
                if !(req.value.is_finite() && req.value.abs() <= 1.0) {
                    return (
                        false,
                        format!("impulse {} N·s: expected within ±1 N·s", req.value),
                    );
                }
                let sent = self.ipc().sim_pub.send_copy(SimCommand {
                    kind: flexdamp_msg::sim_command::STRIKE,
                    _reserved: 0,
                    value: req.value,
                });
                self.event(
                    event_kind::OPERATOR,
                    format!("operator: impulse {} N·s at the tip", req.value),
                );
                match sent {
                    Ok(_) => (true, format!("struck the tip with {} N·s", req.value)),
                    Err(e) => (false, format!("could not reach rig-sim: {e:?}")),
                }
            }
            request_kind::KILL => {
                let name = req.text().to_string();
                // estimator-proc = the active instance; estimator-proc#N = instance N.
                let (base, instance) = match name.split_once('#') {
                    Some((b, n)) => (b.to_string(), n.parse::<u64>().ok()),
                    None if name == "estimator-proc" => {
                        (name.clone(), Some(self.state.active_instance))
                    }
                    None => (name.clone(), None),
                };
                let Some(i) = self.procs.iter().rposition(|p| {
                    p.name == base && p.child.is_some() && instance.is_none_or(|n| p.instance == n)
                }) else {
                    return (
                        false,
                        format!(
                            "no running process {name:?}: expected one of {}",
                            PROCESSES.join(", ")
                        ),
                    );
                };
                let pid = self.procs[i].pid;
                self.event(
                    event_kind::OPERATOR,
                    format!("operator: SIGKILL {name} (pid {pid})"),
                );
                if let Some(c) = self.procs[i].child.as_mut() {
                    let _ = c.kill();
                }
                (true, format!("SIGKILL sent to {name} (pid {pid})"))
            }
            request_kind::SWAP => {
                let text = req.text().to_string();
                self.event(event_kind::OPERATOR, format!("operator: swap {text}"));
                self.start_swap(&text)
            }
            request_kind::DOWN => {
                self.event(event_kind::OPERATOR, "operator: down".into());
                self.down_requested = true;
                (true, "shutting down".into())
            }
            other => (false, format!("unknown request kind {other}")),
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
            let req = *r;
            let (ok, text) = self.handle(&req);
            let _ = r.send_copy(OperatorResponse::new(ok, &text));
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
            let mut newest = None;
            if let Some(ipc) = &self.ipc {
                while let Ok(Some(s)) = ipc.samples.receive() {
                    newest = Some(*s);
                }
            }
            if newest.is_some() {
                self.last_sample = newest;
            }
            self.reap();
            self.check_hangs(stalled);
            self.restarts_due()?;
            self.swap_tick();
            if now.saturating_sub(self.state.t_published_ns) > STATE_EVERY_NS {
                self.republish();
            }
            self.take_over();
            self.commit_scheduled_switch();
            self.hand_on_tare();
            self.maybe_start_experiment();
            self.maybe_rehome();
            self.serve();
            if self.term.load(Ordering::Relaxed) || self.down_requested {
                break;
            }
            if !opts.keep_running
                && self
                    .experiment_t0_ns
                    .is_some_and(|t0| now >= t0 + duration_ns)
            {
                break;
            }
            if !self.experiment_started && now.saturating_sub(self.start_ns) > 20_000_000_000 {
                bail!(
                    "the deployment did not come up within 20 s (see the logs in {})",
                    self.run_dir.display()
                );
            }
        }
        Ok(())
    }

    fn stop(&mut self, name: &str, grace_ms: u64) {
        for p in self.procs.iter_mut().filter(|p| p.name == name) {
            let Some(c) = p.child.as_mut() else {
                p.state = ProcState::Stopped;
                continue;
            };
            if let Some(pid) = rustix::process::Pid::from_raw(c.id() as i32) {
                let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
            }
            let deadline = now_ns() + grace_ms * 1_000_000;
            loop {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                if now_ns() > deadline {
                    let _ = c.kill();
                    let _ = c.wait();
                    break;
                }
                std::thread::sleep(TICK);
            }
            p.child = None;
            p.state = ProcState::Stopped;
        }
    }

    /// Stops everything in order: OFF published, actuator-proc first (its last act writes
    /// 0 V), the estimators, the loop clock, the rig, the recorder last (it records the
    /// others' last words); then the supervisor's own ports, dead nodes, and empty folders of
    /// the root path. Returns the files of the prefix that are still there.
    pub fn shutdown(&mut self) -> Vec<String> {
        self.event(event_kind::SHUTDOWN, "shutting down: actuator first".into());
        if self.state.mode_at(now_ns()) != RigMode::Off {
            self.set_mode(RigMode::Off, "shutdown");
        }
        // OFF puts the DAC at 0 V from the next sample; meanwhile the recorder takes in what
        // the actuator published so far (what a stopping publisher has not yet delivered is
        // lost with it).
        std::thread::sleep(std::time::Duration::from_millis(50));
        for name in ["actuator-proc", "estimator-proc", "sensor-proc", "rig-sim"] {
            self.stop(name, 2000);
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
        self.event(
            event_kind::SHUTDOWN,
            "processes stopped; closing the recording".into(),
        );
        std::thread::sleep(std::time::Duration::from_millis(30));
        self.stop("recorder", 10_000);
        let ipc = self.ipc.take();
        let deployment = ipc.map(|i| {
            let Ipc {
                deployment, _node, ..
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
            controller: self.controller_name.clone(),
            added_mass_g: self.dep.added_mass_g,
            transitions: self.transitions.clone(),
            restarts: self.procs.iter().map(|p| p.restarts).sum(),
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
