//! The device's own f32 → u8 quantisation, put in place of tract's `QuantizeLinearU8` in the
//! optimised graph.
//!
//! Why: once the patch copy is fast (`inference::im2col`), quantising is the next largest
//! cost of the int8 graphs: 9 nodes and about a sixth of the keypoint model, a third of the
//! detector, whose 192x144 input alone is 83 k values (docs/speed.md, "Session
//! 43"). tract rounds each value with a test on its exponent and sign, a branch per value
//! that keeps the loop scalar. Here the value is clamped to the u8 range first and rounded
//! with the 1.5 x 2^23 constant, which rounds ties to even as tract does for every value that
//! small and leaves the integer in the low bits: the loop has no branch and no conversion, and
//! the compiler vectorises it. The
//! bytes are tract's for every input, NaN included, up to products of 2^31 where tract's own
//! integer sum overflows (`tests::the_bytes_are_tract_s`).

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::{EvalContext, EvalOp, Op, StaticName, TypedOp};
use tract_onnx::tract_core::ops::element_wise::ElementWiseOp;
use tract_onnx::tract_core::ops::quant::QuantizeLinearU8;

/// Adding and taking away 1.5 x 2^23 rounds an f32 of magnitude under 2^22 to the nearest
/// integer, ties to even (the default rounding of IEEE arithmetic).
const ROUNDING: f32 = 12_582_912.0;

/// tract's `QuantizeLinearU8` (`u8(clamp(round_ties_even(x * scale) + zero_point))`) over f32
/// inputs, branch-free.
#[derive(Debug, Clone, PartialEq)]
pub struct QuantizeU8 {
    /// The multiplier (tract's `scale`, which is 1 / the ONNX scale).
    scale: f32,
    zero_point: u8,
}

// The fields are finite numbers taken from a graph; equality is what the graph needs.
impl Eq for QuantizeU8 {}

/// Replaces every `QuantizeLinearU8` of an optimised graph that reads f32 values, and returns
/// how many it replaced.
pub fn install(model: &mut TypedModel) -> TractResult<usize> {
    let mut replaced = 0;
    for id in 0..model.nodes().len() {
        let node = model.node(id);
        let Some(q) = node.op_as::<ElementWiseOp>().and_then(|e| e.0.downcast_ref::<QuantizeLinearU8>()) else {
            continue;
        };
        let op = QuantizeU8 { scale: q.scale, zero_point: q.zero_point };
        let Some(&input) = node.inputs.first() else { continue };
        let fact = model.outlet_fact(input)?;
        let out = model.outlet_fact(OutletId::new(id, 0))?;
        if node.inputs.len() != 1 || fact.datum_type != f32::datum_type() || out.datum_type != u8::datum_type() {
            continue;
        }
        model.node_mut(id).op = Box::new(op);
        replaced += 1;
    }
    Ok(replaced)
}

impl QuantizeU8 {
    /// Quantises `xs` into `ys` (the same length).
    fn run(&self, xs: &[f32], ys: &mut [u8]) {
        let zero_point = self.zero_point as i32;
        // The values that quantise to 0 and 255: clamping to them first gives tract's result
        // for every value, keeps the rounding constant exact, and leaves the rounded value's
        // low mantissa bits holding the integer, so no conversion instruction is needed.
        let (low, high) = ((-zero_point) as f32, (255 - zero_point) as f32);
        let bias = ROUNDING.to_bits() as i32 - zero_point;
        for (y, &x) in ys.iter_mut().zip(xs) {
            let v = x * self.scale;
            // NaN compares false: it becomes 0 and quantises to the zero point, as in tract.
            #[allow(clippy::eq_op)]
            let v = if v == v { v } else { 0.0 };
            // Written as comparisons, not `clamp`, so that they compile to min / max
            // instructions and the loop vectorises.
            let v = if v < low { low } else { v };
            let v = if v > high { high } else { v };
            *y = ((v + ROUNDING).to_bits() as i32 - bias) as u8;
        }
    }
}

impl Op for QuantizeU8 {
    fn name(&self) -> StaticName {
        "QuantizeU8".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!("scale: {} zero_point: {}", self.scale, self.zero_point)])
    }

    tract_onnx::tract_core::op_as_typed_op!();
}

impl EvalOp for QuantizeU8 {
    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let Some(input) = inputs.first() else { return Err(TractError::msg("QuantizeU8: no input")) };
        let xs = input.try_as_plain_ram()?.as_slice::<f32>()?;
        let mut output = Tensor::zero::<u8>(input.shape())?;
        self.run(xs, output.as_bytes_mut());
        Ok(tvec!(output.into_tvalue()))
    }

    tract_onnx::tract_core::op_out_of_plan!();
}

impl TypedOp for QuantizeU8 {
    tract_onnx::tract_core::as_op!();

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let Some(input) = inputs.first() else { return Err(TractError::msg("QuantizeU8: no input")) };
        Ok(tvec!(u8::fact(input.shape.clone())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::tract_core::ops::quant::quantize_linear_f32_u8;

    /// Every value gives tract's byte: ties on both sides of zero and at the range's ends,
    /// values just off them, values far outside the range and NaN, for zero points at
    /// both ends of u8 and between, and the scales of the shipped graphs' inputs.
    #[test]
    fn the_bytes_are_tract_s() {
        let mut xs: Vec<f32> = Vec::new();
        for i in -600..=600 {
            let t = i as f32 * 0.5;
            xs.extend([t, f32::from_bits(t.to_bits() + 1), f32::from_bits(t.to_bits().wrapping_sub(1)), t * 1.37]);
        }
        // Past 2^31 / scale tract's own sum overflows (a panic in a debug build), so no farther.
        xs.extend([0.0, -0.0, 8_388_608.5, -8_388_609.0, f32::NAN, 4.194_304e6 + 0.5, 1e6, -1e6]);
        let mut seed = 0x1234_5678u32;
        for _ in 0..20_000 {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            xs.push((seed as f32 / u32::MAX as f32) * 4.0 - 2.0);
        }
        for scale in [1.0, 127.5, 255.0, 1.0 / 0.0173, 61.3, 3.1e-3] {
            for zero_point in [0u8, 1, 77, 128, 200, 254, 255] {
                let op = QuantizeU8 { scale, zero_point };
                let mut ys = vec![0u8; xs.len()];
                op.run(&xs, &mut ys);
                for (&x, &y) in xs.iter().zip(&ys) {
                    assert_eq!(
                        y,
                        quantize_linear_f32_u8(x, scale, zero_point as i32),
                        "x {x}, scale {scale}, zp {zero_point}"
                    );
                }
            }
        }
    }
}
