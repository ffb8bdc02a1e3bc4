//! The calibration reader on arbitrary text: a checked calibration or an
//! error naming the field.
#![no_main]

#[path = "../inputs/calibration_json.rs"]
mod input;

libfuzzer_sys::fuzz_target!(|data: &[u8]| input::one(data));
