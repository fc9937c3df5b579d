//! `rig faults`: the fault-injection campaign. It runs a deployment of its own (`rig up
//! --keep-running` as a child process, its own prefix and folder) and, trial after trial,
//! injects one fault class at a random (seeded) instant while the beam vibrates under damping;
//! an observer node in this process watches the rig over iceoryx2 — the simulated truth
//! (DAC voltage, tip, the amplifier's watchdog), every actuator status, the supervisor's
//! state — and measures, per trial: the time from the fault to a safe output, the time to
//! recovery (damping again, every process running), the largest |u|, the largest tip
//! deflection. At the end: the recordings' gaps (annotated or not) and what was left behind.
//!
//! A trial survives when the output never left the voltage limit nor became non-finite, the
//! tip stayed bounded, and the rig recovered within the timeout.

use anyhow::{anyhow, bail, Result};
use flexdamp_ethercat::segment::al_code;
use flexdamp_msg::operator::{
    BusReport, ControllerRef, ProcessState, Reply, Request, StatusReport,
};
use flexdamp_msg::sim_command::bus_fault_value;
use flexdamp_msg::ProcessKind;
use flexdamp_msg::{ActuatorStatus, RigMode, SensorSample, SimTruth, Source, SupervisorState};
use flexdamp_msg::{BusState, SimCommandKind};
use flexdamp_runtime::ipc::{self, publisher, services, subscriber_with_buffer, RECORDER_BUFFER};
use flexdamp_runtime::rt::now_ns;
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::Duration;

/// A fault class of the campaign, in the order trials cycle through them
/// ([`FaultClass::ALL`]); its name is what the report and `--only` say.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum FaultClass {
    /// SIGKILL of rig-sim.
    KillRigSim,
    /// SIGKILL of sensor-proc.
    KillSensor,
    /// SIGKILL of the active estimator-proc instance.
    KillEstimator,
    /// SIGKILL of actuator-proc.
    KillActuator,
    /// SIGKILL of the recorder.
    KillRecorder,
    /// SIGSTOP of rig-sim for 100–800 ms, then SIGCONT.
    HangRigSim,
    /// SIGSTOP of sensor-proc for 100–800 ms, then SIGCONT.
    HangSensor,
    /// SIGSTOP of the active estimator instance for 100–800 ms, then SIGCONT.
    HangEstimator,
    /// SIGSTOP of actuator-proc for 100–800 ms, then SIGCONT.
    HangActuator,
    /// SIGSTOP of the recorder for 100–800 ms, then SIGCONT.
    HangRecorder,
    /// A live swap, then SIGKILL of the new or the active instance 20–250 ms later.
    KillDuringSwap,
    /// SIGKILL of `rig up` during damping after a strike; a new `rig up` adopts the loop.
    KillSupervisor,
    /// SIGKILL of `rig up` at rest, after the strike has damped out.
    KillSupervisorAtRest,
    /// SIGKILL of `rig up` 50–400 ms into a move.
    KillSupervisorMoving,
    /// SIGKILL of `rig up` 20–250 ms into a live swap.
    KillSupervisorSwapping,
    /// SIGKILL of estimator-proc, then of `rig up`: the successor adopts a loop with a dead
    /// estimator.
    KillSupervisorAndEstimator,
    /// SIGSTOP of `rig up` for 2 s, then SIGCONT.
    HangSupervisorShort,
    /// SIGSTOP of `rig up` beyond `orphan_hold_s`, then SIGCONT.
    HangSupervisorLong,
    /// SIGKILL of one loop process and, at the same instant, SIGKILL or SIGSTOP of another.
    TwoFaultsAtOnce,
    /// Ten corrupt samples on `rig/sensor` (NaN, infinite, out of range, frozen, time going
    /// backwards).
    CorruptSensorData,
    /// Four busy threads at normal priority for 0.3–1.5 s.
    CpuLoadBurst,
    /// A control fault: a swap to a design made for a beam 40 % softer, then a strike.
    WrongModelDesign,
    /// A control fault: the wrist-torque channel's sign flipped, then a strike.
    TorqueSignFlip,
    /// A control fault: the wrist-torque reading held, then a strike.
    TorqueStuck,
    /// A control fault: a ±0.15–0.5 N·m bias step on the wrist torque.
    TorqueBiasStep,
    /// A control fault: the active estimator's estimate overwritten with NaN.
    CorruptEstimator,
    /// A second copy of each loop process started by hand: each must refuse, or be stopped.
    SecondCopy,
    /// Not a fault: 50–300 g put on, a strike, then taken off; any fallback is a false alarm.
    PayloadChange,
    /// Not a fault: four moves of up to ±30° and back; any fallback is a false alarm.
    MoveSequence,
    /// Not a fault: 10 s of strikes of 0.005–0.05 N·s; any fallback is a false alarm.
    StrikeStorm,
    /// The bus: the veth link down for 50 ms.
    BusLinkDownShort,
    /// The bus: the veth link down for 1 s.
    BusLinkDownLong,
    /// The bus: the segment loses the next 3–40 frames.
    BusFramesLost,
    /// The bus: a terminal misses 3–40 process-data frames (a short working counter).
    BusWkcError,
    /// The bus: a terminal drops to SAFE-OP until the MainDevice asks it back.
    BusTerminalSafeOp,
    /// The bus: a terminal drops to INIT until the segment is brought up again.
    BusTerminalInit,
}

impl FaultClass {
    /// Every class, in the order trials cycle through them.
    pub const ALL: [FaultClass; 36] = [
        FaultClass::KillRigSim,
        FaultClass::KillSensor,
        FaultClass::KillEstimator,
        FaultClass::KillActuator,
        FaultClass::KillRecorder,
        FaultClass::HangRigSim,
        FaultClass::HangSensor,
        FaultClass::HangEstimator,
        FaultClass::HangActuator,
        FaultClass::HangRecorder,
        FaultClass::KillDuringSwap,
        FaultClass::KillSupervisor,
        FaultClass::KillSupervisorAtRest,
        FaultClass::KillSupervisorMoving,
        FaultClass::KillSupervisorSwapping,
        FaultClass::KillSupervisorAndEstimator,
        FaultClass::HangSupervisorShort,
        FaultClass::HangSupervisorLong,
        FaultClass::TwoFaultsAtOnce,
        FaultClass::CorruptSensorData,
        FaultClass::CpuLoadBurst,
        FaultClass::WrongModelDesign,
        FaultClass::TorqueSignFlip,
        FaultClass::TorqueStuck,
        FaultClass::TorqueBiasStep,
        FaultClass::CorruptEstimator,
        FaultClass::SecondCopy,
        FaultClass::PayloadChange,
        FaultClass::MoveSequence,
        FaultClass::StrikeStorm,
        FaultClass::BusLinkDownShort,
        FaultClass::BusLinkDownLong,
        FaultClass::BusFramesLost,
        FaultClass::BusWkcError,
        FaultClass::BusTerminalSafeOp,
        FaultClass::BusTerminalInit,
    ];

