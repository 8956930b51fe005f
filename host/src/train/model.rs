//! The keypoint network in burn: a ResNet encoder with a width multiplier, three 2x
//! upsampling stages written as four 2x2 phase convolutions plus depth-to-space (the form
//! that exports to an all-int8 graph, DESIGN.md), 1x1 heatmap head, and a pooled MLP for
//! the 3-D pose.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use egograsp::skeleton::NUM_JOINTS;

/// The network's shape, saved beside every checkpoint so that a checkpoint can be checked
/// against the configuration it is loaded into.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetConfig {
    pub name: String,
    /// Basic blocks per stage: [2, 2, 2, 2] is ResNet-18, [3, 4, 6, 3] ResNet-34.
    pub blocks: [usize; 4],
    /// Channels of the stem and the four stages.
    pub stem_channels: usize,
    pub stage_channels: [usize; 4],
    /// Channels after each of the three upsampling stages.
    pub decoder_channels: [usize; 3],
    /// Hidden width of the 3-D pose MLP.
    pub pose_hidden: usize,
    pub input_size: usize,
    /// Skip connections: each decoder stage's output plus a 1x1 convolution of the encoder
    /// stage of the same resolution (a U-Net / FPN lateral). Absent in older run folders.
    #[serde(default)]
    pub skips: bool,
}

impl NetConfig {
    /// The paper's SimpleBaseline: ResNet-34, 256-channel decoder.
    pub fn paper() -> Self {
        NetConfig {
            name: "paper".into(),
            blocks: [3, 4, 6, 3],
            stem_channels: 64,
            stage_channels: [64, 128, 256, 512],
            decoder_channels: [256, 256, 256],
            pose_hidden: 512,
            input_size: 128,
            skips: false,
        }
    }

    /// The shipped model: ResNet-18 at half width, a light decoder (about 0.23 G MACs).
    pub fn edge() -> Self {
        NetConfig {
            name: "edge".into(),
            blocks: [2, 2, 2, 2],
            stem_channels: 32,
            stage_channels: [32, 64, 128, 256],
            decoder_channels: [128, 128, 64],
            pose_hidden: 256,
            input_size: 128,
            skips: false,
        }
    }

    /// `edge` on 96x96 crops (24x24 heatmaps): the same weights fit, at 56 % of the MACs.
    pub fn edge96() -> Self {
        NetConfig { name: "edge96".into(), input_size: 96, ..Self::edge() }
    }

    /// `edge96` with skip connections (`skips`): the 3x3 bottleneck of a 96-px crop no longer
    /// carries every position alone. 2.3 % more MACs; `edge96`'s weights fit it as they are
    /// (the laterals start at zero, so the network starts as the file it was read from).
    pub fn edge96s() -> Self {
        NetConfig { name: "edge96s".into(), skips: true, ..Self::edge96() }
    }

    /// `tiny` with skip connections, for tests.
    pub fn tiny_skips() -> Self {
        NetConfig { name: "tiny-skips".into(), skips: true, ..Self::tiny() }
    }

    /// For tests and smoke training: a quarter-width ResNet-10 on 64x64 crops.
    pub fn tiny() -> Self {
        NetConfig {
            name: "tiny".into(),
            blocks: [1, 1, 1, 1],
            stem_channels: 16,
            stage_channels: [16, 24, 32, 48],
            decoder_channels: [32, 32, 32],
            pose_hidden: 64,
            input_size: 64,
            skips: false,
        }
    }

