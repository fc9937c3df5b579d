//! The recording's channels, one table ([`CHANNELS`]): each channel's topic, its schema, and
//! where its messages come from — a service of the deployment's typed service table
//! (`flexdamp_runtime::ipc::services`), with the recorder's subscriber buffer for it, or the
//! recorder itself (its gap annotations and its summary). The recorder process declares the
//! channels ([`declare`]) and subscribes to the services ([`subscribe`]) from this table alone,
//! the readers take [`topics`] and each [`Recorded`] type's topic from it, and the services
//! deliberately left out are listed with the reason ([`NOT_RECORDED`]); a test checks that
//! every service of the deployment is one or the other.
//!
//! What a message becomes is its type's [`Record`]: most are written as they are, at their own
//! CLOCK_MONOTONIC stamp; a sample or an actuator status after a hole in its sequence is
//! preceded by a [`GapRecord`]; a supervisor event is written by kind name and as a
//! `foxglove.Log` line, a process's own warning as a `foxglove.Log` line.

use crate::{
    flat_schema, EventRecord, FoxgloveLog, FoxgloveTime, GapRecord, Recorded, RecorderSummary,
    RecordingWriter, RunInfo, FOXGLOVE_LOG_SCHEMA,
};
use anyhow::Result;
use core::fmt::Debug;
use flexdamp_msg::{
    ActuatorStatus, BusStatus, ControlCommand, EventKind, Heartbeat, LogLevel, PayloadEstimate,
    ProcessKind, ProcessLog, SensorSample, SimTruth, SupervisorEvent, SupervisorState,
};
use flexdamp_runtime::ipc::{
    services, subscriber_with_buffer, IpcError, IpcNode, Service, Subscriber, RECORDER_BUFFER,
};
use iceoryx2::prelude::ZeroCopySend;

/// The subscriber buffer of the services that carry a message now and then (logs, payload
/// estimates, the bus's 10 Hz status), where the loop's 2048 would only hold memory.
const SPARSE_BUFFER: usize = 256;

