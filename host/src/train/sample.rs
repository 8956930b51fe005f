//! Training samples: an annotated crop (from the synthetic rig or a dataset on disk), the
//! augmentations of the paper, and the tensors the network trains on.

use std::path::Path;
use std::sync::Arc;

use image::{GrayImage, RgbImage};
use serde::{Deserialize, Serialize};

use crate::dataset::DatasetError;
use crate::hand::HandGeometry;
use crate::render::Renderer;
use crate::rng::Rng;
use crate::synth::look::{self, Assets};
use crate::synth::scene::{self, View, Visibility};
use egograsp::heatmap::gaussian_into;
use egograsp::skeleton::{NUM_JOINTS, WRIST};
use egograsp::taxonomy::Feix;

/// The normalisation of the device's contract (the model card's `input`).
pub const PIXEL_MEAN: f32 = 0.5;
pub const PIXEL_STD: f32 = 0.25;
/// Joints are regressed wrist-relative, divided by this (the card's `pose_scale_mm`).
pub const POSE_SCALE_MM: f32 = 100.0;
/// The crop side over the joints' bounding square: the device ROI's margin, so that the
/// model trains on the framing it will see.
pub const CROP_MARGIN: f32 = egograsp::pipeline::ROI_MARGIN;
/// Gaussian target width in heatmap pixels.
pub const HEATMAP_SIGMA: f32 = egograsp::heatmap::TARGET_SIGMA;

/// An image with its hand annotation, in that image's pixels.
#[derive(Debug, Clone)]
pub struct Annotated {
    pub rgb: RgbImage,
    pub hand_mask: Option<GrayImage>,
    pub object_mask: Option<GrayImage>,
    pub joints_2d_px: [[f32; 2]; NUM_JOINTS],
    /// Camera frame (mm); None where the dataset has no 3-D labels.
    pub joints_3d_mm: Option<[[f32; 3]; NUM_JOINTS]>,
    /// Which entries of `joints_3d_mm` are labelled (all for synthetic data; EgoDexter labels
    /// fingertips only).
    pub labelled_3d: [bool; NUM_JOINTS],
    /// Joints labelled and inside the image (occluded ones included).
    pub in_view: [bool; NUM_JOINTS],
    /// A left hand: the model sees it through a mirrored crop.
    pub left_hand: bool,
    pub feix: Option<Feix>,
}

impl Annotated {
    /// From a rendered synthetic view; `truth` gives the labels (the no-object view of a pair).
    pub fn from_view(view: &View, truth: &View, feix: Feix) -> Self {
        Annotated {
            rgb: view.render.rgb.clone(),
            hand_mask: Some(view.render.hand_mask.clone()),
            object_mask: Some(view.render.object_mask.clone()),
            joints_2d_px: truth.joints_2d_px.map(|p| [p.x as f32, p.y as f32]),
            joints_3d_mm: Some(truth.joints_3d_mm.map(|p| [p.x as f32, p.y as f32, p.z as f32])),
            labelled_3d: [true; NUM_JOINTS],
            in_view: truth.visibility.map(|v| v != Visibility::OutOfView),
            left_hand: false,
            feix: Some(feix),
        }
    }
}

/// How the synthetic rig draws a training image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Style {
    /// Capsule hand, flat Lambert shading, procedural backdrops: the synthetic test split's look.
    #[default]
    Classic,
    /// `synth::look`: organic skin, sleeves, textured objects, photographs behind the hand,
    /// rich lighting, a wider range of views and the camera's faults.
    Realistic,
    /// Either, at random per pair (half each).
    Mixed,
}

impl Style {
    pub fn name(self) -> &'static str {
        match self {
            Style::Classic => "classic",
            Style::Realistic => "realistic",
            Style::Mixed => "mixed",
        }
    }
}

/// The realistic style's own random stream for pair `index`: separate from the classic
/// moment's, so that a classic render of a seed does not depend on the style code.
const REALISM_STREAM: u64 = 0x5EA1_1571;

/// `--posture`'s random stream for pair `index`, separate from the moment's and the look's.
const POSTURE_STREAM: u64 = 0x9057_04E5;

/// What both images of synthetic pair `index` share: the moment, its crop camera, and the
/// sensor degradation (noise σ, blur, or the realistic camera's faults) with the generator
/// state both images degrade from.
struct PairSetup {
    moment: scene::Moment,
    renderer: Renderer,
    noise: f64,
    blur: bool,
    rng: Rng,
}

/// The realistic style's random stream for item `index` of a run, or None where `style`
/// renders that item classic (always for `Classic`, half the items for `Mixed`).
pub fn realistic_stream(style: Style, seed: u64, index: u64) -> Option<Rng> {
    let mut look_rng = Rng::derive(seed ^ REALISM_STREAM, index);
    let realistic = match style {
        Style::Classic => false,
        Style::Realistic => true,
        Style::Mixed => look_rng.f64() < 0.5,
    };
    realistic.then_some(look_rng)
}

/// `scene::vary_posture` at `assets.posture` for item `index` of a run, from a stream of its
/// own: with the share at 0 nothing is drawn and every image renders as before.
pub fn vary_posture(moment: &mut scene::Moment, geometry: &HandGeometry, assets: &Assets, seed: u64, index: u64) {
    if assets.posture > 0.0 {
        let mut posture_rng = Rng::derive(seed ^ POSTURE_STREAM, index);
        let sigma_rad = assets.posture_sigma_rad.unwrap_or(scene::POSTURE_SIGMA_RAD);
        scene::vary_posture(moment, geometry, assets.posture, sigma_rad, &mut posture_rng);
    }
}

fn pair_setup(seed: u64, index: u64, size: u32, style: Style, assets: &Assets) -> PairSetup {
    let mut rng = Rng::derive(seed, index);
    let geometry = HandGeometry::default();
    let mut moment = scene::sample_moment(&geometry, None, &mut rng);
    vary_posture(&mut moment, &geometry, assets, seed, index);
    let noise = rng.range(0.5, 4.0);
    let blur = rng.f64() < 0.3;
    if let Some(mut look_rng) = realistic_stream(style, seed, index) {
        look::realize(&mut moment, &geometry, assets, size, &mut look_rng);
        rng = look_rng;
    }
    let renderer = Renderer::new(moment.crop_camera(size, size));
    PairSetup { moment, renderer, noise, blur, rng }
}

fn degrade(img: &mut RgbImage, setup: &PairSetup, rng: &mut Rng) {
    match &setup.moment.realism {
        Some(r) => look::develop(img, &r.camera, rng),
        None => scene::degrade(img, setup.noise, setup.blur, rng),
    }
}

/// The synthetic pair `index` of a run with `seed`, rendered at `size` px: (with object,
/// without object), both labelled with the no-object view's ground truth as in the paper.
pub fn synthetic_pair(seed: u64, index: u64, size: u32) -> (Annotated, Annotated) {
    synthetic_pair_styled(seed, index, size, Style::Classic, &Assets::default())
}

