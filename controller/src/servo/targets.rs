//! The targets: those still to do, in order, and how each one ended.
//!
//! Every target ends in exactly one result: converged or not (with what the
//! controller can say of why), refused as out of reach (naming the joint),
//! or not started, because the run or the navigation ended it first. A
//! target's label, as the targets file or the navigation named it, goes
//! with its result.

use std::collections::{BTreeMap, VecDeque};

use robot_model::{Refusal, Robot};

use super::{Controller, Law, ServoMode, TargetResult, TargetSpec, TrackedPose};

/// The queue and the results.
#[derive(Debug, Default)]
pub(super) struct Targets {
    queue: VecDeque<TargetSpec>,
    results: Vec<TargetResult>,
    /// Labels of targets, by id.
    labels: BTreeMap<u32, String>,
    /// Notes given to targets before they ended, by id.
    notes: BTreeMap<u32, String>,
    /// Those notes once their targets ended: they stay ahead of a note the
    /// ending is given later.
    noted: BTreeMap<u32, String>,
}

impl Targets {
    /// Targets to visit in order.
    pub(super) fn new(targets: impl IntoIterator<Item = TargetSpec>) -> Self {
        Self {
            queue: targets.into_iter().collect(),
            ..Self::default()
        }
    }

    /// Appends a target.
    pub(super) fn push_back(&mut self, spec: TargetSpec) {
        self.queue.push_back(spec);
    }

    /// Puts a target at the head of the queue (one to start again).
    pub(super) fn push_front(&mut self, spec: TargetSpec) {
        self.queue.push_front(spec);
    }

    /// The next target, if any.
    pub(super) fn pop_front(&mut self) -> Option<TargetSpec> {
        self.queue.pop_front()
    }

    /// Whether no target waits.
    pub(super) fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// Names target `id` in its result.
    pub(super) fn label(&mut self, id: u32, label: &str) {
        self.labels.insert(id, label.to_string());
    }

    /// Gives target `id` a note for its result, ahead of the controller's
    /// own (if it has one).
    pub(super) fn note(&mut self, id: u32, note: &str) {
        self.notes.insert(id, note.to_string());
    }

    /// Records how a target ended, with its label and any note given it.
    pub(super) fn record(&mut self, result: TargetResult) {
        let label = self.labels.get(&result.id).cloned();
        let given = self.notes.remove(&result.id);
        if let Some(g) = &given {
            self.noted.insert(result.id, g.clone());
        }
        let note = match (given, result.note.clone()) {
            (Some(given), Some(own)) => Some(format!("{given}; {own}")),
            (given, own) => given.or(own),
        };
        self.results.push(TargetResult {
            label,
            note,
            ..result
        });
    }

    /// Ends every queued target as refused or not started, with `note`.
    pub(super) fn end_queued(&mut self, robot: &Robot, note: Option<String>) {
        while let Some(spec) = self.queue.pop_front() {
            self.record(refused_or_not_started(robot, &spec, note.clone()));
        }
    }

    /// Gives `note` to every reachable target that did not converge among
    /// the results from the `first` on.
    pub(super) fn note_unconverged_from(&mut self, first: usize, note: &str) {
        for r in &mut self.results[first..] {
            if !r.converged && r.reachable {
                r.note = Some(match self.noted.get(&r.id) {
                    Some(given) => format!("{given}; {note}"),
                    None => note.to_string(),
                });
            }
        }
    }

    /// How each finished target ended, in order.
    pub(super) fn results(&self) -> &[TargetResult] {
        &self.results
    }
}

impl Controller {
    /// Appends a target (from the navigation).
    pub fn add_target(&mut self, target: TargetSpec) {
        self.targets.push_back(target);
    }

    /// Names target `id` in the results.
    pub fn label_target(&mut self, id: u32, label: &str) {
        self.targets.label(id, label);
    }

    /// Records a result for target `to` that stands for the result of
    /// target `from` (its converging, errors and note; `to`'s label): a
    /// navigation's target that a needle strategy reached through motions
    /// of its own. Nothing if `from` has no result.
    pub fn end_as(&mut self, from: u32, to: u32) {
        if let Some(r) = self.targets.results().iter().rev().find(|r| r.id == from) {
            let stands_for = TargetResult {
                id: to,
                label: None,
                ..r.clone()
            };
            self.targets.record(stands_for);
        }
    }

    /// Notes `note` in target `id`'s result, ahead of what the controller
    /// says of how it ended (a needle strategy's judging of an insertion).
    /// The note goes out with the target's event.
    pub fn note_target(&mut self, id: u32, note: &str) {
        self.targets.note(id, note);
    }

    /// Target `id` moves the needle's insertion only: translation and
    /// rotation are held where the target found them (a needle in tissue
    /// must not be moved sideways, which tears it).
    pub fn insert_only(&mut self, id: u32) {
        self.insert_only.insert(id);
    }

    /// How each finished target ended, in order.
    pub fn results(&self) -> &[TargetResult] {
        self.targets.results()
    }

    /// Whether every target has been dealt with.
    pub fn done(&self) -> bool {
        self.active.is_none() && self.targets.is_empty()
    }

    /// Ends the target in hand as not converged (the run is stopping) and
    /// refuses or lists the rest as not started.
    pub fn finish(&mut self) {
        self.finish_active();
        let note = self.not_converged_note(None);
        self.targets.end_queued(&self.robot, note);
    }

    /// Ends the target in hand and drops the queue, each with `note`.
    pub(super) fn drop_targets(&mut self, note: &str) {
        let first = self.targets.results().len();
        self.finish_active();
        self.targets.end_queued(&self.robot, None);
        self.targets.note_unconverged_from(first, note);
    }

