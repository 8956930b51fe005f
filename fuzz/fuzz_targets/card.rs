//! Fuzz target `card`: the invariants are in ../checks.rs (`checks::card`).
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::card(data));
