//! The per-sample logic of each loop process, pure and IPC-free, so it is unit-tested and
//! proven allocation-free without processes: [`SensorStage`] (sensor-proc), [`EstimatorStage`]
//! (estimator-proc), [`ActuatorStage`] (actuator-proc). The binaries only move messages.
//! [`Loop`] chains the three in one process, in the order the processes run them: the offline
//! experiment, the bench's baseline and the allocation test all run it.

use crate::rig_io::{DacTag, IoScaling, RawReading, RigIo};
use crate::{
    estimator_input_v, Actuation, ActuatorLaw, ControlLaw, ControlOutput, ControllerError,
    CubicMove, JointController,
};
use flexdamp_model::config::RigConfig;
use flexdamp_model::synthesis::ControllerDesign;
use flexdamp_msg::{
    ActuatorStatus, ControlCommand, RigMode, SampleFlags, SensorSample, Source, SupervisorState,
};

/// Largest joint angle accepted as data (rad): beyond it the encoder reading is garbage.
pub const ANGLE_LIMIT_RAD: f64 = 4.0 * std::f64::consts::PI;
/// A change of the joint angle between two samples beyond this (rad) is not motion but a
/// reset of the rig (40 rad/s at 200 Hz; the wrist's move peaks near 3.5 rad/s).
pub const ANGLE_JUMP_RAD: f64 = 0.2;
/// Identical raw readings in a row after which the DAQ counts as frozen.
pub const FROZEN_AFTER: u32 = 50;

/// sensor-proc's step: counts to SI, validation, flags.
#[derive(Debug, Clone)]
pub struct SensorStage {
    scaling: IoScaling,
    last_raw: Option<RawReading>,
    repeats: u32,
    last_t_ns: u64,
}

impl SensorStage {
    /// The stage for `cfg`'s I/O: its counts-to-SI scaling, no reading yet.
    pub fn new(cfg: &RigConfig) -> Self {
        SensorStage {
            scaling: IoScaling::from_config(cfg),
            last_raw: None,
            repeats: 0,
            last_t_ns: 0,
        }
    }

    /// Converts and validates one reading taken at `t_ns`. Real-time: yes.
    pub fn sample(&mut self, raw: RawReading, t_ns: u64, seq: u64) -> SensorSample {
        let mut f = SampleFlags::NONE;
        let angle = self.scaling.joint_angle_rad(raw.encoder_counts);
        let torque = self.scaling.wrist_torque_nm(raw.torque_counts);
        if !(angle.is_finite() && angle.abs() <= ANGLE_LIMIT_RAD) {
            f |= SampleFlags::ANGLE_INVALID;
        }
        if !torque.is_finite() {
            f |= SampleFlags::TORQUE_INVALID;
        }
        if self.scaling.torque_saturated(raw.torque_counts) {
            f |= SampleFlags::TORQUE_SATURATED | SampleFlags::TORQUE_INVALID;
        }
        if self.last_raw == Some(raw) {
            self.repeats = self.repeats.saturating_add(1);
        } else {
            self.repeats = 0;
        }
        if self.repeats >= FROZEN_AFTER {
            f |= SampleFlags::FROZEN;
        }
        if t_ns <= self.last_t_ns {
            f |= SampleFlags::TIME_INVALID;
        }
        self.last_raw = Some(raw);
        self.last_t_ns = self.last_t_ns.max(t_ns);
        SensorSample {
            seq,
            t_sample_ns: t_ns,
            t_woke_ns: t_ns,
            t_published_ns: t_ns,
            angle_rad: if !f.intersects(SampleFlags::ANGLE_INVALID) {
                angle
            } else {
                0.0
            },
            torque_nm: if !f.intersects(SampleFlags::TORQUE_INVALID) {
                torque
            } else {
                0.0
            },
            encoder_counts: raw.encoder_counts,
            torque_counts: raw.torque_counts,
            flags: f,
        }
    }

    /// sensor-proc's acquisition: the rig converted at the deadline `t_convert_ns`, stamped
    /// with the instant its registers really belong to (an older one if the read was stale,
    /// so that [`SampleFlags::TIME_INVALID`] catches a repeat). Real-time: yes (blocks only as
    /// long as the [`RigIo`] does).
    pub fn acquire<R: RigIo + ?Sized>(
        &mut self,
        io: &mut R,
        t_convert_ns: u64,
        seq: u64,
    ) -> SensorSample {
        let reading = io.read_at(t_convert_ns);
        // 0 is "no time": a rig that never answered still yields a sample, flagged.
        self.sample(reading.raw, reading.t_converted_ns.max(1), seq)
    }
}

/// Largest wrist torque accepted as data (N·m): beyond any reading of this rig's sensor axis.
pub const TORQUE_LIMIT_NM: f64 = 100.0;

/// Whether a sample may be used as data by a controller: not flagged, and — whatever the
/// flags say, since a sample on the bus may be corrupt — finite and in range. Real-time: yes.
pub fn usable(s: &SensorSample) -> bool {
    angle_usable(s)
        && !s.flags.intersects(SampleFlags::TORQUE_INVALID)
        && s.torque_nm.is_finite()
        && s.torque_nm.abs() <= TORQUE_LIMIT_NM
}

/// Whether `s` comes after `newest` (the newest sample a consumer took): a later sequence
/// number, and a later conversion instant unless the sample says its instant is not one
/// ([`SampleFlags::TIME_INVALID`]: sensor-proc's stale read, stamped with the instant its
/// registers belong to, which must still be answered). Anything else on the sensor bus (a
/// repeat, a sample from the past, a rogue publisher's copy with the next number: the
/// campaign's "corrupt sensor data") is no sample for any consumer. Real-time: yes.
pub fn is_newer(s: &SensorSample, newest: Option<(u64, u64)>) -> bool {
    newest.is_none_or(|(seq, t_ns)| {
        s.seq > seq && (s.t_sample_ns > t_ns || s.flags.contains(SampleFlags::TIME_INVALID))
    })
}

