//! The calibration cube's pose in one image: every detected cube marker votes with both of
//! its IPPE poses mapped into the cube's frame; the hypothesis that the most markers agree
//! with wins (all hypotheses are tried: a cube shows a dozen markers at most, so exhaustive
//! is cheaper than random sampling and deterministic); Levenberg–Marquardt then refines
//! camera_from_cube over every inlier corner.

use glam::{DMat3, DVec2, DVec3};

use super::pose::{self, Rigid};
use crate::aruco::{ArucoCube, CubeMarker};
use crate::camera::Intrinsics;
use crate::markers::Detection;

/// Settings of the cube solve.
#[derive(Debug, Clone, Copy)]
pub struct CubeParams {
    /// A marker agrees with a hypothesis when all its corners reproject within this many
    /// pixels, or within `inlier_share` of its side if that is larger.
    pub inlier_px: f64,
    pub inlier_share: f64,
}

impl Default for CubeParams {
    fn default() -> Self {
        CubeParams { inlier_px: 3.0, inlier_share: 0.05 }
    }
}

/// The cube's pose in one image.
#[derive(Debug, Clone, PartialEq)]
pub struct CubePose {
    pub camera_from_cube: Rigid,
    /// RMS reprojection error over the inlier corners (px).
    pub reproj_px: f64,
    /// Ids of the markers that agree with the pose, ascending.
    pub inlier_ids: Vec<usize>,
    /// Ids of cube markers detected but rejected as outliers.
    pub outlier_ids: Vec<usize>,
}

/// Why no cube pose came out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CubePoseError {
    #[error("no marker of the cube was detected")]
    NoMarkers,
    #[error("no detected marker gives a pose (all degenerate: seen edge-on or too small)")]
    Degenerate,
}

/// camera_from_marker's partner: where a cube marker's own frame (IPPE's: centre, x right,
/// y up, z out of the cube) sits in the cube frame.
pub fn cube_from_marker(m: &CubeMarker) -> Rigid {
    let c: [DVec3; 4] = m.corners_mm.map(DVec3::from_array);
    let centre = (c[0] + c[1] + c[2] + c[3]) / 4.0;
    let x = ((c[1] - c[0]) + (c[2] - c[3])).normalize();
    let y = ((c[0] - c[3]) + (c[1] - c[2])).normalize();
    let z = x.cross(y).normalize();
    let y = z.cross(x);
    Rigid { rotation: DMat3::from_cols(x, y, z), translation_mm: centre }
}

struct Observed<'a> {
    marker: &'a CubeMarker,
    detection: &'a Detection,
    side_px: f64,
}

/// Estimates camera_from_cube from `detections` (markers of other ids are ignored).
pub fn cube_pose(
    k: &Intrinsics,
    cube: &ArucoCube,
    detections: &[Detection],
    params: &CubeParams,
) -> Result<CubePose, CubePoseError> {
    let observed: Vec<Observed<'_>> = detections
        .iter()
        .filter_map(|d| {
            let marker = cube.markers.iter().find(|m| m.id == d.id)?;
            let side_px = (0..4).map(|i| (d.corners_px[i] - d.corners_px[(i + 1) % 4]).length()).sum::<f64>() / 4.0;
            Some(Observed { marker, detection: d, side_px })
        })
        .collect();
    if observed.is_empty() {
        return Err(CubePoseError::NoMarkers);
    }
    let mut hypotheses = Vec::with_capacity(2 * observed.len());
    for o in &observed {
        let Some(sols) = pose::marker_poses(k, &o.detection.corners_px, cube.marker_mm) else { continue };
        let marker_from_cube = cube_from_marker(o.marker).inverse();
        for s in sols {
            hypotheses.push(s.camera_from_marker.compose(&marker_from_cube));
        }
    }
    if hypotheses.is_empty() {
        return Err(CubePoseError::Degenerate);
    }
    let score = |h: &Rigid| -> (Vec<usize>, f64) {
        let mut inliers = Vec::new();
        let mut err = 0.0;
        for (i, o) in observed.iter().enumerate() {
            let tol = params.inlier_px.max(params.inlier_share * o.side_px);
            let worst = marker_error(k, h, o);
            if worst <= tol {
                inliers.push(i);
                err += worst;
            }
        }
        (inliers, err)
    };
    let mut best: Option<(Rigid, Vec<usize>, f64)> = None;
    for h in &hypotheses {
        let (inl, err) = score(h);
        let better = match &best {
            None => true,
            Some((_, bi, be)) => inl.len() > bi.len() || (inl.len() == bi.len() && err < *be),
        };
        if better {
            best = Some((*h, inl, err));
        }
    }
    // No hypothesis that explains even its own marker within tolerance (each faces away or
    // reprojects badly) is no pose.
    let Some((mut pose, mut inliers, _)) = best.filter(|b| !b.1.is_empty()) else {
        return Err(CubePoseError::Degenerate);
    };
    // Refine on the inliers, then let markers rejoin that the refined pose explains.
    for _ in 0..2 {
        let (object, image) = correspondences(&observed, &inliers);
        let (refined, r) = pose::refine_pose(k, &pose, &object, &image);
        if !(refined.is_finite() && r.is_finite()) {
            break;
        }
        pose = refined;
        let (again, _) = score(&pose);
        if again.len() <= inliers.len() {
            break;
        }
        inliers = again;
    }
    // Over the final inliers (the last pass may have let markers rejoin after refining).
    let (object, image) = correspondences(&observed, &inliers);
    let rms = pose::reprojection_rms(k, &pose, &object, &image);
    if !(pose.is_finite() && rms.is_finite()) {
        return Err(CubePoseError::Degenerate);
    }
    let mut inlier_ids: Vec<usize> = inliers.iter().map(|&i| observed[i].marker.id).collect();
    let mut outlier_ids: Vec<usize> =
        (0..observed.len()).filter(|i| !inliers.contains(i)).map(|i| observed[i].marker.id).collect();
    inlier_ids.sort_unstable();
    outlier_ids.sort_unstable();
    Ok(CubePose { camera_from_cube: pose, reproj_px: rms, inlier_ids, outlier_ids })
}

