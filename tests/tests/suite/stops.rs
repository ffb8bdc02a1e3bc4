//! STOP brakes to rest within the braking distance and never comes back, in
//! simulated time over a grid of moments in a motion (`integration_tests::stops`).

use integration_tests::stops::stop_during_motion;
use robot_model::{Joints, RobotConfig};

#[test]
fn a_stop_anywhere_in_a_motion_brakes_within_v2_over_2a_and_never_comes_back() {
    let config = RobotConfig::default();
    let goals = [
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
    ];
    let mut stops = 0;
    let mut worst: (f64, String) = (f64::NEG_INFINITY, String::new());

    for goal in goals {
        for after_ms in 1..400 {
            let Some(t) = stop_during_motion(&config, goal, after_ms) else {
                continue;
            };
            stops += 1;
            for j in 0..3 {
                let excess = t.motor_travel[j] - t.braking[j];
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
