//! The detector network in burn and its export form: a small ResNet to stride 16, one 2x
//! phase-convolution upsampling back to stride 8 added to the stride-8 features, a 3x3 conv
//! and the 1x1 head of `egograsp::detector`'s six channels; the CenterNet targets and loss.

use burn::module::{Module, Param};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::{log_sigmoid, relu, sigmoid};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::frames::HandBox;
use crate::train::export::{ExportError, Ir, IrBuilder, Node, fold, fold_cb, fold_upsample};
use crate::train::model::{Block, ConvBn, Upsample};
use egograsp::detector::{DET_CHANNELS, Letterbox};

/// The detector's shape, saved beside its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetConfig {
    pub name: String,
    pub input_w: usize,
    pub input_h: usize,
    /// Channels at strides 2, 4, 8 and 16.
    pub channels: [usize; 4],
}

impl DetConfig {
    /// The shipped detector: 160x128 input (a 4:3 frame at 160x120, letterboxed), a 20x16 grid.
    pub fn small() -> Self {
        DetConfig { name: "det-s".into(), input_w: 160, input_h: 128, channels: [16, 32, 48, 96] }
    }

    /// The same network on a 160x120 input: a 4:3 frame fills it, so no letterbox rows are
    /// computed (6 % fewer multiply-accumulates), and the upsampled stride-16 map (16 rows)
    /// is cropped to the stride-8 grid's 15.
    pub fn small_120() -> Self {
        DetConfig { name: "det-s120".into(), input_w: 160, input_h: 120, channels: [16, 32, 48, 96] }
    }

    /// The same network on a 192x144 input (a 4:3 frame, as MediaPipe's palm detector's
    /// 192-pixel side): hands 1.2x larger in cells, 1.44x the multiply-accumulates.
    pub fn small_144() -> Self {
        DetConfig { name: "det-s144".into(), input_w: 192, input_h: 144, channels: [16, 32, 48, 96] }
    }

    /// For tests: the same graph at a quarter of the width on a 64x48 input.
    pub fn tiny() -> Self {
        DetConfig { name: "det-tiny".into(), input_w: 64, input_h: 48, channels: [8, 8, 12, 16] }
    }

    pub fn named(name: &str) -> Option<Self> {
        match name {
            "det-s" => Some(Self::small()),
            "det-s120" => Some(Self::small_120()),
            "det-s144" => Some(Self::small_144()),
            "det-tiny" => Some(Self::tiny()),
            _ => None,
        }
    }

    pub const STRIDE: usize = 8;

    pub fn grid(&self) -> (usize, usize) {
        (self.input_w / Self::STRIDE, self.input_h / Self::STRIDE)
    }

    /// `(width, height)` of the upsampled stride-16 map: each stride-2 convolution (3x3, pad
    /// 1) rounds up, so it can be a row or column larger than the grid.
    pub fn upsampled(&self) -> (usize, usize) {
        let down = |n: usize, times: u32| (0..times).fold(n, |m, _| m.div_ceil(2));
        (2 * down(self.input_w, 4), 2 * down(self.input_h, 4))
    }

    /// The crop of the upsampled map to the grid, `[height, width]`, where they differ.
    pub fn crop(&self) -> Option<[usize; 2]> {
        let (gw, gh) = self.grid();
        (self.upsampled() != (gw, gh)).then_some([gh, gw])
    }

    /// Multiply-accumulates of one pass.
    pub fn macs(&self) -> u64 {
        let [c2, c4, c8, c16] = self.channels;
        let px = |s: usize| ((self.input_w / s) * (self.input_h / s)) as u64;
        let conv = |s: usize, cin: usize, cout: usize, k: usize| px(s) * (cin * cout * k * k) as u64;
        conv(2, 3, c2, 3)
            + conv(4, c2, c4, 3)
            + conv(8, c4, c8, 3)
            + conv(8, c8, c8, 3)
            + conv(8, c4, c8, 1)
            + 2 * conv(8, c8, c8, 3)
            + conv(16, c8, c16, 3)
            + conv(16, c16, c16, 3)
            + conv(16, c8, c16, 1)
            + 2 * conv(16, c16, c16, 3)
            + 4 * conv(16, c16, c8, 2)
            + conv(8, c8, c8, 3)
            + conv(8, c8, DET_CHANNELS, 1)
    }
}

