//! A recording for temporal calibration: the simulated robot stepping from
//! place to place while its encoders and the scanner both watch it.
//!
//! A delay between the encoders and tracking and the joints' own lag behind
//! their motors both look, in slow motion, like a plain delay. Steps tell
//! them apart: the encoders show a step at once, the joint follows it over
//! its lag, and the tracker sees it a latency later. Each joint steps at
//! its own random times, so the tracker's samples fall at every moment of
//! the responses, and both ways, so the fit sees each drive's backlash. The
//! insertion steps too: the tip readings then time it and measure its
//! transmission, the joint a tracked end-effector cannot see. The robot is in simulated time (no clock); the caller
//! passes the random source, so a seed reproduces a recording.

use formats::feed::FeedSample;
use formats::joints::JointRow;
use rand::{Rng, RngExt};
use robot_model::{Joints, Workspace};

use crate::plant::Simulation;
use crate::timing::{Stamps, TrackerSchedule, TrackerTiming};

/// What the recording is to be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TemporalPlan {
    /// The tracker and encoders (their periods, latency and jitter).
    pub schedule: TrackerSchedule,
    /// What the tracking samples are stamped with.
    pub stamps: Stamps,
    /// How long (s).
    pub duration_s: f64,
    /// The shortest and longest time at a place (s).
    pub dwell_s: [f64; 2],
    /// The largest step of translation (mm), rotation (°) and insertion
    /// (mm) from the middle of its range; 0 holds a joint there.
    pub step: [f64; 3],
}

impl TemporalPlan {
    /// Steps of up to 10 mm, 10° and 10 mm, 0.3–0.9 s apart, for
    /// `duration_s`.
    pub fn steps(schedule: TrackerSchedule, stamps: Stamps, duration_s: f64) -> Self {
        Self {
            schedule,
            stamps,
            duration_s,
            dwell_s: [0.3, 0.9],
            step: [10.0, 10.0, 10.0],
        }
    }
}

/// The recording: the tracking samples (stamped as the plan says), the
/// encoder readings, both on one time base from 0.
#[derive(Debug, Clone, PartialEq)]
pub struct TemporalRecording {
    /// The tracker's samples, in order of arrival.
    pub feed: Vec<FeedSample>,
    /// The encoders' readings.
    pub encoders: Vec<JointRow>,
}

/// Why there is no recording.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TemporalPlanError {
    /// The robot has no encoders to record.
    #[error("a temporal calibration needs encoders (encoder rate 0)")]
    NoEncoders,
    /// Nothing to record.
    #[error("duration {0} s: expected a time > 0 s")]
    Duration(f64),
}

/// How long the robot settles in the middle before the recording (s), in
/// steps of a millisecond.
const SETTLE_S: f64 = 2.0;
const SETTLE_TICKS: u32 = 2000;

/// Each joint stepping at its own random times to random places about a
/// centre, both ways: the motion temporal calibration is recorded on, by
/// the simulated robot and by a real one (`guidance calibrate`) alike.
/// Pure: the caller passes the time and the random source.
#[derive(Debug, Clone, PartialEq)]
pub struct Steps {
    centre: [f64; 3],
    /// How far a step goes from the centre (mm, rad, mm); 0 holds a joint.
    reach: [f64; 3],
    /// The shortest and longest rest at a place (s).
    dwell_s: [f64; 2],
    /// How fast the setpoint moves to a new place (mm/s, rad/s, mm/s);
    /// none: at once.
    speed: Option<[f64; 3]>,
    /// Each joint's move under way: from, to, and when it began (ns).
    from: [f64; 3],
    to: [f64; 3],
    began_ns: [u64; 3],
    next_step_ns: [u64; 3],
}

impl Steps {
    /// Steps of up to `step` (mm, °, mm) about the middle of `workspace`,
    /// each kept inside it, resting `dwell_s` at each place once there.
    /// The setpoint moves at `speed` (mm/s, rad/s, mm/s), or at once.
    pub fn about_the_middle(
        workspace: &Workspace,
        step: [f64; 3],
        dwell_s: [f64; 2],
        speed: Option<[f64; 3]>,
    ) -> Self {
        let ranges = [
            workspace.translation_mm,
            workspace.rotation_rad,
            workspace.insertion_mm,
        ];
        let step = [step[0], step[1].to_radians(), step[2]];
        let reach =
            std::array::from_fn(|j| step[j].abs().min((ranges[j].hi() - ranges[j].lo()) / 2.0));
        let centre = std::array::from_fn(|j| (ranges[j].lo() + ranges[j].hi()) / 2.0);
        Self {
            centre,
            reach,
            dwell_s,
            speed,
            from: centre,
            to: centre,
            began_ns: [0; 3],
            next_step_ns: [0; 3],
        }
    }

