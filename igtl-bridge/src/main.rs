//! `igtl-bridge`: serves the guidance loop to OpenIGTLink clients (3D Slicer's
//! OpenIGTLinkIF as a client, port 18944): the loop's services in, TCP out;
//! with `--control`, the robot side of the ProstateBRP workflow: the
//! navigation's commands in, to the controller over the navigation service.

mod navigation;
mod server;

use shared_types::process::Process;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use formats::calibration::Calibration;
use igtl_bridge::args::BridgeArgs;
use igtl_bridge::{Arrival, Bridge, BridgeConfig, Origin, Outgoing};
use robot_model::{ExitAngle, RobotConfig};
use shared_types::clock::{monotonic_ns, wall_minus_monotonic_ns};
use shared_types::figures::IgtlBridgeFigures;
use shared_types::process_stats::ProcessStats;
use shared_types::stats::{Latency, hop};
use shared_types::wire::{DriveEvent, JointSetpoint, NavigationCommand, PoseEstimate, TargetEvent};
use transport::link::{Source, Wait, Waker};
use transport::sequenced::drain;
use transport::services::{IoxLink, IoxSource, Outbox, ProcessArgs, stop_requested};
use workflow::{Frames, Workflow};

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
    #[command(flatten)]
    bridge: BridgeArgs,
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

fn run(
    Cli {
        bridge: cli,
        process,
    }: &Cli,
) -> Result<()> {
    check_rates(cli)?;
    let exposure = control_exposure(cli)?;
    let calibration = Calibration::read_file(&cli.calibration)?;
    let robot_config = RobotConfig::read_file(cli.config.as_deref())?;
    let tls = tls_of(cli, &robot_config)?;
    let exit_angle = ExitAngle::from_radians(calibration.exit_angle_rad)
        .with_context(|| format!("{}: exit angle", cli.calibration.display()))?;
    let mut config = BridgeConfig::with_rate((!cli.every_sample).then_some(cli.rate));
    config.stale_after_ns = (robot_config.servo.stale_timeout_ms * 1e6) as u64;
    config.wall_minus_monotonic_ns = wall_minus_monotonic_ns();
    let bridge = Bridge::new(config, calibration.scanner_from_robot, exit_angle);
    let workflow = workflow(cli, &calibration, &robot_config, exit_angle)?;

    // Pinned and prioritised before any thread starts, so threads inherit it.
    let placed = process.place()?;
    let services = process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let mut link = IoxLink::new(&services, "igtl-bridge", process.wait)?.off_the_control_path();
    // Woken by either stream: a setpoint follows its pose by tens of µs, and
    // waiting on poses alone would show each needle one pose period late.
    let mut ports = Ports {
        poses: link.source::<PoseEstimate>(&services.poses())?,
        setpoints: link.source::<JointSetpoint>(&services.setpoints())?,
        events: link.polled::<TargetEvent>(&services.target_events())?,
        drive_events: link.polled::<DriveEvent>(&services.drive_events())?,
    };
    let commands = link.sink::<NavigationCommand>(&services.navigation())?;
    let (_node, mut wake) = link.into_waker();
    let nav = navigation::Navigation::new(
        workflow,
        cli.control,
        commands,
        config.wall_minus_monotonic_ns,
    );
    // Subscribed before listening: whoever sees the port can rely on the
    // bridge seeing the loop.
    // The viewers' port first: once the control port is written, both listen.
    let deadlines = server::Deadlines::from(&robot_config.igtl);
    let viewers = if cli.control {
        Some(listen(
            cli,
            (cli.viewer_port, server::Port::Viewers, deadlines),
            (
                cli.viewer_port_file.as_deref(),
                tls.clone().filter(|_| cli.tls_viewers),
            ),
            "OpenIGTLink viewers' port",
        )?)
    } else {
        None
    };
    let (what, port) = if cli.control {
        (
            "OpenIGTLink control port (the navigation's protocol only)",
            server::Port::Control {
                is_command: navigation::is_command,
            },
        )
    } else {
        ("OpenIGTLink server", server::Port::Viewers)
    };
    let (server, local) = listen(
        cli,
        (cli.port, port, deadlines),
        (cli.port_file.as_deref(), tls),
        what,
    )?;
    let mut relay = Relay::new(bridge, nav, server, local, viewers);
    loop {
        let (outcome, arrival) = relay.wait(&mut wake)?;
        relay.take_streams(&mut ports, arrival)?;
        relay.send_and_read()?;
        if outcome == Wait::Stop || stop_requested() {
            break;
        }
    }
    let stats = relay.finish(placed, exposure);
    process.write_stats(&stats)?;
    Ok(())
}