/// The detector network.
#[derive(Module, Debug)]
pub struct DetNet {
    pub c1: ConvBn,
    pub c2: ConvBn,
    pub s8: Vec<Block>,
    pub s16: Vec<Block>,
    pub up: Upsample,
    pub fuse: ConvBn,
    pub head: Conv2d,
}

/// The heatmaps' starting bias: a prior of 1 % per cell, so the loss starts near its mean.
const PRIOR_LOGIT: f32 = -4.6;

impl DetNet {
    pub fn new(cfg: &DetConfig, device: &Device) -> Self {
        let [c2, c4, c8, c16] = cfg.channels;
        let p1 = PaddingConfig2d::Explicit(1, 1, 1, 1);
        let mut head = Conv2dConfig::new([c8, DET_CHANNELS], [1, 1]).init(device);
        let bias: Vec<f32> = (0..DET_CHANNELS).map(|c| if c < 2 { PRIOR_LOGIT } else { 0.0 }).collect();
        head.bias = Some(Param::from_tensor(Tensor::<1>::from_data(TensorData::new(bias, [DET_CHANNELS]), device)));
        DetNet {
            c1: ConvBn::new(3, c2, 3, 2, p1.clone(), device),
            c2: ConvBn::new(c2, c4, 3, 2, p1.clone(), device),
            s8: vec![Block::new(c4, c8, 2, device), Block::new(c8, c8, 1, device)],
            s16: vec![Block::new(c8, c16, 2, device), Block::new(c16, c16, 1, device)],
            up: Upsample::new(c16, c8, device),
            fuse: ConvBn::new(c8, c8, 3, 1, p1, device),
            head,
        }
    }

    /// `x`: [N, 3, H, W] normalised images → [N, 6, H/8, W/8].
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = relu(self.c2.forward(relu(self.c1.forward(x))));
        let mut s8 = y;
        for b in &self.s8 {
            s8 = b.forward(s8);
        }
        let mut s16 = s8.clone();
        for b in &self.s16 {
            s16 = b.forward(s16);
        }
        let m = relu(crop_to(self.up.forward(s16), &s8) + s8);
        self.head.forward(relu(self.fuse.forward(m)))
    }

    /// The export IR: the same graph as nodes with batch norm folded.
    pub fn ir(&self, cfg: &DetConfig) -> Result<Ir, ExportError> {
        let mut ir = IrBuilder::new();
        let t1 = ir.fresh();
        ir.nodes.push(Node::Conv { x: 0, conv: fold_cb("c1", &self.c1)?, relu: true, out: t1 });
        let y = ir.fresh();
        ir.nodes.push(Node::Conv { x: t1, conv: fold_cb("c2", &self.c2)?, relu: true, out: y });
        let s8 = ir.push_blocks(&self.s8, "s8", y)?;
        let s16 = ir.push_blocks(&self.s16, "s16", s8)?;
        // The upsampling's ReLU is in its phases; the sum then has one of its own.
        let u = ir.fresh();
        ir.nodes.push(Node::Upsample { x: s16, phases: fold_upsample("up", &self.up)?, crop: cfg.crop(), out: u });
        let m = ir.fresh();
        ir.nodes.push(Node::AddRelu { a: u, b: s8, out: m });
        let f = ir.fresh();
        ir.nodes.push(Node::Conv { x: m, conv: fold_cb("fuse", &self.fuse)?, relu: true, out: f });
        let head = ir.fresh();
        ir.nodes.push(Node::Conv { x: f, conv: fold("head", &self.head, None)?, relu: false, out: head });
        let (gw, gh) = cfg.grid();
        Ok(Ir {
            tensors: ir.tensors(),
            nodes: ir.nodes,
            heatmaps: head,
            input_hw: [cfg.input_h, cfg.input_w],
            head_name: "detections",
            head_shape: vec![1, DET_CHANNELS, gh, gw],
        })
    }
}

/// `x` cut to `like`'s height and width from the top left (the upsampled map's extra row or
/// column lies past the frame's end).
pub fn crop_to(x: Tensor<4>, like: &Tensor<4>) -> Tensor<4> {
    let [n, c, h, w] = x.dims();
    let [_, _, lh, lw] = like.dims();
    if (h, w) == (lh, lw) { x } else { x.slice([0..n, 0..c, 0..lh.min(h), 0..lw.min(w)]) }
}

