//! The feed CSV reader on arbitrary text: samples or a located error.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = formats::feed::read_feed(data, "fuzz.csv");
});
