//! Camera intrinsics from views of a target (cube or flat board): Zhang's closed form from
//! the per-plane homographies, then Levenberg–Marquardt over fx, fy, cx, cy, the distortion
//! and every view's pose on the reprojection error in pixels; one round of outlier markers
//! removed; per-view errors, standard deviations and warnings for views that add little.

use glam::{DMat3, DVec2, DVec3};
use nalgebra::{DMatrix, DVector};

use super::lm::{self, LmOptions, Problem};
use super::pose::{self, Rigid, homography_dlt, orthonormalise, rotation_from_vector};
use super::target::{Correspondences, Target};
use crate::camera::Intrinsics;

/// Which distortion terms are estimated (OpenCV's model; the others stay zero).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, clap::ValueEnum)]
pub enum DistortionModel {
    /// No distortion.
    None,
    /// k1, k2 (the paper's rig; OpenCV's default minus k3).
    #[default]
    Radial,
    /// k1, k2, p1, p2, k3.
    Full,
}

impl DistortionModel {
    /// Indices into [k1, k2, p1, p2, k3] that are free.
    fn free(self) -> &'static [usize] {
        match self {
            DistortionModel::None => &[],
            DistortionModel::Radial => &[0, 1],
            DistortionModel::Full => &[0, 1, 2, 3, 4],
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct IntrinsicsOptions {
    pub model: DistortionModel,
    /// A view needs this many markers of the target to take part.
    pub min_markers: usize,
}

impl Default for IntrinsicsOptions {
    fn default() -> Self {
        IntrinsicsOptions { model: DistortionModel::Radial, min_markers: 2 }
    }
}

/// One view's input.
#[derive(Debug, Clone)]
pub struct ViewInput {
    pub name: String,
    pub correspondences: Correspondences,
}

/// One view's outcome.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ViewResult {
    pub name: String,
    pub markers: usize,
    pub used: bool,
    /// RMS reprojection error over the view's inlier corners (px); absent for unused views.
    pub rms_px: Option<f64>,
    /// Markers dropped as outliers after the first solve.
    pub outlier_markers: usize,
    /// camera_from_target (rows, mm).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rotation: Option<[[f64; 3]; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub translation_mm: Option<[f64; 3]>,
    /// Largest angle between a seen plane's normal and the optical axis (degrees): near 0,
    /// the view says little about the focal length.
    pub tilt_deg: f64,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub flags: Vec<String>,
}

/// The result.
#[derive(Debug, Clone)]
pub struct IntrinsicsCalibration {
    pub intrinsics: Intrinsics,
    /// Zhang's closed-form start (no distortion).
    pub initial: Intrinsics,
    pub rms_px: f64,
    pub views: Vec<ViewResult>,
    /// One standard deviation of [fx, fy, cx, cy, k1, k2, p1, p2, k3] from the solution's
    /// covariance (zero for terms held fixed).
    pub std_dev: [f64; 9],
    pub warnings: Vec<String>,
    pub points: usize,
    pub iterations: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IntrinsicsError {
    #[error("{usable} usable views (at least {min_markers} markers of the target each), {needed} needed")]
    TooFewViews { usable: usize, needed: usize, min_markers: usize },
    #[error("degenerate views: {0}")]
    Degenerate(String),
    #[error("the solve did not converge from Zhang's start")]
    NoSolution,
}

/// Views with fewer usable views than this are refused: the per-view poses take six
/// unknowns each and the focal length needs varied tilts.
pub const MIN_VIEWS: usize = 3;

struct Prepared<'a> {
    c: &'a Correspondences,
    /// (plane, homography plane-mm → pixels) for planes with 2 markers or more.
    homographies: Vec<(usize, DMat3)>,
}

/// Calibrates a `width x height` camera from `views` of `target`.
pub fn calibrate(
    width: u32,
    height: u32,
    target: &Target,
    views: &[ViewInput],
    opts: &IntrinsicsOptions,
) -> Result<IntrinsicsCalibration, IntrinsicsError> {
    let mut results: Vec<ViewResult> = views
        .iter()
        .map(|v| ViewResult {
            name: v.name.clone(),
            markers: v.correspondences.ids.len(),
            used: false,
            rms_px: None,
            outlier_markers: 0,
            rotation: None,
            translation_mm: None,
            tilt_deg: 0.0,
            flags: Vec::new(),
        })
        .collect();
    let mut prepared: Vec<(usize, Prepared<'_>)> = Vec::new();
    for (i, v) in views.iter().enumerate() {
        let c = &v.correspondences;
        if c.ids.len() < opts.min_markers {
            results[i].flags.push(format!(
                "{} markers of the target, {} needed: skipped",
                c.ids.len(),
                opts.min_markers
            ));
            continue;
        }
        let mut homographies = Vec::new();
        for (p, plane) in target.planes.iter().enumerate() {
            let idx: Vec<usize> = (0..c.plane.len()).filter(|&k| c.plane[k] == p).collect();
            if idx.len() < 8 {
                continue;
            }
            let src: Vec<DVec2> = idx.iter().map(|&k| plane.coords(c.object_mm[k])).collect();
            let dst: Vec<DVec2> = idx.iter().map(|&k| c.image_px[k]).collect();
            if let Some(h) = homography_dlt(&src, &dst) {
                homographies.push((p, h));
            }
        }
        if homographies.is_empty() {
            results[i].flags.push("no plane of the target shows 2 markers: skipped".into());
            continue;
        }
        prepared.push((i, Prepared { c, homographies }));
    }
    if prepared.len() < MIN_VIEWS {
        return Err(IntrinsicsError::TooFewViews {
            usable: prepared.len(),
            needed: MIN_VIEWS,
            min_markers: opts.min_markers,
        });
    }
    let all_h: Vec<DMat3> = prepared.iter().flat_map(|(_, p)| p.homographies.iter().map(|h| h.1)).collect();
    let initial = zhang(&all_h, width, height).or_else(|| centred_focal(&all_h, width, height)).ok_or_else(|| {
        IntrinsicsError::Degenerate(
            "the homographies do not fix a focal length: the target is seen at nearly the same angle in every \
                 view (tilt it 20-45 degrees in different directions)"
                .into(),
        )
    })?;
    // Starting poses: each plane's homography gives one; the one that fits the whole view best.
    let mut starts = Vec::with_capacity(prepared.len());
    for (i, p) in &prepared {
        let mut best: Option<(Rigid, f64)> = None;
        let mut tilt = 0.0f64;
        for &(plane_index, h) in &p.homographies {
            let Some(camera_from_plane) = pose_from_homography(&initial, &h) else { continue };
            let normal = camera_from_plane.rotation.z_axis;
            tilt = tilt.max(normal.z.abs().clamp(-1.0, 1.0).acos().to_degrees());
            let plane = target.planes[plane_index];
            let target_from_plane = Rigid {
                rotation: DMat3::from_cols(plane.u, plane.v, plane.u.cross(plane.v)),
                translation_mm: plane.origin,
            };
            let start = camera_from_plane.compose(&target_from_plane.inverse());
            let (refined, rms) = pose::refine_pose(&initial, &start, &p.c.object_mm, &p.c.image_px);
            if rms.is_finite() && best.as_ref().is_none_or(|b| rms < b.1) {
                best = Some((refined, rms));
            }
        }
        results[*i].tilt_deg = tilt;
        match best {
            Some((pose, _)) => starts.push(Some(pose)),
            None => {
                results[*i].flags.push("no pose from its homographies: skipped".into());
                starts.push(None);
            }
        }
    }
    let mut used: Vec<(usize, &Correspondences, Rigid, Vec<bool>)> = prepared
        .iter()
        .zip(&starts)
        .filter_map(|((i, p), s)| s.map(|s| (*i, p.c, s, vec![true; p.c.ids.len()])))
        .collect();
    if used.len() < MIN_VIEWS {
        return Err(IntrinsicsError::TooFewViews {
            usable: used.len(),
            needed: MIN_VIEWS,
            min_markers: opts.min_markers,
        });
    }
    if used.iter().all(|u| results[u.0].tilt_deg < 8.0) {
        return Err(IntrinsicsError::Degenerate(
            "every view sees the target nearly face-on (tilt under 8 degrees): the focal length is not observable; \
             tilt the target 20-45 degrees in different directions"
                .into(),
        ));
    }
    let mut k = initial;
    let mut iterations = 0;
    // Solve, drop markers far off the first fit, solve again.
    for round in 0..2 {
        let (solved, it) = solve_all(&k, opts.model, &used).ok_or(IntrinsicsError::NoSolution)?;
        iterations += it;
        k = solved.0;
        for (u, pose) in used.iter_mut().zip(solved.1) {
            u.2 = pose;
        }
        if round == 1 {
            break;
        }
        let errors: Vec<f64> = used.iter().flat_map(|u| marker_errors(&k, u.1, &u.2)).collect();
        let mut sorted = errors.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
        let limit = (6.0 * median).max(1.5);
        let mut dropped = 0;
        for u in used.iter_mut() {
            for (m, e) in marker_errors(&k, u.1, &u.2).into_iter().enumerate() {
                if e > limit {
                    u.3[m] = false;
                    dropped += 1;
                }
            }
        }
        if dropped == 0 {
            break;
        }
    }
    // Per-view figures and flags.
    let mut sum2 = 0.0;
    let mut points = 0usize;
    for u in &used {
        let r = &mut results[u.0];
        r.used = true;
        r.outlier_markers = u.3.iter().filter(|&&keep| !keep).count();
        let (s, n) = view_sum2(&k, u.1, &u.2, &u.3);
        sum2 += s;
        points += n;
        r.rms_px = Some((s / n.max(1) as f64).sqrt());
        r.rotation = Some(u.2.rotation_rows());
        r.translation_mm = Some(u.2.translation_mm.to_array());
    }
    let rms_px = (sum2 / points.max(1) as f64).sqrt();
    let mut warnings = Vec::new();
    for u in &used {
        let r = &mut results[u.0];
        if r.rms_px.is_some_and(|e| e > 3.0 * rms_px.max(0.05)) {
            r.flags.push(format!(
                "error {:.3} px, over 3x the overall {rms_px:.3} px: blurred or misread?",
                r.rms_px.unwrap_or(0.0)
            ));
        }
        if r.tilt_deg < 8.0 {
            r.flags.push(format!("target nearly face-on ({:.1} degrees): adds little to the focal length", r.tilt_deg));
        }
        if r.outlier_markers > 0 {
            r.flags.push(format!("{} markers off the fit dropped", r.outlier_markers));
        }
    }
    for a in 0..used.len() {
        for b in a + 1..used.len() {
            let (pa, pb) = (&used[a].2, &used[b].2);
            let angle = pa.angle_to(pb).to_degrees();
            let shift = (pa.translation_mm - pb.translation_mm).length() / pa.translation_mm.length().max(1e-9);
            if angle < 3.0 && shift < 0.03 {
                let (na, nb) = (results[used[a].0].name.clone(), results[used[b].0].name.clone());
                warnings.push(format!(
                    "views {na} and {nb} are nearly the same pose ({angle:.1} degrees apart): one adds nothing"
                ));
                results[used[b].0].flags.push(format!("nearly the same pose as {na}"));
            }
        }
    }
    let coverage = coverage_cells(width, height, used.iter().flat_map(|u| u.1.image_px.iter().copied()));
    if coverage < 10 {
        warnings.push(format!(
            "corners cover {coverage} of the image's 16 cells (4x4): distortion toward the edges is extrapolated; \
             add views with the target near the corners"
        ));
    }
    let std_dev = std_devs(&k, opts.model, &used, rms_px, points);
    if std_dev[0] > 0.005 * k.fx || std_dev[1] > 0.005 * k.fy {
        warnings.push(format!(
            "focal length poorly constrained (sigma {:.2} / {:.2} px): add views tilted in other directions",
            std_dev[0], std_dev[1]
        ));
    }
    Ok(IntrinsicsCalibration { intrinsics: k, initial, rms_px, views: results, std_dev, warnings, points, iterations })
}

/// Calibrates from images: detection without a lens model, a first solve, then detection
/// again through that solve's distortion (each marker edge fitted as a straight line in the
/// undistorted plane, not as a straight line across a curved image) and the final solve.
/// Measured on the cube, seed 1 (`calib bench intrinsics --target cube`): the worst
/// undistorted point went from 0.448 px after one pass to 0.023 px after two; large markers
/// near the border of a distorted image have visibly curved edges.
pub fn calibrate_images(
    images: &[(String, image::GrayImage)],
    target: &Target,
    opts: &IntrinsicsOptions,
) -> Result<IntrinsicsCalibration, IntrinsicsError> {
    use crate::markers::{DetectorParams, detect};
    let Some((_, first)) = images.first() else {
        return Err(IntrinsicsError::TooFewViews { usable: 0, needed: MIN_VIEWS, min_markers: opts.min_markers });
    };
    let (w, h) = first.dimensions();
    let dict = target.dictionary.dictionary();
    let views = |k: Option<&Intrinsics>| -> Vec<ViewInput> {
        images
            .iter()
            .map(|(name, g)| ViewInput {
                name: name.clone(),
                correspondences: target.correspondences(&detect(g, &dict, k, &DetectorParams::default())),
            })
            .collect()
    };
    let first_pass = calibrate(w, h, target, &views(None), opts)?;
    if opts.model == DistortionModel::None {
        return Ok(first_pass);
    }
    // A second pass that fails (it should not) leaves the first standing.
    Ok(calibrate(w, h, target, &views(Some(&first_pass.intrinsics)), opts).unwrap_or(first_pass))
}

/// Zhang's closed form (zero skew enforced afterwards): B = K⁻ᵀK⁻¹ from vᵢⱼ constraints of
/// three homographies or more. `None` where the system is singular or gives no valid K.
fn zhang(hs: &[DMat3], width: u32, height: u32) -> Option<Intrinsics> {
    if hs.len() < 3 {
        return None;
    }
    // Pixel coordinates scaled to ~1 so the 6x6 system is well conditioned.
    let s = 1.0 / f64::from(width.max(height));
    let scale = DMat3::from_diagonal(DVec3::new(s, s, 1.0));
    let v = |h: &DMat3, i: usize, j: usize| -> [f64; 6] {
        let (hi, hj) = (h.col(i), h.col(j));
        [
            hi.x * hj.x,
            hi.x * hj.y + hi.y * hj.x,
            hi.y * hj.y,
            hi.z * hj.x + hi.x * hj.z,
            hi.z * hj.y + hi.y * hj.z,
            hi.z * hj.z,
        ]
    };
    let mut rows = Vec::with_capacity(2 * hs.len());
    for h in hs {
        let h = scale * *h;
        let h = h * (1.0 / h.col(0).length().max(1e-300));
        let (v12, v11, v22) = (v(&h, 0, 1), v(&h, 0, 0), v(&h, 1, 1));
        rows.push(v12);
        rows.push(std::array::from_fn::<f64, 6, _>(|k| v11[k] - v22[k]));
    }
    let m = DMatrix::from_fn(rows.len(), 6, |r, c| rows[r][c]);
    let svd = (m.transpose() * &m).svd(false, true);
    let vt = svd.v_t?;
    let sv = &svd.singular_values;
    let (imin, _) = sv.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    // The second-smallest singular value must stand clear of the smallest, or b is not fixed.
    let mut sorted: Vec<f64> = sv.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    if sorted[1] < 1e-9 * sorted[5] {
        return None;
    }
    let b: Vec<f64> = vt.row(imin).iter().copied().collect();
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / den).sqrt();
    let gamma = -b12 * alpha * alpha * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    let (fx, fy, cx, cy) = (alpha / s, beta / s, u0 / s, v0 / s);
    let ok = [fx, fy, cx, cy].iter().all(|x| x.is_finite())
        && fx > 0.0
        && fy > 0.0
        && (0.5..2.0).contains(&(fx / fy))
        && (0.0..f64::from(width)).contains(&cx)
        && (0.0..f64::from(height)).contains(&cy);
    ok.then(|| Intrinsics { fx, fy, cx, cy, ..Intrinsics::from_fov(width, height, 1.0) })
}

/// OpenCV's start: the principal point at the image centre, fx and fy by least squares on
/// the two orthonormality constraints of every homography.
fn centred_focal(hs: &[DMat3], width: u32, height: u32) -> Option<Intrinsics> {
    let (cx, cy) = (0.5 * (f64::from(width) - 1.0), 0.5 * (f64::from(height) - 1.0));
    let shift = DMat3::from_cols(DVec3::X, DVec3::Y, DVec3::new(-cx, -cy, 1.0));
    let (mut ata, mut atb) = (nalgebra::Matrix2::<f64>::zeros(), nalgebra::Vector2::<f64>::zeros());
    for h in hs {
        let h = shift * *h;
        let (h1, h2) = (h.col(0), h.col(1));
        // a = 1/fx², b = 1/fy²: a h1x h2x + b h1y h2y = -h1z h2z; a (h1x² - h2x²) + ... .
        let rows = [
            ([h1.x * h2.x, h1.y * h2.y], -h1.z * h2.z),
            ([h1.x * h1.x - h2.x * h2.x, h1.y * h1.y - h2.y * h2.y], -(h1.z * h1.z - h2.z * h2.z)),
        ];
        for (a, b) in rows {
            let a = nalgebra::Vector2::from(a);
            ata += a * a.transpose();
            atb += a * b;
        }
    }
    let x = ata.try_inverse()? * atb;
    let (fx, fy) = (1.0 / x.x.sqrt(), 1.0 / x.y.sqrt());
    (fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0 && (0.5..2.0).contains(&(fx / fy))).then(|| Intrinsics {
        fx,
        fy,
        cx,
        cy,
        ..Intrinsics::from_fov(width, height, 1.0)
    })
}

/// camera_from_plane from a plane homography (plane mm → pixels) and K, ignoring distortion.
fn pose_from_homography(k: &Intrinsics, h: &DMat3) -> Option<Rigid> {
    let kinv = DMat3::from_cols(
        DVec3::new(1.0 / k.fx, 0.0, 0.0),
        DVec3::new(0.0, 1.0 / k.fy, 0.0),
        DVec3::new(-k.cx / k.fx, -k.cy / k.fy, 1.0),
    );
    let m = kinv * *h;
    let mut lambda = 1.0 / m.col(0).length();
    if !lambda.is_finite() {
        return None;
    }
    if m.col(2).z * lambda < 0.0 {
        lambda = -lambda;
    }
    let (r1, r2) = (m.col(0) * lambda, m.col(1) * lambda);
    let rotation = orthonormalise(&DMat3::from_cols(r1, r2, r1.cross(r2)));
    let pose = Rigid { rotation, translation_mm: m.col(2) * lambda };
    pose.is_finite().then_some(pose)
}

/// Worst corner error of each marker of a view (px).
fn marker_errors(k: &Intrinsics, c: &Correspondences, pose: &Rigid) -> Vec<f64> {
    (0..c.ids.len())
        .map(|m| {
            (0..4)
                .map(|j| {
                    let i = 4 * m + j;
                    pose::project(k, pose.apply(c.object_mm[i])).map_or(f64::INFINITY, |p| (p - c.image_px[i]).length())
                })
                .fold(0.0, f64::max)
        })
        .collect()
}

fn view_sum2(k: &Intrinsics, c: &Correspondences, pose: &Rigid, keep: &[bool]) -> (f64, usize) {
    let mut s = 0.0;
    let mut n = 0;
    for (m, &kept) in keep.iter().enumerate() {
        if !kept {
            continue;
        }
        for j in 0..4 {
            let i = 4 * m + j;
            s += pose::project(k, pose.apply(c.object_mm[i]))
                .map_or(f64::INFINITY, |p| (p - c.image_px[i]).length_squared());
            n += 1;
        }
    }
    (s, n)
}

/// Cells of a 4x4 grid over the image that hold a corner.
fn coverage_cells(width: u32, height: u32, points: impl Iterator<Item = DVec2>) -> usize {
    let mut cells = [false; 16];
    for p in points {
        let cx = ((p.x / f64::from(width)) * 4.0).floor();
        let cy = ((p.y / f64::from(height)) * 4.0).floor();
        if (0.0..4.0).contains(&cx) && (0.0..4.0).contains(&cy) {
            cells[cy as usize * 4 + cx as usize] = true;
        }
    }
    cells.iter().filter(|&&c| c).count()
}

/// The joint problem: [fx, fy, cx, cy, free distortion terms] then six per view (a rotation
/// vector applied on the left of the view's start rotation, and the translation).
struct Joint<'a> {
    base: Intrinsics,
    model: DistortionModel,
    views: Vec<(&'a Correspondences, DMat3, &'a [bool])>,
    /// Residual offset of each view.
    offsets: Vec<usize>,
    total: usize,
}

