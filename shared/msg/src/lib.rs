//! The messages the processes exchange over iceoryx2, defined once.
//!
//! `#[repr(C)]`, plain data, `ZeroCopySend`. Each type name carries the layout version
//! (`…_v1`): a binary built against another layout gets `IncompatibleTypes` when it opens the
//! service, instead of misreading shared memory. Bump the version with any field change.
//!
//! Owns the wire format only: no logic beyond decoding a field, no IPC port, no allocation in
//! anything a loop calls.

use iceoryx2::prelude::ZeroCopySend;

/// Flags of a [`SensorSample`]: a flagged value is never to be used as data.
pub mod flags {
    /// The joint angle is not finite or out of range.
    pub const ANGLE_INVALID: u32 = 1 << 0;
    /// The wrist torque is not finite or out of range.
    pub const TORQUE_INVALID: u32 = 1 << 1;
    /// The wrist torque is at the sensor's full scale.
    pub const TORQUE_SATURATED: u32 = 1 << 2;
    /// The raw reading did not change for many samples (a frozen DAQ).
    pub const FROZEN: u32 = 1 << 3;
    /// The sample time did not advance (clock went backwards or repeated).
    pub const TIME_INVALID: u32 = 1 << 4;
}

/// One sample of the loop, published by sensor-proc at the loop rate.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("rig_SensorSample_v2")]
pub struct SensorSample {
    /// Loop sequence number, +1 per period (missed periods skip numbers).
    pub seq: u64,
    /// CLOCK_MONOTONIC instant the inputs were converted at: the loop's deadline (ns).
    pub t_sample_ns: u64,
    /// When sensor-proc actually woke for this deadline (ns): minus `t_sample_ns`, the loop's
    /// wake-up jitter.
    pub t_woke_ns: u64,
    /// Joint angle (rad) from the encoder.
    pub angle_rad: f64,
    /// Wrist torque about the joint axis (N·m), untared.
    pub torque_nm: f64,
    pub encoder_counts: i64,
    pub torque_counts: i32,
    /// [`flags`] bits.
    pub flags: u32,
}

/// Source of a DAC value.
pub mod source {
    /// The active controller's command.
    pub const CONTROLLER: u32 = 0;
    /// actuator-proc's own safe action: hold the joint by a local PD.
    pub const SAFE_HOLD: u32 = 1;
    /// actuator-proc's last resort: 0 V.
    pub const ZERO: u32 = 2;
}

/// A controller's command for one sample, published by estimator-proc.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("rig_ControlCommand_v1")]
pub struct ControlCommand {
    /// Which estimator-proc instance computed it; actuator-proc applies only the active one's.
    pub instance_id: u64,
    /// The sample it answers.
    pub seq: u64,
    pub t_sample_ns: u64,
    pub t_received_ns: u64,
    pub t_published_ns: u64,
    /// Requested voltage before friction compensation and saturation (V).
    pub u_request_v: f64,
    /// Estimated joint speed (rad/s), for the friction compensation.
    pub estimated_speed_rad_s: f64,
    /// The joint setpoint the controller regulates to (rad), for actuator-proc's safe hold.
    pub setpoint_rad: f64,
    /// Norm of the estimator's innovation, for readiness checks.
    pub innovation: f64,
    /// 0 = PD, 1 = damping.
    pub mode: u32,
    pub _reserved: u32,
}

/// What actuator-proc did with a sample, published once per DAC write.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("rig_ActuatorStatus_v2")]
pub struct ActuatorStatus {
    pub seq: u64,
    /// Instance whose command was applied (0 if none).
    pub instance_id: u64,
    pub t_sample_ns: u64,
    pub t_received_ns: u64,
    pub t_dac_written_ns: u64,
    /// The voltage the DAC outputs now (V).
    pub applied_v: f64,
    /// The friction compensation inside `applied_v` (V); the estimator is fed the difference.
    pub compensation_v: f64,
    /// [`source`] of the value.
    pub source: u32,
    pub saturated: u32,
}

