//! Canonical hand postures for Feix's 33 grasp types, the object each implies and where it
//! sits, and a sampler that adds person-to-person and trial-to-trial variation.
//!
//! Objects are placed from the posture itself: the object's centre sits among the contact
//! points (pads of the fingers used, and the palm for power grasps) and its size is reduced
//! until no phalanx sinks into it by more than [`MAX_PENETRATION_MM`].

use glam::{DMat3, DVec3};

use crate::hand::{self, HandGeometry, HandParams, NUM_THETA};
use crate::render::Shape;
use crate::rng::Rng;
use crate::synth::hand_geometry::joint_radius_mm;
use egograsp::skeleton::NUM_JOINTS;
use egograsp::taxonomy::{Feix, NUM_FEIX};

/// The most a finger may sink into the held object.
pub const MAX_PENETRATION_MM: f64 = 2.0;

/// The object a grasp implies, with its nominal size (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObjectKind {
    /// Cylinder across the palm (axis along the hand's x), `diameter` x `length`.
    Cylinder {
        diameter: f64,
        length: f64,
    },
    Sphere {
        diameter: f64,
    },
    /// Disc with its axis along the palm normal.
    Disc {
        diameter: f64,
        thickness: f64,
    },
    /// Box aligned with the hand frame: x (across), y (along the fingers), z (palm normal).
    Block {
        size: [f64; 3],
    },
    /// Thin stick along the hand's y axis (pens, sticks).
    Stick {
        diameter: f64,
        length: f64,
    },
}

/// One canonical grasp.
#[derive(Debug, Clone, Copy)]
pub struct GraspPose {
    pub feix: u8,
    /// θ in the hand model's order.
    pub theta: [f64; NUM_THETA],
    pub object: ObjectKind,
    /// Joints whose pads touch the object (thumb tip first).
    pub contacts: &'static [usize],
    /// Whether the palm presses on the object (power grasps).
    pub palm: bool,
}

const T: usize = 4; // thumb tip
const I: usize = 8;
const M: usize = 12;
const R: usize = 16;
const L: usize = 20;

/// Thumb (CMC flex, CMC abd, MCP, IP), the four fingers (MCP flex, PIP, DIP) and their spread.
const fn pose(thumb: [f64; 4], fingers: [[f64; 3]; 4], spread: f64) -> [f64; NUM_THETA] {
    let mut t = [0.0; NUM_THETA];
    t[0] = thumb[0];
    t[1] = thumb[1];
    t[2] = thumb[2];
    t[3] = thumb[3];
    let spreads = [spread, 0.0, -spread, -1.5 * spread];
    let mut f = 0;
    while f < 4 {
        t[4 + 4 * f] = fingers[f][0];
        t[5 + 4 * f] = spreads[f];
        t[6 + 4 * f] = fingers[f][1];
        t[7 + 4 * f] = fingers[f][2];
        f += 1;
    }
    t
}

const CURLED: [f64; 3] = [1.25, 1.6, 1.0];
const WRAP_S: [f64; 3] = [1.0, 1.45, 0.85];
const WRAP_M: [f64; 3] = [0.8, 1.15, 0.7];
const WRAP_L: [f64; 3] = [0.5, 0.75, 0.45];
const PAD: [f64; 3] = [0.55, 0.45, 0.3];
const FLAT: [f64; 3] = [0.15, 0.05, 0.05];

use ObjectKind::{Block, Cylinder, Disc, Sphere, Stick};

