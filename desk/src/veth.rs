//! A veth pair for a simulated EtherCAT segment on this machine: the MainDevice on one end,
//! `rig-sim --ethercat` on the other. Made with `ip link` (iproute2), so it needs root
//! (CAP_NET_ADMIN); deleted again when dropped, whatever happened in between. Also what a
//! bus fault class takes down and up again (`ip link set … down`).

use anyhow::{bail, Context, Result};
use std::path::Path;
use std::process::Command;

/// A veth pair that is deleted again whatever happens.
#[derive(Debug)]
pub struct Veth {
    /// The MainDevice's end.
    pub a: String,
    /// The simulated segment's end.
    pub b: String,
}

fn ip(args: &[&str]) -> Result<std::process::Output> {
    Command::new("ip").args(args).output().with_context(|| {
        format!(
            "`ip {}` could not run: a simulated EtherCAT segment needs iproute2 (`ip`)",
            args.join(" ")
        )
    })
}

/// `ip ARGS`, an error with its stderr when it fails.
fn ip_ok(args: &[&str]) -> Result<()> {
    let out = ip(args)?;
    if !out.status.success() {
        bail!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

impl Veth {
    /// A fresh pair named after `tag` (at most 4 characters) and this process, both ends up.
    /// Errors, saying why, without root or without `ip`.
    pub fn new(tag: &str) -> Result<Veth> {
        // SAFETY: geteuid(2) has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            bail!(
                "a simulated EtherCAT segment needs root: a veth pair (CAP_NET_ADMIN) and raw \
                 sockets (CAP_NET_RAW)"
            );
        }
        if tag.len() > 4 {
            bail!("veth tag {tag:?}: expected at most 4 characters (interface names have 15)");
        }
        let pid = std::process::id();
        let (a, b) = (format!("ec{tag}a{pid}"), format!("ec{tag}b{pid}"));
        // A pair of a previous process of the same pid is stale.
        let _ = ip(&["link", "del", &a]);
        ip_ok(&["link", "add", &a, "type", "veth", "peer", "name", &b])?;
        let veth = Veth { a, b };
        for end in [&veth.a, &veth.b] {
            // No IPv6 chatter on the link: only EtherCAT frames.
            let _ = std::fs::write(format!("/proc/sys/net/ipv6/conf/{end}/disable_ipv6"), "1");
            veth.set(end, true)?;
        }
        Ok(veth)
    }

    /// `ip link set END up|down`: one end's link, as a cable pulled and plugged back.
    pub fn set(&self, end: &str, up: bool) -> Result<()> {
        ip_ok(&["link", "set", end, if up { "up" } else { "down" }])
    }
}

impl Drop for Veth {
    fn drop(&mut self) {
        // Deleting one end deletes the pair.
        let _ = Command::new("ip").args(["link", "del", &self.a]).output();
    }
}

/// A simulated EtherCAT segment of a deployment's own: a veth pair, and rig-sim answering
/// as the rig's terminals on its far end, in that deployment (so that strikes, payloads and
/// the truth work as with `io = "sim"`).
pub struct Segment {
    sim: Option<std::process::Child>,
    /// The pair: the MainDevice on `a`, the terminals on `b`.
    pub veth: Veth,
}

impl Segment {
    /// Starts `rig-sim --ethercat` on the pair's far end, and waits until it serves.
    pub fn start(veth: Veth, dir: &Path, rig_toml: &Path) -> Result<Segment> {
        let log = dir.join("segment.log");
        let sim = flexdamp_runtime::launch::Launch::new(
            supervisor::launch::sibling("rig-sim")?,
            log.clone(),
        )
        .args([
            "--config".to_string(),
            rig_toml.display().to_string(),
            "--ethercat".to_string(),
            veth.b.clone(),
        ])
        .spawn()
        .map_err(|e| anyhow::anyhow!("starting rig-sim --ethercat {}: {e}", veth.b))?;
        let mut seg = Segment {
            sim: Some(sim),
            veth,
        };
        let end = std::time::Instant::now() + std::time::Duration::from_secs(30);
        loop {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            if text.contains("serving the EtherCAT segment") {
                return Ok(seg);
            }
            if let Some(st) = seg.sim.as_mut().and_then(|c| c.try_wait().ok().flatten()) {
                anyhow::bail!(
                    "rig-sim --ethercat {} exited ({st}): {}",
                    seg.veth.b,
                    text.trim()
                );
            }
            if std::time::Instant::now() > end {
                anyhow::bail!(
                    "rig-sim --ethercat {} did not serve within 30 s (log {})",
                    seg.veth.b,
                    log.display()
                );
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }
}

impl Drop for Segment {
    fn drop(&mut self) {
        if let Some(child) = self.sim.take() {
            if let Ok(pid) = i32::try_from(child.id()) {
                if let Some(p) = rustix::process::Pid::from_raw(pid) {
                    let _ = rustix::process::kill_process(p, rustix::process::Signal::TERM);
                }
            }
            supervisor::deploy::wait_or_kill(child, std::time::Duration::from_secs(5));
        }
    }
}
