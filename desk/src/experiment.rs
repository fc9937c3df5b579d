//! `rig experiment`: the paper's Tables 6 and 7 on the simulated rig, beside the paper's values.

use anyhow::{anyhow, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_model::presets::PRESETS;
use flexdamp_model::synthesis::ControllerDesign;
use flexdamp_sim::experiment::{
    paper_table6, paper_table7, run_grid_shaped, ExperimentReport, RunResult, ShaperKind, TipRest,
    AT_REST_FROM_S, RESIDUAL_WINDOW_S,
};
use serde_json::json;
use std::path::Path;

/// The runs' progress bar (hidden under `--json`).
fn runs_bar(as_json: bool, prefix: &'static str) -> Result<indicatif::ProgressBar> {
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
    bar.set_prefix(prefix);
    Ok(bar)
}

/// The design files of `rig experiment --design FILE`, each named after its file's stem and
/// validated as estimator-proc would load it; a name already taken is refused.
fn load_designs(paths: &[std::path::PathBuf]) -> Result<Vec<ControllerDesign>> {
    let mut out: Vec<ControllerDesign> = Vec::new();
    for path in paths {
        let mut d = ControllerDesign::load(path)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        if name.is_empty()
            || name == "pd"
            || PRESETS.contains(&name.as_str())
            || out.iter().any(|o| o.name == name)
        {
            return Err(anyhow!(
                "--design {}: the name {name:?} (the file's stem) is taken; expected a name \
                 other than pd, the presets ({}) and the other design files",
                path.display(),
                PRESETS.join(", ")
            ));
        }
        d.name = name;
        flexdamp_control::DampingController::new(&d)
            .map_err(|e| anyhow!("--design {}: {e}", path.display()))?;
        out.push(d);
    }
    Ok(out)
}

/// `rig experiment`'s options.
pub struct ExperimentArgs<'a> {
    /// The rig configuration (`--config`; None: the paper's rig).
    pub config: Option<&'a Path>,
    /// Print the report as JSON instead of the tables.
    pub as_json: bool,
    /// Where to draw the figures (`--plots DIR`; None: no figures).
    pub plots: Option<&'a Path>,
    /// The sensor noise's seed (run i uses seed + i).
    pub seed: u64,
    /// Design files run beside the presets (`--design FILE`, repeatable).
    pub design_files: &'a [std::path::PathBuf],
    /// Overrides experiment.added_masses_g when not empty.
    pub masses: &'a [f64],
    /// The shaper of the shaped runs beside the plain ones (none: plain runs only).
    pub shaper: ShaperKind,
    /// Every design also with damping during the move.
    pub during: bool,
    /// PD with the torque-feedback hold too (rows pd+si+hold, pd+<shaper>+hold).
    pub hold: bool,
}

