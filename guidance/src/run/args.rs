//! `guidance run`'s command line, and the checks of it that fail before
//! any process starts.

use super::*;

#[derive(clap::Args)]
pub struct RunArgs {
    /// The robot: the simulated one (`sim`), or a real robot through its
    /// ros2_control driver over DDS (`ros2`: `[ros2]` in --config maps its
    /// joints), tracked by --tracker, calibrated by `guidance calibrate
    /// --robot ros2` (--calibration). With `ros2` no plant is simulated,
    /// so the report has no true errors.
    #[arg(long, value_enum, default_value_t = RobotKind::Sim)]
    pub(super) robot: RobotKind,
    /// Where the markers come from with --robot ros2: `igtl:HOST:PORT`, an
    /// OpenIGTLink tracker server (the scanner's, or PlusServer), the tools
    /// named by `[tracker]` in --config.
    #[arg(long, value_name = "igtl:HOST:PORT")]
    pub(super) tracker: Option<TrackerSource>,
    /// The robot's calibration (from `guidance calibrate --robot ros2`, or
    /// `registration calibrate`), with --robot ros2; the simulated robot is
    /// calibrated by the run itself.
    #[arg(long, value_name = "FILE")]
    pub(super) calibration: Option<PathBuf>,
    /// Stop after this many seconds even if targets remain (default 120 s;
    /// serving the navigation, `--igtl-control` without `--targets`, until
    /// Ctrl-C).
    #[arg(long)]
    pub(super) duration: Option<f64>,
    /// Targets file, visited in order: CSV `id,x_mm,y_mm,z_mm`, or 3D
    /// Slicer markups (`.mrk.json`, `.fcsv`); without it, built-in targets
    /// (robot frame) that show the workspace, one of them out of reach, or
    /// with `--igtl-control` none: the navigation gives them.
    #[arg(long)]
    pub(super) targets: Option<PathBuf>,
    /// The frame of --targets.
    #[arg(long, value_enum, default_value_t = TargetFrame::Scanner)]
    pub(super) target_frame: TargetFrame,
    /// The simulated scanner (rate, latency, stamps) and encoders; with
    /// `--stamps arrival` the run first measures the tracker's delay from a
    /// recording with motion (a temporal calibration) and gives it to the
    /// controller, unless --tracking-delay-ms says it.
    #[command(flatten)]
    pub(super) scanner: ScannerArgs,
    /// The tracker's delay for the controller (ms), instead of measuring it
    /// (with --stamps arrival) or, for a real robot, instead of the one its
    /// --calibration holds.
    #[arg(long, value_name = "MS", allow_negative_numbers = true)]
    pub(super) tracking_delay_ms: Option<f64>,
    /// The drives' transmissions (the output of `registration
    /// temporal-calibrate --json`, or a calibration that holds them), for
    /// the drive host, which reads and commands the drives through them,
    /// and for the controller, instead of those measured: without either
    /// flag, a fused run on the simulated robot measures them (a temporal
    /// calibration of it stepping), and a real robot's come from its
    /// --calibration.
    #[arg(long, value_name = "FILE", conflicts_with = "no_transmissions")]
    pub(super) transmissions: Option<PathBuf>,
    /// Give the drive host and the controller no transmissions: the
    /// encoders are taken for the joints, and the fused servo measures the
    /// bias at every target before its last approach, from a stand-off of
    /// a share of the move (to see what they buy).
    #[arg(long)]
    pub(super) no_transmissions: bool,
    /// Answer START_UP without the drives' self-test (each joint stepped a
    /// little and back; `[faults] start_up_test`).
    #[arg(long)]
    pub(super) no_start_up_test: bool,
    /// How the controller closes the loop: encoders inside and tracking
    /// outside (`fused`), or tracking alone per pose (`tracking`, the servo
    /// before encoders).
    #[arg(long, value_enum, default_value_t = ServoMode::Fused, conflicts_with = "open_loop")]
    pub(super) servo: ServoMode,
    /// How the needle is put into tissue, with `[needle]` in `--config`:
    /// aimed as a straight line (`straight`), or for the predicted bend and
    /// push, the tip watched and the needle re-inserted where it would miss
    /// (`compensated`, the default with `[needle]`). Passed to the
    /// controller (`controller run --needle-strategy`).
    #[arg(long, value_enum)]
    pub(super) needle_strategy: Option<controller::needle::StrategyKind>,
    /// Write the report JSON here, and each hop's percentile distribution beside it.
    #[arg(long)]
    pub(super) report: Option<PathBuf>,
    /// Robot configuration (TOML): limits, servo, gates, simulated plant errors.
    #[arg(long)]
    pub(super) config: Option<PathBuf>,
    /// Run the controller open loop: the encoders alone, no tracking
    /// correction (to see what tracking buys).
    #[arg(long)]
    pub(super) open_loop: bool,
    /// How the processes wait for input: block on the event (the default:
    /// it holds its tail on a busy machine), `auto` (a pipeline process
    /// alone on its CPU waits adaptively, the others block: with `spread`
    /// on two CPUs, registration spins from just before each due marker
    /// sample, fastest on a quiet machine, slowest beside any other work:
    /// BENCHMARKS.md), spin, or adaptively (sleep until just before the
    /// next sample is due, on a sleep an early sample ends, spin briefly,
    /// then block).
    #[arg(long, value_enum, default_value_t = WaitChoice::Block)]
    pub(super) wait: WaitChoice,
    /// Where the processes run: the pipeline on one CPU (`one-core`, the
    /// default), registration on CPU 0 and the feed and controller on CPU 1
    /// (`spread`), under SCHED_FIFO where permitted for the processes that
    /// block, downstream above upstream, or wherever the scheduler puts
    /// them (`none`).
    #[arg(long, value_enum, default_value_t = Placement::OneCore)]
    pub(super) placement: Placement,
    /// What the pipeline's CPU does between samples, with a placement that
    /// pins it: a lowest-priority thread polls so it never halts (`poll`:
    /// each hop about twice as fast here, at the cost of the CPU's idle
    /// time), or it halts (`halt`).
    #[arg(long, value_enum, default_value_t = PipelineIdle::Poll)]
    pub(super) pipeline_idle: PipelineIdle,
    /// Keep the calibration, stats and logs here (default: a directory under
    /// the system's temp dir, removed after a clean run and kept after a
    /// failed one).
    #[arg(long)]
    pub(super) run_dir: Option<PathBuf>,
    /// Service prefix (default: one unique to this run).
    #[arg(long)]
    pub(super) prefix: Option<String>,
    /// No live status line.
    #[arg(long)]
    pub(super) quiet: bool,
    /// Restart a process that dies, at most this many times each (0: stop
    /// the run at the first death instead).
    #[arg(long, default_value_t = 3)]
    pub(super) restart_limit: u32,
    /// Memory readings before this (s into the run) are the warm-up; the
    /// report's growth counts from the first reading after it.
    #[arg(long, default_value_t = 30.0)]
    pub(super) warmup_s: f64,
    /// Wait this long before restarting a process that died (ms): a process
    /// that dies at once again does not spin, and the others show that they
    /// notice (stale input, the controller holding).
    #[arg(long, default_value_t = 500.0)]
    pub(super) restart_delay_ms: f64,
    /// Also serve the loop to OpenIGTLink viewers (3D Slicer) on this port of
    /// 127.0.0.1 (18944 if no port is given): the igtl-bridge process.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "18944")]
    pub(super) igtl: Option<u16>,
    /// Most transforms per stream per second sent to viewers (with --igtl).
    #[arg(long, value_name = "HZ", default_value_t = 60.0, requires = "igtl")]
    pub(super) igtl_rate: f64,
    /// Send viewers a transform for every sample (with --igtl; no rate limit).
    #[arg(long, requires = "igtl")]
    pub(super) igtl_every_sample: bool,
    /// Let the navigation software (3D Slicer's ProstateBRP module, or a
    /// markups list sent as POINT) drive the robot over OpenIGTLink. Without
    /// --targets the run serves it: the robot waits for the navigation. The
    /// --igtl port then carries the navigation's protocol only; the viewers'
    /// streams go to --igtl-viewer-port.
    #[arg(long, requires = "igtl")]
    pub(super) igtl_control: bool,
    /// With --igtl-control, the port the viewers' streams (transforms and
    /// STATUS `NeedleBridge`) are served on.
    #[arg(
        long,
        value_name = "PORT",
        default_value_t = 18945,
        requires = "igtl_control"
    )]
    pub(super) igtl_viewer_port: u16,
    /// A drive fault to inject into the simulated robot,
    /// KIND[:JOINT][@SECONDS] (repeatable; `tracker-feed sim --fault`): KIND
    /// one of not-ready, stall, encoder-freeze, encoder-loss, encoder-jump,
    /// limit; with a time, struck at the first moment from then that its
    /// joint moves; with +LASTS, over that many seconds after.
    #[arg(long = "fault", value_name = "KIND[:JOINT][@SECONDS[+LASTS]]")]
    pub(super) faults: Vec<simulator::faults::FaultSpec>,
    /// The ProstateBRP dialect the navigation speaks (with --igtl-control).
    #[arg(long, value_enum, default_value_t = workflow::Dialect::Brp2021, requires = "igtl")]
    pub(super) brp_dialect: workflow::Dialect,
    /// OpenIGTLink header version for every client (1 or 2); without it each
    /// client gets version 1 until it sends version 2, as PLUS does.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=2), requires = "igtl")]
    pub(super) header_version: Option<u16>,
    /// Also show the loop on the ROS 2 graph over DDS (no ROS install):
    /// /joint_states, /tf, /tf_static, /robot_description,
    /// /end_effector_pose, /needle_bridge/targets and /diagnostics, on
    /// $ROS_DOMAIN_ID: the ros-bridge process.
    #[arg(long)]
    pub(super) ros2: bool,
    /// Let the ROS graph drive the robot: /desired_position targets and
    /// /desired_command (HOME, RETRACT, ABORT, STOP). Without --targets the
    /// run serves it until Ctrl-C. One control source at a time: not with
    /// --igtl-control.
    #[arg(long, requires = "ros2", conflicts_with = "igtl_control")]
    pub(super) ros2_control: bool,
    /// Most /joint_states per second (with --ros2).
    #[arg(long, value_name = "HZ", default_value_t = 100.0)]
    pub(super) ros2_joint_rate: f64,
    /// Record the run as a ROS 2 bag (MCAP): every topic --ros2 publishes,
    /// and each marker sample as geometry_msgs/PoseArray on
    /// /needle_bridge/markers. Starts the ROS bridge (DDS on loopback).
    #[arg(long, value_name = "FILE.mcap")]
    pub(super) bag: Option<PathBuf>,
    /// Let DDS use every network interface (with --ros2 or --robot ros2:
    /// a driver on another host). Without it DDS stays on loopback: control
    /// over DDS reaches whatever shares the domain.
    #[arg(long)]
    pub(super) ros2_network: bool,
    /// Address the OpenIGTLink server listens on (loopback by default:
    /// anything else exposes the robot's control to the network).
    #[arg(long, default_value_t = std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST), requires = "igtl")]
    pub(super) bind: std::net::IpAddr,
    /// With --igtl-control, accept a --bind that other hosts reach although
    /// OpenIGTLink authenticates nobody (the report records it). Refused
    /// without it (or TLS).
    #[arg(long, requires = "igtl_control", conflicts_with = "igtl_tls_cert")]
    pub(super) insecure_network: bool,
    /// TLS 1.3 on the OpenIGTLink port with client certificates: the
    /// robot's certificate (PEM; `guidance certs` makes it). Only a
    /// certificate of --igtl-tls-client-ca connects; an operator's
    /// (`[security] operators`) commands, any other watches. Control may
    /// then be on the network.
    #[arg(long, value_name = "PEM", requires_all = ["igtl", "igtl_tls_key", "igtl_tls_client_ca"])]
    pub(super) igtl_tls_cert: Option<std::path::PathBuf>,
    /// The private key of --igtl-tls-cert (PEM, mode 600).
    #[arg(long, value_name = "PEM", requires = "igtl_tls_cert")]
    pub(super) igtl_tls_key: Option<std::path::PathBuf>,
    /// The CA (PEM) whose client certificates may connect.
    #[arg(long, value_name = "PEM", requires = "igtl_tls_cert")]
    pub(super) igtl_tls_client_ca: Option<std::path::PathBuf>,
    /// The viewers' port (--igtl-viewer-port) speaks TLS too.
    #[arg(long, requires_all = ["igtl_control", "igtl_tls_cert"])]
    pub(super) igtl_tls_viewers: bool,
}

