//! The joint biases: the joint that tracking measures less what its encoder
//! reads, one per joint, learned from poses acquired while that drive was
//! still, and predicted at a new place from the drive's transmission.
//!
//! Convention: joint = encoder + bias (mm, rad, mm). A joint not yet
//! measured has no bias; the laws take 0 for it, and the encoder law takes
//! 0 for every joint (it runs without tracking).

use robot_model::{BiasChange, MotorPlace, Transmission};

use super::Law;
use crate::fused::{BiasFilter, JointBias, Maturity};

/// The three joints' biases, and what they depend on of the drives' motion.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Biases {
    /// By joint: translation, rotation, insertion.
    pub(super) joints: [JointBias; 3],
    /// The direction each motor was last commanded to move (+1, −1; 0
    /// before it has moved): the side of its backlash it stands on.
    pub(super) motor_side: [f64; 3],
    /// Whether a pose has carried a tip reading: only then is the
    /// insertion's bias measured, and waited for.
    pub(super) tips_seen: bool,
}

/// Where a drive's transmission puts a joint's motor for its goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PredictedPlace {
    /// The motor position (mm, rad).
    pub(super) motor: f64,
    /// The bias predicted there.
    pub(super) bias: f64,
    /// Its standard error.
    pub(super) bias_sigma: f64,
    /// Predicted from a bias measured where the motor stood (not from the
    /// transmission alone).
    pub(super) from_measured: bool,
}

impl Biases {
    /// Each joint's bias, where a still pose has measured it.
    pub(super) fn values(&self) -> [Option<f64>; 3] {
        std::array::from_fn(|j| self.joints[j].value())
    }

    /// The biases `law` runs with: 0 for a joint not yet measured, and for
    /// every joint under the encoder law.
    pub(super) fn in_force(&self, law: Law) -> [f64; 3] {
        std::array::from_fn(|j| {
            if law == Law::Encoders {
                0.0
            } else {
                self.joints[j].value().unwrap_or(0.0)
            }
        })
    }

    /// New encoders (a restarted driver): nothing measured against the old
    /// ones holds.
    pub(super) fn forget(&mut self) {
        for b in &mut self.joints {
            b.forget();
        }
        self.motor_side = [0.0; 3];
    }

    /// Folds a pose's `measured` joints (insertion only with a tip reading),
    /// acquired at `acquired_ns` against `encoders`, into the biases of the
    /// joints that were `still`.
    pub(super) fn measure(
        &mut self,
        measured: [Option<f64>; 3],
        encoders: [f64; 3],
        still: [bool; 3],
        acquired_ns: u64,
        filter: &BiasFilter,
    ) {
        for j in 0..3 {
            if let (Some(q), true) = (measured[j], still[j]) {
                self.joints[j].update(q, encoders[j], acquired_ns, filter);
            }
        }
    }

    /// Whether every observed joint (the insertion only once tips are seen)
    /// has a bias measured since `since_ns` that is mature by `needs`.
    pub(super) fn fresh_since(&self, since_ns: u64, needs: &Maturity) -> bool {
        let observed = if self.tips_seen { 3 } else { 2 };
        (0..observed).all(|j| self.joints[j].fresh_since(since_ns, needs))
    }

    /// Each joint's bias standard error times `sigmas` (0 where unknown):
    /// the margin a last leg stops short by.
    pub(super) fn margins(&self, sigmas: f64) -> [f64; 3] {
        std::array::from_fn(|j| sigmas * self.joints[j].standard_error().unwrap_or(0.0))
    }

    /// The motors were commanded from `previous` to `next`: the side each
    /// moved to.
    pub(super) fn record_moves(&mut self, previous: [f64; 3], next: [f64; 3]) {
        for j in 0..3 {
            let moved = next[j] - previous[j];
            if moved.abs() > 1e-12 {
                self.motor_side[j] = moved.signum();
            }
        }
    }

    /// Where joint `j`'s motor puts the joint on `joint_goal`, by the bias
    /// `transmission` predicts there: from the bias measured where the
    /// motor stands (`from_motor`), or, where none is known with its spread
    /// (the robot's first place), from the transmission alone. `None` where
    /// the transmission has not seen the backlash this move needs.
    pub(super) fn predicted_place(
        &self,
        j: usize,
        transmission: &Transmission,
        from_motor: f64,
        joint_goal: f64,
    ) -> Option<PredictedPlace> {
        let from = MotorPlace {
            encoder: from_motor,
            side: self.motor_side[j],
        };
        let here = self.joints[j].value().zip(self.joints[j].standard_error());
        let predict = |motor: f64| {
            let to = MotorPlace {
                encoder: motor,
                side: (motor - from_motor).signum(),
            };
            match here {
                Some((bias, sigma)) => transmission.bias_change(from, to).map(|c| BiasChange {
                    mean: bias + c.mean,
                    variance: sigma.powi(2) + c.variance,
                }),
                None => transmission.bias_at(to),
            }
        };
        // The bias there depends on where "there" is: a few rounds settle
        // it (the scale error is a few per cent).
        let mut motor = joint_goal - here.map_or(0.0, |(b, _)| b);
        let mut bias = predict(motor)?;
        for _ in 0..2 {
            motor = joint_goal - bias.mean;
            bias = predict(motor)?;
        }
        Some(PredictedPlace {
            motor: joint_goal - bias.mean,
            bias: bias.mean,
            bias_sigma: bias.variance.sqrt(),
            from_measured: here.is_some(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_encoder_law_runs_without_biases_and_others_take_zero_where_unmeasured() {
        let mut biases = Biases::default();
        assert_eq!(biases.in_force(Law::Fused), [0.0; 3]);
        let filter = BiasFilter::of(&robot_model::RobotConfig::default().servo);
        biases.measure(
            [Some(10.5), Some(0.01), None],
            [10.0, 0.0, 40.0],
            [true, true, true],
            1_000,
            &filter,
        );
        assert_eq!(biases.values()[2], None);
        let fused = biases.in_force(Law::Fused);
        assert!((fused[0] - 0.5).abs() < 1e-12, "{fused:?}");
        assert!((fused[1] - 0.01).abs() < 1e-12, "{fused:?}");
        assert_eq!(fused[2], 0.0);
        assert_eq!(biases.in_force(Law::Encoders), [0.0; 3]);
    }

    #[test]
    fn a_joint_that_was_moving_is_not_measured() {
        let mut biases = Biases::default();
        let filter = BiasFilter::of(&robot_model::RobotConfig::default().servo);
        biases.measure(
            [Some(10.5), Some(0.01), Some(41.0)],
            [10.0, 0.0, 40.0],
            [false, true, false],
            1_000,
            &filter,
        );
        assert_eq!(biases.values()[0], None);
        assert!(biases.values()[1].is_some());
        assert_eq!(biases.values()[2], None);
    }

    #[test]
    fn moves_set_each_motors_side_and_standing_still_keeps_it() {
        let mut biases = Biases::default();
        biases.record_moves([0.0, 1.0, 2.0], [1.0, 0.5, 2.0]);
        assert_eq!(biases.motor_side, [1.0, -1.0, 0.0]);
        biases.record_moves([1.0, 0.5, 2.0], [1.0, 0.5, 2.0]);
        assert_eq!(biases.motor_side, [1.0, -1.0, 0.0]);
        biases.forget();
        assert_eq!(biases.motor_side, [0.0; 3]);
    }
}
