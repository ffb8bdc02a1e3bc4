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
use shared_types::figures::{ControllerFigures, FeedFigures};
use shared_types::process_stats::ProcessStats;
use shared_types::stats::Latency;
use shared_types::wire::{
    JointSetpoint, JointState, MarkerSample, PoseEstimate, SetpointStatus, TargetEvent,
};
use simulator::SimulatedConfig;
use simulator::timing::{ScannerArgs, Stamps};
use transport::command_line::flags_of;
use transport::link::Source;
use transport::placement::{KeepAwake, PIPELINE, PipelineIdle, Placement, WaitChoice};
use transport::services::{
    Events, IoxLink, IoxSource, RemoveOnDrop, Services, WaitMode, stop_requested, terminating,
};

use crate::live_robot::{self, Backend, Given, RobotKind, START_UP_TIMEOUT, TrackerSource};

mod args;
mod children;
mod finish;
mod plan;
mod watch;

pub use args::RunArgs;
use args::*;
use children::*;
use finish::*;
use plan::*;
use watch::*;

/// How long a run with targets lasts at most, unless --duration says.
const DEFAULT_DURATION_S: f64 = 120.0;

/// Pipeline order: each consumer is stopped after its source, so it drains
/// what the source sent.
const STOP_ORDER: [Process; 5] = Process::GUIDANCE;

/// `guidance run`. Whatever happens, every child is stopped and every
/// resource of the run's prefix is removed before this returns.
pub fn run(args: &RunArgs) -> Result<bool> {
    rebuild_under_cargo()?;
    let config = SimulatedConfig::read(args.config.as_deref())?;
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
    let watched = watch(
        (args, &flags),
        &node,
        &mut children,
        &mut witnesses,
        &mut audit,
    )?;
    let child_reports = stop_children(&mut children, &mut witnesses, &mut audit, &watched)?;
    let kept_awake = keep_awake.map(KeepAwake::finish);
    // Whatever a killed child left in iceoryx2 goes while a node is there to
    // do it.
    node.try_cleanup_dead_nodes();

    let account = audit.finish();
    let stats = children_stats(&children);
    let controller: Option<&ControllerFigures> = report::figures_of(&stats);
    let plant = report::figures_of::<FeedFigures>(&stats).and_then(|f| f.plant.as_ref());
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
            holds: controller.map(|c| c.holds),
            stops: plant.map(|p| p.stops.clone()),
            drive_faults: controller.map(|c| c.faults.clone()),
            drive_fault_at_exit: controller.and_then(|c| c.fault_at_exit.clone()),
            faults_struck: plant.map(|p| p.faults.clone()),
            needle_insertions: plant.and_then(|p| p.needle_insertions.clone()),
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
