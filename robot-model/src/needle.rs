//! The needle in tissue: a bevel-tip needle that bends as it goes in, the
//! target the tissue pushes along it, and the sweep of its shaft (design.md
//! §10, "The needle in tissue").
//!
//! The model is kinematic (Webster et al., "Nonholonomic modeling of
//! needle steering", IJRR 2006). Past the tissue's entry the tip moves on
//! an arc of curvature κ in the plane of the needle's direction d and its
//! bevel direction b. With depth s = insertion − `tissue_entry_mm` and κ
//! constant:
//!
//! ```text
//! tip(s) = entry + d·sin(κs)/κ + b·(1 − cos κs)/κ      (lateral ≈ κs²/2)
//! ```
//!
//! Layers make κ piecewise constant in s, the tangent continuous across
//! each boundary. Retracting follows the same path back. The needle as the
//! robot holds it (translation, rotation) fixes `entry`, d and b; this
//! module only takes them, in any frame, and is pure.

use nalgebra::{Point3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::kinematics::{ExitAngle, Joints};
use crate::settings::{SettingError, fields, require};

/// A tissue layer: past `from_mm` of depth, the tip bends at its own
/// curvature.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TissueLayer {
    /// Depth in tissue where the layer begins (mm past `tissue_entry_mm`).
    pub from_mm: f64,
    /// Mean curvature of the tip's path in it (1/mm).
    pub curvature_per_mm: f64,
}

/// How far short of the tissue's entry the needle aligns (mm of
/// insertion): the tip off the robot's axis, where a point has an inverse
/// kinematics, so not `park_mm` 0.
pub const STANDOFF_MM: f64 = 1.0;

/// `[needle]` of the robot configuration: the needle and the tissue of the
/// simulated plant, and the controller's model of them. Absent, the needle
/// is a straight line in empty space, as before.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NeedleConfig {
    /// Insertion at which the tip enters tissue (mm): the rectal wall, 15
    /// mm of end-effector radius at the 45° exit.
    pub tissue_entry_mm: f64,
    /// Mean curvature of the tip's path in tissue (1/mm), where no layer
    /// says otherwise (0.004: a radius of 250 mm).
    pub curvature_per_mm: f64,
    /// Spread of the curvature from one insertion to the next (1/mm): each
    /// insertion draws one offset, added to every layer's curvature.
    pub curvature_sd_per_mm: f64,
    /// Direction of the bend about the needle's axis, from the plane of the
    /// needle and the robot's axis (degrees).
    pub bevel_deg: f64,
    /// Layers with their own curvature past a depth, deepest last.
    pub layers: Vec<TissueLayer>,
    /// How far the target is pushed along the needle as the tip reaches
    /// it (mm); it relaxes as the tip retracts.
    pub target_push_mm: f64,
    /// The push's sideways part, along the bevel direction (mm).
    pub target_push_lateral_mm: f64,
    /// Over how much of the tip's approach the push builds up (mm).
    pub target_push_ramp_mm: f64,
    /// A confirmation image during insertion every this often (s): the tip
    /// and the target as the scanner sees them.
    pub image_every_s: f64,
    /// Noise of each point on an image (mm, per axis).
    pub image_noise_mm: f64,
    /// The least insertion (mm): 0 has the needle inside the end-effector.
    pub park_mm: f64,
    /// Insertions the compensated strategy may use for one target.
    pub max_insertions: u32,
}

impl Default for NeedleConfig {
    fn default() -> Self {
        Self {
            tissue_entry_mm: 21.2,
            // Twice the issue's 0.002: at 0.002 a straight aim missed by
            // 1.65 mm at the median, short of the ≥ 2 mm the phantom
            // literature gives (docs/decisions/0133-the-needle-in-tissue-first-part.md).
            curvature_per_mm: 0.004,
            curvature_sd_per_mm: 0.0004,
            bevel_deg: 90.0,
            layers: Vec::new(),
            target_push_mm: 1.5,
            target_push_lateral_mm: 0.4,
            target_push_ramp_mm: 10.0,
            image_every_s: 1.0,
            image_noise_mm: 0.5,
            park_mm: 0.0,
            max_insertions: 3,
        }
    }
}