    pub fn named(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "edge" => Some(Self::edge()),
            "edge96" => Some(Self::edge96()),
            "edge96s" => Some(Self::edge96s()),
            "tiny" => Some(Self::tiny()),
            "tiny-skips" => Some(Self::tiny_skips()),
            _ => None,
        }
    }

    pub const NAMES: [&'static str; 6] = ["paper", "edge", "edge96", "edge96s", "tiny", "tiny-skips"];

    /// The encoder stage that decoder stage `i`'s lateral reads, with `skips`; else none.
    pub fn lateral_stage(&self, i: usize) -> Option<usize> {
        lateral_stage_of(self.stage_channels.len(), i).filter(|_| self.skips)
    }

    /// Heatmap side: the input downsampled 32x by the encoder and upsampled 8x.
    pub fn heatmap_size(&self) -> usize {
        self.input_size / 4
    }

    /// Multiply-accumulates of one forward pass (convolutions and linear layers).
    pub fn macs(&self) -> u64 {
        let mut macs = 0u64;
        let conv =
            |out_side: usize, cin: usize, cout: usize, k: usize| (out_side * out_side * cin * cout * k * k) as u64;
        let mut side = self.input_size / 2;
        macs += conv(side, 3, self.stem_channels, 7);
        side /= 2;
        let mut cin = self.stem_channels;
        for (stage, (&n, &c)) in self.blocks.iter().zip(&self.stage_channels).enumerate() {
            for b in 0..n {
                let stride2 = stage > 0 && b == 0;
                if stride2 {
                    side /= 2;
                }
                macs += conv(side, cin, c, 3) + conv(side, c, c, 3);
                if stride2 || cin != c {
                    macs += conv(side, cin, c, 1);
                }
                cin = c;
            }
        }
        for (i, &c) in self.decoder_channels.iter().enumerate() {
            // Four 2x2 phase convolutions at the input side.
            macs += 4 * conv(side, cin, c, 2);
            side *= 2;
            cin = c;
            if let Some(s) = self.lateral_stage(i) {
                macs += conv(side, self.stage_channels[s], c, 1);
            }
        }
        macs += conv(side, cin, NUM_JOINTS, 1);
        let enc = *self.stage_channels.last().unwrap_or(&0);
        macs += (enc * self.pose_hidden + self.pose_hidden * 3 * NUM_JOINTS) as u64;
        macs
    }
}

/// Conv (no bias) + batch norm; ReLU is applied by the caller where the graph has one.
#[derive(Module, Debug)]
pub struct ConvBn {
    pub conv: Conv2d,
    pub bn: BatchNorm,
}

