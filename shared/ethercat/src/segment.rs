//! A line of emulated ESCs answering EtherCAT frames.
//!
//! Each SubDevice has a 64 KiB memory (registers and process RAM) and handles every datagram
//! of a frame once, in line order, as it passes: auto-increment (AP), configured-address (FP),
//! broadcast (B) and logical (L, through its FMMUs) addressing, with the working counter each
//! command earns (ETG1000.4). Register side effects follow the ESC datasheet where a
//! MainDevice depends on them: the SII EEPROM interface (0x0500–0x050F), AL control/status
//! (0x0120/0x0130/0x0134), SyncManagers (0x0800) and FMMUs (0x0600), the SM watchdog
//! (0x0400/0x0420/0x0440/0x0442). No distributed clocks (0x0008 bit 2 clear), no mailbox.
//!
//! The reply leaves with bit 1 of the first source-MAC octet set, as real ESCs mark it, and a
//! frame already carrying that bit (a reply, possibly our own) is not processed again.

use crate::sii;
use crate::terminals::{
    analog_code_to_volts, analog_volts_to_code, pdo, SegmentParams, SensorSignals, SyncManagerSpec,
    TerminalIo, TerminalKind, TerminalSpec, SEGMENT,
};

/// EtherType of EtherCAT frames.
pub const ETHERTYPE: u16 = 0x88A4;
const ETH_HEADER: usize = 14;
const ECAT_HEADER: usize = 2;
const DATAGRAM_HEADER: usize = 10;
const WKC_LEN: usize = 2;
const MEMORY: usize = 0x1_0000;

/// Command codes (ETG1000.4 Table 14).
pub mod cmd {
    /// No operation.
    pub const NOP: u8 = 0;
    /// Auto-increment physical read.
    pub const APRD: u8 = 1;
    /// Auto-increment physical write.
    pub const APWR: u8 = 2;
    /// Auto-increment physical read-write.
    pub const APRW: u8 = 3;
    /// Configured-address physical read.
    pub const FPRD: u8 = 4;
    /// Configured-address physical write.
    pub const FPWR: u8 = 5;
    /// Configured-address physical read-write.
    pub const FPRW: u8 = 6;
    /// Broadcast read.
    pub const BRD: u8 = 7;
    /// Broadcast write.
    pub const BWR: u8 = 8;
    /// Broadcast read-write.
    pub const BRW: u8 = 9;
    /// Logical read.
    pub const LRD: u8 = 10;
    /// Logical write.
    pub const LWR: u8 = 11;
    /// Logical read-write.
    pub const LRW: u8 = 12;
    /// Auto-increment read, multiple write.
    pub const ARMW: u8 = 13;
    /// Configured-address read, multiple write.
    pub const FRMW: u8 = 14;
}

/// ESC registers the emulation gives meaning to.
pub mod reg {
    /// ESC type (u8).
    pub const TYPE: u16 = 0x0000;
    /// ESC revision (u8).
    pub const REVISION: u16 = 0x0001;
    /// Port descriptor (u8).
    pub const PORT_DESCRIPTOR: u16 = 0x0007;
    /// ESC features supported (u16; bit 2 DC).
    pub const FEATURES: u16 = 0x0008;
    /// Configured station address (u16).
    pub const STATION_ADDRESS: u16 = 0x0010;
    /// Configured station alias (u16).
    pub const STATION_ALIAS: u16 = 0x0012;
    /// DL status (u16).
    pub const DL_STATUS: u16 = 0x0110;
    /// AL control (u16).
    pub const AL_CONTROL: u16 = 0x0120;
    /// AL status (u16).
    pub const AL_STATUS: u16 = 0x0130;
    /// AL status code (u16).
    pub const AL_STATUS_CODE: u16 = 0x0134;
    /// PDI control (u8).
    pub const PDI_CONTROL: u16 = 0x0140;
    /// Watchdog divider (u16).
    pub const WD_DIVIDER: u16 = 0x0400;
    /// PDI watchdog time (u16).
    pub const WD_PDI: u16 = 0x0410;
    /// SyncManager watchdog time (u16).
    pub const WD_SM: u16 = 0x0420;
    /// SyncManager watchdog status (u16; bit 0 = 0: expired).
    pub const WD_SM_STATUS: u16 = 0x0440;
    /// SyncManager watchdog expiry counter (u8).
    pub const WD_SM_COUNTER: u16 = 0x0442;
    /// SII access owner (u8).
    pub const SII_CONFIG: u16 = 0x0500;
    /// SII control/status (u16).
    pub const SII_CONTROL: u16 = 0x0502;
    /// SII word address (u32).
    pub const SII_ADDRESS: u16 = 0x0504;
    /// SII data (4 or 8 bytes).
    pub const SII_DATA: u16 = 0x0508;
    /// FMMU 0 (16 bytes each).
    pub const FMMU0: u16 = 0x0600;
    /// SyncManager 0 (8 bytes each).
    pub const SM0: u16 = 0x0800;
}

