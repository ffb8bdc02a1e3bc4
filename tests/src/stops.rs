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

const MS: u64 = 1_000_000;

/// One STOP, by the plant's truth. Triples are translation (mm), rotation
/// (°), insertion (mm), and their speeds per second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopTruth {
    /// The motors' speed as the STOP came.
    pub speed: [f64; 3],
    /// `v² / 2a` at the servo's hardest braking.
    pub braking: [f64; 3],
    /// How far each motor went on.
    pub travel: [f64; 3],
    /// The most each motor came back from the furthest it went.
    pub back: [f64; 3],
}

fn shown(v: [f64; 3]) -> [f64; 3] {
    [v[0], v[1].to_degrees(), v[2]]
}

/// Moves from home toward `goal` and STOPs `stop_after_ms` after the first
/// setpoint that moves; `None` if the target converged first.
pub fn stop_during_motion(
    config: &RobotConfig,
    goal: Joints,
    stop_after_ms: u64,
) -> Option<StopTruth> {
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
    let mut truth: Option<(StopTruth, [f64; 3], [f64; 3])> = None;
    let mut peak = [0.0f64; 3];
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
            let speed = shown(drives.motor_speed());
            let decel = [
                config.servo.max_decel_mm_s2,
                config.servo.max_decel_deg_s2,
                config.servo.max_decel_mm_s2,
            ];
            let braking = std::array::from_fn(|j| speed[j] * speed[j] / (2.0 * decel[j]));
            let at = shown(drives.motors());
            let direction = speed.map(f64::signum);
            truth = Some((
                StopTruth {
                    speed,
                    braking,
                    travel: [0.0; 3],
                    back: [0.0; 3],
                },
                at,
                direction,
            ));
            controller.stop(false, now)
        } else {
            controller.step(now)
        };
        if let Some(c) = command {
            if moving_since.is_none() && truth.is_none() {
                moving_since = Some(now);
            }
            drives.command(&c.joints);
        }
        if let Some((t, at, direction)) = truth.as_mut() {
            let m = shown(drives.motors());
            for j in 0..3 {
                let d = if direction[j] == 0.0 {
                    1.0
                } else {
                    direction[j]
                };
                let gone = (m[j] - at[j]) * d;
                t.travel[j] = t.travel[j].max(gone.abs());
                peak[j] = peak[j].max(gone);
                t.back[j] = t.back[j].max(peak[j] - gone);
            }
        }
        if truth.is_none() && controller.done() {
            return None;
        }
    }
    truth.map(|(t, _, _)| t)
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
