//! Times the detector's box filter (`detector::fill_input_with`) beside the loop it replaced
//! (session 21's, kept here as the baseline), interleaved, one thread: `cargo bench -p
//! egograsp --bench fill`. Prints p50 / p95 per size and whether both give the same bits.

use egograsp::detector::{FillScratch, Letterbox, fill_input_with};
use egograsp::preprocess::{Normalisation, RgbView};
use std::time::Instant;

#[derive(Default)]
struct Session21 {
    row_sums: Vec<u32>,
    columns: Vec<(usize, usize)>,
}

/// Session 21's filter: row sums, then each input pixel's columns summed and divided.
fn fill_session21(
    frame: RgbView<'_>,
    lb: &Letterbox,
    input_w: usize,
    input_h: usize,
    norm: &Normalisation,
    out: &mut [f32],
    scratch: &mut Session21,
) {
    let plane = input_w * input_h;
    let stride = frame.width * 3;
    if out.len() < 3 * plane || frame.data.len() < stride * frame.height || frame.width == 0 {
        return;
    }
    for k in 0..3 {
        out[k * plane..(k + 1) * plane].fill(0.0);
    }
    // Frame pixel range [a, b) covering input column (or row) i.
    let span = |i: usize, off: f32, n: usize| -> (usize, usize) {
        let a = ((i as f32 - off) / lb.scale).ceil().max(0.0) as usize;
        let b = ((((i + 1) as f32 - off) / lb.scale).ceil().max(0.0) as usize).min(n);
        (a.min(n), b)
    };
    scratch.columns.clear();
    scratch.columns.extend((0..input_w).map(|x| span(x, lb.offset[0], frame.width)));
    scratch.row_sums.resize(stride, 0);
    let sums = &mut scratch.row_sums[..stride];
    for y in 0..input_h {
        let (y0, y1) = span(y, lb.offset[1], frame.height);
        if y1 <= y0 {
            continue;
        }
        sums.fill(0);
        for row in frame.data[y0 * stride..y1 * stride].chunks_exact(stride) {
            for (s, &p) in sums.iter_mut().zip(row) {
                *s += u32::from(p);
            }
        }
        for (x, &(x0, x1)) in scratch.columns.iter().enumerate() {
            if x1 <= x0 {
                continue;
            }
            let mut acc = [0u32; 3];
            for p in sums[x0 * 3..x1 * 3].chunks_exact(3) {
                acc[0] += p[0];
                acc[1] += p[1];
                acc[2] += p[2];
            }
            let n = ((y1 - y0) * (x1 - x0)) as f32;
            let i = y * input_w + x;
            for k in 0..3 {
                out[k * plane + i] = acc[k] as f32 / n * norm.scale[k] + norm.offset[k];
            }
        }
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let norm = Normalisation { scale: [0.0156; 3], offset: [-2.0; 3] };
    println!(
        "{:<26} {:>9} {:>9} {:>12} {:>12} {:>7} {:>6}",
        "frame -> input", "p50 ms", "p95 ms", "before p50", "before p95", "ratio", "bits"
    );
    for (w, h, iw, ih) in [(640, 480, 160, 128), (640, 480, 160, 120), (640, 480, 192, 144), (1280, 720, 160, 128)] {
        let data: Vec<u8> = (0..w * h * 3).map(|i| ((i * 2654435761usize) >> 7) as u8).collect();
        let frame = RgbView { data: &data, width: w, height: h };
        let lb = Letterbox::fit(w, h, iw, ih);
        let (mut now, mut before) = (vec![0f32; 3 * iw * ih], vec![0f32; 3 * iw * ih]);
        let (mut s_now, mut s_before) = (FillScratch::default(), Session21::default());
        let (mut t_now, mut t_before) = (Vec::new(), Vec::new());
        for _ in 0..600 {
            let t = Instant::now();
            fill_input_with(frame, &lb, iw, ih, &norm, &mut now, &mut s_now);
            t_now.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            fill_session21(frame, &lb, iw, ih, &norm, &mut before, &mut s_before);
            t_before.push(t.elapsed().as_secs_f64() * 1e3);
        }
        // The first 100 of each warm the caches and grow the buffers.
        let (mut a, mut b) = (t_now.split_off(100), t_before.split_off(100));
        a.sort_by(f64::total_cmp);
        b.sort_by(f64::total_cmp);
        let same = now.iter().zip(&before).all(|(x, y)| x.to_bits() == y.to_bits());
        println!(
            "{:<26} {:>9.3} {:>9.3} {:>12.3} {:>12.3} {:>7.2} {:>6}",
            format!("{w}x{h} -> {iw}x{ih}"),
            percentile(&a, 0.5),
            percentile(&a, 0.95),
            percentile(&b, 0.5),
            percentile(&b, 0.95),
            percentile(&a, 0.5) / percentile(&b, 0.5),
            if same { "same" } else { "differ" }
        );
    }
}