impl NeedleConfig {
    /// The insertion (mm) with the tip at the standoff, [`STANDOFF_MM`]
    /// short of the tissue: where the needle aligns and where a retract
    /// draws it back to.
    pub fn standoff_insertion_mm(&self) -> f64 {
        self.tissue_entry_mm - STANDOFF_MM
    }

    /// Refuses settings that make no needle, naming the field and value.
    pub fn check(&self) -> Result<(), SettingError> {
        let invalid = |field: &'static str, reason: String| SettingError { field, reason };
        let at_least_zero = fields!(
            "needle",
            self,
            [
                tissue_entry_mm,
                curvature_sd_per_mm,
                target_push_mm,
                target_push_lateral_mm,
                image_noise_mm,
                park_mm,
            ]
        );
        require(&at_least_zero, |v| v.is_finite() && v >= 0.0, "be ≥ 0")?;
        let positive = fields!("needle", self, [target_push_ramp_mm, image_every_s]);
        require(&positive, |v| v.is_finite() && v > 0.0, "be > 0")?;
        let numbers = fields!("needle", self, [curvature_per_mm, bevel_deg]);
        require(&numbers, f64::is_finite, "be a number")?;
        if self.park_mm > self.tissue_entry_mm {
            return Err(invalid(
                "needle.park_mm",
                format!(
                    "{} mm is past needle.tissue_entry_mm ({} mm): a parked needle is out of tissue",
                    self.park_mm, self.tissue_entry_mm
                ),
            ));
        }
        if !(1..=15).contains(&self.max_insertions) {
            return Err(invalid(
                "needle.max_insertions",
                format!("{} must lie in 1 … 15", self.max_insertions),
            ));
        }
        let mut from = 0.0;
        for (i, layer) in self.layers.iter().enumerate() {
            if !(layer.from_mm.is_finite() && layer.from_mm > from) {
                return Err(invalid(
                    "needle.layers",
                    format!(
                        "layer {} begins at {} mm: layers begin past 0 mm, each deeper than the one before",
                        i + 1,
                        layer.from_mm
                    ),
                ));
            }
            if !layer.curvature_per_mm.is_finite() {
                return Err(invalid(
                    "needle.layers",
                    format!(
                        "layer {}: curvature {} must be a number",
                        i + 1,
                        layer.curvature_per_mm
                    ),
                ));
            }
            from = layer.from_mm;
        }
        Ok(())
    }

    /// The mean curvature profile: `(from_mm, κ)` from depth 0, deepest last.
    pub fn mean_profile(&self) -> CurvatureProfile {
        CurvatureProfile::new(
            std::iter::once((0.0, self.curvature_per_mm))
                .chain(self.layers.iter().map(|l| (l.from_mm, l.curvature_per_mm)))
                .collect(),
        )
    }

    /// Depth in tissue at `insertion_mm` (≤ 0: out of tissue).
    pub fn depth_mm(&self, insertion_mm: f64) -> f64 {
        insertion_mm - self.tissue_entry_mm
    }
}

/// Curvature as a function of depth in tissue: piecewise constant, each
/// piece `(from_mm, κ per mm)` in order of depth, the first from 0.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvatureProfile {
    pieces: Vec<(f64, f64)>,
}

impl CurvatureProfile {
    /// The profile of `pieces`; the first should begin at 0 (an empty list
    /// is a straight needle).
    pub fn new(pieces: Vec<(f64, f64)>) -> Self {
        Self { pieces }
    }

    /// A single curvature at every depth.
    pub fn constant(curvature_per_mm: f64) -> Self {
        Self::new(vec![(0.0, curvature_per_mm)])
    }

