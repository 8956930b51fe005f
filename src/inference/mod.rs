//! Inference: the models through tract and what goes in and out of them. Loading and checking
//! against the cards, the full-frame hand detector, the crop into the keypoint model's input,
//! one hand estimate from a region, and heatmap decoding.

pub mod detector;
pub mod estimate;
pub mod heatmap;
pub mod im2col;
pub mod model;
pub mod preprocess;
pub mod quantize;
