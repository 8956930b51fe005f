//! The synthetic capture rig: hand surface, grasp postures and objects, scenes and their rendering.

pub mod bench;
pub mod clip;
pub mod grasps;
pub mod hand_geometry;
pub mod look;
pub mod run;
pub mod scene;
pub mod sequences;
