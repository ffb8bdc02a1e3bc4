//! STOP and EMERGENCY from the navigation, and encoders that restart, on an
//! ideal robot: encoders that follow each command at once and tracking that
//! sees the joints exactly, off the encoders by a fixed bias (and a scale,
//! for the approach with a calibrated transmission: `approach_tests`).

use super::*;
use crate::tracking::Measured;
use robot_model::RobotConfig;

pub(super) const MS: u64 = 1_000_000;

pub(super) struct Ideal {
    pub(super) controller: Controller,
    /// Where the motors are (the last command).
    joints: [f64; 3],
    /// What the encoders last read.
    read: [f64; 3],
    /// The joints less the encoders, at an encoder reading of 0.
    pub(super) bias: [f64; 3],
    /// Joint travel per encoder unit.
    pub(super) scale: [f64; 3],
    pub(super) now_ns: u64,
    sent: Vec<Command>,
    /// A joint whose encoder reads this whatever its motor does.
    pub(super) frozen: Option<(usize, f64)>,
    /// What the readings' `drive_flags` say of the drives.
    pub(super) reading_flags: u32,
}

impl Ideal {
    pub(super) fn new() -> Self {
        Self::with_options(Options::default())
    }

    pub(super) fn with_options(options: Options) -> Self {
        let config = RobotConfig::default();
        let robot = config.robot().unwrap();
        let start = Joints {
            translation_mm: 10.0,
            rotation_rad: 0.0,
            insertion_mm: 40.0,
        };
        Self {
            controller: Controller::new(robot, config.servo, options, []),
            joints: start.to_array(),
            read: start.to_array(),
            bias: [0.0; 3],
            scale: [1.0; 3],
            now_ns: 0,
            sent: Vec::new(),
            frozen: None,
            reading_flags: shared_types::wire::JointState::DRIVEN,
        }
    }

    /// `ms` of 1 kHz encoders and 100 Hz tracking; returns the setpoints sent.
    pub(super) fn run(&mut self, ms: u64) -> Vec<Command> {
        let mut sent = Vec::new();
        for _ in 0..ms {
            self.now_ns += MS;
            let now = self.now_ns;
            // On the wire, as a driver sends it: the fault checks see it.
            let mut read = self.joints;
            if let Some((j, v)) = self.frozen {
                read[j] = v;
            }
            let mut reading = shared_types::wire::JointState::new(now / MS, now, read);
            reading.drive_flags = self.reading_flags;
            self.controller.on_joint_state_wire(&reading, now).unwrap();
            self.read = read;
            if now % (10 * MS) == 0 {
                let pose = TrackedPose {
                    stamp_ns: now,
                    measured: Measured {
                        translation_mm: self.joint(0),
                        rotation_rad: self.joint(1),
                        insertion_mm: Some(self.joint(2)),
                    },
                };
                self.controller.on_pose(&pose, now).unwrap();
            }
            if let Some(c) = self.controller.step(now) {
                self.joints = c.joints.to_array();
                sent.push(c);
            }
        }
        self.sent.extend(sent.iter().copied());
        sent
    }

    /// Where joint `j` truly is.
    pub(super) fn joint(&self, j: usize) -> f64 {
        self.scale[j] * self.joints[j] + self.bias[j]
    }

    /// Where the motors are.
    pub(super) fn motors(&self) -> [f64; 3] {
        self.joints
    }

    pub(super) fn target(&self, id: u32, q: Joints) -> TargetSpec {
        let robot_mm = self.controller.robot.tip(&q);
        TargetSpec {
            id,
            robot_mm,
            scanner_mm: robot_mm,
        }
    }
}

pub(super) fn far() -> Joints {
    Joints {
        translation_mm: 35.0,
        rotation_rad: 0.2,
        insertion_mm: 75.0,
    }
}

