//! The device's own patch copy for tract's quantised convolutions, put in place of tract's
//! `Im2col` in the optimised graph.
//!
//! Why: tract 0.23 gives every int8 convolution an eager `Im2col` that copies the patches
//! into the matrix product's packed panels through a writer that tracks its panel and lane
//! element by element (`KOutWriter` / `KOut4Writer` in tract-linalg). Our rows are 3 to 48
//! values long and the panels 8 or 16 wide, so most rows straddle panels and the copy takes
//! the per-element path: 55-60 % of each int8 graph's time on a VNNI core (docs/speed.md,
//! "Where a model's time goes"), more than the integer products it feeds. This op writes the
//! same bytes from a gather table worked out once per node (which input element, or the
//! padding, each patch value is), panel by panel, so the writes stay within one panel at a
//! time. The values are the same bytes in the same layout, so the products, and every
//! output, are bit for bit tract's (`tests/integration/models.rs`).
//!
//! Only what the device's graphs use is taken over: one- or two-dimensional kernels,
//! channels-first input, 8-bit values, and tract's two activation packings (`PackedFormat`,
//! K-major, and `PackedI8K4`, four K values per lane for VNNI / SDOT kernels). Anything else
//! keeps tract's op; so does a run whose input is not the shape the table was made for.

use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::{EvalContext, EvalOp, Op, StaticName, TypedOp};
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
        let (panels, r, panel_len, align) = if let Some(pf) = packed.format.downcast_ref::<PackedFormat>() {
            (Panels::KMajor, pf.r, pf.single_panel_len(packed.k), pf.alignment())
        } else if let Some(p4) = packed.format.downcast_ref::<PackedI8K4>() {
            (Panels::K4, p4.r, p4.single_panel_len(packed.k), p4.alignment())
        } else {
            return Ok(None);
        };
        let spec = &op.pool_spec;
        let (batches, channels, hw): (usize, usize, &[usize]) = match spec.data_format {
            DataFormat::NCHW if shape.len() >= 3 => (shape[0], shape[1], &shape[2..]),
            DataFormat::CHW if shape.len() >= 2 => (1, shape[0], &shape[1..]),
            _ => return Ok(None),
        };
        let rank = hw.len();
        if !(1..=2).contains(&rank) || spec.kernel_shape.len() != rank || op.group == 0 || channels % op.group != 0 {
            return Ok(None);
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
        let channels_per_group = channels / op.group;
        let k = channels_per_group * k_h * k_w;
        if n == 0 || k == 0 || k != packed.k {
            return Ok(None);
        }
        // The rows and columns the patches reach, from the first padding row on.
        let padded_h = (out_h - 1) * s_h + (k_h - 1) * d_h + 1;
        let padded_w = (out_w - 1) * s_w + (k_w - 1) * d_w + 1;
        let padded_len = channels_per_group * padded_h * padded_w;
        if u32::try_from(padded_len).is_err() {
            return Ok(None);
        }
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
        let gather = Gather {
            panels,
            r,
            panel_len,
            align,
            batches,
            groups: op.group,
            channels_per_group,
            in_hw: (in_h, in_w),
            pad_before: (p_h, p_w),
            padded_hw: (padded_h, padded_w),
            n,
            k,
            input_len: batches * channels * in_h * in_w,
            row_offsets,
            position_offsets,
        };
        Ok(Some(TableIm2col { tract_op: op, format: packed.format.clone(), gather: Arc::new(gather) }))
    }
}

impl Gather {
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

    fn as_typed(&self) -> Option<&dyn TypedOp> {
        Some(self)
    }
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

    fn eval_out_of_plan(&self, inputs: TVec<TValue>) -> TractResult<Option<TVec<TValue>>> {
        Ok(Some(self.eval(&EvalContext::out_of_plan(), inputs)?))
    }
}

impl TypedOp for TableIm2col {
    fn as_op(&self) -> &dyn Op {
        self
    }

    fn as_op_mut(&mut self) -> &mut dyn Op {
        self
    }

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        self.tract_op.output_facts(inputs)
    }
}
