//! The simulated robot and scanner of `tracker-feed sim` (design §5).
//!
//! Each drive turns the command into motion the way a real one does. The
//! motor follows the command with the drive's own first-order lag
//! (`motor_lag_s`), and its encoder reads it, to the encoder's resolution.
//! The joint then follows the motor through the transmission: scaled and
//! offset (`u = scale · motor + offset`), through a dead band of `backlash`
//! (the output moves only once the input has taken up the slack), and with
//! a first-order lag (`lag_s`). The scanner sees the markers at the true
//! pose with noise, dropouts and spikes, and every so often the needle tip.
//! So the encoders are precise but biased, open-loop control misses by the
//! actuator errors, and a servo that corrects the encoders by tracking
//! converges. With `[needle]`, the needle bends in tissue and the tissue
//! pushes the target ([`crate::tissue`]): the tip readings and the plant's
//! truth follow the bent tip against the displaced target. Pure: the caller
//! passes time steps and the random source.

use formats::feed::{FeedSample, RecordedJoints};
use nalgebra::Point3;
use rand::Rng;
use robot_model::{Joints, NeedleConfig};

use crate::PlantConfig;
use crate::faults::{FaultSpec, Injector, Reading, Struck};
use crate::synthetic::{MarkerNoise, SyntheticRobot, gaussian};
use crate::tissue::Tissue;

/// The drives: commanded joints in, encoder readings and true joints out.
#[derive(Debug, Clone, PartialEq)]
pub struct Drives {
    config: PlantConfig,
    command: Option<[f64; 3]>,
    motor: [f64; 3],
    /// The motors' speed over the last step (mm/s, rad/s, mm/s).
    motor_speed: [f64; 3],
    drive: [f64; 3],
    actual: [f64; 3],
    /// The plant's time since it started (s).
    elapsed_s: f64,
    faults: Injector,
}

/// Joint triples in internal units (mm, rad, mm) from the config's (mm, °, mm).
fn internal(v: [f64; 3]) -> [f64; 3] {
    [v[0], v[1].to_radians(), v[2]]
}

fn joints(v: [f64; 3]) -> Joints {
    Joints::from(v)
}

impl Drives {
    /// Drives with their motors at home (all encoders 0) and no command
    /// yet: the joints are where the transmission puts them from there
    /// (`offset`, the slack of the backlash centred).
    pub fn new(config: PlantConfig) -> Self {
        let at_home = internal(config.offset);
        Self {
            config,
            command: None,
            motor: [0.0; 3],
            motor_speed: [0.0; 3],
            drive: at_home,
            actual: at_home,
            elapsed_s: 0.0,
            faults: Injector::default(),
        }
    }

    /// The same drives, failing as `faults` say.
    pub fn with_faults(mut self, faults: &[FaultSpec]) -> Self {
        self.faults = Injector::new(faults);
        self
    }

    /// A new command; the drives move toward it from the next step.
    pub fn command(&mut self, q: &Joints) {
        self.command = Some(q.to_array());
    }

    /// Advances the drives by `dt_s` seconds.
    pub fn step(&mut self, dt_s: f64) {
        self.elapsed_s += dt_s;
        let Some(command) = self.command else {
            self.strike_faults();
            return;
        };
        let offset = internal(self.config.offset);
        let backlash = internal(self.config.backlash);
        let follow = |tau: f64| {
            if tau > 0.0 {
                1.0 - (-dt_s / tau).exp()
            } else {
                1.0
            }
        };
        let (motor_follow, joint_follow) =
            (follow(self.config.motor_lag_s), follow(self.config.lag_s));
        let jump = self.jump();
        for i in 0..3 {
            let before = self.motor[i];
            // A drive closes its position loop on its own encoder: one that
            // jumped puts the motor off the command by the jump. (Closed on
            // the truth, a START_UP that held at the jumped reading moved
            // the motor by the jump, and a stall followed.)
            let target = if self.faults.jumped(i) {
                command[i] - jump[i]
            } else {
                command[i]
            };
            // A stalled motor, one at its limit switch or one whose drive is
            // not ready does not follow; the transmission still settles.
            if !self.faults.holds_motor(i) {
                self.motor[i] += (target - self.motor[i]) * motor_follow;
            }
            if dt_s > 0.0 {
                self.motor_speed[i] = (self.motor[i] - before) / dt_s;
            }
            let input = self.config.scale[i] * self.motor[i] + offset[i];
            let half = backlash[i] / 2.0;
            if input - self.drive[i] > half {
                self.drive[i] = input - half;
            } else if self.drive[i] - input > half {
                self.drive[i] = input + half;
            }
            self.actual[i] += (self.drive[i] - self.actual[i]) * joint_follow;
        }
        self.strike_faults();
    }