impl<'a> Joint<'a> {
    fn new(
        base: Intrinsics,
        model: DistortionModel,
        used: &'a [(usize, &'a Correspondences, Rigid, Vec<bool>)],
    ) -> Self {
        let mut offsets = Vec::with_capacity(used.len());
        let mut total = 0;
        for u in used {
            offsets.push(total);
            total += 8 * u.3.iter().filter(|&&k| k).count();
        }
        Joint { base, model, views: used.iter().map(|u| (u.1, u.2.rotation, u.3.as_slice())).collect(), offsets, total }
    }

    fn head(&self) -> usize {
        4 + self.model.free().len()
    }

    fn intrinsics(&self, p: &DVector<f64>) -> Intrinsics {
        let mut k = self.base;
        (k.fx, k.fy, k.cx, k.cy) = (p[0], p[1], p[2], p[3]);
        let mut d = [0.0; 5];
        for (slot, &term) in self.model.free().iter().enumerate() {
            d[term] = p[4 + slot];
        }
        [k.k1, k.k2, k.p1, k.p2, k.k3] = d;
        k
    }

    fn pose(&self, p: &DVector<f64>, v: usize) -> Rigid {
        let o = self.head() + 6 * v;
        Rigid {
            rotation: rotation_from_vector(DVec3::new(p[o], p[o + 1], p[o + 2])) * self.views[v].1,
            translation_mm: DVec3::new(p[o + 3], p[o + 4], p[o + 5]),
        }
    }

    fn start(&self, used: &[(usize, &Correspondences, Rigid, Vec<bool>)], k: &Intrinsics) -> DVector<f64> {
        let mut p = vec![k.fx, k.fy, k.cx, k.cy];
        let d = [k.k1, k.k2, k.p1, k.p2, k.k3];
        p.extend(self.model.free().iter().map(|&t| d[t]));
        for u in used {
            let t = u.2.translation_mm;
            p.extend([0.0, 0.0, 0.0, t.x, t.y, t.z]);
        }
        DVector::from_vec(p)
    }

    fn view_residuals(&self, k: &Intrinsics, pose: &Rigid, v: usize, out: &mut [f64]) -> bool {
        let (c, _, keep) = self.views[v];
        let mut o = 0;
        for (m, &kept) in keep.iter().enumerate() {
            if !kept {
                continue;
            }
            for j in 0..4 {
                let i = 4 * m + j;
                let Some(q) = pose::project(k, pose.apply(c.object_mm[i])) else { return false };
                out[o] = q.x - c.image_px[i].x;
                out[o + 1] = q.y - c.image_px[i].y;
                o += 2;
            }
        }
        true
    }
}

