//! Grasp: the classifier (this file), the taxonomies it names and the smoothing that turns
//! per-frame probabilities into events. No IO, nothing of V4L2.
//!
//! Grasp classification from the 3-D pose: the pose in the hand's own frame (what the
//! classifier sees, on the device and in training alike), and the classifier model runner.

pub mod smoothing;
pub mod taxonomy;

use tract_onnx::prelude::*;

use crate::contract::{ModelKind, OutputRole};
use crate::model::{LoadedModel, ModelError};
use crate::skeleton::{NUM_JOINTS, WRIST};
use crate::taxonomy::Taxonomy;

const INDEX_MCP: usize = 5;
const MIDDLE_MCP: usize = 9;
const LITTLE_MCP: usize = 17;

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn normalise(a: [f32; 3]) -> Option<[f32; 3]> {
    let n = dot(a, a).sqrt();
    (n > 1e-6).then(|| [a[0] / n, a[1] / n, a[2] / n])
}

/// The joints in the palm frame (y: wrist to middle MCP, z: palm normal toward the back of a
/// right hand, x completing a right-handed frame), divided by `scale_mm`, as 63 values.
/// The grasp does not depend on where the hand is or how it is turned; this frame removes
/// both. A degenerate palm (coincident joints) gives None.
pub fn canonical_pose(joints_mm: &[[f32; 3]; NUM_JOINTS], scale_mm: f32) -> Option<[f32; 3 * NUM_JOINTS]> {
    let w = joints_mm[WRIST];
    let y = normalise(sub(joints_mm[MIDDLE_MCP], w))?;
    let across = sub(joints_mm[INDEX_MCP], joints_mm[LITTLE_MCP]);
    let z = normalise(cross(across, y))?;
    let x = cross(y, z);
    let mut out = [0.0; 3 * NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        let d = sub(joints_mm[j], w);
        out[3 * j] = dot(d, x) / scale_mm;
        out[3 * j + 1] = dot(d, y) / scale_mm;
        out[3 * j + 2] = dot(d, z) / scale_mm;
    }
    Some(out)
}

/// `canonical_pose` of a hand of either side: a left hand's joints (image frame) are mirrored
/// into the right hand the classifier learnt, so both sides give the same 63 values for the
/// same grasp (the palm frame alone would flip the palm normal's axis).
pub fn canonical_pose_of(
    joints_mm: &[[f32; 3]; NUM_JOINTS],
    left: bool,
    scale_mm: f32,
) -> Option<[f32; 3 * NUM_JOINTS]> {
    if left {
        canonical_pose(&joints_mm.map(|[x, y, z]| [-x, y, z]), scale_mm)
    } else {
        canonical_pose(joints_mm, scale_mm)
    }
}

/// A grasp classifier with its input buffer.
pub struct GraspClassifier {
    model: LoadedModel,
    /// The card's name, for errors (kept apart from `model` so errors borrow only it).
    name: String,
    input: Tensor,
    scale_mm: f32,
    logits_slot: usize,
    pub taxonomy: Taxonomy,
}

impl std::fmt::Debug for GraspClassifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GraspClassifier").field("model", &self.model).finish()
    }
}

impl GraspClassifier {
    pub fn new(model: LoadedModel) -> Result<Self, ModelError> {
        let card = &model.card;
        let bad = |what: &str| ModelError::Mismatch {
            path: model.path.clone(),
            what: what.into(),
            card: "a grasp classifier".into(),
            model: "something else".into(),
        };
        if card.kind != ModelKind::Grasp {
            return Err(bad("the model kind"));
        }
        let taxonomy = card.taxonomy.ok_or_else(|| bad("the taxonomy"))?;
        let logits_slot = model.output_index(OutputRole::Logits).ok_or_else(|| bad("the outputs"))?;
        let input = model.input_buffer()?;
        Ok(GraspClassifier {
            scale_mm: card.pose_scale_mm.unwrap_or(100.0),
            input,
            logits_slot,
            taxonomy,
            name: card.name.clone(),
            model,
        })
    }

