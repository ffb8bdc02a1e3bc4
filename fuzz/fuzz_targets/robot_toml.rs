//! The robot configuration on arbitrary text: a robot or an error naming
//! the field.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = robot_model::RobotConfig::from_toml_str(text);
    }
});
