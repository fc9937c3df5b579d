//! Runtime assurance: the supervisor guards the closed loop, not only the processes. Two
//! monitors judge the live samples while the damping controller is applied, and trip when the
//! loop leaves its safe region; the shell then falls back (to the replaced instance while it
//! is on probation in shadow, else SAFE_HOLD).
//!
//! - **Vibration growth** (model-free): the wrist torque about its own mean, as an RMS over
//!   windows of `window_s`. A damped loop's vibration decays after any excitation; a loop
//!   with a wrong model (or a wrong sign) pumps energy in. It trips when the RMS, above
//!   `floor_nm` (a multiple of the sensor's noise), grows window after window for
//!   `growth_windows` windows by at least `growth_ratio` each and by `growth_total` in all.
//!   A strike is one jump followed by decay; a move runs under PD, which is not judged.
//! - **Persistent vibration**: the same RMS, above `persist_floor_nm` (75× the sensor's
//!   noise, about a 10 mm swing of the paper's tip), not halved over `persist_windows`
//!   windows (2 s). A restarted estimator still converging damps a vibration of 0.12 N·m
//!   slowly (seen in the fault campaign): below the floor, it is not judged. Every preset damps a strike by far more than that (75 % within 0.6 s); a loop
//!   on a wrong model can hold a steady limit cycle (36 mm at 0.7 V, seen live) that neither
//!   grows nor saturates.
//! - **Sustained saturation**: the applied voltage at the limit for more than
//!   `saturation_fraction` of each of `saturation_windows` windows in a row, or of one
//!   window in which the vibration did not decay (to less than `saturated_decay` of the
//!   window before). A good damping
//!   design stays far from it (1.1 V peak after a 0.05 N·s strike on the paper's rig,
//!   against 5.32 V); a diverging or limit-cycling one reaches it every cycle (a design for a
//!   beam 40 % softer than the rig's: a 370 mm limit cycle at the limit 13–19 % of the time).
//!
//! - **Stuck torque sensor**: the wrist torque's counts identical for `stuck_samples`
//!   samples in a row under damping. A live sensor's noise (2 mN·m against a 1.1 mN·m
//!   count) makes two equal readings in a row a 1-in-6 event and 40 in a row impossible
//!   (10⁻³²); a stuck channel repeats exactly. The damping loop then acts on a frozen
//!   measurement: the sensor is suspect, not the design, so the loop falls back to the
//!   encoder-only PD (the Simplex baseline), whichever instance is on probation.
//! - **Torque offset**: the wrist torque's mean, over `offset_windows` windows in a row under
//!   damping, further than `offset_nm` from the tare, on the same side of it. The paper's beam moves in the
//!   horizontal plane, so at rest under damping its root torque is the tare; a vibration's
//!   window mean is a fraction of its amplitude and below its RMS (a window spans more
//!   than a cycle), so only a mean beyond the window's RMS counts. A bias step (a sensor or its amplifier drifting) shifts the mean for good: PD.
//! - **Estimate not finite**: the active instance's heartbeat reports a non-finite innovation
//!   for `nonfinite_beats` beats in a row: its internal state is corrupt (actuator-proc
//!   meanwhile refuses its non-finite commands and holds). The design is not at fault, the
//!   instance is: back to the instance on probation, else the instance is restarted fresh
//!   (SAFE_HOLD until it is ready, then the schedule resumes).
//!
//! - **Innovation** (the estimator's own check): the applied instance's innovation
//!   |y − ŷ| above `innovation_limit` in `innovation_samples` of the last
//!   `innovation_window` samples under damping, after `innovation_grace_s` under the same
//!   instance and mode. A good estimator follows the rig within a few samples even after a
//!   hard strike (h2-tuned after a 0.03 N·s strike: at most 0.3–0.7, above 0.3 in 1–3
//!   samples); one whose model or measurement is wrong cannot (a sign-flipped torque channel:
//!   above 1 in most samples within 0.2 s, where the window monitors need 0.5 s and the tip
//!   has swung 0.35 m). The designs' L are H2 gains as often as Kalman gains, so there is no
//!   innovation covariance to normalize by: the limit is in the innovation's own units
//!   (rad and N·m; the torque dominates), a quarter of the torque sensor's range.
//!
//! Each trip names its [`Reaction`]; [`plan`] turns it into the fallback the shell performs.
//!
//! Pure: fed samples, applied voltages and the mode; returns a [`Trip`]. It is re-armed
//! ([`Assurance::rearm`]) whenever the applied instance or the mode changes, and judges a
//! window only when the whole window ran in DAMPING under the same instance.

use flexdamp_msg::{ControlCommand, ControlLaw, RigMode, SensorSample};

/// Samples without an actuator status after which the loop counts as open: 4 (20 ms at
/// 200 Hz, the actuator's stale-data rule), a hang or a restart of actuator-proc, not a missed
/// period of the sensor's nor a status still in flight behind its command.
const OPEN_LOOP_SAMPLES: u64 = 4;

/// What a trip says about the cause, and so where the loop goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reaction {
    /// The closed loop misbehaves (the design, or a cause unknown): the instance on
    /// probation, else the encoder-only PD.
    Rollback,
    /// The wrist-torque measurement is suspect: every damping design uses it, so the
    /// encoder-only PD.
    Baseline,
    /// The active instance is broken, not its design: the instance on probation, else the
    /// instance restarted fresh.
    Restart,
}

/// The fallback the shell performs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Plan<'a> {
    /// A bumpless swap back to this instance (on probation in shadow) and controller.
    Rollback {
        /// The instance on probation.
        instance: u64,
        /// Its controller.
        controller: &'a str,
    },
    /// The mode becomes PD: the paper's joint PD on the encoder, no damping.
    Baseline,
    /// The active instance is killed; the supervisor holds safe and restarts it.
    Restart,
}

/// Where a trip sends the loop, given the instance on probation (running) if any.
pub fn plan(reaction: Reaction, probation: Option<(u64, &str)>) -> Plan<'_> {
    match (reaction, probation) {
        (Reaction::Baseline, _) => Plan::Baseline,
        (_, Some((instance, controller))) => Plan::Rollback {
            instance,
            controller,
        },
        (Reaction::Rollback, None) => Plan::Baseline,
        (Reaction::Restart, None) => Plan::Restart,
    }
}

