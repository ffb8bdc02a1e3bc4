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
//! `robot-model` only. Its settings are its own ([`config::PlantConfig`],
//! the configuration's `[plant]`), read in the same pass as the rest of the
//! file by robot-model's one reader, which is generic over that section
//! ([`SimulatedConfig`]; docs/decisions/0162-the-plant-s-settings-the-simulator-s.md).
#![deny(missing_docs)]

pub mod config;
pub mod faults;
pub mod plant;
pub mod score;
pub mod synthetic;
pub mod temporal;
pub mod timing;
pub mod tissue;

pub use config::{PlantConfig, SimulatedConfig};
