//! The tracking servo and the target sequence (design §5).
//!
//! Pure: every call gets the time (`now_ns`) from the caller. Per usable pose
//! the command moves by `gain · (q* − q̂)` for translation and rotation, where
//! q̂ is measured from the markers. Insertion is open loop (design §5): its
//! command slews toward `q*.L + bias`, and a tip reading L̂ moves the bias by
//! `insertion_gain · (q*.L − L̂)` — only once the command has rested at its
//! goal for `insertion_settle_s`, so readings of a needle still moving do not
//! wind the bias up. Every step is clamped to the configured maximum and every
//! command to the workspace, so no setpoint leaves the limits or jumps (the
//! first setpoint starts from where tracking sees the robot).
//!
//! On target means the tip predicted from *smoothed* measurements (an
//! exponential average with weight `smoothing`) lies within `on_target_mm` for
//! `dwell_s`: single samples carry the tracker's noise.

use std::collections::VecDeque;

use nalgebra::Point3;
use robot_model::{Joints, Refusal, Robot, ServoConfig};
use shared_types::stats::RefusalWatch;
use shared_types::wire::{
    JointSetpoint, PoseEstimate, PoseStatus, SetpointStatus, TargetEvent, TargetOutcome,
};

/// A target, in both frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetSpec {
    /// The target's id.
    pub id: u32,
    /// The target in robot coordinates (mm).
    pub robot_mm: Point3<f64>,
    /// The target in scanner coordinates (mm).
    pub scanner_mm: Point3<f64>,
}

/// What the tracking says of the robot, from one usable pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    /// Measured translation (mm).
    pub translation_mm: f64,
    /// Measured rotation (rad).
    pub rotation_rad: f64,
    /// Insertion measured from a tip reading (mm), if this sample had one.
    pub insertion_mm: Option<f64>,
}

/// A setpoint to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The joints.
    pub joints: Joints,
    /// Why.
    pub status: SetpointStatus,
    /// The target it serves.
    pub target: TargetSpec,
    /// Distance from the tip predicted by tracking to the target (mm).
    pub predicted_tip_error_mm: f64,
    /// The joints that tip is predicted from (tracking's view of the robot).
    pub predicted: Joints,
}

impl Command {
    /// The setpoint on the wire: numbered `seq` on the setpoint stream,
    /// carrying the pose's stamps (zero for a hold, which no pose caused).
    pub fn to_wire(
        &self,
        seq: u64,
        pose: Option<&PoseEstimate>,
        commanded_ns: u64,
    ) -> JointSetpoint {
        JointSetpoint {
            seq,
            source_seq: pose.map_or(0, |p| p.source_seq),
            acquired_ns: pose.map_or(0, |p| p.acquired_ns),
            registered_ns: pose.map_or(0, |p| p.registered_ns),
            commanded_ns,
            joints: [
                self.joints.translation_mm,
                self.joints.rotation_rad,
                self.joints.insertion_mm,
            ],
            target_scanner_mm: self.target.scanner_mm.coords.into(),
            predicted_joints: [
                self.predicted.translation_mm,
                self.predicted.rotation_rad,
                self.predicted.insertion_mm,
            ],
            predicted_tip_error_mm: self.predicted_tip_error_mm,
            target_id: self.target.id,
            status: self.status as u32,
        }
    }
}

/// How a target ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TargetResult {
    /// The target's id.
    pub id: u32,
    /// Whether the inverse kinematics found joints inside the workspace.
    pub reachable: bool,
    /// Why not, for a refused target.
    pub refused_reason: Option<String>,
    /// The joint to blame, for a refused target.
    pub refused_joint: Option<String>,
    /// Whether the predicted tip error stayed below tolerance for the dwell.
    pub converged: bool,
    /// From the target's start until it first came within tolerance, for a
    /// converged target (s).
    pub time_to_converge_s: Option<f64>,
    /// The predicted tip error when the target ended (mm).
    pub tracked_error_mm: Option<f64>,
    /// Setpoints sent for this target.
    pub setpoints_sent: u64,
    /// The target in scanner coordinates (mm).
    pub target_scanner_mm: [f64; 3],
    /// Why a reachable target did not converge, where tracking says why
    /// (every pose refused, and for what).
    pub note: Option<String>,
}

