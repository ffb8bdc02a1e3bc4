//! The compensated needle strategy (issue "The needle in tissue"): for
//! each target it aims for the bend and push its model predicts
//! (`robot_model::needle::aim`), aligns with the tip out of tissue, and
//! inserts with translation and rotation held. Past a share of the
//! insertion it fits the bend to the tip readings so far
//! (`estimate_bend`: curvature and bevel direction) and predicts where the
//! tip will end. A predicted miss beyond the tolerance retracts the needle
//! out of tissue, re-aims with what was learned, and inserts again, at
//! most `max_insertions` times. The model it re-aims with is the mean of
//! the bends learned so far, the prior counting as half of one
//! ([`PRIOR_WEIGHT`]).
//!
//! The straight strategy is the same motions with a needle that does not
//! bend in the model and one insertion a target: aligned out of tissue,
//! inserted to the target as a straight line, never corrected.
//!
//! Pure: it drives a [`Controller`] through its targets and is handed the
//! tip readings. `controller run --needle-strategy` runs it in the process
//! (`service::Ports::needle`); `integration_tests::needle_flight` flies it
//! in simulated time. Its judging point and tolerance were chosen on a
//! small grid (docs/decisions/0133-the-needle-in-tissue-first-part.md).

use std::collections::BTreeMap;

use nalgebra::{Point3, Vector3};
use robot_model::needle::{BendEstimate, aim, estimate_bend};
use robot_model::{ExitAngle, Joints, NeedleConfig, forward, needle_frame};
use shared_types::figures::{InsertionRecord, NeedleFigures};

use crate::servo::{Controller, TargetSpec};

pub use robot_model::needle::STANDOFF_MM;

/// The controller's ids of the strategy's own motions lie at and above
/// this: an insertion is `INSERTION_IDS | target << 4 | attempt`; aligns
/// and retracts count up from [`MOTION_IDS`]. The targets' own ids must lie
/// below [`MAX_TARGET_ID`].
pub const INSERTION_IDS: u32 = 0x8000_0000;
/// The first id of an align or a retract.
pub const MOTION_IDS: u32 = 0xF000_0000;
/// The largest target id the strategy takes (its insertions' ids hold it
/// in 27 bits beside the attempt's 4).
pub const MAX_TARGET_ID: u32 = (MOTION_IDS - INSERTION_IDS) / 16 - 1;

/// How far into the aimed depth in tissue the bend is judged.
pub const CHECK_AT_SHARE: f64 = 0.7;
/// What the prior's bend weighs in the model against each bend learned
/// (which weighs 1): half, chosen on the sweep's grid of wrong models
/// (docs/decisions/0133-the-needle-in-tissue-first-part.md); at 1 a prior with the
/// bevel wrong by 90° kept half its error after the first insertion.
pub const PRIOR_WEIGHT: f64 = 0.5;

/// A confirmation image is taken for the target in hand when it shows a
/// point this near it (mm): farther, it is the image of another motion's
/// point (a retract's, an align's), delivered late.
pub const IMAGE_GATE_MM: f64 = 10.0;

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
    /// How far its confirmation images showed the target pushed, with the
    /// tip at depth (mm), where they did.
    pub seen_push_mm: Option<f64>,
}

impl InsertionLog {
    /// The log as the report has it: κ learned (1/mm) and its bevel (°),
    /// the predicted miss (mm), whether it was drawn back.
    pub fn record(&self) -> InsertionRecord {
        InsertionRecord {
            target: self.target,
            attempt: self.attempt,
            id: self.id,
            learned_curvature_per_mm: self.learned.map(|b| b.curvature_per_mm()),
            learned_bevel_deg: self.learned_bevel_deg,
            readings: self.learned.map(|b| b.readings),
            predicted_miss_mm: self.predicted_miss_mm,
            retracted: self.retracted,
            seen_push_mm: self.seen_push_mm,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Start,
    Retracting(u32),
    Aligning(u32),
    Inserting(u32),
    Done,
}

/// Which needle strategy the controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StrategyKind {
    /// Aim at the target as a straight line, once.
    Straight,
    /// Aim for the predicted bend and push, watch the tip, re-insert.
    Compensated,
}

impl StrategyKind {
    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            StrategyKind::Straight => "straight",
            StrategyKind::Compensated => "compensated",
        }
    }
}

