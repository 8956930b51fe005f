//! One frame's 3-D hand pose from calibrated views: robust triangulation of the 2-D keypoints,
//! a rigid alignment of the palm for φ, then Levenberg–Marquardt over (θ, φ) on the paper's
//! loss Σ v ω ‖j − Proj(J(θ, γ, φ))‖ with the joint limits as a penalty; the paper's norm is
//! minimised by iteratively reweighted least squares, with a robust kernel on top.

use glam::{DMat3, DVec2, DVec3};
use nalgebra::{DMatrix, DVector, Matrix3, Matrix4};

use crate::calib::lm::{self, LmOptions, Problem};
use crate::camera::Camera;
use crate::hand::{self, HandGeometry, HandParams, NUM_PARAMS, NUM_THETA, THETA_LOWER, THETA_UPPER};
use egograsp::skeleton::NUM_JOINTS;

/// One view of the frame: its camera (camera_from_world) and the 2-D keypoints found in it.
#[derive(Debug, Clone)]
pub struct FitView {
    pub camera: Camera,
    /// Pixels; a NaN keypoint is missing.
    pub keypoints_px: [DVec2; NUM_JOINTS],
    /// The detector's confidence ω in [0, 1]; 0 is missing.
    pub confidence: [f64; NUM_JOINTS],
    /// Whether the keypoint lies inside this view's hand mask (the paper's v: 1 inside,
    /// 0.5 outside).
    pub in_mask: [bool; NUM_JOINTS],
}

/// The robust kernel on each keypoint's pixel error e, as its IRLS weight w(e) (c the
/// scale). All start from the paper's unsquared norm Σ ‖e‖ (w = c / e).
///
/// Chosen by `annotate bench --frames 200` (three views, σ 2 px): at 15 % outliers the 3-D
/// joint error p95 is 4.58 mm with the norm alone, 1.92 mm with `huber`, 2.14 mm with
/// `cauchy`; at 30 %, 10.51, 3.94 and 4.40 mm. The paper's norm already discounts a 100 px
/// outlier tenfold against a quadratic loss, but not enough; `huber` is the default.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, clap::ValueEnum)]
pub enum Kernel {
    /// The paper's loss alone: w = c / e.
    Norm,
    /// The paper's norm below c, and above it the norm's weight times c / e (w = c² / e²:
    /// a loss growing as log e, so a far outlier pulls no harder than a near one).
    Huber,
    /// The paper's norm times 1 / (1 + (e / c)²).
    Cauchy,
}

#[derive(Debug, Clone, Copy)]
pub struct FitOptions {
    pub kernel: Kernel,
    pub scale_px: f64,
    /// Weight of a radian outside the joint limits, in pixels of keypoint error.
    pub limit_weight: f64,
    /// Reweighting rounds (each an LM solve).
    pub rounds: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions { kernel: Kernel::Huber, scale_px: 6.0, limit_weight: 2000.0, rounds: 4 }
    }
}

/// A fitted frame.
#[derive(Debug, Clone)]
pub struct FitResult {
    pub params: HandParams,
    /// The fitted joints in the world frame (mm).
    pub joints_mm: [DVec3; NUM_JOINTS],
    /// Median reprojection error over the keypoints used (px).
    pub median_error_px: f64,
    /// Keypoints whose final error is under 3 kernel scales (the ones the fit believes).
    pub inliers: usize,
    pub keypoints: usize,
    pub iterations: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("{0} view(s) with keypoints: two or more are needed")]
    TooFewViews(usize),
    #[error("only {0} joints could be triangulated: the palm cannot be placed")]
    NoPalm(usize),
    #[error("the solve failed (non-finite residuals at the start)")]
    Diverged,
}

/// The joints that are rigid in the hand frame for any θ: wrist, thumb CMC, the four MCPs.
const PALM: [usize; 6] = [0, 1, 5, 9, 13, 17];

fn usable(v: &FitView, j: usize) -> bool {
    v.confidence[j] > 0.0 && v.keypoints_px[j].is_finite()
}

