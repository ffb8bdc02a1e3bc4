//! The ProstateBRP acceptance suite as it reads (CommunicationTest's tests,
//! ported into `tests/python/brp_acceptance.py`), against `guidance run
//! --igtl --igtl-control --brp-dialect 2013` serving the navigation: tests 1
//! and 3–9 on drives that answer, with a viewer on the viewers' port
//! receiving the streams meanwhile; test 2 on drives that are never ready
//! (`--fault not-ready`). The control connection carries the protocol only,
//! so the suite's strict reading sees nothing else.

use std::time::Duration;

use integration_tests::{Proc, ZFRAME_IN_FRONT, path, python_peer, unique_prefix};

struct Served {
    run: Proc,
    port: u16,
    viewer_port: u16,
    dir: tempfile::TempDir,
}

/// `guidance run` serving the navigation in 2013 with `extra` flags.
fn serve(name: &str, extra: &[&str]) -> Served {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run_dir = d.join("run");
    let config = d.join("robot.toml");
    std::fs::write(&config, ZFRAME_IN_FRONT).unwrap();
    let prefix = unique_prefix(name);
    let mut args = integration_tests::SERVE_THE_NAVIGATION.to_vec();
    args.extend([
        "--brp-dialect",
        "2013",
        "--quiet",
        "--prefix",
        &prefix,
        "--duration",
        "600",
    ]);
    args.extend_from_slice(extra);
    let (run_dir_s, config_s) = (path(&run_dir), path(&config));
    args.extend(["--run-dir", &run_dir_s, "--config", &config_s]);
    let run = Proc::start("guidance", &args, d, "guidance");
    let port = integration_tests::read_port_file(&run_dir.join("igtl-port"), &run);
    let viewer_port = integration_tests::read_port_file(&run_dir.join("igtl-viewer-port"), &run);
    Served {
        run,
        port,
        viewer_port,
        dir,
    }
}

fn suite(served: &Served, tests: &[&str]) -> Proc {
    let mut args = vec![served.port.to_string()];
    args.extend(tests.iter().map(|t| t.to_string()));
    python_peer("brp_acceptance.py", &args, served.dir.path(), "suite")
}

/// Runs the client's `tests` against `served` (at most `timeout`), then
/// ends the run; the client must have passed (`what` failed, with both
/// logs, if not). The client's log.
fn suite_passes(served: &mut Served, tests: &[&str], timeout: Duration, what: &str) -> String {
    let mut client = suite(served, tests);
    let status = client.wait(timeout);
    served.run.interrupt_ok();
    assert!(
        status.success(),
        "{what} failed:\n{}\n--- guidance:\n{}",
        client.log_text(),
        served.run.log_text()
    );
    client.log_text()
}

/// Runs the client's `tests` against `served` (at most `timeout`) with a
/// viewer on the viewers' port meanwhile, then ends the run; the client
/// must have passed (`what` failed, with both logs, if not). The client's
/// log, and the file of what the viewer received (one JSON line a message).
fn suite_passes_watched(
    served: &mut Served,
    tests: &[&str],
    timeout: Duration,
    what: &str,
) -> (String, std::path::PathBuf) {
    let d = served.dir.path().to_path_buf();
    let (received, stop) = (d.join("viewer.jsonl"), d.join("viewer.stop"));
    let mut viewer = python_peer(
        "slicer_client.py",
        &[
            served.viewer_port.to_string(),
            path(&received),
            path(&stop),
            timeout.as_secs().to_string(),
        ],
        &d,
        "viewer",
    );
    let mut client = suite(served, tests);
    let status = client.wait(timeout);
    std::fs::write(&stop, "").unwrap();
    viewer.wait_ok(Duration::from_secs(30));
    served.run.interrupt_ok();
    assert!(
        status.success(),
        "{what} failed:\n{}\n--- guidance:\n{}",
        client.log_text(),
        served.run.log_text()
    );
    (client.log_text(), received)
}

#[test]
fn the_acceptance_suite_passes_as_it_reads_and_a_viewer_gets_the_streams_meanwhile() {
    let mut served = serve("acceptance", &[]);
    // Each of 6 and 7 needs a motion long enough to stop in: 6 from home
    // to (20, 40, 50), stopped on the way; 1 to the identity; 7 back.
    let (log, received) = suite_passes_watched(
        &mut served,
        &["6", "1", "7", "3", "4", "5", "8", "9"],
        Duration::from_secs(400),
        "the acceptance suite",
    );
    for t in [6, 1, 7, 3, 4, 5, 8, 9] {
        assert!(log.contains(&format!("test {t}: SUCCESS")), "{log}");
    }
    // The viewer, on its own port, saw the loop: the robot, the markers,
    // the needle, and the status.
    let text = std::fs::read_to_string(&received).unwrap();
    for device in ["RobotToScanner", "MarkerToScanner", "NeedleToScanner"] {
        assert!(
            text.contains(&format!("\"device\": \"{device}\"")),
            "the viewer got no {device}"
        );
    }
    assert!(
        !text.contains("\"device\": \"ACK_"),
        "the viewer got the navigation's replies"
    );
}

