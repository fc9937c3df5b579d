//! The rig as a model: its configuration (one TOML format, SI inside, the paper's rig as the
//! embedded default), the physical model of the wrist and the beam, and the paper's designs on
//! it (the design model, its discretization, the LQR and H2 presets, design files).
//!
//! Owns the numbers of the rig. Must not do I/O beyond reading a file it is handed, must not
//! touch IPC, processes or signals, and must not run in a real-time loop (it allocates).

// `!(x > 0.0)` is how this crate says "not a positive number, NaN included": the negated
// comparison is the point, not an accident.
#![warn(missing_docs)]
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod config;
pub mod ethercat;
pub mod payload;
pub mod physical;
pub mod presets;
pub mod synthesis;
