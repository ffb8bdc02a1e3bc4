//! STOP in simulated time: the controller's fused servo on the plant's
//! drives (first-order motors, backlash, lagging joints), tracking that sees
//! the true joints at 100 Hz, and a STOP at a chosen moment of a motion.
//! What the plant's truth says of it: how fast each motor was going, how far
//! it went on, and the most it came back. Deterministic, so a grid of
//! moments shows the braking bound where a run of the processes shows one.
//!
//! A busy machine is replayed as the processes live it ([`Late`]): a
//! process that wakes late takes what queued for it at once, in the order
//! its loop takes it. The feed's clock thread publishes the ticks it missed
//! in a burst of readings of the plant at its wake (`PlantClock::run`); the
//! controller takes the readings, then the navigation's STOP, then the
//! freshest pose (`controller::service::run`); the plant's setpoint thread
//! gives what was sent meanwhile to its drive host together, which writes
//! the newest (`receive_setpoints`), as the plant's does.

use controller::servo::{Controller, Options, TargetSpec, TrackedPose};
use controller::tracking::Measured;
use drive_host::faults::FaultBounds;
use drive_host::readings::ReadingWatch;
use drive_host::stops::{Present, StopRecord, StopWatch, in_degrees, is_hold};
use drive_host::{Drive, DriveHost, HostConfig};
use robot_model::Joints;
use shared_types::wire::{JointSetpoint, JointState};
use simulator::SimulatedConfig;
use simulator::plant::Drives;

const MS: u64 = 1_000_000;

/// How long after the plant's tick the controller takes what it was sent
/// (ns): a transport hop, so that a reading is never stamped after it
/// arrived.
const HOP_NS: u64 = 100_000;

/// The tracker's period in the replay (ms): 100 Hz.
const TRACKING_EVERY_MS: u64 = 10;

/// Which part of the loop a busy machine makes late.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Late {
    /// The feed's clock thread: no reading (and no pose) while it sleeps,
    /// then the ticks it missed at once, each a reading of the plant as it
    /// is at the wake.
    Feed,
    /// The controller: readings, poses and the STOP queue up and are taken
    /// at its wake, in its loop's order.
    Controller,
    /// The plant's setpoint thread: setpoints sent meanwhile reach the
    /// drives together at its wake.
    Setpoints,
    /// Registration: no pose while it sleeps, so tracking goes stale, the
    /// controller holds and brakes, and a STOP may come mid-brake.
    Tracking,
}

/// One late wake-up: `who` sleeps from `from_ms` after the STOP was sent
/// (negative: before it) for `lasts_ms`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Gap {
    /// The late part.
    pub who: Late,
    /// When it stops running, relative to the STOP (ms).
    pub from_ms: i64,
    /// How long it does not run (ms).
    pub lasts_ms: u64,
}

impl Gap {
    fn sleeps(&self, who: Late, since_stop_ms: Option<i64>) -> bool {
        self.who == who
            && since_stop_ms
                .is_some_and(|t| t >= self.from_ms && t < self.from_ms + self.lasts_ms as i64)
    }
}

/// What the plant lived through in one replay: every hold it saw, by its
/// truth, and whether the target converged before the STOP was sent.
#[derive(Debug, Clone)]
pub struct StopRun {
    /// The holds that reached the plant, in order.
    pub records: Vec<StopRecord>,
    /// Whether the STOP was sent (no: the motion ended before it was due).
    pub stopped: bool,
    /// The motors' speed as the STOP was sent (mm/s, °/s, mm/s).
    pub speed_at_stop: [f64; 3],
    /// Holds the drive host moved back to the last command the drives
    /// took (they came with motion the drives never took).
    pub holds_short: u64,
    /// Those the controller took for its command, told by the readings.
    pub holds_short_taken: u64,
    /// The fault the controller latched, if any: a hold is no fault.
    pub fault: Option<String>,
}

/// Moves from home toward `goal` and STOPs `stop_after_ms` after the first
/// setpoint that moves, on a quiet machine; the plant's record of it (the
/// same `StopWatch` the simulated plant keeps), or `None` if the target
/// converged first.
pub fn stop_during_motion(
    config: &SimulatedConfig,
    goal: Joints,
    stop_after_ms: u64,
) -> Option<StopRecord> {
    let run = stop_under_load(config, goal, stop_after_ms, &[]);
    run.stopped.then(|| run.records.first().copied()).flatten()
}