/// The monitors' thresholds, as the deployment's `[assurance]` table sets them: levels in
/// multiples of the torque sensor's noise, so one table fits any sensor.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AssuranceConfig {
    /// No monitor judges anything (a rig under manual test).
    pub enabled: bool,
    /// Length of the windows the window monitors judge (s).
    pub window_s: f64,
    /// Issue 13's growth test: RMS below this many noise σ is not judged.
    pub growth_floor_noise: f64,
    /// Issue 13's growth test: the least growth per window that counts (×).
    pub growth_ratio: f64,
    /// Issue 13's growth test: windows in a row that must grow.
    pub growth_windows: u32,
    /// Issue 13's growth test: the growth they must sum to (×); also the decay test's CUSUM
    /// limit.
    pub growth_total: f64,
    /// Persistent vibration: RMS above this many noise σ must halve within `persist_windows`.
    pub persist_floor_noise: f64,
    /// Persistent vibration: the windows the RMS has to halve in.
    pub persist_windows: usize,
    /// Fraction of the voltage limit counted as saturated.
    pub saturation_level: f64,
    /// Share of a window's applied voltages at the saturation level beyond which the window
    /// counts as saturated.
    pub saturation_fraction: f64,
    /// Saturated windows in a row that trip.
    pub saturation_windows: u32,
    /// A saturated window whose RMS did not fall below this fraction of the window before
    /// trips at once.
    pub saturated_decay: f64,
    /// A stuck torque reading trips after this long (s), and never before a run whose
    /// chance under the sensor's noise is below 10⁻¹².
    pub stuck_s: f64,
    /// 0 disables the offset monitor (a rig whose beam moves against gravity).
    pub offset_floor_noise: f64,
    /// Windows in a row with the offset that trip.
    pub offset_windows: u32,
    /// Heartbeats in a row with a non-finite innovation from the active instance that trip.
    pub nonfinite_beats: u32,
    /// Innovation limit as a fraction of the torque sensor's range.
    pub innovation_range_fraction: f64,
    /// Innovations above the limit that trip, among the newest `innovation_window`.
    pub innovation_samples: u32,
    /// The commands the innovation monitor counts over (at most 32).
    pub innovation_window: u32,
    /// Under the same instance and mode, the innovation is not judged for this long (s).
    pub innovation_grace_s: f64,
    /// Which test judges the vibration's growth: the decay test on the envelope
    /// ([`crate::sup::decay`], the default), or issue 13's trend across windows (kept so that
    /// a replay can compare the two; it takes knocks in quick succession for growth).
    pub growth_test: GrowthTest,
    /// The decay test: envelopes (half the swing over a window) below this many noise σ are
    /// not judged.
    pub decay_floor_noise: f64,
    /// The decay test's envelope is updated every block of this long (s).
    pub decay_block_s: f64,
    /// A block whose envelope rose by this factor or more is an excitation (a strike, a
    /// knock): its jump is not counted as growth.
    pub excitation_ratio: f64,
    /// The decay test's CUSUM drift per block (log): a steady vibration drifts down.
    pub growth_drift: f64,
    /// The CUSUM must have summed growth this long before it trips (s).
    pub growth_min_s: f64,
    /// Blocks in a row each rising by the excitation ratio, that trip by themselves when they
    /// grew by `fast_growth_total` in all.
    pub fast_blocks: u32,
    /// The growth the fast blocks must sum to (×) to trip.
    pub fast_growth_total: f64,
    /// After a fallback to PD by a window monitor: re-engage the same instance once, or never.
    pub reengage: crate::sup::reengage::ReengagePolicy,
    /// PD this long, the last window's vibration under the persistent floor and the
    /// voltage off the limit, before damping is re-engaged (s).
    pub reengage_quiet_s: f64,
    /// After a re-engagement, a trip of any monitor within this long is final (s).
    pub reengage_probation_s: f64,
}

/// Which test judges growth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum GrowthTest {
    /// The decay between excitations, on the envelope ([`crate::sup::decay`]).
    Decay = 0,
    /// Issue 13's: window RMS growing window after window.
    WindowTrend = 1,
}

impl Default for AssuranceConfig {
    fn default() -> Self {
        AssuranceConfig {
            enabled: true,
            window_s: 0.5,
            growth_floor_noise: 5.0,
            growth_ratio: 1.05,
            growth_windows: 4,
            growth_total: 1.5,
            persist_floor_noise: 75.0,
            persist_windows: 4,
            saturation_level: 0.98,
            saturation_fraction: 0.1,
            saturation_windows: 2,
            saturated_decay: 0.8,
            stuck_s: 0.2,
            offset_floor_noise: 25.0,
            offset_windows: 4,
            nonfinite_beats: 2,
            innovation_range_fraction: 0.25,
            innovation_samples: 3,
            innovation_window: 10,
            innovation_grace_s: 0.25,
            growth_test: GrowthTest::Decay,
            decay_floor_noise: 10.0,
            decay_block_s: 0.1,
            excitation_ratio: 1.3,
            growth_drift: 0.01,
            growth_min_s: 1.5,
            fast_blocks: 10,
            fast_growth_total: 3.0,
            reengage: crate::sup::reengage::ReengagePolicy::Once,
            reengage_quiet_s: 3.0,
            reengage_probation_s: 10.0,
        }
    }
}

impl AssuranceConfig {
    /// Every key in its range, or the key, its value and the range.
    pub fn validate(&self) -> Result<(), (String, String, String)> {
        let bad = |k: &str, v: String, e: &str| Err((format!("assurance.{k}"), v, e.to_string()));
        for (k, v, lo, hi) in [
            ("window_s", self.window_s, 0.05, 10.0),
            ("growth_floor_noise", self.growth_floor_noise, 0.0, 1e6),
            ("growth_ratio", self.growth_ratio, 1.0, 100.0),
            ("growth_total", self.growth_total, 1.0, 1e6),
            ("persist_floor_noise", self.persist_floor_noise, 0.0, 1e6),
            ("saturation_level", self.saturation_level, 0.5, 1.0),
            ("saturation_fraction", self.saturation_fraction, 0.0, 1.0),
            ("saturated_decay", self.saturated_decay, 0.0, 10.0),
            ("stuck_s", self.stuck_s, 0.0, 60.0),
            ("offset_floor_noise", self.offset_floor_noise, 0.0, 1e6),
            (
                "innovation_range_fraction",
                self.innovation_range_fraction,
                0.0,
                100.0,
            ),
            ("innovation_grace_s", self.innovation_grace_s, 0.0, 60.0),
            ("decay_floor_noise", self.decay_floor_noise, 1.0, 1e6),
            ("decay_block_s", self.decay_block_s, 0.005, 10.0),
            ("excitation_ratio", self.excitation_ratio, 1.01, 100.0),
            ("growth_drift", self.growth_drift, 0.0, 1.0),
            ("growth_min_s", self.growth_min_s, 0.0, 60.0),
            ("fast_growth_total", self.fast_growth_total, 1.0, 1e6),
            ("reengage_quiet_s", self.reengage_quiet_s, 0.0, 3600.0),
            (
                "reengage_probation_s",
                self.reengage_probation_s,
                0.0,
                3600.0,
            ),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return bad(k, format!("{v:?}"), &format!("a number from {lo} to {hi}"));
            }
        }
        for (k, v) in [
            ("growth_windows", self.growth_windows),
            ("saturation_windows", self.saturation_windows),
            ("offset_windows", self.offset_windows),
            ("nonfinite_beats", self.nonfinite_beats),
            ("persist_windows", self.persist_windows as u32),
            ("innovation_samples", self.innovation_samples),
            ("innovation_window", self.innovation_window.min(32)),
            ("fast_blocks", self.fast_blocks),
        ] {
            if !(1..=100).contains(&v) {
                return bad(k, v.to_string(), "a whole number from 1 to 100");
            }
        }
        let blocks = self.window_s / self.decay_block_s;
        if !(1.0..=crate::sup::decay::MAX_BLOCKS as f64).contains(&blocks.round()) {
            return bad(
                "decay_block_s",
                format!("{:?}", self.decay_block_s),
                &format!(
                    "a block that window_s ({}) holds 1 to {} times",
                    self.window_s,
                    crate::sup::decay::MAX_BLOCKS
                ),
            );
        }
        if self.innovation_window > 32 || self.innovation_samples > self.innovation_window {
            return bad(
                "innovation_window",
                self.innovation_window.to_string(),
                "a whole number from innovation_samples to 32",
            );
        }
        Ok(())
    }
}

