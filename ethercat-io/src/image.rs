//! Pure pieces of the bridge, tested without a bus: the segment check against `[ethercat]`,
//! the signals' places in the process image, the encoder counter's unwrapping, and the
//! round-trip statistics.

use flexdamp_model::ethercat::{EthercatConfig, EthercatDevice};
use thiserror::Error;

/// A device as the bus reports it after init.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundDevice {
    /// Its name from its SII (`EL5101`, …).
    pub name: String,
    /// Its vendor id.
    pub vendor_id: u32,
    /// Its product code.
    pub product_code: u32,
    /// Its process image as mapped (bytes).
    pub input_bytes: usize,
    /// Its mapped process-data outputs (bytes).
    pub output_bytes: usize,
}

/// Why the segment on the bus is not the one `[ethercat]` expects. Checked before anything
/// is written to the outputs.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SegmentMismatch {
    /// The bus has another number of devices than `ethercat.devices`.
    #[error(
        "the bus has {found} devices ({found_list}), ethercat.devices expects {expected} \
         ({expected_list})"
    )]
    Count {
        /// Devices `ethercat.devices` lists.
        expected: usize,
        /// Devices on the bus.
        found: usize,
        /// The expected devices' names, in bus order.
        expected_list: String,
        /// The found devices' names, in bus order.
        found_list: String,
    },
    /// A device at a position is not the one expected.
    #[error(
        "device at position {position}: expected {expected_name} (vendor {expected_vendor:#010x}, \
         product {expected_product:#010x}), found {found_name} (vendor {found_vendor:#010x}, \
         product {found_product:#010x})"
    )]
    Identity {
        /// Its position on the bus (0 = the first after the MainDevice).
        position: usize,
        /// The expected device's name.
        expected_name: String,
        /// The expected vendor id.
        expected_vendor: u32,
        /// The expected product code.
        expected_product: u32,
        /// The found device's name.
        found_name: String,
        /// The found vendor id.
        found_vendor: u32,
        /// The found product code.
        found_product: u32,
    },
    /// A device's mapped process image has another size than configured.
    #[error(
        "device at position {position} ({name}): its {direction} are {found} bytes, \
         ethercat.devices[{position}].{direction_key} expects {expected}"
    )]
    ImageSize {
        /// Its position on the bus.
        position: usize,
        /// Its name.
        name: String,
        /// "inputs" or "outputs".
        direction: &'static str,
        /// The configuration key (`input_bytes` or `output_bytes`).
        direction_key: &'static str,
        /// The size configured (bytes).
        expected: usize,
        /// The size mapped (bytes).
        found: usize,
    },
}

fn list<'a>(names: impl Iterator<Item = &'a str>) -> String {
    names.collect::<Vec<_>>().join(", ")
}

/// Compares what the bus reports with `[ethercat]`'s devices: the number of devices, then per
/// position the identity (vendor, product code), then the process-image sizes. The first
/// difference is the error. Not real-time.
pub fn check_segment(
    found: &[FoundDevice],
    expected: &[EthercatDevice],
) -> Result<(), SegmentMismatch> {
    check_identities(found, expected)?;
    check_image_sizes(found, expected)
}

/// The number of devices and the identity (vendor, product code) at each position: what can be
/// checked right after discovery, before anything is mapped or written. Not real-time.
pub fn check_identities(
    found: &[FoundDevice],
    expected: &[EthercatDevice],
) -> Result<(), SegmentMismatch> {
    if found.len() != expected.len() {
        return Err(SegmentMismatch::Count {
            expected: expected.len(),
            found: found.len(),
            expected_list: list(expected.iter().map(|d| d.name.as_str())),
            found_list: list(found.iter().map(|d| d.name.as_str())),
        });
    }
    for (position, (f, e)) in found.iter().zip(expected).enumerate() {
        if f.vendor_id != e.vendor_id || f.product_code != e.product_code {
            return Err(SegmentMismatch::Identity {
                position,
                expected_name: e.name.clone(),
                expected_vendor: e.vendor_id,
                expected_product: e.product_code,
                found_name: f.name.clone(),
                found_vendor: f.vendor_id,
                found_product: f.product_code,
            });
        }
    }
    Ok(())
}

/// The process-image sizes of each device as mapped (after [`check_identities`]).
pub fn check_image_sizes(
    found: &[FoundDevice],
    expected: &[EthercatDevice],
) -> Result<(), SegmentMismatch> {
    for (position, (f, e)) in found.iter().zip(expected).enumerate() {
        for (direction, key, want, got) in [
            ("inputs", "input_bytes", e.input_bytes, f.input_bytes),
            ("outputs", "output_bytes", e.output_bytes, f.output_bytes),
        ] {
            if want != got {
                return Err(SegmentMismatch::ImageSize {
                    position,
                    name: f.name.clone(),
                    direction,
                    direction_key: key,
                    expected: want,
                    found: got,
                });
            }
        }
    }
    Ok(())
}

