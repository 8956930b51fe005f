//! A person's bone scales γ from a spread-hand capture: every frame's (θ, φ) and the shared γ
//! fitted together, by alternating the per-frame fits with an LM solve of γ over all frames'
//! keypoints; stored per person and reused by later fits.

use glam::DVec3;
use nalgebra::DVector;

use super::fit::{FitError, FitOptions, FitView, fit_frame};
use crate::calib::lm::{self, LmOptions, Problem};
use crate::hand::{self, HandGeometry, HandParams, NUM_GAMMA};
use egograsp::skeleton::NUM_JOINTS;

/// A person's hand scales, as stored (`gamma.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersonHand {
    pub person: String,
    /// Per-finger bone scales over the base hand (thumb first).
    pub gamma: [f64; NUM_GAMMA],
    /// Frames of the spread-hand capture the fit used.
    pub frames: usize,
    /// Median reprojection error of the final fit (px).
    pub median_error_px: f64,
}

/// γ's residuals with every frame's pose held: each keypoint's pixel error (Huber-weighted
/// by the per-frame fits' errors), over all frames.
struct GammaProblem<'a> {
    geometry: &'a HandGeometry,
    frames: &'a [Vec<FitView>],
    poses: &'a [HandParams],
    /// (frame, view, joint, sqrt weight).
    terms: Vec<(usize, usize, usize, f64)>,
}

impl Problem for GammaProblem<'_> {
    fn residual_count(&self) -> usize {
        2 * self.terms.len()
    }
    fn residuals(&self, p: &DVector<f64>, out: &mut DVector<f64>) -> bool {
        let gamma: [f64; NUM_GAMMA] = std::array::from_fn(|i| p[i]);
        if gamma.iter().any(|g| !(0.5..2.0).contains(g)) {
            return false;
        }
        let joints: Vec<[DVec3; NUM_JOINTS]> =
            self.poses.iter().map(|pose| hand::forward(self.geometry, &HandParams { gamma, ..*pose })).collect();
        for (k, &(f, v, j, s)) in self.terms.iter().enumerate() {
            let view = &self.frames[f][v];
            let Some(q) = view.camera.project(joints[f][j]) else { return false };
            let e = q - view.keypoints_px[j];
            out[2 * k] = s * e.x;
            out[2 * k + 1] = s * e.y;
        }
        true
    }
}

/// Fits γ over `frames` (each a list of views of a spread hand) from `start` (the base hand
/// is [1; 5]): `rounds` alternations of per-frame fits and the γ solve.
pub fn fit_gamma(
    geometry: &HandGeometry,
    frames: &[Vec<FitView>],
    start: [f64; NUM_GAMMA],
    opts: &FitOptions,
    rounds: usize,
) -> Result<([f64; NUM_GAMMA], Vec<HandParams>, f64), FitError> {
    let mut gamma = start;
    let mut poses: Vec<Option<HandParams>> = vec![None; frames.len()];
    let mut median = f64::NAN;
    for _ in 0..rounds.max(1) {
        for (f, views) in frames.iter().enumerate() {
            poses[f] = fit_frame(geometry, gamma, views, poses[f].as_ref(), opts).ok().map(|r| r.params);
        }
        let used: Vec<usize> = (0..frames.len()).filter(|&f| poses[f].is_some()).collect();
        if used.is_empty() {
            return Err(FitError::TooFewViews(0));
        }
        let held: Vec<HandParams> = used.iter().filter_map(|&f| poses[f]).collect();
        let sub: Vec<Vec<FitView>> = used.iter().map(|&f| frames[f].clone()).collect();
        let mut terms = Vec::new();
        for (f, views) in sub.iter().enumerate() {
            let joints = hand::forward(geometry, &held[f]);
            for (v, view) in views.iter().enumerate() {
                for (j, joint) in joints.iter().enumerate() {
                    if !(view.confidence[j] > 0.0 && view.keypoints_px[j].is_finite()) {
                        continue;
                    }
                    let e = view.camera.project(*joint).map_or(f64::INFINITY, |q| (q - view.keypoints_px[j]).length());
                    // The per-frame fit's kernel, as a fixed weight: far keypoints are outliers.
                    let c = opts.scale_px;
                    let w = if e <= c {
                        1.0
                    } else if e.is_finite() {
                        (c / e).powi(2)
                    } else {
                        0.0
                    };
                    let base = view.confidence[j].clamp(0.0, 1.0) * if view.in_mask[j] { 1.0 } else { 0.5 };
                    terms.push((f, v, j, (base * w).sqrt()));
                }
            }
        }
        let problem = GammaProblem { geometry, frames: &sub, poses: &held, terms };
        let mut p = DVector::from_column_slice(&gamma);
        lm::solve(&problem, &mut p, &LmOptions { max_iterations: 30, ..LmOptions::default() })
            .ok_or(FitError::Diverged)?;
        gamma = std::array::from_fn(|i| p[i]);
        let mut r = DVector::zeros(problem.residual_count());
        if problem.residuals(&p, &mut r) {
            let mut e: Vec<f64> = (0..problem.terms.len())
                .filter(|&k| problem.terms[k].3 > 0.0)
                .map(|k| (r[2 * k].powi(2) + r[2 * k + 1].powi(2)).sqrt() / problem.terms[k].3)
                .collect();
            e.sort_by(f64::total_cmp);
            median = e.get(e.len() / 2).copied().unwrap_or(f64::NAN);
        }
    }
    Ok((gamma, poses.into_iter().flatten().collect(), median))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::annotate::bench::spread_hand_frames;

    /// Issue 17: γ within 2 % from a spread-hand capture (three views, σ 2 px, 15 % outliers).
    #[test]
    fn recovers_a_persons_bone_scales_from_a_spread_hand_capture() {
        let truth = [1.06, 0.93, 1.04, 0.97, 1.09];
        let frames = spread_hand_frames(truth, 10, 5, 960, 540);
        let (gamma, poses, median) =
            fit_gamma(&HandGeometry::default(), &frames, [1.0; NUM_GAMMA], &FitOptions::default(), 4).unwrap();
        assert_eq!(poses.len(), 10);
        for (g, t) in gamma.iter().zip(truth) {
            assert!((g / t - 1.0).abs() < 0.02, "{gamma:?} vs {truth:?}");
        }
        assert!(median > 0.5 && median < 4.0, "{median}");
    }
}
