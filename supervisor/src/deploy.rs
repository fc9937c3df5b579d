//! The deployment description of `rig up`: which processes run, how (binary, configuration,
//! rate, priority, CPU) and how they are restarted. TOML; a file given with `--config` is laid
//! over the embedded default (`assets/deployment.toml`) key by key, so a file names only what
//! it changes, and an unknown key is an error that names it.

use anyhow::{Context, Result};
use flexdamp_model::config::{ConfigError, RigConfig};
use flexdamp_msg::ProcessKind;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The embedded default deployment.
pub const DEFAULT_DEPLOYMENT: &str = include_str!("../assets/deployment.toml");

/// The processes of a deployment (the `[process.NAME]` keys), in launch order: the names of
/// [`ProcessKind::LAUNCH_ORDER`], the one list.
pub const PROCESSES: [&str; 5] = {
    let o = ProcessKind::LAUNCH_ORDER;
    [
        o[0].name(),
        o[1].name(),
        o[2].name(),
        o[3].name(),
        o[4].name(),
    ]
};

/// When a process that failed is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Restart {
    /// After every failure, with backoff, up to `max_restarts`.
    Always,
    /// Never: a failure is final (the rest runs on).
    Never,
}

/// One process's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// A binary name (looked up next to `rig`) or a path.
    pub binary: String,
    /// This process's own rig configuration; "" = the deployment's.
    pub config: String,
    /// rig-sim: its step rate; sensor-proc: the loop rate. Not accepted for the others.
    pub rate_hz: Option<f64>,
    /// SCHED_FIFO priority (0: normal scheduling).
    pub priority: i32,
    /// The CPU it is pinned to (−1: none).
    pub cpu: i32,
    /// estimator-proc and actuator-proc: the bounded spin window around the grid instant of
    /// their next input (µs; 0 = always block). See `flexdamp_runtime::rt::SpinWindow`.
    #[serde(default)]
    pub spin_us: f64,
    /// How long before the grid instant the spin window opens (µs).
    #[serde(default)]
    pub spin_lead_us: f64,
    /// Whether a failed process is started again.
    pub restart: Restart,
    /// Restarts after which a failing process is left down.
    pub max_restarts: u32,
    /// The first restart's delay (s); it doubles with every restart.
    pub backoff_initial_s: f64,
    /// The longest delay between restarts (s).
    pub backoff_max_s: f64,
}

impl ProcessSpec {
    /// The command-line options that place a loop process: its priority, its CPU and its
    /// spin window. `rig up` and `rig bench latency` start processes with the same ones.
    pub fn placement_args(&self) -> Vec<String> {
        let mut args = vec![
            "--priority".into(),
            self.priority.to_string(),
            "--cpu".into(),
            self.cpu.to_string(),
        ];
        if self.spin_us > 0.0 {
            args.extend([
                "--spin-us".into(),
                self.spin_us.to_string(),
                "--spin-lead-us".into(),
                self.spin_lead_us.to_string(),
            ]);
        }
        args
    }
}

/// The controllers an adaptive deployment can run: PD (its moves shaped) and the presets
/// whose design model takes a payload.
pub const ADAPTIVE_CONTROLLERS: [&str; 3] = ["pd", "lqr-tuned", "h2-tuned"];

