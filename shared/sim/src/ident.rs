//! Online identification of the payload (issue 17): the beam's first mode from the measured
//! wrist torque against the measured joint angle, and from it the added mass.
//!
//! Why this way: the torque the wrist sensor measures is the beam's answer to the joint's
//! motion. Taking the encoder's angle as the input of an ARX model
//! τ(k) = Σ aᵢ τ(k−i) + Σ bⱼ θ(k−j) (six poles, seven θ taps, both signals through one
//! low-pass, four stages at 6 Hz) makes the poles of A(z) the beam's modes with its root driven, which
//! depend on the payload and not on the controller. A frequency tracker on τ alone would
//! follow the closed loop's modes; a free-decay fit needs the beam left ringing, and its tail,
//! with the joint held, is biased low by the encoder's quantization. The fit is a batch least
//! squares on the last [`IdentConfig::window_s`] (1.5 s), refitted every 0.1 s: a 13 × 13
//! normal system, no forgetting factor to tune, and the spread of successive fits is a
//! direct confidence.
//!
//! What it needs, measured (tests/ident.rs): the joint moving in the window (0.5° RMS) and
//! the beam ringing at the window's end (0.1 N·m RMS). A PD move gives both: the mode within
//! 0.25–1.0 % from 0 to 200 g and the mass within 6 g, 1.6 s after the move's start. After a
//! move ZVD-shaped for the bare beam (with PD's feed-forward) the first sure fit, its window
//! still holding the move, is 1.0–4.7 % low at 100–200 g, and the adaptive rig takes the free
//! decay instead where that can fit the mode (`experiment::run_adaptive`,
//! [`crate::adaptive`]); at 45 g that move leaves too little ringing to fit, and the
//! identifier stays unsure (a lower ringing threshold, tried, made it sure and 10 % low).
//! Under a damping controller the ringing is gone within a cycle or two and the identifier
//! stays unsure (it says so; it is never sure and wrong there): the adaptive rig lets PD hold
//! a move's end until the ringing is identified ([`crate::adaptive`]). Fits on windows that
//! hold damped data are biased: the adaptive rig takes only fits whose window begins at or
//! after its move's start.
//!
//! The payload under any controller, from the move itself, is the bank of payload models
//! ([`crate::bank`], issue 28), which the adaptive rig now takes its identification from.
//!
//! Off the real-time path: allocates at construction, then works in place.

use flexdamp_model::payload::PayloadMap;
use nalgebra::{DMatrix, DVector};
use std::collections::VecDeque;

/// How the identifier fits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentConfig {
    /// The rate of the samples it is fed (Hz): the loop's.
    pub sample_rate_hz: f64,
    /// The fit's window (s).
    pub window_s: f64,
    /// Refit this often (s).
    pub every_s: f64,
    /// The torque's vibration must exceed this RMS (N·m) for a fit to count: the sensor's
    /// noise and resolution alone fit nothing.
    pub min_rms_nm: f64,
    /// The modes looked for (Hz): the first mode of any payload the map covers lies here.
    pub band_hz: (f64, f64),
    /// A fit whose first mode is damped more than this is not the beam's (its structural
    /// damping is a few per cent): it is refused.
    pub max_damping_ratio: f64,
    /// The joint's motion in the window (RMS about its mean, rad) that a fit needs.
    pub min_joint_rms_rad: f64,
    /// The ringing (torque RMS, N·m) a free-decay fit ([`PayloadIdentifier::decay_estimate`])
    /// needs.
    pub min_decay_rms_nm: f64,
}

impl IdentConfig {
    /// For a loop at `sample_rate_hz` and a torque sensor of `noise_std_nm`. The vibration
    /// must stand 50× above the sensor's noise: below that, the encoder's quantization, seen
    /// through the joint's acceleration (one count over a period squared, times the payload's
    /// inertia: ~0.03 N·m on the paper's rig), and the joint's stiction bias the fit towards
    /// lower, more damped modes (measured on PD-alone decays: 3 % low at 0.2 N·m).
    pub fn for_rig(sample_rate_hz: f64, noise_std_nm: f64) -> Self {
        IdentConfig {
            sample_rate_hz,
            window_s: 1.5,
            every_s: 0.1,
            min_rms_nm: 50.0 * noise_std_nm,
            band_hz: (0.5, 8.0),
            max_damping_ratio: 0.12,
            min_joint_rms_rad: 0.5f64.to_radians(),
            min_decay_rms_nm: 20.0 * noise_std_nm,
        }
    }
}

