//! START_UP tests the drives, as a real robot's homing does (design §9,
//! "START_UP's self-test"): from where the motors are, each joint in turn
//! steps a little into its range and back, and the START_UP is answered
//! ready only once every reading has followed both ways. A joint whose
//! reading does not follow within `[faults] start_up_step_ms` is named in a
//! NOT_READY (a frozen encoder, a stalled motor), so it is found at
//! START_UP, not at the first target.

use robot_model::Joints;
use shared_types::wire::{DriveFault, DriveState, SetpointStatus};

use super::drives::DriveNews;
use super::{Command, Controller};
use drive_host::faults::Detected;

/// A self-test under way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SelfTest {
    /// The START_UP it answers.
    seq: u64,
    /// Where the motors were commanded as it began (mm, rad, mm): each
    /// step starts and ends there.
    home: [f64; 3],
    /// What the encoders read then: each step is judged by how far the
    /// reading moved from it (an encoder offset by a jump still follows).
    read_home: [f64; 3],
    /// Each joint's step, signed into its range.
    step: [f64; 3],
    /// The joint stepping, and whether out (or back).
    joint: usize,
    out: bool,
    /// When the step in hand was commanded (ns).
    since_ns: u64,
    /// The drives were off (EMERGENCY) as it began: they are switched off
    /// again if it fails.
    was_off: bool,
}

impl SelfTest {
    /// How far the step in hand goes from `home`.
    fn offset(&self) -> [f64; 3] {
        let mut offset = [0.0; 3];
        if self.out {
            offset[self.joint] = self.step[self.joint];
        }
        offset
    }

    /// Where the step in hand is commanded.
    fn goal(&self) -> [f64; 3] {
        let o = self.offset();
        std::array::from_fn(|j| self.home[j] + o[j])
    }
}

/// What the newest reading says of the step in hand.
enum Step {
    /// Not there yet.
    Waiting,
    /// It followed.
    Followed,
    /// It did not follow in time.
    Failed(Detected),
}

impl Controller {
    /// Whether a START_UP the drives answered is to test them first: the
    /// test is on, and there are encoders that follow this run's setpoints.
    pub(super) fn self_test_applies(&self) -> bool {
        self.options.faults.start_up_test
            && self.monitor.is_driven()
            && self.history.newest().is_some()
            && self.options.mode != super::ServoMode::Tracking
    }

    /// Begins START_UP `seq`'s self-test at `now_ns`: the drives switched
    /// on where the motors are (`drives_on`: after EMERGENCY they must be,
    /// to follow), the first step at the next wake-up.
    pub(super) fn begin_self_test(&mut self, seq: u64, now_ns: u64) -> Option<Command> {
        let read_home = self.history.newest()?.joints;
        // At rest the motors stand at their command, which an encoder
        // offset by a jump does not read; switched off, where they stopped,
        // which the reading says.
        let home = match self.command {
            Some(c) if !self.drives_off => c.to_array(),
            _ => read_home,
        };
        let f = &self.options.faults;
        let size = [
            f.start_up_step_mm,
            f.start_up_step_deg.to_radians(),
            f.start_up_step_mm,
        ];
        let w = self.robot.workspace();
        let ranges = [w.translation_mm, w.rotation_rad, w.insertion_mm];
        // Up, unless that leaves the range.
        let step = std::array::from_fn(|j| {
            if ranges[j].contains(home[j] + size[j]) {
                size[j]
            } else {
                -size[j]
            }
        });
        self.self_test = Some(SelfTest {
            seq,
            home,
            read_home,
            step,
            joint: 0,
            out: true,
            since_ns: now_ns,
            was_off: self.drives_off,
        });
        Some(self.self_test_command(home, SetpointStatus::DrivesOn))
    }

    /// The self-test's part of a wake-up at `now_ns`: `None` without one;
    /// else the setpoint to send, if any.
    pub(super) fn self_test_step(&mut self, now_ns: u64) -> Option<Option<Command>> {
        let mut test = self.self_test?;
        let switched_on = self
            .last_sent
            .is_some_and(|(_, s)| s == SetpointStatus::DrivesOn);
        Some(match self.judge_step(&test, now_ns) {
            Step::Waiting if switched_on => {
                test.since_ns = now_ns;
                self.self_test = Some(test);
                Some(self.self_test_command(test.goal(), SetpointStatus::SelfTest))
            }
            Step::Waiting => None,
            Step::Followed if !test.out && test.joint == 2 => {
                self.self_test = None;
                self.answered_ready(test.seq, now_ns)
            }
            Step::Followed => {
                if test.out {
                    test.out = false;
                } else {
                    test.joint += 1;
                    test.out = true;
                }
                test.since_ns = now_ns;
                self.self_test = Some(test);
                Some(self.self_test_command(test.goal(), SetpointStatus::SelfTest))
            }
            Step::Failed(d) => {
                self.self_test = None;
                self.self_test_failed(&test, d, now_ns)
            }
        })
    }

