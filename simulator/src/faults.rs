//! Drive faults injected into the simulated plant (`tracker-feed sim
//! --fault KIND[:JOINT][@SECONDS]`, design §9): what a real robot's drives
//! do when they fail, so the controller's detection is tested against them.
//!
//! A fault without a time is there from the start. A fault with a time is
//! armed then and strikes at the first moment from then that its joint's
//! motor moves (any joint's, without a joint): faults are injected
//! mid-motion, where they matter, whatever the run's timing. Pure: the
//! plant passes its own time and motor speeds.

use shared_types::wire::{DriveFault, JOINT_NAMES, JointState};

/// A motor slower than this is not moving, for translation and insertion
/// (mm/s) and for rotation (°/s).
pub const MOVING_PER_S: f64 = 1.0;

/// One fault to inject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    /// What fails.
    pub kind: DriveFault,
    /// Which joint (0 translation, 1 rotation, 2 insertion); every joint
    /// when none is given.
    pub joint: Option<usize>,
    /// When it is armed (s after the plant starts); from the start when none.
    pub at_s: Option<f64>,
    /// How long it lasts once struck (s); for good when none (a fault
    /// repaired, a joint moved off its limit switch by hand).
    pub lasts_s: Option<f64>,
}

/// Why a `--fault` value was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FaultSpecError {
    /// Not one of the kinds.
    #[error(
        "unknown fault kind {0:?}: one of not-ready, stall, encoder-freeze, encoder-loss, encoder-jump, limit"
    )]
    Kind(String),
    /// Not one of the joints.
    #[error("unknown joint {0:?}: one of translation, rotation, insertion")]
    Joint(String),
    /// Not a time.
    #[error("{0:?} is not a time in seconds ≥ 0")]
    Time(String),
}

impl std::str::FromStr for FaultSpec {
    type Err = FaultSpecError;

    /// `KIND[:JOINT][@SECONDS[+LASTS]]`, e.g. `stall:insertion@2.5` or
    /// `limit:insertion@0+3`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let seconds = |t: &str| -> Result<f64, FaultSpecError> {
            match t.parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
                _ => Err(FaultSpecError::Time(t.into())),
            }
        };
        let (head, at_s, lasts_s) = match s.split_once('@') {
            Some((head, when)) => match when.split_once('+') {
                Some((t, lasts)) => (head, Some(seconds(t)?), Some(seconds(lasts)?)),
                None => (head, Some(seconds(when)?), None),
            },
            None => (s, None, None),
        };
        let (kind, joint) = match head.split_once(':') {
            Some((kind, joint)) => (kind, Some(joint)),
            None => (head, None),
        };
        let kind = DriveFault::ALL
            .into_iter()
            // A restart is the driver's (a ros2_control driver's process),
            // not a fault the plant's drives can have.
            .find(|f| !matches!(f, DriveFault::None | DriveFault::Restarted) && f.name() == kind)
            .ok_or_else(|| FaultSpecError::Kind(kind.into()))?;
        let joint = joint
            .map(|j| {
                JOINT_NAMES
                    .iter()
                    .position(|n| *n == j)
                    .ok_or_else(|| FaultSpecError::Joint(j.into()))
            })
            .transpose()?;
        Ok(Self {
            kind,
            joint,
            at_s,
            lasts_s,
        })
    }
}

/// Written as the command line spells it (the launcher's `--fault`).
impl serde::Serialize for FaultSpec {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl std::fmt::Display for FaultSpec {
    /// As the command line spells it: `KIND[:JOINT][@SECONDS]`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.kind.name())?;
        if let Some(j) = self.joint {
            write!(f, ":{}", JOINT_NAMES[j])?;
        }
        if let Some(t) = self.at_s {
            write!(f, "@{t}")?;
        }
        if let Some(l) = self.lasts_s {
            write!(f, "+{l}")?;
        }
        Ok(())
    }
}

impl FaultSpec {
    fn hits(&self, j: usize) -> bool {
        self.joint.is_none_or(|k| k == j)
    }
}

/// A fault that struck, for the run's truth.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Struck {
    /// What failed (its command-line name).
    pub kind: &'static str,
    /// The joint (its name), or every joint.
    pub joint: Option<&'static str>,
    /// When it was armed (s after the plant started).
    pub armed_s: Option<f64>,
    /// When it struck (s after the plant started).
    pub struck_s: f64,
    /// When it ended (s after the plant started), for one that lasts a while.
    pub ended_s: Option<f64>,
    /// The motor's speed as it struck (mm/s or °/s; the fastest joint's
    /// without a joint).
    pub motor_speed: f64,
}

impl Struck {
    /// The fault as the feed's figures carry it.
    pub fn figures(&self) -> shared_types::figures::StruckFault {
        shared_types::figures::StruckFault {
            kind: self.kind.to_string(),
            joint: self.joint.map(str::to_string),
            armed_s: self.armed_s,
            struck_s: self.struck_s,
            ended_s: self.ended_s,
            motor_speed: self.motor_speed,
        }
    }
}

