//! PNG figures like the paper's Figures 8–15: tip displacement, wrist torque and voltage over
//! time, PD alone and a damping controller on one plot. The font is embedded (DejaVu Sans,
//! assets/DejaVuSans.LICENSE), so plots need nothing from the machine.

use anyhow::{anyhow, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_sim::experiment::{ExperimentReport, RunResult, PRESETS};
use plotters::prelude::*;
use std::path::Path;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn register_font() -> Result<()> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| anyhow!("the embedded font could not be loaded"))
}

/// Writes `pd_vs_<preset>_<mass>g.png` for every preset and payload, and `tip_<mass>g.png`
/// with every controller's tip displacement.
pub fn experiment_figures(cfg: &RigConfig, report: &ExperimentReport, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)
        .map_err(|e| anyhow!("cannot create plot folder {}: {e}", dir.display()))?;
    register_font()?;
    let find = |name: &str, m: f64| {
        report
            .settling
            .iter()
            .find(|r| r.controller == name && r.added_mass_g == m)
    };
    for &m in &cfg.experiment.added_masses_g {
        let Some(pd) = find("pd", m) else { continue };
        for p in PRESETS {
            if let Some(d) = find(p, m) {
                let path = dir.join(format!("pd_vs_{p}_{}g.png", m.round()));
                comparison(&path, pd, d, cfg.voltage_limit_v())?;
            }
        }
        let runs: Vec<&RunResult> = std::iter::once("pd")
            .chain(PRESETS)
            .filter_map(|n| find(n, m))
            .collect();
        overview(&dir.join(format!("tip_{}g.png", m.round())), &runs, m)?;
    }
    Ok(())
}

fn range(series: &[&[f64]]) -> (f64, f64) {
    let (lo, hi) = series
        .iter()
        .flat_map(|s| s.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return (-1.0, 1.0);
    }
    let pad = 0.08 * (hi - lo);
    (lo - pad, hi + pad)
}

type Panel<'a> = (&'a str, &'a [f64]);

