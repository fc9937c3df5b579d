//! Adoption: the loop outlives its supervisor, so a supervisor that starts may find its
//! predecessor's deployment still running. The predecessor kept a [`DeploymentRecord`] (the
//! run folder, the process table, the last state it published, the swap it had under way),
//! rewritten on every change; the deployment's live iceoryx2 nodes say which of those
//! processes still run. [`decide`] compares the two and says how the new supervisor comes up
//! ([`BringUp`]):
//!
//! - **adopt** when the loop itself runs (its clock, its actuator and the rig's I/O): every
//!   recorded process still alive is taken over as it is, nothing restarted, the last state
//!   published again unchanged (no bump); a recorded process that is gone (the active
//!   estimator, the recorder) is handled as a failure of a supervised one, restarted;
//! - **clean first** when part of it runs but not the loop: what runs is stopped in order and
//!   the deployment starts fresh;
//! - **fresh** when nothing of the record runs (or there is no record). Loop processes that are
//!   not in the record are foreign, and the foreign watch refuses them as before.
//!
//! [`Takeover`] is the shell's memory of it: when the record is due to be rewritten, and what
//! the adoption found, for `rig status`.
//!
//! Pure: fed the record, the live nodes and the time; no file, no process.

use flexdamp_model::presets::Controller;
use flexdamp_msg::operator::{AdoptionReport, LostState};
use flexdamp_msg::{ProcessKind, SupervisorState};
use std::path::PathBuf;

/// The record's format; a record of another format is not adopted from.
pub const RECORD_FORMAT: u32 = 1;

/// What a supervisor leaves for its successor, rewritten whenever it changes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentRecord {
    /// The record's format ([`RECORD_FORMAT`]).
    pub format: u32,
    /// The deployment's iceoryx2 prefix: a record of another deployment is not ours.
    pub prefix: String,
    /// The pid of the supervisor that wrote it.
    pub supervisor_pid: u32,
    /// Its run folder: an adopting supervisor goes on writing into it.
    pub run_dir: PathBuf,
    /// The recordings so far, one per recorder incarnation.
    pub recordings: Vec<PathBuf>,
    /// The state last published (its revision included): what the loop runs on.
    pub state: SupervisorState,
    /// When the experiment started (ns), if it did: an adoption does not start it again.
    pub experiment_t0_ns: Option<u64>,
    /// Every process it supervised, one row per role and estimator instance.
    pub processes: Vec<RecordedProcess>,
    /// A swap started and not yet switched: its (old, new) instances.
    pub swap: Option<(u64, u64)>,
    /// The instance on probation after a swap, if any.
    pub probation: Option<u64>,
    /// The payload estimate was made (lost with the supervisor).
    pub payload_estimated: bool,
}

/// One process of the table, as recorded.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedProcess {
    /// Its role.
    pub kind: ProcessKind,
    /// The iceoryx2 node it runs as (`estimator-<instance>`, `ethercat-io`, …).
    pub node: String,
    /// Its pid.
    pub pid: u32,
    /// estimator-proc only (else 0).
    pub instance: u64,
    /// The controller it runs (meaningful for estimator-proc only).
    pub controller: Controller,
    /// The name the controller reports.
    pub controller_name: String,
    /// Incarnations so far (numbers the next log file).
    pub spawned: u32,
    /// Restarts so far after failures.
    pub restarts: u32,
    /// Stopped on purpose (a swap's replaced instance): not to be kept.
    pub retired: bool,
}

impl RecordedProcess {
    fn alive_in(&self, live: &[(String, u32)]) -> bool {
        live.iter().any(|(n, p)| *n == self.node && *p == self.pid)
    }
}

/// How a supervisor comes up.
#[derive(Debug, Clone, PartialEq)]
pub enum BringUp {
    /// Launch the deployment. `note` says why a record was not used.
    Fresh {
        /// Why a record was not used (None: there was none).
        note: Option<String>,
    },
    /// Part of the recorded deployment runs, not the loop: stop these (node, pid) in the
    /// shutdown order, then launch fresh.
    CleanFirst {
        /// The (node, pid) of each recorded process still running, to stop.
        stop: Vec<(String, u32)>,
        /// Why the record could not be adopted, in words.
        why: String,
    },
    /// Take the running loop over.
    Adopt(Box<Adoption>),
}

/// What adoption takes over.
#[derive(Debug, Clone, PartialEq)]
pub struct Adoption {
    /// The predecessor's record.
    pub record: DeploymentRecord,
    /// Recorded and alive: taken over (retired ones to be stopped).
    pub found: Vec<RecordedProcess>,
    /// Recorded, not retired, and gone: restarted as failures.
    pub missing: Vec<RecordedProcess>,
}

