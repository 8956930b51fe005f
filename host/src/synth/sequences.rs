//! The multi-view rig: an egocentric camera moving from frame to frame, two fixed external
//! cameras, and the ArUco calibration cube in view.

use std::sync::Arc;

use glam::{DMat3, DVec3};

use crate::aruco::{ArucoCube, DictionaryName};
use crate::camera::{Camera, Intrinsics};
use crate::hand::{self, HandGeometry};
use crate::render::{Label, Primitive, Scene, Shape, Surface};
use crate::rng::Rng;
use crate::synth::scene::{self, Moment};
use egograsp::skeleton::NUM_JOINTS;

/// Edge of the rig's calibration cube (mm).
pub const CUBE_EDGE_MM: f64 = 60.0;

/// The rig's cube definition (written beside the dataset as cube.json).
pub fn rig_cube() -> ArucoCube {
    ArucoCube::new(DictionaryName::Dict6x6_250, CUBE_EDGE_MM)
}

/// The cube's primitive for a pose `cube_from_world` (rotation, translation).
pub fn cube_primitive(cube: &Arc<ArucoCube>, rotation: DMat3, translation_mm: DVec3) -> Primitive {
    let world_from_cube = rotation.transpose();
    let centre = world_from_cube * (DVec3::splat(0.5 * cube.edge_mm) - translation_mm);
    Primitive {
        shape: Shape::Cuboid { centre, rotation: world_from_cube, half_mm: DVec3::splat(0.5 * cube.edge_mm) },
        surface: Surface::Aruco { cube: cube.clone(), rotation, translation_mm },
        label: Label::Cube,
    }
}

/// One rig frame: the hand, the cube pose and the three cameras.
pub struct RigFrame {
    pub moment: Moment,
    pub cube_rotation: DMat3,
    pub cube_translation_mm: DVec3,
    pub cameras: [(&'static str, Camera); 3],
}

/// Samples rig frame `index`: the world is the nominal head frame (x right, y down, z forward).
pub fn rig_frame(seed: u64, index: usize, width: u32, height: u32) -> RigFrame {
    let geometry = HandGeometry::default();
    let mut rng = Rng::derive(seed, index as u64);
    let moment = scene::sample_moment(&geometry, None, &mut rng);
    let centre = moment.joints_mm.iter().copied().sum::<DVec3>() / NUM_JOINTS as f64;
    // Cube to the left of and below the hand, turned so that three faces tend to show.
    let turn = DVec3::new(rng.range(0.3, 0.9), rng.range(-0.8, 0.8), rng.range(-0.5, 0.5));
    let world_from_cube = hand::rotation_matrix(turn);
    let cube_origin = centre + DVec3::new(-150.0 + rng.range(-20.0, 20.0), 60.0, 40.0);
    let cube_rotation = world_from_cube.transpose();
    let cube_translation_mm = -(cube_rotation * cube_origin);
    let mut ego_k = Intrinsics::from_fov(width, height, 1.4);
    ego_k.k1 = -0.12;
    ego_k.k2 = 0.02;
    let eye = DVec3::new(rng.range(-30.0, 30.0), rng.range(-30.0, 30.0), rng.range(-20.0, 20.0));
    let aim = (centre + cube_origin) * 0.5 + DVec3::new(rng.range(-20.0, 20.0), rng.range(-20.0, 20.0), 0.0);
    let ego = Camera::look_at(ego_k, eye, aim, DVec3::NEG_Y);
    let [(_, left), (_, right)] = fixed_cameras(width, height);
    RigFrame { moment, cube_rotation, cube_translation_mm, cameras: [("ego", ego), ("left", left), ("right", right)] }
}

/// Where the fixed cameras look: the middle of where hands and the cube appear.
pub const FIXED_AIM_MM: DVec3 = DVec3::new(-40.0, 130.0, 415.0);

/// The two external cameras: fixed in the world for the whole session, as a rig's are.
pub fn fixed_cameras(width: u32, height: u32) -> [(&'static str, Camera); 2] {
    let mut ext_k = Intrinsics::from_fov(width, height, 0.9);
    ext_k.k1 = -0.05;
    [
        ("left", Camera::look_at(ext_k, DVec3::new(-450.0, -150.0, 750.0), FIXED_AIM_MM, DVec3::NEG_Y)),
        ("right", Camera::look_at(ext_k, DVec3::new(450.0, -200.0, 700.0), FIXED_AIM_MM, DVec3::NEG_Y)),
    ]
}

impl RigFrame {
    pub fn scene(&self, cube: &Arc<ArucoCube>) -> Scene {
        let mut s = self.moment.scene(true);
        s.primitives.push(cube_primitive(cube, self.cube_rotation, self.cube_translation_mm));
        s
    }
}
