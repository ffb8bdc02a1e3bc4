//! The robot configuration (TOML, design §7), with the seed's defaults built in.
//!
//! ```toml
//! exit_angle_deg = 45.0
//!
//! [anatomy]                  # the workspace follows from these …
//! prostate_diameter_mm = 40.0
//! probe_radius_mm = 15.0
//! rectal_wall_mm = 5.0
//!
//! [limits]                   # … unless a limit is given here (each optional)
//! translation_mm = [0.0, 40.0]
//! rotation_deg = [-26.565, 26.565]
//! insertion_mm = [28.284, 84.853]
//! ```

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::kinematics::ExitAngle;
use crate::settings::{SettingError, require};
use crate::workspace::{JointRange, Robot, Workspace};

/// The anatomy the workspace is derived from (the seed's §"workspace").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Anatomy {
    /// Prostate diameter `D` (mm): the translation range, and the depth range
    /// the needle must cover.
    pub prostate_diameter_mm: f64,
    /// Radius `r` of the transrectal probe carrying the needle (mm).
    pub probe_radius_mm: f64,
    /// Rectal wall thickness `w` between probe and prostate (mm).
    pub rectal_wall_mm: f64,
}

impl Default for Anatomy {
    fn default() -> Self {
        Self {
            prostate_diameter_mm: 40.0,
            probe_radius_mm: 15.0,
            rectal_wall_mm: 5.0,
        }
    }
}

/// Explicit joint limits; a limit left out is derived from the anatomy.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimitsDeg {
    /// `[lo, hi]` translation from home (mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translation_mm: Option<[f64; 2]>,
    /// `[lo, hi]` rotation from home (degrees).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation_deg: Option<[f64; 2]>,
    /// `[lo, hi]` insertion (mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub insertion_mm: Option<[f64; 2]>,
}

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

/// The fastest encoder rate the simulated plant runs and the controller's
/// history is sized for (Hz).
pub const MAX_ENCODER_RATE_HZ: f64 = 2000.0;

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

/// The simulated robot and scanner (tracker-feed `sim`): what a real robot
/// and tracker get wrong. Joint triples are (translation mm, rotation °,
/// insertion mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Seed of the true robot's pose and marker placement, and of the noise.
    pub seed: u64,
    /// Markers on the end-effector (3–16).
    pub markers: usize,
    /// Actuator scale error: actual = scale · command + offset.
    pub scale: [f64; 3],
    /// Actuator offset error (mm, °, mm).
    pub offset: [f64; 3],
    /// Backlash (dead band) of each drive (mm, °, mm).
    pub backlash: [f64; 3],
    /// First-order lag of each joint behind its motor (s): the
    /// transmission's compliance; the encoders do not see it.
    pub lag_s: f64,
    /// First-order lag of each motor behind its command (s): the drive's
    /// own servo; the encoders see it.
    pub motor_lag_s: f64,
    /// Encoder readings per second (joint states); 0 for a robot without
    /// encoders.
    pub encoder_rate_hz: f64,
    /// Encoder resolution of translation and insertion (mm).
    pub encoder_resolution_mm: f64,
    /// Encoder resolution of rotation (°).
    pub encoder_resolution_deg: f64,
    /// Marker noise, σ per coordinate (mm).
    pub marker_noise_mm: f64,
    /// Share of marker readings missing.
    pub dropout_fraction: f64,
    /// Share of marker readings replaced by spikes.
    pub spike_fraction: f64,
    /// Spike size range (mm).
    pub spike_mm: [f64; 2],
    /// A tip reading (the needle seen on an image) with the first tracking
    /// sample at least this long after the one before (s); 0 never.
    pub tip_every_s: f64,
    /// Tip reading noise, σ per coordinate (mm).
    pub tip_noise_mm: f64,
    /// How far an injected `encoder-jump` moves a translation or insertion
    /// reading (mm).
    pub fault_jump_mm: f64,
    /// The same for rotation (°).
    pub fault_jump_deg: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            markers: 4,
            scale: [1.02, 0.985, 1.015],
            offset: [1.0, 1.0, -1.0],
            backlash: [0.2, 0.2, 0.15],
            lag_s: 0.03,
            motor_lag_s: 0.005,
            encoder_rate_hz: 1000.0,
            encoder_resolution_mm: 0.001,
            encoder_resolution_deg: 0.001,
            marker_noise_mm: 0.12,
            dropout_fraction: 0.01,
            spike_fraction: 0.005,
            spike_mm: [8.0, 15.0],
            tip_every_s: 0.05,
            tip_noise_mm: 0.2,
            fault_jump_mm: 5.0,
            fault_jump_deg: 5.0,
        }
    }
}

