//! tracker-feed: where marker samples come from.
//!
//! The process publishes marker samples from a simulated robot and scanner,
//! from a recorded or synthetic feed file, or from a live source. This library
//! holds the parts that are pure: the synthetic robot and the recordings made
//! with it ([`synthetic`]), the simulated plant closed through the
//! setpoints ([`plant`]) with its scanner's rate and latency ([`timing`])
//! and its own score of how truly each target was reached ([`score`]), the
//! stepping recording a temporal calibration is made from ([`temporal`]), and
//! the grouping of a live OpenIGTLink tracker's
//! tool reports into marker frames ([`igtl_frames`]). Randomness always comes in as an `Rng` argument, so
//! a seed reproduces a recording and nothing there reads a clock or a global.
//! The one part that does is [`service`]: the feed's paced publishing,
//! written once against the transport seam for `replay` and the benchmark.
//!
//! A process crate: it stands on the ground floor (`shared-types`, `formats`,
//! `transport`, `robot-model`, `igtl`) and on no other process crate.
//!
//! The key decision is that the simulated robot is built from the same robot
//! model the controller uses (`robot-model`'s forward kinematics), and the
//! tracker's faults are added on top of the true geometry. The truth is written
//! out in the calibration format, so an estimate can be compared with it by the
//! same reader.
#![deny(missing_docs)]

pub mod faults;
pub mod igtl_frames;
pub mod plant;
pub mod score;
pub mod service;
pub mod synthetic;
pub mod temporal;
pub mod timing;
pub mod tissue;
