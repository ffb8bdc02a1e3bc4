//! The drive seam (docs/design.md, "The drive seam").
//!
//! Every robot's drives implement [`Drive`], in the shape of ros2_control's
//! `hardware_interface::SystemInterface`: switched on (`on_activate`) and
//! off (`on_deactivate`), and written a position command per joint
//! (`write`). The backends are the simulated plant (`tracker-feed sim`) and
//! a ros2_control driver over DDS (`ros-bridge --robot`); a serial or
//! EtherCAT drive would be a third, and nothing here would change.
//!
//! [`DriveHost`] is the one place the rules that keep the drives safe are
//! kept, for every backend alike:
//! - **the setpoints' order**: one not newer than the last is refused, a
//!   gap is counted lost, and a new commander (the controller restarted)
//!   starts its sequence again;
//! - **the drives-off latch**: EMERGENCY (a `DrivesOff` setpoint) switches
//!   the drives off where their motors are, and nothing moves them until a
//!   `DrivesOn`, which switches them on holding at its joints;
//! - **the command watchdog**: a motion that no setpoint follows within its
//!   bound is held where the motors are (the controller stopped or hung);
//! - **a driver that restarted** (a new process, which the backend tells
//!   from a pause) takes no setpoint until a `DrivesOn`, which the
//!   controller sends when a START_UP is answered; the readings say so
//!   meanwhile ([`JointState::RESTARTED`](shared_types::wire::JointState)),
//!   so the controller latches a fault and the navigation hears of it;
//! - of setpoints drained together only the newest is written: a position
//!   drive wants only where to be now;
//! - **a hold drops the motion the drives never took**: a hold (STOP, a
//!   fault's brake) drained with motion setpoints it overtook holds the
//!   drives at the last command they were given, and so does its ramp to
//!   rest after it. The controller set the hold at or past its own last
//!   command, which they never had, and a STOP should not carry out motion
//!   it arrived in time to cancel. Nor is its room to stop needed: the
//!   drives' commands had stopped, so their motors were already slowing to
//!   that last command, which a position drive does not pass (nothing
//!   comes back). The readings say so ([`ReadingMarks`]:
//!   [`JointState::HELD_SHORT`](shared_types::wire::JointState), the
//!   joints held and the hold's setpoint), and the controller takes them
//!   for its command: else it would judge the drives a stall, standing
//!   short of the command it believes they have.
//!
//! Every setpoint is written, superseded or refused with its reason, and
//! counted. **The transmissions** ([`transmissions::JointSpace`]) are
//! applied here too, joint to actuator on every command written, and (by
//! the reading watch) actuator to joint on every reading, so the controller
//! and the viewers see joints, never encoders.
//!
//! And on the reading side, **the fault rules** ([`faults`]) judge
//! every reading before the backend publishes it, against what the host
//! last wrote ([`readings::ReadingWatch`], told by the host's
//! [`ReadingMarks`]), and mark it with the fault latched until a
//! `DrivesOn`. Pure: the shell passes the time, and the backend does the I/O.

pub mod faults;
pub mod readings;
pub mod stops;
pub mod transmissions;

use shared_types::stats::{SequenceCheck, SequenceTracker};
use shared_types::wire::{JointSetpoint, JointState, SetpointStatus};
use transmissions::JointSpace;

/// A robot's drives, as the host drives them.
pub trait Drive {
    /// Why the hardware did not take a call.
    type Error: std::error::Error + Send + Sync + 'static;

    /// Switches the drives on (after EMERGENCY, at a `DrivesOn` setpoint).
    /// By default nothing to do: a drive with no power stage of its own to
    /// switch is on while it is held.
    fn activate(&mut self, now_ns: u64) -> Result<(), Self::Error> {
        let _ = now_ns;
        Ok(())
    }

