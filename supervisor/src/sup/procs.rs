//! The process table: one row per process incarnation the supervisor started (estimator-proc
//! may have two, the active one and a swap's shadow), what it knows of each from its
//! heartbeats ([`crate::sup::health`]), and the restart policy (exponential backoff up to `max_restarts`, or never).
//! The policy decisions are pure functions of the row, the spec and the time; spawning is
//! [`flexdamp_runtime::launch::Launch`], the one launcher.

use crate::deploy::{ProcessSpec, Restart};
use crate::sup::schedule::ProcessView;
use flexdamp_msg::operator::{ProcessState, ProcessStatus};
use flexdamp_msg::{Heartbeat, ProcessKind};
use std::path::PathBuf;

/// Where a row's process is in its lifecycle, as the supervisor decides it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcState {
    /// Started, and not seen to fail.
    Running,
    /// Waiting for its restart at this instant (ns).
    Backoff(u64),
    /// Restarts exhausted, or policy "never".
    Failed,
    /// Not started yet, or stopped on purpose (the shutdown, a retired instance).
    Stopped,
}

impl ProcState {
    /// The state as `rig status` reports it.
    pub fn public(self) -> ProcessState {
        match self {
            ProcState::Running => ProcessState::Running,
            ProcState::Backoff(_) => ProcessState::Restarting,
            ProcState::Failed => ProcessState::Failed,
            ProcState::Stopped => ProcessState::Stopped,
        }
    }
}

/// The controller an estimator-proc incarnation runs, and the name it reports (a design
/// file's own name, say).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControllerChoice {
    /// The controller, typed: PD, a preset, or a design file.
    pub controller: flexdamp_model::presets::Controller,
    /// The name the instance reports (a design file's own name, say).
    pub name: String,
}

impl ControllerChoice {
    /// A controller named as it names itself (PD and the presets by their names).
    pub fn named(controller: flexdamp_model::presets::Controller) -> Self {
        ControllerChoice {
            name: controller.to_string(),
            controller,
        }
    }

    /// Whether it damps.
    pub fn has_design(&self) -> bool {
        self.controller.has_design()
    }
}

/// Why a row's process is gone or going.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failure {
    /// It exited (or was killed by a signal not the supervisor's).
    Exited,
    /// Silent past its heartbeat deadline (and killed for it).
    Hung,
}

/// One row of the process table: a role (or an estimator instance), its spec, its
/// incarnation and what its heartbeats said.
pub struct Proc {
    /// Which role it plays.
    pub kind: ProcessKind,
    /// Its deployment settings (binary, placement, restart policy).
    pub spec: ProcessSpec,
    /// The rig configuration file it is started with.
    pub config_path: PathBuf,
    /// An incarnation runs and has not been reaped (its pid is `pid`).
    pub alive: bool,
    /// The pid of its newest incarnation (0: never started).
    pub pid: u32,
    /// estimator-proc's instance id (others: 0).
    pub instance: u64,
    /// When the newest incarnation was started (supervisor time, ns).
    pub started_ns: u64,
    /// Supervisor time of the last heartbeat (0 = none yet from this incarnation).
    pub last_beat_ns: u64,
    /// Its newest heartbeat.
    pub last_hb: Heartbeat,
    /// Restarts so far after failures.
    pub restarts: u32,
    /// Incarnations so far (numbers its log files).
    pub spawned: u32,
    /// Where it is in its lifecycle.
    pub state: ProcState,
    /// How its previous incarnation ended ("" if none did).
    pub exit: String,
    /// estimator-proc only.
    pub controller: ControllerChoice,
    /// Stopped on purpose (replaced by a swap, or a swap's shadow abandoned): its exit is not
    /// a failure.
    pub retired: bool,
}

impl Proc {
    /// A process not started yet.
    pub fn new(
        kind: ProcessKind,
        spec: ProcessSpec,
        config_path: PathBuf,
        controller: ControllerChoice,
    ) -> Self {
        Proc {
            kind,
            spec,
            config_path,
            alive: false,
            pid: 0,
            instance: 0,
            started_ns: 0,
            last_beat_ns: 0,
            last_hb: Heartbeat::default(),
            restarts: 0,
            spawned: 0,
            state: ProcState::Stopped,
            exit: String::new(),
            controller,
            retired: false,
        }
    }

