//! The annotation commands: `annotate fit` (a session's frames from keypoint files and
//! rig.json), `annotate synth-keypoints` (keypoint files from a synthetic session's truth),
//! and the benchmarks.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Subcommand;
use egograsp::skeleton::NUM_JOINTS;
use egograsp_host::annotate::bench::{FitBenchOptions, fit_benchmark};
use egograsp_host::annotate::fit::Kernel;
use egograsp_host::annotate::fit::{FitOptions, FitView, fit_frame};
use egograsp_host::calib::rig::{RigFile, from_record};
use egograsp_host::camera::Camera;
use glam::DVec2;
use serde::{Deserialize, Serialize};

/// `annotate rounds --precision`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum RoundsPrecision {
    Int8,
    F32,
}

#[derive(Subcommand)]
pub enum AnnotateCommand {
    /// Fit the hand model to every frame of a rig session: cameras from rig.json (`calib rig`),
    /// 2-D keypoints from KEYPOINTS/NNNNNN_CAMERA.json; writes OUT/annotations/NNNNNN.json,
    /// queues frames over --max-error-px in OUT/relabel.json. A rerun skips frames already
    /// annotated.
    Fit {
        #[arg(long)]
        rig: PathBuf,
        #[arg(long)]
        keypoints: PathBuf,
        /// The person's bone scales (gamma.json); the base hand without it.
        #[arg(long)]
        gamma: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// The session folder (frames/NNNNNN.json naming each view's image): with it, every
        /// frame queued for relabelling gets OUT/relabel/NNNNNN_CAMERA.png overlays.
        #[arg(long)]
        session: Option<PathBuf>,
        /// Frames whose median reprojection error is over this go to the relabel queue.
        #[arg(long, default_value_t = 6.0)]
        max_error_px: f64,
        /// Do not start a frame from the previous frame's fit.
        #[arg(long)]
        no_warm_start: bool,
    },
    /// Keypoint files (NNNNNN_CAMERA.json) from a keypoint model run on every view of a
    /// session, with the device's own code (`egograsp::pipeline::detect_still`: the hand
    /// searched over the device's windows, then refined on the best one).
    Keypoints {
        session: PathBuf,
        #[arg(long, default_value = "models/edge-int8.onnx")]
        model: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Left hands (the crops are mirrored into the model's right-hand frame).
        #[arg(long)]
        left: bool,
        /// Only the first N frames (a quick look before a long run).
        #[arg(long)]
        limit: Option<usize>,
        /// Only these cameras (default: all).
        #[arg(long, value_delimiter = ',')]
        cameras: Vec<String>,
        /// The session's rig.json: the head-worn camera's view is searched in full, the others
        /// along its ray through the hand (faster, and not fooled by clutter elsewhere).
        #[arg(long)]
        rig: Option<PathBuf>,
    },
    /// A person's bone scales γ from a spread-hand session (all fingers apart, several
    /// frames, keypoint files of every view): fitted jointly over the frames, written as
    /// gamma.json for `annotate fit --gamma` and reused for every session of that person.
    Gamma {
        #[arg(long)]
        rig: PathBuf,
        #[arg(long)]
        keypoints: PathBuf,
        #[arg(long, default_value = "person")]
        person: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// An Ego-Siam training set from a fit (`annotate fit --out FIT`): every view of every
    /// frame outside the relabel queue, labelled with the fitted joints reprojected (2-D) and
    /// in its camera's frame (3-D). A captured session's pairs (`capture pairs`) become pairs:
    /// the with-object image carries the labels fitted on the no-object set.
    Dataset {
        session: PathBuf,
        #[arg(long)]
        rig: PathBuf,
        #[arg(long)]
        fit: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// The bootstrap rounds: keypoints from MODEL on every view, the hand-model fit, the fitted
    /// joints reprojected into every view as an Ego-Siam training set, fine-tuning on it
    /// (`train --data egosiam:`), export, and again with the new model. Writes
    /// OUT/round-R/{keypoints,fit,dataset,train,model-*.onnx} and OUT/rounds.json with the
    /// detector's error per round (against the truth of a synthetic session). Resumes.
    Rounds {
        session: PathBuf,
        #[arg(long)]
        rig: PathBuf,
        #[arg(long, default_value = "models/edge-int8.onnx")]
        model: PathBuf,
        /// The f32 ONNX to fine-tune from in round 0 (default: MODEL's -f32 sibling).
        #[arg(long)]
        init: Option<PathBuf>,
        /// Run MODEL and each round's exported model in this form (MODEL's -int8 / -f32
        /// sibling, then round-R/model-int8.onnx or model-f32.onnx). f32 is the fast one on
        /// x86 CPUs without VNNI, where tract's int8 kernels run 5-50x slower; int8 measures
        /// what a board runs.
        #[arg(long, value_enum, default_value = "int8")]
        precision: RoundsPrecision,
        /// Round 0 fits these keypoint files (NNNNNN_CAMERA.json) instead of MODEL's (which is
        /// still run and measured).
        #[arg(long)]
        keypoints: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Fine-tuning rounds; the detector is measured after each and before the first.
        #[arg(long, default_value_t = 2)]
        rounds: usize,
        /// Training steps per round.
        #[arg(long, default_value_t = 200)]
        steps: usize,
        #[arg(long, default_value_t = 3e-4)]
        lr: f64,
        #[arg(long, default_value = "edge")]
        config: String,
        #[arg(long, default_value_t = 8)]
        pairs_per_step: usize,
        #[arg(long, default_value_t = 2)]
        workers: usize,
        #[arg(long, default_value_t = 6.0)]
        max_error_px: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Left hands (mirrored crops).
        #[arg(long)]
        left: bool,
        /// Background photographs for the augmentation's occluders and colour (no keying:
        /// captures have no masks).
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Keypoint files (NNNNNN_CAMERA.json) from a synthetic session's ground truth, as a
    /// detector would give them: σ noise, a share of outliers, missing out of view.
    SynthKeypoints {
        session: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 2.0)]
        noise_px: f64,
        #[arg(long, default_value_t = 0.15)]
        outliers: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// The hand-model fitter on rendered rig frames (three calibrated views, simulated
    /// keypoints with σ noise and outliers): 3-D joint error against the truth, joint limits,
    /// time per frame on one thread.
    Bench {
        #[arg(long, default_value_t = 200)]
        frames: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 2.0)]
        noise_px: f64,
        #[arg(long, default_value_t = 0.15)]
        outliers: f64,
        /// Fit the with-object views instead of the no-object ones.
        #[arg(long)]
        with_object: bool,
        #[arg(long, value_enum, default_value = "huber")]
        kernel: Kernel,
        /// Start each frame from the previous frame's fit.
        #[arg(long)]
        warm_start: bool,
        #[arg(long)]
        json: bool,
    },
    /// Pair QA on rendered pairs: the stillness score of still pairs and of pairs whose hand
    /// moved between the two sets, and how many the threshold accepts.
    BenchPairs {
        #[arg(long, default_value_t = 200)]
        pairs: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 256)]
        size: u32,
        #[arg(long, default_value_t = 5.0)]
        moved_mm: f64,
        /// On a green screen, with the masks keyed from the images as `capture pairs` has
        /// them, instead of the renderer's masks.
        #[arg(long)]
        keyed: bool,
    },
    /// γ (a person's bone scales) from a rendered spread-hand capture of a hand with known
    /// scales, against the truth.
    BenchGamma {
        #[arg(long, default_value_t = 10)]
        frames: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The true scales, thumb first.
        #[arg(long, value_delimiter = ',', default_value = "1.06,0.93,1.04,0.97,1.09")]
        gamma: Vec<f64>,
    },
}

