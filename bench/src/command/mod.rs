//! `guidance bench` (the driver) and `guidance bench-stage` (one stage as a
//! process, started by the driver).

use shared_types::process::Process;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::roles::{self, IDLE, IoxStage, Role, RunShape, SocketLink};
use crate::stage::{self, FeedPlan, ROUND_TRIP};
use crate::summary::{FloorResult, RUN_HOPS, RunLabel, RunResult, table};
use crate::transports::{ChannelInputs, Endpoints, Transport, channel};
use crate::{Setup, plot, raw};
use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::prelude::ipc;
use shared_types::process_stats::ProcessStats;
use shared_types::stats::Latency;
use shared_types::wire::{JointSetpoint, MarkerSample, PoseEstimate};
use transport::link::Waiter;
use transport::placement::{self, KeepAwake, PipelineIdle, Placement, ProcessPlacement};
use transport::services::{Events, RemoveOnDrop, Services, WaitMode, stop_requested};

mod driver;
mod plan;
mod stage_process;

use driver::*;
use plan::*;
pub use stage_process::{StageArgs, stage_process};

/// Rates the sustained-rate search tries, in order, until one is not held.
const SEARCH_LADDER_HZ: [f64; 7] = [
    1_000.0, 2_000.0, 5_000.0, 10_000.0, 20_000.0, 50_000.0, 100_000.0,
];

fn wait_name(w: WaitMode) -> &'static str {
    w.name()
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Transports to compare.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = Transport::ALL)]
    transports: Vec<Transport>,
    /// Wait strategies to compare.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [WaitMode::Block, WaitMode::Spin, WaitMode::Adaptive])]
    wait: Vec<WaitMode>,
    /// Where the stages run, to compare: `none`, `one-core` (the pipeline on
    /// one CPU, SCHED_FIFO in pipeline order where permitted), `spread`
    /// (registration on CPU 0, controller and feed on CPU 1).
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [Placement::None])]
    placement: Vec<Placement>,
    /// What a placement's pinned CPUs do between samples, as `guidance run
    /// --pipeline-idle`: polled by a lowest-priority thread (`poll`) or
    /// halted (`halt`). No effect with `--placement none`.
    #[arg(long, value_enum, default_value_t = PipelineIdle::Poll)]
    pipeline_idle: PipelineIdle,
    /// Marker samples per second.
    #[arg(long, default_value_t = 1000.0, allow_negative_numbers = true)]
    rate: f64,
    /// Seconds of load per transport and strategy (and per step of the sustained-rate search).
    #[arg(long, default_value_t = 5.0, allow_negative_numbers = true)]
    duration: f64,
    /// Split each transport's load into this many rounds, taken in turn with
    /// the others', so that a machine that gets noisier during the run
    /// weighs on every transport alike.
    #[arg(long, default_value_t = 3)]
    rounds: u32,
    /// Markers per sample (3–16).
    #[arg(long, default_value_t = 4)]
    markers: usize,
    /// Extra subscribers of the markers (a recorder, a monitor), to show what
    /// fan-out costs; a list (`0,3`) runs each count side by side.
    #[arg(long, value_delimiter = ',', default_values_t = [0usize])]
    subscribers: Vec<usize>,
    /// Ask for no real-time priority (neither for the feed nor, with a
    /// placement, the stages).
    #[arg(long)]
    no_realtime: bool,
    /// Round trips per floor measurement.
    #[arg(long, default_value_t = 10_000)]
    floor_rounds: u64,
    /// Skip the sustained-rate search.
    #[arg(long)]
    no_search: bool,
    /// The rates the sustained-rate search tries, in order, until one is not held (Hz).
    #[arg(long, value_delimiter = ',', default_values_t = SEARCH_LADDER_HZ)]
    search_rates: Vec<f64>,
    /// Keep the distributions, the plot, the JSON and the stage logs here
    /// (default: a new directory under the system's temp dir).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the JSON on stdout (the table then goes to stderr).
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn write_distribution(path: &Path, latency: &Latency) -> Result<()> {
    std::fs::write(path, latency.percentile_distribution())
        .with_context(|| format!("write {}", path.display()))
}

