//! The payload-aware rig (issues 17 and 28): what it does with the online payload estimate
//! ([`crate::ident`], [`crate::bank`]) — the shaper of each move, when damping takes over
//! after a move, and when the damping design is rescheduled for another payload.
//!
//! Since issue 28 (docs/model.md §13), with [`AdaptiveConfig::for_payloads`]: a move made with
//! no confident estimate (the start's, the first after [`Adaptive::payload_changed`]) is the
//! SI shaper over the rig's payload band, every move's end is held with PD's torque feedback
//! (`flexdamp_msg::HoldLaw::TorqueFeedback`, set by the caller), the bank of payload models
//! identifies the payload from the move itself ([`Adaptive::on_bank`]), and no damping design
//! takes over at rest. The band move does not wait for its end to use what the bank learns:
//! the bank starts afresh with it, and its first sure estimate during the move re-plans the
//! move's remaining impulses for the identified mode ([`Step::replan`], docs/model.md §13.9).
//! [`AdaptiveConfig::for_rig`] alone is the issue-17 policy below.
//!
//! Pure: estimates, moves and swap outcomes in, decisions out, the time handed in. The
//! supervisor runs it live (its shell performs the decisions: a state, a swap); the offline
//! experiment (`experiment::run_adaptive`) runs the same code on the loop's sample clock.
//!
//! The policy, from what was measured (docs/model.md §12):
//! - **A move with a confident estimate is shaped** (ZVD) for the estimated mode and PD holds
//!   its end: PD after a ZVD-shaped move rests in 0.69–0.90 s from 0 to 200 g, every damping
//!   design after the same move in 1.6–2.8 s (their friction-compensated limit cycle of
//!   1–1.4 mm keeps the tip near the ±2 mm band). The tip rests when the shaped move ends, so
//!   its base is shortened to end it within [`AdaptiveConfig::move_budget_s`], never beyond
//!   the requested peak speed, and PD feeds the model's inverse forward along it
//!   (`flexdamp_control::MoveFeedForward`): 0.67–0.75 s from 0 to 200 g.
//! - **A move without one is the paper's move, and PD holds its end until the beam's ringing
//!   has been identified**: under damping the ringing is gone before the identifier can see
//!   it. Damping takes over at the first confident estimate whose ringing part lies after
//!   the move's end (the same rule stops the ringing a move shaped for a stale payload
//!   leaves). That estimate is the move's one identification: later fits, on windows with
//!   damping in them, are biased, and are not taken until the next move.
//! - **The damping design follows the payload**: an estimate that settles more than
//!   [`AdaptiveConfig::margin_g`] away from the active design's payload schedules the design
//!   for the estimate (rounded to [`AdaptiveConfig::round_g`]). The margin is the hysteresis:
//!   the identification's own error (within 6 g after a plain move, 17 g after one shaped for
//!   another payload, measured) stays inside it, so estimates
//!   jittering about a boundary never flap the controller; and no two requests come within
//!   [`AdaptiveConfig::dwell_s`]. A design that was not ready in time or was rolled back by
//!   runtime assurance is not asked for again (for an estimate within the margin of it) for
//!   [`AdaptiveConfig::refuse_s`].

use crate::ident::IdentConfig;
use flexdamp_control::shaping::Shaper;
use flexdamp_msg::{PayloadEstimate, ShaperKind};

/// The least confidence an estimate needs to shape a move or schedule a design.
pub const MIN_CONFIDENCE: f64 = 0.5;

/// A move's input shaper and the mode (or band) it is made for.
pub use flexdamp_msg::MoveShaper;

/// No shaping.
pub const UNSHAPED: MoveShaper = MoveShaper::NONE;

/// The shaper of kind `kind` for the mode `estimate` holds, or why not (an explicit request:
/// the operator's `rig move --shaper`, or the adaptive rig's own).
pub fn shaper_for(
    kind: ShaperKind,
    estimate: Option<&PayloadEstimate>,
) -> Result<MoveShaper, String> {
    if kind == ShaperKind::None {
        return Ok(UNSHAPED);
    }
    if kind == ShaperKind::Si {
        return Err(
            "the SI shaper is made for the rig's payload band (payload.range_g), not for an \
             estimate"
                .into(),
        );
    }
    match estimate {
        Some(e) if e.confidence >= MIN_CONFIDENCE && e.first_mode_hz.is_finite() => Ok(
            MoveShaper::mode(kind, e.first_mode_hz, e.damping_ratio.clamp(0.0, 0.5)),
        ),
        Some(e) => Err(format!(
            "no payload estimate to shape the move for: the last one is {:.0} % sure (at \
             least {:.0} % needed); make a PD move or strike the beam in PD so that it rings",
            100.0 * e.confidence,
            100.0 * MIN_CONFIDENCE
        )),
        None => Err(
            "no payload estimate to shape the move for yet: make a PD move or strike the beam \
             in PD so that it rings"
                .into(),
        ),
    }
}

/// The shortest (base) move the supervisor accepts (s): a shaped move's base is never
/// shortened below it, so that a request it accepts is never refused for its planned base.
pub const SHORTEST_MOVE_S: f64 = 0.05;

/// [`AdaptiveConfig::move_budget_s`] on the paper's rig: the rest target (0.8 s) less
/// the 50 ms the PD-held tip takes to come within ±2 mm once the shaped move has ended.
pub const MOVE_BUDGET_S: f64 = 0.75;

