//! The rounds of a benchmark: every load in every round, interleaved, the
//! sustained-rate search, and the files the results are written to.

use super::*;

/// What a benchmark run measures, in order.
pub(super) struct Plan<'a> {
    pub(super) args: &'a BenchArgs,
    /// Every transport blocking and spinning (a ping-pong is no periodic
    /// stream, so the adaptive wait's floor is the blocking one).
    pub(super) floor_combos: Vec<(Transport, WaitMode)>,
    /// The minimal iceoryx2 ping-pong beside them.
    pub(super) raw_floor: bool,
    /// Each transport in each layout with each count of extra subscribers.
    pub(super) loads: Vec<(Transport, Layout, usize)>,
}

impl<'a> Plan<'a> {
    pub(super) fn of(args: &'a BenchArgs, cores: usize, realtime: bool) -> Self {
        let floor_combos = args
            .transports
            .iter()
            .flat_map(|t| {
                [WaitMode::Block, WaitMode::Spin]
                    .into_iter()
                    .filter(|w| {
                        args.wait.contains(w)
                            || (*w == WaitMode::Block && args.wait.contains(&WaitMode::Adaptive))
                    })
                    .map(move |w| (*t, w))
            })
            .collect();
        let layouts: Vec<Layout> = args
            .wait
            .iter()
            .flat_map(|w| {
                args.placement
                    .iter()
                    .map(move |p| Layout::new(*w, *p, cores, realtime))
            })
            .filter(Layout::runs)
            .collect();
        let loads = args
            .transports
            .iter()
            .flat_map(|&t| {
                layouts
                    .iter()
                    .flat_map(move |&l| args.subscribers.iter().map(move |k| (t, l, *k)))
            })
            .collect();
        Self {
            args,
            floor_combos,
            raw_floor: args.transports.contains(&Transport::Iceoryx2)
                && args.wait.contains(&WaitMode::Spin),
            loads,
        }
    }

    /// The steps of the whole run, for the progress bar (the sustained-rate
    /// search's at most).
    pub(super) fn steps(&self) -> u64 {
        let args = self.args;
        let search_steps = if args.no_search {
            0
        } else {
            args.transports.len() * args.search_rates.len()
        };
        (self.floor_combos.len()
            + usize::from(self.raw_floor)
            + self.loads.len() * args.rounds.max(1) as usize
            + search_steps) as u64
    }

    pub(super) fn measure_floors(
        &self,
        driver: &mut Driver<'_>,
        progress: &indicatif::ProgressBar,
    ) -> Result<Vec<FloorResult>> {
        let mut floors = Vec::new();
        for &(transport, wait) in &self.floor_combos {
            progress.set_message(format!("floor {} {}", transport.name(), wait_name(wait)));
            floors.push(driver.floor(transport, wait)?);
            progress.inc(1);
        }
        if self.raw_floor {
            progress.set_message("floor iceoryx2-raw spin");
            floors.push(driver.raw_floor()?);
            progress.inc(1);
        }
        Ok(floors)
    }

    /// Every load, `--rounds` times interleaved, each round's result merged
    /// into the load's.
    pub(super) fn run_loads(
        &self,
        driver: &mut Driver<'_>,
        progress: &indicatif::ProgressBar,
    ) -> Result<Vec<RunResult>> {
        let args = self.args;
        let rounds = args.rounds.max(1);
        let mut runs: Vec<RunResult> = Vec::new();
        for round in 0..rounds {
            for (i, &(transport, layout, extra)) in self.loads.iter().enumerate() {
                progress.set_message(format!(
                    "{} {} {} at {} Hz, {extra} extra subscribers, round {}/{rounds}",
                    transport.name(),
                    wait_name(layout.wait),
                    layout.placement.name(),
                    args.rate,
                    round + 1
                ));
                driver.extra = extra;
                let r = driver.run(
                    transport,
                    layout,
                    args.rate,
                    args.duration / f64::from(rounds),
                )?;
                match runs.get_mut(i) {
                    Some(merged) => merged.absorb(&r),
                    None => runs.push(r),
                }
                progress.inc(1);
            }
        }
        Ok(runs)
    }
}

