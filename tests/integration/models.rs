//! Every model shipped in `models/` loads in tract against its card, with the shapes the
//! device expects of its kind, and runs.

use std::path::Path;

use egograsp::contract::ModelKind;
use egograsp::model::LoadedModel;
use tract_onnx::prelude::*;

/// The files in `models/` whose names end with `suffix`, sorted.
fn shipped_models(suffix: &str) -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(suffix))
        .collect();
    files.sort();
    files
}

#[test]
fn every_shipped_model_loads_with_the_expected_shapes_and_runs() {
    let onnx = shipped_models(".onnx");
    // The board default pair, the realistic-style pair and the classifiers.
    assert!(onnx.len() >= 7, "{onnx:?}");
    for path in &onnx {
        let mut m = LoadedModel::load(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let card = m.card.clone();
        assert_eq!(card.file, path.file_name().unwrap().to_string_lossy(), "{}", path.display());
        let shapes: Vec<Vec<usize>> = card.outputs.iter().map(|o| o.shape.clone()).collect();
        match card.kind {
            ModelKind::Keypoints => {
                // 128 px (`edge`) or 96 px (`edge96`) crops, heatmaps at a quarter of the side.
                let s = card.input.shape[2];
                assert!(s == 128 || s == 96, "{}: input {:?}", path.display(), card.input.shape);
                assert_eq!(card.input.shape, vec![1, 3, s, s], "{}", path.display());
                assert_eq!(shapes, vec![vec![1, 21, s / 4, s / 4], vec![1, 63]], "{}", path.display());
            }
            ModelKind::Grasp => {
                assert_eq!(card.input.shape, vec![1, 63], "{}", path.display());
                assert!(shapes == vec![vec![1, 33]] || shapes == vec![vec![1, 17]], "{}: {shapes:?}", path.display());
            }
            ModelKind::Detector => {
                // `det-s144` (192x144, shipped since session 42), `det-s120` (160x120, sessions
                // 36-41) or `det-s` (160x128, letterbox rows): one stride-8 cell per 8 input pixels.
                let (rows, cols) = (card.input.shape[2], card.input.shape[3]);
                assert!(
                    [(144, 192), (120, 160), (128, 160)].contains(&(rows, cols)),
                    "{}: input {:?}",
                    path.display(),
                    card.input.shape
                );
                assert_eq!(card.input.shape, vec![1, 3, rows, cols], "{}", path.display());
                assert_eq!(
                    shapes,
                    vec![vec![1, egograsp::detector::DET_CHANNELS, rows / 8, cols / 8]],
                    "{}",
                    path.display()
                );
            }
        }
        let input = Tensor::zero::<f32>(&card.input.shape).unwrap();
        let out = m.run(input).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        for (o, shape) in out.iter().zip(&shapes) {
            assert_eq!(o.shape(), shape.as_slice(), "{}", path.display());
            assert!(o.to_plain_array_view::<f32>().unwrap().iter().all(|v| v.is_finite()), "{}", path.display());
        }
    }
}

#[test]
fn the_profile_times_every_node_and_leaves_the_model_as_it_was() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/detector-int8.onnx");
    let mut m = LoadedModel::load(&path).unwrap();
    let shape = m.card.input.shape.clone();
    let n: usize = shape.iter().product();
    let data: Vec<f32> = (0..n).map(|i| ((i % 89) as f32 / 44.0) - 1.0).collect();
    let input = Tensor::from_shape(&shape, &data).unwrap();
    let before = m.run(input.clone()).unwrap()[0].clone().into_tensor();
    let rows = m.profile(&input, 3).unwrap();
    // The int8 detector: 18 integer matmuls, 15 behind a patch copy (the 3 1x1 convolutions
    // are packed without one), every node timed once per run. Each copy is the device's own
    // (`im2col::TableIm2col`), none is tract's, unless the environment asks for tract's.
    assert!(rows.len() > 50, "{} nodes", rows.len());
    let (table, tract) =
        if egograsp::model::GraphOps::from_env() == egograsp::model::GraphOps::Device { (15, 0) } else { (0, 15) };
    assert_eq!(rows.iter().filter(|r| r.op == "TableIm2col").count(), table);
    assert_eq!(rows.iter().filter(|r| r.op == "Im2col").count(), tract);
    assert_eq!(rows.iter().filter(|r| r.op == "OptMatMul").count(), 18);
    assert!(rows.iter().all(|r| r.median_ms >= 0.0 && r.median_ms.is_finite()));
    assert!(rows.windows(2).all(|w| w[0].median_ms >= w[1].median_ms), "slowest first");
    let total: f64 = rows.iter().map(|r| r.median_ms).sum();
    assert!(total > 0.1, "sum of node medians {total} ms");
    // The hook evaluates the same ops: the outputs after profiling are the same bits.
    let after = m.run(input).unwrap()[0].clone().into_tensor();
    assert_eq!(before, after);
}

