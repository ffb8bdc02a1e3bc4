//! The OpenIGTLink decoder on arbitrary bytes, arriving in pieces: it
//! decodes, waits for more, or refuses; it never panics or buffers past its
//! limit.
#![no_main]

#[path = "../inputs/igtl_decoder.rs"]
mod input;

libfuzzer_sys::fuzz_target!(|data: &[u8]| input::one(data));