impl TargetResult {
    /// The result as a target event on the wire, numbered `seq`.
    pub fn to_event(&self, seq: u64, decided_ns: u64) -> TargetEvent {
        let outcome = match (self.reachable, self.converged) {
            (false, _) => TargetOutcome::Refused,
            (true, true) => TargetOutcome::Converged,
            (true, false) => TargetOutcome::NotConverged,
        };
        TargetEvent::new(
            seq,
            decided_ns,
            self.id,
            self.target_scanner_mm,
            outcome,
            self.refused_reason.as_deref().unwrap_or(""),
        )
    }
}

struct Active {
    spec: TargetSpec,
    goal: Joints,
    started_ns: u64,
    within_since_ns: Option<u64>,
    first_within_ns: Option<u64>,
    last_error_mm: Option<f64>,
    last_seen: Option<Joints>,
    sent: u64,
}

/// The controller's state: targets still to do, the one in hand, the command.
pub struct Controller {
    robot: Robot,
    config: ServoConfig,
    open_loop: bool,
    queue: VecDeque<TargetSpec>,
    active: Option<Active>,
    command: Option<Joints>,
    smoothed: Option<Joints>,
    insertion_bias_mm: f64,
    insertion_at_goal_since_ns: Option<u64>,
    last_usable_ns: Option<u64>,
    holding: bool,
    holds: u64,
    results: Vec<TargetResult>,
    refusals: RefusalWatch,
    poses_seen: u64,
}

const NS_PER_S: f64 = 1e9;

impl Controller {
    /// A controller for `robot` that will visit `targets` in order.
    pub fn new(
        robot: Robot,
        config: ServoConfig,
        open_loop: bool,
        targets: impl IntoIterator<Item = TargetSpec>,
    ) -> Self {
        Self {
            robot,
            config,
            open_loop,
            queue: targets.into_iter().collect(),
            active: None,
            command: None,
            smoothed: None,
            insertion_bias_mm: 0.0,
            insertion_at_goal_since_ns: None,
            last_usable_ns: None,
            holding: false,
            holds: 0,
            results: Vec::new(),
            refusals: RefusalWatch::default(),
            poses_seen: 0,
        }
    }

    /// A pose registration refused (as `status`) arrived: no motion comes of
    /// it, but a target that does not converge says why.
    pub fn on_refused(&mut self, status: PoseStatus, now_ns: u64) {
        self.poses_seen += 1;
        self.refusals.refused(status, now_ns);
    }

    /// What tracking says of a target that did not converge.
    fn not_converged_note(&self) -> Option<String> {
        match self.refusals.spell() {
            Some(spell) => Some(format!("tracking: {spell}")),
            None if self.poses_seen == 0 => Some("tracking: no pose arrived".into()),
            None => None,
        }
    }

    /// Appends a target (from the targets service).
    pub fn add_target(&mut self, target: TargetSpec) {
        self.queue.push_back(target);
    }

    /// Whether every target has been dealt with.
    pub fn done(&self) -> bool {
        self.active.is_none() && self.queue.is_empty()
    }

    /// How each finished target ended, in order.
    pub fn results(&self) -> &[TargetResult] {
        &self.results
    }

    /// Times tracking went stale and the controller held.
    pub fn holds(&self) -> u64 {
        self.holds
    }

    /// Whether the controller is holding for want of tracking.
    pub fn holding(&self) -> bool {
        self.holding
    }