#[test]
fn stop_mid_motion_brakes_to_rest_within_the_braking_distance_and_never_turns_back() {
    let mut r = Ideal::new();
    let t = r.target(1, far());
    r.controller.replace_targets(t);
    // Until the translation moves at speed (well before it brakes).
    let mut waited = 0;
    while r.controller.command_speed[0] < 100.0 {
        r.run(1);
        waited += 1;
        assert!(waited < 2000, "the target never got up to speed");
    }
    r.run(5);
    let at_stop = r.read;
    let speed = r.controller.command_speed;
    let hold = r.controller.stop(false, r.now_ns).expect("a hold");
    assert_eq!(hold.status, SetpointStatus::Holding);
    let cfg = ServoConfig::default();
    let decel = [
        cfg.max_decel_mm_s2,
        cfg.max_decel_deg_s2.to_radians(),
        cfg.max_decel_mm_s2,
    ];
    let ramp = r.run(2000);
    assert!(!ramp.is_empty(), "the ramp to rest");
    assert!(ramp.iter().all(|c| c.status == SetpointStatus::Holding));
    for j in 0..3 {
        let braking = speed[j] * speed[j] / (2.0 * decel[j]);
        let mut last = at_stop[j];
        for c in &ramp {
            let q = c.joints.to_array()[j];
            assert!(
                (q - last) * speed[j].signum() >= -1e-12,
                "joint {j} turned back"
            );
            last = q;
        }
        // The ideal robot's encoders read each command at once: the motors
        // were a step's travel past the reading when it stopped.
        let travel = (last - at_stop[j]).abs();
        assert!(
            travel <= braking + speed[j].abs() * 0.001 + 1e-9,
            "joint {j}: {travel} beyond braking {braking}"
        );
    }
    assert!(r.run(2000).is_empty(), "no setpoint once at rest");
    let result = r.controller.results().last().unwrap();
    assert_eq!(result.id, 1);
    assert!(!result.converged);
    assert_eq!(result.note.as_deref(), Some("stopped by the navigation"));
    // A new target moves again, and converges.
    let t = r.target(2, far());
    r.controller.replace_targets(t);
    r.run(5000);
    let result = r.controller.results().last().unwrap();
    assert_eq!((result.id, result.converged), (2, true), "{result:?}");
}

#[test]
fn emergency_switches_the_drives_off_until_they_are_on_again() {
    let mut r = Ideal::new();
    let t = r.target(1, far());
    r.controller.replace_targets(t);
    r.run(300);
    let off = r.controller.stop(true, r.now_ns).expect("drives off");
    assert_eq!(off.status, SetpointStatus::DrivesOff);
    assert!(r.controller.drives_off());
    // A target given with the drives off is not moved to.
    let t = r.target(2, far());
    r.controller.add_target(t);
    assert!(r.run(2000).is_empty(), "no setpoint with the drives off");
    let on = r.controller.start_up(7, r.now_ns).expect("drives on");
    assert_eq!(on.status, SetpointStatus::DrivesOn);
    assert_eq!(on.joints.to_array(), r.read);
    r.joints = on.joints.to_array();
    // Answered once the self-test's steps have been followed.
    r.run(100);
    let news = r.controller.take_drive_news();
    assert_eq!(news.len(), 1);
    assert_eq!(
        (news[0].answers, news[0].state),
        (Some(7), shared_types::wire::DriveState::Ready)
    );
    // Another START_UP tests the drives again, and is answered after it.
    let again = r.controller.start_up(8, r.now_ns).expect("the self-test");
    assert_eq!(again.status, SetpointStatus::DrivesOn);
    r.run(100);
    let news = r.controller.take_drive_news();
    assert_eq!(
        (news[0].answers, news[0].state),
        (Some(8), shared_types::wire::DriveState::Ready)
    );
    // The target queued while off is taken now.
    r.run(5000);
    let result = r.controller.results().last().unwrap();
    assert_eq!((result.id, result.converged), (2, true), "{result:?}");
}

#[test]
fn a_replaced_target_ends_with_its_note_and_the_queue_is_dropped() {
    let mut r = Ideal::new();
    let (a, b, c) = (r.target(1, far()), r.target(2, far()), r.target(3, far()));
    r.controller.add_target(a);
    r.controller.add_target(b);
    r.controller.label_target(2, "apex-left");
    r.run(200);
    r.controller.replace_targets(c);
    r.run(5000);
    let results = r.controller.results();
    let ids: Vec<u32> = results.iter().map(|r| r.id).collect();
    assert_eq!(ids, vec![1, 2, 3]);
    assert_eq!(
        results[1].note.as_deref(),
        Some("replaced by the navigation")
    );
    assert_eq!(results[1].label.as_deref(), Some("apex-left"));
    assert!(results[2].converged);
}

