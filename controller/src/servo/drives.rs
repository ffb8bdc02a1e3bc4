//! The drives as the controller keeps them: a latched fault, the braking
//! that every hold is, and START_UP's answer (design §9).
//!
//! A hold (a STOP, stale tracking, a fault) is never set short of the last
//! command on each motor's way: a position drive does not pass its command,
//! so the motor is never beyond it, however stale the readings are or late
//! the setpoint arrives, and nothing comes back. Where the encoders can be
//! trusted, the hold goes further where the motor needs it: to where it can
//! come to rest from its speed at its newest reading at the servo's hardest
//! braking (`v² / 2a` past that reading). That point only moves on while a
//! motor brakes no harder than the servo's limit, so it is never past where
//! the motor can stop when the hold arrives (design §9, "Holds"). Where the
//! encoders cannot be trusted (a frozen, jumped or lost encoder), it is
//! where the last command can come to rest. The setpoints ramp there at the
//! servo's limits and stop once there (how the speed is read,
//! docs/decisions/0128).
//!
//! A fault holds every joint, ends the target in hand and drops the queue,
//! and is latched: no motion until a START_UP that the drives answer.

use robot_model::Joints;
use shared_types::wire::{DriveEvent, DriveFault, DriveState, SetpointStatus};

use super::{Command, Controller, NS_PER_S, TargetSpec};
use crate::fused::slew;
use drive_host::faults::Detected;

/// Below this speed (mm/s, or °/s for rotation) the encoders' resolution
/// does not tell which way a motor goes.
const SLOW_MM_S: f64 = 2.0;

/// How much the motors' speed read from the encoders may be too high: their
/// speed swings by a tenth within each setpoint's step, and a reading is a
/// ms old; at 1 % a STOP at 191 mm/s once went 0.12 mm past its braking
/// distance in a test beside others.
const SPEED_RIPPLE: f64 = 0.02;

/// The span of readings the motors' place and speed now are fitted to (ns).
const SPEED_SPAN_NS: u64 = 10_000_000;

/// The most the span widens to take in [`FIT_READINGS`] after a gap in the
/// readings (ns). Beyond it the readings tell nothing of the motion now.
const MAX_SPEED_SPAN_NS: u64 = 50_000_000;

/// A command that has not been stepped for longer than this is still (ns):
/// the controller woke late, and its drive has been settling on it since.
const COMMAND_STANDS_NS: u64 = 2_000_000;

/// The fewest readings the parabola is fitted to.
const FIT_READINGS: usize = 4;

/// A ramp to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Brake {
    /// Where the motors come to rest (mm, rad, mm).
    pub(super) goal: [f64; 3],
    /// The status its setpoints carry.
    pub(super) status: SetpointStatus,
    /// The target they name.
    pub(super) spec: TargetSpec,
}

/// A drive event waiting to be sent.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveNews {
    /// The navigation command it answers, if any.
    pub answers: Option<u64>,
    /// Ready, not ready, a fault.
    pub state: DriveState,
    /// What, where it is a fault or not ready.
    pub detected: Option<Detected>,
    /// What is said where nothing was detected (stale drives, and their
    /// return); none: the drives answer.
    pub note: Option<String>,
    /// When (ns).
    pub at_ns: u64,
}

impl DriveNews {
    /// The event on the wire, numbered `seq`.
    pub fn to_wire(&self, seq: u64) -> DriveEvent {
        let (fault, joint, text) = match &self.detected {
            Some(d) => (d.fault, d.joint, d.text()),
            None => (
                DriveFault::None,
                None,
                self.note
                    .clone()
                    .unwrap_or_else(|| "the drives answer".to_string()),
            ),
        };
        DriveEvent::new(
            seq,
            self.at_ns,
            self.answers,
            self.state,
            fault,
            joint,
            &text,
        )
    }
}

impl Controller {
    /// The fault latched, if any.
    pub fn fault(&self) -> Option<&Detected> {
        self.fault.as_ref()
    }