/// A 3-D point from its rays in several views: linear triangulation (DLT on undistorted
/// normalised coordinates) from the pair of views most others agree with (within `gate_px`),
/// then over all that agree. `None` with fewer than two views.
pub fn triangulate(views: &[(&Camera, DVec2)], gate_px: f64) -> Option<DVec3> {
    let dlt = |set: &[usize]| -> Option<DVec3> {
        let mut a = Matrix4::<f64>::zeros();
        for &i in set {
            let (cam, px) = views[i];
            let n = cam.intrinsics.pixel_to_normalised(px);
            let r = cam.rotation();
            let t = cam.translation_mm();
            // Rows of P = [R | t] (camera_from_world).
            let row = |k: usize| -> [f64; 4] {
                let rr = r.transpose().col(k);
                [rr.x, rr.y, rr.z, [t.x, t.y, t.z][k]]
            };
            let (p0, p1, p2) = (row(0), row(1), row(2));
            for (u, pu) in [(n.x, p0), (n.y, p1)] {
                let eq: [f64; 4] = std::array::from_fn(|c| u * p2[c] - pu[c]);
                let v = nalgebra::Vector4::from(eq);
                a += v * v.transpose();
            }
        }
        let eig = a.symmetric_eigen();
        let (imin, _) = eig.eigenvalues.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1))?;
        let x = eig.eigenvectors.column(imin);
        (x[3].abs() > 1e-12).then(|| DVec3::new(x[0] / x[3], x[1] / x[3], x[2] / x[3])).filter(|p| p.is_finite())
    };
    let error = |p: DVec3, i: usize| -> f64 {
        let (cam, px) = views[i];
        cam.project(p).map_or(f64::INFINITY, |q| (q - px).length())
    };
    if views.len() < 2 {
        return None;
    }
    let mut best: Option<(Vec<usize>, f64)> = None;
    for a in 0..views.len() {
        for b in a + 1..views.len() {
            let Some(p) = dlt(&[a, b]) else { continue };
            let agree: Vec<usize> = (0..views.len()).filter(|&i| error(p, i) <= gate_px).collect();
            let spread: f64 = agree.iter().map(|&i| error(p, i)).sum();
            if agree.len() >= 2
                && best.as_ref().is_none_or(|b| agree.len() > b.0.len() || (agree.len() == b.0.len() && spread < b.1))
            {
                best = Some((agree, spread));
            }
        }
    }
    dlt(&best?.0)
}

/// Rotation and translation taking `from` onto `to` (Kabsch, least squares).
fn kabsch(from: &[DVec3], to: &[DVec3]) -> Option<(DMat3, DVec3)> {
    let n = from.len() as f64;
    let (cf, ct) = (from.iter().copied().sum::<DVec3>() / n, to.iter().copied().sum::<DVec3>() / n);
    let mut h = Matrix3::<f64>::zeros();
    for (f, t) in from.iter().zip(to) {
        let (a, b) = (*f - cf, *t - ct);
        h += nalgebra::Vector3::new(b.x, b.y, b.z) * nalgebra::Vector3::new(a.x, a.y, a.z).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    let rot = DMat3::from_cols_slice(r.as_slice());
    Some((rot, ct - rot * cf))
}

/// Axis-angle of a rotation matrix.
fn axis_angle(r: &DMat3) -> DVec3 {
    glam::DQuat::from_mat3(r).to_scaled_axis()
}

struct FitProblem<'a> {
    geometry: &'a HandGeometry,
    gamma: [f64; 5],
    views: &'a [FitView],
    /// (view, joint, sqrt weight) of each keypoint used.
    terms: Vec<(usize, usize, f64)>,
    limit_weight: f64,
}

impl FitProblem<'_> {
    fn params(&self, p: &DVector<f64>) -> HandParams {
        let mut hp = HandParams { gamma: self.gamma, ..HandParams::default() };
        hp.theta.copy_from_slice(&p.as_slice()[..NUM_THETA]);
        hp.phi.copy_from_slice(&p.as_slice()[NUM_THETA..]);
        hp
    }
}