    /// Whether the newest reading followed the step in hand.
    fn judge_step(&self, test: &SelfTest, now_ns: u64) -> Step {
        let j = test.joint;
        let Some(read) = self.history.newest().map(|r| r.joints) else {
            return Step::Waiting;
        };
        let off = (read[j] - test.read_home[j] - test.offset()[j]).abs();
        if off <= test.step[j].abs() / 2.0 {
            return Step::Followed;
        }
        let waited_ms = now_ns.saturating_sub(test.since_ns) as f64 / 1e6;
        if waited_ms <= self.options.faults.start_up_step_ms {
            return Step::Waiting;
        }
        let fault = if self.monitor.repeating(j) {
            DriveFault::EncoderFreeze
        } else {
            DriveFault::Stall
        };
        let shown = |v: f64| drive_host::faults::shown(j, v);
        Step::Failed(Detected {
            fault,
            joint: Some(j),
            at_ns: now_ns,
            detail: format!(
                "START_UP's self-test: the reading did not follow a step of {} in {waited_ms:.0} ms ({} from it)",
                shown(test.step[j].abs()),
                shown(off),
            ),
        })
    }

    /// The self-test failed: NOT_READY naming the joint, the fault latched
    /// (no target is taken until a START_UP passes), and the motors sent
    /// back where they were (switched off again if they were off).
    fn self_test_failed(&mut self, test: &SelfTest, d: Detected, now_ns: u64) -> Option<Command> {
        self.drive_news.push(DriveNews {
            answers: Some(test.seq),
            note: None,
            state: DriveState::NotReady,
            detected: Some(d.clone()),
            at_ns: now_ns,
        });
        self.faults_seen.push(d.clone());
        if self.fault.is_none() {
            self.fault = Some(d);
        }
        let status = if test.was_off {
            SetpointStatus::DrivesOff
        } else {
            SetpointStatus::SelfTest
        };
        Some(self.self_test_command(test.home, status))
    }

    fn self_test_command(&mut self, joints: [f64; 3], status: SetpointStatus) -> Command {
        self.stand_at(Joints::from(joints), status, None)
    }

