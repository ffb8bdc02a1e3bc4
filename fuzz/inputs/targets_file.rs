//! Targets files on arbitrary input: the CSV, Slicer markups JSON and
//! `.fcsv` readers each give targets or an error naming the line or field.
//!
//! One input, as the fuzz target (`fuzz_targets/targets_file.rs`) and the suite's
//! replay of the corpus (`tests/tests/suite/fuzz_corpus.rs`) both feed it.

use formats::targets::{read_fcsv, read_markups_json, read_targets};

/// Reads `data` as an untrusted peer or file would give it: a result or
/// an error, never a panic.
pub fn one(data: &[u8]) {
    let _ = read_targets(data, "fuzz.csv");
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = read_markups_json(text, "fuzz.mrk.json");
        let _ = read_fcsv(text, "fuzz.fcsv");
    }
}
