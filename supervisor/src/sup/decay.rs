//! The decay test: does the closed loop damp its vibration *between* excitations? It replaces
//! a trend across windows (issue 13's growth test, which took three knocks in 2 s for a loop
//! going unstable: issue 30) by a sequential test on the vibration's envelope.
//!
//! The envelope is the wrist torque's peak-to-peak swing over the newest `window` (0.5 s,
//! more than a period of the beam's first mode with any payload of the design range), halved
//! and updated every block of `block` (0.1 s). Over a whole period the swing is the vibration's
//! amplitude whatever its phase and mean (a tare, a drift), and higher modes barely move it;
//! a crest-by-crest estimate did not (they made neighbouring crests differ by ×4, seen live).
//! The log-ratio `g_k = ln(a_k / a_{k−1})` from one block to the next is then the loop's decay:
//!
//! - a damped loop between excitations: `g ≤ 0`, −1.15 over a window for h2-tuned on the
//!   paper's rig (75 % gone in 0.6 s), 0 while the biggest crest is still in the window;
//! - a loop on a wrong model (a first mode 40 % low, seen live): `g ≈ +0.034`, ×1.4 per second;
//! - an excitation (a strike, a knock, a restart's takeover): the envelope jumps ×1.3 or more
//!   within one block or two (×3.7 per second, against ×1.4 for the wrong model), and the
//!   block after the jump is left out with it (the swing completes within half a period).
//!
//! The statistic is a one-sided CUSUM (Page 1954; Basseville & Nikiforov 1993, §2.2) of the
//! log-growth over the blocks that are not excitations: `S_k = max(0, S_{k−1} + g_k − ν)`,
//! with drift ν per block. An excitation's own jump is left out (the energy came from
//! outside), but the growth already summed is kept: a loop going unstable under a storm of
//! knocks still sums its growth between them. A damped loop pulls `S` back to 0 once a
//! strike's crest has left the window. It trips when `S ≥ ln(growth_total)` after `S` has
//! stayed above 0 for `growth_min`: growth sustained over several periods, not one knock
//! landing at a lucky phase.
//!
//! Why a CUSUM: among tests of a change in mean with a given false-alarm rate, it has the
//! least worst-case delay (Lorden 1971). The drift ν makes a steady vibration (a friction
//! limit cycle, noise at the floor) drift `S` down: `S` is then the largest excursion of
//! `ln(a_n / a_m) − ν (n − m)`, whose noise does not grow with `n − m` (the log-ratios
//! telescope), so the false-alarm rate of a steady signal is set by the floor's signal to
//! noise, not by how long it runs.
//!
//! Fast growth (blocks each rising by more than the excitation ratio) is not summed by the
//! CUSUM; `fast_blocks` such blocks in a row with a total above `fast_total` trip on their
//! own. A strike raises the envelope over two or three blocks (its first crest, then the
//! opposite one), and the blocks after it hold or fall, so ten in a row take four strikes
//! 0.25 s apart, each landing in phase and each at least doubling the vibration.
//!
//! Pure: fed the wrist torque and the sample's time; never allocates.

/// The most blocks a window holds.
pub const MAX_BLOCKS: usize = 32;

/// The decay test's thresholds, in the rig's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecayThresholds {
    /// Envelopes (half the swing) below this (N·m) are noise: not judged, the test restarts.
    pub floor_nm: f64,
    /// The envelope's update step (ns).
    pub block_ns: u64,
    /// The envelope's span, in blocks (≤ [`MAX_BLOCKS`]).
    pub window_blocks: usize,
    /// A block whose envelope rose by this factor or more is an excitation.
    pub excitation_ratio: f64,
    /// The CUSUM's drift per block (log).
    pub drift: f64,
    /// The CUSUM's threshold, as a growth factor.
    pub growth_total: f64,
    /// The CUSUM must have been above 0 this long (ns) to trip.
    pub growth_min_ns: u64,
    /// Blocks in a row each rising by the excitation ratio that trip by themselves …
    pub fast_blocks: u32,
    /// … when their rise sums to this (×).
    pub fast_total: f64,
}

/// Why the decay test trips.
#[derive(Debug, Clone, PartialEq)]
pub struct DecayTrip {
    /// The growth the CUSUM summed (×) or the fast run's growth.
    pub growth: f64,
    /// The blocks it was summed over.
    pub blocks: u32,
    /// The envelope now (N·m).
    pub amplitude_nm: f64,
    /// True for the fast-growth rule.
    pub fast: bool,
    /// The block before the growth began (ns).
    pub onset_ns: u64,
    /// Excitations seen while the CUSUM was summing.
    pub excitations: u32,
}

