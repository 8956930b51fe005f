//! Training, resume, checkpoint checks, export and the grasp classifier, on the tiny
//! configuration (64x64 crops) so that the whole file runs in a few minutes on 2 cores.

use std::sync::Arc;

use egograsp_host::train::export::{export_net, synthetic_images};
use egograsp_host::train::model::NetConfig;
use egograsp_host::train::{
    self, LogLine, Mode, TrainConfig, TrainError,
    sample::{Augment, AugmentLevel},
};

fn tiny(steps: usize) -> TrainConfig {
    let mut cfg = TrainConfig::new(NetConfig::tiny(), Mode::Pairs, steps, 5);
    cfg.pairs_per_step = 4;
    cfg.learning_rate = 3e-3;
    cfg.warmup_steps = 20;
    cfg.render_size = 128;
    cfg.val_pairs = 32;
    cfg.val_every = steps;
    cfg.checkpoint_every = steps;
    cfg
}

#[test]
fn smoke_training_learns_and_exports_to_matching_onnx() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny(200);
    let aug = train::augment_for(&cfg, Arc::new(Vec::new()));
    let summary = train::train(dir.path(), &cfg, &aug, None, |_, _| {}).unwrap();
    let first = summary.validations.first().unwrap();
    let last = summary.validations.last().unwrap();
    assert_eq!(last.step, 200);
    // Measured with these settings: 0.031 before and 0.103 after 200 steps (PCK at 5 px of
    // the 64 px crop); an untrained network stays near 0.03.
    assert!(
        last.pck5_with_object > first.pck5_with_object + 0.05,
        "PCK {} -> {}",
        first.pck5_with_object,
        last.pck5_with_object
    );
    assert!(
        last.mean_mm_with_object < 0.9 * first.mean_mm_with_object,
        "3-D {} -> {} mm",
        first.mean_mm_with_object,
        last.mean_mm_with_object
    );
    for f in ["config.json", "model.bpk", "optimizer.bpk", "state.json", "metrics.jsonl", "loss.png", "val_pck.png"] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }

    // Export: tract f32 against burn, and the int8 graph in tract.
    let device = burn::tensor::Device::flex();
    let net = train::load_net(dir.path(), &cfg.net, &device).unwrap();
    let calib = synthetic_images(99, 16, 64);
    let check = synthetic_images(98, 6, 64);
    let (f32_bytes, int8_bytes, report) = export_net(&net, &cfg.net, &calib, &check).unwrap();
    eprintln!("{report:?}");
    assert!(report.max_abs_diff_f32 <= 1e-4, "{report:?}");
    // The tiny net's heatmaps are still flat after 200 steps, so their peaks jump under any
    // perturbation: the int8 check here is on the values (the shipped edge model's keypoint
    // difference is in its card). Measured: heatmaps 0.013, pose 0.87 mm, peaks 12 px.
    assert!(report.int8_mean_abs_heatmap_diff < 0.05, "{report:?}");
    assert!(report.int8_mean_pose_diff_mm < 5.0, "{report:?}");
    assert!(int8_bytes.len() * 3 < f32_bytes.len(), "int8 {} vs f32 {}", int8_bytes.len(), f32_bytes.len());
}

#[test]
fn a_skip_network_grown_from_a_plain_export_learns_its_laterals_and_exports() {
    let dir = tempfile::tempdir().unwrap();
    let device = burn::tensor::Device::flex();
    // The parent: a plain tiny network's f32 export, as `train --init FILE.onnx` reads one.
    device.seed(7);
    let parent = egograsp_host::train::model::HandNet::new(&NetConfig::tiny(), &device);
    let calib = synthetic_images(99, 16, 64);
    let check = synthetic_images(98, 6, 64);
    let (bytes, _, _) = export_net(&parent, &NetConfig::tiny(), &calib, &check).unwrap();
    let parent_path = dir.path().join("parent-f32.onnx");
    std::fs::write(&parent_path, bytes).unwrap();
    let mut cfg = tiny(60);
    cfg.net = NetConfig::tiny_skips();
    cfg.init_from = Some(parent_path);
    let run = dir.path().join("run");
    let aug = train::augment_for(&cfg, Arc::new(Vec::new()));
    train::train(&run, &cfg, &aug, None, |_, _| {}).unwrap();
    let net = train::load_net(&run, &cfg.net, &device).unwrap();
    assert_eq!(net.laterals.len(), 3);
    // Each lateral's γ starts at 0; 60 Adam steps at 3e-3 move it by up to 0.18.
    for (i, l) in net.laterals.iter().enumerate() {
        let g = l.bn.gamma.val().into_data().try_to_vec::<f32>().unwrap();
        let moved = g.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(moved > 0.01, "lateral {i}: γ moved only {moved}");
    }
    let (_, _, report) = export_net(&net, &cfg.net, &calib, &check).unwrap();
    assert!(report.max_abs_diff_f32 <= 1e-4, "{report:?}");
    assert!(report.int8_mean_abs_heatmap_diff < 0.05, "{report:?}");
}