    /// Every piece's curvature moved by `offset_per_mm` (one insertion's
    /// draw of the tissue's spread).
    pub fn offset(&self, offset_per_mm: f64) -> Self {
        Self::new(
            self.pieces
                .iter()
                .map(|&(from, k)| (from, k + offset_per_mm))
                .collect(),
        )
    }

    /// Every piece's curvature scaled by `factor`.
    pub fn scaled(&self, factor: f64) -> Self {
        Self::new(
            self.pieces
                .iter()
                .map(|&(from, k)| (from, k * factor))
                .collect(),
        )
    }

    /// The curvature at depth `s_mm`.
    pub fn at(&self, s_mm: f64) -> f64 {
        self.pieces
            .iter()
            .rev()
            .find(|(from, _)| s_mm >= *from)
            .map_or(0.0, |&(_, k)| k)
    }

    /// The tip's place at depth `s_mm` in the bending plane: (along the
    /// needle's entry direction, toward the bevel), mm, and its heading
    /// (rad from the entry direction). Exact arcs, piece by piece.
    pub fn planar(&self, s_mm: f64) -> (f64, f64, f64) {
        let (mut along, mut side, mut heading) = (0.0, 0.0, 0.0);
        if s_mm <= 0.0 {
            return (s_mm, 0.0, 0.0);
        }
        for (i, &(from, k)) in self.pieces.iter().enumerate() {
            let to = self.pieces.get(i + 1).map_or(f64::INFINITY, |p| p.0);
            let start = from.max(0.0);
            if s_mm <= start {
                break;
            }
            let length = s_mm.min(to) - start;
            if length <= 0.0 {
                continue;
            }
            let end_heading = heading + k * length;
            if (k * length).abs() < 1e-9 {
                along += length * heading.cos();
                side += length * heading.sin();
            } else {
                along += (end_heading.sin() - heading.sin()) / k;
                side += (heading.cos() - end_heading.cos()) / k;
            }
            heading = end_heading;
        }
        // Depth before the first piece (none): straight.
        if self.pieces.is_empty() {
            along = s_mm;
        }
        (along, side, heading)
    }
}

/// The bevel direction b: perpendicular to the needle's direction d,
/// turned by `bevel_deg` about d from the plane that holds d and the
/// robot's axis `axis` (toward the axis at 0°). Where d lies along the
/// axis, the plane is d's and x̂'s.
pub fn bevel_direction(
    d: &Unit<Vector3<f64>>,
    axis: &Vector3<f64>,
    bevel_deg: f64,
) -> Unit<Vector3<f64>> {
    let toward = |v: &Vector3<f64>| v - d.into_inner() * d.dot(v);
    let mut p = toward(axis);
    if p.norm() < 1e-9 {
        p = toward(&Vector3::x());
    }
    let p = p.normalize();
    let beta = bevel_deg.to_radians();
    Unit::new_normalize(p * beta.cos() + d.cross(&p) * beta.sin())
}

/// One insertion's needle in tissue, in the frame its entry is given in.
#[derive(Debug, Clone, PartialEq)]
pub struct BentNeedle {
    /// Where the tip entered tissue.
    pub entry: Point3<f64>,
    /// The needle's direction as it entered.
    pub direction: Unit<Vector3<f64>>,
    /// The direction it bends toward.
    pub bevel: Unit<Vector3<f64>>,
    /// This insertion's curvature.
    pub profile: CurvatureProfile,
}

impl BentNeedle {
    /// The tip at depth `s_mm` past the entry (straight before it).
    pub fn tip(&self, s_mm: f64) -> Point3<f64> {
        let (along, side, _) = self.profile.planar(s_mm);
        self.entry + self.direction.into_inner() * along + self.bevel.into_inner() * side
    }

    /// The tip's sideways deflection from the straight line at `s_mm` (mm).
    pub fn deflection_mm(&self, s_mm: f64) -> f64 {
        let straight = self.entry + self.direction.into_inner() * s_mm.max(0.0);
        let tip = self.tip(s_mm.max(0.0));
        (tip - straight - self.direction.into_inner() * self.direction.dot(&(tip - straight)))
            .norm()
    }
}

