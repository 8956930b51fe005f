//! ArUco marker detection in images, for the rig's calibration: adaptive threshold at a few
//! window sizes, dark connected components, their quads, sub-pixel corners from lines fitted
//! to edge points (through the lens model when the camera is known, so that a distorted edge
//! is straight where the line is fitted), bits read through the quad's homography and
//! identified in the dictionary.

use glam::{DMat3, DVec2, DVec3};
use image::GrayImage;

use crate::aruco::Dictionary;
use crate::camera::Intrinsics;

/// One marker found in an image.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    pub id: usize,
    /// Image pixels (pixel-centre convention), OpenCV order: the marker's top-left,
    /// top-right, bottom-right, bottom-left.
    pub corners_px: [DVec2; 4],
    /// Bits corrected by the dictionary.
    pub hamming: u32,
}

/// Detector settings.
#[derive(Debug, Clone)]
pub struct DetectorParams {
    /// Half-widths (px) of the local-mean windows tried; each finds the markers whose cells
    /// are about its size.
    pub window_radii: Vec<usize>,
    /// A pixel is dark below its local mean minus this (grey levels).
    pub threshold_offset: f32,
    /// Smallest marker side (px) considered.
    pub min_side_px: f64,
    /// Share of the dictionary's maxCorrectionBits that may be corrected (OpenCV's
    /// errorCorrectionRate, 0.6 by default): fewer corrections, fewer false ids in clutter.
    pub error_correction_rate: f64,
}

impl Default for DetectorParams {
    fn default() -> Self {
        DetectorParams {
            window_radii: vec![3, 6, 12, 24],
            threshold_offset: 7.0,
            min_side_px: 16.0,
            error_correction_rate: 0.6,
        }
    }
}

/// Lens mapping between pixels and the undistorted normalised plane; identity (pixels) when
/// no camera is given.
struct Lens<'a>(Option<&'a Intrinsics>);

impl Lens<'_> {
    fn undistort(&self, p: DVec2) -> DVec2 {
        match self.0 {
            Some(k) => k.pixel_to_normalised(p),
            None => p,
        }
    }
    fn distort(&self, n: DVec2) -> DVec2 {
        match self.0 {
            Some(k) => k.distort_to_pixel(n),
            None => n,
        }
    }
}

/// Finds the markers of `dict` in `gray`. With `intrinsics` the edges are straightened
/// through the camera's distortion before the lines are fitted.
pub fn detect(
    gray: &GrayImage,
    dict: &Dictionary,
    intrinsics: Option<&Intrinsics>,
    params: &DetectorParams,
) -> Vec<Detection> {
    let (w, h) = (gray.width() as usize, gray.height() as usize);
    if w < 8 || h < 8 {
        return Vec::new();
    }
    let lens = Lens(intrinsics);
    let integral = integral_image(gray);
    let max_bits = (f64::from(dict.max_correction_bits) * params.error_correction_rate).floor() as u32;
    let mut found: Vec<Detection> = Vec::new();
    for &radius in &params.window_radii {
        let dark = threshold(gray, &integral, radius, params.threshold_offset);
        for quad in candidate_quads(&dark, w, h, params.min_side_px) {
            // A marker found at an earlier window size is not refined and read again.
            let centre = quad.iter().copied().sum::<DVec2>() / 4.0;
            let side = (quad[0] - quad[2]).length();
            if found.iter().any(|f| (f.corners_px.iter().copied().sum::<DVec2>() / 4.0 - centre).length() < 0.1 * side)
            {
                continue;
            }
            let Some(corners) = refine_corners(gray, &quad, &lens, dict.size) else { continue };
            let Some(det) = read_marker(gray, &corners, &lens, dict, max_bits) else { continue };
            let centre = det.corners_px.iter().copied().sum::<DVec2>() / 4.0;
            let side = (det.corners_px[0] - det.corners_px[2]).length();
            let same = found.iter().position(|f| {
                f.id == det.id && (f.corners_px.iter().copied().sum::<DVec2>() / 4.0 - centre).length() < 0.25 * side
            });
            match same {
                Some(i) if found[i].hamming <= det.hamming => {}
                Some(i) => found[i] = det,
                None => found.push(det),
            }
        }
    }
    found.sort_by_key(|d| d.id);
    found
}