/// The robot configuration file's contents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Nominal exit angle of the needle from the axis (degrees). A calibration
    /// measures the real one, which then takes precedence.
    pub exit_angle_deg: f64,
    /// Anatomy the default limits follow from.
    pub anatomy: Anatomy,
    /// Explicit limits, each overriding the anatomy's.
    pub limits: JointLimitsDeg,
    /// The controller's servo.
    pub servo: ServoConfig,
    /// The pose service's gates.
    pub registration: RegistrationConfig,
    /// The controller's drive-fault bounds.
    pub faults: FaultsConfig,
    /// The simulated robot and scanner.
    pub plant: PlantConfig,
    /// Where the Z-frame (the calibration fiducial the navigation registers
    /// on the image) sits on the robot.
    pub zframe: ZFrameConfig,
    /// The navigation workflow's rule for drawing the needle back before a
    /// sideways motion.
    pub navigation: NavigationConfig,
    /// The needle in tissue (`[needle]`): absent, a straight needle in
    /// empty space, as every figure before it was measured.
    pub needle: Option<crate::needle::NeedleConfig>,
    /// A real robot's ros2_control driver (`--robot ros2`).
    pub ros2: crate::external::Ros2RobotConfig,
    /// A live tracker's tools (`--tracker igtl:…`).
    pub tracker: crate::external::TrackerConfig,
    /// The OpenIGTLink server's deadlines.
    pub igtl: IgtlConfig,
    /// Who may command over a network (`[security]`).
    pub security: crate::SecurityConfig,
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

/// The Z-frame's mechanical place on the robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZFrameConfig {
    /// `robot_from_zframe`, the 4×4 homogeneous matrix row by row (mm).
    pub robot_from_zframe: [[f64; 4]; 4],
}

impl Default for ZFrameConfig {
    fn default() -> Self {
        Self {
            robot_from_zframe: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
        }
    }
}

/// How far a rigid transform's rotation may be from orthonormal (and a
/// homogeneous row from `0 0 0 1`) and still count as one, wherever one is
/// read: a calibration file, a configuration, the navigation's CLB_ (whose
/// float32 carries about 7 digits; a file written by hand to 6 decimals
/// is off by about 1e-6). 1e-4 of a rotation is 0.006°.
pub const RIGID_TOLERANCE: f64 = 1e-4;

/// The rigid transform of a homogeneous matrix's top three rows, or why it
/// is not one: every value finite, the rotation orthonormal, its
/// determinant +1.
pub fn rigid_from_rows(rows: &[[f64; 4]; 3]) -> Result<Isometry3<f64>, String> {
    if rows.iter().flatten().any(|v| !v.is_finite()) {
        return Err("the matrix has a value that is not finite".into());
    }
    let r = Matrix3::from_fn(|i, j| rows[i][j]);
    let off = (r.transpose() * r - Matrix3::identity()).abs().max();
    if off > RIGID_TOLERANCE {
        return Err(format!(
            "the rotation is not orthonormal (RᵀR differs from I by {off:.2e})"
        ));
    }
    let det = r.determinant();
    if det < 0.0 {
        return Err(format!(
            "the rotation has determinant {det:.4}: a reflection, not a rotation"
        ));
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Isometry3::from_parts(
        Translation3::new(rows[0][3], rows[1][3], rows[2][3]),
        rotation,
    ))
}

