//! Training from datasets on disk (`train --data`): an Ego-Siam folder trains exactly as the
//! same frames rendered on the fly, GANerated (left hands) and FreiHAND fixtures train through
//! one run with mirrored labels on their joints, splits by sequence, and bad data refused
//! before anything of an existing checkpoint is touched.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::common;

use egograsp::skeleton::NUM_JOINTS;
use egograsp_host::rng::Rng;
use egograsp_host::synth::run::{SceneKind, SynthOptions};
use egograsp_host::train::data::{DataSpec, TrainData};
use egograsp_host::train::model::NetConfig;
use egograsp_host::train::sample::{self, Annotated, Augment};
use egograsp_host::train::{self, Mode, TrainConfig};

const SEED: u64 = 11;

fn tiny(steps: usize, seed: u64) -> TrainConfig {
    let mut cfg = TrainConfig::new(NetConfig::tiny(), Mode::Pairs, steps, seed);
    cfg.pairs_per_step = 2;
    cfg.warmup_steps = 2;
    cfg.render_size = 128;
    cfg.val_pairs = 8;
    cfg.val_every = steps;
    cfg.checkpoint_every = steps;
    cfg
}

fn write_pairs(dir: &Path, seed: u64, count: usize, size: u32) {
    let opts = SynthOptions {
        scene: SceneKind::Pairs,
        count,
        out: dir.to_path_buf(),
        seed,
        width: size,
        height: size,
        backgrounds: Vec::new(),
        style: Default::default(),
        assets: Default::default(),
    };
    egograsp_host::synth::run::synth(&opts, &|| {}).unwrap();
}

#[test]
fn an_ego_siam_folder_trains_exactly_as_the_same_frames_rendered_on_the_fly() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("pairs");
    write_pairs(&ds, SEED, 6, 128);
    let data =
        TrainData::open(&[DataSpec::parse(&format!("egosiam:{}", ds.display())).unwrap()], &[], 0.0, SEED).unwrap();
    let mut fly = tiny(4, SEED);
    fly.train_pairs = 6;
    let mut disk = tiny(4, SEED);
    disk.data = data.records();
    assert_eq!(disk.data[0].images, 12);
    assert_eq!(disk.data[0].items, 6);
    assert_eq!(disk.data[0].split.by, "frame");
    // The paper's augmentations, keying included (the folder has the hand masks).
    let aug = Augment::standard(Arc::new(Vec::new()));
    for step in 0..4 {
        let a = train::step_samples(&fly, &aug, step);
        let b = train::step_samples_with(&disk, &aug, Some(&data), step).unwrap();
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!(x.image == y.image, "step {step} image {i}: pixels differ");
            assert!(x.heatmaps == y.heatmaps && x.weights == y.weights, "step {step} image {i}: targets differ");
            assert!(x.pose == y.pose && x.pose_weight == y.pose_weight, "step {step} image {i}: 3-D differs");
        }
    }
    // --synthetic-share 1: every slot is the synthetic path's own; 0.5: a mix of both.
    let mut all_synthetic = tiny(4, SEED);
    all_synthetic.data = data.records();
    all_synthetic.synthetic_share = 1.0;
    // Another seed for the mix, so that its synthetic pairs are not the folder's frames.
    let mut half = all_synthetic.clone();
    half.synthetic_share = 0.5;
    half.seed = SEED + 1;
    let (mut from_synthetic, mut from_disk) = (0, 0);
    // Every disk image's unaugmented crop (its labels in crop pixels).
    let disk_crops: Vec<_> = data.sources[0]
        .train
        .iter()
        .flat_map(|item| (0..2).map(move |i| item.load(i).unwrap()))
        .map(|a| sample::make_sample(&a, &Augment::none(), 64, &mut Rng::new(0)).joints_px)
        .collect();
    for step in 0..4 {
        let pure = train::step_samples(&tiny(4, SEED), &aug, step);
        let a = train::step_samples_with(&all_synthetic, &aug, Some(&data), step).unwrap();
        assert!(a.iter().zip(&pure).all(|(x, y)| x.image == y.image), "step {step}");
        let m = train::step_samples_with(&half, &aug, Some(&data), step).unwrap();
        assert_eq!(m.len(), 4);
        // A synthetic slot draws a fresh pair: told apart by its labels, which are none of
        // the disk images'.
        let m_clean = train::step_samples_with(&half, &Augment::none(), Some(&data), step).unwrap();
        for x in &m_clean {
            if disk_crops.contains(&x.joints_px) {
                from_disk += 1;
            } else {
                from_synthetic += 1;
            }
        }
    }
    assert!(from_synthetic > 0 && from_disk > 0, "synthetic {from_synthetic}, disk {from_disk}");

    // The pair shares the no-object view's labels: the with-object image's 2-D targets are
    // the same as its partner's in pairs mode.
    let b = train::step_samples_with(&disk, &Augment::none(), Some(&data), 0).unwrap();
    assert_eq!(b[0].joints_px, b[1].joints_px);
}