/// The TLS files load as the bridge will load them, before anything
/// starts: a wrong file, or a key others may read, is refused by name.
pub(super) fn check_tls_files(args: &RunArgs, config: &SimulatedConfig) -> Result<()> {
    let Some(files) = transport::tls::TlsFiles::given(
        args.igtl_tls_cert.as_ref(),
        args.igtl_tls_key.as_ref(),
        args.igtl_tls_client_ca.as_ref(),
    ) else {
        return Ok(());
    };
    let tls = transport::tls::Tls::load(&files, config.security.operators.clone())
        .context("--igtl-tls-cert, --igtl-tls-key, --igtl-tls-client-ca")?;
    if args.igtl_control && !tls.has_operators() {
        eprintln!(
            "guidance: warning: TLS with no operator named ([security] operators in --config): every client is a viewer, and no one can command"
        );
    }
    Ok(())
}

impl RunArgs {
    /// The robot the run drives.
    pub(super) fn backend(&self) -> Backend<'_> {
        match self.robot {
            RobotKind::Sim => Backend::Simulated {
                scanner: &self.scanner,
                faults: &self.faults,
            },
            RobotKind::Ros2 => Backend::Ros2Control {
                tracker: self.tracker.as_ref(),
            },
        }
    }

    /// Whether the run serves the navigation: no targets of its own.
    pub(super) fn serving(&self) -> bool {
        (self.igtl_control || self.ros2_control) && self.targets.is_none()
    }

    /// How long the run lasts at most (s): serving, until Ctrl-C.
    pub(super) fn duration_s(&self) -> f64 {
        self.duration.unwrap_or(if self.serving() {
            f64::INFINITY
        } else {
            DEFAULT_DURATION_S
        })
    }

    /// Whether the run starts the ROS bridge: for the graph, for a bag, or
    /// as a real robot's driver link.
    pub(super) fn ros_bridge(&self) -> bool {
        self.ros2 || self.bag.is_some() || self.backend().drives_behind_ros_bridge()
    }

    /// How the controller closes the loop.
    pub(super) fn servo_mode(&self) -> ServoMode {
        if self.open_loop {
            ServoMode::EncodersOnly
        } else {
            self.servo
        }
    }
}