impl ZFrameConfig {
    /// `robot_from_zframe` as a rigid transform.
    pub fn robot_from_zframe(&self) -> Result<Isometry3<f64>, ConfigError> {
        let m = self.robot_from_zframe;
        let invalid = |reason: String| ConfigError::Invalid {
            field: "zframe.robot_from_zframe",
            reason,
        };
        if m[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(invalid(format!(
                "the last row is {:?}; a rigid transform's is [0, 0, 0, 1]",
                m[3]
            )));
        }
        rigid_from_rows(&[m[0], m[1], m[2]]).map_err(invalid)
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            exit_angle_deg: 45.0,
            anatomy: Anatomy::default(),
            limits: JointLimitsDeg::default(),
            servo: ServoConfig::default(),
            registration: RegistrationConfig::default(),
            faults: FaultsConfig::default(),
            plant: PlantConfig::default(),
            zframe: ZFrameConfig::default(),
            navigation: NavigationConfig::default(),
            needle: None,
            ros2: crate::external::Ros2RobotConfig::default(),
            tracker: crate::external::TrackerConfig::default(),
            igtl: IgtlConfig::default(),
            security: crate::SecurityConfig::default(),
        }
    }
}

/// A configuration that cannot be used; `field` is the TOML path of the culprit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Not valid TOML, or a field of the wrong type or name. The message from
    /// the TOML parser names the line, the column and the field.
    #[error("{0}")]
    Parse(String),
    /// A value that parses but makes no robot.
    #[error("field `{field}`: {reason}")]
    Invalid {
        /// TOML path of the field, e.g. `limits.rotation_deg`.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
}

impl From<SettingError> for ConfigError {
    fn from(e: SettingError) -> Self {
        ConfigError::Invalid {
            field: e.field,
            reason: e.reason,
        }
    }
}

/// A configuration file that cannot be read or used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("robot configuration {path}: {problem}")]
pub struct ConfigFileError {
    /// The file.
    pub path: String,
    /// What is wrong (I/O, TOML with line and column, or a field).
    pub problem: String,
}

