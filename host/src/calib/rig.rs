//! A capture rig from a session of cube views: camera_from_cube for every camera and frame,
//! the fixed cameras' extrinsics (a robust average of the per-frame relative poses, refined
//! over all frames), the moving camera per frame, and a bundle adjustment of the fixed
//! cameras and all cube poses together (sparse: a Schur complement on the cameras).

use glam::{DMat3, DVec3};
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};

use super::cube::{CubeParams, CubePose, cube_pose};
use super::pose::{self, Rigid, orthonormalise, rotation_from_vector};
use super::target::{Correspondences, Target};
use crate::aruco::ArucoCube;
use crate::camera::Intrinsics;
use crate::markers::Detection;

/// A camera of the rig.
#[derive(Debug, Clone)]
pub struct RigCamera {
    pub name: String,
    pub intrinsics: Intrinsics,
    /// Fixed in the world for the session (the external cameras); false for the head-worn one.
    pub fixed: bool,
}

/// One frame's detections, one list per camera (in `RigCamera` order; `None` where that
/// camera has no image of the frame).
#[derive(Debug, Clone)]
pub struct RigFrameInput {
    pub index: usize,
    pub detections: Vec<Option<Vec<Detection>>>,
}

#[derive(Debug, Clone, Copy)]
pub struct RigOptions {
    pub bundle_adjust: bool,
    /// A per-frame relative pose joins the average within this angle and distance of the
    /// consensus.
    pub consensus_deg: f64,
    pub consensus_mm: f64,
}

impl Default for RigOptions {
    fn default() -> Self {
        RigOptions { bundle_adjust: true, consensus_deg: 1.0, consensus_mm: 10.0 }
    }
}

/// One camera's view of one frame.
#[derive(Debug, Clone)]
pub struct RigView {
    pub cube: Result<CubePose, String>,
    /// The cube's inlier corners (for the joint refinements).
    pub correspondences: Correspondences,
    /// camera_from_reference in this frame: fixed cameras' solved extrinsics, the moving
    /// camera's through the frame's cube pose.
    pub camera_from_reference: Option<Rigid>,
}

#[derive(Debug, Clone)]
pub struct RigFrame {
    pub index: usize,
    pub views: Vec<Option<RigView>>,
    /// The cube in the reference camera's frame (bundle-adjusted when enabled).
    pub reference_from_cube: Option<Rigid>,
}

/// Figures of the fixed-camera solve before and after bundle adjustment.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct BundleReport {
    pub enabled: bool,
    pub observations: usize,
    pub rms_before_px: f64,
    pub rms_after_px: f64,
    pub iterations: usize,
}

#[derive(Debug, Clone)]
pub struct RigSolution {
    pub reference: usize,
    /// camera_from_reference of each fixed camera, before bundle adjustment: the chordal mean
    /// of the per-frame relative poses that agree (the paper's per-frame solve, fused).
    pub fixed_joint: Vec<Option<Rigid>>,
    /// The same after bundle adjustment (equal to `fixed_joint` when it is off).
    pub fixed: Vec<Option<Rigid>>,
    /// Per fixed camera: frames used in its average.
    pub consensus_frames: Vec<usize>,
    pub frames: Vec<RigFrame>,
    pub bundle: BundleReport,
    pub warnings: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    #[error("the reference camera `{0}` is not a fixed camera of the session")]
    BadReference(String),
    #[error("camera `{0}` never sees the cube together with the reference camera `{1}`: its extrinsics are unknown")]
    Unlinked(String, String),
    #[error("the reference camera `{0}` never sees the cube")]
    ReferenceBlind(String),
}

fn inlier_correspondences(target: &Target, detections: &[Detection], pose: &CubePose) -> Correspondences {
    let inliers: Vec<Detection> = detections.iter().filter(|d| pose.inlier_ids.contains(&d.id)).cloned().collect();
    target.correspondences(&inliers)
}

/// Chordal mean of rotations and mean of translations.
fn mean_rigid(poses: &[Rigid]) -> Rigid {
    let n = poses.len().max(1) as f64;
    let mut m = DMat3::ZERO;
    let mut t = DVec3::ZERO;
    for p in poses {
        m += p.rotation;
        t += p.translation_mm;
    }
    Rigid { rotation: orthonormalise(&(m * (1.0 / n))), translation_mm: t / n }
}