    /// Every fault detected, in order (the report's).
    pub fn faults_seen(&self) -> &[Detected] {
        &self.faults_seen
    }

    /// Drive events not yet taken, oldest first.
    pub fn take_drive_news(&mut self) -> Vec<DriveNews> {
        std::mem::take(&mut self.drive_news)
    }

    /// A fault was detected: latched, told, and every joint braked to rest
    /// (trusting the encoders only where the fault leaves them trustworthy).
    pub(super) fn trip(&mut self, d: Detected) {
        if self.fault.is_some() {
            return;
        }
        let spec = self.active.as_ref().map(|a| a.spec);
        let why = format!("drive fault: {}", d.text());
        self.drop_targets(&why);
        let trusted = !matches!(
            d.fault,
            DriveFault::EncoderFreeze | DriveFault::EncoderJump | DriveFault::EncoderLoss
        );
        self.begin_brake(SetpointStatus::Faulted, spec, trusted, d.at_ns);
        self.drive_news.push(DriveNews {
            answers: None,
            note: None,
            state: DriveState::Fault,
            detected: Some(d.clone()),
            at_ns: d.at_ns,
        });
        self.faults_seen.push(d.clone());
        self.fault = Some(d);
    }

    /// START_UP (`Enable`, navigation command `seq`): the drives on, and a
    /// latched fault cleared, if the drives answer; either way the answer is
    /// a drive event. The setpoint returned, if any, holds where the motors
    /// are.
    pub fn start_up(&mut self, seq: u64, now_ns: u64) -> Option<Command> {
        let answer = if self.drives_read() {
            self.monitor.answer(now_ns)
        } else if self.encoders_expected() {
            // Drives that have not reported yet (a START_UP as the run
            // begins): answered with their first reading, or not ready if
            // none comes in time (`answer_start_up_when_read`).
            self.start_up_pending = Some((seq, now_ns));
            return None;
        } else {
            // No encoder at all (a tracking-only robot): there is nothing
            // that could say the drives are not ready.
            Ok(())
        };
        match answer {
            Err(d) => {
                self.drive_news.push(DriveNews {
                    answers: Some(seq),
                    note: None,
                    state: DriveState::NotReady,
                    detected: Some(d),
                    at_ns: now_ns,
                });
                None
            }
            Ok(()) if self.self_test_applies() => self.begin_self_test(seq, now_ns),
            Ok(()) => self.answered_ready(seq, now_ns),
        }
    }

    /// Whether encoder readings are to come: an encoder publisher, and a
    /// law that reads them.
    fn encoders_expected(&self) -> bool {
        !self.no_encoder_publisher && self.options.mode != super::ServoMode::Tracking
    }

    /// Whether the drives have been read enough to answer a START_UP: a
    /// reading at all, and where encoders are expected a whole one (every
    /// joint), which START_UP's self-test steps from. Until 2026-12-24 a
    /// START_UP after only readings the history refused (one lacking a
    /// joint, say, as a ros2_control driver's first may) was answered ready
    /// with the self-test skipped, and a frozen encoder went unfound.
    fn drives_read(&self) -> bool {
        self.monitor.has_readings()
            && (self.history.newest().is_some() || !self.encoders_expected())
    }

    /// START_UP `seq` answered ready at `now_ns`: the drives on and a fault
    /// cleared, holding where the motors are if either was not so.
    pub(super) fn answered_ready(&mut self, seq: u64, now_ns: u64) -> Option<Command> {
        self.drive_news.push(DriveNews {
            answers: Some(seq),
            note: None,
            state: DriveState::Ready,
            detected: None,
            at_ns: now_ns,
        });
        let was_off = std::mem::take(&mut self.drives_off);
        let was_faulted = self.fault.take().is_some();
        // The drive host clears its latch and starts its timed checks
        // again when the `drives_on` sent here reaches it.
        self.brake = None;
        (was_off || was_faulted)
            .then(|| self.hold_where_the_motors_are(SetpointStatus::DrivesOn, None))
            .flatten()
    }