/// The adaptive rig's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveConfig {
    /// The shaper of a move made for a confident estimate.
    pub shaper: ShaperKind,
    /// A shaped move is planned to end within this long of its start (s): its base is the
    /// requested one where that fits, and shorter where it does not, down to the base whose
    /// shaped move has the requested peak speed
    /// ([`flexdamp_control::shaping::Shaper::speed_matched_base_s`]; half the requested for a
    /// ZVD), never faster. None: the requested base always. The trade, measured (docs/model.md
    /// §12.5): the tip rests when the shaped move ends (base + one period for a ZVD: 0.91 s at
    /// 200 g with the paper's 0.3 s), and a shorter base swings it further during the move
    /// (at 0 g, 33 mm with 0.3 s, 66 mm with 0.15 s).
    pub move_budget_s: Option<f64>,
    /// A design is scheduled when the estimate is this far from the active design's payload
    /// (g).
    pub margin_g: f64,
    /// Scheduled designs are made for the estimate rounded to this (g).
    pub round_g: f64,
    /// The least time between two scheduled designs (s).
    pub dwell_s: f64,
    /// How long a design that failed is not asked for again (s).
    pub refuse_s: f64,
    /// The confidence the move's one identification needs. Measured (with the identifier's
    /// first filter) with 90 %: the third agreeing fit comes 0.1–0.2 s later, but at 150 g it
    /// never came and the beam was left to PD; 50 % (the default) takes the first fit.
    /// Nothing takes over without an identification: a well-shaped move leaves nothing to
    /// identify, and damping switched on at rest starts its limit cycle (measured: rest
    /// 0.80 → 3.8 s at 200 g with a 2 s time-out).
    pub take_confidence: f64,
    /// An estimate is evidence of ringing after a move when its window's ringing part (the
    /// identifier's last quarter) lies after the move's end: this long after it (s).
    pub ringing_after_s: f64,
    /// The identifier's window (s): a fit is taken only once its window holds nothing from
    /// before the move's start, when the rig may have been damping.
    pub window_s: f64,
    /// With no fit taken this long after the move's end (s), a free-decay fit of the
    /// ringing since the move's end is asked for
    /// ([`crate::ident::PayloadIdentifier::decay_estimate`]).
    pub decay_after_s: f64,
    /// An ARX fit that would be taken before the free-decay fit is due is held until then,
    /// when the free decay can be fitted ([`Adaptive::decay_can_fit`]), and the free decay is
    /// taken instead where it comes, the held ARX fit where it does not. Why: the ARX fit's
    /// window still holds the move, and after a move shaped (with PD's feed-forward) for
    /// another payload that biases it low by how much of the move it holds (100 g read as
    /// 124 g, −4.7 %; 150 and 200 g −2.2 and −1.3 %), where the free decay of the PD-held
    /// beam is within 0.5 %. The cost: damping takes over up to 0.7 s later after that move.
    pub prefer_free_decay: bool,
    /// The shaper of a move made before any confident estimate: [`ShaperKind::Si`] over the
    /// rig's payload band ([`AdaptiveConfig::for_payloads`]), or none (the paper's move).
    pub unknown: MoveShaper,
    /// That move is planned to end within this long of its start (s), as
    /// [`AdaptiveConfig::move_budget_s`] does for a known payload's.
    pub unknown_budget_s: Option<f64>,
    /// Damping takes over once the move's ringing is identified (issue 17). Off where every
    /// move's end is held with torque feedback: the damping designs' friction-bound limit
    /// cycle at rest is what that hold takes away (issue 28).
    pub damp_after_identification: bool,
}

impl AdaptiveConfig {
    /// For the identifier `ident`: a ZVD within a 0.75 s budget, a 30 g margin (the identification's measured error
    /// is within 6–17 g from 0 to 200 g), designs at 5 g steps, 5 s between two, a failed
    /// design left alone for 60 s, 90 % confidence to be taken, ringing looked for in the
    /// identifier's last quarter.
    pub fn for_rig(ident: &IdentConfig) -> Self {
        AdaptiveConfig {
            shaper: ShaperKind::Zvd,
            move_budget_s: Some(MOVE_BUDGET_S),
            margin_g: 30.0,
            round_g: 5.0,
            dwell_s: 5.0,
            refuse_s: 60.0,
            take_confidence: MIN_CONFIDENCE,
            ringing_after_s: ident.window_s / 4.0,
            window_s: ident.window_s,
            decay_after_s: ident.window_s,
            prefer_free_decay: true,
            unknown: MoveShaper::NONE,
            unknown_budget_s: None,
            damp_after_identification: true,
        }
    }

    /// [`AdaptiveConfig::for_rig`] for the payloads `cfg` carries (issue 28): a move made
    /// before any payload is identified is shaped ([`ShaperKind::Si`]) for the band of their
    /// first modes (`payload.range_g`) and planned to end within [`UNKNOWN_BUDGET_S`], and no
    /// damping design takes over at rest (the rig holds every move's end with torque
    /// feedback, `flexdamp_msg::HoldLaw::TorqueFeedback`).
    pub fn for_payloads(
        ident: &IdentConfig,
        cfg: &flexdamp_model::config::RigConfig,
    ) -> Result<Self, flexdamp_model::config::ConfigError> {
        let (lo, hi) = flexdamp_model::payload::payload_band_hz(cfg)?;
        Ok(AdaptiveConfig {
            unknown: MoveShaper::band(lo, hi, cfg.payload.damping_ratio),
            unknown_budget_s: Some(UNKNOWN_BUDGET_S),
            damp_after_identification: false,
            ..AdaptiveConfig::for_rig(ident)
        })
    }
}

/// [`AdaptiveConfig::unknown_budget_s`] on the paper's rig (s): the SI shaper over 0–200 g
/// lasts 0.74 s, its base no shorter than the requested peak speed allows.
pub const UNKNOWN_BUDGET_S: f64 = 0.85;

/// How a move is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovePlan {
    /// The input shaper and the mode it is made for.
    pub shaper: MoveShaper,
    /// The base move's duration (s): the requested one, or shorter for a shaped move
    /// ([`AdaptiveConfig::move_budget_s`]).
    pub duration_s: f64,
    /// PD → damping at the (shaped) move's end; otherwise PD holds it.
    pub damping_at_end: bool,
}

/// What became of a scheduled design's swap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwapOutcome {
    /// The design answers the loop.
    Switched,
    /// It never became ready (or could not be started): the active design stays.
    NotReady,
    /// Runtime assurance rolled it back to the design it replaced.
    RolledBack,
}

/// What the shell does for an estimate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Step {
    /// Switch to damping now (the ringing after a move has been identified).
    pub damp: bool,
    /// Swap to the damping design for this payload (g), with reason "payload".
    pub schedule_g: Option<f64>,
    /// Re-plan the moving move's shaper for the mode identified during it
    /// ([`flexdamp_msg::SupervisorState::move_replan_ns`]).
    pub replan: Option<Replan>,
}

/// A move's shaper re-planned mid-move for the mode the payload bank identified during it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Replan {
    /// From this sample time on (ns).
    pub switch_ns: u64,
    /// The identified first mode (Hz).
    pub hz: f64,
    /// Its damping ratio.
    pub zeta: f64,
    /// The tail's span (s): the shortest that keeps the move within [`REPLAN_SPEED_MARGIN`]
    /// of its planned peak speed.
    pub span_s: f64,
    /// The payload the bank identified (g), for the event.
    pub added_mass_g: f64,
}