/// Power-up values: an ESC type and revision, no DC (bit 2 clear) so neither MainDevice
/// starts DC, watchdog divider 2498 (100 µs ticks) and both watchdogs at 1000 ticks (100 ms).
const ESC_TYPE: u8 = 0x11;
const ESC_REVISION: u8 = 0x00;
const PORT_DESCRIPTOR: u8 = 0x0F;
const FEATURES: u16 = 0x00F0;
const WD_DIVIDER_DEFAULT: u16 = 0x09C2;
const WD_TIME_DEFAULT: u16 = 0x03E8;
/// SII control bit 6: this ESC reads 8 bytes per request (a capability, read-only).
const SII_READ_8: u16 = 1 << 6;
const SII_READ: u16 = 1 << 8;
const SII_CMD_MASK: u16 = 0x0700;

/// AL status codes (ETG1000.6 Table 11).
pub mod al_code {
    /// No error.
    pub const NONE: u16 = 0x0000;
    /// Unspecified error.
    pub const UNSPECIFIED: u16 = 0x0001;
    /// Invalid requested state change.
    pub const INVALID_STATE_CHANGE: u16 = 0x0011;
    /// Unknown requested state.
    pub const UNKNOWN_STATE: u16 = 0x0012;
    /// Bootstrap not supported.
    pub const BOOTSTRAP_NOT_SUPPORTED: u16 = 0x0013;
    /// Invalid mailbox configuration (PRE-OP).
    pub const INVALID_MAILBOX_CONFIG: u16 = 0x0016;
    /// Invalid sync manager configuration.
    pub const INVALID_SM_CONFIG: u16 = 0x0017;
    /// Sync manager watchdog.
    pub const SM_WATCHDOG: u16 = 0x001B;
    /// Invalid output configuration.
    pub const INVALID_OUTPUT_CONFIG: u16 = 0x001D;
    /// Invalid input configuration.
    pub const INVALID_INPUT_CONFIG: u16 = 0x001E;
}

/// The application-layer state of a SubDevice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlState {
    /// INIT (1).
    Init = 1,
    /// PRE-OPERATIONAL (2).
    PreOp = 2,
    /// BOOTSTRAP (3): never entered here.
    Boot = 3,
    /// SAFE-OPERATIONAL (4): inputs valid, outputs held safe.
    SafeOp = 4,
    /// OPERATIONAL (8).
    Op = 8,
}

impl AlState {
    fn from_bits(v: u8) -> Option<AlState> {
        match v & 0x0F {
            1 => Some(AlState::Init),
            2 => Some(AlState::PreOp),
            3 => Some(AlState::Boot),
            4 => Some(AlState::SafeOp),
            8 => Some(AlState::Op),
            _ => None,
        }
    }

    fn exchanges_process_data(self) -> bool {
        matches!(self, AlState::SafeOp | AlState::Op)
    }
}

/// Why a fault injection was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FaultError {
    /// No SubDevice at that position.
    #[error("no SubDevice at position {position} (the segment has {len})")]
    NoSuchPosition {
        /// The position asked for.
        position: usize,
        /// SubDevices on the segment.
        len: usize,
    },
    /// A local fault takes a terminal down to SAFE-OP or INIT only.
    #[error("a terminal falls to SAFE-OP or INIT on a local fault, not to {0:?}")]
    State(AlState),
}

/// The SyncManager watchdog of one SubDevice: armed by the first write to SM2, re-armed by
/// every one after.
#[derive(Debug, Clone, Copy, Default)]
struct SmWatchdog {
    last_write_ns: Option<u64>,
    expired: bool,
}

/// Per-terminal state the ESC memory does not hold.
#[derive(Debug, Clone, Copy, Default)]
struct Model {
    /// EL5101: counter = encoder counts − offset (wrapping to 16 bits).
    counter_offset: i64,
    last_counts: i64,
    prev_control: u8,
    set_ack: bool,
    /// EL4132: the volts last handed to the plant, per channel.
    applied_v: [f64; 2],
}

struct SubDevice {
    spec: &'static TerminalSpec,
    mem: Box<[u8]>,
    sii: Vec<u8>,
    state: AlState,
    error: bool,
    sms: Option<[SyncManagerSpec; 4]>,
    watchdog: SmWatchdog,
    expiries: u64,
    model: Model,
    /// Fault injection: process-data frames this SubDevice still misses.
    skip_process_data: u32,
    /// Set while a frame is processed: SM2 was written by it.
    sm2_written: bool,
}

