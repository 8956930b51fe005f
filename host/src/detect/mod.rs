//! The full-frame hand detector: rendered training frames (`frames`), the network and its
//! loss (`net`), training, int8 export with a card, and evaluation through the device's own
//! `egograsp::detector` (tract) on held-out renders and on labelled full frames on disk.

pub mod frames;
pub mod net;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::Device;
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::rng::Rng;
use crate::synth::look::Assets;
use crate::train::export::{CALIBRATION_QUANTILES, ExportError, calibrate_quantiles, run_tract_hw};
use egograsp::contract::{
    CARD_FORMAT_VERSION, ChannelOrder, InputSpec, ModelCard, ModelKind, OutputRole, OutputSpec, Precision, Provenance,
};
use egograsp::detector::{DET_CHANNELS, Detection, HandDetector, Letterbox, MAX_DETECTIONS, fill_input};
use egograsp::preprocess::{Normalisation, RgbView};
use egograsp::skeleton::NUM_JOINTS;
use frames::{DetFrame, FRAME_H, FRAME_W, HandBox};
use net::{DetBatch, DetConfig, DetNet};

/// Why a detector command failed.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error(transparent)]
    Export(#[from] ExportError),
    #[error(transparent)]
    Model(#[from] egograsp::model::ModelError),
    #[error("{}: {message}", path.display())]
    Labels { path: PathBuf, message: String },
    #[error(transparent)]
    Import(#[from] crate::train::import::ImportError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DetectError + '_ {
    move |source| DetectError::Io { path: path.to_path_buf(), source }
}

/// The normalisation of the detector's input (the keypoint model's, so one card field set).
pub fn normalisation() -> Normalisation {
    Normalisation::from_input(&input_spec(&DetConfig::small()))
}

fn input_spec(cfg: &DetConfig) -> InputSpec {
    InputSpec {
        name: "image".into(),
        shape: vec![1, 3, cfg.input_h, cfg.input_w],
        channel_order: Some(ChannelOrder::Rgb),
        pixel_scale: 1.0 / 255.0,
        mean: vec![crate::train::sample::PIXEL_MEAN; 3],
        std: vec![crate::train::sample::PIXEL_STD; 3],
    }
}

/// Seeds: training frames use the run's seed; validation, calibration and the held-out test
/// their own, with the held-out photographs and textures.
pub const VALIDATION_SEED: u64 = 0x7A11_DE7E;
pub const CALIBRATION_SEED: u64 = 0xCA11_DE7E;
pub const TEST_SEED: u64 = 0x7E57_DE7E;

/// A training run's settings, saved as `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetTrainConfig {
    pub net: DetConfig,
    pub seed: u64,
    /// Frames rendered once and augmented at every draw.
    pub frames: usize,
    pub steps: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    pub val_frames: usize,
    pub val_every: usize,
    /// The photographs' and textures' folder (its held-out fifth is never drawn).
    pub backgrounds: Option<PathBuf>,
    /// A run whose weights this one starts from (fresh optimiser and schedule).
    #[serde(default)]
    pub init_from: Option<PathBuf>,
    /// Share of the training frames in the classic look (`frames::render_frame_styled`);
    /// validation, calibration and test frames are always realistic. 0 in runs from before.
    #[serde(default, skip_serializing_if = "crate::train::is_zero")]
    pub classic_share: f64,
    /// Share of the training frames with a table top under the hands (`Assets::table`);
    /// validation, calibration and test frames have none. 0 in runs from before.
    #[serde(default, skip_serializing_if = "crate::train::is_zero")]
    pub table: f64,
    /// Share of the training frames without a hand (`frames::FrameMix`); validation,
    /// calibration and test frames keep the default quarter, as do runs from before.
    #[serde(default = "default_hand_free", skip_serializing_if = "is_default_hand_free")]
    pub hand_free_share: f64,
    /// Of the training frames with one hand, the share whose hand is aimed beyond the frame's
    /// edge so that only its forearm is in view (`frames::FrameMix::off_frame_share`); 0 in
    /// validation, calibration and test frames and in runs from before.
    #[serde(default, skip_serializing_if = "crate::train::is_zero")]
    pub off_frame_share: f64,
    /// f32 exports of the same network averaged with `init_from`'s (an f32 export too) into
    /// the starting weights, a uniform model soup; empty in runs from before.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub soup: Vec<PathBuf>,
    /// Box size and offset are learnt on the cells within this many cells of each hand's
    /// centre (`net::targets`), not only on the centre cell; 0 in runs from before.
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub reg_radius: usize,
    /// `init_from` (an f32 export) was made at another input size and its weights are carried
    /// to this network's; false in runs from before.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub init_other_size: bool,
    /// Weight of a GIoU term on the boxes at the centres (`net::giou_loss`), added to the L1
    /// on size and offset; 0 in runs from before.
    #[serde(default, skip_serializing_if = "crate::train::is_zero")]
    pub giou_weight: f64,
    /// Weight of the whole box term (the L1 on size and offset, and the GIoU term) against
    /// the centre maps' focal loss; 1 in runs from before (session 47).
    #[serde(default = "default_reg_weight", skip_serializing_if = "is_default_reg_weight")]
    pub reg_weight: f64,
    /// Training frames the batch norms are measured on when the weights come from an f32
    /// export (`init_from`, `soup`); 64 in runs from before (session 45).
    #[serde(default = "default_bn_frames", skip_serializing_if = "is_default_bn_frames")]
    pub bn_frames: usize,
    /// Every this many steps the weights are also kept in `snapshots/step-N/` under the run's
    /// folder, each a run folder of its own that `export` reads, so that one run's late
    /// weights can be averaged (`soup`) as separate runs' are; 0 (none) in runs from before.
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub snapshot_every: usize,
}

impl DetTrainConfig {
    /// How this run draws its training frames.
    pub fn frame_mix(&self) -> frames::FrameMix {
        frames::FrameMix {
            classic_share: self.classic_share,
            hand_free_share: self.hand_free_share,
            off_frame_share: self.off_frame_share,
        }
    }
}

/// `DetTrainConfig::bn_frames` of every run before the option.
pub const DEFAULT_BN_FRAMES: usize = 64;

fn default_bn_frames() -> usize {
    DEFAULT_BN_FRAMES
}

fn is_default_bn_frames(v: &usize) -> bool {
    *v == DEFAULT_BN_FRAMES
}

fn default_reg_weight() -> f64 {
    1.0
}

fn is_default_reg_weight(v: &f64) -> bool {
    *v == 1.0
}

fn is_zero_usize(v: &usize) -> bool {
    *v == 0
}

fn default_hand_free() -> f64 {
    frames::FrameMix::HAND_FREE_SHARE
}

fn is_default_hand_free(v: &f64) -> bool {
    *v == frames::FrameMix::HAND_FREE_SHARE
}

/// Loads the backgrounds folder split into (training, held-out) assets.
pub fn load_assets(dir: Option<&Path>) -> Result<(Arc<Assets>, Arc<Assets>), DetectError> {
    match dir {
        Some(d) => {
            let (a, b) = frames::split_assets(crate::train::sample::load_named_backgrounds(d)?);
            Ok((Arc::new(a), Arc::new(b)))
        }
        None => Ok((Arc::new(Assets::default()), Arc::new(Assets::default()))),
    }
}

/// One augmented training image: a random zoom (crop) of the frame, a mirror that swaps the
/// hands' sides, colour jitter; letterboxed into the input the device's way.
/// Returns the input, the boxes in the (cropped) image's pixels and that image's size.
pub fn augmented(
    frame: &DetFrame,
    cfg: &DetConfig,
    rng: &mut Rng,
    augment: bool,
) -> (Vec<f32>, Vec<HandBox>, [usize; 2]) {
    let (fw, fh) = frame.rgb.dimensions();
    let mut img = frame.rgb.clone();
    let mut boxes = frame.hands.clone();
    if augment && rng.f64() < 0.5 {
        image::imageops::flip_horizontal_in_place(&mut img);
        boxes = boxes.iter().map(|b| b.mirrored(fw)).collect();
    }
    if augment && rng.f64() < 0.5 {
        let z = rng.range(1.0, 1.7);
        let (cw, ch) = ((f64::from(fw) / z) as u32, (f64::from(fh) / z) as u32);
        let x0 = rng.below((fw - cw + 1) as usize) as u32;
        let y0 = rng.below((fh - ch + 1) as usize) as u32;
        img = image::imageops::crop_imm(&img, x0, y0, cw, ch).to_image();
        boxes = boxes
            .iter()
            .filter_map(|b| {
                let j = [[b.x0 - x0 as f32, b.y0 - y0 as f32], [b.x1 - x0 as f32, b.y1 - y0 as f32]];
                let full = b.size()[0] * b.size()[1];
                let mut c = HandBox::of_joints(&j, cw, ch, b.left)?;
                c.ignore |= b.ignore || c.size()[0] * c.size()[1] < 0.5 * full;
                Some(c)
            })
            .collect();
    }
    let size = [img.width() as usize, img.height() as usize];
    let x = input_of(&img, cfg);
    let x = if augment {
        let contrast = rng.range(0.7, 1.3) as f32;
        let gain: [f32; 3] = std::array::from_fn(|_| rng.range(-0.25, 0.25) as f32);
        let plane = cfg.input_w * cfg.input_h;
        x.iter().enumerate().map(|(i, v)| v * contrast + gain[i / plane]).collect()
    } else {
        x
    };
    (x, boxes, size)
}

/// The normalised input of an image (letterboxed, area-averaged): the device's `fill_input`.
pub fn input_of(img: &RgbImage, cfg: &DetConfig) -> Vec<f32> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let lb = Letterbox::fit(w, h, cfg.input_w, cfg.input_h);
    let mut out = vec![0.0; 3 * cfg.input_w * cfg.input_h];
    let view = RgbView { data: img.as_raw(), width: w, height: h };
    fill_input(view, &lb, cfg.input_w, cfg.input_h, &normalisation(), &mut out);
    out
}