    /// Class probabilities (softmax of the logits) for wrist-relative joints in mm, written
    /// into `probs` (one per class). Returns false for a degenerate pose.
    pub fn classify(&mut self, joints_mm: &[[f32; 3]; NUM_JOINTS], probs: &mut [f32]) -> Result<bool, ModelError> {
        self.classify_side(joints_mm, false, probs)
    }

    /// `classify` for a hand of a given side (`left`: joints of a left hand, image frame).
    pub fn classify_side(
        &mut self,
        joints_mm: &[[f32; 3]; NUM_JOINTS],
        left: bool,
        probs: &mut [f32],
    ) -> Result<bool, ModelError> {
        let Some(pose) = canonical_pose_of(joints_mm, left, self.scale_mm) else { return Ok(false) };
        let name = &self.name;
        let err = |e: TractError| ModelError::Run { name: name.clone(), message: format!("{e:#}") };
        {
            let mut view = self.input.try_as_plain_ram_mut().map_err(err)?;
            view.as_slice_mut::<f32>().map_err(err)?.copy_from_slice(&pose);
        }
        let out = self.model.run(self.input.clone())?;
        let logits = out[self.logits_slot].try_as_plain_ram().map_err(err)?.as_slice::<f32>().map_err(err)?;
        softmax_into(logits, probs);
        Ok(true)
    }
}

/// Numerically stable softmax of `logits` into `out` (the shorter length of the two).
pub fn softmax_into(logits: &[f32], out: &mut [f32]) {
    let n = logits.len().min(out.len());
    let max = logits[..n].iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for i in 0..n {
        out[i] = (logits[i] - max).exp();
        sum += out[i];
    }
    for v in &mut out[..n] {
        *v /= sum.max(f32::MIN_POSITIVE);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hand() -> [[f32; 3]; NUM_JOINTS] {
        std::array::from_fn(|j| [j as f32 * 3.0 - 20.0 + (j % 4) as f32 * 7.0, j as f32 * 5.0, (j % 5) as f32 * 4.0])
    }

    #[test]
    fn a_left_hand_reads_as_the_right_hand_it_mirrors() {
        let right = hand();
        let left = right.map(|[x, y, z]| [-x, y, z]);
        let want = canonical_pose(&right, 100.0).unwrap();
        let got = canonical_pose_of(&left, true, 100.0).unwrap();
        for (a, b) in want.iter().zip(&got) {
            assert!((a - b).abs() < 1e-5);
        }
        // Without the side, the palm normal's axis flips: not the same pose.
        let plain = canonical_pose(&left, 100.0).unwrap();
        assert!(want.iter().zip(&plain).any(|(a, b)| (a - b).abs() > 0.05));
    }

    #[test]
    fn canonical_pose_ignores_position_and_rotation() {
        let a = hand();
        let c1 = canonical_pose(&a, 100.0).unwrap();
        // Rotate 0.7 rad about an oblique axis and translate.
        let (s, c) = 0.7f32.sin_cos();
        let moved = a.map(|p| [c * p[0] - s * p[2] + 40.0, p[1] - 15.0, s * p[0] + c * p[2] + 300.0]);
        let c2 = canonical_pose(&moved, 100.0).unwrap();
        for (x, y) in c1.iter().zip(&c2) {
            assert!((x - y).abs() < 1e-4, "{x} vs {y}");
        }
        // The wrist is the origin and the middle MCP lies on +y.
        assert_eq!(&c1[0..3], &[0.0, 0.0, 0.0]);
        assert!(c1[3 * 9].abs() < 1e-5 && c1[3 * 9 + 1] > 0.0 && c1[3 * 9 + 2].abs() < 1e-5);
    }

    #[test]
    fn softmax_sums_to_one_and_keeps_order() {
        let mut p = [0.0; 3];
        softmax_into(&[1.0, 3.0, 2.0], &mut p);
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(p[1] > p[2] && p[2] > p[0]);
        // e^0 / (e^-2 + e^0 + e^-1)
        assert!((p[1] - 1.0 / (1.0 + (-1.0f32).exp() + (-2.0f32).exp())).abs() < 1e-6);
    }
}
