//! An approach: the target in hand, and how the fused law comes to it in
//! legs (design §5).
//!
//! The first leg stops short of the goal by a stand-off, so the drive comes
//! to rest on the side it will approach from and a still pose can measure
//! the bias there. The last leg then goes to the goal less a margin of the
//! bias's standard error, moved only forward. A joint found beyond its goal,
//! with the tip off the target, retreats past it and comes again (the
//! backlash is crossed once, on the way back, not at the goal). Where the
//! drive's transmission is calibrated, the first leg aims at the bias it
//! predicts at the target and stops nearer.
//!
//! Goals here are motor positions: joint − bias.

use robot_model::{Joints, Robot};
use shared_types::wire::SetpointStatus;

use super::biases::PredictedPlace;
use super::{Command, Controller, Law, NS_PER_S, TargetResult, TargetSpec, TrackedPose};
use crate::fused::{Leg, least_stand_off, new_place_travel, stand_off};

/// The target in hand and where its approach stands.
#[derive(Debug, Clone)]
pub(super) struct Approach {
    pub(super) spec: TargetSpec,
    /// The inverse kinematics: the joints that put the tip on the target.
    pub(super) goal: Joints,
    pub(super) law: Law,
    pub(super) started_ns: u64,
    pub(super) within_since_ns: Option<u64>,
    pub(super) first_within_ns: Option<u64>,
    pub(super) last_error_mm: Option<f64>,
    pub(super) last_seen: Option<Joints>,
    pub(super) sent: u64,
    pub(super) poses_used: u64,
    /// Fused and encoder laws: the leg the approach is on.
    pub(super) leg: Leg,
    /// The first leg's goal: short of the goal by the stand-off, with the
    /// bias known when the target started.
    first_goal: [f64; 3],
    /// The last leg's goal: moved only forward (along `direction`), and
    /// only by corrections above `min_correction_*`.
    last_goal: [f64; 3],
    /// A retreat's goal, and which joints retreat.
    retreat_goal: [f64; 3],
    retreating: [bool; 3],
    /// Times the target was approached again.
    pub(super) retreats: u32,
    /// The side each joint approaches its goal from: +1, −1, or 0 for a
    /// joint that does not move.
    direction: [f64; 3],
    /// Where the motors were when the target started.
    pub(super) start_motor: [f64; 3],
    /// When the command reached the current leg's goal (ns).
    pub(super) arrived_ns: Option<u64>,
    /// A pose acquired after the last leg arrived put the tip within tolerance.
    pub(super) confirmed: bool,
}

/// What a step knows that decides the next leg's goal.
pub(super) struct LegContext {
    /// The biases in force.
    pub(super) bias: [f64; 3],
    /// The last leg's margin per joint (the bias's standard errors times
    /// `approach_margin_sigmas`).
    pub(super) margin: [f64; 3],
    /// The least stand-off per joint.
    pub(super) least_stand_off: [f64; 3],
    /// The smallest correction the last leg's goal moves by, per joint.
    pub(super) min_correction: [f64; 3],
    /// The motors' command now, if any.
    pub(super) command: Option<[f64; 3]>,
    /// The robot, for the tip the motors put where.
    pub(super) robot: Robot,
    /// The tolerance (mm).
    pub(super) on_target_mm: f64,
}

impl Approach {
    /// The goal of the leg the approach is on (motor positions), moving on
    /// to the next leg where this one is done: from the first leg to the
    /// last once the bias has been measured at its end (`fresh` since the
    /// arrival); from the last back to a retreat if a joint turns out beyond
    /// its goal; from a retreat to the first leg again.
    pub(super) fn leg_goal(&mut self, cx: &LegContext, fresh: impl Fn(u64) -> bool) -> [f64; 3] {
        let q_star = self.goal.to_array();
        if self.law == Law::Encoders {
            return q_star;
        }
        // Where the motors put the joints on the target, by the bias now.
        let on_target: [f64; 3] = std::array::from_fn(|j| q_star[j] - cx.bias[j]);
        let dir = self.direction;
        let least = cx.least_stand_off;
        match self.leg {
            Leg::Retreat if self.arrived_ns.is_some() => {
                self.first_goal = std::array::from_fn(|j| {
                    if self.retreating[j] {
                        on_target[j] - dir[j] * least[j]
                    } else {
                        self.last_goal[j]
                    }
                });
                self.leg = Leg::First;
                self.arrived_ns = None;
            }
            Leg::First if self.arrived_ns.is_some_and(&fresh) => {
                // Never back from where the first leg stopped: a drive
                // turned back goes through its backlash, and the bias just
                // measured with it. A first leg that stopped within the
                // margin (a near approach, predicted) waits there instead.
                let stopped = cx.command.unwrap_or(self.first_goal);
                self.last_goal = std::array::from_fn(|j| {
                    let desired = on_target[j] - dir[j] * cx.margin[j];
                    if dir[j] * (desired - stopped[j]) < 0.0 {
                        stopped[j]
                    } else {
                        desired
                    }
                });
                self.leg = Leg::Last;
                self.arrived_ns = None;
                self.confirmed = false;
            }
            Leg::Last => self.correct_last_leg(cx, &on_target, &fresh),
            Leg::Retreat | Leg::First => {}
        }
        match self.leg {
            Leg::Retreat => self.retreat_goal,
            Leg::First => self.first_goal,
            Leg::Last => self.last_goal,
        }
    }

