//! The run plan: everything `rig up` decides before a process starts, from the deployment
//! file, the rig's configuration and the command line — the effective deployment and
//! configuration, the controller (refused here, with its cause, if it cannot run), the run's
//! folder and the files that go into it, one row per process with its configuration, and the
//! machines' settings (swap criteria, monitor thresholds, the experiment). [`RunPlan::resolve`]
//! reads the files it is pointed at and computes the plan; [`RunPlan::write`] performs it (the
//! folder and its files). The shell is built from a plan and decides nothing of this.

use crate::deploy::{resolve, Deployment, ProcessSpec};
use crate::sup::assurance::Thresholds;
use crate::sup::procs::ControllerChoice;
use crate::sup::schedule::ExperimentPlan;
use crate::sup::swap::Criteria;
use anyhow::{Context, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_model::presets::Controller;
use flexdamp_msg::ProcessKind;
use std::path::{Path, PathBuf};

/// Options of `rig up`.
#[derive(Debug, Clone, Default)]
pub struct UpOptions {
    /// The deployment file (`--config`; None: the embedded default).
    pub config: Option<PathBuf>,
    /// Run this long after the move starts, then shut down (default: the experiment's length).
    pub duration_s: Option<f64>,
    /// Run until `rig down` (or a signal) instead of for a duration.
    pub keep_running: bool,
    /// Print the run's report as JSON.
    pub json: bool,
    /// Overrides of the deployment (the tests' own prefix, say).
    pub rig_config: Option<PathBuf>,
    /// Where the run folder is made, overriding the deployment's `runs_dir`.
    pub runs_dir: Option<PathBuf>,
    /// The loop rate (Hz), overriding the deployment's.
    pub rate_hz: Option<f64>,
    /// The live view's address, overriding the deployment's `foxglove`.
    pub foxglove: Option<flexdamp_msg::run::LiveAddr>,
    /// The payload-aware rig for this run, whatever the deployment's `adaptive` says.
    pub adaptive: bool,
    /// Where the rig's I/O is, overriding the deployment's `io`.
    pub io: Option<flexdamp_model::config::RigIoKind>,
}

/// The binary that takes the rig's role on EtherCAT: the bridge to the segment.
pub const ETHERCAT_BRIDGE: &str = "ethercat-io";

/// The bridge's real-time priority: above every loop process it shares a core with. It
/// converts the loop's inputs at tₙ, where rig-sim has them ready before it; below
/// sensor-proc (which spins up to tₙ and then waits for those inputs) it was held back
/// 354 µs at the median (`rig bench latency --ethercat`, 200 Hz, priority 79 under 80).
/// A deployment that runs the rig's role above the loop already keeps its own priority.
pub fn bridge_priority(dep: &crate::deploy::Deployment, configured: i32) -> i32 {
    let rig_cpu = dep.spec(ProcessKind::RigSim.name()).cpu;
    let above = [
        ProcessKind::Sensor,
        ProcessKind::Estimator,
        ProcessKind::Actuator,
    ]
    .iter()
    .map(|k| dep.spec(k.name()))
    .filter(|s| s.priority > 0 && (rig_cpu < 0 || s.cpu < 0 || s.cpu == rig_cpu))
    .map(|s| s.priority + 1)
    .max()
    .unwrap_or(0);
    // SCHED_FIFO priorities end at 99.
    configured.max(above.min(99))
}

/// How long the loop clock waits at bring-up for every other process's first heartbeat
/// before it starts anyway (s): every subscriber should be there for the first sample, and
/// the slowest, the recorder opening its file, is up well within it.
pub const CLOCK_WAIT_S: f64 = 3.0;
/// A deployment whose experiment has not started this long after `rig up` began has failed
/// to come up (s): the processes' own start timeouts (`start_timeout_s`) and a few restarts
/// fit in it.
pub const BRING_UP_LIMIT_S: f64 = 20.0;
/// A tick of the supervisor longer than this fraction of `heartbeat_timeout_s` means the
/// supervisor itself was descheduled: the heartbeats it missed say nothing of the processes.
pub const STALL_FRACTION: f64 = 0.5;

/// One process of the plan.
#[derive(Debug, Clone)]
pub struct PlannedProc {
    /// Its role.
    pub kind: ProcessKind,
    /// Its deployment settings.
    pub spec: ProcessSpec,
    /// The configuration file it is started with.
    pub config_path: PathBuf,
}

/// What `rig up` will do.
#[derive(Debug, Clone)]
pub struct RunPlan {
    /// The effective deployment: the file laid over the default, the command line's overrides
    /// applied.
    pub dep: Deployment,
    /// The effective rig configuration every process gets.
    pub cfg: RigConfig,
    /// The run's folder (configuration, logs, recording).
    pub run_dir: PathBuf,
    /// The controller the deployment starts with.
    pub controller: ControllerChoice,
    /// In launch order ([`ProcessKind::LAUNCH_ORDER`]).
    pub procs: Vec<PlannedProc>,
    /// The files of the run's folder and their contents: the configurations and the
    /// effective deployment (the recording's metadata, `run.json`, is written beside them).
    pub files: Vec<(PathBuf, String)>,
    /// When a swap's shadow is ready.
    pub criteria: Criteria,
    /// The runtime monitors' thresholds, in the rig's units.
    pub thresholds: Thresholds,
    /// The experiment the run starts with (rest, the move, damping).
    pub experiment: ExperimentPlan,
    /// A replaced instance's probation (samples).
    pub probation_samples: u64,
    /// A run's length after the experiment's start (ns), unless it keeps running.
    pub duration_ns: u64,
    /// Run until `rig down` instead of for `duration_ns`.
    pub keep_running: bool,
    /// A running process's heartbeat deadline (ns).
    pub heartbeat_timeout_ns: u64,
    /// A started process's first heartbeat must come within this (ns).
    pub start_timeout_ns: u64,
    /// How the supervisor comes up: launching, or adopting the loop a predecessor left
    /// ([`crate::sup::adopt::decide`], once the deployment's nodes can be seen).
    pub bring_up: crate::sup::adopt::BringUp,
}

impl RunPlan {
    /// Reads the deployment and the configurations it names, and plans the run (nothing is
    /// written). `stamp_s` and `pid` name the run's folder. Not real-time.
    pub fn resolve(opts: &UpOptions, stamp_s: u64, pid: u32) -> Result<Self> {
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
        let mut cfg = match &opts.rig_config {
            Some(p) => {
                let mut d = dep.clone();
                d.rig_config = p.display().to_string();
                d.rig_config(&base)?
            }
            None => dep.rig_config(&base)?,
        };
        // Where the rig's I/O is: every process sees it in its configuration (the loop
        // processes scale the registers by it), and the rig's role is the bridge on EtherCAT.
        cfg.deployment.io = match &opts.io {
            Some(io) => io.clone(),
            None => flexdamp_model::config::RigIoKind::parse(&dep.io)?,
        };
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
        let controller = deployment_controller(&dep, &cfg, &base)?;
        let run_dir = runs.join(format!("{stamp_s}-{}{pid}", cfg.deployment.prefix));
        let config_path = run_dir.join("rig.toml");
        let mut files = vec![(config_path.clone(), cfg.to_toml())];
        // Per-process configurations: the process's own file with the deployment's IPC and
        // rates, so that every process is in the same deployment on the same loop.
        let on_ethercat = cfg.deployment.io != flexdamp_model::config::RigIoKind::Sim;
        let mut procs = Vec::new();
        for kind in ProcessKind::LAUNCH_ORDER {
            let name = kind.name();
            let mut spec = dep.spec(name).clone();
            if kind == ProcessKind::RigSim && on_ethercat && spec.binary == name {
                spec.binary = ETHERCAT_BRIDGE.to_string();
                spec.priority = bridge_priority(&dep, spec.priority);
            }
            let config_path = if spec.config.is_empty() {
                config_path.clone()
            } else {
                let mut own = RigConfig::load(&resolve(&base, &spec.config))?;
                own.deployment.prefix = cfg.deployment.prefix.clone();
                own.deployment.root_path = cfg.deployment.root_path.clone();
                own.model.sample_rate_hz = cfg.model.sample_rate_hz;
                own.deployment.sim_rate_hz = cfg.deployment.sim_rate_hz;
                own.deployment.io = cfg.deployment.io.clone();
                own.validate()?;
                let p = run_dir.join(format!("{name}.toml"));
                files.push((p.clone(), own.to_toml()));
                p
            };
            procs.push(PlannedProc {
                kind,
                spec,
                config_path,
            });
        }
        // What ran, for the recording's metadata and attachments (`recorder --run-info`): the
        // effective deployment beside the rig.toml.
        files.push((
            run_dir.join("deployment.toml"),
            toml::to_string_pretty(&dep).context("writing the run's deployment file")?,
        ));
        let duration_ns = opts
            .duration_s
            .map(|d| (d * 1e9) as u64)
            .unwrap_or((cfg.experiment.duration_s * 1e9) as u64);
        let mut plan = RunPlan::from_parts(dep, cfg, run_dir, controller, procs, files);
        plan.duration_ns = duration_ns;
        plan.keep_running = opts.keep_running;
        Ok(plan)
    }

    /// The plan's machine settings for a deployment and a configuration already resolved.
    pub fn from_parts(
        dep: Deployment,
        cfg: RigConfig,
        run_dir: PathBuf,
        controller: ControllerChoice,
        procs: Vec<PlannedProc>,
        files: Vec<(PathBuf, String)>,
    ) -> Self {
        let criteria = Criteria {
            ready_samples: dep.swap_ready_samples,
            innovation_ratio: dep.swap_innovation_ratio,
            innovation_floor: dep.swap_innovation_floor,
            max_request_v: dep.swap_request_limit_factor * cfg.voltage_limit_v(),
            timeout_ns: (dep.swap_timeout_s * 1e9) as u64,
        };
        let thresholds = Thresholds::for_rig(
            &dep.assurance,
            cfg.torque_sensor.noise_std_nm,
            cfg.torque_sensor.resolution_nm,
            cfg.torque_sensor.range_nm,
            cfg.voltage_limit_v(),
            cfg.model.sample_rate_hz,
        );
        let experiment = ExperimentPlan {
            move_angle_rad: cfg.pd.move_angle_deg.to_radians(),
            move_duration_s: cfg.pd.move_duration_s,
            hold_before_s: cfg.experiment.hold_before_s,
            damping_at_end: !dep.adaptive,
            // The adaptive rig holds every move's end with torque feedback: it damps the tip
            // and puts the joint on its setpoint whatever the payload (issue 28).
            hold: if dep.adaptive {
                flexdamp_msg::HoldLaw::TorqueFeedback
            } else {
                flexdamp_msg::HoldLaw::Pd
            },
            // The shell plans the adaptive rig's (`up::Supervisor::new`).
            shaper: crate::sup::schedule::UNSHAPED,
        };
        RunPlan {
            probation_samples: (dep.swap_probation_s * cfg.model.sample_rate_hz).round() as u64,
            duration_ns: (cfg.experiment.duration_s * 1e9) as u64,
            keep_running: false,
            heartbeat_timeout_ns: (dep.heartbeat_timeout_s * 1e9) as u64,
            start_timeout_ns: (dep.start_timeout_s * 1e9) as u64,
            bring_up: crate::sup::adopt::BringUp::Fresh { note: None },
            criteria,
            thresholds,
            experiment,
            dep,
            cfg,
            run_dir,
            controller,
            procs,
            files,
        }
    }

    /// The run goes on in a predecessor's run folder (adoption): every path of the plan that
    /// was in the new folder is in that one, and nothing is written (the folder has its
    /// files, and its `run.json` anchors the recording's clock).
    pub fn rebase(&mut self, run_dir: &Path) {
        let old = std::mem::replace(&mut self.run_dir, run_dir.to_path_buf());
        let moved = |p: &Path| match p.strip_prefix(&old) {
            Ok(rest) => run_dir.join(rest),
            Err(_) => p.to_path_buf(),
        };
        for p in &mut self.procs {
            p.config_path = moved(&p.config_path);
        }
        self.files.clear();
    }

    /// The orphan policy the states carry: `orphan_hold_s`, and the monitors' innovation
    /// limit (∞ when they do not judge it).
    pub fn orphan_policy(&self) -> (u64, f64) {
        (
            (self.dep.orphan_hold_s * 1e9) as u64,
            self.thresholds.innovation_limit,
        )
    }

    /// The loop's sample period (ns).
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.cfg.model.sample_rate_hz) as u64
    }

    /// The re-engagement policy and its quiet test: the persistent-vibration floor (about
    /// 10 mm at the tip) and the saturation level of the monitors' own thresholds.
    pub fn reengage_config(&self) -> crate::sup::reengage::ReengageConfig {
        let a = &self.dep.assurance;
        crate::sup::reengage::ReengageConfig {
            policy: a.reengage,
            quiet_ns: (a.reengage_quiet_s * 1e9) as u64,
            probation_ns: (a.reengage_probation_s * 1e9) as u64,
            window_ns: (self.thresholds.window_s * 1e9) as u64,
            quiet_rms_nm: self.thresholds.persist_floor_nm,
            saturated_v: self.thresholds.saturated_v,
        }
    }

    /// The recording's metadata (`run.json`), now that the run's start is known.
    pub fn run_info(
        &self,
        active_instance: u64,
        started_monotonic_ns: u64,
    ) -> flexdamp_msg::run::RunInfo {
        flexdamp_msg::run::RunInfo {
            controller: self.controller.name.clone(),
            instance: active_instance,
            added_mass_g: self.dep.added_mass_g,
            deployment_prefix: self.cfg.deployment.prefix.clone(),
            sample_rate_hz: self.cfg.model.sample_rate_hz,
            version: env!("CARGO_PKG_VERSION").to_string(),
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs_f64())
                .unwrap_or(0.0),
            started_monotonic_ns,
            attachments: vec![
                self.run_dir.join("rig.toml").display().to_string(),
                self.run_dir.join("deployment.toml").display().to_string(),
            ],
        }
    }

    /// Performs the plan's files: the run's folder, its configurations, the deployment, and
    /// the recording's metadata (`run_info`). Not real-time.
    pub fn write(&self, run_info: &flexdamp_msg::run::RunInfo) -> Result<()> {
        if matches!(self.bring_up, crate::sup::adopt::BringUp::Adopt(_)) {
            return Ok(());
        }
        std::fs::create_dir_all(&self.run_dir)
            .with_context(|| format!("creating the run folder {}", self.run_dir.display()))?;
        let info = (
            self.run_dir.join("run.json"),
            serde_json::to_string_pretty(run_info)?,
        );
        for (path, text) in self.files.iter().chain(std::iter::once(&info)) {
            std::fs::write(path, text.as_bytes())
                .with_context(|| format!("writing {}", path.display()))?;
        }
        Ok(())
    }
}

