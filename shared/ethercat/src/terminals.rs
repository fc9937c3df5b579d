//! The four Beckhoff terminals of the segment, as data (identity, strings, SyncManagers, PDOs)
//! a MainDevice-side configuration check can name, their process-data layouts and unit
//! conversions, and their behaviour between frames against the plant ([`TerminalIo`]).

/// Beckhoff Automation's EtherCAT vendor id.
pub const BECKHOFF_VENDOR_ID: u32 = 0x0000_0002;

/// What identifies a SubDevice (SII words 0x08–0x0D; CoE 0x1018).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    /// Vendor id.
    pub vendor_id: u32,
    /// Product code.
    pub product_code: u32,
    /// Revision number.
    pub revision: u32,
}

/// Which terminal a catalogue entry is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TerminalKind {
    /// EtherCAT coupler: no process data.
    Ek1100,
    /// One incremental encoder channel, 16-bit counter.
    El5101,
    /// Two analog outputs, ±10 V, 16 bit.
    El4132,
    /// Two differential analog inputs, ±10 V, 16 bit.
    El3102,
}

/// One entry of a PDO mapping (SII TXPDO/RXPDO entry).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoEntry {
    /// Object index (0 for a gap).
    pub index: u16,
    /// Object subindex.
    pub subindex: u8,
    /// CoE data type code (0x03 INT16, 0x05 UINT8, 0x06 UINT16).
    pub data_type: u8,
    /// Length in bits.
    pub bits: u8,
}

/// One PDO of the default assignment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pdo {
    /// PDO index (0x16xx outputs, 0x1Axx inputs).
    pub index: u16,
    /// The SyncManager it is assigned to (2 outputs, 3 inputs).
    pub sync_manager: u8,
    /// Its entries, in order.
    pub entries: &'static [PdoEntry],
}

impl Pdo {
    /// Sum of the entries' bit lengths.
    pub const fn bits(&self) -> u32 {
        let mut sum = 0;
        let mut i = 0;
        while i < self.entries.len() {
            sum += self.entries[i].bits as u32;
            i += 1;
        }
        sum
    }
}

/// A SyncManager as the SII describes it (and as the terminal checks it at PRE-OP→SAFE-OP).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncManagerSpec {
    /// Physical start address.
    pub start: u16,
    /// Length in bytes (process-data SMs: the PDO bytes).
    pub length: u16,
    /// Control byte (mode, direction, interrupts, watchdog bit 6).
    pub control: u8,
    /// SII enable byte (bit 0 enable).
    pub enable: u8,
    /// SII type: 1 mailbox out, 2 mailbox in, 3 outputs, 4 inputs.
    pub sm_type: u8,
}

/// A terminal of the catalogue.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TerminalSpec {
    /// Which terminal.
    pub kind: TerminalKind,
    /// Identity as seen on real units.
    pub identity: Identity,
    /// Order code: SII string 1, the name SOEM gives the SubDevice.
    pub order_code: &'static str,
    /// ESI group type (SII string 2).
    pub group: &'static str,
    /// Long name (SII string 3, the GENERAL name ethercrab uses).
    pub long_name: &'static str,
    /// E-bus current (mA; negative: feeds the E-bus).
    pub ebus_current_ma: i16,
    /// SII GENERAL physical ports, a nibble per port (1 MII, 3 E-bus).
    pub physical_ports: u16,
    /// DL status (0x0110) the terminal reports: its open ports on the line.
    pub dl_status: u16,
    /// Outputs (master → terminal), SyncManager 2.
    pub rx_pdos: &'static [Pdo],
    /// Inputs (terminal → master), SyncManager 3.
    pub tx_pdos: &'static [Pdo],
    /// Whether the terminal's SM2 runs the SyncManager watchdog (control bit 6).
    pub sm_watchdog: bool,
}

/// The mailbox SyncManagers' place (kept in the SII so SM2/SM3 keep their indices, though no
/// terminal here offers a mailbox).
const SM0_START: u16 = 0x1000;
const SM1_START: u16 = 0x1080;
const MAILBOX_LEN: u16 = 128;
/// Process-data SyncManagers, as on a real EL3004.
pub const SM2_START: u16 = 0x1100;
/// Inputs SyncManager start.
pub const SM3_START: u16 = 0x1180;