#[test]
fn new_encoders_start_the_target_in_hand_again_where_they_put_the_motors() {
    let mut r = Ideal::new();
    assert!(
        !r.controller.encoders_restarted(),
        "nothing read yet: nothing to drop"
    );
    let t = r.target(1, far());
    r.controller.replace_targets(t);
    assert!(!r.run(300).is_empty(), "the target started");
    // The feed restarted: a robot whose motors are elsewhere, off its joints
    // by a bias of its own.
    r.joints = [20.0, -0.1, 50.0];
    r.bias = [0.4, 0.005, -0.3];
    assert!(r.controller.encoders_restarted());
    assert!(
        r.controller.results().is_empty(),
        "the target is not ended: it starts again"
    );
    assert_eq!(r.controller.bias(), [None; 3], "the old biases are dropped");
    // The bias is measured where the new encoders are before anything moves:
    // a pose needs the drives still over `settle_s` (100 ms) of readings.
    assert!(
        r.run(90).is_empty(),
        "nothing sent before the bias is known"
    );
    let sent = r.run(200);
    let first = sent.first().expect("the target started again");
    let from = [20.0, -0.1, 50.0];
    let moved = first
        .joints
        .to_array()
        .iter()
        .zip(from)
        .map(|(c, f)| (c - f).abs())
        .fold(0.0, f64::max);
    assert!(
        moved < 1.0,
        "slewed from where the new motors are: {first:?}"
    );
    for (measured, truth) in r.controller.bias().iter().zip(r.bias) {
        assert!((measured.unwrap() - truth).abs() < 1e-9, "{measured:?}");
    }
    r.run(5000);
    let results = r.controller.results();
    assert_eq!(results.len(), 1, "{results:?}");
    assert_eq!((results[0].id, results[0].converged), (1, true));
}

#[test]
fn a_start_up_before_the_drives_have_reported_is_answered_by_their_first_reading() {
    use shared_types::wire::DriveState;
    let mut r = Ideal::new();
    assert!(r.controller.start_up(3, 0).is_none());
    assert!(r.controller.take_drive_news().is_empty(), "no answer yet");
    r.run(100);
    let news = r.controller.take_drive_news();
    assert_eq!(news.len(), 1);
    assert_eq!(
        (news[0].answers, news[0].state),
        (Some(3), DriveState::Ready)
    );
    // Drives that never report: not ready once the loss bound has passed.
    let mut silent = Ideal::new();
    assert!(silent.controller.start_up(4, 0).is_none());
    assert!(silent.controller.step(200 * MS).is_none());
    assert!(
        silent.controller.take_drive_news().is_empty(),
        "still waiting"
    );
    silent.controller.step(300 * MS);
    let news = silent.controller.take_drive_news();
    assert_eq!(
        (news[0].answers, news[0].state),
        (Some(4), DriveState::NotReady)
    );
    assert!(
        news[0]
            .to_wire(0)
            .text()
            .contains("no reading from the drives")
    );
}

#[test]
fn an_insert_only_target_moves_the_insertion_alone_and_holds_the_rest_where_it_found_them() {
    let mut r = Ideal::new();
    let start = r.motors();
    // A target that would need every joint to move.
    let t = r.target(7, far());
    r.controller.insert_only(7);
    r.controller.add_target(t);
    let sent = r.run(3000);
    assert!(!sent.is_empty());
    for c in &sent {
        assert_eq!(c.joints.translation_mm, start[0], "{c:?}");
        assert_eq!(c.joints.rotation_rad, start[1], "{c:?}");
    }
    assert!(
        (r.motors()[2] - far().insertion_mm).abs() < 0.5,
        "the insertion went to the target's: {:?}",
        r.motors()
    );
    // Its tip cannot reach the target without the other joints, so it
    // waits there; another target, not so marked, moves every joint.
    let t = r.target(8, far());
    r.controller.replace_targets(t);
    r.run(3000);
    assert!(
        (r.motors()[0] - far().translation_mm).abs() < 0.5,
        "{:?}",
        r.motors()
    );
}

/// A STOP's translation `travel` (mm) from `speed` (mm/s) within its
/// `braking` distance plus 0.1 mm.
fn assert_braked_within(travel: f64, speed: f64, braking: f64) {
    assert!(
        travel <= braking + 0.1,
        "translation went {travel:.3} mm on after the STOP at {speed:.1} mm/s, \
         braking {braking:.3}"
    );
}