/// How sure the payload bank must be, during a move made for the whole payload band, for the
/// move's shaper to be re-planned for its estimate. Measured (docs/model.md §13.9): the
/// bank's estimates 0.2–0.35 s into the SI move at 90 % are within 2 g at 45 and 300 g; at
/// 85 % one read 45 g as 55 g.
pub const REPLAN_CONFIDENCE: f64 = 0.9;

/// A re-plan needs two sure estimates at least this far apart (ns) that agree within
/// [`REPLAN_AGREE_G`]. Measured (seeds 1–6, 0–300 g): the worst first move 0.800 → 0.765 s
/// (the bare beam's and 25 g's 0.79–0.80 → 0.715–0.72 s; 100 and 300 g 20–40 ms later).
pub const REPLAN_AGREE_NS: u64 = 25_000_000;

/// How far apart (g) the two estimates of [`REPLAN_AGREE_NS`] may be.
pub const REPLAN_AGREE_G: f64 = 5.0;

/// How much faster than the band move was planned (its peak speed, the requested one) a
/// re-planned move may run: the tail puts what the band move had left of the move into half
/// a period of the identified mode. Measured (docs/model.md §13.9, seeds 1–6, 0–300 g): with
/// 1.0 no tail is short enough at 25 and 45 g (1.03 s, as without re-plan) and the heavier
/// payloads' tails stretch (up to 1.18 s); 1.25: 0.88 s at worst; 1.5: 0.80 s, the first
/// moves' peak voltage ≤ 3.7 V (the later moves' 3.8 V); unbounded: 0.745 s and 5.07 V.
pub const REPLAN_SPEED_MARGIN: f64 = 1.5;

/// The re-plan takes effect this long after the estimate asking for it (ns): the state it
/// is published in reaches every loop process before then (the supervisor publishes at
/// once; the estimator reads the state every sample).
pub const REPLAN_LEAD_NS: u64 = 20_000_000;

/// Whether an estimate can be acted on at all: sure enough, its mass valid, finite.
fn usable(est: &PayloadEstimate) -> bool {
    est.confidence >= MIN_CONFIDENCE
        && est.mass_valid == 1
        && est.added_mass_g.is_finite()
        && est.first_mode_hz.is_finite()
}

/// The free-decay fit starts this long after the move's end (s): the end's transient gone.
pub const DECAY_SETTLE_S: f64 = 0.2;

/// How far low the ARX fit after a shaped move reads the mode, at most (measured: 4.7 % at
/// 100 g), for [`Adaptive::decay_can_fit`].
pub const ARX_LOW_BIAS: f64 = 0.05;

/// At most this many failed designs are remembered (the oldest is forgotten).
const REFUSED: usize = 8;

/// The adaptive rig's decisions.
#[derive(Debug, Clone)]
pub struct Adaptive {
    cfg: AdaptiveConfig,
    /// The newest confident estimate.
    estimate: Option<PayloadEstimate>,
    /// The payload the design answering the loop was made for (g).
    active_g: f64,
    /// A scheduled design not yet switched or given up: (its payload, the one it replaces).
    pending: Option<(f64, f64)>,
    /// Switched and not yet judged by probation: (its payload, the one it replaced).
    probation: Option<(f64, f64)>,
    last_request_ns: Option<u64>,
    /// Designs that failed: (payload, when).
    refused: Vec<(f64, u64)>,
    /// After an unshaped or shaped move held by PD: damping once ringing is identified after
    /// this instant.
    watch_after_ns: Option<u64>,
    /// The watched move's end, until its free-decay fit has been asked for.
    decay_from_ns: Option<u64>,
    /// The first ARX fit that would have been taken, held until the free-decay fit is due
    /// ([`AdaptiveConfig::prefer_free_decay`]).
    candidate: Option<PayloadEstimate>,
    /// Whether the rig has a damping design to take over at all.
    has_design: bool,
    /// The watched move's end: the payload bank's first confident estimate from then on is
    /// the move's identification ([`Adaptive::on_bank`]).
    bank_from_ns: Option<u64>,
    /// A move made for the whole payload band is under way, from its start to its end (ns):
    /// the bank's first estimate sure enough ([`REPLAN_CONFIDENCE`]) re-plans it.
    replan_window: Option<(u64, u64)>,
    /// That move's shaper and base (s), for the re-planned tail's span.
    replan_move: Option<(MoveShaper, f64)>,
    /// The first sure estimate during it, which a second must agree with.
    replan_first: Option<PayloadEstimate>,
}

impl Adaptive {
    /// The active design made for `active_g` (the deployment's preset: 0 g); `has_design`
    /// false for a PD-only deployment (moves are shaped, nothing is scheduled or damped).
    pub fn new(cfg: AdaptiveConfig, active_g: f64, has_design: bool) -> Self {
        Adaptive {
            cfg,
            estimate: None,
            active_g,
            pending: None,
            probation: None,
            last_request_ns: None,
            refused: Vec::with_capacity(REFUSED),
            watch_after_ns: None,
            decay_from_ns: None,
            candidate: None,
            has_design,
            bank_from_ns: None,
            replan_window: None,
            replan_move: None,
            replan_first: None,
        }
    }

    /// Its settings.
    pub fn config(&self) -> &AdaptiveConfig {
        &self.cfg
    }

    /// The payload the active design was made for (g).
    pub fn active_g(&self) -> f64 {
        self.active_g
    }

    /// The newest confident estimate.
    pub fn estimate(&self) -> Option<&PayloadEstimate> {
        self.estimate.as_ref()
    }

    /// A scheduled design still in its swap (g).
    pub fn pending_g(&self) -> Option<f64> {
        self.pending.map(|p| p.0)
    }

    /// A move is about to start: its shaper (for the confident estimate, if any) and whether
    /// damping takes over at its end (never: PD holds, see the module's policy); once it has
    /// begun, [`Adaptive::move_started`] says when it ends.
    /// `requested_s` is the base move's requested duration. Not real-time.
    pub fn plan_move(&self, requested_s: f64) -> MovePlan {
        let (shaper, budget) = match shaper_for(self.cfg.shaper, self.estimate.as_ref()) {
            Ok(s) => (s, self.cfg.move_budget_s),
            Err(_) => (self.cfg.unknown, self.cfg.unknown_budget_s),
        };
        let duration_s = match (Shaper::of(&shaper), budget) {
            // A request that is not a duration stays the operator's, to be refused as such.
            (Some(s), Some(budget))
                if s.duration_s() > 0.0 && requested_s.is_finite() && requested_s > 0.0 =>
            {
                (budget - s.duration_s())
                    .min(requested_s)
                    .max(s.speed_matched_base_s(requested_s))
                    .max(requested_s.min(SHORTEST_MOVE_S))
            }
            _ => requested_s,
        };
        MovePlan {
            shaper,
            duration_s,
            damping_at_end: false,
        }
    }

