//! Accuracy and speed of marker detection and cube pose on the synthetic rig, against the
//! renderer's own geometry: corner error, detection rate, wrong ids, cube pose error and the
//! time per frame. `egograsp-host cube bench` prints it; a test holds its figures.

use std::sync::Arc;
use std::time::Instant;

use glam::{DVec2, DVec3};
use rayon::prelude::*;

use super::cube::{CubeParams, cube_pose};
use super::pose::Rigid;
use crate::markers::{DetectorParams, detect};
use crate::synth::run::{SceneKind, SynthOptions, render_frame};
use crate::synth::sequences;

/// What one run measured.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RigBenchReport {
    pub frames: usize,
    pub views: usize,
    /// Markers a detector should read: facing the camera, 30 px a side or more, wholly in
    /// view with their white margin, not hidden by the hand or the object.
    pub readable_markers: usize,
    pub readable_detected: usize,
    /// Detections with an id not on the cube's visible faces, or 3 px or more off the marker
    /// with that id.
    pub wrong_ids: usize,
    pub corner_error_mean_px: f64,
    pub corner_error_median_px: f64,
    pub corner_error_p99_px: f64,
    pub cube_poses: usize,
    pub cube_translation_median_mm: f64,
    pub cube_rotation_median_deg: f64,
    pub cube_translation_p90_mm: f64,
    pub cube_rotation_p90_deg: f64,
    pub detect_p50_ms: f64,
    pub detect_and_cube_p50_ms: f64,
    /// Views without any marker (hands holding objects, in the realistic style with the
    /// photographs and textures given, both images of a pair) and the markers found in them.
    pub clutter_views: usize,
    pub clutter_false_ids: usize,
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Renders `frames` rig frames of `seed` (three views each, σ 2 noise as `synth --scene rig`)
/// at `width x height` and measures detection and cube pose on every view; then
/// `clutter_frames` marker-free pairs (640x480, realistic style with `assets`) for false ids.
pub fn rig_benchmark(
    seed: u64,
    frames: usize,
    width: u32,
    height: u32,
    clutter_frames: usize,
    assets: Arc<crate::synth::look::Assets>,
) -> RigBenchReport {
    let cube = Arc::new(sequences::rig_cube());
    let dict = cube.dictionary.dictionary();
    let opts = SynthOptions::rig("unused".into(), seed, frames, width, height);
    let mut report = RigBenchReport { frames, ..RigBenchReport::default() };
    let (mut corner_errors, mut t_err, mut r_err, mut t_detect, mut t_both) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for index in 0..frames {
        let rendered = render_frame(&opts, index);
        let frame = sequences::rig_frame(seed, index, width, height);
        let cube_from_world = Rigid { rotation: frame.cube_rotation, translation_mm: frame.cube_translation_mm };
        let cube_id = (frame.scene(&cube).primitives.len() - 1) as u32;
        for (_, view) in &rendered.views {
            report.views += 1;
            let (cam, img) = (&view.camera, &view.render);
            let k = cam.intrinsics;
            let gray = image::DynamicImage::ImageRgb8(img.rgb.clone()).to_luma8();
            let t0 = Instant::now();
            let found = detect(&gray, &dict, Some(&k), &DetectorParams::default());
            let t1 = Instant::now();
            let pose = cube_pose(&k, &cube, &found, &CubeParams::default());
            let t2 = Instant::now();
            t_detect.push((t1 - t0).as_secs_f64() * 1e3);
            t_both.push((t2 - t0).as_secs_f64() * 1e3);
            let camera_from_world = Rigid { rotation: cam.rotation(), translation_mm: cam.translation_mm() };
            let camera_from_cube = camera_from_world.compose(&cube_from_world.inverse());
            let (w, h) = (f64::from(width), f64::from(height));
            let inside = |p: DVec2| p.x >= 2.0 && p.y >= 2.0 && p.x <= w - 3.0 && p.y <= h - 3.0;
            let seen = |p: DVec2| {
                inside(p) && img.primitive[(p.y.round() as usize) * width as usize + p.x.round() as usize] == cube_id
            };
            for d in &found {
                let Some(m) = cube.markers.iter().find(|m| m.id == d.id) else {
                    report.wrong_ids += 1;
                    continue;
                };
                let px: Vec<Option<DVec2>> = m
                    .corners_mm
                    .iter()
                    .map(|c| super::pose::project(&k, camera_from_cube.apply(DVec3::from_array(*c))))
                    .collect();
                let off = px.iter().zip(&d.corners_px).map(|(p, c)| p.map_or(f64::INFINITY, |p| (p - *c).length()));
                if off.fold(0.0, f64::max) >= 3.0 {
                    report.wrong_ids += 1;
                }
            }
            for m in &cube.markers {
                let corners: Vec<DVec3> =
                    m.corners_mm.iter().map(|&c| camera_from_cube.apply(DVec3::from_array(c))).collect();
                let normal = camera_from_cube.rotation * DVec3::from_array(m.face.normal());
                let centre = corners.iter().copied().sum::<DVec3>() / 4.0;
                let facing = -normal.dot(centre.normalize());
                let px: Vec<DVec2> = corners.iter().filter_map(|&c| super::pose::project(&k, c)).collect();
                if facing <= 0.3 || px.len() < 4 || (0..4).any(|i| (px[i] - px[(i + 1) % 4]).length() < 30.0) {
                    continue;
                }
                let centre_px = px.iter().copied().sum::<DVec2>() / 4.0;
                let ring = (0..16).all(|s| {
                    let t = s as f64 / 16.0;
                    let (a, b) = (px[(s / 4) % 4], px[(s / 4 + 1) % 4]);
                    let p = a + (b - a) * (t * 4.0).fract();
                    let out = p + (p - centre_px).normalize() * 3.0;
                    seen(p + (centre_px - p) * 0.05) && seen(out)
                });
                if !px.iter().all(|&p| inside(p)) || !ring || !seen(centre_px) {
                    continue;
                }
                report.readable_markers += 1;
                if let Some(d) = found.iter().find(|d| d.id == m.id) {
                    report.readable_detected += 1;
                    corner_errors.extend(d.corners_px.iter().zip(&px).map(|(c, p)| (*c - *p).length()));
                }
            }
            if let Ok(p) = pose {
                report.cube_poses += 1;
                t_err.push((p.camera_from_cube.translation_mm - camera_from_cube.translation_mm).length());
                r_err.push(p.camera_from_cube.angle_to(&camera_from_cube).to_degrees());
            }
        }
    }
    let clutter = SynthOptions {
        scene: SceneKind::Pairs,
        count: clutter_frames,
        width: 640,
        height: 480,
        style: crate::train::sample::Style::Realistic,
        assets,
        seed: seed ^ 0xC1u64,
        ..opts
    };
    let false_ids: Vec<(usize, usize)> = (0..clutter_frames)
        .into_par_iter()
        .map(|index| {
            let rendered = render_frame(&clutter, index);
            let mut n = 0;
            for (_, view) in &rendered.views {
                let gray = image::DynamicImage::ImageRgb8(view.render.rgb.clone()).to_luma8();
                n += detect(&gray, &dict, None, &DetectorParams::default()).len();
            }
            (rendered.views.len(), n)
        })
        .collect();
    report.clutter_views = false_ids.iter().map(|v| v.0).sum();
    report.clutter_false_ids = false_ids.iter().map(|v| v.1).sum();
    report.corner_error_mean_px = corner_errors.iter().sum::<f64>() / corner_errors.len().max(1) as f64;
    report.corner_error_median_px = quantile(&mut corner_errors, 0.5);
    report.corner_error_p99_px = quantile(&mut corner_errors, 0.99);
    report.cube_translation_median_mm = quantile(&mut t_err, 0.5);
    report.cube_rotation_median_deg = quantile(&mut r_err, 0.5);
    report.cube_translation_p90_mm = quantile(&mut t_err, 0.9);
    report.cube_rotation_p90_deg = quantile(&mut r_err, 0.9);
    report.detect_p50_ms = quantile(&mut t_detect, 0.5);
    report.detect_and_cube_p50_ms = quantile(&mut t_both, 0.5);
    report
}