/// `synthetic_pair` in a given style; `assets` holds the photographs and textures of the
/// realistic style (procedural stand-ins where it is empty).
pub fn synthetic_pair_styled(
    seed: u64,
    index: u64,
    size: u32,
    style: Style,
    assets: &Assets,
) -> (Annotated, Annotated) {
    let setup = pair_setup(seed, index, size, style, assets);
    let moment = &setup.moment;
    let mut with = scene::render_view(&setup.renderer, &moment.scene(true), &moment.joints_mm);
    let mut without = scene::render_view(&setup.renderer, &moment.scene(false), &moment.joints_mm);
    let mut rng = setup.rng.clone();
    let mut r2 = rng.clone();
    degrade(&mut with.render.rgb, &setup, &mut rng);
    degrade(&mut without.render.rgb, &setup, &mut r2);
    (Annotated::from_view(&with, &without, moment.feix), Annotated::from_view(&without, &without, moment.feix))
}

/// One image of `synthetic_pair(seed, index, size)`, the same pixels and labels, for the
/// callers that use one image of a pair: it renders half as much. The with-object image
/// keeps the no-object view's labels; only their visibility is traced, not an image.
pub fn synthetic_view(seed: u64, index: u64, size: u32, with_object: bool) -> Annotated {
    synthetic_view_styled(seed, index, size, with_object, Style::Classic, &Assets::default())
}

/// `synthetic_view` in a given style.
pub fn synthetic_view_styled(
    seed: u64,
    index: u64,
    size: u32,
    with_object: bool,
    style: Style,
    assets: &Assets,
) -> Annotated {
    let setup = pair_setup(seed, index, size, style, assets);
    let moment = &setup.moment;
    let mut view = scene::render_view(&setup.renderer, &moment.scene(with_object), &moment.joints_mm);
    let mut rng = setup.rng.clone();
    degrade(&mut view.render.rgb, &setup, &mut rng);
    let mut a = Annotated::from_view(&view, &view, moment.feix);
    if with_object {
        let truth = scene::joint_visibility(&setup.renderer, &moment.scene(false), &moment.joints_mm);
        a.in_view = truth.map(|v| v != Visibility::OutOfView);
    }
    a
}

/// How strongly training augments: the paper's full set, a light set for a final
/// fine-tuning stage, or none.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum AugmentLevel {
    /// The paper's augmentations at full strength.
    #[default]
    Standard,
    /// Every augmentation kept, at lower rates and smaller ranges (crop jitter sized for a
    /// tracked region of interest), for a last stage that anneals towards clean images.
    Light,
    /// None: the rendered image, cropped on its joints.
    None,
}

impl AugmentLevel {
    pub fn name(self) -> &'static str {
        match self {
            AugmentLevel::Standard => "standard",
            AugmentLevel::Light => "light",
            AugmentLevel::None => "none",
        }
    }
}

impl<'de> Deserialize<'de> for AugmentLevel {
    // Checkpoints written before the levels existed hold `"augment": true|false`.
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Flag(bool),
            Name(String),
        }
        match Raw::deserialize(d)? {
            Raw::Flag(true) => Ok(AugmentLevel::Standard),
            Raw::Flag(false) => Ok(AugmentLevel::None),
            Raw::Name(n) => match <AugmentLevel as clap::ValueEnum>::value_variants().iter().find(|l| l.name() == n) {
                Some(level) => Ok(*level),
                None => {
                    Err(serde::de::Error::custom(format!("augment level `{n}` is not one of standard, light, none")))
                }
            },
        }
    }
}

/// Which augmentations run, how often and how far, and the backgrounds for keying.
#[derive(Debug, Clone)]
pub struct Augment {
    pub enabled: bool,
    pub backgrounds: Arc<Vec<RgbImage>>,
    /// Photographs and textures for the realistic style (`Style::Realistic`).
    pub assets: Arc<Assets>,
    pub max_rotation_rad: f32,
    pub scale_range: (f32, f32),
    pub max_shift: f32,
    /// Probability that the green screen is keyed out for a new background.
    pub keying_probability: f64,
    /// Probability that the object is re-textured.
    pub retexture_probability: f64,
    /// Probability of occluding lines, and separately of occluding circles.
    pub occluder_probability: f64,
    pub contrast_range: (f64, f64),
    pub brightness_range: (f64, f64),
    /// Probability that a crop is passed through a random convolution (`random_convolution`);
    /// 0 in every level, set by `train --randconv`. At 0 no random number is drawn for it, so
    /// runs without it see the same samples as before it existed.
    pub randconv_probability: f64,
    /// Probability that a rectangle of the crop is erased (`random_erase`); 0 in every level,
    /// set by `train --erase`. At 0 no random number is drawn for it.
    pub erase_probability: f64,
    /// Probability that the image is made to end near the hand (`end_image_near_hand`); 0 in
    /// every level, set by `train --image-edge`. At 0 no random number is drawn for it.
    pub image_edge_probability: f64,
}

impl Augment {
    pub fn none() -> Self {
        Augment {
            enabled: false,
            backgrounds: Arc::new(Vec::new()),
            assets: Arc::new(Assets::default()),
            max_rotation_rad: 0.0,
            scale_range: (1.0, 1.0),
            max_shift: 0.0,
            keying_probability: 0.0,
            retexture_probability: 0.0,
            occluder_probability: 0.0,
            contrast_range: (1.0, 1.0),
            brightness_range: (0.0, 0.0),
            randconv_probability: 0.0,
            erase_probability: 0.0,
            image_edge_probability: 0.0,
        }
    }

    pub fn standard(backgrounds: Arc<Vec<RgbImage>>) -> Self {
        Augment {
            enabled: true,
            backgrounds,
            assets: Arc::new(Assets::default()),
            max_rotation_rad: 0.6,
            scale_range: (0.8, 1.2),
            max_shift: 0.1,
            keying_probability: 0.8,
            retexture_probability: 0.5,
            occluder_probability: 0.3,
            contrast_range: (0.7, 1.3),
            brightness_range: (-30.0, 30.0),
            randconv_probability: 0.0,
            erase_probability: 0.0,
            image_edge_probability: 0.0,
        }
    }

    /// Keying stays frequent (a real background is what the device sees); the crop jitter is
    /// sized for a tracked region of interest, which follows the hand from frame to frame
    /// (a choice, not a measurement of the tracker).
    pub fn light(backgrounds: Arc<Vec<RgbImage>>) -> Self {
        Augment {
            enabled: true,
            backgrounds,
            assets: Arc::new(Assets::default()),
            max_rotation_rad: 0.15,
            scale_range: (0.92, 1.08),
            max_shift: 0.04,
            keying_probability: 0.5,
            retexture_probability: 0.25,
            occluder_probability: 0.08,
            contrast_range: (0.85, 1.15),
            brightness_range: (-15.0, 15.0),
            randconv_probability: 0.0,
            erase_probability: 0.0,
            image_edge_probability: 0.0,
        }
    }

    /// Random convolutions on a share `p` of the crops; a disabled augmentation stays off.
    pub fn with_randconv(mut self, p: f64) -> Self {
        if self.enabled {
            self.randconv_probability = p;
        }
        self
    }

    /// Random erasing on a share `p` of the crops; a disabled augmentation stays off.
    pub fn with_erase(mut self, p: f64) -> Self {
        if self.enabled {
            self.erase_probability = p;
        }
        self
    }

    /// The image ending near the hand on a share `p` of the crops; a disabled augmentation
    /// stays off.
    pub fn with_image_edge(mut self, p: f64) -> Self {
        if self.enabled {
            self.image_edge_probability = p;
        }
        self
    }

    /// The same augmentation with the realistic style's photographs and textures.
    pub fn with_assets(mut self, assets: Arc<Assets>) -> Self {
        self.assets = assets;
        self
    }

