//! A drive's transmission: how the joint follows its motor, and what that
//! says of the encoder-to-joint bias at a place no pose has measured yet.
//!
//! The model is the simulated plant's actuator, and what temporal
//! calibration fits (`registration temporal-calibrate`):
//! `joint = scale · encoder + offset − side · backlash / 2`, where `side` is
//! the direction the motor last moved (+1 up, −1 down). The bias
//! `joint − encoder` is then `(scale − 1) · encoder + offset − side ·
//! backlash / 2`, so its change between two places needs only the scale and
//! the backlash: the offset, the least well known term, cancels.

/// One drive's transmission, as temporal calibration measures it. Offsets
/// and backlash in the joint's display unit (mm; ° for rotation), with
/// standard errors.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Transmission {
    /// The joint it moves.
    pub joint: crate::Joint,
    /// Joint travel per encoder unit.
    pub scale: f64,
    /// Its standard error.
    pub scale_sigma: f64,
    /// The joint where the encoder reads 0, midway between the two
    /// directions.
    pub offset: f64,
    /// Its standard error.
    pub offset_sigma: f64,
    /// The correlation of the scale's and the offset's errors (the offset
    /// is where the encoder reads 0, often far from where the drive was
    /// recorded, so the two are strongly anti-correlated there); none
    /// where not known.
    #[serde(default)]
    pub scale_offset_correlation: Option<f64>,
    /// The dead band between the drive's two directions; none when the
    /// motor was not seen to move both ways.
    pub backlash: Option<f64>,
    /// Its standard error.
    pub backlash_sigma: Option<f64>,
}

/// A drive's scale and offset (mm or rad), as ros2_control's
/// `SimpleTransmission` is a reduction and an offset: what the drive host
/// reads and commands the drive through. The backlash is left out on
/// purpose: it is a dead band, whose output depends on the path the motor
/// came by, not on where it is (decision 0164).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimpleTransmission {
    /// Joint travel per encoder unit.
    pub scale: f64,
    /// The joint where the encoder reads 0 (mm, rad).
    pub offset: f64,
}

impl SimpleTransmission {
    /// The joint (mm, rad) where the encoder reads `actuator`.
    pub fn joint_from_actuator(&self, actuator: f64) -> f64 {
        self.scale * actuator + self.offset
    }

    /// The encoder reading (mm, rad) that puts the joint at `joint`.
    pub fn actuator_from_joint(&self, joint: f64) -> f64 {
        (joint - self.offset) / self.scale
    }
}

/// Where a motor stands, as far as the bias there depends on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorPlace {
    /// Its encoder reading (mm, rad).
    pub encoder: f64,
    /// The direction it last moved: +1 up, −1 down, 0 not known (either,
    /// equally likely).
    pub side: f64,
}

/// A predicted change of the bias (mm, rad), with its variance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasChange {
    /// The change expected.
    pub mean: f64,
    /// Its variance, from the transmission's standard errors and from a
    /// side not known.
    pub variance: f64,
}

impl Transmission {
    /// The bias at `place` by the transmission alone, for a joint whose
    /// bias no pose has measured anywhere yet. Less sure than
    /// [`Transmission::bias_change`] from a measured place: the offset's
    /// error counts, and the scale's grows with the distance from the
    /// encoder's zero, less their correlation where it is known (without
    /// it, the variance errs on the large side).
    pub fn bias_at(&self, place: MotorPlace) -> Option<BiasChange> {
        let offset = self.joint.from_display_units(self.offset);
        let offset_sigma = self.joint.from_display_units(self.offset_sigma);
        let side = self.side_term(place)?;
        Some(BiasChange {
            mean: offset + (self.scale - 1.0) * place.encoder + side.mean,
            variance: offset_sigma.powi(2)
                + (self.scale_sigma * place.encoder).powi(2)
                + 2.0
                    * self.scale_offset_correlation.unwrap_or(0.0)
                    * self.scale_sigma
                    * place.encoder
                    * offset_sigma
                + side.variance,
        })
    }

    /// Its scale and offset alone, in the joint's internal units: what the
    /// drive host applies ([`SimpleTransmission`]).
    pub fn simple(&self) -> SimpleTransmission {
        SimpleTransmission {
            scale: self.scale,
            offset: self.joint.from_display_units(self.offset),
        }
    }

