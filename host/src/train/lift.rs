//! The 2-D → 3-D pose lifter: a small residual MLP that reads the 21 decoded keypoints'
//! shape (`egograsp::lift::lift_input`) and gives the wrist-relative 3-D joints, as the paper's
//! 3-D pose is "extracted from the 2-d heatmaps only". It learns from the kinematic hand's own
//! projections (`sample::pair_joints`: the training pairs' poses, views and cameras, without
//! rendering), with the keypoints disturbed as a keypoint model's are, so what it learns has
//! nothing of our renderer's look in it; the keypoint model's pooled-feature pose head does.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;
use serde::Serialize;

use crate::rng::Rng;
use crate::synth::look::Assets;
use egograsp::lift::{LIFT_INPUT_LEN, lift_input};
use egograsp::skeleton::{NUM_JOINTS, WRIST};

use super::sample::{POSE_SCALE_MM, Style, pair_joints};

/// Side (px) of the crop camera the lifter's poses are projected into; the input is
/// scale-free, so this only fixes the lens' pixel grid.
pub const LIFT_CROP_PX: u32 = 256;

#[derive(Module, Debug)]
pub struct LiftMlp {
    pub l1: Linear,
    pub l2: Linear,
    pub l3: Linear,
    pub l4: Linear,
}

impl LiftMlp {
    pub fn new(hidden: usize, device: &Device) -> Self {
        LiftMlp {
            l1: LinearConfig::new(LIFT_INPUT_LEN, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            l3: LinearConfig::new(hidden, hidden).init(device),
            l4: LinearConfig::new(hidden, 3 * NUM_JOINTS).init(device),
        }
    }

    /// [N, 42] lifter inputs → [N, 63] wrist-relative joints / `POSE_SCALE_MM`. Two residual
    /// layers (Martinez et al., "A simple yet effective baseline for 3d human pose
    /// estimation", ICCV 2017, without its batch norm and dropout).
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let h1 = relu(self.l1.forward(x));
        let h2 = relu(self.l2.forward(h1.clone())) + h1;
        let h3 = relu(self.l3.forward(h2.clone())) + h2;
        self.l4.forward(h3)
    }
}

/// How the training keypoints are disturbed, in units of the hand's 2-D spread (the RMS
/// distance of the joints from their centroid, about a quarter of a hand crop's side).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LiftNoise {
    /// Each sample's Gaussian σ per coordinate is drawn uniformly in [0, this].
    pub max_sigma: f32,
    /// Share of joints moved much further: a heatmap's peak on the wrong finger.
    pub outlier_share: f32,
    /// σ of those joints' displacement.
    pub outlier_sigma: f32,
}

impl Default for LiftNoise {
    fn default() -> Self {
        LiftNoise { max_sigma: 0.15, outlier_share: 0.05, outlier_sigma: 0.5 }
    }
}

/// Options of `egograsp-host lift train`.
#[derive(Debug, Clone)]
pub struct LiftTrainConfig {
    /// Distinct poses drawn (each is re-disturbed and re-rotated every time it is used).
    pub samples: usize,
    pub steps: usize,
    pub batch: usize,
    pub hidden: usize,
    pub learning_rate: f64,
    pub noise: LiftNoise,
    /// In-plane rotation range (rad) of the crops, as the keypoint training's augmentation.
    pub max_rotation_rad: f32,
    pub style: Style,
    /// Posture variety of the poses (`--posture`).
    pub posture: f64,
    pub seed: u64,
}

/// One pose of the pool: its keypoints in the crop camera (px) and its joints in that
/// camera's frame (mm).
pub type LiftPose = ([[f32; 2]; NUM_JOINTS], [[f32; 3]; NUM_JOINTS]);

