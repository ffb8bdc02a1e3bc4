//! The servo in simulated time over many seeds of the tracker's noise: the
//! spread of true error, overshoot and time to converge per tracking rate
//! and latency, fused beside tracking alone. No clock is involved, so the
//! figures are the same on any machine; the process-level grid
//! (`guidance grid`) is the one that runs the real processes. The grid:
//! rates {1, 5, 10, 50, 500} Hz × latency {0, 50, 150, 500} ms, jitter a
//! tenth of the latency.
//!
//! `cargo run --release -p integration-tests --example servo_sweep [SEEDS]`

use controller::servo::ServoMode;
use integration_tests::closed_loop::{Flight, fly};

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let seeds: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    println!(
        "| servo | rate Hz | latency ms | targets | converged | true error mm p50 / p90 / max | overshoot mm p50 / max | time to converge s p50 / p90 / max |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let grid = [1.0, 5.0, 10.0, 50.0, 500.0]
        .into_iter()
        .flat_map(|rate| [0, 50, 150, 500].map(move |latency| (rate, latency)));
    for (rate_hz, latency_ms) in grid {
        for mode in [ServoMode::Fused, ServoMode::Tracking] {
            let (mut errors, mut overshoots, mut times) = (Vec::new(), Vec::new(), Vec::new());
            let (mut targets, mut converged) = (0, 0);
            for seed in 1..=seeds {
                let flight = Flight {
                    mode,
                    rate_hz,
                    latency_ms,
                    jitter_ms: latency_ms / 10,
                    noise_seed: seed,
                };
                for (r, t) in fly(&flight) {
                    targets += 1;
                    converged += usize::from(r.converged && t.error_mm <= 0.5);
                    errors.push(t.error_mm);
                    overshoots.push(t.overshoot_mm.unwrap_or(f64::INFINITY));
                    times.push(t.time_to_converge_s.unwrap_or(f64::INFINITY));
                }
            }
            for v in [&mut errors, &mut overshoots, &mut times] {
                v.sort_by(f64::total_cmp);
            }
            let f = |v: f64, digits: usize| {
                if v.is_finite() {
                    format!("{v:.digits$}")
                } else {
                    "—".into()
                }
            };
            println!(
                "| {} | {rate_hz} | {latency_ms} | {targets} | {converged} | {} / {} / {} | {} / {} | {} / {} / {} |",
                mode.name(),
                f(quantile(&errors, 0.5), 3),
                f(quantile(&errors, 0.9), 3),
                f(quantile(&errors, 1.0), 3),
                f(quantile(&overshoots, 0.5), 3),
                f(quantile(&overshoots, 1.0), 3),
                f(quantile(&times, 0.5), 2),
                f(quantile(&times, 0.9), 2),
                f(quantile(&times, 1.0), 2),
            );
        }
    }
}
