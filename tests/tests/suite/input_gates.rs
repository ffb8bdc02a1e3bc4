//! Input the loop cannot trust, fed by replay through the real processes:
//! each bad sample is refused with its status, counted, and no setpoint is
//! computed from it.

use std::collections::BTreeMap;
use std::time::Duration;

use formats::calibration::Calibration;
use formats::feed::FeedSample;
use integration_tests::{EndlessLoop, Proc, Witness, path, simulated_samples, write_feed};
use nalgebra::{Point3, Vector3};
use robot_model::Joints;
use shared_types::process_stats::ProcessStats;
use shared_types::wire::JointSetpoint;
use transport::services::Services;

/// Spoils sample `i` as `fault` says; returns the status (or count) it must earn.
fn spoil(
    samples: &mut [FeedSample],
    i: usize,
    fault: &str,
    base_shift: Vector3<f64>,
) -> &'static str {
    let s = &mut samples[i];
    let seen: Vec<Point3<f64>> = s.markers.iter().map(|m| m.expect("clean feed")).collect();
    let m = |k: usize| seen[k];
    match fault {
        "nan" => {
            s.markers[1] = Some(Point3::new(f64::NAN, m(1).y, m(1).z));
            "non_finite"
        }
        "inf" => {
            s.markers[2] = Some(Point3::new(m(2).x, f64::INFINITY, m(2).z));
            "non_finite"
        }
        "two_markers" => {
            s.markers[0] = None;
            s.markers[3] = None;
            "too_few_markers"
        }
        "collinear" => {
            let (a, b) = (m(0), m(1));
            for k in 0..4 {
                s.markers[k] = Some(a + (b - a) * k as f64);
            }
            "degenerate_markers"
        }
        "jump" => {
            s.markers[3] = Some(m(3) + Vector3::new(0.0, 8.0, 0.0));
            "marker_jump"
        }
        "fre" => {
            // Each marker off by 2.5 mm (within the 5 mm jump gate), not rigidly.
            let offsets = [
                Vector3::new(2.5, 0.0, 0.0),
                Vector3::new(0.0, -2.5, 0.0),
                Vector3::new(0.0, 0.0, 2.5),
                Vector3::new(-2.5, 0.0, 0.0),
            ];
            for (k, o) in offsets.iter().enumerate() {
                s.markers[k] = Some(m(k) + o);
            }
            "fre_too_high"
        }
        "base" => {
            // The whole end-effector 3 mm off the calibrated axis, rigidly.
            for k in 0..4 {
                s.markers[k] = Some(m(k) + base_shift);
            }
            "base_moved"
        }
        "backwards" => {
            s.t_ns -= 10_000_000;
            "time_backwards"
        }
        other => panic!("no fault {other}"),
    }
}

