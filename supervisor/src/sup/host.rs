//! The seam between the supervisor's shell and the world: its clock, its processes and its
//! ports. [`crate::up::Supervisor`] runs against a [`Host`]; the daemon's host is
//! [`crate::host::IpcHost`] (iceoryx2, spawned processes, `CLOCK_MONOTONIC`), the tests' is an
//! in-memory one with a clock they advance (`sup::fake`), so that the whole shell — bring-up,
//! switches, swaps, restarts, shutdown — runs in-process in milliseconds.
//!
//! A host decides nothing: it moves what the shell asks it to move and reports what it sees.

use flexdamp_msg::operator::{Reply, Request};
use flexdamp_msg::{
    ActuatorStatus, BusStatus, ControlCommand, Heartbeat, PayloadEstimate, SensorSample,
    SimCommand, SupervisorEvent, SupervisorState,
};
use flexdamp_runtime::launch::Launch;
use std::time::Duration;

/// A signal the shell sends to one of its processes (or a foreign one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// Ask it to stop (actuator-proc writes 0 V on its way out).
    Term,
    /// Stop it now.
    Kill,
    /// estimator-proc's fault injection: corrupt the estimate.
    Usr1,
}

/// An operator's request as received, with the token its reply goes back with.
#[derive(Debug, Clone)]
pub struct Incoming {
    /// Names the request for [`Host::reply`].
    pub token: u64,
    /// The decoded request, or why it could not be read.
    pub request: Result<Request, String>,
}

/// Why a message could not be sent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct SendError(pub String);

/// The world as the supervisor's shell sees it. Not real-time.
pub trait Host {
    /// The supervisor's clock (ns, `CLOCK_MONOTONIC` on the daemon's host).
    fn now_ns(&self) -> u64;
    /// Waits (the shell's tick, a shutdown's pause).
    fn sleep(&mut self, d: Duration);
    /// The supervisor's own pid (its instance ids and its node are derived from it).
    fn own_pid(&self) -> u32;

    /// Starts a process; returns its pid.
    fn spawn(&mut self, launch: &Launch) -> std::io::Result<u32>;
    /// Whether the process `pid` has exited, reaped: how (`exited: …`), once.
    fn try_wait(&mut self, pid: u32) -> Option<String>;
    /// Sends a signal to a process (its own or a foreign one); no reaping.
    fn signal(&mut self, pid: u32, sig: Signal) -> Result<(), SendError>;
    /// SIGKILL and reap.
    fn kill(&mut self, pid: u32);
    /// SIGTERM, then SIGKILL if it has not exited within `grace_ms`; reaped either way.
    fn terminate(&mut self, pid: u32, grace_ms: u64);
    /// Demotes a process to normal scheduling (its exit then competes with no real-time
    /// process).
    fn demote(&mut self, pid: u32);

    /// Publishes the rig's state.
    fn publish_state(&mut self, st: &SupervisorState);
    /// Publishes an event of the supervisor.
    fn publish_event(&mut self, ev: &SupervisorEvent);
    /// Publishes the payload identification's estimate.
    fn publish_payload(&mut self, e: &PayloadEstimate);
    /// Sends a command to the simulated rig.
    fn send_sim(&mut self, c: &SimCommand) -> Result<(), SendError>;

    /// Every heartbeat received since the last call, appended to `out`.
    fn heartbeats(&mut self, out: &mut Vec<Heartbeat>);
    /// Every sensor sample received since the last call.
    fn samples(&mut self, out: &mut Vec<SensorSample>);
    /// Every actuator status received since the last call.
    fn statuses(&mut self, out: &mut Vec<ActuatorStatus>);
    /// Every estimator command received since the last call.
    fn commands(&mut self, out: &mut Vec<ControlCommand>);
    /// Every status of the EtherCAT bridge received since the last call (none on `io =
    /// "sim"`).
    fn bus(&mut self, out: &mut Vec<BusStatus>);
    /// Every status of the recorder's live view received since the last call (none without
    /// `--foxglove`).
    fn live_view(&mut self, out: &mut Vec<flexdamp_msg::LiveViewStatus>);
    /// The operator's requests received since the last call.
    fn requests(&mut self) -> Vec<Incoming>;
    /// Answers the request of `token`.
    fn reply(&mut self, token: u64, reply: &Reply);

    /// Takes over a process this host did not start (a predecessor's, found running): its
    /// exit is seen by `try_wait`, and `kill`/`terminate` stop it. False if it is gone.
    fn adopt(&mut self, pid: u32) -> bool;
    /// The predecessor's record of the deployment (None: there is none; Err: unreadable).
    fn read_record(&mut self) -> Option<Result<crate::sup::adopt::DeploymentRecord, String>>;
    /// Writes the record for a successor (atomically: a reader sees the old or the new one).
    fn write_record(&mut self, r: &crate::sup::adopt::DeploymentRecord) -> Result<(), SendError>;
    /// Removes the record (a clean shutdown leaves nothing to adopt).
    fn remove_record(&mut self);

    /// Removes what dead nodes of the deployment left behind; returns how many.
    fn clean_dead_nodes(&mut self) -> usize;
    /// The live nodes of the deployment other than the supervisor's: name and pid.
    fn alive_nodes(&mut self) -> Vec<(String, u32)>;
    /// Closes the supervisor's ports and its node, removes the deployment's leftovers, and
    /// lists the files of the deployment that are still there. Called once, at the end.
    fn close(&mut self) -> Vec<String>;
}
