//! The operator's requests, judged: what is refused and why, before anything is done. Pure:
//! the shell (`up.rs`) hands in what it knows and performs what is allowed.

use flexdamp_msg::operator::{ControllerRef, ProcessTarget, Refusal};
use flexdamp_msg::ProcessKind;

/// The largest strike `rig impulse` gives the simulated tip (N·s).
pub const MAX_IMPULSE_N_S: f64 = 1.0;

/// A strike of `v` N·s, or why not.
pub fn check_impulse(v: f64) -> Result<f64, Refusal> {
    if v.is_finite() && v.abs() <= MAX_IMPULSE_N_S {
        Ok(v)
    } else {
        Err(Refusal::ImpulseOutOfRange {
            impulse_n_s: v,
            max_n_s: MAX_IMPULSE_N_S,
        })
    }
}

/// The heaviest payload `rig payload` puts on the simulated beam (g).
pub const MAX_ADDED_MASS_G: f64 = 2000.0;

/// An added mass of `g` grams for the simulated rig, in kg, or why not.
pub fn check_payload(g: f64) -> Result<f64, Refusal> {
    if g.is_finite() && (0.0..=MAX_ADDED_MASS_G).contains(&g) {
        Ok(g * 1e-3)
    } else {
        Err(Refusal::PayloadOutOfRange {
            added_mass_g: g,
            max_g: MAX_ADDED_MASS_G,
        })
    }
}

/// What `rig inject` sends the simulated rig for a sensor fault: the command and what it
/// does, or why not. `range_nm` is the torque sensor's configured full scale: a bias beyond
/// it is no fault a sensor can have. `None` for a fault that is not the rig's (the
/// estimator's state).
pub fn sensor_fault(
    fault: &flexdamp_msg::operator::InjectedFault,
    range_nm: f64,
) -> Option<Result<(flexdamp_msg::SimCommandKind, f64, String), Refusal>> {
    use flexdamp_msg::operator::InjectedFault as F;
    use flexdamp_msg::SimCommandKind as K;
    Some(Ok(match *fault {
        F::TorqueSignFlip => (
            K::TorqueSignFlip,
            0.0,
            "the wrist-torque channel's sign flipped".to_string(),
        ),
        F::TorqueStuck => (
            K::TorqueStuck,
            0.0,
            "the wrist-torque reading stuck".to_string(),
        ),
        F::TorqueBias { nm } => {
            if !(nm.is_finite() && nm.abs() <= range_nm) {
                return Some(Err(Refusal::BiasOutOfRange {
                    bias_nm: nm,
                    range_nm,
                }));
            }
            (
                K::TorqueBias,
                nm,
                format!("a {nm:+} N·m bias on the wrist torque"),
            )
        }
        F::ClearSensor => (
            K::ClearSensorFaults,
            0.0,
            "the sensor faults cleared".to_string(),
        ),
        F::EstimatorState => return None,
    }))
}

/// One row of the process table as `rig kill` sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KillCandidate<'a> {
    /// The process's name.
    pub name: &'a str,
    /// estimator-proc's instance (others: 0).
    pub instance: u64,
    /// Has a live child.
    pub running: bool,
}

/// The row `rig kill` targets: the newest running row of that name; estimator-proc alone
/// means the active instance, `estimator-proc#N` instance N.
pub fn kill_target(
    target: &ProcessTarget,
    rows: &[KillCandidate],
    active_instance: u64,
) -> Result<usize, Refusal> {
    let instance = match (target.name.as_str(), target.instance) {
        (_, Some(n)) => Some(n),
        ("estimator-proc", None) => Some(active_instance),
        _ => None,
    };
    rows.iter()
        .rposition(|r| {
            r.name == target.name && r.running && instance.is_none_or(|i| r.instance == i)
        })
        .ok_or_else(|| Refusal::NoSuchProcess {
            target: target.to_string(),
            expected: ProcessKind::LAUNCH_ORDER
                .iter()
                .map(|k| k.name().to_string())
                .collect(),
        })
}

/// A swap is refused while another is in progress (`(id, to_instance)`).
pub fn no_swap_in_progress(in_progress: Option<(u64, u64)>) -> Result<(), Refusal> {
    match in_progress {
        Some((id, to_instance)) => Err(Refusal::SwapInProgress { id, to_instance }),
        None => Ok(()),
    }
}

/// A swap replaces a damping controller with another: pd has none to install.
pub fn swap_installs_damping(controller: &ControllerRef) -> Result<(), Refusal> {
    match controller {
        ControllerRef::Preset(n) if n == "pd" => Err(Refusal::SwapToPd),
        _ => Ok(()),
    }
}

