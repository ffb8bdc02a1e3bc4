//! The feed CSV reader on arbitrary text: samples or a located error.
//!
//! One input, as the fuzz target (`fuzz_targets/feed_csv.rs`) and the suite's
//! replay of the corpus (`tests/tests/suite/fuzz_corpus.rs`) both feed it.

/// Reads `data` as an untrusted peer or file would give it: a result or
/// an error, never a panic.
pub fn one(data: &[u8]) {
    let _ = formats::feed::read_feed(data, "fuzz.csv");
}