impl Problem for Joint<'_> {
    fn residual_count(&self) -> usize {
        self.total
    }

    fn residuals(&self, p: &DVector<f64>, out: &mut DVector<f64>) -> bool {
        let k = self.intrinsics(p);
        let out = out.as_mut_slice();
        for v in 0..self.views.len() {
            let end = self.offsets.get(v + 1).copied().unwrap_or(self.total);
            if !self.view_residuals(&k, &self.pose(p, v), v, &mut out[self.offsets[v]..end]) {
                return false;
            }
        }
        true
    }

    /// Each view's pose touches only its own rows: 12 evaluations of one view per view,
    /// instead of of all of them.
    fn jacobian(&self, params: &DVector<f64>, jac: &mut DMatrix<f64>) -> bool {
        jac.fill(0.0);
        let mut p = params.clone();
        let (mut hi, mut lo) = (DVector::zeros(self.total), DVector::zeros(self.total));
        for j in 0..self.head() {
            let h = 1e-6 * params[j].abs().max(1e-2);
            p[j] = params[j] + h;
            let a = self.residuals(&p, &mut hi);
            p[j] = params[j] - h;
            let b = self.residuals(&p, &mut lo);
            p[j] = params[j];
            if !(a && b) {
                return false;
            }
            jac.set_column(j, &((&hi - &lo) / (2.0 * h)));
        }
        let k = self.intrinsics(params);
        for v in 0..self.views.len() {
            let (start, end) = (self.offsets[v], self.offsets.get(v + 1).copied().unwrap_or(self.total));
            let rows = end - start;
            let (mut hi, mut lo) = (vec![0.0; rows], vec![0.0; rows]);
            for q in 0..6 {
                let j = self.head() + 6 * v + q;
                let h = 1e-6 * params[j].abs().max(1e-2);
                p[j] = params[j] + h;
                let a = self.view_residuals(&k, &self.pose(&p, v), v, &mut hi);
                p[j] = params[j] - h;
                let b = self.view_residuals(&k, &self.pose(&p, v), v, &mut lo);
                p[j] = params[j];
                if !(a && b) {
                    return false;
                }
                for r in 0..rows {
                    jac[(start + r, j)] = (hi[r] - lo[r]) / (2.0 * h);
                }
            }
        }
        true
    }
}