impl TerminalSpec {
    /// Output bits (SM2).
    pub const fn output_bits(&self) -> u32 {
        pdo_bits(self.rx_pdos)
    }

    /// Input bits (SM3).
    pub const fn input_bits(&self) -> u32 {
        pdo_bits(self.tx_pdos)
    }

    /// Output bytes (SM2 length).
    pub const fn output_bytes(&self) -> u16 {
        self.output_bits().div_ceil(8) as u16
    }

    /// Input bytes (SM3 length).
    pub const fn input_bytes(&self) -> u16 {
        self.input_bits().div_ceil(8) as u16
    }

    /// The four SyncManagers of the SII (none for the coupler).
    pub fn sync_managers(&self) -> Option<[SyncManagerSpec; 4]> {
        if self.kind == TerminalKind::Ek1100 {
            return None;
        }
        let enable = |len: u16| u8::from(len > 0);
        Some([
            SyncManagerSpec {
                start: SM0_START,
                length: MAILBOX_LEN,
                control: 0x26,
                enable: 0x01,
                sm_type: 1,
            },
            SyncManagerSpec {
                start: SM1_START,
                length: MAILBOX_LEN,
                control: 0x22,
                enable: 0x01,
                sm_type: 2,
            },
            SyncManagerSpec {
                start: SM2_START,
                length: self.output_bytes(),
                control: if self.sm_watchdog { 0x64 } else { 0x24 },
                enable: enable(self.output_bytes()),
                sm_type: 3,
            },
            SyncManagerSpec {
                start: SM3_START,
                length: self.input_bytes(),
                control: 0x20,
                enable: enable(self.input_bytes()),
                sm_type: 4,
            },
        ])
    }
}

const fn pdo_bits(pdos: &[Pdo]) -> u32 {
    let mut sum = 0;
    let mut i = 0;
    while i < pdos.len() {
        sum += pdos[i].bits();
        i += 1;
    }
    sum
}

const UINT8: u8 = 0x05;
const UINT16: u8 = 0x06;
const INT16: u8 = 0x03;

/// Ports 0 and 1 open, PDI operational (the EK1100's real value): a terminal with a
/// neighbour downstream.
const DL_STATUS_THROUGH: u16 = 0x5A31;
/// Port 0 only: the end of the line.
const DL_STATUS_LAST: u16 = 0x5611;

/// The coupler.
pub const EK1100: TerminalSpec = TerminalSpec {
    kind: TerminalKind::Ek1100,
    identity: Identity {
        vendor_id: BECKHOFF_VENDOR_ID,
        product_code: 0x044C_2C52,
        revision: 0x0012_0000,
    },
    order_code: "EK1100",
    group: "SystemBk",
    long_name: "EK1100 EtherCAT Coupler (2A E-Bus)",
    ebus_current_ma: -2000,
    // RJ45 in (MII), E-bus to the terminals, RJ45 out (MII).
    physical_ports: 0x0131,
    dl_status: DL_STATUS_THROUGH,
    rx_pdos: &[],
    tx_pdos: &[],
    sm_watchdog: false,
};

/// The encoder terminal, legacy layout (rev 0x03FD0000): 3 bytes out, 5 bytes in.
pub const EL5101: TerminalSpec = TerminalSpec {
    kind: TerminalKind::El5101,
    identity: Identity {
        vendor_id: BECKHOFF_VENDOR_ID,
        product_code: 0x13ED_3052,
        revision: 0x03FD_0000,
    },
    order_code: "EL5101",
    group: "Measuring",
    long_name: "EL5101 1Ch. Inc. Encoder 5V",
    ebus_current_ma: 130,
    physical_ports: 0x0033,
    dl_status: DL_STATUS_THROUGH,
    rx_pdos: &[Pdo {
        index: 0x1600,
        sync_manager: 2,
        entries: &[
            PdoEntry {
                index: 0x7000,
                subindex: 1,
                data_type: UINT8,
                bits: 8,
            },
            PdoEntry {
                index: 0x7000,
                subindex: 2,
                data_type: UINT16,
                bits: 16,
            },
        ],
    }],
    tx_pdos: &[Pdo {
        index: 0x1A00,
        sync_manager: 3,
        entries: &[
            PdoEntry {
                index: 0x6000,
                subindex: 1,
                data_type: UINT8,
                bits: 8,
            },
            PdoEntry {
                index: 0x6000,
                subindex: 2,
                data_type: UINT16,
                bits: 16,
            },
            PdoEntry {
                index: 0x6000,
                subindex: 3,
                data_type: UINT16,
                bits: 16,
            },
        ],
    }],
    sm_watchdog: false,
};

