//! The full-frame hand detector: the frame letterboxed and area-averaged into the model's
//! small input, and a CenterNet-style decode of its output (a centre heatmap per hand side,
//! box size, sub-cell offset) into at most `MAX_DETECTIONS` boxes with handedness.
//!
//! The output contract (`[1, 6, H, W]`, role `detections`, stride = input width / W):
//! channel 0 and 1 are the centre logits of left and right hands, 2 and 3 are
//! ln(box width / stride) and ln(box height / stride) in input pixels, 4 and 5 the centre's
//! offset from the cell centre in cells. The box is the bounding box of the hand's 21 joints.
//! The host's training and evaluation use this very decode.

use tract_onnx::prelude::*;

use crate::contract::{ModelKind, OutputRole};
use crate::model::{LoadedModel, ModelError};
use crate::preprocess::{Normalisation, RgbView};

/// Output channels of a detector.
pub const DET_CHANNELS: usize = 6;
/// Boxes kept per frame (the strongest).
pub const MAX_DETECTIONS: usize = 4;
/// Two peaks of different sides closer than this IoU are one hand: the weaker side is dropped.
pub const SAME_HAND_IOU: f32 = 0.3;

/// One detected hand, in frame pixels (pixel-centre convention).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Detection {
    pub cx: f32,
    pub cy: f32,
    pub w: f32,
    pub h: f32,
    /// Sigmoid of the centre logit.
    pub score: f32,
    pub left: bool,
}

impl Detection {
    pub fn iou(&self, o: &Detection) -> f32 {
        let ix =
            ((self.cx + 0.5 * self.w).min(o.cx + 0.5 * o.w) - (self.cx - 0.5 * self.w).max(o.cx - 0.5 * o.w)).max(0.0);
        let iy =
            ((self.cy + 0.5 * self.h).min(o.cy + 0.5 * o.h) - (self.cy - 0.5 * self.h).max(o.cy - 0.5 * o.h)).max(0.0);
        let inter = ix * iy;
        let union = self.w * self.h + o.w * o.h - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }
}

/// Where the frame sits in the detector's input: uniformly scaled to fit, centred, the rest
/// padded with the normalised mean (zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Input pixels per frame pixel.
    pub scale: f32,
    /// Input position (pixel edges) of the frame's top-left corner.
    pub offset: [f32; 2],
}

impl Letterbox {
    pub fn fit(frame_w: usize, frame_h: usize, input_w: usize, input_h: usize) -> Letterbox {
        let scale = (input_w as f32 / frame_w.max(1) as f32).min(input_h as f32 / frame_h.max(1) as f32);
        let offset = [0.5 * (input_w as f32 - scale * frame_w as f32), 0.5 * (input_h as f32 - scale * frame_h as f32)];
        Letterbox { scale, offset }
    }

    /// An input position (pixel edges) → frame pixel-centre coordinates.
    pub fn to_frame(&self, x_in: f32, y_in: f32) -> [f32; 2] {
        [(x_in - self.offset[0]) / self.scale - 0.5, (y_in - self.offset[1]) / self.scale - 0.5]
    }

    /// A frame pixel-centre position → input position (pixel edges).
    pub fn to_input(&self, x: f32, y: f32) -> [f32; 2] {
        [(x + 0.5) * self.scale + self.offset[0], (y + 0.5) * self.scale + self.offset[1]]
    }
}

/// Buffers `fill_input_with` reuses from frame to frame: one frame row of per-channel sums
/// (16-bit while a footprint has at most 257 rows, so that 255 x rows fits) and the frame
/// columns each input column covers, with the reciprocal of their count.
#[derive(Debug, Clone, Default)]
pub struct FillScratch {
    sums16: Vec<u16>,
    sums32: Vec<u32>,
    columns: Vec<(usize, usize, f32)>,
}

