//! What every fuzz input must satisfy: no panic, and each parser's promises. Shared by the
//! cargo-fuzz targets (fuzz_targets/) and tests/integration/fuzz_regressions.rs, which replays the
//! committed seeds and regressions on stable.

#![allow(dead_code)]

use egograsp::board::{BoardProfile, PixelFormat};
use egograsp::camera::{CameraConfig, decode_frame};
use egograsp::contract::ModelCard;
use egograsp::events::{Appended, EventLog, GraspEvent, LogConfig};
use egograsp::pixels::Orientation;
use egograsp::source::{FrameBuf, MAX_CLIP_TIME_S, parse_clip};

/// A board profile's text: a profile that parses is valid, and writing it out and reading
/// it back gives the same profile (no value that validation passes but TOML cannot hold).
pub fn board(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(profile) = BoardProfile::from_toml(text) else { return };
    assert!(profile.validate().is_ok());
    let again = toml::to_string(&profile).expect("a valid profile serialises");
    let back = BoardProfile::from_toml(&again).expect("a written profile reads back");
    assert_eq!(back, profile);
}

/// A model card's JSON: a card that parses is valid, round-trips, and its derived sizes are
/// positive.
pub fn card(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(card) = ModelCard::from_json(text) else { return };
    let back = ModelCard::from_json(&card.to_json()).expect("a written card reads back");
    assert_eq!(back, card);
    if let Some((w, h)) = card.input_size() {
        assert!(w > 0 && h > 0);
    }
    if let Some((w, h)) = card.heatmap_size() {
        assert!(w > 0 && h > 0);
    }
}

/// `clip.json`: an accepted clip has sizes in range, finite non-decreasing times that are
/// valid durations, and file names that stay inside the clip's folder.
pub fn clip(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(clip) = parse_clip(text) else { return };
    assert!((1..=8192).contains(&clip.width) && (1..=8192).contains(&clip.height));
    let mut previous = 0.0;
    for f in &clip.frames {
        assert!(f.time_s.is_finite() && f.time_s >= previous && f.time_s <= MAX_CLIP_TIME_S);
        assert!(std::time::Duration::try_from_secs_f64(f.time_s).is_ok());
        previous = f.time_s;
        let joined = std::path::Path::new("/clip").join(&f.file);
        assert!(joined.starts_with("/clip") && joined != std::path::Path::new("/clip"), "{}", f.file);
        let inside = std::path::Path::new(&f.file).components().all(|c| matches!(c, std::path::Component::Normal(_)));
        assert!(inside, "{}", f.file);
    }
}

fn scratch_log() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("egograsp-fuzz-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    dir.join("events.jsonl")
}

fn sample_event() -> GraspEvent {
    GraspEvent {
        start: 1.0,
        end: 2.0,
        feix: 3,
        feix_name: "Medium Wrap".into(),
        cutkosky: 3,
        cutkosky_name: "Medium Wrap".into(),
        confidence: 0.75,
        frames: 9,
    }
}

/// The event log's repair path: whatever a power cut left in the file, opening keeps every
/// byte up to the newline before the last line, removes at most that last line, and the
/// next event is appended as a whole line that reads back.
pub fn event_log(data: &[u8]) {
    let path = scratch_log();
    std::fs::write(&path, data).expect("scratch file");
    let cfg = LogConfig { path: path.clone(), fsync_each_event: false, rotate_bytes: 0, keep_files: 0 };
    let mut log = EventLog::open(cfg).expect("a regular file opens");
    let kept = std::fs::read(&path).expect("scratch file");
    assert!(data.starts_with(&kept), "repair may only cut the end");
    assert_eq!(log.repaired_bytes as usize, data.len() - kept.len());
    assert!(kept.is_empty() || kept.ends_with(b"\n"), "the kept part ends with a whole line");
    let removed = &data[kept.len()..];
    let inner_newlines = removed.iter().take(removed.len().saturating_sub(1)).filter(|&&b| b == b'\n').count();
    assert_eq!(inner_newlines, 0, "only the last line may be removed");
    assert_eq!(log.append(&sample_event()), Appended::Written);
    log.close().expect("nothing queued");
    let after = std::fs::read(&path).expect("scratch file");
    assert!(after.starts_with(&kept));
    let last = &after[kept.len()..];
    assert!(last.ends_with(b"\n"));
    let event: GraspEvent = serde_json::from_slice(&last[..last.len() - 1]).expect("the new line parses");
    assert_eq!(event, sample_event());
}

