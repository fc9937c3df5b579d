//! The payload as the beam's first mode shows it: the mode with the beam's root held (the
//! joint a prescribed base motion), as a function of the mass added at
//! `truth.added_mass_position` (where this rig's payloads are attached), and back. What the
//! wrist torque identified against the encoder sees whatever the controller does, so the map
//! turns an identified frequency into an added mass.

use crate::config::{ConfigError, RigConfig};
use crate::physical::PhysicalModel;
use nalgebra::DMatrix;

/// The beam's lowest natural frequency with its root held (Hz), `modes` assumed modes, the
/// accelerometer at the tip and `added_mass_g` at `truth.added_mass_position`.
pub fn clamped_first_mode_hz(
    cfg: &RigConfig,
    modes: usize,
    added_mass_g: f64,
) -> Result<f64, ConfigError> {
    let m = PhysicalModel::with_payload(cfg, modes, added_mass_g * 1e-3)?;
    let b = m.joint_held();
    first_mode_hz(b.mass, &b.stiffness, added_mass_g)
}

/// The band of first modes (Hz, lowest first) of the payloads the rig carries
/// (`payload.range_g`): what a move made before the payload is identified is shaped for.
pub fn payload_band_hz(cfg: &RigConfig) -> Result<(f64, f64), ConfigError> {
    let [lo_g, hi_g] = cfg.payload.range_g;
    Ok((
        clamped_first_mode_hz(cfg, cfg.truth.modes, hi_g)?,
        clamped_first_mode_hz(cfg, cfg.truth.modes, lo_g)?,
    ))
}

/// The lowest natural frequency of M q̈ + K q = 0 (Hz).
fn first_mode_hz(
    mqq: DMatrix<f64>,
    kqq: &DMatrix<f64>,
    added_mass_g: f64,
) -> Result<f64, ConfigError> {
    let singular = || {
        crate::config::invalid(
            "added_mass_g",
            added_mass_g,
            "a mass matrix that is positive definite",
        )
    };
    let l = mqq.cholesky().ok_or_else(singular)?.l();
    let linv = l.try_inverse().ok_or_else(singular)?;
    let a = &linv * kqq * linv.transpose();
    let a = (&a + a.transpose()) * 0.5;
    let w2 = a
        .symmetric_eigenvalues()
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    Ok(w2.max(0.0).sqrt() / (2.0 * std::f64::consts::PI))
}

/// [`clamped_first_mode_hz`] on a grid of added masses, monotone (a heavier payload lowers
/// the mode), and its inverse by linear interpolation.
#[derive(Debug, Clone, PartialEq)]
pub struct PayloadMap {
    masses_g: Vec<f64>,
    modes_hz: Vec<f64>,
}

impl PayloadMap {
    /// The map from 0 to `max_g` in steps of `step_g`. Not real-time.
    pub fn new(
        cfg: &RigConfig,
        modes: usize,
        max_g: f64,
        step_g: f64,
    ) -> Result<Self, ConfigError> {
        crate::config::positive("step_g", step_g, "a step > 0 g")?;
        crate::config::positive("max_g", max_g, "a mass > 0 g")?;
        let n = (max_g / step_g).ceil() as usize;
        let mut masses_g = Vec::with_capacity(n + 1);
        let mut modes_hz = Vec::with_capacity(n + 1);
        // The beam's modal integrals do not depend on the payload: the bare beam is built
        // once, and each added mass adds m φₖ(p) φⱼ(p) to its mass matrix, in the order
        // `PhysicalModel::with_masses` adds it, so every entry is the one it would build.
        let bare = PhysicalModel::with_payload(cfg, modes, 0.0)?;
        let k = bare.modes;
        let mqq0 = bare.mass.view((1, 1), (k, k)).clone_owned();
        let kqq = bare.stiffness.view((1, 1), (k, k)).clone_owned();
        let phi = crate::physical::mode_shapes_at(modes, cfg.truth.added_mass_position);
        for i in 0..=n {
            let g = (i as f64 * step_g).min(max_g);
            let m = g * 1e-3;
            let mqq = DMatrix::from_fn(k, k, |r, c| mqq0[(r, c)] + m * phi[r] * phi[c]);
            masses_g.push(g);
            modes_hz.push(first_mode_hz(mqq, &kqq, g)?);
        }
        Ok(PayloadMap { masses_g, modes_hz })
    }

    /// The mode for an added mass (Hz).
    pub fn mode_hz(&self, added_mass_g: f64) -> f64 {
        interpolate(&self.masses_g, &self.modes_hz, added_mass_g)
    }

    /// The added mass that gives this mode (g): 0 for a mode up to 2 % above the bare beam's
    /// (an identified mode's error); None beyond that, or below the map's heaviest mass.
    pub fn added_mass_g(&self, mode_hz: f64) -> Option<f64> {
        let (hi, lo) = (self.modes_hz[0], *self.modes_hz.last()?);
        if !(mode_hz <= hi * 1.02 && mode_hz >= lo) {
            return None;
        }
        if mode_hz >= hi {
            return Some(0.0);
        }
        // Decreasing: interpolate on the reversed pairs.
        let f: Vec<f64> = self.modes_hz.iter().rev().copied().collect();
        let m: Vec<f64> = self.masses_g.iter().rev().copied().collect();
        Some(interpolate(&f, &m, mode_hz).max(0.0))
    }
}

/// y(x) on increasing `xs`, held at the ends.
fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    match xs.iter().position(|&v| v >= x) {
        None => *ys.last().unwrap_or(&f64::NAN),
        Some(0) => ys[0],
        Some(i) => {
            let (x0, x1, y0, y1) = (xs[i - 1], xs[i], ys[i - 1], ys[i]);
            y0 + (y1 - y0) * (x - x0) / (x1 - x0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_map_is_the_model_built_at_each_mass_to_the_last_bit() {
        let cfg = RigConfig::paper();
        let map = PayloadMap::new(&cfg, cfg.truth.modes, 1000.0, 5.0).unwrap();
        for (i, &g) in map.masses_g.iter().enumerate().step_by(17) {
            let direct = clamped_first_mode_hz(&cfg, cfg.truth.modes, g).unwrap();
            assert_eq!(map.modes_hz[i].to_bits(), direct.to_bits(), "{g} g");
        }
    }

    #[test]
    fn a_heavier_payload_lowers_the_mode_and_the_map_inverts_it() {
        let cfg = RigConfig::paper();
        let map = PayloadMap::new(&cfg, 3, 500.0, 5.0).unwrap();
        let f0 = map.mode_hz(0.0);
        assert!(f0 > 2.0 && f0 < 3.5, "{f0}");
        assert!(map.mode_hz(200.0) < map.mode_hz(100.0));
        for g in [0.0, 45.0, 100.0, 150.0, 333.0] {
            let back = map.added_mass_g(map.mode_hz(g)).unwrap();
            assert!((back - g).abs() < 0.5, "{g} g → {back} g");
        }
        assert_eq!(map.added_mass_g(10.0), None);
        assert_eq!(map.added_mass_g(f0 * 1.01), Some(0.0));
        assert_eq!(map.added_mass_g(0.1), None);
    }
}