    /// A START_UP that waits for the drives' first reading: answered once
    /// one has come, or not ready once `encoder_loss_ms` has passed without.
    pub(super) fn answer_start_up_when_read(&mut self, now_ns: u64) -> Option<Command> {
        let (seq, asked_ns) = self.start_up_pending?;
        let waited_ms = now_ns.saturating_sub(asked_ns) as f64 / 1e6;
        if self.drives_read() {
            self.start_up_pending = None;
            return self.start_up(seq, now_ns);
        }
        if waited_ms > self.options.faults.encoder_loss_ms {
            self.start_up_pending = None;
            self.drive_news.push(DriveNews {
                answers: Some(seq),
                note: None,
                state: DriveState::NotReady,
                detected: Some(Detected {
                    fault: DriveFault::EncoderLoss,
                    joint: None,
                    at_ns: now_ns,
                    detail: format!("no reading from the drives in {waited_ms:.0} ms"),
                }),
                at_ns: now_ns,
            });
        }
        None
    }

    /// Where the motors were at their newest reading and how fast they
    /// moved then (per s): a least-squares parabola through each joint's
    /// readings of the [`SPEED_SPAN_NS`] before it, read at that reading
    /// (its curve follows a motor that is braking or speeding up, and
    /// averages the readings' resolution away). Never carried forward to
    /// now: a reading's stopping point (`x + v²/2a`) only moves on while the
    /// motor brakes no harder than the servo's limit, so the newest one is
    /// never past where the motor can stop later, and the last command
    /// bounds it from the other side ([`Controller::rest_point`]). Carried
    /// forward by the readings' age, a parabola fitted before a gap sent a
    /// STOP up to 40 mm on, its braking distance nil (a replay of a
    /// controller 50 ms late, `integration_tests::stops`).
    ///
    /// Readings that do not cover the span's older half (after a gap in
    /// them, or a late driver's burst of readings of one moment), are too
    /// sparse for a curve: the speed is then the mean since the newest
    /// reading at least half a span older, at most [`MAX_SPEED_SPAN_NS`]
    /// back. `None` with fewer than four readings, or no reading that old.
    fn motors_at_newest(&self) -> Option<([f64; 3], [f64; 3])> {
        let newest = *self.history.newest()?;
        let half_ns = SPEED_SPAN_NS / 2;
        let from = newest.acquired_ns.saturating_sub(SPEED_SPAN_NS);
        let covered = self
            .history
            .since(from)
            .next()
            .is_some_and(|first| first.acquired_ns + half_ns <= newest.acquired_ns);
        if !covered {
            let before = newest.acquired_ns.saturating_sub(half_ns);
            let earlier = *self
                .history
                .newest_at_or_before(before)
                .filter(|r| newest.acquired_ns - r.acquired_ns <= MAX_SPEED_SPAN_NS)?;
            let dt_s = (newest.acquired_ns - earlier.acquired_ns) as f64 / NS_PER_S;
            let speed = std::array::from_fn(|j| (newest.joints[j] - earlier.joints[j]) / dt_s);
            return Some((newest.joints, speed));
        }
        // Time in s relative to the newest reading, so the fit's constant
        // and linear terms are the position and speed then.
        let mut sums = [0.0f64; 5];
        let mut rhs = [[0.0f64; 3]; 3];
        let mut n = 0;
        for r in self.history.since(from) {
            let x = (r.acquired_ns as f64 - newest.acquired_ns as f64) / NS_PER_S;
            let powers = [1.0, x, x * x, x * x * x, x * x * x * x];
            for (k, p) in powers.iter().enumerate() {
                sums[k] += p;
            }
            for (j, rhs_j) in rhs.iter_mut().enumerate() {
                for (k, p) in powers.iter().take(3).enumerate() {
                    rhs_j[k] += p * r.joints[j];
                }
            }
            n += 1;
        }
        if n < FIT_READINGS {
            return None;
        }
        let s = sums;
        let normal = nalgebra::Matrix3::new(s[0], s[1], s[2], s[1], s[2], s[3], s[2], s[3], s[4]);
        let inverse = normal.try_inverse()?;
        // The mean speed over the span's later half: behind a motor that
        // speeds up, where the parabola's end runs ahead of it.
        let half = self.history.at(newest.acquired_ns - half_ns).ok()?;
        let half_s = half_ns as f64 / NS_PER_S;
        let mut at = [0.0; 3];
        let mut speed = [0.0; 3];
        for j in 0..3 {
            let c = inverse * nalgebra::Vector3::from(rhs[j]);
            at[j] = c[0];
            let mean = (newest.joints[j] - half[j]) / half_s;
            // The slower of the two: a speed taken too low stops at the
            // last command, one too high would send the motor past where
            // it can stop.
            speed[j] = if c[1] * mean <= 0.0 {
                0.0
            } else if c[1].abs() < mean.abs() {
                c[1]
            } else {
                mean
            };
        }
        Some((at, speed))
    }

