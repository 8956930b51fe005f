//! Training of the keypoint network in pairs (the paper's method), its ablation modes,
//! checkpoints with resume, a metrics log and plots.

pub mod ablation;
pub mod data;
pub mod export;
pub mod grasp;
pub mod import;
pub mod model;
pub mod plot;
pub mod sample;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::rng::Rng;
use egograsp::metrics::{ErrorSet, ThresholdRange};
use egograsp::skeleton::NUM_JOINTS;
use model::{HandNet, NetConfig};
use sample::{Augment, Sample};

/// How the images of a step are chosen (the paper's ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Both images of each pair in the same step, losses summed (the paper's).
    Pairs,
    /// Half with-object and half without-object images, from different pairs.
    RandomPairs,
    /// Independent images, each with or without its object at random.
    Single,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Pairs => "pairs",
            Mode::RandomPairs => "random-pairs",
            Mode::Single => "single",
        }
    }
}

/// Everything that decides a training run; saved in the checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub net: NetConfig,
    pub mode: Mode,
    pub steps: usize,
    /// Pairs per step: every mode then sees `2 * pairs_per_step` images a step.
    pub pairs_per_step: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    pub warmup_steps: usize,
    pub pose_weight: f32,
    pub seed: u64,
    /// Distinct training pairs (0: a fresh pair for every sample).
    pub train_pairs: u64,
    pub augment: sample::AugmentLevel,
    /// Share of crops passed through a random convolution (`sample::random_convolution`,
    /// `train --randconv`); 0 in checkpoints from before it existed.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub randconv: f64,
    /// Share of crops with a rectangle randomly erased (`sample::random_erase`, `train
    /// --erase`); 0 in checkpoints from before it existed.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub erase: f64,
    /// Share of crops whose image ends near the hand (`sample::end_image_near_hand`, `train
    /// --image-edge`); 0 in checkpoints from before it existed.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub image_edge: f64,
    /// Probability, per training step and per each of the first two encoder stages, of
    /// MixStyle there (`model::StyleMix`, `train --mixstyle`); 0 in checkpoints from before.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub mixstyle: f64,
    /// Probability, per step and stage as `mixstyle` (where MixStyle is not drawn), of DSU
    /// there (`model::StyleNoise`, `train --dsu`); 0 in checkpoints from before.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub dsu: f64,
    /// Render size of the synthetic crops before the warp to the input size.
    pub render_size: u32,
    pub val_pairs: usize,
    pub val_every: usize,
    pub checkpoint_every: usize,
    pub workers: usize,
    /// A checkpoint folder whose weights start this run (fine-tuning: fresh optimiser and
    /// schedule); `None` starts from random weights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<PathBuf>,
    /// Further f32 exports of the same network averaged with `init_from` (an ONNX file) into
    /// the starting weights: a uniform model soup (`train --soup`); empty by default.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub soup: Vec<PathBuf>,
    /// How many files of the soup `init_from` counts as (`train --init-weight`): a soup file
    /// as `--init` stands for its ingredients. 1 by default and in runs from before.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub init_weight: f64,
    /// The synthetic images' look; checkpoints from before the styles are classic.
    #[serde(default, skip_serializing_if = "is_classic")]
    pub style: sample::Style,
    /// Parts of the realistic style left out (`--style-omit`, the ablation); none by default.
    #[serde(default, skip_serializing_if = "crate::synth::look::LookOmit::is_none")]
    pub style_omit: crate::synth::look::LookOmit,
    /// Share of realistic-style hands with a random material over the skin (`--hand-texture`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub hand_texture: f64,
    /// Share of realistic-style scenes with a table top under the hands (`--table`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub table: f64,
    /// Share of scenes whose posture is varied beyond the rig's grasps (`--posture`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub posture: f64,
    /// Their joint-angle jitter (rad, `--posture-sigma`); `None`: the default 0.15.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub posture_sigma_rad: Option<f64>,
    /// Datasets on disk that training draws from (`--data`), with their content hashes and
    /// splits; empty: synthetic pairs only.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub data: Vec<data::SourceRecord>,
    /// Validation-only datasets (`--val-data`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub val_data: Vec<data::SourceRecord>,
    /// With `data`: the share of pair slots rendered synthetic (0 to 1).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub synthetic_share: f64,
    /// With `data`: the share of each dataset's groups (sequences) held out for validation.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub val_share: f64,
}

