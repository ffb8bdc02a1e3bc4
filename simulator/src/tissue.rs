//! The simulated needle in tissue (`[needle]`): the plant's side of
//! `robot_model::needle`. Each time the tip passes the tissue's entry, an
//! insertion begins with its own curvature drawn from the tissue's spread;
//! the tip then follows the bent path (and back along it as it retracts),
//! the target is pushed along the needle, and any sideways motion of the
//! shaft inside tissue is measured as sweep. Pure: the caller passes the
//! joints, and the random source is this state's own, seeded.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use robot_model::needle::{BentNeedle, bevel_direction, sweep_mm, target_push};
use robot_model::{ExitAngle, Joints, NeedleConfig, forward, needle_frame};

use crate::synthetic::SyntheticRobot;

/// Moves the images' seed off the curvature draws' seed.
const IMAGE_SEED: u64 = 0x1_3A6E;

/// What one insertion came to (the feed's figures carry it).
pub use shared_types::figures::TissueInsertion as InsertionRecord;

/// The insertion under way.
#[derive(Debug, Clone)]
struct Insertion {
    needle: BentNeedle,
    /// The end-effector (translation, rotation) as the tip entered: the
    /// shaft's track is cut with it.
    at_entry: Isometry3<f64>,
    record: InsertionRecord,
    /// The tip went deeper than ever at the last follow.
    deepened: bool,
}

/// The tissue's state, in the robot frame.
#[derive(Debug)]
pub struct Tissue {
    config: NeedleConfig,
    exit_angle: ExitAngle,
    rng: StdRng,
    /// The confirmation images' noise, a source of its own so that images
    /// do not move the curvature draws.
    image_rng: StdRng,
    last_image_ns: Option<u64>,
    now: Option<Insertion>,
    done: Vec<InsertionRecord>,
}

impl Tissue {
    /// Tissue as `config` says, for a needle at `exit_angle`; `seed` draws
    /// each insertion's curvature.
    pub fn new(config: NeedleConfig, exit_angle: ExitAngle, seed: u64) -> Self {
        Self {
            config,
            exit_angle,
            rng: StdRng::seed_from_u64(seed),
            image_rng: StdRng::seed_from_u64(seed ^ IMAGE_SEED),
            last_image_ns: None,
            now: None,
            done: Vec::new(),
        }
    }

    /// The noise of a confirmation image at `t_ns` (mm, each axis
    /// N(0, `image_noise_mm`)), where one is due: every `image_every_s`
    /// while the tip is in tissue, none out of it (or with
    /// `image_every_s` 0).
    pub fn image_due(&mut self, t_ns: u64) -> Option<Vector3<f64>> {
        let every_ns = (self.config.image_every_s * 1e9).round() as u64;
        if self.now.is_none() || every_ns == 0 {
            return None;
        }
        if self
            .last_image_ns
            .is_some_and(|last| t_ns.saturating_sub(last) < every_ns)
        {
            return None;
        }
        self.last_image_ns = Some(t_ns);
        let sd = self.config.image_noise_mm;
        let normal = Normal::new(0.0, sd).ok().filter(|_| sd > 0.0);
        let rng = &mut self.image_rng;
        Some(Vector3::from_fn(|_, _| {
            normal.map_or(0.0, |n| n.sample(&mut *rng))
        }))
    }

    /// The configuration.
    pub fn config(&self) -> &NeedleConfig {
        &self.config
    }

