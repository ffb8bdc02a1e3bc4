//! `[plant]`: the simulated robot and scanner, the simulator's own section
//! of the robot's configuration.
//!
//! The file is still read whole by robot-model's one reader: a
//! [`SimulatedConfig`] is a [`RobotConfig`] whose `[plant]` is this type, so
//! a mistake in it is named with its line and column like any other, and
//! `guidance run` checks the file this way before it starts a process. A
//! process that runs no simulator reads `[plant]` as a table it leaves
//! alone (`robot_model::PlantTable`).

use robot_model::settings::{SettingError, require};
use robot_model::{MAX_ENCODER_RATE_HZ, PlantSection, RobotConfig, TOOL_MARKERS, fields};
use serde::{Deserialize, Serialize};

/// The robot's configuration with the simulated robot and scanner checked:
/// what the simulated feed, the launcher and the tests read.
pub type SimulatedConfig = RobotConfig<PlantConfig>;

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

impl PlantSection for PlantConfig {
    /// Refuses a simulated robot and scanner that make no sense, naming the
    /// field.
    fn check(&self) -> Result<(), SettingError> {
        require(
            &fields!(
                "plant",
                self,
                [encoder_resolution_mm, encoder_resolution_deg]
            ),
            |v| v.is_finite() && v > 0.0,
            "be > 0",
        )?;
        require(
            &fields!("plant", self, [dropout_fraction, spike_fraction]),
            |v| (0.0..=1.0).contains(&v),
            "lie in 0 … 1",
        )?;
        let non_negative = fields!(
            "plant",
            self,
            [
                lag_s,
                motor_lag_s,
                tip_every_s,
                marker_noise_mm,
                tip_noise_mm,
                fault_jump_mm,
                fault_jump_deg,
            ]
        );
        require(&non_negative, |v| v.is_finite() && v >= 0.0, "be ≥ 0")?;
        let invalid = |field, reason| Err(SettingError { field, reason });
        if !(self.encoder_rate_hz.is_finite()
            && (0.0..=MAX_ENCODER_RATE_HZ).contains(&self.encoder_rate_hz))
        {
            return invalid(
                "plant.encoder_rate_hz",
                format!(
                    "{} must lie in 0 … {MAX_ENCODER_RATE_HZ} Hz (0: no encoders)",
                    self.encoder_rate_hz
                ),
            );
        }
        if !TOOL_MARKERS.contains(&self.markers) {
            return invalid(
                "plant.markers",
                format!(
                    "{} markers; a tool has {} to {}",
                    self.markers,
                    TOOL_MARKERS.start(),
                    TOOL_MARKERS.end()
                ),
            );
        }
        if self
            .backlash
            .iter()
            .chain(&self.scale)
            .chain(&self.offset)
            .any(|v| !v.is_finite())
            || self.backlash.iter().any(|b| *b < 0.0)
        {
            return invalid(
                "plant.backlash",
                "scale, offset and backlash must be finite, backlash ≥ 0".into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plant_is_checked_with_the_rest_of_the_file_and_named() {
        let err = SimulatedConfig::parse("[plant]\nencoder_rate_hz = 5000\n").unwrap_err();
        assert!(
            err.to_string().starts_with("field `plant.encoder_rate_hz`"),
            "{err}"
        );
        let err = SimulatedConfig::parse("[plant]\nmarkers = 17\n").unwrap_err();
        assert!(
            err.to_string().starts_with("field `plant.markers`"),
            "{err}"
        );
        let err = SimulatedConfig::parse("exit_angle_deg = 45.0\n\n[plant]\nlag = 0.1\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("line 4") && err.contains("unknown field `lag`"),
            "{err}"
        );
        assert_eq!(
            SimulatedConfig::parse("").unwrap(),
            SimulatedConfig::defaults()
        );
    }

    #[test]
    fn the_plant_survives_a_process_that_runs_no_simulator() {
        let mut simulated = SimulatedConfig::defaults();
        simulated.plant.markers = 6;
        simulated.plant.scale = [1.01, 0.99, 1.0];
        let passed_on = RobotConfig::from_toml_str(&simulated.to_toml_string()).unwrap();
        let back = SimulatedConfig::parse(&passed_on.to_toml_string()).unwrap();
        assert_eq!(back, simulated);
    }
}