/// A needle strategy over a [`Controller`]: hand it the targets, then call
/// [`NeedleStrategy::step`] after every step of the controller.
pub struct NeedleStrategy {
    kind: StrategyKind,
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
    ended: Option<String>,
    /// The targets the navigation gave ([`NeedleStrategy::take`]).
    navigation: std::collections::BTreeSet<u32>,
    /// This insertion's confirmation images of its target (robot frame),
    /// each with the deepest the tip had been seen when it came (mm in
    /// tissue).
    images: Vec<(f64, Point3<f64>)>,
    /// The pushes the confirmation images showed, one an image (along the
    /// needle, along the bevel; mm).
    pushes: Vec<(f64, f64)>,
}

impl NeedleStrategy {
    fn standoff(&self) -> f64 {
        self.prior.standoff_insertion_mm()
    }

    fn target(&self) -> Point3<f64> {
        self.targets[self.index].1
    }

    /// A motion to joints `q`. An insertion's scanner point is its target,
    /// where the plant scores the tip (against the target where the tissue
    /// has pushed it), not the point the needle is aimed at.
    fn spec(&self, id: u32, q: &Joints) -> TargetSpec {
        let robot_mm = forward(q, self.exit);
        let scored = if Self::target_of(id).is_some() {
            self.target()
        } else {
            robot_mm
        };
        TargetSpec {
            id,
            robot_mm,
            scanner_mm: self.scanner_from_robot * scored,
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
    /// learned bend has no aim inside `workspace` (a bend toward the axis
    /// asks for more insertion than there is), the prior's, then the
    /// straight kinematics' (which the controller refuses by name if the
    /// target is out of reach).
    fn aim_now(&self, workspace: &robot_model::Workspace) -> Option<Joints> {
        let target = self.target();
        let inside = |q: &Joints| workspace.violations(q).is_empty();
        let bent = |model: &NeedleConfig| {
            aim(&target, self.exit, model, &model.mean_profile(), true).filter(inside)
        };
        bent(&self.model)
            .or_else(|| bent(&self.prior))
            .or_else(|| robot_model::inverse(&target, self.exit).ok())
    }

    /// Aims at the current target with the current model, and aligns. A
    /// target with no aim at all (on the robot's axis) is passed over: the
    /// controller refuses such a target by name when it is given one.
    fn align(&mut self, controller: &mut Controller) {
        while self.index < self.targets.len() {
            if let Some(q) = self.aim_now(controller.robot().workspace()) {
                self.aim = q;
                let id = self.motion(controller, "align");
                controller.add_target(self.spec(id, &self.at_standoff(&self.aim)));
                self.phase = Phase::Aligning(id);
                return;
            }
            self.index += 1;
        }
        self.phase = Phase::Done;
    }

    /// A fresh id for a motion of the current target's, labelled `what`.
    fn motion(&mut self, controller: &mut Controller, what: &str) -> u32 {
        let id = self.fresh_id();
        let target = self.targets.get(self.index).map_or(0, |t| t.0);
        controller.label_target(id, &format!("target {target} {what}"));
        id
    }

    /// What the judging of the insertion under way said, for its result
    /// (and so the target event the navigation's viewers see).
    fn judged_note(&self) -> Option<String> {
        let log = self.log.last()?;
        let miss = log.predicted_miss_mm?;
        let then = match self.kind {
            StrategyKind::Straight => " (straight: not acted on)",
            StrategyKind::Compensated => "",
        };
        Some(format!(
            "insertion {} of {}: predicted miss {miss:.2} mm{then}",
            log.attempt, self.prior.max_insertions
        ))
    }

    /// Keeps this insertion's images of its target (those within
    /// [`IMAGE_GATE_MM`] of it), each with the deepest the tip has been
    /// seen so far.
    fn take_images(&mut self, images: &[Point3<f64>]) {
        let target = self.target();
        let deepest = self.readings.iter().map(|r| r.0).fold(0.0, f64::max);
        self.images.extend(
            images
                .iter()
                .filter(|p| (*p - target).norm() <= IMAGE_GATE_MM)
                .map(|p| (deepest, *p)),
        );
    }

    /// The push this insertion's images showed with the tip at its depth
    /// (within a millimetre of it), along the needle and along the model's
    /// bevel, each image on its own, joins those of the insertions before.
    /// The model's push becomes their mean only once that mean differs
    /// from the prior's by more than three standard errors of the images'
    /// noise (`image_noise_mm`): an image is noisier than a prior that is
    /// right, and worth more only than one that is wrong. Nothing without
    /// such an image, or for the straight strategy.
    fn learn_push(&mut self) {
        let aimed_depth = self.aim.insertion_mm - self.prior.tissue_entry_mm;
        let (_, d) = self.entry();
        let b = robot_model::needle::bevel_direction(&d, &Vector3::z(), self.model.bevel_deg);
        let target = self.target();
        let seen: Vec<(f64, f64)> = self
            .images
            .iter()
            .filter(|(depth, _)| *depth >= aimed_depth - 1.0)
            .map(|(_, p)| {
                let v = p - target;
                (v.dot(&d), v.dot(&b))
            })
            .collect();
        if seen.is_empty() || self.kind == StrategyKind::Straight {
            return;
        }
        if let Some(log) = self.log.last_mut() {
            let n = seen.len() as f64;
            let (along, lateral) = seen
                .iter()
                .fold((0.0, 0.0), |(a, l), p| (a + p.0 / n, l + p.1 / n));
            log.seen_push_mm = Some(along.hypot(lateral));
        }
        self.pushes.extend(seen);
        let prior = (self.prior.target_push_mm, self.prior.target_push_lateral_mm);
        if let Some((along, lateral)) = push_seen(prior, &self.pushes, self.prior.image_noise_mm) {
            self.model.target_push_mm = along;
            self.model.target_push_lateral_mm = lateral;
        }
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
        // (turned back to the home frame), the prior's weighing PRIOR_WEIGHT.
        let unturn =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -self.aim.rotation_rad);
        self.bends_home.push(unturn * bend.bend_per_mm);
        let learned_sum = self.bends_home.iter().skip(1).sum::<Vector3<f64>>();
        let learned_n = (self.bends_home.len() - 1) as f64;
        let mean = (self.bends_home[0] * PRIOR_WEIGHT + learned_sum) / (PRIOR_WEIGHT + learned_n);
        let home_d = unturn * d;
        let learned = BendEstimate {
            bend_per_mm: mean,
            ..bend
        }
        .as_model(&self.model, &home_d);
        let push = d.into_inner() * learned.target_push_mm
            + robot_model::needle::bevel_direction(&d, &Vector3::z(), learned.bevel_deg)
                .into_inner()
                * learned.target_push_lateral_mm;
        let miss = (end - (self.target() + push)).norm();
        let Some(log) = self.log.last_mut() else {
            return false;
        };
        log.learned = Some(bend);
        log.learned_bevel_deg = Some(bend.bevel_deg(&d));
        log.predicted_miss_mm = Some(miss);
        if self.kind == StrategyKind::Straight {
            return false;
        }
        self.model = learned;
        let again = miss > MISS_TOLERANCE_MM && self.attempt < self.prior.max_insertions;
        log.retracted = again;
        again
    }
}

impl NeedleStrategy {
    /// The strategy of `kind` over `targets` (id, robot frame as the
    /// calibration has it, mm), its model of the tissue `model`, the needle
    /// at `exit_angle`; `scanner_from_robot` names each target's place in
    /// the scanner. The straight strategy keeps `model`'s tissue entry with
    /// a needle that does not bend, a target that is not pushed and one
    /// insertion a target; it still judges each insertion, for the report
    /// (what it would have predicted), and never acts on it.
    pub fn new(
        kind: StrategyKind,
        targets: Vec<(u32, Point3<f64>)>,
        model: &NeedleConfig,
        exit_angle: ExitAngle,
        scanner_from_robot: nalgebra::Isometry3<f64>,
    ) -> Self {
        let model = match kind {
            StrategyKind::Compensated => model.clone(),
            StrategyKind::Straight => NeedleConfig {
                curvature_per_mm: 0.0,
                curvature_sd_per_mm: 0.0,
                layers: Vec::new(),
                target_push_mm: 0.0,
                target_push_lateral_mm: 0.0,
                max_insertions: 1,
                ..model.clone()
            },
        };
        let model = &model;
        Self {
            kind,
            exit: exit_angle,
            prior: model.clone(),
            model: model.clone(),
            scanner_from_robot,
            targets,
            index: 0,
            phase: Phase::Start,
            attempt: 0,
            aim: Joints::default(),
            readings: Vec::new(),
            bends_home: vec![prior_bend_home(model, exit_angle)],
            judged: false,
            next_id: MOTION_IDS,
            log: Vec::new(),
            final_ids: BTreeMap::new(),
            ended: None,
            navigation: std::collections::BTreeSet::new(),
            images: Vec::new(),
            pushes: Vec::new(),
        }
    }

