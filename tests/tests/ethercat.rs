//! The EtherCAT bridge on real frames: a veth pair made for the test, `rig-sim --ethercat B`
//! answering as the rig's four terminals on one end, `ethercat-io` as the MainDevice on the
//! other, and the loop's services checked over real iceoryx2.
//!
//! Needs root (the veth pair: CAP_NET_ADMIN; the raw sockets: CAP_NET_RAW) and `ip`
//! (iproute2); without them the tests fail saying so. CI runs as root.

use flexdamp_control::rig_io::IoScaling;
use flexdamp_model::config::RigIoKind;
use flexdamp_msg::{BusState, BusStatus, DacWrite, RawHardware};
use flexdamp_runtime::ipc::{notifier, publisher, services, subscriber, Domain};
use std::process::Command;
use std::time::{Duration, Instant};
use tests::ethercat::Veth;
use tests::TestDeployment;

/// The simulated segment (rig-sim in a deployment of its own: it publishes no registers
/// towards the loop) and the bridge's deployment on the other end.
fn segment(tag: &str, veth: &Veth) -> TestDeployment {
    let mut sim = TestDeployment::new(&format!("{tag}s"), |_| {});
    sim.spawn_binary(
        "rig-sim",
        tests::binary("rig-sim"),
        &["--ethercat", &veth.b],
    );
    sim
}

fn bridge_deployment(
    tag: &str,
    iface: &str,
    edit: impl FnOnce(&mut flexdamp_model::config::RigConfig),
) -> TestDeployment {
    TestDeployment::new(tag, |c| {
        c.deployment.io = RigIoKind::parse(&format!("ethercat:{iface}")).unwrap();
        edit(c);
    })
}

/// Waits for the child `name` of `dep` to exit; its log.
fn exit_log(dep: &mut TestDeployment, name: &str, timeout: Duration) -> String {
    assert!(
        dep.wait_output(name, timeout).is_some(),
        "{name} did not exit within {timeout:?}\n{}",
        dep.logs()
    );
    dep.logs()
}

