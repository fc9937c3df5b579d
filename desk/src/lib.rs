//! The desk tools: what an engineer runs at a desk, offline or against a deployment of its
//! own, never what the rig PC needs to run the loop. The paper's experiment and the mass
//! sweep ([`experiment`]), the designs and the configuration ([`design`]), figures and export
//! of a recording ([`plots`], [`recording`]), the fault campaign ([`faults`]), the
//! benchmarks ([`design_bench`], [`latency_bench`], [`swap_bench`]) the systemd unit
//! ([`install`]) and the veth pair a simulated EtherCAT segment runs on ([`veth`]).
//!
//! Depends on the supervisor's library for one bring-up path and the operator's client; the
//! supervisor depends on nothing here. Must not decide what the supervisor decides.

#![warn(missing_docs)]

pub mod assurance_replay;
pub mod design;
pub mod design_bench;
pub mod experiment;
pub mod faults;
pub mod install;
pub mod latency_bench;
pub mod plots;
pub mod recording;
pub mod swap_bench;
pub mod veth;
