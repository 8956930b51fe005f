//! `annotate rounds`: the paper's bootstrap loop on a rig session. Each round runs the
//! keypoint model on every view, fits the hand model, writes the fitted joints reprojected
//! into every view as an Ego-Siam training set, fine-tunes the model on it and exports the
//! next round's model; the detector's error on the session's views is reported per round.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use egograsp::skeleton::NUM_JOINTS;
use egograsp_host::calib::rig::from_record;
use egograsp_host::camera::Camera;
use egograsp_host::dataset::egosiam::{self, DatasetInfo, FrameRecord, HandRecord, ViewRecord};
use egograsp_host::synth::scene::Visibility;
use glam::DVec3;
use serde::Serialize;

use crate::annotate_cli::Annotation;

/// What `annotate rounds` is asked to do.
pub struct RoundsOptions {
    pub session: PathBuf,
    pub rig: PathBuf,
    /// The round-0 keypoint model (int8 or f32 ONNX, through tract).
    pub model: PathBuf,
    /// Round 0's keypoints from files instead (NNNNNN_CAMERA.json, e.g. a person's or another
    /// detector's); later rounds run the fine-tuned models.
    pub keypoints: Option<PathBuf>,
    /// The f32 ONNX that round 0's fine-tuning starts from (default: MODEL's `-f32` sibling).
    pub init: Option<PathBuf>,
    /// The form every round's model runs in: MODEL's sibling of that precision in round 0,
    /// the round's `model-int8.onnx` or `model-f32.onnx` after it.
    pub precision: egograsp::contract::Precision,
    pub out: PathBuf,
    pub rounds: usize,
    pub steps: usize,
    pub learning_rate: f64,
    pub config: String,
    pub workers: usize,
    pub pairs_per_step: usize,
    pub max_error_px: f64,
    pub seed: u64,
    pub left: bool,
    pub backgrounds: Option<PathBuf>,
}

/// Errors of keypoints against a synthetic session's truth (input pixels of each view).
#[derive(Debug, Clone, Default, Serialize)]
pub struct DetectorError {
    pub joints: usize,
    pub median_px: f64,
    pub mean_px: f64,
    /// Share of joints within 10 px of the truth.
    pub within_10px: f64,
    pub per_camera_median_px: BTreeMap<String, f64>,
}