/// Solves the rig; `reference` indexes a fixed camera in `cameras`.
pub fn solve_rig(
    cameras: &[RigCamera],
    reference: usize,
    cube: &ArucoCube,
    frames: &[RigFrameInput],
    opts: &RigOptions,
) -> Result<RigSolution, RigError> {
    let ref_name = cameras.get(reference).map_or_else(|| reference.to_string(), |c| c.name.clone());
    if !cameras.get(reference).is_some_and(|c| c.fixed) {
        return Err(RigError::BadReference(ref_name));
    }
    let target = Target::from_cube(cube);
    let mut warnings = Vec::new();
    // 1. Every view on its own.
    let mut out_frames: Vec<RigFrame> = frames
        .iter()
        .map(|f| RigFrame {
            index: f.index,
            views: cameras
                .iter()
                .enumerate()
                .map(|(c, cam)| {
                    let dets = f.detections.get(c)?.as_ref()?;
                    let pose = cube_pose(&cam.intrinsics, cube, dets, &CubeParams::default());
                    let correspondences =
                        pose.as_ref().map(|p| inlier_correspondences(&target, dets, p)).unwrap_or_default();
                    Some(RigView {
                        cube: pose.map_err(|e| e.to_string()),
                        correspondences,
                        camera_from_reference: None,
                    })
                })
                .collect(),
            reference_from_cube: None,
        })
        .collect();
    let pose_of = |f: &RigFrame, c: usize| -> Option<Rigid> {
        f.views.get(c)?.as_ref()?.cube.as_ref().ok().map(|p| p.camera_from_cube)
    };
    if !out_frames.iter().any(|f| pose_of(f, reference).is_some()) {
        return Err(RigError::ReferenceBlind(ref_name));
    }
    // 2. Fixed cameras: consensus of the per-frame relative poses over all frames.
    let mut fixed_joint: Vec<Option<Rigid>> = vec![None; cameras.len()];
    let mut consensus_frames = vec![0; cameras.len()];
    fixed_joint[reference] = Some(Rigid::IDENTITY);
    for (c, cam) in cameras.iter().enumerate() {
        if !cam.fixed || c == reference {
            continue;
        }
        let rel: Vec<(usize, Rigid)> = out_frames
            .iter()
            .enumerate()
            .filter_map(|(i, f)| Some((i, pose_of(f, c)?.compose(&pose_of(f, reference)?.inverse()))))
            .collect();
        if rel.is_empty() {
            return Err(RigError::Unlinked(cam.name.clone(), ref_name));
        }
        let close = |a: &Rigid, b: &Rigid| {
            a.angle_to(b).to_degrees() <= opts.consensus_deg
                && (a.translation_mm - b.translation_mm).length() <= opts.consensus_mm
        };
        // The frame whose estimate most others agree with seeds the average.
        let seed = rel
            .iter()
            .max_by_key(|(_, a)| rel.iter().filter(|(_, b)| close(a, b)).count())
            .map(|x| x.1)
            .unwrap_or(Rigid::IDENTITY);
        let members: Vec<&(usize, Rigid)> = rel.iter().filter(|(_, r)| close(&seed, r)).collect();
        consensus_frames[c] = members.len();
        if members.len() * 2 < rel.len() {
            warnings.push(format!(
                "camera `{}`: only {} of {} frames agree on its pose relative to `{ref_name}`",
                cam.name,
                members.len(),
                rel.len()
            ));
        }
        // The chordal mean of the agreeing frames. Refining it on this camera's corners with the
        // reference's cube poses held was tried and is worse (`calib bench rig --frames 50`:
        // 1.014 mm 0.117 degrees on seed 1, 0.447 mm 0.070 on seed 2, against 0.249 mm 0.027
        // and 0.194 mm 0.038 for the mean): it hands the reference's per-frame rotation errors
        // to this camera over the lever arm, where the mean averages both cameras' errors.
        fixed_joint[c] = Some(mean_rigid(&members.iter().map(|m| m.1).collect::<Vec<_>>()));
    }
    // 3. Bundle adjustment: fixed cameras and every frame's cube pose together.
    let mut fixed = fixed_joint.clone();
    let mut reference_from_cube: Vec<Option<Rigid>> = out_frames
        .iter()
        .map(|f| {
            pose_of(f, reference).or_else(|| {
                // Seen by another fixed camera only: through its extrinsics.
                cameras.iter().enumerate().find_map(|(c, cam)| {
                    (cam.fixed && c != reference)
                        .then(|| Some(fixed_joint[c]?.inverse().compose(&pose_of(f, c)?)))
                        .flatten()
                })
            })
        })
        .collect();
    let mut bundle = BundleReport { enabled: opts.bundle_adjust, ..BundleReport::default() };
    {
        let mut ba = Bundle::new(cameras, reference, &fixed, &out_frames, &reference_from_cube);
        bundle.observations = ba.points();
        bundle.rms_before_px = ba.rms();
        if opts.bundle_adjust {
            bundle.iterations = ba.solve(50);
            for (c, slot) in ba.cams.iter().enumerate() {
                if let Some(pose) = slot {
                    fixed[c] = Some(*pose);
                }
            }
            for (f, pose) in ba.frames.iter().enumerate() {
                if pose.is_some() {
                    reference_from_cube[f] = *pose;
                }
            }
        }
        bundle.rms_after_px = ba.rms();
    }
    // 4. Per-frame camera_from_reference: fixed cameras' solution, moving cameras through
    // the frame's cube.
    for (f, frame) in out_frames.iter_mut().enumerate() {
        frame.reference_from_cube = reference_from_cube[f].filter(Rigid::is_finite);
        for (c, cam) in cameras.iter().enumerate() {
            let own = frame.views[c].as_ref().and_then(|v| v.cube.as_ref().ok().map(|p| p.camera_from_cube));
            let value = if cam.fixed {
                fixed[c]
            } else {
                match (own, frame.reference_from_cube) {
                    (Some(cam_from_cube), Some(ref_from_cube)) => Some(cam_from_cube.compose(&ref_from_cube.inverse())),
                    _ => None,
                }
            };
            if let Some(v) = frame.views[c].as_mut() {
                v.camera_from_reference = value.filter(Rigid::is_finite);
            }
        }
    }
    for (c, cam) in cameras.iter().enumerate() {
        if cam.fixed && c != reference && fixed[c].is_none() {
            warnings.push(format!("camera `{}`: no extrinsics", cam.name));
        }
    }
    Ok(RigSolution { reference, fixed_joint, fixed, consensus_frames, frames: out_frames, bundle, warnings })
}

