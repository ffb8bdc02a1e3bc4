//! The fault rules where the readings are made (design §9, "Drive
//! faults"): every reading a backend publishes is first judged by the one
//! [`FaultMonitor`], against the command the host last wrote, and marked
//! with the fault it latched, so the controller above sees a judged
//! reading and only latches, brakes and tells.
//!
//! It runs on the backend's reading loop (the plant's clock thread, the
//! ROS bridge's drive thread), which may not be the thread the host takes
//! setpoints on; what it needs of the host comes in the host's
//! [`ReadingMarks`], a copy. Pure: the caller passes the time.

use shared_types::wire::{DriveFault, FaultMark, JointState};

use crate::ReadingMarks;
use crate::faults::{FaultBounds, FaultMonitor};

/// The fault rules' memory at one robot's readings.
#[derive(Debug, Clone)]
pub struct ReadingWatch {
    monitor: FaultMonitor,
    /// The first fault found since the last START_UP reached the host.
    latched: Option<FaultMark>,
    /// The START_UPs the host had taken at the last reading.
    start_ups: u64,
}

impl ReadingWatch {
    /// A watch with `bounds`, no reading yet.
    pub fn new(bounds: FaultBounds) -> Self {
        Self {
            monitor: FaultMonitor::new(bounds),
            latched: None,
            start_ups: 0,
        }
    }

    /// Judges `reading` at `now_ns` and marks it with what the host does
    /// (`marks`) and the fault latched, if any, then puts it in joint space
    /// by the host's transmissions (judged on its encoders, against the
    /// encoder positions written). The fault found by this reading, if it
    /// is the first since the last START_UP.
    ///
    /// A START_UP that reached the host (a `drives_on`) clears the latch
    /// and starts the timed checks afresh. While the command in force is a
    /// START_UP self-test's step, a stall or a freeze is the self-test's
    /// to find and name; a lost encoder is still found.
    pub fn mark(
        &mut self,
        reading: &mut JointState,
        marks: &ReadingMarks,
        now_ns: u64,
    ) -> Option<FaultMark> {
        marks.apply(reading);
        if marks.start_ups != self.start_ups {
            self.start_ups = marks.start_ups;
            self.latched = None;
            self.monitor.rearm();
        }
        let command = marks.command;
        let found = self.monitor.reading(reading, command, now_ns).or_else(|| {
            self.monitor
                .check(command, now_ns)
                .filter(|m| !marks.self_test || m.fault == DriveFault::EncoderLoss)
        });
        let first = found.filter(|_| self.latched.is_none());
        if first.is_some() {
            self.latched = first;
        }
        if let Some(m) = &self.latched {
            reading.set_fault_mark(m);
        }
        marks.joint_space.convert(reading);
        first
    }
}
