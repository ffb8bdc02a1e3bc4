//! The wait modes of the real processes: an adaptive consumer whose stream
//! stops goes back to sleep, at no more cost than a blocking one. CPU time
//! comes from `/proc/<pid>/stat`, with a generous bound: the test asserts
//! that nothing spins, not how fast anything is.

use std::path::Path;
use std::time::Duration;

use integration_tests::{Proc, calibrate_default_robot, unique_prefix, write_simulated_feed};
use robot_model::Joints;

/// User plus system CPU time of process `pid` so far, in clock ticks.
fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("stat");
    // After the command name in parentheses: state is field 3, utime 14, stime 15.
    let after = stat.rsplit_once(')').expect("comm").1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    fields[11].parse::<u64>().expect("utime") + fields[12].parse::<u64>().expect("stime")
}

fn path(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn an_adaptive_consumer_whose_stream_stops_goes_back_to_sleep() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let calibration = calibrate_default_robot(d);
    let feed = d.join("feed.csv");
    write_simulated_feed(
        &feed,
        Joints {
            translation_mm: 20.0,
            rotation_rad: 0.0,
            insertion_mm: 45.0,
        },
        500,
    );
    let mut consumers = Vec::new();
    for wait in ["adaptive", "block"] {
        let prefix = unique_prefix(&format!("idle-{wait}"));
        let registration = Proc::start(
            "registration",
            &[
                "run",
                "--calibration",
                &path(&calibration),
                "--wait",
                wait,
                "--prefix",
                &prefix,
            ],
            d,
            &format!("registration-{wait}"),
        );
        let mut replay = Proc::start(
            "tracker-feed",
            &[
                "replay",
                &path(&feed),
                "--rate",
                "500",
                "--wait-for-subscribers",
                "1",
                "--prefix",
                &prefix,
            ],
            d,
            &format!("replay-{wait}"),
        );
        replay.wait_ok(Duration::from_secs(60));
        consumers.push((wait, registration, prefix));
    }
    // The streams have stopped: after a few missed periods the adaptive wait
    // no longer expects a sample and blocks, as the other does from the start.
    std::thread::sleep(Duration::from_millis(500));
    let before: Vec<u64> = consumers
        .iter()
        .map(|(_, p, _)| cpu_ticks(p.child.id()))
        .collect();
    std::thread::sleep(Duration::from_secs(1));
    let idle: Vec<u64> = consumers
        .iter()
        .zip(&before)
        .map(|((_, p, _), b)| cpu_ticks(p.child.id()) - b)
        .collect();
    let (adaptive, block) = (idle[0], idle[1]);
    // A process that spun would use ~100 ticks in the second; 5 ticks (50 ms
    // at the usual 100 Hz) above the blocking one is what scheduling noise
    // may add, not a spin.
    assert!(
        adaptive <= block + 5,
        "over one idle second the adaptive consumer used {adaptive} ticks of CPU, the blocking one {block}"
    );
    for (wait, mut p, _prefix) in consumers {
        p.interrupt_ok();
        assert!(
            p.log_text().contains("stale input"),
            "{wait}: the stop was noticed: {}",
            p.log_text()
        );
    }
}
