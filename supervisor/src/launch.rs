//! Starting and stopping a deployment's processes: the binaries beside `rig`, one config file,
//! the loop clock last (so every subscriber is there for its first sample), the actuator
//! first on the way down (so the DAC is at 0 V before anything else stops).

use anyhow::{bail, Context, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_runtime::launch::Launch;
use std::path::{Path, PathBuf};
use std::process::Child;

/// The path of a process binary next to the running `rig`.
pub fn sibling(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the rig binary")?;
    let path = exe
        .parent()
        .map(|d| d.join(name))
        .unwrap_or_else(|| PathBuf::from(name));
    if !path.exists() {
        bail!(
            "{} not found next to {}: build the processes with `cargo build --release --bins`",
            name,
            exe.display()
        );
    }
    Ok(path)
}

/// A running deployment.
pub struct Launched {
    pub dir: PathBuf,
    pub config_path: PathBuf,
    children: Vec<(String, Child)>,
}

impl Launched {
    /// Writes `cfg` into `dir` and starts rig-sim, actuator-proc, estimator-proc (with
    /// `controller`) and sensor-proc, each with the extra arguments `placed` gives for its
    /// name (its priority and CPU, say). Their logs go to `dir`.
    pub fn start(
        cfg: RigConfig,
        controller: &str,
        dir: &Path,
        placed: &dyn Fn(&str) -> Vec<String>,
    ) -> Result<Self> {
        cfg.validate()?;
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let config_path = dir.join("rig.toml");
        std::fs::write(&config_path, cfg.to_toml())?;
        let mut l = Launched {
            dir: dir.to_path_buf(),
            config_path,
            children: Vec::new(),
        };
        l.spawn("rig-sim", &[], placed)?;
        l.spawn("actuator-proc", &[], placed)?;
        l.spawn(
            "estimator-proc",
            &["--controller", controller, "--instance", "1"],
            placed,
        )?;
        std::thread::sleep(std::time::Duration::from_millis(300));
        l.spawn("sensor-proc", &[], placed)?;
        Ok(l)
    }

    fn spawn(
        &mut self,
        name: &str,
        args: &[&str],
        placed: &dyn Fn(&str) -> Vec<String>,
    ) -> Result<()> {
        let child = Launch::new(sibling(name)?, self.dir.join(format!("{name}.log")))
            .args([
                "--config".to_string(),
                self.config_path.display().to_string(),
            ])
            .args(args.iter().copied())
            .args(placed(name))
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        self.children.push((name.to_string(), child));
        Ok(())
    }

    /// SIGTERM, actuator-proc first, and wait for every child.
    pub fn stop(&mut self) {
        self.children
            .sort_by_key(|(n, _)| if n == "actuator-proc" { 0 } else { 1 });
        for (_, c) in &mut self.children {
            if let Ok(pid) = i32::try_from(c.id()) {
                let _ = rustix::process::kill_process(
                    rustix::process::Pid::from_raw(pid).expect("child pid is positive"),
                    rustix::process::Signal::TERM,
                );
            }
            let _ = c.wait();
        }
        self.children.clear();
        if let Ok(cfg) = flexdamp_model::config::RigConfig::load(&self.config_path) {
            if let Ok(d) = flexdamp_runtime::ipc::Domain::new(&cfg.deployment) {
                d.remove_global_segment_after_shutdown();
            }
        }
    }
}

impl Drop for Launched {
    fn drop(&mut self) {
        self.stop();
    }
}