/// A keypoint file: one view's 21 keypoints (null where missing) and confidences.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeypointFile {
    pub keypoints_px: Vec<Option<[f64; 2]>>,
    #[serde(default)]
    pub confidence: Option<Vec<f64>>,
    /// Whether each keypoint lies inside the view's hand mask (all inside when absent).
    #[serde(default)]
    pub in_mask: Option<Vec<bool>>,
}

/// One frame's annotation (OUT/annotations/NNNNNN.json), in the rig's reference frame.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Annotation {
    pub index: usize,
    pub theta: Vec<f64>,
    pub gamma: Vec<f64>,
    /// Axis-angle (rad) and translation (mm): hand frame to the reference camera's frame.
    pub phi: Vec<f64>,
    pub joints_3d_mm: Vec<[f64; 3]>,
    /// The fitted joints reprojected into every view: the 2-D labels.
    pub joints_2d_px: BTreeMap<String, Vec<[f64; 2]>>,
    pub median_error_px: f64,
    pub keypoints: usize,
    pub inliers: usize,
}

pub(crate) fn read_keypoints(path: &Path) -> Result<Option<KeypointFile>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("{}: cannot read", path.display())),
    };
    let k: KeypointFile =
        serde_json::from_str(&text).with_context(|| format!("{}: not a keypoint file", path.display()))?;
    if k.keypoints_px.len() != NUM_JOINTS {
        anyhow::bail!(
            "{}: field `keypoints_px`: {} entries, {NUM_JOINTS} expected",
            path.display(),
            k.keypoints_px.len()
        );
    }
    if k.confidence.as_ref().is_some_and(|c| c.len() != NUM_JOINTS) {
        anyhow::bail!("{}: field `confidence`: {NUM_JOINTS} values expected", path.display());
    }
    if k.in_mask.as_ref().is_some_and(|c| c.len() != NUM_JOINTS) {
        anyhow::bail!("{}: field `in_mask`: {NUM_JOINTS} values expected", path.display());
    }
    Ok(Some(k))
}

