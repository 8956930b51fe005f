//! Poses from planar targets: rigid transforms, homographies by DLT, the square marker's
//! two poses by IPPE (Collins & Bartoli 2014, as OpenCV's SOLVEPNP_IPPE_SQUARE), and
//! Levenberg–Marquardt refinement of a pose on reprojection error in pixels through the
//! camera's distortion.

use glam::{DMat3, DQuat, DVec2, DVec3};
use nalgebra::{DMatrix, DVector};

use super::lm::{self, LmOptions, Problem};
use crate::camera::Intrinsics;

/// A rigid transform `x_to = rotation · x_from + translation_mm`; named `to_from_from` where
/// it is used (`camera_from_marker`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub rotation: DMat3,
    pub translation_mm: DVec3,
}

impl Rigid {
    pub const IDENTITY: Rigid = Rigid { rotation: DMat3::IDENTITY, translation_mm: DVec3::ZERO };

    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation_mm
    }

    /// `self ∘ inner`: first `inner`, then `self`.
    pub fn compose(&self, inner: &Rigid) -> Rigid {
        Rigid { rotation: self.rotation * inner.rotation, translation_mm: self.apply(inner.translation_mm) }
    }

    pub fn inverse(&self) -> Rigid {
        let rt = self.rotation.transpose();
        Rigid { rotation: rt, translation_mm: -(rt * self.translation_mm) }
    }

    /// Angle (radians) of the rotation taking `self`'s rotation to `other`'s.
    pub fn angle_to(&self, other: &Rigid) -> f64 {
        rotation_angle(&(self.rotation.transpose() * other.rotation))
    }

    pub fn is_finite(&self) -> bool {
        self.rotation.is_finite() && self.translation_mm.is_finite()
    }

    /// Rows of the rotation, for JSON.
    pub fn rotation_rows(&self) -> [[f64; 3]; 3] {
        let r = self.rotation.transpose();
        [r.x_axis.to_array(), r.y_axis.to_array(), r.z_axis.to_array()]
    }
}

/// Rotation angle (radians) of a rotation matrix.
pub fn rotation_angle(r: &DMat3) -> f64 {
    let c = 0.5 * (r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0);
    c.clamp(-1.0, 1.0).acos()
}

/// exp of a rotation vector (axis × angle).
pub fn rotation_from_vector(v: DVec3) -> DMat3 {
    DMat3::from_quat(DQuat::from_scaled_axis(v))
}

/// The nearest rotation to `m` (polar decomposition through the SVD).
pub fn orthonormalise(m: &DMat3) -> DMat3 {
    let a = nalgebra::Matrix3::from_column_slice(&m.to_cols_array());
    let svd = a.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return *m };
    let mut d = nalgebra::Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    DMat3::from_cols_slice(r.as_slice())
}