/// The analog output terminal: two INT16 outputs.
pub const EL4132: TerminalSpec = TerminalSpec {
    kind: TerminalKind::El4132,
    identity: Identity {
        vendor_id: BECKHOFF_VENDOR_ID,
        product_code: 0x1024_3052,
        revision: 0x03FB_0000,
    },
    order_code: "EL4132",
    group: "AnaOut",
    long_name: "EL4132 2Ch. Ana. Output +/-10V, 16bit",
    ebus_current_ma: 210,
    physical_ports: 0x0033,
    dl_status: DL_STATUS_THROUGH,
    rx_pdos: &[
        Pdo {
            index: 0x1600,
            sync_manager: 2,
            entries: &[PdoEntry {
                index: 0x3001,
                subindex: 1,
                data_type: INT16,
                bits: 16,
            }],
        },
        Pdo {
            index: 0x1601,
            sync_manager: 2,
            entries: &[PdoEntry {
                index: 0x3002,
                subindex: 1,
                data_type: INT16,
                bits: 16,
            }],
        },
    ],
    tx_pdos: &[],
    // An output terminal must not keep driving when its master is gone.
    sm_watchdog: true,
};

/// The analog input terminal: status byte + INT16 per channel.
pub const EL3102: TerminalSpec = TerminalSpec {
    kind: TerminalKind::El3102,
    identity: Identity {
        vendor_id: BECKHOFF_VENDOR_ID,
        product_code: 0x0C1E_3052,
        revision: 0x0014_0000,
    },
    order_code: "EL3102",
    group: "AnaIn",
    long_name: "EL3102 2Ch. Ana. Input +/-10V, Diff.",
    ebus_current_ma: 130,
    physical_ports: 0x0033,
    dl_status: DL_STATUS_LAST,
    rx_pdos: &[],
    tx_pdos: &[
        Pdo {
            index: 0x1A00,
            sync_manager: 3,
            entries: &[
                PdoEntry {
                    index: 0x3101,
                    subindex: 1,
                    data_type: UINT8,
                    bits: 8,
                },
                PdoEntry {
                    index: 0x3101,
                    subindex: 2,
                    data_type: INT16,
                    bits: 16,
                },
            ],
        },
        Pdo {
            index: 0x1A01,
            sync_manager: 3,
            entries: &[
                PdoEntry {
                    index: 0x3102,
                    subindex: 1,
                    data_type: UINT8,
                    bits: 8,
                },
                PdoEntry {
                    index: 0x3102,
                    subindex: 2,
                    data_type: INT16,
                    bits: 16,
                },
            ],
        },
    ],
    sm_watchdog: false,
};

/// The segment, in line order from the MainDevice.
pub const SEGMENT: [&TerminalSpec; 4] = [&EK1100, &EL5101, &EL4132, &EL3102];

/// Line position of each terminal in [`SEGMENT`].
pub mod position {
    /// The coupler.
    pub const EK1100: usize = 0;
    /// The encoder terminal.
    pub const EL5101: usize = 1;
    /// The analog output terminal.
    pub const EL4132: usize = 2;
    /// The analog input terminal.
    pub const EL3102: usize = 3;
}

