//! The live view (issues 16 and 29): `rig up --keep-running --foxglove 127.0.0.1:PORT` serves
//! the rig's channels over the Foxglove WebSocket protocol, both its kinds on one address. A
//! real WebSocket client (tungstenite) negotiates `foxglove.sdk.v1`, finds the sensor channel
//! advertised with the recording's schema, subscribes, and receives every sample the loop
//! makes; a client that never reads and one that vanishes change nothing for the loop or the
//! recording. Beside it the official JavaScript client of the classic protocol,
//! `@foxglove/ws-protocol`'s `FoxgloveClient` under node (installed from npm into the target
//! directory on first use), offers only `foxglove.websocket.v1`, is accepted, and gets the
//! same channels, the samples at the loop rate, JSON that validates against the advertised
//! schema, and the log record of a fault injection; `rig status` counts both kinds. A process's
//! own warning (rig-sim's, at a fault injection) reaches both the live `/rig/log` channel and
//! the recording's `foxglove.Log`.

use flexdamp_msg::SensorSample;
use recorder::{topics, FoxgloveLog, RecorderSummary};
use std::collections::BTreeMap;
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tests::TestDeployment;
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

type Client = WebSocket<MaybeTlsStream<TcpStream>>;

/// `@foxglove/ws-protocol` and `ws` from npm, installed once into the target directory;
/// the `NODE_PATH` that finds them. Fails, saying what to install, when node or npm is
/// missing or the registry cannot be reached: the test never passes without the client.
fn ws_protocol_node_path() -> std::path::PathBuf {
    let dir = tests::release_dir()
        .parent()
        .map(std::path::Path::to_path_buf)
        .unwrap_or_else(std::env::temp_dir)
        .join("ws-protocol-node-0.8.0");
    let modules = dir.join("node_modules");
    let installed = |m: &std::path::Path| {
        m.join("@foxglove/ws-protocol/package.json").exists() && m.join("ws/package.json").exists()
    };
    if !installed(&modules) {
        std::fs::create_dir_all(&dir).unwrap();
        let out = std::process::Command::new("npm")
            .args(["install", "--no-audit", "--no-fund", "--silent", "--prefix"])
            .arg(&dir)
            .args([WS_PROTOCOL_NPM, WS_NPM])
            .output()
            .unwrap_or_else(|e| {
                panic!("npm must be installed (node 18 or newer) to test the live view with {WS_PROTOCOL_NPM}: {e}")
            });
        assert!(
            out.status.success() && installed(&modules),
            "npm install {WS_PROTOCOL_NPM} {WS_NPM} into {} failed (is the npm registry \
             reachable?): {}{}",
            dir.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    modules
}

/// The official client (the version the issue was found with) and the WebSocket it runs on.
const WS_PROTOCOL_NPM: &str = "@foxglove/ws-protocol@0.8.0";
const WS_NPM: &str = "ws@8.23.4";

/// A channel as a client is told of it: the same fields in both protocols.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "camelCase")]
struct Advertised {
    id: u64,
    topic: String,
    encoding: String,
    schema_name: String,
    schema: String,
    schema_encoding: String,
}

/// `serverInfo` as `FoxgloveClient` parsed it.
#[derive(Debug, serde::Deserialize)]
#[serde(rename_all = "camelCase")]
struct ServerInfo {
    name: String,
    capabilities: Vec<String>,
}

/// What tests/js/ws_protocol_client.cjs reports, one per line.
#[derive(Debug, serde::Deserialize)]
#[serde(tag = "event", rename_all = "camelCase")]
enum JsEvent {
    Upgrade {
        status: u16,
    },
    Refused {
        status: u16,
    },
    Open {
        protocol: String,
    },
    Error {
        message: String,
    },
    Close {
        code: u16,
    },
    ServerInfo {
        info: ServerInfo,
    },
    Status {
        level: u8,
        message: String,
    },
    Advertise {
        channels: Vec<Advertised>,
    },
    Subscribed {
        topics: Vec<String>,
    },
    Message {
        topic: Option<String>,
        log_time_ns: String,
        payload: String,
    },
}

/// The official JavaScript client running against the live view, its reports coming in on
/// a channel.
struct JsClient {
    child: std::process::Child,
    events: std::sync::mpsc::Receiver<Result<JsEvent, String>>,
}

impl JsClient {
    fn start(port: u16, topics: &[&str]) -> Self {
        let node_path = ws_protocol_node_path();
        let script =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("js/ws_protocol_client.cjs");
        let mut child = std::process::Command::new("node")
            .arg(script)
            .arg(format!("ws://127.0.0.1:{port}"))
            .args(topics)
            .env("NODE_PATH", node_path)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("node must be installed (18 or newer): {e}"));
        let stdout = child.stdout.take().unwrap();
        let (tx, events) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                let ev = serde_json::from_str::<JsEvent>(&line).map_err(|e| format!("{e}: {line}"));
                if tx.send(ev).is_err() {
                    break;
                }
            }
        });
        JsClient { child, events }
    }

    /// The next report, within `timeout`.
    fn next(&self, timeout: Duration) -> Option<JsEvent> {
        match self.events.recv_timeout(timeout) {
            Ok(Ok(ev)) => Some(ev),
            Ok(Err(e)) => panic!("the JavaScript client's report does not parse: {e}"),
            Err(_) => None,
        }
    }

    /// Closes its stdin (it closes the connection and exits) and waits for it.
    fn stop(mut self) {
        drop(self.child.stdin.take());
        let _ = self.child.wait();
    }
}

