//! The workflow's phases and which may follow which.

use std::fmt;

/// Which version of the ProstateBRP protocol the navigation speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
pub enum Dialect {
    /// The current 3D Slicer module (ProstateBRP's BRPRobot2021, robot code
    /// BRPRobotComm): TARGETING aligns, MOVE_TO_TARGET inserts.
    #[value(name = "2021")]
    #[serde(rename = "2021")]
    Brp2021,
    /// The protocol's acceptance test of June 2013: TARGETING does not move,
    /// MOVE_TO_TARGET aligns and inserts in one motion.
    #[value(name = "2013")]
    #[serde(rename = "2013")]
    Brp2013,
}

impl Dialect {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Dialect::Brp2021 => "2021",
            Dialect::Brp2013 => "2013",
        }
    }
}

/// A workphase. Each session starts in [`Phase::Undefined`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum Phase {
    /// No phase asked for yet.
    Undefined,
    /// Drives on, ready to work.
    StartUp,
    /// The navigation plans; the robot waits.
    Planning,
    /// The Z-frame registration is taken (TRANSFORM `CLB_…`).
    Calibration,
    /// Targets are taken (TRANSFORM `TGT_…`); in the 2021 dialect the robot
    /// aligns to each, needle retracted.
    Targeting,
    /// The needle goes to the target under the closed loop.
    MoveToTarget,
    /// The operator moves the robot by hand: it holds and commands nothing.
    Manual,
    /// Holding; goes back only to the phase it was stopped in.
    Stop,
    /// Holding with the drives off until a new START_UP.
    Emergency,
}

impl Phase {
    /// Every phase, in the protocol's order.
    pub const ALL: [Phase; 9] = [
        Phase::Undefined,
        Phase::StartUp,
        Phase::Planning,
        Phase::Calibration,
        Phase::Targeting,
        Phase::MoveToTarget,
        Phase::Manual,
        Phase::Stop,
        Phase::Emergency,
    ];

    /// The name on the wire.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Undefined => "UNDEFINED",
            Phase::StartUp => "START_UP",
            Phase::Planning => "PLANNING",
            Phase::Calibration => "CALIBRATION",
            Phase::Targeting => "TARGETING",
            Phase::MoveToTarget => "MOVE_TO_TARGET",
            Phase::Manual => "MANUAL",
            Phase::Stop => "STOP",
            Phase::Emergency => "EMERGENCY",
        }
    }

    /// The phase of a wire name (exact, as the protocol spells it).
    pub fn from_name(name: &str) -> Option<Phase> {
        Phase::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The phases the robot works in once started.
    fn is_working(self) -> bool {
        matches!(
            self,
            Phase::StartUp
                | Phase::Planning
                | Phase::Calibration
                | Phase::Targeting
                | Phase::MoveToTarget
                | Phase::Manual
        )
    }
}

impl fmt::Display for Phase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a transition is not allowed (the robot stays where it is).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Denied {
    /// UNDEFINED is where a session starts, never a phase to go to.
    #[error("{from} → UNDEFINED is not allowed: UNDEFINED cannot be requested")]
    ToUndefined {
        /// The phase the robot is in.
        from: Phase,
    },
    /// A session has to start the robot first.
    #[error("UNDEFINED → {to} is not allowed: START_UP first")]
    NotStarted {
        /// The phase asked for.
        to: Phase,
    },
    /// The drives are off until a new START_UP.
    #[error("EMERGENCY → {to} is not allowed: the drives are off until START_UP")]
    DrivesOff {
        /// The phase asked for.
        to: Phase,
    },
    /// From STOP only the phase it was stopped in.
    #[error(
        "STOP → {to} is not allowed: the robot was stopped in {stopped_in} and goes back only there"
    )]
    NotWhereStopped {
        /// The phase asked for.
        to: Phase,
        /// The phase the robot was stopped in.
        stopped_in: Phase,
    },
}

