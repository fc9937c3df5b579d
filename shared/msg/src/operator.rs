//! The operator's boundary: what `rig status|mode|move|impulse|kill|swap|down` asks the
//! supervisor, what it answers, and the status report. Serde types on both sides: the client
//! serializes a [`Request`], the supervisor deserializes it and answers a [`Reply`]; `rig
//! status --json` prints the [`StatusReport`] the campaign, the benchmarks and the tests read
//! back into the same struct. Nothing here is parsed out of text.
//!
//! On the wire (request-response over iceoryx2) each is JSON in the fixed-size payload of
//! [`crate::OperatorRequest`] / [`crate::OperatorResponse`]: readable in a recording or a
//! debugger, and an unknown field or variant is refused by name rather than misread.

use crate::RigMode;
use serde::{Deserialize, Serialize};

/// Which damping controller a swap installs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ControllerRef {
    /// One of the embedded presets (`lqr-paper`, `h2-tuned`, …), designed by the supervisor.
    Preset(String),
    /// A design file written by `rig design --out` (an absolute path: the supervisor's working
    /// folder is not the client's).
    Design(String),
}

impl std::fmt::Display for ControllerRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ControllerRef::Preset(n) => write!(f, "preset {n}"),
            ControllerRef::Design(p) => write!(f, "design file {p}"),
        }
    }
}

/// A process of the deployment, as the operator names it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessTarget {
    /// `rig-sim`, `sensor-proc`, `estimator-proc`, `actuator-proc` or `recorder`.
    pub name: String,
    /// estimator-proc only: which instance; `None` = the active one.
    pub instance: Option<u64>,
}

impl ProcessTarget {
    /// `estimator-proc#N` names instance N; any other text names a process.
    pub fn parse(text: &str) -> Result<Self, String> {
        match text.split_once('#') {
            Some((name, n)) => n
                .parse::<u64>()
                .map(|i| ProcessTarget {
                    name: name.to_string(),
                    instance: Some(i),
                })
                .map_err(|_| format!("{text:?}: expected NAME or NAME#INSTANCE (a number)")),
            None => Ok(ProcessTarget {
                name: text.to_string(),
                instance: None,
            }),
        }
    }
}

impl std::fmt::Display for ProcessTarget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.instance {
            Some(i) => write!(f, "{}#{i}", self.name),
            None => write!(f, "{}", self.name),
        }
    }
}

/// What the operator asks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    /// The supervisor's view of the deployment ([`StatusReport`]).
    Status,
    /// Set the rig's mode (off, pd, damping, hold).
    Mode {
        /// The mode asked for.
        mode: RigMode,
    },
    /// A PD move of the joint to `to_rad` in `duration_s`, then damping; shaped (`shaper`
    /// other than none) for the first mode the online identification holds.
    Move {
        /// The joint's target angle (rad).
        to_rad: f64,
        /// How long the move takes before shaping (s).
        duration_s: f64,
        /// The input shaper (none by default).
        #[serde(default)]
        shaper: crate::ShaperKind,
    },
    /// Strike the simulated beam's tip (N·s).
    Impulse {
        /// The strike's impulse (N·s; the sign gives its direction).
        impulse_n_s: f64,
    },
    /// Change the simulated rig's added mass at run time (g), as an operator puts a new
    /// payload on.
    Payload {
        /// The added mass (g).
        added_mass_g: f64,
    },
    /// SIGKILL a process (fault injection).
    Kill {
        /// The process (and estimator instance) to kill.
        target: ProcessTarget,
    },
    /// Swap the damping controller live: start it in shadow, switch when ready.
    Swap {
        /// The controller to install.
        controller: ControllerRef,
    },
    /// Fault injection into the loop, for tests and campaigns: refused unless the
    /// deployment sets `fault_injection = true`.
    InjectFault {
        /// The fault to inject.
        fault: InjectedFault,
    },
    /// Shut the deployment down in order (actuator to 0 V first).
    Down,
}

/// A fault of the control loop that a deployment with `fault_injection = true` injects.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum InjectedFault {
    /// The wrist-torque channel changes sign (a miswired or reconfigured amplifier).
    TorqueSignFlip,
    /// The wrist-torque reading stays at its value of the moment.
    TorqueStuck,
    /// A bias step of `nm` N·m on the wrist-torque reading.
    TorqueBias {
        /// The bias (N·m).
        nm: f64,
    },
    /// The active estimator instance's estimate overwritten with NaN.
    EstimatorState,
    /// The sensor faults cleared (the channel repaired).
    ClearSensor,
}

