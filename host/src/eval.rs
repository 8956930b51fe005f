//! Evaluation of exported models through tract with the device's own code
//! (`egograsp::estimate`): 2-D PCK and AUC in the dataset's image pixels, 3-D errors
//! wrist-relative in mm, per joint, with corrupt frames counted and skipped.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::dataset::DatasetError;
use crate::train::sample::{Annotated, CROP_MARGIN, hand_square, synthetic_pair};
use egograsp::estimate::{HandEstimate, KeypointEstimator};
use egograsp::heatmap::CropTransform;
use egograsp::metrics::{ErrorSet, ThresholdRange};
use egograsp::model::{LoadedModel, ModelError};
use egograsp::preprocess::RgbView;
use egograsp::skeleton::{NUM_JOINTS, WRIST};

/// Where evaluation frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// Synthetic pairs rendered on the fly at `size` px.
    Synthetic { seed: u64, count: usize, size: u32 },
    /// An Ego-Siam folder (pairs or grasps scenes).
    EgoSiam(PathBuf),
}

impl Source {
    /// `synth:SEED:COUNT[:SIZE]` or `egosiam:DIR`.
    pub fn parse(s: &str) -> Result<Source, String> {
        let (kind, rest) = s.split_once(':').ok_or_else(|| format!("`{s}`: expected KIND:ARG, e.g. egosiam:DIR"))?;
        match kind {
            "egosiam" => Ok(Source::EgoSiam(PathBuf::from(rest))),
            "synth" => {
                let parts: Vec<&str> = rest.split(':').collect();
                let num = |i: usize, d: u64| -> Result<u64, String> {
                    parts.get(i).map_or(Ok(d), |v| v.parse().map_err(|_| format!("`{s}`: `{v}` is not a number")))
                };
                Ok(Source::Synthetic { seed: num(0, 1)?, count: num(1, 256)? as usize, size: num(2, 256)? as u32 })
            }
            other => Err(format!(
                "`{other}` is not a dataset kind this build reads (egosiam, synth); the public-format loaders are tracked in the dataset issue"
            )),
        }
    }
}

/// Which images of a paired dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Subset {
    #[value(name = "withObject")]
    WithObject,
    #[value(name = "noObject")]
    NoObject,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{0}: no frame could be evaluated")]
    Empty(String),
}

/// What `egograsp-host eval --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub model: String,
    pub dataset: String,
    pub subset: Option<&'static str>,
    pub frames: usize,
    pub skipped_frames: usize,
    pub pck_2d_thresholds_px: Vec<f32>,
    pub pck_2d: Vec<f32>,
    pub auc_2d: f32,
    pub mean_2d_px: f32,
    pub per_joint_2d_px: Vec<Option<f32>>,
    pub pck_3d_thresholds_mm: Vec<f32>,
    pub pck_3d: Vec<f32>,
    pub auc_3d: Option<f32>,
    pub mean_3d_mm: Option<f32>,
    pub per_joint_3d_mm: Vec<Option<f32>>,
}

/// Evaluates `model` on `source`. With `subset` None on a paired source, the with-object
/// images are used.
pub fn evaluate(model: &Path, source: &Source, subset: Option<Subset>) -> Result<EvalReport, EvalError> {
    let mut est = KeypointEstimator::new(LoadedModel::load(model)?)?;
    let mut e2 = ErrorSet::new();
    let mut e3 = ErrorSet::new();
    let mut skipped = 0usize;
    let mut frames = 0usize;
    let mut out = HandEstimate::default();
    let with_object = subset != Some(Subset::NoObject);
    let mut score = |a: &Annotated, est: &mut KeypointEstimator| -> Result<(), EvalError> {
        let crop = gt_crop(a, est.input_size());
        let (w, h) = a.rgb.dimensions();
        let view = RgbView { data: a.rgb.as_raw(), width: w as usize, height: h as usize };
        est.estimate(view, &crop, &mut out)?;
        let errs: [f32; NUM_JOINTS] = std::array::from_fn(|j| {
            let (p, g) = (out.keypoints[j].xy_px, a.joints_2d_px[j]);
            ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2)).sqrt()
        });
        e2.add_frame(&errs, &a.in_view);
        if let Some(g3) = &a.joints_3d_mm {
            let wr = g3[WRIST];
            let mut e = [0.0f32; NUM_JOINTS];
            for j in 0..NUM_JOINTS {
                e[j] = (0..3).map(|c| (out.joints_mm[j][c] - (g3[j][c] - wr[c])).powi(2)).sum::<f32>().sqrt();
            }
            let mut valid = [true; NUM_JOINTS];
            valid[WRIST] = false;
            e3.add_frame(&e, &valid);
        }
        frames += 1;
        Ok(())
    };
    let name = for_each_frame(source, with_object, &mut skipped, |a| score(a, &mut est))?;
    let c2 = e2.curve(ThresholdRange::PX_0_30).ok_or_else(|| EvalError::Empty(name.clone()))?;
    let c3 = e3.curve(ThresholdRange::MM_0_50);
    Ok(EvalReport {
        model: model.display().to_string(),
        dataset: name,
        subset: subset.map(|s| if s == Subset::WithObject { "withObject" } else { "noObject" }),
        frames,
        skipped_frames: skipped,
        pck_2d_thresholds_px: c2.thresholds.clone(),
        pck_2d: c2.pck.clone(),
        auc_2d: c2.auc,
        mean_2d_px: e2.mean().unwrap_or(f32::NAN),
        per_joint_2d_px: e2.per_joint_mean(),
        pck_3d_thresholds_mm: c3.as_ref().map(|c| c.thresholds.clone()).unwrap_or_default(),
        pck_3d: c3.as_ref().map(|c| c.pck.clone()).unwrap_or_default(),
        auc_3d: c3.as_ref().map(|c| c.auc),
        mean_3d_mm: e3.mean(),
        per_joint_3d_mm: e3.per_joint_mean(),
    })
}

