//! The public-dataset loaders against fixtures written here in each release's on-disk
//! format (GANerated Hands, EgoDexter, FreiHAND, GUN-71): labels mapped to the canonical
//! order and frames, left hands mirrored, corrupt images skipped and counted, malformed
//! files named with the field. Images are synthetic renders, so evaluating the shipped model
//! on them measures the loader's geometry, not a real dataset.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use egograsp::estimate::{HandEstimate, KeypointEstimator};
use egograsp::model::LoadedModel;
use egograsp::skeleton::{FINGERTIPS, NUM_JOINTS};
use egograsp_host::camera::{Camera, Intrinsics};
use egograsp_host::dataset::{self, Kind, egodexter, freihand, ganerated, gun71};
use egograsp_host::eval::{self, PoseSource, Source, Subset};
use egograsp_host::hand::HandGeometry;
use egograsp_host::render::Renderer;
use egograsp_host::rng::Rng;
use egograsp_host::synth::scene;
use egograsp_host::train::sample::{Annotated, synthetic_pair};
use glam::{DMat3, DVec3};

const SEED: u64 = 0x10AD;

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/edge-int8.onnx")
}

fn csv(values: impl IntoIterator<Item = f32>) -> String {
    values.into_iter().map(|v| format!("{v:.6}")).collect::<Vec<_>>().join(",")
}

fn mirrored(a: &Annotated) -> Annotated {
    let mut m = a.clone();
    image::imageops::flip_horizontal_in_place(&mut m.rgb);
    let w = a.rgb.width() as f32;
    for j in 0..NUM_JOINTS {
        m.joints_2d_px[j][0] = w - 1.0 - a.joints_2d_px[j][0];
    }
    if let Some(j3) = m.joints_3d_mm.as_mut() {
        for p in j3.iter_mut() {
            p[0] = -p[0];
        }
    }
    m.left_hand = true;
    m
}

/// GANerated layout: `data/{noObject,withObject}/0001/NNNN_*` with left (mirrored) hands.
fn write_ganerated(root: &Path, count: u64) -> Vec<(Annotated, Annotated)> {
    let mut out = Vec::new();
    for i in 0..count {
        let (w, wo) = synthetic_pair(SEED, i, 256);
        let (w, wo) = (mirrored(&w), mirrored(&wo));
        for (sub, a) in [("withObject", &w), ("noObject", &wo)] {
            let dir = root.join("data").join(sub).join("0001");
            std::fs::create_dir_all(&dir).unwrap();
            let stem = format!("{:04}", i + 1);
            a.rgb.save(dir.join(format!("{stem}_color_composed.png"))).unwrap();
            std::fs::write(dir.join(format!("{stem}_joint2D.txt")), csv(a.joints_2d_px.iter().flatten().copied()))
                .unwrap();
            let j3 = a.joints_3d_mm.unwrap();
            std::fs::write(dir.join(format!("{stem}_joint_pos_global.txt")), csv(j3.iter().flatten().copied()))
                .unwrap();
            std::fs::write(dir.join(format!("{stem}_joint_pos.txt")), csv(vec![0.0; 63])).unwrap();
            std::fs::write(dir.join(format!("{stem}_crop_params.txt")), "1.0,0.0,0.0").unwrap();
        }
        out.push((w, wo));
    }
    out
}

