//! Line plots as PNG without a plotting dependency: loss and validation curves, PCK curves.

use std::path::Path;

use image::{Rgb, RgbImage};

use super::{LogLine, read_log};

/// One named series of (x, y) points.
pub struct Series {
    pub name: String,
    pub points: Vec<(f32, f32)>,
    pub colour: [u8; 3],
}

pub const PALETTE: [[u8; 3]; 6] =
    [[31, 119, 180], [214, 39, 40], [44, 160, 44], [255, 127, 14], [148, 103, 189], [23, 190, 207]];

/// 3x5 digits for axis labels.
const DIGITS: [[u8; 5]; 11] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
    [0b000, 0b000, 0b000, 0b000, 0b010],
];

pub(crate) fn draw_text(img: &mut RgbImage, x: i32, y: i32, text: &str, colour: [u8; 3]) {
    let mut cx = x;
    for ch in text.chars() {
        let glyph = match ch {
            '0'..='9' => Some(DIGITS[(ch as u8 - b'0') as usize]),
            '.' => Some(DIGITS[10]),
            _ => None,
        };
        if let Some(g) = glyph {
            for (row, bits) in g.iter().enumerate() {
                for col in 0..3 {
                    if bits & (0b100 >> col) != 0 {
                        for s in 0..4 {
                            put(img, cx + col * 2 + s % 2, y + row as i32 * 2 + s / 2, colour);
                        }
                    }
                }
            }
        }
        cx += 8;
    }
}

pub(crate) fn put(img: &mut RgbImage, x: i32, y: i32, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

pub(crate) fn line(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), c: [u8; 3]) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for s in 0..=steps {
        let t = s as f32 / steps as f32;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        for d in 0..2 {
            put(img, x.round() as i32 + d, y.round() as i32, c);
            put(img, x.round() as i32, y.round() as i32 + d, c);
        }
    }
}

/// Plots the series into `path` (800x500 PNG), with axis ticks labelled by value and a
/// colour swatch per series in the top-right corner (the series order is the legend order).
pub fn line_plot(path: &Path, series: &[Series], y_range: Option<(f32, f32)>) -> Result<(), image::ImageError> {
    let (w, h) = (800u32, 500u32);
    let (l, r, t, b) = (70.0f32, 20.0f32, 20.0f32, 40.0f32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let pts = series.iter().flat_map(|s| s.points.iter()).filter(|p| p.0.is_finite() && p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if let Some((a, bb)) = y_range {
        (y0, y1) = (a, bb);
    }
    if x1 - x0 < 1e-9 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-9 {
        y1 = y0 + 1.0;
    }
    let px = |x: f32| l + (x - x0) / (x1 - x0) * (w as f32 - l - r);
    let py = |y: f32| h as f32 - b - (y - y0) / (y1 - y0) * (h as f32 - t - b);
    let grey = [200, 200, 200];
    for k in 0..=5 {
        let fy = y0 + (y1 - y0) * k as f32 / 5.0;
        line(&mut img, (l, py(fy)), (w as f32 - r, py(fy)), grey);
        draw_text(&mut img, 4, py(fy) as i32 - 5, &format_tick(fy), [0, 0, 0]);
        let fx = x0 + (x1 - x0) * k as f32 / 5.0;
        line(&mut img, (px(fx), t), (px(fx), h as f32 - b), grey);
        draw_text(&mut img, px(fx) as i32 - 12, h as i32 - b as i32 + 8, &format_tick(fx), [0, 0, 0]);
    }
    for (i, s) in series.iter().enumerate() {
        let mut prev: Option<(f32, f32)> = None;
        for &(x, y) in &s.points {
            if !(x.is_finite() && y.is_finite()) {
                continue;
            }
            let p = (px(x), py(y.clamp(y0, y1)));
            if let Some(q) = prev {
                line(&mut img, q, p, s.colour);
            }
            prev = Some(p);
        }
        for dy in 0..8 {
            for dx in 0..24 {
                put(&mut img, w as i32 - 50 + dx, 30 + i as i32 * 14 + dy, s.colour);
            }
        }
    }
    img.save(path)
}

fn format_tick(v: f32) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// `loss.png` (training loss, smoothed over 25 steps) and `val_pck.png` (validation PCK at
/// 5 px, with-object then without-object) beside the metrics log.
pub fn training_plots(dir: &Path, log: &Path) -> Result<(), image::ImageError> {
    let lines = read_log(log);
    let mut loss = Vec::new();
    let mut with = Vec::new();
    let mut without = Vec::new();
    for l in &lines {
        match l {
            LogLine::Train { step, loss: v, .. } => loss.push((*step as f32, *v)),
            LogLine::Val(v) => {
                with.push((v.step as f32, v.pck5_with_object));
                without.push((v.step as f32, v.pck5_without_object));
            }
        }
    }
    let smooth: Vec<(f32, f32)> = loss
        .iter()
        .enumerate()
        .map(|(i, &(x, _))| {
            let lo = i.saturating_sub(24);
            let n = (i - lo + 1) as f32;
            (x, loss[lo..=i].iter().map(|p| p.1).sum::<f32>() / n)
        })
        .collect();
    line_plot(&dir.join("loss.png"), &[Series { name: "loss".into(), points: smooth, colour: PALETTE[0] }], None)?;
    line_plot(
        &dir.join("val_pck.png"),
        &[
            Series { name: "with object".into(), points: with, colour: PALETTE[1] },
            Series { name: "without object".into(), points: without, colour: PALETTE[2] },
        ],
        Some((0.0, 1.0)),
    )
}
