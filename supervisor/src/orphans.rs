//! A deployment whose supervisor is gone and that nobody adopted: its loop runs on (it holds
//! safe on its own after `orphan_hold_s`). `rig down` stops it here when no supervisor
//! answers, as a supervisor's shutdown would — by the deployment's live iceoryx2 nodes, in
//! the shutdown order (actuator-proc first: 0 V; the recorder last), each by pidfd (SIGTERM,
//! then SIGKILL after the grace) — and then removes the supervisor's record and what the
//! deployment left in shared memory.

use crate::sup::adopt::shutdown_rank;
use crate::sup::foreign::loop_role;
use crate::sup::shutdown::{GRACE_MS, RECORDER_GRACE_MS};
use anyhow::{bail, Result};
use flexdamp_model::config::DeploymentConfig;
use flexdamp_runtime::ipc::Domain;

/// What [`stop`] did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Stopped {
    /// The processes stopped (node, pid), in order.
    pub stopped: Vec<(String, u32)>,
    /// Files of the deployment still there afterwards.
    pub leftovers: Vec<String>,
}

/// Stops every process of the deployment `d` in the shutdown order. Refused if a supervisor's
/// node is alive (one that does not answer is hung or stopped: it is its loop, and SIGCONT or
/// SIGKILL of it comes first).
pub fn stop(d: &DeploymentConfig) -> Result<Stopped> {
    let domain = Domain::new(d)?;
    domain.clean_dead_nodes();
    let node = domain.node(&format!("rig-down-{}", std::process::id()))?;
    let nodes = domain.alive_nodes(&node);
    if let Some((_, pid)) = nodes.iter().find(|(n, _)| n == "supervisor") {
        bail!(
            "a supervisor (pid {pid}) holds deployment {:?} but does not answer: it is hung or \
             stopped; SIGCONT it, or SIGKILL it and run `rig up --keep-running` to adopt its loop",
            d.prefix
        );
    }
    let mut ours: Vec<(String, u32)> = nodes
        .into_iter()
        .filter(|(n, _)| loop_role(n) || n == flexdamp_msg::ProcessKind::Recorder.name())
        .collect();
    ours.sort_by_key(|(n, _)| shutdown_rank(n));
    for (name, pid) in &ours {
        let Some(fd) = rustix::process::Pid::from_raw(*pid as i32).and_then(crate::pidfd::open)
        else {
            continue;
        };
        let grace = if name == flexdamp_msg::ProcessKind::Recorder.name() {
            RECORDER_GRACE_MS
        } else {
            GRACE_MS
        };
        crate::pidfd::pidfd_terminate(&fd, grace);
    }
    let _ = std::fs::remove_file(crate::host::IpcHost::record_path(d));
    domain.clean_dead_nodes();
    if domain.alive_nodes(&node).is_empty() {
        domain.sweep_stale_services(&node);
        drop(node);
        domain.remove_global_segment_after_shutdown();
    }
    Ok(Stopped {
        stopped: ours,
        leftovers: crate::cleanup::remove_and_list(&domain),
    })
}
