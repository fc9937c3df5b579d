//! The daemon's [`Host`]: iceoryx2 ports of the deployment, processes spawned with
//! [`Launch`], and `CLOCK_MONOTONIC`. It moves what the shell asks and reports what it sees;
//! it decides nothing.

use crate::pidfd::{pidfd_exited, pidfd_signal, pidfd_terminate};
use crate::sup::host::{Host, Incoming, SendError, Signal};
use flexdamp_model::config::DeploymentConfig;
use flexdamp_msg::operator::Reply;
use flexdamp_msg::{
    ActuatorStatus, BusStatus, ControlCommand, Heartbeat, OperatorRequest, OperatorResponse,
    PayloadEstimate, SensorSample, SimCommand, SupervisorEvent, SupervisorState,
};
use flexdamp_runtime::ipc::{self, publisher, services};
use flexdamp_runtime::launch::Launch;
use flexdamp_runtime::rt::now_ns;
use std::collections::HashMap;
use std::process::Child;
use std::time::Duration;

/// An operator request received and not answered yet.
type ActiveRequest = iceoryx2::active_request::ActiveRequest<
    iceoryx2::prelude::ipc::Service,
    OperatorRequest,
    (),
    OperatorResponse,
    (),
>;

/// The supervisor's ports; dropped, all of them, before the deployment is swept.
struct Ports {
    state_pub: ipc::Publisher<SupervisorState>,
    event_pub: ipc::Publisher<SupervisorEvent>,
    sim_pub: ipc::Publisher<SimCommand>,
    payload_pub: ipc::Publisher<PayloadEstimate>,
    heartbeats: ipc::Subscriber<Heartbeat>,
    samples: ipc::Subscriber<SensorSample>,
    statuses: ipc::Subscriber<ActuatorStatus>,
    commands: ipc::Subscriber<ControlCommand>,
    bus: ipc::Subscriber<BusStatus>,
    live: ipc::Subscriber<flexdamp_msg::LiveViewStatus>,
    server: ipc::OperatorServer,
}

/// The deployment's iceoryx2 domain, the supervisor's node and ports, and its children.
pub struct IpcHost {
    domain: ipc::Domain,
    node: Option<ipc::IpcNode>,
    ports: Option<Ports>,
    children: HashMap<u32, Child>,
    /// Processes a predecessor started, taken over: a pidfd each (a pid could be reused by
    /// another process once this one exits; its pidfd cannot).
    adopted: HashMap<u32, std::os::fd::OwnedFd>,
    /// Where the supervisor's record for a successor is ([`IpcHost::record_path`]).
    record_path: std::path::PathBuf,
    pending: HashMap<u64, ActiveRequest>,
    next_token: u64,
}

/// Why the supervisor's IPC could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    /// A node or a port could not be had.
    #[error(transparent)]
    Ipc(#[from] ipc::IpcError),
    /// The operator service's one server slot is taken: another supervisor runs this
    /// deployment.
    #[error("{source}: a supervisor already runs for deployment prefix {prefix:?}")]
    AlreadyRunning {
        /// The deployment's prefix.
        prefix: String,
        /// iceoryx2's refusal to create the operator server (`ExceedsMaxSupportedServers`).
        #[source]
        source: ipc::IpcError,
    },
}

impl IpcHost {
    /// Opens the deployment's domain (its dead nodes cleaned first), the supervisor's node and
    /// its ports. Not real-time.
    pub fn open(d: &DeploymentConfig) -> Result<Self, HostError> {
        let domain = ipc::Domain::new(d)?;
        domain.clean_dead_nodes();
        let node = domain.node("supervisor")?;
        let server = ipc::operator_server(&node).map_err(|source| {
            use iceoryx2::service::port_factory::server::ServerCreateError;
            // Only a full server slot means another supervisor; anything else is its own cause.
            let taken = source.source.downcast_ref::<ServerCreateError>()
                == Some(&ServerCreateError::ExceedsMaxSupportedServers);
            if taken {
                HostError::AlreadyRunning {
                    prefix: d.prefix.clone(),
                    source,
                }
            } else {
                HostError::Ipc(source)
            }
        })?;
        let ports = Ports {
            state_pub: publisher(&node, services::SUPERVISOR_STATE)?,
            event_pub: publisher(&node, services::SUPERVISOR_EVENT)?,
            sim_pub: publisher(&node, services::SIM_COMMAND)?,
            payload_pub: publisher(&node, services::PAYLOAD)?,
            heartbeats: ipc::subscriber_with_buffer(
                &node,
                services::HEARTBEAT,
                ipc::RECORDER_BUFFER,
            )?,
            samples: ipc::subscriber_with_buffer(&node, services::SENSOR, ipc::RECORDER_BUFFER)?,
            statuses: ipc::subscriber_with_buffer(&node, services::ACTUATOR, ipc::RECORDER_BUFFER)?,
            commands: ipc::subscriber_with_buffer(&node, services::COMMAND, ipc::RECORDER_BUFFER)?,
            bus: ipc::subscriber(&node, services::HW_BUS)?,
            live: ipc::subscriber(&node, services::LIVE_VIEW)?,
            server,
        };
        Ok(IpcHost {
            record_path: Self::record_path(d),
            domain,
            node: Some(node),
            ports: Some(ports),
            children: HashMap::new(),
            adopted: HashMap::new(),
            pending: HashMap::new(),
            next_token: 1,
        })
    }
}