/// Training targets of one image on the `grid_w x grid_h` grid, channel-first.
#[derive(Debug, Clone, Default)]
pub struct Targets {
    /// [2, H, W] Gaussian at each centre, 1 on the centre cell.
    pub heat: Vec<f32>,
    /// [2, H, W] 1 on centre cells.
    pub pos: Vec<f32>,
    /// [2, H, W] weight of the negative term: (1 - heat)^4, 0 on ignored boxes.
    pub neg: Vec<f32>,
    /// [4, H, W] log size and offset at centre cells.
    pub reg: Vec<f32>,
    /// [4, H, W] 1 on centre cells.
    pub reg_mask: Vec<f32>,
    pub positives: usize,
}

/// The centre cell of a box (input pixels, edges), its offset and log size.
fn encode(b: &HandBox, lb: &Letterbox, stride: f32) -> ([f32; 2], [f32; 2]) {
    let [cx, cy] = b.centre();
    let [xi, yi] = lb.to_input(cx, cy);
    let [w, h] = b.size();
    ([xi / stride, yi / stride], [(w * lb.scale / stride).max(0.25).ln(), (h * lb.scale / stride).max(0.25).ln()])
}

/// Weight of the regression on a cell off the centre, times the centre map's Gaussian there.
pub const OFF_CENTRE_REG_WEIGHT: f32 = 0.5;

/// Targets for `boxes` (frame pixels) seen through `lb` on a grid of `stride`. Size and offset
/// are asked of the centre cell (weight 1) and, with `reg_radius` r > 0, of every cell within r
/// cells of it (weight `OFF_CENTRE_REG_WEIGHT` x the Gaussian; the offset then from that
/// cell), so that a peak found a cell off still decodes the hand's box; where two hands claim
/// a cell, the heavier weight wins.
pub fn targets(
    boxes: &[HandBox],
    lb: &Letterbox,
    grid_w: usize,
    grid_h: usize,
    stride: f32,
    reg_radius: usize,
) -> Targets {
    let plane = grid_w * grid_h;
    let mut t = Targets {
        heat: vec![0.0; 2 * plane],
        pos: vec![0.0; 2 * plane],
        neg: vec![0.0; 2 * plane],
        reg: vec![0.0; 4 * plane],
        reg_mask: vec![0.0; 4 * plane],
        positives: 0,
    };
    let mut ignore = vec![false; plane];
    for b in boxes {
        let (c, ls) = encode(b, lb, stride);
        let (gx, gy) = (c[0].floor(), c[1].floor());
        if gx < 0.0 || gy < 0.0 || gx >= grid_w as f32 || gy >= grid_h as f32 || b.ignore {
            // Not asked for, not punished: the cells under the box.
            let [x0, y0] = lb.to_input(b.x0, b.y0);
            let [x1, y1] = lb.to_input(b.x1, b.y1);
            for yy in ((y0 / stride).floor().max(0.0) as usize)..((y1 / stride).ceil().max(0.0) as usize).min(grid_h) {
                for xx in
                    ((x0 / stride).floor().max(0.0) as usize)..((x1 / stride).ceil().max(0.0) as usize).min(grid_w)
                {
                    ignore[yy * grid_w + xx] = true;
                }
            }
            continue;
        }
        let side = usize::from(!b.left);
        let (ix, iy) = (gx as usize, gy as usize);
        let sigma = ((ls[0].exp() * ls[1].exp()).sqrt() / 6.0).max(0.5);
        for yy in 0..grid_h {
            for xx in 0..grid_w {
                let d2 = (xx as f32 - gx).powi(2) + (yy as f32 - gy).powi(2);
                let g = (-d2 / (2.0 * sigma * sigma)).exp();
                let k = side * plane + yy * grid_w + xx;
                t.heat[k] = t.heat[k].max(g);
            }
        }
        let cell = iy * grid_w + ix;
        t.pos[side * plane + cell] = 1.0;
        t.heat[side * plane + cell] = 1.0;
        let r = reg_radius as isize;
        for dy in -r..=r {
            for dx in -r..=r {
                let (x, y) = (ix as isize + dx, iy as isize + dy);
                if x < 0 || y < 0 || x >= grid_w as isize || y >= grid_h as isize {
                    continue;
                }
                let (x, y) = (x as usize, y as usize);
                let at = y * grid_w + x;
                let weight = if dx == 0 && dy == 0 {
                    1.0
                } else {
                    let d2 = (dx * dx + dy * dy) as f32;
                    OFF_CENTRE_REG_WEIGHT * (-d2 / (2.0 * sigma * sigma)).exp()
                };
                if weight <= t.reg_mask[at] || (weight < 1.0 && ignore[at]) {
                    continue;
                }
                let vals = [ls[0], ls[1], c[0] - x as f32 - 0.5, c[1] - y as f32 - 0.5];
                for (ch, v) in vals.iter().enumerate() {
                    t.reg[ch * plane + at] = *v;
                    t.reg_mask[ch * plane + at] = weight;
                }
            }
        }
        t.positives += 1;
    }
    for k in 0..2 * plane {
        t.neg[k] = if t.pos[k] > 0.0 || ignore[k % plane] { 0.0 } else { (1.0 - t.heat[k]).powi(4) };
    }
    t
}