/// The 33 canonical grasps, in Feix order.
pub const GRASPS: [GraspPose; NUM_FEIX] = [
    g(
        1,
        pose([0.6, 0.3, 0.3, 0.3], [WRAP_L; 4], 0.05),
        Cylinder { diameter: 70.0, length: 160.0 },
        &[T, I, M, R, L],
        true,
    ),
    g(
        2,
        pose([0.9, 0.1, 0.6, 0.6], [WRAP_S; 4], 0.0),
        Cylinder { diameter: 30.0, length: 140.0 },
        &[T, I, M, R, L],
        true,
    ),
    g(
        3,
        pose([0.7, 0.2, 0.4, 0.4], [WRAP_M; 4], 0.0),
        Cylinder { diameter: 45.0, length: 150.0 },
        &[T, I, M, R, L],
        true,
    ),
    g(
        4,
        pose([0.1, -0.4, 0.1, 0.1], [WRAP_M; 4], 0.0),
        Cylinder { diameter: 40.0, length: 150.0 },
        &[I, M, R, L],
        true,
    ),
    g(
        5,
        pose([0.3, -0.3, 0.2, 0.2], [WRAP_S; 4], 0.0),
        Cylinder { diameter: 20.0, length: 130.0 },
        &[I, M, R, L],
        true,
    ),
    g(
        6,
        pose([1.0, 0.4, 0.3, 0.2], [PAD; 4], 0.02),
        Cylinder { diameter: 22.0, length: 110.0 },
        &[T, I, M, R, L],
        false,
    ),
    g(
        7,
        pose([1.0, 0.4, 0.3, 0.2], [PAD, PAD, PAD, CURLED], 0.02),
        Cylinder { diameter: 22.0, length: 90.0 },
        &[T, I, M, R],
        false,
    ),
    g(
        8,
        pose([0.95, 0.4, 0.3, 0.2], [PAD, PAD, CURLED, CURLED], 0.02),
        Cylinder { diameter: 20.0, length: 70.0 },
        &[T, I, M],
        false,
    ),
    g(
        9,
        pose([0.9, 0.4, 0.3, 0.2], [[0.6, 0.5, 0.3], CURLED, CURLED, CURLED], 0.0),
        Sphere { diameter: 16.0 },
        &[T, I],
        false,
    ),
    g(
        10,
        pose([0.5, 0.5, 0.3, 0.3], [[0.5, 0.7, 0.4]; 4], 0.25),
        Disc { diameter: 90.0, thickness: 25.0 },
        &[T, I, M, R, L],
        true,
    ),
    g(11, pose([0.8, 0.4, 0.3, 0.3], [[0.6, 0.8, 0.5]; 4], 0.2), Sphere { diameter: 70.0 }, &[T, I, M, R, L], true),
    g(
        12,
        pose([0.8, 0.6, 0.2, 0.2], [[0.4, 0.4, 0.3]; 4], 0.3),
        Disc { diameter: 70.0, thickness: 12.0 },
        &[T, I, M, R, L],
        false,
    ),
    g(13, pose([0.9, 0.5, 0.3, 0.3], [[0.5, 0.6, 0.4]; 4], 0.2), Sphere { diameter: 50.0 }, &[T, I, M, R, L], false),
    g(
        14,
        pose([1.0, 0.4, 0.4, 0.3], [[0.6, 0.7, 0.4], [0.6, 0.7, 0.4], CURLED, CURLED], 0.05),
        Sphere { diameter: 30.0 },
        &[T, I, M],
        false,
    ),
    g(
        15,
        pose([-0.2, 0.5, 0.0, 0.0], [[0.2, 1.5, 1.0]; 4], 0.0),
        Cylinder { diameter: 20.0, length: 130.0 },
        &[I, M, R, L],
        false,
    ),
    g(16, pose([0.3, -0.3, 0.3, 0.2], [[1.1, 1.5, 0.8]; 4], 0.0), Block { size: [50.0, 60.0, 2.0] }, &[T, I], false),
    g(
        17,
        pose([0.6, -0.1, 0.4, 0.3], [[0.2, 0.1, 0.1], WRAP_S, WRAP_S, WRAP_S], 0.0),
        Cylinder { diameter: 25.0, length: 130.0 },
        &[M, R, L],
        true,
    ),
    g(
        18,
        pose([0.6, 0.6, 0.1, 0.1], [[0.35, 0.1, 0.05]; 4], 0.05),
        Block { size: [120.0, 80.0, 20.0] },
        &[T, I, M, R, L],
        false,
    ),
    g(
        19,
        pose([0.5, 0.3, 0.3, 0.6], [[0.3, 0.8, 0.3], [0.5, 0.9, 0.5], [0.9, 1.2, 0.8], [0.9, 1.2, 0.8]], 0.05),
        Stick { diameter: 8.0, length: 90.0 },
        &[T, I, M],
        false,
    ),
    g(
        20,
        pose([0.7, 0.2, 0.4, 0.3], [[0.5, 0.6, 0.2], [0.8, 1.0, 0.5], [1.0, 1.3, 0.8], [1.0, 1.3, 0.8]], 0.0),
        Stick { diameter: 9.0, length: 140.0 },
        &[T, I, M],
        false,
    ),
    g(
        21,
        pose([0.8, 0.3, 0.4, 0.3], [[0.6, 0.9, 0.5], [0.7, 1.0, 0.6], [1.0, 1.3, 0.8], CURLED], 0.05),
        Stick { diameter: 12.0, length: 100.0 },
        &[T, I, M],
        false,
    ),
    g(
        22,
        pose([0.8, 0.3, 0.1, 0.05], [[0.7, 0.05, 0.05]; 4], 0.0),
        Block { size: [70.0, 50.0, 6.0] },
        &[T, I, M, R, L],
        false,
    ),
    g(
        23,
        pose([0.3, 0.0, 0.2, 0.2], [[0.2, 0.2, 0.1], [0.2, 0.2, 0.1], [0.6, 0.9, 0.6], [0.7, 1.0, 0.7]], 0.0),
        Stick { diameter: 9.0, length: 130.0 },
        &[I, M],
        false,
    ),
    g(
        24,
        pose([1.0, 0.4, 0.5, 0.6], [[0.7, 1.0, 0.6], [0.6, 0.9, 0.5], [0.6, 0.9, 0.5], [0.6, 0.9, 0.5]], 0.0),
        Sphere { diameter: 8.0 },
        &[T, I],
        false,
    ),
    g(
        25,
        pose([0.4, -0.2, 0.3, 0.4], [[0.9, 1.3, 0.7], [0.9, 1.3, 0.7], [1.1, 1.5, 0.9], [1.1, 1.5, 0.9]], 0.0),
        Stick { diameter: 10.0, length: 110.0 },
        &[T, I, M],
        false,
    ),
    g(
        26,
        pose([0.8, 0.4, 0.3, 0.3], [[0.7, 0.9, 0.5], [0.7, 0.9, 0.5], [0.7, 0.9, 0.5], CURLED], 0.15),
        Sphere { diameter: 55.0 },
        &[T, I, M, R],
        true,
    ),
    g(
        27,
        pose([0.9, 0.5, 0.3, 0.3], [[0.6, 0.7, 0.4], [0.6, 0.7, 0.4], [0.6, 0.7, 0.4], CURLED], 0.1),
        Sphere { diameter: 35.0 },
        &[T, I, M, R],
        false,
    ),
    g(
        28,
        pose([0.8, 0.4, 0.3, 0.3], [[0.7, 0.9, 0.5], [0.7, 0.9, 0.5], CURLED, CURLED], 0.1),
        Sphere { diameter: 45.0 },
        &[T, I, M],
        true,
    ),
    g(
        29,
        pose([0.2, -0.4, 0.1, 0.1], [[0.9, 1.2, 0.7]; 4], 0.0),
        Stick { diameter: 12.0, length: 150.0 },
        &[T, I],
        false,
    ),
    g(30, pose([0.1, -0.3, 0.05, 0.05], [FLAT; 4], 0.02), Block { size: [100.0, 220.0, 30.0] }, &[I, M, R, L], true),
    g(
        31,
        pose([0.7, 0.3, 0.5, 0.4], [[0.9, 1.1, 0.6], [1.1, 1.4, 0.8], [1.1, 1.4, 0.8], [1.1, 1.4, 0.8]], 0.0),
        Cylinder { diameter: 60.0, length: 100.0 },
        &[T, I],
        false,
    ),
    g(
        32,
        pose([0.5, -0.1, 0.3, 0.3], [[0.4, 0.3, 0.2], [1.0, 1.4, 0.8], [1.0, 1.4, 0.8], [1.0, 1.4, 0.8]], 0.0),
        Stick { diameter: 10.0, length: 140.0 },
        &[T, I],
        false,
    ),
    g(
        33,
        pose([1.0, 0.3, 0.4, 0.1], [[0.9, 1.2, 0.2], [0.5, 0.8, 0.4], [0.5, 0.8, 0.4], [0.5, 0.8, 0.4]], 0.0),
        Sphere { diameter: 10.0 },
        &[T, I],
        false,
    ),
];

