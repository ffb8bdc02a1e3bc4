//! A robot that is not ours, in the loop through ROS 2: the test's own
//! ros2_control-style driver in Python over Cyclone DDS (its motors lag
//! its commands; behind them its joints have backlash, scale and offset
//! errors, and lag again), and a PlusServer-style pyigtl tracker watching
//! its true joints at 10 Hz, 150 ms late (`tests/python/ros2_robot.py`).
//! `guidance calibrate --robot ros2` drives and records its calibration
//! motions through the real processes, then `guidance run --robot ros2
//! --tracker igtl:…` brings each reachable target to it; the robot itself
//! says where its tip truly is when each target is shown ended on
//! `/needle_bridge/targets`. Once on one host, once with the robot on
//! another (two network namespaces joined by a veth pair).
//!
//! Named to sort first but for the simulated robot's acceptance: the
//! harness starts tests in name order, and the calibration test here is the
//! suite's longest.

use std::path::{Path, PathBuf};
use std::time::Duration;

use integration_tests::{OwnNetwork, Proc, bin_dir, path, python_script};

/// The driver's joints, in the command's order, as the robot's
/// configuration maps them: the driver counts rotation the other way and
/// its insertion from 30 mm.
const ROBOT_TOML: &str = r#"
[ros2]
joints = [
  { name = "needle_feed", joint = "insertion", offset_m_or_rad = -0.03 },
  { name = "base_slide", joint = "translation" },
  { name = "needle_turn", joint = "rotation", sign = -1.0 },
]
# Its limit switches, as its hardware exports them (/dynamic_joint_states).
limit_interface = "limit"
[tracker]
markers = ["Marker1ToTracker", "Marker2ToTracker", "Marker3ToTracker", "Marker4ToTracker"]
tip = "NeedleTipToTracker"

# A robot with a DDS round trip and a lagging drive: slower than the
# simulated one, so its drives keep within the following bounds. Its motors
# lag their commands by 20 ms (τ): a hold at the last command goes up to
# aτ²/2 past v²/2a (design §9, "Holds"), so its braking is set no harder
# than 0.2 mm/τ² (500 mm/s²), for a STOP within v²/2a + 0.1 mm.
[servo]
max_speed_mm_s = 20.0
max_speed_deg_s = 20.0
max_decel_mm_s2 = 400.0
max_decel_deg_s2 = 400.0
"#;

/// The test's targets: where the true robot's tip is at these joints
/// (mm, rad, mm); the last out of reach (insertion 120 mm).
const TARGET_JOINTS: [[f64; 3]; 5] = [
    [10.0, 0.1, 50.0],
    [25.0, -0.2, 60.0],
    [35.0, 0.25, 70.0],
    [5.0, 0.0, 40.0],
    [20.0, 0.0, 120.0],
];

/// The tracker's port in the robot's network.
const TRACKER_PORT: u16 = 18944;

struct Robot {
    proc: Proc,
    until: PathBuf,
    pause: PathBuf,
    stop: PathBuf,
    restart: PathBuf,
    faults: PathBuf,
    targets: PathBuf,
}

/// A drive fault the robot is to have (`Faults` in ros2_robot.py).
#[derive(Clone, Copy)]
struct Fault {
    /// `stall`, `encoder-freeze`, `encoder-loss`, `limit`, `silent` (no
    /// joint states at all); `clear`: none.
    kind: &'static str,
    joint: &'static str,
    /// How long it lasts (s); none: until the next.
    lasts_s: Option<f64>,
    /// It strikes once the joint has moved this far up from the lowest it
    /// has been since armed (mm, °); none: at once.
    after: Option<f64>,
}

impl Robot {
    /// Starts the robot and its tracker in `network`, its files under `d`.
    fn start(network: &OwnNetwork, d: &Path, bind_all: bool) -> Self {
        let until = d.join("robot-done");
        let pause = d.join("pause-joint-states");
        let targets = d.join("targets.csv");
        let stop = d.join("stop");
        let restart = d.join("restart");
        let faults = d.join("fault.json");
        let spec = serde_json::json!({
            "port": TRACKER_PORT,
            "bind_all": bind_all,
            "until_file": path(&until),
            "joint_names": ["needle_feed", "base_slide", "needle_turn"],
            "joint_kinds": ["insertion", "translation", "rotation"],
            "signs": [1.0, 1.0, -1.0],
            "offsets": [-0.03, 0.0, 0.0],
            "command_topic": "/forward_position_controller/commands",
            "joint_states_topic": "/joint_states",
            "publish_hz": 200.0,
            "tracker_hz": 10.0,
            "latency_ms": 150.0,
            "pause_file": path(&pause),
            "pause_s": 0.6,
            "stop_file": path(&stop),
            "stop_target_joints": [30.0, -0.3, 75.0],
            "restart_file": path(&restart),
            "fault_file": path(&faults),
            "targets_out": path(&targets),
            "target_joints": TARGET_JOINTS,
        });
        std::fs::write(d.join("robot.json"), spec.to_string()).unwrap();
        let mut command = network.command(integration_tests::pyigtl_python());
        command
            .arg(python_script("ros2_robot.py"))
            .arg(d.join("robot.json"));
        let mut proc = Proc::spawn(command, d, "robot");
        proc.wait_for_file(&targets, Duration::from_secs(60));
        Self {
            proc,
            until,
            pause,
            stop,
            restart,
            faults,
            targets,
        }
    }