    /// Every insertion so far.
    pub fn log(&self) -> &[InsertionLog] {
        &self.log
    }

    /// The most insertions a target is given.
    pub fn max_insertions(&self) -> u32 {
        self.prior.max_insertions
    }

    /// Which strategy this is.
    pub fn kind(&self) -> StrategyKind {
        self.kind
    }

    /// Whether every target has had its last insertion (or the strategy
    /// was ended).
    pub fn done(&self) -> bool {
        self.phase == Phase::Done
    }

    /// A target the navigation gives to put the needle into (the robot
    /// aligned for it): it is the strategy's next and last. The needle is
    /// first drawn back to the standoff where it is (the insertion alone),
    /// then aligned for the bend, inserted and judged as any target. When
    /// its last insertion ends, the controller records a result under the
    /// navigation's id that stands for it (`Controller::end_as`), which is
    /// what the navigation waits for.
    pub fn take(&mut self, controller: &mut Controller, spec: TargetSpec) {
        self.targets.truncate(self.index.min(self.targets.len()));
        self.targets.push((spec.id, spec.robot_mm));
        self.index = self.targets.len() - 1;
        self.attempt = 0;
        self.navigation.insert(spec.id);
        self.ended = None;
        let straight = robot_model::inverse(&spec.robot_mm, self.exit).unwrap_or(self.aim);
        let back = self.motion(controller, "retract");
        controller.insert_only(back);
        controller.replace_targets_because(
            self.spec(back, &self.at_standoff(&straight)),
            "replaced by the navigation's insert",
        );
        self.phase = Phase::Retracting(back);
    }