const fn g(feix: u8, theta: [f64; NUM_THETA], object: ObjectKind, contacts: &'static [usize], palm: bool) -> GraspPose {
    GraspPose { feix, theta, object, contacts, palm }
}

/// The canonical grasp of a Feix type.
pub fn grasp(feix: Feix) -> &'static GraspPose {
    &GRASPS[feix.index()]
}

/// Half the object's size across the grip: how far each contact pad's surface sits from the
/// grip centre.
fn grip_radius_mm(kind: ObjectKind) -> f64 {
    match kind {
        ObjectKind::Cylinder { diameter, .. }
        | ObjectKind::Sphere { diameter }
        | ObjectKind::Disc { diameter, .. }
        | ObjectKind::Stick { diameter, .. } => 0.5 * diameter,
        ObjectKind::Block { size } => 0.5 * size[0].min(size[1]).min(size[2]),
    }
}

fn grip_centre(joints: &[DVec3; NUM_JOINTS], rot: DMat3, t: DVec3, grasp: &GraspPose) -> DVec3 {
    if grasp.palm {
        // Power grasps: the object lies on the palm.
        return rot * (PALM_MM + DVec3::NEG_Z * grip_radius_mm(grasp.object)) + t;
    }
    let mut sum = DVec3::ZERO;
    for &j in grasp.contacts {
        sum += joints[j];
    }
    let mut n = grasp.contacts.len();
    if grasp.palm {
        sum += rot * PALM_MM + t;
        n += 1;
    }
    sum / n.max(1) as f64
}