impl ConvBn {
    pub(crate) fn new(
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        padding: PaddingConfig2d,
        device: &Device,
    ) -> Self {
        ConvBn {
            conv: Conv2dConfig::new([cin, cout], [k, k])
                .with_stride([stride, stride])
                .with_padding(padding)
                .with_bias(false)
                .init(device),
            bn: BatchNormConfig::new(cout).init(device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.bn.forward(self.conv.forward(x))
    }
}

/// A ResNet basic block.
#[derive(Module, Debug)]
pub struct Block {
    pub conv1: ConvBn,
    pub conv2: ConvBn,
    pub downsample: Option<ConvBn>,
}

impl Block {
    pub(crate) fn new(cin: usize, cout: usize, stride: usize, device: &Device) -> Self {
        let p1 = PaddingConfig2d::Explicit(1, 1, 1, 1);
        Block {
            conv1: ConvBn::new(cin, cout, 3, stride, p1.clone(), device),
            conv2: ConvBn::new(cout, cout, 3, 1, p1, device),
            downsample: (stride != 1 || cin != cout)
                .then(|| ConvBn::new(cin, cout, 1, stride, PaddingConfig2d::Valid, device)),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let skip = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let y = relu(self.conv1.forward(x));
        relu(self.conv2.forward(y) + skip)
    }
}

/// Padding (top, left, bottom, right) of the 2x2 convolution of output phase (a, b): phase 0
/// of an axis reads input rows i-1 and i, phase 1 rows i and i+1, as a 4x4 stride-2
/// transposed convolution with padding 1 does.
pub fn phase_padding(a: usize, b: usize) -> [usize; 4] {
    [1 - a, 1 - b, a, b]
}

/// 2x upsampling equivalent to ConvTranspose 4x4 / stride 2 / pad 1: four 2x2 convolutions,
/// one per output phase, interleaved by depth-to-space; then batch norm and ReLU.
#[derive(Module, Debug)]
pub struct Upsample {
    pub phases: Vec<Conv2d>,
    pub bn: BatchNorm,
}

impl Upsample {
    pub(crate) fn new(cin: usize, cout: usize, device: &Device) -> Self {
        let phases = (0..4)
            .map(|p| {
                let [t, l, b, r] = phase_padding(p / 2, p % 2);
                Conv2dConfig::new([cin, cout], [2, 2])
                    .with_padding(PaddingConfig2d::Explicit(t, l, b, r))
                    .with_bias(false)
                    .init(device)
            })
            .collect();
        Upsample { phases, bn: BatchNormConfig::new(cout).init(device) }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.bn.forward(self.interleaved(x)))
    }

    /// The four phase convolutions interleaved into the 2x upsampled map, before batch norm.
    pub fn interleaved(&self, x: Tensor<4>) -> Tensor<4> {
        let [n, _, h, w] = x.dims();
        let outs: Vec<Tensor<4>> = self.phases.iter().map(|c| c.forward(x.clone())).collect();
        let c = outs[0].dims()[1];
        // [N, 4, C, H, W] with phase index a*2+b, i.e. ONNX DepthToSpace in DCR order.
        let stacked: Tensor<5> = Tensor::stack(outs, 1);
        stacked.reshape([n, 2, 2, c, h, w]).permute([0, 3, 4, 1, 5, 2]).reshape([n, c, 2 * h, 2 * w])
    }
}

/// What one forward pass gives.
pub struct NetOutput {
    /// [N, 21, S, S]
    pub heatmaps: Tensor<4>,
    /// [N, 63], wrist-relative joints divided by the pose scale.
    pub pose: Tensor<2>,
}

/// The whole keypoint network.
#[derive(Module, Debug)]
pub struct HandNet {
    pub stem: ConvBn,
    pub pool: MaxPool2d,
    pub stages: Vec<Vec<Block>>,
    pub decoder: Vec<Upsample>,
    /// One per decoder stage with `NetConfig::skips`, else none.
    pub laterals: Vec<ConvBn>,
    pub head: Conv2d,
    pub pose1: Linear,
    pub pose2: Linear,
}

/// A lateral's output is multiplied by this in the forward pass (and folded into the export),
/// so that its batch norm's γ, which starts at 0, moves this much faster under Adam than a
/// parameter of scale 1 would: a new path in a fine-tune of a few hundred steps has to grow
/// from nothing while everything else only adjusts.
pub const LATERAL_GAIN: f32 = 8.0;

/// A lateral whose output is zero until it learns: γ = β = 0 behind random 1x1 weights.
pub(crate) fn zero_lateral(cin: usize, cout: usize, device: &Device) -> ConvBn {
    let mut l = ConvBn::new(cin, cout, 1, 1, PaddingConfig2d::Valid, device);
    l.bn.gamma = burn::module::Param::from_tensor(Tensor::zeros([cout], device));
    l.bn.beta = burn::module::Param::from_tensor(Tensor::zeros([cout], device));
    l
}

impl HandNet {
    pub fn new(cfg: &NetConfig, device: &Device) -> Self {
        let stem = ConvBn::new(3, cfg.stem_channels, 7, 2, PaddingConfig2d::Explicit(3, 3, 3, 3), device);
        let pool = MaxPool2dConfig::new([3, 3])
            .with_strides([2, 2])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init();
        let mut cin = cfg.stem_channels;
        let mut stages = Vec::new();
        for (s, (&n, &c)) in cfg.blocks.iter().zip(&cfg.stage_channels).enumerate() {
            let mut blocks = Vec::new();
            for b in 0..n {
                let stride = if s > 0 && b == 0 { 2 } else { 1 };
                blocks.push(Block::new(cin, c, stride, device));
                cin = c;
            }
            stages.push(blocks);
        }
        let enc = cin;
        let mut decoder = Vec::new();
        let mut laterals = Vec::new();
        for (i, &c) in cfg.decoder_channels.iter().enumerate() {
            decoder.push(Upsample::new(cin, c, device));
            if let Some(s) = cfg.lateral_stage(i) {
                laterals.push(zero_lateral(cfg.stage_channels[s], c, device));
            }
            cin = c;
        }
        HandNet {
            stem,
            pool,
            stages,
            decoder,
            laterals,
            head: Conv2dConfig::new([cin, NUM_JOINTS], [1, 1]).init(device),
            pose1: LinearConfig::new(enc, cfg.pose_hidden).init(device),
            pose2: LinearConfig::new(cfg.pose_hidden, 3 * NUM_JOINTS).init(device),
        }
    }

    /// `x`: [N, 3, S, S] normalised images.
    pub fn forward(&self, x: Tensor<4>) -> NetOutput {
        self.forward_mixed(x, &[])
    }

    /// `forward` in training with MixStyle or DSU: `mixes[s]`, where there is one, changes the
    /// feature statistics of the images after encoder stage `s`.
    pub fn forward_mixed(&self, x: Tensor<4>, mixes: &[Option<FeatureStyle>]) -> NetOutput {
        let mut y = self.pool.forward(relu(self.stem.forward(x)));
        let mut features = Vec::with_capacity(self.stages.len());
        for (s, stage) in self.stages.iter().enumerate() {
            for block in stage {
                y = block.forward(y);
            }
            if let Some(Some(m)) = mixes.get(s) {
                y = m.apply(y);
            }
            if !self.laterals.is_empty() {
                features.push(y.clone());
            }
        }
        let [n, c, _, _] = y.dims();
        let pooled = y.clone().mean_dims(&[2, 3]).reshape([n, c]);
        let pose = self.pose2.forward(relu(self.pose1.forward(pooled)));
        for (i, up) in self.decoder.iter().enumerate() {
            y = up.forward(y);
            if let (Some(l), Some(f)) = (self.laterals.get(i), lateral_input(&features, i)) {
                y = relu(y + l.forward(f.clone()).mul_scalar(LATERAL_GAIN));
            }
        }
        NetOutput { heatmaps: self.head.forward(y), pose }
    }
}

/// MixStyle (Zhou, Yang, Qiao & Xiang, ICLR 2021) at one encoder stage of one training step:
/// each image's per-channel feature mean and deviation, the statistics that carry its style
/// (colour, texture, contrast), are mixed with those of a partner image of the batch, weight
/// `lambda` ~ Beta(0.1, 0.1), while its normalised content stays its own. Training only: the
/// exported graph never sees it, so it costs nothing on the device.
#[derive(Debug, Clone, PartialEq)]
pub struct StyleMix {
    /// Image `i` takes the statistics of image `partner[i]` (a permutation of the batch).
    pub partner: Vec<usize>,
    /// Image `i` keeps `lambda[i]` of its own statistics.
    pub lambda: Vec<f32>,
}

/// MixStyle's Beta parameter, the paper's 0.1: most draws are near 0 or 1, so most images
/// take mostly one style, their own or their partner's.
pub const MIXSTYLE_ALPHA: f64 = 0.1;

/// The encoder stages after which MixStyle may mix: the first two, where features still
/// carry style more than the hand's pose (the paper's res1 and res2).
pub const MIXSTYLE_STAGES: usize = 2;

impl StyleMix {
    /// A random partner (a permutation of `n`) and weight for each of `n` images.
    pub fn draw(n: usize, rng: &mut crate::rng::Rng) -> StyleMix {
        let mut partner: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            partner.swap(i, rng.below(i + 1));
        }
        let lambda = (0..n).map(|_| rng.beta(MIXSTYLE_ALPHA, MIXSTYLE_ALPHA) as f32).collect();
        StyleMix { partner, lambda }
    }

    /// `y` [N, C, H, W] with each image's channel statistics mixed. The statistics are
    /// detached, as in the paper: gradients flow through the normalised features only.
    pub fn apply(&self, y: Tensor<4>) -> Tensor<4> {
        let [n, _, _, _] = y.dims();
        if n != self.partner.len() || n < 2 {
            return y;
        }
        let device = y.device();
        let (normed, mu, sigma) = channel_statistics(y);
        let partner = self.partner.iter().map(|&i| i as i64).collect::<Vec<_>>();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(partner, [n]), &device);
        let lam = Tensor::<4>::from_data(TensorData::new(self.lambda.clone(), [n, 1, 1, 1]), &device);
        let rest = lam.clone().neg().add_scalar(1.0);
        let mu_mix = mu.clone() * lam.clone() + mu.select(0, idx.clone()) * rest.clone();
        let sigma_mix = sigma.clone() * lam + sigma.select(0, idx) * rest;
        normed * sigma_mix + mu_mix
    }
}

