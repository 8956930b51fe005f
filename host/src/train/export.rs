//! Export of a trained network to ONNX: the f32 graph, and the int8 graph in the form tract
//! runs in integer arithmetic (QOperator `QLinearConv`, per-tensor scales, u8 activations,
//! i8 weights, no onnxruntime contrib ops), calibrated on a set of images.
//!
//! Both graphs come from one small IR with batch norm folded into the convolutions, so the
//! two precisions cannot drift apart structurally.

use std::collections::{BTreeSet, HashMap, HashSet};

use burn::module::Module;
use burn::tensor::Tensor;
use tract_onnx::prelude::*;

use super::model::{Block, ConvBn, HandNet, NetConfig, Upsample, phase_padding};
use crate::onnx::{Attr, GraphBuilder};
use egograsp::skeleton::NUM_JOINTS;

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("reading weights of `{0}`: {1}")]
    Weights(String, String),
    #[error("running the exported graph in tract: {0}")]
    Tract(String),
    #[error(
        "node {node} cannot be left in f32 (not a convolution or upsampling stage of this network); the candidates are: {candidates}"
    )]
    FloatNode { node: usize, candidates: String },
}

/// A convolution with batch norm folded in.
#[derive(Debug, Clone)]
pub struct FoldedConv {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub cin: usize,
    pub cout: usize,
    pub kernel: [usize; 2],
    pub stride: usize,
    /// top, left, bottom, right
    pub pads: [usize; 4],
}

/// One node of the export IR; tensors are numbered, 0 being the normalised image.
#[derive(Debug, Clone)]
pub enum Node {
    Conv {
        x: usize,
        conv: FoldedConv,
        relu: bool,
        out: usize,
    },
    MaxPool {
        x: usize,
        out: usize,
    },
    AddRelu {
        a: usize,
        b: usize,
        out: usize,
    },
    /// Four phase convolutions (ReLU folded in), interleaved by DepthToSpace (DCR), then
    /// cut to `crop` (`[height, width]` from the top left) where that is given.
    Upsample {
        x: usize,
        phases: Vec<FoldedConv>,
        crop: Option<[usize; 2]>,
        out: usize,
    },
    /// Global average pool, Gemm, ReLU, Gemm: the 3-D pose head (f32 in both precisions).
    Pose {
        x: usize,
        w1: Vec<f32>,
        b1: Vec<f32>,
        w2: Vec<f32>,
        b2: Vec<f32>,
        hidden: usize,
        cin: usize,
    },
}

/// The network as exportable nodes, with the tensor of the head (the keypoint model's
/// heatmaps, the detector's detections).
#[derive(Debug, Clone)]
pub struct Ir {
    pub nodes: Vec<Node>,
    pub heatmaps: usize,
    pub tensors: usize,
    /// Input height and width.
    pub input_hw: [usize; 2],
    /// The head's output name and shape.
    pub head_name: &'static str,
    pub head_shape: Vec<usize>,
}

fn values<const D: usize>(name: &str, t: Tensor<D>) -> Result<Vec<f32>, ExportError> {
    t.into_data().try_to_vec::<f32>().map_err(|e| ExportError::Weights(name.into(), format!("{e:?}")))
}

pub(crate) fn fold(
    name: &str,
    conv: &burn::nn::conv::Conv2d,
    bn: Option<&burn::nn::BatchNorm>,
) -> Result<FoldedConv, ExportError> {
    let [cout, cin, kh, kw] = conv.weight.val().dims();
    let mut weight = values(name, conv.weight.val())?;
    let mut bias = match &conv.bias {
        Some(b) => values(name, b.val())?,
        None => vec![0.0; cout],
    };
    if let Some(bn) = bn {
        let gamma = values(name, bn.gamma.val())?;
        let beta = values(name, bn.beta.val())?;
        let mean = values(name, bn.running_mean.value())?;
        let var = values(name, bn.running_var.value())?;
        let per = cin * kh * kw;
        for c in 0..cout {
            let s = gamma[c] / (var[c] + bn.epsilon as f32).sqrt();
            for w in &mut weight[c * per..(c + 1) * per] {
                *w *= s;
            }
            bias[c] = (bias[c] - mean[c]) * s + beta[c];
        }
    }
    let pads = match &conv.padding {
        burn::nn::PaddingConfig2d::Explicit(t, l, b, r) => [*t, *l, *b, *r],
        burn::nn::PaddingConfig2d::Valid => [0; 4],
        burn::nn::PaddingConfig2d::Same => [kh / 2, kw / 2, (kh - 1) / 2, (kw - 1) / 2],
    };
    Ok(FoldedConv { weight, bias, cin, cout, kernel: [kh, kw], stride: conv.stride[0], pads })
}

pub(crate) fn fold_cb(name: &str, cb: &ConvBn) -> Result<FoldedConv, ExportError> {
    fold(name, &cb.conv, Some(&cb.bn))
}

pub(crate) fn fold_upsample(name: &str, up: &Upsample) -> Result<Vec<FoldedConv>, ExportError> {
    let mut out = Vec::new();
    for (p, conv) in up.phases.iter().enumerate() {
        let mut f = fold(&format!("{name}.phase{p}"), conv, Some(&up.bn))?;
        f.pads = phase_padding(p / 2, p % 2);
        out.push(f);
    }
    Ok(out)
}

/// Nodes under construction with their tensor numbering (0 is the image).
pub(crate) struct IrBuilder {
    pub nodes: Vec<Node>,
    next: usize,
}

impl IrBuilder {
    pub fn new() -> Self {
        IrBuilder { nodes: Vec::new(), next: 1 }
    }

    /// A new tensor number.
    pub fn fresh(&mut self) -> usize {
        self.next += 1;
        self.next - 1
    }

    /// Tensors numbered so far (the IR's `tensors`).
    pub fn tensors(&self) -> usize {
        self.next
    }

    /// ResNet basic blocks on tensor `y` (batch norm folded), named `<prefix>.<index>`;
    /// returns the last block's output.
    pub fn push_blocks(&mut self, blocks: &[Block], prefix: &str, mut y: usize) -> Result<usize, ExportError> {
        for (b, block) in blocks.iter().enumerate() {
            let name = format!("{prefix}.{b}");
            let skip = match &block.downsample {
                Some(d) => {
                    let t = self.fresh();
                    self.nodes.push(Node::Conv { x: y, conv: fold_cb(&name, d)?, relu: false, out: t });
                    t
                }
                None => y,
            };
            let h = self.fresh();
            self.nodes.push(Node::Conv { x: y, conv: fold_cb(&name, &block.conv1)?, relu: true, out: h });
            let h2 = self.fresh();
            self.nodes.push(Node::Conv { x: h, conv: fold_cb(&name, &block.conv2)?, relu: false, out: h2 });
            let o = self.fresh();
            self.nodes.push(Node::AddRelu { a: h2, b: skip, out: o });
            y = o;
        }
        Ok(y)
    }
}

