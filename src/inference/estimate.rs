//! One hand estimate from a frame region: crop and normalise, run the keypoint model, decode
//! the heatmaps to frame pixels and read the 3-D pose. The device's frame loop and the host's
//! evaluation both run this code.

use tract_onnx::prelude::*;

use crate::contract::{ModelKind, OutputRole};
use crate::heatmap::{CropTransform, HeatmapDecoder, Keypoint, TARGET_SIGMA};
use crate::model::{LoadedModel, ModelError};
use crate::preprocess::{Normalisation, RgbView, crop_into};
use crate::skeleton::NUM_JOINTS;

/// Keypoints in frame pixels and the wrist-relative 3-D joints (camera axes, mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandEstimate {
    pub keypoints: [Keypoint; NUM_JOINTS],
    pub joints_mm: [[f32; 3]; NUM_JOINTS],
}

impl Default for HandEstimate {
    fn default() -> Self {
        HandEstimate { keypoints: [Keypoint::default(); NUM_JOINTS], joints_mm: [[0.0; 3]; NUM_JOINTS] }
    }
}

impl HandEstimate {
    /// Mean heatmap peak over the joints: how sure the model is that a hand is in the crop.
    pub fn mean_confidence(&self) -> f32 {
        self.keypoints.iter().map(|k| k.confidence).sum::<f32>() / NUM_JOINTS as f32
    }
}

/// A keypoint model with its buffers, ready to run frame after frame.
pub struct KeypointEstimator {
    model: LoadedModel,
    /// The card's name, for errors (kept apart from `model` so errors borrow only it).
    name: String,
    norm: Normalisation,
    input_size: usize,
    heatmap_size: usize,
    pose_scale_mm: f32,
    heatmap_slot: usize,
    pose_slot: Option<usize>,
    input: Tensor,
    decoder: HeatmapDecoder,
    runs: u64,
}

impl std::fmt::Debug for KeypointEstimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KeypointEstimator").field("model", &self.model).finish()
    }
}

impl KeypointEstimator {
    pub fn new(model: LoadedModel) -> Result<Self, ModelError> {
        let card = &model.card;
        let bad = |what: &str, want: &str| model.unfit(what, want);
        if card.kind != ModelKind::Keypoints {
            return Err(bad("the model kind", "keypoints"));
        }
        let Some((ih, iw)) = card.input_size() else { return Err(bad("the input shape", "[1, 3, S, S]")) };
        let Some((hh, hw)) = card.heatmap_size() else { return Err(bad("the heatmap output", "[1, 21, H, H]")) };
        if ih != iw || hh != hw {
            return Err(bad("the input and heatmap shapes", "square"));
        }
        let heatmap_slot = model.output_index(OutputRole::Heatmaps).ok_or_else(|| bad("the outputs", "heatmaps"))?;
        let pose_slot = model.output_index(OutputRole::Pose3d);
        let input = model.input_buffer()?;
        Ok(KeypointEstimator {
            norm: Normalisation::from_input(&card.input),
            input_size: ih,
            heatmap_size: hh,
            pose_scale_mm: card.pose_scale_mm.unwrap_or(1.0),
            heatmap_slot,
            pose_slot,
            input,
            decoder: HeatmapDecoder::new(hh, hh, TARGET_SIGMA),
            runs: 0,
            name: model.card.name.clone(),
            model,
        })
    }

    pub fn input_size(&self) -> usize {
        self.input_size
    }

    /// Times `estimate` ran the model.
    pub fn runs(&self) -> u64 {
        self.runs
    }

    pub fn card(&self) -> &crate::contract::ModelCard {
        &self.model.card
    }

    /// Estimates the hand in the crop `crop_to_frame` (crop pixels → frame pixels).
    pub fn estimate(
        &mut self,
        frame: RgbView<'_>,
        crop_to_frame: &CropTransform,
        out: &mut HandEstimate,
    ) -> Result<(), ModelError> {
        self.runs += 1;
        let name = &self.name;
        let run_err = |e: TractError| ModelError::Run { name: name.clone(), message: format!("{e:#}") };
        {
            let mut view = self.input.try_as_plain_ram_mut().map_err(run_err)?;
            let buf = view.as_slice_mut::<f32>().map_err(run_err)?;
            crop_into(frame, crop_to_frame, self.input_size, &self.norm, buf);
        }
        let outputs = self.model.run(self.input.clone())?;
        let hm = outputs[self.heatmap_slot].try_as_plain_ram().map_err(run_err)?.as_slice::<f32>().map_err(run_err)?;
        let to_frame =
            crop_to_frame.compose(&CropTransform::heatmap_to_input(self.heatmap_size as u32, self.input_size as u32));
        self.decoder
            .decode_into(hm, &to_frame, &mut out.keypoints)
            .map_err(|e| ModelError::Run { name: name.clone(), message: e.to_string() })?;
        if let Some(slot) = self.pose_slot {
            let pose = outputs[slot].try_as_plain_ram().map_err(run_err)?.as_slice::<f32>().map_err(run_err)?;
            // The crop is the image seen by the model: a mirrored crop (left hand) mirrors x.
            let mirror = crop_to_frame.linear[0][0] < 0.0;
            for j in 0..NUM_JOINTS.min(pose.len() / 3) {
                let x = pose[3 * j] * self.pose_scale_mm;
                out.joints_mm[j] = [
                    if mirror { -x } else { x },
                    pose[3 * j + 1] * self.pose_scale_mm,
                    pose[3 * j + 2] * self.pose_scale_mm,
                ];
            }
        }
        Ok(())
    }
}
