//! `guidance bench` (the driver) and `guidance bench-stage` (one stage as a
//! process, started by the driver).

use shared_types::process::Process;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::roles::{self, IDLE, IoxStage, Role, RunShape, SocketLink};
use crate::stage::{self, FeedPlan, ROUND_TRIP};
use crate::summary::{FloorResult, RUN_HOPS, RunLabel, RunResult, table};
use crate::transports::{ChannelInputs, Endpoints, Transport, channel};
use crate::{Setup, plot, raw};
use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::prelude::ipc;
use shared_types::process_stats::ProcessStats;
use shared_types::stats::Latency;
use shared_types::wire::{JointSetpoint, MarkerSample, PoseEstimate};
use transport::link::Waiter;
use transport::placement::{self, KeepAwake, PipelineIdle, Placement, ProcessPlacement};
use transport::services::{Events, RemoveOnDrop, Services, WaitMode, stop_requested};

/// Rates the sustained-rate search tries, in order, until one is not held.
const SEARCH_LADDER_HZ: [f64; 7] = [
    1_000.0, 2_000.0, 5_000.0, 10_000.0, 20_000.0, 50_000.0, 100_000.0,
];

fn wait_name(w: WaitMode) -> &'static str {
    w.name()
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Transports to compare.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = Transport::ALL)]
    transports: Vec<Transport>,
    /// Wait strategies to compare.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [WaitMode::Block, WaitMode::Spin, WaitMode::Adaptive])]
    wait: Vec<WaitMode>,
    /// Where the stages run, to compare: `none`, `one-core` (the pipeline on
    /// one CPU, SCHED_FIFO in pipeline order where permitted), `spread`
    /// (registration on CPU 0, controller and feed on CPU 1).
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [Placement::None])]
    placement: Vec<Placement>,
    /// What a placement's pinned CPUs do between samples, as `guidance run
    /// --pipeline-idle`: polled by a lowest-priority thread (`poll`) or
    /// halted (`halt`). No effect with `--placement none`.
    #[arg(long, value_enum, default_value_t = PipelineIdle::Poll)]
    pipeline_idle: PipelineIdle,
    /// Marker samples per second.
    #[arg(long, default_value_t = 1000.0, allow_negative_numbers = true)]
    rate: f64,
    /// Seconds of load per transport and strategy (and per step of the sustained-rate search).
    #[arg(long, default_value_t = 5.0, allow_negative_numbers = true)]
    duration: f64,
    /// Split each transport's load into this many rounds, taken in turn with
    /// the others', so that a machine that gets noisier during the run
    /// weighs on every transport alike.
    #[arg(long, default_value_t = 3)]
    rounds: u32,
    /// Markers per sample (3–16).
    #[arg(long, default_value_t = 4)]
    markers: usize,
    /// Extra subscribers of the markers (a recorder, a monitor), to show what
    /// fan-out costs; a list (`0,3`) runs each count side by side.
    #[arg(long, value_delimiter = ',', default_values_t = [0usize])]
    subscribers: Vec<usize>,
    /// Ask for no real-time priority (neither for the feed nor, with a
    /// placement, the stages).
    #[arg(long)]
    no_realtime: bool,
    /// Round trips per floor measurement.
    #[arg(long, default_value_t = 10_000)]
    floor_rounds: u64,
    /// Skip the sustained-rate search.
    #[arg(long)]
    no_search: bool,
    /// The rates the sustained-rate search tries, in order, until one is not held (Hz).
    #[arg(long, value_delimiter = ',', default_values_t = SEARCH_LADDER_HZ)]
    search_rates: Vec<f64>,
    /// Keep the distributions, the plot, the JSON and the stage logs here
    /// (default: a new directory under the system's temp dir).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the JSON on stdout (the table then goes to stderr).
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args)]
pub struct StageArgs {
    #[arg(long, value_enum)]
    role: Role,
    #[arg(long, value_enum)]
    transport: Transport,
    #[arg(long, value_enum)]
    wait: WaitMode,
    #[arg(long)]
    prefix: String,
    #[arg(long)]
    socket_dir: PathBuf,
    #[arg(long)]
    tcp_port_base: u16,
    #[arg(long)]
    rate: f64,
    #[arg(long)]
    duration: f64,
    #[arg(long)]
    markers: usize,
    #[arg(long, default_value_t = 0)]
    subscribers: usize,
    #[arg(long)]
    cpu: Option<usize>,
    #[arg(long)]
    fifo_priority: Option<u8>,
    #[arg(long)]
    stats: PathBuf,
}

