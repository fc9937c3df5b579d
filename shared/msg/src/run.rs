//! The run folder's typed records: what ran (`run.json`, written by the supervisor, read by
//! the recorder) and the live view's address. Here, not in the recorder, so that the
//! supervisor (the daemon) names them without linking the recorder's MCAP writer and
//! Foxglove server.

use serde::Serialize;

/// What ran: written by the supervisor into the run folder (`run.json`), read by the recorder
/// (`--run-info FILE`), recorded as the recording's `run` metadata record (each field as text,
/// and the whole as JSON under `json`), and read back with the recording. The
/// recording's log times are CLOCK_MONOTONIC; `started_unix_s` and `started_monotonic_ns`,
/// taken together, anchor them to the wall clock.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunInfo {
    /// The controller the deployment started with: `pd`, a preset, or a design file's name.
    pub controller: String,
    /// The estimator-proc instance that runs it (later instances: the recording's events).
    pub instance: u64,
    /// The simulated rig's added mass (g); 0 on a real rig.
    pub added_mass_g: f64,
    /// The deployment's `deployment.prefix`.
    pub deployment_prefix: String,
    /// The loop's rate, `model.sample_rate_hz` (Hz).
    pub sample_rate_hz: f64,
    /// The project version (`CARGO_PKG_VERSION`) of the supervisor that ran.
    pub version: String,
    /// Wall-clock time of the start (s since the Unix epoch, UTC).
    pub started_unix_s: f64,
    /// CLOCK_MONOTONIC at the same instant (ns): the log-time anchor.
    pub started_monotonic_ns: u64,
    /// Files attached to the recording (the run's rig.toml and deployment file).
    pub attachments: Vec<String>,
}

impl RunInfo {
    /// The wall-clock time (ns since the Unix epoch) of a CLOCK_MONOTONIC instant of the run.
    pub fn wall_ns(&self, t_monotonic_ns: u64) -> u64 {
        let wall0 = (self.started_unix_s * 1e9) as i128;
        (wall0 + t_monotonic_ns as i128 - self.started_monotonic_ns as i128).max(0) as u64
    }
}

/// A `HOST:PORT` to serve on, checked at the configuration boundary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveAddr {
    /// The host or address to bind (`127.0.0.1`).
    pub host: String,
    /// The TCP port (0: any free one).
    pub port: u16,
}

impl LiveAddr {
    /// What an address must look like.
    pub const EXPECTED: &'static str = "HOST:PORT, e.g. 127.0.0.1:8765 (port 0: any free port)";
}

impl LiveAddr {
    /// The address, or what is wrong with it (without [`LiveAddr::EXPECTED`]).
    pub fn parse_reason(s: &str) -> Result<Self, String> {
        let Some((host, port)) = s.rsplit_once(':') else {
            return Err("no port".into());
        };
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() {
            return Err("no host".into());
        }
        let port = port
            .parse::<u16>()
            .map_err(|_| format!("the port {port:?} is not 0–65535"))?;
        Ok(LiveAddr {
            host: host.to_string(),
            port,
        })
    }
}

impl std::str::FromStr for LiveAddr {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::parse_reason(s).map_err(|why| format!("{why}; expected {}", Self::EXPECTED))
    }
}

impl std::fmt::Display for LiveAddr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}
