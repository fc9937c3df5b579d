//! The iceoryx2 side of the deployment: one configuration (prefix and root path, so that two
//! deployments or two tests run side by side), the service names, and the one place each
//! service is opened, with the same quality of service for every process.
//!
//! No string literal for a service name exists anywhere else.

use core::fmt::Debug;
use flexdamp_model::config::DeploymentConfig;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use thiserror::Error;

/// The services of a deployment, defined once: each service's name, its recording topic (the
/// name under `/`), the message it carries ([`services`]), who publishes it and who
/// subscribes. The recorder (its channel table, `recorder::channels`), the docs (checked by a
/// test) and every process take names from here.
macro_rules! service_table {
    ($($(#[$doc:meta])* $id:ident = $name:literal : $msg:ty, $publishers:literal -> $subscribers:literal;)*) => {
        /// Each service with the one message type it carries: the only way to open one, so
        /// that a type cannot be paired with another service's name.
        pub mod services {
            use super::Service;
            #[allow(unused_imports)]
            use flexdamp_msg::*;
            $($(#[$doc])* pub const $id: Service<$msg> = Service::new($name, concat!("/", $name));)*
        }

        /// The whole table, as data.
        pub fn services() -> Vec<ServiceInfo> {
            vec![$(ServiceInfo {
                name: $name,
                topic: concat!("/", $name),
                message: stringify!($msg),
                publishers: $publishers,
                subscribers: $subscribers,
            },)*]
        }
    };
}

/// A service of the table and the message it carries ([`services`]). Its ports come from
/// [`publisher`], [`subscriber`], [`notifier`] and [`listener`].
pub struct Service<T> {
    /// The service's name (under the deployment's prefix).
    pub name: &'static str,
    /// Its recording topic: the name under `/` (`/rig/sensor`).
    pub topic: &'static str,
    _message: core::marker::PhantomData<fn() -> T>,
}

impl<T> Service<T> {
    const fn new(name: &'static str, topic: &'static str) -> Self {
        Service {
            name,
            topic,
            _message: core::marker::PhantomData,
        }
    }
}

impl<T> Service<T> {
    /// The same service as a build with another message layout `U` would open it: only
    /// for the tests of what such a mismatch is told.
    pub const fn as_another_build<U>(self) -> Service<U> {
        Service::new(self.name, self.topic)
    }
}

impl<T> Clone for Service<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Service<T> {}

impl<T> core::fmt::Debug for Service<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Service({})", self.name)
    }
}

/// One row of the service table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceInfo {
    /// The service's name under the deployment's prefix (`rig/sensor`).
    pub name: &'static str,
    /// Its recording topic (`/rig/sensor`).
    pub topic: &'static str,
    /// The message type (in flexdamp_msg).
    pub message: &'static str,
    /// Who publishes it, in words.
    pub publishers: &'static str,
    /// Who subscribes, in words.
    pub subscribers: &'static str,
}

service_table! {
    /// The loop's samples (+ event).
    SENSOR = "rig/sensor": SensorSample, "sensor-proc" -> "estimator-proc, actuator-proc, supervisor, recorder";
    /// A controller's command for a sample (+ event).
    COMMAND = "rig/command": ControlCommand, "estimator-proc (each instance)" -> "actuator-proc, supervisor, recorder";
    /// What actuator-proc applied (+ event).
    ACTUATOR = "rig/actuator": ActuatorStatus, "actuator-proc" -> "estimator-proc, recorder";
    /// The DAQ's latched registers (the simulated rig's hardware bus).
    HW_RAW = "rig/hw/raw": RawHardware, "rig-sim" -> "sensor-proc";
    /// The DAC register (+ event, so the simulated amplifier follows a write at once, as
    /// hardware does).
    HW_DAC = "rig/hw/dac": DacWrite, "actuator-proc" -> "rig-sim";
    /// The DAQ's conversion trigger, with the instant to convert at (+ event).
    HW_LATCH = "rig/hw/latch": LatchRequest, "sensor-proc" -> "rig-sim";
    /// The real rig's EtherCAT segment: state, working-counter errors, lost frames, the
    /// devices' AL states, round trips (10 Hz).
    HW_BUS = "rig/hw/bus": BusStatus, "ethercat-io" -> "supervisor, recorder";
    /// Each process-data exchange's times (the bus's own hop), for the latency benchmark.
    HW_EXCHANGE = "rig/hw/exchange": BusExchange, "ethercat-io" -> "rig bench latency";
    /// The simulated rig's truth, for evaluation only (never fed back).
    SIM_TRUTH = "rig/sim/truth": SimTruth, "rig-sim" -> "recorder, tests, benchmarks";
    /// Commands to the simulated rig (strike, payload).
    SIM_COMMAND = "rig/sim/command": SimCommand, "supervisor, tests" -> "rig-sim";
    /// The one truth about what the rig does (history 1) (+ event).
    SUPERVISOR_STATE = "rig/supervisor/state": SupervisorState, "supervisor" -> "estimator-proc, actuator-proc, recorder";
    /// What the supervisor did or saw.
    SUPERVISOR_EVENT = "rig/supervisor/event": SupervisorEvent, "supervisor" -> "recorder";
    /// Proof of progress, ~10 Hz from every process's loop.
    HEARTBEAT = "rig/heartbeat": Heartbeat, "every process" -> "supervisor, recorder";
    /// The online identification's payload estimate, when a fit counts.
    PAYLOAD = "rig/payload": PayloadEstimate, "supervisor" -> "recorder";
    /// The processes' own warnings and errors, forwarded off their loops.
    PROCESS_LOG = "rig/process/log": ProcessLog, "every process (a thread of its own)" -> "recorder";
    /// The recorder's live view: its clients of each protocol, once a second.
    LIVE_VIEW = "rig/recorder/live": LiveViewStatus, "recorder" -> "supervisor";
    /// Operator requests → replies (request-response).
    OPERATOR = "rig/operator": OperatorRequest, "rig status|mode|move|impulse|kill|swap|down" -> "supervisor";
}

/// A subscriber's buffer on the loop's services: a loop process uses the newest sample only,
/// so a deep buffer would only hold stale data.
pub const LOOP_BUFFER: usize = 64;
/// The recorder's buffer: deep enough to ride out a stall of a second at 1 kHz.
pub const RECORDER_BUFFER: usize = 2048;

/// Why an IPC resource could not be had: what was asked, iceoryx2's own error (its source,
/// to be matched by type), and the likely cause where one can be named.
#[derive(Debug, Error)]
#[error("iceoryx2: {what}: {source:?}{hint}")]
pub struct IpcError {
    /// What was asked ("opening service rig/sensor", "creating node …").
    pub what: String,
    /// iceoryx2's own error, kept as the source so that it can be matched by type.
    #[source]
    pub source: Box<dyn std::error::Error + Send + Sync + 'static>,
    /// The likely cause, when one can be named (empty otherwise).
    pub hint: String,
}

fn err(what: impl Into<String>, e: impl std::error::Error + Send + Sync + 'static) -> IpcError {
    IpcError {
        what: what.into(),
        source: Box::new(e),
        hint: String::new(),
    }
}

/// A deployment's iceoryx2 domain: its configuration (prefix and root path) and the cleanup
/// of what its nodes leave behind. Named after iceoryx2's own word for it, so that it is not
/// mistaken for the deployment file (`rig`'s `deploy::Deployment`) or the configuration
/// section it is built from ([`flexdamp_model::config::DeploymentConfig`]).
#[derive(Debug, Clone)]
pub struct Domain {
    /// The iceoryx2 configuration every node of the deployment uses.
    pub config: iceoryx2::config::Config,
    /// The deployment's prefix: the file-name prefix of all its shared-memory resources.
    pub prefix: String,
    /// The folder its node and service files live in (ends with `/`).
    pub root_path: String,
}

/// A publish-subscribe service's port factory, carrying `T`.
pub type PubSub<T> = publish_subscribe::PortFactory<ipc::Service, T, ()>;
/// An event service's port factory.
pub type Event = event::PortFactory<ipc::Service>;
/// A node of the deployment, on iceoryx2's inter-process service.
pub type IpcNode = Node<ipc::Service>;

impl Domain {
    /// Builds the iceoryx2 configuration for a deployment's prefix and root path.
    pub fn new(d: &DeploymentConfig) -> Result<Self, IpcError> {
        let mut config = iceoryx2::config::Config::global_config().clone();
        config.global.prefix = FileName::new(d.prefix.as_bytes()).map_err(|e| {
            err(
                format!(
                    "deployment.prefix = {:?} is not a valid file name",
                    d.prefix
                ),
                e,
            )
        })?;
        let root = if d.root_path.ends_with('/') {
            d.root_path.clone()
        } else {
            format!("{}/", d.root_path)
        };
        let path = Path::new(root.as_bytes()).map_err(|e| {
            err(
                format!(
                    "deployment.root_path = {:?} is not a valid path",
                    d.root_path
                ),
                e,
            )
        })?;
        config.global.set_root_path(&path);
        Ok(Domain {
            config,
            prefix: d.prefix.clone(),
            root_path: root,
        })
    }

    /// A node of this deployment. The process keeps its own signal handling.
    pub fn node(&self, name: &str) -> Result<IpcNode, IpcError> {
        let node_name = NodeName::new(name).map_err(|e| err(format!("node name {name:?}"), e))?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| err(format!("creating node {name}"), e))
    }

    /// Removes the deployment's global management segment (`/dev/shm/<prefix>…global_mgmt`,
    /// iceoryx2's node counter), which iceoryx2 keeps by design after the last node has gone.
    /// Only for the one who stopped every process of the deployment (the supervisor at the end
    /// of its shutdown, a test after its processes): a process still running would lose its
    /// node counter. Returns whether a segment was removed.
    ///
    /// iceoryx2 0.10 offers this removal only as `iceoryx2::testing::remove_global_mgmt_segment`
    /// (no other public API reaches the segment); it is called here, the one place, rather
    /// than rebuilding iceoryx2's internal segment name by hand.
    pub fn remove_global_segment_after_shutdown(&self) -> bool {
        // SAFETY: the caller has stopped every process of this deployment (see above); the
        // segment holds only a counter for naming new nodes, so a concurrent late starter
        // would at worst recreate it.
        unsafe {
            iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&self.config)
                .unwrap_or(false)
        }
    }

    /// The pids of the live nodes of this deployment named `name` (a process's role), `own`
    /// excluded.
    pub fn alive_nodes_named(&self, name: &str, own: &IpcNode) -> Vec<i32> {
        self.alive_nodes(own)
            .into_iter()
            .filter(|(n, _)| n == name)
            .map(|(_, pid)| pid as i32)
            .collect()
    }

    /// The live nodes of this deployment other than `own`: name and pid.
    pub fn alive_nodes(&self, own: &IpcNode) -> Vec<(String, u32)> {
        use iceoryx2::node::NodeView;
        let mine = own.id().value();
        let mut out = Vec::new();
        let _ = Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Alive(view) = state {
                if view.id().value() != mine {
                    if let Some(d) = view.details() {
                        out.push((d.name().as_str().to_string(), d.process_id().value() as u32));
                    }
                }
            }
            CallbackProgression::Continue
        });
        out
    }

    /// Whether any node of this deployment other than `own` is alive.
    pub fn others_alive(&self, own: &IpcNode) -> bool {
        let mine = own.id().value();
        let mut others = false;
        let _ = Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Alive(view) = state {
                use iceoryx2::node::NodeView;
                if view.id().value() != mine {
                    others = true;
                }
            }
            CallbackProgression::Continue
        });
        others
    }

    /// Removes every service of this deployment that still exists although no process uses
    /// it: what a process killed in the middle of its cleanup can leave. Only for the last
    /// node of the deployment (`node`, with its own ports already dropped), after every
    /// process has stopped. Returns how many services were removed.
    pub fn sweep_stale_services(&self, node: &IpcNode) -> usize {
        use iceoryx2::service::messaging_pattern::MessagingPattern;
        use iceoryx2::service::Service as _;
        if self.others_alive(node) {
            return 0;
        }
        let mut removed = 0;
        for service in services() {
            let Ok(sn) = service_name(service.name) else {
                continue;
            };
            for pattern in [
                MessagingPattern::PublishSubscribe,
                MessagingPattern::Event,
                MessagingPattern::RequestResponse,
            ] {
                if ipc::Service::does_exist(&sn, &self.config, pattern).unwrap_or(false) {
                    // SAFETY: no other node of the deployment is alive (checked above) and
                    // the caller holds no port of it.
                    if unsafe { node.force_remove_service(&sn, pattern) }.unwrap_or(false) {
                        removed += 1;
                    }
                }
            }
        }
        removed
    }

    /// Removes what dead nodes of this deployment left behind (a SIGKILLed process, say).
    /// Returns how many dead nodes were cleaned.
    pub fn clean_dead_nodes(&self) -> usize {
        use iceoryx2::node::NodeView;
        let mut cleaned = 0;
        let mut half_cleaned = Vec::new();
        let _ = Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                let id = view.id().value();
                match view.try_remove_stale_resources() {
                    Ok(_) => cleaned += 1,
                    // Seen after a process was killed while a cleanup of it was under way:
                    // iceoryx2 counts the node as cleaned, yet its monitor files remain.
                    Err(iceoryx2::node::NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {
                        half_cleaned.push(id);
                    }
                    Err(_) => {}
                }
            }
            CallbackProgression::Continue
        });
        cleaned += self.remove_unmonitored_dead_nodes();
        for id in half_cleaned {
            let nodes = std::path::Path::new(&self.root_path).join("nodes");
            let _ = std::fs::remove_dir_all(nodes.join(id.to_string()));
            let stem = format!("{}{id}.node_monitor", self.prefix);
            for suffix in ["", "_context", "_owner_lock"] {
                let _ = std::fs::remove_file(nodes.join(format!("{stem}{suffix}")));
            }
            cleaned += 1;
        }
        cleaned
    }

    /// Node folders with no monitor state file whose process is gone: a process SIGKILLed while
    /// its node was being created (the details written, the monitor not yet, or only part of
    /// it). iceoryx2 lists no such node, so its dead-node cleanup never reaches it. A live
    /// process creating its node right now is left alone, as is a pid that now belongs to
    /// someone else. Assumes one pid namespace for the processes sharing a root path.
    fn remove_unmonitored_dead_nodes(&self) -> usize {
        let nodes = std::path::Path::new(&self.root_path).join("nodes");
        let Ok(entries) = std::fs::read_dir(&nodes) else {
            return 0;
        };
        let mut removed = 0;
        for entry in entries.flatten() {
            let path = entry.path();
            if !path.is_dir() {
                continue;
            }
            let id = entry.file_name().to_string_lossy().into_owned();
            if nodes
                .join(format!("{}{id}.node_monitor", self.prefix))
                .exists()
            {
                continue;
            }
            let details = path.join(format!("{}node.details", self.prefix));
            let Ok(text) = std::fs::read_to_string(&details) else {
                continue;
            };
            let pid = text
                .lines()
                .find_map(|l| l.strip_prefix("process = "))
                .and_then(|v| v.trim().parse::<i32>().ok())
                .filter(|&p| p > 0)
                .and_then(rustix::process::Pid::from_raw);
            let Some(pid) = pid else { continue };
            if rustix::process::test_kill_process(pid) == Err(rustix::io::Errno::SRCH)
                && std::fs::remove_dir_all(&path).is_ok()
            {
                // The monitor is made of three files, the state file last: a kill can land
                // after the others.
                let stem = format!("{}{id}.node_monitor", self.prefix);
                for suffix in ["_context", "_owner_lock"] {
                    let _ = std::fs::remove_file(nodes.join(format!("{stem}{suffix}")));
                }
                removed += 1;
            }
        }
        removed
    }
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| err(format!("service name {name}"), e))
}

