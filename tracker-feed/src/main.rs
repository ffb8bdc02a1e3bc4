//! The tracker-feed process: marker samples from a simulated robot (`sim`,
//! closed through the setpoints), a feed file (`replay`), recorded back to a
//! file (`record`), an OpenIGTLink tracker server (`igtl`), and synthetic
//! calibration recordings.

use std::path::{Path, PathBuf};

mod igtl_live;
mod live;
mod sim;
mod synth_temporal;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use formats::cli::parse_triple;
use formats::feed::{FeedLayout, FeedSample};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{SeedableRng, rngs::StdRng};
use robot_model::ExitAngle;
use simulator::synthetic::{
    CalibrationRecording, CalibrationRecordingSpec, MarkerNoise, SyntheticRobot, record_calibration,
};
use tracker_feed::args::SynthArgs;

#[derive(Parser)]
#[command(
    name = "tracker-feed",
    version,
    about = "needle-bridge tracker feed: marker samples from a simulation, a file or a live source"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a synthetic calibration recording: sweep files, a needle file and
    /// the ground truth (truth.json, in the calibration format).
    SynthCalibration(SynthArgs),
    /// Write a recording for temporal calibration: the simulated robot
    /// stepping, its encoders (joints.csv) and the scanner's samples
    /// (feed.csv, stamped on arrival by default), and the truth (truth.json).
    SynthTemporal(tracker_feed::args::SynthTemporalArgs),
    /// Simulate the robot and scanner: publish the encoders' joint states and
    /// the scanner's marker samples (at its rate, its latency late) and move
    /// as the setpoints say, with the plant's errors.
    Sim(sim::SimCommand),
    /// Publish the samples of a feed file.
    Replay(live::ReplayArgs),
    /// Write the marker samples on the markers service to a feed file.
    Record(live::RecordArgs),
    /// Take markers from an OpenIGTLink tracker server (PlusServer or alike):
    /// connect as a client and turn the named tools' TRANSFORM or POSITION
    /// messages into marker samples; reconnect when the server goes away.
    Igtl(igtl_live::IgtlCommand),
}

fn main() -> std::process::ExitCode {
    if let Err(e) = transport::supervised::follow_launcher() {
        eprintln!("tracker-feed: error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tracker-feed: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::SynthCalibration(args) => synth_calibration(&args),
        Command::SynthTemporal(args) => synth_temporal::synth_temporal(&args),
        Command::Sim(args) => sim::sim(&args),
        Command::Replay(args) => live::replay(&args),
        Command::Record(args) => live::record(&args),
        Command::Igtl(args) => igtl_live::run(&args),
    }
}

fn synth_calibration(args: &SynthArgs) -> Result<()> {
    check_synth(args)?;
    let mut rng = StdRng::seed_from_u64(args.seed);
    let robot = synth_robot(args, &mut rng)?;
    let spec = synth_spec(args);
    let recording = record_calibration(&robot, &spec, &mut rng);
    let written = write_recording(args, &recording)?;
    print_written(args, &spec, &written);
    Ok(())
}

/// `synth-calibration`'s counts and fractions within their ranges.
fn check_synth(args: &SynthArgs) -> Result<()> {
    if !(shared_types::MIN_MARKERS..=shared_types::MAX_MARKERS).contains(&args.markers) {
        bail!(
            "--markers {}: a marker tool has {} to {} markers",
            args.markers,
            shared_types::MIN_MARKERS,
            shared_types::MAX_MARKERS
        );
    }
    for (flag, value) in [
        ("--outlier-fraction", args.outlier_fraction),
        ("--dropout-fraction", args.dropout_fraction),
    ] {
        if !(0.0..=1.0).contains(&value) {
            bail!("{flag} {value}: a fraction lies in 0…1");
        }
    }
    if args.sweeps == 0 || args.samples_per_sweep < 2 || args.tip_readings == 0 {
        bail!("--sweeps, --tip-readings must be ≥ 1 and --samples-per-sweep ≥ 2");
    }
    Ok(())
}

/// The synthetic robot: at `--robot-origin` turned by
/// `--robot-rotation-deg` where both are given, else placed at random.
fn synth_robot(args: &SynthArgs, rng: &mut StdRng) -> Result<SyntheticRobot> {
    let exit_angle = ExitAngle::from_degrees(args.exit_angle_deg).context("--exit-angle-deg")?;
    Ok(match (&args.robot_origin, &args.robot_rotation_deg) {
        (Some(origin), Some(rpy)) => {
            let o = parse_triple(origin)
                .map_err(anyhow::Error::msg)
                .context("--robot-origin")?;
            let [r, p, y] = parse_triple(rpy)
                .map_err(anyhow::Error::msg)
                .context("--robot-rotation-deg")?;
            let pose = Isometry3::from_parts(
                Translation3::new(o[0], o[1], o[2]),
                UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), y.to_radians()),
            );
            SyntheticRobot::with_random_markers(rng, pose, args.markers, exit_angle)
        }
        _ => SyntheticRobot::random(rng, args.markers, exit_angle),
    })
}

