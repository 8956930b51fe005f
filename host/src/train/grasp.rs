//! The grasp classifier: a 3-layer MLP on the canonical 63-d pose, trained on the synthetic
//! rig's grasps (33 Feix types, or their 17 Cutkosky classes), exported to ONNX, with
//! accuracy, per-class accuracy and a confusion matrix.

use std::path::Path;

use burn::module::Module;
use burn::nn::loss::CrossEntropyLossConfig;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rayon::prelude::*;
use serde::Serialize;

use crate::hand::{HandGeometry, HandShape};
use crate::onnx::GraphBuilder;
use crate::rng::Rng;
use crate::synth::scene::sample_moment_with;
use egograsp::contract::{
    CARD_FORMAT_VERSION, InputSpec, ModelCard, ModelKind, OutputRole, OutputSpec, Precision, Provenance,
};
use egograsp::grasp::canonical_pose;
use egograsp::skeleton::{JOINT_NAMES, NUM_JOINTS};
use egograsp::taxonomy::{Feix, NUM_FEIX, Taxonomy};

use super::sample::POSE_SCALE_MM;

/// The random stream of `synthetic_poses`' builds, apart from the poses'.
const BUILD_STREAM: u64 = 0xB0_11D5;

#[derive(Module, Debug)]
pub struct GraspMlp {
    pub l1: Linear,
    pub l2: Linear,
    pub l3: Linear,
}

impl GraspMlp {
    pub fn new(hidden: usize, classes: usize, device: &Device) -> Self {
        GraspMlp {
            l1: LinearConfig::new(3 * NUM_JOINTS, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            l3: LinearConfig::new(hidden, classes).init(device),
        }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.l3.forward(relu(self.l2.forward(relu(self.l1.forward(x)))))
    }
}

/// Class index of a Feix type in a taxonomy.
pub fn class_of(feix: Feix, taxonomy: Taxonomy) -> usize {
    match taxonomy {
        Taxonomy::Feix33 => feix.index(),
        Taxonomy::Cutkosky17 => feix.cutkosky().index(),
    }
}

/// Synthetic labelled poses: sample `i` holds Feix type `i mod 33`, its joint angles
/// jittered by `theta_sigma_rad` (the rig's own is `grasps::THETA_JITTER_RAD`) before the grip
/// closes on the object, its joints perturbed by Gaussian noise of `noise_mm` per coordinate
/// (the keypoint model's 3-D error is of that order, so the classifier must not rely on finer
/// detail).
///
/// With `builds`, each pose's hand has a build of its own (`HandShape::sample`, from a random
/// stream apart from the pose's, so the postures are those drawn without it).
pub fn synthetic_poses(
    seed: u64,
    count: usize,
    noise_mm: f32,
    theta_sigma_rad: f64,
    builds: bool,
) -> Vec<([f32; 3 * NUM_JOINTS], Feix)> {
    let base = HandGeometry::default();
    (0..count)
        .into_par_iter()
        .filter_map(|i| {
            let mut rng = Rng::derive(seed, i as u64);
            let feix = Feix::from_index(i % NUM_FEIX).ok()?;
            let geometry = match builds {
                true => base.with_shape(HandShape::sample(&mut Rng::derive(seed ^ BUILD_STREAM, i as u64))),
                false => base.clone(),
            };
            let m = sample_moment_with(&geometry, Some(feix), theta_sigma_rad, &mut rng);
            let joints: [[f32; 3]; NUM_JOINTS] = std::array::from_fn(|j| {
                let p = m.joints_mm[j];
                let n = |r: &mut Rng| r.normal() as f32 * noise_mm;
                [p.x as f32 + n(&mut rng), p.y as f32 + n(&mut rng), p.z as f32 + n(&mut rng)]
            });
            canonical_pose(&joints, POSE_SCALE_MM).map(|p| (p, feix))
        })
        .collect()
}

/// Accuracy figures of a classifier.
#[derive(Debug, Clone, Serialize)]
pub struct GraspReport {
    pub taxonomy: &'static str,
    pub samples: usize,
    pub accuracy: f32,
    pub per_class_accuracy: Vec<Option<f32>>,
    /// Rows: true class, columns: predicted class.
    pub confusion: Vec<Vec<u32>>,
}

pub fn report(predicted: &[usize], truth: &[usize], taxonomy: Taxonomy) -> GraspReport {
    let n = taxonomy.num_classes();
    let mut confusion = vec![vec![0u32; n]; n];
    for (&p, &t) in predicted.iter().zip(truth) {
        if p < n && t < n {
            confusion[t][p] += 1;
        }
    }
    let correct: u32 = (0..n).map(|i| confusion[i][i]).sum();
    let per_class_accuracy = confusion
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let total: u32 = row.iter().sum();
            (total > 0).then(|| row[i] as f32 / total as f32)
        })
        .collect();
    GraspReport {
        taxonomy: taxonomy.as_str(),
        samples: truth.len(),
        accuracy: correct as f32 / truth.len().max(1) as f32,
        per_class_accuracy,
        confusion,
    }
}

