//! The EtherCAT segment through ethercrab: bring-up (init, the check against `[ethercat]`
//! before any output is written, PRE-OP → SAFE-OP → OP), one process-data exchange, and
//! recovery (OP requested again, the group initialised again).
//!
//! Distributed clocks: the rig's simulated segment has none, so the terminals latch their
//! inputs and apply their outputs when the exchange's frame passes them (free run), and the
//! bridge sends the grid exchange at tₙ on CLOCK_MONOTONIC. On a DC-capable segment the
//! bridge would instead configure SYNC0 with the loop's period and its first pulse on the
//! grid (`SubDeviceGroup::configure_dc_sync`, `tx_rx_dc`), steer the reference clock to
//! CLOCK_MONOTONIC, and send each exchange shortly before tₙ: the terminals would then
//! latch the inputs at SYNC0 = tₙ in hardware, whatever the host's wake-up jitter, and the
//! registers published as converted at tₙ would be exactly that.

use crate::image::{check_identities, check_image_sizes, FoundDevice, SegmentMismatch};
use crate::txrx::{OpenError, TxRx};
use ethercrab::subdevice_group::Op;
use ethercrab::{
    DefaultLock, MainDevice, MainDeviceConfig, PduStorage, RetryBehaviour, SubDeviceGroup,
    SubDeviceState, Timeouts,
};
use flexdamp_model::ethercat::{EthercatConfig, MAX_DEVICES, MAX_PROCESS_IMAGE_BYTES};
use std::time::Duration;
use thiserror::Error;

const MAX_FRAMES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);

/// The frames of the one MainDevice of the process.
static PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();

/// The group in OP.
pub type OpGroup = SubDeviceGroup<MAX_DEVICES, MAX_PROCESS_IMAGE_BYTES, DefaultLock, Op>;

/// Why the segment could not be brought up.
#[derive(Debug, Error)]
pub enum BringUpError {
    /// The raw socket could not be opened.
    #[error(transparent)]
    Open(#[from] OpenError),
    /// The process already made a MainDevice: ethercrab's PDU storage can be split only once.
    #[error("the PDU storage was already taken (one MainDevice per process)")]
    Storage,
    /// No frame came back from the interface.
    #[error(
        "no EtherCAT segment answers on {iface}: {cause} (is the cable in, the segment powered, \
         the interface up?)"
    )]
    NoAnswer {
        /// The network interface.
        iface: String,
        /// ethercrab's error.
        cause: String,
    },
    /// The segment is not the one `[ethercat]` describes; nothing was written to it.
    #[error("the segment on {iface} is not the one [ethercat] expects: {mismatch}")]
    Segment {
        /// The network interface.
        iface: String,
        /// What differs.
        mismatch: SegmentMismatch,
    },
    /// ethercrab could not map the devices' process data.
    #[error("mapping the process image failed: {cause}")]
    Mapping {
        /// ethercrab's error.
        cause: String,
    },
    /// The segment refused a state transition.
    #[error("the segment did not reach {state}: {cause}")]
    Transition {
        /// The state asked for ("PRE-OP", "SAFE-OP", "OP").
        state: &'static str,
        /// ethercrab's error.
        cause: String,
    },
    /// A device stayed out of OP past `state_timeout_s`.
    #[error(
        "device at position {position} ({name}) did not reach OP within {timeout_s} s: it is in \
         {state} (AL status code {code})"
    )]
    NotOp {
        /// Its position on the bus.
        position: usize,
        /// Its name.
        name: String,
        /// The AL state it is in.
        state: String,
        /// Its AL status code, as text.
        code: String,
        /// How long it was given (s).
        timeout_s: f64,
    },
}

impl BringUpError {
    /// Whether trying again may help (the bus did not answer, a frame was lost); a segment that
    /// answered and is wrong, or an interface that cannot be opened, is final.
    pub fn is_transient(&self) -> bool {
        matches!(
            self,
            BringUpError::NoAnswer { .. } | BringUpError::Transition { .. }
        )
    }
}

/// Why one exchange gave nothing usable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExchangeError {
    /// The frame did not come back in time (or could not be sent).
    Lost,
    /// The group is not up (being initialised again).
    NoGroup,
}

/// What one exchange brought back.
#[derive(Debug, Clone, Copy, Default)]
pub struct Exchange {
    /// The working counter the frame came back with.
    pub wkc: u16,
    /// The devices' AL states, in bus order (0 = not reported).
    pub states: [u8; MAX_DEVICES],
    /// Whether every device reported OP.
    pub all_op: bool,
    /// The EL5101's 16-bit counter, as read.
    pub encoder_raw: u16,
    /// The EL3102 channel 1's INT16 code, as read.
    pub torque_code: i16,
    /// From sending to the reply (ns).
    pub rtt_ns: u64,
    /// When it was sent (ns, `CLOCK_MONOTONIC`).
    pub t_sent_ns: u64,
}