/// How far the tissue has pushed a target at depth `target_depth_mm` (its
/// depth along the needle's entry direction) when the tip is at depth
/// `tip_depth_mm`: along the needle and toward the bevel (mm, mm). A
/// smoothstep, 3u² − 2u³, over the last `target_push_ramp_mm` of the
/// tip's approach, full once the tip is at the target's depth or past it,
/// and back to nothing as the tip retracts. The form is this project's
/// choice (smooth, monotone, and bounded by the configured push); the
/// magnitudes are the configuration's.
pub fn target_push(config: &NeedleConfig, tip_depth_mm: f64, target_depth_mm: f64) -> (f64, f64) {
    let ramp = config.target_push_ramp_mm;
    let u = ((tip_depth_mm - (target_depth_mm - ramp)) / ramp).clamp(0.0, 1.0);
    let share = if tip_depth_mm <= 0.0 {
        0.0
    } else {
        u * u * (3.0 - 2.0 * u)
    };
    (
        share * config.target_push_mm,
        share * config.target_push_lateral_mm,
    )
}

/// The needle's direction at home (translation and rotation 0): leaving
/// toward −x at `exit_angle` from the axis.
pub fn home_direction(exit_angle: ExitAngle) -> Unit<Vector3<f64>> {
    let (sin_a, cos_a) = exit_angle.radians().sin_cos();
    Unit::new_unchecked(Vector3::new(-sin_a, 0.0, cos_a))
}

/// The bent tip at insertion `insertion_mm` in the end-effector's frame
/// (translation and rotation at home): the straight needle to the entry,
/// then the arcs of `profile`. Translation and rotation carry it as they
/// carry the straight tip, since the bevel turns with the needle.
pub fn bent_tip_home(
    insertion_mm: f64,
    exit_angle: ExitAngle,
    config: &NeedleConfig,
    profile: &CurvatureProfile,
) -> Point3<f64> {
    let d = home_direction(exit_angle);
    let entry = Point3::origin() + d.into_inner() * config.tissue_entry_mm;
    let needle = BentNeedle {
        entry,
        direction: d,
        bevel: bevel_direction(&d, &Vector3::z(), config.bevel_deg),
        profile: profile.clone(),
    };
    needle.tip(config.depth_mm(insertion_mm))
}

/// Joints that put the bent tip on `target` (robot frame, mm) as the model
/// predicts the bend (`profile`) and, with `push`, the tissue's push of the
/// target (aiming where it will have been pushed to). The tip's distance
/// from the axis fixes the insertion (by bisection: it grows with the
/// insertion), the bearing the rotation, the height the translation; with
/// the push, three rounds, since its direction turns with the rotation.
/// None for a target on the axis or out of the needle's reach.
pub fn aim(
    target: &Point3<f64>,
    exit_angle: ExitAngle,
    config: &NeedleConfig,
    profile: &CurvatureProfile,
    push: bool,
) -> Option<Joints> {
    let tip = |l: f64| bent_tip_home(l, exit_angle, config, profile);
    let solve = |x: &Point3<f64>| -> Option<Joints> {
        let radial = x.coords.xy().norm();
        if radial <= 1e-6 {
            return None;
        }
        // The first insertion whose tip is as far from the axis, in 1 mm
        // steps: a needle bent toward the axis comes back to it further on,
        // so the reach is not monotonic far out.
        let far = 4.0 * radial / exit_angle.radians().sin() + 100.0;
        let reaches = |l: f64| tip(l).coords.xy().norm() >= radial;
        let steps = far.ceil() as usize;
        let first = (1..=steps).map(|i| i as f64).find(|l| reaches(*l))?;
        let (mut lo, mut hi) = (first - 1.0, first);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if tip(mid).coords.xy().norm() < radial {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let l = 0.5 * (lo + hi);
        let p = tip(l);
        // The bearing's difference, taken the short way round.
        let turn = x.y.atan2(x.x) - p.y.atan2(p.x);
        let rotation_rad = turn.sin().atan2(turn.cos());
        Some(Joints {
            translation_mm: x.z - p.z,
            rotation_rad,
            insertion_mm: l,
        })
    };
    let mut q = solve(target)?;
    if push {
        let d = home_direction(exit_angle);
        let b = bevel_direction(&d, &Vector3::z(), config.bevel_deg);
        let home_push =
            d.into_inner() * config.target_push_mm + b.into_inner() * config.target_push_lateral_mm;
        for _ in 0..3 {
            let turned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q.rotation_rad);
            q = solve(&(target + turned * home_push))?;
        }
    }
    Some(q)
}

