//! Input shapers against the textbook (Singer & Seering 1990): the residual vibration against
//! frequency error is |cos(πr/2)|ⁿ for the undamped ZV, ZVD and ZVDD shapers (r = ω/ω_m), the
//! ZVD's 5 % insensitivity is about 0.29 of ω_m, and a shaped move into a damped oscillator
//! leaves V(ω, ζ) of the unshaped move's vibration (simulated here, not assumed).

use flexdamp_control::shaping::{Shaper, ShaperKind};
use flexdamp_control::CubicMove;
use std::f64::consts::PI;

#[test]
fn residual_vibration_against_frequency_error_follows_the_textbook_curves() {
    for (kind, power) in [
        (ShaperKind::Zv, 1),
        (ShaperKind::Zvd, 2),
        (ShaperKind::Zvdd, 3),
    ] {
        let s = Shaper::design(kind, 2.0, 0.0).unwrap();
        for i in 0..=40 {
            let r = 0.5 + i as f64 * 0.025;
            let textbook = (PI * r / 2.0).cos().abs().powi(power);
            let v = s.residual_vibration(2.0 * r, 0.0);
            assert!(
                (v - textbook).abs() < 1e-12,
                "{kind:?} at r = {r}: {v} against {textbook}"
            );
        }
    }
    // The ZVD's insensitivity: the band of frequencies it keeps below 5 %.
    let s = Shaper::design(ShaperKind::Zvd, 1.0, 0.0).unwrap();
    let within: Vec<f64> = (0..2001)
        .map(|i| 0.5 + i as f64 * 5e-4)
        .filter(|&r| s.residual_vibration(r, 0.0) <= 0.05)
        .collect();
    let width = within.last().unwrap() - within.first().unwrap();
    assert!(
        (width - 0.288).abs() < 0.005,
        "ZVD 5 % insensitivity {width}"
    );
    // More robust, longer: each order adds half a period.
    let d = |k| Shaper::design(k, 1.0, 0.0).unwrap().duration_s();
    assert_eq!(
        [d(ShaperKind::Zv), d(ShaperKind::Zvd), d(ShaperKind::Zvdd)],
        [0.5, 1.0, 1.5]
    );
}

/// The residual amplitude of x'' + 2ζωx' + ω²x = ω²·r(t) after the reference `r` has ended,
/// by RK4 on a fine step.
fn residual_amplitude(reference: impl Fn(f64) -> f64, f_hz: f64, zeta: f64, t_end: f64) -> f64 {
    let w = 2.0 * PI * f_hz;
    let h = 1e-4;
    let f = |t: f64, x: f64, v: f64| (v, w * w * (reference(t) - x) - 2.0 * zeta * w * v);
    let (mut x, mut v, mut t) = (0.0, 0.0, 0.0);
    let mut amp: f64 = 0.0;
    let final_x = reference(1e9);
    let wd = w * (1.0 - zeta * zeta).sqrt();
    while t < t_end + 3.0 {
        let (k1x, k1v) = f(t, x, v);
        let (k2x, k2v) = f(t + h / 2.0, x + h / 2.0 * k1x, v + h / 2.0 * k1v);
        let (k3x, k3v) = f(t + h / 2.0, x + h / 2.0 * k2x, v + h / 2.0 * k2v);
        let (k4x, k4v) = f(t + h, x + h * k3x, v + h * k3v);
        x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
        v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        t += h;
        if (t - t_end).abs() < h / 2.0 {
            // The free vibration's amplitude at the reference's end.
            let e = x - final_x;
            let ve = v + zeta * w * e;
            amp = (e * e + (ve / wd) * (ve / wd)).sqrt();
        }
    }
    amp
}

#[test]
fn a_shaped_move_into_a_damped_mode_leaves_the_predicted_share_of_vibration() {
    let base = CubicMove {
        start_rad: 0.0,
        end_rad: 0.7,
        t0_s: 0.0,
        duration_s: 0.3,
    };
    let (f_design, zeta) = (2.5, 0.04);
    for kind in [ShaperKind::Zv, ShaperKind::Zvd, ShaperKind::Zvdd] {
        let s = Shaper::design(kind, f_design, zeta).unwrap();
        let t_end = base.duration_s + s.duration_s();
        for f_true in [2.0, 2.3, 2.5, 2.7, 3.0] {
            // The unshaped move ending when the shaped one does: V compares the two at the
            // same time after their ends.
            let late = s.duration_s();
            let unshaped = residual_amplitude(|t| base.reference(t - late).0, f_true, zeta, t_end);
            let shaped = residual_amplitude(|t| s.reference(&base, t).0, f_true, zeta, t_end);
            let predicted = s.residual_vibration(f_true, zeta);
            assert!(
                (shaped / unshaped - predicted).abs() < 2e-3,
                "{kind:?} designed at {f_design} Hz, mode at {f_true} Hz: {} against V = {predicted}",
                shaped / unshaped
            );
        }
    }
    // The shaped move ends where the move ends, at rest.
    let s = Shaper::design(ShaperKind::Zvd, f_design, zeta).unwrap();
    let (p, v) = s.reference(&base, base.duration_s + s.duration_s() + 1e-9);
    assert!((p - 0.7).abs() < 1e-12 && v == 0.0);
}