impl InjectedFault {
    /// `sign-flip`, `stuck`, `bias:NM`, `estimator`, `clear`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "sign-flip" => Ok(InjectedFault::TorqueSignFlip),
            "stuck" => Ok(InjectedFault::TorqueStuck),
            "estimator" => Ok(InjectedFault::EstimatorState),
            "clear" => Ok(InjectedFault::ClearSensor),
            other => match other.strip_prefix("bias:").map(str::parse::<f64>) {
                Some(Ok(nm)) if nm.is_finite() => Ok(InjectedFault::TorqueBias { nm }),
                _ => Err(format!(
                    "fault {other:?}: expected sign-flip, stuck, bias:NM (N·m, finite), estimator or clear"
                )),
            },
        }
    }
}

/// What the supervisor answers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Reply {
    /// The status report asked for.
    Status(Box<StatusReport>),
    /// Done (or started), with what was done.
    Done {
        /// What was done, for the terminal.
        message: String,
    },
    /// A swap started: its id (its outcome appears in [`StatusReport::swaps`]) and the new
    /// instance running in shadow.
    SwapStarted {
        /// The swap's id.
        id: u64,
        /// The new instance's id.
        instance: u64,
        /// What was started, for the terminal.
        message: String,
    },
    /// Not done, and why; nothing changed.
    Refused(Refusal),
}

