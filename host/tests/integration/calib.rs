//! Calibration from ArUco targets and annotation of calibrated sessions: detection, marker
//! and cube pose on the synthetic rig (the issue's figures, held as regression bounds),
//! detection through photographic degradations (perspective, lighting gradient, blur, noise,
//! JPEG), intrinsics and rig sessions on disk, printable targets, the hand-model fit of a
//! calibrated session, and the commands' output and errors.

use std::path::Path;

use crate::common;

use common::host;

use egograsp_host::aruco::DictionaryName;
use egograsp_host::calib::bench::rig_benchmark;
use egograsp_host::calib::pose::homography_dlt;
use egograsp_host::markers::{DetectorParams, detect};
use glam::{DVec2, DVec3};
use image::{GrayImage, Luma};

#[test]
fn rig_markers_and_cube_poses_meet_the_calibration_targets() {
    // Two rig frames, six 1280x720 views with σ 2 noise.
    let r = rig_benchmark(2, 2, 1280, 720, 8, Default::default());
    eprintln!("{r:?}");
    assert!(r.readable_markers >= 20, "{r:?}");
    assert_eq!(r.readable_detected, r.readable_markers, "every readable marker found");
    assert_eq!(r.wrong_ids, 0);
    assert_eq!((r.clutter_views, r.clutter_false_ids), (16, 0), "no marker where there is none");
    assert!(r.corner_error_mean_px <= 0.2 && r.corner_error_p99_px <= 0.5, "{r:?}");
    assert_eq!(r.cube_poses, r.views, "a cube pose in every view");
    assert!(r.cube_translation_median_mm <= 1.0 && r.cube_rotation_median_deg <= 0.2, "{r:?}");
}

/// A marker photographed: projected through a homography with 4x4 supersampling onto a
/// white card, under a lighting gradient, blurred, with sensor noise and JPEG at quality 75.
fn photographed(id: usize, quad: [DVec2; 4], seed: u64) -> (GrayImage, [DVec2; 4]) {
    let dict = DictionaryName::Dict6x6_250.dictionary();
    let cells = dict.size + 2;
    // The marker's outer square (cells units, with a 1.5-cell white card around it).
    let unit = [DVec2::new(0.0, 0.0), DVec2::new(1.0, 0.0), DVec2::new(1.0, 1.0), DVec2::new(0.0, 1.0)];
    let h = homography_dlt(&quad, &unit).unwrap();
    let (w, ht) = (640u32, 480u32);
    let mut rng = egograsp_host::rng::Rng::derive(seed, 0);
    let mut img = GrayImage::new(w, ht);
    for y in 0..ht {
        for x in 0..w {
            let mut acc = 0.0;
            for s in 0..16 {
                let p = DVec2::new(x as f64 - 0.375 + 0.25 * (s % 4) as f64, y as f64 - 0.375 + 0.25 * (s / 4) as f64);
                let q = h * p.extend(1.0);
                let (u, v) = (q.x / q.z, q.y / q.z);
                let card = (-0.2..1.2).contains(&u) && (-0.2..1.2).contains(&v);
                let white = if (0.0..1.0).contains(&u) && (0.0..1.0).contains(&v) {
                    let (col, row) = ((u * cells as f64) as usize, (v * cells as f64) as usize);
                    dict.cell_white(id, row, col)
                } else {
                    card
                };
                acc += if white {
                    215.0
                } else if card {
                    30.0
                } else {
                    95.0
                };
            }
            // Light falls off across the frame: 100 % at the left, 55 % at the right.
            let light = 1.0 - 0.45 * x as f64 / w as f64;
            img.put_pixel(x, y, Luma([((acc / 16.0) * light).clamp(0.0, 255.0) as u8]));
        }
    }
    let mut img = image::imageops::blur(&img, 0.9);
    for p in img.pixels_mut() {
        let n = (rng.f64() + rng.f64() + rng.f64() - 1.5) * 2.0 * 2.0;
        p.0[0] = (f64::from(p.0[0]) + n).clamp(0.0, 255.0) as u8;
    }
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 75).encode_image(&img).unwrap();
    let img = image::load_from_memory(&jpeg).unwrap().to_luma8();
    // Corners: the outer square's corners are the quad (pixel centres at integers).
    (img, quad)
}