/// The MainDevice on one interface, and its group once up.
pub struct Bus {
    /// The network interface it owns.
    pub iface: String,
    md: &'static MainDevice<'static>,
    _txrx: TxRx,
    group: Option<OpGroup>,
    cfg: EthercatConfig,
    map: crate::image::SignalMap,
    /// The devices found at the newest bring-up.
    pub found: Vec<FoundDevice>,
}

/// How often a bring-up in progress lets the process beat: well within the supervisor's
/// hang deadline (`heartbeat_timeout_s`).
pub const ALIVE_PERIOD: Duration = Duration::from_millis(20);

fn now_ns() -> u64 {
    flexdamp_runtime::rt::now_ns()
}

impl Bus {
    /// Opens the interface and starts the TX/RX thread; nothing is sent yet. Not real-time.
    pub fn open(iface: &str, cfg: &EthercatConfig) -> Result<Bus, BringUpError> {
        let (tx, rx, pdu_loop) = PDU_STORAGE.try_split().map_err(|_| BringUpError::Storage)?;
        let txrx = TxRx::start(iface, tx, rx)?;
        let timeouts = Timeouts {
            state_transition: Duration::from_secs_f64(cfg.state_timeout_s),
            pdu: Duration::from_secs_f64(cfg.pdu_timeout_s),
            // A terminal's SII is read word by word; give it what a busy machine needs.
            eeprom: Duration::from_millis(50),
            wait_loop_delay: Duration::from_millis(1),
            ..Timeouts::default()
        };
        // Two resends of a lost frame: bring-up sends hundreds of frames, and this machine can
        // stall for milliseconds. An exchange that needed one is seen by its round trip.
        let md = Box::leak(Box::new(MainDevice::new(
            pdu_loop,
            timeouts,
            MainDeviceConfig {
                dc_static_sync_iterations: 0,
                retry_behaviour: RetryBehaviour::Count(2),
            },
        )));
        Ok(Bus {
            iface: iface.to_string(),
            md,
            _txrx: txrx,
            group: None,
            map: crate::image::SignalMap::new(cfg),
            cfg: cfg.clone(),
            found: Vec::new(),
        })
    }

    /// The TX/RX thread's counters.
    pub fn txrx(&self) -> &crate::txrx::TxRxCounters {
        &self._txrx.counters
    }

    /// Whether the segment is up: checked and its group in OP.
    pub fn is_up(&self) -> bool {
        self.group.is_some()
    }

    /// Initialises the segment, checks it against `[ethercat]` (count, identity per
    /// position, process-image sizes) before any output is written, then brings it to OP,
    /// exchanging process data with all outputs zero meanwhile (as terminals with watchdogs
    /// need). Drops the group it had first. Not real-time: it takes as long as the
    /// segment's answers (seconds, with the link down), and calls `alive` every
    /// [`ALIVE_PERIOD`] meanwhile, so that the process goes on beating while it waits.
    pub fn bring_up(&mut self, alive: &mut dyn FnMut()) -> Result<(), BringUpError> {
        self.group = None;
        let md = self.md;
        let iface = self.iface.clone();
        let cfg = self.cfg.clone();
        let keepalive = async {
            loop {
                async_io::Timer::after(ALIVE_PERIOD).await;
                alive();
            }
        };
        let init = async {
            let group = md
                .init_single_group::<MAX_DEVICES, MAX_PROCESS_IMAGE_BYTES>(
                    ethercrab::std::ethercat_now,
                )
                .await
                .map_err(|e| BringUpError::NoAnswer {
                    iface: iface.clone(),
                    cause: e.to_string(),
                })?;
            // Identity first: nothing but discovery has been sent.
            let mut found: Vec<FoundDevice> = group
                .iter(md)
                .map(|sd| FoundDevice {
                    name: sd.name().to_string(),
                    vendor_id: sd.identity().vendor_id,
                    product_code: sd.identity().product_id,
                    input_bytes: 0,
                    output_bytes: 0,
                })
                .collect();
            check_identities(&found, &cfg.devices).map_err(|mismatch| BringUpError::Segment {
                iface: iface.clone(),
                mismatch,
            })?;
            let group = group
                .into_pre_op_pdi(md)
                .await
                .map_err(|e| BringUpError::Mapping {
                    cause: e.to_string(),
                })?;
            for (f, sd) in found.iter_mut().zip(group.iter(md)) {
                let io = sd.io_raw();
                f.input_bytes = io.inputs().len();
                f.output_bytes = io.outputs().len();
            }
            check_image_sizes(&found, &cfg.devices).map_err(|mismatch| BringUpError::Segment {
                iface: iface.clone(),
                mismatch,
            })?;
            let group = group
                .into_safe_op(md)
                .await
                .map_err(|e| BringUpError::Transition {
                    state: "SAFE-OP",
                    cause: e.to_string(),
                })?;
            let group = group
                .request_into_op(md)
                .await
                .map_err(|e| BringUpError::Transition {
                    state: "OP",
                    cause: e.to_string(),
                })?;
            // Outputs are all zero (the PDI starts zeroed); exchange until every device is
            // in OP, or name the one that is not.
            let deadline = now_ns() + (cfg.state_timeout_s * 1e9) as u64;
            loop {
                if let Ok(r) = group.tx_rx(md).await {
                    if r.all_op() {
                        break;
                    }
                }
                if now_ns() > deadline {
                    for (position, sd) in group.iter(md).enumerate() {
                        let (state, code) = match sd.status().await {
                            Ok((s, c)) => (s.to_string(), c.to_string()),
                            Err(e) => ("unknown".to_string(), e.to_string()),
                        };
                        if state != SubDeviceState::Op.to_string() {
                            return Err(BringUpError::NotOp {
                                position,
                                name: sd.name().to_string(),
                                state,
                                code,
                                timeout_s: cfg.state_timeout_s,
                            });
                        }
                    }
                    return Err(BringUpError::Transition {
                        state: "OP",
                        cause: "the exchanges never came back with every device in OP".into(),
                    });
                }
                async_io::Timer::after(Duration::from_millis(1)).await;
            }
            Ok::<_, BringUpError>((group, found))
        };
        let group = async_io::block_on(futures_lite::future::or(init, keepalive))?;
        self.found = group.1;
        self.group = Some(group.0);
        Ok(())
    }

