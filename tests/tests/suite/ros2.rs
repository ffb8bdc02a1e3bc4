//! The loop on the ROS 2 graph: `guidance run --ros2` through the real
//! processes, and a ROS 2 peer that is not ours (Eclipse Cyclone DDS's
//! Python binding, the types by ROS 2's wire names) in the same network
//! namespace of the test's own (`unshare -n`: loopback only, multicast on),
//! so no DDS packet leaves the test.
//!
//! The peer reads every topic and loads `/robot_description` into a URDF
//! library (yourdfpy), whose tip of each `/joint_states` must be `/tf`'s
//! `needle_tip` and `/end_effector_pose`; then it drives the robot over
//! `/desired_position` and `/desired_command`, and the plant's truth says
//! where the needle went.

use std::path::Path;
use std::time::Duration;

use formats::calibration::Calibration;
use integration_tests::{OwnNetwork, Proc, bin_dir, path, python_script};
use nalgebra::Point3;
use robot_model::{ExitAngle, Joints, RobotConfig};

/// `guidance run` with `extra` in `network`, its files under `d`.
fn start_run(network: &OwnNetwork, d: &Path, prefix: &str, extra: &[&str]) -> Proc {
    let mut command = network.command(&bin_dir().join("guidance"));
    command.args([
        "run",
        "--ros2",
        "--quiet",
        "--prefix",
        prefix,
        "--run-dir",
        &path(&d.join("run")),
        "--report",
        &path(&d.join("report.json")),
    ]);
    command.args(extra);
    Proc::spawn(command, d, "guidance")
}

/// Waits (at most 120 s) until the run's ROS bridge offers its topics.
fn wait_ready(d: &Path, run: &mut Proc) {
    run.wait_for_file(&d.join("run/ros-ready"), Duration::from_secs(120));
}

/// Starts the Cyclone DDS peer with `args` in `network`.
fn start_peer(network: &OwnNetwork, d: &Path, args: &[&str]) -> Proc {
    let mut command = network.command(integration_tests::pyigtl_python());
    command.arg(python_script("ros2_peer.py")).args(args);
    Proc::spawn(command, d, "peer")
}

/// Waits for the peer to end (at most `timeout`), and returns what it
/// printed (one JSON object).
fn peer_result(d: &Path, peer: &mut Proc, run: &Proc, timeout: Duration) -> serde_json::Value {
    let status = peer.wait(timeout);
    assert!(
        status.success(),
        "the ROS 2 peer failed ({status}):\n{}\n--- guidance:\n{}",
        peer.log_text(),
        run.log_text()
    );
    let out = std::fs::read_to_string(d.join("peer.out")).unwrap();
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("peer output ({e}): {out}"))
}

