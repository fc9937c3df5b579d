//! `rig bench swap`: a deployment of its own (`rig up --keep-running` as a child process, its
//! own prefix and folder), N live swaps in a row alternating two presets during damping, then
//! an orderly shutdown. Reports, per swap and as p50 / max: the time from the request to the
//! switch, the voltage jump at the switch beside the step-to-step change just before it; and
//! over the run: samples without a DAC write, estimator processes left running, files left
//! behind.

use anyhow::{anyhow, bail, Result};
use flexdamp_msg::operator::{ControllerRef, Request, StatusReport, SwapRecord};
use flexdamp_msg::RigMode;
use std::path::Path;
use std::time::{Duration, Instant};

fn pct(v: &[f64], q: f64) -> f64 {
    supervisor::deploy::percentile(v, q).unwrap_or(f64::NAN)
}

fn status(dep: &Path) -> Option<StatusReport> {
    supervisor::client::OperatorClient::connect(Some(dep))
        .ok()?
        .status()
        .ok()
}

/// `rig bench swap`: `swaps` live swaps between the two presets on a deployment of its own,
/// each measured (request → switch, the voltage's jump at the switch against the step before).
pub fn bench(swaps: usize, presets: (&str, &str), json: bool) -> Result<()> {
    let scratch =
        supervisor::deploy::Scratch::new("swapbench", &format!("controller = {:?}\n", presets.0))?;
    let (cfg, dep) = (&scratch.cfg, &scratch.file);
    let mut child = scratch.spawn_up("rig-up.log")?;
    let result = run(dep, swaps, presets, &mut child, json);
    // Whatever happened: down, and wait.
    if let Ok(c) = supervisor::client::OperatorClient::connect(Some(dep)) {
        let _ = c.call(&Request::Down);
    }
    supervisor::deploy::wait_or_kill(child, Duration::from_secs(30));
    let (records, pids, false_alarms) = result?;
    let leftovers = supervisor::cleanup::leftovers(
        &cfg.deployment.prefix,
        Path::new(&cfg.deployment.root_path),
    );
    let alive: Vec<u64> = pids
        .iter()
        .copied()
        .filter(|&p| {
            rustix::process::Pid::from_raw(p as i32)
                .is_some_and(|pid| rustix::process::test_kill_process(pid).is_ok())
        })
        .collect();
    let run_dir = scratch.latest_run()?;
    report(
        cfg,
        &run_dir,
        &records,
        &leftovers,
        &alive,
        false_alarms,
        json,
    )
}

type RunOutcome = (Vec<SwapRecord>, Vec<u64>, usize);