#[test]
fn an_interrupted_training_resumes_from_its_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(40);
    cfg.checkpoint_every = 20;
    cfg.val_every = 20;
    let aug = Augment::none();
    cfg.augment = AugmentLevel::None;
    // Stops at step 30: the checkpoint holds step 20, the log has lines up to 30.
    let mut cfg_stop = cfg.clone();
    cfg_stop.checkpoint_every = 20;
    let _ = train::train(dir.path(), &cfg_stop, &aug, Some(30), |_, _| {});
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("state.json")).unwrap()).unwrap();
    assert_eq!(state["step"], 20);
    let mut first_step = None;
    let summary = train::train(dir.path(), &cfg, &aug, None, |step, line| {
        if matches!(line, LogLine::Train { .. }) && first_step.is_none() {
            first_step = Some(step);
        }
    })
    .unwrap();
    assert_eq!(first_step, Some(21));
    assert_eq!(summary.final_step, 40);
    let steps: Vec<usize> = train::read_log(&dir.path().join("metrics.jsonl"))
        .into_iter()
        .filter_map(|l| match l {
            LogLine::Train { step, .. } => Some(step),
            _ => None,
        })
        .collect();
    assert_eq!(steps, (1..=40).collect::<Vec<_>>(), "every step logged once");
}

#[test]
fn mixstyle_and_dsu_train_with_finite_losses_and_change_the_steps_they_touch() {
    let losses = |mixstyle: f64, dsu: f64| {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = tiny(3);
        cfg.augment = AugmentLevel::None;
        cfg.val_pairs = 2;
        cfg.mixstyle = mixstyle;
        cfg.dsu = dsu;
        let mut out = Vec::new();
        train::train(dir.path(), &cfg, &Augment::none(), None, |_, line| {
            if let LogLine::Train { loss, .. } = line {
                out.push(*loss);
            }
        })
        .unwrap();
        let config = std::fs::read_to_string(dir.path().join("config.json")).unwrap();
        (out, config.contains("mixstyle"), config.contains("dsu"))
    };
    let (plain, plain_mix, plain_dsu) = losses(0.0, 0.0);
    let (mixed, mixed_named, _) = losses(1.0, 0.0);
    let (noisy, _, noisy_named) = losses(0.0, 1.0);
    assert_eq!(plain.len(), 3);
    assert!(mixed.iter().chain(&noisy).all(|l| l.is_finite()), "{mixed:?} {noisy:?}");
    // The first step's loss is of the same weights on the same images: changed feature
    // statistics give another loss. (Checkpoints from before the options have no such field.)
    assert!((plain[0] - mixed[0]).abs() > 1e-6, "{plain:?} vs {mixed:?}");
    assert!((plain[0] - noisy[0]).abs() > 1e-6, "{plain:?} vs {noisy:?}");
    assert!(!plain_mix && !plain_dsu && mixed_named && noisy_named);
}

#[test]
fn a_checkpoint_of_another_configuration_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(2);
    cfg.augment = AugmentLevel::None;
    cfg.val_pairs = 2;
    train::train(dir.path(), &cfg, &Augment::none(), None, |_, _| {}).unwrap();
    let device = burn::tensor::Device::flex();
    let err = train::load_net(dir.path(), &NetConfig::edge(), &device).unwrap_err();
    assert!(matches!(err, TrainError::ConfigMismatch { .. }), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("model.bpk") && msg.contains("`tiny`") && msg.contains("`edge`"), "{msg}");
    // A soup averages ONNX exports: a checkpoint folder as --init is refused, naming it.
    let soup = [dir.path().join("other-f32.onnx")];
    let err =
        train::init_net(dir.path(), &soup, 1.0, &cfg.net, &device).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains(&dir.path().display().to_string()) && err.contains("a soup averages"), "{err}");
    let mut other = cfg.clone();
    other.learning_rate = 1e-2;
    let err = train::train(dir.path(), &other, &Augment::none(), None, |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("training settings differ"), "{err}");
}

