//! STOP in simulated time: the controller's fused servo on the plant's
//! drives (first-order motors, backlash, lagging joints), tracking that sees
//! the true joints at 100 Hz, and a STOP at a chosen moment of a motion.
//! What the plant's truth says of it: how fast each motor was going, how far
//! it went on, and the most it came back. Deterministic, so a grid of
//! moments shows the braking bound where a run of the processes shows one.

use controller::servo::{Controller, Options, TargetSpec, TrackedPose};
use controller::tracking::Measured;
use robot_model::{Joints, RobotConfig};
use shared_types::wire::JointState;
use tracker_feed::plant::Drives;
use tracker_feed::stops::{StopRecord, StopWatch};

const MS: u64 = 1_000_000;

fn shown(v: [f64; 3]) -> [f64; 3] {
    [v[0], v[1].to_degrees(), v[2]]
}

/// Moves from home toward `goal` and STOPs `stop_after_ms` after the first
/// setpoint that moves; the plant's record of it (the same `StopWatch` the
/// simulated plant keeps), or `None` if the target converged first.
pub fn stop_during_motion(
    config: &RobotConfig,
    goal: Joints,
    stop_after_ms: u64,
) -> Option<StopRecord> {
    let robot = config.robot().expect("the default robot");
    let mut drives = Drives::new(config.plant);
    let mut controller = Controller::new(robot, config.servo, Options::default(), []);
    let tip = robot.tip(&goal);
    controller.replace_targets(TargetSpec {
        id: 1,
        robot_mm: tip,
        scanner_mm: tip,
    });
    let mut moving_since = None;
    let mut watch = StopWatch::new([
        config.servo.max_decel_mm_s2,
        config.servo.max_decel_deg_s2,
        config.servo.max_decel_mm_s2,
    ]);
    let joints = |d: &Drives| {
        let a = d.actual();
        [
            a.translation_mm,
            a.rotation_rad.to_degrees(),
            a.insertion_mm,
        ]
    };
    for i in 1..=4000u64 {
        let now = i * MS;
        drives.step(1e-3);
        let e = drives.encoders();
        let mut reading =
            JointState::new(i, now, [e.translation_mm, e.rotation_rad, e.insertion_mm]);
        reading.drive_flags = JointState::DRIVEN;
        controller
            .on_joint_state_wire(&reading, now)
            .expect("in order");
        if i % 10 == 0 {
            let a = drives.actual();
            let pose = TrackedPose {
                stamp_ns: now,
                measured: Measured {
                    translation_mm: a.translation_mm,
                    rotation_rad: a.rotation_rad,
                    insertion_mm: Some(a.insertion_mm),
                },
            };
            controller.on_pose(&pose, now).expect("a matched pose");
        }
        let due = moving_since.is_some_and(|t| now == t + stop_after_ms * MS);
        let command = if due {
            watch.hold_arrived(
                "holding",
                now as f64 / 1e9,
                shown(drives.motors()),
                shown(drives.motor_speed()),
                joints(&drives),
            );
            controller.stop(false, now)
        } else {
            controller.step(now)
        };
        if let Some(c) = command {
            if moving_since.is_none() && watch.count() == 0 {
                moving_since = Some(now);
            }
            drives.command(&c.joints);
        }
        watch.see(shown(drives.motors()), joints(&drives));
        if watch.count() == 0 && controller.done() {
            return None;
        }
    }
    watch.records().first().copied()
}

/// One of the plant's stop records keeps the braking bound and never turns back.
pub fn check_stop_record(what: &str, stop: &serde_json::Value) {
    let triple = |key: &str| -> Vec<f64> {
        stop[key]
            .as_array()
            .unwrap_or_else(|| panic!("{what}: no {key} in {stop}"))
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let (braking, travel) = (triple("braking"), triple("motor_travel"));
    let (motor_back, joint_back) = (triple("motor_back"), triple("joint_back"));
    for j in 0..3 {
        assert!(
            travel[j] <= braking[j] + 0.1,
            "{what}: joint {j} travelled {} after the hold, braking distance {}: {stop}",
            travel[j],
            braking[j]
        );
        assert!(
            motor_back[j] <= 1e-3 && joint_back[j] <= 1e-3,
            "{what}: joint {j} came back after the hold: {stop}"
        );
    }
}