/// The default robot's controller with `servo`, its target [`far`], on a
/// drive of 20 ms lag at rest at the ideal robot's start.
fn lagging_toward_far(servo: ServoConfig) -> (Controller, LaggingDrive) {
    let config = RobotConfig::default();
    let mut controller = Controller::new(config.robot().unwrap(), servo, Options::default(), []);
    let start = Joints {
        translation_mm: 10.0,
        rotation_rad: 0.0,
        insertion_mm: 40.0,
    }
    .to_array();
    let robot_mm = controller.robot.tip(&far());
    controller.replace_targets(TargetSpec {
        id: 1,
        robot_mm,
        scanner_mm: robot_mm,
    });
    let drive = LaggingDrive {
        lag_s: 0.02,
        motor: start,
        speed: [0.0; 3],
        command: start,
    };
    (controller, drive)
}

/// A first-order drive behind its command, `lag_s` its time constant,
/// stepped a ms at a time with tracking at 100 Hz.
struct LaggingDrive {
    lag_s: f64,
    motor: [f64; 3],
    speed: [f64; 3],
    command: [f64; 3],
}

impl LaggingDrive {
    /// A ms on; read by the encoders when `read`.
    fn tick(&mut self, controller: &mut Controller, now: u64, read: bool) {
        for j in 0..3 {
            let before = self.motor[j];
            self.motor[j] += (self.command[j] - self.motor[j]) * (1e-3 / self.lag_s);
            self.speed[j] = (self.motor[j] - before) / 1e-3;
        }
        if read {
            let mut reading = shared_types::wire::JointState::new(now / MS, now, self.motor);
            reading.drive_flags = shared_types::wire::JointState::DRIVEN;
            controller.on_joint_state_wire(&reading, now).unwrap();
        }
        if now % (10 * MS) == 0 {
            controller
                .on_pose(&exact_pose(now, self.motor), now)
                .unwrap();
        }
        if let Some(c) = controller.step(now) {
            self.command = c.joints.to_array();
        }
    }
}

#[test]
fn a_stop_after_a_gap_in_the_readings_brakes_from_the_motor_not_from_its_command() {
    // A drive 20 ms behind its command, read at 1 kHz but for a 25 ms gap
    // before the STOP (a driver, or the plant, late): the command leads the
    // motor by about 2 mm at speed.
    let config = RobotConfig::default();
    let (mut controller, mut drive) = lagging_toward_far(config.servo);
    let mut now = 0;
    while drive.speed[0] < 80.0 {
        now += MS;
        drive.tick(&mut controller, now, true);
        assert!(now < 2_000 * MS, "the translation never got up to speed");
    }
    for _ in 0..25 {
        now += MS;
        drive.tick(&mut controller, now, false);
    }
    now += MS;
    drive.tick(&mut controller, now, true);
    let (at_stop, speed_at_stop) = (drive.motor[0], drive.speed[0]);
    assert!(
        drive.command[0] - at_stop > 1.0,
        "the command leads the motor: {:?} against {at_stop}",
        drive.command
    );
    let hold = controller.stop(false, now).expect("a hold");
    drive.command = hold.joints.to_array();
    let braking = speed_at_stop.powi(2) / (2.0 * config.servo.max_decel_mm_s2);
    let mut furthest = at_stop;
    for _ in 0..2000 {
        now += MS;
        drive.tick(&mut controller, now, true);
        furthest = furthest.max(drive.motor[0]);
    }
    assert_braked_within(furthest - at_stop, speed_at_stop, braking);
}

#[test]
fn a_note_given_a_target_heads_its_result_and_its_event_and_survives_its_replacement() {
    let mut r = Ideal::new();
    let t = r.target(1, far());
    r.controller.replace_targets(t);
    r.controller
        .note_target(1, "insertion 1 of 3: predicted miss 1.40 mm");
    r.run(50);
    let t = r.target(2, far());
    r.controller
        .replace_targets_because(t, "drawn back for another insertion");
    r.controller
        .note_target(2, "insertion 2 of 3: predicted miss 0.20 mm");
    r.run(5000);
    let results = r.controller.results();
    let (first, second) = (&results[0], &results[1]);
    assert_eq!(
        first.note.as_deref(),
        Some("insertion 1 of 3: predicted miss 1.40 mm; drawn back for another insertion")
    );
    assert!(second.converged, "{second:?}");
    assert_eq!(
        second.note.as_deref(),
        Some("insertion 2 of 3: predicted miss 0.20 mm")
    );
    assert_eq!(
        second.to_event(1, 0).reason(),
        "insertion 2 of 3: predicted miss 0.20 mm"
    );
}

