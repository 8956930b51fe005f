//! The model contract: what a model card (JSON beside each ONNX file) promises about the model.
//!
//! The card says how to feed the model (input size, channel order, mean/std), what comes out
//! (tensor names, shapes and roles), which joint order and taxonomy it speaks, and how it was
//! made (command, data, seed, commit) with its measured metrics. Parsing does no IO: callers
//! read the file and name it in their errors.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::skeleton::{JOINT_NAMES, NUM_JOINTS};
use crate::taxonomy::Taxonomy;

/// The card format this build reads and writes.
pub const CARD_FORMAT_VERSION: u32 = 1;

/// What a model computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// Image crop in; 2-D heatmaps and a 3-D pose out.
    Keypoints,
    /// 63-d pose in; grasp class logits out.
    Grasp,
    /// Whole (downscaled) frame in; hand centres, boxes and sides out (`detector`).
    Detector,
}

/// Numeric form of the weights and arithmetic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    F32,
    Int8,
}

impl Precision {
    /// The name used in cards, file names and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Int8 => "int8",
        }
    }
}

/// Order of the colour channels the model expects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ChannelOrder {
    Rgb,
    Bgr,
}

/// What an output tensor holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputRole {
    /// `[1, 21, H, W]` joint heatmaps.
    Heatmaps,
    /// `[1, 63]` wrist-relative 3-D joints, divided by `pose_scale_mm`.
    Pose3d,
    /// `[1, classes]` grasp logits.
    Logits,
    /// `[1, 6, H, W]`: left and right centre logits, log box size, centre offset
    /// (`detector`'s contract).
    Detections,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    pub name: String,
    /// NCHW for images (`[1, 3, 128, 128]`), `[1, 63]` for a grasp classifier.
    pub shape: Vec<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channel_order: Option<ChannelOrder>,
    /// Pixel values are multiplied by `pixel_scale` (usually 1/255), then `(v - mean) / std`.
    #[serde(default = "one")]
    pub pixel_scale: f32,
    #[serde(default)]
    pub mean: Vec<f32>,
    #[serde(default)]
    pub std: Vec<f32>,
}

fn one() -> f32 {
    1.0
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    pub name: String,
    pub role: OutputRole,
    pub shape: Vec<usize>,
}

/// How the model was made.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// The exact command line that produced the model.
    pub command: String,
    /// The data it was trained (and calibrated) on.
    pub data: String,
    pub seed: u64,
    /// `git describe` of the tree that trained it.
    pub commit: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub created: Option<String>,
}

/// A model card.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    pub format_version: u32,
    pub name: String,
    pub kind: ModelKind,
    /// File name of the ONNX model, relative to the card.
    pub file: String,
    pub precision: Precision,
    pub input: InputSpec,
    pub outputs: Vec<OutputSpec>,
    /// Joint names in the order the model emits them; must be the canonical order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub joint_order: Vec<String>,
    /// Grasp taxonomy of a classifier's logits.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub taxonomy: Option<Taxonomy>,
    /// The 3-D output (and a classifier's input) is joints_mm / pose_scale_mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_scale_mm: Option<f32>,
    pub provenance: Provenance,
    /// Measured figures (name → value), e.g. `synthetic_test.auc_2d_with_object`.
    #[serde(default)]
    pub metrics: BTreeMap<String, f64>,
}

