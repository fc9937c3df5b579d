//! The payload machine: the online identification fed with the loop's samples (which sample
//! counts, which resets the window, which is bridged), the estimate it publishes, the
//! payload-aware rig's decisions on it (damping once the ringing is identified, the damping
//! design scheduled for the payload), and the choice of a move's shaping (the adaptive rig's
//! own, or the operator's). Pure: samples, outcomes and the time in, [`PayloadAction`]s out.

use flexdamp_model::config::RigConfig;
use flexdamp_msg::operator::{Refusal, SwapReason};
use flexdamp_msg::{PayloadEstimate, SampleFlags, SensorSample, ShaperKind, SupervisorState};
use flexdamp_sim::adaptive::{Adaptive, AdaptiveConfig, MoveShaper, Replan, Step, SwapOutcome};
use flexdamp_sim::bank::{BankConfig, PayloadBank};
use flexdamp_sim::ident::{IdentConfig, PayloadIdentifier};

/// What the shell does for the payload, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum PayloadAction {
    /// Publish the estimate (a fit that counts).
    Publish(PayloadEstimate),
    /// Switch PD to damping now, if the rig is in PD: the ringing is identified.
    Damp {
        /// Why, for the event.
        why: String,
    },
    /// Re-plan the moving move's shaper for the mode identified during it.
    Replan(Replan),
    /// Swap to the deployment's preset designed for `g` grams (reason `payload`).
    ScheduleDesign {
        /// The payload the design is made for (g).
        g: f64,
        /// The estimate that asked for it.
        estimate: PayloadEstimate,
    },
}

/// How a requested move is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveChoice {
    /// The input shaper and the mode it is made for.
    pub shaper: MoveShaper,
    /// The base move's duration (s).
    pub duration_s: f64,
    /// PD → damping at the move's end.
    pub damping_at_end: bool,
}

/// The identification and the payload-aware rig of one run.
#[derive(Debug, Clone)]
pub struct PayloadMachine {
    identifier: PayloadIdentifier,
    /// The newest estimate that counted.
    estimate: Option<PayloadEstimate>,
    /// The payload-aware rig's decisions (deployment `adaptive`), and the bank of payload
    /// models it identifies each move's payload with (issue 28).
    adaptive: Option<Adaptive>,
    bank: Option<PayloadBank>,
    /// The wrist torque's tare the loop uses (N·m), from the schedule's state.
    tare_nm: f64,
    /// The shaper for the rig's whole payload band (`rig move --shaper si`).
    band: MoveShaper,
    /// The schedule's move the adaptive rig last followed.
    move_id: u64,
    /// The newest sample fed (its sequence number).
    last_seq: Option<u64>,
}

impl PayloadMachine {
    /// `adaptive`: the payload-aware rig; `has_design`: the deployment's controller damps.
    /// The deployment's presets are made for the bare beam.
    pub fn new(
        cfg: &RigConfig,
        adaptive: bool,
        has_design: bool,
    ) -> Result<Self, flexdamp_model::config::ConfigError> {
        let ident = IdentConfig::for_rig(cfg.model.sample_rate_hz, cfg.torque_sensor.noise_std_nm);
        let map = flexdamp_model::payload::PayloadMap::new(cfg, cfg.truth.modes, 1000.0, 5.0)?;
        let (adaptive, bank) = if adaptive {
            (
                Some(Adaptive::new(
                    AdaptiveConfig::for_payloads(&ident, cfg)?,
                    0.0,
                    has_design,
                )),
                Some(PayloadBank::new(cfg, BankConfig::for_rig(cfg))?),
            )
        } else {
            (None, None)
        };
        Ok(PayloadMachine {
            identifier: PayloadIdentifier::new(ident, map),
            estimate: None,
            adaptive,
            bank,
            tare_nm: 0.0,
            band: {
                let (lo, hi) = flexdamp_model::payload::payload_band_hz(cfg)?;
                MoveShaper::band(lo, hi, cfg.payload.damping_ratio)
            },
            move_id: 0,
            last_seq: None,
        })
    }

    /// The newest estimate that counted.
    pub fn estimate(&self) -> Option<&PayloadEstimate> {
        self.estimate.as_ref()
    }

    /// The payload the active damping design is made for (g).
    pub fn active_g(&self) -> f64 {
        self.adaptive.as_ref().map_or(0.0, |a| a.active_g())
    }

    /// The rig took another payload (the operator's `rig payload`): what was identified no
    /// longer holds, and the next move is made for the whole payload band until the bank has
    /// identified the new one.
    pub fn payload_changed(&mut self) {
        if let Some(a) = self.adaptive.as_mut() {
            a.payload_changed();
        }
        if let Some(b) = self.bank.as_mut() {
            b.reset();
        }
    }

