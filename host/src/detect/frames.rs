//! Full egocentric frames for the hand detector: the realistic style's hands, objects,
//! clutter, light and camera faults seen through a wide head-worn camera aimed anywhere near
//! the hand, with frames that hold no hand and frames with a second (mirrored, left) hand.
//! Labels are the 21 joints' bounding boxes, as the public datasets' 2-D labels give them.

use std::sync::Arc;

use glam::DVec3;
use image::RgbImage;

use crate::camera::{Camera, Intrinsics};
use crate::hand::HandGeometry;
use crate::render::{Label, Primitive, Renderer, Scene, Surface};
use crate::rng::Rng;
use crate::synth::look::{self, Assets};
use crate::synth::scene::{Moment, Visibility, joint_visibility, sample_moment};
use egograsp::skeleton::NUM_JOINTS;

/// The rendered frame size; the detector's input is a 2x area-averaged version of it.
pub const FRAME_W: u32 = 320;
pub const FRAME_H: u32 = 240;

/// Stream of the detector frames (apart from the crops' streams of the same seed).
const DETECT_STREAM: u64 = 0xDE7E_C7ED;

/// A hand's joint bounding box in frame pixels (pixel-centre convention).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HandBox {
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
    pub left: bool,
    /// Less than half of the box is inside the frame: neither a hand to find nor background.
    pub ignore: bool,
    /// Of the 21 joints, how many the object, the scenery or the forearm hides from the
    /// camera (traced as `synth::scene::joint_visibility` does); rendered frames only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hidden_joints: Option<u8>,
}

impl HandBox {
    /// The box of `joints_px`, clipped to a `w x h` frame; None without finite joints.
    pub fn of_joints(joints_px: &[[f32; 2]], w: u32, h: u32, left: bool) -> Option<HandBox> {
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for p in joints_px.iter().filter(|p| p[0].is_finite() && p[1].is_finite()) {
            for c in 0..2 {
                lo[c] = lo[c].min(p[c]);
                hi[c] = hi[c].max(p[c]);
            }
        }
        if lo[0] > hi[0] {
            return None;
        }
        let area = ((hi[0] - lo[0]) * (hi[1] - lo[1])).max(1.0);
        let (cx0, cy0) = (lo[0].max(-0.5), lo[1].max(-0.5));
        let (cx1, cy1) = (hi[0].min(w as f32 - 0.5), hi[1].min(h as f32 - 0.5));
        if cx1 <= cx0 || cy1 <= cy0 {
            return None;
        }
        let inside = (cx1 - cx0) * (cy1 - cy0) / area;
        Some(HandBox { x0: cx0, y0: cy0, x1: cx1, y1: cy1, left, ignore: inside < 0.5, hidden_joints: None })
    }

    pub fn centre(&self) -> [f32; 2] {
        [0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1)]
    }

    pub fn size(&self) -> [f32; 2] {
        [self.x1 - self.x0, self.y1 - self.y0]
    }

    /// The same box in the horizontally mirrored `w`-wide frame: the other side.
    pub fn mirrored(&self, w: u32) -> HandBox {
        let m = |x: f32| w as f32 - 1.0 - x;
        HandBox { x0: m(self.x1), x1: m(self.x0), left: !self.left, ..*self }
    }

    pub fn as_detection(&self) -> egograsp::detector::Detection {
        let [cx, cy] = self.centre();
        let [w, h] = self.size();
        egograsp::detector::Detection { cx, cy, w, h, score: 1.0, left: self.left }
    }
}

/// A rendered frame and its hands.
#[derive(Debug, Clone)]
pub struct DetFrame {
    pub rgb: RgbImage,
    pub hands: Vec<HandBox>,
}