/// The fitter's views of one rig frame: every camera with a pose in that frame and a
/// keypoint file (a missing file is a missing view), with their names.
fn frame_views(
    frame: &egograsp_host::calib::rig::RigFileFrame,
    intrinsics: &BTreeMap<String, egograsp_host::camera::Intrinsics>,
    keypoints: &Path,
) -> Result<(Vec<FitView>, Vec<String>)> {
    let mut views = Vec::new();
    let mut names = Vec::new();
    for (name, view) in &frame.views {
        let Some(cam_from_ref) = view.camera_from_reference.as_ref().map(from_record) else { continue };
        let Some(k) = intrinsics.get(name) else { continue };
        let kp_path = keypoints.join(format!("{:06}_{name}.json", frame.index));
        let Some(kp) = read_keypoints(&kp_path)? else { continue };
        let camera = Camera::new(*k, cam_from_ref.rotation, cam_from_ref.translation_mm);
        let keypoints_px: [DVec2; NUM_JOINTS] =
            std::array::from_fn(|j| kp.keypoints_px[j].map_or(DVec2::splat(f64::NAN), |p| DVec2::new(p[0], p[1])));
        let confidence: [f64; NUM_JOINTS] = std::array::from_fn(|j| {
            let c = kp.confidence.as_ref().map_or(1.0, |c| c[j]);
            if c.is_finite() { c } else { 0.0 }
        });
        let in_mask: [bool; NUM_JOINTS] = std::array::from_fn(|j| kp.in_mask.as_ref().is_none_or(|m| m[j]));
        views.push(FitView { camera, keypoints_px, confidence, in_mask });
        names.push(name.clone());
    }
    Ok((views, names))
}

/// rig.json and every camera's intrinsics, named in errors.
pub(crate) fn rig_and_intrinsics(
    rig_path: &Path,
) -> Result<(RigFile, BTreeMap<String, egograsp_host::camera::Intrinsics>)> {
    let text = std::fs::read_to_string(rig_path).with_context(|| format!("{}: cannot read", rig_path.display()))?;
    let rig: RigFile =
        serde_json::from_str(&text).with_context(|| format!("{}: not a rig file", rig_path.display()))?;
    let mut intrinsics = BTreeMap::new();
    for (name, cam) in &rig.cameras {
        let k = cam.intrinsics.to_intrinsics(rig_path).with_context(|| format!("camera `{name}`"))?;
        intrinsics.insert(name.clone(), k);
    }
    Ok((rig, intrinsics))
}

/// A person's γ from a spread-hand session (keypoint files of every view), written as
/// `PersonHand` for `annotate fit --gamma`.
fn fit_person_gamma(rig_path: &Path, keypoints: &Path, person: &str, out: &Path) -> Result<String> {
    let (rig, intrinsics) = rig_and_intrinsics(rig_path)?;
    let mut frames = Vec::new();
    for frame in &rig.frames {
        let (views, _) = frame_views(frame, &intrinsics, keypoints)?;
        if views.len() >= 2 {
            frames.push(views);
        }
    }
    if frames.is_empty() {
        anyhow::bail!("{}: no frame has keypoints in two calibrated views", keypoints.display());
    }
    let geometry = egograsp_host::hand::HandGeometry::default();
    let (gamma, poses, median) =
        egograsp_host::annotate::gamma::fit_gamma(&geometry, &frames, [1.0; 5], &FitOptions::default(), 4)
            .with_context(|| format!("γ from {}", keypoints.display()))?;
    let hand = egograsp_host::annotate::gamma::PersonHand {
        person: person.to_string(),
        gamma,
        frames: poses.len(),
        median_error_px: median,
    };
    crate::calib_cli::write_file(out, &serde_json::to_string_pretty(&hand)?)?;
    Ok(format!(
        "{}: γ {:?} from {} frames, median reprojection {median:.2} px",
        out.display(),
        gamma.map(|g| (g * 1e4).round() / 1e4),
        poses.len()
    ))
}