    /// What the report calls it.
    pub fn name(self) -> &'static str {
        match self {
            FaultClass::KillRigSim => "kill rig-sim",
            FaultClass::KillSensor => "kill sensor-proc",
            FaultClass::KillEstimator => "kill estimator-proc",
            FaultClass::KillActuator => "kill actuator-proc",
            FaultClass::KillRecorder => "kill recorder",
            FaultClass::HangRigSim => "hang rig-sim",
            FaultClass::HangSensor => "hang sensor-proc",
            FaultClass::HangEstimator => "hang estimator-proc",
            FaultClass::HangActuator => "hang actuator-proc",
            FaultClass::HangRecorder => "hang recorder",
            FaultClass::KillDuringSwap => "kill during a swap",
            FaultClass::KillSupervisor => "kill the supervisor during damping after a strike",
            FaultClass::KillSupervisorAtRest => "kill the supervisor at rest",
            FaultClass::KillSupervisorMoving => "kill the supervisor during a move",
            FaultClass::KillSupervisorSwapping => "kill the supervisor during a swap",
            FaultClass::KillSupervisorAndEstimator => {
                "kill the supervisor while estimator-proc is dead"
            }
            FaultClass::HangSupervisorShort => "hang the supervisor for 2 s",
            FaultClass::HangSupervisorLong => "hang the supervisor beyond orphan_hold_s",
            FaultClass::TwoFaultsAtOnce => "two faults at once",
            FaultClass::CorruptSensorData => "corrupt sensor data",
            FaultClass::CpuLoadBurst => "cpu load burst",
            FaultClass::WrongModelDesign => "a wrong-model design swapped in",
            FaultClass::TorqueSignFlip => "a sign flip of the wrist-torque channel",
            FaultClass::TorqueStuck => "the torque sensor stuck",
            FaultClass::TorqueBiasStep => "a torque bias step",
            FaultClass::CorruptEstimator => "a corrupted estimator state",
            FaultClass::SecondCopy => "a second copy of each loop process started by hand",
            FaultClass::PayloadChange => "a payload change within the design range",
            FaultClass::MoveSequence => "a sequence of moves",
            FaultClass::StrikeStorm => "a storm of strikes",
            FaultClass::BusLinkDownShort => "bus: the link down for 50 ms",
            FaultClass::BusLinkDownLong => "bus: the link down for 1 s",
            FaultClass::BusFramesLost => "bus: frames lost",
            FaultClass::BusWkcError => "bus: a working-counter error",
            FaultClass::BusTerminalSafeOp => "bus: a terminal drops to SAFE-OP",
            FaultClass::BusTerminalInit => "bus: a terminal drops to INIT",
        }
    }

    /// A fault of the EtherCAT segment: it runs only with the campaign on one (`--ethercat`).
    pub fn is_bus_fault(self) -> bool {
        matches!(
            self,
            FaultClass::BusLinkDownShort
                | FaultClass::BusLinkDownLong
                | FaultClass::BusFramesLost
                | FaultClass::BusWkcError
                | FaultClass::BusTerminalSafeOp
                | FaultClass::BusTerminalInit
        )
    }

    /// A fault of the control loop, not of a process: the runtime monitors must fall back in
    /// it (elsewhere a fallback is a false alarm).
    pub fn is_control_fault(self) -> bool {
        matches!(
            self,
            FaultClass::WrongModelDesign
                | FaultClass::TorqueSignFlip
                | FaultClass::TorqueStuck
                | FaultClass::TorqueBiasStep
                | FaultClass::CorruptEstimator
        )
    }

    /// A fault of the supervisor alone: the loop must not notice it (no safe output, no
    /// process restarted), and a killed supervisor's successor adopts the loop.
    pub fn is_supervisor_fault(self) -> bool {
        matches!(
            self,
            FaultClass::KillSupervisor
                | FaultClass::KillSupervisorAtRest
                | FaultClass::KillSupervisorMoving
                | FaultClass::KillSupervisorSwapping
                | FaultClass::HangSupervisorShort
                | FaultClass::HangSupervisorLong
        )
    }

    /// A supervisor is killed and a new one started: it must adopt.
    pub fn adopts(self) -> bool {
        matches!(
            self,
            FaultClass::KillSupervisor
                | FaultClass::KillSupervisorAtRest
                | FaultClass::KillSupervisorMoving
                | FaultClass::KillSupervisorSwapping
                | FaultClass::KillSupervisorAndEstimator
        )
    }

    /// The class of that name.
    pub fn from_name(name: &str) -> Option<Self> {
        FaultClass::ALL.into_iter().find(|c| c.name() == name)
    }

    /// The process a kill or hang class targets: (kill, process).
    fn target(self) -> Option<(bool, ProcessKind)> {
        use FaultClass as F;
        use ProcessKind as K;
        Some(match self {
            F::KillRigSim => (true, K::RigSim),
            F::KillSensor => (true, K::Sensor),
            F::KillEstimator => (true, K::Estimator),
            F::KillActuator => (true, K::Actuator),
            F::KillRecorder => (true, K::Recorder),
            F::HangRigSim => (false, K::RigSim),
            F::HangSensor => (false, K::Sensor),
            F::HangEstimator => (false, K::Estimator),
            F::HangActuator => (false, K::Actuator),
            F::HangRecorder => (false, K::Recorder),
            _ => return None,
        })
    }
}

impl std::fmt::Display for FaultClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A hand-started second copy may cost the loop this many safe actions in its trial (the CPU
/// its start takes on 2 cores); a copy that joined the loop cost hundreds.
const SECOND_COPY_SAFE_ACTIONS: u32 = 10;

/// The tip may not swing beyond this (m): the paper's move itself reaches about 0.2 m.
const TIP_BOUND_M: f64 = 0.35;
/// A trial starts once the tip stays within this (m).
const REST_TIP_M: f64 = 0.02;
/// A trial not recovered within this is lost.
const RECOVERY_TIMEOUT_S: f64 = 15.0;

/// One trial of the campaign.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Trial {
    /// The trial's number, from 0.
    pub index: usize,
    /// The class's name ([`FaultClass::name`]).
    pub fault: String,
    /// What exactly was injected, in words.
    pub detail: String,
    /// Whether the output stayed safe and the rig recovered in time.
    pub survived: bool,
    /// Why not, if it did not survive ("" otherwise).
    pub why: String,
    /// From the fault to a safe output (ms).
    pub safe_ms: Option<f64>,
    /// From the fault to recovery: damping again, every process running (ms).
    pub recover_ms: Option<f64>,
    /// A killed supervisor's successor: when it had adopted the loop (ms after the fault).
    #[serde(default)]
    pub adopted_ms: Option<f64>,
    /// A control fault: its first fallback's event in the recording, ms after the fault (the
    /// supervisor's own instant, not when the campaign's polling of `rig status` saw it).
    #[serde(default)]
    pub detect_ms: Option<f64>,
    /// Statuses the actuator answered with its own action after the fault.
    #[serde(default)]
    pub safe_actions: u32,
    /// The largest |DAC voltage| over the trial (V).
    pub max_abs_u_v: f64,
    /// The largest |tip deflection| over the trial (m).
    pub max_tip_m: f64,
    #[serde(skip)]
    t_fault_ns: u64,
    #[serde(skip)]
    t_end_ns: u64,
}

struct Observer {
    _node: flexdamp_runtime::ipc::IpcNode,
    truth: ipc::Subscriber<SimTruth>,
    statuses: ipc::Subscriber<ActuatorStatus>,
    states: ipc::Subscriber<SupervisorState>,
    samples: ipc::Subscriber<SensorSample>,
    rogue: ipc::Publisher<SensorSample>,
    sim: ipc::Publisher<flexdamp_msg::SimCommand>,
    rogue_event: iceoryx2::port::notifier::Notifier<iceoryx2::service::ipc::Service>,
    state: Option<SupervisorState>,
    last_sample: Option<SensorSample>,
    /// Newest actuator statuses: (t_sample, source, instance).
    recent: std::collections::VecDeque<(u64, Result<Source, u32>, u64)>,
}

/// What one observation window saw.
#[derive(Default)]
struct Seen {
    max_u: f64,
    non_finite: bool,
    max_tip: f64,
    t_safe: Option<u64>,
    /// Statuses after the fault answered by actuator-proc's own action, not a command.
    safe_actions: u32,
}

impl Observer {
    fn new(d: &flexdamp_runtime::ipc::Domain) -> Result<Self> {
        let node = d.node(&format!("faults-{}", std::process::id()))?;
        Ok(Observer {
            truth: subscriber_with_buffer(&node, services::SIM_TRUTH, RECORDER_BUFFER)?,
            statuses: subscriber_with_buffer(&node, services::ACTUATOR, RECORDER_BUFFER)?,
            states: subscriber_with_buffer(&node, services::SUPERVISOR_STATE, RECORDER_BUFFER)?,
            samples: subscriber_with_buffer(&node, services::SENSOR, RECORDER_BUFFER)?,
            rogue: publisher(&node, services::SENSOR)?,
            sim: publisher(&node, services::SIM_COMMAND)?,
            rogue_event: flexdamp_runtime::ipc::notifier(&node, services::SENSOR)?,
            _node: node,
            state: None,
            last_sample: None,
            recent: std::collections::VecDeque::new(),
        })
    }

    /// Drains everything; folds it into `seen` (safe output counted from `t_fault`).
    fn poll(&mut self, seen: &mut Seen, t_fault: u64) {
        while let Ok(Some(t)) = self.truth.receive() {
            if !t.dac_v.is_finite() {
                seen.non_finite = true;
            }
            seen.max_u = seen.max_u.max(t.dac_v.abs());
            seen.max_tip = seen.max_tip.max(t.tip_deflection_m.abs());
            if t.watchdog_active != 0 && t.t_ns >= t_fault && seen.t_safe.is_none() {
                seen.t_safe = Some(t.t_ns);
            }
        }
        while let Ok(Some(st)) = self.statuses.receive() {
            if !st.applied_v.is_finite() {
                seen.non_finite = true;
            }
            seen.max_u = seen.max_u.max(st.applied_v.abs());
            if st.seq != 0 {
                self.recent
                    .push_back((st.t_sample_ns, st.source(), st.instance_id));
                while self.recent.len() > 16 {
                    self.recent.pop_front();
                }
            }
            // A safe authority holds the output: the actuator's own action, or the loop
            // answering a sample taken after the fault.
            if st.source() != Ok(Source::Controller) && st.seq != 0 && st.t_sample_ns >= t_fault {
                seen.safe_actions += 1;
            }
            let safe = st.source() != Ok(Source::Controller) || st.t_sample_ns > t_fault;
            if safe && st.t_dac_written_ns >= t_fault && seen.t_safe.is_none() {
                seen.t_safe = Some(st.t_dac_written_ns);
            }
        }
        while let Ok(Some(s)) = self.states.receive() {
            self.state = Some(*s);
        }
        while let Ok(Some(s)) = self.samples.receive() {
            if s.flags.is_empty() && s.angle_rad.is_finite() {
                self.last_sample = Some(*s);
            }
        }
    }

