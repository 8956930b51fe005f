//! Reading a trained network back out of the f32 ONNX file that `export` wrote, so that a user
//! who has only the shipped `models/*-f32.onnx` can fine-tune it (`train --init FILE.onnx`).
//!
//! The export folded every batch norm into its convolution, so the file holds `W' = s·W` and
//! `b' = β − s·μ` but not the statistics. Loading puts `W'` back into the convolution and
//! re-inflates each batch norm so that the network computes exactly what the file computes
//! in inference, *and* trains like a batch-normalised network: the per-channel mean `m` and
//! variance `v` of `W'·x` are measured on calibration images, then `running_mean = m`,
//! `running_var = v`, `γ = √(v + ε)`, `β = m + b'`. Inference is then
//! `(y − m)/√(v + ε)·√(v + ε) + m + b' = y + b'` whatever `m` and `v` are, and in training the
//! batch statistics are close to `m` and `v`, so the first steps do not see a different network.
//! What is lost is the original γ/β split (only their product with the statistics survives),
//! so weight decay acts on slightly different parameters than in the original run.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use burn::module::{Param, RunningState};
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use prost::Message;

use super::model::{Block, ConvBn, HandNet, LATERAL_GAIN, NetConfig, Upsample, lateral_input};
use crate::detect::net::{DetConfig, DetNet};
use egograsp::detector::DET_CHANNELS;
use egograsp::skeleton::NUM_JOINTS;

/// Why an ONNX file cannot be read back into a network.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: not an ONNX model: {message}", path.display())]
    Decode { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Graph { path: PathBuf, message: String },
}

