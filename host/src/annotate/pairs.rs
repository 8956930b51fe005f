//! Pair QA: did the hand stay still between the two sets of a pair? The two images are
//! compared where the hand is (the no-object image's hand mask) and the object was not (the
//! with-object image's object mask, grown by a margin): the share of those pixels whose grey
//! level changed is the score, and a pair over the threshold is rejected.

use image::{GrayImage, RgbImage};

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PairScore {
    /// Share of the compared pixels whose grey level changed by more than `CHANGE_LEVELS`.
    pub changed_share: f64,
    pub compared_px: usize,
    pub accepted: bool,
}

/// A pixel counts as changed above this many grey levels (sensor noise stays below it).
pub const CHANGE_LEVELS: i32 = 24;
/// Pairs whose hand region changed over this share are rejected. Chosen from
/// `annotate bench-pairs --pairs 200` (docs/annotation.md): rendered still pairs (sensor noise
/// only) score 0.0000, pairs with the hand moved 5 mm score 0.0074 at least (median 0.077);
/// 0.03, tried first, let 18 of 200 moved pairs through (those moved along the line of sight).
/// A real still hand is less still than a render: the threshold is derived from synthetic
/// pairs only, and a 1 mm move (median 0.014) is rejected too.
pub const MAX_CHANGED_SHARE: f64 = 0.006;
/// Pixels around the object left out of the comparison (its shadow and edge).
pub const OBJECT_MARGIN_PX: i64 = 4;
/// The chroma-key green of the benchmark's screen (linear RGB of the renderer).
pub const GREEN_SCREEN: [f32; 3] = [0.1, 0.65, 0.15];

/// Scores a pair: `with_object` and `without_object` images of one size, the hand mask of
/// the no-object image and the object mask of the with-object one (non-zero = inside).
pub fn stillness(
    with_object: &RgbImage,
    without_object: &RgbImage,
    hand_mask_without: &GrayImage,
    object_mask_with: &GrayImage,
) -> Option<PairScore> {
    let (w, h) = with_object.dimensions();
    if without_object.dimensions() != (w, h)
        || hand_mask_without.dimensions() != (w, h)
        || object_mask_with.dimensions() != (w, h)
    {
        return None;
    }
    // The object mask grown by the margin (a separable max filter).
    let (wi, hi) = (w as i64, h as i64);
    let mut rows = vec![false; (w * h) as usize];
    for y in 0..hi {
        for x in 0..wi {
            rows[(y * wi + x) as usize] = (x - OBJECT_MARGIN_PX..=x + OBJECT_MARGIN_PX)
                .any(|xx| xx >= 0 && xx < wi && object_mask_with.get_pixel(xx as u32, y as u32)[0] > 0);
        }
    }
    let near_object = |x: i64, y: i64| {
        (y - OBJECT_MARGIN_PX..=y + OBJECT_MARGIN_PX).any(|yy| yy >= 0 && yy < hi && rows[(yy * wi + x) as usize])
    };
    let grey = |p: &image::Rgb<u8>| (i32::from(p[0]) * 299 + i32::from(p[1]) * 587 + i32::from(p[2]) * 114) / 1000;
    let (mut compared, mut changed) = (0usize, 0usize);
    for y in 0..hi {
        for x in 0..wi {
            if hand_mask_without.get_pixel(x as u32, y as u32)[0] == 0 || near_object(x, y) {
                continue;
            }
            compared += 1;
            let a = grey(with_object.get_pixel(x as u32, y as u32));
            let b = grey(without_object.get_pixel(x as u32, y as u32));
            if (a - b).abs() > CHANGE_LEVELS {
                changed += 1;
            }
        }
    }
    let share = if compared == 0 { 1.0 } else { changed as f64 / compared as f64 };
    Some(PairScore {
        changed_share: share,
        compared_px: compared,
        accepted: compared > 0 && share <= MAX_CHANGED_SHARE,
    })
}

/// The masks of a pair captured on a green screen, from the images alone: the hand (and
/// anything else before the screen) in the no-object image is what is not screen; the object
/// in the with-object image is what is not screen there but screen without it (the object over
/// the backdrop), together with every changed pixel connected to that (the object over the
/// hand). A hand that moved changes thin slivers along its outline, not connected to the
/// object, so they stay in the comparison. Returns (hand mask of the no-object image, object
/// mask of the with-object image, share of screen pixels in the no-object image); None for
/// images of different sizes.
pub fn keyed_masks(with_object: &RgbImage, without_object: &RgbImage) -> Option<(GrayImage, GrayImage, f64)> {
    use crate::train::sample::is_green_screen;
    let (w, h) = with_object.dimensions();
    if without_object.dimensions() != (w, h) {
        return None;
    }
    let n = (w * h) as usize;
    let grey = |p: &image::Rgb<u8>| (i32::from(p[0]) * 299 + i32::from(p[1]) * 587 + i32::from(p[2]) * 114) / 1000;
    let mut screen_without = vec![false; n];
    let mut seed = vec![false; n];
    let mut changed = vec![false; n];
    for (i, (a, b)) in with_object.pixels().zip(without_object.pixels()).enumerate() {
        screen_without[i] = is_green_screen(b.0);
        seed[i] = screen_without[i] && !is_green_screen(a.0);
        changed[i] = (grey(a) - grey(b)).abs() > CHANGE_LEVELS;
    }
    // Flood fill from the seeds through changed pixels (4-neighbours).
    let mut object = vec![false; n];
    let mut stack: Vec<usize> = (0..n).filter(|&i| seed[i]).collect();
    for &i in &stack {
        object[i] = true;
    }
    while let Some(i) = stack.pop() {
        let (x, y) = ((i % w as usize) as i64, (i / w as usize) as i64);
        for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= i64::from(w) || ny >= i64::from(h) {
                continue;
            }
            let j = (ny * i64::from(w) + nx) as usize;
            if !object[j] && (changed[j] || seed[j]) {
                object[j] = true;
                stack.push(j);
            }
        }
    }
    let to_mask =
        |v: &[bool]| GrayImage::from_fn(w, h, |x, y| image::Luma([if v[(y * w + x) as usize] { 255 } else { 0 }]));
    let hand: Vec<bool> = screen_without.iter().map(|s| !s).collect();
    let screen_share = screen_without.iter().filter(|&&s| s).count() as f64 / n.max(1) as f64;
    Some((to_mask(&hand), to_mask(&object), screen_share))
}

