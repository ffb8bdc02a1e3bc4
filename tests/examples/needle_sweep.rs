//! The needle in tissue in simulated time, over seeds: each seed draws the
//! tracker's noise and every insertion's curvature. It flies the built-in
//! reachable targets, aiming the needle as a straight line, and prints the
//! plant's truth: the tip against the target where the tissue pushed it,
//! the tip's deflection, the insertions and the sweep.
//!
//! `cargo run --release -p integration-tests --example needle_sweep --
//! [SEEDS] [--rate HZ] [--latency MS] [--config robot.toml] [--strategy
//! straight|aimed|compensated|as-is] [--model-config robot.toml] [--each]`
//!
//! Without `--config`, `[needle]` at its defaults. Deterministic for a
//! seed: no clock is involved.

use anyhow::{Context, bail};
use clap::Parser;
use controller::servo::ServoMode;
use integration_tests::closed_loop::{
    Aim, Flight, fly_needle, fly_needle_aimed, fly_needle_straight, measured_transmissions,
};
use integration_tests::needle_flight::fly_needle_compensated;
use robot_model::NeedleConfig;
use simulator::SimulatedConfig;

#[derive(Parser)]
struct Args {
    /// Seeds (tracker noise and tissue draws).
    #[arg(default_value_t = 40)]
    seeds: u64,
    /// Tracking rate (Hz).
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
    /// Tracking latency (ms); the jitter is a tenth of it.
    #[arg(long, default_value_t = 150)]
    latency: u64,
    /// A robot configuration file with `[needle]` (its defaults without).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// How the targets are flown: `straight` aligns with the tip out of
    /// tissue, then inserts, aiming the needle as a straight line; `as-is`
    /// is today's loop, which moves every joint at once and goes from
    /// target to target with the needle in.
    #[arg(long, value_enum, default_value_t = Strategy::Straight)]
    strategy: Strategy,
    /// Print each target's error and each insertion of the compensated
    /// strategy (on stderr).
    #[arg(long)]
    each: bool,
    /// The aimed strategy's model of the tissue (a configuration with
    /// `[needle]`); the defaults without, whatever the plant's tissue.
    #[arg(long)]
    model_config: Option<std::path::PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Strategy {
    Straight,
    /// Aligns out of tissue and aims for the model's mean bend and push,
    /// once, with no correction.
    Aimed,
    /// Aimed, then judged from the tip readings partway in, and re-inserted
    /// with what was learned where it would miss.
    Compensated,
    AsIs,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn summary(name: &str, mut values: Vec<f64>) {
    values.sort_by(f64::total_cmp);
    let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
    println!(
        "{name:32} mean {mean:7.3}  median {:7.3}  p90 {:7.3}  max {:7.3}  (n {})",
        quantile(&values, 0.5),
        quantile(&values, 0.9),
        values.last().copied().unwrap_or(f64::NAN),
        values.len()
    );
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let mut config = SimulatedConfig::read(args.config.as_deref())?;
    if config.needle.is_none() {
        if args.config.is_some() {
            bail!("the configuration has no [needle]");
        }
        config.needle = Some(NeedleConfig::default());
    }
    let model = match &args.model_config {
        Some(path) => SimulatedConfig::read(Some(path))?
            .needle
            .context("the model configuration has no [needle]")?,
        None => NeedleConfig::default(),
    };
    let aim = Aim::Bent(model);
    let transmissions = measured_transmissions(&config);
    let (mut error, mut deflection, mut sweep, mut per_target) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut unconverged = 0;
    for seed in 0..args.seeds {
        let flight = Flight {
            mode: ServoMode::Fused,
            rate_hz: args.rate,
            latency_ms: args.latency,
            jitter_ms: args.latency / 10,
            noise_seed: seed,
            transmissions,
        };
        let flown = match args.strategy {
            Strategy::Straight => fly_needle_straight(&flight, &config),
            Strategy::Aimed => fly_needle_aimed(&flight, &config, &aim),
            Strategy::Compensated => {
                let Aim::Bent(model) = &aim else {
                    unreachable!("the aim is the model's")
                };
                let f = fly_needle_compensated(&flight, &config, model);
                if args.each {
                    for (r, t) in &f.flown.outcome {
                        eprintln!(
                            "seed {seed} target {}: true error {:.2} mm",
                            r.id, t.error_mm
                        );
                    }
                    for l in &f.log {
                        eprintln!(
                            "  target {} insertion {}: κ {} /mm, bevel {} °, predicted miss {} mm{}",
                            l.target,
                            l.attempt,
                            l.learned
                                .map_or("—".into(), |b| format!("{:.4}", b.curvature_per_mm())),
                            l.learned_bevel_deg
                                .map_or("—".into(), |b| format!("{b:.0}")),
                            l.predicted_miss_mm
                                .map_or("—".into(), |m| format!("{m:.2}")),
                            if l.retracted { ", drawn back" } else { "" }
                        );
                    }
                }
                f.flown
            }
            Strategy::AsIs => fly_needle(&flight, &config),
        };
        for (result, truth) in &flown.outcome {
            error.push(truth.error_mm);
            unconverged += usize::from(!result.converged);
            let mine: Vec<_> = flown
                .insertions
                .iter()
                .filter(|(id, _)| *id == result.id)
                .map(|(_, r)| *r)
                .collect();
            per_target.push(mine.len() as f64);
            if let Some(last) = mine.last() {
                deflection.push(last.deflection_mm);
            }
            sweep.push(mine.iter().map(|r| r.sweep_mm).fold(0.0, f64::max));
        }
    }
    let needle = config.needle.as_ref().context("[needle]")?;
    println!(
        "{} seeds × the built-in reachable targets, {} Hz / {} ms tracking, {:?}; [needle] curvature {}/mm ± {}, bevel {}°, {} layers, push {} + {} mm",
        args.seeds,
        args.rate,
        args.latency,
        args.strategy,
        needle.curvature_per_mm,
        needle.curvature_sd_per_mm,
        needle.bevel_deg,
        needle.layers.len(),
        needle.target_push_mm,
        needle.target_push_lateral_mm,
    );
    summary("true error (mm)", error);
    summary("tip deflection, last insertion (mm)", deflection);
    summary("insertions per target", per_target);
    summary("sweep inside tissue (mm)", sweep);
    println!("targets the controller did not see converge: {unconverged}");
    Ok(())
}