    /// Follows the needle to the true joints `q`: an insertion begins as
    /// the tip passes the entry and ends as it comes back out.
    pub fn follow(&mut self, q: &Joints) {
        let depth = self.config.depth_mm(q.insertion_mm);
        match (&mut self.now, depth > 0.0) {
            (None, true) => self.now = Some(self.enter(q)),
            (Some(_), false) => {
                if let Some(done) = self.now.take() {
                    self.done.push(done.record);
                }
            }
            (Some(insertion), true) => {
                let moved =
                    SyntheticRobot::robot_from_end_effector(q) * insertion.at_entry.inverse();
                let track = [insertion.needle.entry, insertion.needle.tip(depth)];
                let now = track.map(|p| moved * p);
                let r = &mut insertion.record;
                r.sweep_mm = r.sweep_mm.max(sweep_mm(&track, &now));
                insertion.deepened = depth > r.deepest_mm;
                if depth > r.deepest_mm {
                    r.deepest_mm = depth;
                    r.deflection_mm = insertion.needle.deflection_mm(depth);
                }
            }
            (None, false) => {}
        }
    }

    fn enter(&mut self, q: &Joints) -> Insertion {
        let at_entry_depth = Joints {
            insertion_mm: self.config.tissue_entry_mm,
            ..*q
        };
        let frame = needle_frame(&at_entry_depth, self.exit_angle);
        let direction = frame.rotation * Vector3::z_axis();
        let bevel = bevel_direction(&direction, &Vector3::z(), self.config.bevel_deg);
        let sd = self.config.curvature_sd_per_mm;
        let draw = match Normal::new(0.0, sd) {
            Ok(normal) if sd > 0.0 => normal.sample(&mut self.rng),
            _ => 0.0,
        };
        let profile = self.config.mean_profile().offset(draw);
        Insertion {
            record: InsertionRecord {
                curvature_per_mm: profile.at(0.0),
                deepest_mm: 0.0,
                deflection_mm: 0.0,
                sweep_mm: 0.0,
                target_id: None,
                target_displacement_mm: 0.0,
                entered_s: None,
                deepest_s: None,
            },
            needle: BentNeedle {
                entry: frame * Point3::origin(),
                direction,
                bevel,
                profile,
            },
            at_entry: SyntheticRobot::robot_from_end_effector(q),
            deepened: true,
        }
    }

    /// The true tip at joints `q` (robot frame): on the bent path in
    /// tissue, moved with the end-effector if it moved since the entry.
    pub fn tip(&self, q: &Joints) -> Point3<f64> {
        match &self.now {
            Some(insertion) => {
                let moved =
                    SyntheticRobot::robot_from_end_effector(q) * insertion.at_entry.inverse();
                moved * insertion.needle.tip(self.config.depth_mm(q.insertion_mm))
            }
            None => forward(q, self.exit_angle),
        }
    }

    /// Where the tissue has pushed a target at `target` (robot frame), with
    /// the tip at joints `q`.
    pub fn displaced(&self, q: &Joints, target: &Point3<f64>) -> Point3<f64> {
        let Some(insertion) = &self.now else {
            return *target;
        };
        let n = &insertion.needle;
        let target_depth = (target - n.entry).dot(&n.direction);
        let (along, sideways) = target_push(
            &self.config,
            self.config.depth_mm(q.insertion_mm),
            target_depth,
        );
        target + n.direction.into_inner() * along + n.bevel.into_inner() * sideways
    }

    /// The plant's target `target_id`, pushed `displacement_mm` from where
    /// it lay, at `t_s` of its clock: the first noted in tissue is what the
    /// insertion was for (a retract that follows starts in tissue); the
    /// push and the time are taken as the tip goes deeper than ever.
    pub fn note_target(&mut self, target_id: u32, displacement_mm: f64, t_s: f64) {
        let Some(insertion) = &mut self.now else {
            return;
        };
        let r = &mut insertion.record;
        r.entered_s.get_or_insert(t_s);
        r.target_id.get_or_insert(target_id);
        if std::mem::take(&mut insertion.deepened) {
            r.target_displacement_mm = displacement_mm;
            r.deepest_s = Some(t_s);
        }
    }