/// The recording's sweeps, tip depths and noise from the flags.
fn synth_spec(args: &SynthArgs) -> CalibrationRecordingSpec {
    let spread = |n: usize, lo: f64, hi: f64| -> Vec<f64> {
        (0..n)
            .map(|i| {
                if n == 1 {
                    lo
                } else {
                    lo + (hi - lo) * i as f64 / (n - 1) as f64
                }
            })
            .collect()
    };
    CalibrationRecordingSpec {
        sweep_translations_mm: spread(args.sweeps, 0.0, 40.0),
        samples_per_sweep: args.samples_per_sweep,
        sweep_arc_deg: args.arc_deg,
        tip_depths_mm: spread(args.tip_readings, 30.0, 80.0),
        tip_sigma_mm: args.tip_noise_mm,
        tip_outliers: args.tip_outliers,
        marker_noise: MarkerNoise {
            sigma_mm: args.noise_mm,
            spike_fraction: args.outlier_fraction,
            dropout_fraction: args.dropout_fraction,
            ..MarkerNoise::default()
        },
        ..CalibrationRecordingSpec::default()
    }
}

/// The files a recording was written to.
struct Written {
    sweeps: Vec<PathBuf>,
    needle: PathBuf,
    truth: PathBuf,
}

/// Writes the sweeps, the needle file and the truth into `--out-dir`.
fn write_recording(args: &SynthArgs, recording: &CalibrationRecording) -> Result<Written> {
    let dir = &args.out_dir;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let layout = FeedLayout::new(args.markers)?.with_joints();
    let mut sweeps = Vec::new();
    for (i, sweep) in recording.sweeps.iter().enumerate() {
        let path = dir.join(format!("sweep_{}.csv", i + 1));
        write_feed(&path, layout, sweep)?;
        sweeps.push(path);
    }
    let needle_path = dir.join("needle.csv");
    write_feed(&needle_path, layout.with_tip(), &recording.needle)?;
    let truth_path = dir.join("truth.json");
    std::fs::write(&truth_path, recording.truth.to_json())
        .with_context(|| format!("cannot write {}", truth_path.display()))?;

    Ok(Written {
        sweeps,
        needle: needle_path,
        truth: truth_path,
    })
}

/// What was written, as JSON or with the command that calibrates from it.
fn print_written(args: &SynthArgs, spec: &CalibrationRecordingSpec, written: &Written) {
    let show = |p: &Path| p.display().to_string();
    if args.json {
        let files = formats::outputs::CalibrationFiles {
            sweeps: written.sweeps.iter().map(|p| show(p)).collect(),
            needle: show(&written.needle),
            truth: show(&written.truth),
            seed: args.seed,
        };
        println!(
            "{}",
            serde_json::to_string(&files).expect("names and a seed are plain data")
        );
    } else {
        for p in &written.sweeps {
            println!("wrote {} ({} samples)", p.display(), spec.samples_per_sweep);
        }
        println!(
            "wrote {} ({} tip readings)",
            written.needle.display(),
            spec.tip_depths_mm.len()
        );
        println!("wrote {} (the true calibration)", written.truth.display());
        let sweeps: String = written
            .sweeps
            .iter()
            .map(|p| format!(" --sweep {}", p.display()))
            .collect();
        println!(
            "calibrate with:\n  registration calibrate{sweeps} --needle {} --out calibration.json --truth {}",
            written.needle.display(),
            written.truth.display()
        );
    }
}

pub(crate) fn write_feed(path: &Path, layout: FeedLayout, samples: &[FeedSample]) -> Result<()> {
    formats::feed::write_feed_file(path, layout, samples)
        .with_context(|| format!("cannot write {}", path.display()))
}
