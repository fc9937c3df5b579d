//! The processes' own warnings and errors, into the recording's `foxglove.Log` channel.
//!
//! A `tracing` layer ([`ForwardLayer`], installed by [`crate::process::init_logging`]) turns
//! every event at WARN or above into a fixed-size [`ProcessLog`] and offers it to a bounded
//! channel without waiting (a full channel drops it, counted in [`dropped`]). A thread of the
//! process's own ([`LogForwarder`]), with its own iceoryx2 node, publishes them on
//! [`services::PROCESS_LOG`] for the recorder. The loops never log (the real-time tests prove
//! it), and if one did, the layer neither blocks nor touches IPC on its thread.

use crate::ipc::{self, services, Domain};
use crate::rt::now_ns;
use flexdamp_model::config::DeploymentConfig;
use flexdamp_msg::{LogLevel, ProcessLog};
use std::fmt::Write as _;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::Context;

/// Records held while no forwarder runs (before its start, or in a binary without one).
const QUEUE: usize = 256;

static PROCESS: AtomicU32 = AtomicU32::new(ProcessLog::SUPERVISOR);
static INSTANCE: AtomicU32 = AtomicU32::new(0);
static DROPPED: AtomicU64 = AtomicU64::new(0);

struct Queue {
    tx: SyncSender<ProcessLog>,
    rx: Mutex<Option<Receiver<ProcessLog>>>,
}

fn queue() -> &'static Queue {
    static Q: OnceLock<Queue> = OnceLock::new();
    Q.get_or_init(|| {
        let (tx, rx) = sync_channel(QUEUE);
        Queue {
            tx,
            rx: Mutex::new(Some(rx)),
        }
    })
}

/// Who this process is, for its records: a [`flexdamp_msg::process_kind`] code and, for an
/// estimator, its instance.
pub fn identify(process: u32, instance: u32) {
    PROCESS.store(process, Ordering::Relaxed);
    INSTANCE.store(instance, Ordering::Relaxed);
}

/// Records that found the queue full.
pub fn dropped() -> u64 {
    DROPPED.load(Ordering::Relaxed)
}

/// The `tracing` layer: WARN and ERROR events into the queue.
pub struct ForwardLayer;

struct Text(String);

impl Visit for Text {
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.insert_str(0, value);
        } else {
            let _ = write!(self.0, " {}={value}", field.name());
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0.insert_str(0, &format!("{value:?}"));
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }
}

impl<S: Subscriber> tracing_subscriber::Layer<S> for ForwardLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        let level = match *meta.level() {
            Level::ERROR => LogLevel::Error,
            Level::WARN => LogLevel::Warning,
            _ => return,
        };
        let mut text = Text(String::new());
        event.record(&mut text);
        let record = ProcessLog::new(
            now_ns(),
            PROCESS.load(Ordering::Relaxed),
            INSTANCE.load(Ordering::Relaxed),
            level,
            meta.module_path().unwrap_or(meta.target()),
            meta.line().unwrap_or(0),
            &text.0,
        );
        if queue().tx.try_send(record).is_err() {
            DROPPED.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The thread that publishes the queued records; stopped and joined on drop, so that its
/// node leaves nothing behind.
pub struct LogForwarder {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl LogForwarder {
    /// Starts publishing for `node_name` (its node is `log.<node_name>`). The first caller
    /// in a process takes the queue; a second forwarder has nothing to forward. Not real-time.
    pub fn start(deployment: &DeploymentConfig, node_name: &str) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let rx = queue().rx.lock().ok().and_then(|mut rx| rx.take());
        let thread = rx.and_then(|rx| {
            let (d, name, stop) = (deployment.clone(), node_name.to_string(), stop.clone());
            std::thread::Builder::new()
                .name("log-forward".into())
                .spawn(move || forward(&d, &name, &rx, &stop))
                .ok()
        });
        LogForwarder { stop, thread }
    }
}

fn forward(d: &DeploymentConfig, node_name: &str, rx: &Receiver<ProcessLog>, stop: &AtomicBool) {
    // Errors here cannot be logged to the recording (this is its path); they go to stderr
    // through the process's other layer, and the records stay queued.
    let publisher = Domain::new(d)
        .and_then(|domain| domain.node(&format!("log.{node_name}")))
        .and_then(|node| {
            let p = ipc::publisher(&node, services::PROCESS_LOG)?;
            Ok((node, p))
        });
    let (_node, publisher) = match publisher {
        Ok(p) => p,
        Err(e) => {
            eprintln!("{node_name}: the log forwarder cannot publish: {e}");
            return;
        }
    };
    // Records the full queue dropped are said in the recording itself, by a record of their
    // own once there is room: a gap in the log is never silent.
    let mut reported = 0;
    let say_dropped = |reported: &mut u64| {
        let now = dropped();
        if now > *reported {
            let _ = publisher.send_copy(dropped_record(now - *reported, now));
            *reported = now;
        }
    };
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(record) => {
                let _ = publisher.send_copy(record);
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return,
        }
        say_dropped(&mut reported);
        if stop.load(Ordering::Relaxed) {
            while let Ok(record) = rx.try_recv() {
                let _ = publisher.send_copy(record);
            }
            say_dropped(&mut reported);
            return;
        }
    }
}

/// The record that says `new` more records were dropped (`total` so far).
fn dropped_record(new: u64, total: u64) -> ProcessLog {
    ProcessLog::new(
        now_ns(),
        PROCESS.load(Ordering::Relaxed),
        INSTANCE.load(Ordering::Relaxed),
        LogLevel::Warning,
        module_path!(),
        line!(),
        &format!(
            "{new} log records dropped: the forwarding queue ({QUEUE}) was full ({total} in all)"
        ),
    )
}

impl Drop for LogForwarder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