/// The flags that make a sample's joint angle unusable, whatever its torque.
const ANGLE_UNUSABLE: SampleFlags = SampleFlags::ANGLE_INVALID
    .union(SampleFlags::FROZEN)
    .union(SampleFlags::TIME_INVALID);

/// Whether a sample's joint angle may be used as data, whatever its torque: the wrist sensor
/// at full scale says nothing about the encoder. Real-time: yes.
pub fn angle_usable(s: &SensorSample) -> bool {
    !s.flags.intersects(ANGLE_UNUSABLE)
        && s.angle_rad.is_finite()
        && s.angle_rad.abs() <= ANGLE_LIMIT_RAD
}

/// estimator-proc's step: tare during the rest, the move, the controller; one command per
/// usable sample.
#[derive(Debug, Clone)]
pub struct EstimatorStage {
    ctl: JointController,
    instance_id: u64,
    tare_sum: f64,
    tare_n: u32,
    /// The voltage actuator-proc reports on the DAC (bumpless transfer starts from it).
    applied_v: f64,
    /// That voltage less its friction compensation: what the estimator is fed.
    input_v: f64,
    setpoint_rad: f64,
    last_angle: f64,
    last_torque: f64,
    law: ActuatorLaw,
    last_seq: Option<u64>,
    last_t_ns: u64,
    /// The estimator input of what actuator-proc will apply for our last command (the same
    /// law), used when its status for that sample has not arrived in time.
    predicted_input_v: f64,
    status_seq: Option<u64>,
    period_ns: u64,
    /// Without a supervisor: the schedule of its own, turned into a [`SupervisorState`] at
    /// the first sample. Either way time is the sample clock, moves and modes come from a
    /// state, and nothing moves before one arrives.
    plan: Option<LocalPlan>,
    state: Option<SupervisorState>,
    move_id: u64,
    /// No more tare samples (the first move began).
    tare_locked: bool,
    mode: RigMode,
    /// Whether our command was the one applied for the previous sample (standalone: always).
    was_applied: bool,
    /// The bumpless transfer's offset (V), fading by `bumpless_decay` per sample.
    bumpless_offset: f64,
    bumpless_decay: f64,
    /// The newest state is older than its `orphan_hold_ns`: no supervisor speaks for the
    /// loop any more, and the stage judges its own damping.
    orphaned: bool,
    /// Consecutive orphaned samples whose innovation was unhealthy.
    unhealthy_run: u32,
    /// An orphaned stage found its damping unhealthy: PD holds the setpoint until a
    /// supervisor speaks again (latched, so that a marginal estimate cannot chatter the law).
    damping_unhealthy: bool,
    /// Whether the newest status for a sample the state gave us says our command was the one
    /// applied (optimistic until a status says otherwise: a planned takeover is trusted).
    status_ours: bool,
    /// Consecutive samples, while the state says our commands drive the DAC, for which
    /// actuator-proc applied something else or reported nothing.
    unfollowed_run: u32,
    /// The state says our commands drive the DAC but actuator-proc has not applied them for
    /// [`ACTUATOR_UNFOLLOWED_SAMPLES`] samples (it hung, died, or holds safe): our command
    /// tracks the voltage on the DAC, and the estimator is fed that voltage, so that the
    /// actuator's return applies no step and finds no wound-up estimate.
    tracking: bool,
    /// An actuator reports to us: under a supervisor always, on a local schedule once a
    /// status came (a stage fed no statuses is an open-loop test, never tracking).
    expects_status: bool,
}

/// Samples (20 ms at 200 Hz, the amplifier's DAC watchdog) without actuator-proc applying
/// the commands the state gives it before the estimator stops believing its commands drive
/// the rig. A missed deadline or two is the actuator's momentary safe action, already fed to
/// the estimator by its status; a run this long is an actuator that hung, died or holds safe.
pub const ACTUATOR_UNFOLLOWED_SAMPLES: u32 = 4;

/// Consecutive unhealthy samples (25 ms at 200 Hz) before an orphaned stage gives up its
/// damping: one wild innovation after a strike is a disturbance, a run of them is a broken
/// estimate.
pub const ORPHAN_UNHEALTHY_SAMPLES: u32 = 5;

impl EstimatorStage {
    /// The stage under a schedule from outside (the supervisor's [`SupervisorState`], see
    /// [`EstimatorStage::on_state`]): OFF until the first state arrives, then its mode, its
    /// moves, its active instance. Not real-time (loads and validates the design).
    pub fn new(
        cfg: &RigConfig,
        design: Option<&ControllerDesign>,
        instance_id: u64,
    ) -> Result<Self, ControllerError> {
        // Nothing planned yet: hold where the joint is found (set at the first sample).
        let motion = CubicMove {
            start_rad: 0.0,
            end_rad: 0.0,
            t0_s: 0.0,
            duration_s: cfg.pd.move_duration_s,
        };
        Ok(EstimatorStage {
            ctl: JointController::new(cfg, design, motion)?,
            instance_id,
            tare_sum: 0.0,
            tare_n: 0,
            applied_v: 0.0,
            input_v: 0.0,
            setpoint_rad: f64::NAN,
            last_angle: 0.0,
            last_torque: 0.0,
            law: ActuatorLaw::new(cfg),
            last_seq: None,
            last_t_ns: 0,
            predicted_input_v: 0.0,
            status_seq: None,
            period_ns: (1e9 / cfg.model.sample_rate_hz) as u64,
            plan: None,
            state: None,
            move_id: 0,
            tare_locked: false,
            mode: RigMode::Off,
            was_applied: false,
            bumpless_offset: 0.0,
            bumpless_decay: (-1.0 / (cfg.model.sample_rate_hz * cfg.damping.bumpless_tau_s)).exp(),
            orphaned: false,
            unhealthy_run: 0,
            damping_unhealthy: false,
            status_ours: true,
            unfollowed_run: 0,
            tracking: false,
            expects_status: true,
        })
    }

