//! The calibration reader on arbitrary text: a checked calibration or an
//! error naming the field; and the transmissions reader, which reads a
//! calibration's `timing` (or temporal calibration's output) for the drive
//! host and the controller.
//!
//! One input, as the fuzz target (`fuzz_targets/calibration_json.rs`) and the suite's
//! replay of the corpus (`tests/tests/suite/fuzz_corpus.rs`) both feed it.

/// Reads `data` as an untrusted peer or file would give it: a result or
/// an error, never a panic.
pub fn one(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = formats::calibration::Calibration::from_json(text, "fuzz.json");
        let _ = formats::transmissions::transmissions_from_json(text);
    }
}
