//! The shell's operator requests and payload: each request judged by
//! [`crate::sup::operator`] or the machine it concerns, then performed and answered; the
//! payload machine's actions performed.

use super::{outcome, Supervisor};
use crate::sup::host::{Host, Signal};
use crate::sup::operator::check_impulse;
use crate::sup::payload::PayloadAction;
use flexdamp_msg::operator::{ControllerRef, Refusal, Reply, Request, SwapReason};
use flexdamp_msg::{EventKind, RigMode, SensorSample, SimCommand, SimCommandKind};

impl<H: Host> Supervisor<H> {
    /// `rig inject`: a fault of the loop, where the deployment allows it.
    pub(super) fn inject(&mut self, fault: &flexdamp_msg::operator::InjectedFault) -> Reply {
        if !self.plan.dep.fault_injection {
            return Reply::Refused(Refusal::FaultInjectionOff);
        }
        match crate::sup::operator::sensor_fault(fault, self.plan.cfg.torque_sensor.range_nm) {
            Some(Ok((kind, value, what))) => {
                self.sim_command(kind, value, &format!("fault injection: {what}"))
            }
            Some(Err(refusal)) => Reply::Refused(refusal),
            None => {
                let active = self.schedule.active_instance();
                let Some(pid) = self
                    .table
                    .estimator(active)
                    .filter(|p| p.alive)
                    .map(|p| p.pid)
                else {
                    return Reply::Refused(Refusal::NoActiveInstance { instance: active });
                };
                let sent = self.host.signal(pid, Signal::Usr1);
                let text = format!("fault injection: instance {active}'s estimate corrupted (NaN)");
                self.event(EventKind::Operator, &text);
                outcome(match sent {
                    Ok(()) => Ok(text),
                    Err(_) => Err(Refusal::SignalFailed {
                        instance: active,
                        pid,
                    }),
                })
            }
        }
    }

    /// An operator's command for rig-sim: sent, recorded as an event, answered.
    pub(super) fn sim_command(&mut self, kind: SimCommandKind, value: f64, done: &str) -> Reply {
        let sent = self.host.send_sim(&SimCommand {
            kind: kind as u32,
            _reserved: 0,
            value,
        });
        self.event(EventKind::Operator, done);
        outcome(
            sent.map(|()| done.to_string())
                .map_err(|e| Refusal::SimUnreachable { reason: e.0 }),
        )
    }

    pub(super) fn kill(&mut self, target: &flexdamp_msg::operator::ProcessTarget) -> Reply {
        let rows: Vec<_> = self
            .table
            .rows
            .iter()
            .map(|p| crate::sup::operator::KillCandidate {
                name: p.name(),
                instance: p.instance,
                running: p.alive,
            })
            .collect();
        let i =
            match crate::sup::operator::kill_target(target, &rows, self.schedule.active_instance())
            {
                Ok(i) => i,
                Err(refusal) => return Reply::Refused(refusal),
            };
        let pid = self.table.rows[i].pid;
        self.event(
            EventKind::Operator,
            &format!("operator: SIGKILL {target} (pid {pid})"),
        );
        let _ = self.host.signal(pid, Signal::Kill);
        Reply::Done {
            message: format!("SIGKILL sent to {target} (pid {pid})"),
        }
    }