impl IpcHost {
    /// The supervisor's record for its successor: in the deployment's iceoryx2 root path,
    /// named with its prefix, so that it belongs to the one deployment and a clean shutdown
    /// that forgot it would list it as left behind.
    pub fn record_path(d: &DeploymentConfig) -> std::path::PathBuf {
        std::path::Path::new(&d.root_path).join(format!("{}supervisor.json", d.prefix))
    }
}

fn pid_of(pid: u32) -> Option<rustix::process::Pid> {
    rustix::process::Pid::from_raw(pid as i32)
}

fn drain<T: Copy + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    sub: Option<&ipc::Subscriber<T>>,
    out: &mut Vec<T>,
) {
    if let Some(s) = sub {
        while let Ok(Some(x)) = s.receive() {
            out.push(*x);
        }
    }
}

impl Host for IpcHost {
    fn now_ns(&self) -> u64 {
        now_ns()
    }

    fn sleep(&mut self, d: Duration) {
        std::thread::sleep(d);
    }

    fn own_pid(&self) -> u32 {
        std::process::id()
    }

    /// A binary named without a path is the one beside `rig`.
    fn spawn(&mut self, launch: &Launch) -> std::io::Result<u32> {
        let mut launch = launch.clone();
        if !launch.binary.to_string_lossy().contains('/') {
            let name = launch.binary.to_string_lossy().to_string();
            launch.binary = crate::launch::sibling(&name)
                .map_err(|e| std::io::Error::new(std::io::ErrorKind::NotFound, format!("{e:#}")))?;
        }
        let child = launch.spawn()?;
        let pid = child.id();
        self.children.insert(pid, child);
        Ok(pid)
    }

    fn try_wait(&mut self, pid: u32) -> Option<String> {
        if let Some(fd) = self.adopted.get(&pid) {
            if !pidfd_exited(fd, 0) {
                return None;
            }
            self.adopted.remove(&pid);
            // Not our child: its exit status went to whoever reaps it.
            return Some("exited (adopted; its status is its parent's)".into());
        }
        let c = self.children.get_mut(&pid)?;
        match c.try_wait() {
            Ok(Some(st)) => {
                self.children.remove(&pid);
                Some(format!("exited: {st}"))
            }
            _ => None,
        }
    }

    fn signal(&mut self, pid: u32, sig: Signal) -> Result<(), SendError> {
        let s = match sig {
            Signal::Term => rustix::process::Signal::TERM,
            Signal::Kill => rustix::process::Signal::KILL,
            Signal::Usr1 => rustix::process::Signal::USR1,
        };
        let p = pid_of(pid).ok_or_else(|| SendError(format!("no such pid {pid}")))?;
        rustix::process::kill_process(p, s).map_err(|e| SendError(format!("pid {pid}: {e}")))
    }

