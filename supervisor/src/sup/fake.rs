//! An in-memory [`Host`] for the shell's tests: a clock the test advances, processes that
//! exist only as rows (they beat, publish samples and commands, exit, hang when told), and
//! ports that are vectors. The processes behave as the real ones do towards the supervisor,
//! and no more: the joint follows the published move's reference exactly, the wrist torque
//! is the sensor's noise plus, where the test asks, the ringing of a payload's first mode
//! after each move.

use crate::sup::host::{Host, Incoming, SendError, Signal};
use flexdamp_msg::operator::{Reply, Request};
use flexdamp_msg::{
    ActuatorStatus, BusStatus, ControlCommand, Heartbeat, PayloadEstimate, ProcessKind,
    SensorSample, SimCommand, SupervisorEvent, SupervisorState,
};
use flexdamp_runtime::launch::Launch;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;
use std::time::Duration;

/// One process of the fake world.
#[derive(Debug, Clone)]
pub struct FakeProc {
    /// Its role.
    pub kind: ProcessKind,
    /// The arguments it was launched with.
    pub args: Vec<String>,
    /// estimator-proc's instance id, from its `--instance` argument (others: 0).
    pub instance: u64,
    /// Running (not yet reaped by the supervisor, if it exited).
    pub alive: bool,
    /// It exited: how (reported once to `try_wait`).
    pub exited: Option<String>,
    /// SIGSTOPped: no heartbeats, no output.
    pub hung: bool,
    /// The signals the supervisor sent it, in order.
    pub signals: Vec<Signal>,
    /// The estimator's innovation norm, in its heartbeats and commands.
    pub innovation: f64,
    last_beat_ns: u64,
    beats: u64,
    loops: u64,
}

/// The world a [`FakeHost`] shows; the test keeps a handle to it.
#[derive(Debug, Default)]
pub struct World {
    /// The fake clock (ns); the test advances it.
    pub now_ns: u64,
    /// The loop's period (ns).
    pub period_ns: u64,
    /// The simulated torque sensor's noise (N·m, one σ).
    pub noise_std_nm: f64,
    /// The processes, by pid.
    pub procs: BTreeMap<u32, FakeProc>,
    next_pid: u32,
    /// Every supervisor state the shell published.
    pub states: Vec<SupervisorState>,
    /// Every event it published.
    pub events: Vec<SupervisorEvent>,
    /// Every payload estimate it published.
    pub payloads: Vec<PayloadEstimate>,
    /// Every command it sent the simulated rig.
    pub sims: Vec<SimCommand>,
    /// Every operator reply, by request token.
    pub replies: Vec<(u64, Reply)>,
    requests: Vec<Incoming>,
    next_token: u64,
    /// Foreign nodes the deployment lists.
    pub foreign: Vec<(String, u32)>,
    /// The supervisor's record for a successor, as written (JSON).
    pub record: Option<String>,
    /// Whether the shell closed its ports (the shutdown's end).
    pub closed: bool,
    /// The bridge's statuses the test sends.
    pub bus: Vec<BusStatus>,
    /// The recorder's live-view statuses for the next drain.
    pub live_view: Vec<flexdamp_msg::LiveViewStatus>,
    /// No process ever beats or samples (a deployment that cannot come up).
    pub mute: bool,
    /// The first mode (Hz) and damping ratio the torque rings with after a move, if any.
    pub ringing: Option<(f64, f64)>,
    /// Its amplitude (N·m).
    pub ringing_nm: f64,
    /// The supervisor is descheduled this long (ns) at its next read of the samples, within
    /// a tick, after its heartbeats were read (a SIGSTOP landing mid-tick).
    pub stall_in_samples_ns: u64,
    /// Samples made so far (the next seq is this + 1).
    next_sample_ns: u64,
    pending_heartbeats: Vec<Heartbeat>,
    pending_samples: Vec<SensorSample>,
    pending_statuses: Vec<ActuatorStatus>,
    pending_commands: Vec<ControlCommand>,
    noise: u64,
}

impl World {
    /// The newest published state.
    pub fn state(&self) -> SupervisorState {
        self.states.last().copied().unwrap_or_default()
    }

    /// The first pid of a process of `kind` that is alive.
    pub fn pid_of(&self, kind: ProcessKind) -> Option<u32> {
        self.procs
            .iter()
            .find(|(_, p)| p.kind == kind && p.alive && p.exited.is_none())
            .map(|(pid, _)| *pid)
    }