    /// Arms `fault` (the `id`th), ending the one before.
    fn arm(&self, id: usize, fault: &Fault) {
        let json = serde_json::json!({
            "id": id,
            "kind": fault.kind,
            "joint": fault.joint,
            "lasts_s": fault.lasts_s,
            "after": fault.after,
        });
        // Whole or not at all, as the robot reads it.
        let written = self.faults.with_extension("json.new");
        std::fs::write(&written, json.to_string()).unwrap();
        std::fs::rename(&written, &self.faults).unwrap();
    }

    /// Ends the robot; what it reported.
    fn finish(mut self, d: &Path) -> serde_json::Value {
        std::fs::write(&self.until, "").unwrap();
        let status = self.proc.wait(Duration::from_secs(30));
        assert!(
            status.success(),
            "the robot failed ({status}):\n{}",
            self.proc.log_text()
        );
        let out = std::fs::read_to_string(d.join("robot.out")).unwrap();
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("robot output ({e}): {out}"))
    }
}

/// A failed step may be the robot's doing (it is the tracker too): the
/// test's panic then says whether it still runs, and its last words.
impl Drop for Robot {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            return;
        }
        let state = match self.proc.child.try_wait() {
            Ok(None) => "still running".to_string(),
            Ok(Some(status)) => format!("ended: {status}"),
            Err(e) => format!("unknown: {e}"),
        };
        let tail = guidance::supervisor::tail(&self.proc.log_text(), 40);
        eprintln!("the robot ({state}), its last lines:\n{tail}");
    }
}

/// `guidance <subcommand> --robot ros2` on `tracker`, configured by `config`,
/// in `network`.
fn on_the_robot(
    network: &OwnNetwork,
    subcommand: &str,
    tracker: &str,
    config: &Path,
) -> std::process::Command {
    let mut command = network.command(&bin_dir().join("guidance"));
    command.args([subcommand, "--robot", "ros2", "--tracker", tracker]);
    command.args(["--config", &path(config)]);
    command
}

/// `guidance run --robot ros2` on `tracker` with the robot's `calibration`
/// (its tracker's delay measured), its run directory and report under
/// `dir`.
fn run_on_the_robot(
    network: &OwnNetwork,
    tracker: &str,
    config: &Path,
    calibration: &Path,
    (dir, prefix): (&Path, &str),
) -> std::process::Command {
    let mut command = on_the_robot(network, "run", tracker, config);
    command.args(["--calibration", &path(calibration)]);
    command.args(["--quiet", "--prefix", prefix]);
    command.args(["--run-dir", &path(&dir.join("run"))]);
    command.args(["--report", &path(&dir.join("report.json"))]);
    command
}

/// `guidance calibrate --robot ros2` then `guidance run --robot ros2` in
/// `network` on the robot at `tracker_host`, the tracker's delay measured
/// by the calibration's steps or given (`given_delay_ms`: no steps);
/// what the run reported, the calibration, and when it calibrated.
fn calibrate_and_run(
    network: &OwnNetwork,
    robot: &Robot,
    d: &Path,
    tracker_host: &str,
    (extra, given_delay_ms): (&[&str], Option<&str>),
) -> (serde_json::Value, serde_json::Value, Calibrating) {
    let config = d.join("robot.toml");
    std::fs::write(&config, ROBOT_TOML).unwrap();
    let tracker = format!("igtl:{tracker_host}:{TRACKER_PORT}");
    let calibration = d.join("calibration.json");
    let prefix = integration_tests::unique_prefix("ros2-robot-cal");
    let mut command = on_the_robot(network, "calibrate", &tracker, &config);
    command.args(["--out", &path(&calibration), "--arc-deg", "90"]);
    match given_delay_ms {
        Some(ms) => command.args(["--steps-s", "0", "--tracking-delay-ms", ms]),
        // Shorter than the default 40 s, for CI's time: well within the
        // bounds still (design §11).
        None => command.args(["--steps-s", "25"]),
    };
    command.args([
        "--sweep-deg-s",
        "20",
        "--speed-share",
        "1",
        "--settle-s",
        "0.3",
    ]);
    command.args([
        "--needle-hold-s",
        "0.5",
        "--depths",
        "4",
        "--prefix",
        &prefix,
    ]);
    command
        .args(["--run-dir", &path(&d.join("calibrate"))])
        .args(extra);
    let began_s = wall_s();
    let mut calibrate = Proc::spawn(command, d, "calibrate");
    calibrate.wait_ok(Duration::from_secs(240));
    let calibrating = Calibrating {
        began_s,
        ended_s: wall_s(),
        steps_s: steps_window(&d.join("calibrate/steps.csv")),
    };
    integration_tests::assert_no_leftovers(&prefix);

    let prefix = integration_tests::unique_prefix("ros2-robot-run");
    let mut command = run_on_the_robot(network, &tracker, &config, &calibration, (d, &prefix));
    command.args(["--targets", &path(&robot.targets)]);
    command.args(extra);
    if let Some(ms) = given_delay_ms {
        command.args(["--tracking-delay-ms", ms]);
    }
    let mut run = Proc::spawn(command, d, "guidance");
    // Once the loop is up, the driver stalls for 0.6 s the next time the
    // loop moves it: the robot holds.
    run.wait_for_file(&d.join("run/ros-ready"), Duration::from_secs(120));
    std::fs::write(&robot.pause, "").unwrap();
    run.wait_ok(Duration::from_secs(240));
    integration_tests::assert_no_leftovers(&prefix);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("report.json")).unwrap()).unwrap();
    (report, calibration_against_truth(&calibration), calibrating)
}