pub(crate) fn fit_session(
    rig_path: &Path,
    keypoints: &Path,
    gamma_path: Option<&Path>,
    out: &Path,
    session: Option<&Path>,
    max_error_px: f64,
    warm_start: bool,
) -> Result<String> {
    let (rig, intrinsics) = rig_and_intrinsics(rig_path)?;
    let gamma = match gamma_path {
        Some(p) => {
            let t = std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?;
            let h: egograsp_host::annotate::gamma::PersonHand =
                serde_json::from_str(&t).with_context(|| format!("{}: not a gamma file", p.display()))?;
            h.gamma
        }
        None => [1.0; 5],
    };
    let dir = out.join("annotations");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let geometry = egograsp_host::hand::HandGeometry::default();
    let opts = FitOptions::default();
    let (mut done, mut skipped, mut failed) = (0usize, 0usize, 0usize);
    let mut relabel: Vec<serde_json::Value> = Vec::new();
    let mut previous = None;
    for frame in &rig.frames {
        let path = dir.join(format!("{:06}.json", frame.index));
        if path.exists() {
            // Resume: a frame annotated by an earlier run is kept as it is.
            skipped += 1;
            previous = None;
            continue;
        }
        let (views, names) = frame_views(frame, &intrinsics, keypoints)?;
        match fit_frame(&geometry, gamma, &views, if warm_start { previous.as_ref() } else { None }, &opts) {
            Ok(fit) => {
                let joints_2d_px = views
                    .iter()
                    .zip(&names)
                    .map(|(v, n)| {
                        let px = fit
                            .joints_mm
                            .iter()
                            .map(|j| v.camera.project(*j).map_or([f64::NAN; 2], |p| [p.x, p.y]))
                            .map(|p| if p[0].is_finite() && p[1].is_finite() { p } else { [-1.0, -1.0] })
                            .collect();
                        (n.clone(), px)
                    })
                    .collect();
                let a = Annotation {
                    index: frame.index,
                    theta: fit.params.theta.to_vec(),
                    gamma: gamma.to_vec(),
                    phi: fit.params.phi.to_vec(),
                    joints_3d_mm: fit.joints_mm.iter().map(|j| j.to_array()).collect(),
                    joints_2d_px,
                    median_error_px: fit.median_error_px,
                    keypoints: fit.keypoints,
                    inliers: fit.inliers,
                };
                if fit.median_error_px.is_nan() || fit.median_error_px > max_error_px {
                    let mut overlays = Vec::new();
                    if let Some(session) = session {
                        overlays = write_overlays(session, out, frame.index, &views, &names, &fit.joints_mm)?;
                    }
                    relabel.push(serde_json::json!({
                        "index": frame.index,
                        "median_error_px": fit.median_error_px,
                        "overlays": overlays,
                    }));
                }
                crate::calib_cli::write_file(&path, &serde_json::to_string_pretty(&a)?)?;
                done += 1;
                previous = Some(fit.params);
            }
            Err(e) => {
                relabel.push(serde_json::json!({"index": frame.index, "error": e.to_string()}));
                failed += 1;
                previous = None;
            }
        }
    }
    // The queue of this run, merged with an earlier run's for the frames it skipped.
    let queue_path = out.join("relabel.json");
    let mut queue: Vec<serde_json::Value> =
        std::fs::read_to_string(&queue_path).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default();
    queue.retain(|q| !relabel.iter().any(|r| r["index"] == q["index"]));
    queue.extend(relabel);
    queue.sort_by_key(|q| q["index"].as_u64());
    crate::calib_cli::write_file(&queue_path, &serde_json::to_string_pretty(&queue)?)?;
    Ok(format!(
        "{} frames: {done} annotated, {skipped} already annotated (kept), {failed} failed; {} in the relabel queue ({})",
        rig.frames.len(),
        queue.len(),
        queue_path.display()
    ))
}

/// Overlays of one queued frame's views (OUT/relabel/NNNNNN_CAMERA.png); the session's frame
/// file names the images. Returns the paths written.
fn write_overlays(
    session: &Path,
    out: &Path,
    index: usize,
    views: &[FitView],
    names: &[String],
    joints_mm: &[glam::DVec3; NUM_JOINTS],
) -> Result<Vec<String>> {
    let frame_path = session.join(format!("frames/{index:06}.json"));
    let text =
        std::fs::read_to_string(&frame_path).with_context(|| format!("{}: cannot read", frame_path.display()))?;
    let frame: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", frame_path.display()))?;
    let dir = out.join("relabel");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let mut written = Vec::new();
    for (view, name) in views.iter().zip(names) {
        let Some(rgb) = frame["views"][name]["rgb"].as_str() else { continue };
        let img_path = session.join(rgb);
        let mut img = match image::open(&img_path) {
            Ok(i) => i.to_rgb8(),
            Err(e) => {
                log::warn!("{}: no overlay: {e}", img_path.display());
                continue;
            }
        };
        let fitted: [DVec2; NUM_JOINTS] =
            std::array::from_fn(|j| view.camera.project(joints_mm[j]).unwrap_or(DVec2::splat(f64::NAN)));
        egograsp_host::annotate::overlay::draw_fit(
            &mut img,
            &view.keypoints_px,
            &fitted,
            &format!("{index:06} {name}"),
        );
        let p = dir.join(format!("{index:06}_{name}.png"));
        img.save(&p).with_context(|| format!("{}: cannot write", p.display()))?;
        written.push(p.display().to_string());
    }
    Ok(written)
}

