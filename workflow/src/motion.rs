//! The motions the workflow asks of the controller (align, insert, both, a
//! retract first where the needle would otherwise move sideways in tissue)
//! and how each ending is told to the navigation.

use igtl::status_code;
use robot_model::Joints;

use super::{
    Action, Dialect, Motion, MotionKind, Output, Phase, RobotTarget, Sideways, Workflow, status,
};

impl Workflow {
    /// Starts `kind` toward the accepted target, or first a retract where
    /// the needle is if `kind` would move it sideways while it is in.
    pub(crate) fn start_motion(&mut self, kind: MotionKind, out: &mut Output) {
        let sideways = match kind {
            MotionKind::Align => Some(Sideways::Align),
            MotionKind::AlignAndInsert => Some(Sideways::AlignAndInsert),
            MotionKind::Retract(_) | MotionKind::Insert | MotionKind::Withdraw => None,
        };
        match (sideways, &self.target, self.tracked) {
            (Some(then), Some(target), Some(now))
                if self.needle_in_and_moving_sideways(&now, &target.joints) =>
            {
                self.start_motion_as_is(MotionKind::Retract(then), out)
            }
            _ => self.start_motion_as_is(kind, out),
        }
    }

    /// Whether the needle is in (at `now`) and the motion to `to` would
    /// move it sideways.
    pub(crate) fn needle_in_and_moving_sideways(&self, now: &Joints, to: &Joints) -> bool {
        self.retract
            .needle_in_and_moving_sideways(now, to, self.least_insertion_mm())
    }

    pub(crate) fn start_motion_as_is(&mut self, kind: MotionKind, out: &mut Output) {
        let Some(target) = &self.target else {
            return;
        };
        let least_insertion = self.least_insertion_mm();
        let robot_mm = match kind {
            MotionKind::Retract(_) | MotionKind::Withdraw => {
                // Where the needle is: a retract is started only with a tracked needle.
                let now = self.tracked.unwrap_or(target.joints);
                self.robot.tip(&Joints {
                    insertion_mm: least_insertion,
                    ..now
                })
            }
            MotionKind::Align => {
                let q = Joints {
                    insertion_mm: least_insertion,
                    ..target.joints
                };
                self.robot.tip(&q)
            }
            MotionKind::Insert | MotionKind::AlignAndInsert => target.robot_mm,
        };
        // The controller's report names each motion by its target and kind.
        let label = match kind {
            MotionKind::Retract(_) => format!("{} retract", target.label),
            MotionKind::Withdraw => format!("{} retract needle", target.label),
            MotionKind::Align => format!("{} align", target.label),
            MotionKind::Insert => format!("{} insert", target.label),
            MotionKind::AlignAndInsert => target.label.clone(),
        };
        let id = self.fresh_id();
        self.motion = Some(Motion {
            id,
            kind,
            // The first position goes out with the first tick.
            last_position_ns: None,
        });
        let target = RobotTarget {
            id,
            label,
            robot_mm,
        };
        out.actions.push(match kind {
            MotionKind::Insert => Action::Insert(target),
            MotionKind::Retract(_) | MotionKind::Withdraw if self.needle_standoff_mm.is_some() => {
                Action::Withdraw(target)
            }
            _ => Action::Move(target),
        });
    }

