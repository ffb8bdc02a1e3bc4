//! `guidance run`: the calibration step, the processes under the
//! supervisor, the watch, the stop in pipeline order, the report, and the
//! clean-up of every resource of the run's prefix.

use shared_types::process::Process;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use controller::servo::ServoMode;
use formats::targets::TargetFrame;
use guidance::audit::{Audit, Memory, Restart};
use guidance::calibration_step::{
    Calibrated, TimedTracker, calibrate_simulated_robot, time_simulated_tracker,
    transmission_recording,
};
use guidance::report::{self, ChildReport};
use guidance::run_section::{Ros2Run, RunSection, RunSetup, Transmissions, TransmissionsSource};
use guidance::supervisor::{Binaries, Down, Supervisor, describe};
use iceoryx2::prelude::Node;
use robot_model::RobotConfig;
use shared_types::figures::{ControllerFigures, FeedFigures};
use shared_types::process_stats::ProcessStats;
use shared_types::stats::Latency;
use shared_types::wire::{
    JointSetpoint, JointState, MarkerSample, PoseEstimate, SetpointStatus, TargetEvent,
};
use tracker_feed::timing::{ScannerArgs, Stamps};
use transport::link::Source;
use transport::placement::{KeepAwake, PIPELINE, PipelineIdle, Placement, WaitChoice};
use transport::services::{
    Events, IoxLink, IoxSource, RemoveOnDrop, Services, WaitMode, stop_requested, terminating,
};

use crate::live_robot::{self, Backend, Given, RobotKind, START_UP_TIMEOUT, TrackerSource};