/// Detection figures over a set of frames.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct DetScores {
    pub frames: usize,
    pub hands: usize,
    /// Hands matched by a detection at IoU ≥ 0.5 (one detection per hand, strongest first).
    pub recall_iou50: f64,
    /// Hands that some detection overlaps at IoU ≥ 0.3: found, if loosely boxed. The gap to
    /// `recall_iou50` is the localisation's share of the misses, the rest the score's.
    #[serde(default)]
    pub recall_iou30: f64,
    /// Of the matched hands, the share whose side (left / right) is right.
    pub side_accuracy: f64,
    /// Mean IoU of the matched hands.
    pub mean_iou: f64,
    /// Detections that match no hand, over all detections.
    pub false_detection_share: f64,
    pub hand_free_frames: usize,
    /// Hand-free frames with at least one detection.
    pub hand_free_frames_with_detection: usize,
    pub min_score: f32,
    /// Recall by the hand's size: the box's longer side over the frame's width, in the bins
    /// of `SIZE_BINS` (where the misses are; session 42).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub recall_by_size: Vec<SizeRecall>,
    /// Recall by how many of the hand's joints the object, the scenery or the forearm hides
    /// (`HandBox::hidden_joints`), in the bins
    /// of `OCCLUSION_BINS`; rendered frames only (session 45).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub recall_by_occlusion: Vec<OcclusionRecall>,
}

/// Upper edges of the size bins of `DetScores::recall_by_size` (box's longer side over the
/// frame's width); the last bin is open.
pub const SIZE_BINS: [f32; 3] = [0.1, 0.2, 0.35];

/// Recall of the hands of one size bin.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct SizeRecall {
    /// The bin's lower and upper edge (the last one's upper edge is infinite, written as 10).
    pub longer_side_over_width: [f32; 2],
    pub hands: usize,
    pub recall_iou50: f64,
    pub recall_iou30: f64,
}

/// Upper edges (exclusive) of the bins of `DetScores::recall_by_occlusion`, in joints hidden
/// by the object, the scenery or the forearm (of 21): under a quarter, under a half, the rest.
pub const OCCLUSION_BINS: [u8; 2] = [5, 11];

/// Recall of the hands of one occlusion bin.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct OcclusionRecall {
    /// The bin's first and last count of hidden joints.
    pub hidden_joints: [u8; 2],
    pub hands: usize,
    pub recall_iou50: f64,
    pub recall_iou30: f64,
}

/// Running counts behind `DetScores`.
#[derive(Debug, Clone, Default)]
pub struct Tally {
    frames: usize,
    hands: usize,
    matched: usize,
    loose: usize,
    side_ok: usize,
    iou_sum: f64,
    detections: usize,
    unmatched: usize,
    free: usize,
    free_hit: usize,
    /// Per size bin: hands, matched at 0.5, overlapped at 0.3.
    by_size: [[usize; 3]; SIZE_BINS.len() + 1],
    /// The same per occlusion bin, for hands whose occlusion is known.
    by_occlusion: [[usize; 3]; OCCLUSION_BINS.len() + 1],
}

fn size_bin(h: &Detection, frame_w: usize) -> usize {
    let share = h.w.max(h.h) / (frame_w.max(1) as f32);
    SIZE_BINS.iter().position(|&edge| share < edge).unwrap_or(SIZE_BINS.len())
}

impl Tally {
    /// Adds one frame: its labelled hands (ignored ones are neither found nor missed) and the
    /// detections, on a frame `frame_w` pixels wide.
    pub fn add(&mut self, hands: &[HandBox], dets: &[Detection], frame_w: usize) {
        self.frames += 1;
        let wanted: Vec<Detection> = hands.iter().filter(|h| !h.ignore).map(|h| h.as_detection()).collect();
        let hidden: Vec<Option<u8>> = hands.iter().filter(|h| !h.ignore).map(|h| h.hidden_joints).collect();
        let ignored: Vec<Detection> = hands.iter().filter(|h| h.ignore).map(|h| h.as_detection()).collect();
        if hands.is_empty() {
            self.free += 1;
            if !dets.is_empty() {
                self.free_hit += 1;
            }
        }
        self.hands += wanted.len();
        let loose: Vec<bool> = wanted.iter().map(|h| dets.iter().any(|d| d.iou(h) >= 0.3)).collect();
        self.loose += loose.iter().filter(|&&l| l).count();
        let mut taken = vec![false; wanted.len()];
        for d in dets {
            let best = wanted
                .iter()
                .enumerate()
                .filter(|(i, _)| !taken[*i])
                .map(|(i, h)| (i, d.iou(h)))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            match best {
                Some((i, iou)) if iou >= 0.5 => {
                    taken[i] = true;
                    self.matched += 1;
                    self.iou_sum += f64::from(iou);
                    if d.left == wanted[i].left {
                        self.side_ok += 1;
                    }
                    self.detections += 1;
                }
                _ => {
                    // A box on a hand cut off at the border is neither right nor wrong.
                    if !ignored.iter().any(|h| d.iou(h) >= 0.3) {
                        self.detections += 1;
                        self.unmatched += 1;
                    }
                }
            }
        }
        for (i, h) in wanted.iter().enumerate() {
            if let Some(bin) = self.by_size.get_mut(size_bin(h, frame_w)) {
                bin[0] += 1;
                bin[1] += usize::from(taken[i]);
                bin[2] += usize::from(loose[i]);
            }
            if let Some(n) = hidden[i] {
                let k = OCCLUSION_BINS.iter().position(|&edge| n < edge).unwrap_or(OCCLUSION_BINS.len());
                if let Some(bin) = self.by_occlusion.get_mut(k) {
                    bin[0] += 1;
                    bin[1] += usize::from(taken[i]);
                    bin[2] += usize::from(loose[i]);
                }
            }
        }
    }

