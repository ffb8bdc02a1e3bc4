//! The compensated needle strategy (`controller::needle`) flown in
//! simulated time over the pure controller, with the plant's needle in
//! tissue.

use controller::needle::{InsertionLog, NeedleStrategy, StrategyKind};
use nalgebra::Point3;
use robot_model::NeedleConfig;
use simulator::SimulatedConfig;

use crate::closed_loop::{
    Flight, Navigator, NavigatorView, NeedleFlight, Outcome, TARGETS, fly_plan_judged,
};

impl Navigator for NeedleStrategy {
    fn step(&mut self, view: NavigatorView<'_>) {
        NeedleStrategy::step(self, view.controller, view.tips, view.images);
    }
}

/// A compensated flight: each target's outcome (its last insertion's), the
/// insertions into tissue as the plant saw them, and the strategy's log.
pub struct CompensatedFlight {
    /// The flight, its outcome one per target.
    pub flown: NeedleFlight,
    /// Every insertion as the strategy made it.
    pub log: Vec<InsertionLog>,
}

/// Flies the built-in targets with the compensated strategy, its model of
/// the tissue `model` (the plant's is `config.needle`).
pub fn fly_needle_compensated(
    flight: &Flight,
    config: &SimulatedConfig,
    model: &NeedleConfig,
) -> CompensatedFlight {
    let (opened, _) = crate::closed_loop::opened_to_standoff(config);
    let exit = opened.robot().expect("opened limits").exit_angle();
    let (true_robot, cal) = crate::closed_loop::calibrated_robot(config);
    // The targets as the controller has them: placed with the true pose,
    // seen through the calibration.
    let targets = TARGETS
        .iter()
        .map(|(id, p)| {
            (
                *id,
                cal.robot_from_scanner() * (true_robot.scanner_from_robot * Point3::from(*p)),
            )
        })
        .collect();
    let mut navigator = NeedleStrategy::new(
        StrategyKind::Compensated,
        targets,
        model,
        exit,
        cal.scanner_from_robot,
    );
    // The flight begins with no target: the strategy's first step gives
    // the first align.
    let start: [(u32, [f64; 3]); 0] = [];
    let judged = |id: u32| {
        let target = NeedleStrategy::target_of(id)?;
        TARGETS.iter().find(|(t, _)| *t == target).map(|(_, p)| *p)
    };
    let (outcome, insertions) =
        fly_plan_judged(flight, &opened, &start, &judged, None, &mut navigator);
    let outcome: Outcome = TARGETS
        .iter()
        .filter_map(|(t, _)| {
            let id = navigator.final_ids().get(t)?;
            outcome.iter().find(|(r, _)| r.id == *id).map(|(r, truth)| {
                let mut r = r.clone();
                r.id = *t;
                (r, *truth)
            })
        })
        .collect();
    let insertions = insertions
        .into_iter()
        .map(|(id, r)| (NeedleStrategy::target_of(id).unwrap_or(id), r))
        .collect();
    CompensatedFlight {
        flown: NeedleFlight {
            outcome,
            insertions,
        },
        log: navigator.log().to_vec(),
    }
}

/// A navigation's insert flown: the strategy is given target `id` at
/// `target` (scanner coordinates, as the built-in targets are) by
/// [`NeedleStrategy::take`] at the first millisecond, the robot where the
/// flight starts. Returns the controller's result under the navigation's
/// id (the one the navigation waits for), the truth of the last insertion,
/// and the strategy's log.
pub fn fly_navigation_insert(
    flight: &Flight,
    config: &SimulatedConfig,
    id: u32,
    target: [f64; 3],
) -> (
    Option<controller::servo::TargetResult>,
    Option<simulator::score::TargetTruth>,
    Vec<InsertionLog>,
) {
    let (opened, _) = crate::closed_loop::opened_to_standoff(config);
    let exit = opened.robot().expect("opened limits").exit_angle();
    let (true_robot, cal) = crate::closed_loop::calibrated_robot(config);
    let robot_mm =
        cal.robot_from_scanner() * (true_robot.scanner_from_robot * Point3::from(target));
    let model = config.needle.clone().expect("[needle]");
    let strategy = NeedleStrategy::new(
        StrategyKind::Compensated,
        Vec::new(),
        &model,
        exit,
        cal.scanner_from_robot,
    );
    let spec = controller::servo::TargetSpec {
        id,
        robot_mm,
        scanner_mm: cal.scanner_from_robot * robot_mm,
    };
    let mut navigator = NavigationInsert {
        strategy,
        given: Some(spec),
        stood_for: None,
    };
    let start: [(u32, [f64; 3]); 0] = [];
    let judged = |motion: u32| (NeedleStrategy::target_of(motion) == Some(id)).then_some(target);
    let (outcome, _) = fly_plan_judged(flight, &opened, &start, &judged, None, &mut navigator);
    let last = navigator.strategy.final_ids().get(&id).copied();
    let truth = last.and_then(|l| outcome.iter().find(|(r, _)| r.id == l).map(|(_, t)| *t));
    (
        navigator.stood_for,
        truth,
        navigator.strategy.log().to_vec(),
    )
}

/// Hands the strategy the navigation's insert, then steps it; keeps the
/// result the controller records under the navigation's id.
struct NavigationInsert {
    strategy: NeedleStrategy,
    given: Option<controller::servo::TargetSpec>,
    stood_for: Option<controller::servo::TargetResult>,
}

impl Navigator for NavigationInsert {
    fn step(&mut self, view: NavigatorView<'_>) {
        if let Some(spec) = self.given.take() {
            self.strategy.take(view.controller, spec);
            self.stood_for = None;
        }
        self.strategy.step(view.controller, view.tips, view.images);
        if self.stood_for.is_none() {
            let id = self.strategy.final_ids().keys().next().copied();
            self.stood_for = id.and_then(|id| {
                view.controller
                    .results()
                    .iter()
                    .find(|r| r.id == id)
                    .cloned()
            });
        }
    }
}