/// The advertised jsonschema of a recorded message, as the recorder writes every one: an
/// object of typed fields, every one required, no other allowed, enum codes listed.
#[derive(Debug, serde::Deserialize)]
#[serde(rename_all = "camelCase")]
struct FlatSchema {
    title: String,
    properties: BTreeMap<String, FieldSchema>,
    required: Vec<String>,
    additional_properties: bool,
}

#[derive(Debug, serde::Deserialize)]
struct FieldSchema {
    #[serde(rename = "type")]
    ty: Option<String>,
    #[serde(rename = "enum")]
    codes: Option<Vec<u64>>,
}

impl FlatSchema {
    /// Whether `json` validates: the field, its value and what was expected when it does not.
    fn validate(&self, json: &str) -> Result<(), String> {
        let v: serde_json::Map<String, serde_json::Value> = serde_json::from_str(json)
            .map_err(|e| format!("{}: not a JSON object: {e}", self.title))?;
        for r in &self.required {
            if !v.contains_key(r) {
                return Err(format!("{}: required field {r} missing", self.title));
            }
        }
        for (k, value) in &v {
            let Some(f) = self.properties.get(k) else {
                if self.additional_properties {
                    continue;
                }
                return Err(format!("{}: field {k} is not in the schema", self.title));
            };
            let ok = match f.ty.as_deref() {
                Some("integer") => value.is_u64() || value.is_i64(),
                Some("number") => value.is_number(),
                Some("string") => value.is_string(),
                Some("boolean") => value.is_boolean(),
                Some("object") => value.is_object(),
                _ => true,
            };
            if !ok {
                return Err(format!(
                    "{}: {k} = {value}: expected {:?}",
                    self.title, f.ty
                ));
            }
            if let (Some(codes), Some(n)) = (&f.codes, value.as_u64()) {
                if !codes.contains(&n) {
                    return Err(format!(
                        "{}: {k} = {n}: expected one of {codes:?}",
                        self.title
                    ));
                }
            }
        }
        Ok(())
    }
}

/// A port no one listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Connects offering the SDK's subprotocol; returns the client and the one the server chose.
fn connect(port: u16) -> (Client, String) {
    connect_offering(port, "foxglove.sdk.v1")
}

