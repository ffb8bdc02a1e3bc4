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
//!   drive wants only where to be now.
//!
//! Every setpoint is written, superseded or refused with its reason, and
//! counted. Pure: the shell passes the time, and the backend does the I/O.

pub mod stops;

use shared_types::stats::{SampleCounts, SequenceCheck, SequenceTracker};
use shared_types::wire::{JointSetpoint, SetpointStatus};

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

    /// Commands each joint to a position (mm, rad, mm).
    fn write(&mut self, joints: [f64; 3], now_ns: u64) -> Result<(), Self::Error>;
}

/// What the host's rules are set to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HostConfig {
    /// A motion that no setpoint follows for this long is held (ns); none:
    /// no watchdog.
    pub command_watchdog_ns: Option<u64>,
}

impl From<&robot_model::FaultsConfig> for HostConfig {
    fn from(faults: &robot_model::FaultsConfig) -> Self {
        Self {
            command_watchdog_ns: Some((faults.command_watchdog_ms * 1e6).round() as u64),
        }
    }
}

/// What became of the setpoints, and what the host did to the drives.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct HostCounts {
    /// The setpoints: written (`processed`), overtaken in the same batch
    /// (`superseded`), refused by reason (`not_newer`, `drives_off`,
    /// `driver_restarted`, `unknown_status`), and the gaps in their
    /// sequence (`lost`).
    pub setpoints: SampleCounts,
    /// New commanders, whose sequence started again.
    pub commander_restarts: u64,
    /// Times EMERGENCY switched the drives off.
    pub switched_off: u64,
    /// Times a `DrivesOn` switched them on again.
    pub switched_on: u64,
    /// Motions the watchdog held, no setpoint following them in time.
    pub watchdog_holds: u64,
    /// Times the drives' driver restarted.
    pub driver_restarts: u64,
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
    counts: HostCounts,
}

/// A status the controller streams while it moves the motors toward a
/// target: one that no setpoint follows has lost its controller.
fn is_motion(status: SetpointStatus) -> bool {
    matches!(status, SetpointStatus::Servo | SetpointStatus::OpenLoop)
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
            counts: HostCounts::default(),
        }
    }

    /// The setpoints' publisher is new (the controller restarted): its
    /// sequence starts again.
    pub fn new_commander(&mut self) {
        self.seq = SequenceTracker::default();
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

    /// Whether a restarted driver awaits its START_UP (the readings carry
    /// [`JointState::RESTARTED`](shared_types::wire::JointState) meanwhile).
    pub fn awaits_start_up(&self) -> bool {
        self.restarted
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
        for sp in setpoints {
            match self.seq.check(sp.seq) {
                SequenceCheck::NotNewer => {
                    self.counts.setpoints.reject("not_newer");
                    continue;
                }
                SequenceCheck::InOrder { lost } => self.counts.setpoints.lost += lost,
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
                    self.drive.deactivate(now_ns)?;
                    self.drives_off = true;
                    self.motion_since_ns = None;
                    self.counts.switched_off += 1;
                    self.counts.setpoints.processed += 1;
                    acted = Some(*sp);
                }
                Some(SetpointStatus::DrivesOn) if self.drives_off || self.restarted => {
                    self.drive.activate(now_ns)?;
                    self.drives_off = false;
                    self.restarted = false;
                    self.counts.switched_on += 1;
                    self.supersede(&mut to_write, sp);
                }
                Some(_) if self.drives_off => self.counts.setpoints.reject("drives_off"),
                Some(_) if self.restarted => self.counts.setpoints.reject("driver_restarted"),
                Some(_) => self.supersede(&mut to_write, sp),
            }
        }
        if let Some(sp) = to_write {
            self.drive.write(sp.joints, now_ns)?;
            self.counts.setpoints.processed += 1;
            self.motion_since_ns = sp.status().filter(|s| is_motion(*s)).map(|_| now_ns);
            acted = Some(sp);
        }
        Ok(acted)
    }

    fn supersede(&mut self, to_write: &mut Option<JointSetpoint>, by: &JointSetpoint) {
        if to_write.replace(*by).is_some() {
            self.counts.setpoints.superseded += 1;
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