impl Ir {
    /// Folds the trained network (inference statistics) into export nodes.
    pub fn from_net(net: &HandNet, cfg: &NetConfig) -> Result<Ir, ExportError> {
        let mut ir = IrBuilder::new();
        let stem = ir.fresh();
        ir.nodes.push(Node::Conv { x: 0, conv: fold_cb("stem", &net.stem)?, relu: true, out: stem });
        let mut y = ir.fresh();
        ir.nodes.push(Node::MaxPool { x: stem, out: y });
        let mut features = Vec::with_capacity(net.stages.len());
        for (s, stage) in net.stages.iter().enumerate() {
            y = ir.push_blocks(stage, &format!("stages.{s}"), y)?;
            features.push(y);
        }
        let enc = y;
        let cin = *cfg.stage_channels.last().unwrap_or(&0);
        ir.nodes.push(Node::Pose {
            x: enc,
            w1: values("pose1", net.pose1.weight.val())?,
            b1: match &net.pose1.bias {
                Some(b) => values("pose1", b.val())?,
                None => vec![0.0; cfg.pose_hidden],
            },
            w2: values("pose2", net.pose2.weight.val())?,
            b2: match &net.pose2.bias {
                Some(b) => values("pose2", b.val())?,
                None => vec![0.0; 3 * NUM_JOINTS],
            },
            hidden: cfg.pose_hidden,
            cin,
        });
        for (i, up) in net.decoder.iter().enumerate() {
            let o = ir.fresh();
            ir.nodes.push(Node::Upsample {
                x: y,
                phases: fold_upsample(&format!("decoder.{i}"), up)?,
                crop: None,
                out: o,
            });
            y = o;
            if let (Some(l), Some(&f)) = (net.laterals.get(i), super::model::lateral_input(&features, i)) {
                let mut conv = fold_cb(&format!("laterals.{i}"), l)?;
                conv.weight.iter_mut().chain(conv.bias.iter_mut()).for_each(|v| *v *= super::model::LATERAL_GAIN);
                let t = ir.fresh();
                ir.nodes.push(Node::Conv { x: f, conv, relu: false, out: t });
                let sum = ir.fresh();
                ir.nodes.push(Node::AddRelu { a: o, b: t, out: sum });
                y = sum;
            }
        }
        let hm = ir.fresh();
        ir.nodes.push(Node::Conv { x: y, conv: fold("head", &net.head, None)?, relu: false, out: hm });
        let hs = cfg.heatmap_size();
        Ok(Ir {
            tensors: ir.tensors(),
            nodes: ir.nodes,
            heatmaps: hm,
            input_hw: [cfg.input_size; 2],
            head_name: "heatmaps",
            head_shape: vec![1, NUM_JOINTS, hs, hs],
        })
    }

    fn has_pose(&self) -> bool {
        self.nodes.iter().any(|n| matches!(n, Node::Pose { .. }))
    }

    /// `dst` = `x` cut to `[height, width]` from the top left (ONNX Slice on axes 2 and 3;
    /// the values pass through, so a quantised map keeps its codes).
    fn crop_hw(g: &mut GraphBuilder, x: &str, hw: [usize; 2], dst: &str) {
        let starts = g.const_i64("crop_starts", &[2], &[0, 0]);
        let ends = g.const_i64("crop_ends", &[2], &[hw[0] as i64, hw[1] as i64]);
        let axes = g.const_i64("crop_axes", &[2], &[2, 3]);
        g.node("Slice", &[x, &starts, &ends, &axes], &[dst], &[]);
    }

    fn conv_attrs(c: &FoldedConv) -> (Vec<i64>, Vec<i64>, Vec<i64>) {
        let [t, l, b, r] = c.pads;
        (
            vec![c.kernel[0] as i64, c.kernel[1] as i64],
            vec![c.stride as i64, c.stride as i64],
            vec![t as i64, l as i64, b as i64, r as i64],
        )
    }

    /// The f32 graph. With `expose`, every intermediate tensor is also a graph output named
    /// `t<N>` (for calibration).
    pub fn to_f32_onnx(&self, name: &str, expose: bool) -> Vec<u8> {
        let mut g = GraphBuilder::new(name);
        let [ih, iw] = self.input_hw;
        g.input_f32("image", &[1, 3, ih, iw]);
        let mut names: HashMap<usize, String> = HashMap::new();
        names.insert(0, "image".into());
        let tname = |i: usize| format!("t{i}");
        for node in &self.nodes {
            match node {
                Node::Conv { x, conv, relu, out } => {
                    let (k, st, p) = Self::conv_attrs(conv);
                    let w = g.const_f32("w", &[conv.cout, conv.cin, conv.kernel[0], conv.kernel[1]], &conv.weight);
                    let b = g.const_f32("b", &[conv.cout], &conv.bias);
                    let dst = if *out == self.heatmaps { self.head_name.to_string() } else { tname(*out) };
                    let attrs = [Attr::Ints("kernel_shape", &k), Attr::Ints("strides", &st), Attr::Ints("pads", &p)];
                    if *relu {
                        let c = g.op("Conv", &[&names[x], &w, &b], &attrs);
                        g.node("Relu", &[&c], &[&dst], &[]);
                    } else {
                        g.node("Conv", &[&names[x], &w, &b], &[&dst], &attrs);
                    }
                    names.insert(*out, dst);
                }
                Node::MaxPool { x, out } => {
                    let dst = tname(*out);
                    g.node(
                        "MaxPool",
                        &[&names[x]],
                        &[&dst],
                        &[
                            Attr::Ints("kernel_shape", &[3, 3]),
                            Attr::Ints("strides", &[2, 2]),
                            Attr::Ints("pads", &[1, 1, 1, 1]),
                        ],
                    );
                    names.insert(*out, dst);
                }
                Node::AddRelu { a, b, out } => {
                    let sum = g.op("Add", &[&names[a], &names[b]], &[]);
                    let dst = tname(*out);
                    g.node("Relu", &[&sum], &[&dst], &[]);
                    names.insert(*out, dst);
                }
                Node::Upsample { x, phases, crop, out } => {
                    let mut outs = Vec::new();
                    for c in phases {
                        let (k, st, p) = Self::conv_attrs(c);
                        let w = g.const_f32("w", &[c.cout, c.cin, 2, 2], &c.weight);
                        let b = g.const_f32("b", &[c.cout], &c.bias);
                        let y = g.op(
                            "Conv",
                            &[&names[x], &w, &b],
                            &[Attr::Ints("kernel_shape", &k), Attr::Ints("strides", &st), Attr::Ints("pads", &p)],
                        );
                        outs.push(g.op("Relu", &[&y], &[]));
                    }
                    let refs: Vec<&str> = outs.iter().map(|s| s.as_str()).collect();
                    let cat = g.op("Concat", &refs, &[Attr::Int("axis", 1)]);
                    let dst = tname(*out);
                    match crop {
                        None => {
                            g.node(
                                "DepthToSpace",
                                &[&cat],
                                &[&dst],
                                &[Attr::Int("blocksize", 2), Attr::Str("mode", "DCR")],
                            );
                        }
                        Some(hw) => {
                            let y =
                                g.op("DepthToSpace", &[&cat], &[Attr::Int("blocksize", 2), Attr::Str("mode", "DCR")]);
                            Self::crop_hw(&mut g, &y, *hw, &dst);
                        }
                    }
                    names.insert(*out, dst);
                }
                Node::Pose { x, .. } => {
                    let input = names[x].clone();
                    self.pose_head(&mut g, node, &input);
                }
            }
        }
        g.output_f32(self.head_name, &self.head_shape);
        if self.has_pose() {
            g.output_f32("pose", &[1, 3 * NUM_JOINTS]);
        }
        if expose {
            for i in 1..self.tensors {
                if i != self.heatmaps {
                    g.output_untyped(&tname(i));
                }
            }
        }
        g.into_bytes("egograsp-host export")
    }

