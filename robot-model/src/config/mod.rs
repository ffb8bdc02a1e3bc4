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
use crate::settings::{SettingError, fields, require};
use crate::workspace::{JointRange, Robot, Workspace};

mod bounds;
mod plant;
mod servo;
mod zframe;

pub use bounds::{FaultsConfig, IgtlConfig, NavigationConfig, RegistrationConfig};
pub use plant::{MAX_ENCODER_RATE_HZ, PlantSection, PlantTable};
pub use servo::{ServoConfig, TrackingServoConfig};
pub use zframe::{RIGID_TOLERANCE, ZFrameConfig, rigid_from_homogeneous, rigid_from_rows};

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

/// The robot configuration file's contents. `Plant` is the `[plant]`
/// section as the reader runs it: the simulator's checked settings
/// (`simulator::SimulatedConfig`), or, for a process that runs no
/// simulator, the table as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(
    deny_unknown_fields,
    default = "RobotConfig::defaults",
    bound(deserialize = "Plant: PlantSection")
)]
pub struct RobotConfig<Plant = PlantTable> {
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
    pub plant: Plant,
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

impl Default for RobotConfig {
    fn default() -> Self {
        Self::defaults()
    }
}

impl<Plant: PlantSection> RobotConfig<Plant> {
    /// The seed's defaults. (`Default` is [`RobotConfig`]'s alone, with the
    /// plant's table, so that `RobotConfig::default()` needs no annotation;
    /// the simulator's is `SimulatedConfig::defaults()`.)
    pub fn defaults() -> Self {
        Self {
            exit_angle_deg: 45.0,
            anatomy: Anatomy::default(),
            limits: JointLimitsDeg::default(),
            servo: ServoConfig::default(),
            registration: RegistrationConfig::default(),
            faults: FaultsConfig::default(),
            plant: Plant::default(),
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
    /// [`RobotConfig::read`] by a process that runs no simulator (as
    /// `HashMap::new` is `with_hasher` for the default hasher).
    pub fn read_file(path: Option<&std::path::Path>) -> Result<Self, ConfigFileError> {
        Self::read(path)
    }

    /// [`RobotConfig::parse`] by a process that runs no simulator.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        Self::parse(text)
    }
}

impl<Plant: PlantSection> RobotConfig<Plant> {
    /// Reads the configuration file at `path`, or the seed's defaults for `None`.
    pub fn read(path: Option<&std::path::Path>) -> Result<Self, ConfigFileError> {
        let Some(path) = path else {
            return Ok(Self::defaults());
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
        Self::parse(&text).map_err(|e| fail(e.to_string()))
    }

    /// Parses a configuration; fields left out keep the seed's defaults, and the
    /// result is checked to make a robot.
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        config.robot()?;
        config.servo.check()?;
        config.registration.check()?;
        config.plant.check()?;
        config.navigation.check()?;
        config.faults.check(&config.servo)?;
        config.igtl.check()?;
        config.zframe.robot_from_zframe()?;
        if let Some(needle) = &config.needle {
            needle.check()?;
        }
        config.ros2.check()?;
        config.tracker.check()?;
        config.security.check()?;
        Ok(config)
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
    pub fn with_needle_travel(&self) -> Result<Self, ConfigError> {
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
mod tests;
