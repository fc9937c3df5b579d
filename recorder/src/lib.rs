//! The recording format: one MCAP file per run, JSON messages with a jsonschema per channel
//! (Foxglove and PlotJuggler open it), one topic per iceoryx2 service plus the recorder's own
//! annotations (sequence gaps, its summary). Both the writer (the `recorder` process) and the
//! reader (`rig plot`, `rig export`, the tests) live here, so the two cannot drift.
//!
//! Off the real-time path: this crate allocates and does file I/O freely.

#![warn(missing_docs)]

use anyhow::{Context, Result};
use serde::{Deserialize as _, Serialize};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

pub mod channels;
pub mod live;
pub mod run;

pub use run::{recordings_of, Part, RecorderRestart, Restart};

pub use channels::topics;

/// The `foxglove.Log` message (github.com/foxglove/schemas), JSON-encoded.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FoxgloveLog {
    /// When it was logged, on the wall clock (the run's anchor).
    pub timestamp: FoxgloveTime,
    /// 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL.
    pub level: u8,
    /// The log line's text.
    pub message: String,
    /// Who logged it.
    pub name: String,
    /// Where it was logged: the module path (a process's warning) or the event's kind (the
    /// supervisor's).
    pub file: String,
    /// The source line (0: unknown).
    pub line: u32,
}

/// A supervisor event as recorded on [`topics::EVENT`]: the kind by name.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventRecord {
    /// When it happened (ns, CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// [`flexdamp_msg::EventKind::name`].
    pub kind: String,
    /// The event's text, for people.
    pub text: String,
}

/// A hole in a sequence, as recorded on [`topics::GAP`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GapRecord {
    /// The topic whose sequence has the hole.
    pub topic: String,
    /// The last sequence number before the hole.
    pub after_seq: u64,
    /// The first after it.
    pub next_seq: u64,
    /// Numbers missing in it (`next_seq − after_seq − 1`).
    pub missing: u64,
}

/// The recorder's final counts, the last message on [`topics::SUMMARY`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderSummary {
    /// Messages written to the file, the summary excepted.
    pub records_written: u64,
    /// Messages that could not be serialized or written.
    pub write_errors: u64,
    /// Holes in the samples' sequence.
    pub sample_gaps: u64,
    /// Samples missing in those holes.
    pub samples_missing: u64,
    /// Periods sensor-proc itself reported missed (its last heartbeat): holes that are the
    /// loop's, not the recorder's.
    pub sensor_missed_periods: u64,
    /// Holes in the actuator statuses' sequence (keep-alive writes left out).
    pub actuator_gaps: u64,
    /// Statuses missing in those holes.
    pub actuator_missing: u64,
}

/// A message type of the recording: the topic it is recorded on (from the channel table,
/// [`channels`]). [`Recording::decoded`] reads a topic back into its type, so that the writer
/// and every reader share one struct.
pub trait Recorded: serde::de::DeserializeOwned {
    /// The topic its messages are recorded on.
    const TOPIC: &'static str;
}

/// `foxglove.Time`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FoxgloveTime {
    /// Seconds since the Unix epoch (UTC).
    pub sec: u64,
    /// Nanoseconds within the second.
    pub nsec: u32,
}

