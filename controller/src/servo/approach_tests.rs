//! The first approach with a calibrated transmission, on the ideal robot of
//! `stop_tests` given a scale error on its insertion drive.

use super::stop_tests::{Ideal, far};
use super::*;

/// The insertion drive's scale: the bias grows by 0.7 mm over the 35 mm
/// from the start (40 mm) to [`far`] (75 mm).
const INSERTION_SCALE: f64 = 1.02;

fn insertion(scale: f64, scale_sigma: f64) -> Transmission {
    Transmission {
        joint: robot_model::Joint::Insertion,
        scale,
        scale_sigma,
        offset: 0.5,
        offset_sigma: 0.05,
        scale_offset_correlation: None,
        backlash: Some(0.0),
        backlash_sigma: Some(0.0),
    }
}

/// A robot whose insertion is off its encoder by `0.5 + 0.02 · encoder`,
/// its controller given `transmission`, that has dwelt on a first target
/// where it started, so every bias is measured there.
fn measured_at_the_start(transmission: Option<Transmission>) -> Ideal {
    measured_at_the_start_with(transmission, INSERTION_SCALE, 0)
}

/// The same with the insertion's joint `scale` per unit of its reading,
/// the readings flagged `flags` besides driven.
fn measured_at_the_start_with(transmission: Option<Transmission>, scale: f64, flags: u32) -> Ideal {
    let mut r = Ideal::with_options(Options {
        transmissions: [None, None, transmission],
        ..Options::default()
    });
    r.reading_flags |= flags;
    r.scale[2] = scale;
    r.bias[2] = 0.5;
    let here = Joints {
        translation_mm: r.joint(0),
        rotation_rad: r.joint(1),
        insertion_mm: r.joint(2),
    };
    let t = r.target(1, here);
    r.controller.add_target(t);
    r.run(3000);
    assert!(r.controller.results()[0].converged);
    r
}

/// Runs target 2 ([`far`]) until its first leg has ended; returns the
/// insertion motor's stop there, short of where it must end (+ short,
/// − past), and every insertion command of the target.
fn first_leg(r: &mut Ideal) -> (f64, Vec<f64>) {
    let t = r.target(2, far());
    r.controller.add_target(t);
    let goal_motor = (far().insertion_mm - r.bias[2]) / r.scale[2];
    let mut commands = Vec::new();
    for _ in 0..5000 {
        commands.extend(r.run(1).iter().map(|c| c.joints.insertion_mm));
        let leg = r.controller.active.as_ref().map(|a| (a.spec.id, a.leg));
        if leg == Some((2, Leg::Last)) {
            return (goal_motor - r.motors()[2], commands);
        }
    }
    panic!("the first leg never ended");
}

fn never_back(commands: &[f64]) {
    for pair in commands.windows(2) {
        assert!(pair[1] >= pair[0] - 1e-12, "turned back: {pair:?}");
    }
}

/// The first leg to [`far`] of a controller given the insertion's
/// transmission with a scale error of 0.0005 stops short by at most two
/// standard errors of the prediction (0.0005 · 35 mm each), and the target
/// then converges without a command turning back.
fn within_the_stand_off_then_on_target(r: &mut Ideal) {
    let (short, mut commands) = first_leg(r);
    let sigma = 0.0005 * 35.0;
    assert!(
        short > 0.0 && short <= 2.0 * sigma + 1e-6,
        "{short} mm short"
    );
    commands.extend(r.run(3000).iter().map(|c| c.joints.insertion_mm));
    never_back(&commands);
    let result = &r.controller.results()[1];
    assert!(result.converged, "{result:?}");
}

#[test]
fn without_a_transmission_the_first_approach_stops_a_share_of_the_move_short() {
    let mut r = measured_at_the_start(None);
    let (short, commands) = first_leg(&mut r);
    // 5 % of the motor's 33.7 mm move, less the 0.67 mm the bias grows
    // over it: about 1 mm, where the transmission's stand-off is 0.035 mm.
    assert!(short > 0.9, "{short}");
    never_back(&commands);
}

#[test]
fn a_calibrated_transmission_brings_the_first_approach_within_its_stand_off() {
    let mut r = measured_at_the_start(Some(insertion(INSERTION_SCALE, 0.0005)));
    within_the_stand_off_then_on_target(&mut r);
    assert!((r.joint(2) - far().insertion_mm).abs() < 0.05);
}

#[test]
fn a_prediction_that_overshoots_within_tolerance_is_not_turned_back_from() {
    // The scale taken 0.4 % low: the bias is predicted to grow 0.14 mm less
    // than it does, so the first leg stops 0.14 mm (less its stand-off)
    // past the goal, inside tolerance. Going back would cross the backlash.
    let mut r = measured_at_the_start(Some(insertion(INSERTION_SCALE - 0.004, 0.0002)));
    let (short, mut commands) = first_leg(&mut r);
    assert!(short < -0.1, "{short} mm short: past the goal");
    commands.extend(r.run(3000).iter().map(|c| c.joints.insertion_mm));
    never_back(&commands);
    let result = &r.controller.results()[1];
    assert!(result.converged, "{result:?}");
    assert_eq!(result.reapproaches, 0);
}

/// Readings the drive host put through the transmission already follow the
/// joint one for one (here 0.5 mm off it): the controller, given the same
/// transmission, predicts no growth of the bias, only its spread. Predicted
/// by the whole transmission again, the 0.7 mm the scale would grow the
/// bias over the move stops the first leg that far short.
#[test]
fn readings_through_the_hosts_transmission_leave_only_its_errors_to_predict() {
    let transmitted = shared_types::wire::JointState::TRANSMITTED;
    let given = Some(insertion(INSERTION_SCALE, 0.0005));
    let mut r = measured_at_the_start_with(given, 1.0, transmitted);
    within_the_stand_off_then_on_target(&mut r);
    // The same readings unflagged are taken for the drive's encoders, and
    // the whole transmission predicted: the first leg stops far short.
    let mut unflagged = measured_at_the_start_with(given, 1.0, 0);
    let (short, _) = first_leg(&mut unflagged);
    assert!(short > 0.5, "{short} mm short");
}
