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

/// The service's user: the loop runs as it, never as root.
pub const SERVICE_USER: &str = "flexdamp";

/// What the unit is, decided from the deployment: every setting that depends on it, typed,
/// so that the unit's text and the test that runs the deployment "as the unit would" are
/// made from one description.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitSpec {
    /// The unit's file name ([`unit_name`] of the deployment's prefix).
    pub name: String,
    /// The rig configuration file the unit's `rig up` is given.
    pub rig: PathBuf,
    /// The deployment file it is given (None: the embedded default).
    pub deployment: Option<PathBuf>,
    /// The deployment's prefix.
    pub prefix: String,
    /// The user the service runs as ([`SERVICE_USER`]).
    pub user: String,
    /// The only capabilities the processes hold: real-time scheduling (`CAP_SYS_NICE`) and
    /// locked memory (`CAP_IPC_LOCK`), and raw sockets (`CAP_NET_RAW`) where `io` is a
    /// fieldbus.
    pub capabilities: Vec<&'static str>,
    /// The deployment's iceoryx2 root path: shared with the operator's `rig` commands, so it
    /// stays in the host's file system (writable), and created before the start.
    pub iox_root: PathBuf,
    /// /tmp private to the service, unless the iceoryx2 root path is under it.
    pub private_tmp: bool,
    /// Only loopback IP (the live view on 127.0.0.1, or none); a live view on another address
    /// needs the network.
    pub loopback_only: bool,
}

impl UnitSpec {
    /// The unit for a deployment and its rig configuration.
    pub fn new(
        rig: &Path,
        deployment: Option<&Path>,
        dep: &supervisor::deploy::Deployment,
        cfg: &flexdamp_model::config::RigConfig,
    ) -> Self {
        let mut capabilities = vec!["CAP_SYS_NICE", "CAP_IPC_LOCK"];
        if cfg.deployment.io != flexdamp_model::config::RigIoKind::Sim {
            capabilities.push("CAP_NET_RAW");
        }
        let iox_root = PathBuf::from(&cfg.deployment.root_path);
        let loopback_only = dep.foxglove.is_empty()
            || dep
                .foxglove
                .parse::<std::net::SocketAddr>()
                .is_ok_and(|a| a.ip().is_loopback())
            || dep.foxglove.starts_with("localhost:");
        UnitSpec {
            name: unit_name(&cfg.deployment.prefix),
            rig: rig.to_path_buf(),
            deployment: deployment.map(Path::to_path_buf),
            prefix: cfg.deployment.prefix.clone(),
            user: SERVICE_USER.to_string(),
            capabilities,
            private_tmp: !iox_root.starts_with("/tmp"),
            iox_root,
            loopback_only,
        }
    }

    /// setpriv(1)'s arguments that run a command as the unit runs its processes: its user,
    /// its ambient capabilities and bounding set, no new privileges.
    pub fn setpriv_args(&self) -> Vec<String> {
        let caps: Vec<String> = self
            .capabilities
            .iter()
            .map(|c| format!("+{}", c.trim_start_matches("CAP_").to_lowercase()))
            .collect();
        let caps = caps.join(",");
        vec![
            format!("--reuid={}", self.user),
            format!("--regid={}", self.user),
            "--init-groups".into(),
            format!("--inh-caps=-all,{caps}"),
            format!("--ambient-caps=-all,{caps}"),
            format!("--bounding-set=-all,{caps}"),
            "--no-new-privs".into(),
        ]
    }