/// The homography taking `src` to `dst` (four or more correspondences), by the normalised
/// DLT (Hartley): both sets moved to their centroid and scaled to mean distance √2 first.
pub fn homography_dlt(src: &[DVec2], dst: &[DVec2]) -> Option<DMat3> {
    let n = src.len();
    if n < 4 || dst.len() != n {
        return None;
    }
    let normaliser = |pts: &[DVec2]| -> Option<DMat3> {
        let c = pts.iter().copied().sum::<DVec2>() / pts.len() as f64;
        let mean = pts.iter().map(|p| (*p - c).length()).sum::<f64>() / pts.len() as f64;
        if mean < 1e-12 || !mean.is_finite() {
            return None;
        }
        let s = std::f64::consts::SQRT_2 / mean;
        Some(DMat3::from_cols(DVec3::new(s, 0.0, 0.0), DVec3::new(0.0, s, 0.0), DVec3::new(-s * c.x, -s * c.y, 1.0)))
    };
    let (ts, td) = (normaliser(src)?, normaliser(dst)?);
    let rows = (2 * n).max(9);
    let mut a = DMatrix::<f64>::zeros(rows, 9);
    for i in 0..n {
        let p = ts * src[i].extend(1.0);
        let q = td * dst[i].extend(1.0);
        let (x, y) = (p.x / p.z, p.y / p.z);
        let (u, v) = (q.x / q.z, q.y / q.z);
        let r0 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r1 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for k in 0..9 {
            a[(2 * i, k)] = r0[k];
            a[(2 * i + 1, k)] = r1[k];
        }
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t?;
    let (imin, _) = svd.singular_values.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = vt.row(imin);
    // Row-major h into glam's column-major matrix.
    let hn = DMat3::from_cols(DVec3::new(h[0], h[3], h[6]), DVec3::new(h[1], h[4], h[7]), DVec3::new(h[2], h[5], h[8]));
    let hm = td.inverse() * hn * ts;
    let scale = hm.z_axis.z;
    if !hm.is_finite() || hm.determinant().abs() < 1e-300 {
        return None;
    }
    Some(if scale.abs() > 1e-12 { hm * (1.0 / scale) } else { hm })
}

/// The four corners of a square marker of side `marker_mm` in its own frame, OpenCV's
/// IPPE_SQUARE layout: centre at the origin, x right, y up, z out of the marker; in the
/// detection order top-left, top-right, bottom-right, bottom-left.
pub fn square_corners_mm(marker_mm: f64) -> [DVec3; 4] {
    let h = 0.5 * marker_mm;
    [DVec3::new(-h, h, 0.0), DVec3::new(h, h, 0.0), DVec3::new(h, -h, 0.0), DVec3::new(-h, -h, 0.0)]
}

/// IPPE: the two rotations (and translations) of a plane through the origin of its model
/// frame, from the homography `h` (model plane mm → undistorted normalised image) and the
/// model points, which set the translation by linear least squares.
fn ippe(h: &DMat3, model: &[DVec3], normalised: &[DVec2]) -> Option<[Rigid; 2]> {
    let h = *h * (1.0 / h.z_axis.z);
    // The origin's image and the homography's Jacobian there (glam is column-major:
    // h.col(c)[r] = H[r][c]).
    let v = DVec2::new(h.z_axis.x, h.z_axis.y);
    let j = [
        [h.x_axis.x - h.x_axis.z * v.x, h.y_axis.x - h.y_axis.z * v.x],
        [h.x_axis.y - h.x_axis.z * v.y, h.y_axis.y - h.y_axis.z * v.y],
    ];
    // Rv takes the optical axis to the line of sight through v.
    let sight = v.extend(1.0).normalize();
    let axis = DVec3::Z.cross(sight);
    let rv = if axis.length() < 1e-12 {
        DMat3::IDENTITY
    } else {
        DMat3::from_axis_angle(axis.normalize(), sight.z.clamp(-1.0, 1.0).acos())
    };
    // B = [I2 | -v] · Rv[:, :2].
    let b = |r: usize, c: usize| -> f64 {
        let col = rv.col(c);
        let w = [col.x, col.y, col.z];
        w[r] - [v.x, v.y][r] * w[2]
    };
    let bm = [[b(0, 0), b(0, 1)], [b(1, 0), b(1, 1)]];
    let det = bm[0][0] * bm[1][1] - bm[0][1] * bm[1][0];
    if det.abs() < 1e-15 {
        return None;
    }
    let binv = [[bm[1][1] / det, -bm[0][1] / det], [-bm[1][0] / det, bm[0][0] / det]];
    let a: [[f64; 2]; 2] =
        std::array::from_fn(|r| std::array::from_fn(|c| binv[r][0] * j[0][c] + binv[r][1] * j[1][c]));
    // Largest singular value of A.
    let aa00 = a[0][0] * a[0][0] + a[0][1] * a[0][1];
    let aa11 = a[1][0] * a[1][0] + a[1][1] * a[1][1];
    let aa01 = a[0][0] * a[1][0] + a[0][1] * a[1][1];
    let gamma = (0.5 * (aa00 + aa11 + ((aa00 - aa11).powi(2) + 4.0 * aa01 * aa01).sqrt())).sqrt();
    if !(gamma.is_finite() && gamma > 1e-15) {
        return None;
    }
    let r22 = [[a[0][0] / gamma, a[0][1] / gamma], [a[1][0] / gamma, a[1][1] / gamma]];
    // b bᵀ = I - R22ᵀ R22.
    let hm00 = 1.0 - (r22[0][0] * r22[0][0] + r22[1][0] * r22[1][0]);
    let hm11 = 1.0 - (r22[0][1] * r22[0][1] + r22[1][1] * r22[1][1]);
    let hm01 = -(r22[0][0] * r22[0][1] + r22[1][0] * r22[1][1]);
    let mut bb = DVec2::new(hm00.max(0.0).sqrt(), hm11.max(0.0).sqrt());
    if hm01 < 0.0 {
        bb.y = -bb.y;
    }
    let c1 = DVec3::new(r22[0][0], r22[1][0], bb.x);
    let c2 = DVec3::new(r22[0][1], r22[1][1], bb.y);
    let d = c1.cross(c2);
    let r_a = DMat3::from_cols(c1, c2, d);
    let r_b =
        DMat3::from_cols(DVec3::new(c1.x, c1.y, -c1.z), DVec3::new(c2.x, c2.y, -c2.z), DVec3::new(-d.x, -d.y, d.z));
    let solve = |r: DMat3| -> Option<Rigid> {
        let rotation = orthonormalise(&(rv * r));
        let t = translation_for(&rotation, model, normalised)?;
        Some(Rigid { rotation, translation_mm: t })
    };
    Some([solve(r_a)?, solve(r_b)?])
}

/// Least-squares translation given the rotation: each point's ray constraint is linear in t.
fn translation_for(rotation: &DMat3, model: &[DVec3], normalised: &[DVec2]) -> Option<DVec3> {
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for (x, u) in model.iter().zip(normalised) {
        let rx = *rotation * *x;
        let rows = [([1.0, 0.0, -u.x], -(rx.x - u.x * rx.z)), ([0.0, 1.0, -u.y], -(rx.y - u.y * rx.z))];
        for (a, b) in rows {
            let a = nalgebra::Vector3::from(a);
            ata += a * a.transpose();
            atb += a * b;
        }
    }
    let t = ata.try_inverse()? * atb;
    let t = DVec3::new(t.x, t.y, t.z);
    t.is_finite().then_some(t)
}

/// Pixel of a point in the camera frame, `None` behind the camera.
pub fn project(k: &Intrinsics, p_camera: DVec3) -> Option<DVec2> {
    if p_camera.z <= 1e-9 {
        return None;
    }
    Some(k.distort_to_pixel(DVec2::new(p_camera.x / p_camera.z, p_camera.y / p_camera.z)))
}

/// Root-mean-square reprojection error (px) of `object_mm` seen as `image_px` at `pose`;
/// infinite where a point is behind the camera.
pub fn reprojection_rms(k: &Intrinsics, pose: &Rigid, object_mm: &[DVec3], image_px: &[DVec2]) -> f64 {
    let mut sum = 0.0;
    for (x, u) in object_mm.iter().zip(image_px) {
        match project(k, pose.apply(*x)) {
            Some(p) => sum += (p - *u).length_squared(),
            None => return f64::INFINITY,
        }
    }
    (sum / object_mm.len().max(1) as f64).sqrt()
}

/// Reprojection residuals of a pose parametrised as a rotation vector applied on the left of
/// the start's rotation, then the translation.
struct PoseProblem<'a> {
    k: &'a Intrinsics,
    start: DMat3,
    object_mm: &'a [DVec3],
    image_px: &'a [DVec2],
}

