//! The live subcommands: node → services → ports → loop.

use shared_types::process::Process;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formats::feed::{FeedLayout, FeedSample, FeedWriter, read_feed_file};
use formats::joints::{JointRow, JointsWriter, read_joints_file};
use formats::plus::{MarkerSource, read_plus_sequence_file};
use shared_types::clock::monotonic_ns;
use shared_types::figures::RecorderFigures;
use shared_types::process_stats::ProcessStats;
use shared_types::stats::SampleCounts;
use shared_types::wire::{JointState, MarkerSample};
use tracker_feed::service::publish_paced;
use transport::link::{Wait, Waker};
use transport::sequenced::{SequencedInput, Taken};
use transport::services::{IoxLink, Outbox, ProcessArgs, WaitMode, stop_requested, terminating};

/// How long a feed keeps its publisher after its last sample: iceoryx2
/// drops the samples of a publisher that has gone.
pub const LINGER: Duration = Duration::from_millis(200);

/// How long a feed waits for its subscribers before giving up.
const SUBSCRIBER_WAIT: Duration = Duration::from_secs(30);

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
    /// A joint-state file recorded with the feed (`record --joints-out`): its
    /// readings are published on the joint-states service, on the same
    /// recorded clock as the markers (so with --as-recorded).
    #[arg(
        long,
        value_name = "FILE",
        requires = "as_recorded",
        conflicts_with = "repeat"
    )]
    joints: Option<PathBuf>,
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
    /// Markers per sample in the file (3–16); samples with another count are
    /// refused and counted [default: the first sample's count].
    #[arg(long)]
    markers: Option<usize>,
    /// Stop after this long without a sample, once samples have arrived (s).
    #[arg(long)]
    idle_exit: Option<f64>,
    /// Also write the joint states (the encoders) to this file.
    #[arg(long, value_name = "FILE")]
    joints_out: Option<PathBuf>,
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
    node: &iceoryx2::prelude::Node<transport::services::Events>,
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

/// `tracker-feed replay`: the file (and its joint states) read, the
/// schedule made, the markers published on it and the joint states on a
/// thread of their own.
pub fn replay(args: &ReplayArgs) -> Result<()> {
    let samples = replay_samples(args)?;
    let period = period_ns(args.rate)?;
    // Pinned and prioritised before any thread starts, so threads inherit it.
    let placed = args.process.place()?;
    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let node = std::rc::Rc::new(services.node("tracker-feed")?);
    let mut markers = Outbox::<MarkerSample>::open(&node, &services.markers())?;
    wait_for_subscribers(&node, &markers, args.wait_for_subscribers)?;

    let joints = match &args.joints {
        Some(path) => {
            let rows = read_joints_file(path)?;
            if rows.is_empty() {
                bail!("{}: no joint states to replay", path.display());
            }
            rows
        }
        None => Vec::new(),
    };
    // One recorded clock for both files.
    let first_t = joints
        .first()
        .map_or(samples[0].t_ns, |j| j.t_ns.min(samples[0].t_ns));
    let last = samples.last().expect("non-empty");
    let seq_span = last.seq.saturating_sub(samples[0].seq) + 1;
    let time_span = last.t_ns.saturating_sub(first_t) + period;
    let mut wire = Vec::with_capacity(samples.len());
    for s in &samples {
        wire.push(s.to_wire(0)?);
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
    let spin = args.process.wait == WaitMode::Spin;
    let joint_thread = (!joints.is_empty()).then(|| {
        let schedule: Vec<(u64, JointState)> = joints
            .iter()
            .map(|j| (start + j.t_ns.saturating_sub(first_t), j.to_wire(0)))
            .collect();
        replay_joint_states(services.clone(), schedule, spin)
    });
    let (mut stats, mut figures) = publish_paced(&mut markers, schedule, spin, stop_requested)?;
    if let Some(t) = joint_thread {
        let published = t
            .join()
            .map_err(|_| anyhow::anyhow!("joint-state thread panicked"))??;
        figures.joint_states_published = Some(published);
    }
    // iceoryx2 drops what a departed publisher sent: stay until a subscriber
    // a little behind has taken the tail.
    std::thread::sleep(LINGER);
    stats.placement = Some(placed);
    stats.set_figures(figures);
    Ok(args.process.write_stats(&stats)?)
}

/// The samples of the file to replay: a feed CSV, or a PLUS sequence file
/// with `--markers` naming its transforms.
fn replay_samples(args: &ReplayArgs) -> Result<Vec<FeedSample>> {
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
    Ok(samples)
}

/// Publishes the joint states on their schedule, on a thread of its own;
/// the thread gives how many it published.
fn replay_joint_states(
    services: transport::services::Services,
    schedule: Vec<(u64, JointState)>,
    spin: bool,
) -> std::thread::JoinHandle<Result<u64>> {
    std::thread::spawn(move || -> Result<u64> {
        let node = std::rc::Rc::new(services.node("tracker-feed-joints")?);
        let mut out = Outbox::<JointState>::open(&node, &services.joint_states())?;
        let (stats, _) = publish_paced(&mut out, schedule, spin, stop_requested)?;
        std::thread::sleep(LINGER);
        Ok(stats.published)
    })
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
    // Pinned and prioritised before any thread starts, so threads inherit it.
    let _placed = args.process.place()?;
    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let mut link = IoxLink::new(&services, "tracker-feed-recorder", args.process.wait)?;
    let mut markers = link.source::<MarkerSample>(&services.markers())?;
    let joint_states = match &args.joints_out {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?;
            let writer = JointsWriter::new(std::io::BufWriter::new(file))
                .with_context(|| format!("cannot write {}", path.display()))?;
            Some((link.source::<JointState>(&services.joint_states())?, writer))
        }
        None => None,
    };
    let (_node, mut wake) = link.into_waker();
    let mut recorder = Recorder {
        args,
        file: Some(std::io::BufWriter::new(file)),
        writer: None,
        counts: SampleCounts::default(),
        input: SequencedInput::default(),
        joint_states,
        joint_counts: SampleCounts::default(),
        joint_input: SequencedInput::default(),
        last_sample: None,
    };
    let start = monotonic_ns();
    let end = args.duration.map(|d| start + (d * 1e9) as u64);
    loop {
        let now = monotonic_ns();
        if end.is_some_and(|e| now >= e) || recorder.idle_past(now) {
            break;
        }
        let outcome = wake.wait(Duration::from_millis(50))?;
        // A recorder never drops: it drains everything, also after a stop request.
        recorder.take_joint_states()?;
        recorder.take_markers(&mut markers)?;
        if outcome == Wait::Stop {
            break;
        }
    }
    recorder.finish(&services)
}