#[test]
fn ganerated_labels_subsets_and_mirrored_left_hands() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = write_ganerated(tmp.path(), 4);
    // A corrupt image with valid labels: read, then skipped and counted at evaluation.
    let dir = tmp.path().join("data/withObject/0001");
    std::fs::write(dir.join("0009_color_composed.png"), b"not a png").unwrap();
    for s in ["joint2D", "joint_pos_global"] {
        std::fs::copy(dir.join(format!("0001_{s}.txt")), dir.join(format!("0009_{s}.txt"))).unwrap();
    }

    assert_eq!(dataset::detect(tmp.path()).unwrap(), Kind::Ganerated);
    let all = ganerated::read(tmp.path(), &[]).unwrap();
    assert_eq!(all.len(), 9);
    let with = ganerated::read(&tmp.path().join("data"), &["withObject"]).unwrap();
    assert_eq!(with.len(), 5);
    assert!(with.iter().all(|l| l.left_hand && l.with_object == Some(true)));
    let first = &with[0];
    for j in 0..NUM_JOINTS {
        for c in 0..2 {
            assert!((first.joints_2d_px[j][c] - frames[0].0.joints_2d_px[j][c]).abs() < 1e-3);
        }
        for c in 0..3 {
            assert!((first.joints_3d_mm[j][c] - frames[0].0.joints_3d_mm.unwrap()[j][c]).abs() < 1e-3);
        }
    }

    // The mirrored left hands score as the right-hand originals do: the model sees them
    // through a mirrored crop.
    let src = Source::parse(&format!("ganerated:{}", tmp.path().display())).unwrap();
    let left = eval::evaluate(&model(), &src, Some(Subset::WithObject)).unwrap();
    let right = eval::evaluate(&model(), &Source::Synthetic { seed: SEED, count: 4, size: 256 }, None).unwrap();
    eprintln!(
        "ganerated left: AUC {:.3} mean {:.2} px {:?} mm; synthetic right: AUC {:.3} mean {:.2} px {:?} mm",
        left.auc_2d, left.mean_2d_px, left.mean_3d_mm, right.auc_2d, right.mean_2d_px, right.mean_3d_mm
    );
    assert_eq!((left.frames, left.skipped_frames), (4, 1));
    assert!((left.mean_2d_px - right.mean_2d_px).abs() < 0.5, "{} vs {}", left.mean_2d_px, right.mean_2d_px);
    assert!((left.auc_2d - right.auc_2d).abs() < 0.02, "{} vs {}", left.auc_2d, right.auc_2d);
    let right_3d = right.mean_3d_mm.unwrap();
    assert!((left.mean_3d_mm.unwrap() - right_3d).abs() < 1.0, "{:?} vs {right_3d}", left.mean_3d_mm);
    assert!(left.auc_2d > 0.6, "AUC {}", left.auc_2d);
    // `eval --frames-out`: one record per scored frame, in the image's own (left-hand) pixels.
    let (again, records) = eval::evaluate_frames(&model(), &src, Some(Subset::WithObject)).unwrap();
    assert_eq!((records.len(), again.auc_2d), (4, left.auc_2d));
    assert!(records.iter().all(|r| r.left_hand && r.predicted_2d_px.len() == NUM_JOINTS));
    let labelled: Vec<[f32; 2]> = records[0].labelled_2d_px.iter().map(|p| p.unwrap()).collect();
    assert_eq!(labelled, first.joints_2d_px.to_vec());
    let per_frame = records.iter().map(|r| r.mean_2d_px).sum::<f32>() / 4.0;
    assert!((per_frame - left.mean_2d_px).abs() < 1e-3, "{per_frame} vs {}", left.mean_2d_px);

    // Without the mirror the same images score far worse: the handedness is used.
    let mut est = KeypointEstimator::new(LoadedModel::load(&model()).unwrap()).unwrap();
    let (mut out, mut scratch) = (HandEstimate::default(), HandEstimate::default());
    let mut err = [0.0f32; 2];
    for (k, flag) in [true, false].into_iter().enumerate() {
        for l in &with[..4] {
            let mut a = l.load().unwrap();
            a.left_hand = flag;
            eval::estimate_frame(&mut est, &a, &mut scratch, &mut out).unwrap();
            for j in 0..NUM_JOINTS {
                let (p, g) = (out.keypoints[j].xy_px, a.joints_2d_px[j]);
                err[k] += ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2)).sqrt() / (4 * NUM_JOINTS) as f32;
            }
        }
    }
    eprintln!("mirrored crop {:.2} px, unmirrored {:.2} px", err[0], err[1]);
    assert!(err[1] > 2.0 * err[0], "mirrored {:.1} px, unmirrored {:.1} px", err[0], err[1]);
}

#[test]
fn ganerated_malformed_labels_name_file_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    write_ganerated(tmp.path(), 1);
    let p = tmp.path().join("data/noObject/0001/0001_joint2D.txt");
    let text = std::fs::read_to_string(&p).unwrap();
    let short: Vec<&str> = text.split(',').take(41).collect();
    std::fs::write(&p, short.join(",")).unwrap();
    let e = ganerated::read(tmp.path(), &[]).unwrap_err().to_string();
    assert!(e.contains("0001_joint2D.txt") && e.contains("has 41 values, expected 42"), "{e}");
    let mut values: Vec<String> = text.split(',').map(str::to_string).collect();
    values[17] = "x1".into();
    std::fs::write(&p, values.join(",")).unwrap();
    let e = ganerated::read(tmp.path(), &[]).unwrap_err().to_string();
    assert!(e.contains("0001_joint2D.txt") && e.contains("joint 8 (") && e.contains(" y") && e.contains("`x1`"), "{e}");
    let e = ganerated::read(&tmp.path().join("data/noObject"), &[]).unwrap_err().to_string();
    assert!(e.contains("noObject") && e.contains("no `noObject/`"), "{e}");
}

