//! Pinhole cameras with OpenCV's distortion model (k1, k2, p1, p2, k3) and extrinsics, in
//! OpenCV's conventions: camera frame x right, y down, z forward; pixel centres at integer
//! coordinates.

use glam::{DMat3, DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// Intrinsics of a pinhole camera with OpenCV's five distortion terms (the rig renderer uses
/// k1 and k2; p1, p2 and k3 are written only when non-zero, so older files read unchanged).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default, skip_serializing_if = "is_zero")]
    pub p1: f64,
    #[serde(default, skip_serializing_if = "is_zero")]
    pub p2: f64,
    #[serde(default, skip_serializing_if = "is_zero")]
    pub k3: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl Intrinsics {
    /// A camera of `width x height` with a horizontal field of view `hfov_rad`, centred.
    pub fn from_fov(width: u32, height: u32, hfov_rad: f64) -> Self {
        let fx = 0.5 * width as f64 / (0.5 * hfov_rad).tan();
        Intrinsics {
            width,
            height,
            fx,
            fy: fx,
            cx: 0.5 * (width as f64 - 1.0),
            cy: 0.5 * (height as f64 - 1.0),
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        }
    }

    fn distortion(&self, r2: f64) -> f64 {
        1.0 + self.k1 * r2 + self.k2 * r2 * r2 + self.k3 * r2 * r2 * r2
    }

    fn tangential(&self) -> bool {
        self.p1 != 0.0 || self.p2 != 0.0
    }

    /// Normalised image coordinates to distorted normalised coordinates (OpenCV's model).
    pub fn distort_normalised(&self, n: DVec2) -> DVec2 {
        let r2 = n.length_squared();
        let d = self.distortion(r2);
        if !self.tangential() {
            return n * d;
        }
        DVec2::new(
            n.x * d + 2.0 * self.p1 * n.x * n.y + self.p2 * (r2 + 2.0 * n.x * n.x),
            n.y * d + self.p1 * (r2 + 2.0 * n.y * n.y) + 2.0 * self.p2 * n.x * n.y,
        )
    }

    /// Normalised image coordinates (x/z, y/z) to pixels.
    pub fn distort_to_pixel(&self, n: DVec2) -> DVec2 {
        if !self.tangential() {
            // Kept in this order so that renders and labels stay bit-identical.
            let d = self.distortion(n.length_squared());
            return DVec2::new(self.fx * n.x * d + self.cx, self.fy * n.y * d + self.cy);
        }
        let d = self.distort_normalised(n);
        DVec2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy)
    }

    /// The camera matrix K as rows.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]
    }

    /// Pixels to normalised image coordinates, inverting the distortion by Newton steps.
    pub fn pixel_to_normalised(&self, px: DVec2) -> DVec2 {
        let target = DVec2::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy);
        if self.tangential() {
            return self.undistort_newton(target);
        }
        // Distortion is radial: solve r * d(r^2) = |target| for r.
        let rt = target.length();
        if rt < 1e-15 {
            return target;
        }
        let mut r = rt;
        for _ in 0..20 {
            let r2 = r * r;
            let f = r * self.distortion(r2) - rt;
            let df = 1.0 + 3.0 * self.k1 * r2 + 5.0 * self.k2 * r2 * r2 + 7.0 * self.k3 * r2 * r2 * r2;
            if df.abs() < 1e-12 {
                break;
            }
            let step = f / df;
            r -= step;
            if step.abs() < 1e-14 {
                break;
            }
        }
        target * (r / rt)
    }

    /// Inverts the full model (radial and tangential) by Newton steps on both coordinates,
    /// with a numerical Jacobian: a few steps reach 1e-12 where OpenCV's fixed-point loop
    /// stops at its iteration count.
    fn undistort_newton(&self, target: DVec2) -> DVec2 {
        let mut n = target;
        for _ in 0..30 {
            let f = self.distort_normalised(n) - target;
            if f.length() < 1e-14 {
                break;
            }
            let h = 1e-7;
            let jx = (self.distort_normalised(n + DVec2::new(h, 0.0)) - self.distort_normalised(n)) / h;
            let jy = (self.distort_normalised(n + DVec2::new(0.0, h)) - self.distort_normalised(n)) / h;
            let det = jx.x * jy.y - jy.x * jx.y;
            if det.abs() < 1e-12 {
                break;
            }
            let step = DVec2::new(jy.y * f.x - jy.x * f.y, -jx.y * f.x + jx.x * f.y) / det;
            n -= step;
            if step.length() < 1e-15 {
                break;
            }
        }
        n
    }
}

/// A camera: intrinsics plus the rigid map from the world frame to the camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    /// x_camera = camera_from_world_rotation · x_world + camera_from_world_translation_mm.
    pub camera_from_world_rotation: [[f64; 3]; 3],
    pub camera_from_world_translation_mm: [f64; 3],
}

impl Camera {
    pub fn new(intrinsics: Intrinsics, rotation: DMat3, translation_mm: DVec3) -> Self {
        Camera {
            intrinsics,
            camera_from_world_rotation: rotation.transpose().to_cols_array_2d(),
            camera_from_world_translation_mm: translation_mm.to_array(),
        }
    }

