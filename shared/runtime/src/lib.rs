//! What a process of the rig needs around its loop: the iceoryx2 services and ports (one place
//! each is opened, one cleanup), the simulated rig's DAQ as a [`RigIo`](flexdamp_control::rig_io::RigIo)
//! over iceoryx2, the monotonic clock and the periodic loop on absolute deadlines, real-time
//! setup (memory locking, SCHED_FIFO, CPU pinning), heartbeats, logging and signals.
//!
//! Owns the plumbing. Must not decide anything about the rig (no controller, no mode logic):
//! decisions live in flexdamp-control (per sample) and the supervisor (per event).

// `!(x > 0.0)` is how this crate says "not a positive number, NaN included": the negated
// comparison is the point, not an accident.
#![warn(missing_docs)]
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod health;
pub mod ipc;
pub mod launch;
pub mod logfwd;
pub mod process;
pub mod rt;
pub mod sim_io;