    /// Its role's name (its binary's).
    pub fn name(&self) -> &'static str {
        self.kind.name()
    }

    /// A new incarnation runs (pid, instance) from `now_ns`.
    pub fn started(&mut self, pid: u32, instance: u64, now_ns: u64) {
        self.pid = pid;
        self.alive = true;
        self.instance = instance;
        self.started_ns = now_ns;
        self.last_beat_ns = 0;
        self.last_hb = Heartbeat::default();
        self.spawned += 1;
        self.state = ProcState::Running;
    }

    /// A predecessor's incarnation, taken over as it runs (adoption): the silence deadline
    /// counts from now, as for a start.
    pub fn adopted(&mut self, p: &crate::sup::adopt::RecordedProcess, now_ns: u64) {
        self.pid = p.pid;
        self.alive = true;
        self.instance = p.instance;
        self.started_ns = now_ns;
        self.last_beat_ns = now_ns;
        self.last_hb = Heartbeat::default();
        self.spawned = p.spawned;
        self.restarts = p.restarts;
        self.state = ProcState::Running;
        if p.kind == ProcessKind::Estimator {
            self.controller = ControllerChoice {
                controller: p.controller.clone(),
                name: p.controller_name.clone(),
            };
        }
    }

    /// Pure: the state after its process failed — a restart after the backoff, or given up.
    pub fn after_failure(&self, now_ns: u64) -> ProcState {
        if self.spec.restart == Restart::Never || self.restarts >= self.spec.max_restarts {
            return ProcState::Failed;
        }
        let delay = (self.spec.backoff_initial_s * 2f64.powi(self.restarts as i32))
            .min(self.spec.backoff_max_s);
        ProcState::Backoff(now_ns + (delay * 1e9) as u64)
    }

    /// Pure: the state after a restart could not even start the binary — try again after the
    /// longest backoff, unless restarts are exhausted. The rig runs on either way.
    pub fn after_failed_start(&self, now_ns: u64) -> ProcState {
        if self.restarts >= self.spec.max_restarts {
            ProcState::Failed
        } else {
            ProcState::Backoff(now_ns + (self.spec.backoff_max_s * 1e9) as u64)
        }
    }

    /// Pure: whether a restart is due now.
    pub fn restart_due(&self, now_ns: u64) -> bool {
        matches!(self.state, ProcState::Backoff(at) if now_ns >= at)
    }

    /// The row as `rig status` shows it, at supervisor time `now_ns`.
    pub fn status(&self, now_ns: u64) -> ProcessStatus {
        ProcessStatus {
            name: self.name().to_string(),
            pid: self.pid,
            state: self.state.public(),
            restarts: self.restarts,
            instance_id: self.instance,
            heartbeat_age_ms: (self.last_beat_ns > 0)
                .then(|| now_ns.saturating_sub(self.last_beat_ns) as f64 / 1e6),
            loops: self.last_hb.loops,
            last_exit: self.exit.clone(),
        }
    }
}

/// The table, and the facts the schedule asks of it.
pub struct ProcTable {
    /// One row per role, and per estimator instance.
    pub rows: Vec<Proc>,
    /// Samples an estimator must have run before it counts as ready.
    pub ready_samples: u64,
    /// The instance id the next estimator-proc incarnation gets.
    pub next_instance: u64,
}

impl ProcTable {
    /// The row of estimator instance `instance`.
    pub fn estimator(&self, instance: u64) -> Option<&Proc> {
        self.rows
            .iter()
            .find(|p| p.kind == ProcessKind::Estimator && p.instance == instance)
    }

    /// The row of estimator instance `instance`, mutable.
    pub fn estimator_mut(&mut self, instance: u64) -> Option<&mut Proc> {
        self.rows
            .iter_mut()
            .find(|p| p.kind == ProcessKind::Estimator && p.instance == instance)
    }

    /// The newest heartbeat of the (first) process of that kind.
    pub fn heartbeat(&self, kind: ProcessKind) -> Heartbeat {
        self.rows
            .iter()
            .find(|p| p.kind == kind)
            .map(|p| p.last_hb)
            .unwrap_or_default()
    }

    /// Whether every process but the loop clock has beaten: the loop clock may start.
    pub fn all_but_clock_up(&self) -> bool {
        self.rows
            .iter()
            .filter(|p| p.kind != ProcessKind::Sensor)
            .all(|p| p.last_beat_ns > 0)
    }
}

impl ProcessView for ProcTable {
    fn ready(&self, instance: u64) -> bool {
        self.estimator(instance).is_some_and(|p| {
            p.state == ProcState::Running
                && p.last_beat_ns > 0
                && p.last_hb.loops >= self.ready_samples
                && p.last_hb.innovation.is_finite()
                // It has the supervisor's state: it knows the mode, the move, the tare.
                && p.last_hb.state_revision != 0
        })
    }

