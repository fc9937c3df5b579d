//! The one way a process of the rig is started: a binary with its arguments, stdout to null,
//! stderr to a log file, optionally in a process group of its own (a Ctrl-C at the terminal
//! then reaches the starter only, which stops the processes in order) and tied to its
//! starter's life (if the starter dies, SIGKILL included, the process gets SIGTERM and stops
//! as on Ctrl-C: actuator-proc writes 0 V on its way out). Used by the supervisor's process
//! table, `rig bench`, `rig faults` and the tests.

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
    /// SIGTERM when the starter dies.
    pub die_with_starter: bool,
}

impl Launch {
    /// `binary` with no arguments, stderr to `log`, neither grouped nor tied to its starter.
    pub fn new(binary: impl Into<PathBuf>, log: impl Into<PathBuf>) -> Self {
        Launch {
            binary: binary.into(),
            args: Vec::new(),
            log: log.into(),
            own_group: false,
            die_with_starter: false,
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

    /// Supervised: its own process group, and stopped with its starter.
    pub fn supervised(mut self) -> Self {
        self.own_group = true;
        self.die_with_starter = true;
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
        if self.die_with_starter {
            let starter = std::process::id() as libc::pid_t;
            // SAFETY: between fork and exec only async-signal-safe calls (prctl, getppid, raise).
            unsafe {
                std::os::unix::process::CommandExt::pre_exec(&mut cmd, move || {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                    // The starter died between fork and prctl: nobody would send it.
                    if libc::getppid() != starter {
                        libc::raise(libc::SIGTERM);
                    }
                    Ok(())
                });
            }
        }
        cmd.spawn().map_err(|e| named("starting", &self.binary, e))
    }
}
