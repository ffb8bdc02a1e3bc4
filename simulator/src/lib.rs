//! simulator: the simulated robot and scanner, as pure code.
//!
//! The simulated robot ([`synthetic`]) is built from the robot model the
//! controller uses (`robot-model`'s forward kinematics), and the tracker's
//! faults are added on top of the true geometry; its truth is written in the
//! calibration format, so an estimate is compared with it by the same
//! reader. The plant ([`plant`]) closes that robot through the setpoints:
//! the drives' errors, lags and injected faults ([`faults`]), the needle in
//! tissue ([`tissue`]), the scanner's rate and latency ([`timing`]), the
//! stepping recording a temporal calibration is made from ([`temporal`]),
//! and its own score of how truly each target was reached ([`score`]).
//!
//! Randomness always comes in as an `Rng` argument and time as an argument,
//! so a seed reproduces a run and nothing here reads a clock, a file or a
//! global. `tracker-feed sim` runs it as a process (its loop, its setpoints
//! through the drive host, its stats); the closed-loop tests, the servo sweep
//! and the calibration tests fly it in simulated time.
//!
//! On the ground floor: it stands on `shared-types`, `formats` and
//! `robot-model` only. Its settings (`[plant]`, `robot_model::PlantConfig`)
//! stay in the robot's configuration, which is read and checked whole by one
//! reader (docs/decisions/0155-the-simulator-a-crate-of-its-own.md).
#![deny(missing_docs)]

pub mod faults;
pub mod plant;
pub mod score;
pub mod synthetic;
pub mod temporal;
pub mod timing;
pub mod tissue;