    /// Switches the drives off: the motors stop where they are (not where
    /// the last command or a late reading says), and take no command. By
    /// default a hold where they are: the host writes nothing more until a
    /// `DrivesOn`.
    fn deactivate(&mut self, now_ns: u64) -> Result<(), Self::Error> {
        self.hold(now_ns)
    }

    /// Holds the motors where they are, the drives still on.
    fn hold(&mut self, now_ns: u64) -> Result<(), Self::Error>;

    /// Commands each joint's motor to a position (mm, rad, mm): the
    /// encoder reading the host wants, after the transmissions.
    fn write(&mut self, joints: [f64; 3], now_ns: u64) -> Result<(), Self::Error>;
}

/// What the host's rules are set to.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct HostConfig {
    /// A motion that no setpoint follows for this long is held (ns); none:
    /// no watchdog.
    pub command_watchdog_ns: Option<u64>,
    /// The drives' calibrated transmissions (none: the encoders are the
    /// joints).
    pub joint_space: JointSpace,
}

impl HostConfig {
    /// The host's rules as `faults` sets them, through `joint_space`.
    pub fn new(faults: &robot_model::FaultsConfig, joint_space: JointSpace) -> Self {
        Self {
            command_watchdog_ns: Some((faults.command_watchdog_ms * 1e6).round() as u64),
            joint_space,
        }
    }
}

pub use shared_types::figures::HostCounts;

/// What the host does to the drives that their readings must tell the
/// controller: a restarted driver awaiting its START_UP, and a hold short
/// of the controller's (since which setpoint, and where). Every backend's
/// readings are marked before the controller sees them; a copy, so a
/// backend that reads on another thread than it writes (the plant) can
/// carry it across.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ReadingMarks {
    restarted: bool,
    held_short: Option<(u64, [f64; 3])>,
    /// What the readings are judged against: the encoder positions last
    /// written, none once the drives held or went off where their motors
    /// were.
    pub(crate) command: Option<[f64; 3]>,
    /// How the readings are put in joint space once judged.
    pub(crate) joint_space: JointSpace,
    /// The command in force is a START_UP self-test's step.
    pub(crate) self_test: bool,
    /// The `drives_on` setpoints taken (each a START_UP answered ready).
    pub(crate) start_ups: u64,
}

impl ReadingMarks {
    /// The marks of drives through `joint_space`, last commanded to
    /// `joints` by a setpoint of `status`, with nothing else done to them:
    /// what a harness that drives a plant without a host (the closed-loop
    /// flights in simulated time) judges and converts its readings by.
    pub fn commanded(joint_space: JointSpace, joints: [f64; 3], status: SetpointStatus) -> Self {
        Self {
            command: Some(joint_space.actuator(joints)),
            self_test: status == SetpointStatus::SelfTest,
            joint_space,
            ..Self::default()
        }
    }

    /// The marks of drives through `joint_space` that no setpoint has
    /// reached yet: their first readings are in joint space too.
    pub fn through(joint_space: JointSpace) -> Self {
        Self {
            joint_space,
            ..Self::default()
        }
    }

    /// Marks `reading` with them.
    pub fn apply(&self, reading: &mut JointState) {
        if self.restarted {
            reading.drive_flags |= JointState::RESTARTED;
        }
        if let Some((seq, joints)) = self.held_short {
            reading.drive_flags |= JointState::HELD_SHORT;
            reading.held_seq = seq;
            reading.held_joints = joints;
        }
    }
}