fn csv(values: impl IntoIterator<Item = f32>) -> String {
    values.into_iter().map(|v| format!("{v:.6}")).collect::<Vec<_>>().join(",")
}

/// A colour no renderer makes, one per joint, to find the joint's dot in an image.
fn code(j: usize) -> [u8; 3] {
    [(10 * j) as u8, 250 - (10 * j) as u8, 17]
}

/// A synthetic right hand with a 5x5 dot of `code(j)` on joint j, then mirrored into a left
/// hand as GANerated stores them: (the left-hand image and labels, the right-hand original).
fn dotted_left_hand(index: u64) -> (Annotated, Annotated) {
    let mut right = sample::synthetic_view(SEED, index, 256, index.is_multiple_of(2));
    for j in 0..NUM_JOINTS {
        let [x, y] = right.joints_2d_px[j].map(|v| v.round() as i64);
        for dy in -2..=2 {
            for dx in -2..=2 {
                let (px, py) = (x + dx, y + dy);
                if (0..256).contains(&px) && (0..256).contains(&py) {
                    right.rgb.put_pixel(px as u32, py as u32, image::Rgb(code(j)));
                }
            }
        }
        right.joints_2d_px[j] = [x as f32, y as f32];
    }
    let mut left = right.clone();
    image::imageops::flip_horizontal_in_place(&mut left.rgb);
    for j in 0..NUM_JOINTS {
        left.joints_2d_px[j][0] = 255.0 - right.joints_2d_px[j][0];
        if let Some(j3) = left.joints_3d_mm.as_mut() {
            j3[j][0] = -j3[j][0];
        }
    }
    (left, right)
}

/// GANerated layout: `data/{noObject,withObject}/0001/NNNN_*`, left hands.
fn write_ganerated(root: &Path, count: u64) -> Vec<Annotated> {
    let mut originals = Vec::new();
    for i in 0..count {
        let (left, right) = dotted_left_hand(i);
        let sub = if i % 2 == 0 { "withObject" } else { "noObject" };
        let dir = root.join("data").join(sub).join("0001");
        std::fs::create_dir_all(&dir).unwrap();
        let stem = format!("{:04}", i + 1);
        left.rgb.save(dir.join(format!("{stem}_color_composed.png"))).unwrap();
        std::fs::write(dir.join(format!("{stem}_joint2D.txt")), csv(left.joints_2d_px.iter().flatten().copied()))
            .unwrap();
        let j3 = left.joints_3d_mm.unwrap();
        std::fs::write(dir.join(format!("{stem}_joint_pos_global.txt")), csv(j3.iter().flatten().copied())).unwrap();
        originals.push(right);
    }
    originals
}

/// FreiHAND layout: `training_xyz.json`, `training_K.json`, `training/rgb/%08d.jpg`.
fn write_freihand(root: &Path, count: usize) {
    use egograsp_host::hand::HandGeometry;
    use egograsp_host::render::Renderer;
    use egograsp_host::synth::scene;
    let rgb = root.join("training/rgb");
    std::fs::create_dir_all(&rgb).unwrap();
    let (mut xyz, mut ks) = (Vec::new(), Vec::new());
    for s in 0..count {
        let moment = scene::sample_moment(&HandGeometry::default(), None, &mut Rng::derive(SEED ^ 3, s as u64));
        let cam = moment.crop_camera(224, 224);
        let view = scene::render_view(&Renderer::new(cam), &moment.scene(true), &moment.joints_mm);
        image::DynamicImage::ImageRgb8(view.render.rgb.clone()).save(rgb.join(format!("{s:08}.jpg"))).unwrap();
        xyz.push(view.joints_3d_mm.iter().map(|p| [p.x / 1000.0, p.y / 1000.0, p.z / 1000.0]).collect::<Vec<_>>());
        let k = &cam.intrinsics;
        ks.push([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]]);
    }
    std::fs::write(root.join("training_xyz.json"), serde_json::to_string(&xyz).unwrap()).unwrap();
    std::fs::write(root.join("training_K.json"), serde_json::to_string(&ks).unwrap()).unwrap();
}