/// Photographs and textures split by name into the set training draws from and the set the
/// held-out evaluation draws from (one file in five, by a hash of its name), so that the
/// evaluation's backgrounds and materials are ones training never saw.
pub fn split_assets(named: Vec<(String, RgbImage)>) -> (Assets, Assets) {
    let (mut train, mut held) = (Vec::new(), Vec::new());
    for (name, img) in named {
        // FNV-1a: stable across machines and releases.
        let h = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3));
        if h % 5 == 0 { held.push((name, img)) } else { train.push((name, img)) }
    }
    (Assets::from_named(train), Assets::from_named(held))
}

/// A head-worn camera with a wide lens (`fov_rad` horizontally) whose image puts the point
/// `target_mm` (camera frame of the moment) at `[u, v]` (fractions of the frame), rolled by
/// `roll_rad`.
fn aimed_camera(w: u32, h: u32, fov_rad: f64, k1: f64, target_mm: DVec3, [u, v]: [f64; 2], roll_rad: f64) -> Camera {
    let mut k = Intrinsics::from_fov(w, h, fov_rad);
    k.k1 = k1;
    // Aim at the target, then turn the aim so the target lands at (u, v).
    let dist = target_mm.length().max(1.0);
    let z = target_mm / dist;
    let x0 = z.cross(DVec3::NEG_Y).normalize_or(DVec3::X);
    let y0 = z.cross(x0);
    let (c, s) = (roll_rad.cos(), roll_rad.sin());
    let (x, y) = (x0 * c + y0 * s, y0 * c - x0 * s);
    let dx = (u * f64::from(w) - k.cx) / k.fx;
    let dy = (v * f64::from(h) - k.cy) / k.fy;
    let aim = target_mm - (x * dx + y * dy) * dist;
    let up = -y;
    Camera::look_at(k, DVec3::ZERO, aim, up)
}

fn joints_px(camera: &Camera, joints_mm: &[DVec3; NUM_JOINTS]) -> Vec<[f32; 2]> {
    joints_mm
        .iter()
        .map(|j| match camera.project(*j) {
            Some(p) => [p.x as f32, p.y as f32],
            None => [f32::NAN; 2],
        })
        .collect()
}

/// Detector frame `index` of a run with `seed`, `w x h`, in the realistic style drawing from
/// `assets`. About a quarter of the frames hold no hand, a sixth of the rest a second one.
pub fn render_frame(seed: u64, index: u64, assets: &Assets, w: u32, h: u32) -> DetFrame {
    render_frame_styled(seed, index, assets, w, h, FrameMix::default())
}

/// How a run's frames are drawn: the share in the classic look and the share without a hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMix {
    pub classic_share: f64,
    pub hand_free_share: f64,
    /// Of the frames with one hand, the share whose hand is aimed just beyond the frame's
    /// edge: the forearm (bare, sleeved or with a watch) enters the view without its hand,
    /// as a head-worn camera sees an arm reaching out of view. Its box, mostly or wholly
    /// outside, is ignored or absent, so the frame teaches that an arm is not a hand.
    pub off_frame_share: f64,
}

impl FrameMix {
    /// Every run before session 37, and every validation, calibration and test frame.
    pub const HAND_FREE_SHARE: f64 = 0.25;
    /// Of the frames with hands, this share holds a second one, at any hand-free share.
    pub const SECOND_HAND_SHARE: f64 = 0.13 / 0.75;

    /// How many hands a frame whose roll (uniform in 0..1) is `roll` holds. At the default
    /// share the bounds are 0.25 and 0.87, those of every run before the option.
    fn hands(&self, roll: f64) -> usize {
        let free = self.hand_free_share;
        if roll < free {
            0
        } else if roll < 1.0 - (1.0 - free) * Self::SECOND_HAND_SHARE {
            1
        } else {
            2
        }
    }
}

impl Default for FrameMix {
    fn default() -> Self {
        FrameMix { classic_share: 0.0, hand_free_share: Self::HAND_FREE_SHARE, off_frame_share: 0.0 }
    }
}

/// Which frames of a run are drawn in the classic look: a stream of its own, so that a share
/// of 0 leaves every frame as `render_frame` draws it.
const CLASSIC_STREAM: u64 = 0xC1A5_51C0;

