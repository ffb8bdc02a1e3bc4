//! The live subcommands: node → services → ports → loop.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use rand::SeedableRng;
use rand::rngs::StdRng;
use robot_model::{ExitAngle, Joints, RobotConfig};
use shared_types::clock::monotonic_ns;
use shared_types::feed::{FeedLayout, FeedWriter, read_feed_file};
use shared_types::stats::{
    Latency, ProcessStats, SampleCounts, SequenceCheck, SequenceTracker, hop,
};
use shared_types::transport::{Inbox, Outbox, ProcessArgs, WaitMode, WaitOutcome, terminating};
use shared_types::wire::{JointSetpoint, MarkerSample};
use tracker_feed::plant::Simulation;
use tracker_feed::synthetic::SyntheticRobot;

/// How long a feed waits for its subscribers before giving up.
const SUBSCRIBER_WAIT: Duration = Duration::from_secs(30);

#[derive(clap::Args)]
pub struct SimArgs {
    /// Samples per second.
    #[arg(long, default_value_t = 500.0)]
    rate: f64,
    /// Robot configuration (TOML): the [plant] section sets the simulated errors.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
    /// Publish nothing until this many subscribers listen on the markers service.
    #[arg(long, default_value_t = 0)]
    wait_for_subscribers: usize,
    #[command(flatten)]
    process: ProcessArgs,
}

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The feed file.
    file: PathBuf,
    /// Samples per second.
    #[arg(long, default_value_t = 500.0, conflicts_with = "as_recorded")]
    rate: f64,
    /// Keep the recorded spacing of `t_ns` instead of a fixed rate.
    #[arg(long)]
    as_recorded: bool,
    /// Start again at the end (sequence numbers and times keep increasing).
    #[arg(long = "loop")]
    repeat: bool,
    /// Publish nothing until this many subscribers listen on the markers service.
    #[arg(long, default_value_t = 0)]
    wait_for_subscribers: usize,
    #[command(flatten)]
    process: ProcessArgs,
}

#[derive(clap::Args)]
pub struct RecordArgs {
    /// The feed file to write.
    #[arg(long)]
    out: PathBuf,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
    /// Markers per sample in the file (3–8); samples with another count are refused.
    #[arg(long, default_value_t = 4)]
    markers: usize,
    /// Stop after this long without a sample, once samples have arrived (s).
    #[arg(long)]
    idle_exit: Option<f64>,
    #[command(flatten)]
    process: ProcessArgs,
}

fn period_ns(rate: f64) -> Result<u64> {
    if !(rate.is_finite() && rate > 0.0 && rate <= 100_000.0) {
        bail!("--rate {rate}: a rate lies in (0, 100000] Hz");
    }
    Ok((1e9 / rate).round() as u64)
}

fn wait_for_subscribers(
    node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    outbox: &Outbox<MarkerSample>,
    wanted: usize,
) -> Result<()> {
    let start = std::time::Instant::now();
    while outbox.subscribers() < wanted {
        if terminating(node) {
            return Ok(());
        }
        if start.elapsed() > SUBSCRIBER_WAIT {
            bail!(
                "{} of {wanted} subscribers on the markers service after {SUBSCRIBER_WAIT:?}",
                outbox.subscribers()
            );
        }
        let _ = node.wait(Duration::from_millis(2));
    }
    Ok(())
}

fn write_stats(args: &ProcessArgs, stats: &ProcessStats) -> Result<()> {
    if let Some(path) = &args.stats {
        stats
            .write(path)
            .with_context(|| format!("cannot write stats to {}", path.display()))?;
    }
    Ok(())
}