/// Fills the planar `3 x input_h x input_w` input with the letterboxed frame: each input pixel
/// the mean of the frame pixels whose centres fall in its footprint (a box filter, which is
/// what rendering at a higher resolution and averaging gives the training images).
pub fn fill_input(
    frame: RgbView<'_>,
    lb: &Letterbox,
    input_w: usize,
    input_h: usize,
    norm: &Normalisation,
    out: &mut [f32],
) {
    fill_input_with(frame, lb, input_w, input_h, norm, out, &mut FillScratch::default());
}

/// One input row's three channel rows.
struct RowOut<'a> {
    r: &'a mut [f32],
    g: &'a mut [f32],
    b: &'a mut [f32],
}

/// How an input row turns its row of sums into values: `gain` (the normalisation's scale over
/// the footprint's row count) and the normalisation's offset.
#[derive(Clone, Copy)]
struct RowScale {
    gain: [f32; 3],
    offset: [f32; 3],
}

/// The columns `[start, end)` of the input, all `k` frame pixels wide and side by side: the
/// usual case of a whole-number scale, whose inner loop the compiler unrolls.
#[derive(Clone, Copy)]
struct UniformRun {
    start: usize,
    end: usize,
    k: usize,
}

impl UniformRun {
    fn find(columns: &[(usize, usize, f32)]) -> UniformRun {
        let Some(start) = columns.iter().position(|c| c.1 > c.0) else { return UniformRun { start: 0, end: 0, k: 0 } };
        let k = columns[start].1 - columns[start].0;
        let mut end = start + 1;
        while end < columns.len() && columns[end].0 == columns[end - 1].1 && columns[end].1 - columns[end].0 == k {
            end += 1;
        }
        UniformRun { start, end, k }
    }
}

fn uniform_columns<const K: usize, T: Copy + Into<u32>>(
    sums: &[T],
    x_first: usize,
    inv_cols: f32,
    scale: RowScale,
    out: RowOut<'_>,
) {
    let n = out.r.len();
    let gain = scale.gain.map(|g| g * inv_cols);
    let Some(src) = sums.get(x_first * 3..(x_first + n * K) * 3) else { return };
    for (((p, r), g), b) in src.chunks_exact(3 * K).zip(out.r.iter_mut()).zip(out.g.iter_mut()).zip(out.b.iter_mut()) {
        let acc = column_sum::<K, T>(p);
        *r = acc[0] as f32 * gain[0] + scale.offset[0];
        *g = acc[1] as f32 * gain[1] + scale.offset[1];
        *b = acc[2] as f32 * gain[2] + scale.offset[2];
    }
}

/// The per-channel sums of one footprint of `K` columns (`p` holds `3 * K` values).
fn column_sum<const K: usize, T: Copy + Into<u32>>(p: &[T]) -> [u32; 3] {
    let mut acc = [0u32; 3];
    if let Some(p) = p.get(..3 * K) {
        for j in 0..K {
            acc[0] += p[3 * j].into();
            acc[1] += p[3 * j + 1].into();
            acc[2] += p[3 * j + 2].into();
        }
    }
    acc
}