    pub fn scores(&self, min_score: f32) -> DetScores {
        let r = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
        DetScores {
            frames: self.frames,
            hands: self.hands,
            recall_iou50: r(self.matched, self.hands),
            recall_iou30: r(self.loose, self.hands),
            side_accuracy: r(self.side_ok, self.matched),
            mean_iou: if self.matched > 0 { self.iou_sum / self.matched as f64 } else { 0.0 },
            false_detection_share: r(self.unmatched, self.detections),
            hand_free_frames: self.free,
            hand_free_frames_with_detection: self.free_hit,
            min_score,
            recall_by_size: self
                .by_size
                .iter()
                .enumerate()
                .map(|(k, &[hands, matched, loose])| SizeRecall {
                    longer_side_over_width: [
                        if k == 0 { 0.0 } else { SIZE_BINS[k - 1] },
                        SIZE_BINS.get(k).copied().unwrap_or(10.0),
                    ],
                    hands,
                    recall_iou50: r(matched, hands),
                    recall_iou30: r(loose, hands),
                })
                .collect(),
            recall_by_occlusion: if self.by_occlusion.iter().all(|b| b[0] == 0) {
                Vec::new()
            } else {
                self.by_occlusion
                    .iter()
                    .enumerate()
                    .map(|(k, &[hands, matched, loose])| OcclusionRecall {
                        hidden_joints: [
                            if k == 0 { 0 } else { OCCLUSION_BINS[k - 1] },
                            OCCLUSION_BINS.get(k).map_or(NUM_JOINTS as u8, |e| e - 1),
                        ],
                        hands,
                        recall_iou50: r(matched, hands),
                        recall_iou30: r(loose, hands),
                    })
                    .collect()
            },
        }
    }
}

/// Scores of the burn network on prepared (input, boxes) pairs of `frame_w x frame_h` frames.
fn score_net(
    net: &DetNet,
    cfg: &DetConfig,
    set: &[(Vec<f32>, Vec<HandBox>, [usize; 2])],
    min_score: f32,
    device: &Device,
) -> DetScores {
    let (gw, gh) = cfg.grid();
    let mut tally = Tally::default();
    for chunk in set.chunks(16) {
        let images: Vec<f32> = chunk.iter().flat_map(|c| c.0.iter().copied()).collect();
        let out = net::predict(net, cfg, &images, chunk.len(), device);
        let per = DET_CHANNELS * gw * gh;
        for (k, (_, boxes, [w, h])) in chunk.iter().enumerate() {
            let lb = Letterbox::fit(*w, *h, cfg.input_w, cfg.input_h);
            let mut dets: heapless::Vec<Detection, MAX_DETECTIONS> = heapless::Vec::new();
            let Some(o) = out.get(k * per..(k + 1) * per) else { continue };
            egograsp::detector::decode(o, gw, gh, DetConfig::STRIDE as f32, &lb, min_score, &mut dets);
            tally.add(boxes, &dets, *w);
        }
    }
    tally.scores(min_score)
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum DetLogLine {
    Train { step: usize, loss: f32, heat_loss: f32, reg_loss: f32, learning_rate: f64, images_per_sec: f32 },
    Val { step: usize, scores: DetScores },
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct DetState {
    step: usize,
}

/// Writes a run folder: its config, weights and step, and the optimiser where the folder is a
/// checkpoint that resumes (`None` for a snapshot, which is exported or averaged, never
/// resumed). The weights go through `valid()`, which folds the batch norms' last update into
/// their running statistics: a record taken straight from the training net is one update behind.
fn save(
    dir: &Path,
    cfg: &DetTrainConfig,
    net: &DetNet,
    optim: Option<&burn::optim::ModuleOptimizer>,
    step: usize,
) -> Result<(), DetectError> {
    let write = |name: &str, bytes: &[u8]| -> Result<(), DetectError> {
        crate::train::write_replacing(dir, name, bytes).map_err(|(path, source)| DetectError::Io { path, source })
    };
    let ck = |e: burn::store::RecordError| DetectError::Checkpoint { path: dir.into(), message: e.to_string() };
    write("config.json", serde_json::to_string_pretty(cfg).unwrap_or_default().as_bytes())?;
    write("model.bpk", &net.valid().into_record().into_bytes().map_err(ck)?)?;
    if let Some(optim) = optim {
        write("optimizer.bpk", &optim.into_bytes().map_err(ck)?)?;
    }
    write("state.json", serde_json::to_string(&DetState { step }).unwrap_or_default().as_bytes())
}

/// The folder `train` keeps the weights of `step` in when `snapshot_every` asks for them.
pub fn snapshot_dir(run: &Path, step: usize) -> PathBuf {
    run.join("snapshots").join(format!("step-{step}"))
}

/// Writes the weights of `step` as a run folder `export` reads. Its `state.json` says where
/// it stopped, so that its card tells the truth about the weights.
fn save_snapshot(run: &Path, cfg: &DetTrainConfig, net: &DetNet, step: usize) -> Result<PathBuf, DetectError> {
    let dir = snapshot_dir(run, step);
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    save(&dir, &DetTrainConfig { snapshot_every: 0, ..cfg.clone() }, net, None, step)?;
    Ok(dir)
}

/// Reads a run's configuration.
pub fn read_config(dir: &Path) -> Result<DetTrainConfig, DetectError> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    serde_json::from_str(&text).map_err(|e| DetectError::Checkpoint { path, message: e.to_string() })
}

fn read_step(dir: &Path) -> Result<usize, DetectError> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    serde_json::from_str::<DetState>(&text)
        .map(|s| s.step)
        .map_err(|e| DetectError::Checkpoint { path, message: e.to_string() })
}

/// Loads a run's network.
pub fn load_net(dir: &Path, cfg: &DetConfig, device: &Device) -> Result<DetNet, DetectError> {
    let path = dir.join("model.bpk");
    let bytes = std::fs::read(&path).map_err(io(&path))?;
    let record = burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| DetectError::Checkpoint { path: path.clone(), message: e.to_string() })?;
    DetNet::new(cfg, device)
        .try_load_record(record)
        .map_err(|e| DetectError::Checkpoint { path, message: format!("does not fit {}: {e}", cfg.name) })
}

/// Learning rate: linear warm-up over 3 % of the steps, cosine to 5 % of the peak.
fn lr_at(cfg: &DetTrainConfig, step: usize) -> f64 {
    let warm = (cfg.steps / 33).max(1);
    if step < warm {
        return cfg.learning_rate * (step + 1) as f64 / warm as f64;
    }
    let t = (step - warm) as f64 / (cfg.steps - warm).max(1) as f64;
    cfg.learning_rate * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
}

/// Held-out frames as validation and tests see them: every second one mirrored (left hands).
fn held_out_frames(seed: u64, count: usize, assets: &Arc<Assets>, workers: usize) -> Vec<DetFrame> {
    let mut frames = frames::render_frames(seed, 0, count, assets, workers, frames::FrameMix::default());
    for f in frames.iter_mut().skip(1).step_by(2) {
        image::imageops::flip_horizontal_in_place(&mut f.rgb);
        f.hands = f.hands.iter().map(|b| b.mirrored(FRAME_W)).collect();
    }
    frames
}