/// Keypoint files from a synthetic session's ground truth (frames/*.json `joints_2d_px` and
/// `visibility` per view).
fn synth_keypoints(session: &Path, out: &Path, noise: f64, outliers: f64, seed: u64) -> Result<()> {
    let ds = egograsp_host::dataset::egosiam::read(session)?;
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let mut written = 0;
    for frame in &ds.frames {
        let mut rng = egograsp_host::rng::Rng::derive(seed, frame.index as u64);
        for (name, view) in &frame.views {
            use egograsp_host::synth::scene::Visibility;
            let (w, h) = (f64::from(view.camera.intrinsics.width), f64::from(view.camera.intrinsics.height));
            let mut kp = Vec::with_capacity(NUM_JOINTS);
            let mut conf = Vec::with_capacity(NUM_JOINTS);
            let mut mask = Vec::with_capacity(NUM_JOINTS);
            for j in 0..NUM_JOINTS {
                let t = DVec2::new(view.joints_2d_px[j][0], view.joints_2d_px[j][1]);
                let vis = view.visibility[j];
                if vis == Visibility::OutOfView || !t.is_finite() || t.x < 0.0 || t.y < 0.0 || t.x > w || t.y > h {
                    kp.push(None);
                    conf.push(0.0);
                    mask.push(false);
                    continue;
                }
                let hidden = vis == Visibility::OccludedByObject;
                let (p, c) = egograsp_host::annotate::bench::simulated_keypoint(t, hidden, noise, outliers, &mut rng);
                kp.push(Some([p.x, p.y]));
                conf.push(c);
                mask.push(!hidden);
            }
            let file = KeypointFile { keypoints_px: kp, confidence: Some(conf), in_mask: Some(mask) };
            crate::calib_cli::write_file(
                &out.join(format!("{:06}_{name}.json", frame.index)),
                &serde_json::to_string(&file)?,
            )?;
            written += 1;
        }
    }
    println!("{}: {written} keypoint files", out.display());
    Ok(())
}

/// The hand in a still view of any camera: the device's windows are sized for the head-worn
/// camera, where the hand is large; a rig's external cameras see it at a tenth of the frame.
/// So every square of 0.6, 0.35 and 0.22 of the short side, at half-side strides, is tried
/// besides the device's own windows (`detect_still`); the most confident is refined twice
/// around its keypoints.
fn search_hand(
    est: &mut egograsp::estimate::KeypointEstimator,
    view: egograsp::preprocess::RgbView<'_>,
    mirror: bool,
    scratch: &mut egograsp::estimate::HandEstimate,
    out: &mut egograsp::estimate::HandEstimate,
) -> Result<()> {
    use egograsp::pipeline::Square;
    let mut best_c = egograsp::pipeline::detect_still(est, view, mirror, scratch, out)?;
    let mut best = *out;
    let (w, h) = (view.width as f32, view.height as f32);
    let short = w.min(h);
    let size = est.input_size();
    for scale in [0.6f32, 0.35, 0.22] {
        let side = short * scale;
        let step = 0.5 * side;
        let mut cy = 0.5 * side;
        while cy <= h - 0.5 * side + 1.0 {
            let mut cx = 0.5 * side;
            while cx <= w - 0.5 * side + 1.0 {
                est.estimate(view, &Square { cx, cy, side }.crop(size, mirror), scratch)?;
                let c = scratch.mean_confidence();
                if c > best_c {
                    best_c = c;
                    best = *scratch;
                }
                cx += step;
            }
            cy += step;
        }
    }
    refine(est, view, mirror, best, best_c, scratch, out)
}

