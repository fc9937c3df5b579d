//! `estimator-proc`: the state estimator and the controller. Event-driven (iceoryx2 WaitSet on
//! the sensor event): for each sample it runs the controller (PD or damping; the estimator runs
//! in every mode, fed the applied voltage actuator-proc reports) and publishes a
//! `ControlCommand` with its instance id, the sample's sequence number and timestamps.
//! Under a supervisor (`--supervised`) the mode and the moves come from its state, and a
//! heartbeat reports progress, mode and the torque tare. With `--spin-us` it polls for the
//! next sample around its grid instant instead of waiting for the wake-up.
//! Must not touch the rig's hardware.

use anyhow::{bail, Context, Result};
use clap::Parser;
use flexdamp_control::pipeline::EstimatorStage;
use flexdamp_model::presets::Controller;
use flexdamp_model::synthesis::ControllerDesign;
use flexdamp_msg::RigMode;
use flexdamp_msg::{ControlCommand, Heartbeat};
use flexdamp_runtime::health::HeartbeatClock;
use flexdamp_runtime::ipc::{attach, listener, notifier, publisher, services, subscriber, waitset};
use flexdamp_runtime::process::{CommonArgs, ProcessContext, SpinArgs};
use flexdamp_runtime::rt::{now_ns, sleep_until, spin_until, Wait};
use iceoryx2::prelude::*;
use std::path::PathBuf;
use std::time::Duration;

/// With no sample due, the loop still looks at its supervisor's state this often.
const IDLE_WAIT_NS: u64 = 50_000_000;

#[derive(Parser)]
#[command(about = "Estimator and controller")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    spin: SpinArgs,
    /// This instance's id (actuator-proc applies only the active instance's commands).
    #[arg(long, default_value_t = 1)]
    instance: u64,
    /// `pd` (no damping controller) or a preset: lqr-paper, h2-paper, lqr-tuned, h2-tuned, hinf-robust.
    #[arg(long, default_value = "h2-tuned")]
    controller: String,
    /// A design file written by `rig design --out FILE` (overrides --controller).
    #[arg(long)]
    design: Option<PathBuf>,
    /// Fault injection (a deployment with `fault_injection = true` passes it): SIGUSR1
    /// overwrites the estimate with NaN, a corrupted estimator for the monitors to catch.
    #[arg(long)]
    fault_injection: bool,
}

fn load_design(
    args: &Args,
    cfg: &flexdamp_model::config::RigConfig,
) -> Result<Option<ControllerDesign>> {
    let controller = match &args.design {
        Some(path) => Controller::Design(path.clone()),
        None => Controller::from_name("--controller", &args.controller)?,
    };
    Ok(controller.design(cfg)?)
}

const ORPHAN_NO: u32 = 0;
const ORPHAN_DAMPING_KEPT: u32 = 1;
const ORPHAN_PD: u32 = 2;

/// Logs each change of the loop's orphan state (off the loop's thread; the log reaches the
/// recording through the log forwarder, which does not need a supervisor either).
fn spawn_orphan_reporter(
    code: std::sync::Arc<std::sync::atomic::AtomicU32>,
    instance: u64,
) -> Result<()> {
    std::thread::Builder::new()
        .name("orphan-report".into())
        .spawn(move || {
            let mut last = ORPHAN_NO;
            loop {
                std::thread::sleep(Duration::from_millis(100));
                let now = code.load(std::sync::atomic::Ordering::Relaxed);
                if now == last {
                    continue;
                }
                match now {
                    ORPHAN_DAMPING_KEPT => tracing::warn!(
                        instance,
                        "no supervisor within orphan_hold_s: the loop holds safe on its own \
                         (damping kept while its innovation stays healthy)"
                    ),
                    ORPHAN_PD => tracing::warn!(
                        instance,
                        "orphaned, and the damping's innovation is unhealthy: PD holds the \
                         setpoint until a supervisor speaks again"
                    ),
                    _ => tracing::info!(instance, "a supervisor speaks for the loop again"),
                }
                last = now;
            }
        })
        .context("starting the orphan reporter thread")?;
    Ok(())
}