    /// Where each motor comes to rest: never short of the last command on
    /// the way from the motor to it (the motor does not pass its command,
    /// so it never comes back), and further where its
    /// speed (from the encoders' newest reading if `trusted`, else from the
    /// last command's own motion) needs more room to stop at the servo's
    /// limit, `v² / 2a` past it. No faster than the command: a motor faster
    /// than its command is slowing to it. Trusted encoders whose readings
    /// are too sparse to tell a speed (a long gap) add no room: the hold is
    /// the last command, which the motor may be braking to already.
    fn rest_point(&self, trusted: bool, now_ns: u64) -> Option<[f64; 3]> {
        let cfg = self.config;
        let decel = [
            cfg.max_decel_mm_s2,
            cfg.max_decel_deg_s2.to_radians(),
            cfg.max_decel_mm_s2,
        ];
        let command = self.command.map(|c| c.to_array());
        let from_encoders = trusted.then(|| self.motors_at_newest()).flatten();
        let (at, mut speed) = match (from_encoders, command) {
            (Some(m), _) => m,
            (None, Some(c)) if trusted => (c, [0.0; 3]),
            (None, Some(c)) => (c, self.command_speed),
            (None, None) => return None,
        };
        // A motor faster than its command is slowing to it (a first-order
        // drive follows its command's speed a moment late): it stops as the
        // command would. A command not stepped for a while (the controller
        // woke late) is still, whatever its speed was.
        let command_speed = match self.last_step_ns {
            Some(t) if now_ns.saturating_sub(t) > COMMAND_STANDS_NS => [0.0; 3],
            _ => self.command_speed,
        };
        for (v, c) in speed.iter_mut().zip(command_speed) {
            // Its command still, or going its way more slowly: the motor is
            // slowing to it.
            if c * *v >= 0.0 && c.abs() < v.abs() {
                *v = c;
            }
            // A motor fed a staircase of setpoints speeds up at each and
            // slows between them; its speed read is good to a percent or
            // two. Taken that much low, the motor stops a little short
            // (at the last command, or braking up to 4 % harder than the
            // servo's limit), never past its braking distance.
            *v *= 1.0 - SPEED_RIPPLE;
        }
        let slow = [SLOW_MM_S, SLOW_MM_S.to_radians(), SLOW_MM_S];
        let mut goal = [0.0; 3];
        for j in 0..3 {
            let v = speed[j];
            // A motor too slow for its readings to tell its speed has no
            // room to stop to add: it goes to its command.
            let rest = if v.abs() < slow[j] {
                at[j]
            } else {
                at[j] + v * v.abs() / (2.0 * decel[j])
            };
            // The way it goes: toward its command, which it follows; with
            // none, or at it, its speed's.
            let d = match command {
                Some(c) if (c[j] - at[j]).abs() > f64::EPSILON * c[j].abs().max(1.0) => {
                    (c[j] - at[j]).signum()
                }
                _ => v.signum(),
            };
            goal[j] = match command {
                Some(c) if (rest - c[j]) * d <= 0.0 => c[j],
                _ => rest,
            };
        }
        Some(goal)
    }

