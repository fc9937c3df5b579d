//! Input shaping (Singer & Seering 1990): a move convolved with a few impulses, timed and
//! sized so that the vibration each one excites in a mode of frequency ω and damping ζ
//! cancels the others'. ZV cancels it at ω exactly; ZVD also zeroes the derivative of the
//! residual vibration with respect to ω there, and ZVDD the second derivative: each is more
//! robust to an error in ω, and each adds half a damped period to the move.
//!
//! For a mode known only to lie in a band (a payload not yet identified), [`ShaperKind::Si`]
//! (specified insensitivity, Singhose, Seering & Singer 1996) convolves three ZV shapers at
//! frequencies spread over the band: the residual vibration stays under 0.9 % over the rig's
//! 0–200 g (1.64–2.56 Hz) for 0.74 s of shaping, where a ZVD made for the band's middle
//! leaves 16 % at its top (docs/model.md §13).
//!
//! Pure and allocation-free: a [`Shaper`] is a fixed array of impulses, built in bounded time
//! (square roots, exponentials, a convolution of three pairs) and evaluated on the loop.

pub use flexdamp_msg::replan_span_s;
use flexdamp_msg::{
    replan_valid, shaper_half_period_s, si_frequencies_hz, SupervisorState, REPLAN_IMPULSES,
};
pub use flexdamp_msg::{MoveShaper, ShaperKind};
use std::f64::consts::PI;

/// The most impulses a shaper has: SI's 2³, or those of a re-planned one (the impulses it
/// had issued, at most 2³ − 1, and [`REPLAN_IMPULSES`]).
pub const MAX_IMPULSES: usize = 16;

/// Impulses (amplitude, time from the first) whose amplitudes sum to 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shaper {
    n: usize,
    amplitude: [f64; MAX_IMPULSES],
    time_s: [f64; MAX_IMPULSES],
    /// The mode it is made for: natural frequency (Hz) and damping ratio (0, 0: none).
    mode: (f64, f64),
}

impl Default for Shaper {
    fn default() -> Self {
        Shaper::none()
    }
}

impl Shaper {
    /// One impulse of 1 at 0: the move unchanged.
    pub const fn none() -> Self {
        let mut amplitude = [0.0; MAX_IMPULSES];
        amplitude[0] = 1.0;
        Shaper {
            n: 1,
            amplitude,
            time_s: [0.0; MAX_IMPULSES],
            mode: (0.0, 0.0),
        }
    }

    /// The shaper a [`MoveShaper`] names: [`Shaper::design`] for the binomial family,
    /// [`Shaper::band`] for [`ShaperKind::Si`]. Real-time: yes.
    pub fn of(spec: &MoveShaper) -> Option<Self> {
        match spec.kind {
            ShaperKind::Si => Shaper::band(spec.hz, spec.hz_high, spec.zeta),
            k => Shaper::design(k, spec.hz, spec.zeta),
        }
    }

    /// [`ShaperKind::Si`] for a mode of damping `zeta` somewhere in [`lo_hz`, `hi_hz`]: the
    /// ZV shapers of the three frequencies [`si_frequencies_hz`] convolved (eight impulses).
    /// Its mode, for PD's feed-forward, is the band's geometric middle. None for a band or a
    /// damping it cannot be built for. Real-time: yes.
    pub fn band(lo_hz: f64, hi_hz: f64, zeta: f64) -> Option<Self> {
        let fs = si_frequencies_hz(lo_hz, hi_hz)?;
        let mut s = Shaper::none();
        for f in fs {
            let zv = Shaper::design(ShaperKind::Zv, f, zeta)?;
            s = s.convolved(&zv);
        }
        s.mode = ((lo_hz * hi_hz).sqrt(), zeta);
        Some(s)
    }

    /// This shaper convolved with `other` (at most [`MAX_IMPULSES`] impulses in all; the
    /// products beyond are dropped, which no shaper built here reaches). Real-time: yes.
    fn convolved(&self, other: &Shaper) -> Shaper {
        let mut out = Shaper {
            n: 0,
            amplitude: [0.0; MAX_IMPULSES],
            time_s: [0.0; MAX_IMPULSES],
            mode: self.mode,
        };
        for (a, ta) in self.impulses() {
            for (b, tb) in other.impulses() {
                if out.n < MAX_IMPULSES {
                    out.amplitude[out.n] = a * b;
                    out.time_s[out.n] = ta + tb;
                    out.n += 1;
                }
            }
        }
        // In time order, the last impulse last (its time is the shaper's duration).
        for i in 1..out.n {
            let mut j = i;
            while j > 0 && out.time_s[j - 1] > out.time_s[j] {
                out.time_s.swap(j - 1, j);
                out.amplitude.swap(j - 1, j);
                j -= 1;
            }
        }
        out
    }