/// When `guidance calibrate` ran (wall clock, s): the tracker's latency
/// it measured is the robot's then, not over the whole run; and when the
/// steps it measured the delay from arrived, first to last.
#[derive(Debug, Clone, Copy)]
struct Calibrating {
    began_s: f64,
    ended_s: f64,
    steps_s: Option<(f64, f64)>,
}

/// When the steps' marker samples (the calibration's `steps.csv`, stamped on
/// arrival by this host's monotonic clock) arrived, first and last, on the
/// wall clock the robot stamps with; none without a steps recording.
fn steps_window(steps: &Path) -> Option<(f64, f64)> {
    let (_, samples) = formats::feed::read_feed_file(steps).ok()?;
    let wall_minus_monotonic_ns = shared_types::clock::wall_minus_monotonic_ns();
    let wall_s = |t_ns: u64| (t_ns as i64 + wall_minus_monotonic_ns) as f64 * 1e-9;
    Some((wall_s(samples.first()?.t_ns), wall_s(samples.last()?.t_ns)))
}

fn wall_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// The calibration's exit angle and axis.
fn calibration_against_truth(file: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap()
}

/// Every reachable target converged, each within 0.5 mm of the robot's own
/// truth; the unreachable one refused; the driver's stall held the loop;
/// every reading and command accounted for.
fn check(
    d: &Path,
    report: &serde_json::Value,
    (calibration, calibrating): (&serde_json::Value, Calibrating),
    robot: &serde_json::Value,
) {
    // The robot's truth: exit angle 44°, its axis the scanner's z turned
    // by roll 4°, pitch −3°, yaw 12°.
    let truth = &robot["truth"];
    let exit = calibration["exit_angle_deg"].as_f64().unwrap();
    assert!(
        (exit - truth["exit_angle_deg"].as_f64().unwrap()).abs() < 0.5,
        "exit angle {exit}°"
    );
    let axis = |m: &serde_json::Value| [0, 1, 2].map(|i| m[i][2].as_f64().unwrap());
    let (a, b) = (
        axis(&calibration["scanner_from_robot"]),
        axis(&truth["scanner_from_robot"]),
    );
    let cos: f64 = (0..3).map(|i| a[i] * b[i]).sum();
    let axis_deg = cos.min(1.0).acos().to_degrees();
    assert!(axis_deg < 0.5, "axis {a:?} against {b:?}");
    eprintln!("calibration: exit angle {exit:.3}°, axis {axis_deg:.3}° from the truth");
    if !calibration["timing"].is_null() {
        check_the_timing(calibration, truth, calibrating);
    }

    for id in 1..=4 {
        let t = integration_tests::target(report, id);
        assert_eq!(t["converged"], true, "target {id}: {t}");
        let seen = &robot["targets"][id.to_string()];
        assert_eq!(
            seen["state"], "converged",
            "the robot saw target {id} as {seen}"
        );
        let error = seen["true_error_mm"].as_f64().unwrap();
        assert!(
            error <= 0.5,
            "target {id}: {error} mm from the robot's truth: {seen}"
        );
        // The ROS view shows it there too: joints, not motors.
        let shown = seen["shown_off_mm"].as_f64().unwrap();
        assert!(
            shown <= 0.3,
            "target {id}: /end_effector_pose {shown} mm from the robot's truth: {seen}"
        );
        eprintln!("target {id}: {error:.3} mm from the robot's truth, shown {shown:.3} mm from it");
    }
    let refused = integration_tests::target(report, 5);
    assert_eq!(
        (refused["reachable"].clone(), refused["converged"].clone()),
        (false.into(), false.into()),
        "{refused}"
    );

    let stats = |process: &str| -> serde_json::Value {
        serde_json::from_str(
            &std::fs::read_to_string(d.join(format!("run/{process}.stats.json"))).unwrap(),
        )
        .unwrap()
    };
    let controller = stats("controller");
    let spells = controller["extra"]["hold_spells"].as_array().unwrap();
    assert!(
        spells.iter().any(|s| s["reason"] == "encoders_stale"),
        "the driver's stall did not hold the loop: {spells:?}"
    );
    assert_eq!(robot["joint_state_pauses"], 1);
    // A pause is not a restart: the same writer went on.
    let host = &stats("ros-bridge")["extra"]["driver"]["host"];
    assert_eq!(
        host["driver_restarts"], 0,
        "a pause taken for a restart: {host}"
    );
    // And the ROS graph was told, by the bridge's /diagnostics.
    let told = robot["drives_told_stale"].as_array().unwrap();
    assert!(
        told.iter().any(|m| m
            .as_str()
            .is_some_and(|m| m.starts_with("stale: no encoder reading"))),
        "/diagnostics never said the drives were stale: {told:?}"
    );
    let driver = &stats("ros-bridge")["extra"]["driver"];
    let counts = &driver["counts"];
    let refused = integration_tests::sum_of(&counts["refused"]);
    assert_eq!(
        counts["received"].as_u64().unwrap(),
        counts["published"].as_u64().unwrap() + refused
    );
    assert_eq!(refused, 0, "{driver}");
    assert_eq!(
        counts["stamped_on_arrival"], 0,
        "one clock: every stamp believed: {driver}"
    );
    // Every setpoint the controller sent went through the drive host:
    // written, superseded, refused or lost, each counted.
    let host = &driver["host"]["setpoints"];
    let taken = ["processed", "superseded", "lost"]
        .iter()
        .map(|k| host[k].as_u64().unwrap())
        .sum::<u64>()
        + integration_tests::sum_of(&host["rejected"]);
    assert_eq!(taken, controller["published"].as_u64().unwrap(), "{driver}");
    assert!(counts["commands_sent"].as_u64().unwrap() >= host["processed"].as_u64().unwrap());
    assert!(robot["commands"].as_u64().unwrap() >= 1);
}

