//! The compensated needle strategy flown in simulated time: a navigator
//! over the pure controller, as a prototype of what the controller's
//! `--needle-strategy compensated` is to do (issue "The needle in tissue").
//! Its judging point and tolerance were chosen on a small grid (docs/
//! decisions.md, "The needle in tissue, first part").
//!
//! For each target it aims for the bend and push its model predicts
//! (`robot_model::needle::aim`), aligns with the tip out of tissue, and
//! inserts. Past a share of the insertion it fits the bend to the tip
//! readings so far (`estimate_bend`: curvature and bevel direction), and
//! predicts where the tip will end. A predicted miss beyond the tolerance
//! retracts the needle out of tissue, re-aims with what was learned, and
//! inserts again, at most `max_insertions` times. What an insertion learned
//! is the next one's model. Translation and rotation move only with the
//! tip out of tissue.

use std::collections::BTreeMap;

use controller::servo::TargetSpec;
use nalgebra::{Point3, Vector3};
use robot_model::needle::{BendEstimate, aim, estimate_bend};
use robot_model::{ExitAngle, Joints, NeedleConfig, RobotConfig, forward, needle_frame};

use crate::closed_loop::{
    Flight, NavigatorView, NeedleFlight, Outcome, STANDOFF_MM, TARGETS, fly_plan_judged,
};

/// How far into the aimed depth in tissue the bend is judged.
pub const CHECK_AT_SHARE: f64 = 0.7;
/// A predicted miss beyond this re-inserts (mm).
pub const MISS_TOLERANCE_MM: f64 = 0.6;

/// One insertion of the compensated strategy.
#[derive(Debug, Clone, PartialEq)]
pub struct InsertionLog {
    /// The target it was for.
    pub target: u32,
    /// 1 for the first insertion of a target.
    pub attempt: u32,
    /// Its id with the controller.
    pub id: u32,
    /// The bend it learned, where it judged one.
    pub learned: Option<BendEstimate>,
    /// That bend's bevel, as `bevel_deg` reckons it about this needle.
    pub learned_bevel_deg: Option<f64>,
    /// The miss it predicted at the judging (mm).
    pub predicted_miss_mm: Option<f64>,
    /// Whether it was drawn back for another.
    pub retracted: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Retracting(u32),
    Aligning(u32),
    Inserting(u32),
    Done,
}

/// The navigator.
struct Compensated {
    exit: ExitAngle,
    prior: NeedleConfig,
    model: NeedleConfig,
    /// The calibration's map into the scanner: the navigator works in the
    /// robot frame as the calibration has it, as the controller does.
    scanner_from_robot: nalgebra::Isometry3<f64>,
    /// The targets in that frame.
    targets: Vec<(u32, Point3<f64>)>,
    index: usize,
    phase: Phase,
    attempt: u32,
    aim: Joints,
    readings: Vec<(f64, Point3<f64>)>,
    /// The bends learned so far, in the end-effector's home frame, with
    /// the prior's as the first: their mean is the model.
    bends_home: Vec<Vector3<f64>>,
    judged: bool,
    next_id: u32,
    log: Vec<InsertionLog>,
    final_ids: BTreeMap<u32, u32>,
}

impl Compensated {
    fn standoff(&self) -> f64 {
        self.prior.tissue_entry_mm - STANDOFF_MM
    }

    fn target(&self) -> Point3<f64> {
        self.targets[self.index].1
    }

    fn spec(&self, id: u32, q: &Joints) -> TargetSpec {
        let robot_mm = forward(q, self.exit);
        TargetSpec {
            id,
            robot_mm,
            scanner_mm: self.scanner_from_robot * robot_mm,
        }
    }

    fn fresh_id(&mut self) -> u32 {
        self.next_id += 1;
        self.next_id
    }

    fn at_standoff(&self, q: &Joints) -> Joints {
        Joints {
            insertion_mm: self.standoff(),
            ..*q
        }
    }

