//! Holds: the robot kept where it is while a stream it needs has gone stale,
//! and the spells of holding the report lists.
//!
//! A hold brakes the motors to rest and sends nothing more until the stream
//! is back. With the encoders still reading, the motors stop where they can
//! from their speed (`drives`); without, at the last command (one
//! `holding` setpoint).

use shared_types::wire::{DriveState, SetpointStatus};

use super::drives::DriveNews;
use super::{Command, Controller, HoldReason, HoldSpell, Law};

/// The predicted tip error of the target in hand, for a hold's setpoint.
fn active_error(c: &Controller) -> f64 {
    c.active
        .as_ref()
        .and_then(|a| a.last_error_mm)
        .unwrap_or(f64::NAN)
}

/// Hold spells kept for the report; later ones are only counted.
const HOLD_SPELLS_KEPT: usize = 64;

/// What a hold starts from: the times the report's spell is measured from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct HoldContext {
    /// The last usable pose's acquisition (ns).
    pub(super) last_acquired_ns: Option<u64>,
    /// The last usable pose's arrival (ns).
    pub(super) last_arrival_ns: Option<u64>,
    /// The tracking's stale time in force (ns).
    pub(super) stale_after_ns: u64,
}

/// The hold in force, if any, and the spells so far.
#[derive(Debug, Default)]
pub(super) struct Holds {
    reason: Option<HoldReason>,
    /// When the hold in force began (ns).
    began_ns: Option<u64>,
    /// The hold in force is for stale drives, and was told.
    told: bool,
    count: u64,
    spells: Vec<HoldSpell>,
}

impl Holds {
    /// Begins a hold for `reason` at `now_ns` unless one is in force;
    /// whether it began.
    pub(super) fn begin(&mut self, reason: HoldReason, now_ns: u64, context: HoldContext) -> bool {
        if self.reason.is_some() {
            return false;
        }
        self.reason = Some(reason);
        self.began_ns = Some(now_ns);
        self.told = false;
        self.count += 1;
        if self.spells.len() < HOLD_SPELLS_KEPT {
            let ms = |t: u64| now_ns.saturating_sub(t) as f64 / 1e6;
            self.spells.push(HoldSpell {
                reason,
                began_ns: now_ns,
                since_last_acquired_ms: context.last_acquired_ns.map(ms),
                since_last_pose_ms: context.last_arrival_ns.map(ms),
                stale_after_ms: context.stale_after_ns as f64 / 1e6,
                held_ms: None,
            });
        }
        true
    }

    /// Ends the hold in force, if any, and times its spell; how long a
    /// hold that was told lasted (ns).
    pub(super) fn end(&mut self, now_ns: u64) -> Option<u64> {
        self.reason.take()?;
        if let Some(spell) = self.spells.last_mut().filter(|s| s.held_ms.is_none()) {
            spell.held_ms = Some(now_ns.saturating_sub(spell.began_ns) as f64 / 1e6);
        }
        let held_ns = now_ns.saturating_sub(self.began_ns.take()?);
        std::mem::take(&mut self.told).then_some(held_ns)
    }

    /// Whether the hold in force is for stale drives, has lasted
    /// `after_ns` and is yet untold; it is told from now.
    fn tell_stale_drives(&mut self, after_ns: u64, now_ns: u64) -> bool {
        let due = self.reason == Some(HoldReason::EncodersStale)
            && !self.told
            && self
                .began_ns
                .is_some_and(|t| now_ns.saturating_sub(t) >= after_ns);
        self.told |= due;
        due
    }
}

impl Controller {
    /// Times the controller held.
    pub fn holds(&self) -> u64 {
        self.holds.count
    }

    /// The first spells of holding, in order.
    pub fn hold_spells(&self) -> &[HoldSpell] {
        &self.holds.spells
    }

    /// Why the controller is holding, if it is.
    pub fn holding(&self) -> Option<HoldReason> {
        self.holds.reason
    }

    /// Why the law cannot run now, if it cannot.
    pub(super) fn stale_reason(&self, law: Law, now_ns: u64) -> Option<HoldReason> {
        let encoders_stale = || {
            self.history.newest().is_none_or(|r| {
                now_ns.saturating_sub(r.acquired_ns) as f64 / 1e6 > self.config.encoder_stale_ms
            })
        };
        match law {
            Law::Encoders if encoders_stale() => Some(HoldReason::EncodersStale),
            Law::Fused if encoders_stale() => Some(HoldReason::EncodersStale),
            Law::Fused | Law::Tracking if self.staleness.is_stale(now_ns) => {
                Some(HoldReason::TrackingStale)
            }
            _ => None,
        }
    }

    /// Holds for `reason`: the one setpoint that begins the hold, none while
    /// it lasts.
    pub(super) fn begin_hold(&mut self, reason: HoldReason, now_ns: u64) -> Option<Command> {
        let context = HoldContext {
            last_acquired_ns: self.last_acquired_ns,
            last_arrival_ns: self.staleness.last_arrival_ns(),
            stale_after_ns: self.staleness.stale_after_ns(),
        };
        if !self.holds.begin(reason, now_ns, context) {
            return None;
        }
        let active = self.active.as_ref()?;
        // With the encoders still reading, the motors brake to rest from
        // their speed (`drives`); otherwise they hold at the last command.
        if let (Law::Fused | Law::Encoders, HoldReason::TrackingStale) = (active.law, reason) {
            let spec = active.spec;
            self.begin_brake(SetpointStatus::Holding, Some(spec), true, now_ns);
            if self.brake.is_some() {
                self.last_sent = None;
                return self.brake_step(0).map(|c| Command {
                    predicted_tip_error_mm: active_error(self),
                    ..c
                });
            }
        }
        let active = self.active.as_ref()?;
        let joints = self.command?;
        let command = Command {
            joints,
            status: SetpointStatus::Holding,
            target: active.spec,
            predicted_tip_error_mm: active.last_error_mm.unwrap_or(f64::NAN),
            predicted: active.last_seen.unwrap_or(joints),
        };
        self.last_sent = Some((joints, SetpointStatus::Holding));
        Some(command)
    }

