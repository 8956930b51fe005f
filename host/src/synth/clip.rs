//! The `clip` scene: a 640x480 egocentric sequence with a scripted grasp timeline (hand
//! absent, approaching, holding a grasp, releasing), written as JPEG frames with `clip.json`
//! (frame times and the scripted events) for the device's replay source and its tests.

use std::path::Path;

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Intrinsics};
use crate::dataset::DatasetError;
use crate::hand::{self, HandGeometry};
use crate::render::Renderer;
use crate::rng::Rng;
use crate::synth::scene::{Moment, sample_moment};
use egograsp::taxonomy::Feix;

/// One part of the script.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    Absent,
    Approach(Feix),
    Hold(Feix),
    Release(Feix),
}

/// A scripted event: the span of a hold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScriptedEvent {
    pub start_s: f64,
    pub end_s: f64,
    pub feix: u8,
    pub feix_name: String,
}

/// One frame of the clip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipFrame {
    pub file: String,
    pub time_s: f64,
}

/// `clip.json`: the replay format the device reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipInfo {
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub frames: Vec<ClipFrame>,
    #[serde(default)]
    pub events: Vec<ScriptedEvent>,
    pub generator: String,
}

/// The default script: `holds` grasps, each approached, held `hold_s` and released, with
/// the hand absent in between.
pub fn default_script(holds: &[Feix], hold_s: f64) -> Vec<(f64, Phase)> {
    let mut s = vec![(0.8, Phase::Absent)];
    for &f in holds {
        s.push((0.7, Phase::Approach(f)));
        s.push((hold_s, Phase::Hold(f)));
        s.push((0.5, Phase::Release(f)));
        s.push((0.7, Phase::Absent));
    }
    s
}

/// The clip's fixed head camera: wide lens, aimed down at the reach of a right hand.
pub fn clip_camera(width: u32, height: u32) -> Camera {
    Camera::look_at(Intrinsics::from_fov(width, height, 1.1), DVec3::ZERO, DVec3::new(35.0, 100.0, 400.0), DVec3::NEG_Y)
}

/// The classic clip's light (the hand-free frames of the classic look).
fn classic_light() -> crate::render::Light {
    crate::render::Light { direction: DVec3::new(0.0, 1.0, 0.5).normalize(), ambient: 0.35, diffuse: 0.6, rich: None }
}