/// Orientation and stream size from the first bytes of an input: small frames, any of the
/// eight rotations and flips.
fn frame_config(format: PixelFormat, head: &[u8]) -> CameraConfig {
    let b = |i: usize| head.get(i).copied().unwrap_or(0);
    CameraConfig {
        device: "/dev/fuzz".into(),
        pixel_format: format,
        width: 2 * (1 + usize::from(b(0) % 24)),
        height: usize::from(b(1) % 40),
        fps: 30,
        orientation: Orientation {
            rotation_deg: 90 * u32::from(b(2) % 4),
            flip_horizontal: b(2) & 4 != 0,
            flip_vertical: b(2) & 8 != 0,
        },
        give_up_after: std::time::Duration::from_secs(1),
    }
}

/// Decodes one buffer; true when it was a frame.
fn run_frame(cfg: &CameraConfig, stride: usize, bytes: &[u8]) -> bool {
    let (ow, oh) = cfg.orientation.output_size(cfg.width, cfg.height);
    let mut sensor = FrameBuf::new(cfg.width, cfg.height);
    let mut out = FrameBuf::new(ow, oh);
    let ok = decode_frame(cfg, stride, bytes, &mut sensor, &mut out).is_ok();
    if ok {
        assert_eq!((out.width, out.height), (ow, oh));
        assert_eq!(out.data.len(), ow * oh * 3);
    }
    ok
}

/// An MJPEG buffer as the driver hands it over (3 bytes of stream size and orientation,
/// then the JPEG): decoded or refused, never a panic or a frame of another size.
pub fn jpeg_frame(data: &[u8]) {
    jpeg_frame_decodes(data);
}

/// `jpeg_frame`, saying whether the input was a frame.
pub fn jpeg_frame_decodes(data: &[u8]) -> bool {
    let (head, jpeg) = data.split_at(data.len().min(3));
    let mut cfg = frame_config(PixelFormat::Mjpeg, head);
    // JPEG seeds carry their own size: let the stream size follow the header when asked.
    if head.first().is_some_and(|b| b & 0x80 != 0)
        && let Ok(d) = image::codecs::jpeg::JpegDecoder::new(std::io::Cursor::new(jpeg))
    {
        use image::ImageDecoder;
        let (w, h) = d.dimensions();
        if (1..=256).contains(&w) && (1..=256).contains(&h) {
            (cfg.width, cfg.height) = (w as usize, h as usize);
        }
    }
    run_frame(&cfg, 0, jpeg)
}

/// A YUYV buffer (4 bytes of stream size, orientation and stride padding, then the pixels):
/// a short buffer is refused, a long enough one converts pixel for pixel.
pub fn yuyv_frame(data: &[u8]) {
    yuyv_frame_decodes(data);
}

/// `yuyv_frame`, saying whether the input was a frame.
pub fn yuyv_frame_decodes(data: &[u8]) -> bool {
    let (head, pixels) = data.split_at(data.len().min(4));
    let cfg = frame_config(PixelFormat::Yuyv, head);
    let stride = 2 * cfg.width + usize::from(head.get(3).copied().unwrap_or(0) % 16);
    let decoded = run_frame(&cfg, stride, pixels);
    let mut out = vec![0u8; cfg.width * cfg.height * 3];
    if egograsp::pixels::yuyv_to_rgb(pixels, cfg.width, cfg.height, stride, &mut out).is_ok() && cfg.height > 0 {
        let want = egograsp::pixels::yuv_to_rgb(pixels[0], pixels[1], pixels[3]);
        assert_eq!(out[..3], want);
    }
    decoded
}
