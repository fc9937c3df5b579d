//! What every process binary does before its loop: logging, signals, configuration.

use flexdamp_model::config::{ConfigError, RigConfig};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// tracing to stderr, human-readable, or JSON when `RIG_LOG_JSON=1`; level from `RUST_LOG`
/// (default info).
pub fn init_logging() {
    use tracing_subscriber::prelude::*;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        // iceoryx2 reports "no config file loaded" at warn level: it is the design here (the
        // deployment builds its config), so its logger is held to errors. ethercrab logs each
        // late or unmatched frame from ethercat-io's TX/RX thread: those are counted and
        // reported from its status tick instead, and its errors come back as values.
        .unwrap_or_else(|_| {
            tracing_subscriber::EnvFilter::new("info,iceoryx2_bb_loggers=error,ethercrab=off")
        });
    let json = std::env::var("RIG_LOG_JSON").is_ok_and(|v| v == "1");
    let fmt = tracing_subscriber::fmt::layer().with_writer(std::io::stderr);
    let fmt = if json {
        fmt.json().boxed()
    } else {
        fmt.boxed()
    };
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(fmt)
        .with(crate::logfwd::ForwardLayer)
        .try_init();
}

/// A flag raised by SIGTERM or SIGINT; the loops poll it.
pub fn termination_flag() -> std::io::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&flag))?;
    }
    Ok(flag)
}

/// Fault injection, for a deployment that enables it: a flag raised by SIGUSR1, which the
/// loop polls and lowers. Without this call SIGUSR1 keeps its default action (the process
/// ends), so a process not started for fault injection is never corrupted by one.
pub fn fault_injection_flag() -> std::io::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&flag))?;
    Ok(flag)
}

/// The configuration from `--config`, or the embedded default.
pub fn load_config(path: Option<&Path>) -> Result<RigConfig, ConfigError> {
    RigConfig::load_or_default(path)
}

/// What every process binary sets up before its loop.
pub struct ProcessContext {
    /// The rig's configuration (`--config`, or the embedded default).
    pub cfg: RigConfig,
    /// Set by SIGTERM or SIGINT: the loop stops at its next check and the process shuts down
    /// in order.
    pub term: Arc<AtomicBool>,
    /// The deployment's iceoryx2 domain (prefix and root path).
    pub deployment: crate::ipc::Domain,
    /// The process's node, named after its role: every port it opens hangs on it.
    pub node: crate::ipc::IpcNode,
    /// Publishes this process's warnings and errors for the recording.
    pub logs: crate::logfwd::LogForwarder,
}

/// Why a process could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The configuration could not be loaded.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The node or a port could not be had.
    #[error(transparent)]
    Ipc(#[from] crate::ipc::IpcError),
    /// The signal handlers could not be installed.
    #[error("installing the signal handlers: {0}")]
    Signals(#[from] std::io::Error),
    /// Another process already holds this role in the deployment.
    #[error(
        "deployment {prefix:?} (root path {root:?}) already runs {role} (pid {pid}): refusing to \
         start a second copy — one loop has one clock, one DAQ and one actuator; stop that one \
         first, or give this one another deployment.prefix"
    )]
    Duplicate {
        /// The role (the node's name).
        role: String,
        /// The pid of the process that holds it.
        pid: i32,
        /// The deployment's prefix.
        prefix: String,
        /// The deployment's root path.
        root: String,
    },
}

/// The roles of a deployment that exactly one process may hold: each is the single writer of
/// its services (sensor-proc: the samples and the conversion trigger; rig-sim: the DAQ's
/// registers and the truth; actuator-proc: the DAC writes and the actuator status).
/// estimator-proc is not among them: a swap runs two instances, and actuator-proc obeys only
/// the active one.
pub const SINGLE_ROLES: [&str; 3] = ["sensor-proc", "rig-sim", "actuator-proc"];

