//! The segment driven with real frames, built here as a MainDevice builds them.

use crate::segment::{al_code, cmd, reg, AlState, Segment};
use crate::terminals::{
    analog_volts_to_code, ethercrab_image, pdo, position, Direction, SegmentParams, SensorSignals,
    TerminalIo, SEGMENT,
};

const COUNTS_PER_REV: u32 = 440_000;
const NM_PER_VOLT: f64 = 0.44;

/// The plant side: fixed sensor signals, every output call recorded.
#[derive(Default)]
struct Plant {
    signals: SensorSignals,
    samples: Vec<u64>,
    outputs: Vec<(usize, f64, u64)>,
}

impl TerminalIo for Plant {
    fn sample_inputs(&mut self, t_ns: u64) -> SensorSignals {
        self.samples.push(t_ns);
        self.signals
    }
    fn set_output_v(&mut self, channel: usize, volts: f64, t_ns: u64) {
        self.outputs.push((channel, volts, t_ns));
    }
}

impl Plant {
    fn last_output(&self, channel: usize) -> Option<(f64, u64)> {
        self.outputs
            .iter()
            .rev()
            .find(|o| o.0 == channel)
            .map(|o| (o.1, o.2))
    }
}

fn segment() -> Segment {
    Segment::new(SegmentParams::new(COUNTS_PER_REV, NM_PER_VOLT).unwrap())
}

/// A datagram as sent: command, address (ADP | ADO << 16, or logical), data.
#[derive(Clone, Debug)]
struct Dg {
    cmd: u8,
    addr: u32,
    data: Vec<u8>,
}

fn dg(cmd: u8, adp: u16, ado: u16, data: &[u8]) -> Dg {
    Dg {
        cmd,
        addr: adp as u32 | (ado as u32) << 16,
        data: data.to_vec(),
    }
}

fn frame(dgs: &[Dg]) -> Vec<u8> {
    let mut f = vec![0xFF; 6];
    f.extend([0x10; 6]);
    f.extend(0x88A4u16.to_be_bytes());
    let body: usize = dgs.iter().map(|d| 12 + d.data.len()).sum();
    f.extend((body as u16 | 0x1000).to_le_bytes());
    for (i, d) in dgs.iter().enumerate() {
        f.push(d.cmd);
        f.push(i as u8);
        f.extend(d.addr.to_le_bytes());
        let more = if i + 1 < dgs.len() { 0x8000 } else { 0 };
        f.extend((d.data.len() as u16 | more).to_le_bytes());
        f.extend([0, 0]);
        f.extend(&d.data);
        f.extend([0, 0]);
    }
    f
}

/// (command, address, data, wkc) of each datagram of a reply.
fn parse(reply: &[u8]) -> Vec<(u8, u32, Vec<u8>, u16)> {
    let mut out = Vec::new();
    let mut at = 16;
    loop {
        let len = (u16::from_le_bytes([reply[at + 6], reply[at + 7]]) & 0x7FF) as usize;
        let more = reply[at + 7] & 0x80 != 0;
        let addr = u32::from_le_bytes(reply[at + 2..at + 6].try_into().unwrap());
        let data = reply[at + 10..at + 10 + len].to_vec();
        let wkc = u16::from_le_bytes([reply[at + 10 + len], reply[at + 11 + len]]);
        out.push((reply[at], addr, data, wkc));
        at += 12 + len;
        if !more {
            break;
        }
    }
    out
}

fn exchange(
    seg: &mut Segment,
    plant: &mut Plant,
    now: u64,
    dgs: &[Dg],
) -> Vec<(u8, u32, Vec<u8>, u16)> {
    let f = frame(dgs);
    let mut out = [0u8; 1514];
    let n = seg
        .process_frame(now, &f, &mut out, plant)
        .expect("a reply");
    assert_eq!(n, f.len());
    assert_eq!(out[6], 0x12, "the return path marks the source MAC");
    assert_eq!(&out[12..14], &[0x88, 0xA4]);
    parse(&out[..n])
}

fn one(seg: &mut Segment, plant: &mut Plant, now: u64, d: Dg) -> (Vec<u8>, u16, u32) {
    let r = exchange(seg, plant, now, &[d]);
    (r[0].2.clone(), r[0].3, r[0].1)
}

