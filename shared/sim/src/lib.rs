//! The simulated world: the truth plant (richer than any design model), the offline
//! experiment of the paper's Section 4, and the metrics a run is judged by.
//!
//! Owns the simulation and its evaluation. Must not touch IPC or processes: rig-sim moves the
//! truth plant's inputs and outputs over iceoryx2, the experiment runs it in one process. The
//! plant's step is allocation-free; the experiment and the metrics are not real-time.

// `!(x > 0.0)` is how this crate says "not a positive number, NaN included": the negated
// comparison is the point, not an accident.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod experiment;
pub mod metrics;
pub mod plant;
