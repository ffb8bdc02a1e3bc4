//! `registration temporal-calibrate`: how late tracking is against the
//! encoders, from a recording with motion (a feed file and the joint-state
//! file recorded beside it).

use anyhow::{Context, Result};
use formats::calibration::Calibration;
use formats::feed::read_feed_file;
use formats::joints::read_joints_file;
use formats::outputs::TemporalTruth;
use registration::Registrar;
use registration::args::TemporalArgs;
use registration::outputs::TemporallyCalibrated;
use registration::temporal::{DelaySearch, describe_transmission, estimate_delay, tracked_joints};
use robot_model::RobotConfig;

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
    let (tracked, counts) = tracked_joints(&mut registrar, &samples)?;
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
    let truth: Option<TemporalTruth> = match &args.truth {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            Some(serde_json::from_str(&text).with_context(|| format!("{}", p.display()))?)
        }
        None => None,
    };
    let true_delay_ms = truth.as_ref().map(|t| t.delay_ms);
    if args.json {
        let calibrated = TemporallyCalibrated {
            error_ms: true_delay_ms.map(|t| estimate.delay_ms - t),
            estimate,
            tracked_samples: samples.len(),
            registered: counts,
            encoder_readings: encoders.len(),
            truth,
        };
        println!("{}", serde_json::to_string(&calibrated)?);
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
            eprintln!("registration: {}", describe_transmission(t, truth.as_ref()));
        }
    }
    Ok(())
}
