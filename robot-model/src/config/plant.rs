//! `[plant]`: the simulated robot and scanner's section, which the simulator
//! owns (`simulator::PlantConfig`) and this crate only reads in its place.
//!
//! The configuration is one file that one reader parses and checks whole
//! (`RobotConfig::read`), so that a mistake anywhere is named with its line
//! and column before any process starts. The robot model cannot know the
//! simulator's settings without depending on it, upward; so the reader is
//! generic over its `[plant]` section: the simulator gives its type, and a
//! process that runs no simulator keeps the table as written
//! ([`PlantTable`]).

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::settings::SettingError;

/// The fastest encoder rate the simulated plant runs and the controller's
/// history is sized for (Hz): the controller's bound, which the simulator's
/// section is checked against.
pub const MAX_ENCODER_RATE_HZ: f64 = 2000.0;

/// A configuration's `[plant]` section, as the crate that runs it reads it.
pub trait PlantSection:
    Serialize + DeserializeOwned + Default + Clone + std::fmt::Debug + PartialEq
{
    /// Refuses values that make no plant, naming the field.
    fn check(&self) -> Result<(), SettingError>;
}

/// `[plant]` as a process that runs no simulator reads it: the table as
/// written, unchecked here. Whoever simulates checks it (`guidance run`
/// before it starts any process, `tracker-feed sim`, the tests) with the
/// simulator's own type.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct PlantTable(toml::Table);

impl PlantSection for PlantTable {
    fn check(&self) -> Result<(), SettingError> {
        Ok(())
    }
}