impl RobotConfig {
    /// Reads the configuration file at `path`, or the seed's defaults for `None`.
    pub fn read_file(path: Option<&std::path::Path>) -> Result<Self, ConfigFileError> {
        let Some(path) = path else {
            return Ok(Self::default());
        };
        let fail = |problem: String| ConfigFileError {
            path: path.display().to_string(),
            problem,
        };
        use std::io::Read;
        /// A configuration is a few hundred bytes; a file far larger is not one.
        const MAX_BYTES: u64 = 1 << 20;
        let mut text = String::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_BYTES + 1).read_to_string(&mut text))
            .map_err(|e| fail(format!("cannot read: {e}")))?;
        if text.len() as u64 > MAX_BYTES {
            return Err(fail(format!(
                "larger than {MAX_BYTES} bytes: not a robot configuration"
            )));
        }
        Self::from_toml_str(&text).map_err(|e| fail(e.to_string()))
    }

    /// Parses a configuration; fields left out keep the seed's defaults, and the
    /// result is checked to make a robot.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: RobotConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        config.robot()?;
        config.check_loop_settings()?;
        config.check_fault_settings()?;
        config.zframe.robot_from_zframe()?;
        if let Some(needle) = &config.needle {
            needle.check()?;
        }
        config.ros2.check()?;
        config.tracker.check()?;
        config.security.check()?;
        Ok(config)
    }

    /// Refuses fault bounds that make no sense.
    fn check_fault_settings(&self) -> Result<(), ConfigError> {
        let f = &self.faults;
        let positive = [
            ("faults.following_error_mm", f.following_error_mm),
            ("faults.following_error_deg", f.following_error_deg),
            ("faults.following_time_ms", f.following_time_ms),
            ("faults.freeze_ms", f.freeze_ms),
            ("faults.encoder_loss_ms", f.encoder_loss_ms),
            ("faults.jump_mm", f.jump_mm),
            ("faults.jump_deg", f.jump_deg),
            ("faults.start_up_answer_ms", f.start_up_answer_ms),
            ("faults.start_up_step_mm", f.start_up_step_mm),
            ("faults.start_up_step_deg", f.start_up_step_deg),
            ("faults.start_up_step_ms", f.start_up_step_ms),
            ("faults.command_watchdog_ms", f.command_watchdog_ms),
            ("igtl.first_message_ms", self.igtl.first_message_ms),
            ("igtl.message_ms", self.igtl.message_ms),
            ("igtl.stalled_ms", self.igtl.stalled_ms),
            ("igtl.handshake_ms", self.igtl.handshake_ms),
        ];
        require(&positive, |v| v.is_finite() && v > 0.0, "be > 0")?;
        let stale_ms = self.servo.encoder_stale_ms;
        if f.encoder_loss_ms <= stale_ms {
            return Err(ConfigError::Invalid {
                field: "faults.encoder_loss_ms",
                reason: format!(
                    "{} ms must exceed servo.encoder_stale_ms ({stale_ms} ms): a gap holds before it is a fault",
                    f.encoder_loss_ms
                ),
            });
        }
        Ok(())
    }

    /// Refuses servo, gate and plant settings that make no sense.
    fn check_loop_settings(&self) -> Result<(), ConfigError> {
        let s = &self.servo;
        let g = &self.registration;
        let p = &self.plant;
        let t = &s.tracking;
        let positive = [
            ("servo.tracking.max_step_mm", t.max_step_mm),
            ("servo.tracking.max_step_deg", t.max_step_deg),
            ("servo.on_target_mm", s.on_target_mm),
            ("servo.target_timeout_s", s.target_timeout_s),
            ("servo.stale_timeout_ms", s.stale_timeout_ms),
            ("servo.max_speed_mm_s", s.max_speed_mm_s),
            ("servo.max_speed_deg_s", s.max_speed_deg_s),
            ("servo.max_decel_mm_s2", s.max_decel_mm_s2),
            ("servo.max_decel_deg_s2", s.max_decel_deg_s2),
            ("servo.still_mm", s.still_mm),
            ("servo.still_deg", s.still_deg),
            ("servo.bias_time_constant_s", s.bias_time_constant_s),
            ("servo.new_place_mm", s.new_place_mm),
            ("servo.new_place_deg", s.new_place_deg),
            ("servo.encoder_history_s", s.encoder_history_s),
            ("servo.encoder_stale_ms", s.encoder_stale_ms),
            ("plant.encoder_resolution_mm", p.encoder_resolution_mm),
            ("plant.encoder_resolution_deg", p.encoder_resolution_deg),
            ("registration.max_fre_mm", g.max_fre_mm),
            ("registration.max_base_offset_mm", g.max_base_offset_mm),
            ("registration.max_base_tilt_deg", g.max_base_tilt_deg),
            ("registration.max_marker_jump_mm", g.max_marker_jump_mm),
            (
                "registration.max_marker_speed_mm_s",
                g.max_marker_speed_mm_s,
            ),
            ("registration.jump_window_ms", g.jump_window_ms),
        ];
        require(&positive, |v| v.is_finite() && v > 0.0, "be > 0")?;
        let in_unit = [
            ("servo.tracking.gain", t.gain),
            ("servo.tracking.insertion_gain", t.insertion_gain),
            ("servo.tracking.smoothing", t.smoothing),
            ("servo.tracking.insertion_smoothing", t.insertion_smoothing),
            ("servo.approach_fraction", s.approach_fraction),
            ("plant.dropout_fraction", p.dropout_fraction),
            ("plant.spike_fraction", p.spike_fraction),
        ];
        require(&in_unit, |v| (0.0..=1.0).contains(&v), "lie in 0 … 1")?;
        let n = &self.navigation;
        let non_negative = [
            ("navigation.retract_past_mm", n.retract_past_mm),
            ("navigation.sideways_mm", n.sideways_mm),
            ("navigation.sideways_deg", n.sideways_deg),
            ("servo.dwell_s", s.dwell_s),
            ("servo.stale_margin_ms", s.stale_margin_ms),
            ("servo.settle_s", s.settle_s),
            (
                "servo.predicted_stand_off_sigmas",
                s.predicted_stand_off_sigmas,
            ),
            ("servo.min_correction_mm", s.min_correction_mm),
            ("servo.min_correction_deg", s.min_correction_deg),
            ("servo.bias_average_s", s.bias_average_s),
            ("servo.bias_wait_s", s.bias_wait_s),
            ("servo.approach_min_mm", s.approach_min_mm),
            ("servo.approach_margin_sigmas", s.approach_margin_sigmas),
            ("servo.approach_min_deg", s.approach_min_deg),
            ("servo.tracking.insertion_settle_s", t.insertion_settle_s),
            ("plant.lag_s", p.lag_s),
            ("plant.motor_lag_s", p.motor_lag_s),
            ("plant.tip_every_s", p.tip_every_s),
            ("plant.marker_noise_mm", p.marker_noise_mm),
            ("plant.tip_noise_mm", p.tip_noise_mm),
            ("plant.fault_jump_mm", p.fault_jump_mm),
            ("plant.fault_jump_deg", p.fault_jump_deg),
        ];
        require(&non_negative, |v| v.is_finite() && v >= 0.0, "be ≥ 0")?;
        if !(p.encoder_rate_hz.is_finite()
            && (0.0..=MAX_ENCODER_RATE_HZ).contains(&p.encoder_rate_hz))
        {
            return Err(ConfigError::Invalid {
                field: "plant.encoder_rate_hz",
                reason: format!(
                    "{} must lie in 0 … {MAX_ENCODER_RATE_HZ} Hz (0: no encoders)",
                    p.encoder_rate_hz
                ),
            });
        }
        if !crate::TOOL_MARKERS.contains(&p.markers) {
            return Err(ConfigError::Invalid {
                field: "plant.markers",
                reason: format!(
                    "{} markers; a tool has {} to {}",
                    p.markers,
                    crate::TOOL_MARKERS.start(),
                    crate::TOOL_MARKERS.end()
                ),
            });
        }
        if p.backlash
            .iter()
            .chain(&p.scale)
            .chain(&p.offset)
            .any(|v| !v.is_finite())
            || p.backlash.iter().any(|b| *b < 0.0)
        {
            return Err(ConfigError::Invalid {
                field: "plant.backlash",
                reason: "scale, offset and backlash must be finite, backlash ≥ 0".into(),
            });
        }
        Ok(())
    }

    /// The configuration as TOML text.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a RobotConfig always serialises")
    }

    /// The nominal exit angle.
    pub fn exit_angle(&self) -> Result<ExitAngle, ConfigError> {
        ExitAngle::from_degrees(self.exit_angle_deg).map_err(|e| ConfigError::Invalid {
            field: "exit_angle_deg",
            reason: e.to_string(),
        })
    }

    /// The configuration with the insertion's travel opened down to
    /// `[needle] park_mm` (0: the needle inside the end-effector), so that
    /// the needle aligns and retracts with its tip out of tissue, at the
    /// standoff ([`crate::needle::STANDOFF_MM`] short of the tissue). The
    /// configuration's own range still bounds where targets may lie (the
    /// caller checks them against it). Unchanged without `[needle]`.
    pub fn with_needle_travel(&self) -> Result<RobotConfig, ConfigError> {
        let Some(needle) = &self.needle else {
            return Ok(self.clone());
        };
        let range = self.robot()?.workspace().insertion_mm;
        let mut opened = self.clone();
        opened.limits.insertion_mm = Some([range.lo().min(needle.park_mm), range.hi()]);
        opened.robot()?;
        Ok(opened)
    }

    /// The robot with the nominal exit angle.
    pub fn robot(&self) -> Result<Robot, ConfigError> {
        self.robot_with_exit_angle(self.exit_angle()?)
    }

    /// The robot with a measured exit angle (from a calibration): the insertion
    /// limits that follow from the anatomy are computed with it, since the depth
    /// the needle must reach is fixed by the anatomy, not by the angle.
    pub fn robot_with_exit_angle(&self, exit_angle: ExitAngle) -> Result<Robot, ConfigError> {
        let derived = self.anatomy.workspace(exit_angle)?;
        let pick = |field: &'static str,
                    explicit: Option<[f64; 2]>,
                    to_internal: fn(f64) -> f64,
                    derived: JointRange| {
            match explicit {
                None => Ok(derived),
                Some([lo, hi]) => JointRange::new(to_internal(lo), to_internal(hi)).map_err(|_| {
                    ConfigError::Invalid {
                        field,
                        reason: format!("[{lo}, {hi}] is not a range: need finite lo ≤ hi"),
                    }
                }),
            }
        };
        let workspace = Workspace {
            translation_mm: pick(
                "limits.translation_mm",
                self.limits.translation_mm,
                |v| v,
                derived.translation_mm,
            )?,
            rotation_rad: pick(
                "limits.rotation_deg",
                self.limits.rotation_deg,
                f64::to_radians,
                derived.rotation_rad,
            )?,
            insertion_mm: pick(
                "limits.insertion_mm",
                self.limits.insertion_mm,
                |v| v,
                derived.insertion_mm,
            )?,
        };
        Ok(Robot::new(exit_angle, workspace))
    }
}