    fn pose_head(&self, g: &mut GraphBuilder, node: &Node, input: &str) {
        if let Node::Pose { w1, b1, w2, b2, hidden, cin, .. } = node {
            let pooled = g.op("GlobalAveragePool", &[input], &[]);
            let flat = g.op("Flatten", &[&pooled], &[Attr::Int("axis", 1)]);
            let w1 = g.const_f32("pw1", &[*cin, *hidden], w1);
            let b1 = g.const_f32("pb1", &[*hidden], b1);
            let h = g.op("Gemm", &[&flat, &w1, &b1], &[]);
            let h = g.op("Relu", &[&h], &[]);
            let w2 = g.const_f32("pw2", &[*hidden, 3 * NUM_JOINTS], w2);
            let b2 = g.const_f32("pb2", &[3 * NUM_JOINTS], b2);
            g.node("Gemm", &[&h, &w2, &b2], &["pose"], &[]);
        }
    }

    /// The int8 graph with the activation ranges from `calibrate`.
    pub fn to_int8_onnx(&self, name: &str, ranges: &Ranges) -> Vec<u8> {
        self.to_mixed_onnx(name, ranges, &BTreeSet::new())
    }

    /// Indices into `nodes` that `to_mixed_onnx` can leave in f32: the convolutions and the
    /// upsampling stages (the 1x1 head is f32 in every graph).
    pub fn float_candidates(&self) -> Vec<usize> {
        self.nodes
            .iter()
            .enumerate()
            .filter(|(_, n)| match n {
                Node::Conv { out, .. } => *out != self.heatmaps,
                Node::Upsample { .. } => true,
                _ => false,
            })
            .map(|(i, _)| i)
            .collect()
    }

    /// Refuses a node that `to_mixed_onnx` cannot leave in f32.
    pub fn check_float_nodes(&self, float_nodes: &BTreeSet<usize>) -> Result<(), ExportError> {
        let candidates = self.float_candidates();
        match float_nodes.iter().find(|i| !candidates.contains(i)) {
            Some(&node) => Err(ExportError::FloatNode {
                node,
                candidates: candidates.iter().map(|&i| self.describe_node(i)).collect::<Vec<_>>().join("; "),
            }),
            None => Ok(()),
        }
    }

    /// One line per `float_candidates` entry: index, kind, channels, kernel, stride.
    pub fn describe_node(&self, i: usize) -> String {
        match self.nodes.get(i) {
            Some(Node::Conv { conv: c, .. }) => format!(
                "node {i}: conv {}x{} stride {}, {} -> {} channels",
                c.kernel[0], c.kernel[1], c.stride, c.cin, c.cout
            ),
            Some(Node::Upsample { phases, .. }) => format!(
                "node {i}: upsampling x2 (4 phase convs), {} -> {} channels",
                phases.first().map(|c| c.cin).unwrap_or(0),
                phases.first().map(|c| c.cout).unwrap_or(0)
            ),
            Some(_) => format!("node {i}: not a convolution"),
            None => format!("node {i}: none"),
        }
    }

    /// The int8 graph with the convolutions whose node index is in `float_nodes` left in f32.
    /// tract copies every quantised convolution's patches out eagerly (`Im2col`) while its
    /// f32 convolutions gather them inside the product, so on a CPU whose f32 products are
    /// fast some layers may run faster in f32; which (if any) is measured
    /// (`egograsp bench --models ... --profile`; on Zen 5 none was, docs/speed.md). Tensors move between the two
    /// forms only at the boundaries, each at most once, with the calibrated ranges. An empty
    /// set writes the all-int8 graph of earlier exports, node for node.
    pub fn to_mixed_onnx(&self, name: &str, ranges: &Ranges, float_nodes: &BTreeSet<usize>) -> Vec<u8> {
        let mut g = GraphBuilder::new(name);
        let [ih, iw] = self.input_hw;
        g.input_f32("image", &[1, 3, ih, iw]);
        let mut q: HashMap<usize, (String, QParams)> = HashMap::new();
        // Tensors held in f32, and the f32 copies of quantised tensors made so far.
        let mut f: HashMap<usize, String> = HashMap::new();
        // The tensors whose own form is f32 (the rest are u8, possibly with an f32 copy).
        let mut native: HashSet<usize> = HashSet::new();
        let image_float = self.nodes.iter().enumerate().any(|(i, n)| match n {
            Node::Conv { x: 0, .. } | Node::Upsample { x: 0, .. } => float_nodes.contains(&i),
            _ => false,
        });
        if image_float {
            f.insert(0, "image".into());
            native.insert(0);
        } else {
            let qp0 = ranges.params(0);
            let (sc, zp) = qp0.consts(&mut g);
            let x0 = g.op("QuantizeLinear", &["image", &sc, &zp], &[]);
            q.insert(0, (x0, qp0));
        }
        // The u8 form of tensor `t`, quantised from its f32 form on first use.
        fn quantized(
            g: &mut GraphBuilder,
            q: &mut HashMap<usize, (String, QParams)>,
            f: &HashMap<usize, String>,
            ranges: &Ranges,
            t: usize,
        ) -> (String, QParams) {
            if let Some(v) = q.get(&t) {
                return v.clone();
            }
            let qp = ranges.params(t);
            let (sc, zp) = qp.consts(g);
            let y = g.op("QuantizeLinear", &[&f[&t], &sc, &zp], &[]);
            q.insert(t, (y.clone(), qp));
            (y, qp)
        }
        // The f32 form of tensor `t`, dequantised from its u8 form on first use.
        fn float(
            g: &mut GraphBuilder,
            q: &HashMap<usize, (String, QParams)>,
            f: &mut HashMap<usize, String>,
            t: usize,
        ) -> String {
            if let Some(v) = f.get(&t) {
                return v.clone();
            }
            let (xin, xq) = q[&t].clone();
            let (sc, zp) = xq.consts(g);
            let y = g.op("DequantizeLinear", &[&xin, &sc, &zp], &[]);
            f.insert(t, y.clone());
            y
        }
        let conv_f32 = |g: &mut GraphBuilder, x: &str, c: &FoldedConv, relu: bool| -> String {
            let (k, st, p) = Self::conv_attrs(c);
            let w = g.const_f32("w", &[c.cout, c.cin, c.kernel[0], c.kernel[1]], &c.weight);
            let b = g.const_f32("b", &[c.cout], &c.bias);
            let y = g.op(
                "Conv",
                &[x, &w, &b],
                &[Attr::Ints("kernel_shape", &k), Attr::Ints("strides", &st), Attr::Ints("pads", &p)],
            );
            if relu { g.op("Relu", &[&y], &[]) } else { y }
        };
        for (i, node) in self.nodes.iter().enumerate() {
            let in_f32 = float_nodes.contains(&i);
            match node {
                Node::Conv { x, conv, out, .. } if *out == self.heatmaps => {
                    // The 1x1 head stays f32 (1 % of the MACs): u8 heatmaps would quantise
                    // the values the sub-pixel peak refinement reads.
                    let xf = float(&mut g, &q, &mut f, *x);
                    let (k, st, p) = Self::conv_attrs(conv);
                    let w = g.const_f32("w", &[conv.cout, conv.cin, conv.kernel[0], conv.kernel[1]], &conv.weight);
                    let b = g.const_f32("b", &[conv.cout], &conv.bias);
                    g.node(
                        "Conv",
                        &[&xf, &w, &b],
                        &[self.head_name],
                        &[Attr::Ints("kernel_shape", &k), Attr::Ints("strides", &st), Attr::Ints("pads", &p)],
                    );
                }
                Node::Conv { x, conv, relu, out } if in_f32 => {
                    let xf = float(&mut g, &q, &mut f, *x);
                    let y = conv_f32(&mut g, &xf, conv, *relu);
                    f.insert(*out, y);
                    native.insert(*out);
                }
                Node::Conv { x, conv, out, .. } => {
                    let (xin, xq) = quantized(&mut g, &mut q, &f, ranges, *x);
                    let oq = ranges.params(*out);
                    let y = qconv(&mut g, &xin, xq, conv, oq);
                    q.insert(*out, (y, oq));
                }
                Node::MaxPool { x, out } => {
                    let attrs = [
                        Attr::Ints("kernel_shape", &[3, 3]),
                        Attr::Ints("strides", &[2, 2]),
                        Attr::Ints("pads", &[1, 1, 1, 1]),
                    ];
                    if native.contains(x) {
                        let y = g.op("MaxPool", &[&f[x]], &attrs);
                        f.insert(*out, y);
                        native.insert(*out);
                    } else {
                        // Max commutes with a monotonic quantisation: pool the u8 codes directly.
                        let (xin, xq) = q[x].clone();
                        let y = g.op("MaxPool", &[&xin], &attrs);
                        q.insert(*out, (y, xq));
                    }
                }
                Node::AddRelu { a, b, out } if !native.contains(a) && !native.contains(b) => {
                    let (an, aq) = q[a].clone();
                    let (bn, bq) = q[b].clone();
                    let (asc, azp) = aq.consts(&mut g);
                    let (bsc, bzp) = bq.consts(&mut g);
                    let af = g.op("DequantizeLinear", &[&an, &asc, &azp], &[]);
                    let bf = g.op("DequantizeLinear", &[&bn, &bsc, &bzp], &[]);
                    let sum = g.op("Add", &[&af, &bf], &[]);
                    let r = g.op("Relu", &[&sum], &[]);
                    let oq = ranges.params(*out);
                    let (osc, ozp) = oq.consts(&mut g);
                    let y = g.op("QuantizeLinear", &[&r, &osc, &ozp], &[]);
                    q.insert(*out, (y, oq));
                }
                Node::AddRelu { a, b, out } => {
                    // One side is f32: add in f32 and stay there until an int8 layer asks.
                    let af = float(&mut g, &q, &mut f, *a);
                    let bf = float(&mut g, &q, &mut f, *b);
                    let sum = g.op("Add", &[&af, &bf], &[]);
                    let r = g.op("Relu", &[&sum], &[]);
                    f.insert(*out, r);
                    native.insert(*out);
                }
                Node::Upsample { x, phases, crop, out } => {
                    let (outs, quant) = if in_f32 {
                        let xf = float(&mut g, &q, &mut f, *x);
                        (phases.iter().map(|c| conv_f32(&mut g, &xf, c, true)).collect::<Vec<_>>(), None)
                    } else {
                        let (xin, xq) = quantized(&mut g, &mut q, &f, ranges, *x);
                        let oq = ranges.params(*out);
                        (phases.iter().map(|c| qconv(&mut g, &xin, xq, c, oq)).collect(), Some(oq))
                    };
                    let refs: Vec<&str> = outs.iter().map(|s| s.as_str()).collect();
                    let cat = g.op("Concat", &refs, &[Attr::Int("axis", 1)]);
                    let mut y = g.op("DepthToSpace", &[&cat], &[Attr::Int("blocksize", 2), Attr::Str("mode", "DCR")]);
                    if let Some(hw) = crop {
                        let full = y;
                        y = g.fresh("crop");
                        Self::crop_hw(&mut g, &full, *hw, &y);
                    }
                    match quant {
                        Some(oq) => {
                            q.insert(*out, (y, oq));
                        }
                        None => {
                            f.insert(*out, y);
                            native.insert(*out);
                        }
                    }
                }
                Node::Pose { x, .. } => {
                    let xf = float(&mut g, &q, &mut f, *x);
                    self.pose_head(&mut g, node, &xf);
                }
            }
        }
        g.output_f32(self.head_name, &self.head_shape);
        if self.has_pose() {
            g.output_f32("pose", &[1, 3 * NUM_JOINTS]);
        }
        g.into_bytes("egograsp-host export int8")
    }
}

