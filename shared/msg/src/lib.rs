//! The messages the processes exchange over iceoryx2, defined once.
//!
//! `#[repr(C)]`, plain data, `ZeroCopySend`. Each type name carries the layout version
//! (`…_v1`): a binary built against another layout gets `IncompatibleTypes` when it opens the
//! service, instead of misreading shared memory. Bump the version with any field change.
//!
//! Owns the wire format only (and, in [`run`], the run folder's typed records): no logic beyond decoding a field, no IPC port, no allocation in
//! anything a loop calls.

#![warn(missing_docs)]

use iceoryx2::prelude::ZeroCopySend;

pub mod operator;
pub mod run;

/// The validity flags of a [`SensorSample`], a set of bits: a value whose flag is set is
/// never to be used as data ([`SampleFlags::ANGLE_INVALID`] for the angle, and so on). On the
/// wire and in the recording it is the `u32` of its bits; bits this build does not name are
/// kept, so a newer sensor-proc's flag still marks a sample as flagged.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    Hash,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(transparent)]
#[repr(C)]
pub struct SampleFlags(u32);

impl SampleFlags {
    /// No flag: angle and torque are data.
    pub const NONE: SampleFlags = SampleFlags(0);
    /// The joint angle is not finite or out of range.
    pub const ANGLE_INVALID: SampleFlags = SampleFlags(1 << 0);
    /// The wrist torque is not finite or out of range.
    pub const TORQUE_INVALID: SampleFlags = SampleFlags(1 << 1);
    /// The wrist torque is at the sensor's full scale.
    pub const TORQUE_SATURATED: SampleFlags = SampleFlags(1 << 2);
    /// The raw reading did not change for many samples (a frozen DAQ).
    pub const FROZEN: SampleFlags = SampleFlags(1 << 3);
    /// The sample time did not advance (clock went backwards or repeated).
    pub const TIME_INVALID: SampleFlags = SampleFlags(1 << 4);

    /// The flags of a wire value, every bit kept. Real-time: yes.
    pub const fn from_bits(bits: u32) -> Self {
        SampleFlags(bits)
    }

    /// The wire value. Real-time: yes.
    pub const fn bits(self) -> u32 {
        self.0
    }

    /// Whether no flag is set. Real-time: yes.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// Whether every flag of `other` is set. Real-time: yes.
    pub const fn contains(self, other: SampleFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// Whether any flag of `other` is set. Real-time: yes.
    pub const fn intersects(self, other: SampleFlags) -> bool {
        self.0 & other.0 != 0
    }

    /// The flags of both (`|`, usable in a constant). Real-time: yes.
    pub const fn union(self, other: SampleFlags) -> SampleFlags {
        SampleFlags(self.0 | other.0)
    }
}

impl core::ops::BitOr for SampleFlags {
    type Output = SampleFlags;
    fn bitor(self, other: SampleFlags) -> SampleFlags {
        self.union(other)
    }
}

impl core::ops::BitOrAssign for SampleFlags {
    fn bitor_assign(&mut self, other: SampleFlags) {
        *self = self.union(other);
    }
}

/// One sample of the loop, published by sensor-proc at the loop rate.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("rig_SensorSample_v3")]
pub struct SensorSample {
    /// Loop sequence number, +1 per period (missed periods skip numbers).
    pub seq: u64,
    /// CLOCK_MONOTONIC instant the inputs were converted at: the loop's deadline (ns).
    pub t_sample_ns: u64,
    /// When sensor-proc actually woke for this deadline (ns): minus `t_sample_ns`, the loop's
    /// wake-up jitter.
    pub t_woke_ns: u64,
    /// When sensor-proc published it (ns): minus `t_woke_ns`, the acquisition.
    pub t_published_ns: u64,
    /// Joint angle (rad) from the encoder.
    pub angle_rad: f64,
    /// Wrist torque about the joint axis (N·m), untared.
    pub torque_nm: f64,
    /// The encoder's raw count (counts since power-up), as converted.
    pub encoder_counts: i64,
    /// The torque sensor's raw count, as converted.
    pub torque_counts: i32,
    /// What of it is not data ([`SampleFlags`]).
    pub flags: SampleFlags,
}

/// Source of a DAC value: who decided what the DAC outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum Source {
    /// The active controller's command.
    Controller = 0,
    /// actuator-proc's own safe action: hold the joint by a local PD.
    SafeHold = 1,
    /// actuator-proc's last resort: 0 V.
    Zero = 2,
}

impl Source {
    /// Every source, in wire order.
    pub const ALL: [Source; 3] = [Source::Controller, Source::SafeHold, Source::Zero];

    /// Its name, as serde writes it ("controller", "safe_hold", "zero").
    pub const fn name(self) -> &'static str {
        match self {
            Source::Controller => "controller",
            Source::SafeHold => "safe_hold",
            Source::Zero => "zero",
        }
    }
}

impl TryFrom<u32> for Source {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        Self::ALL.into_iter().find(|s| *s as u32 == v).ok_or(v)
    }
}

/// The control law a loop runs: what estimator-proc computed a command with. Not the rig's
/// [`RigMode`]: in every mode that applies commands, the law is PD during a move and damping
/// after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
#[repr(u32)]
pub enum ControlLaw {
    /// PD joint control on the move's reference (or holding its end).
    Pd = 0,
    /// The damping controller.
    Damping = 1,
}

impl ControlLaw {
    /// The law of a wire value; an unknown one is PD (the joint controller alone, which
    /// needs no design). Real-time: yes.
    pub fn from_wire(v: u32) -> ControlLaw {
        ControlLaw::try_from(v).unwrap_or(ControlLaw::Pd)
    }

    /// Its name, as serde writes it ("pd", "damping").
    pub fn name(self) -> &'static str {
        match self {
            ControlLaw::Pd => "pd",
            ControlLaw::Damping => "damping",
        }
    }
}

impl TryFrom<u32> for ControlLaw {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        match v {
            0 => Ok(ControlLaw::Pd),
            1 => Ok(ControlLaw::Damping),
            other => Err(other),
        }
    }
}

/// A controller's command for one sample, published by estimator-proc.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("rig_ControlCommand_v2")]
pub struct ControlCommand {
    /// Which estimator-proc instance computed it; actuator-proc applies only the active one's.
    pub instance_id: u64,
    /// The sample it answers.
    pub seq: u64,
    /// The conversion instant of the sample it answers (ns, CLOCK_MONOTONIC).
    pub t_sample_ns: u64,
    /// When estimator-proc received that sample (ns).
    pub t_received_ns: u64,
    /// When it published this command (ns): minus `t_received_ns`, the controller's computation.
    pub t_published_ns: u64,
    /// Requested voltage before friction compensation and saturation (V).
    pub u_request_v: f64,
    /// Estimated joint speed (rad/s), for the friction compensation.
    pub estimated_speed_rad_s: f64,
    /// The joint setpoint the controller regulates to (rad), for actuator-proc's safe hold.
    pub setpoint_rad: f64,
    /// Norm of the estimator's innovation, for readiness checks.
    pub innovation: f64,
    /// [`ControlLaw`] as u32.
    pub law: u32,
    /// Padding to the struct's alignment; 0.
    pub _reserved: u32,
}