/// One round's figures.
#[derive(Debug, Clone, Serialize)]
pub struct RoundReport {
    pub round: usize,
    pub model: PathBuf,
    /// The model's keypoints against the session's truth, where the session has it
    /// (synthetic sessions).
    pub detector: Option<DetectorError>,
    /// The keypoints the fit used (the model's, or round 0's files) and their error.
    pub keypoints: PathBuf,
    pub fitted_keypoints: Option<DetectorError>,
    pub frames: usize,
    pub annotated: usize,
    pub queued: usize,
    pub median_reprojection_px: f64,
    /// The fit's 3-D joint error against the truth (reference camera frame).
    pub fit_median_mm: Option<f64>,
    pub fit_p95_mm: Option<f64>,
    /// The best fit of each frame over the rounds so far (what this round trains on): frames
    /// under the threshold, still queued, and its 3-D error against the truth.
    pub best_annotated: usize,
    pub best_queued: usize,
    pub best_median_mm: Option<f64>,
    /// The training set written from the best fits, and the model trained on it.
    pub dataset: Option<PathBuf>,
    pub training_views: usize,
    pub next_model: Option<PathBuf>,
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The session's frame records where they carry the truth (a synthetic session), by index.
fn session_truth(session: &Path) -> BTreeMap<usize, FrameRecord> {
    let Ok(rd) = std::fs::read_dir(session.join("frames")) else { return BTreeMap::new() };
    rd.flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
        .filter_map(|e| egograsp_host::dataset::read_json::<FrameRecord>(&e.path()).ok())
        .map(|f| (f.index, f))
        .collect()
}

fn detector_error(truth: &BTreeMap<usize, FrameRecord>, keypoints: &Path) -> Option<DetectorError> {
    if truth.is_empty() {
        return None;
    }
    let mut all = Vec::new();
    let mut per: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (index, frame) in truth {
        for (name, view) in &frame.views {
            let Ok(Some(kp)) = crate::annotate_cli::read_keypoints(&keypoints.join(format!("{index:06}_{name}.json")))
            else {
                continue;
            };
            for j in 0..NUM_JOINTS {
                if view.visibility[j] == Visibility::OutOfView {
                    continue;
                }
                let t = view.joints_2d_px[j];
                let e = kp.keypoints_px[j]
                    .map_or(f64::INFINITY, |p| ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt());
                all.push(e);
                per.entry(name.clone()).or_default().push(e);
            }
        }
    }
    if all.is_empty() {
        return None;
    }
    let finite: Vec<f64> = all.iter().copied().filter(|e| e.is_finite()).collect();
    Some(DetectorError {
        joints: all.len(),
        within_10px: all.iter().filter(|&&e| e <= 10.0).count() as f64 / all.len() as f64,
        mean_px: finite.iter().sum::<f64>() / finite.len().max(1) as f64,
        median_px: median(&mut all),
        per_camera_median_px: per.into_iter().map(|(k, mut v)| (k, median(&mut v))).collect(),
    })
}

/// The with-object images of a captured session (`capture pairs`: a frame file's
/// `with_object` names one per camera), by frame index and camera.
fn session_pairs(session: &Path) -> BTreeMap<usize, BTreeMap<String, PathBuf>> {
    let Ok(rd) = std::fs::read_dir(session.join("frames")) else { return BTreeMap::new() };
    let mut out = BTreeMap::new();
    for e in rd.flatten().filter(|e| e.path().extension().is_some_and(|x| x == "json")) {
        let Ok(v) = std::fs::read_to_string(e.path()).map(|t| serde_json::from_str::<serde_json::Value>(&t)) else {
            continue;
        };
        let Ok(v) = v else { continue };
        let (Some(index), Some(with)) = (v["index"].as_u64(), v["with_object"].as_object()) else { continue };
        let cams: BTreeMap<String, PathBuf> =
            with.iter().filter_map(|(k, p)| Some((k.clone(), session.join(p.as_str()?)))).collect();
        out.insert(index as usize, cams);
    }
    out
}

fn link_or_copy(src: &Path, dst: &Path) -> Result<()> {
    let _ = std::fs::remove_file(dst);
    if std::fs::hard_link(src, dst).is_err() {
        std::fs::copy(src, dst).with_context(|| format!("{}: cannot copy to {}", src.display(), dst.display()))?;
    }
    Ok(())
}

fn read_annotations(fit: &Path) -> Result<BTreeMap<usize, Annotation>> {
    let dir = fit.join("annotations");
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir(&dir).with_context(|| format!("{}: cannot read", dir.display()))?.flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "json") {
            let text = std::fs::read_to_string(&p).with_context(|| format!("{}: cannot read", p.display()))?;
            let a: Annotation =
                serde_json::from_str(&text).with_context(|| format!("{}: not an annotation", p.display()))?;
            out.insert(a.index, a);
        }
    }
    Ok(out)
}