pub(super) fn progress_bar(args: &BenchArgs, plan: &Plan<'_>) -> indicatif::ProgressBar {
    let progress = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(plan.steps())
    };
    progress.set_style(
        indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    progress
}

/// The highest of `--search-rates` each transport holds blocking (zero
/// lost, the feed on schedule), and every search run.
pub(super) fn search_sustained(
    driver: &mut Driver<'_>,
    cores: usize,
    realtime: bool,
    progress: &indicatif::ProgressBar,
) -> Result<(
    serde_json::Map<String, serde_json::Value>,
    Vec<serde_json::Value>,
)> {
    let args = driver.args;
    let mut sustained = serde_json::Map::new();
    let mut search_runs = Vec::new();
    if args.no_search {
        return Ok((sustained, search_runs));
    }
    for &transport in &args.transports {
        let mut held = 0.0;
        driver.extra = 0;
        for (i, &rate) in args.search_rates.iter().enumerate() {
            progress.set_message(format!(
                "sustained rate: {} block at {rate} Hz",
                transport.name()
            ));
            let r = driver.run(
                transport,
                Layout::new(WaitMode::Block, Placement::None, cores, realtime),
                rate,
                args.duration,
            )?;
            progress.inc(1);
            let ok = r.held();
            search_runs.push(serde_json::json!({
                "transport": transport.name(), "rate_hz": rate, "held": ok, "lost": r.lost,
                "superseded": r.superseded, "achieved_hz": r.achieved_hz,
                "acquired_to_setpoint": r.control_path(),
            }));
            if !ok {
                progress.inc((args.search_rates.len() - i - 1) as u64);
                break;
            }
            held = rate;
        }
        sustained.insert(transport.name().into(), serde_json::json!(held));
    }
    Ok((sustained, search_runs))
}

/// Each run's and floor's distributions and the two plots into `out`; the
/// control path plot's path.
pub(super) fn write_files(
    args: &BenchArgs,
    out: &Path,
    runs: &[RunResult],
    floors: &[FloorResult],
) -> Result<PathBuf> {
    for r in runs {
        for hop in RUN_HOPS {
            write_distribution(
                &out.join(format!(
                    "{}-{}{}{}.{hop}.hdr.txt",
                    r.transport,
                    r.wait,
                    match r.placement.as_str() {
                        "none" => String::new(),
                        p => format!("-{p}"),
                    },
                    match r.extra_subscribers {
                        0 => String::new(),
                        k => format!("-k{k}"),
                    }
                )),
                &r.histograms[hop],
            )?;
        }
    }
    for f in floors {
        write_distribution(
            &out.join(format!("{}-{}.{ROUND_TRIP}.hdr.txt", f.transport, f.wait)),
            &f.histogram,
        )?;
    }
    let curves: Vec<(String, &Latency)> = runs
        .iter()
        .map(|r| {
            (
                match (r.placement.as_str(), r.extra_subscribers) {
                    ("none", 0) => format!("{} {}", r.transport, r.wait),
                    (p, 0) => format!("{} {} {p}", r.transport, r.wait),
                    ("none", k) => format!("{} {} +{k} subscribers", r.transport, r.wait),
                    (p, k) => format!("{} {} {p} +{k} subscribers", r.transport, r.wait),
                },
                &r.histograms[shared_types::stats::hop::ACQUIRED_TO_SETPOINT],
            )
        })
        .collect();
    let plot_path = out.join("control_path.svg");
    plot::percentile_plot(
        &plot_path,
        &format!(
            "control path (acquired → setpoint) at {} Hz, {} s per run",
            args.rate, args.duration
        ),
        &curves,
    )
    .map_err(|e| anyhow!(e))?;
    let floor_curves: Vec<(String, &Latency)> = floors
        .iter()
        .map(|f| (format!("{} {}", f.transport, f.wait), &f.histogram))
        .collect();
    plot::percentile_plot(
        &out.join("floor.svg"),
        "transport floor: round trip of one payload",
        &floor_curves,
    )
    .map_err(|e| anyhow!(e))?;
    Ok(plot_path)
}