/// One input row from its row of sums: the uniform run through its unrolled loop where `k`
/// is one the loop is made for, every other column through the general one.
fn columns_pass<T: Copy + Into<u32>>(
    sums: &[T],
    columns: &[(usize, usize, f32)],
    run: UniformRun,
    scale: RowScale,
    out: RowOut<'_>,
) {
    let RowOut { r, g, b } = out;
    let mut done = run.end > run.start;
    if done {
        let (x0, inv) = (columns[run.start].0, columns[run.start].2);
        let span = run.start..run.end;
        let part = RowOut { r: &mut r[span.clone()], g: &mut g[span.clone()], b: &mut b[span] };
        match run.k {
            1 => uniform_columns::<1, T>(sums, x0, inv, scale, part),
            2 => uniform_columns::<2, T>(sums, x0, inv, scale, part),
            3 => uniform_columns::<3, T>(sums, x0, inv, scale, part),
            4 => uniform_columns::<4, T>(sums, x0, inv, scale, part),
            5 => uniform_columns::<5, T>(sums, x0, inv, scale, part),
            6 => uniform_columns::<6, T>(sums, x0, inv, scale, part),
            8 => uniform_columns::<8, T>(sums, x0, inv, scale, part),
            _ => done = false,
        }
    }
    for (x, &(x0, x1, inv_cols)) in columns.iter().enumerate() {
        if x1 <= x0 || (done && (run.start..run.end).contains(&x)) {
            continue;
        }
        // Footprints of mixed widths (640 frame pixels into 192: 3 or 4 each) still take a
        // loop of fixed length; the width's branch follows the columns' repeating pattern.
        let p = &sums[x0 * 3..x1 * 3];
        let acc = match x1 - x0 {
            2 => column_sum::<2, T>(p),
            3 => column_sum::<3, T>(p),
            4 => column_sum::<4, T>(p),
            5 => column_sum::<5, T>(p),
            _ => {
                let mut acc = [0u32; 3];
                for q in p.chunks_exact(3) {
                    acc[0] += q[0].into();
                    acc[1] += q[1].into();
                    acc[2] += q[2].into();
                }
                acc
            }
        };
        r[x] = acc[0] as f32 * (scale.gain[0] * inv_cols) + scale.offset[0];
        g[x] = acc[1] as f32 * (scale.gain[1] * inv_cols) + scale.offset[1];
        b[x] = acc[2] as f32 * (scale.gain[2] * inv_cols) + scale.offset[2];
    }
}

/// `fill_input` with caller-owned buffers, which grow on the first frame and are then reused:
/// the device's detector pass allocates nothing. The footprint's rows are first summed into
/// one row of per-channel sums (a loop over contiguous bytes the compiler vectorises, 16 bits
/// wide where that cannot overflow), then each input pixel adds its columns' sums and scales
/// them by the footprint's reciprocal count. Columns of one whole-number width (640 frame
/// pixels into 160) take a loop unrolled for that width. That about halved the time of session
/// 21's form (`cargo bench -p egograsp --bench fill`, docs/speed.md). The sums are exact
/// integers; the mean is within one rounding of a division by the count (exactly it where the
/// count is a power of two, as for 640x480 into 160x128 with 4x4 footprints).
pub fn fill_input_with(
    frame: RgbView<'_>,
    lb: &Letterbox,
    input_w: usize,
    input_h: usize,
    norm: &Normalisation,
    out: &mut [f32],
    scratch: &mut FillScratch,
) {
    let plane = input_w * input_h;
    let stride = frame.width * 3;
    if out.len() < 3 * plane || frame.data.len() < stride * frame.height || frame.width == 0 {
        return;
    }
    for k in 0..3 {
        out[k * plane..(k + 1) * plane].fill(0.0);
    }
    // Frame pixel range [a, b) covering input column (or row) i.
    let span = |i: usize, off: f32, n: usize| -> (usize, usize) {
        let a = ((i as f32 - off) / lb.scale).ceil().max(0.0) as usize;
        let b = ((((i + 1) as f32 - off) / lb.scale).ceil().max(0.0) as usize).min(n);
        (a.min(n), b)
    };
    scratch.columns.clear();
    scratch.columns.extend((0..input_w).map(|x| {
        let (x0, x1) = span(x, lb.offset[0], frame.width);
        (x0, x1, if x1 > x0 { 1.0 / (x1 - x0) as f32 } else { 0.0 })
    }));
    let run = UniformRun::find(&scratch.columns);
    let columns = &scratch.columns;
    let (r_plane, gb) = out.split_at_mut(plane);
    let (g_plane, b_plane) = gb.split_at_mut(plane);
    for y in 0..input_h {
        let (y0, y1) = span(y, lb.offset[1], frame.height);
        if y1 <= y0 {
            continue;
        }
        let inv_rows = 1.0 / (y1 - y0) as f32;
        let scale = RowScale { gain: norm.scale.map(|s| s * inv_rows), offset: norm.offset };
        let at = y * input_w..(y + 1) * input_w;
        let row_out = RowOut { r: &mut r_plane[at.clone()], g: &mut g_plane[at.clone()], b: &mut b_plane[at] };
        let rows = &frame.data[y0 * stride..y1 * stride];
        if y1 - y0 <= 257 {
            columns_pass(sum_rows(rows, stride, &mut scratch.sums16), columns, run, scale, row_out);
        } else {
            columns_pass(sum_rows(rows, stride, &mut scratch.sums32), columns, run, scale, row_out);
        }
    }
}