    /// The shaper of `kind` for a mode of natural frequency `f_hz` and damping ratio `zeta`:
    /// the binomial family, amplitudes ∝ C(n, i)·Kⁱ with K = exp(−ζπ/√(1−ζ²)), one every half
    /// damped period. None for a frequency or damping it cannot be built for (not finite,
    /// f ≤ 0, ζ outside [0, 1)). Not real-time.
    pub fn design(kind: ShaperKind, f_hz: f64, zeta: f64) -> Option<Self> {
        if kind == ShaperKind::None {
            return Some(Shaper::none());
        }
        // The band shaper needs its band ([`Shaper::band`]).
        let order = kind.order()? as usize;
        let half_period = shaper_half_period_s(f_hz, zeta)?;
        let k = (-zeta * PI / (1.0 - zeta * zeta).sqrt()).exp();
        // Binomial coefficients C(order, i).
        let binomial = [
            [1.0, 0.0, 0.0, 0.0],
            [1.0, 1.0, 0.0, 0.0],
            [1.0, 2.0, 1.0, 0.0],
            [1.0, 3.0, 3.0, 1.0],
        ];
        let mut s = Shaper {
            n: order + 1,
            amplitude: [0.0; MAX_IMPULSES],
            time_s: [0.0; MAX_IMPULSES],
            mode: (f_hz, zeta),
        };
        let mut sum = 0.0;
        for (i, c) in binomial[order][..=order].iter().enumerate() {
            s.amplitude[i] = c * k.powi(i as i32);
            s.time_s[i] = i as f64 * half_period;
            sum += s.amplitude[i];
        }
        for a in &mut s.amplitude[..s.n] {
            *a /= sum;
        }
        Some(s)
    }

    /// The shaper a supervisor state asks for its move (none when its mode is not one a
    /// shaper can be built for), re-planned if the state says so
    /// ([`SupervisorState::move_replan`]). Real-time: yes.
    pub fn of_state(st: &SupervisorState) -> Self {
        let planned = Shaper::of(&st.move_shaper()).unwrap_or_else(Shaper::none);
        match st.move_replan() {
            Some(r) => planned
                .replanned(r.switch_s, r.hz, r.zeta, r.span_s)
                .unwrap_or(planned),
            None => planned,
        }
    }

    /// This shaper re-planned at `switch_s` (from the base move's start) for a mode now
    /// identified, of natural frequency `f_hz` and damping `zeta`: the impulses issued by then
    /// (times ≤ `switch_s`) are kept, the others replaced by [`REPLAN_IMPULSES`] evenly spread
    /// from `switch_s` over `span_s` (at least [`replan_span_s`]), whose amplitudes are the
    /// least-norm solution of a ZV's conditions on the whole shaper: the amplitudes sum to 1
    /// (the move's end is kept) and the mode's residual vibration is zero
    /// (Σ Aᵢ e^{p tᵢ} = 0, p = ζω + jω_d). A
    /// sub-move starts from rest, so the reference is continuous through the re-plan and it
    /// can be taken mid-move.
    ///
    /// Why: a move made for a whole payload band (SI) leaves up to 0.9 % of its vibration
    /// somewhere in the band, and none needs to be left once the payload bank has identified
    /// the payload from the move's first sub-moves (0.2–0.35 s into it, within 2 g:
    /// docs/model.md §13.9). A ZV is not robust to the frequency, but the bank's estimate is
    /// within 0.5 % of it. None for an instant or a mode [`replan_valid`] refuses, or a
    /// singular system. Real-time: yes (a 3 × 3 solve).
    pub fn replanned(&self, switch_s: f64, f_hz: f64, zeta: f64, span_s: f64) -> Option<Shaper> {
        if !replan_valid(switch_s, self.duration_s(), f_hz, zeta, span_s) {
            return None;
        }
        let w = 2.0 * PI * f_hz;
        let (sigma, wd) = (zeta * w, w * (1.0 - zeta * zeta).sqrt());
        // Times relative to the switch keep the exponentials near 1.
        let phasor = |u: f64| {
            let m = (sigma * u).exp();
            [1.0, m * (wd * u).cos(), m * (wd * u).sin()]
        };
        let mut out = Shaper {
            n: 0,
            amplitude: [0.0; MAX_IMPULSES],
            time_s: [0.0; MAX_IMPULSES],
            mode: (f_hz, zeta),
        };
        // What the kept impulses leave to the tail: the sum, the residual's two parts.
        let mut rhs = [1.0, 0.0, 0.0];
        for (a, t) in self.impulses().filter(|&(_, t)| t <= switch_s) {
            for (r, p) in rhs.iter_mut().zip(phasor(t - switch_s)) {
                *r -= a * p;
            }
            out.amplitude[out.n] = a;
            out.time_s[out.n] = t;
            out.n += 1;
        }
        // The tail's conditions M b = rhs (M 3 × REPLAN_IMPULSES), least norm:
        // b = Mᵀ (M Mᵀ)⁻¹ rhs.
        let tail_s = |j: usize| span_s * j as f64 / (REPLAN_IMPULSES - 1) as f64;
        let m: [[f64; 3]; REPLAN_IMPULSES] = std::array::from_fn(|j| phasor(tail_s(j)));
        let g: [[f64; 3]; 3] =
            std::array::from_fn(|i| std::array::from_fn(|k| m.iter().map(|c| c[i] * c[k]).sum()));
        let y = solve3(g, rhs)?;
        for (j, c) in m.iter().enumerate() {
            out.amplitude[out.n] = c.iter().zip(y).map(|(c, y)| c * y).sum();
            out.time_s[out.n] = switch_s + tail_s(j);
            out.n += 1;
        }
        out.amplitude[..out.n]
            .iter()
            .all(|a| a.is_finite())
            .then_some(out)
    }

