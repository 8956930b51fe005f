//! The device's own patch copy for tract's quantised convolutions, put in place of tract's
//! `Im2col` in the optimised graph.
//!
//! Why: tract 0.23 gives every int8 convolution an eager `Im2col` that copies the patches
//! into the matrix product's packed panels through a writer that tracks its panel and lane
//! element by element (`KOutWriter` / `KOut4Writer` in tract-linalg). Our rows are 3 to 48
//! values long and the panels 8 or 16 wide, so most rows straddle panels and the copy takes
//! the per-element path: 55-60 % of each int8 graph's time on a VNNI core (docs/speed.md,
//! "Where a model's time goes"), more than the integer products it feeds. This op writes the
//! same bytes panel by panel: the input is first copied into a padded image, and each value
//! is then one load at a row offset plus a position offset, both from tables worked out once
//! per node (3-4x tract's copy: docs/speed.md, "Session 43"). The values are the same bytes
//! in the same layout, so the products, and every output, are bit for bit tract's
//! (`tests/integration/models.rs`; the layouts against tract's own packers in `tests` below).
//!
//! Only what the device's graphs use is taken over: one- or two-dimensional kernels,
//! channels-first input, 8-bit values, and tract's two activation packings (`PackedFormat`,
//! K-major, and `PackedI8K4`, four K values per lane for VNNI / SDOT kernels). Anything else
//! keeps tract's op; so does a run whose input is not the shape the table was made for.

use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::{EvalContext, EvalOp, Op, StaticName, TypedOp};
use tract_onnx::tract_core::ops::cnn::PoolSpec;
use tract_onnx::tract_core::ops::cnn::conv::Im2Col;
use tract_onnx::tract_core::ops::nn::DataFormat;
use tract_onnx::tract_core::tract_linalg::mmm::{
    EagerPackedInput, MMMInputFormat, MMMInputValue, PackedExoticFact, PackedMatrixStorage,
};
use tract_onnx::tract_core::tract_linalg::pack::{PackedFormat, PackedI8K4};

/// How the matrix product wants its activation panels laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Panels {
    /// `PackedFormat`: element (k, lane) of a panel at `k * r + lane`.
    KMajor,
    /// `PackedI8K4`: element (k, lane) at `(k / 4) * 4 r + lane * 4 + k % 4`.
    K4,
}

/// Everything one node's copy needs, worked out at install time for its fixed input shape.
///
/// Each run first copies the input into a padded image (the padding written as the zero
/// point once per pixel, not once per tap), so that every patch value is at `row + position`
/// in it: `row` depends on the patch matrix's row (channel and tap) only, `position` on the
/// output position only. Both are tables here; the copy is then one indexed load per value
/// with no bounds or padding test that depends on the tap.
#[derive(Debug, PartialEq, Eq)]
struct Gather {
    panels: Panels,
    /// Panel width (the product's n tile).
    r: usize,
    /// Bytes per panel, alignment padding included.
    panel_len: usize,
    align: usize,
    batches: usize,
    groups: usize,
    channels_per_group: usize,
    /// Input height and width (a 1-D input has height 1).
    in_hw: (usize, usize),
    /// Padding before the first row and column: where the input sits in the padded image.
    pad_before: (usize, usize),
    /// Height and width of the padded image: the rows and columns the patches reach.
    padded_hw: (usize, usize),
    /// Output positions.
    n: usize,
    /// Rows of the patch matrix: channels per group x taps.
    k: usize,
    /// Elements of the whole input, to refuse a run of another shape.
    input_len: usize,
    /// Per patch-matrix row (channel, then tap in the kernel's row-major order: tract's
    /// weight order), the offset of its output position 0 in the padded image.
    row_offsets: Vec<u32>,
    /// Per output position, its offset from position 0 in the padded image.
    position_offsets: Vec<u32>,
}

/// tract's `Im2col` with the copy done from a gather table; tract's op is kept for the
/// output facts and for any run the table does not fit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TableIm2col {
    tract_op: Im2Col,
    format: Box<dyn MMMInputFormat>,
    gather: Arc<Gather>,
}

