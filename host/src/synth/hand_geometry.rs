//! The hand's surface as render primitives: a capsule per phalanx, a palm volume and the forearm.

use glam::{DMat3, DVec3};

use crate::render::{Label, Primitive, Shape, Surface};
use egograsp::skeleton::NUM_JOINTS;

/// Radius (mm) of the phalanx that ends at each joint, base adult hand; index by the child joint.
const BONE_RADIUS_MM: [f64; NUM_JOINTS] = [
    0.0, 13.0, 11.0, 9.5, 8.5, // wrist, thumb CMC (metacarpal base), MCP, IP, tip
    10.0, 9.5, 8.5, 7.5, // index
    10.0, 9.8, 8.8, 7.8, // middle
    9.5, 9.2, 8.2, 7.3, // ring
    8.5, 8.0, 7.2, 6.6, // little
];

/// How far inside the surface a joint lies (mm): about the radius of the finger around it.
pub fn joint_radius_mm(joint: usize) -> f64 {
    match joint {
        0 => 20.0,
        j if j < NUM_JOINTS => BONE_RADIUS_MM[j],
        _ => 0.0,
    }
}

fn hand(joints: [usize; 3]) -> Label {
    let b = |j: usize| u8::try_from(j).unwrap_or(255);
    Label::Hand { joints: [b(joints[0]), b(joints[1]), b(joints[2])] }
}

/// Primitives for a hand with joints `joints_mm` (world frame), hand rotation `rotation`
/// (hand frame → world, for the palm's orientation), skin colour `skin`, and the point the
/// forearm runs toward (the elbow's side: below and right of a head-mounted camera).
pub fn hand_primitives(
    joints_mm: &[DVec3; NUM_JOINTS],
    rotation: DMat3,
    skin: [f32; 3],
    elbow_mm: DVec3,
) -> Vec<Primitive> {
    let mut out = Vec::with_capacity(32);
    let solid = Surface::Solid(skin);
    for f in 0..5 {
        let base = 1 + 4 * f;
        for k in 0..3 {
            let (a, b) = (base + k, base + k + 1);
            let r = BONE_RADIUS_MM[b];
            let mut end = joints_mm[b];
            if k == 2 {
                // The fingertip keypoint is on the surface: pull the cap's centre inside.
                let dir = (joints_mm[b] - joints_mm[a]).normalize_or_zero();
                end -= dir * (0.8 * r);
            }
            out.push(Primitive {
                shape: Shape::Capsule { a: joints_mm[a], b: end, radius: r },
                surface: solid.clone(),
                label: hand([a, b, 255]),
            });
        }
    }
    let wrist = joints_mm[0];
    // Palm: metacarpals as capsules from the wrist area to each MCP, plus a flat ellipsoid.
    for &(j, r) in &[(5usize, 11.0), (9, 11.0), (13, 10.5), (17, 10.0), (1, 14.0)] {
        let from = wrist + (joints_mm[j] - wrist) * 0.15;
        out.push(Primitive {
            shape: Shape::Capsule { a: from, b: joints_mm[j], radius: r },
            surface: solid.clone(),
            label: hand([0, j, 255]),
        });
    }
    out.push(Primitive {
        shape: Shape::Capsule { a: joints_mm[5], b: joints_mm[17], radius: 10.0 },
        surface: solid.clone(),
        label: hand([5, 17, 9]),
    });
    let centre = rotation * DVec3::new(3.0, 50.0, -2.0) + wrist;
    let axes = rotation * DMat3::from_diagonal(DVec3::new(37.0, 46.0, 13.0));
    out.push(Primitive { shape: Shape::Ellipsoid { centre, axes }, surface: solid.clone(), label: hand([0, 9, 13]) });
    // Forearm, from the wrist toward the elbow.
    let back = (elbow_mm - wrist).normalize_or(rotation * DVec3::NEG_Y);
    out.push(Primitive {
        shape: Shape::Capsule { a: wrist + back * 12.0, b: wrist + back * 260.0, radius: 27.0 },
        surface: Surface::Solid([skin[0] * 0.95, skin[1] * 0.95, skin[2] * 0.95]),
        label: hand([0, 255, 255]),
    });
    out
}

/// Skin albedos from light to dark (linear-ish RGB in 0..1).
pub const SKIN_TONES: [[f32; 3]; 6] = [
    [0.94, 0.78, 0.68],
    [0.87, 0.67, 0.55],
    [0.78, 0.57, 0.44],
    [0.65, 0.45, 0.33],
    [0.50, 0.34, 0.24],
    [0.36, 0.24, 0.17],
];
