//! The shipped detector against renders it never saw: held-out frames (recall, side, hand-free
//! frames) and a hand-free replay clip through the device's `egograsp run`, which must log no
//! event. Small, fixed-seed versions of the figures in docs/detector.md.

use std::path::PathBuf;

use egograsp_host::detect::{self, Source};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn model() -> PathBuf {
    root().join("models/detector-int8.onnx")
}

fn outputs(refine: Option<&detect::Refine>) -> detect::EvalOutputs<'_> {
    detect::EvalOutputs { refine, ..Default::default() }
}

#[test]
fn shipped_detector_on_held_out_renders() {
    // Procedural backdrops (no photographs here): harder and still unseen.
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("hands.csv");
    let s = detect::evaluate_with_overlays(
        &model(),
        &Source::Synthetic { seed: 0x7E57, count: 120, backgrounds: None },
        0.5,
        2,
        &detect::EvalOutputs { hands: Some(&csv), ..Default::default() },
    )
    .unwrap();
    eprintln!("{s:?}");
    // Every labelled hand is a CSV line, its occlusion traced; the hands to find are the
    // occlusion bins' hands, and a hand the tally matched has a box at IoU 0.5 in its line.
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(detect::HANDS_CSV_HEADER.trim_end()));
    let rows: Vec<Vec<f32>> =
        lines.map(|l| l.split(',').map(|v| v.parse::<f32>().unwrap()).collect::<Vec<_>>()).collect();
    let wanted: Vec<&Vec<f32>> = rows.iter().filter(|r| r[6] == 0.0).collect();
    assert_eq!(wanted.len(), s.hands);
    assert!(rows.iter().all(|r| r.len() == 15 && (0.0..=21.0).contains(&r[7])), "{rows:?}");
    assert_eq!(s.recall_by_occlusion.iter().map(|b| b.hands).sum::<usize>(), s.hands);
    let boxed = wanted.iter().filter(|r| r[9] >= 0.5).count();
    assert!(boxed >= (s.recall_iou50 * s.hands as f64).round() as usize, "{boxed} of {}", s.hands);
    let hidden = wanted.iter().filter(|r| r[7] >= 1.0).count();
    assert!(
        hidden * 5 >= s.hands && hidden < s.hands,
        "{hidden} of {} hands have a joint hidden by an object",
        s.hands
    );
    assert!(s.hands >= 80, "{s:?}");
    // Measured with the shipped model (s3 of session 16): recall 0.731, side 0.962, no
    // hand-free frame with a box (s2 before it: 0.657, side 0.99; docs/detector.md); the
    // bounds leave room for other CPUs' rounding, not for a fall back to s2.
    assert!(s.recall_iou50 >= 0.68, "{s:?}");
    assert!(s.side_accuracy >= 0.9, "{s:?}");
    assert!(s.hand_free_frames >= 20 && s.hand_free_frames_with_detection <= 2, "{s:?}");
}

#[test]
fn refined_through_the_keypoint_model_the_boxes_fit_and_the_take_up_level_gates_them() {
    let dir = tempfile::tempdir().unwrap();
    let source = Source::Synthetic { seed: 0x7E57, count: 120, backgrounds: None };
    let raw = detect::evaluate(&model(), &source, 0.5, 2).unwrap();
    let refine = |min_confidence: f32, takeups: Option<PathBuf>| detect::Refine {
        model: root().join("models/edge96-border-int8.onnx"),
        min_confidence,
        passes: 1,
        takeups,
    };
    let csv = dir.path().join("takeups.csv");
    let every =
        detect::evaluate_with_overlays(&model(), &source, 0.5, 2, &outputs(Some(&refine(0.0, Some(csv.clone())))))
            .unwrap();
    let gated = detect::evaluate_with_overlays(&model(), &source, 0.5, 2, &outputs(Some(&refine(0.55, None)))).unwrap();
    eprintln!("raw {raw:?}\nevery {every:?}\ngated {gated:?}");
    // 400 held-out frames with photographs (docs/detector.md, "What the device takes up"):
    // raw 0.779 at mean IoU 0.76; every box refined 0.782 at 0.80; gated at 0.55 0.422 at
    // 0.85. The keypoints' box fits better than the detector's, and the take-up level
    // refuses about half the hands.
    assert_eq!(every.hands, raw.hands);
    assert!((every.recall_iou50 - raw.recall_iou50).abs() <= 0.06, "{every:?} {raw:?}");
    assert!(every.mean_iou >= raw.mean_iou + 0.02, "{every:?} {raw:?}");
    assert!(gated.recall_iou50 <= every.recall_iou50 && gated.recall_iou50 >= 0.2, "{gated:?}");
    assert!(gated.recall_iou50 <= 0.8 * every.recall_iou50, "{gated:?} {every:?}");
    assert_eq!(gated.hand_free_frames_with_detection, 0, "{gated:?}");
    // One CSV line per box the detector gave, each through the keypoint model.
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(detect::TAKEUPS_CSV_HEADER.trim_end()));
    let rows: Vec<Vec<f32>> =
        lines.map(|l| l.split(',').map(|v| v.parse::<f32>().unwrap()).collect::<Vec<_>>()).collect();
    assert!(rows.len() >= raw.hands / 2, "{} rows", rows.len());
    for r in &rows {
        assert_eq!(r.len(), 15);
        assert!(r[9] > 0.0 && r[10] > 0.0 && r[13] > 0.0 && r[14] > 0.0, "{r:?}");
        assert!(r[1] >= 0.5 && r[1] <= 1.0 && (0.0..=1.0).contains(&r[3]), "{r:?}");
        assert!((0.0..=1.0).contains(&r[4]) && (0.0..=1.0).contains(&r[5]), "{r:?}");
    }
    // The hands the gated run found are rows at the take-up level whose keypoints' box fits.
    let fitting = rows.iter().filter(|r| r[3] >= 0.55 && r[5] >= 0.5).count();
    assert!(fitting as f64 >= gated.recall_iou50 * gated.hands as f64 - 0.5, "{fitting} rows");
}

