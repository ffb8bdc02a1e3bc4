//! The registration process: marker frames and robot calibration at the
//! command line, and `run`, the per-sample pose service.

use std::path::{Path, PathBuf};

mod live;
mod temporal_cli;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use formats::calibration::{Calibration, CalibrationQuality, isometry_to_rows};
use formats::cli::parse_triple;
use formats::feed::{FeedSample, read_feed_file};
use nalgebra::Point3;
use registration::{CalibrationErrors, CalibrationOptions, Input, calibrate, marker_frame};
use serde_json::json;

#[derive(Parser)]
#[command(
    name = "registration",
    version,
    about = "needle-bridge registration: markers to frames, sweeps to a calibration"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The marker frame (scanner_from_marker) of three markers in scanner coordinates.
    Frame {
        /// A marker as X,Y,Z in mm; give exactly three, m1 first.
        #[arg(long = "marker", value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = parse_point, required = true)]
        markers: Vec<Point3<f64>>,
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// The pose service: marker samples in, pose estimates out, per sample.
    Run(live::RunCommand),
    /// The pose service's work on a feed file, offline, through the same code:
    /// CSV `seq,t_ns,status,translation_mm,rotation_deg,fre_mm,base_offset_mm`.
    Process(live::ProcessFileArgs),
    /// How late tracking is against the encoders (the tracker's delay, and
    /// the joints' lag behind their motors), from a recording with motion.
    TemporalCalibrate(registration::args::TemporalArgs),
    /// Calibrate the robot from rotation sweeps and needle-tip readings.
    Calibrate(registration::args::CalibrateArgs),
}

fn parse_point(text: &str) -> Result<Point3<f64>, String> {
    parse_triple(text).map(Point3::from)
}