/// A batch: images and their targets, flat.
#[derive(Debug, Clone, Default)]
pub struct DetBatch {
    pub n: usize,
    pub images: Vec<f32>,
    pub heat_pos: Vec<f32>,
    pub heat_neg: Vec<f32>,
    pub reg: Vec<f32>,
    pub reg_mask: Vec<f32>,
    pub positives: usize,
}

impl DetBatch {
    pub fn push(&mut self, image: &[f32], t: &Targets) {
        self.n += 1;
        self.images.extend_from_slice(image);
        self.heat_pos.extend_from_slice(&t.pos);
        self.heat_neg.extend_from_slice(&t.neg);
        self.reg.extend_from_slice(&t.reg);
        self.reg_mask.extend_from_slice(&t.reg_mask);
        self.positives += t.positives;
    }
}

/// `1 - GIoU` of the boxes that `reg` decodes against those of `reg_t` (both `[n, 4, H, W]`:
/// ln width, ln height, centre offset x and y, in cells), each cell weighted by `mask`
/// (`[n, 1, H, W]`), summed. Unlike L1 on the offset, it weighs a centre error against the
/// box's size, so a small hand's box pays for a cell's quarter more than a large one's.
pub fn giou_loss(reg: Tensor<4>, reg_t: Tensor<4>, mask: Tensor<4>) -> Tensor<1> {
    let ch = |t: &Tensor<4>, c: usize| t.clone().narrow(1, c, 1);
    // The decoder's clamp (`egograsp::detector::decode`) keeps exp finite here too.
    let (pw, ph) = (ch(&reg, 0).clamp(-4.0, 6.0).exp(), ch(&reg, 1).clamp(-4.0, 6.0).exp());
    let (tw, th) = (ch(&reg_t, 0).clamp(-4.0, 6.0).exp(), ch(&reg_t, 1).clamp(-4.0, 6.0).exp());
    let dx = ch(&reg, 2) - ch(&reg_t, 2);
    let dy = ch(&reg, 3) - ch(&reg_t, 3);
    // The target box centred on 0, the prediction on (dx, dy).
    let (p_x0, p_x1) = (dx.clone() - pw.clone().div_scalar(2.0), dx + pw.clone().div_scalar(2.0));
    let (p_y0, p_y1) = (dy.clone() - ph.clone().div_scalar(2.0), dy + ph.clone().div_scalar(2.0));
    let (t_x0, t_x1) = (tw.clone().div_scalar(-2.0), tw.clone().div_scalar(2.0));
    let (t_y0, t_y1) = (th.clone().div_scalar(-2.0), th.clone().div_scalar(2.0));
    let iw = (p_x1.clone().min_pair(t_x1.clone()) - p_x0.clone().max_pair(t_x0.clone())).clamp_min(0.0);
    let ih = (p_y1.clone().min_pair(t_y1.clone()) - p_y0.clone().max_pair(t_y0.clone())).clamp_min(0.0);
    let inter = iw * ih;
    let union = pw * ph + tw * th - inter.clone();
    let cw = p_x1.max_pair(t_x1) - p_x0.min_pair(t_x0);
    let chh = p_y1.max_pair(t_y1) - p_y0.min_pair(t_y0);
    let hull = cw * chh;
    let giou = inter / union.clone() - (hull.clone() - union) / hull;
    (giou.neg().add_scalar(1.0) * mask).sum()
}