/// Where the navigation's port takes commands from, if it takes any; the
/// refusals of a robot's control on the network (docs/decisions/0145-fail-closed-on-a-network.md).
pub(super) fn control_exposure(args: &RunArgs) -> Result<Option<transport::exposure::Exposure>> {
    transport::exposure::ros_control(
        args.ros2_network,
        args.ros2_control,
        ("--ros2-network", "--ros2-control"),
    )?;
    let igtl = args.igtl_control.then(|| {
        transport::exposure::igtl_control(
            args.bind,
            args.igtl_tls_cert.is_some(),
            args.insecure_network,
            transport::exposure::IgtlFlags {
                bind: "--bind",
                control: "--igtl-control",
                tls: "--igtl-tls",
            },
        )
    });
    Ok(igtl.transpose()?)
}

pub(super) fn check_flags(args: &RunArgs, config: &SimulatedConfig) -> Result<()> {
    control_exposure(args)?;
    check_tls_files(args, config)?;
    if args.ros2_network && !args.ros_bridge() {
        bail!(
            "--ros2-network: no ROS bridge to put on the network (give --ros2, --bag or --robot ros2)"
        );
    }
    args.backend().check(
        config,
        args.config.as_deref(),
        Given {
            tracker: args.tracker.is_some(),
            faults: !args.faults.is_empty(),
            calibration: args.calibration.as_deref(),
            tracking_delay: args.tracking_delay_ms.is_some(),
        },
    )?;
    if let Some(file) = &args.transmissions {
        formats::transmissions::read_transmissions_file(file).context("--transmissions")?;
    }
    if let (Some(k), None) = (args.needle_strategy, &config.needle) {
        bail!(
            "--needle-strategy {}: the robot configuration has no [needle] (the needle in tissue it is for); give --config with one",
            k.name()
        );
    }
    args.scanner
        .flags(config.plant.encoder_rate_hz)
        .schedule(robot_model::MAX_ENCODER_RATE_HZ)?;
    if let Some(ms) = args.tracking_delay_ms {
        if !(ms.is_finite() && (0.0..=simulator::timing::MAX_DELAY_MS).contains(&ms)) {
            bail!(
                "--tracking-delay-ms {ms}: a tracker's delay lies in 0 … {} ms",
                simulator::timing::MAX_DELAY_MS
            );
        }
    }
    if args.servo_mode() != ServoMode::Tracking
        && args
            .scanner
            .encoder_rate
            .unwrap_or(config.plant.encoder_rate_hz)
            == 0.0
    {
        bail!(
            "--encoder-rate 0: the {} servo needs encoders (--servo tracking runs without them)",
            args.servo_mode().name()
        );
    }
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration {d}: expected a time > 0 s");
        }
    }
    if !(args.restart_delay_ms.is_finite() && args.restart_delay_ms >= 0.0) {
        bail!(
            "--restart-delay-ms {}: expected a time ≥ 0",
            args.restart_delay_ms
        );
    }
    if args.wait == WaitChoice::Spin {
        // registration, controller and both threads of the simulated plant.
        const SPINNERS: usize = 4;
        let cores = guidance::supervisor::available_cores();
        if cores < SPINNERS {
            eprintln!(
                "guidance: warning: --wait spin runs {SPINNERS} busy-polling threads on {cores} cores; they take turns \
                 by the scheduler's time slice, so latencies will be milliseconds, not microseconds"
            );
        }
    }
    Ok(())
}
