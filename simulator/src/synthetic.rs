//! A synthetic robot in a scanner, and calibration recordings made with it.
//!
//! The robot is the truth: a pose in the scanner, an exit angle and markers on
//! its end-effector. A recording is what a tracker would have seen of it while
//! it turned through sweeps and inserted the needle, with the tracker's faults
//! (noise, spikes, dropouts, a wrong tip reading) added from a seeded random
//! source the caller passes in, so a seed reproduces a recording exactly.

use formats::calibration::Calibration;
use formats::feed::{FeedSample, RecordedJoints};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, RngExt};
use rand_distr::{Distribution, Normal, UnitSphere};
use robot_model::{ExitAngle, Joints, forward};

/// The true robot: where it is in the scanner and where its markers are.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticRobot {
    /// The robot frame at home, in scanner coordinates.
    pub scanner_from_robot: Isometry3<f64>,
    /// The needle's exit angle.
    pub exit_angle: ExitAngle,
    /// Each marker's position on the end-effector at home, in robot coordinates (mm).
    pub markers_home_robot_mm: Vec<Point3<f64>>,
}

/// Closest two markers may be, and the least height of m3 over the line m1–m2,
/// when markers are placed at random (mm): real marker tools are built so.
const MIN_MARKER_SPACING_MM: f64 = 10.0;

impl SyntheticRobot {
    /// A robot at a random pose (any orientation, origin within ±100 mm of the
    /// scanner's isocentre) with `marker_count` markers placed at random on the
    /// end-effector: 15–35 mm from the axis, 0–40 mm behind the exit point,
    /// at least 10 mm apart.
    pub fn random(rng: &mut impl Rng, marker_count: usize, exit_angle: ExitAngle) -> Self {
        let axis: [f64; 3] = UnitSphere.sample(rng);
        let angle = rng.random_range(0.0..std::f64::consts::PI);
        let rotation = UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(Vector3::from(axis)),
            angle,
        );
        let origin = Vector3::from_fn(|_, _| rng.random_range(-100.0..100.0));
        Self::with_random_markers(
            rng,
            Isometry3::from_parts(Translation3::from(origin), rotation),
            marker_count,
            exit_angle,
        )
    }

    /// A robot at a given pose with markers placed at random as in [`Self::random`].
    pub fn with_random_markers(
        rng: &mut impl Rng,
        scanner_from_robot: Isometry3<f64>,
        marker_count: usize,
        exit_angle: ExitAngle,
    ) -> Self {
        let mut markers: Vec<Point3<f64>> = Vec::with_capacity(marker_count);
        while markers.len() < marker_count {
            let r = rng.random_range(15.0..35.0);
            let phi = rng.random_range(0.0..std::f64::consts::TAU);
            let p = Point3::new(r * phi.cos(), r * phi.sin(), rng.random_range(-40.0..0.0));
            let spaced = markers
                .iter()
                .all(|m| (m - p).norm() >= MIN_MARKER_SPACING_MM);
            let triangle_ok = markers.len() != 2 || {
                let x = (markers[1] - markers[0]).normalize();
                x.cross(&(p - markers[0])).norm() >= MIN_MARKER_SPACING_MM
            };
            if spaced && triangle_ok {
                markers.push(p);
            }
        }
        Self {
            scanner_from_robot,
            exit_angle,
            markers_home_robot_mm: markers,
        }
    }

    /// The end-effector pose for joints `q`, in robot coordinates: `Tz(t)·Rz(θ)`.
    pub fn robot_from_end_effector(q: &Joints) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, q.translation_mm),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q.rotation_rad),
        )
    }

    /// True marker positions for joints `q`, in scanner coordinates.
    pub fn markers_at(&self, q: &Joints) -> Vec<Point3<f64>> {
        let scanner_from_ee = self.scanner_from_robot * Self::robot_from_end_effector(q);
        self.markers_home_robot_mm
            .iter()
            .map(|p| scanner_from_ee * p)
            .collect()
    }

    /// True needle tip for joints `q`, in scanner coordinates.
    pub fn tip_at(&self, q: &Joints) -> Point3<f64> {
        self.scanner_from_robot * forward(q, self.exit_angle)
    }

    /// The calibration a perfect calibration would find (no quality figures).
    pub fn truth(&self) -> Calibration {
        let home = self.markers_at(&Joints::default());
        let (m1, m2, m3) = (home[0], home[1], home[2]);
        // The same three-point frame as design §2, written out so that the
        // truth does not depend on the code under test.
        let x = (m2 - m1).normalize();
        let z = x.cross(&(m3 - m1)).normalize();
        let y = z.cross(&x);
        let rot =
            nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
        let scanner_from_marker_home = Isometry3::from_parts(
            Translation3::from((m1.coords + m2.coords + m3.coords) / 3.0),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        Calibration {
            scanner_from_robot: self.scanner_from_robot,
            robot_from_marker_home: self.scanner_from_robot.inverse() * scanner_from_marker_home,
            exit_angle_rad: self.exit_angle.radians(),
            marker_model_mm: home
                .iter()
                .map(|p| scanner_from_marker_home.inverse() * p)
                .collect(),
            quality: None,
            timing: None,
        }
    }
}

