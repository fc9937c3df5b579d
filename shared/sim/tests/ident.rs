//! Online payload identification (issue 17) on synthetic decays with known frequency and
//! damping, with noise, and on the offline experiment's measured signals (encoder angle and
//! wrist torque, through the sensor's noise and quantization), against the truth plant's mode.

use flexdamp_model::config::RigConfig;
use flexdamp_model::payload::PayloadMap;
use flexdamp_model::presets::preset_design;
use flexdamp_sim::experiment::run;
use flexdamp_sim::ident::{IdentConfig, PayloadIdentifier};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// The identified mode against the truth plant's: the target, 2 % (measured, seed 3:
/// 0.25–1.0 % low from 0 to 200 g, the mass within 6 g).
const FREQ_TOL: f64 = 0.02;

fn identifier(cfg: &RigConfig) -> PayloadIdentifier {
    let map = PayloadMap::new(cfg, cfg.truth.modes, 1000.0, 5.0).unwrap();
    PayloadIdentifier::new(
        IdentConfig::for_rig(cfg.model.sample_rate_hz, cfg.torque_sensor.noise_std_nm),
        map,
    )
}

/// A mode of natural frequency `f` and damping `zeta` rung by a 40° cubic move of its base in
/// 0.3 s: x'' + 2ζωx' + ω²x = −θ̈, the root moment ∝ x; at 200 Hz: (θ, τ) samples.
fn base_excited(f: f64, zeta: f64, seconds: f64) -> Vec<(f64, f64)> {
    let w = 2.0 * std::f64::consts::PI * f;
    let mv = flexdamp_control::CubicMove {
        start_rad: 0.0,
        end_rad: 0.7,
        t0_s: 0.1,
        duration_s: 0.3,
    };
    let acc = |t: f64| mv.acceleration(t);
    let (h, mut x, mut v) = (1e-4, 0.0, 0.0);
    let mut out = Vec::new();
    let steps = (seconds / h) as usize;
    for k in 0..steps {
        let t = k as f64 * h;
        if k % 50 == 0 {
            out.push((mv.reference(t).0, 30.0 * x));
        }
        // Semi-implicit Euler on a fine step: accurate enough at 10 kHz for a 3 Hz mode.
        v += h * (-acc(t) - 2.0 * zeta * w * v - w * w * x);
        x += h * v;
    }
    out
}

#[test]
fn a_noisy_mode_of_known_frequency_and_damping_is_identified() {
    let cfg = RigConfig::paper();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let noise = Normal::new(0.0, cfg.torque_sensor.noise_std_nm).unwrap();
    let count = 2.0 * std::f64::consts::PI / 440_000.0;
    for (f, zeta) in [(2.56, 0.045), (1.9, 0.03), (3.1, 0.08)] {
        let mut id = identifier(&cfg);
        let mut first = None;
        for (k, (th, tau)) in base_excited(f, zeta, 3.0).into_iter().enumerate() {
            // The encoder's quantization and the sensor's noise.
            let th = (th / count).floor() * count;
            let tau = tau + noise.sample(&mut rng);
            if let Some(e) = id.push(k as u64 * 5_000_000, th, tau) {
                if first.is_none() && e.confidence >= 0.5 {
                    first = Some((k as f64 / 200.0, e));
                }
            }
        }
        let (t, e) = first.expect("a confident estimate within 3 s");
        eprintln!("{f} Hz, ζ {zeta}: {e:?} at {t:.2} s");
        assert!((e.first_mode_hz / f - 1.0).abs() < 0.01, "{f} Hz: {e:?}");
        assert!((e.damping_ratio - zeta).abs() < 0.01, "ζ {zeta}: {e:?}");
        assert!(t <= 2.0, "{t} s");
    }
    // Noise alone, the joint moving or not: no estimate.
    let mut id = identifier(&cfg);
    let got = (0..800).filter_map(|k| {
        let th = 0.3 * (k as f64 / 200.0).sin();
        id.push(k * 5_000_000, th, noise.sample(&mut rng))
    });
    assert_eq!(got.count(), 0);
}

/// Samples lost now and then (a reader on a loaded machine): every 0.25 s three go missing.
/// Bridged, the mode is still identified within 2 s and within 2 %; reset at every gap (what
/// the supervisor did before), the 1.5 s window never fills and nothing is identified. A gap
/// longer than `MAX_BRIDGE_S` resets.
#[test]
fn a_few_lost_samples_are_bridged_and_a_long_gap_resets() {
    let cfg = RigConfig::paper();
    let samples = base_excited(1.9, 0.03, 3.0);
    let lost = |k: usize| k % 50 >= 47;
    for bridged in [true, false] {
        let mut id = identifier(&cfg);
        let mut first = None;
        let mut last: Option<usize> = None;
        for (k, &(th, tau)) in samples.iter().enumerate() {
            if lost(k) {
                continue;
            }
            let t = k as u64 * 5_000_000;
            if let Some(l) = last.filter(|&l| k != l + 1) {
                if bridged {
                    assert!(id.bridge((k - l - 1) as u64, t, th, tau));
                } else {
                    id.reset();
                }
            }
            last = Some(k);
            if let Some(e) = id.push(t, th, tau) {
                if first.is_none() && e.confidence >= 0.5 {
                    first = Some((k as f64 / 200.0, e));
                }
            }
        }
        if bridged {
            let (t, e) = first.expect("identified across the gaps");
            assert!((e.first_mode_hz / 1.9 - 1.0).abs() < FREQ_TOL, "{e:?}");
            assert!(t <= 2.0, "{t} s");
        } else {
            assert!(first.is_none(), "{first:?}");
        }
    }
    let mut id = identifier(&cfg);
    id.push(0, 0.0, 0.0);
    assert!(
        !id.bridge(21, 110_000_000, 0.0, 0.0),
        "a 105 ms gap is bridged"
    );
    assert!(
        !id.bridge(1, 5_000_000, 0.0, 0.0),
        "nothing to bridge from after a reset"
    );
}