/// `count` poses of the training pairs of a run with `seed` (items 0..count), all of whose
/// joints project into the camera.
pub fn lift_pool(seed: u64, count: usize, style: Style, posture: f64) -> Vec<LiftPose> {
    let assets = Assets { posture, ..Assets::default() };
    (0..count as u64)
        .into_par_iter()
        .map(|i| pair_joints(seed, i, LIFT_CROP_PX, style, &assets))
        .filter(|(p2, p3)| p2.iter().all(|p| p[0].is_finite() && p[1].is_finite()) && p3.iter().all(|p| p[2] > 1.0))
        .collect()
}

/// The 3-D target of a pose: wrist-relative, / `POSE_SCALE_MM`, turned about the camera axis
/// by `angle` as `sample::encode` turns the keypoint model's.
pub fn lift_target(joints_3d_mm: &[[f32; 3]; NUM_JOINTS], angle: f32) -> [f32; 3 * NUM_JOINTS] {
    let (sn, cs) = angle.sin_cos();
    let w = joints_3d_mm[WRIST];
    let mut out = [0.0; 3 * NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        let d = [joints_3d_mm[j][0] - w[0], joints_3d_mm[j][1] - w[1], joints_3d_mm[j][2] - w[2]];
        out[3 * j] = (cs * d[0] + sn * d[1]) / POSE_SCALE_MM;
        out[3 * j + 1] = (-sn * d[0] + cs * d[1]) / POSE_SCALE_MM;
        out[3 * j + 2] = d[2] / POSE_SCALE_MM;
    }
    out
}

/// One training example of `pose`: turned by a random angle, disturbed by `noise`.
pub fn lift_example(
    pose: &LiftPose,
    noise: &LiftNoise,
    max_rotation_rad: f32,
    rng: &mut Rng,
) -> Option<([f32; LIFT_INPUT_LEN], [f32; 3 * NUM_JOINTS])> {
    let angle = rng.range(-1.0, 1.0) as f32 * max_rotation_rad;
    let (sn, cs) = angle.sin_cos();
    // The image turned by `angle` (the crop's rotation in `sample::crop_affine`): only the
    // shape matters, so about the origin.
    let turned = pose.0.map(|[x, y]| [cs * x + sn * y, -sn * x + cs * y]);
    let clean = lift_input(&turned, false)?;
    let sigma = rng.f64() as f32 * noise.max_sigma;
    let mut noisy = [[0.0f32; 2]; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        let outlier = rng.f64() < f64::from(noise.outlier_share);
        let s = if outlier { noise.outlier_sigma } else { sigma };
        noisy[j] = [clean[2 * j] + s * rng.normal() as f32, clean[2 * j + 1] + s * rng.normal() as f32];
    }
    Some((lift_input(&noisy, false)?, lift_target(&pose.1, angle)))
}

/// Mean 3-D error (mm per joint, wrist-relative, the wrist left out) of `net` on `examples`.
pub fn mean_error_mm(net: &LiftMlp, examples: &[([f32; LIFT_INPUT_LEN], [f32; 3 * NUM_JOINTS])]) -> f32 {
    if examples.is_empty() {
        return f32::NAN;
    }
    let inputs: Vec<[f32; LIFT_INPUT_LEN]> = examples.iter().map(|e| e.0).collect();
    let pred = predict(net, &inputs);
    let mut sum = 0.0f64;
    for (p, e) in pred.iter().zip(examples) {
        for j in 1..NUM_JOINTS {
            let d: f32 = (0..3).map(|c| (p[3 * j + c] - e.1[3 * j + c]).powi(2)).sum();
            sum += f64::from(d.sqrt() * POSE_SCALE_MM);
        }
    }
    (sum / (examples.len() * (NUM_JOINTS - 1)) as f64) as f32
}

/// The lifter's output for each input row.
pub fn predict(net: &LiftMlp, inputs: &[[f32; LIFT_INPUT_LEN]]) -> Vec<[f32; 3 * NUM_JOINTS]> {
    let device = Device::flex();
    let xs: Vec<f32> = inputs.iter().flat_map(|p| p.iter().copied()).collect();
    let x = Tensor::<2>::from_data(TensorData::new(xs, [inputs.len(), LIFT_INPUT_LEN]), &device);
    let v = net.forward(x).into_data().try_to_vec::<f32>().unwrap_or_default();
    v.chunks_exact(3 * NUM_JOINTS).map(|c| std::array::from_fn(|i| c[i])).collect()
}