/// What actuator-proc did with a sample, published once per DAC write.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("rig_ActuatorStatus_v2")]
pub struct ActuatorStatus {
    /// The sample it answers (0: a keep-alive write that answers none).
    pub seq: u64,
    /// Instance whose command was applied (0 if none).
    pub instance_id: u64,
    /// The conversion instant of that sample (ns, CLOCK_MONOTONIC).
    pub t_sample_ns: u64,
    /// When actuator-proc received what it answers: the command, or for its own action the
    /// sample (ns).
    pub t_received_ns: u64,
    /// When the DAC register was written (ns): minus `t_sample_ns`, the loop's latency.
    pub t_dac_written_ns: u64,
    /// The voltage the DAC outputs now (V).
    pub applied_v: f64,
    /// The friction compensation inside `applied_v` (V); the estimator is fed the difference.
    pub compensation_v: f64,
    /// Who decided the value: [`Source`]'s code ([`ActuatorStatus::source`]).
    pub source: u32,
    /// 1 if the request was clipped at the voltage limit, else 0.
    pub saturated: u32,
}

impl ActuatorStatus {
    /// Who decided the applied value, or the wire value no [`Source`] has. The field stays a
    /// `u32` on the wire: shared memory written by another build (or corrupted) may hold any
    /// bits, and an enum field holding an unknown one would be undefined behaviour.
    /// Real-time: yes.
    pub fn source(&self) -> Result<Source, u32> {
        Source::try_from(self.source)
    }
}

/// A write of the DAC register, actuator-proc → the rig (the simulated rig's hardware bus).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_DacWrite_v1")]
pub struct DacWrite {
    /// The sample the write answers (0: a keep-alive write).
    pub seq: u64,
    /// When actuator-proc wrote it (ns, CLOCK_MONOTONIC): the instant the amplifier follows it
    /// from.
    pub t_written_ns: u64,
    /// The DAC code (signed; the range of the deployment's DAC).
    pub code: i32,
    /// Who decided the value: [`Source`]'s code ([`DacWrite::source`]).
    pub source: u32,
}

impl DacWrite {
    /// Who decided the written value, or the wire value no [`Source`] has. Real-time: yes.
    pub fn source(&self) -> Result<Source, u32> {
        Source::try_from(self.source)
    }
}

/// The simulated rig's hardware registers, rig-sim → sensor-proc (what a DAQ card latches).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_RawHardware_v1")]
pub struct RawHardware {
    /// The conversion instant the registers belong to (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// The encoder counter (counts since power-up; ethercat-io unwraps the EL5101's 16 bits).
    pub encoder_counts: i64,
    /// The wrist-torque input's code.
    pub torque_counts: i32,
    /// The DAC register as the rig holds it: ethercat-io's EL4132 output code; rig-sim
    /// sends 0 (the loop does not read it).
    pub dac_code: i32,
}

/// A conversion request, sensor-proc → the DAQ: latch the inputs at `t_ns` (the loop's
/// deadline). A hardware-timed DAQ converts at the timer's instant, whenever the process gets
/// to read; the simulated rig answers with its inputs at that instant.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_LatchRequest_v1")]
pub struct LatchRequest {
    /// The instant to convert at (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
}

/// The state of the real rig's EtherCAT segment, as `ethercat-io` sees it ([`BusStatus`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum BusState {
    /// No exchange gets through (no link, no answer, or the segment is being brought up
    /// again): no register is published.
    Down = 0,
    /// Every device in OP and the last exchange had the expected working counter.
    Op = 1,
    /// Frames come back, but a device is out of OP or the working counter was wrong: the
    /// inputs of such an exchange are not published.
    Degraded = 2,
}

impl BusState {
    /// The state of a wire value; an unknown one is Down. Real-time: yes.
    pub fn from_wire(v: u32) -> BusState {
        BusState::try_from(v).unwrap_or(BusState::Down)
    }
}

impl TryFrom<u32> for BusState {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        match v {
            0 => Ok(BusState::Down),
            1 => Ok(BusState::Op),
            2 => Ok(BusState::Degraded),
            other => Err(other),
        }
    }
}

/// Why `ethercat-io` exchanged process data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum ExchangeKind {
    /// At a grid instant tₙ: its inputs are the registers of tₙ.
    Grid = 0,
    /// At once on a DAC write: the command on the wire as soon as it is known.
    Write = 1,
    /// For a latch request off the grid.
    Latch = 2,
}

impl TryFrom<u32> for ExchangeKind {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        match v {
            0 => Ok(ExchangeKind::Grid),
            1 => Ok(ExchangeKind::Write),
            2 => Ok(ExchangeKind::Latch),
            other => Err(other),
        }
    }
}

/// One process-data exchange of `ethercat-io`, for the latency benchmark: the bus's own hop.
/// Times are ns on `CLOCK_MONOTONIC`; `t_back_ns` is 0 for a frame that did not come back.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_BusExchange_v1")]
pub struct BusExchange {
    /// The grid instant (Grid), the DAC write's `t_written_ns` (Write), or the requested
    /// instant (Latch).
    pub t_ns: u64,
    /// The DAC write's sample (Write); 0 otherwise.
    pub seq: u64,
    /// When the frame was sent (ns).
    pub t_sent_ns: u64,
    /// When it came back (ns); 0 if it was lost.
    pub t_back_ns: u64,
    /// [`ExchangeKind`] as u32.
    pub kind: u32,
    /// The working counter it came back with.
    pub wkc: u32,
}

/// The most devices a [`BusStatus`] reports the AL state of.
pub const BUS_MAX_DEVICES: usize = 16;

/// The EtherCAT segment's health, `ethercat-io` → recorder, tests and operators, at 10 Hz.
/// Counters count since the bridge started; times are ns.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("rig_BusStatus_v1")]
pub struct BusStatus {
    /// When the status was taken (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// Process-data exchanges sent (grid, DAC write and latch exchanges).
    pub exchanges: u64,
    /// Exchanges that came back with another working counter than `expected_wkc`.
    pub wkc_errors: u64,
    /// Exchanges that did not come back in time, or could not be sent (link down).
    pub lost: u64,
    /// Grid instants with no published registers (the exchange failed or was not made).
    pub missed_grid: u64,
    /// Requests to bring a device that left OP back to OP.
    pub op_requests: u64,
    /// Times the segment was initialised again (after the link or the devices were lost).
    pub reinits: u64,
    /// Round trip of the newest exchange (ns).
    pub last_rtt_ns: u64,
    /// The largest round trip so far (ns).
    pub max_rtt_ns: u64,
    /// [`BusState`] as u32.
    pub state: u32,
    /// The working counter an exchange must come back with (from `[ethercat]`).
    pub expected_wkc: u32,
    /// The newest exchange's working counter.
    pub last_wkc: u32,
    /// Devices found on the segment (0 while it is down).
    pub devices: u32,
    /// Each device's AL state as the newest exchange read it (1 INIT, 2 PRE-OP, 4 SAFE-OP,
    /// 8 OP, 0 unknown), in bus order.
    pub al_states: [u8; BUS_MAX_DEVICES],
}

impl BusStatus {
    /// The segment's state; an unknown wire value is Down. Real-time: yes.
    pub fn bus_state(&self) -> BusState {
        BusState::from_wire(self.state)
    }
}

/// The simulated rig's truth, for evaluation and recording only: never fed back.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("rig_SimTruth_v2")]
pub struct SimTruth {
    /// When the truth was sampled (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// The simulation's own time (s since the plant was built).
    pub sim_time_s: f64,
    /// The joint's true angle (rad).
    pub angle_rad: f64,
    /// The beam's elastic deflection at the tip (m).
    pub tip_deflection_m: f64,
    /// The tip accelerometer: the tip's transverse acceleration (m/s²).
    pub tip_acceleration_m_s2: f64,
    /// The voltage the amplifier's input sees (V): the DAC's output, or 0 while the watchdog
    /// holds it.
    pub dac_v: f64,
    /// DAC writes received so far.
    pub dac_writes: u64,
    /// Times the amplifier's hardware watchdog dropped the output to 0 V.
    pub watchdog_trips: u64,
    /// Whether the amplifier's watchdog holds the output at 0 V now.
    pub watchdog_active: u32,
    /// Padding to the struct's alignment; 0.
    pub _reserved: u32,
}

