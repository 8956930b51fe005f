//! `egograsp-host synth`: renders a scene type into an Ego-Siam dataset folder, deterministically.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;

use crate::dataset::DatasetError;
use crate::dataset::egosiam::{self, DatasetInfo, FrameRecord, HandRecord, PairEntry, RigidRecord, Writer};
use crate::hand::HandGeometry;
use crate::render::Renderer;
use crate::rng::Rng;
use crate::synth::scene::{self, View};
use crate::synth::sequences;
use egograsp::skeleton::BONES;
use egograsp::taxonomy::Feix;

/// Scene types that `synth` renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneKind {
    /// The paper's pairs: the same pose with and without the object (hand crops).
    Pairs,
    /// Labelled grasp samples, the 33 Feix types in turn (hand crops with the object).
    Grasps,
    /// The capture rig: egocentric camera (moving) plus two external cameras, the ArUco cube
    /// in view (cube.json beside the dataset).
    Rig,
}

impl SceneKind {
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Pairs => "pairs",
            SceneKind::Grasps => "grasps",
            SceneKind::Rig => "rig",
        }
    }
}

#[derive(Debug, Clone)]
pub struct SynthOptions {
    pub scene: SceneKind,
    pub count: usize,
    pub out: PathBuf,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    /// Backdrop images (`synth --backgrounds DIR`); empty: green screen or procedural.
    pub backgrounds: Vec<Arc<image::RgbImage>>,
    /// The look of hand crops (pairs and grasps scenes): classic, realistic or mixed.
    pub style: crate::train::sample::Style,
    /// The realistic style's photographs and textures (from the same `--backgrounds`).
    pub assets: Arc<crate::synth::look::Assets>,
}

impl SynthOptions {
    /// A rig session of `count` frames at `width x height` (procedural backdrops, the classic
    /// look), for benchmarks and tests that render it in memory or into `out`.
    pub fn rig(out: PathBuf, seed: u64, count: usize, width: u32, height: u32) -> Self {
        SynthOptions {
            scene: SceneKind::Rig,
            count,
            out,
            seed,
            width,
            height,
            backgrounds: Vec::new(),
            style: Default::default(),
            assets: Default::default(),
        }
    }
}

/// Frame `index`'s backdrop image, drawn from its own random stream so that a run with
/// `--backgrounds` has the same poses, objects and lights as one without.
fn backdrop(opts: &SynthOptions, index: usize) -> Option<crate::render::Background> {
    if opts.backgrounds.is_empty() {
        return None;
    }
    let mut rng = Rng::derive(opts.seed ^ 0xB4C6_D20B, index as u64);
    Some(crate::render::Background::Image(opts.backgrounds[rng.below(opts.backgrounds.len())].clone()))
}

/// Rays per pixel side on colour edges in rig views (see `Renderer::with_supersampling`).
pub const RIG_SUPERSAMPLING: u32 = 4;