fn run(
    dep: &Path,
    swaps: usize,
    presets: (&str, &str),
    child: &mut std::process::Child,
    hidden_bar: bool,
) -> Result<RunOutcome> {
    let t = Instant::now();
    loop {
        if let Some(s) = status(dep) {
            if s.mode == RigMode::Damping {
                break;
            }
        }
        if let Ok(Some(st)) = child.try_wait() {
            bail!("rig up exited early: {st}");
        }
        if t.elapsed() > Duration::from_secs(30) {
            bail!("the deployment never reached damping");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut pids = Vec::new();
    let mut records = Vec::new();
    let bar = if hidden_bar {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(swaps as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("swaps {bar:40} {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    for i in 0..swaps {
        bar.set_position(i as u64);
        let to = if i % 2 == 0 { presets.1 } else { presets.0 };
        let rec = supervisor::client::swap_and_wait(
            Some(dep),
            &ControllerRef::Preset(to.to_string()),
            |_| {},
        )?;
        records.push(rec);
        if let Some(s) = status(dep) {
            for pid in s.processes.iter().map(|p| u64::from(p.pid)) {
                if !pids.contains(&pid) {
                    pids.push(pid);
                }
            }
        }
    }
    bar.finish_and_clear();
    // Let the last switch happen and the rig run on under the new instance before the
    // shutdown, so that the last switch is measured like the others (not the shutdown's OFF).
    std::thread::sleep(Duration::from_millis(300));
    let s = status(dep).ok_or_else(|| anyhow!("no status after the swaps"))?;
    // The active one, and the one the last swap replaced while it is on probation.
    let on_probation = s.probation.as_ref().map(|p| p.instance);
    let estimators = s
        .estimators()
        .filter(|p| Some(p.instance_id) != on_probation)
        .count();
    if estimators != 1 {
        bail!("{estimators} estimator-proc instances after the swaps besides the one on probation, expected 1");
    }
    // Good presets only: any fallback of the runtime monitors is a false alarm.
    Ok((records, pids, s.fallbacks_total))
}

fn report(
    cfg: &flexdamp_model::config::RigConfig,
    run_dir: &Path,
    records: &[SwapRecord],
    leftovers: &[String],
    alive: &[u64],
    false_alarms: usize,
    json: bool,
) -> Result<()> {
    let rec = recorder::Recording::read(&run_dir.join("recording.mcap"))?;
    let (jumps, unmeasured) = crate::recording::switch_jumps(&rec)?;
    let limit = cfg.voltage_limit_v();
    let missed_updates = rec.samples_without_dac_write()?.len();
    let to_switch: Vec<f64> = records
        .iter()
        .filter_map(|r| r.request_to_switch_ms)
        .collect();
    let jump: Vec<f64> = jumps.iter().map(|j| j.jump_v).collect();
    let excess: Vec<f64> = jumps.iter().map(|j| j.jump_v - j.before_v).collect();
    let before: Vec<f64> = jumps.iter().map(|j| j.before_v).collect();
    let doc = serde_json::json!({
        "swaps": records.len(),
        "switched": records.iter().filter(|r| r.switched).count(),
        "request_to_switch_ms": {"p50": pct(&to_switch, 0.5), "max": pct(&to_switch, 1.0)},
        "jump_v": {"p50": pct(&jump, 0.5), "max": pct(&jump, 1.0)},
        "step_before_v": {"p50": pct(&before, 0.5), "max": pct(&before, 1.0)},
        "jump_over_previous_step_v": {"p50": pct(&excess, 0.5), "max": pct(&excess, 1.0)},
        "voltage_limit_v": limit,
        "jump_over_previous_step_max_pct_of_limit": 100.0 * pct(&excess, 1.0) / limit,
        "missed_updates": missed_updates,
        "processes_left_running": alive,
        "false_alarms": false_alarms,
        "leftover_files": leftovers,
        "switches_applied_by_the_new_instance": jumps.iter().filter(|j| j.applied_instance == j.to_instance).count(),
        "switches_unmeasured": unmeasured,
        "switches": jumps,
        "recording": run_dir.join("recording.mcap").display().to_string(),
    });
    if json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        println!(
            "{} swaps, {} switched; voltage limit {limit:.2} V",
            records.len(),
            doc["switched"]
        );
        println!("                                   p50        max");
        println!(
            "request → switch (ms)        {:>9.1}  {:>9.1}",
            pct(&to_switch, 0.5),
            pct(&to_switch, 1.0)
        );
        println!(
            "jump at the switch (V)       {:>9.4}  {:>9.4}",
            pct(&jump, 0.5),
            pct(&jump, 1.0)
        );
        println!(
            "step-to-step before it (V)   {:>9.4}  {:>9.4}   (the baseline)",
            pct(&before, 0.5),
            pct(&before, 1.0)
        );
        println!(
            "jump − step before (V)       {:>9.4}  {:>9.4}   (max {:.2} % of the limit)",
            pct(&excess, 0.5),
            pct(&excess, 1.0),
            100.0 * pct(&excess, 1.0) / limit
        );
        println!(
            "samples without a DAC write: {missed_updates}; processes left running: {}; files left: {}; false alarms of the runtime monitors: {false_alarms}",
            alive.len(),
            leftovers.len()
        );
        println!("recording: {}", doc["recording"].as_str().unwrap_or(""));
    }
    Ok(())
}