    pub fn at(level: AugmentLevel, backgrounds: Arc<Vec<RgbImage>>) -> Self {
        match level {
            AugmentLevel::Standard => Augment::standard(backgrounds),
            AugmentLevel::Light => Augment::light(backgrounds),
            AugmentLevel::None => Augment::none(),
        }
    }
}

/// Reads every PNG and JPEG in `dir` (sorted by name) as keying backgrounds.
pub fn load_backgrounds(dir: &Path) -> Result<Vec<RgbImage>, DatasetError> {
    Ok(load_named_backgrounds(dir)?.into_iter().map(|(_, img)| img).collect())
}

/// `load_backgrounds` with each image's file name.
pub fn load_named_backgrounds(dir: &Path) -> Result<Vec<(String, RgbImage)>, DatasetError> {
    let paths: Vec<_> = crate::dataset::public::sorted_entries(dir)?
        .into_iter()
        .filter(|p| {
            let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
            matches!(ext.as_str(), "png" | "jpg" | "jpeg")
        })
        .collect();
    let mut out = Vec::new();
    for p in paths {
        let img = image::open(&p).map_err(|e| DatasetError::Image { path: p.clone(), message: e.to_string() })?;
        let name = p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        out.push((name, img.to_rgb8()));
    }
    if out.is_empty() {
        return Err(DatasetError::Field {
            path: dir.into(),
            field: "backgrounds".into(),
            message: "holds no PNG or JPEG image".into(),
        });
    }
    Ok(out)
}