    /// The stage on a schedule of its own ([`LocalPlan::experiment`]): the paper's experiment
    /// — rest (tare) for `experiment.hold_before_s` from the first sample, the PD move, the
    /// damping controller from the move's end if there is a design. The same code as under
    /// a supervisor, fed the state a supervisor would publish for that experiment. Not
    /// real-time.
    pub fn standalone(
        cfg: &RigConfig,
        design: Option<&ControllerDesign>,
        instance_id: u64,
    ) -> Result<Self, ControllerError> {
        Self::standalone_with_plan(
            cfg,
            design,
            instance_id,
            LocalPlan::experiment(cfg, design.is_some()),
        )
    }

    /// [`EstimatorStage::standalone`] on a plan of the caller's (a shaped move, say). Not
    /// real-time.
    pub fn standalone_with_plan(
        cfg: &RigConfig,
        design: Option<&ControllerDesign>,
        instance_id: u64,
        plan: LocalPlan,
    ) -> Result<Self, ControllerError> {
        let mut st = EstimatorStage::new(cfg, design, instance_id)?;
        st.plan = Some(plan);
        // It drives the DAC from its first sample: there is no predecessor to take over from.
        st.was_applied = true;
        st.expects_status = false;
        Ok(st)
    }

    /// The supervisor's state: a new move starts when its id changes; the tare it hands on
    /// replaces ours. Real-time: yes.
    pub fn on_state(&mut self, st: &SupervisorState) {
        if st.move_id != self.move_id && st.move_id != 0 {
            self.move_id = st.move_id;
            let motion = CubicMove {
                start_rad: st.move_from_rad,
                end_rad: st.move_to_rad,
                t0_s: st.move_t0_ns as f64 * 1e-9,
                duration_s: st.move_duration_s.max(1e-3),
            };
            if motion.start_rad.is_finite() && motion.end_rad.is_finite() {
                self.ctl
                    .set_shaped_motion(motion, crate::shaping::Shaper::of_state(st));
                self.setpoint_rad = motion.end_rad;
            }
        } else if st.move_id == self.move_id
            && st.move_replan_ns != self.state.map_or(0, |prev| prev.move_replan_ns)
        {
            // The same move, its shaper re-planned for the payload identified during it: the
            // reference goes on continuously ([`crate::shaping::Shaper::replanned`]).
            self.ctl
                .replace_shaper(crate::shaping::Shaper::of_state(st));
        }
        self.ctl.set_hold_law(st.hold());
        if st.tare_valid != 0 && st.torque_tare_nm.is_finite() {
            self.tare_sum = st.torque_tare_nm;
            self.tare_n = 1;
            self.tare_locked = true;
        }
        self.state = Some(*st);
    }

    /// The wrist-torque tare and whether it is final (the rest before the first move is over).
    pub fn tare(&self) -> (f64, bool) {
        let tare = if self.tare_n > 0 {
            self.tare_sum / self.tare_n as f64
        } else {
            0.0
        };
        (tare, self.tare_locked && self.tare_n > 0)
    }

    /// The revision of the newest supervisor state seen (0 = none).
    pub fn state_revision(&self) -> u64 {
        self.state.map_or(0, |s| s.revision)
    }

    /// When the newest supervisor state was published (0 = none).
    pub fn state_published_ns(&self) -> u64 {
        self.state.map_or(0, |s| s.t_published_ns)
    }

    /// Whether the last sample found the loop orphaned (no state within its
    /// `orphan_hold_ns`), and whether the stage then gave up its damping for PD.
    pub fn orphaned(&self) -> (bool, bool) {
        (self.orphaned, self.damping_unhealthy)
    }

    /// The mode the last sample ran in.
    pub fn mode(&self) -> RigMode {
        self.mode
    }

    /// Its instance id: the commands it publishes carry it, and actuator-proc applies only the
    /// active instance's.
    pub fn instance_id(&self) -> u64 {
        self.instance_id
    }

    /// The joint controller (PD, the move, the damping design).
    pub fn controller(&self) -> &JointController {
        &self.ctl
    }

    /// The joint controller, mutable (a test's or the experiment's direct access).
    pub fn controller_mut(&mut self) -> &mut JointController {
        &mut self.ctl
    }

    /// The voltage actuator-proc reports as applied, and the friction compensation inside it
    /// (the estimator is fed the difference). Real-time: yes.
    pub fn on_status(&mut self, st: &ActuatorStatus) {
        // seq 0 are 0 V keep-alives that answer no sample; older statuses are history.
        if st.seq == 0 || self.status_seq.is_some_and(|q| st.seq < q) {
            return;
        }
        if st.applied_v.is_finite() {
            self.applied_v = st.applied_v;
            self.input_v = estimator_input_v(st.applied_v, st.compensation_v);
            self.status_seq = Some(st.seq);
            self.expects_status = true;
            // Only a sample the state gave us tells whether the actuator follows us; before
            // a takeover the statuses are the predecessor's.
            let ours_planned = self.state.is_some_and(|s| {
                s.instance_at(st.seq) == self.instance_id
                    && s.mode_at(st.t_sample_ns).applies_commands()
            });
            if ours_planned {
                self.status_ours =
                    st.source == Source::Controller as u32 && st.instance_id == self.instance_id;
            }
        }
    }

    /// Whether the state gives our commands the DAC but actuator-proc does not apply them
    /// (see [`ACTUATOR_UNFOLLOWED_SAMPLES`]): our command then tracks the DAC's voltage.
    pub fn tracking(&self) -> bool {
        self.tracking
    }

