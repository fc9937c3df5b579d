//! Helpers for tests across processes: find (or build) the workspace's binaries, give each
//! test its own deployment (prefix and root path), spawn the processes, and stop them.
//!
//! Real processes, real iceoryx2 shared memory, real signals: nothing here mocks the IPC.

#![warn(missing_docs)]

use flexdamp_model::config::RigConfig;
use flexdamp_msg::operator::StatusReport;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Once;

fn target_dir() -> PathBuf {
    // tests run from target/<profile>/deps/<test-binary>; the processes run from
    // target/release, whatever the tests' profile: real-time processes are release builds.
    let exe = std::env::current_exe().expect("current_exe");
    exe.parent()
        .and_then(Path::parent)
        .and_then(Path::parent)
        .map(|t| t.join("release"))
        .expect("target dir")
}

static BUILD: Once = Once::new();
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Deployments of a test binary run one at a time: each is four real-time processes, and two
/// at once on a two-core machine would measure the machine, not the pipeline.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// The path of a workspace binary (release build). The first call runs the README's build,
/// `cargo build --release --workspace --bins`, which is a no-op when it is current (CI runs it
/// before the tests; `cargo test` itself builds only the binaries of the package under test).
pub fn binary(name: &str) -> PathBuf {
    BUILD.call_once(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let status = Command::new(cargo)
            .args(["build", "--release", "--workspace", "--bins"])
            .status()
            .expect("running cargo build for the process binaries");
        assert!(status.success(), "building the process binaries failed");
    });
    target_dir().join(name)
}

/// The release build directory the process binaries run from.
pub fn release_dir() -> PathBuf {
    target_dir()
}

/// A deployment of its own for one test: unique prefix and root path, config file on disk.
pub struct TestDeployment {
    /// The test's rig configuration: the paper's rig under the test's own prefix and root path.
    pub cfg: RigConfig,
    /// Where that configuration is written (`rig.toml` in `dir`).
    pub config_path: PathBuf,
    /// The test's folder under the temp dir.
    pub dir: PathBuf,
    children: Vec<(String, Child)>,
}

