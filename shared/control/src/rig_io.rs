//! The rig's hardware as the processes see it, and the one place its units become SI.
//!
//! [`RigIo`] is what a DAQ driver implements (encoder card, force/torque receiver, DAC); the
//! simulated rig is one implementation. [`IoScaling`] converts counts to SI and volts to DAC
//! codes, fixed at start-up from the configuration.

use flexdamp_model::config::RigConfig;

/// One reading of the rig's sensors, in the hardware's own units.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RawReading {
    /// Joint encoder position (counts, zero at power-up).
    pub encoder_counts: i64,
    /// Wrist torque about the joint axis (sensor counts).
    pub torque_counts: i32,
}

/// The hardware interface: read the sensors, write the DAC register.
pub trait RigIo {
    /// Real-time: yes. Latch and read all sensors at once.
    fn read(&mut self) -> RawReading;
    /// Real-time: yes. Write the DAC register (signed code); the amplifier follows it until
    /// the next write (or its watchdog drops it to zero).
    fn write_dac(&mut self, code: i32);
}

/// Unit conversions of the I/O boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IoScaling {
    pub rad_per_count: f64,
    pub nm_per_count: f64,
    pub torque_max_counts: i32,
    pub volts_per_code: f64,
    pub dac_max_code: i32,
    pub dac_min_code: i32,
}

impl IoScaling {
    pub fn from_config(cfg: &RigConfig) -> Self {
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
