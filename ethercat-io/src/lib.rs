//! The real rig's I/O bridge: an EtherCAT MainDevice (ethercrab) on one network interface,
//! offering the loop processes the services the simulated rig offers (`rig/hw/*`).
//!
//! [`image`] is pure (the segment check, the signals' places, the counter unwrapping);
//! [`txrx`] owns the raw socket; [`bus`] is the segment through ethercrab; [`bridge`] the
//! loop between it and iceoryx2.

#![warn(missing_docs)]

pub mod bridge;
pub mod bus;
pub mod image;
pub mod txrx;