/// Connects offering `protocol`.
fn connect_offering(port: u16, protocol: &str) -> (Client, String) {
    let mut req = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", protocol.parse().unwrap());
    let start = Instant::now();
    loop {
        match tungstenite::connect(req.clone()) {
            Ok((ws, resp)) => {
                let proto = resp
                    .headers()
                    .get("Sec-WebSocket-Protocol")
                    .and_then(|v| v.to_str().ok())
                    .unwrap_or("")
                    .to_string();
                if let MaybeTlsStream::Plain(s) = ws.get_ref() {
                    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
                }
                return (ws, proto);
            }
            Err(e) if start.elapsed() < Duration::from_secs(10) => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => panic!("connecting to the live view on port {port}: {e}"),
        }
    }
}

/// Reads until every channel is advertised (the server sends them on connect): topic →
/// the advertisement.
fn advertised(ws: &mut Client) -> BTreeMap<String, serde_json::Value> {
    let mut channels = BTreeMap::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(10) {
        if let Ok(Message::Text(t)) = ws.read() {
            let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    channels.insert(c["topic"].as_str().unwrap().to_string(), c.clone());
                }
                if channels.contains_key(topics::SENSOR) && channels.contains_key(topics::LOG) {
                    break;
                }
            }
        }
    }
    channels
}

fn subscribe(ws: &mut Client, subs: &[(u32, u64)]) {
    let subscriptions: Vec<serde_json::Value> = subs
        .iter()
        .map(|(id, channel)| serde_json::json!({ "id": id, "channelId": channel }))
        .collect();
    let msg = serde_json::json!({ "op": "subscribe", "subscriptions": subscriptions });
    ws.send(Message::Text(msg.to_string().into())).unwrap();
}

/// A binary MessageData frame: (subscription, log time, JSON payload).
fn message_data(m: &Message) -> Option<(u32, u64, &[u8])> {
    let Message::Binary(b) = m else { return None };
    if b.len() < 13 || b[0] != 1 {
        return None;
    }
    let sub = u32::from_le_bytes(b[1..5].try_into().ok()?);
    let t = u64::from_le_bytes(b[5..13].try_into().ok()?);
    Some((sub, t, &b[13..]))
}

const SENSOR_SUB: u32 = 1;
const LOG_SUB: u32 = 2;

/// Reads `n` samples from the sensor subscription (and whatever logs come with them):
/// (sample, log time) in order of arrival, and the logs.
fn read_samples(ws: &mut Client, n: usize) -> (Vec<(SensorSample, u64)>, Vec<FoxgloveLog>) {
    let (mut samples, mut logs) = (Vec::new(), Vec::new());
    let start = Instant::now();
    while samples.len() < n && start.elapsed() < Duration::from_secs(30) {
        let Ok(m) = ws.read() else { continue };
        if let Some((sub, t, payload)) = message_data(&m) {
            match sub {
                SENSOR_SUB => samples.push((serde_json::from_slice(payload).unwrap(), t)),
                LOG_SUB => logs.push(serde_json::from_slice(payload).unwrap()),
                _ => {}
            }
        }
    }
    (samples, logs)
}

/// The samples' numbers are consecutive but for the periods the loop itself missed, which
/// the sensor's own heartbeat counts; here, few enough to see that nothing is dropped on the
/// way: at least 95 % of the numbers in the span arrive, and none twice or out of order.
fn assert_streamed(samples: &[(SensorSample, u64)], what: &str) {
    let seqs: Vec<u64> = samples.iter().map(|(s, _)| s.seq).collect();
    assert!(
        seqs.windows(2).all(|w| w[1] > w[0]),
        "{what}: sample numbers out of order or repeated"
    );
    let span = seqs.last().unwrap() - seqs.first().unwrap() + 1;
    assert!(
        seqs.len() as f64 >= 0.95 * span as f64,
        "{what}: {} of {span} samples arrived",
        seqs.len()
    );
}

