//! `guidance run`: calibrate the simulated robot, run tracker-feed,
//! registration and controller over shared memory, watch, stop, report.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

mod bench_cmd;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use guidance::report::{self, ChildReport};
use robot_model::RobotConfig;
use shared_types::stats::{Latency, ProcessStats};
use shared_types::transport::{Inbox, Services, WaitMode, WaitOutcome, terminating};
use shared_types::wire::{JointSetpoint, MarkerSample, PoseEstimate, SetpointStatus, TargetEvent};

#[derive(Parser)]
#[command(
    name = "guidance",
    version,
    about = "needle-bridge: the guidance loop, end to end"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Calibrate the simulated robot, then run the loop on the targets until
    /// every one is done (or the duration), and report.
    Run(RunArgs),
    /// Benchmark the pipeline's latency over iceoryx2, crossbeam, Unix sockets
    /// and TCP, side by side in one run.
    Bench(bench_cmd::BenchArgs),
    /// One stage of the benchmark as a process (started by `bench`).
    #[command(hide = true)]
    BenchStage(bench_cmd::StageArgs),
}

/// Which frame a targets file is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum FrameArg {
    Scanner,
    Robot,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Stop after this many seconds even if targets remain.
    #[arg(long, default_value_t = 120.0)]
    duration: f64,
    /// Targets CSV `id,x_mm,y_mm,z_mm`; without it, built-in targets (robot
    /// frame) that show the workspace, one of them out of reach.
    #[arg(long)]
    targets: Option<PathBuf>,
    /// The frame of --targets.
    #[arg(long, value_enum, default_value_t = FrameArg::Scanner)]
    target_frame: FrameArg,
    /// Tracking rate (marker samples per second).
    #[arg(long, default_value_t = 500.0)]
    rate: f64,
    /// Write the report JSON here, and each hop's percentile distribution beside it.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Robot configuration (TOML): limits, servo, gates, simulated plant errors.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run the controller open loop (for comparison).
    #[arg(long)]
    open_loop: bool,
    /// How the processes wait for input.
    #[arg(long, value_enum, default_value_t = WaitMode::Block)]
    wait: WaitMode,
    /// Keep the calibration, stats and logs here (default: a new directory under the system's temp dir).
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
}

