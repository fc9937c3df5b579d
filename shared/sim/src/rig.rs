//! The simulated rig's hardware around the truth plant: the DAQ converting at an instant, the
//! amplifier's watchdog, and what an operator can do to the rig (strike the tip, change the
//! payload). A pure step: every method is given the time, nothing here reads a clock, touches
//! IPC or logs. rig-sim moves its inputs and outputs over iceoryx2; in one process (the
//! offline experiment, the bench's baseline) it is the [`RigIo`] the loop reads and writes.
//!
//! Time is CLOCK_MONOTONIC nanoseconds; the plant's state belongs to [`SimRig::plant_ns`],
//! which only moves forward. A conversion asked for an instant already simulated (the process
//! woke late; a DAQ's timer does not) is interpolated between the stored conversions around it.
//!
//! **Hardware-timed conversions** ([`SimRig::convert_on_grid`]): like a DAQ card that converts
//! on its own clock, the rig converts at every instant tₙ = n·T of the loop's grid and hands
//! out registers stamped tₙ. The DAC holds its value between writes, so the conversion at tₙ
//! is known as soon as the last write before tₙ has arrived: the write answering sample n − 1
//! (tagged with its sequence number n − 1). The rig then runs ahead to tₙ and converts at
//! once, before tₙ, and the loop reads the registers at tₙ without waking anyone. A write that
//! arrives after tₙ took effect after the conversion, as on the real card; without a write,
//! the conversion happens when tₙ is reached.

use crate::plant::TruthPlant;
use flexdamp_control::rig_io::{DacTag, IoScaling, RawReading, Reading, RigIo};
use flexdamp_model::config::{ConfigError, RigConfig};
use flexdamp_msg::{SimCommand, SimTruth};

/// Stored conversions, at rig-sim's rate (1 kHz): 64 ms of them, longer than any wake-up
/// delay after which a latch answer is still of use.
const HISTORY: usize = 64;

/// The simulated DAQ card, amplifier and beam.
#[derive(Debug, Clone)]
pub struct SimRig {
    plant: TruthPlant,
    /// For a payload change, which builds a new plant (not real-time).
    cfg: RigConfig,
    seed: u64,
    added_mass_kg: f64,
    zero_code: i32,
    plant_ns: u64,
    watchdog_ns: u64,
    last_write_ns: u64,
    /// The amplifier holds 0 V: its watchdog tripped, or no write has come yet.
    watchdog_active: bool,
    writes: u64,
    trips: u64,
    history: [(u64, RawReading); HISTORY],
    history_next: usize,
    /// Injected faults of the wrist-torque channel (fault injection only).
    torque_fault: TorqueFault,
    /// The loop's sample period (ns): the grid of hardware-timed conversions.
    grid_ns: u64,
    /// The newest grid instant converted (0: none yet).
    grid_done_ns: u64,
}

/// A fault of the wrist-torque channel, as the DAQ would deliver it: applied to every
/// conversion the card hands out, never to the plant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TorqueFault {
    /// The torque reading changes sign (a miswired channel).
    pub sign_flip: bool,
    /// Stuck: `Some(None)` until the next conversion, then held at that conversion's counts.
    pub stuck: Option<Option<i32>>,
    /// Added to every torque reading (counts): a bias step.
    pub bias_counts: i32,
}

impl TorqueFault {
    fn apply(&mut self, mut raw: RawReading) -> RawReading {
        if let Some(held) = self.stuck.as_mut() {
            raw.torque_counts = *held.get_or_insert(raw.torque_counts);
            return raw;
        }
        if self.sign_flip {
            raw.torque_counts = raw.torque_counts.saturating_neg();
        }
        raw.torque_counts = raw.torque_counts.saturating_add(self.bias_counts);
        raw
    }
}

/// What a [`SimCommand`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SimEvent {
    /// The tip was struck.
    Struck {
        /// The impulse (N·s).
        impulse_n_s: f64,
    },
    /// The added mass changed (the plant rebuilt, its state kept where it can).
    PayloadChanged {
        /// The new added mass (kg).
        added_mass_kg: f64,
    },
    /// The wrist-torque channel's injected fault changed.
    TorqueFault(TorqueFault),
}