    /// Whether actuator-proc applies our commands, from its statuses: a run of
    /// [`ACTUATOR_UNFOLLOWED_SAMPLES`] samples without (statuses late that long count, so a
    /// silent actuator is one) starts tracking, and so does taking over from a silent
    /// actuator; a status that our command was applied again ends it.
    fn follow_actuator(&mut self, seq: u64, planned_applied: bool) {
        if !self.expects_status || !planned_applied {
            self.tracking = false;
            self.unfollowed_run = 0;
            return;
        }
        let reported = self.last_seq.is_some() && self.status_seq == self.last_seq;
        if self.was_applied || self.tracking {
            self.unfollowed_run = if reported && self.status_ours {
                0
            } else {
                self.unfollowed_run.saturating_add(1)
            };
        } else {
            self.unfollowed_run = 0;
        }
        if self.tracking && reported && self.status_ours {
            // The actuator applied our tracking command: the takeover starts from it.
            self.tracking = false;
        } else if self.unfollowed_run >= ACTUATOR_UNFOLLOWED_SAMPLES || self.actuator_silent(seq) {
            if !self.tracking {
                // Our recent commands are not what the rig got: feed the estimator the DAC.
                self.was_applied = false;
            }
            self.tracking = true;
        }
    }

    /// actuator-proc has reported nothing for longer than the amplifier's watchdog.
    fn actuator_silent(&self, seq: u64) -> bool {
        self.status_seq
            .is_none_or(|q| seq.saturating_sub(q) > u64::from(ACTUATOR_UNFOLLOWED_SAMPLES))
    }

    /// The voltage on the DAC as far as the reports tell: the newest report, or 0 V once
    /// actuator-proc has reported nothing for longer than the amplifier's watchdog.
    fn dac_now(&self, seq: u64) -> (f64, f64) {
        if self.actuator_silent(seq) {
            (0.0, 0.0)
        } else {
            (self.applied_v, self.input_v)
        }
    }

    /// The estimator input since our previous sample (the applied voltage less its friction
    /// compensation): actuator-proc's report for it if it came, else what the actuator law
    /// makes of our own command for it.
    fn input_since_last(&self, seq: u64) -> f64 {
        match (self.last_seq, self.status_seq) {
            (Some(last), Some(st)) if st == last => self.input_v,
            // Our own command drove the DAC: the law's answer to it. Someone else's (a shadow
            // instance, a safe hold): the newest report, or 0 V from a silent actuator.
            (Some(_), _) if self.was_applied => self.predicted_input_v,
            _ => self.dac_now(seq).1,
        }
    }

    /// The bumpless transfer's offset now (V): nonzero only just after this instance's
    /// commands started being applied.
    pub fn bumpless_offset(&self) -> f64 {
        self.bumpless_offset
    }

    /// Whether `s` is newer ([`is_newer`]) than the newest sample this stage ran: stepping
    /// the estimator on a rogue's copies wound it up to ±5 V (issue 30, `rig faults --seed
    /// 12`, trial 19). Real-time: yes.
    pub fn is_new(&self, s: &SensorSample) -> bool {
        is_newer(s, self.last_seq.map(|q| (q, self.last_t_ns)))
    }

    /// One sample → one command. An unusable sample (flagged) is not used as data: the
    /// controller runs on the last good values. The caller runs only new samples
    /// ([`EstimatorStage::is_new`]). Real-time: yes.
    pub fn on_sample(&mut self, s: &SensorSample, t_received_ns: u64) -> ControlCommand {
        if let Some(plan) = self.plan.take() {
            self.on_state(&plan.state(s.t_sample_ns, self.instance_id));
        }
        let t = s.t_sample_ns as f64 * 1e-9;
        if self.setpoint_rad.is_nan() && usable(s) {
            // First sight of the joint, no move yet: hold it there.
            let shaper = *self.ctl.shaper();
            self.ctl.set_shaped_motion(
                CubicMove {
                    start_rad: s.angle_rad,
                    end_rad: s.angle_rad,
                    ..*self.ctl.motion()
                },
                shaper,
            );
            self.setpoint_rad = s.angle_rad;
        }
        let planned = self
            .state
            .map_or(RigMode::Off, |st| st.mode_at(s.t_sample_ns));
        self.orphaned = self.state.is_some_and(|st| st.orphaned_at(s.t_sample_ns));
        if !self.orphaned {
            self.unhealthy_run = 0;
            self.damping_unhealthy = false;
        }
        // Orphaned, the loop goes on with what it was told (a move ends at its target, a
        // planned switch happens at its sample) and holds safe on its own: damping while it
        // stays healthy, PD at the setpoint once it does not.
        self.mode = if self.damping_unhealthy && planned == RigMode::Damping {
            RigMode::Pd
        } else {
            planned
        };
        self.ctl.set_law(if self.mode == RigMode::Damping {
            ControlLaw::Damping
        } else {
            ControlLaw::Pd
        });
        // The rest (tare) lasts until the first move starts.
        let moving = self
            .state
            .is_some_and(|st| st.move_id != 0 && s.t_sample_ns >= st.move_t0_ns);
        if moving && !self.tare_locked {
            self.tare_locked = true;
        }
        let in_rest = !self.tare_locked;
        if usable(s) {
            self.last_angle = s.angle_rad;
            if in_rest {
                self.tare_sum += s.torque_nm;
                self.tare_n += 1;
            }
            let tare = if self.tare_n > 0 {
                self.tare_sum / self.tare_n as f64
            } else {
                0.0
            };
            self.last_torque = s.torque_nm - tare;
        }
        let periods = if self.last_seq.is_some() && s.t_sample_ns > self.last_t_ns {
            (((s.t_sample_ns - self.last_t_ns) as f64 / self.period_ns as f64).round() as u32)
                .max(1)
        } else {
            1
        };
        let planned_applied = self.mode.applies_commands()
            && self
                .state
                .is_some_and(|st| st.instance_at(s.seq) == self.instance_id);
        self.follow_actuator(s.seq, planned_applied);
        let u_prev = self.input_since_last(s.seq);
        let y = usable(s).then_some([self.last_angle, self.last_torque]);
        let angle = angle_usable(s).then_some(s.angle_rad);
        let mut out: ControlOutput = self.ctl.step_measured(t, angle, y, u_prev, periods);
        let applied_now = planned_applied && !self.tracking;
        if self.tracking || (applied_now && !self.was_applied) {
            // Taking over (swap, recovery, end of a hold) starts from the voltage that was
            // applied, not from a jump to our own command; tracking asks for what the DAC
            // outputs now, so that actuator-proc's return steps nothing either.
            let from = if self.tracking {
                self.dac_now(s.seq).0
            } else {
                self.applied_v
            };
            let offset = from - self.law.apply(&out).applied_v;
            self.bumpless_offset = if offset.is_finite() { offset } else { 0.0 };
        } else if applied_now {
            self.bumpless_offset *= self.bumpless_decay;
        } else {
            self.bumpless_offset = 0.0;
        }
        self.was_applied = applied_now;
        out.u_request_v += self.bumpless_offset;
        self.predicted_input_v = self.law.apply(&out).estimator_input_v();
        self.last_seq = Some(s.seq);
        self.last_t_ns = s.t_sample_ns;
        let innovation = self.ctl.damping().map_or(0.0, |d| {
            let i = d.innovation();
            (i[0] * i[0] + i[1] * i[1]).sqrt()
        });
        if self.orphaned && self.ctl.damping().is_some() {
            let limit = self
                .state
                .map_or(f64::INFINITY, |st| st.orphan_innovation_limit);
            let judged = limit.is_finite() && limit > 0.0;
            if !innovation.is_finite() || (judged && innovation > limit) {
                self.unhealthy_run = self.unhealthy_run.saturating_add(1);
            } else {
                self.unhealthy_run = 0;
            }
            if self.unhealthy_run >= ORPHAN_UNHEALTHY_SAMPLES {
                self.damping_unhealthy = true;
            }
        }
        ControlCommand {
            instance_id: self.instance_id,
            seq: s.seq,
            t_sample_ns: s.t_sample_ns,
            t_received_ns,
            t_published_ns: 0,
            u_request_v: out.u_request_v,
            estimated_speed_rad_s: out.estimated_speed_rad_s,
            setpoint_rad: self.setpoint_rad,
            innovation,
            law: out.law as u32,
            _reserved: 0,
        }
    }
}