impl Anatomy {
    /// The seed's workspace for this anatomy: translation `0 … D`, rotation
    /// `±atan((D/2) / (r + w + D/2))`, insertion `(r + w)/sin a … (r + w + D)/sin a`.
    pub fn workspace(&self, exit_angle: ExitAngle) -> Result<Workspace, ConfigError> {
        for (field, value) in [
            ("anatomy.prostate_diameter_mm", self.prostate_diameter_mm),
            ("anatomy.probe_radius_mm", self.probe_radius_mm),
            ("anatomy.rectal_wall_mm", self.rectal_wall_mm),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ConfigError::Invalid {
                    field,
                    reason: format!("{value} must be a finite length ≥ 0 mm"),
                });
            }
        }
        let d = self.prostate_diameter_mm;
        let near = self.probe_radius_mm + self.rectal_wall_mm;
        let rotation = (d / 2.0).atan2(near + d / 2.0);
        let sin_a = exit_angle.radians().sin();
        let range = |lo, hi| JointRange::new(lo, hi).expect("anatomy checked finite and ≥ 0");
        Ok(Workspace {
            translation_mm: range(0.0, d),
            rotation_rad: range(-rotation, rotation),
            insertion_mm: range(near / sin_a, (near + d) / sin_a),
        })
    }
}

