//! The guidance loop closed in one process through the pure libraries, in
//! simulated time ([`integration_tests::closed_loop`]): what must hold of
//! the servo at MRI tracking rates, for several seeds of the tracker's
//! noise. The same loop over real processes is in `mri_rates.rs`.

use controller::servo::ServoMode;
use integration_tests::closed_loop::{
    FeedRestart, Flight, Outcome, fly, fly_restarting, fly_targets, measured_transmissions,
};
use robot_model::Transmission;
use simulator::SimulatedConfig;

fn flight(mode: ServoMode, rate_hz: f64, latency_ms: u64, jitter_ms: u64, seed: u64) -> Flight {
    Flight {
        mode,
        rate_hz,
        latency_ms,
        jitter_ms,
        noise_seed: seed,
        transmissions: [None; 3],
    }
}

fn show(label: &str, outcome: &Outcome) {
    for (r, t) in outcome {
        println!(
            "{label}: target {} converged {} true error {:.3} mm, overshoot {}",
            r.id,
            r.converged,
            t.error_mm,
            t.overshoot_mm.map_or("—".into(), |s| format!("{s:.3} mm")),
        );
    }
}

/// Every target converges by the controller's account and truly ends within
/// 0.5 mm, for each of six seeds; returns the flights.
fn every_target_within_half_a_millimetre(mode: ServoMode, rate: f64, latency: u64, jitter: u64) {
    within_half_a_millimetre(mode, rate, latency, jitter, [None; 3]);
}

fn within_half_a_millimetre(
    mode: ServoMode,
    rate: f64,
    latency: u64,
    jitter: u64,
    transmissions: [Option<Transmission>; 3],
) -> Vec<Outcome> {
    (1..=6)
        .map(|seed| {
            let label = format!("{} {rate} Hz {latency} ms seed {seed}", mode.name());
            let outcome = fly(&Flight {
                transmissions,
                ..flight(mode, rate, latency, jitter, seed)
            });
            show(&label, &outcome);
            assert_eq!(outcome.len(), 4);
            for (r, t) in &outcome {
                assert!(r.converged, "{label}: target {}: {r:?}", r.id);
                assert!(t.error_mm <= 0.5, "{label}: target {}: {t:?}", r.id);
            }
            outcome
        })
        .collect()
}