fn rgb_to_hsv(p: [u8; 3]) -> (f32, f32, f32) {
    let [r, g, b] = p.map(|c| f32::from(c) / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let h = if d <= 1e-6 {
        0.0
    } else if max == r {
        60.0 * (((g - b) / d).rem_euclid(6.0))
    } else if max == g {
        60.0 * ((b - r) / d + 2.0)
    } else {
        60.0 * ((r - g) / d + 4.0)
    };
    (h, if max <= 1e-6 { 0.0 } else { d / max }, max)
}

/// True where a pixel is green screen: hue 80..160 degrees, saturated and not dark.
pub fn is_green_screen(p: [u8; 3]) -> bool {
    let (h, s, v) = rgb_to_hsv(p);
    (80.0..=160.0).contains(&h) && s > 0.45 && v > 0.25
}

/// A random background patch of `w x h` from the folder, or a procedural one.
fn background_patch(aug: &Augment, w: u32, h: u32, rng: &mut Rng) -> RgbImage {
    if !aug.backgrounds.is_empty() {
        let src = &aug.backgrounds[rng.below(aug.backgrounds.len())];
        let (sw, sh) = src.dimensions();
        let x0 = if sw > w { rng.below((sw - w) as usize) as u32 } else { 0 };
        let y0 = if sh > h { rng.below((sh - h) as usize) as u32 } else { 0 };
        return RgbImage::from_fn(w, h, |x, y| *src.get_pixel((x0 + x).min(sw - 1), (y0 + y).min(sh - 1)));
    }
    // Stripes and blobs of random colours: clutter without a folder.
    let c1 = [rng.below(256) as f32, rng.below(256) as f32, rng.below(256) as f32];
    let c2 = [rng.below(256) as f32, rng.below(256) as f32, rng.below(256) as f32];
    let (fx, fy) = (rng.range(0.02, 0.2) as f32, rng.range(0.02, 0.2) as f32);
    let phase = rng.range(0.0, 6.3) as f32;
    RgbImage::from_fn(w, h, |x, y| {
        let t = 0.5 + 0.5 * ((x as f32 * fx + phase).sin() * (y as f32 * fy).cos());
        image::Rgb(std::array::from_fn(|c| (c1[c] * t + c2[c] * (1.0 - t)) as u8))
    })
}

/// Applies the paper's appearance augmentations in place: green-screen keying, object
/// re-texturing, occluders, contrast and brightness.
pub fn augment_appearance(a: &mut Annotated, aug: &Augment, rng: &mut Rng) {
    let (w, h) = a.rgb.dimensions();
    // Keying: every green pixel that is not hand or object shows the new background. Only
    // where the image has a hand mask (the rig's renders, captures on the green screen): a
    // photograph without one may have green that is not a screen.
    if rng.f64() < aug.keying_probability && a.hand_mask.is_some() {
        let bg = background_patch(aug, w, h, rng);
        for (x, y, p) in a.rgb.enumerate_pixels_mut() {
            let on_hand = a.hand_mask.as_ref().is_some_and(|m| m.get_pixel(x, y)[0] > 0);
            if !on_hand && is_green_screen(p.0) {
                *p = *bg.get_pixel(x, y);
            }
        }
    }
    // Object re-texturing: a new colour and stripes, shaded by the old luminance.
    if let Some(mask) = &a.object_mask
        && rng.f64() < aug.retexture_probability
    {
        let colour = [rng.range(0.1, 1.0) as f32, rng.range(0.1, 1.0) as f32, rng.range(0.1, 1.0) as f32];
        let period = rng.range(3.0, 16.0) as f32;
        let angle = rng.range(0.0, std::f64::consts::PI) as f32;
        let (s, c) = angle.sin_cos();
        for (x, y, p) in a.rgb.enumerate_pixels_mut() {
            if mask.get_pixel(x, y)[0] > 0 {
                let lum = (0.3 * f32::from(p[0]) + 0.59 * f32::from(p[1]) + 0.11 * f32::from(p[2])) / 255.0;
                let stripe = if ((x as f32 * c + y as f32 * s) / period).floor() as i64 % 2 == 0 { 1.0 } else { 0.6 };
                *p = image::Rgb(colour.map(|k| (k * stripe * lum.max(0.15) * 1.6 * 255.0).clamp(0.0, 255.0) as u8));
            }
        }
    }
    // Occluders: thick lines between random joints and filled circles.
    let n_lines = if rng.f64() < aug.occluder_probability { 1 + rng.below(2) } else { 0 };
    for _ in 0..n_lines {
        let (j1, j2) = (rng.below(NUM_JOINTS), rng.below(NUM_JOINTS));
        let colour = image::Rgb([rng.below(256) as u8, rng.below(256) as u8, rng.below(256) as u8]);
        let thick = rng.range(0.02, 0.06) as f32 * w as f32;
        draw_thick_line(&mut a.rgb, a.joints_2d_px[j1], a.joints_2d_px[j2], thick, colour);
    }
    let n_circles = if rng.f64() < aug.occluder_probability { 1 + rng.below(2) } else { 0 };
    for _ in 0..n_circles {
        let j = rng.below(NUM_JOINTS);
        let centre = a.joints_2d_px[j];
        let off = [rng.normal() as f32 * 0.05 * w as f32, rng.normal() as f32 * 0.05 * h as f32];
        let r = rng.range(0.03, 0.1) as f32 * w as f32;
        let colour = image::Rgb([rng.below(256) as u8, rng.below(256) as u8, rng.below(256) as u8]);
        let c = [centre[0] + off[0], centre[1] + off[1]];
        draw_thick_line(&mut a.rgb, c, c, 2.0 * r, colour);
    }
    // Contrast and brightness.
    let contrast = rng.range(aug.contrast_range.0, aug.contrast_range.1) as f32;
    let brightness = rng.range(aug.brightness_range.0, aug.brightness_range.1) as f32;
    for p in a.rgb.pixels_mut() {
        for c in 0..3 {
            p[c] = ((f32::from(p[c]) - 128.0) * contrast + 128.0 + brightness).clamp(0.0, 255.0) as u8;
        }
    }
}

fn draw_thick_line(img: &mut RgbImage, a: [f32; 2], b: [f32; 2], thickness: f32, colour: image::Rgb<u8>) {
    let (w, h) = img.dimensions();
    let r = 0.5 * thickness;
    let (x0, x1) = ((a[0].min(b[0]) - r).floor().max(0.0) as u32, (a[0].max(b[0]) + r).ceil().max(0.0) as u32);
    let (y0, y1) = ((a[1].min(b[1]) - r).floor().max(0.0) as u32, (a[1].max(b[1]) + r).ceil().max(0.0) as u32);
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = (d[0] * d[0] + d[1] * d[1]).max(1e-6);
    for y in y0..=y1.min(h.saturating_sub(1)) {
        for x in x0..=x1.min(w.saturating_sub(1)) {
            let p = [x as f32 - a[0], y as f32 - a[1]];
            let t = ((p[0] * d[0] + p[1] * d[1]) / len2).clamp(0.0, 1.0);
            let q = [p[0] - t * d[0], p[1] - t * d[1]];
            if q[0] * q[0] + q[1] * q[1] <= r * r {
                img.put_pixel(x, y, colour);
            }
        }
    }
}

/// A 2-D affine map `dst = A * src + t` in pixel-centre coordinates.
#[derive(Debug, Clone, Copy)]
pub struct Affine {
    pub a: [[f32; 2]; 2],
    pub t: [f32; 2],
}

impl Affine {
    pub fn apply(&self, p: [f32; 2]) -> [f32; 2] {
        [self.a[0][0] * p[0] + self.a[0][1] * p[1] + self.t[0], self.a[1][0] * p[0] + self.a[1][1] * p[1] + self.t[1]]
    }

    pub fn inverse(&self) -> Affine {
        let det = self.a[0][0] * self.a[1][1] - self.a[0][1] * self.a[1][0];
        let inv = [[self.a[1][1] / det, -self.a[0][1] / det], [-self.a[1][0] / det, self.a[0][0] / det]];
        let t = [-(inv[0][0] * self.t[0] + inv[0][1] * self.t[1]), -(inv[1][0] * self.t[0] + inv[1][1] * self.t[1])];
        Affine { a: inv, t }
    }
}

/// The map from source pixels to an `out`-pixel crop of the square `[x0, x0+side] x
/// [y0, y0+side]` (edges), rotated by `angle` about its centre.
pub fn crop_affine(centre: [f32; 2], side: f32, angle: f32, out: u32) -> Affine {
    let s = out as f32 / side;
    let (sn, cs) = angle.sin_cos();
    let a = [[s * cs, s * sn], [-s * sn, s * cs]];
    let oc = 0.5 * (out as f32 - 1.0);
    let t = [oc - (a[0][0] * centre[0] + a[0][1] * centre[1]), oc - (a[1][0] * centre[0] + a[1][1] * centre[1])];
    Affine { a, t }
}

/// Resamples `src` through `dst_from_src` into `out x out` pixels: bilinear, with a box
/// prefilter when shrinking by 2x or more so that fine texture does not alias.
pub fn warp_rgb(src: &RgbImage, dst_from_src: &Affine, out: u32, fill: [u8; 3]) -> RgbImage {
    let scale = (dst_from_src.a[0][0].powi(2) + dst_from_src.a[1][0].powi(2)).sqrt();
    let (src, pre) = if scale <= 0.5 {
        let f = (1.0 / scale).floor().max(1.0) as u32;
        (image::imageops::resize(src, src.width() / f, src.height() / f, image::imageops::FilterType::Triangle), f)
    } else {
        (src.clone(), 1)
    };
    // Coordinates in the prefiltered image: p' = (p + 0.5) / f - 0.5.
    let inv = dst_from_src.inverse();
    let f = pre as f32;
    let (w, h) = src.dimensions();
    RgbImage::from_fn(out, out, |x, y| {
        let p = inv.apply([x as f32, y as f32]);
        let (sx, sy) = ((p[0] + 0.5) / f - 0.5, (p[1] + 0.5) / f - 0.5);
        if sx < -0.5 || sy < -0.5 || sx > w as f32 - 0.5 || sy > h as f32 - 0.5 {
            return image::Rgb(fill);
        }
        let (x0, y0) = (sx.floor(), sy.floor());
        let (fx, fy) = (sx - x0, sy - y0);
        let px = |xx: f32, yy: f32| {
            let xi = (xx.max(0.0) as u32).min(w - 1);
            let yi = (yy.max(0.0) as u32).min(h - 1);
            src.get_pixel(xi, yi).0.map(f32::from)
        };
        let (a, b, c, d) = (px(x0, y0), px(x0 + 1.0, y0), px(x0, y0 + 1.0), px(x0 + 1.0, y0 + 1.0));
        image::Rgb(std::array::from_fn(|k| {
            let v = a[k] * (1.0 - fx) * (1.0 - fy) + b[k] * fx * (1.0 - fy) + c[k] * (1.0 - fx) * fy + d[k] * fx * fy;
            v.round().clamp(0.0, 255.0) as u8
        }))
    })
}

/// Where the crop of an annotated image goes: the joints' bounding square enlarged by
/// `margin`, as the device's ROI does from tracked keypoints.
pub fn hand_square(joints: &[[f32; 2]; NUM_JOINTS], in_view: &[bool; NUM_JOINTS], margin: f32) -> ([f32; 2], f32) {
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for (j, p) in joints.iter().enumerate() {
        if in_view[j] && p[0].is_finite() && p[1].is_finite() {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    if lo[0] > hi[0] {
        return ([0.0, 0.0], 1.0);
    }
    let centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
    let side = (hi[0] - lo[0]).max(hi[1] - lo[1]) * margin;
    (centre, side.max(8.0))
}

/// What the network trains on, for one image.
#[derive(Debug, Clone)]
pub struct Sample {
    /// [3, S, S], normalised.
    pub image: Vec<f32>,
    /// [21, H, H] Gaussian targets.
    pub heatmaps: Vec<f32>,
    /// Per joint: 1 for joints in the crop, 0 outside.
    pub weights: [f32; NUM_JOINTS],
    /// [63] wrist-relative joints / POSE_SCALE_MM, zeros (and pose_weight 0) without 3-D labels.
    pub pose: [f32; 3 * NUM_JOINTS],
    pub pose_weight: f32,
    /// The crop's joints in input pixels.
    pub joints_px: [[f32; 2]; NUM_JOINTS],
    pub feix: Option<Feix>,
}

/// Normalises an RGB crop into `out` ([3, S, S]) as the device does.
pub fn normalise_into(rgb: &RgbImage, out: &mut Vec<f32>) {
    let (w, h) = rgb.dimensions();
    let n = (w * h) as usize;
    out.clear();
    out.resize(3 * n, 0.0);
    for (i, p) in rgb.pixels().enumerate() {
        for c in 0..3 {
            out[c * n + i] = (f32::from(p[c]) / 255.0 - PIXEL_MEAN) / PIXEL_STD;
        }
    }
}

/// Crops, augments and encodes one annotated image. `rng` decides the warp; the same `rng`
/// state gives the same sample.
pub fn make_sample(a: &Annotated, aug: &Augment, input_size: u32, rng: &mut Rng) -> Sample {
    let mut a = a.clone();
    if aug.enabled {
        augment_appearance(&mut a, aug, rng);
        if aug.image_edge_probability > 0.0 && rng.f64() < aug.image_edge_probability {
            end_image_near_hand(&mut a, rng);
        }
    }
    let (mut centre, mut side) = hand_square(&a.joints_2d_px, &a.in_view, CROP_MARGIN);
    let mut angle = 0.0;
    if aug.enabled {
        let (lo, hi) = aug.scale_range;
        side *= rng.range(f64::from(lo), f64::from(hi)) as f32;
        centre[0] += rng.range(-1.0, 1.0) as f32 * aug.max_shift * side;
        centre[1] += rng.range(-1.0, 1.0) as f32 * aug.max_shift * side;
        angle = rng.range(-1.0, 1.0) as f32 * aug.max_rotation_rad;
    }
    let m = crop_affine(centre, side, angle, input_size);
    let mut crop = warp_rgb(&a.rgb, &m, input_size, [0, 0, 0]);
    if aug.enabled && aug.randconv_probability > 0.0 && rng.f64() < aug.randconv_probability {
        random_convolution(&mut crop, rng);
    }
    if aug.enabled && aug.erase_probability > 0.0 && rng.f64() < aug.erase_probability {
        random_erase(&mut crop, aug, rng);
    }
    let joints_px = a.joints_2d_px.map(|p| m.apply(p));
    encode(&crop, &joints_px, &a.in_view, a.joints_3d_mm.as_ref(), angle, a.feix)
}

/// Smallest and largest side of the square kept by `end_image_near_hand`, in units of the
/// labelled joints' extent (the realistic set's 256-px images span 1.27-1.52x, tenth to
/// ninetieth percentile). Half the smallest side (0.6) exceeds the joints' half extent plus
/// the largest offset of the square's centre (0.5 + 0.08), so every joint stays inside.
pub const IMAGE_EDGE_SIDE: (f64, f64) = (1.2, 1.6);

/// Blacks out the image outside a square around the hand, so that the crop, whose side is
/// 1.5x the joints' extent, reaches past the image's end and reads black there. Our renders
/// leave room around the hand, so training crops never did; but in GANerated-style crops the
/// hand fills a 256-px image (on the realistic set 16.5 % of the 1.5x square lies outside it,
/// on our own renders none; docs/models.md, "Where the realistic set differs, tested at
/// evaluation"), and on the board a hand at the frame's border does the same. The square's
/// side is 1.2–1.6x the joints' extent, its centre moved by up to 0.08 of it on each axis;
/// every joint stays inside, so the labels are unchanged.
/// Returns the kept square as its left, top and side in pixels (`None` without joints).
pub fn end_image_near_hand(a: &mut Annotated, rng: &mut Rng) -> Option<[f64; 3]> {
    // The joints' bounding square at margin 1: its centre and the joints' extent.
    let (hand_centre, extent) = hand_square(&a.joints_2d_px, &a.in_view, 1.0);
    let extent = f64::from(extent);
    let side = rng.range(IMAGE_EDGE_SIDE.0, IMAGE_EDGE_SIDE.1) * extent;
    let centre: [f64; 2] = std::array::from_fn(|k| f64::from(hand_centre[k]) + rng.range(-0.08, 0.08) * extent);
    if !a.in_view.iter().zip(&a.joints_2d_px).any(|(&v, p)| v && p[0].is_finite() && p[1].is_finite()) {
        return None;
    }
    let (x0, x1) = (centre[0] - 0.5 * side, centre[0] + 0.5 * side);
    let (y0, y1) = (centre[1] - 0.5 * side, centre[1] + 0.5 * side);
    let (w, h) = a.rgb.dimensions();
    for y in 0..h {
        // Pixel centres inside the square are kept, as the crop reads a pixel by its centre.
        let cy = f64::from(y) + 0.5;
        let row_inside = cy >= y0 && cy < y1;
        for x in 0..w {
            let cx = f64::from(x) + 0.5;
            if !(row_inside && cx >= x0 && cx < x1) {
                a.rgb.put_pixel(x, y, image::Rgb([0, 0, 0]));
            }
        }
    }
    Some([x0, y0, side])
}

/// Random erasing (Zhong, Zheng, Kang, Li, Yang, "Random Erasing Data Augmentation", AAAI
/// 2020): one rectangle of 2–30 % of the crop's area, aspect ratio 0.3–3.3 (log-uniform),
/// anywhere inside the crop, filled with per-pixel random values (the paper's form) or, half
/// the time when there are photographs, with a patch of one of them: an occluder whose edges
/// and texture are a real image's, where the rig's own occluders are flat-coloured lines and
/// discs. The targets stay: the network learns to place the joints it cannot see from the
/// hand around them, as the object in a grasp makes it do.
pub fn random_erase(crop: &mut RgbImage, aug: &Augment, rng: &mut Rng) {
    let (w, h) = crop.dimensions();
    if w < 2 || h < 2 {
        return;
    }
    let area = rng.range(0.02, 0.3) * f64::from(w * h);
    let aspect = (rng.range(0.3f64.ln(), 3.3f64.ln())).exp();
    let ew = ((area * aspect).sqrt().round() as u32).clamp(1, w);
    let eh = ((area / aspect).sqrt().round() as u32).clamp(1, h);
    let x0 = rng.below((w - ew + 1) as usize) as u32;
    let y0 = rng.below((h - eh + 1) as usize) as u32;
    let photo = !aug.backgrounds.is_empty() && rng.f64() < 0.5;
    if photo {
        let patch = background_patch(aug, ew, eh, rng);
        for y in 0..eh {
            for x in 0..ew {
                crop.put_pixel(x0 + x, y0 + y, *patch.get_pixel(x, y));
            }
        }
    } else {
        for y in 0..eh {
            for x in 0..ew {
                crop.put_pixel(
                    x0 + x,
                    y0 + y,
                    image::Rgb([rng.below(256) as u8, rng.below(256) as u8, rng.below(256) as u8]),
                );
            }
        }
    }
}

/// Random convolution (RandConv: Xu, Liu, Yang, Niethammer, "Robust and Generalizable Visual
/// Representation Learning via Random Convolutions", ICLR 2021), the mixing form: a 3 -> 3
/// channel convolution with a kernel side drawn from 1, 3, 5, 7 and He-normal weights
/// (std 1 / sqrt(3 k^2)), mixed with the crop by a weight drawn in [0, 1). It keeps shapes and
/// edges where they are and replaces colour and local texture by a random filter's response,
/// which is what separates our renders from other images more than the geometry does. The
/// filtered image is brought back to the crop's own per-channel mean and spread before mixing
/// (the paper's images are normalised tensors; ours are bytes that must stay in range), and
/// the border is read clamped, so the crop's edge does not become a frame.
pub fn random_convolution(crop: &mut RgbImage, rng: &mut Rng) {
    let (w, h) = crop.dimensions();
    let (w, h) = (w as usize, h as usize);
    if w == 0 || h == 0 {
        return;
    }
    let k = [1usize, 3, 5, 7][rng.below(4)];
    let r = (k / 2) as isize;
    let std = 1.0 / ((3 * k * k) as f64).sqrt();
    // weights[o][c][dy][dx]
    let weights: Vec<f32> = (0..3 * 3 * k * k).map(|_| (rng.normal() * std) as f32).collect();
    let alpha = rng.f64() as f32;
    let n = w * h;
    let src: Vec<[f32; 3]> = crop.pixels().map(|p| p.0.map(|c| f32::from(c) / 255.0)).collect();
    let mut out = vec![[0.0f32; 3]; n];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0f32; 3];
            for dy in 0..k {
                let sy = (y as isize + dy as isize - r).clamp(0, h as isize - 1) as usize;
                for dx in 0..k {
                    let sx = (x as isize + dx as isize - r).clamp(0, w as isize - 1) as usize;
                    let p = src[sy * w + sx];
                    for (o, a) in acc.iter_mut().enumerate() {
                        for (c, v) in p.iter().enumerate() {
                            *a += weights[((o * 3 + c) * k + dy) * k + dx] * v;
                        }
                    }
                }
            }
            out[y * w + x] = acc;
        }
    }
    let stats = |img: &[[f32; 3]], c: usize| {
        let mean = img.iter().map(|p| p[c]).sum::<f32>() / n as f32;
        let var = img.iter().map(|p| (p[c] - mean) * (p[c] - mean)).sum::<f32>() / n as f32;
        (mean, var.sqrt())
    };
    for c in 0..3 {
        let (m_src, s_src) = stats(&src, c);
        let (m_out, s_out) = stats(&out, c);
        // A flat response (a constant crop, or a kernel that cancels) keeps the crop's level.
        let gain = if s_out > 1e-6 { s_src.max(0.05) / s_out } else { 0.0 };
        for p in out.iter_mut() {
            p[c] = m_src + (p[c] - m_out) * gain;
        }
    }
    for (i, p) in crop.pixels_mut().enumerate() {
        let (s, o) = (src[i], out[i]);
        *p = image::Rgb(std::array::from_fn(|c| {
            ((alpha * s[c] + (1.0 - alpha) * o[c]) * 255.0).round().clamp(0.0, 255.0) as u8
        }));
    }
}

