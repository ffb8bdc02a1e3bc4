//! `controller run`: node → services → ports → loop.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use controller::servo::{Controller, TargetSpec, Tracking};
use nalgebra::Point3;
use robot_model::RobotConfig;
use shared_types::calibration::Calibration;
use shared_types::clock::monotonic_ns;
use shared_types::stats::{Latency, ProcessStats, SampleCounts, SequenceTracker, freshest, hop};
use shared_types::targets::{TargetFrame, read_targets};
use shared_types::transport::{Inbox, Outbox, ProcessArgs, WaitMode, WaitOutcome};
use shared_types::wire::{
    JointSetpoint, PoseEstimate, PoseStatus, TargetCommand, TargetEvent, TargetFrameCode,
};

#[derive(clap::Args)]
pub struct RunArgs {
    /// Calibration JSON (from `registration calibrate`).
    #[arg(long)]
    calibration: PathBuf,
    /// Targets CSV `id,x_mm,y_mm,z_mm`, visited in order; without it, targets
    /// come only from the targets service and the controller runs until stopped.
    #[arg(long)]
    targets: Option<PathBuf>,
    /// The frame of the targets file.
    #[arg(long, value_enum, default_value_t = TargetFrame::Scanner)]
    target_frame: TargetFrame,
    /// Robot configuration (TOML): limits and the [servo] section.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Send the inverse kinematics only, without the tracking servo (for comparison).
    #[arg(long)]
    open_loop: bool,
    /// Start at this target of the file, skipping the ones before it (a
    /// restarted controller resumes where the one before it ended).
    #[arg(long, default_value_t = 0)]
    skip_targets: usize,
    #[command(flatten)]
    process: ProcessArgs,
}