/// Summed-area table in u32 with wrapping adds: any window sum (at most 255 x the window's
/// area) is far below 2³², so differences of wrapped entries are exact, and the table is half
/// the memory traffic of u64.
fn integral_image(gray: &GrayImage) -> Vec<u32> {
    let (w, h) = (gray.width() as usize, gray.height() as usize);
    let mut s = vec![0u32; (w + 1) * (h + 1)];
    let px = gray.as_raw();
    for y in 0..h {
        let mut row = 0u32;
        let (above, below) = s.split_at_mut((y + 1) * (w + 1));
        let above = &above[y * (w + 1)..];
        let below = &mut below[..w + 1];
        for x in 0..w {
            row = row.wrapping_add(u32::from(px[y * w + x]));
            below[x + 1] = above[x + 1].wrapping_add(row);
        }
    }
    s
}

/// Dark where the pixel is below its local mean minus `offset`, compared in integers
/// (v + offset) · area < sum, with the offset in sixteenths of a grey level. Interior pixels
/// (the whole window inside the image) take a loop without clamping.
fn threshold(gray: &GrayImage, integral: &[u32], radius: usize, offset: f32) -> Vec<bool> {
    let (w, h) = (gray.width() as usize, gray.height() as usize);
    let mut dark = vec![false; w * h];
    let off16 = (offset.max(0.0) * 16.0).round() as u64;
    // The products below fit in u32 for windows up to 2r + 1 = 255 (255 · 16 · area).
    let side = 2 * radius + 1;
    let fits = (side * side) as u64 * (255 * 16 + off16) < u64::from(u32::MAX);
    let px = gray.as_raw();
    let stride = w + 1;
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(radius), (y + radius + 1).min(h));
        let (r0, r1) = (y0 * stride, y1 * stride);
        let row = &px[y * w..(y + 1) * w];
        let out = &mut dark[y * w..(y + 1) * w];
        let sum_at = |x0: usize, x1: usize| -> u32 {
            integral[r1 + x1]
                .wrapping_add(integral[r0 + x0])
                .wrapping_sub(integral[r0 + x1])
                .wrapping_sub(integral[r1 + x0])
        };
        let clamped = |x: usize| -> bool {
            let (x0, x1) = (x.saturating_sub(radius), (x + radius + 1).min(w));
            let sum = u64::from(sum_at(x0, x1));
            let area = ((y1 - y0) * (x1 - x0)) as u64;
            (u64::from(row[x]) * 16 + off16) * area < sum * 16
        };
        if !fits || w <= 2 * radius + 1 {
            for (x, o) in out.iter_mut().enumerate() {
                *o = clamped(x);
            }
            continue;
        }
        let (lo, hi) = (radius, w - radius - 1);
        for x in (0..lo).chain(hi + 1..w) {
            out[x] = clamped(x);
        }
        let area = ((y1 - y0) * side) as u32;
        let off = off16 as u32;
        let top = &integral[r0..r0 + stride];
        let bottom = &integral[r1..r1 + stride];
        // Zipped slices: no bounds checks in the loop, so it vectorises.
        let n = hi - lo + 1;
        let (x0, x1) = (lo - radius, lo + radius + 1);
        let windows = bottom[x1..x1 + n]
            .iter()
            .zip(&top[x0..x0 + n])
            .zip(&top[x1..x1 + n])
            .zip(&bottom[x0..x0 + n])
            .zip(&row[lo..lo + n]);
        for (o, ((((&br, &tl), &tr), &bl), &v)) in out[lo..lo + n].iter_mut().zip(windows) {
            let sum = br.wrapping_add(tl).wrapping_sub(tr).wrapping_sub(bl);
            *o = (u32::from(v) * 16 + off) * area < sum.wrapping_mul(16);
        }
    }
    dark
}