    /// RETRACT_NEEDLE: the motion in hand ends, and the needle goes back to
    /// its least insertion where it is (out of tissue, with `[needle]`),
    /// its position streamed as it goes. Answered at once with STATUS
    /// RETRACT_NEEDLE: OK, or why not (no target or no tracked needle yet,
    /// the drives off or faulted).
    pub(crate) fn on_retract_needle(&mut self, out: &mut Output) {
        let refused = if self.drives_off {
            Some((
                status_code::DEVICE_NOT_READY,
                "the drives are off".to_string(),
            ))
        } else if let Some(fault) = &self.drive_fault {
            Some((status_code::HARDWARE_FAULT, format!("drive fault: {fault}")))
        } else if self.target.is_none() || self.tracked.is_none() {
            Some((
                status_code::DEVICE_NOT_READY,
                "no needle to retract: no target accepted, or the loop has not reported the needle"
                    .to_string(),
            ))
        } else {
            None
        };
        if let Some((code, why)) = refused {
            self.report
                .note(format!("{}: refused: {why}", super::RETRACT_NEEDLE));
            out.replies.push(status(
                super::RETRACT_NEEDLE,
                code,
                0,
                super::error_name(code),
                why,
            ));
            return;
        }
        let (moving, _) = self.end_motion();
        if moving {
            out.actions.push(Action::Stop);
        }
        self.reached = false;
        let least = self.least_insertion_mm();
        out.replies.push(status(
            super::RETRACT_NEEDLE,
            status_code::OK,
            0,
            "",
            format!("retracting the needle to {least:.1} mm"),
        ));
        self.start_motion_as_is(MotionKind::Withdraw, out);
    }

    /// Ends the motion in hand, if any (the robot is told by the action that
    /// follows: a new motion, or a hold). Returns whether one was in hand,
    /// and whether it was toward the target, which sends its last position
    /// once the replies to what ended it are out.
    pub(crate) fn end_motion(&mut self) -> (bool, bool) {
        let Some(m) = self.motion.take() else {
            return (false, false);
        };
        self.report.motions_not_converged += 1;
        self.report.note(format!(
            "motion {} ({:?}) ended before converging",
            m.id, m.kind
        ));
        (true, m.kind.streams_position())
    }

    /// The controller says how target `id` ended: the replies, and after a
    /// retract that converged, the motion it made way for.
    pub fn on_motion_ended(&mut self, id: u32, converged: bool) -> Output {
        let mut out = Output::default();
        let Some(m) = self.motion.filter(|m| m.id == id) else {
            return out;
        };
        self.motion = None;
        if converged {
            self.report.motions_converged += 1;
        } else {
            self.report.motions_not_converged += 1;
        }
        self.report.note(format!(
            "motion {id} ({:?}) {}",
            m.kind,
            if converged {
                "converged"
            } else {
                "did not converge"
            }
        ));
        match m.kind {
            MotionKind::Retract(then) => {
                if converged {
                    self.start_motion_as_is(then.kind(), &mut out);
                } else {
                    let phase = match then {
                        Sideways::Align => "TARGETING",
                        Sideways::AlignAndInsert => "MOVE_TO_TARGET",
                    };
                    out.replies.push(status(
                        phase,
                        status_code::TIME_OUT,
                        0,
                        "TIME_OUT",
                        "the needle did not retract before the alignment".into(),
                    ));
                }
            }
            MotionKind::Align => {
                self.aligned = converged;
                if !converged {
                    out.replies.push(status(
                        "TARGETING",
                        status_code::TIME_OUT,
                        0,
                        "TIME_OUT",
                        "the alignment did not converge".into(),
                    ));
                }
            }
            MotionKind::Withdraw => {
                if !converged {
                    out.replies.push(status(
                        super::RETRACT_NEEDLE,
                        status_code::TIME_OUT,
                        0,
                        "TIME_OUT",
                        "the needle did not retract".into(),
                    ));
                }
                out.replies.push(self.current_position());
            }
            MotionKind::Insert | MotionKind::AlignAndInsert => {
                self.reached = converged;
                if m.kind == MotionKind::AlignAndInsert {
                    self.aligned = converged;
                }
                if !converged {
                    out.replies.push(status(
                        "MOVE_TO_TARGET",
                        status_code::TIME_OUT,
                        0,
                        "TIME_OUT",
                        "the needle did not converge on the target".into(),
                    ));
                } else if self.dialect == Dialect::Brp2013 {
                    out.replies.push(self.ok(Phase::MoveToTarget));
                }
                out.replies.push(self.current_position());
            }
        }
        out
    }
}