#[test]
fn the_bridge_publishes_grid_registers_and_a_dac_write_moves_the_encoder() {
    let _serial = tests::serial();
    let veth = Veth::new("t1");
    let mut sim = segment("ecg", &veth);
    let mut dep = bridge_deployment("ecgi", &veth.a, |_| {});
    let d = Domain::new(&dep.cfg.deployment).unwrap();
    let node = d.node("test-ethercat").unwrap();
    let raw = subscriber(&node, services::HW_RAW).unwrap();
    let bus = subscriber(&node, services::HW_BUS).unwrap();
    let dac = publisher(&node, services::HW_DAC).unwrap();
    let dac_event = notifier(&node, services::HW_DAC).unwrap();
    dep.spawn_binary("ethercat-io", tests::binary("ethercat-io"), &[]);

    let period_ns = (1e9 / dep.cfg.model.sample_rate_hz).round() as u64;
    let mut grid: Vec<RawHardware> = Vec::new();
    let start = Instant::now();
    while grid.len() < 100 && start.elapsed() < Duration::from_secs(30) {
        while let Ok(Some(s)) = raw.receive() {
            grid.push(*s);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        grid.len() >= 100,
        "only {} registers in 30 s\n{}\n{}",
        grid.len(),
        dep.logs(),
        sim.logs()
    );
    // Stamped on the loop's grid, in order, each instant once.
    for w in grid.windows(2) {
        assert_eq!(w[0].t_ns % period_ns, 0, "{:?}", w[0]);
        assert!(w[1].t_ns > w[0].t_ns, "{:?} then {:?}", w[0], w[1]);
    }
    // Most instants of the stretch made it (a loaded machine may skip a few).
    let span = (grid.last().unwrap().t_ns - grid[0].t_ns) / period_ns + 1;
    assert!(
        grid.len() as u64 * 10 >= span * 8,
        "{} registers over {span} instants",
        grid.len()
    );

    // A few volts, written as actuator-proc writes them (every period, within the
    // watchdog), make the joint turn.
    let scaling = IoScaling::from_config(&dep.cfg);
    let before = grid.last().unwrap().encoder_counts;
    let code = scaling.dac_code(3.0);
    let mut last = before;
    let mut last_code = 0;
    let t0 = Instant::now();
    let mut seq = 1;
    while t0.elapsed() < Duration::from_millis(800) {
        dac.send_copy(DacWrite {
            seq,
            t_written_ns: flexdamp_runtime::rt::now_ns(),
            code,
            source: flexdamp_msg::Source::Controller as u32,
        })
        .unwrap();
        dac_event.notify().unwrap();
        seq += 1;
        std::thread::sleep(Duration::from_millis(5));
        while let Ok(Some(s)) = raw.receive() {
            last = s.encoder_counts;
            last_code = s.dac_code;
        }
    }
    assert_eq!(last_code, code, "the registers carry the output sent");
    // 0 V again, so the joint is left at rest.
    for _ in 0..5 {
        let _ = dac.send_copy(DacWrite {
            seq,
            t_written_ns: flexdamp_runtime::rt::now_ns(),
            code: 0,
            source: flexdamp_msg::Source::Zero as u32,
        });
        let _ = dac_event.notify();
        std::thread::sleep(Duration::from_millis(5));
    }
    let moved = last - before;
    let moved_rad = scaling.joint_angle_rad(moved);
    eprintln!("3 V for 0.8 s: the encoder moved {moved} counts ({moved_rad:.3} rad)");
    assert!(
        moved.abs() > 1000,
        "the encoder moved {moved} counts under 3 V\n{}\n{}",
        dep.logs(),
        sim.logs()
    );

    // The bus status: OP, the segment's working counter, every device in OP.
    std::thread::sleep(Duration::from_millis(300));
    let mut status = None;
    while let Ok(Some(s)) = bus.receive() {
        status = Some(*s);
    }
    let s = status.expect("a bus status");
    eprintln!(
        "bus: {:?}, {} exchanges, WKC {}/{}, {} WKC errors, {} lost, last round trip {} µs, \
         max {} µs",
        s.bus_state(),
        s.exchanges,
        s.last_wkc,
        s.expected_wkc,
        s.wkc_errors,
        s.lost,
        s.last_rtt_ns / 1000,
        s.max_rtt_ns / 1000
    );
    assert_eq!(s.bus_state(), BusState::Op, "{s:?}");
    assert_eq!((s.expected_wkc, s.last_wkc, s.devices), (6, 6, 4), "{s:?}");
    assert_eq!(&s.al_states[..4], &[8, 8, 8, 8], "{s:?}");
    assert!(s.last_rtt_ns > 0 && s.max_rtt_ns >= s.last_rtt_ns, "{s:?}");

    dep.stop();
    let log = dep.logs();
    let rtt = log
        .lines()
        .rfind(|l| l.contains("bus round trip"))
        .unwrap_or("no round-trip line");
    eprintln!("{rtt}");
    sim.stop();
}

#[test]
fn a_wrong_product_code_at_position_2_is_refused_before_any_output() {
    let _serial = tests::serial();
    let veth = Veth::new("t2");
    let mut sim = segment("ecw", &veth);
    let mut dep = bridge_deployment("ecwi", &veth.a, |c| {
        // An EL4102 expected where the segment has its EL4132.
        c.ethercat.devices[2].name = "EL4102".into();
        c.ethercat.devices[2].product_code = 0x1006_3052;
    });
    dep.spawn_binary("ethercat-io", tests::binary("ethercat-io"), &[]);
    let log = exit_log(&mut dep, "ethercat-io", Duration::from_secs(30));
    let line = log
        .lines()
        .find(|l| l.contains("position 2"))
        .unwrap_or_else(|| panic!("no error naming position 2\n{log}\n{}", sim.logs()));
    assert!(line.contains("expected EL4102"), "{line}");
    assert!(line.contains("product 0x10063052"), "{line}");
    assert!(line.contains("found EL4132"), "{line}");
    assert!(line.contains("product 0x10243052"), "{line}");
    assert!(!log.contains("ethercat-io running"), "{log}");
    sim.stop();
}

#[test]
fn a_missing_interface_is_refused() {
    let _serial = tests::serial();
    let iface = format!("fe{}none", std::process::id());
    let dep = bridge_deployment("ecn", &iface, |_| {});
    let config = dep.config_path.display().to_string();
    let out = Command::new(tests::binary("ethercat-io"))
        .args(["--config", &config])
        .output()
        .expect("running ethercat-io");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    // As root the interface is looked up; without CAP_NET_RAW the socket is refused first.
    // SAFETY: geteuid(2) has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        assert!(
            err.contains(&format!("network interface {iface:?} does not exist")),
            "{err}"
        );
    } else {
        assert!(err.contains("CAP_NET_RAW"), "{err}");
    }
}

