//! The 2-D → 3-D pose lifter's input: a hand's 21 keypoints reduced to their shape (centred on
//! their centroid, scaled by their spread), so that the lifter reads where the joints are
//! relative to each other and nothing of how the crop framed them, or of how the image looked.
//! The host trains the lifter on the kinematic hand's own projections (no rendering) and the
//! device runs it after the heatmaps are decoded; both call this one function.

use crate::skeleton::NUM_JOINTS;

/// Length of the lifter's input vector: x and y of each joint.
pub const LIFT_INPUT_LEN: usize = 2 * NUM_JOINTS;

/// The lifter's input for keypoints `xy_px` (any pixel frame with square pixels). `mirror`
/// flips x first: a left hand then looks like the right hand the lifter learnt, as the
/// keypoint model's mirrored crop does. None when the points have no spread (all at one
/// place) or are not finite.
pub fn lift_input(xy_px: &[[f32; 2]; NUM_JOINTS], mirror: bool) -> Option<[f32; LIFT_INPUT_LEN]> {
    let sign = if mirror { -1.0 } else { 1.0 };
    let mut centroid = [0.0f32; 2];
    for p in xy_px {
        centroid[0] += sign * p[0] / NUM_JOINTS as f32;
        centroid[1] += p[1] / NUM_JOINTS as f32;
    }
    let mut spread_sq = 0.0f32;
    for p in xy_px {
        spread_sq += ((sign * p[0] - centroid[0]).powi(2) + (p[1] - centroid[1]).powi(2)) / NUM_JOINTS as f32;
    }
    let spread = spread_sq.sqrt();
    if !spread.is_finite() || spread < 1e-6 {
        return None;
    }
    let mut out = [0.0f32; LIFT_INPUT_LEN];
    for (j, p) in xy_px.iter().enumerate() {
        out[2 * j] = (sign * p[0] - centroid[0]) / spread;
        out[2 * j + 1] = (p[1] - centroid[1]) / spread;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hand() -> [[f32; 2]; NUM_JOINTS] {
        std::array::from_fn(|j| [10.0 + 3.0 * j as f32, 40.0 - (j % 4) as f32 * 5.0])
    }

    #[test]
    fn the_input_is_the_shape_alone() {
        let a = lift_input(&hand(), false).unwrap();
        // Moved and scaled, the same hand gives the same input.
        let moved = hand().map(|[x, y]| [2.5 * x + 100.0, 2.5 * y - 7.0]);
        let b = lift_input(&moved, false).unwrap();
        assert!(a.iter().zip(&b).all(|(u, v)| (u - v).abs() < 1e-5));
        // Zero mean and unit spread.
        let mx: f32 = (0..NUM_JOINTS).map(|j| a[2 * j]).sum();
        let my: f32 = (0..NUM_JOINTS).map(|j| a[2 * j + 1]).sum();
        let s: f32 = a.iter().map(|v| v * v).sum::<f32>() / NUM_JOINTS as f32;
        assert!(mx.abs() < 1e-4 && my.abs() < 1e-4 && (s - 1.0).abs() < 1e-4, "{mx} {my} {s}");
        // Mirrored: x flips, y stays.
        let m = lift_input(&hand(), true).unwrap();
        assert!(
            (0..NUM_JOINTS).all(|j| (m[2 * j] + a[2 * j]).abs() < 1e-5 && (m[2 * j + 1] - a[2 * j + 1]).abs() < 1e-5)
        );
        // A degenerate hand has no shape.
        assert!(lift_input(&[[3.0, 4.0]; NUM_JOINTS], false).is_none());
        assert!(lift_input(&[[f32::NAN, 4.0]; NUM_JOINTS], false).is_none());
    }
}