impl Problem for FitProblem<'_> {
    fn residual_count(&self) -> usize {
        2 * self.terms.len() + NUM_THETA
    }

    fn residuals(&self, p: &DVector<f64>, out: &mut DVector<f64>) -> bool {
        let hp = self.params(p);
        let joints = hand::forward(self.geometry, &hp);
        for (k, &(v, j, s)) in self.terms.iter().enumerate() {
            let view = &self.views[v];
            let Some(q) = view.camera.project(joints[j]) else { return false };
            let e = q - view.keypoints_px[j];
            out[2 * k] = s * e.x;
            out[2 * k + 1] = s * e.y;
        }
        let o = 2 * self.terms.len();
        for i in 0..NUM_THETA {
            let t = hp.theta[i];
            out[o + i] = self.limit_weight * ((THETA_LOWER[i] - t).max(0.0) + (t - THETA_UPPER[i]).max(0.0));
        }
        true
    }

    /// The hand model's exact ∂joints/∂(θ, φ) chained with each view's 2x3 projection
    /// derivative (central differences through the lens).
    fn jacobian(&self, p: &DVector<f64>, jac: &mut DMatrix<f64>) -> bool {
        let hp = self.params(p);
        let (joints, dj) = hand::forward_with_jacobian(self.geometry, &hp);
        jac.fill(0.0);
        for (k, &(v, j, s)) in self.terms.iter().enumerate() {
            let cam = &self.views[v].camera;
            let x = joints[j];
            let mut dproj = [[0.0; 3]; 2];
            for a in 0..3 {
                let mut d = DVec3::ZERO;
                d[a] = 1e-4 * x.length().max(1.0);
                let (Some(hi), Some(lo)) = (cam.project(x + d), cam.project(x - d)) else { return false };
                let g = (hi - lo) / (2.0 * d[a]);
                dproj[0][a] = g.x;
                dproj[1][a] = g.y;
            }
            for c in 0..NUM_PARAMS {
                for r in 0..2 {
                    jac[(2 * k + r, c)] = s * (0..3).map(|a| dproj[r][a] * dj[(3 * j + a, c)]).sum::<f64>();
                }
            }
        }
        let o = 2 * self.terms.len();
        for i in 0..NUM_THETA {
            let t = hp.theta[i];
            jac[(o + i, i)] = if t < THETA_LOWER[i] {
                -self.limit_weight
            } else if t > THETA_UPPER[i] {
                self.limit_weight
            } else {
                0.0
            };
        }
        true
    }
}

