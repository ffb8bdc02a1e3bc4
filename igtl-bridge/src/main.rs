//! `igtl-bridge`: serves the guidance loop to OpenIGTLink clients (3D Slicer's
//! OpenIGTLinkIF as a client, port 18944): the loop's services in, TCP out;
//! with `--control`, the robot side of the ProstateBRP workflow: the
//! navigation's commands in, to the controller over the navigation service.

mod navigation;
mod server;

use std::collections::BTreeMap;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use formats::calibration::Calibration;
use igtl_bridge::{Arrival, Bridge, BridgeConfig, Origin, Outgoing};
use robot_model::{ExitAngle, RobotConfig};
use shared_types::clock::monotonic_ns;
use shared_types::stats::{Latency, ProcessStats, hop};
use shared_types::wire::{JointSetpoint, NavigationCommand, PoseEstimate, TargetEvent};
use transport::link::{Source, Wait, Waker};
use transport::services::{IoxLink, ProcessArgs, stop_requested};
use workflow::{Dialect, Frames, Workflow};

/// How often the bridge looks at its sockets when no pose arrives.
const TICK: Duration = Duration::from_millis(5);
/// Longest sleep between rate-limited slots (a slot is 16.7 ms at 60 Hz):
/// new clients and their messages wait at most this long.
const QUIET_MAX: Duration = Duration::from_millis(20);

#[derive(Parser)]
#[command(
    name = "igtl-bridge",
    version,
    about = "needle-bridge OpenIGTLink server: MarkerToScanner, RobotToScanner, NeedleToScanner, TargetToScanner and STATUS for viewers such as 3D Slicer"
)]
struct Cli {
    /// Calibration JSON (from `registration calibrate`): the robot base and exit angle.
    #[arg(long)]
    calibration: PathBuf,
    /// TCP port to listen on (OpenIGTLink's default is 18944; 0 picks a free one).
    #[arg(long, default_value_t = 18944)]
    port: u16,
    /// Address to listen on. Loopback by default: anything else exposes the
    /// loop to the network, so it must be asked for.
    #[arg(long, default_value_t = IpAddr::V4(Ipv4Addr::LOCALHOST))]
    bind: IpAddr,
    /// Most transforms per stream per second (viewers draw at about 60 Hz).
    #[arg(long, default_value_t = 60.0, conflicts_with = "every_sample")]
    rate: f64,
    /// Send a transform for every pose and setpoint (no rate limit).
    #[arg(long)]
    every_sample: bool,
    /// OpenIGTLink header version to send every client: 2 (metadata:
    /// SourceSeq, TransformStatus) or 1. Without it, as PLUS does: each
    /// client gets version 1 until it has sent a version-2 message (3D
    /// Slicer announces version 2 when it connects), then version 2.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=2))]
    header_version: Option<u16>,
    /// Let the navigation software drive the robot (the ProstateBRP
    /// workflow, and POINT lists as targets): one controlling client at a
    /// time. Without it every command is refused and clients only watch.
    #[arg(long)]
    control: bool,
    /// The ProstateBRP dialect the navigation speaks: 2021 (the current
    /// Slicer module: TARGETING aligns, MOVE_TO_TARGET inserts) or 2013 (the
    /// protocol's acceptance test: MOVE_TO_TARGET does both).
    #[arg(long, value_enum, default_value_t = Dialect::Brp2021)]
    brp_dialect: Dialect,
    /// How often CURRENT_POSITION goes to the navigation while the needle
    /// moves in MOVE_TO_TARGET (Hz).
    #[arg(long, default_value_t = 10.0)]
    position_rate: f64,
    /// Robot configuration (TOML): the stale timeout of [servo], the limits,
    /// and [zframe] robot_from_zframe.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Most clients at once; more are refused (and counted).
    #[arg(long, default_value_t = 16)]
    max_clients: usize,
    /// Bytes a client may have waiting to be sent before it counts as
    /// stalled and is dropped (the default is about 30 s of the stream).
    #[arg(long, default_value_t = 1 << 20, value_parser = clap::value_parser!(u64).range(4096..))]
    client_queue_bytes: u64,
    /// Write the port actually listened on to this file once listening (for
    /// launchers and tests that use --port 0).
    #[arg(long, value_name = "FILE")]
    port_file: Option<PathBuf>,
    #[command(flatten)]
    process: ProcessArgs,
}