/// The confusion matrix as a PNG: one cell per class pair, darker for more of the row.
pub fn confusion_png(r: &GraspReport, path: &Path) -> Result<(), image::ImageError> {
    let n = r.confusion.len();
    let cell = 16u32;
    let mut img = image::RgbImage::from_pixel(n as u32 * cell + 2, n as u32 * cell + 2, image::Rgb([255, 255, 255]));
    for (t, row) in r.confusion.iter().enumerate() {
        let total = row.iter().sum::<u32>().max(1) as f32;
        for (p, &c) in row.iter().enumerate() {
            let v = 1.0 - c as f32 / total;
            let col = if t == p {
                [(255.0 * v) as u8, (255.0 * v) as u8, 255]
            } else {
                [255, (255.0 * v) as u8, (255.0 * v) as u8]
            };
            for y in 0..cell - 1 {
                for x in 0..cell - 1 {
                    img.put_pixel(1 + p as u32 * cell + x, 1 + t as u32 * cell + y, image::Rgb(col));
                }
            }
        }
    }
    img.save(path)
}

/// Options of `egograsp-host grasp train`.
#[derive(Debug, Clone)]
pub struct GraspTrainConfig {
    pub taxonomy: Taxonomy,
    pub samples: usize,
    pub steps: usize,
    pub batch: usize,
    pub hidden: usize,
    pub learning_rate: f64,
    pub noise_mm: f32,
    /// σ of the joint-angle jitter of the ground-truth poses (radians;
    /// `grasps::THETA_JITTER_RAD` is the rig's).
    pub theta_sigma_rad: f64,
    /// A build of its own for each ground-truth pose's hand (`HandShape::sample`).
    pub builds: bool,
    /// Share of every batch drawn from the keypoint model's poses, when there are any.
    pub model_share: f32,
    pub seed: u64,
}

/// Trains the classifier; returns it with its accuracy on a held-out set (another seed).
/// `predicted` (the keypoint model's own poses, see `eval::predicted_poses`) fills
/// `model_share` of every batch when given, so the classifier learns the model's errors,
/// which are structured (fingers pulled toward the mean pose), not only jitter.
pub fn train_classifier(cfg: &GraspTrainConfig, predicted: &[([f32; 63], Feix)]) -> (GraspMlp, GraspReport) {
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let data = synthetic_poses(cfg.seed, cfg.samples, cfg.noise_mm, cfg.theta_sigma_rad, cfg.builds);
    let classes = cfg.taxonomy.num_classes();
    let mut net = GraspMlp::new(cfg.hidden, classes, &device);
    let mut optim = AdamWConfig::new().with_weight_decay(1e-4).init();
    let loss_fn = CrossEntropyLossConfig::new().init(&device);
    let mut rng = Rng::new(cfg.seed ^ 0x6A);
    // Samples of every batch taken from the model's poses: the first ones.
    let from_model = if predicted.is_empty() {
        0
    } else {
        ((cfg.batch as f32 * cfg.model_share.clamp(0.0, 1.0)).round() as usize).min(cfg.batch)
    };
    for step in 0..cfg.steps {
        let mut xs = Vec::with_capacity(cfg.batch * 63);
        let mut ys = Vec::with_capacity(cfg.batch);
        for b in 0..cfg.batch {
            let (p, f) =
                if b < from_model { &predicted[rng.below(predicted.len())] } else { &data[rng.below(data.len())] };
            xs.extend_from_slice(p);
            ys.push(class_of(*f, cfg.taxonomy) as i64);
        }
        let x = Tensor::<2>::from_data(TensorData::new(xs, [cfg.batch, 63]), &device);
        let y = Tensor::<1, Int>::from_data(TensorData::new(ys, [cfg.batch]), &device);
        let loss = loss_fn.forward(net.forward(x), y);
        let t = step as f64 / cfg.steps as f64;
        let lr = cfg.learning_rate * 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(lr, net, grads);
    }
    let net = net.valid();
    let test = synthetic_poses(
        cfg.seed ^ 0x7E57,
        (cfg.samples / 5).max(NUM_FEIX),
        cfg.noise_mm,
        cfg.theta_sigma_rad,
        cfg.builds,
    );
    let rep = evaluate_mlp(&net, &test, cfg.taxonomy);
    (net, rep)
}

pub fn predict_mlp(net: &GraspMlp, poses: &[[f32; 63]]) -> Vec<usize> {
    let device = Device::flex();
    let xs: Vec<f32> = poses.iter().flat_map(|p| p.iter().copied()).collect();
    let x = Tensor::<2>::from_data(TensorData::new(xs, [poses.len(), 63]), &device);
    let logits = net.forward(x).into_data().try_to_vec::<f32>().unwrap_or_default();
    let c = logits.len() / poses.len().max(1);
    logits
        .chunks(c.max(1))
        .map(|row| row.iter().enumerate().fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b }).0)
        .collect()
}