/// The built-in targets of the embedded default, in robot coordinates (mm):
/// four across the seed's workspace and one out of its reach (rotation 45°,
/// beyond the ±26.6° limit). `guidance run` runs them when given no targets,
/// and the benchmark servos on the first.
pub const BUILT_IN_TARGETS: [(u32, [f64; 3]); 5] = [
    (1, [-40.0, 0.0, 50.0]),
    (2, [-30.0, 8.0, 45.0]),
    (3, [-40.0, -40.0, 60.0]),
    (4, [-50.0, -15.0, 70.0]),
    (5, [-25.0, 0.0, 55.0]),
];

#[cfg(test)]
mod tests {
    #[test]
    fn a_needle_section_parses_with_its_layers_and_a_bad_field_is_named() {
        use crate::needle::CurvatureProfile;
        assert_eq!(RobotConfig::default().needle, None);
        let c = RobotConfig::from_toml_str(
            "[needle]\ncurvature_per_mm = 0.003\nlayers = [{ from_mm = 10.0, curvature_per_mm = 0.001 }]\n",
        )
        .unwrap();
        let n = c.needle.expect("[needle] given");
        assert_eq!(n.curvature_per_mm, 0.003);
        assert_eq!(n.tissue_entry_mm, 21.2);
        assert_eq!(
            n.mean_profile(),
            CurvatureProfile::new(vec![(0.0, 0.003), (10.0, 0.001)])
        );
        let typo = RobotConfig::from_toml_str("[needle]\nbevel = 0.0\n").unwrap_err();
        assert!(typo.to_string().contains("bevel"), "{typo}");
        let zero = RobotConfig::from_toml_str("[needle]\nimage_every_s = 0.0\n").unwrap_err();
        assert!(zero.to_string().contains("needle.image_every_s"), "{zero}");
    }

    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn the_seed_reaches_every_built_in_target_but_the_one_at_45_degrees() {
        let robot = RobotConfig::default().robot().unwrap();
        let reached: Vec<bool> = BUILT_IN_TARGETS
            .iter()
            .map(|(_, p)| robot.reach(&nalgebra::Point3::from(*p)).is_ok())
            .collect();
        // Target 3, (−40, −40, 60), lies at 45° of rotation.
        assert_eq!(reached, [true, true, false, true, true]);
    }

