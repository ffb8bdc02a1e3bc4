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

use serde::{Deserialize, Serialize};

use crate::kinematics::ExitAngle;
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
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            exit_angle_deg: 45.0,
            anatomy: Anatomy::default(),
            limits: JointLimitsDeg::default(),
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

impl RobotConfig {
    /// Parses a configuration; fields left out keep the seed's defaults, and the
    /// result is checked to make a robot.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: RobotConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        config.robot()?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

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
    fn negative_anatomy_names_the_field() {
        let err = RobotConfig::from_toml_str("[anatomy]\nprobe_radius_mm = -1.0\n").unwrap_err();
        assert!(err.to_string().contains("anatomy.probe_radius_mm"), "{err}");
    }

    #[test]
    fn configuration_round_trips_through_toml() {
        let mut c = RobotConfig::default();
        c.limits.rotation_deg = Some([-12.5, 12.5]);
        assert_eq!(RobotConfig::from_toml_str(&c.to_toml_string()).unwrap(), c);
    }
}
