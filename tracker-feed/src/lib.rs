//! tracker-feed: where marker samples come from.
//!
//! The process publishes marker samples from the simulated robot and
//! scanner (the `simulator` crate, run by `sim`), from a recorded or
//! synthetic feed file, or from a live source. This library holds the
//! grouping of a live OpenIGTLink tracker's tool reports into marker frames
//! ([`igtl_frames`]), which is pure, and the feed's paced publishing
//! ([`service`]), written once against the transport seam for `replay` and
//! the benchmark: the one part that reads a clock. [`args`] is the `sim` and
//! `igtl` subcommands' flags, typed for the launcher that builds them.
//!
//! A process crate: it stands on the ground floor (`shared-types`, `formats`,
//! `transport`, `robot-model`, `drive-host`, `igtl`, `simulator`) and on no
//! other process crate.
#![deny(missing_docs)]

pub mod args;
pub mod igtl_frames;
pub mod service;
