//! ethercrab 0.7, the MainDevice the project's bridge is built on, accepts the simulated
//! EtherCAT segment: on one end of a real veth pair, with the real `rig-sim --ethercat` on the
//! other, it initialises the group (SII, topology, strict bit fields), reaches OP, exchanges
//! process data with the working counter of the whole segment, and turns the joint.
//!
//! Needs root (a veth pair, raw sockets) and `ip`; without them the test fails saying so.

use ethercrab::std::{ethercat_now, tx_rx_task};
use ethercrab::{MainDevice, MainDeviceConfig, PduStorage, SubDeviceState, Timeouts};
use flexdamp_ethercat::terminals::{self, analog_volts_to_code, pdo, position, SEGMENT};
use flexdamp_msg::{sim_command, SimCommand};
use flexdamp_runtime::ipc::{publisher, services, Domain};
use std::time::Duration;
use tests::ethercat::{start_rig_sim, Veth};
use tests::TestDeployment;

const MAX_SUBDEVICES: usize = 8;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);
const MAX_FRAMES: usize = 16;
const PDI_LEN: usize = 64;

static PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();

/// What the MainDevice saw.
#[derive(Debug, Default)]
struct Observed {
    /// (name, vendor, product, revision) per SubDevice, in line order.
    found: Vec<(String, u32, u32, u32)>,
    /// (input bytes, output bytes) per SubDevice.
    sizes: Vec<(usize, usize)>,
    wkcs: Vec<u16>,
    all_op: bool,
    counts_moved_at_rest: i64,
    counts_moved_driven: i64,
    /// Working counters after a bus fault was injected into the running rig-sim: the EL4132
    /// misses the next [`SKIPPED`] process-data frames.
    wkcs_after_fault: Vec<u16>,
}

/// Process-data frames the injected fault makes the EL4132 miss.
const SKIPPED: u32 = 5;

/// The EL5101's 16-bit counter from its inputs.
fn counter(inputs: &[u8]) -> u16 {
    u16::from_le_bytes([inputs[pdo::EL5101_COUNTER], inputs[pdo::EL5101_COUNTER + 1]])
}

