//! 3-D annotation of rig sessions by fitting the kinematic hand model to 2-D keypoints from
//! calibrated views (issue 17): the per-frame fitter and its benchmark on synthetic sessions.

pub mod bench;
pub mod fit;
pub mod gamma;
pub mod overlay;
pub mod pairs;
