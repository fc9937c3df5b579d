//! The live view (issue 16): `rig up --keep-running --foxglove 127.0.0.1:PORT` serves the
//! rig's channels over the Foxglove WebSocket protocol. A real WebSocket client (tungstenite)
//! negotiates `foxglove.sdk.v1`, finds the sensor channel advertised with the recording's
//! schema, subscribes, and receives every sample the loop makes; a client that never reads
//! and one that vanishes change nothing for the loop or the recording. A process's own warning
//! (rig-sim's, at a fault injection) reaches both the live `/rig/log` channel and the
//! recording's `foxglove.Log`.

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
    let mut req = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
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

    // A client that subscribes and never reads, and one that subscribes and vanishes.
    let (mut stuck, _) = connect(port);
    let stuck_channels = advertised(&mut stuck);
    subscribe(
        &mut stuck,
        &[(
            SENSOR_SUB,
            stuck_channels[topics::SENSOR]["id"].as_u64().unwrap(),
        )],
    );
    {
        let (mut gone, _) = connect(port);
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
    assert_streamed(&later, "the first client, with a stuck and a vanished one");
    let live_warning = logs
        .iter()
        .any(|l| l.name == "rig-sim" && l.level == 3 && l.message.contains("fault injection"));
    assert!(live_warning, "rig-sim's warning not live: {logs:?}");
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
