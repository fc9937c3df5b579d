//! SII EEPROM images (ETG1000.6 §5.4, ETG2010): the header words the MainDevices read for
//! identity, then the STRINGS, GENERAL, FMMU, SYNCM, TXPDO and RXPDO categories.
//!
//! No terminal here offers a mailbox (words 0x18–0x1C are 0): both MainDevices then size the
//! process data from the PDO categories alone, and no SDO is needed to reach OP.

use crate::terminals::{Pdo, TerminalKind, TerminalSpec};

/// SII word address of the first category.
pub const FIRST_CATEGORY_WORD: u16 = 0x40;
/// Category types.
pub mod category {
    /// Strings.
    pub const STRINGS: u16 = 10;
    /// General.
    pub const GENERAL: u16 = 30;
    /// FMMU usage.
    pub const FMMU: u16 = 40;
    /// SyncManagers.
    pub const SYNCM: u16 = 41;
    /// Input PDOs.
    pub const TXPDO: u16 = 50;
    /// Output PDOs.
    pub const RXPDO: u16 = 51;
    /// End of the list.
    pub const END: u16 = 0xFFFF;
}

/// The SII's checksum: CRC-8, polynomial x⁸ + x² + x + 1 (0x07), initial value 0xFF, over
/// bytes 0–13, stored in the low byte of word 7.
pub fn crc8(bytes: &[u8]) -> u8 {
    let mut crc: u8 = 0xFF;
    for &b in bytes {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x07
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// PDI control register's power-up value (SII word 0, low byte → 0x0140, high byte → 0x0141)
/// as read from a real EK1100's EEPROM; neither MainDevice interprets it, and the terminals'
/// own EEPROMs were not available, so all four carry it.
const PDI_CONTROL: u16 = 0x0D00;
/// EEPROM size word: 2 KiB (in Kibit − 1).
const SIZE_KIBIT_MINUS_1: u16 = 0x000F;
const VERSION: u16 = 1;

/// The SII image of a terminal, as bytes (word n at 2n).
pub fn image(t: &TerminalSpec) -> Vec<u8> {
    let mut w = vec![0u16; FIRST_CATEGORY_WORD as usize];
    w[0x00] = PDI_CONTROL;
    let id = t.identity;
    let put32 = |w: &mut Vec<u16>, at: usize, v: u32| {
        w[at] = v as u16;
        w[at + 1] = (v >> 16) as u16;
    };
    put32(&mut w, 0x08, id.vendor_id);
    put32(&mut w, 0x0A, id.product_code);
    put32(&mut w, 0x0C, id.revision);
    put32(&mut w, 0x0E, 0);
    w[0x3E] = SIZE_KIBIT_MINUS_1;
    w[0x3F] = VERSION;
    let mut bytes: Vec<u8> = w.iter().flat_map(|x| x.to_le_bytes()).collect();
    bytes[14] = crc8(&bytes[..14]);
    bytes[15] = 0;

    // Strings: 1 order code (SOEM's name), 2 group, 3 long name (ethercrab's name).
    let mut strings = vec![3u8];
    for s in [t.order_code, t.group, t.long_name] {
        strings.push(s.len().min(255) as u8);
        strings.extend(s.bytes().take(255));
    }
    push_category(&mut bytes, category::STRINGS, &strings);

    let mut general = [0u8; 32];
    general[0] = 2; // group string
    general[1] = 0; // no image
    general[2] = 1; // order string
    general[3] = 3; // name string
                    // bytes 5–11: no CoE, FoE, EoE, SoE, DS402, sysman class; flags 0 (LRW allowed).
    general[12..14].copy_from_slice(&t.ebus_current_ma.to_le_bytes());
    general[14] = 2; // group string, repeated for compatibility
    general[16..18].copy_from_slice(&t.physical_ports.to_le_bytes());
    push_category(&mut bytes, category::GENERAL, &general);

    if let Some(sms) = t.sync_managers() {
        // FMMU0 outputs, FMMU1 inputs, FMMU2 SM status, FMMU3 unused.
        push_category(&mut bytes, category::FMMU, &[0x01, 0x02, 0x03, 0xFF]);
        let mut sm = Vec::with_capacity(32);
        for s in sms {
            sm.extend(s.start.to_le_bytes());
            sm.extend(s.length.to_le_bytes());
            sm.extend([s.control, 0, s.enable, s.sm_type]);
        }
        push_category(&mut bytes, category::SYNCM, &sm);
    }
    if t.kind != TerminalKind::Ek1100 {
        if !t.tx_pdos.is_empty() {
            push_category(&mut bytes, category::TXPDO, &pdo_bytes(t.tx_pdos));
        }
        if !t.rx_pdos.is_empty() {
            push_category(&mut bytes, category::RXPDO, &pdo_bytes(t.rx_pdos));
        }
    }
    bytes.extend(category::END.to_le_bytes());
    bytes.extend([0, 0]);
    bytes
}

fn pdo_bytes(pdos: &[Pdo]) -> Vec<u8> {
    let mut v = Vec::new();
    for p in pdos {
        v.extend(p.index.to_le_bytes());
        v.extend([p.entries.len() as u8, p.sync_manager, 0, 0]);
        v.extend(0u16.to_le_bytes()); // flags
        for e in p.entries {
            v.extend(e.index.to_le_bytes());
            v.extend([e.subindex, 0, e.data_type, e.bits]);
            v.extend(0u16.to_le_bytes());
        }
    }
    v
}

/// Appends a category, its data padded to whole words.
fn push_category(bytes: &mut Vec<u8>, kind: u16, data: &[u8]) {
    let words = data.len().div_ceil(2);
    bytes.extend(kind.to_le_bytes());
    bytes.extend((words as u16).to_le_bytes());
    bytes.extend(data);
    if data.len() % 2 == 1 {
        bytes.push(0);
    }
}

/// The categories of an image: (type, data) in order, up to the end marker. For checks.
pub fn categories(image: &[u8]) -> Vec<(u16, &[u8])> {
    let mut out = Vec::new();
    let mut at = FIRST_CATEGORY_WORD as usize * 2;
    while at + 4 <= image.len() {
        let kind = u16::from_le_bytes([image[at], image[at + 1]]);
        if kind == category::END {
            break;
        }
        let len = u16::from_le_bytes([image[at + 2], image[at + 3]]) as usize * 2;
        let Some(data) = image.get(at + 4..at + 4 + len) else {
            break;
        };
        out.push((kind, data));
        at += 4 + len;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terminals::{EK1100, EL3102, EL4132, EL5101};

    #[test]
    fn crc8_is_the_unreflected_0x07_register_from_0xff() {
        assert_eq!(crc8(&[]), 0xFF);
        // A message followed by its (unreflected, not inverted) CRC leaves a zero register.
        let msg = [0x00, 0x0D, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0];
        let c = crc8(&msg);
        let mut with = msg.to_vec();
        with.push(c);
        assert_eq!(crc8(&with), 0);
        // One byte 0x00 from 0xFF: the register 0xFF shifted through x⁸ + x² + x + 1.
        assert_eq!(crc8(&[0x00]), 0xF3);
    }

    #[test]
    fn images_carry_identity_checksum_and_categories() {
        for t in [EK1100, EL5101, EL4132, EL3102] {
            let img = image(&t);
            let word = |n: usize| u16::from_le_bytes([img[2 * n], img[2 * n + 1]]);
            let dword = |n: usize| word(n) as u32 | (word(n + 1) as u32) << 16;
            assert_eq!(dword(0x08), 2);
            assert_eq!(dword(0x0A), t.identity.product_code);
            assert_eq!(dword(0x0C), t.identity.revision);
            assert_eq!(img[14], crc8(&img[..14]));
            assert_eq!(word(0x1C), 0, "no mailbox");
            let cats = categories(&img);
            let strings = cats.iter().find(|c| c.0 == category::STRINGS).unwrap().1;
            assert_eq!(strings[0], 3);
            let n1 = strings[1] as usize;
            assert_eq!(&strings[2..2 + n1], t.order_code.as_bytes());
            let pdo_bits = |kind: u16| -> u32 {
                cats.iter()
                    .filter(|c| c.0 == kind)
                    .map(|c| {
                        let d = c.1;
                        let mut at = 0;
                        let mut bits = 0u32;
                        while at + 8 <= d.len() {
                            let n = d[at + 2] as usize;
                            for e in 0..n {
                                bits += d[at + 8 + 8 * e + 5] as u32;
                            }
                            at += 8 + 8 * n;
                        }
                        bits
                    })
                    .sum()
            };
            assert_eq!(pdo_bits(category::TXPDO), t.input_bits());
            assert_eq!(pdo_bits(category::RXPDO), t.output_bits());
        }
    }
}