/// The monitors' thresholds, in the rig's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    /// Whether any monitor judges.
    pub enabled: bool,
    /// Length of a window (s).
    pub window_s: f64,
    /// RMS below this (N·m) is noise: never judged as growth.
    pub floor_nm: f64,
    /// Issue 13's growth test: the least growth per window that counts (×).
    pub growth_ratio: f64,
    /// Issue 13's growth test: windows in a row that must grow.
    pub growth_windows: u32,
    /// Issue 13's growth test: the growth they must sum to (×).
    pub growth_total: f64,
    /// RMS above this (N·m) must halve within `persist_windows` windows.
    pub persist_floor_nm: f64,
    /// The windows the RMS has to halve in.
    pub persist_windows: usize,
    /// |u| at or above this (V) counts as saturated.
    pub saturated_v: f64,
    /// Share of a window's voltages at the limit beyond which it counts as saturated.
    pub saturation_fraction: f64,
    /// Saturated windows in a row that trip.
    pub saturation_windows: u32,
    /// A saturated window whose RMS is at least this fraction of the previous one's trips at
    /// once (the loop is at its limit and not damping).
    pub saturated_decay: f64,
    /// Equal torque counts in a row under damping that trip.
    pub stuck_samples: u32,
    /// |window mean − tare| beyond this (N·m) counts as an offset; ∞ disables.
    pub offset_nm: f64,
    /// Windows in a row with the offset that trip.
    pub offset_windows: u32,
    /// Heartbeats in a row with a non-finite innovation that trip.
    pub nonfinite_beats: u32,
    /// Innovation above this counts; ∞ disables.
    pub innovation_limit: f64,
    /// Innovations above the limit that trip, among the newest `innovation_window`.
    pub innovation_samples: u32,
    /// The commands the innovation monitor counts over.
    pub innovation_window: u32,
    /// Commands under the same instance and mode before the innovation is judged.
    pub innovation_grace_samples: u32,
    /// Which test judges growth.
    pub growth_test: GrowthTest,
    /// The decay test's thresholds, in the rig's units.
    pub decay: crate::sup::decay::DecayThresholds,
}

impl Thresholds {
    /// From the rig and the deployment's table: the growth floor at 5× the torque sensor's
    /// noise (a window's RMS of pure noise is the noise's standard deviation), saturation at
    /// 98 % of the voltage limit, a stuck reading after 0.2 s (and never sooner than a run
    /// of equal readings with a chance below 10⁻¹² under the noise, quantized at
    /// `torque_resolution_nm`), an offset at 25× the noise.
    pub fn for_rig(
        c: &AssuranceConfig,
        torque_noise_std_nm: f64,
        torque_resolution_nm: f64,
        torque_range_nm: f64,
        voltage_limit_v: f64,
        sample_rate_hz: f64,
    ) -> Self {
        // Two readings of Gaussian noise σ quantized at q agree with chance ≈ q / (σ √(4π)).
        let p_same = (torque_resolution_nm
            / (torque_noise_std_nm * (4.0 * std::f64::consts::PI).sqrt()))
        .clamp(1e-6, 0.9);
        let by_chance = (1e-12f64.ln() / p_same.ln()).ceil();
        let stuck_samples = (c.stuck_s * sample_rate_hz).ceil().max(by_chance).max(2.0) as u32;
        Thresholds {
            enabled: c.enabled,
            window_s: c.window_s,
            floor_nm: (c.growth_floor_noise * torque_noise_std_nm).max(1e-4),
            growth_ratio: c.growth_ratio,
            growth_windows: c.growth_windows,
            growth_total: c.growth_total,
            persist_floor_nm: (c.persist_floor_noise * torque_noise_std_nm).max(1e-3),
            persist_windows: c.persist_windows,
            saturated_v: c.saturation_level * voltage_limit_v,
            saturation_fraction: c.saturation_fraction,
            saturation_windows: c.saturation_windows,
            saturated_decay: c.saturated_decay,
            stuck_samples,
            offset_nm: if c.offset_floor_noise > 0.0 {
                (c.offset_floor_noise * torque_noise_std_nm).max(1e-4)
            } else {
                f64::INFINITY
            },
            offset_windows: c.offset_windows,
            nonfinite_beats: c.nonfinite_beats,
            innovation_limit: if c.innovation_range_fraction > 0.0 {
                c.innovation_range_fraction * torque_range_nm
            } else {
                f64::INFINITY
            },
            innovation_samples: c.innovation_samples,
            innovation_window: c.innovation_window,
            innovation_grace_samples: (c.innovation_grace_s * sample_rate_hz).ceil() as u32,
            growth_test: c.growth_test,
            decay: crate::sup::decay::DecayThresholds {
                floor_nm: (c.decay_floor_noise * torque_noise_std_nm).max(1e-4),
                block_ns: (c.decay_block_s * 1e9) as u64,
                window_blocks: ((c.window_s / c.decay_block_s).round() as usize)
                    .clamp(1, crate::sup::decay::MAX_BLOCKS),
                excitation_ratio: c.excitation_ratio,
                drift: c.growth_drift,
                growth_total: c.growth_total,
                growth_min_ns: (c.growth_min_s * 1e9) as u64,
                fast_blocks: c.fast_blocks,
                fast_total: c.fast_growth_total,
            },
        }
    }
}

/// Why the loop is judged unsafe.
#[derive(Debug, Clone, PartialEq)]
pub struct Trip {
    /// The monitor that tripped ("vibration_growth", "sensor_stuck", …).
    pub monitor: &'static str,
    /// What the trip says about the cause, and so where the loop goes.
    pub reaction: Reaction,
    /// The statistic against its threshold, in words.
    pub reason: String,
    /// From the onset the monitor saw (the start of the first bad window) to the trip (ms).
    pub detect_ms: f64,
}

/// One window being summed.
#[derive(Debug, Clone, Copy, Default)]
struct Window {
    t0_ns: u64,
    n: u32,
    sum: f64,
    sum_sq: f64,
    saturated: u32,
    statuses: u32,
}

impl Window {
    fn mean(&self) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        self.sum / f64::from(self.n)
    }

    fn rms(&self) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let n = f64::from(self.n);
        let mean = self.sum / n;
        (self.sum_sq / n - mean * mean).max(0.0).sqrt()
    }
}