/// One weighted layer of the file, in graph order.
struct Layer {
    op: String,
    dims: Vec<usize>,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

fn tensor_values(t: &tract_onnx::pb::TensorProto) -> Option<Vec<f32>> {
    if !t.float_data.is_empty() {
        return Some(t.float_data.clone());
    }
    if !t.raw_data.len().is_multiple_of(4) || t.data_type != tract_onnx::pb::tensor_proto::DataType::Float as i32 {
        return None;
    }
    Some(t.raw_data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

fn read_graph(path: &Path) -> Result<tract_onnx::pb::GraphProto, ImportError> {
    let bytes = std::fs::read(path).map_err(|source| ImportError::Io { path: path.into(), source })?;
    let model = tract_onnx::pb::ModelProto::decode(bytes.as_slice())
        .map_err(|e| ImportError::Decode { path: path.into(), message: e.to_string() })?;
    model.graph.ok_or_else(|| ImportError::Graph { path: path.into(), message: "no graph".into() })
}

/// The first graph input's fixed dimensions (`None` for a symbolic or missing one).
fn input_dims(graph: &tract_onnx::pb::GraphProto) -> Option<Vec<usize>> {
    use tract_onnx::pb::{tensor_shape_proto::dimension::Value, type_proto::Value as Type};
    let Type::TensorType(t) = graph.input.first()?.r#type.as_ref()?.value.as_ref()?;
    t.shape
        .as_ref()?
        .dim
        .iter()
        .map(|d| match d.value {
            Some(Value::DimValue(v)) if v > 0 => Some(v as usize),
            _ => None,
        })
        .collect()
}

fn read_layers(path: &Path) -> Result<Vec<Layer>, ImportError> {
    let graph = read_graph(path)?;
    if graph.node.iter().any(|n| n.op_type == "QLinearConv") {
        return Err(ImportError::Graph {
            path: path.into(),
            message: "is an int8 graph; fine-tuning starts from the f32 export (e.g. models/edge-f32.onnx)".into(),
        });
    }
    let inits: HashMap<&str, &tract_onnx::pb::TensorProto> =
        graph.initializer.iter().map(|t| (t.name.as_str(), t)).collect();
    let value = |name: &str| -> Result<(Vec<usize>, Vec<f32>), ImportError> {
        let t = inits.get(name).ok_or_else(|| ImportError::Graph {
            path: path.into(),
            message: format!("initializer `{name}` is missing"),
        })?;
        let v = tensor_values(t).ok_or_else(|| ImportError::Graph {
            path: path.into(),
            message: format!("initializer `{name}` is not f32 data"),
        })?;
        let dims: Vec<usize> = t.dims.iter().map(|&d| d.max(0) as usize).collect();
        if dims.iter().product::<usize>() != v.len() {
            return Err(ImportError::Graph {
                path: path.into(),
                message: format!("initializer `{name}`: {} values for shape {dims:?}", v.len()),
            });
        }
        Ok((dims, v))
    };
    let mut layers = Vec::new();
    for node in &graph.node {
        if node.op_type != "Conv" && node.op_type != "Gemm" {
            continue;
        }
        let (w, b) = match (node.input.get(1), node.input.get(2)) {
            (Some(w), Some(b)) => (w, b),
            _ => {
                return Err(ImportError::Graph {
                    path: path.into(),
                    message: format!("{} node `{}` lacks its weight or bias", node.op_type, node.name),
                });
            }
        };
        let (dims, weight) = value(w)?;
        let (_, bias) = value(b)?;
        layers.push(Layer { op: node.op_type.clone(), dims, weight, bias });
    }
    Ok(layers)
}

/// The weighted layers of `path`, averaged with those of each file of `soup` (f32 exports of
/// the same network, fine-tuned from one parent): a uniform model soup (Wortsman et al.,
/// "Model soups", ICML 2022). Averaging the folded weights is averaging the networks'
/// inference-time parameters; the batch norms are then re-inflated on the average.
/// `path` counts as `init_weight` files: a soup given as `path` stands for its ingredients, so
/// that adding runs to it gives the uniform soup of them all without their files.
fn soup_layers(path: &Path, soup: &[PathBuf], init_weight: f32) -> Result<Vec<Layer>, ImportError> {
    let mut layers = read_layers(path)?;
    if !soup.is_empty() {
        // `path` may itself be a soup of `init_weight` files: it counts as that many.
        for l in &mut layers {
            l.weight.iter_mut().chain(l.bias.iter_mut()).for_each(|v| *v *= init_weight);
        }
    }
    for other in soup {
        let more = read_layers(other)?;
        if more.len() != layers.len() {
            return Err(ImportError::Graph {
                path: other.clone(),
                message: format!(
                    "has {} weighted layers where {} has {}: a soup needs one network",
                    more.len(),
                    path.display(),
                    layers.len()
                ),
            });
        }
        for (i, (a, b)) in layers.iter_mut().zip(&more).enumerate() {
            if a.op != b.op || a.dims != b.dims || a.bias.len() != b.bias.len() {
                return Err(ImportError::Graph {
                    path: other.clone(),
                    message: format!(
                        "weighted layer {} is {} {:?} where {} has {} {:?}: a soup needs one network",
                        i + 1,
                        b.op,
                        b.dims,
                        path.display(),
                        a.op,
                        a.dims
                    ),
                });
            }
            a.weight.iter_mut().zip(&b.weight).for_each(|(x, y)| *x += y);
            a.bias.iter_mut().zip(&b.bias).for_each(|(x, y)| *x += y);
        }
    }
    if !soup.is_empty() {
        let k = 1.0 / (init_weight + soup.len() as f32);
        for l in &mut layers {
            l.weight.iter_mut().chain(l.bias.iter_mut()).for_each(|v| *v *= k);
        }
    }
    Ok(layers)
}

/// Consumes the file's layers in the order `Ir::from_net` wrote them, checking each shape.
struct Reader<'a> {
    path: &'a Path,
    layers: std::vec::IntoIter<Layer>,
    index: usize,
}

impl Reader<'_> {
    fn next(&mut self, op: &str, dims: &[usize], what: &str) -> Result<Layer, ImportError> {
        self.index += 1;
        let layer = self.layers.next().ok_or_else(|| ImportError::Graph {
            path: self.path.into(),
            message: format!("ends before {what} (weighted layer {})", self.index),
        })?;
        if layer.op != op || layer.dims != dims {
            return Err(ImportError::Graph {
                path: self.path.into(),
                message: format!(
                    "weighted layer {} ({what}) is {} {:?}, the configuration expects {op} {dims:?}",
                    self.index, layer.op, layer.dims
                ),
            });
        }
        Ok(layer)
    }

    /// Whether the next layer is `op` of shape `dims` (an optional layer's test).
    fn next_is(&self, op: &str, dims: &[usize]) -> bool {
        self.layers.as_slice().first().is_some_and(|l| l.op == op && l.dims == dims)
    }

    /// Every weighted layer of the file was taken: it is the configuration's network.
    fn finish(&self, config_name: &str) -> Result<(), ImportError> {
        let left = self.layers.len();
        if left == 0 {
            return Ok(());
        }
        Err(ImportError::Graph {
            path: self.path.into(),
            message: format!(
                "holds {} weighted layers, configuration `{config_name}` has {}",
                self.index + left,
                self.index
            ),
        })
    }
}

fn param<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Param<Tensor<D>> {
    Param::from_data(TensorData::new(values, shape), device)
}

fn set_conv(conv: &mut Conv2d, weight: Vec<f32>, device: &Device) {
    let dims = conv.weight.val().dims();
    conv.weight = param(weight, dims, device);
}

/// Batch norm that adds `bias` in inference, with placeholder statistics (mean 0, variance 1)
/// until `reinflate` measures the real ones.
fn set_bn(bn: &mut BatchNorm, bias: Vec<f32>, device: &Device) {
    let n = bias.len();
    let eps = bn.epsilon as f32;
    bn.gamma = param(vec![(1.0 + eps).sqrt(); n], [n], device);
    bn.beta = param(bias, [n], device);
    bn.running_mean = state(vec![0.0; n], device);
    bn.running_var = state(vec![1.0; n], device);
}

fn state(values: Vec<f32>, device: &Device) -> RunningState<Tensor<1>> {
    let n = values.len();
    RunningState::new(Tensor::from_data(TensorData::new(values, [n]), device))
}

fn conv_dims(conv: &Conv2d) -> Vec<usize> {
    conv.weight.val().dims().to_vec()
}

fn load_conv_bn(r: &mut Reader<'_>, cb: &mut ConvBn, what: &str, device: &Device) -> Result<(), ImportError> {
    let layer = r.next("Conv", &conv_dims(&cb.conv), what)?;
    set_conv(&mut cb.conv, layer.weight, device);
    set_bn(&mut cb.bn, layer.bias, device);
    Ok(())
}

/// A residual block's layers in the order `IrBuilder::push_blocks` wrote them.
fn load_block(r: &mut Reader<'_>, block: &mut Block, what: &str, device: &Device) -> Result<(), ImportError> {
    if let Some(d) = block.downsample.as_mut() {
        load_conv_bn(r, d, &format!("{what} downsample"), device)?;
    }
    load_conv_bn(r, &mut block.conv1, &format!("{what} conv1"), device)?;
    load_conv_bn(r, &mut block.conv2, &format!("{what} conv2"), device)
}

/// Reads `path` (an f32 export of a network with configuration `cfg`) into a `HandNet`, with
/// batch norm statistics measured on `calibration` images ([3, S, S] each, normalised).
pub fn net_from_onnx(
    path: &Path,
    cfg: &NetConfig,
    calibration: &[Vec<f32>],
    device: &Device,
) -> Result<HandNet, ImportError> {
    net_from_onnx_soup(path, &[], 1.0, cfg, calibration, device)
}

/// `net_from_onnx` of the average of `path` (counted `init_weight` times) and the files of
/// `soup` (`soup_layers`).
pub fn net_from_onnx_soup(
    path: &Path,
    soup: &[PathBuf],
    init_weight: f32,
    cfg: &NetConfig,
    calibration: &[Vec<f32>],
    device: &Device,
) -> Result<HandNet, ImportError> {
    let mut r = Reader { path, layers: soup_layers(path, soup, init_weight)?.into_iter(), index: 0 };
    let mut net = HandNet::new(cfg, device);
    load_conv_bn(&mut r, &mut net.stem, "the stem", device)?;
    for (s, stage) in net.stages.iter_mut().enumerate() {
        for (b, block) in stage.iter_mut().enumerate() {
            load_block(&mut r, block, &format!("stage {s} block {b}"), device)?;
        }
    }
    let enc = *cfg.stage_channels.last().unwrap_or(&0);
    let p1 = r.next("Gemm", &[enc, cfg.pose_hidden], "the pose MLP's first layer")?;
    net.pose1.weight = param(p1.weight, [enc, cfg.pose_hidden], device);
    net.pose1.bias = Some(param(p1.bias, [cfg.pose_hidden], device));
    let p2 = r.next("Gemm", &[cfg.pose_hidden, 3 * NUM_JOINTS], "the pose MLP's second layer")?;
    net.pose2.weight = param(p2.weight, [cfg.pose_hidden, 3 * NUM_JOINTS], device);
    net.pose2.bias = Some(param(p2.bias, [3 * NUM_JOINTS], device));
    // A file without laterals (an export of the same network without skips) leaves them at
    // zero: the skip network then computes what the file computes.
    let mut fresh = vec![false; net.laterals.len()];
    for (i, up) in net.decoder.iter_mut().enumerate() {
        load_upsample(&mut r, path, up, &format!("decoder stage {i}"), device)?;
        if let Some(l) = net.laterals.get_mut(i) {
            if r.next_is("Conv", &conv_dims(&l.conv)) {
                let mut layer = r.next("Conv", &conv_dims(&l.conv), &format!("decoder stage {i} lateral"))?;
                layer.weight.iter_mut().chain(layer.bias.iter_mut()).for_each(|v| *v /= LATERAL_GAIN);
                set_conv(&mut l.conv, layer.weight, device);
                set_bn(&mut l.bn, layer.bias, device);
            } else {
                fresh[i] = true;
            }
        }
    }
    let head = r.next("Conv", &conv_dims(&net.head), "the heatmap head")?;
    set_conv(&mut net.head, head.weight, device);
    net.head.bias = Some(param(head.bias, [NUM_JOINTS], device));
    r.finish(&cfg.name)?;
    reinflate(&mut net, cfg, calibration, device);
    // Re-inflation gave every batch norm the file's inference; a lateral the file lacked must
    // stay zero, with its γ at 0 so that it grows from nothing.
    for (l, _) in net.laterals.iter_mut().zip(&fresh).filter(|(_, f)| **f) {
        let n = l.bn.beta.val().dims()[0];
        l.bn.gamma = param(vec![0.0; n], [n], device);
        l.bn.beta = param(vec![0.0; n], [n], device);
    }
    Ok(net)
}

/// Per-channel sums of the pre-batch-norm activations, one entry per batch norm.
#[derive(Default)]
struct Moments {
    sum: Vec<Vec<f64>>,
    sum_sq: Vec<Vec<f64>>,
    count: Vec<f64>,
}

impl Moments {
    fn add(&mut self, k: usize, t: &Tensor<4>) {
        let [n, c, h, w] = t.dims();
        let v = t.clone().into_data().try_to_vec::<f32>().unwrap_or_default();
        if self.sum.len() <= k {
            self.sum.resize(k + 1, Vec::new());
            self.sum_sq.resize(k + 1, Vec::new());
            self.count.resize(k + 1, 0.0);
        }
        self.sum[k].resize(c, 0.0);
        self.sum_sq[k].resize(c, 0.0);
        for i in 0..n {
            for ch in 0..c {
                let plane = &v[(i * c + ch) * h * w..(i * c + ch + 1) * h * w];
                for &x in plane {
                    self.sum[k][ch] += f64::from(x);
                    self.sum_sq[k][ch] += f64::from(x) * f64::from(x);
                }
            }
        }
        self.count[k] += (n * h * w) as f64;
    }