#[test]
fn a_refinement_out_of_range_is_refused_naming_the_model() {
    let source = Source::Synthetic { seed: 1, count: 2, backgrounds: None };
    let keypoints = root().join("models/edge96-border-int8.onnx");
    for (min_confidence, passes) in [(1.5, 1), (0.5, 3), (f32::NAN, 1)] {
        let r = detect::Refine { model: keypoints.clone(), min_confidence, passes, takeups: None };
        let e = detect::evaluate_with_overlays(&model(), &source, 0.5, 1, &outputs(Some(&r))).unwrap_err().to_string();
        assert!(e.contains("edge96-border-int8.onnx") && e.contains("refine"), "{e}");
    }
}

#[test]
fn a_hand_free_clip_logs_no_event() {
    let dir = tempfile::tempdir().unwrap();
    let clip = dir.path().join("clip");
    let info = detect::frames::write_hand_free_clip(
        &clip,
        11,
        8.0,
        10.0,
        2.0,
        &egograsp_host::synth::look::Assets::default(),
        2,
    )
    .unwrap();
    assert_eq!(info.frames.len(), 80);
    let log = dir.path().join("events.jsonl");
    let opts = egograsp::app::RunOptions {
        input: egograsp::app::Input::Replay(clip),
        events: Some(log.clone()),
        print_events: false,
        stats_every_s: 0.0,
        ..egograsp::app::RunOptions::demo(&root()).unwrap()
    };
    let s = egograsp::app::run(&opts).unwrap();
    assert_eq!(s.frames, 80);
    assert_eq!(s.events_total, 0, "{:?}", s.events);
    assert!(s.hand_frames <= 4, "hand on {} of 80 hand-free frames", s.hand_frames);
    assert!(egograsp::events::read_events(&log).unwrap().is_empty());
}

#[test]
fn the_detector_finds_the_hand_of_a_realistic_clip_and_nothing_while_it_is_away() {
    use egograsp::taxonomy::Feix;
    use egograsp_host::synth::clip::{Phase, write_clip};
    let dir = tempfile::tempdir().unwrap();
    // 1 s without the hand, a grasp held 2 s, 1 s without: frames 0-9, 10-29, 30-39 at 10 fps.
    let script = [(1.0, Phase::Absent), (2.0, Phase::Hold(Feix::new(1).unwrap())), (1.0, Phase::Absent)];
    let assets = egograsp_host::synth::look::Assets::default();
    let info = write_clip(dir.path(), 5, &script, 10.0, 640, 480, Some(&assets)).unwrap();
    assert_eq!(info.frames.len(), 40);
    let mut det = egograsp::detector::HandDetector::load(&model(), 0.5).unwrap();
    let mut dets = heapless::Vec::new();
    let (mut held_found, mut away_found) = (0, 0);
    for (i, f) in info.frames.iter().enumerate() {
        let rgb = image::open(dir.path().join(&f.file)).unwrap().to_rgb8();
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        det.detect(egograsp::preprocess::RgbView { data: rgb.as_raw(), width: w, height: h }, &mut dets).unwrap();
        if (10..30).contains(&i) {
            held_found += usize::from(!dets.is_empty());
        } else {
            away_found += usize::from(!dets.is_empty());
        }
    }
    eprintln!("held {held_found}/20 found, away {away_found}/20");
    // Measured with the shipped model: all 20 held frames (procedural backdrops and
    // materials, no photographs here), none of the 20 without the hand (docs/detector.md).
    assert!(held_found >= 16, "found the held hand on {held_found} of 20 frames");
    assert_eq!(away_found, 0, "a hand on {away_found} of 20 frames without one");
}

