//! The controllers a swap may install, judged before any process starts: the preset designs
//! (or the design file loads), the design runs on this loop (shapes, finite, sample rate),
//! and, where the deployment asks, it stabilizes the rig's model. No process, no IPC.

use crate::sup::procs::ControllerChoice;
use flexdamp_model::config::RigConfig;
use flexdamp_model::presets::{Controller, Preset};
use flexdamp_model::synthesis::{ControllerDesign, DiscreteModel};
use flexdamp_msg::operator::{ControllerRef, Refusal};
use std::path::Path;

/// The presets whose models stand for the rig when the running controller's model does not
/// have the new design's order (the H2 presets carry the full-order design model).
pub const REFERENCE_PRESETS: [Preset; 2] = [Preset::H2Tuned, Preset::H2Paper];

/// A move that goes nowhere: a controller is built with it only to see that it can be.
pub fn still_move() -> flexdamp_control::CubicMove {
    flexdamp_control::CubicMove {
        start_rad: 0.0,
        end_rad: 0.0,
        t0_s: 0.0,
        duration_s: 1.0,
    }
}

/// The model a controller's estimator runs on: its preset's or its design file's.
pub fn controller_model(cfg: &RigConfig, c: &ControllerChoice) -> Option<DiscreteModel> {
    c.controller.design(cfg).ok().flatten().map(|d| d.model)
}

/// Validates the controller of a swap request: the preset designs, or the design file loads,
/// and either runs on this loop; with `model_check`, the design closed around the model the
/// running controller `active` works on (proven on this rig), else around the rig's own model
/// of the design's order, must be stable. With neither model, the monitors judge it live.
pub fn swap_controller(
    cfg: &RigConfig,
    c: &ControllerRef,
    active: &ControllerChoice,
    model_check: bool,
) -> Result<ControllerChoice, Refusal> {
    let bad = |reason: String| Refusal::BadController {
        controller: c.to_string(),
        reason,
    };
    let (controller, design) = match c {
        ControllerRef::Preset(name) => {
            crate::sup::operator::swap_installs_damping(c)?;
            let p = Preset::from_name("controller", name).map_err(|e| bad(e.to_string()))?;
            let d = p.design(cfg).map_err(|e| bad(e.to_string()))?;
            (Controller::Preset(p), d)
        }
        ControllerRef::Design(path) => {
            let d = ControllerDesign::load(Path::new(path)).map_err(|e| bad(e.to_string()))?;
            (Controller::Design(path.into()), d)
        }
    };
    flexdamp_control::JointController::new(cfg, Some(&design), still_move())
        .map_err(|e| bad(e.to_string()))?;
    if model_check {
        let shape = design.model.ad.shape();
        let reference = controller_model(cfg, active)
            .filter(|m| m.ad.shape() == shape)
            .or_else(|| {
                REFERENCE_PRESETS
                    .iter()
                    .filter_map(|p| p.design(cfg).ok())
                    .map(|d| d.model)
                    .find(|m| m.ad.shape() == shape)
            });
        if let Some(rig) = reference {
            let rho = design.spectral_radius_on(&rig);
            crate::sup::operator::stabilizes_the_rig(&design.name, rho)?;
        }
    }
    Ok(ControllerChoice {
        controller,
        name: design.name.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pd() -> ControllerChoice {
        ControllerChoice::named(Controller::Pd)
    }

    #[test]
    fn a_preset_swap_is_validated_and_pd_is_refused() {
        let cfg = RigConfig::paper();
        let ok = swap_controller(
            &cfg,
            &ControllerRef::Preset("lqr-tuned".into()),
            &pd(),
            true,
        )
        .unwrap();
        assert_eq!(ok.controller, Controller::Preset(Preset::LqrTuned));
        assert!(ok.has_design());
        assert!(swap_controller(&cfg, &ControllerRef::Preset("pd".into()), &pd(), true).is_err());
        let missing = swap_controller(
            &cfg,
            &ControllerRef::Design("/nonexistent/design.bin".into()),
            &pd(),
            true,
        )
        .unwrap_err()
        .to_string();
        assert!(missing.contains("nonexistent"), "{missing}");
        assert!(controller_model(&cfg, &pd()).is_none());
        assert!(controller_model(&cfg, &ok).is_some());
    }
}
