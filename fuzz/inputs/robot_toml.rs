//! The robot configuration on arbitrary text: a robot or an error naming
//! the field.
//!
//! One input, as the fuzz target (`fuzz_targets/robot_toml.rs`) and the suite's
//! replay of the corpus (`tests/tests/suite/fuzz_corpus.rs`) both feed it.

/// Reads `data` as an untrusted peer or file would give it: a result or
/// an error, never a panic. Both ways the file is read: by a process that
/// runs no simulator, and by the launcher and the simulated feed, which
/// check `[plant]` too.
pub fn one(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = robot_model::RobotConfig::from_toml_str(text);
        let _ = simulator::SimulatedConfig::parse(text);
    }
}