/// `guidance run --robot ros2` with the calibration the test made in `d`,
/// its tracker on the robot's host, its run under `dir`.
fn calibrated_run_on_the_robot(
    network: &OwnNetwork,
    d: &Path,
    (dir, prefix): (&Path, &str),
) -> std::process::Command {
    run_on_the_robot(
        network,
        &format!("igtl:127.0.0.1:{TRACKER_PORT}"),
        &d.join("robot.toml"),
        &d.join("calibration.json"),
        (dir, prefix),
    )
}

/// The robot served to the ROS graph (`--ros2 --ros2-control`, no targets
/// of its own) for `duration_s`, in `d`'s subdirectory `name`; 2 s after
/// it is ready the robot is told to act by `trigger`. The run's directory.
fn served_on_the_robot(
    network: &OwnNetwork,
    d: &Path,
    name: &str,
    trigger: &Path,
    duration_s: u32,
) -> PathBuf {
    let s = d.join(name);
    std::fs::create_dir_all(&s).unwrap();
    let prefix = integration_tests::unique_prefix(&format!("ros2-robot-{name}"));
    let mut command = calibrated_run_on_the_robot(network, d, (&s, &prefix));
    command.args(["--ros2", "--ros2-control", "--duration"]);
    command.arg(duration_s.to_string());
    let mut run = Proc::spawn(command, &s, "guidance");
    run.wait_for_file(&s.join("run/ros-ready"), Duration::from_secs(120));
    // The robot acts on it once DDS has matched the loop's bridge.
    std::fs::write(trigger, "").unwrap();
    run.wait_ok(Duration::from_secs(120));
    integration_tests::assert_no_leftovers(&prefix);
    s
}

/// The robot itself sends a target and, once it moves, STOP. The report of
/// that run.
fn stopped_from_the_ros_graph(network: &OwnNetwork, robot: &Robot, d: &Path) -> serde_json::Value {
    let s = served_on_the_robot(network, d, "served", &robot.stop, 12);
    serde_json::from_str(&std::fs::read_to_string(s.join("report.json")).unwrap()).unwrap()
}

/// The robot's driver restarts (a new DDS writer of its joint states), then
/// the robot sends a target. The run's directory.
fn restarted_under_the_ros_graph(network: &OwnNetwork, robot: &Robot, d: &Path) -> PathBuf {
    served_on_the_robot(network, d, "restarted", &robot.restart, 10)
}

/// The navigated run's sessions: the fault the robot's drives have, and
/// the acceptance client's session that meets it. Each mid-motion fault
/// strikes once the needle has gone 5 mm in (past START_UP's 0.5 mm steps,
/// after the retract a sideways motion begins with, and at speed: the
/// stall rule waits for a 2 mm gap, which a motor still gathering speed
/// opens slowly) and lasts 3 s, so the START_UP right after it is refused (13:
/// the self-test finds it) and the one after is answered; the motions
/// alternate between the suite's two targets, far apart.
///
/// A frozen encoder is named a stall: a ros2_control driver cannot say its
/// reading is stale, as the plant's drives flag a repeat, and a reading
/// that does not follow its command is to the readings alone a motor that
/// does not move (docs/reliability.md).
const NAVIGATED: [(Fault, &str); 8] = {
    const fn mid_motion(kind: &'static str) -> Fault {
        Fault {
            kind,
            joint: "insertion",
            lasts_s: Some(3.0),
            after: Some(5.0),
        }
    }
    [
        (
            Fault {
                kind: "encoder-freeze",
                joint: "insertion",
                lasts_s: None,
                after: None,
            },
            "start_up:13:insertion: stall: START_UP's self-test",
        ),
        (
            mid_motion("encoder-freeze"),
            "fault:stall:insertion:13:3:20:40:50",
        ),
        (
            mid_motion("encoder-loss"),
            "fault:encoder-loss:insertion:13:3",
        ),
        (mid_motion("stall"), "fault:stall:insertion:13:3:20:40:50"),
        (mid_motion("limit"), "fault:limit:insertion:13:3"),
        // The driver silent for a second mid-motion: stale drives, not a
        // fault; the motion holds, is told, and goes on.
        (
            Fault {
                lasts_s: Some(1.0),
                ..mid_motion("silent")
            },
            "stale:20:40:50",
        ),
        // Three STOPs at speed (the tip at 9 mm/s or more; it goes at about
        // 11 between them, each joint under its 20 mm/s or °/s limit),
        // between the suite's two targets.
        (CLEAR, "stops:3:20:40:50:0.9"),
        // EMERGENCY while the robot moves.
        (CLEAR, "7"),
    ]
};

/// No fault.
const CLEAR: Fault = Fault {
    kind: "clear",
    joint: "insertion",
    lasts_s: None,
    after: None,
};