/// Prepared validation or calibration frames: rendered with the held-out assets, unaugmented.
fn prepared(
    seed: u64,
    count: usize,
    cfg: &DetConfig,
    assets: &Arc<Assets>,
    workers: usize,
) -> Vec<(Vec<f32>, Vec<HandBox>, [usize; 2])> {
    held_out_frames(seed, count, assets, workers)
        .into_iter()
        .map(|f| (input_of(&f.rgb, cfg), f.hands, [FRAME_W as usize, FRAME_H as usize]))
        .collect()
}

/// Trains (or resumes) a detector into `dir`; `progress` sees every log line.
pub fn train(
    dir: &Path,
    cfg: &DetTrainConfig,
    workers: usize,
    mut progress: impl FnMut(&DetLogLine),
) -> Result<DetScores, DetectError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let device = crate::train::compute_device().autodiff();
    let mut optim = AdamWConfig::new().with_weight_decay(cfg.weight_decay as f32).init();
    let (mut net, mut step) = if dir.join("state.json").is_file() {
        let saved = read_config(dir)?;
        if saved != *cfg {
            return Err(DetectError::Checkpoint {
                path: dir.join("config.json"),
                message: "was written with other settings; train into another folder or pass the same options".into(),
            });
        }
        let net = load_net(dir, &cfg.net, &device)?;
        let opt_path = dir.join("optimizer.bpk");
        let bytes = std::fs::read(&opt_path).map_err(io(&opt_path))?;
        optim = optim
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| DetectError::Checkpoint { path: opt_path, message: e.to_string() })?;
        (net, read_step(dir)?)
    } else {
        device.seed(cfg.seed);
        let net = match &cfg.init_from {
            // Shapes are checked now; the statistics are measured once frames are rendered.
            Some(init) if crate::train::is_onnx_init(init) => {
                crate::train::import::det_net_from_onnx(
                    init,
                    &cfg.soup,
                    &cfg.net,
                    cfg.init_other_size,
                    &[],
                    &Device::flex(),
                )?;
                DetNet::new(&cfg.net, &device)
            }
            Some(init) => {
                let base = read_config(init)?;
                if base.net != cfg.net {
                    return Err(DetectError::Checkpoint {
                        path: init.join("config.json"),
                        message: format!("is a {} network, this run trains {}", base.net.name, cfg.net.name),
                    });
                }
                log::info!("initialising from {}", init.display());
                load_net(init, &cfg.net, &device)?
            }
            None => DetNet::new(&cfg.net, &device),
        };
        (net, 0)
    };
    let (train_assets, held) = load_assets(cfg.backgrounds.as_deref())?;
    // Only the training frames get tables: held-out figures stay comparable with earlier runs.
    let train_assets = Arc::new(Assets { table: cfg.table, ..(*train_assets).clone() });
    let t0 = Instant::now();
    let frames = frames::render_frames(cfg.seed, 0, cfg.frames, &train_assets, workers, cfg.frame_mix());
    log::info!("rendered {} training frames in {:.1} s", frames.len(), t0.elapsed().as_secs_f32());
    if step == 0
        && let Some(init) = cfg.init_from.as_ref().filter(|p| crate::train::is_onnx_init(p))
    {
        let calibration: Vec<Vec<f32>> =
            frames.iter().take(cfg.bn_frames).map(|f| input_of(&f.rgb, &cfg.net)).collect();
        log::info!("initialising from {} (batch norm measured on {} frames)", init.display(), calibration.len());
        let imported = crate::train::import::det_net_from_onnx(
            init,
            &cfg.soup,
            &cfg.net,
            cfg.init_other_size,
            &calibration,
            &Device::flex(),
        )?;
        // Through a record, so that the parameters are the tracked leaves a backward pass needs.
        net = DetNet::new(&cfg.net, &device).load_record(imported.into_record());
    }
    let val = prepared(VALIDATION_SEED, cfg.val_frames, &cfg.net, &held, workers);
    let log_path = dir.join("metrics.jsonl");
    let mut log_file = std::fs::OpenOptions::new().create(true).append(true).open(&log_path).map_err(io(&log_path))?;
    let mut emit = |line: &DetLogLine| -> Result<(), DetectError> {
        use std::io::Write;
        progress(line);
        writeln!(log_file, "{}", serde_json::to_string(line).unwrap_or_default()).map_err(io(&log_path))
    };
    let (gw, gh) = cfg.net.grid();
    let stride = DetConfig::STRIDE as f32;
    let mut last = DetScores::default();
    let mut t_last = Instant::now();
    while step < cfg.steps {
        // Each step's draws come from the step's own stream: a resumed run sees the same batches.
        let mut rng = Rng::derive(cfg.seed ^ 0xBA7C, step as u64);
        let mut batch = DetBatch::default();
        for _ in 0..cfg.batch {
            let f = &frames[rng.below(frames.len())];
            let (x, boxes, [w, h]) = augmented(f, &cfg.net, &mut rng, true);
            let lb = Letterbox::fit(w, h, cfg.net.input_w, cfg.net.input_h);
            batch.push(&x, &net::targets(&boxes, &lb, gw, gh, stride, cfg.reg_radius));
        }
        let lr = lr_at(cfg, step);
        let (total, heat, reg) =
            net::loss_with(&net, &cfg.net, &batch, &device, cfg.reg_weight as f32, cfg.giou_weight as f32);
        let grads = GradientsParams::from_grads(total.backward(), &net);
        net = optim.step(lr, net, grads);
        step += 1;
        let dt = t_last.elapsed().as_secs_f32();
        t_last = Instant::now();
        emit(&DetLogLine::Train {
            step,
            loss: heat + reg,
            heat_loss: heat,
            reg_loss: reg,
            learning_rate: lr,
            images_per_sec: cfg.batch as f32 / dt.max(1e-6),
        })?;
        if cfg.snapshot_every > 0 && step % cfg.snapshot_every == 0 {
            let snap = save_snapshot(dir, cfg, &net, step)?;
            log::info!("step {step}: weights kept in {}", snap.display());
        }
        if step % cfg.val_every == 0 || step == cfg.steps {
            last = score_net(&net.valid(), &cfg.net, &val, 0.5, &device.clone().inner());
            emit(&DetLogLine::Val { step, scores: last.clone() })?;
            save(dir, cfg, &net, Some(&optim), step)?;
        }
    }
    if cfg.steps == 0 || !dir.join("model.bpk").is_file() {
        save(dir, cfg, &net, Some(&optim), step)?;
    }
    Ok(last)
}

/// The runs a fine-tuned run started from, back to random weights.
fn lineage(cfg: &DetTrainConfig) -> String {
    let mut out = String::new();
    let mut next = cfg.init_from.clone();
    // A longer chain is a loop of configs naming each other.
    for _ in 0..16 {
        let Some(init) = next else { break };
        if crate::train::is_onnx_init(&init) {
            // The file's own card says how it was made (and each soup file's its own).
            out.push_str(&format!(", fine-tuned from {}", init.display()));
            if cfg.init_other_size {
                out.push_str(&format!(
                    " (made at another input size, its weights carried to {}x{})",
                    cfg.net.input_w, cfg.net.input_h
                ));
            }
            if !cfg.soup.is_empty() {
                let files: Vec<String> = cfg.soup.iter().map(|p| p.display().to_string()).collect();
                out.push_str(&format!(
                    ", its weights averaged (a uniform model soup of {} f32 files) with {}",
                    1 + files.len(),
                    files.join(", ")
                ));
            }
            if cfg.bn_frames != DEFAULT_BN_FRAMES {
                out.push_str(&format!(" (batch norms measured on {} frames)", cfg.bn_frames.min(cfg.frames)));
            }
            break;
        }
        match (read_config(&init), read_step(&init)) {
            (Ok(base), Ok(step)) => {
                out.push_str(&format!(
                    ", fine-tuned from {} ({} frames, seed {}, {step} steps x {}, peak lr {})",
                    init.display(),
                    base.frames,
                    base.seed,
                    base.batch,
                    base.learning_rate
                ));
                next = base.init_from;
            }
            _ => {
                out.push_str(&format!(", fine-tuned from {} (unreadable)", init.display()));
                break;
            }
        }
    }
    out
}

