//! The H∞ design runs in the real-time [`DampingController`] as the same controller the
//! synthesis certified: sample by sample, the observer form with its worst-case terms gives
//! the command of the state-space controller (ak, bk, ck, dk) whose closed loop `hinfsyn`
//! measured, fed ỹ = y − D u⁻.

use flexdamp_control::DampingController;
use flexdamp_design::HinfObserver;
use flexdamp_model::config::RigConfig;
use flexdamp_model::synthesis::hinf_design;
use nalgebra::DVector;

#[test]
fn the_real_time_observer_is_the_synthesized_controller() {
    let mut cfg = RigConfig::paper();
    cfg.model.modes = cfg.tuned.modes;
    cfg.h2 = cfg.tuned.h2.clone();
    let (design, report) = hinf_design(&cfg).unwrap();
    let wc = design.worst_case.clone().unwrap();
    let obs = HinfObserver {
        k: design.k.clone(),
        l: design.l.clone(),
        k_nu: wc.k_nu,
        w: wc.w,
        v: wc.v,
        e: wc.e,
    };
    // The state-space controller on the prediction x̄ — on the sampled design plant, whose
    // A, B₂, C₂ are the design model's.
    let [ak, bk, ck, dk] = obs.controller(&report.plant).unwrap();
    assert!((&report.plant.a - &design.model.ad).norm() < 1e-12);
    let mut rt = DampingController::new(&design).unwrap();
    let n = ak.nrows();
    let mut xi = DVector::<f64>::zeros(n);
    let mut u_prev = 0.0;
    let d = design.model.d.column(0).into_owned();
    let mut worst = 0.0_f64;
    for step in 0..400 {
        let t = step as f64;
        let y = [
            1e-3 * (0.05 * t).sin(),
            0.2 * (0.31 * t).cos() + 0.05 * (1.7 * t).sin(),
        ];
        // Runtime: update with the sample and the voltage that acted, then the command.
        rt.update(y, u_prev);
        let u_rt = rt.command();
        // State space, on ỹ = y − D u⁻.
        let ytilde = DVector::from_vec(vec![y[0], y[1]]) - &d * u_prev;
        let u_ss = (&ck * &xi + &dk * &ytilde)[0];
        xi = &ak * &xi + &bk * &ytilde;
        worst = worst.max((u_rt - u_ss).abs() / (1.0 + u_ss.abs()));
        u_prev = u_rt;
    }
    assert!(
        worst < 1e-9,
        "the runtime and the synthesized controller differ by {worst:e}"
    );
}
