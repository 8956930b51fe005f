//! Camera pixels into the RGB frame buffer: YUYV (4:2:2) conversion, MJPEG decoding and the
//! profile's rotation and flips, all writing into buffers allocated once.
//!
//! The conversion is BT.601 limited range in 16.16 fixed point, the colour space UVC cameras
//! deliver YUYV in; JPEG frames are full-range (JFIF) and decoded by zune-jpeg (through
//! `image`), whose output the decoder copies into the frame buffer.

use crate::source::FrameBuf;

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum PixelError {
    #[error("frame has {got} bytes, {want} expected for {width}x{height} {format}")]
    Size { got: usize, want: usize, width: usize, height: usize, format: &'static str },
    #[error("JPEG frame does not decode: {0}")]
    Jpeg(String),
    #[error("JPEG frame is {got_w}x{got_h}, the stream is {width}x{height}")]
    JpegSize { got_w: usize, got_h: usize, width: usize, height: usize },
}

#[inline]
fn clamp_u8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// One YUV → RGB conversion (BT.601, limited range: Y 16..235, Cb/Cr 16..240).
#[inline]
pub fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = (i32::from(y) - 16) * 76_309; // 1.164 * 65536
    let d = i32::from(u) - 128;
    let e = i32::from(v) - 128;
    let r = (c + 104_597 * e + 32_768) >> 16; // 1.596
    let g = (c - 25_675 * d - 53_279 * e + 32_768) >> 16; // 0.392, 0.813
    let b = (c + 132_201 * d + 32_768) >> 16; // 2.017
    [clamp_u8(r), clamp_u8(g), clamp_u8(b)]
}

/// Packed YUYV (Y0 U Y1 V per pixel pair) into packed RGB8; `out` must hold w*h*3 bytes.
/// `stride` is the source's bytes per line (V4L2 `bytesperline`, at least `2 * width`).
pub fn yuyv_to_rgb(src: &[u8], width: usize, height: usize, stride: usize, out: &mut [u8]) -> Result<(), PixelError> {
    let stride = stride.max(2 * width);
    let want = if height == 0 { 0 } else { stride * (height - 1) + 2 * width };
    if src.len() < want || !width.is_multiple_of(2) {
        return Err(PixelError::Size { got: src.len(), want, width, height, format: "YUYV" });
    }
    if out.len() < width * height * 3 {
        return Err(PixelError::Size { got: out.len(), want: width * height * 3, width, height, format: "RGB" });
    }
    for y in 0..height {
        let line = &src[y * stride..y * stride + 2 * width];
        let row = &mut out[y * width * 3..(y + 1) * width * 3];
        for (quad, px) in line.chunks_exact(4).zip(row.chunks_exact_mut(6)) {
            let (y0, u, y1, v) = (quad[0], quad[1], quad[2], quad[3]);
            px[..3].copy_from_slice(&yuv_to_rgb(y0, u, v));
            px[3..].copy_from_slice(&yuv_to_rgb(y1, u, v));
        }
    }
    Ok(())
}

/// Decodes a JPEG (one MJPEG frame) into `out` (packed RGB8 of the stream's size).
///
/// The header is read first and a frame of another size is refused before any pixel is
/// decoded (a corrupt header cannot make the decoder allocate for a huge image); colour
/// frames decode straight into `out`, without an intermediate image.
pub fn decode_jpeg(src: &[u8], width: usize, height: usize, out: &mut [u8]) -> Result<(), PixelError> {
    // zune-jpeg 0.5.15 panics on some corrupt streams (an assertion in its AVX2 upsampler,
    // found by the jpeg_frame fuzz target): a bad frame from the camera must be a skipped
    // frame, not the end of the program.
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| decode_jpeg_unguarded(src, width, height, out)))
        .unwrap_or_else(|_| Err(PixelError::Jpeg("the decoder failed on a corrupt stream".into())))
}

fn decode_jpeg_unguarded(src: &[u8], width: usize, height: usize, out: &mut [u8]) -> Result<(), PixelError> {
    use image::ImageDecoder;
    let jpeg = |e: image::ImageError| PixelError::Jpeg(e.to_string());
    let want = width * height * 3;
    if out.len() < want {
        return Err(PixelError::Size { got: out.len(), want, width, height, format: "RGB" });
    }
    let decoder = image::codecs::jpeg::JpegDecoder::new(std::io::Cursor::new(src)).map_err(jpeg)?;
    let (w, h) = decoder.dimensions();
    let (w, h) = (w as usize, h as usize);
    if (w, h) != (width, height) {
        return Err(PixelError::JpegSize { got_w: w, got_h: h, width, height });
    }
    match decoder.color_type() {
        image::ColorType::Rgb8 => decoder.read_image(&mut out[..want]).map_err(jpeg),
        _ => {
            // Grey (or CMYK) frames: rare from a UVC camera, converted through an image.
            let img = image::DynamicImage::from_decoder(decoder).map_err(jpeg)?;
            out[..want].copy_from_slice(img.to_rgb8().as_raw());
            Ok(())
        }
    }
}

/// The profile's orientation fix: clockwise rotation, then flips.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Orientation {
    pub rotation_deg: u32,
    pub flip_horizontal: bool,
    pub flip_vertical: bool,
}

impl Orientation {
    pub fn is_identity(&self) -> bool {
        self.rotation_deg.is_multiple_of(360) && !self.flip_horizontal && !self.flip_vertical
    }

    /// The frame size after the fix for a sensor frame of `width x height`.
    pub fn output_size(&self, width: usize, height: usize) -> (usize, usize) {
        if self.rotation_deg % 180 == 90 { (height, width) } else { (width, height) }
    }