type Solved = ((Intrinsics, Vec<Rigid>), usize);

fn solve_all(
    k: &Intrinsics,
    model: DistortionModel,
    used: &[(usize, &Correspondences, Rigid, Vec<bool>)],
) -> Option<Solved> {
    let problem = Joint::new(*k, model, used);
    let mut p = problem.start(used, k);
    let report = lm::solve(&problem, &mut p, &LmOptions { max_iterations: 200, ..LmOptions::default() })?;
    let k = problem.intrinsics(&p);
    let poses = (0..used.len())
        .map(|v| {
            let mut pose = problem.pose(&p, v);
            pose.rotation = orthonormalise(&pose.rotation);
            pose
        })
        .collect();
    Some(((k, poses), report.iterations))
}

/// Standard deviations of the intrinsics from (JᵀJ)⁻¹ σ², σ² the residual variance.
fn std_devs(
    k: &Intrinsics,
    model: DistortionModel,
    used: &[(usize, &Correspondences, Rigid, Vec<bool>)],
    rms_px: f64,
    points: usize,
) -> [f64; 9] {
    let problem = Joint::new(*k, model, used);
    let p = problem.start(used, k);
    let n = p.len();
    let m = problem.residual_count();
    let mut jac = DMatrix::zeros(m, n);
    let mut out = [0.0; 9];
    if !problem.jacobian(&p, &mut jac) || m <= n {
        return out;
    }
    let sigma2 = rms_px * rms_px * (2 * points) as f64 / (m - n) as f64;
    let Some(cov) = (jac.transpose() * &jac).try_inverse() else { return [f64::INFINITY; 9] };
    for i in 0..4 {
        out[i] = (cov[(i, i)] * sigma2).max(0.0).sqrt();
    }
    for (slot, &term) in model.free().iter().enumerate() {
        out[4 + term] = (cov[(4 + slot, 4 + slot)] * sigma2).max(0.0).sqrt();
    }
    out
}

