//! The controller process: workspace and kinematics at the command line, and `run`, the servo loop.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

mod live;

use anyhow::Result;
use clap::{Parser, Subcommand};
use controller::{Target, TargetFrame, plan};
use formats::calibration::Calibration;
use nalgebra::Point3;
use robot_model::{ExitAngle, Joints, Refusal, Robot, RobotConfig};
use serde_json::json;

/// Exit status of `ik` for a target the robot cannot reach.
const EXIT_UNREACHABLE: u8 = 3;

#[derive(Parser)]
#[command(
    name = "controller",
    version,
    about = "needle-bridge controller: targets to joint setpoints"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The guidance controller: poses and targets in, joint setpoints out,
    /// servoing on tracking. Ends when every target of --targets is done.
    Run(live::RunCommand),
    /// Read a targets file (CSV, .mrk.json, .fcsv) and print each target in
    /// the robot frame with its joints, or why it cannot be reached: the
    /// check before a run.
    Targets {
        /// The targets file.
        #[arg(long)]
        targets: PathBuf,
        /// The frame of the file's points.
        #[arg(long, value_enum, default_value_t = formats::targets::TargetFrame::Scanner)]
        target_frame: formats::targets::TargetFrame,
        /// Calibration JSON (scanner-frame targets need it).
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Robot configuration (TOML), for the limits.
        #[arg(long)]
        config: Option<PathBuf>,
        /// One JSON object a target on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Print the workspace (joint limits) and exit angle.
    Workspace {
        /// Robot configuration (TOML); the seed's defaults without it.
        #[arg(long)]
        config: Option<PathBuf>,
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Forward kinematics: joint values to the needle tip in the robot frame.
    Fk {
        /// Translation along the axis (mm).
        #[arg(long, allow_negative_numbers = true)]
        translation: f64,
        /// Rotation about the axis (degrees).
        #[arg(long, allow_negative_numbers = true)]
        rotation: f64,
        /// Needle insertion (mm).
        #[arg(long, allow_negative_numbers = true)]
        insertion: f64,
        /// Robot configuration (TOML), for the exit angle and limits.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Calibration JSON: its measured exit angle is used.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Inverse kinematics: a target point to joint values inside the workspace.
    /// Exits 3 when the target cannot be reached.
    Ik {
        /// Target point (mm): in robot coordinates, or in scanner coordinates
        /// when a calibration is given.
        #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_negative_numbers = true, required = true)]
        target: Vec<f64>,
        /// Calibration JSON: the target is then in scanner coordinates.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Robot configuration (TOML), for the limits.
        #[arg(long)]
        config: Option<PathBuf>,
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    if let Err(e) = transport::supervised::follow_launcher() {
        eprintln!("controller: error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("controller: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Run(args) => live::run(&args)?,
        Command::Targets {
            targets,
            target_frame,
            calibration,
            config,
            json,
        } => {
            let (calibration, robot) = load(config.as_deref(), calibration.as_deref())?;
            let rows = formats::targets::read_targets_file(&targets)?;
            let robot_from_scanner = calibration.as_ref().map(Calibration::robot_from_scanner);
            for row in rows {
                let target = Target {
                    point_mm: row.point_mm,
                    frame: target_frame,
                };
                let p = target.in_robot_frame(robot_from_scanner.as_ref())?;
                print_target(&row, &p, &plan(&robot, &p), json);
            }
        }
        Command::Workspace { config, json } => {
            let (_, robot) = load(config.as_deref(), None)?;
            print_workspace(&robot, json);
        }
        Command::Fk {
            translation,
            rotation,
            insertion,
            config,
            calibration,
            json,
        } => {
            let (calibration, robot) = load(config.as_deref(), calibration.as_deref())?;
            let q = Joints {
                translation_mm: translation,
                rotation_rad: rotation.to_radians(),
                insertion_mm: insertion,
            };
            print_fk(&robot, calibration.as_ref(), &q, json);
        }
        Command::Ik {
            target,
            calibration,
            config,
            json,
        } => {
            let (calibration, robot) = load(config.as_deref(), calibration.as_deref())?;
            let target = Target {
                point_mm: Point3::new(target[0], target[1], target[2]),
                frame: if calibration.is_some() {
                    TargetFrame::Scanner
                } else {
                    TargetFrame::Robot
                },
            };
            let robot_from_scanner = calibration.as_ref().map(Calibration::robot_from_scanner);
            let in_robot = target.in_robot_frame(robot_from_scanner.as_ref())?;
            return Ok(print_ik(&robot, &in_robot, json));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// One row of `controller targets`: where it lies in the robot frame and
/// the joints that reach it, or why none do.
fn print_target(
    row: &formats::targets::TargetRow,
    p: &Point3<f64>,
    reach: &Result<Joints, robot_model::Refusal>,
    json: bool,
) {
    if json {
        println!(
            "{}",
            json!({
                "id": row.id,
                "label": row.label,
                "robot_mm": [p.x, p.y, p.z],
                "reachable": reach.is_ok(),
                "refused": reach.as_ref().err().map(|r| r.to_string()),
            })
        );
    } else {
        let what = match reach {
            Ok(q) => format!(
                "translation {:.3} mm, rotation {:.3}°, insertion {:.3} mm",
                q.translation_mm,
                q.rotation_rad.to_degrees(),
                q.insertion_mm
            ),
            Err(r) => format!("unreachable: {r}"),
        };
        println!(
            "{} (#{}): robot ({:.3}, {:.3}, {:.3}) mm; {what}",
            row.label, row.id, p.x, p.y, p.z
        );
    }
}

/// `controller fk`: the tip of joints `q`, in the robot frame (and the
/// scanner's with a calibration), and the limits they break.
fn print_fk(robot: &Robot, calibration: Option<&Calibration>, q: &Joints, json: bool) {
    let tip = robot.tip(q);
    let violations = robot.workspace().violations(q);
    let tip_scanner = calibration.map(|c| c.scanner_from_robot * tip);
    if json {
        let mut out = json!({
            "tip_mm": [tip.x, tip.y, tip.z],
            "within_workspace": violations.is_empty(),
            "violations": violations.iter().map(|v| v.to_string()).collect::<Vec<_>>(),
        });
        if let Some(p) = tip_scanner {
            out["tip_scanner_mm"] = json!([p.x, p.y, p.z]);
        }
        println!("{out}");
    } else {
        println!(
            "tip (robot frame): ({:.3}, {:.3}, {:.3}) mm",
            tip.x, tip.y, tip.z
        );
        if let Some(p) = tip_scanner {
            println!(
                "tip (scanner frame): ({:.3}, {:.3}, {:.3}) mm",
                p.x, p.y, p.z
            );
        }
        for v in &violations {
            println!("outside the workspace: {v}");
        }
    }
}

/// The robot of a configuration, with the calibration's measured exit angle
/// when there is one.
pub(crate) fn robot_for(config: &RobotConfig, calibration: Option<&Calibration>) -> Result<Robot> {
    let robot = match calibration {
        None => config.robot()?,
        Some(c) => config.robot_with_exit_angle(ExitAngle::from_radians(c.exit_angle_rad)?)?,
    };
    Ok(robot)
}

/// The calibration, if a file is given, and the robot of the configuration
/// (the seed's without a file) with the calibration's exit angle.
fn load(config: Option<&Path>, calibration: Option<&Path>) -> Result<(Option<Calibration>, Robot)> {
    let calibration = calibration.map(Calibration::read_file).transpose()?;
    let robot = robot_for(&RobotConfig::read_file(config)?, calibration.as_ref())?;
    Ok((calibration, robot))
}

fn print_workspace(robot: &Robot, json: bool) {
    let w = robot.workspace();
    let t = w.translation_mm;
    let r = w.rotation_rad;
    let l = w.insertion_mm;
    let a = robot.exit_angle().degrees();
    if json {
        println!(
            "{}",
            json!({
                "translation_mm": [t.lo(), t.hi()],
                "rotation_deg": [r.lo().to_degrees(), r.hi().to_degrees()],
                "insertion_mm": [l.lo(), l.hi()],
                "exit_angle_deg": a,
            })
        );
    } else {
        println!("translation  {:8.3} … {:8.3} mm", t.lo(), t.hi());
        println!(
            "rotation     {:8.3} … {:8.3} °",
            r.lo().to_degrees(),
            r.hi().to_degrees()
        );
        println!("insertion    {:8.3} … {:8.3} mm", l.lo(), l.hi());
        println!("exit angle   {a:8.3} °");
    }
}

fn print_ik(robot: &Robot, target_robot: &Point3<f64>, json: bool) -> ExitCode {
    match plan(robot, target_robot) {
        Ok(q) => {
            if json {
                println!(
                    "{}",
                    json!({
                        "reachable": true,
                        "translation_mm": q.translation_mm,
                        "rotation_deg": q.rotation_rad.to_degrees(),
                        "insertion_mm": q.insertion_mm,
                        "target_robot_mm": [target_robot.x, target_robot.y, target_robot.z],
                    })
                );
            } else {
                println!(
                    "reachable: translation {:.3} mm, rotation {:.3}°, insertion {:.3} mm",
                    q.translation_mm,
                    q.rotation_rad.to_degrees(),
                    q.insertion_mm
                );
            }
            ExitCode::SUCCESS
        }
        Err(refusal) => {
            let reason = refusal.to_string();
            eprintln!("controller: target refused: {reason}");
            if json {
                let violations: Vec<_> = match &refusal {
                    Refusal::OnAxis(_) => Vec::new(),
                    Refusal::OutOfRange(v) => v
                        .iter()
                        .map(|v| {
                            let show = |x| v.joint.to_display_units(x);
                            json!({
                                "joint": v.joint.name(),
                                "value": show(v.value),
                                "limits": [show(v.range.lo()), show(v.range.hi())],
                                "excess": show(v.excess()),
                            })
                        })
                        .collect(),
                };
                println!(
                    "{}",
                    json!({
                        "reachable": false,
                        "joint": refusal.joint_name(),
                        "reason": reason,
                        "violations": violations,
                        "target_robot_mm": [target_robot.x, target_robot.y, target_robot.z],
                    })
                );
            } else {
                println!("unreachable: {reason}");
            }
            ExitCode::from(EXIT_UNREACHABLE)
        }
    }
}