#[test]
fn markers_survive_perspective_gradient_blur_noise_and_jpeg() {
    let dict = DictionaryName::Dict6x6_250.dictionary();
    let quads = [
        [DVec2::new(200.0, 120.0), DVec2::new(420.0, 150.0), DVec2::new(400.0, 360.0), DVec2::new(180.0, 330.0)],
        // Strong perspective, 35-50 px sides.
        [DVec2::new(300.0, 200.0), DVec2::new(345.0, 210.0), DVec2::new(340.0, 240.0), DVec2::new(302.0, 236.0)],
        // Turned by about 120°.
        [DVec2::new(400.0, 300.0), DVec2::new(330.0, 380.0), DVec2::new(250.0, 310.0), DVec2::new(320.0, 230.0)],
    ];
    let mut worst: f64 = 0.0;
    for (i, quad) in quads.iter().enumerate() {
        let id = [23, 124, 203][i];
        let (img, truth) = photographed(id, *quad, i as u64);
        let found = detect(&img, &dict, None, &DetectorParams::default());
        assert_eq!(found.len(), 1, "case {i}: {found:?}");
        assert_eq!(found[0].id, id, "case {i}");
        for (c, t) in found[0].corners_px.iter().zip(&truth) {
            worst = worst.max((*c - *t).length());
        }
    }
    eprintln!("worst corner error through the degradations: {worst:.3} px");
    assert!(worst < 0.6, "{worst}");
}

fn write_k(path: &Path, k: &egograsp_host::camera::Intrinsics) {
    let file = egograsp_host::calib::IntrinsicsFile::from_intrinsics(k);
    std::fs::write(path, serde_json::to_string(&file).unwrap()).unwrap();
}

#[test]
fn commands_print_detections_poses_and_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A rig view and its camera.
    let opts = egograsp_host::synth::run::SynthOptions::rig(d.join("rig"), 4, 1, 1280, 720);
    egograsp_host::synth::run::synth(&opts, &|| {}).unwrap();
    let view = d.join("rig/frames/000000_left.png");
    let frame: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("rig/frames/000000.json")).unwrap()).unwrap();
    let k: egograsp_host::camera::Intrinsics =
        serde_json::from_value(frame["views"]["left"]["camera"]["intrinsics"].clone()).unwrap();
    let kpath = d.join("K.json");
    write_k(&kpath, &k);
    let (view_s, k_s, cube_s) = (view.to_str().unwrap(), kpath.to_str().unwrap(), d.join("rig/cube.json"));
    let cube_s = cube_s.to_str().unwrap();

    let (rc, out, err) = host(&["aruco", "detect", view_s, "--dict", "DICT_6X6_250", "--json"]);
    assert_eq!(rc, 0, "{err}");
    let list: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
    assert!(list.len() >= 4, "{out}");
    for m in &list {
        assert!(m["id"].as_u64().unwrap() < 24 && m["corners"].as_array().unwrap().len() == 4, "{m}");
        assert_eq!(m.as_object().unwrap().len(), 2, "exactly id and corners: {m}");
    }
    let overlay = d.join("overlay.png");
    let (rc, out, _) = host(&["aruco", "detect", view_s, "--overlay", overlay.to_str().unwrap()]);
    assert_eq!(rc, 0);
    assert!(out.contains("top-left") && image::open(&overlay).is_ok());

    let (rc, out, err) = host(&["aruco", "pose", view_s, "--intrinsics", k_s, "--marker-mm", "24", "--json"]);
    assert_eq!(rc, 0, "{err}");
    let poses: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
    assert_eq!(poses.len(), list.len());
    for p in &poses {
        let r = p["reproj_px"].as_f64().unwrap();
        assert!(r < 0.5 && p["alternative"]["reproj_px"].as_f64().unwrap() >= r, "{p}");
        assert!(p["t_mm"][2].as_f64().unwrap() > 100.0);
    }

    let (rc, out, err) = host(&["cube", "pose", view_s, "--intrinsics", k_s, "--cube", cube_s, "--json"]);
    assert_eq!(rc, 0, "{err}");
    let pose: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(pose["found"], true);
    assert!(pose["reproj_px"].as_f64().unwrap() < 0.3 && pose["inliers"].as_u64().unwrap() >= 4, "{pose}");
    // The truth: camera_from_world ∘ world_from_cube, from the frame file.
    let cam = &frame["views"]["left"]["camera"];
    let r_cw: [[f64; 3]; 3] = serde_json::from_value(cam["camera_from_world_rotation"].clone()).unwrap();
    let t_cw: [f64; 3] = serde_json::from_value(cam["camera_from_world_translation_mm"].clone()).unwrap();
    let t_wc: [f64; 3] = serde_json::from_value(frame["cube_from_world"]["translation_mm"].clone()).unwrap();
    // cube_from_world records world_from_cube's rotation and cube_from_world's translation:
    // the cube origin in the world is -Rᵀ t with R = cube_from_world.
    let r_wc: [[f64; 3]; 3] = serde_json::from_value(frame["cube_from_world"]["rotation"].clone()).unwrap();
    let world_from_cube = glam::DMat3::from_cols_array_2d(&r_wc);
    let origin_world = -(world_from_cube * DVec3::from_array(t_wc));
    let rows = glam::DMat3::from_cols_array_2d(&r_cw).transpose();
    let origin_cam = rows * origin_world + DVec3::from_array(t_cw);
    let got: [f64; 3] = serde_json::from_value(pose["t_mm"].clone()).unwrap();
    assert!((DVec3::from_array(got) - origin_cam).length() < 1.0, "{got:?} vs {origin_cam}");

    // No markers: empty list, exit 0.
    let blank = d.join("blank.png");
    GrayImage::from_pixel(320, 240, Luma([140])).save(&blank).unwrap();
    let (rc, out, _) = host(&["aruco", "detect", blank.to_str().unwrap(), "--json"]);
    assert_eq!((rc, out.trim()), (0, "[]"));
    let (rc, out, _) =
        host(&["cube", "pose", blank.to_str().unwrap(), "--intrinsics", k_s, "--cube", cube_s, "--json"]);
    assert_eq!(rc, 0);
    assert!(out.contains("\"found\":false") && !out.contains("NaN"), "{out}");
    // Unreadable image, bad K.json, unknown dictionary: non-zero, naming the file or value.
    let junk = d.join("junk.png");
    std::fs::write(&junk, b"not a png").unwrap();
    let (rc, _, err) = host(&["aruco", "detect", junk.to_str().unwrap()]);
    assert!(rc != 0 && err.contains("junk.png"), "{err}");
    let badk = d.join("badK.json");
    std::fs::write(&badk, r#"{"fx": 0, "fy": 900, "cx": 1, "cy": 1, "dist": [], "width": 10, "height": 10}"#).unwrap();
    let (rc, _, err) = host(&["cube", "pose", view_s, "--intrinsics", badk.to_str().unwrap(), "--cube", cube_s]);
    assert!(rc != 0 && err.contains("badK.json") && err.contains("`fx`"), "{err}");
    let (rc, _, err) = host(&["aruco", "detect", view_s, "--dict", "DICT_9X9_1"]);
    assert!(rc != 0 && err.contains("DICT_9X9_1"), "{err}");
}