async fn exchange(
    md: &MainDevice<'_>,
    inject: impl Fn(),
) -> Result<Observed, ethercrab::error::Error> {
    let mut obs = Observed::default();
    let group = md
        .init_single_group::<MAX_SUBDEVICES, PDI_LEN>(ethercat_now)
        .await?;
    for s in group.iter(md) {
        let id = s.identity();
        obs.found.push((
            s.name().to_string(),
            id.vendor_id,
            id.product_id,
            id.revision,
        ));
    }
    let group = group.into_op(md).await?;
    for s in group.iter(md) {
        obs.sizes
            .push((s.inputs_raw().len(), s.outputs_raw().len()));
    }
    // Phases of (volts on the EL4132 channel 1, cycles at ~1 kHz): settle, at rest, driven,
    // back to 0 V.
    let phases = [(0.0, 1000), (0.0, 100), (3.0, 500), (0.0, 200)];
    let mut counts = 0i64;
    let mut last: Option<u16> = None;
    let mut moved = [0i64; 4];
    obs.all_op = true;
    for (phase, &(volts, cycles)) in phases.iter().enumerate() {
        let start = counts;
        for _ in 0..cycles {
            if let Some(el4132) = group.iter(md).nth(position::EL4132) {
                let mut o = el4132.outputs_raw_mut();
                o[pdo::EL4132_CH1..pdo::EL4132_CH1 + 2]
                    .copy_from_slice(&analog_volts_to_code(volts).to_le_bytes());
            }
            let r = group.tx_rx(md).await?;
            obs.wkcs.push(r.working_counter);
            obs.all_op &= r.subdevice_states.iter().all(|s| *s == SubDeviceState::Op);
            if let Some(el5101) = group.iter(md).nth(position::EL5101) {
                let c = counter(&el5101.inputs_raw());
                if let Some(l) = last {
                    counts += c.wrapping_sub(l) as i16 as i64;
                }
                last = Some(c);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        moved[phase] = counts - start;
    }
    obs.counts_moved_at_rest = moved[1];
    obs.counts_moved_driven = moved[2];
    // A fault injected into the running rig-sim over iceoryx2, as a fault campaign would;
    // rig-sim takes commands between frames, so exactly the next SKIPPED frames come short.
    inject();
    std::thread::sleep(Duration::from_millis(50));
    for _ in 0..100 {
        let r = group.tx_rx(md).await?;
        obs.wkcs_after_fault.push(r.working_counter);
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(obs)
}

#[test]
fn ethercrab_initialises_reaches_op_and_drives_the_joint() {
    let _serial = tests::serial();
    let veth = Veth::new("c");
    let mut dep = TestDeployment::new("eccrab", |_| {});
    start_rig_sim(&mut dep, &veth.b);
    let (tx, rx, pdu_loop) = PDU_STORAGE
        .try_split()
        .expect("the PDU storage splits once");
    let md = MainDevice::new(pdu_loop, Timeouts::default(), MainDeviceConfig::default());
    let task = tx_rx_task(&veth.a, tx, rx).expect("ethercrab's TX/RX task on the veth end");
    let io = std::thread::spawn(move || futures_lite::future::block_on(task).map(|_| ()));
    let ipc = Domain::new(&dep.cfg.deployment).unwrap();
    let node = ipc.node("ecat-faults").unwrap();
    let commands = publisher(&node, services::SIM_COMMAND).unwrap();
    let inject = || {
        commands
            .send_copy(SimCommand::new(
                flexdamp_msg::SimCommandKind::BusSkipProcessData,
                sim_command::bus_fault_value(position::EL4132 as u16, SKIPPED),
            ))
            .expect("sending the bus fault");
    };
    let result = futures_lite::future::block_on(exchange(&md, inject));
    drop(commands);
    drop(node);
    // A receive error ends ethercrab's TX/RX task (a duplicate or late reply, a bad frame):
    // say so rather than only the timeouts it causes.
    let io_error = io
        .is_finished()
        .then(|| io.join().ok().and_then(|r| r.err()))
        .flatten();
    dep.stop();
    let obs = result
        .unwrap_or_else(|e| panic!("ethercrab: {e:?}; TX/RX task: {io_error:?}\n{}", dep.logs()));
    assert!(io_error.is_none(), "TX/RX task ended: {io_error:?}");
    eprintln!(
        "found {:?}, sizes {:?}, {} cycles, moved at rest {}, driven {}",
        obs.found,
        obs.sizes,
        obs.wkcs.len(),
        obs.counts_moved_at_rest,
        obs.counts_moved_driven
    );
    assert_eq!(obs.found.len(), 4, "{obs:#?}");
    for ((name, vendor, product, revision), spec) in obs.found.iter().zip(SEGMENT) {
        assert!(
            name.starts_with(spec.order_code),
            "{name} for {}",
            spec.order_code
        );
        assert_eq!(*vendor, terminals::BECKHOFF_VENDOR_ID);
        assert_eq!(*product, spec.identity.product_code);
        assert_eq!(*revision, spec.identity.revision);
    }
    let want: Vec<_> = SEGMENT
        .iter()
        .map(|s| (s.input_bytes() as usize, s.output_bytes() as usize))
        .collect();
    assert_eq!(obs.sizes, want);
    assert!(obs.all_op);
    assert!(obs.wkcs.len() >= 1800);
    assert!(obs.wkcs.iter().all(|&w| w == 6), "{:?}", obs.wkcs);
    assert!(obs.counts_moved_at_rest.abs() <= 2, "{obs:#?}");
    assert!(obs.counts_moved_driven.abs() > 1000, "{obs:#?}");
    // The EL4132's share (2: LRW read + write) missing from exactly the faulted frames.
    let short = obs.wkcs_after_fault.iter().filter(|&&w| w == 4).count();
    assert_eq!(short, SKIPPED as usize, "{:?}", obs.wkcs_after_fault);
    assert!(
        obs.wkcs_after_fault.iter().all(|&w| w == 4 || w == 6),
        "{:?}",
        obs.wkcs_after_fault
    );
    assert_eq!(obs.wkcs_after_fault.last(), Some(&6));
}
