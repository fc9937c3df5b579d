//! Design numerics: discretization, Riccati and Stein equations, LQR, Kalman and H2 designs,
//! the H∞ norm and H∞ synthesis.
//!
//! `nalgebra::DMatrix<f64>` at the boundary, names and sign conventions as in MATLAB and
//! python-control (`c2d_zoh`, `dare`, `dlqr`, `dlqry`, `dlyap`, `h2_norm`, `hinf_norm`). Design-time code:
//! it allocates freely and must never be called from a real-time loop. Every function checks
//! its input and returns a [`DesignError`] rather than panicking or returning a wrong matrix.
//!
//! Depends on nalgebra, faer (the dense kernels of large doubling steps; the `faer` feature), thiserror and serde
//! only: it must not pull in IPC, a command line, a
//! logger or signal handling, so that a user who wants `dare` compiles the numerics alone.

#![warn(missing_docs)]
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod c2d;
mod check;
mod error;
mod estimator;
mod h2;
mod hinf;
mod hinfsyn;
mod lyap;
mod riccati;

pub use c2d::c2d_zoh;
pub use check::{eigenvalues, spectral_radius};
pub use error::DesignError;
pub use estimator::{
    current_estimator_gain, estimator_error_dynamics, h2_estimator, kalman_current,
};
pub use h2::{
    closed_loop, closed_loop_h2_norm, estimator_h2_norm, h2syn, state_feedback_h2_norm,
    GeneralizedPlant, H2Design,
};
pub use hinf::hinf_norm;
pub use hinfsyn::{
    closed_loop_general, hinfsyn, hinfsyn_gamma, HinfDesign, HinfObserver, HINFSYN_TOLERANCE,
};
pub use lyap::{dlyap, h2_norm};
pub use riccati::{
    dare, dare_solve, dare_solve_with, dare_with, dlqr, dlqry, DareSolution, Kernels, FAER_BUILT,
    FAER_FROM_N, UNIT_CIRCLE_MARGIN,
};