/// The per-channel sums of `rows` (each `stride` bytes), column by column, in `sums` (grown to
/// `stride` on the first frame): a loop over contiguous bytes the compiler vectorises.
fn sum_rows<'a, T: Copy + Default + From<u8> + std::ops::AddAssign>(
    rows: &[u8],
    stride: usize,
    sums: &'a mut Vec<T>,
) -> &'a [T] {
    sums.resize(stride, T::default());
    let sums = &mut sums[..stride];
    sums.fill(T::default());
    for row in rows.chunks_exact(stride) {
        for (s, &p) in sums.iter_mut().zip(row) {
            *s += T::from(p);
        }
    }
    sums
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Decodes a `[6, grid_h, grid_w]` output into the boxes scoring `min_score` or more, local
/// maxima of their side's heatmap, strongest first, one side per hand.
pub fn decode(
    out: &[f32],
    grid_w: usize,
    grid_h: usize,
    stride: f32,
    lb: &Letterbox,
    min_score: f32,
    dets: &mut heapless::Vec<Detection, MAX_DETECTIONS>,
) {
    dets.clear();
    let plane = grid_w * grid_h;
    if out.len() < DET_CHANNELS * plane || min_score.is_nan() || min_score <= 0.0 {
        return;
    }
    // Compare logits: sigmoid is monotonic.
    let min_logit = (min_score / (1.0 - min_score).max(1e-6)).ln();
    let mut found: heapless::Vec<Detection, 16> = heapless::Vec::new();
    for side in 0..2 {
        let map = &out[side * plane..(side + 1) * plane];
        for gy in 0..grid_h {
            for gx in 0..grid_w {
                let v = map[gy * grid_w + gx];
                // NaN compares false: a non-finite output is no peak.
                if v.is_nan() || v < min_logit {
                    continue;
                }
                let mut peak = true;
                for ny in gy.saturating_sub(1)..(gy + 2).min(grid_h) {
                    for nx in gx.saturating_sub(1)..(gx + 2).min(grid_w) {
                        let u = map[ny * grid_w + nx];
                        // Ties go to the first cell in scan order.
                        if u > v || (u == v && (ny, nx) < (gy, gx)) {
                            peak = false;
                        }
                    }
                }
                if !peak {
                    continue;
                }
                let at = |c: usize| out[c * plane + gy * grid_w + gx];
                let (lw, lh) = (at(2).clamp(-4.0, 6.0), at(3).clamp(-4.0, 6.0));
                let xin = (gx as f32 + 0.5 + at(4)) * stride;
                let yin = (gy as f32 + 0.5 + at(5)) * stride;
                let [cx, cy] = lb.to_frame(xin, yin);
                let d = Detection {
                    cx,
                    cy,
                    w: lw.exp() * stride / lb.scale,
                    h: lh.exp() * stride / lb.scale,
                    score: sigmoid(v),
                    left: side == 0,
                };
                if found.is_full() {
                    // Keep the strongest 16 candidates.
                    if let Some((i, weakest)) = found.iter().enumerate().min_by(|a, b| a.1.score.total_cmp(&b.1.score))
                        && weakest.score < d.score
                    {
                        found[i] = d;
                    }
                } else {
                    let _ = found.push(d);
                }
            }
        }
    }
    found.sort_unstable_by(|a, b| b.score.total_cmp(&a.score));
    for d in &found {
        if dets.iter().any(|k| k.left != d.left && k.iou(d) > SAME_HAND_IOU) {
            continue;
        }
        if dets.push(*d).is_err() {
            break;
        }
    }
}

/// A detector model with its buffers, ready to run frame after frame.
pub struct HandDetector {
    model: LoadedModel,
    name: String,
    norm: Normalisation,
    input_w: usize,
    input_h: usize,
    grid_w: usize,
    grid_h: usize,
    slot: usize,
    input: Tensor,
    scratch: FillScratch,
    /// Boxes scoring below this are not hands.
    pub min_score: f32,
}

