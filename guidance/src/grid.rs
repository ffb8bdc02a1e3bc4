//! `guidance grid`: `guidance run` over a grid of tracking rate × latency,
//! once per servo, through the real processes; one table of converged, time
//! to converge, true error and overshoot per cell (the plant's truth).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use controller::servo::ServoMode;

#[derive(clap::Args)]
pub struct GridArgs {
    /// Tracking rates (Hz).
    #[arg(long, value_delimiter = ',', default_value = "1,5,10,50,500")]
    rates: Vec<f64>,
    /// Tracking latencies (ms).
    #[arg(long, value_delimiter = ',', default_value = "0,50,150,500")]
    latencies_ms: Vec<f64>,
    /// Jitter as a share of the latency.
    #[arg(long, default_value_t = 0.1)]
    jitter_share: f64,
    /// The servos compared.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "fused,tracking"
    )]
    servos: Vec<ServoMode>,
    /// Give up on a target after this long (s): the tracking servo at slow
    /// rates never converges, and the grid must end.
    #[arg(long, default_value_t = 10.0)]
    target_timeout_s: f64,
    /// Keep each cell's report here (default: a temporary directory).
    #[arg(long)]
    out_dir: Option<PathBuf>,
    /// Write the table (Markdown) here too.
    #[arg(long)]
    table: Option<PathBuf>,
}

/// One cell's figures over its reachable targets.
struct Cell {
    targets: usize,
    converged: usize,
    errors: Vec<f64>,
    times: Vec<f64>,
    overshoots: Vec<f64>,
}

fn cell(report: &serde_json::Value) -> Cell {
    let mut c = Cell {
        targets: 0,
        converged: 0,
        errors: Vec::new(),
        times: Vec::new(),
        overshoots: Vec::new(),
    };
    for t in report["targets"].as_array().into_iter().flatten() {
        if t["reachable"] != true {
            continue;
        }
        c.targets += 1;
        let error = t["true_error_mm"].as_f64();
        if t["converged"] == true && error.is_some_and(|e| e <= 0.5) {
            c.converged += 1;
        }
        c.errors.extend(error);
        c.times.extend(t["time_to_converge_s"].as_f64());
        c.overshoots.extend(t["overshoot_mm"].as_f64());
    }
    c
}

fn range(v: &[f64], digits: usize) -> String {
    if v.is_empty() {
        return "—".into();
    }
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    format!("{lo:.digits$}–{hi:.digits$}")
}

/// `guidance grid`.
pub fn grid(args: &GridArgs) -> Result<()> {
    if args.rates.is_empty() || args.latencies_ms.is_empty() || args.servos.is_empty() {
        bail!("--rates, --latencies-ms and --servos each need a value");
    }
    if !(args.target_timeout_s.is_finite() && args.target_timeout_s > 0.0) {
        bail!(
            "--target-timeout-s {}: expected a time > 0 s",
            args.target_timeout_s
        );
    }
    let dir = args.out_dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("needle-bridge-grid-{}", std::process::id()))
    });
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let config = dir.join("grid.toml");
    std::fs::write(
        &config,
        format!("[servo]\ntarget_timeout_s = {}\n", args.target_timeout_s),
    )
    .with_context(|| format!("cannot write {}", config.display()))?;
    let exe = std::env::current_exe().context("cannot find the guidance executable")?;
    let mut table = String::from(
        "| rate Hz | latency ms | servo | converged ≤ 0.5 mm | time to converge s | true error mm | overshoot mm |\n|---|---|---|---|---|---|---|\n",
    );
    for &rate in &args.rates {
        for &latency in &args.latencies_ms {
            for &servo in &args.servos {
                let name = format!("{rate}hz-{latency}ms-{}", servo.name());
                let report = dir.join(format!("{name}.json"));
                let status = std::process::Command::new(&exe)
                    .args([
                        "run",
                        "--quiet",
                        "--rate",
                        &rate.to_string(),
                        "--tracking-latency-ms",
                        &latency.to_string(),
                        "--tracking-jitter-ms",
                        &(latency * args.jitter_share).to_string(),
                        "--servo",
                        servo.name(),
                        "--config",
                        &config.display().to_string(),
                        "--report",
                        &report.display().to_string(),
                    ])
                    .stdout(std::process::Stdio::null())
                    .status()
                    .context("cannot start guidance run")?;
                if !status.success() {
                    bail!("guidance run for {name} failed ({status})");
                }
                let text = std::fs::read_to_string(&report)
                    .with_context(|| format!("cannot read {}", report.display()))?;
                let c = cell(&serde_json::from_str(&text).context("report")?);
                let line = format!(
                    "| {rate} | {latency} | {} | {} of {} | {} | {} | {} |\n",
                    servo.name(),
                    c.converged,
                    c.targets,
                    range(&c.times, 2),
                    range(&c.errors, 3),
                    range(&c.overshoots, 3),
                );
                eprint!("guidance grid: {line}");
                table.push_str(&line);
            }
        }
    }
    print!("{table}");
    if let Some(path) = &args.table {
        std::fs::write(path, &table).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if args.out_dir.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}