    /// Ends the strategy: the navigation stopped the robot or took it over,
    /// and no motion of the strategy's may follow. The targets not yet
    /// finished are left, and `why` is kept for the report.
    pub fn abort(&mut self, why: &str) {
        if self.phase != Phase::Done && self.index < self.targets.len() {
            self.ended = Some(format!(
                "{why}, with {} of {} target(s) not finished",
                self.targets.len() - self.index,
                self.targets.len()
            ));
        }
        self.phase = Phase::Done;
    }

    /// Why the strategy was ended before its targets were, if it was.
    pub fn ended(&self) -> Option<&str> {
        self.ended.as_deref()
    }

    /// The controller's id of each target's last insertion, by target.
    pub fn final_ids(&self) -> &BTreeMap<u32, u32> {
        &self.final_ids
    }

    /// The strategy's account, for the report.
    pub fn figures(&self) -> NeedleFigures {
        NeedleFigures {
            strategy: self.kind.name().to_string(),
            max_insertions: self.max_insertions(),
            insertions: self.log().iter().map(InsertionLog::record).collect(),
            final_ids: self.final_ids.clone(),
            ended: self.ended.clone(),
        }
    }

    /// The target an insertion's id is for ([`INSERTION_IDS`]).
    pub fn target_of(id: u32) -> Option<u32> {
        (INSERTION_IDS..MOTION_IDS)
            .contains(&id)
            .then(|| (id - INSERTION_IDS) >> 4)
    }