fn queued(fit: &Path) -> BTreeSet<usize> {
    std::fs::read_to_string(fit.join("relabel.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Vec<serde_json::Value>>(&t).ok())
        .unwrap_or_default()
        .iter()
        .filter_map(|q| q["index"].as_u64().map(|i| i as usize))
        .collect()
}

/// Writes the annotated frames of a fit (those not in its relabel queue) as an Ego-Siam
/// dataset: every view's image (hard-linked, or copied), the fitted joints reprojected as its
/// 2-D labels and in its camera's frame as its 3-D labels, visibility from the image bounds
/// (occlusion is unknown), no masks. Returns the number of views written.
pub fn write_annotated_dataset(session: &Path, rig_path: &Path, fit: &Path, out: &Path) -> Result<usize> {
    let (rig, intrinsics) = crate::annotate_cli::rig_and_intrinsics(rig_path)?;
    let images: BTreeMap<usize, BTreeMap<String, PathBuf>> =
        crate::calib_cli::read_session(session)?.into_iter().collect();
    let truth = session_truth(session);
    let pair_images = session_pairs(session);
    let annotations = read_annotations(fit)?;
    let skip = queued(fit);
    let writer = egosiam::Writer::create(out)?;
    let (mut count, mut views_written, mut size) = (0usize, 0usize, (0u32, 0u32));
    for frame in &rig.frames {
        let Some(a) = annotations.get(&frame.index) else { continue };
        if skip.contains(&frame.index) {
            continue;
        }
        let joints_ref: Vec<DVec3> = a.joints_3d_mm.iter().map(|p| DVec3::from_array(*p)).collect();
        let mut views = BTreeMap::new();
        let mut pairs: Vec<BTreeMap<String, ViewRecord>> = Vec::new();
        for (name, labels) in &a.joints_2d_px {
            let (Some(view), Some(src)) = (frame.views.get(name), images.get(&frame.index).and_then(|v| v.get(name)))
            else {
                continue;
            };
            let Some(cam_from_ref) = view.camera_from_reference.as_ref().map(from_record) else { continue };
            let camera = Camera::new(intrinsics[name], cam_from_ref.rotation, cam_from_ref.translation_mm);
            let ext = src.extension().and_then(|e| e.to_str()).unwrap_or("png");
            let rel = format!("frames/{:06}_{name}.{ext}", frame.index);
            link_or_copy(src, &out.join(&rel))?;
            let (w, h) = (camera.intrinsics.width as f64, camera.intrinsics.height as f64);
            size = (camera.intrinsics.width, camera.intrinsics.height);
            let joints_3d_mm: Vec<[f64; 3]> = joints_ref.iter().map(|p| camera.to_camera(*p).to_array()).collect();
            let visibility = labels
                .iter()
                .zip(&joints_3d_mm)
                .map(|(p, c)| {
                    let inside = c[2] > 0.0 && p[0] >= -0.5 && p[1] >= -0.5 && p[0] <= w - 0.5 && p[1] <= h - 0.5;
                    if inside { Visibility::Visible } else { Visibility::OutOfView }
                })
                .collect();
            let record = ViewRecord {
                rgb: rel,
                hand_mask: String::new(),
                object_mask: String::new(),
                depth: String::new(),
                camera,
                joints_2d_px: labels.clone(),
                joints_3d_mm,
                visibility,
            };
            views_written += 1;
            match pair_images.get(&frame.index).and_then(|m| m.get(name)) {
                // A captured pair: the with-object image carries the labels fitted on the
                // no-object set (the paper's pairs).
                Some(with_src) => {
                    let ext = with_src.extension().and_then(|e| e.to_str()).unwrap_or("png");
                    let rel = format!("frames/{:06}_{name}_obj.{ext}", frame.index);
                    link_or_copy(with_src, &out.join(&rel))?;
                    let with = ViewRecord { rgb: rel, ..record.clone() };
                    pairs.push(BTreeMap::from([
                        ("with_object".to_string(), with),
                        ("without_object".to_string(), record),
                    ]));
                    views_written += 1;
                }
                None => {
                    views.insert(name.clone(), record);
                }
            }
        }
        // The grasp label where the session has one (a synthetic session), else 0.
        let feix = truth.get(&frame.index).map_or(0, |f| f.feix);
        let f = egograsp::taxonomy::Feix::new(feix).ok();
        let mut frames: Vec<(String, BTreeMap<String, ViewRecord>)> = Vec::new();
        if !views.is_empty() {
            let gt = if views.contains_key(&rig.reference) {
                rig.reference.clone()
            } else {
                views.keys().next().cloned().unwrap_or_default()
            };
            frames.push((gt, views));
        }
        frames.extend(pairs.drain(..).map(|p| ("without_object".to_string(), p)));
        for (ground_truth, views) in frames {
            writer.write_frame(&FrameRecord {
                version: egosiam::FORMAT_VERSION,
                index: count,
                feix,
                feix_name: f.map(|f| f.name().to_string()).unwrap_or_default(),
                cutkosky: f.map_or(0, |f| f.cutkosky().number()),
                hand: HandRecord { theta: a.theta.clone(), gamma: a.gamma.clone(), phi: a.phi.clone() },
                ground_truth,
                views,
                cube_from_world: None,
                time_s: None,
            })?;
            count += 1;
        }
    }
    if count == 0 {
        anyhow::bail!("{}: no annotated frame outside the relabel queue to write", fit.display());
    }
    writer.finish(
        &DatasetInfo {
            format: egosiam::FORMAT.into(),
            version: egosiam::FORMAT_VERSION,
            scene: "annotated".into(),
            seed: 0,
            count,
            width: size.0,
            height: size.1,
            generator: format!(
                "egograsp-host {} ({}) annotate: {}",
                egograsp::build_info::VERSION,
                egograsp::build_info::GIT_DESCRIBE,
                fit.display()
            ),
        },
        &[],
    )?;
    Ok(views_written)
}

/// The 3-D error of a fit against a synthetic session's truth, in the reference camera's
/// frame: (median, p95) over all joints but the wrist-free none (every joint counts).
fn fit_error(truth: &BTreeMap<usize, FrameRecord>, reference: &str, fit: &Path) -> Result<Option<(f64, f64)>> {
    let annotations = read_annotations(fit)?;
    let mut e = Vec::new();
    for (index, a) in &annotations {
        let Some(t) = truth.get(index).and_then(|f| f.views.get(reference)) else { continue };
        for (p, q) in a.joints_3d_mm.iter().zip(&t.joints_3d_mm) {
            e.push(((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt());
        }
    }
    if e.is_empty() {
        return Ok(None);
    }
    Ok(Some((median(&mut e.clone()), percentile(&mut e, 0.95))))
}

/// Writes `out` (annotations/ and relabel.json, as `annotate fit` does) with, per frame, the
/// better of `previous`'s and `fit`'s annotation. Returns (frames with an annotation under the
/// threshold, frames queued).
fn merge_best(previous: Option<&Path>, fit: &Path, out: &Path, max_error_px: f64) -> Result<(usize, usize)> {
    let mut best = match previous {
        Some(p) => read_annotations(p)?,
        None => BTreeMap::new(),
    };
    for (i, a) in read_annotations(fit)? {
        let better = best.get(&i).is_none_or(|b| {
            a.median_error_px.is_finite() && (!b.median_error_px.is_finite() || a.median_error_px < b.median_error_px)
        });
        if better {
            best.insert(i, a);
        }
    }
    let dir = out.join("annotations");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let mut queue = Vec::new();
    let mut good = 0;
    for (i, a) in &best {
        crate::calib_cli::write_file(&dir.join(format!("{i:06}.json")), &serde_json::to_string_pretty(a)?)?;
        if a.median_error_px.is_finite() && a.median_error_px <= max_error_px {
            good += 1;
        } else {
            queue.push(serde_json::json!({ "index": i, "median_error_px": a.median_error_px }));
        }
    }
    // Frames no round could fit stay queued too.
    for q in std::fs::read_to_string(fit.join("relabel.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Vec<serde_json::Value>>(&t).ok())
        .unwrap_or_default()
    {
        if q["index"].as_u64().is_some_and(|i| !best.contains_key(&(i as usize))) {
            queue.push(q);
        }
    }
    let n = queue.len();
    crate::calib_cli::write_file(&out.join("relabel.json"), &serde_json::to_string_pretty(&queue)?)?;
    Ok((good, n))
}

/// Runs the rounds; every stage resumes (keypoints marked done, annotations kept, the
/// checkpoint resumed, an exported model kept), so an interrupted run continues.
pub fn run_rounds(o: &RoundsOptions) -> Result<Vec<RoundReport>> {
    use egograsp_host::train::{self, Mode, TrainConfig, data::DataSpec, data::TrainData, model::NetConfig};
    let (rig, _) = crate::annotate_cli::rig_and_intrinsics(&o.rig)?;
    let truth = session_truth(&o.session);
    let net = NetConfig::named(&o.config)
        .ok_or_else(|| anyhow::anyhow!("--config `{}` is not one of {}", o.config, NetConfig::NAMES.join(", ")))?;
    use egograsp::app::with_precision;
    use egograsp::contract::Precision;
    let mut model = with_precision(&o.model, o.precision);
    let mut init = o.init.clone().unwrap_or_else(|| with_precision(&o.model, Precision::F32));
    if o.rounds > 0 && !init.is_file() {
        anyhow::bail!("{}: the f32 model to fine-tune from does not exist (pass --init FILE-f32.onnx)", init.display());
    }
    std::fs::create_dir_all(&o.out).with_context(|| format!("{}: cannot create", o.out.display()))?;
    let mut reports = Vec::new();
    for round in 0..=o.rounds {
        let dir = o.out.join(format!("round-{round}"));
        // The model runs on every view in every round (its error is the round's detector
        // figure); round 0 may fit keypoint files given instead of the model's.
        let model_kp = dir.join("keypoints");
        let done = model_kp.join(".done");
        let kp = if round == 0 { o.keypoints.clone() } else { None }.unwrap_or_else(|| model_kp.clone());
        if !done.is_file() {
            eprintln!(
                "round {round}: {}",
                crate::annotate_cli::model_keypoints(
                    &o.session,
                    &model,
                    &model_kp,
                    o.left,
                    usize::MAX,
                    &[],
                    Some(&o.rig)
                )?
            );
            std::fs::write(&done, model.display().to_string()).with_context(|| format!("{}", done.display()))?;
        }
        let detector = detector_error(&truth, &model_kp);
        let fitted_keypoints = detector_error(&truth, &kp);
        let fit = dir.join("fit");
        let summary =
            crate::annotate_cli::fit_session(&o.rig, &kp, None, &fit, Some(&o.session), o.max_error_px, true)?;
        eprintln!("round {round}: {summary}");
        let annotations = read_annotations(&fit)?;
        let queue = queued(&fit);
        let mut reproj: Vec<f64> = annotations.values().map(|a| a.median_error_px).filter(|e| e.is_finite()).collect();
        let fit_err = fit_error(&truth, &rig.reference, &fit)?;
        // Labels only get better: each frame keeps its best fit of the rounds so far (lowest
        // median reprojection error), and the frames whose best is still over the threshold
        // stay queued.
        let best = dir.join("best");
        let previous_best = (round > 0).then(|| o.out.join(format!("round-{}/best", round - 1)));
        let (best_annotated, best_queued) = merge_best(previous_best.as_deref(), &fit, &best, o.max_error_px)?;
        let best_err = fit_error(&truth, &rig.reference, &best)?;
        let mut report = RoundReport {
            round,
            model: model.clone(),
            detector,
            keypoints: kp.clone(),
            fitted_keypoints,
            frames: rig.frames.len(),
            annotated: annotations.len(),
            queued: queue.len(),
            median_reprojection_px: median(&mut reproj),
            fit_median_mm: fit_err.map(|e| e.0),
            fit_p95_mm: fit_err.map(|e| e.1),
            dataset: None,
            training_views: 0,
            next_model: None,
            best_annotated,
            best_queued,
            best_median_mm: best_err.map(|e| e.0),
        };
        if round < o.rounds {
            let ds = dir.join("dataset");
            let prefix = dir.join("model");
            let int8 = dir.join("model-int8.onnx");
            // A round whose model is exported keeps its dataset as it is (a resumed run).
            report.training_views = if int8.is_file() {
                egosiam::read(&ds)?.frames.iter().map(|f| f.views.len()).sum()
            } else {
                write_annotated_dataset(&o.session, &o.rig, &best, &ds)?
            };
            report.dataset = Some(ds.clone());
            if !int8.is_file() {
                let data =
                    TrainData::open(&[DataSpec::parse(&format!("egosiam:{}", ds.display()))?], &[], 0.0, o.seed)?;
                let mut cfg = TrainConfig::new(net.clone(), Mode::Pairs, o.steps, o.seed + round as u64);
                cfg.learning_rate = o.learning_rate;
                cfg.warmup_steps = (o.steps / 10).max(1);
                cfg.pairs_per_step = o.pairs_per_step;
                cfg.workers = o.workers;
                cfg.val_pairs = 32;
                cfg.val_every = o.steps.max(1);
                cfg.checkpoint_every = cfg.val_every;
                cfg.init_from = Some(init.clone());
                cfg.data = data.records();
                let bgs = match &o.backgrounds {
                    Some(d) => std::sync::Arc::new(train::sample::load_backgrounds(d)?),
                    None => std::sync::Arc::new(Vec::new()),
                };
                let aug = train::augment_for(&cfg, bgs);
                let ck = dir.join("train");
                eprintln!("round {round}: fine-tuning {} for {} steps on {}", init.display(), o.steps, ds.display());
                train::train_with(&ck, &cfg, &aug, Some(std::sync::Arc::new(data)), None, |_, _| {})?;
                let command = std::env::args().collect::<Vec<_>>().join(" ");
                train::export::export_checkpoint(&ck, &prefix, 64, 0, &Default::default(), &command)?;
            }
            report.next_model = Some(int8.clone());
            model = with_precision(&int8, o.precision);
            init = dir.join("model-f32.onnx");
        }
        let line = |r: &RoundReport| {
            let d = r.detector.as_ref();
            format!(
                "round {}: detector median {} px ({} within 10 px; {}), fit {} annotated, {} queued, reprojection {:.1} px, 3-D {} mm",
                r.round,
                d.map_or("-".into(), |d| format!("{:.1}", d.median_px)),
                d.map_or("-".into(), |d| format!("{:.0} %", 100.0 * d.within_10px)),
                d.map_or(String::new(), |d| d
                    .per_camera_median_px
                    .iter()
                    .map(|(k, v)| format!("{k} {v:.1}"))
                    .collect::<Vec<_>>()
                    .join(", ")),
                r.annotated,
                r.queued,
                r.median_reprojection_px,
                r.fit_median_mm
                    .map_or("-".into(), |m| format!("median {m:.1} / p95 {:.1}", r.fit_p95_mm.unwrap_or(f64::NAN))),
            ) + &format!(
                "; best fits so far: {} under the threshold, {} queued, 3-D median {} mm",
                r.best_annotated,
                r.best_queued,
                r.best_median_mm.map_or("-".into(), |m| format!("{m:.1}"))
            )
        };
        eprintln!("{}", line(&report));
        reports.push(report);
    }
    let path = o.out.join("rounds.json");
    crate::calib_cli::write_file(&path, &serde_json::to_string_pretty(&reports)?)?;
    Ok(reports)
}