#[test]
fn freihand_projection_versions_and_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let rgb = root.join("training/rgb");
    std::fs::create_dir_all(&rgb).unwrap();
    let geometry = HandGeometry::default();
    let (mut xyz, mut ks, mut truth) = (String::from("["), String::from("["), Vec::new());
    let n = 3usize;
    for s in 0..n {
        let mut rng = Rng::derive(SEED, s as u64);
        let moment = scene::sample_moment(&geometry, None, &mut rng);
        let cam = moment.crop_camera(224, 224);
        let view = scene::render_view(&Renderer::new(cam), &moment.scene(true), &moment.joints_mm);
        // Versions 0 and 1 of each sample (the release's backgrounds); sample 2 has only 0.
        for version in 0..if s == 2 { 1 } else { 2 } {
            image::DynamicImage::ImageRgb8(view.render.rgb.clone())
                .save(rgb.join(format!("{:08}.jpg", version * n + s)))
                .unwrap();
        }
        let k = &cam.intrinsics;
        let pts: Vec<String> = view
            .joints_3d_mm
            .iter()
            .map(|p| format!("[{:.9}, {:.9}, {:.9}]", p.x / 1000.0, p.y / 1000.0, p.z / 1000.0))
            .collect();
        let sep = if s + 1 < n { ", " } else { "]" };
        write!(xyz, "[{}]{sep}", pts.join(", ")).unwrap();
        write!(ks, "[[{}, 0.0, {}], [0.0, {}, {}], [0.0, 0.0, 1.0]]{sep}", k.fx, k.cx, k.fy, k.cy).unwrap();
        truth.push(view.joints_2d_px);
    }
    std::fs::write(root.join("training_xyz.json"), &xyz).unwrap();
    std::fs::write(root.join("training_K.json"), &ks).unwrap();

    assert_eq!(dataset::detect(root).unwrap(), Kind::FreiHand);
    let images = freihand::read(root).unwrap();
    assert_eq!(images.len(), 5);
    assert!(images[3].image.ends_with("00000003.jpg"));
    for (i, l) in images.iter().enumerate() {
        assert!(!l.left_hand);
        for (j, t) in truth[i % n].iter().enumerate() {
            let d = ((l.joints_2d_px[j][0] as f64 - t.x).powi(2) + (l.joints_2d_px[j][1] as f64 - t.y).powi(2)).sqrt();
            assert!(d < 0.01, "image {i} joint {j}: {d} px from the rendered projection");
        }
    }
    let r = eval::evaluate(&model(), &Source::FreiHand(root.to_path_buf()), None).unwrap();
    eprintln!("freihand: AUC {:.3} mean {:.2} px {:?} mm", r.auc_2d, r.mean_2d_px, r.mean_3d_mm);
    assert_eq!(r.frames, 5);
    assert!(r.auc_2d > 0.5, "AUC {}", r.auc_2d);
    let e = eval::evaluate(&model(), &Source::FreiHand(root.to_path_buf()), Some(Subset::NoObject)).unwrap_err();
    assert!(e.to_string().contains("no noObject/withObject subsets"), "{e}");

    std::fs::write(root.join("training_K.json"), "[[[1, 0, 0], [0, 1, 0], [0, 0, 1]]]").unwrap();
    let e = freihand::read(root).unwrap_err().to_string();
    assert!(e.contains("training_K.json") && e.contains("has 1 matrices but training_xyz.json has 3"), "{e}");
    std::fs::write(root.join("training_K.json"), &ks).unwrap();
    std::fs::write(root.join("training_xyz.json"), xyz.replacen("[[", "[[[0, 0, -1], ", 1)).unwrap();
    let e = freihand::read(root).unwrap_err().to_string();
    assert!(e.contains("training_xyz.json") && e.contains("[0]") && e.contains("22 joints"), "{e}");
}