/// What `record` writes to, and what it has received and written.
struct Recorder<'a> {
    args: &'a RecordArgs,
    /// The file, until the first sample (or `--markers`) fixes its layout.
    file: Option<std::io::BufWriter<std::fs::File>>,
    writer: Option<FeedWriter<std::io::BufWriter<std::fs::File>>>,
    counts: SampleCounts,
    input: SequencedInput,
    /// With `--joints-out`: the joint states and their file.
    joint_states: Option<(
        transport::services::IoxSource<JointState>,
        JointsWriter<std::io::BufWriter<std::fs::File>>,
    )>,
    joint_counts: SampleCounts,
    joint_input: SequencedInput,
    last_sample: Option<u64>,
}

impl Recorder<'_> {
    /// Whether `--idle-exit` seconds have passed since the last sample.
    fn idle_past(&self, now: u64) -> bool {
        match (self.args.idle_exit, self.last_sample) {
            (Some(idle), Some(last)) => (now - last) as f64 / 1e9 > idle,
            _ => false,
        }
    }

    /// Marker samples received: each written or refused with its reason
    /// (the gaps are counted lost, not received).
    fn received(&self) -> u64 {
        self.counts.total() - self.counts.lost
    }

    /// Writes every joint state that arrived, in order.
    fn take_joint_states(&mut self) -> Result<()> {
        let Some((source, writer)) = self.joint_states.as_mut() else {
            return Ok(());
        };
        while let Some(Taken { sample: j, .. }) =
            self.joint_input.next(source, &mut self.joint_counts)?
        {
            self.last_sample = Some(monotonic_ns());
            writer.write(&JointRow::from_wire(&j))?;
            self.joint_counts.processed += 1;
        }
        Ok(())
    }

    /// Writes every marker sample that arrived and fits the file's layout.
    fn take_markers(
        &mut self,
        markers: &mut transport::services::IoxSource<MarkerSample>,
    ) -> Result<()> {
        while let Some(Taken { sample: s, .. }) = self.input.next(markers, &mut self.counts)? {
            self.last_sample = Some(monotonic_ns());
            if let Some(f) = self.file.take() {
                let n = self.args.markers.unwrap_or(usize::from(s.marker_count));
                let layout = FeedLayout::new(n)
                    .with_context(|| format!("sample {}: {n} markers", s.seq))?
                    .with_tip()
                    .with_joints();
                self.writer = Some(FeedWriter::new(f, layout)?);
            }
            let Some(w) = self.writer.as_mut() else {
                bail!("the feed writer of {} was lost", self.args.out.display());
            };
            if usize::from(s.marker_count) != w.layout().marker_count() {
                self.counts.reject("marker_count");
                continue;
            }
            w.write(&FeedSample::from_wire(&s))?;
            self.counts.processed += 1;
        }
        Ok(())
    }

    /// Closes the files (a recording with no layout leaves no file), writes
    /// the stats and says what was written; an error if nothing was.
    fn finish(self, services: &transport::services::Services) -> Result<()> {
        let args = self.args;
        let received = self.received();
        let file_markers = self.writer.as_ref().map(|w| w.layout().marker_count());
        if let Some(w) = self.writer {
            w.finish()?;
        } else if args.markers.is_none() {
            // Nothing fixed the layout, so there is not even a header to keep.
            drop(self.file);
            let _ = std::fs::remove_file(&args.out);
        } else if let (Some(f), Some(n)) = (self.file, args.markers) {
            FeedWriter::new(f, FeedLayout::new(n)?.with_tip().with_joints())?.finish()?;
        }
        let mut stats = ProcessStats::new(Process::TrackerFeedRecorder);
        stats.consumed = Some(self.counts.clone());
        if let Some((_, writer)) = self.joint_states {
            writer.finish()?;
            stats.set_figures(RecorderFigures {
                joint_states: Some(self.joint_counts.clone()),
            });
            if let Some(path) = &args.joints_out {
                eprintln!(
                    "tracker-feed record: wrote {} joint states to {}{}",
                    self.joint_counts.processed,
                    path.display(),
                    if self.joint_counts.lost > 0 {
                        format!(
                            "; {} lost (gaps in the sequence numbers)",
                            self.joint_counts.lost
                        )
                    } else {
                        String::new()
                    }
                );
            }
        }
        args.process.write_stats(&stats)?;
        eprintln!(
            "tracker-feed record: {}",
            record_summary(&self.counts, received, file_markers, &args.out)
        );
        if received == 0 {
            bail!(
                "no marker sample arrived on {} ; nothing recorded (is the feed on this prefix?)",
                services.markers()
            );
        }
        if self.counts.processed == 0 {
            bail!(
                "none of the {received} samples received was written to {}",
                args.out.display()
            );
        }
        Ok(())
    }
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