/// Quads (four corners around, image order with positive shoelace area, i.e. clockwise on
/// screen) bounding the dark components that could be markers.
fn candidate_quads(dark: &[bool], w: usize, h: usize, min_side: f64) -> Vec<[DVec2; 4]> {
    let mut seen = vec![false; w * h];
    let mut quads = Vec::new();
    // Pixel coordinates ride on the stack: no division per pixel to recover them.
    let mut stack: Vec<(u32, u32)> = Vec::new();
    let mut boundary = Vec::new();
    for start in 0..w * h {
        if !dark[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(((start % w) as u32, (start / w) as u32));
        boundary.clear();
        let (mut touches_edge, mut count) = (false, 0usize);
        let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (usize::MAX, 0, usize::MAX, 0);
        while let Some((x, y)) = stack.pop() {
            let (x, y) = (x as usize, y as usize);
            count += 1;
            x_lo = x_lo.min(x);
            x_hi = x_hi.max(x);
            y_lo = y_lo.min(y);
            y_hi = y_hi.max(y);
            let k = y * w + x;
            let mut on_boundary = x == 0 || y == 0 || x + 1 == w || y + 1 == h;
            touches_edge |= on_boundary;
            for (ok, n, nx, ny) in [
                (x > 0, k.wrapping_sub(1), x.wrapping_sub(1), y),
                (x + 1 < w, k + 1, x + 1, y),
                (y > 0, k.wrapping_sub(w), x, y.wrapping_sub(1)),
                (y + 1 < h, k + w, x, y + 1),
            ] {
                if !ok {
                    continue;
                }
                if !dark[n] {
                    on_boundary = true;
                } else if !seen[n] {
                    seen[n] = true;
                    stack.push((nx as u32, ny as u32));
                }
            }
            if on_boundary {
                boundary.push(DVec2::new(x as f64, y as f64));
            }
        }
        let (bw, bh) = ((x_hi - x_lo + 1) as f64, (y_hi - y_lo + 1) as f64);
        if touches_edge
            || bw.max(bh) < min_side
            || count < (2.0 * min_side) as usize
            || bw > 0.9 * w as f64
            || bh > 0.9 * h as f64
        {
            continue;
        }
        let hull = convex_hull(&mut boundary);
        if let Some(q) = quad_of_hull(&hull, min_side) {
            quads.push(q);
        }
    }
    quads
}

fn cross(o: DVec2, a: DVec2, b: DVec2) -> f64 {
    (a - o).perp_dot(b - o)
}

/// Andrew's monotone chain; sorts `pts`.
fn convex_hull(pts: &mut [DVec2]) -> Vec<DVec2> {
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let mut hull: Vec<DVec2> = Vec::with_capacity(pts.len() / 2 + 2);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &DVec2>> =
            if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

fn polygon_area(p: &[DVec2]) -> f64 {
    0.5 * (0..p.len()).map(|i| p[i].perp_dot(p[(i + 1) % p.len()])).sum::<f64>()
}

/// The hull's four extreme points (its diameter, then the farthest point on each side of
/// it), if the hull is close to that quadrilateral.
fn quad_of_hull(hull: &[DVec2], min_side: f64) -> Option<[DVec2; 4]> {
    if hull.len() < 4 {
        return None;
    }
    let (mut ia, mut ic, mut best) = (0, 0, 0.0);
    for i in 0..hull.len() {
        for j in i + 1..hull.len() {
            let d = (hull[i] - hull[j]).length_squared();
            if d > best {
                (ia, ic, best) = (i, j, d);
            }
        }
    }
    let (a, c) = (hull[ia], hull[ic]);
    let (mut b, mut d) = (None::<(f64, DVec2)>, None::<(f64, DVec2)>);
    for &p in hull {
        let s = cross(a, c, p);
        if s > 0.0 && b.is_none_or(|(v, _)| s > v) {
            b = Some((s, p));
        }
        if s < 0.0 && d.is_none_or(|(v, _)| -s > v) {
            d = Some((-s, p));
        }
    }
    let mut q = [a, b?.1, c, d?.1];
    if polygon_area(&q) < 0.0 {
        q.swap(1, 3);
    }
    let hull_area = polygon_area(hull).abs();
    let quad_area = polygon_area(&q);
    if quad_area < 0.9 * hull_area || (0..4).any(|i| (q[i] - q[(i + 1) % 4]).length() < 0.5 * min_side) {
        return None;
    }
    Some(q)
}

fn sample(gray: &GrayImage, p: DVec2) -> Option<f64> {
    let (w, h) = (gray.width() as i64, gray.height() as i64);
    let (x0, y0) = (p.x.floor() as i64, p.y.floor() as i64);
    if x0 < 0 || y0 < 0 || x0 + 1 >= w || y0 + 1 >= h {
        return None;
    }
    let (fx, fy) = (p.x - x0 as f64, p.y - y0 as f64);
    let px = |x: i64, y: i64| f64::from(gray.as_raw()[(y * w + x) as usize]);
    Some(
        px(x0, y0) * (1.0 - fx) * (1.0 - fy)
            + px(x0 + 1, y0) * fx * (1.0 - fy)
            + px(x0, y0 + 1) * (1.0 - fx) * fy
            + px(x0 + 1, y0 + 1) * fx * fy,
    )
}

/// A line `n · p = c` fitted by total least squares.
fn fit_line(points: &[DVec2]) -> Option<(DVec2, f64)> {
    if points.len() < 4 {
        return None;
    }
    let m = points.iter().copied().sum::<DVec2>() / points.len() as f64;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let d = *p - m;
        sxx += d.x * d.x;
        sxy += d.x * d.y;
        syy += d.y * d.y;
    }
    // The normal is the eigenvector of the smaller eigenvalue of the scatter matrix.
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let n = DVec2::new(-angle.sin(), angle.cos());
    Some((n, n.dot(m)))
}

fn intersect(l1: (DVec2, f64), l2: (DVec2, f64)) -> Option<DVec2> {
    let det = l1.0.perp_dot(l2.0);
    if det.abs() < 1e-12 {
        return None;
    }
    Some(DVec2::new(l1.1 * l2.0.y - l2.1 * l1.0.y, l1.0.x * l2.1 - l2.0.x * l1.1) / det)
}

/// Sub-pixel corners: along each side, the edge is where the intensity profile across it
/// crosses halfway between the marker's black and the surround's white (robust to blur and
/// to the aliasing of a one-sample-per-pixel image, which averages out along the side);
/// lines fitted to those points in the undistorted plane meet at the corners.
fn refine_corners(gray: &GrayImage, quad: &[DVec2; 4], lens: &Lens<'_>, bits: usize) -> Option<[DVec2; 4]> {
    let centre = quad.iter().copied().sum::<DVec2>() / 4.0;
    let mut lines = Vec::with_capacity(4);
    for i in 0..4 {
        let (p, q) = (quad[i], quad[(i + 1) % 4]);
        let len = (q - p).length();
        let dir = (q - p) / len;
        let mut normal = dir.perp();
        if normal.dot(0.5 * (p + q) - centre) < 0.0 {
            normal = -normal;
        }
        // Stay within a cell of the border so the inner cells' edges are not taken.
        let cell = len / (bits + 2) as f64;
        let reach = (0.6 * cell).clamp(1.5, 4.0);
        let steps = (len as usize).max(8);
        let mut points = Vec::with_capacity(steps);
        for s in 0..=steps {
            let t = 0.1 + 0.8 * s as f64 / steps as f64;
            let base = p + (q - p) * t;
            let n_samples = (2.0 * reach / 0.25) as usize + 1;
            let mut profile = Vec::with_capacity(n_samples);
            for k in 0..n_samples {
                let o = -reach + 0.25 * k as f64;
                match sample(gray, base + normal * o) {
                    Some(v) => profile.push((o, v)),
                    None => break,
                }
            }
            if profile.len() < n_samples {
                continue;
            }
            let lo = profile.iter().map(|s| s.1).fold(f64::MAX, f64::min);
            let hi = profile.iter().map(|s| s.1).fold(f64::MIN, f64::max);
            if hi - lo < 20.0 {
                continue;
            }
            let mid = 0.5 * (lo + hi);
            // The last dark-to-bright crossing going outward.
            let mut at = None;
            for k in 1..profile.len() {
                let (a, b) = (profile[k - 1], profile[k]);
                if a.1 < mid && b.1 >= mid {
                    at = Some(a.0 + (mid - a.1) / (b.1 - a.1) * (b.0 - a.0));
                }
            }
            if let Some(o) = at {
                points.push(lens.undistort(base + normal * o));
            }
        }
        if points.len() < steps / 3 {
            return None;
        }
        lines.push(fit_line(&points)?);
    }
    let mut out = [DVec2::ZERO; 4];
    for i in 0..4 {
        out[i] = lens.distort(intersect(lines[(i + 3) % 4], lines[i])?);
    }
    // Refinement should move corners by a fraction of a cell, not jump to another corner.
    let side = (quad[0] - quad[2]).length();
    if (0..4).any(|i| (out[i] - quad[i]).length() > 0.15 * side) {
        return None;
    }
    Some(out)
}

/// The homography taking the unit square's corners (0,0), (1,0), (1,1), (0,1) to `q`.
fn square_to_quad(q: &[DVec2; 4]) -> Option<DMat3> {
    // Heckbert's closed form.
    let (p0, p1, p2, p3) = (q[0], q[1], q[2], q[3]);
    let s = p0 - p1 + p2 - p3;
    let (d1, d2) = (p1 - p2, p3 - p2);
    let den = d1.perp_dot(d2);
    if den.abs() < 1e-12 {
        return None;
    }
    let g = s.perp_dot(d2) / den;
    let h = d1.perp_dot(s) / den;
    Some(DMat3::from_cols(
        DVec3::new(p1.x - p0.x + g * p1.x, p1.y - p0.y + g * p1.y, g),
        DVec3::new(p3.x - p0.x + h * p3.x, p3.y - p0.y + h * p3.y, h),
        DVec3::new(p0.x, p0.y, 1.0),
    ))
}

/// Reads the (size + 2)² cells through the quad (in the undistorted plane, so the cells
/// follow the lens), checks the black border and identifies the inner bits.
fn read_marker(
    gray: &GrayImage,
    corners: &[DVec2; 4],
    lens: &Lens<'_>,
    dict: &Dictionary,
    max_bits: u32,
) -> Option<Detection> {
    let n = dict.size;
    let cells = n + 2;
    let plane: [DVec2; 4] = std::array::from_fn(|i| lens.undistort(corners[i]));
    let hmat = square_to_quad(&plane)?;
    let mut means = vec![0.0f64; cells * cells];
    for row in 0..cells {
        for col in 0..cells {
            let mut acc = 0.0;
            for sy in 0..3 {
                for sx in 0..3 {
                    let u = (col as f64 + 0.35 + 0.15 * sx as f64) / cells as f64;
                    let v = (row as f64 + 0.35 + 0.15 * sy as f64) / cells as f64;
                    let p = hmat * DVec3::new(u, v, 1.0);
                    acc += sample(gray, lens.distort(DVec2::new(p.x / p.z, p.y / p.z)))?;
                }
            }
            means[row * cells + col] = acc / 9.0;
        }
    }
    let lo = means.iter().copied().fold(f64::MAX, f64::min);
    let hi = means.iter().copied().fold(f64::MIN, f64::max);
    if hi - lo < 30.0 {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let border_ok = (0..cells).all(|i| {
        [means[i], means[(cells - 1) * cells + i], means[i * cells], means[i * cells + cells - 1]]
            .iter()
            .all(|&m| m < mid)
    });
    if !border_ok {
        return None;
    }
    let bits: Vec<bool> = (0..n * n).map(|k| means[(k / n + 1) * cells + k % n + 1] >= mid).collect();
    let (id, rotation, hamming) = dict.identify_within(&bits, max_bits)?;
    // The stored marker appears turned `rotation` times anticlockwise: its top-left corner
    // sits that many places back in the sampled order.
    let k = (4 - rotation % 4) % 4;
    Some(Detection { id, corners_px: std::array::from_fn(|i| corners[(k + i) % 4]), hamming })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aruco::DictionaryName;

    /// A marker drawn axis-aligned with a white margin, cells of `cell` px, at an offset.
    fn drawn(dict: &Dictionary, id: usize, cell: u32, offset: (u32, u32)) -> GrayImage {
        let m = dict.render(id, cell as usize).unwrap();
        let mut img = GrayImage::from_pixel(m.width() + 2 * offset.0, m.height() + 2 * offset.1, image::Luma([230]));
        image::imageops::overlay(&mut img, &m, offset.0 as i64, offset.1 as i64);
        img
    }

    #[test]
    fn finds_a_drawn_marker_with_its_corners_and_id() {
        let dict = DictionaryName::Dict4x4_50.dictionary();
        let img = drawn(&dict, 7, 10, (30, 20));
        let found = detect(&img, &dict, None, &DetectorParams::default());
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!((found[0].id, found[0].hamming), (7, 0));
        // The marker spans pixels 30..90 x 20..80: its outer corners are at the pixel edges.
        let want = [(29.5, 19.5), (89.5, 19.5), (89.5, 79.5), (29.5, 79.5)];
        for (c, w) in found[0].corners_px.iter().zip(want) {
            assert!((c.x - w.0).abs() < 0.05 && (c.y - w.1).abs() < 0.05, "{c} vs {w:?}");
        }
    }

    #[test]
    fn corner_order_follows_the_marker_when_it_is_turned() {
        let dict = DictionaryName::Dict6x6_250.dictionary();
        let img = drawn(&dict, 100, 8, (25, 25));
        let turned = image::imageops::rotate90(&img);
        let a = detect(&img, &dict, None, &DetectorParams::default());
        let b = detect(&turned, &dict, None, &DetectorParams::default());
        assert_eq!((a.len(), b.len()), (1, 1));
        assert_eq!((a[0].id, b[0].id), (100, 100));
        // rotate90 is clockwise: (x, y) -> (h - 1 - y, x).
        let h = img.height() as f64;
        for i in 0..4 {
            let p = a[0].corners_px[i];
            let q = DVec2::new(h - 1.0 - p.y, p.x);
            assert!((b[0].corners_px[i] - q).length() < 0.05, "corner {i}: {} vs {q}", b[0].corners_px[i]);
        }
    }

    #[test]
    fn nothing_in_noise_or_blank_images() {
        let dict = DictionaryName::Dict4x4_50.dictionary();
        let mut rng = crate::rng::Rng::derive(3, 0);
        let noise = GrayImage::from_fn(200, 150, |_, _| image::Luma([(rng.f64() * 255.0) as u8]));
        assert!(detect(&noise, &dict, None, &DetectorParams::default()).is_empty());
        let blank = GrayImage::from_pixel(64, 64, image::Luma([128]));
        assert!(detect(&blank, &dict, None, &DetectorParams::default()).is_empty());
    }
}