pub(crate) fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn one() -> f64 {
    1.0
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

fn is_classic(s: &sample::Style) -> bool {
    *s == sample::Style::Classic
}

impl TrainConfig {
    pub fn new(net: NetConfig, mode: Mode, steps: usize, seed: u64) -> Self {
        TrainConfig {
            net,
            mode,
            steps,
            pairs_per_step: 8,
            learning_rate: 2e-3,
            weight_decay: 1e-4,
            warmup_steps: 100,
            pose_weight: 10.0,
            seed,
            train_pairs: 0,
            augment: sample::AugmentLevel::Standard,
            randconv: 0.0,
            erase: 0.0,
            image_edge: 0.0,
            mixstyle: 0.0,
            dsu: 0.0,
            render_size: 256,
            val_pairs: 64,
            val_every: 250,
            checkpoint_every: 250,
            workers: 1,
            init_from: None,
            soup: Vec::new(),
            init_weight: 1.0,
            style: sample::Style::Classic,
            style_omit: crate::synth::look::LookOmit::default(),
            hand_texture: 0.0,
            table: 0.0,
            posture: 0.0,
            posture_sigma_rad: None,
            data: Vec::new(),
            val_data: Vec::new(),
            synthetic_share: 0.0,
            val_share: 0.0,
        }
    }

    /// Linear warm-up, then cosine decay to 5 % of the peak rate.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return self.learning_rate * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let t = (step - self.warmup_steps) as f64 / (self.steps.saturating_sub(self.warmup_steps)).max(1) as f64;
        let cos = 0.5 * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos());
        self.learning_rate * (0.05 + 0.95 * cos)
    }
}

/// Why training cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    #[error("{}: checkpoint was made with configuration `{found}`, not `{expected}`: {detail}", path.display())]
    ConfigMismatch { path: PathBuf, expected: String, found: String, detail: String },
    #[error("data worker stopped: {0}")]
    Data(String),
    #[error("{0}")]
    Backend(String),
    #[error(transparent)]
    Import(#[from] import::ImportError),
    #[error(transparent)]
    Dataset(#[from] data::DataError),
}

/// Where training runs: the Flex CPU backend (default) or, in a build with the `gpu`
/// feature, burn's wgpu backend on the best GPU wgpu finds (`CUBECL_WGPU_DEFAULT_DEVICE`
/// overrides). A process-wide choice, made once by the CLI.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Compute {
    #[default]
    Cpu,
    Gpu,
}

static COMPUTE: std::sync::OnceLock<Compute> = std::sync::OnceLock::new();

/// Chooses the backend for every later training run of this process. Errors when `Gpu` is
/// asked of a build without the `gpu` feature.
pub fn set_compute(compute: Compute) -> Result<(), TrainError> {
    if compute == Compute::Gpu && !cfg!(feature = "gpu") {
        return Err(TrainError::Backend(
            "this build has no GPU backend; rebuild with `cargo build --release -p egograsp-host --features gpu` (wgpu)"
                .into(),
        ));
    }
    let _ = COMPUTE.set(compute);
    Ok(())
}