thread_local! {
    /// The padded image, reused from run to run: it grows to the largest node's size on the
    /// first run and the steady state allocates nothing for it.
    static PADDED: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Replaces every `Im2col` of an optimised graph that [`TableIm2col`] can take over, and
/// returns how many it replaced. The graph computes the same values afterwards.
pub fn install(model: &mut TypedModel) -> TractResult<usize> {
    let mut replaced = 0;
    for id in 0..model.nodes().len() {
        let Some(op) = model.node(id).op_as::<Im2Col>().cloned() else { continue };
        let Some(&input) = model.node(id).inputs.first() else { continue };
        let input_fact = model.outlet_fact(input)?.clone();
        let output_fact = model.outlet_fact(OutletId::new(id, 0))?.clone();
        if let Some(table) = TableIm2col::new(op, &input_fact, &output_fact)? {
            model.node_mut(id).op = Box::new(table);
            replaced += 1;
        }
    }
    Ok(replaced)
}

impl TableIm2col {
    /// The table for `op` on an input of `input` and an output of `output`, or `None` where
    /// the op is not one this copy handles.
    fn new(op: Im2Col, input: &TypedFact, output: &TypedFact) -> TractResult<Option<Self>> {
        let Some(shape) = input.shape.as_concrete() else { return Ok(None) };
        if input.datum_type.size_of() != 1 {
            return Ok(None);
        }
        let Some(packed) = output.exotic_fact().and_then(|f| f.downcast_ref::<PackedExoticFact>()) else {
            return Ok(None);
        };
        let Some(gather) = Gather::new(&op.pool_spec, op.group, shape, &*packed.format, packed.k) else {
            return Ok(None);
        };
        Ok(Some(TableIm2col { tract_op: op, format: packed.format.clone(), gather: Arc::new(gather) }))
    }
}

impl Gather {
    /// The copy of a convolution (`spec`, `group`) over an input of `shape` into `format`'s
    /// panels of `k` rows, or `None` where it is not one this copy handles.
    fn new(spec: &PoolSpec, group: usize, shape: &[usize], format: &dyn MMMInputFormat, k: usize) -> Option<Self> {
        let (panels, r, panel_len, align) = if let Some(pf) = format.downcast_ref::<PackedFormat>() {
            (Panels::KMajor, pf.r, pf.single_panel_len(k), pf.alignment())
        } else if let Some(p4) = format.downcast_ref::<PackedI8K4>() {
            (Panels::K4, p4.r, p4.single_panel_len(k), p4.alignment())
        } else {
            return None;
        };
        let (batches, channels, hw): (usize, usize, &[usize]) = match spec.data_format {
            DataFormat::NCHW if shape.len() >= 3 => (shape[0], shape[1], &shape[2..]),
            DataFormat::CHW if shape.len() >= 2 => (1, shape[0], &shape[1..]),
            _ => return None,
        };
        let rank = hw.len();
        if !(1..=2).contains(&rank) || spec.kernel_shape.len() != rank || group == 0 || channels % group != 0 || r == 0
        {
            return None;
        }
        let strides = spec.strides();
        let dilations = spec.dilations();
        let padding = spec.computed_padding(hw);
        // A 1-D convolution is a 2-D one of height 1: axis 0 is then absent.
        let axis = |a: usize| {
            if rank == 2 {
                Some(a)
            } else if a == 1 {
                Some(0)
            } else {
                None
            }
        };
        let along = |a: usize, v: &[usize], default: usize| axis(a).map_or(default, |i| v[i]);
        let (in_h, in_w) = (along(0, hw, 1), along(1, hw, 1));
        let (k_h, k_w) = (along(0, &spec.kernel_shape, 1), along(1, &spec.kernel_shape, 1));
        let (s_h, s_w) = (along(0, &strides, 1), along(1, &strides, 1));
        let (d_h, d_w) = (along(0, &dilations, 1), along(1, &dilations, 1));
        let pad_at = |a: usize| axis(a).map_or(0, |i| padding[i].pad_before);
        let out_at = |a: usize| axis(a).map_or(1, |i| padding[i].convoluted);
        let (p_h, p_w) = (pad_at(0), pad_at(1));
        let (out_h, out_w) = (out_at(0), out_at(1));
        let n = out_h * out_w;
        let channels_per_group = channels / group;
        if n == 0 || k == 0 || k != channels_per_group * k_h * k_w {
            return None;
        }
        // The rows and columns the patches reach, from the first padding row on.
        let padded_h = (out_h - 1) * s_h + (k_h - 1) * d_h + 1;
        let padded_w = (out_w - 1) * s_w + (k_w - 1) * d_w + 1;
        u32::try_from(channels_per_group * padded_h * padded_w).ok()?;
        let mut row_offsets = Vec::with_capacity(k);
        for c in 0..channels_per_group {
            for ky in 0..k_h {
                for kx in 0..k_w {
                    row_offsets.push(((c * padded_h + ky * d_h) * padded_w + kx * d_w) as u32);
                }
            }
        }
        let mut position_offsets = Vec::with_capacity(n);
        for oy in 0..out_h {
            for ox in 0..out_w {
                position_offsets.push((oy * s_h * padded_w + ox * s_w) as u32);
            }
        }
        Some(Gather {
            panels,
            r,
            panel_len,
            align,
            batches,
            groups: group,
            channels_per_group,
            in_hw: (in_h, in_w),
            pad_before: (p_h, p_w),
            padded_hw: (padded_h, padded_w),
            n,
            k,
            input_len: batches * channels * in_h * in_w,
            row_offsets,
            position_offsets,
        })
    }

    /// Copies one (batch, group)'s channels into `padded` with the padding around them.
    fn pad(&self, slab: &[u8], pad: u8, padded: &mut Vec<u8>) {
        let (in_h, in_w) = self.in_hw;
        let (p_h, p_w) = self.pad_before;
        let (padded_h, padded_w) = self.padded_hw;
        padded.clear();
        padded.resize(self.channels_per_group * padded_h * padded_w, pad);
        // Input columns that land inside the padded image, and where.
        let first_x = p_w.min(padded_w);
        let width = in_w.min(padded_w - first_x);
        for (channel, image) in slab.chunks_exact(in_h * in_w).zip(padded.chunks_exact_mut(padded_h * padded_w)) {
            for (y, row) in image.chunks_exact_mut(padded_w).enumerate() {
                let Some(iy) = y.checked_sub(p_h).filter(|iy| *iy < in_h) else { continue };
                row[first_x..first_x + width].copy_from_slice(&channel[iy * in_w..][..width]);
            }
        }
    }

    /// Writes the panels of one (batch, group) from its padded image into `out` (zeroed).
    fn fill(&self, padded: &[u8], out: &mut [u8]) {
        let r = self.r;
        for (p, panel) in out.chunks_exact_mut(self.panel_len).enumerate() {
            let first = p * r;
            let positions = &self.position_offsets[first..(first + r).min(self.n)];
            match self.panels {
                Panels::KMajor => {
                    for (&row, dst) in self.row_offsets.iter().zip(panel.chunks_exact_mut(r)) {
                        let image = &padded[row as usize..];
                        for (d, &at) in dst.iter_mut().zip(positions) {
                            *d = image[at as usize];
                        }
                    }
                }
                Panels::K4 => {
                    // Four rows at a time: each lane takes four consecutive bytes.
                    let mut rows = self.row_offsets.chunks_exact(4);
                    let mut blocks = panel.chunks_exact_mut(4 * r);
                    for (four, block) in rows.by_ref().zip(blocks.by_ref()) {
                        let (a, b, c, d) = (
                            &padded[four[0] as usize..],
                            &padded[four[1] as usize..],
                            &padded[four[2] as usize..],
                            &padded[four[3] as usize..],
                        );
                        for (lane, &at) in block.chunks_exact_mut(4).zip(positions) {
                            let at = at as usize;
                            lane.copy_from_slice(&[a[at], b[at], c[at], d[at]]);
                        }
                    }
                    // The last rows of a K that is not a multiple of 4; the rest stays 0.
                    if let Some(block) = blocks.next() {
                        for (i, &row) in rows.remainder().iter().enumerate() {
                            let image = &padded[row as usize..];
                            for (lane, &at) in block.chunks_exact_mut(4).zip(positions) {
                                lane[i] = image[at as usize];
                            }
                        }
                    }
                }
            }
        }
    }
}

impl Op for TableIm2col {
    fn name(&self) -> StaticName {
        "TableIm2col".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        let g = &self.gather;
        Ok(vec![format!("k {} x n {} into {:?} panels of {}, groups {}", g.k, g.n, g.panels, g.r, g.groups)])
    }

    tract_onnx::tract_core::op_as_typed_op!();
}

impl EvalOp for TableIm2col {
    fn eval(&self, ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let g = &*self.gather;
        let Some(input) = inputs.first() else { return Err(TractError::msg("TableIm2col: no input")) };
        let dt = input.datum_type();
        if input.len() != g.input_len || dt.size_of() != 1 {
            return self.tract_op.eval(ctx, inputs);
        }
        let pad = inputs.get(1).and_then(|t| t.as_bytes().first().copied()).unwrap_or(0);
        let src = input.as_bytes();
        let panels = g.n.div_ceil(g.r);
        let slab_len = g.channels_per_group * g.in_hw.0 * g.in_hw.1;
        let mut values: TVec<Box<dyn MMMInputValue>> = TVec::with_capacity(g.batches * g.groups);
        PADDED.with_borrow_mut(|padded| -> TractResult<()> {
            for slab in src.chunks_exact(slab_len).take(g.batches * g.groups) {
                g.pad(slab, pad, padded);
                // Zeroed: the K4 layout's K padding and a partial last panel's lanes must be 0.
                let mut data = Tensor::zero_aligned_dt(dt, &[panels * g.panel_len], g.align)?;
                g.fill(padded, data.as_bytes_mut());
                values.push(Box::new(EagerPackedInput {
                    fact: PackedExoticFact { format: self.format.clone(), k: g.k, mn: g.n.to_dim() },
                    packed: Arc::new(data.into_blob()?),
                    panel_bytes: g.panel_len,
                    mn: g.n,
                }));
            }
            Ok(())
        })?;
        let output = PackedMatrixStorage::new_batched(&[g.batches, g.groups], values).into_tensor(dt);
        Ok(tvec!(output.into_tvalue()))
    }

    tract_onnx::tract_core::op_out_of_plan!();
}

impl TypedOp for TableIm2col {
    tract_onnx::tract_core::as_op!();

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        self.tract_op.output_facts(inputs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::tract_core::ops::cnn::PaddingSpec;

    /// The patch matrix written out the plain way, one (k, n) matrix per (batch, group): row
    /// `c * taps + ky * kw + kx`, column `oy * out_w + ox`, the zero point outside the input.
    fn plain_matrices(spec: &PoolSpec, group: usize, shape: &[usize], input: &[u8], pad: u8) -> Vec<Vec<u8>> {
        let hw = &shape[2..];
        let rank = hw.len();
        let two = |v: &[usize], d: usize| if rank == 2 { (v[0], v[1]) } else { (d, v[0]) };
        let (in_h, in_w) = two(hw, 1);
        let (k_h, k_w) = two(&spec.kernel_shape, 1);
        let (s_h, s_w) = two(&spec.strides(), 1);
        let (d_h, d_w) = two(&spec.dilations(), 1);
        let padding = spec.computed_padding(hw);
        let before: Vec<usize> = padding.iter().map(|p| p.pad_before).collect();
        let out: Vec<usize> = padding.iter().map(|p| p.convoluted).collect();
        let (p_h, p_w) = two(&before, 0);
        let (out_h, out_w) = two(&out, 1);
        let cpg = shape[1] / group;
        let mut matrices = Vec::new();
        for b in 0..shape[0] {
            for g in 0..group {
                let mut m = Vec::new();
                for c in 0..cpg {
                    let channel = &input[((b * shape[1]) + g * cpg + c) * in_h * in_w..][..in_h * in_w];
                    for ky in 0..k_h {
                        for kx in 0..k_w {
                            for oy in 0..out_h {
                                for ox in 0..out_w {
                                    let iy = (oy * s_h + ky * d_h) as isize - p_h as isize;
                                    let ix = (ox * s_w + kx * d_w) as isize - p_w as isize;
                                    let inside = (0..in_h as isize).contains(&iy) && (0..in_w as isize).contains(&ix);
                                    m.push(if inside { channel[iy as usize * in_w + ix as usize] } else { pad });
                                }
                            }
                        }
                    }
                }
                matrices.push(m);
            }
        }
        matrices
    }

    fn spec(
        kernel: &[usize],
        strides: &[usize],
        dilations: &[usize],
        padding: PaddingSpec,
        channels: usize,
    ) -> PoolSpec {
        PoolSpec {
            data_format: DataFormat::NCHW,
            kernel_shape: kernel.into(),
            padding,
            dilations: Some(dilations.into()),
            strides: Some(strides.into()),
            input_channels: channels,
            output_channels: 8,
        }
    }

    /// The copy writes the bytes that tract's own packers (`PackedFormat::pack_tensor`,
    /// `PackedI8K4::pack_view`) write for the plain patch matrix, in every panel and lane the
    /// product reads, and zeros in a K4 panel's padding; for kernels, strides, dilations,
    /// paddings and groups like the device's graphs' and beyond them, and panels of 4, 8 and
    /// 16 lanes in both layouts. The layouts do not depend on the CPU, so this runs
    /// everywhere, whichever layout the CPU's own int8 kernel takes.
    #[test]
    fn panels_match_tract_s_packers_for_every_geometry_and_layout() {
        let explicit = |b: &[usize], a: &[usize]| PaddingSpec::Explicit(b.into(), a.into());
        let cases: Vec<(PoolSpec, usize, Vec<usize>)> = vec![
            // 3x3, stride 1, one pixel of padding: the encoder blocks; K = 45, not a multiple of 4.
            (spec(&[3, 3], &[1, 1], &[1, 1], explicit(&[1, 1], &[1, 1]), 5), 1, vec![1, 5, 7, 9]),
            // The 7x7 stride-2 stem over 3 channels.
            (spec(&[7, 7], &[2, 2], &[1, 1], explicit(&[3, 3], &[3, 3]), 3), 1, vec![1, 3, 20, 18]),
            // 3x3 stride 2 and tract's own padding rule.
            (spec(&[3, 3], &[2, 2], &[1, 1], PaddingSpec::SameUpper, 4), 1, vec![1, 4, 10, 13]),
            // An upsampling phase: 2x2, no padding.
            (spec(&[2, 2], &[1, 1], &[1, 1], PaddingSpec::Valid, 6), 1, vec![1, 6, 5, 6]),
            // Dilation 2, uneven padding, two groups, two images.
            (spec(&[3, 2], &[1, 2], &[2, 2], explicit(&[2, 0], &[1, 3]), 4), 2, vec![2, 4, 9, 8]),
            // A 1-D convolution.
            (spec(&[3], &[2], &[1], explicit(&[1], &[2]), 3), 1, vec![1, 3, 17]),
        ];
        let mut seed = 0x2545_F491_4F6C_DD1Du64;
        for (case, (spec, group, shape)) in cases.iter().enumerate() {
            let len: usize = shape.iter().product();
            let input: Vec<u8> = (0..len)
                .map(|_| {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    (seed >> 24) as u8
                })
                .collect();
            let pad = 0x85;
            let plain = plain_matrices(spec, *group, shape, &input, pad);
            let k = shape[1] / group * spec.kernel_shape.iter().product::<usize>();
            let n = plain[0].len() / k;
            for r in [4, 8, 16] {
                let formats: [Box<dyn MMMInputFormat>; 2] =
                    [Box::new(PackedFormat::new(DatumType::I8, r, 16)), Box::new(PackedI8K4::new(r))];
                for format in formats {
                    let what = format!("case {case}, {format}");
                    let g = Gather::new(spec, *group, shape, &*format, k).expect(&what);
                    assert_eq!((g.k, g.n, g.batches * g.groups), (k, n, plain.len()), "{what}");
                    let slab_len = len / plain.len();
                    let mut padded = Vec::new();
                    for (slab, matrix) in input.chunks_exact(slab_len).zip(&plain) {
                        g.pad(slab, pad, &mut padded);
                        let mut ours = vec![0u8; n.div_ceil(r) * g.panel_len];
                        g.fill(&padded, &mut ours);
                        let plain =
                            Tensor::from_shape(&[k, n], &matrix.iter().map(|&v| v as i8).collect::<Vec<_>>()).unwrap();
                        let theirs = if let Some(pf) = format.downcast_ref::<PackedFormat>() {
                            pf.pack_tensor(&plain, 0, 1).unwrap()
                        } else {
                            format.downcast_ref::<PackedI8K4>().unwrap().pack_view(&plain.view(), 0, 1).unwrap()
                        };
                        let theirs = theirs.downcast_ref::<EagerPackedInput>().expect(&what);
                        assert_eq!(theirs.panel_bytes, g.panel_len, "{what}");
                        let theirs = theirs.packed.as_bytes();
                        assert_eq!(theirs.len(), ours.len(), "{what}");
                        for p in 0..n.div_ceil(r) {
                            let lanes = r.min(n - p * r);
                            for row in 0..k {
                                for lane in 0..r {
                                    let at = p * g.panel_len
                                        + match g.panels {
                                            Panels::KMajor => row * r + lane,
                                            Panels::K4 => (row / 4) * 4 * r + lane * 4 + row % 4,
                                        };
                                    if lane < lanes {
                                        assert_eq!(ours[at], theirs[at], "{what}: panel {p}, row {row}, lane {lane}");
                                        assert_eq!(ours[at], matrix[row * n + p * r + lane], "{what}");
                                    } else {
                                        assert_eq!(ours[at], 0, "{what}: a padding lane, panel {p}, row {row}");
                                    }
                                }
                            }
                            if g.panels == Panels::K4 {
                                // The K padding rows of a K4 panel are summed by the product.
                                for row in k..k.div_ceil(4) * 4 {
                                    for lane in 0..r {
                                        let at = p * g.panel_len + (row / 4) * 4 * r + lane * 4 + row % 4;
                                        assert_eq!(ours[at], 0, "{what}: K padding, panel {p}, row {row}");
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// What the copy does not take over it says so, and tract's op stays.
    #[test]
    fn geometries_it_does_not_handle_are_left_to_tract() {
        let s = spec(&[3, 3], &[1, 1], &[1, 1], PaddingSpec::Valid, 4);
        let k4: Box<dyn MMMInputFormat> = Box::new(PackedI8K4::new(16));
        assert!(Gather::new(&s, 1, &[1, 4, 8, 8], &*k4, 36).is_some());
        // Channels last, a K that is not the kernel's, groups that do not divide the channels.
        let hwc = PoolSpec { data_format: DataFormat::NHWC, ..s.clone() };
        assert!(Gather::new(&hwc, 1, &[1, 8, 8, 4], &*k4, 36).is_none());
        assert!(Gather::new(&s, 1, &[1, 4, 8, 8], &*k4, 35).is_none());
        assert!(Gather::new(&s, 3, &[1, 4, 8, 8], &*k4, 12).is_none());
    }
}