/// Why the supervisor refused a request. Typed on the wire, so a client (a script, the fault
/// campaign, a test) tells one refusal from another by its variant, never by its text; the
/// text ([`std::fmt::Display`]) is for the terminal and names the value and what was
/// expected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Refusal {
    /// The request could not be decoded.
    Unreadable {
        /// What the decoder found wrong.
        reason: String,
    },
    /// A strike beyond what the simulated tip takes (N·s).
    ImpulseOutOfRange {
        /// The impulse asked for (N·s).
        impulse_n_s: f64,
        /// The largest impulse accepted in magnitude (N·s).
        max_n_s: f64,
    },
    /// A payload beyond the simulated beam's range (g).
    PayloadOutOfRange {
        /// The added mass asked for (g).
        added_mass_g: f64,
        /// The largest accepted (g).
        max_g: f64,
    },
    /// A torque bias beyond the sensor's configured full scale (N·m).
    BiasOutOfRange {
        /// The bias asked for (N·m).
        bias_nm: f64,
        /// The sensor's full scale (N·m).
        range_nm: f64,
    },
    /// A move target beyond ±180° (degrees, as the operator typed it).
    MoveTargetOutOfRange {
        /// The target asked for (°).
        target_deg: f64,
    },
    /// A move time outside the allowed span (s).
    MoveTimeOutOfRange {
        /// The time asked for (s).
        duration_s: f64,
        /// The shortest move allowed (s).
        min_s: f64,
        /// The longest move allowed (s).
        max_s: f64,
    },
    /// A shaped move needs the identification's estimate, and there is none yet (or it is not
    /// confident).
    NoPayloadEstimate {
        /// What the identification holds instead.
        detail: String,
    },
    /// No ready estimator instance to follow a move.
    NoReadyEstimator,
    /// DAMPING asked of a deployment whose controller is PD.
    NoDampingController,
    /// The active instance is not running and ready (or a takeover is pending).
    ActiveNotReady {
        /// The active instance.
        instance: u64,
    },
    /// `rig kill` names no running process.
    NoSuchProcess {
        /// The name given.
        target: String,
        /// The names that would have been accepted.
        expected: Vec<String>,
    },
    /// Another swap is in progress.
    SwapInProgress {
        /// The swap in progress.
        id: u64,
        /// Its new instance.
        to_instance: u64,
    },
    /// A swap to PD: it installs no damping controller.
    SwapToPd,
    /// The controller of a swap cannot be used: unknown preset, unreadable design file, or
    /// a design this loop cannot run.
    BadController {
        /// The controller asked for.
        controller: String,
        /// Why it cannot be used.
        reason: String,
    },
    /// The design's closed loop around the rig's model is unstable.
    DesignUnstable {
        /// The design's name.
        name: String,
        /// The closed loop's spectral radius (≥ 1).
        spectral_radius: f64,
    },
    /// The design cannot be checked against the rig's model.
    DesignUncheckable {
        /// The design's name.
        name: String,
        /// Why the check could not be made.
        reason: String,
    },
    /// The shadow instance could not be started.
    SpawnFailed {
        /// The operating system's error.
        reason: String,
    },
    /// Fault injection is off in this deployment.
    FaultInjectionOff,
    /// The estimator fault needs a running active instance.
    NoActiveInstance {
        /// The active instance's id, not running.
        instance: u64,
    },
    /// A signal could not be delivered.
    SignalFailed {
        /// The instance signalled.
        instance: u64,
        /// Its pid.
        pid: u32,
    },
    /// A command for the simulated rig could not be sent.
    SimUnreachable {
        /// The IPC error.
        reason: String,
    },
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::Unreadable { reason } => write!(f, "the request cannot be read: {reason}"),
            Refusal::ImpulseOutOfRange {
                impulse_n_s,
                max_n_s,
            } => write!(
                f,
                "impulse {impulse_n_s} N·s: expected within ±{max_n_s} N·s"
            ),
            Refusal::PayloadOutOfRange {
                added_mass_g,
                max_g,
            } => write!(f, "added mass {added_mass_g} g: expected 0 to {max_g} g"),
            Refusal::BiasOutOfRange { bias_nm, range_nm } => write!(
                f,
                "bias {bias_nm} N·m: expected a finite value within the sensor's ±{range_nm} N·m \
                 (torque_sensor.range_nm)"
            ),
            Refusal::MoveTargetOutOfRange { target_deg } => {
                write!(f, "move target {target_deg:.1}°: expected within ±180°")
            }
            Refusal::MoveTimeOutOfRange {
                duration_s,
                min_s,
                max_s,
            } => write!(f, "move time {duration_s} s: expected {min_s} to {max_s} s"),
            Refusal::NoPayloadEstimate { detail } => write!(f, "{detail}"),
            Refusal::NoReadyEstimator => write!(f, "no ready estimator to follow the move"),
            Refusal::NoDampingController => write!(
                f,
                "no damping controller in this deployment (controller = \"pd\")"
            ),
            Refusal::ActiveNotReady { instance } => {
                write!(f, "the active instance {instance} is not running and ready")
            }
            Refusal::NoSuchProcess { target, expected } => write!(
                f,
                "no running process {target:?}: expected one of {}",
                expected.join(", ")
            ),
            Refusal::SwapInProgress { id, to_instance } => {
                write!(f, "swap {id} is in progress (to instance {to_instance})")
            }
            Refusal::SwapToPd => write!(f, "a swap installs a damping controller; pd has none"),
            Refusal::BadController { controller, reason } => {
                write!(f, "controller {controller}: {reason}")
            }
            Refusal::DesignUnstable {
                name,
                spectral_radius,
            } => write!(
                f,
                "design {name:?} does not stabilize this rig's model: its closed loop around it \
                 has spectral radius {spectral_radius:.5} (≥ 1); was it made for another beam or \
                 payload? The running controller stays (swap_model_check = false skips this \
                 check)"
            ),
            Refusal::DesignUncheckable { name, reason } => write!(
                f,
                "design {name:?} cannot be checked against this rig's model: {reason}"
            ),
            Refusal::SpawnFailed { reason } => write!(f, "starting the new instance: {reason}"),
            Refusal::FaultInjectionOff => write!(
                f,
                "fault injection is off in this deployment (set fault_injection = true in its file)"
            ),
            Refusal::NoActiveInstance { instance } => {
                write!(f, "no running active instance ({instance}) to corrupt")
            }
            Refusal::SignalFailed { instance, pid } => {
                write!(f, "could not signal instance {instance} (pid {pid})")
            }
            Refusal::SimUnreachable { reason } => {
                write!(f, "the simulated rig cannot be reached: {reason}")
            }
        }
    }
}

impl std::error::Error for Refusal {}

/// A process's state in the supervisor's table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProcessState {
    /// Started and not failed.
    Running,
    /// Waiting for its restart (backoff).
    Restarting,
    /// Restarts exhausted, or restart policy "never".
    Failed,
    /// Stopped by the supervisor (shutdown, or retired after a swap).
    Stopped,
}