/// The schedule of a stage that runs without a supervisor: the paper's experiment, as the
/// supervisor's schedule would publish it (a rest, the move, damping from its end). One
/// behaviour for every stage: standalone is a local schedule, not a second code path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalPlan {
    /// The rest before the move (ns).
    pub hold_ns: u64,
    /// The move's start angle (rad).
    pub move_from_rad: f64,
    /// The move's end angle (rad).
    pub move_to_rad: f64,
    /// The move's duration (s), before any shaping adds to it.
    pub move_duration_s: f64,
    /// The move's input shaper and the mode (or band) it is made for.
    pub shaper: crate::shaping::MoveShaper,
    /// PD → DAMPING at the move's end.
    pub damping_after: bool,
    /// DAMPING from the move's start instead, following the move's reference.
    pub damping_during: bool,
    /// How PD holds the move's end.
    pub hold: flexdamp_msg::HoldLaw,
}

impl LocalPlan {
    /// The paper's experiment of the configuration: from the joint's zero, `pd.move_angle_deg`
    /// in `pd.move_duration_s` after `experiment.hold_before_s`. Not real-time.
    pub fn experiment(cfg: &RigConfig, has_design: bool) -> Self {
        LocalPlan {
            hold_ns: (cfg.experiment.hold_before_s * 1e9).round() as u64,
            move_from_rad: 0.0,
            move_to_rad: cfg.pd.move_angle_deg.to_radians(),
            move_duration_s: cfg.pd.move_duration_s,
            shaper: crate::shaping::MoveShaper::NONE,
            damping_after: has_design,
            damping_during: false,
            hold: flexdamp_msg::HoldLaw::Pd,
        }
    }

    /// The state for a loop whose first sample is at `t_first_ns`, instance `instance`
    /// active. Real-time: yes.
    pub fn state(&self, t_first_ns: u64, instance: u64) -> SupervisorState {
        let t0 = t_first_ns + self.hold_ns;
        let mut st = SupervisorState {
            revision: 1,
            mode: RigMode::Pd as u32,
            next_mode: RigMode::Pd as u32,
            active_instance: instance,
            move_id: 1,
            move_from_rad: self.move_from_rad,
            move_to_rad: self.move_to_rad,
            move_t0_ns: t0,
            move_duration_s: self.move_duration_s,
            ..SupervisorState::default()
        };
        st.set_move_shaper(&self.shaper);
        st.move_hold = self.hold as u32;
        if self.damping_during {
            st.next_mode = RigMode::Damping as u32;
            st.mode_switch_ns = t0;
        } else if self.damping_after {
            st.next_mode = RigMode::Damping as u32;
            st.mode_switch_ns = st.move_end_ns();
        }
        st
    }

    /// The state of an actuator without a supervisor: `instance`'s commands applied from the
    /// start. Real-time: yes.
    pub fn actuator_state(instance: u64) -> SupervisorState {
        SupervisorState {
            revision: 1,
            mode: RigMode::Damping as u32,
            next_mode: RigMode::Damping as u32,
            active_instance: instance,
            ..SupervisorState::default()
        }
    }
}

/// What actuator-proc writes for a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// The sample it answers (0: none, a keep-alive write).
    pub seq: u64,
    /// The DAC code written.
    pub dac_code: i32,
    /// The voltage the DAC outputs (V).
    pub applied_v: f64,
    /// The friction compensation inside `applied_v` (V).
    pub compensation_v: f64,
    /// Who decided it: the controller, actuator-proc's safe hold, or 0 V.
    pub source: Source,
    /// Whether the request was clipped at the voltage limit.
    pub saturated: bool,
    /// The instance whose command it applies (0 for actuator-proc's own action).
    pub instance_id: u64,
}

