//! The kinematic hand model Ω = (θ ∈ R^20, γ ∈ R^5, φ ∈ R^6) of the paper: forward kinematics to
//! the 21 canonical joints, anatomical limits, and the exact Jacobian for Levenberg–Marquardt.
//!
//! Hand frame (a right hand): origin at the wrist, +y along the middle finger, the palm facing
//! −z, the thumb on the −x side. θ holds four angles per finger in finger order: for the thumb
//! CMC flexion, CMC abduction, MCP flexion, IP flexion; for the others MCP flexion, MCP
//! abduction, PIP flexion, DIP flexion (radians; flexion curls toward the palm, abduction
//! turns about the finger's palm-normal axis toward the thumb side). γ scales each finger's
//! bones over a base adult hand (wrist to middle fingertip 185 mm). φ is the global rotation
//! (axis-angle, rad) and translation (mm) from the hand frame to the target frame.

use glam::{DMat3, DVec3};
use nalgebra::SMatrix;

use egograsp::skeleton::{NUM_FINGERS, NUM_JOINTS};

pub const NUM_THETA: usize = 20;
pub const NUM_GAMMA: usize = 5;
pub const NUM_PHI: usize = 6;
/// Jacobian columns: θ then φ (rotation, translation). γ is fixed per person.
pub const NUM_PARAMS: usize = NUM_THETA + NUM_PHI;

/// ∂(joints, mm) / ∂(θ, φ): row `3 * joint + axis`, column θ index or `20 + φ index`.
pub type Jacobian = SMatrix<f64, { 3 * NUM_JOINTS }, NUM_PARAMS>;

/// One finger's base geometry in the hand frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FingerGeometry {
    /// Position of the base joint (CMC for the thumb, MCP otherwise), mm.
    pub base_mm: DVec3,
    /// Rest orientation of the base joint's frame (bones lie along its +y).
    pub rest: DMat3,
    /// The three bone lengths from the base joint outwards, mm.
    pub bones_mm: [f64; 3],
}

/// The base adult hand.
#[derive(Debug, Clone, PartialEq)]
pub struct HandGeometry {
    pub fingers: [FingerGeometry; NUM_FINGERS],
}

impl Default for HandGeometry {
    fn default() -> Self {
        let finger = |x: f64, y: f64, splay: f64, bones: [f64; 3]| FingerGeometry {
            base_mm: DVec3::new(x, y, 0.0),
            rest: DMat3::from_rotation_z(splay),
            bones_mm: bones,
        };
        HandGeometry {
            fingers: [
                FingerGeometry {
                    base_mm: DVec3::new(-20.0, 24.0, -8.0),
                    // Turned 49° toward the thumb side, then rolled about its own axis so that
                    // flexion swings the thumb across and toward the palm (opposition).
                    rest: DMat3::from_rotation_z(0.85) * DMat3::from_rotation_y(-0.9),
                    bones_mm: [44.0, 31.0, 26.0],
                },
                finger(-25.0, 90.0, 0.06, [39.0, 23.0, 18.0]),
                finger(-5.0, 93.0, 0.0, [45.0, 27.0, 20.0]),
                finger(14.0, 88.0, -0.06, [42.0, 26.0, 19.0]),
                finger(31.0, 78.0, -0.13, [33.0, 19.0, 17.0]),
            ],
        }
    }
}

/// How one hand's build differs from the base adult hand (`HandGeometry::with_shape`
/// applies it). Factors, 1.0 is the base hand. The grasp classifier's training poses draw one
/// per pose (`grasp train --builds`), so that it does not learn the base hand's proportions
/// as part of every grasp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandShape {
    /// Wrist to the finger bases (MCP joints and the thumb's CMC), along the hand.
    pub palm_length: f64,
    /// Across the palm: the finger bases' spread from the middle finger's line.
    pub palm_width: f64,
    /// The fingertip segment (DIP joint to the tip on the skin; the thumb's IP to its tip).
    pub fingertip: f64,
}

impl HandShape {
    pub const BASE: HandShape = HandShape { palm_length: 1.0, palm_width: 1.0, fingertip: 1.0 };

    /// A build drawn uniformly from the ranges of adult hands about the base one: palm length
    /// 0.86–1.06, width 0.9–1.1, fingertip segment 1.0–1.3 (the base hand's last segment ends
    /// at the distal phalanx's bone end, a fingertip label on the skin past the pulp).
    pub fn sample(rng: &mut crate::rng::Rng) -> HandShape {
        HandShape {
            palm_length: rng.range(0.86, 1.06),
            palm_width: rng.range(0.9, 1.1),
            fingertip: rng.range(1.0, 1.3),
        }
    }
}

