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

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::link::WaitMode;
use shared_types::clock::thread_cpu_ns;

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
    /// The CPUs the pipeline is pinned to on a machine of `cores` CPUs:
    /// the ones a [`KeepAwake`] keeps from idling.
    pub fn pipeline_cpus(self, cores: usize) -> Vec<usize> {
        let mut cpus: Vec<usize> = PIPELINE
            .into_iter()
            .filter_map(|p| self.of(p, cores, WaitMode::Block).cpu)
            .collect();
        cpus.sort_unstable();
        cpus.dedup();
        cpus
    }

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

/// The processes of the pipeline, upstream first.
pub const PIPELINE: [&str; 3] = ["tracker-feed", "registration", "controller"];

/// How the processes of a run wait for input (`--wait` of `guidance run`):
/// one wait for all, or the one measured best for each under the placement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitChoice {
    /// A pipeline process that the placement leaves alone on its CPU waits
    /// adaptively: it spins from just before each due sample, on a sleep an
    /// early sample ends, so it is running when its sample comes (with
    /// `spread` on two CPUs, registration). Every other process blocks,
    /// since spinning on a CPU it shares would hold back its neighbour.
    #[default]
    Auto,
    /// Every process blocks on its event.
    Block,
    /// Every process spins.
    Spin,
    /// Every process waits adaptively.
    Adaptive,
}

impl WaitChoice {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            WaitChoice::Auto => "auto",
            WaitChoice::Block => "block",
            WaitChoice::Spin => "spin",
            WaitChoice::Adaptive => "adaptive",
        }
    }
}

impl Placement {
    /// Whether `process` is of the pipeline and the only one of it pinned
    /// to its CPU on a machine of `cores` CPUs.
    pub fn alone_on_its_cpu(self, process: &str, cores: usize) -> bool {
        let cpu_of = |p: &str| self.of(p, cores, WaitMode::Block).cpu;
        match cpu_of(process) {
            Some(cpu) if PIPELINE.contains(&process) => {
                PIPELINE.iter().filter(|p| cpu_of(p) == Some(cpu)).count() == 1
            }
            _ => false,
        }
    }

    /// How `process` waits under this placement on `cores` CPUs, as `choice`
    /// says.
    pub fn wait_of(self, process: &str, cores: usize, choice: WaitChoice) -> WaitMode {
        match choice {
            WaitChoice::Auto if self.alone_on_its_cpu(process, cores) => WaitMode::Adaptive,
            WaitChoice::Auto | WaitChoice::Block => WaitMode::Block,
            WaitChoice::Spin => WaitMode::Spin,
            WaitChoice::Adaptive => WaitMode::Adaptive,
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

/// What the pipeline's CPUs do while they wait for the next sample
/// (`--pipeline-idle`).
///
/// A vCPU that halts between samples is given back to the host, and the
/// sample that wakes it finds its caches and TLB cold: measured on this
/// project's 2-vCPU machines at 500 Hz, every hop of the control path took
/// about twice as long halted as kept running (docs/decisions/0131-the-pipeline-s-cpu-kept-awake.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PipelineIdle {
    /// A lowest-priority (SCHED_IDLE) thread polls on each pipeline CPU, so
    /// the CPU never halts; any other task preempts it at once. It costs
    /// the CPU's idle time (the bare-metal equivalent is `idle=poll`, or a
    /// PM QoS request of 0 on `/dev/cpu_dma_latency`).
    #[default]
    Poll,
    /// The kernel's idle: the CPU halts between samples.
    Halt,
}

impl PipelineIdle {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            PipelineIdle::Poll => "poll",
            PipelineIdle::Halt => "halt",
        }
    }
}

/// Threads that keep CPUs from idling ([`PipelineIdle::Poll`]), until
/// dropped or [`KeepAwake::finish`]ed.
pub struct KeepAwake {
    stop: Arc<AtomicBool>,
    threads: Vec<(usize, std::thread::JoinHandle<u64>)>,
}

/// What one keep-awake thread came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct KeptAwake {
    /// The CPU it polled on.
    pub cpu: usize,
    /// The CPU time it took (ns): the CPU's idle time while it ran.
    pub cpu_ns: u64,
}

impl KeepAwake {
    /// Starts a SCHED_IDLE poller pinned to each of `cpus` (none for none).
    /// A CPU that cannot be had is an error, told by the thread that tried.
    pub fn start(cpus: &[usize]) -> Result<Self, PlacementError> {
        let stop = Arc::new(AtomicBool::new(false));
        let mut keep = Self {
            stop: stop.clone(),
            threads: Vec::new(),
        };
        for &cpu in cpus {
            let stop = stop.clone();
            let (pinned_tx, pinned_rx) = std::sync::mpsc::channel();
            let thread = std::thread::Builder::new()
                .name(format!("keep-awake-{cpu}"))
                .spawn(move || poll_until(cpu, &stop, &pinned_tx))
                .map_err(|source| PlacementError { cpu, source })?;
            // Pinned (or refused) before the pipeline starts.
            match pinned_rx.recv() {
                Ok(Ok(())) => keep.threads.push((cpu, thread)),
                Ok(Err(e)) => return Err(e),
                Err(_) => {
                    return Err(PlacementError {
                        cpu,
                        source: std::io::Error::other("the keep-awake thread ended at start"),
                    });
                }
            }
        }
        Ok(keep)
    }

    /// Stops the pollers; what each took.
    pub fn finish(mut self) -> Vec<KeptAwake> {
        self.stop_all()
    }

    fn stop_all(&mut self) -> Vec<KeptAwake> {
        self.stop.store(true, Ordering::Relaxed);
        self.threads
            .drain(..)
            .filter_map(|(cpu, t)| t.join().ok().map(|cpu_ns| KeptAwake { cpu, cpu_ns }))
            .collect()
    }
}

