//! The damping presets: the paper's designs and the tuned and robust ones, by name. One
//! place designs them, for the real-time estimator-proc, the supervisor's checks and the
//! offline experiment alike.

use crate::config::RigConfig;
use crate::synthesis::{
    h2_design, hinf_design, lqr_design, ControllerDesign, DesignSet, DesignSetError, DiscreteModel,
    HinfReport,
};

/// The damping presets, in the order the experiment reports them.
pub const PRESETS: [&str; 5] = [
    "lqr-paper",
    "h2-paper",
    "lqr-tuned",
    "h2-tuned",
    "hinf-robust",
];

/// The design of a preset: the paper's weights on the nominal one-mode model (`*-paper`, from
/// `[model]`, `[lqr]`, `[h2]`), the tuned weights on the tuned design model (`[tuned]`), or
/// the robust H∞ design on the tuned modes and weights with the added mass as an uncertainty
/// (`hinf-robust`, `[tuned.hinf]`).
pub fn preset_design(cfg: &RigConfig, name: &str) -> Result<ControllerDesign, DesignSetError> {
    preset_design_for_payload(cfg, name, 0.0)
}

/// [`preset_design`] for a payload: the tuned presets' design model carries `added_mass_g`
/// at `truth.added_mass_position`, where the rig's payloads are attached (payload
/// scheduling, issue 17). The paper's presets and `hinf-robust` have no payload to take:
/// asked for one, they are refused by name.
pub fn preset_design_for_payload(
    cfg: &RigConfig,
    name: &str,
    added_mass_g: f64,
) -> Result<ControllerDesign, DesignSetError> {
    if !(added_mass_g.is_finite() && added_mass_g >= 0.0) {
        return Err(DesignSetError::Config(
            crate::config::ConfigError::Invalid {
                key: "added_mass_g".into(),
                value: added_mass_g.to_string(),
                expected: "a finite mass ≥ 0 g".into(),
            },
        ));
    }
    if added_mass_g > 0.0 && !matches!(name, "lqr-tuned" | "h2-tuned") {
        return Err(DesignSetError::Config(
            crate::config::ConfigError::Invalid {
                key: "controller".into(),
                value: name.into(),
                expected: "lqr-tuned or h2-tuned: the presets designed for a payload".into(),
            },
        ));
    }
    let stage = |stage| move |cause| DesignSetError::Design { stage, cause };
    let mut d = match name {
        "lqr-paper" => DesignSet::new(cfg)?.lqr,
        "h2-paper" => DesignSet::new(cfg)?.h2,
        "hinf-robust" => hinf_robust(cfg)?.0,
        "lqr-tuned" | "h2-tuned" => {
            let mut c = cfg.clone();
            c.model.modes = cfg.tuned.modes;
            c.model.tip_mass_kg = cfg.tuned.tip_mass_kg;
            c.lqr = cfg.tuned.lqr.clone();
            c.h2 = cfg.tuned.h2.clone();
            let model = crate::physical::PhysicalModel::with_masses(
                &c,
                c.model.modes,
                &[
                    crate::physical::PointMass {
                        mass_kg: c.model.tip_mass_kg,
                        position: 1.0,
                    },
                    crate::physical::PointMass {
                        mass_kg: added_mass_g * 1e-3,
                        position: cfg.truth.added_mass_position,
                    },
                ],
            )?;
            let ss = model.state_space();
            let dm = DiscreteModel::from_continuous(&ss, 1.0 / c.model.sample_rate_hz)
                .map_err(stage("discretization"))?;
            if name == "lqr-tuned" {
                lqr_design(&c, &dm).map_err(stage("LQR design"))?
            } else {
                h2_design(&c, &model, &ss, &dm).map_err(stage("H2 design"))?
            }
        }
        other => {
            return Err(DesignSetError::Config(
                crate::config::ConfigError::Invalid {
                    key: "controller".into(),
                    value: other.into(),
                    expected: format!("pd or one of {}", PRESETS.join(", ")),
                },
            ))
        }
    };
    d.name = name.to_string();
    Ok(d)
}

/// The `hinf-robust` preset and its synthesis figures: [`hinf_design`] on the tuned design
/// model's modes and H2 criterion (`tuned.modes`, `tuned.h2`) with `[tuned.hinf]`.
pub fn hinf_robust(cfg: &RigConfig) -> Result<(ControllerDesign, HinfReport), DesignSetError> {
    let mut c = cfg.clone();
    c.model.modes = cfg.tuned.modes;
    c.h2 = cfg.tuned.h2.clone();
    let (mut d, r) = hinf_design(&c)?;
    d.name = "hinf-robust".into();
    Ok((d, r))
}

