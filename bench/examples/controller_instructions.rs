//! The controller's work on `STEPS` ms of the fused servo, for an
//! instruction count that load cannot move: 1 kHz encoder readings of an
//! ideal drive (it is where it was last sent), a pose every 10 ms, and a
//! step each ms, to and fro between two targets far apart. With
//! `--driven`, the readings are marked as drives that take the setpoints
//! (`JointState::DRIVEN`), as the plant's and a ros2_control robot's are:
//! the motion fault rules then apply (in the controller until decision
//! 0163, at the drive host since; `reading_watch_instructions` counts them
//! there).
//!
//! ```sh
//! cargo build --release -p bench --example controller_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/controller_instructions 20000
//! ```
//!
//! The count of a run of N steps less that of a run of 0, over N, is the
//! instructions per step.

use std::hint::black_box;

use anyhow::{Context, Result, bail};
use controller::servo::{Controller, Options, TargetSpec, TrackedPose};
use controller::tracking::Measured;
use robot_model::{Joints, RobotConfig};
use shared_types::wire::JointState;

const MS: u64 = 1_000_000;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (steps, driven) = match args.as_slice() {
        [steps] => (steps, false),
        [steps, flag] if flag == "--driven" => (steps, true),
        _ => bail!("usage: controller_instructions STEPS [--driven]"),
    };
    let steps: u64 = steps
        .parse()
        .with_context(|| format!("STEPS `{steps}`: not a count"))?;
    let config = RobotConfig::default();
    let robot = config.robot().context("the default robot")?;
    let goals = [
        Joints {
            translation_mm: 35.0,
            rotation_rad: 0.2,
            insertion_mm: 75.0,
        },
        Joints {
            translation_mm: 5.0,
            rotation_rad: -0.3,
            insertion_mm: 40.0,
        },
    ];
    let targets = goals.map(|q| {
        let tip = robot.tip(&q);
        TargetSpec {
            id: 0,
            robot_mm: tip,
            scanner_mm: tip,
        }
    });
    let mut controller = Controller::new(robot, config.servo, Options::default(), []);
    let mut motors = [10.0, 0.0, 40.0];
    let (mut sent, mut next) = (0u64, 0usize);
    for step in 1..=steps {
        let now = step * MS;
        if controller.done() {
            let id = u32::try_from(next).unwrap_or(u32::MAX) + 1;
            controller.replace_targets(TargetSpec {
                id,
                ..targets[next % 2]
            });
            next += 1;
        }
        let mut reading = JointState::new(step, now, motors);
        if driven {
            reading.drive_flags = JointState::DRIVEN;
        }
        controller
            .on_joint_state_wire(black_box(&reading), now)
            .context("a reading")?;
        if step % 10 == 0 {
            let pose = TrackedPose {
                stamp_ns: now,
                measured: Measured {
                    translation_mm: motors[0],
                    rotation_rad: motors[1],
                    insertion_mm: Some(motors[2]),
                },
            };
            controller
                .on_pose(black_box(&pose), now)
                .context("a pose")?;
        }
        if let Some(c) = controller.step(now) {
            motors = [
                c.joints.translation_mm,
                c.joints.rotation_rad,
                c.joints.insertion_mm,
            ];
            sent += 1;
        }
    }
    println!("{steps} steps, {sent} setpoints, {next} targets");
    Ok(())
}