/// `guidance bench-stage`: one stage, as a process.
pub fn stage_process(args: &StageArgs) -> Result<()> {
    let placed = placement::apply(ProcessPlacement {
        cpu: args.cpu,
        fifo_priority: args.fifo_priority,
    })?;
    let setup = Setup::new(args.markers)?;
    let endpoints = Endpoints {
        services: Services::new(&args.prefix),
        socket_dir: args.socket_dir.clone(),
        tcp_port_base: args.tcp_port_base,
    };
    let shape = RunShape {
        plan: FeedPlan {
            rate_hz: args.rate,
            duration_s: args.duration,
        },
        extra_subscribers: args.subscribers,
    };
    let name = args.role.name();
    let (wait, blocking) = (args.wait, args.transport.blocking_wait());
    let mut stats = match args.transport {
        _ if args.role == Role::RawEcho => {
            let mut stats = ProcessStats::new(Process::RawEcho);
            stats.published = raw::echo(&endpoints.services)?;
            stats
        }
        Transport::Iceoryx2Socket | Transport::Iceoryx2Listener => roles::run(
            IoxStage::<ipc::Service>::new(&endpoints, name, wait, blocking)?,
            args.role,
            &setup,
            shape,
        )?,
        Transport::Iceoryx2 => roles::run(
            IoxStage::<Events>::new(&endpoints, name, wait, blocking)?,
            args.role,
            &setup,
            shape,
        )?,
        Transport::Uds => roles::run(SocketLink::uds(&endpoints, wait), args.role, &setup, shape)?,
        Transport::Tcp => roles::run(SocketLink::tcp(&endpoints, wait), args.role, &setup, shape)?,
        Transport::Crossbeam => {
            bail!("crossbeam connects threads of one process, not stage processes")
        }
    };
    stats.placement = Some(placed);
    stats
        .write(&args.stats)
        .with_context(|| format!("write {}", args.stats.display()))
}

/// How the stages of one run wait and where they run.
#[derive(Debug, Clone, Copy)]
struct Layout {
    wait: WaitMode,
    placement: Placement,
    realtime: bool,
    cores: usize,
}

impl Layout {
    fn new(wait: WaitMode, placement: Placement, cores: usize, realtime: bool) -> Self {
        Self {
            wait,
            placement,
            realtime,
            cores,
        }
    }

    /// Whether this wait and placement make sense together: spinning stages
    /// on one core would only take turns by the scheduler's time slice.
    fn runs(&self) -> bool {
        !(self.wait == WaitMode::Spin && self.placement == Placement::OneCore)
    }

    /// Spins only as many consuming stages as there are cores; the feed
    /// sleeps between samples, so it shares a core.
    fn wait_of(&self, role: Role) -> WaitMode {
        let rank = match role {
            Role::Registration | Role::Echo => 0,
            Role::Controller => 1,
            Role::Feed | Role::Monitor | Role::RawEcho => return WaitMode::Block,
        };
        match self.wait {
            WaitMode::Spin if rank >= self.cores => WaitMode::Block,
            w => w,
        }
    }

    fn spinning(&self) -> Vec<String> {
        [Role::Registration, Role::Controller]
            .into_iter()
            .filter(|r| self.wait_of(*r) == WaitMode::Spin)
            .map(|r| r.name().to_string())
            .collect()
    }

    /// Where `role` runs: its placement's CPU, and SCHED_FIFO where asked
    /// for. The feed is a sensor that sleeps between frames: it runs under
    /// SCHED_FIFO in every placement (unless `--no-realtime`), so its
    /// wake-ups preempt a spinning stage on its core.
    fn of(&self, role: Role) -> ProcessPlacement {
        let mut p = self
            .placement
            .of(role.name(), self.cores, self.wait_of(role));
        if role == Role::Feed && self.placement == Placement::None {
            p.fifo_priority = Some(placement::FIFO_PRIORITY);
        }
        if !self.realtime {
            p.fifo_priority = None;
        }
        p
    }
}

/// The driver's state: where runs go and how many have been.
struct Driver<'a> {
    args: &'a BenchArgs,
    out: PathBuf,
    setup: Setup,
    runs_started: u32,
    cores: usize,
    /// Extra subscribers of the markers in the current run.
    extra: usize,
    /// Every run's prefix: what iceoryx2 left of each is removed when the
    /// driver goes, however the benchmark ends.
    prefixes: Vec<RemoveOnDrop>,
}

/// Five free consecutive TCP ports on loopback.
fn free_port_base() -> Result<u16> {
    for attempt in 0..200u32 {
        let base = 20_000 + ((std::process::id() * 31 + attempt * 97) % 40_000) as u16;
        let all_free = (0..5).all(|i| std::net::TcpListener::bind(("127.0.0.1", base + i)).is_ok());
        if all_free {
            return Ok(base);
        }
    }
    bail!("no five consecutive free TCP ports on 127.0.0.1")
}

