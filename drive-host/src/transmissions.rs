//! The drives' transmissions at the host (design §9, "The drive seam";
//! decision 0164): actuator to joint on every reading, joint to actuator on
//! every command, so that everything above the host sees joints.
//!
//! Each is the calibrated scale and offset of one drive
//! ([`SimpleTransmission`]), as ros2_control's
//! `SimpleTransmission` is a reduction and an offset. The backlash stays
//! with the fused servo, which measures where the joint stands at each
//! place: a dead band's output depends on the path the motor came by, and
//! compensating it here would turn every small reversal of a command into a
//! jump of the motor across the band.

use robot_model::{SimpleTransmission, Transmission};
use shared_types::wire::JointState;

/// How each joint follows its motor, as far as the host converts it: by
/// joint, none where no transmission was calibrated (the encoder is then
/// taken for the joint).
/// Small and `Copy`: the host's marks carry it to every reading.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct JointSpace {
    transmissions: [Option<SimpleTransmission>; 3],
    calibrated: bool,
}

impl JointSpace {
    /// Through `transmissions`' scales and offsets, by joint.
    pub fn new(transmissions: [Option<Transmission>; 3]) -> Self {
        Self {
            transmissions: transmissions.map(|t| t.map(|t| t.simple())),
            calibrated: transmissions.iter().any(Option::is_some),
        }
    }

    /// Whether any drive's transmission is applied.
    pub fn calibrated(&self) -> bool {
        self.calibrated
    }

    /// The joints (mm, rad, mm) the encoders `actuator` read.
    pub fn joints(&self, actuator: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|j| {
            self.transmissions[j].map_or(actuator[j], |t| t.joint_from_actuator(actuator[j]))
        })
    }

    /// The encoder positions that put the joints at `joints`: what the
    /// drives are commanded.
    pub fn actuator(&self, joints: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|j| {
            self.transmissions[j].map_or(joints[j], |t| t.actuator_from_joint(joints[j]))
        })
    }

    /// Puts `reading` in joint space: its encoders kept as
    /// `actuator_joints`, its joints converted and flagged
    /// [`JointState::TRANSMITTED`] where any transmission is applied.
    pub fn convert(&self, reading: &mut JointState) {
        reading.actuator_joints = reading.joints;
        if self.calibrated() {
            reading.joints = self.joints(reading.joints);
            reading.drive_flags |= JointState::TRANSMITTED;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use robot_model::Joint;

    fn transmission(joint: Joint, scale: f64, offset: f64) -> Transmission {
        Transmission {
            joint,
            scale,
            scale_sigma: 0.001,
            offset,
            offset_sigma: 0.05,
            scale_offset_correlation: None,
            backlash: Some(0.1),
            backlash_sigma: Some(0.02),
        }
    }

    #[test]
    fn a_reading_is_converted_flagged_and_keeps_its_encoders() {
        let space = JointSpace::new([
            Some(transmission(Joint::Translation, 0.98, 1.2)),
            None,
            Some(transmission(Joint::Insertion, 1.02, -0.5)),
        ]);
        let mut r = JointState::new(1, 10, [10.0, 0.2, 40.0]);
        space.convert(&mut r);
        assert!(r.transmitted());
        assert_eq!(r.actuator_joints, [10.0, 0.2, 40.0]);
        assert!((r.joints[0] - (0.98 * 10.0 + 1.2)).abs() < 1e-12);
        assert_eq!(r.joints[1], 0.2, "no transmission: the encoder");
        assert!((r.joints[2] - (1.02 * 40.0 - 0.5)).abs() < 1e-12);
        let back = space.actuator(r.joints);
        for j in 0..3 {
            assert!((back[j] - r.actuator_joints[j]).abs() < 1e-12, "{back:?}");
        }
    }

    #[test]
    fn without_transmissions_a_reading_is_its_encoders_unflagged() {
        let mut r = JointState::new(1, 10, [10.0, 0.2, 40.0]);
        JointSpace::default().convert(&mut r);
        assert!(!r.transmitted());
        assert_eq!(
            (r.joints, r.actuator_joints),
            ([10.0, 0.2, 40.0], [10.0, 0.2, 40.0])
        );
        assert_eq!(
            JointSpace::default().actuator([1.0, 2.0, 3.0]),
            [1.0, 2.0, 3.0]
        );
    }
}