/// The one keeper of the drives' safety rules, over any backend.
#[derive(Debug)]
pub struct DriveHost<D: Drive> {
    drive: D,
    config: HostConfig,
    seq: SequenceTracker,
    drives_off: bool,
    /// The driver restarted, and no START_UP has switched it on since.
    restarted: bool,
    /// When the motion in hand was written (ns): the watchdog's start.
    /// None once a setpoint to stand still was written, or it held.
    motion_since_ns: Option<u64>,
    /// The last joints written to the drives (before the transmissions);
    /// none before the first, and once they held or went off where their
    /// motors were.
    written: Option<[f64; 3]>,
    /// A brake that overtook motion the drives never took: its setpoint's
    /// seq and the last command they took, where it and its later
    /// setpoints (its ramp to rest) hold them, until a setpoint that is no
    /// brake.
    shortened: Option<(u64, [f64; 3])>,
    /// The status of the setpoint last written.
    written_status: Option<SetpointStatus>,
    /// The `drives_on` setpoints taken.
    start_ups: u64,
    counts: HostCounts,
}

/// A status the controller streams while it moves the motors toward a
/// target: one that no setpoint follows has lost its controller.
fn is_motion(status: SetpointStatus) -> bool {
    matches!(status, SetpointStatus::Servo | SetpointStatus::OpenLoop)
}

/// A status the controller brakes to rest with (a STOP or a hold, a fault).
fn is_brake(status: SetpointStatus) -> bool {
    matches!(status, SetpointStatus::Holding | SetpointStatus::Faulted)
}

impl<D: Drive> DriveHost<D> {
    /// The host of `drive`, switched on, no setpoint seen yet.
    pub fn new(drive: D, config: HostConfig) -> Self {
        Self {
            drive,
            config,
            seq: SequenceTracker::default(),
            drives_off: false,
            restarted: false,
            motion_since_ns: None,
            written: None,
            shortened: None,
            written_status: None,
            start_ups: 0,
            counts: HostCounts::default(),
        }
    }

    /// The setpoints' publisher is new (the controller restarted): its
    /// sequence starts again.
    pub fn new_commander(&mut self) {
        self.seq = SequenceTracker::default();
        // A hold short names the old commander's setpoint; the drives stay
        // where they are, and the new one starts from their readings.
        self.shortened = None;
        self.counts.commander_restarts += 1;
    }

    /// The drives' driver restarted (the backend told a new process from a
    /// pause): whatever it was doing is unknown, so nothing moves it until
    /// a `DrivesOn`.
    pub fn driver_restarted(&mut self) {
        self.restarted = true;
        self.motion_since_ns = None;
        self.counts.driver_restarts += 1;
    }

    /// What the drives' readings must say of the host's doings now (see
    /// [`ReadingMarks`]).
    pub fn marks(&self) -> ReadingMarks {
        ReadingMarks {
            restarted: self.restarted,
            held_short: self.shortened,
            command: self.written.map(|j| self.config.joint_space.actuator(j)),
            joint_space: self.config.joint_space,
            self_test: self.written.is_some()
                && self.written_status == Some(SetpointStatus::SelfTest),
            start_ups: self.start_ups,
        }
    }