#[test]
fn test_2_start_up_on_drives_that_are_not_ready_is_not_ready() {
    let mut served = serve("acceptance-2", &["--fault", "not-ready"]);
    let log = suite_passes(&mut served, &["2"], Duration::from_secs(120), "test 2");
    assert!(log.contains("test 2: SUCCESS"));
}

/// How long a fault that START_UP cannot clear lasts (s): the first
/// START_UP comes well within it, the second after it.
const FAULT_LASTS_S: f64 = 5.0;
/// How long a fault that START_UP clears lasts (s): past the whole test.
/// Its end is a fault of its own (a jumped or frozen reading coming back
/// jumps again), and beside a build the test's steps took longer than
/// `FAULT_LASTS_S`: the reading's jump back was caught after START_UP.
const FAULT_OUTLASTS_THE_TEST_S: f64 = 600.0;

/// One drive fault injected mid-motion: what the navigation heard (checked
/// by the client), and what the processes report.
fn fault_mid_motion(kind: &str, start_up_code: u16) {
    let lasts_s = if start_up_code == 1 {
        FAULT_OUTLASTS_THE_TEST_S
    } else {
        FAULT_LASTS_S
    };
    let spec = format!("{kind}:insertion@0+{lasts_s}");
    // A fault armed at 0 strikes at its joint's first motion: without the
    // self-test that is the motion to the target, as these tests mean.
    let mut served = serve(
        &format!("fault-{kind}"),
        &["--fault", &spec, "--no-start-up-test"],
    );
    suite_passes(
        &mut served,
        &[&format!("fault:{kind}:insertion:{start_up_code}:{lasts_s}")],
        Duration::from_secs(120),
        &format!("{kind}: the client"),
    );
    let run_dir = served.dir.path().join("run");
    let read = |name: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(run_dir.join(format!("{name}.stats.json"))).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    let (controller, plant) = (read("controller"), read("tracker-feed"));
    // The plant struck it once, the controller detected it once, naming it.
    let struck = &plant["extra"]["faults"][0];
    assert_eq!(struck["kind"], kind, "{struck}");
    let detected = &controller["extra"]["faults"][0];
    assert_eq!(detected["kind"], kind, "{detected}");
    // And only it: START_UP cleared it with nothing moving. (A jumped
    // encoder's START_UP once held the simulated motor at the jumped
    // reading, which moved it by the jump; a stall followed every time, and
    // beside heavy load the client saw it.)
    let faults = controller["extra"]["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 1, "{kind}: {faults:?}");
    assert_eq!(detected["joint"], "insertion", "{detected}");
    // Within its bound: every rule's time (at most 250 ms, the lost
    // encoder) and a second for a busy machine.
    let struck_ns = plant["extra"]["plant_start_ns"].as_u64().unwrap()
        + (struck["struck_s"].as_f64().unwrap() * 1e9) as u64;
    let after_ms = (detected["detected_ns"].as_u64().unwrap() as f64 - struck_ns as f64) / 1e6;
    assert!(
        (0.0..=1250.0).contains(&after_ms),
        "{kind}: detected {after_ms:.1} ms after it struck"
    );
    eprintln!("{kind}: detected {after_ms:.1} ms after it struck");
    // Held: the fault's ramp to rest, and no other setpoint while latched.
    assert_eq!(
        controller["extra"]["setpoints_while_faulted_not_held"], 0,
        "{kind}: {}",
        controller["extra"]
    );
    // The plant saw the hold (begun by the fault, or by the encoders'
    // silence before it, for a lost one).
    let stops = plant["extra"]["stops"].as_array().unwrap();
    let struck_s = struck["struck_s"].as_f64().unwrap();
    assert!(
        stops.iter().any(|s| s["at_s"].as_f64().unwrap() >= struck_s
            && (s["status"] == "faulted" || s["status"] == "holding")),
        "{kind}: the plant saw no hold after the fault: {stops:?}"
    );
}

/// Stale drives mid-motion: every encoder silent for 1 s from the motion's
/// start (a feed or driver that stops publishing; not a fault). The
/// motion holds; the navigation hears STATUS MOVE_TO_TARGET 7 DRIVES_STALE
/// and, once the drives read again, the motion goes on to the target (the
/// client checks both); the viewers hear `StaleDrives`, then
/// `DrivesReady`.
#[test]
fn stale_drives_mid_motion_hold_are_told_and_the_motion_goes_on() {
    let mut served = serve(
        "acceptance-stale",
        &["--fault", "encoder-loss@0+1", "--no-start-up-test"],
    );
    let (_, received) = suite_passes_watched(
        &mut served,
        &["stale"],
        Duration::from_secs(120),
        "stale drives: the client",
    );
    let d = served.dir.path();
    let controller: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(d.join("run/controller.stats.json")).unwrap(),
    )
    .unwrap();
    let spells = controller["extra"]["hold_spells"].as_array().unwrap();
    assert!(
        spells.iter().any(|s| s["reason"] == "encoders_stale"
            && s["held_ms"].as_f64().is_some_and(|ms| ms >= 250.0)),
        "no hold for the silent drives: {spells:?}"
    );
    assert!(
        controller["extra"]["faults"].as_array().unwrap().is_empty(),
        "stale drives taken for a fault: {}",
        controller["extra"]["faults"]
    );
    let statuses: Vec<String> = std::fs::read_to_string(&received)
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|m| m["error_name"].as_str().map(str::to_string))
        .collect();
    let stale = statuses.iter().position(|n| n == "StaleDrives");
    let back = statuses.iter().rposition(|n| n == "DrivesReady");
    assert!(
        stale.zip(back).is_some_and(|(s, b)| s < b),
        "the viewer's statuses: {statuses:?}"
    );
}

