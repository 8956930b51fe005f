//! Evaluation of exported models through tract with the device's own code
//! (`egograsp::estimate`): 2-D PCK and AUC in the dataset's image pixels, 3-D errors
//! wrist-relative in mm, per joint, with corrupt frames counted and skipped.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::dataset::DatasetError;
use crate::train::sample::{Annotated, CROP_MARGIN, hand_square, synthetic_view};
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
    /// GANerated Hands (`noObject/`, `withObject/`).
    Ganerated(PathBuf),
    /// EgoDexter (fingertips only).
    EgoDexter(PathBuf),
    /// FreiHAND training set.
    FreiHand(PathBuf),
    /// GUN-71 (grasp labels, no joints).
    Gun71(PathBuf),
}

pub const SOURCE_KINDS: &str = "egosiam, ganerated, egodexter, freihand, gun71, synth";

impl Source {
    /// `KIND:DIR` for a dataset folder, or `synth:SEED:COUNT[:SIZE]`.
    pub fn parse(s: &str) -> Result<Source, String> {
        let (kind, rest) = s.split_once(':').ok_or_else(|| format!("`{s}`: expected KIND:ARG, e.g. egosiam:DIR"))?;
        let dir = || -> Result<PathBuf, String> {
            if rest.is_empty() {
                Err(format!("`{s}`: the folder is missing after `{kind}:`"))
            } else {
                Ok(PathBuf::from(rest))
            }
        };
        match kind {
            "egosiam" => Ok(Source::EgoSiam(dir()?)),
            "ganerated" => Ok(Source::Ganerated(dir()?)),
            "egodexter" => Ok(Source::EgoDexter(dir()?)),
            "freihand" => Ok(Source::FreiHand(dir()?)),
            "gun71" => Ok(Source::Gun71(dir()?)),
            "synth" => {
                let parts: Vec<&str> = rest.split(':').collect();
                let num = |i: usize, d: u64| -> Result<u64, String> {
                    parts.get(i).map_or(Ok(d), |v| v.parse().map_err(|_| format!("`{s}`: `{v}` is not a number")))
                };
                Ok(Source::Synthetic { seed: num(0, 1)?, count: num(1, 256)? as usize, size: num(2, 256)? as u32 })
            }
            other => Err(format!("`{other}` is not a dataset kind (one of {SOURCE_KINDS})")),
        }
    }

