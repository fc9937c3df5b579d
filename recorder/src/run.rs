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
    /// The file.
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
    /// The file before the restart (its file name) …
    pub before: String,
    /// … and the file after it.
    pub after: String,
    /// Why the recorder of `before` stopped, as far as the run says.
    pub why: String,
    /// The last sample (`/rig/sensor`) the run holds before the restart: its sequence
    /// number.
    pub last_seq: Option<u64>,
    /// The first sample's sequence number after the restart.
    pub next_seq: Option<u64>,
    /// That sample's time (ns, CLOCK_MONOTONIC).
    pub last_sample_ns: Option<u64>,
    /// The first sample's time after the restart (ns, CLOCK_MONOTONIC).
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

#[cfg(test)]
mod tests {
    use crate::{flat_schema, topics, Recording, RecordingWriter};
    use flexdamp_msg::{SensorSample, SupervisorState};

    fn sample(seq: u64) -> SensorSample {
        SensorSample {
            seq,
            t_sample_ns: seq * 5_000_000,
            ..SensorSample::default()
        }
    }

    fn writer(path: &std::path::Path) -> RecordingWriter {
        let mut w = RecordingWriter::create(path).unwrap();
        w.channel(
            topics::SENSOR,
            "rig.SensorSample",
            &flat_schema::<SensorSample>("SensorSample"),
        )
        .unwrap();
        w.channel(
            topics::STATE,
            "rig.SupervisorState",
            &flat_schema::<SupervisorState>("SupervisorState"),
        )
        .unwrap();
        w
    }

    #[test]
    fn a_killed_recorders_files_read_as_one_run_without_duplicates_and_with_the_hole_and_why() {
        let dir = std::env::temp_dir().join(format!("run-stitch-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // The first recorder: a state, samples 1–50 written out as a chunk, 51–60 in the
        // chunk its kill cut off (the file is cut where that chunk begins).
        let first = dir.join("recording.mcap");
        let state = SupervisorState {
            revision: 4,
            ..SupervisorState::default()
        };
        let mut w = writer(&first);
        w.write(topics::STATE, 3, &state);
        for s in 1..=50 {
            w.write(topics::SENSOR, s * 5_000_000, &sample(s));
        }
        w.writer.flush().unwrap();
        for s in 51..=60 {
            w.write(topics::SENSOR, s * 5_000_000, &sample(s));
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&first).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let cut = summary.chunk_indexes[1].chunk_start_offset as usize;
        std::fs::write(&first, &bytes[..cut]).unwrap();
        // The restarted one: told why, handed the newest state and sample again (history),
        // then samples from 71 on.
        let mut w = writer(&dir.join("recording-1.mcap"));
        w.restart_info(&super::RecorderRestart {
            previous_exit: "exited: signal: 9 (SIGKILL)".into(),
            started_ns: 340_000_000,
        })
        .unwrap();
        w.write(topics::STATE, 3, &state);
        w.write(topics::SENSOR, 50 * 5_000_000, &sample(50));
        for s in 71..=100 {
            w.write(topics::SENSOR, s * 5_000_000, &sample(s));
        }
        w.finish().unwrap();
        std::fs::write(dir.join("notes.txt"), "not a recording").unwrap();

        let rec = Recording::read(&dir).unwrap();
        let seqs: Vec<u64> = rec
            .all::<SensorSample>()
            .unwrap()
            .iter()
            .map(|s| s.seq)
            .collect();
        let want: Vec<u64> = (1..=50).chain(71..=100).collect();
        assert_eq!(seqs, want);
        assert_eq!(rec.all::<SupervisorState>().unwrap().len(), 1);
        assert_eq!(rec.parts.len(), 2);
        assert!(rec.parts[0].truncated && !rec.parts[1].truncated && rec.truncated);
        assert_eq!((rec.parts[0].duplicates, rec.parts[1].duplicates), (0, 2));
        let r = &rec.restarts[..];
        assert_eq!(r.len(), 1);
        assert_eq!(
            (r[0].last_seq, r[0].next_seq, r[0].samples_missing),
            (Some(50), Some(71), 20)
        );
        assert!((r[0].gap_s().unwrap() - 0.105).abs() < 1e-9);
        assert!(
            r[0].why.contains("SIGKILL") && r[0].why.contains("recording.mcap was cut short"),
            "{}",
            r[0].why
        );
        // The cut file has no summary: its schemas come from the other.
        assert!(rec.schemas.contains_key(topics::SENSOR));
        // A run whose last file is cut short is read only partially, and says so.
        let bytes = std::fs::read(dir.join("recording-1.mcap")).unwrap();
        std::fs::write(dir.join("recording-2.mcap"), &bytes[..bytes.len() / 2]).unwrap();
        assert!(Recording::read(&dir).is_err());
        let rec = Recording::read_partial(&dir).unwrap();
        assert_eq!(rec.parts.len(), 3);
        assert_eq!(rec.restarts.len(), 2);
        assert!(
            rec.restarts[1]
                .why
                .contains("; recording-1.mcap was closed"),
            "{}",
            rec.restarts[1].why
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
