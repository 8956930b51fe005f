//! The synthetic rig as a user runs it: deterministic output, annotations consistent with
//! the written cameras, occlusion flags, and clear errors on malformed dataset files.

use std::path::Path;

use egograsp_host::dataset::egosiam;
use egograsp_host::hand::{self, HandGeometry};
use egograsp_host::render::{Label, Primitive, Renderer, Shape, Surface};
use egograsp_host::rng::Rng;
use egograsp_host::synth::run::{SceneKind, SynthOptions, synth};
use egograsp_host::synth::scene::{self, Visibility};
use glam::{DVec2, DVec3};

fn opts(dir: &Path, scene: SceneKind, seed: u64) -> SynthOptions {
    SynthOptions {
        scene,
        count: 3,
        out: dir.to_path_buf(),
        seed,
        width: 96,
        height: 96,
        backgrounds: Vec::new(),
        style: Default::default(),
        assets: Default::default(),
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for sub in [dir.to_path_buf(), dir.join("frames")] {
        for e in std::fs::read_dir(&sub).unwrap() {
            let p = e.unwrap().path();
            if p.is_file() {
                out.push((p.strip_prefix(dir).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_gives_byte_identical_datasets() {
    let (a, b, c) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    synth(&opts(a.path(), SceneKind::Pairs, 5), &|| {}).unwrap();
    synth(&opts(b.path(), SceneKind::Pairs, 5), &|| {}).unwrap();
    synth(&opts(c.path(), SceneKind::Pairs, 6), &|| {}).unwrap();
    let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
    // dataset.json, pairs.json, and per frame 1 JSON + 2 views x 4 images.
    assert_eq!(fa.len(), 2 + 3 * 9);
    assert!(fa == fb, "same seed, different bytes");
    let rgb = |f: &[(String, Vec<u8>)]| f.iter().find(|(n, _)| n == "frames/000000_obj.png").unwrap().1.clone();
    assert_ne!(rgb(&fa), rgb(&fc), "another seed should give another image");
}

#[test]
fn written_2d_joints_are_the_projection_of_the_3d_joints() {
    let dir = tempfile::tempdir().unwrap();
    synth(&opts(dir.path(), SceneKind::Pairs, 11), &|| {}).unwrap();
    let ds = egosiam::read(dir.path()).unwrap();
    assert_eq!(ds.frames.len(), 3);
    let mut worst: f64 = 0.0;
    for f in &ds.frames {
        assert_eq!(f.ground_truth, "without_object");
        assert_eq!(f.views.len(), 2);
        for v in f.views.values() {
            for (p3, p2) in v.joints_3d_mm.iter().zip(&v.joints_2d_px) {
                let px = v.camera.project_camera(DVec3::from_array(*p3)).unwrap();
                worst = worst.max((px - DVec2::from_array(*p2)).length());
            }
        }
        // Pairs share their pose.
        assert_eq!(f.views["with_object"].joints_3d_mm, f.views["without_object"].joints_3d_mm);
    }
    assert!(worst < 0.01, "{worst} px");
}

#[test]
fn joints_behind_an_object_are_flagged() {
    let geometry = HandGeometry::default();
    let mut rng = Rng::new(2);
    let moment = scene::sample_moment(&geometry, None, &mut rng);
    let renderer = Renderer::new(moment.crop_camera(128, 128));
    let bare = moment.scene(false);
    let before = scene::joint_visibility(&renderer, &bare, &moment.joints_mm);
    // A ball between the camera and the index fingertip.
    let tip = moment.joints_mm[8];
    let mut blocked = bare.clone();
    blocked.primitives.push(Primitive {
        shape: Shape::Sphere { centre: tip * 0.8, radius: 12.0 },
        surface: Surface::Solid([0.2, 0.2, 0.9]),
        label: Label::Object,
    });
    let after = scene::joint_visibility(&renderer, &blocked, &moment.joints_mm);
    assert_eq!(after[8], Visibility::OccludedByObject);
    assert_ne!(before[8], Visibility::OccludedByObject);
    // The ball is small: the wrist is unaffected.
    assert_eq!(after[0], before[0]);
    // A joint outside the image is out of view.
    let mut far = moment.joints_mm;
    far[20] = DVec3::new(5000.0, 0.0, 100.0);
    assert_eq!(scene::joint_visibility(&renderer, &bare, &far)[20], Visibility::OutOfView);
    let _ = hand::NUM_THETA;
}

#[test]
fn malformed_dataset_files_name_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    synth(&opts(dir.path(), SceneKind::Grasps, 1), &|| {}).unwrap();
    let frame = dir.path().join("frames/000001.json");
    let text = std::fs::read_to_string(&frame).unwrap();
    std::fs::write(&frame, text.replacen("\"feix\": 2,", "\"feix\": \"two\",", 1)).unwrap();
    let e = egosiam::read(dir.path()).unwrap_err().to_string();
    assert!(e.contains("000001.json") && e.contains("`feix`"), "{e}");
    std::fs::write(&frame, "{").unwrap();
    let e = egosiam::read(dir.path()).unwrap_err().to_string();
    assert!(e.contains("000001.json") && e.contains("not valid JSON"), "{e}");
    std::fs::write(&frame, text).unwrap();
    std::fs::remove_file(dir.path().join("frames/000002_obj.png")).unwrap();
    let e = egosiam::read(dir.path()).unwrap_err().to_string();
    assert!(e.contains("000002.json") && e.contains("000002_obj.png"), "{e}");
}

#[test]
fn rig_cube_markers_decode_to_their_ids_where_they_project() {
    use egograsp_host::synth::sequences;
    let frame = sequences::rig_frame(4, 0, 1280, 720);
    let cube = std::sync::Arc::new(sequences::rig_cube());
    let scene = frame.scene(&cube);
    let dict = cube.dictionary.dictionary();
    let cells = dict.size + 2;
    let rotation = frame.cube_rotation.transpose(); // world_from_cube
    let to_world = |p: [f64; 3]| rotation * (DVec3::from_array(p) - frame.cube_translation_mm);
    let mut decoded = 0;
    for (name, cam) in &frame.cameras {
        let renderer = Renderer::new(*cam);
        let img = renderer.render(&scene);
        let eye = cam.centre_mm();
        for m in &cube.markers {
            let corners: Vec<DVec3> = m.corners_mm.iter().map(|&c| to_world(c)).collect();
            // Facing the camera and large enough to read (cells of 4 px or more).
            let normal = rotation * DVec3::from_array(m.face.normal());
            let centre = corners.iter().copied().sum::<DVec3>() / 4.0;
            if normal.dot((eye - centre).normalize()) <= 0.3 {
                continue;
            }
            let px: Vec<DVec2> = corners.iter().filter_map(|&c| cam.project(c)).collect();
            if px.len() < 4 || (0..4).any(|i| (px[i] - px[(i + 1) % 4]).length() < 4.0 * cells as f64) {
                continue;
            }
            // Sample the centre of every inner cell through the camera model.
            let (tl, u, v) = (corners[0], corners[1] - corners[0], corners[3] - corners[0]);
            let mut bits = Vec::with_capacity(dict.size * dict.size);
            let mut inside = true;
            for row in 0..dict.size {
                for col in 0..dict.size {
                    let a = (col as f64 + 1.5) / cells as f64;
                    let b = (row as f64 + 1.5) / cells as f64;
                    let Some(p) = cam.project(tl + u * a + v * b) else {
                        inside = false;
                        continue;
                    };
                    let (x, y) = (p.x.round() as i64, p.y.round() as i64);
                    if x < 0 || y < 0 || x >= 1280 || y >= 720 {
                        inside = false;
                        continue;
                    }
                    bits.push(img.rgb.get_pixel(x as u32, y as u32)[0]);
                }
            }
            if !inside {
                continue;
            }
            // Faces in shadow are darker: threshold halfway between the darkest and brightest cell.
            let (lo, hi) = (*bits.iter().min().unwrap(), *bits.iter().max().unwrap());
            let bits: Vec<bool> = bits.iter().map(|&v| u16::from(v) * 2 > u16::from(lo) + u16::from(hi)).collect();
            // Hidden behind the hand or an object: skip; otherwise the marker must read back.
            let cube_id = (scene.primitives.len() - 1) as u32;
            let seen = |p: DVec2| {
                let k = (p.y.round().clamp(0.0, 719.0) as usize) * 1280 + p.x.round().clamp(0.0, 1279.0) as usize;
                img.primitive[k] == cube_id
            };
            let centre_px = px.iter().copied().sum::<DVec2>() / 4.0;
            if !px.iter().all(|&p| seen(p + (centre_px - p) * 0.05)) || !seen(centre_px) {
                continue;
            }
            let found = dict.identify(&bits);
            assert_eq!(found.map(|f| (f.0, f.2)), Some((m.id, 0)), "{name}: marker {}", m.id);
            decoded += 1;
        }
    }
    assert!(decoded >= 6, "only {decoded} markers were readable");
}

#[test]
fn backgrounds_folder_replaces_the_backdrop_and_keeps_the_poses() {
    let (plain, with, bgs) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let colours = [[250u8, 0, 250], [0, 240, 255]];
    for (i, c) in colours.iter().enumerate() {
        image::RgbImage::from_pixel(40, 30, image::Rgb(*c)).save(bgs.path().join(format!("bg{i}.png"))).unwrap();
    }
    std::fs::write(bgs.path().join("notes.txt"), "ignored").unwrap();
    let loaded = egograsp_host::train::sample::load_backgrounds(bgs.path()).unwrap();
    assert_eq!(loaded.len(), 2);
    synth(&opts(plain.path(), SceneKind::Pairs, 8), &|| {}).unwrap();
    let mut o = opts(with.path(), SceneKind::Pairs, 8);
    o.backgrounds = loaded.into_iter().map(std::sync::Arc::new).collect();
    synth(&o, &|| {}).unwrap();
    let (a, b) = (egosiam::read(plain.path()).unwrap(), egosiam::read(with.path()).unwrap());
    let mut used = [false; 2];
    for (fa, fb) in a.frames.iter().zip(&b.frames) {
        // Same poses and labels; only the backdrop differs.
        assert_eq!(fa.views["with_object"].joints_2d_px, fb.views["with_object"].joints_2d_px);
        let v = &fb.views["with_object"];
        let rgb = image::open(with.path().join(&v.rgb)).unwrap().to_rgb8();
        let hand = image::open(with.path().join(&v.hand_mask)).unwrap().to_luma8();
        let obj = image::open(with.path().join(&v.object_mask)).unwrap().to_luma8();
        let (mut sum, mut n) = ([0.0f64; 3], 0.0);
        for (x, y, p) in rgb.enumerate_pixels() {
            // Away from the silhouettes (blur spreads them by a pixel).
            let near = (x.saturating_sub(2)..(x + 3).min(96)).any(|xx| {
                (y.saturating_sub(2)..(y + 3).min(96))
                    .any(|yy| hand.get_pixel(xx, yy)[0] > 0 || obj.get_pixel(xx, yy)[0] > 0)
            });
            if !near {
                for c in 0..3 {
                    sum[c] += f64::from(p[c]);
                }
                n += 1.0;
            }
        }
        assert!(n > 100.0, "too little backdrop in view");
        let mean = sum.map(|s| s / n);
        let which = colours
            .iter()
            .position(|c| (0..3).all(|k| (mean[k] - f64::from(c[k])).abs() < 6.0))
            .unwrap_or_else(|| panic!("backdrop mean {mean:?} is neither background"));
        used[which] = true;
    }
    assert!(used.iter().any(|&u| u));
    let empty = bgs.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let e = egograsp_host::train::sample::load_backgrounds(&empty).map(|v| v.len()).unwrap_err().to_string();
    assert!(e.contains("empty") && e.contains("PNG or JPEG"), "{e}");
    let e = egograsp_host::train::sample::load_backgrounds(&bgs.path().join("missing"))
        .map(|v| v.len())
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing"), "{e}");
}

/// The share of joints behind the object in the with-object views of `count` pairs.
fn behind_object_share(style: egograsp_host::train::sample::Style, count: usize) -> f64 {
    let mut o = opts(Path::new("unused"), SceneKind::Pairs, 1);
    o.style = style;
    o.width = 64;
    o.height = 64;
    let (mut behind, mut total) = (0usize, 0usize);
    for index in 0..count {
        let frame = egograsp_host::synth::run::render_frame(&o, index);
        let (_, with) = frame.views.iter().find(|(n, _)| *n == "with_object").unwrap();
        total += with.visibility.len();
        behind += with.visibility.iter().filter(|v| **v == Visibility::OccludedByObject).count();
    }
    behind as f64 / total as f64
}

#[test]
fn realistic_pairs_hide_a_realistic_share_of_joints_behind_the_object() {
    use egograsp_host::train::sample::Style;
    // The classic rig hides a few per cent (the reason for the realistic views); the realistic
    // style's pronation, supination and larger objects about 10 % (`dataset check` on 150
    // pairs at 256 px: 2.4 % and 10.5 %).
    let classic = behind_object_share(Style::Classic, 60);
    let realistic = behind_object_share(Style::Realistic, 60);
    assert!(
        classic < 0.05 && realistic > 0.08 && realistic > 2.0 * classic,
        "classic {classic}, realistic {realistic}"
    );
}

#[test]
fn realistic_frames_are_deterministic_and_classic_frames_do_not_depend_on_the_style_code() {
    use egograsp_host::train::sample::{Style, synthetic_pair, synthetic_pair_styled};
    let assets = egograsp_host::synth::look::Assets::default();
    for index in [0u64, 3] {
        let (a, _) = synthetic_pair_styled(9, index, 96, Style::Realistic, &assets);
        let (b, _) = synthetic_pair_styled(9, index, 96, Style::Realistic, &assets);
        assert!(a.rgb == b.rgb && a.joints_2d_px == b.joints_2d_px, "realistic pair {index} not deterministic");
        let (c, _) = synthetic_pair(9, index, 96);
        let (d, _) = synthetic_pair_styled(9, index, 96, Style::Classic, &assets);
        assert!(c.rgb == d.rgb && c.joints_2d_px == d.joints_2d_px);
        assert!(a.rgb != c.rgb, "the realistic style must change the image");
    }
    // Mixed renders about half of the pairs realistic (its own coin, so not the very looks of
    // `Realistic`) and the others exactly classic, labels included.
    let mut realistic = 0;
    for index in 0..40u64 {
        let (m, _) = synthetic_pair_styled(9, index, 32, Style::Mixed, &assets);
        let (c, _) = synthetic_pair_styled(9, index, 32, Style::Classic, &assets);
        if m.rgb != c.rgb {
            realistic += 1;
        } else {
            assert_eq!(m.joints_2d_px, c.joints_2d_px);
        }
    }
    assert!((12..=28).contains(&realistic), "{realistic} of 40 realistic");
}

#[test]
fn rich_lighting_casts_shadows_and_leaves_the_plain_shading_alone() {
    use egograsp_host::camera::{Camera, Intrinsics};
    use egograsp_host::render::{Background, Light, RichLighting, Scene};
    let cam =
        Camera::look_at(Intrinsics::from_fov(64, 64, 0.8), DVec3::ZERO, DVec3::new(0.0, 0.0, 500.0), DVec3::NEG_Y);
    let wall = Primitive {
        shape: Shape::Cuboid {
            centre: DVec3::new(0.0, 0.0, 600.0),
            rotation: glam::DMat3::IDENTITY,
            half_mm: DVec3::new(400.0, 400.0, 5.0),
        },
        surface: Surface::Solid([0.8, 0.8, 0.8]),
        label: Label::Scenery,
    };
    // A ball between the light (travelling +z, from behind the camera) and the wall.
    let ball = Primitive {
        shape: Shape::Sphere { centre: DVec3::new(0.0, 0.0, 450.0), radius: 30.0 },
        surface: Surface::Solid([0.8, 0.2, 0.2]),
        label: Label::Object,
    };
    let rich = RichLighting {
        key_colour: [1.0; 3],
        fill_direction: DVec3::Z,
        fill_colour: [0.0; 3],
        ambient_colour: [1.0; 3],
        specular: 0.0,
        shininess: 10.0,
        skin_wrap: 0.0,
        shadow_softness_rad: 0.01,
        shadow_strength: 0.9,
        blend_mm: 0.0,
    };
    let light = |rich: Option<RichLighting>| Light {
        direction: DVec3::new(0.5, 0.0, 1.0).normalize(),
        ambient: 0.3,
        diffuse: 0.7,
        rich,
    };
    let scene = |prims: Vec<Primitive>, rich: Option<RichLighting>| Scene {
        primitives: prims,
        light: light(rich),
        background: Background::Colour([0.0; 3]),
    };
    let r = Renderer::new(cam);
    // The light comes from the camera's left and behind it: the ball's shadow falls on the
    // wall about 0.12 rad right of the view axis (9 px at this focal length), clear of the ball.
    let at = |img: &image::RgbImage| img.get_pixel(41, 32)[0];
    let lit = r.render(&scene(vec![wall.clone()], Some(rich.clone()))).rgb;
    let shadowed = r.render(&scene(vec![wall.clone(), ball.clone()], Some(rich))).rgb;
    let plain_with = r.render(&scene(vec![wall.clone(), ball.clone()], None)).rgb;
    let plain_without = r.render(&scene(vec![wall], None)).rgb;
    assert_eq!(at(&plain_with), at(&plain_without), "plain shading has no shadows");
    assert!(f32::from(at(&shadowed)) < 0.5 * f32::from(at(&lit)), "shadow {} vs lit {}", at(&shadowed), at(&lit));
}