impl PoseProblem<'_> {
    fn pose(&self, p: &DVector<f64>) -> Rigid {
        Rigid {
            rotation: rotation_from_vector(DVec3::new(p[0], p[1], p[2])) * self.start,
            translation_mm: DVec3::new(p[3], p[4], p[5]),
        }
    }
}

impl Problem for PoseProblem<'_> {
    fn residual_count(&self) -> usize {
        2 * self.object_mm.len()
    }
    fn residuals(&self, p: &DVector<f64>, out: &mut DVector<f64>) -> bool {
        let pose = self.pose(p);
        for (i, (x, u)) in self.object_mm.iter().zip(self.image_px).enumerate() {
            let Some(q) = project(self.k, pose.apply(*x)) else { return false };
            out[2 * i] = q.x - u.x;
            out[2 * i + 1] = q.y - u.y;
        }
        true
    }
}

/// Refines `start` on the reprojection error of the correspondences; returns the pose and
/// its RMS error (px). The start is returned unchanged where the solve cannot begin.
pub fn refine_pose(k: &Intrinsics, start: &Rigid, object_mm: &[DVec3], image_px: &[DVec2]) -> (Rigid, f64) {
    let problem = PoseProblem { k, start: start.rotation, object_mm, image_px };
    let t = start.translation_mm;
    let mut p = DVector::from_vec(vec![0.0, 0.0, 0.0, t.x, t.y, t.z]);
    let opts = LmOptions { max_iterations: 50, ..LmOptions::default() };
    match lm::solve(&problem, &mut p, &opts) {
        Some(_) => {
            let mut pose = problem.pose(&p);
            pose.rotation = orthonormalise(&pose.rotation);
            let rms = reprojection_rms(k, &pose, object_mm, image_px);
            (pose, rms)
        }
        None => (*start, reprojection_rms(k, start, object_mm, image_px)),
    }
}