/// Per-tensor u8 quantisation of an activation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QParams {
    pub scale: f32,
    pub zero_point: u8,
}

impl QParams {
    /// The u8 grid covering `[min(lo, 0), max(hi, 0)]` with zero exactly representable.
    pub fn from_range(lo: f32, hi: f32) -> QParams {
        let (lo, hi) = (lo.min(0.0), hi.max(0.0));
        let scale = ((hi - lo) / 255.0).max(1e-8);
        let zero_point = (-lo / scale).round().clamp(0.0, 255.0) as u8;
        QParams { scale, zero_point }
    }

    fn consts(&self, g: &mut GraphBuilder) -> (String, String) {
        (g.const_f32("s", &[], &[self.scale]), g.const_u8("zp", &[], &[self.zero_point]))
    }
}

/// Observed ranges of every tensor of the IR.
#[derive(Debug, Clone, Default)]
pub struct Ranges {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl Ranges {
    pub fn params(&self, t: usize) -> QParams {
        QParams::from_range(self.min[t], self.max[t])
    }
}

fn qconv(g: &mut GraphBuilder, x: &str, xq: QParams, c: &FoldedConv, oq: QParams) -> String {
    let wmax = c.weight.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-8);
    let wscale = wmax / 127.0;
    let wq: Vec<i8> = c.weight.iter().map(|v| (v / wscale).round().clamp(-127.0, 127.0) as i8).collect();
    let bscale = xq.scale * wscale;
    let bq: Vec<i32> = c.bias.iter().map(|b| (b / bscale).round() as i32).collect();
    let (xs, xz) = xq.consts(g);
    let ws = g.const_f32("ws", &[], &[wscale]);
    let wz = g.const_i8("wz", &[], &[0]);
    let (ys, yz) = oq.consts(g);
    let w = g.const_i8("wq", &[c.cout, c.cin, c.kernel[0], c.kernel[1]], &wq);
    let b = g.const_i32("bq", &[c.cout], &bq);
    let [t, l, bo, r] = c.pads;
    g.op(
        "QLinearConv",
        &[x, &xs, &xz, &w, &ws, &wz, &ys, &yz, &b],
        &[
            Attr::Ints("kernel_shape", &[c.kernel[0] as i64, c.kernel[1] as i64]),
            Attr::Ints("strides", &[c.stride as i64, c.stride as i64]),
            Attr::Ints("pads", &[t as i64, l as i64, bo as i64, r as i64]),
        ],
    )
}

fn tract_err(e: impl std::fmt::Display) -> ExportError {
    ExportError::Tract(e.to_string())
}

/// Runs an ONNX graph in tract on `[1,3,S,S]` images; returns every output as f32 vectors.
pub fn run_tract(bytes: &[u8], images: &[Vec<f32>], size: usize) -> Result<Vec<Vec<Vec<f32>>>, ExportError> {
    run_tract_hw(bytes, images, [size, size])
}