/// Which one-hand frames put their hand beyond the frame's edge, and where: a stream of its
/// own for the same reason.
const OFF_FRAME_STREAM: u64 = 0x0FF_F2A3E;

/// Where an off-frame hand's centre goes, in fractions of the frame: beyond the left, right
/// or top edge by 0.1 to 0.45 of the frame (the elbow is below the camera, so the forearm
/// then crosses the frame from its lower part), anywhere along that edge.
fn off_frame_aim(rng: &mut Rng) -> [f64; 2] {
    let (out, along) = (rng.range(0.1, 0.45), rng.range(0.1, 0.9));
    match rng.below(3) {
        0 => [-out, along],
        1 => [1.0 + out, along],
        _ => [along, -out],
    }
}

/// `render_frame`, with a share `mix.classic_share` of the frames in the classic look (flat
/// skin, procedural backdrop, no lens or camera faults: the bundled clip's look) instead of the
/// realistic one, and `mix.hand_free_share` of them without a hand. The frame's hands are the
/// same count in either look: the roll that decides them comes first.
pub fn render_frame_styled(seed: u64, index: u64, assets: &Assets, w: u32, h: u32, mix: FrameMix) -> DetFrame {
    let classic = mix.classic_share > 0.0 && Rng::derive(seed ^ CLASSIC_STREAM, index).f64() < mix.classic_share;
    let mut rng = Rng::derive(seed ^ DETECT_STREAM, index);
    let geometry = HandGeometry::default();
    let hands = mix.hands(rng.f64());
    let mut moment = sample_moment(&geometry, None, &mut rng);
    if !classic {
        look::realize(&mut moment, &geometry, assets, w.max(h), &mut rng);
        moment.background = look::background(assets, w, h, &mut rng);
    }
    // Head-worn cameras: 52° to 92° horizontally.
    let fov = rng.range(0.9, 1.6);
    let centre = moment.joints_mm.iter().copied().sum::<DVec3>() / NUM_JOINTS as f64;
    let (mut u, mut v) = (rng.range(0.08, 0.92), rng.range(0.12, 1.0));
    if hands == 1 && mix.off_frame_share > 0.0 {
        let mut off = Rng::derive(seed ^ OFF_FRAME_STREAM, index);
        if off.f64() < mix.off_frame_share {
            [u, v] = off_frame_aim(&mut off);
        }
    }
    let k1 = moment.realism.as_ref().map_or(0.0, |r| 0.5 * r.k1);
    let camera = aimed_camera(w, h, fov, k1, centre, [u, v], rng.range(-0.35, 0.35));
    let renderer = Renderer::new(camera);
    let with_object = rng.f64() < 0.85;
    let scene = if hands == 0 { handless_scene(&moment, with_object, &mut rng) } else { moment.scene(with_object) };
    let mut render = renderer.render(&scene);
    let mut boxes = Vec::new();
    if hands > 0
        && let Some(b) = HandBox::of_joints(&joints_px(&camera, &moment.joints_mm), w, h, false)
    {
        boxes.push(HandBox { hidden_joints: Some(count_hidden_joints(&renderer, &scene, &moment.joints_mm)), ..b });
    }
    if hands == 2 {
        // A second hand of the other side: another moment rendered through the same camera
        // and pasted mirrored over the first, where its hand or object is.
        let mut other = sample_moment(&geometry, None, &mut rng);
        if !classic {
            look::realize(&mut other, &geometry, assets, w.max(h), &mut rng);
        }
        other.light = moment.light.clone();
        let c2 = aimed_camera(
            w,
            h,
            fov,
            k1,
            other.joints_mm.iter().copied().sum::<DVec3>() / NUM_JOINTS as f64,
            [rng.range(0.55, 0.95), rng.range(0.3, 1.0)],
            rng.range(-0.35, 0.35),
        );
        let (second_renderer, second_scene) = (Renderer::new(c2), other.scene(rng.f64() < 0.85));
        let second = second_renderer.render(&second_scene);
        for y in 0..h {
            for x in 0..w {
                let sx = w - 1 - x;
                if second.hand_mask.get_pixel(sx, y)[0] > 0 || second.object_mask.get_pixel(sx, y)[0] > 0 {
                    render.rgb.put_pixel(x, y, *second.rgb.get_pixel(sx, y));
                }
            }
        }
        if let Some(b) = HandBox::of_joints(&joints_px(&c2, &other.joints_mm), w, h, false) {
            let hidden = count_hidden_joints(&second_renderer, &second_scene, &other.joints_mm);
            let m = HandBox { hidden_joints: Some(hidden), ..b.mirrored(w) };
            // The pasted hand hides what it covers of the first one; a box mostly covered
            // is not asked for.
            if let Some(first) = boxes.first_mut() {
                let covered = overlap(first, &m) / (first.size()[0] * first.size()[1]).max(1.0);
                if covered > 0.5 {
                    first.ignore = true;
                }
            }
            boxes.push(m);
        }
    }
    let mut rgb = render.rgb;
    if let Some(r) = &moment.realism {
        look::develop(&mut rgb, &r.camera, &mut rng);
    }
    DetFrame { rgb, hands: boxes }
}

