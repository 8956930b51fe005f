//! Scenes of the synthetic rig: a sampled egocentric hand with its grasp, object, skin,
//! light and background, and the cameras that see it.

use glam::{DMat3, DVec2, DVec3};

use crate::camera::{Camera, Intrinsics};
use crate::hand::{self, HandGeometry, HandParams};
use crate::render::{Background, Label, Light, Primitive, Render, Renderer, Scene, Surface};
use crate::rng::Rng;
use crate::synth::grasps::{self, GRASPS};
use crate::synth::hand_geometry::{SKIN_TONES, hand_primitives, joint_radius_mm};
use egograsp::skeleton::NUM_JOINTS;
use egograsp::taxonomy::Feix;

/// The elbow of the right arm every scene draws, seen from the head (camera frame, mm):
/// below, to the right, a little behind.
pub(crate) const ELBOW_MM: DVec3 = DVec3::new(260.0, 420.0, 120.0);

/// One sampled moment: the hand, what it holds, and how the world looks.
#[derive(Debug, Clone)]
pub struct Moment {
    pub feix: Feix,
    /// Hand pose in the egocentric camera's frame (mm).
    pub params: HandParams,
    pub joints_mm: [DVec3; NUM_JOINTS],
    pub object: crate::render::Shape,
    pub object_colour: [f32; 3],
    pub skin: [f32; 3],
    pub light: Light,
    pub background: Background,
    /// The realistic style's additions (`synth::look::realize`); None renders the classic look.
    pub realism: Option<std::sync::Arc<crate::synth::look::Realism>>,
}

/// The hand frame's axes in the egocentric camera (x right, y down, z forward): fingers
/// forward and up, the back of the hand toward the wearer.
fn ego_base_rotation() -> DMat3 {
    let y = DVec3::new(-0.25, -0.35, 0.9).normalize();
    let z_guess = DVec3::new(0.1, -0.9, -0.35);
    let z = (z_guess - y * z_guess.dot(y)).normalize();
    let x = y.cross(z);
    DMat3::from_cols(x, y, z)
}

/// Axis-angle vector of a rotation matrix.
pub fn rotation_vector(m: DMat3) -> DVec3 {
    let q = glam::DQuat::from_mat3(&m);
    let (axis, angle) = q.to_axis_angle();
    axis * angle
}

/// Samples a moment of grasp `feix` (or a random one) from `rng`.
pub fn sample_moment(geometry: &HandGeometry, feix: Option<Feix>, rng: &mut Rng) -> Moment {
    sample_moment_with(geometry, feix, grasps::THETA_JITTER_RAD, rng)
}

/// `sample_moment` with the grasp's joint angles jittered by `theta_sigma_rad` (the same
/// random draws for every value, so only the posture differs).
pub fn sample_moment_with(geometry: &HandGeometry, feix: Option<Feix>, theta_sigma_rad: f64, rng: &mut Rng) -> Moment {
    let feix = feix.unwrap_or_else(|| Feix::all().nth(rng.below(GRASPS.len())).unwrap_or(Feix::LARGE_DIAMETER));
    let grasp = grasps::grasp(feix);
    let wobble = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * 0.25;
    let rot = hand::rotation_matrix(wobble) * ego_base_rotation();
    let r = rotation_vector(rot);
    let t = DVec3::new(rng.range(-40.0, 110.0), rng.range(40.0, 160.0), rng.range(320.0, 470.0));
    let params = HandParams {
        theta: grasps::sample_theta_with(grasp, theta_sigma_rad, rng),
        gamma: grasps::sample_gamma(rng),
        phi: [r.x, r.y, r.z, t.x, t.y, t.z],
    };
    let params = grasps::close_grip(geometry, &params, grasp);
    let object = grasps::place_object(geometry, &params, grasp, rng.range(0.85, 1.15));
    let joints_mm = hand::forward(geometry, &params);
    let tone = SKIN_TONES[rng.below(SKIN_TONES.len())];
    let skin = tone.map(|c| (c * rng.range(0.92, 1.08) as f32).clamp(0.0, 1.0));
    let hue = rng.f64();
    let object_colour = [
        (0.5 + 0.45 * (std::f64::consts::TAU * hue).cos()) as f32,
        (0.5 + 0.45 * (std::f64::consts::TAU * hue + 2.1).cos()) as f32,
        (0.5 + 0.45 * (std::f64::consts::TAU * hue + 4.2).cos()) as f32,
    ];
    let light = Light {
        direction: DVec3::new(rng.range(-0.6, 0.6), rng.range(0.3, 1.0), rng.range(0.2, 0.9)).normalize(),
        ambient: rng.range(0.25, 0.45) as f32,
        diffuse: rng.range(0.5, 0.8) as f32,
        rich: None,
    };
    let background = if rng.f64() < 0.3 {
        Background::Colour([0.1, rng.range(0.55, 0.75) as f32, 0.15])
    } else {
        Background::Procedural {
            seed: rng.next_u64() % 10_000,
            base: [rng.range(0.3, 0.7) as f32, rng.range(0.3, 0.7) as f32, rng.range(0.3, 0.7) as f32],
        }
    };
    Moment { feix, params, joints_mm, object, object_colour, skin, light, background, realism: None }
}