    /// Writes `src` (sensor orientation) into `dst` (sized by `output_size`).
    pub fn apply(&self, src: &FrameBuf, dst: &mut FrameBuf) {
        let (w, h) = (src.width, src.height);
        let (ow, oh) = self.output_size(w, h);
        dst.width = ow;
        dst.height = oh;
        if dst.data.len() != ow * oh * 3 || src.data.len() < w * h * 3 {
            return;
        }
        for y in 0..h {
            for x in 0..w {
                // Rotate clockwise, then flip in the output frame.
                let (mut ox, mut oy) = match self.rotation_deg % 360 {
                    90 => (h - 1 - y, x),
                    180 => (w - 1 - x, h - 1 - y),
                    270 => (y, w - 1 - x),
                    _ => (x, y),
                };
                if self.flip_horizontal {
                    ox = ow - 1 - ox;
                }
                if self.flip_vertical {
                    oy = oh - 1 - oy;
                }
                let s = (y * w + x) * 3;
                let d = (oy * ow + ox) * 3;
                dst.data[d..d + 3].copy_from_slice(&src.data[s..s + 3]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bt601_reference_colours() {
        // Limited-range black, white and the primaries (ITU-R BT.601 75 % bars are not
        // needed: the extremes pin both the offsets and the matrix).
        assert_eq!(yuv_to_rgb(16, 128, 128), [0, 0, 0]);
        assert_eq!(yuv_to_rgb(235, 128, 128), [255, 255, 255]);
        assert_eq!(yuv_to_rgb(126, 128, 128), [128, 128, 128]);
        let red = yuv_to_rgb(81, 90, 240);
        assert!(red[0] >= 250 && red[1] <= 5 && red[2] <= 5, "{red:?}");
        let green = yuv_to_rgb(145, 54, 34);
        assert!(green[1] >= 250 && green[0] <= 5 && green[2] <= 5, "{green:?}");
        let blue = yuv_to_rgb(41, 240, 110);
        assert!(blue[2] >= 250 && blue[0] <= 5 && blue[1] <= 5, "{blue:?}");
    }

    #[test]
    fn yuyv_pairs_share_chroma_and_size_is_checked() {
        let src = [16u8, 128, 235, 128, 81, 90, 81, 240];
        let mut out = [0u8; 12];
        yuyv_to_rgb(&src, 4, 1, 8, &mut out).unwrap();
        assert_eq!(&out[..6], &[0, 0, 0, 255, 255, 255]);
        assert_eq!(out[6..9], out[9..12]);
        let err = yuyv_to_rgb(&src[..6], 4, 1, 8, &mut out).unwrap_err();
        assert_eq!(err, PixelError::Size { got: 6, want: 8, width: 4, height: 1, format: "YUYV" });
        // Padded lines (bytesperline 6 for a 2-pixel line): the padding is skipped.
        let padded = [16u8, 128, 16, 128, 99, 99, 235, 128, 235, 128];
        let mut two = [0u8; 12];
        yuyv_to_rgb(&padded, 2, 2, 6, &mut two).unwrap();
        assert_eq!(two, [0, 0, 0, 0, 0, 0, 255, 255, 255, 255, 255, 255]);
    }

    #[test]
    fn jpeg_round_trip_and_wrong_size() {
        let (w, h) = (32usize, 16usize);
        let rgb: Vec<u8> = (0..w * h).flat_map(|i| [(i % w * 8) as u8, (i / w * 16) as u8, 128]).collect();
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode(&rgb, w as u32, h as u32, image::ExtendedColorType::Rgb8)
            .unwrap();
        let mut out = vec![0u8; w * h * 3];
        decode_jpeg(&jpeg, w, h, &mut out).unwrap();
        let mean_abs = rgb.iter().zip(&out).map(|(a, b)| (i32::from(*a) - i32::from(*b)).abs()).sum::<i32>() as f64
            / rgb.len() as f64;
        assert!(mean_abs < 4.0, "{mean_abs}");
        assert!(matches!(decode_jpeg(&jpeg, 16, 16, &mut out), Err(PixelError::JpegSize { got_w: 32, .. })));
        assert!(matches!(decode_jpeg(&jpeg[..40], w, h, &mut out), Err(PixelError::Jpeg(_))));
    }

    #[test]
    fn rotations_and_flips_move_a_marked_pixel() {
        let (w, h) = (3usize, 2usize);
        let mut src = FrameBuf::new(w, h);
        src.data[3..6].copy_from_slice(&[9, 9, 9]); // pixel (1, 0)
        let find = |f: &FrameBuf| {
            let i = f.data.chunks_exact(3).position(|p| p[0] == 9).unwrap();
            (i % f.width, i / f.width)
        };
        for (rot, fh, fv, want_size, want) in [
            (0, false, false, (3, 2), (1, 0)),
            (90, false, false, (2, 3), (1, 1)),
            (180, false, false, (3, 2), (1, 1)),
            (270, false, false, (2, 3), (0, 1)),
            (0, true, false, (3, 2), (1, 0)),
            (0, false, true, (3, 2), (1, 1)),
            (90, true, false, (2, 3), (0, 1)),
        ] {
            let o = Orientation { rotation_deg: rot, flip_horizontal: fh, flip_vertical: fv };
            let (ow, oh) = o.output_size(w, h);
            assert_eq!((ow, oh), want_size);
            let mut dst = FrameBuf::new(ow, oh);
            o.apply(&src, &mut dst);
            assert_eq!(find(&dst), want, "rotation {rot} flips {fh} {fv}");
        }
    }
}