/// One row of the process table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessStatus {
    /// The process's name (its binary's).
    pub name: String,
    /// Its pid (its newest incarnation's).
    pub pid: u32,
    /// Where it is in its lifecycle.
    pub state: ProcessState,
    /// How often it was restarted.
    pub restarts: u32,
    /// estimator-proc's instance (others: 0).
    pub instance_id: u64,
    /// Since its newest heartbeat; `None` before the first.
    pub heartbeat_age_ms: Option<f64>,
    /// Its loop counter from its newest heartbeat (what the count means: [`crate::Heartbeat`]'s
    /// `loops`).
    pub loops: u64,
    /// How its previous incarnation ended ("" if none did).
    pub last_exit: String,
}

/// The estimator instance whose commands are applied, and its controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActiveController {
    /// Its instance id.
    pub instance_id: u64,
    /// Its controller: "pd", a preset's name, or a design file's.
    pub controller: String,
}

/// Sensor → DAC latency percentiles (µs), from actuator-proc's heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatencyUs {
    /// Median (µs).
    pub p50: f64,
    /// 99th percentile (µs).
    pub p99: f64,
    /// Largest (µs).
    pub max: f64,
}

/// The loop's misses so far, from the processes' heartbeats.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeadlineMisses {
    /// Loop periods sensor-proc's clock missed.
    pub sensor_missed_periods: u64,
    /// Samples actuator-proc answered with its own safe action (no command in time).
    pub actuator_safe_actions: u64,
    /// Commands actuator-proc refused (another instance's, late, for another sample, not finite).
    pub refused_commands: u64,
}

/// The phase of a swap in progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwapPhase {
    /// The new instance runs beside the active one, its commands judged, not applied.
    Shadow,
    /// Ready: the switch sample is scheduled.
    Switching,
}

/// A swap in progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwapStatus {
    /// The swap's id.
    pub id: u64,
    /// The instance it replaces.
    pub from_instance: u64,
    /// The new instance, in shadow.
    pub to_instance: u64,
    /// The new instance's controller.
    pub to_controller: String,
    /// Shadow or switching.
    pub phase: SwapPhase,
    /// Consecutive samples that met the readiness criteria.
    pub good_samples: u64,
    /// Why the last sample did not count.
    pub last_reason: String,
    /// Since the request (ms).
    pub elapsed_ms: f64,
}

/// A finished swap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwapRecord {
    /// The swap's id.
    pub id: u64,
    /// The instance it replaced (or meant to).
    pub from_instance: u64,
    /// The new instance.
    pub to_instance: u64,
    /// The replaced instance's controller.
    pub from_controller: String,
    /// The new instance's controller.
    pub to_controller: String,
    /// "switched", or why not.
    pub outcome: String,
    /// Whether the new instance took over.
    pub switched: bool,
    /// From the request to the first sample the new instance answered (ms).
    pub request_to_switch_ms: Option<f64>,
    /// The first sample the new instance answered, if it switched.
    pub switch_seq: Option<u64>,
    /// Who asked for it.
    pub reason: SwapReason,
}

/// Why a swap was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwapReason {
    /// `rig swap`.
    Operator,
    /// The adaptive rig: the online identification settled on another payload, and the
    /// damping design for it was scheduled.
    Payload,
    /// Runtime assurance rolled a design on probation back.
    Fallback,
}

/// A fallback the runtime monitors caused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FallbackRecord {
    /// Since the supervisor started (s).
    pub time_s: f64,
    /// The controller the monitors judged.
    pub from_controller: String,
    /// Its instance.
    pub from_instance: u64,
    /// Where the rig went: the controller it returned to (the instance on probation), "pd"
    /// (the encoder-only baseline) or "restart" (the broken instance restarted fresh).
    pub to: String,
    /// The instance the rig went to (none for PD).
    pub to_instance: Option<u64>,
    /// Which monitor tripped: "vibration_growth", "persistent_vibration", "saturation",
    /// "sensor_stuck", "torque_offset" or "estimate_not_finite".
    pub monitor: String,
    /// The monitor's reason, with its statistic and threshold.
    pub reason: String,
    /// From the onset the monitor saw to its trip (ms).
    pub detect_ms: f64,
}