/// Figures of a trained lifter on poses of another seed.
#[derive(Debug, Clone, Serialize)]
pub struct LiftReport {
    pub held_out_poses: usize,
    /// From the exact projections.
    pub clean_mm: f32,
    /// From projections disturbed by the training noise.
    pub noisy_mm: f32,
}

/// Trains the lifter; returns it with its error on held-out poses (seed `seed ^ 0x7E57`).
pub fn train_lifter(cfg: &LiftTrainConfig, progress: &dyn Fn(usize, f32)) -> (LiftMlp, LiftReport) {
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let pool = lift_pool(cfg.seed, cfg.samples, cfg.style, cfg.posture);
    let mut net = LiftMlp::new(cfg.hidden, &device);
    let mut optim = AdamWConfig::new().with_weight_decay(1e-4).init();
    let mut rng = Rng::new(cfg.seed ^ 0x11F7);
    for step in 0..cfg.steps {
        let mut xs = Vec::with_capacity(cfg.batch * LIFT_INPUT_LEN);
        let mut ys = Vec::with_capacity(cfg.batch * 3 * NUM_JOINTS);
        let mut n = 0;
        while n < cfg.batch && !pool.is_empty() {
            if let Some((x, y)) = lift_example(&pool[rng.below(pool.len())], &cfg.noise, cfg.max_rotation_rad, &mut rng)
            {
                xs.extend_from_slice(&x);
                ys.extend_from_slice(&y);
                n += 1;
            }
        }
        if n == 0 {
            break;
        }
        let x = Tensor::<2>::from_data(TensorData::new(xs, [n, LIFT_INPUT_LEN]), &device);
        let y = Tensor::<2>::from_data(TensorData::new(ys, [n, 3 * NUM_JOINTS]), &device);
        // Per-joint Euclidean distance: the figure evaluation reports, and less pulled by the
        // outliers than a squared error.
        let d = net.forward(x) - y;
        let d = d.reshape([n * NUM_JOINTS, 3]);
        let loss = (d.clone() * d).sum_dim(1).add_scalar(1e-8).sqrt().mean();
        let t = step as f64 / cfg.steps.max(1) as f64;
        let lr = cfg.learning_rate * 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
        if step % 500 == 0 || step + 1 == cfg.steps {
            let v = loss.clone().into_data().try_to_vec::<f32>().ok().and_then(|v| v.first().copied());
            progress(step, v.unwrap_or(f32::NAN) * POSE_SCALE_MM);
        }
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(lr, net, grads);
    }
    let net = net.valid();
    let test = lift_pool(cfg.seed ^ 0x7E57, (cfg.samples / 10).max(200), cfg.style, cfg.posture);
    let mut r = Rng::new(cfg.seed ^ 0x7E57);
    let none = LiftNoise { max_sigma: 0.0, outlier_share: 0.0, outlier_sigma: 0.0 };
    let clean: Vec<_> = test.iter().filter_map(|p| lift_example(p, &none, 0.0, &mut r)).collect();
    let noisy: Vec<_> = test.iter().filter_map(|p| lift_example(p, &cfg.noise, cfg.max_rotation_rad, &mut r)).collect();
    let report = LiftReport {
        held_out_poses: clean.len(),
        clean_mm: mean_error_mm(&net, &clean),
        noisy_mm: mean_error_mm(&net, &noisy),
    };
    (net, report)
}