/// Whether `to` may follow `from`; `stopped_in` is the phase STOP was
/// entered from (only read when `from` is STOP).
///
/// STOP and EMERGENCY are allowed from anywhere. From UNDEFINED only
/// START_UP; from EMERGENCY only START_UP; from STOP only the phase it was
/// stopped in (START_UP if it was stopped before it started). Between the working phases (START_UP … MANUAL) every
/// transition is allowed: whether the robot can act on it (calibrated, a
/// target, aligned) is the phase's readiness, answered in its STATUS, not a
/// refusal of the phase.
pub fn transition(from: Phase, to: Phase, stopped_in: Phase) -> Result<(), Denied> {
    match (from, to) {
        (_, Phase::Undefined) => Err(Denied::ToUndefined { from }),
        (_, Phase::Stop | Phase::Emergency) => Ok(()),
        (Phase::Undefined, Phase::StartUp) => Ok(()),
        (Phase::Undefined, to) => Err(Denied::NotStarted { to }),
        (Phase::Emergency, Phase::StartUp) => Ok(()),
        (Phase::Emergency, to) => Err(Denied::DrivesOff { to }),
        (Phase::Stop, to) if to == stopped_in => Ok(()),
        // Stopped before it started: it may still start.
        (Phase::Stop, Phase::StartUp) if stopped_in == Phase::Undefined => Ok(()),
        (Phase::Stop, to) => Err(Denied::NotWhereStopped { to, stopped_in }),
        (from, to) if from.is_working() && to.is_working() => Ok(()),
        // Every pair is one of the above; kept total for the compiler.
        (_, to) => Err(Denied::NotStarted { to }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for p in Phase::ALL {
            assert_eq!(Phase::from_name(p.name()), Some(p));
        }
        assert_eq!(Phase::from_name("move_to_target"), None);
        assert_eq!(Phase::from_name(""), None);
    }

    /// The whole table, row by row: `from` down, `to` across in
    /// [`Phase::ALL`] order (U S P C T M Ma St E). `1` allowed, `.` denied.
    /// STOP's row is for a robot stopped in TARGETING.
    #[test]
    fn transition_table_whole() {
        const TABLE: [&str; 9] = [
            // U S P C T M Ma St E
            ". 1 . . . . . 1 1", // UNDEFINED
            ". 1 1 1 1 1 1 1 1", // START_UP
            ". 1 1 1 1 1 1 1 1", // PLANNING
            ". 1 1 1 1 1 1 1 1", // CALIBRATION
            ". 1 1 1 1 1 1 1 1", // TARGETING
            ". 1 1 1 1 1 1 1 1", // MOVE_TO_TARGET
            ". 1 1 1 1 1 1 1 1", // MANUAL
            ". . . . 1 . . 1 1", // STOP (stopped in TARGETING)
            ". 1 . . . . . 1 1", // EMERGENCY
        ];
        for (i, from) in Phase::ALL.into_iter().enumerate() {
            let row: Vec<&str> = TABLE[i].split(' ').collect();
            for (j, to) in Phase::ALL.into_iter().enumerate() {
                let allowed = transition(from, to, Phase::Targeting).is_ok();
                assert_eq!(allowed, row[j] == "1", "{from} → {to}");
            }
        }
    }

    #[test]
    fn stop_goes_back_only_where_it_was_stopped() {
        for stopped_in in Phase::ALL {
            for to in Phase::ALL {
                let ok = transition(Phase::Stop, to, stopped_in).is_ok();
                let expected = to != Phase::Undefined
                    && (to == stopped_in
                        || matches!(to, Phase::Stop | Phase::Emergency)
                        || (stopped_in == Phase::Undefined && to == Phase::StartUp));
                assert_eq!(ok, expected, "stopped in {stopped_in}, asked {to}");
            }
        }
    }

    #[test]
    fn denials_name_the_transition() {
        assert_eq!(
            transition(Phase::Stop, Phase::Planning, Phase::MoveToTarget)
                .unwrap_err()
                .to_string(),
            "STOP → PLANNING is not allowed: the robot was stopped in MOVE_TO_TARGET and goes back only there"
        );
        assert_eq!(
            transition(Phase::Emergency, Phase::Targeting, Phase::Undefined)
                .unwrap_err()
                .to_string(),
            "EMERGENCY → TARGETING is not allowed: the drives are off until START_UP"
        );
        assert_eq!(
            transition(Phase::Undefined, Phase::Calibration, Phase::Undefined)
                .unwrap_err()
                .to_string(),
            "UNDEFINED → CALIBRATION is not allowed: START_UP first"
        );
    }
}