/// A write of the DAC register, actuator-proc → the rig (the simulated rig's hardware bus).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_DacWrite_v1")]
pub struct DacWrite {
    pub seq: u64,
    pub t_written_ns: u64,
    pub code: i32,
    pub source: u32,
}

/// The simulated rig's hardware registers, rig-sim → sensor-proc (what a DAQ card latches).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_RawHardware_v1")]
pub struct RawHardware {
    pub t_ns: u64,
    pub encoder_counts: i64,
    pub torque_counts: i32,
    pub dac_code: i32,
}

/// A conversion request, sensor-proc → the DAQ: latch the inputs at `t_ns` (the loop's
/// deadline). A hardware-timed DAQ converts at the timer's instant, whenever the process gets
/// to read; the simulated rig answers with its inputs at that instant.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_LatchRequest_v1")]
pub struct LatchRequest {
    pub t_ns: u64,
}

/// The simulated rig's truth, for evaluation and recording only: never fed back.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("rig_SimTruth_v1")]
pub struct SimTruth {
    pub t_ns: u64,
    pub sim_time_s: f64,
    pub angle_rad: f64,
    pub tip_deflection_m: f64,
    pub dac_v: f64,
    /// DAC writes received so far.
    pub dac_writes: u64,
    /// Times the amplifier's hardware watchdog dropped the output to 0 V.
    pub watchdog_trips: u64,
    /// Whether the amplifier's watchdog holds the output at 0 V now.
    pub watchdog_active: u32,
    pub _reserved: u32,
}

/// Commands to the simulated rig.
pub mod sim_command {
    /// Strike the tip: value = impulse (N·s).
    pub const STRIKE: u32 = 1;
    /// Set the added mass: value = kg (rebuilds the plant, keeping its state where it can).
    pub const ADDED_MASS: u32 = 2;
}

/// A command to rig-sim.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_SimCommand_v1")]
pub struct SimCommand {
    pub kind: u32,
    pub _reserved: u32,
    pub value: f64,
}

/// The rig's operating mode, as the supervisor publishes it ([`SupervisorState`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum RigMode {
    /// DAC at 0 V; no command is applied.
    Off = 0,
    /// PD joint control on the move's reference, or holding its end.
    Pd = 1,
    /// The damping controller of the active instance.
    Damping = 2,
    /// actuator-proc's local hold; no command is applied.
    SafeHold = 3,
}

impl RigMode {
    /// The mode of a wire value; an unknown value is the safe hold (a newer supervisor's mode
    /// that this binary does not know must not move the joint). Real-time: yes.
    pub fn from_wire(v: u32) -> RigMode {
        match v {
            0 => RigMode::Off,
            1 => RigMode::Pd,
            2 => RigMode::Damping,
            _ => RigMode::SafeHold,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            RigMode::Off => "off",
            RigMode::Pd => "pd",
            RigMode::Damping => "damping",
            RigMode::SafeHold => "safe_hold",
        }
    }

    /// Whether a controller's command is applied in this mode.
    pub fn applies_commands(self) -> bool {
        matches!(self, RigMode::Pd | RigMode::Damping)
    }
}

/// The one truth about what the rig does, published by the supervisor (history 1, so a
/// process that starts late gets it at once). Transitions are scheduled at a sample boundary:
/// `next_mode` holds for samples taken at or after `mode_switch_ns`, `next_instance` for
/// samples from `instance_switch_seq` on, so every process switches on the same sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("rig_SupervisorState_v1")]
pub struct SupervisorState {
    /// +1 per change.
    pub revision: u64,
    pub supervisor_pid: u64,
    pub t_published_ns: u64,
    /// [`RigMode`] as u32.
    pub mode: u32,
    pub next_mode: u32,
    /// Sample time (CLOCK_MONOTONIC ns) from which `next_mode` holds; 0 = no switch planned.
    pub mode_switch_ns: u64,
    /// The estimator-proc instance whose commands are applied.
    pub active_instance: u64,
    pub next_instance: u64,
    /// First sample sequence number answered by `next_instance`; 0 = no switch planned.
    pub instance_switch_seq: u64,
    /// +1 per move; a controller starts the move when it sees a new id.
    pub move_id: u64,
    pub move_from_rad: f64,
    pub move_to_rad: f64,
    /// Sample time the move starts at (ns).
    pub move_t0_ns: u64,
    pub move_duration_s: f64,
    /// The wrist torque sensor's tare (N·m), measured at rest by the first estimator and
    /// handed to its successors (a restarted estimator finds the beam moving and cannot tare).
    pub torque_tare_nm: f64,
    pub tare_valid: u32,
    pub _reserved: u32,
}