/// What `export` measured.
#[derive(Debug, Clone, Serialize)]
pub struct DetExportReport {
    pub f32_model: PathBuf,
    pub int8_model: PathBuf,
    pub max_abs_diff_f32_vs_burn: f32,
    pub int8_mean_abs_logit_diff: f32,
    pub calibration: String,
    pub macs: u64,
    pub test_f32: DetScores,
    pub test_int8: DetScores,
}

/// Exports run `dir` as `<prefix>-f32.onnx` and `<prefix>-int8.onnx` with cards, checked
/// against burn and scored on `test_frames` held-out renders through the device's detector.
pub fn export(
    dir: &Path,
    prefix: &Path,
    calibration_frames: usize,
    test_frames: usize,
    workers: usize,
    command: &str,
) -> Result<DetExportReport, DetectError> {
    let cfg = read_config(dir)?;
    let device = Device::flex();
    let net = load_net(dir, &cfg.net, &device)?;
    let step = read_step(dir).unwrap_or(0);
    let (_, held) = load_assets(cfg.backgrounds.as_deref())?;
    let calib: Vec<Vec<f32>> = prepared(CALIBRATION_SEED, calibration_frames.max(1), &cfg.net, &held, workers)
        .into_iter()
        .map(|p| p.0)
        .collect();
    let check: Vec<Vec<f32>> =
        prepared(CALIBRATION_SEED ^ 1, 16, &cfg.net, &held, workers).into_iter().map(|p| p.0).collect();
    let ir = net.ir(&cfg.net)?;
    let f32_bytes = ir.to_f32_onnx(&format!("{}-f32", cfg.net.name), false);
    let hw = [cfg.net.input_h, cfg.net.input_w];
    let f = run_tract_hw(&f32_bytes, &check, hw)?;
    let mut max_diff = 0.0f32;
    for (img, fo) in check.iter().zip(&f) {
        let b = net::predict(&net, &cfg.net, img, 1, &device);
        for (a, b) in fo[0].iter().zip(&b) {
            max_diff = max_diff.max((a - b).abs());
        }
    }
    let (minmax, clipped) = calibrate_quantiles(&ir, &calib, &CALIBRATION_QUANTILES)?;
    let names =
        std::iter::once("min-max".to_string()).chain(CALIBRATION_QUANTILES.iter().map(|q| format!("quantile {q}")));
    let mut best: Option<(f32, String, Vec<u8>)> = None;
    for (name, ranges) in names.zip(std::iter::once(&minmax).chain(&clipped)) {
        let bytes = ir.to_int8_onnx(&format!("{}-int8", cfg.net.name), ranges);
        let q = run_tract_hw(&bytes, &check, hw)?;
        let (mut s, mut n) = (0.0f32, 0usize);
        for (a, b) in f.iter().zip(&q) {
            for (x, y) in a[0].iter().zip(&b[0]) {
                s += (x - y).abs();
                n += 1;
            }
        }
        let d = s / n.max(1) as f32;
        log::info!("int8 with {name} ranges: mean |logit - f32| {d:.4}");
        if best.as_ref().is_none_or(|b| d < b.0) {
            best = Some((d, name, bytes));
        }
    }
    let Some((int8_diff, calibration, int8_bytes)) = best else {
        return Err(DetectError::Checkpoint { path: dir.into(), message: "no calibration".into() });
    };
    let stem = prefix.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "detector".into());
    let parent = prefix.parent().map(Path::to_path_buf).unwrap_or_default();
    if !parent.as_os_str().is_empty() {
        std::fs::create_dir_all(&parent).map_err(io(&parent))?;
    }
    let (gw, gh) = cfg.net.grid();
    let mut report = DetExportReport {
        f32_model: PathBuf::new(),
        int8_model: PathBuf::new(),
        max_abs_diff_f32_vs_burn: max_diff,
        int8_mean_abs_logit_diff: int8_diff,
        calibration: calibration.clone(),
        macs: cfg.net.macs(),
        test_f32: DetScores::default(),
        test_int8: DetScores::default(),
    };
    for (precision, bytes) in [(Precision::F32, &f32_bytes), (Precision::Int8, &int8_bytes)] {
        let name = format!("{stem}-{}", precision.name());
        let path = parent.join(format!("{name}.onnx"));
        std::fs::write(&path, bytes).map_err(io(&path))?;
        let mut card = ModelCard {
            format_version: CARD_FORMAT_VERSION,
            name: name.clone(),
            kind: ModelKind::Detector,
            file: format!("{name}.onnx"),
            precision,
            input: input_spec(&cfg.net),
            outputs: vec![OutputSpec {
                name: "detections".into(),
                role: OutputRole::Detections,
                shape: vec![1, DET_CHANNELS, gh, gw],
            }],
            joint_order: Vec::new(),
            taxonomy: None,
            pose_scale_mm: None,
            provenance: Provenance {
                command: command.into(),
                data: format!(
                    "{} rendered {FRAME_W}x{FRAME_H} realistic-style egocentric frames{} (egograsp-host detector train: about {} % hand-free, {} % with a second, mirrored hand; the training four fifths of {}), seed {}, {step} steps x {} images, peak lr {}, zoom / mirror / colour augmentation{}; calibration: {} held-out frames, seed {CALIBRATION_SEED:#x}, {calibration}",
                    cfg.frames,
                    {
                        let mut s = String::new();
                        if cfg.classic_share > 0.0 {
                            s.push_str(&format!(
                                ", {} % of them in the classic look",
                                (cfg.classic_share * 100.0).round()
                            ));
                        }
                        if cfg.table > 0.0 {
                            s.push_str(&format!(
                                ", {} % with a table top under the hands",
                                (cfg.table * 100.0).round()
                            ));
                        }
                        if cfg.off_frame_share > 0.0 {
                            s.push_str(&format!(
                                ", {} % of the one-hand frames with the hand beyond the frame's edge and only its forearm in view",
                                (cfg.off_frame_share * 100.0).round()
                            ));
                        }
                        if cfg.giou_weight > 0.0 {
                            s.push_str(&format!(", a GIoU term of weight {} on the boxes", cfg.giou_weight));
                        }
                        if cfg.reg_weight != 1.0 {
                            s.push_str(&format!(
                                ", the box term weighted {} x against the centre maps",
                                cfg.reg_weight
                            ));
                        }
                        if cfg.reg_radius > 0 {
                            s.push_str(&format!(
                                ", box size and offset learnt within {} cell(s) of each centre",
                                cfg.reg_radius
                            ));
                        }
                        s
                    },
                    (cfg.hand_free_share * 100.0).round(),
                    ((1.0 - cfg.hand_free_share) * frames::FrameMix::SECOND_HAND_SHARE * 100.0).round(),
                    cfg.backgrounds
                        .as_ref()
                        .map_or("procedural backdrops".to_string(), |p| format!("--backgrounds {}", p.display())),
                    cfg.seed,
                    cfg.batch,
                    cfg.learning_rate,
                    lineage(&cfg),
                    calib.len()
                ),
                seed: cfg.seed,
                commit: egograsp::build_info::GIT_DESCRIBE.into(),
                created: None,
            },
            metrics: Default::default(),
        };
        card.metrics.insert("macs".into(), cfg.net.macs() as f64);
        card.metrics.insert("export.max_abs_diff_f32_vs_burn".into(), f64::from(max_diff));
        if precision == Precision::Int8 {
            card.metrics.insert("export.int8_mean_abs_logit_diff".into(), f64::from(int8_diff));
        }
        let card_path = egograsp::model::card_path(&path);
        std::fs::write(&card_path, card.to_json()).map_err(io(&card_path))?;
        let scores = if test_frames > 0 {
            let s = evaluate(
                &path,
                &Source::Synthetic { seed: TEST_SEED, count: test_frames, backgrounds: cfg.backgrounds.clone() },
                0.5,
                workers,
            )?;
            for (k, v) in [
                ("recall_iou50", s.recall_iou50),
                ("recall_iou30", s.recall_iou30),
                ("side_accuracy", s.side_accuracy),
                ("mean_iou", s.mean_iou),
                ("false_detection_share", s.false_detection_share),
                ("hand_free_frames_with_detection", s.hand_free_frames_with_detection as f64),
                ("hand_free_frames", s.hand_free_frames as f64),
                ("frames", s.frames as f64),
            ] {
                card.metrics.insert(format!("synthetic_test.{k}"), v);
            }
            std::fs::write(&card_path, card.to_json()).map_err(io(&card_path))?;
            s
        } else {
            DetScores::default()
        };
        if precision == Precision::F32 {
            report.f32_model = path;
            report.test_f32 = scores;
        } else {
            report.int8_model = path;
            report.test_int8 = scores;
        }
    }
    Ok(report)
}