/// How the tracker errs on marker readings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerNoise {
    /// Gaussian noise on every coordinate (σ, mm).
    pub sigma_mm: f64,
    /// Share of readings replaced by a spike.
    pub spike_fraction: f64,
    /// Spike displacement range (mm), in a random direction.
    pub spike_mm: (f64, f64),
    /// Share of readings missing (marker not seen).
    pub dropout_fraction: f64,
}

impl Default for MarkerNoise {
    /// The test conditions: σ 0.12 mm, 3% spikes of 8–15 mm, 1.5% missing.
    fn default() -> Self {
        Self {
            sigma_mm: 0.12,
            spike_fraction: 0.03,
            spike_mm: (8.0, 15.0),
            dropout_fraction: 0.015,
        }
    }
}

impl MarkerNoise {
    /// One reading of a marker at `truth`.
    pub fn read(&self, truth: &Point3<f64>, rng: &mut impl Rng) -> Option<Point3<f64>> {
        if rng.random_bool(self.dropout_fraction.clamp(0.0, 1.0)) {
            return None;
        }
        if rng.random_bool(self.spike_fraction.clamp(0.0, 1.0)) {
            let dir: [f64; 3] = UnitSphere.sample(rng);
            let (lo, hi) = self.spike_mm;
            let size = if hi > lo {
                rng.random_range(lo..hi)
            } else {
                lo
            };
            return Some(truth + Vector3::from(dir) * size);
        }
        Some(truth + gaussian(self.sigma_mm, rng))
    }
}

/// Isotropic Gaussian noise, σ per coordinate (zero for σ ≤ 0).
pub fn gaussian(sigma: f64, rng: &mut impl Rng) -> Vector3<f64> {
    match Normal::new(0.0, sigma.max(0.0)) {
        Ok(n) => Vector3::from_fn(|_, _| n.sample(rng)),
        Err(_) => Vector3::zeros(),
    }
}

/// What to record for a calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationRecordingSpec {
    /// Translations of the sweeps (mm), one sweep each.
    pub sweep_translations_mm: Vec<f64>,
    /// Samples per sweep.
    pub samples_per_sweep: usize,
    /// The arc each sweep turns through, centred on rotation 0 (degrees).
    pub sweep_arc_deg: f64,
    /// Insertion depths of the tip readings (mm).
    pub tip_depths_mm: Vec<f64>,
    /// Gaussian noise on a tip reading (σ per coordinate, mm).
    pub tip_sigma_mm: f64,
    /// How many tip readings are wrong, and by how much (mm, across the needle).
    pub tip_outliers: usize,
    /// Displacement of a wrong tip reading (mm).
    pub tip_outlier_mm: f64,
    /// Marker reading errors.
    pub marker_noise: MarkerNoise,
    /// Sample period in the recording (ns).
    pub period_ns: u64,
}