    /// A usable pose arrived: servo and return the setpoint to send, if any.
    pub fn on_tracking(&mut self, tracking: &Tracking, now_ns: u64) -> Option<Command> {
        self.poses_seen += 1;
        self.refusals.usable();
        self.last_usable_ns = Some(now_ns);
        self.holding = false;
        self.smooth(tracking);
        if self.active.is_none() {
            self.start_next(now_ns, tracking);
        }
        let (open_loop, cfg, robot) = (self.open_loop, self.config, self.robot);
        let active = self.active.as_mut()?;
        let q_star = active.goal;
        let previous = self.command.unwrap_or(q_star);
        let step = |delta: f64, max: f64| delta.clamp(-max, max);
        let max_rot = cfg.max_step_deg.to_radians();
        let next = if open_loop {
            Joints {
                translation_mm: previous.translation_mm
                    + step(
                        q_star.translation_mm - previous.translation_mm,
                        cfg.max_step_mm,
                    ),
                rotation_rad: previous.rotation_rad
                    + step(q_star.rotation_rad - previous.rotation_rad, max_rot),
                insertion_mm: previous.insertion_mm
                    + step(q_star.insertion_mm - previous.insertion_mm, cfg.max_step_mm),
            }
        } else {
            let settled = self
                .insertion_at_goal_since_ns
                .is_some_and(|since| (now_ns - since) as f64 / NS_PER_S >= cfg.insertion_settle_s);
            if let (Some(l), true) = (tracking.insertion_mm, settled) {
                self.insertion_bias_mm += step(
                    cfg.insertion_gain * (q_star.insertion_mm - l),
                    cfg.max_step_mm,
                );
            }
            let insertion_goal = q_star.insertion_mm + self.insertion_bias_mm;
            Joints {
                translation_mm: previous.translation_mm
                    + step(
                        cfg.gain * (q_star.translation_mm - tracking.translation_mm),
                        cfg.max_step_mm,
                    ),
                rotation_rad: previous.rotation_rad
                    + step(
                        cfg.gain * (q_star.rotation_rad - tracking.rotation_rad),
                        max_rot,
                    ),
                insertion_mm: previous.insertion_mm
                    + step(insertion_goal - previous.insertion_mm, cfg.max_step_mm),
            }
        };
        let next = robot.workspace().clamp(&next);
        let at_goal =
            (next.insertion_mm - (q_star.insertion_mm + self.insertion_bias_mm)).abs() < 1e-9;
        match (at_goal, self.insertion_at_goal_since_ns) {
            (true, None) => self.insertion_at_goal_since_ns = Some(now_ns),
            (false, _) => self.insertion_at_goal_since_ns = None,
            (true, Some(_)) => {}
        }
        self.command = Some(next);
        // The tip as tracking sees it: smoothed measured joints; insertion
        // from tip readings where there have been any, else the command.
        let seen = self.smoothed.map_or(next, |s| Joints {
            insertion_mm: if s.insertion_mm.is_nan() {
                next.insertion_mm
            } else {
                s.insertion_mm
            },
            ..s
        });
        let error_mm = (robot.tip(&seen) - active.spec.robot_mm).norm();
        active.last_error_mm = Some(error_mm);
        active.last_seen = Some(seen);
        active.sent += 1;
        let within = error_mm <= cfg.on_target_mm;
        if within {
            active.within_since_ns.get_or_insert(now_ns);
            active.first_within_ns.get_or_insert(now_ns);
        } else {
            active.within_since_ns = None;
        }
        let command = Command {
            joints: next,
            status: if open_loop {
                SetpointStatus::OpenLoop
            } else if within {
                SetpointStatus::OnTarget
            } else {
                SetpointStatus::Servo
            },
            target: active.spec,
            predicted_tip_error_mm: error_mm,
            predicted: seen,
        };
        let elapsed_s = (now_ns.saturating_sub(active.started_ns)) as f64 / NS_PER_S;
        let dwelt = active
            .within_since_ns
            .is_some_and(|since| (now_ns - since) as f64 / NS_PER_S >= cfg.dwell_s);
        let limit_s = if open_loop {
            cfg.dwell_s.max(0.0) + OPEN_LOOP_SETTLE_S
        } else {
            cfg.target_timeout_s
        };
        if (!open_loop && dwelt) || elapsed_s >= limit_s {
            self.finish_active();
        }
        Some(command)
    }

    /// Folds a measurement into the smoothed joints (insertion only when the
    /// sample had a tip reading; NaN until the first one).
    fn smooth(&mut self, t: &Tracking) {
        let (w, w_tip) = (self.config.smoothing, self.config.insertion_smoothing);
        let blend = |old: f64, new: f64, w: f64| {
            if old.is_nan() {
                new
            } else {
                old + w * (new - old)
            }
        };
        let s = self.smoothed.get_or_insert(Joints {
            translation_mm: t.translation_mm,
            rotation_rad: t.rotation_rad,
            insertion_mm: f64::NAN,
        });
        s.translation_mm = blend(s.translation_mm, t.translation_mm, w);
        s.rotation_rad = blend(s.rotation_rad, t.rotation_rad, w);
        if let Some(l) = t.insertion_mm {
            s.insertion_mm = blend(s.insertion_mm, l, w_tip);
        }
    }