#[test]
fn ganerated_left_hands_are_mirrored_onto_their_own_joints_and_train_with_freihand() {
    let tmp = tempfile::tempdir().unwrap();
    let (g, f) = (tmp.path().join("ganerated"), tmp.path().join("freihand"));
    let originals = write_ganerated(&g, 4);
    write_freihand(&f, 4);
    let specs = DataSpec::parse_list(&format!("ganerated:{},freihand:{}@0.5", g.display(), f.display())).unwrap();
    let data = TrainData::open(&specs, &[], 0.3, SEED).unwrap();
    let rec = data.records();
    assert_eq!((rec[0].images, rec[0].split.by.as_str(), rec[0].split.groups), (4, "sequence", 2));
    // FreiHAND's groups are its samples (their re-composited versions stay together).
    assert_eq!((rec[1].images, rec[1].split.groups), (4, 4));
    for r in &rec {
        assert!(r.split.validation_groups >= 1 && r.split.train_items >= 1, "{r:?}");
        assert_eq!(r.content_sha256.len(), 64);
    }

    // Loading mirrors the left hand back: the image is the right-hand original bit for bit,
    // and every joint's label sits on that joint's own dot, in the image and in the crop.
    let items: Vec<_> = data.sources[0].train.iter().chain(&data.sources[0].validation).collect();
    for item in &items {
        let a = item.load(0).unwrap();
        assert!(!a.left_hand);
        let name = item.images[0].rgb.file_name().unwrap().to_string_lossy().to_string();
        let i: usize = name[..4].parse::<usize>().unwrap() - 1;
        assert!(a.rgb == originals[i].rgb, "{name}: the mirrored image is not the right-hand original");
        let (o3, a3) = (originals[i].joints_3d_mm.unwrap(), a.joints_3d_mm.unwrap());
        // A dot that a later joint's dot covered is not checked by colour.
        let survived: Vec<bool> = (0..NUM_JOINTS)
            .map(|j| {
                let [x, y] = originals[i].joints_2d_px[j];
                (0.0..256.0).contains(&x)
                    && (0.0..256.0).contains(&y)
                    && originals[i].rgb.get_pixel(x as u32, y as u32).0 == code(j)
            })
            .collect();
        assert!(survived.iter().filter(|&&v| v).count() >= 12, "{name}: too few dots to check");
        for j in 0..NUM_JOINTS {
            let [x, y] = a.joints_2d_px[j];
            assert_eq!([x, y], originals[i].joints_2d_px[j], "{name} joint {j}");
            if survived[j] {
                assert_eq!(a.rgb.get_pixel(x as u32, y as u32).0, code(j), "{name} joint {j} at ({x}, {y})");
            }
            for c in 0..3 {
                assert!((a3[j][c] - o3[j][c]).abs() < 1e-3, "{name} joint {j}: 3-D {:?} vs {:?}", a3[j], o3[j]);
            }
        }
        let s = sample::make_sample(&a, &Augment::none(), 128, &mut Rng::new(0));
        let side = 128usize;
        for (j, &alive) in survived.iter().enumerate() {
            let [x, y] = s.joints_px[j];
            if !alive || s.weights[j] == 0.0 || x < 1.0 || y < 1.0 || x > 126.0 || y > 126.0 {
                continue;
            }
            let at = |c: usize| s.image[c * side * side + y.round() as usize * side + x.round() as usize];
            let rgb = [0, 1, 2].map(|c| ((at(c) * sample::PIXEL_STD + sample::PIXEL_MEAN) * 255.0).round());
            let want = code(j).map(f32::from);
            let d = (0..3).map(|c| (rgb[c] - want[c]).abs()).fold(0.0, f32::max);
            assert!(d <= 40.0, "{name} joint {j}: crop pixel {rgb:?}, dot {want:?}");
        }
    }

    // Both sets train in one run (single mode: neither has pairs), validated on the held-out
    // sequences, with the split and the data recorded in the checkpoint.
    let out = tmp.path().join("run");
    let mut cfg = tiny(3, SEED);
    cfg.data = data.records();
    cfg.val_share = 0.3;
    let aug = Augment::standard(Arc::new(Vec::new()));
    let summary = train::train_with(&out, &cfg, &aug, Some(Arc::new(data)), None, |_, _| {}).unwrap();
    assert_eq!(summary.final_step, 3);
    assert_eq!(summary.failed_draws, 0);
    let saved = train::read_config(&out).unwrap();
    assert_eq!(saved.data, rec);
    let split: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("split.json")).unwrap()).unwrap();
    assert_eq!(split["training_sources"].as_array().unwrap().len(), 2);
    assert!(!split["training_sources"][0]["validation_groups"].as_array().unwrap().is_empty());
}