#[test]
fn detector_train_and_export_give_a_pair_the_device_loads_also_with_a_cropped_upsampling() {
    use egograsp_host::detect::DetTrainConfig;
    use egograsp_host::detect::net::DetConfig;
    let dir = tempfile::tempdir().unwrap();
    // 40 rows: the upsampled stride-16 map has 6 rows and is cropped to the grid's 5, as
    // det-s120's 16 to 15.
    let net = DetConfig { name: "det-tiny-40".into(), input_h: 40, ..DetConfig::tiny() };
    assert_eq!(net.crop(), Some([5, 8]));
    let cfg = DetTrainConfig {
        net,
        seed: 3,
        frames: 12,
        steps: 4,
        batch: 4,
        learning_rate: 1e-3,
        weight_decay: 1e-4,
        val_frames: 4,
        val_every: 2,
        backgrounds: None,
        init_from: None,
        classic_share: 0.0,
        table: 0.0,
        // Not the default quarter: the card must say the run's own share.
        hand_free_share: 0.4,
        off_frame_share: 0.3,
        soup: Vec::new(),
        reg_radius: 1,
        init_other_size: false,
        giou_weight: 0.5,
        reg_weight: 2.0,
        bn_frames: detect::DEFAULT_BN_FRAMES,
        snapshot_every: 2,
    };
    let run = dir.path().join("run");
    let mut lines = 0;
    detect::train(&run, &cfg, 2, |_| lines += 1).unwrap();
    assert!(lines >= 6, "{lines} log lines for 4 steps and 2 validations");
    // Trained again, the finished run resumes from its checkpoint (weights and optimiser read
    // back into the training net) at its last step, and writes nothing.
    let weights = std::fs::read(run.join("model.bpk")).unwrap();
    let mut again = 0;
    detect::train(&run, &cfg, 2, |_| again += 1).unwrap();
    assert_eq!(again, 0, "a finished run took {again} more steps");
    assert!(std::fs::read(run.join("model.bpk")).unwrap() == weights);
    let r = detect::export(&run, &dir.path().join("m/det"), 4, 6, 2, "test").unwrap();
    assert!(r.max_abs_diff_f32_vs_burn < 1e-4, "{r:?}");
    assert!(r.int8_mean_abs_logit_diff.is_finite(), "{r:?}");
    // Snapshots at steps 2 and 4, each a run folder that says where it stopped: the last
    // exports to the run's own graph, the first to other weights.
    let (s2, s4) = (detect::snapshot_dir(&run, 2), detect::snapshot_dir(&run, 4));
    assert!(!detect::snapshot_dir(&run, 3).exists() && !s2.join("optimizer.bpk").exists());
    assert_eq!(std::fs::read_to_string(s2.join("state.json")).unwrap().trim(), r#"{"step":2}"#);
    let graph = |p: &std::path::Path| std::fs::read(p).unwrap();
    let at4 = detect::export(&s4, &dir.path().join("m/snap4"), 4, 6, 2, "test").unwrap();
    assert!(graph(&at4.f32_model) == graph(&r.f32_model), "the step-4 snapshot is not the run's weights");
    let at2 = detect::export(&s2, &dir.path().join("m/snap2"), 4, 6, 2, "test").unwrap();
    assert!(at2.max_abs_diff_f32_vs_burn < 1e-4, "{at2:?}");
    assert!(graph(&at2.f32_model) != graph(&r.f32_model), "the step-2 snapshot has the last weights");
    let card = std::fs::read_to_string(egograsp::model::card_path(&r.f32_model)).unwrap();
    assert!(card.contains("about 40 % hand-free, 10 % with a second"), "{card}");
    assert!(card.contains("30 % of the one-hand frames with the hand beyond the frame's edge"), "{card}");
    assert!(card.contains("a GIoU term of weight 0.5 on the boxes"), "{card}");
    assert!(card.contains("the box term weighted 2 x against the centre maps"), "{card}");
    assert!(card.contains("box size and offset learnt within 1 cell(s) of each centre"), "{card}");
    let frame = vec![90u8; 320 * 240 * 3];
    for path in [&r.f32_model, &r.int8_model] {
        let mut d = egograsp::detector::HandDetector::load(path, 0.5).unwrap();
        assert_eq!(d.input_size(), (64, 40), "{}", path.display());
        assert_eq!(d.card().outputs[0].shape, vec![1, 6, 5, 8], "{}", path.display());
        let mut dets = heapless::Vec::new();
        d.detect(egograsp::preprocess::RgbView { data: &frame, width: 320, height: 240 }, &mut dets).unwrap();
    }
}

#[test]
fn a_training_source_draws_frames_as_the_run_did() {
    // The run's frame mix is honoured: every frame hand-free at a share of 1, none at 0.
    let at = |hand_free_share: f64| {
        let mix = detect::frames::FrameMix { hand_free_share, ..Default::default() };
        let source = Source::Training { seed: 5, count: 16, backgrounds: None, table: 0.0, mix };
        detect::evaluate(&model(), &source, 0.5, 2).unwrap()
    };
    let s = at(1.0);
    assert_eq!((s.frames, s.hands, s.hand_free_frames), (16, 0, 16), "{s:?}");
    let s = at(0.0);
    assert_eq!(s.hand_free_frames, 0, "{s:?}");
    assert!(s.hands >= 12 && s.recall_by_occlusion.iter().map(|b| b.hands).sum::<usize>() == s.hands, "{s:?}");
}