/// What a [`SimCommand`] asks of the simulated rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum SimCommandKind {
    /// Strike the tip: value = impulse (N·s).
    Strike = 1,
    /// Set the added mass: value = kg (rebuilds the plant, keeping its state where it can).
    AddedMass = 2,
    /// Fault injection, a miswired channel: the wrist-torque reading changes sign.
    TorqueSignFlip = 3,
    /// Fault injection: the wrist-torque reading stays at its value of the moment.
    TorqueStuck = 4,
    /// Fault injection, a bias step: value = N·m added to the wrist-torque reading.
    TorqueBias = 5,
    /// Clears the injected sensor faults.
    ClearSensorFaults = 6,
    /// Fault injection on the simulated EtherCAT segment (`rig-sim --ethercat`): value = N,
    /// the next N frames are lost (no SubDevice sees them, no reply).
    BusDropFrames = 7,
    /// Bus fault: value = [`sim_command::bus_fault_value`]`(position, n)`: the SubDevice at
    /// that line position misses the next n process-data frames (the working counter comes
    /// back short by its share).
    BusSkipProcessData = 8,
    /// Bus fault: value = [`sim_command::bus_fault_value`]`(position, code)`: the SubDevice
    /// falls to SAFE-OP with AL status `code` and the error indication set, as on a local
    /// fault; the MainDevice must acknowledge and request OP again.
    BusTerminalSafeOp = 9,
    /// Bus fault: as [`SimCommandKind::BusTerminalSafeOp`], down to INIT.
    BusTerminalInit = 10,
}

impl TryFrom<u32> for SimCommandKind {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        match v {
            1 => Ok(SimCommandKind::Strike),
            2 => Ok(SimCommandKind::AddedMass),
            3 => Ok(SimCommandKind::TorqueSignFlip),
            4 => Ok(SimCommandKind::TorqueStuck),
            5 => Ok(SimCommandKind::TorqueBias),
            6 => Ok(SimCommandKind::ClearSensorFaults),
            7 => Ok(SimCommandKind::BusDropFrames),
            8 => Ok(SimCommandKind::BusSkipProcessData),
            9 => Ok(SimCommandKind::BusTerminalSafeOp),
            10 => Ok(SimCommandKind::BusTerminalInit),
            other => Err(other),
        }
    }
}

/// The value a bus fault command carries (a position and an argument in one f64).
pub mod sim_command {

    /// A bus fault's value: a SubDevice's line position and an argument in one f64
    /// (position · 2³² + arg: below 2⁴⁸, so exact).
    pub fn bus_fault_value(position: u16, arg: u32) -> f64 {
        position as f64 * 4_294_967_296.0 + arg as f64
    }

    /// (position, arg) of a bus fault's value; None unless it is one
    /// [`bus_fault_value`] makes.
    pub fn bus_fault_args(value: f64) -> Option<(u16, u32)> {
        if !(value.is_finite() && value >= 0.0 && value.fract() == 0.0) {
            return None;
        }
        if value >= 65_536.0 * 4_294_967_296.0 {
            return None;
        }
        let v = value as u64;
        Some(((v >> 32) as u16, v as u32))
    }
}

/// A command to rig-sim.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_SimCommand_v1")]
pub struct SimCommand {
    /// [`SimCommandKind`] as u32.
    pub kind: u32,
    /// Padding to the struct's alignment; 0.
    pub _reserved: u32,
    /// The command's argument: its unit is the kind's ([`SimCommandKind`]).
    pub value: f64,
}

impl SimCommand {
    /// A command of `kind` with its value.
    pub fn new(kind: SimCommandKind, value: f64) -> Self {
        SimCommand {
            kind: kind as u32,
            _reserved: 0,
            value,
        }
    }

    /// Its kind, or the unknown wire value.
    pub fn kind(&self) -> Result<SimCommandKind, u32> {
        SimCommandKind::try_from(self.kind)
    }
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

    /// Its name, as serde writes it ("off", "pd", "damping", "safe_hold").
    pub fn name(self) -> &'static str {
        match self {
            RigMode::Off => "off",
            RigMode::Pd => "pd",
            RigMode::Damping => "damping",
            RigMode::SafeHold => "safe_hold",
        }
    }

    /// Every mode, in wire order.
    pub const ALL: [RigMode; 4] = [
        RigMode::Off,
        RigMode::Pd,
        RigMode::Damping,
        RigMode::SafeHold,
    ];

    /// Whether a controller's command is applied in this mode.
    pub fn applies_commands(self) -> bool {
        matches!(self, RigMode::Pd | RigMode::Damping)
    }
}

impl TryFrom<u32> for RigMode {
    type Error = u32;
    /// Strict: an unknown value is an error (for configuration and operator input); the loop
    /// uses [`RigMode::from_wire`], which holds safe.
    fn try_from(v: u32) -> Result<Self, u32> {
        Self::ALL.into_iter().find(|m| *m as u32 == v).ok_or(v)
    }
}

/// The one truth about what the rig does, published by the supervisor (history 1, so a
/// process that starts late gets it at once). Transitions are scheduled at a sample boundary:
/// `next_mode` holds for samples taken at or after `mode_switch_ns`, `next_instance` for
/// samples from `instance_switch_seq` on, so every process switches on the same sample.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("rig_SupervisorState_v5")]
pub struct SupervisorState {
    /// +1 per change.
    pub revision: u64,
    /// The supervisor's pid: a process tells a new supervisor's state from an old one's.
    pub supervisor_pid: u64,
    /// When it was published (ns, CLOCK_MONOTONIC).
    pub t_published_ns: u64,
    /// [`RigMode`] as u32.
    pub mode: u32,
    /// The mode from `mode_switch_ns` on ([`RigMode`] as u32).
    pub next_mode: u32,
    /// Sample time (CLOCK_MONOTONIC ns) from which `next_mode` holds; 0 = no switch planned.
    pub mode_switch_ns: u64,
    /// The estimator-proc instance whose commands are applied.
    pub active_instance: u64,
    /// The instance whose commands are applied from `instance_switch_seq` on.
    pub next_instance: u64,
    /// First sample sequence number answered by `next_instance`; 0 = no switch planned.
    pub instance_switch_seq: u64,
    /// +1 per move; a controller starts the move when it sees a new id.
    pub move_id: u64,
    /// The move's start angle (rad).
    pub move_from_rad: f64,
    /// The move's end angle (rad).
    pub move_to_rad: f64,
    /// Sample time the move starts at (ns).
    pub move_t0_ns: u64,
    /// The move's duration before shaping (s).
    pub move_duration_s: f64,
    /// The wrist torque sensor's tare (N·m), measured at rest by the first estimator and
    /// handed to its successors (a restarted estimator finds the beam moving and cannot tare).
    pub torque_tare_nm: f64,
    /// 1 once `torque_tare_nm` holds a measured tare, else 0.
    pub tare_valid: u32,
    /// The move's input shaper ([`ShaperKind`] as u32; 0 = none), for a mode of
    /// `move_shaper_hz` and damping ratio `move_shaper_zeta`: the move lasts
    /// `move_duration_s` + [`shaper_duration_s`] and damping starts after it.
    pub move_shaper: u32,
    /// Frequency of the mode the move's shaper is made for (Hz).
    pub move_shaper_hz: f64,
    /// Damping ratio of that mode.
    pub move_shaper_zeta: f64,
    /// The top of the band a [`ShaperKind::Si`] shaper covers, from `move_shaper_hz` (Hz;
    /// 0 for the other kinds).
    #[serde(default)]
    pub move_shaper_hz_high: f64,
    /// How PD holds the move's end ([`HoldLaw`] as u32): as it is, or with torque feedback.
    #[serde(default)]
    pub move_hold: u32,
    /// How long the loop runs on this state with no supervisor (ns; 0 = for ever): a loop
    /// whose newest state was published longer ago than this is orphaned and holds safe on
    /// its own (PD at its setpoint, damping kept while it stays healthy). Republished with
    /// the state, so the deployment's `orphan_hold_s` reaches every loop process typed.
    #[serde(default)]
    pub orphan_hold_ns: u64,
    /// An orphaned loop's damping is unhealthy, and PD takes over, when the estimator's
    /// innovation norm stays above this (0 or ∞: only a non-finite estimate is unhealthy).
    #[serde(default)]
    pub orphan_innovation_limit: f64,
    /// The move's shaper re-planned mid-move for an identified mode (issue 28): from this
    /// sample time on (ns; 0 = not re-planned) the impulses the shaper has not yet issued are
    /// replaced by [`REPLAN_IMPULSES`] that cancel the vibration of the mode of
    /// `move_replan_hz` and damping `move_replan_zeta` left by those it has (the payload
    /// identified during a move made for a whole band). See [`replan_valid`].
    #[serde(default)]
    pub move_replan_ns: u64,
    /// The identified mode's natural frequency (Hz).
    #[serde(default)]
    pub move_replan_hz: f64,
    /// Its damping ratio.
    #[serde(default)]
    pub move_replan_zeta: f64,
    /// The re-planned tail's span, from `move_replan_ns` to its last impulse (s): at least
    /// [`replan_span_s`], longer where the move would otherwise outrun its planned peak speed.
    #[serde(default)]
    pub move_replan_span_s: f64,
}

