//! The real rig's I/O on EtherCAT: the segment the bridge (`ethercat-io`) expects, which
//! terminal carries which signal, and the scaling of each, converted to SI here and nowhere
//! else.
//!
//! The default is the rig's segment: EK1100 coupler, EL5101 incremental encoder (legacy PDOs:
//! outputs 0x1600 control u8 + set value u16, inputs 0x1A00 status u8 + counter u16 + latch
//! u16), EL4132 (2 × INT16 out, ±10 V ↔ ±0x7FFF) to the motor amplifier, EL3102 (2 × (status
//! u8 + INT16) in, ±10 V ↔ ±0x7FFF) carrying the force/torque amplifier's analog torque.
//!
//! ```toml
//! [ethercat]
//! pdu_timeout_s = 0.004
//! state_timeout_s = 5.0
//!
//! [[ethercat.devices]]
//! name = "EK1100"
//! vendor_id = 0x00000002
//! product_code = 0x044C2C52
//! input_bytes = 0
//! output_bytes = 0
//! # … EL5101, EL4132, EL3102 likewise
//!
//! [ethercat.encoder]      # the EL5101's 16-bit counter
//! position = 1
//! pdo = 0x1A00
//! offset_bytes = 1
//! counts_per_rad = 70028.17496499815
//!
//! [ethercat.amplifier]    # the EL4132's channel 1
//! position = 2
//! pdo = 0x1600
//! offset_bytes = 0
//! volts_per_code = 0.00030518509475997196
//!
//! [ethercat.torque]       # the EL3102's channel 1
//! position = 3
//! pdo = 0x1A00
//! offset_bytes = 1
//! volts_per_code = 0.00030518509475997196
//! nm_per_volt = 0.44064083310000003
//! ```

use crate::config::{invalid, positive, within, ConfigError};
use serde::{Deserialize, Serialize};

/// Beckhoff Automation's EtherCAT vendor id.
pub const BECKHOFF_VENDOR_ID: u32 = 0x0000_0002;
/// The most devices a segment may have (the bridge's group is sized for it).
pub const MAX_DEVICES: usize = 16;
/// The largest process image the bridge maps (inputs and outputs together, bytes).
pub const MAX_PROCESS_IMAGE_BYTES: usize = 256;
/// ±10 V ↔ ±0x7FFF: the EL4132's and EL3102's scaling (V per code).
pub const VOLTS_PER_INT16_CODE: f64 = 10.0 / 0x7FFF as f64;

/// One device expected on the segment, in bus order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EthercatDevice {
    /// Its order code, for people ("EL5101").
    pub name: String,
    /// Vendor id (SII word 0x08).
    pub vendor_id: u32,
    /// Product code (SII word 0x0A).
    pub product_code: u32,
    /// The size of its process-data inputs (bytes): 0 for a device without inputs.
    pub input_bytes: usize,
    /// The size of its process-data outputs (bytes).
    pub output_bytes: usize,
}

/// The encoder's counter: a 16-bit up/down counter in a device's inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderSignal {
    /// Position of the device on the bus (0 = the first after the MainDevice).
    pub position: usize,
    /// The input PDO it is mapped in (0x1A00–0x1BFF; for people and the check).
    pub pdo: u16,
    /// Where the counter (u16, little-endian) sits in the device's inputs (bytes).
    pub offset_bytes: usize,
    /// Counts per joint radian, through the gear.
    pub counts_per_rad: f64,
}

/// The amplifier's command: an INT16 in a device's outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalogOutput {
    /// Position of the device on the bus (0 = the first after the MainDevice).
    pub position: usize,
    /// The output PDO (0x1600–0x17FF), which names the channel (EL4132: 0x1600 ch 1).
    pub pdo: u16,
    /// Where the INT16 sits in the device's outputs (bytes).
    pub offset_bytes: usize,
    /// Volts at the terminal per output code.
    pub volts_per_code: f64,
}

/// The wrist torque: the torque amplifier's voltage, an INT16 in a device's inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalogInput {
    /// Position of the device on the bus (0 = the first after the MainDevice).
    pub position: usize,
    /// The input PDO (0x1A00–0x1BFF), which names the channel (EL3102: 0x1A00 ch 1).
    pub pdo: u16,
    /// Where the INT16 sits in the device's inputs (bytes; after the status byte: 1).
    pub offset_bytes: usize,
    /// Volts at the terminal per input code.
    pub volts_per_code: f64,
    /// Wrist torque per volt of the torque amplifier's output (N·m/V).
    pub nm_per_volt: f64,
}

/// `[ethercat]`: the segment and its signals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EthercatConfig {
    /// How long the bridge waits for a frame to come back before it resends it (twice) and then
    /// counts the exchange lost (s). Below the loop's period, so that one lost frame costs at
    /// most a sample or two; not much below it, for this machine stalls for milliseconds.
    pub pdu_timeout_s: f64,
    /// How long a state transition (PRE-OP → SAFE-OP → OP) may take (s).
    pub state_timeout_s: f64,
    /// The devices in bus order.
    pub devices: Vec<EthercatDevice>,
    /// Where the joint encoder's counter is, and its counts per radian.
    pub encoder: EncoderSignal,
    /// Where the amplifier's command is, and its volts per code.
    pub amplifier: AnalogOutput,
    /// Where the wrist torque's voltage is, and its scaling.
    pub torque: AnalogInput,
}