    /// The live estimator instances.
    pub fn estimators(&self) -> Vec<(u32, u64)> {
        self.procs
            .iter()
            .filter(|(_, p)| p.kind == ProcessKind::Estimator && p.alive && p.exited.is_none())
            .map(|(pid, p)| (*pid, p.instance))
            .collect()
    }

    /// The process exits now (as a crash does).
    pub fn crash(&mut self, pid: u32) {
        if let Some(p) = self.procs.get_mut(&pid) {
            p.exited = Some("exited: signal: 9 (SIGKILL)".into());
        }
    }

    /// An operator request, answered at the supervisor's next tick; returns its token.
    pub fn request(&mut self, r: Request) -> u64 {
        self.next_token += 1;
        self.requests.push(Incoming {
            token: self.next_token,
            request: Ok(r),
        });
        self.next_token
    }

    /// The reply to `token`, once given.
    pub fn reply(&self, token: u64) -> Option<&Reply> {
        self.replies
            .iter()
            .find(|(t, _)| *t == token)
            .map(|(_, r)| r)
    }

    /// Whether an event's text contains `what`.
    pub fn said(&self, what: &str) -> bool {
        self.events.iter().any(|e| e.text().contains(what))
    }

    fn gauss(&mut self) -> f64 {
        // Twelve uniforms: a normal deviate close enough for a monitor's statistics.
        let mut s = 0.0;
        for _ in 0..12 {
            self.noise = self
                .noise
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            s += (self.noise >> 11) as f64 / (1u64 << 53) as f64;
        }
        s - 6.0
    }

    /// The joint angle and the wrist torque at `t_ns`, under the newest state.
    fn plant(&mut self, t_ns: u64) -> (f64, f64) {
        let st = self.state();
        let reference = if st.move_id == 0 {
            (0.0, 0.0)
        } else {
            let t = t_ns as f64 * 1e-9;
            let t0 = st.move_t0_ns as f64 * 1e-9;
            let end = st.move_end_ns() as f64 * 1e-9;
            let x = ((t - t0) / (end - t0).max(1e-3)).clamp(0.0, 1.0);
            let s = x * x * (3.0 - 2.0 * x);
            let angle = st.move_from_rad + (st.move_to_rad - st.move_from_rad) * s;
            let ring = match self.ringing {
                Some((hz, zeta)) if t > end && st.move_id > 0 => {
                    let w = 2.0 * std::f64::consts::PI * hz;
                    let tau = t - end;
                    self.ringing_nm * (-zeta * w * tau).exp() * (w * tau).sin()
                }
                _ => 0.0,
            };
            (angle, ring)
        };
        let noise = self.noise_std_nm * self.gauss();
        (reference.0, reference.1 + noise)
    }

    /// Makes what the processes publish up to now.
    fn advance(&mut self) {
        if self.mute {
            return;
        }
        let now = self.now_ns;
        let pids: Vec<u32> = self.procs.keys().copied().collect();
        let revision = self.state().revision;
        let state_t_ns = self.state().t_published_ns;
        for pid in &pids {
            let p = self.procs.get_mut(pid).expect("listed");
            if !p.alive || p.exited.is_some() || p.hung {
                continue;
            }
            if p.last_beat_ns == 0 || now >= p.last_beat_ns + 100_000_000 {
                p.last_beat_ns = now;
                p.beats += 1;
                self.pending_heartbeats.push(Heartbeat {
                    process: p.kind as u32,
                    pid: u64::from(*pid),
                    instance_id: p.instance,
                    beat: p.beats,
                    t_ns: now,
                    loops: p.loops,
                    state_revision: revision,
                    state_t_ns,
                    innovation: p.innovation,
                    tare_valid: 1,
                    ..Heartbeat::default()
                });
            }
        }
        let sensor = self
            .pid_of(ProcessKind::Sensor)
            .filter(|pid| !self.procs[pid].hung);
        let Some(sensor) = sensor else {
            self.next_sample_ns = 0;
            return;
        };
        let period = self.period_ns.max(1);
        if self.next_sample_ns == 0 {
            self.next_sample_ns = (now / period + 1) * period;
        }
        while self.next_sample_ns <= now {
            let t = self.next_sample_ns;
            self.next_sample_ns += period;
            let seq = t / period;
            let (angle, torque) = self.plant(t);
            self.pending_samples.push(SensorSample {
                seq,
                t_sample_ns: t,
                angle_rad: angle,
                torque_nm: torque,
                // The raw reading, quantized finer than the noise, as a real channel's is.
                torque_counts: (torque / (self.noise_std_nm / 4.0).max(1e-9)).round() as i32,
                ..SensorSample::default()
            });
            if let Some(p) = self.procs.get_mut(&sensor) {
                p.loops += 1;
            }
            let st = self.state();
            let active = st.instance_at(seq);
            for (pid, instance) in self.estimators() {
                let Some(p) = self.procs.get_mut(&pid).filter(|p| !p.hung) else {
                    continue;
                };
                p.loops += 1;
                let innovation = p.innovation;
                self.pending_commands.push(ControlCommand {
                    instance_id: instance,
                    seq,
                    t_sample_ns: t,
                    u_request_v: 0.05,
                    innovation,
                    ..ControlCommand::default()
                });
            }
            if self.pid_of(ProcessKind::Actuator).is_some() {
                self.pending_statuses.push(ActuatorStatus {
                    seq,
                    instance_id: active,
                    t_sample_ns: t,
                    applied_v: 0.05,
                    ..ActuatorStatus::default()
                });
            }
        }
    }
}

