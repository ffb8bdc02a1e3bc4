//! The workspace: joint limits, and refusing what lies outside them.

use std::fmt;

use nalgebra::Point3;

use crate::kinematics::{ExitAngle, Joints, OnAxis, forward, inverse};

/// Floating-point slack at the limits (mm or rad). A target exactly on a limit,
/// such as the seed's (−40, 0, 40) at translation 0, comes back from the inverse
/// a few ulps outside it; such values are clamped onto the limit, not refused.
/// This is rounding, not a physical allowance.
const LIMIT_ROUNDING_SLACK: f64 = 1e-9;

/// One of the robot's three joints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Joint {
    /// Translation along the axis (mm).
    Translation,
    /// Rotation about the axis (rad; degrees when shown).
    Rotation,
    /// Needle insertion (mm).
    Insertion,
}

impl Joint {
    /// The joints in the order of a `[translation, rotation, insertion]`
    /// array.
    pub const ALL: [Joint; 3] = [Joint::Translation, Joint::Rotation, Joint::Insertion];

    /// Where the joint stands in a `[translation, rotation, insertion]`
    /// array ([`Joint::ALL`]).
    pub fn index(self) -> usize {
        match self {
            Joint::Translation => 0,
            Joint::Rotation => 1,
            Joint::Insertion => 2,
        }
    }

    /// The joint's name as it appears in JSON and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Joint::Translation => "translation",
            Joint::Rotation => "rotation",
            Joint::Insertion => "insertion",
        }
    }

    /// Converts a value of this joint from internal units (mm, rad) to the units
    /// people read (mm, degrees).
    pub fn to_display_units(self, value: f64) -> f64 {
        match self {
            Joint::Rotation => value.to_degrees(),
            Joint::Translation | Joint::Insertion => value,
        }
    }

    /// The inverse of [`Joint::to_display_units`].
    pub fn from_display_units(self, value: f64) -> f64 {
        match self {
            Joint::Rotation => value.to_radians(),
            Joint::Translation | Joint::Insertion => value,
        }
    }

    /// The unit people read this joint in.
    pub fn display_unit(self) -> &'static str {
        match self {
            Joint::Rotation => "°",
            Joint::Translation | Joint::Insertion => " mm",
        }
    }
}

impl fmt::Display for Joint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A closed interval `lo ..= hi` of one joint, in internal units.
///
/// It can only hold finite bounds with `lo ≤ hi`, so a workspace built from it
/// never needs checking again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointRange {
    lo: f64,
    hi: f64,
}

/// Bounds that do not make an interval.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("limits [{lo}, {hi}] are not a range: need finite values with lo ≤ hi")]
pub struct RangeError {
    /// The lower bound given.
    pub lo: f64,
    /// The upper bound given.
    pub hi: f64,
}

impl JointRange {
    /// A range from its bounds; refuses `lo > hi` and non-finite bounds.
    pub fn new(lo: f64, hi: f64) -> Result<Self, RangeError> {
        if lo.is_finite() && hi.is_finite() && lo <= hi {
            Ok(Self { lo, hi })
        } else {
            Err(RangeError { lo, hi })
        }
    }

    /// Lower bound.
    pub fn lo(&self) -> f64 {
        self.lo
    }

    /// Upper bound.
    pub fn hi(&self) -> f64 {
        self.hi
    }

    /// Whether `value` lies inside (bounds included).
    pub fn contains(&self, value: f64) -> bool {
        value >= self.lo && value <= self.hi
    }

    /// `value` moved to the nearest bound if it lies outside.
    pub fn clamp(&self, value: f64) -> f64 {
        value.clamp(self.lo, self.hi)
    }

    /// How far `value` lies outside: negative below, positive above, 0 inside.
    pub fn excess(&self, value: f64) -> f64 {
        if value < self.lo {
            value - self.lo
        } else if value > self.hi {
            value - self.hi
        } else {
            0.0
        }
    }
}

/// The joint limits of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// Translation limits (mm).
    pub translation_mm: JointRange,
    /// Rotation limits (rad).
    pub rotation_rad: JointRange,
    /// Insertion limits (mm).
    pub insertion_mm: JointRange,
}

