//! What each hold did to the drives (design §9, "A STOP that stops"): how
//! far the motors, and the joints where they are known, went on after the
//! hold reached the drives, against the braking distance at the speed they
//! had, and whether anything came back. Every backend keeps its records
//! here alike: the simulated plant from its truth (motors and joints), a
//! ros2_control driver from its readings (its motors; its joints are not
//! read). Pure: the backend passes what it knows.

use shared_types::wire::SetpointStatus;

/// Stop records kept for the report; later ones are only counted.
const STOPS_KEPT: usize = 64;

/// A motor slower than this is still, for the direction of travel (mm/s, °/s).
const STILL_PER_S: f64 = 1e-6;

/// A motor or joint that has moved less than this since the hold has not
/// yet shown which way it goes (mm, °): the plant's truth has no noise, and
/// this is far above its rounding (1e-14 mm at 100 mm); a driver's readings
/// of a still motor repeat exactly.
const MOVED: f64 = 1e-9;

/// A triple in the loop's units (mm, rad, mm) as a record keeps it (mm, °,
/// mm): a rotation read in degrees beside millimetres.
pub fn in_degrees(joints: [f64; 3]) -> [f64; 3] {
    [joints[0], joints[1].to_degrees(), joints[2]]
}

/// Where the drives are as a setpoint reaches them (mm, °, mm; their
/// speeds per second).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Present {
    /// The motors.
    pub motors: [f64; 3],
    /// Whether `motors` is an older reading carried forward at `speed`
    /// rather than seen: an estimate, ahead of a reading that was in flight
    /// as the hold was written (acquired before it, taken after) and of a
    /// motor that was slowing. From such a place nothing counts as back
    /// until a later sight has shown the furthest the motor went.
    pub carried_forward: bool,
    /// The motors' speed, where the backend can tell it (a driver whose
    /// readings were too sparse or too old cannot).
    pub speed: Option<[f64; 3]>,
    /// The joints behind them, where the backend knows them.
    pub joints: Option<[f64; 3]>,
}

impl Present {
    /// The drives as the backend saw them then, speed and all: the
    /// plant's truth.
    pub fn seen(motors: [f64; 3], speed: [f64; 3], joints: Option<[f64; 3]>) -> Self {
        Self {
            motors,
            carried_forward: false,
            speed: Some(speed),
            joints,
        }
    }
}

/// Whether the drives acting on a setpoint of `status` are to stop: a hold
/// (STOP, stale input), EMERGENCY, or a fault's ramp to rest.
pub fn is_hold(status: SetpointStatus) -> bool {
    matches!(
        status,
        SetpointStatus::Holding | SetpointStatus::DrivesOff | SetpointStatus::Faulted
    )
}

pub use shared_types::figures::StopRecord;

/// +1 or −1 as `change` goes, 0 when it is within `still` of nothing.
fn way_of(change: f64, still: f64) -> f64 {
    if change.abs() > still {
        change.signum()
    } else {
        0.0
    }
}

/// One motor's or joint's way since the hold: where it was, which way it
/// goes (+1, −1, or 0 while that is not yet shown), and the furthest it has
/// gone that way (from where it was, or, where that was an estimate, from
/// the first sight after: `NEG_INFINITY` until then).
#[derive(Debug, Clone, Copy, Default)]
struct Way {
    at: f64,
    direction: f64,
    peak: f64,
}

impl Way {
    fn new(at: f64, direction: f64, at_is_seen: bool) -> Self {
        Self {
            at,
            direction,
            peak: if at_is_seen { 0.0 } else { f64::NEG_INFINITY },
        }
    }

    /// Where it is now: how far it has gone (either way), and how far it
    /// has come back from the furthest it went its way. Until it has
    /// moved, nothing counts as back: a still motor or joint takes the way
    /// it first moves as its own.
    fn see(&mut self, x: f64, travel: &mut f64, back: &mut f64) {
        let moved = x - self.at;
        *travel = travel.max(moved.abs());
        if self.direction == 0.0 {
            if moved.abs() <= MOVED {
                return;
            }
            self.direction = moved.signum();
        }
        let along = moved * self.direction;
        self.peak = self.peak.max(along);
        *back = back.max(self.peak - along);
    }
}