/// The robot served to a navigation over OpenIGTLink (`--igtl
/// --igtl-control`, ProstateBRP's 2013 dialect, the Z-frame in front of the
/// needle), START_UP's self-test on, while its drives fail one way after
/// another: each of [`NAVIGATED`]'s sessions runs once its fault is armed,
/// and must pass. The run's directory.
fn navigated_on_the_robot(network: &OwnNetwork, robot: &Robot, d: &Path) -> PathBuf {
    let s = d.join("navigated");
    std::fs::create_dir_all(&s).unwrap();
    let config = s.join("robot.toml");
    std::fs::write(
        &config,
        format!("{ROBOT_TOML}{}", integration_tests::ZFRAME_IN_FRONT),
    )
    .unwrap();
    let prefix = integration_tests::unique_prefix("ros2-robot-navigated");
    let tracker = format!("igtl:127.0.0.1:{TRACKER_PORT}");
    let mut command = run_on_the_robot(
        network,
        &tracker,
        &config,
        &d.join("calibration.json"),
        (&s, &prefix),
    );
    command.args(["--igtl", "0", "--igtl-control", "--igtl-viewer-port", "0"]);
    command.args(["--brp-dialect", "2013", "--duration", "600"]);
    let mut run = Proc::spawn(command, &s, "guidance");
    let port = integration_tests::read_port_file(&s.join("run/igtl-port"), &run);
    for (k, (fault, session)) in NAVIGATED.iter().enumerate() {
        robot.arm(k + 1, fault);
        let mut client = network.command(integration_tests::pyigtl_python());
        client
            .arg(integration_tests::python_script("brp_acceptance.py"))
            .args([port.to_string(), session.to_string()]);
        let mut client = Proc::spawn(client, &s, &format!("session-{}", k + 1));
        let status = client.wait(Duration::from_secs(120));
        assert!(
            status.success(),
            "{session}: {}\n--- the robot:\n{}\n--- guidance:\n{}",
            client.log_text(),
            robot.proc.log_text(),
            run.log_text()
        );
    }
    run.interrupt_ok();
    integration_tests::assert_no_leftovers(&prefix);
    s
}

