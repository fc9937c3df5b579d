//! The recording format: one MCAP file per run, JSON messages with a jsonschema per channel
//! (Foxglove and PlotJuggler open it), one topic per iceoryx2 service plus the recorder's own
//! annotations (sequence gaps, its summary). Both the writer (the `recorder` process) and the
//! reader (`rig plot`, `rig export`, the tests) live here, so the two cannot drift.
//!
//! Off the real-time path: this crate allocates and does file I/O freely.

use anyhow::{Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// The recording's topics.
pub mod topics {
    use flexdamp_runtime::ipc::topics as t;
    pub const SENSOR: &str = t::SENSOR;
    pub const COMMAND: &str = t::COMMAND;
    pub const ACTUATOR: &str = t::ACTUATOR;
    pub const STATE: &str = t::SUPERVISOR_STATE;
    pub const EVENT: &str = t::SUPERVISOR_EVENT;
    pub const HEARTBEAT: &str = t::HEARTBEAT;
    pub const TRUTH: &str = t::SIM_TRUTH;
    /// A hole in a sequence: `{topic, after_seq, next_seq, missing}`.
    pub const GAP: &str = "/rig/recorder/gap";
    /// The recorder's final counts.
    pub const SUMMARY: &str = "/rig/recorder/summary";
}

/// A jsonschema for a flat struct of numbers, from its serialized default: integer fields
/// serialize as integers and float fields as floats, so the schema follows the type itself.
pub fn flat_schema<T: Serialize + Default>(title: &str) -> String {
    let value = serde_json::to_value(T::default()).unwrap_or(serde_json::Value::Null);
    let mut props = serde_json::Map::new();
    if let serde_json::Value::Object(fields) = value {
        for (k, v) in fields {
            let ty = match v {
                serde_json::Value::Number(n) if n.is_f64() => "number",
                serde_json::Value::Number(_) => "integer",
                serde_json::Value::Bool(_) => "boolean",
                serde_json::Value::String(_) => "string",
                _ => "object",
            };
            props.insert(k, serde_json::json!({ "type": ty }));
        }
    }
    serde_json::json!({ "title": title, "type": "object", "properties": props }).to_string()
}

/// A jsonschema from explicit `(field, type)` pairs, for the messages that are not flat numbers.
pub fn schema(title: &str, fields: &[(&str, &str)]) -> String {
    let props: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|(k, t)| (k.to_string(), serde_json::json!({ "type": t })))
        .collect();
    serde_json::json!({ "title": title, "type": "object", "properties": props }).to_string()
}

/// Writes a recording. A message that cannot be written is counted, never dropped silently.
pub struct RecordingWriter {
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, u16>,
    sequence: u32,
    /// Messages written.
    pub written: u64,
    /// Messages that could not be serialized or written.
    pub write_errors: u64,
}

impl RecordingWriter {
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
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
        })
    }

    /// Declares a topic with its jsonschema.
    pub fn channel(&mut self, topic: &str, schema_name: &str, schema_json: &str) -> Result<()> {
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
    }

    /// Writes the summary section and closes the file.
    pub fn finish(mut self) -> Result<()> {
        self.writer.finish().context("finishing the MCAP file")?;
        Ok(())
    }
}

/// One message of a recording.
#[derive(Debug, Clone)]
pub struct Message {
    pub topic: String,
    pub log_time_ns: u64,
    pub value: serde_json::Value,
}

/// A whole recording in memory, in file order.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub messages: Vec<Message>,
    /// The file ended before its summary: its recorder was killed (what it had written to
    /// complete chunks is here; the rest went with it).
    pub truncated: bool,
}

impl Recording {
    /// Reads and parses an MCAP file written by the recorder (or any MCAP file with JSON
    /// messages; others are skipped).
    pub fn read(path: &Path) -> Result<Self> {
        Self::read_impl(path, false)
    }

    /// [`Recording::read`], but a file cut short (its recorder killed) gives the messages up
    /// to the cut, with `truncated` set, instead of an error.
    pub fn read_partial(path: &Path) -> Result<Self> {
        Self::read_impl(path, true)
    }

    fn read_impl(path: &Path, partial: bool) -> Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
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
        Ok(Recording {
            messages,
            truncated,
        })
    }

    /// The messages of one topic, in order.
    pub fn topic<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a Message> + 'a {
        self.messages.iter().filter(move |m| m.topic == topic)
    }

    /// When the first supervisor event whose text contains `needle` was recorded. The text is
    /// for people: this checks what a reader of the recording sees, and decides nothing.
    pub fn event_time(&self, needle: &str) -> Option<u64> {
        self.topic(topics::EVENT)
            .find(|m| m.value["text"].as_str().is_some_and(|t| t.contains(needle)))
            .map(|m| m.log_time_ns)
    }

    /// When the first supervisor event of that kind was recorded.
    pub fn event_time_of(&self, kind: flexdamp_msg::EventKind) -> Option<u64> {
        self.topic(topics::EVENT)
            .find(|m| m.value["kind"].as_str() == Some(kind.name()))
            .map(|m| m.log_time_ns)
    }

    /// When the supervisor first published a state for which `pred` holds.
    pub fn state_time(&self, pred: impl Fn(&serde_json::Value) -> bool) -> Option<u64> {
        self.topic(topics::STATE)
            .find(|m| pred(&m.value))
            .map(|m| m.log_time_ns)
    }

    /// Samples recorded before the shutdown began (which stops actuator-proc first) that no
    /// DAC write answered.
    pub fn samples_without_dac_write(&self) -> Vec<u64> {
        let t_end = self
            .event_time_of(flexdamp_msg::EventKind::Shutdown)
            .unwrap_or(u64::MAX);
        let answered: std::collections::BTreeSet<u64> = self
            .topic(topics::ACTUATOR)
            .map(|m| int(&m.value, "seq"))
            .collect();
        self.topic(topics::SENSOR)
            .filter(|m| m.log_time_ns < t_end)
            .map(|m| int(&m.value, "seq"))
            .filter(|s| !answered.contains(s))
            .collect()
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

/// A number field of a JSON message (NaN when absent).
pub fn num(v: &serde_json::Value, field: &str) -> f64 {
    v.get(field).and_then(|x| x.as_f64()).unwrap_or(f64::NAN)
}

/// An integer field of a JSON message (0 when absent).
pub fn int(v: &serde_json::Value, field: &str) -> u64 {
    v.get(field).and_then(|x| x.as_u64()).unwrap_or(0)
}