/// 3-D errors on a labelled dataset: the keypoint model's own pose head, the lifter on the
/// model's decoded keypoints, and the lifter on the labelled keypoints (what the lifter does
/// with a perfect 2-D estimate).
#[derive(Debug, Clone, Serialize)]
pub struct LiftEvalReport {
    pub dataset: String,
    pub subset: Option<&'static str>,
    pub frames: usize,
    pub skipped_frames: usize,
    pub head_mm: f32,
    pub lifted_mm: f32,
    pub lifted_from_labels_mm: Option<f32>,
    /// The mean of the head's and the lifter's joints.
    pub averaged_mm: f32,
}

/// Scores `lift` (the lifter's output for one frame's keypoints in its image pixels, and the
/// hand's side) against the keypoint model `model`'s own head on `source`.
pub fn lift_evaluate(
    model: &std::path::Path,
    source: &crate::eval::Source,
    subset: Option<crate::eval::Subset>,
    lift: &mut dyn FnMut(&[[f32; 2]; NUM_JOINTS], bool) -> Option<[[f32; 3]; NUM_JOINTS]>,
) -> Result<LiftEvalReport, crate::eval::EvalError> {
    use egograsp::estimate::{HandEstimate, KeypointEstimator};
    use egograsp::model::LoadedModel;
    let mut est = KeypointEstimator::new(LoadedModel::load(model)?)?;
    let (mut out, mut scratch) = (HandEstimate::default(), HandEstimate::default());
    let new = egograsp::metrics::ErrorSet::new;
    let (mut head, mut lifted, mut labels, mut averaged) = (new(), new(), new(), new());
    let mut frames = 0;
    let mut skipped = 0;
    let name = crate::eval::for_each_frame(source, subset, &mut skipped, |a| {
        if !a.in_view.iter().any(|&v| v) || a.joints_3d_mm.is_none() {
            return Ok(());
        }
        crate::eval::estimate_frame(&mut est, a, &mut scratch, &mut out)?;
        let Some((e, valid)) = crate::eval::errors_3d(a, &out.joints_mm) else { return Ok(()) };
        frames += 1;
        head.add_frame(&e, &valid);
        let kp = out.keypoints.map(|k| k.xy_px);
        if let Some(l) = lift(&kp, a.left_hand) {
            if let Some(p) = crate::eval::errors_3d(a, &l) {
                lifted.add_frame(&p.0, &p.1);
            }
            let mean: [[f32; 3]; NUM_JOINTS] =
                std::array::from_fn(|j| std::array::from_fn(|c| 0.5 * (l[j][c] + out.joints_mm[j][c])));
            if let Some(p) = crate::eval::errors_3d(a, &mean) {
                averaged.add_frame(&p.0, &p.1);
            }
        }
        if a.in_view.iter().all(|&v| v) {
            if let Some(p) = lift(&a.joints_2d_px, a.left_hand).and_then(|p| crate::eval::errors_3d(a, &p)) {
                labels.add_frame(&p.0, &p.1);
            }
        }
        Ok(())
    })?;
    Ok(LiftEvalReport {
        dataset: name,
        subset: subset.map(crate::eval::Subset::name),
        frames,
        skipped_frames: skipped,
        head_mm: head.mean().unwrap_or(f32::NAN),
        lifted_mm: lifted.mean().unwrap_or(f32::NAN),
        lifted_from_labels_mm: labels.mean(),
        averaged_mm: averaged.mean().unwrap_or(f32::NAN),
    })
}

/// `lift_evaluate`'s lifter from a burn network: keypoints → wrist-relative joints in mm, a
/// left hand mirrored in and out.
pub fn burn_lifter(net: &LiftMlp) -> impl FnMut(&[[f32; 2]; NUM_JOINTS], bool) -> Option<[[f32; 3]; NUM_JOINTS]> + '_ {
    move |kp, left| {
        let x = lift_input(kp, left)?;
        let p = predict(net, &[x]).into_iter().next()?;
        let sign = if left { -1.0 } else { 1.0 };
        Some(std::array::from_fn(|j| {
            [sign * p[3 * j] * POSE_SCALE_MM, p[3 * j + 1] * POSE_SCALE_MM, p[3 * j + 2] * POSE_SCALE_MM]
        }))
    }
}
