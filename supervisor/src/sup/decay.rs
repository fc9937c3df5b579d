//! The decay test: does the closed loop damp its vibration *between* excitations? It replaces
//! a trend across windows (issue 13's growth test, which took three knocks in 2 s for a loop
//! going unstable: issue 30) by a sequential test on the vibration's own half-cycles.
//!
//! The wrist torque about its local mean is cut into half-cycles at its zero crossings (with
//! a hysteresis band of a few noise σ, so noise does not cut them). Each half-cycle's crest is
//! a phase-free sample of the envelope; half the peak-to-peak swing of two neighbouring
//! crests, `a_i = (c_i + c_{i-1}) / 2`, does not depend on where the mean is taken either.
//! The log-ratio `g_i = ln(a_i / a_{i-1})` is then the loop's decay over half a period:
//!
//! - a damped loop between excitations: `g ≈ −σ T/2`, h2-tuned on the paper's rig −0.4
//!   (75 % gone in 0.6 s);
//! - a loop on a wrong model (a first mode 40 % low, seen live): `g ≈ +0.06`, ×1.4 per second;
//! - an excitation (a strike, a knock, a restart's takeover): the envelope jumps within a
//!   half-cycle, `g ≥ ln(excitation_ratio)`, ×1.3 per half-cycle being ×4 per second, a
//!   growth no loop reaches before the saturation or innovation monitors have it.
//!
//! The statistic is a one-sided CUSUM (Page 1954; Basseville & Nikiforov 1993, §2.2) of the
//! log-growth over the half-cycles that are not excitations:
//! `S_i = max(0, S_{i−1} + g_i − ν)`, with drift ν per half-cycle. An excitation's own jump
//! is left out (the energy came from outside), but the growth already accumulated is kept:
//! a loop going unstable under a storm of knocks still sums its growth between them. A
//! damped loop pulls `S` back to 0 within a half-cycle or two after any strike. It trips when
//! `S ≥ ln(growth_total)` after `S` has stayed above 0 for `growth_min_s`: a growth sustained
//! over several periods, not one knock landing at a lucky phase.
//!
//! Why a CUSUM: among tests of a change in mean with a given false-alarm rate, it has the
//! least worst-case delay (Lorden 1971). The drift ν makes a steady vibration (a friction
//! limit cycle, noise at the floor) drift `S` down: `S` is then the largest excursion of
//! `ln(a_n / a_m) − ν (n − m)`, whose noise does not grow with `n − m` (the log-ratios
//! telescope), so the false-alarm rate of a steady signal is set by the floor's signal to
//! noise, not by how long it runs.
//!
//! Fast growth (half-cycles each rising by more than the excitation ratio) is not summed by
//! the CUSUM; `fast_half_cycles` rising half-cycles in a row with a total above `fast_total`
//! trip on their own. A strike gives two or three rising half-cycles (its first crest may be
//! cut short by its phase), so eight in a row take four strikes no more than 0.35 s apart,
//! each landing in phase.
//!
//! Pure: fed the deviation from the mean and the sample's time; the shell never sees a half
//! cycle, only a [`DecayTrip`].

/// The decay test's thresholds, in the rig's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecayThresholds {
    /// Half-cycles whose swing is below this (N·m) are noise: not judged, the test restarts.
    pub floor_nm: f64,
    /// The zero-crossing hysteresis (N·m).
    pub band_nm: f64,
    /// A half-cycle whose swing rose by this factor or more is an excitation.
    pub excitation_ratio: f64,
    /// The CUSUM's drift per half-cycle (log).
    pub drift: f64,
    /// The CUSUM's threshold, as a growth factor.
    pub growth_total: f64,
    /// The CUSUM must have been above 0 this long (ns) to trip.
    pub growth_min_ns: u64,
    pub fast_half_cycles: u32,
    pub fast_total: f64,
    /// No crossing for this long (ns): no vibration to judge; the test restarts.
    pub max_half_ns: u64,
}

/// Why the decay test trips.
#[derive(Debug, Clone, PartialEq)]
pub struct DecayTrip {
    /// The growth the CUSUM summed (×) or the fast run's growth.
    pub growth: f64,
    pub half_cycles: u32,
    /// The swing now (N·m).
    pub amplitude_nm: f64,
    /// True for the fast-growth rule.
    pub fast: bool,
    /// From the half-cycle before the growth began to the trip (ns).
    pub onset_ns: u64,
    /// Excitations seen while the CUSUM was summing.
    pub excitations: u32,
}

/// One closed half-cycle, for a replay's trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfCycle {
    pub t_ns: u64,
    pub amplitude_nm: f64,
    /// ln(a_i / a_{i−1}); 0 for the first.
    pub log_ratio: f64,
    pub excitation: bool,
    /// The CUSUM after it (log).
    pub cusum: f64,
}

#[derive(Debug, Clone)]
pub struct DecayTest {
    k: DecayThresholds,
    /// The side of the band the signal is on (+1, −1), 0 before the first excursion.
    side: i8,
    /// The current half-cycle's crest and when it began.
    peak: f64,
    peak_t_ns: u64,
    half_t0_ns: u64,
    last_crest: Option<f64>,
    /// The previous swing and its time.
    last_amp: Option<(f64, u64)>,
    cusum: f64,
    cusum_t0_ns: u64,
    cusum_n: u32,
    cusum_excitations: u32,
    rising: u32,
    rising_log: f64,
    rising_t0_ns: u64,
    last_excitation_ns: Option<u64>,
    newest: Option<HalfCycle>,
}