    fn strike_faults(&mut self) {
        let speed = [
            self.motor_speed[0],
            self.motor_speed[1].to_degrees(),
            self.motor_speed[2],
        ];
        let e = self.encoders();
        let read = e.to_array();
        self.faults.step(self.elapsed_s, speed, read);
    }

    /// What the encoders send, the faults that struck applied.
    pub fn reading(&self) -> Reading {
        self.faults.read(self.encoders().to_array(), self.jump())
    }

    /// How far a jumped encoder reads off (mm, rad, mm).
    fn jump(&self) -> [f64; 3] {
        [
            self.config.fault_jump_mm,
            self.config.fault_jump_deg.to_radians(),
            self.config.fault_jump_mm,
        ]
    }

    /// The faults that struck so far.
    pub fn struck(&self) -> Vec<Struck> {
        self.faults.struck()
    }

    /// Where the motors truly are (mm, rad, mm), unquantised.
    pub fn motors(&self) -> [f64; 3] {
        self.motor
    }

    /// The motors' speed over the last step (mm/s, rad/s, mm/s).
    pub fn motor_speed(&self) -> [f64; 3] {
        self.motor_speed
    }

    /// What the encoders read: the motors, to the encoders' resolution.
    pub fn encoders(&self) -> Joints {
        let resolution = [
            self.config.encoder_resolution_mm,
            self.config.encoder_resolution_deg.to_radians(),
            self.config.encoder_resolution_mm,
        ];
        joints(std::array::from_fn(|i| {
            (self.motor[i] / resolution[i]).round() * resolution[i]
        }))
    }

    /// Where the joints truly are.
    pub fn actual(&self) -> Joints {
        joints(self.actual)
    }
}

/// The robot in the scanner, its drives, and the tracker watching it.
pub struct Simulation {
    robot: SyntheticRobot,
    drives: Drives,
    noise: MarkerNoise,
    tip_every_ns: u64,
    tip_noise_mm: f64,
    last_tip_ns: Option<u64>,
    seq: u64,
    /// The needle in tissue (`[needle]`); none: a straight needle in empty space.
    tissue: Option<Tissue>,
}

impl Simulation {
    /// A simulation of `robot` with the plant's errors from `config`.
    pub fn new(robot: SyntheticRobot, config: PlantConfig) -> Self {
        Self::with_faults(robot, config, &[])
    }

    /// The same, its drives failing as `faults` say.
    pub fn with_faults(robot: SyntheticRobot, config: PlantConfig, faults: &[FaultSpec]) -> Self {
        Self {
            robot,
            drives: Drives::new(config).with_faults(faults),
            noise: MarkerNoise {
                sigma_mm: config.marker_noise_mm,
                spike_fraction: config.spike_fraction,
                spike_mm: (config.spike_mm[0], config.spike_mm[1]),
                dropout_fraction: config.dropout_fraction,
            },
            tip_every_ns: (config.tip_every_s * 1e9).round() as u64,
            tip_noise_mm: config.tip_noise_mm,
            last_tip_ns: None,
            seq: 0,
            tissue: None,
        }
    }