/// One fit's first mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModeFit {
    /// The mode's undamped natural frequency (Hz).
    pub natural_hz: f64,
    /// Its damping ratio.
    pub damping_ratio: f64,
}

pub use flexdamp_msg::PayloadEstimate;

/// Orders of the ARX model: three modes of A(z) (the first beam modes, which the torque
/// carries, and room for the filter's and the sensor's own dynamics); θ(k) … θ(k−6).
const NA: usize = 6;
const NB: usize = 7;
/// The common low-pass: [`STAGES`] first-order stages at this corner (Hz), above any
/// payload's first mode (≤ 2.6 Hz) and well below the beam's second mode, which a payload at
/// the tip brings down towards 10 Hz. The model's three pole pairs cannot hold the second mode
/// beside the first; left in the data (two stages at 12 Hz, as first built), it biased the
/// first mode by how the move excites it — within 3 % after a plain move, 5–11 % low after a
/// ZVD-shaped one (measured, 100–200 g). Four stages at 6 Hz: within 1 % after a plain move,
/// 0.2–3.3 % after the shaped one.
const LOWPASS_HZ: f64 = 6.0;
const STAGES: usize = 4;
/// Samples after a clipped one whose filtered torque still carries it (the four stages'
/// memory: ~5 samples each at 6 Hz and 200 Hz).
const TAINT: usize = 30;

/// The longest gap in the samples [`PayloadIdentifier::bridge`] bridges (s): 20 samples at
/// 200 Hz. Beyond it the beam may have been struck or moved unseen.
pub const MAX_BRIDGE_S: f64 = 0.1;
/// The zero crossings a free-decay fit ([`PayloadIdentifier::decay_estimate`]) needs.
pub const DECAY_CROSSINGS: usize = 5;
/// How fast a held estimate's confidence fades (s).
const HOLD_S: f64 = 5.0;
/// Fits whose spread the confidence is taken over.
const AGREEING: usize = 3;

/// The online identifier: fed every sample (angle, torque), refits on its window.
#[derive(Debug, Clone)]
pub struct PayloadIdentifier {
    cfg: IdentConfig,
    map: PayloadMap,
    /// (θ, τ) filtered, and whether τ is data (not clipped, not just after a clip).
    window: VecDeque<(f64, f64, bool)>,
    /// The sample time of each window entry (ns).
    times: VecDeque<u64>,
    /// Scratch of the free-decay fit.
    decay_t: Vec<f64>,
    decay_s: Vec<f64>,
    /// Samples still to mark as not data after a clipped one (the filter's memory).
    tainted: usize,
    capacity: usize,
    every: usize,
    since: usize,
    fits: VecDeque<ModeFit>,
    estimate: Option<PayloadEstimate>,
    /// The newest fit that counted, as an estimate, held or not (see
    /// [`PayloadIdentifier::take_latest`]).
    latest: Option<PayloadEstimate>,
    /// First-order low-passes in cascade on both signals ((θ, τ) per stage): filtering
    /// both sides of A(q)τ = B(q)θ by one filter keeps the relation, and takes the
    /// encoder's quantization (white in θ̈, up to Nyquist) out of the fit.
    lowpass: [(f64, f64); STAGES],
    alpha: f64,
    primed: bool,
    /// The last sample pushed, unfiltered (t, θ, τ): what a gap is bridged from.
    last_raw: Option<(u64, f64, f64)>,
    // Scratch of the normal equations.
    ata: DMatrix<f64>,
    atb: DVector<f64>,
}

impl PayloadIdentifier {
    /// An identifier fed at `cfg.sample_rate_hz`, mapping modes to payloads by `map`.
    pub fn new(cfg: IdentConfig, map: PayloadMap) -> Self {
        let capacity = (cfg.window_s * cfg.sample_rate_hz).round().max(40.0) as usize;
        PayloadIdentifier {
            cfg,
            map,
            window: VecDeque::with_capacity(capacity + 1),
            times: VecDeque::with_capacity(capacity + 1),
            decay_t: Vec::with_capacity(capacity),
            decay_s: Vec::with_capacity(capacity),
            tainted: 0,
            capacity,
            every: (cfg.every_s * cfg.sample_rate_hz).round().max(1.0) as usize,
            since: 0,
            fits: VecDeque::with_capacity(AGREEING + 1),
            estimate: None,
            latest: None,
            lowpass: [(0.0, 0.0); STAGES],
            alpha: 1.0 - (-2.0 * std::f64::consts::PI * LOWPASS_HZ / cfg.sample_rate_hz).exp(),
            primed: false,
            last_raw: None,
            ata: DMatrix::zeros(NA + NB, NA + NB),
            atb: DVector::zeros(NA + NB),
        }
    }