/// The bundle: fixed cameras other than the reference (camera_from_reference) and every
/// frame's reference_from_cube, on all fixed cameras' inlier corners.
struct Bundle<'a> {
    ks: Vec<Intrinsics>,
    reference: usize,
    cams: Vec<Option<Rigid>>,
    frames: Vec<Option<Rigid>>,
    /// (frame, camera, corners).
    obs: Vec<(usize, usize, &'a Correspondences)>,
}

fn perturb(pose: &Rigid, d: &[f64]) -> Rigid {
    Rigid {
        rotation: orthonormalise(&(rotation_from_vector(DVec3::new(d[0], d[1], d[2])) * pose.rotation)),
        translation_mm: pose.translation_mm + DVec3::new(d[3], d[4], d[5]),
    }
}

impl<'a> Bundle<'a> {
    fn new(
        cameras: &[RigCamera],
        reference: usize,
        fixed: &[Option<Rigid>],
        frames: &'a [RigFrame],
        reference_from_cube: &[Option<Rigid>],
    ) -> Self {
        let mut obs = Vec::new();
        for (f, frame) in frames.iter().enumerate() {
            if reference_from_cube[f].is_none() {
                continue;
            }
            for (c, cam) in cameras.iter().enumerate() {
                if !cam.fixed || fixed[c].is_none() {
                    continue;
                }
                if let Some(v) = frame.views[c].as_ref().filter(|v| v.cube.is_ok() && !v.correspondences.ids.is_empty())
                {
                    obs.push((f, c, &v.correspondences));
                }
            }
        }
        let mut cams = vec![None; cameras.len()];
        for (c, cam) in cameras.iter().enumerate() {
            if cam.fixed && c != reference {
                cams[c] = fixed[c];
            }
        }
        Bundle {
            ks: cameras.iter().map(|c| c.intrinsics).collect(),
            reference,
            cams,
            frames: reference_from_cube.to_vec(),
            obs,
        }
    }

    fn points(&self) -> usize {
        self.obs.iter().map(|o| o.2.object_mm.len()).sum()
    }

