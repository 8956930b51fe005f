//! Crop, resize and normalise a region of an RGB frame into the model's input tensor
//! (planar, channel-first), writing into a caller-owned buffer: no allocation per frame.

use crate::contract::InputSpec;
use crate::heatmap::CropTransform;

/// `value = pixel * scale[c] + offset[c]`, from the card's `pixel_scale`, `mean` and `std`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalisation {
    pub scale: [f32; 3],
    pub offset: [f32; 3],
}

impl Normalisation {
    pub fn from_input(input: &InputSpec) -> Self {
        let m = |c: usize| input.mean.get(c).copied().unwrap_or(0.0);
        let s = |c: usize| input.std.get(c).copied().filter(|v| *v != 0.0).unwrap_or(1.0);
        Normalisation {
            scale: std::array::from_fn(|c| input.pixel_scale / s(c)),
            offset: std::array::from_fn(|c| -m(c) / s(c)),
        }
    }
}

/// A packed RGB8 frame.
#[derive(Debug, Clone, Copy)]
pub struct RgbView<'a> {
    pub data: &'a [u8],
    pub width: usize,
    pub height: usize,
}

/// Largest crop side with the axis-aligned fast path (its per-column table lives on the stack).
const FAST_PATH_MAX_SIZE: usize = 512;

/// Samples the `size x size` crop whose pixels map to frame pixels through `crop_to_frame`,
/// bilinearly; outside the frame reads black (as the training warp does). `out` holds
/// `3 * size * size` values, planar RGB.
///
/// The device's crops are axis-aligned squares (mirrored for a left hand): each column then
/// has one source x and each row one source y, so the positions, weights and bounds are
/// worked out once per column and once per row instead of once per pixel (0.27 ms became
/// 0.09 ms at 96 px; docs/speed.md). The arithmetic per sample is the same, so the
/// values are too (`fast_path_matches_the_general_one_bit_for_bit`).
pub fn crop_into(
    frame: RgbView<'_>,
    crop_to_frame: &CropTransform,
    size: usize,
    norm: &Normalisation,
    out: &mut [f32],
) {
    if out.len() < 3 * size * size || frame.data.len() < frame.width * frame.height * 3 {
        return;
    }
    if frame.width == 0 || frame.height == 0 {
        // Nothing to sample: the whole crop is outside the frame, so black.
        for (k, p) in out[..3 * size * size].chunks_exact_mut(size * size).enumerate() {
            p.fill(norm.offset[k]);
        }
        return;
    }
    let [[_, b], [c, _]] = crop_to_frame.linear;
    if b == 0.0 && c == 0.0 && size <= FAST_PATH_MAX_SIZE {
        crop_axis_aligned(frame, crop_to_frame, size, norm, out);
    } else {
        crop_general(frame, crop_to_frame, size, norm, out);
    }
}

/// Where one crop column (or row) samples: the two neighbouring frame columns, the weight of
/// the second, and whether the sample lies inside the frame.
#[derive(Clone, Copy, Default)]
struct Tap {
    lo: usize,
    hi: usize,
    frac: f32,
    inside: bool,
}

fn tap(s: f32, n: usize) -> Tap {
    let inside = s >= -0.5 && s <= n as f32 - 0.5;
    let s0 = s.floor();
    let clamp = |v: f32| (v.max(0.0) as usize).min(n - 1);
    Tap { lo: clamp(s0), hi: clamp(s0 + 1.0), frac: s - s0, inside }
}

fn crop_axis_aligned(frame: RgbView<'_>, t: &CropTransform, size: usize, norm: &Normalisation, out: &mut [f32]) {
    let plane = size * size;
    let [[a, b], [c, d]] = t.linear;
    let [tx, ty] = t.translation;
    // Each column's taps, as the general path computes them (`b * y` is 0 for every row).
    let mut cols = [Tap::default(); FAST_PATH_MAX_SIZE];
    for (x, col) in cols.iter_mut().enumerate().take(size) {
        *col = tap(a * x as f32 + b * 0.0 + tx, frame.width);
    }
    let stride = frame.width * 3;
    for y in 0..size {
        let row = tap(c * 0.0 + d * y as f32 + ty, frame.height);
        let (fy, gy) = (row.frac, 1.0 - row.frac);
        let (ra, rb) = (&frame.data[row.lo * stride..][..stride], &frame.data[row.hi * stride..][..stride]);
        for (x, col) in cols.iter().enumerate().take(size) {
            let i = y * size + x;
            if !(row.inside && col.inside) {
                for k in 0..3 {
                    out[k * plane + i] = norm.offset[k];
                }
                continue;
            }
            let (fx, gx) = (col.frac, 1.0 - col.frac);
            let (xa, xb) = (col.lo * 3, col.hi * 3);
            for k in 0..3 {
                let v = f32::from(ra[xa + k]) * gx * gy
                    + f32::from(ra[xb + k]) * fx * gy
                    + f32::from(rb[xa + k]) * gx * fy
                    + f32::from(rb[xb + k]) * fx * fy;
                out[k * plane + i] = v * norm.scale[k] + norm.offset[k];
            }
        }
    }
}

