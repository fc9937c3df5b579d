//! `rig install --systemd`: the deployment as a systemd service on the rig PC, so that the
//! supervisor — the one process nothing else restarts — is restarted when it dies or hangs.
//! Writes the unit file; never starts or enables anything itself.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// The unit's name for a deployment prefix.
pub fn unit_name(prefix: &str) -> String {
    format!(
        "flexdamp-rig-{}.service",
        prefix.trim_end_matches(['_', '-', '.'])
    )
}

/// The unit's text. `rig` and `deployment` are absolute; `working_dir` is where a relative
/// `runs_dir` of the deployment resolves (its folder), `runs` the runs folder itself.
pub fn unit_text(
    rig: &Path,
    deployment: Option<&Path>,
    working_dir: &Path,
    runs: &Path,
    prefix: &str,
) -> String {
    let quoted = |p: &Path| format!("\"{}\"", p.display());
    let config = deployment
        .map(|d| format!(" --config {}", quoted(d)))
        .unwrap_or_default();
    format!(
        "# Written by `rig install --systemd`. Install: copy into /etc/systemd/system (or pass\n\
         # --prefix there), then `systemctl daemon-reload && systemctl enable --now {name}`.\n\
         # Runs go into {runs}.\n\
         [Unit]\n\
         Description=flexdamp rig supervisor (deployment {prefix})\n\
         After=local-fs.target\n\
         \n\
         [Service]\n\
         # The supervisor says READY=1 once the loop controls the joint, pings WATCHDOG=1 from\n\
         # its own tick and reports its mode as STATUS (sd_notify).\n\
         Type=notify\n\
         NotifyAccess=main\n\
         WatchdogSec=5s\n\
         ExecStart={rig} up --keep-running{config}\n\
         ExecStop={rig} down{config}\n\
         WorkingDirectory={wd}\n\
         Restart=on-failure\n\
         RestartSec=2s\n\
         TimeoutStartSec=60s\n\
         TimeoutStopSec=30s\n\
         # SIGTERM to the supervisor alone (it stops the others in order, the actuator first);\n\
         # whatever is left after TimeoutStopSec is killed.\n\
         KillMode=mixed\n\
         # SCHED_FIFO priorities and mlockall for the loop processes.\n\
         LimitRTPRIO=99\n\
         LimitMEMLOCK=infinity\n\
         \n\
         [Install]\n\
         WantedBy=multi-user.target\n",
        name = unit_name(prefix),
        runs = runs.display(),
        rig = quoted(rig),
        wd = working_dir.display(),
    )
}

/// `rig install`: only `--systemd` is an install.
pub fn command(systemd: bool, dir: &Path, config: Option<&Path>) -> Result<()> {
    if !systemd {
        bail!("rig install: expected --systemd (the one kind of install there is)");
    }
    let path = self::systemd(dir, config)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    println!("{}", path.display());
    eprintln!("then: systemctl daemon-reload && systemctl enable --now {name}");
    Ok(())
}

/// `rig install --systemd [--prefix DIR] [--config FILE]`: writes the unit into DIR and says
/// what to run next.
pub fn systemd(dir: &Path, config: Option<&Path>) -> Result<PathBuf> {
    let dep = supervisor::deploy::Deployment::load(config)?;
    let rig = std::env::current_exe()
        .and_then(|p| p.canonicalize())
        .context("locating the rig binary")?;
    let deployment = config
        .map(|c| {
            c.canonicalize()
                .with_context(|| format!("locating the deployment file {}", c.display()))
        })
        .transpose()?;
    let working_dir = match &deployment {
        Some(d) => d.parent().map(Path::to_path_buf).unwrap_or_default(),
        None => std::env::current_dir().context("the working directory")?,
    };
    if !working_dir.is_absolute() {
        bail!(
            "the working directory {} is not absolute",
            working_dir.display()
        );
    }
    let runs = supervisor::deploy::resolve(&working_dir, &dep.runs_dir);
    let cfg = dep.rig_config(&working_dir)?;
    let prefix = &cfg.deployment.prefix;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(unit_name(prefix));
    std::fs::write(
        &path,
        unit_text(&rig, deployment.as_deref(), &working_dir, &runs, prefix),
    )
    .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_unit_restarts_on_failure_watches_and_allows_realtime() {
        let t = unit_text(
            Path::new("/opt/rig/bin/rig"),
            Some(Path::new("/etc/rig/deployment.toml")),
            Path::new("/etc/rig"),
            Path::new("/var/lib/rig/runs"),
            "rig_",
        );
        for line in [
            "Type=notify",
            "NotifyAccess=main",
            "WatchdogSec=5s",
            "Restart=on-failure",
            "LimitRTPRIO=99",
            "LimitMEMLOCK=infinity",
            "ExecStart=\"/opt/rig/bin/rig\" up --keep-running --config \"/etc/rig/deployment.toml\"",
            "ExecStop=\"/opt/rig/bin/rig\" down --config \"/etc/rig/deployment.toml\"",
            "WorkingDirectory=/etc/rig",
            "KillMode=mixed",
        ] {
            assert!(t.lines().any(|l| l == line), "missing {line:?} in\n{t}");
        }
        assert_eq!(unit_name("rig_"), "flexdamp-rig-rig.service");
    }
}
