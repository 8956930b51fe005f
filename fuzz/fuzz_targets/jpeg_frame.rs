//! Fuzz target `jpeg_frame`: the invariants are in ../checks.rs (`checks::jpeg_frame`).
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::jpeg_frame(data));
