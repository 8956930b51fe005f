//! egograsp: egocentric hand pose and grasp events on a head-mounted camera board.
//!
//! The shared part (skeleton, taxonomy, contract, heatmap, metrics) does no IO and has no
//! hardware or training dependency; the host tooling (`egograsp-host`) uses the very same code.

// Grouped by pipeline stage (ARCHITECTURE.md's stage table). The stage modules' children
// are re-exported at the crate root, so `egograsp::detector`, `crate::source` and the other
// paths from before the grouping stay valid for the host crate and the tests.
pub mod capture;
pub mod grasp;
pub mod inference;
pub mod output;

pub use capture::{camera, faults, pixels, source};
pub use grasp::{smoothing, taxonomy};
pub use inference::{detector, estimate, heatmap, im2col, model, preprocess, quantize};
pub use output::{events, service};

pub mod alloc;
pub mod app;
pub mod board;
pub mod build_info;
pub mod contract;
pub mod metrics;
pub mod pipeline;
pub mod skeleton;
pub mod soak;
