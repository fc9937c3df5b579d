//! A run folder as one recording. When the recorder dies mid-run the supervisor restarts it,
//! and the run's folder holds `recording.mcap`, `recording-1.mcap`, … — one file per recorder
//! incarnation. [`crate::Recording::read`] of the folder reads them in that order as one run:
//! - a message a restarted recorder was handed again (iceoryx2 gives a new subscriber the
//!   newest message of each service) and that an earlier file already holds — the same topic,
//!   log time and content — is left out, so nothing is counted twice;
//! - every restart is a [`Restart`]: the last sample before it and the first after, the
//!   samples neither file holds, and why (what the supervisor told the new recorder of the
//!   old one's end, [`RecorderRestart`], and whether the old file was cut short);
//! - a file cut short (its recorder killed) is read up to the cut: the part of it that had
//!   reached a complete chunk.

use crate::{Message, Recording};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The name of the MCAP metadata record a restarted recorder writes first.
pub const RESTART_METADATA: &str = "restart";

/// What a restarted recorder was told of the one before it (the supervisor's
/// `--previous-exit`), recorded as the metadata record [`RESTART_METADATA`] (each field as
/// text, and the whole as JSON under `json`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderRestart {
    /// How the run's previous recorder ended, as the supervisor saw it, e.g.
    /// `exited: signal: 9 (SIGKILL)` or `made no progress for 312 ms (no heartbeat): killed`.
    pub previous_exit: String,
    /// CLOCK_MONOTONIC when this recorder started (ns).
    pub started_ns: u64,
}

impl RecorderRestart {
    pub(crate) fn to_metadata(&self) -> std::collections::BTreeMap<String, String> {
        let mut m = std::collections::BTreeMap::new();
        m.insert("previous_exit".into(), self.previous_exit.clone());
        m.insert("started_ns".into(), self.started_ns.to_string());
        m.insert(
            "json".into(),
            serde_json::to_string(self).unwrap_or_default(),
        );
        m
    }
}

/// One file of a recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Part {
    pub file: PathBuf,
    /// Messages read from it (duplicates included).
    pub messages: usize,
    /// It ended before its summary (its recorder killed): read up to the cut.
    pub truncated: bool,
    /// Its messages that an earlier file of the run already holds, left out.
    pub duplicates: usize,
    /// What its recorder was told of the one before it, when it was a restart.
    pub restart: Option<RecorderRestart>,
}

/// A restart of the recorder between two files of a run: the hole in the samples, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Restart {
    /// The file before the restart and the one after (file names).
    pub before: String,
    pub after: String,
    /// Why the recorder of `before` stopped, as far as the run says.
    pub why: String,
    /// The last sample (`/rig/sensor`) the run holds before the restart, and the first after:
    /// sequence numbers and sample times (CLOCK_MONOTONIC ns).
    pub last_seq: Option<u64>,
    pub next_seq: Option<u64>,
    pub last_sample_ns: Option<u64>,
    pub next_sample_ns: Option<u64>,
    /// Samples in neither file (the loop made them; no recorder wrote them).
    pub samples_missing: u64,
}

impl Restart {
    /// The time between the last sample before and the first after (s).
    pub fn gap_s(&self) -> Option<f64> {
        match (self.last_sample_ns, self.next_sample_ns) {
            (Some(a), Some(b)) if b >= a => Some((b - a) as f64 * 1e-9),
            _ => None,
        }
    }

    /// One line for people.
    pub fn describe(&self) -> String {
        let hole = match (self.last_seq, self.next_seq, self.gap_s()) {
            (Some(a), Some(b), Some(g)) => format!(
                "samples {a} → {b}: {} missing over {g:.3} s",
                self.samples_missing
            ),
            _ => "no samples on one side of it".to_string(),
        };
        format!(
            "recorder restarted between {} and {}: {hole}; {}",
            self.before, self.after, self.why
        )
    }
}

