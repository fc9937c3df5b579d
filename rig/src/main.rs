//! `rig`: the one command a user types. Parses the command line and calls the room that
//! does the work: the supervisor's library for `rig up` (the daemon), the operator's commands
//! against a running supervisor ([`operate`]), and the desk tools (the `desk` crate:
//! experiment, design, plots and export, benchmarks, fault campaign, install). Decides and
//! computes nothing itself.

mod operate;

use desk::experiment::MassSweepArg;
use desk::{
    assurance_replay, design, design_bench, experiment, faults, install, latency_bench, recording,
    swap_bench,
};
use supervisor::{deploy, up};

use clap::{Parser, Subcommand};

/// `--io`: parsed as the configuration parses `deployment.io`.
fn parse_io(text: &str) -> Result<flexdamp_model::config::RigIoKind, String> {
    flexdamp_model::config::RigIoKind::parse(text).map_err(|e| e.to_string())
}
/// `--growth-test`: parsed as the table parses `assurance.growth_test`.
fn parse_growth_test(text: &str) -> Result<supervisor::sup::assurance::GrowthTest, String> {
    toml::Value::String(text.to_string())
        .try_into()
        .map_err(|_| format!("{text:?}: expected decay or window_trend"))
}
use flexdamp_msg::operator::Request;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "rig",
    version,
    about = "Flexible-payload damping rig: design, simulate, operate"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the configuration (the embedded paper rig, or --config F after validation) as TOML.
    Config {
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Model, discretization, LQR and H2 designs with the configured weights.
    Design {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
        /// Write one preset's design as a design file (bincode) for `estimator-proc --design`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// The preset written by --out (lqr-paper, h2-paper, lqr-tuned, h2-tuned, hinf-robust).
        #[arg(long, default_value = "h2-tuned")]
        preset: String,
    },
    /// The paper's experiment on the simulated rig: Table 6 and Table 7, beside the paper.
    Experiment {
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        json: bool,
        /// Write PNG figures (tip, wrist torque and voltage over time) into this folder.
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Seed of the sensor noise (run i uses seed + i).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The robustness map instead of the paper's tables: PD alone and every preset at
        /// every added mass START:STOP:STEP (g), with settling, residual and the closed-loop
        /// spectral radius; --plots writes sweep_mass.png.
        #[arg(long, value_name = "START:STOP:STEP", value_parser = experiment::parse_mass_sweep)]
        sweep_mass: Option<MassSweepArg>,
        /// A design file (`rig design --out FILE`) run beside the presets on the truth plant,
        /// named after its file's stem; repeatable. Not with --sweep-mass.
        #[arg(long = "design", value_name = "FILE", conflicts_with = "sweep_mass")]
        designs: Vec<PathBuf>,
        /// The added masses to run (g), e.g. 0,45,100,150,200 (overrides
        /// experiment.added_masses_g). Not with --sweep-mass.
        #[arg(
            long,
            value_name = "LIST",
            value_delimiter = ',',
            conflicts_with = "sweep_mass"
        )]
        masses: Vec<f64>,
        /// Also run every controller with its move shaped (zv, zvd, zvdd) for the first mode
        /// identified from that payload's PD-alone wrist-torque decay: rows <controller>+<shaper>.
        #[arg(long, value_name = "KIND", conflicts_with = "sweep_mass")]
        shaper: Option<flexdamp_sim::experiment::ShaperKind>,
        /// Instead: the adaptive rig (the supervisor's identification, shaping and
        /// scheduling code) at each mass, as live: the bare beam's move, the payload put on,
        /// the move that identifies it and the move after it, on h2-tuned.
        #[arg(long, conflicts_with_all = ["sweep_mass", "shaper", "designs", "plots"])]
        adaptive: bool,
        /// Also run every design with damping during the move (from its start, following
        /// the move's reference), not only after it: rows <controller>+during.
        #[arg(long, conflicts_with = "sweep_mass")]
        damping_during_move: bool,
        /// Also PD with its torque-feedback hold of the move's end (issue 28): the move
        /// shaped for the whole payload band (`payload.range_g`, SI), as for a payload not yet
        /// identified (row pd+si+hold), and with --shaper, for the payload identified (row
        /// pd+<shaper>+hold).
        #[arg(long, conflicts_with = "sweep_mass")]
        hold: bool,
    },
    /// Run the deployment (supervisor in the foreground). With no arguments: the paper's
    /// experiment on the simulated rig — PD move, automatic switch to damping — then the
    /// settling time beside a PD-alone run, the recording's path, and exit.
    Up {
        /// The deployment (TOML; `rig deployment` prints the embedded default).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Seconds from the move's start until shutdown (default: experiment.duration_s).
        #[arg(long)]
        duration: Option<f64>,
        /// Stay up for the operator's commands until `rig down`, SIGTERM or Ctrl-C.
        #[arg(long)]
        keep_running: bool,
        #[arg(long)]
        json: bool,
        /// The rig configuration (overrides the deployment's rig_config).
        #[arg(long)]
        rig_config: Option<PathBuf>,
        /// Where the run folder is made (overrides the deployment's runs_dir).
        #[arg(long)]
        runs_dir: Option<PathBuf>,
        /// The loop rate (Hz), overriding the deployment's sensor-proc rate_hz: the presets
        /// are designed for it, and a design file must be made for it.
        #[arg(long)]
        rate: Option<f64>,
        /// Logs of the supervisor and every process as JSON lines.
        #[arg(long)]
        log_json: bool,
        /// Serve the rig's topics live to Foxglove on HOST:PORT (overrides the deployment's
        /// `foxglove`): Foxglove → Open connection → ws://HOST:PORT.
        #[arg(long, value_name = "HOST:PORT")]
        foxglove: Option<recorder::live::LiveAddr>,
        /// The payload-aware rig (the deployment's `adaptive`): moves shaped for the
        /// identified payload, damping once the ringing is identified, the damping design
        /// rescheduled for the payload (a live swap, reason "payload").
        #[arg(long)]
        adaptive: bool,
        /// Where the rig's I/O is, overriding the deployment's `io`: `sim` (rig-sim) or
        /// `ethercat:IFACE` (the EtherCAT segment on that interface, through ethercat-io).
        #[arg(long, value_name = "sim|ethercat:IFACE", value_parser = parse_io)]
        io: Option<flexdamp_model::config::RigIoKind>,
    },
    /// Print the embedded default deployment (TOML).
    Deployment,
    /// The running supervisor's view: processes, pids, restarts, mode, active controller,
    /// loop rate, latency percentiles, deadline misses.
    Status {
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Switch the mode: off, pd (hold the setpoint), damping, hold (actuator's safe hold).
    Mode {
        mode: String,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Move the joint to an angle (degrees) by PD, then damp.
    Move {
        #[arg(long, allow_hyphen_values = true)]
        to: f64,
        #[arg(long, default_value_t = 0.3)]
        time: f64,
        /// Shape the move (zv, zvd, zvdd) for the first mode the online identification holds
        /// (`payload` in rig status); refused while it holds no confident estimate.
        #[arg(long, value_name = "KIND")]
        shaper: Option<flexdamp_msg::ShaperKind>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Strike the simulated beam's tip.
    Impulse {
        /// Impulse (N·s).
        #[arg(long, default_value_t = 0.02, allow_hyphen_values = true)]
        impulse: f64,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Put a payload on the simulated beam while the rig runs: its added mass (g) at
    /// `truth.added_mass_position`, replacing the one before.
    Payload {
        /// Added mass (g), 0 to 2000.
        #[arg(long = "add-g", value_name = "G")]
        add_g: f64,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Fault injection: SIGKILL a process of the deployment.
    Kill {
        process: String,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Fault injection into the loop (the deployment must set `fault_injection = true`):
    /// sign-flip, stuck, bias:NM (the wrist-torque channel), estimator (the active
    /// instance's estimate corrupted), clear (the sensor faults repaired).
    Inject {
        fault: String,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Swap the damping controller live: a new estimator-proc instance runs in shadow until
    /// ready, then takes over at a sample boundary (bumpless); the old one stops.
    Swap {
        /// A preset: lqr-paper, h2-paper, lqr-tuned, h2-tuned, hinf-robust.
        #[arg(long)]
        controller: Option<String>,
        /// A design file written by `rig design --out FILE`.
        #[arg(long)]
        design: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Shut the running deployment down in order (its supervisor does; with none, the
    /// orphaned loop is stopped in the same order).
    Down {
        /// Only ask a live supervisor; with none, leave the loop running (for a service
        /// manager's stop after a crash: the restarted supervisor adopts the loop).
        #[arg(long)]
        supervisor_only: bool,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Install the deployment as a service: `--systemd` writes a systemd unit that runs
    /// `rig up --keep-running` with Restart=on-failure, the notify watchdog, LimitRTPRIO and
    /// LimitMEMLOCK. Starts and enables nothing.
    Install {
        /// A systemd unit (the one kind of install there is).
        #[arg(long)]
        systemd: bool,
        /// The folder the unit file goes into.
        #[arg(long, default_value = "/etc/systemd/system")]
        prefix: PathBuf,
        /// The deployment the service runs (absent: the embedded one, from this folder).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Figures like Figures 8–15 from a recording: the live run beside the offline PD-alone run.
    Plot {
        file: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// A recording as CSV, one file per topic.
    Export {
        file: PathBuf,
        #[arg(long)]
        csv: PathBuf,
    },
    /// The runtime monitors offline over a recording (a file, or a run folder whose
    /// recordings are stitched in order): each monitor's statistic over time beside its
    /// threshold, where it would trip and why, and the fallbacks recorded live.
    Assurance {
        /// A recording (.mcap) or a run folder.
        #[arg(long, value_name = "PATH")]
        replay: PathBuf,
        /// The [assurance] table: a deployment, or any TOML file with that table (default:
        /// deployment.toml beside the recordings, else the embedded default).
        #[arg(long)]
        table: Option<PathBuf>,
        /// The rig configuration (default: rig.toml beside the recordings, else the paper's).
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Overrides the table's growth_test: decay or window_trend.
        #[arg(long, value_parser = parse_growth_test)]
        growth_test: Option<supervisor::sup::assurance::GrowthTest>,
        /// Write assurance.png (each statistic over its threshold) into this folder.
        #[arg(long)]
        plots: Option<PathBuf>,
        #[arg(long)]
        json: bool,
        /// The printed trace's step (s).
        #[arg(long, default_value_t = 0.5)]
        every: f64,
        /// Instead of a replay: write what the monitors are fed between --from and --to (s
        /// from the first sample) as a recording of its own (a false alarm kept as a test).
        #[arg(long, value_name = "FILE", requires_all = ["from", "to"])]
        excerpt: Option<PathBuf>,
        #[arg(long, requires = "excerpt")]
        from: Option<f64>,
        #[arg(long, requires = "excerpt")]
        to: Option<f64>,
    },
    /// The fault-injection campaign on a deployment of its own: every fault class at random
    /// (seeded) instants; a table per class; non-zero exit if any trial lost safety.
    Faults {
        #[arg(long, default_value_t = 30)]
        trials: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        json: bool,
        /// Only the classes whose name contains this (e.g. "torque", "kill", "bus").
        #[arg(long)]
        only: Option<String>,
        /// Run the loop on a simulated EtherCAT segment of the campaign's own (a veth pair,
        /// `rig-sim --ethercat` on its far end, ethercat-io as the MainDevice; needs root and
        /// `ip`), and add the bus classes: link down, frames lost, a working-counter error,
        /// a terminal dropping to SAFE-OP or INIT.
        #[arg(long)]
        ethercat: bool,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Time c2d_zoh, dare (n = 4, 8, 20, 50, 100) and dlqr beside scipy on the same problems.
    Design {
        #[arg(long)]
        json: bool,
        /// Skip the scipy side (python3 with scipy is needed for it; see tools/requirements.txt).
        #[arg(long)]
        no_scipy: bool,
        /// Seconds to spend per timed case (approximately).
        #[arg(long, default_value_t = 0.5)]
        seconds: f64,
        /// Run one problem only (n4_m1, n8_m1, n20_m2, n50_m5, n100_m10).
        #[arg(long)]
        only: Option<String>,
    },
    /// Live swaps on a deployment of its own: request → switch time and the voltage jump at
    /// the switch (p50, max), samples without a DAC write, leaks.
    Swap {
        #[arg(long, default_value_t = 20)]
        swaps: usize,
        /// The two presets swapped between (the first runs at the start).
        #[arg(long, default_value = "lqr-tuned")]
        from: String,
        #[arg(long, default_value = "h2-tuned")]
        to: String,
        #[arg(long)]
        json: bool,
    },
    /// Sensor→DAC latency of the pipeline beside a single-process baseline and the wake jitter.
    Latency {
        /// The deployment whose priorities, CPUs and memory locking are measured (the
        /// embedded one by default).
        #[arg(long)]
        config: Option<PathBuf>,
        /// The loop rate (default: the deployment's).
        #[arg(long)]
        rate: Option<f64>,
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
        #[arg(long)]
        json: bool,
        /// Where the loop's I/O is, overriding the deployment's `io`: `sim`, or
        /// `ethercat:IFACE` (a segment behind IFACE: the bus's round trip is a hop of its own).
        #[arg(long, value_name = "sim|ethercat:IFACE", value_parser = parse_io, conflicts_with = "ethercat")]
        io: Option<flexdamp_model::config::RigIoKind>,
        /// On a simulated EtherCAT segment of the benchmark's own (a veth pair and
        /// `rig-sim --ethercat`; needs root and `ip`).
        #[arg(long)]
        ethercat: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Command::Up { log_json: true, .. } = cli.command {
        // The processes inherit it.
        std::env::set_var("RIG_LOG_JSON", "1");
    }
    flexdamp_runtime::process::init_logging();
    let result = match cli.command {
        Command::Up {
            config,
            duration,
            keep_running,
            json,
            rig_config,
            runs_dir,
            rate,
            log_json: _,
            foxglove,
            adaptive,
            io,
        } => operate::up(&up::UpOptions {
            config,
            duration_s: duration,
            keep_running,
            json,
            rig_config,
            runs_dir,
            rate_hz: rate,
            foxglove,
            adaptive,
            io,
        }),
        Command::Deployment => {
            print!("{}", deploy::DEFAULT_DEPLOYMENT);
            Ok(())
        }
        Command::Status { config, json } => operate::status(config.as_deref(), json),
        Command::Mode { mode, config } => operate::mode(config.as_deref(), &mode),
        Command::Move {
            to,
            time,
            shaper,
            config,
        } => operate::simple(
            config.as_deref(),
            &Request::Move {
                to_rad: to.to_radians(),
                duration_s: time,
                shaper: shaper.unwrap_or_default(),
            },
        ),
        Command::Impulse { impulse, config } => operate::simple(
            config.as_deref(),
            &Request::Impulse {
                impulse_n_s: impulse,
            },
        ),
        Command::Payload { add_g, config } => operate::simple(
            config.as_deref(),
            &Request::Payload {
                added_mass_g: add_g,
            },
        ),
        Command::Kill { process, config } => operate::kill(config.as_deref(), &process),
        Command::Inject { fault, config } => {
            match flexdamp_msg::operator::InjectedFault::parse(&fault) {
                Ok(fault) => operate::simple(config.as_deref(), &Request::InjectFault { fault }),
                Err(e) => Err(anyhow::anyhow!("rig inject: {e}")),
            }
        }
        Command::Swap {
            controller,
            design,
            config,
        } => operate::swap(config.as_deref(), controller.as_deref(), design.as_deref()),
        Command::Down {
            config,
            supervisor_only,
        } => operate::down(config.as_deref(), supervisor_only),
        Command::Install {
            systemd,
            prefix,
            config,
        } => install::command(systemd, &prefix, config.as_deref()),
        Command::Faults {
            trials,
            seed,
            json,
            only,
            ethercat,
        } => faults::campaign(&faults::CampaignOptions {
            trials,
            seed,
            json,
            only: only.as_deref(),
            ethercat,
        }),
        Command::Assurance {
            replay,
            table,
            rig,
            growth_test,
            plots,
            json,
            every,
            excerpt,
            from,
            to,
        } => assurance_replay::run(&assurance_replay::ReplayOptions {
            path: replay,
            table,
            rig,
            growth_test,
            plots,
            json,
            every_s: every,
            excerpt: excerpt.map(|f| (f, from.unwrap_or(0.0), to.unwrap_or(f64::INFINITY))),
        }),
        Command::Plot { file, out } => recording::plot(&file, &out),
        Command::Export { file, csv } => recording::export_csv(&file, &csv),
        Command::Config { config } => design::config(config.as_deref()),
        Command::Design {
            config,
            json,
            out,
            preset,
        } => match out {
            Some(path) => design::write_design(config.as_deref(), &preset, &path),
            None => design::design(config.as_deref(), json),
        },
        Command::Experiment {
            config,
            json,
            plots,
            seed,
            sweep_mass: Some(masses),
            ..
        } => experiment::sweep(config.as_deref(), json, plots.as_deref(), seed, &masses.0),
        Command::Experiment {
            config,
            json,
            seed,
            sweep_mass: None,
            masses,
            adaptive: true,
            ..
        } => experiment::adaptive(config.as_deref(), json, seed, &masses),
        Command::Experiment {
            config,
            json,
            plots,
            seed,
            sweep_mass: None,
            designs,
            masses,
            shaper,
            adaptive: false,
            damping_during_move,
            hold,
        } => experiment::experiment(&experiment::ExperimentArgs {
            config: config.as_deref(),
            as_json: json,
            plots: plots.as_deref(),
            seed,
            design_files: &designs,
            masses: &masses,
            shaper: shaper.unwrap_or_default(),
            during: damping_during_move,
            hold,
        }),
        Command::Bench { what } => match what {
            BenchCommand::Design {
                json,
                no_scipy,
                seconds,
                only,
            } => design_bench::design(json, !no_scipy, seconds, only.as_deref()),
            BenchCommand::Latency {
                config,
                rate,
                seconds,
                json,
                io,
                ethercat,
            } => latency_bench::latency(&latency_bench::LatencyOptions {
                config: config.as_deref(),
                rate,
                seconds,
                json,
                io,
                ethercat,
            }),
            BenchCommand::Swap {
                swaps,
                from,
                to,
                json,
            } => swap_bench::bench(swaps, (&from, &to), json),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rig: {e:#}");
            ExitCode::FAILURE
        }
    }
}
