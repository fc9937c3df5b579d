//! The operator's requests, judged: what is refused and why, before anything is done. Pure:
//! the shell (`up.rs`) hands in what it knows and performs what is allowed.

use flexdamp_msg::operator::{ControllerRef, ProcessTarget};
use flexdamp_msg::ProcessKind;

/// The largest strike `rig impulse` gives the simulated tip (N·s).
pub const MAX_IMPULSE_N_S: f64 = 1.0;

/// A strike of `v` N·s, or why not.
pub fn check_impulse(v: f64) -> Result<f64, String> {
    if v.is_finite() && v.abs() <= MAX_IMPULSE_N_S {
        Ok(v)
    } else {
        Err(format!(
            "impulse {v} N·s: expected within ±{MAX_IMPULSE_N_S} N·s"
        ))
    }
}

/// The heaviest payload `rig payload` puts on the simulated beam (g).
pub const MAX_ADDED_MASS_G: f64 = 2000.0;

/// An added mass of `g` grams for the simulated rig, in kg, or why not.
pub fn check_payload(g: f64) -> Result<f64, String> {
    if g.is_finite() && (0.0..=MAX_ADDED_MASS_G).contains(&g) {
        Ok(g * 1e-3)
    } else {
        Err(format!(
            "added mass {g} g: expected 0 to {MAX_ADDED_MASS_G} g"
        ))
    }
}

/// What `rig inject` sends the simulated rig for a sensor fault: the command and what it
/// does, or why not. `range_nm` is the torque sensor's configured full scale: a bias beyond
/// it is no fault a sensor can have. `None` for a fault that is not the rig's (the
/// estimator's state).
pub fn sensor_fault(
    fault: &flexdamp_msg::operator::InjectedFault,
    range_nm: f64,
) -> Option<Result<(flexdamp_msg::SimCommandKind, f64, String), String>> {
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
                return Some(Err(format!(
                    "bias {nm} N·m: expected a finite value within the sensor's ±{range_nm} N·m \
                     (torque_sensor.range_nm)"
                )));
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
    pub name: &'a str,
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
) -> Result<usize, String> {
    let instance = match (target.name.as_str(), target.instance) {
        (_, Some(n)) => Some(n),
        ("estimator-proc", None) => Some(active_instance),
        _ => None,
    };
    rows.iter()
        .rposition(|r| {
            r.name == target.name && r.running && instance.is_none_or(|i| r.instance == i)
        })
        .ok_or_else(|| {
            let names: Vec<_> = ProcessKind::LAUNCH_ORDER.iter().map(|k| k.name()).collect();
            format!(
                "no running process {:?}: expected one of {}",
                target.to_string(),
                names.join(", ")
            )
        })
}

/// A swap is refused while another is in progress (`(id, to_instance)`).
pub fn no_swap_in_progress(in_progress: Option<(u64, u64)>) -> Result<(), String> {
    match in_progress {
        Some((id, to)) => Err(format!("swap {id} is in progress (to instance {to})")),
        None => Ok(()),
    }
}

/// A swap replaces a damping controller with another: pd has none to install.
pub fn swap_installs_damping(controller: &ControllerRef) -> Result<(), String> {
    match controller {
        ControllerRef::Preset(n) if n == "pd" => {
            Err("a swap installs a damping controller; pd has none".into())
        }
        _ => Ok(()),
    }
}

/// A swap starts only from a running, ready active instance, with no takeover pending.
pub fn active_ready_for_swap(
    active_instance: u64,
    active_ready: bool,
    takeover_pending: bool,
) -> Result<(), String> {
    if active_ready && !takeover_pending {
        Ok(())
    } else {
        Err(format!(
            "the active instance {active_instance} is not running and ready"
        ))
    }
}

/// Before a swap starts (`swap_model_check`): the new design, its estimator on its own model,
/// closed around the rig's model, must be stable (`rho` from
/// `ControllerDesign::spectral_radius_on`). A design made for another beam fails here, at
/// rest, where no live judge can tell: the running controller stays.
pub fn stabilizes_the_rig(name: &str, rho: Result<f64, String>) -> Result<(), String> {
    match rho {
        Ok(r) if r.is_finite() && r < 1.0 => Ok(()),
        Ok(r) => Err(format!(
            "design {name:?} does not stabilize this rig's model: its closed loop around it has spectral radius {r:.5} (≥ 1); was it made for another beam or payload? The running controller stays (swap_model_check = false skips this check)"
        )),
        Err(e) => Err(format!(
            "design {name:?} cannot be checked against this rig's model: {e}"
        )),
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
            let e = check_payload(g).unwrap_err();
            assert!(
                e.contains(&format!("{g} g")) && e.contains("0 to 2000 g"),
                "{e}"
            );
        }
    }

    #[test]
    fn a_design_unstable_on_the_rigs_model_is_refused_with_its_radius() {
        assert_eq!(stabilizes_the_rig("h2", Ok(0.98)), Ok(()));
        let e = stabilizes_the_rig("wrong", Ok(1.01667)).unwrap_err();
        assert!(e.contains("\"wrong\"") && e.contains("1.01667"), "{e}");
        assert!(stabilizes_the_rig("nan", Ok(f64::NAN)).is_err());
        let e = stabilizes_the_rig("x", Err("shapes differ".into())).unwrap_err();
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
            let e = kill_target(&t(bad), &r, 7).unwrap_err();
            assert!(e.contains("expected one of recorder, rig-sim"), "{e}");
        }
    }

    #[test]
    fn impulses_beyond_the_limit_or_not_finite_are_refused() {
        assert_eq!(check_impulse(0.05), Ok(0.05));
        assert_eq!(check_impulse(-1.0), Ok(-1.0));
        for v in [1.01, f64::NAN, f64::INFINITY] {
            assert!(check_impulse(v).unwrap_err().contains("±1 N·s"));
        }
    }

    #[test]
    fn a_swap_starts_only_from_a_ready_rig_with_none_in_progress() {
        assert!(no_swap_in_progress(None).is_ok());
        assert!(no_swap_in_progress(Some((3, 9)))
            .unwrap_err()
            .contains("swap 3 is in progress (to instance 9)"));
        assert!(swap_installs_damping(&ControllerRef::Preset("h2-tuned".into())).is_ok());
        assert!(swap_installs_damping(&ControllerRef::Design("/x.bin".into())).is_ok());
        assert!(swap_installs_damping(&ControllerRef::Preset("pd".into()))
            .unwrap_err()
            .contains("pd has none"));
        assert!(active_ready_for_swap(1, true, false).is_ok());
        assert!(active_ready_for_swap(1, false, false)
            .unwrap_err()
            .contains("instance 1 is not running and ready"));
        assert!(active_ready_for_swap(1, true, true).is_err());
    }
}