    /// Whether `--subset` means something for this source.
    pub fn has_subsets(&self) -> bool {
        matches!(self, Source::Synthetic { .. } | Source::EgoSiam(_) | Source::Ganerated(_))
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

impl Subset {
    pub fn name(self) -> &'static str {
        match self {
            Subset::WithObject => "withObject",
            Subset::NoObject => "noObject",
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{0}: no frame could be evaluated")]
    Empty(String),
    #[error("{0}")]
    Usage(String),
    #[error("{}: cannot write the card: {source}", path.display())]
    CardWrite { path: PathBuf, source: std::io::Error },
}

/// Metric names that `--record-card NAME` writes: a name of letters, digits, `_` and `-`,
/// so that `NAME.with_object.auc_2d_0_30px` reads back as one figure of one measurement.
pub fn check_record_name(name: &str) -> Result<(), EvalError> {
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
        return Err(EvalError::Usage(format!(
            "--record-card `{name}`: use letters, digits, `_` and `-` only (e.g. heldout_renders)"
        )));
    }
    Ok(())
}

/// The figures of a keypoint evaluation under `NAME.SUBSET.` (`with_object`, `no_object`,
/// or `all` without a subset), as the shipped cards name them.
pub fn keypoint_metrics(name: &str, r: &EvalReport) -> Vec<(String, f64)> {
    let subset = match r.subset {
        Some("withObject") => "with_object",
        Some("noObject") => "no_object",
        _ => "all",
    };
    let key = |k: &str| format!("{name}.{subset}.{k}");
    let mut m = vec![
        (key("auc_2d_0_30px"), f64::from(r.auc_2d)),
        (key("mean_2d_px"), f64::from(r.mean_2d_px)),
        (key("frames"), r.frames as f64),
    ];
    if let Some(v) = r.mean_3d_mm {
        m.push((key("mean_3d_mm"), f64::from(v)));
    }
    if let Some(v) = r.auc_3d {
        m.push((key("auc_3d_0_50mm"), f64::from(v)));
    }
    m
}

/// The figures of a grasp evaluation under `NAME.`, for the classifier's card.
pub fn grasp_metrics(name: &str, r: &GraspEvalReport) -> Vec<(String, f64)> {
    let key = |k: &str| format!("{name}.{k}");
    let mut m = vec![
        (key("accuracy_17"), f64::from(r.accuracy_17)),
        (key("frames"), r.frames as f64),
        (key("no_hand_frames"), r.no_hand_frames as f64),
    ];
    if let Some(v) = r.accuracy_33 {
        m.push((key("accuracy_33"), f64::from(v)));
    }
    m
}

/// Writes `metrics` into the card beside `model`, keeping every other field and figure, so
/// that a shipped card's measured figures come from a command and not from an editor. The
/// card is written to a temporary file and renamed over the old one: an interrupted write
/// leaves the old card whole. Returns the card's path.
pub fn record_in_card(model: &Path, metrics: &[(String, f64)]) -> Result<PathBuf, EvalError> {
    let mut card = egograsp::model::load_card(model)?;
    for (k, v) in metrics {
        card.metrics.insert(k.clone(), *v);
    }
    let path = egograsp::model::card_path(model);
    let tmp = path.with_extension("json.tmp");
    let write = |p: &Path| -> std::io::Result<()> {
        use std::io::Write;
        let mut f = std::fs::File::create(p)?;
        f.write_all(card.to_json().as_bytes())?;
        f.sync_all()
    };
    if let Err(source) = write(&tmp).and_then(|()| std::fs::rename(&tmp, &path)) {
        let _ = std::fs::remove_file(&tmp);
        return Err(EvalError::CardWrite { path, source });
    }
    Ok(path)
}

/// Fewer labelled joints in view than this (EgoDexter's fingertips, GUN-71's none) and the
/// crop comes from the device's own hand detection instead of the labels.
pub const MIN_JOINTS_FOR_LABEL_CROP: usize = 11;

/// Runs the keypoint model on `a` the way evaluation does: on the labels' square when the
/// frame has enough labelled joints, else through the device's detection over the whole
/// image. A left hand goes through a mirrored crop, as on the device.
pub fn estimate_frame(
    est: &mut KeypointEstimator,
    a: &Annotated,
    scratch: &mut HandEstimate,
    out: &mut HandEstimate,
) -> Result<(), ModelError> {
    estimate_frame_framed(est, a, 1.0, scratch, out)
}

/// `estimate_frame` with the labels' square scaled by `crop_scale` about its centre (1 is the
/// training framing; `eval --crop-scale`).
pub fn estimate_frame_framed(
    est: &mut KeypointEstimator,
    a: &Annotated,
    crop_scale: f32,
    scratch: &mut HandEstimate,
    out: &mut HandEstimate,
) -> Result<(), ModelError> {
    let (w, h) = a.rgb.dimensions();
    let view = RgbView { data: a.rgb.as_raw(), width: w as usize, height: h as usize };
    if has_label_crop(a) {
        est.estimate(view, &gt_crop_scaled(a, est.input_size(), crop_scale), out)
    } else {
        egograsp::pipeline::detect_still(est, view, a.left_hand, scratch, out).map(|_| ())
    }
}

/// Whether `estimate_frame` crops `a` on its labels (else it searches the whole image).
pub fn has_label_crop(a: &Annotated) -> bool {
    a.in_view.iter().filter(|&&v| v).count() >= MIN_JOINTS_FOR_LABEL_CROP
}

/// 3-D errors (mm) of `pred_mm` (wrist-relative) against the labelled joints of `a`:
/// wrist-relative where the wrist is labelled, else after moving the prediction's centroid
/// onto the labels' centroid over the labelled joints (EgoDexter's fingertips). None with
/// fewer than two usable joints.
pub fn errors_3d(a: &Annotated, pred_mm: &[[f32; 3]; NUM_JOINTS]) -> Option<([f32; NUM_JOINTS], [bool; NUM_JOINTS])> {
    let g3 = a.joints_3d_mm.as_ref()?;
    let mut valid = a.labelled_3d;
    let offset: [f32; 3] = if valid[WRIST] {
        valid[WRIST] = false;
        g3[WRIST]
    } else {
        let n = valid.iter().filter(|&&v| v).count();
        if n < 2 {
            return None;
        }
        let mut o = [0.0f32; 3];
        for j in (0..NUM_JOINTS).filter(|&j| valid[j]) {
            for c in 0..3 {
                o[c] += (g3[j][c] - pred_mm[j][c]) / n as f32;
            }
        }
        o
    };
    if !valid.iter().any(|&v| v) {
        return None;
    }
    // Both alignments move the wrist-relative prediction by `offset` onto the labels.
    let e = std::array::from_fn(|j| (0..3).map(|c| (pred_mm[j][c] + offset[c] - g3[j][c]).powi(2)).sum::<f32>().sqrt());
    Some((e, valid))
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
    /// The labels' square was scaled by this about its centre (`eval --crop-scale`); absent
    /// at 1, the training framing.
    #[serde(skip_serializing_if = "is_one")]
    pub crop_scale: f32,
}

fn is_one(v: &f32) -> bool {
    *v == 1.0
}

/// One evaluated frame, for looking at where a model fails (`eval --frames-out`): in the
/// dataset's image pixels, joints not in view as null.
#[derive(Debug, Clone, Serialize)]
pub struct FrameRecord {
    /// The frame's position in the order `for_each_frame` visits them.
    pub index: usize,
    pub left_hand: bool,
    pub mean_2d_px: f32,
    pub mean_3d_mm: Option<f32>,
    pub confidence: f32,
    pub predicted_2d_px: Vec<[f32; 2]>,
    pub labelled_2d_px: Vec<Option<[f32; 2]>>,
}

/// Evaluates `model` on `source`. With `subset` None a paired synthetic or Ego-Siam source
/// gives its with-object images, and GANerated both of its folders.
pub fn evaluate(model: &Path, source: &Source, subset: Option<Subset>) -> Result<EvalReport, EvalError> {
    evaluate_frames(model, source, subset).map(|(r, _)| r)
}

/// `evaluate`, with every scored frame's record.
pub fn evaluate_frames(
    model: &Path,
    source: &Source,
    subset: Option<Subset>,
) -> Result<(EvalReport, Vec<FrameRecord>), EvalError> {
    evaluate_frames_framed(model, source, subset, 1.0)
}

/// `evaluate_frames` with every labels' square scaled by `crop_scale` (`eval --crop-scale`):
/// how much the model depends on the framing it was trained with. Frames cropped by the
/// device's search (no labels) are searched as always.
pub fn evaluate_frames_framed(
    model: &Path,
    source: &Source,
    subset: Option<Subset>,
    crop_scale: f32,
) -> Result<(EvalReport, Vec<FrameRecord>), EvalError> {
    if !(crop_scale.is_finite() && crop_scale > 0.0) {
        return Err(EvalError::Usage(format!(
            "--crop-scale {crop_scale}: give a positive number (1 is the training framing)"
        )));
    }
    let mut records = Vec::new();
    let mut est = KeypointEstimator::new(LoadedModel::load(model)?)?;
    let mut e2 = ErrorSet::new();
    let mut e3 = ErrorSet::new();
    let mut skipped = 0usize;
    let mut frames = 0usize;
    let (mut out, mut scratch) = (HandEstimate::default(), HandEstimate::default());
    let mut score = |a: &Annotated, est: &mut KeypointEstimator| -> Result<(), EvalError> {
        if !a.in_view.iter().any(|&v| v) {
            return Ok(());
        }
        estimate_frame_framed(est, a, crop_scale, &mut scratch, &mut out)?;
        let errs: [f32; NUM_JOINTS] = std::array::from_fn(|j| {
            let (p, g) = (out.keypoints[j].xy_px, a.joints_2d_px[j]);
            ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2)).sqrt()
        });
        e2.add_frame(&errs, &a.in_view);
        let mut mean_3d_mm = None;
        if let Some((e, valid)) = errors_3d(a, &out.joints_mm) {
            e3.add_frame(&e, &valid);
            let n = valid.iter().filter(|&&v| v).count();
            mean_3d_mm = Some((0..NUM_JOINTS).filter(|&j| valid[j]).map(|j| e[j]).sum::<f32>() / n.max(1) as f32);
        }
        let n2 = a.in_view.iter().filter(|&&v| v).count();
        records.push(FrameRecord {
            index: frames,
            left_hand: a.left_hand,
            mean_2d_px: (0..NUM_JOINTS).filter(|&j| a.in_view[j]).map(|j| errs[j]).sum::<f32>() / n2.max(1) as f32,
            mean_3d_mm,
            confidence: out.mean_confidence(),
            predicted_2d_px: out.keypoints.iter().map(|k| k.xy_px).collect(),
            labelled_2d_px: (0..NUM_JOINTS).map(|j| a.in_view[j].then_some(a.joints_2d_px[j])).collect(),
        });
        frames += 1;
        Ok(())
    };
    let name = for_each_frame(source, subset, &mut skipped, |a| score(a, &mut est))?;
    let c2 = e2.curve(ThresholdRange::PX_0_30).ok_or_else(|| EvalError::Empty(name.clone()))?;
    let c3 = e3.curve(ThresholdRange::MM_0_50);
    let report = EvalReport {
        model: model.display().to_string(),
        dataset: name,
        subset: subset.map(Subset::name),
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
        crop_scale,
    };
    Ok((report, records))
}