impl TestDeployment {
    /// A deployment tagged `tag` (the prefix is the tag and the pid), its configuration edited
    /// by `edit`, memory locked.
    pub fn new(tag: &str, edit: impl FnOnce(&mut RigConfig)) -> Self {
        let unique = format!("{tag}{}_", std::process::id());
        let dir = std::env::temp_dir().join(format!("rigtest-{unique}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("test dir");
        let mut cfg = RigConfig::paper();
        cfg.deployment.prefix = unique;
        cfg.deployment.root_path = format!("{}/iox/", dir.display());
        cfg.deployment.lock_memory = true;
        edit(&mut cfg);
        cfg.validate().expect("test config");
        let config_path = dir.join("rig.toml");
        std::fs::write(&config_path, cfg.to_toml()).expect("write config");
        TestDeployment {
            cfg,
            config_path,
            dir,
            children: Vec::new(),
        }
    }

    /// Spawns a process of this deployment with extra arguments; its log goes to a file.
    pub fn spawn(&mut self, name: &str, args: &[&str]) -> u32 {
        self.spawn_binary(name, binary(name), args)
    }

    /// [`TestDeployment::spawn`] of the binary at `path` (from [`binary`], say).
    pub fn spawn_binary(&mut self, name: &str, path: PathBuf, args: &[&str]) -> u32 {
        let log = self.dir.join(format!("{name}-{}.log", self.children.len()));
        let child = flexdamp_runtime::launch::Launch::new(path, log)
            .args([
                "--config".to_string(),
                self.config_path.display().to_string(),
            ])
            .args(args.iter().copied())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {name}: {e}"));
        let pid = child.id();
        self.children.push((name.to_string(), child));
        pid
    }

    /// Sends a signal to a child by name (the newest of that name).
    pub fn signal(&mut self, name: &str, sig: i32) {
        if let Some((_, c)) = self.children.iter_mut().rev().find(|(n, _)| n == name) {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(c.id() as i32, sig);
            }
            if sig == libc::SIGKILL {
                let _ = c.wait();
            }
        }
    }

    /// Whether the newest child of that name is still running.
    pub fn running(&mut self, name: &str) -> bool {
        self.children
            .iter_mut()
            .rev()
            .find(|(n, _)| n == name)
            .is_some_and(|(_, c)| matches!(c.try_wait(), Ok(None)))
    }

    /// The log of every child so far, for failure messages.
    pub fn logs(&self) -> String {
        let mut out = String::new();
        if let Ok(rd) = std::fs::read_dir(&self.dir) {
            let mut paths: Vec<_> = rd
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|e| e == "log"))
                .collect();
            paths.sort();
            for p in paths {
                out.push_str(&format!("--- {}\n", p.display()));
                out.push_str(&std::fs::read_to_string(&p).unwrap_or_default());
            }
        }
        out
    }

    /// A deployment file for `rig up --config`: this deployment's rig configuration, its runs
    /// folder, and `extra` TOML lines.
    pub fn deployment_file(&self, extra: &str) -> PathBuf {
        let path = self.dir.join("deployment.toml");
        let text = format!(
            "rig_config = {:?}\nruns_dir = {:?}\n{extra}\n",
            self.config_path.display().to_string(),
            self.dir.join("runs").display().to_string()
        );
        std::fs::write(&path, text).expect("write deployment file");
        path
    }

    /// Runs `rig` to completion.
    pub fn rig(&self, args: &[&str]) -> std::process::Output {
        Command::new(binary("rig"))
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("running rig {args:?}: {e}"))
    }

    /// Runs `rig ARGS --config DEPLOYMENT` and asserts that it succeeded (its stderr in the
    /// failure).
    pub fn rig_ok(&self, deployment: &std::path::Path, args: &[&str]) {
        let mut a = args.to_vec();
        let cfg = deployment.to_str().expect("a UTF-8 path");
        a.extend(["--config", cfg]);
        let out = self.rig(&a);
        assert!(
            out.status.success(),
            "rig {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// Starts `rig` in the background (`rig up --keep-running`, say); stderr to a log file.
    pub fn spawn_rig(&mut self, args: &[&str]) -> u32 {
        self.spawn_rig_with_env(args, &[])
    }

    /// [`TestDeployment::spawn_rig`] as systemd starts a service: with more environment
    /// variables (`NOTIFY_SOCKET`, `WATCHDOG_USEC`), and `WATCHDOG_PID` set to the process's
    /// own pid (through `sh -c 'WATCHDOG_PID=$$ exec rig …'`: exec keeps the pid).
    pub fn spawn_rig_as_service(&mut self, args: &[&str], env: &[(&str, &str)]) -> u32 {
        let mut cmd = Command::new("sh");
        cmd.arg("-c")
            .arg("WATCHDOG_PID=$$ exec \"$0\" \"$@\"")
            .arg(binary("rig"))
            .args(args)
            .envs(env.iter().copied());
        self.spawn_as_rig(cmd)
    }

    /// [`TestDeployment::spawn_rig`] with more environment variables.
    pub fn spawn_rig_with_env(&mut self, args: &[&str], env: &[(&str, &str)]) -> u32 {
        let mut cmd = Command::new(binary("rig"));
        cmd.args(args).envs(env.iter().copied());
        self.spawn_as_rig(cmd)
    }

    /// Spawns `cmd` (`rig` run through another tool: setpriv, say) as the child named "rig".
    pub fn spawn_command_as_rig(&mut self, cmd: Command) -> u32 {
        self.spawn_as_rig(cmd)
    }

    /// Spawns `cmd` as the child named "rig", stdout piped, stderr to a log file.
    fn spawn_as_rig(&mut self, mut cmd: Command) -> u32 {
        let log = std::fs::File::create(self.dir.join(format!("rig-{}.log", self.children.len())))
            .expect("log file");
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("spawning rig: {e}"));
        let pid = child.id();
        self.children.push(("rig".to_string(), child));
        pid
    }

    /// Waits for the newest child of that name to exit (up to `timeout`) and returns its
    /// stdout; None if it did not exit in time.
    pub fn wait_output(&mut self, name: &str, timeout: std::time::Duration) -> Option<String> {
        let i = self.children.iter().rposition(|(n, _)| n == name)?;
        let start = std::time::Instant::now();
        loop {
            if let Ok(Some(_)) = self.children[i].1.try_wait() {
                break;
            }
            if start.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let (_, mut child) = self.children.remove(i);
        let mut out = String::new();
        if let Some(mut s) = child.stdout.take() {
            use std::io::Read;
            let _ = s.read_to_string(&mut out);
        }
        let _ = child.wait();
        Some(out)
    }

    /// The files of this deployment's prefix in /dev/shm and under its root path.
    pub fn leftovers(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                if e.file_name()
                    .to_string_lossy()
                    .starts_with(&self.cfg.deployment.prefix)
                {
                    out.push(e.path().display().to_string());
                }
            }
        }
        fn walk(dir: &Path, out: &mut Vec<String>) {
            if let Ok(rd) = std::fs::read_dir(dir) {
                for e in rd.flatten() {
                    let p = e.path();
                    if p.is_dir() {
                        walk(&p, out);
                    } else {
                        out.push(p.display().to_string());
                    }
                }
            }
        }
        walk(Path::new(&self.cfg.deployment.root_path), &mut out);
        out
    }

    /// `rig status --json` of the supervisor named by `deployment` (None: no answer).
    pub fn status(&self, deployment: &Path) -> Option<StatusReport> {
        let out = self.rig(&["status", "--json", "--config", deployment.to_str()?]);
        if !out.status.success() {
            return None;
        }
        serde_json::from_slice(&out.stdout).ok()
    }

    /// Polls `rig status` until `pred` holds (or `timeout`); the status that satisfied it.
    pub fn wait_status(
        &self,
        deployment: &Path,
        timeout: std::time::Duration,
        pred: impl Fn(&StatusReport) -> bool,
    ) -> Option<StatusReport> {
        let start = std::time::Instant::now();
        let mut last = None;
        while start.elapsed() < timeout {
            if let Some(s) = self.status(deployment) {
                if pred(&s) {
                    return Some(s);
                }
                last = Some(s);
            }
            // Each `rig status` is a process of its own: poll gently.
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        eprintln!("last status: {last:#?}");
        None
    }

    /// `rig up --keep-running` on a deployment file with `extra` TOML, once it damps;
    /// returns the deployment file.
    pub fn start_supervisor(&mut self, extra: &str) -> PathBuf {
        let deployment = self.deployment_file(extra);
        self.spawn_rig(&[
            "up",
            "--config",
            deployment.to_str().unwrap(),
            "--keep-running",
        ]);
        let s = self.wait_status(&deployment, std::time::Duration::from_secs(30), |s| {
            s.mode == flexdamp_msg::RigMode::Damping
        });
        assert!(s.is_some(), "never reached damping\n{}", self.logs());
        deployment
    }

    /// `rig down` to the supervisor of `deployment`, its `rig up` waited for, and the newest
    /// run's recording.
    pub fn down(&mut self, deployment: &Path) -> recorder::Recording {
        let out = self.rig(&["down", "--config", deployment.to_str().unwrap()]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            self.wait_output("rig", std::time::Duration::from_secs(30))
                .is_some(),
            "rig up did not exit"
        );
        self.recording().1
    }

    /// The newest run's recording, read whole.
    pub fn recording(&self) -> (PathBuf, recorder::Recording) {
        let run = std::fs::read_dir(self.dir.join("runs"))
            .expect("runs folder")
            .flatten()
            .map(|e| e.path())
            .max()
            .expect("a run folder");
        let file = run.join("recording.mcap");
        let rec = recorder::Recording::read(&file)
            .unwrap_or_else(|e| panic!("{}: {e:#}", file.display()));
        (file, rec)
    }

    /// SIGTERM to every child, actuator first, then wait for them.
    pub fn stop(&mut self) {
        self.children
            .sort_by_key(|(n, _)| if n == "actuator-proc" { 0 } else { 1 });
        for (_, c) in self.children.iter_mut() {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(c.id() as i32, libc::SIGTERM);
            }
        }
        for (_, c) in self.children.iter_mut() {
            let _ = c.wait();
        }
        self.children.clear();
        self.remove_global_segment();
    }

    /// iceoryx2 keeps a deployment's node counter segment after its last node; with every
    /// process of the test's deployment stopped, it goes too.
    fn remove_global_segment(&self) {
        if let Ok(d) = flexdamp_runtime::ipc::Domain::new(&self.cfg.deployment) {
            d.remove_global_segment_after_shutdown();
        }
    }
}