    fn kill(&mut self, pid: u32) {
        if let Some(fd) = self.adopted.remove(&pid) {
            let _ = pidfd_signal(&fd, libc::SIGKILL);
            let _ = pidfd_exited(&fd, 1000);
            return;
        }
        if let Some(mut c) = self.children.remove(&pid) {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    fn terminate(&mut self, pid: u32, grace_ms: u64) {
        if let Some(fd) = self.adopted.remove(&pid) {
            pidfd_terminate(&fd, grace_ms);
            return;
        }
        if let Some(c) = self.children.remove(&pid) {
            let _ = crate::sup::shutdown::terminate(c, grace_ms, crate::up::TICK);
        }
    }

    fn demote(&mut self, pid: u32) {
        if !self.children.contains_key(&pid) && !self.adopted.contains_key(&pid) {
            return;
        }
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: sched_setscheduler(2) on our own child's pid with a valid parameter block;
        // lowering a policy needs no privilege, and a failure leaves it as it was.
        unsafe {
            libc::sched_setscheduler(pid as libc::pid_t, libc::SCHED_OTHER, &param);
        }
    }

    fn publish_state(&mut self, st: &SupervisorState) {
        if let Some(p) = &self.ports {
            let _ = p.state_pub.send_copy(*st);
        }
    }

    fn publish_event(&mut self, ev: &SupervisorEvent) {
        if let Some(p) = &self.ports {
            let _ = p.event_pub.send_copy(*ev);
        }
    }

    fn publish_payload(&mut self, e: &PayloadEstimate) {
        if let Some(p) = &self.ports {
            let _ = p.payload_pub.send_copy(*e);
        }
    }

    fn send_sim(&mut self, c: &SimCommand) -> Result<(), SendError> {
        let p = self
            .ports
            .as_ref()
            .ok_or_else(|| SendError("the supervisor's ports are closed".into()))?;
        p.sim_pub
            .send_copy(*c)
            .map(|_| ())
            .map_err(|e| SendError(format!("could not reach rig-sim: {e:?}")))
    }

    fn heartbeats(&mut self, out: &mut Vec<Heartbeat>) {
        drain(self.ports.as_ref().map(|p| &p.heartbeats), out);
    }

    fn samples(&mut self, out: &mut Vec<SensorSample>) {
        drain(self.ports.as_ref().map(|p| &p.samples), out);
    }

    fn statuses(&mut self, out: &mut Vec<ActuatorStatus>) {
        drain(self.ports.as_ref().map(|p| &p.statuses), out);
    }

    fn commands(&mut self, out: &mut Vec<ControlCommand>) {
        drain(self.ports.as_ref().map(|p| &p.commands), out);
    }

    fn bus(&mut self, out: &mut Vec<BusStatus>) {
        drain(self.ports.as_ref().map(|p| &p.bus), out);
    }

    fn live_view(&mut self, out: &mut Vec<flexdamp_msg::LiveViewStatus>) {
        drain(self.ports.as_ref().map(|p| &p.live), out);
    }

    fn requests(&mut self) -> Vec<Incoming> {
        let mut out = Vec::new();
        let Some(p) = &self.ports else {
            return out;
        };
        while let Ok(Some(r)) = p.server.receive() {
            let token = self.next_token;
            self.next_token += 1;
            out.push(Incoming {
                token,
                request: r.request().map_err(|e| e.to_string()),
            });
            self.pending.insert(token, r);
        }
        out
    }

    fn reply(&mut self, token: u64, reply: &Reply) {
        if let Some(r) = self.pending.remove(&token) {
            let _ = r.send_copy(OperatorResponse::new(reply));
        }
    }

    fn clean_dead_nodes(&mut self) -> usize {
        self.domain.clean_dead_nodes()
    }

    fn adopt(&mut self, pid: u32) -> bool {
        let Some(p) = pid_of(pid) else {
            return false;
        };
        match crate::pidfd::open(p) {
            Some(fd) if !pidfd_exited(&fd, 0) => {
                self.adopted.insert(pid, fd);
                true
            }
            _ => false,
        }
    }

    fn read_record(&mut self) -> Option<Result<crate::sup::adopt::DeploymentRecord, String>> {
        let text = match std::fs::read_to_string(&self.record_path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return None,
            Err(e) => return Some(Err(format!("{}: {e}", self.record_path.display()))),
        };
        Some(
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", self.record_path.display())),
        )
    }

    fn write_record(&mut self, r: &crate::sup::adopt::DeploymentRecord) -> Result<(), SendError> {
        let tmp = self.record_path.with_extension("json.new");
        let text = serde_json::to_string_pretty(r).map_err(|e| SendError(e.to_string()))?;
        if let Some(dir) = self.record_path.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        std::fs::write(&tmp, text)
            .and_then(|()| std::fs::rename(&tmp, &self.record_path))
            .map_err(|e| SendError(format!("{}: {e}", self.record_path.display())))
    }

    fn remove_record(&mut self) {
        let _ = std::fs::remove_file(&self.record_path);
    }

    fn alive_nodes(&mut self) -> Vec<(String, u32)> {
        match &self.node {
            Some(n) => self.domain.alive_nodes(n),
            None => Vec::new(),
        }
    }

    fn close(&mut self) -> Vec<String> {
        // Our own ports first: a service we still hold is no leftover of a killed process,
        // and must not be counted (or force-removed) as one.
        self.pending.clear();
        self.ports = None;
        if let Some(node) = self.node.take() {
            // While our own node still exists: listing nodes with none left would create the
            // deployment's management files again.
            self.domain.clean_dead_nodes();
            // Nodes the supervisor did not start may outlive it (on EtherCAT, the simulated
            // segment's rig-sim beyond the bus): their files are theirs, not leftovers.
            let others = self.domain.alive_nodes(&node);
            if !others.is_empty() {
                tracing::info!(
                    ?others,
                    "nodes of the deployment that the supervisor did not start still run; \
                     their files stay"
                );
                return Vec::new();
            }
            let swept = self.domain.sweep_stale_services(&node);
            if swept > 0 {
                tracing::info!(
                    swept,
                    "removed services that processes killed mid-cleanup left"
                );
            }
        }
        self.domain.remove_global_segment_after_shutdown();
        crate::cleanup::remove_and_list(&self.domain)
    }
}
