//! Fuzz target `clip`: the invariants are in ../checks.rs (`checks::clip`).
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::clip(data));
