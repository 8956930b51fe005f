//! Heatmap decoding: the peak of each joint's smoothed heatmap with sub-pixel refinement and a
//! confidence, mapped back to frame pixels through the crop transform.
//!
//! Pixel convention everywhere in the project: a pixel's centre has integer coordinates
//! (OpenCV's), so pixel `i` spans `[i - 0.5, i + 0.5]`.

/// A 2-D affine map `frame = A * crop + t` from crop pixels to frame pixels.
///
/// Device crops are axis-aligned squares (optionally mirrored for the left hand); the
/// host's augmentation also uses rotations, so the general form lives here.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropTransform {
    /// Row-major 2x2 linear part.
    pub linear: [[f32; 2]; 2],
    pub translation: [f32; 2],
}

impl CropTransform {
    pub const IDENTITY: CropTransform = CropTransform { linear: [[1.0, 0.0], [0.0, 1.0]], translation: [0.0, 0.0] };

    /// A square crop whose left and top edges are at `left_px`, `top_px` in the frame and whose
    /// side is `side_px` frame pixels, resampled to `crop_size` pixels. With `mirror` the crop is
    /// flipped left-right (a left hand fed to a right-hand model).
    pub fn square(left_px: f32, top_px: f32, side_px: f32, crop_size: u32, mirror: bool) -> Self {
        let s = side_px / crop_size as f32;
        // Edge of crop pixel 0 (at -0.5) lands on the crop's left edge in the frame, whose
        // pixel-centre coordinate is left_px - 0.5.
        let ty = top_px - 0.5 + 0.5 * s;
        if mirror {
            // crop x = 0 is the crop's right edge in the frame.
            let tx = left_px + side_px - 0.5 - 0.5 * s;
            CropTransform { linear: [[-s, 0.0], [0.0, s]], translation: [tx, ty] }
        } else {
            let tx = left_px - 0.5 + 0.5 * s;
            CropTransform { linear: [[s, 0.0], [0.0, s]], translation: [tx, ty] }
        }
    }

    /// Crop pixel to frame pixel.
    pub fn apply(&self, crop_xy: [f32; 2]) -> [f32; 2] {
        let [[a, b], [c, d]] = self.linear;
        [a * crop_xy[0] + b * crop_xy[1] + self.translation[0], c * crop_xy[0] + d * crop_xy[1] + self.translation[1]]
    }

    /// Frame pixel to crop pixel; `None` when the map is singular.
    pub fn inverse(&self) -> Option<CropTransform> {
        let [[a, b], [c, d]] = self.linear;
        let det = a * d - b * c;
        if det.abs() < 1e-12 || !det.is_finite() {
            return None;
        }
        let inv = [[d / det, -b / det], [-c / det, a / det]];
        let t = self.translation;
        Some(CropTransform {
            linear: inv,
            translation: [-(inv[0][0] * t[0] + inv[0][1] * t[1]), -(inv[1][0] * t[0] + inv[1][1] * t[1])],
        })
    }

    /// `self ∘ inner`: apply `inner` first.
    pub fn compose(&self, inner: &CropTransform) -> CropTransform {
        let m = |r: usize, c: usize| self.linear[r][0] * inner.linear[0][c] + self.linear[r][1] * inner.linear[1][c];
        let t = self.apply(inner.translation);
        CropTransform { linear: [[m(0, 0), m(0, 1)], [m(1, 0), m(1, 1)]], translation: t }
    }

    /// Heatmap cell to model-input pixel, for a heatmap `heatmap_size` cells wide covering an
    /// input `input_size` pixels wide (centres of cells map to centres of the pixel blocks).
    pub fn heatmap_to_input(heatmap_size: u32, input_size: u32) -> CropTransform {
        let s = input_size as f32 / heatmap_size as f32;
        let t = 0.5 * s - 0.5;
        CropTransform { linear: [[s, 0.0], [0.0, s]], translation: [t, t] }
    }
}

/// A decoded keypoint.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Keypoint {
    /// Position in the target frame (pixels, centre convention).
    pub xy_px: [f32; 2],
    /// Heatmap value at the peak: the model's confidence, about 1 for a sure joint.
    pub confidence: f32,
}