/// EgoDexter layout with mirrored (left) hands rendered through the release's colour camera.
#[test]
fn egodexter_fingertips_through_the_release_cameras() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("EgoDexter/data/Desk");
    std::fs::create_dir_all(seq.join("color")).unwrap();
    let [fx, fy, cx, cy] = egodexter::COLOUR_INTRINSICS;
    // Rendered with the principal point mirrored, so that the flipped image is exactly the
    // mirrored hand seen by the release's camera.
    let k =
        Intrinsics { width: 640, height: 480, fx, fy, cx: 639.0 - cx, cy, k1: 0.0, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0 };
    let m = egodexter::COLOUR_FROM_DEPTH;
    let r = DMat3::from_cols_array(&[m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1], m[0][2], m[1][2], m[2][2]]);
    let t = DVec3::new(m[0][3], m[1][3], m[2][3]);
    let depth_from_colour = |p: DVec3| r.inverse() * (p - t);
    let geometry = HandGeometry::default();
    let (mut lines, mut truth) = (String::new(), Vec::new());
    for i in 0..4u64 {
        let mut rng = Rng::derive(SEED + 1, i);
        let moment = scene::sample_moment(&geometry, None, &mut rng);
        let centre = moment.joints_mm.iter().copied().sum::<DVec3>() / NUM_JOINTS as f64;
        let cam = Camera::look_at(k, DVec3::ZERO, centre, DVec3::NEG_Y);
        let view = scene::render_view(&Renderer::new(cam), &moment.scene(true), &moment.joints_mm);
        let mut img = view.render.rgb.clone();
        image::imageops::flip_horizontal_in_place(&mut img);
        img.save(seq.join(format!("color/image_{i:05}_color.png"))).unwrap();
        let mut tips = Vec::new();
        for (n, &j) in FINGERTIPS.iter().enumerate() {
            let c = view.joints_3d_mm[j];
            if i == 1 && n == 0 {
                tips.push("0, 0, 0".to_string()); // thumb not annotated
                continue;
            }
            let d = depth_from_colour(DVec3::new(-c.x, c.y, c.z));
            tips.push(format!("{:.5}, {:.5}, {:.5}", d.x, d.y, d.z));
        }
        lines.push_str(&format!("{}; \n", tips.join("; ")));
        truth.push(view.joints_2d_px.map(|p| [639.0 - p.x, p.y]));
    }
    std::fs::write(seq.join("color/image_00004_color.png"), b"truncated").unwrap();
    lines.push_str("0, 0, 0; 0, 0, 0; 0, 0, 0; 0, 0, 0; 0, 0, 0; \n");
    std::fs::write(seq.join(egodexter::ANNOTATION_3D), &lines).unwrap();

    assert_eq!(dataset::detect(tmp.path()).unwrap(), Kind::EgoDexter);
    let images = egodexter::read(tmp.path()).unwrap();
    assert_eq!(images.len(), 5);
    assert_eq!(images[1].labelled_2d_count(), 4);
    assert!(!images[1].labelled_2d[FINGERTIPS[0]] && images[0].labelled_2d[FINGERTIPS[0]]);
    assert_eq!(images[4].labelled_2d_count(), 0);
    for (i, l) in images.iter().take(4).enumerate() {
        assert!(l.left_hand && !l.labelled_2d[0]);
        for &j in FINGERTIPS.iter().filter(|&&j| l.labelled_2d[j]) {
            let d = ((l.joints_2d_px[j][0] as f64 - truth[i][j][0]).powi(2)
                + (l.joints_2d_px[j][1] as f64 - truth[i][j][1]).powi(2))
            .sqrt();
            assert!(d < 0.01, "image {i} tip {j}: {d} px from the rendered projection");
        }
    }

    // Fingertips only: the crop comes from the device's detection, 3-D errors after
    // centroid alignment, and only the fingertips are scored.
    let r = eval::evaluate(&model(), &Source::EgoDexter(tmp.path().to_path_buf()), None).unwrap();
    eprintln!("egodexter: AUC {:.3} mean {:.2} px {:?} mm", r.auc_2d, r.mean_2d_px, r.mean_3d_mm);
    assert_eq!((r.frames, r.skipped_frames), (4, 1));
    for j in 0..NUM_JOINTS {
        assert_eq!(r.per_joint_2d_px[j].is_some(), FINGERTIPS.contains(&j), "joint {j}");
        assert_eq!(r.per_joint_3d_mm[j].is_some(), FINGERTIPS.contains(&j), "joint {j}");
    }
    assert!(r.mean_2d_px < 30.0, "fingertips {:.1} px off", r.mean_2d_px);
    assert!(r.mean_3d_mm.unwrap() < 40.0, "fingertips {:?} mm off", r.mean_3d_mm);

    let broken = lines.replacen("; ", "; 1.5e, ", 1);
    std::fs::write(seq.join(egodexter::ANNOTATION_3D), broken).unwrap();
    let e = egodexter::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains(egodexter::ANNOTATION_3D) && e.contains("line 1"), "{e}");
    std::fs::write(seq.join(egodexter::ANNOTATION_3D), lines.lines().take(3).collect::<Vec<_>>().join("\n")).unwrap();
    let e = egodexter::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("has 3 annotation lines for 5 images"), "{e}");
}