impl Default for CalibrationRecordingSpec {
    /// Three full-turn sweeps of 200 samples at 0, 20 and 40 mm; eight tip
    /// readings over 30–80 mm with σ 0.2 mm, one of them off by 6 mm; the
    /// default marker noise; 100 Hz.
    fn default() -> Self {
        Self {
            sweep_translations_mm: vec![0.0, 20.0, 40.0],
            samples_per_sweep: 200,
            sweep_arc_deg: 360.0,
            tip_depths_mm: (0..8).map(|i| 30.0 + 50.0 * i as f64 / 7.0).collect(),
            tip_sigma_mm: 0.2,
            tip_outliers: 1,
            tip_outlier_mm: 6.0,
            marker_noise: MarkerNoise::default(),
            period_ns: 10_000_000,
        }
    }
}

/// A recording for calibration: sweeps, the needle file, and the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationRecording {
    /// One list of samples per sweep.
    pub sweeps: Vec<Vec<FeedSample>>,
    /// Tip readings at home, with the markers.
    pub needle: Vec<FeedSample>,
    /// The robot's true calibration.
    pub truth: Calibration,
}

/// Records sweeps and tip readings of `robot` as the spec says.
pub fn record_calibration<R: Rng>(
    robot: &SyntheticRobot,
    spec: &CalibrationRecordingSpec,
    rng: &mut R,
) -> CalibrationRecording {
    let mut t_ns = 0u64;
    let mut sample = |seq: u64, q: Joints, tip: Option<Point3<f64>>, rng: &mut R| {
        t_ns += spec.period_ns;
        FeedSample {
            seq,
            t_ns,
            markers: robot
                .markers_at(&q)
                .iter()
                .map(|p| spec.marker_noise.read(p, rng))
                .collect(),
            tip,
            joints: RecordedJoints {
                translation_mm: Some(q.translation_mm),
                rotation_rad: Some(q.rotation_rad),
                insertion_mm: Some(q.insertion_mm),
            },
        }
    };
    let arc = spec.sweep_arc_deg.to_radians();
    let n = spec.samples_per_sweep.max(2);
    let full_turn = spec.sweep_arc_deg >= 360.0;
    let sweeps = spec
        .sweep_translations_mm
        .iter()
        .map(|&t| {
            (0..n)
                .map(|i| {
                    // A full turn must not sample θ = ±180° twice.
                    let f = if full_turn {
                        i as f64 / n as f64
                    } else {
                        i as f64 / (n - 1) as f64
                    };
                    let q = Joints {
                        translation_mm: t,
                        rotation_rad: -arc / 2.0 + f * arc,
                        insertion_mm: 0.0,
                    };
                    sample(i as u64, q, None, rng)
                })
                .collect()
        })
        .collect();
    let depths = &spec.tip_depths_mm;
    let mut wrong = vec![false; depths.len()];
    for _ in 0..spec.tip_outliers.min(depths.len()) {
        let free: Vec<usize> = (0..depths.len()).filter(|i| !wrong[*i]).collect();
        wrong[free[rng.random_range(0..free.len())]] = true;
    }
    let needle_dir = robot.scanner_from_robot.rotation
        * Vector3::new(
            -robot.exit_angle.radians().sin(),
            0.0,
            robot.exit_angle.radians().cos(),
        );
    let needle = depths
        .iter()
        .zip(&wrong)
        .enumerate()
        .map(|(i, (&depth, &is_wrong))| {
            let q = Joints {
                insertion_mm: depth,
                ..Joints::default()
            };
            let mut tip = robot.tip_at(&q) + gaussian(spec.tip_sigma_mm, rng);
            if is_wrong {
                let dir: [f64; 3] = UnitSphere.sample(rng);
                let across = Vector3::from(dir).cross(&needle_dir).normalize();
                tip += across * spec.tip_outlier_mm;
            }
            sample(i as u64, q, Some(tip), rng)
        })
        .collect();
    CalibrationRecording {
        sweeps,
        needle,
        truth: robot.truth(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn robot(seed: u64, markers: usize) -> SyntheticRobot {
        SyntheticRobot::random(&mut StdRng::seed_from_u64(seed), markers, ExitAngle::SEED)
    }

    #[test]
    fn truth_is_a_valid_calibration_file() {
        for seed in 0..20 {
            let truth = robot(seed, 3 + (seed as usize % 6)).truth();
            // The reader checks rigidity and that the model is in its own frame.
            Calibration::from_json(&truth.to_json(), "truth.json").unwrap();
        }
    }

    #[test]
    fn a_tool_carries_as_many_markers_as_a_wire_sample_holds() {
        assert_eq!(
            robot_model::TOOL_MARKERS,
            shared_types::MIN_MARKERS..=shared_types::MAX_MARKERS
        );
        for n in [
            *robot_model::TOOL_MARKERS.start(),
            *robot_model::TOOL_MARKERS.end(),
        ] {
            let seen: Vec<_> = robot(7, n)
                .markers_at(&Joints::default())
                .into_iter()
                .map(Some)
                .collect();
            let sample = shared_types::wire::MarkerSample::new(1, 0, 0, &seen, None, [None; 3])
                .expect("fits the wire");
            assert_eq!(sample.markers().collect::<Vec<_>>(), seen);
        }
    }

    #[test]
    fn markers_move_rigidly_with_the_joints() {
        let r = robot(4, 6);
        let home = r.markers_at(&Joints::default());
        let q = Joints {
            translation_mm: 17.0,
            rotation_rad: -0.4,
            insertion_mm: 50.0,
        };
        let moved = r.markers_at(&q);
        for i in 0..home.len() {
            for j in 0..home.len() {
                assert_relative_eq!(
                    (home[i] - home[j]).norm(),
                    (moved[i] - moved[j]).norm(),
                    epsilon = 1e-9
                );
            }
        }
        // Markers keep at least the spacing they were placed with.
        for i in 0..home.len() {
            for j in (i + 1)..home.len() {
                assert!((home[i] - home[j]).norm() >= MIN_MARKER_SPACING_MM);
            }
        }
    }

    #[test]
    fn tip_follows_the_forward_kinematics_through_the_pose() {
        let r = robot(8, 4);
        let q = Joints {
            translation_mm: 10.0,
            rotation_rad: 0.2,
            insertion_mm: 60.0,
        };
        let in_robot = r.scanner_from_robot.inverse() * r.tip_at(&q);
        assert_relative_eq!(in_robot, forward(&q, ExitAngle::SEED), epsilon = 1e-9);
    }

    #[test]
    fn fault_rates_match_their_settings() {
        let noise = MarkerNoise::default();
        let mut rng = StdRng::seed_from_u64(1);
        let truth = Point3::new(1.0, 2.0, 3.0);
        let n = 100_000;
        let (mut missing, mut spikes) = (0, 0);
        for _ in 0..n {
            match noise.read(&truth, &mut rng) {
                None => missing += 1,
                Some(p) if (p - truth).norm() >= 8.0 => spikes += 1,
                Some(p) => assert!((p - truth).norm() < 2.0),
            }
        }
        // 1.5% missing and 3% of the seen readings spiked, to within 4σ of a binomial.
        let within = |count: usize, p: f64| {
            ((count as f64) - n as f64 * p).abs() < 4.0 * (n as f64 * p * (1.0 - p)).sqrt()
        };
        assert!(within(missing, 0.015), "{missing} missing");
        assert!(within(spikes, 0.03 * 0.985), "{spikes} spikes");
    }

    #[test]
    fn recording_has_the_sweeps_and_depths_asked_for() {
        let r = robot(2, 3);
        let spec = CalibrationRecordingSpec::default();
        let rec = record_calibration(&r, &spec, &mut StdRng::seed_from_u64(2));
        assert_eq!(rec.sweeps.len(), 3);
        assert!(rec.sweeps.iter().all(|s| s.len() == 200));
        let t: Vec<f64> = rec
            .sweeps
            .iter()
            .map(|s| s[0].joints.translation_mm.unwrap())
            .collect();
        assert_eq!(t, vec![0.0, 20.0, 40.0]);
        let depths: Vec<f64> = rec
            .needle
            .iter()
            .map(|s| s.joints.insertion_mm.unwrap())
            .collect();
        assert_eq!(depths, spec.tip_depths_mm);
        // Exactly one tip reading is 6 mm off the true needle.
        let off = rec
            .needle
            .iter()
            .filter(|s| {
                let q = Joints {
                    insertion_mm: s.joints.insertion_mm.unwrap(),
                    ..Joints::default()
                };
                (s.tip.unwrap() - r.tip_at(&q)).norm() > 4.0
            })
            .count();
        assert_eq!(off, 1);
    }
}