/// The device training uses (see [`Compute`]); evaluation and export stay on the CPU, where
/// tract and the checks against it run.
pub fn compute_device() -> Device {
    match COMPUTE.get().copied().unwrap_or_default() {
        #[cfg(feature = "gpu")]
        Compute::Gpu => Device::wgpu(burn::tensor::DeviceKind::DefaultDevice),
        _ => Device::flex(),
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io { path: path.to_path_buf(), source }
}

/// A batch as flat arrays, ready for tensors.
pub struct Batch {
    pub n: usize,
    pub images: Vec<f32>,
    pub heatmaps: Vec<f32>,
    pub weights: Vec<f32>,
    pub pose: Vec<f32>,
    pub pose_weight: Vec<f32>,
}

impl Batch {
    pub fn from_samples(samples: &[Sample]) -> Batch {
        let mut b = Batch {
            n: samples.len(),
            images: Vec::new(),
            heatmaps: Vec::new(),
            weights: Vec::new(),
            pose: Vec::new(),
            pose_weight: Vec::new(),
        };
        for s in samples {
            b.images.extend_from_slice(&s.image);
            b.heatmaps.extend_from_slice(&s.heatmaps);
            b.weights.extend_from_slice(&s.weights);
            b.pose.extend_from_slice(&s.pose);
            b.pose_weight.push(s.pose_weight);
        }
        b
    }
}

/// The stream of MixStyle's draws (`TrainConfig::mixstyle`).
const MIXSTYLE_STREAM: u64 = 0x3157_5717;

/// The images of training step `step`: a pure function of the configuration and the step,
/// so a resumed run sees the very same data.
pub fn step_samples(cfg: &TrainConfig, aug: &Augment, step: usize) -> Vec<Sample> {
    let mut rng = Rng::derive(cfg.seed ^ 0x7EA1, step as u64);
    let mut out = Vec::with_capacity(2 * cfg.pairs_per_step);
    for k in 0..cfg.pairs_per_step as u64 {
        synthetic_slot(cfg, aug, step, k, &mut rng, &mut out);
    }
    out
}

/// `step_samples` of a run that also draws from datasets on disk: each pair slot is
/// synthetic with probability `cfg.synthetic_share`, else an item of `data`. The random
/// draws are those of the synthetic path, so one Ego-Siam folder of `synth` frames trains
/// exactly as `--train-pairs` of the same frames rendered on the fly.
pub fn step_samples_with(
    cfg: &TrainConfig,
    aug: &Augment,
    data: Option<&data::TrainData>,
    step: usize,
) -> Result<Vec<Sample>, TrainError> {
    let Some(data) = data.filter(|d| !d.sources.is_empty()) else { return Ok(step_samples(cfg, aug, step)) };
    let mut rng = Rng::derive(cfg.seed ^ 0x7EA1, step as u64);
    let mut out = Vec::with_capacity(2 * cfg.pairs_per_step);
    let share = cfg.synthetic_share;
    for k in 0..cfg.pairs_per_step as u64 {
        let synthetic = share >= 1.0 || (share > 0.0 && rng.f64() < share);
        if synthetic {
            synthetic_slot(cfg, aug, step, k, &mut rng, &mut out);
        } else {
            data.slot_samples(cfg.mode, aug, cfg.net.input_size as u32, k, &mut rng, &mut out)?;
        }
    }
    Ok(out)
}

/// The synthetic images of pair slot `k` of step `step`.
fn synthetic_slot(cfg: &TrainConfig, aug: &Augment, step: usize, k: u64, rng: &mut Rng, out: &mut Vec<Sample>) {
    let pick = |rng: &mut Rng, k: u64| -> u64 {
        if cfg.train_pairs == 0 {
            (step as u64) * cfg.pairs_per_step as u64 * 2 + k
        } else {
            rng.next_u64() % cfg.train_pairs
        }
    };
    let size = cfg.net.input_size as u32;
    match cfg.mode {
        Mode::Pairs => {
            let (w, wo) =
                sample::synthetic_pair_styled(cfg.seed, pick(rng, k), cfg.render_size, cfg.style, &aug.assets);
            // One warp for both images of a pair: they differ only by the object.
            let mut r1 = Rng::derive(rng.next_u64(), k);
            let mut r2 = r1.clone();
            out.push(sample::make_sample(&w, aug, size, &mut r1));
            out.push(sample::make_sample(&wo, aug, size, &mut r2));
        }
        Mode::RandomPairs => {
            let view = |index: u64, object: bool| {
                sample::synthetic_view_styled(cfg.seed, index, cfg.render_size, object, cfg.style, &aug.assets)
            };
            let w = view(pick(rng, 2 * k), true);
            let wo = view(pick(rng, 2 * k + 1), false);
            let mut r = Rng::derive(rng.next_u64(), k);
            out.push(sample::make_sample(&w, aug, size, &mut r));
            out.push(sample::make_sample(&wo, aug, size, &mut r));
        }
        Mode::Single => {
            for h in 0..2 {
                let index = pick(rng, 2 * k + h);
                let object = rng.f64() < 0.5;
                let a = sample::synthetic_view_styled(cfg.seed, index, cfg.render_size, object, cfg.style, &aug.assets);
                let mut r = Rng::derive(rng.next_u64(), k);
                out.push(sample::make_sample(&a, aug, size, &mut r));
            }
        }
    }
}

/// Worker threads that prepare the batches of steps `start..` in order, each at most a few
/// steps ahead (bounded channels).
pub struct Loader {
    receivers: Vec<Receiver<(usize, Result<Batch, String>)>>,
    next: usize,
    _handles: Vec<std::thread::JoinHandle<()>>,
}

impl Loader {
    pub fn start(cfg: &TrainConfig, aug: &Augment, start: usize) -> Loader {
        Loader::start_with(cfg, aug, None, start)
    }

    /// A loader that also draws from datasets on disk (decoding, cropping and augmenting in
    /// the workers). A step whose data cannot be read ends the run with the reason.
    pub fn start_with(cfg: &TrainConfig, aug: &Augment, data: Option<Arc<data::TrainData>>, start: usize) -> Loader {
        let workers = cfg.workers.max(1);
        let mut receivers = Vec::new();
        let mut handles = Vec::new();
        for w in 0..workers {
            let (tx, rx): (SyncSender<(usize, Result<Batch, String>)>, _) = sync_channel(2);
            let (cfg, aug, data) = (cfg.clone(), aug.clone(), data.clone());
            handles.push(std::thread::spawn(move || {
                let mut step = start + w;
                while step < cfg.steps {
                    let batch = step_samples_with(&cfg, &aug, data.as_deref(), step)
                        .map(|s| Batch::from_samples(&s))
                        .map_err(|e| e.to_string());
                    let failed = batch.is_err();
                    if tx.send((step, batch)).is_err() || failed {
                        return;
                    }
                    step += workers;
                }
            }));
            receivers.push(rx);
        }
        Loader { receivers, next: start, _handles: handles }
    }

    pub fn next_batch(&mut self) -> Result<Batch, TrainError> {
        let rx = &self.receivers[self.next % self.receivers.len()];
        let (step, batch) = rx.recv().map_err(|e| TrainError::Data(e.to_string()))?;
        let batch = batch.map_err(TrainError::Data)?;
        if step != self.next {
            return Err(TrainError::Data(format!("got step {step}, expected {}", self.next)));
        }
        self.next += 1;
        Ok(batch)
    }
}

/// Loss terms of one step (sums over the batch, averaged per image).
pub struct Losses {
    pub total: Tensor<1>,
    pub heatmap: f32,
    pub pose: f32,
}

/// Visibility-weighted heatmap MSE (summed over pixels, averaged over joints and images)
/// plus the weighted 3-D loss.
pub fn losses(net: &HandNet, batch: &Batch, pose_weight: f32, device: &Device) -> Losses {
    losses_mixed(net, batch, pose_weight, &[], device)
}

/// `losses` with MixStyle at the stages `mixes` names (`HandNet::forward_mixed`).
pub fn losses_mixed(
    net: &HandNet,
    batch: &Batch,
    pose_weight: f32,
    mixes: &[Option<model::FeatureStyle>],
    device: &Device,
) -> Losses {
    let n = batch.n;
    let s = image_side(batch.images.len(), n);
    let hs = s / 4;
    let x = Tensor::<4>::from_data(TensorData::new(batch.images.clone(), [n, 3, s, s]), device);
    let t = Tensor::<4>::from_data(TensorData::new(batch.heatmaps.clone(), [n, NUM_JOINTS, hs, hs]), device);
    let w = Tensor::<2>::from_data(TensorData::new(batch.weights.clone(), [n, NUM_JOINTS]), device);
    let p = Tensor::<2>::from_data(TensorData::new(batch.pose.clone(), [n, 3 * NUM_JOINTS]), device);
    let pw = Tensor::<2>::from_data(TensorData::new(batch.pose_weight.clone(), [n, 1]), device);
    let out = net.forward_mixed(x, mixes);
    let d = out.heatmaps - t;
    let per_joint = (d.clone() * d).sum_dim(3).sum_dim(2).reshape([n, NUM_JOINTS]);
    let hm = (per_joint * w).sum().div_scalar((n * NUM_JOINTS) as f32);
    let dp = out.pose - p;
    let pose = ((dp.clone() * dp).mean_dim(1) * pw).sum().div_scalar(n as f32);
    let heatmap = hm.clone().into_data().try_to_vec::<f32>().ok().and_then(|v| v.first().copied()).unwrap_or(f32::NAN);
    let pose_v = pose.clone().into_data().try_to_vec::<f32>().ok().and_then(|v| v.first().copied()).unwrap_or(f32::NAN);
    Losses { total: hm + pose.mul_scalar(pose_weight), heatmap, pose: pose_v }
}

/// The side of square 3-channel images from their flat length.
fn image_side(len: usize, n: usize) -> usize {
    ((len / (3 * n.max(1))) as f64).sqrt().round() as usize
}

/// Predictions of the burn network for a batch of normalised images (inference mode).
pub fn predict(net: &HandNet, images: &[f32], n: usize, device: &Device) -> (Vec<f32>, Vec<f32>) {
    let s = image_side(images.len(), n);
    let x = Tensor::<4>::from_data(TensorData::new(images.to_vec(), [n, 3, s, s]), device);
    let out = net.forward(x);
    let hm = out.heatmaps.into_data().try_to_vec::<f32>().unwrap_or_default();
    let pose = out.pose.into_data().try_to_vec::<f32>().unwrap_or_default();
    (hm, pose)
}

/// Validation figures on the fixed validation pairs.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Validation {
    pub step: usize,
    /// PCK at 5 px of the 128 px input, with-object and without-object images.
    pub pck5_with_object: f32,
    pub pck5_without_object: f32,
    pub auc_with_object: f32,
    pub auc_without_object: f32,
    /// NaN (`null` in the log) where the with-object images have no 3-D labels.
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_mm_with_object: f32,
}