/// The median of the targets' times to converge by the truth (s).
fn median_time(flights: &[Outcome]) -> f64 {
    let mut times: Vec<f64> = flights
        .iter()
        .flatten()
        .map(|(_, t)| t.time_to_converge_s.unwrap_or(f64::INFINITY))
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

#[test]
fn with_calibrated_transmissions_the_fused_servo_converges_at_every_rate_and_stays_in() {
    // The transmissions as `guidance run` measures them (a temporal
    // calibration of the plant), so the first approach stops near the
    // target instead of a share of the move short of it.
    let transmissions = measured_transmissions(&SimulatedConfig::defaults());
    assert!(
        transmissions.iter().all(Option::is_some),
        "{transmissions:?}"
    );
    let tolerance = SimulatedConfig::defaults().servo.on_target_mm;
    for (rate, latency, jitter) in [(500.0, 0, 0), (10.0, 150, 10), (1.0, 500, 0)] {
        let flights =
            within_half_a_millimetre(ServoMode::Fused, rate, latency, jitter, transmissions);
        if rate >= 10.0 {
            // Once within tolerance, never out again: approached, not
            // overshot, and never turned back through a backlash.
            for (r, t) in flights.iter().flatten() {
                let overshoot = t.overshoot_mm.expect("converged");
                assert!(
                    overshoot <= tolerance + 1e-9,
                    "{rate} Hz: target {}: {t:?}",
                    r.id
                );
            }
        }
    }
}

#[test]
fn at_500_hz_calibrated_transmissions_make_the_fused_servo_no_slower_than_tracking_alone() {
    // Simulated time: the comparison is exact and the same on any machine.
    // Without transmissions the fused servo is slower at the median (it
    // stops 5 % of each move short to measure the bias there); with them,
    // it is faster than the per-pose servo of before.
    let transmissions = measured_transmissions(&SimulatedConfig::defaults());
    let with = within_half_a_millimetre(ServoMode::Fused, 500.0, 0, 0, transmissions);
    let without = within_half_a_millimetre(ServoMode::Fused, 500.0, 0, 0, [None; 3]);
    let tracking = within_half_a_millimetre(ServoMode::Tracking, 500.0, 0, 0, [None; 3]);
    let (with, without, tracking) = (
        median_time(&with),
        median_time(&without),
        median_time(&tracking),
    );
    println!(
        "median time to converge: with {with:.3} s, without {without:.3} s, tracking {tracking:.3} s"
    );
    assert!(with < without, "with {with} s, without {without} s");
    assert!(
        with <= tracking,
        "with {with} s, tracking alone {tracking} s"
    );
}

#[test]
fn fused_servo_converges_at_500_hz_without_latency() {
    every_target_within_half_a_millimetre(ServoMode::Fused, 500.0, 0, 0);
}

#[test]
fn fused_servo_converges_at_10_hz_with_150_ms_latency() {
    every_target_within_half_a_millimetre(ServoMode::Fused, 10.0, 150, 10);
}

#[test]
fn fused_servo_converges_at_1_hz_with_500_ms_latency() {
    every_target_within_half_a_millimetre(ServoMode::Fused, 1.0, 500, 0);
}

#[test]
fn tracking_servo_still_converges_at_500_hz() {
    every_target_within_half_a_millimetre(ServoMode::Tracking, 500.0, 0, 0);
}

#[test]
fn at_10_hz_the_encoders_make_every_target_several_times_faster() {
    // What the encoders are for: the per-pose servo at an MR tracker's rate
    // moves fifty times slower than at 500 Hz. Simulated time, no clock: the
    // comparison is exact and the same on any machine.
    let fused = fly(&flight(ServoMode::Fused, 10.0, 150, 10, 1));
    let tracking = fly(&flight(ServoMode::Tracking, 10.0, 150, 10, 1));
    show("fused 10 Hz 150 ms", &fused);
    show("tracking 10 Hz 150 ms", &tracking);
    for ((f, ft), (t, tt)) in fused.iter().zip(&tracking) {
        assert_eq!(f.id, t.id);
        let fused_s = ft.time_to_converge_s.expect("fused converges");
        let tracking_s = tt.time_to_converge_s.unwrap_or(f64::INFINITY);
        assert!(
            3.0 * fused_s < tracking_s,
            "target {}: fused {fused_s:.2} s, tracking {tracking_s:.2} s",
            f.id
        );
    }
}

#[test]
fn encoders_alone_miss_by_a_millimetre_or_more_on_typical_targets() {
    let outcome = fly(&flight(ServoMode::EncodersOnly, 500.0, 0, 0, 1));
    show("encoders only", &outcome);
    let misses = outcome.iter().filter(|(_, t)| t.error_mm >= 1.0).count();
    assert!(
        misses >= 3,
        "only {misses} of {} targets missed by ≥ 1 mm open loop",
        outcome.len()
    );
}

#[test]
fn targets_on_the_least_insertion_are_reached_sideways_at_every_rate() {
    // The navigation's retract and alignment: the needle drawn back to the
    // workspace's least insertion where it is, then moved sideways there.
    // A goal on the workspace's edge moves with each bias update; a leg
    // that chased it past the edge never arrived (before the fix, two of
    // three seeds at 500 Hz left a target here 0.81–0.89 mm off).
    let config = SimulatedConfig::defaults();
    let robot = config.robot().unwrap();
    // Just inside: mapped through the calibration, the edge itself may fall
    // a hair outside and be refused.
    let lo = robot.workspace().insertion_mm.lo() + 0.02;
    let at = |t: f64, deg: f64, l: f64| {
        let tip = robot.tip(&robot_model::Joints {
            translation_mm: t,
            rotation_rad: deg.to_radians(),
            insertion_mm: l,
        });
        [tip.x, tip.y, tip.z]
    };
    let targets = [
        (1, at(15.0, 5.0, 55.0)),
        (2, at(15.0, 5.0, lo)),
        (3, at(35.0, -15.0, lo)),
        (4, at(35.0, -15.0, 75.0)),
        (5, at(35.0, -15.0, lo)),
        (6, at(15.0, 5.0, lo)),
    ];
    for (rate, latency) in [(500.0, 0), (10.0, 150), (1.0, 500)] {
        for seed in 1..=4 {
            let label = format!("{rate} Hz {latency} ms seed {seed}");
            let f = flight(ServoMode::Fused, rate, latency, latency / 10, seed);
            let outcome = fly_targets(&f, &config, &targets);
            show(&label, &outcome);
            assert_eq!(outcome.len(), targets.len(), "{label}");
            for (r, t) in &outcome {
                assert!(r.converged, "{label}: target {}: {r:?}", r.id);
                assert!(t.error_mm <= 0.5, "{label}: target {}: {t:?}", r.id);
            }
        }
    }
}

#[test]
fn a_restarted_feed_is_a_new_robot_and_the_target_in_hand_starts_again() {
    // A restarted feed is a new simulated robot, its motors at home and its
    // transmissions' slack centred. Before the controller started its
    // target afresh on the new encoders, the poses of the robot at home
    // (taken while it waited for registration's first pose) went into the
    // bias of the place the target was headed for: the controller declared
    // converged 0.50–0.79 mm off, or never converged (1 Hz, the feed
    // restarted as the first target began).
    let config = SimulatedConfig::defaults();
    // (target, ms after it began, encoders back and tracking back, ms after
    // the death)
    let restarts = [
        (2, 200, 300, 900),
        (3, 800, 300, 900),
        (4, 200, 300, 900),
        (1, 0, 500, 300),
    ];
    for (rate, latency) in [(500.0, 0), (10.0, 150), (1.0, 500)] {
        for seed in 1..=3 {
            for (target_id, after_ms, encoders_back_ms, tracking_back_ms) in restarts {
                let label = format!(
                    "{rate} Hz {latency} ms seed {seed}, the feed killed {after_ms} ms into \
                     target {target_id}, encoders back after {encoders_back_ms} ms, \
                     tracking after {tracking_back_ms} ms"
                );
                let restart = FeedRestart {
                    after_ms,
                    target_id,
                    encoders_back_ms,
                    tracking_back_ms,
                };
                let f = flight(ServoMode::Fused, rate, latency, 0, seed);
                let outcome = fly_restarting(&f, &config, restart);
                show(&label, &outcome);
                assert_eq!(outcome.len(), 4, "{label}");
                for (r, t) in &outcome {
                    assert!(r.converged, "{label}: target {}: {r:?}", r.id);
                    assert!(t.error_mm <= 0.5, "{label}: target {}: {t:?}", r.id);
                }
            }
        }
    }
}

/// `[needle]` with no bend and no push changes nothing; a push alone moves
/// the truth by no more than the push (the loop does not see it); the bend
/// is about κs²/2 at the deepest; and today's loop, which moves every joint
/// at once and goes from target to target with the needle in, sweeps
/// tissue.
#[test]
fn the_needle_in_tissue_is_what_the_plant_judges_the_loop_by() {
    use integration_tests::closed_loop::fly_needle;
    use robot_model::NeedleConfig;
    let f = flight(ServoMode::Fused, 10.0, 150, 15, 3);
    let plain = fly_targets(
        &f,
        &SimulatedConfig::defaults(),
        &integration_tests::closed_loop::TARGETS,
    );
    let neutral = NeedleConfig {
        curvature_per_mm: 0.0,
        curvature_sd_per_mm: 0.0,
        target_push_mm: 0.0,
        target_push_lateral_mm: 0.0,
        ..NeedleConfig::default()
    };
    let with = |needle: NeedleConfig| {
        let config = SimulatedConfig {
            needle: Some(needle),
            ..SimulatedConfig::defaults()
        };
        fly_needle(&f, &config)
    };
    let flat = with(neutral.clone());
    for ((_, a), (_, b)) in plain.iter().zip(&flat.outcome) {
        assert!(
            (a.error_mm - b.error_mm).abs() < 1e-9,
            "a needle that neither bends nor pushes is the needle of before: {} against {}",
            a.error_mm,
            b.error_mm
        );
    }
    assert_eq!(plain.len(), flat.outcome.len());
    assert!(!flat.insertions.is_empty(), "the needle went into tissue");

    let pushed = with(NeedleConfig {
        target_push_mm: 1.5,
        target_push_lateral_mm: 0.4,
        ..neutral.clone()
    });
    // The push moves the target, not the needle: the loop sees what it saw
    // without it and sends the same setpoints, and the truth differs by no
    // more than the push, more for the first target, whose depth the tip
    // reached.
    for ((plain_result, plain_truth), (result, truth)) in plain.iter().zip(&pushed.outcome) {
        assert_eq!(plain_result.setpoints_sent, result.setpoints_sent);
        assert_eq!(plain_result.converged, result.converged);
        assert!(
            (truth.error_mm - plain_truth.error_mm).abs() <= 1.5f64.hypot(0.4) + 1e-9,
            "target {}: {} against {}",
            result.id,
            truth.error_mm,
            plain_truth.error_mm
        );
    }
    assert!(pushed.outcome[0].1.error_mm > plain[0].1.error_mm + 0.5);

    let bent = with(NeedleConfig {
        curvature_per_mm: 0.002,
        ..neutral
    });
    let (id, deepest) = bent.insertions[0];
    assert_eq!(id, 1, "the first insertion is for the first target");
    let expected = 0.002 * deepest.deepest_mm.powi(2) / 2.0;
    assert!(
        (deepest.deflection_mm - expected).abs() <= 0.02 * expected,
        "{deepest:?}"
    );
    // The loop of today moves translation and rotation with the needle in.
    assert!(
        bent.insertions.iter().any(|(_, r)| r.sweep_mm > 1.0),
        "{:?}",
        bent.insertions
    );
}

/// Aligning with the tip out of tissue, then inserting with translation
/// and rotation held: one insertion a target, in order, and no sweep
/// beyond the 0.05 mm (what remains is a joint settling toward its
/// held motor).
#[test]
fn a_straight_approach_that_aligns_out_of_tissue_inserts_once_a_target_and_barely_sweeps() {
    use integration_tests::closed_loop::{TARGETS, fly_needle_straight};
    let config = SimulatedConfig {
        needle: Some(robot_model::NeedleConfig::default()),
        ..SimulatedConfig::defaults()
    };
    let flown = fly_needle_straight(&flight(ServoMode::Fused, 10.0, 150, 15, 5), &config);
    let ids: Vec<u32> = flown.insertions.iter().map(|(id, _)| *id).collect();
    assert_eq!(
        ids,
        TARGETS.map(|(id, _)| id).to_vec(),
        "{:?}",
        flown.insertions
    );
    for (id, r) in &flown.insertions {
        assert!(r.sweep_mm <= 0.05, "target {id}: {r:?}");
    }
    assert_eq!(flown.outcome.len(), TARGETS.len());
    assert!(flown.outcome.iter().all(|(r, _)| r.converged));
}

/// Aimed for the bend and push its model predicts (the plant's own mean
/// here), the needle lands nearer than aimed straight, most of all at the
/// deepest target, where the bend is largest.
#[test]
fn aiming_for_the_predicted_bend_and_push_lands_nearer_than_aiming_straight() {
    use integration_tests::closed_loop::{Aim, fly_needle_aimed, fly_needle_straight};
    let needle = robot_model::NeedleConfig::default();
    let config = SimulatedConfig {
        needle: Some(needle.clone()),
        ..SimulatedConfig::defaults()
    };
    let f = flight(ServoMode::Fused, 10.0, 150, 15, 5);
    let straight = fly_needle_straight(&f, &config);
    let aimed = fly_needle_aimed(&f, &config, &Aim::Bent(needle));
    let error = |flown: &integration_tests::closed_loop::NeedleFlight, id: u32| {
        flown
            .outcome
            .iter()
            .find(|(r, _)| r.id == id)
            .map(|(_, t)| t.error_mm)
            .expect("target flown")
    };
    // Target 3 is the deepest (73.8 mm: 52.6 mm in tissue).
    assert!(
        error(&aimed, 3) + 1.0 < error(&straight, 3),
        "aimed {:.3} mm, straight {:.3} mm",
        error(&aimed, 3),
        error(&straight, 3)
    );
    let total = |flown| (1..=4).map(|id| error(flown, id)).sum::<f64>();
    assert!(total(&aimed) < total(&straight));
}

/// The compensated strategy (simulated time): no target takes more than
/// `max_insertions`, every insertion it makes is one the plant saw enter
/// tissue (so it left tissue between them), only an insertion it judged a
/// miss is followed by another for the same target, and with the tissue's
/// bevel turned from what its model says, what it learns turns toward the
/// truth.
#[test]
fn the_compensated_strategy_reinserts_only_what_it_judged_a_miss_and_learns_the_bevel() {
    use integration_tests::needle_flight::fly_needle_compensated;
    use robot_model::NeedleConfig;
    let model = NeedleConfig::default();
    let plant = NeedleConfig {
        bevel_deg: 180.0,
        ..NeedleConfig::default()
    };
    let config = SimulatedConfig {
        needle: Some(plant),
        ..SimulatedConfig::defaults()
    };
    let flown =
        fly_needle_compensated(&flight(ServoMode::Fused, 10.0, 150, 15, 7), &config, &model);
    assert_eq!(flown.flown.outcome.len(), 4, "every target ends");
    assert_eq!(
        flown.log.len(),
        flown.flown.insertions.len(),
        "{:?}",
        flown.log
    );
    for (made, (seen_for, seen)) in flown.log.iter().zip(&flown.flown.insertions) {
        assert_eq!(made.target, *seen_for);
        assert!(made.attempt <= model.max_insertions, "{made:?}");
        assert!(seen.sweep_mm <= 0.05, "{seen:?}");
    }
    for pair in flown.log.windows(2) {
        let again = pair[1].target == pair[0].target;
        assert_eq!(again, pair[0].retracted, "{pair:?}");
    }
    // What it learned of the bevel, over every judged insertion: nearer
    // the tissue's 180° than the model's 90°.
    let (mut near_truth, mut near_model) = (0, 0);
    for bevel in flown.log.iter().filter_map(|l| l.learned_bevel_deg) {
        let off = |deg: f64| ((bevel - deg + 540.0).rem_euclid(360.0) - 180.0).abs();
        if off(180.0) < off(90.0) {
            near_truth += 1;
        } else {
            near_model += 1;
        }
    }
    assert!(near_truth > near_model, "{near_truth} against {near_model}");
}

/// The navigation's insert under the compensated strategy, in simulated
/// time: the needle is drawn back out of tissue, aligned for the bend,
/// inserted (again where it would miss), and the navigation hears of it
/// under its own id, with the last insertion's judging in the note.
#[test]
fn a_navigation_insert_is_taken_by_the_strategy_and_ends_under_the_navigation_id() {
    use integration_tests::needle_flight::fly_navigation_insert;
    let config = SimulatedConfig {
        needle: Some(robot_model::NeedleConfig::default()),
        ..SimulatedConfig::defaults()
    };
    let target = integration_tests::closed_loop::TARGETS[0].1;
    let (stood_for, truth, log) = fly_navigation_insert(
        &flight(ServoMode::Fused, 10.0, 150, 15, 3),
        &config,
        7,
        target,
    );
    let result = stood_for.expect("a result under the navigation's id");
    assert_eq!(result.id, 7);
    assert!(result.converged, "{result:?}");
    let note = result.note.as_deref().unwrap_or("");
    assert!(note.starts_with("insertion "), "{note}");
    assert!(
        !log.is_empty() && log.iter().all(|l| l.target == 7),
        "{log:?}"
    );
    assert!(log.len() <= 3, "{log:?}");
    // The last insertion's truth: the bent tip on the pushed target.
    let truth = truth.expect("the last insertion's truth");
    assert!(truth.error_mm < 1.0, "{truth:?}");
}

/// A tissue that pushes twice as far as the model expects: the
/// confirmation images show it, through registration, and the compensated
/// strategy takes the push they show once it is past their noise. Over
/// the same seeds it ends nearer than with no images to see it by.
#[test]
fn confirmation_images_teach_the_strategy_a_push_it_did_not_expect() {
    use integration_tests::needle_flight::fly_needle_compensated;
    use robot_model::NeedleConfig;
    let model = NeedleConfig::default();
    let plant = |image_every_s: f64| SimulatedConfig {
        needle: Some(NeedleConfig {
            target_push_mm: 3.0,
            target_push_lateral_mm: 0.8,
            image_every_s,
            ..NeedleConfig::default()
        }),
        ..SimulatedConfig::defaults()
    };
    let mean_error = |config: &SimulatedConfig| -> (f64, Vec<f64>) {
        let (mut errors, mut seen) = (Vec::new(), Vec::new());
        for seed in 0..6 {
            let flown = fly_needle_compensated(
                &flight(ServoMode::Fused, 10.0, 150, 15, seed),
                config,
                &model,
            );
            assert_eq!(flown.flown.outcome.len(), 4, "every target ends");
            errors.extend(flown.flown.outcome.iter().map(|(_, t)| t.error_mm));
            seen.extend(flown.log.iter().filter_map(|l| l.seen_push_mm));
        }
        (errors.iter().sum::<f64>() / errors.len() as f64, seen)
    };
    let (with_images, seen) = mean_error(&plant(1.0));
    let (without, none_seen) = mean_error(&plant(1000.0));
    assert!(none_seen.is_empty(), "{none_seen:?}");
    assert!(!seen.is_empty(), "images at depth were seen");
    // What they saw is the tissue's push (3.1 mm), not the model's (1.55).
    let mean_seen = seen.iter().sum::<f64>() / seen.len() as f64;
    assert!((mean_seen - 3.0f64.hypot(0.8)).abs() < 0.5, "{seen:?}");
    assert!(
        with_images < without,
        "mean true error {with_images:.3} mm with images, {without:.3} without"
    );
}
