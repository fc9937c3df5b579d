//! The supervisor: the daemon `rig up` runs on the rig PC. It launches the deployment's
//! processes, watches their heartbeats and the closed loop, restarts what dies, switches
//! PD ↔ damping, swaps controllers live, and answers the operator.
//!
//! Owns the deployment description ([`deploy`]), the pure machines that decide ([`sup`]), the
//! shell that performs what they decide ([`up`]) against a [`sup::host::Host`] (the daemon's
//! is [`host::IpcHost`]), the bring-up of a deployment's processes ([`launch`]), the operator's
//! client ([`client`]), the check of what a deployment leaves behind ([`cleanup`]), and the
//! stop of a deployment whose supervisor is gone ([`orphans`], by [`pidfd`]).
//!
//! Must not depend on the desk tools (experiment, plots, benchmarks, fault campaign: the
//! `desk` crate), compute anything a process of the pipeline also computes, or sit on the
//! real-time path.

#![warn(missing_docs)]

pub mod cleanup;
pub mod client;
pub mod deploy;
pub mod host;
pub mod launch;
pub mod orphans;
pub mod pidfd;
pub mod sup;
pub mod up;