/// Joint-angle jitter (rad) that `vary_posture` adds on top of its blend of two grasps.
pub const POSTURE_SIGMA_RAD: f64 = 0.15;

/// Posture variety (`--posture P`): with probability `share`, the moment's joint angles become a
/// blend of its grasp's and another random grasp's (a uniform share of the way), jittered by
/// `sigma_rad` per angle (`--posture-sigma`, `POSTURE_SIGMA_RAD` by default); the grip then
/// closes on the object of whichever grasp the blend is nearer, which also becomes the
/// moment's label. The rig's 33 postures with 0.06 rad of jitter
/// are a narrow prior that a keypoint network can learn instead of reading the fingers; a hand
/// seen by a user's camera holds postures between and beyond them. Draws from `rng` only, and
/// nothing when `share` is 0. Wrist pose, hand size, light and background are unchanged.
pub fn vary_posture(moment: &mut Moment, geometry: &HandGeometry, share: f64, sigma_rad: f64, rng: &mut Rng) {
    if share <= 0.0 || rng.f64() >= share {
        return;
    }
    let a = grasps::grasp(moment.feix);
    let b = &GRASPS[rng.below(GRASPS.len())];
    let u = rng.f64();
    let mut params = moment.params;
    for (i, v) in params.theta.iter_mut().enumerate() {
        *v = (1.0 - u) * a.theta[i] + u * b.theta[i] + sigma_rad * rng.normal();
    }
    params.theta = hand::clamp_theta(&params.theta);
    let held = if u < 0.5 { a } else { b };
    let params = grasps::close_grip(geometry, &params, held);
    moment.object = grasps::place_object(geometry, &params, held, rng.range(0.85, 1.15));
    moment.joints_mm = hand::forward(geometry, &params);
    moment.params = params;
    if let Ok(f) = Feix::new(held.feix) {
        moment.feix = f;
    }
}

impl Moment {
    /// The renderable scene, with or without the object.
    pub fn scene(&self, with_object: bool) -> Scene {
        let rot = hand::rotation_matrix(self.params.rotation());
        let mut primitives = hand_primitives(&self.joints_mm, rot, self.skin, ELBOW_MM);
        if with_object {
            primitives.push(Primitive {
                shape: self.object.clone(),
                surface: Surface::Solid(self.object_colour),
                label: Label::Object,
            });
        }
        if let Some(r) = &self.realism {
            primitives = r.dress(primitives, &self.joints_mm, rot);
        }
        Scene { primitives, light: self.light.clone(), background: self.background.clone() }
    }