/// Frames to evaluate a detector on.
#[derive(Debug, Clone)]
pub enum Source {
    /// Held-out renders (their own seed, the held-out photographs and textures).
    Synthetic { seed: u64, count: usize, backgrounds: Option<PathBuf> },
    /// Labelled full frames on disk: `*_rgb.jpg` with `*_gt.json` beside them (`joints_2d`,
    /// `handedness`), the GUN-71-style layout of the realistic validation set; images
    /// without a label file are hand-free frames.
    Labelled(PathBuf),
    /// Every image of a folder, taken as hand-free (any detection is a false one).
    HandFree(PathBuf),
    /// Frames drawn as a training run draws them (the training photographs and textures,
    /// its table share and frame mix, unaugmented): with the run's seed, its own training
    /// frames, to see how well a model fits what it learnt from (session 45).
    Training { seed: u64, count: usize, backgrounds: Option<PathBuf>, table: f64, mix: frames::FrameMix },
}

#[derive(Deserialize)]
struct GtFile {
    handedness: Option<String>,
    joints_2d: Vec<[f32; 2]>,
}

/// Images and boxes of a labelled folder (up to four levels deep), sorted by path.
pub fn labelled_frames(dir: &Path) -> Result<Vec<(PathBuf, Vec<HandBox>)>, DetectError> {
    fn walk(d: &Path, depth: usize, out: &mut Vec<PathBuf>) -> Result<(), DetectError> {
        for p in crate::dataset::public::sorted_entries(d)? {
            if p.is_dir() && depth < 4 {
                walk(&p, depth + 1, out)?;
            } else if p
                .extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
            {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut images = Vec::new();
    walk(dir, 0, &mut images)?;
    // Depth maps and other non-colour images of the layout are not frames.
    images.retain(|p| !p.to_string_lossy().ends_with("_depth.png"));
    let mut out = Vec::new();
    for img in images {
        let gt = crate::dataset::gun71::gt_path(&img);
        let mut boxes = Vec::new();
        if gt.is_file() {
            let text = std::fs::read_to_string(&gt).map_err(io(&gt))?;
            let g: GtFile = serde_json::from_str(&text)
                .map_err(|e| DetectError::Labels { path: gt.clone(), message: e.to_string() })?;
            let left = match g.handedness.as_deref() {
                Some("left") => true,
                Some("right") | None => false,
                Some(other) => {
                    return Err(DetectError::Labels {
                        path: gt,
                        message: format!("handedness `{other}` is not left or right"),
                    });
                }
            };
            let (w, h) = image::image_dimensions(&img)
                .map_err(|e| DetectError::Labels { path: img.clone(), message: e.to_string() })?;
            if let Some(b) = HandBox::of_joints(&g.joints_2d, w, h, left) {
                boxes.push(b);
            }
        }
        out.push((img, boxes));
    }
    Ok(out)
}

/// Scores the detector model `model` (its card beside it) on `source` through the device's
/// `HandDetector`; images that do not decode are skipped and logged.
pub fn evaluate(model: &Path, source: &Source, min_score: f32, workers: usize) -> Result<DetScores, DetectError> {
    evaluate_with_overlays(model, source, min_score, workers, &EvalOutputs::default())
}

/// The device's take-up after the detector, for `detector eval --refine`: each box's square
/// (`Square::of_detection`, mirrored for a left hand) through the keypoint model, the box
/// kept only where the mean keypoint confidence reaches `min_confidence` (the board's
/// `min_takeup_confidence`) and then replaced by the keypoints' bounding box, which is what
/// the device tracks from that frame on. `passes` 2 runs the model once more on the
/// keypoints' own square (`Square::around`): the box the track has on the next frame.
#[derive(Debug, Clone)]
pub struct Refine {
    pub model: PathBuf,
    pub min_confidence: f32,
    pub passes: usize,
    /// A CSV of every box through the keypoint model (`TAKEUPS_CSV_HEADER`).
    pub takeups: Option<PathBuf>,
}

/// Columns of `Refine::takeups`: the frame, the detector's box's score and side, the mean
/// keypoint confidence on its square, the best IoU of the box and of the keypoints' box with
/// a labelled hand, whether the frame is hand-free, then both boxes (centre and size, frame
/// pixels).
pub const TAKEUPS_CSV_HEADER: &str = "frame,score,left,confidence,box_iou,keypoint_box_iou,hand_free,\
     cx,cy,w,h,keypoint_cx,keypoint_cy,keypoint_w,keypoint_h\n";

/// A refined box overlapping a stronger one this much (IoU) is the same hand.
const REFINED_SAME_HAND_IOU: f32 = 0.5;

struct Refiner {
    est: egograsp::estimate::KeypointEstimator,
    out: egograsp::estimate::HandEstimate,
    min_confidence: f32,
    passes: usize,
}

impl Refiner {
    fn load(r: &Refine) -> Result<Refiner, DetectError> {
        if !(r.min_confidence >= 0.0 && r.min_confidence < 1.0) {
            return Err(DetectError::Labels {
                path: r.model.clone(),
                message: format!("refine: min confidence {} must be in [0, 1)", r.min_confidence),
            });
        }
        if !(1..=2).contains(&r.passes) {
            return Err(DetectError::Labels {
                path: r.model.clone(),
                message: format!("refine: {} passes; 1 or 2 are meant", r.passes),
            });
        }
        let est = egograsp::estimate::KeypointEstimator::new(egograsp::model::LoadedModel::load(&r.model)?)?;
        Ok(Refiner {
            est,
            out: egograsp::estimate::HandEstimate::default(),
            min_confidence: r.min_confidence,
            passes: r.passes,
        })
    }

    /// Replaces `dets` (sorted by score) by the boxes the keypoint model takes up; `seen`
    /// gets every box with its keypoints' box and mean confidence, taken up or not.
    fn refine(
        &mut self,
        view: RgbView<'_>,
        dets: &mut heapless::Vec<Detection, MAX_DETECTIONS>,
        seen: &mut heapless::Vec<(Detection, Detection, f32), MAX_DETECTIONS>,
    ) -> Result<(), DetectError> {
        use egograsp::pipeline::{MIN_SIDE_OVER_INPUT, Square, estimate_on_detection, keypoint_box};
        let size = self.est.input_size();
        let min_side = size as f32 * MIN_SIDE_OVER_INPUT;
        seen.clear();
        let mut kept: heapless::Vec<Detection, MAX_DETECTIONS> = heapless::Vec::new();
        for d in dets.iter() {
            // The device's own take-up call, then, for a second pass, its tracking square.
            let mut confidence = estimate_on_detection(&mut self.est, view, d, &mut self.out)?;
            for _ in 1..self.passes {
                let square = Square::around(&self.out, min_side);
                self.est.estimate(view, &square.crop(size, d.left), &mut self.out)?;
                confidence = self.out.mean_confidence();
            }
            let b = Detection { score: d.score, left: d.left, ..keypoint_box(&self.out) };
            // Both hold at most as many as the detector gave, so neither push can fail.
            let _ = seen.push((*d, b, confidence));
            if confidence >= self.min_confidence && kept.iter().all(|k| k.iou(&b) < REFINED_SAME_HAND_IOU) {
                let _ = kept.push(b);
            }
        }
        *dets = kept;
        Ok(())
    }
}

/// The best IoU of `d` with the hands to find in `hands` (0 with none).
fn best_iou(d: &Detection, hands: &[HandBox]) -> f32 {
    hands.iter().filter(|h| !h.ignore).map(|h| d.iou(&h.as_detection())).fold(0.0, f32::max)
}

/// Draws a box outline (clipped to the image).
fn outline(img: &mut RgbImage, d: &Detection, colour: [u8; 3]) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (x0, y0) = ((d.cx - 0.5 * d.w).round() as i64, (d.cy - 0.5 * d.h).round() as i64);
    let (x1, y1) = ((d.cx + 0.5 * d.w).round() as i64, (d.cy + 0.5 * d.h).round() as i64);
    let mut put = |x: i64, y: i64| {
        if (0..w).contains(&x) && (0..h).contains(&y) {
            img.put_pixel(x as u32, y as u32, image::Rgb(colour));
        }
    };
    for x in x0..=x1 {
        put(x, y0);
        put(x, y1);
    }
    for y in y0..=y1 {
        put(x0, y);
        put(x1, y);
    }
}

/// The figures of `detector eval` at several scores, under `NAME.` as the shipped cards name
/// them: `NAME.frames`, `NAME.min_score_S.recall_iou50` and `NAME.min_score_S.false_detection_share`
/// (and, on hand-free frames, `NAME.min_score_S.hand_free_frames_with_detection`).
pub fn score_metrics(name: &str, scores: &[DetScores]) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    if let Some(first) = scores.first() {
        out.push((format!("{name}.frames"), first.frames as f64));
    }
    for s in scores {
        let at = format!("{name}.min_score_{}", s.min_score);
        if s.hands > 0 {
            out.push((format!("{at}.recall_iou50"), s.recall_iou50));
            out.push((format!("{at}.false_detection_share"), s.false_detection_share));
        }
        if s.hand_free_frames > 0 {
            out.push((format!("{at}.hand_free_frames_with_detection"), s.hand_free_frames_with_detection as f64));
        }
    }
    out
}

/// What `evaluate_with_overlays` does beyond the scores.
#[derive(Debug, Clone, Copy, Default)]
pub struct EvalOutputs<'a> {
    /// Write every frame with its labels and detections into this folder.
    pub overlays: Option<&'a Path>,
    /// Take the boxes through the keypoint model first, as the device takes a hand up.
    pub refine: Option<&'a Refine>,
    /// A CSV of every labelled hand (`HANDS_CSV_HEADER`): where each miss is, and why.
    pub hands: Option<&'a Path>,
}