    /// The newest estimate (None before the first fit that counted).
    pub fn estimate(&self) -> Option<PayloadEstimate> {
        self.estimate
    }

    /// The newest fit that counted since the last call, whether or not it replaced the
    /// estimate held: what a caller that judges each fit by its own window needs (the
    /// adaptive rig takes one fit per move; the held estimate may come from a window it
    /// refuses and would hide the fits after it).
    pub fn take_latest(&mut self) -> Option<PayloadEstimate> {
        self.latest.take()
    }

    /// Forgets the window and the fits (a gap in the samples: the model spans consecutive
    /// samples only).
    pub fn reset(&mut self) {
        self.primed = false;
        self.last_raw = None;
        self.window.clear();
        self.times.clear();
        self.fits.clear();
        self.since = 0;
    }

    /// The `missing` samples before the one at (`t_ns`, `angle_rad`, `torque_nm`) never
    /// arrived (a loop that missed its period, a reader that fell behind). Up to
    /// [`MAX_BRIDGE_S`] of them are bridged: interpolated between the last sample and this
    /// one and pushed as no data, like clipped ones (their equations, and the filter's memory
    /// of them, stay out of the fit), so that the window goes on. A longer gap, or none to
    /// bridge from, resets. Returns whether it bridged; push the sample itself after it.
    /// Measured: a loaded machine's reader losing a few samples now and then reset the
    /// window every time, and a 150 g payload went unidentified for 15 s.
    pub fn bridge(&mut self, missing: u64, t_ns: u64, angle_rad: f64, torque_nm: f64) -> bool {
        if missing == 0 {
            return true;
        }
        let max = (MAX_BRIDGE_S * self.cfg.sample_rate_hz).round() as u64;
        let Some((t0, th0, tau0)) = self.last_raw else {
            self.reset();
            return false;
        };
        if missing > max || !(angle_rad.is_finite() && torque_nm.is_finite()) || t_ns <= t0 {
            self.reset();
            return false;
        }
        for i in 1..=missing {
            let f = i as f64 / (missing + 1) as f64;
            let t = t0 + ((t_ns - t0) as f64 * f) as u64;
            // A fit due in the bridge is kept as the latest fit (take_latest).
            let _ = self.push_clipped(
                t,
                th0 + f * (angle_rad - th0),
                tau0 + f * (torque_nm - tau0),
                true,
            );
        }
        true
    }

    /// One sample (angle in rad, torque in N·m, at `t_ns`); a refit when due. Returns the new
    /// estimate when a fit counted.
    pub fn push(&mut self, t_ns: u64, angle_rad: f64, torque_nm: f64) -> Option<PayloadEstimate> {
        self.push_clipped(t_ns, angle_rad, torque_nm, false)
    }