pub(crate) fn model_keypoints(
    session: &Path,
    model: &Path,
    out: &Path,
    left: bool,
    limit: usize,
    cameras: &[String],
    rig: Option<&Path>,
) -> Result<String> {
    use egograsp::estimate::{HandEstimate, KeypointEstimator};
    use egograsp::model::LoadedModel;
    let mut est = KeypointEstimator::new(LoadedModel::load(model)?)?;
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let (mut scratch, mut found) = (HandEstimate::default(), HandEstimate::default());
    let (mut written, mut skipped, mut guided) = (0usize, 0usize, 0usize);
    let t0 = std::time::Instant::now();
    let geometry = rig.map(RigCameras::read).transpose()?;
    for (index, views) in crate::calib_cli::read_session(session)?.into_iter().take(limit) {
        // The anchor (the head-worn camera, where the hand is large) first: the other views
        // are then searched along its ray through the hand.
        let mut order: Vec<(&String, &PathBuf)> = views.iter().collect();
        let anchor_name = geometry.as_ref().map(|g| g.anchor.clone());
        order.sort_by_key(|(n, _)| Some((*n).clone()) != anchor_name);
        let mut anchor: Option<(Camera, HandEstimate)> = None;
        for (name, path) in order {
            if !cameras.is_empty() && !cameras.contains(name) {
                continue;
            }
            // An unreadable image is counted and skipped: its view is then missing.
            let rgb = match image::open(path) {
                Ok(i) => i.to_rgb8(),
                Err(e) => {
                    log::warn!("{}: skipped: {e}", path.display());
                    skipped += 1;
                    continue;
                }
            };
            let (w, h) = rgb.dimensions();
            let view = egograsp::preprocess::RgbView { data: rgb.as_raw(), width: w as usize, height: h as usize };
            let camera = geometry.as_ref().and_then(|g| g.camera(index, name));
            match (&anchor, camera) {
                (Some((anchor_cam, anchor_est)), Some(cam)) if Some(name) != anchor_name.as_ref() => {
                    guided_search(&mut est, view, left, anchor_cam, anchor_est, &cam, &mut scratch, &mut found)?;
                    guided += 1;
                }
                _ => search_hand(&mut est, view, left, &mut scratch, &mut found)?,
            }
            if Some(name) == anchor_name.as_ref()
                && let Some(cam) = camera
                && found.mean_confidence() >= GUIDE_MIN_CONFIDENCE
            {
                anchor = Some((cam, found));
            }
            let file = KeypointFile {
                keypoints_px: found
                    .keypoints
                    .iter()
                    .map(|k| Some([f64::from(k.xy_px[0]), f64::from(k.xy_px[1])]))
                    .collect(),
                confidence: Some(found.keypoints.iter().map(|k| f64::from(k.confidence).clamp(0.0, 1.0)).collect()),
                in_mask: None,
            };
            crate::calib_cli::write_file(&out.join(format!("{index:06}_{name}.json")), &serde_json::to_string(&file)?)?;
            written += 1;
        }
    }
    Ok(format!(
        "{}: {written} keypoint files from {} ({guided} searched along the head-worn camera's ray; {skipped} images unreadable), {:.1} s",
        out.display(),
        model.display(),
        t0.elapsed().as_secs_f64()
    ))
}

/// The anchor view's hand must be at least this confident to guide the other views' search.
const GUIDE_MIN_CONFIDENCE: f32 = 0.2;

/// Each frame's cameras from rig.json (the reference camera's frame as the world), and the
/// anchor: the moving (head-worn) camera, else the reference.
struct RigCameras {
    anchor: String,
    cameras: BTreeMap<usize, BTreeMap<String, Camera>>,
}

impl RigCameras {
    fn read(path: &Path) -> Result<RigCameras> {
        let (rig, intrinsics) = rig_and_intrinsics(path)?;
        let anchor =
            rig.cameras.iter().find(|(_, c)| !c.fixed).map(|(n, _)| n.clone()).unwrap_or(rig.reference.clone());
        let cameras = rig
            .frames
            .iter()
            .map(|f| {
                let cams = f
                    .views
                    .iter()
                    .filter_map(|(n, v)| {
                        let r = from_record(v.camera_from_reference.as_ref()?);
                        Some((n.clone(), Camera::new(*intrinsics.get(n)?, r.rotation, r.translation_mm)))
                    })
                    .collect();
                (f.index, cams)
            })
            .collect();
        Ok(RigCameras { anchor, cameras })
    }

    fn camera(&self, index: usize, name: &str) -> Option<Camera> {
        self.cameras.get(&index)?.get(name).copied()
    }
}

/// Refines the most confident hand of a search twice around its own keypoints, keeping a
/// refinement that is at least 0.8 as confident, and writes the result to `out`.
fn refine(
    est: &mut egograsp::estimate::KeypointEstimator,
    view: egograsp::preprocess::RgbView<'_>,
    mirror: bool,
    mut best: egograsp::estimate::HandEstimate,
    mut best_c: f32,
    scratch: &mut egograsp::estimate::HandEstimate,
    out: &mut egograsp::estimate::HandEstimate,
) -> Result<()> {
    let size = est.input_size();
    for _ in 0..2 {
        let roi = egograsp::pipeline::Square::around(&best, size as f32 * 0.5);
        est.estimate(view, &roi.crop(size, mirror), scratch)?;
        if scratch.mean_confidence() >= 0.8 * best_c {
            best = *scratch;
            best_c = best_c.max(scratch.mean_confidence());
        }
    }
    *out = best;
    Ok(())
}