/// The peak of one `width x height` heatmap (row-major), in heatmap cells, with sub-pixel
/// refinement and its value. Returns `None` for an empty map or one holding no finite value.
///
/// Refinement fits a parabola through the log of the peak and its two neighbours on each
/// axis, which is exact for a Gaussian blob (the training target); where a neighbour is not
/// positive it falls back to a parabola through the raw values. The offset is clamped to half
/// a cell, so the refined peak never leaves its cell.
pub fn peak(heatmap: &[f32], width: usize, height: usize) -> Option<([f32; 2], f32)> {
    if width == 0 || height == 0 || heatmap.len() < width * height {
        return None;
    }
    let mut best = None::<(usize, f32)>;
    for (i, &v) in heatmap[..width * height].iter().enumerate() {
        if v.is_finite() && best.is_none_or(|(_, b)| v > b) {
            best = Some((i, v));
        }
    }
    let (i, value) = best?;
    let (x, y) = (i % width, i / width);
    Some((refine_at(heatmap, width, height, x, y), value))
}

/// The up to 8 cells around `(x, y)` inside a `w x h` map.
fn neighbours(x: usize, y: usize, w: usize, h: usize) -> impl Iterator<Item = (usize, usize)> {
    (-1isize..=1)
        .flat_map(move |dy| (-1isize..=1).map(move |dx| (x as isize + dx, y as isize + dy)))
        .filter(move |&(nx, ny)| {
            (nx, ny) != (x as isize, y as isize) && nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h
        })
        .map(|(nx, ny)| (nx as usize, ny as usize))
}

/// Sub-pixel position of cell `(x, y)` of a `width x height` map. A cell on the border is not
/// refined on that axis.
fn refine_at(map: &[f32], width: usize, height: usize, x: usize, y: usize) -> [f32; 2] {
    let at = |xx: usize, yy: usize| map[yy * width + xx];
    let c = at(x, y);
    let dx = if x > 0 && x + 1 < width { refine(at(x - 1, y), c, at(x + 1, y)) } else { 0.0 };
    let dy = if y > 0 && y + 1 < height { refine(at(x, y - 1), c, at(x, y + 1)) } else { 0.0 };
    [x as f32 + dx, y as f32 + dy]
}

fn refine(left: f32, centre: f32, right: f32) -> f32 {
    let parabola = |l: f32, c: f32, r: f32| {
        let curvature = l - 2.0 * c + r;
        if curvature < -1e-12 { 0.5 * (l - r) / curvature } else { 0.0 }
    };
    let offset = if left > 0.0 && centre > 0.0 && right > 0.0 {
        parabola(left.ln(), centre.ln(), right.ln())
    } else {
        parabola(left, centre, right)
    };
    if offset.is_finite() { offset.clamp(-0.5, 0.5) } else { 0.0 }
}

/// Standard deviation (heatmap cells) of the Gaussian training targets. The decoder smooths
/// with the same width, so host training and device decoding share this one constant.
pub const TARGET_SIGMA: f32 = 1.5;

/// Decodes heatmaps the way the device does: each map is smoothed with a Gaussian of the
/// targets' width before the peak search and its refinement (DARK, Zhang et al., CVPR 2020).
///
/// Why: a predicted map is not a clean Gaussian. Where a joint is hidden it is flat and
/// ragged, and the raw maximum and its two neighbours follow the noise. Smoothing a Gaussian
/// with a Gaussian keeps its centre, so clean peaks do not move, while the noise averages out.
/// On the synthetic test split this cut the shipped model's mean 2-D error by 0.3 px at
/// 256 px (docs/models.md, "Decoding"). Smoothing is zero-padded at the borders. The
/// confidence stays the raw map's value at the chosen cell, the scale that board thresholds
/// are written in.
///
/// All buffers are sized once in [`HeatmapDecoder::new`]: decoding does not allocate.
#[derive(Debug, Clone)]
pub struct HeatmapDecoder {
    width: usize,
    height: usize,
    /// Normalised 1-D kernel, `2 * radius + 1` taps; empty for no smoothing.
    kernel: Vec<f32>,
    smoothed: Vec<f32>,
    rows: Vec<f32>,
    /// Cells from an edge within which the raw map is refined instead (2 sigma).
    border: usize,
}