impl Decision {
    /// The actuator law's answer `a`, written for sample `seq` on behalf of `source`.
    /// Real-time: yes.
    pub fn of(seq: u64, a: &Actuation, source: Source, instance_id: u64) -> Self {
        Decision {
            seq,
            dac_code: a.dac_code,
            applied_v: a.applied_v,
            compensation_v: a.compensation_v,
            source,
            saturated: a.saturated,
            instance_id,
        }
    }

    /// What the DAC write is recorded with. Real-time: yes.
    pub fn tag(&self) -> DacTag {
        DacTag {
            seq: self.seq,
            source: self.source,
        }
    }

    /// Writes this decision to the rig's DAC. Real-time: yes.
    pub fn write_to<R: RigIo + ?Sized>(&self, io: &mut R) {
        io.write_dac(self.dac_code, self.tag());
    }

    /// The status actuator-proc publishes for this write (the timestamps are the caller's).
    /// Real-time: yes.
    pub fn status(&self) -> ActuatorStatus {
        ActuatorStatus {
            seq: self.seq,
            instance_id: self.instance_id,
            applied_v: self.applied_v,
            compensation_v: self.compensation_v,
            source: self.source as u32,
            saturated: u32::from(self.saturated),
            ..ActuatorStatus::default()
        }
    }
}

/// actuator-proc's logic: accept the active instance's command for the newest sample only,
/// once; otherwise, at the deadline, the local safe action.
#[derive(Debug, Clone)]
pub struct ActuatorStage {
    law: ActuatorLaw,
    /// The instance whose commands are applied.
    pub active_instance: u64,
    newest: Option<SensorSample>,
    newest_rx_ns: u64,
    written_seq: Option<u64>,
    setpoint_rad: Option<f64>,
    /// Where the safe hold holds the joint: its position when the hold took over.
    hold_target: Option<f64>,
    kp: f64,
    kd: f64,
    last_angle: Option<(f64, u64)>,
    speed: f64,
    deadline_ns: u64,
    stale_ns: u64,
    /// How often 0 V is rewritten while the sensor data are stale: once a period.
    keepalive_ns: u64,
    /// Samples answered by the safe action instead of a command.
    pub safe_actions: u64,
    /// Commands refused (wrong instance, stale sample, or duplicate).
    pub refused: u64,
    /// Mode and active instance, from the supervisor's [`SupervisorState`] (or a local one,
    /// [`ActuatorStage::standalone`]); OFF until a state arrives.
    state: Option<SupervisorState>,
}

impl ActuatorStage {
    /// The stage under a supervisor: OFF until its first state. Not real-time.
    pub fn new(cfg: &RigConfig) -> Self {
        ActuatorStage {
            law: ActuatorLaw::new(cfg),
            active_instance: 0,
            newest: None,
            newest_rx_ns: 0,
            written_seq: None,
            setpoint_rad: None,
            hold_target: None,
            kp: cfg.pd.kp_v_per_rad,
            kd: cfg.pd.kd_v_s_per_rad,
            last_angle: None,
            speed: 0.0,
            deadline_ns: (cfg.deployment.command_deadline_s * 1e9) as u64,
            stale_ns: (cfg.deployment.sensor_stale_s * 1e9) as u64,
            keepalive_ns: (1e9 / cfg.model.sample_rate_hz) as u64,
            safe_actions: 0,
            refused: 0,
            state: None,
        }
    }

    /// The stage without a supervisor: `active_instance`'s commands applied from the start
    /// ([`LocalPlan::actuator_state`]). Not real-time.
    pub fn standalone(cfg: &RigConfig, active_instance: u64) -> Self {
        let mut st = ActuatorStage::new(cfg);
        st.on_state(&LocalPlan::actuator_state(active_instance));
        st.active_instance = active_instance;
        st
    }

    /// The supervisor's state. Real-time: yes.
    pub fn on_state(&mut self, st: &SupervisorState) {
        self.state = Some(*st);
    }

    /// The mode a sample is handled in: the state's, OFF before any. Real-time: yes.
    pub fn mode_for(&self, s: &SensorSample) -> RigMode {
        self.state
            .map_or(RigMode::Off, |st| st.mode_at(s.t_sample_ns))
    }

    fn active_for(&self, seq: u64) -> u64 {
        self.state.map_or(0, |st| st.instance_at(seq))
    }

    /// The newest sample's answer when its mode applies no command (OFF: 0 V; SAFE_HOLD: the
    /// local hold), at once rather than at the deadline. Real-time: yes.
    pub fn immediate(&mut self, now_ns: u64) -> Option<Decision> {
        let s = self.newest?;
        if self.written_seq == Some(s.seq) {
            return None;
        }
        match self.mode_for(&s) {
            RigMode::Off => {
                self.written_seq = Some(s.seq);
                self.hold_target = None;
                Some(Decision {
                    seq: s.seq,
                    ..self.keepalive_zero()
                })
            }
            RigMode::SafeHold => Some(self.safe_action(now_ns)),
            RigMode::Pd | RigMode::Damping => None,
        }
    }

    /// A new sample arrived at `rx_ns`. If the previous sample is still unanswered, it can no
    /// longer be (its command would be stale): it gets the safe action now, returned here.
    /// Real-time: yes.
    pub fn on_sample(&mut self, s: &SensorSample, rx_ns: u64) -> Option<Decision> {
        if !is_newer(s, self.newest.map(|n| (n.seq, n.t_sample_ns))) {
            // Not a new sample (see `EstimatorStage::is_new`): nothing to answer.
            return None;
        }
        let pending = self.pending_decision(rx_ns);
        if usable(s) {
            if let Some((a, t)) = self.last_angle {
                let dt = (s.t_sample_ns.saturating_sub(t)) as f64 * 1e-9;
                if (s.angle_rad - a).abs() > ANGLE_JUMP_RAD {
                    // No joint moves that far in a period: the rig was reset (restarted)
                    // under us. The hold starts over from where the joint is now.
                    self.hold_target = None;
                    self.speed = 0.0;
                } else if dt > 0.0 {
                    self.speed = (s.angle_rad - a) / dt;
                }
            }
            self.last_angle = Some((s.angle_rad, s.t_sample_ns));
        }
        self.newest = Some(*s);
        self.newest_rx_ns = rx_ns;
        pending
    }