/// The shell's host in the tests.
pub struct FakeHost {
    /// The world this host shows; the test holds the same handle.
    pub world: Rc<RefCell<World>>,
    pid: u32,
}

impl FakeHost {
    /// A second host on the same world: a successor supervisor (pid `pid`) after the first
    /// one died.
    pub fn successor(world: Rc<RefCell<World>>, pid: u32) -> Self {
        FakeHost { world, pid }
    }

    /// A fresh world at t = 1 s, sampled every `period_ns`, with the torque sensor's noise.
    pub fn new(period_ns: u64, noise_std_nm: f64) -> (Self, Rc<RefCell<World>>) {
        let world = Rc::new(RefCell::new(World {
            now_ns: 1_000_000_000,
            period_ns,
            noise_std_nm,
            next_pid: 1000,
            noise: 0x2545F4914F6CDD1D,
            ..World::default()
        }));
        (
            FakeHost {
                world: world.clone(),
                pid: 4242,
            },
            world,
        )
    }
}

fn kind_of(binary: &std::path::Path) -> ProcessKind {
    let name = binary
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    ProcessKind::LAUNCH_ORDER
        .into_iter()
        .find(|k| k.name() == name)
        .unwrap_or(ProcessKind::Recorder)
}

impl Host for FakeHost {
    fn now_ns(&self) -> u64 {
        self.world.borrow().now_ns
    }

    fn sleep(&mut self, d: Duration) {
        let mut w = self.world.borrow_mut();
        w.now_ns += d.as_nanos() as u64;
    }

    fn own_pid(&self) -> u32 {
        self.pid
    }

    fn spawn(&mut self, launch: &Launch) -> std::io::Result<u32> {
        let mut w = self.world.borrow_mut();
        w.next_pid += 1;
        let pid = w.next_pid;
        let instance = launch
            .args
            .iter()
            .position(|a| a == "--instance")
            .and_then(|i| launch.args.get(i + 1))
            .and_then(|s| s.parse().ok())
            .unwrap_or(0);
        w.procs.insert(
            pid,
            FakeProc {
                kind: kind_of(&launch.binary),
                args: launch.args.clone(),
                instance,
                alive: true,
                exited: None,
                hung: false,
                signals: Vec::new(),
                innovation: 0.1,
                last_beat_ns: 0,
                beats: 0,
                loops: 0,
            },
        );
        Ok(pid)
    }

    fn try_wait(&mut self, pid: u32) -> Option<String> {
        let mut w = self.world.borrow_mut();
        let p = w.procs.get_mut(&pid)?;
        if !p.alive {
            return None;
        }
        let e = p.exited.clone()?;
        p.alive = false;
        Some(e)
    }

    fn signal(&mut self, pid: u32, sig: Signal) -> Result<(), SendError> {
        let mut w = self.world.borrow_mut();
        let p = w
            .procs
            .get_mut(&pid)
            .ok_or_else(|| SendError(format!("no such pid {pid}")))?;
        p.signals.push(sig);
        match sig {
            Signal::Kill => p.exited = Some("exited: signal: 9 (SIGKILL)".into()),
            Signal::Term => p.exited = Some("exited: exit status: 0".into()),
            Signal::Usr1 => {}
        }
        Ok(())
    }