/// A deployment of `rig up`: the rig, the controller, the supervisor's deadlines and
/// judges, the runtime monitors, and each process's settings (`assets/deployment.toml`
/// documents every key).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Deployment {
    /// The rig's configuration file ("" = the paper's rig), relative to the deployment file.
    pub rig_config: String,
    /// The damping controller: a preset's name, or "pd" (no damping).
    pub controller: String,
    /// A design file written by `rig design --out FILE` ("" = none), in `controller`'s place.
    pub design: String,
    /// The simulated rig's added mass at the tip (g).
    pub added_mass_g: f64,
    /// The seed of the simulated sensors' noise.
    pub seed: u64,
    /// Where each run's folder is made, relative to the deployment file.
    pub runs_dir: String,
    /// The live view's HOST:PORT ("" = off).
    pub foxglove: String,
    /// The payload-aware rig (issue 17): moves shaped for the identified payload, damping
    /// after the ringing is identified, the damping design scheduled for the payload.
    pub adaptive: bool,
    /// Where the rig's I/O is: "sim" or "ethercat:IFACE" (`deployment.io` of every
    /// process's configuration).
    pub io: String,
    /// A process whose heartbeat stops for this long has failed (s).
    pub heartbeat_timeout_s: f64,
    /// A started process must send its first heartbeat within this long (s).
    pub start_timeout_s: f64,
    /// How long the loop runs on its last state with no supervisor before it holds safe on
    /// its own (s); see [`flexdamp_msg::SupervisorState::orphan_hold_ns`].
    pub orphan_hold_s: f64,
    /// A new estimator instance is ready after this many commands with a finite innovation.
    pub ready_samples: u64,
    /// A swap's shadow instance is ready after this many good samples in a row.
    pub swap_ready_samples: u64,
    /// A shadow's innovation may be at most this many times the active instance's (plus the
    /// floor).
    pub swap_innovation_ratio: f64,
    /// … plus this much (the norm of the angle and torque residuals).
    pub swap_innovation_floor: f64,
    /// A shadow's command must stay within this many times the voltage limit.
    pub swap_request_limit_factor: f64,
    /// A shadow not ready within this long abandons the swap (s).
    pub swap_timeout_s: f64,
    /// After a swap the replaced instance runs on in shadow this long (s), so that a
    /// fallback to it is immediate.
    pub swap_probation_s: f64,
    /// Before a swap, the new design must stabilize the rig's model (closed-loop spectral
    /// radius < 1 with its own estimator).
    pub swap_model_check: bool,
    /// `rig inject` may corrupt the loop (tests and campaigns only).
    pub fault_injection: bool,
    /// The runtime monitors' thresholds (`[assurance]`).
    pub assurance: crate::sup::assurance::AssuranceConfig,
    /// Each process's settings, by name (`[process.NAME]`).
    pub process: BTreeMap<String, ProcessSpec>,
}

fn merge(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

fn invalid(key: impl Into<String>, value: impl std::fmt::Debug, expected: &str) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        value: format!("{value:?}"),
        expected: expected.into(),
    }
}

impl Deployment {
    /// The embedded default.
    pub fn embedded() -> Result<Self> {
        Self::from_toml_str("", "the embedded deployment")
    }

