//! `egograsp-host synth-bench`: rendering speed of the synthetic rig, as medians of repeated runs.

use std::time::Instant;

use crate::hand::HandGeometry;
use crate::render::Renderer;
use crate::rng::Rng;
use crate::synth::scene;

/// Median seconds of `runs` renders (scene, image, masks, depth, visibility; the camera's ray
/// table built beforehand) of one sampled moment at `width x height` (one thread),
/// the camera either framing the hand (a crop) or the whole egocentric view.
pub fn median_render_secs(width: u32, height: u32, crop: bool, runs: usize) -> f64 {
    let geometry = HandGeometry::default();
    let mut times = Vec::with_capacity(runs);
    for i in 0..runs {
        let mut rng = Rng::derive(99, i as u64);
        let moment = scene::sample_moment(&geometry, None, &mut rng);
        let camera = if crop {
            moment.crop_camera(width, height)
        } else {
            let mut k = crate::camera::Intrinsics::from_fov(width, height, 1.6);
            k.k1 = -0.08;
            crate::camera::Camera::look_at(k, glam::DVec3::ZERO, glam::DVec3::Z, glam::DVec3::NEG_Y)
        };
        // The per-pixel ray table depends on the intrinsics only and is built once per camera.
        let renderer = Renderer::new(camera);
        let start = Instant::now();
        let s = moment.scene(true);
        let view = scene::render_view(&renderer, &s, &moment.joints_mm);
        std::hint::black_box(&view);
        times.push(start.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// Median seconds per view of a full rig frame at `width x height`: the hand, its object
/// and the ArUco cube, seen by each of the rig's three cameras with the rig's supersampled
/// edges, as `synth --scene rig` renders them (ray tables built beforehand, one thread).
pub fn median_rig_view_secs(width: u32, height: u32, runs: usize) -> f64 {
    use crate::synth::{run::RIG_SUPERSAMPLING, sequences};
    let cube = std::sync::Arc::new(sequences::rig_cube());
    let mut times = Vec::with_capacity(runs * 3);
    for i in 0..runs {
        let frame = sequences::rig_frame(99, i, width, height);
        let s = frame.scene(&cube);
        for (_, cam) in &frame.cameras {
            let renderer = Renderer::with_supersampling(*cam, RIG_SUPERSAMPLING);
            let start = Instant::now();
            let view = scene::render_view(&renderer, &s, &frame.moment.joints_mm);
            std::hint::black_box(&view);
            times.push(start.elapsed().as_secs_f64());
        }
    }
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}