fn main() -> std::process::ExitCode {
    let result = match Cli::parse().command {
        Cmd::Run(args) => run(&args),
        Cmd::Bench(args) => bench_cmd::bench(&args).map(|()| true),
        Cmd::BenchStage(args) => bench_cmd::stage_process(&args).map(|()| true),
    };
    match result {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => std::process::ExitCode::from(2),
        Err(e) => {
            eprintln!("guidance: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// The binaries beside this one.
fn sibling(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot find the guidance executable")?;
    let path = exe
        .parent()
        .map(|d| d.join(name))
        .context("executable has no directory")?;
    if !path.exists() {
        bail!(
            "{} not found beside guidance; build the whole workspace (cargo build --release)",
            path.display()
        );
    }
    Ok(path)
}

/// Runs a step of the setup to completion; fails with its stderr.
fn step(name: &str, args: &[String]) -> Result<Vec<u8>> {
    let out = Command::new(sibling(name)?)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("cannot run {name}"))?;
    if !out.status.success() {
        bail!(
            "{name} {} failed ({}):\n{}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(out.stdout)
}

struct Running {
    name: &'static str,
    child: Child,
    status: Option<ExitStatus>,
    stats: PathBuf,
    log: PathBuf,
    args: Vec<String>,
    restarts: u32,
    /// Died and waiting to be started again: when it died (s, ns) and how.
    down: Option<(f64, u64, ExitStatus)>,
}

impl Running {
    fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    /// Asks the process to stop (SIGINT), waits (calling `meanwhile` every
    /// 5 ms), and kills it after `grace`.
    fn stop(&mut self, grace: Duration, mut meanwhile: impl FnMut()) -> ExitStatus {
        if let Some(s) = self.poll() {
            return s;
        }
        let pid = rustix::process::Pid::from_child(&self.child);
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::INT);
        let start = Instant::now();
        while start.elapsed() < grace {
            meanwhile();
            if let Some(s) = self.poll() {
                return s;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let s = self.child.wait().expect("wait for a killed child");
        self.status = Some(s);
        s
    }
}

fn start_child(name: &str, args: &[String], log: &Path, append: bool) -> Result<Child> {
    let log_file = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(log)
        .with_context(|| format!("cannot create {}", log.display()))?;
    Command::new(sibling(name)?)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log_file)
        .spawn()
        .with_context(|| format!("cannot start {name}"))
}

impl Running {
    /// Starts the process again with its arguments and `extra`, its log
    /// continued.
    fn restart(&mut self, extra: &[String]) -> Result<()> {
        let args = [self.args.clone(), extra.to_vec()].concat();
        self.child = start_child(self.name, &args, &self.log, true)?;
        self.status = None;
        self.down = None;
        self.restarts += 1;
        Ok(())
    }
}

fn spawn(
    name: &'static str,
    mut args: Vec<String>,
    dir: &Path,
    prefix: &str,
    wait: WaitMode,
) -> Result<Running> {
    let stats = dir.join(format!("{name}.stats.json"));
    let log = dir.join(format!("{name}.log"));
    args.extend([
        "--prefix".into(),
        prefix.into(),
        "--wait".into(),
        match wait {
            WaitMode::Block => "block".into(),
            WaitMode::Spin => "spin".into(),
        },
        "--stats".into(),
        stats.display().to_string(),
    ]);
    let child = start_child(name, &args, &log, false)?;
    Ok(Running {
        name,
        child,
        status: None,
        stats,
        log,
        args,
        restarts: 0,
        down: None,
    })
}

fn describe(s: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => s.to_string(),
    }
}

fn run(args: &RunArgs) -> Result<bool> {
    // Under `cargo run`, make sure the process binaries beside this one are
    // built and current (cargo builds only the launcher itself).
    if let Some(cargo) = std::env::var_os("CARGO") {
        let exe = std::env::current_exe().context("cannot find the guidance executable")?;
        let bin_dir = exe.parent().context("executable has no directory")?;
        let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        if workspace.join("Cargo.toml").exists() {
            eprintln!("guidance: building the process binaries (cargo build --bins)…");
            guidance::build_binaries(&cargo, &workspace, bin_dir, false)
                .map_err(anyhow::Error::msg)?;
        }
    }
    let config = RobotConfig::read_file(args.config.as_deref())?;
    if !(args.restart_delay_ms.is_finite() && args.restart_delay_ms >= 0.0) {
        bail!(
            "--restart-delay-ms {}: expected a time ≥ 0",
            args.restart_delay_ms
        );
    }
    if args.wait == WaitMode::Spin {
        // registration, controller and both threads of the simulated plant.
        const SPINNERS: usize = 4;
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cores < SPINNERS {
            eprintln!(
                "guidance: warning: --wait spin runs {SPINNERS} busy-polling threads on {cores} cores; they take turns \
                 by the scheduler's time slice, so latencies will be milliseconds, not microseconds"
            );
        }
    }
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
    let path = |p: &Path| p.display().to_string();
    let config_args: Vec<String> = args
        .config
        .iter()
        .flat_map(|c| ["--config".to_string(), path(c)])
        .collect();

    // 1. A simulated calibration recording of the same robot the plant simulates.
    let plant = config.plant;
    let rec = dir.join("calibration-recording");
    let synth = step(
        "tracker-feed",
        &[
            "synth-calibration".into(),
            "--json".into(),
            "--out-dir".into(),
            path(&rec),
            "--seed".into(),
            plant.seed.to_string(),
            "--markers".into(),
            plant.markers.to_string(),
            "--exit-angle-deg".into(),
            config.exit_angle_deg.to_string(),
            "--noise-mm".into(),
            plant.marker_noise_mm.to_string(),
        ],
    )?;
    let files: serde_json::Value =
        serde_json::from_slice(&synth).context("synth-calibration output")?;
    // 2. Calibrate from it.
    let calibration = dir.join("calibration.json");
    let mut cal_args = vec!["calibrate".to_string(), "--json".into()];
    for s in files["sweeps"].as_array().into_iter().flatten() {
        cal_args.extend(["--sweep".into(), s.as_str().unwrap_or_default().into()]);
    }
    cal_args.extend([
        "--needle".into(),
        files["needle"].as_str().unwrap_or_default().into(),
        "--truth".into(),
        files["truth"].as_str().unwrap_or_default().into(),
        "--out".into(),
        path(&calibration),
    ]);
    let cal_out: serde_json::Value =
        serde_json::from_slice(&step("registration", &cal_args)?).context("calibrate output")?;
    let cal_errors = cal_out["errors_vs_truth"].clone();
    eprintln!(
        "guidance: calibrated from {} sweeps: axis {:.4}°, origin {:.3} mm, exit angle {:.4}° from the truth",
        files["sweeps"].as_array().map_or(0, Vec::len),
        cal_errors["axis_deg"].as_f64().unwrap_or(f64::NAN),
        cal_errors["origin_mm"].as_f64().unwrap_or(f64::NAN),
        cal_errors["exit_angle_deg"].as_f64().unwrap_or(f64::NAN),
    );

    // 3. Targets.
    let (targets, frame) = match &args.targets {
        Some(t) => (t.clone(), args.target_frame),
        None => {
            let t = dir.join("targets.csv");
            std::fs::write(&t, guidance::built_in_targets_csv())
                .context("cannot write the built-in targets")?;
            (t, FrameArg::Robot)
        }
    };

    // 4. The three processes: consumers first, the feed waits for registration.
    let services = Services::new(&prefix);
    let node = services.node("guidance")?;
    let monitor = Inbox::<JointSetpoint>::open(&node, &services.setpoints())?;
    // The launcher's own witnesses (guidance::audit): they outlive a killed process.
    let marker_witness =
        Inbox::<MarkerSample>::open_for(&node, &services.markers(), WaitMode::Spin)?;
    let pose_witness = Inbox::<PoseEstimate>::open_for(&node, &services.poses(), WaitMode::Spin)?;
    let target_witness =
        Inbox::<TargetEvent>::open_for(&node, &services.target_events(), WaitMode::Spin)?;
    let mut children = vec![
        spawn(
            "registration",
            [
                vec!["run".into(), "--calibration".into(), path(&calibration)],
                config_args.clone(),
            ]
            .concat(),
            &dir,
            &prefix,
            args.wait,
        )?,
        spawn(
            "controller",
            [
                vec![
                    "run".into(),
                    "--calibration".into(),
                    path(&calibration),
                    "--targets".into(),
                    path(&targets),
                    "--target-frame".into(),
                    match frame {
                        FrameArg::Scanner => "scanner".into(),
                        FrameArg::Robot => "robot".into(),
                    },
                ],
                config_args.clone(),
                if args.open_loop {
                    vec!["--open-loop".into()]
                } else {
                    vec![]
                },
            ]
            .concat(),
            &dir,
            &prefix,
            args.wait,
        )?,
    ];
    if let Some(port) = args.igtl {
        let mut bridge_args = vec![
            "--calibration".to_string(),
            path(&calibration),
            "--port".into(),
            port.to_string(),
            "--rate".into(),
            args.igtl_rate.to_string(),
        ];
        if args.igtl_every_sample {
            bridge_args.push("--every-sample".into());
        }
        // The port actually listened on (--igtl 0 lets the bridge pick one).
        let port_file = dir.join("igtl-port");
        let _ = std::fs::remove_file(&port_file);
        bridge_args.extend(["--port-file".into(), path(&port_file)]);
        bridge_args.extend(config_args.clone());
        let mut bridge = spawn("igtl-bridge", bridge_args, &dir, &prefix, args.wait)?;
        let start = Instant::now();
        let listening = loop {
            if let Some(p) = std::fs::read_to_string(&port_file)
                .ok()
                .and_then(|t| t.trim().parse::<u16>().ok())
            {
                break p;
            }
            if bridge.poll().is_some() || start.elapsed() > Duration::from_secs(30) {
                bail!(
                    "igtl-bridge did not start listening on port {port}:\n{}",
                    tail(&std::fs::read_to_string(&bridge.log).unwrap_or_default(), 5)
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        children.push(bridge);
        eprintln!(
            "guidance: OpenIGTLink server on 127.0.0.1:{listening} (3D Slicer: OpenIGTLinkIF, a client connector to this port)"
        );
    }
    // Registration, controller and the bridge, besides the launcher's witnesses.
    let pose_subscribers = 2 + usize::from(args.igtl.is_some());
    services
        .wait_until_connected(&node, 2, pose_subscribers, Duration::from_secs(30))
        .map_err(|e| {
            let logs: String = children
                .iter()
                .map(|c| {
                    format!(
                        "\n{}: {}",
                        c.name,
                        tail(&std::fs::read_to_string(&c.log).unwrap_or_default(), 5)
                    )
                })
                .collect();
            anyhow::anyhow!("{e}{logs}")
        })?;
    children.push(spawn(
        "tracker-feed",
        [
            vec![
                "sim".into(),
                "--rate".into(),
                args.rate.to_string(),
                // Registration and the launcher's witness.
                "--wait-for-subscribers".into(),
                "2".into(),
            ],
            config_args.clone(),
        ]
        .concat(),
        &dir,
        &prefix,
        args.wait,
    )?);

    // 5. Watch: a live status line from the setpoints, until the controller is
    //    done, the duration passes, a child dies or Ctrl-C.
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new_spinner()
    };
    let start = Instant::now();
    let mut control_path = Latency::default();
    let mut last: Option<JointSetpoint> = None;
    let mut last_draw = Instant::now();
    let mut died: Option<(&'static str, ExitStatus)> = None;
    let mut interrupted = false;
    let mut audit = guidance::audit::Audit::default();
    let mut target_events: Vec<TargetEvent> = Vec::new();
    let mut memory: std::collections::BTreeMap<&'static str, guidance::audit::Memory> =
        std::collections::BTreeMap::new();
    let mut last_memory_reading = Instant::now();
    loop {
        if monitor.wait(&node, WaitMode::Block, Duration::from_millis(50))?
            == WaitOutcome::Terminate
            || terminating(&node)
        {
            interrupted = true;
            break;
        }
        drain_witnesses(&mut audit, &marker_witness, &pose_witness)?;
        while let Some(sp) = monitor.try_receive()? {
            if sp.acquired_ns != 0 {
                control_path.record_between(sp.acquired_ns, sp.commanded_ns);
            }
            audit.setpoint(sp.commanded_ns, sp.acquired_ns, sp.status());
            last = Some(sp);
        }
        while let Some(e) = target_witness.try_receive()? {
            target_events.push(e);
        }
        if last_draw.elapsed() > Duration::from_millis(100) {
            last_draw = Instant::now();
            if let Some(sp) = &last {
                let status = sp.status().map_or("?", SetpointStatus::name);
                bar.set_message(format!(
                    "{:5.1} s | sample {} | target {} {status} | tracked error {:.3} mm | p99 acquired→setpoint {:.1} µs",
                    start.elapsed().as_secs_f64(),
                    sp.source_seq,
                    sp.target_id,
                    sp.predicted_tip_error_mm,
                    control_path.quantile(0.99) as f64 / 1000.0
                ));
            } else {
                bar.set_message(format!(
                    "{:5.1} s | waiting for the first setpoint",
                    start.elapsed().as_secs_f64()
                ));
            }
            bar.tick();
        }
        if let Some(c) = children
            .iter_mut()
            .find_map(|c| (c.down.is_none() && c.poll().is_some()).then_some(c))
        {
            let status = c.status.expect("polled");
            if c.name == "controller" && status.success() {
                break;
            }
            if c.restarts >= args.restart_limit {
                died = Some((c.name, status));
                break;
            }
            c.down = Some((
                start.elapsed().as_secs_f64(),
                shared_types::clock::monotonic_ns(),
                status,
            ));
            bar.suspend(|| {
                eprintln!(
                    "guidance: {} died ({}) at {:.2} s; restarting in {} ms",
                    c.name,
                    describe(&status),
                    start.elapsed().as_secs_f64(),
                    args.restart_delay_ms
                )
            });
        }
        let restart_delay = Duration::from_secs_f64(args.restart_delay_ms.max(0.0) / 1e3);
        if let Some(c) = children.iter_mut().find(|c| {
            c.down.is_some_and(|(at_s, _, _)| {
                start.elapsed().as_secs_f64() - at_s >= restart_delay.as_secs_f64()
            })
        }) {
            let (died_at_s, died_ns, status) = c.down.expect("down");
            // Clear what the dead process left in shared memory, start it again.
            let cleaned = node.try_cleanup_dead_nodes();
            let extra = if c.name == "controller" {
                vec![
                    "--skip-targets".to_string(),
                    target_events.len().to_string(),
                ]
            } else {
                Vec::new()
            };
            c.restart(&extra)?;
            if let Some(m) = memory.get_mut(c.name) {
                m.restarted();
            }
            bar.suspend(|| {
                eprintln!(
                    "guidance: {} restarted ({} of {}); {} dead node(s) cleaned up",
                    c.name, c.restarts, args.restart_limit, cleaned.cleanups
                )
            });
            audit.restart(guidance::audit::Restart {
                process: c.name.to_string(),
                status: describe(&status),
                died_at_s,
                restarted_at_s: start.elapsed().as_secs_f64(),
                dead_nodes_cleaned: cleaned.cleanups,
                hold_after_ms: None,
                held_ms: None,
                samples_in_gap: 0,
                died_ns,
            });
        }
        if last_memory_reading.elapsed() >= Duration::from_secs(1) {
            last_memory_reading = Instant::now();
            let t = start.elapsed().as_secs_f64();
            for c in children.iter().filter(|c| c.status.is_none()) {
                if let Some(kib) = guidance::audit::rss_kib(c.child.id()) {
                    memory
                        .entry(c.name)
                        .or_default()
                        .read(t, kib, args.warmup_s);
                }
            }
        }
        if start.elapsed().as_secs_f64() >= args.duration {
            break;
        }
    }
    bar.finish_and_clear();

    // 6. Stop in pipeline order, so each consumer drains what its source sent.
    let grace = Duration::from_secs(5);
    let mut reports = Vec::new();
    for name in ["tracker-feed", "registration", "controller", "igtl-bridge"] {
        let Some(c) = children.iter_mut().find(|c| c.name == name) else {
            continue;
        };
        let expected_end =
            c.status.is_none() || (name == "controller" && c.status.is_some_and(|s| s.success()));
        // iceoryx2 drops what a departed publisher sent and no one took: read
        // the witnesses while each process drains and leaves.
        let status = c.stop(grace, || {
            let _ = drain_witnesses(&mut audit, &marker_witness, &pose_witness);
        });
        let clean = expected_end && (status.success() || status.code().is_none());
        reports.push(ChildReport {
            process: name.to_string(),
            status: describe(&status),
            clean: clean && died.is_none_or(|(n, _)| n != name),
            restarts: c.restarts,
        });
    }
    if let Some((name, status)) = died {
        let c = children.iter().find(|c| c.name == name).expect("spawned");
        let log = std::fs::read_to_string(&c.log).unwrap_or_default();
        eprintln!(
            "guidance: {name} died ({}); its last words:\n{}",
            describe(&status),
            tail(&log, 10)
        );
    }
    drain_witnesses(&mut audit, &marker_witness, &pose_witness)?;
    let audit_summary = audit.finish();
    let stats: Vec<ProcessStats> = children
        .iter()
        .filter_map(|c| ProcessStats::read(&c.stats).ok())
        .collect();
    let holds = stats
        .iter()
        .find(|s| s.process == "controller")
        .map(|s| s.extra["holds"].clone());
    let (mut report, histograms) = report::build(
        &stats,
        reports,
        serde_json::json!({
            "prefix": prefix,
            "run_dir": path(&dir),
            "rate_hz": args.rate,
            "open_loop": args.open_loop,
            "wait": format!("{:?}", args.wait).to_lowercase(),
            "duration_s": start.elapsed().as_secs_f64(),
            "interrupted": interrupted,
            "restarts": audit.restarts,
            "memory": memory,
            "warmup_s": args.warmup_s,
            "audit": audit_summary,
            "calibration_errors_vs_truth": cal_errors,
            "holds": holds,
        }),
    );
    // Targets a killed controller had finished are known from its events.
    let reported: Vec<u32> = report.targets.iter().map(|t| t.id).collect();
    let earlier: Vec<report::TargetReport> = target_events
        .iter()
        .filter(|e| !reported.contains(&e.target_id))
        .map(report::TargetReport::from_event)
        .collect();
    report.targets.splice(0..0, earlier);
    if !audit.restarts.is_empty() {
        // A killed process's counts died with it: the launcher's account of
        // the streams is the one that covers the whole run.
        report.samples = report::SampleReport {
            published: audit_summary.published,
            processed: audit_summary.processed,
            superseded: audit_summary.superseded,
            rejected: audit_summary.rejected.clone(),
            lost: audit_summary.in_gaps,
            lost_at_end: 0,
        };
    }
    print!("{}", report.tables());
    let ms = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.0} ms"));
    for r in &audit.restarts {
        println!(
            "restart: {} died ({}) at {:.2} s, restarted at {:.2} s; hold {} after, moving again {} after; {} samples in the gap",
            r.process,
            r.status,
            r.died_at_s,
            r.restarted_at_s,
            ms(r.hold_after_ms),
            ms(r.held_ms),
            r.samples_in_gap
        );
    }
    let a = &audit_summary;
    println!(
        "launcher's account: {} published = {} processed + {} superseded + {} rejected {:?} + {} in restart gaps",
        a.published,
        a.processed,
        a.superseded,
        a.rejected.values().sum::<u64>(),
        a.rejected,
        a.in_gaps
    );
    if a.accounted() != a.published {
        println!(
            "launcher's account: {} samples unaccounted for",
            a.published.abs_diff(a.accounted())
        );
    }
    if memory.values().all(|m| m.readings_after_warmup == 0) {
        println!(
            "memory: the run was shorter than the {} s warm-up (--warmup-s); no growth figures",
            args.warmup_s
        );
    }
    for (name, m) in memory.iter().filter(|(_, m)| m.readings_after_warmup > 0) {
        let kib = |v: Option<u64>| v.map_or("—".to_string(), |v| format!("{v} KiB"));
        println!(
            "memory {name}: {} after the {} s warm-up, max {}, growth {} ({} readings after it)",
            kib(m.after_warmup_kib),
            args.warmup_s,
            kib(m.max_kib),
            kib(m.growth_kib),
            m.readings_after_warmup
        );
    }
    eprintln!("guidance: logs, stats and calibration in {}", dir.display());
    if let Some(path) = &args.report {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("cannot create {}", parent.display()))?;
        }
        let text = serde_json::to_string_pretty(&report).context("report")?;
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
        for (hop, h) in &histograms {
            let file = path.with_extension(format!("{hop}.hdr.txt"));
            std::fs::write(&file, h.percentile_distribution())
                .with_context(|| format!("cannot write {}", file.display()))?;
        }
        eprintln!("guidance: report in {}", path.display());
    }
    Ok(report.children.iter().all(|c| c.clean))
}

/// Takes what the launcher's witnesses of markers and poses hold.
fn drain_witnesses(
    audit: &mut guidance::audit::Audit,
    markers: &Inbox<MarkerSample>,
    poses: &Inbox<PoseEstimate>,
) -> Result<()> {
    while let Some(m) = markers.try_receive()? {
        audit.marker(m.acquired_ns);
    }
    while let Some(p) = poses.try_receive()? {
        audit.pose(p.acquired_ns, p.registered_ns, p.status());
    }
    Ok(())
}

fn tail(text: &str, lines: usize) -> String {
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}