fn station(p: usize) -> u16 {
    0x1000 + p as u16
}

fn assign_addresses(seg: &mut Segment, plant: &mut Plant) {
    for p in 0..4 {
        let adp = (p as u16).wrapping_neg();
        let (_, wkc, _) = one(
            seg,
            plant,
            0,
            dg(
                cmd::APWR,
                adp,
                reg::STATION_ADDRESS,
                &station(p).to_le_bytes(),
            ),
        );
        assert_eq!(wkc, 1);
    }
}

fn al_request(seg: &mut Segment, plant: &mut Plant, p: usize, v: u16) -> u16 {
    one(
        seg,
        plant,
        0,
        dg(cmd::FPWR, station(p), reg::AL_CONTROL, &v.to_le_bytes()),
    )
    .1
}

fn al_status(seg: &mut Segment, plant: &mut Plant, p: usize) -> (u16, u16) {
    let (d, wkc, _) = one(
        seg,
        plant,
        0,
        dg(cmd::FPRD, station(p), reg::AL_STATUS, &[0; 6]),
    );
    assert_eq!(wkc, 1);
    (
        u16::from_le_bytes([d[0], d[1]]),
        u16::from_le_bytes([d[4], d[5]]),
    )
}

/// SM2/SM3 and FMMU2/FMMU3 as ethercrab writes them for the mailbox-less terminals, the
/// logical addresses of its image (inputs first). `wd`: SM2 with the watchdog bit.
fn configure(seg: &mut Segment, plant: &mut Plant, wd: bool) {
    for span in ethercrab_image() {
        let p = span.position;
        let spec = SEGMENT[p];
        let sms = spec.sync_managers().unwrap();
        let (sm, fmmu, kind) = match span.direction {
            Direction::Outputs => (2usize, 2u16, 0x02u8),
            Direction::Inputs => (3, 3, 0x01),
        };
        let s = sms[sm];
        let control = if sm == 2 && !wd {
            s.control & !0x40
        } else {
            s.control
        };
        let mut smb = Vec::new();
        smb.extend(s.start.to_le_bytes());
        smb.extend(s.length.to_le_bytes());
        smb.extend([control, 0, 1, 0]);
        let (_, wkc, _) = one(
            seg,
            plant,
            0,
            dg(cmd::FPWR, station(p), reg::SM0 + 8 * sm as u16, &smb),
        );
        assert_eq!(wkc, 1);
        let mut f = Vec::new();
        f.extend((span.offset as u32).to_le_bytes());
        f.extend((span.len as u16).to_le_bytes());
        f.extend([0, 7]);
        f.extend(s.start.to_le_bytes());
        f.extend([0, kind, 1, 0, 0, 0]);
        let (_, wkc, _) = one(
            seg,
            plant,
            0,
            dg(cmd::FPWR, station(p), reg::FMMU0 + 16 * fmmu, &f),
        );
        assert_eq!(wkc, 1);
    }
}

fn to_op(seg: &mut Segment, plant: &mut Plant) {
    for p in 0..4 {
        for state in [2u16, 4, 8] {
            assert_eq!(al_request(seg, plant, p, state), 1);
            assert_eq!(
                al_status(seg, plant, p),
                (state, 0),
                "position {p} to {state}"
            );
        }
    }
}

fn op_segment(wd: bool) -> (Segment, Plant) {
    let mut seg = segment();
    let mut plant = Plant::default();
    assign_addresses(&mut seg, &mut plant);
    configure(&mut seg, &mut plant, wd);
    to_op(&mut seg, &mut plant);
    (seg, plant)
}

/// One LRW of the whole 18-byte image with the EL4132 outputs at `ch1_v`.
fn cycle(seg: &mut Segment, plant: &mut Plant, now: u64, ch1_v: f64) -> (Vec<u8>, u16) {
    let mut image = [0u8; 18];
    image[14..16].copy_from_slice(&analog_volts_to_code(ch1_v).to_le_bytes());
    let r = exchange(
        seg,
        plant,
        now,
        &[Dg {
            cmd: cmd::LRW,
            addr: 0,
            data: image.to_vec(),
        }],
    );
    (r[0].2.clone(), r[0].3)
}