    fn kill(&mut self, pid: u32) {
        let mut w = self.world.borrow_mut();
        if let Some(p) = w.procs.get_mut(&pid) {
            p.signals.push(Signal::Kill);
            p.exited = Some("exited: signal: 9 (SIGKILL)".into());
            p.alive = false;
        }
    }

    fn terminate(&mut self, pid: u32, _grace_ms: u64) {
        let mut w = self.world.borrow_mut();
        if let Some(p) = w.procs.get_mut(&pid) {
            p.signals.push(Signal::Term);
            p.exited = Some("exited: exit status: 0".into());
            p.alive = false;
        }
    }

    fn demote(&mut self, _pid: u32) {}

    fn publish_state(&mut self, st: &SupervisorState) {
        self.world.borrow_mut().states.push(*st);
    }

    fn publish_event(&mut self, ev: &SupervisorEvent) {
        self.world.borrow_mut().events.push(*ev);
    }

    fn publish_payload(&mut self, e: &PayloadEstimate) {
        self.world.borrow_mut().payloads.push(*e);
    }

    fn send_sim(&mut self, c: &SimCommand) -> Result<(), SendError> {
        self.world.borrow_mut().sims.push(*c);
        Ok(())
    }

    fn heartbeats(&mut self, out: &mut Vec<Heartbeat>) {
        let mut w = self.world.borrow_mut();
        w.advance();
        out.append(&mut w.pending_heartbeats);
    }

    fn samples(&mut self, out: &mut Vec<SensorSample>) {
        let mut w = self.world.borrow_mut();
        let stall = std::mem::take(&mut w.stall_in_samples_ns);
        w.now_ns += stall;
        w.advance();
        out.append(&mut w.pending_samples);
    }

    fn statuses(&mut self, out: &mut Vec<ActuatorStatus>) {
        out.append(&mut self.world.borrow_mut().pending_statuses);
    }

    fn commands(&mut self, out: &mut Vec<ControlCommand>) {
        out.append(&mut self.world.borrow_mut().pending_commands);
    }

    fn bus(&mut self, out: &mut Vec<BusStatus>) {
        out.append(&mut self.world.borrow_mut().bus);
    }

    fn live_view(&mut self, out: &mut Vec<flexdamp_msg::LiveViewStatus>) {
        out.append(&mut self.world.borrow_mut().live_view);
    }

    fn requests(&mut self) -> Vec<Incoming> {
        std::mem::take(&mut self.world.borrow_mut().requests)
    }

    fn reply(&mut self, token: u64, reply: &Reply) {
        self.world.borrow_mut().replies.push((token, reply.clone()));
    }

    fn clean_dead_nodes(&mut self) -> usize {
        0
    }

    fn adopt(&mut self, pid: u32) -> bool {
        let w = self.world.borrow();
        w.procs
            .get(&pid)
            .is_some_and(|p| p.alive && p.exited.is_none())
    }

    fn read_record(&mut self) -> Option<Result<crate::sup::adopt::DeploymentRecord, String>> {
        let w = self.world.borrow();
        w.record
            .as_ref()
            .map(|t| serde_json::from_str(t).map_err(|e| e.to_string()))
    }

    fn write_record(&mut self, r: &crate::sup::adopt::DeploymentRecord) -> Result<(), SendError> {
        let text = serde_json::to_string(r).map_err(|e| SendError(e.to_string()))?;
        self.world.borrow_mut().record = Some(text);
        Ok(())
    }

    fn remove_record(&mut self) {
        self.world.borrow_mut().record = None;
    }

    fn alive_nodes(&mut self) -> Vec<(String, u32)> {
        let w = self.world.borrow();
        let mut nodes: Vec<_> = w
            .procs
            .iter()
            .filter(|(_, p)| p.alive && p.exited.is_none())
            .map(|(pid, p)| {
                let node = if p.kind == ProcessKind::Estimator {
                    format!("estimator-{}", p.instance)
                } else {
                    p.kind.name().to_string()
                };
                (node, *pid)
            })
            .collect();
        nodes.extend(w.foreign.iter().cloned());
        nodes
    }

    fn close(&mut self) -> Vec<String> {
        self.world.borrow_mut().closed = true;
        Vec::new()
    }
}
