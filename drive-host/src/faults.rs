//! Drive faults, detected from what the drives report (design §9).
//!
//! Each check is a bound a healthy drive never passes (`[faults]`):
//! - a drive that reports itself not ready, or a tripped limit switch;
//! - a reading further than `following_error` from its setpoint for
//!   `following_time`: the motor does not follow (a stall);
//! - a reading that repeats its sensor's last sample while a motion is
//!   commanded, for `freeze`: the encoder is frozen;
//! - no reading of a joint for `encoder_loss` while the others go on being
//!   read: that encoder is lost (a stream that stops altogether is its
//!   publisher gone, which holds and is restarted);
//! - a reading that moved further between two readings than its motor can
//!   (a first-order drive never passes its command) by `jump`.
//!
//! The motion checks apply only to drives that take this run's setpoints
//! ([`JointState::driven`]); a recording follows none. Pure: the caller
//! passes the readings, the command in force and the time. They judge at
//! the drives alone ([`crate::readings::ReadingWatch`], on each backend's
//! reading loop); a reader above (the controller) only takes a reading's
//! facts ([`FaultMonitor::see`]) to answer a START_UP.

use robot_model::{FaultsConfig, ServoConfig};
use shared_types::wire::{DriveFault, FaultMark, JOINT_NAMES, JointState};

const NS_PER_MS: f64 = 1e6;

/// A fault, as detected.
#[derive(Debug, Clone, PartialEq)]
pub struct Detected {
    /// What.
    pub fault: DriveFault,
    /// Which joint.
    pub joint: Option<usize>,
    /// When it was detected (ns).
    pub at_ns: u64,
    /// What was seen, in the drive's units.
    pub detail: String,
}

impl Detected {
    /// The fault a reading's mark names, with the detail its rule writes.
    pub fn of(mark: FaultMark) -> Self {
        let [a, b] = mark.seen;
        let j = mark.joint.unwrap_or(0);
        let detail = match mark.fault {
            DriveFault::None => "none".into(),
            DriveFault::Restarted => {
                "the drives' driver restarted: nothing moves until a START_UP".into()
            }
            DriveFault::Limit => "its limit switch tripped".into(),
            DriveFault::NotReady => "the drive reports itself not ready".into(),
            DriveFault::EncoderJump => format!(
                "the reading moved {} between two readings, {} from its setpoint",
                shown(j, a),
                shown(j, b)
            ),
            DriveFault::EncoderLoss => format!("no reading for {a:.0} ms"),
            DriveFault::EncoderFreeze => {
                format!("the reading has not changed for {a:.0} ms while commanded to move")
            }
            DriveFault::Stall => format!("{} from its setpoint for {b:.0} ms", shown(j, a)),
        };
        Self {
            fault: mark.fault,
            joint: mark.joint,
            at_ns: mark.at_ns,
            detail,
        }
    }

    /// `<joint>: <kind>: <detail>`, as STATUS texts carry it.
    pub fn text(&self) -> String {
        let joint = self.joint.map_or("drives", |j| JOINT_NAMES[j]);
        format!("{joint}: {}: {}", self.fault.name(), self.detail)
    }
}

/// The bounds, in the controller's units (mm, rad, mm; ns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultBounds {
    motion: bool,
    following: [f64; 3],
    following_ns: u64,
    freeze_ns: u64,
    loss_ns: u64,
    jump: [f64; 3],
    still: [f64; 3],
}

impl FaultBounds {
    /// The bounds of `[faults]`, with `[servo]`'s stillness for "a motion
    /// is commanded".
    pub fn new(f: &FaultsConfig, s: &ServoConfig) -> Self {
        let ns = |ms: f64| (ms * NS_PER_MS) as u64;
        Self {
            motion: f.detect_motion_faults,
            following: [
                f.following_error_mm,
                f.following_error_deg.to_radians(),
                f.following_error_mm,
            ],
            following_ns: ns(f.following_time_ms),
            freeze_ns: ns(f.freeze_ms),
            loss_ns: ns(f.encoder_loss_ms),
            jump: [f.jump_mm, f.jump_deg.to_radians(), f.jump_mm],
            still: [s.still_mm, s.still_deg.to_radians(), s.still_mm],
        }
    }
}