#[derive(clap::Args)]
pub struct RunArgs {
    /// The robot: the simulated one (`sim`), or a real robot through its
    /// ros2_control driver over DDS (`ros2`: `[ros2]` in --config maps its
    /// joints), tracked by --tracker, calibrated by `guidance calibrate
    /// --robot ros2` (--calibration). With `ros2` no plant is simulated,
    /// so the report has no true errors.
    #[arg(long, value_enum, default_value_t = RobotKind::Sim)]
    robot: RobotKind,
    /// Where the markers come from with --robot ros2: `igtl:HOST:PORT`, an
    /// OpenIGTLink tracker server (the scanner's, or PlusServer), the tools
    /// named by `[tracker]` in --config.
    #[arg(long, value_name = "igtl:HOST:PORT")]
    tracker: Option<TrackerSource>,
    /// The robot's calibration (from `guidance calibrate --robot ros2`, or
    /// `registration calibrate`), with --robot ros2; the simulated robot is
    /// calibrated by the run itself.
    #[arg(long, value_name = "FILE")]
    calibration: Option<PathBuf>,
    /// Stop after this many seconds even if targets remain (default 120 s;
    /// serving the navigation, `--igtl-control` without `--targets`, until
    /// Ctrl-C).
    #[arg(long)]
    duration: Option<f64>,
    /// Targets file, visited in order: CSV `id,x_mm,y_mm,z_mm`, or 3D
    /// Slicer markups (`.mrk.json`, `.fcsv`); without it, built-in targets
    /// (robot frame) that show the workspace, one of them out of reach, or
    /// with `--igtl-control` none: the navigation gives them.
    #[arg(long)]
    targets: Option<PathBuf>,
    /// The frame of --targets.
    #[arg(long, value_enum, default_value_t = TargetFrame::Scanner)]
    target_frame: TargetFrame,
    /// The simulated scanner (rate, latency, stamps) and encoders; with
    /// `--stamps arrival` the run first measures the tracker's delay from a
    /// recording with motion (a temporal calibration) and gives it to the
    /// controller, unless --tracking-delay-ms says it.
    #[command(flatten)]
    scanner: ScannerArgs,
    /// The tracker's delay for the controller (ms), instead of measuring it
    /// (with --stamps arrival) or, for a real robot, instead of the one its
    /// --calibration holds.
    #[arg(long, value_name = "MS", allow_negative_numbers = true)]
    tracking_delay_ms: Option<f64>,
    /// The drives' transmissions for the controller (the output of
    /// `registration temporal-calibrate --json`, or a calibration that
    /// holds them), instead of those measured: without either flag, a fused
    /// run on the simulated robot measures them (a temporal calibration of
    /// it stepping), and a real robot's come from its --calibration.
    #[arg(long, value_name = "FILE", conflicts_with = "no_transmissions")]
    transmissions: Option<PathBuf>,
    /// Give the controller no transmissions: the fused servo then measures
    /// the bias at every target before its last approach, from a stand-off
    /// of a share of the move (to see what they buy).
    #[arg(long)]
    no_transmissions: bool,
    /// Answer START_UP without the drives' self-test (each joint stepped a
    /// little and back; `[faults] start_up_test`).
    #[arg(long)]
    no_start_up_test: bool,
    /// How the controller closes the loop: encoders inside and tracking
    /// outside (`fused`), or tracking alone per pose (`tracking`, the servo
    /// before encoders).
    #[arg(long, value_enum, default_value_t = ServoMode::Fused, conflicts_with = "open_loop")]
    servo: ServoMode,
    /// How the needle is put into tissue, with `[needle]` in `--config`:
    /// aimed as a straight line (`straight`), or for the predicted bend and
    /// push, the tip watched and the needle re-inserted where it would miss
    /// (`compensated`, the default with `[needle]`). Passed to the
    /// controller (`controller run --needle-strategy`).
    #[arg(long, value_enum)]
    needle_strategy: Option<controller::needle::StrategyKind>,
    /// Write the report JSON here, and each hop's percentile distribution beside it.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Robot configuration (TOML): limits, servo, gates, simulated plant errors.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run the controller open loop: the encoders alone, no tracking
    /// correction (to see what tracking buys).
    #[arg(long)]
    open_loop: bool,
    /// How the processes wait for input: block on the event (the default:
    /// it holds its tail on a busy machine), `auto` (a pipeline process
    /// alone on its CPU waits adaptively, the others block: with `spread`
    /// on two CPUs, registration spins from just before each due marker
    /// sample, fastest on a quiet machine, slowest beside any other work:
    /// BENCHMARKS.md), spin, or adaptively (sleep until just before the
    /// next sample is due, on a sleep an early sample ends, spin briefly,
    /// then block).
    #[arg(long, value_enum, default_value_t = WaitChoice::Block)]
    wait: WaitChoice,
    /// Where the processes run: the pipeline on one CPU (`one-core`, the
    /// default), registration on CPU 0 and the feed and controller on CPU 1
    /// (`spread`), under SCHED_FIFO where permitted for the processes that
    /// block, downstream above upstream, or wherever the scheduler puts
    /// them (`none`).
    #[arg(long, value_enum, default_value_t = Placement::OneCore)]
    placement: Placement,
    /// What the pipeline's CPU does between samples, with a placement that
    /// pins it: a lowest-priority thread polls so it never halts (`poll`:
    /// each hop about twice as fast here, at the cost of the CPU's idle
    /// time), or it halts (`halt`).
    #[arg(long, value_enum, default_value_t = PipelineIdle::Poll)]
    pipeline_idle: PipelineIdle,
    /// Keep the calibration, stats and logs here (default: a directory under
    /// the system's temp dir, removed after a clean run and kept after a
    /// failed one).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Service prefix (default: one unique to this run).
    #[arg(long)]
    prefix: Option<String>,
    /// No live status line.
    #[arg(long)]
    quiet: bool,
    /// Restart a process that dies, at most this many times each (0: stop
    /// the run at the first death instead).
    #[arg(long, default_value_t = 3)]
    restart_limit: u32,
    /// Memory readings before this (s into the run) are the warm-up; the
    /// report's growth counts from the first reading after it.
    #[arg(long, default_value_t = 30.0)]
    warmup_s: f64,
    /// Wait this long before restarting a process that died (ms): a process
    /// that dies at once again does not spin, and the others show that they
    /// notice (stale input, the controller holding).
    #[arg(long, default_value_t = 500.0)]
    restart_delay_ms: f64,
    /// Also serve the loop to OpenIGTLink viewers (3D Slicer) on this port of
    /// 127.0.0.1 (18944 if no port is given): the igtl-bridge process.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "18944")]
    igtl: Option<u16>,
    /// Most transforms per stream per second sent to viewers (with --igtl).
    #[arg(long, value_name = "HZ", default_value_t = 60.0, requires = "igtl")]
    igtl_rate: f64,
    /// Send viewers a transform for every sample (with --igtl; no rate limit).
    #[arg(long, requires = "igtl")]
    igtl_every_sample: bool,
    /// Let the navigation software (3D Slicer's ProstateBRP module, or a
    /// markups list sent as POINT) drive the robot over OpenIGTLink. Without
    /// --targets the run serves it: the robot waits for the navigation. The
    /// --igtl port then carries the navigation's protocol only; the viewers'
    /// streams go to --igtl-viewer-port.
    #[arg(long, requires = "igtl")]
    igtl_control: bool,
    /// With --igtl-control, the port the viewers' streams (transforms and
    /// STATUS `NeedleBridge`) are served on.
    #[arg(
        long,
        value_name = "PORT",
        default_value_t = 18945,
        requires = "igtl_control"
    )]
    igtl_viewer_port: u16,
    /// A drive fault to inject into the simulated robot,
    /// KIND[:JOINT][@SECONDS] (repeatable; `tracker-feed sim --fault`): KIND
    /// one of not-ready, stall, encoder-freeze, encoder-loss, encoder-jump,
    /// limit; with a time, struck at the first moment from then that its
    /// joint moves; with +LASTS, over that many seconds after.
    #[arg(long = "fault", value_name = "KIND[:JOINT][@SECONDS[+LASTS]]")]
    faults: Vec<tracker_feed::faults::FaultSpec>,
    /// The ProstateBRP dialect the navigation speaks (with --igtl-control).
    #[arg(long, value_enum, default_value_t = workflow::Dialect::Brp2021, requires = "igtl")]
    brp_dialect: workflow::Dialect,
    /// OpenIGTLink header version for every client (1 or 2); without it each
    /// client gets version 1 until it sends version 2, as PLUS does.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=2), requires = "igtl")]
    header_version: Option<u16>,
    /// Also show the loop on the ROS 2 graph over DDS (no ROS install):
    /// /joint_states, /tf, /tf_static, /robot_description,
    /// /end_effector_pose, /needle_bridge/targets and /diagnostics, on
    /// $ROS_DOMAIN_ID: the ros-bridge process.
    #[arg(long)]
    ros2: bool,
    /// Let the ROS graph drive the robot: /desired_position targets and
    /// /desired_command (HOME, RETRACT, ABORT, STOP). Without --targets the
    /// run serves it until Ctrl-C. One control source at a time: not with
    /// --igtl-control.
    #[arg(long, requires = "ros2", conflicts_with = "igtl_control")]
    ros2_control: bool,
    /// Most /joint_states per second (with --ros2).
    #[arg(long, value_name = "HZ", default_value_t = 100.0)]
    ros2_joint_rate: f64,
    /// Record the run as a ROS 2 bag (MCAP): every topic --ros2 publishes,
    /// and each marker sample as geometry_msgs/PoseArray on
    /// /needle_bridge/markers. Starts the ROS bridge (DDS on loopback).
    #[arg(long, value_name = "FILE.mcap")]
    bag: Option<PathBuf>,
    /// Let DDS use every network interface (with --ros2 or --robot ros2:
    /// a driver on another host). Without it DDS stays on loopback: control
    /// over DDS reaches whatever shares the domain.
    #[arg(long)]
    ros2_network: bool,
    /// Address the OpenIGTLink server listens on (loopback by default:
    /// anything else exposes the robot's control to the network).
    #[arg(long, default_value_t = std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST), requires = "igtl")]
    bind: std::net::IpAddr,
    /// With --igtl-control, accept a --bind that other hosts reach although
    /// OpenIGTLink authenticates nobody (the report records it). Refused
    /// without it (or TLS).
    #[arg(long, requires = "igtl_control", conflicts_with = "igtl_tls_cert")]
    insecure_network: bool,
    /// TLS 1.3 on the OpenIGTLink port with client certificates: the
    /// robot's certificate (PEM; `guidance certs` makes it). Only a
    /// certificate of --igtl-tls-client-ca connects; an operator's
    /// (`[security] operators`) commands, any other watches. Control may
    /// then be on the network.
    #[arg(long, value_name = "PEM", requires_all = ["igtl", "igtl_tls_key", "igtl_tls_client_ca"])]
    igtl_tls_cert: Option<std::path::PathBuf>,
    /// The private key of --igtl-tls-cert (PEM, mode 600).
    #[arg(long, value_name = "PEM", requires = "igtl_tls_cert")]
    igtl_tls_key: Option<std::path::PathBuf>,
    /// The CA (PEM) whose client certificates may connect.
    #[arg(long, value_name = "PEM", requires = "igtl_tls_cert")]
    igtl_tls_client_ca: Option<std::path::PathBuf>,
    /// The viewers' port (--igtl-viewer-port) speaks TLS too.
    #[arg(long, requires_all = ["igtl_control", "igtl_tls_cert"])]
    igtl_tls_viewers: bool,
}