    /// Time passes with no usable pose: returns the hold setpoint the moment
    /// tracking turns stale (once per stale spell), else nothing.
    pub fn on_idle(&mut self, now_ns: u64) -> Option<Command> {
        // A target's timeout runs on without tracking, so a run whose
        // tracking never comes back still ends its targets.
        if let Some(a) = &self.active {
            if !self.open_loop
                && (now_ns.saturating_sub(a.started_ns)) as f64 / NS_PER_S
                    >= self.config.target_timeout_s
            {
                self.finish_active();
            }
        }
        let last = self.last_usable_ns?;
        let stale = (now_ns.saturating_sub(last)) as f64 / 1e6 > self.config.stale_timeout_ms;
        if !stale || self.holding {
            return None;
        }
        self.holding = true;
        self.holds += 1;
        let active = self.active.as_ref()?;
        let joints = self.command?;
        Some(Command {
            joints,
            status: SetpointStatus::Holding,
            target: active.spec,
            predicted_tip_error_mm: active.last_error_mm.unwrap_or(f64::NAN),
            predicted: active.last_seen.unwrap_or(joints),
        })
    }

    fn start_next(&mut self, now_ns: u64, tracking: &Tracking) {
        while let Some(spec) = self.queue.pop_front() {
            match self.robot.reach(&spec.robot_mm) {
                Ok(goal) => {
                    if self.command.is_none() {
                        // First target: start from where tracking sees the robot
                        // (insertion from a tip reading if this sample has one).
                        self.command = Some(self.robot.workspace().clamp(&Joints {
                            translation_mm: tracking.translation_mm,
                            rotation_rad: tracking.rotation_rad,
                            insertion_mm: tracking.insertion_mm.unwrap_or(goal.insertion_mm),
                        }));
                    }
                    self.active = Some(Active {
                        spec,
                        goal,
                        started_ns: now_ns,
                        within_since_ns: None,
                        first_within_ns: None,
                        last_error_mm: None,
                        last_seen: None,
                        sent: 0,
                    });
                    return;
                }
                Err(refusal) => self.results.push(refused(&spec, &refusal)),
            }
        }
    }

    fn finish_active(&mut self) {
        if let Some(a) = self.active.take() {
            let converged = !self.open_loop && a.within_since_ns.is_some();
            let note = (!converged && !self.open_loop)
                .then(|| self.not_converged_note())
                .flatten();
            self.results.push(TargetResult {
                id: a.spec.id,
                reachable: true,
                refused_reason: None,
                refused_joint: None,
                converged,
                time_to_converge_s: a
                    .first_within_ns
                    .filter(|_| converged)
                    .map(|t| (t - a.started_ns) as f64 / NS_PER_S),
                tracked_error_mm: a.last_error_mm,
                setpoints_sent: a.sent,
                target_scanner_mm: a.spec.scanner_mm.coords.into(),
                note,
            });
        }
    }

    /// Ends the target in hand as not converged (the run is stopping) and
    /// refuses or lists the rest as not started.
    pub fn finish(&mut self) {
        self.finish_active();
        while let Some(spec) = self.queue.pop_front() {
            let note = self.not_converged_note();
            let result = match self.robot.reach(&spec.robot_mm) {
                Err(refusal) => refused(&spec, &refusal),
                Ok(_) => TargetResult {
                    id: spec.id,
                    reachable: true,
                    refused_reason: None,
                    refused_joint: None,
                    converged: false,
                    time_to_converge_s: None,
                    tracked_error_mm: None,
                    setpoints_sent: 0,
                    target_scanner_mm: spec.scanner_mm.coords.into(),
                    note,
                },
            };
            self.results.push(result);
        }
    }
}

/// How long an open-loop target is held after its dwell: with no feedback, the
/// controller gives the drives this long to settle before moving on (s).
pub const OPEN_LOOP_SETTLE_S: f64 = 1.5;

