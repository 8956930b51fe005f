//! The host crate's integration tests, one module per subject, in one test binary: one link of
//! burn and tract instead of ten, and libtest spreads every test over the cores at once (as
//! separate binaries they ran one binary at a time, a single slow test holding a core idle).

mod annotate_rounds;
mod calib;
mod capture;
mod common;
mod detector;
mod loaders;
mod markers;
mod model_contract;
mod synth;
mod train;
mod train_data;
