//! The classic Foxglove WebSocket protocol, `foxglove.websocket.v1` (the specification of
//! `foxglove/ws-protocol`, docs/spec.md), served by the recorder itself for the clients that
//! speak only it: Lichtblick, PlotJuggler's Foxglove client, older Foxglove versions and every
//! client built on `@foxglove/ws-protocol`.
//!
//! What it serves is what the SDK serves a `foxglove.sdk.v1` client: the same channels (the
//! same ids, topics, schema names and schemas, from one registry, [`Hub`]) and the same
//! JSON messages with the same log times. The subset of the protocol: `serverInfo` (no
//! optional capability), `advertise`, `status`, binary Message Data; from the client
//! `subscribe` and `unsubscribe`. Anything else a client sends is answered with a `status`
//! error that names it, never with a dropped connection.
//!
//! A client never holds anyone up: [`Hub::publish`] hands each message to a client's own
//! bounded queue without waiting, and a full queue (a client that reads slowly, or not at
//! all) loses that message, counted; the client's task writes to its socket at the pace the
//! client reads.

use futures_util::{SinkExt as _, StreamExt as _};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use tokio::io::AsyncWriteExt as _;
use tokio::net::TcpStream;
use tokio::sync::{mpsc, watch};
use tokio_tungstenite::tungstenite::protocol::{Role, WebSocketConfig};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::WebSocketStream;

/// The subprotocol this module speaks.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Messages queued for one client before the newest are dropped: the SDK's own default
/// backlog (`message_backlog_size`), so both kinds of client lose the same under the same load.
pub const BACKLOG: usize = 1024;

/// The largest message a client may send (a subscribe to every channel is a few KiB).
const MAX_CLIENT_MESSAGE: usize = 1 << 20;

/// One advertised channel, as the Advertise message carries it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct ChannelInfo {
    /// The SDK's channel id: a client of either kind sees the same id.
    pub id: u64,
    /// The channel's topic.
    pub topic: String,
    /// Its messages' encoding ("json").
    pub encoding: String,
    /// Its schema's name.
    pub schema_name: String,
    /// Its schema's text.
    pub schema: String,
    /// The schema's encoding ("jsonschema").
    pub schema_encoding: String,
}

/// One message for one subscription of one client.
#[derive(Debug)]
pub(super) struct Frame {
    subscription: u32,
    log_time_ns: u64,
    payload: Arc<[u8]>,
}

impl Frame {
    /// The binary Message Data: opcode 0x01, subscription id (u32), log time (u64, ns), the
    /// payload; little-endian.
    fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(13 + self.payload.len());
        b.push(0x01);
        b.extend_from_slice(&self.subscription.to_le_bytes());
        b.extend_from_slice(&self.log_time_ns.to_le_bytes());
        b.extend_from_slice(&self.payload);
        b
    }
}

struct Client {
    queue: mpsc::Sender<Frame>,
    /// subscription id → channel id.
    subscriptions: BTreeMap<u32, u64>,
    peer: SocketAddr,
    dropped: u64,
}

#[derive(Default)]
struct Clients {
    next: u64,
    by_id: BTreeMap<u64, Client>,
}

/// The channel registry both servers share, and the classic clients with their
/// subscriptions and queues.
pub struct Hub {
    clients: Mutex<Clients>,
    /// Subscriptions over every client: 0 lets [`Hub::publish`] return without a lock.
    subscriptions: AtomicUsize,
    registry: watch::Sender<Arc<Vec<ChannelInfo>>>,
    server_name: String,
    session_id: String,
    /// Messages handed to a classic client's queue.
    pub sent: AtomicU64,
    /// Messages a classic client's full queue could not take.
    pub dropped: AtomicU64,
    /// Connections served the classic protocol, since the start.
    pub connections: AtomicU64,
}

