//! Overlays for the relabel queue: the fitted skeleton (green), the keypoints it was fitted to
//! (red crosses) and a yellow line from each keypoint to its fitted joint, so a person sees at
//! a glance which detections the fit disagreed with.

use glam::DVec2;
use image::RgbImage;

use crate::train::plot::{draw_text, line, put};
use egograsp::skeleton::{BONES, NUM_JOINTS};

/// Draws one view's fit: `keypoints_px` (NaN: missing) against `fitted_px`, with a caption.
pub fn draw_fit(
    img: &mut RgbImage,
    keypoints_px: &[DVec2; NUM_JOINTS],
    fitted_px: &[DVec2; NUM_JOINTS],
    caption: &str,
) {
    let pt = |p: DVec2| (p.x as f32, p.y as f32);
    for (k, f) in keypoints_px.iter().zip(fitted_px) {
        if k.is_finite() && f.is_finite() {
            line(img, pt(*k), pt(*f), [250, 210, 30]);
        }
    }
    for &(a, b) in &BONES {
        if fitted_px[a].is_finite() && fitted_px[b].is_finite() {
            line(img, pt(fitted_px[a]), pt(fitted_px[b]), [40, 220, 60]);
        }
    }
    for k in keypoints_px.iter().filter(|k| k.is_finite()) {
        let (x, y) = (k.x.round() as i32, k.y.round() as i32);
        for d in -3..=3 {
            put(img, x + d, y + d, [235, 40, 40]);
            put(img, x + d, y - d, [235, 40, 40]);
        }
    }
    draw_text(img, 6, 6, caption, [255, 255, 255]);
}