/// Opens (or creates) a publish-subscribe service with the deployment's QoS: safe overflow on
/// (a dead or stuck subscriber never blocks a publisher), a history of one, room for the
/// processes of a deployment including a second estimator during a swap.
pub fn pubsub<T: ZeroCopySend + Debug + Copy + 'static>(
    node: &IpcNode,
    service: Service<T>,
) -> Result<PubSub<T>, IpcError> {
    let name = service.name;
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .history_size(1)
        .subscriber_max_buffer_size(RECORDER_BUFFER)
        .subscriber_max_borrowed_samples(4)
        .max_publishers(8)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| layout_err(name, e))
}

/// Whether the service holds another message type or layout than this binary's.
fn incompatible_types(
    e: &iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
) -> bool {
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
    };
    matches!(
        e,
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleTypes
        )
    )
}

/// An open failure, with the likely cause named when the service holds another message type
/// (a binary built against another layout of `flexdamp_msg`).
fn layout_err(
    name: &str,
    e: iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
) -> IpcError {
    let incompatible = incompatible_types(&e);
    let mut error = err(format!("opening service {name}"), e);
    if incompatible {
        error.hint = ": the service carries another message type or layout — this binary and \
                      the running processes were built from different versions of flexdamp_msg; \
                      rebuild them together"
            .into();
    }
    error
}