#[test]
fn a_corrupt_image_is_counted_named_and_skipped() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("pairs");
    write_pairs(&ds, SEED, 4, 128);
    let bad = ds.join("frames/000002_obj.png");
    std::fs::write(&bad, b"not a png").unwrap();
    let data = Arc::new(
        TrainData::open(&[DataSpec::parse(&format!("egosiam:{}", ds.display())).unwrap()], &[], 0.0, SEED).unwrap(),
    );
    let mut cfg = tiny(6, SEED);
    cfg.data = data.records();
    let summary =
        train::train_with(&tmp.path().join("run"), &cfg, &Augment::none(), Some(data), None, |_, _| {}).unwrap();
    assert_eq!(summary.final_step, 6);
    assert!(summary.failed_draws >= 1, "frame 2 of 4 was never drawn in 6 steps x 2 slots");
    assert_eq!(summary.bad_files.len(), 1);
    assert_eq!(summary.bad_files[0].0, bad);
    assert!(summary.bad_files[0].1.contains("000002_obj.png"), "{}", summary.bad_files[0].1);
}

fn host(args: &[&str]) -> (i32, String) {
    let (rc, _, err) = common::host(args);
    (rc, err)
}

fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.path().is_file())
        .map(|e| (e.path(), std::fs::read(e.path()).unwrap()))
        .collect();
    v.sort();
    v
}

#[test]
fn bad_data_is_refused_by_name_before_an_existing_checkpoint_is_touched() {
    let tmp = tempfile::tempdir().unwrap();
    let (g, f, e) = (tmp.path().join("g"), tmp.path().join("f"), tmp.path().join("e"));
    write_ganerated(&g, 2);
    write_freihand(&f, 2);
    write_pairs(&e, SEED, 3, 128);
    let run = tmp.path().join("run");
    let run_s = run.to_str().unwrap();
    let common =
        ["train", "--config", "tiny", "--steps", "2", "--val-pairs", "4", "--pairs-per-step", "2", "--out", run_s];
    let with = |extra: &[&str]| -> (i32, String) {
        let mut a: Vec<&str> = common.to_vec();
        a.extend_from_slice(extra);
        host(&a)
    };
    let e_spec = format!("egosiam:{}", e.display());
    let (rc, err) = with(&["--data", &e_spec, "--val-share", "0"]);
    assert_eq!(rc, 0, "{err}");
    let before = snapshot(&run);
    assert!(before.iter().any(|(p, _)| p.ends_with("model.bpk")));
    // GANerated and FreiHAND train through the same command, recorded in the checkpoint.
    let run2 = tmp.path().join("run2");
    let gf = format!("ganerated:{},freihand:{}@0.5", g.display(), f.display());
    let mut a: Vec<&str> = common.to_vec();
    let last = a.len() - 1;
    a[last] = run2.to_str().unwrap();
    a.extend(["--data", gf.as_str(), "--val-share", "0.5"]);
    let (rc, err) = host(&a);
    assert_eq!(rc, 0, "{err}");
    let cfg = train::read_config(&run2).unwrap();
    assert_eq!(cfg.data.iter().map(|d| d.kind.as_str()).collect::<Vec<_>>(), ["ganerated", "freihand"]);
    assert_eq!((cfg.data[1].weight, cfg.val_share), (0.5, 0.5));
    assert!(run2.join("split.json").is_file());

    let missing = tmp.path().join("nowhere");
    let g_bad = g.join("data/noObject/0001/0002_joint2D.txt");
    let f_bad = f.join("training_xyz.json");
    let cases: Vec<(String, Vec<String>)> = vec![
        (format!("{} does not exist", missing.display()), vec![format!("egosiam:{}", missing.display())]),
        ("unknown kind `coco`".into(), vec!["coco:/data".into()]),
        ("egodexter is a test set".into(), vec![format!("egodexter:{}", g.display())]),
        (
            format!("{}: field `line 1`: has 40 values, expected 42", g_bad.display()),
            vec![format!("ganerated:{}", g.display())],
        ),
        (
            format!("{}: field `[1]`: has 22 joints, expected 21", f_bad.display()),
            vec![format!("freihand:{}", f.display())],
        ),
        ("overlaps the training data".into(), vec![e_spec.clone(), "--val-data".into(), e_spec.clone()]),
    ];
    let g_text = std::fs::read_to_string(&g_bad).unwrap();
    std::fs::write(&g_bad, g_text.splitn(41, ',').take(40).collect::<Vec<_>>().join(",")).unwrap();
    let f_text = std::fs::read_to_string(&f_bad).unwrap();
    let mut xyz: Vec<Vec<[f64; 3]>> = serde_json::from_str(&f_text).unwrap();
    xyz[1].push([0.0, 0.0, 0.5]);
    std::fs::write(&f_bad, serde_json::to_string(&xyz).unwrap()).unwrap();
    for (want, args) in &cases {
        let mut a = vec!["--data"];
        a.extend(args.iter().map(String::as_str));
        let (rc, err) = with(&a);
        assert_ne!(rc, 0, "{args:?} was accepted");
        assert!(err.contains(want.as_str()), "{args:?}: stderr does not say `{want}`:\n{err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(snapshot(&run) == before, "{args:?} changed the checkpoint in {run_s}");
    }
}