/// The TLS files load as the bridge will load them, before anything
/// starts: a wrong file, or a key others may read, is refused by name.
fn check_tls_files(args: &RunArgs, config: &RobotConfig) -> Result<()> {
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

/// The bridge's TLS flags, from `--igtl-tls-*`.
fn bridge_tls_args(args: &RunArgs) -> Vec<String> {
    let mut tls = Vec::new();
    for (flag, file) in [
        ("--tls-cert", &args.igtl_tls_cert),
        ("--tls-key", &args.igtl_tls_key),
        ("--tls-client-ca", &args.igtl_tls_client_ca),
    ] {
        if let Some(file) = file {
            tls.extend([flag.into(), file.display().to_string()]);
        }
    }
    if args.igtl_tls_viewers {
        tls.push("--tls-viewers".into());
    }
    tls
}

/// How long a run with targets lasts at most, unless --duration says.
const DEFAULT_DURATION_S: f64 = 120.0;

/// Pipeline order: each consumer is stopped after its source, so it drains
/// what the source sent.
const STOP_ORDER: [Process; 5] = Process::GUIDANCE;

/// `guidance run`. Whatever happens, every child is stopped and every
/// resource of the run's prefix is removed before this returns.
pub fn run(args: &RunArgs) -> Result<bool> {
    rebuild_under_cargo()?;
    let config = RobotConfig::read_file(args.config.as_deref())?;
    check_flags(args, &config)?;
    let prefix = args.prefix.clone().unwrap_or_else(|| {
        format!(
            "nb-{}-{}",
            std::process::id(),
            shared_types::clock::monotonic_ns() % 1_000_000
        )
    });
    let dir = match &args.run_dir {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("needle-bridge-{prefix}")),
    };
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("cannot create run directory {}", dir.display()))?;
    let binaries = Binaries::beside_this_executable()?;
    let calibrated = calibration_for(args, &binaries, &dir, &config)?;

    // Stamps of arrival are late by the tracker's delay: measured here
    // unless the user says it (as they must for a live tracker).
    let timed = match (args.scanner.stamps, args.tracking_delay_ms) {
        (Stamps::Arrival, None) if args.backend().records_in_simulated_time() => {
            let timed = time_simulated_tracker(
                &binaries,
                &dir,
                args.config.as_deref(),
                &calibrated.calibration,
                &args.scanner,
            )
            .inspect_err(|_| {
                eprintln!("guidance: logs and recordings in {}", dir.display());
            })?;
            eprintln!("guidance: {}", timed.summary());
            Some(timed)
        }
        _ => None,
    };
    // A real robot's, as its calibration measured it.
    let calibrated_timing = match &args.calibration {
        Some(file) => formats::calibration::Calibration::read_file(file)?.timing,
        None => None,
    };
    let tracking_delay_ms = [
        args.tracking_delay_ms,
        timed.as_ref().map(|t| t.delay_ms),
        calibrated_timing.as_ref().map(|t| t.delay_ms),
    ]
    .into_iter()
    .flatten()
    .next()
    .unwrap_or(0.0);
    let transmissions = transmissions_for(
        args,
        &binaries,
        &dir,
        &calibrated,
        (timed.as_ref(), calibrated_timing.is_some()),
    )
    .inspect_err(|_| {
        eprintln!("guidance: logs and recordings in {}", dir.display());
    })?;
    let services = Services::new(&prefix);
    // However the run ends, a panic included (every process of the run has
    // ended by then: the supervisor stops its children as it goes), what
    // iceoryx2 left of the prefix goes too.
    let _cleanup = RemoveOnDrop(services.clone());
    let outcome = supervise(
        args,
        &services,
        binaries,
        &dir,
        &calibrated,
        (tracking_delay_ms, timed.as_ref()),
        &transmissions,
    );
    // A temporary run directory goes with a clean run; after a failure its
    // logs are the evidence, and `--run-dir` keeps it always.
    if args.run_dir.is_none() && matches!(outcome, Ok(true)) {
        let _ = std::fs::remove_dir_all(&dir);
    } else {
        eprintln!("guidance: logs, stats and calibration in {}", dir.display());
    }
    outcome
}

/// The run's calibration: the user's, or the simulated robot's, made now.
fn calibration_for(
    args: &RunArgs,
    binaries: &Binaries,
    dir: &Path,
    config: &RobotConfig,
) -> Result<Calibrated> {
    Ok(match &args.calibration {
        Some(file) => Calibrated {
            calibration: file.clone(),
            sweeps: Vec::new(),
            errors_vs_truth: None,
        },
        None => {
            let c = calibrate_simulated_robot(binaries, dir, config).inspect_err(|_| {
                eprintln!("guidance: logs and recordings in {}", dir.display());
            })?;
            eprintln!("guidance: {}", c.summary());
            c
        }
    })
}

/// The transmissions for a run: the user's file; none for `--no-transmissions`
/// or a servo other than the fused one; a real robot's from its calibration
/// (`timing_calibrated`: it holds them); else those the tracker's timing
/// measured, or a temporal calibration of their own.
fn transmissions_for(
    args: &RunArgs,
    binaries: &Binaries,
    dir: &Path,
    calibrated: &Calibrated,
    (timed, timing_calibrated): (Option<&TimedTracker>, bool),
) -> Result<Transmissions> {
    let none = |source| Transmissions {
        file: None,
        source,
        calibration: None,
    };
    if let Some(file) = &args.transmissions {
        // Read by `check_flags` already: a bad file stops the run before
        // any process starts.
        return Ok(Transmissions {
            file: Some(file.clone()),
            source: TransmissionsSource::Given,
            calibration: None,
        });
    }
    if args.no_transmissions {
        return Ok(none(TransmissionsSource::Off));
    }
    if args.servo_mode() != ServoMode::Fused {
        return Ok(none(TransmissionsSource::Unused));
    }
    // A real robot's are measured by `guidance calibrate`'s steps, into
    // its calibration.
    if !args.backend().records_in_simulated_time() {
        return Ok(match (&args.calibration, timing_calibrated) {
            (Some(file), true) => Transmissions {
                file: Some(file.clone()),
                source: TransmissionsSource::Calibrated,
                calibration: None,
            },
            _ => none(TransmissionsSource::NotMeasured),
        });
    }
    if let Some(t) = timed {
        for line in t.transmissions_summary() {
            eprintln!("guidance: {line}");
        }
        return Ok(Transmissions {
            file: Some(t.file.clone()),
            source: TransmissionsSource::Measured,
            calibration: None,
        });
    }
    let measured = time_simulated_tracker(
        binaries,
        &dir.join("transmissions"),
        args.config.as_deref(),
        &calibrated.calibration,
        &transmission_recording(),
    )?;
    for line in measured.transmissions_summary() {
        eprintln!("guidance: {line}");
    }
    Ok(Transmissions {
        file: Some(measured.file.clone()),
        source: TransmissionsSource::Measured,
        calibration: Some(measured),
    })
}

