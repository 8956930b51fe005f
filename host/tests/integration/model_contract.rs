//! A model in the shipped format loads through the device's loader, and a model or card that
//! breaks the contract is refused with the file and the problem named.

use egograsp::contract::OutputRole;
use egograsp::model::{LoadedModel, ModelError};
use egograsp_host::fixtures::write_tiny_keypoint_model;
use tract_onnx::prelude::*;

fn grey() -> Tensor {
    Tensor::from_shape(&[1, 3, 128, 128], &vec![0.5f32; 3 * 128 * 128]).unwrap()
}

#[test]
fn tiny_model_loads_runs_and_gives_the_card_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_tiny_keypoint_model(dir.path(), "tiny").unwrap();
    let mut model = LoadedModel::load(&path).unwrap();
    let out = model.run(grey()).unwrap();
    let hi = model.output_index(OutputRole::Heatmaps).unwrap();
    let pi = model.output_index(OutputRole::Pose3d).unwrap();
    assert_eq!(out[hi].shape(), &[1, 21, 32, 32]);
    assert_eq!(out[pi].shape(), &[1, 63]);
    // A constant image gives the same response in every cell of a heatmap.
    let h: Vec<f32> = out[hi].try_as_plain_ram().unwrap().as_slice::<f32>().unwrap().to_vec();
    assert!((h[0] - h[1023]).abs() < 1e-5, "{} vs {}", h[0], h[1023]);
    assert!(h[0].abs() > 1e-4, "weights should not cancel out");
    // Running twice on the same state gives the same answer.
    let again = model.run(grey()).unwrap();
    assert_eq!(again[hi].try_as_plain_ram().unwrap().as_slice::<f32>().unwrap()[7], h[7]);
}

#[test]
fn contract_breaks_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_tiny_keypoint_model(dir.path(), "tiny").unwrap();
    let card_path = dir.path().join("tiny.json");
    let card = std::fs::read_to_string(&card_path).unwrap();
    let wrong_shape = card.replacen("32,\n        32", "16,\n        16", 1);
    assert_ne!(wrong_shape, card, "fixture card layout changed");

    std::fs::write(&card_path, wrong_shape).unwrap();
    let e = LoadedModel::load(&path).unwrap_err();
    assert!(matches!(e, ModelError::Mismatch { .. }), "{e}");
    assert!(e.to_string().contains("heatmaps") && e.to_string().contains("tiny.onnx"), "{e}");

    std::fs::write(&card_path, card.replace("\"name\": \"image\"", "\"name\": \"img\"")).unwrap();
    let e = LoadedModel::load(&path).unwrap_err().to_string();
    assert!(e.contains("input name") && e.contains("img"), "{e}");

    std::fs::write(&card_path, "{ not json").unwrap();
    let e = LoadedModel::load(&path).unwrap_err().to_string();
    assert!(e.contains("tiny.json") && e.contains("not a valid model card"), "{e}");

    std::fs::write(&card_path, &card).unwrap();
    std::fs::write(&path, b"garbage").unwrap();
    let e = LoadedModel::load(&path).unwrap_err();
    assert!(matches!(e, ModelError::Load { .. }), "{e}");

    let e = LoadedModel::load(&dir.path().join("absent.onnx")).unwrap_err().to_string();
    assert!(e.contains("absent.onnx") && e.contains("not found"), "{e}");
}
