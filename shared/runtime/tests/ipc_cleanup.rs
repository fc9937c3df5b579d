//! Cleanup of what a killed process leaves in the deployment's root path.

use flexdamp_model::config::RigConfig;
use flexdamp_runtime::ipc::Domain;
use std::path::Path;

fn node_dir(root: &Path, prefix: &str, id: &str, pid: u32) -> std::path::PathBuf {
    let dir = root.join("nodes").join(id);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join(format!("{prefix}node.details")),
        format!("executable = \"estimator-proc\"\nprocess = {pid}\nname = \"\"\n"),
    )
    .unwrap();
    dir
}

/// A process SIGKILLed while its node was being created leaves the node's details and no
/// monitor; iceoryx2 does not list such a node, so the dead-node cleanup must find it itself.
/// A node being created by a live process must be left alone.
#[test]
fn a_node_killed_mid_creation_is_removed_and_a_live_one_kept() {
    let root = std::env::temp_dir().join(format!("rig-ipc-cleanup-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let mut cfg = RigConfig::paper();
    cfg.deployment.prefix = "cleanup_".into();
    cfg.deployment.root_path = format!("{}/", root.display());
    let dep = Domain::new(&cfg.deployment).unwrap();
    // A pid that has certainly exited: a child we waited for.
    let mut child = std::process::Command::new("true").spawn().unwrap();
    let dead_pid = child.id();
    child.wait().unwrap();
    let dead = node_dir(&root, "cleanup_", "111", dead_pid);
    // Killed after the monitor's context file, before its state file.
    let context = root.join("nodes").join("cleanup_111.node_monitor_context");
    std::fs::write(&context, b"").unwrap();
    let live = node_dir(&root, "cleanup_", "222", std::process::id());
    assert!(dep.clean_dead_nodes() >= 1);
    assert!(!dead.exists(), "the dead node's folder is still there");
    assert!(
        !context.exists(),
        "the dead node's monitor context is still there"
    );
    assert!(live.exists(), "a live process's node was removed");
    let _ = std::fs::remove_dir_all(&root);
}