pub fn evaluate_mlp(net: &GraspMlp, data: &[([f32; 63], Feix)], taxonomy: Taxonomy) -> GraspReport {
    let poses: Vec<[f32; 63]> = data.iter().map(|d| d.0).collect();
    let truth: Vec<usize> = data.iter().map(|d| class_of(d.1, taxonomy)).collect();
    report(&predict_mlp(net, &poses), &truth, taxonomy)
}

fn weights(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}
fn bias(l: &Linear, n: usize) -> Vec<f32> {
    l.bias.as_ref().map(|b| b.val().into_data().try_to_vec::<f32>().unwrap_or_default()).unwrap_or(vec![0.0; n])
}

/// The classifier as ONNX (three Gemm layers, f32: it is 0.1 M MACs) and its card.
pub fn export_classifier(
    net: &GraspMlp,
    taxonomy: Taxonomy,
    name: &str,
    provenance: Provenance,
) -> (Vec<u8>, ModelCard) {
    let mut g = GraphBuilder::new(name);
    g.input_f32("pose", &[1, 63]);
    let mut x = "pose".to_string();
    let layers = [&net.l1, &net.l2, &net.l3];
    for (i, l) in layers.iter().enumerate() {
        let [cin, cout] = l.weight.val().dims();
        let w = g.const_f32("w", &[cin, cout], &weights(l.weight.val()));
        let b = g.const_f32("b", &[cout], &bias(l, cout));
        if i + 1 == layers.len() {
            g.node("Gemm", &[&x, &w, &b], &["logits"], &[]);
        } else {
            let h = g.op("Gemm", &[&x, &w, &b], &[]);
            x = g.op("Relu", &[&h], &[]);
        }
    }
    g.output_f32("logits", &[1, taxonomy.num_classes()]);
    let card = ModelCard {
        format_version: CARD_FORMAT_VERSION,
        name: name.into(),
        kind: ModelKind::Grasp,
        file: format!("{name}.onnx"),
        precision: Precision::F32,
        input: InputSpec {
            name: "pose".into(),
            shape: vec![1, 63],
            channel_order: None,
            pixel_scale: 1.0,
            mean: vec![],
            std: vec![],
        },
        outputs: vec![OutputSpec {
            name: "logits".into(),
            role: OutputRole::Logits,
            shape: vec![1, taxonomy.num_classes()],
        }],
        joint_order: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        taxonomy: Some(taxonomy),
        pose_scale_mm: Some(POSE_SCALE_MM),
        provenance,
        metrics: Default::default(),
    };
    (g.into_bytes("egograsp-host grasp"), card)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::grasps::THETA_JITTER_RAD;
    use egograsp::skeleton::joint_index;

    /// Wrist to middle MCP (mm) of each canonical pose: the palm's length.
    fn palm_lengths(poses: &[([f32; 63], Feix)]) -> Vec<f32> {
        let middle_mcp = joint_index("middle_mcp").unwrap();
        poses.iter().map(|(p, _)| p[3 * middle_mcp + 1] * POSE_SCALE_MM).collect()
    }

    fn spread(v: &[f32]) -> (f32, f32) {
        let mean = v.iter().sum::<f32>() / v.len() as f32;
        (mean, (v.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / v.len() as f32).sqrt())
    }

    #[test]
    fn builds_vary_the_palm_and_keep_the_grasps_and_the_postures_of_the_stream() {
        let base = synthetic_poses(5, 132, 0.0, THETA_JITTER_RAD, false);
        assert_eq!(base, synthetic_poses(5, 132, 0.0, THETA_JITTER_RAD, false));
        let built = synthetic_poses(5, 132, 0.0, THETA_JITTER_RAD, true);
        assert_eq!(base.len(), built.len());
        assert!(base.iter().zip(&built).all(|(a, b)| a.1 == b.1), "the same grasp types in turn");
        // The base hand has one palm (93 mm); builds spread it over 0.86–1.06 of that.
        let (m0, s0) = spread(&palm_lengths(&base));
        let (m1, s1) = spread(&palm_lengths(&built));
        assert!((m0 - 93.0).abs() < 0.5 && s0 < 0.1, "base palm {m0} ± {s0} mm");
        assert!((m1 - 0.96 * 93.0).abs() < 2.0 && s1 > 3.5 && s1 < 7.0, "built palms {m1} ± {s1} mm");
        // Wider joint-angle jitter moves the postures, not the grasp types.
        let wide = synthetic_poses(5, 132, 0.0, 0.2, false);
        let moved = base.iter().zip(&wide).filter(|(a, b)| a.0 != b.0).count();
        assert!(moved > 120 && base.iter().zip(&wide).all(|(a, b)| a.1 == b.1), "{moved}");
    }
}