    /// Where a new approach starts each motor from, given its newest
    /// `reading`: the last command, where the motor is still going to it
    /// (a first-order drive lags its command; a motion resumed the moment
    /// a STOP has ended its ramp finds the motor still settling there);
    /// the reading otherwise. Begun at a reading behind a moving motor, the
    /// first setpoint would bring the motor back (measured on a drive of
    /// 20 ms lag: 0.019 mm).
    pub(super) fn approach_from(&self, reading: [f64; 3]) -> [f64; 3] {
        let (Some(command), Some(speed)) =
            (self.command.map(|c| c.to_array()), self.reading_speed())
        else {
            return reading;
        };
        // However slowly: a motor settling onto its command at 1 mm/s
        // still passes a reading 5 ms old by 5 µm (measured beside two
        // other loops: 0.007 mm back with a 2 mm/s threshold here).
        std::array::from_fn(|j| {
            let going_there = speed[j] * (command[j] - reading[j]) > 0.0;
            if going_there { command[j] } else { reading[j] }
        })
    }

    /// The motors' speed by their readings: the fit's where it has enough
    /// of them, else the two newest (a driver read at 200 Hz has three in
    /// the fit's span); none without two within [`MAX_SPEED_SPAN_NS`].
    fn reading_speed(&self) -> Option<[f64; 3]> {
        if let Some((_, speed)) = self.motors_at_newest() {
            return Some(speed);
        }
        let newest = *self.history.newest()?;
        let earlier = *self
            .history
            .newest_at_or_before(newest.acquired_ns.checked_sub(1)?)
            .filter(|r| newest.acquired_ns - r.acquired_ns <= MAX_SPEED_SPAN_NS)?;
        let dt_s = (newest.acquired_ns - earlier.acquired_ns) as f64 / NS_PER_S;
        Some(std::array::from_fn(|j| {
            (newest.joints[j] - earlier.joints[j]) / dt_s
        }))
    }

    /// Starts braking to rest with setpoints of `status` naming `spec`;
    /// with the drives going off, the one setpoint is the rest point itself.
    pub(super) fn begin_brake(
        &mut self,
        status: SetpointStatus,
        spec: Option<TargetSpec>,
        trusted: bool,
        now_ns: u64,
    ) {
        let Some(goal) = self.rest_point(trusted, now_ns) else {
            return;
        };

        let spec = spec.unwrap_or(TargetSpec {
            id: 0,
            robot_mm: self.robot.tip(&Joints::from(goal)),
            scanner_mm: nalgebra::Point3::origin(),
        });
        self.brake = Some(Brake { goal, status, spec });
    }

    /// The next setpoint of the ramp to rest, if one is under way; the ramp
    /// ends once at rest.
    pub(super) fn brake_step(&mut self, dt_ns: u64) -> Option<Command> {
        let b = self.brake?;
        let cfg = self.config;
        let per_joint = |mm: f64, deg: f64| [mm, deg.to_radians(), mm];
        let previous = self.command.map_or(b.goal, |c| c.to_array());
        // The goal is never short of the command on the motor's way
        // (`rest_point`): the ramp goes on from the command, never back.
        let next = slew(
            previous,
            b.goal,
            per_joint(cfg.max_speed_mm_s, cfg.max_speed_deg_s),
            per_joint(cfg.max_decel_mm_s2, cfg.max_decel_deg_s2),
            dt_ns as f64 / NS_PER_S,
        );
        if (0..3).all(|j| (next[j] - b.goal[j]).abs() <= 1e-9) {
            self.brake = None;
        }
        let joints = Joints::from(next);
        if self.last_sent == Some((joints, b.status)) {
            return None;
        }
        self.command = Some(joints);
        self.last_sent = Some((joints, b.status));
        Some(Command {
            joints,
            status: b.status,
            target: b.spec,
            predicted_tip_error_mm: f64::NAN,
            predicted: joints,
        })
    }
}