    /// The joints for the current target with the current model; where a
    /// learned bend has no aim there (one turned toward the axis can fold
    /// the tip's reach back), the prior's, then the straight kinematics'.
    fn aim_now(&self) -> Joints {
        let target = self.target();
        aim(
            &target,
            self.exit,
            &self.model,
            &self.model.mean_profile(),
            true,
        )
        .or_else(|| {
            aim(
                &target,
                self.exit,
                &self.prior,
                &self.prior.mean_profile(),
                true,
            )
        })
        .or_else(|| robot_model::inverse(&target, self.exit).ok())
        .expect("a target off the axis")
    }

    /// Aims at the current target with the current model, and aligns.
    fn align(&mut self, view: &mut NavigatorView<'_>) {
        self.aim = self.aim_now();
        let id = self.fresh_id();
        view.controller
            .add_target(self.spec(id, &self.at_standoff(&self.aim)));
        self.phase = Phase::Aligning(id);
    }

    /// The needle's entry point and direction for the aim (robot frame).
    fn entry(&self) -> (Point3<f64>, nalgebra::Unit<Vector3<f64>>) {
        let frame = needle_frame(
            &Joints {
                insertion_mm: self.prior.tissue_entry_mm,
                ..self.aim
            },
            self.exit,
        );
        (frame * Point3::origin(), frame.rotation * Vector3::z_axis())
    }

    /// Judges the insertion once past [`CHECK_AT_SHARE`] of its depth; true
    /// when it is to be drawn back.
    fn judge(&mut self, tips: &[Point3<f64>]) -> bool {
        let (entry, d) = self.entry();
        for tip in tips {
            let depth = (tip - entry).dot(&d);
            self.readings.push((depth, *tip));
        }
        let aimed_depth = self.aim.insertion_mm - self.prior.tissue_entry_mm;
        let deepest = self.readings.iter().map(|r| r.0).fold(0.0, f64::max);
        if self.judged || deepest < CHECK_AT_SHARE * aimed_depth {
            return false;
        }
        self.judged = true;
        let Some(bend) = estimate_bend(&entry, &d, &self.readings) else {
            return false;
        };
        let end = bend.predict(&entry, &d, aimed_depth);
        // The tissue's mean as learned so far: this bend joins the others
        // (turned back to the home frame), the prior's counting as one.
        let unturn =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -self.aim.rotation_rad);
        self.bends_home.push(unturn * bend.bend_per_mm);
        let mean = self.bends_home.iter().sum::<Vector3<f64>>() / self.bends_home.len() as f64;
        let home_d = unturn * d;
        let learned = BendEstimate {
            bend_per_mm: mean,
            ..bend
        }
        .as_model(&self.prior, &home_d);
        let push = d.into_inner() * learned.target_push_mm
            + robot_model::needle::bevel_direction(&d, &Vector3::z(), learned.bevel_deg)
                .into_inner()
                * learned.target_push_lateral_mm;
        let miss = (end - (self.target() + push)).norm();
        let log = self.log.last_mut().expect("an insertion under way");
        log.learned = Some(bend);
        log.learned_bevel_deg = Some(bend.bevel_deg(&d));
        log.predicted_miss_mm = Some(miss);
        self.model = learned;
        let again = miss > MISS_TOLERANCE_MM && self.attempt < self.prior.max_insertions;
        log.retracted = again;
        again
    }
}