    /// The id of a target's insertion `attempt` (1 …).
    pub fn insertion_id(target: u32, attempt: u32) -> u32 {
        INSERTION_IDS | (target.min(MAX_TARGET_ID) << 4) | attempt.min(15)
    }

    /// After each step of `controller`, with the tip readings and the
    /// targets seen on confirmation images that came since (robot frame):
    /// the next motion where one ended, the judging of an insertion under
    /// way, and at the end of a target's last insertion the push its
    /// images showed.
    pub fn step(
        &mut self,
        controller: &mut Controller,
        tips: &[Point3<f64>],
        images: &[Point3<f64>],
    ) {
        let done = |c: &Controller, id: u32| c.results().iter().any(|r| r.id == id);
        match self.phase {
            Phase::Start => self.align(controller),
            Phase::Retracting(id) if done(controller, id) => self.align(controller),
            Phase::Aligning(id) if done(controller, id) => {
                self.readings.clear();
                self.images.clear();
                self.judged = false;
                self.attempt += 1;
                let id = Self::insertion_id(self.targets[self.index].0, self.attempt);
                self.log.push(InsertionLog {
                    target: self.targets[self.index].0,
                    attempt: self.attempt,
                    id,
                    learned: None,
                    learned_bevel_deg: None,
                    predicted_miss_mm: None,
                    retracted: false,
                    seen_push_mm: None,
                });
                controller.insert_only(id);
                controller.label_target(
                    id,
                    &format!(
                        "target {} insertion {}",
                        self.targets[self.index].0, self.attempt
                    ),
                );
                controller.add_target(self.spec(id, &self.aim));
                self.phase = Phase::Inserting(id);
            }
            Phase::Inserting(id) => {
                let was_judged = self.judged;
                let again = self.judge(tips);
                self.take_images(images);
                if self.judged && !was_judged {
                    if let Some(note) = self.judged_note() {
                        controller.note_target(id, &note);
                    }
                }
                if again {
                    let back = self.motion(controller, "retract");
                    controller.insert_only(back);
                    controller.replace_targets_because(
                        self.spec(back, &self.at_standoff(&self.aim)),
                        "drawn back for another insertion",
                    );
                    self.phase = Phase::Retracting(back);
                } else if done(controller, id) {
                    self.learn_push();
                    let target = self.targets[self.index].0;
                    self.final_ids.insert(target, id);
                    if self.navigation.contains(&target) {
                        controller.end_as(id, target);
                    }
                    self.index += 1;
                    self.attempt = 0;
                    if self.index == self.targets.len() {
                        self.phase = Phase::Done;
                        return;
                    }
                    let back = self.motion(controller, "retract");
                    controller.insert_only(back);
                    controller.add_target(self.spec(back, &self.at_standoff(&self.aim)));
                    self.phase = Phase::Retracting(back);
                }
            }
            _ => {}
        }
    }
}

/// The push the images show (along the needle, along the bevel; mm), the
/// mean of `seen` (one an image, each axis's noise `image_noise_mm`), where
/// it differs from the `prior`'s by more than three standard errors; `None`
/// while the images agree with the prior.
pub fn push_seen(
    prior: (f64, f64),
    seen: &[(f64, f64)],
    image_noise_mm: f64,
) -> Option<(f64, f64)> {
    if seen.is_empty() {
        return None;
    }
    let n = seen.len() as f64;
    let (along, lateral) = seen
        .iter()
        .fold((0.0, 0.0), |(a, l), p| (a + p.0 / n, l + p.1 / n));
    let off = (along - prior.0).hypot(lateral - prior.1);
    (off > 3.0 * image_noise_mm / n.sqrt()).then_some((along, lateral))
}

/// The prior's bend as a bend vector in the home frame: κ toward the
/// model's bevel.
fn prior_bend_home(model: &NeedleConfig, exit: ExitAngle) -> Vector3<f64> {
    let d = robot_model::needle::home_direction(exit);
    robot_model::needle::bevel_direction(&d, &Vector3::z(), model.bevel_deg).into_inner()
        * model.curvature_per_mm
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::servo::Options;
    use robot_model::RobotConfig;

    fn controller() -> Controller {
        let config = RobotConfig::default();
        Controller::new(
            config.robot().unwrap(),
            config.servo,
            Options::default(),
            [],
        )
    }

    #[test]
    fn it_begins_with_an_align_out_of_tissue_and_passes_over_a_target_on_the_axis() {
        let model = NeedleConfig::default();
        let targets = vec![
            (1, Point3::new(0.0, 0.0, 40.0)),
            (2, Point3::new(-40.0, 0.0, 50.0)),
        ];
        let mut strategy = NeedleStrategy::new(
            StrategyKind::Compensated,
            targets,
            &model,
            ExitAngle::SEED,
            nalgebra::Isometry3::identity(),
        );
        let mut c = controller();
        strategy.step(&mut c, &[], &[]);
        assert!(!c.done(), "an align was given");
        // It is for target 2, with the tip short of the tissue.
        let Phase::Aligning(_) = strategy.phase else {
            panic!("{:?}", strategy.phase)
        };
        assert_eq!(strategy.index, 1);
        assert!(strategy.at_standoff(&strategy.aim).insertion_mm < model.tissue_entry_mm);
        let id = NeedleStrategy::insertion_id(2, 1);
        assert_eq!(NeedleStrategy::target_of(id), Some(2));
        assert_eq!(NeedleStrategy::target_of(MOTION_IDS + 1), None);
        assert_eq!(NeedleStrategy::target_of(2), None);
        assert_eq!(
            NeedleStrategy::target_of(NeedleStrategy::insertion_id(MAX_TARGET_ID, 15)),
            Some(MAX_TARGET_ID)
        );
    }

    #[test]
    fn once_ended_it_gives_no_motion_though_the_one_in_hand_ends() {
        let targets = vec![(2, Point3::new(-40.0, 0.0, 50.0))];
        let mut strategy = NeedleStrategy::new(
            StrategyKind::Compensated,
            targets,
            &NeedleConfig::default(),
            ExitAngle::SEED,
            nalgebra::Isometry3::identity(),
        );
        let mut c = controller();
        strategy.step(&mut c, &[], &[]);
        assert!(!c.done(), "the align was given");
        // The navigation stops the robot: the align ends, not started.
        strategy.abort("ended by the navigation's stop");
        c.stop(false, 0);
        assert!(c.done());
        strategy.step(&mut c, &[], &[]);
        assert!(c.done(), "no insertion after the stop");
        assert!(strategy.done());
        assert_eq!(
            strategy.ended(),
            Some("ended by the navigation's stop, with 1 of 1 target(s) not finished")
        );
        // Ending it again keeps the first reason.
        strategy.abort("again");
        assert!(
            strategy
                .ended()
                .unwrap()
                .starts_with("ended by the navigation's stop")
        );
    }

    #[test]
    fn images_move_the_push_only_past_three_standard_errors_of_their_noise() {
        let prior = (1.5, 0.4);
        // Two images near the prior, within their noise: the prior stays.
        assert_eq!(push_seen(prior, &[(1.9, 0.1), (1.2, 0.7)], 0.5), None);
        assert_eq!(push_seen(prior, &[], 0.5), None);
        // One image 1.6 mm off: within 3 × 0.5 mm? No: 1.6 > 1.5.
        assert_eq!(push_seen(prior, &[(3.0, 0.8)], 0.5), Some((3.0, 0.8)));
        // Four images 1 mm off on average: past 3 × 0.5 / 2 = 0.75 mm.
        let seen = [(2.3, 1.0), (2.7, 0.6), (2.4, 0.9), (2.6, 0.7)];
        let (along, lateral) = push_seen(prior, &seen, 0.5).unwrap();
        assert!((along - 2.5).abs() < 1e-12 && (lateral - 0.8).abs() < 1e-12);
        // The same offset on one image is within its noise.
        assert_eq!(push_seen(prior, &[(2.5, 0.8)], 0.5), None);
    }
}
