//! `rig status`: what the shell and its machines know, as the operator's typed report.

use super::Supervisor;
use crate::sup::host::Host;
use flexdamp_msg::operator::{
    ActiveController, DeadlineMisses, ForeignNode, LatencyUs, PayloadStatus, ProbationStatus,
    StatusReport,
};
use flexdamp_msg::{ProcessKind, RigMode};

/// How many of the newest transitions and swaps `rig status` carries.
const STATUS_TAIL: usize = 20;

fn tail<T: Clone>(v: &[T]) -> Vec<T> {
    v[v.len().saturating_sub(STATUS_TAIL)..].to_vec()
}

impl<H: Host> Supervisor<H> {
    pub(super) fn status_report(&self) -> StatusReport {
        let now = self.host.now_ns();
        let start = self.view.start_ns;
        let since_start = |t: u64| t.saturating_sub(start) as f64 * 1e-9;
        let actuator = self.table.heartbeat(ProcessKind::Actuator);
        let sensor = self.table.heartbeat(ProcessKind::Sensor);
        let st = self.schedule.state();
        let transitions = self.schedule.transitions();
        let records = self.swaps.records();
        StatusReport {
            prefix: self.plan.cfg.deployment.prefix.clone(),
            supervisor_pid: self.host.own_pid(),
            uptime_s: since_start(now),
            mode: st.mode_at(now),
            next_mode: (st.mode_switch_ns != 0).then(|| RigMode::from_wire(st.next_mode)),
            active_controller: ActiveController {
                instance_id: st.active_instance,
                controller: self.active_controller().name.clone(),
            },
            pending_instance: self.schedule.pending_instance(),
            loop_rate_hz: self.view.sensor_rate_hz,
            added_mass_g: self.plan.dep.added_mass_g,
            payload: self.payload.estimate().map(|e| PayloadStatus {
                first_mode_hz: e.first_mode_hz,
                damping_ratio: e.damping_ratio,
                added_mass_g: (e.mass_valid == 1).then_some(e.added_mass_g),
                confidence: e.confidence,
                updated_s: since_start(e.t_ns),
            }),
            nominal_rate_hz: self.plan.cfg.model.sample_rate_hz,
            latency_us: LatencyUs {
                p50: actuator.latency_p50_ns as f64 / 1e3,
                p99: actuator.latency_p99_ns as f64 / 1e3,
                max: actuator.latency_max_ns as f64 / 1e3,
            },
            deadline_misses: DeadlineMisses {
                sensor_missed_periods: sensor.missed,
                actuator_safe_actions: actuator.missed,
                refused_commands: actuator.refused,
            },
            setpoint_deg: st.move_to_rad.to_degrees(),
            processes: self.table.rows.iter().map(|p| p.status(now)).collect(),
            transitions_total: transitions.len(),
            transitions: tail(transitions),
            swap: self.swaps.current().map(|sw| sw.status(now)),
            swaps_total: records.len(),
            swaps: tail(records),
            probation: self.swaps.retiring().and_then(|r| {
                Some(ProbationStatus {
                    instance: r.instance,
                    controller: r.on_probation.clone()?,
                    samples_left: r
                        .from_seq
                        .saturating_sub(self.view.last_sample.map_or(0, |s| s.seq)),
                })
            }),
            foreign: self
                .foreign
                .seen
                .iter()
                .map(|(pid, f)| ForeignNode {
                    node: f.node.clone(),
                    pid: *pid,
                    seen_s: since_start(f.first_ns),
                    action: if f.killed { "sigkill" } else { "sigterm" }.to_string(),
                })
                .collect(),
            fallbacks_total: self.monitors.fallbacks.len(),
            fallbacks: tail(&self.monitors.fallbacks),
            reengage: self.monitors.reengage.report(since_start),
            recording: self.view.recordings.last().map(|p| p.display().to_string()),
            live_view: self.live_view(),
            live_clients: self.view.live.map(|(l, at)| {
                flexdamp_msg::operator::LiveViewReport::of(&l, now.saturating_sub(at) as f64 * 1e-9)
            }),
            run_dir: self.plan.run_dir.display().to_string(),
            io: self.plan.cfg.deployment.io.to_string(),
            bus: self.view.bus.map(|(b, at)| {
                flexdamp_msg::operator::BusReport::of(&b, now.saturating_sub(at) as f64 * 1e-9)
            }),
            adopted: self.adoption().is_some(),
            adoption: self.adoption().cloned(),
        }
    }
}