fn crop_general(frame: RgbView<'_>, crop_to_frame: &CropTransform, size: usize, norm: &Normalisation, out: &mut [f32]) {
    let plane = size * size;
    let (w, h) = (frame.width as f32, frame.height as f32);
    let [[a, b], [c, d]] = crop_to_frame.linear;
    let [tx, ty] = crop_to_frame.translation;
    for y in 0..size {
        for x in 0..size {
            let (xf, yf) = (x as f32, y as f32);
            let sx = a * xf + b * yf + tx;
            let sy = c * xf + d * yf + ty;
            let i = y * size + x;
            if sx < -0.5 || sy < -0.5 || sx > w - 0.5 || sy > h - 0.5 {
                for k in 0..3 {
                    out[k * plane + i] = norm.offset[k];
                }
                continue;
            }
            let (x0, y0) = (sx.floor(), sy.floor());
            let (fx, fy) = (sx - x0, sy - y0);
            let clampx = |v: f32| (v.max(0.0) as usize).min(frame.width - 1);
            let clampy = |v: f32| (v.max(0.0) as usize).min(frame.height - 1);
            let (xa, xb, ya, yb) = (clampx(x0), clampx(x0 + 1.0), clampy(y0), clampy(y0 + 1.0));
            let px = |xx: usize, yy: usize, k: usize| f32::from(frame.data[(yy * frame.width + xx) * 3 + k]);
            for k in 0..3 {
                let v = px(xa, ya, k) * (1.0 - fx) * (1.0 - fy)
                    + px(xb, ya, k) * fx * (1.0 - fy)
                    + px(xa, yb, k) * (1.0 - fx) * fy
                    + px(xb, yb, k) * fx * fy;
                out[k * plane + i] = v * norm.scale[k] + norm.offset[k];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_crop_normalises_every_pixel() {
        let data: Vec<u8> = (0..4 * 4 * 3).map(|i| (i * 5) as u8).collect();
        let frame = RgbView { data: &data, width: 4, height: 4 };
        let norm = Normalisation { scale: [1.0 / 255.0 / 0.25; 3], offset: [-2.0; 3] };
        let mut out = vec![0.0; 3 * 16];
        crop_into(frame, &CropTransform::square(0.0, 0.0, 4.0, 4, false), 4, &norm, &mut out);
        for y in 0..4 {
            for x in 0..4 {
                for k in 0..3 {
                    let p = f32::from(data[(y * 4 + x) * 3 + k]);
                    let want = p / 255.0 / 0.25 - 2.0;
                    assert!((out[k * 16 + y * 4 + x] - want).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn half_size_crop_averages_neighbours_and_outside_is_black() {
        // A 2x2 crop of a 4x4 frame: crop pixel 0 sits at frame 0.5 (between pixels 0 and 1).
        let data: Vec<u8> = (0..16).flat_map(|i| [(i * 10) as u8; 3]).collect();
        let frame = RgbView { data: &data, width: 4, height: 4 };
        let norm = Normalisation { scale: [1.0; 3], offset: [0.0; 3] };
        let mut out = vec![0.0; 12];
        crop_into(frame, &CropTransform::square(0.0, 0.0, 4.0, 2, false), 2, &norm, &mut out);
        // Mean of pixels (0,0),(1,0),(0,1),(1,1) = (0 + 10 + 40 + 50) / 4.
        assert!((out[0] - 25.0).abs() < 1e-4, "{}", out[0]);
        let far = CropTransform { linear: [[1.0, 0.0], [0.0, 1.0]], translation: [100.0, 100.0] };
        crop_into(frame, &far, 2, &norm, &mut out);
        assert!(out.iter().all(|v| *v == 0.0));
        // An empty frame: every crop pixel is outside, black, and nothing panics.
        let mut out = vec![9.0; 12];
        crop_into(RgbView { data: &[], width: 0, height: 0 }, &far, 2, &norm, &mut out);
        assert!(out.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn fast_path_matches_the_general_one_bit_for_bit() {
        let (w, h) = (64usize, 48usize);
        let data: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919 + 13) % 251) as u8).collect();
        let frame = RgbView { data: &data, width: w, height: h };
        let norm = Normalisation { scale: [0.017, 0.018, 0.019], offset: [-2.1, -2.0, -1.8] };
        // (left, top, side, crop size, mirror)
        let crops = [
            (10.3, 5.7, 30.0, 16, false),
            (10.3, 5.7, 30.0, 16, true),
            // Partly outside the frame on every side: a minified crop.
            (-7.25, -3.5, 80.0, 24, false),
            // A magnified one, reaching past the right and bottom edges.
            (50.0, 40.0, 9.0, 24, true),
        ];
        let mut checked = 0;
        for (left, top, side, size, mirror) in crops {
            let t = &CropTransform::square(left, top, side, size as u32, mirror);
            let mut fast = vec![f32::NAN; 3 * size * size];
            let mut general = vec![f32::NAN; 3 * size * size];
            crop_into(frame, t, size, &norm, &mut fast);
            crop_general(frame, t, size, &norm, &mut general);
            for (a, b) in fast.iter().zip(&general) {
                assert_eq!(a.to_bits(), b.to_bits(), "{t:?}: {a} against {b}");
            }
            checked +=
                fast.iter().filter(|v| **v != norm.offset[0] && **v != norm.offset[1] && **v != norm.offset[2]).count();
        }
        // The comparison covered sampled pixels, not only the black outside.
        assert!(checked > 3000, "{checked}");
    }
}