/// One envelope update, for a replay's trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    /// The block's end (ns).
    pub t_ns: u64,
    /// The envelope: half the torque's swing over the window (N·m).
    pub amplitude_nm: f64,
    /// ln(a_k / a_{k−1}).
    pub log_ratio: f64,
    /// Whether the block was an excitation (its rise not counted).
    pub excitation: bool,
    /// The CUSUM after it (log).
    pub cusum: f64,
}

/// The vibration-growth test on the wrist torque's envelope: a CUSUM of its log-growth
/// between excitations.
#[derive(Debug, Clone)]
pub struct DecayTest {
    k: DecayThresholds,
    /// The block being summed: its start, max and min, samples in it.
    block: (u64, f64, f64, u32),
    /// The newest blocks' (max, min), a ring; how many are filled; the next slot.
    ring: [(f64, f64); MAX_BLOCKS],
    filled: usize,
    next: usize,
    last_amp: Option<(f64, u64)>,
    /// The envelope two blocks back, and whether the previous block jumped.
    amp_before: Option<f64>,
    excited_before: bool,
    cusum: f64,
    cusum_t0_ns: u64,
    cusum_n: u32,
    cusum_excitations: u32,
    rising: u32,
    rising_log: f64,
    rising_t0_ns: u64,
    last_excitation_ns: Option<u64>,
    newest: Option<Envelope>,
}

impl DecayTest {
    /// A test with thresholds `k`, nothing seen yet.
    pub fn new(k: DecayThresholds) -> Self {
        DecayTest {
            k,
            block: (0, f64::NEG_INFINITY, f64::INFINITY, 0),
            ring: [(0.0, 0.0); MAX_BLOCKS],
            filled: 0,
            next: 0,
            last_amp: None,
            amp_before: None,
            excited_before: false,
            cusum: 0.0,
            cusum_t0_ns: 0,
            cusum_n: 0,
            cusum_excitations: 0,
            rising: 0,
            rising_log: 0.0,
            rising_t0_ns: 0,
            last_excitation_ns: None,
            newest: None,
        }
    }

    /// Forgets everything (a new instance, a new mode).
    pub fn reset(&mut self) {
        *self = DecayTest::new(self.k);
    }

    /// The CUSUM now, as a growth factor (1 = no growth summed).
    pub fn growth(&self) -> f64 {
        self.cusum.exp()
    }

    /// The newest envelope update.
    pub fn newest(&self) -> Option<Envelope> {
        self.newest
    }

    /// When the newest excitation's block closed.
    pub fn last_excitation_ns(&self) -> Option<u64> {
        self.last_excitation_ns
    }

    fn restart_growth(&mut self) {
        self.cusum = 0.0;
        self.cusum_n = 0;
        self.cusum_excitations = 0;
        self.rising = 0;
        self.rising_log = 0.0;
    }

    /// A sample: the wrist torque (N·m) at `t_ns`. Returns a trip when a block closes on
    /// one. Never allocates.
    pub fn on_sample(&mut self, torque_nm: f64, t_ns: u64) -> Option<DecayTrip> {
        if !torque_nm.is_finite() {
            return None;
        }
        if self.block.3 == 0 {
            self.block.0 = t_ns;
        }
        let mut trip = None;
        if t_ns.saturating_sub(self.block.0) >= self.k.block_ns && self.block.3 > 0 {
            let (_, hi, lo, _) = self.block;
            self.ring[self.next] = (hi, lo);
            let n = self.k.window_blocks.clamp(1, MAX_BLOCKS);
            self.next = (self.next + 1) % n;
            self.filled = (self.filled + 1).min(n);
            if self.filled == n {
                let hi = self.ring[..n]
                    .iter()
                    .map(|b| b.0)
                    .fold(f64::NEG_INFINITY, f64::max);
                let lo = self.ring[..n]
                    .iter()
                    .map(|b| b.1)
                    .fold(f64::INFINITY, f64::min);
                trip = self.on_envelope(0.5 * (hi - lo), t_ns);
            }
            self.block = (t_ns, f64::NEG_INFINITY, f64::INFINITY, 0);
        }
        self.block.1 = self.block.1.max(torque_nm);
        self.block.2 = self.block.2.min(torque_nm);
        self.block.3 += 1;
        trip
    }

