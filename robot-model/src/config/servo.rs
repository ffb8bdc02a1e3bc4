//! `[servo]` and `[servo.tracking]`: the controller's servo.

use super::*;

/// The controller's servo (design §5). Every gain, limit and timeout is in
/// time (s, mm/s, °/s), so the loop behaves the same at any tracking rate;
/// only `[servo.tracking]`, today's per-pose servo kept for comparison, is
/// per sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoConfig {
    /// Predicted tip error below which the tip is on target (mm).
    pub on_target_mm: f64,
    /// How long the tip must stay on target before the next target (s).
    pub dwell_s: f64,
    /// How long a target may take before it is given up as not converged (s).
    pub target_timeout_s: f64,
    /// The least time without a usable pose that is stale tracking (ms); the
    /// timeout in force follows the tracking's own period (see
    /// `stale_margin_ms`), and is never below this.
    pub stale_timeout_ms: f64,
    /// Tracking is stale once no usable pose has arrived for its learned
    /// period plus this margin, or half a period if that is more (ms).
    pub stale_margin_ms: f64,
    /// Fastest translation and insertion motion commanded (mm/s).
    pub max_speed_mm_s: f64,
    /// Fastest rotation commanded (°/s).
    pub max_speed_deg_s: f64,
    /// Hardest braking commanded toward a goal, for translation and
    /// insertion (mm/s²): a joint that lags its motor and stops hard goes
    /// on settling long after its motor has stopped.
    pub max_decel_mm_s2: f64,
    /// The same for rotation (°/s²).
    pub max_decel_deg_s2: f64,
    /// Once on the last leg, a bias correction smaller than this does not
    /// move the goal, for translation and insertion (mm): chasing the noise
    /// would turn the drives back and forth through their backlash.
    pub min_correction_mm: f64,
    /// The same for rotation (°).
    pub min_correction_deg: f64,
    /// How long the encoders must have been still before a pose acquired
    /// then may correct the encoder-to-joint bias (s): while a joint moves,
    /// it lags its motor, and a pose then would teach the lag as bias.
    pub settle_s: f64,
    /// Encoder travel over `settle_s` below which a translation or
    /// insertion drive is still (mm).
    pub still_mm: f64,
    /// The same for rotation (°).
    pub still_deg: f64,
    /// Before its last approach, a target waits for `bias_samples` still
    /// poses near it, over at least this long, to measure the bias there (s).
    pub bias_average_s: f64,
    /// How many still poses the bias near a target is measured from before
    /// the last approach: fewer, down to one, from a tracker so slow that
    /// they would take longer than `bias_wait_s`.
    pub bias_samples: u32,
    /// The longest a target waits for its `bias_samples` (s).
    pub bias_wait_s: f64,
    /// Travel of a translation or insertion drive after which its bias is
    /// measured afresh (mm): it depends on where the joint is (a scale error
    /// of 2 % is 0.06 mm over 3 mm), and a last leg or a correction is far
    /// shorter than a move between targets.
    pub new_place_mm: f64,
    /// The same for rotation (°).
    pub new_place_deg: f64,
    /// Time constant of the bias correction once at the target (s): each
    /// still pose moves the bias by `1 − exp(−Δt / τ)` of the way.
    pub bias_time_constant_s: f64,
    /// The first approach stops short of the goal by this share of each
    /// joint's move (at least `approach_min_*`), so the bias where the
    /// needle ends up is measured before it gets there: a target is
    /// approached, never overshot.
    pub approach_fraction: f64,
    /// The last approach stops short of the goal by this many standard
    /// errors of the bias, and closes in as they shrink: it comes at the
    /// target from one side and does not turn back through the backlash.
    pub approach_margin_sigmas: f64,
    /// With the drive's transmission calibrated (`controller run
    /// --transmissions`), the first approach of a joint that moves to a new
    /// place aims where the transmission predicts the bias there, and stops
    /// short by this many standard errors of that prediction instead of
    /// `approach_fraction` of the move: near enough that the needle is
    /// within tolerance before the bias there is measured, short enough
    /// that it is still approached, not overshot.
    pub predicted_stand_off_sigmas: f64,
    /// Least stand-off of the first approach for translation and insertion (mm).
    pub approach_min_mm: f64,
    /// Least stand-off of the first approach for rotation (°).
    pub approach_min_deg: f64,
    /// How far back the encoder history reaches (s): a pose older than it
    /// cannot be matched, and is refused as `too_old`.
    pub encoder_history_s: f64,
    /// No joint state for this long and the encoders are stale: hold (ms).
    pub encoder_stale_ms: f64,
    /// Today's tracking-only servo (`controller run --servo tracking`).
    pub tracking: TrackingServoConfig,
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            on_target_mm: 0.3,
            dwell_s: 0.5,
            target_timeout_s: 20.0,
            stale_timeout_ms: 200.0,
            stale_margin_ms: 100.0,
            max_speed_mm_s: 200.0,
            max_speed_deg_s: 200.0,
            max_decel_mm_s2: 1500.0,
            max_decel_deg_s2: 1500.0,
            min_correction_mm: 0.02,
            min_correction_deg: 0.02,
            settle_s: 0.1,
            still_mm: 0.05,
            still_deg: 0.05,
            bias_average_s: 0.05,
            bias_samples: 3,
            bias_wait_s: 1.0,
            bias_time_constant_s: 1.0,
            new_place_mm: 3.0,
            new_place_deg: 3.0,
            approach_fraction: 0.05,
            approach_margin_sigmas: 1.0,
            predicted_stand_off_sigmas: 2.0,
            approach_min_mm: 0.3,
            approach_min_deg: 0.3,
            encoder_history_s: 4.0,
            encoder_stale_ms: 50.0,
            tracking: TrackingServoConfig::default(),
        }
    }
}