/// How many of the hand's joints something other than the hand itself hides in `scene`: the
/// object, the scenery, or the forearm and its sleeve (a hand seen past its own arm).
fn count_hidden_joints(renderer: &Renderer, scene: &Scene, joints_mm: &[DVec3; NUM_JOINTS]) -> u8 {
    let cam = &renderer.camera;
    let forearm = Label::Hand { joints: [0, 255, 255] };
    let by_forearm = |j: usize| {
        let p = cam.to_camera(joints_mm[j]);
        let dist = p.length();
        j != 0
            && renderer.trace(scene, p / dist).is_some_and(|(t, idx, _)| {
                scene.primitives[idx].label == forearm
                    && t < dist - 1.5 * crate::synth::hand_geometry::joint_radius_mm(j)
            })
    };
    joint_visibility(renderer, scene, joints_mm)
        .iter()
        .enumerate()
        .filter(|(j, v)| **v == Visibility::OccludedByObject || (**v == Visibility::OccludedByHand && by_forearm(*j)))
        .count() as u8
}

fn overlap(a: &HandBox, b: &HandBox) -> f32 {
    let ix = (a.x1.min(b.x1) - a.x0.max(b.x0)).max(0.0);
    let iy = (a.y1.min(b.y1) - a.y0.max(b.y0)).max(0.0);
    ix * iy
}

/// The moment's world without its hand: the clutter, maybe the object, a forearm-free view.
fn handless_scene(moment: &Moment, with_object: bool, rng: &mut Rng) -> Scene {
    let mut primitives: Vec<Primitive> = Vec::new();
    if let Some(r) = &moment.realism {
        primitives.extend(r.distractors.iter().cloned());
        if with_object {
            primitives.push(Primitive {
                shape: moment.object.clone(),
                surface: r.object_surface.clone(),
                label: Label::Object,
            });
        }
    } else if with_object {
        primitives.push(Primitive {
            shape: moment.object.clone(),
            surface: Surface::Solid(moment.object_colour),
            label: Label::Object,
        });
    }
    // Skin-coloured things that are not hands: a ball or a bar in a skin tone, now and then.
    if rng.f64() < 0.3 {
        let c = moment.joints_mm[9] + DVec3::new(rng.range(-60.0, 60.0), rng.range(-60.0, 60.0), rng.range(0.0, 80.0));
        primitives.push(Primitive {
            shape: crate::render::Shape::Sphere { centre: c, radius: rng.range(15.0, 45.0) },
            surface: Surface::Solid(moment.skin),
            label: Label::Scenery,
        });
    }
    Scene { primitives, light: moment.light.clone(), background: moment.background.clone() }
}