/// A damping preset, by name: what the deployment file, the operator and estimator-proc's
/// `--controller` say.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// `lqr-paper`: LQR + Kalman with the paper's weights (Section 4.2) on the paper's design model.
    LqrPaper,
    /// `h2-paper`: H2 with the paper's weights (Section 4.3) on the paper's design model.
    H2Paper,
    /// `lqr-tuned`: LQR + Kalman with the tuned weights on the tuned design model (`[tuned]`).
    LqrTuned,
    /// `h2-tuned`: H2 with the tuned weights on the tuned design model (`[tuned]`).
    H2Tuned,
    /// `hinf-robust`: discrete H∞ with the 0–100 g payload as an uncertainty (`[tuned.hinf]`).
    HinfRobust,
}

impl Preset {
    /// In the order the experiment reports them ([`PRESETS`]).
    pub const ALL: [Preset; 5] = [
        Preset::LqrPaper,
        Preset::H2Paper,
        Preset::LqrTuned,
        Preset::H2Tuned,
        Preset::HinfRobust,
    ];

    /// Its name, as in [`PRESETS`].
    pub fn name(self) -> &'static str {
        PRESETS[self as usize]
    }

    /// The preset of that name, or an error that lists the names.
    pub fn from_name(key: &str, name: &str) -> Result<Self, crate::config::ConfigError> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| crate::config::ConfigError::Invalid {
                key: key.into(),
                value: name.into(),
                expected: format!("one of {}", PRESETS.join(", ")),
            })
    }

    /// Whether its design model takes a payload (payload scheduling).
    pub fn takes_payload(self) -> bool {
        matches!(self, Preset::LqrTuned | Preset::H2Tuned)
    }

    /// Its design for the bare beam.
    pub fn design(self, cfg: &RigConfig) -> Result<ControllerDesign, DesignSetError> {
        preset_design(cfg, self.name())
    }
}

/// The controller an estimator-proc instance runs: PD alone, a preset, or a design file. It
/// travels typed from the deployment file and the operator's request to the process's
/// arguments ([`Controller::args`]), and is never read back from them.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Controller {
    /// The PD joint controller alone (no damping design).
    Pd,
    /// An embedded preset, designed from the rig's configuration at start-up.
    Preset(Preset),
    /// A design file written by `rig design --out FILE`.
    Design(std::path::PathBuf),
}

impl Controller {
    /// `pd` or a preset's name (`key` names the field in an error).
    pub fn from_name(key: &str, name: &str) -> Result<Self, crate::config::ConfigError> {
        if name == "pd" {
            return Ok(Controller::Pd);
        }
        Preset::from_name(key, name)
            .map(Controller::Preset)
            .map_err(|_| crate::config::ConfigError::Invalid {
                key: key.into(),
                value: name.into(),
                expected: format!("pd or one of {}", PRESETS.join(", ")),
            })
    }

    /// Whether it damps (it has a design).
    pub fn has_design(&self) -> bool {
        !matches!(self, Controller::Pd)
    }

    /// Its design: none for PD, the preset's, or the file's.
    pub fn design(&self, cfg: &RigConfig) -> Result<Option<ControllerDesign>, ControllerLoadError> {
        match self {
            Controller::Pd => Ok(None),
            Controller::Preset(p) => Ok(Some(p.design(cfg)?)),
            Controller::Design(path) => Ok(Some(ControllerDesign::load(path)?)),
        }
    }

    /// estimator-proc's arguments that select it.
    pub fn args(&self) -> Vec<String> {
        match self {
            Controller::Pd => vec!["--controller".into(), "pd".into()],
            Controller::Preset(p) => vec!["--controller".into(), p.name().into()],
            Controller::Design(path) => vec!["--design".into(), path.display().to_string()],
        }
    }
}

impl std::fmt::Display for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Controller::Pd => f.write_str("pd"),
            Controller::Preset(p) => f.write_str(p.name()),
            Controller::Design(path) => write!(f, "design {}", path.display()),
        }
    }
}

/// Why a controller's design could not be had.
#[derive(Debug, thiserror::Error)]
pub enum ControllerLoadError {
    /// A preset's design failed on this configuration.
    #[error(transparent)]
    Preset(#[from] DesignSetError),
    /// A design file could not be read.
    #[error(transparent)]
    File(#[from] crate::synthesis::DesignFileError),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_named_once_and_controllers_parse_from_their_names() {
        for (p, name) in Preset::ALL.into_iter().zip(PRESETS) {
            assert_eq!(p.name(), name);
            assert_eq!(Preset::from_name("controller", name).unwrap(), p);
            assert_eq!(
                Controller::from_name("controller", name).unwrap(),
                Controller::Preset(p)
            );
        }
        assert_eq!(
            Controller::from_name("controller", "pd").unwrap(),
            Controller::Pd
        );
        let e = Controller::from_name("controller", "lqr")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("controller = lqr") && e.contains("pd or one of"),
            "{e}"
        );
        assert_eq!(
            Controller::Preset(Preset::H2Tuned).args(),
            ["--controller", "h2-tuned"]
        );
        assert!(!Controller::Pd.has_design());
        assert!(Preset::H2Tuned.takes_payload() && !Preset::HinfRobust.takes_payload());
    }
}