fn spec(id: u32, point: Point3<f64>, frame: TargetFrame, calibration: &Calibration) -> TargetSpec {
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

/// Publishes the results after the first `sent`; returns how many are sent.
fn send_target_events(
    controller: &Controller,
    outbox: &Outbox<TargetEvent>,
    sent: usize,
) -> Result<usize> {
    let results = controller.results();
    for (i, r) in results.iter().enumerate().skip(sent) {
        outbox.send(r.to_event(i as u64, monotonic_ns()))?;
    }
    Ok(results.len())
}

/// `controller run`.
pub fn run(args: &RunArgs) -> Result<()> {
    let calibration = Calibration::read_file(&args.calibration)?;
    let config = RobotConfig::read_file(args.config.as_deref())?;
    let robot = crate::robot_for(&config, Some(&calibration))?;
    let targets = match &args.targets {
        None => Vec::new(),
        Some(path) => {
            let file = std::fs::File::open(path)
                .with_context(|| format!("cannot open targets file {}", path.display()))?;
            read_targets(file, &path.display().to_string())?
                .into_iter()
                .skip(args.skip_targets)
                .map(|t| spec(t.id, t.point_mm, args.target_frame, &calibration))
                .collect()
        }
    };
    let mut controller = Controller::new(robot, config.servo, args.open_loop, targets);
    let idle_check = Duration::from_secs_f64((config.servo.stale_timeout_ms / 4.0).max(1.0) / 1e3);

    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = shared_types::transport::RemoveOnDrop(services.clone());
    let node = services.node("controller")?;
    let poses = Inbox::<PoseEstimate>::open_for(&node, &services.poses(), args.process.wait)?;
    let target_inbox =
        Inbox::<TargetCommand>::open_for(&node, &services.targets(), WaitMode::Spin)?;
    let setpoints = Outbox::<JointSetpoint>::open(&node, &services.setpoints())?;
    let target_events = Outbox::<TargetEvent>::open(&node, &services.target_events())?;
    let mut events_sent = 0usize;

    let mut stats = ProcessStats::new("controller");
    let mut counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    let (mut pose_to_setpoint, mut control_path) = (Latency::default(), Latency::default());
    let mut drained: Vec<PoseEstimate> =
        Vec::with_capacity(shared_types::transport::SUBSCRIBER_BUFFER);
    let mut hold_started: Option<u64> = None;
    let mut source_restarts = 0u64;
    let mut hold_log: Vec<serde_json::Value> = Vec::new();
    loop {
        let outcome = poses.wait(&node, args.process.wait, idle_check)?;
        while let Some(t) = target_inbox.try_receive()? {
            let frame = if t.frame == TargetFrameCode::Robot as u32 {
                TargetFrame::Robot
            } else {
                TargetFrame::Scanner
            };
            controller.add_target(spec(t.id, Point3::from(t.point_mm), frame, &calibration));
        }
        drained.clear();
        while let Some(p) = poses.try_receive()? {
            drained.push(p);
        }
        if poses.take_new_publishers() > 0 {
            eprintln!(
                "controller: poses from a new publisher (registration restarted): its sequence starts again"
            );
            seq = SequenceTracker::default();
            source_restarts += 1;
        }
        let now = monotonic_ns();
        let latest = freshest(&drained, |p| p.seq, &mut seq, &mut counts);
        let usable = latest.filter(|p| p.status() == Some(PoseStatus::Ok));
        if let Some(p) = latest.filter(|p| p.status() != Some(PoseStatus::Ok)) {
            counts.reject(p.status().map_or("unknown_status", PoseStatus::name));
            if let Some(status) = p.status() {
                controller.on_refused(status, now);
            }
        }
        let command = match &usable {
            Some(p) => {
                counts.processed += 1;
                if let Some(since) = hold_started.take() {
                    let held_ms = (now - since) as f64 / 1e6;
                    eprintln!("controller: tracking back after {held_ms:.0} ms; servoing again");
                    hold_log.push(serde_json::json!({ "held_ms": held_ms }));
                }
                controller.on_tracking(
                    &Tracking {
                        translation_mm: p.measured_translation_mm,
                        rotation_rad: p.measured_rotation_rad,
                        insertion_mm: (p.has_insertion != 0).then_some(p.measured_insertion_mm),
                    },
                    now,
                )
            }
            None => {
                let hold = controller.on_idle(now);
                if let Some(h) = &hold {
                    hold_started = Some(now);
                    eprintln!(
                        "controller: stale tracking: no usable pose for {} ms; holding the last safe setpoint \
                         (translation {:.3} mm, rotation {:.3}°, insertion {:.3} mm) for target {}",
                        config.servo.stale_timeout_ms,
                        h.joints.translation_mm,
                        h.joints.rotation_rad.to_degrees(),
                        h.joints.insertion_mm,
                        h.target.id
                    );
                }
                hold
            }
        };
        if let Some(c) = command {
            let commanded = monotonic_ns();
            let sp = c.to_wire(stats.published, usable.as_ref(), commanded);
            if let Some(p) = &usable {
                pose_to_setpoint.record_between(p.registered_ns, commanded);
                control_path.record_between(p.acquired_ns, commanded);
            }
            setpoints.send(sp)?;
            stats.published += 1;
        }
        events_sent = send_target_events(&controller, &target_events, events_sent)?;
        if outcome == WaitOutcome::Terminate || (args.targets.is_some() && controller.done()) {
            break;
        }
    }
    controller.finish();
    send_target_events(&controller, &target_events, events_sent)?;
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
    stats.consumed = Some(counts);
    stats.set_hop(hop::POSE_TO_SETPOINT, &pose_to_setpoint);
    stats.set_hop(hop::ACQUIRED_TO_SETPOINT, &control_path);
    stats.extra = serde_json::json!({
        "targets": controller.results(),
        "holds": controller.holds(),
        "hold_spells": hold_log,
        "holding_at_exit": controller.holding(),
        "open_loop": args.open_loop,
        "source_restarts": source_restarts,
    });
    if let Some(path) = &args.process.stats {
        stats
            .write(path)
            .with_context(|| format!("cannot write stats to {}", path.display()))?;
    }
    Ok(())
}