impl Drop for TestDeployment {
    fn drop(&mut self) {
        for (name, c) in self.children.iter_mut() {
            if name == "rig" {
                // A supervisor gets to stop its processes in order first.
                // SAFETY: kill(2) on our own child's pid.
                unsafe {
                    libc::kill(c.id() as i32, libc::SIGTERM);
                }
                for _ in 0..250 {
                    if let Ok(Some(_)) = c.try_wait() {
                        break;
                    }
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        // A supervisor killed by the test leaves its loop running (it outlives its
        // supervisor): stopped here, in order, as `rig down` would.
        if let Err(e) = supervisor::orphans::stop(&self.cfg.deployment) {
            eprintln!("stopping the deployment's orphaned processes: {e:#}");
        }
        // Processes spawned directly (not through `spawn`) count too: whatever ran in this
        // deployment has stopped by now.
        self.remove_global_segment();
    }
}

/// Whether the loop stalled between two instants: sensor-proc, at the highest priority, woke
/// more than a period late for a sample, or missed a period (a gap of more than one period
/// between recorded samples, the gap reaching into the window from either side; the
/// recorder's deep buffers lose none). Such a stall is the machine's. This VM is descheduled
/// for tens of milliseconds at random; a test asserts a timing, or a settling that such a
/// stall disturbs, only for a window the machine did not stall in.
pub fn stalled_between(
    rec: &recorder::Recording,
    from_ns: u64,
    to_ns: u64,
    period_ns: u64,
) -> bool {
    let mut t: Vec<(u64, u64)> = rec
        .all::<flexdamp_msg::SensorSample>()
        .expect("the recording's samples decode")
        .iter()
        .map(|s| (s.t_sample_ns, s.t_woke_ns))
        .collect();
    t.sort_unstable();
    let inside = |ts: u64| ts + 3 * period_ns >= from_ns && ts <= to_ns + 3 * period_ns;
    let late = t
        .iter()
        .any(|&(ts, woke)| inside(ts) && woke.saturating_sub(ts) > period_ns);
    let gap = t.windows(2).any(|w| {
        let (a, b) = (w[0].0, w[1].0);
        b + 3 * period_ns >= from_ns && a <= to_ns + 3 * period_ns && 2 * (b - a) > 3 * period_ns
    });
    let seen = t.iter().filter(|&&(ts, _)| inside(ts)).count();
    seen < 2 || late || gap
}

/// A simulated EtherCAT link for tests: a veth pair, and rig-sim serving its segment on one end.
pub mod ethercat {
    use super::TestDeployment;
    use std::time::{Duration, Instant};

    /// The campaign's veth pair, for the tests: a panic that says why (no root, no `ip`).
    pub struct Veth(pub desk::veth::Veth);

    impl Veth {
        /// A fresh pair named after `tag` (at most 4 characters), both ends up.
        pub fn new(tag: &str) -> Veth {
            Veth(desk::veth::Veth::new(tag).unwrap_or_else(|e| {
                panic!(
                    "the EtherCAT tests need their veth pair: {e:#}; run them as root, as CI does"
                )
            }))
        }
    }

    impl std::ops::Deref for Veth {
        type Target = desk::veth::Veth;
        fn deref(&self) -> &desk::veth::Veth {
            &self.0
        }
    }

    /// rig-sim serving the segment on `iface`, once it says so.
    pub fn start_rig_sim(dep: &mut TestDeployment, iface: &str) {
        dep.spawn("rig-sim", &["--ethercat", iface]);
        let start = Instant::now();
        while !dep.logs().contains("serving the EtherCAT segment") {
            assert!(
                dep.running("rig-sim"),
                "rig-sim --ethercat {iface} exited\n{}",
                dep.logs()
            );
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "rig-sim never served the segment\n{}",
                dep.logs()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}