/// Each image's per-channel mean and deviation over its positions (detached) and its features
/// normalised by them: [N, C, H, W], [N, C, 1, 1], [N, C, 1, 1].
fn channel_statistics(y: Tensor<4>) -> (Tensor<4>, Tensor<4>, Tensor<4>) {
    let mu = y.clone().mean_dims(&[2, 3]).detach();
    let centred = y - mu.clone();
    let var = (centred.clone() * centred.clone()).mean_dims(&[2, 3]).detach();
    let sigma = var.add_scalar(1e-6).sqrt();
    (centred / sigma.clone(), mu, sigma)
}

/// DSU, "uncertainty modelling of domain shifts" (Li et al., ICLR 2022), at one encoder
/// stage of one step: each image's channel mean and deviation moved by Gaussian noise scaled
/// by how much that statistic varies over the batch. Where MixStyle only recombines styles
/// the batch holds, this draws styles beyond them. Training only.
#[derive(Debug, Clone, PartialEq)]
pub struct StyleNoise {
    /// Standard normal draws, [2, N, C]: for the means, then for the deviations.
    pub eps: Vec<f32>,
    pub n: usize,
    pub c: usize,
}

impl StyleNoise {
    pub fn draw(n: usize, c: usize, rng: &mut crate::rng::Rng) -> StyleNoise {
        StyleNoise { eps: (0..2 * n * c).map(|_| rng.normal() as f32).collect(), n, c }
    }