/// A hand-free replay clip: shots of `shot_s` seconds, each a realistic-style scene without a
/// hand (clutter, objects, skin-coloured things) under a head camera panning slowly, rendered
/// at 320x240 and written 2x upscaled as 640x480 JPEG frames with `clip.json`.
pub fn write_hand_free_clip(
    out: &std::path::Path,
    seed: u64,
    seconds: f64,
    fps: f64,
    shot_s: f64,
    assets: &Assets,
    workers: usize,
) -> Result<crate::synth::clip::ClipInfo, crate::dataset::DatasetError> {
    use crate::dataset::DatasetError;
    use crate::synth::clip::{ClipFrame, ClipInfo};
    std::fs::create_dir_all(out).map_err(|source| DatasetError::Io { path: out.into(), source })?;
    let n = (seconds * fps).floor() as usize;
    let per_shot = ((shot_s * fps).round() as usize).max(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failed: std::sync::Mutex<Option<DatasetError>> = std::sync::Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..workers.max(1) {
            s.spawn(|| {
                let geometry = HandGeometry::default();
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let (shot, k) = (i / per_shot, i % per_shot);
                    let t = k as f64 / per_shot as f64;
                    // The shot's scene: the same stream for every frame of it.
                    let mut rng = Rng::derive(seed ^ DETECT_STREAM ^ 0xF4EE, shot as u64);
                    let mut moment = sample_moment(&geometry, None, &mut rng);
                    look::realize(&mut moment, &geometry, assets, FRAME_W, &mut rng);
                    moment.background = look::background(assets, FRAME_W, FRAME_H, &mut rng);
                    let fov = rng.range(0.9, 1.6);
                    let centre = moment.joints_mm.iter().copied().sum::<DVec3>() / NUM_JOINTS as f64;
                    let (u0, v0, u1, v1) =
                        (rng.range(0.2, 0.8), rng.range(0.2, 0.8), rng.range(0.2, 0.8), rng.range(0.2, 0.8));
                    let roll = rng.range(-0.3, 0.3);
                    let with_object = rng.f64() < 0.7;
                    let scene = handless_scene(&moment, with_object, &mut rng);
                    let k1 = moment.realism.as_ref().map_or(0.0, |r| 0.5 * r.k1);
                    let camera = aimed_camera(
                        FRAME_W,
                        FRAME_H,
                        fov,
                        k1,
                        centre,
                        [u0 + (u1 - u0) * t, v0 + (v1 - v0) * t],
                        roll * (1.0 - 2.0 * t),
                    );
                    let mut rgb = Renderer::new(camera).render(&scene).rgb;
                    if let Some(r) = &moment.realism {
                        let mut noise = Rng::derive(seed ^ 0x015E, i as u64);
                        look::develop(&mut rgb, &r.camera, &mut noise);
                    }
                    let big =
                        image::imageops::resize(&rgb, 2 * FRAME_W, 2 * FRAME_H, image::imageops::FilterType::Triangle);
                    let path = out.join(format!("{i:06}.jpg"));
                    let mut buf = std::io::Cursor::new(Vec::new());
                    let r = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 85)
                        .encode_image(&big)
                        .map_err(|e| DatasetError::Image { path: path.clone(), message: e.to_string() })
                        .and_then(|_| {
                            std::fs::write(&path, buf.into_inner())
                                .map_err(|source| DatasetError::Io { path: path.clone(), source })
                        });
                    if let Err(e) = r
                        && let Ok(mut f) = failed.lock()
                    {
                        f.get_or_insert(e);
                    }
                }
            });
        }
    });
    if let Some(e) = failed.into_inner().ok().flatten() {
        return Err(e);
    }
    let info = ClipInfo {
        width: 2 * FRAME_W,
        height: 2 * FRAME_H,
        fps,
        frames: (0..n).map(|i| ClipFrame { file: format!("{i:06}.jpg"), time_s: i as f64 / fps }).collect(),
        events: Vec::new(),
        generator: format!(
            "egograsp-host detector hand-free-clip --seed {seed} --seconds {seconds} --fps {fps} ({})",
            egograsp::build_info::GIT_DESCRIBE
        ),
    };
    let path = out.join("clip.json");
    std::fs::write(&path, serde_json::to_string_pretty(&info).unwrap_or_default())
        .map_err(|source| DatasetError::Io { path, source })?;
    Ok(info)
}

