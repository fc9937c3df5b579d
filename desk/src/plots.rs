//! PNG figures like the paper's Figures 8–15: tip displacement, wrist torque and voltage over
//! time, PD alone and a damping controller on one plot. The font is embedded (DejaVu Sans,
//! assets/DejaVuSans.LICENSE), so plots need nothing from the machine.

use anyhow::{anyhow, Result};
use flexdamp_model::config::RigConfig;
use flexdamp_model::presets::PRESETS;
use flexdamp_sim::experiment::{ExperimentReport, RunResult};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

pub(crate) fn register_font() -> Result<()> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| anyhow!("the embedded font could not be loaded"))
}

/// What every figure of a set shares: the y axes (the same across the set, so panels compare
/// by eye), the limits drawn, and when the move ends.
#[derive(Debug, Clone, Copy)]
pub struct FigureFrame {
    /// The tip deflection's axis (mm).
    pub tip_mm: (f64, f64),
    /// The tip accelerometer's axis (m/s²).
    pub tip_acc_m_s2: (f64, f64),
    /// The wrist torque's axis (N·m).
    pub torque_nm: (f64, f64),
    /// The voltage's axis (V).
    pub voltage_v: (f64, f64),
    /// The DAC's ± limit (V).
    pub voltage_limit_v: f64,
    /// The torque sensor's ± full scale (N·m).
    pub torque_range_nm: f64,
    /// The move's end, from its start (s).
    pub move_end_s: f64,
}

impl FigureFrame {
    /// Axes that hold every run of `runs` and the limits.
    pub fn for_runs(cfg: &RigConfig, runs: &[&RunResult]) -> Self {
        let tip: Vec<Vec<f64>> = runs
            .iter()
            .map(|r| r.trace.tip_deflection_m.iter().map(|x| x * 1e3).collect())
            .collect();
        let tip_refs: Vec<&[f64]> = tip.iter().map(Vec::as_slice).collect();
        let acc_refs: Vec<&[f64]> = runs
            .iter()
            .map(|r| r.trace.tip_acceleration_m_s2.as_slice())
            .collect();
        let lim = cfg.voltage_limit_v();
        let range_nm = cfg.torque_sensor.range_nm;
        FigureFrame {
            tip_mm: range(&tip_refs),
            tip_acc_m_s2: range(&acc_refs),
            torque_nm: (-1.08 * range_nm, 1.08 * range_nm),
            voltage_v: (-1.08 * lim, 1.08 * lim),
            voltage_limit_v: lim,
            torque_range_nm: range_nm,
            move_end_s: cfg.pd.move_duration_s,
        }
    }
}

/// Writes `pd_vs_<preset>_<mass>g.png` for every preset and payload, and `tip_<mass>g.png`
/// with every controller's tip displacement, one small panel each; all on the same axes.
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
    let all: Vec<&RunResult> = report.settling.iter().collect();
    let frame = FigureFrame::for_runs(cfg, &all);
    for &m in &cfg.experiment.added_masses_g {
        let Some(pd) = find("pd", m) else { continue };
        for p in PRESETS {
            if let Some(d) = find(p, m) {
                let path = dir.join(format!("pd_vs_{p}_{}g.png", m.round()));
                comparison(&path, pd, d, &frame)?;
            }
        }
        let runs: Vec<&RunResult> = PRESETS.iter().filter_map(|n| find(n, m)).collect();
        overview(
            &dir.join(format!("tip_{}g.png", m.round())),
            pd,
            &runs,
            m,
            &frame,
        )?;
        let every: Vec<&RunResult> = report
            .settling
            .iter()
            .filter(|r| r.added_mass_g == m)
            .collect();
        last_millimetres(&dir.join(format!("rest_{}g.png", m.round())), &every, m)?;
    }
    Ok(())
}