    /// A camera at the egocentric viewpoint (origin) aimed at the hand so that it fills about
    /// 80 % of a `width x height` image: the hand crop of the paper, at full resolution.
    pub fn crop_camera(&self, width: u32, height: u32) -> Camera {
        let centre = self.joints_mm.iter().copied().sum::<DVec3>() / NUM_JOINTS as f64;
        // Size from the joints' spread in a unit-focal view along the aim, plus the finger
        // thickness: the hand then spans about 80 % of the crop.
        let unit = Camera::look_at(Intrinsics::from_fov(2, 2, 1.0), DVec3::ZERO, centre, DVec3::NEG_Y);
        let mut spread: f64 = 0.0;
        for j in &self.joints_mm {
            let p = unit.to_camera(*j);
            spread = spread.max((p.x / p.z).abs()).max((p.y / p.z).abs());
        }
        let spread = spread + 15.0 / centre.length();
        let f = 0.4 * width.min(height) as f64 / spread.max(1e-3);
        let k = Intrinsics {
            width,
            height,
            fx: f,
            fy: f,
            cx: 0.5 * (width as f64 - 1.0),
            cy: 0.5 * (height as f64 - 1.0),
            // A wide-angle lens bends the crop a little (the realistic style).
            k1: self.realism.as_ref().map_or(0.0, |r| r.k1),
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        };
        Camera::look_at(k, DVec3::ZERO, centre, DVec3::NEG_Y)
    }
}

/// Why a joint is not seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Visibility {
    Visible,
    OccludedByObject,
    OccludedByHand,
    OutOfView,
}

/// Per-joint visibility: the ray from the camera to each joint meets the object, another part
/// of the hand, or the joint's own phalanges first.
pub fn joint_visibility(
    renderer: &Renderer,
    scene: &Scene,
    joints_world: &[DVec3; NUM_JOINTS],
) -> [Visibility; NUM_JOINTS] {
    let cam = &renderer.camera;
    std::array::from_fn(|j| {
        let p = cam.to_camera(joints_world[j]);
        let Some(px) = cam.project_camera(p) else { return Visibility::OutOfView };
        let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
        if px.x < -0.5 || px.y < -0.5 || px.x > w - 0.5 || px.y > h - 0.5 {
            return Visibility::OutOfView;
        }
        let dist = p.length();
        let Some((t, idx, _)) = renderer.trace(scene, p / dist) else { return Visibility::Visible };
        let r = joint_radius_mm(j);
        match scene.primitives[idx].label {
            Label::Object | Label::Cube | Label::Scenery if t < dist => Visibility::OccludedByObject,
            Label::Hand { joints } if !joints.contains(&(j as u8)) && t < dist - 1.5 * r => Visibility::OccludedByHand,
            _ => Visibility::Visible,
        }
    })
}

/// One rendered view with its annotation.
#[derive(Debug, Clone)]
pub struct View {
    pub camera: Camera,
    pub render: Render,
    pub joints_2d_px: [DVec2; NUM_JOINTS],
    /// Camera-frame joints (mm).
    pub joints_3d_mm: [DVec3; NUM_JOINTS],
    pub visibility: [Visibility; NUM_JOINTS],
}

/// Renders `scene` from `camera` with the joints' projections and visibility.
pub fn render_view(renderer: &Renderer, scene: &Scene, joints_world: &[DVec3; NUM_JOINTS]) -> View {
    let camera = renderer.camera;
    let joints_3d_mm = joints_world.map(|j| camera.to_camera(j));
    let joints_2d_px = joints_3d_mm.map(|p| camera.project_camera(p).unwrap_or(DVec2::splat(f64::NAN)));
    View {
        camera,
        render: renderer.render(scene),
        joints_2d_px,
        joints_3d_mm,
        visibility: joint_visibility(renderer, scene, joints_world),
    }
}