/// The processes without which there is no loop to keep: its clock, its actuator, the rig's
/// I/O. Without one of them the loop has already stopped (the actuator holds safe or is gone)
/// and adopting would keep nothing.
pub const LOOP_CORE: [ProcessKind; 3] = [
    ProcessKind::Sensor,
    ProcessKind::Actuator,
    ProcessKind::RigSim,
];

/// How to come up, from the predecessor's record (None: none; Err: unreadable, with why), the
/// deployment's prefix, and its live nodes (name, pid; the new supervisor's own excluded).
pub fn decide(
    record: Option<Result<DeploymentRecord, String>>,
    prefix: &str,
    live: &[(String, u32)],
) -> BringUp {
    let record = match record {
        None => return BringUp::Fresh { note: None },
        Some(Err(why)) => {
            return BringUp::Fresh {
                note: Some(format!("the predecessor's record is unreadable: {why}")),
            }
        }
        Some(Ok(r)) => r,
    };
    if record.format != RECORD_FORMAT || record.prefix != prefix {
        return BringUp::Fresh {
            note: Some(format!(
                "the record is of format {} for prefix {:?}, not format {RECORD_FORMAT} for {prefix:?}",
                record.format, record.prefix
            )),
        };
    }
    let (found, gone): (Vec<_>, Vec<_>) = record
        .processes
        .iter()
        .cloned()
        .partition(|p| p.alive_in(live));
    if found.is_empty() {
        return BringUp::Fresh {
            note: Some("nothing of the recorded deployment runs".into()),
        };
    }
    let missing: Vec<RecordedProcess> = gone.into_iter().filter(|p| !p.retired).collect();
    let core_gone: Vec<&str> = LOOP_CORE
        .iter()
        .filter(|k| !found.iter().any(|p| p.kind == **k && !p.retired))
        .map(|k| k.name())
        .collect();
    if !core_gone.is_empty() {
        let mut stop: Vec<(String, u32)> = found.iter().map(|p| (p.node.clone(), p.pid)).collect();
        stop.sort_by_key(|(node, _)| shutdown_rank(node));
        return BringUp::CleanFirst {
            stop,
            why: format!(
                "{} of the recorded deployment {} gone: there is no loop to adopt",
                core_gone.join(", "),
                if core_gone.len() == 1 { "is" } else { "are" }
            ),
        };
    }
    BringUp::Adopt(Box::new(Adoption {
        record,
        found,
        missing,
    }))
}

/// A node's place in the shutdown order (actuator first, recorder last).
pub fn shutdown_rank(node: &str) -> usize {
    let kind = if node.starts_with("estimator-") {
        Some(ProcessKind::Estimator)
    } else if node == crate::sup::plan::ETHERCAT_BRIDGE {
        Some(ProcessKind::RigSim)
    } else {
        ProcessKind::from_name(node)
    };
    match kind {
        Some(ProcessKind::Recorder) | None => usize::MAX,
        Some(k) => crate::sup::shutdown::ORDER_BEFORE_RECORDER
            .iter()
            .position(|o| *o == k)
            .unwrap_or(usize::MAX - 1),
    }
}

/// What happens to the estimators of an adoption: the one that answers is kept; a swap's
/// shadow is stopped (the swap aborted, the old controller kept) unless the loop already
/// switched to it by itself, in which case it is kept and the replaced instance stopped (its
/// probation is lost); an instance on probation is stopped.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorPlan {
    /// The estimator instance kept: the one that answers the loop's newest sample.
    pub keep: u64,
    /// The instances stopped.
    pub stop: Vec<u64>,
    /// The state to publish: the record's, with a pending switch cancelled or committed.
    pub state: SupervisorState,
    /// What the adoption could not carry over.
    pub lost: Vec<LostState>,
}

/// Decides [`EstimatorPlan`] from the adoption and the newest sample the loop took
/// (`newest_seq`, None if none was seen).
pub fn estimators(a: &Adoption, newest_seq: Option<u64>) -> EstimatorPlan {
    let mut state = a.record.state;
    let answering = newest_seq.map_or(state.active_instance, |q| state.instance_at(q));
    let mut lost = Vec::new();
    if let Some((old, new)) = a.record.swap {
        if answering == new {
            lost.push(LostState::SwapCommittedWithoutProbation {
                from_instance: old,
                to_instance: new,
            });
        } else {
            lost.push(LostState::SwapAborted {
                from_instance: old,
                to_instance: new,
            });
        }
    }
    if let Some(p) = a.record.probation {
        lost.push(LostState::Probation { instance: p });
    }
    if a.record.payload_estimated {
        lost.push(LostState::PayloadEstimate);
    }
    // A switch the loop has not made yet is cancelled; one it made is the state now.
    state.active_instance = answering;
    state.next_instance = 0;
    state.instance_switch_seq = 0;
    let stop = a
        .found
        .iter()
        .filter(|p| p.kind == ProcessKind::Estimator && p.instance != answering)
        .map(|p| p.instance)
        .collect();
    EstimatorPlan {
        keep: answering,
        stop,
        state,
        lost,
    }
}