fn stats(d: &Path, process: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(d.join(format!("run/{process}.stats.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn count(topic: &serde_json::Value) -> u64 {
    topic["count"].as_u64().unwrap()
}

/// The topics the bridge publishes.
const TOPICS: [&str; 7] = [
    "/joint_states",
    "/tf",
    "/tf_static",
    "/robot_description",
    "/end_effector_pose",
    "/needle_bridge/targets",
    "/diagnostics",
];

/// The peer saw every topic, and its URDF library's tip of each
/// `/joint_states` is `/tf`'s `needle_tip` and `/end_effector_pose`, within
/// 0.01 mm.
fn every_topic_and_the_urdf_tip(seen: &serde_json::Value) {
    for topic in TOPICS {
        assert!(count(&seen[topic]) >= 1, "nothing on {topic}: {seen}");
    }
    let urdf = &seen["urdf"];
    assert_eq!(
        urdf["joints"],
        serde_json::json!(["translation", "rotation", "exit_angle", "insertion"])
    );
    assert!(urdf["compared"].as_u64().unwrap() >= 10, "{urdf}");
    assert!(urdf["worst_tf_m"].as_f64().unwrap() <= 1e-5, "{urdf}");
    assert!(urdf["worst_pose_m"].as_f64().unwrap() <= 1e-5, "{urdf}");
}

#[test]
fn a_ros_2_peer_reads_every_topic_its_urdf_library_gives_the_published_tip_and_rosbags_reads_the_bag()
 {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = integration_tests::unique_prefix("ros2-watch");
    let network = OwnNetwork::new(d);
    // The peer watches from before the run begins until after it ended.
    let done = d.join("run-ended");
    let mut peer = start_peer(&network, d, &["watch", &path(&done)]);
    // The built-in targets, recorded; a bound, not the test's clock. The
    // feed's joint states stop for a second at the first motion after 2 s
    // (stale drives, not a fault): /diagnostics says so.
    let bag = d.join("run.mcap");
    let mut run = start_run(
        &network,
        d,
        &prefix,
        &[
            "--bag",
            &path(&bag),
            "--duration",
            "120",
            "--fault",
            "encoder-loss@2+1",
        ],
    );
    run.wait_ok(Duration::from_secs(240));
    std::fs::write(&done, "").unwrap();
    let seen = peer_result(d, &mut peer, &run, Duration::from_secs(60));
    integration_tests::assert_no_leftovers(&prefix);

    every_topic_and_the_urdf_tip(&seen);
    // Stale drives: the loop held, and the ROS graph was told.
    let said = seen["/diagnostics"]["said"].as_array().unwrap();
    assert!(
        said.iter().any(|m| m
            .as_str()
            .is_some_and(|m| m.contains("stale: no encoder reading"))),
        "/diagnostics never said the drives were stale: {said:?}"
    );
    let spells = &stats(d, "controller")["extra"]["hold_spells"];
    assert!(
        spells
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s["reason"] == "encoders_stale"),
        "the silent feed did not hold the loop: {spells}"
    );
    // The view is the loop's belief, not the motors': at rest on the last
    // target, /end_effector_pose is the plant's true tip.
    let pose = &seen["/end_effector_pose"];
    assert_eq!(pose["frame_id"], "scanner", "{pose}");
    let shown: Vec<f64> = pose["last_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() * 1e3)
        .collect();
    let feed = stats(d, "tracker-feed");
    let truth = &feed["extra"]["final_tip_scanner_mm"];
    let off_mm = (0..3)
        .map(|i| (shown[i] - truth[i].as_f64().unwrap()).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        off_mm <= 0.3,
        "/end_effector_pose rests {off_mm:.3} mm from the true tip ({shown:?} against {truth})"
    );
    let joints = &seen["/joint_states"];
    assert_eq!(
        joints["names"],
        serde_json::json!(["translation", "rotation", "insertion"])
    );
    assert!(joints["first_ns"].as_u64() <= joints["last_ns"].as_u64());
    // ROS time is the system clock.
    let wall_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as f64;
    let last = joints["last_ns"].as_f64().unwrap();
    assert!(
        (wall_ns - last).abs() < 600e9,
        "stamp {last} is not wall-clock time ({wall_ns})"
    );
    assert_eq!(
        seen["/tf"]["pairs"],
        serde_json::json!(["robot_base>needle_tip", "scanner>robot_base"])
    );
    assert_eq!(
        seen["/tf_static"]["pairs"],
        serde_json::json!(["robot_base>zframe"])
    );

    let targets = &seen["/needle_bridge/targets"];
    assert_eq!(targets["frames"], serde_json::json!(["scanner"]));
    let texts: Vec<&str> = targets["texts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    assert!(
        texts.iter().any(|t| t.starts_with("target 3: refused")),
        "{texts:?}"
    );
    let status = &seen["/diagnostics"]["status"];
    for name in ["tracking", "drives", "latency", "accounting"] {
        assert!(
            status.get(format!("needle_bridge: {name}")).is_some(),
            "{status}"
        );
    }
    let hops = &status["needle_bridge: latency"]["values"];
    assert!(hops.get("encoders_to_ros p50 us").is_some(), "{hops}");

    // Every reading the bridge took is accounted for, and each one it
    // published is one /joint_states.
    let bridge = stats(d, "ros-bridge");
    let consumed = &bridge["consumed"];
    assert_eq!(
        bridge["extra"]["topics"]["/joint_states"], consumed["processed"],
        "{bridge}"
    );
    assert!(count(joints) <= consumed["processed"].as_u64().unwrap());

    // The bag, read by rosbags: every topic, each message the bridge
    // published once, the markers a PoseArray a sample.
    let out = std::process::Command::new(integration_tests::pyigtl_python())
        .arg(python_script("read_bag.py"))
        .arg(&bag)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rosbags could not read the bag:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let recorded = &bridge["extra"]["bag"];
    assert_eq!(recorded["failure"], serde_json::Value::Null, "{recorded}");
    for (topic, kind) in [
        ("/joint_states", "sensor_msgs/msg/JointState"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/tf_static", "tf2_msgs/msg/TFMessage"),
        ("/robot_description", "std_msgs/msg/String"),
        ("/end_effector_pose", "geometry_msgs/msg/PoseStamped"),
        (
            "/needle_bridge/targets",
            "visualization_msgs/msg/MarkerArray",
        ),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
        ("/needle_bridge/markers", "geometry_msgs/msg/PoseArray"),
    ] {
        let t = &read[topic];
        assert_eq!(t["type"], kind, "{topic}: {read}");
        assert!(count(t) >= 1, "{topic}: {read}");
        assert_eq!(t["count"], recorded["messages"][topic], "{topic}");
        if topic != "/needle_bridge/markers" {
            assert_eq!(
                t["count"], bridge["extra"]["topics"][topic],
                "{topic}: every message published is in the bag"
            );
        }
        if let (Some(first), Some(last)) = (t["first_ns"].as_u64(), t["last_ns"].as_u64()) {
            assert!(first <= last, "{topic}: {t}");
        }
    }
    assert_eq!(read["/robot_description"]["has_robot"], true);
    assert_eq!(read["/needle_bridge/markers"]["poses"], 4);
}

/// Two reachable targets far apart in the scanner frame and one in the
/// robot's, the way the run's calibration has the robot.
fn targets(calibration: &Calibration) -> serde_json::Value {
    let robot = RobotConfig::default()
        .robot_with_exit_angle(ExitAngle::from_radians(calibration.exit_angle_rad).unwrap())
        .unwrap();
    let m = |p: Point3<f64>| serde_json::json!([p.x * 1e-3, p.y * 1e-3, p.z * 1e-3]);
    let scanner = |q: Joints| m(calibration.scanner_from_robot * robot.tip(&q));
    let q = |t: f64, r_deg: f64, l: f64| Joints {
        translation_mm: t,
        rotation_rad: r_deg.to_radians(),
        insertion_mm: l,
    };
    serde_json::json!({
        "scanner_m": [scanner(q(10.0, 0.0, 56.0)), scanner(q(35.0, -15.0, 75.0))],
        "robot_m": m(robot.tip(&q(20.0, 8.0, 60.0))),
    })
}

#[test]
fn the_ros_graph_drives_the_robot_onto_its_targets_and_stops_it_refusing_what_it_must() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = integration_tests::unique_prefix("ros2-control");
    let network = OwnNetwork::new(d);
    // Serving: the robot waits for the ROS graph; a bound, not the test's clock.
    let mut run = start_run(
        &network,
        d,
        &prefix,
        &["--ros2-control", "--duration", "600"],
    );
    wait_ready(d, &mut run);
    let calibration = Calibration::read_file(&d.join("run/calibration.json")).unwrap();
    let spec = targets(&calibration).to_string();
    let mut peer = start_peer(&network, d, &["control", &spec]);
    let seen = peer_result(d, &mut peer, &run, Duration::from_secs(400));
    run.interrupt();
    let status = run.wait(Duration::from_secs(60));
    assert!(status.success(), "{status}:\n{}", run.log_text());
    integration_tests::assert_no_leftovers(&prefix);

    let steps = seen["steps"].as_array().unwrap();
    let step = |name: &str| -> Vec<&serde_json::Value> {
        steps.iter().filter(|s| s["step"] == name).collect()
    };
    // Each target reached converged: one more shown converged each time.
    let reached = [step("reach scanner"), step("reach robot_base")].concat();
    assert_eq!(reached.len(), 4, "{steps:?}");
    for s in &reached {
        assert!(
            s["converged_after"].as_u64() > s["converged_before"].as_u64(),
            "{s}"
        );
    }
    // STOP and ABORT mid-motion: it was moving, it came to rest, nothing
    // moved after and nothing converged.
    for word in ["STOP", "ABORT"] {
        let [s] = step(word)[..] else {
            panic!("{word}: {steps:?}")
        };
        assert!(s["moved_before_rest_m"].as_f64().unwrap() > 1e-3, "{s}");
        assert!(s["moved_after_rest_m"].as_f64().unwrap() <= 1e-6, "{s}");
        assert_eq!(s["converged_after"], s["converged_before"], "{s}");
    }
    let [retract] = step("RETRACT")[..] else {
        panic!("{steps:?}")
    };
    let (inserted, now) = (
        retract["inserted_m"].as_f64().unwrap(),
        retract["insertion_m"].as_f64().unwrap(),
    );
    assert!(now < inserted - 0.01, "{retract}");
    assert!(retract["moved_after_rest_m"].as_f64().unwrap() <= 1e-6);
    let [refused] = step("refused")[..] else {
        panic!("{steps:?}")
    };
    assert!(refused["moved_m"].as_f64().unwrap() <= 1e-6, "{refused}");

    // By the plant's truth: every target the ROS graph gave that converged
    // is within 0.5 mm, and the four reached did.
    let text = std::fs::read_to_string(d.join("report.json")).unwrap();
    let report: serde_json::Value = serde_json::from_str(&text).unwrap();
    let given: Vec<&serde_json::Value> = report["targets"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| {
            let label = t["label"].as_str().unwrap_or("");
            label.starts_with("ros target") && !label.ends_with("retract")
        })
        .collect();
    let converged: Vec<&&serde_json::Value> =
        given.iter().filter(|t| t["converged"] == true).collect();
    assert!(converged.len() >= 4, "{given:?}");
    // The bridge's cost is in the report, its DDS threads' included.
    let bridge_cpu = &report["cpu_ns_per_sample"]["ros-bridge"];
    assert!(
        bridge_cpu.as_f64().is_some_and(|ns| ns > 0.0),
        "{bridge_cpu}"
    );
    for t in converged {
        let e = t["true_error_mm"].as_f64().unwrap();
        assert!(e <= 0.5, "target {}: true error {e} mm", t["id"]);
    }
    // Refused and undecodable input: each counted under its reason, exactly
    // once, and the bridge went on (the last target came after them).
    let control = &stats(d, "ros-bridge")["extra"]["control"];
    for reason in [
        "unknown_frame",
        "not_finite",
        "out_of_reach",
        "unknown_command",
        "undecodable",
    ] {
        assert_eq!(control["refused"][reason], 1, "{reason}: {control}");
    }
}

/// `guidance run --ros2` with `extra` in `bridge`'s network, watched from
/// `watcher`'s (another host on the same link): what the watcher saw.
fn watched_from_another_host(
    d: &Path,
    (bridge, watcher): (&OwnNetwork, &OwnNetwork),
    extra: &[&str],
) -> serde_json::Value {
    std::fs::create_dir_all(d).unwrap();
    let prefix = integration_tests::unique_prefix("ros2-hosts");
    let done = d.join("run-ended");
    let mut peer = start_peer(watcher, d, &["watch", &path(&done)]);
    let mut run = start_run(bridge, d, &prefix, extra);
    run.wait_ok(Duration::from_secs(240));
    std::fs::write(&done, "").unwrap();
    let seen = peer_result(d, &mut peer, &run, Duration::from_secs(60));
    integration_tests::assert_no_leftovers(&prefix);
    seen
}

#[test]
fn the_loop_reaches_another_host_only_with_ros2_network() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (bridge, watcher) = OwnNetwork::pair(d);
    // Without --ros2-network DDS stays on the bridge's loopback: a peer on
    // the link sees nothing of it, the whole run long.
    let alone = watched_from_another_host(
        &d.join("loopback"),
        (&bridge, &watcher),
        &["--duration", "120"],
    );
    for topic in TOPICS {
        assert_eq!(count(&alone[topic]), 0, "{topic} crossed: {alone}");
    }
    // With it, the other host reads the loop, and its URDF tool's tip is
    // the bridge's.
    let shared = watched_from_another_host(
        &d.join("network"),
        (&bridge, &watcher),
        &["--ros2-network", "--duration", "120"],
    );
    every_topic_and_the_urdf_tip(&shared);
    let log = std::fs::read_to_string(d.join("network/guidance.log")).unwrap_or_default();
    let bridge_log =
        std::fs::read_to_string(d.join("network/run/ros-bridge.log")).unwrap_or_default();
    assert!(
        bridge_log.contains("warning: DDS on every network interface"),
        "{bridge_log}\n{log}"
    );
}
