//! The synthetic capture rig: hand surface, grasp postures and objects, scenes and their rendering.

pub mod grasps;
pub mod hand_geometry;