#[test]
fn the_bridge_refuses_a_deployment_on_the_simulated_rig() {
    let _serial = tests::serial();
    let dep = TestDeployment::new("ecsim", |_| {});
    let config = dep.config_path.display().to_string();
    let out = Command::new(tests::binary("ethercat-io"))
        .args(["--config", &config])
        .output()
        .expect("running ethercat-io");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("deployment.io is \"sim\"") && err.contains("ethercat:IFACE"),
        "{err}"
    );
}

/// The newest bus status once `pred` holds (or None after `timeout`).
fn wait_bus(
    bus: &flexdamp_runtime::ipc::Subscriber<BusStatus>,
    timeout: Duration,
    pred: impl Fn(&BusStatus) -> bool,
) -> Option<BusStatus> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        while let Ok(Some(s)) = bus.receive() {
            if pred(&s) {
                return Some(*s);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

#[test]
fn the_bridge_recovers_from_a_terminal_leaving_op_and_from_lost_frames() {
    use flexdamp_msg::{sim_command, SimCommand};
    let _serial = tests::serial();
    let veth = Veth::new("t3");
    let mut sim = segment("ecr", &veth);
    let mut dep = bridge_deployment("ecri", &veth.a, |_| {});
    let d = Domain::new(&dep.cfg.deployment).unwrap();
    let node = d.node("test-ethercat").unwrap();
    let bus = subscriber(&node, services::HW_BUS).unwrap();
    let raw = subscriber(&node, services::HW_RAW).unwrap();
    // Faults go to rig-sim, in its own deployment.
    let sd = Domain::new(&sim.cfg.deployment).unwrap();
    let sim_node = sd.node("test-ethercat-faults").unwrap();
    let faults = publisher(&sim_node, services::SIM_COMMAND).unwrap();
    dep.spawn_binary("ethercat-io", tests::binary("ethercat-io"), &[]);
    let op = |s: &BusStatus| s.bus_state() == BusState::Op;
    let s0 = wait_bus(&bus, Duration::from_secs(30), op)
        .unwrap_or_else(|| panic!("never in OP\n{}\n{}", dep.logs(), sim.logs()));
    let fault = |kind: flexdamp_msg::SimCommandKind, value: f64| {
        faults.send_copy(SimCommand::new(kind, value)).unwrap();
    };

    // The EL4132 falls to SAFE-OP with an error: asked back to OP, acknowledged.
    fault(
        flexdamp_msg::SimCommandKind::BusTerminalSafeOp,
        sim_command::bus_fault_value(2, 0x001B),
    );
    let s1 = wait_bus(&bus, Duration::from_secs(10), |s| {
        op(s) && s.op_requests > s0.op_requests
    })
    .unwrap_or_else(|| panic!("not back in OP by an OP request\n{}", dep.logs()));
    eprintln!("SAFE-OP at position 2: {s1:?}");

    // Frames lost for long enough to count as a lost link: the group is brought up again.
    fault(
        flexdamp_msg::SimCommandKind::BusDropFrames,
        sim_command::bus_fault_value(0, 100),
    );
    let s2 = wait_bus(&bus, Duration::from_secs(20), |s| {
        op(s) && s.reinits > s1.reinits
    })
    .unwrap_or_else(|| panic!("not back in OP by a re-init\n{}", dep.logs()));
    eprintln!("100 frames lost: {s2:?}");
    assert!(s2.lost >= 20, "{s2:?}");

    // A terminal back in INIT has lost its mapping: initialised again too.
    fault(
        flexdamp_msg::SimCommandKind::BusTerminalInit,
        sim_command::bus_fault_value(1, 0),
    );
    let s3 = wait_bus(&bus, Duration::from_secs(20), |s| {
        op(s) && s.reinits > s2.reinits
    })
    .unwrap_or_else(|| panic!("not back in OP after INIT\n{}", dep.logs()));
    eprintln!("INIT at position 1: {s3:?}");

    // Registers flow again, on the grid; the bridge never exited.
    while raw.receive().ok().flatten().is_some() {}
    std::thread::sleep(Duration::from_millis(200));
    let period_ns = (1e9 / dep.cfg.model.sample_rate_hz).round() as u64;
    let mut n = 0;
    while let Ok(Some(s)) = raw.receive() {
        assert_eq!(s.t_ns % period_ns, 0, "{s:?}");
        n += 1;
    }
    assert!(n >= 10, "{n} registers in 200 ms after recovery");
    dep.stop();
    sim.stop();
}