/// JSON has no NaN: serde_json writes it as `null`, read back here as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f32, D::Error> {
    Ok(Option::<f32>::deserialize(d)?.unwrap_or(f32::NAN))
}

/// The validation set: pairs rendered with a seed of their own, no augmentation.
pub fn validation_set(cfg: &TrainConfig) -> Vec<(Sample, Sample)> {
    validation_set_with(cfg, validation_seed(cfg.seed), cfg.val_pairs, &Augment::none())
}

/// The render seed of a training run's validation pairs: not the training seed, so that
/// no validation pair is a training pair.
pub fn validation_seed(train_seed: u64) -> u64 {
    train_seed ^ 0xFA11_DA7A
}

/// `pairs` validation pairs rendered with `seed`, each image augmented by `aug` (both
/// images of a pair get the same warp, as in training).
pub fn validation_set_with(cfg: &TrainConfig, seed: u64, pairs: usize, aug: &Augment) -> Vec<(Sample, Sample)> {
    (0..pairs as u64)
        .map(|i| {
            let (w, wo) = sample::synthetic_pair(seed, i, cfg.render_size);
            let mut r = Rng::new(i);
            let size = cfg.net.input_size as u32;
            (sample::make_sample(&w, aug, size, &mut r.clone()), sample::make_sample(&wo, aug, size, &mut r))
        })
        .collect()
}