/// The 2-D PCK curve as a PNG.
pub fn plot_pck(report: &EvalReport, path: &Path) -> Result<(), image::ImageError> {
    use crate::train::plot::{PALETTE, Series, line_plot};
    let pts = report.pck_2d_thresholds_px.iter().copied().zip(report.pck_2d.iter().copied()).collect();
    line_plot(path, &[Series { name: "2-D PCK".into(), points: pts, colour: PALETTE[0] }], Some((0.0, 1.0)))
}

/// Calls `f` on every frame of `source` (see `evaluate` for `subset`), counting frames
/// whose image cannot be read or decoded in `skipped`. Returns the source's name.
pub fn for_each_frame(
    source: &Source,
    subset: Option<Subset>,
    skipped: &mut usize,
    mut f: impl FnMut(&Annotated) -> Result<(), EvalError>,
) -> Result<String, EvalError> {
    if subset.is_some() && !source.has_subsets() {
        return Err(EvalError::Usage(format!(
            "--subset: {} has no noObject/withObject subsets (only synth, egosiam and ganerated do)",
            source_name(source)
        )));
    }
    let with_object = subset != Some(Subset::NoObject);
    let mut public = |images: Vec<crate::dataset::public::LabelledImage>, skipped: &mut usize| {
        for l in &images {
            match l.load() {
                Ok(a) => f(&a)?,
                Err(e @ (DatasetError::Image { .. } | DatasetError::Io { .. })) => {
                    log::warn!("skipped: {e}");
                    *skipped += 1;
                }
                Err(e) => return Err(EvalError::Dataset(e)),
            }
        }
        Ok(())
    };
    match source {
        Source::Synthetic { seed, count, size } => {
            for i in 0..*count as u64 {
                f(&synthetic_view(*seed, i, *size, with_object))?;
            }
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
                let rgb = match crate::dataset::public::decode_rgb(&path) {
                    Ok(img) => img,
                    Err(e) => {
                        log::warn!("skipped: {e}");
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
                    labelled_3d: [true; NUM_JOINTS],
                    in_view: std::array::from_fn(|j| truth.visibility[j] != crate::synth::scene::Visibility::OutOfView),
                    left_hand: false,
                    feix: egograsp::taxonomy::Feix::new(fr.feix).ok(),
                };
                f(&a)?;
            }
        }
        Source::Ganerated(dir) => {
            let subsets: &[&str] = match subset {
                None => &[],
                Some(s) => &[s.name()],
            };
            public(crate::dataset::ganerated::read(dir, subsets)?, skipped)?;
        }
        Source::EgoDexter(dir) => public(crate::dataset::egodexter::read(dir)?, skipped)?,
        Source::FreiHand(dir) => public(crate::dataset::freihand::read(dir)?, skipped)?,
        Source::Gun71(dir) => public(crate::dataset::gun71::read(dir)?.into_iter().map(|(l, _)| l).collect(), skipped)?,
    }
    Ok(source_name(source))
}