/// `rig experiment`: PD alone and every preset (and design file) at every payload on the
/// simulated rig, shaped and during-the-move variants as asked; Tables 6 and 7 beside the
/// paper's values, or JSON, and the figures.
pub fn experiment(a: &ExperimentArgs) -> Result<()> {
    let (as_json, plots, seed) = (a.as_json, a.plots, a.seed);
    let mut cfg = RigConfig::load_or_default(a.config)?;
    if !a.masses.is_empty() {
        cfg.experiment.added_masses_g = a.masses.to_vec();
        cfg.validate()
            .map_err(|e| anyhow!("--masses {:?}: {e}", a.masses))?;
    }
    let extra = load_designs(a.design_files)?;
    let bar = runs_bar(as_json, "experiment")?;
    let started = std::time::Instant::now();
    let options = flexdamp_sim::experiment::GridOptions {
        shaper: a.shaper,
        during: a.during,
        hold: a.hold,
    };
    let report = run_grid_shaped(&cfg, &extra, seed, options, |done, total| {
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
    print_tables(&cfg, &report, &extra);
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

/// `rig experiment --adaptive`: [`flexdamp_sim::experiment::run_adaptive`] on h2-tuned at each
/// mass (the configuration's, or `masses`).
pub fn adaptive(config: Option<&Path>, as_json: bool, seed: u64, masses: &[f64]) -> Result<()> {
    let mut cfg = RigConfig::load_or_default(config)?;
    if !masses.is_empty() {
        cfg.experiment.added_masses_g = masses.to_vec();
        cfg.validate()
            .map_err(|e| anyhow!("--masses {masses:?}: {e}"))?;
    }
    let masses = cfg.experiment.added_masses_g.clone();
    let bar = runs_bar(as_json, "adaptive")?;
    bar.set_length(masses.len() as u64);
    let mut runs = Vec::new();
    for (i, m) in masses.iter().enumerate() {
        runs.push(
            flexdamp_sim::experiment::run_adaptive(&cfg, Some("h2-tuned"), *m, seed)
                .map_err(|e| anyhow!("adaptive run at {m} g: {e}"))?,
        );
        bar.set_position(i as u64 + 1);
    }
    bar.finish_and_clear();
    if as_json {
        println!("{}", serde_json::to_string_pretty(&runs)?);
        return Ok(());
    }
    println!(
        "The adaptive rig on h2-tuned (seed {seed}): the bare beam's move, the payload put on, \
         the move that identifies it, the move after it"
    );
    row_with("", 44, masses.iter().map(|m| format!("{m} g")), 14);
    let opt = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.2}"));
    row_with(
        "identified (g)",
        44,
        runs.iter().map(|r| {
            r.identified
                .map_or("-".into(), |e| format!("{:.0}", e.added_mass_g))
        }),
        14,
    );
    row_with(
        "design (g)",
        44,
        runs.iter().map(|r| {
            r.swaps
                .last()
                .map_or("-".into(), |s| format!("{:.0}", s.added_mass_g))
        }),
        14,
    );
    type Pick = fn(&flexdamp_sim::experiment::AdaptiveRun) -> &flexdamp_sim::experiment::RunResult;
    let moves: [(&str, Pick); 2] = [
        ("identifying move", |r| &r.first),
        ("the move after", |r| &r.second),
    ];
    for (name, of) in moves {
        row_with(
            &format!("{name}: base (s)"),
            44,
            runs.iter().map(|r| opt(of(r).shaping.base_duration_s)),
            14,
        );
        row_with(
            &format!("{name}: rest_s"),
            44,
            runs.iter().map(|r| opt(of(r).rest.rest_s)),
            14,
        );
        row_with(
            &format!("{name}: peak (mm)"),
            44,
            runs.iter()
                .map(|r| format!("{:.1}", 1e3 * of(r).rest.peak_tip_move_m)),
            14,
        );
        row_with(
            &format!("{name}: peak V"),
            44,
            runs.iter().map(|r| format!("{:.2}", of(r).peak_voltage_v)),
            14,
        );
        row_with(
            &format!("{name}: rest_1mm_s"),
            44,
            runs.iter().map(|r| opt(of(r).rest.rest_1mm_s)),
            14,
        );
        row_with(
            &format!("{name}: rest_half_mm_s"),
            44,
            runs.iter().map(|r| opt(of(r).rest.rest_half_mm_s)),
            14,
        );
        let mm = |v: Option<f64>, k: f64| v.map_or("-".into(), |v| format!("{:.2}", v * k));
        row_with(
            &format!("{name}: tip p-p at rest (mm)"),
            44,
            runs.iter().map(|r| mm(of(r).rest.tip_p2p_at_rest_m, 1e3)),
            14,
        );
        row_with(
            &format!("{name}: joint off setpoint at rest (mrad)"),
            44,
            runs.iter()
                .map(|r| mm(of(r).rest.joint_dev_at_rest_rad, 1e3)),
            14,
        );
        row_with(
            &format!("{name}: V RMS at rest [about mean] (mV)"),
            44,
            runs.iter().map(|r| {
                format!(
                    "{}[{}]",
                    mm(of(r).rest.voltage_rms_at_rest_v, 1e3),
                    mm(of(r).rest.voltage_ac_rms_at_rest_v, 1e3)
                )
            }),
            14,
        );
    }
    Ok(())
}

/// One run of `rig experiment --json`.
#[derive(serde::Serialize)]
struct RunRow<'a> {
    controller: &'a str,
    tip_mass_g: f64,
    settling_s: Option<f64>,
    settled: Option<bool>,
    settling_torque_s: Option<f64>,
    peak_voltage: f64,
    saturation_share: f64,
    residual_tip_m: f64,
    #[serde(flatten)]
    rest: TipRest,
    shaping: &'a flexdamp_sim::experiment::MoveShaping,
    paper_settling_s: Option<f64>,
}

/// One payload's identified mode in `rig experiment --json`.
#[derive(serde::Serialize)]
struct FrequencyRow {
    tip_mass_g: f64,
    first_mode_hz: Option<f64>,
    damping_ratio: Option<f64>,
    paper_first_mode_hz: Option<f64>,
}

#[derive(serde::Serialize)]
struct ExperimentJson<'a> {
    settling: Vec<RunRow<'a>>,
    frequencies: Vec<FrequencyRow>,
    elapsed_s: f64,
}