    fn mean_var(&self, k: usize) -> (Vec<f32>, Vec<f32>) {
        let n = self.count.get(k).copied().unwrap_or(0.0).max(1.0);
        let mean: Vec<f64> = self.sum.get(k).map(|s| s.iter().map(|v| v / n).collect()).unwrap_or_default();
        let var = self
            .sum_sq
            .get(k)
            .map(|s| s.iter().zip(&mean).map(|(q, m)| (q / n - m * m).max(0.0) as f32).collect())
            .unwrap_or_default();
        (mean.into_iter().map(|m| m as f32).collect(), var)
    }
}

/// The forward pass of `HandNet::forward` (inference), recording each batch norm's input in
/// a fixed order: stem, then per block downsample, conv1, conv2, then the decoder stages.
fn record(net: &HandNet, x: Tensor<4>, m: &mut Moments) {
    let mut k = 0usize;
    let mut y = net.pool.forward(relu(record_conv_bn(&net.stem, x, m, &mut k)));
    let mut features = Vec::new();
    for stage in &net.stages {
        for block in stage {
            y = record_block(block, y, m, &mut k);
        }
        features.push(y.clone());
    }
    for (i, up) in net.decoder.iter().enumerate() {
        let pre = up.interleaved(y);
        m.add(k, &pre);
        k += 1;
        y = relu(up.bn.forward(pre));
        if let (Some(l), Some(f)) = (net.laterals.get(i), lateral_input(&features, i)) {
            let lat = record_conv_bn(l, f.clone(), m, &mut k);
            y = relu(y + lat.mul_scalar(LATERAL_GAIN));
        }
    }
}

/// A convolution and its batch norm, recording the batch norm's input as entry `k`.
fn record_conv_bn(cb: &ConvBn, x: Tensor<4>, m: &mut Moments, k: &mut usize) -> Tensor<4> {
    let y = cb.conv.forward(x);
    m.add(*k, &y);
    *k += 1;
    cb.bn.forward(y)
}

/// `Block::forward`, recording downsample, conv1, conv2 (the order of `block_bns`).
fn record_block(block: &Block, y: Tensor<4>, m: &mut Moments, k: &mut usize) -> Tensor<4> {
    let skip = match &block.downsample {
        Some(d) => record_conv_bn(d, y.clone(), m, k),
        None => y.clone(),
    };
    let h = relu(record_conv_bn(&block.conv1, y, m, k));
    relu(record_conv_bn(&block.conv2, h, m, k) + skip)
}

fn block_bns<'a>(block: &'a mut Block, out: &mut Vec<&'a mut BatchNorm>) {
    if let Some(d) = block.downsample.as_mut() {
        out.push(&mut d.bn);
    }
    out.push(&mut block.conv1.bn);
    out.push(&mut block.conv2.bn);
}