fn refused(spec: &TargetSpec, refusal: &Refusal) -> TargetResult {
    TargetResult {
        id: spec.id,
        reachable: false,
        refused_reason: Some(refusal.to_string()),
        refused_joint: Some(refusal.joint_name().to_string()),
        converged: false,
        time_to_converge_s: None,
        tracked_error_mm: None,
        setpoints_sent: 0,
        target_scanner_mm: spec.scanner_mm.coords.into(),
        note: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use robot_model::RobotConfig;

    const MS: u64 = 1_000_000;

    fn target(id: u32, x: f64, y: f64, z: f64) -> TargetSpec {
        let p = Point3::new(x, y, z);
        TargetSpec {
            id,
            robot_mm: p,
            scanner_mm: p,
        }
    }

    /// A robot that does exactly what it is told, one setpoint per pose.
    fn run_ideal(controller: &mut Controller, steps: usize) -> Vec<Command> {
        let mut at = Joints {
            translation_mm: 0.0,
            rotation_rad: 0.0,
            insertion_mm: 30.0,
        };
        let mut out = Vec::new();
        for i in 0..steps {
            let tracking = Tracking {
                translation_mm: at.translation_mm,
                rotation_rad: at.rotation_rad,
                insertion_mm: Some(at.insertion_mm),
            };
            if let Some(c) = controller.on_tracking(&tracking, i as u64 * 2 * MS) {
                at = c.joints;
                out.push(c);
            }
            if controller.done() {
                break;
            }
        }
        out
    }

    #[test]
    fn refused_target_gets_no_setpoint_and_the_next_one_runs() {
        let robot = RobotConfig::default().robot().unwrap();
        let mut c = Controller::new(
            robot,
            ServoConfig::default(),
            false,
            [target(1, -40.0, -40.0, 60.0), target(2, -40.0, 0.0, 50.0)],
        );
        let commands = run_ideal(&mut c, 20_000);
        assert!(commands.iter().all(|c| c.target.id == 2));
        assert!(c.done());
        let r = c.results();
        assert_eq!(
            (r[0].id, r[0].reachable, r[0].refused_joint.as_deref()),
            (1, false, Some("rotation"))
        );
        assert_eq!(r[0].setpoints_sent, 0);
        assert!(r[1].converged, "{:?}", r[1]);
        assert!(r[1].tracked_error_mm.unwrap() <= 0.3);
    }

    #[test]
    fn no_step_exceeds_the_maximum_and_no_command_leaves_the_workspace() {
        let robot = RobotConfig::default().robot().unwrap();
        let cfg = ServoConfig::default();
        let mut c = Controller::new(
            robot,
            cfg,
            false,
            [target(1, -50.0, -15.0, 70.0), target(2, -25.0, 5.0, 30.0)],
        );
        let commands = run_ideal(&mut c, 20_000);
        assert!(commands.len() > 10);
        for pair in commands.windows(2) {
            let (a, b) = (pair[0].joints, pair[1].joints);
            assert!((b.translation_mm - a.translation_mm).abs() <= cfg.max_step_mm + 1e-12);
            assert!(
                (b.rotation_rad - a.rotation_rad).abs() <= cfg.max_step_deg.to_radians() + 1e-12
            );
            assert!((b.insertion_mm - a.insertion_mm).abs() <= cfg.max_step_mm + 1e-12);
        }
        for cmd in &commands {
            assert!(robot.workspace().violations(&cmd.joints).is_empty());
        }
    }

    #[test]
    fn stale_tracking_holds_the_last_setpoint_once() {
        let robot = RobotConfig::default().robot().unwrap();
        let mut c = Controller::new(
            robot,
            ServoConfig::default(),
            false,
            [target(1, -40.0, 0.0, 50.0)],
        );
        let t = Tracking {
            translation_mm: 5.0,
            rotation_rad: 0.0,
            insertion_mm: None,
        };
        let last = c.on_tracking(&t, 0).unwrap();
        assert_eq!(c.on_idle(100 * MS), None, "not stale yet");
        let hold = c.on_idle(250 * MS).expect("stale after 200 ms");
        assert_eq!(hold.status, SetpointStatus::Holding);
        assert_eq!(hold.joints, last.joints);
        assert_eq!(c.on_idle(400 * MS), None, "one hold per stale spell");
        assert!(c.holding());
        c.on_tracking(&t, 410 * MS).unwrap();
        assert!(!c.holding());
        assert_eq!(c.holds(), 1);
    }

    #[test]
    fn open_loop_sends_the_inverse_kinematics_and_moves_on() {
        let robot = RobotConfig::default().robot().unwrap();
        let mut c = Controller::new(
            robot,
            ServoConfig::default(),
            true,
            [target(1, -40.0, 0.0, 50.0)],
        );
        let commands = run_ideal(&mut c, 20_000);
        let goal = robot.reach(&Point3::new(-40.0, 0.0, 50.0)).unwrap();
        let last = commands.last().unwrap();
        assert_eq!(last.status, SetpointStatus::OpenLoop);
        assert!((last.joints.translation_mm - goal.translation_mm).abs() < 1e-9);
        assert!(c.done());
        assert!(!c.results()[0].converged);
    }
}
