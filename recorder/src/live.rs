//! The live view: the recorder's channels served over the Foxglove WebSocket protocol, with
//! the same topics, schemas and JSON as the recording, to every kind of Foxglove client on one
//! address. A user opens Foxglove, Lichtblick or PlotJuggler, connects to `ws://ADDR` and sees
//! the rig as it runs.
//!
//! Two protocols, one address. The official `foxglove` SDK serves `foxglove.sdk.v1` and
//! `foxglove.sdk.v1.1` (current Foxglove) and refuses every other subprotocol with HTTP 400;
//! no version or option of it speaks the classic `foxglove.websocket.v1`, which Lichtblick,
//! PlotJuggler, older Foxglove versions and every client of `@foxglove/ws-protocol` offer. So
//! the recorder listens on the address itself, reads each connection's upgrade request, and:
//! - a client offering `foxglove.sdk.v1.1` or `foxglove.sdk.v1` is handed, bytes untouched,
//!   to the SDK's server (listening on a loopback port of its own): the SDK answers it;
//! - a client offering only `foxglove.websocket.v1` is served the classic protocol by
//!   [`classic`], from the same channel registry (the SDK's channel ids, topics, schemas);
//! - anything else gets HTTP 400 naming the subprotocols offered and those accepted.
//!
//! It lives in the recorder, off the loop: both servers run on the recorder's own tokio
//! threads at normal priority; a message goes to them only when a client subscribes to its
//! channel, without waiting; and a client that reads slowly or vanishes loses messages from
//! its own backlog (1024 messages, either kind). It never holds the recorder up, and the
//! recorder's deep subscriber buffers mean it could not hold the loop up anyway.

pub mod classic;

use anyhow::{Context as _, Result};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::net::{TcpListener, TcpStream};

/// The SDK's subprotocols, newest first (the SDK prefers the newest a client offers).
pub const SDK_SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1.1", "foxglove.sdk.v1"];

/// How long a new connection may take to send its upgrade request.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// The largest upgrade request read (a browser's is under 2 KiB).
const MAX_REQUEST: usize = 16 * 1024;

pub use flexdamp_msg::run::LiveAddr;

/// Which server a connection goes to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Route {
    /// The SDK's server (`foxglove.sdk.v1.1`, `foxglove.sdk.v1`).
    Sdk,
    /// The classic protocol, with the request's `Sec-WebSocket-Key`.
    Classic {
        /// The client's `Sec-WebSocket-Key`, for the accept header.
        key: String,
    },
    /// Refused: the status and the reason sent back.
    Refuse {
        /// The HTTP status.
        status: u16,
        /// Why, in the response's body.
        reason: String,
    },
}

/// The upgrade request's head: where it ends, or that more must be read.
fn head_len(buf: &[u8]) -> Option<usize> {
    buf.windows(4).position(|w| w == b"\r\n\r\n").map(|p| p + 4)
}

