//! The robot model: what the transrectal biopsy robot can do, in its own frame.
//!
//! The robot has three joints, `q = (t, θ, L)`: translation of the end-effector
//! along its axis, rotation about that axis, and insertion of the needle, which
//! leaves the axis at a fixed exit angle `a`. Everything here is in the robot
//! frame R of `design.md` §2: ẑ is the rotation axis (pointing toward positive
//! translation), the origin is the needle's exit point at the home pose, and at
//! home the needle lies in the x–z plane leaving toward −x.
//!
//! The key decision is that this crate is *pure*: no files, no clocks, no
//! globals. The controller, the simulated plant in tracker-feed and the tests all
//! use the same [`forward`] and [`inverse`], so a plant driven by a setpoint puts
//! the tip exactly where the controller predicted, up to the errors the plant is
//! told to add. Reading a configuration is parsing a string
//! ([`RobotConfig::from_toml_str`]); [`RobotConfig::read_file`] is the one
//! thin function that opens a file, for the binaries. Ground floor: it depends
//! on no crate of the workspace.
//!
//! Lengths are millimetres and angles radians throughout; the CLI and the TOML
//! file speak degrees, and the fields that do say so in their names.
//!
//! ```
//! use robot_model::{ExitAngle, Joints, RobotConfig, forward};
//! use nalgebra::Point3;
//!
//! let robot = RobotConfig::default().robot().unwrap();
//! // The seed's ground truth: target (−40, 0, 40) is t = 0, θ = 0, L = 40√2.
//! let q = robot.reach(&Point3::new(-40.0, 0.0, 40.0)).unwrap();
//! assert!((q.insertion_mm - 56.569).abs() < 1e-3);
//! let tip = forward(&q, robot.exit_angle());
//! assert!((tip - Point3::new(-40.0, 0.0, 40.0)).norm() < 1e-9);
//! ```
#![deny(missing_docs)]

mod config;
mod end_effector;
mod external;
mod kinematics;
pub mod needle;
mod security;
pub mod settings;
mod transmission;
mod workspace;

pub use config::{
    Anatomy, BUILT_IN_TARGETS, ConfigError, ConfigFileError, FaultsConfig, IgtlConfig,
    JointLimitsDeg, MAX_ENCODER_RATE_HZ, NavigationConfig, PlantSection, PlantTable,
    RIGID_TOLERANCE, RegistrationConfig, RobotConfig, ServoConfig, TrackingServoConfig,
    ZFrameConfig, rigid_from_homogeneous, rigid_from_rows,
};
pub use end_effector::{MeasuredJoints, measured_joints};
pub use external::{DriverJoint, Ros2RobotConfig, TrackerConfig, from_si, to_si};
pub use kinematics::{ExitAngle, ExitAngleError, Joints, OnAxis, forward, inverse, needle_frame};
pub use needle::NeedleConfig;
pub use security::SecurityConfig;
pub use settings::SettingError;
pub use transmission::{
    BiasChange, MotorPlace, SimpleTransmission, Transmission, TransmissionError,
    transmissions_by_joint,
};
pub use workspace::{Joint, JointRange, OutOfRange, RangeError, Refusal, Robot, Workspace};

/// How many markers a tracked tool may carry: three define a frame, and
/// sixteen is what a marker sample holds on the wire (shared-types'
/// `MIN_MARKERS..=MAX_MARKERS`, which a test holds to this).
pub const TOOL_MARKERS: std::ops::RangeInclusive<usize> = 3..=16;
