//! The pose service (`run`) and its offline twin (`process`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use registration::Registrar;
use robot_model::RobotConfig;
use shared_types::calibration::Calibration;
use shared_types::clock::monotonic_ns;
use shared_types::feed::read_feed_file;
use shared_types::stats::{
    Latency, ProcessStats, RefusalWatch, SampleCounts, SequenceTracker, freshest, hop,
};
use shared_types::transport::{Inbox, Outbox, ProcessArgs, WaitOutcome};
use shared_types::wire::{MarkerSample, PoseEstimate, PoseStatus};

#[derive(clap::Args)]
pub struct RunArgs {
    /// Calibration JSON (from `registration calibrate`).
    #[arg(long)]
    calibration: PathBuf,
    /// Robot configuration (TOML): the [registration] gates and the stale timeout.
    #[arg(long)]
    config: Option<PathBuf>,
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

/// How long every pose must have been refused before registration says so
/// (and why): long enough not to cry wolf at a burst of spikes.
const REFUSAL_REPORT_NS: u64 = 1_000_000_000;

/// `registration run`.
pub fn run(args: &RunArgs) -> Result<()> {
    let calibration = Calibration::read_file(&args.calibration)?;
    let config = RobotConfig::read_file(args.config.as_deref())?;
    let mut registrar = Registrar::new(&calibration, config.registration);
    let stale = Duration::from_secs_f64(config.servo.stale_timeout_ms / 1e3);

    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = shared_types::transport::RemoveOnDrop(services.clone());
    let node = services.node("registration")?;
    let markers = Inbox::<MarkerSample>::open_for(&node, &services.markers(), args.process.wait)?;
    let poses = Outbox::<PoseEstimate>::open(&node, &services.poses())?;

    let mut stats = ProcessStats::new("registration");
    let mut counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    let mut latency = Latency::default();
    let mut drained: Vec<MarkerSample> =
        Vec::with_capacity(shared_types::transport::SUBSCRIBER_BUFFER);
    let mut last_input: Option<u64> = None;
    let mut stale_spells = 0u64;
    let mut source_restarts = 0u64;
    let mut stale_now = false;
    let mut refusals = RefusalWatch::default();
    let mut refusal_spells = 0u64;
    loop {
        let outcome = markers.wait(&node, args.process.wait, stale)?;
        drained.clear();
        while let Some(s) = markers.try_receive()? {
            drained.push(s);
        }
        if markers.take_new_publishers() > 0 {
            eprintln!(
                "registration: markers from a new publisher (tracker-feed restarted): its sequence starts again"
            );
            seq = SequenceTracker::default();
            registrar.new_stream();
            source_restarts += 1;
        }
        let now = monotonic_ns();
        if let Some(sample) = freshest(&drained, |s| s.seq, &mut seq, &mut counts) {
            last_input = Some(now);
            if stale_now {
                eprintln!("registration: input back after a stale spell");
                stale_now = false;
            }
            let mut pose = registrar.register(&sample, 0);
            counts.count_pose(pose.status());
            match pose.status() {
                Some(PoseStatus::Ok) => refusals.usable(),
                Some(status) => refusals.refused(status, now),
                None => {}
            }
            if let Some(spell) = refusals.due(REFUSAL_REPORT_NS) {
                eprintln!("registration: {spell}");
                refusal_spells += 1;
            }
            pose.seq = stats.published;
            pose.registered_ns = monotonic_ns();
            latency.record_between(pose.acquired_ns, pose.registered_ns);
            poses.send(pose)?;
            stats.published += 1;
        } else if let Some(last) = last_input {
            if !stale_now && now.saturating_sub(last) > stale.as_nanos() as u64 {
                stale_now = true;
                stale_spells += 1;
                eprintln!(
                    "registration: stale input: no marker sample for {} ms",
                    stale.as_millis()
                );
            }
        }
        if outcome == WaitOutcome::Terminate {
            break;
        }
    }
    stats.consumed = Some(counts);
    stats.set_hop(hop::MARKERS_TO_POSE, &latency);
    stats.extra = serde_json::json!({ "stale_spells": stale_spells, "source_restarts": source_restarts, "refusal_spells": refusal_spells });
    if let Some(path) = &args.process.stats {
        stats
            .write(path)
            .with_context(|| format!("cannot write stats to {}", path.display()))?;
    }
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
        let wire = MarkerSample::from_feed(s, s.t_ns)?;
        let pose = registrar.register(&wire, 0);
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