/// Re-engagement after a window monitor's fallback to PD (`[assurance] reengage`), as
/// `rig status` shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReengageReport {
    /// "once" or "never".
    pub policy: String,
    /// "idle", "waiting" (for quiet under PD), "probation" (re-engaged; a trip is final) or
    /// "final" (PD until the operator asks for damping).
    pub state: String,
    /// The instance concerned, if any.
    pub instance: Option<u64>,
    /// When the state began (s since the supervisor started).
    pub since_s: Option<f64>,
    /// What the machine last decided, in words.
    pub detail: String,
    /// Re-engagements so far.
    pub reengaged_total: u32,
}

/// A process of the deployment's loop that the supervisor did not launch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForeignNode {
    /// Its iceoryx2 node's name: the role it claims.
    pub node: String,
    /// Its pid.
    pub pid: u32,
    /// When the supervisor first saw it (s since it started).
    pub seen_s: f64,
    /// What the supervisor did: "sigterm", then "sigkill" if it stayed.
    pub action: String,
}

/// The instance a swap replaced, running on in shadow until its probation ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProbationStatus {
    /// The instance's id.
    pub instance: u64,
    /// Its controller.
    pub controller: String,
    /// Samples left before it is stopped.
    pub samples_left: u64,
}

/// What of a predecessor's own state a supervisor that adopted its loop could not recover.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum LostState {
    /// The replaced instance's probation after a swap: it was stopped, and the instance that
    /// replaced it runs without a probation behind it.
    Probation {
        /// The instance that was on probation, stopped.
        instance: u64,
    },
    /// A swap that had not switched yet: aborted, the old controller kept, the shadow stopped.
    SwapAborted {
        /// The instance that stays active.
        from_instance: u64,
        /// The shadow instance, stopped.
        to_instance: u64,
    },
    /// A swap whose switch the loop made on its own after the supervisor died: it stands, with
    /// no probation (the replaced instance is stopped).
    SwapCommittedWithoutProbation {
        /// The instance replaced, stopped.
        from_instance: u64,
        /// The instance that now runs.
        to_instance: u64,
    },
    /// The payload identification's estimate: it starts over from the next excitation.
    PayloadEstimate,
}

/// A supervisor that took over a running loop (`rig status`'s `adoption`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdoptionReport {
    /// The supervisor whose loop it took over.
    pub from_supervisor_pid: u32,
    /// When (s since this supervisor started).
    pub at_s: f64,
    /// How long the loop ran without a supervisor (s), from when the active estimator last
    /// heard one; None until its first heartbeat after the takeover.
    pub without_supervisor_s: Option<f64>,
    /// Whether the loop had gone orphaned meanwhile (past `orphan_hold_s`, holding safe on
    /// its own).
    pub orphaned: bool,
    /// The processes taken over as they ran: "name pid".
    pub adopted: Vec<String>,
    /// Recorded processes that were gone, restarted by this supervisor.
    pub restarted: Vec<String>,
    /// What of the predecessor's own state is lost.
    pub lost: Vec<LostState>,
}