/// Where the WebSocket upgrade request `head` (the bytes up to and including the blank
/// line) goes: the SDK when the client offers one of its subprotocols (preferred: it follows
/// Foxglove's own evolution of the protocol), the classic server when it offers
/// `foxglove.websocket.v1`, else a refusal that names what was offered and what is accepted.
pub fn route(head: &[u8]) -> Route {
    let mut headers = [httparse::EMPTY_HEADER; 64];
    let mut req = httparse::Request::new(&mut headers);
    let refuse = |status: u16, reason: String| Route::Refuse { status, reason };
    match req.parse(head) {
        Ok(httparse::Status::Complete(_)) => {}
        Ok(httparse::Status::Partial) => {
            return refuse(400, "the HTTP request ended before its headers did".into())
        }
        Err(e) => return refuse(400, format!("not an HTTP request: {e}")),
    }
    if req.method != Some("GET") {
        return refuse(
            405,
            format!(
                "method {:?}: a WebSocket upgrade is a GET",
                req.method.unwrap_or("")
            ),
        );
    }
    let values = |name: &str| -> Vec<String> {
        req.headers
            .iter()
            .filter(|h| h.name.eq_ignore_ascii_case(name))
            .flat_map(|h| {
                String::from_utf8_lossy(h.value)
                    .split(',')
                    .map(|v| v.trim().to_string())
                    .collect::<Vec<_>>()
            })
            .filter(|v| !v.is_empty())
            .collect()
    };
    let accepted = format!(
        "{} (the SDK's) or {} (the classic protocol)",
        SDK_SUBPROTOCOLS.join(", "),
        classic::SUBPROTOCOL
    );
    if !values("upgrade")
        .iter()
        .any(|v| v.eq_ignore_ascii_case("websocket"))
    {
        return refuse(
            426,
            format!(
                "this is the rig's live view, a Foxglove WebSocket server: connect a Foxglove \
                 client (Foxglove, Lichtblick, PlotJuggler) to ws://HOST:PORT, offering {accepted}"
            ),
        );
    }
    let offered = values("sec-websocket-protocol");
    if offered
        .iter()
        .any(|o| SDK_SUBPROTOCOLS.contains(&o.as_str()))
    {
        return Route::Sdk;
    }
    if !offered.iter().any(|o| o == classic::SUBPROTOCOL) {
        return refuse(
            400,
            format!(
                "Sec-WebSocket-Protocol: offered {}; accepted: {accepted}",
                if offered.is_empty() {
                    "none".to_string()
                } else {
                    offered.join(", ")
                }
            ),
        );
    }
    if values("sec-websocket-version").first().map(String::as_str) != Some("13") {
        return refuse(
            426,
            format!(
                "Sec-WebSocket-Version {:?}: expected 13",
                values("sec-websocket-version").join(", ")
            ),
        );
    }
    match values("sec-websocket-key").first() {
        Some(key) => Route::Classic { key: key.clone() },
        None => refuse(400, "no Sec-WebSocket-Key in the upgrade request".into()),
    }
}

/// What the live view has done, for `rig status` (through the recorder's
/// `flexdamp_msg::LiveViewStatus`) and the recorder's last log line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LiveStats {
    /// The port served on.
    pub port: u16,
    /// Clients of the SDK's server (`foxglove.sdk.v1`, `v1.1`) connected now.
    pub sdk_clients: usize,
    /// Clients of the classic protocol (`foxglove.websocket.v1`) connected now.
    pub classic_clients: usize,
    /// Messages handed to the SDK (a client of it subscribed to their channel).
    pub sdk_messages: u64,
    /// Messages handed to a classic client's queue.
    pub classic_messages: u64,
    /// Messages a classic client's full backlog could not take.
    pub classic_dropped: u64,
    /// Connections refused (no subprotocol of either server, not an upgrade).
    pub refused: u64,
}

/// The running servers and their channels.
pub struct LiveView {
    runtime: Option<tokio::runtime::Runtime>,
    context: Arc<foxglove::Context>,
    sdk: Option<foxglove::WebSocketServerHandle>,
    hub: Arc<classic::Hub>,
    port: u16,
    refused: Arc<AtomicU64>,
    channels: BTreeMap<String, (Arc<foxglove::RawChannel>, u64)>,
    /// Messages handed to the SDK (a client subscribed to their channel).
    pub sent: u64,
}