#[test]
fn validating_a_checkpoint_reproduces_its_logged_figures_and_augmented_images_change_them() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(4);
    cfg.augment = AugmentLevel::None;
    cfg.val_pairs = 8;
    let summary = train::train(dir.path(), &cfg, &Augment::none(), None, |_, _| {}).unwrap();
    let logged = *summary.validations.last().unwrap();
    let seed = train::validation_seed(cfg.seed);
    let clean = train::validate_checkpoint(dir.path(), seed, 8, &Augment::none()).unwrap();
    assert_eq!(clean.step, 4);
    assert!((clean.pck5_with_object - logged.pck5_with_object).abs() < 1e-6, "{clean:?} vs {logged:?}");
    assert!((clean.auc_without_object - logged.auc_without_object).abs() < 1e-6, "{clean:?} vs {logged:?}");
    assert!((clean.mean_mm_with_object - logged.mean_mm_with_object).abs() < 1e-3, "{clean:?} vs {logged:?}");
    // Rotated crops rotate the 3-D targets too: the pose error cannot stay the same.
    let augmented = train::validate_checkpoint(dir.path(), seed, 8, &Augment::standard(Arc::new(Vec::new()))).unwrap();
    assert!((augmented.mean_mm_with_object - clean.mean_mm_with_object).abs() > 1e-3, "{augmented:?}");
    let missing = dir.path().join("missing");
    let err = train::validate_checkpoint(&missing, seed, 8, &Augment::none()).unwrap_err();
    assert!(err.to_string().contains("config.json"), "{err}");
}

#[test]
fn grasp_classifier_separates_the_33_synthetic_grasps() {
    use egograsp::taxonomy::Taxonomy;
    use egograsp_host::train::grasp::{GraspTrainConfig, train_classifier};
    let cfg = GraspTrainConfig {
        taxonomy: Taxonomy::Feix33,
        samples: 3300,
        steps: 400,
        batch: 128,
        hidden: 128,
        learning_rate: 3e-3,
        noise_mm: 8.0,
        theta_sigma_rad: egograsp_host::synth::grasps::THETA_JITTER_RAD,
        builds: false,
        model_share: 0.5,
        seed: 3,
    };
    let (_, report) = train_classifier(&cfg, &[]);
    // Chance is 3 %; measured 0.89 with the shipped settings (33 000 samples, 3000 steps).
    assert!(report.accuracy > 0.6, "accuracy {}", report.accuracy);
    assert_eq!(report.confusion.len(), 33);
    assert_eq!(report.confusion.iter().flatten().sum::<u32>() as usize, report.samples);
}

#[test]
fn grasp_train_refuses_bad_settings_before_writing_anything() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_egograsp-host");
    let out = tmp.path().join("cls");
    for (flag, value, want) in [
        ("--model-share", "1.5", "--model-share must be between 0 and 1, not 1.5"),
        ("--hidden", "0", "--hidden must be at least 1"),
    ] {
        let r = std::process::Command::new(bin)
            .args(["grasp", "train", "--steps", "1", "--samples", "33", "--out"])
            .arg(&out)
            .args([flag, value])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && stderr.contains(want), "{flag} {value}: {stderr}");
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0, "{flag} {value} wrote files");
    }
}

#[test]
fn grasp_train_pools_the_poses_of_several_keypoint_models() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_egograsp-host");
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let a = models.join("edge96-posture-f32.onnx");
    let b = models.join("edge96-soup-f32.onnx");
    let out = tmp.path().join("cls");
    let run = |from: String| {
        std::process::Command::new(bin)
            .args(["grasp", "train", "--steps", "2", "--samples", "33", "--hidden", "8", "--frames", "20", "--out"])
            .arg(&out)
            .args(["--from-model", &from])
            .output()
            .unwrap()
    };
    let r = run(format!("{},{}", a.display(), b.display()));
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let card = egograsp::contract::ModelCard::from_json(&std::fs::read_to_string(tmp.path().join("cls.json")).unwrap())
        .unwrap();
    let data = &card.provenance.data;
    assert!(
        data.contains(&format!("the poses {} and {} estimate on 16 rendered frames", a.display(), b.display())),
        "{data}"
    );
    // 16 training frames per model: pooled, more poses than one model can give.
    let poses: usize = data.rsplit("; ").next().and_then(|s| s.split(' ').next()).and_then(|s| s.parse().ok()).unwrap();
    assert!((17..=32).contains(&poses), "{data}");
    // The held-out figure is the first model's alone: 4 frames.
    let held_out = card.metrics["model_poses_held_out.samples"];
    assert!((1.0..=4.0).contains(&held_out), "{held_out}");
    // A missing model is named, and nothing is written.
    std::fs::remove_file(tmp.path().join("cls.json")).unwrap();
    let missing = tmp.path().join("nope.onnx");
    let r = run(format!("{},{}", a.display(), missing.display()));
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && stderr.contains("nope.onnx"), "{stderr}");
    assert!(!tmp.path().join("cls.json").exists());
}