    /// [`PayloadIdentifier::push`] of a sample whose torque is at the sensor's full scale
    /// when `clipped`: its equations (and those of the filter's memory after it) are left
    /// out of the fit, and the window goes on. Resetting instead would lose the move that a
    /// heavy payload's fast move clips.
    pub fn push_clipped(
        &mut self,
        t_ns: u64,
        angle_rad: f64,
        torque_nm: f64,
        clipped: bool,
    ) -> Option<PayloadEstimate> {
        if !(angle_rad.is_finite() && torque_nm.is_finite()) {
            self.reset();
            return None;
        }
        if !self.primed {
            self.lowpass = [(angle_rad, torque_nm); STAGES];
            self.primed = true;
        }
        self.last_raw = Some((t_ns, angle_rad, torque_nm));
        let (mut th, mut tau) = (angle_rad, torque_nm);
        for stage in &mut self.lowpass {
            stage.0 += self.alpha * (th - stage.0);
            stage.1 += self.alpha * (tau - stage.1);
            (th, tau) = *stage;
        }
        if clipped {
            self.tainted = TAINT;
        }
        let data = self.tainted == 0;
        self.tainted = self.tainted.saturating_sub(1);
        if self.window.len() == self.capacity {
            self.window.pop_front();
            self.times.pop_front();
        }
        self.window.push_back((th, tau, data));
        self.times.push_back(t_ns);
        self.since += 1;
        if self.window.len() < self.capacity || self.since < self.every {
            return None;
        }
        self.since = 0;
        let (fit, rms) = self.fit()?;
        if rms < self.cfg.min_rms_nm {
            return None;
        }
        if self.fits.len() == AGREEING {
            self.fits.pop_front();
        }
        self.fits.push_back(fit);
        let n = self.fits.len() as f64;
        let mean_f = self.fits.iter().map(|f| f.natural_hz).sum::<f64>() / n;
        let mean_z = self.fits.iter().map(|f| f.damping_ratio).sum::<f64>() / n;
        let spread = self
            .fits
            .iter()
            .map(|f| (f.natural_hz - mean_f).abs())
            .fold(0.0, f64::max)
            / mean_f;
        // Full confidence: AGREEING fits within 0.5 % of each other, the vibration 3× the
        // threshold; none at a 4 % spread.
        let agreement = (1.0 - (spread - 0.005).max(0.0) / 0.035).clamp(0.0, 1.0);
        let excitation = (rms / (3.0 * self.cfg.min_rms_nm)).min(1.0);
        let count = n / AGREEING as f64;
        let mass = self.map.added_mass_g(mean_f);
        let est = PayloadEstimate {
            t_ns,
            first_mode_hz: mean_f,
            damping_ratio: mean_z,
            added_mass_g: mass.unwrap_or(0.0),
            confidence: agreement * excitation.sqrt() * count,
            mass_valid: u32::from(mass.is_some()),
            _reserved: 0,
        };
        self.latest = Some(est);
        // The best recent evidence: a fit replaces the estimate held only when it is at
        // least as sure as the held one still is (its confidence fading with age). As a
        // free decay dies out, the fits on its tail (less sure, and biased low by the
        // encoder's quantization) do not overwrite the fit on its ringing.
        let held = self.estimate.map_or(0.0, |h| {
            let age_s = t_ns.saturating_sub(h.t_ns) as f64 * 1e-9;
            h.confidence * (-age_s / HOLD_S).exp()
        });
        if est.confidence < held {
            return None;
        }
        self.estimate = Some(est);
        Some(est)
    }

    /// A free-decay fit of the filtered torque since `since_ns` (at least 1 s of it, in the
    /// window): the damped frequency from its zero crossings and the damping from its peaks
    /// ([`crate::metrics::identify_free_decay`]), the natural frequency and the mass from
    /// them. For ringing too small for the ARX fit (a move shaped for a payload near the
    /// real one leaves ~10 mm at the tip): measured after a ZVD for the bare beam at 45 g,
    /// 2.225 Hz against 2.229 (the ARX fit there, with its threshold halved, said 2.01). It
    /// needs the joint held (PD after a move: the torque rings at the beam's mode, within
    /// 0.5 % of the clamped one, measured 0–200 g), [`IdentConfig::min_decay_rms_nm`] of
    /// ringing and five zero crossings (1.3 s of data hold them for modes from 1.9 Hz, i.e.
    /// payloads to ~110 g; the ARX fit serves the heavier ones); confidence 1 at twice the
    /// ringing. Not real-time (fills scratch vectors).
    pub fn decay_estimate(&mut self, since_ns: u64) -> Option<PayloadEstimate> {
        self.decay_t.clear();
        self.decay_s.clear();
        for (&t, &(_, tau, data)) in self.times.iter().zip(&self.window) {
            if t >= since_ns && data {
                self.decay_t.push(t.saturating_sub(since_ns) as f64 * 1e-9);
                self.decay_s.push(tau);
            }
        }
        let n = self.decay_s.len();
        if (n as f64) < self.cfg.sample_rate_hz {
            return None;
        }
        let mean = self.decay_s.iter().sum::<f64>() / n as f64;
        let rms = (self
            .decay_s
            .iter()
            .map(|v| (v - mean) * (v - mean))
            .sum::<f64>()
            / n as f64)
            .sqrt();
        if !(rms >= self.cfg.min_decay_rms_nm) {
            return None;
        }
        let fd = crate::metrics::identify_free_decay(&self.decay_t, &self.decay_s)?;
        let zeta = fd.damping_ratio;
        let (lo, hi) = self.cfg.band_hz;
        if fd.crossings < DECAY_CROSSINGS || !(0.0..self.cfg.max_damping_ratio).contains(&zeta) {
            return None;
        }
        let f = fd.frequency_hz / (1.0 - zeta * zeta).sqrt();
        if !(f >= lo && f <= hi) {
            return None;
        }
        let mass = self.map.added_mass_g(f);
        Some(PayloadEstimate {
            t_ns: *self.times.back()?,
            first_mode_hz: f,
            damping_ratio: zeta,
            added_mass_g: mass.unwrap_or(0.0),
            confidence: (rms / (2.0 * self.cfg.min_decay_rms_nm)).min(1.0),
            mass_valid: u32::from(mass.is_some()),
            _reserved: 0,
        })
    }

