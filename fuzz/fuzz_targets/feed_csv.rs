//! The feed CSV reader on arbitrary text: samples or a located error.
#![no_main]

#[path = "../inputs/feed_csv.rs"]
mod input;

libfuzzer_sys::fuzz_target!(|data: &[u8]| input::one(data));