/// Where the navigation's port takes commands from, with --control:
/// loopback, or an unauthenticated network by `--insecure-network`, loudly
/// (`transport::exposure`).
fn control_exposure(cli: &BridgeArgs) -> Result<Option<transport::exposure::Exposure>> {
    if !cli.control {
        return Ok(None);
    }
    let exposure = transport::exposure::igtl_control(
        cli.bind,
        cli.tls_cert.is_some(),
        cli.insecure_network,
        transport::exposure::IgtlFlags {
            bind: "--bind",
            control: "--control",
            tls: "--tls",
        },
    )?;
    if exposure == transport::exposure::Exposure::InsecureNetwork {
        eprintln!(
            "igtl-bridge: WARNING: --insecure-network: the navigation's port on {} takes commands from any host that reaches it, unauthenticated",
            cli.bind
        );
    }
    Ok(Some(exposure))
}

/// `--rate` and `--position-rate` within what a viewer can be sent.
fn check_rates(cli: &BridgeArgs) -> Result<()> {
    if !(cli.rate.is_finite() && cli.rate > 0.0 && cli.rate <= 100_000.0) {
        bail!("--rate {}: a rate lies in (0, 100000] Hz", cli.rate);
    }
    if !(cli.position_rate.is_finite() && cli.position_rate > 0.0 && cli.position_rate <= 1000.0) {
        bail!(
            "--position-rate {}: a rate lies in (0, 1000] Hz",
            cli.position_rate
        );
    }
    Ok(())
}

/// The navigation workflow of the calibrated robot, in `--brp-dialect`.
fn workflow(
    cli: &BridgeArgs,
    calibration: &Calibration,
    robot_config: &RobotConfig,
    exit_angle: ExitAngle,
) -> Result<Workflow> {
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
    Ok(Workflow::new(
        cli.brp_dialect,
        robot,
        frames,
        (1e9 / cli.position_rate).round() as u64,
        robot_config.navigation,
    )
    .with_start_up_answer_ns((robot_config.faults.start_up_answer_ms * 1e6) as u64)
    // A needle that bends in tissue: aligns and retracts with the tip out
    // of tissue, as the controller's strategy does; CURRENT_POSITION is the
    // tip as seen; a retract moves the insertion alone.
    .with_needle_in_tissue(
        robot_config
            .needle
            .as_ref()
            .map(robot_model::NeedleConfig::standoff_insertion_mm),
    ))
}

/// TLS for the control port (and the viewers' with --tls-viewers), from
/// the files given and `[security]`'s operators.
fn tls_of(cli: &BridgeArgs, robot_config: &RobotConfig) -> Result<Option<transport::tls::Tls>> {
    let Some(files) = transport::tls::TlsFiles::given(
        cli.tls_cert.as_ref(),
        cli.tls_key.as_ref(),
        cli.tls_client_ca.as_ref(),
    ) else {
        return Ok(None);
    };
    let tls = transport::tls::Tls::load(&files, robot_config.security.operators.clone())
        .context("TLS")?;
    if cli.control && !tls.has_operators() {
        eprintln!(
            "igtl-bridge: warning: TLS with no operator named ([security] operators): every client is a viewer, and no one can command"
        );
    }
    Ok(Some(tls))
}