    /// The reference of `base` convolved with the impulses: angle and speed at `t_s`.
    /// Real-time: yes.
    pub fn reference(&self, base: &crate::CubicMove, t_s: f64) -> (f64, f64) {
        let (mut pos, mut vel) = (0.0, 0.0);
        for (a, t) in self.impulses() {
            let (p, v) = base.reference(t_s - t);
            pos += a * p;
            vel += a * v;
        }
        (pos, vel)
    }

    /// The reference acceleration of `base` convolved with the impulses at `t_s` (rad/s²).
    /// Real-time: yes.
    pub fn acceleration(&self, base: &crate::CubicMove, t_s: f64) -> f64 {
        self.impulses()
            .map(|(a, t)| a * base.acceleration(t_s - t))
            .sum()
    }

    /// The mode it is made for: natural frequency (Hz) and damping ratio ((0, 0) for none;
    /// the band's geometric middle for [`ShaperKind::Si`]).
    pub fn mode(&self) -> (f64, f64) {
        self.mode
    }

    /// Whether the move is shaped (more than one impulse).
    pub fn is_shaped(&self) -> bool {
        self.n > 1
    }

    /// (amplitude, time) of each impulse.
    pub fn impulses(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.amplitude[..self.n]
            .iter()
            .copied()
            .zip(self.time_s[..self.n].iter().copied())
    }

    /// The time the shaper adds to a move (s).
    pub fn duration_s(&self) -> f64 {
        self.time_s[self.n - 1]
    }

    /// The shortest base move (s) whose shaped move is no faster than the cubic move of
    /// `requested_s` unshaped: the same peak joint speed, reached sooner.
    ///
    /// A shaper splits a move into sub-moves the size of its impulses. Convolved with the
    /// requested base, its peak speed is a fraction of the requested one (half, for a ZVD whose
    /// impulses do not overlap): the shaper costs both its own duration and that speed. With the
    /// base shortened until the shaped peak is the requested one, the shaped move ends
    /// `requested_s − base` sooner and is no faster than what was asked for (it accelerates
    /// harder: 2× the requested peak for a ZVD at half the base). This is the command-shaping
    /// practice of pairing a shaper with a faster unshaped command (Singhose, Seering & Singer's
    /// time-optimal shaped commands), bounded here by the requested speed.
    ///
    /// Not real-time (a bisection over a sampled speed profile); `requested_s` itself for no
    /// shaping or a requested duration that is not positive and finite.
    pub fn speed_matched_base_s(&self, requested_s: f64) -> f64 {
        if self.n < 2 || !(requested_s.is_finite() && requested_s > 0.0) {
            return requested_s;
        }
        let peak_shaped = |base: f64| self.peak_speed(base);
        let limit = 1.5 / requested_s;
        let largest = self.amplitude[..self.n].iter().copied().fold(0.0, f64::max);
        // The shaped peak is at least the largest impulse's share of the base's, so the base is
        // no shorter than that share of the requested; at the requested base the shaped peak
        // (a convex combination of the base's) is within the limit.
        let (mut lo, mut hi) = (largest * requested_s, requested_s);
        if peak_shaped(lo) <= limit * (1.0 + 1e-9) {
            return lo;
        }
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if peak_shaped(mid) <= limit * (1.0 + 1e-9) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        hi
    }