/// Tracking that sees `joints` exactly, at `stamp_ns`.
fn exact_pose(stamp_ns: u64, joints: [f64; 3]) -> TrackedPose {
    TrackedPose {
        stamp_ns,
        measured: Measured {
            translation_mm: joints[0],
            rotation_rad: joints[1],
            insertion_mm: Some(joints[2]),
        },
    }
}

/// A first-order drive of 20 ms lag under the controller, read at 200 Hz,
/// each reading 3 ms old as it arrives (a driver's rate and its DDS hop:
/// the motor has gone on since), and tracked at 100 Hz.
struct Lagging {
    controller: Controller,
    motor: [f64; 3],
    command: [f64; 3],
    /// The motor over the last 4 ms, oldest first.
    past: std::collections::VecDeque<[f64; 3]>,
    now_ns: u64,
}

impl Lagging {
    const LAG_S: f64 = 0.02;

    fn new() -> Self {
        let config = RobotConfig::default();
        let robot = config.robot().unwrap();
        let start = [10.0, 0.0, 40.0];
        Self {
            controller: Controller::new(robot, config.servo, Options::default(), []),
            motor: start,
            command: start,
            past: std::collections::VecDeque::new(),
            now_ns: 0,
        }
    }

    /// One ms; whether the controller sent a setpoint.
    fn step(&mut self) -> bool {
        self.now_ns += MS;
        let now = self.now_ns;
        let follow = 1.0 - (-1e-3 / Self::LAG_S).exp();
        for j in 0..3 {
            self.motor[j] += (self.command[j] - self.motor[j]) * follow;
        }
        self.past.push_back(self.motor);
        if self.past.len() > 4 {
            self.past.pop_front();
        }
        if now % (5 * MS) == 0 {
            let reading = shared_types::wire::JointState::new(now / MS, now - 3 * MS, self.past[0]);
            self.controller.on_joint_state_wire(&reading, now).unwrap();
        }
        if now % (10 * MS) == 0 {
            self.controller
                .on_pose(&exact_pose(now, self.motor), now)
                .unwrap();
        }
        let sent = self.controller.step(now);
        if let Some(c) = sent {
            self.command = c.joints.to_array();
        }
        sent.is_some()
    }
}

/// A motion resumed the moment a STOP's ramp has ended, on a drive that
/// lags its command: the motor is still settling onto the STOP's rest
/// point, and the new approach goes on from there, not from the reading
/// behind it. Begun at the reading, its first setpoint brought the motor
/// back (0.019 mm on the tests' ros2_control robot; 0.083 mm here). A
/// motor settling slowly (under 2 mm/s, which once was taken for still:
/// 0.007 mm back on that robot beside two other loops) is not reproduced
/// here: this drive's approach leaves at once, ahead of it.
#[test]
fn a_motion_resumed_while_a_lagging_motor_settles_does_not_bring_it_back() {
    let mut r = Lagging::new();
    // The insertion alone: no retract for a sideways move to begin with.
    let tip = r.controller.robot.tip(&Joints {
        translation_mm: 10.0,
        rotation_rad: 0.0,
        insertion_mm: 75.0,
    });
    let target = TargetSpec {
        id: 1,
        robot_mm: tip,
        scanner_mm: tip,
    };
    r.controller.replace_targets(target);
    // Under way at speed, then STOP, and its ramp to rest until the
    // controller sends no more.
    while r.motor[2] < 50.0 {
        r.step();
        assert!(r.now_ns < 20_000 * MS, "never under way");
    }
    r.now_ns += MS;
    r.command = r
        .controller
        .stop(false, r.now_ns)
        .expect("a hold")
        .joints
        .to_array();
    let mut quiet = 0;
    while quiet < 2 {
        quiet += usize::from(!r.step());
    }
    assert!(
        r.command[2] - r.motor[2] > 0.01,
        "the motor has settled already: no test"
    );
    // Resumed at once.
    r.controller.replace_targets(target);
    let mut furthest = r.motor[2];
    for _ in 0..300 {
        r.step();
        furthest = furthest.max(r.motor[2]);
        let back = furthest - r.motor[2];
        assert!(back <= 1e-9, "came back {back} mm at {} ms", r.now_ns / MS);
    }
}

