//! Keypoint metrics: PCK at a threshold, the PCK curve and its area (AUC), mean joint error.
//!
//! Joints that are not annotated (EgoDexter labels only visible fingertips) are left out of
//! every figure through the `valid` mask; a frame with no valid joint adds nothing.

/// Euclidean distance of each joint pair, written into `out`. Works for 2-D (px) and 3-D (mm).
pub fn joint_errors<const D: usize>(predicted: &[[f32; D]], truth: &[[f32; D]], out: &mut Vec<f32>) {
    out.clear();
    out.extend(
        predicted.iter().zip(truth).map(|(p, t)| p.iter().zip(t).map(|(a, b)| (a - b) * (a - b)).sum::<f32>().sqrt()),
    );
}

/// Errors collected over a dataset, with their validity.
#[derive(Debug, Clone, Default)]
pub struct ErrorSet {
    errors: Vec<f32>,
    /// Per canonical joint: (sum of errors, count) for per-joint means.
    per_joint: Vec<(f64, usize)>,
}

impl ErrorSet {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one frame's per-joint errors; `valid[k] == false` leaves joint `k` out.
    pub fn add_frame(&mut self, errors: &[f32], valid: &[bool]) {
        if self.per_joint.len() < errors.len() {
            self.per_joint.resize(errors.len(), (0.0, 0));
        }
        for (k, (&e, &ok)) in errors.iter().zip(valid).enumerate() {
            if ok && e.is_finite() {
                self.errors.push(e);
                self.per_joint[k].0 += f64::from(e);
                self.per_joint[k].1 += 1;
            }
        }
    }

    /// Number of valid joint observations.
    pub fn len(&self) -> usize {
        self.errors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.errors.is_empty()
    }

    /// The raw valid errors.
    pub fn errors(&self) -> &[f32] {
        &self.errors
    }

    /// Mean error of each joint (`None` where it was never valid).
    pub fn per_joint_mean(&self) -> Vec<Option<f32>> {
        self.per_joint.iter().map(|&(s, n)| (n > 0).then(|| (s / n as f64) as f32)).collect()
    }

    pub fn mean(&self) -> Option<f32> {
        mean_error(&self.errors)
    }

    pub fn pck(&self, threshold: f32) -> Option<f32> {
        pck(&self.errors, threshold)
    }

    pub fn curve(&self, range: ThresholdRange) -> Option<PckCurve> {
        pck_curve(&self.errors, range)
    }
}

/// Fraction of errors at or below `threshold` (`None` without errors).
pub fn pck(errors: &[f32], threshold: f32) -> Option<f32> {
    if errors.is_empty() {
        return None;
    }
    Some(errors.iter().filter(|&&e| e <= threshold).count() as f32 / errors.len() as f32)
}

/// Mean of the errors (`None` without errors).
pub fn mean_error(errors: &[f32]) -> Option<f32> {
    if errors.is_empty() {
        return None;
    }
    Some((errors.iter().map(|&e| f64::from(e)).sum::<f64>() / errors.len() as f64) as f32)
}

/// `steps` evenly spaced thresholds from `lo` to `hi` inclusive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThresholdRange {
    pub lo: f32,
    pub hi: f32,
    pub steps: usize,
}

impl ThresholdRange {
    /// The paper's 2-D range: 0-30 px.
    pub const PX_0_30: ThresholdRange = ThresholdRange { lo: 0.0, hi: 30.0, steps: 31 };
    /// The usual 3-D range: 0-50 mm (wrist-relative).
    pub const MM_0_50: ThresholdRange = ThresholdRange { lo: 0.0, hi: 50.0, steps: 51 };

    pub fn thresholds(&self) -> impl Iterator<Item = f32> + '_ {
        let n = self.steps.max(2);
        (0..n).map(move |i| self.lo + (self.hi - self.lo) * i as f32 / (n - 1) as f32)
    }
}