    /// A camera at `eye_mm` looking at `target_mm`, image "up" toward `up` (world).
    pub fn look_at(intrinsics: Intrinsics, eye_mm: DVec3, target_mm: DVec3, up: DVec3) -> Self {
        let z = (target_mm - eye_mm).normalize();
        let x = z.cross(up).normalize(); // image right
        let y = z.cross(x); // image down
        // Rows of the camera_from_world rotation are the camera axes in world coordinates.
        let rotation = DMat3::from_cols(x, y, z).transpose();
        Camera::new(intrinsics, rotation, -(rotation * eye_mm))
    }

    /// Rotation world → camera.
    pub fn rotation(&self) -> DMat3 {
        // Stored row-major.
        DMat3::from_cols_array_2d(&self.camera_from_world_rotation).transpose()
    }

    pub fn translation_mm(&self) -> DVec3 {
        DVec3::from_array(self.camera_from_world_translation_mm)
    }

    pub fn to_camera(&self, world_mm: DVec3) -> DVec3 {
        self.rotation() * world_mm + self.translation_mm()
    }

    /// Centre of the camera in the world frame.
    pub fn centre_mm(&self) -> DVec3 {
        -(self.rotation().transpose() * self.translation_mm())
    }

    /// Pixel of a camera-frame point; `None` behind the camera.
    pub fn project_camera(&self, p: DVec3) -> Option<DVec2> {
        if p.z <= 1e-9 {
            return None;
        }
        Some(self.intrinsics.distort_to_pixel(DVec2::new(p.x / p.z, p.y / p.z)))
    }

    /// Pixel of a world point; `None` behind the camera.
    pub fn project(&self, world_mm: DVec3) -> Option<DVec2> {
        self.project_camera(self.to_camera(world_mm))
    }

    /// Unit ray direction (camera frame) through a pixel.
    pub fn ray_camera(&self, px: DVec2) -> DVec3 {
        let n = self.intrinsics.pixel_to_normalised(px);
        DVec3::new(n.x, n.y, 1.0).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_and_ray_are_inverse_with_distortion() {
        let mut k = Intrinsics::from_fov(640, 480, 1.4);
        k.k1 = -0.21;
        k.k2 = 0.05;
        let cam =
            Camera::look_at(k, DVec3::new(10.0, -200.0, 50.0), DVec3::new(0.0, 0.0, 400.0), DVec3::new(0.0, -1.0, 0.0));
        for &(u, v) in &[(0.0, 0.0), (639.0, 479.0), (320.0, 11.5), (100.25, 400.75)] {
            let px = DVec2::new(u, v);
            let ray = cam.ray_camera(px);
            let back = cam.project_camera(ray * 537.0).unwrap();
            assert!((back - px).length() < 1e-6, "{px:?} -> {back:?}");
        }
        // Camera centre projects nowhere; a point ahead lands at the principal point.
        let ahead = cam.rotation().transpose() * DVec3::new(0.0, 0.0, 300.0) + cam.centre_mm();
        let p = cam.project(ahead).unwrap();
        assert!((p - DVec2::new(k.cx, k.cy)).length() < 1e-9);
        assert!(cam.project(cam.centre_mm() - (ahead - cam.centre_mm())).is_none());
    }

    #[test]
    fn full_opencv_model_inverts_and_matches_its_formula() {
        let mut k = Intrinsics::from_fov(1280, 720, 1.3);
        (k.k1, k.k2, k.p1, k.p2, k.k3) = (-0.28, 0.09, 0.0012, -0.0008, -0.012);
        for &(u, v) in &[(0.0, 0.0), (1279.0, 719.0), (640.0, 12.5), (100.25, 600.75)] {
            let px = DVec2::new(u, v);
            let n = k.pixel_to_normalised(px);
            assert!((k.distort_to_pixel(n) - px).length() < 1e-8, "{px:?}");
        }
        // OpenCV's formula at one point, written out.
        let (x, y) = (0.3, -0.2);
        let r2: f64 = x * x + y * y;
        let radial = 1.0 - 0.28 * r2 + 0.09 * r2 * r2 - 0.012 * r2 * r2 * r2;
        let xd = x * radial + 2.0 * 0.0012 * x * y - 0.0008 * (r2 + 2.0 * x * x);
        let yd = y * radial + 0.0012 * (r2 + 2.0 * y * y) + 2.0 * -0.0008 * x * y;
        let p = k.distort_to_pixel(DVec2::new(x, y));
        assert!((p - DVec2::new(k.fx * xd + k.cx, k.fy * yd + k.cy)).length() < 1e-9);
    }

    #[test]
    fn look_at_axes_follow_opencv() {
        let k = Intrinsics::from_fov(100, 100, 1.0);
        // Looking down +z from the origin with world -y up: identity rotation.
        let cam = Camera::look_at(k, DVec3::ZERO, DVec3::Z, DVec3::NEG_Y);
        assert!((cam.rotation() - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-12));
        // A point to the right (+x) projects right of centre, one below (+y) below it.
        let p = cam.project(DVec3::new(10.0, 5.0, 100.0)).unwrap();
        assert!(p.x > k.cx && p.y > k.cy);
        let json = serde_json::to_string(&cam).unwrap();
        let back: Camera = serde_json::from_str(&json).unwrap();
        assert_eq!(back, cam);
    }
}