/// Validation figures of the checkpoint in `dir` on `pairs` pairs rendered with `seed` and
/// augmented by `aug`: the same figures as the training log's, on images of one's choosing
/// (clean, or augmented to measure robustness). `step` is the checkpoint's.
pub fn validate_checkpoint(dir: &Path, seed: u64, pairs: usize, aug: &Augment) -> Result<Validation, TrainError> {
    let cfg = read_config(dir)?;
    let state = read_state(dir)?;
    let device = compute_device();
    let net = load_net(dir, &cfg.net, &device)?;
    let set = validation_set_with(&cfg, seed, pairs, aug);
    Ok(validate(&net, &set, state.step, &device))
}

/// 2-D errors (input px) and 3-D errors (mm) of predictions against samples.
pub fn score(samples: &[&Sample], heatmaps: &[f32], pose: &[f32], hs: usize) -> (ErrorSet, ErrorSet) {
    let mut e2 = ErrorSet::new();
    let mut e3 = ErrorSet::new();
    let per = NUM_JOINTS * hs * hs;
    for (i, s) in samples.iter().enumerate() {
        let mut errs = [0.0f32; NUM_JOINTS];
        let mut valid = [false; NUM_JOINTS];
        let kps = export::keypoints_px(&heatmaps[i * per..(i + 1) * per], hs);
        for (j, kp) in kps.iter().enumerate() {
            if let Some(px) = kp {
                errs[j] = ((px[0] - s.joints_px[j][0]).powi(2) + (px[1] - s.joints_px[j][1]).powi(2)).sqrt();
                valid[j] = s.weights[j] > 0.0;
            }
        }
        e2.add_frame(&errs, &valid);
        if s.pose_weight > 0.0 {
            let mut e = [0.0f32; NUM_JOINTS];
            for j in 0..NUM_JOINTS {
                let d: f32 = (0..3).map(|c| (pose[i * 63 + 3 * j + c] - s.pose[3 * j + c]).powi(2)).sum();
                e[j] = d.sqrt() * sample::POSE_SCALE_MM;
            }
            // The wrist is the origin by construction; it is not scored.
            let mut v = [true; NUM_JOINTS];
            v[0] = false;
            e3.add_frame(&e, &v);
        }
    }
    (e2, e3)
}

pub fn validate(net: &HandNet, set: &[(Sample, Sample)], step: usize, device: &Device) -> Validation {
    let with: Vec<&Sample> = set.iter().map(|(w, _)| w).collect();
    let without: Vec<&Sample> = set.iter().map(|(_, wo)| wo).collect();
    validate_lists(net, &with, &without, step, device)
}

/// Validation figures on with-object and without-object images that need not be pairs
/// (a dataset's held-out sequences); an empty list scores 0 (NaN mm).
pub fn validate_lists(
    net: &HandNet,
    with_object: &[&Sample],
    without_object: &[&Sample],
    step: usize,
    device: &Device,
) -> Validation {
    let hs = with_object
        .iter()
        .chain(without_object)
        .next()
        .map(|s| ((s.heatmaps.len() / NUM_JOINTS) as f64).sqrt().round() as usize)
        .unwrap_or(32);
    let mut figures = Vec::new();
    for chosen in [with_object, without_object] {
        let mut hm = Vec::new();
        let mut pose = Vec::new();
        for chunk in chosen.chunks(16) {
            let images: Vec<f32> = chunk.iter().flat_map(|s| s.image.iter().copied()).collect();
            let (h, p) = predict(net, &images, chunk.len(), device);
            hm.extend(h);
            pose.extend(p);
        }
        figures.push(score(chosen, &hm, &pose, hs));
    }
    let range = ThresholdRange { lo: 0.0, hi: 15.0, steps: 31 };
    let auc = |e: &ErrorSet| e.curve(range).map(|c| c.auc).unwrap_or(0.0);
    Validation {
        step,
        pck5_with_object: figures[0].0.pck(5.0).unwrap_or(0.0),
        pck5_without_object: figures[1].0.pck(5.0).unwrap_or(0.0),
        auc_with_object: auc(&figures[0].0),
        auc_without_object: auc(&figures[1].0),
        mean_mm_with_object: figures[0].1.mean().unwrap_or(f32::NAN),
    }
}