impl std::fmt::Debug for HandDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HandDetector").field("model", &self.model).field("min_score", &self.min_score).finish()
    }
}

impl HandDetector {
    pub fn new(model: LoadedModel, min_score: f32) -> Result<Self, ModelError> {
        let card = &model.card;
        let bad = |what: &str, want: &str| model.unfit(what, want);
        if card.kind != ModelKind::Detector {
            return Err(bad("the model kind", "detector"));
        }
        let Some((iw, ih)) = card.input_size() else { return Err(bad("the input shape", "[1, 3, H, W]")) };
        let slot = model.output_index(OutputRole::Detections).ok_or_else(|| bad("the outputs", "detections"))?;
        let (gw, gh) = match card.outputs[slot].shape.as_slice() {
            [1, c, h, w] if *c == DET_CHANNELS => (*w, *h),
            _ => return Err(bad("the detections output", "[1, 6, H, W]")),
        };
        let input = model.input_buffer()?;
        Ok(HandDetector {
            norm: Normalisation::from_input(&card.input),
            input_w: iw,
            input_h: ih,
            grid_w: gw,
            grid_h: gh,
            slot,
            input,
            scratch: FillScratch::default(),
            min_score,
            name: card.name.clone(),
            model,
        })
    }

    pub fn load(path: &std::path::Path, min_score: f32) -> Result<Self, ModelError> {
        Self::new(LoadedModel::load(path)?, min_score)
    }

    pub fn card(&self) -> &crate::contract::ModelCard {
        &self.model.card
    }

    /// `(width, height)` of the model's input.
    pub fn input_size(&self) -> (usize, usize) {
        (self.input_w, self.input_h)
    }

