//! The calibration reader on arbitrary text: a checked calibration or an
//! error naming the field.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = formats::calibration::Calibration::from_json(text, "fuzz.json");
    }
});
