//! Fuzz target `event_log`: the invariants are in ../checks.rs (`checks::event_log`).
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::event_log(data));
