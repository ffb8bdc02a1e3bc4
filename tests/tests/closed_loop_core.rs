//! The guidance loop closed in one process through the pure libraries — the
//! simulated plant (tracker-feed), the pose estimator (registration) and the
//! servo (controller) — at 500 Hz of simulated time, no transport. The same
//! loop over real processes is in `guidance_run.rs`.

use controller::servo::{Controller, TargetResult, TargetSpec, Tracking};
use nalgebra::Point3;
use rand::{SeedableRng, rngs::StdRng};
use registration::{CalibrationOptions, PoseEstimator, calibrate};
use robot_model::{ExitAngle, RobotConfig};
use shared_types::wire::{MarkerSample, PoseStatus};
use tracker_feed::plant::Simulation;
use tracker_feed::synthetic::{CalibrationRecordingSpec, SyntheticRobot, record_calibration};

/// Targets across the workspace, in robot coordinates (mm).
const TARGETS: [(u32, [f64; 3]); 4] = [
    (1, [-40.0, 0.0, 50.0]),   // t 10, θ 0, L 56.6
    (2, [-30.0, 8.0, 45.0]),   // t 14, θ −14.9°, L 43.9
    (3, [-50.0, -15.0, 70.0]), // t 17.8, θ 16.7°, L 73.8
    (4, [-25.0, 0.0, 55.0]),   // t 30, θ 0, L 35.4
];

/// Flies every target with the default plant errors; returns each target's
/// result and the true tip error when it ended (mm).
fn fly(open_loop: bool) -> Vec<(TargetResult, f64)> {
    let config = RobotConfig::default();
    let mut rng = StdRng::seed_from_u64(config.plant.seed);
    let robot = SyntheticRobot::random(&mut rng, config.plant.markers, ExitAngle::SEED);
    let rec = record_calibration(
        &robot,
        &CalibrationRecordingSpec::default(),
        &mut StdRng::seed_from_u64(99),
    );
    let sweeps: Vec<&[_]> = rec.sweeps.iter().map(Vec::as_slice).collect();
    let cal = calibrate(&sweeps, &rec.needle, &CalibrationOptions::default()).unwrap();
    let estimator = PoseEstimator::new(&cal, config.registration);
    let mut sim = Simulation::new(robot.clone(), config.plant);
    // Targets are given in robot coordinates and mapped with the *true* pose,
    // so the true error below includes the calibration's own error.
    let specs = TARGETS.map(|(id, p)| {
        let robot_mm = Point3::from(p);
        let scanner_mm = robot.scanner_from_robot * robot_mm;
        TargetSpec {
            id,
            robot_mm: cal.robot_from_scanner() * scanner_mm,
            scanner_mm,
        }
    });
    let mut controller = Controller::new(config.robot().unwrap(), config.servo, open_loop, specs);
    let mut true_error = std::collections::BTreeMap::new();
    let period_ns = 2_000_000u64;
    for i in 0..60 * 500u64 {
        let now = i * period_ns;
        let sample = sim.sample(period_ns as f64 / 1e9, now, &mut rng);
        let pose = estimator.estimate_sample(&MarkerSample::from_feed(&sample, now).unwrap(), now);
        if pose.status() != Some(PoseStatus::Ok) {
            continue;
        }
        let tracking = Tracking {
            translation_mm: pose.measured_translation_mm,
            rotation_rad: pose.measured_rotation_rad,
            insertion_mm: (pose.has_insertion != 0).then_some(pose.measured_insertion_mm),
        };
        if let Some(c) = controller.on_tracking(&tracking, now) {
            sim.command(&c.joints);
            true_error.insert(c.target.id, (sim.true_tip() - c.target.scanner_mm).norm());
        }
        if controller.done() {
            break;
        }
    }
    assert!(controller.done(), "targets not all done in 60 s");
    controller
        .results()
        .iter()
        .map(|r| (r.clone(), true_error[&r.id]))
        .collect()
}

#[test]
fn servo_on_tracking_brings_every_target_within_half_a_millimetre_in_seconds() {
    for (result, true_error) in fly(false) {
        assert!(result.converged, "target {}: {result:?}", result.id);
        assert!(
            true_error <= 0.5,
            "target {}: true tip error {true_error:.3} mm",
            result.id
        );
        let t = result.time_to_converge_s.unwrap();
        assert!(t < 3.0, "target {}: {t:.2} s to converge", result.id);
        println!(
            "closed loop: target {} true error {true_error:.3} mm after {t:.2} s",
            result.id
        );
    }
}

#[test]
fn open_loop_misses_by_a_millimetre_or_more_on_typical_targets() {
    let results = fly(true);
    let misses = results.iter().filter(|(_, e)| *e >= 1.0).count();
    for (r, e) in &results {
        println!("open loop: target {} true error {e:.3} mm", r.id);
    }
    assert!(
        misses >= 3,
        "only {misses} of {} targets missed by ≥ 1 mm open loop",
        results.len()
    );
}