/// The f32 graphs as the device loads them (2x2 phase convolutions gathered lazily, see
/// `model::LAZY_IM2COL_MIN_TAPS`) compute what tract's default plan computes.
#[test]
fn the_lazy_gather_of_the_upsampling_changes_the_plan_not_the_outputs() {
    for name in ["edge96-real-f32.onnx", "detector-f32.onnx"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("models").join(name);
        let mut m = LoadedModel::load(&path).unwrap();
        let shape = m.card.input.shape.clone();
        let n: usize = shape.iter().product();
        let data: Vec<f32> = (0..n).map(|i| ((i % 113) as f32 / 56.0) - 1.0).collect();
        let input = Tensor::from_shape(&shape, &data).unwrap();
        let device = m.run(input.clone()).unwrap();
        let rows = m.profile(&input, 1).unwrap();
        let eager = rows.iter().filter(|r| r.op == "Im2col").count();
        // tract's direct convolution (aarch64, rows of 128 or more) copies nothing either.
        let lazy = rows.iter().filter(|r| r.op == "LazyIm2col" || r.op == "DirectSpatialConv").count();
        if std::env::var_os(egograsp::model::LAZY_IM2COL_KNOB).is_none() {
            // Every k x k convolution gathers lazily: the 3x3 and 7x7 ones as tract does by
            // default, and the four 2x2 phases of each upsampling (12 in the keypoint model,
            // 4 in the detector), which tract's default copies eagerly.
            assert_eq!(eager, 0, "{name}: {eager} eager im2col nodes");
            assert_eq!(lazy, if name.starts_with("edge") { 29 } else { 15 }, "{name}");
        }
        let mut plain = tract_onnx::onnx().model_for_path(&path).unwrap();
        plain.set_input_fact(0, f32::fact(&shape).into()).unwrap();
        let plain = plain.into_optimized().unwrap().into_runnable().unwrap();
        let want = plain.run(tvec!(input.into_tvalue())).unwrap();
        assert_eq!(want.len(), device.len(), "{name}");
        for (o, got) in device.iter().enumerate() {
            // The card orders the outputs; the two graphs' outputs differ in shape.
            let want = want.iter().find(|w| w.shape() == got.shape()).unwrap();
            let want = want.to_plain_array_view::<f32>().unwrap();
            let got = got.to_plain_array_view::<f32>().unwrap();
            assert_eq!(want.shape(), got.shape(), "{name}");
            let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
            let diff = want.iter().zip(got.iter()).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(diff <= 1e-4 * scale.max(1.0), "{name} output {o}: max difference {diff} (values up to {scale})");
        }
    }
}

/// The device's patch copy (`im2col::TableIm2col`) and quantisation (`quantize::QuantizeU8`)
/// take over every eager `Im2col` and every `QuantizeLinearU8` of every shipped int8 graph and
/// leave every output bit for bit what tract's own ops give: the packed panels and the
/// quantised values are the same bytes, so the integer products are the same.
#[test]
fn the_device_ops_take_over_every_int8_im2col_and_quantisation_and_give_tract_s_bits() {
    use egograsp::model::{GraphOps, load_card};
    let int8 = shipped_models("-int8.onnx");
    assert!(int8.len() >= 6, "{int8:?}");
    for path in &int8 {
        let card = load_card(path).unwrap();
        let mut table = LoadedModel::load_with(path, card.clone(), GraphOps::Device).unwrap();
        let mut tract = LoadedModel::load_with(path, card.clone(), GraphOps::Tract).unwrap();
        let shape = card.input.shape.clone();
        let n: usize = shape.iter().product();
        // One profiled run each gives every node's op (cheap on VNNI, seconds on CPUs whose
        // int8 kernels are slow: once per graph).
        let ops = |m: &mut LoadedModel| -> Vec<String> {
            let input = Tensor::zero::<f32>(&shape).unwrap();
            m.profile(&input, 1).unwrap().into_iter().map(|r| r.op).collect()
        };
        let (device_ops, tract_ops) = (ops(&mut table), ops(&mut tract));
        let count = |ops: &[String], op: &str| ops.iter().filter(|o| *o == op).count();
        let eager = count(&tract_ops, "Im2col");
        // 29 in the keypoint graphs (the stem, 19 encoder and 9 upsampling convolutions), 15
        // in the detectors.
        assert!(eager == 29 || eager == 15, "{}: {eager} eager im2col nodes in tract's plan", path.display());
        assert_eq!(count(&device_ops, "TableIm2col"), eager, "{}", path.display());
        assert_eq!(count(&device_ops, "Im2col"), 0, "{}", path.display());
        // The input's and those after each f32 addition: 9 in the keypoint graphs, 6 in the
        // detectors.
        let quantise = count(&tract_ops, "QuantizeLinearU8");
        assert!(quantise == 9 || quantise == 6, "{}: {quantise} quantisations", path.display());
        assert_eq!(count(&device_ops, "QuantizeU8"), quantise, "{}", path.display());
        assert_eq!(count(&device_ops, "QuantizeLinearU8"), 0, "{}", path.display());
        // A flat input, a ramp that saturates, and noise from a fixed seed.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut noise = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let inputs = [
            vec![0.5f32; n],
            (0..n).map(|i| (i % 257) as f32 / 128.0 - 1.0).collect::<Vec<_>>(),
            (0..n).map(|_| noise()).collect::<Vec<_>>(),
        ];
        for (i, data) in inputs.iter().enumerate() {
            let input = Tensor::from_shape(&shape, data).unwrap();
            let want = tract.run(input.clone()).unwrap();
            let got = table.run(input).unwrap();
            assert_eq!(want.len(), got.len());
            for (w, g) in want.iter().zip(got.iter()) {
                assert_eq!(w, g, "{} input {i}: the outputs differ from tract's", path.display());
            }
        }
    }
}