/// A PCK curve: PCK at each threshold, and its area normalised to the range.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PckCurve {
    pub thresholds: Vec<f32>,
    pub pck: Vec<f32>,
    /// Trapezoidal area under the curve divided by `hi - lo`, so a perfect predictor scores 1.
    pub auc: f32,
}

/// PCK curve over `range` and its normalised AUC (`None` without errors or with an empty range).
pub fn pck_curve(errors: &[f32], range: ThresholdRange) -> Option<PckCurve> {
    if errors.is_empty() || range.hi <= range.lo {
        return None;
    }
    let mut sorted: Vec<f32> = errors.to_vec();
    sorted.sort_by(f32::total_cmp);
    let n = sorted.len() as f32;
    let thresholds: Vec<f32> = range.thresholds().collect();
    let pck: Vec<f32> = thresholds.iter().map(|&t| sorted.partition_point(|&e| e <= t) as f32 / n).collect();
    let area: f32 = thresholds.windows(2).zip(pck.windows(2)).map(|(t, p)| 0.5 * (p[0] + p[1]) * (t[1] - t[0])).sum();
    Some(PckCurve { auc: area / (range.hi - range.lo), thresholds, pck })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pck_and_mean_by_hand() {
        let e = [1.0, 2.0, 3.0, 10.0];
        assert_eq!(pck(&e, 2.0), Some(0.5)); // at-or-below counts
        assert_eq!(pck(&e, 0.5), Some(0.0));
        assert_eq!(pck(&e, 10.0), Some(1.0));
        assert_eq!(mean_error(&e), Some(4.0));
        assert_eq!(pck(&[], 1.0), None);
    }

    #[test]
    fn auc_by_hand() {
        // Errors 0, 1, 2, 3 over thresholds 0..4 in steps of 1:
        // PCK = 1/4, 2/4, 3/4, 1, 1; trapezoids = (0.375 + 0.625 + 0.875 + 1.0) = 2.875; /4.
        let c = pck_curve(&[0.0, 1.0, 2.0, 3.0], ThresholdRange { lo: 0.0, hi: 4.0, steps: 5 }).unwrap();
        assert_eq!(c.pck, vec![0.25, 0.5, 0.75, 1.0, 1.0]);
        assert!((c.auc - 2.875 / 4.0).abs() < 1e-6, "{}", c.auc);
        // A perfect predictor scores 1, one beyond the range scores 0.
        assert_eq!(pck_curve(&[0.0; 5], ThresholdRange::PX_0_30).unwrap().auc, 1.0);
        assert_eq!(pck_curve(&[31.0], ThresholdRange::PX_0_30).unwrap().auc, 0.0);
        // Uniform errors over the range approach AUC 0.5 (trapezoid on a 0..30 step-1 grid).
        let uni: Vec<f32> = (0..3000).map(|i| i as f32 * 0.01 + 0.005).collect();
        let auc = pck_curve(&uni, ThresholdRange::PX_0_30).unwrap().auc;
        assert!((auc - 0.5).abs() < 0.002, "{auc}");
        assert_eq!(ThresholdRange::MM_0_50.thresholds().nth(10), Some(10.0));
    }

    #[test]
    fn joint_errors_and_validity_mask() {
        let mut e = Vec::new();
        joint_errors(&[[0.0, 0.0], [3.0, 4.0]], &[[0.0, 1.0], [0.0, 0.0]], &mut e);
        assert_eq!(e, vec![1.0, 5.0]);
        joint_errors(&[[1.0, 2.0, 2.0]], &[[0.0, 0.0, 0.0]], &mut e);
        assert_eq!(e, vec![3.0]);
        let mut set = ErrorSet::new();
        set.add_frame(&[1.0, 5.0, 100.0], &[true, true, false]);
        set.add_frame(&[3.0, f32::NAN, 7.0], &[true, true, true]);
        assert_eq!(set.len(), 4);
        assert_eq!(set.mean(), Some(4.0));
        assert_eq!(set.per_joint_mean(), vec![Some(2.0), Some(5.0), Some(7.0)]);
        assert_eq!(set.pck(5.0), Some(0.75));
    }
}
