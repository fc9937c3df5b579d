//! The simulated world: the truth plant (richer than any design model), the simulated rig's
//! hardware around it ([`rig::SimRig`]: the DAQ's conversions, the amplifier's watchdog), the
//! offline experiment of the paper's Section 4, and the metrics a run is judged by; and the
//! payload's online identification ([`ident`]: ARX and free-decay fits of the first mode from
//! the wrist torque; [`bank`]: the payload from a move under any controller, by a bank of
//! payload models) with the payload-aware rig's policy ([`adaptive`]), which the supervisor
//! runs live and the experiment offline, the same code. The real-time processes do not link
//! this crate (`cargo tree -p estimator-proc -e normal` shows no flexdamp-sim): the presets
//! they design live in `flexdamp_model::presets`.
//!
//! Owns the simulation and its evaluation. Must not touch IPC, processes or clocks, and must
//! not log: rig-sim moves the simulated rig's inputs and outputs over iceoryx2 and passes it
//! the time; the experiment runs it in one process, on the loop's own sample clock. The
//! plant's and the rig's steps are allocation-free; the experiment and the metrics are not
//! real-time.

// `!(x > 0.0)` is how this crate says "not a positive number, NaN included": the negated
// comparison is the point, not an accident.
#![warn(missing_docs)]
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod adaptive;
pub mod bank;
pub mod experiment;
pub mod ident;
pub mod metrics;
pub mod plant;
pub mod rig;