impl Default for EthercatConfig {
    /// The rig's segment for the paper rig's encoder and torque sensor.
    fn default() -> Self {
        EthercatConfig::rig_segment(
            crate::config::PAPER_COUNTS_PER_REV,
            crate::config::PAPER_TORQUE_RANGE_NM,
        )
    }
}

impl EthercatConfig {
    /// The rig's segment (EK1100, EL5101, EL4132, EL3102) for an encoder of
    /// `counts_per_rev` counts per joint revolution and a torque sensor whose ±range is
    /// carried as ±10 V.
    pub fn rig_segment(counts_per_rev: u32, torque_range_nm: f64) -> Self {
        let dev = |name: &str, product_code, input_bytes, output_bytes| EthercatDevice {
            name: name.into(),
            vendor_id: BECKHOFF_VENDOR_ID,
            product_code,
            input_bytes,
            output_bytes,
        };
        EthercatConfig {
            pdu_timeout_s: 0.004,
            state_timeout_s: 5.0,
            devices: vec![
                dev("EK1100", 0x044C_2C52, 0, 0),
                dev("EL5101", 0x13ED_3052, 5, 3),
                dev("EL4132", 0x1024_3052, 0, 4),
                dev("EL3102", 0x0C1E_3052, 6, 0),
            ],
            encoder: EncoderSignal {
                position: 1,
                pdo: 0x1A00,
                offset_bytes: 1,
                counts_per_rad: counts_per_rev as f64 / (2.0 * std::f64::consts::PI),
            },
            amplifier: AnalogOutput {
                position: 2,
                pdo: 0x1600,
                offset_bytes: 0,
                volts_per_code: VOLTS_PER_INT16_CODE,
            },
            torque: AnalogInput {
                position: 3,
                pdo: 0x1A00,
                offset_bytes: 1,
                volts_per_code: VOLTS_PER_INT16_CODE,
                nm_per_volt: torque_range_nm / 10.0,
            },
        }
    }

    /// The working counter one LRW over the whole process image comes back with when every
    /// device takes part: +1 per device with inputs (read), +2 per device with outputs
    /// (write). The rig's segment: EL5101 3 + EL4132 2 + EL3102 1 = 6.
    pub fn expected_wkc(&self) -> u16 {
        self.devices
            .iter()
            .map(|d| u16::from(d.input_bytes > 0) + 2 * u16::from(d.output_bytes > 0))
            .sum()
    }

    /// Wrist torque per input code (N·m): N·m per volt × volts per code.
    pub fn torque_nm_per_code(&self) -> f64 {
        self.torque.nm_per_volt * self.torque.volts_per_code
    }

    /// Refuses a segment the bridge cannot run: each error names the key, the value and
    /// what was expected.
    pub fn validate(&self) -> Result<(), ConfigError> {
        within(
            "ethercat.pdu_timeout_s",
            self.pdu_timeout_s,
            1e-4,
            1.0 + 1e-12,
            "a timeout from 0.1 ms to 1 s",
        )?;
        within(
            "ethercat.state_timeout_s",
            self.state_timeout_s,
            0.1,
            60.0 + 1e-12,
            "a timeout from 0.1 s to 60 s",
        )?;
        let n = self.devices.len();
        if n == 0 || n > MAX_DEVICES {
            return Err(invalid(
                "ethercat.devices",
                n as f64,
                &format!("1 to {MAX_DEVICES} devices"),
            ));
        }
        let mut image = 0;
        for (i, d) in self.devices.iter().enumerate() {
            if d.name.trim().is_empty() || d.name.len() > 64 {
                return Err(ConfigError::Invalid {
                    key: format!("ethercat.devices[{i}].name"),
                    value: format!("{:?}", d.name),
                    expected: "a name of 1 to 64 characters (the order code, e.g. \"EL5101\")"
                        .into(),
                });
            }
            image += d.input_bytes + d.output_bytes;
        }
        if image > MAX_PROCESS_IMAGE_BYTES {
            return Err(invalid(
                "ethercat.devices",
                image as f64,
                &format!(
                    "a process image (inputs and outputs of every device) of at most \
                     {MAX_PROCESS_IMAGE_BYTES} bytes"
                ),
            ));
        }
        let e = &self.encoder;
        self.check_signal("ethercat.encoder", e.position, e.pdo, e.offset_bytes, true)?;
        positive(
            "ethercat.encoder.counts_per_rad",
            e.counts_per_rad,
            "a finite resolution > 0 counts/rad",
        )?;
        let a = &self.amplifier;
        self.check_signal(
            "ethercat.amplifier",
            a.position,
            a.pdo,
            a.offset_bytes,
            false,
        )?;
        positive(
            "ethercat.amplifier.volts_per_code",
            a.volts_per_code,
            "a finite scale > 0 V per code",
        )?;
        let t = &self.torque;
        self.check_signal("ethercat.torque", t.position, t.pdo, t.offset_bytes, true)?;
        positive(
            "ethercat.torque.volts_per_code",
            t.volts_per_code,
            "a finite scale > 0 V per code",
        )?;
        positive(
            "ethercat.torque.nm_per_volt",
            t.nm_per_volt,
            "a finite scale > 0 N·m/V",
        )?;
        Ok(())
    }