/// A checkpoint folder: `config.json`, `model.bpk`, `optimizer.bpk`, `state.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    pub step: usize,
    pub images_seen: u64,
}

/// Writes `dir/name` through a temporary file and a rename, so a reader never sees half of it;
/// the error names the file that failed.
pub fn write_replacing(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), (std::path::PathBuf, std::io::Error)> {
    let tmp = dir.join(format!(".{name}.tmp"));
    std::fs::write(&tmp, bytes).map_err(|e| (tmp.clone(), e))?;
    let dst = dir.join(name);
    std::fs::rename(&tmp, &dst).map_err(|e| (dst, e))
}

pub fn save_checkpoint(
    dir: &Path,
    cfg: &TrainConfig,
    net: &HandNet,
    optim: &ModuleOptimizer,
    state: &TrainState,
) -> Result<(), TrainError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let write = |name: &str, bytes: &[u8]| -> Result<(), TrainError> {
        write_replacing(dir, name, bytes).map_err(|(path, source)| TrainError::Io { path, source })
    };
    let ck = |e: burn::store::RecordError| TrainError::Checkpoint { path: dir.into(), message: e.to_string() };
    let model = net.clone().into_record().into_bytes().map_err(ck)?;
    let opt = optim.into_bytes().map_err(ck)?;
    write("config.json", serde_json::to_string_pretty(cfg).unwrap_or_default().as_bytes())?;
    write("model.bpk", &model)?;
    write("optimizer.bpk", &opt)?;
    // state.json last: a checkpoint is complete only when it names its step.
    write("state.json", serde_json::to_string_pretty(state).unwrap_or_default().as_bytes())
}

/// Reads the step a checkpoint holds (`state.json`, written last).
pub fn read_state(dir: &Path) -> Result<TrainState, TrainError> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    serde_json::from_str(&text).map_err(|e| TrainError::Checkpoint { path, message: e.to_string() })
}

/// Reads a checkpoint's configuration.
pub fn read_config(dir: &Path) -> Result<TrainConfig, TrainError> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    serde_json::from_str(&text).map_err(|e| TrainError::Checkpoint { path, message: e.to_string() })
}

/// Loads the network of checkpoint `dir` built with `net_cfg`; a record that does not fit
/// the configuration is a `ConfigMismatch`.
pub fn load_net(dir: &Path, net_cfg: &NetConfig, device: &Device) -> Result<HandNet, TrainError> {
    let path = dir.join("model.bpk");
    let saved = read_config(dir)?;
    let bytes = std::fs::read(&path).map_err(io(&path))?;
    let record = ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| TrainError::Checkpoint { path: path.clone(), message: e.to_string() })?;
    let net = HandNet::new(net_cfg, device);
    net.try_load_record(record).map_err(|e| TrainError::ConfigMismatch {
        path,
        expected: net_cfg.name.clone(),
        found: saved.net.name.clone(),
        detail: e.to_string(),
    })
}

/// Images on which the batch norms of a network read back from ONNX are re-inflated: clean
/// synthetic crops with a seed of their own.
pub const IMPORT_CALIBRATION_SEED: u64 = 0x1A7_0A7C;

/// Whether `init` names an exported ONNX file rather than a checkpoint folder.
pub fn is_onnx_init(init: &Path) -> bool {
    init.extension().is_some_and(|e| e.eq_ignore_ascii_case("onnx"))
}

/// The starting weights of a fine-tuning run: a checkpoint folder, or an f32 ONNX file that
/// `export` wrote (batch norm re-inflated on 64 synthetic crops, `import`).
/// With `soup`, the average of `init` and those files (all f32 exports of one network), `init`
/// counting as `init_weight` files.
pub fn init_net(
    init: &Path,
    soup: &[PathBuf],
    init_weight: f64,
    net_cfg: &NetConfig,
    device: &Device,
) -> Result<HandNet, TrainError> {
    if !soup.is_empty()
        && let Some(bad) = std::iter::once(init).chain(soup.iter().map(PathBuf::as_path)).find(|p| !is_onnx_init(p))
    {
        return Err(TrainError::Checkpoint {
            path: bad.to_path_buf(),
            message:
                "a soup averages f32 ONNX exports (`export` writes them): --init and every --soup file must be one"
                    .into(),
        });
    }
    if is_onnx_init(init) {
        let flex = Device::flex();
        let calib = export::synthetic_images(IMPORT_CALIBRATION_SEED, 64, net_cfg.input_size);
        let net = import::net_from_onnx_soup(init, soup, init_weight as f32, net_cfg, &calib, &flex)?;
        // Through a record into a network made on the training device, so that its parameters
        // are the tracked leaves a backward pass needs.
        Ok(HandNet::new(net_cfg, device).load_record(net.into_record()))
    } else {
        load_net(init, net_cfg, device)
    }
}

