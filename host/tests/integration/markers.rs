//! ArUco detection on rendered rig views (1280x720, three cameras with lens distortion, the
//! hand in front of the cube, as `synth --scene rig` writes them): every marker found is a
//! real one facing the camera; every readable marker (facing the camera, cells of 4 px or
//! more, not hidden by the hand, its white margin in view) is found, with each corner
//! within 0.5 px of its projection. Markers found beyond that (smaller, partly hidden) are
//! only required to be real; their corner errors are reported.

use std::sync::Arc;

use egograsp_host::markers::{DetectorParams, detect};
use egograsp_host::synth::run::{SceneKind, SynthOptions, render_frame};
use egograsp_host::synth::sequences;
use glam::{DVec2, DVec3};

#[test]
fn rig_markers_are_found_within_half_a_pixel_of_their_projection() {
    let cube = Arc::new(sequences::rig_cube());
    let dict = cube.dictionary.dictionary();
    let cells = (dict.size + 2) as f64;
    let (mut found, mut readable, mut errors, mut readable_errors) = (0usize, 0usize, Vec::new(), Vec::new());
    let opts = SynthOptions {
        scene: SceneKind::Rig,
        count: 3,
        out: "unused".into(),
        seed: 4,
        width: 1280,
        height: 720,
        backgrounds: Vec::new(),
        style: Default::default(),
        assets: Default::default(),
    };
    for index in 0..3 {
        // The views exactly as `synth --scene rig` writes them (noise included).
        let rendered = render_frame(&opts, index);
        let frame = sequences::rig_frame(4, index, 1280, 720);
        let scene = frame.scene(&cube);
        let world_from_cube = frame.cube_rotation.transpose();
        let to_world = |p: [f64; 3]| world_from_cube * (DVec3::from_array(p) - frame.cube_translation_mm);
        let cube_id = (scene.primitives.len() - 1) as u32;
        for (name, view) in &rendered.views {
            let (cam, img) = (&view.camera, &view.render);
            let gray = image::DynamicImage::ImageRgb8(img.rgb.clone()).to_luma8();
            let detections = detect(&gray, &dict, Some(&cam.intrinsics), &DetectorParams::default());
            let eye = cam.centre_mm();
            // The markers a detector should read: facing the camera, cells of 4 px or more,
            // wholly in the image and not hidden by the hand or the object.
            for m in &cube.markers {
                let corners: Vec<DVec3> = m.corners_mm.iter().map(|&c| to_world(c)).collect();
                let normal = world_from_cube * DVec3::from_array(m.face.normal());
                let centre = corners.iter().copied().sum::<DVec3>() / 4.0;
                let facing = normal.dot((eye - centre).normalize());
                let px: Vec<DVec2> = corners.iter().filter_map(|&c| cam.project(c)).collect();
                let det = detections.iter().find(|d| d.id == m.id);
                if let Some(d) = det {
                    assert!(facing > 0.0 && px.len() == 4, "{name} frame {index}: marker {} found facing away", m.id);
                    errors.extend(d.corners_px.iter().zip(&px).map(|(c, p)| (*c - *p).length()));
                    found += 1;
                }
                if facing <= 0.3 || px.len() < 4 || (0..4).any(|i| (px[i] - px[(i + 1) % 4]).length() < 4.0 * cells) {
                    continue;
                }
                let inside = |p: DVec2| p.x >= 2.0 && p.y >= 2.0 && p.x <= 1277.0 && p.y <= 717.0;
                let centre_px = px.iter().copied().sum::<DVec2>() / 4.0;
                let seen = |p: DVec2| img.primitive[(p.y.round() as usize) * 1280 + p.x.round() as usize] == cube_id;
                // Unhidden: the marker and a ring just outside it (its white margin) are cube.
                let ring = (0..16).all(|s| {
                    let t = s as f64 / 16.0;
                    let (a, b) = (px[(s / 4) % 4], px[(s / 4 + 1) % 4]);
                    let p = a + (b - a) * (t * 4.0).fract();
                    let out = p + (p - centre_px).normalize() * 3.0;
                    inside(out) && seen(p + (centre_px - p) * 0.05) && seen(out)
                });
                if !px.iter().all(|&p| inside(p)) || !ring || !seen(centre_px) {
                    continue;
                }
                readable += 1;
                let det = det.unwrap_or_else(|| panic!("{name} frame {index}: readable marker {} not found", m.id));
                for (i, (c, p)) in det.corners_px.iter().zip(&px).enumerate() {
                    let e = (*c - *p).length();
                    readable_errors.push(e);
                    assert!(e <= 0.5, "{name} frame {index}: marker {} corner {i} is {e:.3} px off", m.id);
                }
            }
        }
    }
    let stats = |e: &mut Vec<f64>| {
        e.sort_by(f64::total_cmp);
        (e.get(e.len() / 2).copied().unwrap_or(f64::NAN), e.last().copied().unwrap_or(f64::NAN))
    };
    let ((m_all, w_all), (m_read, w_read)) = (stats(&mut errors), stats(&mut readable_errors));
    eprintln!(
        "{found} markers found, {readable} readable: corner error median {m_read:.3} px, worst {w_read:.3} px \
         on the readable ones; median {m_all:.3} px, worst {w_all:.3} px on all found"
    );
    assert!(readable >= 10 && found >= readable, "found {found} of {readable}");
}