/// Closes the grip: a few damped Gauss–Newton steps on θ bring each contact pad to the
/// object's surface around the grip centre, staying near the given posture.
pub fn close_grip(geometry: &HandGeometry, params: &HandParams, grasp: &GraspPose) -> HandParams {
    use nalgebra::{SMatrix, SVector};
    let mut p = *params;
    let rot = hand::rotation_matrix(p.rotation());
    let t = p.translation_mm();
    let radius = grip_radius_mm(grasp.object);
    let start = p.theta;
    for _ in 0..12 {
        let (joints, jac) = hand::forward_with_jacobian(geometry, &p);
        let centre = grip_centre(&joints, rot, t, grasp);
        let mut jtj = SMatrix::<f64, NUM_THETA, NUM_THETA>::zeros();
        let mut jte = SVector::<f64, NUM_THETA>::zeros();
        let mut cost = 0.0;
        for &j in grasp.contacts {
            let dir = (joints[j] - centre).normalize_or_zero();
            let target = centre + dir * (radius + joint_radius_mm(j));
            let e = joints[j] - target;
            cost += e.length_squared();
            for a in 0..3 {
                let row = jac.fixed_view::<1, NUM_THETA>(3 * j + a, 0).transpose();
                jtj += row * row.transpose();
                jte += row * e[a];
            }
        }
        if cost < 1.0 {
            break;
        }
        // Damping plus a pull back toward the sampled posture (mm² per rad²).
        let prior = 400.0;
        for i in 0..NUM_THETA {
            jtj[(i, i)] += 200.0 + prior;
            jte[i] += prior * (p.theta[i] - start[i]);
        }
        let Some(chol) = jtj.cholesky() else { break };
        let step = chol.solve(&jte);
        let mut theta = p.theta;
        for i in 0..NUM_THETA {
            theta[i] -= step[i];
        }
        p.theta = hand::clamp_theta(&theta);
    }
    p
}

/// Palm surface point (hand frame) that power grasps press against.
const PALM_MM: DVec3 = DVec3::new(2.0, 55.0, -16.0);

