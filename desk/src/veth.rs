//! A veth pair for a simulated EtherCAT segment on this machine: the MainDevice on one end,
//! `rig-sim --ethercat` on the other. Made with `ip link` (iproute2), so it needs root
//! (CAP_NET_ADMIN); deleted again when dropped, whatever happened in between. Also what a
//! bus fault class takes down and up again (`ip link set … down`).

use anyhow::{bail, Context, Result};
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