#[test]
fn every_untrusted_sample_is_refused_counted_and_gets_no_setpoint() {
    let mut l = EndlessLoop::start("gates", "id,x_mm,y_mm,z_mm\n1,-40,5,45\n");
    let d = l.dir.path().to_path_buf();
    let d = d.as_path();
    let (calibration_file, config) = (l.calibration.clone(), l.config.clone());
    let calibration = Calibration::read_file(&calibration_file).unwrap();

    let held = Joints {
        translation_mm: 10.0,
        rotation_rad: 0.05,
        insertion_mm: 50.0,
    };
    let mut samples = simulated_samples(held, 150, false);
    let base_shift = calibration.scanner_from_robot.rotation * Vector3::new(3.0, 0.0, 0.0);
    let faults = [
        "nan",
        "inf",
        "two_markers",
        "collinear",
        "jump",
        "fre",
        "base",
        "backwards",
    ];
    let mut expected: BTreeMap<&str, u64> = BTreeMap::new();
    let mut spoiled = Vec::new();
    for (k, fault) in faults.iter().enumerate() {
        let i = 20 + 10 * k;
        let status = spoil(&mut samples, i, fault, base_shift);
        *expected.entry(status).or_default() += 1;
        spoiled.push((i, samples[i].seq, status));
    }
    // A duplicate sequence number (a later time), and a gap of two.
    samples[105].seq = samples[104].seq;
    *expected.entry("not_newer").or_default() += 1;
    for s in &mut samples[115..] {
        s.seq += 2;
    }
    // The base moves against the scanner and stays moved for 15 samples
    // (300 ms at the replay's 50 Hz): the controller must hold, and report it.
    for i in 120..135 {
        let status = spoil(&mut samples, i, "base", base_shift);
        *expected.entry(status).or_default() += 1;
        spoiled.push((i, samples[i].seq, status));
    }
    let feed = d.join("untrusted.csv");
    write_feed(&feed, &samples);

    // Offline, the same registration code: exact statuses per sample.
    let poses_csv = d.join("poses.csv");
    let out = integration_tests::run(
        "registration",
        [
            "process",
            "--feed",
            &path(&feed),
            "--calibration",
            &path(&calibration_file),
            "--config",
            &path(&config),
            "--out",
            &path(&poses_csv),
        ],
    );
    assert!(out.status.success(), "{}", integration_tests::stderr(&out));
    let rows = std::fs::read_to_string(&poses_csv).unwrap();
    let status_of: BTreeMap<usize, String> = rows
        .lines()
        .skip(1)
        .enumerate()
        .map(|(i, l)| (i, l.split(',').nth(2).unwrap().to_string()))
        .collect();
    for (i, _, status) in &spoiled {
        assert_eq!(status_of[i], *status, "sample {i}");
    }
    let usable = status_of.values().filter(|s| *s == "ok").count();
    assert_eq!(
        usable,
        samples.len() - spoiled.len(),
        "only the spoiled are refused offline"
    );

    // Live: registration and controller over shared memory, fed by replay.
    let prefix = l.prefix.clone();
    let reg_stats = d.join("registration.json");
    let mut witness = Witness::<JointSetpoint>::open(&prefix, Services::setpoints);
    let mut replay = Proc::start(
        "tracker-feed",
        &[
            "replay",
            &path(&feed),
            // Slow enough that registration takes every sample: the counts are exact.
            "--rate",
            "50",
            "--wait-for-subscribers",
            "1",
            "--prefix",
            &prefix,
        ],
        d,
        "replay",
    );
    let mut setpoints = Vec::new();
    while replay.child.try_wait().unwrap().is_none() {
        witness.wait(Duration::from_millis(50));
        setpoints.extend(witness.drain());
    }
    // The replay has sent everything: registration takes what is left in
    // its buffer as it stops, so its counts are whole without waiting.
    while let Some(sp) = witness.try_receive() {
        setpoints.push(sp);
    }
    l.stop();

    let counts = ProcessStats::read(&reg_stats).unwrap().consumed.unwrap();
    // Every sample published is processed, superseded or refused; the
    // sequence numbers that never came are lost: 105 (replaced by the
    // duplicate) and the gap of two.
    let rejected: u64 = counts.rejected.values().sum();
    assert_eq!(
        counts.processed + counts.superseded + rejected,
        samples.len() as u64,
        "{counts:?}"
    );
    if counts.superseded == 0 {
        for (status, n) in &expected {
            assert_eq!(
                counts.rejected.get(*status),
                Some(n),
                "{status}: {counts:?}"
            );
        }
    } else {
        // The VM stalled registration long enough for a sample to be
        // overtaken: every count is then at most what was spoiled.
        for (status, n) in &expected {
            assert!(
                counts.rejected.get(*status).unwrap_or(&0) <= n,
                "{status}: {counts:?}"
            );
        }
    }
    assert_eq!(counts.lost, 3, "{counts:?}");
    // Never outside the limits, never a step beyond the maximum (0.25 mm, 0.25°).
    let robot = robot_model::RobotConfig::default()
        .robot_with_exit_angle(
            robot_model::ExitAngle::from_radians(calibration.exit_angle_rad).unwrap(),
        )
        .unwrap();
    let workspace = robot.workspace();
    for pair in setpoints.windows(2) {
        let (a, b) = (pair[0].joints, pair[1].joints);
        assert!((b[0] - a[0]).abs() <= 0.25 + 1e-9, "{a:?} → {b:?}");
        assert!(
            (b[1] - a[1]).abs() <= 0.25f64.to_radians() + 1e-12,
            "{a:?} → {b:?}"
        );
        assert!((b[2] - a[2]).abs() <= 0.25 + 1e-9, "{a:?} → {b:?}");
    }
    for sp in &setpoints {
        let q = Joints::from(sp.joints);
        assert!(
            workspace.violations(&q).is_empty(),
            "{q:?} outside the limits"
        );
    }
    // No setpoint from a refused sample; setpoints from the others.
    assert!(setpoints.len() >= 100, "{} setpoints", setpoints.len());
    let hold = setpoints
        .iter()
        .position(|sp| sp.status() == Some(shared_types::wire::SetpointStatus::Holding))
        .expect("the controller held while the base was off");
    assert!(
        setpoints[..hold]
            .iter()
            .any(|sp| sp.source_seq == samples[119].seq),
        "the hold came after the base moved"
    );
    let log = l.controller.log_text();
    assert!(
        log.contains("stale tracking: no usable pose for 200 ms"),
        "{log}"
    );
    for sp in &setpoints {
        assert!(
            !spoiled.iter().any(|(_, seq, _)| *seq == sp.source_seq),
            "a setpoint from refused sample {}",
            sp.source_seq
        );
    }
}
