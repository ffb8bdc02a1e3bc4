//! The bounds the loop judges its inputs by: `[registration]`'s gates,
//! `[faults]`, `[igtl]`'s deadlines and `[navigation]`'s retract rule.

use super::*;

/// The pose service's gates: estimates beyond them are refused with a status.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegistrationConfig {
    /// Largest fiducial registration error of a usable fit (mm).
    pub max_fre_mm: f64,
    /// Largest off-axis offset of the end-effector before the base counts as
    /// moved against the scanner (mm).
    pub max_base_offset_mm: f64,
    /// Largest tilt of the end-effector off the axis before the base counts
    /// as moved (degrees).
    pub max_base_tilt_deg: f64,
    /// Largest distance a marker may be from where it was in the last usable
    /// sample (mm), beyond what it can have travelled since (see
    /// `max_marker_speed_mm_s`); further is a jump (a reflection, a swapped
    /// marker) and the sample is refused.
    pub max_marker_jump_mm: f64,
    /// The fastest a marker can move with the robot (mm/s): between samples
    /// `Δt` apart a marker may move this times `Δt` more than the jump bound,
    /// so a slow tracker watching the robot move is not taken for spikes.
    pub max_marker_speed_mm_s: f64,
    /// How long the last usable sample serves as the jump gate's reference
    /// (ms); after a longer gap the robot may really have moved that far.
    pub jump_window_ms: f64,
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        Self {
            max_fre_mm: 1.0,
            max_base_offset_mm: 2.0,
            max_base_tilt_deg: 1.0,
            max_marker_jump_mm: 5.0,
            max_marker_speed_mm_s: 400.0,
            jump_window_ms: 100.0,
        }
    }
}

impl RegistrationConfig {
    /// Refuses gates that make no sense, naming the field.
    pub fn check(&self) -> Result<(), SettingError> {
        let positive = fields!(
            "registration",
            self,
            [
                max_fre_mm,
                max_base_offset_mm,
                max_base_tilt_deg,
                max_marker_jump_mm,
                max_marker_speed_mm_s,
                jump_window_ms,
            ]
        );
        require(&positive, |v| v.is_finite() && v > 0.0, "be > 0")
    }
}

/// The controller's drive-fault detection (design §9): each bound is what a
/// healthy drive never exceeds, so a run without faults never trips one.
/// Lengths are for translation and insertion, angles for rotation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultsConfig {
    /// Whether the motion rules (stall, freeze, loss, jump) run; the drives'
    /// own flags (not ready, limit) are always heeded. For a robot whose
    /// drives are known to follow in ways the rules do not expect.
    pub detect_motion_faults: bool,
    /// A reading further than this from its setpoint (mm) …
    pub following_error_mm: f64,
    /// … or this (°) …
    pub following_error_deg: f64,
    /// … for this long is a stall (ms): a motor that does not follow.
    pub following_time_ms: f64,
    /// A reading that is a repeat of its sensor's last sample while a
    /// motion is commanded, for this long, is frozen (ms).
    pub freeze_ms: f64,
    /// No complete reading for this long is a lost encoder (ms); shorter
    /// gaps only hold (`servo.encoder_stale_ms`).
    pub encoder_loss_ms: f64,
    /// A reading that moved further than the fastest command could in the
    /// interval, by more than this (mm), has jumped.
    pub jump_mm: f64,
    /// The same for rotation (°).
    pub jump_deg: f64,
    /// How long a START_UP waits for the drives to answer (ms): their
    /// self-test's six steps included.
    pub start_up_answer_ms: f64,
    /// Whether START_UP tests the drives as a real robot's homing does:
    /// each joint steps a little and back, and one whose reading does not
    /// follow answers NOT_READY, naming it.
    pub start_up_test: bool,
    /// The self-test's step of translation and insertion (mm) …
    pub start_up_step_mm: f64,
    /// … and of rotation (°).
    pub start_up_step_deg: f64,
    /// How long each step has for the reading to follow it (ms).
    pub start_up_step_ms: f64,
    /// A motion no setpoint follows for this long is held where the motors
    /// are, by the drive host (ms): the controller stopped or hung. Longer
    /// than the slowest tracking's step (1 Hz), so a servo that waits for
    /// its next pose is not held.
    pub command_watchdog_ms: f64,
}

impl Default for FaultsConfig {
    fn default() -> Self {
        Self {
            detect_motion_faults: true,
            following_error_mm: 2.0,
            following_error_deg: 2.0,
            following_time_ms: 100.0,
            freeze_ms: 50.0,
            encoder_loss_ms: 250.0,
            jump_mm: 2.0,
            jump_deg: 2.0,
            start_up_answer_ms: 3000.0,
            start_up_test: true,
            start_up_step_mm: 0.5,
            start_up_step_deg: 0.5,
            start_up_step_ms: 300.0,
            command_watchdog_ms: 1500.0,
        }
    }
}