/// A model card that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CardError {
    #[error("not a valid model card: {0}")]
    Json(#[from] serde_json::Error),
    #[error("field `{field}`: {reason}")]
    Field { field: &'static str, reason: String },
}

fn bad(field: &'static str, reason: impl Into<String>) -> CardError {
    CardError::Field { field, reason: reason.into() }
}

impl ModelCard {
    /// Parses and validates a card.
    pub fn from_json(text: &str) -> Result<Self, CardError> {
        let card: ModelCard = serde_json::from_str(text)?;
        card.validate()?;
        Ok(card)
    }

    pub fn to_json(&self) -> String {
        // Serialising plain data to a String cannot fail; fall back to an empty object anyway.
        serde_json::to_string_pretty(self).unwrap_or_else(|_| "{}".into())
    }

    /// Checks the promises that the device relies on.
    pub fn validate(&self) -> Result<(), CardError> {
        if self.format_version != CARD_FORMAT_VERSION {
            return Err(bad(
                "format_version",
                format!("is {}, this build reads {CARD_FORMAT_VERSION}", self.format_version),
            ));
        }
        if self.name.trim().is_empty() {
            return Err(bad("name", "is empty"));
        }
        if !self.file.ends_with(".onnx") || self.file.contains('/') {
            return Err(bad("file", format!("`{}` must be an .onnx file name beside the card", self.file)));
        }
        if self.input.name.is_empty() {
            return Err(bad("input.name", "is empty"));
        }
        if self.input.shape.contains(&0) {
            return Err(bad("input.shape", format!("{:?} has a zero dimension", self.input.shape)));
        }
        if !(self.input.pixel_scale.is_finite() && self.input.pixel_scale > 0.0) {
            return Err(bad("input.pixel_scale", "must be a positive number"));
        }
        let mut names: Vec<&str> = self.outputs.iter().map(|o| o.name.as_str()).collect();
        names.sort_unstable();
        if names.windows(2).any(|w| w[0] == w[1]) {
            return Err(bad("outputs", "two outputs share a name"));
        }
        match self.kind {
            ModelKind::Keypoints => self.validate_keypoints(),
            ModelKind::Grasp => self.validate_grasp(),
            ModelKind::Detector => self.validate_detector(),
        }
    }

    fn validate_image_input(&self) -> Result<(), CardError> {
        let s = &self.input.shape;
        if s.len() != 4 || s[0] != 1 || s[1] != 3 {
            return Err(bad("input.shape", format!("{s:?} is not [1, 3, height, width]")));
        }
        if self.input.channel_order.is_none() {
            return Err(bad("input.channel_order", "is required for an image model (rgb or bgr)"));
        }
        for (field, v) in [("input.mean", &self.input.mean), ("input.std", &self.input.std)] {
            if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
                return Err(bad(field, format!("needs 3 finite values, has {v:?}")));
            }
        }
        if self.input.std.iter().any(|&x| x <= 0.0) {
            return Err(bad("input.std", "values must be positive"));
        }
        Ok(())
    }

    fn validate_detector(&self) -> Result<(), CardError> {
        self.validate_image_input()?;
        let det =
            self.output(OutputRole::Detections).ok_or_else(|| bad("outputs", "no output with role detections"))?;
        let ds = &det.shape;
        let channels = crate::detector::DET_CHANNELS;
        if ds.len() != 4 || ds[0] != 1 || ds[1] != channels || ds[2] == 0 || ds[3] == 0 {
            return Err(bad("outputs", format!("detections shape {ds:?} is not [1, {channels}, height, width]")));
        }
        let (h, w) = (self.input.shape[2], self.input.shape[3]);
        if w % ds[3] != 0 || h % ds[2] != 0 || w / ds[3] != h / ds[2] {
            return Err(bad(
                "outputs",
                format!("detections grid {}x{} is not the input {w}x{h} over one integer stride", ds[3], ds[2]),
            ));
        }
        Ok(())
    }

    fn validate_keypoints(&self) -> Result<(), CardError> {
        self.validate_image_input()?;
        let heat = self.output(OutputRole::Heatmaps).ok_or_else(|| bad("outputs", "no output with role heatmaps"))?;
        let hs = &heat.shape;
        if hs.len() != 4 || hs[0] != 1 || hs[1] != NUM_JOINTS || hs[2] == 0 || hs[3] == 0 {
            return Err(bad("outputs", format!("heatmaps shape {hs:?} is not [1, {NUM_JOINTS}, height, width]")));
        }
        if let Some(pose) = self.output(OutputRole::Pose3d) {
            if pose.shape != [1, 3 * NUM_JOINTS] {
                return Err(bad("outputs", format!("pose3d shape {:?} is not [1, 63]", pose.shape)));
            }
            self.check_pose_scale()?;
        }
        if self.joint_order.len() != NUM_JOINTS || self.joint_order.iter().zip(JOINT_NAMES).any(|(a, b)| a != b) {
            return Err(bad("joint_order", "must list the 21 canonical joint names in canonical order"));
        }
        Ok(())
    }

    fn validate_grasp(&self) -> Result<(), CardError> {
        if self.input.shape != [1, 3 * NUM_JOINTS] {
            return Err(bad("input.shape", format!("{:?} is not [1, 63]", self.input.shape)));
        }
        let taxonomy = self.taxonomy.ok_or_else(|| bad("taxonomy", "is required for a grasp model"))?;
        let logits = self.output(OutputRole::Logits).ok_or_else(|| bad("outputs", "no output with role logits"))?;
        if logits.shape != [1, taxonomy.num_classes()] {
            return Err(bad(
                "outputs",
                format!(
                    "logits shape {:?} does not match {} ({} classes)",
                    logits.shape,
                    taxonomy.as_str(),
                    taxonomy.num_classes()
                ),
            ));
        }
        self.check_pose_scale()
    }

    fn check_pose_scale(&self) -> Result<(), CardError> {
        match self.pose_scale_mm {
            Some(s) if s.is_finite() && s > 0.0 => Ok(()),
            _ => Err(bad("pose_scale_mm", "must be a positive number when a 3-D pose is involved")),
        }
    }

    /// The first output with `role`.
    pub fn output(&self, role: OutputRole) -> Option<&OutputSpec> {
        self.outputs.iter().find(|o| o.role == role)
    }

    /// Input image `(width, height)` of a keypoint model.
    pub fn input_size(&self) -> Option<(usize, usize)> {
        match self.input.shape.as_slice() {
            [1, 3, h, w] => Some((*w, *h)),
            _ => None,
        }
    }

    /// Heatmap `(width, height)` of a keypoint model.
    pub fn heatmap_size(&self) -> Option<(usize, usize)> {
        match self.output(OutputRole::Heatmaps)?.shape.as_slice() {
            [1, _, h, w] => Some((*w, *h)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn keypoint_card_json() -> String {
        let joints: Vec<String> = JOINT_NAMES.iter().map(|s| format!("\"{s}\"")).collect();
        format!(
            r#"{{
  "format_version": 1, "name": "edge-int8", "kind": "keypoints", "file": "edge-int8.onnx",
  "precision": "int8",
  "input": {{"name": "image", "shape": [1, 3, 128, 128], "channel_order": "rgb",
             "pixel_scale": 0.00392156862, "mean": [0.5, 0.5, 0.5], "std": [0.25, 0.25, 0.25]}},
  "outputs": [{{"name": "heatmaps", "role": "heatmaps", "shape": [1, 21, 32, 32]}},
              {{"name": "pose", "role": "pose3d", "shape": [1, 63]}}],
  "joint_order": [{}],
  "pose_scale_mm": 100.0,
  "provenance": {{"command": "egograsp-host export", "data": "synthetic", "seed": 7, "commit": "abc"}},
  "metrics": {{"auc_2d": 0.8}}
}}"#,
            joints.join(",")
        )
    }

    #[test]
    fn a_good_card_parses_and_reports_its_sizes() {
        let card = ModelCard::from_json(&keypoint_card_json()).unwrap();
        assert_eq!(card.input_size(), Some((128, 128)));
        assert_eq!(card.heatmap_size(), Some((32, 32)));
        assert_eq!(card.metrics["auc_2d"], 0.8);
        let again = ModelCard::from_json(&card.to_json()).unwrap();
        assert_eq!(again, card);
    }

    fn field_of(text: &str) -> String {
        match ModelCard::from_json(text) {
            Err(CardError::Field { field, .. }) => field.to_string(),
            Err(e) => format!("json: {e}"),
            Ok(_) => "ok".into(),
        }
    }

    #[test]
    fn malformed_cards_name_the_problem() {
        let good = keypoint_card_json();
        assert_eq!(field_of(&good.replace("\"shape\": [1, 21, 32, 32]", "\"shape\": [1, 20, 32, 32]")), "outputs");
        assert_eq!(field_of(&good.replace("\"index_pip\"", "\"index_dip\"")), "joint_order");
        assert_eq!(field_of(&good.replace("[0.25, 0.25, 0.25]", "[0.25, 0.0, 0.25]")), "input.std");
        assert_eq!(field_of(&good.replace("\"format_version\": 1", "\"format_version\": 2")), "format_version");
        assert_eq!(field_of(&good.replace("\"edge-int8.onnx\"", "\"../x.onnx\"")), "file");
        assert_eq!(field_of(&good.replace("\"pose_scale_mm\": 100.0,", "")), "pose_scale_mm");
        let e = field_of(&good.replace("\"precision\": \"int8\"", "\"precision\": \"int4\""));
        assert!(e.starts_with("json:") && e.contains("int4"), "{e}");
        let e = field_of(&good.replace("\"seed\": 7", "\"sed\": 7"));
        assert!(e.contains("sed"), "{e}");
        assert!(field_of("{").starts_with("json:"));
    }

    #[test]
    fn grasp_cards_need_matching_taxonomy_and_logits() {
        let card = r#"{"format_version": 1, "name": "grasp", "kind": "grasp", "file": "grasp.onnx",
          "precision": "f32", "input": {"name": "pose", "shape": [1, 63]},
          "outputs": [{"name": "logits", "role": "logits", "shape": [1, 33]}],
          "taxonomy": "feix33", "pose_scale_mm": 100.0,
          "provenance": {"command": "c", "data": "d", "seed": 1, "commit": "x"}}"#;
        assert!(ModelCard::from_json(card).is_ok());
        assert_eq!(field_of(&card.replace("feix33", "cutkosky17")), "outputs");
        assert_eq!(field_of(&card.replace("\"taxonomy\": \"feix33\",", "")), "taxonomy");
    }
}
