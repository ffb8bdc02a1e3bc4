//! The PLUS sequence-file reader on arbitrary bytes (header text, then
//! anything): samples or an error naming line and field.
#![no_main]

use libfuzzer_sys::fuzz_target;
use formats::plus::{MarkerSource, read_plus_sequence};

fuzz_target!(|data: &[u8]| {
    let markers: Vec<MarkerSource> = ["AToTracker", "BToTracker", "BToTracker@1/2/3"]
        .iter()
        .filter_map(|m| m.parse().ok())
        .collect();
    let _ = read_plus_sequence(data, "fuzz.igs.mha", &markers);
});