/// How far the rays of `estimated` are from those of `truth` over the image, in the true
/// camera's ideal pixels: (mean, max) over a 33x19 grid. The figure the issue's "undistorted
/// points within 0.3 px of the truth" asks for: it counts focal, centre and distortion errors
/// together, as a 3-D reconstruction feels them.
pub fn ray_error_px(estimated: &Intrinsics, truth: &Intrinsics) -> (f64, f64) {
    let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0);
    for gy in 0..19 {
        for gx in 0..33 {
            let px = DVec2::new(
                gx as f64 / 32.0 * (f64::from(truth.width) - 1.0),
                gy as f64 / 18.0 * (f64::from(truth.height) - 1.0),
            );
            let (a, b) = (estimated.pixel_to_normalised(px), truth.pixel_to_normalised(px));
            let e = ((a - b) * DVec2::new(truth.fx, truth.fy)).length();
            sum += e;
            max = max.max(e);
            n += 1;
        }
    }
    (sum / n as f64, max)
}

/// How far each model's undistorted pixels (`K · undistort(p)`, each through its own K) are
/// apart over the image: (mean, max) over a 33x19 grid. The issue's "undistorted points within
/// 0.3 px of the truth": the distortion's recovery, with the focal and centre errors that
/// `ray_error_px` also counts cancelled to first order.
pub fn undistortion_error_px(estimated: &Intrinsics, truth: &Intrinsics) -> (f64, f64) {
    let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0);
    let ideal = |k: &Intrinsics, n: DVec2| DVec2::new(k.fx * n.x + k.cx, k.fy * n.y + k.cy);
    for gy in 0..19 {
        for gx in 0..33 {
            let px = DVec2::new(
                gx as f64 / 32.0 * (f64::from(truth.width) - 1.0),
                gy as f64 / 18.0 * (f64::from(truth.height) - 1.0),
            );
            let a = ideal(estimated, estimated.pixel_to_normalised(px));
            let b = ideal(truth, truth.pixel_to_normalised(px));
            let e = (a - b).length();
            sum += e;
            max = max.max(e);
            n += 1;
        }
    }
    (sum / n as f64, max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::target::Board;
    use crate::rng::Rng;

    /// Exact projections of a board from varied poses through a distorted camera, with
    /// corner noise: the solve must find the camera.
    #[test]
    fn recovers_a_distorted_camera_from_exact_board_views() {
        let mut truth = Intrinsics::from_fov(1280, 720, 1.24);
        (truth.fy, truth.cx, truth.cy, truth.k1, truth.k2) = (truth.fx * 1.003, 645.2, 352.7, -0.11, 0.03);
        let board = Board::grid(crate::aruco::DictionaryName::Dict4x4_50, 6, 4, 40.0, 10.0);
        let target = Target::from_board(&board);
        let mut rng = Rng::new(7);
        let mut views = Vec::new();
        for v in 0..12 {
            let tilt = DVec3::new(rng.range(-0.6, 0.6), rng.range(-0.6, 0.6), rng.range(-0.3, 0.3));
            let rotation = rotation_from_vector(tilt);
            let centre = board.size_mm().extend(0.0) * 0.5;
            let z = rng.range(450.0, 650.0);
            let t = DVec3::new(rng.range(-150.0, 150.0), rng.range(-80.0, 80.0), z) - rotation * centre;
            let pose = Rigid { rotation, translation_mm: t };
            let mut c = Correspondences::default();
            for &(id, plane, corners) in &target.markers {
                let px: Vec<DVec2> = corners.iter().filter_map(|&x| pose::project(&truth, pose.apply(x))).collect();
                if px.len() < 4 || px.iter().any(|p| p.x < 0.0 || p.y < 0.0 || p.x > 1279.0 || p.y > 719.0) {
                    continue;
                }
                c.ids.push(id);
                for (x, p) in corners.iter().zip(px) {
                    c.object_mm.push(*x);
                    c.image_px.push(p + DVec2::new(rng.normal(), rng.normal()) * 0.05);
                    c.plane.push(plane);
                }
            }
            views.push(ViewInput { name: format!("v{v}"), correspondences: c });
        }
        let cal = calibrate(1280, 720, &target, &views, &IntrinsicsOptions::default()).unwrap();
        let k = cal.intrinsics;
        assert!((k.fx / truth.fx - 1.0).abs() < 0.001 && (k.fy / truth.fy - 1.0).abs() < 0.001, "{k:?}");
        assert!((k.cx - truth.cx).abs() < 0.5 && (k.cy - truth.cy).abs() < 0.5, "{k:?}");
        let (mean, max) = ray_error_px(&k, &truth);
        assert!(mean < 0.15 && max < 0.5, "ray error {mean} / {max}");
        assert!(cal.rms_px < 0.1 && cal.rms_px > 0.03, "{}", cal.rms_px);
        assert!(cal.std_dev[0] > 0.0 && cal.std_dev[0] < 1.0, "{:?}", cal.std_dev);
        // The same views all face-on: refused, not a made-up focal length.
        let flat: Vec<ViewInput> = (0..5)
            .map(|v| {
                let pose = Rigid {
                    rotation: DMat3::IDENTITY,
                    translation_mm: DVec3::new(-140.0 + 10.0 * v as f64, -90.0, 500.0),
                };
                let mut c = Correspondences::default();
                for &(id, plane, corners) in &target.markers {
                    c.ids.push(id);
                    for x in corners {
                        c.object_mm.push(x);
                        c.image_px.push(pose::project(&truth, pose.apply(x)).unwrap_or(DVec2::ZERO));
                        c.plane.push(plane);
                    }
                }
                ViewInput { name: format!("flat{v}"), correspondences: c }
            })
            .collect();
        let err = calibrate(1280, 720, &target, &flat, &IntrinsicsOptions::default()).unwrap_err();
        assert!(matches!(err, IntrinsicsError::Degenerate(_)), "{err}");
        let err = calibrate(1280, 720, &target, &views[..2], &IntrinsicsOptions::default()).unwrap_err();
        assert!(matches!(err, IntrinsicsError::TooFewViews { usable: 2, .. }), "{err}");
    }
}