    /// Ends the target in hand: converged if it dwelt within tolerance.
    pub(super) fn finish_active(&mut self) {
        if let Some(a) = self.active.take() {
            let converged = self.dwelt(&a);
            let note = if converged {
                (a.law == Law::Tracking && self.options.mode == ServoMode::Fused)
                    .then(|| "no encoders: ran on tracking alone".to_string())
            } else {
                self.not_converged_note(Some(a.law))
            };
            self.targets.record(a.result(converged, note));
        }
    }

    /// Starts the next target the law can reach, recording those it cannot
    /// as refused; nothing while the law waits.
    pub(super) fn start_next(&mut self, now_ns: u64, pose: Option<&TrackedPose>) {
        let Some(law) = self.next_law(now_ns) else {
            return;
        };
        // The tracking law steps on poses, and starts from one.
        if law == Law::Tracking && pose.is_none() {
            return;
        }
        while let Some(spec) = self.targets.pop_front() {
            match self.robot.reach(&spec.robot_mm) {
                Ok(goal) => {
                    self.active = Some(self.plan_approach(spec, goal, law, now_ns, pose));
                    return;
                }
                Err(refusal) => self.targets.record(refused(&spec, &refusal)),
            }
        }
    }

    /// What the controller can say of a target that did not converge.
    fn not_converged_note(&self, law: Option<Law>) -> Option<String> {
        if let Some(spell) = self.refusals.spell() {
            return Some(format!("tracking: {spell}"));
        }
        if self.poses_seen == 0 && law != Some(Law::Encoders) {
            return Some("tracking: no pose arrived".into());
        }
        match (self.options.mode, law) {
            (ServoMode::Fused | ServoMode::EncodersOnly, None) if self.history.is_empty() => {
                Some("encoders: no joint state arrived".into())
            }
            (ServoMode::Fused, Some(Law::Tracking)) => {
                Some("no encoders: ran on tracking alone".into())
            }
            _ => None,
        }
    }
}

/// A target never started: refused if out of reach, else not converged with `note`.
fn refused_or_not_started(robot: &Robot, spec: &TargetSpec, note: Option<String>) -> TargetResult {
    match robot.reach(&spec.robot_mm) {
        Err(refusal) => refused(spec, &refusal),
        Ok(_) => not_started(spec, note),
    }
}

/// A reachable target that never ran.
fn not_started(spec: &TargetSpec, note: Option<String>) -> TargetResult {
    TargetResult {
        id: spec.id,
        reachable: true,
        refused_reason: None,
        refused_joint: None,
        law: None,
        converged: false,
        time_to_converge_s: None,
        tracked_error_mm: None,
        setpoints_sent: 0,
        poses_used: 0,
        reapproaches: 0,
        target_scanner_mm: spec.scanner_mm.coords.into(),
        note,
        label: None,
    }
}

/// A target out of reach, with the refusal.
fn refused(spec: &TargetSpec, refusal: &Refusal) -> TargetResult {
    TargetResult {
        reachable: false,
        refused_reason: Some(refusal.to_string()),
        refused_joint: Some(refusal.joint_name().to_string()),
        ..not_started(spec, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use robot_model::RobotConfig;

    fn spec(id: u32, robot_mm: [f64; 3]) -> TargetSpec {
        TargetSpec {
            id,
            robot_mm: Point3::from(robot_mm),
            scanner_mm: Point3::new(f64::from(id), 0.0, 0.0),
        }
    }

    #[test]
    fn queued_targets_end_refused_or_not_started_with_their_labels() {
        let robot = RobotConfig::default().robot().unwrap();
        let mut targets =
            Targets::new([spec(1, [-40.0, 0.0, 50.0]), spec(2, [-40.0, -40.0, 60.0])]);
        targets.label(2, "apex-left");
        targets.end_queued(&robot, Some("the run ended".into()));
        let [reachable, out_of_reach] = targets.results() else {
            panic!("two results: {:?}", targets.results());
        };
        assert!(reachable.reachable && !reachable.converged);
        assert_eq!(reachable.note.as_deref(), Some("the run ended"));
        assert_eq!(reachable.label, None);
        assert!(!out_of_reach.reachable);
        assert_eq!(out_of_reach.refused_joint.as_deref(), Some("rotation"));
        assert_eq!(out_of_reach.label.as_deref(), Some("apex-left"));
        assert_eq!(out_of_reach.target_scanner_mm, [2.0, 0.0, 0.0]);
        assert!(targets.is_empty());
    }

    #[test]
    fn a_note_goes_only_to_reachable_targets_that_did_not_converge_since_the_mark() {
        let robot = RobotConfig::default().robot().unwrap();
        let mut targets = Targets::default();
        targets.record(TargetResult {
            converged: true,
            ..not_started(&spec(1, [-40.0, 0.0, 50.0]), None)
        });
        targets.record(not_started(&spec(2, [-40.0, 0.0, 50.0]), None));
        let first = targets.results().len();
        targets.push_back(spec(3, [-40.0, 0.0, 50.0]));
        targets.push_back(spec(4, [-40.0, -40.0, 60.0]));
        targets.record(TargetResult {
            converged: true,
            ..not_started(&spec(5, [-40.0, 0.0, 50.0]), None)
        });
        targets.end_queued(&robot, None);
        targets.note_unconverged_from(first, "stopped by the navigation");
        let notes: Vec<(u32, Option<&str>)> = targets
            .results()
            .iter()
            .map(|r| (r.id, r.note.as_deref()))
            .collect();
        assert_eq!(
            notes,
            [
                (1, None),
                (2, None),
                (5, None),
                (3, Some("stopped by the navigation")),
                (4, None),
            ]
        );
    }
}
