//! Recordings that cannot give a calibration are refused with what is missing.

use formats::feed::FeedSample;
use rand::{SeedableRng, rngs::StdRng};
use registration::{CalibrationError, CalibrationOptions, Input, calibrate};
use robot_model::ExitAngle;
use simulator::synthetic::{
    CalibrationRecording, CalibrationRecordingSpec, SyntheticRobot, record_calibration,
};

fn recording(spec: CalibrationRecordingSpec) -> CalibrationRecording {
    let mut rng = StdRng::seed_from_u64(11);
    let robot = SyntheticRobot::random(&mut rng, 4, ExitAngle::SEED);
    record_calibration(&robot, &spec, &mut rng)
}

fn run(sweeps: &[Vec<FeedSample>], needle: &[FeedSample]) -> Result<(), CalibrationError> {
    let sweeps: Vec<&[FeedSample]> = sweeps.iter().map(Vec::as_slice).collect();
    calibrate(&sweeps, needle, &CalibrationOptions::default()).map(|_| ())
}

#[test]
fn one_sweep_is_not_enough_for_the_axis() {
    let rec = recording(CalibrationRecordingSpec::default());
    let err = run(&rec.sweeps[..1], &rec.needle).unwrap_err();
    assert_eq!(err, CalibrationError::TooFewSweeps { given: 1 });
    assert!(
        err.to_string()
            .contains("at least 2 rotation sweeps at different translations")
    );
}

#[test]
fn sweeps_at_one_translation_cannot_orient_the_axis() {
    let rec = recording(CalibrationRecordingSpec {
        sweep_translations_mm: vec![20.0, 20.0],
        ..Default::default()
    });
    let err = run(&rec.sweeps, &rec.needle).unwrap_err();
    assert!(
        matches!(err, CalibrationError::SameTranslation { translation_mm } if translation_mm == 20.0),
        "{err}"
    );
}

#[test]
fn a_sweep_spanning_thirty_degrees_is_too_small_an_arc() {
    let rec = recording(CalibrationRecordingSpec {
        sweep_arc_deg: 30.0,
        ..Default::default()
    });
    let err = run(&rec.sweeps, &rec.needle).unwrap_err();
    let CalibrationError::ArcTooSmall {
        input,
        arc_deg,
        needed_deg,
        ..
    } = err
    else {
        panic!("{err}")
    };
    assert_eq!(input, Input::Sweep(0));
    assert!((arc_deg - 30.0).abs() < 2.0, "measured arc {arc_deg}°");
    assert_eq!(needed_deg, 45.0);
}

#[test]
fn a_partial_arc_of_ninety_degrees_still_calibrates() {
    let rec = recording(CalibrationRecordingSpec {
        sweep_arc_deg: 90.0,
        ..Default::default()
    });
    let sweeps: Vec<&[FeedSample]> = rec.sweeps.iter().map(Vec::as_slice).collect();
    let cal = calibrate(&sweeps, &rec.needle, &CalibrationOptions::default()).unwrap();
    let e = registration::CalibrationErrors::between(&cal, &rec.truth);
    // A quarter turn locates circle centres less well; the axis is still good to
    // a few tenths of a degree.
    assert!(e.axis_deg < 0.5 && e.origin_mm < 2.0, "{e:?}");
}

#[test]
fn tip_readings_at_one_depth_are_refused() {
    let rec = recording(CalibrationRecordingSpec {
        tip_depths_mm: vec![50.0; 5],
        tip_outliers: 0,
        ..Default::default()
    });
    let err = run(&rec.sweeps, &rec.needle).unwrap_err();
    assert!(
        matches!(err, CalibrationError::TooFewTipDepths { distinct: 1, .. }),
        "{err}"
    );
    assert_eq!(err.input(), Some(Input::Needle));
}

