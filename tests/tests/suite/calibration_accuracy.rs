//! Calibration accuracy on synthetic recordings, across many seeds and poses,
//! in the conditions of the geometry-core issue: marker noise σ 0.12 mm, 3% of
//! readings replaced by 8–15 mm spikes, 1.5% missing, two or three sweeps of 200
//! samples, eight tip readings over 30–80 mm with one off by 6 mm.

use rand::{RngExt, SeedableRng, rngs::StdRng};
use registration::{CalibrationErrors, CalibrationOptions, calibrate};
use robot_model::ExitAngle;
use simulator::synthetic::{CalibrationRecordingSpec, SyntheticRobot, record_calibration};

/// The accuracy a calibration must reach (the bounds).
const AXIS_DEG: f64 = 0.1;
const X_AXIS_DEG: f64 = 1.0;
const ORIGIN_MM: f64 = 1.0;
const EXIT_ANGLE_DEG: f64 = 0.8;

const SEEDS: u64 = 200;

/// A random robot (pose, 3–8 markers, exit angle 30–60°) recorded with two
/// sweeps (0, 40 mm) on even seeds and three (0, 20, 40 mm) on odd ones.
fn errors_for_seed(seed: u64, options: &CalibrationOptions) -> CalibrationErrors {
    let mut rng = StdRng::seed_from_u64(seed);
    let markers = rng.random_range(3..=8);
    let exit = ExitAngle::from_degrees(rng.random_range(30.0..60.0)).unwrap();
    let robot = SyntheticRobot::random(&mut rng, markers, exit);
    let mut spec = CalibrationRecordingSpec::default();
    if seed % 2 == 0 {
        spec.sweep_translations_mm = vec![0.0, 40.0];
    }
    let rec = record_calibration(&robot, &spec, &mut rng);
    let sweeps: Vec<&[_]> = rec.sweeps.iter().map(Vec::as_slice).collect();
    let cal = calibrate(&sweeps, &rec.needle, options)
        .unwrap_or_else(|e| panic!("seed {seed}: calibration failed: {e}"));
    CalibrationErrors::between(&cal, &rec.truth)
}

fn misses_a_bound(e: &CalibrationErrors) -> bool {
    e.axis_deg > AXIS_DEG
        || e.x_axis_deg > X_AXIS_DEG
        || e.origin_mm > ORIGIN_MM
        || e.exit_angle_deg > EXIT_ANGLE_DEG
}

#[test]
fn calibration_meets_the_accuracy_bounds_despite_spikes_dropouts_and_a_bad_tip() {
    let mut worst = [0.0f64; 4];
    for seed in 0..SEEDS {
        let e = errors_for_seed(seed, &CalibrationOptions::default());
        assert!(
            !misses_a_bound(&e),
            "seed {seed}: axis {:.4}° (≤ {AXIS_DEG}), x̂ {:.4}° (≤ {X_AXIS_DEG}), origin {:.4} mm (≤ {ORIGIN_MM}), exit angle {:.4}° (≤ {EXIT_ANGLE_DEG})",
            e.axis_deg,
            e.x_axis_deg,
            e.origin_mm,
            e.exit_angle_deg
        );
        for (w, v) in
            worst
                .iter_mut()
                .zip([e.axis_deg, e.x_axis_deg, e.origin_mm, e.exit_angle_deg])
        {
            *w = w.max(v);
        }
    }
    println!(
        "robust, worst of {SEEDS} seeds: axis {:.4}°, x̂ {:.4}°, origin {:.4} mm, exit angle {:.4}°",
        worst[0], worst[1], worst[2], worst[3]
    );
}

#[test]
fn plain_least_squares_misses_the_bounds_on_the_same_data() {
    let mut missed = 0;
    let mut worst = [0.0f64; 4];
    for seed in 0..SEEDS {
        let e = errors_for_seed(seed, &CalibrationOptions::plain_least_squares());
        missed += usize::from(misses_a_bound(&e));
        for (w, v) in
            worst
                .iter_mut()
                .zip([e.axis_deg, e.x_axis_deg, e.origin_mm, e.exit_angle_deg])
        {
            *w = w.max(v);
        }
    }
    println!(
        "plain least squares: {missed} of {SEEDS} seeds miss a bound; worst axis {:.4}°, x̂ {:.4}°, origin {:.4} mm, exit angle {:.4}°",
        worst[0], worst[1], worst[2], worst[3]
    );
    // Without rejection the spikes pull the circle centres and the bad tip pulls
    // the needle: most recordings miss, and the worst misses by a wide margin.
    assert!(
        missed as u64 * 2 > SEEDS,
        "only {missed} of {SEEDS} seeds missed a bound"
    );
    assert!(
        worst[0] > 2.0 * AXIS_DEG,
        "worst plain axis error {:.4}°",
        worst[0]
    );
    assert!(
        worst[3] > 1.5 * EXIT_ANGLE_DEG,
        "worst plain exit-angle error {:.4}°",
        worst[3]
    );
}
