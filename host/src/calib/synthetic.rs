//! Rendered calibration views with known truth: a cube or a flat board seen from varied
//! poses by a camera with known (distorted) intrinsics, and the benchmark that calibrates
//! from them and compares (`egograsp-host calib bench intrinsics`).

use std::sync::Arc;

use glam::{DMat3, DVec2, DVec3};
use image::RgbImage;
use rayon::prelude::*;

use super::intrinsics::{self, DistortionModel, IntrinsicsCalibration, IntrinsicsError, IntrinsicsOptions, ViewInput};
use super::pose::Rigid;
use super::target::{Board, Target};
use crate::aruco::ArucoCube;
use crate::camera::{Camera, Intrinsics};
use crate::markers::{DetectorParams, detect};
use crate::render::{Background, Label, Light, Primitive, Renderer, Scene, Shape, Surface};
use crate::rng::Rng;
use crate::synth::sequences::cube_primitive;

/// A physical target.
#[derive(Debug, Clone)]
pub enum TargetSpec {
    Cube(Arc<ArucoCube>),
    Board(Arc<Board>),
}

impl TargetSpec {
    pub fn target(&self) -> Target {
        match self {
            TargetSpec::Cube(c) => Target::from_cube(c),
            TargetSpec::Board(b) => Target::from_board(b),
        }
    }

    /// The target as a primitive in its own frame (the world of its renders).
    pub fn primitive(&self) -> Primitive {
        match self {
            TargetSpec::Cube(c) => cube_primitive(c, DMat3::IDENTITY, DVec3::ZERO),
            TargetSpec::Board(b) => {
                let size = b.size_mm();
                let margin = b.margin_mm();
                let thickness = 3.0;
                Primitive {
                    shape: Shape::Cuboid {
                        centre: DVec3::new(0.5 * size.x, 0.5 * size.y, 0.5 * thickness),
                        rotation: DMat3::IDENTITY,
                        half_mm: DVec3::new(0.5 * size.x + margin, 0.5 * size.y + margin, 0.5 * thickness),
                    },
                    surface: Surface::Board {
                        board: b.clone(),
                        rotation: DMat3::IDENTITY,
                        translation_mm: DVec3::ZERO,
                    },
                    label: Label::Cube,
                }
            }
        }
    }

    fn centre_mm(&self) -> DVec3 {
        match self {
            TargetSpec::Cube(c) => DVec3::splat(0.5 * c.edge_mm),
            TargetSpec::Board(b) => b.size_mm().extend(0.0) * 0.5,
        }
    }

    /// The largest extent (mm).
    fn extent_mm(&self) -> f64 {
        match self {
            TargetSpec::Cube(c) => c.edge_mm,
            TargetSpec::Board(b) => b.size_mm().max_element(),
        }
    }
}

/// A rotation whose third row (the camera's z axis in the target frame) is `forward`.
fn looking_along(forward: DVec3, roll: f64) -> DMat3 {
    let z = forward.normalize();
    let helper = if z.y.abs() < 0.9 { DVec3::Y } else { DVec3::X };
    let x0 = helper.cross(z).normalize();
    let y0 = z.cross(x0);
    let (s, c) = roll.sin_cos();
    let (x, y) = (x0 * c + y0 * s, y0 * c - x0 * s);
    // Rows x, y, z: camera_from_target.
    DMat3::from_cols(x, y, z).transpose()
}