/// Why a [`SimCommand`] was refused; the rig is unchanged.
#[derive(Debug, thiserror::Error)]
pub enum SimCommandError {
    /// A kind no [`flexdamp_msg::SimCommandKind`] has.
    #[error("unknown sim command kind {kind}")]
    Unknown {
        /// The wire value no [`flexdamp_msg::SimCommandKind`] has.
        kind: u32,
    },
    /// A value that is not finite.
    #[error("sim command kind {kind} needs a finite value, got {value}")]
    InvalidValue {
        /// The command's kind (wire value).
        kind: u32,
        /// The value it carried.
        value: f64,
    },
    /// The new added mass is outside the configuration's domain.
    #[error("refused payload change: {0}")]
    Payload(#[from] ConfigError),
}

impl SimRig {
    /// The rig at `now_ns` with `added_mass_kg` on the beam, its sensor noise seeded with
    /// `seed`; the amplifier at 0 V until the first DAC write. Not real-time (allocates).
    pub fn new(
        cfg: &RigConfig,
        added_mass_kg: f64,
        seed: u64,
        now_ns: u64,
    ) -> Result<Self, ConfigError> {
        Ok(SimRig {
            plant: TruthPlant::new(cfg, added_mass_kg, seed)?,
            cfg: cfg.clone(),
            seed,
            added_mass_kg,
            zero_code: IoScaling::from_config(cfg).dac_code(0.0),
            plant_ns: now_ns,
            watchdog_ns: (cfg.deployment.dac_watchdog_s * 1e9) as u64,
            last_write_ns: now_ns,
            watchdog_active: true,
            writes: 0,
            trips: 0,
            history: [(0, RawReading::default()); HISTORY],
            history_next: 0,
            torque_fault: TorqueFault::default(),
            grid_ns: ((1e9 / cfg.model.sample_rate_hz).round() as u64).max(1),
            grid_done_ns: 0,
        })
    }

    /// Moves the rig's clock to `now_ns` without simulating the time in between: for a rig
    /// built before its process is ready to run it (before it takes real-time priority).
    /// The rig is then as [`SimRig::new`] would build it at `now_ns`, as long as nothing was
    /// simulated, written or converted yet; afterwards it changes nothing. Real-time: yes.
    pub fn restart_clock(&mut self, now_ns: u64) {
        if self.writes > 0 || self.grid_done_ns > 0 || self.plant.time_s() > 0.0 {
            return;
        }
        self.plant_ns = now_ns;
        self.last_write_ns = now_ns;
        self.history = [(0, RawReading::default()); HISTORY];
        self.history_next = 0;
    }

    /// Switches the amplifier's own watchdog off: behind a fieldbus output terminal, whose
    /// SyncManager watchdog drops the output when its MainDevice goes quiet, the DAC is
    /// the terminal and is refreshed only when the bus says so.
    pub fn disable_amplifier_watchdog(&mut self) {
        self.watchdog_ns = u64::MAX;
    }

    /// Simulates up to `now_ns` with the DAC value held. The amplifier's watchdog is
    /// hardware: if the DAC went unrefreshed past its timeout inside the interval (rig-sim
    /// stalled with the others), the output fell to 0 V at the timeout, not at `now_ns`.
    /// Real-time: yes.
    pub fn advance_to(&mut self, now_ns: u64) {
        if now_ns <= self.plant_ns {
            return;
        }
        let trip_at = self.last_write_ns.saturating_add(self.watchdog_ns);
        if !self.watchdog_active && trip_at < now_ns {
            if trip_at > self.plant_ns {
                self.plant.advance((trip_at - self.plant_ns) as f64 * 1e-9);
                self.plant_ns = trip_at;
            }
            self.plant.write_dac(self.zero_code);
            self.trips += 1;
            self.watchdog_active = true;
        }
        self.plant.advance((now_ns - self.plant_ns) as f64 * 1e-9);
        self.plant_ns = now_ns;
    }

    /// A latch request for `t_req_ns` handled at `now_ns`: the inputs converted at `t_req_ns`.
    /// An instant not yet simulated, up to `now_ns`, is simulated to and converted; one
    /// already simulated is interpolated between the stored conversions around it (the newest
    /// if none is later; a fresh conversion if none is stored). A request beyond `now_ns` is
    /// not simulated ahead: it gets the newest stored conversion. Real-time: yes.
    pub fn on_latch(&mut self, t_req_ns: u64, now_ns: u64) -> RawReading {
        let raw = if t_req_ns > self.plant_ns && t_req_ns <= now_ns {
            self.advance_to(t_req_ns);
            self.plant.read_sensors()
        } else {
            interpolate(&self.history, t_req_ns).unwrap_or_else(|| self.plant.read_sensors())
        };
        self.torque_fault.apply(raw)
    }

    /// rig-sim's periodic conversion at `now_ns` (or at the plant's instant, if a grid
    /// conversion ran it ahead), stored for later latch requests and returned. Real-time: yes.
    pub fn record_conversion(&mut self, now_ns: u64) -> RawReading {
        self.advance_to(now_ns);
        let raw = self.plant.read_sensors();
        self.store(self.plant_ns, raw);
        self.torque_fault.apply(raw)
    }

    fn store(&mut self, t_ns: u64, raw: RawReading) {
        self.history[self.history_next] = (t_ns, raw);
        self.history_next = (self.history_next + 1) % HISTORY;
    }