#[test]
fn a_stall_mid_motion_is_detected_held_told_and_cleared_by_start_up() {
    // Without the self-test the drives answer while the motor is still
    // stalled: the next motion would stall again, and is caught again.
    fault_mid_motion("stall", 1);
}

#[test]
fn a_frozen_encoder_mid_motion_is_detected_held_told_and_cleared_by_start_up() {
    fault_mid_motion("encoder-freeze", 1);
}

/// START_UP on drives with `fault` from the start: its self-test steps each
/// joint, and answers 13 naming the one that does not follow.
fn start_up_finds(fault: &str, named: &str) {
    let mut served = serve(&format!("start-up-{fault}"), &["--fault", fault]);
    suite_passes(
        &mut served,
        &[&format!("start_up:13:{named}")],
        Duration::from_secs(120),
        &format!("{fault}: the client"),
    );
}

#[test]
fn start_up_finds_a_frozen_encoder_by_its_self_test_and_names_it() {
    start_up_finds(
        "encoder-freeze:insertion",
        "insertion: encoder-freeze: START_UP's self-test",
    );
}

#[test]
fn start_up_finds_a_stalled_motor_by_its_self_test_and_names_it() {
    start_up_finds("stall:rotation", "rotation: stall: START_UP's self-test");
}

#[test]
fn a_lost_encoder_mid_motion_is_detected_held_told_and_cleared_by_start_up_once_it_answers() {
    fault_mid_motion("encoder-loss", 13);
}

#[test]
fn an_encoder_jump_mid_motion_is_detected_held_told_and_cleared_by_start_up() {
    fault_mid_motion("encoder-jump", 1);
}

#[test]
fn a_limit_switch_mid_motion_is_detected_held_told_and_cleared_by_start_up_once_off_it() {
    fault_mid_motion("limit", 13);
}

#[test]
fn drives_going_not_ready_mid_motion_are_detected_held_told_and_cleared_by_start_up_once_ready() {
    fault_mid_motion("not-ready", 13);
}

#[test]
fn ten_stops_at_speed_each_brake_within_the_braking_distance_and_nothing_comes_back() {
    let mut served = serve("acceptance-stops", &[]);
    // Between the suite's two targets, far apart (see ZFRAME_IN_FRONT).
    suite_passes(
        &mut served,
        &["stops:10:20:40:50"],
        Duration::from_secs(400),
        "the stops",
    );
    let plant: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(served.dir.path().join("run/tracker-feed.stats.json")).unwrap(),
    )
    .unwrap();
    let stops: Vec<&serde_json::Value> = plant["extra"]["stops"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["status"] == "holding")
        .collect();
    assert!(stops.len() >= 10, "{stops:?}");
    for stop in &stops {
        integration_tests::stops::check_stop_record("stop at speed", stop);
        let fastest = integration_tests::stops::fastest_motor(stop)
            .unwrap_or_else(|| panic!("the plant's truth has a speed: {stop}"));
        eprintln!(
            "stop: fastest motor {fastest:.1}/s, braking {}, travel {}",
            stop["braking"], stop["motor_travel"]
        );
    }
}
