//! The shell's side of adoption ([`crate::sup::adopt`] decides): taking a predecessor's
//! running loop over, stopping what is left of one that has no loop, and keeping the record a
//! successor would adopt from.

use super::{Supervisor, TICK};
use crate::sup::adopt::{self, Adoption, DeploymentRecord, RecordKey, RecordedProcess};
use crate::sup::host::Host;
use crate::sup::procs::Failure;
use anyhow::Result;
use flexdamp_msg::operator::AdoptionReport;
use flexdamp_msg::{EventKind, ProcessKind};

/// How long the takeover waits for the loop's newest sample and the active estimator's
/// heartbeat (10 Hz) before it goes on without them (ns).
const LISTEN_NS: u64 = 300_000_000;

impl<H: Host> Supervisor<H> {
    /// Takes the running loop over: every recorded process still alive is kept as it runs,
    /// the state it runs on is published again (a new revision, the same content, so no
    /// bump), a swap under way is settled ([`adopt::estimators`]), and what is gone is
    /// restarted as a failure would be.
    pub(super) fn adopt(&mut self, a: Adoption) -> Result<()> {
        let started = self.host.now_ns();
        // What the loop says before it hears this supervisor: the sample it is at, and when
        // the active estimator last heard a supervisor.
        let mut newest_seq = None;
        let mut heard: Option<(u64, bool)> = None;
        let mut all_beats = Vec::new();
        let active = a.record.state.active_instance;
        let deadline = started + LISTEN_NS;
        while self.host.now_ns() < deadline && (newest_seq.is_none() || heard.is_none()) {
            let mut samples = Vec::new();
            self.host.samples(&mut samples);
            if let Some(s) = samples.last() {
                newest_seq = Some(s.seq);
                self.view.last_sample = Some(*s);
            }
            let mut beats = Vec::new();
            self.host.heartbeats(&mut beats);
            all_beats.extend(beats.iter().copied());
            for h in beats {
                let ours = a.found.iter().any(|p| u64::from(p.pid) == h.pid);
                let est = h.kind() == Some(ProcessKind::Estimator) && ours;
                if est && (h.instance_id == active || heard.is_none()) && h.state_t_ns > 0 {
                    heard = Some((h.state_t_ns, h.orphaned != 0));
                }
            }
            self.host.sleep(TICK);
        }
        let plan = adopt::estimators(&a, newest_seq);
        let now = self.host.now_ns();
        let mut adopted = Vec::new();
        let mut restarted = Vec::new();
        let mut gone: Vec<&RecordedProcess> = a.missing.iter().collect();
        for p in &a.found {
            let keep = p.kind != ProcessKind::Estimator || p.instance == plan.keep;
            if !self.host.adopt(p.pid) {
                if keep {
                    gone.push(p);
                }
                continue;
            }
            if !keep || p.retired {
                // A swap's shadow, or an instance on probation: stopped, its record lost.
                self.host.terminate(p.pid, crate::sup::shutdown::GRACE_MS);
                continue;
            }
            if let Some(row) = self
                .table
                .rows
                .iter_mut()
                .find(|r| r.kind == p.kind && !r.alive)
            {
                row.adopted(p, now);
                adopted.push(format!("{} {}", p.node, p.pid));
            }
        }
        // What the adopted processes said while the takeover listened counts: an adopted
        // estimator is ready at once, as it was.
        for h in &all_beats {
            self.table.on_heartbeat(h, now);
        }
        self.view.recordings = a.record.recordings.clone();
        let mut out = Vec::new();
        self.schedule
            .adopt(plan.state, a.record.experiment_t0_ns, now, &mut out);
        self.perform(out);
        self.payload.follow_move(self.schedule.state());
        // What is gone is a failure of a supervised process: restarted after its backoff (the
        // active estimator's loss takes the rig to SAFE_HOLD until a new instance is ready).
        for p in gone {
            let Some(i) = self
                .table
                .rows
                .iter()
                .position(|r| r.kind == p.kind && !r.alive)
            else {
                continue;
            };
            // Its row as it was, then failed as a supervised process's would.
            self.table.rows[i].adopted(p, now);
            restarted.push(format!("{} {}", p.node, p.pid));
            self.on_failure(
                i,
                "was gone when this supervisor took over".into(),
                Failure::Exited,
            );
        }
        let report = AdoptionReport {
            from_supervisor_pid: a.record.supervisor_pid,
            at_s: now.saturating_sub(self.view.start_ns) as f64 * 1e-9,
            without_supervisor_s: heard.map(|(t, _)| now.saturating_sub(t) as f64 * 1e-9),
            orphaned: heard.is_some_and(|(_, o)| o),
            adopted,
            restarted,
            lost: plan.lost,
        };
        let text = format!(
            "adopted the loop of supervisor {} (run {}): {}{}; {} without a supervisor{}{}",
            report.from_supervisor_pid,
            a.record.run_dir.display(),
            report.adopted.join(", "),
            if report.restarted.is_empty() {
                String::new()
            } else {
                format!("; restarting {}", report.restarted.join(", "))
            },
            report
                .without_supervisor_s
                .map_or("unknown time".into(), |s| format!("{s:.2} s")),
            if report.orphaned {
                " (it held safe on its own)"
            } else {
                ""
            },
            if report.lost.is_empty() {
                String::new()
            } else {
                format!("; lost: {:?}", report.lost)
            },
        );
        self.event(EventKind::Adopted, &text);
        self.takeover.adopted(report);
        Ok(())
    }

