//! `tracker-feed synth-temporal`: a recording for temporal calibration, the
//! simulated robot of the configuration's `[plant]` stepping while its
//! encoders and a late scanner watch (see `simulator::temporal`).

use std::path::Path;

use anyhow::{Context, Result};
use formats::feed::FeedLayout;
use formats::joints::write_joints_file;
use formats::outputs::{TemporalFiles, TemporalTruth};
use rand::SeedableRng;
use rand::rngs::StdRng;
use robot_model::{ExitAngle, MAX_ENCODER_RATE_HZ};
use simulator::SimulatedConfig;
use simulator::plant::Simulation;
use simulator::synthetic::SyntheticRobot;
use simulator::temporal::{TemporalPlan, record_steps};
use simulator::timing::{Stamps, TrackerFlags};

use crate::write_feed;
use tracker_feed::args::SynthTemporalArgs;

/// `tracker-feed synth-temporal`.
pub fn synth_temporal(args: &SynthTemporalArgs) -> Result<()> {
    let config = SimulatedConfig::read(args.config.as_deref())?;
    let schedule = TrackerFlags {
        rate_hz: args.rate,
        latency_ms: args.tracking_latency_ms,
        jitter_ms: args.tracking_jitter_ms,
        stamp_offset_ms: 0.0,
        stops_after_s: None,
        encoder_rate_hz: args.encoder_rate.unwrap_or(config.plant.encoder_rate_hz),
    }
    .schedule(MAX_ENCODER_RATE_HZ)?;
    let exit_angle = ExitAngle::from_degrees(config.exit_angle_deg)?;
    let workspace = *config.robot_with_exit_angle(exit_angle)?.workspace();
    let plant = config.plant;
    // The robot `tracker-feed sim` and `synth-calibration` make of the seed.
    let mut rng = StdRng::seed_from_u64(plant.seed);
    let robot = SyntheticRobot::random(&mut rng, plant.markers, exit_angle);
    let plan = TemporalPlan::steps(schedule, args.stamps, args.duration);
    let recording = record_steps(Simulation::new(robot, plant), &workspace, &plan, &mut rng)?;

    let dir = &args.out_dir;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let feed_path = dir.join("feed.csv");
    let layout = FeedLayout::new(plant.markers)?;
    let layout = if recording.feed.iter().any(|s| s.tip.is_some()) {
        layout.with_tip()
    } else {
        layout
    };
    write_feed(&feed_path, layout, &recording.feed)?;
    let joints_path = dir.join("joints.csv");
    write_joints_file(&joints_path, &recording.encoders)
        .with_context(|| format!("cannot write {}", joints_path.display()))?;
    // What the stamps are off by: arrival stamps are an acquisition a
    // latency (on average) later.
    let delay_ms = match args.stamps {
        Stamps::Arrival => args.tracking_latency_ms,
        Stamps::Acquisition => 0.0,
    };
    let truth = TemporalTruth {
        delay_ms,
        tracking_latency_ms: args.tracking_latency_ms,
        tracking_jitter_ms: args.tracking_jitter_ms,
        stamps: args.stamps.name().to_string(),
        rate_hz: args.rate,
        joint_lag_ms: plant.lag_s * 1e3,
        motor_lag_ms: plant.motor_lag_s * 1e3,
        // The transmissions, as `registration temporal-calibrate` reports
        // them: joint = scale · encoder + offset − side · backlash / 2.
        scale: plant.scale,
        offset: plant.offset,
        backlash: plant.backlash,
    };
    let truth_path = dir.join("truth.json");
    std::fs::write(&truth_path, serde_json::to_string_pretty(&truth)?)
        .with_context(|| format!("cannot write {}", truth_path.display()))?;
    let show = |p: &Path| p.display().to_string();
    if args.json {
        let written = TemporalFiles {
            feed: show(&feed_path),
            joints: show(&joints_path),
            truth: show(&truth_path),
            tracking_samples: recording.feed.len(),
            encoder_readings: recording.encoders.len(),
        };
        println!("{}", serde_json::to_string(&written)?);
    } else {
        eprintln!(
            "tracker-feed: {} tracking samples and {} encoder readings over {} s in {}",
            recording.feed.len(),
            recording.encoders.len(),
            args.duration,
            dir.display()
        );
    }
    Ok(())
}