/// Frames `start..start + count` of `seed`, rendered on `workers` threads, in order, drawn as
/// `mix` says (`render_frame_styled`).
pub fn render_frames(
    seed: u64,
    start: u64,
    count: usize,
    assets: &Arc<Assets>,
    workers: usize,
    mix: FrameMix,
) -> Vec<DetFrame> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<DetFrame>>> = (0..count).map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..workers.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= count {
                        break;
                    }
                    let f = render_frame_styled(seed, start + i as u64, assets, FRAME_W, FRAME_H, mix);
                    if let Ok(mut slot) = slots[i].lock() {
                        *slot = Some(f);
                    }
                }
            });
        }
    });
    slots.into_iter().filter_map(|m| m.into_inner().ok().flatten()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_clip_and_mirror() {
        let joints = vec![[10.0, 20.0], [50.0, 80.0], [f32::NAN, 3.0]];
        let b = HandBox::of_joints(&joints, 100, 100, false).unwrap();
        assert_eq!((b.x0, b.y0, b.x1, b.y1, b.ignore), (10.0, 20.0, 50.0, 80.0, false));
        let m = b.mirrored(100);
        assert_eq!((m.x0, m.x1, m.left), (49.0, 89.0, true));
        // Mostly outside: kept, but neither a hand to find nor background.
        let off = HandBox::of_joints(&[[-80.0, 0.0], [20.0, 50.0]], 100, 100, false).unwrap();
        assert!(off.ignore);
        assert!(HandBox::of_joints(&[[-80.0, 0.0], [-20.0, 50.0]], 100, 100, false).is_none());
    }

    #[test]
    fn frames_are_deterministic_and_hands_are_where_their_boxes_say() {
        let assets = Assets::default();
        let a = render_frame(3, 1, &assets, 96, 72);
        let b = render_frame(3, 1, &assets, 96, 72);
        assert_eq!(a.rgb.as_raw(), b.rgb.as_raw());
        assert_eq!(a.hands, b.hands);
        // Over a handful of frames: some with a hand, some without.
        let counts: Vec<usize> = (0..12).map(|i| render_frame(5, i, &assets, 64, 48).hands.len()).collect();
        assert!(counts.contains(&0), "{counts:?}");
        assert!(counts.iter().any(|&n| n >= 1), "{counts:?}");
    }

    #[test]
    fn a_classic_share_draws_that_share_in_the_classic_look_with_the_same_hands() {
        let assets = Assets::default();
        let (mut classic, mut hands_seen) = (0, 0);
        for i in 0..16u64 {
            let realistic = render_frame(9, i, &assets, 64, 48);
            // Share 0 is `render_frame`, bit for bit.
            let same = render_frame_styled(9, i, &assets, 64, 48, FrameMix::default());
            assert_eq!(same.rgb.as_raw(), realistic.rgb.as_raw(), "frame {i}");
            // Share 1: every frame classic, with as many hands as the realistic frame.
            let c = render_frame_styled(9, i, &assets, 64, 48, FrameMix { classic_share: 1.0, ..FrameMix::default() });
            assert_eq!(c.hands.len(), realistic.hands.len(), "frame {i}");
            assert_ne!(c.rgb.as_raw(), realistic.rgb.as_raw(), "frame {i}");
            hands_seen += c.hands.len();
            // Share 0.5: each frame is one of the two, about half of them classic.
            let half =
                render_frame_styled(9, i, &assets, 64, 48, FrameMix { classic_share: 0.5, ..FrameMix::default() });
            if half.rgb.as_raw() == c.rgb.as_raw() {
                classic += 1;
            } else {
                assert_eq!(half.rgb.as_raw(), realistic.rgb.as_raw(), "frame {i}");
            }
        }
        assert!(hands_seen > 0);
        assert!((4..=12).contains(&classic), "{classic} of 16 classic at share 0.5");
    }

    #[test]
    fn a_hand_free_share_draws_that_share_without_hands_and_keeps_the_rest() {
        let assets = Assets::default();
        let at = |share: f64| FrameMix { hand_free_share: share, ..FrameMix::default() };
        let (mut free_default, mut free_half, mut second_half) = (0, 0, 0);
        // The default share draws as every run before the option did, so those runs repeat.
        for k in 0..=10_000 {
            let roll = f64::from(k) / 10_000.0;
            let before = if roll < 0.25 {
                0
            } else if roll < 0.87 {
                1
            } else {
                2
            };
            assert_eq!(FrameMix::default().hands(roll), before, "roll {roll}");
        }
        for i in 0..48u64 {
            let default = render_frame(11, i, &assets, 32, 24);
            let half = render_frame_styled(11, i, &assets, 32, 24, at(0.5));
            // One roll decides the hands: a frame hand-free at 0.25 is hand-free at 0.5 too.
            if default.hands.is_empty() {
                free_default += 1;
                assert!(half.hands.is_empty(), "frame {i}");
            }
            free_half += usize::from(half.hands.is_empty());
            second_half += usize::from(half.hands.len() == 2);
            // Share 1: no hand at all.
            assert!(render_frame_styled(11, i, &assets, 32, 24, at(1.0)).hands.is_empty(), "frame {i}");
        }
        // A box can be clipped away, so a frame meant to hold a hand may show none: counts
        // are at least the share's, within sampling noise of 48 frames.
        assert!((6..=22).contains(&free_default), "{free_default} of 48 hand-free at 0.25");
        assert!((18..=36).contains(&free_half) && free_half > free_default, "{free_half} of 48 hand-free at 0.5");
        assert!(second_half <= 12, "{second_half} of 48 with two hands at 0.5");
    }

    #[test]
    fn an_off_frame_share_moves_one_hand_frames_hands_beyond_the_edge_and_leaves_the_rest() {
        let assets = Assets::default();
        let at = |share: f64| FrameMix { off_frame_share: share, ..FrameMix::default() };
        let (mut one_hand, mut moved, mut still_found) = (0, 0, 0);
        for i in 0..40u64 {
            let default = render_frame(13, i, &assets, 64, 48);
            // Share 0 is `render_frame`, bit for bit.
            let zero = render_frame_styled(13, i, &assets, 64, 48, at(0.0));
            assert_eq!(zero.rgb.as_raw(), default.rgb.as_raw(), "frame {i}");
            let all = render_frame_styled(13, i, &assets, 64, 48, at(1.0));
            if default.hands.len() == 1 && !default.hands[0].ignore {
                one_hand += 1;
                // The hand is beyond the edge: its box is gone or mostly outside (ignored).
                match all.hands.as_slice() {
                    [] => moved += 1,
                    [b] if b.ignore => moved += 1,
                    _ => still_found += 1,
                }
                assert_ne!(all.rgb.as_raw(), default.rgb.as_raw(), "frame {i}");
            } else if default.hands.is_empty() || default.hands.len() == 2 {
                // Hand-free and two-hand frames are not touched.
                assert_eq!(all.rgb.as_raw(), default.rgb.as_raw(), "frame {i}");
                assert_eq!(all.hands, default.hands, "frame {i}");
            }
            // Share 0.5: each frame is one of the two.
            let half = render_frame_styled(13, i, &assets, 64, 48, at(0.5));
            assert!(half.rgb.as_raw() == all.rgb.as_raw() || half.rgb.as_raw() == default.rgb.as_raw(), "frame {i}");
        }
        assert!(one_hand >= 15, "{one_hand} of 40 frames with one hand");
        assert!(moved >= one_hand - 1, "{moved} of {one_hand} one-hand frames lost their hand, {still_found} kept it");
    }
}