fn to_json(r: &ExperimentReport, elapsed: f64) -> ExperimentJson<'_> {
    ExperimentJson {
        settling: r
            .settling
            .iter()
            .map(|s| RunRow {
                controller: &s.controller,
                tip_mass_g: s.added_mass_g,
                settling_s: s.settling.map(|x| x.seconds),
                settled: s.settling.map(|x| x.settled),
                settling_torque_s: s.settling_torque.map(|x| x.seconds),
                peak_voltage: s.peak_voltage_v,
                saturation_share: s.saturation_share,
                residual_tip_m: s.residual_tip_m,
                rest: s.rest,
                shaping: &s.shaping,
                paper_settling_s: paper_table7(&s.controller, s.added_mass_g),
            })
            .collect(),
        frequencies: r
            .frequencies
            .iter()
            .map(|f| FrequencyRow {
                tip_mass_g: f.added_mass_g,
                first_mode_hz: f.first_mode_hz,
                damping_ratio: f.damping_ratio,
                paper_first_mode_hz: paper_table6(f.added_mass_g),
            })
            .collect(),
        elapsed_s: elapsed,
    }
}

fn fmt_settling(s: Option<flexdamp_sim::metrics::Settling>) -> String {
    match s {
        Some(s) if s.settled => format!("{:.2}", s.seconds),
        Some(s) => format!(">{:.1}", s.seconds),
        None => "-".into(),
    }
}

fn print_tables(cfg: &RigConfig, r: &ExperimentReport, extra: &[ControllerDesign]) {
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
    let mut names: Vec<&str> = std::iter::once("pd")
        .chain(PRESETS)
        .chain(extra.iter().map(|d| d.name.as_str()))
        .collect();
    // The shaped runs and those damped during the move, in the order they ran.
    for s in &r.settling {
        let variant = s.shaping.kind != ShaperKind::None || s.shaping.damping_during_move;
        if variant && !names.contains(&s.controller.as_str()) {
            names.push(&s.controller);
        }
    }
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
    println!(
        "\nThe tip at rest, from the move's start: within ±2 mm for good (s) [±1 mm] / peak \
         |tip| during the move | after it (mm)"
    );
    for &name in &names {
        let cells = masses.iter().map(|m| {
            result(r, name, *m)
                .map(|s| {
                    let o = |v: Option<f64>| v.map_or(">end".into(), |v| format!("{v:.2}"));
                    format!(
                        "{} [{}] / {:.0}|{:.0}",
                        o(s.rest.rest_s),
                        o(s.rest.rest_1mm_s),
                        s.rest.peak_tip_move_m * 1e3,
                        s.rest.peak_tip_after_m * 1e3
                    )
                })
                .unwrap_or_default()
        });
        row(name, cells, 24);
    }
    println!(
        "\nAt rest, from {AT_REST_FROM_S} s after the move's start: within ±0.5 mm for good (s) / \
         tip p-p (mm) / joint's largest distance from its setpoint (mrad) / voltage RMS \
         [about its mean] (mV)"
    );
    for &name in &names {
        let cells = masses.iter().map(|m| {
            result(r, name, *m)
                .map(|s| at_rest_cell(&s.rest))
                .unwrap_or_default()
        });
        row(name, cells, 34);
    }
}

/// A run's figures at rest, for the tables: ±0.5 mm rest time, tip p-p, joint's distance from
/// its setpoint, voltage RMS [about its mean].
pub fn at_rest_cell(r: &TipRest) -> String {
    let o = |v: Option<f64>, k: f64, d: usize| v.map_or("-".into(), |v| format!("{:.d$}", v * k));
    format!(
        "{} / {} / {} / {} [{}]",
        r.rest_half_mm_s
            .map_or(">end".into(), |v| format!("{v:.2}")),
        o(r.tip_p2p_at_rest_m, 1e3, 2),
        o(r.joint_dev_at_rest_rad, 1e3, 2),
        o(r.voltage_rms_at_rest_v, 1e3, 0),
        o(r.voltage_ac_rms_at_rest_v, 1e3, 0),
    )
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
    row_with(label, 22, cells, width);
}

/// [`row`] with a label of `label_width` characters; every cell after a space.
fn row_with(label: &str, label_width: usize, cells: impl Iterator<Item = String>, width: usize) {
    print!("  {label:<label_width$}");
    for c in cells {
        print!(" {c:>width$}");
    }
    println!();
}

/// The masses of `--sweep-mass START:STOP:STEP` (g).
#[derive(Debug, Clone, PartialEq)]
pub struct MassSweepArg(pub Vec<f64>);

