//! Where a deployment's process binaries are: beside `rig`. The one bring-up path is `rig up`'s
//! (the supervisor's shell with its launch order, `ProcessKind::LAUNCH_ORDER`): the fault
//! campaign and the benchmarks run `rig up` on a deployment of their own
//! ([`crate::deploy::Scratch`]).

use anyhow::{bail, Context, Result};
use std::path::PathBuf;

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