impl SubDevice {
    fn new(spec: &'static TerminalSpec) -> Self {
        let sii = sii::image(spec);
        let mut d = SubDevice {
            spec,
            mem: vec![0u8; MEMORY].into_boxed_slice(),
            sii,
            state: AlState::Init,
            error: false,
            sms: spec.sync_managers(),
            watchdog: SmWatchdog::default(),
            expiries: 0,
            model: Model::default(),
            skip_process_data: 0,
            sm2_written: false,
        };
        d.mem[reg::TYPE as usize] = ESC_TYPE;
        d.mem[reg::REVISION as usize] = ESC_REVISION;
        d.mem[reg::PORT_DESCRIPTOR as usize] = PORT_DESCRIPTOR;
        d.put16(reg::FEATURES, FEATURES);
        d.put16(reg::DL_STATUS, spec.dl_status);
        let w0 = [d.sii[0], d.sii[1]];
        d.mem[reg::PDI_CONTROL as usize] = w0[0];
        d.mem[reg::PDI_CONTROL as usize + 1] = w0[1];
        let alias = [d.sii[8], d.sii[9]];
        d.mem[reg::STATION_ALIAS as usize] = alias[0];
        d.mem[reg::STATION_ALIAS as usize + 1] = alias[1];
        d.put16(reg::WD_DIVIDER, WD_DIVIDER_DEFAULT);
        d.put16(reg::WD_PDI, WD_TIME_DEFAULT);
        d.put16(reg::WD_SM, WD_TIME_DEFAULT);
        d.put16(reg::WD_SM_STATUS, 1);
        d.put16(reg::SII_CONTROL, SII_READ_8);
        d.publish_al_status(al_code::NONE);
        d
    }

    fn get16(&self, addr: u16) -> u16 {
        let a = addr as usize;
        u16::from_le_bytes([self.mem[a], self.mem[(a + 1) % MEMORY]])
    }

    fn put16(&mut self, addr: u16, v: u16) {
        let a = addr as usize;
        let b = v.to_le_bytes();
        self.mem[a] = b[0];
        self.mem[(a + 1) % MEMORY] = b[1];
    }

    fn get32(&self, addr: u16) -> u32 {
        self.get16(addr) as u32 | (self.get16(addr.wrapping_add(2)) as u32) << 16
    }

    fn read_only(addr: usize) -> bool {
        matches!(addr, 0x0000..=0x000F | 0x0110..=0x0111 | 0x0130..=0x0135 | 0x0440..=0x0441)
            || ((0x0800..0x0880).contains(&addr) && addr % 8 == 5)
    }

    /// The part of `[addr, addr + len)` inside the memory.
    fn span(addr: usize, len: usize) -> (usize, usize) {
        let start = addr.min(MEMORY);
        let end = addr.saturating_add(len).min(MEMORY);
        (start, end)
    }

    fn read_into(&self, addr: usize, data: &mut [u8], or: bool) {
        let (s, e) = Self::span(addr, data.len());
        for (d, m) in data.iter_mut().zip(&self.mem[s..e]) {
            *d = if or { *d | *m } else { *m };
        }
    }

    /// A write by the MainDevice (read-only bytes keep their value); notes a write into SM2.
    fn write_from(&mut self, addr: usize, data: &[u8]) {
        let (s, e) = Self::span(addr, data.len());
        for (i, &b) in data[..e - s].iter().enumerate() {
            let a = s + i;
            if !Self::read_only(a) {
                self.mem[a] = b;
            }
        }
        if let Some(sms) = self.sms {
            let sm2 = sms[2];
            let start = self.get16(reg::SM0 + 16) as usize;
            let len = self.get16(reg::SM0 + 18) as usize;
            let enabled = self.mem[(reg::SM0 + 22) as usize] & 1 != 0;
            if sm2.length > 0 && enabled && len > 0 && s < start + len && start < e {
                self.sm2_written = true;
            }
        }
    }

    /// Side effects of a write to `[s, e)`, once the datagram is through this SubDevice.
    fn after_write(&mut self, s: usize, e: usize, now_ns: u64) {
        let touches = |r: u16, n: usize| s < r as usize + n && (r as usize) < e;
        if touches(reg::SII_CONTROL, 2) {
            self.sii_command();
        }
        if touches(reg::AL_CONTROL, 1) {
            let v = self.mem[reg::AL_CONTROL as usize];
            self.al_control(v);
        }
        if self.sm2_written {
            self.watchdog = SmWatchdog {
                last_write_ns: Some(now_ns),
                expired: false,
            };
            let st = self.get16(reg::WD_SM_STATUS) | 1;
            self.put16(reg::WD_SM_STATUS, st);
        }
    }