struct Stage {
    role: Role,
    child: Child,
    stats: PathBuf,
    log: PathBuf,
}

impl Driver<'_> {
    fn endpoints(&mut self) -> Result<Endpoints> {
        self.runs_started += 1;
        let n = self.runs_started;
        let socket_dir = std::env::temp_dir().join(format!("nb-bench-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&socket_dir)
            .with_context(|| format!("create {}", socket_dir.display()))?;
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&socket_dir, std::fs::Permissions::from_mode(0o700))?;
        let services = Services::new(&format!("nb-bench-{}-{n}", std::process::id()));
        self.prefixes.push(RemoveOnDrop(services.clone()));
        Ok(Endpoints {
            services,
            socket_dir,
            tcp_port_base: free_port_base()?,
        })
    }

    fn spawn(
        &self,
        role: Role,
        transport: Transport,
        endpoints: &Endpoints,
        layout: &Layout,
        plan: FeedPlan,
        tag: &str,
    ) -> Result<Stage> {
        let stats = self.out.join(format!("{tag}.{}.stats.json", role.name()));
        let log = self.out.join(format!("{tag}.{}.log", role.name()));
        let exe = std::env::current_exe().context("cannot find the guidance executable")?;
        let mut cmd = Command::new(exe);
        cmd.arg("bench-stage")
            .args(["--role", role_arg(role)])
            .args(["--transport", transport.name()])
            .args(["--wait", wait_name(layout.wait_of(role))])
            .args(["--prefix", endpoints.services.prefix()])
            .arg("--socket-dir")
            .arg(&endpoints.socket_dir)
            .args(["--tcp-port-base", &endpoints.tcp_port_base.to_string()])
            .args(["--rate", &plan.rate_hz.to_string()])
            .args(["--duration", &plan.duration_s.to_string()])
            .args(["--markers", &self.args.markers.to_string()])
            .args(["--subscribers", &self.extra.to_string()])
            .arg("--stats")
            .arg(&stats)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(
                std::fs::File::create(&log).with_context(|| format!("create {}", log.display()))?,
            );
        let placed = layout.of(role);
        if let Some(cpu) = placed.cpu {
            cmd.args(["--cpu", &cpu.to_string()]);
        }
        if let Some(priority) = placed.fifo_priority {
            cmd.args(["--fifo-priority", &priority.to_string()]);
        }
        let _ = std::fs::remove_file(&stats);
        let child = cmd
            .spawn()
            .with_context(|| format!("start the {} stage", role.name()))?;
        Ok(Stage {
            role,
            child,
            stats,
            log,
        })
    }

    /// Waits for every stage; kills them all if one fails or the deadline passes.
    fn finish(stages: Vec<Stage>, deadline: Instant) -> Result<Vec<ProcessStats>> {
        let mut stages = stages;
        let mut failure: Option<String> = None;
        let mut done = vec![false; stages.len()];
        while failure.is_none() && done.iter().any(|d| !d) {
            for (i, s) in stages.iter_mut().enumerate() {
                if done[i] {
                    continue;
                }
                if let Some(status) = s.child.try_wait()? {
                    done[i] = true;
                    if !status.success() {
                        let log = std::fs::read_to_string(&s.log).unwrap_or_default();
                        failure = Some(format!(
                            "the {} stage failed ({status}):\n{log}",
                            s.role.name()
                        ));
                    }
                }
            }
            if Instant::now() > deadline {
                failure = Some("the stages did not finish in time".into());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        if let Some(f) = failure {
            for s in &mut stages {
                let _ = s.child.kill();
                let _ = s.child.wait();
            }
            bail!(f);
        }
        stages
            .iter()
            .map(|s| {
                ProcessStats::read(&s.stats).map_err(|e| anyhow!("{} stage: {e}", s.role.name()))
            })
            .collect()
    }

    /// One run of the pipeline over `transport`, waiting and placed as
    /// `layout` says, at `rate_hz`.
    fn run(
        &mut self,
        transport: Transport,
        layout: Layout,
        rate_hz: f64,
        duration_s: f64,
    ) -> Result<RunResult> {
        let plan = FeedPlan {
            rate_hz,
            duration_s,
        };
        let label = RunLabel {
            transport: transport.name().into(),
            wait: wait_name(layout.wait).into(),
            rate_hz,
            spinning: layout.spinning(),
            placement: layout.placement.name().into(),
        };
        // Kept awake for the run, as `guidance run` keeps its pipeline's CPU.
        let _awake = match self.args.pipeline_idle {
            PipelineIdle::Poll => Some(KeepAwake::start(
                &layout.placement.pipeline_cpus(self.cores),
            )?),
            PipelineIdle::Halt => None,
        };
        let (feed, registration, controller, monitors) = if transport.between_processes() {
            let endpoints = self.endpoints()?;
            let tag = format!(
                "{}-{}-{}-{}hz-{}",
                transport.name(),
                wait_name(layout.wait),
                layout.placement.name(),
                rate_hz,
                self.runs_started
            );
            let mut stages = vec![
                self.spawn(Role::Controller, transport, &endpoints, &layout, plan, &tag)?,
                self.spawn(
                    Role::Registration,
                    transport,
                    &endpoints,
                    &layout,
                    plan,
                    &tag,
                )?,
            ];
            for k in 0..self.extra {
                stages.push(self.spawn(
                    Role::Monitor,
                    transport,
                    &endpoints,
                    &layout,
                    plan,
                    &format!("{tag}-{k}"),
                )?);
            }
            stages.push(self.spawn(Role::Feed, transport, &endpoints, &layout, plan, &tag)?);
            let deadline = Instant::now() + Duration::from_secs_f64(duration_s + 60.0);
            let mut all = Self::finish(stages, deadline)?;
            let feed = all.pop().context("feed stats")?;
            let monitors = all.split_off(2);
            let registration = all.pop().context("registration stats")?;
            let controller = all.pop().context("controller stats")?;
            let _ = std::fs::remove_dir_all(&endpoints.socket_dir);
            (feed, registration, controller, monitors)
        } else {
            self.threads(&layout, plan)?
        };
        let result = RunResult::merge(label, &feed, &registration, &controller, &monitors);
        Ok(result)
    }

    /// The crossbeam run: the same stages as threads of this process.
    fn threads(
        &self,
        layout: &Layout,
        plan: FeedPlan,
    ) -> Result<(ProcessStats, ProcessStats, ProcessStats, Vec<ProcessStats>)> {
        let (markers_tx, mut markers_rx) = channel::<MarkerSample>(1 + self.extra);
        let (poses_tx, mut poses_rx) = channel::<PoseEstimate>(1);
        let (setpoints_tx, _) = channel::<JointSetpoint>(0);
        let registration_rx = markers_rx.remove(0);
        let controller_rx = poses_rx.remove(0);
        let setup = &self.setup;
        let l = *layout;
        let waker = move |source: &dyn Fn(&mut ChannelInputs), role: Role| {
            let mut inputs = ChannelInputs::default();
            source(&mut inputs);
            Waiter::new(inputs, l.wait_of(role), stop_requested)
        };
        std::thread::scope(|s| -> Result<_> {
            let place = move |role: Role| -> Result<placement::Applied> {
                Ok(placement::apply(l.of(role))?)
            };
            let ctl = s.spawn(move || -> Result<ProcessStats> {
                place(Role::Controller)?;
                let (mut rx, mut tx) = (controller_rx, setpoints_tx);
                let mut wake = waker(&|i| i.watch(&rx), Role::Controller);
                Ok(roles::controller(&mut rx, &mut tx, &mut wake, setup)?)
            });
            let reg = s.spawn(move || -> Result<ProcessStats> {
                place(Role::Registration)?;
                let (mut rx, mut tx) = (registration_rx, poses_tx);
                let mut wake = waker(&|i| i.watch(&rx), Role::Registration);
                Ok(roles::registration(&mut rx, &mut tx, &mut wake, setup)?)
            });
            let monitors: Vec<_> = markers_rx
                .into_iter()
                .map(|mut rx| {
                    s.spawn(move || -> Result<ProcessStats> {
                        let mut wake = waker(&|i| i.watch(&rx), Role::Monitor);
                        Ok(stage::monitor(&mut rx, &mut wake, IDLE)?)
                    })
                })
                .collect();
            let feed = s.spawn(move || -> Result<ProcessStats> {
                let placed = place(Role::Feed)?;
                let mut tx = markers_tx;
                let mut stats = stage::feed(&mut tx, &setup.samples, plan)?;
                stats.placement = Some(placed);
                Ok(stats)
            });
            let join = |h: std::thread::ScopedJoinHandle<'_, Result<ProcessStats>>| {
                h.join().map_err(|_| anyhow!("a stage thread panicked"))?
            };
            let feed = join(feed)?;
            let registration = join(reg)?;
            let controller = join(ctl)?;
            let monitors = monitors.into_iter().map(join).collect::<Result<Vec<_>>>()?;
            Ok((feed, registration, controller, monitors))
        })
    }

    /// The floor: round trips of the feed's payload over `transport`,
    /// waiting as `wait` says (block or spin).
    fn floor(&mut self, transport: Transport, wait: WaitMode) -> Result<FloorResult> {
        let layout = Layout::new(wait, Placement::None, self.cores, false);
        let payload = self.setup.samples[0];
        let rounds = self.args.floor_rounds;
        let pinger_wait = layout.wait_of(Role::Controller);
        let histogram = if transport.between_processes() {
            let endpoints = self.endpoints()?;
            let plan = FeedPlan {
                rate_hz: 1.0,
                duration_s: 0.0,
            };
            let tag = format!("floor-{}-{}", transport.name(), wait_name(wait));
            let echo = self.spawn(Role::Echo, transport, &endpoints, &layout, plan, &tag)?;
            let blocking = transport.blocking_wait();
            let measured = match transport {
                Transport::Iceoryx2Socket | Transport::Iceoryx2Listener => roles::ping(
                    IoxStage::<ipc::Service>::new(&endpoints, "pinger", pinger_wait, blocking)?,
                    payload,
                    rounds,
                ),
                Transport::Iceoryx2 => roles::ping(
                    IoxStage::<Events>::new(&endpoints, "pinger", pinger_wait, blocking)?,
                    payload,
                    rounds,
                ),
                Transport::Uds => {
                    roles::ping(SocketLink::uds(&endpoints, pinger_wait), payload, rounds)
                }
                Transport::Tcp => {
                    roles::ping(SocketLink::tcp(&endpoints, pinger_wait), payload, rounds)
                }
                Transport::Crossbeam => bail!("crossbeam has no stage processes"),
            };
            let deadline = Instant::now() + Duration::from_secs(30);
            let finished = Self::finish(vec![echo], deadline);
            let _ = std::fs::remove_dir_all(&endpoints.socket_dir);
            let histogram = measured?;
            finished?;
            histogram
        } else {
            let (ping_tx, mut ping_rx) = channel::<MarkerSample>(1);
            let (pong_tx, mut pong_rx) = channel::<MarkerSample>(1);
            let (echo_rx, mut pinger_rx) = (ping_rx.remove(0), pong_rx.remove(0));
            let echo_wait = layout.wait_of(Role::Echo);
            std::thread::scope(|s| -> Result<Latency> {
                let echo = s.spawn(move || {
                    let (mut rx, mut tx) = (echo_rx, pong_tx);
                    let mut inputs = ChannelInputs::default();
                    inputs.watch(&rx);
                    let mut wake = Waiter::new(inputs, echo_wait, stop_requested);
                    stage::echo(&mut rx, &mut tx, &mut wake, IDLE)
                });
                let mut tx = ping_tx;
                let mut inputs = ChannelInputs::default();
                inputs.watch(&pinger_rx);
                let mut wake = Waiter::new(inputs, pinger_wait, stop_requested);
                let measured = stage::ping(
                    &mut tx,
                    &mut pinger_rx,
                    &mut wake,
                    payload,
                    rounds,
                    rounds / 10,
                );
                drop(tx);
                echo.join().map_err(|_| anyhow!("echo thread panicked"))??;
                Ok(measured?)
            })?
        };
        Ok(FloorResult::new(
            transport.name(),
            wait_name(wait),
            histogram,
        ))
    }

    /// The minimal iceoryx2 ping-pong (busy-polling, no wrappers of ours),
    /// measured beside the project's own floor.
    fn raw_floor(&mut self) -> Result<FloorResult> {
        let layout = Layout::new(WaitMode::Spin, Placement::None, self.cores, false);
        let endpoints = self.endpoints()?;
        let plan = FeedPlan {
            rate_hz: 1.0,
            duration_s: 0.0,
        };
        let echo = self.spawn(
            Role::RawEcho,
            Transport::Iceoryx2,
            &endpoints,
            &layout,
            plan,
            "floor-iceoryx2-raw-spin",
        )?;
        let rounds = self.args.floor_rounds;
        let measured = raw::ping(
            &endpoints.services,
            self.setup.samples[0],
            rounds,
            rounds / 10,
        );
        let finished = Self::finish(vec![echo], Instant::now() + Duration::from_secs(30));
        let _ = std::fs::remove_dir_all(&endpoints.socket_dir);
        let histogram = measured?;
        finished?;
        Ok(FloorResult::new("iceoryx2-raw", "spin", histogram))
    }
}

fn role_arg(role: Role) -> &'static str {
    match role {
        Role::Feed => "feed",
        Role::Registration => "registration",
        Role::Controller => "controller",
        Role::Monitor => "monitor",
        Role::Echo => "echo",
        Role::RawEcho => "raw-echo",
    }
}