    /// What is left of this transmission to learn once readings come
    /// through it ([`Transmission::simple`]): a scale of 1 and
    /// an offset of 0, with this one's errors carried over, and the
    /// backlash as it was (the readings do not take it out). For the fused
    /// servo, whose encoders are then the host's joint readings: the bias
    /// it predicts is centred on 0, as uncertain as before.
    ///
    /// With `a = (r − ô) / ŝ` the residual bias at reading `r` is
    /// `(δs / ŝ) · r + (δo − δs · ô / ŝ)`; the errors and their correlation
    /// follow from that (a correlation not known is taken as 0, as
    /// [`Transmission::bias_at`] takes it; the residual's own is then
    /// known, since the offset moved).
    pub fn residual(&self) -> Transmission {
        let k = self.offset / self.scale;
        let rho = self.scale_offset_correlation.unwrap_or(0.0);
        let scale_sigma = self.scale_sigma / self.scale;
        let offset_var = self.offset_sigma.powi(2) + (k * self.scale_sigma).powi(2)
            - 2.0 * k * rho * self.scale_sigma * self.offset_sigma;
        let offset_sigma = offset_var.max(0.0).sqrt();
        let covariance = rho * self.scale_sigma * self.offset_sigma / self.scale
            - self.scale_sigma.powi(2) * k / self.scale;
        let spread = scale_sigma * offset_sigma;
        let scale_offset_correlation = Some(if spread > 0.0 {
            (covariance / spread).clamp(-1.0, 1.0)
        } else {
            0.0
        });
        Transmission {
            joint: self.joint,
            scale: 1.0,
            scale_sigma,
            offset: 0.0,
            offset_sigma,
            scale_offset_correlation,
            backlash: self.backlash,
            backlash_sigma: self.backlash_sigma,
        }
    }

    /// Half the backlash and its standard error (mm, rad), if measured.
    fn half_backlash(&self) -> Option<(f64, f64)> {
        let internal = |v: f64| self.joint.from_display_units(v) / 2.0;
        Some((
            internal(self.backlash?),
            internal(self.backlash_sigma.unwrap_or(0.0)),
        ))
    }

    /// `−side · backlash / 2` at `place`, with its variance.
    fn side_term(&self, place: MotorPlace) -> Option<BiasChange> {
        let (half, half_sigma) = self.half_backlash()?;
        let unknown = if place.side == 0.0 { 1.0 } else { 0.0 };
        Some(BiasChange {
            mean: -place.side * half,
            variance: half.powi(2) * unknown + half_sigma.powi(2),
        })
    }

    /// How the bias changes when the motor goes from `from` to `to`; `None`
    /// when that crosses a backlash this transmission has not measured (a
    /// side changes or is not known, and the calibration never saw the
    /// motor turn back). The scale's and the backlash's errors are taken as
    /// independent.
    pub fn bias_change(&self, from: MotorPlace, to: MotorPlace) -> Option<BiasChange> {
        let travel = to.encoder - from.encoder;
        let scale_part = BiasChange {
            mean: (self.scale - 1.0) * travel,
            variance: (self.scale_sigma * travel).powi(2),
        };
        let sides_known_equal = from.side != 0.0 && from.side == to.side;
        if sides_known_equal {
            return Some(scale_part);
        }
        let (half, half_sigma) = self.half_backlash()?;
        // A side not known is ±1: mean 0, variance 1.
        let unknown = |s: f64| if s == 0.0 { 1.0 } else { 0.0 };
        let side_mean = to.side - from.side;
        let side_var = unknown(from.side) + unknown(to.side);
        Some(BiasChange {
            mean: scale_part.mean - side_mean * half,
            variance: scale_part.variance
                + half.powi(2) * side_var
                + half_sigma.powi(2) * (side_mean.powi(2) + side_var),
        })
    }
}

/// Why a set of transmissions is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransmissionError {
    /// Two transmissions for one joint.
    #[error("{0}: given twice")]
    Duplicate(crate::Joint),
    /// A value that no drive has.
    #[error("{joint}: {field} = {value}: {expected}")]
    Invalid {
        /// The joint.
        joint: crate::Joint,
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
}