/// Byte offsets inside each terminal's own process data.
pub mod pdo {
    /// EL5101 inputs: status byte.
    pub const EL5101_STATUS: usize = 0;
    /// EL5101 inputs: counter value, u16 LE.
    pub const EL5101_COUNTER: usize = 1;
    /// EL5101 inputs: latch value, u16 LE.
    pub const EL5101_LATCH: usize = 3;
    /// EL5101 outputs: control byte (bit 2: set counter, on its rising edge).
    pub const EL5101_CONTROL: usize = 0;
    /// EL5101 outputs: the value "set counter" loads, u16 LE.
    pub const EL5101_SET_VALUE: usize = 1;
    /// EL5101 control bit 2 / status bit 2 (set counter / its acknowledge).
    pub const EL5101_SET_COUNTER_BIT: u8 = 1 << 2;
    /// EL4132 outputs: channel 1, i16 LE.
    pub const EL4132_CH1: usize = 0;
    /// EL4132 outputs: channel 2, i16 LE.
    pub const EL4132_CH2: usize = 2;
    /// EL3102 inputs: channel 1 status byte.
    pub const EL3102_CH1_STATUS: usize = 0;
    /// EL3102 inputs: channel 1 value, i16 LE.
    pub const EL3102_CH1_VALUE: usize = 1;
    /// EL3102 inputs: channel 2 status byte.
    pub const EL3102_CH2_STATUS: usize = 3;
    /// EL3102 inputs: channel 2 value, i16 LE.
    pub const EL3102_CH2_VALUE: usize = 4;
    /// EL3102 status: underrange.
    pub const EL3102_UNDERRANGE: u8 = 1 << 0;
    /// EL3102 status: overrange.
    pub const EL3102_OVERRANGE: u8 = 1 << 1;
    /// EL3102 status: error (set with either range bit, or a signal that is not a number).
    pub const EL3102_ERROR: u8 = 1 << 6;
}

/// Which way process data flows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Terminal → MainDevice.
    Inputs,
    /// MainDevice → terminal.
    Outputs,
}

/// One terminal's share of the process image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageSpan {
    /// Line position in [`SEGMENT`].
    pub position: usize,
    /// Inputs or outputs.
    pub direction: Direction,
    /// Byte offset in the process image.
    pub offset: usize,
    /// Bytes.
    pub len: usize,
}

/// The process image as ethercrab maps one group of the whole segment: all inputs in line
/// order, then all outputs (EL5101 in 0..5, EL3102 in 5..11, EL5101 out 11..14, EL4132 out
/// 14..18). SOEM maps outputs first instead.
pub fn ethercrab_image() -> [ImageSpan; 4] {
    let mut spans = [ImageSpan {
        position: 0,
        direction: Direction::Inputs,
        offset: 0,
        len: 0,
    }; 4];
    let mut n = 0;
    let mut offset = 0;
    for direction in [Direction::Inputs, Direction::Outputs] {
        for (position, t) in SEGMENT.iter().enumerate() {
            let len = match direction {
                Direction::Inputs => t.input_bytes(),
                Direction::Outputs => t.output_bytes(),
            } as usize;
            if len > 0 && n < spans.len() {
                spans[n] = ImageSpan {
                    position,
                    direction,
                    offset,
                    len,
                };
                n += 1;
                offset += len;
            }
        }
    }
    spans
}

/// Full scale of the ±10 V analog terminals (V).
pub const ANALOG_FULL_SCALE_V: f64 = 10.0;
/// The code at full scale: ±10 V ↔ ±0x7FFF.
pub const ANALOG_FULL_SCALE_CODE: i16 = 0x7FFF;

/// An analog code as volts (±0x7FFF ↔ ±10 V; −0x8000 reads slightly below −10 V, as on the
/// terminal).
pub fn analog_code_to_volts(code: i16) -> f64 {
    code as f64 * ANALOG_FULL_SCALE_V / ANALOG_FULL_SCALE_CODE as f64
}

/// The nearest analog code to a voltage, clipped at ±10 V; NaN gives 0.
pub fn analog_volts_to_code(volts: f64) -> i16 {
    if !volts.is_finite() {
        return 0;
    }
    let c = (volts / ANALOG_FULL_SCALE_V * ANALOG_FULL_SCALE_CODE as f64).round();
    c.clamp(
        -(ANALOG_FULL_SCALE_CODE as f64),
        ANALOG_FULL_SCALE_CODE as f64,
    ) as i16
}

/// The simulated terminals' wiring to the rig: what the terminal models need besides the
/// frames. Kept in one place so that the MainDevice side's `[ethercat]` configuration table
/// can feed it later; today rig-sim fills it from `encoder.counts_per_rev` and
/// `torque_sensor.range_nm` mapped onto ±10 V.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentParams {
    /// Quadrature counts the EL5101 counts per joint revolution.
    pub encoder_counts_per_rev: u32,
    /// Wrist torque per volt of the force/torque amplifier's analog output, wired to the
    /// EL3102's channel 1 (N·m/V).
    pub torque_nm_per_volt: f64,
}