/// The runtime monitors of the closed loop: fed the samples, the actuator's statuses, the
/// commands and the estimators' heartbeats, they return a [`Trip`] when the loop leaves its
/// safe region.
#[derive(Debug, Clone)]
pub struct Assurance {
    k: Thresholds,
    window_ns: u64,
    current: Option<Window>,
    /// The previous complete window's RMS.
    last_rms: Option<f64>,
    /// The RMS of the newest windows, oldest first, and when the oldest began.
    history: std::collections::VecDeque<(u64, f64)>,
    streak: u32,
    streak_growth: f64,
    streak_t0_ns: u64,
    saturated_windows: u32,
    saturated_t0_ns: u64,
    /// The instance and mode the current window runs under.
    under: Option<(u64, RigMode)>,
    /// The torque counts of the last usable sample under damping, how many in a row, and
    /// since when.
    stuck: Option<(i32, u32, u64)>,
    /// The tare the current window is judged against.
    tare: Option<f64>,
    offset_streak: u32,
    offset_t0_ns: u64,
    /// The sign of the streak's offsets (a bias has one; a slow hunt of the joint swings the
    /// window means from one side to the other).
    offset_sign: f64,
    /// The newest window's offset from the tare (N·m) and saturated fraction, for the trace.
    last_offset_nm: f64,
    last_saturated_fraction: f64,
    /// Beats in a row with a non-finite innovation from the active instance, and the first's time.
    nonfinite: (u32, u64),
    /// The commands judged: under which instance and mode, how many so far, which of the
    /// newest were above the limit (bit 0 the newest), and their times.
    innov_under: Option<(u64, RigMode)>,
    innov_seen: u32,
    innov_bits: u32,
    innov_times: [u64; 32],
    innov_last: f64,
    /// The newest actuator status's sample, and whether the loop was open there.
    last_status_seq: Option<u64>,
    loop_open: bool,
    /// The decay test (when `growth_test` is `decay`).
    decay: crate::sup::decay::DecayTest,
    /// The decay test's newest excitation that the window monitors have taken into account.
    excitation_seen_ns: Option<u64>,
}

/// Each monitor's statistic now, for a replay's trace (`rig assurance --replay`).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Statistics {
    /// The newest complete window's RMS (N·m).
    pub window_rms_nm: f64,
    /// The newest window's mean minus the tare (N·m).
    pub offset_nm: f64,
    /// The fraction of the newest window's applied voltages at the limit.
    pub saturated_fraction: f64,
    /// The newest window's RMS over the oldest of the persistence span's (1 until full).
    pub persist_ratio: f64,
    /// Issue 13's growth streak: windows in a row that grew.
    pub trend_windows: u32,
    /// Its growth in all (×).
    pub trend_growth: f64,
    /// The decay test's CUSUM as a growth factor (×).
    pub decay_growth: f64,
    /// The decay test's newest envelope: half the torque's swing over a window (N·m).
    pub envelope_nm: f64,
    /// The envelope's log-ratio over the block before.
    pub envelope_log_ratio: f64,
    /// Whether that block was an excitation (a strike, a knock): its rise not counted.
    pub excitation: bool,
    /// Equal torque readings in a row.
    pub stuck_samples: u32,
    /// Innovations above the limit among the newest judged.
    pub innovation_high: u32,
    /// The newest applied command's innovation.
    pub innovation: f64,
    /// The loop was open (the applied instance's command not applied: statuses missing or
    /// the actuator's own action) at the newest status.
    pub loop_open: bool,
}

impl Assurance {
    /// Monitors with thresholds `k`, nothing seen yet.
    pub fn new(k: Thresholds) -> Self {
        Assurance {
            window_ns: (k.window_s * 1e9) as u64,
            k,
            current: None,
            last_rms: None,
            history: std::collections::VecDeque::with_capacity(8),
            streak: 0,
            streak_growth: 1.0,
            streak_t0_ns: 0,
            saturated_windows: 0,
            saturated_t0_ns: 0,
            under: None,
            stuck: None,
            tare: None,
            offset_streak: 0,
            offset_t0_ns: 0,
            offset_sign: 0.0,
            last_offset_nm: 0.0,
            last_saturated_fraction: 0.0,
            nonfinite: (0, 0),
            innov_under: None,
            innov_seen: 0,
            innov_bits: 0,
            innov_times: [0; 32],
            innov_last: 0.0,
            last_status_seq: None,
            loop_open: false,
            decay: crate::sup::decay::DecayTest::new(k.decay),
            excitation_seen_ns: None,
        }
    }

    /// Each monitor's statistic now. Not real-time (a replay's trace).
    pub fn statistics(&self) -> Statistics {
        let newest = self.history.back().map_or(0.0, |h| h.1);
        let env = self.decay.newest();
        Statistics {
            window_rms_nm: newest,
            offset_nm: self.last_offset_nm,
            saturated_fraction: self.last_saturated_fraction,
            persist_ratio: match self.history.front() {
                Some(&(_, old)) if self.history.len() > self.k.persist_windows && old > 0.0 => {
                    newest / old
                }
                _ => 1.0,
            },
            trend_windows: self.streak,
            trend_growth: self.streak_growth,
            decay_growth: self.decay.growth(),
            envelope_nm: env.map_or(0.0, |h| h.amplitude_nm),
            envelope_log_ratio: env.map_or(0.0, |h| h.log_ratio),
            excitation: env.is_some_and(|h| h.excitation),
            stuck_samples: self.stuck.map_or(0, |s| s.1),
            innovation_high: self.innov_bits.count_ones(),
            innovation: self.innov_last,
            loop_open: self.loop_open,
        }
    }

    /// A command of estimator instance `applied`, the one applied for its sample, in `mode`:
    /// its innovation.
    pub fn on_command(&mut self, c: &ControlCommand, mode: RigMode, applied: u64) -> Option<Trip> {
        if !self.k.enabled || c.instance_id != applied {
            return None;
        }
        if self.innov_under != Some((applied, mode)) {
            self.innov_under = Some((applied, mode));
            self.innov_seen = 0;
            self.innov_bits = 0;
        }
        if mode != RigMode::Damping || ControlLaw::from_wire(c.law) != ControlLaw::Damping {
            return None;
        }
        // No status for the last samples while commands still come: actuator-proc hangs or
        // restarts, the DAC is at 0 V and the estimator, predicting with its own commands,
        // drifts from the rig (an innovation of 1.33 after 0.5 s, `rig faults --seed 3` in
        // issue 30's campaign). Its innovation says nothing about its model until the loop
        // is closed again and the grace has passed.
        if self
            .last_status_seq
            .is_some_and(|last| c.seq > last + OPEN_LOOP_SAMPLES)
        {
            self.loop_open = true;
            self.innov_seen = 0;
            self.innov_bits = 0;
            return None;
        }
        self.innov_seen = self.innov_seen.saturating_add(1);
        if self.innov_seen <= self.k.innovation_grace_samples {
            return None;
        }
        let mask = if self.k.innovation_window >= 32 {
            u32::MAX
        } else {
            (1u32 << self.k.innovation_window) - 1
        };
        self.innov_last = c.innovation;
        let high = c.innovation > self.k.innovation_limit;
        self.innov_bits = ((self.innov_bits << 1) | u32::from(high)) & mask;
        self.innov_times.copy_within(0..31, 1);
        self.innov_times[0] = c.t_sample_ns;
        let n = self.innov_bits.count_ones();
        if n < self.k.innovation_samples {
            return None;
        }
        let first = (31 - self.innov_bits.leading_zeros()) as usize;
        let trip = Trip {
            monitor: "innovation",
            reaction: Reaction::Rollback,
            reason: format!(
                "instance {applied}'s innovation exceeded {:.2} in {n} of its last {} samples under damping (now {:.2}): its estimate does not follow the rig",
                self.k.innovation_limit, self.k.innovation_window, c.innovation
            ),
            detect_ms: c.t_sample_ns.saturating_sub(self.innov_times[first]) as f64 / 1e6,
        };
        self.rearm();
        Some(trip)
    }