/// Under `cargo run`, makes sure the process binaries beside this one are
/// built and current (cargo builds only the launcher itself).
fn rebuild_under_cargo() -> Result<()> {
    if let Some(cargo) = std::env::var_os("CARGO") {
        let exe = std::env::current_exe().context("cannot find the guidance executable")?;
        let bin_dir = exe.parent().context("executable has no directory")?;
        let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        if workspace.join("Cargo.toml").exists() {
            eprintln!("guidance: building the process binaries (cargo build --bins)…");
            guidance::build_binaries(&cargo, &workspace, bin_dir, false)
                .map_err(anyhow::Error::msg)?;
        }
    }
    Ok(())
}

impl RunArgs {
    /// The robot the run drives.
    fn backend(&self) -> Backend<'_> {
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
    fn serving(&self) -> bool {
        (self.igtl_control || self.ros2_control) && self.targets.is_none()
    }

    /// How long the run lasts at most (s): serving, until Ctrl-C.
    fn duration_s(&self) -> f64 {
        self.duration.unwrap_or(if self.serving() {
            f64::INFINITY
        } else {
            DEFAULT_DURATION_S
        })
    }

    /// Whether the run starts the ROS bridge: for the graph, for a bag, or
    /// as a real robot's driver link.
    fn ros_bridge(&self) -> bool {
        self.ros2 || self.bag.is_some() || self.backend().drives_behind_ros_bridge()
    }

    /// How the controller closes the loop.
    fn servo_mode(&self) -> ServoMode {
        if self.open_loop {
            ServoMode::EncodersOnly
        } else {
            self.servo
        }
    }
}