/// One JSON line of the metrics log.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LogLine {
    Train { step: usize, loss: f32, heatmap_loss: f32, pose_loss: f32, learning_rate: f64, images_per_sec: f32 },
    Val(Validation),
}

/// What a finished (or stopped) run reports.
#[derive(Debug)]
pub struct RunSummary {
    pub validations: Vec<Validation>,
    pub final_step: usize,
    /// Draws of dataset items whose images did not decode (counted, skipped, drawn again).
    pub failed_draws: usize,
    /// The files behind them, each with its error.
    pub bad_files: Vec<(PathBuf, String)>,
}

/// Trains into `dir` (checkpoint, `metrics.jsonl`, plots); resumes from the checkpoint there
/// when one exists and its configuration matches. `progress` is called after every step.
/// `stop_after` ends the run early at that step (after its checkpoint), as an interruption
/// would; running again resumes.
pub fn train(
    dir: &Path,
    cfg: &TrainConfig,
    aug: &Augment,
    stop_after: Option<usize>,
    progress: impl FnMut(usize, &LogLine),
) -> Result<RunSummary, TrainError> {
    train_with(dir, cfg, aug, None, stop_after, progress)
}

/// `train` drawing from datasets on disk as well (`cfg.data` must describe `data`, as
/// `TrainData::records` gives it). Validation uses the data's held-out sequences where there
/// are any, else the synthetic validation pairs; the split is written to `split.json`.
pub fn train_with(
    dir: &Path,
    cfg: &TrainConfig,
    aug: &Augment,
    data: Option<Arc<data::TrainData>>,
    stop_after: Option<usize>,
    mut progress: impl FnMut(usize, &LogLine),
) -> Result<RunSummary, TrainError> {
    let device = compute_device().autodiff();
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let state_path = dir.join("state.json");
    let mut optim = AdamWConfig::new().with_weight_decay(cfg.weight_decay as f32).init();
    let (mut net, mut state) = if state_path.is_file() {
        let saved = read_config(dir)?;
        if saved != *cfg {
            let diff = if saved.net != cfg.net { "network" } else { "training settings" };
            return Err(TrainError::ConfigMismatch {
                path: dir.join("config.json"),
                expected: cfg.net.name.clone(),
                found: saved.net.name.clone(),
                detail: format!("{diff} differ; train into another folder or pass the same options"),
            });
        }
        let net = load_net(dir, &cfg.net, &device)?;
        let opt_path = dir.join("optimizer.bpk");
        let bytes = std::fs::read(&opt_path).map_err(io(&opt_path))?;
        optim = optim
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| TrainError::Checkpoint { path: opt_path, message: e.to_string() })?;
        let state = read_state(dir)?;
        log::info!("resuming {} at step {}", dir.display(), state.step);
        (net, state)
    } else {
        // Same seed, same initial weights: burn's initialisers draw from the device's seed.
        device.seed(cfg.seed);
        let net = match &cfg.init_from {
            Some(init) => {
                log::info!("initialising from {}", init.display());
                for other in &cfg.soup {
                    log::info!("averaged with {} (soup)", other.display());
                }
                init_net(init, &cfg.soup, cfg.init_weight, &cfg.net, &device)?
            }
            None => HandNet::new(&cfg.net, &device),
        };
        (net, TrainState { step: 0, images_seen: 0 })
    };
    let (val_with, val_without) = match data.as_deref() {
        Some(d) if !d.validation_items().is_empty() => {
            let path = dir.join("split.json");
            let text = serde_json::to_string_pretty(&d.split_listing()).unwrap_or_default();
            std::fs::write(&path, text + "\n").map_err(io(&path))?;
            d.validation_samples(cfg.net.input_size as u32, cfg.val_pairs)
        }
        _ => validation_set(cfg).into_iter().unzip(),
    };
    let val_refs: (Vec<&Sample>, Vec<&Sample>) = (val_with.iter().collect(), val_without.iter().collect());
    let validate_now =
        |net: &HandNet, step: usize| validate_lists(net, &val_refs.0, &val_refs.1, step, &device.clone().inner());
    let log_path = dir.join("metrics.jsonl");
    let mut log_file = std::fs::OpenOptions::new().create(true).append(true).open(&log_path).map_err(io(&log_path))?;
    // Lines logged after the checkpoint by an interrupted run are dropped: the resumed run
    // logs those steps again.
    truncate_log_after(&log_path, state.step)?;
    let mut validations = read_validations(&log_path);
    let emit = |line: &LogLine, file: &mut std::fs::File| -> Result<(), TrainError> {
        use std::io::Write;
        let text = serde_json::to_string(line).unwrap_or_default();
        writeln!(file, "{text}").map_err(io(&log_path))
    };
    if state.step == 0 {
        let v = validate_now(&net.valid(), 0);
        let line = LogLine::Val(v);
        emit(&line, &mut log_file)?;
        progress(0, &line);
        validations.push(v);
        if cfg.steps == 0 {
            // A run of no steps keeps its starting weights as the checkpoint: `--init` read
            // back, to validate or export exactly what fine-tuning starts from.
            save_checkpoint(dir, cfg, &net, &optim, &state)?;
        }
    }
    let mut loader = Loader::start_with(cfg, aug, data.clone(), state.step);
    let mut t_last = Instant::now();
    while state.step < cfg.steps {
        let batch = loader.next_batch()?;
        let lr = cfg.learning_rate_at(state.step);
        // MixStyle's draws: a stream of their own per step, so a resumed run mixes as the
        // uninterrupted one would and a run without it draws nothing.
        let mixes = if cfg.mixstyle > 0.0 || cfg.dsu > 0.0 {
            let mut rng = Rng::derive(cfg.seed ^ MIXSTYLE_STREAM, state.step as u64);
            model::FeatureStyle::for_step(cfg.mixstyle, cfg.dsu, batch.n, &cfg.net.stage_channels, &mut rng)
        } else {
            Vec::new()
        };
        let l = losses_mixed(&net, &batch, cfg.pose_weight, &mixes, &device);
        let loss_value = l.heatmap + cfg.pose_weight * l.pose;
        let grads = GradientsParams::from_grads(l.total.backward(), &net);
        net = optim.step(lr, net, grads);
        state.step += 1;
        state.images_seen += batch.n as u64;
        let dt = t_last.elapsed().as_secs_f32();
        t_last = Instant::now();
        let line = LogLine::Train {
            step: state.step,
            loss: loss_value,
            heatmap_loss: l.heatmap,
            pose_loss: l.pose,
            learning_rate: lr,
            images_per_sec: batch.n as f32 / dt.max(1e-6),
        };
        emit(&line, &mut log_file)?;
        progress(state.step, &line);
        if state.step % cfg.val_every == 0 || state.step == cfg.steps {
            let v = validate_now(&net.valid(), state.step);
            let line = LogLine::Val(v);
            emit(&line, &mut log_file)?;
            progress(state.step, &line);
            validations.push(v);
        }
        if state.step % cfg.checkpoint_every == 0 || state.step == cfg.steps {
            save_checkpoint(dir, cfg, &net, &optim, &state)?;
            plot::training_plots(dir, &log_path)
                .map_err(|e| TrainError::Checkpoint { path: dir.join("loss.png"), message: e.to_string() })?;
        }
        if stop_after.is_some_and(|s| state.step >= s) {
            break;
        }
    }
    Ok(RunSummary {
        validations,
        final_step: state.step,
        failed_draws: data.as_deref().map(|d| d.failed_draws()).unwrap_or(0),
        bad_files: data.as_deref().map(|d| d.bad_files()).unwrap_or_default(),
    })
}