/// A move's shaper re-planned mid-move ([`SupervisorState::move_replan`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveReplan {
    /// The re-plan's instant from the base move's start (s).
    pub switch_s: f64,
    /// The identified mode's natural frequency (Hz).
    pub hz: f64,
    /// Its damping ratio.
    pub zeta: f64,
    /// The tail's span from the instant to its last impulse (s).
    pub span_s: f64,
}

/// How PD holds a move's end (issue 28).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum HoldLaw {
    /// The PD law as it moved.
    #[default]
    Pd = 0,
    /// PD with integral force feedback on the wrist torque, a dead-zone integral on the joint
    /// and the actuator's friction observer: the tip damped and the joint put on its setpoint
    /// without a model of the payload (docs/model.md §13).
    TorqueFeedback = 1,
}

impl HoldLaw {
    /// The law of a wire value; an unknown one is PD. Real-time: yes.
    pub fn from_wire(v: u32) -> HoldLaw {
        match v {
            1 => HoldLaw::TorqueFeedback,
            _ => HoldLaw::Pd,
        }
    }

    /// Its name, as the configuration spells it ("pd", "torque_feedback").
    pub const fn name(self) -> &'static str {
        match self {
            HoldLaw::Pd => "pd",
            HoldLaw::TorqueFeedback => "torque_feedback",
        }
    }
}

/// Which input shaper a move is convolved with (Singer & Seering 1990's family: one more
/// impulse per order, half a damped period apart).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum ShaperKind {
    /// The move as it is.
    #[default]
    None = 0,
    /// Zero vibration: two impulses, +½ damped period.
    Zv = 1,
    /// Zero vibration and derivative: three impulses, +1 damped period.
    Zvd = 2,
    /// Zero vibration, derivative and second derivative: four impulses, +1½ damped periods.
    Zvdd = 3,
    /// Specified insensitivity over a band of frequencies (Singhose, Seering & Singer 1996):
    /// for a mode known only to lie in [`MoveShaper::hz`, `MoveShaper::hz_high`] (a payload
    /// not yet identified). Three ZV shapers convolved, at frequencies spread over the band
    /// ([`si_frequencies_hz`]): eight impulses, half a damped period of each frequency.
    Si = 4,
}

impl ShaperKind {
    /// Every shaper, in wire order.
    pub const ALL: [ShaperKind; 5] = [
        ShaperKind::None,
        ShaperKind::Zv,
        ShaperKind::Zvd,
        ShaperKind::Zvdd,
        ShaperKind::Si,
    ];

    /// Its name, as the operator types it ("none", "zv", "zvd", "zvdd").
    pub const fn name(self) -> &'static str {
        match self {
            ShaperKind::None => "none",
            ShaperKind::Zv => "zv",
            ShaperKind::Zvd => "zvd",
            ShaperKind::Zvdd => "zvdd",
            ShaperKind::Si => "si",
        }
    }

    /// The binomial family's order (impulses after the first, each half a damped period
    /// later: 0 for none, 1 to 3 for ZV to ZVDD); [`ShaperKind::Si`] is not of the family.
    pub const fn order(self) -> Option<u32> {
        match self {
            ShaperKind::Si => None,
            k => Some(k as u32),
        }
    }
}

impl TryFrom<u32> for ShaperKind {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        Self::ALL.into_iter().find(|k| *k as u32 == v).ok_or(v)
    }
}

impl std::str::FromStr for ShaperKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("{s:?}: expected one of none, zv, zvd, zvdd, si"))
    }
}

/// Half a damped period of a mode (s): the spacing of a shaper's impulses. None for a mode
/// no shaper can be built for (f ≤ 0, ζ outside [0, 1), not finite). Real-time: yes.
pub fn shaper_half_period_s(f_hz: f64, zeta: f64) -> Option<f64> {
    let ok = f_hz.is_finite() && f_hz > 0.0 && zeta.is_finite() && (0.0..1.0).contains(&zeta);
    ok.then(|| 0.5 / (f_hz * (1.0 - zeta * zeta).sqrt()))
}

/// How many impulses replace the rest of a move's shaper when it is re-planned for an
/// identified mode ([`SupervisorState::move_replan_ns`]): the least-norm amplitudes that keep
/// the move's end and zero the mode's residual vibration (a ZV's conditions), given the
/// impulses already issued. Measured (docs/model.md §13.9): 4 over half a period rests the
/// first move soonest; 3 left 1.4 mm at 300 g, 5 and 6 no better; the ZVD's conditions
/// (robust to the frequency) need a period or more and rest 0.2–0.35 s later.
pub const REPLAN_IMPULSES: usize = 4;

/// The shortest span of a re-planned tail, in damped periods of the identified mode, from
/// the re-plan's instant to its last impulse: a ZV's half period.
pub const REPLAN_SPAN_PERIODS: f64 = 0.5;

/// The shortest span of a re-planned tail for a mode of `f_hz` and `zeta` (s); None for a
/// mode no shaper can be built for. Real-time: yes.
pub fn replan_span_s(f_hz: f64, zeta: f64) -> Option<f64> {
    shaper_half_period_s(f_hz, zeta).map(|h| 2.0 * REPLAN_SPAN_PERIODS * h)
}

/// Whether a re-plan at `switch_s` from the base move's start, for a mode of `f_hz` and
/// `zeta`, with a tail spanning `span_s`, applies to a shaper of `shaper_s`: the mode one a
/// shaper can be built for, the span no shorter than [`replan_span_s`] (and finite), the
/// instant within the shaper (an impulse left to replace), not before the move's start.
/// Every process decides this the same way, so they agree on the move's end. Real-time: yes.
pub fn replan_valid(switch_s: f64, shaper_s: f64, f_hz: f64, zeta: f64, span_s: f64) -> bool {
    switch_s.is_finite()
        && switch_s >= 0.0
        && switch_s < shaper_s
        && span_s.is_finite()
        && replan_span_s(f_hz, zeta).is_some_and(|min| span_s >= min * (1.0 - 1e-9))
}