/// Where the navigation's port takes commands from, if it takes any; the
/// refusals of a robot's control on the network (docs/decisions.md, "Fail
/// closed on a network").
fn control_exposure(args: &RunArgs) -> Result<Option<transport::exposure::Exposure>> {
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

fn check_flags(args: &RunArgs, config: &RobotConfig) -> Result<()> {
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
        controller::read_transmissions_file(file).context("--transmissions")?;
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
        if !(ms.is_finite() && (0.0..=tracker_feed::timing::MAX_DELAY_MS).contains(&ms)) {
            bail!(
                "--tracking-delay-ms {ms}: a tracker's delay lies in 0 … {} ms",
                tracker_feed::timing::MAX_DELAY_MS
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

/// How often the launcher reads its witnesses: every 5 ms, or sooner where
/// the fastest stream (the tracking rate, or the encoders at their most)
/// would fill a quarter of a witness's
/// [`transport::services::SUBSCRIBER_BUFFER`] in less.
fn witness_period(tracking_rate_hz: f64) -> Duration {
    let fastest_hz = tracking_rate_hz.max(robot_model::MAX_ENCODER_RATE_HZ);
    let quarter = transport::services::SUBSCRIBER_BUFFER as f64 / 4.0;
    Duration::from_secs_f64((quarter / fastest_hz).clamp(1e-4, 5e-3))
}

/// The launcher's witnesses of the streams: they outlive a killed process.
/// None of them wakes the launcher: it reads them every [`witness_period`].
/// Woken by every setpoint, it cost the controller a cross-CPU wake-up on
/// each send, ahead of the plant's (docs/decisions.md, "The pipeline's CPU
/// kept awake").
struct Witnesses {
    setpoints: IoxSource<JointSetpoint>,
    markers: IoxSource<MarkerSample>,
    poses: IoxSource<PoseEstimate>,
    target_events: IoxSource<TargetEvent>,
    joint_states: IoxSource<JointState>,
    /// Reused for each batch of poses, so the account allocates nothing.
    pose_batch: Vec<(u64, u64, Option<shared_types::wire::PoseStatus>)>,
    marker_batch: Vec<u64>,
}

impl Witnesses {
    fn open(node: &Rc<Node<Events>>, services: &Services) -> Result<Self> {
        let link = IoxLink::on(node.clone(), WaitMode::Block);
        let setpoints = link.polled(&services.setpoints())?;
        let markers = link.polled(&services.markers())?;
        let poses = link.polled(&services.poses())?;
        let target_events = link.polled(&services.target_events())?;
        let joint_states = link.polled(&services.joint_states())?;
        Ok(Self {
            setpoints,
            markers,
            poses,
            target_events,
            joint_states,
            pose_batch: Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER),
            marker_batch: Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER),
        })
    }

    /// Hands what the witnesses of markers, poses and joint states hold to
    /// the account: poses first, then markers, so every pose's sample is in
    /// hand.
    fn drain_into(&mut self, audit: &mut Audit) -> Result<()> {
        self.pose_batch.clear();
        while let Some(p) = self.poses.try_receive()? {
            self.pose_batch
                .push((p.acquired_ns, p.registered_ns, p.status()));
        }
        self.marker_batch.clear();
        while let Some(m) = self.markers.try_receive()? {
            self.marker_batch.push(m.acquired_ns);
        }
        audit.batch(&self.pose_batch, &self.marker_batch);
        while let Some(j) = self.joint_states.try_receive()? {
            audit.joint_state(j.seq, self.joint_states.take_new_publishers() > 0);
        }
        Ok(())
    }
}

/// How the run is set up, for its report.
fn run_setup(
    args: &RunArgs,
    (services, dir): (&Services, &Path),
    calibrated: &Calibrated,
    (tracking_delay_ms, timed): (f64, Option<&TimedTracker>),
    transmissions: &Transmissions,
) -> RunSetup {
    RunSetup {
        prefix: services.prefix().to_string(),
        run_dir: dir.display().to_string(),
        rate_hz: args.scanner.rate,
        tracking_latency_ms: args.scanner.tracking_latency_ms,
        tracking_jitter_ms: args.scanner.tracking_jitter_ms,
        stamps: args.scanner.stamps.name().to_string(),
        tracking_delay_ms,
        temporal_calibration: timed.cloned(),
        transmissions: transmissions.clone(),
        open_loop: args.open_loop,
        servo: args.servo_mode().name().to_string(),
        wait: args.wait.name().to_string(),
        waits: waits_of(args.wait, args.placement),
        placement: args.placement.name().to_string(),
        pipeline_idle: args.pipeline_idle.name().to_string(),
        igtl_control: args.igtl_control,
        igtl_viewer_port: args.igtl_control.then_some(args.igtl_viewer_port),
        faults: args.faults.iter().map(ToString::to_string).collect(),
        brp_dialect: args
            .igtl_control
            .then(|| args.brp_dialect.name().to_string()),
        ros2: Ros2Run {
            graph: args.ros2,
            control: args.ros2_control,
            bag: args.bag.clone(),
        },
        warmup_s: args.warmup_s,
        calibration_errors_vs_truth: calibrated.errors_vs_truth,
    }
}

/// Starts the processes, watches them until the run ends, stops them and
/// reports. The supervisor and the launcher's node are gone when it returns.
fn supervise(
    args: &RunArgs,
    services: &Services,
    binaries: Binaries,
    dir: &Path,
    calibrated: &Calibrated,
    (tracking_delay_ms, timed): (f64, Option<&TimedTracker>),
    transmissions: &Transmissions,
) -> Result<bool> {
    let flags = ChildFlags::of(args, dir, calibrated, tracking_delay_ms, transmissions)?;
    let setup = run_setup(
        args,
        (services, dir),
        calibrated,
        (tracking_delay_ms, timed),
        transmissions,
    );
    // Consumers first; the feed waits for registration and the launcher.
    let node = Rc::new(services.node("guidance")?);
    let mut witnesses = Witnesses::open(&node, services)?;
    let mut children = Supervisor::new(binaries, dir, services.prefix(), args.wait, args.placement);
    let mut audit = Audit::default();
    start_children(
        args,
        services,
        &node,
        &mut children,
        &mut witnesses,
        &mut audit,
        &flags,
    )?;
    // The launcher's own place, once its children are started with theirs
    // (they would inherit it); the CPUs counted before it pins itself.
    let cores = guidance::supervisor::available_cores();
    let launcher_placed = place_launcher(args.placement, cores)?;
    let keep_awake = keep_pipeline_awake(args, cores)?;
    let watched = watch(args, &node, &mut children, &mut witnesses, &mut audit)?;
    let child_reports = stop_children(&mut children, &mut witnesses, &mut audit, &watched)?;
    let kept_awake = keep_awake.map(KeepAwake::finish);
    // Whatever a killed child left in iceoryx2 goes while a node is there to
    // do it.
    node.try_cleanup_dead_nodes();

    let account = audit.finish();
    let stats = children_stats(&children);
    let controller: Option<ControllerFigures> = report::figures_of(&stats).cloned();
    let plant = report::figures_of::<FeedFigures>(&stats).and_then(|f| f.plant.clone());
    let (mut report, histograms) = report::build(
        &stats,
        &account.joint_states_by_publisher,
        child_reports,
        Some(RunSection {
            setup,
            launcher_placement: launcher_placed,
            kept_awake,
            duration_s: watched.duration_s,
            igtl_control_exposure: control_exposure(args).ok().flatten(),
            interrupted: watched.interrupted,
            restarts: audit.restarts.clone(),
            memory: watched.memory.clone(),
            audit: account.clone(),
            holds: controller.as_ref().map(|c| c.holds),
            stops: plant.as_ref().map(|p| p.stops.clone()),
            drive_faults: controller.as_ref().map(|c| c.faults.clone()),
            drive_fault_at_exit: controller.as_ref().and_then(|c| c.fault_at_exit.clone()),
            faults_struck: plant.as_ref().map(|p| p.faults.clone()),
            needle_insertions: plant.and_then(|p| p.needle_insertions),
        }),
    );
    complete_from_the_streams(&mut report, &watched, &audit, &account);
    let mut lines = report::run_lines(&audit.restarts, &account, &watched.memory, args.warmup_s);
    let insertions = report
        .run
        .as_ref()
        .and_then(|r| r.needle_insertions.as_deref());
    lines.push_str(&report::needle_line(insertions));
    print_tables(&format!("{}{lines}", report.tables()))?;
    if let Some(path) = &args.report {
        write_report(path, &report, &histograms)?;
    }
    Ok(report.children.iter().all(|c| c.clean))
}

/// How each process of the pipeline waits, for the report.
fn waits_of(choice: WaitChoice, placement: Placement) -> BTreeMap<String, String> {
    let cores = guidance::supervisor::available_cores();
    PIPELINE
        .into_iter()
        .map(|p| {
            (
                p.to_string(),
                placement.wait_of(p, cores, choice).name().to_string(),
            )
        })
        .collect()
}

/// The pollers that keep the pipeline's CPUs awake, as `--pipeline-idle`
/// says (none for `halt`, or a placement that pins nothing).
fn keep_pipeline_awake(args: &RunArgs, cores: usize) -> Result<Option<KeepAwake>> {
    Ok(match args.pipeline_idle {
        PipelineIdle::Poll => Some(KeepAwake::start(&args.placement.pipeline_cpus(cores))?),
        PipelineIdle::Halt => None,
    })
}

/// Places the launcher itself as `placement` says of it.
fn place_launcher(placement: Placement, cores: usize) -> Result<transport::placement::Applied> {
    Ok(transport::placement::apply(placement.of(
        "guidance",
        cores,
        WaitMode::Block,
    ))?)
}

/// The stats each child wrote at exit (a process killed with SIGKILL wrote
/// none).
fn children_stats(children: &Supervisor) -> Vec<ProcessStats> {
    children
        .children()
        .iter()
        .filter(|c| c.stats.exists())
        .filter_map(|c| {
            ProcessStats::read(&c.stats)
                .inspect_err(|e| eprintln!("guidance: the {} stats do not read: {e}", c.name))
                .ok()
        })
        .collect()
}

/// The flags the children share: the calibration, the configuration and
/// the targets (the built-in ones written to the run's directory when none
/// are given and the run does not serve the navigation).
struct ChildFlags {
    /// The run's directory (where the bridge writes its port).
    run_dir: PathBuf,
    calibration: String,
    config: Vec<String>,
    targets: Vec<String>,
    /// The controller's servo, tracking delay and transmissions.
    servo: Vec<String>,
    /// The robot configuration, read.
    robot_config: RobotConfig,
}

impl ChildFlags {
    fn of(
        args: &RunArgs,
        dir: &Path,
        calibrated: &Calibrated,
        tracking_delay_ms: f64,
        transmissions: &Transmissions,
    ) -> Result<Self> {
        let path = |p: &Path| p.display().to_string();
        let targets = match &args.targets {
            Some(t) => Some((t.clone(), args.target_frame)),
            None if args.serving() => None,
            None => {
                let t = dir.join("targets.csv");
                std::fs::write(&t, guidance::built_in_targets_csv())
                    .context("cannot write the built-in targets")?;
                Some((t, TargetFrame::Robot))
            }
        };
        Ok(Self {
            run_dir: dir.to_path_buf(),
            robot_config: RobotConfig::read_file(args.config.as_deref())?,
            calibration: path(&calibrated.calibration),
            config: args
                .config
                .iter()
                .flat_map(|c| ["--config".to_string(), path(c)])
                .collect(),
            targets: targets
                .iter()
                .flat_map(|(t, frame)| {
                    [
                        "--targets".to_string(),
                        path(t),
                        "--target-frame".into(),
                        frame.name().into(),
                    ]
                })
                .collect(),
            servo: [
                vec![
                    "--servo".into(),
                    args.servo_mode().name().into(),
                    "--tracking-delay-ms".into(),
                    tracking_delay_ms.to_string(),
                ],
                transmissions
                    .file
                    .iter()
                    .flat_map(|f| ["--transmissions".to_string(), path(f)])
                    .collect(),
                args.needle_strategy
                    .iter()
                    .flat_map(|k| ["--needle-strategy".to_string(), k.name().into()])
                    .collect(),
                args.no_start_up_test
                    .then(|| "--no-start-up-test".to_string())
                    .into_iter()
                    .collect(),
            ]
            .concat(),
        })
    }
}

/// Starts registration, the controller and (with `--igtl`) the bridge,
/// waits until they are connected, then starts the feed and waits for its
/// first sample.
fn start_children(
    args: &RunArgs,
    services: &Services,
    node: &Node<Events>,
    children: &mut Supervisor,
    witnesses: &mut Witnesses,
    audit: &mut Audit,
    flags: &ChildFlags,
) -> Result<()> {
    let interrupted = || terminating(node);
    let run_with_calibration = || -> Vec<String> {
        vec![
            "run".into(),
            "--calibration".into(),
            flags.calibration.clone(),
        ]
    };
    children.spawn(
        Process::Registration,
        [run_with_calibration(), flags.config.clone()].concat(),
    )?;
    children.spawn(
        Process::Controller,
        [
            run_with_calibration(),
            flags.targets.clone(),
            flags.config.clone(),
            flags.servo.clone(),
        ]
        .concat(),
    )?;
    if let Some(port) = args.igtl {
        start_bridge(args, port, children, flags, &interrupted)?;
    }
    if args.ros_bridge() {
        start_ros_bridge(args, children, flags, &interrupted)?;
    }
    // Registration and the launcher's witness on the markers; controller,
    // the witness and the bridges on the poses; controller, the witness
    // and the ROS bridge on the joint states.
    let pose_subscribers = 2 + usize::from(args.igtl.is_some()) + usize::from(args.ros_bridge());
    let joint_state_subscribers = args.backend().joint_state_subscribers(args.ros_bridge());
    children.wait_until(
        "wait for the pipeline to connect",
        START_UP_TIMEOUT,
        interrupted,
        || {
            services
                .connected(node, 2, pose_subscribers, joint_state_subscribers)
                .map_err(|e| e.to_string())
        },
    )?;
    // Registration and the launcher's witness listen before the feed starts.
    args.backend()
        .start_feed(children, &flags.robot_config, &flags.config, 2)?;
    children.wait_until(
        "wait for the first marker sample",
        START_UP_TIMEOUT,
        interrupted,
        || {
            witnesses.drain_into(audit).map_err(|e| e.to_string())?;
            Ok(audit.published() > 0)
        },
    )?;
    Ok(())
}

/// Starts the OpenIGTLink bridge on `port` and waits until it listens.
fn start_bridge(
    args: &RunArgs,
    port: u16,
    children: &mut Supervisor,
    flags: &ChildFlags,
    interrupted: &impl Fn() -> bool,
) -> Result<()> {
    let port_file = flags.run_dir.join("igtl-port");
    let _ = std::fs::remove_file(&port_file);
    let mut bridge_args = vec![
        "--calibration".to_string(),
        flags.calibration.clone(),
        "--port".into(),
        port.to_string(),
        "--rate".into(),
        args.igtl_rate.to_string(),
        "--port-file".into(),
        port_file.display().to_string(),
    ];
    if args.igtl_every_sample {
        bridge_args.push("--every-sample".into());
    }
    let viewer_port_file = flags.run_dir.join("igtl-viewer-port");
    if args.igtl_control {
        let _ = std::fs::remove_file(&viewer_port_file);
        bridge_args.extend([
            "--control".into(),
            "--viewer-port".into(),
            args.igtl_viewer_port.to_string(),
            "--viewer-port-file".into(),
            viewer_port_file.display().to_string(),
        ]);
    }
    bridge_args.extend([
        "--brp-dialect".into(),
        args.brp_dialect.name().into(),
        "--bind".into(),
        args.bind.to_string(),
    ]);
    if args.insecure_network {
        bridge_args.push("--insecure-network".into());
    }
    bridge_args.extend(bridge_tls_args(args));
    if let Some(v) = args.header_version {
        bridge_args.extend(["--header-version".into(), v.to_string()]);
    }
    bridge_args.extend(flags.config.clone());
    children.spawn(Process::IgtlBridge, bridge_args)?;
    let mut listening = 0;
    children.wait_until(
        &format!("igtl-bridge listening on port {port}"),
        START_UP_TIMEOUT,
        interrupted,
        || {
            listening = std::fs::read_to_string(&port_file)
                .ok()
                .and_then(|t| t.trim().parse::<u16>().ok())
                .unwrap_or(0);
            Ok(listening != 0)
        },
    )?;
    if args.igtl_control {
        let viewers = std::fs::read_to_string(&viewer_port_file).unwrap_or_default();
        eprintln!(
            "guidance: OpenIGTLink control port {}:{listening} (the navigation's protocol only: 3D Slicer's ProstateBRP module connects here)",
            args.bind
        );
        eprintln!(
            "guidance: OpenIGTLink viewers' port {}:{} (3D Slicer: OpenIGTLinkIF, a client connector to this port, for the robot's transforms and status)",
            args.bind,
            viewers.trim()
        );
    } else {
        eprintln!(
            "guidance: OpenIGTLink server on {}:{listening} (3D Slicer: OpenIGTLinkIF, a client connector to this port)",
            args.bind
        );
    }
    if args.serving() {
        eprintln!(
            "guidance: serving the navigation ({} dialect): the robot waits for its commands; Ctrl-C ends the run",
            args.brp_dialect.name()
        );
    }
    Ok(())
}

/// Starts the ROS 2 bridge and waits until its topics are offered.
fn start_ros_bridge(
    args: &RunArgs,
    children: &mut Supervisor,
    flags: &ChildFlags,
    interrupted: &impl Fn() -> bool,
) -> Result<()> {
    let mut bridge_args = vec![
        "--calibration".to_string(),
        flags.calibration.clone(),
        "--joint-rate".into(),
        args.ros2_joint_rate.to_string(),
    ];
    bridge_args.extend(args.backend().ros_bridge_flags());
    if args.ros2_control {
        bridge_args.push("--control".into());
    }
    if args.ros2_network {
        bridge_args.push("--network".into());
    }
    if let Some(bag) = &args.bag {
        // The bridge's working directory is the launcher's; made absolute
        // so its log names the file wherever it is read.
        let bag = std::path::absolute(bag).with_context(|| format!("--bag {}", bag.display()))?;
        bridge_args.extend(["--bag".into(), bag.display().to_string()]);
    }
    bridge_args.extend(flags.config.clone());
    live_robot::start_ros_bridge(children, &flags.run_dir, bridge_args, interrupted)?;
    if args.serving() && args.ros2_control {
        eprintln!(
            "guidance: serving the ROS 2 graph: the robot waits for /desired_position; Ctrl-C ends the run"
        );
    }
    Ok(())
}

/// Stops the children in pipeline order, so each consumer drains what its
/// source sent; iceoryx2 drops what a departed publisher sent and no one
/// took, so the witnesses are read while each process drains and leaves.
/// How each ended; a child that died is told with its last words.
fn stop_children(
    children: &mut Supervisor,
    witnesses: &mut Witnesses,
    audit: &mut Audit,
    watched: &Watched,
) -> Result<Vec<ChildReport>> {
    let ended = children.stop_in_order(&STOP_ORDER, Duration::from_secs(5), || {
        let _ = witnesses.drain_into(audit);
    });
    witnesses.drain_into(audit)?;
    let reports = ended
        .iter()
        .map(|e| {
            // A child that ended by itself is clean when it was done (the
            // controller) or stopping was asked of everyone (Ctrl-C reaches
            // the whole process group).
            let expected = e.was_running
                || (e.status.success() && (e.name == Process::Controller || watched.interrupted));
            let clean = expected && (e.status.success() || e.status.code().is_none());
            ChildReport {
                process: e.name.to_string(),
                status: describe(&e.status),
                clean: clean && watched.died.is_none_or(|(n, _)| n != e.name),
                restarts: e.restarts,
            }
        })
        .collect();
    if let Some((name, status)) = watched.died {
        let words = children
            .child(name)
            .map(|c| c.last_lines(10))
            .unwrap_or_default();
        eprintln!(
            "guidance: {name} died ({}); the last lines of its log:\n{words}",
            describe(&status)
        );
    }
    Ok(reports)
}

/// What the processes' own stats cannot say after a restart: targets a
/// killed controller had finished (known from its events), and, since a
/// killed process's counts died with it, the launcher's account of the
/// streams, which covers the whole run.
fn complete_from_the_streams(
    report: &mut report::Report,
    watched: &Watched,
    audit: &Audit,
    account: &guidance::audit::AuditSummary,
) {
    let reported: Vec<u32> = report.targets.iter().map(|t| t.id).collect();
    let earlier: Vec<report::TargetReport> = watched
        .target_events
        .iter()
        .filter(|e| !reported.contains(&e.target_id))
        .map(report::TargetReport::from_event)
        .collect();
    report.targets.splice(0..0, earlier);
    if !audit.restarts.is_empty() {
        report.samples = report::SampleReport {
            published: account.published,
            processed: account.processed,
            superseded: account.superseded,
            rejected: account.rejected.clone(),
            lost: account.in_gaps,
            lost_at_end: 0,
        };
    }
}

/// Writes the report JSON to `path`, and each hop's histogram beside it.
fn write_report(
    path: &Path,
    report: &report::Report,
    histograms: &BTreeMap<String, Latency>,
) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let text = serde_json::to_string_pretty(report).context("report")?;
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    for (hop, h) in histograms {
        let file = path.with_extension(format!("{hop}.hdr.txt"));
        std::fs::write(&file, h.percentile_distribution())
            .with_context(|| format!("cannot write {}", file.display()))?;
    }
    eprintln!("guidance: report in {}", path.display());
    Ok(())
}

/// Writes the run's tables to stdout. A reader that went away (`guidance run
/// | head`) is not a failure of the run: the report file is still written.
fn print_tables(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other.context("cannot write the tables to stdout"),
    }
}