/// `guidance bench`: the flags checked, the floors measured, the loads run
/// round by round, the sustained rate searched, then the files and the
/// table.
pub fn bench(args: &BenchArgs) -> Result<()> {
    check(args)?;
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let realtime = !args.no_realtime;
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("needle-bridge-bench-{}", std::process::id())),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("create {}", out.display()))?;
    let mut driver = Driver {
        args,
        out: out.clone(),
        setup: Setup::new(args.markers)?,
        runs_started: 0,
        cores,
        extra: 0,
        prefixes: Vec::new(),
    };
    let notes = spin_notes(args, cores, realtime);
    let plan = Plan::of(args, cores, realtime);
    let progress = progress_bar(args, &plan);
    let floors = plan.measure_floors(&mut driver, &progress)?;
    let runs = plan.run_loads(&mut driver, &progress)?;
    let (sustained, search_runs) = search_sustained(&mut driver, cores, realtime, &progress)?;
    progress.finish_and_clear();

    let plot_path = write_files(args, &out, &runs, &floors)?;
    let report = serde_json::json!({
        "machine": { "cores": cores },
        "rate_hz": args.rate,
        "duration_s": args.duration,
        "rounds": args.rounds.max(1),
        "markers": args.markers,
        "subscribers": args.subscribers,
        "placements": args.placement.iter().map(|p| p.name()).collect::<Vec<_>>(),
        "pipeline_idle": args.pipeline_idle.name(),
        "runs": runs,
        "floor": floors,
        "sustained_hz": sustained,
        "sustained_runs": search_runs,
        "notes": notes,
        "files": { "dir": out, "plot": plot_path },
    });
    let json_text = serde_json::to_string_pretty(&report)?;
    std::fs::write(out.join("bench.json"), &json_text)
        .with_context(|| format!("write {}", out.join("bench.json").display()))?;
    let text = summary_text(&runs, &floors, &sustained, &notes, &out);
    if args.json {
        eprint!("{text}");
        println!("{json_text}");
    } else {
        print!("{text}");
    }
    Ok(())
}

/// Every flag checked before the output directory is made: a refused run
/// leaves nothing behind.
fn check(args: &BenchArgs) -> Result<()> {
    if !(args.rate.is_finite() && args.rate > 0.0 && args.rate <= 100_000.0) {
        bail!("--rate {}: a rate lies in (0, 100000] Hz", args.rate);
    }
    if !(shared_types::MIN_MARKERS..=shared_types::MAX_MARKERS).contains(&args.markers) {
        bail!(
            "--markers {}: a marker sample holds 3 to {} markers",
            args.markers,
            shared_types::MAX_MARKERS
        );
    }
    if !(args.duration.is_finite() && args.duration > 0.0) {
        bail!("--duration {}: must be > 0 s", args.duration);
    }
    if let Some(k) = args
        .subscribers
        .iter()
        .find(|k| **k + 1 > transport::services::MAX_SUBSCRIBERS)
    {
        bail!(
            "--subscribers {k}: the markers service admits {} subscribers, registration's included",
            transport::services::MAX_SUBSCRIBERS
        );
    }
    if let Some(bad) = args
        .search_rates
        .iter()
        .find(|r| !(r.is_finite() && **r > 0.0 && **r <= 100_000.0))
    {
        bail!("--search-rates: {bad} Hz is not in (0, 100000]");
    }
    Ok(())
}

/// What spinning costs on this machine's cores, said in the table.
fn spin_notes(args: &BenchArgs, cores: usize, realtime: bool) -> Vec<String> {
    let mut notes: Vec<String> = Vec::new();
    if args.wait.contains(&WaitMode::Spin) {
        let spinning = Layout::new(WaitMode::Spin, Placement::None, cores, realtime).spinning();
        notes.push(format!(
            "{cores} cores: spin mode busy-polls {} ({} of 2 consuming stages); the feed sleeps between samples and shares a core{}",
            spinning.join(" and "),
            spinning.len(),
            if realtime { ", at real-time priority where permitted" } else { "" }
        ));
        if spinning.len() < 2 {
            notes.push(
                "fewer cores than spinning stages: the controller blocks in spin mode".into(),
            );
        }
        if args.placement.contains(&Placement::OneCore) {
            notes.push("spin with one-core is not run: two spinning stages on one core only take turns by the scheduler's time slice".into());
        }
    }
    notes
}

/// `guidance plot-sweep`: draws a sweep's panels.
#[derive(clap::Args)]
pub struct PlotSweepArgs {
    /// The sweep's panels (JSON, as `scripts/control-path-sweep --plot`
    /// writes them).
    input: PathBuf,
    /// The SVG to write.
    output: PathBuf,
}

/// Reads the panels of `args.input` and draws them to `args.output`.
pub fn plot_sweep(args: &PlotSweepArgs) -> Result<()> {
    let input = args.input.display();
    let text = std::fs::read_to_string(&args.input).with_context(|| format!("read {input}"))?;
    let plot: plot::SweepPlot =
        serde_json::from_str(&text).with_context(|| format!("{input}: not a sweep's panels"))?;
    plot::sweep_plot(&args.output, &plot).map_err(|e| anyhow!(e))
}

/// The table, the sustained rates and the notes, as printed.
fn summary_text(
    runs: &[RunResult],
    floors: &[FloorResult],
    sustained: &serde_json::Map<String, serde_json::Value>,
    notes: &[String],
    out: &Path,
) -> String {
    let mut text = table(runs, floors);
    if !sustained.is_empty() {
        text.push_str("\nsustained rate (block, zero lost, feed on schedule):");
        for (t, hz) in sustained {
            text.push_str(&format!(" {t} {hz} Hz;"));
        }
        text.push('\n');
    }
    for n in notes {
        text.push_str(&format!("note: {n}\n"));
    }
    text.push_str(&format!(
        "distributions, plots and JSON in {}\n",
        out.display()
    ));
    text
}