    /// Forgets everything: a new instance, a new mode, a re-homing move.
    pub fn rearm(&mut self) {
        self.current = None;
        self.last_rms = None;
        self.history.clear();
        self.streak = 0;
        self.streak_growth = 1.0;
        self.saturated_windows = 0;
        self.under = None;
        self.stuck = None;
        self.offset_streak = 0;
        self.nonfinite = (0, 0);
        self.innov_under = None;
        self.innov_seen = 0;
        self.innov_bits = 0;
        self.decay.reset();
        self.excitation_seen_ns = None;
    }

    /// A heartbeat of estimator instance `instance`, active or not, at `t_ns`: its innovation.
    pub fn on_estimator_beat(
        &mut self,
        instance: u64,
        active: bool,
        innovation: f64,
        t_ns: u64,
    ) -> Option<Trip> {
        if !self.k.enabled || !active || innovation.is_finite() {
            if active {
                self.nonfinite = (0, 0);
            }
            return None;
        }
        if self.nonfinite.0 == 0 {
            self.nonfinite.1 = t_ns;
        }
        self.nonfinite.0 += 1;
        if self.nonfinite.0 < self.k.nonfinite_beats {
            return None;
        }
        let trip = Trip {
            monitor: "estimate_not_finite",
            reaction: Reaction::Restart,
            reason: format!(
                "instance {instance} reported a non-finite innovation in {} heartbeats in a row: its estimate is corrupt",
                self.nonfinite.0
            ),
            detect_ms: t_ns.saturating_sub(self.nonfinite.1) as f64 / 1e6,
        };
        self.rearm();
        Some(trip)
    }

    /// actuator-proc's status for sample `seq`: the voltage it applied, and whether that was
    /// the applied instance's command (`commanded`; else its own safe action). Statuses
    /// missing (actuator-proc hung or restarted) or a safe action mean the loop was open:
    /// the estimator predicted with commands the rig never got, so its innovation says
    /// nothing about its model until it has followed the rig again. The innovation monitor
    /// starts its grace over, as after a takeover (a hang of actuator-proc, 0.4 s at 0 V,
    /// left an innovation of 1.85 that a 0.25 s grace from the takeover did not cover: the
    /// false alarm of `rig faults --seed 41`, trial 32, in the issue-30 campaign).
    pub fn on_status(&mut self, seq: u64, applied_v: f64, commanded: bool) {
        self.on_applied(applied_v);
        let gap = self
            .last_status_seq
            .is_some_and(|last| seq > last + OPEN_LOOP_SAMPLES);
        if self.last_status_seq.is_none_or(|last| seq > last) {
            self.last_status_seq = Some(seq);
        }
        self.loop_open = gap || !commanded;
        if self.loop_open {
            self.innov_seen = 0;
            self.innov_bits = 0;
        }
    }

    /// An applied voltage (actuator-proc's status for a sample).
    pub fn on_applied(&mut self, applied_v: f64) {
        if let Some(w) = self.current.as_mut() {
            w.statuses += 1;
            if !applied_v.is_finite() || applied_v.abs() >= self.k.saturated_v {
                w.saturated += 1;
            }
        }
    }

    /// A sample, in the mode and under the instance that answered it. Returns a trip when a
    /// window closes on a verdict.
    /// `tare`: the wrist-torque tare the loop uses, once measured.
    pub fn on_sample(
        &mut self,
        s: &SensorSample,
        mode: RigMode,
        instance: u64,
        tare: Option<f64>,
    ) -> Option<Trip> {
        if self.under != Some((instance, mode)) {
            self.rearm();
            self.under = Some((instance, mode));
        }
        if !self.k.enabled || mode != RigMode::Damping || !flexdamp_control::pipeline::usable(s) {
            return None;
        }
        if self.tare != tare {
            self.offset_streak = 0;
            self.tare = tare;
        }
        let run = match self.stuck {
            Some((c, n, t0)) if c == s.torque_counts => (c, n + 1, t0),
            _ => (s.torque_counts, 1, s.t_sample_ns),
        };
        self.stuck = Some(run);
        if run.1 >= self.k.stuck_samples {
            let trip = Trip {
                monitor: "sensor_stuck",
                reaction: Reaction::Baseline,
                reason: format!(
                    "the wrist torque read {} counts ({:.4} N·m) in {} samples in a row under damping: the sensor is stuck",
                    run.0, s.torque_nm, run.1
                ),
                detect_ms: s.t_sample_ns.saturating_sub(run.2) as f64 / 1e6,
            };
            self.rearm();
            return Some(trip);
        }
        if self.k.growth_test == GrowthTest::Decay {
            {
                if let Some(d) = self.decay.on_sample(s.torque_nm, s.t_sample_ns) {
                    let trip = Trip {
                        monitor: "vibration_growth",
                        reaction: Reaction::Rollback,
                        reason: if d.fast {
                            format!(
                                "the wrist torque's vibration rose in {} blocks of {:.1} s in a row, {:.2}× in all (now {:.4} N·m), faster than any excitation decays",
                                d.blocks, self.k.decay.block_ns as f64 * 1e-9, d.growth, d.amplitude_nm
                            )
                        } else {
                            format!(
                                "the wrist torque's vibration did not decay between excitations: it grew {:.2}× net over {:.1} s ({} excitations left out; now {:.4} N·m) under damping",
                                d.growth, f64::from(d.blocks) * self.k.decay.block_ns as f64 * 1e-9, d.excitations, d.amplitude_nm
                            )
                        },
                        detect_ms: s.t_sample_ns.saturating_sub(d.onset_ns) as f64 / 1e6,
                    };
                    self.rearm();
                    return Some(trip);
                }
            }
        }
        let w = self.current.get_or_insert(Window {
            t0_ns: s.t_sample_ns,
            ..Window::default()
        });
        if s.t_sample_ns.saturating_sub(w.t0_ns) < self.window_ns {
            w.n += 1;
            w.sum += s.torque_nm;
            w.sum_sq += s.torque_nm * s.torque_nm;
            return None;
        }
        let done = *w;
        *w = Window {
            t0_ns: s.t_sample_ns,
            n: 1,
            sum: s.torque_nm,
            sum_sq: s.torque_nm * s.torque_nm,
            ..Window::default()
        };
        self.judge(&done, s.t_sample_ns)
    }

