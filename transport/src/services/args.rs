//! The flags every process shares, its prefix, and its stats file.

use super::*;

/// The stats file of `--stats` could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write stats to {}: {io}", path.display())]
pub struct StatsWriteError {
    /// The file.
    pub path: std::path::PathBuf,
    /// Why (in the message, not a separate source: it would print twice).
    pub io: std::io::Error,
}

/// The prefix used when neither `--prefix` nor the environment names one.
pub const DEFAULT_PREFIX: &str = "needle-bridge";
/// The environment variable that sets the prefix.
pub const PREFIX_ENV: &str = "NEEDLE_BRIDGE_PREFIX";

/// The flags every process shares.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct ProcessArgs {
    /// Service prefix that isolates this run [default: $NEEDLE_BRIDGE_PREFIX, else `needle-bridge`].
    #[arg(long, value_name = "PREFIX")]
    pub prefix: Option<String>,
    /// How to wait for input: on an iceoryx2 event, busy-polling, or
    /// adaptively (sleep until just before the next sample is due, spin
    /// briefly, then block).
    #[arg(long, value_enum, default_value_t = WaitMode::Block)]
    pub wait: WaitMode,
    /// Write latency histograms and sample counts here (JSON) at exit.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<std::path::PathBuf>,
    /// Pin the process to this CPU (as `guidance run --placement` decides).
    #[arg(long, value_name = "CPU")]
    pub cpu: Option<usize>,
    /// Run under SCHED_FIFO at this priority, where the system permits it.
    #[arg(long, value_name = "PRIORITY", value_parser = clap::value_parser!(u8).range(1..=99))]
    pub fifo_priority: Option<u8>,
}

impl ProcessArgs {
    /// Applies `--cpu` and `--fifo-priority` to the calling thread; call it
    /// before starting threads, which inherit it.
    pub fn place(&self) -> Result<crate::placement::Applied, crate::placement::PlacementError> {
        crate::placement::apply(crate::placement::ProcessPlacement {
            cpu: self.cpu,
            fifo_priority: self.fifo_priority,
        })
    }

    /// The services of the run these flags name.
    pub fn services(&self) -> Services {
        Services::new(&resolve_prefix(self.prefix.as_deref()))
    }

    /// Writes `stats` where `--stats` says, if it does.
    pub fn write_stats(
        &self,
        stats: &shared_types::process_stats::ProcessStats,
    ) -> Result<(), StatsWriteError> {
        match &self.stats {
            Some(path) => stats.write(path).map_err(|io| StatsWriteError {
                path: path.clone(),
                io,
            }),
            None => Ok(()),
        }
    }
}

/// The run's prefix: the flag if given, else the environment, else the default.
pub fn resolve_prefix(flag: Option<&str>) -> String {
    flag.map(str::to_string)
        .or_else(|| std::env::var(PREFIX_ENV).ok().filter(|p| !p.is_empty()))
        .unwrap_or_else(|| DEFAULT_PREFIX.to_string())
}