/// `tracker-feed sim`.
pub fn sim(args: &SimArgs) -> Result<()> {
    let config = RobotConfig::read_file(args.config.as_deref())?;
    let period = period_ns(args.rate)?;
    let plant = config.plant;
    let mut rng = StdRng::seed_from_u64(plant.seed);
    let robot = SyntheticRobot::random(
        &mut rng,
        plant.markers,
        ExitAngle::from_degrees(config.exit_angle_deg)?,
    );
    let mut sim = Simulation::new(robot, plant);

    let services = args.process.services();
    let node = services.node("tracker-feed")?;
    let markers = Outbox::<MarkerSample>::open(&node, &services.markers())?;
    let setpoints = Inbox::<JointSetpoint>::open(&node, &services.setpoints())?;
    wait_for_subscribers(&node, &markers, args.wait_for_subscribers)?;

    let mut stats = ProcessStats::new("tracker-feed");
    let (mut to_plant, mut whole_loop, mut lateness) =
        (Latency::default(), Latency::default(), Latency::default());
    let mut true_error: BTreeMap<u32, f64> = BTreeMap::new();
    let mut target: Option<(u32, nalgebra::Point3<f64>)> = None;
    let mut setpoint_counts = SampleCounts::default();
    let mut setpoint_seq = SequenceTracker::default();
    let start = monotonic_ns();
    let end = args.duration.map(|d| start + (d * 1e9) as u64);
    let mut next_tick = start;
    let dt_s = period as f64 / 1e9;
    loop {
        let now = monotonic_ns();
        if end.is_some_and(|e| now >= e) {
            break;
        }
        if now < next_tick {
            match setpoints.wait(
                &node,
                args.process.wait,
                Duration::from_nanos(next_tick - now),
            )? {
                WaitOutcome::Terminate => break,
                WaitOutcome::Ready | WaitOutcome::TimedOut => {}
            }
        }
        while let Some(sp) = setpoints.try_receive()? {
            let received = monotonic_ns();
            to_plant.record_between(sp.commanded_ns, received);
            whole_loop.record_between(sp.acquired_ns, received);
            match setpoint_seq.check(sp.source_seq) {
                SequenceCheck::InOrder { .. } => setpoint_counts.processed += 1,
                SequenceCheck::NotNewer => setpoint_counts.reject("not_newer"),
            }
            sim.command(&Joints {
                translation_mm: sp.joints[0],
                rotation_rad: sp.joints[1],
                insertion_mm: sp.joints[2],
            });
            target = Some((sp.target_id, nalgebra::Point3::from(sp.target_scanner_mm)));
        }
        let now = monotonic_ns();
        if now >= next_tick {
            lateness.record_between(next_tick, now);
            let sample = sim.sample(dt_s, now, &mut rng);
            markers.send(MarkerSample::from_feed(&sample, now)?)?;
            stats.published += 1;
            if let Some((id, p)) = target {
                true_error.insert(id, (sim.true_tip() - p).norm());
            }
            // Open-loop load: the schedule does not wait for anyone.
            next_tick += period;
        }
    }
    stats.set_hop(hop::SETPOINT_TO_PLANT, &to_plant);
    stats.set_hop(hop::LOOP, &whole_loop);
    stats.set_hop("feed_lateness", &lateness);
    stats.extra = serde_json::json!({
        "true_error_mm": true_error,
        "setpoints": setpoint_counts,
        "final_joints": { "translation_mm": sim.actual().translation_mm, "rotation_deg": sim.actual().rotation_rad.to_degrees(), "insertion_mm": sim.actual().insertion_mm },
    });
    write_stats(&args.process, &stats)
}

/// `tracker-feed replay`.
pub fn replay(args: &ReplayArgs) -> Result<()> {
    let (_, samples) = read_feed_file(&args.file)?;
    if samples.is_empty() {
        bail!("{}: no samples to replay", args.file.display());
    }
    let period = period_ns(args.rate)?;
    let services = args.process.services();
    let node = services.node("tracker-feed")?;
    let markers = Outbox::<MarkerSample>::open(&node, &services.markers())?;
    wait_for_subscribers(&node, &markers, args.wait_for_subscribers)?;

    let first_t = samples[0].t_ns;
    let last = samples.last().expect("non-empty");
    let seq_span = last.seq.saturating_sub(samples[0].seq) + 1;
    let time_span = last.t_ns.saturating_sub(first_t) + period;
    let mut stats = ProcessStats::new("tracker-feed");
    let start = monotonic_ns();
    let mut index: u64 = 0;
    'outer: for round in 0u64.. {
        for s in &samples {
            let due = if args.as_recorded {
                start + round * time_span + (s.t_ns - first_t)
            } else {
                start + index * period
            };
            loop {
                let now = monotonic_ns();
                if now >= due {
                    break;
                }
                if terminating(&node) {
                    break 'outer;
                }
                match args.process.wait {
                    WaitMode::Block => {
                        let _ = node.wait(Duration::from_nanos(due - now));
                    }
                    WaitMode::Spin => std::hint::spin_loop(),
                }
            }
            let mut wire = MarkerSample::from_feed(s, monotonic_ns())?;
            wire.seq += round * seq_span;
            wire.source_t_ns += round * time_span;
            markers.send(wire)?;
            stats.published += 1;
            index += 1;
        }
        if !args.repeat {
            break;
        }
    }
    write_stats(&args.process, &stats)
}

/// `tracker-feed record`.
pub fn record(args: &RecordArgs) -> Result<()> {
    let layout = FeedLayout::new(args.markers)?.with_tip().with_joints();
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut writer = FeedWriter::new(std::io::BufWriter::new(file), layout)?;
    let services = args.process.services();
    let node = services.node("tracker-feed-recorder")?;
    let markers = Inbox::<MarkerSample>::open(&node, &services.markers())?;

    let mut counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    let start = monotonic_ns();
    let end = args.duration.map(|d| start + (d * 1e9) as u64);
    let mut last_sample: Option<u64> = None;
    loop {
        let now = monotonic_ns();
        if end.is_some_and(|e| now >= e) {
            break;
        }
        if let (Some(idle), Some(last)) = (args.idle_exit, last_sample) {
            if (now - last) as f64 / 1e9 > idle {
                break;
            }
        }
        let outcome = markers.wait(&node, args.process.wait, Duration::from_millis(50))?;
        // A recorder never drops: it drains everything, also after a stop request.
        while let Some(s) = markers.try_receive()? {
            last_sample = Some(monotonic_ns());
            match seq.check(s.seq) {
                SequenceCheck::InOrder { lost } => counts.lost += lost,
                SequenceCheck::NotNewer => {
                    counts.reject("not_newer");
                    continue;
                }
            }
            if usize::from(s.marker_count) != args.markers {
                counts.reject("marker_count");
                continue;
            }
            writer.write(&s.to_feed())?;
            counts.processed += 1;
        }
        if outcome == WaitOutcome::Terminate {
            break;
        }
    }
    writer.finish()?;
    let mut stats = ProcessStats::new("tracker-feed-recorder");
    stats.consumed = Some(counts);
    write_stats(&args.process, &stats)
}