/// Where [`ShaperKind::Si`] puts its three ZV shapers in its band [f_lo, f_hi], as fractions
/// of the band on a log scale: fᵢ = f_lo·(f_hi/f_lo)^xᵢ. A grid search for the least worst
/// residual over the band (ζ = 3.5 %) found the same fractions, to ±0.025, for bands of
/// ratio 1.2 to 2.2 (docs/model.md §13).
pub const SI_FRACTIONS: [f64; 3] = [0.075, 0.55, 0.95];

/// The three ZV frequencies of a [`ShaperKind::Si`] shaper over [f_lo, f_hi] (Hz); None for
/// a band no shaper can be built for (not finite, f_lo ≤ 0, f_hi < f_lo). Real-time: yes.
pub fn si_frequencies_hz(f_lo: f64, f_hi: f64) -> Option<[f64; 3]> {
    let ok = f_lo.is_finite() && f_hi.is_finite() && f_lo > 0.0 && f_hi >= f_lo;
    ok.then(|| SI_FRACTIONS.map(|x| f_lo * (f_hi / f_lo).powf(x)))
}

/// A move's input shaper: its kind and the mode it is made for (natural frequency, damping
/// ratio), or for [`ShaperKind::Si`] the band `hz`..`hz_high` of the mode.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct MoveShaper {
    /// Which shaper.
    pub kind: ShaperKind,
    /// The mode's natural frequency (Hz), or the band's bottom for [`ShaperKind::Si`].
    pub hz: f64,
    /// The mode's damping ratio.
    pub zeta: f64,
    /// The band's top (Hz; [`ShaperKind::Si`] only, 0 otherwise).
    #[serde(default)]
    pub hz_high: f64,
}

impl MoveShaper {
    /// No shaping.
    pub const NONE: MoveShaper = MoveShaper {
        kind: ShaperKind::None,
        hz: 0.0,
        zeta: 0.0,
        hz_high: 0.0,
    };

    /// A shaper of the binomial family (ZV, ZVD, ZVDD) for one mode.
    pub const fn mode(kind: ShaperKind, hz: f64, zeta: f64) -> Self {
        MoveShaper {
            kind,
            hz,
            zeta,
            hz_high: 0.0,
        }
    }

    /// A [`ShaperKind::Si`] shaper for a mode in [`lo_hz`, `hi_hz`] of damping `zeta`.
    pub const fn band(lo_hz: f64, hi_hz: f64, zeta: f64) -> Self {
        MoveShaper {
            kind: ShaperKind::Si,
            hz: lo_hz,
            zeta,
            hz_high: hi_hz,
        }
    }

    /// The time it adds to a move (s); 0 for none or for a mode it cannot be built for.
    /// Real-time: yes.
    pub fn duration_s(&self) -> f64 {
        match self.kind.order() {
            Some(n) => shaper_half_period_s(self.hz, self.zeta).map_or(0.0, |h| f64::from(n) * h),
            None => si_frequencies_hz(self.hz, self.hz_high).map_or(0.0, |fs| {
                fs.iter()
                    .map(|&f| shaper_half_period_s(f, self.zeta).unwrap_or(f64::NAN))
                    .sum::<f64>()
            }),
        }
        .max(0.0)
    }
}

/// The time a shaper adds to a move (s); 0 for none or for a mode it cannot be built for.
/// Real-time: yes.
pub fn shaper_duration_s(shaper: &MoveShaper) -> f64 {
    let d = shaper.duration_s();
    if d.is_finite() {
        d
    } else {
        0.0
    }
}

impl SupervisorState {
    /// The move's shaper ([`ShaperKind::None`] for an unknown code). Real-time: yes.
    pub fn shaper(&self) -> ShaperKind {
        ShaperKind::try_from(self.move_shaper).unwrap_or_default()
    }

    /// The move's shaper with the mode (or band) it is made for. Real-time: yes.
    pub fn move_shaper(&self) -> MoveShaper {
        MoveShaper {
            kind: self.shaper(),
            hz: self.move_shaper_hz,
            zeta: self.move_shaper_zeta,
            hz_high: self.move_shaper_hz_high,
        }
    }

    /// How PD holds the move's end. Real-time: yes.
    pub fn hold(&self) -> HoldLaw {
        HoldLaw::from_wire(self.move_hold)
    }

    /// Sets the move's shaper (a new plan: any re-plan is cleared). Real-time: yes.
    pub fn set_move_shaper(&mut self, s: &MoveShaper) {
        self.clear_replan();
        self.move_shaper = s.kind as u32;
        self.move_shaper_hz = s.hz;
        self.move_shaper_zeta = s.zeta;
        self.move_shaper_hz_high = s.hz_high;
    }

    /// When the move, shaped, reaches its end (ns). Real-time: yes.
    pub fn move_end_ns(&self) -> u64 {
        let d = self.move_duration_s + self.shaping_s();
        self.move_t0_ns + (d.max(0.0) * 1e9).round() as u64
    }

    /// The time the move's shaper adds to it (s), re-planned or not. Real-time: yes.
    pub fn shaping_s(&self) -> f64 {
        let planned = shaper_duration_s(&self.move_shaper());
        match self.move_replan() {
            Some(r) => r.switch_s + r.span_s,
            None => planned,
        }
    }

    /// The move's re-plan, if it has a valid one ([`replan_valid`]). Real-time: yes.
    pub fn move_replan(&self) -> Option<MoveReplan> {
        if self.move_replan_ns == 0 || self.move_replan_ns < self.move_t0_ns {
            return None;
        }
        let r = MoveReplan {
            switch_s: (self.move_replan_ns - self.move_t0_ns) as f64 * 1e-9,
            hz: self.move_replan_hz,
            zeta: self.move_replan_zeta,
            span_s: self.move_replan_span_s,
        };
        let planned = shaper_duration_s(&self.move_shaper());
        replan_valid(r.switch_s, planned, r.hz, r.zeta, r.span_s).then_some(r)
    }

    /// Re-plans the move from sample time `switch_ns` for a mode of `hz` and `zeta` with a
    /// tail of `span_s` ([`SupervisorState::move_replan`] says whether it applies).
    /// Real-time: yes.
    pub fn set_move_replan(&mut self, switch_ns: u64, hz: f64, zeta: f64, span_s: f64) {
        self.move_replan_ns = switch_ns;
        self.move_replan_hz = hz;
        self.move_replan_zeta = zeta;
        self.move_replan_span_s = span_s;
    }

    /// Clears the move's re-plan (a new move, a new shaper). Real-time: yes.
    pub fn clear_replan(&mut self) {
        self.set_move_replan(0, 0.0, 0.0, 0.0);
    }

    /// Whether a loop that has heard nothing newer by sample time `t_sample_ns` is orphaned:
    /// the state was published longer than `orphan_hold_ns` before it. Real-time: yes.
    pub fn orphaned_at(&self, t_sample_ns: u64) -> bool {
        self.orphan_hold_ns != 0
            && t_sample_ns > self.t_published_ns.saturating_add(self.orphan_hold_ns)
    }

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

/// Which process a [`Heartbeat`] comes from, and the processes of a deployment.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
#[repr(u32)]
pub enum ProcessKind {
    /// The simulated rig (or, on a real rig, the EtherCAT bridge in its role).
    RigSim = 0,
    /// sensor-proc: the loop's clock, acquisition and validation.
    #[serde(rename = "sensor-proc")]
    Sensor = 1,
    /// estimator-proc: the controller (PD, the move, the damping design); one per instance.
    #[serde(rename = "estimator-proc")]
    Estimator = 2,
    /// actuator-proc: the actuator law, its watchdog and safe hold, the DAC write.
    #[serde(rename = "actuator-proc")]
    Actuator = 3,
    /// The recorder.
    Recorder = 4,
}

impl ProcessKind {
    /// In launch order: the loop clock last, so that every subscriber is there for its first
    /// sample.
    pub const LAUNCH_ORDER: [ProcessKind; 5] = [
        ProcessKind::Recorder,
        ProcessKind::RigSim,
        ProcessKind::Actuator,
        ProcessKind::Estimator,
        ProcessKind::Sensor,
    ];