    /// On the last leg: retreat where a joint is beyond its goal and keeps
    /// the tip off the target, else move the goal forward by the bias.
    fn correct_last_leg(
        &mut self,
        cx: &LegContext,
        on_target: &[f64; 3],
        fresh: impl Fn(u64) -> bool,
    ) {
        let dir = self.direction;
        let motor = cx.command.unwrap_or(self.last_goal);
        let beyond: [bool; 3] =
            std::array::from_fn(|j| dir[j] * (motor[j] - on_target[j]) > cx.min_correction[j]);
        // Only a joint beyond its goal that keeps the tip off the
        // target is turned back: a drive turned back goes through its
        // backlash, and the bias with it.
        let seen = Joints::from(std::array::from_fn(|j| motor[j] + cx.bias[j]));
        let off_target = (cx.robot.tip(&seen) - self.spec.robot_mm).norm() > cx.on_target_mm;
        let measured_since_landing = self.arrived_ns.is_some_and(fresh);
        if off_target && measured_since_landing && beyond.iter().any(|b| *b) {
            self.retreating = beyond;
            self.retreat_goal = std::array::from_fn(|j| {
                if beyond[j] {
                    on_target[j] - dir[j] * 2.0 * cx.least_stand_off[j]
                } else {
                    self.last_goal[j]
                }
            });
            self.leg = Leg::Retreat;
            self.arrived_ns = None;
            self.confirmed = false;
            self.retreats += 1;
        } else {
            for j in 0..3 {
                let desired = on_target[j] - dir[j] * cx.margin[j];
                let delta = desired - self.last_goal[j];
                let forward = dir[j] == 0.0 || delta * dir[j] > 0.0;
                if forward && delta.abs() > cx.min_correction[j] {
                    self.last_goal[j] = desired;
                }
            }
        }
    }

    /// Books a step: its error and the dwell; returns the command.
    pub(super) fn book(
        &mut self,
        joints: Joints,
        seen: Joints,
        error_mm: f64,
        within: bool,
        now_ns: u64,
    ) -> Command {
        self.last_error_mm = Some(error_mm);
        self.last_seen = Some(seen);
        if within {
            self.within_since_ns.get_or_insert(now_ns);
            self.first_within_ns.get_or_insert(now_ns);
        } else {
            self.within_since_ns = None;
        }
        let status = match self.law {
            Law::Encoders => SetpointStatus::OpenLoop,
            _ if within => SetpointStatus::OnTarget,
            _ => SetpointStatus::Servo,
        };
        Command {
            joints,
            status,
            target: self.spec,
            predicted_tip_error_mm: error_mm,
            predicted: seen,
        }
    }

    /// Whether it stayed within tolerance for `dwell_s` up to `last_step_ns`.
    pub(super) fn dwelt(&self, last_step_ns: u64, dwell_s: f64) -> bool {
        self.within_since_ns
            .is_some_and(|since| (last_step_ns - since) as f64 / NS_PER_S >= dwell_s)
    }

    /// How it ended.
    pub(super) fn result(&self, converged: bool, note: Option<String>) -> TargetResult {
        TargetResult {
            id: self.spec.id,
            reachable: true,
            refused_reason: None,
            refused_joint: None,
            law: Some(self.law),
            converged,
            time_to_converge_s: self
                .first_within_ns
                .filter(|_| converged)
                .map(|t| (t - self.started_ns) as f64 / NS_PER_S),
            tracked_error_mm: self.last_error_mm,
            setpoints_sent: self.sent,
            poses_used: self.poses_used,
            reapproaches: self.retreats,
            target_scanner_mm: self.spec.scanner_mm.coords.into(),
            note,
            label: None,
        }
    }
}