    /// Part of a predecessor's deployment runs but not its loop: stopped in the shutdown order
    /// before a fresh launch.
    pub(super) fn clean_first(&mut self, stop: &[(String, u32)], why: &str) {
        self.event(
            EventKind::Shutdown,
            &format!("{why}: stopping what is left of it ({stop:?}), then starting fresh"),
        );
        for (_, pid) in stop {
            if self.host.adopt(*pid) {
                self.host.terminate(*pid, crate::sup::shutdown::GRACE_MS);
            }
        }
        self.clean_dead_nodes();
    }

    /// The swap a successor would abort: (old, new) instances.
    fn swap_under_way(&self) -> Option<(u64, u64)> {
        self.swaps
            .current()
            .map(|sw| (sw.old_instance, sw.new_instance))
    }

    fn record_key(&self) -> RecordKey {
        RecordKey {
            revision: self.schedule.state().revision,
            rows: self
                .table
                .rows
                .iter()
                .map(|r| (r.pid, r.instance, r.alive, r.retired))
                .collect(),
            recordings: self.view.recordings.len(),
            swap: self.swap_under_way(),
            probation: self.swaps.retiring().map(|r| r.instance),
            payload_estimated: self.payload.estimate().is_some(),
        }
    }

    fn record(&self) -> DeploymentRecord {
        let io_node = match self.plan.cfg.deployment.io {
            flexdamp_model::config::RigIoKind::Sim => ProcessKind::RigSim.name(),
            flexdamp_model::config::RigIoKind::Ethercat { .. } => crate::sup::plan::ETHERCAT_BRIDGE,
        };
        DeploymentRecord {
            format: adopt::RECORD_FORMAT,
            prefix: self.plan.cfg.deployment.prefix.clone(),
            supervisor_pid: self.host.own_pid(),
            run_dir: self.plan.run_dir.clone(),
            recordings: self.view.recordings.clone(),
            state: *self.schedule.state(),
            experiment_t0_ns: self.schedule.experiment_t0_ns(),
            processes: self
                .table
                .rows
                .iter()
                .filter(|r| r.alive)
                .map(|r| RecordedProcess {
                    kind: r.kind,
                    node: match r.kind {
                        ProcessKind::Estimator => format!("estimator-{}", r.instance),
                        ProcessKind::RigSim => io_node.to_string(),
                        k => k.name().to_string(),
                    },
                    pid: r.pid,
                    instance: r.instance,
                    controller: r.controller.controller.clone(),
                    controller_name: r.controller.name.clone(),
                    spawned: r.spawned,
                    restarts: r.restarts,
                    retired: r.retired,
                })
                .collect(),
            swap: self.swap_under_way(),
            probation: self.swaps.retiring().map(|r| r.instance),
            payload_estimated: self.payload.estimate().is_some(),
        }
    }

    /// Rewrites the record when something a successor needs has changed.
    pub(super) fn keep_record(&mut self) {
        let key = self.record_key();
        if !self.takeover.record_due(key) {
            return;
        }
        let r = self.record();
        if let Err(e) = self.host.write_record(&r) {
            tracing::warn!("the record for a successor could not be written: {e}");
        }
    }

    /// What the adoption found, for `rig status`.
    pub(super) fn adoption(&self) -> Option<&AdoptionReport> {
        self.takeover.report()
    }
}