/// Keeps the lines of the metrics log up to `step`.
fn truncate_log_after(path: &Path, step: usize) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| match serde_json::from_str::<LogLine>(l) {
            Ok(LogLine::Train { step: s, .. }) => s <= step,
            Ok(LogLine::Val(v)) => v.step <= step,
            Err(_) => false,
        })
        .collect();
    let mut out = kept.join("\n");
    if !out.is_empty() {
        out.push('\n');
    }
    std::fs::write(path, out).map_err(io(path))
}

/// The validation lines of a metrics log (empty when it does not exist).
pub fn read_validations(path: &Path) -> Vec<Validation> {
    read_log(path)
        .into_iter()
        .filter_map(|l| match l {
            LogLine::Val(v) => Some(v),
            _ => None,
        })
        .collect()
}

pub fn read_log(path: &Path) -> Vec<LogLine> {
    std::fs::read_to_string(path)
        .map(|t| t.lines().filter_map(|l| serde_json::from_str(l).ok()).collect())
        .unwrap_or_default()
}

/// Convenience for callers that already hold a shared background list.
pub fn augment_for(cfg: &TrainConfig, backgrounds: Arc<Vec<image::RgbImage>>) -> Augment {
    Augment::at(cfg.augment, backgrounds)
        .with_randconv(cfg.randconv)
        .with_erase(cfg.erase)
        .with_image_edge(cfg.image_edge)
}

// Without the gpu feature only: with it, asking for the GPU is not an error.
#[cfg(all(test, not(feature = "gpu")))]
mod tests {
    use super::*;

    #[test]
    fn gpu_without_the_feature_is_a_clear_error_and_training_stays_on_the_cpu() {
        let e = set_compute(Compute::Gpu).unwrap_err().to_string();
        assert!(e.contains("no GPU backend") && e.contains("--features gpu"), "{e}");
        assert!(set_compute(Compute::Cpu).is_ok());
        assert_eq!(COMPUTE.get().copied(), Some(Compute::Cpu));
    }
}