    /// The largest |speed| of a unit cubic move of `base_s` convolved with the impulses
    /// (rad/s per rad of move), sampled at 2000 points; the cubic's own is 1.5 / `base_s`.
    /// Not real-time.
    pub fn peak_speed(&self, base_s: f64) -> f64 {
        // The cubic's speed profile (unit move): 6 s (1 − s) / T at s = t / T, peak 1.5 / T.
        let span = self.duration_s() + base_s;
        let points = 2000;
        (0..=points)
            .map(|k| {
                let t = span * k as f64 / points as f64;
                self.impulses()
                    .map(|(a, ti)| {
                        let s = (t - ti) / base_s;
                        if s > 0.0 && s < 1.0 {
                            a * 6.0 * s * (1.0 - s) / base_s
                        } else {
                            0.0
                        }
                    })
                    .sum::<f64>()
                    .abs()
            })
            .fold(0.0, f64::max)
    }

    /// The residual vibration a shaped impulse leaves in a mode of natural frequency `f_hz`
    /// and damping `zeta`, relative to the unshaped impulse's (Singer & Seering's V(ω, ζ)):
    /// 0 where the shaper cancels, 1 for no shaping.
    pub fn residual_vibration(&self, f_hz: f64, zeta: f64) -> f64 {
        let w = 2.0 * PI * f_hz;
        let wd = w * (1.0 - zeta * zeta).max(0.0).sqrt();
        let t_end = self.duration_s();
        let (mut c, mut s) = (0.0, 0.0);
        for (a, t) in self.impulses() {
            let decay = (-zeta * w * (t_end - t)).exp();
            c += a * decay * (wd * t).cos();
            s += a * decay * (wd * t).sin();
        }
        (c * c + s * s).sqrt()
    }
}