    /// The next grid instant to convert at, after the newest converted (the first grid
    /// instant after the plant's, at the start).
    pub fn next_grid_ns(&self) -> u64 {
        let after = if self.grid_done_ns > 0 {
            self.grid_done_ns
        } else {
            self.plant_ns
        };
        (after / self.grid_ns + 1) * self.grid_ns
    }

    /// A hardware-timed conversion, if one is due at `now_ns`: at the next grid instant tₙ
    /// once the write answering sample n − 1 has arrived (`last_write_seq`, the newest DAC
    /// write's tag) — ahead of tₙ, the DAC holding its value until then — or once tₙ is
    /// reached (the newest grid instant then, after a stall). Returns (tₙ, registers).
    /// Real-time: yes.
    pub fn convert_on_grid(
        &mut self,
        now_ns: u64,
        last_write_seq: Option<u64>,
    ) -> Option<(u64, RawReading)> {
        let next = self.next_grid_ns();
        let t_n = if now_ns >= next {
            (now_ns / self.grid_ns) * self.grid_ns
        } else if last_write_seq.is_some_and(|s| s.saturating_add(1) >= next / self.grid_ns) {
            next
        } else {
            return None;
        };
        let raw = if t_n >= self.plant_ns {
            self.advance_to(t_n);
            let raw = self.plant.read_sensors();
            self.store(t_n, raw);
            raw
        } else {
            // Already simulated past it (a DAC write arrived after tₙ and before this
            // call): the conversions around it.
            interpolate(&self.history, t_n).unwrap_or_else(|| self.plant.read_sensors())
        };
        self.grid_done_ns = t_n;
        Some((t_n, self.torque_fault.apply(raw)))
    }

    /// A DAC write arriving at `now_ns`: the plant runs to that instant with the old value,
    /// then follows the new one; the watchdog restarts. Real-time: yes.
    pub fn on_dac_write(&mut self, code: i32, now_ns: u64) {
        self.advance_to(now_ns);
        self.plant.write_dac(code);
        self.writes += 1;
        self.last_write_ns = now_ns.max(self.plant_ns);
        self.watchdog_active = false;
    }

    /// A strike (real-time: yes) or a payload change (not real-time: builds a new plant,
    /// which continues from this one's state). Anything else is refused and changes nothing.
    pub fn on_command(&mut self, c: &SimCommand) -> Result<SimEvent, SimCommandError> {
        use flexdamp_msg::SimCommandKind as K;
        match c.kind() {
            Ok(K::Strike) if c.value.is_finite() => {
                self.plant.strike(c.value, self.cfg.beam.length_m);
                Ok(SimEvent::Struck {
                    impulse_n_s: c.value,
                })
            }
            Ok(K::Strike) => Err(SimCommandError::InvalidValue {
                kind: c.kind,
                value: c.value,
            }),
            Ok(K::AddedMass) => {
                let mut p = TruthPlant::new(&self.cfg, c.value, self.seed)?;
                p.take_state_from(&self.plant);
                self.plant = p;
                self.added_mass_kg = c.value;
                Ok(SimEvent::PayloadChanged {
                    added_mass_kg: c.value,
                })
            }
            Ok(K::TorqueSignFlip) => {
                self.torque_fault.sign_flip = true;
                Ok(SimEvent::TorqueFault(self.torque_fault))
            }
            Ok(K::TorqueStuck) => {
                self.torque_fault.stuck = Some(None);
                Ok(SimEvent::TorqueFault(self.torque_fault))
            }
            Ok(K::TorqueBias) if c.value.is_finite() && c.value.abs() <= self.torque_range_nm() => {
                let per_count = IoScaling::from_config(&self.cfg).nm_per_count;
                self.torque_fault.bias_counts = (c.value / per_count).round() as i32;
                Ok(SimEvent::TorqueFault(self.torque_fault))
            }
            Ok(K::TorqueBias) => Err(SimCommandError::InvalidValue {
                kind: c.kind,
                value: c.value,
            }),
            Ok(K::ClearSensorFaults) => {
                self.torque_fault = TorqueFault::default();
                Ok(SimEvent::TorqueFault(self.torque_fault))
            }
            Ok(_) => Err(SimCommandError::Unknown { kind: c.kind }),
            Err(kind) => Err(SimCommandError::Unknown { kind }),
        }
    }

    /// The torque sensor's range (N·m): a bias beyond it is refused.
    fn torque_range_nm(&self) -> f64 {
        let s = IoScaling::from_config(&self.cfg);
        s.torque_max_counts as f64 * s.nm_per_count
    }

    /// The wrist-torque channel's injected fault.
    pub fn torque_fault(&self) -> TorqueFault {
        self.torque_fault
    }