/// `rig status`: the supervisor's view of the deployment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatusReport {
    /// The deployment's prefix (`deployment.prefix`).
    pub prefix: String,
    /// The supervisor's pid.
    pub supervisor_pid: u32,
    /// Since the supervisor started (s).
    pub uptime_s: f64,
    /// The mode now.
    pub mode: RigMode,
    /// The mode a scheduled switch (a move's end) goes to.
    pub next_mode: Option<RigMode>,
    /// The instance whose commands are applied.
    pub active_controller: ActiveController,
    /// An estimator instance started to take over, not ready yet.
    pub pending_instance: Option<u64>,
    /// The loop's measured rate, from sensor-proc's heartbeats (Hz).
    pub loop_rate_hz: f64,
    /// The rate the loop is configured for, `model.sample_rate_hz` (Hz).
    pub nominal_rate_hz: f64,
    /// The simulated rig's added mass (g), as last set (deployment, then `rig payload`).
    pub added_mass_g: f64,
    /// What the online identification believes of the payload (None before its first fit).
    pub payload: Option<PayloadStatus>,
    /// The loop's sensor → DAC latency.
    pub latency_us: LatencyUs,
    /// The loop's misses so far.
    pub deadline_misses: DeadlineMisses,
    /// The joint's setpoint: the newest move's end (degrees).
    pub setpoint_deg: f64,
    /// Every process of the deployment, one row per role (and per estimator instance).
    pub processes: Vec<ProcessStatus>,
    /// Mode transitions so far.
    pub transitions_total: usize,
    /// The newest transitions only: the answer has a fixed size.
    pub transitions: Vec<String>,
    /// The swap in progress, if any.
    pub swap: Option<SwapStatus>,
    /// Swaps so far.
    pub swaps_total: usize,
    /// The newest swaps only.
    pub swaps: Vec<SwapRecord>,
    /// The replaced instance on probation, if any.
    pub probation: Option<ProbationStatus>,
    /// Fallbacks so far.
    pub fallbacks_total: usize,
    /// The newest fallbacks only.
    pub fallbacks: Vec<FallbackRecord>,
    /// What follows a fallback: re-engagement.
    pub reengage: ReengageReport,
    /// Processes holding a loop role in this deployment that the supervisor did not launch.
    pub foreign: Vec<ForeignNode>,
    /// The recording's path, when a recorder runs.
    pub recording: Option<String>,
    /// The live view's `ws://HOST:PORT`, when the deployment serves one.
    pub live_view: Option<String>,
    /// Its clients of each protocol, once the recorder reported.
    pub live_clients: Option<LiveViewReport>,
    /// The run's folder (configuration, logs, recording).
    pub run_dir: String,
    /// Where the rig's I/O is: `sim` or `ethercat:IFACE`.
    pub io: String,
    /// The EtherCAT segment's health, on `io = "ethercat:…"` once the bridge reported.
    pub bus: Option<BusReport>,
    /// Whether this supervisor adopted a running loop rather than launching it.
    pub adopted: bool,
    /// What the adoption found and lost, when it adopted.
    pub adoption: Option<AdoptionReport>,
}

/// The live view as `rig status` shows it (from the recorder's `LiveViewStatus`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiveViewReport {
    /// Seconds since the recorder's newest report.
    pub age_s: f64,
    /// The port the live view serves on.
    pub port: u32,
    /// Clients of the official SDK's server (`foxglove.sdk.v1`, `v1.1`) connected now.
    pub sdk_clients: u32,
    /// Clients of the classic protocol (`foxglove.websocket.v1`) connected now.
    pub classic_clients: u32,
    /// Messages handed to the SDK's server so far.
    pub sdk_messages: u64,
    /// Messages handed to the classic clients' queues so far.
    pub classic_messages: u64,
    /// Messages a classic client's full backlog could not take.
    pub classic_dropped: u64,
    /// Connections refused (neither protocol offered).
    pub refused: u64,
}

impl LiveViewReport {
    /// The report of a recorder's status, `age_s` after it was sent.
    pub fn of(l: &crate::LiveViewStatus, age_s: f64) -> Self {
        LiveViewReport {
            age_s,
            port: l.port,
            sdk_clients: l.sdk_clients,
            classic_clients: l.classic_clients,
            sdk_messages: l.sdk_messages,
            classic_messages: l.classic_messages,
            classic_dropped: l.classic_dropped,
            refused: l.refused,
        }
    }
}

/// The EtherCAT segment as `rig status` shows it (from `ethercat-io`'s `BusStatus`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusReport {
    /// The segment's state.
    pub state: crate::BusState,
    /// Seconds since the bridge's newest report.
    pub age_s: f64,
    /// Devices found on the segment.
    pub devices: u32,
    /// Each device's AL state (1 INIT, 2 PRE-OP, 4 SAFE-OP, 8 OP, 0 unknown), in bus order.
    pub al_states: Vec<u8>,
    /// Process-data exchanges sent.
    pub exchanges: u64,
    /// Exchanges with another working counter than expected.
    pub wkc_errors: u64,
    /// Exchanges lost (not back in time, or not sent).
    pub lost: u64,
    /// Grid instants with no registers published.
    pub missed_grid: u64,
    /// Requests to bring a device back to OP.
    pub op_requests: u64,
    /// Times the segment was initialised again.
    pub reinits: u64,
    /// The working counter an exchange must come back with.
    pub expected_wkc: u32,
    /// The newest exchange's working counter.
    pub last_wkc: u32,
    /// Round trip of the newest exchange (µs).
    pub last_rtt_us: f64,
    /// The largest round trip so far (µs).
    pub max_rtt_us: f64,
}