fn write_distribution(path: &Path, latency: &Latency) -> Result<()> {
    std::fs::write(path, latency.percentile_distribution())
        .with_context(|| format!("write {}", path.display()))
}

/// `guidance bench`: the flags checked, the floors measured, the loads run
/// round by round, the sustained rate searched, then the files and the
/// table.
pub fn bench(args: &BenchArgs) -> Result<()> {
    check(args)?;
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let realtime = !args.no_realtime;
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("needle-bridge-bench-{}", std::process::id())),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("create {}", out.display()))?;
    let mut driver = Driver {
        args,
        out: out.clone(),
        setup: Setup::new(args.markers)?,
        runs_started: 0,
        cores,
        extra: 0,
        prefixes: Vec::new(),
    };
    let notes = spin_notes(args, cores, realtime);
    let plan = Plan::of(args, cores, realtime);
    let progress = progress_bar(args, &plan);
    let floors = plan.measure_floors(&mut driver, &progress)?;
    let runs = plan.run_loads(&mut driver, &progress)?;
    let (sustained, search_runs) = search_sustained(&mut driver, cores, realtime, &progress)?;
    progress.finish_and_clear();

    let plot_path = write_files(args, &out, &runs, &floors)?;
    let report = serde_json::json!({
        "machine": { "cores": cores },
        "rate_hz": args.rate,
        "duration_s": args.duration,
        "rounds": args.rounds.max(1),
        "markers": args.markers,
        "subscribers": args.subscribers,
        "placements": args.placement.iter().map(|p| p.name()).collect::<Vec<_>>(),
        "pipeline_idle": args.pipeline_idle.name(),
        "runs": runs,
        "floor": floors,
        "sustained_hz": sustained,
        "sustained_runs": search_runs,
        "notes": notes,
        "files": { "dir": out, "plot": plot_path },
    });
    let json_text = serde_json::to_string_pretty(&report)?;
    std::fs::write(out.join("bench.json"), &json_text)
        .with_context(|| format!("write {}", out.join("bench.json").display()))?;
    let text = summary_text(&runs, &floors, &sustained, &notes, &out);
    if args.json {
        eprint!("{text}");
        println!("{json_text}");
    } else {
        print!("{text}");
    }
    Ok(())
}