fn main() -> Result<()> {
    let args = Args::parse();
    if args.instance == 0 {
        bail!("--instance 0 is reserved (it means \"no instance\"); use an id ≥ 1");
    }
    // The design is loaded and validated — shapes, finiteness, closed-loop stability, rate —
    // before this process joins the deployment: a bad design never reaches the loop, and a
    // refused start leaves nothing behind.
    let cfg0 = flexdamp_runtime::process::load_config(args.common.config.as_deref())?;
    let design = load_design(&args, &cfg0)?;
    let mut stage = if args.common.supervised {
        EstimatorStage::new(&cfg0, design.as_ref(), args.instance)
    } else {
        EstimatorStage::standalone(&cfg0, design.as_ref(), args.instance)
    }
    .context("refusing to start")?;
    let ctx = ProcessContext::start(
        &format!("estimator-{}", args.instance),
        args.common.config.as_deref(),
    )?;
    let node = &ctx.node;
    let samples = subscriber(node, services::SENSOR)?;
    let statuses = subscriber(node, services::ACTUATOR)?;
    let states = subscriber(node, services::SUPERVISOR_STATE)?;
    let commands = publisher(node, services::COMMAND)?;
    let heartbeats = publisher(node, services::HEARTBEAT)?;
    let notifier = notifier(node, services::COMMAND)?;
    let listener = listener(node, services::SENSOR)?;
    let waitset = waitset()?;
    let _guard = attach(&waitset, &listener)?;
    let mut beat = HeartbeatClock::new(flexdamp_msg::ProcessKind::Estimator, args.instance);
    let corrupt = if args.fault_injection {
        Some(flexdamp_runtime::process::fault_injection_flag()?)
    } else {
        None
    };
    // What the loop found about its supervisor, said by a thread of its own: the loop stores
    // a code, never logs.
    let orphan = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(ORPHAN_NO));
    spawn_orphan_reporter(orphan.clone(), args.instance)?;
    ctx.enter_realtime_from(&args.common);
    tracing::info!(
        instance = args.instance,
        controller = design.as_ref().map_or("pd", |d| d.name.as_str()),
        supervised = args.common.supervised,
        "estimator-proc running"
    );
    // The next sample is due one period after the last one's grid instant.
    let period_ns = (1e9 / cfg0.model.sample_rate_hz).round() as u64;
    let spin = args.spin.window();
    let mut expected: Option<u64> = None;
    // Spin windows entered, and those the sample arrived in.
    let (mut spins, mut spin_hits) = (0u64, 0u64);
    let mut published = 0u64;
    let mut last_seq = 0u64;
    let mut last_mode = stage.mode();
    let heartbeat = |hb: Heartbeat, stage: &EstimatorStage, published: u64, last_seq: u64| {
        let (tare, valid) = stage.tare();
        let innovation = stage.controller().damping().map_or(0.0, |d| {
            let i = d.innovation();
            (i[0] * i[0] + i[1] * i[1]).sqrt()
        });
        let _ = heartbeats.send_copy(Heartbeat {
            mode: stage.mode() as u32,
            loops: published,
            last_seq,
            torque_tare_nm: tare,
            tare_valid: u32::from(valid),
            innovation,
            state_revision: stage.state_revision(),
            state_t_ns: stage.state_published_ns(),
            orphaned: u32::from(stage.orphaned().0),
            ..hb
        });
    };
    while !ctx.terminating() {
        match spin.plan(now_ns(), expected, IDLE_WAIT_NS) {
            Wait::Spin { until_ns } => {
                spins += 1;
                if spin_until(until_ns, || samples.has_samples().unwrap_or(false)) {
                    spin_hits += 1;
                }
                let _ = listener.try_wait(|_| {});
            }
            Wait::Sleep { until_ns } => sleep_until(until_ns),
            Wait::Block { timeout_ns } => {
                let _ = waitset.wait_and_process_once_with_timeout(
                    |_| {
                        // Drain the notifications, or the WaitSet wakes at once again.
                        let _ = listener.try_wait(|_| {});
                        CallbackProgression::Continue
                    },
                    Duration::from_nanos(timeout_ns),
                );
            }
        }
        while let Ok(Some(st)) = states.receive() {
            stage.on_state(&st);
        }
        while let Ok(Some(st)) = statuses.receive() {
            stage.on_status(&st);
        }
        if corrupt
            .as_ref()
            .is_some_and(|f| f.swap(false, std::sync::atomic::Ordering::Relaxed))
        {
            if let Some(d) = stage.controller_mut().damping_mut() {
                d.corrupt_estimate();
            }
        }
        let mut newest: Option<ControlCommand> = None;
        while let Ok(Some(s)) = samples.receive() {
            if !stage.is_new(&s) {
                // A repeat or a sample from the past on the bus: no command answers it.
                continue;
            }
            newest = Some(stage.on_sample(&s, now_ns()));
            expected = Some(s.t_sample_ns.saturating_add(period_ns));
        }
        if newest.is_some() {
            orphan.store(
                match stage.orphaned() {
                    (false, _) => ORPHAN_NO,
                    (true, false) => ORPHAN_DAMPING_KEPT,
                    (true, true) => ORPHAN_PD,
                },
                std::sync::atomic::Ordering::Relaxed,
            );
        }
        if let Some(mut cmd) = newest {
            cmd.t_published_ns = now_ns();
            if commands.send_copy(cmd).is_ok() {
                published += 1;
            }
            last_seq = cmd.seq;
            let _ = notifier.notify();
        }
        if let Some(hb) = beat.due(now_ns()) {
            heartbeat(hb, &stage, published, last_seq);
        }
        if stage.mode() != last_mode {
            // Rare (a mode change): the heartbeat says it at once.
            last_mode = stage.mode();
            heartbeat(beat.now(now_ns()), &stage, published, last_seq);
        }
    }
    heartbeat(beat.now(now_ns()), &stage, published, last_seq);
    tracing::info!(
        instance = args.instance,
        published,
        spins,
        spin_hits,
        mode = RigMode::name(stage.mode()),
        "estimator-proc stopped"
    );
    Ok(())
}
