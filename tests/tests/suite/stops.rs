//! STOP brakes to rest within the braking distance and never comes back, in
//! simulated time over a grid of moments in a motion (`integration_tests::stops`),
//! on a quiet machine and with the late wake-ups a busy one causes.

use integration_tests::stops::{Gap, Late, stop_during_motion, stop_under_load};
use robot_model::Joints;
use simulator::SimulatedConfig;

fn goals() -> [Joints; 2] {
    [
        Joints {
            translation_mm: 35.0,
            rotation_rad: 0.2,
            insertion_mm: 75.0,
        },
        Joints {
            translation_mm: 5.0,
            rotation_rad: -0.3,
            insertion_mm: 40.0,
        },
    ]
}

#[test]
fn a_stop_anywhere_in_a_motion_brakes_within_v2_over_2a_and_never_comes_back() {
    let config = SimulatedConfig::defaults();
    let goals = goals();
    let mut stops = 0;
    let mut worst: (f64, String) = (f64::NEG_INFINITY, String::new());

    for goal in goals {
        for after_ms in 1..400 {
            let Some(t) = stop_during_motion(&config, goal, after_ms) else {
                continue;
            };
            stops += 1;
            let braking = t.braking.expect("the plant's truth has a speed");
            for (j, braking) in braking.into_iter().enumerate() {
                let excess = t.motor_travel[j] - braking;
                if excess > worst.0 {
                    worst = (
                        excess,
                        format!("{goal:?} after {after_ms} ms, joint {j}: {t:?}"),
                    );
                }
                assert!(
                    t.motor_back[j] <= 1e-9,
                    "came back: {goal:?} after {after_ms} ms: {t:?}"
                );
            }
        }
    }
    eprintln!(
        "{stops} stops; worst travel beyond braking {:.4}: {}",
        worst.0, worst.1
    );
    assert!(stops > 100, "{stops} stops");
    assert!(worst.0 <= 0.1, "{}", worst.1);
}

/// The late wake-ups of a busy machine (design §9, "A STOP on a busy
/// machine"): each part of the loop asleep for 5 to 50 ms, beginning before
/// the STOP (so that it comes after the gap, or in it) or as it is sent,
/// one of them at every millisecond of each motion. By the plant's truth no
/// motor or joint comes back after any hold (the STOP's, and the tracking
/// holds a stalled registration causes), and each goes no further than its
/// braking distance plus 0.1 mm: from its speed as the hold reached it, or,
/// for setpoints that reach the drives late, from its speed as the STOP was
/// sent (the motor slows on its own while it waits for them, and the hold
/// takes it to where it could stop from that speed, no further). Setpoints
/// late from before the STOP reach the drive host with the hold, which
/// drops the motion they carry (`drive_host`: "a hold drops the motion the
/// drives never took") and marks the readings, whose hold short the
/// controller takes for its command; until 2026-12-24 they were carried out after the
/// STOP (5 mm on, here, and 0.83 mm in a run of the processes beside a
/// build) and held to nothing coming back only.
/// Before the fix, a late feed brought a motor back 3.4 mm, late setpoints
/// 0.4 mm, and a late controller sent one 40 mm on.
#[test]
fn a_stop_on_a_busy_machine_brakes_within_v2_over_2a_and_never_comes_back() {
    let config = SimulatedConfig::defaults();
    let decel = [
        config.servo.max_decel_mm_s2,
        config.servo.max_decel_deg_s2,
        config.servo.max_decel_mm_s2,
    ];
    let mut scenarios = Vec::new();
    for lasts_ms in [5, 10, 20, 35, 50] {
        for from_ms in [-(lasts_ms as i64) - 2, -(lasts_ms as i64) / 2, -1, 0, 2] {
            scenarios.push((from_ms, lasts_ms));
        }
    }
    let mut holds = 0;
    let mut holds_short = 0;
    let mut worst_travel: (f64, String) = (f64::NEG_INFINITY, String::new());
    let mut worst_back: (f64, String) = (0.0, String::new());
    for who in [
        Late::Feed,
        Late::Controller,
        Late::Setpoints,
        Late::Tracking,
    ] {
        for goal in goals() {
            for after_ms in 1..400u64 {
                let (from_ms, lasts_ms) = scenarios[after_ms as usize % scenarios.len()];
                let gap = Gap {
                    who,
                    from_ms,
                    lasts_ms,
                };
                let run = stop_under_load(&config, goal, after_ms, &[gap]);
                if !run.stopped {
                    continue;
                }
                assert!(
                    !run.records.is_empty(),
                    "no hold reached the plant: {gap:?}"
                );
                // A hold short is told to the controller, which takes it
                // for its command and judges no stall of it.
                assert_eq!(run.fault, None, "{gap:?}, {goal:?} after {after_ms} ms");
                assert!(
                    run.holds_short == 0 || run.holds_short_taken > 0,
                    "a hold short the controller never took: {gap:?}, {goal:?} after {after_ms} ms"
                );
                holds_short += run.holds_short;
                for r in &run.records {
                    holds += 1;
                    let (speed, braking_at_hold) = r
                        .motor_speed
                        .zip(r.braking)
                        .expect("the plant's truth has a speed");
                    let case = || format!("{gap:?}, {goal:?} after {after_ms} ms: {r:?}");
                    for (j, a) in decel.iter().enumerate() {
                        let braking = match who {
                            Late::Setpoints => {
                                let v = run.speed_at_stop[j].abs().max(speed[j].abs());
                                v * v / (2.0 * a)
                            }
                            _ => braking_at_hold[j],
                        };
                        let excess = r.motor_travel[j] - braking;
                        if excess > worst_travel.0 {
                            worst_travel = (excess, case());
                        }
                        let joint_back = r.joint_back.expect("the plant knows its joints");
                        let back = r.motor_back[j].max(joint_back[j]);
                        if back > worst_back.0 {
                            worst_back = (back, case());
                        }
                    }
                }
            }
        }
    }
    eprintln!(
        "{holds} holds, {holds_short} held short; worst travel beyond braking {:.4} ({}); worst come-back {:.2e} ({})",
        worst_travel.0, worst_travel.1, worst_back.0, worst_back.1
    );
    assert!(holds > 1000, "{holds} holds");
    // Setpoints late from before the STOP carry motion the drives never
    // took: the case the host holds short exists in the grid.
    assert!(holds_short > 0, "no hold short");
    assert!(worst_back.0 <= 1e-9, "came back: {}", worst_back.1);
    assert!(worst_travel.0 <= 0.1, "went on: {}", worst_travel.1);
}