/// Solves the 3 × 3 system `a x = b` by Gaussian elimination with partial pivoting; None if
/// it is singular. Real-time: yes.
fn solve3(mut a: [[f64; 3]; 3], mut b: [f64; 3]) -> Option<[f64; 3]> {
    let scale = a.iter().flatten().fold(0.0_f64, |m, v| m.max(v.abs()));
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    for col in 0..3 {
        let piv = (col..3).max_by(|&i, &k| a[i][col].abs().total_cmp(&a[k][col].abs()))?;
        if !(a[piv][col].abs() > 1e-12 * scale) {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let pivot_row = a[col];
        for row in col + 1..3 {
            let f = a[row][col] / pivot_row[col];
            for (x, p) in a[row].iter_mut().zip(pivot_row).skip(col) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..3).rev() {
        let s: f64 = (row + 1..3).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn amplitudes_sum_to_one_and_the_design_frequency_is_cancelled() {
        for kind in [ShaperKind::Zv, ShaperKind::Zvd, ShaperKind::Zvdd] {
            for zeta in [0.0, 0.02, 0.1, 0.3] {
                let s = Shaper::design(kind, 2.5, zeta).unwrap();
                let sum: f64 = s.impulses().map(|(a, _)| a).sum();
                assert!((sum - 1.0).abs() < 1e-12);
                assert!(s.residual_vibration(2.5, zeta) < 1e-12, "{kind:?} ζ={zeta}");
            }
        }
        assert!(Shaper::design(ShaperKind::Zvd, 0.0, 0.0).is_none());
        assert!(Shaper::design(ShaperKind::Zvd, 2.0, 1.0).is_none());
        assert!(Shaper::design(ShaperKind::Zvd, f64::NAN, 0.0).is_none());
    }

    /// A re-planned SI shaper keeps the impulses it had issued, so the reference is the same
    /// up to the re-plan and continuous through it; its amplitudes still sum to 1; the mode
    /// it was re-planned for (outside the band, where the SI leaves several percent) is
    /// cancelled; it ends the tail's span after the re-plan. An instant past the shaper's
    /// end, before its start, or a mode no shaper is built for is refused.
    #[test]
    fn a_replanned_shaper_keeps_what_it_issued_and_cancels_the_identified_mode() {
        let si = Shaper::band(1.64, 2.56, 0.035).unwrap();
        let base = crate::CubicMove {
            start_rad: 0.0,
            end_rad: 1.0,
            t0_s: 0.0,
            duration_s: 0.12,
        };
        for (switch, f) in [(0.25, 2.24), (0.3, 1.45), (0.35, 1.64), (0.4, 2.56)] {
            let span = replan_span_s(f, 0.035).unwrap();
            let r = si.replanned(switch, f, 0.035, span).unwrap();
            let sum: f64 = r.impulses().map(|(a, _)| a).sum();
            assert!((sum - 1.0).abs() < 1e-12, "{sum}");
            assert!(r.residual_vibration(f, 0.035) < 1e-9, "{f} Hz");
            assert!((r.duration_s() - switch - span).abs() < 1e-12);
            let kept: Vec<_> = si.impulses().filter(|&(_, t)| t <= switch).collect();
            assert_eq!(r.impulses().take(kept.len()).collect::<Vec<_>>(), kept);
            assert_eq!(r.impulses().count(), kept.len() + REPLAN_IMPULSES);
            for k in 0..=100 {
                let t = switch * k as f64 / 100.0 + 1e-9;
                assert!((r.reference(&base, t).0 - si.reference(&base, t).0).abs() < 1e-12);
            }
            let end = r.duration_s() + base.duration_s;
            assert!((r.reference(&base, end).0 - 1.0).abs() < 1e-12);
            assert!(r.reference(&base, end).1.abs() < 1e-12);
        }
        // Where the SI leaves most (300 g's 1.45 Hz, below the band), the re-plan leaves none.
        assert!(si.residual_vibration(1.45, 0.035) > 0.03);
        let min = replan_span_s(2.0, 0.035).unwrap();
        assert!(si.replanned(si.duration_s(), 2.0, 0.035, min).is_none());
        assert!(si.replanned(-0.01, 2.0, 0.035, min).is_none());
        assert!(si.replanned(0.3, f64::NAN, 0.035, min).is_none());
        assert!(si.replanned(0.3, 2.0, 1.0, min).is_none());
        assert!(
            si.replanned(0.3, 2.0, 0.035, 0.9 * min).is_none(),
            "shorter than a ZV"
        );
        assert!(si.replanned(0.3, 2.0, 0.035, f64::INFINITY).is_none());
        // A longer tail cancels the mode as well.
        let long = si.replanned(0.3, 2.0, 0.035, 1.5 * min).unwrap();
        assert!(long.residual_vibration(2.0, 0.035) < 1e-9);
    }

    /// The peak speed of a shaped cubic move, sampled finely (rad/s per rad of move).
    fn shaped_peak_speed(s: &Shaper, base_s: f64) -> f64 {
        let m = crate::CubicMove {
            start_rad: 0.0,
            end_rad: 1.0,
            t0_s: 0.0,
            duration_s: base_s,
        };
        (0..=20_000)
            .map(|k| {
                s.reference(&m, (s.duration_s() + base_s) * k as f64 / 20_000.0)
                    .1
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_speed_matched_base_keeps_the_requested_peak_speed() {
        let requested = 0.3;
        let limit = 1.5 / requested;
        // A ZVD for 1.64–2.56 Hz does not overlap its sub-moves at half the base: exactly half.
        for f in [1.64, 2.0, 2.56] {
            let s = Shaper::design(ShaperKind::Zvd, f, 0.02).unwrap();
            let base = s.speed_matched_base_s(requested);
            let largest = s.impulses().map(|(a, _)| a).fold(0.0, f64::max);
            assert!((base - largest * requested).abs() < 1e-9, "{f} Hz: {base}");
            assert!(shaped_peak_speed(&s, base) <= limit * (1.0 + 1e-6));
        }
        // A mode so fast that the sub-moves overlap: the base is longer than half, and the
        // shaped peak is the requested one, not less (the bisection found the shortest).
        let s = Shaper::design(ShaperKind::Zvd, 8.0, 0.0).unwrap();
        let base = s.speed_matched_base_s(requested);
        assert!(base > 0.5 * requested + 1e-3 && base < requested, "{base}");
        let peak = shaped_peak_speed(&s, base);
        assert!((peak - limit).abs() < 1e-3 * limit, "{peak} vs {limit}");
        assert_eq!(Shaper::none().speed_matched_base_s(requested), requested);
        assert!(Shaper::design(ShaperKind::Zv, 2.0, 0.0)
            .unwrap()
            .speed_matched_base_s(f64::NAN)
            .is_nan());
    }
}
