//! Small deterministic models in the shipped format, for tests and for trying the pipeline
//! before a trained model exists.

use std::path::{Path, PathBuf};

use egograsp::contract::{
    CARD_FORMAT_VERSION, ChannelOrder, InputSpec, ModelCard, ModelKind, OutputRole, OutputSpec, Precision, Provenance,
};
use egograsp::skeleton::{JOINT_NAMES, NUM_JOINTS};

use crate::onnx::{Attr, GraphBuilder};

/// The card of a keypoint model with the device's contract (128x128 RGB in, 21x32x32
/// heatmaps and a 63-d pose out).
pub fn keypoint_card(name: &str, precision: Precision, provenance: Provenance) -> ModelCard {
    ModelCard {
        format_version: CARD_FORMAT_VERSION,
        name: name.into(),
        kind: ModelKind::Keypoints,
        file: format!("{name}.onnx"),
        precision,
        input: InputSpec {
            name: "image".into(),
            shape: vec![1, 3, 128, 128],
            channel_order: Some(ChannelOrder::Rgb),
            pixel_scale: 1.0 / 255.0,
            mean: vec![crate::train::sample::PIXEL_MEAN; 3],
            std: vec![crate::train::sample::PIXEL_STD; 3],
        },
        outputs: vec![
            OutputSpec { name: "heatmaps".into(), role: OutputRole::Heatmaps, shape: vec![1, NUM_JOINTS, 32, 32] },
            OutputSpec { name: "pose".into(), role: OutputRole::Pose3d, shape: vec![1, 3 * NUM_JOINTS] },
        ],
        joint_order: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        taxonomy: None,
        pose_scale_mm: Some(crate::train::sample::POSE_SCALE_MM),
        provenance,
        metrics: Default::default(),
    }
}

/// Writes `<dir>/<name>.onnx` and its card: a 4x4 stride-4 convolution to 21 heatmaps and a
/// linear pose head, with weights from a fixed-seed generator. Returns the ONNX path.
pub fn write_tiny_keypoint_model(dir: &Path, name: &str) -> std::io::Result<PathBuf> {
    let mut rng = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        ((rng >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.2
    };
    let mut g = GraphBuilder::new(name);
    g.input_f32("image", &[1, 3, 128, 128]);
    let w: Vec<f32> = (0..NUM_JOINTS * 3 * 16).map(|_| next()).collect();
    let w = g.const_f32("w", &[NUM_JOINTS, 3, 4, 4], &w);
    let b = g.const_f32("b", &[NUM_JOINTS], &[0.0; NUM_JOINTS]);
    g.node(
        "Conv",
        &["image", &w, &b],
        &["heatmaps"],
        &[Attr::Ints("kernel_shape", &[4, 4]), Attr::Ints("strides", &[4, 4])],
    );
    let pooled = g.op("GlobalAveragePool", &["heatmaps"], &[]);
    let flat = g.op("Flatten", &[&pooled], &[Attr::Int("axis", 1)]);
    let wp: Vec<f32> = (0..NUM_JOINTS * 3 * NUM_JOINTS).map(|_| next()).collect();
    let wp = g.const_f32("wp", &[NUM_JOINTS, 3 * NUM_JOINTS], &wp);
    let bp = g.const_f32("bp", &[3 * NUM_JOINTS], &[0.0; 3 * NUM_JOINTS]);
    g.node("Gemm", &[&flat, &wp, &bp], &["pose"], &[]);
    g.output_f32("heatmaps", &[1, NUM_JOINTS, 32, 32]);
    g.output_f32("pose", &[1, 3 * NUM_JOINTS]);
    let path = dir.join(format!("{name}.onnx"));
    std::fs::write(&path, g.into_bytes("egograsp-host fixtures"))?;
    let provenance = Provenance {
        command: "egograsp_host::fixtures::write_tiny_keypoint_model".into(),
        data: "none (fixed-seed random weights)".into(),
        seed: 0x9E37_79B9_7F4A_7C15,
        commit: egograsp::build_info::GIT_DESCRIBE.into(),
        created: None,
    };
    std::fs::write(dir.join(format!("{name}.json")), keypoint_card(name, Precision::F32, provenance).to_json())?;
    Ok(path)
}