/// The hand in a view of a calibrated rig, searched along the anchor view's ray through the
/// hand's centre: at each depth from 150 to 1200 mm the point projects into this view, where
/// a hand (230 mm with the crop margin) spans `fx · 230 / z` pixels; squares of 0.75, 1 and
/// 1.35 of that are tried wherever the projection has moved a fifth of a side, the most
/// confident is refined twice around its keypoints. A few dozen crops instead of the full
/// search's hundreds, and none where the hand cannot be.
#[allow(clippy::too_many_arguments)]
fn guided_search(
    est: &mut egograsp::estimate::KeypointEstimator,
    view: egograsp::preprocess::RgbView<'_>,
    mirror: bool,
    anchor_cam: &Camera,
    anchor_est: &egograsp::estimate::HandEstimate,
    cam: &Camera,
    scratch: &mut egograsp::estimate::HandEstimate,
    out: &mut egograsp::estimate::HandEstimate,
) -> Result<()> {
    use egograsp::pipeline::Square;
    let n = anchor_est.keypoints.len().max(1) as f64;
    let centre = anchor_est
        .keypoints
        .iter()
        .fold(DVec2::ZERO, |a, k| a + DVec2::new(f64::from(k.xy_px[0]), f64::from(k.xy_px[1])))
        / n;
    let ray = anchor_cam.ray_camera(centre);
    let (r, t) = (anchor_cam.rotation(), anchor_cam.translation_mm());
    let (w, h) = (view.width as f64, view.height as f64);
    let size = est.input_size();
    let mut best_c = f32::MIN;
    let mut best = egograsp::estimate::HandEstimate::default();
    let mut last: Option<(DVec2, f64)> = None;
    let mut depth = 150.0;
    while depth <= 1200.0 {
        let world = r.transpose() * (ray * depth - t);
        depth *= 1.04;
        let p = cam.to_camera(world);
        if p.z < 50.0 {
            continue;
        }
        let Some(px) = cam.project_camera(p) else { continue };
        let side = (cam.intrinsics.fx * 230.0 / p.z).clamp(32.0, w.min(h));
        if px.x < -0.5 * side || px.y < -0.5 * side || px.x > w + 0.5 * side || px.y > h + 0.5 * side {
            continue;
        }
        if last.is_some_and(|(q, s)| (q - px).length() < 0.2 * s && (side / s - 1.0).abs() < 0.15) {
            continue;
        }
        last = Some((px, side));
        for scale in [0.75, 1.0, 1.35] {
            let sq = Square { cx: px.x as f32, cy: px.y as f32, side: (side * scale) as f32 };
            est.estimate(view, &sq.crop(size, mirror), scratch)?;
            if scratch.mean_confidence() > best_c {
                best_c = scratch.mean_confidence();
                best = *scratch;
            }
        }
    }
    if best_c == f32::MIN {
        // The ray never reaches this view: search it all.
        return search_hand(est, view, mirror, scratch, out);
    }
    refine(est, view, mirror, best, best_c, scratch, out)
}