    /// The schedule's state: a new move is followed for the ringing after its end.
    pub fn follow_move(&mut self, st: &SupervisorState) {
        if st.tare_valid != 0 && st.torque_tare_nm.is_finite() {
            self.tare_nm = st.torque_tare_nm;
        }
        if st.move_id == self.move_id {
            return;
        }
        self.move_id = st.move_id;
        if let Some(a) = self.adaptive.as_mut() {
            let afresh = a.move_started_shaped(
                st.move_t0_ns,
                st.move_end_ns(),
                st.move_shaper(),
                st.move_duration_s,
            );
            if let (true, Some(b)) = (afresh, self.bank.as_mut()) {
                b.reset();
            }
        }
    }

    /// The samples since the last call into the identifier. A hole in the sequence or an
    /// unusable sample restarts its window (its model spans consecutive samples), a few lost
    /// samples are bridged; a torque at the sensor's full scale is left out of the fit,
    /// without a reset (a fast move with a heavy payload reaches it). `now_ns` is the
    /// supervisor's time, at which the adaptive rig decides.
    pub fn on_samples(&mut self, samples: &[SensorSample], now_ns: u64) -> Vec<PayloadAction> {
        let mut out = Vec::new();
        for s in samples {
            let clipped_ok = s.flags.contains(SampleFlags::TORQUE_SATURATED)
                && flexdamp_control::pipeline::angle_usable(s)
                && s.torque_nm.is_finite();
            let ok = flexdamp_control::pipeline::usable(s) || clipped_ok;
            // The bank's models follow the angle sample by sample: a lost sample or an
            // unusable one starts them again from rest.
            let consecutive = self.last_seq.is_some_and(|l| s.seq == l + 1);
            if let Some(b) = self.bank.as_mut() {
                if !ok || (self.last_seq.is_some() && !consecutive) {
                    b.reset();
                }
            }
            match self.last_seq {
                _ if !ok => self.identifier.reset(),
                // Out of order or repeated: the model spans consecutive samples only.
                Some(l) if s.seq <= l => self.identifier.reset(),
                Some(l) => {
                    self.identifier
                        .bridge(s.seq - l - 1, s.t_sample_ns, s.angle_rad, s.torque_nm);
                }
                None => {}
            }
            self.last_seq = Some(s.seq);
            if !ok {
                continue;
            }
            if let Some(b) = self.bank.as_mut() {
                b.push(
                    s.angle_rad,
                    s.torque_nm - self.tare_nm,
                    flexdamp_control::pipeline::usable(s),
                );
                let due = self
                    .adaptive
                    .as_ref()
                    .is_some_and(|a| a.bank_due(s.t_sample_ns));
                if let (true, Some(est)) = (due, b.estimate(s.t_sample_ns)) {
                    if let Some(a) = self.adaptive.as_mut() {
                        let step = a.on_bank(now_ns, &est);
                        if a.estimate().is_some_and(|e| e.t_ns == est.t_ns) {
                            // The move's identification: what `rig status` shows.
                            self.estimate = Some(est);
                            out.push(PayloadAction::Publish(est));
                        }
                        act(&mut out, step, &est);
                    }
                }
            }
            if let Some(e) =
                self.identifier
                    .push_clipped(s.t_sample_ns, s.angle_rad, s.torque_nm, clipped_ok)
            {
                self.estimate = Some(e);
                out.push(PayloadAction::Publish(e));
            }
            // The adaptive rig judges every fit by its own window (the one published is the
            // best recent evidence, which may hide the fits after it).
            if let Some(fit) = self.identifier.take_latest() {
                if let Some(step) = self.adaptive.as_mut().map(|a| a.on_estimate(now_ns, &fit)) {
                    act(&mut out, step, &fit);
                }
            }
            // The free-decay fit when it is due, or that it found none (an ARX fit may be
            // held for it).
            if let Some(since) = self
                .adaptive
                .as_mut()
                .and_then(|a| a.decay_fit_due(s.t_sample_ns))
            {
                let decay = self.identifier.decay_estimate(since);
                if let Some(a) = self.adaptive.as_mut() {
                    let step = a.on_decay(now_ns, decay.as_ref());
                    if let Some(e) = a.estimate().copied() {
                        act(&mut out, step, &e);
                    }
                }
            }
        }
        out
    }