impl ProcessContext {
    /// Logging, configuration (`--config` or the default), SIGTERM/SIGINT flag, the
    /// deployment's iceoryx2 configuration, the cleanup of what dead nodes of this deployment
    /// left behind, and this process's node. Not real-time.
    pub fn start(node_name: &str, config: Option<&Path>) -> Result<Self, StartError> {
        init_logging();
        let cfg = load_config(config)?;
        let term = termination_flag()?;
        let deployment = crate::ipc::Domain::new(&cfg.deployment)?;
        let cleaned = deployment.clean_dead_nodes();
        if cleaned > 0 {
            tracing::info!(
                cleaned,
                "removed the resources of dead nodes of this deployment"
            );
        }
        let node = deployment.node(node_name)?;
        // After our own node exists, so that of two copies started at once neither misses
        // the other (both refuse; the supervisor's restart brings one back).
        if SINGLE_ROLES.contains(&node_name) {
            if let Some(&pid) = deployment.alive_nodes_named(node_name, &node).first() {
                return Err(StartError::Duplicate {
                    role: node_name.to_string(),
                    pid,
                    prefix: cfg.deployment.prefix.clone(),
                    root: cfg.deployment.root_path.clone(),
                });
            }
        }
        let (kind, instance) = match node_name.strip_prefix("estimator-") {
            Some(i) => (
                flexdamp_msg::ProcessKind::Estimator as u32,
                i.parse().unwrap_or(0),
            ),
            None => (
                flexdamp_msg::ProcessKind::LAUNCH_ORDER
                    .into_iter()
                    .find(|k| k.name() == node_name)
                    .map_or(flexdamp_msg::ProcessLog::SUPERVISOR, |k| k as u32),
                0,
            ),
        };
        crate::logfwd::identify(kind, instance);
        let logs = crate::logfwd::LogForwarder::start(&cfg.deployment, node_name);
        Ok(ProcessContext {
            cfg,
            term,
            deployment,
            node,
            logs,
        })
    }

    /// Memory locking, scheduling and pinning as the deployment says; each refusal one
    /// warning. Not real-time (call once, before the loop).
    pub fn enter_realtime(&self) {
        self.enter_realtime_with(None, None);
    }

    /// [`ProcessContext::enter_realtime`] with this process's own priority and CPU (the
    /// supervisor's per-process settings) in place of the deployment's. Not real-time.
    pub fn enter_realtime_with(&self, priority: Option<i32>, cpu: Option<i32>) {
        let d = &self.cfg.deployment;
        let priority = priority.unwrap_or(d.realtime_priority);
        let cpu = cpu.unwrap_or(d.cpu);
        for w in crate::rt::apply_realtime(d.lock_memory, priority, cpu).warnings {
            tracing::warn!("{w}");
        }
    }

    /// Whether SIGTERM or SIGINT arrived. Real-time: yes.
    pub fn terminating(&self) -> bool {
        self.term.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// The command-line options every loop process takes from the supervisor.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CommonArgs {
    /// The rig configuration (TOML); the embedded paper rig without it.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Run under a supervisor: mode, moves and the active instance come from its state, and
    /// nothing is driven before it is heard.
    #[arg(long)]
    pub supervised: bool,
    /// SCHED_FIFO priority (1–99; 0 = default scheduler), overriding
    /// deployment.realtime_priority.
    #[arg(long)]
    pub priority: Option<i32>,
    /// CPU to pin to (−1 = none), overriding deployment.cpu.
    #[arg(long, allow_hyphen_values = true)]
    pub cpu: Option<i32>,
}

/// The bounded spin window of a stage whose input is predictable from the grid
/// ([`crate::rt::SpinWindow`]): estimator-proc and actuator-proc.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SpinArgs {
    /// Poll for the next input from --spin-lead-us before its grid instant to --spin-us
    /// after it, instead of blocking (0 = always block). Only on a core that does not run
    /// the stage feeding this one: a spinning stage starves what runs below it.
    #[arg(long, default_value_t = 0.0)]
    pub spin_us: f64,
    /// How long before the grid instant the spin window opens (µs).
    #[arg(long, default_value_t = 0.0)]
    pub spin_lead_us: f64,
}

impl SpinArgs {
    /// The spin window the arguments describe.
    pub fn window(&self) -> crate::rt::SpinWindow {
        crate::rt::SpinWindow::from_us(self.spin_lead_us, self.spin_us)
    }
}

impl ProcessContext {
    /// Real-time settings from the common options. Not real-time.
    pub fn enter_realtime_from(&self, args: &CommonArgs) {
        self.enter_realtime_with(args.priority, args.cpu);
    }
}