pub fn annotate(command: AnnotateCommand) -> Result<()> {
    match command {
        AnnotateCommand::Gamma { rig, keypoints, person, out } => {
            println!("{}", fit_person_gamma(&rig, &keypoints, &person, &out)?);
        }
        AnnotateCommand::Dataset { session, rig, fit, out } => {
            let views = crate::annotate_rounds::write_annotated_dataset(&session, &rig, &fit, &out)?;
            println!("{}: {views} labelled views", out.display());
        }
        AnnotateCommand::Rounds {
            session,
            rig,
            model,
            init,
            precision,
            keypoints,
            out,
            rounds,
            steps,
            lr,
            config,
            pairs_per_step,
            workers,
            max_error_px,
            seed,
            left,
            backgrounds,
            json,
        } => {
            let o = crate::annotate_rounds::RoundsOptions {
                session,
                rig,
                model,
                keypoints,
                init,
                precision: match precision {
                    RoundsPrecision::Int8 => egograsp::contract::Precision::Int8,
                    RoundsPrecision::F32 => egograsp::contract::Precision::F32,
                },
                out,
                rounds,
                steps,
                learning_rate: lr,
                config,
                workers,
                pairs_per_step,
                max_error_px,
                seed,
                left,
                backgrounds,
            };
            let reports = crate::annotate_rounds::run_rounds(&o)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&reports)?);
            } else {
                println!(
                    "{:<6} {:>12} {:>12} {:>30} {:>13} {:>10} {:>7} {:>10} {:>8}",
                    "round",
                    "detector px",
                    "within 10px",
                    "per camera px",
                    "fitted kp px",
                    "annotated",
                    "queued",
                    "reproj px",
                    "3-D mm"
                );
                for r in &reports {
                    let d = r.detector.as_ref();
                    let per = d.map_or("-".into(), |d| {
                        d.per_camera_median_px.iter().map(|(k, v)| format!("{k} {v:.1}")).collect::<Vec<_>>().join(", ")
                    });
                    println!(
                        "{:<6} {:>12} {:>12} {:>30} {:>13} {:>10} {:>7} {:>10.1} {:>8}",
                        r.round,
                        d.map_or("-".into(), |d| format!("{:.1}", d.median_px)),
                        d.map_or("-".into(), |d| format!("{:.0} %", 100.0 * d.within_10px)),
                        per,
                        r.fitted_keypoints.as_ref().map_or("-".into(), |d| format!("{:.1}", d.median_px)),
                        r.annotated,
                        r.queued,
                        r.median_reprojection_px,
                        r.fit_median_mm.map_or("-".into(), |m| format!("{m:.1}"))
                    );
                }
            }
        }
        AnnotateCommand::Keypoints { session, model, out, left, limit, cameras, rig } => {
            let summary =
                model_keypoints(&session, &model, &out, left, limit.unwrap_or(usize::MAX), &cameras, rig.as_deref())?;
            println!("{summary}");
        }
        AnnotateCommand::Fit { rig, keypoints, gamma, out, session, max_error_px, no_warm_start } => {
            let summary = fit_session(
                &rig,
                &keypoints,
                gamma.as_deref(),
                &out,
                session.as_deref(),
                max_error_px,
                !no_warm_start,
            )?;
            println!("{summary}");
        }
        AnnotateCommand::SynthKeypoints { session, out, noise_px, outliers, seed } => {
            synth_keypoints(&session, &out, noise_px, outliers, seed)?;
        }
        AnnotateCommand::BenchPairs { pairs, seed, size, moved_mm, keyed } => {
            use egograsp_host::annotate::pairs::{MAX_CHANGED_SHARE, pair_benchmark_with};
            let (still, moved) = pair_benchmark_with(pairs, seed, size, moved_mm, keyed);
            let summary = |name: &str, v: &[egograsp_host::annotate::pairs::PairScore]| {
                let mut s: Vec<f64> = v.iter().map(|p| p.changed_share).collect();
                s.sort_by(f64::total_cmp);
                let q = |p: f64| s.get(((s.len().max(1) - 1) as f64 * p).round() as usize).copied().unwrap_or(f64::NAN);
                println!(
                    "{name:<28} {:>4} pairs: accepted {:>4}, rejected {:>4}; changed share min {:.4} median {:.4} max {:.4}",
                    v.len(),
                    v.iter().filter(|p| p.accepted).count(),
                    v.iter().filter(|p| !p.accepted).count(),
                    q(0.0),
                    q(0.5),
                    q(1.0)
                );
            };
            println!("pairs at {size}x{size}, threshold {MAX_CHANGED_SHARE}");
            summary("still", &still);
            summary(&format!("hand moved {moved_mm} mm"), &moved);
        }
        AnnotateCommand::BenchGamma { frames, seed, gamma } => {
            let truth: [f64; 5] = gamma
                .as_slice()
                .try_into()
                .map_err(|_| anyhow::anyhow!("--gamma: five scales, thumb first (got {})", gamma.len()))?;
            let views = egograsp_host::annotate::bench::spread_hand_frames(truth, frames, seed, 1280, 720);
            let t0 = std::time::Instant::now();
            let (got, poses, median) = egograsp_host::annotate::gamma::fit_gamma(
                &egograsp_host::hand::HandGeometry::default(),
                &views,
                [1.0; 5],
                &egograsp_host::annotate::fit::FitOptions::default(),
                4,
            )?;
            let secs = t0.elapsed().as_secs_f64();
            let errors: Vec<String> =
                got.iter().zip(truth).map(|(g, t)| format!("{:+.2} %", 100.0 * (g / t - 1.0))).collect();
            println!("{frames} spread-hand frames (3 views, σ 2 px, 15 % outliers), {} fitted", poses.len());
            println!(
                "γ {got:.4?} against {truth:?}: {}; median reprojection {median:.2} px; {secs:.2} s",
                errors.join(", ")
            );
        }
        AnnotateCommand::Bench { frames, seed, noise_px, outliers, with_object, kernel, warm_start, json } => {
            if !(0.0..=1.0).contains(&outliers) {
                anyhow::bail!("--outliers {outliers}: a share between 0 and 1");
            }
            let opts = FitBenchOptions {
                frames,
                seed,
                noise_px,
                outlier_share: outliers,
                with_object,
                kernel,
                warm_start,
                ..FitBenchOptions::default()
            };
            let r = fit_benchmark(&opts);
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "{} rig frames (3 views, {}), keypoints σ {noise_px} px with {:.0} % outliers, kernel {}: {} fitted, {} failed",
                    r.frames,
                    r.views,
                    100.0 * outliers,
                    r.kernel,
                    r.fitted,
                    r.failed
                );
                println!(
                    "3-D joint error: median {:.2} mm, p95 {:.2} mm, mean {:.2} mm; reprojection median {:.2} px",
                    r.joint_error_median_mm, r.joint_error_p95_mm, r.joint_error_mean_mm, r.reprojection_median_px
                );
                println!(
                    "worst joint-limit excess {:.3}°; fit time p50 {:.2} ms per frame (one thread)",
                    r.worst_limit_excess_deg, r.fit_ms_p50
                );
            }
        }
    }
    Ok(())
}