    fn sii_command(&mut self) {
        let ctrl = self.get16(reg::SII_CONTROL);
        if ctrl & SII_READ != 0 {
            let word = self.get32(reg::SII_ADDRESS) as usize;
            // This ESC reads 8 bytes per request (SII_READ_8).
            for i in 0..8 {
                let b = word
                    .checked_mul(2)
                    .and_then(|a| a.checked_add(i))
                    .and_then(|a| self.sii.get(a))
                    .copied()
                    .unwrap_or(0xFF);
                self.mem[reg::SII_DATA as usize + i] = b;
            }
        }
        // Commands complete at once (never busy); the read-size capability is fixed whatever
        // the MainDevice wrote, or SOEM, caching 8 bytes a read, would cache garbage.
        let ctrl = (ctrl & !(SII_CMD_MASK | 0x8000 | SII_READ_8)) | SII_READ_8;
        self.put16(reg::SII_CONTROL, ctrl);
    }

    fn publish_al_status(&mut self, code: u16) {
        let status = self.state as u16 | if self.error { 0x10 } else { 0 };
        self.put16(reg::AL_STATUS, status);
        self.put16(reg::AL_STATUS_CODE, code);
    }

    fn refuse(&mut self, code: u16) {
        self.error = true;
        self.publish_al_status(code);
    }

    fn al_control(&mut self, v: u8) {
        let ack = v & 0x10 != 0;
        if self.error && !ack {
            // An error must be acknowledged before any other request is taken.
            return;
        }
        if ack {
            self.error = false;
            self.publish_al_status(al_code::NONE);
        }
        let Some(req) = AlState::from_bits(v) else {
            self.refuse(al_code::UNKNOWN_STATE);
            return;
        };
        use AlState::*;
        let next = match (self.state, req) {
            (s, r) if s == r => Ok(r),
            (_, Init) => Ok(Init),
            (_, Boot) => Err(al_code::BOOTSTRAP_NOT_SUPPORTED),
            (Init, PreOp) => Ok(PreOp),
            (SafeOp | Op, PreOp) => Ok(PreOp),
            (PreOp, SafeOp) => self.check_process_data_sms().map(|_| SafeOp),
            (Op, SafeOp) => Ok(SafeOp),
            (SafeOp, Op) => Ok(Op),
            _ => Err(al_code::INVALID_STATE_CHANGE),
        };
        match next {
            Ok(s) => {
                self.state = s;
                self.publish_al_status(al_code::NONE);
            }
            Err(code) => self.refuse(code),
        }
    }

    /// SM2/SM3 as the MainDevice wrote them against the terminal's own PDO set.
    fn check_process_data_sms(&self) -> Result<(), u16> {
        let Some(sms) = self.sms else {
            return Ok(());
        };
        let check = |n: u16, want: &SyncManagerSpec, code: u16| -> Result<(), u16> {
            if want.length == 0 {
                return Ok(());
            }
            let base = reg::SM0 + 8 * n;
            let start = self.get16(base);
            let len = self.get16(base + 2);
            let control = self.mem[base as usize + 4];
            let enabled = self.mem[base as usize + 6] & 1 != 0;
            // Mode (bits 0–1) and direction (bits 2–3) must match; interrupt and watchdog
            // bits are the MainDevice's choice.
            if start != want.start || len != want.length {
                return Err(code);
            }
            if control & 0x0F != want.control & 0x0F || !enabled {
                return Err(al_code::INVALID_SM_CONFIG);
            }
            Ok(())
        };
        check(2, &sms[2], al_code::INVALID_OUTPUT_CONFIG)?;
        check(3, &sms[3], al_code::INVALID_INPUT_CONFIG)
    }

    fn sm_watchdog_timeout_ns(&self) -> Option<u64> {
        let sms = self.sms?;
        if !self.spec.sm_watchdog || sms[2].length == 0 {
            return None;
        }
        // Runs only with SM2's watchdog bit as the MainDevice configured it.
        if self.mem[(reg::SM0 + 16 + 4) as usize] & 0x40 == 0 {
            return None;
        }
        let divider = self.get16(reg::WD_DIVIDER) as u64;
        let ticks = self.get16(reg::WD_SM) as u64;
        if ticks == 0 {
            return None;
        }
        Some(40 * (divider + 2) * ticks)
    }

    /// Whether the watchdog expired by `now_ns`; if so, when.
    fn poll_watchdog(&mut self, now_ns: u64) -> Option<u64> {
        let timeout = self.sm_watchdog_timeout_ns()?;
        let last = self.watchdog.last_write_ns?;
        if self.watchdog.expired {
            return None;
        }
        let at = last.saturating_add(timeout);
        if now_ns < at {
            return None;
        }
        self.watchdog.expired = true;
        self.expiries += 1;
        let st = self.get16(reg::WD_SM_STATUS) & !1;
        self.put16(reg::WD_SM_STATUS, st);
        let c = self.mem[reg::WD_SM_COUNTER as usize];
        self.mem[reg::WD_SM_COUNTER as usize] = c.saturating_add(1);
        Some(at)
    }