#[test]
fn brd_counts_the_subdevices() {
    let mut seg = segment();
    let mut plant = Plant::default();
    let (d, wkc, addr) = one(&mut seg, &mut plant, 0, dg(cmd::BRD, 0, reg::TYPE, &[0]));
    assert_eq!(wkc, 4);
    assert_eq!(addr & 0xFFFF, 4, "every SubDevice increments ADP");
    assert_eq!(d, vec![0x11]);
    let (_, wkc, _) = one(&mut seg, &mut plant, 0, dg(cmd::BWR, 0, 0x0101, &[0]));
    assert_eq!(wkc, 4);
    let (_, wkc, _) = one(&mut seg, &mut plant, 0, dg(cmd::NOP, 0, 0, &[0; 4]));
    assert_eq!(wkc, 0);
}

#[test]
fn stations_are_assigned_by_position_and_read_back() {
    let mut seg = segment();
    let mut plant = Plant::default();
    assign_addresses(&mut seg, &mut plant);
    for p in 0..4 {
        let (d, wkc, _) = one(
            &mut seg,
            &mut plant,
            0,
            dg(cmd::FPRD, station(p), reg::STATION_ADDRESS, &[0; 2]),
        );
        assert_eq!((d, wkc), (station(p).to_le_bytes().to_vec(), 1));
    }
    let (_, wkc, _) = one(
        &mut seg,
        &mut plant,
        0,
        dg(cmd::FPRD, 0x2000, reg::STATION_ADDRESS, &[0; 2]),
    );
    assert_eq!(wkc, 0, "nobody has that address");
    // An APRD past the line end reaches nobody and comes back with ADP advanced by four.
    let (_, wkc, addr) = one(&mut seg, &mut plant, 0, dg(cmd::APRD, 0xFFFC, 0x0000, &[0]));
    assert_eq!((wkc, addr & 0xFFFF), (0, 0));
    // DL status: ports 0+1 open but on the last terminal.
    let (d, _, _) = one(
        &mut seg,
        &mut plant,
        0,
        dg(cmd::FPRD, station(3), reg::DL_STATUS, &[0; 2]),
    );
    assert_eq!(u16::from_le_bytes([d[0], d[1]]), 0x5611);
    let (d, _, _) = one(
        &mut seg,
        &mut plant,
        0,
        dg(cmd::FPRD, station(0), reg::FEATURES, &[0; 2]),
    );
    assert_eq!(u16::from_le_bytes([d[0], d[1]]) & 0x04, 0, "no DC");
}

fn sii_read(seg: &mut Segment, plant: &mut Plant, p: usize, word: u16) -> Vec<u8> {
    let mut req = vec![0x00, 0x01];
    req.extend(word.to_le_bytes());
    req.extend([0, 0]);
    let (_, wkc, _) = one(
        seg,
        plant,
        0,
        dg(cmd::FPWR, station(p), reg::SII_CONTROL, &req),
    );
    assert_eq!(wkc, 1);
    let (st, _, _) = one(
        seg,
        plant,
        0,
        dg(cmd::FPRD, station(p), reg::SII_CONTROL, &[0; 2]),
    );
    let st = u16::from_le_bytes([st[0], st[1]]);
    assert_eq!(st & 0x8000, 0, "not busy");
    assert_eq!(st & 0x0700, 0, "command done");
    assert_ne!(
        st & 0x0040,
        0,
        "8-byte reads stay advertised after a write of 0x0100"
    );
    one(
        seg,
        plant,
        0,
        dg(cmd::FPRD, station(p), reg::SII_DATA, &[0; 8]),
    )
    .0
}

#[test]
fn sii_identity_words_read_through_the_eeprom_interface() {
    let mut seg = segment();
    let mut plant = Plant::default();
    assign_addresses(&mut seg, &mut plant);
    for (p, spec) in SEGMENT.iter().enumerate() {
        let d = sii_read(&mut seg, &mut plant, p, 0x08);
        let vendor = u32::from_le_bytes(d[0..4].try_into().unwrap());
        let product = u32::from_le_bytes(d[4..8].try_into().unwrap());
        assert_eq!((vendor, product), (2, spec.identity.product_code));
        let d = sii_read(&mut seg, &mut plant, p, 0x0C);
        assert_eq!(
            u32::from_le_bytes(d[0..4].try_into().unwrap()),
            spec.identity.revision
        );
        // Past the image: erased EEPROM.
        assert_eq!(sii_read(&mut seg, &mut plant, p, 0x7F00), vec![0xFF; 8]);
    }
}