    /// The same steps, begun with a move from `start` to the centre (at
    /// the steps' speed), every joint resting there `settle_s` before the
    /// first step.
    pub fn starting_at(mut self, start: [f64; 3], settle_s: f64) -> Self {
        self.from = start;
        let there_ns = (0..3)
            .map(|j| self.travel_ns(j, start[j], self.centre[j]))
            .max()
            .unwrap_or(0);
        self.next_step_ns = [there_ns + secs_ns(settle_s); 3];
        self
    }

    /// When the first step is taken (ns from the start): after the way to
    /// the centre and the rest there.
    pub fn first_step_ns(&self) -> u64 {
        self.next_step_ns.into_iter().min().unwrap_or(0)
    }

    /// Where the steps go about (mm, rad, mm).
    pub fn centre(&self) -> [f64; 3] {
        self.centre
    }

    /// The setpoint at `t_ns` from the steps' start, drawing each joint's
    /// next place and rest from `rng` when its time comes; `t_ns` must not
    /// go back.
    pub fn setpoint_at(&mut self, t_ns: u64, rng: &mut impl Rng) -> [f64; 3] {
        for j in (0..3).filter(|j| self.reach[*j] > 0.0) {
            if t_ns >= self.next_step_ns[j] {
                let here = self.place(j, t_ns);
                let to = self.centre[j] + rng.random_range(-self.reach[j]..=self.reach[j]);
                let dwell_s = rng.random_range(self.dwell_s[0]..=self.dwell_s[1]);
                (self.from[j], self.to[j], self.began_ns[j]) = (here, to, t_ns);
                self.next_step_ns[j] = t_ns + self.travel_ns(j, here, to) + secs_ns(dwell_s);
            }
        }
        std::array::from_fn(|j| self.place(j, t_ns))
    }

    /// Joint `j`'s setpoint at `t_ns`, on its way from `from` to `to`.
    fn place(&self, j: usize, t_ns: u64) -> f64 {
        let Some(speed) = self.speed else {
            return self.to[j];
        };
        let gone = speed[j] * t_ns.saturating_sub(self.began_ns[j]) as f64 * 1e-9;
        let way = self.to[j] - self.from[j];
        self.from[j] + way.signum() * gone.min(way.abs())
    }

    /// How long joint `j` takes from `a` to `b` (ns).
    fn travel_ns(&self, j: usize, a: f64, b: f64) -> u64 {
        self.speed.map_or(0, |s| secs_ns((b - a).abs() / s[j]))
    }
}

fn secs_ns(s: f64) -> u64 {
    (s.max(0.0) * 1e9) as u64
}