    /// A logical datagram through the FMMUs; the working counter it earns.
    fn logical(&mut self, command: u8, laddr: u32, data: &mut [u8]) -> u16 {
        if !self.state.exchanges_process_data() {
            return 0;
        }
        let (rd, wr) = match command {
            cmd::LRD => (true, false),
            cmd::LWR => (false, true),
            _ => (true, true),
        };
        let d_start = laddr as u64;
        let d_end = d_start + data.len() as u64;
        let (mut read_hit, mut write_hit) = (false, false);
        // Writes first, from the data as it arrived; then reads.
        for pass_write in [true, false] {
            if (pass_write && !wr) || (!pass_write && !rd) {
                continue;
            }
            for f in 0..16u16 {
                let base = reg::FMMU0 + 16 * f;
                let b = base as usize;
                let l_start = self.get32(base) as u64;
                let len = self.get16(base + 4) as u64;
                let phys = self.get16(base + 8) as usize;
                let kind = self.mem[b + 11];
                let active = self.mem[b + 12] & 1 != 0;
                if !active || len == 0 {
                    continue;
                }
                let want = if pass_write { 0x02 } else { 0x01 };
                if kind & want == 0 {
                    continue;
                }
                let s = l_start.max(d_start);
                let e = (l_start + len).min(d_end);
                if s >= e {
                    continue;
                }
                let di = (s - d_start) as usize;
                let n = (e - s) as usize;
                let pa = phys + (s - l_start) as usize;
                if pass_write {
                    self.write_from(pa, &data[di..di + n]);
                    write_hit = true;
                } else {
                    self.read_into(pa, &mut data[di..di + n], false);
                    read_hit = true;
                }
            }
        }
        let write_wkc = if command == cmd::LRW { 2 } else { 1 };
        u16::from(read_hit) + if write_hit { write_wkc } else { 0 }
    }

    fn sm_start(&self, n: usize) -> Option<usize> {
        self.sms.map(|s| s[n].start as usize)
    }

    /// The terminal's inputs at the instant the frame passes, into its SM3 memory.
    fn update_inputs(&mut self, params: &SegmentParams, s: &SensorSignals) {
        let Some(base) = self.sm_start(3) else {
            return;
        };
        match self.spec.kind {
            TerminalKind::El5101 => {
                let counts = s.joint_angle_rad / std::f64::consts::TAU
                    * params.encoder_counts_per_rev as f64;
                if counts.is_finite() {
                    self.model.last_counts = counts.round() as i64;
                }
                let counter = self
                    .model
                    .last_counts
                    .wrapping_sub(self.model.counter_offset) as u16;
                let status = if self.model.set_ack {
                    pdo::EL5101_SET_COUNTER_BIT
                } else {
                    0
                };
                self.mem[base + pdo::EL5101_STATUS] = status;
                let c = counter.to_le_bytes();
                self.mem[base + pdo::EL5101_COUNTER] = c[0];
                self.mem[base + pdo::EL5101_COUNTER + 1] = c[1];
                self.mem[base + pdo::EL5101_LATCH] = 0;
                self.mem[base + pdo::EL5101_LATCH + 1] = 0;
            }
            TerminalKind::El3102 => {
                let v = s.wrist_torque_nm / params.torque_nm_per_volt;
                let (status, code) = analog_input(v);
                self.mem[base + pdo::EL3102_CH1_STATUS] = status;
                let c = code.to_le_bytes();
                self.mem[base + pdo::EL3102_CH1_VALUE] = c[0];
                self.mem[base + pdo::EL3102_CH1_VALUE + 1] = c[1];
                // Channel 2 is wired to nothing: 0 V.
                self.mem[base + pdo::EL3102_CH2_STATUS] = 0;
                self.mem[base + pdo::EL3102_CH2_VALUE] = 0;
                self.mem[base + pdo::EL3102_CH2_VALUE + 1] = 0;
            }
            TerminalKind::Ek1100 | TerminalKind::El4132 => {}
        }
    }

