//! The realistic style of the synthetic rig, for sim-to-real training: skin with blotches,
//! pores, knuckle creases and nails; sleeves, watches and bare forearms; textured objects,
//! photographs and material textures behind the hand, distractors, coloured lights with
//! soft shadows and sheen; a wider range of hand orientations and larger objects, so that the
//! object hides fingers as it does from a head-mounted camera; and the camera's own faults
//! (lens distortion, white balance, exposure, vignetting, defocus, motion blur, noise, JPEG).
//!
//! Everything is drawn from its own random stream, after the classic moment is sampled, so a
//! classic render of a seed is unchanged by this module's existence.

use std::path::Path;
use std::sync::Arc;

use glam::{DMat3, DVec3};
use image::RgbImage;

use crate::dataset::DatasetError;
use crate::hand::{self, HandGeometry};
use crate::render::{Background, Label, Light, Primitive, RichLighting, Shape, Surface};
use crate::rng::Rng;
use crate::synth::grasps;
use crate::synth::hand_geometry::SKIN_TONES;
use crate::synth::scene::{ELBOW_MM, Moment};
use egograsp::skeleton::NUM_JOINTS;

/// Images the realistic style draws from: photographs (backgrounds) and material textures
/// (objects, sleeves, table tops). Without any, it falls back on procedural ones.
#[derive(Debug, Clone, Default)]
pub struct Assets {
    pub photos: Vec<Arc<RgbImage>>,
    pub textures: Vec<Arc<RgbImage>>,
    /// Parts of the style left out (the ablation of `train --style-omit`); none by default.
    pub omit: LookOmit,
    /// Share of hands whose skin is overlaid with a random material or checker
    /// (`train --hand-texture`; texture randomisation as in Tobin et al. 2017, so that the
    /// network locates joints by the hand's shape rather than by our skin's colours); 0 by
    /// default, and then no random number is drawn for it.
    pub hand_texture: f64,
    /// Share of realistic scenes with a work surface under the hands (`--table`): a textured
    /// plane seen from the head, pitched as a head bent over a desk sees it, below the hand,
    /// its object and the elbow; 0 by default, and then no random number is drawn for it.
    pub table: f64,
    /// Share of scenes (0 to 1) whose posture is varied beyond the rig's 33 grasps
    /// (`--posture`, `synth::scene::vary_posture`): any style; 0 by default, and then no random
    /// number is drawn for it.
    pub posture: f64,
    /// Joint-angle jitter (rad) of those scenes on top of the blend (`--posture-sigma`);
    /// `None`: `synth::scene::POSTURE_SIGMA_RAD`.
    pub posture_sigma_rad: Option<f64>,
}

/// Parts of the realistic style that can be left out one by one, to measure what each buys
/// (`train --style-omit views,skin,...`, the ablation in docs/models.md). Every random draw of
/// the style is still made with a part left out, so the rest of each image (pose, object,
/// the other parts) is the same as with it: rows of the ablation differ by one part only.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LookOmit {
    /// Pronation and supination of the hand, and the larger objects: the classic views.
    pub views: bool,
    /// Blotches, pores, flush, creases and nails: a flat skin of the same tone.
    pub skin: bool,
    /// Coloured key, fill and environment light, soft shadows, sheen, wrapped diffuse and
    /// blended normals: the classic Lambert shading.
    pub light: bool,
    /// Sleeves and watches: every forearm bare.
    pub arm: bool,
    /// Photographs and textures behind the hand, textured objects and distractors: procedural
    /// backdrops and plain-coloured objects, as in the classic style.
    pub scene: bool,
    /// Lens distortion, white balance, exposure, gamma, vignetting, defocus, motion blur,
    /// noise and JPEG: a clean camera.
    pub camera: bool,
    /// The organic hand surface (the smooth union of the hand's primitives, webs between the
    /// fingers): the plain union of capsules and the palm's ellipsoid.
    pub shape: bool,
}

impl LookOmit {
    pub const PARTS: [&'static str; 7] = ["views", "skin", "light", "arm", "scene", "camera", "shape"];

    /// Parses a comma-separated list of [`LookOmit::PARTS`] (empty: nothing left out).
    pub fn parse(list: &str) -> Result<LookOmit, String> {
        let mut o = LookOmit::default();
        for part in list.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            match part {
                "views" => o.views = true,
                "skin" => o.skin = true,
                "light" => o.light = true,
                "arm" => o.arm = true,
                "scene" => o.scene = true,
                "camera" => o.camera = true,
                "shape" => o.shape = true,
                other => {
                    return Err(format!("unknown style part `{other}` (known: {})", LookOmit::PARTS.join(", ")));
                }
            }
        }
        Ok(o)
    }

    /// The parts left out, comma-separated (empty for none).
    pub fn names(&self) -> String {
        let on = [self.views, self.skin, self.light, self.arm, self.scene, self.camera, self.shape];
        LookOmit::PARTS.iter().zip(on).filter(|(_, o)| *o).map(|(n, _)| *n).collect::<Vec<_>>().join(",")
    }

    pub fn is_none(&self) -> bool {
        *self == LookOmit::default()
    }
}

impl Assets {
    /// Splits a background list by name: files whose name starts with `texture` are
    /// materials, the others photographs (the layout `dev-tools/fetch-backgrounds.py` writes).
    pub fn from_named(images: Vec<(String, RgbImage)>) -> Assets {
        let mut a = Assets::default();
        for (name, img) in images {
            if name.starts_with("texture") {
                a.textures.push(Arc::new(img));
            } else {
                a.photos.push(Arc::new(img));
            }
        }
        a
    }

    /// Reads a backgrounds folder (PNG and JPEG, sorted by name).
    pub fn load(dir: &Path) -> Result<Assets, DatasetError> {
        Ok(Assets::from_named(crate::train::sample::load_named_backgrounds(dir)?))
    }

    pub fn is_empty(&self) -> bool {
        self.photos.is_empty() && self.textures.is_empty()
    }
}

