//! The PLUS sequence-file reader on arbitrary bytes (header text, then
//! anything): samples or an error naming line and field.
//!
//! One input, as the fuzz target (`fuzz_targets/plus_sequence.rs`) and the suite's
//! replay of the corpus (`tests/tests/suite/fuzz_corpus.rs`) both feed it.

use formats::plus::{MarkerSource, read_plus_sequence};

/// Reads `data` as an untrusted peer or file would give it: a result or
/// an error, never a panic.
pub fn one(data: &[u8]) {
    let markers: Vec<MarkerSource> = ["AToTracker", "BToTracker", "BToTracker@1/2/3"]
        .iter()
        .filter_map(|m| m.parse().ok())
        .collect();
    let _ = read_plus_sequence(data, "fuzz.igs.mha", &markers);
}