impl HandGeometry {
    /// This geometry with `shape` applied: the finger bases moved in the palm's plane, the
    /// fingertip segments lengthened or shortened. `HandShape::BASE` returns it unchanged.
    pub fn with_shape(&self, shape: HandShape) -> HandGeometry {
        let mut g = self.clone();
        if shape == HandShape::BASE {
            return g;
        }
        // Widths are measured from the middle finger's base line, so that the hand stays
        // centred on its axis.
        let axis_x = self.fingers[2].base_mm.x;
        for f in &mut g.fingers {
            f.base_mm.x = axis_x + (f.base_mm.x - axis_x) * shape.palm_width;
            f.base_mm.y *= shape.palm_length;
            f.bones_mm[2] *= shape.fingertip;
        }
        g
    }
}

/// A pose of the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandParams {
    pub theta: [f64; NUM_THETA],
    pub gamma: [f64; NUM_GAMMA],
    /// Axis-angle rotation (rad) then translation (mm).
    pub phi: [f64; NUM_PHI],
}

impl Default for HandParams {
    fn default() -> Self {
        HandParams { theta: [0.0; NUM_THETA], gamma: [1.0; NUM_GAMMA], phi: [0.0; NUM_PHI] }
    }
}

impl HandParams {
    pub fn rotation(&self) -> DVec3 {
        DVec3::new(self.phi[0], self.phi[1], self.phi[2])
    }
    pub fn translation_mm(&self) -> DVec3 {
        DVec3::new(self.phi[3], self.phi[4], self.phi[5])
    }
}

/// Anatomical limits of θ (radians), in θ order.
pub const THETA_LOWER: [f64; NUM_THETA] = [
    -0.5, -0.6, -0.3, -0.3, // thumb CMC flex, CMC abd, MCP, IP
    -0.4, -0.35, -0.05, -0.1, // index
    -0.4, -0.3, -0.05, -0.1, // middle
    -0.4, -0.3, -0.05, -0.1, // ring
    -0.4, -0.45, -0.05, -0.1, // little
];
pub const THETA_UPPER: [f64; NUM_THETA] = [
    1.2, 0.6, 1.1, 1.5, //
    1.65, 0.35, 1.95, 1.45, //
    1.65, 0.3, 1.95, 1.45, //
    1.65, 0.3, 1.95, 1.45, //
    1.65, 0.35, 1.95, 1.45, //
];

/// θ clamped into its limits.
pub fn clamp_theta(theta: &[f64; NUM_THETA]) -> [f64; NUM_THETA] {
    std::array::from_fn(|i| theta[i].clamp(THETA_LOWER[i], THETA_UPPER[i]))
}

/// How far θ lies outside its limits (radians, summed): 0 inside.
pub fn limit_violation(theta: &[f64; NUM_THETA]) -> f64 {
    (0..NUM_THETA).map(|i| (THETA_LOWER[i] - theta[i]).max(0.0) + (theta[i] - THETA_UPPER[i]).max(0.0)).sum()
}

/// Rodrigues: the rotation matrix of an axis-angle vector.
pub fn rotation_matrix(r: DVec3) -> DMat3 {
    let angle = r.length();
    if angle < 1e-12 { DMat3::IDENTITY } else { DMat3::from_axis_angle(r / angle, angle) }
}

fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(DVec3::new(0.0, v.z, -v.y), DVec3::new(-v.z, 0.0, v.x), DVec3::new(v.y, -v.x, 0.0))
}

/// ∂R(r)/∂r_i (Gallego & Yezzi 2015, eq. 9), exact for any r; [e_i]× at r = 0.
fn rotation_derivatives(r: DVec3) -> [DMat3; 3] {
    let r2 = r.length_squared();
    let e = [DVec3::X, DVec3::Y, DVec3::Z];
    if r2 < 1e-20 {
        return e.map(skew);
    }
    let rot = rotation_matrix(r);
    let id_minus_r = DMat3::IDENTITY - rot;
    std::array::from_fn(|i| {
        let a = skew(r) * r[i] + skew(r.cross(id_minus_r * e[i]));
        (a * (1.0 / r2)) * rot
    })
}

/// Joints of a pose, with what the Jacobian needs.
struct Chain {
    joints_local: [DVec3; NUM_JOINTS],
    /// Per θ index: (axis, centre) in the hand frame, and the first joint it moves.
    axes: [(DVec3, DVec3); NUM_THETA],
}