impl crate::closed_loop::Navigator for Compensated {
    fn step(&mut self, mut view: NavigatorView<'_>) {
        let done = |view: &NavigatorView<'_>, id: u32| {
            view.controller.results().iter().any(|r| r.id == id)
        };
        match self.phase {
            Phase::Retracting(id) if done(&view, id) => self.align(&mut view),
            Phase::Aligning(id) if done(&view, id) => {
                self.readings.clear();
                self.judged = false;
                self.attempt += 1;
                let id = 10_000 + TARGETS[self.index].0 * 10 + self.attempt;
                self.log.push(InsertionLog {
                    target: TARGETS[self.index].0,
                    attempt: self.attempt,
                    id,
                    learned: None,
                    learned_bevel_deg: None,
                    predicted_miss_mm: None,
                    retracted: false,
                });
                view.controller.insert_only(id);
                view.controller.add_target(self.spec(id, &self.aim));
                self.phase = Phase::Inserting(id);
            }
            Phase::Inserting(id) => {
                if self.judge(view.tips) {
                    let back = self.fresh_id();
                    view.controller.insert_only(back);
                    view.controller
                        .replace_targets(self.spec(back, &self.at_standoff(&self.aim)));
                    self.phase = Phase::Retracting(back);
                } else if done(&view, id) {
                    self.final_ids.insert(TARGETS[self.index].0, id);
                    self.index += 1;
                    self.attempt = 0;
                    if self.index == TARGETS.len() {
                        self.phase = Phase::Done;
                        return;
                    }
                    let back = self.fresh_id();
                    view.controller.insert_only(back);
                    view.controller
                        .add_target(self.spec(back, &self.at_standoff(&self.aim)));
                    self.phase = Phase::Retracting(back);
                }
            }
            _ => {}
        }
    }
}

/// The prior's bend as a bend vector in the home frame: κ toward the
/// model's bevel.
fn prior_bend_home(model: &NeedleConfig, exit: ExitAngle) -> Vector3<f64> {
    let (sin_a, cos_a) = exit.radians().sin_cos();
    let d = nalgebra::Unit::new_unchecked(Vector3::new(-sin_a, 0.0, cos_a));
    robot_model::needle::bevel_direction(&d, &Vector3::z(), model.bevel_deg).into_inner()
        * model.curvature_per_mm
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
    config: &RobotConfig,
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
    let mut navigator = Compensated {
        exit,
        prior: model.clone(),
        model: model.clone(),
        scanner_from_robot: cal.scanner_from_robot,
        targets,
        index: 0,
        phase: Phase::Done,
        attempt: 0,
        aim: Joints::default(),
        readings: Vec::new(),
        bends_home: vec![prior_bend_home(model, exit)],
        judged: false,
        next_id: 1_000,
        log: Vec::new(),
        final_ids: BTreeMap::new(),
    };
    // The first align, aimed with the model: the flight begins with it.
    navigator.aim = navigator.aim_now();
    let first = navigator.fresh_id();
    navigator.phase = Phase::Aligning(first);
    // The flight's plan is in the true robot frame, which it sees through
    // the calibration: the first align, taken back there.
    let first_point = true_robot.scanner_from_robot.inverse()
        * (cal.scanner_from_robot * forward(&navigator.at_standoff(&navigator.aim), exit));
    let start = [(first, [first_point.x, first_point.y, first_point.z])];
    let judged = |id: u32| {
        (id >= 10_000).then(|| {
            let target = (id - 10_000) / 10;
            TARGETS.iter().find(|(t, _)| *t == target).map(|(_, p)| *p)
        })?
    };
    let (outcome, insertions) =
        fly_plan_judged(flight, &opened, &start, &judged, None, &mut navigator);
    let outcome: Outcome = TARGETS
        .iter()
        .filter_map(|(t, _)| {
            let id = navigator.final_ids.get(t)?;
            outcome.iter().find(|(r, _)| r.id == *id).map(|(r, truth)| {
                let mut r = r.clone();
                r.id = *t;
                (r, *truth)
            })
        })
        .collect();
    let insertions = insertions
        .into_iter()
        .map(|(id, r)| (if id >= 10_000 { (id - 10_000) / 10 } else { id }, r))
        .collect();
    CompensatedFlight {
        flown: NeedleFlight {
            outcome,
            insertions,
        },
        log: navigator.log,
    }
}