#[test]
fn a_reading_stamped_early_does_not_send_a_stop_past_where_the_motor_can_stop() {
    // A driver read at 200 Hz whose newest reading is stamped 4.5 ms early
    // (a stamp taken before the read, or a clock that stepped): the speed
    // over the 5 ms or more to the reading before it is 1.8 times the
    // motor's, and a hold at that speed's stopping point would lie 0.06 mm
    // past the last command, 0.05 mm past v²/2a + 0.1 mm. Three readings
    // in the fit's 10 ms tell no speed, so the hold is the last command:
    // the motor goes its lag, vτ. The servo is the tests' ros2_control
    // robot's: 20 mm/s, 400 mm/s², behind a 20 ms lag.
    let config = RobotConfig::default();
    let servo = ServoConfig {
        max_speed_mm_s: 20.0,
        max_speed_deg_s: 20.0,
        max_decel_mm_s2: 400.0,
        max_decel_deg_s2: 400.0,
        ..config.servo
    };
    let (mut controller, mut drive) = lagging_toward_far(servo);
    let read = |controller: &mut Controller, drive: &LaggingDrive, now: u64, early_ns: u64| {
        let mut reading =
            shared_types::wire::JointState::new(now / MS, now - early_ns, drive.motor);
        reading.drive_flags = shared_types::wire::JointState::DRIVEN;
        controller.on_joint_state_wire(&reading, now).unwrap();
    };
    let mut now = 0;
    loop {
        now += MS;
        drive.tick(&mut controller, now, false);
        if now % (5 * MS) == 0 {
            if drive.speed[0] >= 9.0 {
                break;
            }
            read(&mut controller, &drive, now, 0);
        }
        assert!(now < 2_000 * MS, "the translation never got up to speed");
    }
    read(&mut controller, &drive, now, 4_500_000);
    let (at_stop, speed_at_stop) = (drive.motor[0], drive.speed[0]);
    let hold = controller.stop(false, now).expect("a hold");
    drive.command = hold.joints.to_array();
    let braking = speed_at_stop.powi(2) / (2.0 * servo.max_decel_mm_s2);
    let mut furthest = at_stop;
    for _ in 0..2000 {
        now += MS;
        drive.tick(&mut controller, now, false);
        if now % (5 * MS) == 0 {
            read(&mut controller, &drive, now, 0);
        }
        furthest = furthest.max(drive.motor[0]);
    }
    assert_braked_within(furthest - at_stop, speed_at_stop, braking);
}

/// A STOP whose hold the drive host moved back to the last command the
/// drives took (it came with motion they never took): the readings say so,
/// and the controller takes that for its command. It brakes to it (the
/// drive host judges the drives against the hold short: no stall,
/// `drive_host::readings`' tests), and a reading still in flight
/// from before a later motion does not take it back there.
#[test]
fn a_hold_short_the_readings_tell_is_the_command_and_one_a_later_motion_ended_is_not() {
    use shared_types::wire::JointState;
    let mut r = Ideal::new();
    let t = r.target(1, far());
    r.controller.replace_targets(t);
    r.run(300);
    r.controller.sent(0, SetpointStatus::Servo);
    let stop = r.controller.stop(false, r.now_ns).expect("a hold");
    r.controller.sent(1, stop.status);
    // The drives never took the last 2 mm of insertion the controller sent.
    let mut held = r.motors();
    held[2] -= 2.0;
    r.joints = held;
    let short = |seq: u64, held_seq: u64, now: u64| JointState {
        drive_flags: JointState::DRIVEN | JointState::HELD_SHORT,
        held_seq,
        held_joints: held,
        ..JointState::new(seq, now, held)
    };
    r.now_ns += MS;
    r.controller
        .on_joint_state_wire(&short(10_000, 1, r.now_ns), r.now_ns)
        .unwrap();
    assert_eq!(r.controller.command.map(|c| c.to_array()), Some(held));
    for c in r.run(600) {
        assert_eq!(c.status, SetpointStatus::Holding);
        assert_eq!(c.joints.to_array(), held, "past the hold short");
    }
    assert_eq!(r.controller.holds_short(), 1);

    // A motion after it: a reading marked before the drives took it is no
    // news, and the motion goes on from where it is.
    let t = r.target(2, far());
    r.controller.replace_targets(t);
    let moved = r.run(200);
    assert!(!moved.is_empty(), "it moves again");
    r.controller.sent(2, SetpointStatus::Servo);
    let before = r.controller.command.map(|c| c.to_array());
    r.now_ns += MS;
    r.controller
        .on_joint_state_wire(&short(20_000, 1, r.now_ns), r.now_ns)
        .unwrap();
    assert_eq!(r.controller.command.map(|c| c.to_array()), before);
    assert_eq!(r.controller.holds_short(), 1);
}