#[test]
fn gun71_classes_feix_subset_and_grasp_eval() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("Subject1/mug");
    std::fs::create_dir_all(&dir).unwrap();
    let mut feix_labelled = 0;
    for i in 0..4u64 {
        let (w, _) = synthetic_pair(SEED + 2, i, 256);
        let class = w.feix.unwrap().number();
        image::DynamicImage::ImageRgb8(w.rgb).save(dir.join(format!("G{class:02}_{i:03}.jpg"))).unwrap();
        feix_labelled += 1;
    }
    let (w, _) = synthetic_pair(SEED + 2, 9, 256);
    image::DynamicImage::ImageRgb8(w.rgb).save(dir.join("G40_009.jpg")).unwrap();
    std::fs::write(dir.join("G05_010.jpg"), b"\xff\xd8\xff garbage").unwrap();

    assert_eq!(dataset::detect(tmp.path()).unwrap(), Kind::Gun71);
    let images = gun71::read(tmp.path()).unwrap();
    assert_eq!(images.len(), 6);
    assert_eq!(images.iter().filter(|(l, _)| l.feix.is_some()).count(), feix_labelled + 1);
    assert!(images.iter().any(|(l, c)| *c == 40 && l.feix.is_none()));

    let stats = dataset::check_public(Kind::Gun71, tmp.path()).unwrap();
    assert_eq!((stats.images, stats.undecodable.len()), (6, 1));
    assert!(stats.undecodable[0].contains("G05_010.jpg"), "{:?}", stats.undecodable);

    let cls = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/grasp-feix33.onnx");
    let src = Source::Gun71(tmp.path().to_path_buf());
    let r = eval::grasp_evaluate(Some(&model()), &cls, &src, None, PoseSource::Model).unwrap();
    eprintln!("gun71: 33-class {:?} 17-class {}", r.accuracy_33, r.accuracy_17);
    assert_eq!((r.frames, r.skipped_frames, r.outside_feix_frames), (feix_labelled, 1, 1));
    assert_eq!((r.search_frames, r.label_crop_frames, r.detector_frames), (feix_labelled, 0, 0));
    let e = eval::grasp_evaluate(None, &cls, &src, None, PoseSource::Model).unwrap_err().to_string();
    assert!(e.contains("keypoint model is needed"), "{e}");

    std::fs::write(dir.join("mug_001.jpg"), b"").unwrap();
    let e = gun71::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("mug_001.jpg") && e.contains("does not start with a grasp class"), "{e}");
    std::fs::remove_file(dir.join("mug_001.jpg")).unwrap();
    std::fs::write(dir.join("G51_001.jpg"), b"").unwrap();
    let e = gun71::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("class 51 is not a GUN-71 class"), "{e}");
}