impl SupervisorState {
    /// The mode for a sample taken at `t_sample_ns`. Real-time: yes.
    pub fn mode_at(&self, t_sample_ns: u64) -> RigMode {
        if self.mode_switch_ns != 0 && t_sample_ns >= self.mode_switch_ns {
            RigMode::from_wire(self.next_mode)
        } else {
            RigMode::from_wire(self.mode)
        }
    }

    /// The instance whose command answers sample `seq`. Real-time: yes.
    pub fn instance_at(&self, seq: u64) -> u64 {
        if self.instance_switch_seq != 0 && seq >= self.instance_switch_seq {
            self.next_instance
        } else {
            self.active_instance
        }
    }
}

/// Which process a [`Heartbeat`] comes from.
pub mod process_kind {
    pub const RIG_SIM: u32 = 0;
    pub const SENSOR: u32 = 1;
    pub const ESTIMATOR: u32 = 2;
    pub const ACTUATOR: u32 = 3;
    pub const RECORDER: u32 = 4;
    pub fn name(kind: u32) -> &'static str {
        match kind {
            RIG_SIM => "rig-sim",
            SENSOR => "sensor-proc",
            ESTIMATOR => "estimator-proc",
            ACTUATOR => "actuator-proc",
            RECORDER => "recorder",
            _ => "unknown",
        }
    }
}

/// Proof of progress, sent from inside each process's loop about ten times a second: a
/// process whose heartbeat stops (hung, SIGSTOPped) is failed after the supervisor's deadline.
/// The counters' meaning per process is in their doc.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("rig_Heartbeat_v2")]
pub struct Heartbeat {
    /// [`process_kind`].
    pub process: u32,
    /// The estimator's effective [`RigMode`] (others: 0).
    pub mode: u32,
    pub pid: u64,
    /// estimator-proc's instance id (others: 0).
    pub instance_id: u64,
    /// +1 per heartbeat.
    pub beat: u64,
    pub t_ns: u64,
    /// Loop iterations: samples published (sensor), commands published (estimator), DAC writes
    /// (actuator, rig-sim), records written (recorder).
    pub loops: u64,
    /// Missed periods (sensor), samples answered by the safe action (actuator), records lost
    /// (recorder).
    pub missed: u64,
    /// Commands refused (actuator), amplifier watchdog trips (rig-sim).
    pub refused: u64,
    /// Newest sample sequence number handled.
    pub last_seq: u64,
    /// Sensor → DAC latency percentiles (actuator), ns.
    pub latency_p50_ns: u64,
    pub latency_p99_ns: u64,
    pub latency_max_ns: u64,
    /// The estimator's wrist-torque tare (N·m) and whether it is complete.
    pub torque_tare_nm: f64,
    pub tare_valid: u32,
    pub _reserved: u32,
    /// Norm of the estimator's innovation.
    pub innovation: f64,
    /// The revision of the newest supervisor state the process has seen (0 = none yet).
    pub state_revision: u64,
}