    /// How a requested move is made: the adaptive rig shapes an unshaped request itself (for
    /// the estimate it took, its base sped up to the requested peak speed) and holds PD at
    /// its end; an explicit shaper is the operator's, with the requested base, for the newest
    /// estimate. Without the adaptive rig, damping follows the move's end.
    pub fn choose_move(&self, kind: ShaperKind, duration_s: f64) -> Result<MoveChoice, Refusal> {
        match (self.adaptive.as_ref(), kind) {
            (Some(a), ShaperKind::None) => {
                let plan = a.plan_move(duration_s);
                Ok(MoveChoice {
                    shaper: plan.shaper,
                    duration_s: plan.duration_s,
                    damping_at_end: false,
                })
            }
            // The payload band needs no estimate.
            (a, ShaperKind::Si) => Ok(MoveChoice {
                shaper: self.band,
                duration_s,
                damping_at_end: a.is_none(),
            }),
            (a, kind) => Ok(MoveChoice {
                shaper: flexdamp_sim::adaptive::shaper_for(kind, self.estimate.as_ref())
                    .map_err(|detail| Refusal::NoPayloadEstimate { detail })?,
                duration_s,
                damping_at_end: a.is_none(),
            }),
        }
    }

    /// What became of a swap: only the adaptive rig's own scheduled ones count, and a
    /// fallback's switch is a rollback of its design.
    pub fn on_swap(&mut self, reason: SwapReason, outcome: SwapOutcome, now_ns: u64) {
        if let Some(a) = self.adaptive.as_mut() {
            match (reason, outcome) {
                (SwapReason::Payload, o) => a.on_swap(now_ns, o),
                (SwapReason::Fallback, SwapOutcome::Switched) => {
                    a.on_swap(now_ns, SwapOutcome::RolledBack)
                }
                _ => {}
            }
        }
    }

    /// A scheduled design could not even be swapped in.
    pub fn schedule_failed(&mut self, now_ns: u64) {
        if let Some(a) = self.adaptive.as_mut() {
            a.on_swap(now_ns, SwapOutcome::NotReady);
        }
    }

    /// The operator (or a fallback) changed the mode: the operator decides from now on.
    pub fn mode_changed(&mut self) {
        if let Some(a) = self.adaptive.as_mut() {
            a.mode_changed();
        }
    }

    /// The operator swapped in a controller: the presets are made for the bare beam, and the
    /// operator's choice stands until the identification settles elsewhere.
    pub fn operator_swapped(&mut self) {
        if let Some(a) = self.adaptive.as_mut() {
            a.set_active(0.0);
        }
    }

    /// The instance on probation was stopped.
    pub fn probation_over(&mut self) {
        if let Some(a) = self.adaptive.as_mut() {
            a.probation_over();
        }
    }
}

fn act(out: &mut Vec<PayloadAction>, step: Step, e: &PayloadEstimate) {
    if let Some(r) = step.replan {
        out.push(PayloadAction::Replan(r));
    }
    if step.damp {
        out.push(PayloadAction::Damp {
            why: format!(
                "payload identified: {:.3} Hz, {:.0} g ({:.0} % sure)",
                e.first_mode_hz,
                e.added_mass_g,
                100.0 * e.confidence
            ),
        });
    }
    if let Some(g) = step.schedule_g {
        out.push(PayloadAction::ScheduleDesign { g, estimate: *e });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(seq: u64, angle: f64, torque: f64) -> SensorSample {
        SensorSample {
            seq,
            t_sample_ns: seq * 5_000_000,
            angle_rad: angle,
            torque_nm: torque,
            ..SensorSample::default()
        }
    }

    #[test]
    fn without_the_adaptive_rig_an_unshaped_move_ends_in_damping() {
        let m = PayloadMachine::new(&RigConfig::paper(), false, true).unwrap();
        let c = m.choose_move(ShaperKind::None, 1.0).unwrap();
        assert_eq!(c.shaper.kind, ShaperKind::None);
        assert!(c.damping_at_end);
        assert_eq!(c.duration_s, 1.0);
        // A shaped move needs an estimate.
        let e = m.choose_move(ShaperKind::Zvd, 1.0).unwrap_err();
        assert!(
            matches!(e, Refusal::NoPayloadEstimate { ref detail } if detail.contains("no payload estimate")),
            "{e}"
        );
    }

    #[test]
    fn the_adaptive_rig_holds_pd_at_a_moves_end() {
        let m = PayloadMachine::new(&RigConfig::paper(), true, true).unwrap();
        let c = m.choose_move(ShaperKind::None, 1.0).unwrap();
        assert!(!c.damping_at_end);
    }

    #[test]
    fn a_quiet_beam_publishes_nothing_and_bad_samples_are_no_error() {
        let mut m = PayloadMachine::new(&RigConfig::paper(), true, true).unwrap();
        let mut samples: Vec<_> = (1..400).map(|i| sample(i, 0.0, 0.0)).collect();
        samples[100].torque_nm = f64::NAN;
        samples[200].seq = 150; // out of order
        samples.retain(|s| s.seq != 300); // a lost sample
        let acts = m.on_samples(&samples, 2_000_000_000);
        assert!(acts.is_empty(), "{acts:?}");
        assert!(m.estimate().is_none());
    }
}