/// Runs an ONNX graph in tract on `[1,3,H,W]` images; returns every output as f32 vectors.
pub fn run_tract_hw(bytes: &[u8], images: &[Vec<f32>], [h, w]: [usize; 2]) -> Result<Vec<Vec<Vec<f32>>>, ExportError> {
    let model = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .map_err(tract_err)?
        .with_input_fact(0, f32::fact([1, 3, h, w]).into())
        .map_err(tract_err)?
        .into_optimized()
        .map_err(tract_err)?
        .into_runnable()
        .map_err(tract_err)?;
    let mut out = Vec::new();
    for img in images {
        let x = tract_ndarray::Array4::from_shape_vec((1, 3, h, w), img.clone()).map_err(tract_err)?.into_tensor();
        let res = model.run(tvec!(x.into())).map_err(tract_err)?;
        let mut vals = Vec::new();
        for t in res.iter() {
            let t = t.cast_to::<f32>().map_err(tract_err)?;
            let v = t.try_as_plain_ram().map_err(tract_err)?.as_slice::<f32>().map_err(tract_err)?.to_vec();
            vals.push(v);
        }
        out.push(vals);
    }
    Ok(out)
}

/// Activation ranges from one pass of the f32 graph (every tensor exposed) over the
/// calibration images: min/max, and for each of `quantiles` the range between the (1 - q)
/// and q quantiles. Clipping the rare extreme
/// activations buys resolution for the rest; the input keeps its exact range (the image).
pub fn calibrate_quantiles(
    ir: &Ir,
    images: &[Vec<f32>],
    quantiles: &[f32],
) -> Result<(Ranges, Vec<Ranges>), ExportError> {
    let bytes = ir.to_f32_onnx("calibration", true);
    let outs = run_tract_hw(&bytes, images, ir.input_hw)?;
    let mut r = Ranges { min: vec![0.0; ir.tensors], max: vec![0.0; ir.tensors] };
    // Output order: the head, the pose if any, then t1.. (skipping the head's tensor).
    let first_exposed = if ir.has_pose() { 2 } else { 1 };
    let order: Vec<usize> = (1..ir.tensors).filter(|&i| i != ir.heatmaps).collect();
    let mut values: Vec<Vec<f32>> = vec![Vec::new(); ir.tensors];
    for per_image in &outs {
        let mut upd = |t: usize, v: &[f32]| {
            for &x in v {
                r.min[t] = r.min[t].min(x);
                r.max[t] = r.max[t].max(x);
            }
            // Every 4th value is plenty for a quantile and keeps memory in check.
            values[t].extend(v.iter().step_by(4).copied());
        };
        upd(ir.heatmaps, &per_image[0]);
        for (k, &t) in order.iter().enumerate() {
            upd(t, &per_image[first_exposed + k]);
        }
    }
    for img in images {
        for &x in img {
            r.min[0] = r.min[0].min(x);
            r.max[0] = r.max[0].max(x);
        }
    }
    let mut clipped = vec![r.clone(); quantiles.len()];
    for (t, v) in values.iter_mut().enumerate() {
        if t == 0 || v.len() < 2 {
            continue;
        }
        let n = v.len();
        for (c, &q) in clipped.iter_mut().zip(quantiles) {
            let hi = ((f64::from(q) * (n - 1) as f64).round() as usize).min(n - 1);
            let lo = ((f64::from(1.0 - q) * (n - 1) as f64).round() as usize).min(n - 1);
            c.max[t] = *v.select_nth_unstable_by(hi, |a, b| a.total_cmp(b)).1;
            c.min[t] = (*v.select_nth_unstable_by(lo, |a, b| a.total_cmp(b)).1).min(0.0);
        }
    }
    Ok((r, clipped))
}

/// The clipped calibrations the export tries beside min/max.
pub const CALIBRATION_QUANTILES: [f32; 3] = [0.99999, 0.99995, 0.9999];

/// What `export_checkpoint` measured while exporting.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportReport {
    /// Largest |tract f32 - burn| over heatmaps and pose on the check images.
    pub max_abs_diff_f32: f32,
    /// Mean distance (input px) between int8 and f32 keypoints on the check images.
    pub int8_mean_keypoint_diff_px: f32,
    /// Mean |int8 - f32| over the heatmap values.
    pub int8_mean_abs_heatmap_diff: f32,
    /// Mean |int8 - f32| of the pose output, in mm.
    pub int8_mean_pose_diff_mm: f32,
    /// The activation ranges the int8 graph uses: `min-max` or a quantile clip (see
    /// `CALIBRATION_QUANTILES`), whichever gives the check images' keypoints closest to f32.
    pub calibration: String,
    pub calibration_images: usize,
    pub check_images: usize,
    pub macs: u64,
    /// Nodes of the export IR left in f32 in the int8 graph (`export --float-nodes`), with
    /// what each is; empty for the all-int8 graph.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub float_nodes: Vec<String>,
}

/// `, style realistic` for the styles that are not the classic one (which older cards imply),
/// with the parts an ablation run left out (`--style-omit`).
fn style_note(cfg: &super::TrainConfig) -> String {
    let mut omitted =
        if cfg.style_omit.is_none() { String::new() } else { format!(", without {}", cfg.style_omit.names()) };
    if cfg.hand_texture > 0.0 {
        omitted.push_str(&format!(", a random material over {} of the hands", cfg.hand_texture));
    }
    if cfg.table > 0.0 {
        omitted.push_str(&format!(", a table top under {} of the scenes", cfg.table));
    }
    if cfg.posture > 0.0 {
        omitted.push_str(&format!(", postures varied beyond the rig's grasps in {} of the scenes", cfg.posture));
        if let Some(sigma) = cfg.posture_sigma_rad {
            omitted.push_str(&format!(" with {sigma} rad of jitter"));
        }
    }
    let mut crop_augments = String::new();
    if cfg.randconv > 0.0 {
        crop_augments.push_str(&format!(", random convolutions on {} of crops", cfg.randconv));
    }
    if cfg.erase > 0.0 {
        crop_augments.push_str(&format!(", random erasing on {} of crops", cfg.erase));
    }
    if cfg.image_edge > 0.0 {
        crop_augments.push_str(&format!(", the image ending near the hand on {} of crops", cfg.image_edge));
    }
    if cfg.mixstyle > 0.0 {
        crop_augments.push_str(&format!(
            ", MixStyle after the first two encoder stages with probability {} each per step",
            cfg.mixstyle
        ));
    }
    if cfg.dsu > 0.0 {
        crop_augments.push_str(&format!(
            ", DSU feature-statistics noise after the first two encoder stages with probability {} each per step",
            cfg.dsu
        ));
    }
    match cfg.style {
        super::sample::Style::Classic => crop_augments,
        other => {
            format!(", style {} (photographs and textures from --backgrounds{omitted}){crop_augments}", other.name())
        }
    }
}

/// The provenance's words for the layers an int8 export left in f32.
fn float_note(precision: egograsp::contract::Precision, float_nodes: &[String]) -> String {
    if precision != egograsp::contract::Precision::Int8 || float_nodes.is_empty() {
        return String::new();
    }
    format!("; left in f32 (mixed precision): {}", float_nodes.join(", "))
}

/// The card beside a model file, if it reads (provenance text only: a missing card is said so).
fn card_beside(model: &std::path::Path) -> Option<egograsp::contract::ModelCard> {
    let text = std::fs::read_to_string(egograsp::model::card_path(model)).ok()?;
    egograsp::contract::ModelCard::from_json(&text).ok()
}