fn smooth(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The hand `progress` of the way (0: far away and open, 1: grasping) toward `grip`.
fn posed(geometry: &HandGeometry, grip: &Moment, progress: f64) -> Moment {
    let p = smooth(progress);
    let mut m = grip.clone();
    for (t, g) in m.params.theta.iter_mut().zip(&grip.params.theta) {
        *t = g * p;
    }
    let away = DVec3::new(220.0, 260.0, 60.0) * (1.0 - p);
    m.params.phi[3] += away.x;
    m.params.phi[4] += away.y;
    m.params.phi[5] += away.z;
    m.joints_mm = hand::forward(geometry, &m.params);
    m
}

/// The clip's world in the realistic style, fixed for the whole clip as a still head camera
/// sees it: one photograph behind, one set of distractors, one light, one camera's faults.
struct RealisticWorld {
    background: crate::render::Background,
    light: crate::render::Light,
    distractors: Vec<crate::render::Primitive>,
    camera: crate::synth::look::CameraEffects,
}

/// Renders the script at `fps` into `out` (JPEG frames and clip.json): in the classic look, or
/// with `realistic` in the realistic style drawing from those assets (each grip's hand, skin,
/// forearm and object dressed as training dresses them; the world of the first grip for all
/// frames).
pub fn write_clip(
    out: &Path,
    seed: u64,
    script: &[(f64, Phase)],
    fps: f64,
    width: u32,
    height: u32,
    realistic: Option<&crate::synth::look::Assets>,
) -> Result<ClipInfo, DatasetError> {
    std::fs::create_dir_all(out).map_err(|source| DatasetError::Io { path: out.into(), source })?;
    let geometry = HandGeometry::default();
    let renderer = Renderer::new(clip_camera(width, height));
    let total: f64 = script.iter().map(|s| s.0).sum();
    let n = (total * fps).floor() as usize;
    // One sampled grip per hold, in script order.
    let mut grips = Vec::new();
    let mut events = Vec::new();
    let mut t0 = 0.0;
    for (k, &(d, phase)) in script.iter().enumerate() {
        if let Phase::Hold(f) = phase {
            let mut rng = Rng::derive(seed, k as u64);
            let mut m = sample_moment(&geometry, Some(f), &mut rng);
            m.background = crate::render::Background::Procedural { seed: seed % 10_000, base: [0.45, 0.42, 0.38] };
            if let Some(assets) = realistic {
                crate::synth::look::realize(&mut m, &geometry, assets, width.max(height), &mut rng);
            }
            grips.push((k, m));
            events.push(ScriptedEvent { start_s: t0, end_s: t0 + d, feix: f.number(), feix_name: f.name().into() });
        }
        t0 += d;
    }
    let first = grips.first().and_then(|(_, m)| Some((m.light.clone(), m.realism.clone()?)));
    let world = match (realistic, first) {
        (Some(assets), Some((light, first))) => {
            let mut rng = Rng::derive(seed ^ 0x5EA1_C11F, 0);
            // A photograph (or texture, or procedural clutter), never the keying green screen.
            let mut background = crate::synth::look::background(assets, width, height, &mut rng);
            for _ in 0..8 {
                if !matches!(background, crate::render::Background::Colour(_)) {
                    break;
                }
                background = crate::synth::look::background(assets, width, height, &mut rng);
            }
            // The board encodes JPEG itself (below): no second compression in the faults.
            let camera = crate::synth::look::CameraEffects { jpeg_quality: 0, ..first.camera.clone() };
            Some(RealisticWorld { background, light, distractors: first.distractors.clone(), camera })
        }
        _ => None,
    };
    if let Some(w) = &world {
        for (_, m) in grips.iter_mut() {
            m.background = w.background.clone();
            m.light = w.light.clone();
            if let Some(r) = m.realism.as_mut() {
                let r = std::sync::Arc::make_mut(r);
                r.distractors = w.distractors.clone();
            }
        }
    }
    let grip_for = |k: usize| grips.iter().find(|(i, _)| i.abs_diff(k) <= 1).map(|(_, m)| m);
    let background = match &world {
        Some(w) => w.background.clone(),
        None => crate::render::Background::Procedural { seed: seed % 10_000, base: [0.45, 0.42, 0.38] },
    };
    let mut frames = Vec::with_capacity(n);
    let mut rng = Rng::new(seed ^ 0xC11F);
    for i in 0..n {
        let t = i as f64 / fps;
        let (mut k, mut start) = (0, 0.0);
        while k + 1 < script.len() && start + script[k].0 <= t {
            start += script[k].0;
            k += 1;
        }
        let local = (t - start) / script[k].0.max(1e-9);
        let scene = match script[k].1 {
            Phase::Absent => None,
            Phase::Approach(_) => grip_for(k).map(|g| (posed(&geometry, g, local), true)),
            Phase::Hold(_) => grip_for(k).map(|g| (g.clone(), true)),
            Phase::Release(_) => grip_for(k).map(|g| (posed(&geometry, g, 1.0 - local), true)),
        };
        let mut img = match scene {
            Some((m, obj)) => renderer.render(&m.scene(obj)).rgb,
            None => {
                let empty = crate::render::Scene {
                    primitives: world.as_ref().map_or_else(Vec::new, |w| w.distractors.clone()),
                    light: match &world {
                        Some(w) => w.light.clone(),
                        None => classic_light(),
                    },
                    background: background.clone(),
                };
                renderer.render(&empty).rgb
            }
        };
        match &world {
            Some(w) => crate::synth::look::develop(&mut img, &w.camera, &mut rng),
            None => crate::synth::scene::degrade(&mut img, 2.0, false, &mut rng),
        }
        let file = format!("{i:06}.jpg");
        let path = out.join(&file);
        let mut buf = std::io::Cursor::new(Vec::new());
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 80)
            .encode_image(&img)
            .map_err(|e| DatasetError::Image { path: path.clone(), message: e.to_string() })?;
        std::fs::write(&path, buf.into_inner()).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
        frames.push(ClipFrame { file, time_s: t });
    }
    let info = ClipInfo {
        width,
        height,
        fps,
        frames,
        events,
        generator: format!(
            "egograsp-host clip --seed {seed}{} ({})",
            if realistic.is_some() { " --style realistic" } else { "" },
            egograsp::build_info::GIT_DESCRIBE
        ),
    };
    let path = out.join("clip.json");
    std::fs::write(&path, serde_json::to_string_pretty(&info).unwrap_or_default())
        .map_err(|source| DatasetError::Io { path, source })?;
    Ok(info)
}