    /// The stream is back: the hold ends (and any ramp to rest with it);
    /// drives that were told stale are told reading again.
    pub(super) fn end_hold(&mut self, now_ns: u64) {
        if let Some(held_ns) = self.holds.end(now_ns) {
            self.drive_news.push(DriveNews {
                answers: None,
                note: Some(format!(
                    "drives: reading again after {:.0} ms; the motion goes on",
                    held_ns as f64 / 1e6
                )),
                state: DriveState::Ready,
                detected: None,
                at_ns: now_ns,
            });
        }
    }

    /// Drives silent long enough to matter are told, once a hold: as long
    /// as a joint silent alone takes to be a fault (`[faults]
    /// encoder_loss_ms`). A busy machine's 50 ms gap holds, and is no news
    /// to the navigation.
    pub(super) fn tell_stale_drives(&mut self, now_ns: u64) {
        let after_ns = (self.options.faults.encoder_loss_ms * 1e6) as u64;
        if self.holds.tell_stale_drives(after_ns, now_ns) {
            self.drive_news.push(DriveNews {
                answers: None,
                note: Some(format!(
                    "drives: stale: no joint state for {:.0} ms; holding where they were last sent until they read again",
                    self.options.faults.encoder_loss_ms
                )),
                state: DriveState::Stale,
                detected: None,
                at_ns: now_ns,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONTEXT: HoldContext = HoldContext {
        last_acquired_ns: Some(1_000_000),
        last_arrival_ns: Some(3_000_000),
        stale_after_ns: 200_000_000,
    };

    #[test]
    fn a_hold_in_force_is_not_begun_again() {
        let mut holds = Holds::default();
        assert!(holds.begin(HoldReason::TrackingStale, 10_000_000, CONTEXT));
        assert!(!holds.begin(HoldReason::EncodersStale, 11_000_000, CONTEXT));
        assert_eq!(holds.count, 1);
        assert_eq!(holds.reason, Some(HoldReason::TrackingStale));
        let spell = holds.spells[0];
        assert_eq!(spell.since_last_acquired_ms, Some(9.0));
        assert_eq!(spell.since_last_pose_ms, Some(7.0));
        assert_eq!(spell.stale_after_ms, 200.0);
        assert_eq!(spell.held_ms, None);
    }

    #[test]
    fn ending_times_the_spell_and_a_new_hold_is_a_new_spell() {
        let mut holds = Holds::default();
        holds.begin(HoldReason::TrackingStale, 10_000_000, CONTEXT);
        holds.end(35_000_000);
        holds.end(99_000_000);
        assert_eq!(holds.reason, None);
        assert_eq!(holds.spells[0].held_ms, Some(25.0));
        assert!(holds.begin(HoldReason::EncodersStale, 40_000_000, CONTEXT));
        assert_eq!(holds.count, 2);
        assert_eq!(holds.spells.len(), 2);
        assert_eq!(holds.spells[1].reason, HoldReason::EncodersStale);
    }

    #[test]
    fn spells_past_the_kept_ones_are_only_counted() {
        let mut holds = Holds::default();
        for i in 0..(HOLD_SPELLS_KEPT as u64 + 5) {
            holds.begin(HoldReason::TrackingStale, i * 10, CONTEXT);
            holds.end(i * 10 + 5);
        }
        assert_eq!(holds.count, HOLD_SPELLS_KEPT as u64 + 5);
        assert_eq!(holds.spells.len(), HOLD_SPELLS_KEPT);
        // The last kept spell keeps its own time: a later hold did not
        // overwrite it.
        assert_eq!(
            holds.spells[HOLD_SPELLS_KEPT - 1].began_ns,
            (HOLD_SPELLS_KEPT as u64 - 1) * 10
        );
    }

    /// Stale drives are told once, only after the bound, and their return
    /// only where they were told; stale tracking is never told here.
    #[test]
    fn stale_drives_are_told_once_after_the_bound_and_their_return_after_that() {
        const MS: u64 = 1_000_000;
        let mut holds = Holds::default();
        holds.begin(HoldReason::EncodersStale, 100 * MS, CONTEXT);
        assert!(
            !holds.tell_stale_drives(250 * MS, 300 * MS),
            "a short gap is no news"
        );
        assert_eq!(holds.end(320 * MS), None, "untold, so no return told");
        holds.begin(HoldReason::EncodersStale, 400 * MS, CONTEXT);
        assert!(holds.tell_stale_drives(250 * MS, 650 * MS));
        assert!(!holds.tell_stale_drives(250 * MS, 700 * MS), "once");
        assert_eq!(holds.end(1000 * MS), Some(600 * MS));
        holds.begin(HoldReason::TrackingStale, 1100 * MS, CONTEXT);
        assert!(!holds.tell_stale_drives(250 * MS, 2000 * MS));
        assert_eq!(holds.end(2100 * MS), None);
    }
}