/// Focal loss on the centre maps (CenterNet's α = 2, β = 4) plus L1 on size and offset at the
/// centres, both over the number of hands; returns (total, heat, regression).
pub fn loss(net: &DetNet, cfg: &DetConfig, b: &DetBatch, device: &Device) -> (Tensor<1>, f32, f32) {
    loss_with(net, cfg, b, device, 1.0, 0.0)
}

/// `loss` with `giou_weight` x `giou_loss` (over the number of hands) added to the regression,
/// and the regression (the returned figure too) weighted `reg_weight` x against the heat.
pub fn loss_with(
    net: &DetNet,
    cfg: &DetConfig,
    b: &DetBatch,
    device: &Device,
    reg_weight: f32,
    giou_weight: f32,
) -> (Tensor<1>, f32, f32) {
    let n = b.n;
    let (gw, gh) = cfg.grid();
    let x = Tensor::<4>::from_data(TensorData::new(b.images.clone(), [n, 3, cfg.input_h, cfg.input_w]), device);
    let out = net.forward(x);
    let heat = out.clone().narrow(1, 0, 2);
    let reg = out.narrow(1, 2, 4);
    let pos = Tensor::<4>::from_data(TensorData::new(b.heat_pos.clone(), [n, 2, gh, gw]), device);
    let neg = Tensor::<4>::from_data(TensorData::new(b.heat_neg.clone(), [n, 2, gh, gw]), device);
    let reg_t = Tensor::<4>::from_data(TensorData::new(b.reg.clone(), [n, 4, gh, gw]), device);
    let reg_m = Tensor::<4>::from_data(TensorData::new(b.reg_mask.clone(), [n, 4, gh, gw]), device);
    let p = sigmoid(heat.clone());
    let q = p.clone().neg().add_scalar(1.0);
    let pos_term = pos * q.clone() * q * log_sigmoid(heat.clone());
    let neg_term = neg * p.clone() * p * log_sigmoid(heat.neg());
    let norm = b.positives.max(1) as f32;
    let heat_loss = (pos_term + neg_term).sum().neg().div_scalar(norm);
    let mut reg_loss = ((reg.clone() - reg_t.clone()).abs() * reg_m.clone()).sum().div_scalar(norm);
    if giou_weight > 0.0 {
        reg_loss = reg_loss + giou_loss(reg, reg_t, reg_m.narrow(1, 0, 1)).mul_scalar(giou_weight / norm);
    }
    let reg_loss = reg_loss.mul_scalar(reg_weight);
    let scalar = |t: &Tensor<1>| t.clone().into_data().try_to_vec::<f32>().ok().and_then(|v| v.first().copied());
    let (h, r) = (scalar(&heat_loss).unwrap_or(f32::NAN), scalar(&reg_loss).unwrap_or(f32::NAN));
    (heat_loss + reg_loss, h, r)
}