/// `n` varied camera_from_target poses: the target's centre anywhere in the middle 76 % of
/// the image, filling a fifth to a half of its width, seen 15-50 degrees off its faces.
pub fn sample_poses(spec: &TargetSpec, k: &Intrinsics, n: usize, seed: u64) -> Vec<Rigid> {
    let mut rng = Rng::derive(seed, 0xCA1B);
    (0..n)
        .map(|_| {
            let forward = match spec {
                // Toward the cube from a direction that shows three faces.
                TargetSpec::Cube(_) => -DVec3::new(
                    rng.range(0.4, 1.0) * if rng.f64() < 0.5 { -1.0 } else { 1.0 },
                    rng.range(0.4, 1.0) * if rng.f64() < 0.5 { -1.0 } else { 1.0 },
                    rng.range(0.4, 1.0) * if rng.f64() < 0.5 { -1.0 } else { 1.0 },
                ),
                // Into the board (its z), tilted 15-50 degrees in a random direction.
                TargetSpec::Board(_) => {
                    let tilt = rng.range(15.0f64, 50.0).to_radians();
                    let azimuth = rng.range(0.0, std::f64::consts::TAU);
                    DVec3::new(tilt.sin() * azimuth.cos(), tilt.sin() * azimuth.sin(), tilt.cos())
                }
            };
            let rotation = looking_along(forward, rng.range(-0.5, 0.5));
            let share = rng.range(0.2, 0.5);
            let z = k.fx * spec.extent_mm() / (share * f64::from(k.width));
            let px = DVec2::new(rng.range(0.12, 0.88) * f64::from(k.width), rng.range(0.2, 0.8) * f64::from(k.height));
            let centre_camera = k.pixel_to_normalised(px).extend(1.0) * z;
            Rigid { rotation, translation_mm: centre_camera - rotation * spec.centre_mm() }
        })
        .collect()
}

/// Renders the target at `camera_from_target` through `k` (edges area-integrated as the rig's
/// views, σ `noise` grey levels of sensor noise, a procedural backdrop).
pub fn render_view(spec: &TargetSpec, k: &Intrinsics, camera_from_target: &Rigid, seed: u64, noise: f64) -> RgbImage {
    let mut rng = Rng::derive(seed, 0x7A26);
    let towards_scene = DVec3::new(rng.range(-0.4, 0.4), rng.range(0.1, 0.6), 1.0).normalize();
    let scene = Scene {
        primitives: vec![spec.primitive()],
        light: Light {
            direction: camera_from_target.rotation.transpose() * towards_scene,
            ambient: rng.range(0.3, 0.45) as f32,
            diffuse: rng.range(0.5, 0.7) as f32,
            rich: None,
        },
        background: Background::Procedural {
            seed: rng.next_u64() % 10_000,
            base: [rng.range(0.3, 0.7) as f32, rng.range(0.3, 0.7) as f32, rng.range(0.3, 0.7) as f32],
        },
    };
    let camera = Camera::new(*k, camera_from_target.rotation, camera_from_target.translation_mm);
    let renderer = Renderer::with_supersampling(camera, crate::synth::run::RIG_SUPERSAMPLING);
    let mut rgb = renderer.render(&scene).rgb;
    crate::synth::scene::degrade(&mut rgb, noise, false, &mut rng);
    rgb
}

/// The benchmark's camera for a `width x height` sensor: fx 0.703 w (900 px at 1280), a
/// slightly off-centre principal point, barrel distortion, tangential terms for `Full`.
pub fn bench_camera(width: u32, height: u32, model: DistortionModel) -> Intrinsics {
    let mut k = Intrinsics::from_fov(width, height, 1.0);
    let w = f64::from(width);
    k.fx = 0.703 * w;
    k.fy = k.fx * 1.002;
    k.cx += 0.0042 * w;
    k.cy -= 0.0028 * w;
    if model != DistortionModel::None {
        (k.k1, k.k2) = (-0.09, 0.02);
    }
    if model == DistortionModel::Full {
        (k.p1, k.p2) = (4e-4, -3e-4);
    }
    k
}

/// What `calib bench intrinsics` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct IntrinsicsBenchReport {
    pub target: String,
    pub views: usize,
    pub markers_detected: usize,
    pub truth: crate::calib::IntrinsicsFile,
    pub estimated: crate::calib::IntrinsicsFile,
    pub fx_error_pct: f64,
    pub fy_error_pct: f64,
    pub cx_error_px: f64,
    pub cy_error_px: f64,
    pub ray_error_mean_px: f64,
    pub ray_error_max_px: f64,
    pub undistortion_error_mean_px: f64,
    pub undistortion_error_max_px: f64,
    pub rms_px: f64,
    pub std_dev: [f64; 9],
    pub warnings: Vec<String>,
    pub detect_and_solve_secs: f64,
}