/// Fits one frame. `warm` (the previous frame's fit) replaces the triangulated start where
/// given and its palm still fits the triangulation.
pub fn fit_frame(
    geometry: &HandGeometry,
    gamma: [f64; 5],
    views: &[FitView],
    warm: Option<&HandParams>,
    opts: &FitOptions,
) -> Result<FitResult, FitError> {
    let with_points = views.iter().filter(|v| (0..NUM_JOINTS).any(|j| usable(v, j))).count();
    if with_points < 2 {
        return Err(FitError::TooFewViews(with_points));
    }
    // Start: triangulated joints, the palm aligned rigidly.
    let gate = 4.0 * opts.scale_px;
    let tri: Vec<Option<DVec3>> = (0..NUM_JOINTS)
        .map(|j| {
            let obs: Vec<(&Camera, DVec2)> =
                views.iter().filter(|v| usable(v, j)).map(|v| (&v.camera, v.keypoints_px[j])).collect();
            triangulate(&obs, gate)
        })
        .collect();
    let mut start = HandParams { gamma, ..HandParams::default() };
    if let Some(w) = warm {
        start.theta = w.theta;
        start.phi = w.phi;
    }
    let local = hand::forward(geometry, &HandParams { phi: [0.0; 6], ..start });
    let pairs: Vec<(DVec3, DVec3)> = PALM.iter().filter_map(|&j| Some((local[j], tri[j]?))).collect();
    let pairs = if pairs.len() >= 3 {
        pairs
    } else {
        // Not enough of the palm: every triangulated joint, at the start's θ.
        (0..NUM_JOINTS).filter_map(|j| Some((local[j], tri[j]?))).collect()
    };
    if pairs.len() < 3 {
        return Err(FitError::NoPalm(pairs.len()));
    }
    let (from, to): (Vec<DVec3>, Vec<DVec3>) = pairs.into_iter().unzip();
    let (rot, t) = kabsch(&from, &to).ok_or(FitError::NoPalm(from.len()))?;
    let r = axis_angle(&rot);
    let aligned = [r.x, r.y, r.z, t.x, t.y, t.z];
    if warm.is_none() || {
        // A warm start whose palm is over 20 mm from the triangulated one is dropped.
        let joints = hand::forward(geometry, &start);
        PALM.iter().filter_map(|&j| Some((joints[j] - tri[j]?).length())).fold(0.0, f64::max) > 20.0
    } {
        start.phi = aligned;
    }
    let mut p = DVector::from_iterator(NUM_PARAMS, start.theta.iter().chain(&start.phi).copied());
    let keypoints: Vec<(usize, usize)> = (0..views.len())
        .flat_map(|v| (0..NUM_JOINTS).map(move |j| (v, j)))
        .filter(|&(v, j)| usable(&views[v], j))
        .collect();
    let mut iterations = 0;
    let mut errors = vec![f64::INFINITY; keypoints.len()];
    let error_of = |p: &DVector<f64>| -> Vec<f64> {
        let mut hp = HandParams { gamma, ..HandParams::default() };
        hp.theta.copy_from_slice(&p.as_slice()[..NUM_THETA]);
        hp.phi.copy_from_slice(&p.as_slice()[NUM_THETA..]);
        let joints = hand::forward(geometry, &hp);
        keypoints
            .iter()
            .map(|&(v, j)| {
                views[v].camera.project(joints[j]).map_or(f64::INFINITY, |q| (q - views[v].keypoints_px[j]).length())
            })
            .collect()
    };
    for round in 0..opts.rounds.max(1) {
        let current = error_of(&p);
        let terms: Vec<(usize, usize, f64)> = keypoints
            .iter()
            .zip(&current)
            .map(|(&(v, j), &e)| {
                let base = views[v].confidence[j].clamp(0.0, 1.0) * if views[v].in_mask[j] { 1.0 } else { 0.5 };
                // The first round trusts every keypoint equally (quadratic), so that a start
                // far from the answer does not discount the keypoints that would correct it.
                let w = if round == 0 || !e.is_finite() {
                    1.0
                } else {
                    let e = e.max(0.5);
                    let c = opts.scale_px;
                    let robust = match opts.kernel {
                        Kernel::Norm => 1.0,
                        Kernel::Huber => (c / e).min(1.0),
                        Kernel::Cauchy => 1.0 / (1.0 + (e / c).powi(2)),
                    };
                    // IRLS for the paper's unsquared norm: Σ e = Σ (1/e) e².
                    robust * c / e
                };
                (v, j, (base * w).sqrt())
            })
            .collect();
        let problem = FitProblem { geometry, gamma, views, terms, limit_weight: opts.limit_weight };
        let report = lm::solve(
            &problem,
            &mut p,
            &LmOptions { max_iterations: 30, relative_tolerance: 1e-10, initial_lambda: 1e-3 },
        )
        .ok_or(FitError::Diverged)?;
        iterations += report.iterations;
        errors = error_of(&p);
    }
    let mut params = HandParams { gamma, ..HandParams::default() };
    params.theta.copy_from_slice(&p.as_slice()[..NUM_THETA]);
    params.phi.copy_from_slice(&p.as_slice()[NUM_THETA..]);
    let joints_mm = hand::forward(geometry, &params);
    if !joints_mm.iter().all(|j| j.is_finite()) {
        return Err(FitError::Diverged);
    }
    let mut sorted = errors.clone();
    sorted.sort_by(f64::total_cmp);
    Ok(FitResult {
        params,
        joints_mm,
        median_error_px: sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN),
        inliers: errors.iter().filter(|&&e| e < 3.0 * opts.scale_px).count(),
        keypoints: keypoints.len(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;

    #[test]
    fn missing_views_and_nan_keypoints_are_errors_not_panics() {
        let g = HandGeometry::default();
        let cam = Camera::look_at(
            Intrinsics::from_fov(640, 360, 1.0),
            DVec3::new(0.0, 0.0, -500.0),
            DVec3::ZERO,
            DVec3::NEG_Y,
        );
        let truth = HandParams { phi: [0.2, -0.3, 0.1, 0.0, 0.0, 0.0], ..HandParams::default() };
        let joints = hand::forward(&g, &truth);
        let view = |cam: Camera| FitView {
            camera: cam,
            keypoints_px: joints.map(|j| cam.project(j).unwrap_or(DVec2::splat(f64::NAN))),
            confidence: [1.0; NUM_JOINTS],
            in_mask: [true; NUM_JOINTS],
        };
        let one = [view(cam)];
        assert_eq!(fit_frame(&g, [1.0; 5], &one, None, &FitOptions::default()).unwrap_err(), FitError::TooFewViews(1));
        let other = Camera::look_at(cam.intrinsics, DVec3::new(400.0, -100.0, -350.0), DVec3::ZERO, DVec3::NEG_Y);
        let mut two = [view(cam), view(other)];
        for v in &mut two {
            v.keypoints_px = [DVec2::splat(f64::NAN); NUM_JOINTS];
        }
        assert_eq!(fit_frame(&g, [1.0; 5], &two, None, &FitOptions::default()).unwrap_err(), FitError::TooFewViews(0));
        // Exact keypoints in two views, a few of them NaN: the pose comes back.
        let mut two = [view(cam), view(other)];
        two[0].keypoints_px[8] = DVec2::splat(f64::NAN);
        two[1].keypoints_px[3] = DVec2::new(f64::NAN, 1.0);
        let fit = fit_frame(&g, [1.0; 5], &two, None, &FitOptions::default()).unwrap();
        let worst = fit.joints_mm.iter().zip(&joints).map(|(a, b)| (*a - *b).length()).fold(0.0, f64::max);
        assert!(worst < 0.5, "{worst} mm");
        assert_eq!(fit.keypoints, 40);
    }
}