impl Controller {
    /// Starts the approach to `spec`, whose joints are `goal`, under `law`
    /// at `now_ns`: from where the motors are (or, for the tracking law's
    /// first target, from where `pose` sees the robot), with the first leg
    /// planned. Joints that move far begin a new place for their bias.
    pub(super) fn plan_approach(
        &mut self,
        spec: TargetSpec,
        goal: Joints,
        law: Law,
        now_ns: u64,
        pose: Option<&TrackedPose>,
    ) -> Approach {
        let start_motor = self.start_motor(law, &goal, pose);
        let bias = if law == Law::Fused {
            self.biases.in_force(Law::Fused)
        } else {
            [0.0; 3]
        };
        let mut last_goal: [f64; 3] = std::array::from_fn(|j| goal.to_array()[j] - bias[j]);
        let mut stand_off = if law == Law::Fused {
            stand_off(
                start_motor,
                last_goal,
                self.config.approach_fraction,
                least_stand_off(&self.config),
            )
        } else {
            [0.0; 3]
        };
        // A joint that moves far is measured afresh where it goes; with its
        // transmission known, approached nearer.
        let travel = new_place_travel(&self.config);
        for j in 0..3 {
            if (last_goal[j] - start_motor[j]).abs() <= travel[j] {
                continue;
            }
            let predicted = (law == Law::Fused)
                .then(|| self.predicted_place(j, start_motor[j], goal.to_array()[j]))
                .flatten();
            match predicted {
                Some(p) => {
                    last_goal[j] = p.motor;
                    stand_off[j] = (p.motor - start_motor[j]).signum()
                        * self.config.predicted_stand_off_sigmas
                        * p.bias_sigma;
                    // Only a prediction from a measured place is worth
                    // weighing with the samples: the transmission's offset
                    // alone holds only for the registration it was
                    // measured with.
                    if p.from_measured {
                        self.biases.joints[j].begin_predicted_place(
                            now_ns,
                            p.bias,
                            p.bias_sigma.powi(2),
                        );
                    } else {
                        self.biases.joints[j].begin_place(now_ns);
                    }
                }
                None => self.biases.joints[j].begin_place(now_ns),
            }
        }
        let first_goal = std::array::from_fn(|j| last_goal[j] - stand_off[j]);
        let direction = std::array::from_fn(|j| {
            let d = last_goal[j] - start_motor[j];
            if d.abs() > 1e-9 { d.signum() } else { 0.0 }
        });
        Approach {
            spec,
            goal,
            law,
            started_ns: now_ns,
            within_since_ns: None,
            first_within_ns: None,
            last_error_mm: None,
            last_seen: None,
            sent: 0,
            poses_used: 0,
            leg: if law == Law::Fused {
                Leg::First
            } else {
                Leg::Last
            },
            first_goal,
            last_goal,
            retreat_goal: last_goal,
            retreating: [false; 3],
            retreats: 0,
            direction,
            start_motor,
            arrived_ns: None,
            confirmed: false,
        }
    }

    /// Where the motors start an approach from, setting the command there:
    /// the encoders' reading, or the last command where a motor is still on
    /// its way to it ([`Controller::approach_from`]); for the tracking law,
    /// 0 (it commands joints,
    /// not motors), and for its first target the command is where tracking
    /// sees the robot (insertion from a tip reading if this sample has one).
    fn start_motor(&mut self, law: Law, goal: &Joints, pose: Option<&TrackedPose>) -> [f64; 3] {
        match law {
            Law::Tracking => {
                if self.command.is_none() {
                    let m = pose.expect("the tracking law starts from a pose").measured;
                    self.command = Some(self.robot.workspace().clamp(&Joints {
                        translation_mm: m.translation_mm,
                        rotation_rad: m.rotation_rad,
                        insertion_mm: m.insertion_mm.unwrap_or(goal.insertion_mm),
                    }));
                }
                [0.0; 3]
            }
            Law::Fused | Law::Encoders => {
                let e = self
                    .history
                    .newest()
                    .expect("the motor laws start with encoders")
                    .joints;
                let from = self.approach_from(e);
                self.command = Some(Joints::from(from));
                from
            }
        }
    }

    /// Joint `j`'s motor place for `joint_goal` by its drive's calibrated
    /// transmission, where one is given: what is left of it to predict
    /// where the drive host already reads through it.
    fn predicted_place(
        &self,
        j: usize,
        from_motor: f64,
        joint_goal: f64,
    ) -> Option<PredictedPlace> {
        let given = self.options.transmissions[j]?;
        let transmission = if self.readings_transmitted {
            given.residual()
        } else {
            given
        };
        self.biases
            .predicted_place(j, &transmission, from_motor, joint_goal)
    }

    /// The goal of the active approach's leg, moving it on where a leg is
    /// done; `None` without one.
    pub(super) fn leg_goal(&mut self, bias: &[f64; 3]) -> Option<[f64; 3]> {
        let cfg = self.config;
        let needs = crate::fused::Maturity::of(&cfg, self.staleness.period_ns());
        let cx = LegContext {
            bias: *bias,
            margin: self.biases.margins(cfg.approach_margin_sigmas),
            least_stand_off: least_stand_off(&cfg),
            min_correction: [
                cfg.min_correction_mm,
                cfg.min_correction_deg.to_radians(),
                cfg.min_correction_mm,
            ],
            command: self.command.map(|c| c.to_array()),
            robot: self.robot,
            on_target_mm: cfg.on_target_mm,
        };
        let biases = &self.biases;
        let active = self.active.as_mut()?;
        Some(active.leg_goal(&cx, |since| biases.fresh_since(since, &needs)))
    }
}
