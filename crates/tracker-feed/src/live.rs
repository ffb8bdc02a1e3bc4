//! The live subcommands: node → services → ports → loop.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use rand::SeedableRng;
use rand::rngs::StdRng;
use robot_model::{ExitAngle, Joints, RobotConfig};
use shared_types::clock::monotonic_ns;
use shared_types::clock::thread_cpu_ns;
use shared_types::feed::{FeedLayout, FeedWriter, read_feed_file};
use shared_types::link::{Source, Wait, Waker};
use shared_types::plus::{MarkerSource, read_plus_sequence_file};
use shared_types::stats::{
    Latency, ProcessStats, SampleCounts, SequenceCheck, SequenceTracker, hop,
};
use shared_types::transport::{
    IoxLink, Outbox, ProcessArgs, WaitMode, stop_requested, terminating,
};
use shared_types::wire::{JointSetpoint, MarkerSample};
use tracker_feed::plant::Simulation;
use tracker_feed::service::{pace_until, publish_paced};
use tracker_feed::synthetic::SyntheticRobot;

/// How long a feed keeps its publisher after its last sample: iceoryx2
/// drops the samples of a publisher that has gone.
pub const LINGER: Duration = Duration::from_millis(200);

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
    /// The feed file: feed CSV, or a PLUS sequence file (`.mha`, with --markers).
    file: PathBuf,
    /// For a PLUS sequence file: the transforms that are the markers, in order
    /// (`StylusToTracker`, or `StylusToTracker@X/Y/Z` for a point in the tool's frame, mm).
    #[arg(long, value_delimiter = ',', value_name = "NAME[@X/Y/Z],…")]
    markers: Vec<MarkerSource>,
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
    /// Markers per sample in the file (3–8); samples with another count are
    /// refused and counted [default: the first sample's count].
    #[arg(long)]
    markers: Option<usize>,
    /// Stop after this long without a sample, once samples have arrived (s).
    #[arg(long)]
    idle_exit: Option<f64>,
    #[command(flatten)]
    process: ProcessArgs,
}

pub(crate) fn period_ns(rate: f64) -> Result<u64> {
    if !(rate.is_finite() && rate > 0.0 && rate <= 100_000.0) {
        bail!("--rate {rate}: a rate lies in (0, 100000] Hz");
    }
    Ok((1e9 / rate).round() as u64)
}