    /// The terminal acts on its outputs after a frame (`t_ns`): EL5101 set-counter, EL4132
    /// analog outputs (0 V outside OP or with the watchdog expired).
    fn apply_outputs(&mut self, t_ns: u64, io: &mut dyn TerminalIo) {
        let Some(base) = self.sm_start(2) else {
            return;
        };
        let live = self.state == AlState::Op && !self.watchdog.expired;
        match self.spec.kind {
            TerminalKind::El5101 => {
                let control = if live {
                    self.mem[base + pdo::EL5101_CONTROL]
                } else {
                    0
                };
                let set = control & pdo::EL5101_SET_COUNTER_BIT != 0;
                if set && self.model.prev_control & pdo::EL5101_SET_COUNTER_BIT == 0 {
                    let v = u16::from_le_bytes([
                        self.mem[base + pdo::EL5101_SET_VALUE],
                        self.mem[base + pdo::EL5101_SET_VALUE + 1],
                    ]);
                    self.model.counter_offset = self.model.last_counts.wrapping_sub(v as i64);
                }
                self.model.set_ack = set;
                self.model.prev_control = control;
            }
            TerminalKind::El4132 => {
                let mut v = [0.0; 2];
                if live {
                    for (ch, at) in [pdo::EL4132_CH1, pdo::EL4132_CH2].into_iter().enumerate() {
                        let code =
                            i16::from_le_bytes([self.mem[base + at], self.mem[base + at + 1]]);
                        v[ch] = analog_code_to_volts(code);
                    }
                }
                if self.sm2_written || v != self.model.applied_v {
                    for (ch, &volts) in v.iter().enumerate() {
                        io.set_output_v(ch, volts, t_ns);
                    }
                    self.model.applied_v = v;
                }
            }
            TerminalKind::Ek1100 | TerminalKind::El3102 => {}
        }
    }

    /// Outputs to their safe value (0 V) at `t_ns`, whatever the memory says.
    fn outputs_safe(&mut self, t_ns: u64, io: &mut dyn TerminalIo) {
        if self.spec.kind == TerminalKind::El4132 && self.model.applied_v != [0.0; 2] {
            for ch in 0..2 {
                io.set_output_v(ch, 0.0, t_ns);
            }
            self.model.applied_v = [0.0; 2];
        }
    }
}

/// An analog input channel: (status byte, code) for a voltage, clipped at ±10 V.
fn analog_input(v: f64) -> (u8, i16) {
    if !v.is_finite() {
        return (pdo::EL3102_ERROR, 0);
    }
    let code = analog_volts_to_code(v);
    let status = if v > crate::terminals::ANALOG_FULL_SCALE_V {
        pdo::EL3102_OVERRANGE | pdo::EL3102_ERROR
    } else if v < -crate::terminals::ANALOG_FULL_SCALE_V {
        pdo::EL3102_UNDERRANGE | pdo::EL3102_ERROR
    } else {
        0
    };
    (status, code)
}

/// The segment: EK1100, EL5101, EL4132, EL3102 in line order.
pub struct Segment {
    devices: Vec<SubDevice>,
    params: SegmentParams,
    drop_frames: u32,
    frames: u64,
}

impl std::fmt::Debug for Segment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Segment")
            .field("params", &self.params)
            .field(
                "states",
                &self.devices.iter().map(|d| d.state).collect::<Vec<_>>(),
            )
            .field("frames", &self.frames)
            .finish()
    }
}

/// One datagram's place in a frame.
#[derive(Clone, Copy)]
struct Datagram {
    at: usize,
    len: usize,
}

impl Segment {
    /// The segment at power-up: every SubDevice in INIT, memories at their reset values.
    /// Allocates (the memories); nothing after does.
    pub fn new(params: SegmentParams) -> Self {
        Segment {
            devices: SEGMENT.into_iter().map(SubDevice::new).collect(),
            params,
            drop_frames: 0,
            frames: 0,
        }
    }

    /// SubDevices on the line.
    pub fn len(&self) -> usize {
        self.devices.len()
    }

    /// Whether the line is empty (never: the four terminals are always there).
    pub fn is_empty(&self) -> bool {
        self.devices.is_empty()
    }

    /// The wiring the terminal models use.
    pub fn params(&self) -> SegmentParams {
        self.params
    }

    /// Frames answered since power-up.
    pub fn frames_answered(&self) -> u64 {
        self.frames
    }

    /// AL state of the SubDevice at `position`.
    pub fn al_state(&self, position: usize) -> Option<AlState> {
        self.devices.get(position).map(|d| d.state)
    }

    /// AL status as the register shows it: (state, error indication, AL status code).
    pub fn al_status(&self, position: usize) -> Option<(AlState, bool, u16)> {
        self.devices
            .get(position)
            .map(|d| (d.state, d.error, d.get16(reg::AL_STATUS_CODE)))
    }

    /// SyncManager watchdog expiries of the SubDevice at `position` since power-up.
    pub fn sm_watchdog_expiries(&self, position: usize) -> u64 {
        self.devices.get(position).map_or(0, |d| d.expiries)
    }

    /// Whether that SubDevice's SyncManager watchdog holds its outputs safe now.
    pub fn sm_watchdog_expired(&self, position: usize) -> bool {
        self.devices
            .get(position)
            .is_some_and(|d| d.watchdog.expired)
    }

