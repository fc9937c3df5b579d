//! `rig config` and `rig design`.

use anyhow::Result;
use flexdamp_design::eigenvalues;
use flexdamp_model::config::RigConfig;
use flexdamp_model::synthesis::{ControllerDesign, DesignSet};
use nalgebra::DMatrix;
use serde_json::json;
use std::path::Path;

/// `rig config`: prints the configuration (the default, or `path` laid over it) as TOML.
pub fn config(path: Option<&Path>) -> Result<()> {
    let cfg = RigConfig::load_or_default(path)?;
    print!("{}", cfg.to_toml());
    Ok(())
}

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect()
}

fn fmt_matrix(m: &DMatrix<f64>, indent: &str) -> String {
    let mut s = String::new();
    for i in 0..m.nrows() {
        s.push_str(indent);
        s.push('[');
        for j in 0..m.ncols() {
            s.push_str(&format!(" {:>13.6e}", m[(i, j)]));
        }
        s.push_str(" ]\n");
    }
    s
}

fn fmt_poles(p: &[(f64, f64)]) -> String {
    p.iter()
        .map(|(re, im)| {
            if im.abs() < 1e-12 {
                format!("{re:.6}")
            } else {
                format!("{re:.6}{im:+.6}i")
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// `rig design`: the model, its discretization and the designs of the configuration, with
/// Table 5 and each design's closed loop (as JSON with `as_json`).
pub fn design(path: Option<&Path>, as_json: bool) -> Result<()> {
    let cfg = RigConfig::load_or_default(path)?;
    let set = DesignSet::new(&cfg)?;
    let open_loop: Vec<(f64, f64)> = eigenvalues(&set.continuous.a)?
        .iter()
        .map(|c| (c.re, c.im))
        .collect();
    let designs: Vec<(&ControllerDesign, _)> = [&set.lqr, &set.h2]
        .into_iter()
        .map(|d| d.report(&set.plant).map(|r| (d, r)))
        .collect::<Result<_, _>>()?;
    let (_, hinf) = flexdamp_model::presets::hinf_robust(&cfg)?;
    let hc = &cfg.tuned.hinf;
    // Small gain: stable for |δ| < 1/‖T_ΔΔ‖∞, i.e. masses m₀ ± m_Δ/‖T_ΔΔ‖∞.
    let reach_g = hc.mass_radius_g / hinf.uncertainty_gain;
    let guaranteed_g = [
        (hc.mass_center_g - reach_g).max(0.0),
        hc.mass_center_g + reach_g,
    ];
    let m = &set.model;
    if as_json {
        let per: serde_json::Map<String, serde_json::Value> = designs
            .iter()
            .map(|(d, r)| {
                (
                    d.name.clone(),
                    json!({
                        "K": rows(&d.k),
                        "L": rows(&d.l),
                        "closed_loop_spectral_radius": r.closed_loop_spectral_radius,
                        "closed_loop_poles": r.closed_loop_poles,
                        "estimator_poles": r.estimator_poles,
                        "h2_norm": r.h2_norm,
                    }),
                )
            })
            .collect();
        let out = json!({
            "clamped_frequencies_hz": clamped_table(&cfg),
            "youngs_modulus_pa": m.youngs_modulus_pa,
            "modes": m.modes,
            "tip_mass_kg": m.tip_mass_kg,
            "locked_joint_frequencies_hz": m.locked_joint_frequencies_hz(),
            "open_loop_poles": open_loop,
            "sample_rate_hz": cfg.model.sample_rate_hz,
            "discrete": {
                "Ad": rows(&set.discrete.ad),
                "Bd": rows(&set.discrete.bd),
                "C": rows(&set.discrete.c),
                "D": rows(&set.discrete.d),
            },
            "designs": per,
            "lqr": per.get("lqr"),
            "h2": per.get("h2"),
            "hinf_robust": {
                "gamma_opt": hinf.gamma_opt,
                "gamma": hinf.gamma,
                "closed_loop_hinf_norm": hinf.closed_loop_norm,
                "uncertainty_gain": hinf.uncertainty_gain,
                "guaranteed_added_mass_g": guaranteed_g,
            },
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    let paper = [2.912, 18.249, 51.097, 100.130];
    println!("Beam: clamped-free natural frequencies (Table 5)");
    println!(
        "  Young's modulus chosen from the first mode: E = {:.4} GPa",
        m.youngs_modulus_pa / 1e9
    );
    for (i, f) in clamped_table(&cfg).iter().enumerate() {
        let p = paper
            .get(i)
            .map(|p| format!("paper {p:>8.3} Hz  ({:+.3} %)", (f - p) / p * 100.0))
            .unwrap_or_default();
        println!("  mode {}: {:>9.3} Hz   {}", i + 1, f, p);
    }
    println!(
        "\nDesign model: {} mode(s), tip mass {} kg; joint-locked frequencies {} Hz",
        m.modes,
        m.tip_mass_kg,
        m.locked_joint_frequencies_hz()
            .iter()
            .map(|f| format!("{f:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "  open-loop poles (continuous, 1/s): {}",
        fmt_poles(&open_loop)
    );
    println!(
        "\nDiscretized (ZOH) at {} Hz, x = [θ, q, θ̇, q̇], u = DAC volts, y = [θ rad, τ N·m]",
        cfg.model.sample_rate_hz
    );
    print!("  A_d =\n{}", fmt_matrix(&set.discrete.ad, "    "));
    print!("  B_d =\n{}", fmt_matrix(&set.discrete.bd, "    "));
    print!("  C =\n{}", fmt_matrix(&set.discrete.c, "    "));
    print!("  D =\n{}", fmt_matrix(&set.discrete.d, "    "));
    for (d, r) in &designs {
        println!(
            "\n{} design (u = −K x̂, current estimator L)",
            d.name.to_uppercase()
        );
        print!("  K =\n{}", fmt_matrix(&d.k, "    "));
        print!("  L =\n{}", fmt_matrix(&d.l, "    "));
        println!("  closed-loop poles: {}", fmt_poles(&r.closed_loop_poles));
        println!(
            "  closed-loop spectral radius: {:.6}",
            r.closed_loop_spectral_radius
        );
        println!(
            "  estimator poles (A − L C A): {}",
            fmt_poles(&r.estimator_poles)
        );
        println!(
            "  closed-loop H2 norm on the H2 weights' plant: {:.6e}",
            r.h2_norm
        );
    }
    println!(
        "\nH∞ robust preset (hinf-robust: tuned model, {} ± {} g at {:.2} L as the uncertainty)",
        hc.mass_center_g, hc.mass_radius_g, cfg.truth.added_mass_position
    );
    println!(
        "  optimal γ {:.6e}; designed at γ {:.6e} ({}×); closed-loop ‖T_zw‖∞ {:.6e}",
        hinf.gamma_opt, hinf.gamma, hc.gamma_backoff, hinf.closed_loop_norm
    );
    println!(
        "  uncertainty loop ‖T_ΔΔ‖∞ = {:.4}: stability guaranteed for added masses {:.0}–{:.0} g",
        hinf.uncertainty_gain, guaranteed_g[0], guaranteed_g[1]
    );
    Ok(())
}

/// The bare beam's first four clamped-free frequencies (Table 5), whatever the design modes.
fn clamped_table(cfg: &RigConfig) -> Vec<f64> {
    flexdamp_model::physical::PhysicalModel::new(cfg, 4.max(cfg.model.modes), 0.0)
        .map(|m| m.clamped_frequencies_hz)
        .unwrap_or_default()
}

/// `rig design --out FILE --preset NAME`: the preset's design, validated as estimator-proc
/// will validate it, written as bincode.
pub fn write_design(path: Option<&Path>, preset: &str, out: &Path) -> Result<()> {
    let cfg = RigConfig::load_or_default(path)?;
    let design = flexdamp_model::presets::preset_design(&cfg, preset)?;
    flexdamp_control::DampingController::new(&design)?;
    design.save(out)?;
    println!(
        "wrote design {} ({} states) to {}",
        design.name,
        design.model.ad.nrows(),
        out.display()
    );
    Ok(())
}
