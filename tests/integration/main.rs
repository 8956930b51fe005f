//! The device crate's integration tests, one module per subject, in one test binary: one link
//! of tract instead of six, and libtest spreads every test over the cores at once (as separate
//! binaries they ran one binary at a time, a single slow test holding a core idle).
//! `tests/alloc.rs` stays a binary of its own: it counts the whole process's allocations
//! without libtest's harness.

mod cli;
mod detector;
mod faults;
mod fuzz_regressions;
mod models;
mod replay;