/// The 2-D PCK curve as a PNG.
pub fn plot_pck(report: &EvalReport, path: &Path) -> Result<(), image::ImageError> {
    use crate::train::plot::{PALETTE, Series, line_plot};
    let pts = report.pck_2d_thresholds_px.iter().copied().zip(report.pck_2d.iter().copied()).collect();
    line_plot(path, &[Series { name: "2-D PCK".into(), points: pts, colour: PALETTE[0] }], Some((0.0, 1.0)))
}

/// Calls `f` on every frame of `source` (with-object images, or the no-object ones),
/// counting frames whose image cannot be decoded in `skipped`. Returns the source's name.
pub fn for_each_frame(
    source: &Source,
    with_object: bool,
    skipped: &mut usize,
    mut f: impl FnMut(&Annotated) -> Result<(), EvalError>,
) -> Result<String, EvalError> {
    Ok(match source {
        Source::Synthetic { seed, count, size } => {
            for i in 0..*count as u64 {
                let (w, wo) = synthetic_pair(*seed, i, *size);
                f(if with_object { &w } else { &wo })?;
            }
            format!("synth:{seed}:{count}:{size}")
        }
        Source::EgoSiam(dir) => {
            let ds = crate::dataset::egosiam::read(dir)?;
            for fr in &ds.frames {
                let view_name = if with_object { "with_object" } else { "without_object" };
                let Some(view) = fr.views.get(view_name).or_else(|| fr.views.get(&fr.ground_truth)) else {
                    *skipped += 1;
                    continue;
                };
                let truth = &fr.views[&fr.ground_truth];
                let path = dir.join(&view.rgb);
                let rgb = match image::open(&path) {
                    Ok(img) => img.to_rgb8(),
                    Err(e) => {
                        log::warn!("{}: skipped, cannot decode: {e}", path.display());
                        *skipped += 1;
                        continue;
                    }
                };
                let a = Annotated {
                    rgb,
                    hand_mask: None,
                    object_mask: None,
                    joints_2d_px: std::array::from_fn(|j| {
                        [truth.joints_2d_px[j][0] as f32, truth.joints_2d_px[j][1] as f32]
                    }),
                    joints_3d_mm: Some(std::array::from_fn(|j| truth.joints_3d_mm[j].map(|v| v as f32))),
                    in_view: std::array::from_fn(|j| truth.visibility[j] != crate::synth::scene::Visibility::OutOfView),
                    feix: egograsp::taxonomy::Feix::new(fr.feix).ok(),
                };
                f(&a)?;
            }
            format!("egosiam:{}", dir.display())
        }
    })
}

/// The crop the evaluation feeds the model: the ground-truth joints' square with the
/// training margin.
pub fn gt_crop(a: &Annotated, input_size: usize) -> CropTransform {
    let (centre, side) = hand_square(&a.joints_2d_px, &a.in_view, CROP_MARGIN);
    egograsp::pipeline::Square { cx: centre[0], cy: centre[1], side }.crop(input_size, false)
}