fn panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    t: &[f64],
    ylabel: &str,
    lines: &[Panel],
    limit: Option<f64>,
) -> Result<()> {
    let ys: Vec<&[f64]> = lines.iter().map(|l| l.1).collect();
    let (lo, hi) = range(&ys);
    let (lo, hi) = match limit {
        Some(l) => (lo.min(-l * 1.05), hi.max(l * 1.05)),
        None => (lo, hi),
    };
    let t_end = t.last().copied().unwrap_or(1.0);
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(|e| anyhow!("plot: {e}"))?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(ylabel)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("plot: {e}"))?;
    let colors = [
        RGBColor(120, 120, 120),
        RGBColor(200, 40, 40),
        BLUE,
        GREEN,
        MAGENTA,
    ];
    for (i, (name, y)) in lines.iter().enumerate() {
        let c = colors[i % colors.len()];
        chart
            .draw_series(LineSeries::new(
                t.iter().copied().zip(y.iter().copied()),
                c.stroke_width(2),
            ))
            .map_err(|e| anyhow!("plot: {e}"))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    if let Some(l) = limit {
        for v in [l, -l] {
            chart
                .draw_series(LineSeries::new([(0.0, v), (t_end, v)], BLACK.mix(0.3)))
                .map_err(|e| anyhow!("plot: {e}"))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("plot: {e}"))?;
    Ok(())
}

/// One comparison figure (tip, wrist torque, voltage): `d` beside the PD-alone run.
pub fn comparison_figure(path: &Path, pd: &RunResult, d: &RunResult, limit_v: f64) -> Result<()> {
    register_font()?;
    comparison(path, pd, d, limit_v)
}

fn comparison(path: &Path, pd: &RunResult, d: &RunResult, limit_v: f64) -> Result<()> {
    let root = BitMapBackend::new(path, (1000, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
    let title = format!(
        "{} vs PD alone, {} g added  (settling: {} {}, PD {})",
        d.controller,
        d.added_mass_g,
        d.controller,
        fmt(d),
        fmt(pd)
    );
    let root = root
        .titled(&title, ("sans-serif", 20))
        .map_err(|e| anyhow!("plot: {e}"))?;
    let areas = root.split_evenly((3, 1));
    let n = pd.trace.t_s.len().min(d.trace.t_s.len());
    let t = &pd.trace.t_s[..n];
    let mm = |v: &[f64]| v[..n].iter().map(|x| x * 1e3).collect::<Vec<_>>();
    let (tip_pd, tip_d) = (
        mm(&pd.trace.tip_deflection_m),
        mm(&d.trace.tip_deflection_m),
    );
    panel(
        &areas[0],
        t,
        "tip displacement (mm)",
        &[("PD alone", &tip_pd), (&d.controller, &tip_d)],
        None,
    )?;
    panel(
        &areas[1],
        t,
        "wrist torque (N·m)",
        &[
            ("PD alone", &pd.trace.wrist_torque_nm[..n]),
            (&d.controller, &d.trace.wrist_torque_nm[..n]),
        ],
        None,
    )?;
    panel(
        &areas[2],
        t,
        "voltage (V)",
        &[
            ("PD alone", &pd.trace.voltage_v[..n]),
            (&d.controller, &d.trace.voltage_v[..n]),
        ],
        Some(limit_v),
    )?;
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    Ok(())
}

fn overview(path: &Path, runs: &[&RunResult], mass_g: f64) -> Result<()> {
    let Some(first) = runs.first() else {
        return Ok(());
    };
    let root = BitMapBackend::new(path, (1000, 450)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
    let root = root
        .titled(
            &format!("tip displacement, {mass_g} g added"),
            ("sans-serif", 20),
        )
        .map_err(|e| anyhow!("plot: {e}"))?;
    let n = runs.iter().map(|r| r.trace.t_s.len()).min().unwrap_or(0);
    let series: Vec<(String, Vec<f64>)> = runs
        .iter()
        .map(|r| {
            (
                format!("{} ({})", r.controller, fmt(r)),
                r.trace.tip_deflection_m[..n]
                    .iter()
                    .map(|x| x * 1e3)
                    .collect(),
            )
        })
        .collect();
    let lines: Vec<Panel> = series
        .iter()
        .map(|(n, y)| (n.as_str(), y.as_slice()))
        .collect();
    panel(
        &root,
        &first.trace.t_s[..n],
        "tip displacement (mm)",
        &lines,
        None,
    )?;
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    Ok(())
}

fn fmt(r: &RunResult) -> String {
    match r.settling {
        Some(s) if s.settled => format!("{:.2} s", s.seconds),
        Some(s) => format!(">{:.1} s", s.seconds),
        None => "-".into(),
    }
}

/// `sweep_mass.png`: the robustness map. Top, the tip's settling time against added mass, one
/// line per controller (a run that never settled is drawn at the record's length, hollow);
/// bottom, each design's closed-loop spectral radius on the physical model at that payload,
/// with the stability limit ρ = 1.
pub fn sweep_figure(
    path: &Path,
    sweep: &flexdamp_sim::experiment::MassSweep,
    record_s: f64,
) -> Result<()> {
    register_font()?;
    let e = |e: &dyn std::fmt::Display| anyhow!("plot: {e}");
    let masses = &sweep.added_masses_g;
    let (m0, m1) = (
        masses.first().copied().unwrap_or(0.0),
        masses
            .last()
            .copied()
            .unwrap_or(1.0)
            .max(masses.first().copied().unwrap_or(0.0) + 1.0),
    );
    let root = BitMapBackend::new(path, (1000, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let root = root
        .titled(
            "robustness to the payload: settling and stability",
            ("sans-serif", 20),
        )
        .map_err(|x| e(&x))?;
    let (top, bottom) = root.split_vertically(430);
    let names: Vec<&str> = std::iter::once("pd").chain(PRESETS).collect();
    let colors = [
        RGBColor(120, 120, 120),
        RGBColor(200, 40, 40),
        BLUE,
        GREEN,
        MAGENTA,
    ];
    let series = |name: &str, f: &dyn Fn(&flexdamp_sim::experiment::SweepPoint) -> Option<f64>| {
        sweep
            .points
            .iter()
            .filter(|p| p.controller == name)
            .filter_map(|p| f(p).map(|y| (p.added_mass_g, y)))
            .collect::<Vec<_>>()
    };
    let mut chart = ChartBuilder::on(&top)
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(m0..m1, 0.0..record_s * 1.05)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("added mass (g)")
        .y_desc("tip settling time (s)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|x| e(&x))?;
    for (i, name) in names.iter().enumerate() {
        let c = colors[i % colors.len()];
        let pts = series(name, &|p| Some(p.settling_s.unwrap_or(record_s)));
        chart
            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
            .map_err(|x| e(&x))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
        let unsettled = series(name, &|p| p.settling_s.is_none().then_some(record_s));
        chart
            .draw_series(
                unsettled
                    .into_iter()
                    .map(|xy| Circle::new(xy, 4, c.stroke_width(2))),
            )
            .map_err(|x| e(&x))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|x| e(&x))?;

    let rhos: Vec<f64> = sweep
        .points
        .iter()
        .filter_map(|p| p.spectral_radius)
        .collect();
    let lo = rhos.iter().copied().fold(1.0_f64, f64::min);
    let hi = rhos.iter().copied().fold(1.0_f64, f64::max);
    let pad = 0.1 * (hi - lo).max(1e-3);
    let mut chart = ChartBuilder::on(&bottom)
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(m0..m1, (lo - pad)..(hi + pad))
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("added mass (g)")
        .y_desc("closed-loop spectral radius")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|x| e(&x))?;
    chart
        .draw_series(LineSeries::new([(m0, 1.0), (m1, 1.0)], BLACK.mix(0.5)))
        .map_err(|x| e(&x))?;
    for (i, name) in names.iter().enumerate().skip(1) {
        let c = colors[i % colors.len()];
        chart
            .draw_series(LineSeries::new(
                series(name, &|p| p.spectral_radius),
                c.stroke_width(2),
            ))
            .map_err(|x| e(&x))?;
    }
    root.present()
        .map_err(|x| anyhow!("writing {}: {x}", path.display()))?;
    Ok(())
}
