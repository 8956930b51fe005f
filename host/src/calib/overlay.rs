//! Overlays for a person to check calibration results: marker outlines with ids and corner 0,
//! the cube's projected edges and axes.

use glam::{DVec2, DVec3};
use image::RgbImage;

use super::pose::{self, Rigid};
use crate::aruco::ArucoCube;
use crate::camera::Intrinsics;
use crate::markers::Detection;
use crate::train::plot::{draw_text, line, put};

const GREEN: [u8; 3] = [40, 220, 60];
const RED: [u8; 3] = [235, 40, 40];
const BLUE: [u8; 3] = [40, 90, 255];
const YELLOW: [u8; 3] = [250, 210, 30];

fn pt(p: DVec2) -> (f32, f32) {
    (p.x as f32, p.y as f32)
}

/// Outlines (green), a red square on corner 0 (the marker's top-left) and the id (yellow).
pub fn draw_detections(img: &mut RgbImage, detections: &[Detection]) {
    for d in detections {
        for i in 0..4 {
            line(img, pt(d.corners_px[i]), pt(d.corners_px[(i + 1) % 4]), GREEN);
        }
        let c0 = d.corners_px[0];
        for dy in -3..=3 {
            for dx in -3..=3 {
                put(img, c0.x.round() as i32 + dx, c0.y.round() as i32 + dy, RED);
            }
        }
        let centre = d.corners_px.iter().copied().sum::<DVec2>() / 4.0;
        let text = d.id.to_string();
        draw_text(img, centre.x as i32 - 4 * text.len() as i32, centre.y as i32 - 5, &text, YELLOW);
    }
}

/// The cube's twelve edges (yellow) and its axes from the frame's corner: x red, y green,
/// z blue, each one edge long.
pub fn draw_cube(img: &mut RgbImage, k: &Intrinsics, cube: &ArucoCube, camera_from_cube: &Rigid) {
    let e = cube.edge_mm;
    let proj = |p: DVec3| pose::project(k, camera_from_cube.apply(p)).map(pt);
    for a in 0..8u32 {
        for axis in 0..3 {
            if a & (1 << axis) != 0 {
                continue;
            }
            let b = a | (1 << axis);
            let corner =
                |c: u32| DVec3::new(f64::from(c & 1) * e, f64::from((c >> 1) & 1) * e, f64::from((c >> 2) & 1) * e);
            if let (Some(p), Some(q)) = (proj(corner(a)), proj(corner(b))) {
                line(img, p, q, YELLOW);
            }
        }
    }
    for (dir, colour) in [(DVec3::X, RED), (DVec3::Y, GREEN), (DVec3::Z, BLUE)] {
        if let (Some(p), Some(q)) = (proj(DVec3::ZERO), proj(dir * e)) {
            line(img, p, q, colour);
        }
    }
}