    fn pending_decision(&mut self, now_ns: u64) -> Option<Decision> {
        let s = self.newest?;
        if self.written_seq == Some(s.seq) {
            return None;
        }
        Some(self.safe_action(now_ns))
    }

    /// A command arrived. Applied only if it is the active instance's, for the newest sample,
    /// not yet answered. Real-time: yes.
    pub fn on_command(&mut self, c: &ControlCommand) -> Option<Decision> {
        let newest = self.newest?;
        self.active_instance = self.active_for(newest.seq);
        // A non-finite request is no command (a corrupt estimator): refused, so the sample
        // gets the safe hold at its deadline rather than 0 V and a free joint.
        if c.instance_id != self.active_instance
            || !self.mode_for(&newest).applies_commands()
            || c.seq != newest.seq
            || self.written_seq == Some(c.seq)
            || !c.u_request_v.is_finite()
        {
            self.refused += 1;
            return None;
        }
        if c.setpoint_rad.is_finite() {
            self.setpoint_rad = Some(c.setpoint_rad);
        }
        // The controller is back: a later safe hold holds where the joint is then.
        self.hold_target = None;
        let out = ControlOutput {
            u_request_v: c.u_request_v,
            law: ControlLaw::from_wire(c.law),
            estimated_speed_rad_s: if c.estimated_speed_rad_s.is_finite() {
                c.estimated_speed_rad_s
            } else {
                0.0
            },
        };
        let a = self.law.apply(&out);
        self.written_seq = Some(c.seq);
        Some(Decision::of(c.seq, &a, Source::Controller, c.instance_id))
    }

    /// Time until the pending sample's deadline (ns), if one is pending. Real-time: yes.
    pub fn time_to_deadline(&self, now_ns: u64) -> Option<u64> {
        let s = self.newest?;
        if self.written_seq == Some(s.seq) {
            return None;
        }
        Some((self.newest_rx_ns + self.deadline_ns).saturating_sub(now_ns))
    }

    /// The grid instant of the input this stage awaits next, for a spin window
    /// (`flexdamp_runtime::rt::SpinWindow`): the newest sample's while no command of the
    /// active instance has answered it (a shadow instance's command does not count), else
    /// the next sample's when `ahead`, else none. Real-time: yes.
    pub fn awaited_grid_ns(&self, now_ns: u64, period_ns: u64, ahead: bool) -> Option<u64> {
        let s = self.newest?;
        if self.time_to_deadline(now_ns).is_some() {
            Some(s.t_sample_ns)
        } else if ahead {
            Some(s.t_sample_ns.saturating_add(period_ns))
        } else {
            None
        }
    }

    /// Called when time passes without a command: past the deadline, the pending sample gets
    /// the safe action; with no fresh sample at all, 0 V. Real-time: yes.
    pub fn on_timeout(&mut self, now_ns: u64) -> Option<Decision> {
        match self.time_to_deadline(now_ns) {
            Some(0) => self.pending_decision(now_ns),
            _ => None,
        }
    }

    /// Whether the newest sample is too old to act on.
    pub fn sensor_stale(&self, now_ns: u64) -> bool {
        self.newest.is_none() || now_ns.saturating_sub(self.newest_rx_ns) > self.stale_ns
    }

    /// The local safe action for the newest sample: hold the joint by a PD on the newest
    /// encoder sample, at the position it had when the hold took over — not by a jump back to
    /// the last setpoint, which after a damping phase may lie degrees away and would strike the
    /// payload with full voltage; 0 V if the sensor data are stale or unusable.
    /// Real-time: yes.
    pub fn safe_action(&mut self, now_ns: u64) -> Decision {
        let seq = self.newest.map_or(0, |s| s.seq);
        self.written_seq = self.newest.map(|s| s.seq);
        self.safe_actions += 1;
        let usable_now = self.newest.is_some_and(|s| usable(&s));
        if self.sensor_stale(now_ns) || !usable_now {
            // When data come back, the hold holds where the joint is then, not where it was
            // (after a rig restart that may be far away).
            self.hold_target = None;
            return Decision {
                seq,
                ..self.keepalive_zero()
            };
        }
        let angle = self.last_angle.map_or(0.0, |a| a.0);
        let target = *self.hold_target.get_or_insert(angle);
        let out = ControlOutput {
            u_request_v: self.kp * (target - angle) - self.kd * self.speed,
            law: ControlLaw::Pd,
            estimated_speed_rad_s: 0.0,
        };
        let a = self.law.apply(&out);
        Decision::of(seq, &a, Source::SafeHold, 0)
    }

    /// A 0 V write that answers no sample (seq 0): what actuator-proc writes each period while
    /// the sensor data are stale, so the amplifier holds 0 V rather than the last value.
    /// Real-time: yes.
    pub fn keepalive_zero(&self) -> Decision {
        Decision {
            seq: 0,
            dac_code: self.law.scaling.dac_code(0.0),
            applied_v: 0.0,
            compensation_v: 0.0,
            source: Source::Zero,
            saturated: false,
            instance_id: 0,
        }
    }

    /// 0 V, for shutdown. Real-time: yes.
    pub fn zero(&self) -> i32 {
        self.law.scaling.dac_code(0.0)
    }

    /// A sample arrived at `rx_ns`: the previous sample's late safe action if it went
    /// unanswered, then this sample's answer if its mode awaits no command (OFF, SAFE_HOLD),
    /// each written to the rig and then told to `written`. Real-time: yes.
    pub fn sample_arrived<R: RigIo + ?Sized>(
        &mut self,
        io: &mut R,
        s: &SensorSample,
        rx_ns: u64,
        mut written: impl FnMut(&Decision, Answer),
    ) {
        if let Some(d) = self.on_sample(s, rx_ns) {
            d.write_to(io);
            written(&d, Answer::Late);
        }
        if let Some(d) = self.immediate(rx_ns) {
            d.write_to(io);
            written(&d, Answer::Immediate);
        }
    }