/// The object of `grasp` placed for hand pose `params` (all in the frame of φ), sized so
/// that no phalanx sinks more than [`MAX_PENETRATION_MM`] into it, with the size factor `scale`
/// applied to the nominal size first.
pub fn place_object(geometry: &HandGeometry, params: &HandParams, grasp: &GraspPose, scale: f64) -> Shape {
    let joints = hand::forward(geometry, params);
    let rot = hand::rotation_matrix(params.rotation());
    let t = params.translation_mm();
    let mut centre = grip_centre(&joints, rot, t, grasp);
    let mut factor = scale;
    let mut shape = make(grasp.object, factor, centre, rot);
    // Push the object away from the deepest phalanx and shrink it a little, until it fits.
    for _ in 0..200 {
        let (pen, deepest) = deepest_penetration(&joints, &shape);
        if pen <= MAX_PENETRATION_MM {
            break;
        }
        let away = (centre - deepest).normalize_or_zero();
        centre += away * (0.5 * pen);
        factor *= 0.97;
        shape = make(grasp.object, factor, centre, rot);
    }
    shape
}

fn make(kind: ObjectKind, f: f64, c: DVec3, rot: DMat3) -> Shape {
    let x = rot * DVec3::X;
    let y = rot * DVec3::Y;
    let z = rot * DVec3::Z;
    match kind {
        ObjectKind::Cylinder { diameter, length } => {
            Shape::Cylinder { a: c - x * (0.5 * length), b: c + x * (0.5 * length), radius: 0.5 * diameter * f }
        }
        ObjectKind::Sphere { diameter } => Shape::Sphere { centre: c, radius: 0.5 * diameter * f },
        ObjectKind::Disc { diameter, thickness } => Shape::Cylinder {
            a: c - z * (0.5 * thickness * f),
            b: c + z * (0.5 * thickness * f),
            radius: 0.5 * diameter * f,
        },
        ObjectKind::Block { size } => Shape::Cuboid {
            centre: c,
            rotation: rot,
            half_mm: DVec3::new(0.5 * size[0] * f, 0.5 * size[1] * f, 0.5 * size[2] * f.max(0.2)),
        },
        ObjectKind::Stick { diameter, length } => {
            // Pens lie along the fingers but tilted toward the thumb, as held.
            let axis = (y * 0.8 - x * 0.6).normalize();
            Shape::Cylinder { a: c - axis * (0.5 * length), b: c + axis * (0.5 * length), radius: 0.5 * diameter * f }
        }
    }
}

/// Signed distance from `p` to the surface of `shape` (negative inside).
pub fn signed_distance(shape: &Shape, p: DVec3) -> f64 {
    match *shape {
        Shape::Sphere { centre, radius } => p.distance(centre) - radius,
        Shape::Capsule { a, b, radius } => segment_distance(p, a, b) - radius,
        Shape::Cylinder { a, b, radius } => {
            let ba = b - a;
            let h = ba.length();
            let axis = ba / h;
            let along = (p - a).dot(axis);
            let radial = (p - a - axis * along).length();
            let d = DVec3::new(radial - radius, (along - 0.5 * h).abs() - 0.5 * h, 0.0);
            let outside = DVec3::new(d.x.max(0.0), d.y.max(0.0), 0.0).length();
            outside + d.x.max(d.y).min(0.0)
        }
        Shape::Cuboid { centre, rotation, half_mm } => {
            let q = (rotation.transpose() * (p - centre)).abs() - half_mm;
            q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
        }
        Shape::Ellipsoid { centre, axes } => {
            // Not exact; scaled distance is enough for placement checks.
            let l = axes.inverse() * (p - centre);
            (l.length() - 1.0) * axes.x_axis.length().min(axes.y_axis.length()).min(axes.z_axis.length())
        }
    }
}

fn segment_distance(p: DVec3, a: DVec3, b: DVec3) -> f64 {
    let ba = b - a;
    let h = ((p - a).dot(ba) / ba.length_squared().max(1e-12)).clamp(0.0, 1.0);
    p.distance(a + ba * h)
}

