//! egograsp-host: the tooling that makes the device's models (synthetic rig, calibration,
//! annotation, datasets, training, evaluation, export). Shares every definition with the
//! device through the `egograsp` library.

pub mod annotate;
pub mod aruco;
mod aruco_tables;
pub mod calib;
pub mod camera;
pub mod dataset;
pub mod detect;
pub mod eval;
pub mod fixtures;
pub mod hand;
pub mod markers;
pub mod onnx;
pub mod render;
pub mod rng;
pub mod synth;
pub mod tables;
pub mod train;
