//! Fuzz target `board`: the invariants are in ../checks.rs (`checks::board`).
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::board(data));