/// How deep (mm) the deepest phalanx capsule sinks into `shape` (0 if none).
pub fn max_penetration(joints: &[DVec3; NUM_JOINTS], shape: &Shape) -> f64 {
    deepest_penetration(joints, shape).0
}

fn deepest_penetration(joints: &[DVec3; NUM_JOINTS], shape: &Shape) -> (f64, DVec3) {
    let mut worst = (0.0, DVec3::ZERO);
    for f in 0..5 {
        let base = 1 + 4 * f;
        for k in 0..3 {
            let (a, b) = (joints[base + k], joints[base + k + 1]);
            let r = joint_radius_mm(base + k + 1);
            for s in 0..=8 {
                let p = a + (b - a) * (s as f64 / 8.0);
                let pen = r - signed_distance(shape, p);
                if pen > worst.0 {
                    worst = (pen, p);
                }
            }
        }
    }
    worst
}

/// How far the rig's instances of a grasp stray from its canonical posture: σ of the
/// jitter on every joint angle (radians).
pub const THETA_JITTER_RAD: f64 = 0.06;

/// A varied instance of a grasp: θ jittered (σ `THETA_JITTER_RAD`) within the limits.
pub fn sample_theta(grasp: &GraspPose, rng: &mut Rng) -> [f64; NUM_THETA] {
    sample_theta_with(grasp, THETA_JITTER_RAD, rng)
}

/// `sample_theta` with a jitter of `sigma_rad`; the same random draws for every `sigma_rad`.
pub fn sample_theta_with(grasp: &GraspPose, sigma_rad: f64, rng: &mut Rng) -> [f64; NUM_THETA] {
    let mut t = grasp.theta;
    for v in &mut t {
        *v += sigma_rad * rng.normal();
    }
    hand::clamp_theta(&t)
}

/// Per-person finger scales: one hand size with small per-finger differences.
pub fn sample_gamma(rng: &mut Rng) -> [f64; 5] {
    let size = rng.range(0.88, 1.12);
    std::array::from_fn(|_| size * (1.0 + 0.03 * rng.normal()))
}

/// The canonical θ of every grasp differs from every other's (the classifier needs them apart).
pub fn min_pairwise_theta_distance() -> f64 {
    let mut best = f64::MAX;
    for (i, a) in GRASPS.iter().enumerate() {
        for b in &GRASPS[i + 1..] {
            let d: f64 = a.theta.iter().zip(&b.theta).map(|(x, y)| (x - y) * (x - y)).sum();
            best = best.min(d.sqrt());
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use egograsp::taxonomy::FEIX;

    #[test]
    fn table_is_in_feix_order_and_poses_are_distinct_and_legal() {
        for (i, g) in GRASPS.iter().enumerate() {
            assert_eq!(usize::from(g.feix), i + 1);
            assert_eq!(FEIX[i].number, g.feix);
            assert_eq!(hand::limit_violation(&g.theta), 0.0, "Feix {} outside limits", g.feix);
        }
        assert!(min_pairwise_theta_distance() > 0.15, "{}", min_pairwise_theta_distance());
    }

    #[test]
    fn objects_are_held_without_sinking_in() {
        let geometry = HandGeometry::default();
        let mut rng = Rng::new(3);
        for g in &GRASPS {
            for _ in 0..4 {
                let params = HandParams {
                    theta: sample_theta(g, &mut rng),
                    gamma: sample_gamma(&mut rng),
                    phi: [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 0.0, 50.0, 400.0],
                };
                let params = close_grip(&geometry, &params, g);
                let shape = place_object(&geometry, &params, g, rng.range(0.85, 1.15));
                let joints = hand::forward(&geometry, &params);
                let pen = max_penetration(&joints, &shape);
                assert!(pen <= MAX_PENETRATION_MM, "Feix {}: {pen:.1} mm", g.feix);
                // Held: some contact pad within 15 mm of the surface.
                let near =
                    g.contacts.iter().map(|&j| signed_distance(&shape, joints[j]).abs()).fold(f64::MAX, f64::min);
                assert!(near < 15.0 + joint_radius_mm(4), "Feix {}: nearest contact {near:.1} mm away", g.feix);
            }
        }
    }
}
