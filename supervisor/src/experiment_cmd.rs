//! `rig experiment`: the paper's Tables 6 and 7 on the simulated rig, beside the paper's values.

use anyhow::{anyhow, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_sim::experiment::{
    paper_table6, paper_table7, run_grid, ExperimentReport, RunResult, PRESETS, RESIDUAL_WINDOW_S,
};
use serde_json::json;
use std::path::Path;

pub fn experiment(
    config: Option<&Path>,
    as_json: bool,
    plots: Option<&Path>,
    seed: u64,
) -> Result<()> {
    let cfg = RigConfig::load_or_default(config)?;
    let bar = if as_json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(0)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} runs")
            .map_err(|e| anyhow!("{e}"))?
            .progress_chars("=> "),
    );
    bar.set_prefix("experiment");
    let started = std::time::Instant::now();
    let report = run_grid(&cfg, seed, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .map_err(|e| anyhow!("{e}"))?;
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();
    if let Some(dir) = plots {
        crate::plots::experiment_figures(&cfg, &report, dir)?;
    }
    if as_json {
        println!(
            "{}",
            serde_json::to_string_pretty(&to_json(&report, elapsed))?
        );
        return Ok(());
    }
    print_tables(&cfg, &report);
    println!(
        "\n{} runs in {:.2} s (seed {seed})",
        report.settling.len(),
        elapsed
    );
    if let Some(dir) = plots {
        println!("figures written to {}", dir.display());
    }
    Ok(())
}

fn to_json(r: &ExperimentReport, elapsed: f64) -> serde_json::Value {
    json!({
        "settling": r.settling.iter().map(|s| json!({
            "controller": s.controller,
            "tip_mass_g": s.added_mass_g,
            "settling_s": s.settling.map(|x| x.seconds),
            "settled": s.settling.map(|x| x.settled),
            "settling_torque_s": s.settling_torque.map(|x| x.seconds),
            "peak_voltage": s.peak_voltage_v,
            "saturation_share": s.saturation_share,
            "residual_tip_m": s.residual_tip_m,
            "paper_settling_s": paper_table7(&s.controller, s.added_mass_g),
        })).collect::<Vec<_>>(),
        "frequencies": r.frequencies.iter().map(|f| json!({
            "tip_mass_g": f.added_mass_g,
            "first_mode_hz": f.first_mode_hz,
            "damping_ratio": f.damping_ratio,
            "paper_first_mode_hz": paper_table6(f.added_mass_g),
        })).collect::<Vec<_>>(),
        "elapsed_s": elapsed,
    })
}

fn fmt_settling(s: Option<flexdamp_sim::metrics::Settling>) -> String {
    match s {
        Some(s) if s.settled => format!("{:.2}", s.seconds),
        Some(s) => format!(">{:.1}", s.seconds),
        None => "-".into(),
    }
}

fn print_tables(cfg: &RigConfig, r: &ExperimentReport) {
    let masses = &cfg.experiment.added_masses_g;
    println!("Table 6: first-mode frequency identified from the PD-alone free decay (Hz)");
    row("", masses.iter().map(|m| format!("{m} g")), 14);
    let opt = |v: Option<f64>, digits: usize| v.map_or("-".into(), |v| format!("{v:.digits$}"));
    row(
        "simulated rig",
        r.frequencies.iter().map(|f| opt(f.first_mode_hz, 3)),
        14,
    );
    row("paper", masses.iter().map(|m| opt(paper_table6(*m), 2)), 14);
    row(
        "damping ratio (sim)",
        r.frequencies.iter().map(|f| opt(f.damping_ratio, 4)),
        14,
    );

    println!(
        "\nTable 7: settling time of 75 % vibration attenuation, tip (s) [wrist torque] (paper)"
    );
    print!("  {:<22}", "controller");
    for m in masses {
        print!("{:>22}", format!("{m} g"));
    }
    println!();
    let names: Vec<&str> = std::iter::once("pd").chain(PRESETS).collect();
    for &name in &names {
        print!("  {:<22}", name);
        for m in masses {
            let cell = result(r, name, *m)
                .map(|s| {
                    let paper = paper_table7(name, *m)
                        .map(|p| {
                            if name == "lqr-paper" && *m == 100.0 {
                                " (>6.0)".to_string()
                            } else {
                                format!(" ({p:.2})")
                            }
                        })
                        .unwrap_or_default();
                    format!(
                        "{} [{}]{}",
                        fmt_settling(s.settling),
                        fmt_settling(s.settling_torque),
                        paper
                    )
                })
                .unwrap_or_default();
            print!("{cell:>22}");
        }
        println!();
    }
    println!(
        "\nPeak voltage (V, limit {:.2}) / time in saturation (%)",
        cfg.voltage_limit_v()
    );
    for &name in &names {
        print!("  {:<22}", name);
        for m in masses {
            let cell = result(r, name, *m)
                .map(|s| {
                    format!(
                        "{:.2} / {:.1}",
                        s.peak_voltage_v,
                        100.0 * s.saturation_share
                    )
                })
                .unwrap_or_default();
            print!("{cell:>22}");
        }
        println!();
    }
    println!(
        "\nResidual: the tip's largest swing about its mean over the last {RESIDUAL_WINDOW_S} s (mm)"
    );
    for &name in &names {
        let cells = masses.iter().map(|m| {
            result(r, name, *m)
                .map(|s| format!("{:.2}", s.residual_tip_m * 1e3))
                .unwrap_or_default()
        });
        row(name, cells, 22);
    }
}

/// The run of `controller` with `added_mass_g` added.
fn result<'a>(
    r: &'a ExperimentReport,
    controller: &str,
    added_mass_g: f64,
) -> Option<&'a RunResult> {
    r.settling
        .iter()
        .find(|s| s.controller == controller && s.added_mass_g == added_mass_g)
}

/// One table row: a label, then right-aligned cells of `width` characters.
fn row(label: &str, cells: impl Iterator<Item = String>, width: usize) {
    print!("  {label:<22}");
    for c in cells {
        print!("{c:>width$}");
    }
    println!();
}
