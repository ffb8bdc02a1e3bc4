//! Holds: the robot kept where it is while a stream it needs has gone stale,
//! and the spells of holding the report lists.
//!
//! A hold brakes the motors to rest and sends nothing more until the stream
//! is back. With the encoders still reading, the motors stop where they can
//! from their speed (`drives`); without, at the last command (one
//! `holding` setpoint).

use shared_types::wire::SetpointStatus;

use super::{Command, Controller, Law};

/// The predicted tip error of the target in hand, for a hold's setpoint.
fn active_error(c: &Controller) -> f64 {
    c.active
        .as_ref()
        .and_then(|a| a.last_error_mm)
        .unwrap_or(f64::NAN)
}

/// Why the controller held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HoldReason {
    /// No usable pose for the tracking's stale time.
    TrackingStale,
    /// No joint state for the encoders' stale time.
    EncodersStale,
}

/// One spell of holding.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct HoldSpell {
    /// Why.
    pub reason: HoldReason,
    /// When it began (ns).
    pub began_ns: u64,
    /// From the last usable pose's acquisition to the hold (ms).
    pub since_last_acquired_ms: Option<f64>,
    /// From the last usable pose's arrival to the hold (ms).
    pub since_last_pose_ms: Option<f64>,
    /// The stale time in force (ms).
    pub stale_after_ms: f64,
    /// How long it held (ms), once it ended.
    pub held_ms: Option<f64>,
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

    /// Ends the hold in force, if any, and times its spell.
    pub(super) fn end(&mut self, now_ns: u64) {
        if self.reason.take().is_some() {
            if let Some(spell) = self.spells.last_mut().filter(|s| s.held_ms.is_none()) {
                spell.held_ms = Some(now_ns.saturating_sub(spell.began_ns) as f64 / 1e6);
            }
        }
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

    /// The stream is back: the hold ends (and any ramp to rest with it).
    pub(super) fn end_hold(&mut self, now_ns: u64) {
        self.holds.end(now_ns);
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
}