    fn judge(&mut self, w: &Window, now_ns: u64) -> Option<Trip> {
        let since = |t0: u64| now_ns.saturating_sub(t0) as f64 / 1e6;
        let rms = w.rms();
        self.last_offset_nm = self.tare.map_or(0.0, |t| w.mean() - t);
        self.last_saturated_fraction = if w.statuses > 0 {
            f64::from(w.saturated) / f64::from(w.statuses)
        } else {
            0.0
        };
        // An excitation since the last window (the decay test saw the envelope jump): the
        // vibration's persistence is judged from its new level, not across the knock.
        let excited = self.decay.last_excitation_ns() != self.excitation_seen_ns;
        if excited {
            self.excitation_seen_ns = self.decay.last_excitation_ns();
            self.history.clear();
        }
        match self.tare {
            // An offset, not a vibration's window mean (which stays below its RMS).
            Some(tare)
                if (w.mean() - tare).abs() > self.k.offset_nm && (w.mean() - tare).abs() > rms =>
            {
                let sign = (w.mean() - tare).signum();
                // Windows in a row on the same side: lqr-tuned hunting ±5° about its setpoint
                // (a 2.5 s cycle) put four window means beyond the threshold in a row, two
                // on each side, and tripped as a bias (`rig faults --seed 13`, trial 58).
                if self.offset_streak == 0 || sign != self.offset_sign {
                    self.offset_streak = 0;
                    self.offset_t0_ns = w.t0_ns;
                    self.offset_sign = sign;
                }
                self.offset_streak += 1;
                if self.offset_streak >= self.k.offset_windows {
                    let trip = Trip {
                        monitor: "torque_offset",
                        reaction: Reaction::Baseline,
                        reason: format!(
                            "the wrist torque's mean stayed {:+.3} N·m from its tare ({:.3} N·m) over {} windows of {:.1} s under damping, beyond {:.3} N·m: a bias",
                            w.mean() - tare,
                            tare,
                            self.offset_streak,
                            self.k.window_s,
                            self.k.offset_nm
                        ),
                        detect_ms: since(self.offset_t0_ns),
                    };
                    self.rearm();
                    return Some(trip);
                }
            }
            _ => self.offset_streak = 0,
        }
        // Saturated while the vibration does not decay: a damping loop at its limit that
        // is not winning. A good loop saturated by a hard strike decays at once (h2-tuned:
        // to a third within 0.5 s).
        let not_decaying = self
            .last_rms
            .is_some_and(|p| p > self.k.floor_nm && rms >= self.k.saturated_decay * p);
        if w.statuses > 0
            && f64::from(w.saturated) > self.k.saturation_fraction * f64::from(w.statuses)
        {
            if self.saturated_windows == 0 {
                self.saturated_t0_ns = w.t0_ns;
            }
            self.saturated_windows += 1;
            if self.saturated_windows >= self.k.saturation_windows || not_decaying {
                let why = if not_decaying {
                    format!("while the vibration did not decay ({:.4} N·m RMS)", rms)
                } else {
                    format!(
                        "in {} windows of {:.1} s in a row",
                        self.saturated_windows, self.k.window_s
                    )
                };
                let trip = Trip {
                    monitor: "saturation",
                    reaction: Reaction::Rollback,
                    reason: format!(
                        "the applied voltage reached the limit ({:.2} V) in {} of {} samples of damping {why}",
                        self.k.saturated_v, w.saturated, w.statuses
                    ),
                    detect_ms: since(self.saturated_t0_ns),
                };
                self.rearm();
                return Some(trip);
            }
        } else {
            self.saturated_windows = 0;
        }
        let prev = self.last_rms.replace(rms);
        if self.history.len() > self.k.persist_windows {
            self.history.pop_front();
        }
        self.history.push_back((w.t0_ns, rms));
        if self.history.len() > self.k.persist_windows {
            let (t_old, old) = self.history[0];
            if self
                .history
                .iter()
                .all(|&(_, r)| r > self.k.persist_floor_nm)
                && rms > 0.5 * old
            {
                let trip = Trip {
                    monitor: "persistent_vibration",
                    reaction: Reaction::Rollback,
                    reason: format!(
                        "the wrist torque's vibration stayed at {:.3} N·m RMS (from {:.3}) over {} windows of {:.1} s under damping: not damped",
                        rms, old, self.k.persist_windows, self.k.window_s
                    ),
                    detect_ms: since(t_old),
                };
                self.rearm();
                return Some(trip);
            }
        }
        if self.k.growth_test != GrowthTest::WindowTrend {
            return None;
        }
        match prev {
            Some(p) if rms > self.k.floor_nm && p > 0.0 && rms >= self.k.growth_ratio * p => {
                if self.streak == 0 {
                    self.streak_t0_ns = w.t0_ns;
                    self.streak_growth = 1.0;
                }
                self.streak += 1;
                self.streak_growth *= rms / p;
            }
            _ => {
                self.streak = 0;
                self.streak_growth = 1.0;
            }
        }
        if self.streak >= self.k.growth_windows && self.streak_growth >= self.k.growth_total {
            let trip = Trip {
                monitor: "vibration_growth",
                reaction: Reaction::Rollback,
                reason: format!(
                    "the wrist torque's vibration grew {:.2}× over {} windows of {:.1} s (now {:.4} N·m RMS) under damping",
                    self.streak_growth, self.streak, self.k.window_s, rms
                ),
                detect_ms: since(self.streak_t0_ns),
            };
            self.rearm();
            return Some(trip);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 5_000_000;

    fn k() -> Thresholds {
        Thresholds::for_rig(
            &AssuranceConfig::default(),
            0.002,
            1.1e-3,
            4.41,
            5.32,
            200.0,
        )
    }

    fn sample(n: u64, torque: f64) -> SensorSample {
        SensorSample {
            seq: n,
            t_sample_ns: n * P,
            t_woke_ns: n * P,
            torque_nm: torque,
            torque_counts: (torque / 1.1e-3).round() as i32,
            ..SensorSample::default()
        }
    }

    /// A 2.5 Hz vibration of amplitude `a(t)` on a tare, with deterministic noise; `u` applied.
    fn run(a: impl Fn(f64) -> f64, u: impl Fn(f64) -> f64, seconds: f64) -> Option<(Trip, f64)> {
        let mut m = Assurance::new(k());
        let n_max = (seconds * 200.0) as u64;
        for n in 1..=n_max {
            let t = n as f64 * 0.005;
            let noise = 0.002 * ((n * 7919 % 1000) as f64 / 500.0 - 1.0);
            let tq = 0.3 + a(t) * (2.0 * std::f64::consts::PI * 2.5 * t).sin() + noise;
            m.on_applied(u(t));
            if let Some(trip) = m.on_sample(&sample(n, tq), RigMode::Damping, 7, Some(0.3)) {
                return Some((trip, t));
            }
        }
        None
    }

    #[test]
    fn a_decaying_vibration_after_a_strike_never_trips() {
        // Struck at 1 s, decaying at the damped loop's rate; rest before it.
        let a = |t: f64| {
            if t < 1.0 {
                0.0
            } else {
                0.2 * (-(t - 1.0) / 0.4).exp()
            }
        };
        assert_eq!(run(a, |t| 1.0 * (-t).exp(), 10.0), None);
        // Noise alone, and a small steady limit cycle (a good loop's friction), neither.
        assert_eq!(run(|_| 0.0, |_| 0.3, 10.0), None);
        assert_eq!(run(|_| 0.02, |_| 0.3, 20.0), None);
        // The slowest preset's decay (75 % in 0.6 s) after a hard strike: no trip either.
        let slow = |t: f64| {
            if t < 1.0 {
                0.0
            } else {
                2.0 * (-(t - 1.0) / 0.43).exp()
            }
        };
        assert_eq!(run(slow, |_| 1.0, 10.0), None);
    }

    #[test]
    fn a_growing_vibration_trips_within_a_few_windows() {
        // 17 → 105 mm over 5 s, as a wrong-model design did live: ×1.4 per second.
        let (trip, t) = run(|t| 0.01 * 1.4f64.powf(t), |_| 1.0, 10.0).expect("a trip");
        assert_eq!(trip.monitor, "vibration_growth");
        assert!(trip.reason.contains("grew"), "{}", trip.reason);
        assert!(t < 4.0, "tripped at {t} s");
        assert!(
            trip.detect_ms >= 1500.0 && trip.detect_ms < 3000.0,
            "{}",
            trip.detect_ms
        );
    }

    #[test]
    fn a_steady_large_vibration_trips_as_not_damped() {
        // 36 mm at 0.7 V, neither growing nor saturated: what a wrong model held live.
        let (trip, t) = run(|_| 0.7, |_| 0.7, 10.0).expect("a trip");
        assert_eq!(trip.monitor, "persistent_vibration");
        assert!(t <= 2.6, "tripped at {t} s");
        assert!(trip.detect_ms >= 2000.0, "{}", trip.detect_ms);
        // A restarted estimator converging on a 0.12 N·m vibration: under the floor.
        assert_eq!(run(|t| 0.17 * (1.0 - 0.02 * t), |_| 0.7, 10.0), None);
    }

    #[test]
    fn sustained_saturation_trips_a_brief_one_does_not() {
        let (trip, t) = run(|_| 0.2, |_| 5.32, 5.0).expect("a trip");
        assert_eq!(trip.monitor, "saturation");
        assert!(t <= 1.55, "tripped at {t} s");
        // A limit cycle touching the limit 15 % of the time, as a wrong-model design does.
        let cycle = |t: f64| if (t * 2.5).fract() < 0.15 { 5.32 } else { 2.0 };
        let (trip, _) = run(|_| 0.2, cycle, 5.0).expect("a trip");
        assert_eq!(trip.monitor, "saturation");
        // 0.1 s at the limit in every second: never two windows in a row.
        let brief = |t: f64| if t.fract() < 0.1 { 5.32 } else { 0.5 };
        assert_eq!(run(|_| 0.0, brief, 10.0), None);
        // A hard strike on a good loop: at the limit for 0.15 s while the vibration decays.
        let a = |t: f64| {
            if t < 2.0 {
                0.0
            } else {
                2.0 * (-(t - 2.0) / 0.4).exp()
            }
        };
        let u = |t: f64| if (2.0..2.15).contains(&t) { 5.32 } else { 0.5 };
        assert_eq!(run(a, u, 10.0), None);
        // At the limit and not decaying: one window after the first saturated one.
        let (trip, t) = run(|_| 0.3, cycle, 5.0).expect("a trip");
        assert_eq!(trip.monitor, "saturation");
        assert!(t <= 1.05, "tripped at {t} s");
    }

    #[test]
    fn only_damping_under_one_instance_is_judged() {
        let mut m = Assurance::new(k());
        // Saturated under PD (a move): never judged.
        for n in 1..=600 {
            m.on_applied(5.32);
            assert_eq!(m.on_sample(&sample(n, 0.0), RigMode::Pd, 7, None), None);
        }
        // A change of instance every 0.4 s (a takeover) starts the window over each time.
        for n in 601..=1400 {
            m.on_applied(5.32);
            let instance = 7 + (n / 80);
            let noise = 0.002 * ((n * 7919 % 1000) as f64 / 500.0 - 1.0);
            assert_eq!(
                m.on_sample(&sample(n, noise), RigMode::Damping, instance, None),
                None
            );
        }
    }

    /// Feeds `torque(t)` under damping with the tare at 0.3 N·m; the first trip and its time.
    fn run_torque(torque: impl Fn(f64, f64) -> f64, seconds: f64) -> Option<(Trip, f64)> {
        let mut m = Assurance::new(k());
        for n in 1..=(seconds * 200.0) as u64 {
            let t = n as f64 * 0.005;
            let noise = 0.002 * ((n * 7919 % 1000) as f64 / 500.0 - 1.0);
            m.on_applied(0.3);
            if let Some(trip) =
                m.on_sample(&sample(n, torque(t, noise)), RigMode::Damping, 7, Some(0.3))
            {
                return Some((trip, t));
            }
        }
        None
    }

    #[test]
    fn a_stuck_torque_reading_trips_in_a_fifth_of_a_second_a_live_one_never() {
        assert_eq!(k().stuck_samples, 40);
        // Live: noise on the tare, and a slow vibration whose neighbouring samples can agree.
        assert_eq!(run_torque(|_, e| 0.3 + e, 20.0), None);
        let slow = |t: f64, e: f64| 0.3 + 0.05 * (0.2 * t).sin() + e;
        assert_eq!(run_torque(slow, 20.0), None);
        // Stuck at 2 s at whatever it read.
        let stuck = |t: f64, e: f64| if t < 2.0 { 0.3 + e } else { 0.3011 };
        let (trip, t) = run_torque(stuck, 5.0).expect("a trip");
        assert_eq!(
            (trip.monitor, trip.reaction),
            ("sensor_stuck", Reaction::Baseline)
        );
        assert!((2.15..2.3).contains(&t), "tripped at {t} s");
        assert!(trip.detect_ms >= 195.0, "{}", trip.detect_ms);
    }

    #[test]
    fn a_bias_step_trips_as_an_offset_a_strike_does_not() {
        let bias = |t: f64, e: f64| 0.3 + e + if t > 3.0 { 0.2 } else { 0.0 };
        let (trip, t) = run_torque(bias, 10.0).expect("a trip");
        assert_eq!(
            (trip.monitor, trip.reaction),
            ("torque_offset", Reaction::Baseline)
        );
        assert!((4.9..5.6).contains(&t), "tripped at {t} s");
        assert!(trip.reason.contains("+0.200"), "{}", trip.reason);
        // A hard strike on a good loop: 2 N·m decaying in 0.4 s, its windows' means swing.
        let strike = |t: f64, e: f64| {
            let a = if t < 2.0 {
                0.0
            } else {
                2.0 * (-(t - 2.0) / 0.4).exp()
            };
            0.3 + e + a * (2.0 * std::f64::consts::PI * 2.9 * (t - 2.0)).sin()
        };
        assert_eq!(run_torque(strike, 10.0), None);
        // A joint hunting about its setpoint: the rigid-body torque of a 2.5 s cycle, 0.1 N·m,
        // swings the window means beyond the threshold on either side, never four on one.
        let hunt = |t: f64, e: f64| 0.3 + e + 0.1 * (2.0 * std::f64::consts::PI * t / 2.5).sin();
        assert_eq!(run_torque(hunt, 20.0), None);
        // Off when the deployment says so (a rig moving against gravity).
        let c = AssuranceConfig {
            offset_floor_noise: 0.0,
            ..AssuranceConfig::default()
        };
        assert_eq!(
            Thresholds::for_rig(&c, 0.002, 1.1e-3, 4.41, 5.32, 200.0).offset_nm,
            f64::INFINITY
        );
    }

    #[test]
    fn a_non_finite_estimate_of_the_active_instance_trips_a_shadows_does_not() {
        let mut m = Assurance::new(k());
        assert_eq!(m.on_estimator_beat(8, false, f64::NAN, 1), None);
        assert_eq!(m.on_estimator_beat(8, false, f64::NAN, 2), None);
        assert_eq!(m.on_estimator_beat(7, true, 0.01, 3), None);
        assert_eq!(m.on_estimator_beat(7, true, f64::NAN, 100_000_000), None);
        // A finite beat in between starts the count over.
        assert_eq!(m.on_estimator_beat(7, true, 0.02, 200_000_000), None);
        assert_eq!(m.on_estimator_beat(7, true, f64::NAN, 300_000_000), None);
        let trip = m
            .on_estimator_beat(7, true, f64::INFINITY, 400_000_000)
            .expect("a trip");
        assert_eq!(
            (trip.monitor, trip.reaction),
            ("estimate_not_finite", Reaction::Restart)
        );
        assert_eq!(trip.detect_ms, 100.0);
    }

    fn innovations(
        m: &mut Assurance,
        from: u64,
        values: &[f64],
        instance: u64,
    ) -> Option<(Trip, u64)> {
        for (i, &v) in values.iter().enumerate() {
            let n = from + i as u64;
            let c = ControlCommand {
                instance_id: instance,
                seq: n,
                t_sample_ns: n * P,
                innovation: v,
                law: ControlLaw::Damping as u32,
                ..ControlCommand::default()
            };
            if let Some(t) = m.on_command(&c, RigMode::Damping, 7) {
                return Some((t, n));
            }
        }
        None
    }

    #[test]
    fn an_innovation_that_stays_large_trips_a_strikes_burst_does_not() {
        assert!((k().innovation_limit - 1.1025).abs() < 1e-9);
        let mut m = Assurance::new(k());
        // A hard strike on a good estimator, after the grace: a burst that decays.
        let mut strike = vec![0.01; 60];
        strike.extend([1.4, 1.2, 0.9, 0.6, 0.4, 0.2, 0.1, 0.05, 0.02]);
        strike.extend(vec![0.01; 100]);
        assert_eq!(innovations(&mut m, 1, &strike, 7), None);
        // A shadow's innovations, however large, are not the loop's.
        assert_eq!(innovations(&mut m, 200, &[5.0; 40], 8), None);
        // A sign-flipped channel: large in most samples.
        let flip = [0.3, 0.2, 0.8, 1.6, 0.7, 2.5, 0.9, 1.6, 4.6, 1.5, 5.1];
        let (trip, n) = innovations(&mut m, 300, &flip, 7).expect("a trip");
        assert_eq!(
            (trip.monitor, trip.reaction),
            ("innovation", Reaction::Rollback)
        );
        assert_eq!(n, 307);
        assert_eq!(trip.detect_ms, 20.0);
        // Right after a takeover the grace holds: a converging estimator is not judged.
        let mut m = Assurance::new(k());
        assert_eq!(innovations(&mut m, 1, &[3.0; 50], 7), None);
        assert!(innovations(&mut m, 51, &[3.0; 4], 7).is_some());
    }

    #[test]
    fn an_open_loop_is_not_held_against_the_estimator() {
        // actuator-proc answers up to sample 100, then hangs: its statuses stop while the
        // estimator's commands go on, their innovation growing (the DAC is at 0 V).
        let mut m = Assurance::new(k());
        for n in 1..=100 {
            m.on_status(n, 0.3, true);
        }
        assert_eq!(innovations(&mut m, 1, &[0.01; 100], 7), None);
        let drift: Vec<f64> = (0..100).map(|i| 0.02 * f64::from(i)).collect();
        assert_eq!(innovations(&mut m, 101, &drift, 7), None);
        assert!(m.statistics().loop_open);
        // A new actuator-proc answers from sample 201 (a gap in its statuses): the grace
        // starts over, then the innovation is judged again.
        for n in 201..=260 {
            m.on_status(n, 0.3, true);
        }
        assert_eq!(innovations(&mut m, 201, &[3.0; 50], 7), None);
        for n in 261..=300 {
            m.on_status(n, 0.3, true);
        }
        assert!(innovations(&mut m, 251, &[3.0; 4], 7).is_some());
        // The actuator's own action (a safe hold) opens the loop too.
        let mut m = Assurance::new(k());
        for n in 1..=100 {
            m.on_status(n, 0.3, n < 90);
        }
        assert_eq!(innovations(&mut m, 60, &[3.0; 41], 7), None);
    }

    /// The paper's experiment in the offline loop (the plant, the controller and the
    /// actuator code the processes run), its samples and voltages fed to the monitors as the
    /// supervisor would see them; the first trip.
    fn replay(
        design_for: impl Fn(&mut flexdamp_model::config::RigConfig),
        added_g: f64,
    ) -> Option<Trip> {
        let mut cfg = flexdamp_model::config::RigConfig::paper();
        cfg.experiment.duration_s = 10.0;
        let mut model = cfg.clone();
        design_for(&mut model);
        let d = flexdamp_model::presets::preset_design(&model, "h2-tuned").unwrap();
        let r = flexdamp_sim::experiment::run(&cfg, Some(&d), added_g, 3).unwrap();
        let k = Thresholds::for_rig(
            &AssuranceConfig::default(),
            cfg.torque_sensor.noise_std_nm,
            cfg.torque_sensor.resolution_nm,
            cfg.torque_sensor.range_nm,
            cfg.voltage_limit_v(),
            cfg.model.sample_rate_hz,
        );
        let per_count = flexdamp_control::rig_io::IoScaling::from_config(&cfg).nm_per_count;
        let mut m = Assurance::new(k);
        let tr = &r.trace;
        for i in 0..tr.t_s.len() {
            let n = i as u64 + 1;
            m.on_applied(tr.voltage_v[i]);
            let s = SensorSample {
                angle_rad: tr.joint_angle_rad[i],
                torque_counts: (tr.wrist_torque_nm[i] / per_count).round() as i32,
                ..sample(n, tr.wrist_torque_nm[i])
            };
            let mode = if tr.damping[i] {
                RigMode::Damping
            } else {
                RigMode::Pd
            };
            if let Some(t) = m.on_sample(&s, mode, 1, Some(0.0)) {
                return Some(t);
            }
        }
        None
    }

    #[test]
    fn the_paper_experiment_replayed_trips_on_a_wrong_model_never_on_a_good_one() {
        // The rig's own design, with no payload and with the paper's heaviest (300 g).
        assert_eq!(replay(|_| {}, 0.0), None);
        assert_eq!(replay(|_| {}, 300.0), None);
        // A design for a beam whose first mode is 40 % below the rig's.
        let trip = replay(|m| m.beam.first_mode_hz *= 0.6, 0.0).expect("a trip");
        assert_eq!(trip.reaction, Reaction::Rollback, "{trip:?}");
    }

    #[test]
    fn each_reaction_has_its_fallback() {
        let p = Some((4, "h2-tuned"));
        let back = Plan::Rollback {
            instance: 4,
            controller: "h2-tuned",
        };
        assert_eq!(plan(Reaction::Rollback, p), back);
        assert_eq!(plan(Reaction::Restart, p), back);
        // A suspect sensor: no damping design helps, the one on probation neither.
        assert_eq!(plan(Reaction::Baseline, p), Plan::Baseline);
        assert_eq!(plan(Reaction::Baseline, None), Plan::Baseline);
        assert_eq!(plan(Reaction::Rollback, None), Plan::Baseline);
        assert_eq!(plan(Reaction::Restart, None), Plan::Restart);
    }

    #[test]
    fn the_table_is_checked_key_by_key() {
        assert_eq!(AssuranceConfig::default().validate(), Ok(()));
        let bad = AssuranceConfig {
            growth_ratio: 0.5,
            ..AssuranceConfig::default()
        };
        let (key, value, expected) = bad.validate().unwrap_err();
        assert_eq!(
            (key.as_str(), value.as_str()),
            ("assurance.growth_ratio", "0.5")
        );
        assert!(expected.contains("1 to 100"), "{expected}");
        let bad = AssuranceConfig {
            offset_windows: 0,
            ..AssuranceConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "assurance.offset_windows");
    }
}