    /// Copies ESC memory of the SubDevice at `position` from `addr` into `buf` (for
    /// diagnostics and tests; no side effects). False if there is no such SubDevice.
    pub fn read_memory(&self, position: usize, addr: u16, buf: &mut [u8]) -> bool {
        match self.devices.get(position) {
            Some(d) => {
                d.read_into(addr as usize, buf, false);
                true
            }
            None => false,
        }
    }

    /// Fault injection: the next `n` EtherCAT frames are lost on the way out (no SubDevice
    /// sees them, no reply).
    pub fn fault_drop_frames(&mut self, n: u32) {
        self.drop_frames = n;
    }

    /// Fault injection: the SubDevice at `position` misses the next `n` process-data frames
    /// (it neither exchanges their data nor counts them: the working counter comes back short
    /// by its share).
    pub fn fault_skip_process_data(&mut self, position: usize, n: u32) -> Result<(), FaultError> {
        let len = self.devices.len();
        let d = self
            .devices
            .get_mut(position)
            .ok_or(FaultError::NoSuchPosition { position, len })?;
        d.skip_process_data = n;
        Ok(())
    }

    /// Fault injection: the SubDevice at `position` drops to `state` (SAFE-OP or INIT) with
    /// the error indication set and `code` in its AL status code, as a terminal does on a
    /// local fault; its outputs go safe at `now_ns`. The MainDevice must acknowledge (AL
    /// control with bit 4) and request OP again.
    pub fn fault_force_state(
        &mut self,
        position: usize,
        state: AlState,
        code: u16,
        now_ns: u64,
        io: &mut dyn TerminalIo,
    ) -> Result<(), FaultError> {
        if !matches!(state, AlState::SafeOp | AlState::Init) {
            return Err(FaultError::State(state));
        }
        let len = self.devices.len();
        let d = self
            .devices
            .get_mut(position)
            .ok_or(FaultError::NoSuchPosition { position, len })?;
        d.state = state;
        d.error = true;
        d.publish_al_status(code);
        d.outputs_safe(now_ns, io);
        Ok(())
    }

    /// Between frames: expires SyncManager watchdogs due by `now_ns` (outputs to 0 V at the
    /// expiry instant). Call it when no frame came for a while; [`Segment::process_frame`]
    /// calls it itself.
    pub fn poll(&mut self, now_ns: u64, io: &mut dyn TerminalIo) {
        for d in &mut self.devices {
            if let Some(at) = d.poll_watchdog(now_ns) {
                d.outputs_safe(at, io);
            }
        }
    }

    /// Processes one Ethernet frame arriving at `now_ns` and writes the reply into `out`;
    /// returns the reply's length, or None for a frame that gets no reply (not EtherCAT, a
    /// reply already, malformed, `out` too small, or dropped by fault injection). Never
    /// allocates, never panics.
    pub fn process_frame(
        &mut self,
        now_ns: u64,
        frame: &[u8],
        out: &mut [u8],
        io: &mut dyn TerminalIo,
    ) -> Option<usize> {
        self.poll(now_ns, io);
        let n = frame.len();
        if n < ETH_HEADER + ECAT_HEADER || out.len() < n {
            return None;
        }
        if u16::from_be_bytes([frame[12], frame[13]]) != ETHERTYPE {
            return None;
        }
        // Bit 1 of the first source-MAC octet marks a frame that has passed a SubDevice.
        if frame[6] & 0x02 != 0 {
            return None;
        }
        let header = u16::from_le_bytes([frame[14], frame[15]]);
        if header >> 12 != 1 {
            return None;
        }
        // Validate the whole chain before any SubDevice acts on it: a truncated frame changes
        // nothing.
        let mut chain = [Datagram { at: 0, len: 0 }; 64];
        let mut count = 0;
        let mut at = ETH_HEADER + ECAT_HEADER;
        let mut has_process_data = false;
        loop {
            if at + DATAGRAM_HEADER + WKC_LEN > n || count == chain.len() {
                return None;
            }
            let lenf = u16::from_le_bytes([frame[at + 6], frame[at + 7]]);
            let len = (lenf & 0x07FF) as usize;
            if at + DATAGRAM_HEADER + len + WKC_LEN > n {
                return None;
            }
            has_process_data |= matches!(frame[at], cmd::LRD | cmd::LWR | cmd::LRW);
            chain[count] = Datagram { at, len };
            count += 1;
            at += DATAGRAM_HEADER + len + WKC_LEN;
            if lenf & 0x8000 == 0 {
                break;
            }
        }
        if self.drop_frames > 0 {
            self.drop_frames -= 1;
            return None;
        }
        let out = &mut out[..n];
        out.copy_from_slice(frame);
        if has_process_data {
            let signals = io.sample_inputs(now_ns);
            for d in &mut self.devices {
                if d.state.exchanges_process_data() {
                    d.update_inputs(&self.params, &signals);
                }
            }
        }
        for d in &mut self.devices {
            d.sm2_written = false;
        }
        let skipping: [bool; 4] = core::array::from_fn(|i| {
            has_process_data && self.devices.get(i).is_some_and(|d| d.skip_process_data > 0)
        });
        for dg in &chain[..count] {
            self.datagram(out, *dg, now_ns, &skipping);
        }
        for (i, d) in self.devices.iter_mut().enumerate() {
            if skipping.get(i).copied().unwrap_or(false) {
                d.skip_process_data -= 1;
            }
            d.apply_outputs(now_ns, io);
        }
        out[6] |= 0x02;
        self.frames += 1;
        Some(n)
    }

