//! egograsp: egocentric hand pose and grasp events on a head-mounted camera board.
//!
//! The shared part (skeleton, taxonomy, contract, heatmap, metrics) does no IO and has no
//! hardware or training dependency; the host tooling (`egograsp-host`) uses the very same code.

pub mod alloc;
pub mod app;
pub mod board;
pub mod build_info;
pub mod camera;
pub mod capture;
pub mod contract;
pub mod detector;
pub mod estimate;
pub mod events;
pub mod faults;
pub mod grasp;
pub mod heatmap;
pub mod metrics;
pub mod model;
pub mod pipeline;
pub mod pixels;
pub mod preprocess;
pub mod service;
pub mod skeleton;
pub mod smoothing;
pub mod soak;
pub mod source;
pub mod taxonomy;
