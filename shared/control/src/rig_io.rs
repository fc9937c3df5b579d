//! The rig's hardware as the processes see it, and the one place its units become SI.
//!
//! [`RigIo`] is what a DAQ driver implements (encoder card, force/torque receiver, DAC); the
//! simulated rig is one implementation. [`IoScaling`] converts counts to SI and volts to DAC
//! codes, fixed at start-up from the configuration.

use flexdamp_model::config::{RigConfig, RigIoKind};

/// One reading of the rig's sensors, in the hardware's own units.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RawReading {
    /// Joint encoder position (counts, zero at power-up).
    pub encoder_counts: i64,
    /// Wrist torque about the joint axis (sensor counts).
    pub torque_counts: i32,
}

/// What a read returns: the registers and the instant they were converted at.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Reading {
    /// The registers, in the hardware's units.
    pub raw: RawReading,
    /// When the registers were converted (ns, CLOCK_MONOTONIC). The asked instant for a fresh
    /// reading; for a stale one, the older instant the registers really belong to, so the
    /// sample is stamped with the time its values describe.
    pub t_converted_ns: u64,
    /// Whether the registers were converted for this read. A stale reading repeats the
    /// newest registers the hardware had (it did not answer in time).
    pub fresh: bool,
}

/// What a DAC write is recorded with: the sample it answers (0 = none, a keep-alive) and
/// who decided it. Hardware without a record ignores it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DacTag {
    /// The sample the write answers (0: none, a keep-alive write of 0 V).
    pub seq: u64,
    /// Who decided the value: the controller, actuator-proc's safe hold, or 0 V.
    pub source: flexdamp_msg::Source,
}

/// The hardware interface, the whole of what the loop processes ask of the rig: a DAQ driver
/// implements this and nothing else changes.
pub trait RigIo {
    /// Real-time: yes. Convert all sensors at `t_convert_ns` (the loop's deadline: a
    /// hardware-timed DAQ converts at its timer's instant, whatever the process is doing) and
    /// read them. May block as long as a conversion takes, never longer than the hardware's
    /// own timeout; past it, returns the newest registers it has with `fresh = false`.
    fn read_at(&mut self, t_convert_ns: u64) -> Reading;

    /// Real-time: yes. Write the DAC register (signed code); the amplifier follows it until
    /// the next write (or its watchdog drops it to zero).
    fn write_dac(&mut self, code: i32, tag: DacTag);

    /// Real-time: yes. Tell hardware that must be told that registers were written (the
    /// simulated rig's DAC event, which wakes its process); a memory-mapped DAQ needs
    /// nothing. Called once per loop iteration, after the DAC write is timed and reported,
    /// so the wake-up it costs is not on the sample's path.
    fn flush(&mut self) {}

    /// Reads that found no new conversion (`fresh = false`) since start.
    fn stale_reads(&self) -> u64 {
        0
    }

    /// Reads that had to trigger a conversion and wait for it (a DAQ that had not converted
    /// on its own clock by the deadline) since start.
    fn latch_reads(&self) -> u64 {
        0
    }
}

/// Unit conversions of the I/O boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IoScaling {
    /// Joint angle per encoder count (rad), through the gear.
    pub rad_per_count: f64,
    /// Wrist torque per sensor count (N·m).
    pub nm_per_count: f64,
    /// The sensor's full scale in counts: a reading at or beyond it in magnitude is clipped
    /// (saturated).
    pub torque_max_counts: i32,
    /// DAC output voltage per code (V).
    pub volts_per_code: f64,
    /// Highest DAC code.
    pub dac_max_code: i32,
    /// Lowest DAC code.
    pub dac_min_code: i32,
}

impl IoScaling {
    /// The conversions for the registers on `rig/hw/*` of the deployment's I/O
    /// (`deployment.io`): rig-sim's DAQ card (`encoder`, `torque_sensor`, `dac`), or the
    /// EtherCAT segment's terminals as `ethercat-io` publishes them (`[ethercat]`: the
    /// unwrapped encoder counter, the torque input's INT16 code, the amplifier output's INT16
    /// code). Not real-time.
    pub fn from_config(cfg: &RigConfig) -> Self {
        match &cfg.deployment.io {
            RigIoKind::Sim => Self::sim(cfg),
            RigIoKind::Ethercat { .. } => Self::ethercat(cfg),
        }
    }

    /// The simulated DAQ card's conversions, whatever `deployment.io` says: the units of
    /// rig-sim's registers and of its plant (`flexdamp_sim::rig::SimRig`), also when it
    /// stands behind the simulated EtherCAT segment. Not real-time.
    pub fn sim(cfg: &RigConfig) -> Self {
        let half = 1i64 << (cfg.dac.bits - 1);
        IoScaling {
            rad_per_count: 2.0 * std::f64::consts::PI / cfg.encoder.counts_per_rev as f64,
            nm_per_count: cfg.torque_sensor.resolution_nm,
            torque_max_counts: (cfg.torque_sensor.range_nm / cfg.torque_sensor.resolution_nm)
                .floor()
                .min(i32::MAX as f64) as i32,
            volts_per_code: cfg.dac.range_v / half as f64,
            dac_max_code: (half - 1) as i32,
            dac_min_code: (-half) as i32,
        }
    }