fn rigid_of(camera: &egograsp_host::camera::Camera) -> egograsp_host::calib::pose::Rigid {
    egograsp_host::calib::pose::Rigid { rotation: camera.rotation(), translation_mm: camera.translation_mm() }
}

/// The user's path for intrinsics: rendered views of a ChArUco board written to disk, then
/// `calib intrinsics` on the PNGs recovers the camera that drew them (issue 16's bounds:
/// fx, fy within 0.5 %, cx, cy within 2 px, undistorted points within 0.3 px; measured at
/// 1280x720 with 15 views: 0.004 %, 0.05 px, 0.03 px).
#[test]
fn intrinsics_from_board_images_on_disk_match_the_true_camera() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let views = d.join("views");
    let (rc, out, err) = host(&[
        "calib",
        "bench",
        "intrinsics",
        "--target",
        "charuco",
        "--views",
        "12",
        "--size",
        "640x360",
        "--write-views",
        views.to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{out}{err}");
    let mut images: Vec<String> = std::fs::read_dir(&views)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .map(|p| p.to_str().unwrap().to_string())
        .collect();
    images.sort();
    assert_eq!(images.len(), 12);
    let (k_out, yaml) = (d.join("K.json"), d.join("K.yaml"));
    let board = format!("board:{}", views.join("board.json").display());
    let mut args = vec!["calib", "intrinsics"];
    args.extend(images.iter().map(String::as_str));
    args.extend(["--target", &board, "--out", k_out.to_str().unwrap(), "--opencv-yaml", yaml.to_str().unwrap()]);
    let (rc, out, err) = host(&args);
    assert_eq!(rc, 0, "{out}{err}");
    assert!(out.contains("RMS reprojection error") && out.contains("view00.png"), "{out}");
    let read = |p: &Path| egograsp_host::calib::IntrinsicsFile::read(p).unwrap();
    let (k, truth) = (read(&k_out), read(&views.join("K_true.json")));
    eprintln!("{k:?}\n{truth:?}");
    assert!((k.fx / truth.fx - 1.0).abs() < 0.002 && (k.fy / truth.fy - 1.0).abs() < 0.002, "{k:?}");
    assert!((k.cx - truth.cx).abs() < 1.0 && (k.cy - truth.cy).abs() < 1.0, "{k:?}");
    let (mean, max) = egograsp_host::calib::intrinsics::undistortion_error_px(&k, &truth);
    assert!(mean < 0.1 && max < 0.3, "undistortion error {mean} / {max} px");
    let y = std::fs::read_to_string(&yaml).unwrap();
    assert!(
        y.starts_with("%YAML:1.0")
            && y.contains("camera_matrix: !!opencv-matrix")
            && y.contains("distortion_coefficients")
    );
    // Too few views and a bad board file: non-zero, saying why and naming the file; the K.json
    // already written is left as it was.
    let before = std::fs::read_to_string(&k_out).unwrap();
    let (rc, _, err) =
        host(&["calib", "intrinsics", &images[0], &images[1], "--target", &board, "--out", k_out.to_str().unwrap()]);
    assert_ne!(rc, 0);
    assert!(err.contains("usable views"), "{err}");
    assert_eq!(std::fs::read_to_string(&k_out).unwrap(), before);
    let bad = d.join("bad_board.json");
    std::fs::write(&bad, r#"{"format_version":1,"dictionary":"DICT_4X4_50","kind":"charuco","cols":5,"rows":5,"square_mm":20,"marker_mm":25}"#).unwrap();
    let (rc, _, err) =
        host(&["calib", "intrinsics", &images[0], "--target", &format!("board:{}", bad.display()), "--out", "x.json"]);
    assert_ne!(rc, 0);
    assert!(err.contains("bad_board.json") && err.contains("`marker_mm`"), "{err}");
}

/// `synth --scene rig` as a session on disk, then `calib rig` with each camera's K.json: the
/// fixed camera's extrinsics within issue 16's 1 mm and 0.1 degrees, with and without bundle
/// adjustment, and the moving camera per frame.
#[test]
fn rig_session_on_disk_gives_the_fixed_cameras_extrinsics() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let session = d.join("session");
    let opts = egograsp_host::synth::run::SynthOptions::rig(session.clone(), 11, 6, 960, 540);
    egograsp_host::synth::run::synth(&opts, &|| {}).unwrap();
    let frame = |i: usize| -> egograsp_host::dataset::egosiam::FrameRecord {
        serde_json::from_str(&std::fs::read_to_string(session.join(format!("frames/{i:06}.json"))).unwrap()).unwrap()
    };
    let f0 = frame(0);
    let mut kargs = Vec::new();
    for name in ["ego", "left", "right"] {
        let p = d.join(format!("K_{name}.json"));
        write_k(&p, &f0.views[name].camera.intrinsics);
        kargs.push(format!("{name}={}", p.display()));
    }
    let truth = rigid_of(&f0.views["right"].camera).compose(&rigid_of(&f0.views["left"].camera).inverse());
    for extra in [None, Some("--no-bundle")] {
        let out_path = d.join("rig.json");
        let mut args = vec!["calib", "rig", session.to_str().unwrap(), "--out", out_path.to_str().unwrap()];
        for k in &kargs {
            args.extend(["--intrinsics", k.as_str()]);
        }
        args.extend(extra);
        let (rc, out, err) = host(&args);
        assert_eq!(rc, 0, "{out}{err}");
        let rig: egograsp_host::calib::rig::RigFile =
            serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
        assert_eq!(rig.reference, "left");
        assert_eq!(rig.frames.len(), 6);
        assert!(rig.cameras["left"].fixed && !rig.cameras["ego"].fixed);
        let got = egograsp_host::calib::rig::from_record(rig.cameras["right"].camera_from_reference.as_ref().unwrap());
        let (dt, dr) = ((got.translation_mm - truth.translation_mm).length(), got.angle_to(&truth).to_degrees());
        eprintln!("{extra:?}: right from left off by {dt:.3} mm {dr:.4} deg; {:?}", rig.bundle_adjustment);
        // Six frames at 960x540: bundle adjustment within the issue's 1 mm and 0.1 degrees
        // (measured 0.61 mm 0.065 degrees), the consensus alone measured 0.93 mm 0.089 degrees.
        let (max_mm, max_deg) = if extra.is_none() { (1.0, 0.1) } else { (1.5, 0.15) };
        assert!(dt < max_mm && dr < max_deg, "{extra:?}: {dt} mm {dr} deg");
        assert_eq!(rig.bundle_adjustment.enabled, extra.is_none());
        // The moving camera relative to the reference, per frame.
        let mut worst: f64 = 0.0;
        for (i, fr) in rig.frames.iter().enumerate() {
            let rec = frame(i);
            let want = rigid_of(&rec.views["ego"].camera).compose(&rigid_of(&rec.views["left"].camera).inverse());
            let got = egograsp_host::calib::rig::from_record(fr.views["ego"].camera_from_reference.as_ref().unwrap());
            worst = worst.max((got.translation_mm - want.translation_mm).length());
        }
        assert!(worst < 6.0, "moving camera off by {worst} mm");
        assert!(!std::fs::read_to_string(&out_path).unwrap().contains("NaN"));
    }
    // A camera without intrinsics: refused, naming it.
    let (rc, _, err) = host(&["calib", "rig", session.to_str().unwrap(), "--out", "r.json", "--intrinsics", &kargs[1]]);
    assert_ne!(rc, 0);
    assert!(err.contains("camera `ego` has no intrinsics"), "{err}");
}

/// Printable targets: the cube net and both boards as SVG, 1:1 (mm user units) with the ruler.
#[test]
fn targets_print_to_scale() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (cube, board) = (d.join("cube.json"), d.join("board.json"));
    assert_eq!(host(&["cube", "new", "--edge-mm", "60", "--out", cube.to_str().unwrap()]).0, 0);
    let svg = d.join("cube.svg");
    let (rc, _, err) = host(&["cube", "print", "--cube", cube.to_str().unwrap(), "--out", svg.to_str().unwrap()]);
    assert_eq!(rc, 0, "{err}");
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("width=\"264.000mm\"") && text.contains("100 mm"), "{}", &text[..300]);
    let (rc, out, err) = host(&[
        "board",
        "new",
        "--kind",
        "charuco",
        "--cols",
        "7",
        "--rows",
        "5",
        "--square-mm",
        "30",
        "--marker-mm",
        "22",
        "--dict",
        "DICT_5X5_100",
        "--out",
        board.to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("17 markers"), "{out}");
    let bsvg = d.join("board.svg");
    assert_eq!(host(&["board", "print", "--board", board.to_str().unwrap(), "--out", bsvg.to_str().unwrap()]).0, 0);
    let text = std::fs::read_to_string(&bsvg).unwrap();
    // 7 x 5 squares of 30 mm plus 8 mm margins: 226 mm wide, at least.
    assert!(text.contains("ChArUco 7x5") && text.contains("mm\" height="), "{}", &text[..300]);
    let (rc, _, err) = host(&[
        "board",
        "new",
        "--kind",
        "grid",
        "--cols",
        "30",
        "--rows",
        "30",
        "--marker-mm",
        "10",
        "--dict",
        "DICT_4X4_50",
        "--out",
        board.to_str().unwrap(),
    ]);
    assert_ne!(rc, 0);
    assert!(err.contains("`first_id`") || err.contains("do not fit"), "{err}");
}

