//! The operator's client: one typed request to the running supervisor over iceoryx2
//! request-response, and its answer. Used by the `rig` commands and by the desk tools that
//! drive a deployment of their own (the fault campaign, the swap benchmark). Must not decide
//! anything: the supervisor decides, this only asks.

use anyhow::{anyhow, bail, Result};
use flexdamp_msg::operator::{ControllerRef, Reply, Request, StatusReport, SwapRecord};
use flexdamp_msg::OperatorRequest;
use std::path::Path;
use std::time::Duration;

/// A connection to the running supervisor's operator service.
pub struct OperatorClient {
    prefix: String,
    client: flexdamp_runtime::ipc::OperatorClient,
    _node: flexdamp_runtime::ipc::IpcNode,
}

/// The rig configuration of the deployment `config` names (the embedded one for None).
pub fn deployment_config(config: Option<&Path>) -> Result<flexdamp_model::config::RigConfig> {
    let dep = crate::deploy::Deployment::load(config)?;
    let base = config
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| ".".into());
    dep.rig_config(&base)
}

/// Whether a live supervisor serves the deployment `config` names: its node is alive (a dead
/// one's operator service is only a leftover).
pub fn supervisor_alive(config: Option<&Path>) -> Result<bool> {
    let cfg = deployment_config(config)?;
    let d = flexdamp_runtime::ipc::Domain::new(&cfg.deployment)?;
    // No operator service, no supervisor: and no node of ours made (its management files
    // would outlive it in a deployment with nothing else).
    if !flexdamp_runtime::ipc::operator_service_exists(&d) {
        return Ok(false);
    }
    d.clean_dead_nodes();
    let me = d.node(&format!("rig-cli-{}", std::process::id()))?;
    Ok(d.alive_nodes(&me).iter().any(|(n, _)| n == "supervisor"))
}

impl OperatorClient {
    /// Connects to the supervisor of the deployment `config` names. Errors in one line: no
    /// supervisor.
    pub fn connect(config: Option<&Path>) -> Result<Self> {
        let cfg = deployment_config(config)?;
        let d = flexdamp_runtime::ipc::Domain::new(&cfg.deployment)?;
        let prefix = cfg.deployment.prefix.clone();
        let none = || {
            anyhow!(
                "no supervisor is running for deployment {prefix:?} (start one with `rig up --keep-running`)"
            )
        };
        if !flexdamp_runtime::ipc::operator_service_exists(&d) {
            return Err(none());
        }
        let node = d.node(&format!("rig-cli-{}", std::process::id()))?;
        let client = flexdamp_runtime::ipc::operator_client(&node).map_err(|_| none())?;
        Ok(OperatorClient {
            prefix,
            client,
            _node: node,
        })
    }

    /// One request, its answer (a refusal included).
    pub fn call(&self, req: &Request) -> Result<Reply> {
        let wire = OperatorRequest::new(req).map_err(|e| anyhow!("the request: {e}"))?;
        let pending = self
            .client
            .send_copy(wire)
            .map_err(|e| anyhow!("the request could not be sent: {e:?}"))?;
        let deadline = std::time::Instant::now() + Duration::from_secs(3);
        while std::time::Instant::now() < deadline {
            if let Ok(Some(r)) = pending.receive() {
                return r
                    .reply()
                    .map_err(|e| anyhow!("the supervisor's answer cannot be read: {e}"));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        bail!(
            "the supervisor of deployment {:?} did not answer within 3 s",
            self.prefix
        )
    }

    /// One request that must be done; a refusal is an error with its reason.
    pub fn done(&self, req: &Request) -> Result<Reply> {
        match self.call(req)? {
            Reply::Refused(refusal) => bail!("{refusal}"),
            r => Ok(r),
        }
    }

    /// The supervisor's status report.
    pub fn status(&self) -> Result<StatusReport> {
        match self.done(&Request::Status)? {
            Reply::Status(s) => Ok(*s),
            other => bail!("expected a status report, got {other:?}"),
        }
    }
}

/// What a reply says, for the terminal.
pub fn message(r: &Reply) -> String {
    match r {
        Reply::Done { message } | Reply::SwapStarted { message, .. } => message.clone(),
        Reply::Refused(refusal) => refusal.to_string(),
        Reply::Status(s) => serde_json::to_string_pretty(s).unwrap_or_default(),
    }
}

/// Sends a swap request and waits for its record in the supervisor's swap history; an
/// abandoned swap is an error with its reason.
pub fn swap_and_wait(
    config: Option<&Path>,
    controller: &ControllerRef,
    on_start: impl FnOnce(&str),
) -> Result<SwapRecord> {
    let client = OperatorClient::connect(config)?;
    let started = client.done(&Request::Swap {
        controller: controller.clone(),
    })?;
    let Reply::SwapStarted { id, message, .. } = started else {
        bail!("unexpected answer to a swap: {started:?}");
    };
    on_start(&message);
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while std::time::Instant::now() < deadline {
        if let Some(rec) = client.status()?.swap_record(id).cloned() {
            if rec.switched {
                return Ok(rec);
            }
            bail!("swap {id}: {}", rec.outcome);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    bail!("swap {id}: no outcome within 60 s")
}
