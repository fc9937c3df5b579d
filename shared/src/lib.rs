//! What every process of the rig shares: the physical model, the design numerics, the
//! configuration and (in later layers) the message types and the controllers.
//!
//! Owns the numbers; does no I/O beyond reading a configuration it is handed, and starts no
//! process. Real-time code paths in this crate are marked `Real-time: yes` in their docs.

// `!(x > 0.0)` is how this crate says "not a positive number, NaN included": the negated
// comparison is the point, not an accident.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod config;
pub mod control;
pub mod design;
pub mod experiment;
pub mod health;
pub mod ipc;
pub mod metrics;
pub mod model;
pub mod msg;
pub mod pipeline;
pub mod plant;
pub mod process;
pub mod rig_io;
pub mod rt;
pub mod sim_io;
pub mod synthesis;