#[test]
fn al_state_machine_refuses_acknowledges_and_checks_sync_managers() {
    let mut seg = segment();
    let mut plant = Plant::default();
    assign_addresses(&mut seg, &mut plant);
    let el4132 = position::EL4132;
    // INIT → OP skips states.
    al_request(&mut seg, &mut plant, el4132, 8);
    assert_eq!(
        al_status(&mut seg, &mut plant, el4132),
        (0x11, al_code::INVALID_STATE_CHANGE)
    );
    // Not acknowledged: nothing else is taken.
    al_request(&mut seg, &mut plant, el4132, 2);
    assert_eq!(
        al_status(&mut seg, &mut plant, el4132),
        (0x11, al_code::INVALID_STATE_CHANGE)
    );
    // Acknowledged with PRE-OP.
    al_request(&mut seg, &mut plant, el4132, 0x12);
    assert_eq!(al_status(&mut seg, &mut plant, el4132), (2, 0));
    // PRE-OP → SAFE-OP with SM2 unconfigured: invalid output configuration.
    al_request(&mut seg, &mut plant, el4132, 4);
    assert_eq!(
        al_status(&mut seg, &mut plant, el4132),
        (0x12, al_code::INVALID_OUTPUT_CONFIG)
    );
    al_request(&mut seg, &mut plant, el4132, 0x12);
    let el3102 = position::EL3102;
    al_request(&mut seg, &mut plant, el3102, 2);
    al_request(&mut seg, &mut plant, el3102, 4);
    assert_eq!(
        al_status(&mut seg, &mut plant, el3102),
        (0x12, al_code::INVALID_INPUT_CONFIG)
    );
    // Unknown state and bootstrap.
    al_request(&mut seg, &mut plant, el3102, 0x15);
    assert_eq!(
        al_status(&mut seg, &mut plant, el3102),
        (0x12, al_code::UNKNOWN_STATE)
    );
    al_request(&mut seg, &mut plant, el3102, 0x13);
    assert_eq!(
        al_status(&mut seg, &mut plant, el3102),
        (0x12, al_code::BOOTSTRAP_NOT_SUPPORTED)
    );
    al_request(&mut seg, &mut plant, el3102, 0x11);
    assert_eq!(al_status(&mut seg, &mut plant, el3102), (1, 0));
    // Configured as the SII says, every terminal reaches OP; the coupler has nothing to check.
    configure(&mut seg, &mut plant, true);
    al_request(&mut seg, &mut plant, el4132, 0x11);
    to_op(&mut seg, &mut plant);
    assert_eq!(seg.al_state(el4132), Some(AlState::Op));
    // A BRD of AL status ORs every state and counts all four.
    let (d, wkc, _) = one(
        &mut seg,
        &mut plant,
        0,
        dg(cmd::BRD, 0, reg::AL_STATUS, &[0; 2]),
    );
    assert_eq!((d[0], wkc), (8, 4));
    // OP → INIT is always allowed.
    al_request(&mut seg, &mut plant, el4132, 1);
    assert_eq!(al_status(&mut seg, &mut plant, el4132), (1, 0));
}

#[test]
fn a_wrong_sm_length_is_refused() {
    let mut seg = segment();
    let mut plant = Plant::default();
    assign_addresses(&mut seg, &mut plant);
    configure(&mut seg, &mut plant, true);
    // SM3 of the EL5101 one byte short.
    let mut smb = Vec::new();
    smb.extend(0x1180u16.to_le_bytes());
    smb.extend(4u16.to_le_bytes());
    smb.extend([0x20, 0, 1, 0]);
    one(
        &mut seg,
        &mut plant,
        0,
        dg(cmd::FPWR, station(position::EL5101), reg::SM0 + 24, &smb),
    );
    al_request(&mut seg, &mut plant, position::EL5101, 2);
    al_request(&mut seg, &mut plant, position::EL5101, 4);
    assert_eq!(
        al_status(&mut seg, &mut plant, position::EL5101),
        (0x12, al_code::INVALID_INPUT_CONFIG)
    );
}

