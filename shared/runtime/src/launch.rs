//! The one way a process of the rig is started: a binary with its arguments, stdout to null,
//! stderr to a log file, optionally in a process group of its own (a Ctrl-C at the terminal
//! then reaches the starter only, which stops the processes in order). A process is never
//! tied to its starter's life: the loop outlives a supervisor that dies (it holds safe on its
//! own after the state's `orphan_hold_ns`, and a restarted supervisor adopts it). Used by the
//! supervisor's process table, `rig bench`, `rig faults` and the tests.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// How to start one process.
#[derive(Debug, Clone)]
pub struct Launch {
    /// The binary to run.
    pub binary: PathBuf,
    /// Its arguments.
    pub args: Vec<String>,
    /// Its stderr (the process's log).
    pub log: PathBuf,
    /// In a process group of its own.
    pub own_group: bool,
}

impl Launch {
    /// `binary` with no arguments, stderr to `log`, neither grouped nor tied to its starter.
    pub fn new(binary: impl Into<PathBuf>, log: impl Into<PathBuf>) -> Self {
        Launch {
            binary: binary.into(),
            args: Vec::new(),
            log: log.into(),
            own_group: false,
        }
    }

    /// Appends arguments.
    pub fn args<I, S>(mut self, args: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        self.args.extend(args.into_iter().map(Into::into));
        self
    }

    /// Supervised: a process group of its own, so that a signal to the supervisor's group
    /// (Ctrl-C, a killed session) does not reach the loop.
    pub fn supervised(mut self) -> Self {
        self.own_group = true;
        self
    }

    /// Starts it. The error names the binary and the log file.
    pub fn spawn(&self) -> std::io::Result<Child> {
        let named = |what: &str, p: &Path, e: std::io::Error| {
            std::io::Error::new(e.kind(), format!("{what} {}: {e}", p.display()))
        };
        let log = std::fs::File::create(&self.log)
            .map_err(|e| named("creating the log file", &self.log, e))?;
        let mut cmd = Command::new(&self.binary);
        cmd.args(&self.args).stdout(Stdio::null()).stderr(log);
        if self.own_group {
            std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        }
        cmd.spawn().map_err(|e| named("starting", &self.binary, e))
    }
}