fn main() -> std::process::ExitCode {
    if let Err(e) = transport::supervised::follow_launcher() {
        eprintln!("igtl-bridge: error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    match run(&Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("igtl-bridge: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn wall_minus_monotonic_ns() -> i64 {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    wall - monotonic_ns() as i64
}

fn run(cli: &Cli) -> Result<()> {
    if !(cli.rate.is_finite() && cli.rate > 0.0 && cli.rate <= 100_000.0) {
        bail!("--rate {}: a rate lies in (0, 100000] Hz", cli.rate);
    }
    if !(cli.position_rate.is_finite() && cli.position_rate > 0.0 && cli.position_rate <= 1000.0) {
        bail!(
            "--position-rate {}: a rate lies in (0, 1000] Hz",
            cli.position_rate
        );
    }
    let calibration = Calibration::read_file(&cli.calibration)?;
    let robot_config = RobotConfig::read_file(cli.config.as_deref())?;
    let exit_angle = ExitAngle::from_radians(calibration.exit_angle_rad)
        .with_context(|| format!("{}: exit angle", cli.calibration.display()))?;
    let mut config = BridgeConfig::with_rate((!cli.every_sample).then_some(cli.rate));
    config.stale_after_ns = (robot_config.servo.stale_timeout_ms * 1e6) as u64;
    config.wall_minus_monotonic_ns = wall_minus_monotonic_ns();
    let mut bridge = Bridge::new(config, calibration.scanner_from_robot, exit_angle);
    let robot = robot_config
        .robot_with_exit_angle(exit_angle)
        .context("robot configuration")?;
    let frames = Frames {
        scanner_from_robot: calibration.scanner_from_robot,
        robot_from_zframe: robot_config
            .zframe
            .robot_from_zframe()
            .context("robot configuration")?,
    };
    let workflow = Workflow::new(
        cli.brp_dialect,
        robot,
        frames,
        (1e9 / cli.position_rate).round() as u64,
        robot_config.navigation,
    );

    // Pinned and prioritised before any thread starts, so threads inherit it.
    let placed = cli.process.place()?;
    let services = cli.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let mut link = IoxLink::new(&services, "igtl-bridge", cli.process.wait)?;
    // Woken by either stream: a setpoint follows its pose by tens of µs, and
    // waiting on poses alone would show each needle one pose period late.
    let mut poses = link.source::<PoseEstimate>(&services.poses())?;
    let mut setpoints = link.source::<JointSetpoint>(&services.setpoints())?;
    let mut events = link.polled::<TargetEvent>(&services.target_events())?;
    let commands = link.sink::<NavigationCommand>(&services.navigation())?;
    let (_node, mut wake) = link.into_waker();
    let mut nav = navigation::Navigation::new(
        workflow,
        cli.control,
        commands,
        config.wall_minus_monotonic_ns,
    );

    // Subscribed before listening: whoever sees the port can rely on the
    // bridge seeing the loop.
    let address = SocketAddr::new(cli.bind, cli.port);
    let mut server = server::Server::bind(
        address,
        cli.max_clients,
        cli.client_queue_bytes as usize,
        cli.header_version,
    )?;
    let local = server.local_addr()?;
    if !local.ip().is_loopback() {
        eprintln!(
            "igtl-bridge: warning: listening on {local}, reachable from the network (not only this host)"
        );
    }
    eprintln!("igtl-bridge: OpenIGTLink server on {local}");
    if let Some(path) = &cli.port_file {
        std::fs::write(path, local.port().to_string())
            .with_context(|| format!("cannot write {}", path.display()))?;
    }

    let mut pose_to_igtl = Latency::default();
    let mut setpoint_to_igtl = Latency::default();
    let mut drained_poses = Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER);
    let mut drained_setpoints = Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER);
    let mut out: Vec<Outgoing> = Vec::new();
    let mut received = Vec::new();
    let mut setpoints_seen = false;
    let mut sent_by_device: BTreeMap<String, u64> = BTreeMap::new();
    loop {
        // Between rate-limited slots nothing can be sent: sleep instead of
        // waking on every sample (on two cores a fourth process waking at
        // 1 kHz costs the loop), then listen for a fresh sample once a slot opens.
        let quiet = bridge
            .quiet_until_ns()
            .map(|t| t.saturating_sub(monotonic_ns()))
            .filter(|&ns| ns > 0);
        let (outcome, arrival) = match quiet {
            Some(ns) => {
                std::thread::sleep(Duration::from_nanos(ns).min(QUIET_MAX));
                let outcome = if stop_requested() {
                    Wait::Stop
                } else {
                    Wait::TimedOut
                };
                (outcome, Arrival::Backlog)
            }
            None => (wake.wait(TICK)?, Arrival::Fresh),
        };
        let now = monotonic_ns();
        server.accept(|| bridge.greeting(now));
        drained_poses.clear();
        while let Some(p) = poses.try_receive()? {
            drained_poses.push(p);
        }
        if poses.take_new_publishers() > 0 {
            bridge.new_pose_stream();
        }
        bridge.on_poses(&drained_poses, arrival, now, &mut out);
        // Where the robot is: the controller's belief (encoders corrected by
        // tracking) once it has commanded, for the robot moves only by its
        // setpoints; before that, what tracking measures when the tip is seen.
        if !setpoints_seen {
            if let Some(p) = drained_poses.iter().rev().find(|p| {
                p.has_insertion != 0 && p.status() == Some(shared_types::wire::PoseStatus::Ok)
            }) {
                nav.on_tracked(robot_model::Joints {
                    translation_mm: p.measured_translation_mm,
                    rotation_rad: p.measured_rotation_rad,
                    insertion_mm: p.measured_insertion_mm,
                });
            }
        }
        drained_setpoints.clear();
        while let Some(s) = setpoints.try_receive()? {
            drained_setpoints.push(s);
        }
        if setpoints.take_new_publishers() > 0 {
            bridge.new_setpoint_stream();
        }
        bridge.on_setpoints(&drained_setpoints, arrival, now, &mut out);
        if let Some(sp) = drained_setpoints.last() {
            setpoints_seen = true;
            let [t, r, l] = sp.predicted_joints;
            nav.on_tracked(robot_model::Joints {
                translation_mm: t,
                rotation_rad: r,
                insertion_mm: l,
            });
        }
        while let Some(e) = events.try_receive()? {
            bridge.on_target_event(&e, now, &mut out);
            nav.on_target_event(&e, &mut server, now)?;
        }
        nav.on_tick(&mut server, now);
        bridge.on_tick(now, &mut out);
        let delivered = server.broadcast(&out);
        server.flush();
        server.read(&mut received);
        nav.on_received(std::mem::take(&mut received), &mut server)?;
        nav.on_gone(&server.take_gone(), monotonic_ns())?;
        if delivered {
            // Handed to the kernel for every client that keeps up.
            let sent = monotonic_ns();
            for o in &out {
                *sent_by_device
                    .entry(o.message.device_name.clone())
                    .or_default() += 1;
                match o.origin {
                    Origin::Pose { registered_ns } => {
                        pose_to_igtl.record_between(registered_ns, sent)
                    }
                    Origin::Setpoint { commanded_ns } => {
                        setpoint_to_igtl.record_between(commanded_ns, sent)
                    }
                    Origin::State => {}
                }
            }
        }
        out.clear();
        if outcome == Wait::Stop || stop_requested() {
            break;
        }
    }
    bridge.finish();
    nav.finish();
    server.close_all();

    let mut stats = ProcessStats::new("igtl-bridge");
    stats.published = sent_by_device.values().sum();
    stats.consumed = Some(bridge.pose_counts.clone());
    stats.set_hop(hop::POSE_TO_IGTL, &pose_to_igtl);
    stats.set_hop(hop::SETPOINT_TO_IGTL, &setpoint_to_igtl);
    stats.set_hop(hop::COMMAND_TO_ACK, nav.command_to_ack());
    stats.extra = serde_json::json!({
        "listen": local.to_string(),
        "setpoints": bridge.setpoint_counts,
        "messages_sent": sent_by_device,
        "clients": server.report(),
        "navigation": nav.report(),
        "placement": placed,
    });
    if let Some(path) = &cli.process.stats {
        stats
            .write(path)
            .with_context(|| format!("cannot write stats to {}", path.display()))?;
    }
    Ok(())
}