    /// The move planned by [`Adaptive::plan_move`] begins at `start_ns` and ends at
    /// `end_ns`. The next confident estimate on the ringing after it, from a window that
    /// holds nothing from before its start, is taken (and damping takes over then). Measured
    /// without the second condition: a window holding the damped rest before the move read
    /// 150 g as 208 g.
    pub fn move_started(&mut self, start_ns: u64, end_ns: u64) {
        self.move_started_shaped(start_ns, end_ns, MoveShaper::NONE, 0.0);
    }

    /// [`Adaptive::move_started`] for a move shaped by `shaper` on a base of `base_s`: one
    /// made for the whole payload band with no estimate (the SI) is re-planned once the bank
    /// identifies the payload during it ([`Adaptive::on_bank`]). Returns whether the payload
    /// bank starts afresh (then its window holds this move only: measured, with the rest
    /// before it in its window the bank was sure 0.6 s into the move, without it 0.25–0.4 s).
    pub fn move_started_shaped(
        &mut self,
        start_ns: u64,
        end_ns: u64,
        shaper: MoveShaper,
        base_s: f64,
    ) -> bool {
        let ringing = end_ns + (self.cfg.ringing_after_s * 1e9) as u64;
        let clean = start_ns + (self.cfg.window_s * 1e9) as u64;
        self.watch_after_ns = Some(ringing.max(clean));
        self.decay_from_ns = Some(end_ns);
        self.candidate = None;
        self.bank_from_ns = Some(end_ns);
        let band = self.estimate.is_none()
            && shaper.kind == ShaperKind::Si
            && Shaper::of(&shaper).is_some()
            && base_s.is_finite()
            && base_s > 0.0;
        self.replan_window = band.then_some((start_ns, end_ns));
        self.replan_move = band.then_some((shaper, base_s));
        self.replan_first = None;
        band
    }

    /// The re-plan an estimate during the band move that began at `from_ns` asks for, if any:
    /// a sure one that agrees with one [`REPLAN_AGREE_NS`] before it (a first one alone read
    /// the bare beam as 11 g 0.18 s into the move, measured), for its mode and the band's
    /// damping (the bank fits the mass, not the damping). Once per move.
    fn replan_for(&mut self, now_ns: u64, est: &PayloadEstimate, from_ns: u64) -> Option<Replan> {
        if !usable(est) || est.confidence < REPLAN_CONFIDENCE {
            return None;
        }
        let agreed = self.replan_first.is_some_and(|f| {
            est.t_ns >= f.t_ns + REPLAN_AGREE_NS
                && (est.added_mass_g - f.added_mass_g).abs() <= REPLAN_AGREE_G
        });
        if !agreed {
            // Too soon after the first keeps the first; a disagreeing one starts again.
            if self
                .replan_first
                .is_none_or(|f| est.t_ns >= f.t_ns + REPLAN_AGREE_NS)
            {
                self.replan_first = Some(*est);
            }
            return None;
        }
        self.replan_first = None;
        self.replan_window = None;
        let switch_ns = now_ns.max(est.t_ns) + REPLAN_LEAD_NS;
        let hz = est.first_mode_hz;
        let zeta = if est.damping_ratio > 0.0 {
            est.damping_ratio.clamp(0.0, 0.5)
        } else {
            self.cfg.unknown.zeta
        };
        let switch_s = switch_ns.saturating_sub(from_ns) as f64 * 1e-9;
        self.replan_span(switch_s, hz, zeta).map(|span_s| Replan {
            switch_ns,
            hz,
            zeta,
            span_s,
            added_mass_g: est.added_mass_g,
        })
    }

    /// The re-planned tail's span for the moving band move re-planned `switch_s` into it for
    /// a mode of `hz`, `zeta`: the shortest, from a ZV's half period up in steps of a tenth of
    /// it, whose shaped move is within [`REPLAN_SPEED_MARGIN`] of the band move's planned peak
    /// speed; None if none within three half periods is.
    fn replan_span(&self, switch_s: f64, hz: f64, zeta: f64) -> Option<f64> {
        let (shaper, base_s) = self.replan_move?;
        let planned = Shaper::of(&shaper)?;
        let limit = planned.peak_speed(base_s) * REPLAN_SPEED_MARGIN;
        let min = flexdamp_control::shaping::replan_span_s(hz, zeta)?;
        (0..=20)
            .map(|k| min * (1.0 + 0.1 * f64::from(k)))
            .find(|&span| {
                planned
                    .replanned(switch_s, hz, zeta, span)
                    .is_some_and(|r| r.peak_speed(base_s) <= limit)
            })
    }

    /// Whether an estimate of the payload bank ([`crate::bank`]) is awaited at sample time
    /// `t_ns`: the watched move has ended and nothing has been taken for it yet, or a move
    /// made for the band is under way and not yet re-planned.
    pub fn bank_due(&self, t_ns: u64) -> bool {
        self.bank_from_ns.is_some_and(|from| t_ns >= from)
            || self
                .replan_window
                .is_some_and(|(from, to)| t_ns >= from && t_ns < to)
    }

    /// The payload bank's estimate at `now_ns` (issue 28): the first sure one from the watched
    /// move's end on is the move's identification, taken as [`Adaptive::on_estimate`] takes an
    /// ARX fit. The bank identifies the payload from the move itself, whatever holds it
    /// (torque feedback, damping), where the ARX fit needs the beam left ringing under PD.
    ///
    /// During a move made for the whole band, the first estimate at [`REPLAN_CONFIDENCE`]
    /// that agrees with one [`REPLAN_AGREE_NS`] before it re-plans the move's shaper for the
    /// mode it holds ([`Step::replan`], from [`REPLAN_LEAD_NS`] on); it is not the move's
    /// identification (the move is not over).
    pub fn on_bank(&mut self, now_ns: u64, est: &PayloadEstimate) -> Step {
        if let Some((from, to)) = self.replan_window {
            if est.t_ns >= from && est.t_ns < to {
                return Step {
                    replan: self.replan_for(now_ns, est, from),
                    ..Step::default()
                };
            }
        }
        if self.bank_from_ns.is_none_or(|from| est.t_ns < from)
            || !usable(est)
            || est.confidence < self.cfg.take_confidence
        {
            return Step::default();
        }
        self.take(now_ns, est)
    }

