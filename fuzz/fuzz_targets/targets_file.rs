//! Targets files on arbitrary input: the CSV, Slicer markups JSON and
//! `.fcsv` readers each give targets or an error naming the line or field.
#![no_main]

use libfuzzer_sys::fuzz_target;
use formats::targets::{read_fcsv, read_markups_json, read_targets};

fuzz_target!(|data: &[u8]| {
    let _ = read_targets(data, "fuzz.csv");
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = read_markups_json(text, "fuzz.mrk.json");
        let _ = read_fcsv(text, "fuzz.fcsv");
    }
});