impl HeatmapDecoder {
    /// A decoder for `width x height` maps smoothing with `sigma` cells (0 or less: none).
    pub fn new(width: usize, height: usize, sigma: f32) -> Self {
        let kernel = if sigma > 0.0 && sigma.is_finite() {
            let radius = (3.0 * sigma).ceil() as i32;
            let raw: Vec<f32> = (-radius..=radius).map(|i| (-((i * i) as f32) / (2.0 * sigma * sigma)).exp()).collect();
            let sum: f32 = raw.iter().sum();
            raw.into_iter().map(|v| v / sum).collect()
        } else {
            Vec::new()
        };
        let n = width * height;
        let border = if sigma > 0.0 && sigma.is_finite() { (2.0 * sigma).ceil() as usize } else { 0 };
        HeatmapDecoder { width, height, kernel, smoothed: vec![0.0; n], rows: vec![0.0; n], border }
    }

    /// The peak of one map in heatmap cells and the raw map's value there, or `None` for a
    /// map of the wrong size or one without a finite value.
    pub fn peak(&mut self, heatmap: &[f32]) -> Option<([f32; 2], f32)> {
        let (w, h) = (self.width, self.height);
        if w == 0 || h == 0 || heatmap.len() != w * h {
            return None;
        }
        if self.kernel.is_empty() {
            return peak(heatmap, w, h);
        }
        if !heatmap.iter().any(|v| v.is_finite()) {
            return None;
        }
        let r = self.kernel.len() / 2;
        let finite = |v: f32| if v.is_finite() { v } else { 0.0 };
        // Separable, zero-padded; written as slice windows and row axpys so that the compiler
        // vectorises both passes (21 maps a frame on the board).
        for (src, dst) in heatmap.chunks_exact(w).zip(self.rows.chunks_exact_mut(w)) {
            for (x, d) in dst.iter_mut().enumerate() {
                let (lo, hi) = (x.saturating_sub(r), (x + r).min(w - 1));
                let taps = &self.kernel[lo + r - x..=hi + r - x];
                *d = src[lo..=hi].iter().zip(taps).map(|(&v, &k)| finite(v) * k).sum();
            }
        }
        for (y, dst) in self.smoothed.chunks_exact_mut(w).enumerate() {
            dst.fill(0.0);
            let (lo, hi) = (y.saturating_sub(r), (y + r).min(h - 1));
            for yy in lo..=hi {
                let k = self.kernel[yy + r - y];
                for (d, &v) in dst.iter_mut().zip(&self.rows[yy * w..(yy + 1) * w]) {
                    *d += k * v;
                }
            }
        }
        let mut best = (0usize, f32::MIN);
        for (i, &v) in self.smoothed.iter().enumerate() {
            if v > best.1 {
                best = (i, v);
            }
        }
        let (mut x, mut y) = (best.0 % w, best.0 / w);
        // Zero padding pulls a peak near a border inward: by 0.27 cells at one cell from the
        // last one, under 0.02 from 2.5 cells on. Within `border` cells of an edge the raw map
        // decides: climb from the smoothed maximum to the raw one, refine there.
        if x < self.border || y < self.border || x + self.border >= w || y + self.border >= h {
            for _ in 0..w + h {
                let mut next = (x, y);
                for (nx, ny) in neighbours(x, y, w, h) {
                    if finite(heatmap[ny * w + nx]) > finite(heatmap[next.1 * w + next.0]) {
                        next = (nx, ny);
                    }
                }
                if next == (x, y) {
                    break;
                }
                (x, y) = next;
            }
            return Some((refine_at(heatmap, w, h, x, y), finite(heatmap[y * w + x])));
        }
        Some((refine_at(&self.smoothed, w, h, x, y), finite(heatmap[y * w + x])))
    }

    /// Decodes `out.len()` heatmaps laid out `[joint][y][x]` into `out` (frame pixels).
    ///
    /// `heatmap_to_frame` maps heatmap cells to frame pixels, usually
    /// `crop_to_frame.compose(&CropTransform::heatmap_to_input(..))`. Joints whose map holds
    /// no finite value get confidence 0 at the origin. Writes into a caller-owned slice so the
    /// device's frame loop does not allocate.
    pub fn decode_into(
        &mut self,
        heatmaps: &[f32],
        heatmap_to_frame: &CropTransform,
        out: &mut [Keypoint],
    ) -> Result<(), DecodeError> {
        let (width, height) = (self.width, self.height);
        let per_joint = width * height;
        let needed = per_joint * out.len();
        if per_joint == 0 || heatmaps.len() != needed {
            return Err(DecodeError::Shape { expected: needed, got: heatmaps.len(), joints: out.len(), width, height });
        }
        for (k, kp) in out.iter_mut().enumerate() {
            *kp = match self.peak(&heatmaps[k * per_joint..(k + 1) * per_joint]) {
                Some((xy, value)) => Keypoint { xy_px: heatmap_to_frame.apply(xy), confidence: value },
                None => Keypoint::default(),
            };
        }
        Ok(())
    }
}