/// What the watch saw.
struct Watched {
    died: Option<(Process, std::process::ExitStatus)>,
    interrupted: bool,
    duration_s: f64,
    target_events: Vec<TargetEvent>,
    memory: BTreeMap<Process, Memory>,
}

/// Watches the run until the controller is done, the duration passes, a
/// child dies past its restarts, or Ctrl-C: a live status line, the
/// launcher's account, restarts and memory readings.
fn watch(
    args: &RunArgs,
    node: &Node<Events>,
    children: &mut Supervisor,
    witnesses: &mut Witnesses,
    audit: &mut Audit,
) -> Result<Watched> {
    let mut watch = Watch::new(args);
    let period = witness_period(args.scanner.rate);
    loop {
        std::thread::sleep(period);
        if stop_requested() || terminating(node) {
            watch.watched.interrupted = true;
            break;
        }
        watch.take_streams(witnesses, audit)?;
        watch.draw();
        if watch.on_death(args, children, audit) {
            break;
        }
        watch.restart_the_due(args, node, children, audit)?;
        watch.read_memory(args, children);
        if watch.start.elapsed().as_secs_f64() >= args.duration_s() {
            break;
        }
    }
    watch.bar.finish_and_clear();
    watch.watched.duration_s = watch.start.elapsed().as_secs_f64();
    Ok(watch.watched)
}

