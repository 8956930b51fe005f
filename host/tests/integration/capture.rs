//! `capture pairs --from DIR`: pairs rendered on a green screen, the hand still or moved
//! between the sets; the keyed stillness check keeps the still ones as session frames and
//! rejects the moved ones with their score; a view without a screen is a clear error.

use std::path::Path;

use crate::common;

use common::host;
use egograsp_host::annotate::pairs::{GREEN_SCREEN, onion_skin};
use egograsp_host::hand::HandGeometry;
use egograsp_host::render::{Background, Renderer};
use egograsp_host::rng::Rng;
use egograsp_host::synth::scene::{degrade, sample_moment};
use glam::DVec3;

/// Pair `i` for camera `cam`: (with object, without object), the hand moved by `moved_mm`
/// between them; `screen` false puts a procedural backdrop behind instead.
fn pair(i: u64, moved_mm: f64, screen: bool) -> (image::RgbImage, image::RgbImage) {
    let mut rng = Rng::derive(77, i);
    let mut moment = sample_moment(&HandGeometry::default(), None, &mut rng);
    if screen {
        moment.background = Background::Colour(GREEN_SCREEN);
    }
    let renderer = Renderer::new(moment.crop_camera(200, 200));
    let mut with = renderer.render(&moment.scene(true)).rgb;
    let dir = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize_or_zero();
    let mut later = moment.clone();
    for j in &mut later.joints_mm {
        *j += dir * moved_mm;
    }
    let mut without = renderer.render(&later.scene(false)).rgb;
    let mut noise = Rng::derive(78, i);
    degrade(&mut with, 2.0, false, &mut noise);
    degrade(&mut without, 2.0, false, &mut noise);
    (with, without)
}

fn write(dir: &Path, index: usize, cam: &str, p: &(image::RgbImage, image::RgbImage)) {
    for (sub, img) in [("with", &p.0), ("without", &p.1)] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
        img.save(dir.join(sub).join(format!("{index:06}_{cam}.png"))).unwrap();
    }
}

#[test]
fn still_pairs_are_kept_and_moved_pairs_rejected_from_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    // Pairs 0, 2, 4: still in both cameras; 1 and 3: the hand moved 8 mm (seen by both).
    // Pair indices whose object lies wholly inside the hand's outline are avoided (the keyed
    // check cannot see such an object against the screen and rejects the pair: docs).
    let picks = [0u64, 1, 2, 3, 5];
    for (k, &i) in picks.iter().enumerate() {
        let moved = if k % 2 == 1 { 8.0 } else { 0.0 };
        write(&src, k, "ego", &pair(i, moved, true));
        write(&src, k, "left", &pair(i + 100, moved, true));
    }
    let out = tmp.path().join("session");
    let (rc, stdout, err) =
        host(&["capture", "pairs", "--from", src.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(rc, 0, "{err}");
    assert!(stdout.contains("3 of 5 pairs accepted, 2 rejected"), "{stdout}\n{err}");
    assert!(err.contains("pair 1: rejected") && err.contains("the hand moved between the sets"), "{err}");
    let log: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(out.join("capture.json")).unwrap()).unwrap();
    for (k, l) in log.iter().enumerate() {
        assert_eq!(l["accepted"], k % 2 == 0, "pair {k}: {l}");
        for v in l["views"].as_array().unwrap() {
            let share = v["changed_share"].as_f64().unwrap();
            if k % 2 == 0 {
                assert!(share <= 0.006, "still pair {k}: {share}");
            }
        }
    }
    // The accepted pairs are session frames 0..3: the no-object views for calib and annotate,
    // the with-object images beside them.
    for f in 0..3 {
        let rec: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(format!("frames/{f:06}.json"))).unwrap()).unwrap();
        for cam in ["ego", "left"] {
            let rgb = out.join(rec["views"][cam]["rgb"].as_str().unwrap());
            let with = out.join(rec["with_object"][cam].as_str().unwrap());
            assert!(image::open(&rgb).is_ok() && image::open(&with).is_ok(), "{rec}");
        }
    }
    assert!(!out.join("frames/000003.json").exists());

    // No green screen: the check cannot key the hand, and says so; --no-qa keeps the pairs.
    let plain = tmp.path().join("plain");
    write(&plain, 0, "ego", &pair(0, 0.0, false));
    let out2 = tmp.path().join("session2");
    let (rc, _, err) = host(&["capture", "pairs", "--from", plain.to_str().unwrap(), "--out", out2.to_str().unwrap()]);
    assert_ne!(rc, 0);
    assert!(err.contains("camera ego") && err.contains("green screen") && err.contains("--no-qa"), "{err}");
    let (rc, stdout, err) =
        host(&["capture", "pairs", "--from", plain.to_str().unwrap(), "--out", out2.to_str().unwrap(), "--no-qa"]);
    assert_eq!(rc, 0, "{err}");
    assert!(stdout.contains("1 of 1 pairs accepted"), "{stdout}");
    // A camera that is not there is an error naming it, not a panic.
    let (rc, _, err) = host(&["capture", "pairs", "--camera", "ego=/dev/video-none", "--out", out2.to_str().unwrap()]);
    assert_ne!(rc, 0);
    assert!(err.contains("/dev/video-none") && !err.contains("panicked"), "{err}");
}

#[test]
fn the_onion_skin_is_half_of_each() {
    let a = image::RgbImage::from_pixel(4, 4, image::Rgb([200, 0, 100]));
    let b = image::RgbImage::from_pixel(4, 4, image::Rgb([0, 100, 50]));
    assert_eq!(onion_skin(&a, &b, 0.5).get_pixel(1, 2).0, [100, 50, 75]);
    assert_eq!(onion_skin(&a, &image::RgbImage::new(2, 2), 0.5).dimensions(), (2, 2));
}
