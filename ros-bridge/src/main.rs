//! `ros-bridge`: the guidance loop on the ROS 2 graph over DDS (RustDDS
//! through ros2-client: no ROS install). The loop's iceoryx2 services in,
//! ROS topics out; with `--control`, `/desired_position` and
//! `/desired_command` in, navigation commands to the controller out.

mod dds;
mod drives;
mod record;

use shared_types::process::Process;
use std::net::{IpAddr, Ipv4Addr};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use formats::calibration::Calibration;
use robot_model::{ExitAngle, Joints, RobotConfig};
use ros_bridge::args::BridgeArgs;
use ros_bridge::control::RosControl;
use ros_bridge::frames::{RosClock, name};
use ros_bridge::robot::DriverLink;
use ros_bridge::urdf::{SpeedLimits, robot_description};
use ros_bridge::view::{Arrival, RosView, ViewConfig, hop};
use shared_types::clock::{monotonic_ns, wall_minus_monotonic_ns};
use shared_types::figures::{DriverFigures, RosBridgeFigures, RosControlFigures};
use shared_types::process_stats::ProcessStats;
use shared_types::wire::{
    DriveEvent, JointSetpoint, JointState, MarkerSample, NavigationCommand, PoseEstimate,
    TargetEvent, TargetOutcome,
};
use transport::link::{Source, Wait, Waker};
use transport::sequenced::drain;
use transport::services::{IoxLink, IoxSource, Outbox, ProcessArgs, stop_requested};

/// Longest wait for the loop's samples before DDS's subscriptions are read.
const TICK: Duration = Duration::from_millis(5);
/// The system clock moved against the monotonic one by more than this
/// (ns): its offset is measured again.
const CLOCK_DRIFT_NS: i64 = 1_000_000;

#[derive(Parser)]
#[command(
    name = "ros-bridge",
    version,
    about = "needle-bridge on ROS 2 over DDS: /joint_states, /tf, /tf_static, /robot_description, /end_effector_pose, /needle_bridge/targets and /diagnostics; with --control, /desired_position and /desired_command"
)]
struct Cli {
    #[command(flatten)]
    bridge: BridgeArgs,
    #[command(flatten)]
    process: ProcessArgs,
}

