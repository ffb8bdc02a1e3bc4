//! The drive host's fault rules on `READINGS` encoder readings, for an
//! instruction count that load cannot move: what each backend's reading
//! loop now does before it publishes a reading (decision 0163), where the
//! controller did it before on receipt. The drives follow a motion 1 mm
//! behind their command, which moves 0.2 mm a reading, so every rule runs
//! and none trips.
//!
//! ```sh
//! cargo build --release -p bench --example reading_watch_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/reading_watch_instructions 20000
//! ```
//!
//! The count of a run of N readings less that of a run of 0, over N, is
//! the instructions per reading.

use std::hint::black_box;

use anyhow::{Context, Result, bail};
use drive_host::ReadingMarks;
use drive_host::faults::FaultBounds;
use drive_host::readings::ReadingWatch;
use robot_model::RobotConfig;
use shared_types::wire::{JointState, SetpointStatus};

const MS: u64 = 1_000_000;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [readings] = args.as_slice() else {
        bail!("usage: reading_watch_instructions READINGS");
    };
    let readings: u64 = readings
        .parse()
        .with_context(|| format!("READINGS `{readings}`: not a count"))?;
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
        let marks = ReadingMarks::commanded([x + 1.0, 0.1, 50.0], SetpointStatus::Servo);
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