/// The realistic validation set's GUN-71 layout adds `NAME_gt.json` beside `NAME_rgb.jpg`:
/// its joints crop the hand for the keypoint model, and `--poses labels` hands its 3-D joints
/// to the classifier directly.
#[test]
fn gun71_label_files_give_joints_crops_and_labelled_poses() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("Subject3");
    std::fs::create_dir_all(&dir).unwrap();
    // The little finger as the realistic set names it.
    let names: Vec<String> =
        egograsp::skeleton::JOINT_NAMES.iter().map(|n| format!("\"{}\"", n.replace("little", "pinky"))).collect();
    let n = 12u64;
    let mut truth = Vec::new();
    for i in 0..n {
        let (w, _) = synthetic_pair(SEED + 5, i, 256);
        let class = w.feix.unwrap().number();
        let stem = format!("G{class:02}_S3_{i:04}");
        image::DynamicImage::ImageRgb8(w.rgb.clone()).save(dir.join(format!("{stem}_rgb.jpg"))).unwrap();
        let j2: Vec<String> = w.joints_2d_px.iter().map(|p| format!("[{}, {}]", p[0], p[1])).collect();
        let j3: Vec<String> =
            w.joints_3d_mm.unwrap().iter().map(|p| format!("[{}, {}, {}]", p[0], p[1], p[2])).collect();
        let json = format!(
            r#"{{"handedness": "right", "joint_names": [{}], "joints_2d": [{}], "joints_3d_cam_mm": [{}], "in_image": [{}], "grasp": {{"feix_id": {class}}}}}"#,
            names.join(", "),
            j2.join(", "),
            j3.join(", "),
            w.in_view.iter().map(|&v| if v { "1" } else { "0" }).collect::<Vec<_>>().join(", ")
        );
        std::fs::write(dir.join(format!("{stem}_gt.json")), json).unwrap();
        truth.push(w);
    }
    // One frame without its label file: the release's layout, still read.
    let (w, _) = synthetic_pair(SEED + 5, n, 256);
    let class = w.feix.unwrap().number();
    image::DynamicImage::ImageRgb8(w.rgb).save(dir.join(format!("G{class:02}_S3_9999_rgb.jpg"))).unwrap();

    let images = gun71::read(tmp.path()).unwrap();
    assert_eq!(images.len(), n as usize + 1);
    let labelled: Vec<_> = images.iter().filter(|(l, _)| l.labelled_2d_count() > 0).collect();
    assert_eq!(labelled.len(), n as usize);
    for (l, _) in &labelled {
        // G{class}_S3_{i}_rgb.jpg: the frame's index in `truth` (paths sort by class first).
        let name = l.image.file_name().unwrap().to_string_lossy().to_string();
        let w = &truth[name.split('_').nth(2).unwrap().parse::<usize>().unwrap()];
        assert!(!l.left_hand);
        assert_eq!(l.labelled_3d, [true; NUM_JOINTS]);
        for j in 0..NUM_JOINTS {
            assert_eq!(l.labelled_2d[j], w.in_view[j]);
            assert!((l.joints_2d_px[j][0] - w.joints_2d_px[j][0]).abs() < 1e-3);
            assert!((l.joints_3d_mm[j][2] - w.joints_3d_mm.unwrap()[j][2]).abs() < 1e-3);
        }
    }

    let cls = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/grasp-feix33.onnx");
    let src = Source::Gun71(tmp.path().to_path_buf());
    // Labelled poses: only the labelled frames are scored, and the classifier on true poses
    // is right far above chance (3 %); it scores 0.9 on held-out true poses (its card).
    let by_labels = eval::grasp_evaluate(None, &cls, &src, None, PoseSource::Labels).unwrap();
    eprintln!("labelled poses: 33-class {:?} 17-class {}", by_labels.accuracy_33, by_labels.accuracy_17);
    assert_eq!((by_labels.frames, by_labels.unlabelled_pose_frames), (n as usize, 1));
    assert_eq!((by_labels.model.as_str(), by_labels.label_crop_frames), ("labels", 0));
    assert!(by_labels.accuracy_33.unwrap() >= 0.6, "{:?}", by_labels.accuracy_33);
    let det = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/detector-int8.onnx");
    let e = eval::grasp_evaluate(None, &cls, &src, Some((&det, 0.5)), PoseSource::Labels).unwrap_err().to_string();
    assert!(e.contains("--detector") && e.contains("--poses labels"), "{e}");
    // The model's poses: labelled frames are cropped on their labels, the other searched.
    let by_model = eval::grasp_evaluate(Some(&model()), &cls, &src, None, PoseSource::Model).unwrap();
    assert_eq!((by_model.frames, by_model.label_crop_frames, by_model.search_frames), (n as usize + 1, n as usize, 1));
    // The keypoint estimate also scores as 2-D and 3-D errors on these frames.
    let r = eval::evaluate(&model(), &src, None).unwrap();
    assert_eq!(r.frames, n as usize);
    assert!(r.mean_2d_px < 15.0 && r.mean_3d_mm.unwrap() < 30.0, "{:.1} px {:?} mm", r.mean_2d_px, r.mean_3d_mm);

    // A broken label file names itself and its field.
    let gt = dir.join(
        std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .find(|f| f.to_string_lossy().ends_with("_gt.json"))
            .unwrap(),
    );
    let good = std::fs::read_to_string(&gt).unwrap();
    std::fs::write(&gt, good.replacen(r#""handedness": "right""#, r#""handedness": "both""#, 1)).unwrap();
    let e = gun71::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains(&*gt.to_string_lossy()) && e.contains("handedness") && e.contains("`both`"), "{e}");
    std::fs::write(&gt, good.replacen("\"wrist\", ", "", 1)).unwrap();
    let e = gun71::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("joint_names") && e.contains("canonical"), "{e}");
    std::fs::write(&gt, good.replacen(r#""joints_2d": ["#, r#""joints_2d": [[0.0, 0.0], "#, 1)).unwrap();
    let e = gun71::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("joints_2d") && e.contains("22 joints, expected 21"), "{e}");
    std::fs::write(&gt, &good[..good.len() / 2]).unwrap();
    let e = gun71::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains(&*gt.to_string_lossy()) && e.contains("JSON"), "{e}");
}

