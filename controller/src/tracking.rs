//! The tracking-only servo, per pose: the loop as it was before encoders,
//! kept so that runs can compare what the encoders buy (`--servo tracking`).
//!
//! Per usable pose the command moves by `gain · (q* − q̂)` for translation
//! and rotation, where q̂ is measured from the markers. Insertion is open
//! loop: its command slews toward `q*.L + bias`, and a tip reading L̂ moves
//! the bias by `insertion_gain · (q*.L − L̂)`, only once the command has
//! rested at its goal for `insertion_settle_s`, so readings of a needle
//! still moving do not wind the bias up. Every step is clamped to the
//! configured maximum. Its gains and steps are per sample, so at 10 Hz it
//! moves fifty times slower than at 500 Hz: the reason for the fused servo.
//!
//! The tip it predicts comes from *smoothed* measurements (an exponential
//! average with weight `smoothing`): single samples carry the tracker's noise.

use robot_model::{Joints, TrackingServoConfig};

/// What one usable pose measured of the joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// Measured translation (mm).
    pub translation_mm: f64,
    /// Measured rotation (rad).
    pub rotation_rad: f64,
    /// Insertion measured from a tip reading (mm), if the pose had one.
    pub insertion_mm: Option<f64>,
}

/// The servo's state across poses and targets.
#[derive(Debug, Clone)]
pub struct TrackingLaw {
    config: TrackingServoConfig,
    smoothed: Option<Joints>,
    insertion_bias_mm: f64,
    insertion_at_goal_since_ns: Option<u64>,
}

impl TrackingLaw {
    /// A servo with no measurement yet.
    pub fn new(config: TrackingServoConfig) -> Self {
        Self {
            config,
            smoothed: None,
            insertion_bias_mm: 0.0,
            insertion_at_goal_since_ns: None,
        }
    }

    /// One pose: the command after `previous` toward `goal`, before the
    /// workspace clamp (the caller clamps, then tells [`TrackingLaw::sent`]).
    pub fn step(&mut self, goal: &Joints, previous: &Joints, m: &Measured, now_ns: u64) -> Joints {
        self.smooth(m);
        let cfg = self.config;
        let step = |delta: f64, max: f64| delta.clamp(-max, max);
        let max_rot = cfg.max_step_deg.to_radians();
        let settled = self
            .insertion_at_goal_since_ns
            .is_some_and(|since| (now_ns - since) as f64 / 1e9 >= cfg.insertion_settle_s);
        if let (Some(l), true) = (m.insertion_mm, settled) {
            self.insertion_bias_mm += step(
                cfg.insertion_gain * (goal.insertion_mm - l),
                cfg.max_step_mm,
            );
        }
        let insertion_goal = goal.insertion_mm + self.insertion_bias_mm;
        Joints {
            translation_mm: previous.translation_mm
                + step(
                    cfg.gain * (goal.translation_mm - m.translation_mm),
                    cfg.max_step_mm,
                ),
            rotation_rad: previous.rotation_rad
                + step(cfg.gain * (goal.rotation_rad - m.rotation_rad), max_rot),
            insertion_mm: previous.insertion_mm
                + step(insertion_goal - previous.insertion_mm, cfg.max_step_mm),
        }
    }

    /// The command `next` (clamped) was sent for `goal` at `now_ns`: the
    /// insertion's rest at its goal is timed from here.
    pub fn sent(&mut self, goal: &Joints, next: &Joints, now_ns: u64) {
        let at_goal =
            (next.insertion_mm - (goal.insertion_mm + self.insertion_bias_mm)).abs() < 1e-9;
        match (at_goal, self.insertion_at_goal_since_ns) {
            (true, None) => self.insertion_at_goal_since_ns = Some(now_ns),
            (false, _) => self.insertion_at_goal_since_ns = None,
            (true, Some(_)) => {}
        }
    }

    /// The joints as tracking sees them: smoothed measurements; insertion
    /// from tip readings where there have been any, else `command`'s.
    pub fn seen(&self, command: &Joints) -> Joints {
        self.smoothed.map_or(*command, |s| Joints {
            insertion_mm: if s.insertion_mm.is_nan() {
                command.insertion_mm
            } else {
                s.insertion_mm
            },
            ..s
        })
    }

    /// Folds a measurement into the smoothed joints (insertion only when the
    /// sample had a tip reading; NaN until the first one).
    fn smooth(&mut self, m: &Measured) {
        let (w, w_tip) = (self.config.smoothing, self.config.insertion_smoothing);
        let blend = |old: f64, new: f64, w: f64| {
            if old.is_nan() {
                new
            } else {
                old + w * (new - old)
            }
        };
        let s = self.smoothed.get_or_insert(Joints {
            translation_mm: m.translation_mm,
            rotation_rad: m.rotation_rad,
            insertion_mm: f64::NAN,
        });
        s.translation_mm = blend(s.translation_mm, m.translation_mm, w);
        s.rotation_rad = blend(s.rotation_rad, m.rotation_rad, w);
        if let Some(l) = m.insertion_mm {
            s.insertion_mm = blend(s.insertion_mm, l, w_tip);
        }
    }
}