/// A rendered frame of any scene.
pub struct FrameOut {
    pub moment: scene::Moment,
    pub views: Vec<(&'static str, View)>,
    pub cube_from_world: Option<RigidRecord>,
}

/// Renders frame `index` of a run: the same (seed, index) always gives the same frame.
pub fn render_frame(opts: &SynthOptions, index: usize) -> FrameOut {
    if opts.scene == SceneKind::Rig {
        let mut frame = sequences::rig_frame(opts.seed, index, opts.width, opts.height);
        if let Some(b) = backdrop(opts, index) {
            frame.moment.background = b;
        }
        let cube = Arc::new(sequences::rig_cube());
        let s = frame.scene(&cube);
        let mut rng = Rng::derive(opts.seed ^ 0x51, index as u64);
        let views = frame
            .cameras
            .iter()
            .map(|(name, cam)| {
                // Area-integrated edges, so that the cube's marker corners are sub-pixel accurate
                // in the image as they are in a real camera's.
                let r = Renderer::with_supersampling(*cam, RIG_SUPERSAMPLING);
                let mut v = scene::render_view(&r, &s, &frame.moment.joints_mm);
                scene::degrade(&mut v.render.rgb, 2.0, false, &mut rng);
                (*name, v)
            })
            .collect();
        return FrameOut {
            cube_from_world: Some(RigidRecord {
                rotation: frame.cube_rotation.transpose().to_cols_array_2d(),
                translation_mm: frame.cube_translation_mm.to_array(),
            }),
            moment: frame.moment,
            views,
        };
    }
    let geometry = HandGeometry::default();
    let mut rng = Rng::derive(opts.seed, index as u64);
    let feix = match opts.scene {
        SceneKind::Grasps => Feix::all().nth(index % egograsp::taxonomy::NUM_FEIX),
        _ => None,
    };
    let mut moment = scene::sample_moment(&geometry, feix, &mut rng);
    crate::train::sample::vary_posture(&mut moment, &geometry, &opts.assets, opts.seed, index as u64);
    if let Some(b) = backdrop(opts, index) {
        moment.background = b;
    }
    let noise = rng.range(0.5, 4.0);
    let blur = rng.f64() < 0.3;
    // The realistic style draws from the stream training uses, so a dataset on disk holds the
    // looks that `train --style` renders on the fly.
    if let Some(mut look_rng) = crate::train::sample::realistic_stream(opts.style, opts.seed, index as u64) {
        let size = opts.width.max(opts.height);
        crate::synth::look::realize(&mut moment, &geometry, &opts.assets, size, &mut look_rng);
        rng = look_rng;
    }
    let renderer = Renderer::new(moment.crop_camera(opts.width, opts.height));
    let mut views = vec![("with_object", scene::render_view(&renderer, &moment.scene(true), &moment.joints_mm))];
    if opts.scene == SceneKind::Pairs {
        views.push(("without_object", scene::render_view(&renderer, &moment.scene(false), &moment.joints_mm)));
    }
    for (_, v) in &mut views {
        // Both images of a pair degrade from the same generator state, as in training, so that
        // a dataset on disk holds exactly the pairs `train` renders on the fly.
        match &moment.realism {
            Some(real) => crate::synth::look::develop(&mut v.render.rgb, &real.camera, &mut rng.clone()),
            None => scene::degrade(&mut v.render.rgb, noise, blur, &mut rng.clone()),
        }
    }
    FrameOut { moment, views, cube_from_world: None }
}

/// Renders the whole run into `opts.out`, calling `progress` once per frame written.
pub fn synth(opts: &SynthOptions, progress: &(dyn Fn() + Sync)) -> Result<DatasetInfo, DatasetError> {
    let writer = Writer::create(&opts.out)?;
    if opts.scene == SceneKind::Rig {
        let path = opts.out.join("cube.json");
        std::fs::write(&path, sequences::rig_cube().to_json()).map_err(|source| DatasetError::Io { path, source })?;
    }
    let pairs: Vec<Option<PairEntry>> = (0..opts.count)
        .into_par_iter()
        .map(|index| {
            let FrameOut { moment, views, cube_from_world } = render_frame(opts, index);
            let mut records = std::collections::BTreeMap::new();
            for (name, view) in &views {
                let tag = match *name {
                    "with_object" => "obj",
                    "without_object" => "noobj",
                    other => other,
                };
                let stem = format!("{index:06}_{tag}");
                records.insert(name.to_string(), writer.write_view(&stem, view)?);
            }
            let frame = FrameRecord {
                version: egosiam::FORMAT_VERSION,
                index,
                feix: moment.feix.number(),
                feix_name: moment.feix.name().to_string(),
                cutkosky: moment.feix.cutkosky().number(),
                hand: HandRecord {
                    theta: moment.params.theta.to_vec(),
                    gamma: moment.params.gamma.to_vec(),
                    phi: moment.params.phi.to_vec(),
                },
                ground_truth: match opts.scene {
                    SceneKind::Pairs => "without_object",
                    SceneKind::Grasps => "with_object",
                    SceneKind::Rig => "ego",
                }
                .to_string(),
                views: records,
                cube_from_world,
                time_s: None,
            };
            let annotation = writer.write_frame(&frame)?;
            progress();
            Ok(match (frame.views.get("with_object"), frame.views.get("without_object")) {
                (Some(w), Some(wo)) => {
                    Some(PairEntry { index, annotation, with_object: w.rgb.clone(), without_object: wo.rgb.clone() })
                }
                _ => None,
            })
        })
        .collect::<Result<_, DatasetError>>()?;
    let pairs: Vec<PairEntry> = pairs.into_iter().flatten().collect();
    let info = DatasetInfo {
        format: egosiam::FORMAT.into(),
        version: egosiam::FORMAT_VERSION,
        scene: opts.scene.name().into(),
        seed: opts.seed,
        count: opts.count,
        width: opts.width,
        height: opts.height,
        generator: format!("egograsp-host {} ({})", egograsp::build_info::VERSION, egograsp::build_info::GIT_DESCRIBE),
    };
    writer.finish(&info, &pairs)?;
    Ok(info)
}

/// A contact sheet of the first frames (up to 16) with the skeleton drawn, for eyeballing.
pub fn contact_sheet(opts: &SynthOptions, path: &Path) -> Result<(), DatasetError> {
    let n = opts.count.min(16);
    let per_row = 4usize;
    let cols = match opts.scene {
        SceneKind::Pairs => 2,
        SceneKind::Grasps => 1,
        SceneKind::Rig => 3,
    };
    let (w, h) = (opts.width, opts.height);
    let rows = n.div_ceil(per_row).max(1);
    let mut sheet = image::RgbImage::new(w * (per_row * cols) as u32, h * rows as u32);
    for i in 0..n {
        let views = render_frame(opts, i).views;
        for (k, (_, view)) in views.iter().enumerate() {
            let mut img = view.render.rgb.clone();
            draw_skeleton(&mut img, view);
            let x0 = ((i % per_row) * cols + k) as u32 * w;
            let y0 = (i / per_row) as u32 * h;
            image::imageops::overlay(&mut sheet, &img, x0.into(), y0.into());
        }
    }
    sheet.save(path).map_err(|e| DatasetError::Image { path: path.to_path_buf(), message: e.to_string() })
}

/// Draws bones (yellow) and joints (red where occluded, green where visible).
pub fn draw_skeleton(img: &mut image::RgbImage, view: &View) {
    let (w, h) = img.dimensions();
    let put = |x: i64, y: i64, c: [u8; 3], img: &mut image::RgbImage| {
        if x >= 0 && y >= 0 && (x as u32) < w && (y as u32) < h {
            img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    };
    for &(a, b) in &BONES {
        let (pa, pb) = (view.joints_2d_px[a], view.joints_2d_px[b]);
        let steps = (pa - pb).length().ceil().max(1.0) as usize;
        for s in 0..=steps {
            let p = pa + (pb - pa) * (s as f64 / steps as f64);
            put(p.x.round() as i64, p.y.round() as i64, [250, 220, 40], img);
        }
    }
    for (j, p) in view.joints_2d_px.iter().enumerate() {
        let c = if view.visibility[j] == scene::Visibility::Visible { [40, 230, 60] } else { [230, 40, 40] };
        for dy in -1..=1 {
            for dx in -1..=1 {
                put(p.x.round() as i64 + dx, p.y.round() as i64 + dy, c, img);
            }
        }
    }
}
