//! PD's feed-forward along a shaped move is the design model's inverse: fed alone to that
//! model (no feedback, no friction), it drives the joint along the shaped reference.

use flexdamp_control::shaping::{Shaper, ShaperKind};
use flexdamp_control::{CubicMove, MoveFeedForward};
use flexdamp_model::config::RigConfig;
use flexdamp_model::physical::PhysicalModel;

#[test]
fn the_feed_forward_alone_drives_the_design_model_along_the_shaped_reference() {
    let mut cfg = RigConfig::paper();
    // The dry-friction term is for the rig's joint; the model has none.
    cfg.motor.static_friction_nm = 0.0;
    cfg.truth.coulomb_friction_nm = 0.0;
    let model = PhysicalModel::new(&cfg, 1, cfg.model.tip_mass_kg).unwrap();
    let ss = model.state_space();
    let (m, k, c) = (
        model.mass[(1, 1)],
        model.stiffness[(1, 1)],
        model.damping[(1, 1)],
    );
    let w = (k / m).sqrt();
    let (f_hz, zeta) = (w / (2.0 * std::f64::consts::PI), c / (2.0 * m * w));
    let base = CubicMove {
        start_rad: 0.0,
        end_rad: 40f64.to_radians(),
        t0_s: 0.0,
        duration_s: 0.2,
    };
    let shaper = Shaper::design(ShaperKind::Zvd, f_hz, zeta).unwrap();
    let mut ff = MoveFeedForward::from_config(&cfg).unwrap();
    ff.start((f_hz, zeta), 0.0);
    let end = base.duration_s + shaper.duration_s() + 0.5;
    let (h, every) = (1e-5, 100);
    let mut x = nalgebra::DVector::<f64>::zeros(4);
    let (mut worst, mut u) = (0.0f64, 0.0);
    let steps = (end / h).round() as usize;
    for i in 0..steps {
        let t = i as f64 * h;
        // The voltage is computed once per millisecond and held, as the loop holds its DAC.
        if i % every == 0 {
            let (_, speed) = shaper.reference(&base, t);
            u = ff.voltage(t, speed, shaper.acceleration(&base, t));
        }
        let dx = &ss.a * &x + &ss.b * u;
        x += dx * h;
        worst = worst.max((x[0] - shaper.reference(&base, t + h).0).abs());
    }
    eprintln!("worst joint error {:.3} mrad", worst * 1e3);
    // Measured 1.4 mrad over the 698 mrad move (the voltage held per millisecond, the model
    // open loop); 10 mrad with the rigid joint's inverse alone (the mode's term left out).
    assert!(worst < 3e-3, "the joint left the reference by {worst} rad");
}