impl FoxgloveTime {
    /// The wall-clock time of a CLOCK_MONOTONIC instant, by the run's anchor (or the
    /// monotonic time itself when there is none).
    pub fn of(t_monotonic_ns: u64, anchor: Option<&RunInfo>) -> Self {
        let ns = anchor.map_or(t_monotonic_ns, |r| r.wall_ns(t_monotonic_ns));
        FoxgloveTime {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// The `foxglove.Log` jsonschema, as the foxglove/schemas repository publishes it, with every
/// field required and no other allowed, as for the rig's own channels.
pub const FOXGLOVE_LOG_SCHEMA: &str = r#"{"title":"foxglove.Log","description":"A log message","type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"description":"Timestamp of log message"},"level":{"title":"foxglove.LogLevel","description":"Log level","oneOf":[{"title":"UNKNOWN","const":0},{"title":"DEBUG","const":1},{"title":"INFO","const":2},{"title":"WARNING","const":3},{"title":"ERROR","const":4},{"title":"FATAL","const":5}]},"message":{"type":"string","description":"Log message"},"name":{"type":"string","description":"Process or node name"},"file":{"type":"string","description":"Filename"},"line":{"type":"integer","minimum":0,"description":"Line number in the file"}},"required":["timestamp","level","message","name","file","line"],"additionalProperties":false}"#;

/// A jsonschema for a flat struct of numbers, from its serialized default: integer fields
/// serialize as integers and float fields as floats, so the schema follows the type itself.
/// Every field is `required` and no other is allowed; the wire codes of an enum field are
/// listed (`enum`) and named (`description`) from the enum itself ([`wire_enums`]).
pub fn flat_schema<T: Serialize + Default>(title: &str) -> String {
    let value = serde_json::to_value(T::default()).unwrap_or(serde_json::Value::Null);
    let mut fields = Vec::new();
    if let serde_json::Value::Object(o) = value {
        for (k, v) in o {
            let ty = match v {
                serde_json::Value::Number(n) if n.is_f64() => "number",
                serde_json::Value::Number(_) => "integer",
                serde_json::Value::Bool(_) => "boolean",
                serde_json::Value::String(_) => "string",
                _ => "object",
            };
            fields.push((k, ty));
        }
    }
    let fields: Vec<(&str, &str)> = fields.iter().map(|(k, t)| (k.as_str(), *t)).collect();
    schema(title, &fields)
}

/// A jsonschema from `(field, type)` pairs: every field required, no other allowed, and the
/// enum fields of [`wire_enums`] described.
pub fn schema(title: &str, fields: &[(&str, &str)]) -> String {
    let enums = wire_enums(title);
    let props: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|(k, t)| {
            let mut p = serde_json::json!({ "type": t });
            if let Some((_, name, codes)) = enums.iter().find(|(f, _, _)| f == k) {
                p["enum"] = codes.iter().map(|(c, _)| *c).collect::<Vec<u32>>().into();
                let named: Vec<String> = codes.iter().map(|(c, n)| format!("{c} = {n}")).collect();
                p["description"] = format!("{name}: {}", named.join(", ")).into();
            }
            (k.to_string(), p)
        })
        .collect();
    let required: Vec<&str> = fields.iter().map(|(k, _)| *k).collect();
    serde_json::json!({
        "title": title,
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": false,
    })
    .to_string()
}

/// One enum-coded field: (field, the enum's name, [(wire code, name)]).
pub type WireEnum = (&'static str, &'static str, Vec<(u32, &'static str)>);

/// The enum-coded fields of each recorded message, from the enums of `flexdamp_msg` (so a new
/// variant is described without touching this).
pub fn wire_enums(title: &str) -> Vec<WireEnum> {
    use flexdamp_msg::{ControlLaw, ProcessKind, RigMode, Source};
    let modes = || -> Vec<(u32, &'static str)> {
        RigMode::ALL.iter().map(|m| (*m as u32, m.name())).collect()
    };
    match title {
        "ControlCommand" => vec![(
            "law",
            "ControlLaw",
            [ControlLaw::Pd, ControlLaw::Damping]
                .iter()
                .map(|l| (*l as u32, l.name()))
                .collect(),
        )],
        "ActuatorStatus" => vec![(
            "source",
            "Source",
            Source::ALL.iter().map(|s| (*s as u32, s.name())).collect(),
        )],
        "SupervisorState" => vec![
            ("mode", "RigMode", modes()),
            ("next_mode", "RigMode", modes()),
        ],
        "Heartbeat" => {
            let mut kinds: Vec<(u32, &'static str)> = ProcessKind::LAUNCH_ORDER
                .iter()
                .map(|k| (*k as u32, k.name()))
                .collect();
            kinds.sort();
            vec![
                ("process", "ProcessKind", kinds),
                ("mode", "RigMode (estimator-proc's; others 0)", modes()),
            ]
        }
        _ => Vec::new(),
    }
}

/// The name of the MCAP metadata record that says what ran.
pub const RUN_METADATA: &str = "run";

pub use flexdamp_msg::run::RunInfo;

/// [`RunInfo`] as the MCAP metadata record [`RUN_METADATA`]: each field as text, the whole
/// as JSON under `json`.
fn run_metadata(info: &RunInfo) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("controller".into(), info.controller.clone());
    m.insert("instance".into(), info.instance.to_string());
    m.insert("added_mass_g".into(), info.added_mass_g.to_string());
    m.insert("deployment_prefix".into(), info.deployment_prefix.clone());
    m.insert("sample_rate_hz".into(), info.sample_rate_hz.to_string());
    m.insert("version".into(), info.version.clone());
    m.insert(
        "started_unix_s".into(),
        format!("{:.6}", info.started_unix_s),
    );
    m.insert(
        "started_monotonic_ns".into(),
        info.started_monotonic_ns.to_string(),
    );
    m.insert(
        "json".into(),
        serde_json::to_string(info).unwrap_or_default(),
    );
    m
}

/// How often the open chunk is closed and written out: a recorder killed loses at most what
/// it received since (without it, a kill lost the whole open chunk, 1 MiB of JSON before
/// compression: a recorder killed 1.5 s after its start had left no sample in its file).
pub const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// Writes a recording. A message that cannot be written is counted, never dropped silently.
pub struct RecordingWriter {
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, u16>,
    sequence: u32,
    /// Messages written.
    pub written: u64,
    /// Messages that could not be serialized or written.
    pub write_errors: u64,
    /// The live view, fed the same channels and messages.
    live: Option<live::LiveView>,
    /// The wall-clock anchor of the log times, for the live view.
    anchor: Option<RunInfo>,
    /// When the open chunk was last written out.
    flushed: std::time::Instant,
}

impl RecordingWriter {
    /// Creates the MCAP file at `path` (LZ4-compressed chunks), with no channel yet.
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .profile("")
            .library("rig recorder")
            .create(BufWriter::new(file))
            .with_context(|| format!("starting the MCAP file {}", path.display()))?;
        Ok(RecordingWriter {
            writer,
            channels: BTreeMap::new(),
            sequence: 0,
            written: 0,
            write_errors: 0,
            live: None,
            anchor: None,
            flushed: std::time::Instant::now(),
        })
    }

    /// Serves every channel declared from now on live, too.
    pub fn serve_live(&mut self, view: live::LiveView) {
        self.live = Some(view);
    }

    /// What the live view has done, when it runs.
    pub fn live_stats(&self) -> Option<live::LiveStats> {
        self.live.as_ref().map(live::LiveView::stats)
    }

    /// Declares a topic with its jsonschema (on the live view too, when it runs).
    pub fn channel(&mut self, topic: &str, schema_name: &str, schema_json: &str) -> Result<()> {
        if let Some(v) = &mut self.live {
            v.channel(topic, schema_name, schema_json)?;
        }
        let schema = self
            .writer
            .add_schema(schema_name, "jsonschema", schema_json.as_bytes())
            .with_context(|| format!("adding the schema of {topic}"))?;
        let id = self
            .writer
            .add_channel(schema, topic, "json", &BTreeMap::new())
            .with_context(|| format!("adding the channel {topic}"))?;
        self.channels.insert(topic.to_string(), id);
        Ok(())
    }

    /// Writes one message on `topic` at `log_time_ns` (CLOCK_MONOTONIC).
    pub fn write<T: Serialize>(&mut self, topic: &str, log_time_ns: u64, msg: &T) {
        let Some(&channel_id) = self.channels.get(topic) else {
            self.write_errors += 1;
            return;
        };
        let Ok(data) = serde_json::to_vec(msg) else {
            self.write_errors += 1;
            return;
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        match self.writer.write_to_known_channel(&header, &data) {
            Ok(()) => self.written += 1,
            Err(_) => self.write_errors += 1,
        }
        if self.flushed.elapsed() >= FLUSH_EVERY {
            self.flushed = std::time::Instant::now();
            if self.writer.flush().is_err() {
                self.write_errors += 1;
            }
        }
        if let Some(v) = &mut self.live {
            let wall = match &self.anchor {
                Some(r) => r.wall_ns(log_time_ns),
                None => std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos() as u64),
            };
            v.log(topic, wall, &data);
        }
    }

    /// Records what ran, as the metadata record [`RUN_METADATA`]; written at the start, so a
    /// recording cut short still says it.
    pub fn run_info(&mut self, info: &RunInfo) -> Result<()> {
        self.anchor = Some(info.clone());
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: RUN_METADATA.into(),
                metadata: run_metadata(info),
            })
            .context("writing the run's metadata")
    }

    /// Records what this recorder was told of the run's previous one, as the metadata record
    /// [`run::RESTART_METADATA`]: a restart, and why, that every reader of the run can tell.
    pub fn restart_info(&mut self, info: &RecorderRestart) -> Result<()> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: run::RESTART_METADATA.into(),
                metadata: info.to_metadata(),
            })
            .context("writing the restart's metadata")
    }

    /// Attaches a file (the run's configuration, say) under its file name.
    pub fn attach_file(&mut self, path: &Path, media_type: &str, log_time_ns: u64) -> Result<()> {
        let data = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        self.writer
            .attach(&mcap::Attachment {
                log_time: log_time_ns,
                create_time: log_time_ns,
                name,
                media_type: media_type.into(),
                data: std::borrow::Cow::Owned(data),
            })
            .with_context(|| format!("attaching {}", path.display()))
    }

    /// Writes the summary section and closes the file.
    pub fn finish(mut self) -> Result<()> {
        self.writer.finish().context("finishing the MCAP file")?;
        Ok(())
    }
}

