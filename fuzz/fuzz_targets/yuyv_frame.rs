//! Fuzz target `yuyv_frame`: the invariants are in ../checks.rs (`checks::yuyv_frame`).
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::yuyv_frame(data));