/// The heatmap tensor does not have the size its description says.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("heatmap tensor holds {got} values, expected {expected} ({joints} joints of {width}x{height})")]
    Shape { expected: usize, got: usize, joints: usize, width: usize, height: usize },
}

/// Renders the Gaussian training target for a joint at `xy` (heatmap cells) with standard
/// deviation `sigma` cells into `out` (`width x height`, row-major). Shared so that training
/// targets and the decoder agree on the convention.
pub fn gaussian_into(out: &mut [f32], width: usize, height: usize, xy: [f32; 2], sigma: f32) {
    let inv = 1.0 / (2.0 * sigma * sigma);
    for (i, v) in out.iter_mut().take(width * height).enumerate() {
        let dx = (i % width) as f32 - xy[0];
        let dy = (i / width) as f32 - xy[1];
        *v = (-(dx * dx + dy * dy) * inv).exp();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f32; 2], b: [f32; 2], tol: f32) -> bool {
        (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
    }

    #[test]
    fn gaussian_peak_is_recovered_to_a_hundredth_of_a_cell() {
        let mut map = vec![0.0; 32 * 32];
        for &(x, y) in &[(10.3f32, 20.7f32), (5.5, 5.5), (16.0, 16.0), (30.2, 1.9)] {
            gaussian_into(&mut map, 32, 32, [x, y], 1.5);
            let (xy, v) = peak(&map, 32, 32).unwrap();
            assert!(close(xy, [x, y], 0.01), "{xy:?} vs {x},{y}");
            assert!(v > 0.8 && v <= 1.0, "peak value {v}");
        }
    }

    #[test]
    fn hand_computed_parabola_and_edge_cases() {
        // Values 1, 3, 2 around the peak.
        let map = [0.0, 1.0, 3.0, 2.0, 0.0];
        let (xy, v) = peak(&map, 5, 1).unwrap();
        // All three positive, so the log parabola: l=ln1, c=ln3, r=ln2 -> 0.5*(0-ln2)/(0-2ln3+ln2).
        let expect = 0.5 * (0.0 - 2.0f32.ln()) / (0.0 - 2.0 * 3.0f32.ln() + 2.0f32.ln());
        assert!((xy[0] - (2.0 + expect)).abs() < 1e-5, "{}", xy[0]);
        assert_eq!(v, 3.0);
        // A neighbour that is not positive: parabola through the raw values,
        // offset = 0.5 * (-1 - 2) / (-1 - 6 + 2) = 0.3.
        let (xy, _) = peak(&[-1.0, 3.0, 2.0], 3, 1).unwrap();
        assert!((xy[0] - 1.3).abs() < 1e-6, "{}", xy[0]);
        // A plateau is not refined past half a cell.
        let (xy, _) = peak(&[0.1, 1.0, 1.0], 3, 1).unwrap();
        assert!((xy[0] - 1.0).abs() <= 0.5);
        // Peak on the border is not refined on that axis.
        let (xy, _) = peak(&[5.0, 1.0, 0.0], 3, 1).unwrap();
        assert_eq!(xy, [0.0, 0.0]);
        assert!(peak(&[f32::NAN; 4], 2, 2).is_none());
        assert!(peak(&[], 0, 0).is_none());
    }

    #[test]
    fn square_crop_maps_edges_and_inverts() {
        // A 200 px square at (100, 50) resampled to 128: crop pixel edge -0.5 lands on frame edge 99.5.
        let t = CropTransform::square(100.0, 50.0, 200.0, 128, false);
        assert!(close(t.apply([-0.5, -0.5]), [99.5, 49.5], 1e-4));
        assert!(close(t.apply([127.5, 127.5]), [299.5, 249.5], 1e-4));
        let m = CropTransform::square(100.0, 50.0, 200.0, 128, true);
        assert!(close(m.apply([-0.5, -0.5]), [299.5, 49.5], 1e-4));
        assert!(close(m.apply([127.5, 0.0]), [99.5, m.apply([0.0, 0.0])[1]], 1e-4));
        let inv = t.inverse().unwrap();
        let p = [173.25, 88.5];
        assert!(close(t.apply(inv.apply(p)), p, 1e-3));
        let h = CropTransform::heatmap_to_input(32, 128);
        // Heatmap cell 0 covers input pixels 0..4, centre 1.5.
        assert!(close(h.apply([0.0, 0.0]), [1.5, 1.5], 1e-6));
        assert!(close(h.apply([31.0, 31.0]), [125.5, 125.5], 1e-6));
        let both = t.compose(&h);
        assert!(close(both.apply([3.0, 7.0]), t.apply(h.apply([3.0, 7.0])), 1e-4));
    }

    #[test]
    fn decode_maps_peaks_to_frame_pixels_and_rejects_bad_shapes() {
        let (w, h) = (32usize, 32usize);
        let mut maps = vec![0.0; 2 * w * h];
        gaussian_into(&mut maps[..w * h], w, h, [8.0, 4.0], 2.0);
        gaussian_into(&mut maps[w * h..], w, h, [20.25, 12.5], 2.0);
        let crop = CropTransform::square(100.0, 50.0, 256.0, 128, false);
        let hm = crop.compose(&CropTransform::heatmap_to_input(32, 128));
        let mut out = [Keypoint::default(); 2];
        let mut decoder = HeatmapDecoder::new(w, h, TARGET_SIGMA);
        decoder.decode_into(&maps, &hm, &mut out).unwrap();
        // Cell 8 -> input 33.5 -> frame 99.5 + 34 * 2 = 167.5; cell 4 -> input 17.5 -> 49.5 + 18*2 = 85.5.
        assert!(close(out[0].xy_px, [167.5, 85.5], 0.02), "{:?}", out[0]);
        assert!(close(out[1].xy_px, hm.apply([20.25, 12.5]), 0.05));
        assert!(out[1].confidence > 0.9);
        let err = decoder.decode_into(&maps[..100], &hm, &mut out).unwrap_err();
        assert!(err.to_string().contains("expected 2048"), "{err}");
    }

    #[test]
    fn smoothing_keeps_clean_peaks_and_ignores_a_lone_spike() {
        let mut decoder = HeatmapDecoder::new(32, 32, TARGET_SIGMA);
        let mut map = vec![0.0; 32 * 32];
        // Clean targets stay put, in the interior and near the borders alike.
        for &((x, y), tol) in &[
            ((10.3f32, 20.7f32), 0.01),
            ((16.0, 16.0), 0.01),
            ((7.6, 24.4), 0.01),
            ((30.2, 1.9), 0.01),
            ((0.7, 31.0), 0.01),
        ] {
            gaussian_into(&mut map, 32, 32, [x, y], TARGET_SIGMA);
            let (xy, v) = decoder.peak(&map).unwrap();
            assert!(close(xy, [x, y], tol), "{xy:?} vs {x},{y}");
            // The confidence is the raw map's value at the chosen cell, not the smoothed one.
            let cell = map[xy[1].round() as usize * 32 + xy[0].round() as usize];
            assert_eq!(v, cell);
        }
        // A ragged map: a weak blob at (20, 10) and a taller one-cell spike at (5, 5). The raw
        // peak takes the spike; the smoothed one the blob.
        gaussian_into(&mut map, 32, 32, [20.0, 10.0], 2.5);
        for v in map.iter_mut() {
            *v *= 0.6;
        }
        map[5 * 32 + 5] = 0.9;
        assert!(close(peak(&map, 32, 32).unwrap().0, [5.0, 5.0], 0.5));
        let (xy, v) = decoder.peak(&map).unwrap();
        assert!(close(xy, [20.0, 10.0], 0.05), "{xy:?}");
        assert!((v - 0.6).abs() < 1e-3, "{v}");
        // Non-finite values count as zero; a map of nothing finite has no peak.
        map[3] = f32::NAN;
        assert!(close(decoder.peak(&map).unwrap().0, [20.0, 10.0], 0.05));
        assert!(decoder.peak(&[f32::NAN; 1024]).is_none());
        assert!(decoder.peak(&map[..100]).is_none());
        // Sigma 0 is the raw decode.
        let mut raw = HeatmapDecoder::new(32, 32, 0.0);
        assert_eq!(raw.peak(&map).unwrap().0, peak(&map, 32, 32).unwrap().0);
    }
}