/// What changes the record: when its key changes, the record is rewritten.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RecordKey {
    /// The state's revision.
    pub revision: u64,
    /// (pid, instance, alive, retired) per row.
    pub rows: Vec<(u32, u64, bool, bool)>,
    /// Recording files so far.
    pub recordings: usize,
    /// The swap under way: (old, new) instances.
    pub swap: Option<(u64, u64)>,
    /// The instance on probation.
    pub probation: Option<u64>,
    /// Whether the payload identification holds an estimate.
    pub payload_estimated: bool,
}

/// The shell's memory of adoption.
#[derive(Debug, Clone, Default)]
pub struct Takeover {
    last_key: Option<RecordKey>,
    report: Option<AdoptionReport>,
}

impl Takeover {
    /// Whether the record must be rewritten for `key` (and remembers it as written).
    pub fn record_due(&mut self, key: RecordKey) -> bool {
        if self.last_key.as_ref() == Some(&key) {
            return false;
        }
        self.last_key = Some(key);
        true
    }

    /// Keeps the adoption's report for `rig status`.
    pub fn adopted(&mut self, report: AdoptionReport) {
        self.report = Some(report);
    }

    /// The active estimator's first heartbeat after the takeover says when the loop last
    /// heard a supervisor: the time without one. Returns whether it was new.
    pub fn on_active_beat(&mut self, state_t_ns: u64, orphaned: bool, adopted_at_ns: u64) -> bool {
        match &mut self.report {
            Some(r) if r.without_supervisor_s.is_none() && state_t_ns > 0 => {
                r.without_supervisor_s =
                    Some(adopted_at_ns.saturating_sub(state_t_ns) as f64 * 1e-9);
                r.orphaned = orphaned;
                true
            }
            _ => false,
        }
    }

