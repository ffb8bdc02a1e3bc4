//! The wait modes of the real processes: an adaptive consumer whose stream
//! stops goes back to sleep, at no more cost than a blocking one. CPU time
//! comes from `/proc/<pid>/stat`, with a generous bound: the test asserts
//! that nothing spins, not how fast anything is. And the adaptive wait's
//! sleep on a doorbell, over real iceoryx2 services: a sample ends it, the
//! ticker does not.

use std::time::Duration;

use integration_tests::{Proc, calibrate_default_robot, path, unique_prefix, write_simulated_feed};
use robot_model::Joints;
use shared_types::clock::monotonic_ns;
use shared_types::wire::JointState;
use transport::link::Inputs;
use transport::services::{IoxLink, Services, WaitMode};

/// User plus system CPU time of process `pid` so far, in clock ticks.
fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("stat");
    // After the command name in parentheses: state is field 3, utime 14, stime 15.
    let after = stat.rsplit_once(')').expect("comm").1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    fields[11].parse::<u64>().expect("utime") + fields[12].parse::<u64>().expect("stime")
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

#[test]
fn the_adaptive_sleep_on_a_doorbell_lasts_to_its_deadline_unless_a_sample_ends_it() {
    let prefix = unique_prefix("doorbell-sleep");
    let services = Services::new(&prefix);
    let mut link = IoxLink::new(&services, "sleeper", WaitMode::Adaptive).unwrap();
    let _states = link.source::<JointState>(&services.joint_states()).unwrap();
    let (_node, mut wake) = link.into_waker();

    // Nothing comes: the sleep lasts to its deadline, through the ticker's
    // rings (every 20 ms) in between.
    let deadline = monotonic_ns() + 70_000_000;
    wake.inputs_mut().sleep_until(deadline).unwrap();
    assert!(monotonic_ns() >= deadline, "ended before its deadline");
    assert!(!wake.inputs_mut().pending().unwrap());

    // A sample sent 50 ms into a sleep of 20 s ends it.
    let publisher = {
        let services = services.clone();
        std::thread::spawn(move || {
            let link = IoxLink::new(&services, "publisher", WaitMode::Block).unwrap();
            let mut out = link.sink::<JointState>(&services.joint_states()).unwrap();
            std::thread::sleep(Duration::from_millis(50));
            out.send(JointState::new(0, monotonic_ns(), [1.0, 0.0, 2.0]))
                .unwrap()
        })
    };
    let deadline = monotonic_ns() + 20_000_000_000;
    wake.inputs_mut().sleep_until(deadline).unwrap();
    assert!(
        monotonic_ns() < deadline,
        "the sample did not end the sleep"
    );
    assert!(
        wake.inputs_mut().pending().unwrap(),
        "woken with nothing to take"
    );
    assert_eq!(
        publisher.join().unwrap(),
        1,
        "the sample reached the sleeper"
    );
}