impl BusReport {
    /// The report of a bridge's status, `age_s` after it was sent.
    pub fn of(b: &crate::BusStatus, age_s: f64) -> Self {
        let n = (b.devices as usize).min(b.al_states.len());
        BusReport {
            state: b.bus_state(),
            age_s,
            devices: b.devices,
            al_states: b.al_states[..n].to_vec(),
            exchanges: b.exchanges,
            wkc_errors: b.wkc_errors,
            lost: b.lost,
            missed_grid: b.missed_grid,
            op_requests: b.op_requests,
            reinits: b.reinits,
            expected_wkc: b.expected_wkc,
            last_wkc: b.last_wkc,
            last_rtt_us: b.last_rtt_ns as f64 / 1e3,
            max_rtt_us: b.max_rtt_ns as f64 / 1e3,
        }
    }
}

/// The payload estimate as `rig status` shows it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PayloadStatus {
    /// The beam's first mode with its root driven (Hz).
    pub first_mode_hz: f64,
    /// Its damping ratio.
    pub damping_ratio: f64,
    /// The added mass the model gives for it (g); None outside the model's map.
    pub added_mass_g: Option<f64>,
    /// 0 to 1.
    pub confidence: f64,
    /// When the estimate was made (s since the supervisor started).
    pub updated_s: f64,
}

impl StatusReport {
    /// The running process of that name; for estimator-proc the active instance.
    pub fn running(&self, name: &str) -> Option<&ProcessStatus> {
        self.processes.iter().find(|p| {
            p.name == name
                && p.state == ProcessState::Running
                && (name != "estimator-proc" || p.instance_id == self.active_controller.instance_id)
        })
    }

    /// The estimator-proc instances in the table.
    pub fn estimators(&self) -> impl Iterator<Item = &ProcessStatus> {
        self.processes.iter().filter(|p| p.name == "estimator-proc")
    }

    /// The record of swap `id`, once it finished.
    pub fn swap_record(&self, id: u64) -> Option<&SwapRecord> {
        self.swaps.iter().find(|s| s.id == id)
    }
}

/// Why an operator message could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodeError(pub String);

impl std::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for DecodeError {}

/// Serializes `v` into a fixed-size payload; an answer that does not fit is an error naming
/// both sizes, never a cut document.
pub fn encode<T: Serialize, const N: usize>(v: &T, buf: &mut [u8; N]) -> Result<u32, DecodeError> {
    let text = serde_json::to_vec(v).map_err(|e| DecodeError(e.to_string()))?;
    if text.len() > N {
        return Err(DecodeError(format!(
            "the message ({} bytes) does not fit the {N}-byte payload",
            text.len()
        )));
    }
    buf[..text.len()].copy_from_slice(&text);
    Ok(text.len() as u32)
}

/// The value in a fixed-size payload of `len` bytes.
pub fn decode<T: for<'de> Deserialize<'de>>(buf: &[u8], len: u32) -> Result<T, DecodeError> {
    let n = len as usize;
    if n > buf.len() {
        return Err(DecodeError(format!(
            "payload length {n} beyond its {}-byte buffer",
            buf.len()
        )));
    }
    serde_json::from_slice(&buf[..n]).map_err(|e| DecodeError(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_round_trip_and_unknown_ones_are_refused_by_name() {
        for r in [
            Request::Status,
            Request::Mode {
                mode: RigMode::Damping,
            },
            Request::Move {
                to_rad: 0.2,
                duration_s: 1.0,
                shaper: crate::ShaperKind::Zvd,
            },
            Request::Kill {
                target: ProcessTarget::parse("estimator-proc#7").unwrap(),
            },
            Request::Swap {
                controller: ControllerRef::Preset("h2-tuned".into()),
            },
        ] {
            let mut buf = [0u8; 256];
            let n = encode(&r, &mut buf).unwrap();
            assert_eq!(decode::<Request>(&buf, n).unwrap(), r);
        }
        let bad = br#"{"launch":{"what":"rocket"}}"#;
        let e = decode::<Request>(bad, bad.len() as u32).unwrap_err();
        assert!(e.0.contains("launch"), "{e}");
        assert!(ProcessTarget::parse("estimator-proc#x").is_err());
    }

    #[test]
    fn an_answer_too_large_is_an_error_not_a_cut_document() {
        let mut buf = [0u8; 8];
        let e = encode(
            &Reply::Done {
                message: "a long message".into(),
            },
            &mut buf,
        )
        .unwrap_err();
        assert!(e.0.contains("8-byte"), "{e}");
    }
}