/// One channel of the recording.
#[derive(Debug, Clone, Copy)]
pub struct Channel {
    /// The channel's topic (`/rig/sensor`): the service's topic, or the recorder's own.
    pub topic: &'static str,
    /// The name of its jsonschema (`rig.SensorSample`, `foxglove.Log`).
    pub schema_name: &'static str,
    /// The service whose messages it records (its name in the service table), and the
    /// subscriber buffer the recorder holds for it (messages); None for the recorder's own
    /// channels.
    pub service: Option<(&'static str, usize)>,
    schema: fn() -> String,
}

impl Channel {
    /// The jsonschema of its messages: every field required, nothing else allowed, the enum
    /// codes named.
    pub fn schema(&self) -> String {
        (self.schema)()
    }
}

macro_rules! channel_topic {
    ($svc:ident;) => {
        services::$svc.topic
    };
    ($svc:ident; $topic:literal) => {
        $topic
    };
    (; $topic:literal) => {
        $topic
    };
}

macro_rules! channel_service {
    () => {
        None
    };
    ($svc:ident, $buffer:expr) => {
        Some((services::$svc.name, $buffer))
    };
}

macro_rules! channel_schema {
    ($record:ty; $title:literal;) => {
        || flat_schema::<$record>($title)
    };
    ($record:ty; ; $json:expr) => {
        || String::from($json)
    };
}

/// The table: one row per channel, in the order the recorder declares them (so the channel
/// and schema ids of a recording stay as they were). A row reads
/// `ID: RecordType, "schema name" = flat("Title") | json(TEXT),` then
/// `from SERVICE(buffer) [at "/topic"]` for a recorded service or `own "/topic"` for the
/// recorder's own. It defines the channel constant `ID`, its topic `topics::ID`, and the
/// topic of its [`Recorded`] type; [`CHANNELS`] lists them and [`subscribe`] opens the
/// services.
macro_rules! channel_table {
    ($(
        $(#[$doc:meta])*
        $id:ident: $record:ty, $schema_name:literal =
            $(flat($title:literal))? $(json($json:expr))?,
            $(from $svc:ident($buffer:expr) $(at $at:literal)?)? $(own $own:literal)?;
    )*) => {
        $(
            $(#[$doc])*
            pub const $id: Channel = Channel {
                topic: channel_topic!($($svc)?; $($($at)?)? $($own)?),
                schema_name: $schema_name,
                service: channel_service!($($svc, $buffer)?),
                schema: channel_schema!($record; $($title)?; $($json)?),
            };
        )*

        /// Every channel of the recording, in the order they are declared.
        pub const CHANNELS: &[Channel] = &[$($id),*];

        /// The recording's topics, one per channel of [`CHANNELS`].
        pub mod topics {
            $(
                $(#[$doc])*
                pub const $id: &str = super::$id.topic;
            )*
        }

        $(impl Recorded for $record {
            const TOPIC: &'static str = $id.topic;
        })*

        /// Opens a subscriber of every recorded service, with its buffer, in the table's
        /// order (the order they are drained in). Not real-time.
        pub fn subscribe(node: &IpcNode) -> Result<Vec<Box<dyn Tap>>, IpcError> {
            Ok(vec![$($(
                Box::new(Subscription {
                    sub: subscriber_with_buffer(node, services::$svc, $buffer)?,
                    topic: $id.topic,
                    service: services::$svc,
                }) as Box<dyn Tap>,
            )?)*])
        }
    };
}

channel_table! {
    /// The loop's samples, at their conversion instant.
    SENSOR: SensorSample, "rig.SensorSample" = flat("SensorSample"),
        from SENSOR(RECORDER_BUFFER);
    /// Every estimator instance's commands, at their publication.
    COMMAND: ControlCommand, "rig.ControlCommand" = flat("ControlCommand"),
        from COMMAND(RECORDER_BUFFER);
    /// What actuator-proc applied, at the DAC write.
    ACTUATOR: ActuatorStatus, "rig.ActuatorStatus" = flat("ActuatorStatus"),
        from ACTUATOR(RECORDER_BUFFER);
    /// The supervisor's published state, at its publication.
    STATE: SupervisorState, "rig.SupervisorState" = flat("SupervisorState"),
        from SUPERVISOR_STATE(RECORDER_BUFFER);
    /// Every process's heartbeats.
    HEARTBEAT: Heartbeat, "rig.Heartbeat" = flat("Heartbeat"),
        from HEARTBEAT(RECORDER_BUFFER);
    /// The simulated rig's truth (evaluation only).
    TRUTH: SimTruth, "rig.SimTruth" = flat("SimTruth"),
        from SIM_TRUTH(RECORDER_BUFFER);
    /// The supervisor's events, the kind by name ([`EventRecord`]).
    EVENT: EventRecord, "rig.SupervisorEvent" = flat("SupervisorEvent"),
        from SUPERVISOR_EVENT(RECORDER_BUFFER);
    /// A hole in a sequence: `{topic, after_seq, next_seq, missing}`.
    GAP: GapRecord, "rig.Gap" = flat("Gap"),
        own "/rig/recorder/gap";
    /// The processes' own warnings and errors, and the supervisor's events, as `foxglove.Log`
    /// for Foxglove's Log panel.
    LOG: FoxgloveLog, "foxglove.Log" = json(FOXGLOVE_LOG_SCHEMA),
        from PROCESS_LOG(SPARSE_BUFFER) at "/rig/log";
    /// The online identification's payload estimates.
    PAYLOAD: PayloadEstimate, "rig.PayloadEstimate" = flat("PayloadEstimate"),
        from PAYLOAD(SPARSE_BUFFER);
    /// The EtherCAT segment's status, 10 Hz from ethercat-io (silent with `io = "sim"`).
    BUS: BusStatus, "rig.BusStatus" = flat("BusStatus"),
        from HW_BUS(SPARSE_BUFFER);
    /// The recorder's final counts, the file's last message.
    SUMMARY: RecorderSummary, "rig.RecorderSummary" = flat("RecorderSummary"),
        own "/rig/recorder/summary";
}

/// The services of the deployment the recorder does not record, each with the reason: what
/// they carry is in the recording by another channel, or is no loop data.
pub const NOT_RECORDED: &[(&str, &str)] = &[
    (
        services::HW_RAW.name,
        "the DAQ's registers: every one that becomes data is in its sample (raw counts and SI)",
    ),
    (
        services::HW_DAC.name,
        "the DAC register: its value, source and sample are in the actuator status",
    ),
    (
        services::HW_LATCH.name,
        "the DAQ's conversion trigger: carries an instant only, counted in sensor-proc's heartbeat",
    ),
    (
        services::HW_EXCHANGE.name,
        "one message per bus exchange, for the latency benchmark; the bus status counts them",
    ),
    (
        services::SIM_COMMAND.name,
        "commands to the simulated rig: the supervisor's events record the operator's, the truth their effect",
    ),
    (
        services::LIVE_VIEW.name,
        "the recorder's own count of its live view's clients, for `rig status`: no loop data",
    ),
    (
        services::OPERATOR.name,
        "request-response, no samples: the supervisor's events record what it did with each",
    ),
];

/// Declares every channel of [`CHANNELS`] on the recording, in the table's order.
pub fn declare(rec: &mut RecordingWriter) -> Result<()> {
    for c in CHANNELS {
        rec.channel(c.topic, c.schema_name, &c.schema())?;
    }
    Ok(())
}

/// Holes in a sequence that should increase by one (the samples' `seq`, the actuator's).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqTracker {
    /// The highest sequence number seen.
    pub last: Option<u64>,
    /// Holes seen.
    pub gaps: u64,
    /// Numbers missing in them, in all.
    pub missing: u64,
}

impl SeqTracker {
    /// Takes `seq` in; `(last before the hole, seq)` when it skips numbers. A number at or
    /// below the highest seen (a repeat, a late one) is no hole.
    pub fn see(&mut self, seq: u64) -> Option<(u64, u64)> {
        let gap = match self.last {
            Some(last) if seq > last + 1 => {
                self.gaps += 1;
                self.missing += seq - last - 1;
                Some((last, seq))
            }
            _ => None,
        };
        if self.last.is_none_or(|l| seq > l) {
            self.last = Some(seq);
        }
        gap
    }
}

/// What the subscriptions write into: the recording, the sequences watched for holes, the
/// loop's own count of missed periods, and the run's wall-clock anchor for the log lines.
pub struct Sink {
    /// The recording.
    pub writer: RecordingWriter,
    /// What ran (its anchor dates the `foxglove.Log` lines); None without `--run-info`.
    pub run: Option<RunInfo>,
    /// The samples' sequence.
    pub samples: SeqTracker,
    /// The actuator statuses' sequence (keep-alive writes, seq 0, left out).
    pub actuator: SeqTracker,
    /// The periods sensor-proc itself reported missed, from its newest heartbeat: holes that
    /// are the loop's, not the recorder's.
    pub sensor_missed_periods: u64,
}

impl Sink {
    /// A sink writing into `writer`.
    pub fn new(writer: RecordingWriter, run: Option<RunInfo>) -> Self {
        Sink {
            writer,
            run,
            samples: SeqTracker::default(),
            actuator: SeqTracker::default(),
            sensor_missed_periods: 0,
        }
    }

    /// The counts so far, as the summary records them.
    pub fn summary(&self) -> RecorderSummary {
        RecorderSummary {
            records_written: self.writer.written,
            write_errors: self.writer.write_errors,
            sample_gaps: self.samples.gaps,
            samples_missing: self.samples.missing,
            sensor_missed_periods: self.sensor_missed_periods,
            actuator_gaps: self.actuator.gaps,
            actuator_missing: self.actuator.missing,
        }
    }

    /// A hole of `(after, next)` in `topic`'s sequence, annotated at `t_ns`.
    fn gap(&mut self, topic: &str, t_ns: u64, (after_seq, next_seq): (u64, u64)) {
        self.writer.write(
            GAP.topic,
            t_ns,
            &GapRecord {
                topic: topic.into(),
                after_seq,
                next_seq,
                missing: next_seq - after_seq - 1,
            },
        );
    }

    /// A `foxglove.Log` line at `t_ns` (CLOCK_MONOTONIC), dated on the wall clock by the run's
    /// anchor.
    fn log(&mut self, t_ns: u64, level: u8, message: &str, name: String, file: &str, line: u32) {
        let log = FoxgloveLog {
            timestamp: FoxgloveTime::of(t_ns, self.run.as_ref()),
            level,
            message: message.into(),
            name,
            file: file.into(),
            line,
        };
        self.writer.write(LOG.topic, t_ns, &log);
    }
}

/// A message of a recorded service, as the recorder records it on its channel `topic`.
pub trait Record: ZeroCopySend + Debug + Copy + 'static {
    /// Writes it (and what it implies: a gap annotation, a log line) into `sink`.
    fn record(&self, topic: &'static str, sink: &mut Sink);
}

impl Record for SensorSample {
    fn record(&self, topic: &'static str, sink: &mut Sink) {
        if let Some(gap) = sink.samples.see(self.seq) {
            sink.gap(topic, self.t_sample_ns, gap);
        }
        sink.writer.write(topic, self.t_sample_ns, self);
    }
}

impl Record for ControlCommand {
    fn record(&self, topic: &'static str, sink: &mut Sink) {
        sink.writer.write(topic, self.t_published_ns, self);
    }
}

impl Record for ActuatorStatus {
    fn record(&self, topic: &'static str, sink: &mut Sink) {
        // seq 0 is a keep-alive write that answers no sample: no part of the sequence.
        if self.seq != 0 {
            if let Some(gap) = sink.actuator.see(self.seq) {
                sink.gap(topic, self.t_dac_written_ns, gap);
            }
        }
        sink.writer.write(topic, self.t_dac_written_ns, self);
    }
}

impl Record for SupervisorState {
    fn record(&self, topic: &'static str, sink: &mut Sink) {
        sink.writer.write(topic, self.t_published_ns, self);
    }
}

impl Record for Heartbeat {
    fn record(&self, topic: &'static str, sink: &mut Sink) {
        if self.kind() == Some(ProcessKind::Sensor) {
            sink.sensor_missed_periods = self.missed;
        }
        sink.writer.write(topic, self.t_ns, self);
    }
}

impl Record for SimTruth {
    fn record(&self, topic: &'static str, sink: &mut Sink) {
        sink.writer.write(topic, self.t_ns, self);
    }
}

impl Record for SupervisorEvent {
    fn record(&self, topic: &'static str, sink: &mut Sink) {
        let event = EventRecord {
            t_ns: self.t_ns,
            kind: self.kind_name().into(),
            text: self.text().into(),
        };
        sink.writer.write(topic, self.t_ns, &event);
        let failure = EventKind::try_from(self.kind).is_ok_and(EventKind::is_failure);
        let level = if failure {
            LogLevel::Warning
        } else {
            LogLevel::Info
        };
        let (text, kind) = (self.text(), self.kind_name());
        sink.log(self.t_ns, level as u8, text, "supervisor".into(), kind, 0);
    }
}

impl Record for ProcessLog {
    fn record(&self, _topic: &'static str, sink: &mut Sink) {
        // The level's code as it came ([`LogLevel`] has foxglove.LogLevel's codes).
        let name = self.process_name();
        sink.log(
            self.t_ns,
            self.level as u8,
            self.text(),
            name,
            self.source(),
            self.line,
        );
    }
}

impl Record for PayloadEstimate {
    fn record(&self, topic: &'static str, sink: &mut Sink) {
        sink.writer.write(topic, self.t_ns, self);
    }
}

impl Record for BusStatus {
    fn record(&self, topic: &'static str, sink: &mut Sink) {
        sink.writer.write(topic, self.t_ns, self);
    }
}

/// One subscription of the recorder ([`subscribe`]).
pub trait Tap {
    /// Records every message waiting on it into `sink`, in arrival order. Not real-time.
    fn drain(&mut self, sink: &mut Sink);
    /// The name of the service it subscribes to.
    fn service(&self) -> &'static str;
}

/// A subscriber of one recorded service and the channel it records on.
struct Subscription<T: Record> {
    sub: Subscriber<T>,
    topic: &'static str,
    service: Service<T>,
}

impl<T: Record> Tap for Subscription<T> {
    fn drain(&mut self, sink: &mut Sink) {
        while let Ok(Some(m)) = self.sub.receive() {
            m.record(self.topic, sink);
        }
    }

    fn service(&self) -> &'static str {
        self.service.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every service of the deployment's table is recorded, or left out with a reason; none
    /// is both, none is recorded twice, and every topic is a channel of its own.
    #[test]
    fn every_service_is_recorded_or_left_out_with_a_reason() {
        let recorded: Vec<&str> = CHANNELS
            .iter()
            .filter_map(|c| c.service.map(|(s, _)| s))
            .collect();
        for s in flexdamp_runtime::ipc::services() {
            let left_out = NOT_RECORDED.iter().find(|(n, _)| *n == s.name);
            let n = recorded.iter().filter(|r| **r == s.name).count();
            match (n, left_out) {
                (1, None) => {}
                (0, Some((_, reason))) => assert!(!reason.is_empty(), "{}: no reason", s.name),
                _ => panic!(
                    "{}: recorded by {n} channels, left out: {}",
                    s.name,
                    left_out.is_some()
                ),
            }
        }
        for (name, _) in NOT_RECORDED {
            assert!(
                flexdamp_runtime::ipc::services()
                    .iter()
                    .any(|s| s.name == *name),
                "{name} is no service"
            );
        }
        let mut topics: Vec<&str> = CHANNELS.iter().map(|c| c.topic).collect();
        topics.sort_unstable();
        topics.dedup();
        assert_eq!(topics.len(), CHANNELS.len(), "a topic is declared twice");
    }

    /// A recorded service's channel is its service's topic; the log channel alone gathers two
    /// services under a topic of its own.
    #[test]
    fn channels_carry_their_services_topics() {
        for c in CHANNELS {
            let Some((name, buffer)) = c.service else {
                assert!(c.topic.starts_with("/rig/recorder/"), "{}", c.topic);
                continue;
            };
            assert!(
                buffer > 0 && buffer <= RECORDER_BUFFER,
                "{name}: buffer {buffer}"
            );
            if c.topic != LOG.topic {
                assert_eq!(c.topic, format!("/{name}"));
            }
        }
        assert_eq!(LOG.topic, "/rig/log");
    }

    /// The channels, their order and their schemas' names are those of the recordings made
    /// before the table (channel and schema ids 1–12 in this order).
    #[test]
    fn the_channels_are_the_recordings_of_before() {
        let got: Vec<(&str, &str)> = CHANNELS.iter().map(|c| (c.topic, c.schema_name)).collect();
        assert_eq!(
            got,
            [
                ("/rig/sensor", "rig.SensorSample"),
                ("/rig/command", "rig.ControlCommand"),
                ("/rig/actuator", "rig.ActuatorStatus"),
                ("/rig/supervisor/state", "rig.SupervisorState"),
                ("/rig/heartbeat", "rig.Heartbeat"),
                ("/rig/sim/truth", "rig.SimTruth"),
                ("/rig/supervisor/event", "rig.SupervisorEvent"),
                ("/rig/recorder/gap", "rig.Gap"),
                ("/rig/log", "foxglove.Log"),
                ("/rig/payload", "rig.PayloadEstimate"),
                ("/rig/hw/bus", "rig.BusStatus"),
                ("/rig/recorder/summary", "rig.RecorderSummary"),
            ]
        );
        assert_eq!(LOG.schema(), FOXGLOVE_LOG_SCHEMA);
        let gap: serde_json::Value = serde_json::from_str(&GAP.schema()).unwrap();
        assert_eq!(gap["title"], "Gap");
    }

    #[test]
    fn a_sequence_hole_is_counted_once_and_late_numbers_are_none() {
        let mut t = SeqTracker::default();
        assert_eq!(t.see(5), None);
        assert_eq!(t.see(6), None);
        assert_eq!(t.see(9), Some((6, 9)));
        assert_eq!(t.see(7), None);
        assert_eq!(t.see(10), None);
        assert_eq!((t.last, t.gaps, t.missing), (Some(10), 1, 2));
    }
}