fn chain(geometry: &HandGeometry, p: &HandParams) -> Chain {
    let mut joints = [DVec3::ZERO; NUM_JOINTS];
    let mut axes = [(DVec3::ZERO, DVec3::ZERO); NUM_THETA];
    for (f, g) in geometry.fingers.iter().enumerate() {
        let t = &p.theta[4 * f..4 * f + 4];
        let scale = p.gamma[f];
        let base = 1 + 4 * f;
        let j0 = g.base_mm;
        joints[base] = j0;
        let r_abd = g.rest * DMat3::from_rotation_z(t[1]);
        let r1 = r_abd * DMat3::from_rotation_x(-t[0]);
        let j1 = j0 + r1 * DVec3::new(0.0, g.bones_mm[0] * scale, 0.0);
        let r2 = r1 * DMat3::from_rotation_x(-t[2]);
        let j2 = j1 + r2 * DVec3::new(0.0, g.bones_mm[1] * scale, 0.0);
        let r3 = r2 * DMat3::from_rotation_x(-t[3]);
        let j3 = j2 + r3 * DVec3::new(0.0, g.bones_mm[2] * scale, 0.0);
        joints[base + 1] = j1;
        joints[base + 2] = j2;
        joints[base + 3] = j3;
        axes[4 * f] = (-(r_abd * DVec3::X), j0);
        axes[4 * f + 1] = (g.rest * DVec3::Z, j0);
        axes[4 * f + 2] = (-(r1 * DVec3::X), j1);
        axes[4 * f + 3] = (-(r2 * DVec3::X), j2);
    }
    Chain { joints_local: joints, axes }
}

/// The 21 joints (mm) of a pose in the target frame of φ.
pub fn forward(geometry: &HandGeometry, p: &HandParams) -> [DVec3; NUM_JOINTS] {
    let c = chain(geometry, p);
    let rot = rotation_matrix(p.rotation());
    let t = p.translation_mm();
    c.joints_local.map(|j| rot * j + t)
}