    /// Whether a self-test is under way.
    pub fn self_testing(&self) -> bool {
        self.self_test.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::super::stop_tests::{Ideal, MS, far};
    use super::super::{Encoders, Options};
    use super::*;
    use shared_types::wire::DriveState;

    #[test]
    fn start_up_steps_each_joint_into_its_range_and_back_then_answers_ready() {
        let mut r = Ideal::new();
        r.run(20);
        let home = r.motors();
        let on = r.controller.start_up(5, r.now_ns).expect("switched on");
        assert_eq!(on.status, SetpointStatus::DrivesOn);
        assert!(r.controller.self_testing());
        let sent = r.run(100);
        let steps: Vec<[f64; 3]> = sent
            .iter()
            .filter(|c| c.status == SetpointStatus::SelfTest)
            .map(|c| c.joints.to_array())
            .collect();
        assert_eq!(steps.len(), 6, "{sent:?}");
        for (k, s) in steps.iter().enumerate() {
            let (j, out) = (k / 2, k % 2 == 0);
            let moved: Vec<f64> = (0..3).map(|i| s[i] - home[i]).collect();
            let size = if j == 1 { 0.5f64.to_radians() } else { 0.5 };
            for (i, m) in moved.iter().enumerate() {
                let want = if i == j && out { size } else { 0.0 };
                assert!((m - want).abs() < 1e-9, "step {k}: {moved:?}");
            }
        }
        assert!(!r.controller.self_testing());
        let news = r.controller.take_drive_news();
        assert_eq!(
            (news[0].answers, news[0].state),
            (Some(5), DriveState::Ready)
        );
        assert_eq!(r.motors(), home, "back where they were");
        // And a target is taken after it.
        let t = r.target(1, far());
        r.controller.replace_targets(t);
        r.run(5000);
        assert!(r.controller.results()[0].converged);
    }

    /// Runs `r` until its START_UP `seq` is answered: not ready, naming `joint`.
    fn answered_not_ready_naming(r: &mut Ideal, seq: u64, joint: usize) {
        r.run(1500);
        let news = r.controller.take_drive_news();
        let answer = news
            .iter()
            .find(|n| n.answers == Some(seq))
            .expect("answered");
        assert_eq!(answer.state, DriveState::NotReady, "{news:?}");
        assert_eq!(answer.detected.as_ref().and_then(|d| d.joint), Some(joint));
    }

    #[test]
    fn a_start_up_before_a_whole_reading_waits_for_one_and_then_tests() {
        let mut r = Ideal::new();
        // A reading that lacks the insertion (a driver's first, say): the
        // fault checks have seen the drives, the history has nothing to
        // step from.
        let mut partial = shared_types::wire::JointState::new(0, MS, r.motors());
        partial.drive_flags = shared_types::wire::JointState::DRIVEN;
        partial.known_mask &= !(1 << 2);
        assert!(r.controller.on_joint_state_wire(&partial, MS).is_err());
        r.now_ns = MS;
        r.frozen = Some((2, r.motors()[2]));
        assert!(
            r.controller.start_up(7, r.now_ns).is_none(),
            "not answered yet"
        );
        assert!(r.controller.take_drive_news().is_empty());
        // Whole readings come: it is tested, and the frozen insertion found.
        answered_not_ready_naming(&mut r, 7, 2);
    }

    /// A START_UP that comes before the drives' publisher: on its own the
    /// controller takes the robot for one without encoders and answers it
    /// ready, untested; told the drives read (`--encoders expected`), it
    /// waits for their readings and tests them, and a frozen encoder is
    /// found.
    #[test]
    fn a_start_up_before_the_drives_publish_waits_for_them_where_they_are_expected() {
        let untold = {
            let mut r = Ideal::new();
            r.controller.encoder_publisher_exists(false);
            r.frozen = Some((2, r.motors()[2]));
            assert!(r.controller.start_up(7, 0).is_none());
            r.controller.take_drive_news()
        };
        assert!(
            untold
                .iter()
                .any(|n| n.answers == Some(7) && n.state == DriveState::Ready),
            "{untold:?}"
        );
        let mut r = Ideal::with_options(Options {
            encoders: Encoders::Expected,
            ..Options::default()
        });
        r.controller.encoder_publisher_exists(false);
        r.frozen = Some((2, r.motors()[2]));
        assert!(r.controller.start_up(7, 0).is_none(), "not answered yet");
        assert!(r.controller.take_drive_news().is_empty());
        answered_not_ready_naming(&mut r, 7, 2);
    }

    #[test]
    fn a_joint_whose_reading_does_not_follow_is_named_not_ready_and_nothing_moves_after() {
        let mut r = Ideal::new();
        r.run(20);
        let home = r.motors();
        r.frozen = Some((2, home[2]));
        r.controller.start_up(6, r.now_ns).expect("switched on");
        r.run(1500);
        let news = r.controller.take_drive_news();
        let answer = news
            .iter()
            .find(|n| n.answers == Some(6))
            .expect("answered");
        assert_eq!(answer.state, DriveState::NotReady);
        let d = answer.detected.as_ref().expect("what");
        assert_eq!(d.joint, Some(2), "{d:?}");
        assert!(
            d.text()
                .starts_with("insertion: stall: START_UP's self-test"),
            "{}",
            d.text()
        );
        assert_eq!(r.motors(), home, "sent back where they were");
        // The fault stands: a target is not moved to.
        let t = r.target(1, far());
        r.controller.replace_targets(t);
        let moved = r.run(500);
        assert!(
            moved.iter().all(|c| c.status == SetpointStatus::Faulted),
            "{moved:?}"
        );
        assert!(r.controller.fault().is_some());
    }

    #[test]
    fn a_stop_during_the_self_test_ends_it_and_nothing_steps_after() {
        let mut r = Ideal::new();
        r.run(20);
        r.controller.start_up(8, r.now_ns).expect("switched on");
        r.run(2);
        let stop = r.controller.stop(false, r.now_ns);
        assert!(!r.controller.self_testing());
        assert!(
            stop.is_none_or(|c| c.status == SetpointStatus::Holding),
            "{stop:?}"
        );
        let after = r.run(200);
        assert!(
            after.iter().all(|c| c.status != SetpointStatus::SelfTest),
            "{after:?}"
        );
        assert!(
            r.controller
                .take_drive_news()
                .iter()
                .all(|n| n.answers != Some(8)),
            "unanswered"
        );
    }

    #[test]
    fn with_the_self_test_off_start_up_answers_at_once() {
        let mut options = Options::default();
        options.faults.start_up_test = false;
        let mut r = Ideal::with_options(options);
        r.run(20);
        assert!(r.controller.start_up(7, r.now_ns).is_none());
        let news = r.controller.take_drive_news();
        assert_eq!(
            (news[0].answers, news[0].state),
            (Some(7), DriveState::Ready)
        );
    }
}