pub(crate) fn wait_for_subscribers(
    node: &iceoryx2::prelude::Node<shared_types::transport::Events>,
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

pub(crate) fn write_stats(args: &ProcessArgs, stats: &ProcessStats) -> Result<()> {
    if let Some(path) = &args.stats {
        stats
            .write(path)
            .with_context(|| format!("cannot write stats to {}", path.display()))?;
    }
    Ok(())
}

/// What the two threads of `sim` share: the plant, and what the setpoints
/// say the plant is aiming at.
struct Shared {
    sim: Simulation,
    target: Option<(u32, nalgebra::Point3<f64>)>,
}

/// What the setpoint thread measured.
#[derive(Default)]
struct SetpointSide {
    to_plant: Latency,
    whole_loop: Latency,
    counts: SampleCounts,
    source_restarts: u64,
    cpu_ns: u64,
}

/// Receives setpoints until `stop`, woken by the service's event so each is
/// applied the moment it arrives (not at the next sample tick).
fn receive_setpoints(
    services: &shared_types::transport::Services,
    wait: WaitMode,
    shared: &std::sync::Mutex<Shared>,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<SetpointSide> {
    use std::sync::atomic::Ordering;
    let mut link = IoxLink::new(services, "tracker-feed-plant", wait)?;
    let mut setpoints = link.source::<JointSetpoint>(&services.setpoints())?;
    let (_node, mut wake) = link.into_waker();
    let mut side = SetpointSide::default();
    let mut seq = SequenceTracker::default();
    let cpu_start = thread_cpu_ns();
    while !stop.load(Ordering::Relaxed) {
        if wake.wait(Duration::from_millis(20))? == Wait::Stop {
            break;
        }
        while let Some(sp) = setpoints.try_receive()? {
            if setpoints.take_new_publishers() > 0 {
                eprintln!(
                    "tracker-feed: setpoints from a new publisher (controller restarted): its sequence starts again"
                );
                seq = SequenceTracker::default();
                side.source_restarts += 1;
            }
            let received = monotonic_ns();
            wake.observed(0, sp.commanded_ns);
            side.to_plant.record_between(sp.commanded_ns, received);
            if sp.acquired_ns != 0 {
                side.whole_loop.record_between(sp.acquired_ns, received);
            }
            match seq.check(sp.seq) {
                SequenceCheck::NotNewer => side.counts.reject("not_newer"),
                SequenceCheck::InOrder { lost } => {
                    side.counts.lost += lost;
                    side.counts.processed += 1;
                }
            }
            let mut s = shared
                .lock()
                .map_err(|_| anyhow::anyhow!("plant state poisoned"))?;
            s.sim.command(&Joints {
                translation_mm: sp.joints[0],
                rotation_rad: sp.joints[1],
                insertion_mm: sp.joints[2],
            });
            s.target = Some((sp.target_id, nalgebra::Point3::from(sp.target_scanner_mm)));
        }
    }
    side.cpu_ns = thread_cpu_ns() - cpu_start;
    Ok(side)
}

/// `tracker-feed sim`: one thread paces the marker samples, another applies
/// setpoints as they arrive.
pub fn sim(args: &SimArgs) -> Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    let config = RobotConfig::read_file(args.config.as_deref())?;
    let period = period_ns(args.rate)?;
    let plant = config.plant;
    let mut rng = StdRng::seed_from_u64(plant.seed);
    let robot = SyntheticRobot::random(
        &mut rng,
        plant.markers,
        ExitAngle::from_degrees(config.exit_angle_deg)?,
    );
    let shared = Arc::new(Mutex::new(Shared {
        sim: Simulation::new(robot, plant),
        target: None,
    }));
    let stop = Arc::new(AtomicBool::new(false));

    // Pinned and prioritised before any thread starts, so threads inherit it.
    let placed = args.process.place()?;
    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = shared_types::transport::RemoveOnDrop(services.clone());
    let node = std::rc::Rc::new(services.node("tracker-feed")?);
    let mut markers = Outbox::<MarkerSample>::open(&node, &services.markers())?;
    let receiver = {
        let (services, shared, stop, wait) = (
            services.clone(),
            shared.clone(),
            stop.clone(),
            args.process.wait,
        );
        std::thread::spawn(move || receive_setpoints(&services, wait, &shared, &stop))
    };
    wait_for_subscribers(&node, &markers, args.wait_for_subscribers)?;

    let mut stats = ProcessStats::new("tracker-feed");
    let mut lateness = Latency::default();
    let mut true_error: BTreeMap<u32, f64> = BTreeMap::new();
    let start = monotonic_ns();
    let end = args.duration.map(|d| start + (d * 1e9) as u64);
    let dt_s = period as f64 / 1e9;
    let mut next_tick = start;
    let spin = args.process.wait == WaitMode::Spin;
    shared_types::clock::precise_sleeps();
    let cpu_start = thread_cpu_ns();
    let result = (|| -> Result<()> {
        while end.is_none_or(|e| next_tick < e) {
            if !pace_until(next_tick, spin, &stop_requested) {
                break;
            }
            let now = monotonic_ns();
            lateness.record_between(next_tick, now);
            let (sample, error) = {
                let mut s = shared
                    .lock()
                    .map_err(|_| anyhow::anyhow!("plant state poisoned"))?;
                let sample = s.sim.sample(dt_s, now, &mut rng);
                let error = s.target.map(|(id, p)| (id, (s.sim.true_tip() - p).norm()));
                (sample, error)
            };
            // Acquired once the sample is ready: simulating the robot and
            // the tracker is not the pipeline's time.
            let mut wire = MarkerSample::from_feed(&sample, 0)?;
            wire.acquired_ns = monotonic_ns();
            markers.send(wire)?;
            stats.published += 1;
            if let Some((id, e)) = error {
                true_error.insert(id, e);
            }
            // Open-loop load: the schedule does not wait for anyone.
            next_tick += period;
        }
        Ok(())
    })();
    stop.store(true, Ordering::Relaxed);
    let side = receiver
        .join()
        .map_err(|_| anyhow::anyhow!("setpoint thread panicked"))??;
    result?;
    let actual = shared
        .lock()
        .map_err(|_| anyhow::anyhow!("plant state poisoned"))?
        .sim
        .actual();
    stats.set_hop(hop::SETPOINT_TO_PLANT, &side.to_plant);
    stats.set_hop(hop::LOOP, &side.whole_loop);
    stats.set_hop("feed_lateness", &lateness);
    stats.extra = serde_json::json!({
        "cpu_ns": thread_cpu_ns() - cpu_start + side.cpu_ns,
        "placement": placed,
        "true_error_mm": true_error,
        "setpoints": side.counts,
        "setpoint_source_restarts": side.source_restarts,
        "final_joints": { "translation_mm": actual.translation_mm, "rotation_deg": actual.rotation_rad.to_degrees(), "insertion_mm": actual.insertion_mm },
    });
    write_stats(&args.process, &stats)
}

/// `tracker-feed replay`.
pub fn replay(args: &ReplayArgs) -> Result<()> {
    let plus = args
        .file
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mha"));
    let samples = match (plus, args.markers.is_empty()) {
        (true, true) => bail!(
            "{}: a PLUS sequence file needs --markers NAME1,NAME2,NAME3 (its transforms, e.g. StylusToTracker)",
            args.file.display()
        ),
        (true, false) => read_plus_sequence_file(&args.file, &args.markers)?,
        (false, true) => read_feed_file(&args.file)?.1,
        (false, false) => bail!(
            "{}: --markers is for PLUS sequence files (.mha); a feed CSV names its markers m1…mN",
            args.file.display()
        ),
    };
    if samples.is_empty() {
        bail!("{}: no samples to replay", args.file.display());
    }
    let period = period_ns(args.rate)?;
    // Pinned and prioritised before any thread starts, so threads inherit it.
    let placed = args.process.place()?;
    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = shared_types::transport::RemoveOnDrop(services.clone());
    let node = std::rc::Rc::new(services.node("tracker-feed")?);
    let mut markers = Outbox::<MarkerSample>::open(&node, &services.markers())?;
    wait_for_subscribers(&node, &markers, args.wait_for_subscribers)?;

    let first_t = samples[0].t_ns;
    let last = samples.last().expect("non-empty");
    let seq_span = last.seq.saturating_sub(samples[0].seq) + 1;
    let time_span = last.t_ns.saturating_sub(first_t) + period;
    let mut wire = Vec::with_capacity(samples.len());
    for s in &samples {
        wire.push(MarkerSample::from_feed(s, 0)?);
    }
    let start = monotonic_ns();
    let rounds = if args.repeat { u64::MAX } else { 1 };
    let schedule = (0..rounds)
        .flat_map(|round| wire.iter().map(move |w| (round, *w)))
        .enumerate()
        .map(|(index, (round, mut w))| {
            let due = if args.as_recorded {
                start + round * time_span + (w.source_t_ns - first_t)
            } else {
                start + index as u64 * period
            };
            w.seq += round * seq_span;
            w.source_t_ns += round * time_span;
            (due, w)
        });
    let mut stats = publish_paced(
        &mut markers,
        schedule,
        args.process.wait == WaitMode::Spin,
        stop_requested,
    )?;
    // iceoryx2 drops what a departed publisher sent: stay until a subscriber
    // a little behind has taken the tail.
    std::thread::sleep(LINGER);
    stats.extra["placement"] = serde_json::json!(placed);
    write_stats(&args.process, &stats)
}

/// `tracker-feed record`: every sample of the markers service to a feed
/// file. The file's marker count is `--markers`, or the first sample's; a
/// sample that does not fit is counted by reason and reported at exit, and a
/// recording that wrote none of what it received fails.
pub fn record(args: &RecordArgs) -> Result<()> {
    if let Some(n) = args.markers {
        FeedLayout::new(n).with_context(|| format!("--markers {n}"))?;
    }
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut file = Some(std::io::BufWriter::new(file));
    let mut writer: Option<FeedWriter<_>> = None;
    // Pinned and prioritised before any thread starts, so threads inherit it.
    let _placed = args.process.place()?;
    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = shared_types::transport::RemoveOnDrop(services.clone());
    let mut link = IoxLink::new(&services, "tracker-feed-recorder", args.process.wait)?;
    let mut markers = link.source::<MarkerSample>(&services.markers())?;
    let (_node, mut wake) = link.into_waker();

    let mut counts = SampleCounts::default();
    let mut seq = SequenceTracker::default();
    let mut received = 0u64;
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
        let outcome = wake.wait(Duration::from_millis(50))?;
        // A recorder never drops: it drains everything, also after a stop request.
        while let Some(s) = markers.try_receive()? {
            received += 1;
            last_sample = Some(monotonic_ns());
            if markers.take_new_publishers() > 0 {
                seq = SequenceTracker::default();
            }
            match seq.check(s.seq) {
                SequenceCheck::InOrder { lost } => counts.lost += lost,
                SequenceCheck::NotNewer => {
                    counts.reject("not_newer");
                    continue;
                }
            }
            if let Some(f) = file.take() {
                let n = args.markers.unwrap_or(usize::from(s.marker_count));
                let layout = FeedLayout::new(n)
                    .with_context(|| format!("sample {}: {n} markers", s.seq))?
                    .with_tip()
                    .with_joints();
                writer = Some(FeedWriter::new(f, layout)?);
            }
            let Some(w) = writer.as_mut() else {
                bail!("the feed writer of {} was lost", args.out.display());
            };
            if usize::from(s.marker_count) != w.layout().marker_count() {
                counts.reject("marker_count");
                continue;
            }
            w.write(&s.to_feed())?;
            counts.processed += 1;
        }
        if outcome == Wait::Stop {
            break;
        }
    }
    let file_markers = writer.as_ref().map(|w| w.layout().marker_count());
    if let Some(w) = writer {
        w.finish()?;
    } else if args.markers.is_none() {
        // Nothing fixed the layout, so there is not even a header to keep.
        drop(file);
        let _ = std::fs::remove_file(&args.out);
    } else if let (Some(f), Some(n)) = (file, args.markers) {
        FeedWriter::new(f, FeedLayout::new(n)?.with_tip().with_joints())?.finish()?;
    }
    let mut stats = ProcessStats::new("tracker-feed-recorder");
    stats.consumed = Some(counts.clone());
    write_stats(&args.process, &stats)?;
    eprintln!(
        "tracker-feed record: {}",
        record_summary(&counts, received, file_markers, &args.out)
    );
    if received == 0 {
        bail!(
            "no marker sample arrived on {} ; nothing recorded (is the feed on this prefix?)",
            services.markers()
        );
    }
    if counts.processed == 0 {
        bail!(
            "none of the {received} samples received was written to {}",
            args.out.display()
        );
    }
    Ok(())
}

/// What a recording wrote and refused, for its last line.
fn record_summary(
    counts: &SampleCounts,
    received: u64,
    file_markers: Option<usize>,
    out: &std::path::Path,
) -> String {
    let mut text = format!(
        "wrote {} of {received} samples received to {}",
        counts.processed,
        out.display()
    );
    if let Some(n) = counts.rejected.get("marker_count") {
        text.push_str(&format!(
            "; refused {n} with another marker count than the file's {}",
            file_markers.unwrap_or(0)
        ));
    }
    if let Some(n) = counts.rejected.get("not_newer") {
        text.push_str(&format!("; refused {n} not newer than the one before"));
    }
    if counts.lost > 0 {
        text.push_str(&format!(
            "; {} lost (gaps in the sequence numbers)",
            counts.lost
        ));
    }
    text
}