/// The annotation path on a calibrated session: `synth --scene rig`, `calib rig`, keypoint
/// files from the truth with σ 2 px and 15 % outliers (`annotate synth-keypoints`), then
/// `annotate fit`: the 3-D joints in the reference camera's frame within issue 17's bounds
/// (median 4 mm, p95 10 mm); a rerun resumes (keeps every frame); a malformed keypoint file
/// stops the run naming the file and the field.
#[test]
fn annotation_of_a_calibrated_session_recovers_the_hand() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (session, rig) = common::calibrated_session(d, 5, 6, 960, 540);
    let frame = |i: usize| -> egograsp_host::dataset::egosiam::FrameRecord {
        serde_json::from_str(&std::fs::read_to_string(session.join(format!("frames/{i:06}.json"))).unwrap()).unwrap()
    };
    let (kp, ann) = (d.join("kp"), d.join("ann"));
    let (rc, _, err) = host(&["annotate", "synth-keypoints", session.to_str().unwrap(), "--out", kp.to_str().unwrap()]);
    assert_eq!(rc, 0, "{err}");
    let fit_args = [
        "annotate",
        "fit",
        "--rig",
        rig.to_str().unwrap(),
        "--keypoints",
        kp.to_str().unwrap(),
        "--out",
        ann.to_str().unwrap(),
    ];
    let (rc, out, err) = host(&fit_args);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("6 annotated"), "{out}");
    let mut errors = Vec::new();
    for i in 0..6 {
        let a: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(ann.join(format!("annotations/{i:06}.json"))).unwrap())
                .unwrap();
        let rec = frame(i);
        // Truth in the reference (left) camera's frame: its camera-frame joints.
        let truth: Vec<DVec3> = rec.views["left"].joints_3d_mm.iter().map(|p| DVec3::from_array(*p)).collect();
        for (j, t) in truth.iter().enumerate() {
            let got: [f64; 3] = serde_json::from_value(a["joints_3d_mm"][j].clone()).unwrap();
            errors.push((DVec3::from_array(got) - *t).length());
        }
        assert_eq!(a["joints_2d_px"]["ego"].as_array().unwrap().len(), 21);
    }
    errors.sort_by(f64::total_cmp);
    let (median, p95) = (errors[errors.len() / 2], errors[(errors.len() as f64 * 0.95) as usize]);
    eprintln!("annotation 3-D error: median {median:.2} mm, p95 {p95:.2} mm");
    assert!(median < 4.0 && p95 < 10.0, "median {median} p95 {p95}");
    // A rerun keeps what is there.
    let before = std::fs::read_to_string(ann.join("annotations/000003.json")).unwrap();
    let (rc, out, _) = host(&fit_args);
    assert_eq!(rc, 0);
    assert!(out.contains("0 annotated, 6 already annotated"), "{out}");
    assert_eq!(std::fs::read_to_string(ann.join("annotations/000003.json")).unwrap(), before);
    // A strict threshold queues frames, with overlays for a person to check.
    let ann2 = d.join("ann2");
    let (rc, _, err) = host(&[
        "annotate",
        "fit",
        "--rig",
        rig.to_str().unwrap(),
        "--keypoints",
        kp.to_str().unwrap(),
        "--out",
        ann2.to_str().unwrap(),
        "--session",
        session.to_str().unwrap(),
        "--max-error-px",
        "0.5",
    ]);
    assert_eq!(rc, 0, "{err}");
    let queue: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(ann2.join("relabel.json")).unwrap()).unwrap();
    assert_eq!(queue.len(), 6);
    for q in &queue {
        let overlays = q["overlays"].as_array().unwrap();
        assert_eq!(overlays.len(), 3, "{q}");
        assert!(image::open(overlays[0].as_str().unwrap()).is_ok());
    }
    // Keypoints from the shipped model (its f32 form: int8 runs 5-50x slower on x86 CPUs
    // without VNNI, CI's kind) through the device's estimator (one view: the window search
    // takes seconds a view in the dev profile): a file with 21 keypoints and
    // confidences in [0, 1], which `annotate fit` takes; every frame then has fewer than two
    // views and is failed with the reason, not fatal.
    let (kpm, annm) = (d.join("kpm"), d.join("annm"));
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/edge-real-f32.onnx");
    let (rc, out, err) = host(&[
        "annotate",
        "keypoints",
        session.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--out",
        kpm.to_str().unwrap(),
        "--limit",
        "1",
        "--cameras",
        "ego",
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains(": 1 keypoint files"), "{out}");
    let k: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(kpm.join("000000_ego.json")).unwrap()).unwrap();
    assert_eq!(k["keypoints_px"].as_array().unwrap().len(), 21);
    assert!(k["confidence"].as_array().unwrap().iter().all(|c| (0.0..=1.0).contains(&c.as_f64().unwrap())));
    let (rc, out, err) = host(&[
        "annotate",
        "fit",
        "--rig",
        rig.to_str().unwrap(),
        "--keypoints",
        kpm.to_str().unwrap(),
        "--out",
        annm.to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("0 annotated") && out.contains("6 failed"), "{out}");
    let queue = std::fs::read_to_string(annm.join("relabel.json")).unwrap();
    assert!(queue.contains("two or more are needed"), "{queue}");
    // A broken keypoint file: named, with the field.
    std::fs::remove_file(ann.join("annotations/000002.json")).unwrap();
    std::fs::write(kp.join("000002_left.json"), r#"{"keypoints_px": [[1.0, 2.0]]}"#).unwrap();
    let (rc, _, err) = host(&fit_args);
    assert_ne!(rc, 0);
    assert!(err.contains("000002_left.json") && err.contains("`keypoints_px`"), "{err}");
}
