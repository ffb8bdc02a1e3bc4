//! What the navigation sends to aim with: the Z-frame registration
//! (`CLB_`), a target (`TGT_`) and POINT lists of targets.

use igtl::{Content, status_code};
use nalgebra::Point3;
use robot_model::needle_frame;

use super::{
    Accepted, Action, Dialect, MotionKind, Output, Phase, Reply, RobotTarget, SUBCODE_OUT_OF_REACH,
    Workflow, device, discrepancy, error_name, rigid, status, transform_content,
};

impl Workflow {
    pub(crate) fn on_calibration(&mut self, id: &str, matrix: &[[f32; 4]; 3], out: &mut Output) {
        out.replies.push(Reply {
            device: device("ACK_", id),
            content: Content::Transform { matrix: *matrix },
        });
        if self.phase != Phase::Calibration {
            let why = format!(
                "a calibration is taken in CALIBRATION; the robot is in {}",
                self.phase
            );
            self.report.note(format!("CLB_{id}: {why}"));
            out.replies.push(status(
                "CALIBRATION",
                status_code::ACCESS_DENIED,
                0,
                "ACCESS_DENIED",
                why,
            ));
            return;
        }
        match rigid(matrix) {
            Err(why) => {
                let why = format!("CLB_{id} is not a rigid transform, not used: {why}");
                self.report.note(why.clone());
                out.replies.push(status(
                    "CALIBRATION",
                    status_code::CONFIG_ERROR,
                    0,
                    "CONFIG_ERROR",
                    why,
                ));
            }
            Ok(image_from_zframe) => {
                let image_from_robot = image_from_zframe * self.frames.robot_from_zframe.inverse();
                let (mm, deg) =
                    discrepancy(&(image_from_robot * self.frames.scanner_from_robot.inverse()));
                self.image_from_robot = Some(image_from_robot);
                // A target given in the frame before is not one in this.
                self.target = None;
                self.aligned = false;
                self.reached = false;
                let text = format!(
                    "Z-frame registration accepted; it differs from the tracked calibration by {mm:.3} mm and {deg:.3}° (image and scanner taken as one frame)"
                );
                self.report.note(format!("CLB_{id}: {text}"));
                out.replies
                    .push(status("CALIBRATION", status_code::OK, 0, "", text));
            }
        }
    }

    pub(crate) fn on_target(&mut self, id: &str, matrix: &[[f32; 4]; 3], out: &mut Output) {
        out.replies.push(Reply {
            device: device("ACK_", id),
            content: Content::Transform { matrix: *matrix },
        });
        let refuse = |this: &mut Self, out: &mut Output, code: u16, subcode: i64, why: String| {
            this.report.targets_refused += 1;
            this.report.note(format!("TGT_{id} refused: {why}"));
            out.replies
                .push(status("TARGET", code, subcode, error_name(code), why));
        };
        if !matches!(self.phase, Phase::Targeting | Phase::MoveToTarget) {
            let why = format!(
                "targets are taken in TARGETING or MOVE_TO_TARGET; the robot is in {}",
                self.phase
            );
            return refuse(self, out, status_code::ACCESS_DENIED, 0, why);
        }
        let Some(image_from_robot) = self.image_from_robot else {
            let why = "no calibration has been accepted (CLB_ in CALIBRATION)".to_string();
            return refuse(self, out, status_code::DEVICE_NOT_READY, 0, why);
        };
        let p = [matrix[0][3], matrix[1][3], matrix[2][3]].map(f64::from);
        if p.iter().any(|v| !v.is_finite()) {
            let why = "the target's position is not finite".to_string();
            return refuse(self, out, status_code::CONFIG_ERROR, 0, why);
        }
        // A new target ends the motion in hand, whatever becomes of it.
        let (moving, last_position) = self.end_motion();
        if moving {
            out.actions.push(Action::Stop);
        }
        self.target = None;
        self.aligned = false;
        self.reached = false;
        let robot_mm = image_from_robot.inverse() * Point3::from(p);
        match self.robot.reach(&robot_mm) {
            Err(refusal) => {
                let why = format!("out of reach: {refusal}");
                refuse(
                    self,
                    out,
                    status_code::CONFIG_ERROR,
                    SUBCODE_OUT_OF_REACH,
                    why,
                )
            }
            Ok(joints) => {
                self.report.targets_accepted += 1;
                self.report.note(format!(
                    "TGT_{id} accepted: robot frame ({:.2}, {:.2}, {:.2}) mm; translation {:.2} mm, rotation {:.2}°, insertion {:.2} mm",
                    robot_mm.x,
                    robot_mm.y,
                    robot_mm.z,
                    joints.translation_mm,
                    joints.rotation_rad.to_degrees(),
                    joints.insertion_mm
                ));
                out.replies
                    .push(status("TARGET", status_code::OK, 0, "", String::new()));
                let pose = image_from_robot * needle_frame(&joints, self.robot.exit_angle());
                out.replies.push(Reply {
                    device: "TARGET".into(),
                    content: transform_content(&pose),
                });
                self.target = Some(Accepted {
                    label: id.to_string(),
                    robot_mm,
                    joints,
                });
                if self.phase == Phase::Targeting && self.dialect == Dialect::Brp2021 {
                    // The needle stays out until MOVE_TO_TARGET; with a drive
                    // fault latched, nothing moves.
                    if self.refuse_for_fault(Phase::Targeting, out).is_none() {
                        self.start_motion(MotionKind::Align, out);
                    }
                }
            }
        }
        if last_position {
            out.replies.push(self.current_position());
        }
    }

    pub(crate) fn on_point_list(
        &mut self,
        name: &str,
        points: &[igtl::PointElement],
        out: &mut Output,
    ) {
        let reply_device = device("ACK_", name);
        if self.phase != Phase::Undefined {
            let why = format!(
                "a point list is a target queue only outside a BRP session; the robot is in {}",
                self.phase
            );
            self.report.note(format!("POINT {name}: {why}"));
            out.replies.push(status(
                &reply_device,
                status_code::ACCESS_DENIED,
                0,
                "ACCESS_DENIED",
                why,
            ));
            return;
        }
        if let Some((i, p)) = points
            .iter()
            .enumerate()
            .find(|(_, p)| p.position.iter().any(|v| !v.is_finite()))
        {
            let why = format!("point {i} ({:?}) has a position that is not finite", p.name);
            self.report.note(format!("POINT {name}: {why}"));
            out.replies.push(status(
                &reply_device,
                status_code::CONFIG_ERROR,
                0,
                "CONFIG_ERROR",
                why,
            ));
            return;
        }
        let robot_from_nav = self.nav_from_robot().inverse();
        let targets: Vec<RobotTarget> = points
            .iter()
            .enumerate()
            .map(|(i, p)| RobotTarget {
                id: self.fresh_id(),
                label: if p.name.is_empty() {
                    format!("{name}-{i}")
                } else {
                    p.name.clone()
                },
                robot_mm: robot_from_nav * Point3::from(p.position.map(f64::from)),
            })
            .collect();
        let text = format!("{} targets queued", targets.len());
        self.report.note(format!("POINT {name}: {text}"));
        out.replies
            .push(status(&reply_device, status_code::OK, 0, "", text));
        out.actions.push(Action::Queue(targets));
    }
}