/// The chain of runs a fine-tuned checkpoint started from, back to random weights, read from
/// each run's `config.json` and `state.json`: `"; fine-tuned (fresh AdamW, peak lr 0.001) from
/// A, itself seed 2, 1200 steps x 16 images, mode pairs, peak lr 0.0005, fine-tuned from B, …"`.
/// Empty for a run from random weights; a run that cannot be read is named as such.
fn lineage(cfg: &super::TrainConfig) -> String {
    let Some(mut init) = cfg.init_from.clone() else { return String::new() };
    let mut out = format!("; fine-tuned (fresh AdamW, peak lr {}) from {}", cfg.learning_rate, init.display());
    if !cfg.soup.is_empty() {
        // The soup's other files, each with what its card says; the chain below is --init's.
        let parts: Vec<String> = cfg
            .soup
            .iter()
            .map(|p| match card_beside(p) {
                Some(card) => format!(
                    "{} (its card: {} (command `{}`, seed {}, commit {}))",
                    p.display(),
                    card.provenance.data,
                    card.provenance.command,
                    card.provenance.seed,
                    card.provenance.commit
                ),
                None => format!("{} (whose card could not be read)", p.display()),
            })
            .collect();
        if cfg.init_weight == 1.0 {
            out.push_str(&format!(
                ", its weights averaged (a uniform model soup of {} f32 files) with {}; and {}",
                1 + cfg.soup.len(),
                parts.join(", "),
                init.display()
            ));
        } else {
            out.push_str(&format!(
                ", its weights counted as {} files and averaged (a model soup of {} f32 files' worth) with {}; and {}",
                cfg.init_weight,
                cfg.init_weight + cfg.soup.len() as f64,
                parts.join(", "),
                init.display()
            ));
        }
    }
    // A chain longer than this is a loop of configs naming each other.
    for _ in 0..16 {
        if super::is_onnx_init(&init) {
            // A shipped model: its card says how it was made.
            match card_beside(&init) {
                Some(card) => out.push_str(&format!(
                    " (batch norm re-inflated on 64 synthetic crops), whose card says: {} (commit {})",
                    card.provenance.data, card.provenance.commit
                )),
                None => out.push_str(", whose card could not be read"),
            }
            return out;
        }
        let Ok(base) = super::read_config(&init) else {
            out.push_str(", whose config could not be read");
            return out;
        };
        let steps = super::read_state(&init).map(|s| s.step).unwrap_or(0);
        out.push_str(&format!(
            ", itself seed {}, {} steps x {} images, mode {}, augment {}{}, peak lr {}",
            base.seed,
            steps,
            2 * base.pairs_per_step,
            base.mode.name(),
            base.augment.name(),
            style_note(&base),
            base.learning_rate
        ));
        if !base.data.is_empty() {
            out.push_str(&format!(", on {}", super::data::describe(&base)));
        }
        match base.init_from {
            Some(next) => {
                out.push_str(&format!(", fine-tuned from {}", next.display()));
                init = next;
            }
            None => {
                out.push_str(", from random weights");
                return out;
            }
        }
    }
    out
}

/// Synthetic images (no augmentation) for calibration and checks: a seed of their own.
pub fn synthetic_images(seed: u64, count: usize, input_size: usize) -> Vec<Vec<f32>> {
    use super::sample::{Augment, make_sample, synthetic_view};
    (0..count as u64)
        .map(|i| {
            let a = synthetic_view(seed, i, 256, i % 2 == 0);
            make_sample(&a, &Augment::none(), input_size as u32, &mut crate::rng::Rng::new(i)).image
        })
        .collect()
}

/// Peaks of `[21, hs, hs]` heatmaps in input pixels (the device's decode, identity crop);
/// a map without a finite value gives None.
pub fn keypoints_px(hm: &[f32], hs: usize) -> Vec<Option<[f32; 2]>> {
    let to_input = egograsp::heatmap::CropTransform::heatmap_to_input(hs as u32, 4 * hs as u32);
    let mut decoder = egograsp::heatmap::HeatmapDecoder::new(hs, hs, egograsp::heatmap::TARGET_SIGMA);
    (0..NUM_JOINTS)
        .map(|j| decoder.peak(&hm[j * hs * hs..(j + 1) * hs * hs]).map(|(xy, _)| to_input.apply(xy)))
        .collect()
}

/// Exports `net` as `<out>/<name>-f32.onnx` and `<out>/<name>-int8.onnx` (the caller writes
/// the cards) and checks both against the burn forward pass.
pub fn export_net(
    net: &HandNet,
    cfg: &NetConfig,
    calibration: &[Vec<f32>],
    check: &[Vec<f32>],
) -> Result<(Vec<u8>, Vec<u8>, ExportReport), ExportError> {
    export_net_mixed(net, cfg, calibration, check, &BTreeSet::new())
}

/// `export_net` with the IR nodes in `float_nodes` left in f32 in the int8 graph
/// (`Ir::to_mixed_onnx`).
pub fn export_net_mixed(
    net: &HandNet,
    cfg: &NetConfig,
    calibration: &[Vec<f32>],
    check: &[Vec<f32>],
    float_nodes: &BTreeSet<usize>,
) -> Result<(Vec<u8>, Vec<u8>, ExportReport), ExportError> {
    let device = burn::tensor::Device::flex();
    let net = net.clone().to_device(&device);
    let ir = Ir::from_net(&net, cfg)?;
    ir.check_float_nodes(float_nodes)?;
    let f32_bytes = ir.to_f32_onnx(&format!("{}-f32", cfg.name), false);
    let (minmax, clipped) = calibrate_quantiles(&ir, calibration, &CALIBRATION_QUANTILES)?;
    let f = run_tract(&f32_bytes, check, cfg.input_size)?;
    let hs = cfg.heatmap_size();
    let keypoint_diff = |q: &[Vec<Vec<f32>>]| {
        let (mut sum, mut n) = (0.0f32, 0usize);
        for (fi, qi) in f.iter().zip(q) {
            for (a, b) in keypoints_px(&fi[0], hs).iter().zip(&keypoints_px(&qi[0], hs)) {
                if let (Some(a), Some(b)) = (a, b) {
                    sum += ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                    n += 1;
                }
            }
        }
        sum / n.max(1) as f32
    };
    let names =
        std::iter::once("min-max".to_string()).chain(CALIBRATION_QUANTILES.iter().map(|q| format!("quantile {q}")));
    let mut candidates = Vec::with_capacity(1 + CALIBRATION_QUANTILES.len());
    for (name, ranges) in names.zip(std::iter::once(&minmax).chain(&clipped)) {
        let bytes = ir.to_mixed_onnx(&format!("{}-int8", cfg.name), ranges, float_nodes);
        let q = run_tract(&bytes, check, cfg.input_size)?;
        let d = keypoint_diff(&q);
        log::info!("int8 with {name} ranges: keypoints {d:.3} px from f32 on the check images");
        candidates.push((d, name, bytes, q));
    }
    // The closest to f32; ties keep the earlier (less clipping).
    let mut pick = 0;
    for (i, c) in candidates.iter().enumerate() {
        if c.0 < candidates[pick].0 {
            pick = i;
        }
    }
    let (_, calibration_name, int8_bytes, q) = candidates.swap_remove(pick);
    let mut max_diff = 0.0f32;
    let (mut kp_sum, mut kp_n, mut pose_sum, mut pose_n) = (0.0f32, 0usize, 0.0f32, 0usize);
    let (mut hm_sum, mut hm_n) = (0.0f32, 0usize);
    for (i, img) in check.iter().enumerate() {
        let (hm, pose) = super::predict(&net, img, 1, &device);
        for (a, b) in f[i][0].iter().zip(&hm).chain(f[i][1].iter().zip(&pose)) {
            max_diff = max_diff.max((a - b).abs());
        }
        let kf = keypoints_px(&f[i][0], hs);
        let kq = keypoints_px(&q[i][0], hs);
        for (a, b) in kf.iter().zip(&kq) {
            if let (Some(a), Some(b)) = (a, b) {
                kp_sum += ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                kp_n += 1;
            }
        }
        for (a, b) in f[i][0].iter().zip(&q[i][0]) {
            hm_sum += (a - b).abs();
            hm_n += 1;
        }
        for (a, b) in f[i][1].iter().zip(&q[i][1]) {
            pose_sum += (a - b).abs() * super::sample::POSE_SCALE_MM;
            pose_n += 1;
        }
    }
    let report = ExportReport {
        max_abs_diff_f32: max_diff,
        int8_mean_keypoint_diff_px: kp_sum / kp_n.max(1) as f32,
        int8_mean_abs_heatmap_diff: hm_sum / hm_n.max(1) as f32,
        int8_mean_pose_diff_mm: pose_sum / pose_n.max(1) as f32,
        calibration_images: calibration.len(),
        check_images: check.len(),
        macs: cfg.macs(),
        calibration: calibration_name,
        float_nodes: float_nodes.iter().map(|&i| ir.describe_node(i)).collect(),
    };
    Ok((f32_bytes, int8_bytes, report))
}