    /// `y` [N, C, H, W] with each image's channel statistics moved by the noise.
    pub fn apply(&self, y: Tensor<4>) -> Tensor<4> {
        let [n, c, _, _] = y.dims();
        if n != self.n || c != self.c || n < 2 {
            return y;
        }
        let device = y.device();
        let (normed, mu, sigma) = channel_statistics(y);
        // The statistics' spread over the batch, per channel: [1, C, 1, 1].
        let spread = |t: Tensor<4>| {
            let m = t.clone().mean_dim(0);
            let d = t - m;
            (d.clone() * d).mean_dim(0).add_scalar(1e-6).sqrt()
        };
        let (s_mu, s_sigma) = (spread(mu.clone()), spread(sigma.clone()));
        let eps = |k: usize| {
            let part = self.eps[k * n * c..(k + 1) * n * c].to_vec();
            Tensor::<4>::from_data(TensorData::new(part, [n, c, 1, 1]), &device)
        };
        let mu_new = mu + eps(0) * s_mu;
        let sigma_new = sigma + eps(1) * s_sigma;
        normed * sigma_new + mu_new
    }
}

/// What changes the features' style after one encoder stage in a training step.
#[derive(Debug, Clone, PartialEq)]
pub enum FeatureStyle {
    Mix(StyleMix),
    Noise(StyleNoise),
}

impl FeatureStyle {
    pub fn apply(&self, y: Tensor<4>) -> Tensor<4> {
        match self {
            FeatureStyle::Mix(m) => m.apply(y),
            FeatureStyle::Noise(d) => d.apply(y),
        }
    }