/// One solution of a marker's pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerPose {
    pub camera_from_marker: Rigid,
    /// RMS reprojection error of the four corners (px).
    pub reproj_px: f64,
}

/// Both poses of a square marker of side `marker_mm` from its four detected corners (pixels,
/// OpenCV order), each refined by LM; the better one first. `None` for a degenerate quad
/// (collinear corners, a marker seen edge-on, points behind the camera).
pub fn marker_poses(k: &Intrinsics, corners_px: &[DVec2; 4], marker_mm: f64) -> Option<[MarkerPose; 2]> {
    if !(marker_mm.is_finite() && marker_mm > 0.0) || corners_px.iter().any(|c| !c.is_finite()) {
        return None;
    }
    let model = square_corners_mm(marker_mm);
    let normalised: [DVec2; 4] = std::array::from_fn(|i| k.pixel_to_normalised(corners_px[i]));
    // A quad with (nearly) no area has no pose: its homography is singular.
    let area = 0.5
        * (0..4)
            .map(|i| {
                let (a, b) = (corners_px[i], corners_px[(i + 1) % 4]);
                a.perp_dot(b)
            })
            .sum::<f64>()
            .abs();
    let side = (0..4).map(|i| (corners_px[i] - corners_px[(i + 1) % 4]).length()).fold(0.0, f64::max);
    if area < 0.02 * side * side || side < 2.0 {
        return None;
    }
    let model2: Vec<DVec2> = model.iter().map(|p| p.truncate()).collect();
    let h = homography_dlt(&model2, &normalised)?;
    let [a, b] = ippe(&h, &model, &normalised)?;
    let mut out = [a, b].map(|pose| {
        let (pose, rms) = refine_pose(k, &pose, &model, corners_px);
        MarkerPose { camera_from_marker: pose, reproj_px: rms }
    });
    if out.iter().any(|m| !(m.camera_from_marker.is_finite() && m.reproj_px.is_finite())) {
        // One solution behind the camera (possible for the flipped one): keep the other twice.
        let good = out.iter().find(|m| m.camera_from_marker.is_finite() && m.reproj_px.is_finite()).copied()?;
        out = [good, good];
    }
    out.sort_by(|x, y| x.reproj_px.total_cmp(&y.reproj_px));
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Intrinsics {
        let mut k = Intrinsics::from_fov(1280, 720, 70f64.to_radians());
        k.k1 = -0.12;
        k.k2 = 0.03;
        k
    }

    #[test]
    fn homography_maps_its_points() {
        let src = [
            DVec2::new(0.0, 0.0),
            DVec2::new(1.0, 0.0),
            DVec2::new(1.0, 1.0),
            DVec2::new(0.0, 1.0),
            DVec2::new(0.3, 0.6),
        ];
        let truth =
            DMat3::from_cols(DVec3::new(2.0, 0.1, 0.001), DVec3::new(-0.3, 1.5, 0.002), DVec3::new(5.0, 7.0, 1.0));
        let dst: Vec<DVec2> = src.iter().map(|p| truth * p.extend(1.0)).map(|q| q.truncate() / q.z).collect();
        let h = homography_dlt(&src, &dst).unwrap();
        for (p, q) in src.iter().zip(&dst) {
            let r = h * p.extend(1.0);
            assert!((r.truncate() / r.z - *q).length() < 1e-9);
        }
    }

    #[test]
    fn ippe_recovers_the_marker_pose_and_its_mirror() {
        let k = camera();
        let mut rng = crate::rng::Rng::derive(11, 0);
        for case in 0..200 {
            let axis = DVec3::new(rng.f64() - 0.5, rng.f64() - 0.5, rng.f64() - 0.5).normalize();
            // Facing the camera: the marker's z points back toward the camera, tilted up to 70°.
            let tilt = rotation_from_vector(axis.cross(DVec3::Z).normalize_or_zero() * (rng.f64() * 1.2));
            let spin = rotation_from_vector(DVec3::Z * (rng.f64() * std::f64::consts::TAU));
            let rotation = DMat3::from_rotation_x(std::f64::consts::PI) * tilt * spin;
            let t = DVec3::new(rng.f64() * 200.0 - 100.0, rng.f64() * 120.0 - 60.0, 250.0 + rng.f64() * 500.0);
            let truth = Rigid { rotation, translation_mm: t };
            let corners_mm = square_corners_mm(40.0);
            let px: Vec<DVec2> = corners_mm.iter().filter_map(|c| project(&k, truth.apply(*c))).collect();
            let px: [DVec2; 4] = px.try_into().unwrap();
            let sols = marker_poses(&k, &px, 40.0).unwrap_or_else(|| panic!("case {case}"));
            let best = sols
                .iter()
                .min_by(|a, b| a.camera_from_marker.angle_to(&truth).total_cmp(&b.camera_from_marker.angle_to(&truth)));
            let best = best.unwrap();
            assert!(best.camera_from_marker.angle_to(&truth) < 1e-6, "case {case}: {best:?} vs {truth:?}");
            assert!((best.camera_from_marker.translation_mm - t).length() < 1e-4, "case {case}");
            assert!(best.reproj_px < 1e-6);
            // The first solution is the exact one (or equally good: a fronto-parallel marker).
            assert!(sols[0].reproj_px <= sols[1].reproj_px);
            let r = sols[0].camera_from_marker.rotation;
            assert!((r.determinant() - 1.0).abs() < 1e-9 && (r.transpose() * r).abs_diff_eq(DMat3::IDENTITY, 1e-9));
        }
    }

    #[test]
    fn degenerate_quads_have_no_pose() {
        let k = camera();
        let line =
            [DVec2::new(100.0, 100.0), DVec2::new(200.0, 100.0), DVec2::new(300.0, 100.0), DVec2::new(400.0, 100.0)];
        assert!(marker_poses(&k, &line, 40.0).is_none());
        let point = [DVec2::new(100.0, 100.0); 4];
        assert!(marker_poses(&k, &point, 40.0).is_none());
        let nan = [DVec2::new(f64::NAN, 1.0), DVec2::ZERO, DVec2::ONE, DVec2::X];
        assert!(marker_poses(&k, &nan, 40.0).is_none());
    }
}
