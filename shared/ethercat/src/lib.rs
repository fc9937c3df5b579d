//! flexdamp-ethercat: a simulated EtherCAT segment — an EK1100 coupler with an EL5101
//! encoder, an EL4132 analog output and an EL3102 analog input terminal — answering real
//! frames as the ESCs (EtherCAT SubDevice controllers) of those terminals would, so that an
//! unmodified MainDevice (ethercrab, SOEM) enumerates, configures, reaches OP and exchanges
//! process data with it over a raw socket.
//!
//! It owns the bus side: the ESC register and process memory, addressing, working counters,
//! the SII EEPROM images, the AL state machine, SyncManagers and FMMUs ([`segment`]); the
//! catalogue of the four terminals and their process data ([`terminals`]); the raw socket
//! ([`socket`], Linux). The plant is reached only through [`terminals::TerminalIo`], which
//! speaks SI units.
//!
//! It must not read a clock (every entry point is given the time), know about the rig's
//! configuration or IPC, allocate per frame, or panic on any input: a malformed frame is
//! ignored.

#![warn(missing_docs)]

pub mod segment;
pub mod sii;
#[cfg(target_os = "linux")]
pub mod socket;
pub mod terminals;

#[cfg(test)]
mod tests;

pub use segment::{AlState, FaultError, Segment};
pub use terminals::{SegmentParams, SensorSignals, TerminalIo};