/// The first metadata record `name` of an MCAP file, if it has one whose `json` parses (the
/// records before a cut are read; what follows it is not needed).
fn metadata_of<T: serde::de::DeserializeOwned>(bytes: &[u8], name: &str) -> Option<T> {
    let reader = mcap::read::LinearReader::new(bytes).ok()?;
    for record in reader {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == name => {
                return m
                    .metadata
                    .get("json")
                    .and_then(|j| serde_json::from_str(j).ok());
            }
            Ok(_) => {}
            Err(_) => return None,
        }
    }
    None
}

/// One message of a recording.
#[derive(Debug, Clone)]
pub struct Message {
    /// Its channel's topic.
    pub topic: String,
    /// Its log time (ns, CLOCK_MONOTONIC: the message's own stamp).
    pub log_time_ns: u64,
    /// The message, as the JSON it was recorded as.
    pub value: serde_json::Value,
}

/// The eight bytes every MCAP file begins (and ends) with: 0x89, "MCAP0", CR, LF.
pub const MCAP_MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// A whole recording in memory, in file order: one file, or a run folder's files in the
/// order their recorders wrote them ([`run`]).
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// Every JSON message, in file order.
    pub messages: Vec<Message>,
    /// A file ended before its summary: its recorder was killed (what it had written to
    /// complete chunks is here; the rest went with it). [`Recording::parts`] says which.
    pub truncated: bool,
    /// The files read, in order (one for a file).
    pub parts: Vec<Part>,
    /// The recorder's restarts between them, with the hole each left and why.
    pub restarts: Vec<Restart>,
    /// What ran, from the metadata record [`RUN_METADATA`]; None in a recording without it.
    pub run: Option<RunInfo>,
    /// The names of the attached files, from the summary (empty when the file was cut short).
    pub attachments: Vec<String>,
    /// Each chunk's compression, from the summary ("" for none).
    pub chunk_compression: Vec<String>,
    /// Each channel's schema (topic → the schema's text), from the summary.
    pub schemas: BTreeMap<String, String>,
}