    /// Whether to ask for a free-decay fit now: the move's identification has not been
    /// taken [`AdaptiveConfig::decay_after_s`] after its end (its ringing too small for the
    /// ARX fit, or an ARX fit held for it). Once per move; the fit (or that there is none)
    /// goes to [`Adaptive::on_decay`], from the instant returned (the move's end plus
    /// [`DECAY_SETTLE_S`]).
    pub fn decay_fit_due(&mut self, now_ns: u64) -> Option<u64> {
        let end = self.decay_from_ns?;
        self.watch_after_ns?;
        if now_ns < end + (self.cfg.decay_after_s * 1e9) as u64 {
            return None;
        }
        self.decay_from_ns = None;
        Some(end + (DECAY_SETTLE_S * 1e9) as u64)
    }

    /// Whether the free-decay fit due after a move could fit a mode the ARX fit says is
    /// `mode_hz`: its five zero crossings (two and a half periods, the first crossing
    /// anywhere in the first half) within the data it is given
    /// ([`AdaptiveConfig::decay_after_s`] less [`DECAY_SETTLE_S`]: modes from 1.92 Hz),
    /// allowing for the ARX fit reading up to [`ARX_LOW_BIAS`] low.
    pub fn decay_can_fit(&self, mode_hz: f64) -> bool {
        let data_s = self.cfg.decay_after_s - DECAY_SETTLE_S;
        let periods = crate::ident::DECAY_CROSSINGS as f64 / 2.0;
        data_s > 0.0 && mode_hz * (1.0 + ARX_LOW_BIAS) >= periods / data_s
    }

    /// The payload was changed (the gripper took another one, the operator's
    /// `rig payload`): the estimate no longer holds, and the next move is made for the
    /// whole payload band ([`AdaptiveConfig::unknown`]) until the new one is identified.
    pub fn payload_changed(&mut self) {
        self.estimate = None;
        self.candidate = None;
    }

    /// Damping was switched on or off by someone else (the operator, a fallback): nothing to
    /// watch for.
    pub fn mode_changed(&mut self) {
        self.watch_after_ns = None;
        self.decay_from_ns = None;
        self.candidate = None;
        self.bank_from_ns = None;
        self.replan_window = None;
        self.replan_move = None;
        self.replan_first = None;
    }

    /// The free-decay fit asked for by [`Adaptive::decay_fit_due`] at `now_ns`, or None
    /// when it found none: it is taken if it is sure enough, and otherwise the ARX fit held
    /// for it, if any. The estimate taken, if one was, is [`Adaptive::estimate`] afterwards.
    pub fn on_decay(&mut self, now_ns: u64, decay: Option<&PayloadEstimate>) -> Step {
        let held = self.candidate.take();
        if self.watch_after_ns.is_none() {
            return Step::default();
        }
        match decay {
            Some(e) if usable(e) && e.confidence >= self.cfg.take_confidence => {
                self.take(now_ns, e)
            }
            _ => held.map_or_else(Step::default, |c| self.take(now_ns, &c)),
        }
    }

    /// A new estimate from the identifier at `now_ns`.
    pub fn on_estimate(&mut self, now_ns: u64, est: &PayloadEstimate) -> Step {
        let step = Step::default();
        if !usable(est) {
            return step;
        }
        // One identification per move, on the ringing after it while PD holds: fits whose
        // window still holds the move are less sure of the mode, and fits on a window with
        // damping in it are biased (measured: 150 g read as 62 g once h2-tuned damps).
        match self.watch_after_ns {
            Some(after) if est.t_ns >= after && est.confidence >= self.cfg.take_confidence => {}
            _ => return step,
        }
        if self.cfg.prefer_free_decay
            && self.decay_from_ns.is_some()
            && self.decay_can_fit(est.first_mode_hz)
        {
            // The first: later windows hold damping-free data too, but the damping that
            // follows the take then starts later (measured: at 150 g the newest fit, 1.6 %
            // low, rested in 1.7 s for two seeds in three).
            self.candidate.get_or_insert(*est);
            return step;
        }
        self.take(now_ns, est)
    }

    /// The move's one identification is `est`: damping takes over, and the design is
    /// scheduled if `est` is far enough from the active one's payload.
    fn take(&mut self, now_ns: u64, est: &PayloadEstimate) -> Step {
        let mut step = Step::default();
        self.watch_after_ns = None;
        self.decay_from_ns = None;
        self.bank_from_ns = None;
        self.estimate = Some(*est);
        step.damp = self.has_design && self.cfg.damp_after_identification;
        if !self.has_design || self.pending.is_some() {
            return step;
        }
        let g = est.added_mass_g;
        if (g - self.active_g).abs() <= self.cfg.margin_g {
            return step;
        }
        if let Some(t) = self.last_request_ns {
            if now_ns.saturating_sub(t) < (self.cfg.dwell_s * 1e9) as u64 {
                return step;
            }
        }
        let refuse_ns = (self.cfg.refuse_s * 1e9) as u64;
        self.refused
            .retain(|&(_, at)| now_ns.saturating_sub(at) < refuse_ns);
        if self
            .refused
            .iter()
            .any(|&(r, _)| (g - r).abs() <= self.cfg.margin_g)
        {
            return step;
        }
        let target = ((g / self.cfg.round_g).round() * self.cfg.round_g).max(0.0);
        self.pending = Some((target, self.active_g));
        self.last_request_ns = Some(now_ns);
        step.schedule_g = Some(target);
        step
    }

    /// What became of the scheduled design's swap (or of the one on probation).
    pub fn on_swap(&mut self, now_ns: u64, outcome: SwapOutcome) {
        match outcome {
            SwapOutcome::Switched => {
                if let Some((g, before)) = self.pending.take() {
                    self.active_g = g;
                    self.probation = Some((g, before));
                }
            }
            SwapOutcome::NotReady => {
                if let Some((g, _)) = self.pending.take() {
                    self.refuse(g, now_ns);
                }
            }
            SwapOutcome::RolledBack => {
                if let Some((g, before)) = self.probation.take() {
                    self.active_g = before;
                    self.refuse(g, now_ns);
                }
            }
        }
    }

