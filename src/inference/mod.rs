//! Inference: the models through tract and what goes in and out of them. Loading and checking
//! against the cards, the full-frame hand detector, the crop into the keypoint model's input,
//! one hand estimate from a region, heatmap decoding, and the 2-D → 3-D lifter's input.

pub mod detector;
pub mod estimate;
pub mod heatmap;
pub mod lift;
pub mod model;
pub mod preprocess;