    /// The style changes of one training step of `n` images: after each of the first
    /// `MIXSTYLE_STAGES` stages (of `stage_channels`), MixStyle with probability `mix`, else
    /// DSU with probability `noise`. One uniform draw per stage decides, so a run without DSU
    /// draws as one from before it.
    pub fn for_step(
        mix: f64,
        noise: f64,
        n: usize,
        stage_channels: &[usize],
        rng: &mut crate::rng::Rng,
    ) -> Vec<Option<FeatureStyle>> {
        stage_channels
            .iter()
            .take(MIXSTYLE_STAGES)
            .map(|&c| {
                let r = rng.f64();
                if r < mix {
                    Some(FeatureStyle::Mix(StyleMix::draw(n, rng)))
                } else if r < mix + noise {
                    Some(FeatureStyle::Noise(StyleNoise::draw(n, c, rng)))
                } else {
                    None
                }
            })
            .collect()
    }
}

/// Of `stages` encoder stages, the one whose output has the resolution of decoder stage `i`'s
/// output: the decoder doubles the bottleneck's side at each stage, and each earlier encoder
/// stage is twice the side of the next.
fn lateral_stage_of(stages: usize, i: usize) -> Option<usize> {
    stages.checked_sub(2 + i)
}

/// The encoder output (one per stage) that decoder stage `i`'s lateral reads.
pub(crate) fn lateral_input<T>(features: &[T], i: usize) -> Option<&T> {
    lateral_stage_of(features.len(), i).and_then(|s| features.get(s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_is_within_the_mac_budget_and_paper_is_the_resnet34_baseline() {
        let edge = NetConfig::edge().macs();
        assert!(edge <= 300_000_000, "edge {edge} MACs");
        assert!(edge >= 150_000_000, "edge {edge} MACs");
        // ResNet-34 at 128x128 is 1.2 G MACs; the 256-channel decoder adds about 0.35 G.
        let paper = NetConfig::paper().macs();
        assert!((1_400_000_000..1_700_000_000).contains(&paper), "paper {paper} MACs");
    }

    #[test]
    fn mixstyle_swaps_channel_statistics_and_keeps_the_normalised_content() {
        let device = Device::flex();
        // Two images of 2 channels, 2x2: image 1 is image 0 scaled by 3 and shifted by 5.
        let a = [1.0f32, 2.0, 3.0, 6.0, -1.0, 0.0, 1.0, 4.0];
        let b: Vec<f32> = a.iter().map(|v| 3.0 * v + 5.0).collect();
        let y = Tensor::<4>::from_data(TensorData::new([a.to_vec(), b.clone()].concat(), [2, 2, 2, 2]), &device);
        let read = |t: Tensor<4>| t.into_data().try_to_vec::<f32>().unwrap();
        // lambda 0: each image takes its partner's statistics outright, so with partners
        // swapped image 0 becomes image 1 and back.
        let swap = StyleMix { partner: vec![1, 0], lambda: vec![0.0, 0.0] };
        let out = read(swap.apply(y.clone()));
        for (o, e) in out.iter().zip(b.iter().chain(a.iter())) {
            assert!((o - e).abs() < 1e-3, "{out:?}");
        }
        // lambda 1, or itself as partner: unchanged.
        let keep = StyleMix { partner: vec![1, 0], lambda: vec![1.0, 1.0] };
        let same = StyleMix { partner: vec![0, 1], lambda: vec![0.3, 0.8] };
        for m in [keep, same] {
            for (o, e) in read(m.apply(y.clone())).iter().zip(a.iter().chain(b.iter())) {
                assert!((o - e).abs() < 1e-3);
            }
        }
        // lambda 0.5 between them: mean 0.5 * (m + 3m + 5), deviation 0.5 * (s + 3s) = 2s.
        let half = StyleMix { partner: vec![1, 0], lambda: vec![0.5, 0.5] };
        let out = read(half.apply(y));
        let mean0 = (out[0] + out[1] + out[2] + out[3]) / 4.0;
        assert!((mean0 - (0.5 * (3.0 + 3.0 * 3.0 + 5.0))).abs() < 1e-3, "{out:?}");
        // A draw is a permutation, with weights in [0, 1]; a step at p = 0 mixes nothing.
        let mut rng = crate::rng::Rng::new(3);
        let m = StyleMix::draw(8, &mut rng);
        let mut sorted = m.partner.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..8).collect::<Vec<_>>());
        assert!(m.lambda.iter().all(|l| (0.0..=1.0).contains(l)));
        let channels = [4, 8, 16];
        assert!(FeatureStyle::for_step(0.0, 0.0, 8, &channels, &mut rng).iter().all(Option::is_none));
        let all = FeatureStyle::for_step(1.0, 0.0, 8, &channels, &mut rng);
        assert_eq!(all.len(), MIXSTYLE_STAGES);
        assert!(all.iter().all(|m| matches!(m, Some(FeatureStyle::Mix(_)))));
        let noise = FeatureStyle::for_step(0.0, 1.0, 8, &channels, &mut rng);
        assert!(matches!(&noise[1], Some(FeatureStyle::Noise(d)) if d.c == 8 && d.eps.len() == 2 * 8 * 8));
        // Without DSU the draws are MixStyle's alone: the same stream gives the same mixes.
        let a = FeatureStyle::for_step(0.5, 0.0, 8, &channels, &mut crate::rng::Rng::new(5));
        let b = FeatureStyle::for_step(0.5, 0.0, 8, &channels, &mut crate::rng::Rng::new(5));
        assert_eq!(a, b);
        // In the network: p = 0's forward is the plain one.
        let net = HandNet::new(&NetConfig::tiny(), &device);
        let x = Tensor::<4>::ones([2, 3, 64, 64], &device);
        let plain = net.forward(x.clone()).heatmaps.into_data().try_to_vec::<f32>().unwrap();
        let none = net.forward_mixed(x, &[None, None]).heatmaps.into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(plain, none);
    }

    #[test]
    fn dsu_moves_statistics_by_their_spread_over_the_batch_and_keeps_the_content() {
        let device = Device::flex();
        // Two images of 1 channel, 2 positions: means 1 and 3 (spread 1), deviations 1 and 1
        // (spread 0).
        let y = Tensor::<4>::from_data(TensorData::new(vec![0.0f32, 2.0, 2.0, 4.0], [2, 1, 1, 2]), &device);
        let read = |t: Tensor<4>| t.into_data().try_to_vec::<f32>().unwrap();
        // Zero noise: unchanged.
        let zero = StyleNoise { eps: vec![0.0; 4], n: 2, c: 1 };
        for (o, e) in read(zero.apply(y.clone())).iter().zip([0.0, 2.0, 2.0, 4.0]) {
            assert!((o - e).abs() < 1e-3);
        }
        // Mean noise +2 for image 0: its mean moves by 2 x spread 1; the deviation noise has
        // nothing but the 1e-3 floor to scale (both deviations are 1).
        let moved = StyleNoise { eps: vec![2.0, 0.0, 5.0, 5.0], n: 2, c: 1 };
        let out = read(moved.apply(y));
        for (o, e) in out.iter().zip([2.0, 4.0, 2.0, 4.0]) {
            assert!((o - e).abs() < 1e-2, "{out:?}");
        }
    }

    #[test]
    fn shapes_of_the_outputs() {
        let device = Device::flex();
        let cfg = NetConfig::tiny();
        let net = HandNet::new(&cfg, &device);
        let out = net.forward(Tensor::zeros([2, 3, 64, 64], &device));
        assert_eq!(out.heatmaps.dims(), [2, NUM_JOINTS, 16, 16]);
        assert_eq!(out.pose.dims(), [2, 3 * NUM_JOINTS]);
    }
}