#[test]
fn dataset_check_cli_reports_public_formats_and_names_bad_folders() {
    let tmp = tempfile::tempdir().unwrap();
    write_ganerated(tmp.path(), 2);
    std::fs::write(tmp.path().join("data/noObject/0001/0002_color_composed.png"), b"junk").unwrap();
    let bin = env!("CARGO_BIN_EXE_egograsp-host");
    let out = std::process::Command::new(bin).args(["dataset", "check"]).arg(tmp.path()).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout} {}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("ganerated (4 images)") && stdout.contains("256x256 x3"), "{stdout}");
    assert!(stdout.contains("left hands: 4") && stdout.contains("1 images do not decode"), "{stdout}");
    let empty = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(bin).args(["dataset", "check"]).arg(empty.path()).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("is none of the formats"), "{stderr}");
}

/// `eval --record-card NAME` and `grasp eval --record-card NAME`: the report's figures go
/// into the card under the name, every other field and figure stays, the card still loads,
/// and nothing is left half-written.
#[test]
fn evaluations_record_their_figures_in_the_card_and_keep_the_rest() {
    let tmp = tempfile::tempdir().unwrap();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    for f in ["edge-int8.onnx", "edge-int8.json", "grasp-feix33.onnx", "grasp-feix33.json"] {
        std::fs::copy(repo.join(f), tmp.path().join(f)).unwrap();
    }
    let (model, cls) = (tmp.path().join("edge-int8.onnx"), tmp.path().join("grasp-feix33.onnx"));
    let read = |p: &Path| -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap() };
    let before = read(&tmp.path().join("edge-int8.json"));

    let src = Source::Synthetic { seed: SEED, count: 3, size: 256 };
    let r = eval::evaluate(&model, &src, Some(Subset::NoObject)).unwrap();
    let card = eval::record_in_card(&model, &eval::keypoint_metrics("check_set", &r)).unwrap();
    assert_eq!(card, tmp.path().join("edge-int8.json"));
    let after = read(&card);
    let (b, a) = (before.as_object().unwrap(), after.as_object().unwrap());
    assert_eq!(b.keys().collect::<Vec<_>>(), a.keys().collect::<Vec<_>>());
    for (k, v) in b.iter().filter(|(k, _)| *k != "metrics") {
        assert_eq!(&a[k], v, "field {k} changed");
    }
    let (bm, am) = (b["metrics"].as_object().unwrap(), a["metrics"].as_object().unwrap());
    for (k, v) in bm {
        assert_eq!(&am[k], v, "metric {k} changed");
    }
    assert_eq!(am.len(), bm.len() + 5, "{am:?}");
    let got = |k: &str| am[&format!("check_set.no_object.{k}")].as_f64().unwrap();
    assert_eq!(got("auc_2d_0_30px"), f64::from(r.auc_2d));
    assert_eq!(got("mean_2d_px"), f64::from(r.mean_2d_px));
    assert_eq!(got("mean_3d_mm"), f64::from(r.mean_3d_mm.unwrap()));
    assert_eq!(got("frames"), 3.0);
    assert!(got("auc_2d_0_30px") > 0.5, "{}", got("auc_2d_0_30px"));
    // Recording again under the same name replaces the figures rather than adding any.
    eval::record_in_card(&model, &eval::keypoint_metrics("check_set", &r)).unwrap();
    assert_eq!(read(&card), after);
    LoadedModel::load(&model).unwrap();

    let g = eval::grasp_evaluate(
        Some(&model),
        &cls,
        &Source::Synthetic { seed: SEED, count: 3, size: 256 },
        None,
        PoseSource::Model,
    );
    let g = g.unwrap();
    let card = eval::record_in_card(&cls, &eval::grasp_metrics("check_set", &g)).unwrap();
    let gm = read(&card)["metrics"].clone();
    assert_eq!(gm["check_set.accuracy_17"].as_f64(), Some(f64::from(g.accuracy_17)));
    assert_eq!(gm["check_set.accuracy_33"].as_f64(), g.accuracy_33.map(f64::from));
    assert_eq!(gm["check_set.frames"].as_f64(), Some(g.frames as f64));
    let names: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 4, "a temporary file was left: {names:?}");

    for bad in ["", "a.b", "x y", "ü"] {
        let e = eval::check_record_name(bad).unwrap_err().to_string();
        assert!(e.contains("--record-card") && e.contains("letters, digits"), "{e}");
    }
    // A card that is not there is named, and nothing is created in its place.
    std::fs::remove_file(tmp.path().join("grasp-feix33.json")).unwrap();
    let e = eval::record_in_card(&cls, &eval::grasp_metrics("check_set", &g)).unwrap_err().to_string();
    assert!(e.contains("grasp-feix33.json"), "{e}");
    assert!(!tmp.path().join("grasp-feix33.json").exists());
}