#[test]
fn lrw_of_the_whole_image_counts_six_and_moves_the_data() {
    let (mut seg, mut plant) = op_segment(true);
    // A quarter revolution is 110 000 counts: the 16-bit counter wraps.
    plant.signals = SensorSignals {
        joint_angle_rad: 0.25 * std::f64::consts::TAU,
        wrist_torque_nm: 1.1,
    };
    let (d, wkc) = cycle(&mut seg, &mut plant, 1_000_000, 2.5);
    assert_eq!(wkc, 6);
    assert_eq!(
        plant.samples,
        vec![1_000_000],
        "inputs sampled once, as the frame passes"
    );
    let counts = (COUNTS_PER_REV / 4) as u16; // 110000 wraps to 44464
    assert_eq!(u16::from_le_bytes([d[1], d[2]]), counts);
    let torque = i16::from_le_bytes([d[6], d[7]]);
    assert_eq!(torque, analog_volts_to_code(1.1 / NM_PER_VOLT));
    assert_eq!(d[5], 0, "in range");
    assert_eq!(
        &d[14..16],
        &analog_volts_to_code(2.5).to_le_bytes(),
        "outputs untouched"
    );
    let (v, t) = plant.last_output(0).unwrap();
    assert!((v - 2.5).abs() < 1e-3 && t == 1_000_000);
    assert_eq!(plant.last_output(1), Some((0.0, 1_000_000)));
    // Beyond ±10 V the input clips and says so.
    plant.signals.wrist_torque_nm = -20.0 * NM_PER_VOLT;
    let (d, _) = cycle(&mut seg, &mut plant, 2_000_000, 2.5);
    assert_eq!(i16::from_le_bytes([d[6], d[7]]), -0x7FFF);
    assert_eq!(d[5], pdo::EL3102_UNDERRANGE | pdo::EL3102_ERROR);
    // LRD and LWR alone: inputs count 1 each (EL5101, EL3102), outputs 1 each.
    let r = exchange(
        &mut seg,
        &mut plant,
        3_000_000,
        &[Dg {
            cmd: cmd::LRD,
            addr: 0,
            data: vec![0; 11],
        }],
    );
    assert_eq!(r[0].3, 2);
    let r = exchange(
        &mut seg,
        &mut plant,
        3_000_000,
        &[Dg {
            cmd: cmd::LWR,
            addr: 11,
            data: vec![0; 7],
        }],
    );
    assert_eq!(r[0].3, 2);
}

#[test]
fn el5101_set_counter_loads_the_set_value_on_its_rising_edge() {
    let (mut seg, mut plant) = op_segment(true);
    plant.signals.joint_angle_rad = 1.0;
    let mut image = [0u8; 18];
    image[11] = pdo::EL5101_SET_COUNTER_BIT;
    image[12..14].copy_from_slice(&1000u16.to_le_bytes());
    exchange(
        &mut seg,
        &mut plant,
        1,
        &[Dg {
            cmd: cmd::LRW,
            addr: 0,
            data: image.to_vec(),
        }],
    );
    let r = exchange(
        &mut seg,
        &mut plant,
        2,
        &[Dg {
            cmd: cmd::LRW,
            addr: 0,
            data: image.to_vec(),
        }],
    );
    let d = &r[0].2;
    assert_eq!(u16::from_le_bytes([d[1], d[2]]), 1000);
    assert_eq!(
        d[0] & pdo::EL5101_SET_COUNTER_BIT,
        pdo::EL5101_SET_COUNTER_BIT
    );
    plant.signals.joint_angle_rad += std::f64::consts::TAU * 10.0 / COUNTS_PER_REV as f64;
    let r = exchange(
        &mut seg,
        &mut plant,
        3,
        &[Dg {
            cmd: cmd::LRW,
            addr: 0,
            data: vec![0; 18],
        }],
    );
    assert_eq!(u16::from_le_bytes([r[0].2[1], r[0].2[2]]), 1010);
}