/// The last millimetres (issue 28): every run at one payload, PD alone and every preset and
/// variant, on one axis zoomed to ±2.5 mm with the ±2 mm band drawn, each run in a panel of
/// its own (the same axes), its rest times in its title.
fn last_millimetres(path: &Path, runs: &[&RunResult], mass_g: f64) -> Result<()> {
    if runs.is_empty() {
        return Ok(());
    }
    let cols = 3;
    let rows = runs.len().div_ceil(cols);
    figure(path, (1500, 60 + 230 * rows as u32), |root| {
        root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
        let root = root
            .titled(
                &format!(
                    "the last 2 mm, {mass_g} g added: the tip (mm), every controller on the same \
                     zoomed axis; rest within ±2 / ±1 / ±0.5 mm (s)"
                ),
                ("sans-serif", 20),
            )
            .map_err(|e| anyhow!("plot: {e}"))?;
        let cells = root.split_evenly((rows, cols));
        let o = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
        for (cell, r) in cells.iter().zip(runs) {
            let tip: Vec<f64> = r.trace.tip_deflection_m.iter().map(|x| x * 1e3).collect();
            let label = format!(
                "{}: {} / {} / {}",
                r.controller,
                o(r.rest.rest_s),
                o(r.rest.rest_1mm_s),
                o(r.rest.rest_half_mm_s)
            );
            let cell = cell
                .titled(&label, ("sans-serif", 15))
                .map_err(|e| anyhow!("plot: {e}"))?;
            panel(
                &cell,
                &[(&r.controller, &r.trace.t_s, &tip)],
                &PanelSpec {
                    ylabel: "tip (mm)",
                    y: (-2.5, 2.5),
                    bounds: Some((2.0, "±2 mm")),
                    marks: &[],
                    colors: &[1],
                    legend_px: 0,
                    gaps: &[],
                    gap_labels: false,
                },
            )?;
        }
        Ok(())
    })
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

/// One line of a panel: its name, its times (s) and its values.
type Panel<'a> = (&'a str, &'a [f64], &'a [f64]);

/// A stretch of a run no file holds (the recorder restarted): shaded on every panel, no line
/// drawn across it, labelled on the first.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// From the move's start (s).
    pub from_s: f64,
    /// To the move's start (s).
    pub to_s: f64,
    /// What happened there (the recorder's restart, and why), written on the first panel.
    pub label: String,
}

const COLORS: [RGBColor; 6] = [
    RGBColor(120, 120, 120),
    RGBColor(200, 40, 40),
    RGBColor(30, 90, 200),
    RGBColor(20, 140, 60),
    RGBColor(170, 40, 170),
    RGBColor(220, 130, 0),
];

/// What one panel draws besides its lines.
struct PanelSpec<'a> {
    ylabel: &'a str,
    y: (f64, f64),
    /// ± bounds drawn dashed: (value, label).
    bounds: Option<(f64, &'a str)>,
    /// Vertical markers: (time, label).
    marks: &'a [(f64, &'a str)],
    /// Colour index of each line.
    colors: &'a [usize],
    /// Width of the legend strip right of the plot (pixels); 0: no legend.
    legend_px: u32,
    /// Stretches with no data, shaded.
    gaps: &'a [Gap],
    /// Whether the gaps are labelled here.
    gap_labels: bool,
}

/// The runs of consecutive points of a line that no gap separates; a value that is not finite
/// (a sample no DAC write answered in the recording) is no point, and breaks the line too.
fn segments<'a>(t: &'a [f64], y: &'a [f64], gaps: &[Gap]) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    let mut prev: Option<f64> = None;
    for (&x, &v) in t.iter().zip(y) {
        let split = match prev {
            Some(p) => gaps.iter().any(|g| p <= g.from_s && x >= g.to_s),
            None => false,
        };
        if (split || !v.is_finite()) && out.last().is_some_and(|l| !l.is_empty()) {
            out.push(Vec::new());
        }
        prev = Some(x);
        if v.is_finite() {
            if let Some(last) = out.last_mut() {
                last.push((x, v));
            }
        }
    }
    out
}

