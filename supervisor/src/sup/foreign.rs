//! Foreign processes: a node of the deployment that claims a loop role (sensor-proc, rig-sim,
//! actuator-proc, an estimator instance) and whose process the supervisor did not launch.
//! The single-writer roles refuse a second copy at its start; this is the watch for what gets
//! in anyway (an older binary, a race, an estimator, which is not a single role because a swap
//! runs two). One loop has one owner: a foreign process is reported, asked to stop (SIGTERM),
//! and killed if it is still there `kill_after_ns` later. actuator-proc obeys only the active
//! instance meanwhile, so a foreign estimator never drives the DAC.
//!
//! Pure: fed the live nodes, the pids of the table and the time; returns [`Action`]s.

use std::collections::BTreeMap;

/// Whether a node's name claims a role of the loop (the bridge to a real segment included).
pub fn loop_role(name: &str) -> bool {
    flexdamp_runtime::process::SINGLE_ROLES.contains(&name)
        || name.starts_with("estimator-")
        || name == crate::sup::plan::ETHERCAT_BRIDGE
}

/// What the shell does about a foreign process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    /// Report (log, event) and SIGTERM.
    Term {
        /// Its node's name.
        node: String,
        /// Its pid.
        pid: u32,
    },
    /// Still there: SIGKILL.
    Kill {
        /// Its node's name.
        node: String,
        /// Its pid.
        pid: u32,
    },
}

/// A foreign process the watch has seen.
#[derive(Debug, Clone, PartialEq)]
pub struct Seen {
    /// Its node's name: the role it claims.
    pub node: String,
    /// When it was first seen (ns).
    pub first_ns: u64,
    /// Whether it was SIGKILLed.
    pub killed: bool,
}

/// The watch for foreign processes of the loop.
#[derive(Debug, Clone, Default)]
pub struct Foreign {
    /// Every foreign process seen, by pid.
    pub seen: BTreeMap<u32, Seen>,
    /// How long after the SIGTERM a foreign process still there is SIGKILLed (ns).
    pub kill_after_ns: u64,
    /// The next look is due then (ns).
    next_look_ns: u64,
    /// Roles that are not this PC's loop in this deployment: on EtherCAT, a `rig-sim` node is
    /// the simulated segment beyond the bus (the hardware), not a second rig.
    beyond_the_bus: Vec<&'static str>,
}

impl Foreign {
    /// A watch that kills `kill_after_ns` after the SIGTERM.
    pub fn new(kill_after_ns: u64) -> Self {
        Foreign {
            seen: BTreeMap::new(),
            kill_after_ns,
            next_look_ns: 0,
            beyond_the_bus: Vec::new(),
        }
    }

    /// The same, for a rig whose I/O is a real segment: the simulated rig may run beyond it.
    pub fn on_a_bus(kill_after_ns: u64) -> Self {
        Foreign {
            beyond_the_bus: vec!["rig-sim"],
            ..Foreign::new(kill_after_ns)
        }
    }

    /// Whether a look at the nodes is due at `now_ns`, looking every `every_ns`: the node
    /// directory is read now and then, not every tick.
    pub fn due(&mut self, now_ns: u64, every_ns: u64) -> bool {
        if now_ns < self.next_look_ns {
            return false;
        }
        self.next_look_ns = now_ns + every_ns;
        true
    }

    /// One look at the deployment's live nodes (name, pid); `own` says whether a pid is one
    /// the supervisor launched (or the supervisor itself).
    pub fn on_nodes(
        &mut self,
        nodes: &[(String, u32)],
        own: impl Fn(u32) -> bool,
        now_ns: u64,
    ) -> Vec<Action> {
        let mut out = Vec::new();
        let foreign: BTreeMap<u32, &str> = nodes
            .iter()
            .filter(|(name, pid)| {
                loop_role(name) && !self.beyond_the_bus.contains(&name.as_str()) && !own(*pid)
            })
            .map(|(name, pid)| (*pid, name.as_str()))
            .collect();
        self.seen.retain(|pid, _| foreign.contains_key(pid));
        for (pid, node) in foreign {
            match self.seen.get_mut(&pid) {
                None => {
                    self.seen.insert(
                        pid,
                        Seen {
                            node: node.to_string(),
                            first_ns: now_ns,
                            killed: false,
                        },
                    );
                    out.push(Action::Term {
                        node: node.to_string(),
                        pid,
                    });
                }
                Some(s) if !s.killed && now_ns.saturating_sub(s.first_ns) >= self.kill_after_ns => {
                    s.killed = true;
                    out.push(Action::Kill {
                        node: node.to_string(),
                        pid,
                    });
                }
                Some(_) => {}
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn nodes(list: &[(&str, u32)]) -> Vec<(String, u32)> {
        list.iter().map(|(n, p)| (n.to_string(), *p)).collect()
    }

    #[test]
    fn loop_roles_are_the_loop_processes_only() {
        for n in ["sensor-proc", "rig-sim", "actuator-proc", "estimator-7"] {
            assert!(loop_role(n), "{n}");
        }
        for n in [
            "recorder",
            "supervisor",
            "faults-12",
            "rig-status-3",
            "sensor-proc-x",
        ] {
            assert!(!loop_role(n), "{n}");
        }
    }

    #[test]
    fn a_foreign_loop_process_is_asked_to_stop_then_killed_once_observers_are_left_alone() {
        let mut f = Foreign::new(2 * S);
        let own = |pid: u32| pid < 100;
        let live = nodes(&[
            ("sensor-proc", 10),
            ("estimator-3", 11),
            ("sensor-proc", 500),
            ("estimator-1", 501),
            ("faults-9", 502),
        ]);
        let a = f.on_nodes(&live, own, S);
        assert_eq!(
            a,
            [
                Action::Term {
                    node: "sensor-proc".into(),
                    pid: 500
                },
                Action::Term {
                    node: "estimator-1".into(),
                    pid: 501
                },
            ]
        );
        // Seen again before the grace: nothing new.
        assert_eq!(f.on_nodes(&live, own, 2 * S), []);
        // The sensor-proc copy left; the estimator stayed past the grace: killed, once.
        let live = nodes(&[("sensor-proc", 10), ("estimator-1", 501)]);
        assert_eq!(
            f.on_nodes(&live, own, 3 * S),
            [Action::Kill {
                node: "estimator-1".into(),
                pid: 501
            }]
        );
        assert_eq!(f.on_nodes(&live, own, 4 * S), []);
        assert_eq!(f.seen.len(), 1);
        assert_eq!(f.on_nodes(&nodes(&[]), own, 5 * S), []);
        assert!(f.seen.is_empty());
    }
}