/// Parses `START:STOP:STEP` (g): 0 ≤ START ≤ STOP ≤ 2000, STEP > 0, at most 500 masses;
/// STOP is included when the steps land on it.
pub fn parse_mass_sweep(text: &str) -> Result<MassSweepArg, String> {
    let parts: Vec<&str> = text.split(':').collect();
    let [a, b, c] = parts.as_slice() else {
        return Err(format!(
            "--sweep-mass {text:?}: expected START:STOP:STEP in grams, e.g. 0:300:10"
        ));
    };
    let num = |name: &str, s: &str| {
        s.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("--sweep-mass {name} = {s:?}: expected a number of grams"))
    };
    let (start, stop, step) = (num("START", a)?, num("STOP", b)?, num("STEP", c)?);
    if !(0.0..=2000.0).contains(&start) || !(start..=2000.0).contains(&stop) {
        return Err(format!(
            "--sweep-mass {text:?}: expected 0 ≤ START ≤ STOP ≤ 2000 g"
        ));
    }
    if step <= 0.0 {
        return Err(format!("--sweep-mass STEP = {step}: expected a step > 0 g"));
    }
    let count = ((stop - start) / step + 1e-9).floor() as usize + 1;
    if count > 500 {
        return Err(format!(
            "--sweep-mass {text:?}: {count} masses; expected at most 500 (a larger STEP)"
        ));
    }
    Ok(MassSweepArg(
        (0..count).map(|i| start + i as f64 * step).collect(),
    ))
}

/// `rig experiment --sweep-mass`: the robustness map, as a table, JSON and a figure.
pub fn sweep(
    config: Option<&Path>,
    as_json: bool,
    plots: Option<&Path>,
    seed: u64,
    masses: &[f64],
) -> Result<()> {
    let cfg = RigConfig::load_or_default(config)?;
    let bar = runs_bar(as_json, "mass sweep")?;
    let started = std::time::Instant::now();
    let sweep = flexdamp_sim::experiment::sweep_mass(&cfg, masses, seed, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .map_err(|e| anyhow!("{e}"))?;
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();
    if let Some(dir) = plots {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow!("cannot create plot folder {}: {e}", dir.display()))?;
        crate::plots::sweep_figure(
            &dir.join("sweep_mass.png"),
            &sweep,
            cfg.experiment.duration_s,
        )?;
    }
    if as_json {
        let mut v = serde_json::to_value(&sweep)?;
        v["elapsed_s"] = json!(elapsed);
        v["seed"] = json!(seed);
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let names: Vec<&str> = std::iter::once("pd").chain(PRESETS).collect();
    println!("Tip settling time (s; '>' never settled in the record) and closed-loop spectral radius, by added mass");
    print!("  {:>8}", "mass (g)");
    for n in &names {
        print!("{:>22}", n);
    }
    println!();
    for &m in masses {
        print!("  {m:>8.1}");
        for n in &names {
            let cell = sweep
                .points
                .iter()
                .find(|p| p.controller == *n && p.added_mass_g == m)
                .map(|p| {
                    let s = p
                        .settling_s
                        .map_or(format!(">{:.1}", cfg.experiment.duration_s), |s| {
                            format!("{s:.2}")
                        });
                    match p.spectral_radius {
                        Some(r) => format!("{s} ρ {r:.5}"),
                        None => s,
                    }
                })
                .unwrap_or_default();
            print!("{cell:>22}");
        }
        println!();
    }
    println!();
    for e in &sweep.edges {
        match (e.unstable_from_g, e.max_spectral_radius) {
            (Some(m), _) => println!("  {:<10} unstable from {m} g", e.controller),
            (None, Some(r)) => println!(
                "  {:<10} stable over the sweep (largest ρ {r:.5})",
                e.controller
            ),
            (None, None) => println!(
                "  {:<10} no spectral radius (PD's law has no state-space form here; see its runs)",
                e.controller
            ),
        }
    }
    println!(
        "\n{} runs in {:.1} s (seed {seed})",
        sweep.points.len(),
        elapsed
    );
    if let Some(dir) = plots {
        println!("figure written to {}", dir.join("sweep_mass.png").display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mass_sweep_parses_inclusive_and_bad_ones_name_the_part() {
        assert_eq!(
            parse_mass_sweep("0:300:10").unwrap().0.len(),
            31,
            "0, 10, …, 300"
        );
        assert_eq!(parse_mass_sweep("50:50:5").unwrap().0, vec![50.0]);
        assert_eq!(
            parse_mass_sweep("0:25:10").unwrap().0,
            vec![0.0, 10.0, 20.0]
        );
        for (bad, needle) in [
            ("0:300", "START:STOP:STEP"),
            ("0:x:10", "STOP"),
            ("0:300:0", "STEP"),
            ("300:0:10", "START ≤ STOP"),
            ("-5:10:1", "START ≤ STOP"),
            ("0:2000:1", "at most 500"),
            ("0:NaN:1", "STOP"),
        ] {
            let e = parse_mass_sweep(bad).unwrap_err();
            assert!(e.contains(needle), "{bad}: {e}");
        }
    }
}