    /// Takes the setpoints drained at `now_ns`, oldest first: each is
    /// checked in order, and of those that command a position only the
    /// newest is written. The setpoint the drives acted on last, if any.
    pub fn take(
        &mut self,
        setpoints: &[JointSetpoint],
        now_ns: u64,
    ) -> Result<Option<JointSetpoint>, D::Error> {
        let mut acted = None;
        let mut to_write: Option<JointSetpoint> = None;
        // A motion overtaken in this batch, never written.
        let mut untaken: Option<[f64; 3]> = None;
        for sp in setpoints {
            match self.seq.check(sp.seq) {
                SequenceCheck::NotNewer => {
                    self.counts.setpoints.reject("not_newer");
                    continue;
                }
                SequenceCheck::InOrder { lost } => self.counts.setpoints.lost += lost,
            }
            if sp.status() == Some(SetpointStatus::DrivesOn) {
                self.start_ups += 1;
            }
            match sp.status() {
                None => self.counts.setpoints.reject("unknown_status"),
                Some(SetpointStatus::DrivesOff) if self.drives_off => {
                    self.counts.setpoints.reject("drives_off");
                }
                Some(SetpointStatus::DrivesOff) => {
                    // Off is where the motors are: a motion drained before
                    // it is not written.
                    if to_write.take().is_some() {
                        self.counts.setpoints.superseded += 1;
                    }
                    untaken = None;
                    self.drive.deactivate(now_ns)?;
                    self.drives_off = true;
                    self.motion_since_ns = None;
                    self.written = None;
                    self.shortened = None;
                    self.counts.switched_off += 1;
                    self.counts.setpoints.processed += 1;
                    acted = Some(*sp);
                }
                Some(SetpointStatus::DrivesOn) if self.drives_off || self.restarted => {
                    self.drive.activate(now_ns)?;
                    self.drives_off = false;
                    self.restarted = false;
                    self.counts.switched_on += 1;
                    self.supersede(&mut to_write, &mut untaken, sp);
                }
                Some(_) if self.drives_off => self.counts.setpoints.reject("drives_off"),
                Some(_) if self.restarted => self.counts.setpoints.reject("driver_restarted"),
                Some(_) => self.supersede(&mut to_write, &mut untaken, sp),
            }
        }
        if let Some(mut sp) = to_write {
            self.shortened = if sp.status().is_some_and(is_brake) {
                // Short only where the hold is not where the drives
                // were going already.
                let held = match (untaken, self.written) {
                    (Some(_), Some(written)) if written != sp.joints => {
                        self.counts.holds_short_of_untaken_motion += 1;
                        Some((sp.seq, written))
                    }
                    _ => self.shortened,
                };
                if let Some((_, joints)) = held {
                    sp.joints = joints;
                }
                held
            } else {
                None
            };
            self.drive
                .write(self.config.joint_space.actuator(sp.joints), now_ns)?;
            self.counts.setpoints.processed += 1;
            self.motion_since_ns = sp.status().filter(|s| is_motion(*s)).map(|_| now_ns);
            self.written = Some(sp.joints);
            self.written_status = sp.status();
            acted = Some(sp);
        }
        Ok(acted)
    }

    /// `by` is to be written in place of what was, which is counted
    /// superseded; a motion so overtaken is noted `untaken`.
    fn supersede(
        &mut self,
        to_write: &mut Option<JointSetpoint>,
        untaken: &mut Option<[f64; 3]>,
        by: &JointSetpoint,
    ) {
        if let Some(before) = to_write.replace(*by) {
            self.counts.setpoints.superseded += 1;
            if before.status().is_some_and(is_motion) {
                *untaken = Some(before.joints);
            }
        }
    }

    /// The watchdog at `now_ns`: a motion no setpoint followed within its
    /// bound is held where the motors are, once. Whether it held now.
    pub fn watch(&mut self, now_ns: u64) -> Result<bool, D::Error> {
        let (Some(bound), Some(since)) = (self.config.command_watchdog_ns, self.motion_since_ns)
        else {
            return Ok(false);
        };
        if now_ns.saturating_sub(since) < bound {
            return Ok(false);
        }
        self.drive.hold(now_ns)?;
        self.motion_since_ns = None;
        self.written = None;
        self.shortened = None;
        self.counts.watchdog_holds += 1;
        Ok(true)
    }

    /// When the watchdog would hold the motion in hand (ns), if there is one.
    pub fn watchdog_due_ns(&self) -> Option<u64> {
        Some(self.motion_since_ns? + self.config.command_watchdog_ns?)
    }

    /// Whether EMERGENCY has the drives off.
    pub fn drives_off(&self) -> bool {
        self.drives_off
    }

    /// What the host did so far.
    pub fn counts(&self) -> &HostCounts {
        &self.counts
    }

    /// The backend.
    pub fn drive(&self) -> &D {
        &self.drive
    }

    /// The backend, for what only it knows (its readings, its outbox).
    pub fn drive_mut(&mut self) -> &mut D {
        &mut self.drive
    }
}

#[cfg(test)]
mod tests;