/// Every flag checked before the output directory is made: a refused run
/// leaves nothing behind.
fn check(args: &BenchArgs) -> Result<()> {
    if !(args.rate.is_finite() && args.rate > 0.0 && args.rate <= 100_000.0) {
        bail!("--rate {}: a rate lies in (0, 100000] Hz", args.rate);
    }
    if !(shared_types::MIN_MARKERS..=shared_types::MAX_MARKERS).contains(&args.markers) {
        bail!(
            "--markers {}: a marker sample holds 3 to {} markers",
            args.markers,
            shared_types::MAX_MARKERS
        );
    }
    if !(args.duration.is_finite() && args.duration > 0.0) {
        bail!("--duration {}: must be > 0 s", args.duration);
    }
    if let Some(k) = args
        .subscribers
        .iter()
        .find(|k| **k + 1 > transport::services::MAX_SUBSCRIBERS)
    {
        bail!(
            "--subscribers {k}: the markers service admits {} subscribers, registration's included",
            transport::services::MAX_SUBSCRIBERS
        );
    }
    if let Some(bad) = args
        .search_rates
        .iter()
        .find(|r| !(r.is_finite() && **r > 0.0 && **r <= 100_000.0))
    {
        bail!("--search-rates: {bad} Hz is not in (0, 100000]");
    }
    Ok(())
}

