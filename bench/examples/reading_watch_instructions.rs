//! The drive host's fault rules on `READINGS` encoder readings, for an
//! instruction count that load cannot move: what each backend's reading
//! loop now does before it publishes a reading (decision 0163), where the
//! controller did it before on receipt. The drives follow a motion 1 mm
//! behind their command, which moves 0.2 mm a reading, so every rule runs
//! and none trips. With `--transmitted`, through three calibrated
//! transmissions (decision 0164): the command converted to the motors, the
//! reading to the joints, as the host does on both sides.
//!
//! ```sh
//! cargo build --release -p bench --example reading_watch_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/reading_watch_instructions 20000 [--transmitted]
//! ```
//!
//! The count of a run of N readings less that of a run of 0, over N, is
//! the instructions per reading.

use std::hint::black_box;

use anyhow::{Context, Result, bail};
use drive_host::ReadingMarks;
use drive_host::faults::FaultBounds;
use drive_host::readings::ReadingWatch;
use drive_host::transmissions::JointSpace;
use robot_model::{Joint, RobotConfig, Transmission};
use shared_types::wire::{JointState, SetpointStatus};

const MS: u64 = 1_000_000;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (readings, transmitted) = match args.as_slice() {
        [n] => (n, false),
        [n, flag] if flag == "--transmitted" => (n, true),
        _ => bail!("usage: reading_watch_instructions READINGS [--transmitted]"),
    };
    let readings: u64 = readings
        .parse()
        .with_context(|| format!("READINGS `{readings}`: not a count"))?;
    let joint_space = if transmitted {
        JointSpace::new(Joint::ALL.map(|joint| {
            Some(Transmission {
                joint,
                scale: 1.015,
                scale_sigma: 0.001,
                offset: 0.4,
                offset_sigma: 0.02,
                scale_offset_correlation: Some(-0.5),
                backlash: Some(0.15),
                backlash_sigma: Some(0.01),
            })
        }))
    } else {
        JointSpace::default()
    };
    let config = RobotConfig::default();
    let mut watch = ReadingWatch::new(FaultBounds::new(&config.faults, &config.servo));
    let mut found = 0u64;
    for i in 1..=readings {
        let now = i * MS;
        // To and fro over 20 mm, a reading each ms.
        let along = (i % 200) as f64 * 0.2;
        let x = if (i / 200) % 2 == 0 {
            along
        } else {
            40.0 - along
        };
        let marks = ReadingMarks::commanded(
            joint_space,
            joint_space.joints([x + 1.0, 0.1, 50.0]),
            SetpointStatus::Servo,
        );
        let mut reading = JointState::new(i, now, [x, 0.1, 50.0]);
        reading.drive_flags = JointState::DRIVEN;
        if watch.mark(black_box(&mut reading), &marks, now).is_some() {
            found += 1;
        }
        black_box(&reading);
    }
    println!("{readings} readings, {found} faults");
    Ok(())
}
