//! `controller run`: node → services → ports → loop.

use std::time::Duration;

use anyhow::{Context, Result};
use controller::args::RunArgs;
use controller::needle::{NeedleStrategy, StrategyKind};
use controller::service;
use controller::servo::{Controller, HoldReason, Options, ServoMode, TargetSpec};
use formats::calibration::Calibration;
use formats::targets::{TargetFrame, read_targets_file};
use nalgebra::Point3;
use robot_model::RobotConfig;
use shared_types::figures::ControllerRun;
use shared_types::wire::{
    DriveEvent, DriveState, JointSetpoint, JointState, NavigationCommand, PoseEstimate,
    TargetEvent, TargetFrameCode,
};
use transport::services::{IoxLink, ProcessArgs};

/// `controller run`'s command line: the run's flags (the launcher's,
/// typed in the library) and the flags every process shares.
#[derive(clap::Args)]
pub struct RunCommand {
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    process: ProcessArgs,
}

pub(crate) fn spec(
    id: u32,
    point: Point3<f64>,
    frame: TargetFrame,
    calibration: &Calibration,
) -> TargetSpec {
    let (robot_mm, scanner_mm) = match frame {
        TargetFrame::Scanner => (calibration.robot_from_scanner() * point, point),
        TargetFrame::Robot => (point, calibration.scanner_from_robot * point),
    };
    TargetSpec {
        id,
        robot_mm,
        scanner_mm,
    }
}

/// `controller run`: the settings checked, the controller made, the
/// services opened, the loop run, its ends told and its stats written.
pub fn run(command: &RunCommand) -> Result<()> {
    let RunCommand { run: args, process } = command;
    let calibration = Calibration::read_file(&args.calibration)?;
    let config = RobotConfig::read_file(args.config.as_deref())?;
    let robot = crate::robot_for(&config, Some(&calibration))?;
    let rows = match &args.targets {
        None => Vec::new(),
        Some(path) => read_targets_file(path)?,
    };
    let mut targets: Vec<TargetSpec> = rows
        .iter()
        .skip(args.skip_targets)
        .map(|t| spec(t.id, t.point_mm, args.target_frame, &calibration))
        .collect();
    let options = options(args, &config)?;
    let mut needle = needle_strategy(args, &config, &calibration, &robot, &mut targets)?;
    // With a needle strategy the insertion travels down to `park_mm` (it
    // aligns at the standoff); the targets were checked against the configured range.
    let robot = match needle {
        Some(_) => crate::robot_for(&config.with_needle_travel()?, Some(&calibration))?,
        None => robot,
    };
    let mut controller = Controller::new(robot, config.servo, options, targets);
    for t in &rows {
        controller.label_target(t.id, &t.label);
    }
    let settings = service::Settings {
        // Joint states wake the loop at their rate; this is for the
        // timeouts when nothing comes.
        idle_check: Duration::from_secs_f64(
            (config.servo.encoder_stale_ms / 2.0).clamp(1.0, 25.0) / 1e3,
        ),
        until_done: args.targets.is_some(),
        until_upstream_leaves: false,
    };
    let ((mut stats, mut figures), placed) = serve(
        process,
        (&mut controller, needle.as_mut()),
        &calibration,
        settings,
        &config,
    )?;
    tell_results(&controller);
    figures.run = Some(ControllerRun {
        open_loop: args.open_loop,
        servo: options.mode.name().to_string(),
        tracking_delay_ms: args.tracking_delay_ms,
    });
    stats.placement = Some(placed);
    stats.set_figures(figures);
    process.write_stats(&stats)?;
    Ok(())
}

/// The needle strategy `--needle-strategy` and `[needle]` ask for, given
/// the targets of the file within the configured workspace; those outside
/// it stay in `targets`, for the controller to refuse by name.
fn needle_strategy(
    args: &RunArgs,
    config: &RobotConfig,
    calibration: &Calibration,
    robot: &robot_model::Robot,
    targets: &mut Vec<TargetSpec>,
) -> Result<Option<NeedleStrategy>> {
    let (model, kind) = match (&config.needle, args.needle_strategy) {
        (None, None) => return Ok(None),
        (None, Some(k)) => anyhow::bail!(
            "--needle-strategy {}: the robot configuration has no [needle] (the needle in tissue it is for)",
            k.name()
        ),
        (Some(model), k) => (model, k.unwrap_or(StrategyKind::Compensated)),
    };
    if let Some(t) = targets
        .iter()
        .find(|t| t.id > controller::needle::MAX_TARGET_ID)
    {
        anyhow::bail!(
            "target id {}: the needle strategy takes ids up to {} (its insertions' ids carry them)",
            t.id,
            controller::needle::MAX_TARGET_ID
        );
    }
    let (reachable, refused): (Vec<TargetSpec>, Vec<TargetSpec>) = targets
        .drain(..)
        .partition(|t| robot.reach(&t.robot_mm).is_ok());
    *targets = refused;
    eprintln!(
        "controller: needle strategy {} for {} target(s) of the file and the navigation's inserts",
        kind.name(),
        reachable.len()
    );
    Ok(Some(NeedleStrategy::new(
        kind,
        reachable.iter().map(|t| (t.id, t.robot_mm)).collect(),
        model,
        robot.exit_angle(),
        calibration.scanner_from_robot,
    )))
}

