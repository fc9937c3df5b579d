//! Damping during a move: the law regulates the estimate about the move's reference (joint
//! angle and speed), the beam's modes about zero; at rest on the setpoint it is the
//! paper's law.

use flexdamp_control::DampingController;
use flexdamp_model::config::RigConfig;
use flexdamp_model::synthesis::DesignSet;

#[test]
fn the_tracking_command_is_the_law_about_the_reference() {
    let cfg = RigConfig::paper();
    let design = DesignSet::new(&cfg).unwrap().h2;
    let mut d = DampingController::new(&design).unwrap();
    for k in 0..50 {
        let t = k as f64 * 0.005;
        d.update([0.01 * (7.0 * t).sin(), 0.2 * (13.0 * t).cos()], 0.3);
    }
    let nx = design.k.ncols();
    let (k_angle, k_speed) = (design.k[(0, 0)], design.k[(0, nx / 2)]);
    assert_eq!(d.command_tracking(0.0, 0.0), d.command());
    let (a, v) = (0.05, -0.7);
    let du = d.command_tracking(a, v) - d.command();
    assert!(
        (du - (k_angle * a + k_speed * v)).abs() < 1e-12,
        "{du} vs {}",
        k_angle * a + k_speed * v
    );
    // The joint's estimate on its reference: no push from the angle and speed states.
    let x = d.state().to_vec();
    let beam_only: f64 = -(0..nx)
        .filter(|&i| i != 0 && i != nx / 2)
        .map(|i| design.k[(0, i)] * x[i])
        .sum::<f64>();
    assert!((d.command_tracking(x[0], x[nx / 2]) - beam_only).abs() < 1e-9);
}