    /// What the simulation knows and no sensor shows, at `now_ns` (the plant's state is at
    /// [`SimRig::plant_ns`]). Real-time: yes.
    pub fn truth(&self, now_ns: u64) -> SimTruth {
        SimTruth {
            // The plant's own instant: ahead of now after a grid conversion ran it ahead.
            t_ns: now_ns.max(self.plant_ns),
            sim_time_s: self.plant.time_s(),
            angle_rad: self.plant.joint_angle_rad(),
            tip_deflection_m: self.plant.tip_deflection_m(),
            tip_acceleration_m_s2: self.plant.tip_acceleration_m_s2(),
            dac_v: self.plant.dac_voltage_v(),
            dac_writes: self.writes,
            watchdog_trips: self.trips,
            watchdog_active: u32::from(self.watchdog_active),
            _reserved: 0,
        }
    }

    /// The instant the plant's state belongs to (ns).
    pub fn plant_ns(&self) -> u64 {
        self.plant_ns
    }

    /// The truth plant, for evaluation (the tip, the true angle).
    pub fn plant(&self) -> &TruthPlant {
        &self.plant
    }

    /// The added mass at `truth.added_mass_position` (kg).
    pub fn added_mass_kg(&self) -> f64 {
        self.added_mass_kg
    }

    /// DAC writes received so far.
    pub fn dac_writes(&self) -> u64 {
        self.writes
    }

    /// Times the amplifier's watchdog dropped the output to 0 V.
    pub fn watchdog_trips(&self) -> u64 {
        self.trips
    }

    /// Whether the watchdog holds the output at 0 V now.
    pub fn watchdog_active(&self) -> bool {
        self.watchdog_active
    }
}

/// In one process the rig's clock is the loop's: reading at an instant simulates up to it, and
/// a DAC write takes effect at the newest instant simulated — the loop's, with no latency.
impl RigIo for SimRig {
    fn read_at(&mut self, t_convert_ns: u64) -> Reading {
        let now = t_convert_ns.max(self.plant_ns);
        Reading {
            raw: self.on_latch(t_convert_ns, now),
            t_converted_ns: t_convert_ns,
            fresh: true,
        }
    }

    fn write_dac(&mut self, code: i32, _tag: DacTag) {
        self.on_dac_write(code, self.plant_ns);
    }
}

/// The inputs at `t` from the stored conversions that bracket it, linearly interpolated
/// (encoder and torque counts both vary smoothly between two steps of the simulation).
fn interpolate(history: &[(u64, RawReading)], t: u64) -> Option<RawReading> {
    let before = history
        .iter()
        .filter(|(ti, _)| *ti > 0 && *ti <= t)
        .max_by_key(|(ti, _)| *ti)?;
    let after = history
        .iter()
        .filter(|(ti, _)| *ti >= t)
        .min_by_key(|(ti, _)| *ti);
    let Some(after) = after else {
        return Some(before.1);
    };
    if after.0 == before.0 {
        return Some(before.1);
    }
    let w = (t - before.0) as f64 / (after.0 - before.0) as f64;
    let lerp = |a: f64, b: f64| a + w * (b - a);
    Some(RawReading {
        encoder_counts: lerp(
            before.1.encoder_counts as f64,
            after.1.encoder_counts as f64,
        )
        .round() as i64,
        torque_counts: lerp(before.1.torque_counts as f64, after.1.torque_counts as f64).round()
            as i32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restarted_clock_is_a_rig_built_then() {
        let cfg = RigConfig::paper();
        let (t0, t1) = (1_000_000_000, 7_300_000_000);
        let mut early = SimRig::new(&cfg, 0.05, 3, t0).unwrap();
        early.restart_clock(t1);
        let mut fresh = SimRig::new(&cfg, 0.05, 3, t1).unwrap();
        assert_eq!(early.plant_ns(), t1);
        assert_eq!(early.next_grid_ns(), fresh.next_grid_ns());
        for rig in [&mut early, &mut fresh] {
            rig.on_dac_write(300, t1 + 1_000_000);
            rig.advance_to(t1 + 50_000_000);
        }
        assert_eq!(early.truth(t1 + 50_000_000), fresh.truth(t1 + 50_000_000));
        // Once anything ran, the clock stays where the simulation is.
        early.restart_clock(t1 + 900_000_000);
        assert_eq!(early.plant_ns(), t1 + 50_000_000);
    }

    #[test]
    fn without_its_watchdog_the_amplifier_holds_the_last_write() {
        let cfg = RigConfig::paper();
        let mut rig = SimRig::new(&cfg, 0.0, 1, 0).unwrap();
        rig.disable_amplifier_watchdog();
        rig.on_dac_write(300, 1_000);
        rig.advance_to(60_000_000_000);
        assert_eq!(rig.watchdog_trips(), 0);
        assert!(rig.truth(60_000_000_000).dac_v > 0.0);
    }
}