    #[test]
    fn seed_defaults_give_the_seed_workspace() {
        let robot = RobotConfig::default().robot().unwrap();
        let w = robot.workspace();
        assert_eq!((w.translation_mm.lo(), w.translation_mm.hi()), (0.0, 40.0));
        assert_relative_eq!(w.rotation_rad.hi().to_degrees(), 26.565, epsilon = 5e-4);
        assert_relative_eq!(w.rotation_rad.lo(), -w.rotation_rad.hi());
        assert_relative_eq!(w.insertion_mm.lo(), 28.284, epsilon = 5e-4);
        assert_relative_eq!(w.insertion_mm.hi(), 84.853, epsilon = 5e-4);
        assert_relative_eq!(robot.exit_angle().degrees(), 45.0);
    }

    #[test]
    fn empty_file_is_the_seed_configuration() {
        assert_eq!(
            RobotConfig::from_toml_str("").unwrap(),
            RobotConfig::default()
        );
    }

    #[test]
    fn explicit_limit_overrides_only_its_joint() {
        let c = RobotConfig::from_toml_str("[limits]\nrotation_deg = [-10.0, 20.0]\n").unwrap();
        let w = *c.robot().unwrap().workspace();
        assert_relative_eq!(w.rotation_rad.lo().to_degrees(), -10.0, epsilon = 1e-12);
        assert_relative_eq!(w.rotation_rad.hi().to_degrees(), 20.0, epsilon = 1e-12);
        assert_relative_eq!(w.insertion_mm.hi(), 84.853, epsilon = 5e-4);
    }

    #[test]
    fn inverted_limits_name_the_field() {
        let err =
            RobotConfig::from_toml_str("[limits]\ninsertion_mm = [80.0, 30.0]\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "field `limits.insertion_mm`: [80, 30] is not a range: need finite lo ≤ hi"
        );
    }

