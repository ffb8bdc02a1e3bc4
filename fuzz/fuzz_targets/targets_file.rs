//! Targets files on arbitrary input: the CSV, Slicer markups JSON and
//! `.fcsv` readers each give targets or an error naming the line or field.
#![no_main]

#[path = "../inputs/targets_file.rs"]
mod input;

libfuzzer_sys::fuzz_target!(|data: &[u8]| input::one(data));