/// Adds sensor noise (σ in 8-bit levels) and an optional 3x3 blur, deterministically.
pub fn degrade(img: &mut image::RgbImage, noise_sigma: f64, blur: bool, rng: &mut Rng) {
    if blur {
        let src = img.clone();
        let (w, h) = src.dimensions();
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0u32; 3];
                let mut n = 0;
                for dy in -1i32..=1 {
                    for dx in -1i32..=1 {
                        let (xx, yy) = (x as i32 + dx, y as i32 + dy);
                        if xx >= 0 && yy >= 0 && (xx as u32) < w && (yy as u32) < h {
                            let p = src.get_pixel(xx as u32, yy as u32);
                            for c in 0..3 {
                                acc[c] += u32::from(p[c]);
                            }
                            n += 1;
                        }
                    }
                }
                img.put_pixel(x, y, image::Rgb(acc.map(|a| (a / n) as u8)));
            }
        }
    }
    if noise_sigma > 0.0 {
        for p in img.pixels_mut() {
            for c in 0..3 {
                let v = f64::from(p[c]) + noise_sigma * rng.normal();
                p[c] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vary_posture_moves_only_the_fingers_and_draws_nothing_at_zero() {
        let geometry = HandGeometry::default();
        let mut moved = 0;
        let mut theta_change = 0.0;
        for seed in 0..24u64 {
            let m = sample_moment(&geometry, None, &mut Rng::new(seed));
            // Share 0: nothing drawn, nothing changed.
            let mut same = m.clone();
            let mut rng = Rng::new(99);
            vary_posture(&mut same, &geometry, 0.0, POSTURE_SIGMA_RAD, &mut rng);
            assert_eq!(rng.next_u64(), Rng::new(99).next_u64(), "share 0 drew a number");
            assert_eq!(same.joints_mm, m.joints_mm);
            assert_eq!(same.params, m.params);
            // Share 1: a new posture on the same wrist, hand size and world.
            let mut v = m.clone();
            vary_posture(&mut v, &geometry, 1.0, POSTURE_SIGMA_RAD, &mut Rng::new(1000 + seed));
            assert_eq!(v.params.phi, m.params.phi, "the wrist pose moved");
            assert_eq!(v.params.gamma, m.params.gamma, "the hand size changed");
            assert_eq!(v.joints_mm[0], m.joints_mm[0], "the wrist joint moved");
            assert_eq!(v.skin, m.skin);
            assert_eq!(v.joints_mm, hand::forward(&geometry, &v.params), "joints do not follow the posture");
            assert_eq!(v.params.theta, hand::clamp_theta(&v.params.theta), "posture outside the joint limits");
            let d: f64 = v.params.theta.iter().zip(&m.params.theta).map(|(a, b)| (a - b).abs()).sum::<f64>()
                / v.params.theta.len() as f64;
            theta_change += d;
            if v.joints_mm != m.joints_mm {
                moved += 1;
            }
        }
        assert_eq!(moved, 24);
        // The rig's own jitter is 0.06 rad; the blend and 0.15 rad move each angle much more.
        let mean = theta_change / 24.0;
        assert!(mean > 0.12, "mean change per joint angle {mean:.3} rad");
    }

    #[test]
    fn posture_sigma_widens_the_postures() {
        let geometry = HandGeometry::default();
        // The same blends (the same stream) at two jitters: only the jitter differs.
        let mean_change = |sigma_rad: f64| {
            let mut total = 0.0;
            for seed in 0..24u64 {
                let m = sample_moment(&geometry, None, &mut Rng::new(seed));
                let mut v = m.clone();
                vary_posture(&mut v, &geometry, 1.0, sigma_rad, &mut Rng::new(1000 + seed));
                total += v.params.theta.iter().zip(&m.params.theta).map(|(a, b)| (a - b).abs()).sum::<f64>()
                    / v.params.theta.len() as f64;
            }
            total / 24.0
        };
        let (none, default, wide) = (mean_change(0.0), mean_change(POSTURE_SIGMA_RAD), mean_change(0.35));
        assert!(default > none + 0.03 && wide > default + 0.06, "{none:.3} / {default:.3} / {wide:.3} rad");
    }
}