/// `KIND:ARG` as the user would write it.
pub fn source_name(source: &Source) -> String {
    match source {
        Source::Synthetic { seed, count, size } => format!("synth:{seed}:{count}:{size}"),
        Source::EgoSiam(d) => format!("egosiam:{}", d.display()),
        Source::Ganerated(d) => format!("ganerated:{}", d.display()),
        Source::EgoDexter(d) => format!("egodexter:{}", d.display()),
        Source::FreiHand(d) => format!("freihand:{}", d.display()),
        Source::Gun71(d) => format!("gun71:{}", d.display()),
    }
}

/// The crop the evaluation feeds the model: the ground-truth joints' square with the
/// training margin, mirrored for a left hand.
pub fn gt_crop(a: &Annotated, input_size: usize) -> CropTransform {
    gt_crop_scaled(a, input_size, 1.0)
}

/// `gt_crop` with the square's side multiplied by `scale` about the same centre.
pub fn gt_crop_scaled(a: &Annotated, input_size: usize, scale: f32) -> CropTransform {
    let (centre, side) = hand_square(&a.joints_2d_px, &a.in_view, CROP_MARGIN);
    egograsp::pipeline::Square { cx: centre[0], cy: centre[1], side: side * scale }.crop(input_size, a.left_hand)
}

