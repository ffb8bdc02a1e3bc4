//! The robot configuration on arbitrary text: a robot or an error naming
//! the field.
#![no_main]

#[path = "../inputs/robot_toml.rs"]
mod input;

libfuzzer_sys::fuzz_target!(|data: &[u8]| input::one(data));
