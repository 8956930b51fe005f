//! Fuzz target `jpeg_frame`: the invariants are in ../checks.rs (`checks::jpeg_frame`).
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(
    // libfuzzer-sys aborts in its panic hook, before any unwinding: the device's guard
    // against the JPEG decoder's own panics (pixels::decode_jpeg) would never run. With the
    // default hook back, a panic the device catches is a refused frame, and one it does not
    // catch still aborts (libfuzzer-sys checks every input's result).
    init: drop(std::panic::take_hook()),
    |data: &[u8]| checks::jpeg_frame(data)
);