    /// The hands in `frame`, strongest first, in `dets`.
    pub fn detect(
        &mut self,
        frame: RgbView<'_>,
        dets: &mut heapless::Vec<Detection, MAX_DETECTIONS>,
    ) -> Result<(), ModelError> {
        let name = &self.name;
        let run_err = |e: TractError| ModelError::Run { name: name.clone(), message: format!("{e:#}") };
        let lb = Letterbox::fit(frame.width, frame.height, self.input_w, self.input_h);
        {
            let mut view = self.input.try_as_plain_ram_mut().map_err(run_err)?;
            let buf = view.as_slice_mut::<f32>().map_err(run_err)?;
            fill_input_with(frame, &lb, self.input_w, self.input_h, &self.norm, buf, &mut self.scratch);
        }
        let outputs = self.model.run(self.input.clone())?;
        let out = outputs[self.slot].try_as_plain_ram().map_err(run_err)?.as_slice::<f32>().map_err(run_err)?;
        let stride = self.input_w as f32 / self.grid_w as f32;
        decode(out, self.grid_w, self.grid_h, stride, &lb, self.min_score, dets);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letterbox_round_trips_and_centres_a_4_3_frame_in_a_5_4_input() {
        let lb = Letterbox::fit(640, 480, 160, 128);
        assert!((lb.scale - 0.25).abs() < 1e-6);
        assert_eq!(lb.offset, [0.0, 4.0]);
        let [x, y] = lb.to_frame(lb.to_input(100.0, 37.0)[0], lb.to_input(100.0, 37.0)[1]);
        assert!((x - 100.0).abs() < 1e-4 && (y - 37.0).abs() < 1e-4);
        // The frame's outer pixel edges land on the input's content edges.
        assert_eq!(lb.to_input(-0.5, -0.5), [0.0, 4.0]);
        assert_eq!(lb.to_input(639.5, 479.5), [160.0, 124.0]);
    }

    #[test]
    fn fill_averages_4x4_blocks_and_pads_with_the_mean() {
        let (w, h) = (16usize, 12usize);
        let mut data = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                data[(y * w + x) * 3] = (x * 10) as u8;
                data[(y * w + x) * 3 + 1] = 200;
            }
        }
        let frame = RgbView { data: &data, width: w, height: h };
        let lb = Letterbox::fit(w, h, 4, 4);
        let norm = Normalisation { scale: [1.0; 3], offset: [0.0; 3] };
        let mut out = vec![9.0; 3 * 16];
        fill_input(frame, &lb, 4, 4, &norm, &mut out);
        // 16x12 → 4x3 content, half a row of padding above and below: rows 0 and 3 read
        // partly; input row 0 covers frame rows whose centres lie in [-2, 2): rows 0 and 1.
        assert!((out[4] - 15.0).abs() < 1e-4, "{}", out[4]); // row 1, col 0: x 0..4 → mean 15
        assert!((out[4 + 3] - 135.0).abs() < 1e-4); // col 3: x 12..16 → mean 135
        assert!((out[16 + 5] - 200.0).abs() < 1e-4);
        assert_eq!(lb.scale, 0.25);
    }

    /// The box filter as it was written first, one pixel at a time: the reference.
    fn fill_reference(frame: RgbView<'_>, lb: &Letterbox, input_w: usize, input_h: usize, out: &mut [f32]) {
        let plane = input_w * input_h;
        out.fill(0.0);
        let span = |i: usize, off: f32, n: usize| -> (usize, usize) {
            let a = ((i as f32 - off) / lb.scale).ceil().max(0.0) as usize;
            let b = ((((i + 1) as f32 - off) / lb.scale).ceil().max(0.0) as usize).min(n);
            (a.min(n), b)
        };
        for y in 0..input_h {
            let (y0, y1) = span(y, lb.offset[1], frame.height);
            for x in 0..input_w {
                let (x0, x1) = span(x, lb.offset[0], frame.width);
                if y1 <= y0 || x1 <= x0 {
                    continue;
                }
                let mut acc = [0u32; 3];
                for yy in y0..y1 {
                    for xx in x0..x1 {
                        for (k, a) in acc.iter_mut().enumerate() {
                            *a += u32::from(frame.data[(yy * frame.width + xx) * 3 + k]);
                        }
                    }
                }
                let n = ((y1 - y0) * (x1 - x0)) as f32;
                for (k, a) in acc.iter().enumerate() {
                    out[k * plane + y * input_w + x] = *a as f32 / n * 0.5 - 1.0;
                }
            }
        }
    }

    #[test]
    fn row_sums_give_the_same_values_as_the_pixel_by_pixel_filter() {
        let norm = Normalisation { scale: [0.5; 3], offset: [-1.0; 3] };
        // The board's 640x480 (into 160x128, 160x120 and the shipped 192x144, whose footprints
        // are 3 or 4 pixels: the mixed-width loop), a 16:9 frame (padding
        // above and below), a tall one (padding at the sides), sizes whose footprints are not
        // whole pixels, whole-number footprints of 2, 3 and 1 pixels (the unrolled loops), and
        // footprints of 300 rows (the 32-bit sums) and 64 columns (no unrolled loop).
        let mut scratch = FillScratch::default();
        for (w, h, iw, ih) in [
            (640, 480, 160, 128),
            (640, 480, 160, 120),
            (640, 480, 192, 144),
            (1280, 720, 160, 128),
            (300, 500, 160, 128),
            (97, 61, 23, 17),
            (320, 240, 160, 120),
            (480, 360, 160, 120),
            (160, 120, 160, 120),
            (64, 600, 4, 2),
        ] {
            let data: Vec<u8> = (0..w * h * 3).map(|i| ((i * 2654435761usize) >> 7) as u8).collect();
            let frame = RgbView { data: &data, width: w, height: h };
            let lb = Letterbox::fit(w, h, iw, ih);
            let mut fast = vec![f32::NAN; 3 * iw * ih];
            let mut want = vec![f32::NAN; 3 * iw * ih];
            fill_input_with(frame, &lb, iw, ih, &norm, &mut fast, &mut scratch);
            fill_reference(frame, &lb, iw, ih, &mut want);
            // Footprints of a power-of-two count (4x4 from 640x480, 8x8 from 1280x720, 2x2,
            // 1x1) give the division's very bits; others are within one rounding of it.
            let exact = matches!((w, h, iw), (640, 480, 160) | (1280, 720, _) | (320, 240, _) | (160, 120, _));
            for (i, (a, b)) in fast.iter().zip(&want).enumerate() {
                if exact {
                    assert_eq!(a.to_bits(), b.to_bits(), "{w}x{h} -> {iw}x{ih}, value {i}: {a} against {b}");
                } else {
                    assert!(
                        (a - b).abs() <= 2.0 * f32::EPSILON * b.abs().max(1.0),
                        "{w}x{h} -> {iw}x{ih}, value {i}: {a} against {b}"
                    );
                }
            }
        }
    }

    fn grid_with_peak(gw: usize, gh: usize, side: usize, gx: usize, gy: usize, logit: f32) -> Vec<f32> {
        let plane = gw * gh;
        let mut out = vec![-10.0f32; DET_CHANNELS * plane];
        for c in 2..DET_CHANNELS {
            out[c * plane..(c + 1) * plane].fill(0.0);
        }
        out[side * plane + gy * gw + gx] = logit;
        // 4 x 2 cells, offset a quarter cell right.
        out[2 * plane + gy * gw + gx] = 4f32.ln();
        out[3 * plane + gy * gw + gx] = 2f32.ln();
        out[4 * plane + gy * gw + gx] = 0.25;
        out
    }

    #[test]
    fn decode_places_the_box_and_names_the_side() {
        let (gw, gh) = (20, 16);
        let out = grid_with_peak(gw, gh, 1, 5, 7, 2.0);
        let lb = Letterbox::fit(640, 480, 160, 128);
        let mut dets = heapless::Vec::new();
        decode(&out, gw, gh, 8.0, &lb, 0.5, &mut dets);
        assert_eq!(dets.len(), 1);
        let d = dets[0];
        assert!(!d.left);
        assert!((d.score - sigmoid(2.0)).abs() < 1e-6);
        // Input x = (5.75) * 8 = 46 → frame 46 * 4 - 0.5; y = 7.5 * 8 = 60 → (60 - 4) * 4 - 0.5.
        assert!((d.cx - 183.5).abs() < 1e-3, "{}", d.cx);
        assert!((d.cy - 223.5).abs() < 1e-3, "{}", d.cy);
        assert!((d.w - 128.0).abs() < 1e-3 && (d.h - 64.0).abs() < 1e-3);
        // Below the threshold: nothing.
        decode(&out, gw, gh, 8.0, &lb, 0.95, &mut dets);
        assert!(dets.is_empty());
    }

    #[test]
    fn one_hand_seen_as_both_sides_keeps_the_stronger_and_two_hands_stay_two() {
        let (gw, gh) = (20, 16);
        let plane = gw * gh;
        let mut out = grid_with_peak(gw, gh, 1, 5, 7, 2.0);
        out[5 + 7 * gw] = 1.0; // the left map peaks on the same cell, weaker
        let lb = Letterbox::fit(160, 128, 160, 128);
        let mut dets = heapless::Vec::new();
        decode(&out, gw, gh, 8.0, &lb, 0.5, &mut dets);
        assert_eq!(dets.len(), 1);
        assert!(!dets[0].left);
        // A left hand elsewhere is a second detection.
        out[15 + 3 * gw] = 3.0;
        for c in 2..4 {
            out[c * plane + 15 + 3 * gw] = 4f32.ln();
        }
        decode(&out, gw, gh, 8.0, &lb, 0.5, &mut dets);
        assert_eq!(dets.len(), 2);
        assert!(dets[0].left && dets[0].score > dets[1].score);
    }

    #[test]
    fn non_finite_outputs_give_no_detection() {
        let (gw, gh) = (4, 4);
        let out = vec![f32::NAN; DET_CHANNELS * gw * gh];
        let lb = Letterbox::fit(32, 32, 32, 32);
        let mut dets = heapless::Vec::new();
        decode(&out, gw, gh, 8.0, &lb, 0.5, &mut dets);
        assert!(dets.is_empty());
    }
}