/// One insertion's bend as its tip readings tell it: the bend vector
/// c = κ·b of the small-angle path `tip(s) ≈ entry + d·s + c·s²/2`, fitted
/// by least squares to the readings' sideways offsets from the needle's
/// entry line (each weighted by s², as its offset grows). So it learns the
/// curvature and the bevel's direction both, which a model can have wrong.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BendEstimate {
    /// c = κ·b (1/mm).
    pub bend_per_mm: Vector3<f64>,
    /// Readings it rests on.
    pub readings: usize,
    /// The deepest of them (mm in tissue).
    pub deepest_mm: f64,
}

impl BendEstimate {
    /// κ (1/mm).
    pub fn curvature_per_mm(&self) -> f64 {
        self.bend_per_mm.norm()
    }

    /// The bevel's direction as `bevel_deg` reckons it about the needle's
    /// direction `d` (from the plane of d and the robot's axis).
    pub fn bevel_deg(&self, d: &Unit<Vector3<f64>>) -> f64 {
        let p = bevel_direction(d, &Vector3::z(), 0.0);
        let q = d.cross(&p);
        self.bend_per_mm
            .dot(&q)
            .atan2(self.bend_per_mm.dot(&p))
            .to_degrees()
    }

    /// Where the tip will be at depth `s_mm`: the arc of this κ toward this
    /// bevel.
    pub fn predict(&self, entry: &Point3<f64>, d: &Unit<Vector3<f64>>, s_mm: f64) -> Point3<f64> {
        let k = self.curvature_per_mm();
        if k < 1e-12 {
            return entry + d.into_inner() * s_mm;
        }
        let b = self.bend_per_mm / k;
        entry + d.into_inner() * ((k * s_mm).sin() / k) + b * ((1.0 - (k * s_mm).cos()) / k)
    }

    /// A model of the tissue with this bend as its mean: `prior` with the
    /// curvature and bevel learned here, its layers dropped.
    pub fn as_model(&self, prior: &NeedleConfig, d: &Unit<Vector3<f64>>) -> NeedleConfig {
        NeedleConfig {
            curvature_per_mm: self.curvature_per_mm(),
            bevel_deg: self.bevel_deg(d),
            layers: Vec::new(),
            ..prior.clone()
        }
    }
}

/// [`BendEstimate`] from `readings` (depth past the entry in mm, the tip
/// seen, in the frame of `entry` and `d`); readings out of tissue are
/// left out. None with fewer than two in tissue.
pub fn estimate_bend(
    entry: &Point3<f64>,
    d: &Unit<Vector3<f64>>,
    readings: &[(f64, Point3<f64>)],
) -> Option<BendEstimate> {
    let (mut num, mut den, mut n, mut deepest) = (Vector3::zeros(), 0.0, 0usize, 0.0f64);
    for (s, tip) in readings.iter().filter(|(s, _)| *s > 0.0) {
        let off = tip - entry;
        let sideways = off - d.into_inner() * d.dot(&off);
        let w = s * s / 2.0;
        num += sideways * w;
        den += w * w;
        n += 1;
        deepest = deepest.max(*s);
    }
    (n >= 2 && den > 0.0).then(|| BendEstimate {
        bend_per_mm: num / den,
        readings: n,
        deepest_mm: deepest,
    })
}