#[test]
fn the_live_view_streams_every_sample_to_a_websocket_client_and_a_dead_client_costs_nothing() {
    let _serial = tests::serial();
    // Before the rig runs: a first install must not starve the clients below.
    ws_protocol_node_path();
    let mut dep = TestDeployment::new("live", |_| {});
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    let deployment = dep.deployment_file("fault_injection = true\n");
    dep.spawn_rig(&[
        "up",
        "--config",
        deployment.to_str().unwrap(),
        "--keep-running",
        "--foxglove",
        &addr,
    ]);
    let s = dep.wait_status(&deployment, Duration::from_secs(30), |s| {
        s.mode == flexdamp_msg::RigMode::Damping
    });
    let s = s.unwrap_or_else(|| panic!("never reached damping\n{}", dep.logs()));
    assert_eq!(
        s.live_view.as_deref(),
        Some(format!("ws://{addr}").as_str())
    );

    let (mut ws, proto) = connect(port);
    assert_eq!(proto, "foxglove.sdk.v1");
    // A client offering neither protocol is refused, told what it offered and what is accepted.
    let mut req = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.websocket.v0".parse().unwrap(),
    );
    match tungstenite::connect(req) {
        Err(tungstenite::Error::Http(resp)) => {
            assert_eq!(resp.status(), 400);
            let body = String::from_utf8_lossy(resp.body().as_deref().unwrap_or_default());
            assert!(
                [
                    "foxglove.websocket.v0",
                    "foxglove.websocket.v1",
                    "foxglove.sdk.v1"
                ]
                .iter()
                .all(|p| body.contains(p)),
                "{body}"
            );
        }
        other => panic!("an unknown subprotocol was not refused: {other:?}"),
    }
    let channels = advertised(&mut ws);
    for topic in [
        topics::SENSOR,
        topics::COMMAND,
        topics::ACTUATOR,
        topics::STATE,
        topics::TRUTH,
        topics::EVENT,
        topics::LOG,
    ] {
        assert!(
            channels.contains_key(topic),
            "{topic} not advertised: {:?}",
            channels.keys()
        );
    }
    let sensor = &channels[topics::SENSOR];
    assert_eq!(sensor["encoding"], "json");
    assert_eq!(sensor["schemaName"], "rig.SensorSample");
    assert_eq!(sensor["schemaEncoding"], "jsonschema");
    // The recording's schema, as the recorder declares it.
    assert_eq!(
        sensor["schema"].as_str().unwrap(),
        recorder::flat_schema::<SensorSample>("SensorSample")
    );
    subscribe(
        &mut ws,
        &[
            (SENSOR_SUB, sensor["id"].as_u64().unwrap()),
            (LOG_SUB, channels[topics::LOG]["id"].as_u64().unwrap()),
        ],
    );
    // At the loop rate: every sample, stamped on the loop's grid (one period apart, on the
    // wall clock).
    let (samples, _) = read_samples(&mut ws, 400);
    assert!(samples.len() >= 400, "{} samples streamed", samples.len());
    assert_streamed(&samples, "the first client");
    let period_ns = 1e9 / dep.cfg.model.sample_rate_hz;
    let mut steps: Vec<f64> = samples
        .windows(2)
        .filter(|w| w[1].0.seq == w[0].0.seq + 1)
        .map(|w| (w[1].1 - w[0].1) as f64)
        .collect();
    steps.sort_by(f64::total_cmp);
    let median = steps[steps.len() / 2];
    assert!(
        (median - period_ns).abs() < 0.01 * period_ns,
        "median step between log times {median} ns, the loop's period {period_ns} ns"
    );
    assert!(
        samples[0].1 as f64 > 1.7e18,
        "log times are wall-clock ns for Foxglove's timeline: {}",
        samples[0].1
    );

    // Of each protocol, a client that subscribes and never reads, and one that subscribes
    // and vanishes.
    let mut stuck = Vec::new();
    for protocol in ["foxglove.sdk.v1", "foxglove.websocket.v1"] {
        let (mut c, chosen) = connect_offering(port, protocol);
        assert_eq!(chosen, protocol);
        let channels = advertised(&mut c);
        subscribe(
            &mut c,
            &[(SENSOR_SUB, channels[topics::SENSOR]["id"].as_u64().unwrap())],
        );
        stuck.push(c);
        let (mut gone, _) = connect_offering(port, protocol);
        let gone_channels = advertised(&mut gone);
        subscribe(
            &mut gone,
            &[(
                SENSOR_SUB,
                gone_channels[topics::SENSOR]["id"].as_u64().unwrap(),
            )],
        );
        if let MaybeTlsStream::Plain(s) = gone.get_ref() {
            s.shutdown(std::net::Shutdown::Both).unwrap();
        }
    }
    // The classic protocol's official client, offering only foxglove.websocket.v1.
    let js = JsClient::start(port, &[topics::SENSOR, topics::LOG]);
    let mut js_events = Vec::new();
    loop {
        let ev = js.next(Duration::from_secs(30)).unwrap_or_else(|| {
            panic!("the JavaScript client did not subscribe within 30 s: {js_events:#?}")
        });
        match ev {
            JsEvent::Subscribed { topics: t } => {
                assert_eq!(t, [topics::SENSOR, topics::LOG]);
                break;
            }
            JsEvent::Refused { status } => {
                panic!("the live view refused foxglove.websocket.v1 with HTTP {status}")
            }
            ev => js_events.push(ev),
        }
    }
    // A process's own warning: rig-sim reports the injected fault of its torque channel.
    let cfg = deployment.to_str().unwrap();
    for fault in ["stuck", "clear"] {
        let out = dep.rig(&["inject", fault, "--config", cfg]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let (later, logs) = read_samples(&mut ws, 600);
    assert!(later.len() >= 600, "{} samples after", later.len());
    assert_streamed(
        &later,
        "the first client, with a stuck and a vanished one of each protocol",
    );
    let live_warning = logs
        .iter()
        .any(|l| l.name == "rig-sim" && l.level == 3 && l.message.contains("fault injection"));
    assert!(live_warning, "rig-sim's warning not live: {logs:?}");
    // Both kinds of client, as `rig status` counts them: this one and the stuck one through
    // the SDK, the JavaScript client and the stuck one through the classic protocol (the
    // vanished ones gone); the unknown subprotocol refused.
    let s = dep.wait_status(&deployment, Duration::from_secs(10), |s| {
        s.live_clients
            .is_some_and(|l| l.sdk_clients == 2 && l.classic_clients == 2)
    });
    let l = s
        .and_then(|s| s.live_clients)
        .unwrap_or_else(|| panic!("rig status never showed 2 + 2 live clients"));
    assert!(
        l.sdk_messages > 0 && l.classic_messages > 0 && l.refused >= 1,
        "{l:?}"
    );
    let out = dep.rig(&["status", "--config", cfg]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("2 foxglove.sdk.v1 and 2 foxglove.websocket.v1 clients"),
        "{text}"
    );
    let js_report = js_samples_and_logs(&js, js_events);
    js.stop();
    drop(stuck);

    let rec = dep.down(&deployment);
    // The recorder lost nothing to the clients: every hole in its samples is one the loop
    // itself missed.
    let summary = *rec.all::<RecorderSummary>().unwrap().last().unwrap();
    assert_eq!(summary.write_errors, 0);
    assert!(
        summary.samples_missing <= summary.sensor_missed_periods,
        "{summary:?}"
    );
    let logs = rec.all::<FoxgloveLog>().unwrap();
    let warning = logs
        .iter()
        .find(|l| l.name == "rig-sim" && l.level == 3)
        .unwrap_or_else(|| panic!("no warning of rig-sim in the recording: {logs:?}"));
    assert!(
        warning.message.contains("fault injection") && warning.file.contains("rig_sim"),
        "{warning:?}"
    );
    assert!(warning.line > 0 && warning.timestamp.sec as f64 > 1.7e9);

    check_js_client(&js_report, &channels, &later, &rec);
}

/// What the JavaScript client received: its events before the samples, the samples with their
/// log times and payloads, the logs' payloads, and the schemas advertised to it.
struct JsReport {
    protocol: String,
    upgrade: Option<u16>,
    server: Option<ServerInfo>,
    channels: BTreeMap<String, Advertised>,
    samples: Vec<(SensorSample, u64, String)>,
    logs: Vec<(FoxgloveLog, String)>,
    problems: Vec<String>,
}

/// Reads the JavaScript client's reports until it holds 2 s of samples and rig-sim's warning
/// (or 30 s pass: the checks then say what is missing).
fn js_samples_and_logs(js: &JsClient, before: Vec<JsEvent>) -> JsReport {
    let mut r = JsReport {
        protocol: String::new(),
        upgrade: None,
        server: None,
        channels: BTreeMap::new(),
        samples: Vec::new(),
        logs: Vec::new(),
        problems: Vec::new(),
    };
    let start = Instant::now();
    let mut pending = before.into_iter();
    loop {
        let ev = match pending.next() {
            Some(ev) => ev,
            None => match js.next(Duration::from_secs(5)) {
                Some(ev) => ev,
                None => break,
            },
        };
        match ev {
            JsEvent::Upgrade { status } => r.upgrade = Some(status),
            JsEvent::Open { protocol } => r.protocol = protocol,
            JsEvent::ServerInfo { info } => r.server = Some(info),
            JsEvent::Advertise { channels } => {
                r.channels
                    .extend(channels.into_iter().map(|c| (c.topic.clone(), c)));
            }
            JsEvent::Message {
                topic,
                log_time_ns,
                payload,
            } => {
                let t: u64 = log_time_ns
                    .parse()
                    .unwrap_or_else(|e| panic!("log time {log_time_ns:?} is not a u64 of ns: {e}"));
                match topic.as_deref() {
                    Some(topics::SENSOR) => match serde_json::from_str::<SensorSample>(&payload) {
                        Ok(sample) => r.samples.push((sample, t, payload)),
                        Err(e) => r.problems.push(format!("/rig/sensor {payload}: {e}")),
                    },
                    Some(topics::LOG) => match serde_json::from_str::<FoxgloveLog>(&payload) {
                        Ok(log) => r.logs.push((log, payload)),
                        Err(e) => r.problems.push(format!("/rig/log {payload}: {e}")),
                    },
                    other => r.problems.push(format!("a message on {other:?}")),
                }
            }
            JsEvent::Error { message } => r.problems.push(format!("error: {message}")),
            JsEvent::Status { level, message } => {
                r.problems.push(format!("status {level}: {message}"))
            }
            JsEvent::Refused { status } => r.problems.push(format!("refused: {status}")),
            JsEvent::Close { code } => {
                r.problems.push(format!("closed by the server: {code}"));
                break;
            }
            JsEvent::Subscribed { .. } => {}
        }
        let span_ns = match (r.samples.first(), r.samples.last()) {
            (Some(a), Some(b)) => b.0.t_sample_ns.saturating_sub(a.0.t_sample_ns),
            _ => 0,
        };
        let warned = r
            .logs
            .iter()
            .any(|(l, _)| l.name == "rig-sim" && l.message.contains("fault injection"));
        if (span_ns >= 2_000_000_000 && warned) || start.elapsed() > Duration::from_secs(30) {
            break;
        }
    }
    r
}

/// The classic client got what a `foxglove.sdk.v1` client gets: the same channels with the
/// recording's schemas, the samples at the loop rate with the same log times, JSON that
/// validates against the advertised schema, and the log record of the fault injection.
fn check_js_client(
    r: &JsReport,
    sdk_channels: &BTreeMap<String, serde_json::Value>,
    sdk_samples: &[(SensorSample, u64)],
    rec: &recorder::Recording,
) {
    assert!(
        r.problems.is_empty(),
        "the JavaScript client: {:#?}",
        r.problems
    );
    assert_eq!(r.upgrade, Some(101));
    assert_eq!(r.protocol, "foxglove.websocket.v1");
    let server = r.server.as_ref().expect("no serverInfo");
    assert_eq!(server.name, "rig");
    assert!(server.capabilities.is_empty(), "{server:?}");
    // Every channel a foxglove.sdk.v1 client sees, identical (id, topic, encoding, schema
    // name, schema, schema encoding); every topic of the recording, with its schema.
    for (topic, v) in sdk_channels {
        let sdk: Advertised = serde_json::from_value(v.clone())
            .unwrap_or_else(|e| panic!("the SDK's advertisement of {topic}: {e}: {v}"));
        assert_eq!(r.channels.get(topic), Some(&sdk), "{topic}");
    }
    for (topic, schema) in &rec.schemas {
        let c = r.channels.get(topic).unwrap_or_else(|| {
            panic!("{topic} of the recording not advertised to the classic client")
        });
        assert_eq!(&c.schema, schema, "{topic}");
        assert_eq!(
            (c.encoding.as_str(), c.schema_encoding.as_str()),
            ("json", "jsonschema")
        );
    }
    assert_eq!(r.channels[topics::SENSOR].schema_name, "rig.SensorSample");
    assert_eq!(r.channels[topics::LOG].schema_name, "foxglove.Log");
    // The samples at the loop rate: over at least 2 s, 95 % of the numbers in the span, in
    // order, each validating against the advertised schema.
    let schema = |topic: &str| -> FlatSchema {
        serde_json::from_str(&r.channels[topic].schema)
            .unwrap_or_else(|e| panic!("the schema of {topic}: {e}"))
    };
    let (sensor_schema, log_schema) = (schema(topics::SENSOR), schema(topics::LOG));
    for (_, _, payload) in &r.samples {
        sensor_schema.validate(payload).unwrap();
    }
    let first = &r
        .samples
        .first()
        .expect("no sample reached the classic client")
        .0;
    let last = &r.samples.last().unwrap().0;
    assert!(
        last.t_sample_ns - first.t_sample_ns >= 2_000_000_000,
        "{} samples over {} ns",
        r.samples.len(),
        last.t_sample_ns - first.t_sample_ns
    );
    let with_times: Vec<(SensorSample, u64)> = r.samples.iter().map(|(s, t, _)| (*s, *t)).collect();
    assert_streamed(&with_times, "the classic client");
    // The same messages: a sample both clients received has the same log time.
    let sdk_times: BTreeMap<u64, u64> = sdk_samples.iter().map(|(s, t)| (s.seq, *t)).collect();
    let common: Vec<_> = with_times
        .iter()
        .filter_map(|(s, t)| sdk_times.get(&s.seq).map(|u| (s.seq, *t, *u)))
        .collect();
    assert!(!common.is_empty(), "no sample reached both clients");
    for (seq, js_t, sdk_t) in common {
        assert_eq!(
            js_t, sdk_t,
            "sample {seq}: log times differ between the protocols"
        );
    }
    // The log record of the fault injection, validating against foxglove.Log's schema.
    for (_, payload) in &r.logs {
        log_schema.validate(payload).unwrap();
    }
    assert!(
        r.logs.iter().any(|(l, _)| l.name == "rig-sim"
            && l.level == 3
            && l.message.contains("fault injection")),
        "rig-sim's warning did not reach the classic client: {:?}",
        r.logs
    );
}

#[test]
fn a_bad_live_view_address_is_refused_with_the_key_named() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("livebad", |_| {});
    let deployment = dep.deployment_file("foxglove = \"localhost\"\n");
    let out = dep.rig(&[
        "up",
        "--config",
        deployment.to_str().unwrap(),
        "--duration",
        "1",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("foxglove") && err.contains("localhost") && err.contains("HOST:PORT"),
        "{err}"
    );
    let deployment = dep.deployment_file("");
    let out = dep.rig(&[
        "up",
        "--config",
        deployment.to_str().unwrap(),
        "--foxglove",
        "127.0.0.1:99999",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("99999") && err.contains("--foxglove"), "{err}");
}