/// A swap starts only from a running, ready active instance, with no takeover pending.
pub fn active_ready_for_swap(
    active_instance: u64,
    active_ready: bool,
    takeover_pending: bool,
) -> Result<(), Refusal> {
    if active_ready && !takeover_pending {
        Ok(())
    } else {
        Err(Refusal::ActiveNotReady {
            instance: active_instance,
        })
    }
}

/// Before a swap starts (`swap_model_check`): the new design, its estimator on its own model,
/// closed around the rig's model, must be stable (`rho` from
/// `ControllerDesign::spectral_radius_on`). A design made for another beam fails here, at
/// rest, where no live judge can tell: the running controller stays.
pub fn stabilizes_the_rig<E: std::fmt::Display>(
    name: &str,
    rho: Result<f64, E>,
) -> Result<(), Refusal> {
    match rho {
        Ok(r) if r.is_finite() && r < 1.0 => Ok(()),
        Ok(r) => Err(Refusal::DesignUnstable {
            name: name.to_string(),
            spectral_radius: r,
        }),
        Err(e) => Err(Refusal::DesignUncheckable {
            name: name.to_string(),
            reason: e.to_string(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_payload_outside_the_rigs_range_is_refused_with_its_value() {
        assert_eq!(check_payload(150.0), Ok(0.15));
        assert_eq!(check_payload(0.0), Ok(0.0));
        for g in [-1.0, 2000.5, f64::NAN, f64::INFINITY] {
            let e = check_payload(g).unwrap_err().to_string();
            assert!(
                e.contains(&format!("{g} g")) && e.contains("0 to 2000 g"),
                "{e}"
            );
        }
    }

    #[test]
    fn a_design_unstable_on_the_rigs_model_is_refused_with_its_radius() {
        assert_eq!(stabilizes_the_rig::<String>("h2", Ok(0.98)), Ok(()));
        let e = stabilizes_the_rig::<String>("wrong", Ok(1.01667))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"wrong\"") && e.contains("1.01667"), "{e}");
        assert!(stabilizes_the_rig::<String>("nan", Ok(f64::NAN)).is_err());
        let e = stabilizes_the_rig("x", Err("shapes differ"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("shapes differ"), "{e}");
    }

    fn rows() -> Vec<KillCandidate<'static>> {
        vec![
            KillCandidate {
                name: "rig-sim",
                instance: 0,
                running: true,
            },
            KillCandidate {
                name: "estimator-proc",
                instance: 7,
                running: true,
            },
            KillCandidate {
                name: "estimator-proc",
                instance: 8,
                running: true,
            },
            KillCandidate {
                name: "sensor-proc",
                instance: 0,
                running: false,
            },
        ]
    }

    #[test]
    fn kill_targets_the_active_estimator_a_named_instance_or_refuses() {
        let t = |s: &str| ProcessTarget::parse(s).unwrap();
        let r = rows();
        assert_eq!(kill_target(&t("estimator-proc"), &r, 7), Ok(1));
        assert_eq!(kill_target(&t("estimator-proc#8"), &r, 7), Ok(2));
        assert_eq!(kill_target(&t("rig-sim"), &r, 7), Ok(0));
        for bad in ["sensor-proc", "estimator-proc#9", "rocket"] {
            let e = kill_target(&t(bad), &r, 7).unwrap_err().to_string();
            assert!(e.contains("expected one of recorder, rig-sim"), "{e}");
        }
    }

    #[test]
    fn impulses_beyond_the_limit_or_not_finite_are_refused() {
        assert_eq!(check_impulse(0.05), Ok(0.05));
        assert_eq!(check_impulse(-1.0), Ok(-1.0));
        for v in [1.01, f64::NAN, f64::INFINITY] {
            assert!(check_impulse(v).unwrap_err().to_string().contains("±1 N·s"));
        }
    }

    #[test]
    fn a_swap_starts_only_from_a_ready_rig_with_none_in_progress() {
        assert!(no_swap_in_progress(None).is_ok());
        assert!(no_swap_in_progress(Some((3, 9)))
            .unwrap_err()
            .to_string()
            .contains("swap 3 is in progress (to instance 9)"));
        assert!(swap_installs_damping(&ControllerRef::Preset("h2-tuned".into())).is_ok());
        assert!(swap_installs_damping(&ControllerRef::Design("/x.bin".into())).is_ok());
        assert_eq!(
            swap_installs_damping(&ControllerRef::Preset("pd".into())),
            Err(Refusal::SwapToPd)
        );
        assert!(active_ready_for_swap(1, true, false).is_ok());
        assert!(active_ready_for_swap(1, false, false)
            .unwrap_err()
            .to_string()
            .contains("instance 1 is not running and ready"));
        assert!(active_ready_for_swap(1, true, true).is_err());
    }
}
