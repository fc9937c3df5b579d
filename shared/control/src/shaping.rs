//! Input shaping (Singer & Seering 1990): a move convolved with a few impulses, timed and
//! sized so that the vibration each one excites in a mode of frequency ω and damping ζ
//! cancels the others'. ZV cancels it at ω exactly; ZVD also zeroes the derivative of the
//! residual vibration with respect to ω there, and ZVDD the second derivative: each is more
//! robust to an error in ω, and each adds half a damped period to the move.
//!
//! Pure and allocation-free: a [`Shaper`] is a fixed array of impulses, built off the loop
//! (it takes a square root and an exponential) and evaluated on it.

pub use flexdamp_msg::ShaperKind;
use flexdamp_msg::{shaper_half_period_s, SupervisorState};
use std::f64::consts::PI;

/// The most impulses a shaper has (ZVDD).
pub const MAX_IMPULSES: usize = 4;

/// Impulses (amplitude, time from the first) whose amplitudes sum to 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shaper {
    n: usize,
    amplitude: [f64; MAX_IMPULSES],
    time_s: [f64; MAX_IMPULSES],
}

impl Default for Shaper {
    fn default() -> Self {
        Shaper::none()
    }
}

impl Shaper {
    /// One impulse of 1 at 0: the move unchanged.
    pub const fn none() -> Self {
        Shaper {
            n: 1,
            amplitude: [1.0, 0.0, 0.0, 0.0],
            time_s: [0.0; MAX_IMPULSES],
        }
    }

    /// The shaper of `kind` for a mode of natural frequency `f_hz` and damping ratio `zeta`:
    /// the binomial family, amplitudes ∝ C(n, i)·Kⁱ with K = exp(−ζπ/√(1−ζ²)), one every half
    /// damped period. None for a frequency or damping it cannot be built for (not finite,
    /// f ≤ 0, ζ outside [0, 1)). Not real-time.
    pub fn design(kind: ShaperKind, f_hz: f64, zeta: f64) -> Option<Self> {
        if kind == ShaperKind::None {
            return Some(Shaper::none());
        }
        let order = kind.order() as usize;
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
    /// shaper can be built for). Real-time: yes.
    pub fn of_state(st: &SupervisorState) -> Self {
        Shaper::design(st.shaper(), st.move_shaper_hz, st.move_shaper_zeta)
            .unwrap_or_else(Shaper::none)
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
}