    fn cam_pose(&self, c: usize) -> Rigid {
        if c == self.reference { Rigid::IDENTITY } else { self.cams[c].unwrap_or(Rigid::IDENTITY) }
    }

    /// Residuals of one observation at the given poses; false behind the camera.
    fn residuals(&self, k: &Intrinsics, cam: &Rigid, frame: &Rigid, c: &Correspondences, out: &mut Vec<f64>) -> bool {
        out.clear();
        let cam_from_cube = cam.compose(frame);
        for (x, u) in c.object_mm.iter().zip(&c.image_px) {
            let Some(q) = pose::project(k, cam_from_cube.apply(*x)) else { return false };
            out.push(q.x - u.x);
            out.push(q.y - u.y);
        }
        true
    }

    fn cost(&self, cams: &[Option<Rigid>], frames: &[Option<Rigid>]) -> f64 {
        let mut r = Vec::new();
        let mut sum = 0.0;
        for &(f, c, corr) in &self.obs {
            let cam = if c == self.reference { Rigid::IDENTITY } else { cams[c].unwrap_or(Rigid::IDENTITY) };
            let Some(frame) = frames[f] else { continue };
            if !self.residuals(&self.ks[c], &cam, &frame, corr, &mut r) {
                return f64::INFINITY;
            }
            sum += r.iter().map(|v| v * v).sum::<f64>();
        }
        sum
    }

    fn rms(&self) -> f64 {
        (self.cost(&self.cams, &self.frames) / self.points().max(1) as f64).sqrt()
    }