impl Recording {
    /// Reads and parses an MCAP file written by the recorder (or any MCAP file with JSON
    /// messages; others are skipped), or a run folder's files as one run ([`run`]: every
    /// file but the last may be cut short, a restart followed it).
    pub fn read(path: &Path) -> Result<Self> {
        Self::read_impl(path, false)
    }

    /// [`Recording::read`], but a file cut short (its recorder killed) gives the messages up
    /// to the cut, with `truncated` set, instead of an error; the last file of a run folder
    /// too.
    pub fn read_partial(path: &Path) -> Result<Self> {
        Self::read_impl(path, true)
    }

    fn read_impl(path: &Path, partial: bool) -> Result<Self> {
        if path.is_dir() {
            return run::read_run(path, partial);
        }
        Self::read_file(path, partial)
    }

    fn read_file(path: &Path, partial: bool) -> Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        // Refused before anything is parsed: without this, a text file read "partially" came
        // back as a recording cut short with no message in it.
        if !bytes.starts_with(MCAP_MAGIC) {
            let found: String = bytes
                .iter()
                .take(MCAP_MAGIC.len())
                .map(|b| format!("{b:02x}"))
                .collect::<Vec<_>>()
                .join(" ");
            anyhow::bail!(
                "{} is not an MCAP recording: it does not begin with the MCAP magic \
                 (89 4d 43 41 50 30 0d 0a) but with {} ({} bytes in all)",
                path.display(),
                if found.is_empty() {
                    "nothing".to_string()
                } else {
                    found
                },
                bytes.len()
            );
        }
        let stream = mcap::MessageStream::new(&bytes)
            .with_context(|| format!("{} is not an MCAP file", path.display()))?;
        let mut messages = Vec::new();
        let mut truncated = false;
        for m in stream {
            let m = match m {
                Ok(m) => m,
                Err(_) if partial => {
                    truncated = true;
                    break;
                }
                Err(e) => {
                    return Err(anyhow::Error::from(e)
                        .context(format!("reading a message of {}", path.display())))
                }
            };
            if m.channel.message_encoding != "json" {
                continue;
            }
            let value = serde_json::from_slice(&m.data).with_context(|| {
                format!(
                    "a message on {} of {} is not JSON",
                    m.channel.topic,
                    path.display()
                )
            })?;
            messages.push(Message {
                topic: m.channel.topic.clone(),
                log_time_ns: m.log_time,
                value,
            });
        }
        let summary = mcap::Summary::read(&bytes).ok().flatten();
        Ok(Recording {
            parts: vec![Part {
                file: path.to_path_buf(),
                messages: messages.len(),
                truncated,
                duplicates: 0,
                restart: metadata_of(&bytes, run::RESTART_METADATA),
            }],
            restarts: Vec::new(),
            messages,
            truncated,
            run: metadata_of(&bytes, RUN_METADATA),
            attachments: summary
                .as_ref()
                .map(|s| {
                    s.attachment_indexes
                        .iter()
                        .map(|a| a.name.clone())
                        .collect()
                })
                .unwrap_or_default(),
            chunk_compression: summary
                .as_ref()
                .map(|s| {
                    s.chunk_indexes
                        .iter()
                        .map(|c| c.compression.clone())
                        .collect()
                })
                .unwrap_or_default(),
            schemas: summary
                .as_ref()
                .map(|s| {
                    s.channels
                        .values()
                        .filter_map(|c| {
                            let schema = c.schema.as_ref()?;
                            Some((
                                c.topic.clone(),
                                String::from_utf8_lossy(&schema.data).into_owned(),
                            ))
                        })
                        .collect()
                })
                .unwrap_or_default(),
        })
    }

    /// The messages of one topic, in order.
    pub fn topic<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a Message> + 'a {
        self.messages.iter().filter(move |m| m.topic == topic)
    }

    /// The messages of `T`'s topic decoded into `T`, with their log times, in order. A
    /// message that does not decode is an error naming the topic, its index and why.
    pub fn decoded<T: Recorded>(&self) -> Result<Vec<(u64, T)>> {
        self.topic(T::TOPIC)
            .enumerate()
            .map(|(i, m)| {
                T::deserialize(&m.value)
                    .map(|v| (m.log_time_ns, v))
                    .with_context(|| format!("{} message {i}: {}", T::TOPIC, m.value))
            })
            .collect()
    }

    /// [`Recording::decoded`] without the log times.
    pub fn all<T: Recorded>(&self) -> Result<Vec<T>> {
        Ok(self.decoded::<T>()?.into_iter().map(|(_, v)| v).collect())
    }

    /// The supervisor's events (those that decode).
    fn events(&self) -> impl Iterator<Item = (u64, EventRecord)> + '_ {
        self.topic(topics::EVENT).filter_map(|m| {
            EventRecord::deserialize(&m.value)
                .ok()
                .map(|e| (m.log_time_ns, e))
        })
    }

    /// When the first supervisor event whose text contains `needle` was recorded. The text is
    /// for people: this checks what a reader of the recording sees, and decides nothing.
    pub fn event_time(&self, needle: &str) -> Option<u64> {
        self.events()
            .find(|(_, e)| e.text.contains(needle))
            .map(|(t, _)| t)
    }

    /// When the first supervisor event of that kind was recorded.
    pub fn event_time_of(&self, kind: flexdamp_msg::EventKind) -> Option<u64> {
        self.events()
            .find(|(_, e)| e.kind == kind.name())
            .map(|(t, _)| t)
    }

    /// When the supervisor first published a state for which `pred` holds.
    pub fn state_time(&self, pred: impl Fn(&flexdamp_msg::SupervisorState) -> bool) -> Option<u64> {
        self.topic(topics::STATE)
            .filter_map(|m| {
                flexdamp_msg::SupervisorState::deserialize(&m.value)
                    .ok()
                    .map(|s| (m.log_time_ns, s))
            })
            .find(|(_, s)| pred(s))
            .map(|(t, _)| t)
    }

    /// Samples recorded before the shutdown began (which stops actuator-proc first) that no
    /// DAC write answered.
    pub fn samples_without_dac_write(&self) -> Result<Vec<u64>> {
        let t_end = self
            .event_time_of(flexdamp_msg::EventKind::Shutdown)
            .unwrap_or(u64::MAX);
        let answered: std::collections::BTreeSet<u64> = self
            .all::<flexdamp_msg::ActuatorStatus>()?
            .iter()
            .map(|a| a.seq)
            .collect();
        Ok(self
            .decoded::<flexdamp_msg::SensorSample>()?
            .into_iter()
            .filter(|(t, _)| *t < t_end)
            .map(|(_, s)| s.seq)
            .filter(|s| !answered.contains(s))
            .collect())
    }

    /// The topics present, with their message counts.
    pub fn topics(&self) -> BTreeMap<String, usize> {
        let mut out = BTreeMap::new();
        for m in &self.messages {
            *out.entry(m.topic.clone()).or_insert(0) += 1;
        }
        out
    }
}