    pub(super) fn handle(&mut self, req: &Request) -> Reply {
        match req {
            Request::Status => Reply::Status(Box::new(self.status_report())),
            Request::Mode { mode } => {
                let mode = *mode;
                self.monitors.reengage.on_operator();
                self.payload.mode_changed();
                outcome(self.with_schedule(|s, t, _, now, out| s.request_mode(mode, now, t, out)))
            }
            Request::Move {
                to_rad,
                duration_s,
                shaper,
            } => {
                self.monitors.reengage.on_operator();
                let to = *to_rad;
                let choice = match self.payload.choose_move(*shaper, *duration_s) {
                    Ok(c) => c,
                    Err(refusal) => return Reply::Refused(refusal),
                };
                outcome(self.with_schedule(|s, table, last, now, out| {
                    s.request_move(
                        to,
                        choice.duration_s,
                        choice.shaper,
                        choice.damping_at_end,
                        now,
                        last,
                        table,
                        out,
                    )
                }))
            }
            Request::Impulse { impulse_n_s } => match check_impulse(*impulse_n_s) {
                Ok(v) => self.sim_command(
                    SimCommandKind::Strike,
                    v,
                    &format!("operator: impulse {v} N·s at the tip"),
                ),
                Err(refusal) => Reply::Refused(refusal),
            },
            Request::Payload { added_mass_g } => {
                let g = *added_mass_g;
                match crate::sup::operator::check_payload(g) {
                    Ok(kg) => {
                        // A restarted rig-sim comes back with it.
                        self.plan.dep.added_mass_g = g;
                        // The rig knows it took another payload, not what it weighs.
                        self.payload.payload_changed();
                        self.sim_command(
                            SimCommandKind::AddedMass,
                            kg,
                            &format!("operator: payload {g} g added to the simulated beam"),
                        )
                    }
                    Err(refusal) => Reply::Refused(refusal),
                }
            }
            Request::Kill { target } => self.kill(target),
            Request::InjectFault { fault } => self.inject(fault),
            Request::Swap { controller } => {
                self.monitors.reengage.on_operator();
                self.event(EventKind::Operator, &format!("operator: swap {controller}"));
                let reply = self.start_swap(controller, SwapReason::Operator);
                if matches!(reply, Reply::SwapStarted { .. }) {
                    self.payload.operator_swapped();
                }
                reply
            }
            Request::Down => {
                self.event(EventKind::Operator, "operator: down");
                self.view.down_requested = true;
                Reply::Done {
                    message: "shutting down".into(),
                }
            }
        }
    }

    pub(super) fn serve(&mut self) {
        for r in self.host.requests() {
            let reply = match r.request {
                Ok(req) => self.handle(&req),
                Err(reason) => Reply::Refused(Refusal::Unreadable { reason }),
            };
            self.host.reply(r.token, &reply);
        }
    }

    /// The samples into the payload machine; what it decides, performed.
    pub(super) fn identify(&mut self, samples: &[SensorSample]) {
        let now = self.host.now_ns();
        for a in self.payload.on_samples(samples, now) {
            match a {
                PayloadAction::Publish(e) => self.host.publish_payload(&e),
                PayloadAction::Damp { why } => {
                    if self.schedule.mode_at(now) == RigMode::Pd {
                        self.with_schedule(|s, _, _, now, out| {
                            s.set_mode(RigMode::Damping, &why, now, out)
                        });
                    }
                }
                PayloadAction::Replan(r) => {
                    let why = format!(
                        "payload identified during the move: {:.0} g",
                        r.added_mass_g
                    );
                    self.with_schedule(|s, _, _, now, out| {
                        s.replan_move((r.switch_ns, r.hz, r.zeta, r.span_s), &why, now, out)
                    });
                }
                PayloadAction::ScheduleDesign { g, estimate } => {
                    if let Err(why) = self.schedule_payload_design(g, &estimate) {
                        self.event(
                            EventKind::Swap,
                            &format!(
                                "payload scheduling: the design for {g:.0} g was not swapped in: {why}"
                            ),
                        );
                        self.payload.schedule_failed(now);
                    }
                }
            }
        }
    }

    /// The deployment's preset designed for `g` grams, written to the run's folder and
    /// swapped in live (shadow, readiness, probation: the operator's path), reason "payload".
    pub(super) fn schedule_payload_design(
        &mut self,
        g: f64,
        e: &flexdamp_msg::PayloadEstimate,
    ) -> anyhow::Result<()> {
        let preset = self.plan.dep.controller.clone();
        let mut d = flexdamp_model::presets::preset_design_for_payload(&self.plan.cfg, &preset, g)
            .map_err(|e| anyhow::anyhow!("designing {preset} for {g:.0} g: {e}"))?;
        d.name = format!("{preset}@{g:.0}g");
        let path = self
            .plan
            .run_dir
            .join(format!("design-{preset}-{g:.0}g.bin"));
        d.save(&path)?;
        self.event(
            EventKind::Swap,
            &format!(
                "payload scheduling: {:.0} g identified ({:.3} Hz, {:.0} % sure); the active design \
                 is made for {:.0} g: swapping to {}",
                e.added_mass_g,
                e.first_mode_hz,
                100.0 * e.confidence,
                self.payload.active_g(),
                d.name
            ),
        );
        match self.start_swap(
            &ControllerRef::Design(path.display().to_string()),
            SwapReason::Payload,
        ) {
            Reply::SwapStarted { .. } => Ok(()),
            Reply::Refused(refusal) => Err(refusal.into()),
            other => Err(anyhow::anyhow!("unexpected answer {other:?}")),
        }
    }
}