/// Each of three ways sees where its motor or joint is now.
fn see_each(ways: &mut [Way; 3], at: [f64; 3], travel: &mut [f64; 3], back: &mut [f64; 3]) {
    for (((way, x), travel), back) in ways.iter_mut().zip(at).zip(travel).zip(back) {
        way.see(x, travel, back);
    }
}

#[derive(Debug, Clone, Copy)]
struct Open {
    record: StopRecord,
    motors: [Way; 3],
    joints: Option<[Way; 3]>,
}

/// The holds of a run, each measured until the next setpoint that moves.
#[derive(Debug, Clone)]
pub struct StopWatch {
    max_decel: [f64; 3],
    /// The joints at the last tick seen: the way each went as a hold came.
    last_joints: Option<[f64; 3]>,
    open: Option<Open>,
    records: Vec<StopRecord>,
    count: u64,
}

impl StopWatch {
    /// A watch that judges braking at the servo's hardest.
    pub fn for_servo(servo: &robot_model::ServoConfig) -> Self {
        Self::new([
            servo.max_decel_mm_s2,
            servo.max_decel_deg_s2,
            servo.max_decel_mm_s2,
        ])
    }

    /// A watch that judges braking at `max_decel` (mm/s², °/s², mm/s²).
    pub fn new(max_decel: [f64; 3]) -> Self {
        Self {
            max_decel,
            last_joints: None,
            open: None,
            records: Vec::new(),
            count: 0,
        }
    }

    /// The drives acted on a setpoint of `status` at `at_s`: a hold
    /// ([`is_hold`]) begins a record from where they are then
    /// (`present`, asked only then), a motion ends the one open.
    pub fn acted(
        &mut self,
        status: Option<SetpointStatus>,
        at_s: f64,
        present: impl FnOnce() -> Present,
    ) {
        match status {
            Some(s) if is_hold(s) => self.hold_arrived(s, at_s, present()),
            _ => self.released(),
        }
    }

    /// A hold of `status` reached the drives at `at_s`, where they were
    /// `present`. A hold while one is measured continues it.
    pub fn hold_arrived(&mut self, status: SetpointStatus, at_s: f64, present: Present) {
        if self.open.is_some() {
            return;
        }
        self.count += 1;
        let Present {
            motors,
            carried_forward,
            speed,
            joints,
        } = present;
        let braking = speed
            .map(|speed| std::array::from_fn(|j| speed[j] * speed[j] / (2.0 * self.max_decel[j])));
        // Each motor goes the way its speed says (if told; else the way it
        // first moves); each joint the way it went over the last tick (it
        // lags its motor, through the slack of the backlash), or, still, the
        // way either first moves after.
        let motors = std::array::from_fn(|j| {
            let direction = speed.map_or(0.0, |speed| way_of(speed[j], STILL_PER_S));
            Way::new(motors[j], direction, !carried_forward)
        });
        let last = self.last_joints;
        let joints = joints.map(|joints| {
            let went = |j: usize| last.map_or(0.0, |last| joints[j] - last[j]);
            std::array::from_fn(|j| Way::new(joints[j], way_of(went(j), MOVED), true))
        });
        let known = joints.map(|_| [0.0; 3]);
        self.open = Some(Open {
            record: StopRecord {
                status,
                at_s,
                motor_speed: speed,
                braking,
                motor_travel: [0.0; 3],
                joint_travel: known,
                motor_back: [0.0; 3],
                joint_back: known,
                sights: 0,
            },
            motors,
            joints,
        });
    }