    /// One process-data exchange carrying `output_code` on the amplifier's channel (every
    /// other output zero): the inputs it brought back, the working counter and the devices'
    /// states. Real-time: yes on the bridge's side (no allocation, no log); ethercrab's frame
    /// timeout registers an async-io timer.
    pub fn exchange(&self, output_code: i16) -> Result<Exchange, ExchangeError> {
        let group = self.group.as_ref().ok_or(ExchangeError::NoGroup)?;
        let md = self.md;
        let (amp_pos, amp_off) = self.map.amplifier;
        if let Ok(sd) = group.subdevice(md, amp_pos) {
            let mut out = sd.outputs_raw_mut();
            crate::image::write_i16(&mut out, amp_off, output_code);
        }
        let t0 = now_ns();
        let r = async_io::block_on(group.tx_rx(md)).map_err(|_| ExchangeError::Lost)?;
        let rtt_ns = now_ns().saturating_sub(t0);
        let mut x = Exchange {
            wkc: r.working_counter,
            all_op: r.all_op() && r.subdevice_states.len() == self.cfg.devices.len(),
            rtt_ns,
            t_sent_ns: t0,
            ..Exchange::default()
        };
        for (slot, s) in x.states.iter_mut().zip(r.subdevice_states.iter()) {
            *slot = u8::from(*s);
        }
        let (enc_pos, enc_off) = self.map.encoder;
        if let Ok(sd) = group.subdevice(md, enc_pos) {
            x.encoder_raw = crate::image::read_u16(&sd.inputs_raw(), enc_off).unwrap_or(0);
        }
        let (t_pos, t_off) = self.map.torque;
        if let Ok(sd) = group.subdevice(md, t_pos) {
            x.torque_code = crate::image::read_u16(&sd.inputs_raw(), t_off).unwrap_or(0) as i16;
        }
        Ok(x)
    }

    /// Asks every device the newest exchange saw in SAFE-OP to go back to OP (acknowledging
    /// its error first). Returns how many were asked. Not real-time.
    pub fn request_op(&self, states: &[u8]) -> usize {
        let Some(group) = self.group.as_ref() else {
            return 0;
        };
        let md = self.md;
        let mut asked = 0;
        for (i, sd) in group.iter(md).enumerate() {
            let state = states.get(i).copied().unwrap_or(0) & 0x0F;
            if state == u8::from(SubDeviceState::SafeOp) {
                // AL control: SAFE-OP with the error acknowledged, then OP.
                let _ = async_io::block_on(async {
                    sd.register_write(0x0120u16, 0x0014u16).await?;
                    sd.register_write(0x0120u16, 0x0008u16).await
                });
                asked += 1;
            }
        }
        asked
    }

    /// Forgets the group (the link or the devices were lost): the next
    /// [`Bus::bring_up`] initialises it again. Not real-time.
    pub fn drop_group(&mut self) {
        self.group = None;
    }
}