/// What spinning costs on this machine's cores, said in the table.
fn spin_notes(args: &BenchArgs, cores: usize, realtime: bool) -> Vec<String> {
    let mut notes: Vec<String> = Vec::new();
    if args.wait.contains(&WaitMode::Spin) {
        let spinning = Layout::new(WaitMode::Spin, Placement::None, cores, realtime).spinning();
        notes.push(format!(
            "{cores} cores: spin mode busy-polls {} ({} of 2 consuming stages); the feed sleeps between samples and shares a core{}",
            spinning.join(" and "),
            spinning.len(),
            if realtime { ", at real-time priority where permitted" } else { "" }
        ));
        if spinning.len() < 2 {
            notes.push(
                "fewer cores than spinning stages: the controller blocks in spin mode".into(),
            );
        }
        if args.placement.contains(&Placement::OneCore) {
            notes.push("spin with one-core is not run: two spinning stages on one core only take turns by the scheduler's time slice".into());
        }
    }
    notes
}

/// What a benchmark run measures, in order.
struct Plan<'a> {
    args: &'a BenchArgs,
    /// Every transport blocking and spinning (a ping-pong is no periodic
    /// stream, so the adaptive wait's floor is the blocking one).
    floor_combos: Vec<(Transport, WaitMode)>,
    /// The minimal iceoryx2 ping-pong beside them.
    raw_floor: bool,
    /// Each transport in each layout with each count of extra subscribers.
    loads: Vec<(Transport, Layout, usize)>,
}