/// [`stop_during_motion`] on a busy machine: the late wake-ups of `gaps`
/// around the STOP. Every hold the plant saw is returned, the tracking
/// holds that the gaps cause included.
pub fn stop_under_load(
    config: &SimulatedConfig,
    goal: Joints,
    stop_after_ms: u64,
    gaps: &[Gap],
) -> StopRun {
    let robot = config.robot().expect("the default robot");
    // The plant's drives behind the one drive host (no watchdog: nothing
    // here waits that long).
    let mut host = DriveHost::new(
        SimDrives(Drives::new(config.plant)),
        HostConfig {
            command_watchdog_ns: None,
            ..HostConfig::default()
        },
    );
    let mut controller = Controller::new(robot, config.servo, Options::default(), []);
    let tip = robot.tip(&goal);
    controller.replace_targets(TargetSpec {
        id: 1,
        robot_mm: tip,
        scanner_mm: tip,
    });
    let mut watch = StopWatch::for_servo(&config.servo);
    let joints = |d: &Drives| {
        let a = d.actual();
        in_degrees(a.to_array())
    };
    let mut moving_since: Option<u64> = None;
    let mut stop_sent = false;
    let mut stop_pending = false;
    let mut speed_at_stop = [0.0; 3];
    // What each late part has waiting for it.
    let mut readings: Vec<JointState> = Vec::new();
    let mut poses: Vec<TrackedPose> = Vec::new();
    let mut setpoints: Vec<JointSetpoint> = Vec::new();
    let mut missed_ticks = 0u64;
    let mut reading_seq = 0u64;
    // The fault rules at the drives, as each backend runs them: a hold
    // short must not be judged a stall there either.
    let mut faults = ReadingWatch::new(FaultBounds::new(&config.faults, &config.servo));
    let mut setpoint_seq = 0u64;
    for i in 1..=4000u64 {
        let tick = i * MS;
        host.drive_mut().0.step(1e-3);
        let drives = &host.drive().0;
        let since_stop = moving_since.map(|t| i as i64 - (t / MS + stop_after_ms) as i64);
        let sleeps = |who| gaps.iter().any(|g| g.sleeps(who, since_stop));
        if moving_since.is_some_and(|t| tick == t + stop_after_ms * MS) {
            stop_sent = true;
            stop_pending = true;
            speed_at_stop = in_degrees(drives.motor_speed());
        }

        // The feed's clock thread: the encoders each ms, a pose each 10.
        if sleeps(Late::Feed) {
            missed_ticks += 1;
        } else {
            let e = drives.encoders();
            for k in 0..=missed_ticks {
                let mut reading = JointState::new(reading_seq, tick + k * 1_000, e.to_array());
                reading.drive_flags = JointState::DRIVEN;
                faults.mark(&mut reading, &host.marks(), tick + k * 1_000);
                readings.push(reading);
                reading_seq += 1;
            }
            missed_ticks = 0;
            if i % TRACKING_EVERY_MS == 0 && !sleeps(Late::Tracking) {
                let a = drives.actual();
                poses.push(TrackedPose {
                    stamp_ns: tick,
                    measured: Measured {
                        translation_mm: a.translation_mm,
                        rotation_rad: a.rotation_rad,
                        insertion_mm: Some(a.insertion_mm),
                    },
                });
            }
        }

        // The controller, in its loop's order.
        if !sleeps(Late::Controller) {
            let now = tick + HOP_NS;
            let mut send = |controller: &mut Controller, c: Option<controller::servo::Command>| {
                if let Some(c) = c {
                    setpoints.push(c.to_wire(setpoint_seq, None, 0, now));
                    controller.sent(setpoint_seq, c.status);
                    setpoint_seq += 1;
                }
            };
            for r in readings.drain(..) {
                controller.on_joint_state_wire(&r, now).expect("in order");
            }
            if std::mem::take(&mut stop_pending) {
                let c = controller.stop(false, now);
                send(&mut controller, c);
            }
            if let Some(pose) = poses.drain(..).next_back() {
                controller.on_pose(&pose, now).expect("a matched pose");
            }
            let c = controller.step(now);
            send(&mut controller, c);
        }

        // The plant's setpoint thread.
        if !sleeps(Late::Setpoints) && !setpoints.is_empty() {
            let d = &host.drive().0;
            let present = Present::seen(
                in_degrees(d.motors()),
                in_degrees(d.motor_speed()),
                Some(joints(d)),
            );
            let moves = setpoints.iter().any(|sp| !sp.status().is_some_and(is_hold));
            if moves && moving_since.is_none() && !stop_sent {
                moving_since = Some(tick);
            }
            let acted = host.take(&setpoints, tick).expect("the simulated drives");
            setpoints.clear();
            if let Some(acted) = acted {
                watch.acted(acted.status(), tick as f64 / 1e9, || present);
            }
        }
        let drives = &host.drive().0;
        watch.see(in_degrees(drives.motors()), Some(joints(drives)));
        if controller.done() && !stop_sent {
            return StopRun {
                records: watch.records(),
                stopped: false,
                speed_at_stop,
                holds_short: host.counts().holds_short_of_untaken_motion,
                holds_short_taken: controller.holds_short(),
                fault: controller.fault().map(|d| d.text()),
            };
        }
        // Two seconds in, a STOP's ramp to rest has long ended (it takes
        // at most v/a = 0.13 s): what follows only sees the motors still.
        if stop_sent && controller.done() && setpoints.is_empty() && i > 2000 {
            break;
        }
    }
    StopRun {
        records: watch.records(),
        stopped: stop_sent,
        speed_at_stop,
        holds_short: host.counts().holds_short_of_untaken_motion,
        holds_short_taken: controller.holds_short(),
        fault: controller.fault().map(|d| d.text()),
    }
}

