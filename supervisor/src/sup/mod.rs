//! The supervisor's decisions, one job per module, each a pure machine unit-tested without
//! processes: the process table and its restart policy ([`procs`]), heartbeats and hang
//! detection ([`health`]), the schedule of modes, moves, re-homing and takeover
//! ([`schedule`]), the swap's phases and readiness judge ([`swap`]) and the swaps of a run
//! ([`swaps`]), the operator's requests ([`operator`]), the shutdown order ([`shutdown`]),
//! the closed loop's monitors and their fallbacks ([`assurance`], [`decay`]) and what follows a
//! fallback ([`reengage`]), the payload machine ([`payload`]), the controllers a swap may run
//! ([`controllers`]), processes of the loop the supervisor did not launch ([`foreign`]), the
//! systemd notices ([`notify`]), the run plan ([`plan`]), and the adoption of a loop a dead
//! supervisor left ([`adopt`]). [`crate::up`] is the thin shell
//! that receives, asks them, and performs what they decide (spawn, kill, publish) on a
//! [`host::Host`]. docs/architecture.md's table of these modules is checked against this
//! folder by a test.

pub mod adopt;
pub mod assurance;
pub mod controllers;
pub mod decay;
#[cfg(test)]
pub mod fake;
pub mod foreign;
pub mod health;
pub mod host;
pub mod notify;
pub mod operator;
pub mod payload;
pub mod plan;
pub mod procs;
pub mod reengage;
pub mod schedule;
pub mod shutdown;
pub mod swap;
pub mod swaps;

#[cfg(test)]
mod tests {
    /// docs/architecture.md's table of the supervisor's modules names every module of `sup/`
    /// and no other: the house stays drawn as it is.
    #[test]
    fn the_architecture_doc_lists_every_module_of_sup() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/src/sup");
        let mut modules: Vec<String> = std::fs::read_dir(dir)
            .expect("src/sup")
            .filter_map(|e| {
                let name = e.ok()?.file_name().to_string_lossy().to_string();
                let m = name.strip_suffix(".rs")?.to_string();
                (m != "mod").then_some(m)
            })
            .collect();
        modules.sort();
        let doc = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../docs/architecture.md"
        ))
        .expect("docs/architecture.md");
        let section = doc
            .split("## The supervisor: pure machines, one thin shell")
            .nth(1)
            .and_then(|s| s.split("\n## ").next())
            .expect("the supervisor's section");
        let mut listed: Vec<String> = section
            .lines()
            .filter_map(|l| l.strip_prefix("| `"))
            .filter_map(|l| l.split('`').next())
            .map(str::to_string)
            .collect();
        listed.sort();
        assert_eq!(
            listed, modules,
            "docs/architecture.md's module table against src/sup/"
        );
    }
}