/// Opens (or creates) the event service that wakes the subscribers of `service`.
pub fn event<T>(node: &IpcNode, service: Service<T>) -> Result<Event, IpcError> {
    let name = service.name;
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(8)
        .max_listeners(8)
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| err(format!("opening event {name}"), e))
}

/// A subscriber of `service` with the loop's buffer. Not real-time.
pub fn subscriber<T: ZeroCopySend + Debug + Copy + 'static>(
    node: &IpcNode,
    service: Service<T>,
) -> Result<Subscriber<T>, IpcError> {
    subscriber_with_buffer(node, service, LOOP_BUFFER)
}

/// A subscriber of `service` holding up to `buffer` samples. Not real-time.
pub fn subscriber_with_buffer<T: ZeroCopySend + Debug + Copy + 'static>(
    node: &IpcNode,
    service: Service<T>,
    buffer: usize,
) -> Result<Subscriber<T>, IpcError> {
    let name = service.name;
    pubsub(node, service)?
        .subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|e| err(format!("subscriber of {name}"), e))
}

/// A publisher of `service`. Not real-time.
pub fn publisher<T: ZeroCopySend + Debug + Copy + 'static>(
    node: &IpcNode,
    service: Service<T>,
) -> Result<Publisher<T>, IpcError> {
    let name = service.name;
    pubsub(node, service)?
        .publisher_builder()
        .create()
        .map_err(|e| err(format!("publisher of {name}"), e))
}

