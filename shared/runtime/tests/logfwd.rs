//! The log forwarder over real iceoryx2: records the full queue dropped are said in the log.

use flexdamp_model::config::RigConfig;
use flexdamp_msg::LogLevel;
use flexdamp_runtime::ipc::{services, subscriber_with_buffer, Domain};
use flexdamp_runtime::logfwd::{dropped, ForwardLayer, LogForwarder};
use std::time::{Duration, Instant};
use tracing_subscriber::layer::SubscriberExt;

/// 300 warnings with no forwarder running: the queue (256) keeps the first and counts the
/// rest. Once a forwarder runs, the recording's log gets the kept ones and then one record
/// saying how many were dropped.
#[test]
fn records_dropped_while_the_queue_was_full_are_said_in_the_log() {
    let root = std::env::temp_dir().join(format!("rig-logfwd-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let mut cfg = RigConfig::paper();
    cfg.deployment.prefix = "logfwd_".into();
    cfg.deployment.root_path = format!("{}/", root.display());
    let layer = tracing_subscriber::registry().with(ForwardLayer);
    tracing::subscriber::with_default(layer, || {
        for i in 0..300 {
            tracing::warn!("warning {i}");
        }
    });
    assert_eq!(dropped(), 300 - 256, "the queue holds 256 records");
    let domain = Domain::new(&cfg.deployment).unwrap();
    let node = domain.node("logfwd-test").unwrap();
    let logs = subscriber_with_buffer(&node, services::PROCESS_LOG, 256).unwrap();
    let forwarder = LogForwarder::start(&cfg.deployment, "logfwd-test-forwarder");
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut said = None;
    let mut kept = 0;
    while said.is_none() && Instant::now() < deadline {
        while let Ok(Some(l)) = logs.receive() {
            if l.text().contains("dropped") {
                said = Some((l.text().to_string(), l.level));
            } else if l.text().starts_with("warning ") {
                kept += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(forwarder);
    let (text, level) = said.expect("no record said the dropped ones");
    assert!(
        text.starts_with("44 log records dropped"),
        "the record says: {text}"
    );
    assert_eq!(level, LogLevel::Warning as u32);
    // The subscriber's buffer overwrites its oldest: most of the 256 kept arrive before it.
    assert!(kept > 0, "none of the kept records arrived");
    drop(logs);
    drop(node);
    let _ = std::fs::remove_dir_all(&root);
}