    /// The same, its needle in tissue as `needle` says (`seed` draws each
    /// insertion's curvature).
    pub fn with_needle(mut self, needle: NeedleConfig, seed: u64) -> Self {
        self.tissue = Some(Tissue::new(needle, self.robot.exit_angle, seed));
        self
    }

    /// The needle in tissue, where there is one.
    pub fn tissue(&self) -> Option<&Tissue> {
        self.tissue.as_ref()
    }

    /// The robot is told to go to `q`.
    pub fn command(&mut self, q: &Joints) {
        self.drives.command(q);
    }

    /// The true joints.
    pub fn actual(&self) -> Joints {
        self.drives.actual()
    }

    /// What the encoders read now.
    pub fn encoders(&self) -> Joints {
        self.drives.encoders()
    }

    /// The drives themselves: their readings with faults, their truth.
    pub fn drives(&self) -> &Drives {
        &self.drives
    }

    /// The true needle tip in scanner coordinates: bent, in tissue.
    pub fn true_tip(&self) -> Point3<f64> {
        let q = self.drives.actual();
        match &self.tissue {
            Some(tissue) => self.robot.scanner_from_robot * tissue.tip(&q),
            None => self.robot.tip_at(&q),
        }
    }

    /// Where a target at `target` (scanner coordinates) is now: pushed by
    /// the tissue as the needle nears it; itself without tissue.
    pub fn displaced_target(&self, target: &Point3<f64>) -> Point3<f64> {
        match &self.tissue {
            Some(tissue) => {
                let to_scanner = self.robot.scanner_from_robot;
                let in_robot = to_scanner.inverse() * target;
                to_scanner * tissue.displaced(&self.drives.actual(), &in_robot)
            }
            None => *target,
        }
    }

    /// A confirmation image at `t_ns` of the target at `target` (scanner
    /// coordinates): where the tissue has pushed it, with the image's
    /// noise, where an image is due (`[needle]`'s `image_every_s`, while
    /// the tip is in tissue).
    pub fn image(&mut self, t_ns: u64, target: &Point3<f64>) -> Option<Point3<f64>> {
        let displaced = self.displaced_target(target);
        let noise = self.tissue.as_mut()?.image_due(t_ns)?;
        Some(displaced + noise)
    }

    /// The true tip's error against target `id` at `target` (scanner
    /// coordinates) where the tissue has pushed it (mm), noted with the
    /// insertion under way at `t_s` of the plant's clock.
    pub fn score_target(&mut self, id: u32, target: &Point3<f64>, t_s: f64) -> f64 {
        let displaced = self.displaced_target(target);
        let error_mm = (self.true_tip() - displaced).norm();
        if let Some(tissue) = &mut self.tissue {
            tissue.note_target(id, (displaced - target).norm(), t_s);
        }
        error_mm
    }

    /// Advances the robot by `dt_s`.
    pub fn advance(&mut self, dt_s: f64) {
        self.drives.step(dt_s);
        if let Some(tissue) = &mut self.tissue {
            tissue.follow(&self.drives.actual());
        }
    }

    /// Advances the robot by `dt_s` and returns what the tracker sees, stamped
    /// `t_ns` ([`Simulation::observe`]).
    pub fn sample(&mut self, dt_s: f64, t_ns: u64, rng: &mut impl Rng) -> FeedSample {
        self.advance(dt_s);
        self.observe(t_ns, rng)
    }

