//! `registration temporal-calibrate`: how late tracking is against the
//! encoders, from a recording with motion (a feed file and the joint-state
//! file recorded beside it).

use std::path::PathBuf;

use anyhow::{Context, Result};
use registration::Registrar;
use registration::temporal::{DelaySearch, Transmission, estimate_delay};
use robot_model::{Joint, RobotConfig};
use serde_json::json;
use shared_types::calibration::Calibration;
use shared_types::feed::read_feed_file;
use shared_types::joints::{JointRow, read_joints_file};
use shared_types::stats::SampleCounts;
use shared_types::wire::{MarkerSample, PoseStatus};

#[derive(clap::Args)]
pub struct TemporalArgs {
    /// The tracking feed file, stamped as the tracker stamps.
    #[arg(long)]
    feed: PathBuf,
    /// The joint-state file recorded beside it (the encoders).
    #[arg(long)]
    joints: PathBuf,
    /// Calibration JSON, to turn the markers into measured joints.
    #[arg(long)]
    calibration: PathBuf,
    /// Robot configuration (TOML), for the gates.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The longest delay searched (ms).
    #[arg(long, value_name = "MS", default_value_t = 1000.0)]
    max_delay_ms: f64,
    /// The truth of a simulated recording (`tracker-feed synth-temporal`'s
    /// truth.json), to report the estimate against.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// One JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `registration temporal-calibrate`.
pub fn temporal_calibrate(args: &TemporalArgs) -> Result<()> {
    if !(args.max_delay_ms.is_finite() && args.max_delay_ms > 0.0 && args.max_delay_ms <= 10_000.0)
    {
        anyhow::bail!(
            "--max-delay-ms {}: expected a time in (0, 10000] ms",
            args.max_delay_ms
        );
    }
    let calibration = Calibration::read_file(&args.calibration)?;
    let config = RobotConfig::read_file(args.config.as_deref())?;
    let mut registrar = Registrar::new(&calibration, config.registration);
    let (_, samples) = read_feed_file(&args.feed)?;
    let encoders = read_joints_file(&args.joints)?;
    let mut counts = SampleCounts::default();
    let mut tracked = Vec::with_capacity(samples.len());
    for s in &samples {
        let pose = registrar.register(&MarkerSample::from_feed(s, s.t_ns)?, None);
        match pose.status() {
            Some(PoseStatus::Ok) => {
                counts.processed += 1;
                tracked.push(JointRow {
                    seq: s.seq,
                    t_ns: s.t_ns,
                    joints: [
                        Some(pose.measured_translation_mm),
                        Some(pose.measured_rotation_rad),
                        (pose.has_insertion != 0).then_some(pose.measured_insertion_mm),
                    ],
                });
            }
            status => counts.reject(status.map_or("unknown_status", PoseStatus::name)),
        }
    }
    let search = DelaySearch {
        latest_ms: args.max_delay_ms,
        ..DelaySearch::default()
    };
    let estimate = estimate_delay(&tracked, &encoders, &search).with_context(|| {
        format!(
            "temporal calibration of {} against {}",
            args.feed.display(),
            args.joints.display()
        )
    })?;
    let truth: Option<serde_json::Value> = match &args.truth {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            Some(serde_json::from_str(&text).with_context(|| format!("{}", p.display()))?)
        }
        None => None,
    };
    let true_delay_ms = truth.as_ref().and_then(|t| t["delay_ms"].as_f64());
    if args.json {
        println!(
            "{}",
            json!({
                "estimate": estimate,
                "tracked_samples": samples.len(),
                "registered": counts,
                "encoder_readings": encoders.len(),
                "truth": truth,
                "error_ms": true_delay_ms.map(|t| estimate.delay_ms - t),
            })
        );
    } else {
        let residuals: Vec<String> = estimate
            .joints
            .iter()
            .zip(&estimate.rms_residual)
            .map(|(j, r)| format!("{j} {r:.3}"))
            .collect();
        eprintln!(
            "registration: tracking is {:.1} ± {:.1} ms late against the encoders (joint lag {:.1} ± {:.1} ms); \
             from {} of {} tracked samples (refused {:?}) and {} encoder readings; residual RMS {} (mm, °)",
            estimate.delay_ms,
            estimate.delay_sigma_ms,
            estimate.lag_ms,
            estimate.lag_sigma_ms,
            estimate.poses_used,
            samples.len(),
            counts.rejected,
            encoders.len(),
            residuals.join(", ")
        );
        if let Some(t) = true_delay_ms {
            eprintln!(
                "registration: the simulator's delay is {t:.1} ms: off by {:+.1} ms",
                estimate.delay_ms - t
            );
        }
        for t in &estimate.transmissions {
            eprintln!("registration: {}", transmission_line(t, truth.as_ref()));
        }
    }
    Ok(())
}

/// A drive's transmission for the user, beside the simulator's where
/// `truth` (a synth-temporal truth.json) gives it.
fn transmission_line(t: &Transmission, truth: Option<&serde_json::Value>) -> String {
    let unit = t.joint.display_unit();
    let index = Joint::ALL.iter().position(|j| *j == t.joint);
    let true_value = |key: &str| {
        let v = truth
            .zip(index)
            .and_then(|(truth, i)| truth[key][i].as_f64());
        v.map_or(String::new(), |v| format!(" (simulator {v})"))
    };
    let backlash = match (t.backlash, t.backlash_sigma) {
        (Some(b), Some(s)) => format!("{b:.3} ± {s:.3}{unit}{}", true_value("backlash")),
        _ => "not seen (the motor never turned back)".to_string(),
    };
    format!(
        "{} transmission: scale {:.4} ± {:.4}{}, offset {:.3} ± {:.3}{unit}{}, backlash {backlash}",
        t.joint,
        t.scale,
        t.scale_sigma,
        true_value("scale"),
        t.offset,
        t.offset_sigma,
        true_value("offset"),
    )
}