    /// The process's (and its binary's) name.
    pub const fn name(self) -> &'static str {
        match self {
            ProcessKind::RigSim => "rig-sim",
            ProcessKind::Sensor => "sensor-proc",
            ProcessKind::Estimator => "estimator-proc",
            ProcessKind::Actuator => "actuator-proc",
            ProcessKind::Recorder => "recorder",
        }
    }

    /// The kind whose [`ProcessKind::name`] is `name`, if any.
    pub fn from_name(name: &str) -> Option<ProcessKind> {
        Self::LAUNCH_ORDER.into_iter().find(|k| k.name() == name)
    }
}

impl TryFrom<u32> for ProcessKind {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        Self::LAUNCH_ORDER
            .into_iter()
            .find(|k| *k as u32 == v)
            .ok_or(v)
    }
}

/// Proof of progress, sent from inside each process's loop about ten times a second: a
/// process whose heartbeat stops (hung, SIGSTOPped) is failed after the supervisor's deadline.
/// The counters' meaning per process is in their doc.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("rig_Heartbeat_v3")]
pub struct Heartbeat {
    /// [`ProcessKind`] as u32 ([`Heartbeat::kind`]).
    pub process: u32,
    /// The estimator's effective [`RigMode`] (others: 0).
    pub mode: u32,
    /// The sender's pid.
    pub pid: u64,
    /// estimator-proc's instance id (others: 0).
    pub instance_id: u64,
    /// +1 per heartbeat.
    pub beat: u64,
    /// When it was sent (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// Loop iterations: samples published (sensor), commands published (estimator), DAC writes
    /// (actuator, rig-sim), records written (recorder).
    pub loops: u64,
    /// Missed periods (sensor), samples answered by the safe action (actuator), records lost
    /// (recorder).
    pub missed: u64,
    /// Commands refused (actuator), amplifier watchdog trips (rig-sim), reads whose DAQ
    /// registers were missing at the deadline and took the latch handshake (sensor).
    pub refused: u64,
    /// Newest sample sequence number handled.
    pub last_seq: u64,
    /// Sensor → DAC latency, median (actuator), ns.
    pub latency_p50_ns: u64,
    /// Sensor → DAC latency, 99th percentile (actuator), ns.
    pub latency_p99_ns: u64,
    /// Sensor → DAC latency, largest (actuator), ns.
    pub latency_max_ns: u64,
    /// The estimator's wrist-torque tare (N·m).
    pub torque_tare_nm: f64,
    /// 1 once the tare is complete (the rest before the first move measured), else 0.
    pub tare_valid: u32,
    /// 1 while the process runs without a supervisor past the state's `orphan_hold_ns`
    /// (the estimator then holds safe on its own; see [`SupervisorState::orphan_hold_ns`]).
    #[serde(default)]
    pub orphaned: u32,
    /// Norm of the estimator's innovation.
    pub innovation: f64,
    /// The revision of the newest supervisor state the process has seen (0 = none yet).
    pub state_revision: u64,
    /// When that state was published (the supervisor's `t_published_ns`; 0 = none yet): a
    /// supervisor that adopts the loop learns from it how long the loop ran without one.
    #[serde(default)]
    pub state_t_ns: u64,
}

impl Heartbeat {
    /// The kind of process that sent it, None for a wire value no [`ProcessKind`] has.
    pub fn kind(&self) -> Option<ProcessKind> {
        ProcessKind::try_from(self.process).ok()
    }
}

/// Kinds of [`SupervisorEvent`]. The text of an event is for people; what happened is its
/// kind (and, for tests and tools, the recorded state), never its wording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum EventKind {
    /// A process was launched.
    Started = 1,
    /// A process exited or was killed.
    Exited = 2,
    /// A process stopped beating within its deadline and was killed.
    Hung = 3,
    /// A failed process was started again.
    Restarted = 4,
    /// The rig's mode changed.
    Mode = 5,
    /// A move was scheduled.
    Move = 6,
    /// An operator's request was done or refused.
    Operator = 7,
    /// A process failed more often than its restart policy allows and is left down.
    GiveUp = 8,
    /// The shutdown began or a stage of it ended.
    Shutdown = 9,
    /// A live swap of the damping controller: started, switched, abandoned, rolled back.
    Swap = 10,
    /// The runtime monitors judged the closed loop unsafe: fallback.
    Fallback = 11,
    /// A process not launched by the supervisor holds a loop role in the deployment.
    Foreign = 12,
    /// The EtherCAT segment left OP (degraded or down).
    BusFault = 13,
    /// The EtherCAT segment is in OP again.
    BusOp = 14,
    /// After a fallback: what re-engagement decided, and a re-engagement itself.
    Reengage = 15,
    /// A supervisor took over a running loop its predecessor left (what it found, and what
    /// of the predecessor's own state is lost).
    Adopted = 16,
}

impl EventKind {
    /// Every kind, in wire order.
    pub const ALL: [EventKind; 16] = [
        EventKind::Started,
        EventKind::Exited,
        EventKind::Hung,
        EventKind::Restarted,
        EventKind::Mode,
        EventKind::Move,
        EventKind::Operator,
        EventKind::GiveUp,
        EventKind::Shutdown,
        EventKind::Swap,
        EventKind::Fallback,
        EventKind::Foreign,
        EventKind::BusFault,
        EventKind::BusOp,
        EventKind::Reengage,
        EventKind::Adopted,
    ];

    /// Its name, as serde and the recording write it ("started", "give_up", …).
    pub fn name(self) -> &'static str {
        match self {
            EventKind::Started => "started",
            EventKind::Exited => "exited",
            EventKind::Hung => "hung",
            EventKind::Restarted => "restarted",
            EventKind::Mode => "mode",
            EventKind::Move => "move",
            EventKind::Operator => "operator",
            EventKind::GiveUp => "give_up",
            EventKind::Shutdown => "shutdown",
            EventKind::Swap => "swap",
            EventKind::Fallback => "fallback",
            EventKind::Foreign => "foreign",
            EventKind::BusFault => "bus_fault",
            EventKind::BusOp => "bus_op",
            EventKind::Reengage => "reengage",
            EventKind::Adopted => "adopted",
        }
    }

    /// Whether it reports a failure (logged as a warning).
    pub fn is_failure(self) -> bool {
        matches!(
            self,
            EventKind::Exited
                | EventKind::Hung
                | EventKind::GiveUp
                | EventKind::Fallback
                | EventKind::Foreign
                | EventKind::BusFault
        )
    }
}

impl TryFrom<u32> for EventKind {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        Self::ALL.into_iter().find(|k| *k as u32 == v).ok_or(v)
    }
}

/// Length of the text of a [`SupervisorEvent`].
pub const EVENT_TEXT_LEN: usize = 160;

/// Something the supervisor did or saw, for the recording (and anyone watching).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_SupervisorEvent_v1")]
pub struct SupervisorEvent {
    /// When it happened (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// [`EventKind`] as u32 ([`SupervisorEvent::kind_name`]).
    pub kind: u32,
    /// Length of the text in `text` (bytes).
    pub text_len: u32,
    /// UTF-8, `text_len` bytes.
    pub text: [u8; EVENT_TEXT_LEN],
}