    #[test]
    fn unknown_field_is_an_error_with_its_line() {
        let err =
            RobotConfig::from_toml_str("exit_angle_deg = 45.0\nexit_angel = 3\n").unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("line 2") && text.contains("exit_angel"),
            "{text}"
        );
    }

    #[test]
    fn bad_exit_angle_names_the_field() {
        let err = RobotConfig::from_toml_str("exit_angle_deg = 0.0\n").unwrap_err();
        assert!(
            err.to_string().starts_with("field `exit_angle_deg`"),
            "{err}"
        );
    }

    #[test]
    fn the_navigation_rule_is_read_and_checked() {
        let c = RobotConfig::from_toml_str("[navigation]\nretract_past_mm = 2.0\n").unwrap();
        assert_eq!(c.navigation.retract_past_mm, 2.0);
        assert_eq!(
            c.navigation.sideways_mm, 0.05,
            "the rest keep their defaults"
        );
        let err = RobotConfig::from_toml_str("[navigation]\nsideways_deg = -1\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "field `navigation.sideways_deg`: -1 must be ≥ 0"
        );
    }

    #[test]
    fn negative_anatomy_names_the_field() {
        let err = RobotConfig::from_toml_str("[anatomy]\nprobe_radius_mm = -1.0\n").unwrap_err();
        assert!(err.to_string().contains("anatomy.probe_radius_mm"), "{err}");
    }

    #[test]
    fn loop_settings_out_of_range_name_the_field() {
        let err = RobotConfig::from_toml_str("[servo.tracking]\ngain = 1.5\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "field `servo.tracking.gain`: 1.5 must lie in 0 … 1"
        );
        let err = RobotConfig::from_toml_str("[servo]\nmax_speed_mm_s = -3\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "field `servo.max_speed_mm_s`: -3 must be > 0"
        );
        let err = RobotConfig::from_toml_str("[plant]\nencoder_rate_hz = 5000\n").unwrap_err();
        assert!(
            err.to_string().starts_with("field `plant.encoder_rate_hz`"),
            "{err}"
        );
        let err = RobotConfig::from_toml_str("[servo]\nstale_timeout_ms = 0\n").unwrap_err();
        assert!(
            err.to_string()
                .starts_with("field `servo.stale_timeout_ms`"),
            "{err}"
        );
        let err = RobotConfig::from_toml_str("[plant]\nmarkers = 17\n").unwrap_err();
        assert!(
            err.to_string().starts_with("field `plant.markers`"),
            "{err}"
        );
        let err = RobotConfig::from_toml_str("[plant]\nlag = 0.1\n").unwrap_err();
        assert!(err.to_string().contains("unknown field `lag`"), "{err}");
    }

    #[test]
    fn configuration_round_trips_through_toml() {
        let mut c = RobotConfig::default();
        c.limits.rotation_deg = Some([-12.5, 12.5]);
        assert_eq!(RobotConfig::from_toml_str(&c.to_toml_string()).unwrap(), c);
    }

    #[test]
    fn the_zframe_is_read_and_must_be_rigid() {
        let c = RobotConfig::from_toml_str(
            "[zframe]\nrobot_from_zframe = [[1,0,0,5],[0,1,0,0],[0,0,1,-2],[0,0,0,1]]\n",
        )
        .unwrap();
        let t = c.zframe.robot_from_zframe().unwrap();
        assert_eq!(t.translation.vector, nalgebra::Vector3::new(5.0, 0.0, -2.0));
        let e = RobotConfig::from_toml_str(
            "[zframe]\nrobot_from_zframe = [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("field `zframe.robot_from_zframe`: the rotation is not orthonormal"),
            "{e}"
        );
        let e = RobotConfig::from_toml_str(
            "[zframe]\nrobot_from_zframe = [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("the last row is [0.0, 0.0, 1.0, 1.0]"), "{e}");
    }

    #[test]
    fn the_travel_opens_to_the_park_with_a_needle_and_not_without() {
        let plain = RobotConfig::default();
        assert_eq!(plain.with_needle_travel().unwrap(), plain);
        let needled = RobotConfig::from_toml_str("[needle]\npark_mm = 5.0\n").unwrap();
        let opened = needled.with_needle_travel().unwrap();
        let range = opened.robot().unwrap().workspace().insertion_mm;
        let seed = plain.robot().unwrap().workspace().insertion_mm;
        assert_eq!((range.lo(), range.hi()), (5.0, seed.hi()));
    }
}