/// Units of joint `j`'s values in texts.
pub fn shown(j: usize, v: f64) -> String {
    if j == 1 {
        format!("{:.2}°", v.to_degrees())
    } else {
        format!("{v:.2} mm")
    }
}

/// The checks' memory between readings.
#[derive(Debug, Clone)]
pub struct FaultMonitor {
    bounds: FaultBounds,
    driven: bool,
    /// The last reading of each joint: when, and what.
    last: [Option<(u64, f64)>; 3],
    /// The command in force when each joint was last read.
    command_then: Option<[f64; 3]>,
    following_since: [Option<u64>; 3],
    repeated_since: [Option<u64>; 3],
    /// The newest reading's drive flags.
    flags: u32,
    /// When the first reading came (the loss check starts there).
    first_ns: Option<u64>,
    /// When the newest reading of any joint came.
    newest_ns: Option<u64>,
    /// Whether the newest reading said the driver restarted.
    restarted: bool,
}

impl FaultMonitor {
    /// A monitor with `bounds` and no reading yet.
    pub fn new(bounds: FaultBounds) -> Self {
        Self {
            bounds,
            driven: false,
            last: [None; 3],
            command_then: None,
            following_since: [None; 3],
            repeated_since: [None; 3],
            flags: 0,
            first_ns: None,
            newest_ns: None,
            restarted: false,
        }
    }

    /// Forgets every reading: the encoders are a new robot's.
    pub fn forget(&mut self) {
        *self = Self::new(self.bounds);
    }

    /// Starts the timed checks afresh (a START_UP cleared a fault): what
    /// was seen before counts no more.
    pub fn rearm(&mut self) {
        self.following_since = [None; 3];
        self.repeated_since = [None; 3];
    }

    /// Whether any reading has come.
    pub fn has_readings(&self) -> bool {
        self.first_ns.is_some()
    }

    /// Whether the newest reading came from drives that follow this run's
    /// setpoints, with the motion rules on.
    pub fn is_driven(&self) -> bool {
        self.driven
    }

    /// Whether joint `j`'s reading repeats its sensor's last sample now.
    pub fn repeating(&self, j: usize) -> bool {
        self.repeated_since.get(j).is_some_and(Option::is_some)
    }

    /// A joint state, with the motor command in force (`None` without one,
    /// or under a law that does not command the motors), judged: the fault
    /// it shows, if any. Only the drive host's reading watch judges
    /// (crate-private, so that the rules run at the drives alone).
    pub(crate) fn reading(
        &mut self,
        s: &JointState,
        command: Option<[f64; 3]>,
        now_ns: u64,
    ) -> Option<FaultMark> {
        let driven = s.driven() && self.bounds.motion;
        // Once a restart: its flag stays until the START_UP reaches the
        // drive host, and must not trip again the fault that START_UP cleared.
        let rose = s.restarted() && !self.restarted;
        let b = self.bounds;
        let mut jumped = None;
        for j in (0..3).filter(|_| driven) {
            let Some(v) = s.joint(j).filter(|v| v.is_finite()) else {
                continue;
            };
            if let Some((_, before)) = self.last[j] {
                // A first-order drive moves toward its command and never
                // past it: a step beyond the gap it had to the command
                // in force then, or to the one sent since, is no motion.
                let gap = [self.command_then, command]
                    .into_iter()
                    .flatten()
                    .map(|c| (c[j] - before).abs())
                    .fold(0.0, f64::max);
                if (v - before).abs() > gap + b.jump[j] && jumped.is_none() {
                    jumped = Some(FaultMark {
                        fault: DriveFault::EncoderJump,
                        joint: Some(j),
                        at_ns: now_ns,
                        seen: [v - before, gap],
                    });
                }
            }
            let off = command.is_some_and(|c| (c[j] - v).abs() > b.following[j]);
            self.following_since[j] = if off {
                Some(self.following_since[j].unwrap_or(now_ns))
            } else {
                None
            };
        }
        self.see(s, now_ns);
        self.command_then = command;
        if rose {
            return Some(FaultMark {
                fault: DriveFault::Restarted,
                joint: None,
                at_ns: now_ns,
                seen: [0.0; 2],
            });
        }
        self.flagged(now_ns).or(jumped)
    }

