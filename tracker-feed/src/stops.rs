//! What each hold did to the plant, by its truth (design §9, "A STOP that
//! stops"): how far the motors and the joints went on after the hold reached
//! the plant, against the braking distance at the speed they had, and
//! whether anything came back. Pure: the plant passes its truth.

/// Stop records kept for the report; later ones are only counted.
const STOPS_KEPT: usize = 64;

/// A motor slower than this is still, for the direction of travel (mm/s, °/s).
const STILL_PER_S: f64 = 1e-6;

/// One hold, as the plant lived it. Triples are translation (mm), rotation
/// (°), insertion (mm), and their speeds per second.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StopRecord {
    /// The setpoint's status (`holding`, `drives_off`, `faulted`).
    pub status: &'static str,
    /// When the hold reached the plant (s after the plant started).
    pub at_s: f64,
    /// The motors' speed then (their mean over the last few ms: see the
    /// plant's `truth`).
    pub motor_speed: [f64; 3],
    /// The distance each motor needs to stop from that speed at the servo's
    /// hardest braking, `v² / 2a`.
    pub braking: [f64; 3],
    /// How far each motor went on after the hold arrived.
    pub motor_travel: [f64; 3],
    /// How far each joint went on (its lag behind the motor included).
    pub joint_travel: [f64; 3],
    /// The most each motor came back from the furthest it had gone.
    pub motor_back: [f64; 3],
    /// The same for each joint.
    pub joint_back: [f64; 3],
}

#[derive(Debug, Clone, Copy)]
struct Open {
    record: StopRecord,
    motor_at: [f64; 3],
    joint_at: [f64; 3],
    direction: [f64; 3],
    motor_peak: [f64; 3],
    joint_peak: [f64; 3],
}

/// The holds of a run, each measured until the next setpoint that moves.
#[derive(Debug, Clone)]
pub struct StopWatch {
    max_decel: [f64; 3],
    open: Option<Open>,
    records: Vec<StopRecord>,
    count: u64,
}

impl StopWatch {
    /// A watch that judges braking at `max_decel` (mm/s², °/s², mm/s²).
    pub fn new(max_decel: [f64; 3]) -> Self {
        Self {
            max_decel,
            open: None,
            records: Vec::new(),
            count: 0,
        }
    }

    /// A hold of `status` reached the plant at `at_s`, its motors at
    /// `motors` moving at `speed`, its joints at `joints`. A hold while one
    /// is measured continues it.
    pub fn hold_arrived(
        &mut self,
        status: &'static str,
        at_s: f64,
        motors: [f64; 3],
        speed: [f64; 3],
        joints: [f64; 3],
    ) {
        if self.open.is_some() {
            return;
        }
        self.count += 1;
        let braking = std::array::from_fn(|j| speed[j] * speed[j] / (2.0 * self.max_decel[j]));
        self.open = Some(Open {
            record: StopRecord {
                status,
                at_s,
                motor_speed: speed,
                braking,
                motor_travel: [0.0; 3],
                joint_travel: [0.0; 3],
                motor_back: [0.0; 3],
                joint_back: [0.0; 3],
            },
            motor_at: motors,
            joint_at: joints,
            direction: std::array::from_fn(|j| {
                if speed[j].abs() > STILL_PER_S {
                    speed[j].signum()
                } else {
                    0.0
                }
            }),
            motor_peak: [0.0; 3],
            joint_peak: [0.0; 3],
        });
    }

    /// The plant's truth at a tick while a hold is measured.
    pub fn see(&mut self, motors: [f64; 3], joints: [f64; 3]) {
        let Some(o) = self.open.as_mut() else {
            return;
        };
        for j in 0..3 {
            // A joint that was still takes the way it first moves as forward.
            if o.direction[j] == 0.0 {
                let moved = motors[j] - o.motor_at[j];
                if moved.abs() > 1e-9 {
                    o.direction[j] = moved.signum();
                }
            }
            let d = if o.direction[j] == 0.0 {
                1.0
            } else {
                o.direction[j]
            };
            let r = &mut o.record;
            let motor = (motors[j] - o.motor_at[j]) * d;
            let joint = (joints[j] - o.joint_at[j]) * d;
            r.motor_travel[j] = r.motor_travel[j].max(motor.abs());
            r.joint_travel[j] = r.joint_travel[j].max(joint.abs());
            o.motor_peak[j] = o.motor_peak[j].max(motor);
            o.joint_peak[j] = o.joint_peak[j].max(joint);
            r.motor_back[j] = r.motor_back[j].max(o.motor_peak[j] - motor);
            r.joint_back[j] = r.joint_back[j].max(o.joint_peak[j] - joint);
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

    #[test]
    fn travel_braking_and_motion_back_are_measured_along_the_way_it_went() {
        let mut w = StopWatch::new([1000.0; 3]);
        w.hold_arrived(
            "holding",
            1.0,
            [10.0, 0.0, 40.0],
            [100.0, 0.0, -50.0],
            [11.0, 0.0, 39.0],
        );
        assert_eq!(w.records()[0].braking, [5.0, 0.0, 1.25]);
        // Translation goes on 4 mm and comes back 1; insertion goes on 1 mm
        // the way it was going (down); rotation drifts 0.01° from still.
        w.see([14.0, 0.01, 39.0], [15.0, 0.0, 38.5]);
        w.see([13.0, 0.01, 39.0], [15.5, 0.0, 38.0]);
        w.released();
        w.see([0.0; 3], [0.0; 3]);
        let r = w.records()[0];
        assert_eq!(r.motor_travel, [4.0, 0.01, 1.0]);
        assert_eq!(r.motor_back, [1.0, 0.0, 0.0]);
        assert_eq!(r.joint_travel, [4.5, 0.0, 1.0]);
        assert_eq!(r.joint_back, [0.0; 3]);
        assert_eq!(w.count(), 1);
    }

    #[test]
    fn a_hold_after_a_hold_continues_the_first() {
        let mut w = StopWatch::new([1000.0; 3]);
        w.hold_arrived("holding", 1.0, [0.0; 3], [10.0, 0.0, 0.0], [0.0; 3]);
        w.hold_arrived("faulted", 1.1, [0.1, 0.0, 0.0], [0.0; 3], [0.0; 3]);
        assert_eq!(w.count(), 1);
        assert_eq!(w.records()[0].status, "holding");
    }
}
