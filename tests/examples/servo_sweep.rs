//! The servo in simulated time over many seeds of the tracker's noise: the
//! spread of true error, overshoot and time to converge per tracking rate
//! and latency, fused beside tracking alone. No clock is involved, so the
//! figures are the same on any machine; the process-level grid
//! (`guidance grid`) is the one that runs the real processes. The grid:
//! rates {1, 5, 10, 50, 500} Hz × latency {0, 50, 150, 500} ms, jitter a
//! tenth of the latency.
//!
//! `cargo run --release -p integration-tests --example servo_sweep -- [SEEDS]
//! [--rate HZ] [--latency MS] [--per-target] [--config robot.toml]
//! [--measure-transmissions | --transmissions timing.json]`
//!
//! `--rate` and `--latency` keep only those cells; `--per-target` adds a row
//! for each target of each cell; `--config` flies the plant and servo of a
//! robot configuration file, to try servo settings before a run; the
//! transmission flags give the fused servo the drives' transmissions,
//! measured here on the plant or read from `registration
//! temporal-calibrate --json`'s output.

use anyhow::{Context, bail};
use clap::Parser;
use controller::servo::ServoMode;
use integration_tests::closed_loop::{Flight, fly_with, measured_transmissions};
use simulator::SimulatedConfig;

#[derive(Parser)]
struct Args {
    /// Seeds of the tracker's noise a cell is flown with.
    #[arg(default_value_t = 30)]
    seeds: u64,
    /// Only the cells of this tracking rate (Hz).
    #[arg(long)]
    rate: Option<f64>,
    /// Only the cells of this tracking latency (ms).
    #[arg(long)]
    latency: Option<u64>,
    /// A row for each target of each cell besides the cell's own.
    #[arg(long)]
    per_target: bool,
    /// A robot configuration file (TOML) whose plant and servo are flown.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// The drives' transmissions for the fused servo: what `registration
    /// temporal-calibrate --json` printed for a recording of this plant.
    #[arg(long)]
    transmissions: Option<std::path::PathBuf>,
    /// The drives' transmissions for the fused servo, measured here as
    /// `guidance run` measures them (a temporal calibration of the plant).
    #[arg(long, conflicts_with = "transmissions")]
    measure_transmissions: bool,
}

const RATES_HZ: [f64; 5] = [1.0, 5.0, 10.0, 50.0, 500.0];
const LATENCIES_MS: [u64; 4] = [0, 50, 150, 500];

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// A figure, or "—" for one some target never reached.
fn figure(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "—".into()
    }
}

/// How targets went: those converged within 0.5 mm by the truth, and each
/// target's true error, overshoot and time to converge (sorted when shown).
#[derive(Default)]
struct Spread {
    converged: usize,
    errors: Vec<f64>,
    overshoots: Vec<f64>,
    times: Vec<f64>,
}

impl Spread {
    fn add(&mut self, converged: bool, t: &simulator::score::TargetTruth) {
        self.converged += usize::from(converged && t.error_mm <= 0.5);
        self.errors.push(t.error_mm);
        self.overshoots
            .push(t.overshoot_mm.unwrap_or(f64::INFINITY));
        self.times
            .push(t.time_to_converge_s.unwrap_or(f64::INFINITY));
    }

    /// The table's figure columns.
    fn columns(mut self) -> String {
        for v in [&mut self.errors, &mut self.overshoots, &mut self.times] {
            v.sort_by(f64::total_cmp);
        }
        let (e, o, t) = (&self.errors, &self.overshoots, &self.times);
        format!(
            "{} | {} | {} / {} / {} | {} / {} | {} / {} / {}",
            self.errors.len(),
            self.converged,
            figure(quantile(e, 0.5), 3),
            figure(quantile(e, 0.9), 3),
            figure(quantile(e, 1.0), 3),
            figure(quantile(o, 0.5), 3),
            figure(quantile(o, 1.0), 3),
            figure(quantile(t, 0.5), 2),
            figure(quantile(t, 0.9), 2),
            figure(quantile(t, 1.0), 2),
        )
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if args.seeds == 0 {
        bail!("SEEDS 0: a cell needs at least one seed");
    }
    if let Some(rate) = args.rate
        && !RATES_HZ.contains(&rate)
    {
        bail!("--rate {rate}: the grid's rates are {RATES_HZ:?} Hz");
    }
    if let Some(latency) = args.latency
        && !LATENCIES_MS.contains(&latency)
    {
        bail!("--latency {latency}: the grid's latencies are {LATENCIES_MS:?} ms");
    }
    let config = SimulatedConfig::read(args.config.as_deref()).context("--config")?;
    let transmissions = match &args.transmissions {
        None if args.measure_transmissions => measured_transmissions(&config),
        None => [None; 3],
        Some(path) => {
            formats::transmissions::read_transmissions_file(path).context("--transmissions")?
        }
    };
    let target_column = if args.per_target { " target |" } else { "" };
    println!(
        "| servo | rate Hz | latency ms |{target_column} targets | converged | true error mm p50 / p90 / max | overshoot mm p50 / max | time to converge s p50 / p90 / max |"
    );
    println!(
        "|---|---|---|{}---|---|---|---|---|",
        if args.per_target { "---|" } else { "" }
    );
    let grid = RATES_HZ
        .into_iter()
        .filter(|r| args.rate.is_none_or(|want| want == *r))
        .flat_map(|rate| LATENCIES_MS.map(move |latency| (rate, latency)))
        .filter(|(_, l)| args.latency.is_none_or(|want| want == *l));
    for (rate_hz, latency_ms) in grid {
        for mode in [ServoMode::Fused, ServoMode::Tracking] {
            let mut cell = Spread::default();
            let mut by_target = std::collections::BTreeMap::<u32, Spread>::new();
            for seed in 1..=args.seeds {
                let flight = Flight {
                    mode,
                    rate_hz,
                    latency_ms,
                    jitter_ms: latency_ms / 10,
                    noise_seed: seed,
                    transmissions,
                };
                for (r, t) in fly_with(&flight, &config) {
                    cell.add(r.converged, &t);
                    by_target.entry(r.id).or_default().add(r.converged, &t);
                }
            }
            let servo = match mode {
                ServoMode::Fused if transmissions.iter().any(Option::is_some) => {
                    "fused + transmissions"
                }
                mode => mode.name(),
            };
            let row = format!("| {servo} | {rate_hz} | {latency_ms} |");
            if args.per_target {
                println!("{row} all | {} |", cell.columns());
                for (id, spread) in by_target {
                    println!("{row} {id} | {} |", spread.columns());
                }
            } else {
                println!("{row} {} |", cell.columns());
            }
        }
    }
    Ok(())
}