impl<'a> Plan<'a> {
    fn of(args: &'a BenchArgs, cores: usize, realtime: bool) -> Self {
        let floor_combos = args
            .transports
            .iter()
            .flat_map(|t| {
                [WaitMode::Block, WaitMode::Spin]
                    .into_iter()
                    .filter(|w| {
                        args.wait.contains(w)
                            || (*w == WaitMode::Block && args.wait.contains(&WaitMode::Adaptive))
                    })
                    .map(move |w| (*t, w))
            })
            .collect();
        let layouts: Vec<Layout> = args
            .wait
            .iter()
            .flat_map(|w| {
                args.placement
                    .iter()
                    .map(move |p| Layout::new(*w, *p, cores, realtime))
            })
            .filter(Layout::runs)
            .collect();
        let loads = args
            .transports
            .iter()
            .flat_map(|&t| {
                layouts
                    .iter()
                    .flat_map(move |&l| args.subscribers.iter().map(move |k| (t, l, *k)))
            })
            .collect();
        Self {
            args,
            floor_combos,
            raw_floor: args.transports.contains(&Transport::Iceoryx2)
                && args.wait.contains(&WaitMode::Spin),
            loads,
        }
    }

    /// The steps of the whole run, for the progress bar (the sustained-rate
    /// search's at most).
    fn steps(&self) -> u64 {
        let args = self.args;
        let search_steps = if args.no_search {
            0
        } else {
            args.transports.len() * args.search_rates.len()
        };
        (self.floor_combos.len()
            + usize::from(self.raw_floor)
            + self.loads.len() * args.rounds.max(1) as usize
            + search_steps) as u64
    }

    fn measure_floors(
        &self,
        driver: &mut Driver<'_>,
        progress: &indicatif::ProgressBar,
    ) -> Result<Vec<FloorResult>> {
        let mut floors = Vec::new();
        for &(transport, wait) in &self.floor_combos {
            progress.set_message(format!("floor {} {}", transport.name(), wait_name(wait)));
            floors.push(driver.floor(transport, wait)?);
            progress.inc(1);
        }
        if self.raw_floor {
            progress.set_message("floor iceoryx2-raw spin");
            floors.push(driver.raw_floor()?);
            progress.inc(1);
        }
        Ok(floors)
    }

    /// Every load, `--rounds` times interleaved, each round's result merged
    /// into the load's.
    fn run_loads(
        &self,
        driver: &mut Driver<'_>,
        progress: &indicatif::ProgressBar,
    ) -> Result<Vec<RunResult>> {
        let args = self.args;
        let rounds = args.rounds.max(1);
        let mut runs: Vec<RunResult> = Vec::new();
        for round in 0..rounds {
            for (i, &(transport, layout, extra)) in self.loads.iter().enumerate() {
                progress.set_message(format!(
                    "{} {} {} at {} Hz, {extra} extra subscribers, round {}/{rounds}",
                    transport.name(),
                    wait_name(layout.wait),
                    layout.placement.name(),
                    args.rate,
                    round + 1
                ));
                driver.extra = extra;
                let r = driver.run(
                    transport,
                    layout,
                    args.rate,
                    args.duration / f64::from(rounds),
                )?;
                match runs.get_mut(i) {
                    Some(merged) => merged.absorb(&r),
                    None => runs.push(r),
                }
                progress.inc(1);
            }
        }
        Ok(runs)
    }
}

fn progress_bar(args: &BenchArgs, plan: &Plan<'_>) -> indicatif::ProgressBar {
    let progress = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(plan.steps())
    };
    progress.set_style(
        indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    progress
}