    /// What the adoption found, if this supervisor adopted the loop.
    pub fn report(&self) -> Option<&AdoptionReport> {
        self.report.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexdamp_model::presets::Preset;

    fn proc(kind: ProcessKind, pid: u32, instance: u64) -> RecordedProcess {
        RecordedProcess {
            kind,
            node: if kind == ProcessKind::Estimator {
                format!("estimator-{instance}")
            } else {
                kind.name().to_string()
            },
            pid,
            instance,
            controller: Controller::Preset(Preset::H2Tuned),
            controller_name: "h2-tuned".into(),
            spawned: 1,
            restarts: 0,
            retired: false,
        }
    }

    fn record() -> DeploymentRecord {
        DeploymentRecord {
            format: RECORD_FORMAT,
            prefix: "rig_".into(),
            supervisor_pid: 100,
            run_dir: "/runs/1".into(),
            recordings: vec!["/runs/1/recording.mcap".into()],
            state: SupervisorState {
                revision: 9,
                active_instance: 7,
                ..SupervisorState::default()
            },
            experiment_t0_ns: Some(5),
            processes: vec![
                proc(ProcessKind::Recorder, 10, 0),
                proc(ProcessKind::RigSim, 11, 0),
                proc(ProcessKind::Actuator, 12, 0),
                proc(ProcessKind::Estimator, 13, 7),
                proc(ProcessKind::Sensor, 14, 0),
            ],
            swap: None,
            probation: None,
            payload_estimated: false,
        }
    }

    fn live(r: &DeploymentRecord) -> Vec<(String, u32)> {
        r.processes
            .iter()
            .map(|p| (p.node.clone(), p.pid))
            .collect()
    }

    #[test]
    fn a_whole_deployment_is_adopted_as_it_runs() {
        let r = record();
        match decide(Some(Ok(r.clone())), "rig_", &live(&r)) {
            BringUp::Adopt(a) => {
                assert_eq!(a.found.len(), 5);
                assert!(a.missing.is_empty());
                let e = estimators(&a, Some(1000));
                assert_eq!(e.keep, 7);
                assert!(e.stop.is_empty() && e.lost.is_empty());
                assert_eq!(e.state, r.state, "the same state: no bump");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn no_record_or_nothing_alive_is_a_fresh_start() {
        assert_eq!(decide(None, "rig_", &[]), BringUp::Fresh { note: None });
        let r = record();
        assert!(matches!(
            decide(Some(Ok(r.clone())), "rig_", &[]),
            BringUp::Fresh { note: Some(_) }
        ));
        // Same names, other pids: the recorded processes are gone (pids reused, or another
        // deployment's): nothing is adopted, and those nodes are foreign.
        let other: Vec<_> = live(&r).into_iter().map(|(n, p)| (n, p + 1000)).collect();
        assert!(matches!(
            decide(Some(Ok(r.clone())), "rig_", &other),
            BringUp::Fresh { .. }
        ));
        assert!(matches!(
            decide(Some(Err("bad json".into())), "rig_", &live(&r)),
            BringUp::Fresh { note: Some(n) } if n.contains("bad json")
        ));
        assert!(matches!(
            decide(Some(Ok(r.clone())), "other_", &live(&r)),
            BringUp::Fresh { note: Some(n) } if n.contains("other_")
        ));
        let old = DeploymentRecord {
            format: 0,
            ..r.clone()
        };
        assert!(matches!(
            decide(Some(Ok(old)), "rig_", &live(&r)),
            BringUp::Fresh { .. }
        ));
    }

    #[test]
    fn a_gone_estimator_or_recorder_is_restarted_not_the_loop() {
        let r = record();
        let l: Vec<_> = live(&r)
            .into_iter()
            .filter(|(n, _)| n != "estimator-7" && n != "recorder")
            .collect();
        match decide(Some(Ok(r)), "rig_", &l) {
            BringUp::Adopt(a) => {
                let mut gone: Vec<_> = a.missing.iter().map(|p| p.node.as_str()).collect();
                gone.sort();
                assert_eq!(gone, ["estimator-7", "recorder"]);
                assert_eq!(a.found.len(), 3);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn without_its_clock_actuator_or_io_the_rest_is_stopped_in_order() {
        for gone in ["sensor-proc", "actuator-proc", "rig-sim"] {
            let r = record();
            let l: Vec<_> = live(&r).into_iter().filter(|(n, _)| n != gone).collect();
            match decide(Some(Ok(r)), "rig_", &l) {
                BringUp::CleanFirst { stop, why } => {
                    assert!(why.contains(gone), "{why}");
                    assert_eq!(stop.len(), 4);
                    let order: Vec<_> = stop.iter().map(|(n, _)| shutdown_rank(n)).collect();
                    assert!(order.windows(2).all(|w| w[0] <= w[1]), "{stop:?}");
                    assert_eq!(stop.last().unwrap().0, "recorder", "recorder last");
                }
                other => panic!("{gone}: {other:?}"),
            }
        }
    }

    #[test]
    fn a_swap_under_way_is_aborted_unless_the_loop_already_switched() {
        let mut r = record();
        r.processes.push(proc(ProcessKind::Estimator, 15, 8));
        r.swap = Some((7, 8));
        r.state.next_instance = 8;
        r.state.instance_switch_seq = 500;
        let BringUp::Adopt(a) = decide(Some(Ok(r.clone())), "rig_", &live(&r)) else {
            panic!()
        };
        let before = estimators(&a, Some(499));
        assert_eq!((before.keep, before.stop.clone()), (7, vec![8]));
        assert_eq!(before.state.next_instance, 0, "the switch is cancelled");
        assert_eq!(before.state.active_instance, 7);
        assert!(matches!(before.lost[..], [LostState::SwapAborted { .. }]));
        let after = estimators(&a, Some(500));
        assert_eq!((after.keep, after.stop.clone()), (8, vec![7]));
        assert_eq!(
            after.state.active_instance, 8,
            "the switch the loop made stands"
        );
        assert!(matches!(
            after.lost[..],
            [LostState::SwapCommittedWithoutProbation { .. }]
        ));
    }

    #[test]
    fn probation_and_the_payload_estimate_are_said_lost() {
        let mut r = record();
        let mut old = proc(ProcessKind::Estimator, 15, 6);
        old.retired = false;
        r.processes.push(old);
        r.probation = Some(6);
        r.payload_estimated = true;
        let BringUp::Adopt(a) = decide(Some(Ok(r.clone())), "rig_", &live(&r)) else {
            panic!()
        };
        let e = estimators(&a, Some(10));
        assert_eq!(e.stop, vec![6]);
        assert!(e.lost.contains(&LostState::Probation { instance: 6 }));
        assert!(e.lost.contains(&LostState::PayloadEstimate));
    }

    #[test]
    fn the_record_is_rewritten_only_when_it_changes() {
        let mut t = Takeover::default();
        let k = RecordKey {
            revision: 1,
            ..RecordKey::default()
        };
        assert!(t.record_due(k.clone()));
        assert!(!t.record_due(k.clone()));
        assert!(t.record_due(RecordKey { revision: 2, ..k }));
    }

    #[test]
    fn the_record_reads_back_as_written() {
        let r = record();
        let text = serde_json::to_string(&r).unwrap();
        let back: DeploymentRecord = serde_json::from_str(&text).unwrap();
        assert_eq!(back, r);
    }
}