impl LiveView {
    /// Binds and starts serving (no channel yet). Not real-time.
    pub fn start(addr: &LiveAddr, server_name: &str) -> Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("live-view")
            .enable_all()
            .build()
            .context("starting the live view's threads")?;
        let context = foxglove::Context::new();
        let session = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis())
            .to_string();
        let hub = Arc::new(classic::Hub::new(server_name, session.clone()));
        let refused = Arc::new(AtomicU64::new(0));
        let (sdk, listener) = runtime.block_on(async {
            // The SDK's own server, on loopback: reached through the address below.
            let sdk = context
                .websocket_server()
                .name(server_name)
                .session_id(session)
                .bind("127.0.0.1", 0)
                .start()
                .await
                .context("starting the SDK's server on 127.0.0.1")?;
            let listener = TcpListener::bind(addr.to_string())
                .await
                .with_context(|| format!("serving the live view on {addr}"))?;
            anyhow::Ok((sdk, listener))
        })?;
        let port = listener.local_addr().map_or(addr.port, |a| a.port());
        let sdk_addr = SocketAddr::from(([127, 0, 0, 1], sdk.port()));
        runtime.spawn(accept(listener, sdk_addr, hub.clone(), refused.clone()));
        Ok(LiveView {
            runtime: Some(runtime),
            context,
            sdk: Some(sdk),
            hub,
            port,
            refused,
            channels: BTreeMap::new(),
            sent: 0,
        })
    }

    /// The port served on (the one the system chose for port 0).
    pub fn port(&self) -> u16 {
        self.port
    }

    /// What it has done so far.
    pub fn stats(&self) -> LiveStats {
        LiveStats {
            port: self.port,
            sdk_clients: self.sdk.as_ref().map_or(0, |s| s.client_count()),
            classic_clients: self.hub.client_count(),
            sdk_messages: self.sent,
            classic_messages: self.hub.sent.load(Ordering::Relaxed),
            classic_dropped: self.hub.dropped.load(Ordering::Relaxed),
            refused: self.refused.load(Ordering::Relaxed),
        }
    }

    /// Advertises `topic` with its jsonschema, as the recording declares it, to both kinds of
    /// client.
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
        let id = u64::from(channel.id());
        self.hub.advertise(classic::ChannelInfo {
            id,
            topic: topic.to_string(),
            encoding: "json".into(),
            schema_name: schema_name.to_string(),
            schema: schema_json.to_string(),
            schema_encoding: "jsonschema".into(),
        });
        self.channels.insert(topic.to_string(), (channel, id));
        Ok(())
    }

    /// One message, JSON-encoded, at `log_time_unix_ns` (wall clock, as Foxglove expects), to
    /// every client subscribed to its channel. Never waits for a client.
    pub fn log(&mut self, topic: &str, log_time_unix_ns: u64, json: &[u8]) {
        if let Some((c, id)) = self.channels.get(topic) {
            if c.has_sinks() {
                c.log_with_meta(
                    json,
                    foxglove::PartialMetadata {
                        log_time: Some(log_time_unix_ns),
                    },
                );
                self.sent += 1;
            }
            self.hub.publish(*id, log_time_unix_ns, json);
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(s) = self.sdk.take() {
            // The SDK's clients are told the server goes.
            drop(s.stop());
        }
        if let Some(rt) = self.runtime.take() {
            // The classic clients' tasks and the listener end with the threads.
            rt.shutdown_timeout(Duration::from_millis(200));
        }
    }
}

