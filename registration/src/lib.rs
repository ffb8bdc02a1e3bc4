//! Registration: from tracked markers to the robot in scanner coordinates.
//!
//! Two jobs live here, both pure (no files, no clocks), and the loop of the
//! process that does the first, [`service`], which is not: it waits on a
//! transport (through the seam of `transport::link`) and stamps with the
//! clock. *Per sample*, the
//! markers give the marker frame M: [`marker_frame`] from three markers, or
//! [`fit_rigid`], the least-squares fit of the calibrated marker model to N ≥ 3
//! markers, whose RMS residual is the fiducial registration error (FRE).
//! [`PoseEstimator`] turns each sample into the robot's measured joints and
//! refuses, with a status, what the gates do not trust.
//! *Once*, [`calibrate`] finds the robot frame R in scanner coordinates,
//! and [`temporal::estimate_delay`] how late tracking is against the
//! encoders; [`motion`] plans the motions a real robot's calibration records.
//!
//! A process crate: it stands on the ground floor (`shared-types`, `formats`,
//! `transport`, `robot-model`) and on no other process crate.
//!
//! A calibration, in this crate's terms: the rotation axis is where the centres
//! of the circles traced by every marker during rotation sweeps lie; ẑ runs
//! along it toward positive translation. The needle line comes from tip
//! readings at several insertion depths at the home pose, oriented toward
//! deeper insertion. With n̂ the needle direction, ŷ = unit(n̂ × ẑ) and
//! x̂ = ŷ × ẑ, so that at home the needle leaves toward −x in the x–z plane; the
//! origin is the point of the axis nearest the needle line, and the exit angle
//! is acos(n̂ · ẑ). Transforms are named for what they map (`scanner_from_robot`
//! maps robot coordinates to scanner coordinates), as in `design.md` §1–§3.
//!
//! The key decision is robustness by rejection, not by weighting: every fit
//! (circles, axis, needle line) drops points beyond a multiple of the median
//! absolute deviation and refits, and the line fits start from a
//! least-median-of-squares pair, so one tip reading off by 6 mm among eight, or
//! 3% of marker readings replaced by spikes, leave the result where clean data
//! would put it. The points rejected are counted in the quality figures, never
//! hidden. [`CalibrationOptions::plain_least_squares`] turns rejection off, to
//! show what it is worth.
#![deny(missing_docs)]

pub mod args;
mod calibrate;
mod compare;
pub mod fit;
mod frame;
mod gate;
pub mod motion;
pub mod outputs;
mod pose;
pub mod service;
pub mod temporal;

pub use calibrate::{CalibrationError, CalibrationOptions, Input, calibrate};
pub use compare::CalibrationErrors;
pub use frame::{DEGENERATE_TOLERANCE_MM, FrameError, RigidFit, fit_rigid, marker_frame};
pub use gate::StreamGate;
pub use pose::{Estimate, Pose, PoseEstimator, Registrar, to_wire};