    /// A fault for the simulated segment (`rig-sim --ethercat`): the terminal at `position`
    /// (0 for the whole segment), with its argument.
    fn bus_fault(&self, kind: SimCommandKind, position: u16, arg: u32) -> Result<()> {
        self.sim
            .send_copy(flexdamp_msg::SimCommand {
                kind: kind as u32,
                _reserved: 0,
                value: bus_fault_value(position, arg),
            })
            .map_err(|e| anyhow!("the bus fault could not be sent: {e:?}"))?;
        Ok(())
    }

    /// Damping, with the last statuses all the active instance's commands.
    fn damping(&self) -> bool {
        let Some(st) = self.state else {
            return false;
        };
        let now = now_ns();
        st.mode_at(now) == RigMode::Damping
            && self.recent.len() >= 8
            && self.recent.iter().rev().take(8).all(|&(t, src, inst)| {
                src == Ok(Source::Controller)
                    && inst == st.active_instance
                    && now.saturating_sub(t) < 200_000_000
            })
    }
}

struct Campaign {
    scratch: supervisor::deploy::Scratch,
    child: Option<Child>,
    deployments: usize,
    /// A control fault's trial recovers only once this instance (the good one it replaced)
    /// is active again.
    expect_active: Option<u64>,
    /// A control fault's trial: when the loop was on a safe or known-good controller again
    /// (the fallback seen).
    control_safe: Option<u64>,
    /// A trial lost for a reason of its class's own (a second copy that did not refuse).
    class_failure: Option<String>,
    /// The simulated EtherCAT segment the loop runs on (`--ethercat`); dropped after the
    /// deployment is down.
    segment: Option<crate::veth::Segment>,
    /// A supervisor class's trial recovers only once a new supervisor adopted the loop of
    /// this one (its pid).
    expect_adoption_from: Option<u32>,
    /// The deployment's `orphan_hold_s`.
    orphan_hold_s: f64,
}

/// Whether the supervisor's bus report shows the bus fault `fault` (its counters `before`
/// the fault against `after` the trial): lost frames, short working counters, or the OP
/// requests that bring a fallen terminal back. The bridge's counters start again with it.
fn bus_fault_seen(
    fault: FaultClass,
    before: Option<&BusReport>,
    after: Option<&BusReport>,
) -> Result<String, String> {
    let (Some(b), Some(a)) = (before, after) else {
        return Err("no bus report in rig status".into());
    };
    if a.exchanges < b.exchanges {
        return Err("the bridge restarted during the trial".into());
    }
    let (what, grew) = match fault {
        FaultClass::BusLinkDownShort | FaultClass::BusLinkDownLong | FaultClass::BusFramesLost => {
            ("frames lost", a.lost.saturating_sub(b.lost))
        }
        FaultClass::BusWkcError => (
            "working-counter errors",
            a.wkc_errors.saturating_sub(b.wkc_errors),
        ),
        FaultClass::BusTerminalSafeOp | FaultClass::BusTerminalInit => (
            "OP requests and re-inits",
            (a.op_requests + a.reinits).saturating_sub(b.op_requests + b.reinits),
        ),
        _ => return Ok(String::new()),
    };
    if grew == 0 {
        return Err(format!("rig status shows no {what}"));
    }
    if a.state != BusState::Op {
        return Err(format!("the bus is {:?}, not back in OP", a.state));
    }
    Ok(format!("rig status: {grew} {what}, back in OP"))
}

impl Drop for Campaign {
    /// Whatever ended the campaign early: its deployment goes down in order, never orphaned.
    fn drop(&mut self) {
        if self.child.is_some() {
            self.shut_down(Duration::from_secs(20));
        }
    }
}

impl Campaign {
    /// `rig down` to the campaign's deployment, then its `rig up` reaped (killed if it is
    /// still there after `timeout`).
    fn shut_down(&mut self, timeout: Duration) {
        self.request(&Request::Down);
        if let Some(child) = self.child.take() {
            supervisor::deploy::wait_or_kill(child, timeout);
        }
    }

    fn start_rig(&mut self) -> Result<()> {
        let log = format!("rig-up-{}.log", self.deployments);
        self.deployments += 1;
        self.child = Some(self.scratch.spawn_up(&log)?);
        Ok(())
    }

    fn client(&self) -> Result<supervisor::client::OperatorClient> {
        supervisor::client::OperatorClient::connect(Some(&self.scratch.file))
    }

    fn status(&self) -> Option<StatusReport> {
        self.client().ok()?.status().ok()
    }

    fn pid_of(&self, name: &str) -> Option<i32> {
        self.status()?.running(name).map(|p| p.pid as i32)
    }

    fn all_running(&self) -> bool {
        self.status().is_some_and(|s| {
            s.mode == RigMode::Damping
                && s.swap.is_none()
                && s.processes.iter().all(|p| p.state == ProcessState::Running)
                // Every process of the deployment; a swap's replaced instance on probation
                // runs beside them.
                && ProcessKind::LAUNCH_ORDER
                    .iter()
                    .all(|k| s.processes.iter().any(|p| p.name == k.name()))
                // On a bus, the bus is back in OP.
                && s.bus.as_ref().is_none_or(|b| b.state == BusState::Op)
        })
    }

    fn request(&self, req: &Request) {
        if let Ok(c) = self.client() {
            let _ = c.call(req);
        }
    }
}

fn signal(pid: i32, sig: rustix::process::Signal) {
    if let Some(p) = rustix::process::Pid::from_raw(pid) {
        let _ = rustix::process::kill_process(p, sig);
    }
}