impl SupervisorEvent {
    /// The event with `text` cut (at a character boundary) to fit. Not real-time.
    pub fn new(t_ns: u64, kind: EventKind, text: &str) -> Self {
        let (text, text_len) = fixed_text::<EVENT_TEXT_LEN>(text);
        SupervisorEvent {
            t_ns,
            kind: kind as u32,
            text_len,
            text,
        }
    }

    /// The event's text (for people).
    pub fn text(&self) -> &str {
        text_of(&self.text, self.text_len)
    }

    /// Its kind's name ("unknown" for a wire value no [`EventKind`] has).
    pub fn kind_name(&self) -> &'static str {
        EventKind::try_from(self.kind).map_or("unknown", EventKind::name)
    }
}

/// Room for an operator request's JSON (bytes).
pub const REQUEST_LEN: usize = 512;

/// An operator's [`operator::Request`] (JSON) for the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_OperatorRequest_v2")]
pub struct OperatorRequest {
    /// Length of the JSON in `payload` (bytes).
    pub len: u32,
    /// The request as JSON (UTF-8), `len` bytes of it.
    pub payload: [u8; REQUEST_LEN],
}

impl OperatorRequest {
    /// The request encoded; an error if its JSON does not fit [`REQUEST_LEN`].
    pub fn new(r: &operator::Request) -> Result<Self, operator::DecodeError> {
        let mut payload = [0u8; REQUEST_LEN];
        let len = operator::encode(r, &mut payload)?;
        Ok(OperatorRequest { len, payload })
    }

    /// The request decoded; an error names what is wrong with it.
    pub fn request(&self) -> Result<operator::Request, operator::DecodeError> {
        operator::decode(&self.payload, self.len)
    }
}

/// Room for a supervisor reply's JSON (bytes): a status report fits.
pub const RESPONSE_LEN: usize = 16 * 1024;

/// The supervisor's [`operator::Reply`] (JSON).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_OperatorResponse_v3")]
pub struct OperatorResponse {
    /// Length of the JSON in `payload` (bytes).
    pub len: u32,
    /// The reply as JSON (UTF-8), `len` bytes of it.
    pub payload: [u8; RESPONSE_LEN],
}

impl OperatorResponse {
    /// The reply; one that does not fit is answered as a refusal that says so.
    pub fn new(r: &operator::Reply) -> Self {
        let mut payload = [0u8; RESPONSE_LEN];
        let len = operator::encode(r, &mut payload).unwrap_or_else(|e| {
            let refusal = operator::Reply::Refused(operator::Refusal::Unreadable { reason: e.0 });
            operator::encode(&refusal, &mut payload).unwrap_or(0)
        });
        OperatorResponse { len, payload }
    }

    /// The reply decoded; an error names what is wrong with it.
    pub fn reply(&self) -> Result<operator::Reply, operator::DecodeError> {
        operator::decode(&self.payload, self.len)
    }
}

/// What the online identification believes of the payload (issue 17): the beam's first mode
/// with its root driven, identified from the wrist torque against the encoder, and the added
/// mass the model gives for it. Published by the supervisor when a fit counts.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("rig_PayloadEstimate_v1")]
pub struct PayloadEstimate {
    /// Sample time of the fit (ns).
    pub t_ns: u64,
    /// The beam's first mode with its root driven (Hz), as identified.
    pub first_mode_hz: f64,
    /// Its damping ratio, as identified.
    pub damping_ratio: f64,
    /// The added mass for that mode (g); meaningful when `mass_valid` is 1 (the mode lies
    /// within the model's map).
    pub added_mass_g: f64,
    /// 0 (nothing to go on) to 1.
    pub confidence: f64,
    /// 1 when `added_mass_g` holds (the mode lies within the model's map), else 0.
    pub mass_valid: u32,
    /// Padding to the struct's alignment; 0.
    pub _reserved: u32,
}

/// Length of the text of a [`ProcessLog`].
pub const LOG_TEXT_LEN: usize = 240;
/// Length of the source (module path) of a [`ProcessLog`].
pub const LOG_SOURCE_LEN: usize = 64;

/// A process's own warning or error (a `tracing` event at WARN or above), forwarded off its
/// loop by a thread of its own, for the recording's `foxglove.Log` channel. Not real-time.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("rig_ProcessLog_v1")]
pub struct ProcessLog {
    /// CLOCK_MONOTONIC (ns).
    pub t_ns: u64,
    /// The process's pid.
    pub pid: u32,
    /// [`ProcessKind`] as u32 (the supervisor: [`ProcessLog::SUPERVISOR`]).
    pub process: u32,
    /// The estimator-proc instance (others: 0).
    pub instance: u32,
    /// [`LogLevel`].
    pub level: u32,
    /// The source line of the event (0: unknown).
    pub line: u32,
    /// Length of the text in `text` (bytes).
    pub text_len: u32,
    /// Length of the module path in `source` (bytes).
    pub source_len: u32,
    /// Padding to the struct's alignment; 0.
    pub _reserved: u32,
    /// UTF-8, `text_len` bytes: the message and its fields.
    pub text: [u8; LOG_TEXT_LEN],
    /// UTF-8, `source_len` bytes: the module path.
    pub source: [u8; LOG_SOURCE_LEN],
}

/// The level of a [`ProcessLog`], with `foxglove.LogLevel`'s codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum LogLevel {
    /// Diagnostics for developers.
    Debug = 1,
    /// Normal operation.
    Info = 2,
    /// Something went wrong and was handled.
    Warning = 3,
    /// Something failed.
    Error = 4,
}

impl LogLevel {
    /// Every level, in wire order.
    pub const ALL: [LogLevel; 4] = [
        LogLevel::Debug,
        LogLevel::Info,
        LogLevel::Warning,
        LogLevel::Error,
    ];
}

impl TryFrom<u32> for LogLevel {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        Self::ALL.into_iter().find(|k| *k as u32 == v).ok_or(v)
    }
}

impl ProcessLog {
    /// The `process` code of the supervisor, which is no [`ProcessKind`].
    pub const SUPERVISOR: u32 = 100;

    /// The record with `text` and `source` cut (at character boundaries) to fit. Not
    /// real-time.
    pub fn new(
        t_ns: u64,
        process: u32,
        instance: u32,
        level: LogLevel,
        source: &str,
        line: u32,
        text: &str,
    ) -> Self {
        let (text, text_len) = fixed_text::<LOG_TEXT_LEN>(text);
        let (source, source_len) = fixed_text::<LOG_SOURCE_LEN>(source);
        ProcessLog {
            t_ns,
            pid: std::process::id(),
            process,
            instance,
            level: level as u32,
            line,
            text_len,
            source_len,
            _reserved: 0,
            text,
            source,
        }
    }

    /// The message and its fields.
    pub fn text(&self) -> &str {
        text_of(&self.text, self.text_len)
    }

    /// The module path of the code that logged it.
    pub fn source(&self) -> &str {
        text_of(&self.source, self.source_len)
    }

    /// Who logged it: the process's name, with the instance of an estimator.
    pub fn process_name(&self) -> String {
        if self.process == Self::SUPERVISOR {
            "supervisor".into()
        } else if self.instance > 0 {
            format!("{} #{}", process_name(self.process), self.instance)
        } else {
            process_name(self.process).into()
        }
    }
}

/// A process kind's name from its wire value ("unknown" for none).
fn process_name(kind: u32) -> &'static str {
    ProcessKind::try_from(kind).map_or("unknown", ProcessKind::name)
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