/// Where `grasp eval` takes the 3-D pose it classifies from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PoseSource {
    /// The keypoint model's estimate (the device's way).
    Model,
    /// The frame's labelled 3-D joints: the classifier alone, an upper bound for the keypoints.
    Labels,
}

/// What `egograsp-host grasp eval --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct GraspEvalReport {
    /// The keypoint model, or `labels` when the labelled poses were classified.
    pub model: String,
    pub classifier: String,
    pub dataset: String,
    pub poses: PoseSource,
    pub frames: usize,
    pub skipped_frames: usize,
    /// Frames whose label is outside Feix's 33 (GUN-71's classes 34..=73), not scored.
    pub outside_feix_frames: usize,
    /// Frames where the detector (when one is given) found no hand: scored as misses.
    pub no_hand_frames: usize,
    /// How the scored frames' hands were found: the labels' square, the detector, the
    /// keypoint model's window search (all 0 for `poses: labels`).
    pub label_crop_frames: usize,
    pub detector_frames: usize,
    pub search_frames: usize,
    /// Frames without a full 3-D label, skipped under `poses: labels`.
    pub unlabelled_pose_frames: usize,
    pub accuracy_33: Option<f32>,
    pub accuracy_17: f32,
    pub report: crate::train::grasp::GraspReport,
}