    /// The drives at a tick (the joints where known), measured against the
    /// hold if one is.
    pub fn see(&mut self, motors: [f64; 3], joints: Option<[f64; 3]>) {
        self.last_joints = joints;
        let Some(o) = self.open.as_mut() else {
            return;
        };
        let r = &mut o.record;
        r.sights += 1;
        see_each(
            &mut o.motors,
            motors,
            &mut r.motor_travel,
            &mut r.motor_back,
        );
        if let (Some(ways), Some(joints), Some(travel), Some(back)) = (
            o.joints.as_mut(),
            joints,
            r.joint_travel.as_mut(),
            r.joint_back.as_mut(),
        ) {
            see_each(ways, joints, travel, back);
        }
    }

    /// A setpoint that moves: the hold measured ends.
    pub fn released(&mut self) {
        if let Some(o) = self.open.take() {
            if self.records.len() < STOPS_KEPT {
                self.records.push(o.record);
            }
        }
    }

    /// The holds measured, the one still open included.
    pub fn records(&self) -> Vec<StopRecord> {
        let mut all = self.records.clone();
        if let Some(o) = &self.open {
            if all.len() < STOPS_KEPT {
                all.push(o.record);
            }
        }
        all
    }

    /// Holds that reached the plant.
    pub fn count(&self) -> u64 {
        self.count
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn present(motors: [f64; 3], speed: [f64; 3], joints: [f64; 3]) -> Present {
        Present::seen(motors, speed, Some(joints))
    }

    #[test]
    fn travel_braking_and_motion_back_are_measured_along_the_way_it_went() {
        let mut w = StopWatch::new([1000.0; 3]);
        w.hold_arrived(
            SetpointStatus::Holding,
            1.0,
            present([10.0, 0.0, 40.0], [100.0, 0.0, -50.0], [11.0, 0.0, 39.0]),
        );
        assert_eq!(w.records()[0].braking, Some([5.0, 0.0, 1.25]));
        // Translation goes on 4 mm and comes back 1; insertion goes on 1 mm
        // the way it was going (down); rotation drifts 0.01° from still.
        w.see([14.0, 0.01, 39.0], Some([15.0, 0.0, 38.5]));
        w.see([13.0, 0.01, 39.0], Some([15.5, 0.0, 38.0]));
        w.released();
        w.see([0.0; 3], Some([0.0; 3]));
        let r = w.records()[0];
        assert_eq!(r.motor_travel, [4.0, 0.01, 1.0]);
        assert_eq!(r.motor_back, [1.0, 0.0, 0.0]);
        assert_eq!(r.joint_travel.unwrap(), [4.5, 0.0, 1.0]);
        assert_eq!(r.joint_back.unwrap(), [0.0; 3]);
        assert_eq!(r.sights, 2, "the sight after the release is not the hold's");
        assert_eq!(w.count(), 1);
    }

    /// A still motor whose joint settles through its lag the way it went
    /// before the hold (the record of a run beside other work: the joint
    /// "came back" 0.024 mm while its motor rested, because it was judged
    /// by the way the motor's drift of a nanometre later showed).
    #[test]
    fn a_joint_settling_behind_a_still_motor_does_not_come_back() {
        let mut w = StopWatch::new([1500.0; 3]);
        w.see([0.0, 0.0, 50.0], Some([0.0, 0.0, 50.04]));
        w.hold_arrived(
            SetpointStatus::Holding,
            1.0,
            present([0.0, 0.0, 50.0], [0.0, 0.0, -3.5e-7], [0.0, 0.0, 50.03]),
        );
        for (k, joint) in [50.02, 50.012, 50.006, 50.003].into_iter().enumerate() {
            // The motor drifts by nanometres, up, as a first-order drive settles.
            let motor = 50.0 + 2e-9 * (k + 1) as f64;
            w.see([0.0, 0.0, motor], Some([0.0, 0.0, joint]));
        }
        let r = w.records()[0];
        assert!((r.joint_travel.unwrap()[2] - 0.027).abs() < 1e-12, "{r:?}");
        assert_eq!(r.joint_back.unwrap()[2], 0.0, "{r:?}");
        assert_eq!(r.motor_back[2], 0.0, "{r:?}");
    }

    /// A joint that turns back after the hold is caught, whichever way it
    /// went.
    #[test]
    fn a_joint_that_turns_back_is_measured() {
        let mut w = StopWatch::new([1500.0; 3]);
        w.see([0.0; 3], Some([0.0, 0.0, 20.0]));
        w.hold_arrived(
            SetpointStatus::Holding,
            1.0,
            present([0.0; 3], [0.0; 3], [0.0, 0.0, 20.1]),
        );
        w.see([0.0; 3], Some([0.0, 0.0, 20.15]));
        w.see([0.0; 3], Some([0.0, 0.0, 20.05]));
        let r = w.records()[0];
        assert!((r.joint_back.unwrap()[2] - 0.1).abs() < 1e-12, "{r:?}");
        assert!((r.joint_travel.unwrap()[2] - 0.05).abs() < 1e-12, "{r:?}");
    }

    /// A driver's place carried forward from its last reading: the next
    /// reading, in flight as the hold was written, lies behind it, and that
    /// is no motion back (the ros2_control robot's records of 2026-12-24
    /// showed 0.004–0.007 mm "back" so). A motor that does turn back after
    /// that reading is still caught.
    #[test]
    fn a_place_carried_forward_past_a_decelerating_motor_is_not_a_motion_back() {
        let carried = |motors| Present {
            motors,
            carried_forward: true,
            speed: Some([0.0, 0.0, 10.0]),
            joints: None,
        };
        let mut w = StopWatch::new([400.0; 3]);
        w.hold_arrived(SetpointStatus::Holding, 1.0, carried([0.0, 0.0, 40.0]));
        for x in [39.995, 40.02, 40.03, 40.03] {
            w.see([0.0, 0.0, x], None);
        }
        w.released();
        w.hold_arrived(SetpointStatus::Holding, 2.0, carried([0.0, 0.0, 60.0]));
        for x in [59.995, 60.02, 60.01] {
            w.see([0.0, 0.0, x], None);
        }
        let [settled, turned] = w.records()[..] else {
            panic!("{:?}", w.records())
        };
        assert_eq!(settled.motor_back, [0.0; 3], "{settled:?}");
        assert!((settled.motor_travel[2] - 0.03).abs() < 1e-9, "{settled:?}");
        assert!((turned.motor_back[2] - 0.01).abs() < 1e-9, "{turned:?}");
    }

    /// A hold whose motors' speed was not known: no braking to judge by,
    /// and each motor takes the way it first moves.
    #[test]
    fn a_hold_at_an_unknown_speed_has_no_braking_and_takes_the_way_first_moved() {
        let mut w = StopWatch::new([400.0; 3]);
        let unknown = Present {
            motors: [0.0, 0.0, 40.0],
            carried_forward: false,
            speed: None,
            joints: None,
        };
        w.hold_arrived(SetpointStatus::Holding, 1.0, unknown);
        for x in [39.8, 39.7, 39.75] {
            w.see([0.0, 0.0, x], None);
        }
        let r = w.records()[0];
        assert_eq!((r.motor_speed, r.braking), (None, None));
        assert!((r.motor_travel[2] - 0.3).abs() < 1e-9, "{r:?}");
        assert!((r.motor_back[2] - 0.05).abs() < 1e-9, "{r:?}");
    }

    #[test]
    fn a_hold_after_a_hold_continues_the_first() {
        let mut w = StopWatch::new([1000.0; 3]);
        w.hold_arrived(
            SetpointStatus::Holding,
            1.0,
            present([0.0; 3], [10.0, 0.0, 0.0], [0.0; 3]),
        );
        w.hold_arrived(
            SetpointStatus::Faulted,
            1.1,
            present([0.1, 0.0, 0.0], [0.0; 3], [0.0; 3]),
        );
        assert_eq!(w.count(), 1);
        assert_eq!(w.records()[0].status, SetpointStatus::Holding);
    }
}