/// A notifier of `service`'s event. Not real-time.
pub fn notifier<T>(
    node: &IpcNode,
    service: Service<T>,
) -> Result<iceoryx2::port::notifier::Notifier<ipc::Service>, IpcError> {
    let name = service.name;
    event(node, service)?
        .notifier_builder()
        .create()
        .map_err(|e| err(format!("notifier of {name}"), e))
}

/// A listener of `service`'s event. Not real-time.
pub fn listener<T>(
    node: &IpcNode,
    service: Service<T>,
) -> Result<iceoryx2::port::listener::Listener<ipc::Service>, IpcError> {
    let name = service.name;
    event(node, service)?
        .listener_builder()
        .create()
        .map_err(|e| err(format!("listener of {name}"), e))
}

/// A WaitSet that leaves signals to the process, waking on every listener given. The guards
/// must live as long as the waits. Not real-time.
pub fn waitset() -> Result<WaitSet<ipc::Service>, IpcError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err("creating a waitset", e))
}

/// Attaches `listener` to `ws` so that its events wake the WaitSet. Not real-time.
pub fn attach<'a>(
    ws: &'a WaitSet<ipc::Service>,
    listener: &'a iceoryx2::port::listener::Listener<ipc::Service>,
) -> Result<WaitSetGuard<'a, 'a, ipc::Service>, IpcError> {
    ws.attach_notification(listener)
        .map_err(|e| err("attaching a listener to a waitset", e))
}

