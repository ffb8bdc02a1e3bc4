//! The per-sample work of the pipeline, without any transport:
//! `cargo bench -p guidance --bench per_sample`.

use std::hint::black_box;

use bench::Setup;
use controller::encoders::EncoderReading;
use controller::servo::TrackedPose;
use controller::tracking::Measured;
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Point3;
use registration::fit_rigid;
use robot_model::measured_joints;

fn per_sample(c: &mut Criterion) {
    let setup = Setup::new(4).expect("the seed's robot");
    let estimator = setup.estimator();
    let sample = setup.samples[10];
    let markers: Vec<Option<Point3<f64>>> = sample.markers().collect();
    let model = &setup.calibration.marker_model_mm;
    let fit = fit_rigid(model, &markers).expect("a clean sample fits");
    let end_effector = setup.calibration.robot_from_scanner()
        * fit.scanner_from_marker
        * setup.calibration.robot_from_marker_home.inverse();
    let robot = setup.robot().expect("robot");
    let target_robot = setup.target.robot_mm;

    c.bench_function("lsq_pose (fit_rigid, 4 markers)", |b| {
        b.iter(|| fit_rigid(black_box(model), black_box(&markers)))
    });
    c.bench_function("measured_joints", |b| {
        b.iter(|| measured_joints(black_box(&end_effector)))
    });
    c.bench_function("ik (Robot::reach)", |b| {
        b.iter(|| robot.reach(black_box(&target_robot)))
    });
    c.bench_function("registration + control step (a pose)", |b| {
        let mut controller = setup.controller().expect("controller");
        let mut now = 1_000_000u64;
        b.iter(|| {
            now += 1_000_000;
            let pose = estimator.estimate_sample(black_box(&sample), now);
            let tracked = TrackedPose {
                stamp_ns: now,
                measured: Measured {
                    translation_mm: pose.measured_translation_mm,
                    rotation_rad: pose.measured_rotation_rad,
                    insertion_mm: None,
                },
            };
            let _ = controller.on_pose(&tracked, now);
            controller
                .step(now)
                .map(|c| c.to_wire(1, Some(&pose), 0, now))
        })
    });
    c.bench_function(
        "encoder step (a joint state into the history, then the inner loop)",
        |b| {
            let mut controller = setup.controller().expect("controller");
            let mut now = 1_000_000u64;
            b.iter(|| {
                now += 1_000_000;
                let reading = EncoderReading {
                    acquired_ns: now,
                    joints: [10.0, 0.0, 40.0],
                };
                let _ = controller.on_joint_state(black_box(&reading), now);
                controller.step(now).map(|c| c.to_wire(1, None, now, now))
            })
        },
    );
}

criterion_group!(benches, per_sample);
criterion_main!(benches);
