//! The live view: the recorder's channels served over the Foxglove WebSocket protocol by the
//! official `foxglove` SDK, with the same topics, schemas and JSON as the recording. A user
//! opens Foxglove, connects to `ws://ADDR` and sees the rig as it runs.
//!
//! It lives in the recorder, off the loop: the SDK's server runs on its own tokio threads at
//! normal priority, a message goes to it only when a client subscribes to its channel, and a
//! client that reads slowly or vanishes loses messages from its own backlog (the SDK's
//! `message_backlog_size`); it never holds the recorder up, and the recorder's deep
//! subscriber buffers mean it could not hold the loop up anyway.

use anyhow::{Context as _, Result};
use std::collections::BTreeMap;
use std::sync::Arc;

/// A `HOST:PORT` to serve on, checked at the configuration boundary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveAddr {
    /// The host or address to bind (`127.0.0.1`).
    pub host: String,
    /// The TCP port (0: any free one).
    pub port: u16,
}

impl LiveAddr {
    /// What an address must look like.
    pub const EXPECTED: &'static str = "HOST:PORT, e.g. 127.0.0.1:8765 (port 0: any free port)";
}

impl LiveAddr {
    /// The address, or what is wrong with it (without [`LiveAddr::EXPECTED`]).
    pub fn parse_reason(s: &str) -> Result<Self, String> {
        let Some((host, port)) = s.rsplit_once(':') else {
            return Err("no port".into());
        };
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() {
            return Err("no host".into());
        }
        let port = port
            .parse::<u16>()
            .map_err(|_| format!("the port {port:?} is not 0–65535"))?;
        Ok(LiveAddr {
            host: host.to_string(),
            port,
        })
    }
}

impl std::str::FromStr for LiveAddr {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::parse_reason(s).map_err(|why| format!("{why}; expected {}", Self::EXPECTED))
    }
}

impl std::fmt::Display for LiveAddr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}

/// The running server and its channels.
pub struct LiveView {
    context: Arc<foxglove::Context>,
    server: Option<foxglove::WebSocketServerHandle>,
    channels: BTreeMap<String, Arc<foxglove::RawChannel>>,
    /// Messages handed to the server (a client subscribed to their channel).
    pub sent: u64,
}

impl LiveView {
    /// Binds and starts serving (no channel yet). Not real-time.
    pub fn start(addr: &LiveAddr, server_name: &str) -> Result<Self> {
        let context = foxglove::Context::new();
        let server = context
            .websocket_server()
            .name(server_name)
            .bind(addr.host.clone(), addr.port)
            .start_blocking()
            .with_context(|| format!("serving the live view on {addr}"))?;
        Ok(LiveView {
            context,
            server: Some(server),
            channels: BTreeMap::new(),
            sent: 0,
        })
    }

    /// The port served on (the one the system chose for port 0).
    pub fn port(&self) -> u16 {
        self.server.as_ref().map_or(0, |s| s.port())
    }

    /// Advertises `topic` with its jsonschema, as the recording declares it.
    pub fn channel(&mut self, topic: &str, schema_name: &str, schema_json: &str) -> Result<()> {
        let channel = self
            .context
            .channel_builder(topic)
            .message_encoding("json")
            .schema(foxglove::Schema::new(
                schema_name,
                "jsonschema",
                schema_json.as_bytes().to_vec(),
            ))
            .build_raw()
            .with_context(|| format!("advertising {topic} on the live view"))?;
        self.channels.insert(topic.to_string(), channel);
        Ok(())
    }

    /// One message, JSON-encoded, at `log_time_unix_ns` (wall clock, as Foxglove expects).
    pub fn log(&mut self, topic: &str, log_time_unix_ns: u64, json: &[u8]) {
        if let Some(c) = self.channels.get(topic) {
            if c.has_sinks() {
                c.log_with_meta(
                    json,
                    foxglove::PartialMetadata {
                        log_time: Some(log_time_unix_ns),
                    },
                );
                self.sent += 1;
            }
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(s) = self.server.take() {
            // The clients are told the server goes; the SDK's threads wind down with the
            // process.
            drop(s.stop());
        }
    }
}