    fn datagram(&mut self, out: &mut [u8], dg: Datagram, now_ns: u64, skipping: &[bool; 4]) {
        let Datagram { at, len } = dg;
        let command = out[at];
        let mut adp = u16::from_le_bytes([out[at + 2], out[at + 3]]);
        let ado = u16::from_le_bytes([out[at + 4], out[at + 5]]) as usize;
        let laddr = u32::from_le_bytes([out[at + 2], out[at + 3], out[at + 4], out[at + 5]]);
        let (data, rest) = out[at + DATAGRAM_HEADER..].split_at_mut(len);
        let mut wkc = u16::from_le_bytes([rest[0], rest[1]]);
        let mut rmw_value: Option<usize> = None;
        for (i, d) in self.devices.iter_mut().enumerate() {
            let station = d.get16(reg::STATION_ADDRESS);
            let (addressed, rd, wr, add) = match command {
                cmd::APRD => (adp == 0, true, false, 1),
                cmd::APWR => (adp == 0, false, true, 1),
                cmd::APRW => (adp == 0, true, true, 3),
                cmd::FPRD => (station == adp, true, false, 1),
                cmd::FPWR => (station == adp, false, true, 1),
                cmd::FPRW => (station == adp, true, true, 3),
                cmd::BRD => (true, true, false, 1),
                cmd::BWR => (true, false, true, 1),
                cmd::BRW => (true, true, true, 3),
                cmd::ARMW | cmd::FRMW => {
                    let me = if command == cmd::ARMW {
                        adp == 0
                    } else {
                        station == adp
                    };
                    if me {
                        d.read_into(ado, data, false);
                        rmw_value = Some(i);
                    } else if rmw_value.is_some() {
                        // Downstream of the addressed one: take its value.
                        d.write_from(ado, data);
                        let e = (ado + data.len()).min(MEMORY);
                        d.after_write(ado.min(MEMORY), e, now_ns);
                    }
                    wkc = wkc.wrapping_add(u16::from(me || rmw_value.is_some()));
                    if command == cmd::ARMW {
                        adp = adp.wrapping_add(1);
                    }
                    continue;
                }
                cmd::LRD | cmd::LWR | cmd::LRW => {
                    if !skipping.get(i).copied().unwrap_or(false) {
                        wkc = wkc.wrapping_add(d.logical(command, laddr, data));
                    }
                    if d.sm2_written {
                        d.after_write(0, 0, now_ns);
                    }
                    continue;
                }
                _ => (false, false, false, 0),
            };
            if addressed {
                let (s, e) = SubDevice::span(ado, data.len());
                match (rd, wr, command) {
                    (true, false, cmd::BRD) => d.read_into(ado, data, true),
                    (true, false, _) => d.read_into(ado, data, false),
                    (false, true, _) => d.write_from(ado, data),
                    _ => {
                        // Read-write: the register's old content goes out as the frame's
                        // content goes in (BRW ORs what the line read so far).
                        let mut old = [0u8; 2048];
                        let old = &mut old[..data.len()];
                        d.read_into(ado, old, false);
                        d.write_from(ado, data);
                        let or = command == cmd::BRW;
                        for (x, o) in data.iter_mut().zip(old.iter()) {
                            *x = if or { *x | *o } else { *o };
                        }
                    }
                }
                if wr {
                    d.after_write(s, e, now_ns);
                }
                wkc = wkc.wrapping_add(add);
            }
            if matches!(
                command,
                cmd::APRD | cmd::APWR | cmd::APRW | cmd::BRD | cmd::BWR | cmd::BRW
            ) {
                adp = adp.wrapping_add(1);
            }
        }
        let a = adp.to_le_bytes();
        out[at + 2] = a[0];
        out[at + 3] = a[1];
        let w = wkc.to_le_bytes();
        out[at + DATAGRAM_HEADER + len] = w[0];
        out[at + DATAGRAM_HEADER + len + 1] = w[1];
    }
}