/// A joint value outside its limits.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub struct OutOfRange {
    /// Which joint.
    pub joint: Joint,
    /// The value the target needs (internal units).
    pub value: f64,
    /// The joint's limits.
    pub range: JointRange,
}

impl OutOfRange {
    /// Signed amount by which the value is out (internal units): negative below
    /// the lower limit, positive above the upper.
    pub fn excess(&self) -> f64 {
        self.range.excess(self.value)
    }
}

impl fmt::Display for OutOfRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let j = self.joint;
        let show = |v: f64| j.to_display_units(v);
        let excess = self.excess();
        let (side, by) = if excess < 0.0 {
            ("below", -excess)
        } else {
            ("above", excess)
        };
        write!(
            f,
            "{j} {:.3}{u} is {by:.3}{u} {side} its limit (range {:.3} … {:.3}{u})",
            show(self.value),
            show(self.range.lo()),
            show(self.range.hi()),
            u = j.display_unit(),
            by = show(by),
        )
    }
}

impl Workspace {
    /// The range of one joint.
    pub fn range(&self, joint: Joint) -> JointRange {
        match joint {
            Joint::Translation => self.translation_mm,
            Joint::Rotation => self.rotation_rad,
            Joint::Insertion => self.insertion_mm,
        }
    }

    /// Every joint of `q` outside its limits (beyond rounding), in the order
    /// translation, rotation, insertion; empty when `q` is inside the workspace.
    pub fn violations(&self, q: &Joints) -> Vec<OutOfRange> {
        [
            (Joint::Translation, q.translation_mm),
            (Joint::Rotation, q.rotation_rad),
            (Joint::Insertion, q.insertion_mm),
        ]
        .into_iter()
        .filter_map(|(joint, value)| {
            let range = self.range(joint);
            (range.excess(value).abs() > LIMIT_ROUNDING_SLACK).then_some(OutOfRange {
                joint,
                value,
                range,
            })
        })
        .collect()
    }

    /// `q` with every joint clamped to its limits.
    pub fn clamp(&self, q: &Joints) -> Joints {
        Joints {
            translation_mm: self.translation_mm.clamp(q.translation_mm),
            rotation_rad: self.rotation_rad.clamp(q.rotation_rad),
            insertion_mm: self.insertion_mm.clamp(q.insertion_mm),
        }
    }
}

/// Why a target cannot be reached.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// The target is on the rotation axis.
    #[error(transparent)]
    OnAxis(#[from] OnAxis),
    /// The joints that reach the target are outside the workspace; the first
    /// entry is the first violated joint in the order translation, rotation,
    /// insertion, and every violated joint is listed.
    #[error("{}", .0.iter().map(|v| v.to_string()).collect::<Vec<_>>().join("; "))]
    OutOfRange(Vec<OutOfRange>),
}

impl Refusal {
    /// The joint to blame (`"axis"` for a target on the axis), as in the CLI's JSON.
    pub fn joint_name(&self) -> &'static str {
        match self {
            Refusal::OnAxis(_) => "axis",
            Refusal::OutOfRange(v) => v.first().map_or("axis", |v| v.joint.name()),
        }
    }
}

/// The robot: its exit angle and its workspace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Robot {
    exit_angle: ExitAngle,
    workspace: Workspace,
}

impl Robot {
    /// A robot from its exit angle and limits.
    pub fn new(exit_angle: ExitAngle, workspace: Workspace) -> Self {
        Self {
            exit_angle,
            workspace,
        }
    }

    /// The needle's exit angle.
    pub fn exit_angle(&self) -> ExitAngle {
        self.exit_angle
    }

    /// The joint limits.
    pub fn workspace(&self) -> &Workspace {
        &self.workspace
    }

    /// Joint values inside the workspace that put the tip at `target` (robot
    /// frame), or why there are none. No clamping: a target the robot cannot
    /// reach exactly is refused, never approximated.
    pub fn reach(&self, target: &Point3<f64>) -> Result<Joints, Refusal> {
        let q = inverse(target, self.exit_angle)?;
        let violations = self.workspace.violations(&q);
        if violations.is_empty() {
            Ok(self.workspace.clamp(&q))
        } else {
            Err(Refusal::OutOfRange(violations))
        }
    }