/// The network's raw output for normalised images (inference mode), flat `[n, 6, H, W]`.
pub fn predict(net: &DetNet, cfg: &DetConfig, images: &[f32], n: usize, device: &Device) -> Vec<f32> {
    let x = Tensor::<4>::from_data(TensorData::new(images.to_vec(), [n, 3, cfg.input_h, cfg.input_w]), device);
    net.forward(x).into_data().try_to_vec::<f32>().unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_put_the_hand_on_its_side_cell_and_ignore_what_is_cut_off() {
        let lb = Letterbox::fit(320, 240, 160, 128);
        let right =
            HandBox { x0: 100.0, y0: 60.0, x1: 164.0, y1: 124.0, left: false, ignore: false, hidden_joints: None };
        let t = targets(&[right], &lb, 20, 16, 8.0, 0);
        let plane = 20 * 16;
        // Centre (132, 92) → input (66.25, 50.25) → cell (8, 6).
        let cell = 6 * 20 + 8;
        assert_eq!(t.pos[plane + cell], 1.0);
        assert_eq!(t.pos.iter().sum::<f32>(), 1.0);
        assert_eq!(t.heat[plane + cell], 1.0);
        assert_eq!(t.neg[plane + cell], 0.0);
        // Box 64 frame px = 32 input px = 4 cells.
        assert!((t.reg[cell] - 4f32.ln()).abs() < 1e-5);
        assert!((t.reg[2 * plane + cell] - (66.25 / 8.0 - 8.5)).abs() < 1e-5);
        // The left map stays negative everywhere.
        assert!(t.heat[..plane].iter().all(|&v| v == 0.0));
        let cut = HandBox { ignore: true, ..right };
        let t = targets(&[cut], &lb, 20, 16, 8.0, 0);
        assert_eq!(t.positives, 0);
        assert_eq!(t.neg[plane + cell], 0.0);
        assert_eq!(t.neg[0], 1.0);
    }

    #[test]
    fn a_regression_radius_asks_the_neighbours_for_the_same_box_from_where_they_are() {
        let lb = Letterbox::fit(320, 240, 160, 128);
        let right =
            HandBox { x0: 100.0, y0: 60.0, x1: 164.0, y1: 124.0, left: false, ignore: false, hidden_joints: None };
        let (centre, plane) = (6 * 20 + 8, 20 * 16);
        let one = targets(&[right], &lb, 20, 16, 8.0, 0);
        let t = targets(&[right], &lb, 20, 16, 8.0, 1);
        // The centre maps and the centre cell's regression are those of radius 0.
        assert_eq!((t.heat.clone(), t.pos.clone(), t.neg.clone(), t.positives), (one.heat, one.pos, one.neg, 1));
        for ch in 0..4 {
            assert_eq!(t.reg[ch * plane + centre], one.reg[ch * plane + centre]);
            assert_eq!(t.reg_mask[ch * plane + centre], 1.0);
        }
        // 9 cells carry the box; the one to the right sees the centre 1 cell further left.
        assert_eq!(t.reg_mask[..plane].iter().filter(|&&m| m > 0.0).count(), 9);
        let right_of = centre + 1;
        assert!((t.reg[2 * plane + right_of] - (t.reg[2 * plane + centre] - 1.0)).abs() < 1e-6);
        assert_eq!(t.reg[3 * plane + right_of], t.reg[3 * plane + centre]);
        assert_eq!(t.reg[right_of], t.reg[centre]);
        // Weight: half the Gaussian, sigma = sqrt(4 x 4) / 6 cells.
        let sigma: f32 = 4.0 / 6.0;
        let want = OFF_CENTRE_REG_WEIGHT * (-1.0 / (2.0 * sigma * sigma)).exp();
        assert!((t.reg_mask[right_of] - want).abs() < 1e-6, "{}", t.reg_mask[right_of]);
        let diagonal = centre + 20 + 1;
        assert!(t.reg_mask[diagonal] < t.reg_mask[right_of] && t.reg_mask[diagonal] > 0.0);
        // A hand in the corner keeps its neighbours inside the grid.
        // Centre (10, 2) → input (5, 5) → cell (0, 0): 3 x 3 of radius 2's 5 x 5 are inside.
        let corner = HandBox { x0: 0.0, y0: 0.0, x1: 20.0, y1: 4.0, left: true, ignore: false, hidden_joints: None };
        let t = targets(&[corner], &lb, 20, 16, 8.0, 2);
        assert_eq!(t.reg_mask[..plane].iter().filter(|&&m| m > 0.0).count(), 9);
        assert_eq!(t.reg_mask[0], 1.0);
    }

    #[test]
    fn giou_is_zero_on_the_box_itself_and_grows_with_the_miss() {
        let device = Device::flex();
        let t4 = |v: [f32; 4]| Tensor::<4>::from_data(TensorData::new(v.to_vec(), [1, 4, 1, 1]), &device);
        let one = || Tensor::<4>::from_data(TensorData::new(vec![1.0f32], [1, 1, 1, 1]), &device);
        let value = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap()[0];
        let target = [4f32.ln(), 4f32.ln(), 0.2, -0.1];
        assert!(value(giou_loss(t4(target), t4(target), one())).abs() < 1e-5);
        // A 2x2 box at the 4x4 target's centre: IoU 1/4, the hull is the target: 1 - 1/4.
        let small = [2f32.ln(), 2f32.ln(), 0.2, -0.1];
        assert!((value(giou_loss(t4(small), t4(target), one())) - 0.75).abs() < 1e-5);
        // The same box moved 4 cells right, touching the target's edge: IoU 0, hull 6x4 = 24,
        // union 20: 1 - (0 - 4/24).
        let far = [2f32.ln(), 2f32.ln(), 4.2 - 1.0, -0.1];
        assert!((value(giou_loss(t4(far), t4(target), one())) - (1.0 + 4.0 / 24.0)).abs() < 1e-5);
        // A cell of weight 0 counts nothing.
        let zero = Tensor::<4>::from_data(TensorData::new(vec![0.0f32], [1, 1, 1, 1]), &device);
        assert_eq!(value(giou_loss(t4(far), t4(target), zero)), 0.0);
    }

    #[test]
    fn the_reg_weight_scales_the_box_term_and_leaves_the_centre_maps_alone() {
        let cfg = DetConfig::tiny();
        let device = Device::flex();
        device.seed(3);
        let net = DetNet::new(&cfg, &device);
        let (gw, gh) = cfg.grid();
        let lb = Letterbox::fit(cfg.input_w, cfg.input_h, cfg.input_w, cfg.input_h);
        let b = HandBox { x0: 10.0, y0: 8.0, x1: 30.0, y1: 30.0, left: true, ignore: false, hidden_joints: None };
        let mut batch = DetBatch::default();
        batch.push(&vec![0.3f32; 3 * cfg.input_w * cfg.input_h], &targets(&[b], &lb, gw, gh, 8.0, 0));
        let (_, heat1, reg1) = loss_with(&net, &cfg, &batch, &device, 1.0, 0.5);
        let (total3, heat3, reg3) = loss_with(&net, &cfg, &batch, &device, 3.0, 0.5);
        assert!(reg1 > 0.01, "an untrained net misses the box: {reg1}");
        assert_eq!(heat1, heat3);
        assert!((reg3 - 3.0 * reg1).abs() < 1e-4 * reg1.max(1.0), "{reg1} x 3 → {reg3}");
        let total = total3.into_data().try_to_vec::<f32>().unwrap()[0];
        assert!((total - heat3 - reg3).abs() < 1e-4 * total.max(1.0), "{total} = {heat3} + {reg3}");
        // `loss` is weight 1 without the GIoU term.
        let (_, heat0, reg0) = loss(&net, &cfg, &batch, &device);
        let (_, _, plain) = loss_with(&net, &cfg, &batch, &device, 1.0, 0.0);
        assert_eq!((heat0, reg0), (heat1, plain));
    }

    #[test]
    fn the_tiny_detector_has_the_contract_shape_and_learns_a_box() {
        use burn::optim::{AdamWConfig, GradientsParams};
        let cfg = DetConfig::tiny();
        let device = Device::flex().autodiff();
        device.seed(1);
        let mut net = DetNet::new(&cfg, &device);
        let (gw, gh) = cfg.grid();
        let lb = Letterbox::fit(cfg.input_w, cfg.input_h, cfg.input_w, cfg.input_h);
        // A bright square on a dark field, as a right hand.
        let mut img = vec![-1.0f32; 3 * cfg.input_w * cfg.input_h];
        for c in 0..3 {
            for y in 16..32 {
                for x in 24..40 {
                    img[c * cfg.input_w * cfg.input_h + y * cfg.input_w + x] = 1.0;
                }
            }
        }
        let b = HandBox { x0: 23.5, y0: 15.5, x1: 39.5, y1: 31.5, left: false, ignore: false, hidden_joints: None };
        let mut batch = DetBatch::default();
        batch.push(&img, &targets(&[b], &lb, gw, gh, 8.0, 0));
        let mut optim = AdamWConfig::new().init();
        let first = loss(&net, &cfg, &batch, &device).1;
        for _ in 0..60 {
            // With the GIoU term, so that its gradients are known to be finite and to help.
            let (total, _, _) = loss_with(&net, &cfg, &batch, &device, 1.0, 1.0);
            let grads = GradientsParams::from_grads(total.backward(), &net);
            net = optim.step(3e-3, net, grads);
        }
        let last = loss(&net, &cfg, &batch, &device).1;
        assert!(last < 0.3 * first, "focal loss {first} → {last}");
        let out = predict(&net.valid(), &cfg, &img, 1, &Device::flex());
        assert_eq!(out.len(), DET_CHANNELS * gw * gh);
        let mut dets = heapless::Vec::new();
        egograsp::detector::decode(&out, gw, gh, 8.0, &lb, 0.3, &mut dets);
        assert!(!dets.is_empty() && !dets[0].left, "{dets:?}");
        assert!(dets[0].iou(&b.as_detection()) > 0.3, "{dets:?}");
    }
}