/// Grasp accuracy of keypoint model + classifier on labelled frames. A Feix-33 classifier
/// is also scored on the 17 Cutkosky classes through the taxonomy's map.
///
/// The hand: with `detector`, every frame's hand is found by it (the device's way,
/// `pipeline::detect_still_with`), labelled or not, and a frame where it finds none is
/// counted in `no_hand_frames` and scored as a miss. Without it, frames with enough labelled
/// joints are cropped on their labels' square and the others go through the window search.
///
/// `poses: Labels` classifies each frame's labelled 3-D joints instead (no keypoint model,
/// `model` may be None): what the classifier does with a perfect pose, so that the gap to
/// the model's figure is the keypoints' share of the error.
pub fn grasp_evaluate(
    model: Option<&Path>,
    classifier: &Path,
    source: &Source,
    detector: Option<(&Path, f32)>,
    poses: PoseSource,
) -> Result<GraspEvalReport, EvalError> {
    use egograsp::grasp::GraspClassifier;
    use egograsp::taxonomy::{Feix, Taxonomy};
    let mut est = match (poses, model) {
        (PoseSource::Model, Some(m)) => Some(KeypointEstimator::new(LoadedModel::load(m)?)?),
        (PoseSource::Model, None) => {
            return Err(EvalError::Usage(
                "grasp eval: a keypoint model is needed unless the poses are the labels".into(),
            ));
        }
        (PoseSource::Labels, _) if detector.is_some() => {
            return Err(EvalError::Usage(
                "grasp eval: --detector finds hands for the keypoint model; with --poses labels there is none".into(),
            ));
        }
        (PoseSource::Labels, _) => None,
    };
    let mut det = match (&est, detector) {
        (Some(_), Some((p, min_score))) => Some(egograsp::detector::HandDetector::load(p, min_score)?),
        _ => None,
    };
    let mut cls = GraspClassifier::new(LoadedModel::load(classifier)?)?;
    let taxonomy = cls.taxonomy;
    let mut probs = vec![0.0f32; taxonomy.num_classes()];
    let (mut pred, mut truth, mut pred17, mut truth17) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut skipped, mut outside, mut no_hand, mut unlabelled) = (0usize, 0usize, 0usize, 0usize);
    let (mut by_labels, mut by_detector, mut by_search) = (0usize, 0usize, 0usize);
    let (mut out, mut scratch) = (HandEstimate::default(), HandEstimate::default());
    let name = for_each_frame(source, None, &mut skipped, |a| {
        let Some(feix) = a.feix else {
            outside += 1;
            return Ok(());
        };
        let mut left = a.left_hand;
        match (est.as_mut(), det.as_mut()) {
            (None, _) => match a.joints_3d_mm {
                Some(j3) if a.labelled_3d.iter().all(|&l| l) => out.joints_mm = j3,
                _ => {
                    unlabelled += 1;
                    return Ok(());
                }
            },
            (Some(est), Some(d)) => {
                let (w, h) = a.rgb.dimensions();
                let view = RgbView { data: a.rgb.as_raw(), width: w as usize, height: h as usize };
                match egograsp::pipeline::detect_still_with(d, est, view, Some(a.left_hand), &mut out)? {
                    Some(side) => {
                        left = side;
                        by_detector += 1;
                    }
                    None => {
                        // No hand found: a miss (a class no label has), not a skipped frame.
                        no_hand += 1;
                        pred.push(usize::MAX);
                        truth.push(crate::train::grasp::class_of(feix, taxonomy));
                        pred17.push(usize::MAX);
                        truth17.push(feix.cutkosky().index());
                        return Ok(());
                    }
                }
            }
            (Some(est), None) => {
                if has_label_crop(a) {
                    by_labels += 1;
                } else {
                    by_search += 1;
                }
                estimate_frame(est, a, &mut scratch, &mut out)?
            }
        }
        if !cls.classify_side(&out.joints_mm, left, &mut probs)? {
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
        model: match (poses, model) {
            (PoseSource::Model, Some(m)) => m.display().to_string(),
            _ => "labels".into(),
        },
        classifier: classifier.display().to_string(),
        dataset: name,
        poses,
        frames: truth.len(),
        skipped_frames: skipped,
        outside_feix_frames: outside,
        no_hand_frames: no_hand,
        label_crop_frames: by_labels,
        detector_frames: by_detector,
        search_frames: by_search,
        unlabelled_pose_frames: unlabelled,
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
                let a = &synthetic_view(seed, i, size, i % 2 == 0);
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