/// Records `sim` stepping each joint about the middle of `workspace`, as
/// the plan says.
pub fn record_steps(
    mut sim: Simulation,
    workspace: &Workspace,
    plan: &TemporalPlan,
    rng: &mut impl Rng,
) -> Result<TemporalRecording, TemporalPlanError> {
    let tick_ns = plan
        .schedule
        .encoder_period_ns
        .ok_or(TemporalPlanError::NoEncoders)?;
    if !(plan.duration_s.is_finite() && plan.duration_s > 0.0) {
        return Err(TemporalPlanError::Duration(plan.duration_s));
    }
    let end_ns = (plan.duration_s * 1e9) as u64;
    let mut steps = Steps::about_the_middle(workspace, plan.step, plan.dwell_s, None);
    let at = |q: &[f64; 3]| Joints::from(*q);
    // The robot first goes to the middle and settles, unrecorded: the
    // recording is of the steps, not of the way there.
    sim.command(&at(&steps.centre()));
    for _ in 0..SETTLE_TICKS {
        sim.advance(SETTLE_S / SETTLE_TICKS as f64);
    }
    let s = &plan.schedule;
    let mut timing: TrackerTiming<FeedSample> =
        TrackerTiming::new(0, s.tracking_period_ns, s.latency_ns, s.jitter_ns, None);
    let mut recording = TemporalRecording {
        feed: Vec::new(),
        encoders: Vec::new(),
    };
    let mut t_ns = 0u64;
    while t_ns <= end_ns {
        sim.command(&at(&steps.setpoint_at(t_ns, rng)));
        sim.advance(tick_ns as f64 / 1e9);
        let e = sim.encoders();
        recording.encoders.push(JointRow {
            seq: recording.encoders.len() as u64,
            t_ns,
            joints: [
                Some(e.translation_mm),
                Some(e.rotation_rad),
                Some(e.insertion_mm),
            ],
        });
        if timing.acquisition_due(t_ns) {
            let sample = sim.observe(t_ns, rng);
            timing.acquired(t_ns, sample, rng);
        }
        while let Some(due) = timing.next_delivery_ns().filter(|d| *d <= t_ns) {
            let Some(mut sample) = timing.deliver(t_ns) else {
                break;
            };
            if plan.stamps == Stamps::Arrival {
                sample.t_ns = due;
            }
            recording.feed.push(sample);
        }
        t_ns += tick_ns;
    }
    Ok(recording)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PlantConfig;
    use crate::synthetic::SyntheticRobot;
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use robot_model::{ExitAngle, RobotConfig};

    #[test]
    fn arrival_stamps_are_the_acquisition_a_latency_later_and_the_joints_step() {
        let config = RobotConfig::default();
        let exit = ExitAngle::from_degrees(config.exit_angle_deg).unwrap();
        let workspace = *config.robot_with_exit_angle(exit).unwrap().workspace();
        let mut rng = StdRng::seed_from_u64(3);
        let robot = SyntheticRobot::random(&mut rng, 4, exit);
        let schedule = TrackerSchedule {
            tracking_period_ns: 100_000_000,
            latency_ns: 150_000_000,
            jitter_ns: 0,
            stamp_offset_ns: 0,
            stops_after_ns: None,
            encoder_period_ns: Some(1_000_000),
        };
        let plant = PlantConfig::default();
        let sim = || Simulation::new(robot.clone(), plant);
        let arrival = TemporalPlan::steps(schedule, Stamps::Arrival, 5.0);
        let acquisition = TemporalPlan {
            stamps: Stamps::Acquisition,
            ..arrival
        };
        let a = record_steps(sim(), &workspace, &arrival, &mut StdRng::seed_from_u64(9)).unwrap();
        let b = record_steps(
            sim(),
            &workspace,
            &acquisition,
            &mut StdRng::seed_from_u64(9),
        )
        .unwrap();
        assert_eq!(a.encoders.len(), 5001, "a reading a millisecond, both ends");
        assert_eq!(a.feed.len(), b.feed.len());
        assert!(a.feed.len() >= 48, "{} samples", a.feed.len());
        for (x, y) in a.feed.iter().zip(&b.feed) {
            assert_eq!(x.t_ns, y.t_ns + 150_000_000, "seq {}", x.seq);
            assert_eq!(x.markers, y.markers);
        }
        let translations: Vec<f64> = a.encoders.iter().map(|r| r.joints[0].unwrap()).collect();
        let (lo, hi) = translations
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
        assert!(hi - lo > 5.0, "the translation stepped over {lo}…{hi}");
        let insertions: Vec<f64> = a.encoders.iter().map(|r| r.joints[2].unwrap()).collect();
        let (lo, hi) = insertions
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
        assert!(hi - lo > 5.0, "the insertion stepped over {lo}…{hi}");
        assert!(
            workspace.insertion_mm.lo() < lo && hi < workspace.insertion_mm.hi(),
            "inside the workspace"
        );
        assert!(
            a.feed.iter().all(|s| s.tip.is_some()),
            "at 10 Hz every sample has its tip reading (one per 50 ms at most)"
        );
        let none = TrackerSchedule {
            encoder_period_ns: None,
            ..schedule
        };
        assert_eq!(
            record_steps(
                sim(),
                &workspace,
                &TemporalPlan::steps(none, Stamps::Arrival, 5.0),
                &mut rng
            ),
            Err(TemporalPlanError::NoEncoders)
        );
    }

    #[test]
    fn a_robots_steps_keep_to_its_speed_and_its_range_and_rest_at_each_place() {
        let config = RobotConfig::default();
        let exit = ExitAngle::from_degrees(config.exit_angle_deg).unwrap();
        let workspace = *config.robot_with_exit_angle(exit).unwrap().workspace();
        let speed = [20.0, 20f64.to_radians(), 20.0];
        let start = [0.0, 0.0, workspace.insertion_mm.lo()];
        let mut steps =
            Steps::about_the_middle(&workspace, [10.0, 10.0, 10.0], [0.3, 0.9], Some(speed))
                .starting_at(start, 1.0);
        let centre = steps.centre();
        let mut rng = StdRng::seed_from_u64(5);
        let tick_ns = 10_000_000;
        let mut last = start;
        let mut rests = [0u32; 3];
        let mut at_centre_before_steps = false;
        for k in 1..4000u64 {
            let q = steps.setpoint_at(k * tick_ns, &mut rng);
            for j in 0..3 {
                let moved = (q[j] - last[j]).abs();
                assert!(
                    moved <= speed[j] * 0.01 + 1e-9,
                    "joint {j} at tick {k}: {moved}"
                );
                if moved == 0.0 {
                    rests[j] += 1;
                }
            }
            if q == centre {
                at_centre_before_steps = true;
            }
            if k * tick_ns > 10_000_000_000 {
                for j in 0..3 {
                    assert!((q[j] - centre[j]).abs() <= [10.0, 10f64.to_radians(), 10.0][j] + 1e-9);
                }
            }
            last = q;
        }
        assert!(at_centre_before_steps, "the way there ends at the centre");
        assert!(
            rests.iter().all(|r| *r > 1000),
            "each joint rests between steps: {rests:?}"
        );
        let (lo, hi) = (centre[0] - 10.0, centre[0] + 10.0);
        assert!(workspace.translation_mm.lo() <= lo && hi <= workspace.translation_mm.hi());
    }
}