/// The sweep: the largest sideways distance (mm) between where points of
/// the shaft inside tissue are now and the track they cut. `track` is the
/// shaft's points from the entry to the tip along the track; `now` the same
/// points where the needle holds them now.
pub fn sweep_mm(track: &[Point3<f64>], now: &[Point3<f64>]) -> f64 {
    track
        .iter()
        .zip(now)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn straight_down() -> (Unit<Vector3<f64>>, Vector3<f64>) {
        (Vector3::x_axis(), Vector3::z())
    }

    #[test]
    fn a_constant_curvature_is_the_papers_arc_and_bends_about_k_s_squared_over_two() {
        let k = 0.002;
        let (d, axis) = straight_down();
        let needle = BentNeedle {
            entry: Point3::new(1.0, 2.0, 3.0),
            direction: d,
            bevel: bevel_direction(&d, &axis, 0.0),
            profile: CurvatureProfile::constant(k),
        };
        for s in [0.0, 10.0, 30.0, 53.0] {
            let tip = needle.tip(s);
            let expected = needle.entry
                + d.into_inner() * ((k * s).sin() / k)
                + needle.bevel.into_inner() * ((1.0 - (k * s).cos()) / k);
            assert_relative_eq!(tip, expected, epsilon = 1e-9);
            assert_relative_eq!(
                needle.deflection_mm(s),
                k * s * s / 2.0,
                max_relative = 0.01,
                epsilon = 1e-12
            );
        }
        // 53 mm in at 0.002/mm: 2.8 mm off the straight line.
        assert!((needle.deflection_mm(53.0) - 2.809).abs() < 0.01);
    }

    #[test]
    fn the_bevel_turns_from_the_plane_of_the_needle_and_the_axis() {
        let d = Unit::new_normalize(Vector3::new(-1.0, 0.0, 1.0));
        let axis = Vector3::z();
        let b0 = bevel_direction(&d, &axis, 0.0);
        // In the plane of d and ẑ, perpendicular to d, toward the axis.
        assert_relative_eq!(b0.dot(&d), 0.0, epsilon = 1e-12);
        assert_relative_eq!(b0.y, 0.0, epsilon = 1e-12);
        assert!(b0.dot(&axis) > 0.0);
        let b90 = bevel_direction(&d, &axis, 90.0);
        assert_relative_eq!(b90.dot(&d), 0.0, epsilon = 1e-12);
        assert_relative_eq!(b90.into_inner(), d.cross(&b0), epsilon = 1e-12);
        let b180 = bevel_direction(&d, &axis, 180.0);
        assert_relative_eq!(b180.into_inner(), -b0.into_inner(), epsilon = 1e-12);
    }

    #[test]
    fn layers_bend_on_from_their_depth_with_the_tangent_continuous() {
        let profile = CurvatureProfile::new(vec![(0.0, 0.001), (20.0, 0.004)]);
        let (along_20, side_20, heading_20) = profile.planar(20.0);
        assert_relative_eq!(heading_20, 0.02, epsilon = 1e-12);
        // Just past the boundary the path leaves along the heading it had.
        let (along, side, heading) = profile.planar(20.0 + 1e-4);
        assert_relative_eq!(
            (side - side_20) / (along - along_20),
            heading_20.tan(),
            epsilon = 1e-4
        );
        assert!(heading > heading_20);
        // Past it, the second layer's curvature.
        let (_, _, h30) = profile.planar(30.0);
        assert_relative_eq!(h30, 0.02 + 0.04, epsilon = 1e-12);
        assert_relative_eq!(profile.at(10.0), 0.001);
        assert_relative_eq!(profile.at(25.0), 0.004);
    }

    #[test]
    fn out_of_tissue_the_needle_is_straight() {
        let (d, axis) = straight_down();
        let needle = BentNeedle {
            entry: Point3::origin(),
            direction: d,
            bevel: bevel_direction(&d, &axis, 90.0),
            profile: CurvatureProfile::constant(0.003),
        };
        assert_relative_eq!(
            needle.tip(-5.0),
            Point3::new(-5.0, 0.0, 0.0),
            epsilon = 1e-12
        );
        assert_relative_eq!(needle.deflection_mm(-5.0), 0.0);
    }

    #[test]
    fn the_push_builds_up_smoothly_to_its_bound_and_relaxes_on_the_way_back() {
        let c = NeedleConfig::default();
        let target = 40.0;
        assert_eq!(target_push(&c, 20.0, target), (0.0, 0.0));
        let (mid, mid_lat) = target_push(&c, target - c.target_push_ramp_mm / 2.0, target);
        assert_relative_eq!(mid, c.target_push_mm / 2.0, epsilon = 1e-12);
        assert_relative_eq!(mid_lat, c.target_push_lateral_mm / 2.0, epsilon = 1e-12);
        assert_eq!(target_push(&c, target, target), (1.5, 0.4));
        assert_eq!(target_push(&c, target + 5.0, target), (1.5, 0.4));
        // Out of tissue, nothing.
        assert_eq!(target_push(&c, 0.0, 5.0), (0.0, 0.0));
    }

    #[test]
    fn the_sweep_is_the_farthest_a_point_of_the_shaft_moved_from_its_track() {
        let track = [Point3::origin(), Point3::new(0.0, 0.0, 10.0)];
        assert_eq!(sweep_mm(&track, &track), 0.0);
        let moved = [Point3::new(0.3, 0.0, 0.0), Point3::new(0.0, 0.4, 10.0)];
        assert_relative_eq!(sweep_mm(&track, &moved), 0.4);
    }

    #[test]
    fn the_defaults_check_and_each_bad_field_is_named() {
        NeedleConfig::default().check().unwrap();
        let bad = |f: &dyn Fn(&mut NeedleConfig)| {
            let mut c = NeedleConfig::default();
            f(&mut c);
            c.check().unwrap_err().to_string()
        };
        assert!(bad(&|c| c.tissue_entry_mm = -1.0).contains("needle.tissue_entry_mm"));
        assert!(bad(&|c| c.image_every_s = 0.0).contains("needle.image_every_s"));
        assert!(bad(&|c| c.curvature_per_mm = f64::NAN).contains("needle.curvature_per_mm"));
        assert!(bad(&|c| c.park_mm = 30.0).contains("past needle.tissue_entry_mm"));
        assert!(bad(&|c| c.max_insertions = 0).contains("needle.max_insertions"));
        assert!(bad(&|c| c.max_insertions = 16).contains("16 must lie in 1 … 15"));
        let layers = bad(&|c| {
            c.layers = vec![
                TissueLayer {
                    from_mm: 10.0,
                    curvature_per_mm: 0.001,
                },
                TissueLayer {
                    from_mm: 5.0,
                    curvature_per_mm: 0.003,
                },
            ]
        });
        assert!(
            layers.contains("needle.layers") && layers.contains("layer 2 begins at 5 mm"),
            "{layers}"
        );
    }

    #[test]
    fn the_aim_puts_the_models_bent_tip_on_the_target_and_the_pushed_target() {
        use crate::kinematics::forward;
        let exit = ExitAngle::SEED;
        let c = NeedleConfig::default();
        let profile = c.mean_profile();
        let carried = |q: &Joints| {
            let home = bent_tip_home(q.insertion_mm, exit, &c, &profile);
            Point3::new(0.0, 0.0, q.translation_mm)
                + UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q.rotation_rad) * home.coords
        };
        for target in [
            Point3::new(-40.0, 0.0, 50.0),
            Point3::new(-30.0, 8.0, 45.0),
            Point3::new(-50.0, -15.0, 70.0),
        ] {
            let q = aim(&target, exit, &c, &profile, false).unwrap();
            assert_relative_eq!(carried(&q), target, epsilon = 1e-6);
            assert!(q.rotation_rad.abs() < 0.5, "{q:?}");
            // It differs from the straight aim by about the bend.
            let straight = crate::kinematics::inverse(&target, exit).unwrap();
            assert!((forward(&q, exit) - forward(&straight, exit)).norm() > 0.1);
            // With the push: the tip lands where the push will have moved the target.
            let pushed = aim(&target, exit, &c, &profile, true).unwrap();
            let moved = carried(&pushed) - target;
            assert_relative_eq!(moved.norm(), 1.5f64.hypot(0.4), epsilon = 1e-3);
        }
        // A straight needle aims as the straight kinematics do.
        let flat = CurvatureProfile::constant(0.0);
        let q = aim(&Point3::new(-40.0, 0.0, 50.0), exit, &c, &flat, false).unwrap();
        let straight = crate::kinematics::inverse(&Point3::new(-40.0, 0.0, 50.0), exit).unwrap();
        assert_relative_eq!(q.insertion_mm, straight.insertion_mm, epsilon = 1e-6);
        assert_relative_eq!(q.rotation_rad, straight.rotation_rad, epsilon = 1e-9);
        assert_relative_eq!(q.translation_mm, straight.translation_mm, epsilon = 1e-6);
        assert!(aim(&Point3::new(0.0, 0.0, 40.0), exit, &c, &profile, false).is_none());
    }

    #[test]
    fn the_bend_estimate_finds_the_curvature_and_the_bevel_from_noiseless_readings() {
        let d = Unit::new_normalize(Vector3::new(-1.0, 0.0, 1.0));
        let entry = Point3::new(-15.0, 0.0, 15.0);
        for (k, bevel) in [(0.002, 90.0), (0.003, 0.0), (0.0015, 180.0), (0.002, -45.0)] {
            let needle = BentNeedle {
                entry,
                direction: d,
                bevel: bevel_direction(&d, &Vector3::z(), bevel),
                profile: CurvatureProfile::constant(k),
            };
            let readings: Vec<_> = (1..=10)
                .map(|i| f64::from(i) * 3.0)
                .map(|s| (s, needle.tip(s)))
                .collect();
            let e = estimate_bend(&entry, &d, &readings).unwrap();
            assert_eq!(e.readings, 10);
            assert_relative_eq!(e.curvature_per_mm(), k, max_relative = 0.01);
            let turned = (e.bevel_deg(&d) - bevel + 540.0).rem_euclid(360.0) - 180.0;
            assert!(turned.abs() < 0.5, "bevel {bevel}: {}", e.bevel_deg(&d));
            // Its prediction at 50 mm is within a few hundredths of the path's.
            assert!((e.predict(&entry, &d, 50.0) - needle.tip(50.0)).norm() < 0.05);
            let model = e.as_model(&NeedleConfig::default(), &d);
            assert_relative_eq!(model.curvature_per_mm, e.curvature_per_mm());
        }
        assert!(estimate_bend(&entry, &d, &[(5.0, entry), (-1.0, entry)]).is_none());
    }

    proptest! {
        #[test]
        fn the_path_has_unit_speed_and_bends_toward_the_bevel(
            k in -0.01f64..0.01, s in 0.5f64..80.0, bevel in 0.0f64..360.0
        ) {
            let d = Unit::new_normalize(Vector3::new(-0.7, 0.1, 0.7));
            let needle = BentNeedle {
                entry: Point3::new(0.0, 0.0, 15.0),
                direction: d,
                bevel: bevel_direction(&d, &Vector3::z(), bevel),
                profile: CurvatureProfile::constant(k),
            };
            // The chord never exceeds the path's length, and nearly equals it.
            let chord = (needle.tip(s) - needle.entry).norm();
            prop_assert!(chord <= s + 1e-9);
            prop_assert!(chord >= s * (1.0 - (k * s).powi(2) / 24.0) - 1e-9);
            // It bends toward the bevel for κ > 0, away for κ < 0.
            let side = (needle.tip(s) - needle.entry).dot(&needle.bevel);
            prop_assert!(side * k >= -1e-12);
        }
    }
}
