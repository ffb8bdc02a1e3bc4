//! The navigation's commands: a target that replaces the rest, STOP and
//! EMERGENCY (START_UP, which answers for the drives, is in `drives`).
//!
//! A stop drops the target in hand and the queue, each with a note that says
//! who stopped it. STOP brakes the motors to rest where they can stop from
//! their speed (`drives`); EMERGENCY holds them at their encoders' newest
//! reading (the drives go off: no ramp can follow), and nothing is sent
//! until they are on again.

use nalgebra::Point3;
use robot_model::Joints;
use shared_types::wire::SetpointStatus;

use super::{Command, Controller, TargetSpec};

impl Controller {
    /// The navigation replaces whatever was to be done with `target`.
    pub fn replace_targets(&mut self, target: TargetSpec) {
        self.replace_targets_because(target, "replaced by the navigation");
    }

    /// [`Controller::replace_targets`], the targets dropped noted `why`.
    pub fn replace_targets_because(&mut self, target: TargetSpec, why: &str) {
        self.drop_targets(why);
        self.targets.push_back(target);
    }

    /// Stops at once (STOP, or with `drives_off` EMERGENCY) at `now_ns`:
    /// the target in hand and the queue are dropped. A STOP brakes the
    /// motors to rest where they can stop from their speed (`drives`): the
    /// setpoint returned begins the ramp, the steps after go on with it. An
    /// EMERGENCY's one setpoint holds them at their reading, and no setpoint
    /// follows until [`Controller::start_up`]. A START_UP's self-test under
    /// way ends, unanswered.
    pub fn stop(&mut self, drives_off: bool, now_ns: u64) -> Option<Command> {
        // A START_UP's self-test ends too: its START_UP goes unanswered.
        self.self_test = None;
        let spec = self.active.as_ref().map(|a| a.spec);
        self.drop_targets(if drives_off {
            "stopped by an emergency"
        } else {
            "stopped by the navigation"
        });
        if drives_off {
            self.drives_off = true;
            return self.hold_where_the_motors_are(SetpointStatus::DrivesOff, spec);
        }
        self.begin_brake(SetpointStatus::Holding, spec, true, now_ns);
        if self.brake.is_none() {
            return self.hold_where_the_motors_are(SetpointStatus::Holding, spec);
        }
        self.last_sent = None;
        self.brake_step(0)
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
            .map(|r| Joints::from(r.joints))
            .or(self.command)?;
        Some(self.stand_at(joints, status, spec))
    }

    /// One setpoint of `status` commanding the motors to stand at `joints`
    /// (a hold, a switch, a self-test's step), for `spec` or, with none,
    /// for the tip there; it is the command in force from now.
    pub(super) fn stand_at(
        &mut self,
        joints: robot_model::Joints,
        status: SetpointStatus,
        spec: Option<TargetSpec>,
    ) -> Command {
        self.command = Some(joints);
        self.last_sent = Some((joints, status));
        Command {
            joints,
            status,
            target: spec.unwrap_or(TargetSpec {
                id: 0,
                robot_mm: self.robot.tip(&joints),
                scanner_mm: Point3::origin(),
            }),
            predicted_tip_error_mm: f64::NAN,
            predicted: joints,
        }
    }
}