/// Where the three signals are: device positions and byte offsets in their images.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SignalMap {
    /// The joint encoder's counter: (device position, byte offset in its inputs).
    pub encoder: (usize, usize),
    /// The wrist torque's input: (device position, byte offset in its inputs).
    pub torque: (usize, usize),
    /// The amplifier's command: (device position, byte offset in its outputs).
    pub amplifier: (usize, usize),
}

impl SignalMap {
    /// The places `[ethercat]` configures.
    pub fn new(cfg: &EthercatConfig) -> Self {
        SignalMap {
            encoder: (cfg.encoder.position, cfg.encoder.offset_bytes),
            torque: (cfg.torque.position, cfg.torque.offset_bytes),
            amplifier: (cfg.amplifier.position, cfg.amplifier.offset_bytes),
        }
    }
}

/// The u16 at `offset` of `bytes` (little-endian), if it is there. Real-time: yes.
pub fn read_u16(bytes: &[u8], offset: usize) -> Option<u16> {
    Some(u16::from_le_bytes([
        *bytes.get(offset)?,
        *bytes.get(offset + 1)?,
    ]))
}

/// Writes `value` at `offset` of `bytes` (little-endian); false if it does not fit.
/// Real-time: yes.
pub fn write_i16(bytes: &mut [u8], offset: usize, value: i16) -> bool {
    match bytes.get_mut(offset..offset + 2) {
        Some(b) => {
            b.copy_from_slice(&value.to_le_bytes());
            true
        }
        None => false,
    }
}

/// A DAC code as the terminal's INT16, clamped to ±0x7FFF. Real-time: yes.
pub fn output_code(code: i32) -> i16 {
    code.clamp(-(i16::MAX as i32), i16::MAX as i32) as i16
}

/// The encoder's 16-bit counter unwrapped to an i64: each reading adds the signed 16-bit
/// difference from the one before, so the count is continuous as long as the joint moves
/// less than 32 767 counts between two readings (at 200 Hz and the rig's 70 028 counts/rad:
/// 93 rad/s). The first reading is taken as a signed 16-bit count (a joint at rest near zero
/// at power-up reads near zero, either side). Real-time: yes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CounterUnwrap {
    last: Option<u16>,
    count: i64,
}

impl CounterUnwrap {
    /// The count after the raw reading `raw`. Real-time: yes.
    pub fn update(&mut self, raw: u16) -> i64 {
        self.count = match self.last {
            None => raw as i16 as i64,
            Some(last) => self.count + raw.wrapping_sub(last) as i16 as i64,
        };
        self.last = Some(raw);
        self.count
    }
}

/// Round trips of the exchanges (ns): newest, smallest, largest, and a fixed-size histogram
/// for the median (1 µs bins up to 10 ms, the rest in the last bin), filled without
/// allocating. Real-time: yes (after [`RttStats::new`]).
pub struct RttStats {
    /// The newest round trip (ns).
    pub last_ns: u64,
    /// The smallest so far (ns).
    pub min_ns: u64,
    /// The largest so far (ns).
    pub max_ns: u64,
    /// Round trips recorded.
    pub count: u64,
    bins: Box<[u32; RTT_BINS]>,
}

const RTT_BINS: usize = 10_000;

impl Default for RttStats {
    fn default() -> Self {
        Self::new()
    }
}

impl RttStats {
    /// Not real-time (allocates the histogram).
    pub fn new() -> Self {
        RttStats {
            last_ns: 0,
            min_ns: u64::MAX,
            max_ns: 0,
            count: 0,
            bins: Box::new([0; RTT_BINS]),
        }
    }

    /// Records one round trip (ns). Real-time: yes.
    pub fn record(&mut self, rtt_ns: u64) {
        self.last_ns = rtt_ns;
        self.min_ns = self.min_ns.min(rtt_ns);
        self.max_ns = self.max_ns.max(rtt_ns);
        self.count += 1;
        let bin = ((rtt_ns / 1000) as usize).min(RTT_BINS - 1);
        self.bins[bin] = self.bins[bin].saturating_add(1);
    }