/// How low the speed in a record made through the processes may read, as
/// a share of it. The record's speed is the motors' mean over 5 ms. They
/// follow a staircase of setpoints that arrive with a busy machine's
/// jitter: a late step lets a motor slow and the next speeds it up, so that
/// mean swings by a percent or two from one 5 ms to the next (in one
/// clean-clone CI run two STOPs at 187 mm/s went 0.956 and 1.019 of their
/// `v²/2a`). The controller allows as much for its own reading of the
/// motion (`SPEED_RIPPLE`). The replays in simulated time read the speed
/// in step with the setpoints and are held to 0.1 mm alone.
pub const RECORD_SPEED_READ_TO: f64 = 0.02;

/// The most a motor of a record made through the processes may go on
/// after a hold that reached it with `braking` (`v²/2a`) to go: that
/// distance at its speed read [`RECORD_SPEED_READ_TO`] low, plus 0.1 mm
/// (or °).
pub fn braking_bound(braking: f64) -> f64 {
    braking * (1.0 + RECORD_SPEED_READ_TO).powi(2) + 0.1
}

/// One stop record (the plant's, or a ros2_control driver's in its drive
/// host) keeps the braking bound ([`braking_bound`]) and never turns back;
/// its joints too, where the backend knows them.
pub fn check_stop_record(what: &str, stop: &serde_json::Value) {
    let triple = |key: &str| -> Option<Vec<f64>> {
        let values = stop.get(key).filter(|v| !v.is_null())?;
        let values = values
            .as_array()
            .unwrap_or_else(|| panic!("{what}: {key} is not a triple in {stop}"));
        Some(values.iter().map(|v| v.as_f64().unwrap()).collect())
    };
    let needed = |key: &str| triple(key).unwrap_or_else(|| panic!("{what}: no {key} in {stop}"));
    // One line a record, so that runs beside other work can be summarised
    // (`--nocapture`: worst travel past braking, worst come-back).
    eprintln!("stop record ({what}): {stop}");
    let (braking, travel) = (needed("braking"), needed("motor_travel"));
    let (motor_back, joint_back) = (needed("motor_back"), triple("joint_back"));
    for j in 0..3 {
        assert!(
            travel[j] <= braking_bound(braking[j]),
            "{what}: joint {j} travelled {} after the hold, past {} (braking distance {} at \
             its speed read {}% low, plus 0.1): {stop}",
            travel[j],
            braking_bound(braking[j]),
            braking[j],
            RECORD_SPEED_READ_TO * 100.0
        );
        let back = joint_back.as_ref().map_or(0.0, |b| b[j]);
        assert!(
            motor_back[j] <= 1e-3 && back <= 1e-3,
            "{what}: joint {j} came back after the hold: {stop}"
        );
    }
}

/// The fastest motor of a stop record as the hold reached it (mm/s, °/s);
/// none where the record's backend could not tell the speed.
pub fn fastest_motor(stop: &serde_json::Value) -> Option<f64> {
    let speed = stop.get("motor_speed").filter(|v| !v.is_null())?;
    let speed = speed
        .as_array()
        .unwrap_or_else(|| panic!("motor_speed is not a triple in {stop}"));
    Some(
        speed
            .iter()
            .map(|v| v.as_f64().unwrap().abs())
            .fold(0.0, f64::max),
    )
}

/// The plant's drives as its drive host drives them: held and off where
/// their motors are.
struct SimDrives(Drives);

impl Drive for SimDrives {
    type Error = std::convert::Infallible;

    fn hold(&mut self, now_ns: u64) -> Result<(), Self::Error> {
        self.write(self.0.motors(), now_ns)
    }

    fn write(&mut self, joints: [f64; 3], _now_ns: u64) -> Result<(), Self::Error> {
        self.0.command(&Joints::from(joints));
        Ok(())
    }
}
