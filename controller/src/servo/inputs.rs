//! What the controller is told: encoder readings, poses (usable or
//! refused), and a new encoder publisher.
//!
//! A usable pose is matched against the encoders of its acquisition time;
//! with the drives still then, it measures the biases, and on the last leg
//! it may confirm the target. It is also the tracking law's next input,
//! taken at the next step.

use shared_types::wire::{JointState, PoseStatus, SetpointStatus};

use super::{Controller, Law, NS_PER_S, PoseRefused, TrackedPose};
use crate::encoders::{EncoderReading, ReadingRefused, Unmatched};
use crate::fused::{BiasFilter, Leg, still_tolerance};
use crate::tracking::Measured;
use drive_host::faults::Detected;
use robot_model::Joints;

impl Controller {
    /// A joint state arrived at `now_ns`: into the encoder history.
    pub fn on_joint_state(
        &mut self,
        reading: &EncoderReading,
        now_ns: u64,
    ) -> Result<(), ReadingRefused> {
        self.history.push(*reading, now_ns)
    }

    /// The same, for a reading on the wire (every joint must have been
    /// read); every reading, complete or not, is seen first, and a fault
    /// the drive host marked it with is latched.
    pub fn on_joint_state_wire(
        &mut self,
        state: &JointState,
        now_ns: u64,
    ) -> Result<(), ReadingRefused> {
        if let Some((seq, joints)) = state.held_short() {
            self.drives_held_short(seq, joints);
        }
        self.monitor.see(state, now_ns);
        self.readings_transmitted = state.transmitted();
        if let Some(mark) = state.fault_mark() {
            if self.mark_taken_ns != Some(mark.at_ns) {
                self.mark_taken_ns = Some(mark.at_ns);
                self.trip(Detected::of(mark));
            }
        }
        let (Some(t), Some(r), Some(l)) = (state.joint(0), state.joint(1), state.joint(2)) else {
            return Err(ReadingRefused::Incomplete);
        };
        self.on_joint_state(
            &EncoderReading {
                acquired_ns: state.acquired_ns,
                joints: [t, r, l],
            },
            now_ns,
        )
    }

    /// The setpoint `seq` (this shell's sequence) was sent with `status`:
    /// a brake's hold short, told by readings that name an earlier
    /// setpoint than a later motion, is over (that motion ended it, or
    /// will once the drives take it).
    pub fn sent(&mut self, seq: u64, status: SetpointStatus) {
        if !matches!(status, SetpointStatus::Holding | SetpointStatus::Faulted) {
            self.last_unbraked_seq = Some(seq);
        }
    }

    /// The drive host holds the drives at `joints`, short of this brake's
    /// hold, since setpoint `seq`: the hold came to the drives with motion
    /// they never took (a late setpoint thread), and they are held at the
    /// last command they took. That is the command now: the fault checks
    /// judge the drives against it (else a stall, the drives standing
    /// short of a command they never had), the ramp to rest ends there,
    /// and a motion resumed starts from it. A hold short that a later
    /// motion ended (a reading in flight as it was sent) is no news.
    fn drives_held_short(&mut self, seq: u64, joints: [f64; 3]) {
        if self.last_unbraked_seq.is_some_and(|m| m > seq) {
            return;
        }
        let held = Joints::from(joints);
        if self.command == Some(held) {
            return;
        }
        self.held_short += 1;
        self.command = Some(held);
        self.command_speed = [0.0; 3];
        if let Some(b) = self.brake.as_mut() {
            b.goal = joints;
        }
    }

    /// Times the drive host held the drives short of a brake's hold, and
    /// the controller took where for its command.
    pub fn holds_short(&self) -> u64 {
        self.held_short
    }

    /// The joint states now come from a new publisher, having come from
    /// another: a restarted feed or robot driver, whose motors may be
    /// anywhere and whose transmissions have their own slack. What the old
    /// encoders read, the biases measured against them and the approach
    /// planned with them no longer hold. So the history and the biases are
    /// dropped (the tracker's learned noise stays), and the target in hand
    /// goes back to the head of the queue: it starts again from where the
    /// new encoders put the motors, once a still pose has measured the bias
    /// there, as the first target of a run does. Nothing is sent until then.
    /// Returns whether there was anything to drop (not for the first
    /// publisher).
    pub fn encoders_restarted(&mut self) -> bool {
        if self.history.is_empty() {
            return false;
        }
        self.monitor.forget();
        self.history.clear();
        self.biases.forget();
        if let Some(a) = self.active.take() {
            self.targets.push_front(a.spec);
        }
        self.command = None;
        self.pending = None;
        true
    }

    /// A pose registration refused (as `status`) arrived: no motion comes of
    /// it, but a target that does not converge says why.
    pub fn on_refused(&mut self, status: PoseStatus, now_ns: u64) {
        self.poses_seen += 1;
        self.refusals.refused(status, now_ns);
    }

    /// A usable pose arrived at `now_ns`. With encoders, it corrects the
    /// bias (if the drives were still when it was acquired) and confirms the
    /// target; without, it is the tracking servo's next input.
    pub fn on_pose(&mut self, pose: &TrackedPose, now_ns: u64) -> Result<(), PoseRefused> {
        self.poses_seen += 1;
        if pose.stamp_ns > now_ns {
            return Err(PoseRefused::StampAhead);
        }
        let acquired = pose.stamp_ns.saturating_sub(self.options.tracking_delay_ns);
        let encoders = if self.history.is_empty() {
            None
        } else {
            match self.history.at(acquired) {
                Ok(e) => Some(e),
                Err(Unmatched::TooOld) => return Err(PoseRefused::TooOld),
                // The encoders have stopped: the hold says so; the pose still
                // counts as tracking.
                Err(Unmatched::NoReading) => None,
            }
        };
        self.refusals.usable();
        self.staleness.arrived(now_ns);
        self.first_pose_ns.get_or_insert(now_ns);
        self.last_acquired_ns = Some(acquired);
        self.biases.tips_seen |= pose.measured.insertion_mm.is_some();
        if let Some(a) = &mut self.active {
            a.poses_used += 1;
        }
        if let Some(e) = encoders {
            self.correct(&pose.measured, e, acquired);
        }
        self.pending = Some(TrackedPose {
            stamp_ns: acquired,
            measured: pose.measured,
        });
        Ok(())
    }

    /// Folds a pose into the biases of the joints that were still when it
    /// was acquired, and into the active target's confirmation.
    fn correct(&mut self, m: &Measured, e: [f64; 3], acquired: u64) {
        let cfg = self.config;
        let still = self.history.still(
            acquired,
            (cfg.settle_s * NS_PER_S) as u64,
            still_tolerance(&cfg),
        );
        let measured = [Some(m.translation_mm), Some(m.rotation_rad), m.insertion_mm];
        self.biases
            .measure(measured, e, still, acquired, &BiasFilter::of(&cfg));
        let robot = self.robot;
        let insertion = m
            .insertion_mm
            .unwrap_or_else(|| e[2] + self.biases.joints[2].value().unwrap_or(0.0));
        if let Some(a) = &mut self.active {
            let confirming = a.law == Law::Fused
                && a.leg == Leg::Last
                && a.arrived_ns.is_some_and(|t| acquired >= t);
            if confirming {
                let seen = Joints {
                    translation_mm: m.translation_mm,
                    rotation_rad: m.rotation_rad,
                    insertion_mm: insertion,
                };
                a.confirmed |= (robot.tip(&seen) - a.spec.robot_mm).norm() <= cfg.on_target_mm;
            }
        }
    }
}
