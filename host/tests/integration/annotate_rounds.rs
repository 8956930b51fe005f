//! `annotate rounds` end to end on a small calibrated synthetic session: round 0 from keypoint
//! files, the fit written as an Ego-Siam set that `dataset check` accepts and whose labels are
//! the fit's reprojections, fine-tuning from an exported model, round 1 through the new model,
//! and a rerun that resumes without training again.

use crate::common;

use common::host;
use egograsp_host::camera::Camera;
use egograsp_host::dataset::egosiam;
use egograsp_host::train::model::NetConfig;
use egograsp_host::train::{self, Mode, TrainConfig, sample::Augment};
use glam::DVec3;

#[test]
fn bootstrap_rounds_fit_write_train_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (session, rig) = common::calibrated_session(d, 5, 4, 960, 540);
    let kp = d.join("kp");
    let (rc, _, err) = host(&["annotate", "synth-keypoints", session.to_str().unwrap(), "--out", kp.to_str().unwrap()]);
    assert_eq!(rc, 0, "{err}");

    // A tiny network's starting weights, exported as a shipped model would be.
    let ck = d.join("tiny-ck");
    let mut cfg = TrainConfig::new(NetConfig::tiny(), Mode::Pairs, 0, 3);
    cfg.val_pairs = 4;
    train::train(&ck, &cfg, &Augment::none(), None, |_, _| {}).unwrap();
    train::export::export_checkpoint(&ck, &d.join("tiny"), 8, 0, &Default::default(), "test").unwrap();

    let out_dir = d.join("rounds");
    let tiny_model = d.join("tiny-int8.onnx");
    let rounds_args = [
        "annotate",
        "rounds",
        session.to_str().unwrap(),
        "--rig",
        rig.to_str().unwrap(),
        "--keypoints",
        kp.to_str().unwrap(),
        "--model",
        tiny_model.to_str().unwrap(),
        // Every round's model runs on all 12 views; in f32, as int8 runs 5-50x slower on x86
        // CPUs without VNNI (CI's kind). Round 1 runs round 0's model-f32.onnx.
        "--precision",
        "f32",
        "--config",
        "tiny",
        "--rounds",
        "1",
        "--steps",
        "3",
        "--pairs-per-step",
        "2",
        "--workers",
        "1",
        "--max-error-px",
        "1000",
        "--out",
        out_dir.to_str().unwrap(),
        "--json",
    ];
    let (rc, out, err) = host(&rounds_args);
    assert_eq!(rc, 0, "{out}{err}");
    let reports: serde_json::Value = serde_json::from_str(&out).unwrap();
    let r0 = &reports[0];
    assert_eq!(reports.as_array().unwrap().len(), 2);
    // Round 0's keypoints are the simulated detector (σ 2 px, 15 % outliers): its median
    // error is a few pixels, and the fit lands within the annotation bounds.
    let det0 = r0["fitted_keypoints"]["median_px"].as_f64().unwrap();
    assert!((0.5..5.0).contains(&det0), "round 0 detector median {det0} px");
    assert_eq!(r0["annotated"], 4);
    let fit0 = r0["fit_median_mm"].as_f64().unwrap();
    assert!(fit0 < 4.0, "round 0 fit median {fit0} mm");
    assert_eq!(r0["training_views"], 12);
    // Round 0's best fits are its own; round 1 keeps, per frame, the better of the two.
    assert_eq!((r0["best_annotated"].as_u64(), r0["best_queued"].as_u64()), (Some(4), Some(0)));
    assert_eq!(reports[1]["best_annotated"], 4);
    assert!(reports[1]["best_median_mm"].as_f64().unwrap() <= fit0 + 1e-9);
    // Round 1 ran the fine-tuned model on every view (its error is whatever three steps of a
    // tiny network give: reported, not bounded).
    assert!(r0["next_model"].as_str().unwrap().ends_with("round-0/model-int8.onnx"));
    // --precision f32: each round ran its model's f32 form.
    assert!(r0["model"].as_str().unwrap().ends_with("tiny-f32.onnx"), "{}", r0["model"]);
    assert!(reports[1]["model"].as_str().unwrap().ends_with("round-0/model-f32.onnx"), "{}", reports[1]["model"]);
    assert!(reports[1]["detector"]["joints"].as_u64().unwrap() > 0);
    for round in 0..2 {
        let n = std::fs::read_dir(out_dir.join(format!("round-{round}/keypoints"))).unwrap().count();
        assert_eq!(n, 12 + 1, "round {round}: 12 keypoint files of the model and the done marker");
        assert!(reports[round]["detector"]["median_px"].as_f64().unwrap() > 0.0);
    }

    // The round's training set: `dataset check` accepts it, and every view's labels are the
    // fit reprojected (3-D in that camera's frame projects onto its 2-D labels).
    let ds = out_dir.join("round-0/dataset");
    let (rc, out, err) = host(&["dataset", "check", ds.to_str().unwrap()]);
    assert_eq!(rc, 0, "{out}{err}");
    let data = egosiam::read(&ds).unwrap();
    assert_eq!(data.info.scene, "annotated");
    assert_eq!(data.frames.len(), 4);
    for f in &data.frames {
        let a: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out_dir.join(format!("round-0/fit/annotations/{:06}.json", f.index))).unwrap(),
        )
        .unwrap();
        for (name, v) in &f.views {
            assert!(v.hand_mask.is_empty() && v.depth.is_empty());
            let cam: &Camera = &v.camera;
            for j in 0..21 {
                let p = cam.project_camera(DVec3::from_array(v.joints_3d_mm[j])).unwrap();
                let l = v.joints_2d_px[j];
                assert!((p.x - l[0]).abs() < 1e-6 && (p.y - l[1]).abs() < 1e-6, "{name} joint {j}");
                assert_eq!(a["joints_2d_px"][name][j][0].as_f64().unwrap(), l[0]);
            }
        }
    }
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("round-0/model-int8.json")).unwrap()).unwrap();
    let data_note = card["provenance"]["data"].as_str().unwrap();
    assert!(data_note.contains("egosiam:") && data_note.contains("round-0/dataset"), "{data_note}");
    assert!(data_note.contains("fine-tuned") && data_note.contains("tiny-f32.onnx"), "{data_note}");

    // A rerun resumes: nothing is trained or exported again, the figures are the same.
    let model_bytes = std::fs::read(out_dir.join("round-0/model-int8.onnx")).unwrap();
    let (rc, out2, err) = host(&rounds_args);
    assert_eq!(rc, 0, "{err}");
    assert_eq!(std::fs::read(out_dir.join("round-0/model-int8.onnx")).unwrap(), model_bytes);
    let again: serde_json::Value = serde_json::from_str(&out2).unwrap();
    assert_eq!(again, reports);
    // γ of the person from the session's keypoints, stored and taken by `annotate fit`.
    let gamma = d.join("gamma.json");
    let (rc, out, err) = host(&[
        "annotate",
        "gamma",
        "--rig",
        rig.to_str().unwrap(),
        "--keypoints",
        kp.to_str().unwrap(),
        "--person",
        "p1",
        "--out",
        gamma.to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("from 4 frames"), "{out}");
    let g: egograsp_host::annotate::gamma::PersonHand =
        serde_json::from_str(&std::fs::read_to_string(&gamma).unwrap()).unwrap();
    assert_eq!((g.person.as_str(), g.frames), ("p1", 4));
    // Each synthetic frame has a hand of its own random scales (0.88 to 1.12): the joint fit lands
    // among them.
    assert!(g.gamma.iter().all(|v| (0.8..1.2).contains(v)), "{:?}", g.gamma);
    let (rc, out, err) = host(&[
        "annotate",
        "fit",
        "--rig",
        rig.to_str().unwrap(),
        "--keypoints",
        kp.to_str().unwrap(),
        "--gamma",
        gamma.to_str().unwrap(),
        "--out",
        d.join("fit-g").to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("4 annotated"), "{out}");

    // A captured session's pairs (`capture pairs` names a with-object image per camera)
    // become Ego-Siam pairs that share the no-object fit's labels, and train as pairs.
    for i in 0..4 {
        let p = session.join(format!("frames/{i:06}.json"));
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        v["with_object"] = serde_json::json!({ "ego": format!("frames/{i:06}_left.png") });
        std::fs::write(&p, v.to_string()).unwrap();
    }
    let pairs_ds = d.join("pairs-ds");
    let (rc, out, err) = host(&[
        "annotate",
        "dataset",
        session.to_str().unwrap(),
        "--rig",
        rig.to_str().unwrap(),
        "--fit",
        out_dir.join("round-0/fit").to_str().unwrap(),
        "--out",
        pairs_ds.to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("16 labelled views"), "{out}");
    let data = egosiam::read(&pairs_ds).unwrap();
    assert_eq!(data.frames.len(), 8, "per frame: left and right in one, the ego pair in another");
    let pair = data.frames.iter().find(|f| f.views.contains_key("with_object")).unwrap();
    assert_eq!(pair.ground_truth, "without_object");
    assert_eq!(pair.views["with_object"].joints_2d_px, pair.views["without_object"].joints_2d_px);
    assert!(pair.views["with_object"].rgb.ends_with("_ego_obj.png"));
    let td = egograsp_host::train::data::TrainData::open(
        &[egograsp_host::train::data::DataSpec::parse(&format!("egosiam:{}", pairs_ds.display())).unwrap()],
        &[],
        0.0,
        1,
    )
    .unwrap();
    assert_eq!(td.sources[0].train.iter().filter(|i| i.is_pair()).count(), 4);
}