/// Largest corner reprojection error (px) of one marker under a hypothesis; infinite when
/// the marker would face away from the camera or lie behind it.
fn marker_error(k: &Intrinsics, camera_from_cube: &Rigid, o: &Observed<'_>) -> f64 {
    let normal = camera_from_cube.rotation * DVec3::from_array(o.marker.face.normal());
    let centre = camera_from_cube.apply(cube_from_marker(o.marker).translation_mm);
    if normal.dot(centre) >= 0.0 {
        return f64::INFINITY;
    }
    let mut worst: f64 = 0.0;
    for (c, d) in o.marker.corners_mm.iter().zip(&o.detection.corners_px) {
        match pose::project(k, camera_from_cube.apply(DVec3::from_array(*c))) {
            Some(p) => worst = worst.max((p - *d).length()),
            None => return f64::INFINITY,
        }
    }
    worst
}

fn correspondences(observed: &[Observed<'_>], which: &[usize]) -> (Vec<DVec3>, Vec<DVec2>) {
    let mut object = Vec::with_capacity(4 * which.len());
    let mut image = Vec::with_capacity(4 * which.len());
    for &i in which {
        for (c, d) in observed[i].marker.corners_mm.iter().zip(&observed[i].detection.corners_px) {
            object.push(DVec3::from_array(*c));
            image.push(*d);
        }
    }
    (object, image)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aruco::DictionaryName;

    #[test]
    fn marker_frame_matches_ippe_layout() {
        let cube = ArucoCube::new(DictionaryName::Dict6x6_250, 60.0);
        for m in &cube.markers {
            let f = cube_from_marker(m);
            for (model, corner) in pose::square_corners_mm(cube.marker_mm).iter().zip(&m.corners_mm) {
                assert!((f.apply(*model) - DVec3::from_array(*corner)).length() < 1e-9, "marker {}", m.id);
            }
            // z points out of the cube.
            assert!((f.rotation.z_axis - DVec3::from_array(m.face.normal())).length() < 1e-9);
        }
    }

    #[test]
    fn recovers_a_cube_pose_and_rejects_an_outlier_marker() {
        let cube = ArucoCube::new(DictionaryName::Dict6x6_250, 60.0);
        let k = Intrinsics::from_fov(1280, 720, 70f64.to_radians());
        let rotation = pose::rotation_from_vector(DVec3::new(2.2, 0.9, -0.4));
        let truth = Rigid { rotation, translation_mm: DVec3::new(20.0, -10.0, 400.0) };
        let mut detections = Vec::new();
        for m in &cube.markers {
            let normal = truth.rotation * DVec3::from_array(m.face.normal());
            let centre = truth.apply(cube_from_marker(m).translation_mm);
            if normal.dot(centre.normalize()) > -0.2 {
                continue;
            }
            let corners: Vec<DVec2> =
                m.corners_mm.iter().filter_map(|c| pose::project(&k, truth.apply(DVec3::from_array(*c)))).collect();
            detections.push(Detection { id: m.id, corners_px: corners.try_into().unwrap(), hamming: 0 });
        }
        assert!(detections.len() >= 4, "{}", detections.len());
        // One marker's corners moved 25 px: it must be voted out, not averaged in.
        let bad = detections[0].id;
        for c in &mut detections[0].corners_px {
            *c += DVec2::new(25.0, -15.0);
        }
        let got = cube_pose(&k, &cube, &detections, &CubeParams::default()).unwrap();
        assert_eq!(got.outlier_ids, vec![bad]);
        assert_eq!(got.inlier_ids.len(), detections.len() - 1);
        assert!(got.reproj_px < 1e-6, "{got:?}");
        assert!((got.camera_from_cube.translation_mm - truth.translation_mm).length() < 1e-4);
        assert!(got.camera_from_cube.angle_to(&truth) < 1e-7);
        assert_eq!(cube_pose(&k, &cube, &[], &CubeParams::default()), Err(CubePoseError::NoMarkers));
    }
}