impl DecayTest {
    pub fn new(k: DecayThresholds) -> Self {
        DecayTest {
            k,
            side: 0,
            peak: 0.0,
            peak_t_ns: 0,
            half_t0_ns: 0,
            last_crest: None,
            last_amp: None,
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

    /// The newest closed half-cycle.
    pub fn newest(&self) -> Option<HalfCycle> {
        self.newest
    }

    /// When the newest excitation's half-cycle closed.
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

    /// A sample: the wrist torque minus its mean (N·m) at `t_ns`. Returns a trip when a
    /// half-cycle closes on one. Never allocates.
    pub fn on_sample(&mut self, dev_nm: f64, t_ns: u64) -> Option<DecayTrip> {
        if !dev_nm.is_finite() {
            return None;
        }
        let side: i8 = if dev_nm > self.k.band_nm {
            1
        } else if dev_nm < -self.k.band_nm {
            -1
        } else {
            0
        };
        if self.side == 0 {
            if side != 0 {
                self.side = side;
                self.peak = dev_nm.abs();
                self.peak_t_ns = t_ns;
                self.half_t0_ns = t_ns;
            }
            return None;
        }
        if side == -self.side {
            let crest = self.peak;
            let crest_t = self.peak_t_ns;
            self.side = side;
            self.peak = dev_nm.abs();
            self.peak_t_ns = t_ns;
            self.half_t0_ns = t_ns;
            return self.on_crest(crest, crest_t);
        }
        if f64::from(self.side) * dev_nm > self.peak {
            self.peak = dev_nm.abs();
            self.peak_t_ns = t_ns;
        }
        if t_ns.saturating_sub(self.half_t0_ns) > self.k.max_half_ns {
            // Too slow for the beam's modes: a drift or an offset, not a vibration.
            self.side = 0;
            self.last_crest = None;
            self.last_amp = None;
            self.restart_growth();
        }
        None
    }

    fn on_crest(&mut self, crest: f64, t_ns: u64) -> Option<DecayTrip> {
        let prev_crest = self.last_crest.replace(crest)?;
        let amp = 0.5 * (crest + prev_crest);
        let Some((prev_amp, prev_t)) = self.last_amp.replace((amp, t_ns)) else {
            return None;
        };
        if amp < self.k.floor_nm {
            self.restart_growth();
            self.newest = Some(HalfCycle {
                t_ns,
                amplitude_nm: amp,
                log_ratio: 0.0,
                excitation: false,
                cusum: 0.0,
            });
            return None;
        }
        let g = (amp / prev_amp.max(1e-12)).ln();
        let excitation = g >= self.k.excitation_ratio.ln();
        if g > 0.0 {
            if self.rising == 0 {
                self.rising_t0_ns = prev_t;
                self.rising_log = 0.0;
            }
            self.rising += 1;
            self.rising_log += g;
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
                    half_cycles: self.cusum_n,
                    amplitude_nm: amp,
                    fast: false,
                    onset_ns: self.cusum_t0_ns,
                    excitations: self.cusum_excitations,
                });
            }
        }
        if trip.is_none()
            && self.rising >= self.k.fast_half_cycles
            && self.rising_log >= self.k.fast_total.ln()
        {
            trip = Some(DecayTrip {
                growth: self.rising_log.exp(),
                half_cycles: self.rising,
                amplitude_nm: amp,
                fast: true,
                onset_ns: self.rising_t0_ns,
                excitations: 0,
            });
        }
        self.newest = Some(HalfCycle {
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
            band_nm: 0.006,
            excitation_ratio: 1.3,
            drift: 0.02,
            growth_total: 1.5,
            growth_min_ns: 1_500_000_000,
            fast_half_cycles: 8,
            fast_total: 3.0,
            max_half_ns: 1_000_000_000,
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
            if let Some(trip) = d.on_sample(x(t) + noise(n), n * P) {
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
        assert_eq!(run(|t| struck(t, &[(1.0, 0.2), (2.0, 0.2), (3.1, 0.2)], 0.43), 10.0), None);
        for spacing in [0.2, 0.25, 0.3, 0.37, 0.45, 0.6, 0.8, 1.1, 1.5] {
            for amps in [[0.35, 0.35, 0.35, 0.35, 0.35], [0.05, 0.1, 0.2, 0.3, 0.35]] {
                let s: Vec<(f64, f64)> = (0..5)
                    .map(|i| (1.0 + spacing * i as f64, amps[i]))
                    .collect();
                assert_eq!(run(|t| struck(t, &s, 0.43), 12.0), None, "{spacing} s {amps:?}");
            }
        }
        // A 10 s storm at pseudo-random 0.2–1.5 s intervals, amplitudes 0.02–0.35 N·m.
        let mut s = Vec::new();
        let (mut t, mut n) = (0.5, 1u64);
        while t < 10.5 {
            n = n.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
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
        // The same growth after a strike, and under a storm of knocks that the test forgives.
        let x = |t: f64| {
            0.03 * 1.4f64.powf(t) * (w * t).sin()
                + struck(t, &[(0.5, 0.1), (1.2, 0.1), (1.9, 0.1)], 0.43)
        };
        let (_, t) = run(x, 10.0).expect("a trip under strikes");
        assert!(t < 4.0, "tripped at {t} s");
    }

    #[test]
    fn fast_growth_trips_on_its_own_rule() {
        // ×5 per second: every half-cycle rises by more than the excitation ratio.
        let w = 2.0 * std::f64::consts::PI * 2.7;
        let (trip, t) = run(|t| 0.01 * 5f64.powf(t) * (w * t).sin(), 10.0).expect("a trip");
        assert!(trip.fast, "{trip:?}");
        assert!(t < 2.5, "tripped at {t} s");
    }

    #[test]
    fn an_offset_without_vibration_is_not_judged() {
        assert_eq!(run(|t| if t > 1.0 { 0.3 } else { 0.0 }, 10.0), None);
    }
}