#[test]
fn a_shaper_for_a_mode_that_cannot_be_is_refused() {
    for (f, z) in [
        (0.0, 0.0),
        (-1.0, 0.1),
        (2.0, 1.0),
        (f64::NAN, 0.0),
        (2.0, -0.1),
    ] {
        assert!(Shaper::design(ShaperKind::Zvd, f, z).is_none(), "{f} {z}");
    }
    // No shaping needs no mode.
    assert_eq!(
        Shaper::design(ShaperKind::None, f64::NAN, f64::NAN),
        Some(Shaper::none())
    );
}

/// Issue 28: the SI shaper over a band. Over the rig's 0–200 g (1.64–2.56 Hz) it keeps the
/// residual vibration under 1 % of the unshaped move's at every frequency of the band (the
/// minimax of its three ZV stages: 0.9 % at ζ = 3.5 %), where a ZVD made for the band's
/// middle leaves 16 % at its top; outside the band it gives way; it lasts the sum of its
/// stages' half periods; and a shaped move into a damped mode anywhere in the band leaves
/// that share of the vibration (simulated, not assumed).
#[test]
fn the_si_shaper_holds_the_vibration_under_one_percent_over_its_band() {
    let (lo, hi, zeta) = (1.64, 2.56, 0.035);
    let s = Shaper::band(lo, hi, zeta).unwrap();
    let band: Vec<f64> = (0..=92).map(|i| lo + i as f64 * 0.01).collect();
    let worst = band
        .iter()
        .map(|&f| s.residual_vibration(f, zeta))
        .fold(0.0, f64::max);
    assert!(worst < 0.01, "SI's worst residual in its band: {worst}");
    let zvd = Shaper::design(ShaperKind::Zvd, (lo * hi).sqrt(), zeta).unwrap();
    let zvd_worst = band
        .iter()
        .map(|&f| zvd.residual_vibration(f, zeta))
        .fold(0.0, f64::max);
    assert!(zvd_worst > 0.12, "a ZVD at the middle: {zvd_worst}");
    // Outside the band it is no longer insensitive (a payload of 400 g: 1.3 Hz).
    assert!(s.residual_vibration(1.3, zeta) > 0.03);
    // Eight impulses summing to 1, the last at the sum of the three half periods.
    let sum: f64 = s.impulses().map(|(a, _)| a).sum();
    assert!((sum - 1.0).abs() < 1e-12);
    assert_eq!(s.impulses().count(), 8);
    let fs = flexdamp_msg::si_frequencies_hz(lo, hi).unwrap();
    let half: f64 = fs
        .iter()
        .map(|f| 0.5 / (f * (1.0 - zeta * zeta).sqrt()))
        .sum();
    assert!((s.duration_s() - half).abs() < 1e-12);
    let spec = flexdamp_msg::MoveShaper::band(lo, hi, zeta);
    assert!((spec.duration_s() - half).abs() < 1e-12);
    assert_eq!(Shaper::of(&spec), Some(s));
    // Simulated: a shaped move into a mode at the band's edges and inside it.
    let base = CubicMove {
        start_rad: 0.0,
        end_rad: 0.7,
        t0_s: 0.0,
        duration_s: 0.12,
    };
    let t_end = base.duration_s + s.duration_s();
    for f_true in [lo, 1.9, 2.2, hi] {
        let late = s.duration_s();
        let unshaped = residual_amplitude(|t| base.reference(t - late).0, f_true, zeta, t_end);
        let shaped = residual_amplitude(|t| s.reference(&base, t).0, f_true, zeta, t_end);
        assert!(
            shaped / unshaped < 0.01,
            "SI at {f_true} Hz: {}",
            shaped / unshaped
        );
    }
    // A band that is none is refused.
    for (a, b) in [(2.0, 1.0), (0.0, 2.0), (f64::NAN, 2.0)] {
        assert!(Shaper::band(a, b, zeta).is_none(), "{a}–{b}");
    }
}
