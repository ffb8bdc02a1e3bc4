//! The run's processes: each child's command line, started in pipeline
//! order under the supervisor, stopped in it, and their stats read back.

use super::*;

/// The stats each child wrote at exit (a process killed with SIGKILL wrote
/// none).
pub(super) fn children_stats(children: &Supervisor) -> Vec<ProcessStats> {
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

/// The children's own flags, typed as each child defines them (its
/// library's `args`), and what the launcher starts them from: the
/// calibration, the configuration, and the targets (the built-in ones
/// written to the run's directory when none are given and the run does
/// not serve the navigation).
pub(super) struct ChildFlags {
    /// The run's directory (where the bridges write their ports and readiness).
    pub(super) run_dir: PathBuf,
    pub(super) calibration: PathBuf,
    pub(super) config: Option<PathBuf>,
    /// `controller run`'s flags (a restarted controller's, with the targets
    /// it has done skipped). Its transmissions are the drive host's too
    /// (the feed's or the ROS bridge's), which applies them.
    pub(super) controller: controller::args::RunArgs,
    /// The robot configuration, read.
    pub(super) robot_config: SimulatedConfig,
}

impl ChildFlags {
    pub(super) fn of(
        args: &RunArgs,
        dir: &Path,
        calibrated: &Calibrated,
        tracking_delay_ms: f64,
        transmissions: &Transmissions,
    ) -> Result<Self> {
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
        let robot_config = SimulatedConfig::read(args.config.as_deref())?;
        let controller = controller::args::RunArgs {
            calibration: calibrated.calibration.clone(),
            target_frame: targets
                .as_ref()
                .map_or(TargetFrame::Scanner, |(_, frame)| *frame),
            targets: targets.map(|(t, _)| t),
            config: args.config.clone(),
            servo: args.servo_mode(),
            open_loop: false,
            tracking_delay_ms,
            transmissions: transmissions.file.clone(),
            skip_targets: 0,
            needle_strategy: args.needle_strategy,
            no_start_up_test: args.no_start_up_test,
            encoders: if args.backend().encoders_read(&robot_config) {
                controller::servo::Encoders::Expected
            } else {
                controller::servo::Encoders::Auto
            },
        };
        Ok(Self {
            run_dir: dir.to_path_buf(),
            calibration: calibrated.calibration.clone(),
            config: args.config.clone(),
            controller,
            robot_config,
        })
    }

    /// The controller's command line, `skip_targets` of its targets done.
    pub(super) fn controller_line(&self, skip_targets: usize) -> Result<Vec<String>> {
        let run = controller::args::RunArgs {
            skip_targets,
            ..self.controller.clone()
        };
        Ok([vec!["run".to_string()], flags_of(&run)?].concat())
    }
}

/// Starts registration, the controller and (with `--igtl`) the bridge,
/// waits until they are connected, then starts the feed and waits for its
/// first sample.
pub(super) fn start_children(
    args: &RunArgs,
    services: &Services,
    node: &Node<Events>,
    children: &mut Supervisor,
    witnesses: &mut Witnesses,
    audit: &mut Audit,
    flags: &ChildFlags,
) -> Result<()> {
    let interrupted = || terminating(node);
    let registration = registration::args::RunArgs {
        calibration: flags.calibration.clone(),
        config: flags.config.clone(),
    };
    children.spawn(
        Process::Registration,
        [vec!["run".to_string()], flags_of(&registration)?].concat(),
    )?;
    children.spawn(Process::Controller, flags.controller_line(0)?)?;
    // The ROS bridge before the OpenIGTLink bridge: it is waited for until
    // its drive loop publishes the joint states, so a navigation (which
    // connects as soon as the port is open) never meets a controller that
    // has no joint-state publisher yet. Such a controller took the robot
    // for one without encoders and answered a START_UP ready, its
    // self-test skipped (a frozen encoder went unfound, twice in ten
    // suites on the ros2_control robot).
    if args.ros_bridge() {
        start_ros_bridge(args, children, flags, &interrupted)?;
    }
    if let Some(port) = args.igtl {
        start_bridge(args, port, children, flags, &interrupted)?;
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
    args.backend().start_feed(
        children,
        &flags.robot_config,
        flags.config.as_deref(),
        flags.controller.transmissions.as_deref(),
        2,
    )?;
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
pub(super) fn start_bridge(
    args: &RunArgs,
    port: u16,
    children: &mut Supervisor,
    flags: &ChildFlags,
    interrupted: &impl Fn() -> bool,
) -> Result<()> {
    let port_file = flags.run_dir.join("igtl-port");
    let _ = std::fs::remove_file(&port_file);
    let viewer_port_file = flags.run_dir.join("igtl-viewer-port");
    if args.igtl_control {
        let _ = std::fs::remove_file(&viewer_port_file);
    }
    let defaults: igtl_bridge::args::BridgeArgs =
        transport::command_line::parsed(&["--calibration=-"])?;
    let bridge = igtl_bridge::args::BridgeArgs {
        calibration: flags.calibration.clone(),
        port,
        viewer_port: args.igtl_viewer_port,
        viewer_port_file: args.igtl_control.then(|| viewer_port_file.clone()),
        bind: args.bind,
        insecure_network: args.insecure_network,
        tls_cert: args.igtl_tls_cert.clone(),
        tls_key: args.igtl_tls_key.clone(),
        tls_client_ca: args.igtl_tls_client_ca.clone(),
        tls_viewers: args.igtl_tls_viewers,
        rate: args.igtl_rate,
        every_sample: args.igtl_every_sample,
        header_version: args.header_version,
        control: args.igtl_control,
        brp_dialect: args.brp_dialect,
        config: flags.config.clone(),
        port_file: Some(port_file.clone()),
        // What the launcher does not set, the bridge's own defaults.
        ..defaults
    };
    children.spawn(Process::IgtlBridge, flags_of(&bridge)?)?;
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
pub(super) fn start_ros_bridge(
    args: &RunArgs,
    children: &mut Supervisor,
    flags: &ChildFlags,
    interrupted: &impl Fn() -> bool,
) -> Result<()> {
    let bag = match &args.bag {
        // The bridge's working directory is the launcher's; made absolute
        // so its log names the file wherever it is read.
        Some(bag) => {
            Some(std::path::absolute(bag).with_context(|| format!("--bag {}", bag.display()))?)
        }
        None => None,
    };
    let bridge = ros_bridge::args::BridgeArgs {
        calibration: Some(flags.calibration.clone()),
        config: flags.config.clone(),
        joint_rate: args.ros2_joint_rate,
        control: args.ros2_control,
        robot: args.backend().drives_behind_ros_bridge(),
        // The drives' host applies them where it runs.
        transmissions: flags
            .controller
            .transmissions
            .clone()
            .filter(|_| args.backend().drives_behind_ros_bridge()),
        network: args.ros2_network,
        domain_id: None,
        bag,
        ready_file: None,
    };
    live_robot::start_ros_bridge(children, &flags.run_dir, bridge, interrupted)?;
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
pub(super) fn stop_children(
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