/// Seeds of the export's synthetic images; training uses `seed` and its validation
/// `seed ^ 0xFA11_DA7A`, so these never meet the training data.
pub const CALIBRATION_SEED: u64 = 0xCA11_B8A7;
pub const TEST_SEED: u64 = 0x07E5_75E7;

/// What `egograsp-host export` prints.
#[derive(Debug, serde::Serialize)]
pub struct ExportSummary {
    pub f32_model: std::path::PathBuf,
    pub int8_model: std::path::PathBuf,
    pub check: ExportReport,
    /// Synthetic test split, with-object then no-object images.
    pub test_f32: Vec<crate::eval::EvalReport>,
    pub test_int8: Vec<crate::eval::EvalReport>,
}

/// Why `export_checkpoint` failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportCommandError {
    #[error(transparent)]
    Train(#[from] super::TrainError),
    #[error(transparent)]
    Export(#[from] ExportError),
    #[error(transparent)]
    Eval(#[from] crate::eval::EvalError),
    #[error("{}: {source}", path.display())]
    Io { path: std::path::PathBuf, source: std::io::Error },
}

/// Loads checkpoint `dir`, exports both precisions next to `prefix`, evaluates them on the
/// synthetic test split and writes the cards with provenance and metrics.
pub fn export_checkpoint(
    dir: &std::path::Path,
    prefix: &std::path::Path,
    calibration_images: usize,
    test_frames: usize,
    float_nodes: &BTreeSet<usize>,
    command: &str,
) -> Result<ExportSummary, ExportCommandError> {
    use egograsp::contract::{Precision, Provenance};
    let cfg = super::read_config(dir)?;
    let device = burn::tensor::Device::flex();
    let net = super::load_net(dir, &cfg.net, &device)?;
    let state = super::read_state(dir).ok();
    let calib = synthetic_images(CALIBRATION_SEED, calibration_images.max(1), cfg.net.input_size);
    let check = synthetic_images(CALIBRATION_SEED ^ 1, 16, cfg.net.input_size);
    let (f32_bytes, int8_bytes, report) = export_net_mixed(&net, &cfg.net, &calib, &check, float_nodes)?;
    // A fine-tuned run names the runs it started from, back to random weights, so the card
    // tells the whole recipe.
    let lineage = lineage(&cfg);
    let stem = prefix.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "model".into());
    let parent = prefix.parent().map(|p| p.to_path_buf()).unwrap_or_default();
    if !parent.as_os_str().is_empty() {
        std::fs::create_dir_all(&parent).map_err(|source| ExportCommandError::Io { path: parent.clone(), source })?;
    }
    let mut summary = ExportSummary {
        f32_model: Default::default(),
        int8_model: Default::default(),
        check: report.clone(),
        test_f32: Vec::new(),
        test_int8: Vec::new(),
    };
    for (precision, bytes) in [(Precision::F32, &f32_bytes), (Precision::Int8, &int8_bytes)] {
        let name = format!("{stem}-{}", precision.name());
        let path = parent.join(format!("{name}.onnx"));
        let provenance = Provenance {
            command: command.into(),
            data: format!(
                "{}, seed {}, {} steps x {} images, mode {}, augment {}{}{lineage}; calibration: {} synthetic images, seed {CALIBRATION_SEED:#x}{}",
                if cfg.data.is_empty() {
                    "synthetic pairs (egograsp-host synth rig)".to_string()
                } else {
                    super::data::describe(&cfg)
                },
                cfg.seed,
                state.as_ref().map(|s| s.step).unwrap_or(0),
                2 * cfg.pairs_per_step,
                cfg.mode.name(),
                cfg.augment.name(),
                style_note(&cfg),
                calib.len(),
                float_note(precision, &report.float_nodes)
            ),
            seed: cfg.seed,
            commit: egograsp::build_info::GIT_DESCRIBE.into(),
            created: None,
        };
        let mut card = crate::fixtures::keypoint_card(&name, precision, provenance);
        let (s, hs) = (cfg.net.input_size, cfg.net.heatmap_size());
        card.input.shape = vec![1, 3, s, s];
        if let Some(o) = card.outputs.iter_mut().find(|o| o.role == egograsp::contract::OutputRole::Heatmaps) {
            o.shape = vec![1, NUM_JOINTS, hs, hs];
        }
        card.metrics.insert("macs".into(), report.macs as f64);
        card.metrics.insert("export.max_abs_diff_f32_vs_burn".into(), f64::from(report.max_abs_diff_f32));
        card.metrics.insert("export.int8_mean_keypoint_diff_px".into(), f64::from(report.int8_mean_keypoint_diff_px));
        if precision == Precision::Int8 && !report.float_nodes.is_empty() {
            card.metrics.insert("export.float_nodes".into(), report.float_nodes.len() as f64);
        }
        std::fs::write(&path, bytes).map_err(|source| ExportCommandError::Io { path: path.clone(), source })?;
        let card_path = egograsp::model::card_path(&path);
        std::fs::write(&card_path, card.to_json())
            .map_err(|source| ExportCommandError::Io { path: card_path.clone(), source })?;
        if test_frames > 0 {
            let src = crate::eval::Source::Synthetic { seed: TEST_SEED, count: test_frames, size: 256 };
            let mut reports = Vec::new();
            for subset in [crate::eval::Subset::WithObject, crate::eval::Subset::NoObject] {
                let r = crate::eval::evaluate(&path, &src, Some(subset))?;
                let key = if subset == crate::eval::Subset::WithObject { "with_object" } else { "no_object" };
                card.metrics.insert(format!("synthetic_test.{key}.auc_2d_0_30px"), f64::from(r.auc_2d));
                card.metrics.insert(format!("synthetic_test.{key}.mean_2d_px"), f64::from(r.mean_2d_px));
                if let Some(mm) = r.mean_3d_mm {
                    card.metrics.insert(format!("synthetic_test.{key}.mean_3d_mm"), f64::from(mm));
                }
                if let Some(a) = r.auc_3d {
                    card.metrics.insert(format!("synthetic_test.{key}.auc_3d_0_50mm"), f64::from(a));
                }
                card.metrics.insert(format!("synthetic_test.{key}.frames"), r.frames as f64);
                reports.push(r);
            }
            std::fs::write(&card_path, card.to_json())
                .map_err(|source| ExportCommandError::Io { path: card_path.clone(), source })?;
            if precision == Precision::F32 {
                summary.test_f32 = reports;
            } else {
                summary.test_int8 = reports;
            }
        }
        if precision == Precision::F32 {
            summary.f32_model = path;
        } else {
            summary.int8_model = path;
        }
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::{Mode, TrainConfig, TrainState, model::NetConfig};

    fn write_run(dir: &std::path::Path, cfg: &TrainConfig, step: usize) {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join("config.json"), serde_json::to_string(cfg).unwrap()).unwrap();
        let state = TrainState { step, images_seen: 0 };
        std::fs::write(dir.join("state.json"), serde_json::to_string(&state).unwrap()).unwrap();
    }

    #[test]
    fn the_style_note_names_the_style_and_what_an_ablation_left_out() {
        let mut cfg = TrainConfig::new(NetConfig::tiny(), Mode::Pairs, 10, 1);
        assert_eq!(style_note(&cfg), "");
        cfg.style = crate::train::sample::Style::Realistic;
        assert_eq!(style_note(&cfg), ", style realistic (photographs and textures from --backgrounds)");
        cfg.style_omit = crate::synth::look::LookOmit::parse("camera,arm").unwrap();
        assert_eq!(
            style_note(&cfg),
            ", style realistic (photographs and textures from --backgrounds, without arm,camera)"
        );
    }

    #[test]
    fn lineage_names_every_run_back_to_random_weights() {
        let tmp = tempfile::tempdir().unwrap();
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        let base = TrainConfig::new(NetConfig::tiny(), Mode::Pairs, 9000, 1);
        write_run(&a, &base, 9000);
        let mut ft = TrainConfig::new(NetConfig::tiny(), Mode::Pairs, 1200, 2);
        ft.learning_rate = 5e-4;
        ft.augment = crate::train::sample::AugmentLevel::Light;
        ft.init_from = Some(a.clone());
        write_run(&b, &ft, 1200);
        let mut top = TrainConfig::new(NetConfig::tiny(), Mode::Pairs, 8000, 3);
        top.learning_rate = 1e-3;
        top.init_from = Some(b.clone());
        let text = lineage(&top);
        let want = format!(
            "; fine-tuned (fresh AdamW, peak lr 0.001) from {}, itself seed 2, 1200 steps x 16 images, mode pairs, \
             augment light, peak lr 0.0005, fine-tuned from {}, itself seed 1, 9000 steps x 16 images, mode pairs, \
             augment standard, peak lr 0.002, from random weights",
            b.display(),
            a.display()
        );
        assert_eq!(text, want);
        assert_eq!(lineage(&base), "");
        // A run that is gone is said to be unreadable, not skipped.
        std::fs::remove_dir_all(&a).unwrap();
        assert!(lineage(&top).ends_with(&format!("fine-tuned from {}, whose config could not be read", a.display())));
    }
}

#[cfg(test)]
mod mixed_tests {
    use super::*;
    use prost::Message;

    fn op_count(bytes: &[u8], op: &str) -> usize {
        let model = tract_onnx::pb::ModelProto::decode(bytes).unwrap();
        model.graph.unwrap().node.iter().filter(|n| n.op_type == op).count()
    }

    fn max_diff(a: &[Vec<Vec<f32>>], b: &[Vec<Vec<f32>>]) -> f32 {
        let mut m = 0.0f32;
        for (x, y) in a.iter().zip(b) {
            for (u, v) in x.iter().zip(y) {
                for (p, q) in u.iter().zip(v) {
                    m = m.max((p - q).abs());
                }
            }
        }
        m
    }

    #[test]
    fn a_mixed_int8_graph_leaves_the_named_layers_in_f32_and_refuses_other_nodes() {
        let device = burn::tensor::Device::flex();
        device.seed(11);
        let cfg = NetConfig::tiny_skips();
        let net = HandNet::new(&cfg, &device);
        let ir = Ir::from_net(&net, &cfg).unwrap();
        let calib = synthetic_images(99, 8, cfg.input_size);
        let check = synthetic_images(98, 3, cfg.input_size);
        let (ranges, _) = calibrate_quantiles(&ir, &calib, &CALIBRATION_QUANTILES).unwrap();
        let f32_out = run_tract(&ir.to_f32_onnx("f", false), &check, cfg.input_size).unwrap();
        let candidates = ir.float_candidates();
        // stem, three blocks' convolutions, decoder stages and laterals.
        assert!(candidates.len() >= 8, "{candidates:?}");
        assert_eq!(candidates[0], 0, "the stem is node 0");

        let int8 = ir.to_int8_onnx("q", &ranges);
        let all_q = op_count(&int8, "QLinearConv");
        let all_int8_diff = max_diff(&run_tract(&int8, &check, cfg.input_size).unwrap(), &f32_out);
        assert!(all_int8_diff > 1e-4, "the int8 graph should differ from f32: {all_int8_diff}");

        // Every candidate in f32: no quantised layer is left and the graph computes the f32
        // graph's values (only the order of the additions may differ).
        let every: BTreeSet<usize> = candidates.iter().copied().collect();
        let all_f = ir.to_mixed_onnx("m", &ranges, &every);
        assert_eq!(op_count(&all_f, "QLinearConv"), 0);
        assert_eq!(op_count(&all_f, "QuantizeLinear"), 0);
        let d = max_diff(&run_tract(&all_f, &check, cfg.input_size).unwrap(), &f32_out);
        assert!(d < 1e-4, "all layers f32: {d} from the f32 graph");

        // The stem alone: one quantised layer fewer, the image goes to it unquantised, and
        // the result stays near f32.
        let stem: BTreeSet<usize> = [0].into();
        let mixed = ir.to_mixed_onnx("m", &ranges, &stem);
        assert_eq!(op_count(&mixed, "QLinearConv"), all_q - 1);
        let graph = tract_onnx::pb::ModelProto::decode(mixed.as_slice()).unwrap().graph.unwrap();
        let readers: Vec<&str> =
            graph.node.iter().filter(|n| n.input.iter().any(|i| i == "image")).map(|n| n.op_type.as_str()).collect();
        assert_eq!(readers, ["Conv"]);
        let d = max_diff(&run_tract(&mixed, &check, cfg.input_size).unwrap(), &f32_out);
        assert!(d <= 2.0 * all_int8_diff, "stem in f32: {d} from f32 (all int8: {all_int8_diff})");

        // A block's second convolution: its f32 output meets an int8 skip at the addition.
        let second = candidates[2];
        let mixed = ir.to_mixed_onnx("m", &ranges, &[second].into());
        assert_eq!(op_count(&mixed, "QLinearConv"), all_q - 1);
        let out = run_tract(&mixed, &check, cfg.input_size).unwrap();
        assert!(out.iter().flatten().flatten().all(|v| v.is_finite()));
        assert!(max_diff(&out, &f32_out) <= 2.0 * all_int8_diff);

        // The max pool (node 1) is not a layer that has a precision of its own.
        let err = ir.check_float_nodes(&[1].into()).unwrap_err().to_string();
        assert!(err.contains("node 1 cannot be left in f32") && err.contains("node 0: conv"), "{err}");
        assert!(ir.check_float_nodes(&every).is_ok());
    }
}