/// Renders `views` views of `spec` through `bench_camera`, detects, calibrates and compares;
/// the rendered views come back too (for `--write-views`).
pub fn intrinsics_benchmark(
    spec: &TargetSpec,
    name: &str,
    views: usize,
    seed: u64,
    width: u32,
    height: u32,
    model: DistortionModel,
) -> Result<(IntrinsicsBenchReport, IntrinsicsCalibration, Vec<RgbImage>), IntrinsicsError> {
    let truth = bench_camera(width, height, model);
    let poses = sample_poses(spec, &truth, views, seed);
    let images: Vec<RgbImage> = poses
        .par_iter()
        .enumerate()
        .map(|(i, pose)| render_view(spec, &truth, pose, seed.wrapping_add(i as u64 * 7919), 2.0))
        .collect();
    let target = spec.target();
    let t0 = std::time::Instant::now();
    let grays: Vec<(String, image::GrayImage)> = images
        .iter()
        .enumerate()
        .map(|(i, img)| (format!("view{i:02}"), image::DynamicImage::ImageRgb8(img.clone()).to_luma8()))
        .collect();
    let cal = intrinsics::calibrate_images(&grays, &target, &IntrinsicsOptions { model, ..Default::default() })?;
    let markers_detected = cal.views.iter().map(|v| v.markers).sum();
    let secs = t0.elapsed().as_secs_f64();
    let k = cal.intrinsics;
    let (ray_mean, ray_max) = intrinsics::ray_error_px(&k, &truth);
    let (und_mean, und_max) = intrinsics::undistortion_error_px(&k, &truth);
    let report = IntrinsicsBenchReport {
        target: name.to_string(),
        views,
        markers_detected,
        truth: crate::calib::IntrinsicsFile::from_intrinsics(&truth),
        estimated: crate::calib::IntrinsicsFile::from_intrinsics(&k),
        fx_error_pct: 100.0 * (k.fx / truth.fx - 1.0),
        fy_error_pct: 100.0 * (k.fy / truth.fy - 1.0),
        cx_error_px: k.cx - truth.cx,
        cy_error_px: k.cy - truth.cy,
        ray_error_mean_px: ray_mean,
        ray_error_max_px: ray_max,
        undistortion_error_mean_px: und_mean,
        undistortion_error_max_px: und_max,
        rms_px: cal.rms_px,
        std_dev: cal.std_dev,
        warnings: cal.warnings.clone(),
        detect_and_solve_secs: secs,
    };
    Ok((report, cal, images))
}

/// What `calib bench rig` measured: fixed-camera extrinsics against the truth with and
/// without bundle adjustment, and the moving camera per frame.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RigSessionReport {
    pub frames: usize,
    /// Frames in which each camera (ego, left, right) found the cube.
    pub frames_with_cube: [usize; 3],
    pub intrinsics: String,
    pub joint_translation_error_mm: f64,
    pub joint_rotation_error_deg: f64,
    pub bundle_translation_error_mm: f64,
    pub bundle_rotation_error_deg: f64,
    pub rms_before_bundle_px: f64,
    pub rms_after_bundle_px: f64,
    pub bundle_iterations: usize,
    pub ego_translation_median_mm: f64,
    pub ego_rotation_median_deg: f64,
    pub ego_translation_p90_mm: f64,
    pub solve_secs: f64,
    pub warnings: Vec<String>,
}