/// Builds targets for a crop whose joints are at `joints_px` (input pixels). The 3-D target is
/// rotated about the camera axis by the crop's in-plane rotation, so that it stays
/// consistent with the rotated image.
pub fn encode(
    crop: &RgbImage,
    joints_px: &[[f32; 2]; NUM_JOINTS],
    in_view: &[bool; NUM_JOINTS],
    joints_3d_mm: Option<&[[f32; 3]; NUM_JOINTS]>,
    angle: f32,
    feix: Option<Feix>,
) -> Sample {
    let s = crop.width();
    let hs = (s / 4) as usize;
    let mut image = Vec::new();
    normalise_into(crop, &mut image);
    let mut heatmaps = vec![0.0; NUM_JOINTS * hs * hs];
    let mut weights = [0.0; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        let p = joints_px[j];
        let inside = in_view[j] && p[0] >= -0.5 && p[1] >= -0.5 && p[0] <= s as f32 - 0.5 && p[1] <= s as f32 - 0.5;
        if inside {
            // Input pixel -> heatmap pixel (centres at integers, 4 input px per heatmap px).
            let hxy = [(p[0] + 0.5) / 4.0 - 0.5, (p[1] + 0.5) / 4.0 - 0.5];
            gaussian_into(&mut heatmaps[j * hs * hs..(j + 1) * hs * hs], hs, hs, hxy, HEATMAP_SIGMA);
            weights[j] = 1.0;
        }
    }
    let mut pose = [0.0; 3 * NUM_JOINTS];
    let mut pose_weight = 0.0;
    if let Some(j3) = joints_3d_mm {
        // Image rotation by `angle` (dst = R src, y down) is a rotation of the camera about z.
        let (sn, cs) = angle.sin_cos();
        let w = j3[WRIST];
        for j in 0..NUM_JOINTS {
            let d = [j3[j][0] - w[0], j3[j][1] - w[1], j3[j][2] - w[2]];
            pose[3 * j] = (cs * d[0] + sn * d[1]) / POSE_SCALE_MM;
            pose[3 * j + 1] = (-sn * d[0] + cs * d[1]) / POSE_SCALE_MM;
            pose[3 * j + 2] = d[2] / POSE_SCALE_MM;
        }
        pose_weight = 1.0;
    }
    Sample { image, heatmaps, weights, pose, pose_weight, joints_px: *joints_px, feix }
}