#[test]
fn tip_reading_without_a_depth_is_refused() {
    let mut rec = recording(CalibrationRecordingSpec::default());
    rec.needle[2].joints.insertion_mm = None;
    let err = run(&rec.sweeps, &rec.needle).unwrap_err();
    assert_eq!(
        err,
        CalibrationError::TipWithoutInsertion {
            seq: rec.needle[2].seq
        }
    );
}

#[test]
fn needle_file_away_from_home_is_refused() {
    let mut rec = recording(CalibrationRecordingSpec::default());
    rec.needle[0].joints.translation_mm = Some(12.0);
    let err = run(&rec.sweeps, &rec.needle).unwrap_err();
    assert!(
        matches!(err, CalibrationError::NotAtHome { joint: "translation_mm", value, .. } if value == 12.0),
        "{err}"
    );
}

#[test]
fn sweep_without_translation_column_is_refused() {
    let mut rec = recording(CalibrationRecordingSpec::default());
    for s in &mut rec.sweeps[1] {
        s.joints.translation_mm = None;
    }
    let err = run(&rec.sweeps, &rec.needle).unwrap_err();
    assert_eq!(
        err,
        CalibrationError::NoTranslation {
            input: Input::Sweep(1)
        }
    );
}

#[test]
fn marker_never_seen_at_home_is_named() {
    let mut rec = recording(CalibrationRecordingSpec::default());
    for s in &mut rec.needle {
        s.markers[3] = None;
    }
    let err = run(&rec.sweeps, &rec.needle).unwrap_err();
    assert_eq!(err, CalibrationError::MarkerNotSeenAtHome { marker: 4 });
}

#[test]
fn nan_reading_is_refused_with_its_sample() {
    let mut rec = recording(CalibrationRecordingSpec::default());
    let seq = rec.sweeps[0][17].seq;
    rec.sweeps[0][17].markers[1] = Some(nalgebra::Point3::new(1.0, f64::NAN, 0.0));
    let err = run(&rec.sweeps, &rec.needle).unwrap_err();
    assert_eq!(
        err,
        CalibrationError::NonFinite {
            input: Input::Sweep(0),
            seq,
            what: "m2".into()
        }
    );
}

#[test]
fn a_marker_seen_too_rarely_in_a_sweep_is_named() {
    let mut rec = recording(CalibrationRecordingSpec::default());
    for s in rec.sweeps[1].iter_mut().skip(5) {
        s.markers[2] = None;
    }
    let err = run(&rec.sweeps, &rec.needle).unwrap_err();
    assert!(
        matches!(
            err,
            CalibrationError::TooFewReadings {
                input: Input::Sweep(1),
                marker: 3,
                points: 5,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn quality_figures_count_what_was_rejected() {
    let rec = recording(CalibrationRecordingSpec::default());
    let sweeps: Vec<&[FeedSample]> = rec.sweeps.iter().map(Vec::as_slice).collect();
    let cal = calibrate(&sweeps, &rec.needle, &CalibrationOptions::default()).unwrap();
    let q = cal.quality.unwrap();
    assert_eq!(q.circles.len(), 3 * 4);
    // 3% spikes of 8–15 mm on 200 readings: about six per circle, all caught.
    let rejected: usize = q.circles.iter().map(|c| c.points_rejected).sum();
    let spikes_expected = 0.03 * (3 * 4 * 200) as f64;
    assert!(
        (rejected as f64) > 0.6 * spikes_expected && (rejected as f64) < 1.6 * spikes_expected,
        "{rejected} rejected"
    );
    for c in &q.circles {
        assert!(
            c.rms_mm < 0.25,
            "circle rms {} mm: a spike was kept",
            c.rms_mm
        );
        assert!(c.arc_deg > 350.0);
    }
    assert_eq!(q.tip_readings_rejected, 1);
    assert_eq!(q.tip_readings_used, 7);
    assert!(
        q.axis_needle_skew_mm < 0.5,
        "skew {}",
        q.axis_needle_skew_mm
    );
    assert!(q.insertion_zero_offset_mm.unwrap().abs() < 0.5);
    assert!(q.marker_model_fre_mm < 0.3);
}