/// The deployment's controller, refused here, before any process starts, with the cause
/// named: a design file that does not load or run on this loop, a preset that does not
/// design (rather than a crash loop of estimator-proc).
fn deployment_controller(
    dep: &Deployment,
    cfg: &RigConfig,
    base: &Path,
) -> Result<ControllerChoice> {
    if dep.design.is_empty() {
        let c = Controller::from_name("controller", &dep.controller)?;
        if let Controller::Preset(p) = c {
            p.design(cfg)
                .with_context(|| format!("designing the preset {}", p.name()))?;
        }
        return Ok(ControllerChoice::named(c));
    }
    let path = resolve(base, &dep.design);
    let design = flexdamp_model::synthesis::ControllerDesign::load(&path)?;
    flexdamp_control::JointController::new(
        cfg,
        Some(&design),
        crate::sup::controllers::still_move(),
    )
    .with_context(|| format!("refusing the design file {}", path.display()))?;
    Ok(ControllerChoice {
        controller: Controller::Design(path),
        name: design.name.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bridge_runs_above_the_loop_processes_of_its_core() {
        let mut dep = crate::deploy::Deployment::embedded().unwrap();
        // The embedded deployment: rig-sim 79, the loop 80–82, all on CPU 1.
        assert_eq!(bridge_priority(&dep, 79), 83);
        // Already above: kept.
        assert_eq!(bridge_priority(&dep, 90), 90);
        // The loop on another core: nothing to be above.
        for p in ["sensor-proc", "estimator-proc", "actuator-proc"] {
            dep.process.get_mut(p).unwrap().cpu = 0;
        }
        assert_eq!(bridge_priority(&dep, 79), 79);
        // No real-time loop at all: the configured priority.
        let mut plain = crate::deploy::Deployment::embedded().unwrap();
        for p in plain.process.values_mut() {
            p.priority = 0;
        }
        assert_eq!(bridge_priority(&plain, 0), 0);
    }
}