impl FaultsConfig {
    /// Refuses fault bounds that make no sense, naming the field; `servo`
    /// for the one bound judged against it (a gap holds before it is a
    /// fault).
    pub fn check(&self, servo: &ServoConfig) -> Result<(), SettingError> {
        let positive = fields!(
            "faults",
            self,
            [
                following_error_mm,
                following_error_deg,
                following_time_ms,
                freeze_ms,
                encoder_loss_ms,
                jump_mm,
                jump_deg,
                start_up_answer_ms,
                start_up_step_mm,
                start_up_step_deg,
                start_up_step_ms,
                command_watchdog_ms,
            ]
        );
        require(&positive, |v| v.is_finite() && v > 0.0, "be > 0")?;
        let stale_ms = servo.encoder_stale_ms;
        if self.encoder_loss_ms <= stale_ms {
            return Err(SettingError {
                field: "faults.encoder_loss_ms",
                reason: format!(
                    "{} ms must exceed servo.encoder_stale_ms ({stale_ms} ms): a gap holds before it is a fault",
                    self.encoder_loss_ms
                ),
            });
        }
        Ok(())
    }
}

/// How long an OpenIGTLink connection may hold a slot without doing its
/// part (`[igtl]`): one that has not shown itself, a message that does not
/// finish, or a send its peer does not take is closed when its bound
/// passes, so that idle or hostile connections cannot keep the slots a
/// navigation and its viewers need.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IgtlConfig {
    /// A connection to the control port sends its first command within
    /// this (ms). A viewer that only reads is never idle.
    pub first_message_ms: f64,
    /// A message whose first byte has come is whole within this (ms).
    pub message_ms: f64,
    /// A client whose send queue has not drained for this long is stalled
    /// (ms), whatever its size.
    pub stalled_ms: f64,
    /// A TLS client's handshake is done within this (ms), or it is closed:
    /// one that never finishes holds no slot for long.
    pub handshake_ms: f64,
}

impl Default for IgtlConfig {
    fn default() -> Self {
        Self {
            first_message_ms: 2000.0,
            message_ms: 2000.0,
            stalled_ms: 3000.0,
            handshake_ms: 2000.0,
        }
    }
}

impl IgtlConfig {
    /// Refuses bounds that make no sense, naming the field.
    pub fn check(&self) -> Result<(), SettingError> {
        require(
            &fields!(
                "igtl",
                self,
                [first_message_ms, message_ms, stalled_ms, handshake_ms]
            ),
            |v| v.is_finite() && v > 0.0,
            "be > 0",
        )
    }
}

/// When the navigation workflow retracts the needle before it moves the
/// robot sideways: the needle is in (seen more than `retract_past_mm` past
/// the least insertion) and the motion changes translation by more than
/// `sideways_mm` or rotation by more than `sideways_deg`. A longer needle
/// guide wants a larger `retract_past_mm`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavigationConfig {
    /// Past the least insertion, the needle is out of its guide (mm).
    pub retract_past_mm: f64,
    /// A translation change above this is sideways (mm).
    pub sideways_mm: f64,
    /// A rotation change above this is sideways (°).
    pub sideways_deg: f64,
}

impl NavigationConfig {
    /// Whether the needle is in at `now` (past `least_insertion_mm` by more
    /// than `retract_past_mm`) and the motion to `to` would move it
    /// sideways: a motion that must draw it back first.
    pub fn needle_in_and_moving_sideways(
        &self,
        now: &crate::Joints,
        to: &crate::Joints,
        least_insertion_mm: f64,
    ) -> bool {
        now.insertion_mm > least_insertion_mm + self.retract_past_mm
            && ((to.translation_mm - now.translation_mm).abs() > self.sideways_mm
                || (to.rotation_rad - now.rotation_rad).abs().to_degrees() > self.sideways_deg)
    }

    /// Refuses bounds that make no sense, naming the field.
    pub fn check(&self) -> Result<(), SettingError> {
        require(
            &fields!(
                "navigation",
                self,
                [retract_past_mm, sideways_mm, sideways_deg]
            ),
            |v| v.is_finite() && v >= 0.0,
            "be ≥ 0",
        )
    }
}

impl Default for NavigationConfig {
    fn default() -> Self {
        Self {
            retract_past_mm: 0.5,
            sideways_mm: 0.05,
            sideways_deg: 0.05,
        }
    }
}
