//! The supervisor's decisions, one job per module, each a pure machine unit-tested without
//! processes: the process table and its restart policy ([`procs`]), heartbeats and hang
//! detection ([`health`]), the schedule of modes, moves, re-homing and takeover
//! ([`schedule`]), the swap's phases and readiness judge ([`swap`]), the operator's requests
//! ([`operator`]), the shutdown order ([`shutdown`]), the closed loop's monitors and their fallbacks
//! ([`assurance`]), processes of the loop the supervisor did not launch ([`foreign`]). `up.rs` is the thin shell that receives,
//! asks them, and performs what they decide (spawn, kill, publish).

pub mod assurance;
pub mod foreign;
pub mod health;
pub mod notify;
pub mod operator;
pub mod procs;
pub mod schedule;
pub mod shutdown;
pub mod swap;