    /// Takes a joint state's facts without judging it: whether the drives
    /// were read, and when each joint last was, their flags, which joints
    /// repeat their sensor's last sample. What a reader above the host
    /// needs to answer a START_UP ([`FaultMonitor::answer`]) and to name
    /// what its self-test finds ([`FaultMonitor::repeating`]).
    pub fn see(&mut self, s: &JointState, now_ns: u64) {
        self.driven = s.driven() && self.bounds.motion;
        self.flags = s.drive_flags;
        self.restarted = s.restarted();
        self.first_ns.get_or_insert(now_ns);
        self.newest_ns = Some(now_ns);
        for j in 0..3 {
            let Some(v) = s.joint(j).filter(|v| v.is_finite()) else {
                continue;
            };
            if self.driven {
                self.repeated_since[j] = if s.repeated(j) {
                    Some(self.repeated_since[j].unwrap_or(now_ns))
                } else {
                    None
                };
            }
            self.last[j] = Some((now_ns, v));
        }
    }

    /// A not-ready drive or a tripped limit in the newest reading.
    fn flagged(&self, now_ns: u64) -> Option<FaultMark> {
        (0..3).find_map(|j| {
            let s = JointState {
                drive_flags: self.flags,
                ..JointState::new(0, 0, [0.0; 3])
            };
            let fault = if s.limit_tripped(j) {
                DriveFault::Limit
            } else if s.not_ready(j) {
                DriveFault::NotReady
            } else {
                return None;
            };
            Some(FaultMark {
                fault,
                joint: Some(j),
                at_ns: now_ns,
                seen: [0.0; 2],
            })
        })
    }