/// The free-decay fit on small ringing (the adaptive rig's fallback when a move shaped for
/// another payload leaves too little for the ARX fit): modes rung to 0.12 N·m with the
/// sensor's noise and the encoder's quantization, the joint held after the move; the fit from
/// 0.2 s after the move's end, at 1.5 s after it. Too little ringing: none.
#[test]
fn a_small_free_decay_is_identified_by_its_zero_crossings() {
    let cfg = RigConfig::paper();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let noise = Normal::new(0.0, cfg.torque_sensor.noise_std_nm).unwrap();
    let count = 2.0 * std::f64::consts::PI / 440_000.0;
    // The move ends at 0.4 s; the fit is asked for 1.5 s later.
    let (end_ns, ask_ns) = (400_000_000u64, 1_900_000_000u64);
    for (f, zeta, peak_nm, found) in [
        (2.2, 0.035, 0.12, true),
        (2.0, 0.02, 0.12, true),
        // Fewer than five crossings in the 1.3 s: none (the ARX fit serves the heavy payloads).
        (1.7, 0.02, 0.12, false),
        (2.5, 0.04, 0.01, false),
    ] {
        let mut id = identifier(&cfg);
        let samples = base_excited(f, zeta, 2.0);
        let scale = peak_nm
            / samples
                .iter()
                .skip(80)
                .map(|s| s.1.abs())
                .fold(0.0, f64::max);
        for (k, (th, tau)) in samples.into_iter().enumerate() {
            let t_ns = k as u64 * 5_000_000;
            if t_ns > ask_ns {
                break;
            }
            let th = (th / count).floor() * count;
            id.push(t_ns, th, scale * tau + noise.sample(&mut rng));
        }
        let e = id.decay_estimate(end_ns + 200_000_000);
        eprintln!("{f} Hz, ζ {zeta}, {peak_nm} N·m: {e:?}");
        match (e, found) {
            (Some(e), true) => {
                assert!((e.first_mode_hz / f - 1.0).abs() < 0.01, "{f} Hz: {e:?}");
                assert!((e.damping_ratio - zeta).abs() < 0.01, "ζ {zeta}: {e:?}");
                assert!(e.confidence >= 0.5, "{e:?}");
            }
            (None, false) => {}
            (e, _) => panic!("{f} Hz, {peak_nm} N·m: {e:?}"),
        }
    }
}

/// The identifier on one run's measured signals: the first confident estimate (time from the
/// move's start, estimate) and every confident estimate.
fn identify_run(
    cfg: &RigConfig,
    r: &flexdamp_sim::experiment::RunResult,
) -> Vec<(f64, flexdamp_sim::ident::PayloadEstimate)> {
    let mut id = identifier(cfg);
    let mut out = Vec::new();
    for k in 0..r.trace.t_s.len() {
        let t = r.trace.t_s[k];
        let (angle, torque) = (r.trace.joint_angle_rad[k], r.trace.wrist_torque_nm[k]);
        if let Some(e) = id.push((t * 1e9) as u64, angle, torque) {
            if e.confidence >= 0.5 {
                out.push((t, e));
            }
        }
    }
    out
}

/// Where the beam rings under PD (a PD move), the first mode is identified within
/// [`FREQ_TOL`] and the added mass within ±25 g, within 2 s of the move's start (a 1.5 s window and three agreeing
/// fits). Under a damping controller the
/// vibration is gone within a cycle or two: the identifier may stay unsure, but what it is
/// sure of is right.
#[test]
fn the_payload_is_identified_from_the_rigs_own_signals_and_a_confident_estimate_is_right() {
    let cfg = RigConfig::paper();
    let map = PayloadMap::new(&cfg, cfg.truth.modes, 1000.0, 5.0).unwrap();
    let h2 = preset_design(&cfg, "h2-tuned").unwrap();
    for m in [0.0, 45.0, 100.0, 150.0, 200.0] {
        let truth_hz = map.mode_hz(m);
        let runs = [
            ("pd", run(&cfg, None, m, 3).unwrap(), true),
            ("h2-tuned", run(&cfg, Some(&h2), m, 3).unwrap(), false),
        ];
        for (name, r, must) in &runs {
            let found = identify_run(&cfg, r);
            for (t, e) in &found {
                assert!(e.mass_valid == 1, "{m} g, {name}: {e:?}");
                assert!(
                    (e.first_mode_hz / truth_hz - 1.0).abs() < FREQ_TOL
                        && (e.added_mass_g - m).abs() <= 25.0,
                    "{m} g, {name}: confident and wrong at {t:.2} s: {e:?} (truth {truth_hz:.3} Hz)"
                );
            }
            match found.first() {
                Some((t, e)) => {
                    eprintln!("{m} g, {name}: {e:?} at {t:.2} s (truth {truth_hz:.3} Hz)");
                    assert!(*t <= 2.0, "{m} g, {name}: confident only at {t} s");
                }
                None => {
                    eprintln!("{m} g, {name}: not confident");
                    assert!(!must, "{m} g, {name}: no confident estimate");
                }
            }
        }
    }
}