/// The recorder's live view (`--foxglove HOST:PORT`), recorder → supervisor (`rig status`),
/// once a second while it serves: its clients of each protocol and what they were handed.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("rig_LiveViewStatus_v1")]
pub struct LiveViewStatus {
    /// When the status was taken (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// The port served on.
    pub port: u32,
    /// Clients connected now through the official SDK's server (`foxglove.sdk.v1`, `v1.1`).
    pub sdk_clients: u32,
    /// Clients connected now through the classic protocol (`foxglove.websocket.v1`).
    pub classic_clients: u32,
    /// Padding to the struct's alignment; 0.
    pub _reserved: u32,
    /// Messages handed to the SDK's server (a client subscribed to their channel).
    pub sdk_messages: u64,
    /// Messages handed to classic clients' queues.
    pub classic_messages: u64,
    /// Messages a classic client's full backlog could not take (it reads too slowly).
    pub classic_dropped: u64,
    /// Connections refused (neither protocol offered, or not a WebSocket upgrade).
    pub refused: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_wire_enum_round_trips_and_refuses_unknown_values() {
        for m in RigMode::ALL {
            assert_eq!(RigMode::try_from(m as u32), Ok(m));
        }
        assert_eq!(RigMode::try_from(4), Err(4));
        // The loop's decoding holds safe on a value it does not know.
        assert_eq!(RigMode::from_wire(99), RigMode::SafeHold);
        for k in ProcessKind::LAUNCH_ORDER {
            assert_eq!(ProcessKind::try_from(k as u32), Ok(k));
            assert_eq!(ProcessKind::from_name(k.name()), Some(k));
        }
        assert_eq!(ProcessKind::try_from(5), Err(5));
        for k in EventKind::ALL {
            assert_eq!(EventKind::try_from(k as u32), Ok(k));
        }
        assert_eq!(EventKind::try_from(0), Err(0));
        for l in [ControlLaw::Pd, ControlLaw::Damping] {
            assert_eq!(ControlLaw::try_from(l as u32), Ok(l));
        }
        assert_eq!(ControlLaw::try_from(2), Err(2));
        assert_eq!(ControlLaw::from_wire(7), ControlLaw::Pd);
        for s in Source::ALL {
            assert_eq!(Source::try_from(s as u32), Ok(s));
            let json = serde_json::to_string(&s).unwrap();
            assert_eq!(json, format!("\"{}\"", s.name()));
        }
        assert_eq!(Source::try_from(3), Err(3));
        for k in [
            SimCommandKind::Strike,
            SimCommandKind::AddedMass,
            SimCommandKind::BusDropFrames,
            SimCommandKind::BusSkipProcessData,
            SimCommandKind::BusTerminalSafeOp,
            SimCommandKind::BusTerminalInit,
        ] {
            assert_eq!(SimCommandKind::try_from(k as u32), Ok(k));
        }
        assert_eq!(SimCommandKind::try_from(0), Err(0));
        assert_eq!(SimCommandKind::try_from(11), Err(11));
        for b in [BusState::Down, BusState::Op, BusState::Degraded] {
            assert_eq!(BusState::try_from(b as u32), Ok(b));
        }
        assert_eq!(BusState::try_from(3), Err(3));
        assert_eq!(BusState::from_wire(9), BusState::Down);
    }

    #[test]
    fn sample_flags_are_their_bits_on_the_wire_and_in_json() {
        let f = SampleFlags::TORQUE_SATURATED | SampleFlags::TORQUE_INVALID;
        assert_eq!(f.bits(), 0b110);
        assert!(f.contains(SampleFlags::TORQUE_INVALID) && !f.contains(SampleFlags::FROZEN));
        assert!(f.intersects(SampleFlags::TORQUE_INVALID | SampleFlags::FROZEN));
        assert!(SampleFlags::NONE.is_empty() && SampleFlags::default().is_empty());
        // A bit this build does not name is kept: the sample stays flagged.
        let newer = SampleFlags::from_bits(1 << 9);
        assert!(!newer.is_empty() && newer.bits() == 1 << 9);
        let s = SensorSample {
            flags: f,
            ..SensorSample::default()
        };
        let json = serde_json::to_value(s).unwrap();
        assert_eq!(json["flags"], serde_json::json!(6));
        let back: SensorSample = serde_json::from_value(json).unwrap();
        assert_eq!(back.flags, f);
    }

    #[test]
    fn bus_fault_values_carry_position_and_argument_exactly() {
        use sim_command::{bus_fault_args, bus_fault_value};
        for (p, a) in [(0, 0), (2, 0x001B), (3, u32::MAX), (u16::MAX, 7)] {
            assert_eq!(bus_fault_args(bus_fault_value(p, a)), Some((p, a)));
        }
        assert_eq!(bus_fault_args(-1.0), None);
        assert_eq!(bus_fault_args(1.5), None);
        assert_eq!(bus_fault_args(f64::NAN), None);
        assert_eq!(bus_fault_args(1e300), None);
    }

    #[test]
    fn the_process_names_are_the_deployment_files_keys_and_serde_names() {
        for k in ProcessKind::LAUNCH_ORDER {
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.name()));
        }
        assert_eq!(ProcessKind::LAUNCH_ORDER.last(), Some(&ProcessKind::Sensor));
    }

    /// The wire layout of every message, pinned with its versioned type name: a field's type
    /// may become typed (an enum's code, a flag set), never wider, narrower or moved without
    /// a new layout version in the type's name, which iceoryx2 compares with the size and
    /// alignment when a service is opened. A change of a size here needs that new name too.
    #[test]
    fn the_wire_layouts_keep_their_size_alignment_and_offsets() {
        use core::mem::{align_of, offset_of, size_of};
        macro_rules! layout {
            ($($t:ty => $name:literal, $size:literal, $align:literal;)*) => {
                $(assert_eq!(
                    // SAFETY: the name is a constant; nothing is read from shared memory.
                    (unsafe { <$t as ZeroCopySend>::type_name() }, size_of::<$t>(), align_of::<$t>()),
                    ($name, $size, $align),
                    "{}: (type name, size, alignment)",
                    stringify!($t)
                );)*
            };
        }
        layout! {
            SensorSample => "rig_SensorSample_v3", 64, 8;
            ControlCommand => "rig_ControlCommand_v2", 80, 8;
            ActuatorStatus => "rig_ActuatorStatus_v2", 64, 8;
            DacWrite => "rig_DacWrite_v1", 24, 8;
            RawHardware => "rig_RawHardware_v1", 24, 8;
            LatchRequest => "rig_LatchRequest_v1", 8, 8;
            BusExchange => "rig_BusExchange_v1", 40, 8;
            BusStatus => "rig_BusStatus_v1", 104, 8;
            SimTruth => "rig_SimTruth_v2", 72, 8;
            SimCommand => "rig_SimCommand_v1", 16, 8;
            SupervisorState => "rig_SupervisorState_v5", 200, 8;
            Heartbeat => "rig_Heartbeat_v3", 136, 8;
            SupervisorEvent => "rig_SupervisorEvent_v1", 176, 8;
            OperatorRequest => "rig_OperatorRequest_v2", 516, 4;
            OperatorResponse => "rig_OperatorResponse_v3", 16388, 4;
            PayloadEstimate => "rig_PayloadEstimate_v1", 48, 8;
            ProcessLog => "rig_ProcessLog_v1", 344, 8;
            LiveViewStatus => "rig_LiveViewStatus_v1", 56, 8;
        }
        assert_eq!(offset_of!(SensorSample, flags), 60);
        assert_eq!(offset_of!(ActuatorStatus, source), 56);
        assert_eq!(offset_of!(DacWrite, source), 20);
    }
}
