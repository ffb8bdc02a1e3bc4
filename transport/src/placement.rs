//! Where the loop's processes run: on which CPU, and at which real-time
//! priority (`--placement` of `guidance run` and `guidance bench`).
//!
//! Waking a vCPU that went idle costs tens of µs here, and a blocking hop
//! between processes kept busy on one vCPU costs a few. So the placement
//! decides much of a hop's latency: all the pipeline on one core (each
//! wake-up lands on a busy core, in pipeline order under SCHED_FIFO), spread
//! over cores (each stage keeps its own), or left to the scheduler. Each
//! process applies its own placement first thing, before it starts threads,
//! which inherit it.
//!
//! SCHED_FIFO is asked for where permitted, and only for consumers that
//! block: a real-time thread that spins (`spin`, or `adaptive` in its spin
//! budget) would starve the lower-priority upstream on its core, the very
//! process whose sample it waits for.

use crate::link::WaitMode;

/// Where the processes of a run go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Placement {
    /// Wherever the scheduler puts them, at normal priority.
    None,
    /// The pipeline (feed, registration, controller) on the last CPU, under
    /// SCHED_FIFO where permitted, downstream above upstream; the launcher
    /// and the viewers' bridge on the others.
    OneCore,
    /// Registration on CPU 0, the feed and the controller on CPU 1, under
    /// SCHED_FIFO where permitted.
    Spread,
}

impl Placement {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Placement::None => "none",
            Placement::OneCore => "one-core",
            Placement::Spread => "spread",
        }
    }

    /// Where `process` runs under this placement on a machine of `cores`
    /// CPUs, when it waits as `wait`.
    pub fn of(self, process: &str, cores: usize, wait: WaitMode) -> ProcessPlacement {
        let cores = cores.max(1);
        let last = cores - 1;
        let pipeline_rank = match process {
            "tracker-feed" => Some(0u8),
            "registration" => Some(1),
            "controller" => Some(2),
            _ => None,
        };
        // Downstream above upstream: a sample's notify wakes a process that
        // preempts its publisher at once (registration the feed, the
        // controller registration), so a sample runs the pipeline through
        // before its publisher goes on.
        let fifo = |rank: u8| (wait == WaitMode::Block).then_some(FIFO_PRIORITY - 2 + rank);
        match (self, pipeline_rank) {
            (Placement::None, _) => ProcessPlacement::default(),
            (Placement::OneCore, Some(rank)) => ProcessPlacement {
                cpu: Some(last),
                fifo_priority: fifo(rank),
            },
            (Placement::OneCore, None) => ProcessPlacement {
                cpu: (cores > 1).then_some(0),
                fifo_priority: None,
            },
            (Placement::Spread, Some(rank)) => ProcessPlacement {
                cpu: Some(if rank == 1 { 0 } else { 1 % cores }),
                fifo_priority: fifo(rank),
            },
            (Placement::Spread, None) => ProcessPlacement::default(),
        }
    }
}

/// The real-time priority of the controller; registration gets one less,
/// the feed two less (measured: upstream first made the control path p50
/// 40–51 µs where downstream first made it 35–40 µs, one core, blocking).
pub const FIFO_PRIORITY: u8 = 50;

/// Where one process runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ProcessPlacement {
    /// The CPU it is pinned to.
    pub cpu: Option<usize>,
    /// Its SCHED_FIFO priority.
    pub fifo_priority: Option<u8>,
}

/// Why a placement could not be applied.
#[derive(Debug, thiserror::Error)]
#[error("cannot pin to cpu {cpu}: {source}")]
pub struct PlacementError {
    /// The CPU asked for.
    pub cpu: usize,
    /// The OS error.
    pub source: std::io::Error,
}

/// What a placement came to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Applied {
    /// Pinned to this CPU.
    pub cpu: Option<usize>,
    /// Running under SCHED_FIFO at this priority (absent where not permitted).
    pub fifo_priority: Option<u8>,
}

/// Applies `placement` to the calling thread, so that threads it starts
/// after inherit it. A CPU that cannot be had is an error; SCHED_FIFO that is
/// not permitted (no CAP_SYS_NICE, no RLIMIT_RTPRIO) is not: the process runs
/// at normal priority and says so in what it returns.
pub fn apply(placement: ProcessPlacement) -> Result<Applied, PlacementError> {
    let mut applied = Applied::default();
    if let Some(cpu) = placement.cpu {
        let mut set = rustix::thread::CpuSet::new();
        set.set(cpu);
        rustix::thread::sched_setaffinity(None, &set).map_err(|e| PlacementError {
            cpu,
            source: e.into(),
        })?;
        applied.cpu = Some(cpu);
    }
    if let Some(priority) = placement.fifo_priority {
        use thread_priority::{
            RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
            ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
        };
        if let Ok(value) = ThreadPriorityValue::try_from(priority) {
            let granted = set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(value),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .is_ok();
            applied.fifo_priority = granted.then_some(priority);
        }
    }
    Ok(applied)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_core_puts_the_pipeline_on_the_last_cpu_in_pipeline_order() {
        let p = |name| Placement::OneCore.of(name, 2, WaitMode::Block);
        assert_eq!(
            p("tracker-feed"),
            ProcessPlacement {
                cpu: Some(1),
                fifo_priority: Some(48)
            }
        );
        assert_eq!(
            p("registration"),
            ProcessPlacement {
                cpu: Some(1),
                fifo_priority: Some(49)
            }
        );
        assert_eq!(
            p("controller"),
            ProcessPlacement {
                cpu: Some(1),
                fifo_priority: Some(50)
            }
        );
        assert_eq!(
            p("guidance"),
            ProcessPlacement {
                cpu: Some(0),
                fifo_priority: None
            }
        );
    }

    #[test]
    fn a_spinning_consumer_never_runs_real_time_and_none_places_nothing() {
        let spread = Placement::Spread.of("registration", 2, WaitMode::Spin);
        assert_eq!(
            spread,
            ProcessPlacement {
                cpu: Some(0),
                fifo_priority: None
            }
        );
        let adaptive = Placement::OneCore.of("controller", 2, WaitMode::Adaptive);
        assert_eq!(
            adaptive,
            ProcessPlacement {
                cpu: Some(1),
                fifo_priority: None
            }
        );
        assert_eq!(
            Placement::None.of("controller", 2, WaitMode::Adaptive),
            ProcessPlacement::default()
        );
        assert_eq!(
            Placement::Spread.of("controller", 1, WaitMode::Block).cpu,
            Some(0)
        );
    }
}