/// The highest of `--search-rates` each transport holds blocking (zero
/// lost, the feed on schedule), and every search run.
fn search_sustained(
    driver: &mut Driver<'_>,
    cores: usize,
    realtime: bool,
    progress: &indicatif::ProgressBar,
) -> Result<(
    serde_json::Map<String, serde_json::Value>,
    Vec<serde_json::Value>,
)> {
    let args = driver.args;
    let mut sustained = serde_json::Map::new();
    let mut search_runs = Vec::new();
    if args.no_search {
        return Ok((sustained, search_runs));
    }
    for &transport in &args.transports {
        let mut held = 0.0;
        driver.extra = 0;
        for (i, &rate) in args.search_rates.iter().enumerate() {
            progress.set_message(format!(
                "sustained rate: {} block at {rate} Hz",
                transport.name()
            ));
            let r = driver.run(
                transport,
                Layout::new(WaitMode::Block, Placement::None, cores, realtime),
                rate,
                args.duration,
            )?;
            progress.inc(1);
            let ok = r.held();
            search_runs.push(serde_json::json!({
                "transport": transport.name(), "rate_hz": rate, "held": ok, "lost": r.lost,
                "superseded": r.superseded, "achieved_hz": r.achieved_hz,
                "acquired_to_setpoint": r.control_path(),
            }));
            if !ok {
                progress.inc((args.search_rates.len() - i - 1) as u64);
                break;
            }
            held = rate;
        }
        sustained.insert(transport.name().into(), serde_json::json!(held));
    }
    Ok((sustained, search_runs))
}

/// Each run's and floor's distributions and the two plots into `out`; the
/// control path plot's path.
fn write_files(
    args: &BenchArgs,
    out: &Path,
    runs: &[RunResult],
    floors: &[FloorResult],
) -> Result<PathBuf> {
    for r in runs {
        for hop in RUN_HOPS {
            write_distribution(
                &out.join(format!(
                    "{}-{}{}{}.{hop}.hdr.txt",
                    r.transport,
                    r.wait,
                    match r.placement.as_str() {
                        "none" => String::new(),
                        p => format!("-{p}"),
                    },
                    match r.extra_subscribers {
                        0 => String::new(),
                        k => format!("-k{k}"),
                    }
                )),
                &r.histograms[hop],
            )?;
        }
    }
    for f in floors {
        write_distribution(
            &out.join(format!("{}-{}.{ROUND_TRIP}.hdr.txt", f.transport, f.wait)),
            &f.histogram,
        )?;
    }
    let curves: Vec<(String, &Latency)> = runs
        .iter()
        .map(|r| {
            (
                match (r.placement.as_str(), r.extra_subscribers) {
                    ("none", 0) => format!("{} {}", r.transport, r.wait),
                    (p, 0) => format!("{} {} {p}", r.transport, r.wait),
                    ("none", k) => format!("{} {} +{k} subscribers", r.transport, r.wait),
                    (p, k) => format!("{} {} {p} +{k} subscribers", r.transport, r.wait),
                },
                &r.histograms[shared_types::stats::hop::ACQUIRED_TO_SETPOINT],
            )
        })
        .collect();
    let plot_path = out.join("control_path.svg");
    plot::percentile_plot(
        &plot_path,
        &format!(
            "control path (acquired → setpoint) at {} Hz, {} s per run",
            args.rate, args.duration
        ),
        &curves,
    )
    .map_err(|e| anyhow!(e))?;
    let floor_curves: Vec<(String, &Latency)> = floors
        .iter()
        .map(|f| (format!("{} {}", f.transport, f.wait), &f.histogram))
        .collect();
    plot::percentile_plot(
        &out.join("floor.svg"),
        "transport floor: round trip of one payload",
        &floor_curves,
    )
    .map_err(|e| anyhow!(e))?;
    Ok(plot_path)
}

/// `guidance plot-sweep`: draws a sweep's panels.
#[derive(clap::Args)]
pub struct PlotSweepArgs {
    /// The sweep's panels (JSON, as `scripts/control-path-sweep --plot`
    /// writes them).
    input: PathBuf,
    /// The SVG to write.
    output: PathBuf,
}

/// Reads the panels of `args.input` and draws them to `args.output`.
pub fn plot_sweep(args: &PlotSweepArgs) -> Result<()> {
    let input = args.input.display();
    let text = std::fs::read_to_string(&args.input).with_context(|| format!("read {input}"))?;
    let plot: plot::SweepPlot =
        serde_json::from_str(&text).with_context(|| format!("{input}: not a sweep's panels"))?;
    plot::sweep_plot(&args.output, &plot).map_err(|e| anyhow!(e))
}

/// The table, the sustained rates and the notes, as printed.
fn summary_text(
    runs: &[RunResult],
    floors: &[FloorResult],
    sustained: &serde_json::Map<String, serde_json::Value>,
    notes: &[String],
    out: &Path,
) -> String {
    let mut text = table(runs, floors);
    if !sustained.is_empty() {
        text.push_str("\nsustained rate (block, zero lost, feed on schedule):");
        for (t, hz) in sustained {
            text.push_str(&format!(" {t} {hz} Hz;"));
        }
        text.push('\n');
    }
    for n in notes {
        text.push_str(&format!("note: {n}\n"));
    }
    text.push_str(&format!(
        "distributions, plots and JSON in {}\n",
        out.display()
    ));
    text
}
