//! The PLUS sequence-file reader on arbitrary bytes (header text, then
//! anything): samples or an error naming line and field.
#![no_main]

#[path = "../inputs/plus_sequence.rs"]
mod input;

libfuzzer_sys::fuzz_target!(|data: &[u8]| input::one(data));