#[cfg(test)]
mod schemas {
    #[test]
    fn every_field_is_required_nothing_else_allowed_and_enum_codes_are_named() {
        let v: serde_json::Value = serde_json::from_str(&super::flat_schema::<
            flexdamp_msg::SupervisorState,
        >("SupervisorState"))
        .unwrap();
        let props = v["properties"].as_object().unwrap();
        let required: Vec<&str> = v["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_str().unwrap())
            .collect();
        assert_eq!(required.len(), props.len());
        assert!(props.keys().all(|k| required.contains(&k.as_str())));
        assert_eq!(v["additionalProperties"], false);
        assert_eq!(
            v["properties"]["mode"]["enum"],
            serde_json::json!([0, 1, 2, 3])
        );
        let d = v["properties"]["mode"]["description"].as_str().unwrap();
        assert!(d.contains("0 = off") && d.contains("3 = safe_hold"), "{d}");
        let c: serde_json::Value = serde_json::from_str(&super::flat_schema::<
            flexdamp_msg::ControlCommand,
        >("ControlCommand"))
        .unwrap();
        let d = c["properties"]["law"]["description"].as_str().unwrap();
        assert!(d.starts_with("ControlLaw: 0 = pd, 1 = damping"), "{d}");
    }
}

#[cfg(test)]
mod not_a_recording {
    use super::Recording;

    #[test]
    fn text_empty_and_random_files_are_refused_with_the_bytes_found() {
        let dir = std::env::temp_dir().join(format!("rec-magic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cases: [(&str, Vec<u8>); 4] = [
            ("text.txt", b"time,value\n0,1\n".to_vec()),
            ("empty.mcap", Vec::new()),
            (
                "random.mcap",
                (0..4096u32)
                    .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
                    .collect(),
            ),
            ("short.mcap", b"\x89MCA".to_vec()),
        ];
        for (name, bytes) in cases {
            let path = dir.join(name);
            std::fs::write(&path, &bytes).unwrap();
            for partial in [false, true] {
                let err = Recording::read_impl(&path, partial)
                    .unwrap_err()
                    .to_string();
                assert!(err.contains("is not an MCAP recording"), "{name}: {err}");
                assert!(
                    err.contains(&format!("{} bytes in all", bytes.len())),
                    "{err}"
                );
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