/// The watch's state between its rounds.
struct Watch {
    bar: indicatif::ProgressBar,
    start: Instant,
    /// The control path as the launcher's witness sees it, for the status line.
    control_path: Latency,
    last: Option<JointSetpoint>,
    last_draw: Instant,
    watched: Watched,
    /// The audit's entry of each death not yet restarted, by process.
    open_deaths: BTreeMap<Process, usize>,
    last_memory_reading: Instant,
    restart_delay: Duration,
}

impl Watch {
    fn new(args: &RunArgs) -> Self {
        Self {
            bar: if args.quiet {
                indicatif::ProgressBar::hidden()
            } else {
                indicatif::ProgressBar::new_spinner()
            },
            start: Instant::now(),
            control_path: Latency::default(),
            last: None,
            last_draw: Instant::now(),
            watched: Watched {
                died: None,
                interrupted: false,
                duration_s: 0.0,
                target_events: Vec::new(),
                memory: BTreeMap::new(),
            },
            open_deaths: BTreeMap::new(),
            last_memory_reading: Instant::now(),
            restart_delay: Duration::from_secs_f64(args.restart_delay_ms / 1e3),
        }
    }

    /// The witnesses' streams into the audit, the setpoints into the status
    /// line, the target events kept.
    fn take_streams(&mut self, witnesses: &mut Witnesses, audit: &mut Audit) -> Result<()> {
        witnesses.drain_into(audit)?;
        while let Some(sp) = witnesses.setpoints.try_receive()? {
            if sp.acquired_ns != 0 {
                self.control_path
                    .record_between(sp.acquired_ns, sp.commanded_ns);
            }
            audit.setpoint(sp.commanded_ns, sp.acquired_ns, sp.status());
            self.last = Some(sp);
        }
        while let Some(e) = witnesses.target_events.try_receive()? {
            self.watched.target_events.push(e);
        }
        Ok(())
    }