/// An OpenIGTLink server on `--bind`:`port`, said where (as `what`), its
/// port written to `port_file`, TLS with `tls`.
fn listen(
    cli: &BridgeArgs,
    (port, kind, deadlines): (u16, server::Port, server::Deadlines),
    (port_file, tls): (Option<&std::path::Path>, Option<transport::tls::Tls>),
    what: &str,
) -> Result<(server::Server, SocketAddr)> {
    let address = SocketAddr::new(cli.bind, port);
    let secured = tls.is_some();
    let server = server::Server::bind(
        address,
        (kind, deadlines),
        (cli.max_clients, cli.client_queue_bytes as usize),
        cli.header_version,
        tls,
    )?;
    let local = server.local_addr()?;
    if !local.ip().is_loopback() && !secured {
        eprintln!(
            "igtl-bridge: warning: listening on {local}, reachable from the network (not only this host), unauthenticated"
        );
    }
    let how = if secured {
        "TLS 1.3, client certificates"
    } else {
        "plaintext"
    };
    eprintln!("igtl-bridge: {what} on {local} ({how})");
    if let Some(path) = port_file {
        std::fs::write(path, local.port().to_string())
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok((server, local))
}

/// The streams the bridge shows.
struct Ports {
    poses: IoxSource<PoseEstimate>,
    setpoints: IoxSource<JointSetpoint>,
    events: IoxSource<TargetEvent>,
    drive_events: IoxSource<DriveEvent>,
}

/// The loop's state: the bridge and the navigation, the clients, what is to
/// be sent and what has been.
struct Relay {
    bridge: Bridge,
    nav: navigation::Navigation<Outbox<NavigationCommand>>,
    /// The server the navigation connects to (with `--control`, the
    /// protocol only; without, everything).
    server: server::Server,
    /// Where the server listens.
    local: SocketAddr,
    /// With `--control`, the viewers' server and where it listens.
    viewers: Option<(server::Server, SocketAddr)>,
    pose_to_igtl: Latency,
    setpoint_to_igtl: Latency,
    drained_poses: Vec<PoseEstimate>,
    drained_setpoints: Vec<JointSetpoint>,
    out: Vec<Outgoing>,
    received: Vec<server::Received>,
    setpoints_seen: bool,
    sent_by_device: BTreeMap<String, u64>,
}

impl Relay {
    fn new(
        bridge: Bridge,
        nav: navigation::Navigation<Outbox<NavigationCommand>>,
        server: server::Server,
        local: SocketAddr,
        viewers: Option<(server::Server, SocketAddr)>,
    ) -> Self {
        Self {
            bridge,
            nav,
            server,
            local,
            viewers,
            pose_to_igtl: Latency::default(),
            setpoint_to_igtl: Latency::default(),
            drained_poses: Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER),
            drained_setpoints: Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER),
            out: Vec::new(),
            received: Vec::new(),
            setpoints_seen: false,
            sent_by_device: BTreeMap::new(),
        }
    }

    /// Waits for the next thing to do. Between rate-limited slots nothing
    /// can be sent: it sleeps instead of waking on every sample (on two
    /// cores a fourth process waking at 1 kHz costs the loop), then listens
    /// for a fresh sample once a slot opens.
    fn wait(&mut self, wake: &mut impl Waker) -> Result<(Wait, Arrival)> {
        let quiet = self
            .bridge
            .quiet_until_ns()
            .map(|t| t.saturating_sub(monotonic_ns()))
            .filter(|&ns| ns > 0);
        Ok(match quiet {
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
        })
    }

    /// Accepts new clients and takes the poses, setpoints and target events
    /// into the bridge and the navigation.
    fn take_streams(&mut self, ports: &mut Ports, arrival: Arrival) -> Result<()> {
        let now = monotonic_ns();
        let bridge = &mut self.bridge;
        match self.viewers.as_mut() {
            Some((viewers, _)) => {
                viewers.accept(now, || bridge.greeting(now));
                // The control connection carries the protocol only.
                self.server.accept(now, Vec::new);
            }
            None => self.server.accept(now, || bridge.greeting(now)),
        }
        if drain(&mut ports.poses, &mut self.drained_poses)? {
            self.bridge.new_pose_stream();
        }
        self.bridge
            .on_poses(&self.drained_poses, arrival, now, &mut self.out);
        if let Some(tip) = self
            .drained_poses
            .iter()
            .rev()
            .filter(|p| p.status() == Some(shared_types::wire::PoseStatus::Ok))
            .find_map(PoseEstimate::tip_robot)
        {
            self.nav.on_tip(tip);
        }
        // Where the robot is: the controller's belief (encoders corrected by
        // tracking) once it has commanded, for the robot moves only by its
        // setpoints; before that, what tracking measures when the tip is seen.
        if !self.setpoints_seen {
            if let Some(p) = self.drained_poses.iter().rev().find(|p| {
                p.has_insertion != 0 && p.status() == Some(shared_types::wire::PoseStatus::Ok)
            }) {
                self.nav.on_tracked(robot_model::Joints {
                    translation_mm: p.measured_translation_mm,
                    rotation_rad: p.measured_rotation_rad,
                    insertion_mm: p.measured_insertion_mm,
                });
            }
        }
        if drain(&mut ports.setpoints, &mut self.drained_setpoints)? {
            self.bridge.new_setpoint_stream();
        }
        self.bridge
            .on_setpoints(&self.drained_setpoints, arrival, now, &mut self.out);
        if let Some(sp) = self.drained_setpoints.last() {
            self.setpoints_seen = true;
            self.nav
                .on_tracked(robot_model::Joints::from(sp.predicted_joints));
        }
        // The drives first: a fault's event goes out before the event of
        // the target it ended, and the navigation hears the fault first.
        while let Some(e) = ports.drive_events.try_receive()? {
            self.bridge.on_drive_event(&e, now, &mut self.out);
            self.nav.on_drive_event(&e, &mut self.server, now);
        }
        while let Some(e) = ports.events.try_receive()? {
            self.bridge.on_target_event(&e, now, &mut self.out);
            self.nav.on_target_event(&e, &mut self.server, now)?;
        }
        self.nav.on_tick(&mut self.server, now);
        self.bridge.on_tick(now, &mut self.out);
        Ok(())
    }

    /// Sends what is due to every client, reads what they sent, and counts
    /// and times what was delivered.
    fn send_and_read(&mut self) -> Result<()> {
        let now = monotonic_ns();
        let delivered = match self.viewers.as_mut() {
            Some((viewers, _)) => {
                let delivered = viewers.broadcast(&self.out);
                viewers.flush(now);
                viewers.read(now, &mut self.received);
                self.nav
                    .on_viewer_received(std::mem::take(&mut self.received), viewers)?;
                viewers.flush(now);
                viewers.expire(now);
                viewers.take_gone();
                delivered
            }
            None => self.server.broadcast(&self.out),
        };
        self.server.flush(now);
        self.server.read(now, &mut self.received);
        self.nav
            .on_received(std::mem::take(&mut self.received), &mut self.server)?;
        self.server.expire(now);
        self.nav.on_gone(&self.server.take_gone(), monotonic_ns())?;
        if delivered {
            // Handed to the kernel for every client that keeps up.
            let sent = monotonic_ns();
            for o in &self.out {
                *self
                    .sent_by_device
                    .entry(o.message.device_name.clone())
                    .or_default() += 1;
                match o.origin {
                    Origin::Pose { registered_ns } => {
                        self.pose_to_igtl.record_between(registered_ns, sent)
                    }
                    Origin::Setpoint { commanded_ns } => {
                        self.setpoint_to_igtl.record_between(commanded_ns, sent)
                    }
                    Origin::State => {}
                }
            }
        }
        self.out.clear();
        Ok(())
    }

    /// Ends every session and client; the bridge's stats, placed as
    /// `placement` says and its control port exposed as `exposure` says.
    fn finish(
        mut self,
        placement: shared_types::stats::Applied,
        exposure: Option<transport::exposure::Exposure>,
    ) -> ProcessStats {
        self.bridge.finish();
        self.nav.finish();
        self.server.close_all();
        if let Some((viewers, _)) = self.viewers.as_mut() {
            viewers.close_all();
        }
        let mut stats = ProcessStats::new(Process::IgtlBridge);
        stats.published = self.sent_by_device.values().sum();
        stats.consumed = Some(self.bridge.pose_counts.clone());
        stats.set_hop(hop::POSE_TO_IGTL, &self.pose_to_igtl);
        stats.set_hop(hop::SETPOINT_TO_IGTL, &self.setpoint_to_igtl);
        stats.set_hop(hop::COMMAND_TO_ACK, self.nav.command_to_ack());
        stats.placement = Some(placement);
        stats.set_figures(IgtlBridgeFigures {
            listen: self.local.to_string(),
            viewers_listen: self.viewers.as_ref().map(|(_, a)| a.to_string()),
            viewer_clients: self.viewers.as_ref().map(|(v, _)| v.report()),
            setpoints: self.bridge.setpoint_counts.clone(),
            messages_sent: self.sent_by_device.clone(),
            clients: self.server.report(),
            navigation: self.nav.report(),
            control_exposure: exposure,
            // The whole process's, threads and all: what the bridge costs
            // the host.
            cpu_ns: shared_types::clock::process_cpu_ns(),
        });
        stats
    }
}