    /// The checks that run on time: a lost encoder, a stall, a frozen
    /// reading while `command` (the motor command in force) asks for motion.
    pub(crate) fn check(&self, command: Option<[f64; 3]>, now_ns: u64) -> Option<FaultMark> {
        if !self.driven {
            return None;
        }
        let b = self.bounds;
        let ms = |since: u64| now_ns.saturating_sub(since) as f64 / NS_PER_MS;
        // A stream that stops altogether is its publisher gone (a feed or a
        // driver that died, which the launcher restarts): that holds
        // (`servo.encoder_stale_ms`) and a new publisher is a new robot. A
        // joint missing from readings that go on coming is its encoder lost.
        let stream_alive = self
            .newest_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= b.loss_ns);
        for j in (0..3).filter(|_| stream_alive) {
            let last_ns = self.last[j].map(|(t, _)| t).or(self.first_ns);
            if let Some(t) = last_ns.filter(|t| now_ns.saturating_sub(*t) > b.loss_ns) {
                return Some(FaultMark {
                    fault: DriveFault::EncoderLoss,
                    joint: Some(j),
                    at_ns: now_ns,
                    seen: [ms(t), 0.0],
                });
            }
        }
        for j in 0..3 {
            let Some((_, v)) = self.last[j] else { continue };
            let moving = command.is_some_and(|c| (c[j] - v).abs() > b.still[j]);
            if let Some(t) = self.repeated_since[j] {
                if moving && now_ns.saturating_sub(t) >= b.freeze_ns {
                    return Some(FaultMark {
                        fault: DriveFault::EncoderFreeze,
                        joint: Some(j),
                        at_ns: now_ns,
                        seen: [ms(t), 0.0],
                    });
                }
            }
            if let (Some(t), Some(c)) = (self.following_since[j], command) {
                // Off for the time, and still off now.
                let off = (c[j] - v).abs() > b.following[j];
                if off && now_ns.saturating_sub(t) >= b.following_ns {
                    return Some(FaultMark {
                        fault: DriveFault::Stall,
                        joint: Some(j),
                        at_ns: now_ns,
                        seen: [(c[j] - v).abs(), ms(t)],
                    });
                }
            }
        }
        None
    }

    /// Whether the drives answer (for a START_UP): a reading of every joint
    /// within the loss bound, and none of them not ready or at a limit.
    pub fn answer(&self, now_ns: u64) -> Result<(), Detected> {
        if let Some(mark) = self.flagged(now_ns) {
            return Err(Detected::of(mark));
        }
        for j in 0..3 {
            let fresh =
                self.last[j].is_some_and(|(t, _)| now_ns.saturating_sub(t) <= self.bounds.loss_ns);
            if !fresh {
                return Err(Detected {
                    fault: DriveFault::EncoderLoss,
                    joint: Some(j),
                    at_ns: now_ns,
                    detail: "no reading: the drive does not answer".into(),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn monitor() -> FaultMonitor {
        let faults = FaultsConfig {
            detect_motion_faults: true,
            ..FaultsConfig::default()
        };
        FaultMonitor::new(FaultBounds::new(&faults, &ServoConfig::default()))
    }

    fn state(joints: [f64; 3], flags: u32) -> JointState {
        JointState {
            drive_flags: flags | JointState::DRIVEN,
            ..JointState::new(0, 0, joints)
        }
    }

    #[test]
    fn a_drive_that_follows_trips_nothing() {
        let mut m = monitor();
        for t in 0..500u64 {
            let x = t as f64 * 0.2;
            let command = [x + 1.0, 0.0, 40.0];
            assert_eq!(
                m.reading(&state([x, 0.0, 40.0], 0), Some(command), t * MS),
                None
            );
            assert_eq!(m.check(Some(command), t * MS), None);
        }
        assert!(m.answer(500 * MS).is_ok());
    }

    #[test]
    fn a_stall_is_the_following_error_held_for_its_time() {
        let mut m = monitor();
        let mut found = None;
        for t in 0..300u64 {
            let command = [t as f64 * 0.2, 0.0, 40.0];
            m.reading(&state([5.0, 0.0, 40.0], 0), Some(command), t * MS);
            if let Some(d) = m.check(Some(command), t * MS) {
                found = Some(d);
                break;
            }
        }
        let d = Detected::of(found.expect("a stall"));
        assert_eq!((d.fault, d.joint), (DriveFault::Stall, Some(0)));
        // 2 mm off at 35 ms (7 mm commanded), then 100 ms.
        assert_eq!(d.at_ns, 136 * MS);
        assert_eq!(
            d.text(),
            "translation: stall: 22.20 mm from its setpoint for 100 ms"
        );
    }

    #[test]
    fn a_frozen_reading_trips_only_while_motion_is_commanded() {
        let mut m = monitor();
        let frozen = state([5.0, 0.0, 40.0], JointState::repeated_flag(0));
        for t in 0..100u64 {
            m.reading(&frozen, Some([5.0, 0.0, 40.0]), t * MS);
            assert_eq!(
                m.check(Some([5.0, 0.0, 40.0]), t * MS),
                None,
                "holding still"
            );
        }
        let d = m.check(Some([6.0, 0.0, 40.0]), 100 * MS).expect("frozen");
        assert_eq!((d.fault, d.joint), (DriveFault::EncoderFreeze, Some(0)));
    }

    #[test]
    fn a_jump_past_the_command_a_loss_and_the_flags_are_named() {
        let mut m = monitor();
        m.reading(&state([5.0, 0.1, 40.0], 0), Some([5.5, 0.1, 40.0]), 0);
        let d = m
            .reading(&state([5.0, 0.1, 45.0], 0), Some([5.5, 0.1, 40.0]), MS)
            .expect("jump");
        assert_eq!((d.fault, d.joint), (DriveFault::EncoderJump, Some(2)));
        // Within the gap to the command and the bound: no jump.
        assert_eq!(
            m.reading(&state([6.5, 0.1, 45.0], 0), Some([8.0, 0.1, 45.0]), 2 * MS),
            None
        );
        assert_eq!(
            m.check(None, 2 * MS + 251 * MS),
            None,
            "a stream that stops is its publisher gone: a hold, not a fault"
        );
        let mut partial = state([6.5, 0.1, 45.0], 0);
        partial.known_mask = 0b011;
        for t in 3..260 {
            m.reading(&partial, None, 250 * MS + t * MS);
        }
        let d = m.check(None, 250 * MS + 259 * MS).expect("loss");
        assert_eq!((d.fault, d.joint), (DriveFault::EncoderLoss, Some(2)));
        let d = m
            .reading(
                &state([6.5, 0.1, 45.0], JointState::limit_flag(1)),
                None,
                300 * MS,
            )
            .expect("limit");
        assert_eq!((d.fault, d.joint), (DriveFault::Limit, Some(1)));
        let e = m.answer(600 * MS).unwrap_err();
        assert_eq!(e.fault, DriveFault::Limit);
    }

    #[test]
    fn with_the_motion_rules_off_only_the_flags_count() {
        let faults = FaultsConfig {
            detect_motion_faults: false,
            ..FaultsConfig::default()
        };
        let mut m = FaultMonitor::new(FaultBounds::new(&faults, &ServoConfig::default()));
        for t in 0..300u64 {
            let command = [t as f64 * 0.2, 0.0, 40.0];
            m.reading(&state([5.0, 0.0, 40.0], 0), Some(command), t * MS);
            assert_eq!(m.check(Some(command), t * MS), None, "a stall, unjudged");
        }
        let d = m
            .reading(
                &state([5.0, 0.0, 40.0], JointState::limit_flag(0)),
                None,
                300 * MS,
            )
            .expect("the limit flag");
        assert_eq!(d.fault, DriveFault::Limit);
    }

    #[test]
    fn a_restarted_driver_trips_once_and_does_not_keep_the_drives_from_answering() {
        let mut m = monitor();
        let flags = JointState::DRIVEN | JointState::RESTARTED;
        let d = Detected::of(
            m.reading(&state([5.0, 0.0, 40.0], flags), None, 0)
                .expect("a restart"),
        );
        assert_eq!((d.fault, d.joint), (DriveFault::Restarted, None));
        assert!(d.text().starts_with("drives: restarted: "), "{}", d.text());
        // Flagged until the START_UP reaches the drives: not again, and the
        // START_UP is answered.
        assert_eq!(m.reading(&state([5.0, 0.0, 40.0], flags), None, 1), None);
        assert_eq!(m.answer(1), Ok(()));
        // Cleared, then a second restart trips anew.
        m.reading(&state([5.0, 0.0, 40.0], JointState::DRIVEN), None, 2);
        assert!(
            m.reading(&state([5.0, 0.0, 40.0], flags), None, 3)
                .is_some()
        );
    }

    #[test]
    fn a_recording_is_judged_by_its_flags_only() {
        let mut m = monitor();
        let recorded = JointState::new(0, 0, [5.0, 0.0, 40.0]);
        m.reading(&recorded, Some([50.0, 0.0, 40.0]), 0);
        assert_eq!(m.check(Some([50.0, 0.0, 40.0]), 10_000 * MS), None);
        let mut not_ready = recorded;
        not_ready.drive_flags = JointState::not_ready_flag(2);
        let d = m.reading(&not_ready, None, 10_001 * MS).expect("not ready");
        assert_eq!((d.fault, d.joint), (DriveFault::NotReady, Some(2)));
    }
}