/// Columns of `EvalOutputs::hands`: the hand's box and side, whether it is ignored, the
/// joints the object hides (empty where unknown), the best IoU any box reaches with it, and
/// the highest score of a box reaching IoU 0.5 and 0.3 with it (0: none), and the centre and
/// size of the box of best IoU (0 without a box), all in frame pixels.
pub const HANDS_CSV_HEADER: &str = "frame,x0,y0,x1,y1,left,ignore,hidden_joints,best_iou,score_at_iou50,score_at_iou30,best_cx,best_cy,best_w,best_h\n";

fn hand_line(out: &mut String, frame: usize, h: &HandBox, dets: &[Detection]) {
    use std::fmt::Write;
    let d = h.as_detection();
    let best = dets.iter().map(|x| x.iou(&d)).fold(0.0f32, f32::max);
    let nearest = dets.iter().max_by(|a, b| a.iou(&d).total_cmp(&b.iou(&d)));
    let [cx, cy, bw, bh] = nearest.map_or([0.0; 4], |x| [x.cx, x.cy, x.w, x.h]);
    let score_at = |t: f32| dets.iter().filter(|x| x.iou(&d) >= t).map(|x| x.score).fold(0.0f32, f32::max);
    let hidden = h.hidden_joints.map_or(String::new(), |n| n.to_string());
    let _ = writeln!(
        out,
        "{frame},{:.1},{:.1},{:.1},{:.1},{},{},{hidden},{best:.4},{:.4},{:.4},{cx:.1},{cy:.1},{bw:.1},{bh:.1}",
        h.x0,
        h.y0,
        h.x1,
        h.y1,
        u8::from(h.left),
        u8::from(h.ignore),
        score_at(0.5),
        score_at(0.3)
    );
}

/// `evaluate`, also writing each frame with its labelled boxes (green; yellow where ignored)
/// and detections (red: right hand, blue: left) into `overlays` when given, and with the
/// detections taken through the keypoint model as the device takes a hand up when `refine`
/// is given, and every hand into the `hands` CSV when given.
pub fn evaluate_with_overlays(
    model: &Path,
    source: &Source,
    min_score: f32,
    workers: usize,
    outputs: &EvalOutputs<'_>,
) -> Result<DetScores, DetectError> {
    let EvalOutputs { overlays, refine, hands: hands_csv } = *outputs;
    let mut hand_lines = String::from(HANDS_CSV_HEADER);
    let mut det = HandDetector::load(model, min_score)?;
    let mut refiner = refine.map(Refiner::load).transpose()?;
    let mut seen = heapless::Vec::new();
    let takeups = refine.and_then(|r| r.takeups.as_deref());
    let mut takeup_lines = String::from(TAKEUPS_CSV_HEADER);
    let mut tally = Tally::default();
    let mut dets = heapless::Vec::new();
    if let Some(d) = overlays {
        std::fs::create_dir_all(d).map_err(io(d))?;
    }
    let mut index = 0usize;
    let mut run = |img: &RgbImage, boxes: &[HandBox], det: &mut HandDetector| -> Result<(), DetectError> {
        let view = RgbView { data: img.as_raw(), width: img.width() as usize, height: img.height() as usize };
        det.detect(view, &mut dets)?;
        if let Some(r) = refiner.as_mut() {
            r.refine(view, &mut dets, &mut seen)?;
            // The CSV's lines only when it is asked for.
            let listed = if takeups.is_some() { &seen[..] } else { &[] };
            for (raw, refined, confidence) in listed {
                use std::fmt::Write;
                let _ = writeln!(
                    takeup_lines,
                    "{index},{:.4},{},{confidence:.4},{:.4},{:.4},{},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1}",
                    raw.score,
                    u8::from(raw.left),
                    best_iou(raw, boxes),
                    best_iou(refined, boxes),
                    u8::from(boxes.is_empty()),
                    raw.cx,
                    raw.cy,
                    raw.w,
                    raw.h,
                    refined.cx,
                    refined.cy,
                    refined.w,
                    refined.h
                );
            }
        }
        tally.add(boxes, &dets, img.width() as usize);
        if hands_csv.is_some() {
            for h in boxes {
                hand_line(&mut hand_lines, index, h, &dets);
            }
        }
        if let Some(dir) = overlays {
            let mut o = img.clone();
            for b in boxes {
                outline(&mut o, &b.as_detection(), if b.ignore { [255, 255, 0] } else { [0, 255, 0] });
            }
            for d in &dets {
                outline(&mut o, d, if d.left { [40, 80, 255] } else { [255, 40, 40] });
            }
            let path = dir.join(format!("{index:06}.jpg"));
            o.save(&path).map_err(|e| DetectError::Labels { path, message: e.to_string() })?;
        }
        index += 1;
        Ok(())
    };
    match source {
        Source::Synthetic { seed, count, backgrounds } => {
            let (_, held) = load_assets(backgrounds.as_deref())?;
            for f in held_out_frames(*seed, *count, &held, workers) {
                run(&f.rgb, &f.hands, &mut det)?;
            }
        }
        Source::Training { seed, count, backgrounds, table, mix } => {
            let (train, _) = load_assets(backgrounds.as_deref())?;
            let train = Arc::new(Assets { table: *table, ..(*train).clone() });
            for f in frames::render_frames(*seed, 0, *count, &train, workers, *mix) {
                run(&f.rgb, &f.hands, &mut det)?;
            }
        }
        Source::Labelled(dir) | Source::HandFree(dir) => {
            let free = matches!(source, Source::HandFree(_));
            for (path, boxes) in labelled_frames(dir)? {
                match image::open(&path) {
                    Ok(img) => run(&img.to_rgb8(), if free { &[] } else { &boxes }, &mut det)?,
                    Err(e) => log::warn!("{}: skipped, does not decode: {e}", path.display()),
                }
            }
        }
    }
    if let Some(path) = takeups {
        std::fs::write(path, takeup_lines).map_err(io(path))?;
    }
    if let Some(path) = hands_csv {
        std::fs::write(path, hand_lines).map_err(io(path))?;
    }
    Ok(tally.scores(min_score))
}