    /// The live status line, ten times a second.
    fn draw(&mut self) {
        if self.last_draw.elapsed() > Duration::from_millis(100) {
            self.last_draw = Instant::now();
            self.bar.set_message(status_line(
                self.start,
                self.last.as_ref(),
                &self.control_path,
            ));
            self.bar.tick();
        }
    }

    /// A child that ended: the controller done ends the run, one past its
    /// restarts ends it as died; any other is marked down for a restart.
    /// Whether the run ends.
    fn on_death(&mut self, args: &RunArgs, children: &mut Supervisor, audit: &mut Audit) -> bool {
        let Some(c) = children.newly_ended() else {
            return false;
        };
        let status = c.poll().expect("ended");
        if c.name == Process::Controller && status.success() {
            return true;
        }
        if c.restarts >= args.restart_limit {
            self.watched.died = Some((c.name, status));
            return true;
        }
        let at_s = self.start.elapsed().as_secs_f64();
        c.down = Some(Down { at_s, status });
        let name = c.name;
        self.open_deaths.insert(
            name,
            audit.died(Restart::death(
                name,
                describe(&status),
                at_s,
                shared_types::clock::monotonic_ns(),
            )),
        );
        self.bar.suspend(|| {
            eprintln!(
                "guidance: {name} died ({}) at {at_s:.2} s; restarting in {} ms",
                describe(&status),
                args.restart_delay_ms
            )
        });
        false
    }

    /// Restarts a child whose restart delay has passed, once what the dead
    /// process left in shared memory is cleared; a controller resumes at
    /// the first target it had not finished.
    fn restart_the_due(
        &mut self,
        args: &RunArgs,
        node: &Node<Events>,
        children: &mut Supervisor,
        audit: &mut Audit,
    ) -> Result<()> {
        let Some(name) =
            children.due_for_restart(self.start.elapsed().as_secs_f64(), self.restart_delay)
        else {
            return Ok(());
        };
        let cleaned = node.try_cleanup_dead_nodes();
        let extra = if name == Process::Controller {
            vec![
                "--skip-targets".to_string(),
                self.watched.target_events.len().to_string(),
            ]
        } else {
            Vec::new()
        };
        let restarts = children.restart(name, &extra)?;
        if let Some(m) = self.watched.memory.get_mut(&name) {
            m.restarted();
        }
        if let Some(i) = self.open_deaths.remove(&name) {
            audit.restarted(i, self.start.elapsed().as_secs_f64(), cleaned.cleanups);
        }
        self.bar.suspend(|| {
            eprintln!(
                "guidance: {name} restarted ({restarts} of {}); {} dead node(s) cleaned up",
                args.restart_limit, cleaned.cleanups
            )
        });
        Ok(())
    }

    /// Each running process's resident memory, once a second.
    fn read_memory(&mut self, args: &RunArgs, children: &Supervisor) {
        if self.last_memory_reading.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last_memory_reading = Instant::now();
        let t = self.start.elapsed().as_secs_f64();
        let running = children
            .children()
            .iter()
            .filter(|c| c.down.is_none())
            .map(|c| (c.name, c.pid()));
        for (name, pid) in running.chain([(Process::Guidance, std::process::id())]) {
            if let Some(kib) = guidance::audit::rss_kib(pid) {
                self.watched
                    .memory
                    .entry(name)
                    .or_default()
                    .read(t, kib, args.warmup_s);
            }
        }
    }
}

fn status_line(start: Instant, last: Option<&JointSetpoint>, control_path: &Latency) -> String {
    let t = start.elapsed().as_secs_f64();
    match last {
        Some(sp) => format!(
            "{t:5.1} s | sample {} | target {} {} | tracked error {:.3} mm | p99 acquired→setpoint {:.1} µs",
            sp.source_seq,
            sp.target_id,
            sp.status().map_or("?", SetpointStatus::name),
            sp.predicted_tip_error_mm,
            control_path.quantile(0.99) as f64 / 1000.0
        ),
        None => format!("{t:5.1} s | waiting for the first setpoint"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_witnesses_are_read_before_a_quarter_of_their_buffer_fills() {
        // At MRI rates and the encoders' fastest, every 5 ms.
        assert_eq!(witness_period(500.0), Duration::from_millis(5));
        // At 100 kHz tracking, 64 samples come in 0.64 ms.
        assert_eq!(witness_period(100_000.0), Duration::from_micros(640));
        for rate in [1.0_f64, 1_000.0, 20_000.0, 100_000.0] {
            let fastest = rate.max(robot_model::MAX_ENCODER_RATE_HZ);
            let arriving = witness_period(rate).as_secs_f64() * fastest;
            assert!(
                arriving <= transport::services::SUBSCRIBER_BUFFER as f64 / 4.0 + 1e-9,
                "{rate} Hz: {arriving} samples between reads"
            );
        }
    }
}
