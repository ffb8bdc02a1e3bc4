//! Where the loop believes the joints are: each encoder reading corrected
//! by the bias the controller measured against tracking. The encoders read
//! the motors; the joints follow them through a transmission (scale,
//! offset, backlash) that the encoders cannot see. The controller's
//! setpoints carry both the encoder reading they were computed from (by its
//! stamp, `encoders_ns`) and the joints it believes from it
//! (`predicted_joints`): their difference is the bias, which changes
//! slowly, so the newest measured bias corrects every later reading. Only
//! a servo's setpoints carry a belief: a hold's, a brake's or a switch's
//! `predicted_joints` are the motors' own joints, and leave the bias.

use std::collections::VecDeque;

use shared_types::wire::{JointSetpoint, JointState, SetpointStatus};

/// The readings kept to find the one a setpoint was computed from: a
/// quarter of a second of a 1 kHz drive, longer than a setpoint is late.
const READINGS_KEPT: usize = 256;

/// The newest bias, and the readings it may be measured against.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointBelief {
    recent: VecDeque<(u64, [f64; 3])>,
    /// Believed − read, per joint (mm, rad, mm); none before the first
    /// setpoint that names a reading still kept.
    bias: Option<[f64; 3]>,
}

impl JointBelief {
    /// Keeps a complete reading, to be matched by a setpoint.
    pub fn on_reading(&mut self, reading: &JointState) {
        if reading.known_mask & JointState::ALL_KNOWN != JointState::ALL_KNOWN {
            return;
        }
        if self.recent.len() == READINGS_KEPT {
            self.recent.pop_front();
        }
        self.recent.push_back((reading.acquired_ns, reading.joints));
    }

    /// Measures the bias from `setpoint`, if it is a servo's and names a
    /// reading kept.
    pub fn on_setpoint(&mut self, setpoint: &JointSetpoint) {
        let believed = matches!(
            setpoint.status(),
            Some(SetpointStatus::Servo | SetpointStatus::OnTarget | SetpointStatus::OpenLoop)
        );
        if !believed
            || setpoint.encoders_ns == 0
            || setpoint.predicted_joints.iter().any(|v| !v.is_finite())
        {
            return;
        }
        let read = self
            .recent
            .iter()
            .rev()
            .find(|(at, _)| *at == setpoint.encoders_ns);
        if let Some((_, joints)) = read {
            self.bias = Some(std::array::from_fn(|j| {
                setpoint.predicted_joints[j] - joints[j]
            }));
        }
    }

    /// The joints believed at a reading of `read` (itself before any bias
    /// is measured).
    pub fn joints(&self, read: [f64; 3]) -> [f64; 3] {
        match self.bias {
            Some(b) => std::array::from_fn(|j| read[j] + b[j]),
            None => read,
        }
    }

    /// Whether a bias has been measured.
    pub fn corrected(&self) -> bool {
        self.bias.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(at: u64, joints: [f64; 3]) -> JointState {
        JointState::new(at, at, joints)
    }

    fn setpoint(encoders_ns: u64, predicted: [f64; 3]) -> JointSetpoint {
        JointSetpoint {
            encoders_ns,
            ..JointSetpoint::to_joints(1, SetpointStatus::Servo, predicted, encoders_ns)
        }
    }

    #[test]
    fn the_bias_a_setpoint_measured_against_its_reading_corrects_the_later_readings() {
        let mut b = JointBelief::default();
        assert_eq!(b.joints([1.0, 0.1, 2.0]), [1.0, 0.1, 2.0], "none yet");
        b.on_reading(&reading(10, [1.0, 0.1, 2.0]));
        b.on_reading(&reading(11, [1.5, 0.1, 2.0]));
        // Computed from the older reading: the bias is against that one.
        b.on_setpoint(&setpoint(10, [1.2, 0.11, 1.9]));
        assert!(b.corrected());
        let j = b.joints([3.0, 0.2, 5.0]);
        let want = [3.2, 0.21, 4.9];
        assert!((0..3).all(|i| (j[i] - want[i]).abs() < 1e-12), "{j:?}");
        // A setpoint naming no reading kept, or none, leaves it; so does a
        // hold's, whose joints are the motors'.
        b.on_setpoint(&setpoint(99, [9.0; 3]));
        b.on_setpoint(&setpoint(0, [9.0; 3]));
        for status in [
            SetpointStatus::Holding,
            SetpointStatus::DrivesOff,
            SetpointStatus::DrivesOn,
            SetpointStatus::Faulted,
        ] {
            b.on_setpoint(&JointSetpoint {
                status: status as u32,
                ..setpoint(11, [1.5, 0.1, 2.0])
            });
        }
        let again = b.joints([3.0, 0.2, 5.0]);
        assert!((0..3).all(|i| (again[i] - want[i]).abs() < 1e-12));
    }

    #[test]
    fn an_incomplete_reading_is_not_kept_and_old_ones_give_way() {
        let mut b = JointBelief::default();
        let mut partial = reading(5, [1.0; 3]);
        partial.known_mask = 0b011;
        b.on_reading(&partial);
        b.on_setpoint(&setpoint(5, [2.0; 3]));
        assert!(!b.corrected());
        for at in 1..=(READINGS_KEPT as u64 + 1) {
            b.on_reading(&reading(at, [0.0; 3]));
        }
        b.on_setpoint(&setpoint(1, [2.0; 3]));
        assert!(!b.corrected(), "the oldest gave way");
        b.on_setpoint(&setpoint(2, [2.0; 3]));
        assert!(b.corrected());
    }
}
