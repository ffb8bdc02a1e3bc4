//! One benchmark run: its stages laid out on ports and prefixes, started as
//! processes or threads, and their stats merged into the run's result.

use super::*;

/// How the stages of one run wait and where they run.
#[derive(Debug, Clone, Copy)]
pub(super) struct Layout {
    pub(super) wait: WaitMode,
    pub(super) placement: Placement,
    pub(super) realtime: bool,
    pub(super) cores: usize,
}

impl Layout {
    pub(super) fn new(wait: WaitMode, placement: Placement, cores: usize, realtime: bool) -> Self {
        Self {
            wait,
            placement,
            realtime,
            cores,
        }
    }

    /// Whether this wait and placement make sense together: spinning stages
    /// on one core would only take turns by the scheduler's time slice.
    pub(super) fn runs(&self) -> bool {
        !(self.wait == WaitMode::Spin && self.placement == Placement::OneCore)
    }

    /// Spins only as many consuming stages as there are cores; the feed
    /// sleeps between samples, so it shares a core.
    pub(super) fn wait_of(&self, role: Role) -> WaitMode {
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

    pub(super) fn spinning(&self) -> Vec<String> {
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
    pub(super) fn of(&self, role: Role) -> ProcessPlacement {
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
pub(super) struct Driver<'a> {
    pub(super) args: &'a BenchArgs,
    pub(super) out: PathBuf,
    pub(super) setup: Setup,
    pub(super) runs_started: u32,
    pub(super) cores: usize,
    /// Extra subscribers of the markers in the current run.
    pub(super) extra: usize,
    /// Every run's prefix: what iceoryx2 left of each is removed when the
    /// driver goes, however the benchmark ends.
    pub(super) prefixes: Vec<RemoveOnDrop>,
}

/// Five free consecutive TCP ports on loopback.
pub(super) fn free_port_base() -> Result<u16> {
    for attempt in 0..200u32 {
        let base = 20_000 + ((std::process::id() * 31 + attempt * 97) % 40_000) as u16;
        let all_free = (0..5).all(|i| std::net::TcpListener::bind(("127.0.0.1", base + i)).is_ok());
        if all_free {
            return Ok(base);
        }
    }
    bail!("no five consecutive free TCP ports on 127.0.0.1")
}

pub(super) struct Stage {
    pub(super) role: Role,
    pub(super) child: Child,
    pub(super) stats: PathBuf,
    pub(super) log: PathBuf,
}

impl Driver<'_> {
    pub(super) fn endpoints(&mut self) -> Result<Endpoints> {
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

    pub(super) fn spawn(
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
        let placed = layout.of(role);
        let stage = StageArgs {
            role,
            transport,
            wait: layout.wait_of(role),
            prefix: endpoints.services.prefix().to_string(),
            socket_dir: endpoints.socket_dir.clone(),
            tcp_port_base: endpoints.tcp_port_base,
            rate: plan.rate_hz,
            duration: plan.duration_s,
            markers: self.args.markers,
            subscribers: self.extra,
            cpu: placed.cpu,
            fifo_priority: placed.fifo_priority,
            stats: stats.clone(),
        };
        let mut cmd = Command::new(exe);
        cmd.arg("bench-stage")
            .args(transport::command_line::flags_of(&stage)?)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(
                std::fs::File::create(&log).with_context(|| format!("create {}", log.display()))?,
            );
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
    pub(super) fn finish(stages: Vec<Stage>, deadline: Instant) -> Result<Vec<ProcessStats>> {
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
    pub(super) fn run(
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
    pub(super) fn threads(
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
    pub(super) fn floor(&mut self, transport: Transport, wait: WaitMode) -> Result<FloorResult> {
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
    pub(super) fn raw_floor(&mut self) -> Result<FloorResult> {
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