#[test]
fn el4132_sm_watchdog_drops_the_outputs_and_counts() {
    let (mut seg, mut plant) = op_segment(true);
    let ms = 1_000_000u64;
    cycle(&mut seg, &mut plant, 10 * ms, 4.0);
    seg.poll(10 * ms + 99 * ms, &mut plant);
    assert!(!seg.sm_watchdog_expired(position::EL4132));
    assert!((plant.last_output(0).unwrap().0 - 4.0).abs() < 1e-3);
    seg.poll(10 * ms + 150 * ms, &mut plant);
    assert!(seg.sm_watchdog_expired(position::EL4132));
    assert_eq!(
        plant.last_output(0),
        Some((0.0, 110 * ms)),
        "0 V at the expiry instant"
    );
    let mut r = [0u8; 4];
    seg.read_memory(position::EL4132, reg::WD_SM_STATUS, &mut r);
    assert_eq!(r[0] & 1, 0, "0x0440 bit 0 cleared");
    assert_eq!(r[2], 1, "0x0442 counts the expiry");
    assert_eq!(
        seg.al_state(position::EL4132),
        Some(AlState::Op),
        "the AL state stays OP"
    );
    // The next process-data write re-arms it and drives again.
    cycle(&mut seg, &mut plant, 300 * ms, 4.0);
    assert!(!seg.sm_watchdog_expired(position::EL4132));
    assert!((plant.last_output(0).unwrap().0 - 4.0).abs() < 1e-3);
    seg.read_memory(position::EL4132, reg::WD_SM_STATUS, &mut r);
    assert_eq!((r[0] & 1, r[2]), (1, 1));
    // A shorter SM watchdog time (pysoem's set_watchdog writes 0x0420): 20 ms.
    one(
        &mut seg,
        &mut plant,
        300 * ms,
        dg(
            cmd::FPWR,
            station(position::EL4132),
            reg::WD_SM,
            &200u16.to_le_bytes(),
        ),
    );
    seg.poll(321 * ms, &mut plant);
    assert_eq!(seg.sm_watchdog_expiries(position::EL4132), 2);
    // Other terminals have none.
    assert_eq!(seg.sm_watchdog_expiries(position::EL5101), 0);
}

#[test]
fn without_the_watchdog_bit_the_outputs_hold() {
    let (mut seg, mut plant) = op_segment(false);
    cycle(&mut seg, &mut plant, 0, 4.0);
    seg.poll(10_000_000_000, &mut plant);
    assert!(!seg.sm_watchdog_expired(position::EL4132));
    assert!((plant.last_output(0).unwrap().0 - 4.0).abs() < 1e-3);
}

#[test]
fn faults_drop_frames_short_the_wkc_and_force_states() {
    let (mut seg, mut plant) = op_segment(true);
    let f = frame(&[Dg {
        cmd: cmd::LRW,
        addr: 0,
        data: vec![0; 18],
    }]);
    let mut out = [0u8; 1514];
    seg.fault_drop_frames(2);
    assert_eq!(seg.process_frame(1, &f, &mut out, &mut plant), None);
    assert_eq!(seg.process_frame(2, &f, &mut out, &mut plant), None);
    assert!(plant.samples.is_empty(), "a lost frame reached no terminal");
    assert!(seg.process_frame(3, &f, &mut out, &mut plant).is_some());

    seg.fault_skip_process_data(position::EL4132, 2).unwrap();
    // A register read does not use up the fault.
    one(
        &mut seg,
        &mut plant,
        4,
        dg(cmd::BRD, 0, reg::AL_STATUS, &[0; 2]),
    );
    assert_eq!(cycle(&mut seg, &mut plant, 5, 1.0).1, 4);
    assert_eq!(cycle(&mut seg, &mut plant, 6, 1.0).1, 4);
    assert_eq!(cycle(&mut seg, &mut plant, 7, 1.0).1, 6);
    assert!(seg.fault_skip_process_data(9, 1).is_err());

    cycle(&mut seg, &mut plant, 8, 3.0);
    seg.fault_force_state(
        position::EL4132,
        AlState::SafeOp,
        al_code::SM_WATCHDOG,
        9,
        &mut plant,
    )
    .unwrap();
    assert_eq!(plant.last_output(0), Some((0.0, 9)), "outputs safe at once");
    assert_eq!(
        al_status(&mut seg, &mut plant, position::EL4132),
        (0x14, al_code::SM_WATCHDOG)
    );
    // In SAFE-OP the outputs stay safe although the frames carry 3 V; the WKC still counts.
    assert_eq!(cycle(&mut seg, &mut plant, 10, 3.0).1, 6);
    assert_eq!(plant.last_output(0).map(|o| o.0), Some(0.0));
    // OP without acknowledging: refused silently, the error stays.
    al_request(&mut seg, &mut plant, position::EL4132, 8);
    assert_eq!(
        al_status(&mut seg, &mut plant, position::EL4132),
        (0x14, al_code::SM_WATCHDOG)
    );
    al_request(&mut seg, &mut plant, position::EL4132, 0x14);
    assert_eq!(al_status(&mut seg, &mut plant, position::EL4132), (4, 0));
    al_request(&mut seg, &mut plant, position::EL4132, 8);
    cycle(&mut seg, &mut plant, 11, 3.0);
    assert!((plant.last_output(0).unwrap().0 - 3.0).abs() < 1e-3);
    assert!(seg
        .fault_force_state(position::EL4132, AlState::Op, 1, 12, &mut plant)
        .is_err());
    seg.fault_force_state(
        position::EL5101,
        AlState::Init,
        al_code::UNSPECIFIED,
        12,
        &mut plant,
    )
    .unwrap();
    assert_eq!(
        cycle(&mut seg, &mut plant, 13, 3.0).1,
        3,
        "the EL5101's share is gone"
    );
}