/// Each mid-motion fault on the ros2_control robot was detected by the
/// plant's rules, within their bound (every rule's time, at most 250 ms,
/// and a second for a busy machine), naming its joint, and held; the
/// EMERGENCY switched the drives off.
fn check_the_navigated_faults(navigated: &Path, seen: &serde_json::Value) {
    let stats = |process: &str| -> serde_json::Value {
        let file = navigated.join(format!("run/{process}.stats.json"));
        serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap()
    };
    let controller = stats("controller");
    let detected = controller["extra"]["faults"].as_array().unwrap();
    let struck = seen["faults"].as_array().unwrap();
    let armed = NAVIGATED.iter().filter(|(f, _)| f.kind != "clear").count();
    assert_eq!(struck.len(), armed, "{struck:?}");
    for fault in &struck[1..] {
        let struck_ns = fault["struck_ns"].as_u64().unwrap();
        if fault["kind"] == "silent" {
            check_the_stale_drives(&controller, struck_ns);
            continue;
        }
        let first = detected
            .iter()
            .filter(|d| d["detected_ns"].as_u64().unwrap() >= struck_ns)
            .min_by_key(|d| d["detected_ns"].as_u64().unwrap())
            .unwrap_or_else(|| panic!("{fault} never detected: {detected:?}"));
        let named = match fault["kind"].as_str() {
            Some("encoder-freeze") => "stall",
            kind => kind.unwrap(),
        };
        assert_eq!(
            (&first["kind"], &first["joint"]),
            (&named.into(), &fault["joint"]),
            "{first}"
        );
        let after_ms = (first["detected_ns"].as_u64().unwrap() - struck_ns) as f64 / 1e6;
        assert!(
            after_ms <= 1250.0,
            "{fault}: detected {after_ms:.1} ms after"
        );
        eprintln!(
            "{}: detected {after_ms:.1} ms after it struck",
            fault["kind"]
        );
    }
    assert_eq!(
        controller["extra"]["setpoints_while_faulted_not_held"], 0,
        "{}",
        controller["extra"]
    );
    let driver = &stats("ros-bridge")["extra"]["driver"];
    let host = &driver["host"];
    assert!(
        host["switched_off"].as_u64().unwrap() >= 1,
        "EMERGENCY did not switch the drives off: {host}"
    );
    // Each STOP at speed braked within v²/2a + 0.1 mm, by the robot's
    // truth, and nothing came back, by the drive host's records from the
    // driver's readings. The session's three STOPs each reached the drives
    // as a hold; those whose speed the readings told (a starved robot's may
    // not: its last reading too old) at 5 mm/s or more, and seen, are
    // judged, and one at least must be.
    let holds: Vec<&serde_json::Value> = driver["stops"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["status"] == "holding")
        .collect();
    assert!(holds.len() >= 3, "{}", driver["stops"]);
    // A STOP that a resumed motion followed before the next reading (the
    // navigation resumes as soon as it is told of the STOP) is not seen.
    let at_speed: Vec<&serde_json::Value> = holds
        .into_iter()
        .filter(|s| integration_tests::stops::fastest_motor(s).is_some_and(|v| v >= 5.0))
        .filter(|s| s["sights"].as_u64().is_some_and(|n| n > 0))
        .collect();
    assert!(
        !at_speed.is_empty(),
        "no STOP at speed: {}",
        driver["stops"]
    );
    let arrivals: Vec<Arrival> = seen["command_arrivals_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(Arrival::from_json)
        .collect();
    // The servo's hardest braking, as the robot's configuration gives it.
    let servo = robot_model::RobotConfig::from_toml_str(ROBOT_TOML)
        .unwrap()
        .servo;
    let decel = [
        servo.max_decel_mm_s2,
        servo.max_decel_deg_s2,
        servo.max_decel_mm_s2,
    ];
    let mut judged = 0;
    for stop in at_speed {
        let back = stop["motor_back"].as_array().unwrap();
        for (j, b) in back.iter().enumerate() {
            assert!(
                b.as_f64().unwrap() <= 1e-3,
                "a STOP on the ros2_control robot: joint {j} came back: {stop}"
            );
        }
        // The record starts as the bridge wrote the hold, and the robot
        // notes each command's write time (its DDS stamp) on the same clock,
        // matched to a few µs: the hold is the command written nearest it.
        // The robot took it then, or where its loop had stepped its motors
        // to if DDS handed it over later, knowing its motors' true speed
        // and place; the braking distance is reckoned from that speed, as
        // the plant's truth reckons its own, with the transit allowed.
        let written_s = stop["at_s"].as_f64().unwrap();
        let Some((k, _)) = arrivals
            .iter()
            .enumerate()
            .map(|(k, a)| (k, (a.written_s - written_s).abs()))
            .filter(|(_, off)| *off < 2e-3)
            .min_by(|a, b| a.1.total_cmp(&b.1))
        else {
            panic!("the robot never took the hold: {stop}");
        };
        let hold = &arrivals[k];
        // At rest: the next command after the ramp to rest (done within
        // 0.1 s) comes 0.3 s or more after the hold, ten lags or more.
        let next = arrivals[k..]
            .iter()
            .find(|a| a.taken_s > hold.taken_s + 0.1);
        let Some(rest) = next.filter(|a| a.taken_s >= hold.taken_s + 0.3) else {
            eprintln!("a STOP resumed before its motors came to rest: {stop}");
            continue;
        };
        let transit_s = (hold.taken_s - written_s).max(0.0);
        for j in 0..3 {
            let v = hold.motor_speed[j];
            let bound = v * v / (2.0 * decel[j]) + 0.1 + v.abs() * transit_s;
            let travel = (rest.motors[j] - hold.motors[j]) * v.signum();
            eprintln!(
                "a STOP on the ros2_control robot, joint {j}: at {v:.2} mm/s, travelled {travel:.3} \
                 mm of a bound {bound:.3} (the driver's readings: {:.3} mm), the hold {:.1} ms in transit",
                stop["motor_travel"][j].as_f64().unwrap(),
                transit_s * 1e3
            );
            assert!(
                travel <= bound,
                "a STOP on the ros2_control robot, joint {j}: at {v:.2} mm/s it travelled \
                 {travel:.3} mm, past v²/2a + 0.1 mm and the transit ({bound:.3} mm); the \
                 commands about it (s after the hold was written: taken, written; motor, \
                 command): {:?}; {stop}",
                arrivals[k.saturating_sub(4)..(k + 3).min(arrivals.len())]
                    .iter()
                    .map(|a| (
                        a.taken_s - written_s,
                        a.written_s - written_s,
                        a.motors[j],
                        a.command[j]
                    ))
                    .collect::<Vec<_>>()
            );
        }
        judged += 1;
    }
    assert!(judged > 0, "no STOP came to rest before the next motion");
}

/// A command as the robot took it: when (monotonic s), its motors' true
/// speed (mm/s, °/s, mm/s) and place (mm, °, mm) then, in the loop's
/// joints' order, the command, and when it was written.
struct Arrival {
    taken_s: f64,
    motor_speed: [f64; 3],
    motors: [f64; 3],
    command: [f64; 3],
    written_s: f64,
}

impl Arrival {
    fn from_json(a: &serde_json::Value) -> Self {
        let at = |k: usize| a[k].as_f64().unwrap();
        Self {
            taken_s: at(0),
            motor_speed: std::array::from_fn(|j| at(1 + j)),
            motors: std::array::from_fn(|j| at(4 + j)),
            command: std::array::from_fn(|j| at(7 + j)),
            written_s: at(10),
        }
    }
}

/// The driver's silence from `struck_ns` held the loop (a hold for stale
/// encoders, of at least the 250 ms after which the navigation is told)
/// and was not taken for a fault.
fn check_the_stale_drives(controller: &serde_json::Value, struck_ns: u64) {
    let extra = &controller["extra"];
    let spells = extra["hold_spells"].as_array().unwrap();
    let held = spells
        .iter()
        .find(|s| s["reason"] == "encoders_stale" && s["began_ns"].as_u64().unwrap() >= struck_ns)
        .unwrap_or_else(|| panic!("the silent driver did not hold the loop: {spells:?}"));
    assert!(
        held["held_ms"].as_f64().is_some_and(|ms| ms >= 250.0),
        "{held}"
    );
    // The sessions after it (STOPs, EMERGENCY) have no fault either.
    let faults = extra["faults"].as_array().unwrap();
    let taken: Vec<_> = faults
        .iter()
        .filter(|d| d["detected_ns"].as_u64().unwrap() >= struck_ns)
        .collect();
    assert!(
        taken.is_empty(),
        "stale drives taken for a fault: {taken:?}"
    );
    eprintln!("silent driver: held {} ms", held["held_ms"]);
}

/// A rigid transform from the rows of a JSON matrix.
fn rigid(rows: &serde_json::Value) -> nalgebra::Matrix4<f64> {
    nalgebra::Matrix4::from_fn(|r, c| rows[r][c].as_f64().unwrap())
}

/// How far the calibrated joints stand from the robot's own (mm along the
/// axis, ° about it): tracking cannot tell a translation offset from the
/// robot's base standing further along its axis, nor a rotation offset
/// from its markers turned, so a calibration takes some of each drive's
/// offset into its frames. Where `S` is scanner_from_robot and `M`
/// robot_from_marker_home, `S_c T(t_c) R(θ_c) M_c = S T(t) R(θ) M` at
/// every pose, so `S⁻¹ S_c` and `M M_c⁻¹` are screws about the axis, and
/// the calibrated joints are the true ones plus the second less the first.
fn calibration_gauge(calibration: &serde_json::Value, truth: &serde_json::Value) -> [f64; 2] {
    let screw = |m: nalgebra::Matrix4<f64>| [m[(2, 3)], m[(1, 0)].atan2(m[(0, 0)]).to_degrees()];
    let s = screw(
        rigid(&truth["scanner_from_robot"]).try_inverse().unwrap()
            * rigid(&calibration["scanner_from_robot"]),
    );
    let m = screw(
        rigid(&truth["robot_from_marker_home"])
            * rigid(&calibration["robot_from_marker_home"])
                .try_inverse()
                .unwrap(),
    );
    [m[0] - s[0], m[1] - s[1]]
}

/// What the calibration's frames take of the insertion (mm), in the middle
/// of the calibration's steps: the insertion the registration measures
/// (the true tip, in the calibrated robot frame, along the calibrated
/// needle from the calibrated exit point) less the true one. The needle's
/// fit at home shares the frames' freedom along the axis.
fn insertion_gauge(
    calibration: &serde_json::Value,
    truth: &serde_json::Value,
    [gauge_mm, gauge_deg]: [f64; 2],
) -> f64 {
    let config = robot_model::RobotConfig::from_toml_str(ROBOT_TOML).unwrap();
    let workspace = *config.robot().unwrap().workspace();
    let middle = |r: robot_model::JointRange| (r.lo() + r.hi()) / 2.0;
    let q = robot_model::Joints {
        translation_mm: middle(workspace.translation_mm),
        rotation_rad: middle(workspace.rotation_rad),
        insertion_mm: middle(workspace.insertion_mm),
    };
    let angle = |v: &serde_json::Value| {
        robot_model::ExitAngle::from_degrees(v["exit_angle_deg"].as_f64().unwrap()).unwrap()
    };
    let tip = robot_model::forward(&q, angle(truth));
    let tip_scanner = rigid(&truth["scanner_from_robot"]) * tip.to_homogeneous();
    let tip_c = rigid(&calibration["scanner_from_robot"])
        .try_inverse()
        .unwrap()
        * tip_scanner;
    let (t_c, theta_c) = (
        q.translation_mm + gauge_mm,
        q.rotation_rad + gauge_deg.to_radians(),
    );
    let a_c = angle(calibration).radians();
    let needle = nalgebra::Vector3::new(
        -a_c.sin() * theta_c.cos(),
        -a_c.sin() * theta_c.sin(),
        a_c.cos(),
    );
    let from_exit = nalgebra::Vector3::new(tip_c.x, tip_c.y, tip_c.z - t_c);
    from_exit.dot(&needle) - q.insertion_mm
}

/// The calibration's steps measured the tracker's delay within 5 ms of the
/// robot's true latency while it calibrated (its 150 ms and its server's
/// queue, as it sent them: a busy machine's lengthens it), and each
/// drive's transmission: scale within 0.5 %, offset within 0.1 mm (0.1°)
/// of the truth in the calibration's frames, backlash within 0.05 mm
/// (0.05°).
fn check_the_timing(
    calibration: &serde_json::Value,
    truth: &serde_json::Value,
    calibrating: Calibrating,
) {
    let timing = &calibration["timing"];
    let gauge = calibration_gauge(calibration, truth);
    let insertion_taken = insertion_gauge(calibration, truth, gauge);
    eprintln!(
        "timing: the calibration's frames take {:+.3} mm of translation, {:+.3}° of rotation and {insertion_taken:+.3} mm of insertion",
        gauge[0], gauge[1]
    );
    let delay = timing["delay_ms"].as_f64().unwrap();
    // The frames the robot sent (acquired, ms late), and of them those
    // that arrived while the steps were recorded: the delay is measured
    // from those, and a busy machine's lateness changes from one phase of
    // the calibration to the next.
    let sent: Vec<(f64, f64)> = truth["latency_sent"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| (f[0].as_f64().unwrap(), f[1].as_f64().unwrap()))
        .filter(|(acquired_s, _)| (calibrating.began_s..=calibrating.ended_s).contains(acquired_s))
        .collect();
    let (first_s, last_s) = calibrating.steps_s.expect("the calibration's steps.csv");
    let stepping: Vec<f64> = sent
        .iter()
        .filter(|(acquired_s, late_ms)| (first_s..=last_s).contains(&(acquired_s + late_ms * 1e-3)))
        .map(|(_, late_ms)| *late_ms)
        .collect();
    assert!(
        !stepping.is_empty(),
        "the tracker sent nothing while the steps were recorded"
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let median = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let latency = mean(&stepping);
    let whole: Vec<f64> = sent.iter().map(|(_, late)| *late).collect();
    let seen = format!(
        "the robot's {latency:.1} ms while stepping (median {:.1}, {} frames); {:.1} ms over the whole calibration (median {:.1}, {} frames)",
        median(&stepping),
        stepping.len(),
        mean(&whole),
        median(&whole),
        whole.len()
    );
    assert!(
        (delay - latency).abs() <= 5.0,
        "delay {delay} ms against {seen}: {timing}"
    );
    eprintln!(
        "timing: delay {delay:.1} ms against {seen} ({} ms before its server's queue)",
        truth["latency_ms"]
    );
    let measured = timing["transmissions"].as_array().unwrap();
    for joint in ["translation", "rotation", "insertion"] {
        let t = measured
            .iter()
            .find(|t| t["joint"] == joint)
            .unwrap_or_else(|| panic!("no {joint} transmission: {timing}"));
        let true_t = &truth["transmissions"][joint];
        let taken = match joint {
            "translation" => gauge[0],
            "rotation" => gauge[1],
            _ => insertion_taken,
        };
        let of = |key: &str| true_t[key].as_f64().unwrap();
        integration_tests::assert_transmission_near(
            t,
            [of("scale"), of("offset") + taken, of("backlash")],
        );
    }
}

/// A driver that restarted is told from one that paused: detected,
/// counted, a fault to the navigation, and no command reaches it after.
fn check_the_restart(restarted: &Path, seen: &serde_json::Value) {
    let stats = |process: &str| -> serde_json::Value {
        let file = restarted.join(format!("run/{process}.stats.json"));
        serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap()
    };
    let host = &stats("ros-bridge")["extra"]["driver"]["host"];
    assert_eq!(host["driver_restarts"], 1, "{host}");
    let faults = &stats("controller")["extra"]["faults"];
    assert!(
        faults
            .as_array()
            .unwrap()
            .iter()
            .any(|f| f["kind"] == "restarted"),
        "the controller was not told of the restart: {faults}"
    );
    let restart = &seen["restart"];
    assert_eq!(restart["target_sent"], true, "{restart}");
    assert_eq!(restart["commands_after"], 0, "{restart}");
    assert!(
        restart["moved_after"].as_f64().unwrap() <= 1e-6,
        "moved after its restart: {restart}"
    );
    eprintln!("restart: {restart}; the host: {host}");
}

#[test]
fn a_ros2_control_robot_is_calibrated_and_brought_onto_every_reachable_target() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let network = OwnNetwork::new(d);
    let robot = Robot::start(&network, d, false);
    let (report, calibration, calibrating) =
        calibrate_and_run(&network, &robot, d, "127.0.0.1", (&[], None));
    let served = stopped_from_the_ros_graph(&network, &robot, d);
    let restarted = restarted_under_the_ros_graph(&network, &robot, d);
    let navigated = navigated_on_the_robot(&network, &robot, d);
    let seen = robot.finish(d);
    check(d, &report, (&calibration, calibrating), &seen);
    check_the_restart(&restarted, &seen);
    check_the_navigated_faults(&navigated, &seen);
    // STOP mid-motion: the robot had moved, came to rest, and moved no
    // more; the target it was sent to did not converge.
    let stop = &seen["stop"];
    assert_eq!(stop["state"], "settled", "{stop}");
    assert!(stop["moved_before"].as_f64().unwrap() > 0.002, "{stop}");
    assert!(
        stop["moved_after_rest"].as_f64().unwrap() < 1e-5,
        "moved after STOP: {stop}"
    );
    eprintln!("STOP: {stop}");
    let targets = served["targets"].as_array().unwrap();
    assert_eq!(targets.len(), 1, "{targets:?}");
    assert_eq!(targets[0]["converged"], false, "{targets:?}");
}

#[test]
fn the_same_robot_on_another_host() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (bridge, robot_host) = OwnNetwork::pair(d);
    let robot = Robot::start(&robot_host, d, true);
    let (report, calibration, calibrating) = calibrate_and_run(
        &bridge,
        &robot,
        d,
        "10.77.0.2",
        (&["--ros2-network"], Some("150")),
    );
    let seen = robot.finish(d);
    check(d, &report, (&calibration, calibrating), &seen);
}

