//! The configuration boundary: the embedded default round-trips through TOML, and bad input
//! is refused with the key, the value and what was expected.

use flexdamp_model::config::{ConfigError, RigConfig};

fn default_toml() -> String {
    RigConfig::paper().to_toml()
}

#[test]
fn default_round_trips() {
    let text = default_toml();
    let back = RigConfig::from_toml_str(&text, "default").unwrap();
    assert_eq!(back, RigConfig::paper());
}

fn err_of(text: &str) -> String {
    match RigConfig::from_toml_str(text, "test.toml") {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn unknown_key_is_refused_with_its_name() {
    let text = default_toml().replace("length_m = 0.6096", "length_m = 0.6096\nlenght_m = 0.6");
    let e = err_of(&text);
    assert!(e.contains("lenght_m") && e.contains("test.toml"), "{e}");
}

#[test]
fn wrong_type_is_refused_with_the_value() {
    let text = default_toml().replace("gear_ratio = 110.0", "gear_ratio = \"110\"");
    let e = err_of(&text);
    assert!(
        e.contains("gear_ratio") && e.contains("110") && e.contains("expected"),
        "{e}"
    );
}

#[test]
fn a_missing_key_takes_the_default() {
    let text = default_toml().replace("resistance_ohm = 3.4\n", "");
    let cfg = RigConfig::from_toml_str(&text, "test.toml").unwrap();
    assert_eq!(cfg, RigConfig::paper());
}

/// A configuration file is an overlay, as a deployment file is: only what differs.
#[test]
fn a_partial_file_overlays_the_default() {
    let cfg = RigConfig::from_toml_str(
        "[beam]\nlength_m = 0.7\n\n[model]\nsample_rate_hz = 1000\n\n[tuned.hinf]\nmass_radius_g = 40.0\n",
        "partial.toml",
    )
    .unwrap();
    let mut want = RigConfig::paper();
    want.beam.length_m = 0.7;
    want.model.sample_rate_hz = 1000.0;
    want.tuned.hinf.mass_radius_g = 40.0;
    assert_eq!(cfg, want);
    assert_eq!(
        RigConfig::from_toml_str("", "empty.toml").unwrap(),
        RigConfig::paper()
    );
}

#[test]
fn a_table_where_a_value_belongs_is_refused_with_the_key() {
    let e = err_of("[beam.length_m]\nx = 1.0\n");
    assert!(
        e.contains("`beam.length_m`: expected a float, found a table"),
        "{e}"
    );
    let e = err_of("beam = 3\n");
    assert!(e.contains("`beam`: expected a table"), "{e}");
    let e = err_of("[tuned]\nmodes = \"two\"\n");
    assert!(
        e.contains("`tuned.modes`: expected an integer") && e.contains("two"),
        "{e}"
    );
}

#[test]
fn non_physical_values_are_refused() {
    let cases = [
        (
            "length_m = 0.6096",
            "length_m = -0.6",
            "beam.length_m",
            "-0.6",
        ),
        (
            "sample_rate_hz = 200.0",
            "sample_rate_hz = 0.0",
            "model.sample_rate_hz",
            "0",
        ),
        (
            "density_kg_m3 = 2800.0",
            "density_kg_m3 = nan",
            "beam.density_kg_m3",
            "NaN",
        ),
        ("gain = 4.32", "gain = inf", "amplifier.gain", "inf"),
        ("modes = 1", "modes = 9", "model.modes", "9"),
        (
            "damping_ratio = 0.047",
            "damping_ratio = 1.5",
            "beam.damping_ratio",
            "1.5",
        ),
        ("r = 3.2", "r = 0.0", "lqr.r", "0"),
    ];
    for (from, to, key, value) in cases {
        let text = default_toml();
        assert!(text.contains(from), "default lacks {from}");
        let e = RigConfig::from_toml_str(&text.replace(from, to), "t");
        match e {
            Err(ConfigError::Invalid {
                key: k,
                value: v,
                expected,
            }) => {
                assert_eq!(k, key);
                assert_eq!(v, value);
                assert!(!expected.is_empty());
            }
            other => panic!("{to}: expected Invalid, got {other:?}"),
        }
    }
}

#[test]
fn io_is_sim_by_default_and_parses_ethercat_with_its_interface() {
    use flexdamp_model::config::RigIoKind;
    assert_eq!(RigConfig::paper().deployment.io, RigIoKind::Sim);
    let cfg = RigConfig::from_toml_str("[deployment]\nio = \"ethercat:veth7a\"\n", "t").unwrap();
    assert_eq!(
        cfg.deployment.io,
        RigIoKind::Ethercat {
            iface: "veth7a".into()
        }
    );
    // It round-trips as the same string.
    let back = RigConfig::from_toml_str(&cfg.to_toml(), "t").unwrap();
    assert_eq!(back, cfg);
    assert!(cfg.to_toml().contains("io = \"ethercat:veth7a\""));
}

#[test]
fn an_unknown_io_is_refused_naming_the_key_the_value_and_the_forms() {
    for bad in [
        "ethercat",
        "ethercat:",
        "daq",
        "ethercat:a/b",
        "ethercat:waytoolonginterface",
    ] {
        let e = err_of(&format!("[deployment]\nio = {bad:?}\n"));
        assert!(
            e.contains("deployment.io") && e.contains(&format!("{bad:?}")),
            "{bad}: {e}"
        );
        assert!(e.contains("\"sim\" or \"ethercat:IFACE\""), "{bad}: {e}");
    }
}

#[test]
fn the_ethercat_table_overlays_and_is_validated() {
    // Hex integers are TOML: the product codes can be written as in the data sheets.
    let cfg = RigConfig::from_toml_str(
        "[ethercat.torque]\nnm_per_volt = 0.5\n[ethercat.encoder]\ncounts_per_rad = 1e4\n",
        "t",
    )
    .unwrap();
    assert_eq!(cfg.ethercat.torque.nm_per_volt, 0.5);
    assert_eq!(cfg.ethercat.encoder.counts_per_rad, 1e4);
    assert_eq!(cfg.ethercat.devices.len(), 4);
    assert_eq!(cfg.ethercat.devices[2].product_code, 0x1024_3052);
    let two = "[ethercat]\ndevices = [\n  { name = \"EK1100\", vendor_id = 0x2, product_code = \
               0x044C2C52, input_bytes = 0, output_bytes = 0 },\n]\n";
    let e = err_of(two);
    assert!(e.contains("ethercat.encoder.position = 1"), "{e}");
    let e = err_of("[ethercat.amplifier]\nvolts_per_code = -1.0\n");
    assert!(e.contains("ethercat.amplifier.volts_per_code = -1"), "{e}");
    let e = err_of("[ethercat.encoder]\npdo = 0x1600\n");
    assert!(e.contains("ethercat.encoder.pdo = 0x1600"), "{e}");
}