    fn on_envelope(&mut self, amp: f64, t_ns: u64) -> Option<DecayTrip> {
        let (prev_amp, prev_t) = self.last_amp.replace((amp, t_ns))?;
        let before_prev = self.amp_before.replace(prev_amp);
        if amp < self.k.floor_nm {
            self.restart_growth();
            self.newest = Some(Envelope {
                t_ns,
                amplitude_nm: amp,
                log_ratio: 0.0,
                excitation: false,
                cusum: 0.0,
            });
            return None;
        }
        let g = (amp / prev_amp.max(1e-12)).ln();
        // A jump over one block or two (a strike at a block's end shows its first crest in
        // one block and the opposite one in the next), and the block after it (the swing
        // completes within half a period): energy from outside.
        let ratio = self.k.excitation_ratio.ln();
        let jump = g >= ratio || before_prev.is_some_and(|b| (amp / b.max(1e-12)).ln() >= ratio);
        let excitation = jump || self.excited_before;
        self.excited_before = jump;
        if jump {
            if self.rising == 0 {
                self.rising_t0_ns = prev_t;
                self.rising_log = 0.0;
            }
            self.rising += 1;
            self.rising_log += g.max(0.0);
        } else {
            self.rising = 0;
            self.rising_log = 0.0;
        }
        let mut trip = None;
        if excitation {
            self.last_excitation_ns = Some(t_ns);
            if self.cusum > 0.0 {
                self.cusum_excitations += 1;
            }
        } else {
            let before = self.cusum;
            self.cusum = (self.cusum + g - self.k.drift).max(0.0);
            if self.cusum == 0.0 {
                self.cusum_n = 0;
                self.cusum_excitations = 0;
            } else {
                if before == 0.0 {
                    self.cusum_t0_ns = prev_t;
                }
                self.cusum_n += 1;
            }
            if self.cusum > 0.0
                && self.cusum >= self.k.growth_total.ln()
                && t_ns.saturating_sub(self.cusum_t0_ns) >= self.k.growth_min_ns
            {
                trip = Some(DecayTrip {
                    growth: self.cusum.exp(),
                    blocks: self.cusum_n,
                    amplitude_nm: amp,
                    fast: false,
                    onset_ns: self.cusum_t0_ns,
                    excitations: self.cusum_excitations,
                });
            }
        }
        if trip.is_none()
            && self.rising >= self.k.fast_blocks
            && self.rising_log >= self.k.fast_total.ln()
        {
            trip = Some(DecayTrip {
                growth: self.rising_log.exp(),
                blocks: self.rising,
                amplitude_nm: amp,
                fast: true,
                onset_ns: self.rising_t0_ns,
                excitations: 0,
            });
        }
        self.newest = Some(Envelope {
            t_ns,
            amplitude_nm: amp,
            log_ratio: g,
            excitation,
            cusum: self.cusum,
        });
        if trip.is_some() {
            self.restart_growth();
        }
        trip
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 5_000_000;

    fn k() -> DecayThresholds {
        DecayThresholds {
            floor_nm: 0.02,
            block_ns: 100_000_000,
            window_blocks: 5,
            excitation_ratio: 1.3,
            drift: 0.01,
            growth_total: 1.5,
            growth_min_ns: 1_500_000_000,
            fast_blocks: 10,
            fast_total: 3.0,
        }
    }

    /// Deterministic noise, uniform in ±2 mN·m.
    fn noise(n: u64) -> f64 {
        0.002 * ((n * 7919 % 1000) as f64 / 500.0 - 1.0)
    }

    /// `x(t)` at 200 Hz for `seconds`: the first trip and when.
    fn run(x: impl Fn(f64) -> f64, seconds: f64) -> Option<(DecayTrip, f64)> {
        let mut d = DecayTest::new(k());
        for n in 1..=(seconds * 200.0) as u64 {
            let t = n as f64 * 0.005;
            if let Some(trip) = d.on_sample(0.3 + x(t) + noise(n), n * P) {
                return Some((trip, t));
            }
        }
        None
    }

    /// A damped 2.7 Hz mode struck at each of `strikes` (time, amplitude N·m, phase rad).
    fn struck(t: f64, strikes: &[(f64, f64)], tau_s: f64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * 2.7;
        strikes
            .iter()
            .filter(|(t0, _)| t >= *t0)
            .map(|(t0, a)| a * (-(t - t0) / tau_s).exp() * (w * (t - t0)).sin())
            .sum()
    }

    #[test]
    fn repeated_strikes_on_a_damped_loop_never_trip() {
        // Three knocks in 2 s (what issue 30 recorded), then storms: 2–5 strikes within 3 s,
        // up to 0.35 N·m (a 0.05 N·s strike), at every spacing from 0.2 s, on the slowest
        // preset's decay (75 % in 0.6 s).
        assert_eq!(
            run(
                |t| struck(t, &[(1.0, 0.2), (2.0, 0.2), (3.1, 0.2)], 0.43),
                10.0
            ),
            None
        );
        for spacing in [0.2, 0.25, 0.3, 0.37, 0.45, 0.6, 0.8, 1.1, 1.5] {
            for amps in [[0.35, 0.35, 0.35, 0.35, 0.35], [0.05, 0.1, 0.2, 0.3, 0.35]] {
                let s: Vec<(f64, f64)> = (0..5)
                    .map(|i| (1.0 + spacing * i as f64, amps[i]))
                    .collect();
                assert_eq!(
                    run(|t| struck(t, &s, 0.43), 12.0),
                    None,
                    "{spacing} s {amps:?}"
                );
            }
        }
        // A 10 s storm at pseudo-random 0.2–1.5 s intervals, amplitudes 0.02–0.35 N·m.
        let mut s = Vec::new();
        let (mut t, mut n) = (0.5, 1u64);
        while t < 10.5 {
            n = n
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (n >> 33) as f64 / (1u64 << 31) as f64;
            let v = ((n >> 11) & 0xffff) as f64 / 65536.0;
            s.push((t, 0.02 + 0.33 * v));
            t += 0.2 + 1.3 * u;
        }
        assert_eq!(run(|t| struck(t, &s, 0.43), 14.0), None);
    }

    #[test]
    fn a_steady_small_vibration_and_noise_never_trip() {
        assert_eq!(run(|_| 0.0, 60.0), None);
        let w = 2.0 * std::f64::consts::PI * 2.7;
        for a in [0.01, 0.02, 0.03, 0.1, 0.7] {
            assert_eq!(run(|t| a * (w * t).sin(), 60.0), None, "{a}");
        }
    }

    #[test]
    fn a_restart_transient_then_strikes_never_trips() {
        // The takeover: 0.2 s with no damping (the vibration held, a small kick), then
        // damping again, and strikes on it.
        let x = |t: f64| {
            let tau = if (2.0..2.2).contains(&t) { 5.0 } else { 0.43 };
            struck(t, &[(1.0, 0.2), (2.2, 0.05), (2.6, 0.2), (3.4, 0.2)], tau)
        };
        assert_eq!(run(x, 10.0), None);
    }

    #[test]
    fn slow_growth_trips_within_two_seconds_of_its_onset() {
        // ×1.4 per second from 17 mm (0.03 N·m): the wrong-model design, seen live.
        let w = 2.0 * std::f64::consts::PI * 2.7;
        let (trip, t) = run(|t| 0.03 * 1.4f64.powf(t) * (w * t).sin(), 10.0).expect("a trip");
        assert!(!trip.fast, "{trip:?}");
        assert!(trip.growth >= 1.5, "{trip:?}");
        assert!((1.5..3.0).contains(&t), "tripped at {t} s");
        // The same loop struck three times: each strike's response grows as the loop does
        // (the loop is linear), and the test forgives the jumps, not the growth.
        let x = |t: f64| {
            0.03 * 1.4f64.powf(t) * (w * t).sin()
                + [0.5, 1.2, 1.9]
                    .iter()
                    .filter(|t0| t >= **t0)
                    .map(|t0| 0.1 * 1.4f64.powf(t - t0) * (w * (t - t0)).sin())
                    .sum::<f64>()
        };
        let (_, t) = run(x, 10.0).expect("a trip under strikes");
        assert!(t < 4.0, "tripped at {t} s");
    }

    #[test]
    fn fast_growth_trips_too() {
        let w = 2.0 * std::f64::consts::PI * 2.7;
        // ×2.5 per second: summed by the CUSUM.
        let (trip, t) = run(|t| 0.01 * 2.5f64.powf(t) * (w * t).sin(), 10.0).expect("a trip");
        assert!(!trip.fast, "{trip:?}");
        assert!(t < 3.0, "tripped at {t} s");
        // ×30 per second: the blocks rise by more than the excitation ratio, so the CUSUM
        // leaves them out; the fast rule has it.
        let (trip, t) = run(|t| 0.005 * 30f64.powf(t) * (w * t).sin(), 10.0).expect("a trip");
        assert!(trip.fast, "{trip:?}");
        assert!(t < 2.0, "tripped at {t} s");
    }

    #[test]
    fn an_offset_without_vibration_is_not_judged() {
        assert_eq!(run(|t| if t > 1.0 { 0.3 } else { 0.0 }, 10.0), None);
    }
}
