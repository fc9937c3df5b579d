//! The one error type of the design numerics.

use thiserror::Error;

/// Why a design function refused its input or could not deliver a trustworthy answer.
///
/// Every variant carries the values a user needs to see what went wrong; `Display` says it in
/// plain words. No design function panics or returns a silently wrong matrix instead.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DesignError {
    /// A matrix has the wrong shape for the others it was given with.
    #[error("incompatible dimensions of {name}: expected {expected:?} but found {found:?}")]
    DimensionMismatch {
        name: &'static str,
        expected: (usize, usize),
        found: (usize, usize),
    },
    /// A matrix holds NaN or an infinity.
    #[error("{name} has a non-finite entry {value} at ({row}, {col})")]
    NonFinite {
        name: &'static str,
        row: usize,
        col: usize,
        value: f64,
    },
    /// A scalar argument is outside its domain (a sampling period of zero, say).
    #[error("{name} = {value} is invalid: expected {expected}")]
    InvalidArgument {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    /// A matrix that must be symmetric is not (relative asymmetry ‖M − Mᵀ‖/‖M‖ given).
    #[error("{name} must be symmetric, but its relative asymmetry is {asymmetry:e}")]
    NotSymmetric { name: &'static str, asymmetry: f64 },
    /// The input weight (or measurement-noise covariance) cannot be inverted.
    #[error("{name} is singular or indefinite (reciprocal condition {rcond:e}); it must be positive definite")]
    SingularR { name: &'static str, rcond: f64 },
    /// A mode outside the open unit disc cannot be reached by the input (PBH test).
    #[error("(A, B) is not stabilizable: the mode λ = {re} {im:+}i (|λ| = {magnitude}) is uncontrollable")]
    NotStabilizable { re: f64, im: f64, magnitude: f64 },
    /// A mode outside the open unit disc cannot be seen in the measurements (PBH test).
    #[error(
        "(A, C) is not detectable: the mode λ = {re} {im:+}i (|λ| = {magnitude}) is unobservable"
    )]
    NotDetectable { re: f64, im: f64, magnitude: f64 },
    /// The Riccati equation has no stabilizing solution: its closed loop would have
    /// eigenvalues on or too near the unit circle, or the iteration could not reach one.
    #[error("no stabilizing solution: {reason} (closed-loop spectral radius {spectral_radius})")]
    NoStabilizingSolution {
        reason: &'static str,
        spectral_radius: f64,
    },
    /// A Stein (discrete Lyapunov) equation is singular: two eigenvalues of A have λᵢ·λⱼ = 1.
    #[error("the Stein equation A X Aᵀ − X + Q = 0 has no unique solution: λᵢλⱼ = 1 (distance {distance:e})")]
    NoUniqueSolution { distance: f64 },
    /// A system whose H2 norm was asked for is not stable (not in RH2).
    #[error(
        "the system is not stable (spectral radius {spectral_radius}); its H2 norm is infinite"
    )]
    Unstable { spectral_radius: f64 },
    /// No stabilizing controller achieves ‖T_zw‖∞ < γ (an H∞ synthesis at a γ below the
    /// optimum): the Riccati conditions fail at this γ.
    #[error("no stabilizing controller achieves ‖T_zw‖∞ < γ = {gamma}: {condition}")]
    Infeasible { gamma: f64, condition: &'static str },
    /// An eigenvalue or Schur iteration did not converge.
    #[error("the {what} did not converge")]
    NoConvergence { what: &'static str },
}