    /// What the tracker sees of the robot now, stamped `t_ns`: the markers
    /// with the tracker's faults, and a tip reading with the first sample
    /// `tip_every_s` after the one before. Joint values are not recorded (a
    /// tracker does not know them).
    pub fn observe(&mut self, t_ns: u64, rng: &mut impl Rng) -> FeedSample {
        let q = self.drives.actual();
        let markers = self
            .robot
            .markers_at(&q)
            .iter()
            .map(|p| self.noise.read(p, rng))
            .collect();
        let seq = self.seq;
        self.seq += 1;
        let tip_due = self.tip_every_ns > 0
            && self
                .last_tip_ns
                .is_none_or(|last| t_ns.saturating_sub(last) >= self.tip_every_ns);
        if tip_due {
            self.last_tip_ns = Some(t_ns);
        }
        let tip = tip_due.then(|| self.true_tip() + gaussian(self.tip_noise_mm, rng));
        FeedSample {
            seq,
            t_ns,
            markers,
            tip,
            joints: RecordedJoints::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn settle(drives: &mut Drives, seconds: f64) {
        for _ in 0..(seconds * 1000.0) as usize {
            drives.step(0.001);
        }
    }

    #[test]
    fn settled_drives_land_on_scale_times_command_plus_offset_within_the_backlash() {
        let config = PlantConfig::default();
        let mut d = Drives::new(config);
        let q = Joints {
            translation_mm: 20.0,
            rotation_rad: 0.2,
            insertion_mm: 50.0,
        };
        d.command(&q);
        settle(&mut d, 1.0);
        let a = d.actual();
        // Approached from below, the output stops half the backlash short.
        assert_relative_eq!(a.translation_mm, 1.02 * 20.0 + 1.0 - 0.1, epsilon = 1e-6);
        assert_relative_eq!(
            a.rotation_rad,
            0.985 * 0.2 + 1.0f64.to_radians() - 0.1f64.to_radians(),
            epsilon = 1e-6
        );
        assert_relative_eq!(a.insertion_mm, 1.015 * 50.0 - 1.0 - 0.075, epsilon = 1e-6);
    }

    #[test]
    fn backlash_shows_as_hysteresis() {
        let config = PlantConfig {
            scale: [1.0; 3],
            offset: [0.0; 3],
            ..PlantConfig::default()
        };
        let mut d = Drives::new(config);
        d.command(&Joints {
            translation_mm: 10.0,
            ..Joints::default()
        });
        settle(&mut d, 1.0);
        let up = d.actual().translation_mm;
        d.command(&Joints {
            translation_mm: 20.0,
            ..Joints::default()
        });
        settle(&mut d, 1.0);
        d.command(&Joints {
            translation_mm: 10.0,
            ..Joints::default()
        });
        settle(&mut d, 1.0);
        let down = d.actual().translation_mm;
        assert_relative_eq!(down - up, 0.2, epsilon = 1e-6);
    }

    #[test]
    fn encoders_read_the_motor_not_the_joint() {
        let mut d = Drives::new(PlantConfig::default());
        let q = Joints {
            translation_mm: 20.0,
            rotation_rad: 0.2,
            insertion_mm: 50.0,
        };
        d.command(&q);
        settle(&mut d, 1.0);
        let e = d.encoders();
        // The motors reach the command; the joints are off by the transmission.
        assert_relative_eq!(e.translation_mm, 20.0, epsilon = 1e-9);
        assert_relative_eq!(e.insertion_mm, 50.0, epsilon = 1e-9);
        assert_relative_eq!(e.rotation_rad, 0.2, epsilon = 0.001f64.to_radians());
        assert!((d.actual().translation_mm - e.translation_mm - 1.3).abs() < 1e-6);
    }

    #[test]
    fn lag_is_first_order() {
        let config = PlantConfig {
            scale: [1.0; 3],
            offset: [0.0; 3],
            backlash: [0.0; 3],
            lag_s: 0.05,
            motor_lag_s: 0.0,
            ..PlantConfig::default()
        };
        let mut d = Drives::new(config);
        d.command(&Joints {
            translation_mm: 10.0,
            ..Joints::default()
        });
        settle(&mut d, 0.05);
        // One time constant: 1 − 1/e of the way.
        assert_relative_eq!(
            d.actual().translation_mm,
            10.0 * (1.0 - (-1.0f64).exp()),
            epsilon = 1e-6
        );
    }
}