/// The faults of a run and what each has done so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Injector {
    faults: Vec<(FaultSpec, Option<Struck>)>,
    /// What a frozen reading stays at, by joint.
    frozen: [Option<f64>; 3],
    /// The plant's time (s), as of the last step.
    elapsed_s: f64,
}

/// What the encoders send, faults applied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Translation (mm), rotation (rad), insertion (mm).
    pub joints: [f64; 3],
    /// Which joints were read.
    pub known: [bool; 3],
    /// [`JointState::drive_flags`], [`JointState::DRIVEN`] included.
    pub flags: u32,
    /// Nothing at all is sent (the encoders are lost).
    pub silent: bool,
}

impl Injector {
    /// The faults to inject.
    pub fn new(faults: &[FaultSpec]) -> Self {
        Self {
            faults: faults.iter().map(|f| (*f, None)).collect(),
            frozen: [None; 3],
            elapsed_s: 0.0,
        }
    }

    /// Whether fault `f`, struck as `s` says, is in force now.
    fn in_force(f: &FaultSpec, s: &Option<Struck>) -> bool {
        s.is_some_and(|s| s.ended_s.is_none()) && f.kind != DriveFault::None
    }

    fn active(&self, kind: DriveFault, j: usize) -> bool {
        self.faults
            .iter()
            .any(|(f, s)| Self::in_force(f, s) && f.kind == kind && f.hits(j))
    }

    /// Whether joint `j`'s encoder reads offset by a jump now.
    pub fn jumped(&self, j: usize) -> bool {
        self.active(DriveFault::EncoderJump, j)
    }

    /// Whether motor `j` has stopped following its command: stalled, at a
    /// tripped limit, or its drive not ready.
    pub fn holds_motor(&self, j: usize) -> bool {
        [DriveFault::Stall, DriveFault::Limit, DriveFault::NotReady]
            .into_iter()
            .any(|k| self.active(k, j))
    }

    /// The plant's time is `elapsed_s`; its motors move at `speed` (mm/s,
    /// °/s, mm/s) and read `encoders`: strikes the armed faults due.
    pub fn step(&mut self, elapsed_s: f64, speed: [f64; 3], encoders: [f64; 3]) {
        self.elapsed_s = elapsed_s;
        for (f, struck) in &mut self.faults {
            if let Some(s) = struck.as_mut() {
                // One that lasts a while ends (a frozen reading thaws).
                if let (None, Some(lasts)) = (s.ended_s, f.lasts_s) {
                    if elapsed_s >= s.struck_s + lasts {
                        s.ended_s = Some(elapsed_s);
                        if f.kind == DriveFault::EncoderFreeze {
                            for j in (0..3).filter(|j| f.hits(*j)) {
                                self.frozen[j] = None;
                            }
                        }
                    }
                }
                continue;
            }
            let moving = |j: usize| f.hits(j) && speed[j].abs() > MOVING_PER_S;
            let due = match f.at_s {
                None => true,
                Some(t) => elapsed_s >= t && (0..3).any(moving),
            };
            if !due {
                continue;
            }
            let motor_speed = (0..3)
                .filter(|j| f.hits(*j))
                .map(|j| speed[j].abs())
                .fold(0.0, f64::max);
            *struck = Some(Struck {
                kind: f.kind.name(),
                joint: f.joint.map(|j| JOINT_NAMES[j]),
                armed_s: f.at_s,
                struck_s: elapsed_s,
                ended_s: None,
                motor_speed,
            });
            if f.kind == DriveFault::EncoderFreeze {
                for j in (0..3).filter(|j| f.hits(*j)) {
                    self.frozen[j].get_or_insert(encoders[j]);
                }
            }
        }
    }

    /// What the encoders send of `encoders` (the motors as read), with the
    /// faults that struck applied.
    pub fn read(&self, encoders: [f64; 3], jump: [f64; 3]) -> Reading {
        let mut r = Reading {
            joints: encoders,
            known: [true; 3],
            flags: JointState::DRIVEN,
            silent: false,
        };
        for (j, step) in jump.iter().enumerate() {
            if let Some(v) = self.frozen[j] {
                r.joints[j] = v;
                r.flags |= JointState::repeated_flag(j);
            }
            if self.active(DriveFault::EncoderJump, j) {
                r.joints[j] += step;
            }
            if self.active(DriveFault::NotReady, j) {
                r.flags |= JointState::not_ready_flag(j);
            }
            if self.active(DriveFault::Limit, j) {
                r.flags |= JointState::limit_flag(j);
            }
        }
        for (f, s) in &self.faults {
            if Self::in_force(f, s) && f.kind == DriveFault::EncoderLoss {
                match f.joint {
                    Some(j) => r.known[j] = false,
                    None => r.silent = true,
                }
            }
        }
        r
    }