/// Smooth value noise in [-1, 1] at `p` (units of its cells), seeded.
pub fn value_noise(p: DVec3, seed: u64) -> f32 {
    let f = p.floor();
    let t = p - f;
    let s = t * t * (DVec3::splat(3.0) - 2.0 * t);
    let (ix, iy, iz) = (f.x as i64, f.y as i64, f.z as i64);
    let h = |x: i64, y: i64, z: i64| -> f32 {
        // SplitMix64's finaliser over the seeded lattice point.
        let mut v = seed.wrapping_mul(0xD6E8_FEB8_6659_FD93)
            ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
        v = v.wrapping_add(0x9E37_79B9_7F4A_7C15);
        v = (v ^ (v >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        v = (v ^ (v >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        v ^= v >> 31;
        ((v >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    };
    let lerp = |a: f32, b: f32, t: f64| a + (b - a) * t as f32;
    let x00 = lerp(h(ix, iy, iz), h(ix + 1, iy, iz), s.x);
    let x10 = lerp(h(ix, iy + 1, iz), h(ix + 1, iy + 1, iz), s.x);
    let x01 = lerp(h(ix, iy, iz + 1), h(ix + 1, iy, iz + 1), s.x);
    let x11 = lerp(h(ix, iy + 1, iz + 1), h(ix + 1, iy + 1, iz + 1), s.x);
    lerp(lerp(x00, x10, s.y), lerp(x01, x11, s.y), s.z)
}

/// A crease line across a finger at a joint: points within `half_width_mm` of the plane
/// through `centre_mm` with normal `axis` (the bone) darken by up to `depth`.
#[derive(Debug, Clone)]
pub struct Crease {
    pub centre_mm: DVec3,
    pub axis: DVec3,
    pub half_width_mm: f64,
    pub reach_mm: f64,
    pub depth: f32,
}

/// A fingernail on the back of a distal phalanx.
#[derive(Debug, Clone)]
pub struct Nail {
    /// The fingertip cap's centre.
    pub tip_mm: DVec3,
    /// Along the phalanx, towards the tip.
    pub axis: DVec3,
    /// Out of the back of the finger.
    pub dorsal: DVec3,
    pub radius_mm: f64,
    pub length_mm: f64,
}

/// What a hand's skin looks like (`Surface::Skin`).
#[derive(Debug, Clone)]
pub struct SkinLook {
    pub tone: [f32; 3],
    /// Where blood shows (knuckles, fingertips, palm): a redder, darker tone.
    pub flush: [f32; 3],
    pub blotch_amount: f32,
    pub blotch_mm: f64,
    pub pore_amount: f32,
    pub seed: u64,
    pub creases: Vec<Crease>,
    pub nails: Vec<Nail>,
    pub nail_colour: [f32; 3],
    /// Knuckle centres, for the flush.
    pub knuckles_mm: Vec<DVec3>,
    /// Smoothing radius (mm) of the organic surface: the renderer draws the smooth union of
    /// the primitives wearing this skin (`render::SkinUnion`); 0 keeps their plain union.
    pub organic_mm: f64,
    /// A random material laid over the skin and its weight in (0, 1] (`Assets::hand_texture`).
    pub pattern: Option<(Surface, f32)>,
}

impl SkinLook {
    /// An even skin of `tone`: no blotches, pores, creases, nails or flush, the plain union.
    pub fn plain(tone: [f32; 3]) -> SkinLook {
        SkinLook {
            tone,
            flush: tone,
            blotch_amount: 0.0,
            blotch_mm: 10.0,
            pore_amount: 0.0,
            seed: 1,
            creases: Vec::new(),
            nails: Vec::new(),
            nail_colour: [0.9; 3],
            knuckles_mm: Vec::new(),
            organic_mm: 0.0,
            pattern: None,
        }
    }

    pub fn albedo(&self, p: DVec3) -> [f32; 3] {
        let skin = self.skin_albedo(p);
        match &self.pattern {
            None => skin,
            Some((surface, weight)) => {
                let over = crate::render::surface_albedo(surface, p);
                std::array::from_fn(|c| skin[c] * (1.0 - weight) + over[c] * weight)
            }
        }
    }

    fn skin_albedo(&self, p: DVec3) -> [f32; 3] {
        for n in &self.nails {
            let q = p - n.tip_mm;
            let along = q.dot(n.axis);
            let out = q.dot(n.dorsal) / n.radius_mm;
            let side = q.dot(n.axis.cross(n.dorsal)).abs() / n.radius_mm;
            if out > 0.45 && side < 0.72 && along > -n.length_mm && along < 0.75 * n.radius_mm {
                // The free edge is paler; the base (lunula side) a little pinker.
                let edge = ((along / n.radius_mm - 0.35) / 0.4).clamp(0.0, 1.0) as f32;
                return std::array::from_fn(|c| {
                    let base = 0.55 * self.tone[c] + 0.45 * self.nail_colour[c];
                    base + (0.97 - base) * 0.6 * edge
                });
            }
        }
        let blotch = value_noise(p / self.blotch_mm, self.seed);
        let pores = value_noise(p / 0.9, self.seed ^ 0x55);
        let mut flush = 0.5 + 0.5 * value_noise(p / (2.5 * self.blotch_mm), self.seed ^ 0xF1);
        for k in &self.knuckles_mm {
            let d = p.distance(*k);
            if d < 14.0 {
                flush += (1.0 - d as f32 / 14.0) * 0.8;
            }
        }
        let flush = (0.35 * flush).clamp(0.0, 0.6);
        let mut shade = 1.0 + self.blotch_amount * blotch + self.pore_amount * pores;
        for c in &self.creases {
            let q = p - c.centre_mm;
            let along = q.dot(c.axis).abs();
            if along < c.half_width_mm && (q - c.axis * q.dot(c.axis)).length() < c.reach_mm {
                let w = 1.0 - along / c.half_width_mm;
                shade -= c.depth * (w * w) as f32;
            }
        }
        std::array::from_fn(|i| (self.tone[i] * (1.0 - flush) + self.flush[i] * flush) * shade)
    }
}

/// Camera faults applied after rendering, the same for both images of a pair.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraEffects {
    pub white_balance: [f32; 3],
    pub exposure: f32,
    pub gamma: f32,
    pub vignette: f32,
    /// Gaussian σ (px) of the defocus blur; 0 for none.
    pub defocus_px: f32,
    /// Length (px) and direction (rad) of a linear motion blur; length 0 for none.
    pub motion_px: f32,
    pub motion_angle: f32,
    /// Read noise σ (8-bit levels) and shot-noise gain (σ² per level).
    pub read_noise: f32,
    pub shot_noise: f32,
    /// JPEG quality 1..=100; 0 for none.
    pub jpeg_quality: u8,
}

impl CameraEffects {
    /// A camera without faults: `develop` leaves the image as rendered.
    pub fn clean() -> CameraEffects {
        CameraEffects {
            white_balance: [1.0; 3],
            exposure: 1.0,
            gamma: 1.0,
            vignette: 0.0,
            defocus_px: 0.0,
            motion_px: 0.0,
            motion_angle: 0.0,
            read_noise: 0.0,
            shot_noise: 0.0,
            jpeg_quality: 0,
        }
    }
}

/// What the realistic style adds to a moment.
#[derive(Debug, Clone)]
pub struct Realism {
    pub skin: Arc<SkinLook>,
    pub forearm: Forearm,
    pub object_surface: Surface,
    pub distractors: Vec<Primitive>,
    pub camera: CameraEffects,
    /// Radial distortion of the crop camera (wide-angle lens).
    pub k1: f64,
}

/// What enters the frame behind the wrist.
#[derive(Debug, Clone)]
pub enum Forearm {
    Bare,
    /// A sleeve from `start_mm` behind the wrist, `radius_mm` thick.
    Sleeve {
        surface: Surface,
        start_mm: f64,
        radius_mm: f64,
    },
    /// A watch band at the wrist.
    Watch {
        band: [f32; 3],
        face: [f32; 3],
    },
}

fn range3(rng: &mut Rng, lo: f64, hi: f64) -> [f32; 3] {
    [rng.range(lo, hi) as f32, rng.range(lo, hi) as f32, rng.range(lo, hi) as f32]
}

/// A skin tone anywhere between the reference tones, with a small hue and saturation jitter.
fn skin_tone(rng: &mut Rng) -> [f32; 3] {
    let t = rng.range(0.0, (SKIN_TONES.len() - 1) as f64);
    let (i, f) = (t.floor() as usize, (t - t.floor()) as f32);
    let j = (i + 1).min(SKIN_TONES.len() - 1);
    let base: [f32; 3] = std::array::from_fn(|c| SKIN_TONES[i][c] * (1.0 - f) + SKIN_TONES[j][c] * f);
    let warm = rng.range(-0.05, 0.05) as f32;
    let gain = rng.range(0.9, 1.1) as f32;
    [(base[0] + warm) * gain, base[1] * gain, (base[2] - warm) * gain].map(|c| c.clamp(0.05, 1.0))
}

fn skin_look(joints: &[DVec3; NUM_JOINTS], rot: DMat3, rng: &mut Rng) -> SkinLook {
    let tone = skin_tone(rng);
    let flush = [tone[0] * 0.95, tone[1] * 0.72, tone[2] * 0.72];
    let x_h = rot * DVec3::X;
    let z_h = rot * DVec3::Z;
    let mut creases = Vec::new();
    let mut nails = Vec::new();
    let mut knuckles = Vec::new();
    for f in 0..5 {
        let base = 1 + 4 * f;
        for k in 0..3 {
            let (a, b) = (joints[base + k], joints[base + k + 1]);
            let axis = (b - a).normalize_or(rot * DVec3::Y);
            if k > 0 || f > 0 {
                // Creases at the finger's joints (the thumb's CMC has none on the surface).
                creases.push(Crease {
                    centre_mm: a,
                    axis,
                    half_width_mm: rng.range(0.6, 1.3),
                    reach_mm: 12.0,
                    depth: rng.range(0.08, 0.22) as f32,
                });
                knuckles.push(a);
            }
            if k == 2 {
                // Dorsal direction: the flexion axis (about x for fingers) crossed with the bone.
                let flex_axis = if f == 0 {
                    let c = (joints[base + 2] - joints[base + 1]).cross(b - a);
                    if c.length() > 1e-3 { c.normalize() } else { x_h }
                } else {
                    x_h
                };
                let mut dorsal = flex_axis.cross(axis).normalize_or(z_h);
                if f == 0 && dorsal.dot(z_h) < 0.0 {
                    dorsal = -dorsal;
                }
                let r = crate::synth::hand_geometry::joint_radius_mm(base + 3);
                nails.push(Nail {
                    tip_mm: b - axis * (0.8 * r),
                    axis,
                    dorsal,
                    radius_mm: r,
                    length_mm: rng.range(0.9, 1.3) * r,
                });
            }
        }
    }
    SkinLook {
        tone,
        flush,
        blotch_amount: rng.range(0.03, 0.1) as f32,
        blotch_mm: rng.range(6.0, 18.0),
        pore_amount: rng.range(0.0, 0.05) as f32,
        seed: rng.next_u64(),
        creases,
        nails,
        nail_colour: [rng.range(0.85, 1.0) as f32, rng.range(0.7, 0.8) as f32, rng.range(0.68, 0.78) as f32],
        knuckles_mm: knuckles,
        organic_mm: 0.0,
        pattern: None,
    }
}

/// Seed tag of the hand-texture draws (`Assets::hand_texture`): their own stream, derived
/// from the skin's seed, so that a share of 0 leaves every other draw of the style as it was.
const HAND_TEXTURE_STREAM: u64 = 0x7E47_0A11;

/// A material for the hand with probability `share`: a texture or photograph tiled every
/// 20-120 mm (a hand's size, so the pattern shows on it), or a checker; weight 0.4-1.
fn hand_pattern(assets: &Assets, skin_seed: u64, centre: DVec3) -> Option<(Surface, f32)> {
    if assets.hand_texture <= 0.0 {
        return None;
    }
    let mut rng = Rng::derive(skin_seed, HAND_TEXTURE_STREAM);
    if rng.f64() >= assets.hand_texture {
        return None;
    }
    let mut surface = material(assets, &mut rng, centre);
    if let Surface::Texture { tile_mm, .. } = &mut surface {
        *tile_mm = rng.range(20.0, 120.0);
    }
    Some((surface, rng.range(0.4, 1.0) as f32))
}

/// Seed tag of the table-top draws (`Assets::table`): their own stream, derived from the
/// skin's seed, so that a share of 0 leaves every other draw of the style as it was.
const TABLE_STREAM: u64 = 0x7AB1_E70B;

/// The lowest a shape reaches along the unit vector `up` (its minimum of `up . p`; for a
/// capped cylinder, the bound of the capsule around it, at most that low).
fn lowest_along(shape: &Shape, up: DVec3) -> f64 {
    match shape {
        Shape::Sphere { centre, radius } => centre.dot(up) - radius,
        Shape::Capsule { a, b, radius } | Shape::Cylinder { a, b, radius } => a.dot(up).min(b.dot(up)) - radius,
        Shape::Ellipsoid { centre, axes } => {
            centre.dot(up)
                - (axes.x_axis.dot(up).powi(2) + axes.y_axis.dot(up).powi(2) + axes.z_axis.dot(up).powi(2)).sqrt()
        }
        Shape::Cuboid { centre, rotation, half_mm } => {
            centre.dot(up)
                - half_mm.x * rotation.x_axis.dot(up).abs()
                - half_mm.y * rotation.y_axis.dot(up).abs()
                - half_mm.z * rotation.z_axis.dot(up).abs()
        }
    }
}

/// A work surface under the hands with probability `assets.table`. Egocentric manipulation
/// (GUN-71's daily activities, EgoDexter's desks) happens over a table seen from a head bent
/// down at it: a plane pitched 25-70° toward the camera (its normal `up` in the camera frame,
/// y down, z forward), 0-120 mm below the lowest of the hand, its object and the forearm up
/// to the elbow, so that nothing passes through it. Textured by a photograph (a poster or a
/// paper lying there) or a texture tiled every 150-900 mm, or a plain colour.
fn table_top(assets: &Assets, skin_seed: u64, joints_mm: &[DVec3; NUM_JOINTS], object: &Shape) -> Option<Primitive> {
    if assets.table <= 0.0 || assets.omit.scene {
        return None;
    }
    let mut rng = Rng::derive(skin_seed, TABLE_STREAM);
    if rng.f64() >= assets.table {
        return None;
    }
    let pitch = rng.range(25f64.to_radians(), 70f64.to_radians());
    let yaw = rng.range(-0.3, 0.3);
    let up = DMat3::from_rotation_y(yaw) * DVec3::new(0.0, -pitch.cos(), -pitch.sin());
    // Finger and forearm radii: joints are centres, the skin lies 10-40 mm around them.
    let hand_low = joints_mm.iter().map(|j| j.dot(up) - 12.0).fold(f64::INFINITY, f64::min);
    let arm_low = Shape::Capsule { a: joints_mm[0], b: ELBOW_MM, radius: 45.0 };
    let lowest = hand_low.min(lowest_along(object, up)).min(lowest_along(&arm_low, up));
    let level = lowest - rng.range(0.0, 120.0);
    // The camera (origin) must be above the surface.
    if level >= -50.0 {
        return None;
    }
    let across = DVec3::X.cross(up).normalize_or(DVec3::Z);
    let along = up.cross(across).normalize_or(DVec3::X);
    let thickness = 10.0;
    let centre = up * (level - thickness) + across * rng.range(0.0, 300.0);
    let surface = match rng.below(5) {
        0 => Surface::Solid(range3(&mut rng, 0.08, 0.9)),
        _ => match material(assets, &mut rng, centre) {
            Surface::Texture { image, tint, .. } => Surface::Texture {
                image,
                origin_mm: centre + along * rng.range(-500.0, 500.0),
                u_axis: along,
                v_axis: across,
                tile_mm: rng.range(150.0, 900.0),
                tint,
            },
            other => other,
        },
    };
    Some(Primitive {
        shape: Shape::Cuboid {
            centre,
            rotation: DMat3::from_cols(along, up, across),
            half_mm: DVec3::new(2500.0, thickness, 2500.0),
        },
        surface,
        label: Label::Scenery,
    })
}

/// A random tile of a texture from the assets, or procedural noise colours without any.
pub(crate) fn material(assets: &Assets, rng: &mut Rng, centre: DVec3) -> Surface {
    let u = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize_or(DVec3::X);
    let v = u.any_orthonormal_vector();
    let pick = |list: &Vec<Arc<RgbImage>>, rng: &mut Rng| list[rng.below(list.len())].clone();
    let image = if !assets.textures.is_empty() && rng.f64() < 0.7 {
        Some(pick(&assets.textures, rng))
    } else if !assets.photos.is_empty() && rng.f64() < 0.5 {
        Some(pick(&assets.photos, rng))
    } else {
        None
    };
    match image {
        Some(image) => Surface::Texture {
            image,
            origin_mm: centre,
            u_axis: u,
            v_axis: v,
            tile_mm: rng.range(40.0, 300.0),
            tint: range3(rng, 0.6, 1.15),
        },
        None => {
            let a = range3(rng, 0.05, 0.95);
            let b = range3(rng, 0.05, 0.95);
            Surface::Checker { a, b, cell_mm: rng.range(4.0, 30.0) }
        }
    }
}

/// A `w x h` patch of a random photograph (random scale, position and mirror), softened by
/// the defocus of a background far behind the hand; a texture, a flat green screen (for the
/// keying augmentation) or the classic procedural clutter otherwise.
pub(crate) fn background(assets: &Assets, w: u32, h: u32, rng: &mut Rng) -> Background {
    let roll = rng.f64();
    if roll < 0.1 {
        return Background::Colour([0.1, rng.range(0.55, 0.75) as f32, 0.15]);
    }
    let source = if roll < 0.8 && !assets.photos.is_empty() {
        Some(&assets.photos[rng.below(assets.photos.len())])
    } else if roll < 0.92 && !assets.textures.is_empty() {
        Some(&assets.textures[rng.below(assets.textures.len())])
    } else {
        None
    };
    let Some(src) = source else {
        return Background::Procedural { seed: rng.next_u64() % 10_000, base: range3(rng, 0.2, 0.8) };
    };
    let (sw, sh) = src.dimensions();
    let side = (rng.range(0.15, 0.9) * f64::from(sw.min(sh))).max(8.0) as u32;
    let x0 = rng.below((sw - side.min(sw) + 1) as usize) as u32;
    let y0 = rng.below((sh - side.min(sh) + 1) as usize) as u32;
    let mirror = rng.f64() < 0.5;
    let crop = image::imageops::crop_imm(src.as_ref(), x0, y0, side.min(sw), side.min(sh)).to_image();
    let mut patch = image::imageops::resize(&crop, w, h, image::imageops::FilterType::Triangle);
    if mirror {
        image::imageops::flip_horizontal_in_place(&mut patch);
    }
    let blur = rng.range(0.0, 2.5) as f32;
    if blur > 0.4 {
        patch = image::imageops::blur(&patch, blur);
    }
    Background::Image(Arc::new(patch))
}

/// Rotates a shape rigidly by `r` about `pivot`.
pub fn rotate_shape(shape: &Shape, r: DMat3, pivot: DVec3) -> Shape {
    let m = |p: DVec3| pivot + r * (p - pivot);
    match *shape {
        Shape::Sphere { centre, radius } => Shape::Sphere { centre: m(centre), radius },
        Shape::Capsule { a, b, radius } => Shape::Capsule { a: m(a), b: m(b), radius },
        Shape::Ellipsoid { centre, axes } => Shape::Ellipsoid { centre: m(centre), axes: r * axes },
        Shape::Cylinder { a, b, radius } => Shape::Cylinder { a: m(a), b: m(b), radius },
        Shape::Cuboid { centre, rotation, half_mm } => {
            Shape::Cuboid { centre: m(centre), rotation: r * rotation, half_mm }
        }
    }
}

/// Range (mm) of the organic surface's smoothing radius: 1.5 mm keeps the fingers apart and
/// rounds the joints; 4 mm grows webs a few millimetres deep and fills small gaps between
/// touching fingers.
pub const ORGANIC_MM: (f64, f64) = (1.5, 4.0);

/// Turns `moment` into its realistic version, drawing from `rng` only. `size` is the crop's
/// side in pixels (for the background patch).
pub fn realize(moment: &mut Moment, geometry: &HandGeometry, assets: &Assets, size: u32, rng: &mut Rng) {
    // Pose: a head-mounted camera sees the hand from the thumb side, the little-finger side
    // and the palm too, not only its back; and objects larger than the classic set hide more.
    let rot0 = hand::rotation_matrix(moment.params.rotation());
    {
        let wrist = moment.joints_mm[0];
        let along = rot0 * DVec3::Y;
        // Pronation and supination: a third of the views near the classic back-of-hand view,
        // a third from the thumb or little-finger side, a third with the palm (and what it
        // holds) turned toward the camera, which hides the fingers behind the object.
        let side = if rng.f64() < 0.5 { -1.0 } else { 1.0 };
        let angle = match rng.below(10) {
            0..=1 => rng.range(-0.5, 0.5),
            2..=4 => side * rng.range(0.5, 1.6),
            _ => side * rng.range(1.6, std::f64::consts::PI),
        };
        let roll = DMat3::from_axis_angle(along, angle);
        let tilt = DMat3::from_axis_angle(rot0 * DVec3::X, rng.range(-0.5, 0.5));
        let r = tilt * roll;
        // Left out, the classic view stays untouched (not re-derived through an identity
        // rotation, which would move joints by rounding).
        if !assets.omit.views {
            let rot = r * rot0;
            let rv = crate::synth::scene::rotation_vector(rot);
            let t = wrist + r * (moment.params.translation_mm() - wrist);
            moment.params.phi = [rv.x, rv.y, rv.z, t.x, t.y, t.z];
            moment.joints_mm = hand::forward(geometry, &moment.params);
            moment.object = rotate_shape(&moment.object, r, wrist);
        }
    }
    if rng.f64() < 0.5 {
        let scale = rng.range(1.1, 1.6);
        if !assets.omit.views {
            moment.object = grasps::place_object(geometry, &moment.params, grasps::grasp(moment.feix), scale);
        }
    }
    let rot = hand::rotation_matrix(moment.params.rotation());
    let mut skin_parts = skin_look(&moment.joints_mm, rot, rng);
    // Drawn from the look's own seed, not from `rng`: every other draw stays as it was before
    // the organic surface existed, so `--style-omit shape` renders the former style exactly.
    skin_parts.organic_mm = if assets.omit.shape {
        0.0
    } else {
        Rng::derive(skin_parts.seed, 0x0F6A_41C5).range(ORGANIC_MM.0, ORGANIC_MM.1)
    };
    skin_parts.pattern = hand_pattern(assets, skin_parts.seed, moment.joints_mm[0]);
    if assets.omit.skin {
        skin_parts.flush = skin_parts.tone;
        skin_parts.blotch_amount = 0.0;
        skin_parts.pore_amount = 0.0;
        skin_parts.creases.clear();
        skin_parts.nails.clear();
        skin_parts.knuckles_mm.clear();
    }
    let skin = Arc::new(skin_parts);
    moment.skin = skin.tone;
    let forearm = match rng.below(10) {
        0..=3 => Forearm::Bare,
        4..=8 => Forearm::Sleeve {
            surface: if rng.f64() < 0.4 {
                Surface::Solid(range3(rng, 0.03, 0.9))
            } else {
                material(assets, rng, moment.joints_mm[0])
            },
            start_mm: rng.range(15.0, 90.0),
            radius_mm: rng.range(31.0, 42.0),
        },
        _ => Forearm::Watch { band: range3(rng, 0.02, 0.5), face: range3(rng, 0.05, 0.9) },
    };
    let forearm = if assets.omit.arm { Forearm::Bare } else { forearm };
    let object_surface = match rng.below(4) {
        0 => Surface::Solid(range3(rng, 0.05, 0.95)),
        _ => material(assets, rng, moment.joints_mm[9]),
    };
    // Without the scene part the object keeps the classic moment's plain colour.
    let object_surface = if assets.omit.scene { Surface::Solid(moment.object_colour) } else { object_surface };
    // Distractors and a table top behind the hand: textured clutter with depth and shading.
    let far = moment.joints_mm.iter().map(|j| j.length()).fold(0.0, f64::max) + 60.0;
    let aim = (moment.joints_mm.iter().copied().sum::<DVec3>() / NUM_JOINTS as f64).normalize_or(DVec3::Z);
    let mut distractors = Vec::new();
    for _ in 0..rng.below(4) {
        let dir = (aim + DVec3::new(rng.range(-0.4, 0.4), rng.range(-0.4, 0.4), 0.0)).normalize_or(aim);
        let centre = dir * (far + rng.range(60.0, 400.0));
        let shape = if rng.f64() < 0.5 {
            let half = DVec3::new(rng.range(20.0, 120.0), rng.range(20.0, 120.0), rng.range(20.0, 120.0));
            let rv = DVec3::new(rng.normal(), rng.normal(), rng.normal());
            Shape::Cuboid { centre, rotation: hand::rotation_matrix(rv), half_mm: half }
        } else {
            let axis = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize_or(DVec3::Y);
            let len = rng.range(40.0, 250.0);
            Shape::Cylinder { a: centre - axis * len, b: centre + axis * len, radius: rng.range(15.0, 80.0) }
        };
        distractors.push(Primitive { shape, surface: material(assets, rng, centre), label: Label::Scenery });
    }
    if let Some(table) = table_top(assets, skin.seed, &moment.joints_mm, &moment.object) {
        distractors.push(table);
    }
    let key_warmth = rng.range(-0.25, 0.25) as f32;
    let key_colour = [1.0 + key_warmth, 1.0, 1.0 - key_warmth];
    let ambient_colour = range3(rng, 0.6, 1.2);
    let fill = rng.range(0.0, 0.35) as f32;
    let key = DVec3::new(rng.range(-1.0, 1.0), rng.range(-0.2, 1.0), rng.range(-0.3, 1.0)).normalize_or(DVec3::Y);
    moment.light = Light {
        direction: key,
        ambient: rng.range(0.15, 0.5) as f32,
        diffuse: rng.range(0.45, 1.0) as f32,
        rich: Some(RichLighting {
            key_colour,
            fill_direction: DVec3::new(-key.x + rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), key.z.abs() + 0.2)
                .normalize_or(DVec3::Z),
            fill_colour: range3(rng, 0.7, 1.2).map(|c| c * fill),
            ambient_colour,
            specular: rng.range(0.0, 0.3) as f32,
            shininess: rng.range(6.0, 40.0) as f32,
            skin_wrap: rng.range(0.15, 0.5) as f32,
            shadow_softness_rad: rng.range(0.02, 0.2),
            shadow_strength: rng.range(0.2, 0.85) as f32,
            blend_mm: rng.range(2.5, 5.0),
        }),
    };
    if assets.omit.light {
        moment.light.rich = None;
    }
    let photographed = background(assets, size, size, rng);
    if assets.omit.scene {
        distractors.clear();
    } else {
        moment.background = photographed;
    }
    let camera = CameraEffects {
        white_balance: [rng.range(0.8, 1.2) as f32, 1.0, rng.range(0.8, 1.2) as f32],
        exposure: rng.range(0.65, 1.4) as f32,
        gamma: rng.range(0.8, 1.25) as f32,
        vignette: rng.range(0.0, 0.35) as f32,
        defocus_px: if rng.f64() < 0.4 { rng.range(0.3, 1.6) as f32 } else { 0.0 },
        motion_px: if rng.f64() < 0.3 { rng.range(1.5, 7.0) as f32 } else { 0.0 },
        motion_angle: rng.range(0.0, std::f64::consts::PI) as f32,
        read_noise: rng.range(0.5, 5.0) as f32,
        shot_noise: rng.range(0.0, 0.25) as f32,
        jpeg_quality: if rng.f64() < 0.7 { rng.range(35.0, 95.0) as u8 } else { 0 },
    };
    let k1 = rng.range(-0.25, 0.05);
    let (camera, k1) = if assets.omit.camera { (CameraEffects::clean(), 0.0) } else { (camera, k1) };
    moment.realism = Some(Arc::new(Realism { skin, forearm, object_surface, distractors, camera, k1 }));
}

impl Realism {
    /// The hand, forearm and object primitives of the realistic style, from the classic ones.
    pub fn dress(&self, classic: Vec<Primitive>, joints: &[DVec3; NUM_JOINTS], rot: DMat3) -> Vec<Primitive> {
        let skin = Surface::Skin(self.skin.clone());
        let mut out: Vec<Primitive> = classic
            .into_iter()
            .map(|mut p| {
                p.surface = match p.label {
                    Label::Hand { .. } => skin.clone(),
                    Label::Object => self.object_surface.clone(),
                    _ => p.surface,
                };
                p
            })
            .collect();
        // The last hand primitive is the forearm (hand_primitives' order): the sleeve runs
        // along it, the watch sits on it at the wrist.
        let forearm = out.iter().rev().find_map(|p| match (&p.label, &p.shape) {
            (Label::Hand { joints: [0, 255, 255] }, Shape::Capsule { a, b, .. }) => Some((*a, *b)),
            _ => None,
        });
        if let Some((a, b)) = forearm {
            let dir = (b - a).normalize_or(rot * DVec3::NEG_Y);
            let wrist = joints[0];
            match &self.forearm {
                Forearm::Bare => {}
                Forearm::Sleeve { surface, start_mm, radius_mm } => out.push(Primitive {
                    shape: Shape::Capsule { a: wrist + dir * *start_mm, b: b + dir * 40.0, radius: *radius_mm },
                    surface: surface.clone(),
                    label: Label::Hand { joints: [0, 255, 255] },
                }),
                Forearm::Watch { band, face } => {
                    out.push(Primitive {
                        shape: Shape::Cylinder { a: wrist + dir * 22.0, b: wrist + dir * 42.0, radius: 29.5 },
                        surface: Surface::Solid(*band),
                        label: Label::Hand { joints: [0, 255, 255] },
                    });
                    let up = (rot * DVec3::Z - dir * (rot * DVec3::Z).dot(dir)).normalize_or(rot * DVec3::Z);
                    out.push(Primitive {
                        shape: Shape::Cylinder {
                            a: wrist + dir * 32.0 + up * 26.0,
                            b: wrist + dir * 32.0 + up * 32.0,
                            radius: 17.0,
                        },
                        surface: Surface::Solid(*face),
                        label: Label::Hand { joints: [0, 255, 255] },
                    });
                }
            }
        }
        out.extend(self.distractors.iter().cloned());
        out
    }
}

/// Applies the camera's faults to a rendered image in place (deterministic in `rng`).
pub fn develop(img: &mut RgbImage, fx: &CameraEffects, rng: &mut Rng) {
    let (w, h) = img.dimensions();
    if fx.motion_px >= 1.0 {
        let src = img.clone();
        let steps = fx.motion_px.round() as i32;
        let (dx, dy) = (fx.motion_angle.cos(), fx.motion_angle.sin());
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0f32; 3];
                for s in 0..=steps {
                    let t = s as f32 - 0.5 * steps as f32;
                    let xx = (x as f32 + t * dx).round().clamp(0.0, (w - 1) as f32) as u32;
                    let yy = (y as f32 + t * dy).round().clamp(0.0, (h - 1) as f32) as u32;
                    let p = src.get_pixel(xx, yy);
                    for c in 0..3 {
                        acc[c] += f32::from(p[c]);
                    }
                }
                img.put_pixel(x, y, image::Rgb(acc.map(|a| (a / (steps + 1) as f32).round() as u8)));
            }
        }
    }
    if fx.defocus_px > 0.25 {
        *img = image::imageops::blur(img, fx.defocus_px);
    }
    let (cx, cy) = (0.5 * (w as f32 - 1.0), 0.5 * (h as f32 - 1.0));
    let r2max = cx * cx + cy * cy;
    for (x, y, p) in img.enumerate_pixels_mut() {
        let r2 = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)) / r2max.max(1.0);
        let v = 1.0 - fx.vignette * r2;
        for c in 0..3 {
            let lin = f32::from(p[c]) / 255.0 * fx.white_balance[c] * fx.exposure * v;
            let mut level = lin.clamp(0.0, 1.0).powf(fx.gamma) * 255.0;
            let sigma = (fx.read_noise * fx.read_noise + fx.shot_noise * level).sqrt();
            level += sigma * rng.normal() as f32;
            p[c] = level.round().clamp(0.0, 255.0) as u8;
        }
    }
    if fx.jpeg_quality > 0 {
        let mut bytes = Vec::new();
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, fx.jpeg_quality.clamp(1, 100));
        if image::ImageEncoder::write_image(enc, img.as_raw(), w, h, image::ExtendedColorType::Rgb8).is_ok()
            && let Ok(decoded) = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
        {
            *img = decoded.to_rgb8();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn realized(seed: u64, omit: LookOmit) -> (Moment, Moment) {
        let geometry = HandGeometry::default();
        let mut rng = Rng::new(seed);
        let classic = crate::synth::scene::sample_moment(&geometry, None, &mut rng);
        let mut m = classic.clone();
        let assets = Assets { omit, ..Assets::default() };
        realize(&mut m, &geometry, &assets, 256, &mut Rng::new(seed ^ 0xABC));
        (classic, m)
    }

    /// Seed `seed`'s classic moment realised with `assets`, and the scene stream's next draw
    /// after it (equal between two runs when a part draws from a stream of its own).
    fn realized_with(seed: u64, tag: u64, assets: &Assets) -> (Moment, u64) {
        let geometry = HandGeometry::default();
        let mut m = crate::synth::scene::sample_moment(&geometry, None, &mut Rng::new(seed));
        let mut rng = Rng::new(seed ^ tag);
        realize(&mut m, &geometry, assets, 256, &mut rng);
        (m, rng.next_u64())
    }

    #[test]
    fn each_omitted_part_is_left_out_and_the_rest_of_the_image_stays_the_same() {
        assert_eq!(LookOmit::parse("").unwrap(), LookOmit::default());
        let all = LookOmit::parse("views, skin,light,arm,scene,camera,shape").unwrap();
        assert_eq!(all.names(), "views,skin,light,arm,scene,camera,shape");
        assert!(LookOmit::parse("skin,hair").unwrap_err().contains("`hair`"));
        let mut bare_arms = 0;
        for seed in 0..12 {
            let (classic, full) = realized(seed, LookOmit::default());
            let full_r = full.realism.clone().unwrap();
            for part in LookOmit::PARTS {
                let (_, m) = realized(seed, LookOmit::parse(part).unwrap());
                let r = m.realism.clone().unwrap();
                // What the part does not touch is drawn exactly as with it.
                if part != "views" {
                    assert_eq!(m.joints_mm, full.joints_mm, "{part}");
                }
                if part != "camera" {
                    assert_eq!(r.camera, full_r.camera, "{part}");
                }
                if part != "skin" {
                    assert_eq!(r.skin.creases.len(), full_r.skin.creases.len(), "{part}");
                }
                match part {
                    "views" => assert_eq!(m.joints_mm, classic.joints_mm),
                    "skin" => {
                        assert!(r.skin.creases.is_empty() && r.skin.nails.is_empty());
                        assert_eq!((r.skin.tone, r.skin.blotch_amount), (full_r.skin.tone, 0.0));
                    }
                    "light" => assert!(m.light.rich.is_none() && full.light.rich.is_some()),
                    "arm" => {
                        bare_arms += usize::from(!matches!(full_r.forearm, Forearm::Bare));
                        assert!(matches!(r.forearm, Forearm::Bare));
                    }
                    "scene" => {
                        assert!(r.distractors.is_empty());
                        assert!(matches!(r.object_surface, Surface::Solid(c) if c == classic.object_colour));
                    }
                    "camera" => assert_eq!((r.camera.clone(), r.k1), (CameraEffects::clean(), 0.0)),
                    "shape" => {
                        assert_eq!(r.skin.organic_mm, 0.0);
                        assert!((ORGANIC_MM.0..ORGANIC_MM.1).contains(&full_r.skin.organic_mm));
                    }
                    _ => unreachable!(),
                }
            }
        }
        assert!(bare_arms > 0, "no sleeve or watch in 12 moments: the arm test saw nothing to remove");
    }

    #[test]
    fn hand_texture_overlays_a_share_of_hands_and_leaves_every_other_draw_alone() {
        let assets_with = |share: f64| {
            let tile = RgbImage::from_fn(16, 16, |x, y| image::Rgb([(x * 16) as u8, (y * 16) as u8, 200]));
            Assets { textures: vec![Arc::new(tile)], hand_texture: share, ..Assets::default() }
        };
        let (mut overlaid, mut tiled) = (0, 0);
        for seed in 0..40 {
            let run = |share: f64| realized_with(seed, 0xABC, &assets_with(share));
            let (plain, plain_next) = run(0.0);
            let (half, half_next) = run(0.5);
            // The pattern has its own stream: the scene's stream and every other draw are
            // those of a run without it.
            assert_eq!(plain_next, half_next);
            assert_eq!(plain.joints_mm, half.joints_mm);
            let (p, h) = (plain.realism.unwrap(), half.realism.unwrap());
            assert!(p.skin.pattern.is_none());
            assert_eq!((p.skin.tone, p.skin.seed, p.skin.organic_mm), (h.skin.tone, h.skin.seed, h.skin.organic_mm));
            assert_eq!(p.camera, h.camera);
            if let Some((surface, weight)) = &h.skin.pattern {
                overlaid += 1;
                assert!((0.4..=1.0).contains(weight));
                if let Surface::Texture { tile_mm, .. } = surface {
                    tiled += 1;
                    assert!((20.0..120.0).contains(tile_mm));
                }
                // The skin's colour moves toward the material's on the hand.
                let differs = (0..20).any(|k| {
                    let q = half.joints_mm[k % 21] + DVec3::splat(k as f64 * 0.7);
                    let (a, b) = (p.skin.albedo(q), h.skin.albedo(q));
                    (0..3).any(|c| (a[c] - b[c]).abs() > 0.02)
                });
                assert!(differs, "seed {seed}");
            }
        }
        // A share of 0.5 over 40 hands; most patterns are the texture (0.7), the rest checkers.
        assert!((12..=28).contains(&overlaid), "{overlaid} of 40 overlaid");
        assert!(tiled >= overlaid / 3 && tiled < overlaid, "{tiled} of {overlaid} textured");
    }

    #[test]
    fn a_table_top_lies_under_the_hand_object_and_arm_and_leaves_every_other_draw_alone() {
        let tile = Arc::new(RgbImage::from_fn(16, 16, |x, y| image::Rgb([(x * 16) as u8, (y * 16) as u8, 90])));
        let assets_with = |share: f64| Assets { textures: vec![tile.clone()], table: share, ..Assets::default() };
        let mut tables = 0;
        for seed in 0..40 {
            let run = |share: f64| realized_with(seed, 0x7AB, &assets_with(share));
            let (plain, plain_next) = run(0.0);
            let (half, half_next) = run(0.5);
            assert_eq!(plain_next, half_next, "seed {seed}: the table drew from the scene's stream");
            assert_eq!(plain.joints_mm, half.joints_mm);
            let (p, h) = (plain.realism.unwrap(), half.realism.unwrap());
            assert_eq!(p.camera, h.camera);
            let (n_plain, n_half) = (p.distractors.len(), h.distractors.len());
            assert!(n_half == n_plain || n_half == n_plain + 1, "seed {seed}: {n_plain} distractors became {n_half}");
            if n_half == n_plain {
                continue;
            }
            tables += 1;
            let table = h.distractors.last().unwrap();
            let Shape::Cuboid { centre, rotation, half_mm } = &table.shape else { panic!("seed {seed}: not a slab") };
            assert_eq!(table.label, Label::Scenery);
            let up = rotation.y_axis;
            // The head bends 25-70° over the desk: `up` points back at the camera and up.
            assert!(up.y < -0.3 && up.z < -0.4, "seed {seed}: up {up}");
            let top = centre.dot(up) + half_mm.y;
            // The camera is above the surface, every joint 12 mm or more, the object and the
            // forearm down to the elbow are not cut by it.
            assert!(top < -50.0, "seed {seed}: camera {top} mm from the surface");
            for j in &half.joints_mm {
                assert!(j.dot(up) - top >= 12.0 - 1e-6, "seed {seed}: a joint {} mm above", j.dot(up) - top);
            }
            assert!(lowest_along(&half.object, up) >= top - 1e-6, "seed {seed}: the object goes through");
            let arm = Shape::Capsule { a: half.joints_mm[0], b: ELBOW_MM, radius: 45.0 };
            assert!(lowest_along(&arm, up) >= top - 1e-6, "seed {seed}: the forearm goes through");
            // Within reach: at most 120 mm below the lowest of them.
            let lowest = half
                .joints_mm
                .iter()
                .map(|j| j.dot(up) - 12.0)
                .fold(lowest_along(&half.object, up).min(lowest_along(&arm, up)), f64::min);
            assert!(lowest - top <= 120.0 + 1e-6, "seed {seed}: {} mm below", lowest - top);
        }
        assert!((12..=28).contains(&tables), "{tables} tables in 40 scenes at a share of 0.5");
    }

    #[test]
    fn lowest_along_matches_sampled_surfaces() {
        let up = DVec3::new(0.2, -0.7, -0.5).normalize();
        let rot = hand::rotation_matrix(DVec3::new(0.3, -0.4, 0.9));
        let shapes = [
            Shape::Sphere { centre: DVec3::new(1.0, 2.0, 3.0), radius: 4.0 },
            Shape::Capsule { a: DVec3::ZERO, b: DVec3::new(10.0, -20.0, 5.0), radius: 3.0 },
            Shape::Ellipsoid {
                centre: DVec3::new(5.0, 0.0, 1.0),
                axes: rot * DMat3::from_diagonal(DVec3::new(3.0, 8.0, 1.5)),
            },
            Shape::Cuboid { centre: DVec3::new(-4.0, 1.0, 0.0), rotation: rot, half_mm: DVec3::new(2.0, 7.0, 3.0) },
        ];
        for shape in &shapes {
            // The support point along -up is on the surface: sample the surface densely.
            let mut sampled = f64::INFINITY;
            let mut rng = Rng::new(3);
            for _ in 0..200_000 {
                let d = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
                let p = match shape {
                    Shape::Sphere { centre, radius } => *centre + d * *radius,
                    // A linear function is lowest at an end of the segment: sample the end spheres
                    // and the segment between them.
                    Shape::Capsule { a, b, radius } => {
                        *a + (*b - *a) * [0.0, 1.0, rng.f64()][rng.below(3)] + d * *radius
                    }
                    Shape::Ellipsoid { centre, axes } => *centre + *axes * d,
                    Shape::Cuboid { centre, rotation, half_mm } => *centre + *rotation * (d.signum() * *half_mm),
                    Shape::Cylinder { .. } => unreachable!("not sampled: its bound is the capsule's"),
                };
                sampled = sampled.min(p.dot(up));
            }
            let exact = lowest_along(shape, up);
            assert!(exact <= sampled + 1e-9 && sampled - exact < 0.05, "{shape:?}: {exact} against sampled {sampled}");
        }
    }

    #[test]
    fn value_noise_is_smooth_bounded_and_seeded() {
        let mut max_step = 0.0f32;
        for i in 0..2000 {
            let p = DVec3::new(i as f64 * 0.013, 0.37 * i as f64 * 0.01, 1.7);
            let a = value_noise(p, 7);
            let b = value_noise(p + DVec3::splat(0.001), 7);
            assert!((-1.0..=1.0).contains(&a));
            max_step = max_step.max((a - b).abs());
        }
        assert!(max_step < 0.02, "noise jumps by {max_step} over 0.001 cells");
        assert_ne!(value_noise(DVec3::new(0.5, 0.5, 0.5), 1), value_noise(DVec3::new(0.5, 0.5, 0.5), 2));
    }

    #[test]
    fn nails_sit_on_the_back_of_the_fingertip_and_creases_darken_the_joints() {
        let look = SkinLook {
            flush: [0.8, 0.5, 0.4],
            creases: vec![Crease {
                centre_mm: DVec3::new(0.0, 20.0, 0.0),
                axis: DVec3::Y,
                half_width_mm: 1.0,
                reach_mm: 12.0,
                depth: 0.2,
            }],
            nails: vec![Nail { tip_mm: DVec3::ZERO, axis: DVec3::Y, dorsal: DVec3::Z, radius_mm: 7.0, length_mm: 8.0 }],
            nail_colour: [0.95, 0.75, 0.72],
            ..SkinLook::plain([0.8, 0.6, 0.5])
        };
        let lum = |c: [f32; 3]| c[0] + c[1] + c[2];
        let back = look.albedo(DVec3::new(0.0, -3.0, 6.5));
        let pad = look.albedo(DVec3::new(0.0, -3.0, -6.5));
        assert!(back[2] > pad[2] + 0.1, "nail {back:?} vs pad {pad:?}");
        let on_crease = look.albedo(DVec3::new(0.0, 20.0, -6.0));
        let beside = look.albedo(DVec3::new(0.0, 23.0, -6.0));
        assert!(lum(on_crease) < 0.85 * lum(beside), "crease {on_crease:?} vs {beside:?}");
    }

    #[test]
    fn camera_effects_change_an_image_deterministically_and_keep_its_size() {
        let img = RgbImage::from_fn(64, 48, |x, y| image::Rgb([(x * 4) as u8, (y * 5) as u8, 128]));
        let fx = CameraEffects {
            white_balance: [1.1, 1.0, 0.9],
            exposure: 1.2,
            gamma: 0.9,
            vignette: 0.3,
            defocus_px: 1.0,
            motion_px: 4.0,
            motion_angle: 0.5,
            read_noise: 2.0,
            shot_noise: 0.1,
            jpeg_quality: 60,
        };
        let (mut a, mut b) = (img.clone(), img.clone());
        develop(&mut a, &fx, &mut Rng::new(3));
        develop(&mut b, &fx, &mut Rng::new(3));
        assert_eq!(a, b);
        assert_eq!(a.dimensions(), (64, 48));
        let diff: f64 = a.as_raw().iter().zip(img.as_raw()).map(|(x, y)| f64::from(x.abs_diff(*y))).sum::<f64>()
            / a.as_raw().len() as f64;
        assert!(diff > 2.0 && diff < 60.0, "mean change {diff}");
    }
}