    /// The design on probation passed it (or another swap ended it).
    pub fn probation_over(&mut self) {
        self.probation = None;
    }

    /// Someone else (the operator) swapped to a design made for `active_g`: a scheduled swap
    /// in progress was superseded.
    pub fn set_active(&mut self, active_g: f64) {
        self.active_g = active_g;
        self.pending = None;
        self.probation = None;
    }

    fn refuse(&mut self, g: f64, now_ns: u64) {
        if self.refused.len() == REFUSED {
            self.refused.remove(0);
        }
        self.refused.push((g, now_ns));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    /// The rig's settings, an ARX fit taken at once (the free-decay preference has its own
    /// test).
    fn cfg() -> AdaptiveConfig {
        AdaptiveConfig {
            prefer_free_decay: false,
            ..AdaptiveConfig::for_rig(&IdentConfig::for_rig(200.0, 0.002))
        }
    }

    fn est(t_ns: u64, g: f64, confidence: f64) -> PayloadEstimate {
        PayloadEstimate {
            t_ns,
            first_mode_hz: 2.56 - g * 0.005,
            damping_ratio: 0.02,
            added_mass_g: g,
            confidence,
            mass_valid: 1,
            _reserved: 0,
        }
    }

    /// At `t_ns`, an estimate on the ringing after a move (its fit's window clear of it).
    fn hear(a: &mut Adaptive, t_ns: u64, g: f64, confidence: f64) -> Step {
        a.move_started(t_ns, t_ns);
        a.on_estimate(t_ns, &est(t_ns + 2 * S, g, confidence))
    }

    /// A move made for the whole band is re-planned once, by the bank's first estimate during
    /// it at [`REPLAN_CONFIDENCE`] that agrees with one [`REPLAN_AGREE_NS`] before it, from
    /// [`REPLAN_LEAD_NS`] later, for the mode it holds (the band's damping where the bank fits
    /// none); the move's identification is still the first sure estimate after its end. A
    /// move made for a known payload is not re-planned.
    #[test]
    fn a_band_move_is_replanned_once_by_two_agreeing_sure_estimates_during_it() {
        let rig = flexdamp_model::config::RigConfig::paper();
        let ident = IdentConfig::for_rig(200.0, 0.002);
        let mut a = Adaptive::new(
            AdaptiveConfig::for_payloads(&ident, &rig).unwrap(),
            0.0,
            false,
        );
        let band = a.plan_move(0.3);
        assert_eq!(band.shaper.kind, ShaperKind::Si);
        let (start, end) = (10 * S, 10 * S + 860_000_000);
        assert!(
            a.move_started_shaped(start, end, band.shaper, band.duration_s),
            "bank afresh"
        );
        assert!(!a.bank_due(start - 1));
        assert!(
            a.bank_due(start + S / 5),
            "the bank is heard during the move"
        );
        let during = start + 300_000_000;
        let unsure = est(during, 45.0, 0.85);
        assert_eq!(a.on_bank(during, &unsure), Step::default());
        let mut first = est(during + 5_000_000, 60.0, 0.95);
        assert_eq!(
            a.on_bank(during + 5_000_000, &first),
            Step::default(),
            "one alone"
        );
        // Disagreeing (15 g apart): the newer one starts again; too soon: waits.
        first = est(during + 30_000_000, 45.0, 0.95);
        assert_eq!(a.on_bank(during + 30_000_000, &first), Step::default());
        let soon = est(during + 40_000_000, 45.0, 0.95);
        assert_eq!(a.on_bank(during + 40_000_000, &soon), Step::default());
        let mut sure = est(during + 55_000_000, 46.0, 0.95);
        sure.damping_ratio = 0.0;
        let step = a.on_bank(during + 57_000_000, &sure);
        let r = step.replan.expect("re-planned");
        assert_eq!(r.switch_ns, during + 57_000_000 + REPLAN_LEAD_NS);
        assert_eq!(r.added_mass_g, 46.0);
        assert_eq!(r.hz, sure.first_mode_hz);
        assert_eq!(r.zeta, rig.payload.damping_ratio);
        // The tail within the margin of the band move's planned speed, no shorter than a ZV.
        let si = Shaper::of(&band.shaper).unwrap();
        let switch_s = (r.switch_ns - start) as f64 * 1e-9;
        let tail = si.replanned(switch_s, r.hz, r.zeta, r.span_s).unwrap();
        let peak = si.peak_speed(band.duration_s);
        assert!(tail.peak_speed(band.duration_s) <= peak * REPLAN_SPEED_MARGIN);
        assert!(r.span_s >= flexdamp_control::shaping::replan_span_s(r.hz, r.zeta).unwrap());
        assert!(!step.damp && step.schedule_g.is_none());
        assert!(a.estimate().is_none(), "not the move's identification");
        let again = est(during + 50_000_000, 45.0, 0.99);
        assert!(
            a.on_bank(during + 50_000_000, &again).replan.is_none(),
            "once"
        );
        // After its end: the identification, as before, and the next move is made for it.
        let after = est(end + 10_000_000, 44.0, 0.96);
        let step = a.on_bank(end + 10_000_000, &after);
        assert!(step.replan.is_none());
        assert_eq!(a.estimate().map(|e| e.added_mass_g), Some(44.0));
        let known = a.plan_move(0.3);
        assert_eq!(known.shaper.kind, ShaperKind::Zvd);
        let t = 20 * S;
        assert!(!a.move_started_shaped(t, t + 750_000_000, known.shaper, known.duration_s));
        let later = est(20 * S + 300_000_000, 44.0, 0.99);
        assert!(a.on_bank(20 * S + 300_000_000, &later).replan.is_none());
    }

    /// With the rig's settings, an ARX fit of a mode the free decay can fit is held until
    /// the free decay is due: the free decay is taken where it comes, the first held ARX fit
    /// where it does not; a mode too low for the free decay is taken at once.
    #[test]
    fn an_arx_fit_waits_for_the_free_decay_when_that_can_fit_the_mode() {
        let rig = AdaptiveConfig::for_rig(&IdentConfig::for_rig(200.0, 0.002));
        assert!(rig.prefer_free_decay);
        let mut a = Adaptive::new(rig, 0.0, true);
        // est(_, 80 g): 2.16 Hz, which the free decay fits; est(_, 160 g): 1.76 Hz, not.
        assert!(a.decay_can_fit(est(0, 80.0, 1.0).first_mode_hz));
        assert!(!a.decay_can_fit(est(0, 160.0, 1.0).first_mode_hz));
        a.move_started(0, S / 2);
        assert_eq!(
            a.on_estimate(2 * S, &est(2 * S, 80.0, 1.0)),
            Step::default()
        );
        assert_eq!(
            a.on_estimate(S * 21 / 10, &est(S * 21 / 10, 90.0, 1.0)),
            Step::default()
        );
        assert!(a.estimate().is_none(), "held, not taken");
        assert_eq!(a.decay_fit_due(S), None, "not yet due");
        let since = a
            .decay_fit_due(2 * S)
            .expect("due 1.5 s after the move's end");
        assert_eq!(since, S / 2 + (DECAY_SETTLE_S * 1e9) as u64);
        let step = a.on_decay(2 * S, Some(&est(2 * S, 100.0, 1.0)));
        assert!(step.damp);
        assert_eq!(step.schedule_g, Some(100.0), "the free decay's payload");
        assert_eq!(a.estimate().map(|e| e.added_mass_g), Some(100.0));
        // The next move: no free decay comes, and the first held ARX fit is taken.
        a.on_swap(3 * S, SwapOutcome::Switched);
        a.probation_over();
        a.move_started(10 * S, 10 * S + S / 2);
        assert_eq!(
            a.on_estimate(12 * S, &est(12 * S, 60.0, 1.0)),
            Step::default()
        );
        assert_eq!(
            a.on_estimate(12 * S + S / 10, &est(12 * S + S / 10, 55.0, 1.0)),
            Step::default()
        );
        assert!(a.decay_fit_due(12 * S).is_some());
        let step = a.on_decay(12 * S, None);
        assert!(step.damp);
        assert_eq!(step.schedule_g, Some(60.0));
        // A heavy payload's mode is taken at once.
        a.move_started(20 * S, 20 * S + S / 2);
        let step = a.on_estimate(22 * S, &est(22 * S, 160.0, 1.0));
        assert!(step.damp);
        assert_eq!(a.estimate().map(|e| e.added_mass_g), Some(160.0));
        assert_eq!(
            a.decay_fit_due(30 * S),
            None,
            "taken: no free decay asked for"
        );
    }

    #[test]
    fn a_move_is_shaped_only_for_a_confident_estimate_and_pd_holds_its_end() {
        let mut a = Adaptive::new(cfg(), 0.0, true);
        assert_eq!(
            a.plan_move(0.3),
            MovePlan {
                shaper: UNSHAPED,
                duration_s: 0.3,
                damping_at_end: false
            }
        );
        hear(&mut a, S, 40.0, 0.3);
        assert_eq!(
            a.plan_move(0.3).shaper,
            UNSHAPED,
            "a 30 % sure estimate shapes nothing"
        );
        hear(&mut a, 2 * S, 40.0, 0.95);
        let p = a.plan_move(0.3);
        assert_eq!(p.shaper.kind, ShaperKind::Zvd);
        assert!((p.shaper.hz - (2.56 - 0.2)).abs() < 1e-12);
        assert!(!p.damping_at_end);
        // A ZVD for 2.36 Hz adds 0.42 s: the requested 0.3 s base fits the 0.75 s budget.
        assert!((p.duration_s - 0.3).abs() < 1e-12, "{}", p.duration_s);
        // For 1.76 Hz (0.57 s) the base is shortened to fit it; for 1.5 Hz (0.67 s) it would
        // have to be faster than the requested peak speed: the ZVD's middle impulse is half
        // the move, its sub-moves apart, so it stops at half the base.
        hear(&mut a, 3 * S, 160.0, 0.95);
        let p = a.plan_move(0.3);
        let added = flexdamp_msg::shaper_duration_s(&p.shaper);
        assert!((p.duration_s + added - MOVE_BUDGET_S).abs() < 1e-9);
        assert!(
            p.duration_s > 0.15 && p.duration_s < 0.3,
            "{}",
            p.duration_s
        );
        hear(&mut a, 4 * S, 212.0, 0.95);
        let base = a.plan_move(0.3).duration_s;
        assert!((base - 0.15).abs() < 1e-3, "{base}");
        let mut plain = Adaptive::new(
            AdaptiveConfig {
                move_budget_s: None,
                ..cfg()
            },
            0.0,
            true,
        );
        hear(&mut plain, 2 * S, 40.0, 0.95);
        let p = plain.plan_move(0.3);
        assert_eq!((p.shaper.kind, p.duration_s), (ShaperKind::Zvd, 0.3));
        // A short request is never planned shorter than the supervisor accepts, and one it
        // refuses stays the operator's own.
        hear(&mut a, 5 * S, 240.0, 0.95);
        // 1.36 Hz: the ZVD adds 0.74 s, the speed-matched base of 0.06 s is 0.03 s.
        assert_eq!(a.plan_move(0.06).duration_s, SHORTEST_MOVE_S);
        assert_eq!(a.plan_move(0.01).duration_s, 0.01);
        assert!(a.plan_move(f64::NAN).duration_s.is_nan());
    }

    #[test]
    fn damping_takes_over_once_the_ringing_after_the_move_is_identified() {
        let mut a = Adaptive::new(cfg(), 0.0, true);
        a.move_started(9 * S, 10 * S);
        // A fit whose window still holds the move: not the ringing after it.
        assert!(!a.on_estimate(10 * S, &est(10 * S, 0.0, 0.9)).damp);
        // Ringing in the window's last quarter, and the window clear of the rest before.
        let after = 9 * S + 1_500_000_000;
        // One whose window still holds the rest before the move.
        a.move_started(9 * S, 9 * S + 300_000_000);
        assert!(!a.on_estimate(10 * S, &est(10 * S, 0.0, 0.9)).damp);
        a.move_started(9 * S, 10 * S);
        assert!(
            !a.on_estimate(after, &est(after, 0.0, 0.4)).damp,
            "not sure enough"
        );
        assert!(a.on_estimate(after, &est(after, 0.0, 0.9)).damp);
        assert!(
            !a.on_estimate(after + S, &est(after + S, 90.0, 0.9)).damp,
            "once"
        );
        assert_eq!(
            a.estimate().map(|e| e.added_mass_g),
            Some(0.0),
            "one identification per move: the fit on a window with damping in it is not taken"
        );
        // The operator switched modes: nothing is watched.
        a.move_started(19 * S, 20 * S);
        a.mode_changed();
        assert!(!a.on_estimate(22 * S, &est(22 * S, 0.0, 0.9)).damp);
        // PD alone: never.
        let mut pd = Adaptive::new(cfg(), 0.0, false);
        pd.move_started(9 * S, 10 * S);
        let s = pd.on_estimate(12 * S, &est(12 * S, 150.0, 0.9));
        assert_eq!(s, Step::default());
    }

    #[test]
    fn a_free_decay_fit_is_asked_for_once_when_no_fit_came_after_the_move() {
        let mut a = Adaptive::new(cfg(), 0.0, true);
        a.move_started(9 * S, 10 * S);
        assert_eq!(a.decay_fit_due(11 * S), None, "too soon");
        assert_eq!(
            a.decay_fit_due(11 * S + 500_000_000),
            Some(10 * S + 200_000_000)
        );
        assert_eq!(a.decay_fit_due(12 * S), None, "once");
        // Its estimate is taken like a fit's.
        let t = 11 * S + 500_000_000;
        assert!(a.on_estimate(t, &est(t, 45.0, 1.0)).damp);
        // A fit taken in time: none asked for.
        a.move_started(19 * S, 20 * S);
        let t = 20 * S + 600_000_000;
        assert!(a.on_estimate(t, &est(t, 45.0, 1.0)).damp);
        assert_eq!(a.decay_fit_due(22 * S), None);
        // The operator switched modes: none either.
        a.move_started(29 * S, 30 * S);
        a.mode_changed();
        assert_eq!(a.decay_fit_due(32 * S), None);
    }

    #[test]
    fn a_design_is_scheduled_beyond_the_margin_only_and_rounded() {
        let mut a = Adaptive::new(cfg(), 0.0, true);
        for g in [0.0, 19.0, 30.0] {
            assert_eq!(hear(&mut a, S, g, 1.0).schedule_g, None, "{g} g");
        }
        assert_eq!(hear(&mut a, S, 143.2, 0.4).schedule_g, None, "unsure");
        let mut invalid = est(S, 143.2, 1.0);
        invalid.mass_valid = 0;
        assert_eq!(a.on_estimate(S, &invalid).schedule_g, None, "off the map");
        assert_eq!(hear(&mut a, S, 143.2, 1.0).schedule_g, Some(145.0));
        assert_eq!(a.pending_g(), Some(145.0));
        // One at a time: nothing while it is in its swap.
        assert_eq!(hear(&mut a, 2 * S, 60.0, 1.0).schedule_g, None);
        a.on_swap(3 * S, SwapOutcome::Switched);
        assert_eq!(a.active_g(), 145.0);
        assert_eq!(a.pending_g(), None);
    }

    #[test]
    fn estimates_jittering_about_the_margin_never_flap_the_design() {
        let mut a = Adaptive::new(cfg(), 0.0, true);
        assert_eq!(hear(&mut a, S, 150.0, 1.0).schedule_g, Some(150.0));
        a.on_swap(2 * S, SwapOutcome::Switched);
        a.probation_over();
        // The identification's spread about the new payload stays inside the margin.
        let mut t = 3 * S;
        for g in [131.0, 169.0, 140.0, 178.0, 122.0, 150.0] {
            t += 10 * S;
            assert_eq!(hear(&mut a, t, g, 1.0).schedule_g, None, "{g} g");
        }
        // A real change, past the dwell.
        t += 10 * S;
        assert_eq!(hear(&mut a, t, 60.0, 1.0).schedule_g, Some(60.0));
    }

    #[test]
    fn no_two_designs_are_scheduled_within_the_dwell() {
        let mut a = Adaptive::new(cfg(), 0.0, true);
        assert_eq!(hear(&mut a, S, 150.0, 1.0).schedule_g, Some(150.0));
        a.on_swap(2 * S, SwapOutcome::Switched);
        assert_eq!(hear(&mut a, 3 * S, 60.0, 1.0).schedule_g, None);
        assert_eq!(hear(&mut a, 6 * S + 1, 60.0, 1.0).schedule_g, Some(60.0));
    }

    #[test]
    fn a_rolled_back_design_returns_to_the_one_it_replaced_and_is_not_asked_for_again() {
        let mut a = Adaptive::new(cfg(), 0.0, true);
        assert_eq!(hear(&mut a, S, 150.0, 1.0).schedule_g, Some(150.0));
        a.on_swap(2 * S, SwapOutcome::Switched);
        a.on_swap(3 * S, SwapOutcome::RolledBack);
        assert_eq!(a.active_g(), 0.0, "back on the design it replaced");
        // The same payload again, past the dwell: not asked for within the refusal time…
        for t in [10 * S, 40 * S, 62 * S] {
            assert_eq!(hear(&mut a, t, 160.0, 1.0).schedule_g, None, "{t}");
        }
        // …but another payload is.
        assert_eq!(hear(&mut a, 62 * S, 90.0, 1.0).schedule_g, Some(90.0));
        a.on_swap(63 * S, SwapOutcome::NotReady);
        assert_eq!(a.active_g(), 0.0);
        // After the refusal time (and the dwell) the first one may be tried again.
        assert_eq!(hear(&mut a, 70 * S, 150.0, 1.0).schedule_g, Some(150.0));
    }

    #[test]
    fn an_operators_swap_supersedes_a_scheduled_one() {
        let mut a = Adaptive::new(cfg(), 0.0, true);
        hear(&mut a, S, 150.0, 1.0);
        a.set_active(0.0);
        assert_eq!(a.pending_g(), None);
        a.on_swap(2 * S, SwapOutcome::Switched);
        assert_eq!(
            a.active_g(),
            0.0,
            "the superseded swap's outcome changes nothing"
        );
    }

    #[test]
    fn an_explicit_shaper_needs_a_confident_estimate() {
        let sure = est(S, 100.0, 0.9);
        assert_eq!(
            shaper_for(ShaperKind::Zvd, Some(&sure)),
            Ok(MoveShaper::mode(ShaperKind::Zvd, sure.first_mode_hz, 0.02))
        );
        let e = shaper_for(ShaperKind::Zvd, Some(&est(S, 100.0, 0.2))).unwrap_err();
        assert!(e.contains("20 % sure"), "{e}");
        assert!(shaper_for(ShaperKind::Zv, None).is_err());
        assert_eq!(shaper_for(ShaperKind::None, None), Ok(UNSHAPED));
    }
}
