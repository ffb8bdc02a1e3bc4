//! The pose service (`run`) and its offline twin (`process`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use formats::calibration::Calibration;
use formats::feed::read_feed_file;
use registration::Registrar;
use registration::args::RunArgs;
use registration::service;
use robot_model::RobotConfig;
use shared_types::stats::SampleCounts;
use shared_types::wire::{MarkerSample, PoseEstimate, PoseStatus};
use transport::services::{IoxLink, ProcessArgs};

/// `registration run`'s command line: the run's flags (typed in the
/// library, for the launcher) and the flags every process shares.
#[derive(clap::Args)]
pub struct RunCommand {
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    process: ProcessArgs,
}

#[derive(clap::Args)]
pub struct ProcessFileArgs {
    /// The feed file.
    #[arg(long)]
    feed: PathBuf,
    /// Calibration JSON.
    #[arg(long)]
    calibration: PathBuf,
    /// Robot configuration (TOML), for the gates.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where to write the CSV.
    #[arg(long)]
    out: PathBuf,
}

/// `registration run`: node → services → ports → the loop.
pub fn run(command: &RunCommand) -> Result<()> {
    let RunCommand { run: args, process } = command;
    let calibration = Calibration::read_file(&args.calibration)?;
    let config = RobotConfig::read_file(args.config.as_deref())?;
    let mut registrar = Registrar::new(&calibration, config.registration);
    let settings = service::Settings {
        stale: Duration::from_secs_f64(config.servo.stale_timeout_ms / 1e3),
        stale_margin: Duration::from_secs_f64(config.servo.stale_margin_ms / 1e3),
        until_upstream_leaves: false,
    };

    // Pinned and prioritised before any thread starts, so threads inherit it.
    let placed = process.place()?;
    let services = process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let mut link = IoxLink::new(&services, "registration", process.wait)?;
    let mut markers = link.source::<MarkerSample>(&services.markers())?;
    let mut poses = link.sink::<PoseEstimate>(&services.poses())?;
    let (_node, mut wake) = link.into_waker();

    let mut stats = service::run(
        &mut markers,
        &mut poses,
        &mut wake,
        &mut registrar,
        settings,
        &mut |n| eprintln!("registration: {n}"),
    )?;
    stats.placement = Some(placed);
    process.write_stats(&stats)?;
    Ok(())
}

/// `registration process`.
pub fn process_file(args: &ProcessFileArgs) -> Result<()> {
    let calibration = Calibration::read_file(&args.calibration)?;
    let config = RobotConfig::read_file(args.config.as_deref())?;
    let mut registrar = Registrar::new(&calibration, config.registration);
    let (_, samples) = read_feed_file(&args.feed)?;
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut out = csv::Writer::from_writer(std::io::BufWriter::new(file));
    out.write_record([
        "seq",
        "t_ns",
        "status",
        "translation_mm",
        "rotation_deg",
        "fre_mm",
        "base_offset_mm",
    ])?;
    let mut counts = SampleCounts::default();
    for s in &samples {
        let wire = s.to_wire(s.t_ns)?;
        let pose = registrar.register(&wire, None);
        let status = pose.status().map_or("unknown_status", PoseStatus::name);
        if status == PoseStatus::Ok.name() {
            counts.processed += 1;
        } else {
            counts.reject(status);
        }
        let f = |v: f64| format!("{v:.6}");
        out.write_record([
            s.seq.to_string(),
            s.t_ns.to_string(),
            status.to_string(),
            f(pose.measured_translation_mm),
            f(pose.measured_rotation_rad.to_degrees()),
            f(pose.fre_mm),
            f(pose.base_offset_mm),
        ])?;
    }
    out.flush()?;
    eprintln!(
        "registration: {} samples, {} usable, rejected {:?}; wrote {}",
        samples.len(),
        counts.processed,
        counts.rejected,
        args.out.display()
    );
    Ok(())
}