    /// The faults that struck, in order of the command line.
    pub fn struck(&self) -> Vec<Struck> {
        self.faults.iter().filter_map(|(_, s)| *s).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_are_named() {
        let f: FaultSpec = "stall:insertion@2.5".parse().unwrap();
        assert_eq!(
            f,
            FaultSpec {
                kind: DriveFault::Stall,
                joint: Some(2),
                at_s: Some(2.5),
                lasts_s: None,
            }
        );
        let f: FaultSpec = "limit:insertion@0+3".parse().unwrap();
        assert_eq!((f.at_s, f.lasts_s), (Some(0.0), Some(3.0)));
        assert_eq!(
            "limit@1+x".parse::<FaultSpec>().unwrap_err(),
            FaultSpecError::Time("x".into())
        );
        let f: FaultSpec = "not-ready".parse().unwrap();
        assert_eq!(
            (f.kind, f.joint, f.at_s),
            (DriveFault::NotReady, None, None)
        );
        assert_eq!(
            "stal".parse::<FaultSpec>().unwrap_err(),
            FaultSpecError::Kind("stal".into())
        );
        assert_eq!(
            "limit:elbow".parse::<FaultSpec>().unwrap_err(),
            FaultSpecError::Joint("elbow".into())
        );
        assert_eq!(
            "limit@-1".parse::<FaultSpec>().unwrap_err(),
            FaultSpecError::Time("-1".into())
        );
        assert!("none".parse::<FaultSpec>().is_err());
        for text in [
            "stall:insertion@2.5",
            "not-ready",
            "limit:rotation",
            "encoder-jump@0",
        ] {
            assert_eq!(text.parse::<FaultSpec>().unwrap().to_string(), text);
        }
    }

    #[test]
    fn a_timed_fault_waits_for_its_joint_to_move() {
        let mut inj = Injector::new(&["encoder-freeze:rotation@1".parse().unwrap()]);
        inj.step(0.5, [0.0, 50.0, 0.0], [0.0, 0.1, 0.0]);
        assert!(inj.struck().is_empty(), "not armed yet");
        inj.step(1.2, [30.0, 0.0, 0.0], [0.0, 0.1, 0.0]);
        assert!(inj.struck().is_empty(), "armed, but its joint is still");
        inj.step(1.3, [0.0, 20.0, 0.0], [0.0, 0.2, 0.0]);
        let s = inj.struck();
        assert_eq!(s.len(), 1);
        assert_eq!(
            (s[0].kind, s[0].joint, s[0].struck_s),
            ("encoder-freeze", Some("rotation"), 1.3)
        );
        let r = inj.read([1.0, 0.5, 40.0], [0.0; 3]);
        assert_eq!(r.joints, [1.0, 0.2, 40.0], "rotation stays where it froze");
        assert!(r.flags & JointState::repeated_flag(1) != 0);
        assert!(r.flags & JointState::DRIVEN != 0);
    }

    #[test]
    fn a_fault_that_lasts_a_while_ends_and_its_reading_thaws() {
        let mut inj = Injector::new(&["encoder-freeze:insertion@0+1".parse().unwrap()]);
        inj.step(0.1, [0.0, 0.0, 50.0], [0.0, 0.0, 40.0]);
        assert_eq!(
            inj.read([0.0, 0.0, 45.0], [0.0; 3]).joints[2],
            40.0,
            "frozen"
        );
        inj.step(1.2, [0.0, 0.0, 50.0], [0.0, 0.0, 60.0]);
        let r = inj.read([0.0, 0.0, 60.0], [0.0; 3]);
        assert_eq!(r.joints[2], 60.0, "thawed");
        assert_eq!(r.flags & JointState::repeated_flag(2), 0);
        assert_eq!(inj.struck()[0].ended_s, Some(1.2));
    }

    #[test]
    fn each_kind_shows_as_a_drive_would_show_it() {
        let mut inj = Injector::new(&[
            "not-ready:translation".parse().unwrap(),
            "limit:insertion".parse().unwrap(),
            "encoder-jump:rotation".parse().unwrap(),
            "encoder-loss:insertion".parse().unwrap(),
        ]);
        inj.step(0.0, [0.0; 3], [0.0; 3]);
        assert!(inj.holds_motor(0) && inj.holds_motor(2) && !inj.holds_motor(1));
        let r = inj.read([1.0, 0.1, 40.0], [5.0, 0.05, 5.0]);
        assert_eq!(r.joints[1], 0.1 + 0.05);
        assert_eq!(r.known, [true, true, false]);
        assert!(!r.silent);
        assert!(r.flags & JointState::not_ready_flag(0) != 0);
        assert!(r.flags & JointState::limit_flag(2) != 0);
        let mut lost = Injector::new(&["encoder-loss".parse().unwrap()]);
        lost.step(0.0, [0.0; 3], [0.0; 3]);
        assert!(lost.read([0.0; 3], [0.0; 3]).silent);
    }
}