/// A publisher of a deployment's service.
pub type Publisher<T> = iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>;
/// A subscriber of a deployment's service.
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;
/// The supervisor's end of the operator service.
pub type OperatorServer = iceoryx2::port::server::Server<
    ipc::Service,
    flexdamp_msg::OperatorRequest,
    (),
    flexdamp_msg::OperatorResponse,
    (),
>;
/// A command's end of the operator service.
pub type OperatorClient = iceoryx2::port::client::Client<
    ipc::Service,
    flexdamp_msg::OperatorRequest,
    (),
    flexdamp_msg::OperatorResponse,
    (),
>;

fn operator_builder(
    node: &IpcNode,
) -> Result<
    iceoryx2::service::builder::request_response::Builder<
        flexdamp_msg::OperatorRequest,
        (),
        flexdamp_msg::OperatorResponse,
        (),
        ipc::Service,
    >,
    IpcError,
> {
    Ok(node
        .service_builder(&service_name(services::OPERATOR.name)?)
        .request_response::<flexdamp_msg::OperatorRequest, flexdamp_msg::OperatorResponse>()
        .max_servers(1)
        .max_clients(8)
        .max_nodes(16)
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2))
}

/// The operator service, created by the supervisor (one server). Not real-time.
pub fn operator_server(node: &IpcNode) -> Result<OperatorServer, IpcError> {
    operator_builder(node)?
        .open_or_create()
        .map_err(|e| err("opening the operator service", e))?
        .server_builder()
        .create()
        .map_err(|e| err("creating the operator server", e))
}

/// Whether a supervisor's operator service exists in the deployment, asked without creating a
/// node (a node would leave the deployment's management segment behind). Not real-time.
pub fn operator_service_exists(d: &Domain) -> bool {
    use iceoryx2::service::Service as _;
    let Ok(name) = service_name(services::OPERATOR.name) else {
        return false;
    };
    ipc::Service::does_exist(
        &name,
        &d.config,
        iceoryx2::service::messaging_pattern::MessagingPattern::RequestResponse,
    )
    .unwrap_or(false)
}

/// The operator service as a client sees it: opened, never created, so that a command with no
/// supervisor running fails instead of waiting. Not real-time.
pub fn operator_client(node: &IpcNode) -> Result<OperatorClient, IpcError> {
    operator_builder(node)?
        .open()
        .map_err(|e| err("opening the operator service", e))?
        .client_builder()
        .create()
        .map_err(|e| err("operator client", e))
}