    /// Every insertion so far, the one under way last.
    pub fn insertions(&self) -> Vec<InsertionRecord> {
        self.done
            .iter()
            .copied()
            .chain(self.now.as_ref().map(|i| i.record))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn q(t: f64, theta: f64, l: f64) -> Joints {
        Joints {
            translation_mm: t,
            rotation_rad: theta,
            insertion_mm: l,
        }
    }

    fn still_tissue() -> Tissue {
        let config = NeedleConfig {
            curvature_sd_per_mm: 0.0,
            ..NeedleConfig::default()
        };
        Tissue::new(config, ExitAngle::SEED, 1)
    }

    #[test]
    fn out_of_tissue_the_tip_is_the_straight_kinematics_and_nothing_is_pushed() {
        let mut tissue = still_tissue();
        let joints = q(5.0, 0.1, 15.0);
        tissue.follow(&joints);
        assert_eq!(tissue.tip(&joints), forward(&joints, ExitAngle::SEED));
        let target = Point3::new(-40.0, 0.0, 50.0);
        assert_eq!(tissue.displaced(&joints, &target), target);
        assert!(tissue.insertions().is_empty());
    }

    #[test]
    fn an_insertion_bends_by_about_k_s_squared_over_two_and_back_out_along_its_path() {
        let mut tissue = still_tissue();
        let mut at = |l: f64| {
            let joints = q(10.0, 0.0, l);
            tissue.follow(&joints);
            (tissue.tip(&joints), forward(&joints, ExitAngle::SEED))
        };
        for l in (0..=75).map(f64::from) {
            at(l);
        }
        let (bent, straight) = at(75.0);
        let s = 75.0 - 21.2;
        let off = (bent - straight).norm();
        let k = NeedleConfig::default().curvature_per_mm;
        assert!((off - k * s * s / 2.0).abs() < 0.02 * off, "{off}");
        // Back out along the same path: at 40 mm on the way out, where it was on the way in.
        let (out_at_40, _) = at(40.0);
        let mut fresh = still_tissue();
        for l in (0..=40).map(f64::from) {
            fresh.follow(&q(10.0, 0.0, l));
        }
        assert_relative_eq!(out_at_40, fresh.tip(&q(10.0, 0.0, 40.0)), epsilon = 1e-9);
        at(10.0);
        let records = tissue.insertions();
        assert_eq!(records.len(), 1);
        assert_relative_eq!(records[0].deepest_mm, s, epsilon = 1e-9);
        assert_relative_eq!(records[0].sweep_mm, 0.0);
        assert_relative_eq!(records[0].curvature_per_mm, k);
    }

    #[test]
    fn moving_translation_or_rotation_with_the_needle_in_is_sweep() {
        let mut tissue = still_tissue();
        for l in (0..=50).map(f64::from) {
            tissue.follow(&q(10.0, 0.0, l));
        }
        tissue.follow(&q(10.5, 0.0, 50.0));
        let sweep = tissue.insertions()[0].sweep_mm;
        assert_relative_eq!(sweep, 0.5, epsilon = 1e-9);
        // A rotation swings the deeper tip the farther.
        tissue.follow(&q(10.0, 0.01, 50.0));
        let radial = forward(&q(10.0, 0.0, 50.0), ExitAngle::SEED)
            .coords
            .xy()
            .norm();
        assert!(tissue.insertions()[0].sweep_mm >= 0.01 * radial * 0.9);
    }

    #[test]
    fn the_target_is_pushed_along_the_needle_as_the_tip_reaches_it_and_relaxes_after() {
        let mut tissue = still_tissue();
        let target_l = 60.0;
        let target = forward(&q(10.0, 0.0, target_l), ExitAngle::SEED);
        for l in (0..=60).map(f64::from) {
            tissue.follow(&q(10.0, 0.0, l));
        }
        let pushed = tissue.displaced(&q(10.0, 0.0, target_l), &target);
        let c = tissue.config().clone();
        assert_relative_eq!(
            (pushed - target).norm(),
            c.target_push_mm.hypot(c.target_push_lateral_mm),
            epsilon = 1e-6
        );
        // Deeper along the needle: the push is along its direction.
        let d = needle_frame(&q(10.0, 0.0, 0.0), ExitAngle::SEED).rotation * Vector3::z();
        assert_relative_eq!((pushed - target).dot(&d), c.target_push_mm, epsilon = 1e-6);
        tissue.follow(&q(10.0, 0.0, 30.0));
        let relaxed = tissue.displaced(&q(10.0, 0.0, 30.0), &target);
        assert_relative_eq!(relaxed, target, epsilon = 1e-12);
    }

    #[test]
    fn each_insertion_draws_its_own_curvature_the_same_for_a_seed() {
        let run = |seed| {
            let mut t = Tissue::new(NeedleConfig::default(), ExitAngle::SEED, seed);
            for _ in 0..3 {
                for l in [0.0, 30.0, 0.0] {
                    t.follow(&q(0.0, 0.0, l));
                }
            }
            t.insertions()
                .iter()
                .map(|r| r.curvature_per_mm)
                .collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a.len(), 3);
        assert_eq!(a, run(7));
        assert_ne!(a[0], a[1]);
        assert_ne!(a, run(8));
    }

    #[test]
    fn an_insertion_is_for_the_target_in_force_as_it_entered_and_a_retract_does_not_take_it() {
        let mut tissue = still_tissue();
        // Out of tissue nothing is noted.
        tissue.follow(&q(10.0, 0.0, 15.0));
        tissue.note_target(7, 0.0, 0.5);
        assert!(tissue.insertions().is_empty());
        for (i, l) in (22..=60).enumerate() {
            tissue.follow(&q(10.0, 0.0, f64::from(l)));
            tissue.note_target(1, 0.01 * i as f64, 1.0 + 0.1 * i as f64);
        }
        // The retract: the same depth, then out; its own target.
        for l in (30..=60).rev() {
            tissue.follow(&q(10.0, 0.0, f64::from(l)));
            tissue.note_target(2, 0.0, 9.0);
        }
        let r = tissue.insertions()[0];
        assert_eq!(r.target_id, Some(1));
        assert_eq!(r.entered_s, Some(1.0));
        assert_relative_eq!(r.deepest_s.unwrap(), 1.0 + 0.1 * 38.0, epsilon = 1e-9);
        assert_relative_eq!(r.target_displacement_mm, 0.38, epsilon = 1e-9);
    }

    #[test]
    fn images_come_every_image_every_s_while_the_tip_is_in_tissue_and_not_out_of_it() {
        let config = NeedleConfig {
            image_every_s: 1.0,
            image_noise_mm: 0.0,
            ..NeedleConfig::default()
        };
        let mut tissue = Tissue::new(config, ExitAngle::SEED, 1);
        let s = 1_000_000_000;
        tissue.follow(&q(10.0, 0.0, 15.0));
        assert_eq!(tissue.image_due(0), None, "out of tissue");
        tissue.follow(&q(10.0, 0.0, 40.0));
        assert_eq!(
            tissue.image_due(s / 2),
            Some(Vector3::zeros()),
            "as it enters"
        );
        assert_eq!(tissue.image_due(s), None, "not half a second later");
        assert!(tissue.image_due(3 * s / 2).is_some(), "a second later");
        tissue.follow(&q(10.0, 0.0, 15.0));
        assert_eq!(tissue.image_due(10 * s), None, "out again");
        // With noise, its own source: the curvature draws do not move.
        let noisy = NeedleConfig::default();
        let mut a = Tissue::new(noisy.clone(), ExitAngle::SEED, 7);
        let mut b = Tissue::new(noisy, ExitAngle::SEED, 7);
        a.follow(&q(10.0, 0.0, 40.0));
        let n = a.image_due(0).unwrap();
        assert!(n.norm() > 0.0 && n.norm() < 5.0, "{n}");
        b.follow(&q(10.0, 0.0, 40.0));
        assert_eq!(
            a.insertions()[0].curvature_per_mm,
            b.insertions()[0].curvature_per_mm
        );
    }
}