    /// `text` laid over the embedded default, then validated.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self> {
        let mut base: toml::Value =
            toml::from_str(DEFAULT_DEPLOYMENT).context("the embedded deployment is not TOML")?;
        let over: toml::Value = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: format!(" in {origin}"),
            message: e.to_string(),
        })?;
        if let Some(toml::Value::Table(ps)) = over.get("process") {
            for name in ps.keys() {
                if !PROCESSES.contains(&name.as_str()) {
                    return Err(invalid(
                        format!("process.{name}"),
                        name,
                        &format!("one of {}", PROCESSES.join(", ")),
                    )
                    .into());
                }
            }
        }
        merge(&mut base, over);
        let d: Deployment = base
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Parse {
                origin: format!(" in {origin}"),
                message: e.to_string(),
            })?;
        d.validate()?;
        Ok(d)
    }

    /// The deployment in `path` laid over the embedded default, or the default itself.
    pub fn load(path: Option<&Path>) -> Result<Self> {
        match path {
            None => Self::embedded(),
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading the deployment {}", p.display()))?;
                Self::from_toml_str(&text, &p.display().to_string())
            }
        }
    }

    /// Checks every key's domain and the keys that depend on each other (the adaptive rig's
    /// controller, the live view's address, each process's settings and rate, the
    /// deadlines, the swap's judges, the `[assurance]` table); the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.adaptive
            && !(self.design.is_empty() && ADAPTIVE_CONTROLLERS.contains(&self.controller.as_str()))
        {
            let has = if self.design.is_empty() {
                format!("controller = {:?}", self.controller)
            } else {
                format!("design = {:?}", self.design)
            };
            return Err(invalid(
                "adaptive",
                true,
                &format!(
                    "controller = \"pd\" (shaped moves only), \"lqr-tuned\" or \"h2-tuned\" (the \
                     presets made for a payload) and no design file; this deployment has {has}"
                ),
            ));
        }
        if !self.foxglove.is_empty() {
            use flexdamp_msg::run::LiveAddr;
            if let Err(why) = LiveAddr::parse_reason(&self.foxglove) {
                return Err(invalid(
                    "foxglove",
                    &self.foxglove,
                    &format!("{} ({why})", LiveAddr::EXPECTED),
                ));
            }
        }
        for name in self.process.keys() {
            if !PROCESSES.contains(&name.as_str()) {
                return Err(invalid(
                    format!("process.{name}"),
                    name,
                    &format!("one of {}", PROCESSES.join(", ")),
                ));
            }
        }
        for name in PROCESSES {
            let Some(p) = self.process.get(name) else {
                return Err(invalid(format!("process.{name}"), "missing", "a table"));
            };
            let key = |k: &str| format!("process.{name}.{k}");
            if p.binary.trim().is_empty() {
                return Err(invalid(key("binary"), &p.binary, "a binary name or path"));
            }
            if !(0..=99).contains(&p.priority) {
                return Err(invalid(
                    key("priority"),
                    p.priority,
                    "0 (default scheduler) to 99",
                ));
            }
            if p.cpu < -1 {
                return Err(invalid(key("cpu"), p.cpu, "a CPU index, or -1 for none"));
            }
            for (k, v) in [
                ("backoff_initial_s", p.backoff_initial_s),
                ("backoff_max_s", p.backoff_max_s),
            ] {
                if !(v.is_finite() && v > 0.0 && v <= 600.0) {
                    return Err(invalid(key(k), v, "a time in (0, 600] s"));
                }
            }
            if p.backoff_max_s < p.backoff_initial_s {
                return Err(invalid(
                    key("backoff_max_s"),
                    p.backoff_max_s,
                    "at least backoff_initial_s",
                ));
            }
            for (k, v) in [("spin_us", p.spin_us), ("spin_lead_us", p.spin_lead_us)] {
                if !(v.is_finite() && (0.0..=100_000.0).contains(&v)) {
                    return Err(invalid(key(k), v, "0 to 100000 µs"));
                }
                if v > 0.0 && !matches!(name, "estimator-proc" | "actuator-proc") {
                    return Err(invalid(
                        key(k),
                        v,
                        "0: only estimator-proc and actuator-proc wait for an input on the grid",
                    ));
                }
            }
            match (name, p.rate_hz) {
                ("rig-sim", Some(r)) if !(r.is_finite() && (1000.0..=100_000.0).contains(&r)) => {
                    return Err(invalid(key("rate_hz"), r, "1000 to 100000 Hz"));
                }
                ("sensor-proc", Some(r)) if !(r.is_finite() && (10.0..=10_000.0).contains(&r)) => {
                    return Err(invalid(key("rate_hz"), r, "10 to 10000 Hz"));
                }
                ("rig-sim" | "sensor-proc", _) | (_, None) => {}
                (_, Some(r)) => {
                    return Err(invalid(
                        key("rate_hz"),
                        r,
                        "no rate: only rig-sim and sensor-proc have one (the others follow the loop)",
                    ));
                }
            }
        }
        // Heartbeats come every 0.1 s: a deadline must cover a few of them.
        for (k, v, lo) in [
            ("heartbeat_timeout_s", self.heartbeat_timeout_s, 0.25),
            ("start_timeout_s", self.start_timeout_s, 0.25),
        ] {
            if !(v.is_finite() && v >= lo && v <= 600.0) {
                return Err(invalid(k, v, &format!("a time in [{lo}, 600] s")));
            }
        }
        // Several state republications (every 0.1 s) must fit in it, or a busy supervisor
        // would orphan its own loop.
        if !(self.orphan_hold_s.is_finite() && (0.5..=3600.0).contains(&self.orphan_hold_s)) {
            return Err(invalid(
                "orphan_hold_s",
                self.orphan_hold_s,
                "a time in [0.5, 3600] s",
            ));
        }
        if !(self.added_mass_g.is_finite() && (0.0..=2000.0).contains(&self.added_mass_g)) {
            return Err(invalid("added_mass_g", self.added_mass_g, "0 to 2000 g"));
        }
        for (k, v) in [
            ("ready_samples", self.ready_samples),
            ("swap_ready_samples", self.swap_ready_samples),
        ] {
            if v == 0 || v > 10_000 {
                return Err(invalid(k, v, "1 to 10000"));
            }
        }
        for (k, v, lo, hi) in [
            (
                "swap_innovation_ratio",
                self.swap_innovation_ratio,
                0.0,
                1e6,
            ),
            (
                "swap_innovation_floor",
                self.swap_innovation_floor,
                0.0,
                1e6,
            ),
            (
                "swap_request_limit_factor",
                self.swap_request_limit_factor,
                0.1,
                100.0,
            ),
            ("swap_timeout_s", self.swap_timeout_s, 0.05, 600.0),
            ("swap_probation_s", self.swap_probation_s, 0.0, 3600.0),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(invalid(k, v, &format!("a number from {lo} to {hi}")));
            }
        }
        if let Err((key, value, expected)) = self.assurance.validate() {
            return Err(ConfigError::Invalid {
                key,
                value,
                expected,
            });
        }
        let known = self.controller == "pd"
            || flexdamp_model::presets::PRESETS.contains(&self.controller.as_str());
        if self.design.is_empty() && !known {
            return Err(invalid(
                "controller",
                &self.controller,
                &format!(
                    "pd or one of {}",
                    flexdamp_model::presets::PRESETS.join(", ")
                ),
            ));
        }
        Ok(())
    }

    /// The settings of process `name` (a name of [`PROCESSES`]; panics on any other).
    pub fn spec(&self, name: &str) -> &ProcessSpec {
        &self.process[name]
    }

    /// The rig configuration every process gets: `rig_config` (or the paper's rig) with the
    /// rates of rig-sim and sensor-proc applied.
    pub fn rig_config(&self, base_dir: &Path) -> Result<RigConfig> {
        let mut cfg = if self.rig_config.is_empty() {
            RigConfig::paper()
        } else {
            RigConfig::load(&resolve(base_dir, &self.rig_config))?
        };
        if let Some(r) = self.spec("rig-sim").rate_hz {
            cfg.deployment.sim_rate_hz = r;
        }
        if let Some(r) = self.spec("sensor-proc").rate_hz {
            cfg.model.sample_rate_hz = r;
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// A path of the deployment file, relative to the folder the file is in.
pub fn resolve(base_dir: &Path, p: &str) -> PathBuf {
    let p = PathBuf::from(p);
    if p.is_absolute() {
        p
    } else {
        base_dir.join(p)
    }
}

/// Waits up to `timeout` for a `rig up` child to exit by itself (it was sent `rig down`),
/// then kills it; either way it is reaped.
pub fn wait_or_kill(mut child: std::process::Child, timeout: std::time::Duration) {
    let t = std::time::Instant::now();
    while t.elapsed() < timeout {
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// A deployment of its own, for a benchmark or a campaign: a fresh folder under the temp
/// dir, the paper's rig under a prefix and root path of its own, and a deployment file (the
/// embedded default with `extra` TOML laid over it).
pub struct Scratch {
    /// Its folder (under the temp dir), holding the rig configuration, the deployment file and
    /// the run folders.
    pub dir: PathBuf,
    /// The paper's rig under the scratch deployment's own prefix and root path.
    pub cfg: RigConfig,
    /// The deployment file.
    pub file: PathBuf,
}

/// Whatever its user did to it (a killed supervisor leaves its loop running), a scratch
/// deployment stops in order when it goes.
impl Drop for Scratch {
    fn drop(&mut self) {
        if let Err(e) = crate::orphans::stop(&self.cfg.deployment) {
            tracing::warn!("stopping the scratch deployment's orphaned processes: {e:#}");
        }
    }
}

impl Scratch {
    /// A scratch deployment tagged `tag` (the prefix is `tag`, the pid and `_`), with `extra` TOML
    /// laid over the embedded default.
    pub fn new(tag: &str, extra: &str) -> Result<Self> {
        let prefix = format!("{tag}{}_", std::process::id());
        let dir = std::env::temp_dir().join(format!("rig-{prefix}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)?;
        let mut cfg = RigConfig::paper();
        cfg.deployment.prefix = prefix;
        cfg.deployment.root_path = format!("{}/iox/", dir.display());
        cfg.validate()?;
        let rig_toml = dir.join("rig.toml");
        std::fs::write(&rig_toml, cfg.to_toml())?;
        let file = dir.join("deployment.toml");
        std::fs::write(
            &file,
            format!(
                "rig_config = {:?}\nruns_dir = {:?}\n{extra}",
                rig_toml.display().to_string(),
                dir.join("runs").display().to_string()
            ),
        )?;
        Ok(Scratch { dir, cfg, file })
    }

    /// A deployment of its own that is `dep` with the rig configuration `cfg`: both written
    /// into a folder and prefix named after `tag`, the run folders beneath it.
    pub fn with(tag: &str, mut cfg: RigConfig, dep: &Deployment) -> Result<Self> {
        let prefix = format!("{tag}{}_", std::process::id());
        let dir = std::env::temp_dir().join(format!("rig-{prefix}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)?;
        cfg.deployment.prefix = prefix;
        cfg.deployment.root_path = format!("{}/iox/", dir.display());
        cfg.validate()?;
        let rig_toml = dir.join("rig.toml");
        std::fs::write(&rig_toml, cfg.to_toml())?;
        let mut dep = dep.clone();
        dep.rig_config = rig_toml.display().to_string();
        dep.runs_dir = dir.join("runs").display().to_string();
        dep.io = cfg.deployment.io.to_string();
        let file = dir.join("deployment.toml");
        std::fs::write(&file, toml::to_string(&dep)?)?;
        Ok(Scratch { dir, cfg, file })
    }

    /// Starts `rig up --keep-running` on it, logging into `log`.
    pub fn spawn_up(&self, log: &str) -> Result<std::process::Child> {
        flexdamp_runtime::launch::Launch::new(std::env::current_exe()?, self.dir.join(log))
            .args(["up", "--keep-running", "--config"])
            .args([self.file.display().to_string()])
            .spawn()
            .context("starting rig up")
    }

    /// The newest run folder.
    pub fn latest_run(&self) -> Result<PathBuf> {
        std::fs::read_dir(self.dir.join("runs"))?
            .flatten()
            .map(|e| e.path())
            .max()
            .ok_or_else(|| anyhow::anyhow!("no run folder in {}", self.dir.display()))
    }
}

/// The `q` quantile of `v` (nearest rank), None for no values.
pub fn percentile(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    Some(s[((s.len() - 1) as f64 * q).round() as usize])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_is_valid_and_complete() {
        let d = Deployment::embedded().unwrap();
        assert_eq!(d.process.len(), PROCESSES.len());
        assert_eq!(d.spec("sensor-proc").rate_hz, Some(200.0));
        assert_eq!(d.controller, "h2-tuned");
    }

    #[test]
    fn the_spin_window_reaches_the_command_line_only_where_it_is_set() {
        let d = Deployment::embedded().unwrap();
        assert_eq!(
            d.spec("actuator-proc").placement_args(),
            ["--priority", "82", "--cpu", "1"],
            "off by default"
        );
        let on = Deployment::from_toml_str(
            "[process.actuator-proc]\ncpu = 0\nspin_us = 300.0\nspin_lead_us = 50.0\n",
            "test",
        )
        .unwrap();
        let a = on.spec("actuator-proc").placement_args();
        assert!(a.windows(2).any(|w| w[0] == "--spin-us" && w[1] == "300"));
        assert!(a
            .windows(2)
            .any(|w| w[0] == "--spin-lead-us" && w[1] == "50"));
        assert!(a.windows(2).any(|w| w[0] == "--cpu" && w[1] == "0"));
        assert!(!on
            .spec("estimator-proc")
            .placement_args()
            .contains(&"--spin-us".to_string()));
    }

    #[test]
    fn a_file_overrides_only_what_it_names() {
        let d = Deployment::from_toml_str(
            "controller = \"lqr-tuned\"\n[process.estimator-proc]\npriority = 40\n",
            "test",
        )
        .unwrap();
        assert_eq!(d.controller, "lqr-tuned");
        assert_eq!(d.spec("estimator-proc").priority, 40);
        assert_eq!(d.spec("estimator-proc").max_restarts, 5);
    }

    #[test]
    fn adaptive_needs_a_controller_made_for_a_payload() {
        for ok in ["pd", "h2-tuned", "lqr-tuned"] {
            let d = Deployment::from_toml_str(
                &format!("adaptive = true\ncontroller = \"{ok}\"\n"),
                "test",
            )
            .unwrap();
            assert!(d.adaptive);
        }
        let e = Deployment::from_toml_str("adaptive = true\ncontroller = \"h2-paper\"\n", "test")
            .unwrap_err();
        let text = format!("{e:#}");
        assert!(
            text.contains("adaptive") && text.contains("controller = \"h2-paper\""),
            "{text}"
        );
    }

    #[test]
    fn bad_input_names_the_field() {
        for (text, needle) in [
            (
                "[process.estimator-proc]\npriority = 140\n",
                "process.estimator-proc.priority",
            ),
            (
                "[process.actuator-proc]\nrate_hz = 500.0\n",
                "process.actuator-proc.rate_hz",
            ),
            (
                "[process.sensor-proc]\nspin_us = 100.0\n",
                "process.sensor-proc.spin_us",
            ),
            (
                "[process.actuator-proc]\nspin_lead_us = -5.0\n",
                "process.actuator-proc.spin_lead_us",
            ),
            ("[process.nonsense]\nbinary = \"x\"\n", "process.nonsense"),
            ("controller = \"fast\"\n", "controller"),
            ("heartbeat_timeout_s = -1.0\n", "heartbeat_timeout_s"),
            ("heartbeat_timeout_s = \"soon\"\n", "heartbeat_timeout_s"),
            ("[process.rig-sim]\nrestart = \"sometimes\"\n", "sometimes"),
            ("[process.rig-sim]\nbogus = 1\n", "bogus"),
        ] {
            let e = Deployment::from_toml_str(text, "test").unwrap_err();
            assert!(
                format!("{e:#}").contains(needle),
                "{text:?} gave {e:#}, which does not name {needle}"
            );
        }
    }
}