#[test]
fn a_real_robots_tracking_delay_is_measured_or_given_never_both_and_never_missing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let config = d.join("robot.toml");
    std::fs::write(&config, ROBOT_TOML).unwrap();
    let out = d.join("out.json");
    // `guidance SUBCOMMAND --robot ros2 … FLAGS` fails, saying `expected`.
    let refused = |subcommand: &str, flags: &[&str], expected: &str| {
        let mut command = integration_tests::bin("guidance");
        command.args([
            subcommand,
            "--robot",
            "ros2",
            "--tracker",
            "igtl:127.0.0.1:9",
        ]);
        command.arg("--config").arg(&config).args(flags);
        let run = command.output().unwrap();
        let err = integration_tests::stderr(&run);
        assert!(
            !run.status.success() && err.contains(expected),
            "{subcommand} {flags:?}: {err}"
        );
    };
    let out_flag = ["--out", out.to_str().unwrap()];
    refused(
        "calibrate",
        &[&out_flag[..], &["--tracking-delay-ms", "150"]].concat(),
        "--tracking-delay-ms 150: the steps measure the tracker's delay; give it only with --steps-s 0",
    );
    refused(
        "calibrate",
        &[&out_flag[..], &["--steps-s", "0"]].concat(),
        "--steps-s 0 measures no delay: give the tracker's with --tracking-delay-ms",
    );
    // A calibration without a measured timing (the simulated robot's, as
    // `registration calibrate` writes it) needs the delay said.
    let calibration = integration_tests::calibrate_default_robot(d);
    refused(
        "run",
        &["--calibration", calibration.to_str().unwrap()],
        "its calibration has none measured",
    );
    assert!(!out.exists());
}