/// A pair scored from its images alone on a green screen (`keyed_masks`, then `stillness`).
pub fn stillness_keyed(with_object: &RgbImage, without_object: &RgbImage) -> Option<(PairScore, f64)> {
    let (hand, object, screen) = keyed_masks(with_object, without_object)?;
    Some((stillness(with_object, without_object, &hand, &object)?, screen))
}

/// The onion-skin aid: `previous` (the first set of a pair) blended at `alpha` over the live
/// view, so that the hand can be put back where it was. Images of different sizes give the
/// live view unchanged.
pub fn onion_skin(previous: &RgbImage, live: &RgbImage, alpha: f32) -> RgbImage {
    if previous.dimensions() != live.dimensions() {
        return live.clone();
    }
    let mut out = live.clone();
    for (o, p) in out.pixels_mut().zip(previous.pixels()) {
        for c in 0..3 {
            o[c] = (alpha * f32::from(p[c]) + (1.0 - alpha) * f32::from(o[c])).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// Renders `pairs` synthetic pairs twice, once with the hand still and once moved by
/// `moved_mm` in a random direction between the sets, and scores them all: (still scores,
/// moved scores).
pub fn pair_benchmark(pairs: usize, seed: u64, size: u32, moved_mm: f64) -> (Vec<PairScore>, Vec<PairScore>) {
    pair_benchmark_with(pairs, seed, size, moved_mm, false)
}

/// `pair_benchmark` on a green screen with the masks keyed from the images (`keyed`: what a
/// capture has) instead of the renderer's.
pub fn pair_benchmark_with(
    pairs: usize,
    seed: u64,
    size: u32,
    moved_mm: f64,
    keyed: bool,
) -> (Vec<PairScore>, Vec<PairScore>) {
    use crate::hand::HandGeometry;
    use crate::render::Renderer;
    use crate::rng::Rng;
    use crate::synth::scene::{degrade, sample_moment};
    use glam::DVec3;
    use rayon::prelude::*;
    let results: Vec<(PairScore, PairScore)> = (0..pairs)
        .into_par_iter()
        .filter_map(|i| {
            let geometry = HandGeometry::default();
            let mut rng = Rng::derive(seed ^ 0x9A1E, i as u64);
            let mut moment = sample_moment(&geometry, None, &mut rng);
            if keyed {
                moment.background = crate::render::Background::Colour(GREEN_SCREEN);
            }
            let renderer = Renderer::new(moment.crop_camera(size, size));
            let mut with = renderer.render(&moment.scene(true));
            let mut still = renderer.render(&moment.scene(false));
            let dir = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize_or_zero();
            let mut moved_moment = moment.clone();
            for j in &mut moved_moment.joints_mm {
                *j += dir * moved_mm;
            }
            let mut moved = renderer.render(&moved_moment.scene(false));
            // Each image its own sensor noise, as two captures have.
            let mut noise = Rng::derive(seed ^ 0x5EED, i as u64);
            for img in [&mut with.rgb, &mut still.rgb, &mut moved.rgb] {
                degrade(img, 2.0, false, &mut noise);
            }
            if keyed {
                return Some((stillness_keyed(&with.rgb, &still.rgb)?.0, stillness_keyed(&with.rgb, &moved.rgb)?.0));
            }
            Some((
                stillness(&with.rgb, &still.rgb, &still.hand_mask, &with.object_mask)?,
                stillness(&with.rgb, &moved.rgb, &moved.hand_mask, &with.object_mask)?,
            ))
        })
        .collect();
    results.into_iter().unzip()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn still_pairs_pass_and_moved_pairs_are_rejected() {
        let (still, moved) = pair_benchmark(12, 3, 160, 5.0);
        assert_eq!((still.len(), moved.len()), (12, 12));
        let worst_still = still.iter().map(|s| s.changed_share).fold(0.0, f64::max);
        let best_moved = moved.iter().map(|s| s.changed_share).fold(1.0, f64::min);
        assert!(still.iter().all(|s| s.accepted), "still: worst {worst_still}");
        assert!(moved.iter().all(|s| !s.accepted), "moved: best {best_moved}");
        // Sizes that differ are not a pair.
        let a = RgbImage::new(8, 8);
        assert!(stillness(&a, &RgbImage::new(8, 9), &GrayImage::new(8, 8), &GrayImage::new(8, 8)).is_none());
    }
}