impl Hub {
    /// A hub with no client yet, announcing itself as `server_name` with this session id.
    pub fn new(server_name: &str, session_id: String) -> Self {
        Hub {
            clients: Mutex::new(Clients::default()),
            subscriptions: AtomicUsize::new(0),
            registry: watch::Sender::new(Arc::new(Vec::new())),
            server_name: server_name.to_string(),
            session_id,
            sent: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            connections: AtomicU64::new(0),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Clients> {
        // A client task that panicked left the table as it was: still usable.
        self.clients.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Adds a channel to the registry; clients connected now are told by their tasks.
    pub fn advertise(&self, channel: ChannelInfo) {
        self.registry.send_modify(|r| {
            let mut v: Vec<ChannelInfo> = r.as_ref().clone();
            v.push(channel);
            *r = Arc::new(v);
        });
    }

    /// Classic clients connected now.
    pub fn client_count(&self) -> usize {
        self.lock().by_id.len()
    }

    /// Hands `payload` to every classic subscription of `channel`, without waiting.
    pub fn publish(&self, channel: u64, log_time_ns: u64, payload: &[u8]) {
        if self.subscriptions.load(Ordering::Relaxed) == 0 {
            return;
        }
        let mut clients = self.lock();
        let mut shared: Option<Arc<[u8]>> = None;
        for c in clients.by_id.values_mut() {
            for (&subscription, _) in c.subscriptions.iter().filter(|(_, &ch)| ch == channel) {
                let payload = shared.get_or_insert_with(|| Arc::from(payload)).clone();
                let frame = Frame {
                    subscription,
                    log_time_ns,
                    payload,
                };
                match c.queue.try_send(frame) {
                    Ok(()) => {
                        self.sent.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(mpsc::error::TrySendError::Full(_)) => {
                        if c.dropped == 0 {
                            tracing::info!(
                                peer = %c.peer,
                                "live view: a foxglove.websocket.v1 client reads slower than \
                                 the rig publishes; it loses messages from its backlog"
                            );
                        }
                        c.dropped += 1;
                        self.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    // Its task is ending and removes it.
                    Err(mpsc::error::TrySendError::Closed(_)) => {}
                }
            }
        }
    }

    fn connect(&self, peer: SocketAddr) -> (u64, mpsc::Receiver<Frame>) {
        let (tx, rx) = mpsc::channel(BACKLOG);
        let mut clients = self.lock();
        let id = clients.next;
        clients.next += 1;
        clients.by_id.insert(
            id,
            Client {
                queue: tx,
                subscriptions: BTreeMap::new(),
                peer,
                dropped: 0,
            },
        );
        self.connections.fetch_add(1, Ordering::Relaxed);
        (id, rx)
    }

    fn disconnect(&self, id: u64) {
        if let Some(c) = self.lock().by_id.remove(&id) {
            self.subscriptions
                .fetch_sub(c.subscriptions.len(), Ordering::Relaxed);
            tracing::info!(peer = %c.peer, dropped = c.dropped, "live view: a foxglove.websocket.v1 client left");
        }
    }

    /// Subscribes, or says why not (the status the client is sent).
    fn subscribe(&self, client: u64, subscription: u32, channel: u64) -> Result<(), String> {
        if !self.registry.borrow().iter().any(|c| c.id == channel) {
            return Err(format!(
                "subscribe: channel {channel} is not advertised (subscription {subscription})"
            ));
        }
        let mut clients = self.lock();
        let Some(c) = clients.by_id.get_mut(&client) else {
            return Err("subscribe: the connection is closing".into());
        };
        if let Some(other) = c.subscriptions.get(&subscription) {
            return Err(format!(
                "subscribe: subscription id {subscription} is in use (channel {other}); \
                 unsubscribe it first"
            ));
        }
        if let Some((s, _)) = c.subscriptions.iter().find(|(_, &ch)| ch == channel) {
            return Err(format!(
                "subscribe: channel {channel} is already subscribed (subscription {s}); one \
                 subscription per channel"
            ));
        }
        c.subscriptions.insert(subscription, channel);
        self.subscriptions.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    fn unsubscribe(&self, client: u64, subscription: u32) -> Result<(), String> {
        let mut clients = self.lock();
        let removed = clients
            .by_id
            .get_mut(&client)
            .and_then(|c| c.subscriptions.remove(&subscription));
        match removed {
            Some(_) => {
                self.subscriptions.fetch_sub(1, Ordering::Relaxed);
                Ok(())
            }
            None => Err(format!(
                "unsubscribe: no subscription {subscription} on this connection"
            )),
        }
    }
}

#[cfg(test)]
impl Hub {
    pub(super) fn connect_for_test(&self) -> (u64, mpsc::Receiver<Frame>) {
        self.connect(SocketAddr::from(([127, 0, 0, 1], 0)))
    }

    pub(super) fn subscribe_for_test(
        &self,
        client: u64,
        sub: u32,
        channel: u64,
    ) -> Result<(), String> {
        self.subscribe(client, sub, channel)
    }
}

/// The server's messages (text frames), each an object with its `op`.
#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct ServerInfo<'a> {
    op: &'static str,
    name: &'a str,
    capabilities: [&'static str; 0],
    supported_encodings: [&'static str; 0],
    metadata: BTreeMap<String, String>,
    session_id: &'a str,
}

#[derive(Serialize)]
struct Advertise<'a> {
    op: &'static str,
    channels: Vec<&'a ChannelInfo>,
}

/// `status`: level 0 info, 1 warning, 2 error (the only one sent here).
#[derive(Serialize)]
struct Status {
    op: &'static str,
    level: u8,
    message: String,
}

const STATUS_ERROR: u8 = 2;

/// Every client message's envelope: which operation.
#[derive(Deserialize)]
struct Envelope {
    op: String,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct SubscriptionRequest {
    id: u32,
    channel_id: u64,
}

#[derive(Deserialize)]
struct Subscribe {
    subscriptions: Vec<SubscriptionRequest>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct Unsubscribe {
    subscription_ids: Vec<u32>,
}

fn text<T: Serialize>(msg: &T) -> Option<Message> {
    serde_json::to_string(msg)
        .ok()
        .map(|s| Message::Text(s.into()))
}

fn status(level: u8, message: String) -> Option<Message> {
    text(&Status {
        op: "status",
        level,
        message,
    })
}

/// What one text message from the client asks, performed: the replies to send.
fn on_client_text(hub: &Hub, client: u64, raw: &str) -> Vec<Message> {
    let envelope: Envelope = match serde_json::from_str(raw) {
        Ok(e) => e,
        Err(e) => {
            return status(
                STATUS_ERROR,
                format!("a client message must be a JSON object with an \"op\": {e}"),
            )
            .into_iter()
            .collect()
        }
    };
    let mut errors = Vec::new();
    match envelope.op.as_str() {
        "subscribe" => match serde_json::from_str::<Subscribe>(raw) {
            Ok(s) => {
                for r in s.subscriptions {
                    if let Err(e) = hub.subscribe(client, r.id, r.channel_id) {
                        errors.push(e);
                    }
                }
            }
            Err(e) => errors.push(format!(
                "subscribe: expected {{\"subscriptions\": [{{\"id\": u32, \"channelId\": u64}}]}}: {e}"
            )),
        },
        "unsubscribe" => match serde_json::from_str::<Unsubscribe>(raw) {
            Ok(u) => {
                for id in u.subscription_ids {
                    if let Err(e) = hub.unsubscribe(client, id) {
                        errors.push(e);
                    }
                }
            }
            Err(e) => errors.push(format!(
                "unsubscribe: expected {{\"subscriptionIds\": [u32]}}: {e}"
            )),
        },
        other => errors.push(format!(
            "{other:?} is not supported: this server advertises no capability (it serves \
             subscribe and unsubscribe)"
        )),
    }
    errors
        .into_iter()
        .filter_map(|e| status(STATUS_ERROR, e))
        .collect()
}

/// Serves one client that chose `foxglove.websocket.v1`: the handshake's answer (the request
/// was read and checked by the caller: `key` is its `Sec-WebSocket-Key`, `rest` what the client
/// sent after it), then the protocol until the client leaves or the server stops.
pub async fn serve(
    mut stream: TcpStream,
    peer: SocketAddr,
    key: &str,
    rest: Vec<u8>,
    hub: Arc<Hub>,
) {
    let accept = tokio_tungstenite::tungstenite::handshake::derive_accept_key(key.as_bytes());
    let response = format!(
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Accept: {accept}\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
    );
    if stream.write_all(response.as_bytes()).await.is_err() {
        return;
    }
    let config = WebSocketConfig::default()
        .max_message_size(Some(MAX_CLIENT_MESSAGE))
        .max_frame_size(Some(MAX_CLIENT_MESSAGE));
    let ws = WebSocketStream::from_partially_read(stream, rest, Role::Server, Some(config)).await;
    let (id, queue) = hub.connect(peer);
    tracing::info!(peer = %peer, "live view: a foxglove.websocket.v1 client connected");
    run(ws, id, queue, &hub).await;
    hub.disconnect(id);
}

async fn run(ws: WebSocketStream<TcpStream>, id: u64, mut queue: mpsc::Receiver<Frame>, hub: &Hub) {
    let (mut sink, mut source) = ws.split();
    let mut registry = hub.registry.subscribe();
    let info = ServerInfo {
        op: "serverInfo",
        name: &hub.server_name,
        capabilities: [],
        supported_encodings: [],
        metadata: BTreeMap::new(),
        session_id: &hub.session_id,
    };
    let Some(info) = text(&info) else { return };
    if sink.send(info).await.is_err() {
        return;
    }
    let mut advertised: BTreeSet<u64> = BTreeSet::new();
    // The registry as it is now, then each time a channel is added.
    let mut changed = true;
    loop {
        if changed {
            let channels = registry.borrow_and_update().clone();
            let new: Vec<&ChannelInfo> = channels
                .iter()
                .filter(|c| !advertised.contains(&c.id))
                .collect();
            if !new.is_empty() {
                advertised.extend(new.iter().map(|c| c.id));
                let Some(m) = text(&Advertise {
                    op: "advertise",
                    channels: new,
                }) else {
                    return;
                };
                if sink.send(m).await.is_err() {
                    return;
                }
            }
            changed = false;
        }
        tokio::select! {
            frame = queue.recv() => {
                let Some(frame) = frame else { return };
                if sink.send(Message::Binary(frame.encode().into())).await.is_err() {
                    return;
                }
            }
            incoming = source.next() => {
                let replies = match incoming {
                    Some(Ok(Message::Text(t))) => on_client_text(hub, id, t.as_str()),
                    Some(Ok(Message::Binary(_))) => status(
                        STATUS_ERROR,
                        "binary client messages (client publishing, service calls) are not \
                         supported: this server advertises no capability"
                            .into(),
                    )
                    .into_iter()
                    .collect(),
                    Some(Ok(Message::Close(_))) | None => return,
                    Some(Ok(_)) => Vec::new(),
                    Some(Err(e)) => {
                        tracing::info!("live view: a foxglove.websocket.v1 client's connection ended: {e}");
                        return;
                    }
                };
                for r in replies {
                    if sink.send(r).await.is_err() {
                        return;
                    }
                }
            }
            r = registry.changed() => {
                if r.is_err() {
                    return;
                }
                changed = true;
            }
        }
    }
}