    /// The least-squares ARX fit on the window, means removed; its first mode in the band
    /// and the ringing's RMS (the torque's over the window's last quarter).
    fn fit(&mut self) -> Option<(ModeFit, f64)> {
        let n = self.window.len();
        let (mut mt, mut mth) = (0.0, 0.0);
        for &(th, tau, _) in &self.window {
            mth += th;
            mt += tau;
        }
        mt /= n as f64;
        mth /= n as f64;
        // The ringing: the torque's RMS over the window's last quarter, about its own mean.
        // The move's rigid-body torque (I_p θ̈) is large whether the beam rings or not, and a
        // window whose ringing has died out fits the quantization-biased tail of the decay.
        let tail = n / 4;
        let tail_mean = self.window.iter().skip(n - tail).map(|w| w.1).sum::<f64>() / tail as f64;
        let rms = (self
            .window
            .iter()
            .skip(n - tail)
            .map(|&(_, tau, _)| (tau - tail_mean) * (tau - tail_mean))
            .sum::<f64>()
            / tail as f64)
            .sqrt();
        // The joint must have moved in the window: a free decay with the joint held leaves
        // the θ side of the model empty, and the fit on the torque alone is biased low as
        // the decay dies out (measured: 2–3 % within 1.5 s).
        let theta_rms = (self
            .window
            .iter()
            .map(|&(th, _, _)| (th - mth) * (th - mth))
            .sum::<f64>()
            / n as f64)
            .sqrt();
        if theta_rms < self.cfg.min_joint_rms_rad {
            return None;
        }
        self.ata.fill(0.0);
        self.atb.fill(0.0);
        let start = NA.max(NB - 1);
        let mut phi = [0.0; NA + NB];
        for k in start..n {
            if (k - NA..=k).any(|j| !self.window[j].2) {
                continue;
            }
            let (past, taps) = phi.split_at_mut(NA);
            for (i, p) in past.iter_mut().enumerate() {
                *p = self.window[k - 1 - i].1 - mt;
            }
            for (j, p) in taps.iter_mut().enumerate() {
                *p = self.window[k - j].0 - mth;
            }
            let y = self.window[k].1 - mt;
            for (r, pr) in phi.iter().enumerate() {
                self.atb[r] += pr * y;
                for (c, pc) in phi.iter().enumerate() {
                    self.ata[(r, c)] += pr * pc;
                }
            }
        }
        // A touch of ridge: a joint at rest makes the θ columns collinear.
        let scale = (0..NA + NB).map(|i| self.ata[(i, i)]).fold(0.0, f64::max);
        for i in 0..NA + NB {
            self.ata[(i, i)] += 1e-10 * scale.max(f64::MIN_POSITIVE);
        }
        let theta = self.ata.clone().cholesky()?.solve(&self.atb);
        // Poles: roots of zⁿ − a₁zⁿ⁻¹ − … − aₙ, the companion matrix's eigenvalues.
        let mut comp = DMatrix::<f64>::zeros(NA, NA);
        for i in 0..NA {
            comp[(0, i)] = theta[i];
        }
        for i in 1..NA {
            comp[(i, i - 1)] = 1.0;
        }
        let ts = 1.0 / self.cfg.sample_rate_hz;
        let (lo, hi) = self.cfg.band_hz;
        let max_zeta = self.cfg.max_damping_ratio;
        let fit = comp
            .complex_eigenvalues()
            .iter()
            .filter(|z| z.im > 0.0 && z.norm() > 0.0)
            .map(|z| {
                let s = z.ln() / ts;
                ModeFit {
                    natural_hz: s.norm() / (2.0 * std::f64::consts::PI),
                    damping_ratio: -s.re / s.norm(),
                }
            })
            .filter(|m| {
                m.natural_hz >= lo
                    && m.natural_hz <= hi
                    && (0.0..max_zeta).contains(&m.damping_ratio)
            })
            .min_by(|a, b| a.damping_ratio.total_cmp(&b.damping_ratio))?;
        Some((fit, rms))
    }
}