    /// A command arrived: written to the rig if [`ActuatorStage::on_command`] accepts it.
    /// Real-time: yes.
    pub fn command_arrived<R: RigIo + ?Sized>(
        &mut self,
        io: &mut R,
        c: &ControlCommand,
        mut written: impl FnMut(&Decision, Answer),
    ) {
        if let Some(d) = self.on_command(c) {
            d.write_to(io);
            written(&d, Answer::Command);
        }
    }

    /// Time passed to `now_ns` with no sample or command: past the pending sample's deadline,
    /// its safe action; with stale sensor data and no write for a period since
    /// `last_write_ns`, 0 V again, so that the amplifier holds 0 V rather than the last value.
    /// Real-time: yes.
    pub fn time_passed<R: RigIo + ?Sized>(
        &mut self,
        io: &mut R,
        now_ns: u64,
        last_write_ns: u64,
        mut written: impl FnMut(&Decision, Answer),
    ) {
        if let Some(d) = self.on_timeout(now_ns) {
            d.write_to(io);
            written(&d, Answer::Deadline);
        } else if self.sensor_stale(now_ns)
            && now_ns.saturating_sub(last_write_ns) >= self.keepalive_ns
        {
            let d = self.keepalive_zero();
            d.write_to(io);
            written(&d, Answer::KeepAlive);
        }
    }
}

/// Which of actuator-proc's writes a [`Decision`] was: each answers a different sample, so
/// its status carries that sample's timestamps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// The previous sample's safe action, written when the next sample arrived unanswered.
    Late,
    /// OFF's 0 V or SAFE_HOLD's local hold, written on the sample's arrival.
    Immediate,
    /// The active controller's command.
    Command,
    /// The safe action at the pending sample's deadline.
    Deadline,
    /// 0 V answering no sample (the sensor data are stale).
    KeepAlive,
}

/// Whether the estimator's command reaches the actuator in [`Loop::run_sample_with`]. A lost
/// one (a controller dead, late, or descheduled) leaves the sample to the actuator's deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandPath {
    /// The command reaches the actuator before the deadline.
    Delivered,
    /// The command never arrives.
    Lost,
}

/// What one sample produced in a [`Loop`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleRecord {
    /// The sample sensor-proc published.
    pub sample: SensorSample,
    /// The command estimator-proc computed for it (published or not).
    pub command: ControlCommand,
    /// The previous sample's safe action, written late when this one arrived.
    pub late: Option<Decision>,
    /// The DAC write that answered this sample: OFF's or SAFE_HOLD's at once, the
    /// controller's, or the deadline's safe action.
    pub answer: Option<Decision>,
}

impl SampleRecord {
    /// DAC writes made for this sample (the late answer included).
    pub fn writes(&self) -> u64 {
        u64::from(self.late.is_some()) + u64::from(self.answer.is_some())
    }
}

/// The three stages chained in one process, in the order the processes run them when every
/// message arrives at once: sensor-proc acquires; actuator-proc gets the sample (a late safe
/// action for the previous one, OFF / SAFE_HOLD answered at once); estimator-proc computes
/// the command; actuator-proc applies it, or at the deadline its safe action; estimator-proc
/// gets the statuses before the next sample. One timestamp per cycle: the conversion
/// instant, which is also when every message is received.
#[derive(Debug, Clone)]
pub struct Loop {
    /// sensor-proc's stage.
    pub sensor: SensorStage,
    /// estimator-proc's stage.
    pub estimator: EstimatorStage,
    /// actuator-proc's stage.
    pub actuator: ActuatorStage,
}

impl Loop {
    /// The loop of the three stages.
    pub fn new(sensor: SensorStage, estimator: EstimatorStage, actuator: ActuatorStage) -> Self {
        Loop {
            sensor,
            estimator,
            actuator,
        }
    }

    /// One sample, number `seq`, converted at `t_ns`; `state` is the supervisor's, if it
    /// published one. Real-time: yes.
    pub fn run_sample<R: RigIo + ?Sized>(
        &mut self,
        io: &mut R,
        seq: u64,
        t_ns: u64,
        state: Option<&SupervisorState>,
    ) -> SampleRecord {
        self.run_sample_with(io, seq, t_ns, state, CommandPath::Delivered)
    }

    /// [`Loop::run_sample`], the command's delivery chosen. Real-time: yes.
    pub fn run_sample_with<R: RigIo + ?Sized>(
        &mut self,
        io: &mut R,
        seq: u64,
        t_ns: u64,
        state: Option<&SupervisorState>,
        path: CommandPath,
    ) -> SampleRecord {
        if let Some(st) = state {
            self.estimator.on_state(st);
            self.actuator.on_state(st);
        }
        let sample = self.sensor.acquire(io, t_ns, seq);
        let (mut late, mut answer) = (None, None);
        let mut keep = |d: &Decision, a: Answer| match a {
            Answer::Late => late = Some(*d),
            Answer::Immediate | Answer::Command | Answer::Deadline => answer = Some(*d),
            // Not with a sample just received: its data are fresh.
            Answer::KeepAlive => {}
        };
        self.actuator.sample_arrived(io, &sample, t_ns, &mut keep);
        let command = self.estimator.on_sample(&sample, t_ns);
        if path == CommandPath::Delivered {
            self.actuator.command_arrived(io, &command, &mut keep);
        }
        // No write yet (lost, refused): the deadline passes.
        let deadline = t_ns + self.actuator.deadline_ns;
        self.actuator.time_passed(io, deadline, t_ns, &mut keep);
        for d in [late, answer].into_iter().flatten() {
            self.estimator.on_status(&d.status());
        }
        SampleRecord {
            sample,
            command,
            late,
            answer,
        }
    }
}