/// Renders a rig session (`synth --scene rig`, seed `seed`), detects the cube in every view and
/// solves the rig with `left` as the reference; intrinsics are the truth, or calibrated from
/// each camera's own views of the cube in the session when `self_calibrate`.
pub fn rig_session_benchmark(
    seed: u64,
    frames: usize,
    width: u32,
    height: u32,
    self_calibrate: bool,
) -> Result<RigSessionReport, String> {
    use super::rig::{RigCamera, RigFrameInput, RigOptions, solve_rig};
    use crate::synth::run::{SynthOptions, render_frame};
    use crate::synth::sequences;
    let cube = sequences::rig_cube();
    let dict = cube.dictionary.dictionary();
    let opts = SynthOptions::rig("unused".into(), seed, frames, width, height);
    // Detections per frame and camera (ego, left, right), and the truth.
    let rendered: Vec<(Vec<Vec<crate::markers::Detection>>, Vec<Camera>)> = (0..frames)
        .into_par_iter()
        .map(|i| {
            let out = render_frame(&opts, i);
            let dets = out
                .views
                .iter()
                .map(|(_, v)| {
                    let gray = image::DynamicImage::ImageRgb8(v.render.rgb.clone()).to_luma8();
                    detect(&gray, &dict, Some(&v.camera.intrinsics), &DetectorParams::default())
                })
                .collect();
            (dets, out.views.iter().map(|(_, v)| v.camera).collect())
        })
        .collect();
    let names = ["ego", "left", "right"];
    let mut cameras: Vec<RigCamera> = (0..3)
        .map(|c| RigCamera { name: names[c].into(), intrinsics: rendered[0].1[c].intrinsics, fixed: c != 0 })
        .collect();
    let mut warnings = Vec::new();
    if self_calibrate {
        let target = Target::from_cube(&cube);
        for (c, cam) in cameras.iter_mut().enumerate() {
            let views: Vec<ViewInput> = rendered
                .iter()
                .enumerate()
                .map(|(i, r)| ViewInput {
                    name: format!("{}/{i}", names[c]),
                    correspondences: target.correspondences(&r.0[c]),
                })
                .collect();
            let cal = intrinsics::calibrate(width, height, &target, &views, &IntrinsicsOptions::default())
                .map_err(|e| format!("camera {}: {e}", names[c]))?;
            warnings.extend(cal.warnings.iter().map(|w| format!("{}: {w}", names[c])));
            cam.intrinsics = cal.intrinsics;
        }
    }
    let inputs: Vec<RigFrameInput> = rendered
        .iter()
        .enumerate()
        .map(|(i, r)| RigFrameInput { index: i, detections: r.0.iter().cloned().map(Some).collect() })
        .collect();
    let t0 = std::time::Instant::now();
    let joint = solve_rig(&cameras, 1, &cube, &inputs, &RigOptions { bundle_adjust: false, ..Default::default() })
        .map_err(|e| e.to_string())?;
    let sol = solve_rig(&cameras, 1, &cube, &inputs, &RigOptions::default()).map_err(|e| e.to_string())?;
    let solve_secs = t0.elapsed().as_secs_f64();
    warnings.extend(sol.warnings.iter().cloned());
    let cw = |cam: &Camera| Rigid { rotation: cam.rotation(), translation_mm: cam.translation_mm() };
    let left = cw(&rendered[0].1[1]);
    let right_truth = cw(&rendered[0].1[2]).compose(&left.inverse());
    let err = |got: Option<Rigid>| -> (f64, f64) {
        got.map_or((f64::INFINITY, f64::INFINITY), |g| {
            ((g.translation_mm - right_truth.translation_mm).length(), g.angle_to(&right_truth).to_degrees())
        })
    };
    let (jt, jr) = err(joint.fixed[2]);
    let (bt, br) = err(sol.fixed[2]);
    let (mut ego_t, mut ego_r) = (Vec::new(), Vec::new());
    for (f, frame) in sol.frames.iter().enumerate() {
        let Some(got) = frame.views[0].as_ref().and_then(|v| v.camera_from_reference) else { continue };
        let truth = cw(&rendered[f].1[0]).compose(&left.inverse());
        ego_t.push((got.translation_mm - truth.translation_mm).length());
        ego_r.push(got.angle_to(&truth).to_degrees());
    }
    let q = |v: &mut Vec<f64>, p: f64| -> f64 {
        v.sort_by(f64::total_cmp);
        v.get(((v.len().max(1) - 1) as f64 * p).round() as usize).copied().unwrap_or(f64::NAN)
    };
    let frames_with_cube: [usize; 3] = std::array::from_fn(|c| {
        sol.frames.iter().filter(|f| f.views[c].as_ref().is_some_and(|v| v.cube.is_ok())).count()
    });
    Ok(RigSessionReport {
        frames,
        frames_with_cube,
        intrinsics: if self_calibrate { "calibrated from the session's own views".into() } else { "truth".into() },
        joint_translation_error_mm: jt,
        joint_rotation_error_deg: jr,
        bundle_translation_error_mm: bt,
        bundle_rotation_error_deg: br,
        rms_before_bundle_px: sol.bundle.rms_before_px,
        rms_after_bundle_px: sol.bundle.rms_after_px,
        bundle_iterations: sol.bundle.iterations,
        ego_translation_median_mm: q(&mut ego_t.clone(), 0.5),
        ego_rotation_median_deg: q(&mut ego_r, 0.5),
        ego_translation_p90_mm: q(&mut ego_t, 0.9),
        solve_secs,
        warnings,
    })
}