impl ServoConfig {
    /// Refuses servo settings that make no sense, naming the field.
    pub fn check(&self) -> Result<(), SettingError> {
        let positive = fields!(
            "servo",
            self,
            [
                on_target_mm,
                target_timeout_s,
                stale_timeout_ms,
                max_speed_mm_s,
                max_speed_deg_s,
                max_decel_mm_s2,
                max_decel_deg_s2,
                still_mm,
                still_deg,
                bias_time_constant_s,
                new_place_mm,
                new_place_deg,
                encoder_history_s,
                encoder_stale_ms,
            ]
        );
        require(&positive, |v| v.is_finite() && v > 0.0, "be > 0")?;
        require(
            &fields!("servo", self, [approach_fraction]),
            |v| (0.0..=1.0).contains(&v),
            "lie in 0 … 1",
        )?;
        let non_negative = fields!(
            "servo",
            self,
            [
                dwell_s,
                stale_margin_ms,
                settle_s,
                predicted_stand_off_sigmas,
                min_correction_mm,
                min_correction_deg,
                bias_average_s,
                bias_wait_s,
                approach_min_mm,
                approach_margin_sigmas,
                approach_min_deg,
            ]
        );
        require(&non_negative, |v| v.is_finite() && v >= 0.0, "be ≥ 0")?;
        self.tracking.check()
    }
}

/// The tracking-only servo, per pose sample: the loop before encoders,
/// kept so the two can be compared on the same runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingServoConfig {
    /// Share of the measured translation/rotation error corrected per pose
    /// sample: `q_cmd ← q_cmd + gain · (q* − q̂)`.
    pub gain: f64,
    /// Share of the measured insertion error moved into the insertion bias
    /// per tip reading (insertion is otherwise open loop).
    pub insertion_gain: f64,
    /// How long the insertion command must have rested at its goal before a
    /// tip reading may correct it (s): readings taken while the drive still
    /// moves would wind the correction up.
    pub insertion_settle_s: f64,
    /// Weight of each new measurement in the smoothed joints the predicted
    /// tip error is computed from (1 = no smoothing).
    pub smoothing: f64,
    /// The same for insertion, per tip reading: tip readings are sparse, so
    /// each one weighs more.
    pub insertion_smoothing: f64,
    /// Largest translation or insertion step per setpoint (mm).
    pub max_step_mm: f64,
    /// Largest rotation step per setpoint (degrees).
    pub max_step_deg: f64,
}

impl Default for TrackingServoConfig {
    fn default() -> Self {
        Self {
            gain: 0.05,
            insertion_gain: 0.3,
            insertion_settle_s: 0.2,
            smoothing: 0.1,
            insertion_smoothing: 0.5,
            max_step_mm: 0.25,
            max_step_deg: 0.25,
        }
    }
}

impl TrackingServoConfig {
    /// Refuses tracking-servo settings that make no sense, naming the field.
    pub fn check(&self) -> Result<(), SettingError> {
        require(
            &fields!("servo.tracking", self, [max_step_mm, max_step_deg]),
            |v| v.is_finite() && v > 0.0,
            "be > 0",
        )?;
        require(
            &fields!(
                "servo.tracking",
                self,
                [gain, insertion_gain, smoothing, insertion_smoothing]
            ),
            |v| (0.0..=1.0).contains(&v),
            "lie in 0 … 1",
        )?;
        require(
            &fields!("servo.tracking", self, [insertion_settle_s]),
            |v| v.is_finite() && v >= 0.0,
            "be ≥ 0",
        )
    }
}