/// The statistics `record` gathers over `calibration` inputs of `[3, h, w]`, 16 at a time.
fn measure(
    calibration: &[Vec<f32>],
    [h, w]: [usize; 2],
    device: &Device,
    mut record: impl FnMut(Tensor<4>, &mut Moments),
) -> Moments {
    let mut m = Moments::default();
    for chunk in calibration.chunks(16) {
        let data: Vec<f32> = chunk.iter().flatten().copied().collect();
        // Inference is exact whatever the statistics, so one pass measures every layer.
        record(Tensor::<4>::from_data(TensorData::new(data, [chunk.len(), 3, h, w]), device), &mut m);
    }
    m
}

fn bn_list(net: &mut HandNet) -> Vec<&mut BatchNorm> {
    let mut out = vec![&mut net.stem.bn];
    for block in net.stages.iter_mut().flatten() {
        block_bns(block, &mut out);
    }
    let mut laterals = net.laterals.iter_mut();
    for up in net.decoder.iter_mut() {
        out.push(&mut up.bn);
        if let Some(l) = laterals.next() {
            out.push(&mut l.bn);
        }
    }
    out
}

/// Measures each batch norm's input statistics and rewrites the layer so that inference is
/// unchanged and training-mode statistics match (see the module's comment).
fn reinflate(net: &mut HandNet, cfg: &NetConfig, calibration: &[Vec<f32>], device: &Device) {
    if calibration.is_empty() {
        return;
    }
    let s = cfg.input_size;
    let m = measure(calibration, [s, s], device, |x, m| record(net, x, m));
    apply_moments(bn_list(net), &m, device);
}

/// Rewrites the `k`-th batch norm from the `k`-th recorded statistics (see the module's comment).
fn apply_moments(bns: Vec<&mut BatchNorm>, m: &Moments, device: &Device) {
    for (k, bn) in bns.into_iter().enumerate() {
        let (mean, var) = m.mean_var(k);
        let n = mean.len();
        let eps = bn.epsilon as f32;
        let bias = bn.beta.val().into_data().try_to_vec::<f32>().unwrap_or_default();
        bn.gamma = param(var.iter().map(|v| (v + eps).sqrt()).collect(), [n], device);
        bn.beta = param(bias.iter().zip(&mean).map(|(b, m)| b + m).collect(), [n], device);
        bn.running_mean = state(mean, device);
        bn.running_var = state(var, device);
    }
}

/// Reads `path` (an f32 export of a detector of configuration `cfg`, as `detector export`
/// writes it) into a `DetNet`, with batch norm statistics measured on `calibration` inputs
/// ([3, H, W] each, normalised): what lets a fresh checkout fine-tune the shipped detector
/// (`detector train --init models/detector-f32.onnx`) without the run folder it came from.
/// With `soup` (f32 exports of the same network), the weights are the uniform soup of `path`
/// and them (`soup_layers`), the statistics measured on that average.
pub fn det_net_from_onnx(
    path: &Path,
    soup: &[PathBuf],
    cfg: &DetConfig,
    other_size: bool,
    calibration: &[Vec<f32>],
    device: &Device,
) -> Result<DetNet, ImportError> {
    let mut r = Reader { path, layers: soup_layers(path, soup, 1.0)?.into_iter(), index: 0 };
    let mut net = DetNet::new(cfg, device);
    load_conv_bn(&mut r, &mut net.c1, "the first convolution", device)?;
    load_conv_bn(&mut r, &mut net.c2, "the second convolution", device)?;
    for (name, blocks) in [("stride 8", &mut net.s8), ("stride 16", &mut net.s16)] {
        for (b, block) in blocks.iter_mut().enumerate() {
            load_block(&mut r, block, &format!("{name} block {b}"), device)?;
        }
    }
    load_upsample(&mut r, path, &mut net.up, "the upsampling", device)?;
    load_conv_bn(&mut r, &mut net.fuse, "the fusing convolution", device)?;
    let head = r.next("Conv", &conv_dims(&net.head), "the detection head")?;
    set_conv(&mut net.head, head.weight, device);
    net.head.bias = Some(param(head.bias, [DET_CHANNELS], device));
    r.finish(&cfg.name)?;
    // The weights of `det-s` and `det-s120` have the same shapes (a keypoint file is refused
    // above by its layers), but each file's grid sits on its own layout: run at the other, the
    // shipped weights lose 8 points of recall (docs/detector.md, "A detector without letterbox
    // rows"), so a mismatch is refused.
    // With `other_size` the file's weights are carried to another input size on purpose (the
    // network is fully convolutional; a fine-tune then fits the new scale).
    let want = vec![1, 3, cfg.input_h, cfg.input_w];
    let dims = input_dims(&read_graph(path)?);
    if !other_size && dims.as_ref() != Some(&want) {
        let shown = dims.map_or_else(|| "no fixed shape".to_string(), |d| format!("{d:?}"));
        return Err(ImportError::Graph {
            path: path.into(),
            message: format!(
                "takes input {shown}, but --net {} takes {want:?}; pick the net the file was trained as \
                 (det-s: 160x128, det-s120: 160x120, det-s144: 192x144), or pass --init-other-size to carry \
                 the weights to another size",
                cfg.name
            ),
        });
    }
    if !calibration.is_empty() {
        let m = measure(calibration, [cfg.input_h, cfg.input_w], device, |x, m| record_det(&net, x, m));
        let mut bns = vec![&mut net.c1.bn, &mut net.c2.bn];
        for block in net.s8.iter_mut().chain(net.s16.iter_mut()) {
            block_bns(block, &mut bns);
        }
        bns.push(&mut net.up.bn);
        bns.push(&mut net.fuse.bn);
        apply_moments(bns, &m, device);
    }
    Ok(net)
}