    /// The EtherCAT terminals' conversions, whatever `deployment.io` says: INT16 codes
    /// (±0x7FFF full scale, −0x7FFF as the lowest output so the range is symmetric) and the
    /// encoder's counts per joint radian, from `[ethercat]`. Not real-time.
    pub fn ethercat(cfg: &RigConfig) -> Self {
        let e = &cfg.ethercat;
        let nm_per_count = e.torque_nm_per_code();
        let full_scale = i16::MAX as i32;
        IoScaling {
            rad_per_count: 1.0 / e.encoder.counts_per_rad,
            nm_per_count,
            // The sensor's range or the input's full scale, whichever comes first.
            torque_max_counts: ((cfg.torque_sensor.range_nm / nm_per_count).floor() as i64)
                .clamp(1, full_scale as i64) as i32,
            volts_per_code: e.amplifier.volts_per_code,
            dac_max_code: full_scale,
            dac_min_code: -full_scale,
        }
    }

    /// Real-time: yes.
    pub fn joint_angle_rad(&self, counts: i64) -> f64 {
        counts as f64 * self.rad_per_count
    }

    /// Real-time: yes.
    pub fn wrist_torque_nm(&self, counts: i32) -> f64 {
        counts as f64 * self.nm_per_count
    }

    /// Real-time: yes. Whether a torque reading is at the sensor's full scale (saturated).
    pub fn torque_saturated(&self, counts: i32) -> bool {
        counts.unsigned_abs() >= self.torque_max_counts.unsigned_abs()
    }

    /// Real-time: yes. The nearest DAC code to a voltage, clamped to the register; NaN → 0.
    pub fn dac_code(&self, volts: f64) -> i32 {
        if !volts.is_finite() {
            return 0;
        }
        let c = (volts / self.volts_per_code).round();
        c.clamp(self.dac_min_code as f64, self.dac_max_code as f64) as i32
    }

    /// Real-time: yes.
    pub fn dac_volts(&self, code: i32) -> f64 {
        code.clamp(self.dac_min_code, self.dac_max_code) as f64 * self.volts_per_code
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ethercat() -> RigConfig {
        let mut cfg = RigConfig::paper();
        cfg.deployment.io = RigIoKind::parse("ethercat:veth0").unwrap();
        cfg
    }

    #[test]
    fn the_sim_scaling_is_the_daq_cards() {
        let s = IoScaling::from_config(&RigConfig::paper());
        assert_eq!((s.dac_min_code, s.dac_max_code), (-2048, 2047));
        assert!((s.rad_per_count * 440_000.0 - 2.0 * std::f64::consts::PI).abs() < 1e-12);
        assert_eq!(s.nm_per_count, 1.1e-3);
    }

    #[test]
    fn the_ethercat_scaling_follows_the_ethercat_table() {
        let mut cfg = ethercat();
        let s = IoScaling::from_config(&cfg);
        // One joint revolution is still encoder.counts_per_rev counts by default.
        assert!((s.joint_angle_rad(440_000) - 2.0 * std::f64::consts::PI).abs() < 1e-9);
        // ±0x7FFF is ±10 V at the EL4132 and the sensor's full range at the EL3102.
        assert_eq!((s.dac_min_code, s.dac_max_code), (-32767, 32767));
        assert!((s.dac_volts(32767) - 10.0).abs() < 1e-12);
        assert_eq!(s.dac_code(2.5), (2.5 / 10.0 * 32767.0_f64).round() as i32);
        assert!((s.wrist_torque_nm(32767) - cfg.torque_sensor.range_nm).abs() < 1e-9);
        assert!(s.torque_saturated(32767) && !s.torque_saturated(32000));
        // Conversions come from the table: a different gear, amplifier input and torque
        // amplifier change them.
        cfg.ethercat.encoder.counts_per_rad = 1000.0;
        cfg.ethercat.amplifier.volts_per_code = 5.0 / 32767.0;
        cfg.ethercat.torque.nm_per_volt = 0.1;
        let s = IoScaling::from_config(&cfg);
        assert!((s.joint_angle_rad(1000) - 1.0).abs() < 1e-12);
        assert!((s.dac_volts(32767) - 5.0).abs() < 1e-12);
        let nm = 0.1 * 10.0 / 32767.0;
        assert!((s.nm_per_count - nm).abs() < 1e-15);
        // 1 V of torque signal is 0.1 N·m: the sensor's 4.4 N·m would be 44 V, beyond the
        // input's full scale, which is then the saturation.
        assert_eq!(s.torque_max_counts, 32767);
    }
}