#[cfg(test)]
mod tests {

    #[test]
    fn recorded_scores_are_named_as_the_shipped_cards_name_them() {
        let at = |min_score: f32, recall: f64| DetScores {
            frames: 330,
            hands: 330,
            recall_iou50: recall,
            false_detection_share: 0.16,
            min_score,
            ..DetScores::default()
        };
        let m = score_metrics("labelled_set", &[at(0.5, 0.458), at(0.55, 0.364)]);
        let get = |k: &str| m.iter().find(|(n, _)| n == k).map(|(_, v)| *v);
        assert_eq!(get("labelled_set.frames"), Some(330.0));
        assert_eq!(get("labelled_set.min_score_0.5.recall_iou50"), Some(0.458));
        assert_eq!(get("labelled_set.min_score_0.55.recall_iou50"), Some(0.364));
        assert_eq!(get("labelled_set.min_score_0.5.false_detection_share"), Some(0.16));
        // No hand-free frames: no hand-free figure.
        assert!(m.iter().all(|(n, _)| !n.contains("hand_free")), "{m:?}");
        let free = DetScores {
            frames: 50,
            hand_free_frames: 50,
            hand_free_frames_with_detection: 2,
            min_score: 0.5,
            ..DetScores::default()
        };
        let m = score_metrics("free", &[free]);
        assert_eq!(
            m,
            vec![("free.frames".into(), 50.0), ("free.min_score_0.5.hand_free_frames_with_detection".into(), 2.0)]
        );
    }

    use super::*;

    fn hb(x0: f32, y0: f32, x1: f32, y1: f32, left: bool) -> HandBox {
        HandBox { x0, y0, x1, y1, left, ignore: false, hidden_joints: None }
    }

    #[test]
    fn tally_matches_one_detection_per_hand_and_counts_hand_free_frames() {
        let mut t = Tally::default();
        let hand = hb(0.0, 0.0, 10.0, 10.0, false);
        let good = Detection { cx: 5.0, cy: 5.0, w: 10.0, h: 10.0, score: 0.9, left: false };
        let twin = Detection { score: 0.8, ..good };
        t.add(&[hand], &[good, twin], 100);
        t.add(&[hb(20.0, 20.0, 30.0, 30.0, true)], &[], 100);
        t.add(&[], &[good], 100);
        t.add(&[], &[], 100);
        // A 20x20 box around a 12x12 hand: IoU 0.36, found only loosely.
        let loose = Detection { cx: 6.0, cy: 6.0, w: 20.0, h: 20.0, score: 0.7, left: false };
        t.add(&[hb(0.0, 0.0, 12.0, 12.0, false)], &[loose], 100);
        let s = t.scores(0.5);
        assert_eq!((s.frames, s.hands), (5, 3));
        assert!((s.recall_iou50 - 1.0 / 3.0).abs() < 1e-9);
        assert!((s.recall_iou30 - 2.0 / 3.0).abs() < 1e-9);
        assert!((s.side_accuracy - 1.0).abs() < 1e-9);
        // The twin, the hand-free frame's box and the loose box match nothing: 3 of 4.
        assert!((s.false_detection_share - 3.0 / 4.0).abs() < 1e-9);
        assert_eq!((s.hand_free_frames, s.hand_free_frames_with_detection), (2, 1));
        // On a 100-pixel frame the 10-pixel hands fall in the second bin, the 12-pixel one too;
        // a 40-pixel hand added alone lands in the last.
        let sizes: Vec<usize> = s.recall_by_size.iter().map(|b| b.hands).collect();
        assert_eq!(sizes, vec![0, 3, 0, 0]);
        assert!((s.recall_by_size[1].recall_iou50 - 1.0 / 3.0).abs() < 1e-9);
        assert!((s.recall_by_size[1].recall_iou30 - 2.0 / 3.0).abs() < 1e-9);
        t.add(&[hb(0.0, 0.0, 40.0, 20.0, false)], &[], 100);
        let s = t.scores(0.5);
        assert_eq!(s.recall_by_size[3].hands, 1);
        assert_eq!(s.recall_by_size[3].recall_iou50, 0.0);
        assert_eq!(s.recall_by_size[3].longer_side_over_width, [0.35, 10.0]);
    }

    #[test]
    fn labelled_frames_read_the_gun71_style_labels_and_name_a_bad_file() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path().join("Subject1");
        std::fs::create_dir_all(&d).unwrap();
        RgbImage::new(32, 24).save(d.join("G01_S1_0000_rgb.jpg")).unwrap();
        RgbImage::new(32, 24).save(d.join("G01_S1_0000_depth.png")).unwrap();
        RgbImage::new(32, 24).save(d.join("empty.jpg")).unwrap();
        let joints: Vec<[f32; 2]> = (0..21).map(|i| [4.0 + i as f32, 3.0 + 0.5 * i as f32]).collect();
        std::fs::write(
            d.join("G01_S1_0000_gt.json"),
            serde_json::json!({"handedness": "left", "joints_2d": joints}).to_string(),
        )
        .unwrap();
        let frames = labelled_frames(tmp.path()).unwrap();
        assert_eq!(frames.len(), 2);
        let (img, boxes) = &frames[0];
        assert!(img.ends_with("G01_S1_0000_rgb.jpg"));
        assert_eq!(boxes.len(), 1);
        assert!(boxes[0].left && boxes[0].x0 == 4.0 && boxes[0].x1 == 24.0 && boxes[0].y1 == 13.0);
        assert!(frames[1].1.is_empty());
        std::fs::write(d.join("G01_S1_0000_gt.json"), r#"{"handedness": "both", "joints_2d": []}"#).unwrap();
        let e = labelled_frames(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("G01_S1_0000_gt.json") && e.contains("both"), "{e}");
    }
}