/// The four phases of an upsampling and the one batch norm they share.
fn load_upsample(
    r: &mut Reader<'_>,
    path: &Path,
    up: &mut Upsample,
    what: &str,
    device: &Device,
) -> Result<(), ImportError> {
    let mut bias: Option<Vec<f32>> = None;
    for p in 0..4 {
        let what = format!("{what} phase {p}");
        let layer = r.next("Conv", &conv_dims(&up.phases[p]), &what)?;
        set_conv(&mut up.phases[p], layer.weight, device);
        // The four phases share one batch norm, so the export gave them one bias.
        if let Some(b0) = &bias
            && b0.iter().zip(&layer.bias).any(|(a, b)| (a - b).abs() > 1e-5 * (1.0 + a.abs()))
        {
            return Err(ImportError::Graph {
                path: path.into(),
                message: format!("{what}: its bias differs from phase 0's; not a phase-split export"),
            });
        }
        bias.get_or_insert(layer.bias);
    }
    set_bn(&mut up.bn, bias.unwrap_or_default(), device);
    Ok(())
}

/// `DetNet::forward` (inference), recording each batch norm's input in the order of
/// `det_net_from_onnx`'s list.
fn record_det(net: &DetNet, x: Tensor<4>, m: &mut Moments) {
    let mut k = 0usize;
    let y = relu(record_conv_bn(&net.c1, x, m, &mut k));
    let mut s8 = relu(record_conv_bn(&net.c2, y, m, &mut k));
    for block in &net.s8 {
        s8 = record_block(block, s8, m, &mut k);
    }
    let mut s16 = s8.clone();
    for block in &net.s16 {
        s16 = record_block(block, s16, m, &mut k);
    }
    let pre = net.up.interleaved(s16);
    m.add(k, &pre);
    k += 1;
    let u = crate::detect::net::crop_to(relu(net.up.bn.forward(pre)), &s8);
    let _ = record_conv_bn(&net.fuse, relu(u + s8), m, &mut k);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::export::{Ir, synthetic_images};
    use crate::train::predict;
    use burn::module::Module;

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn an_export_reads_back_into_the_same_network() {
        let device = Device::flex();
        let cfg = NetConfig::tiny();
        device.seed(3);
        let net = HandNet::new(&cfg, &device);
        // Non-trivial statistics, as a trained network has: a few training-mode passes.
        let images = synthetic_images(5, 8, cfg.input_size);
        let flat: Vec<f32> = images.iter().flatten().copied().collect();
        let ad = device.clone().autodiff();
        let mut trained = net.to_device(&ad);
        for _ in 0..3 {
            let x = Tensor::<4>::from_data(TensorData::new(flat.clone(), [8, 3, 64, 64]), &ad);
            let _ = trained.forward(x);
        }
        trained = trained.to_device(&device);
        let net = trained.valid();
        let bytes = Ir::from_net(&net, &cfg).map(|ir| ir.to_f32_onnx("t", false)).expect("export");
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("t-f32.onnx");
        std::fs::write(&path, &bytes).expect("write");
        let back = net_from_onnx(&path, &cfg, &images, &device).expect("import");
        let (h0, p0) = predict(&net, &flat, 8, &device);
        let (h1, p1) = predict(&back, &flat, 8, &device);
        assert!(max_diff(&h0, &h1) < 1e-4, "heatmaps differ by {}", max_diff(&h0, &h1));
        assert!(max_diff(&p0, &p1) < 1e-4, "pose differs by {}", max_diff(&p0, &p1));
        // The re-inflated statistics are what the layer sees: training-mode batch norm on the
        // calibration batch gives nearly the inference output.
        let x = Tensor::<4>::from_data(TensorData::new(flat.clone(), [8, 3, 64, 64]), &ad);
        let train_mode =
            back.clone().to_device(&ad).forward(x).heatmaps.into_data().try_to_vec::<f32>().unwrap_or_default();
        let scale = h1.iter().map(|v| v.abs()).fold(0.0, f32::max).max(1e-3);
        assert!(
            max_diff(&train_mode, &h1) < 0.05 * scale,
            "training mode moves heatmaps by {}",
            max_diff(&train_mode, &h1)
        );
    }

    #[test]
    fn a_skip_network_starts_as_the_file_it_grows_from_and_its_export_reads_back() {
        let device = Device::flex();
        let (plain, skips) = (NetConfig::tiny(), NetConfig::tiny_skips());
        assert!(skips.macs() > plain.macs() && skips.macs() < plain.macs() * 11 / 10, "{}", skips.macs());
        let images = synthetic_images(6, 8, 64);
        let flat: Vec<f32> = images.iter().flatten().copied().collect();
        let ad = device.clone().autodiff();
        let dir = tempfile::tempdir().expect("tempdir");
        let trained = |cfg: &NetConfig, seed: u64| {
            device.seed(seed);
            let mut net = HandNet::new(cfg, &device);
            // Laterals that have learnt something: γ away from its zero start.
            for (k, l) in net.laterals.iter_mut().enumerate() {
                let n = l.bn.gamma.val().dims()[0];
                l.bn.gamma = param((0..n).map(|c| 0.05 + 0.01 * ((c + k) % 7) as f32).collect(), [n], &device);
            }
            let t = net.to_device(&ad);
            for _ in 0..3 {
                let _ = t.forward(Tensor::<4>::from_data(TensorData::new(flat.clone(), [8, 3, 64, 64]), &ad));
            }
            t.valid()
        };
        let write = |net: &HandNet, cfg: &NetConfig, name: &str| {
            let bytes = Ir::from_net(net, cfg).map(|ir| ir.to_f32_onnx("t", false)).expect("export");
            let path = dir.path().join(name);
            std::fs::write(&path, &bytes).expect("write");
            (path, bytes)
        };
        // 1. A file without laterals read into the skip network: the same outputs, and the
        //    laterals at zero, ready to grow.
        let parent = trained(&plain, 3);
        let (parent_path, _) = write(&parent, &plain, "plain-f32.onnx");
        let grown = net_from_onnx(&parent_path, &skips, &images, &device).expect("import into skips");
        assert_eq!(grown.laterals.len(), 3);
        for l in &grown.laterals {
            let g = l.bn.gamma.val().into_data().try_to_vec::<f32>().unwrap_or_default();
            assert!(g.iter().all(|v| *v == 0.0), "a fresh lateral's γ is {g:?}");
        }
        let (h0, p0) = predict(&parent, &flat, 8, &device);
        let (h1, p1) = predict(&grown, &flat, 8, &device);
        assert!(max_diff(&h0, &h1) < 1e-4 && max_diff(&p0, &p1) < 1e-4, "{}", max_diff(&h0, &h1));
        // In training mode too (batch statistics), the zero laterals add nothing.
        let x = Tensor::<4>::from_data(TensorData::new(flat.clone(), [8, 3, 64, 64]), &ad);
        let t = grown.clone().to_device(&ad).forward(x).heatmaps.into_data().try_to_vec::<f32>().unwrap_or_default();
        let scale = h1.iter().map(|v| v.abs()).fold(0.0, f32::max).max(1e-3);
        assert!(max_diff(&t, &h1) < 0.05 * scale, "training mode moves heatmaps by {}", max_diff(&t, &h1));
        // 2. A skip network whose laterals carry signal: its export runs in tract as in burn,
        //    its int8 graph stays near, and it reads back into the same network.
        let net = trained(&skips, 4);
        let (path, bytes) = write(&net, &skips, "skips-f32.onnx");
        let (h, p) = predict(&net, &flat, 8, &device);
        let without: Vec<f32> = {
            let mut n = net.clone();
            for l in &mut n.laterals {
                let c = l.bn.gamma.val().dims()[0];
                l.bn.gamma = param(vec![0.0; c], [c], &device);
                l.bn.beta = param(vec![0.0; c], [c], &device);
            }
            predict(&n, &flat, 8, &device).0
        };
        assert!(max_diff(&h, &without) > 1e-2, "the laterals change nothing ({})", max_diff(&h, &without));
        let tract = crate::train::export::run_tract(&bytes, &images, 64).expect("tract");
        let th: Vec<f32> = tract.iter().flat_map(|outs| outs[0].clone()).collect();
        assert_eq!(th.len(), h.len());
        assert!(max_diff(&th, &h) < 1e-4, "tract against burn {}", max_diff(&th, &h));
        let ir = Ir::from_net(&net, &skips).expect("ir");
        let (minmax, _) = crate::train::export::calibrate_quantiles(&ir, &images, &[]).expect("calibrate");
        let int8 = crate::train::export::run_tract(&ir.to_int8_onnx("q", &minmax), &images, 64).expect("int8");
        let qh: Vec<f32> = int8.iter().flat_map(|outs| outs[0].clone()).collect();
        let range = h.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
        let mean = qh.iter().zip(&h).map(|(a, b)| (a - b).abs()).sum::<f32>() / h.len() as f32;
        assert!(mean < 0.05 * range, "int8 against f32: mean {mean}, range {range}");
        let back = net_from_onnx(&path, &skips, &images, &device).expect("read back");
        let (hb, pb) = predict(&back, &flat, 8, &device);
        assert!(max_diff(&h, &hb) < 1e-4 && max_diff(&p, &pb) < 1e-4, "{}", max_diff(&h, &hb));
        // 3. A skip file is not the plain network: refused, naming the layer it stops at.
        let e = net_from_onnx(&path, &plain, &[], &device).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("skips-f32.onnx") && e.contains("decoder stage 1 phase 0"), "{e}");
    }

    #[test]
    fn a_soup_is_the_mean_of_its_files_and_refuses_another_network() {
        let device = Device::flex();
        let cfg = NetConfig::tiny();
        let dir = tempfile::tempdir().expect("tempdir");
        let write = |seed: u64, name: &str| {
            device.seed(seed);
            let net = HandNet::new(&cfg, &device);
            let bytes = Ir::from_net(&net, &cfg).map(|ir| ir.to_f32_onnx("t", false)).expect("export");
            let path = dir.path().join(name);
            std::fs::write(&path, &bytes).expect("write");
            path
        };
        let (a, b) = (write(3, "a-f32.onnx"), write(4, "b-f32.onnx"));
        let (la, lb) = (read_layers(&a).expect("a"), read_layers(&b).expect("b"));
        let mean = soup_layers(&a, std::slice::from_ref(&b), 1.0).expect("soup");
        assert_eq!(mean.len(), la.len());
        let mut moved = 0.0f32;
        for ((m, x), y) in mean.iter().zip(&la).zip(&lb) {
            assert_eq!((&m.op, &m.dims), (&x.op, &x.dims));
            for ((v, p), q) in
                m.weight.iter().chain(&m.bias).zip(x.weight.iter().chain(&x.bias)).zip(y.weight.iter().chain(&y.bias))
            {
                assert!(
                    (v - 0.5 * (p + q)).abs() <= 1e-6 * (1.0 + p.abs() + q.abs()),
                    "{v} is not the mean of {p} and {q}"
                );
                moved = moved.max((v - p).abs());
            }
        }
        // The two seeds' weights differ, so the mean is neither file.
        assert!(moved > 1e-3, "the soup equals its first file");
        // A soup of a file with itself is that file, and reads back into the same network.
        let same = soup_layers(&a, &[a.clone(), a.clone()], 1.0).expect("soup");
        for (m, x) in same.iter().zip(&la) {
            assert!(max_diff(&m.weight, &x.weight) < 1e-6 && max_diff(&m.bias, &x.bias) < 1e-6);
        }
        // --init counting as 3 files: the soup of a, a, a and b, weights 3/4 and 1/4.
        let weighted = soup_layers(&a, std::slice::from_ref(&b), 3.0).expect("weighted soup");
        let spelt_out = soup_layers(&a, &[a.clone(), a.clone(), b.clone()], 1.0).expect("soup of four");
        for ((w, s), (x, y)) in weighted.iter().zip(&spelt_out).zip(la.iter().zip(&lb)) {
            assert!(max_diff(&w.weight, &s.weight) < 1e-5 && max_diff(&w.bias, &s.bias) < 1e-5);
            for ((v, p), q) in w.weight.iter().zip(&x.weight).zip(&y.weight) {
                assert!((v - (0.75 * p + 0.25 * q)).abs() <= 1e-5 * (1.0 + p.abs() + q.abs()), "{v} from {p} and {q}");
            }
        }
        let images = synthetic_images(5, 4, cfg.input_size);
        let flat: Vec<f32> = images.iter().flatten().copied().collect();
        let one = net_from_onnx(&a, &cfg, &images, &device).expect("import");
        let three = net_from_onnx_soup(&a, &[a.clone(), a.clone()], 1.0, &cfg, &images, &device).expect("import soup");
        let (h1, _) = predict(&one, &flat, 4, &device);
        let (h3, _) = predict(&three, &flat, 4, &device);
        assert!(max_diff(&h1, &h3) < 1e-4, "heatmaps differ by {}", max_diff(&h1, &h3));
        // Another network in the soup is refused, naming its file.
        let det_cfg = crate::detect::net::DetConfig::tiny();
        let det = crate::detect::net::DetNet::new(&det_cfg, &device);
        let det_path = dir.path().join("det-f32.onnx");
        std::fs::write(&det_path, det.ir(&det_cfg).map(|ir| ir.to_f32_onnx("d", false)).expect("export"))
            .expect("write");
        let e = soup_layers(&a, &[b.clone(), det_path], 1.0).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("det-f32.onnx") && e.contains("a soup needs one network"), "{e}");
    }

    #[test]
    fn a_file_of_another_shape_or_an_int8_graph_is_refused_naming_the_layer() {
        let device = Device::flex();
        let dir = tempfile::tempdir().expect("tempdir");
        let tiny = HandNet::new(&NetConfig::tiny(), &device);
        let bytes = Ir::from_net(&tiny, &NetConfig::tiny()).map(|ir| ir.to_f32_onnx("t", false)).expect("export");
        let path = dir.path().join("tiny.onnx");
        std::fs::write(&path, &bytes).expect("write");
        let e = net_from_onnx(&path, &NetConfig::edge(), &[], &device).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("tiny.onnx") && e.contains("weighted layer 1 (the stem)"), "{e}");
        let junk = dir.path().join("junk.onnx");
        std::fs::write(&junk, b"not a model").expect("write");
        let e = net_from_onnx(&junk, &NetConfig::tiny(), &[], &device).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("junk.onnx") && e.contains("not an ONNX model"), "{e}");
    }

    #[test]
    fn a_detector_export_reads_back_into_the_same_detector() {
        use crate::detect::net::{DetConfig, DetNet};
        let device = Device::flex();
        let dir = tempfile::tempdir().expect("tempdir");
        // The tiny graph as the shipped det-s lays it out, and on 40 rows, where the upsampled
        // stride-16 map (6 rows) is cropped to the grid's 5, as det-s120's 16 to 15.
        let odd = DetConfig { name: "det-tiny-40".into(), input_h: 40, ..DetConfig::tiny() };
        assert_eq!((DetConfig::tiny().crop(), odd.crop()), (None, Some([5, 8])));
        assert_eq!((DetConfig::small().crop(), DetConfig::small_120().crop()), (None, Some([15, 20])));
        let odd_cfg = odd.clone();
        for cfg in [DetConfig::tiny(), odd] {
            device.seed(5);
            let (w, h) = (cfg.input_w, cfg.input_h);
            let mut rng = crate::rng::Rng::new(8);
            let images: Vec<Vec<f32>> =
                (0..6).map(|_| (0..3 * w * h).map(|_| rng.range(-1.5, 1.5) as f32).collect()).collect();
            let flat: Vec<f32> = images.iter().flatten().copied().collect();
            let ad = device.clone().autodiff();
            let trained = DetNet::new(&cfg, &device).to_device(&ad);
            for _ in 0..3 {
                let x = Tensor::<4>::from_data(TensorData::new(flat.clone(), [6, 3, h, w]), &ad);
                let _ = trained.forward(x);
            }
            let net = trained.valid();
            let ir = net.ir(&cfg).expect("ir");
            let bytes = ir.to_f32_onnx("d", false);
            let path = dir.path().join(format!("{}-f32.onnx", cfg.name));
            std::fs::write(&path, &bytes).expect("write");
            let back = det_net_from_onnx(&path, &[], &cfg, false, &images, &device).expect("import");
            let out = |n: &DetNet| {
                let x = Tensor::<4>::from_data(TensorData::new(flat.clone(), [6, 3, h, w]), &device);
                n.forward(x).into_data().try_to_vec::<f32>().unwrap_or_default()
            };
            let (o0, o1) = (out(&net), out(&back));
            assert_eq!(o0.len(), 6 * 6 * (h / 8) * (w / 8));
            assert!(max_diff(&o0, &o1) < 1e-4, "{}: outputs differ by {}", cfg.name, max_diff(&o0, &o1));
            // `detector train --soup`: the file souped with itself is the file; souped with
            // another run's file it is neither (the layer means are `soup_layers`' test).
            let same =
                det_net_from_onnx(&path, &[path.clone(), path.clone()], &cfg, false, &images, &device).expect("soup");
            assert!(max_diff(&o0, &out(&same)) < 1e-4, "{}: a soup of one file differs", cfg.name);
            device.seed(11);
            let other = DetNet::new(&cfg, &device).ir(&cfg).expect("ir").to_f32_onnx("d", false);
            let other_path = dir.path().join(format!("{}-other-f32.onnx", cfg.name));
            std::fs::write(&other_path, &other).expect("write");
            let mixed = out(&det_net_from_onnx(&path, &[other_path], &cfg, false, &images, &device).expect("soup"));
            assert!(max_diff(&o0, &mixed) > 1e-3, "{}: the soup of two runs is the first", cfg.name);
            // tract runs the exported graph (its Slice included) as burn runs the network.
            let tract = crate::train::export::run_tract_hw(&bytes, &images, [h, w]).expect("tract");
            let tract: Vec<f32> = tract.iter().flat_map(|outs| outs[0].clone()).collect();
            assert_eq!(tract.len(), o0.len(), "{}", cfg.name);
            assert!(max_diff(&tract, &o0) < 1e-4, "{}: tract against burn {}", cfg.name, max_diff(&tract, &o0));
            // The int8 graph (its Slice passes the u8 codes through) stays near the f32 one.
            let (minmax, _) = crate::train::export::calibrate_quantiles(&ir, &images, &[]).expect("calibrate");
            let int8 =
                crate::train::export::run_tract_hw(&ir.to_int8_onnx("q", &minmax), &images, [h, w]).expect("int8");
            let int8: Vec<f32> = int8.iter().flat_map(|outs| outs[0].clone()).collect();
            let range = o0.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
            let mean = int8.iter().zip(&o0).map(|(a, b)| (a - b).abs()).sum::<f32>() / o0.len() as f32;
            assert_eq!(int8.len(), o0.len(), "{}", cfg.name);
            assert!(mean < 0.05 * range, "{}: int8 against f32, mean {mean}, range {range}", cfg.name);
            // Training-mode batch norm on the calibration batch stays close to inference.
            let x = Tensor::<4>::from_data(TensorData::new(flat.clone(), [6, 3, h, w]), &ad);
            let train_mode = back.to_device(&ad).forward(x).into_data().try_to_vec::<f32>().unwrap_or_default();
            let scale = o1.iter().map(|v| v.abs()).fold(0.0, f32::max).max(1e-3);
            assert!(
                max_diff(&train_mode, &o1) < 0.05 * scale,
                "training mode moves outputs by {}",
                max_diff(&train_mode, &o1)
            );
        }
        // A file of the other layout is refused, naming both (the weights alone would load).
        let tiny48 = dir.path().join("det-tiny-f32.onnx");
        let e = det_net_from_onnx(&tiny48, &[], &odd_cfg, false, &[], &device)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("det-tiny-f32.onnx") && e.contains("[1, 3, 48, 64]") && e.contains("[1, 3, 40, 64]"), "{e}");
        assert!(e.contains("--init-other-size"), "{e}");
        // Asked for, the weights go to the other size as they are.
        let carried = det_net_from_onnx(&tiny48, &[], &odd_cfg, true, &[], &device).expect("carried");
        let same = det_net_from_onnx(&tiny48, &[], &DetConfig::tiny(), false, &[], &device).expect("import");
        let weights = |n: &DetNet| n.head.weight.val().into_data().try_to_vec::<f32>().unwrap_or_default();
        assert!(!weights(&same).is_empty());
        assert_eq!(weights(&carried), weights(&same));
        // A keypoint export is not a detector: refused naming the layer.
        let kp = HandNet::new(&NetConfig::tiny(), &device);
        let kp_path = dir.path().join("kp.onnx");
        std::fs::write(
            &kp_path,
            Ir::from_net(&kp, &NetConfig::tiny()).map(|ir| ir.to_f32_onnx("k", false)).expect("export"),
        )
        .expect("write");
        let e = det_net_from_onnx(&kp_path, &[], &DetConfig::tiny(), false, &[], &device)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("kp.onnx") && e.contains("weighted layer 1 (the first convolution)"), "{e}");
    }
}