    /// Levenberg–Marquardt on the block-arrow normal equations: 6x6 blocks per frame are
    /// eliminated (Schur complement), the small camera system is solved densely.
    fn solve(&mut self, max_iterations: usize) -> usize {
        let cam_slots: Vec<usize> = (0..self.cams.len()).filter(|&c| self.cams[c].is_some()).collect();
        let nc = cam_slots.len();
        let slot_of = |c: usize| cam_slots.iter().position(|&s| s == c);
        let mut cost = self.cost(&self.cams, &self.frames);
        let mut lambda = 1e-3;
        let mut iterations = 0;
        let h = 1e-6;
        let mut r0 = Vec::new();
        let (mut rp, mut rm) = (Vec::new(), Vec::new());
        while iterations < max_iterations && cost.is_finite() {
            iterations += 1;
            let nf = self.frames.len();
            let mut u = DMatrix::<f64>::zeros(6 * nc, 6 * nc);
            let mut gc = DVector::<f64>::zeros(6 * nc);
            let mut v = vec![Matrix6::<f64>::zeros(); nf];
            let mut gf = vec![Vector6::<f64>::zeros(); nf];
            // W blocks per (camera slot, frame).
            let mut w: Vec<Vec<Option<Matrix6<f64>>>> = vec![vec![None; nf]; nc];
            for &(f, c, corr) in &self.obs {
                let Some(frame) = self.frames[f] else { continue };
                let cam = self.cam_pose(c);
                let k = self.ks[c];
                if !self.residuals(&k, &cam, &frame, corr, &mut r0) {
                    continue;
                }
                let m = r0.len();
                let mut jf = DMatrix::<f64>::zeros(m, 6);
                let mut jc = DMatrix::<f64>::zeros(m, 6);
                for q in 0..6 {
                    let mut d = [0.0; 6];
                    d[q] = h;
                    let ok_p = self.residuals(&k, &cam, &perturb(&frame, &d), corr, &mut rp);
                    d[q] = -h;
                    let ok_m = self.residuals(&k, &cam, &perturb(&frame, &d), corr, &mut rm);
                    if ok_p && ok_m {
                        for i in 0..m {
                            jf[(i, q)] = (rp[i] - rm[i]) / (2.0 * h);
                        }
                    }
                }
                let slot = slot_of(c);
                if slot.is_some() {
                    for q in 0..6 {
                        let mut d = [0.0; 6];
                        d[q] = h;
                        let ok_p = self.residuals(&k, &perturb(&cam, &d), &frame, corr, &mut rp);
                        d[q] = -h;
                        let ok_m = self.residuals(&k, &perturb(&cam, &d), &frame, corr, &mut rm);
                        if ok_p && ok_m {
                            for i in 0..m {
                                jc[(i, q)] = (rp[i] - rm[i]) / (2.0 * h);
                            }
                        }
                    }
                }
                let r = DVector::from_column_slice(&r0);
                let jft = jf.transpose();
                v[f] += Matrix6::from_iterator((&jft * &jf).iter().copied());
                gf[f] += Vector6::from_iterator((&jft * &r).iter().copied());
                if let Some(s) = slot {
                    let jct = jc.transpose();
                    let ucc = &jct * &jc;
                    let mut block = u.view_mut((6 * s, 6 * s), (6, 6));
                    block += &ucc;
                    let mut g = gc.rows_mut(6 * s, 6);
                    g += &jct * &r;
                    let wcf = Matrix6::from_iterator((&jct * &jf).iter().copied());
                    w[s][f] = Some(w[s][f].unwrap_or_else(Matrix6::zeros) + wcf);
                }
            }
            let mut improved = false;
            for _ in 0..10 {
                // Damped frame blocks and their inverses.
                let vinv: Vec<Option<Matrix6<f64>>> = v
                    .iter()
                    .map(|b| {
                        let mut d = *b;
                        for i in 0..6 {
                            d[(i, i)] += lambda * b[(i, i)].max(1e-9);
                        }
                        d.try_inverse()
                    })
                    .collect();
                let mut s = u.clone();
                for i in 0..6 * nc {
                    s[(i, i)] += lambda * u[(i, i)].max(1e-9);
                }
                let mut rhs = -gc.clone();
                for f in 0..nf {
                    let Some(vi) = vinv[f] else { continue };
                    for a in 0..nc {
                        let Some(wa) = w[a][f] else { continue };
                        let wv = wa * vi;
                        let mut ra = rhs.rows_mut(6 * a, 6);
                        ra += wv * gf[f];
                        for (b, wrow) in w.iter().enumerate() {
                            let Some(wb) = wrow[f] else { continue };
                            let mut sb = s.view_mut((6 * a, 6 * b), (6, 6));
                            sb -= wv * wb.transpose();
                        }
                    }
                }
                let dc = if nc == 0 { Some(DVector::zeros(0)) } else { s.clone().cholesky().map(|ch| ch.solve(&rhs)) };
                let Some(dc) = dc else {
                    lambda *= 10.0;
                    continue;
                };
                let mut new_cams = self.cams.clone();
                for (a, &c) in cam_slots.iter().enumerate() {
                    if let Some(p) = self.cams[c] {
                        let d: Vec<f64> = dc.rows(6 * a, 6).iter().copied().collect();
                        new_cams[c] = Some(perturb(&p, &d));
                    }
                }
                let mut new_frames = self.frames.clone();
                for f in 0..nf {
                    let (Some(vi), Some(p)) = (vinv[f], self.frames[f]) else { continue };
                    let mut b = -gf[f];
                    for (a, wrow) in w.iter().enumerate() {
                        if let Some(wa) = wrow[f] {
                            b -= wa.transpose() * Vector6::from_iterator(dc.rows(6 * a, 6).iter().copied());
                        }
                    }
                    let df = vi * b;
                    new_frames[f] = Some(perturb(&p, df.as_slice()));
                }
                let c = self.cost(&new_cams, &new_frames);
                if c < cost {
                    let gain = (cost - c) / cost.max(1e-300);
                    self.cams = new_cams;
                    self.frames = new_frames;
                    cost = c;
                    lambda = (lambda * 0.3).max(1e-12);
                    improved = gain > 1e-12;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        iterations
    }
}

/// `rig.json`: what `calib rig` writes and annotation reads (docs/calibration.md).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFile {
    pub format: String,
    pub version: u32,
    /// The cube file the session was solved with.
    pub cube: String,
    /// The camera whose frame is the rig's frame.
    pub reference: String,
    pub cameras: std::collections::BTreeMap<String, RigFileCamera>,
    pub frames: Vec<RigFileFrame>,
    pub bundle_adjustment: BundleReport,
    pub warnings: Vec<String>,
}

pub const RIG_FORMAT: &str = "egograsp-rig";

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFileCamera {
    pub fixed: bool,
    pub intrinsics: crate::calib::IntrinsicsFile,
    /// Fixed cameras: camera_from_reference for the whole session (bundle-adjusted when on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_from_reference: Option<RigidRecord>,
    /// The same before bundle adjustment (the consensus of the per-frame relative poses).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_from_reference_joint: Option<RigidRecord>,
    /// Frames in which this camera found the cube.
    pub frames_with_cube: usize,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFileFrame {
    pub index: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_from_cube: Option<RigidRecord>,
    pub views: std::collections::BTreeMap<String, RigFileView>,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFileView {
    /// This view's own solve; absent with `reason` where it found no cube pose.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_from_cube: Option<RigidRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reproj_px: Option<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub inlier_ids: Vec<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The camera in this frame relative to the reference; absent where unknown (a moving
    /// camera in a frame where it or the fixed cameras missed the cube).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_from_reference: Option<RigidRecord>,
}

use crate::dataset::egosiam::RigidRecord;

fn record(r: &Rigid) -> Option<RigidRecord> {
    r.is_finite().then(|| RigidRecord { rotation: r.rotation_rows(), translation_mm: r.translation_mm.to_array() })
}

/// The rigid transform of a record (rows of the rotation).
pub fn from_record(r: &RigidRecord) -> Rigid {
    Rigid {
        rotation: DMat3::from_cols_array_2d(&r.rotation).transpose(),
        translation_mm: DVec3::from_array(r.translation_mm),
    }
}

impl RigSolution {
    /// The file for `cameras`, solved with the cube file `cube_path`.
    pub fn to_file(&self, cameras: &[RigCamera], cube_path: &str) -> RigFile {
        let mut cams = std::collections::BTreeMap::new();
        for (c, cam) in cameras.iter().enumerate() {
            cams.insert(
                cam.name.clone(),
                RigFileCamera {
                    fixed: cam.fixed,
                    intrinsics: crate::calib::IntrinsicsFile::from_intrinsics(&cam.intrinsics),
                    camera_from_reference: self.fixed[c].as_ref().and_then(record),
                    camera_from_reference_joint: self.fixed_joint[c].as_ref().and_then(record),
                    frames_with_cube: self
                        .frames
                        .iter()
                        .filter(|f| f.views[c].as_ref().is_some_and(|v| v.cube.is_ok()))
                        .count(),
                },
            );
        }
        let frames = self
            .frames
            .iter()
            .map(|f| RigFileFrame {
                index: f.index,
                reference_from_cube: f.reference_from_cube.as_ref().and_then(record),
                views: cameras
                    .iter()
                    .enumerate()
                    .filter_map(|(c, cam)| {
                        let v = f.views[c].as_ref()?;
                        let (pose, reason) = match &v.cube {
                            Ok(p) => (Some(p), None),
                            Err(e) => (None, Some(e.clone())),
                        };
                        Some((
                            cam.name.clone(),
                            RigFileView {
                                camera_from_cube: pose.and_then(|p| record(&p.camera_from_cube)),
                                reproj_px: pose.map(|p| p.reproj_px).filter(|e| e.is_finite()),
                                inlier_ids: pose.map(|p| p.inlier_ids.clone()).unwrap_or_default(),
                                reason,
                                camera_from_reference: v.camera_from_reference.as_ref().and_then(record),
                            },
                        ))
                    })
                    .collect(),
            })
            .collect();
        RigFile {
            format: RIG_FORMAT.into(),
            version: 1,
            cube: cube_path.into(),
            reference: cameras[self.reference].name.clone(),
            cameras: cams,
            frames,
            bundle_adjustment: self.bundle.clone(),
            warnings: self.warnings.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aruco::DictionaryName;
    use crate::rng::Rng;
    use glam::DVec2;

    /// Exact detections (plus 0.1 px noise) of a cube seen by two fixed cameras and a moving
    /// one: the solve recovers the fixed camera's extrinsics, and bundle adjustment does not
    /// make them worse.
    #[test]
    fn recovers_fixed_extrinsics_from_noisy_exact_views() {
        let cube = ArucoCube::new(DictionaryName::Dict6x6_250, 60.0);
        let k = Intrinsics::from_fov(1280, 720, 1.0);
        let look = |eye: DVec3, at: DVec3| -> Rigid {
            let z = (at - eye).normalize();
            let x = DVec3::Y.cross(z).normalize() * -1.0;
            let y = z.cross(x);
            let rotation = DMat3::from_cols(x, y, z).transpose();
            Rigid { rotation, translation_mm: -(rotation * eye) }
        };
        let left = look(DVec3::new(-400.0, -150.0, -500.0), DVec3::ZERO);
        let right = look(DVec3::new(400.0, -200.0, -450.0), DVec3::ZERO);
        let mut rng = Rng::new(3);
        let cams = vec![
            RigCamera { name: "left".into(), intrinsics: k, fixed: true },
            RigCamera { name: "right".into(), intrinsics: k, fixed: true },
            RigCamera { name: "ego".into(), intrinsics: k, fixed: false },
        ];
        let mut frames = Vec::new();
        let mut ego_truth = Vec::new();
        for index in 0..12 {
            let world_from_cube = Rigid {
                rotation: rotation_from_vector(DVec3::new(
                    rng.range(-1.5, 1.5),
                    rng.range(-1.5, 1.5),
                    rng.range(-1.5, 1.5),
                )),
                translation_mm: DVec3::new(rng.range(-60.0, 30.0), rng.range(-60.0, 30.0), rng.range(-60.0, 30.0)),
            };
            let ego = look(DVec3::new(rng.range(-50.0, 50.0), -300.0, -250.0), DVec3::ZERO);
            ego_truth.push(ego);
            let detections = [left, right, ego]
                .iter()
                .map(|cam_from_world| {
                    let cam_from_cube = cam_from_world.compose(&world_from_cube);
                    let mut dets = Vec::new();
                    for m in &cube.markers {
                        let normal = cam_from_cube.rotation * DVec3::from_array(m.face.normal());
                        let centre = cam_from_cube.apply(super::super::cube::cube_from_marker(m).translation_mm);
                        if normal.dot(centre.normalize()) > -0.3 {
                            continue;
                        }
                        let corners: Vec<DVec2> = m
                            .corners_mm
                            .iter()
                            .filter_map(|c| pose::project(&k, cam_from_cube.apply(DVec3::from_array(*c))))
                            .map(|p| p + DVec2::new(rng.normal(), rng.normal()) * 0.1)
                            .collect();
                        if let Ok(corners_px) = corners.try_into() {
                            dets.push(Detection { id: m.id, corners_px, hamming: 0 });
                        }
                    }
                    Some(dets)
                })
                .collect();
            frames.push(RigFrameInput { index, detections });
        }
        let truth = right.compose(&left.inverse());
        for bundle_adjust in [false, true] {
            let sol = solve_rig(&cams, 0, &cube, &frames, &RigOptions { bundle_adjust, ..Default::default() }).unwrap();
            let got = sol.fixed[1].unwrap();
            let dt = (got.translation_mm - truth.translation_mm).length();
            let dr = got.angle_to(&truth).to_degrees();
            // Measured: 0.31 mm 0.031 degrees by consensus, 0.12 mm 0.013 degrees bundle-adjusted.
            let (max_mm, max_deg) = if bundle_adjust { (0.25, 0.025) } else { (0.6, 0.06) };
            assert!(dt < max_mm && dr < max_deg, "bundle {bundle_adjust}: {dt} mm {dr} deg");
            assert!(sol.bundle.rms_after_px <= sol.bundle.rms_before_px + 1e-9);
            eprintln!("bundle {bundle_adjust}: {dt:.4} mm {dr:.5} deg {:?}", sol.bundle);
            if bundle_adjust {
                // 0.1 px per coordinate: 0.14 px per point at the optimum.
                assert!(sol.bundle.rms_after_px > 0.1 && sol.bundle.rms_after_px < 0.16, "{:?}", sol.bundle);
                assert!(sol.bundle.rms_after_px < 0.8 * sol.bundle.rms_before_px, "{:?}", sol.bundle);
            }
            // The moving camera per frame: its pose relative to the reference goes through the
            // frame's cube, so a cube rotation error of 0.1 degrees moves it by a millimetre
            // over the reference's 650 mm lever arm.
            let mut errors: Vec<f64> = sol
                .frames
                .iter()
                .enumerate()
                .map(|(f, frame)| {
                    let ego_from_ref = frame.views[2].as_ref().unwrap().camera_from_reference.unwrap();
                    (ego_from_ref.translation_mm - ego_truth[f].compose(&left.inverse()).translation_mm).length()
                })
                .collect();
            errors.sort_by(f64::total_cmp);
            assert!(errors[errors.len() / 2] < 2.5 && errors[errors.len() - 1] < 8.0, "{errors:?}");
        }
        assert_eq!(
            solve_rig(&cams, 2, &cube, &frames, &RigOptions::default()).unwrap_err(),
            RigError::BadReference("ego".into())
        );
    }
}