/// What `egograsp-host grasp eval --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct GraspEvalReport {
    pub model: String,
    pub classifier: String,
    pub dataset: String,
    pub frames: usize,
    pub skipped_frames: usize,
    pub accuracy_33: Option<f32>,
    pub accuracy_17: f32,
    pub report: crate::train::grasp::GraspReport,
}

/// Grasp accuracy of keypoint model + classifier on labelled frames. A Feix-33 classifier
/// is also scored on the 17 Cutkosky classes through the taxonomy's map.
pub fn grasp_evaluate(model: &Path, classifier: &Path, source: &Source) -> Result<GraspEvalReport, EvalError> {
    use egograsp::grasp::GraspClassifier;
    use egograsp::taxonomy::{Feix, Taxonomy};
    let mut est = KeypointEstimator::new(LoadedModel::load(model)?)?;
    let mut cls = GraspClassifier::new(LoadedModel::load(classifier)?)?;
    let taxonomy = cls.taxonomy;
    let mut probs = vec![0.0f32; taxonomy.num_classes()];
    let (mut pred, mut truth, mut pred17, mut truth17) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut skipped = 0usize;
    let mut out = HandEstimate::default();
    let name = for_each_frame(source, true, &mut skipped, |a| {
        let Some(feix) = a.feix else { return Ok(()) };
        let crop = gt_crop(a, est.input_size());
        let (w, h) = a.rgb.dimensions();
        est.estimate(RgbView { data: a.rgb.as_raw(), width: w as usize, height: h as usize }, &crop, &mut out)?;
        if !cls.classify(&out.joints_mm, &mut probs)? {
            return Ok(());
        }
        let best = probs.iter().enumerate().fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b }).0;
        let t = crate::train::grasp::class_of(feix, taxonomy);
        pred.push(best);
        truth.push(t);
        let p17 = match taxonomy {
            Taxonomy::Feix33 => Feix::from_index(best).map(|f| f.cutkosky().index()).unwrap_or(0),
            Taxonomy::Cutkosky17 => best,
        };
        pred17.push(p17);
        truth17.push(feix.cutkosky().index());
        Ok(())
    })?;
    if truth.is_empty() {
        return Err(EvalError::Empty(name));
    }
    let report = crate::train::grasp::report(&pred, &truth, taxonomy);
    let r17 = crate::train::grasp::report(&pred17, &truth17, Taxonomy::Cutkosky17);
    Ok(GraspEvalReport {
        model: model.display().to_string(),
        classifier: classifier.display().to_string(),
        dataset: name,
        frames: truth.len(),
        skipped_frames: skipped,
        accuracy_33: (taxonomy == Taxonomy::Feix33).then_some(report.accuracy),
        accuracy_17: r17.accuracy,
        report,
    })
}

/// The keypoint model's 3-D poses on synthetic grasp frames, in the classifier's input form
/// (palm frame, `POSE_SCALE_MM`), with their Feix labels: the data a classifier needs to learn
/// the model's own errors. Frames `first..first + count` of `synth:seed`, rendered and
/// estimated in parallel (one estimator per thread), with and without the object alternating.
pub fn predicted_poses(
    model: &Path,
    seed: u64,
    first: u64,
    count: u64,
    size: u32,
) -> Result<Vec<([f32; 3 * NUM_JOINTS], egograsp::taxonomy::Feix)>, EvalError> {
    use rayon::prelude::*;
    let threads = rayon::current_num_threads().max(1) as u64;
    let chunk = count.div_ceil(threads).max(1);
    let parts: Vec<Result<Vec<_>, EvalError>> = (0..threads)
        .into_par_iter()
        .map(|t| {
            let mut est = KeypointEstimator::new(LoadedModel::load(model)?)?;
            let mut out = HandEstimate::default();
            let mut poses = Vec::new();
            for i in (first + t * chunk)..(first + ((t + 1) * chunk).min(count)) {
                let (w, wo) = synthetic_pair(seed, i, size);
                let a = if i % 2 == 0 { &w } else { &wo };
                let Some(feix) = a.feix else { continue };
                let crop = gt_crop(a, est.input_size());
                let (iw, ih) = a.rgb.dimensions();
                est.estimate(
                    RgbView { data: a.rgb.as_raw(), width: iw as usize, height: ih as usize },
                    &crop,
                    &mut out,
                )?;
                if let Some(p) = egograsp::grasp::canonical_pose(&out.joints_mm, crate::train::sample::POSE_SCALE_MM) {
                    poses.push((p, feix));
                }
            }
            Ok(poses)
        })
        .collect();
    let mut all = Vec::new();
    for p in parts {
        all.extend(p?);
    }
    Ok(all)
}