fn panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    lines: &[Panel],
    spec: &PanelSpec,
) -> Result<()> {
    let e = |x: &dyn std::fmt::Display| anyhow!("plot: {x}");
    let (w, _) = area.dim_in_pixel();
    let (plot, legend) = area.split_horizontally(w.saturating_sub(spec.legend_px));
    let t_end = lines
        .iter()
        .filter_map(|(_, t, _)| t.last().copied())
        .fold(f64::NAN, f64::max);
    let t_end = if t_end.is_finite() && t_end > 0.0 {
        t_end
    } else {
        1.0
    };
    let (lo, hi) = spec.y;
    let mut chart = ChartBuilder::on(&plot)
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("time from the move's start (s)")
        .y_desc(spec.ylabel)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|x| e(&x))?;
    if let Some((b, label)) = spec.bounds {
        for v in [b, -b] {
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.0, v), (t_end, v)],
                    6,
                    4,
                    BLACK.mix(0.5).stroke_width(1),
                ))
                .map_err(|x| e(&x))?;
        }
        chart
            .draw_series(std::iter::once(Text::new(
                label.to_string(),
                (t_end * 0.995, b),
                ("sans-serif", 13)
                    .into_font()
                    .color(&BLACK.mix(0.7))
                    .pos(Pos::new(HPos::Right, VPos::Bottom)),
            )))
            .map_err(|x| e(&x))?;
    }
    for (x, label) in spec.marks {
        chart
            .draw_series(DashedLineSeries::new(
                [(*x, lo), (*x, hi)],
                3,
                3,
                BLACK.mix(0.45).stroke_width(1),
            ))
            .map_err(|x| e(&x))?;
        chart
            .draw_series(std::iter::once(Text::new(
                label.to_string(),
                (*x, hi),
                ("sans-serif", 12)
                    .into_font()
                    .color(&BLACK.mix(0.7))
                    .pos(Pos::new(HPos::Left, VPos::Top)),
            )))
            .map_err(|x| e(&x))?;
    }
    for g in spec.gaps {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(g.from_s, lo), (g.to_s, hi)],
                RGBColor(230, 160, 30).mix(0.25).filled(),
            )))
            .map_err(|x| e(&x))?;
        if spec.gap_labels {
            chart
                .draw_series(std::iter::once(Text::new(
                    g.label.clone(),
                    (g.to_s, lo + 0.04 * (hi - lo)),
                    ("sans-serif", 13)
                        .into_font()
                        .color(&RGBColor(150, 90, 0))
                        .pos(Pos::new(HPos::Left, VPos::Bottom)),
                )))
                .map_err(|x| e(&x))?;
        }
    }
    for (i, (_, t, y)) in lines.iter().enumerate() {
        let c = COLORS[spec.colors.get(i).copied().unwrap_or(i) % COLORS.len()];
        for seg in segments(t, y, spec.gaps) {
            chart
                .draw_series(LineSeries::new(seg, c.stroke_width(2)))
                .map_err(|x| e(&x))?;
        }
    }
    // The legend beside the plot, never over the data (the residual is at the right end).
    if spec.legend_px > 0 {
        for (i, (name, _, _)) in lines.iter().enumerate() {
            let c = COLORS[spec.colors.get(i).copied().unwrap_or(i) % COLORS.len()];
            let y = 24 + 22 * i as i32;
            legend
                .draw(&PathElement::new(vec![(6, y), (28, y)], c.stroke_width(3)))
                .map_err(|x| e(&x))?;
            legend
                .draw(&Text::new(
                    name.to_string(),
                    (34, y - 8),
                    ("sans-serif", 14),
                ))
                .map_err(|x| e(&x))?;
        }
    }
    Ok(())
}

/// The move's end and, when the run has one, the switch to damping.
fn marks(d: &RunResult, frame: &FigureFrame) -> Vec<(f64, &'static str)> {
    let mut m = vec![(frame.move_end_s, "move ends")];
    if let Some(i) = d.trace.damping.iter().position(|on| *on) {
        let t = d.trace.t_s[i];
        if (t - frame.move_end_s).abs() > 0.02 {
            m.push((t, "damping on"));
        } else {
            m[0] = (frame.move_end_s, "move ends, damping on");
        }
    }
    m
}

/// One comparison figure (tip displacement, the tip accelerometer, wrist torque, voltage): `d`
/// beside the PD-alone run, on the axes of `frame`; each drawn over its own times, the
/// stretches of `gaps` (where `d`'s recording has no data) shaded and labelled.
pub fn comparison_figure(
    path: &Path,
    pd: &RunResult,
    d: &RunResult,
    frame: &FigureFrame,
    gaps: &[Gap],
) -> Result<()> {
    register_font()?;
    comparison_with(path, pd, d, frame, gaps)
}

fn comparison(path: &Path, pd: &RunResult, d: &RunResult, frame: &FigureFrame) -> Result<()> {
    comparison_with(path, pd, d, frame, &[])
}