    /// Tip position (robot frame) for joint values.
    pub fn tip(&self, q: &Joints) -> Point3<f64> {
        forward(q, self.exit_angle)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RobotConfig;
    use proptest::prelude::*;

    fn seed_robot() -> Robot {
        RobotConfig::default().robot().unwrap()
    }

    #[test]
    fn a_joints_index_is_its_place_in_all() {
        for (i, j) in Joint::ALL.into_iter().enumerate() {
            assert_eq!(j.index(), i, "{j}");
        }
    }

    #[test]
    fn range_refuses_inverted_and_non_finite_bounds() {
        assert!(JointRange::new(2.0, 1.0).is_err());
        assert!(JointRange::new(f64::NAN, 1.0).is_err());
        assert!(JointRange::new(0.0, f64::INFINITY).is_err());
        assert!(JointRange::new(1.0, 1.0).is_ok());
    }

    #[test]
    fn target_exactly_on_a_limit_is_reached_at_the_limit() {
        let q = seed_robot().reach(&Point3::new(-40.0, 0.0, 40.0)).unwrap();
        assert_eq!(q.translation_mm, 0.0);
    }

    #[test]
    fn on_axis_target_is_refused_as_axis() {
        let err = seed_robot()
            .reach(&Point3::new(0.0, 0.0, 40.0))
            .unwrap_err();
        assert_eq!(err.joint_name(), "axis");
    }

    #[test]
    fn target_too_far_back_names_translation_and_the_amount() {
        // (−40, 0, 20): L = 56.569, t = 20 − 40 = −20, 20 mm below the lower limit.
        let err = seed_robot()
            .reach(&Point3::new(-40.0, 0.0, 20.0))
            .unwrap_err();
        assert_eq!(err.joint_name(), "translation");
        let Refusal::OutOfRange(v) = &err else {
            panic!("{err:?}")
        };
        assert!((v[0].excess() + 20.0).abs() < 1e-9);
        let text = err.to_string();
        assert!(
            text.contains("translation -20.000 mm is 20.000 mm below"),
            "{text}"
        );
    }

    #[test]
    fn target_too_far_sideways_names_rotation_in_degrees() {
        // θ = 45° is 18.435° beyond the seed limit of 26.565°.
        let err = seed_robot()
            .reach(&Point3::new(-40.0, -40.0, 60.0))
            .unwrap_err();
        assert_eq!(err.joint_name(), "rotation");
        let text = err.to_string();
        assert!(text.contains("rotation 45.000° is 18.435° above"), "{text}");
    }

    #[test]
    fn target_too_deep_names_insertion() {
        let err = seed_robot()
            .reach(&Point3::new(-70.0, 0.0, 80.0))
            .unwrap_err();
        assert_eq!(err.joint_name(), "insertion");
    }

    proptest! {
        /// Every joint triple strictly inside the workspace maps to a tip that
        /// `reach` accepts and maps back to the same joints.
        #[test]
        fn reach_inverts_forward_over_the_whole_workspace(
            ft in 1e-6..=(1.0 - 1e-6), fr in 1e-6..=(1.0 - 1e-6), fl in 1e-6..=(1.0 - 1e-6),
        ) {
            let robot = seed_robot();
            let w = robot.workspace();
            let lerp = |r: JointRange, f: f64| r.lo() + f * (r.hi() - r.lo());
            let q = Joints {
                translation_mm: lerp(w.translation_mm, ft),
                rotation_rad: lerp(w.rotation_rad, fr),
                insertion_mm: lerp(w.insertion_mm, fl),
            };
            let back = robot.reach(&robot.tip(&q)).unwrap();
            prop_assert!((back.translation_mm - q.translation_mm).abs() < 1e-9);
            prop_assert!((back.rotation_rad - q.rotation_rad).abs() < 1e-9);
            prop_assert!((back.insertion_mm - q.insertion_mm).abs() < 1e-9);
        }
    }
}