/// The servo's options from the flags, `--tracking-delay-ms` checked and
/// `--transmissions` read.
fn options(args: &RunArgs, config: &RobotConfig) -> Result<Options> {
    if !(args.tracking_delay_ms.is_finite() && (0.0..=10_000.0).contains(&args.tracking_delay_ms)) {
        anyhow::bail!(
            "--tracking-delay-ms {}: a tracker's delay lies in 0 … 10000 ms",
            args.tracking_delay_ms
        );
    }
    let transmissions = match &args.transmissions {
        None => [None; 3],
        Some(path) => {
            let t =
                formats::transmissions::read_transmissions_file(path).context("--transmissions")?;
            let joints: Vec<&str> = t.iter().flatten().map(|t| t.joint.name()).collect();
            eprintln!(
                "controller: transmissions of {} from {}",
                if joints.is_empty() {
                    "no joint".to_string()
                } else {
                    joints.join(", ")
                },
                path.display()
            );
            t
        }
    };
    Ok(Options {
        mode: if args.open_loop {
            ServoMode::EncodersOnly
        } else {
            args.servo
        },
        tracking_delay_ns: (args.tracking_delay_ms * 1e6).round() as u64,
        transmissions,
        faults: robot_model::FaultsConfig {
            start_up_test: config.faults.start_up_test && !args.no_start_up_test,
            ..config.faults
        },
        encoders: args.encoders,
    })
}

/// Places the process, opens its services and runs the loop on them until
/// it ends; the loop's stats and figures, and the placement applied.
fn serve(
    process: &ProcessArgs,
    (controller, needle): (&mut Controller, Option<&mut NeedleStrategy>),
    calibration: &Calibration,
    settings: service::Settings,
    config: &RobotConfig,
) -> Result<(
    (
        shared_types::process_stats::ProcessStats,
        shared_types::figures::ControllerFigures,
    ),
    transport::placement::Applied,
)> {
    // Pinned and prioritised before any thread starts, so threads inherit it.
    let placed = process.place()?;
    let services = process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let mut link = IoxLink::new(&services, "controller", process.wait)?;
    let mut poses = link.source::<PoseEstimate>(&services.poses())?;
    let mut joint_states = link.source::<JointState>(&services.joint_states())?;
    let mut navigation = link.polled::<NavigationCommand>(&services.navigation())?;
    let mut setpoints = link.sink::<JointSetpoint>(&services.setpoints())?;
    let mut events = link.sink::<TargetEvent>(&services.target_events())?;
    let mut drive_events = link.sink::<DriveEvent>(&services.drive_events())?;
    let (_node, mut wake) = link.into_waker();
    let encoder_stale_ms = config.servo.encoder_stale_ms;
    let stats = service::run(
        service::Ports {
            poses: &mut poses,
            joint_states: &mut joint_states,
            navigation: &mut navigation,
            setpoints: &mut setpoints,
            events: &mut events,
            drive_events: &mut drive_events,
            needle,
        },
        &mut wake,
        controller,
        |t| {
            let frame = if t.frame == TargetFrameCode::Robot as u32 {
                TargetFrame::Robot
            } else {
                TargetFrame::Scanner
            };
            spec(t.target_id, Point3::from(t.point_mm), frame, calibration)
        },
        settings,
        &mut |n| tell(n, encoder_stale_ms),
    )?;
    Ok((stats, placed))
}

/// What the loop has to say, on stderr.
fn tell(notice: service::Notice, encoder_stale_ms: f64) {
    match notice {
        service::Notice::NewPublisher => eprintln!(
            "controller: poses from a new publisher (registration restarted): its sequence starts again"
        ),
        service::Notice::EncodersRestarted => eprintln!(
            "controller: joint states from a new publisher (the feed restarted): \
             the target in hand starts again from where the motors are"
        ),
        service::Notice::Drives(e) => match e.state() {
            Some(DriveState::Ready) if e.answers().is_some() => {
                eprintln!("controller: START_UP: the drives answer")
            }
            Some(DriveState::NotReady) => {
                eprintln!(
                    "controller: START_UP: the drives are not ready: {}",
                    e.text()
                )
            }
            Some(DriveState::Fault) => eprintln!(
                "controller: drive fault: {}; every joint held until a START_UP the drives answer",
                e.text()
            ),
            // Stale drives, and their readings back.
            Some(DriveState::Stale | DriveState::Ready) => eprintln!("controller: {}", e.text()),
            _ => {}
        },
        service::Notice::Back { held_ms } => {
            eprintln!("controller: input back after {held_ms:.0} ms of holding; servoing again")
        }
        service::Notice::Holding {
            command: h,
            reason,
            stale_after_ms,
        } => {
            let why = match reason {
                HoldReason::TrackingStale => format!(
                    "stale tracking: no usable pose for {stale_after_ms:.0} ms (the tracker's period and a margin)"
                ),
                HoldReason::EncodersStale => {
                    format!("stale encoders: no joint state for {} ms", encoder_stale_ms)
                }
            };
            eprintln!(
                "controller: {why}; holding the last safe setpoint \
                 (translation {:.3} mm, rotation {:.3}°, insertion {:.3} mm) for target {}",
                h.joints.translation_mm,
                h.joints.rotation_rad.to_degrees(),
                h.joints.insertion_mm,
                h.target.id
            )
        }
    }
}

/// How each target ended, on stderr.
fn tell_results(controller: &Controller) {
    for r in controller.results() {
        match &r.refused_reason {
            Some(reason) => eprintln!("controller: target {} refused: {reason}", r.id),
            None => eprintln!(
                "controller: target {} {} (tracked error {}){}",
                r.id,
                if r.converged {
                    "converged"
                } else {
                    "not converged"
                },
                r.tracked_error_mm
                    .map_or("n/a".to_string(), |e| format!("{e:.3} mm")),
                r.note
                    .as_deref()
                    .map_or(String::new(), |n| format!(": {n}"))
            ),
        }
    }
}
