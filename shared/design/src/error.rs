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
        /// The matrix, by its name in the function's signature ("B", "Q", …).
        name: &'static str,
        /// The (rows, columns) the other arguments call for.
        expected: (usize, usize),
        /// The (rows, columns) it has.
        found: (usize, usize),
    },
    /// A matrix holds NaN or an infinity.
    #[error("{name} has a non-finite entry {value} at ({row}, {col})")]
    NonFinite {
        /// The matrix, by its name in the function's signature.
        name: &'static str,
        /// Row of the first non-finite entry (0-based).
        row: usize,
        /// Column of that entry (0-based).
        col: usize,
        /// The entry itself (NaN, +∞ or −∞).
        value: f64,
    },
    /// A scalar argument is outside its domain (a sampling period of zero, say).
    #[error("{name} = {value} is invalid: expected {expected}")]
    InvalidArgument {
        /// The argument, by its name in the function's signature ("ts", "gamma", …).
        name: &'static str,
        /// The value it was given.
        value: f64,
        /// Its domain, in words ("a finite number > 0").
        expected: &'static str,
    },
    /// Kernels asked for that this build does not have: [`crate::Kernels::Faer`] in a build
    /// without flexdamp-design's `faer` feature.
    #[error("the {kernels} kernels are not in this build: expected a build with flexdamp-design's `faer` feature (cargo build --release --features flexdamp-design/faer)")]
    KernelsNotBuilt {
        /// The kernel set asked for ("faer").
        kernels: &'static str,
    },
    /// A matrix that must be symmetric is not (relative asymmetry ‖M − Mᵀ‖/‖M‖ given).
    #[error("{name} must be symmetric, but its relative asymmetry is {asymmetry:e}")]
    NotSymmetric {
        /// The matrix, by its name in the function's signature.
        name: &'static str,
        /// ‖M − Mᵀ‖ / ‖M‖.
        asymmetry: f64,
    },
    /// The input weight (or measurement-noise covariance) cannot be inverted.
    #[error("{name} is singular or indefinite (reciprocal condition {rcond:e}); it must be positive definite")]
    SingularR {
        /// The weight, by its name in the function's signature ("R", "V").
        name: &'static str,
        /// Its smallest eigenvalue over its largest in magnitude, clamped at 0 (0: singular or
        /// indefinite).
        rcond: f64,
    },
    /// A mode outside the open unit disc cannot be reached by the input (PBH test).
    #[error("(A, B) is not stabilizable: the mode λ = {re} {im:+}i (|λ| = {magnitude}) is uncontrollable")]
    NotStabilizable {
        /// Real part of the uncontrollable eigenvalue λ of A.
        re: f64,
        /// Imaginary part of λ.
        im: f64,
        /// |λ| (≥ 1: on or outside the unit circle).
        magnitude: f64,
    },
    /// A mode outside the open unit disc cannot be seen in the measurements (PBH test).
    #[error(
        "(A, C) is not detectable: the mode λ = {re} {im:+}i (|λ| = {magnitude}) is unobservable"
    )]
    NotDetectable {
        /// Real part of the unobservable eigenvalue λ of A.
        re: f64,
        /// Imaginary part of λ.
        im: f64,
        /// |λ| (≥ 1: on or outside the unit circle).
        magnitude: f64,
    },
    /// The Riccati equation has no stabilizing solution: its closed loop would have
    /// eigenvalues on or too near the unit circle, or the iteration could not reach one.
    #[error("no stabilizing solution: {reason} (closed-loop spectral radius {spectral_radius})")]
    NoStabilizingSolution {
        /// What failed, in words (closed-loop eigenvalues on the unit circle, a residual
        /// that does not converge, …).
        reason: &'static str,
        /// Spectral radius of the closed loop A − BK of the candidate solution.
        spectral_radius: f64,
    },
    /// A Stein (discrete Lyapunov) equation is singular: two eigenvalues of A have λᵢ·λⱼ = 1.
    #[error("the Stein equation A X Aᵀ − X + Q = 0 has no unique solution: λᵢλⱼ = 1 (distance {distance:e})")]
    NoUniqueSolution {
        /// |λᵢλⱼ − 1| of the pair of eigenvalues of A found to break the solution (0 when the
        /// solution came out non-finite).
        distance: f64,
    },
    /// A system whose H2 norm was asked for is not stable (not in RH2).
    #[error(
        "the system is not stable (spectral radius {spectral_radius}); its H2 norm is infinite"
    )]
    Unstable {
        /// Spectral radius of the system's A (≥ 1).
        spectral_radius: f64,
    },
    /// No stabilizing controller achieves ‖T_zw‖∞ < γ (an H∞ synthesis at a γ below the
    /// optimum): the Riccati conditions fail at this γ.
    #[error("no stabilizing controller achieves ‖T_zw‖∞ < γ = {gamma}: {condition}")]
    Infeasible {
        /// The level γ asked for.
        gamma: f64,
        /// The condition that fails at it, in words (a Riccati solution that is not
        /// stabilizing or not positive semidefinite, the coupling condition, …).
        condition: &'static str,
    },
    /// An eigenvalue or Schur iteration did not converge.
    #[error("the {what} did not converge")]
    NoConvergence {
        /// The computation, in words ("complex Schur iteration", "SVD of the frequency
        /// response", …).
        what: &'static str,
    },
}