fn main() -> std::process::ExitCode {
    if let Err(e) = transport::supervised::follow_launcher() {
        eprintln!("registration: error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    let cli = Cli::parse();
    let json = match &cli.command {
        Command::Frame { json, .. } => *json,
        Command::Calibrate(args) => args.json,
        Command::TemporalCalibrate(args) => args.json,
        Command::Run(_) | Command::Process(_) => false,
    };
    match run(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("registration: error: {e:#}");
            if json {
                println!("{}", json!({ "error": format!("{e:#}") }));
            }
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Run(args) => live::run(&args),
        Command::Process(args) => live::process_file(&args),
        Command::TemporalCalibrate(args) => temporal_cli::temporal_calibrate(&args),
        Command::Frame { markers, json } => frame(&markers, json),
        Command::Calibrate(registration::args::CalibrateArgs {
            sweeps,
            needle,
            out,
            truth,
            plain_least_squares,
            json,
        }) => {
            let options = if plain_least_squares {
                CalibrationOptions::plain_least_squares()
            } else {
                CalibrationOptions::default()
            };
            let calibration = calibrate_files(&sweeps, &needle, &options)?;
            std::fs::write(&out, calibration.to_json())
                .with_context(|| format!("cannot write calibration to {}", out.display()))?;
            let errors = match &truth {
                Some(path) => Some(CalibrationErrors::between(
                    &calibration,
                    &Calibration::read_file(path)?,
                )),
                None => None,
            };
            let quality = calibration
                .quality
                .as_ref()
                .expect("calibrate reports quality");
            if json {
                let calibrated = registration::outputs::Calibrated {
                    out: out.display().to_string(),
                    exit_angle_deg: calibration.exit_angle_rad.to_degrees(),
                    scanner_from_robot: isometry_to_rows(&calibration.scanner_from_robot),
                    quality: quality.clone(),
                    errors_vs_truth: errors,
                };
                println!("{}", serde_json::to_string(&calibrated)?);
            } else {
                print_summary(&calibration, quality, &sweeps, errors.as_ref());
                println!("wrote {}", out.display());
            }
            Ok(())
        }
    }
}

/// `registration frame`: the marker frame of exactly three markers.
fn frame(markers: &[Point3<f64>], json: bool) -> Result<()> {
    let [m1, m2, m3] = markers else {
        bail!(
            "{} markers given; give exactly three (--marker X,Y,Z three times)",
            markers.len()
        );
    };
    let frame = marker_frame(m1, m2, m3).context("markers do not define a frame")?;
    let rows = isometry_to_rows(&frame);
    if json {
        println!("{}", json!({ "scanner_from_marker": rows }));
    } else {
        println!("scanner_from_marker =");
        for r in rows {
            println!(
                "  [{:>10.6} {:>10.6} {:>10.6} {:>12.6}]",
                r[0], r[1], r[2], r[3]
            );
        }
    }
    Ok(())
}

/// The calibration of the sweep files and the needle file; a failure names
/// the file it comes from.
fn calibrate_files(
    sweeps: &[PathBuf],
    needle: &Path,
    options: &CalibrationOptions,
) -> Result<Calibration> {
    let sweep_samples = sweeps
        .iter()
        .map(|p| read_feed(p))
        .collect::<Result<Vec<_>>>()?;
    let needle_samples = read_feed(needle)?;
    let slices: Vec<&[FeedSample]> = sweep_samples.iter().map(Vec::as_slice).collect();
    calibrate(&slices, &needle_samples, options).map_err(|e| {
        let file = match e.input() {
            Some(Input::Sweep(i)) => {
                format!(" ({} is {})", Input::Sweep(i), sweeps[i].display())
            }
            Some(Input::Needle) => format!(" (needle file is {})", needle.display()),
            None => String::new(),
        };
        anyhow::anyhow!("calibration failed: {e}{file}")
    })
}

fn read_feed(path: &Path) -> Result<Vec<FeedSample>> {
    Ok(read_feed_file(path)?.1)
}

fn print_summary(
    c: &Calibration,
    q: &CalibrationQuality,
    sweeps: &[PathBuf],
    errors: Option<&CalibrationErrors>,
) {
    let o = c.scanner_from_robot.translation.vector;
    let z = c.scanner_from_robot.rotation * nalgebra::Vector3::z();
    println!("robot calibration from {} sweeps", sweeps.len());
    println!(
        "  origin (scanner)     ({:.3}, {:.3}, {:.3}) mm",
        o.x, o.y, o.z
    );
    println!(
        "  axis ẑ (scanner)     ({:.5}, {:.5}, {:.5})",
        z.x, z.y, z.z
    );
    println!(
        "  exit angle           {:.3}°",
        c.exit_angle_rad.to_degrees()
    );
    println!("  markers              {}", c.marker_model_mm.len());
    println!("circles (sweep, marker: points kept/read, RMS, radius, arc)");
    for circle in &q.circles {
        println!(
            "  sweep {} m{}: {:>4}/{:<4} rms {:.3} mm  r {:7.3} mm  arc {:5.1}°{}",
            circle.sweep + 1,
            circle.marker,
            circle.points - circle.points_rejected,
            circle.points,
            circle.rms_mm,
            circle.radius_mm,
            circle.arc_deg,
            if circle.rejected {
                "  REJECTED from the axis fit"
            } else {
                ""
            }
        );
    }
    println!(
        "axis: {} circles rejected, centre RMS {:.4} mm, plane normals within {:.4}° of the axis",
        q.circles_rejected, q.axis_rms_mm, q.axis_normal_max_deg
    );
    println!(
        "needle: {} tip readings used, {} rejected, RMS {:.3} mm; axis–needle skew {:.3} mm",
        q.tip_readings_used, q.tip_readings_rejected, q.needle_rms_mm, q.axis_needle_skew_mm
    );
    if let Some(z0) = q.insertion_zero_offset_mm {
        println!(
            "insertion zero offset {z0:.3} mm (tip depth along the needle − recorded insertion)"
        );
    }
    println!(
        "marker model FRE at home (median) {:.3} mm",
        q.marker_model_fre_mm
    );
    if let Some(e) = errors {
        println!(
            "against the truth: axis {:.4}°, x̂ {:.4}°, origin {:.4} mm, exit angle {:.4}°, markers at home ≤ {:.4} mm",
            e.axis_deg, e.x_axis_deg, e.origin_mm, e.exit_angle_deg, e.marker_home_mm
        );
    }
}