    /// The median to the microsecond (the upper edge of its bin, ns); None before the first.
    pub fn median_ns(&self) -> Option<u64> {
        if self.count == 0 {
            return None;
        }
        let half = self.count.div_ceil(2);
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += n as u64;
            if seen >= half {
                return Some((i as u64 + 1) * 1000);
            }
        }
        Some(self.max_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn expected() -> Vec<EthercatDevice> {
        EthercatConfig::rig_segment(440_000, 4.4).devices
    }

    fn found_as_expected() -> Vec<FoundDevice> {
        expected()
            .into_iter()
            .map(|d| FoundDevice {
                name: d.name,
                vendor_id: d.vendor_id,
                product_code: d.product_code,
                input_bytes: d.input_bytes,
                output_bytes: d.output_bytes,
            })
            .collect()
    }

    #[test]
    fn the_rig_segment_passes_the_check() {
        assert_eq!(check_segment(&found_as_expected(), &expected()), Ok(()));
    }

    #[test]
    fn a_wrong_product_names_the_position_and_both_devices() {
        let mut found = found_as_expected();
        found[2].name = "EL4102".into();
        found[2].product_code = 0x1006_3052;
        let e = check_segment(&found, &expected()).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("position 2"), "{text}");
        assert!(text.contains("expected EL4132"), "{text}");
        assert!(text.contains("product 0x10243052"), "{text}");
        assert!(text.contains("found EL4102"), "{text}");
        assert!(text.contains("product 0x10063052"), "{text}");
        // The vendor counts too.
        let mut found = found_as_expected();
        found[0].vendor_id = 0x9a;
        let e = check_segment(&found, &expected()).unwrap_err();
        assert!(
            matches!(e, SegmentMismatch::Identity { position: 0, .. }),
            "{e}"
        );
    }

    #[test]
    fn a_missing_or_extra_device_is_a_count_mismatch() {
        let mut found = found_as_expected();
        found.pop();
        let e = check_segment(&found, &expected()).unwrap_err().to_string();
        assert!(
            e.contains("the bus has 3 devices (EK1100, EL5101, EL4132)"),
            "{e}"
        );
        assert!(e.contains("expects 4"), "{e}");
        let mut found = found_as_expected();
        found.push(found[1].clone());
        let e = check_segment(&found, &expected()).unwrap_err();
        assert!(matches!(e, SegmentMismatch::Count { found: 5, .. }), "{e}");
    }

    #[test]
    fn a_different_process_image_is_refused() {
        // An EL5101 on its 32-bit PDOs maps more bytes than the legacy layout.
        let mut found = found_as_expected();
        found[1].input_bytes = 10;
        let e = check_segment(&found, &expected()).unwrap_err().to_string();
        assert!(
            e.contains("position 1 (EL5101): its inputs are 10 bytes"),
            "{e}"
        );
        assert!(
            e.contains("ethercat.devices[1].input_bytes expects 5"),
            "{e}"
        );
    }

    #[test]
    fn the_counter_unwraps_across_both_ends() {
        let mut u = CounterUnwrap::default();
        assert_eq!(u.update(0), 0);
        assert_eq!(u.update(30_000), 30_000);
        assert_eq!(u.update(60_000), 60_000);
        // 60 000 → 4 464 is +10 000 through the wrap.
        assert_eq!(u.update(4_464), 70_000);
        // 4 464 → 65 535 is −4 465 through the wrap.
        assert_eq!(u.update(65_535), 65_535);
        let mut u = CounterUnwrap::default();
        // A first reading just below zero is negative.
        assert_eq!(u.update(65_531), -5);
        assert_eq!(u.update(3), 3);
        // Down through zero, many times round.
        let mut raw = 3u16;
        let mut want = 3i64;
        for _ in 0..100 {
            raw = raw.wrapping_sub(20_000);
            want -= 20_000;
            assert_eq!(u.update(raw), want);
        }
    }

    #[test]
    fn signals_are_read_and_written_little_endian_in_bounds() {
        let inputs = [0x00, 0x34, 0x12, 0xFF, 0xFF];
        assert_eq!(read_u16(&inputs, 1), Some(0x1234));
        assert_eq!(read_u16(&inputs, 3), Some(0xFFFF));
        assert_eq!(read_u16(&inputs, 4), None);
        let mut out = [0u8; 4];
        assert!(write_i16(&mut out, 2, -2));
        assert_eq!(out, [0, 0, 0xFE, 0xFF]);
        assert!(!write_i16(&mut out, 3, 1));
        assert_eq!(output_code(40_000), 32_767);
        assert_eq!(output_code(-40_000), -32_767);
        assert_eq!(output_code(-5), -5);
    }

    #[test]
    fn round_trip_statistics() {
        let mut s = RttStats::new();
        assert_eq!(s.median_ns(), None);
        for r in [50_000, 120_000, 80_400, 60_000, 20_000_000] {
            s.record(r);
        }
        assert_eq!(
            (s.min_ns, s.max_ns, s.last_ns),
            (50_000, 20_000_000, 20_000_000)
        );
        assert_eq!(s.median_ns(), Some(81_000));
    }
}