/// Each joint's transmission, where one is given, in the index order of
/// joint arrays ([`crate::Joint::ALL`]); refuses a joint given twice and a
/// value no drive has, by joint and field.
pub fn transmissions_by_joint(
    list: &[Transmission],
) -> Result<[Option<Transmission>; 3], TransmissionError> {
    let mut out = [None; 3];
    for t in list {
        let invalid = |field, value: f64, expected| TransmissionError::Invalid {
            joint: t.joint,
            field,
            value,
            expected,
        };
        if !(t.scale.is_finite() && t.scale > 0.0) {
            return Err(invalid("scale", t.scale, "a finite number > 0"));
        }
        if !t.offset.is_finite() {
            return Err(invalid("offset", t.offset, "a finite number"));
        }
        if let Some(r) = t
            .scale_offset_correlation
            .filter(|r| !(-1.0..=1.0).contains(r))
        {
            return Err(invalid("scale_offset_correlation", r, "a number in −1 … 1"));
        }
        let non_negative = [
            ("scale_sigma", Some(t.scale_sigma)),
            ("offset_sigma", Some(t.offset_sigma)),
            ("backlash", t.backlash),
            ("backlash_sigma", t.backlash_sigma),
        ];
        for (field, value) in non_negative {
            if let Some(v) = value.filter(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(invalid(field, v, "a finite number ≥ 0"));
            }
        }
        let slot = &mut out[t.joint.index()];
        if slot.replace(*t).is_some() {
            return Err(TransmissionError::Duplicate(t.joint));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Joint;

    fn insertion() -> Transmission {
        Transmission {
            joint: Joint::Insertion,
            scale: 1.015,
            scale_sigma: 0.002,
            offset: 0.4,
            offset_sigma: 0.1,
            scale_offset_correlation: None,
            backlash: Some(0.15),
            backlash_sigma: Some(0.03),
        }
    }

    fn at(encoder: f64, side: f64) -> MotorPlace {
        MotorPlace { encoder, side }
    }

    /// The bias the model gives at a place.
    fn bias(t: &Transmission, p: MotorPlace) -> f64 {
        let k = t.joint.from_display_units(1.0);
        (t.scale - 1.0) * p.encoder + t.offset * k - p.side * t.backlash.unwrap() * k / 2.0
    }

    #[test]
    fn the_change_is_the_models_difference_and_grows_uncertain_with_the_travel() {
        let t = insertion();
        for (from, to) in [
            (at(40.0, 1.0), at(60.0, 1.0)),
            (at(60.0, 1.0), at(45.0, -1.0)),
            (at(30.0, -1.0), at(70.0, 1.0)),
        ] {
            let c = t.bias_change(from, to).unwrap();
            assert!((c.mean - (bias(&t, to) - bias(&t, from))).abs() < 1e-12);
        }
        let near = t.bias_change(at(40.0, 1.0), at(42.0, 1.0)).unwrap();
        let far = t.bias_change(at(40.0, 1.0), at(60.0, 1.0)).unwrap();
        assert!((far.variance.sqrt() - 0.002 * 20.0).abs() < 1e-12);
        assert!(near.variance < far.variance);
        // Turning back adds the backlash's own uncertainty.
        let back = t.bias_change(at(60.0, 1.0), at(40.0, -1.0)).unwrap();
        assert!((back.variance - (far.variance + 0.015f64.powi(2) * 4.0)).abs() < 1e-12);
    }

    #[test]
    fn an_unknown_side_costs_half_the_backlash_and_an_unmeasured_one_refuses() {
        let t = insertion();
        let c = t.bias_change(at(40.0, 0.0), at(40.0, 1.0)).unwrap();
        assert!((c.mean + 0.075).abs() < 1e-12, "{c:?}");
        assert!(c.variance.sqrt() >= 0.075, "{c:?}");
        let rotation = Transmission {
            joint: Joint::Rotation,
            backlash: Some(0.2),
            backlash_sigma: Some(0.0),
            ..insertion()
        };
        let c = rotation.bias_change(at(0.0, -1.0), at(0.0, 1.0)).unwrap();
        assert!(
            (c.mean + 0.2f64.to_radians()).abs() < 1e-12,
            "degrees in, radians out"
        );
        let one_way = Transmission {
            backlash: None,
            backlash_sigma: None,
            ..insertion()
        };
        assert!(one_way.bias_change(at(40.0, 1.0), at(50.0, 1.0)).is_some());
        assert_eq!(one_way.bias_change(at(50.0, 1.0), at(40.0, -1.0)), None);
        assert_eq!(one_way.bias_change(at(50.0, 0.0), at(60.0, 1.0)), None);
    }

    #[test]
    fn the_bias_at_a_place_is_the_model_with_the_offsets_error_counted() {
        let t = insertion();
        let c = t.bias_at(at(50.0, 1.0)).unwrap();
        assert!((c.mean - bias(&t, at(50.0, 1.0))).abs() < 1e-12);
        let expected = 0.1f64.powi(2) + (0.002f64 * 50.0).powi(2) + 0.015f64.powi(2);
        assert!((c.variance - expected).abs() < 1e-12, "{c:?}");
        let unknown = t.bias_at(at(50.0, 0.0)).unwrap();
        assert!((unknown.variance - expected - 0.075f64.powi(2)).abs() < 1e-12);
        let one_way = Transmission {
            backlash: None,
            ..t
        };
        assert_eq!(one_way.bias_at(at(50.0, 1.0)), None);
        // Fully anti-correlated, at 50 mm the scale's error (0.002 · 50)
        // undoes the offset's (0.1): only the backlash's is left.
        let correlated = Transmission {
            scale_offset_correlation: Some(-1.0),
            ..t
        };
        let c = correlated.bias_at(at(50.0, 1.0)).unwrap();
        assert!((c.variance - 0.015f64.powi(2)).abs() < 1e-12, "{c:?}");
    }

    #[test]
    fn a_reading_goes_to_the_joint_and_back_by_the_scale_and_the_offset() {
        let t = insertion().simple();
        assert!((t.joint_from_actuator(40.0) - (1.015 * 40.0 + 0.4)).abs() < 1e-12);
        for a in [-20.0, 0.0, 37.5, 90.0] {
            assert!((t.actuator_from_joint(t.joint_from_actuator(a)) - a).abs() < 1e-12);
        }
        let rotation = Transmission {
            joint: Joint::Rotation,
            offset: 0.5,
            ..insertion()
        };
        assert!(
            (rotation.simple().joint_from_actuator(0.0) - 0.5f64.to_radians()).abs() < 1e-15,
            "the offset in degrees, the joint in radians"
        );
    }

    /// Through its readings, the residual predicts the bias centred on the
    /// side's term alone, and exactly as uncertain as the full model at the
    /// motor behind the reading (both are the same linear function of the
    /// scale's and the offset's errors), at every reading and correlation.
    #[test]
    fn the_residual_predicts_the_bias_through_the_readings_as_uncertain_as_the_model() {
        for correlation in [None, Some(-0.9), Some(0.0), Some(0.7)] {
            let t = Transmission {
                scale_offset_correlation: correlation,
                offset: 3.0,
                ..insertion()
            };
            let r = t.residual();
            assert_eq!((r.scale, r.offset), (1.0, 0.0));
            assert_eq!(
                (r.backlash, r.backlash_sigma),
                (t.backlash, t.backlash_sigma)
            );
            for reading in [-30.0, 0.0, 3.0, 55.0, 120.0] {
                let motor = t.simple().actuator_from_joint(reading);
                let full = t.bias_at(at(motor, 1.0)).unwrap();
                let through = r.bias_at(at(reading, 1.0)).unwrap();
                assert!((through.mean + 0.075).abs() < 1e-12, "{through:?}");
                let full_without_mean = full.mean - bias(&t, at(motor, 1.0));
                assert!(full_without_mean.abs() < 1e-12);
                assert!(
                    (through.variance - full.variance).abs() < 1e-12,
                    "{correlation:?} at {reading}: {through:?} against {full:?}"
                );
            }
        }
    }

    #[test]
    fn transmissions_go_to_their_joints_and_bad_ones_are_named() {
        let t = insertion();
        let set = transmissions_by_joint(&[t]).unwrap();
        assert_eq!(set, [None, None, Some(t)]);
        assert_eq!(
            transmissions_by_joint(&[t, t]),
            Err(TransmissionError::Duplicate(Joint::Insertion))
        );
        let bad = Transmission {
            backlash: Some(-0.1),
            ..t
        };
        let e = transmissions_by_joint(&[bad]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "insertion: backlash = -0.1: a finite number ≥ 0"
        );
        let bad = Transmission { scale: 0.0, ..t };
        assert!(
            transmissions_by_joint(&[bad])
                .unwrap_err()
                .to_string()
                .contains("scale = 0")
        );
    }
}