/// The recordings of `path`: the file itself, or a run folder's `recording*.mcap` in the
/// order the recorder wrote them (`recording.mcap`, `recording-1.mcap`, `recording-2.mcap`,
/// …; other files are not recordings of the run).
pub fn recordings_of(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    if !path.is_dir() {
        bail!(
            "{}: no such recording or run folder (expected an .mcap file or a folder of them)",
            path.display()
        );
    }
    let mut files: Vec<(u64, PathBuf)> = Vec::new();
    for e in std::fs::read_dir(path).with_context(|| format!("reading {}", path.display()))? {
        let p = e?.path();
        let Some(name) = p.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some(stem) = name.strip_suffix(".mcap") else {
            continue;
        };
        let index = match stem.strip_prefix("recording") {
            Some("") => 0,
            Some(rest) => match rest.strip_prefix('-').and_then(|n| n.parse::<u64>().ok()) {
                Some(n) => n,
                None => continue,
            },
            None => continue,
        };
        files.push((index, p));
    }
    files.sort();
    if files.is_empty() {
        bail!(
            "{}: no recording in it (expected recording.mcap, recording-1.mcap, …)",
            path.display()
        );
    }
    Ok(files.into_iter().map(|(_, p)| p).collect())
}

fn file_name(p: &Path) -> String {
    p.file_name().map_or_else(
        || p.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// The sample numbers and times of `messages` (those that decode), in order.
fn samples(messages: &[Message]) -> impl Iterator<Item = (u64, u64)> + '_ {
    messages
        .iter()
        .filter(|m| m.topic == crate::topics::SENSOR)
        .filter_map(|m| {
            flexdamp_msg::SensorSample::deserialize(&m.value)
                .ok()
                .map(|s| (s.seq, s.t_sample_ns))
        })
}

/// Why the recorder of `before` stopped, from what `after`'s recorder was told and whether
/// `before` was closed.
fn why(before: &Part, after: &Part) -> String {
    let name = file_name(&before.file);
    let file = if before.truncated {
        format!(
            "{name} was cut short there (what its recorder had not yet written as a complete \
             chunk went with it)"
        )
    } else {
        format!("{name} was closed")
    };
    match &after.restart {
        Some(r) => format!("its recorder {}; {file}", r.previous_exit),
        None if before.truncated => {
            format!("its recorder stopped without closing its file (killed or crashed); {file}")
        }
        None => format!("its recorder stopped; {file}"),
    }
}

/// Reads the run folder `dir` as one recording (see the module). Every file but the last may
/// be cut short (a restart followed it); the last must be whole unless `partial`.
pub(crate) fn read_run(dir: &Path, partial: bool) -> Result<Recording> {
    let files = recordings_of(dir)?;
    let n = files.len();
    let mut out = Recording::default();
    // (topic, log time) → indices in out.messages: what earlier files hold.
    let mut held: HashMap<(String, u64), Vec<usize>> = HashMap::new();
    for (k, f) in files.iter().enumerate() {
        let rec = Recording::read_file(f, partial || k + 1 < n)?;
        let mut part = rec.parts.first().cloned().unwrap_or_else(|| Part {
            file: f.clone(),
            messages: rec.messages.len(),
            truncated: rec.truncated,
            duplicates: 0,
            restart: None,
        });
        let first_new = out.messages.len();
        for m in rec.messages {
            let key = (m.topic.clone(), m.log_time_ns);
            let duplicate = held
                .get(&key)
                .is_some_and(|ix| ix.iter().any(|&i| out.messages[i].value == m.value));
            if duplicate {
                part.duplicates += 1;
            } else {
                out.messages.push(m);
            }
        }
        if k > 0 {
            let before = &out.parts[k - 1];
            let last = samples(&out.messages[..first_new]).max_by_key(|(seq, _)| *seq);
            let next = samples(&out.messages[first_new..]).min_by_key(|(seq, _)| *seq);
            out.restarts.push(Restart {
                before: file_name(&before.file),
                after: file_name(f),
                why: why(before, &part),
                last_seq: last.map(|(s, _)| s),
                next_seq: next.map(|(s, _)| s),
                last_sample_ns: last.map(|(_, t)| t),
                next_sample_ns: next.map(|(_, t)| t),
                samples_missing: match (last, next) {
                    (Some((a, _)), Some((b, _))) if b > a + 1 => b - a - 1,
                    _ => 0,
                },
            });
        }
        for i in first_new..out.messages.len() {
            let m = &out.messages[i];
            held.entry((m.topic.clone(), m.log_time_ns))
                .or_default()
                .push(i);
        }
        out.truncated |= rec.truncated;
        if out.run.is_none() {
            out.run = rec.run;
        }
        for a in rec.attachments {
            if !out.attachments.contains(&a) {
                out.attachments.push(a);
            }
        }
        out.chunk_compression.extend(rec.chunk_compression);
        // A file cut short has no summary, so no schemas: the run's other files (the same
        // channels) have them.
        for (topic, schema) in rec.schemas {
            out.schemas.entry(topic).or_insert(schema);
        }
        out.parts.push(part);
    }
    Ok(out)
}