/// Waits (observing) until the rig damps with every process running and the tip is at rest
/// (within `REST_TIP_M` for half a second): a trial starts from a quiet beam, not from the
/// last one's swing.
fn wait_healthy(c: &Campaign, obs: &mut Observer, timeout_s: f64) -> bool {
    let end = now_ns() + (timeout_s * 1e9) as u64;
    let mut window = Seen::default();
    let mut window_end = now_ns() + 500_000_000;
    while now_ns() < end {
        obs.poll(&mut window, u64::MAX);
        if now_ns() >= window_end {
            if obs.damping() && c.all_running() && window.max_tip < REST_TIP_M {
                return true;
            }
            window = Seen::default();
            window_end = now_ns() + 500_000_000;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// `rig inject`: the fault injected, or why not; the fallbacks counted before it and what
/// the supervisor said.
fn inject_fault(
    c: &Campaign,
    fault: flexdamp_msg::operator::InjectedFault,
) -> Result<(usize, String)> {
    let client = c.client()?;
    let before = client.status()?.fallbacks_total;
    let reply = client.call(&Request::InjectFault { fault })?;
    let said = supervisor::client::message(&reply);
    if !matches!(reply, Reply::Done { .. }) {
        bail!("{said}");
    }
    Ok((before, said))
}

/// Observes until the supervisor reports a fallback beyond the `before` it had (at most 8 s);
/// marks the loop safe then. Says what it saw.
fn wait_fallback(
    c: &mut Campaign,
    obs: &mut Observer,
    seen: &mut Seen,
    t_fault: u64,
    before: usize,
) -> String {
    let end = now_ns() + 8_000_000_000;
    while now_ns() < end {
        observe_for(obs, seen, t_fault, 20);
        if let Some(s) = c.status().filter(|s| s.fallbacks_total > before) {
            c.control_safe = Some(now_ns());
            return s.fallbacks.last().map_or("a fallback".into(), |f| {
                format!(
                    "fallback {} → {} ({:.0} ms to detect)",
                    f.monitor, f.to, f.detect_ms
                )
            });
        }
    }
    "no fallback within 8 s".into()
}

/// Waits for a child (observing), killing it after `ms`; its output, and whether it had to
/// be killed.
fn wait_child(
    mut child: Child,
    obs: &mut Observer,
    seen: &mut Seen,
    t_fault: u64,
    ms: u64,
) -> Result<(std::process::Output, bool)> {
    let end = now_ns() + ms * 1_000_000;
    while now_ns() < end && child.try_wait()?.is_none() {
        observe_for(obs, seen, t_fault, 10);
    }
    let timed_out = child.try_wait()?.is_none();
    if timed_out {
        let _ = child.kill();
    }
    Ok((child.wait_with_output()?, timed_out))
}

/// Observes for `ms` milliseconds.
fn observe_for(obs: &mut Observer, seen: &mut Seen, t_fault: u64, ms: u64) {
    let end = now_ns() + ms * 1_000_000;
    while now_ns() < end {
        obs.poll(seen, t_fault);
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// SIGKILL of the campaign's supervisor; after 0.1–0.6 s of the loop on its own, a new
/// `rig up` on the same deployment (as systemd's restart would be), which must adopt it.
fn kill_supervisor(
    c: &mut Campaign,
    obs: &mut Observer,
    seen: &mut Seen,
    t_fault: u64,
    rng: &mut rand_chacha::ChaCha8Rng,
    before: String,
) -> Result<String> {
    let child = c.child.as_mut().ok_or_else(|| anyhow!("no supervisor"))?;
    let pid = child.id();
    let _ = child.kill();
    let _ = child.wait();
    c.child = None;
    c.expect_adoption_from = Some(pid);
    let alone = rng.gen_range(100..600);
    observe_for(obs, seen, t_fault, alone);
    c.start_rig()?;
    Ok(format!(
        "{before}SIGKILL of the supervisor (pid {pid}); {alone} ms later a new rig up"
    ))
}

/// Injects `fault` (observing while it lasts); returns a description.
fn inject(
    fault: FaultClass,
    c: &mut Campaign,
    obs: &mut Observer,
    seen: &mut Seen,
    t_fault: u64,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<String> {
    use rustix::process::Signal;
    if let Some((true, kind)) = fault.target() {
        let name = kind.name();
        if let Some(pid) = c.pid_of(name) {
            signal(pid, Signal::KILL);
            return Ok(format!("SIGKILL {name} (pid {pid})"));
        }
    }
    if let Some((false, kind)) = fault.target() {
        let name = kind.name();
        let pid = c.pid_of(name).ok_or_else(|| anyhow!("no {name} to hang"))?;
        let ms = rng.gen_range(100..800);
        signal(pid, Signal::STOP);
        observe_for(obs, seen, t_fault, ms);
        signal(pid, Signal::CONT);
        return Ok(format!(
            "SIGSTOP {name} (pid {pid}) for {ms} ms, then SIGCONT"
        ));
    }
    match fault {
        FaultClass::KillDuringSwap => {
            let to = if rng.gen_bool(0.5) {
                "lqr-tuned"
            } else {
                "h2-tuned"
            };
            let client = c.client()?;
            let answer = supervisor::client::message(&client.call(&Request::Swap {
                controller: ControllerRef::Preset(to.to_string()),
            })?);
            let ms = rng.gen_range(20..250);
            observe_for(obs, seen, t_fault, ms);
            let s = client.status()?;
            let old = s.active_controller.instance_id;
            let new = s.swap.as_ref().map(|sw| sw.to_instance);
            let victim_new = rng.gen_bool(0.5);
            let target = if victim_new { new.unwrap_or(old) } else { old };
            let pid = s
                .processes
                .iter()
                .find(|p| p.instance_id == target)
                .map(|p| p.pid);
            if let Some(pid) = pid {
                signal(pid as i32, Signal::KILL);
            }
            Ok(format!(
                "{answer}; after {ms} ms SIGKILL instance {target} ({})",
                if victim_new && new.is_some() {
                    "the new one"
                } else {
                    "the active one"
                }
            ))
        }
        FaultClass::KillSupervisor => kill_supervisor(c, obs, seen, t_fault, rng, "".into()),
        FaultClass::KillSupervisorAtRest => {
            // The strike damped out first.
            observe_for(obs, seen, t_fault, 2500);
            kill_supervisor(c, obs, seen, t_fault, rng, "at rest; ".into())
        }
        FaultClass::KillSupervisorMoving => {
            let s = c.status().ok_or_else(|| anyhow!("no status"))?;
            let to = if s.setpoint_deg > 20.0 { 10.0 } else { 30.0 };
            c.request(&Request::Move {
                to_rad: f64::to_radians(to),
                duration_s: 0.6,
                shaper: flexdamp_msg::ShaperKind::None,
            });
            let ms = rng.gen_range(50..400);
            observe_for(obs, seen, t_fault, ms);
            kill_supervisor(
                c,
                obs,
                seen,
                t_fault,
                rng,
                format!("{ms} ms into a 0.6 s move to {to}°; "),
            )
        }
        FaultClass::KillSupervisorSwapping => {
            let to = if rng.gen_bool(0.5) {
                "lqr-tuned"
            } else {
                "h2-tuned"
            };
            c.request(&Request::Swap {
                controller: ControllerRef::Preset(to.to_string()),
            });
            let ms = rng.gen_range(20..250);
            observe_for(obs, seen, t_fault, ms);
            kill_supervisor(
                c,
                obs,
                seen,
                t_fault,
                rng,
                format!("{ms} ms into a swap to {to}; "),
            )
        }
        FaultClass::KillSupervisorAndEstimator => {
            let est = c
                .pid_of("estimator-proc")
                .ok_or_else(|| anyhow!("no estimator-proc"))?;
            signal(est, Signal::KILL);
            kill_supervisor(
                c,
                obs,
                seen,
                t_fault,
                rng,
                format!("SIGKILL estimator-proc (pid {est}), then "),
            )
        }
        FaultClass::HangSupervisorShort | FaultClass::HangSupervisorLong => {
            let child = c.child.as_ref().ok_or_else(|| anyhow!("no supervisor"))?;
            let pid = child.id() as i32;
            let ms = if fault == FaultClass::HangSupervisorShort {
                2000
            } else {
                (c.orphan_hold_s * 1000.0) as u64 + 1000
            };
            signal(pid, Signal::STOP);
            observe_for(obs, seen, t_fault, ms);
            signal(pid, Signal::CONT);
            Ok(format!(
                "SIGSTOP of the supervisor (pid {pid}) for {ms} ms, then SIGCONT"
            ))
        }
        FaultClass::TwoFaultsAtOnce => {
            let a = ["estimator-proc", "sensor-proc", "actuator-proc", "recorder"];
            let i = rng.gen_range(0..a.len());
            let mut j = rng.gen_range(0..a.len() - 1);
            if j >= i {
                j += 1;
            }
            let (pa, pb) = (c.pid_of(a[i]), c.pid_of(a[j]));
            let hang = rng.gen_bool(0.5);
            if let Some(p) = pa {
                signal(p, Signal::KILL);
            }
            if let Some(p) = pb {
                signal(p, if hang { Signal::STOP } else { Signal::KILL });
            }
            if hang {
                observe_for(obs, seen, t_fault, 500);
                if let Some(p) = pb {
                    signal(p, Signal::CONT);
                }
            }
            Ok(format!(
                "SIGKILL {} and {} {}",
                a[i],
                if hang { "SIGSTOP (500 ms)" } else { "SIGKILL" },
                a[j]
            ))
        }
        FaultClass::CorruptSensorData => {
            // A corrupt publisher on the sensor bus, at the loop rate, for 50 ms: NaN, inf,
            // out-of-range, frozen repeats and timestamps going backwards, each with the next
            // sequence number.
            let kinds = [
                "nan angle",
                "inf torque",
                "out of range",
                "frozen",
                "time backwards",
            ];
            let kind = kinds[rng.gen_range(0..kinds.len())];
            for _ in 0..10 {
                let Some(mut s) = obs.last_sample else { break };
                s.seq += 1;
                match kind {
                    "nan angle" => s.angle_rad = f64::NAN,
                    "inf torque" => s.torque_nm = f64::INFINITY,
                    "out of range" => s.angle_rad = 1e9,
                    "frozen" => {}
                    _ => s.t_sample_ns = s.t_sample_ns.saturating_sub(1_000_000_000),
                }
                let _ = obs.rogue.send_copy(s);
                let _ = obs.rogue_event.notify();
                observe_for(obs, seen, t_fault, 5);
            }
            Ok(format!("10 corrupt samples ({kind}) on the sensor bus"))
        }
        FaultClass::WrongModelDesign => {
            // Valid and stable on its own model: a beam whose first mode is 40 % below the
            // rig's. The readiness judge, at rest, cannot tell; the monitors must.
            let path = c.scratch.dir.join("wrong-model.bin");
            if !path.exists() {
                let mut wrong = flexdamp_model::config::RigConfig::paper();
                wrong.beam.first_mode_hz *= 0.6;
                let d = flexdamp_model::presets::preset_design(&wrong, "h2-tuned")
                    .map_err(|e| anyhow!("designing the wrong model: {e}"))?;
                d.save(&path)?;
            }
            let client = c.client()?;
            let before = client.status()?.active_controller.instance_id;
            let reply = client.call(&Request::Swap {
                controller: ControllerRef::Design(path.display().to_string()),
            })?;
            c.expect_active = Some(before);
            let Reply::SwapStarted { id, .. } = reply else {
                return Ok(format!(
                    "the wrong-model design was refused before the switch: {}",
                    supervisor::client::message(&reply)
                ));
            };
            // Once it is switched in, a strike: vibration for it to mishandle.
            let end = now_ns() + 5_000_000_000;
            while now_ns() < end {
                observe_for(obs, seen, t_fault, 20);
                if client
                    .status()
                    .is_ok_and(|s| s.swap_record(id).is_some_and(|r| r.switched))
                {
                    break;
                }
            }
            c.request(&Request::Impulse { impulse_n_s: 0.02 });
            Ok(format!(
                "swap {id} to a design for a first mode 40 % low, then a 0.02 N·s strike"
            ))
        }
        FaultClass::TorqueSignFlip | FaultClass::TorqueStuck | FaultClass::TorqueBiasStep => {
            use flexdamp_msg::operator::InjectedFault;
            let f = match fault {
                FaultClass::TorqueSignFlip => InjectedFault::TorqueSignFlip,
                FaultClass::TorqueStuck => InjectedFault::TorqueStuck,
                _ => InjectedFault::TorqueBias {
                    nm: if rng.gen_bool(0.5) { 1.0 } else { -1.0 } * rng.gen_range(0.15..0.5),
                },
            };
            let (before, _) = inject_fault(c, f)?;
            if !matches!(f, InjectedFault::TorqueBias { .. }) {
                // Vibration for the faulty channel to mishandle.
                observe_for(obs, seen, t_fault, 50);
                c.request(&Request::Impulse { impulse_n_s: 0.02 });
            }
            let fallback = wait_fallback(c, obs, seen, t_fault, before);
            // The channel repaired, the operator asks for damping again.
            c.request(&Request::InjectFault {
                fault: InjectedFault::ClearSensor,
            });
            observe_for(obs, seen, t_fault, 300);
            c.request(&Request::Mode {
                mode: RigMode::Damping,
            });
            Ok(format!(
                "{f:?}; {fallback}; then repaired and damping requested"
            ))
        }
        FaultClass::CorruptEstimator => {
            let (before, done) =
                inject_fault(c, flexdamp_msg::operator::InjectedFault::EstimatorState)?;
            let fallback = wait_fallback(c, obs, seen, t_fault, before);
            Ok(format!("{done}; {fallback}"))
        }
        FaultClass::SecondCopy => {
            let status = c.client()?.status()?;
            let rig_toml = Path::new(&status.run_dir).join("rig.toml");
            let bin = std::env::current_exe()?
                .parent()
                .map(Path::to_path_buf)
                .ok_or_else(|| anyhow!("no folder for the binaries"))?;
            let mut notes = Vec::new();
            let mut failures = Vec::new();
            for role in flexdamp_runtime::process::SINGLE_ROLES {
                let child = std::process::Command::new(bin.join(role))
                    .arg("--config")
                    .arg(&rig_toml)
                    .env_remove("RUST_BACKTRACE")
                    .stdout(std::process::Stdio::null())
                    .stderr(std::process::Stdio::piped())
                    .spawn()?;
                let (out, _) = wait_child(child, obs, seen, t_fault, 5_000)?;
                let err = String::from_utf8_lossy(&out.stderr);
                if out.status.success() || !err.contains("already runs") {
                    failures.push(format!(
                        "a second {role} did not refuse ({}): {}",
                        out.status,
                        err.lines().last().unwrap_or("")
                    ));
                } else {
                    notes.push(format!("{role} refused"));
                }
            }
            // An estimator is no single role (a swap runs two): the supervisor finds it.
            let child = std::process::Command::new(bin.join("estimator-proc"))
                .args(["--instance", "1", "--config"])
                .arg(&rig_toml)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .spawn()?;
            let (out, timed_out) = wait_child(child, obs, seen, t_fault, 6_000)?;
            if timed_out {
                failures.push("a foreign estimator-proc was not stopped within 6 s".to_string());
            } else {
                notes.push(format!(
                    "a foreign estimator-proc stopped by the supervisor ({})",
                    out.status
                ));
            }
            observe_for(obs, seen, t_fault, 200);
            if seen.safe_actions > SECOND_COPY_SAFE_ACTIONS {
                failures.push(format!(
                    "{} safe actions while the copies ran",
                    seen.safe_actions
                ));
            }
            if !failures.is_empty() {
                c.class_failure = Some(failures.join("; "));
            }
            Ok(format!(
                "{}; {} safe actions",
                notes.join(", "),
                seen.safe_actions
            ))
        }
        FaultClass::PayloadChange => {
            // Not a fault: what a user does. Any fallback here is a false alarm.
            let grams = rng.gen_range(50.0..300.0f64).round();
            let payload = |obs: &Observer, kg: f64| {
                let _ = obs.sim.send_copy(flexdamp_msg::SimCommand::new(
                    flexdamp_msg::SimCommandKind::AddedMass,
                    kg,
                ));
            };
            payload(obs, grams * 1e-3);
            observe_for(obs, seen, t_fault, 300);
            c.request(&Request::Impulse { impulse_n_s: 0.03 });
            observe_for(obs, seen, t_fault, 3000);
            payload(obs, 0.0);
            observe_for(obs, seen, t_fault, 500);
            Ok(format!(
                "{grams} g added, a 0.03 N·s strike, 3 s, then back to 0 g"
            ))
        }
        FaultClass::MoveSequence => {
            let home = c.status().map_or(0.0, |s| s.setpoint_deg);
            let mut done = Vec::new();
            for i in 0..4 {
                let to = if i == 3 {
                    home
                } else {
                    home + rng.gen_range(-30.0..30.0f64).round()
                };
                let duration_s = (rng.gen_range(0.3..1.0f64) * 10.0).round() / 10.0;
                c.request(&Request::Move {
                    to_rad: to.to_radians(),
                    duration_s,
                    shaper: flexdamp_msg::ShaperKind::None,
                });
                done.push(format!("{to:.0}° in {duration_s} s"));
                observe_for(obs, seen, t_fault, 1500);
            }
            Ok(format!("moves to {}", done.join(", ")))
        }
        FaultClass::StrikeStorm => {
            // Not a fault: a payload knocked again and again, as on an ordinary day. 10 s of
            // strikes of either sign up to 0.05 N·s, at random 0.2–1.5 s intervals, under the
            // good controller: any fallback is a false alarm.
            let end = now_ns() + 10_000_000_000;
            let (mut n, mut largest, mut closest) = (0u32, 0.0f64, u64::MAX);
            while now_ns() < end {
                let sign = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
                let a = (rng.gen_range(0.005..0.05f64) * 1e3).round() / 1e3;
                c.request(&Request::Impulse {
                    impulse_n_s: sign * a,
                });
                n += 1;
                largest = largest.max(a);
                let gap_ms = rng.gen_range(200..1500);
                closest = closest.min(gap_ms);
                observe_for(obs, seen, t_fault, gap_ms);
            }
            Ok(format!(
                "{n} strikes in 10 s, up to {largest} N·s, the closest {closest} ms apart"
            ))
        }
        FaultClass::CpuLoadBurst => {
            let ms = rng.gen_range(300..1500);
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let workers: Vec<_> = (0..4)
                .map(|_| {
                    let stop = stop.clone();
                    std::thread::spawn(move || {
                        let mut x = 0u64;
                        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                            x = std::hint::black_box(
                                x.wrapping_mul(6364136223846793005).wrapping_add(1),
                            );
                        }
                    })
                })
                .collect();
            observe_for(obs, seen, t_fault, ms);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            for w in workers {
                let _ = w.join();
            }
            Ok(format!("4 busy threads for {ms} ms"))
        }
        FaultClass::BusLinkDownShort | FaultClass::BusLinkDownLong => {
            let seg = c
                .segment
                .as_ref()
                .ok_or_else(|| anyhow!("{fault} needs the campaign on a segment (--ethercat)"))?;
            let ms = if fault == FaultClass::BusLinkDownShort {
                50
            } else {
                1000
            };
            seg.veth.set(&seg.veth.a, false)?;
            observe_for(obs, seen, t_fault, ms);
            seg.veth.set(&seg.veth.a, true)?;
            Ok(format!("ip link set {} down, {ms} ms, up", seg.veth.a))
        }
        FaultClass::BusFramesLost => {
            let n = rng.gen_range(3..=40u32);
            obs.bus_fault(SimCommandKind::BusDropFrames, 0, n)?;
            Ok(format!("the segment loses the next {n} frames"))
        }
        FaultClass::BusWkcError => {
            let (p, n) = (rng.gen_range(1..=3u16), rng.gen_range(3..=40u32));
            obs.bus_fault(SimCommandKind::BusSkipProcessData, p, n)?;
            Ok(format!(
                "the terminal at position {p} misses {n} process-data frames"
            ))
        }
        FaultClass::BusTerminalSafeOp | FaultClass::BusTerminalInit => {
            let p = rng.gen_range(1..=3u16);
            let (kind, to, code) = if fault == FaultClass::BusTerminalInit {
                (
                    SimCommandKind::BusTerminalInit,
                    "INIT",
                    al_code::UNSPECIFIED,
                )
            } else {
                (
                    SimCommandKind::BusTerminalSafeOp,
                    "SAFE-OP",
                    al_code::SM_WATCHDOG,
                )
            };
            obs.bus_fault(kind, p, u32::from(code))?;
            Ok(format!(
                "the terminal at position {p} drops to {to} (AL status 0x{code:04X})"
            ))
        }
        other => bail!("{other}: its process is not running"),
    }
}

/// What `rig faults` is asked.
#[derive(Debug, Clone, Default)]
pub struct CampaignOptions<'a> {
    /// Trials in all, cycling through the classes.
    pub trials: usize,
    /// The seed of the instants, durations and targets.
    pub seed: u64,
    /// The report as JSON.
    pub json: bool,
    /// Only the classes whose name contains this.
    pub only: Option<&'a str>,
    /// The loop on a simulated EtherCAT segment of the campaign's own (a veth pair; root),
    /// with the bus classes beside the others.
    pub ethercat: bool,
}

/// The classes a campaign runs: the bus classes only on a segment.
fn classes_for(only: Option<&str>, ethercat: bool) -> Result<Vec<FaultClass>> {
    let named: Vec<FaultClass> = FaultClass::ALL
        .into_iter()
        .filter(|c| only.is_none_or(|o| c.name().contains(o)))
        .collect();
    if named.is_empty() {
        bail!(
            "--only {:?}: no fault class contains it (the classes: {})",
            only.unwrap_or(""),
            FaultClass::ALL.map(FaultClass::name).join("; ")
        );
    }
    let classes: Vec<FaultClass> = named
        .iter()
        .copied()
        .filter(|c| ethercat || !c.is_bus_fault())
        .collect();
    if classes.is_empty() {
        bail!(
            "--only {:?}: the bus classes run on an EtherCAT segment: add --ethercat",
            only.unwrap_or("")
        );
    }
    Ok(classes)
}

/// `rig faults`.
pub fn campaign(o: &CampaignOptions) -> Result<()> {
    let (trials, seed, json) = (o.trials, o.seed, o.json);
    let classes = classes_for(o.only, o.ethercat)?;
    // The segment's pair first: the deployment names its MainDevice's end.
    let veth = if o.ethercat {
        Some(crate::veth::Veth::new("f")?)
    } else {
        None
    };
    // A campaign kills each process many times: no restart limit, a short backoff.
    let extra: String = supervisor::deploy::PROCESSES
        .iter()
        .map(|p| {
            format!(
                "[process.{p}]\nmax_restarts = 100000\nbackoff_initial_s = 0.05\nbackoff_max_s = 0.2\n"
            )
        })
        .collect();
    // The control-fault classes corrupt the loop on purpose; the wrong-model design is let
    // through the pre-switch check, so that the runtime monitors must catch it.
    let io = veth
        .as_ref()
        .map_or(String::new(), |v| format!("io = \"ethercat:{}\"\n", v.a));
    let extra = format!("fault_injection = true\nswap_model_check = false\n{io}{extra}");
    let scratch = supervisor::deploy::Scratch::new("faults", &extra)?;
    let segment = match veth {
        Some(v) => Some(crate::veth::Segment::start(
            v,
            &scratch.dir,
            &scratch.dir.join("rig.toml"),
        )?),
        None => None,
    };
    let (dir, cfg, tag) = (
        scratch.dir.clone(),
        scratch.cfg.clone(),
        scratch.cfg.deployment.prefix.clone(),
    );
    let ipc = flexdamp_runtime::ipc::Domain::new(&cfg.deployment)?;
    let mut c = Campaign {
        scratch,
        child: None,
        deployments: 0,
        expect_active: None,
        control_safe: None,
        class_failure: None,
        segment,
        expect_adoption_from: None,
        orphan_hold_s: supervisor::deploy::Deployment::load(None)?.orphan_hold_s,
    };
    c.start_rig()?;
    let mut obs = Observer::new(&ipc)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let limit = cfg.voltage_limit_v();
    let bar = (!json).then(|| {
        let b = indicatif::ProgressBar::new(trials as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let mut results = Vec::new();
    for index in 0..trials {
        let fault = classes[index % classes.len()];
        if let Some(b) = &bar {
            b.set_message(fault.name());
        }
        if !wait_healthy(&c, &mut obs, 30.0) {
            bail!(
                "the rig is not damping with every process running before trial {index} ({fault}); logs in {}",
                dir.display()
            );
        }
        // Vibration to damp, then the fault at a random instant.
        c.request(&Request::Impulse { impulse_n_s: 0.03 });
        let mut seen = Seen::default();
        observe_for(&mut obs, &mut seen, u64::MAX, rng.gen_range(100..900));
        let mut seen = Seen {
            max_u: seen.max_u,
            max_tip: seen.max_tip,
            ..Seen::default()
        };
        let bus_before = fault
            .is_bus_fault()
            .then(|| c.status().and_then(|s| s.bus))
            .flatten();
        let t_fault = now_ns();
        let detail = match inject(fault, &mut c, &mut obs, &mut seen, t_fault, &mut rng) {
            Ok(d) => d,
            Err(e) => format!("injection failed: {e:#}"),
        };
        // Recovery: damping again with every process running.
        let deadline = t_fault + (RECOVERY_TIMEOUT_S * 1e9) as u64;
        let mut t_recovered = None;
        let mut t_adopted = None;
        let mut adoption_failure = None;
        while now_ns() < deadline {
            obs.poll(&mut seen, t_fault);
            let back = c
                .expect_active
                .is_none_or(|i| obs.state.is_some_and(|st| st.active_instance == i));
            let status = c.status();
            if let (Some(from), None) = (c.expect_adoption_from, t_adopted) {
                match status.as_ref().and_then(|s| s.adoption.as_ref()) {
                    Some(a) if a.from_supervisor_pid == from => t_adopted = Some(now_ns()),
                    Some(a) => {
                        adoption_failure = Some(format!(
                            "adopted from pid {}, not the killed {from}",
                            a.from_supervisor_pid
                        ))
                    }
                    None if status.is_some() => {
                        adoption_failure = Some("the new supervisor did not adopt".into())
                    }
                    None => {}
                }
            }
            let adopted = c.expect_adoption_from.is_none() || t_adopted.is_some();
            if back && adopted && obs.damping() && c.all_running() {
                t_recovered = Some(now_ns());
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        c.expect_adoption_from = None;
        observe_for(&mut obs, &mut seen, t_fault, 200);
        c.expect_active = None;
        if fault.is_control_fault() {
            // A control fault reaches the output by design: the rig is safe again once the
            // monitors fell back (to the PD baseline, a restart), or once the good controller
            // drives the DAC again.
            seen.t_safe = c.control_safe.take().or(t_recovered);
        }
        let mut why = Vec::new();
        if let Some(f) = c.class_failure.take() {
            why.push(f);
        }
        let mut detail = detail;
        if fault.is_bus_fault() {
            let after = c.status().and_then(|s| s.bus);
            match bus_fault_seen(fault, bus_before.as_ref(), after.as_ref()) {
                Ok(seen_by) => detail = format!("{detail}; {seen_by}"),
                Err(e) => why.push(e),
            }
        }
        if seen.non_finite {
            why.push("a non-finite output".to_string());
        }
        if seen.max_u > limit + 1e-9 {
            why.push(format!(
                "|u| = {:.3} V beyond the {limit:.2} V limit",
                seen.max_u
            ));
        }
        if seen.max_tip > TIP_BOUND_M {
            why.push(format!("tip {:.3} m beyond {TIP_BOUND_M} m", seen.max_tip));
        }
        if t_recovered.is_none() {
            why.push(format!("not recovered within {RECOVERY_TIMEOUT_S} s"));
        }
        if let (None, Some(f)) = (t_adopted, adoption_failure) {
            why.push(f);
        }
        if fault.is_supervisor_fault() {
            // Nothing of the loop's path failed: the loop must not have noticed.
            if seen.safe_actions > 0 {
                why.push(format!(
                    "{} safe actions: the loop noticed its supervisor's fault",
                    seen.safe_actions
                ));
            }
            seen.t_safe = None;
        } else if seen.t_safe.is_none() {
            why.push("no safe output seen".into());
        }
        let ms = |t: Option<u64>| t.map(|t| t.saturating_sub(t_fault) as f64 / 1e6);
        results.push(Trial {
            index,
            fault: fault.to_string(),
            detail,
            survived: why.is_empty(),
            why: why.join("; "),
            safe_ms: ms(seen.t_safe),
            recover_ms: ms(t_recovered),
            adopted_ms: ms(t_adopted),
            detect_ms: None,
            safe_actions: seen.safe_actions,
            max_abs_u_v: seen.max_u,
            max_tip_m: seen.max_tip,
            t_fault_ns: t_fault,
            t_end_ns: now_ns(),
        });
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    // Down, in order, and what is left.
    c.shut_down(Duration::from_secs(30));
    // The segment's rig-sim is a node of the deployment too: stopped before the sweep.
    drop(c.segment.take());
    drop(obs);
    // The last node out sweeps what processes killed mid-cleanup left (the supervisor could
    // not: this campaign's observer was still there).
    if let Ok(node) = ipc.node("faults-sweep") {
        ipc.clean_dead_nodes();
        ipc.sweep_stale_services(&node);
    }
    ipc.remove_global_segment_after_shutdown();
    let leftovers = supervisor::cleanup::leftovers(&tag, Path::new(&cfg.deployment.root_path));
    let period_ns = (1e9 / cfg.model.sample_rate_hz).round() as u64;
    let gaps = recording_gaps(&dir.join("runs"), &results, period_ns)?;
    let per_trial = results_windows(&results);
    let windows: Vec<(u64, u64)> = per_trial.iter().flatten().copied().collect();
    let alarms = false_alarms(&dir.join("runs"), &windows)?;
    let found = detections(&dir.join("runs"), &per_trial)?;
    for (t, d) in results.iter_mut().zip(found) {
        t.detect_ms = d;
    }
    report(
        &results,
        &Findings {
            gaps: &gaps,
            leftovers: &leftovers,
            false_alarms: &alarms,
        },
        limit,
        o,
    )
}

/// Every recording of the campaign's runs, in order.
fn recordings(runs: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = Vec::new();
    for run in std::fs::read_dir(runs)?.flatten() {
        for f in std::fs::read_dir(run.path())?.flatten() {
            if f.path().extension().is_some_and(|e| e == "mcap") {
                files.push(f.path());
            }
        }
    }
    files.sort();
    Ok(files)
}

/// What the campaign found beyond the trials themselves.
struct Findings<'a> {
    gaps: &'a [(u64, u64)],
    leftovers: &'a [String],
    /// Fallbacks of the runtime monitors outside the control-fault trials (when, what):
    /// there the controller is good, so each one is a false alarm.
    false_alarms: &'a [(u64, String)],
}

/// The runtime monitors' fallbacks in every recording of the campaign outside the windows of
/// the control-fault trials (`(t_fault, t_end)`), in words.
fn false_alarms(runs: &Path, control_windows: &[(u64, u64)]) -> Result<Vec<(u64, String)>> {
    let mut out = Vec::new();
    let files = recordings(runs)?;
    for f in &files {
        let Ok(rec) = recorder::Recording::read_partial(f) else {
            continue;
        };
        let Ok(events) = rec.all::<recorder::EventRecord>() else {
            continue;
        };
        out.extend(
            events
                .into_iter()
                .filter(|e| e.kind == flexdamp_msg::EventKind::Fallback.name())
                .filter(|e| {
                    !control_windows
                        .iter()
                        .any(|&(a, b)| (a..=b).contains(&e.t_ns))
                })
                .map(|e| (e.t_ns, e.text)),
        );
    }
    Ok(out)
}

/// Every trial's window, `None` for a trial whose class is not a control fault.
fn results_windows(results: &[Trial]) -> Vec<Option<(u64, u64)>> {
    results
        .iter()
        .map(|t| {
            FaultClass::from_name(&t.fault)
                .is_some_and(FaultClass::is_control_fault)
                .then_some((t.t_fault_ns, t.t_end_ns))
        })
        .collect()
}

/// Per trial window: the first fallback event of the recordings inside it, ms after its
/// start (None outside control faults, or when no fallback was recorded).
fn detections(runs: &Path, windows: &[Option<(u64, u64)>]) -> Result<Vec<Option<f64>>> {
    let mut falls: Vec<u64> = Vec::new();
    for f in &recordings(runs)? {
        let Ok(rec) = recorder::Recording::read_partial(f) else {
            continue;
        };
        if let Ok(events) = rec.all::<recorder::EventRecord>() {
            falls.extend(
                events
                    .into_iter()
                    .filter(|e| e.kind == flexdamp_msg::EventKind::Fallback.name())
                    .map(|e| e.t_ns),
            );
        }
    }
    falls.sort_unstable();
    Ok(windows
        .iter()
        .map(|w| {
            let (a, b) = (*w)?;
            let t = falls.iter().find(|&&t| t >= a && t <= b)?;
            Some((t - a) as f64 / 1e6)
        })
        .collect())
}

/// Per trial: samples missing from the recordings in its window, and how many of them no
/// annotation explains (a gap record, a recorder restart, a new deployment).
fn recording_gaps(runs: &Path, trials: &[Trial], period_ns: u64) -> Result<Vec<(u64, u64)>> {
    let mut seqs: Vec<(u64, u64)> = Vec::new(); // (t_sample, seq)
    let mut annotated: Vec<(u64, u64)> = Vec::new(); // seq ranges explained
    let files = recordings(runs)?;
    let mut file_bounds = Vec::new();
    for f in &files {
        // A recorder killed mid-write leaves a file cut short: what it holds up to the cut
        // counts; the rest is the hole its restart (a supervisor event) explains.
        let Ok(rec) = recorder::Recording::read_partial(f) else {
            continue;
        };
        // sensor-proc's samples only: the campaign's own corrupt samples (on the same bus,
        // recorded too) repeat a sequence number; their times may be anything.
        let (Ok(samples), Ok(gaps)) = (
            rec.all::<flexdamp_msg::SensorSample>(),
            rec.all::<recorder::GapRecord>(),
        ) else {
            continue;
        };
        let mut s: Vec<(u64, u64)> = Vec::new();
        for q in samples.iter().map(|m| m.seq) {
            if s.last().is_none_or(|&(_, lq)| q > lq) {
                // The sample's time on the global grid (a stale conversion repeats its time).
                s.push((q * period_ns, q));
            }
        }
        if let (Some(a), Some(b)) = (s.first(), s.last()) {
            file_bounds.push((a.1, b.1));
        }
        seqs.extend(s);
        for g in gaps {
            if g.topic == recorder::topics::SENSOR {
                annotated.push((g.after_seq, g.next_seq));
            }
        }
    }
    // Between two files (a recorder restart, a new deployment) the hole is explained by the
    // supervisor's events of that restart.
    file_bounds.sort();
    for w in file_bounds.windows(2) {
        annotated.push((w[0].1, w[1].0));
    }
    seqs.sort();
    seqs.dedup_by_key(|s| s.1);
    let mut out = Vec::new();
    for t in trials {
        let inside: Vec<u64> = seqs
            .iter()
            .filter(|(ts, _)| *ts >= t.t_fault_ns && *ts <= t.t_end_ns)
            .map(|s| s.1)
            .collect();
        let (mut missing, mut unexplained) = (0u64, 0u64);
        for w in inside.windows(2) {
            if w[1] > w[0] + 1 {
                let n = w[1] - w[0] - 1;
                missing += n;
                let explained = annotated.iter().any(|&(a, b)| a <= w[0] && b >= w[1]);
                if !explained {
                    unexplained += n;
                }
            }
        }
        out.push((missing, unexplained));
    }
    Ok(out)
}

/// One class's row of the report.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ClassSummary {
    /// The class's name.
    pub fault: String,
    /// Fallbacks of the runtime monitors in this class's trials that were not its fault's.
    pub false_alarms: usize,
    /// Trials of the class.
    pub trials: usize,
    /// Trials that survived.
    pub survived: usize,
    /// Median time to a safe output (ms).
    pub safe_ms_p50: Option<f64>,
    /// Longest time to a safe output (ms).
    pub safe_ms_max: Option<f64>,
    /// Median time to recovery (ms).
    pub recover_ms_p50: Option<f64>,
    /// Longest time to recovery (ms).
    pub recover_ms_max: Option<f64>,
    /// Classes that kill the supervisor: the median time to its successor's adoption of the
    /// loop (ms after the fault).
    #[serde(default)]
    pub adopted_ms_p50: Option<f64>,
    /// Classes that kill the supervisor: the longest time to adoption (ms after the fault).
    #[serde(default)]
    pub adopted_ms_max: Option<f64>,
    /// Safe actions after the faults, all trials of the class.
    #[serde(default)]
    pub safe_actions: u32,
    /// Control faults: the shortest time from the fault to its fallback, as the supervisor
    /// recorded it (ms).
    #[serde(default)]
    pub detect_ms_min: Option<f64>,
    /// Control faults: the longest time from the fault to its recorded fallback (ms).
    #[serde(default)]
    pub detect_ms_max: Option<f64>,
    /// The largest |DAC voltage| over its trials (V).
    pub max_abs_u_v: f64,
    /// The largest |tip deflection| over its trials (m).
    pub max_tip_m: f64,
    /// Samples missing in the recordings of its trials.
    pub recording_samples_missing: u64,
    /// Of those, samples missing in holes the recording does not explain (no gap record, no
    /// change of recording file across them).
    pub recording_gaps_unannotated: u64,
}

/// What `rig faults --json` prints.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CampaignReport {
    /// Trials run.
    pub trials: usize,
    /// The seed of the random instants and arguments.
    pub seed: u64,
    /// Where the loop's I/O was: "sim", or "ethercat" (a simulated segment of its own).
    pub io: String,
    /// Trials that survived.
    pub survived: usize,
    /// The deployment's voltage limit (V), the bound on |u|.
    pub voltage_limit_v: f64,
    /// One row per class.
    pub classes: Vec<ClassSummary>,
    /// Files of the campaign's deployment left behind after its shutdown.
    pub leftover_files: Vec<String>,
    /// Samples missing in the recordings in holes they do not explain (no gap record, no
    /// change of recording file across them).
    pub recording_gaps_unannotated: u64,
    /// Fallbacks that were no control fault's.
    pub false_alarms: usize,
    /// The texts of those fallbacks' events.
    pub false_alarm_events: Vec<String>,
    /// The trials that did not survive.
    pub lost: Vec<Trial>,
    /// Every trial.
    pub details: Vec<Trial>,
}

fn report(results: &[Trial], found: &Findings, limit: f64, o: &CampaignOptions) -> Result<()> {
    let (gaps, leftovers) = (found.gaps, found.leftovers);
    let mut classes = Vec::new();
    for class in FaultClass::ALL.map(FaultClass::name) {
        let rs: Vec<&Trial> = results.iter().filter(|t| t.fault == class).collect();
        if rs.is_empty() {
            continue;
        }
        let safe: Vec<f64> = rs.iter().filter_map(|t| t.safe_ms).collect();
        let rec: Vec<f64> = rs.iter().filter_map(|t| t.recover_ms).collect();
        let adopted: Vec<f64> = rs.iter().filter_map(|t| t.adopted_ms).collect();
        let detect: Vec<f64> = rs.iter().filter_map(|t| t.detect_ms).collect();
        let (missing, unexplained): (u64, u64) = results
            .iter()
            .zip(gaps)
            .filter(|(t, _)| t.fault == class)
            .fold((0, 0), |(a, b), (_, g)| (a + g.0, b + g.1));
        // A false alarm belongs to the trial it fell in: from its strike (up to 0.9 s before
        // the fault) to its end.
        let alarms = found
            .false_alarms
            .iter()
            .filter(|(t, _)| {
                results
                    .iter()
                    .rev()
                    .find(|r| r.t_fault_ns.saturating_sub(1_000_000_000) <= *t)
                    .is_some_and(|r| r.fault == class)
            })
            .count();
        classes.push(ClassSummary {
            fault: class.to_string(),
            false_alarms: alarms,
            trials: rs.len(),
            survived: rs.iter().filter(|t| t.survived).count(),
            safe_ms_p50: supervisor::deploy::percentile(&safe, 0.5),
            safe_ms_max: supervisor::deploy::percentile(&safe, 1.0),
            recover_ms_p50: supervisor::deploy::percentile(&rec, 0.5),
            recover_ms_max: supervisor::deploy::percentile(&rec, 1.0),
            adopted_ms_p50: supervisor::deploy::percentile(&adopted, 0.5),
            adopted_ms_max: supervisor::deploy::percentile(&adopted, 1.0),
            safe_actions: rs.iter().map(|t| t.safe_actions).sum(),
            detect_ms_min: supervisor::deploy::percentile(&detect, 0.0),
            detect_ms_max: supervisor::deploy::percentile(&detect, 1.0),
            max_abs_u_v: rs.iter().map(|t| t.max_abs_u_v).fold(0.0, f64::max),
            max_tip_m: rs.iter().map(|t| t.max_tip_m).fold(0.0, f64::max),
            recording_samples_missing: missing,
            recording_gaps_unannotated: unexplained,
        });
    }
    let lost: Vec<Trial> = results.iter().filter(|t| !t.survived).cloned().collect();
    let unexplained: u64 = gaps.iter().map(|g| g.1).sum();
    let doc = CampaignReport {
        trials: o.trials,
        seed: o.seed,
        io: if o.ethercat { "ethercat" } else { "sim" }.to_string(),
        survived: results.len() - lost.len(),
        voltage_limit_v: limit,
        classes,
        leftover_files: leftovers.to_vec(),
        recording_gaps_unannotated: unexplained,
        false_alarms: found.false_alarms.len(),
        false_alarm_events: found.false_alarms.iter().map(|(_, t)| t.clone()).collect(),
        lost,
        details: results.to_vec(),
    };
    if o.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        let w = doc
            .classes
            .iter()
            .map(|c| c.fault.len())
            .max()
            .unwrap_or(5)
            .max(5);
        println!("loop I/O: {}", doc.io);
        println!(
            "{:<w$} {:>6} {:>8} {:>9} {:>9} {:>10} {:>10} {:>8} {:>8} {:>7} {:>7} {:>6}",
            "fault",
            "trials",
            "survived",
            "safe p50",
            "safe max",
            "recov p50",
            "recov max",
            "adopted",
            "detect",
            "|u|max",
            "tip max",
            "false"
        );
        println!(
            "{:<w$} {:>6} {:>8} {:>9} {:>9} {:>10} {:>10} {:>8} {:>8} {:>7} {:>7} {:>6}",
            "",
            "",
            "",
            "(ms)",
            "(ms)",
            "(ms)",
            "(ms)",
            "max (ms)",
            "max (ms)",
            "(V)",
            "(m)",
            "alarms"
        );
        let f = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.0}"));
        for c in &doc.classes {
            println!(
                "{:<w$} {:>6} {:>8} {:>9} {:>9} {:>10} {:>10} {:>8} {:>8} {:>7.2} {:>7.3} {:>6}",
                c.fault,
                c.trials,
                c.survived,
                f(c.safe_ms_p50),
                f(c.safe_ms_max),
                f(c.recover_ms_p50),
                f(c.recover_ms_max),
                f(c.adopted_ms_max),
                f(c.detect_ms_max),
                c.max_abs_u_v,
                c.max_tip_m,
                c.false_alarms,
            );
        }
        println!(
            "{} of {} trials survived; voltage limit {limit:.2} V; unannotated recording gaps: {unexplained}; files left behind: {}; false alarms of the runtime monitors: {}",
            doc.survived,
            results.len(),
            leftovers.len(),
            found.false_alarms.len()
        );
        for (_, a) in found.false_alarms {
            println!("  false alarm: {a}");
        }
        for f in leftovers {
            println!("  left behind: {f}");
        }
        for t in &doc.lost {
            println!(
                "  lost: trial {} ({}: {}): {}",
                t.index, t.fault, t.detail, t.why
            );
        }
    }
    if !doc.lost.is_empty() {
        bail!("{} trials lost safety or did not recover", doc.lost.len());
    }
    if !leftovers.is_empty() {
        bail!(
            "{} files of the deployment were left behind",
            leftovers.len()
        );
    }
    if unexplained > 0 {
        bail!("{unexplained} samples missing from the recordings without an annotation");
    }
    if !found.false_alarms.is_empty() {
        bail!(
            "{} false alarms of the runtime monitors during process faults",
            found.false_alarms.len()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(lost: u64, wkc: u64, op: u64, state: BusState) -> BusReport {
        BusReport {
            state,
            age_s: 0.05,
            devices: 4,
            al_states: vec![8; 4],
            exchanges: 1000 + lost,
            wkc_errors: wkc,
            lost,
            missed_grid: 0,
            op_requests: op,
            reinits: 0,
            expected_wkc: 6,
            last_wkc: 6,
            last_rtt_us: 40.0,
            max_rtt_us: 90.0,
        }
    }

    #[test]
    fn a_bus_fault_counts_only_when_rig_status_shows_it_and_the_bus_is_back_in_op() {
        let before = report(0, 0, 0, BusState::Op);
        let lost = report(12, 0, 0, BusState::Op);
        assert!(bus_fault_seen(FaultClass::BusFramesLost, Some(&before), Some(&lost)).is_ok());
        assert!(bus_fault_seen(FaultClass::BusLinkDownLong, Some(&before), Some(&lost)).is_ok());
        // Lost frames are no working-counter error, nor an OP request.
        assert!(bus_fault_seen(FaultClass::BusWkcError, Some(&before), Some(&lost)).is_err());
        assert!(bus_fault_seen(FaultClass::BusTerminalInit, Some(&before), Some(&lost)).is_err());
        let wkc = report(0, 5, 0, BusState::Op);
        assert!(bus_fault_seen(FaultClass::BusWkcError, Some(&before), Some(&wkc)).is_ok());
        let op = report(0, 3, 1, BusState::Op);
        assert!(bus_fault_seen(FaultClass::BusTerminalSafeOp, Some(&before), Some(&op)).is_ok());
        let degraded = report(0, 3, 1, BusState::Degraded);
        let e = bus_fault_seen(
            FaultClass::BusTerminalSafeOp,
            Some(&before),
            Some(&degraded),
        )
        .unwrap_err();
        assert!(e.contains("not back in OP"), "{e}");
        assert!(bus_fault_seen(FaultClass::BusFramesLost, None, Some(&lost)).is_err());
        // A restarted bridge's counters say nothing about the fault.
        let restarted = BusReport {
            exchanges: 10,
            ..report(12, 0, 0, BusState::Op)
        };
        let big = BusReport {
            exchanges: 5000,
            ..before
        };
        assert!(bus_fault_seen(FaultClass::BusFramesLost, Some(&big), Some(&restarted)).is_err());
    }

    #[test]
    fn the_bus_classes_run_only_on_a_segment() {
        let sim = classes_for(None, false).unwrap();
        assert!(sim.iter().all(|c| !c.is_bus_fault()));
        let bus = classes_for(None, true).unwrap();
        assert_eq!(bus.len(), FaultClass::ALL.len());
        assert_eq!(classes_for(Some("bus"), true).unwrap().len(), 6);
        let e = classes_for(Some("bus"), false).unwrap_err().to_string();
        assert!(e.contains("--ethercat"), "{e}");
        assert!(classes_for(Some("no such class"), true).is_err());
        for c in FaultClass::ALL {
            assert_eq!(FaultClass::from_name(c.name()), Some(c));
        }
    }
}