    fn has_design(&self, instance: u64) -> Option<bool> {
        self.estimator(instance).map(|p| p.controller.has_design())
    }

    fn tare(&self, instance: u64) -> Option<f64> {
        self.estimator(instance)
            .filter(|p| p.last_hb.tare_valid != 0)
            .map(|p| p.last_hb.torque_tare_nm)
    }

    fn rig_beat_after(&self, t_ns: u64) -> bool {
        self.rows.iter().any(|p| {
            p.kind == ProcessKind::RigSim && p.state == ProcState::Running && p.last_beat_ns > t_ns
        })
    }

    fn actuator_up(&self) -> bool {
        self.rows
            .iter()
            .any(|p| p.kind == ProcessKind::Actuator && p.last_beat_ns > 0)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    pub(crate) fn spec(restart: Restart, max_restarts: u32) -> ProcessSpec {
        ProcessSpec {
            binary: "x".into(),
            config: String::new(),
            rate_hz: None,
            priority: 0,
            cpu: -1,
            spin_us: 0.0,
            spin_lead_us: 0.0,
            restart,
            max_restarts,
            backoff_initial_s: 0.1,
            backoff_max_s: 1.0,
        }
    }

    pub(crate) fn row(kind: ProcessKind, restart: Restart, max: u32) -> Proc {
        Proc::new(
            kind,
            spec(restart, max),
            PathBuf::new(),
            ControllerChoice::named(flexdamp_model::presets::Controller::Preset(
                flexdamp_model::presets::Preset::H2Tuned,
            )),
        )
    }

    #[test]
    fn backoff_doubles_up_to_its_cap_then_gives_up() {
        let mut p = row(ProcessKind::Sensor, Restart::Always, 6);
        let mut delays = Vec::new();
        for r in 0..6 {
            p.restarts = r;
            match p.after_failure(10 * S) {
                ProcState::Backoff(at) => delays.push((at - 10 * S) as f64 * 1e-9),
                other => panic!("restart {r}: {other:?}"),
            }
        }
        let want = [0.1, 0.2, 0.4, 0.8, 1.0, 1.0];
        for (d, w) in delays.iter().zip(want) {
            assert!((d - w).abs() < 1e-9, "{delays:?}");
        }
        p.restarts = 6;
        assert_eq!(p.after_failure(10 * S), ProcState::Failed);
        let never = row(ProcessKind::Recorder, Restart::Never, 5);
        assert_eq!(never.after_failure(0), ProcState::Failed);
    }

    #[test]
    fn a_restart_that_cannot_start_waits_the_longest_backoff_or_gives_up() {
        let mut p = row(ProcessKind::Actuator, Restart::Always, 3);
        p.restarts = 1;
        assert_eq!(p.after_failed_start(5 * S), ProcState::Backoff(6 * S));
        p.restarts = 3;
        assert_eq!(p.after_failed_start(5 * S), ProcState::Failed);
        p.state = ProcState::Backoff(7 * S);
        assert!(!p.restart_due(7 * S - 1));
        assert!(p.restart_due(7 * S));
    }

    #[test]
    fn ready_needs_beats_samples_a_finite_innovation_and_the_state() {
        let mut p = row(ProcessKind::Estimator, Restart::Always, 3);
        p.instance = 7;
        p.state = ProcState::Running;
        p.pid = 4242;
        let mut t = ProcTable {
            rows: vec![p],
            ready_samples: 10,
            next_instance: 1,
        };
        assert!(!t.ready(7));
        let mut hb = Heartbeat {
            pid: 4242,
            loops: 10,
            innovation: 0.1,
            state_revision: 0,
            ..Heartbeat::default()
        };
        t.on_heartbeat(&hb, S);
        assert!(!t.ready(7), "has not seen the supervisor's state");
        hb.state_revision = 3;
        hb.innovation = f64::NAN;
        t.on_heartbeat(&hb, S);
        assert!(!t.ready(7));
        hb.innovation = 0.1;
        hb.loops = 9;
        t.on_heartbeat(&hb, S);
        assert!(!t.ready(7));
        hb.loops = 10;
        t.on_heartbeat(&hb, S);
        assert!(t.ready(7));
        assert!(!t.ready(8));
        assert_eq!(t.has_design(7), Some(true));
        assert_eq!(t.has_design(8), None);
        // A heartbeat from a pid it does not know changes nothing.
        assert!(t.on_heartbeat(&Heartbeat { pid: 1, ..hb }, 2 * S).is_none());
    }
}