/// Kinds of [`SupervisorEvent`].
pub mod event_kind {
    pub const STARTED: u32 = 1;
    pub const EXITED: u32 = 2;
    pub const HUNG: u32 = 3;
    pub const RESTARTED: u32 = 4;
    pub const MODE: u32 = 5;
    pub const MOVE: u32 = 6;
    pub const OPERATOR: u32 = 7;
    pub const GIVE_UP: u32 = 8;
    pub const SHUTDOWN: u32 = 9;
    pub const SWAP: u32 = 10;
    pub fn name(kind: u32) -> &'static str {
        match kind {
            STARTED => "started",
            EXITED => "exited",
            HUNG => "hung",
            RESTARTED => "restarted",
            MODE => "mode",
            MOVE => "move",
            OPERATOR => "operator",
            GIVE_UP => "give_up",
            SHUTDOWN => "shutdown",
            SWAP => "swap",
            _ => "unknown",
        }
    }
}

/// Length of the text of a [`SupervisorEvent`].
pub const EVENT_TEXT_LEN: usize = 160;

/// Something the supervisor did or saw, for the recording (and anyone watching).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_SupervisorEvent_v1")]
pub struct SupervisorEvent {
    pub t_ns: u64,
    /// [`event_kind`].
    pub kind: u32,
    pub text_len: u32,
    /// UTF-8, `text_len` bytes.
    pub text: [u8; EVENT_TEXT_LEN],
}

impl SupervisorEvent {
    /// The event with `text` cut (at a character boundary) to fit. Not real-time.
    pub fn new(t_ns: u64, kind: u32, text: &str) -> Self {
        let (text, text_len) = fixed_text::<EVENT_TEXT_LEN>(text);
        SupervisorEvent {
            t_ns,
            kind,
            text_len,
            text,
        }
    }

    pub fn text(&self) -> &str {
        text_of(&self.text, self.text_len)
    }
}

/// Operator requests to the supervisor (`rig status`, `rig mode`, …).
pub mod request_kind {
    pub const STATUS: u32 = 1;
    /// value = [`super::RigMode`].
    pub const MODE: u32 = 2;
    /// value = target (rad), value2 = duration (s).
    pub const MOVE: u32 = 3;
    /// value = impulse (N·s).
    pub const IMPULSE: u32 = 4;
    /// text = process name.
    pub const KILL: u32 = 5;
    pub const DOWN: u32 = 6;
    /// text = `preset:NAME` or `design:/absolute/path`.
    pub const SWAP: u32 = 7;
}

pub const REQUEST_TEXT_LEN: usize = 256;

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_OperatorRequest_v1")]
pub struct OperatorRequest {
    /// [`request_kind`].
    pub kind: u32,
    pub text_len: u32,
    pub value: f64,
    pub value2: f64,
    pub text: [u8; REQUEST_TEXT_LEN],
}

impl OperatorRequest {
    pub fn new(kind: u32, value: f64, value2: f64, text: &str) -> Self {
        let (text, text_len) = fixed_text::<REQUEST_TEXT_LEN>(text);
        OperatorRequest {
            kind,
            text_len,
            value,
            value2,
            text,
        }
    }

    pub fn text(&self) -> &str {
        text_of(&self.text, self.text_len)
    }
}

pub const RESPONSE_TEXT_LEN: usize = 16 * 1024;

/// The supervisor's answer: `ok`, and a JSON document (status) or a message.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_OperatorResponse_v1")]
pub struct OperatorResponse {
    pub ok: u32,
    pub text_len: u32,
    pub text: [u8; RESPONSE_TEXT_LEN],
}

impl OperatorResponse {
    pub fn new(ok: bool, text: &str) -> Self {
        let (text, text_len) = fixed_text::<RESPONSE_TEXT_LEN>(text);
        OperatorResponse {
            ok: u32::from(ok),
            text_len,
            text,
        }
    }

    pub fn text(&self) -> &str {
        text_of(&self.text, self.text_len)
    }
}

fn fixed_text<const N: usize>(s: &str) -> ([u8; N], u32) {
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    let mut buf = [0u8; N];
    buf[..end].copy_from_slice(&s.as_bytes()[..end]);
    (buf, end as u32)
}

fn text_of(buf: &[u8], len: u32) -> &str {
    let n = (len as usize).min(buf.len());
    core::str::from_utf8(&buf[..n]).unwrap_or("<invalid utf-8>")
}