fn main() -> std::process::ExitCode {
    if let Err(e) = transport::supervised::follow_launcher() {
        eprintln!("ros-bridge: error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    match run(&Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ros-bridge: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// `--domain-id`, else `ROS_DOMAIN_ID`, else 0; ROS 2 allows 0–232.
fn domain_id(cli: &BridgeArgs) -> Result<u16> {
    let id = match cli.domain_id {
        Some(id) => id,
        None => match std::env::var("ROS_DOMAIN_ID") {
            Ok(text) if !text.trim().is_empty() => text
                .trim()
                .parse()
                .with_context(|| format!("ROS_DOMAIN_ID={text}: not a domain id"))?,
            _ => 0,
        },
    };
    if id > 232 {
        bail!("domain id {id}: ROS 2 domains are 0–232");
    }
    Ok(id)
}

/// What the bridge needs of the robot, read from the files.
struct Robot {
    scanner_from_robot: nalgebra::Isometry3<f64>,
    config: RobotConfig,
    robot: robot_model::Robot,
}

fn robot(cli: &BridgeArgs) -> Result<Robot> {
    let config = RobotConfig::read_file(cli.config.as_deref())?;
    let (scanner_from_robot, exit_angle) = match &cli.calibration {
        Some(path) => {
            let calibration = Calibration::read_file(path)?;
            let exit_angle = ExitAngle::from_radians(calibration.exit_angle_rad)
                .with_context(|| format!("{}: exit angle", path.display()))?;
            (calibration.scanner_from_robot, exit_angle)
        }
        None => {
            eprintln!(
                "ros-bridge: no calibration: robot_base is the scanner's frame and the exit angle the configuration's, until the robot is calibrated"
            );
            (
                nalgebra::Isometry3::identity(),
                config.exit_angle().context("robot configuration")?,
            )
        }
    };
    // The insertion travels down to the park position with a needle model.
    let robot = config
        .with_needle_travel()
        .and_then(|c| c.robot_with_exit_angle(exit_angle))
        .context("robot configuration")?;
    Ok(Robot {
        scanner_from_robot,
        config,
        robot,
    })
}

/// `clock`, or a new one where the system clock has moved against the
/// monotonic one since it was measured.
fn kept_time(clock: RosClock) -> RosClock {
    let measured = wall_minus_monotonic_ns();
    if clock.drifted(measured, CLOCK_DRIFT_NS) {
        RosClock {
            wall_minus_monotonic_ns: measured,
        }
    } else {
        clock
    }
}

/// Where the drive loop starts from: the driver, the host's rules and the
/// drives' transmissions (`--transmissions`), the fault bounds.
fn drives_start(
    cli: &BridgeArgs,
    process: &ProcessArgs,
    services: &transport::services::Services,
    robot: &Robot,
    driver: dds::Driver,
    clock: RosClock,
) -> Result<drives::DrivesStart> {
    let joint_space = drive_host::transmissions::JointSpace::new(
        formats::transmissions::read_optional(cli.transmissions.as_deref())
            .context("--transmissions")?,
    );
    Ok(drives::DrivesStart {
        services: services.clone(),
        wait: process.wait,
        driver,
        link: DriverLink::new(robot.config.ros2.clone()),
        host: drive_host::HostConfig::new(&robot.config.faults, joint_space),
        faults: drive_host::faults::FaultBounds::new(&robot.config.faults, &robot.config.servo),
        servo: robot.config.servo,
        clock,
    })
}

fn run(
    Cli {
        bridge: cli,
        process,
    }: &Cli,
) -> Result<()> {
    transport::exposure::ros_control(cli.network, cli.control, ("--network", "--control"))?;
    if !(cli.joint_rate.is_finite() && cli.joint_rate > 0.0 && cli.joint_rate <= 1000.0) {
        bail!(
            "--joint-rate {}: a rate lies in (0, 1000] Hz",
            cli.joint_rate
        );
    }
    let domain = domain_id(cli)?;
    let robot = robot(cli)?;
    let clock = RosClock {
        wall_minus_monotonic_ns: wall_minus_monotonic_ns(),
    };
    let view = view(cli, &robot, clock);
    let control = cli.control.then(|| control(&robot));

    let placed = process.place()?;
    let services = process.services();
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let mut link = IoxLink::new(&services, "ros-bridge", process.wait)?.off_the_control_path();
    let mut ports = Ports::open(&mut link, &services, cli.control)?;
    let mut recorder = record::Recorder::open(cli.bag.as_deref())?;
    let markers = if recorder.recording() {
        Some(link.polled::<MarkerSample>(&services.markers())?)
    } else {
        None
    };
    let (_node, mut wake) = link.into_waker();
    let mut graph = graph(cli, domain, &robot, clock, &mut recorder)?;
    let (traffic, driver_traffic) = std::sync::mpsc::channel();
    let drives = match graph.driver.take() {
        Some(driver) => {
            let start = drives_start(cli, process, &services, &robot, driver, clock)?;
            Some(drives::DriveLoop::spawn(start, traffic)?)
        }
        None => None,
    };
    if let Some(path) = &cli.ready_file {
        std::fs::write(path, "ready\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let mut relay = Relay {
        view,
        control,
        driver_traffic,
        driver_topics: (
            robot.config.ros2.joint_states_topic.clone(),
            robot.config.ros2.command_topic.clone(),
        ),
        graph,
        recorder,
        markers,
        drained_joints: Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER),
        drained_poses: Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER),
        drained_setpoints: Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER),
        setpoints_seen: false,
    };
    loop {
        let (outcome, arrival) = relay.wait(&mut wake)?;
        relay.step(&mut ports, arrival)?;
        if outcome == Wait::Stop || stop_requested() {
            break;
        }
    }
    let drives = drives.map(drives::DriveLoop::end).transpose()?;
    relay.record_driver_traffic();
    let mut stats = relay.finish(drives.as_ref());
    stats.placement = Some(placed);
    process.write_stats(&stats)?;
    Ok(())
}

/// What the bridge shows, at `--joint-rate`, stale by the robot's bounds.
fn view(cli: &BridgeArgs, robot: &Robot, clock: RosClock) -> RosView {
    RosView::new(
        ViewConfig {
            joint_interval_ns: (1e9 / cli.joint_rate).round() as u64,
            stale_after_ns: (robot.config.servo.stale_timeout_ms * 1e6) as u64,
            diagnostics_every_ns: 1_000_000_000,
            encoders_stale_after_ns: (robot.config.servo.encoder_stale_ms * 1e6) as u64,
        },
        clock,
        robot.scanner_from_robot,
        robot.robot.exit_angle(),
    )
}

/// The bridge on the ROS graph, its latched topics published.
fn graph(
    cli: &BridgeArgs,
    domain: u16,
    robot: &Robot,
    clock: RosClock,
    recorder: &mut record::Recorder,
) -> Result<dds::Graph> {
    let only = (!cli.network).then_some(IpAddr::V4(Ipv4Addr::LOCALHOST));
    if cli.network {
        eprintln!(
            "ros-bridge: warning: DDS on every network interface: whatever shares domain {domain} sees the loop{}",
            if cli.control {
                " and can drive the robot"
            } else {
                ""
            }
        );
    }
    let mut graph = dds::Graph::open(
        domain,
        only,
        cli.control,
        cli.robot.then_some(&robot.config.ros2),
    )?;
    graph.publish_static(
        &static_transforms(robot, clock)?,
        &description(robot),
        recorder,
    )?;
    eprintln!(
        "ros-bridge: on ROS 2 domain {domain}{} as node /needle_bridge{}",
        if cli.network { "" } else { " (loopback only)" },
        if cli.control {
            ": taking /desired_position and /desired_command"
        } else {
            ""
        }
    );
    if cli.robot {
        let r = &robot.config.ros2;
        let names: Vec<&str> = r.joints.iter().map(|j| j.name.as_str()).collect();
        eprintln!(
            "ros-bridge: driving the robot: its readings from {}, its command on {} (joints {names:?})",
            r.joint_states_topic, r.command_topic
        );
    }
    Ok(graph)
}

fn control(robot: &Robot) -> RosControl {
    let needle = robot.config.needle.as_ref();
    RosControl::new(
        robot.robot,
        robot.scanner_from_robot,
        needle.is_some(),
        needle.map_or(
            robot.robot.workspace().insertion_mm.lo(),
            robot_model::NeedleConfig::standoff_insertion_mm,
        ),
        robot.config.navigation,
    )
}

/// `/tf_static`: `robot_base → zframe`, the Z-frame's mount.
fn static_transforms(robot: &Robot, clock: RosClock) -> Result<ros_bridge::msg::TfMessage> {
    let robot_from_zframe = robot
        .config
        .zframe
        .robot_from_zframe()
        .context("robot configuration")?;
    Ok(ros_bridge::msg::TfMessage {
        transforms: vec![ros_bridge::frames::stamped(
            name::ROBOT_BASE,
            name::ZFRAME,
            &robot_from_zframe,
            clock.stamp(monotonic_ns()),
        )],
    })
}

fn description(robot: &Robot) -> String {
    let servo = &robot.config.servo;
    robot_description(
        robot.robot.exit_angle(),
        robot.robot.workspace(),
        SpeedLimits {
            linear_m_s: servo.max_speed_mm_s * 1e-3,
            angular_rad_s: servo.max_speed_deg_s.to_radians(),
        },
    )
}

/// The loop's streams the bridge reads, and where its commands go.
struct Ports {
    /// The encoders (with a robot driver, this process's drive loop).
    joint_states: IoxSource<JointState>,
    poses: IoxSource<PoseEstimate>,
    setpoints: IoxSource<JointSetpoint>,
    events: IoxSource<TargetEvent>,
    drive_events: IoxSource<DriveEvent>,
    commands: Option<Outbox<NavigationCommand>>,
}

impl Ports {
    /// The loop's services, as a viewer reads them.
    fn open(
        link: &mut IoxLink,
        services: &transport::services::Services,
        control: bool,
    ) -> Result<Self> {
        Ok(Ports {
            joint_states: link.source::<JointState>(&services.joint_states())?,
            poses: link.source::<PoseEstimate>(&services.poses())?,
            setpoints: link.polled::<JointSetpoint>(&services.setpoints())?,
            events: link.polled::<TargetEvent>(&services.target_events())?,
            drive_events: link.polled::<DriveEvent>(&services.drive_events())?,
            commands: if control {
                Some(link.sink::<NavigationCommand>(&services.navigation())?)
            } else {
                None
            },
        })
    }
}

struct Relay {
    view: RosView,
    control: Option<RosControl>,
    /// What the drive loop heard from the driver and sent it, for the bag.
    driver_traffic: std::sync::mpsc::Receiver<drives::Traffic>,
    /// The driver's readings' and commands' topics.
    driver_topics: (String, String),
    graph: dds::Graph,
    recorder: record::Recorder,
    /// The marker samples, when a bag is recorded.
    markers: Option<IoxSource<MarkerSample>>,
    drained_joints: Vec<JointState>,
    drained_poses: Vec<PoseEstimate>,
    drained_setpoints: Vec<JointSetpoint>,
    setpoints_seen: bool,
}

impl Relay {
    /// Waits for the next thing to do. Until the next `/joint_states` slot
    /// it sleeps instead of waking on every reading (on two cores a process
    /// woken at 1 kHz costs the loop), then listens for a fresh one.
    fn wait(&mut self, wake: &mut impl Waker) -> Result<(Wait, Arrival)> {
        let quiet = self
            .view
            .next_joint_slot_ns()
            .map(|t| t.saturating_sub(monotonic_ns()))
            .filter(|&ns| ns > 0);
        match quiet {
            Some(ns) => {
                std::thread::sleep(Duration::from_nanos(ns).min(TICK));
                let outcome = if stop_requested() {
                    Wait::Stop
                } else {
                    Wait::TimedOut
                };
                Ok((outcome, Arrival::Backlog))
            }
            None => Ok((wake.wait(TICK)?, Arrival::Fresh)),
        }
    }

    fn step(&mut self, ports: &mut Ports, arrival: Arrival) -> Result<()> {
        let clock = kept_time(self.view.clock());
        if clock != self.view.clock() {
            self.view.set_clock(clock);
        }
        self.take_loop(ports, arrival)?;
        self.record_markers()?;
        self.record_driver_traffic();
        let now = monotonic_ns();
        if let Some(targets) = self.view.targets_if_changed(now) {
            self.graph.targets.publish(targets, &mut self.recorder)?;
        }
        if let Some(d) = self.view.diagnostics_if_due(now) {
            self.graph.diagnostics.publish(d, &mut self.recorder)?;
        }
        if let (Some(control), Some(commands)) = (self.control.as_mut(), ports.commands.as_mut()) {
            for command in self.graph.take_control(control, now) {
                commands.send(command)?;
            }
        }
        Ok(())
    }

    /// The loop's samples into the view (and the control), and out to DDS.
    fn take_loop(&mut self, ports: &mut Ports, arrival: Arrival) -> Result<()> {
        if drain(&mut ports.joint_states, &mut self.drained_joints)? {
            self.view.new_joint_stream();
        }
        if let Some(out) = self
            .view
            .on_joint_states(&self.drained_joints, arrival, monotonic_ns())
        {
            if let Some(joint_states) = self.graph.joint_states.as_mut() {
                joint_states.publish(out.joint_state, &mut self.recorder)?;
                self.view
                    .encoders_to_ros
                    .record_between(out.acquired_ns, monotonic_ns());
            }
            self.graph.tf.publish(out.tf, &mut self.recorder)?;
            self.graph
                .end_effector
                .publish(out.end_effector, &mut self.recorder)?;
        }
        if drain(&mut ports.poses, &mut self.drained_poses)? {
            self.view.new_pose_stream();
        }
        if let Some((tf, pose)) = self.view.on_poses(&self.drained_poses) {
            self.graph.tf.publish(tf, &mut self.recorder)?;
            self.view
                .pose_to_ros
                .record_between(pose.registered_ns, monotonic_ns());
        }
        self.drained_setpoints.clear();
        while let Some(s) = ports.setpoints.try_receive()? {
            self.drained_setpoints.push(s);
        }
        self.view.on_setpoints(&self.drained_setpoints);
        self.track(ports)?;
        Ok(())
    }

    /// What the drive loop heard from the driver and sent it, into the bag.
    fn record_driver_traffic(&mut self) {
        let (readings, commands) = &self.driver_topics;
        while let Ok(t) = self.driver_traffic.try_recv() {
            match t {
                drives::Traffic::Reading(r) => self.recorder.record(readings, &r),
                drives::Traffic::Command(c) => self.recorder.record(commands, &c),
            }
        }
    }

    /// Where the robot is for the control: the controller's belief once it
    /// has commanded, else the encoders; and the targets' ends.
    fn track(&mut self, ports: &mut Ports) -> Result<()> {
        let belief = self.drained_setpoints.last().map(|s| s.predicted_joints);
        self.setpoints_seen |= belief.is_some();
        let reading = self
            .drained_joints
            .last()
            .filter(|r| r.known_mask & JointState::ALL_KNOWN == JointState::ALL_KNOWN)
            .map(|r| r.joints);
        let joints = belief.or(reading.filter(|_| !self.setpoints_seen));
        while let Some(e) = ports.drive_events.try_receive()? {
            self.view.on_drive_event(&e);
        }
        let mut ended = Vec::new();
        while let Some(e) = ports.events.try_receive()? {
            self.view.on_target_event(&e);
            ended.push((e.target_id, e.outcome() == Some(TargetOutcome::Converged)));
        }
        if let Some(control) = self.control.as_mut() {
            if let Some([t, r, l]) = joints {
                control.on_tracked(Joints {
                    translation_mm: t,
                    rotation_rad: r,
                    insertion_mm: l,
                });
            }
            for (id, converged) in ended {
                if let (Some(next), Some(commands)) = (
                    control.on_target_ended(id, converged),
                    ports.commands.as_mut(),
                ) {
                    commands.send(next)?;
                }
            }
        }
        Ok(())
    }

    /// Each marker sample into the bag, as the scanner saw it.
    fn record_markers(&mut self) -> Result<()> {
        let Some(markers) = self.markers.as_mut() else {
            return Ok(());
        };
        while let Some(sample) = markers.try_receive()? {
            let poses = self.view.markers(&sample);
            self.recorder
                .record(ros_bridge::view::MARKERS_TOPIC, &poses);
        }
        Ok(())
    }

    fn finish(mut self, drives: Option<&drives::DrivesEnd>) -> ProcessStats {
        self.view.finish();
        let mut stats = ProcessStats::new(Process::RosBridge);
        let mut topics = self.graph.published_by_topic();
        if let Some(d) = drives {
            topics.insert(d.command_topic.0.clone(), d.command_topic.1);
        }
        stats.published = topics.values().sum();
        stats.consumed = Some(self.view.joint_counts.clone());
        stats.set_hop(hop::ENCODERS_TO_ROS, &self.view.encoders_to_ros);
        stats.set_hop(hop::POSE_TO_ROS, &self.view.pose_to_ros);
        stats.set_figures(RosBridgeFigures {
            poses: self.view.pose_counts.clone(),
            topics,
            bag: self.recorder.finish(),
            driver: drives.map(|d| DriverFigures {
                counts: d.driver.clone(),
                host: d.host.clone(),
                stops: d.stops.clone(),
                undecodable: d.undecodable,
            }),
            control: self.control.as_ref().map(|c| RosControlFigures {
                accepted: c.accepted,
                refused: c.refused.clone(),
            }),
            // The whole process's, threads and all: what the bridge costs
            // the host.
            cpu_ns: shared_types::clock::process_cpu_ns(),
        });
        stats
    }
}
