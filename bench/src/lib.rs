//! `guidance bench`: the same pipeline over iceoryx2, crossbeam, Unix sockets
//! and TCP, side by side in one run.
//!
//! Registration and the controller are the shipped loops
//! (`registration::service`, `controller::service`), written against the
//! transport seam of `transport::link`; the benchmark adds its own feed
//! load, monitors and ping-pong ([`stage`]) and the transports beside
//! iceoryx2 ([`transports`]). [`roles`] wires a stage to a transport, so a
//! stage process (`guidance bench-stage`) and a stage thread run the same
//! code, and [`raw`] is the minimal iceoryx2 ping-pong the floor is compared
//! with. Every stage derives the same simulated robot, calibration, samples
//! and target from one seed ([`Setup`]), so they need no files to agree.
//! [`command`] is the command itself: `guidance bench` and its stages are
//! thin calls into it.
//!
//! One job: the transport benchmark. It stands on the process crates (their
//! loops are what it measures) and on the ground floor; only `guidance`
//! stands on it.

pub mod command;
pub mod plot;
pub mod raw;
pub mod roles;
pub mod stage;
pub mod summary;
pub mod transports;

use controller::servo::{Controller, Options, ServoMode, TargetSpec};
use formats::calibration::Calibration;
use nalgebra::Point3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use registration::{PoseEstimator, Registrar};
use robot_model::{ConfigError, ExitAngle, ExitAngleError, Joints, Robot};
use shared_types::wire::{MarkerSample, TooManyMarkers};
use simulator::SimulatedConfig;
use simulator::plant::Simulation;
use simulator::synthetic::SyntheticRobot;

/// Distinct marker samples the feed cycles through.
const SAMPLE_POOL: usize = 2000;
/// Seconds between the pool's samples when it is simulated.
const POOL_DT_S: f64 = 0.001;

/// Why the benchmark's robot cannot be set up.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The configuration is refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The exit angle is refused.
    #[error(transparent)]
    ExitAngle(#[from] ExitAngleError),
    /// A sample has more markers than the payload holds.
    #[error(transparent)]
    Markers(#[from] TooManyMarkers),
}

/// What every stage of a benchmark run agrees on.
pub struct Setup {
    /// The simulated robot's true calibration (the benchmark measures time,
    /// not accuracy, so it skips the calibration step).
    pub calibration: Calibration,
    /// The seed's configuration, with a target that never ends so that the
    /// controller servos for the whole run.
    pub config: SimulatedConfig,
    /// The samples the feed cycles through: the plant's faults included, so
    /// registration refuses some as it would in use.
    pub samples: Vec<MarkerSample>,
    /// The one target.
    pub target: TargetSpec,
}

impl Setup {
    /// The set-up for robots with `markers` markers.
    pub fn new(markers: usize) -> Result<Self, SetupError> {
        let mut config = SimulatedConfig::defaults();
        config.plant.markers = markers;
        config.servo.target_timeout_s = 1e9;
        config.servo.dwell_s = 1e9;
        let plant = config.plant;
        let mut rng = StdRng::seed_from_u64(plant.seed);
        let robot = SyntheticRobot::random(
            &mut rng,
            markers,
            ExitAngle::from_degrees(config.exit_angle_deg)?,
        );
        let calibration = robot.truth();
        let scanner_from_robot = calibration.scanner_from_robot;
        let mut sim = Simulation::new(robot, plant);
        // The robot moves over a good part of its workspace while the pool is
        // recorded, so the fits see varied poses.
        let samples = (0..SAMPLE_POOL)
            .map(|i| {
                let t = i as f64 * POOL_DT_S;
                let phase = std::f64::consts::TAU * t / (SAMPLE_POOL as f64 * POOL_DT_S);
                sim.command(&Joints {
                    translation_mm: 20.0 + 12.0 * phase.sin(),
                    rotation_rad: 0.3 * (2.0 * phase).sin(),
                    insertion_mm: 50.0 + 15.0 * phase.cos(),
                });
                sim.sample(POOL_DT_S, (t * 1e9) as u64, &mut rng).to_wire(0)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let (id, robot_mm) = robot_model::BUILT_IN_TARGETS[0];
        let robot_mm = Point3::from(robot_mm);
        Ok(Self {
            calibration,
            config,
            samples,
            target: TargetSpec {
                id,
                robot_mm,
                scanner_mm: scanner_from_robot * robot_mm,
            },
        })
    }

    /// Registration's estimator (one sample on its own).
    pub fn estimator(&self) -> PoseEstimator {
        PoseEstimator::new(&self.calibration, self.config.registration)
    }

    /// Registration as it ships: the estimator behind the stream gates.
    pub fn registrar(&self) -> Registrar {
        Registrar::new(&self.calibration, self.config.registration)
    }

    /// The robot: the configuration's limits with the calibration's exit angle.
    pub fn robot(&self) -> Result<Robot, SetupError> {
        Ok(self
            .config
            .robot_with_exit_angle(ExitAngle::from_radians(self.calibration.exit_angle_rad)?)?)
    }

    /// The controller, servoing on the target by tracking alone: the
    /// benchmark's robot has no encoders, and one setpoint per pose is what
    /// it measures.
    pub fn controller(&self) -> Result<Controller, SetupError> {
        Ok(Controller::new(
            self.robot()?,
            self.config.servo,
            Options {
                mode: ServoMode::Tracking,
                ..Options::default()
            },
            [self.target],
        ))
    }
}