/// A 4x4 contact sheet of augmented samples (with-object images of pairs, joints marked).
pub fn augment_preview(path: &Path, seed: u64, aug: &Augment, style: Style) -> Result<(), DatasetError> {
    let size = 128u32;
    let mut sheet = RgbImage::new(size * 4, size * 4);
    for i in 0..16u64 {
        let w = synthetic_view_styled(seed, i, 256, true, style, &aug.assets);
        let s = make_sample(&w, aug, size, &mut Rng::derive(seed ^ 0xA6, i));
        let n = (size * size) as usize;
        let mut img = RgbImage::from_fn(size, size, |x, y| {
            let k = (y * size + x) as usize;
            image::Rgb(std::array::from_fn(|c| {
                ((s.image[c * n + k] * PIXEL_STD + PIXEL_MEAN) * 255.0).clamp(0.0, 255.0) as u8
            }))
        });
        for (j, p) in s.joints_px.iter().enumerate() {
            let c = if s.weights[j] > 0.0 { [40, 230, 60] } else { [230, 40, 40] };
            for d in -1..=1i32 {
                for e in -1..=1i32 {
                    let (x, y) = (p[0].round() as i32 + d, p[1].round() as i32 + e);
                    if x >= 0 && y >= 0 && (x as u32) < size && (y as u32) < size {
                        img.put_pixel(x as u32, y as u32, image::Rgb(c));
                    }
                }
            }
        }
        image::imageops::overlay(&mut sheet, &img, i64::from((i % 4) as u32 * size), i64::from((i / 4) as u32 * size));
    }
    sheet.save(path).map_err(|e| DatasetError::Image { path: path.to_path_buf(), message: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_single_view_is_the_pairs_image_and_labels() {
        for index in [0u64, 5] {
            let (w, wo) = synthetic_pair(11, index, 96);
            for (with_object, pair) in [(true, &w), (false, &wo)] {
                let v = synthetic_view(11, index, 96, with_object);
                assert!(v.rgb == pair.rgb, "pixels differ (index {index}, object {with_object})");
                assert!(v.hand_mask == pair.hand_mask && v.object_mask == pair.object_mask);
                assert_eq!(v.joints_2d_px, pair.joints_2d_px);
                assert_eq!(v.joints_3d_mm, pair.joints_3d_mm);
                assert_eq!(v.in_view, pair.in_view);
                assert_eq!(v.feix, pair.feix);
            }
            assert!(w.rgb != wo.rgb, "the object must change the image");
        }
    }

    #[test]
    fn random_convolution_keeps_edges_in_place_and_the_crop_in_range_and_changes_colour() {
        // A vertical step: dark left half, a coloured right half.
        let step = RgbImage::from_fn(48, 32, |x, _| image::Rgb(if x < 24 { [30, 40, 50] } else { [200, 120, 60] }));
        let mut moved_colour = 0usize;
        for seed in 0..24u64 {
            let mut img = step.clone();
            random_convolution(&mut img, &mut Rng::new(seed));
            // Geometry: the strongest horizontal change of every row stays at the step (within
            // the largest kernel's reach), and the flat parts stay flat far from it.
            let row_luma = |x: u32| {
                let p = img.get_pixel(x, 16);
                p.0.iter().map(|&c| f32::from(c)).sum::<f32>()
            };
            let (mut best_x, mut best) = (0u32, -1.0f32);
            for x in 1..48 {
                let d = (row_luma(x) - row_luma(x - 1)).abs();
                if d > best {
                    (best_x, best) = (x, d);
                }
            }
            if best > 3.0 {
                assert!((20..=28).contains(&best_x), "seed {seed}: edge at x {best_x}");
            }
            assert_eq!(img.get_pixel(2, 5), img.get_pixel(8, 20), "seed {seed}: the flat left part stays flat");
            assert_eq!(img.get_pixel(40, 3), img.get_pixel(46, 30), "seed {seed}: the flat right part stays flat");
            if img.get_pixel(40, 3) != step.get_pixel(40, 3) {
                moved_colour += 1;
            }
            // Deterministic for a seed.
            let mut again = step.clone();
            random_convolution(&mut again, &mut Rng::new(seed));
            assert!(again == img, "seed {seed}: not deterministic");
        }
        assert!(moved_colour >= 20, "only {moved_colour} of 24 filters changed the colours");
    }

    #[test]
    fn randconv_in_training_samples_changes_pixels_not_labels_and_is_off_at_zero() {
        let (with, _) = synthetic_pair(5, 2, 128);
        let mut aug = Augment::light(Arc::new(Vec::new()));
        let off = make_sample(&with, &aug, 64, &mut Rng::new(9));
        aug.randconv_probability = 1.0;
        let on = make_sample(&with, &aug, 64, &mut Rng::new(9));
        assert_eq!(on.joints_px, off.joints_px, "the warp must be the same");
        assert_eq!(on.heatmaps, off.heatmaps);
        let mean_change =
            on.image.iter().zip(&off.image).map(|(a, b)| (a - b).abs()).sum::<f32>() / on.image.len() as f32;
        assert!(mean_change > 0.02, "random convolution changed the crop by only {mean_change}");
        // With probability 0 (every level's default) no draw is made: the sample is the one
        // made before the option existed, and the stream after it is the same.
        aug.randconv_probability = 0.0;
        let (mut r1, mut r2) = (Rng::new(9), Rng::new(9));
        let a = make_sample(&with, &aug, 64, &mut r1);
        let b = make_sample(&with, &Augment::light(Arc::new(Vec::new())), 64, &mut r2);
        assert_eq!(a.image, b.image);
        assert_eq!(r1.next_u64(), r2.next_u64());
    }

    /// An option at probability 0 (every level's default) draws no random number: the sample
    /// and the stream after it are those of the light level without it.
    fn assert_no_draw_at_zero(a: &Annotated, aug: Augment) {
        let (mut r1, mut r2) = (Rng::new(9), Rng::new(9));
        let with_option = make_sample(a, &aug, 64, &mut r1);
        let without = make_sample(a, &Augment::light(Arc::new(Vec::new())), 64, &mut r2);
        assert_eq!(with_option.image, without.image);
        assert_eq!(r1.next_u64(), r2.next_u64());
    }

    #[test]
    fn random_erasing_replaces_one_rectangle_keeps_the_labels_and_is_off_at_zero() {
        let (with, _) = synthetic_pair(5, 2, 128);
        let photo =
            Arc::new(vec![RgbImage::from_fn(300, 200, |x, y| image::Rgb([(x % 256) as u8, (y % 256) as u8, 77]))]);
        let size = 64usize;
        let mut filled = [0usize; 2];
        for (k, backgrounds) in [Arc::new(Vec::new()), photo].into_iter().enumerate() {
            let mut aug = Augment::light(backgrounds);
            for seed in 0..16u64 {
                aug.erase_probability = 0.0;
                let off = make_sample(&with, &aug, size as u32, &mut Rng::new(seed));
                aug.erase_probability = 1.0;
                let on = make_sample(&with, &aug, size as u32, &mut Rng::new(seed));
                assert_eq!(on.joints_px, off.joints_px, "the warp must be the same");
                assert_eq!(on.heatmaps, off.heatmaps);
                assert_eq!(on.pose, off.pose);
                // The changed pixels lie in one rectangle of 2-30 % of the crop's area, and most
                // pixels of that rectangle changed.
                let n = size * size;
                let changed: Vec<(usize, usize)> = (0..n)
                    .filter(|&i| (0..3).any(|c| on.image[c * n + i] != off.image[c * n + i]))
                    .map(|i| (i % size, i / size))
                    .collect();
                let (x0, x1) = (changed.iter().map(|p| p.0).min().unwrap(), changed.iter().map(|p| p.0).max().unwrap());
                let (y0, y1) = (changed.iter().map(|p| p.1).min().unwrap(), changed.iter().map(|p| p.1).max().unwrap());
                let area = ((x1 - x0 + 1) * (y1 - y0 + 1)) as f64 / n as f64;
                assert!((0.015..=0.32).contains(&area), "seed {seed}: rectangle of {area} of the crop");
                assert!(changed.len() as f64 >= 0.8 * area * n as f64, "seed {seed}: {} pixels changed", changed.len());
                // A photograph's patch has its third channel at 77 everywhere.
                let blue = (y0..=y1)
                    .all(|y| (x0..=x1).all(|x| on.image[2 * n + y * size + x] == on.image[2 * n + y0 * size + x0]));
                filled[k] += usize::from(blue);
            }
        }
        // Without photographs every fill is noise; with one, about half are its patches.
        assert_eq!(filled[0], 0);
        assert!((3..=13).contains(&filled[1]), "{} of 16 rectangles from the photograph", filled[1]);
        assert_no_draw_at_zero(&with, Augment::light(Arc::new(Vec::new())).with_erase(0.0));
        // A disabled augmentation stays off.
        assert_eq!(Augment::none().with_erase(1.0).erase_probability, 0.0);
    }

    #[test]
    fn the_image_ends_near_the_hand_on_a_square_that_keeps_every_joint_and_is_off_at_zero() {
        for seed in 0..16u64 {
            let (with, _) = synthetic_pair(7, seed, 160);
            let mut a = with.clone();
            let [x0, y0, side] = end_image_near_hand(&mut a, &mut Rng::new(seed)).unwrap();
            let (_, extent) = hand_square(&with.joints_2d_px, &with.in_view, 1.0);
            let extent = f64::from(extent);
            let ratio = side / extent;
            assert!(
                (IMAGE_EDGE_SIDE.0..=IMAGE_EDGE_SIDE.1).contains(&ratio),
                "seed {seed}: side {ratio} of the extent"
            );
            let (w, h) = a.rgb.dimensions();
            let (mut kept, mut blacked) = (0usize, 0usize);
            for y in 0..h {
                for x in 0..w {
                    let (cx, cy) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
                    let inside = cx >= x0 && cx < x0 + side && cy >= y0 && cy < y0 + side;
                    if inside {
                        assert_eq!(a.rgb.get_pixel(x, y), with.rgb.get_pixel(x, y), "seed {seed}: ({x}, {y}) changed");
                        kept += 1;
                    } else {
                        assert_eq!(a.rgb.get_pixel(x, y).0, [0, 0, 0], "seed {seed}: ({x}, {y}) not black");
                        blacked += usize::from(with.rgb.get_pixel(x, y).0 != [0, 0, 0]);
                    }
                }
            }
            // Every labelled joint, and one pixel around it, lies in the kept square.
            for (j, p) in with.joints_2d_px.iter().enumerate().filter(|(j, _)| with.in_view[*j]) {
                let (px, py) = (f64::from(p[0]), f64::from(p[1]));
                assert!(px - 1.0 >= x0 && px + 1.0 < x0 + side, "seed {seed}: joint {j} at x {px}");
                assert!(py - 1.0 >= y0 && py + 1.0 < y0 + side, "seed {seed}: joint {j} at y {py}");
            }
            assert_eq!(a.joints_2d_px, with.joints_2d_px);
            assert!(kept > 0 && blacked > 0, "seed {seed}: {kept} kept, {blacked} blacked");
        }
        // Through the crop: with the option on every sample's crop reads black beyond the
        // image's end somewhere (a 1.5x crop around a square of at most 1.6x the extent, with
        // light jitter); without it, our renders leave room around the hand.
        let black = |s: &Sample, n: usize| -> f64 {
            (0..n).filter(|&i| (0..3).all(|c| s.image[c * n + i] == s.image[c * n])).count() as f64 / n as f64
        };
        let (mut on_black, mut off_black) = (0usize, 0usize);
        for seed in 0..16u64 {
            let (with, _) = synthetic_pair(7, seed, 160);
            let aug = Augment::light(Arc::new(Vec::new()));
            let on = make_sample(&with, &aug.clone().with_image_edge(1.0), 64, &mut Rng::new(seed));
            let off = make_sample(&with, &aug, 64, &mut Rng::new(seed));
            on_black += usize::from(black(&on, 64 * 64) > 0.02);
            off_black += usize::from(black(&off, 64 * 64) > 0.02);
        }
        assert!(on_black >= 12, "{on_black} of 16 crops reach past the image's end");
        assert!(off_black <= 2, "{off_black} of 16 crops without the option");
        assert_no_draw_at_zero(&synthetic_pair(7, 1, 128).0, Augment::light(Arc::new(Vec::new())).with_image_edge(0.0));
        assert_eq!(Augment::none().with_image_edge(1.0).image_edge_probability, 0.0);
    }

    #[test]
    fn light_augmentation_moves_joints_and_pixels_less_than_standard() {
        // Mean joint displacement (input px) and mean pixel change against the clean crop.
        let stats = |aug: &Augment| {
            let (mut moved_px, mut changed) = (0.0f64, 0.0f64);
            for index in 0..12u64 {
                let (with, _) = synthetic_pair(3, index, 128);
                let clean = make_sample(&with, &Augment::none(), 64, &mut Rng::new(index));
                let s = make_sample(&with, aug, 64, &mut Rng::new(index));
                for j in 0..NUM_JOINTS {
                    let d = [s.joints_px[j][0] - clean.joints_px[j][0], s.joints_px[j][1] - clean.joints_px[j][1]];
                    moved_px += f64::from(d[0].hypot(d[1])) / (12 * NUM_JOINTS) as f64;
                }
                let n = s.image.len() as f64;
                changed +=
                    s.image.iter().zip(&clean.image).map(|(a, b)| f64::from((a - b).abs())).sum::<f64>() / n / 12.0;
            }
            (moved_px, changed)
        };
        let none = stats(&Augment::none());
        let light = stats(&Augment::light(Arc::new(Vec::new())));
        let standard = stats(&Augment::standard(Arc::new(Vec::new())));
        assert_eq!(none, (0.0, 0.0));
        assert!(light.0 > 0.3 && light.0 < 0.5 * standard.0, "joints moved: light {light:?}, standard {standard:?}");
        assert!(light.1 > 0.0 && light.1 < standard.1, "pixels changed: light {light:?}, standard {standard:?}");
    }

    #[test]
    fn augment_levels_read_old_flags_and_names_and_refuse_others() {
        let read = |s: &str| serde_json::from_str::<AugmentLevel>(s).map_err(|e| e.to_string());
        assert_eq!(read("true"), Ok(AugmentLevel::Standard));
        assert_eq!(read("false"), Ok(AugmentLevel::None));
        assert_eq!(read("\"light\""), Ok(AugmentLevel::Light));
        assert_eq!(serde_json::to_string(&AugmentLevel::Light).ok().as_deref(), Some("\"light\""));
        let err = read("\"heavy\"").unwrap_err();
        assert!(err.contains("`heavy`") && err.contains("standard, light, none"), "{err}");
    }

    #[test]
    fn crop_affine_maps_the_square_onto_the_crop() {
        let m = crop_affine([100.0, 50.0], 64.0, 0.0, 128);
        let c = m.apply([100.0, 50.0]);
        assert!((c[0] - 63.5).abs() < 1e-4 && (c[1] - 63.5).abs() < 1e-4);
        // The square's left edge (x = 68) maps to the crop's left edge (-0.5).
        assert!((m.apply([68.0, 50.0])[0] + 0.5).abs() < 1e-4);
        let back = m.inverse().apply(m.apply([77.0, 31.0]));
        assert!((back[0] - 77.0).abs() < 1e-4 && (back[1] - 31.0).abs() < 1e-4);
    }

    #[test]
    fn warp_puts_a_marked_pixel_where_the_affine_says() {
        let mut src = RgbImage::new(64, 64);
        src.put_pixel(40, 20, image::Rgb([255, 255, 255]));
        let m = crop_affine([32.0, 32.0], 32.0, 0.3, 64);
        let dst = warp_rgb(&src, &m, 64, [0, 0, 0]);
        let target = m.apply([40.0, 20.0]);
        let (mut best, mut at) = (0u8, (0u32, 0u32));
        for (x, y, p) in dst.enumerate_pixels() {
            if p[0] > best {
                best = p[0];
                at = (x, y);
            }
        }
        assert!((at.0 as f32 - target[0]).abs() <= 1.0 && (at.1 as f32 - target[1]).abs() <= 1.0, "{at:?} {target:?}");
    }

    #[test]
    fn green_screen_keying_recognises_the_rig_green_and_not_skin() {
        assert!(is_green_screen([26, 166, 38]));
        assert!(!is_green_screen([224, 172, 140]));
        assert!(!is_green_screen([128, 128, 128]));
    }

    #[test]
    fn samples_are_deterministic_and_targets_peak_at_the_joints() {
        let (with, _) = synthetic_pair(7, 3, 128);
        let aug = Augment::standard(Arc::new(Vec::new()));
        let s1 = make_sample(&with, &aug, 128, &mut Rng::derive(1, 2));
        let s2 = make_sample(&with, &aug, 128, &mut Rng::derive(1, 2));
        assert_eq!(s1.image, s2.image);
        assert_eq!(s1.heatmaps, s2.heatmaps);
        for j in 0..NUM_JOINTS {
            if s1.weights[j] == 0.0 {
                continue;
            }
            let hm = &s1.heatmaps[j * 1024..(j + 1) * 1024];
            let (xy, _) = egograsp::heatmap::peak(hm, 32, 32).expect("peak");
            let px = [(xy[0] + 0.5) * 4.0 - 0.5, (xy[1] + 0.5) * 4.0 - 0.5];
            let e = ((px[0] - s1.joints_px[j][0]).powi(2) + (px[1] - s1.joints_px[j][1]).powi(2)).sqrt();
            assert!(e < 0.5, "joint {j}: {e} px");
        }
        // Wrist-relative pose: the wrist is at the origin.
        assert_eq!(&s1.pose[0..3], &[0.0, 0.0, 0.0]);
    }
}