/// The joints and the exact Jacobian ∂joints/∂(θ, φ).
pub fn forward_with_jacobian(geometry: &HandGeometry, p: &HandParams) -> ([DVec3; NUM_JOINTS], Jacobian) {
    let c = chain(geometry, p);
    let rot = rotation_matrix(p.rotation());
    let t = p.translation_mm();
    let joints = c.joints_local.map(|j| rot * j + t);
    let mut jac = Jacobian::zeros();
    // θ: a revolute joint moves every joint downstream of it on its finger.
    for (i, &(axis, centre)) in c.axes.iter().enumerate() {
        let f = i / 4;
        // θ slot 0 and 1 act at the base joint (moving joints 2..4 of the chain), 2 at the
        // second joint (3..4), 3 at the third (4).
        let first = match i % 4 {
            0 | 1 => 1,
            2 => 2,
            _ => 3,
        };
        let axis_w = rot * axis;
        for k in first..4 {
            let j = 1 + 4 * f + k;
            let d = axis_w.cross(rot * (c.joints_local[j] - centre));
            for a in 0..3 {
                jac[(3 * j + a, i)] = d[a];
            }
        }
    }
    let d_rot = rotation_derivatives(p.rotation());
    for (j, local) in c.joints_local.iter().enumerate() {
        for (i, dr) in d_rot.iter().enumerate() {
            let d = *dr * *local;
            for a in 0..3 {
                jac[(3 * j + a, NUM_THETA + i)] = d[a];
            }
        }
        for a in 0..3 {
            jac[(3 * j + a, NUM_THETA + 3 + a)] = 1.0;
        }
    }
    (joints, jac)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_pose() -> HandParams {
        let mut p = HandParams::default();
        for (i, v) in p.theta.iter_mut().enumerate() {
            *v = 0.5 * (THETA_LOWER[i] + THETA_UPPER[i]) + 0.1 * ((i as f64) * 1.7).sin();
        }
        p.gamma = [1.05, 0.95, 1.0, 1.1, 0.9];
        p.phi = [0.3, -1.1, 0.7, 12.0, -40.0, 420.0];
        p
    }

    #[test]
    fn flat_hand_has_the_base_proportions() {
        let g = HandGeometry::default();
        let j = forward(&g, &HandParams::default());
        // Wrist to middle fingertip, straight fingers: 93 + 45 + 27 + 20.
        assert!((j[12].distance(j[0]) - 185.0).abs() < 0.5, "{}", j[12].distance(j[0]));
        // Straight fingers lie in the palm plane.
        assert!(j[5..].iter().all(|p| p.z.abs() < 1e-9));
        // The thumb sits on the -x side and is shorter than the index.
        assert!(j[4].x < j[5].x);
        // Bone lengths scale with γ.
        let mut p = HandParams::default();
        p.gamma[2] = 1.2;
        let j2 = forward(&g, &p);
        assert!((j2[10].distance(j2[9]) - 54.0).abs() < 1e-9);
    }

    #[test]
    fn a_hand_shape_moves_the_finger_bases_and_lengthens_only_the_fingertips() {
        let g = HandGeometry::default();
        assert_eq!(g.with_shape(HandShape::BASE), g);
        let shape = HandShape { palm_length: 0.9, palm_width: 1.1, fingertip: 1.2 };
        let p = HandParams::default();
        let (j0, j1) = (forward(&g, &p), forward(&g.with_shape(shape), &p));
        // Wrist to the middle MCP along the hand: 93 mm * 0.9; the middle finger stays on its
        // line, the index moves out by 10 % of its offset from it.
        assert!((j1[9].y - 0.9 * j0[9].y).abs() < 1e-9 && (j1[9].x - j0[9].x).abs() < 1e-9);
        assert!((j1[5].x - (j0[9].x + 1.1 * (j0[5].x - j0[9].x))).abs() < 1e-9);
        for f in 0..5 {
            let b = 1 + 4 * f;
            // Proximal and middle segments keep their lengths, the last one is 1.2x.
            for k in 0..2 {
                let (l0, l1) = (j0[b + k + 1].distance(j0[b + k]), j1[b + k + 1].distance(j1[b + k]));
                assert!((l1 - l0).abs() < 1e-9, "finger {f} segment {k}");
            }
            let (t0, t1) = (j0[b + 3].distance(j0[b + 2]), j1[b + 3].distance(j1[b + 2]));
            assert!((t1 - 1.2 * t0).abs() < 1e-9, "finger {f} tip");
        }
    }

    #[test]
    fn flexion_curls_toward_the_palm() {
        let g = HandGeometry::default();
        let mut p = HandParams::default();
        p.theta[8] = 1.2; // middle MCP
        p.theta[10] = 1.2; // middle PIP
        let j = forward(&g, &p);
        assert!(j[12].z < -40.0, "palm faces -z: {:?}", j[12]);
        p.theta = [0.0; NUM_THETA];
        p.theta[0] = 0.9; // thumb CMC flexion: toward the palm and the little finger
        let j = forward(&g, &p);
        let rest = forward(&g, &HandParams::default());
        assert!(j[4].x > rest[4].x + 10.0 && j[4].z < rest[4].z, "{:?} vs {:?}", j[4], rest[4]);
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let g = HandGeometry::default();
        for pose in [sample_pose(), HandParams::default()] {
            let (_, jac) = forward_with_jacobian(&g, &pose);
            let h = 1e-6;
            let mut worst = 0.0f64;
            for col in 0..NUM_PARAMS {
                let mut plus = pose;
                let mut minus = pose;
                if col < NUM_THETA {
                    plus.theta[col] += h;
                    minus.theta[col] -= h;
                } else {
                    plus.phi[col - NUM_THETA] += h;
                    minus.phi[col - NUM_THETA] -= h;
                }
                let (a, b) = (forward(&g, &plus), forward(&g, &minus));
                for j in 0..NUM_JOINTS {
                    let fd = (a[j] - b[j]) / (2.0 * h);
                    for k in 0..3 {
                        worst = worst.max((fd[k] - jac[(3 * j + k, col)]).abs());
                    }
                }
            }
            assert!(worst < 1e-5, "max |J - J_fd| = {worst} mm/unit");
        }
    }

    #[test]
    fn limits_are_ordered_and_measured() {
        for i in 0..NUM_THETA {
            assert!(THETA_LOWER[i] < THETA_UPPER[i]);
        }
        let mut t = [0.0; NUM_THETA];
        assert_eq!(limit_violation(&t), 0.0);
        t[2] = 1.5; // thumb MCP over 1.1 by 0.4
        t[6] = -0.25; // index PIP under -0.05 by 0.2
        assert!((limit_violation(&t) - 0.6).abs() < 1e-12);
        assert_eq!(clamp_theta(&t)[2], 1.1);
    }
}
