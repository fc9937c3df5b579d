//! Live controller swap: a new estimator-proc instance runs in shadow (its estimator fed the
//! live samples and the applied voltages, its commands published but not applied) until it is
//! ready; then the active instance changes at a sample boundary and the old one is stopped.
//!
//! Readiness, judged on the command stream, sample by sample, against the active instance's
//! command for the same sample: the shadow's command and innovation are finite, its request
//! is within `swap_request_limit_factor` × the voltage limit, and its innovation is at most
//! `swap_innovation_ratio` × the active one's + `swap_innovation_floor` (it has converged as
//! far as the running estimator has) — for `swap_ready_samples` samples in a row.

use flexdamp_msg::ControlCommand;
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy)]
pub struct Criteria {
    pub ready_samples: u64,
    pub innovation_ratio: f64,
    pub innovation_floor: f64,
    pub max_request_v: f64,
    pub timeout_ns: u64,
}

/// A swap in progress.
#[derive(Debug, Clone)]
pub struct Swap {
    pub id: u64,
    pub old_instance: u64,
    pub new_instance: u64,
    pub from_controller: String,
    pub to_controller: String,
    pub requested_ns: u64,
    /// Consecutive samples that met the criteria.
    pub good: u64,
    /// The first sample the new instance answers, once scheduled.
    pub switch_seq: Option<u64>,
    /// Why the last sample did not count.
    pub last_reason: String,
    pending: BTreeMap<u64, (Option<ControlCommand>, Option<ControlCommand>)>,
}

/// A finished swap, for `rig status`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SwapRecord {
    pub id: u64,
    pub from_instance: u64,
    pub to_instance: u64,
    pub from_controller: String,
    pub to_controller: String,
    /// "switched", or why not.
    pub outcome: String,
    pub switched: bool,
    /// From the request to the first sample the new instance answered (ms).
    pub request_to_switch_ms: Option<f64>,
    pub switch_seq: Option<u64>,
}

impl Swap {
    pub fn new(
        id: u64,
        old_instance: u64,
        new_instance: u64,
        from_controller: String,
        to_controller: String,
        requested_ns: u64,
    ) -> Self {
        Swap {
            id,
            old_instance,
            new_instance,
            from_controller,
            to_controller,
            requested_ns,
            good: 0,
            switch_seq: None,
            last_reason: "no command from the new instance yet".into(),
            pending: BTreeMap::new(),
        }
    }

    /// Feeds one command of either instance; judges a sample once both answered it.
    pub fn on_command(&mut self, c: &ControlCommand, k: &Criteria) {
        let slot = self.pending.entry(c.seq).or_insert((None, None));
        if c.instance_id == self.old_instance {
            slot.0 = Some(*c);
        } else if c.instance_id == self.new_instance {
            slot.1 = Some(*c);
        } else {
            return;
        }
        if let (Some(old), Some(new)) = *slot {
            self.pending.remove(&c.seq);
            match judge(&old, &new, k) {
                Ok(()) => self.good += 1,
                Err(why) => {
                    self.good = 0;
                    self.last_reason = format!("sample {}: {why}", c.seq);
                }
            }
        }
        // Samples one side never answered are forgotten after a while.
        while self.pending.len() > 64 {
            self.pending.pop_first();
        }
    }

    pub fn ready(&self, k: &Criteria) -> bool {
        self.good >= k.ready_samples
    }

    pub fn record(&self, outcome: String, switched_ns: Option<u64>) -> SwapRecord {
        SwapRecord {
            id: self.id,
            from_instance: self.old_instance,
            to_instance: self.new_instance,
            from_controller: self.from_controller.clone(),
            to_controller: self.to_controller.clone(),
            switched: switched_ns.is_some(),
            outcome,
            request_to_switch_ms: switched_ns
                .map(|t| t.saturating_sub(self.requested_ns) as f64 / 1e6),
            switch_seq: self.switch_seq,
        }
    }
}

fn judge(old: &ControlCommand, new: &ControlCommand, k: &Criteria) -> Result<(), String> {
    if !(new.u_request_v.is_finite() && new.innovation.is_finite()) {
        return Err("the new instance's command or innovation is not finite".into());
    }
    if new.mode != old.mode {
        return Err(format!(
            "the new instance runs mode {} where the active one runs {}",
            new.mode, old.mode
        ));
    }
    if (new.setpoint_rad - old.setpoint_rad).abs() > 1e-9 {
        return Err(format!(
            "the new instance regulates to {:.4} rad where the active one regulates to {:.4}",
            new.setpoint_rad, old.setpoint_rad
        ));
    }
    if new.u_request_v.abs() > k.max_request_v {
        return Err(format!(
            "the new instance asks {:.2} V (limit {:.2} V)",
            new.u_request_v, k.max_request_v
        ));
    }
    let bound = k.innovation_ratio * old.innovation.abs() + k.innovation_floor;
    if new.innovation > bound {
        return Err(format!(
            "innovation {:.4} above {:.4} (the active instance's: {:.4})",
            new.innovation, bound, old.innovation
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(instance_id: u64, seq: u64, u: f64, innovation: f64) -> ControlCommand {
        ControlCommand {
            instance_id,
            seq,
            u_request_v: u,
            innovation,
            ..Default::default()
        }
    }

    const K: Criteria = Criteria {
        ready_samples: 3,
        innovation_ratio: 2.0,
        innovation_floor: 0.01,
        max_request_v: 10.0,
        timeout_ns: 1,
    };

    #[test]
    fn ready_after_consecutive_good_samples_only() {
        let mut s = Swap::new(1, 1, 2, "a".into(), "b".into(), 0);
        for seq in 0..2 {
            s.on_command(&cmd(1, seq, 1.0, 0.1), &K);
            s.on_command(&cmd(2, seq, 1.0, 0.1), &K);
        }
        assert!(!s.ready(&K));
        // One bad sample (innovation far above the active one's) resets the count.
        s.on_command(&cmd(2, 2, 1.0, 5.0), &K);
        s.on_command(&cmd(1, 2, 1.0, 0.1), &K);
        assert_eq!(s.good, 0);
        assert!(s.last_reason.contains("innovation"), "{}", s.last_reason);
        for seq in 3..6 {
            s.on_command(&cmd(2, seq, 1.0, 0.1), &K);
            s.on_command(&cmd(1, seq, 1.0, 0.1), &K);
        }
        assert!(s.ready(&K));
    }

    #[test]
    fn non_finite_or_excessive_commands_never_count() {
        let mut s = Swap::new(1, 1, 2, "a".into(), "b".into(), 0);
        for (seq, u, i) in [(0, f64::NAN, 0.1), (1, 50.0, 0.1), (2, 1.0, f64::INFINITY)] {
            s.on_command(&cmd(1, seq, 1.0, 0.1), &K);
            s.on_command(&cmd(2, seq, u, i), &K);
            assert_eq!(s.good, 0, "sample {seq} counted");
        }
        // Other instances' commands are ignored.
        s.on_command(&cmd(9, 3, 1.0, 0.0), &K);
        assert_eq!(s.good, 0);
    }
}