    /// A 16-bit signal at `offset` of the inputs (or outputs) of the device at `position`.
    fn check_signal(
        &self,
        key: &str,
        position: usize,
        pdo: u16,
        offset: usize,
        input: bool,
    ) -> Result<(), ConfigError> {
        let Some(d) = self.devices.get(position) else {
            return Err(invalid(
                &format!("{key}.position"),
                position as f64,
                &format!(
                    "a position among ethercat.devices (0 to {})",
                    self.devices.len() - 1
                ),
            ));
        };
        let (range, kind, bytes) = if input {
            (
                0x1A00..=0x1BFF,
                "an input PDO index 0x1A00–0x1BFF",
                d.input_bytes,
            )
        } else {
            (
                0x1600..=0x17FF,
                "an output PDO index 0x1600–0x17FF",
                d.output_bytes,
            )
        };
        if !range.contains(&pdo) {
            return Err(ConfigError::Invalid {
                key: format!("{key}.pdo"),
                value: format!("{pdo:#06x}"),
                expected: kind.into(),
            });
        }
        let dir = if input { "input" } else { "output" };
        if offset + 2 > bytes {
            return Err(invalid(
                &format!("{key}.offset_bytes"),
                offset as f64,
                &format!(
                    "an offset whose 16-bit value lies within the {bytes} {dir} bytes of \
                     ethercat.devices[{position}] ({})",
                    d.name
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig() -> EthercatConfig {
        EthercatConfig::rig_segment(440_000, 4.4064)
    }

    #[test]
    fn the_rig_segment_expects_a_working_counter_of_six() {
        assert_eq!(rig().expected_wkc(), 6);
        rig().validate().unwrap();
    }

    #[test]
    fn the_working_counter_counts_reads_once_and_writes_twice() {
        let mut c = rig();
        // A second EL3102 (inputs only) adds 1, a second EL4132 (outputs only) 2.
        c.devices.push(c.devices[3].clone());
        assert_eq!(c.expected_wkc(), 7);
        c.devices.push(c.devices[2].clone());
        assert_eq!(c.expected_wkc(), 9);
        // The coupler alone takes no part in the LRW.
        c.devices.truncate(1);
        assert_eq!(c.expected_wkc(), 0);
    }

    #[test]
    fn the_default_scaling_matches_the_rig() {
        let c = rig();
        let per_rev = c.encoder.counts_per_rad * 2.0 * std::f64::consts::PI;
        assert!((per_rev - 440_000.0).abs() < 1e-6);
        // Full scale: 0x7FFF codes are 10 V are the sensor's range.
        assert!((c.torque_nm_per_code() * 32767.0 - 4.4064).abs() < 1e-9);
        assert!((c.amplifier.volts_per_code * 32767.0 - 10.0).abs() < 1e-12);
    }

    fn refused(edit: impl FnOnce(&mut EthercatConfig)) -> String {
        let mut c = rig();
        edit(&mut c);
        c.validate().unwrap_err().to_string()
    }

    #[test]
    fn invalid_tables_are_refused_naming_the_key_and_the_value() {
        let e = refused(|c| c.encoder.position = 7);
        assert!(e.contains("ethercat.encoder.position = 7"), "{e}");
        assert!(e.contains("0 to 3"), "{e}");
        let e = refused(|c| c.torque.offset_bytes = 5);
        assert!(e.contains("ethercat.torque.offset_bytes = 5"), "{e}");
        assert!(
            e.contains("6 input bytes of ethercat.devices[3] (EL3102)"),
            "{e}"
        );
        let e = refused(|c| c.amplifier.pdo = 0x1A00);
        assert!(e.contains("ethercat.amplifier.pdo = 0x1a00"), "{e}");
        assert!(e.contains("output PDO"), "{e}");
        let e = refused(|c| c.amplifier.position = 3);
        assert!(e.contains("ethercat.amplifier.offset_bytes"), "{e}");
        let e = refused(|c| c.torque.nm_per_volt = 0.0);
        assert!(e.contains("ethercat.torque.nm_per_volt = 0"), "{e}");
        let e = refused(|c| c.encoder.counts_per_rad = f64::NAN);
        assert!(e.contains("ethercat.encoder.counts_per_rad = NaN"), "{e}");
        let e = refused(|c| c.devices.clear());
        assert!(e.contains("ethercat.devices = 0"), "{e}");
        let e = refused(|c| c.devices[1].name = " ".into());
        assert!(e.contains("ethercat.devices[1].name"), "{e}");
        let e = refused(|c| c.pdu_timeout_s = 2.0);
        assert!(e.contains("ethercat.pdu_timeout_s = 2"), "{e}");
    }
}
