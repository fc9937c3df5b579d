//! Evaluation of a run: the paper's settling time (Section 4.1) and the identification of the
//! first mode from a free decay (Table 6). Off-line code; works on recorded signals.

/// The paper's settling time: from the beginning of the vibration until it stays within 25 %
/// of its highest magnitude (Section 4.1).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Settling {
    /// Seconds from the start of vibration to the last excursion beyond the threshold, or to
    /// the end of the record if it never settled.
    pub seconds: f64,
    /// False when the signal was still beyond the threshold at the end of the record (the
    /// paper's "> 6.0").
    pub settled: bool,
    /// Highest magnitude |s|.
    pub peak: f64,
}

/// Settling time of `s` (sampled at times `t`) to within `fraction` (0.25 in the paper) of
/// its highest magnitude. The vibration begins at the first sample whose magnitude reaches
/// `start_fraction` of the peak (5 % here: the first visible motion). `None` for an empty or
/// all-zero signal or mismatched lengths.
pub fn settling_time(t: &[f64], s: &[f64], fraction: f64, start_fraction: f64) -> Option<Settling> {
    if t.len() != s.len() || t.is_empty() {
        return None;
    }
    let peak = s.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if !(peak > 0.0) || !peak.is_finite() {
        return None;
    }
    let start = s.iter().position(|v| v.abs() >= start_fraction * peak)?;
    let last = s.iter().rposition(|v| v.abs() > fraction * peak)?;
    let settled = last + 1 < s.len();
    // Interpolate the crossing after the last excursion.
    let end_t = if settled {
        let (a, b) = (s[last].abs(), s[last + 1].abs());
        let th = fraction * peak;
        let w = if a > b { (a - th) / (a - b) } else { 0.0 };
        t[last] + w * (t[last + 1] - t[last])
    } else {
        t[t.len() - 1]
    };
    Some(Settling {
        seconds: end_t - t[start],
        settled,
        peak,
    })
}

/// A free decay's first mode.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FreeDecay {
    /// Damped frequency from the zero crossings (Hz).
    pub frequency_hz: f64,
    /// Damping ratio from the decay of the half-cycle peaks (logarithmic decrement).
    pub damping_ratio: f64,
    /// Zero crossings used.
    pub crossings: usize,
}

/// Identifies the dominant mode of a free decay `s(t)` (mean removed) from its zero crossings
/// (linearly interpolated) and the exponential decay of its half-cycle peaks (least squares on
/// ln|peak|). Needs at least four crossings; `None` otherwise.
pub fn identify_free_decay(t: &[f64], s: &[f64]) -> Option<FreeDecay> {
    if t.len() != s.len() || t.len() < 8 {
        return None;
    }
    let mean = s.iter().sum::<f64>() / s.len() as f64;
    let x = |i: usize| s[i] - mean;
    let mut crossings = Vec::new();
    for i in 1..s.len() {
        let (a, b) = (x(i - 1), x(i));
        if (a < 0.0 && b >= 0.0) || (a > 0.0 && b <= 0.0) {
            let w = a / (a - b);
            crossings.push(t[i - 1] + w * (t[i] - t[i - 1]));
        }
    }
    if crossings.len() < 4 {
        return None;
    }
    let span = crossings[crossings.len() - 1] - crossings[0];
    let fd = (crossings.len() - 1) as f64 / (2.0 * span);
    // Half-cycle peaks between consecutive crossings.
    let (mut sx, mut sy, mut sxx, mut sxy, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut j = 0;
    for w in crossings.windows(2) {
        let mut best = 0.0_f64;
        let mut tb = 0.0;
        while j < t.len() && t[j] < w[1] {
            if t[j] > w[0] && x(j).abs() > best {
                best = x(j).abs();
                tb = t[j];
            }
            j += 1;
        }
        if best > 0.0 {
            let y = best.ln();
            sx += tb;
            sy += y;
            sxx += tb * tb;
            sxy += tb * y;
            n += 1.0;
        }
    }
    let denom = n * sxx - sx * sx;
    let slope = if n >= 2.0 && denom != 0.0 {
        (n * sxy - sx * sy) / denom
    } else {
        0.0
    };
    let sigma = (-slope).max(0.0);
    let wd = 2.0 * std::f64::consts::PI * fd;
    let zeta = sigma / (sigma * sigma + wd * wd).sqrt();
    Some(FreeDecay {
        frequency_hz: fd,
        damping_ratio: zeta,
        crossings: crossings.len(),
    })
}