impl Drop for KeepAwake {
    fn drop(&mut self) {
        self.stop_all();
    }
}

/// Pins the calling thread to `cpu` at SCHED_IDLE, tells `pinned` how
/// that went, and polls `stop`; the CPU time it took. It polls without a
/// pause hint: a hypervisor takes a run of pauses for a spinning lock and
/// deschedules the vCPU, which is what this thread is there to prevent.
fn poll_until(
    cpu: usize,
    stop: &AtomicBool,
    pinned: &std::sync::mpsc::Sender<Result<(), PlacementError>>,
) -> u64 {
    let placed = apply(ProcessPlacement {
        cpu: Some(cpu),
        fifo_priority: None,
    });
    if let Err(e) = placed {
        let _ = pinned.send(Err(e));
        return 0;
    }
    use thread_priority::{
        NormalThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    // Lowering one's own policy is always permitted.
    let idle = set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
    );
    let _ = pinned.send(Ok(()));
    if idle.is_err() {
        // At normal priority it would take turns with the pipeline's
        // neighbours; better not to poll at all.
        return 0;
    }
    let start = thread_cpu_ns();
    while !stop.load(Ordering::Relaxed) {}
    thread_cpu_ns().saturating_sub(start)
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

pub use shared_types::stats::Applied;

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
    fn the_pipeline_cpus_are_the_ones_its_processes_are_pinned_to() {
        assert_eq!(Placement::OneCore.pipeline_cpus(2), vec![1]);
        assert_eq!(Placement::OneCore.pipeline_cpus(1), vec![0]);
        assert_eq!(Placement::Spread.pipeline_cpus(2), vec![0, 1]);
        assert!(Placement::None.pipeline_cpus(2).is_empty());
    }

    /// The scheduling policy (field 41 of `stat`) and last CPU (field 39)
    /// of this process's thread named `name`.
    fn policy_and_cpu_of(name: &str) -> Option<(u32, usize)> {
        for task in std::fs::read_dir("/proc/self/task").ok()? {
            let dir = task.ok()?.path();
            let comm = std::fs::read_to_string(dir.join("comm")).ok()?;
            if comm.trim() != name {
                continue;
            }
            let stat = std::fs::read_to_string(dir.join("stat")).ok()?;
            // Fields after the command name, which is in parentheses.
            let rest: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
            // `rest[0]` is field 3.
            return Some((rest[41 - 3].parse().ok()?, rest[39 - 3].parse().ok()?));
        }
        None
    }

    #[test]
    fn a_kept_awake_cpu_is_polled_by_an_idle_priority_thread_pinned_to_it_until_finished() {
        let keep = KeepAwake::start(&[0]).expect("cpu 0 exists");
        const SCHED_IDLE: u32 = 5;
        assert_eq!(policy_and_cpu_of("keep-awake-0"), Some((SCHED_IDLE, 0)));
        let kept = keep.finish();
        assert_eq!(kept.len(), 1);
        assert_eq!(kept[0].cpu, 0);
        assert!(kept[0].cpu_ns > 0, "{kept:?}");
        // Joined, the thread has ended; the kernel lets its /proc entry go
        // a moment after the join returns.
        let gone = (0..2000).any(|_| {
            std::thread::sleep(std::time::Duration::from_millis(1));
            policy_and_cpu_of("keep-awake-0").is_none()
        });
        assert!(gone, "the poller ended");
    }

    #[test]
    fn keeping_a_cpu_that_is_not_there_awake_is_an_error_naming_it() {
        let err = KeepAwake::start(&[4095]).err().expect("no cpu 4095");
        assert_eq!(err.cpu, 4095);
        assert!(err.to_string().contains("cpu 4095"), "{err}");
        assert!(
            KeepAwake::start(&[])
                .expect("nothing to keep")
                .finish()
                .is_empty()
        );
    }

    #[test]
    fn auto_spins_ahead_only_where_a_pipeline_process_has_a_cpu_to_itself() {
        let waits = |placement: Placement, cores| {
            PIPELINE.map(|p| placement.wait_of(p, cores, WaitChoice::Auto))
        };
        use WaitMode::{Adaptive, Block};
        // Spread on two CPUs: registration alone on CPU 0, the feed and the
        // controller share CPU 1.
        assert_eq!(waits(Placement::Spread, 2), [Block, Adaptive, Block]);
        // One CPU for all, or none pinned: nobody spins.
        assert_eq!(waits(Placement::Spread, 1), [Block, Block, Block]);
        assert_eq!(waits(Placement::OneCore, 2), [Block, Block, Block]);
        assert_eq!(waits(Placement::None, 2), [Block, Block, Block]);
        // The launcher and the bridges are not of the pipeline.
        assert!(!Placement::OneCore.alone_on_its_cpu("igtl-bridge", 2));
        assert_eq!(
            Placement::Spread.wait_of("igtl-bridge", 2, WaitChoice::Auto),
            Block
        );
        // An explicit choice is every process's.
        for p in PIPELINE {
            assert_eq!(Placement::Spread.wait_of(p, 2, WaitChoice::Block), Block);
            assert_eq!(
                Placement::OneCore.wait_of(p, 2, WaitChoice::Adaptive),
                Adaptive
            );
        }
        // The spinning registration runs at normal priority, the blocking
        // controller under SCHED_FIFO.
        let wait = Placement::Spread.wait_of("registration", 2, WaitChoice::Auto);
        assert_eq!(
            Placement::Spread.of("registration", 2, wait).fifo_priority,
            None
        );
        assert!(
            Placement::Spread
                .of("controller", 2, Block)
                .fifo_priority
                .is_some()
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