fn comparison_with(
    path: &Path,
    pd: &RunResult,
    d: &RunResult,
    frame: &FigureFrame,
    gaps: &[Gap],
) -> Result<()> {
    figure(path, (1100, 1150), |root| {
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
        let areas = root.split_evenly((4, 1));
        let mm = |v: &[f64]| v.iter().map(|x| x * 1e3).collect::<Vec<_>>();
        let (tip_pd, tip_d) = (
            mm(&pd.trace.tip_deflection_m),
            mm(&d.trace.tip_deflection_m),
        );
        let marks = marks(d, frame);
        let colors = [0, 1];
        let v_label = format!("±{:.2} V DAC limit", frame.voltage_limit_v);
        let tau_label = format!("±{:.2} N·m sensor range", frame.torque_range_nm);
        let name = d.controller.as_str();
        let (t_pd, t_d) = (pd.trace.t_s.as_slice(), d.trace.t_s.as_slice());
        let spec = |ylabel, y, bounds, first| PanelSpec {
            ylabel,
            y,
            bounds,
            marks: &marks,
            colors: &colors,
            legend_px: 190,
            gaps,
            gap_labels: first,
        };
        panel(
            &areas[0],
            &[("PD alone", t_pd, &tip_pd), (name, t_d, &tip_d)],
            &spec("tip displacement (mm)", frame.tip_mm, None, true),
        )?;
        // A recording made before the accelerometer was simulated has none: the panel stays
        // empty rather than the figure failing.
        let acc = |r: &RunResult| -> Vec<f64> {
            let a = &r.trace.tip_acceleration_m_s2;
            if a.len() >= r.trace.t_s.len() {
                a[..r.trace.t_s.len()].to_vec()
            } else {
                Vec::new()
            }
        };
        let (acc_pd, acc_d) = (acc(pd), acc(d));
        panel(
            &areas[1],
            &[("PD alone", t_pd, &acc_pd), (name, t_d, &acc_d)],
            &spec("tip acceleration (m/s²)", frame.tip_acc_m_s2, None, false),
        )?;
        panel(
            &areas[2],
            &[
                ("PD alone", t_pd, &pd.trace.wrist_torque_nm),
                (name, t_d, &d.trace.wrist_torque_nm),
            ],
            &spec(
                "wrist torque (N·m)",
                frame.torque_nm,
                Some((frame.torque_range_nm, tau_label.as_str())),
                false,
            ),
        )?;
        panel(
            &areas[3],
            &[
                ("PD alone", t_pd, &pd.trace.voltage_v),
                (name, t_d, &d.trace.voltage_v),
            ],
            &spec(
                "voltage (V)",
                frame.voltage_v,
                Some((frame.voltage_limit_v, v_label.as_str())),
                false,
            ),
        )?;
        Ok(())
    })
}

/// Small multiples: one panel per controller, PD alone in grey behind it, all on one axis.
fn overview(
    path: &Path,
    pd: &RunResult,
    runs: &[&RunResult],
    mass_g: f64,
    frame: &FigureFrame,
) -> Result<()> {
    if runs.is_empty() {
        return Ok(());
    }
    let cols = 2;
    let rows = runs.len().div_ceil(cols);
    figure(path, (1100, 60 + 280 * rows as u32), |root| {
        root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
        let root = root
            .titled(
                &format!(
                    "tip displacement, {mass_g} g added: each controller beside PD alone ({})",
                    fmt(pd)
                ),
                ("sans-serif", 20),
            )
            .map_err(|e| anyhow!("plot: {e}"))?;
        let cells = root.split_evenly((rows, cols));
        for (cell, r) in cells.iter().zip(runs) {
            let n = pd.trace.t_s.len().min(r.trace.t_s.len());
            let mm = |v: &[f64]| v[..n].iter().map(|x| x * 1e3).collect::<Vec<_>>();
            let (tip_pd, tip_r) = (
                mm(&pd.trace.tip_deflection_m),
                mm(&r.trace.tip_deflection_m),
            );
            let label = format!("{} ({})", r.controller, fmt(r));
            let marks = marks(r, frame);
            let cell = cell
                .titled(&label, ("sans-serif", 16))
                .map_err(|e| anyhow!("plot: {e}"))?;
            let t = &pd.trace.t_s[..n];
            panel(
                &cell,
                &[("PD alone", t, &tip_pd), (&r.controller, t, &tip_r)],
                &PanelSpec {
                    ylabel: "tip (mm)",
                    y: frame.tip_mm,
                    bounds: None,
                    marks: &marks,
                    colors: &[0, 1],
                    legend_px: 0,
                    gaps: &[],
                    gap_labels: false,
                },
            )?;
        }
        Ok(())
    })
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
    figure(path, (1000, 800), |root| {
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let root = root
            .titled(
                "robustness to the payload: settling and stability",
                ("sans-serif", 20),
            )
            .map_err(|x| e(&x))?;
        let (top, bottom) = root.split_vertically(430);
        let names: Vec<&str> = std::iter::once("pd").chain(PRESETS).collect();
        let colors = COLORS;
        let series =
            |name: &str, f: &dyn Fn(&flexdamp_sim::experiment::SweepPoint) -> Option<f64>| {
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
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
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
        Ok(())
    })
}

/// Draws a figure of `size` pixels into memory and writes it to `path` as a PNG. The
/// encoding is the `png` crate's, not plotters' `image` encoder: the figures need nothing
/// else of `image`, whose codecs were the largest part of this crate's build.
pub(crate) fn figure(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        draw(&root)?;
        root.present().map_err(|e| anyhow!("plot: {e}"))?;
    }
    let file =
        std::fs::File::create(path).map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    let mut png = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    png.set_color(png::ColorType::Rgb);
    png.set_depth(png::BitDepth::Eight);
    png.write_header()
        .and_then(|mut w| {
            w.write_image_data(&rgb)?;
            // The closing chunk and the flush, whose errors a drop would swallow.
            w.finish()
        })
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))
}