    /// The unit file.
    pub fn text(&self) -> String {
        let quoted = |p: &Path| format!("\"{}\"", p.display());
        let config = self
            .deployment
            .as_deref()
            .map(|d| format!(" --config {}", quoted(d)))
            .unwrap_or_default();
        let caps = self.capabilities.join(" ");
        let families = if self.capabilities.contains(&"CAP_NET_RAW") {
            "AF_UNIX AF_INET AF_INET6 AF_NETLINK AF_PACKET"
        } else {
            "AF_UNIX AF_INET AF_INET6 AF_NETLINK"
        };
        let ip = if self.loopback_only {
            "# The live view, if any, is on loopback: no other IP traffic.\n\
             IPAddressDeny=any\n\
             IPAddressAllow=localhost\n"
                .to_string()
        } else {
            "# The live view serves another address: IP stays open.\n".to_string()
        };
        let tmp = if self.private_tmp {
            "PrivateTmp=yes\n".to_string()
        } else {
            format!(
                "# /tmp stays shared: the iceoryx2 root path {} is in it, and the operator's `rig`\n\
                 # commands must find the deployment there.\n\
                 PrivateTmp=no\n",
                self.iox_root.display()
            )
        };
        format!(
            "# Written by `rig install --systemd`. Install: create the service's user\n\
             # (`useradd --system --no-create-home --shell /usr/sbin/nologin {user}`), copy this file\n\
             # into /etc/systemd/system (or pass --prefix there), then\n\
             # `systemctl daemon-reload && systemctl enable --now {name}`.\n\
             # Runs go into /var/lib/flexdamp/runs (the state directory).\n\
             [Unit]\n\
             Description=flexdamp rig supervisor (deployment {prefix})\n\
             After=local-fs.target network.target\n\
             \n\
             [Service]\n\
             # The supervisor says READY=1 once the loop controls the joint, pings WATCHDOG=1 from\n\
             # its own tick and reports its mode as STATUS (sd_notify).\n\
             Type=notify\n\
             NotifyAccess=main\n\
             WatchdogSec=5s\n\
             # The iceoryx2 root path, made on the host (+: outside the sandbox) for the user.\n\
             ExecStartPre=+/usr/bin/install -d -o {user} -g {user} -m 0750 {root}\n\
             ExecStart={rig} up --keep-running{config} --runs-dir /var/lib/flexdamp/runs\n\
             # A live supervisor stops everything in order (the actuator first). After a crash\n\
             # systemd runs this too, with no supervisor: then it does nothing, and the loop is\n\
             # left running for the restarted supervisor to adopt.\n\
             ExecStop={rig} down --supervisor-only{config}\n\
             WorkingDirectory=/var/lib/flexdamp\n\
             StateDirectory=flexdamp\n\
             StateDirectoryMode=0750\n\
             Restart=on-failure\n\
             RestartSec=500ms\n\
             TimeoutStartSec=60s\n\
             TimeoutStopSec=30s\n\
             # The supervisor alone is the service's main process: when it dies, or its watchdog\n\
             # kills it, the loop processes are not killed with it; they run on (holding safe on\n\
             # their own after orphan_hold_s) and the restarted supervisor adopts them.\n\
             KillMode=process\n\
             User={user}\n\
             Group={user}\n\
             # Only what the loop needs: SCHED_FIFO and mlockall (and raw sockets for a fieldbus).\n\
             AmbientCapabilities={caps}\n\
             CapabilityBoundingSet={caps}\n\
             NoNewPrivileges=yes\n\
             LimitRTPRIO=99\n\
             LimitMEMLOCK=infinity\n\
             # The file system is read-only but for the state directory and the iceoryx2 root path;\n\
             # /dev/shm (the loop's shared memory) is the host's.\n\
             ProtectSystem=strict\n\
             ReadWritePaths={root}\n\
             ProtectHome=yes\n\
             {tmp}\
             PrivateDevices=yes\n\
             DevicePolicy=closed\n\
             ProtectKernelTunables=yes\n\
             ProtectKernelModules=yes\n\
             ProtectKernelLogs=yes\n\
             ProtectControlGroups=yes\n\
             ProtectClock=yes\n\
             ProtectHostname=yes\n\
             ProtectProc=invisible\n\
             RestrictNamespaces=yes\n\
             RestrictSUIDSGID=yes\n\
             LockPersonality=yes\n\
             MemoryDenyWriteExecute=yes\n\
             # Real time is what the loop is for: RestrictRealtime stays off.\n\
             RestrictRealtime=no\n\
             # The loop's shared memory must survive a restart of the supervisor.\n\
             RemoveIPC=no\n\
             RestrictAddressFamilies={families}\n\
             {ip}\
             SystemCallArchitectures=native\n\
             SystemCallFilter=@system-service\n\
             SystemCallFilter=~@privileged @debug @mount @reboot @swap @cpu-emulation @obsolete\n\
             SystemCallErrorNumber=EPERM\n\
             UMask=0027\n\
             \n\
             [Install]\n\
             WantedBy=multi-user.target\n",
            name = self.name,
            prefix = self.prefix,
            user = self.user,
            rig = quoted(&self.rig),
            root = self.iox_root.display(),
        )
    }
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
    let cfg = dep.rig_config(&working_dir)?;
    let spec = UnitSpec::new(&rig, deployment.as_deref(), &dep, &cfg);
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(&spec.name);
    std::fs::write(&path, spec.text()).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(io: &str, foxglove: &str) -> UnitSpec {
        let mut dep = supervisor::deploy::Deployment::load(None).unwrap();
        dep.foxglove = foxglove.into();
        let mut cfg = flexdamp_model::config::RigConfig::paper();
        cfg.deployment.io = flexdamp_model::config::RigIoKind::parse(io).unwrap();
        UnitSpec::new(
            Path::new("/opt/rig/bin/rig"),
            Some(Path::new("/etc/rig/deployment.toml")),
            &dep,
            &cfg,
        )
    }

    #[test]
    fn the_unit_restarts_the_supervisor_alone_and_keeps_the_loop() {
        let t = spec("sim", "").text();
        for line in [
            "Type=notify",
            "NotifyAccess=main",
            "WatchdogSec=5s",
            "Restart=on-failure",
            "KillMode=process",
            "User=flexdamp",
            "AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK",
            "CapabilityBoundingSet=CAP_SYS_NICE CAP_IPC_LOCK",
            "NoNewPrivileges=yes",
            "ProtectSystem=strict",
            "StateDirectory=flexdamp",
            "RemoveIPC=no",
            "IPAddressDeny=any",
            "PrivateTmp=no",
            "ExecStart=\"/opt/rig/bin/rig\" up --keep-running --config \"/etc/rig/deployment.toml\" --runs-dir /var/lib/flexdamp/runs",
            "ExecStop=\"/opt/rig/bin/rig\" down --supervisor-only --config \"/etc/rig/deployment.toml\"",
        ] {
            assert!(t.lines().any(|l| l == line), "missing {line:?} in\n{t}");
        }
        assert_eq!(unit_name("rig_"), "flexdamp-rig-rig.service");
    }

    #[test]
    fn a_fieldbus_gets_raw_sockets_and_a_wide_live_view_the_network() {
        let t = spec("ethercat:eth1", "0.0.0.0:8765").text();
        assert!(t.contains("AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK CAP_NET_RAW"));
        assert!(t.contains("AF_PACKET"));
        assert!(!t.contains("IPAddressDeny=any"), "{t}");
        assert!(spec("sim", "127.0.0.1:8765").loopback_only);
        let s = spec("sim", "");
        assert_eq!(
            s.setpriv_args()[3],
            "--inh-caps=-all,+sys_nice,+ipc_lock",
            "{:?}",
            s.setpriv_args()
        );
    }
}