#[test]
fn eval_crop_scale_widens_the_labels_square_about_its_centre_and_costs_accuracy() {
    // The crop: the same centre, a side 1.6x as long.
    let (with, _) = synthetic_pair(SEED, 0, 256);
    let (base, wide) = (eval::gt_crop(&with, 96), eval::gt_crop_scaled(&with, 96, 1.6));
    assert!((wide.linear[0][0] / base.linear[0][0] - 1.6).abs() < 1e-5, "{wide:?} against {base:?}");
    let centre = |t: &egograsp::heatmap::CropTransform| {
        let c = 47.5;
        [
            t.linear[0][0] * c + t.linear[0][1] * c + t.translation[0],
            t.linear[1][0] * c + t.linear[1][1] * c + t.translation[1],
        ]
    };
    let (cb, cw) = (centre(&base), centre(&wide));
    assert!((cb[0] - cw[0]).abs() < 1e-3 && (cb[1] - cw[1]).abs() < 1e-3, "{cb:?} against {cw:?}");

    // Scale 1 is the plain evaluation; a wider square puts the hand smaller in the input.
    let src = Source::Synthetic { seed: SEED, count: 4, size: 256 };
    let (plain, _) = eval::evaluate_frames(&model(), &src, None).unwrap();
    let (one, _) = eval::evaluate_frames_framed(&model(), &src, None, 1.0).unwrap();
    assert_eq!((one.auc_2d, one.mean_2d_px), (plain.auc_2d, plain.mean_2d_px));
    let (wider, _) = eval::evaluate_frames_framed(&model(), &src, None, 1.6).unwrap();
    eprintln!("crop scale 1: {:.2} px, 1.6: {:.2} px", plain.mean_2d_px, wider.mean_2d_px);
    assert!(wider.mean_2d_px > plain.mean_2d_px + 1.0, "{} against {}", wider.mean_2d_px, plain.mean_2d_px);
    // The report says so, and only when it is not the training framing.
    assert!(serde_json::to_value(&plain).unwrap().get("crop_scale").is_none());
    assert_eq!(serde_json::to_value(&wider).unwrap()["crop_scale"], serde_json::json!(1.6f32));
    for bad in [0.0, -1.0, f32::NAN] {
        let e = eval::evaluate_frames_framed(&model(), &src, None, bad).unwrap_err();
        assert!(e.to_string().contains("--crop-scale"), "{e}");
    }
}