/// Why [`SegmentParams::new`] refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ParamsError {
    /// The encoder must count at least one count per revolution.
    #[error("encoder_counts_per_rev must be at least 1, got {0}")]
    CountsPerRev(u32),
    /// The torque scaling must be a finite positive number.
    #[error("torque_nm_per_volt must be finite and > 0, got {0}")]
    TorqueScale(f64),
}

impl SegmentParams {
    /// The wiring, checked: counts per joint revolution ≥ 1, N·m per volt finite and > 0.
    pub fn new(encoder_counts_per_rev: u32, torque_nm_per_volt: f64) -> Result<Self, ParamsError> {
        if encoder_counts_per_rev == 0 {
            return Err(ParamsError::CountsPerRev(encoder_counts_per_rev));
        }
        if !(torque_nm_per_volt.is_finite() && torque_nm_per_volt > 0.0) {
            return Err(ParamsError::TorqueScale(torque_nm_per_volt));
        }
        Ok(SegmentParams {
            encoder_counts_per_rev,
            torque_nm_per_volt,
        })
    }
}

/// What the plant's sensors show at an instant, in SI units.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SensorSignals {
    /// The joint angle as the encoder resolves it (rad, zero at power-up).
    pub joint_angle_rad: f64,
    /// The wrist torque as the force/torque sensor measures it, with its noise and range
    /// (N·m).
    pub wrist_torque_nm: f64,
}

/// The plant side of the terminals: what the segment asks of the rig between frames.
pub trait TerminalIo {
    /// The sensors at `t_ns`: called once per process-data frame, as it passes the input
    /// terminals (before the frame reads their inputs).
    fn sample_inputs(&mut self, t_ns: u64) -> SensorSignals;

    /// Analog output `channel` (0: EL4132 channel 1, 1: channel 2) drives `volts` from `t_ns`
    /// on. Called at every refresh of the outputs (each process-data write, even with the
    /// same value), and with 0 V when the terminal leaves OP or its watchdog expires (then
    /// `t_ns` is the expiry instant, which may be before the frame being processed).
    fn set_output_v(&mut self, channel: usize, volts: f64, t_ns: u64);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pdo_sizes_are_the_legacy_layouts() {
        assert_eq!((EL5101.output_bytes(), EL5101.input_bytes()), (3, 5));
        assert_eq!((EL4132.output_bytes(), EL4132.input_bytes()), (4, 0));
        assert_eq!((EL3102.output_bytes(), EL3102.input_bytes()), (0, 6));
        assert_eq!((EK1100.output_bytes(), EK1100.input_bytes()), (0, 0));
    }

    #[test]
    fn ethercrab_image_puts_inputs_first() {
        let spans = ethercrab_image();
        let got: Vec<_> = spans
            .iter()
            .map(|s| (s.position, s.direction, s.offset, s.len))
            .collect();
        assert_eq!(
            got,
            vec![
                (position::EL5101, Direction::Inputs, 0, 5),
                (position::EL3102, Direction::Inputs, 5, 6),
                (position::EL5101, Direction::Outputs, 11, 3),
                (position::EL4132, Direction::Outputs, 14, 4),
            ]
        );
    }

    #[test]
    fn analog_codes_round_trip_and_clip() {
        assert_eq!(analog_volts_to_code(10.0), 0x7FFF);
        assert_eq!(analog_volts_to_code(-12.0), -0x7FFF);
        assert_eq!(analog_volts_to_code(f64::NAN), 0);
        assert_eq!(analog_volts_to_code(5.0), 16384);
        assert!((analog_code_to_volts(analog_volts_to_code(3.3)) - 3.3).abs() < 1e-3);
    }

    #[test]
    fn params_refuse_nonsense() {
        assert!(SegmentParams::new(0, 0.4).is_err());
        assert!(SegmentParams::new(4096, 0.0).is_err());
        assert!(SegmentParams::new(4096, f64::NAN).is_err());
        assert!(SegmentParams::new(4096, 0.44).is_ok());
    }
}
