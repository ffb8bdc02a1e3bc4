//! The navigation's commands: a target that replaces the rest, STOP and
//! EMERGENCY (START_UP, which answers for the drives, is in `drives`).
//!
//! A stop drops the target in hand and the queue, each with a note that says
//! who stopped it, and sends one setpoint that holds the motors at their
//! encoders' newest reading (or the last command, without encoders). With
//! the drives off nothing is sent until they are on again.

use nalgebra::Point3;
use shared_types::wire::SetpointStatus;

use super::{Command, Controller, TargetSpec, joints_of};

impl Controller {
    /// The navigation replaces whatever was to be done with `target`.
    pub fn replace_targets(&mut self, target: TargetSpec) {
        self.drop_targets("replaced by the navigation");
        self.targets.push_back(target);
    }

    /// Stops at once (STOP, or with `drives_off` EMERGENCY): the target in
    /// hand and the queue are dropped, and the one setpoint returned holds
    /// the motors at their own encoder reading (or the last command). With
    /// the drives off, no setpoint follows until [`Controller::start_up`].
    pub fn stop(&mut self, drives_off: bool) -> Option<Command> {
        let spec = self.active.as_ref().map(|a| a.spec);
        self.drop_targets(if drives_off {
            "stopped by an emergency"
        } else {
            "stopped by the navigation"
        });
        self.drives_off |= drives_off;
        let status = if drives_off {
            SetpointStatus::DrivesOff
        } else {
            SetpointStatus::Holding
        };
        self.hold_where_the_motors_are(status, spec)
    }

    /// Whether the drives are off.
    pub fn drives_off(&self) -> bool {
        self.drives_off
    }

    /// One setpoint of `status` holding the motors at their encoders'
    /// newest reading (or the last command, without encoders), for `spec`
    /// or, with no target in hand, for the tip where it is.
    pub(super) fn hold_where_the_motors_are(
        &mut self,
        status: SetpointStatus,
        spec: Option<TargetSpec>,
    ) -> Option<Command> {
        let joints = self
            .history
            .newest()
            .map(|r| joints_of(r.joints))
            .or(self.command)?;
        self.command = Some(joints);
        self.last_sent = Some((joints, status));
        Some(Command {
            joints,
            status,
            target: spec.unwrap_or(TargetSpec {
                id: 0,
                robot_mm: self.robot.tip(&joints),
                scanner_mm: Point3::origin(),
            }),
            predicted_tip_error_mm: f64::NAN,
            predicted: joints,
        })
    }
}