/// The address's accept loop: each connection is routed by its upgrade request.
async fn accept(
    listener: TcpListener,
    sdk: SocketAddr,
    hub: Arc<classic::Hub>,
    refused: Arc<AtomicU64>,
) {
    loop {
        match listener.accept().await {
            Ok((stream, peer)) => {
                let _ = stream.set_nodelay(true);
                tokio::spawn(connection(stream, peer, sdk, hub.clone(), refused.clone()));
            }
            Err(e) => {
                // Out of file descriptors, say: the next accept may succeed.
                tracing::warn!("live view: accepting a connection: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// Reads the upgrade request (the bytes up to the blank line, and whatever came with them).
async fn read_request(stream: &mut TcpStream) -> Result<(Vec<u8>, usize), String> {
    let mut buf = Vec::with_capacity(2048);
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(n) = head_len(&buf) {
            return Ok((buf, n));
        }
        if buf.len() > MAX_REQUEST {
            return Err(format!("the request's headers exceed {MAX_REQUEST} bytes"));
        }
        match stream.read(&mut chunk).await {
            Ok(0) => return Err("the client closed before its request was complete".into()),
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e) => return Err(format!("reading the request: {e}")),
        }
    }
}

async fn connection(
    mut stream: TcpStream,
    peer: SocketAddr,
    sdk: SocketAddr,
    hub: Arc<classic::Hub>,
    refused: Arc<AtomicU64>,
) {
    let (buf, n) = match tokio::time::timeout(HANDSHAKE_TIMEOUT, read_request(&mut stream)).await {
        Ok(Ok(r)) => r,
        Ok(Err(why)) => {
            tracing::info!(peer = %peer, "live view: {why}");
            return;
        }
        Err(_) => {
            tracing::info!(peer = %peer, "live view: no upgrade request within {HANDSHAKE_TIMEOUT:?}");
            return;
        }
    };
    match route(&buf[..n]) {
        Route::Sdk => {
            let Ok(mut upstream) = TcpStream::connect(sdk).await else {
                refused.fetch_add(1, Ordering::Relaxed);
                respond(&mut stream, 503, "the SDK's server is not answering").await;
                return;
            };
            let _ = upstream.set_nodelay(true);
            if upstream.write_all(&buf).await.is_ok() {
                let _ = tokio::io::copy_bidirectional(&mut stream, &mut upstream).await;
            }
        }
        Route::Classic { key } => {
            classic::serve(stream, peer, &key, buf[n..].to_vec(), hub).await;
        }
        Route::Refuse { status, reason } => {
            refused.fetch_add(1, Ordering::Relaxed);
            tracing::info!(peer = %peer, "live view: refused ({status}): {reason}");
            respond(&mut stream, status, &reason).await;
        }
    }
}

/// An HTTP error answer with its reason as the body.
async fn respond(stream: &mut TcpStream, status: u16, reason: &str) {
    let title = match status {
        405 => "Method Not Allowed",
        426 => "Upgrade Required",
        503 => "Service Unavailable",
        _ => "Bad Request",
    };
    let body = format!("{reason}\n");
    let text = format!(
        "HTTP/1.1 {status} {title}\r\nContent-Type: text/plain; charset=utf-8\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = stream.write_all(text.as_bytes()).await;
    let _ = stream.shutdown().await;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(protocols: Option<&str>, extra: &str) -> Vec<u8> {
        let mut r = String::from(
            "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n",
        );
        if let Some(p) = protocols {
            r.push_str(&format!("Sec-WebSocket-Protocol: {p}\r\n"));
        }
        r.push_str(extra);
        r.push_str("\r\n");
        r.into_bytes()
    }

    #[test]
    fn each_upgrade_goes_to_the_server_of_its_subprotocol_and_the_rest_is_refused_with_why() {
        assert_eq!(route(&request(Some("foxglove.sdk.v1"), "")), Route::Sdk);
        assert_eq!(route(&request(Some("foxglove.sdk.v1.1"), "")), Route::Sdk);
        // Current Foxglove offers both: the SDK answers it.
        assert_eq!(
            route(&request(Some("foxglove.websocket.v1, foxglove.sdk.v1"), "")),
            Route::Sdk
        );
        let classic = Route::Classic {
            key: "dGhlIHNhbXBsZSBub25jZQ==".into(),
        };
        assert_eq!(route(&request(Some("foxglove.websocket.v1"), "")), classic);
        // Offered over two headers.
        assert_eq!(
            route(&request(
                Some("x.other"),
                "Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n"
            )),
            classic
        );
        for (req, status, says) in [
            (
                request(Some("foxglove.websocket.v0"), ""),
                400,
                "offered foxglove.websocket.v0",
            ),
            (request(None, ""), 400, "offered none"),
            (
                b"GET / HTTP/1.1\r\nHost: x\r\n\r\n".to_vec(),
                426,
                "the rig's live view",
            ),
            (
                b"POST / HTTP/1.1\r\nHost: x\r\n\r\n".to_vec(),
                405,
                "method \"POST\"",
            ),
            (
                b"\x16\x03\x01garbage\r\n\r\n".to_vec(),
                400,
                "not an HTTP request",
            ),
        ] {
            match route(&req) {
                Route::Refuse { status: s, reason } => {
                    assert_eq!(s, status, "{reason}");
                    assert!(reason.contains(says), "{reason}");
                    if status == 400 && says.starts_with("offered") {
                        assert!(
                            reason.contains("foxglove.sdk.v1")
                                && reason.contains("foxglove.websocket.v1"),
                            "{reason}"
                        );
                    }
                }
                other => panic!("{:?}: {other:?}", String::from_utf8_lossy(&req)),
            }
        }
        let no_key = b"GET / HTTP/1.1\r\nUpgrade: websocket\r\nSec-WebSocket-Version: 13\r\n\
                       Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n";
        assert!(matches!(route(no_key), Route::Refuse { status: 400, .. }));
    }

    /// A text message of the server, as a client reads it.
    #[derive(Debug, serde::Deserialize)]
    struct ServerMsg {
        op: String,
        name: Option<String>,
        channels: Option<Vec<Advertised>>,
        message: Option<String>,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(rename_all = "camelCase")]
    struct Advertised {
        id: u64,
        topic: String,
        schema_name: String,
    }

    #[test]
    fn a_classic_client_gets_server_info_the_channels_and_its_subscriptions_messages() {
        use tungstenite::client::IntoClientRequest;
        let mut view = LiveView::start(
            &LiveAddr {
                host: "127.0.0.1".into(),
                port: 0,
            },
            "rig",
        )
        .unwrap();
        view.channel("/a", "rig.A", r#"{"type":"object"}"#).unwrap();
        let mut req = format!("ws://127.0.0.1:{}", view.port())
            .into_client_request()
            .unwrap();
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            classic::SUBPROTOCOL.parse().unwrap(),
        );
        let (mut ws, resp) = tungstenite::connect(req).unwrap();
        assert_eq!(
            resp.headers()["Sec-WebSocket-Protocol"],
            classic::SUBPROTOCOL
        );
        let text = |ws: &mut tungstenite::WebSocket<_>| -> ServerMsg {
            match ws.read().unwrap() {
                tungstenite::Message::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
                other => panic!("{other:?}"),
            }
        };
        let info = text(&mut ws);
        assert_eq!(
            (info.op.as_str(), info.name.as_deref()),
            ("serverInfo", Some("rig"))
        );
        let ad = text(&mut ws);
        assert_eq!(ad.op, "advertise");
        let channels = ad.channels.unwrap();
        let id = channels[0].id;
        assert_eq!(
            (channels[0].topic.as_str(), channels[0].schema_name.as_str()),
            ("/a", "rig.A")
        );
        // A channel declared later is advertised to a client already there.
        view.channel("/b", "rig.B", r#"{"type":"object"}"#).unwrap();
        let ad = text(&mut ws);
        assert_eq!(ad.channels.unwrap()[0].topic, "/b");
        // A bad subscription is answered with a status naming it; a good one streams.
        let sub = format!(
            r#"{{"op":"subscribe","subscriptions":[{{"id":7,"channelId":{id}}},{{"id":8,"channelId":999}}]}}"#
        );
        ws.send(tungstenite::Message::Text(sub.into())).unwrap();
        let st = text(&mut ws);
        assert_eq!(st.op, "status");
        assert!(st
            .message
            .unwrap()
            .contains("channel 999 is not advertised"));
        // The subscription is in place once the status is back (the same message).
        view.log("/a", 42, br#"{"x":1}"#);
        match ws.read().unwrap() {
            tungstenite::Message::Binary(b) => {
                assert_eq!(b[0], 1);
                assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
                assert_eq!(u64::from_le_bytes(b[5..13].try_into().unwrap()), 42);
                assert_eq!(&b[13..], br#"{"x":1}"#);
            }
            other => panic!("{other:?}"),
        }
        ws.send(tungstenite::Message::Text(
            r#"{"op":"getParameters"}"#.into(),
        ))
        .unwrap();
        let st = text(&mut ws);
        assert!(st
            .message
            .unwrap()
            .contains("\"getParameters\" is not supported"));
        ws.send(tungstenite::Message::Text("not json".into()))
            .unwrap();
        let st = text(&mut ws);
        assert!(st.message.unwrap().contains("JSON object"));
        let stats = view.stats();
        assert_eq!((stats.classic_clients, stats.classic_messages), (1, 1));
    }

    #[test]
    fn a_classic_client_that_never_reads_loses_messages_and_never_holds_the_writer() {
        let hub = classic::Hub::new("rig", "s".into());
        hub.advertise(classic::ChannelInfo {
            id: 1,
            topic: "/a".into(),
            encoding: "json".into(),
            schema_name: "A".into(),
            schema: "{}".into(),
            schema_encoding: "jsonschema".into(),
        });
        let (client, _queue) = hub.connect_for_test();
        hub.subscribe_for_test(client, 3, 1).unwrap();
        let start = std::time::Instant::now();
        for i in 0..(classic::BACKLOG as u64 + 500) {
            hub.publish(1, i, b"{}");
        }
        // Never waited for the reader: the backlog is full, the rest counted as dropped.
        assert!(start.elapsed() < Duration::from_secs(5));
        assert_eq!(hub.sent.load(Ordering::Relaxed), classic::BACKLOG as u64);
        assert_eq!(hub.dropped.load(Ordering::Relaxed), 500);
    }
}