#[test]
fn replies_truncated_and_foreign_frames_get_no_answer() {
    let mut seg = segment();
    let mut plant = Plant::default();
    let mut out = [0u8; 1514];
    let f = frame(&[dg(cmd::APWR, 0, reg::STATION_ADDRESS, &[0x34, 0x12])]);
    // Truncated by one byte: no SubDevice acts.
    assert_eq!(
        seg.process_frame(0, &f[..f.len() - 1], &mut out, &mut plant),
        None
    );
    let (d, _, _) = one(
        &mut seg,
        &mut plant,
        0,
        dg(cmd::APRD, 0, reg::STATION_ADDRESS, &[0; 2]),
    );
    assert_eq!(d, vec![0, 0]);
    // Our own reply coming back is not processed again.
    let n = seg.process_frame(0, &f, &mut out, &mut plant).unwrap();
    let reply = out[..n].to_vec();
    assert_eq!(seg.process_frame(0, &reply, &mut out, &mut plant), None);
    // Another EtherType, another EtherCAT type, an output buffer too small.
    let mut other = f.clone();
    other[13] = 0xA5;
    assert_eq!(seg.process_frame(0, &other, &mut out, &mut plant), None);
    let mut other = f.clone();
    other[15] = 0x40;
    assert_eq!(seg.process_frame(0, &other, &mut out, &mut plant), None);
    assert_eq!(seg.process_frame(0, &f, &mut out[..10], &mut plant), None);
}

#[test]
fn garbage_never_panics() {
    // xorshift64*: deterministic, no dependency.
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    };
    let (mut seg, mut plant) = op_segment(true);
    let mut out = [0u8; 1514];
    for i in 0..20_000u64 {
        let len = (next() % 1600) as usize;
        let mut f: Vec<u8> = (0..len).map(|_| next() as u8).collect();
        // Half of them look like EtherCAT far enough to reach the datagram parser.
        if i % 2 == 0 && len >= 16 {
            f[6] &= !0x02;
            f[12] = 0x88;
            f[13] = 0xA4;
            f[15] = (f[15] & 0x0F) | 0x10;
        }
        let _ = seg.process_frame(i, &f, &mut out, &mut plant);
        // And well-formed chains of random datagrams: every command, any address, any data.
        let dgs: Vec<Dg> = (0..1 + next() % 4)
            .map(|_| {
                let len = (next() % 80) as usize;
                Dg {
                    cmd: (next() % 16) as u8,
                    addr: next() as u32,
                    data: (0..len).map(|_| next() as u8).collect(),
                }
            })
            .collect();
        let f = frame(&dgs);
        assert!(seg.process_frame(i, &f, &mut out, &mut plant).is_some());
    }
    // Still a working segment afterwards.
    let (_, wkc, _) = one(
        &mut seg,
        &mut plant,
        30_000,
        dg(cmd::BRD, 0, reg::TYPE, &[0]),
    );
    assert_eq!(wkc, 4);
}
