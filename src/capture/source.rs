//! Frame sources behind one trait: replay of a recorded or synthetic clip (a folder of
//! images with `clip.json`), and a synthetic test pattern. Everything downstream takes a
//! `FrameSource`, so the pipeline is tested without a camera.

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// An RGB8 frame buffer, allocated once and reused.
#[derive(Debug, Clone)]
pub struct FrameBuf {
    pub data: Vec<u8>,
    pub width: usize,
    pub height: usize,
}

impl FrameBuf {
    pub fn new(width: usize, height: usize) -> Self {
        FrameBuf { data: vec![0; width * height * 3], width, height }
    }

    pub fn view(&self) -> crate::preprocess::RgbView<'_> {
        crate::preprocess::RgbView { data: &self.data, width: self.width, height: self.height }
    }
}

/// What a source says about the frame it delivered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMeta {
    pub index: u64,
    /// Seconds since the start of the stream.
    pub time_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("{}: {message}", path.display())]
    Replay { path: PathBuf, message: String },
    #[error("camera {device}: {message}")]
    Camera { device: String, message: String },
}

pub trait FrameSource {
    /// Frame size; every frame has it.
    fn size(&self) -> (usize, usize);
    /// Fills `buf` with the next frame. `Ok(None)` at the end of a finite stream. Frames
    /// that fail to decode are counted and skipped, never returned as errors.
    fn next_frame(&mut self, buf: &mut FrameBuf) -> Result<Option<FrameMeta>, SourceError>;
    /// Frames skipped because they did not decode.
    fn decode_failures(&self) -> u64;
    /// Frames the source dropped because the consumer was behind.
    fn dropped(&self) -> u64 {
        0
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ClipFrame {
    /// Image file, relative to the clip's folder.
    pub file: String,
    /// Seconds since the start of the clip.
    pub time_s: f64,
}

/// `clip.json`: the frame size and every frame's file and time.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ClipFile {
    pub width: usize,
    pub height: usize,
    pub frames: Vec<ClipFrame>,
}

/// The longest clip time accepted (s): a day, far beyond any recording, and small enough
/// that every time is a valid `Duration`.
pub const MAX_CLIP_TIME_S: f64 = 86_400.0;

/// Parses and checks `clip.json`'s text: sizes in 1..=8192, times finite, in
/// 0..=`MAX_CLIP_TIME_S` and never decreasing, file names relative and inside the folder.
pub fn parse_clip(text: &str) -> Result<ClipFile, String> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let clip: ClipFile = serde_path_to_error::deserialize(de).map_err(|e| {
        let field = e.path().to_string();
        format!("not a clip file: field `{field}`: {}", e.into_inner())
    })?;
    if !(1..=8192).contains(&clip.width) || !(1..=8192).contains(&clip.height) {
        return Err(format!("width and height must be in 1..=8192, not {}x{}", clip.width, clip.height));
    }
    let mut previous = 0.0;
    for (i, f) in clip.frames.iter().enumerate() {
        if !f.time_s.is_finite() || !(0.0..=MAX_CLIP_TIME_S).contains(&f.time_s) {
            return Err(format!("frames[{i}].time_s: {} is not in 0..={MAX_CLIP_TIME_S} s", f.time_s));
        }
        if f.time_s < previous {
            return Err(format!("frames[{i}].time_s: {} is before the previous frame's {previous}", f.time_s));
        }
        previous = f.time_s;
        let path = Path::new(&f.file);
        let inside = path.components().all(|c| matches!(c, std::path::Component::Normal(_)));
        if f.file.is_empty() || !inside {
            return Err(format!("frames[{i}].file: `{}` is not a file name inside the clip's folder", f.file));
        }
    }
    Ok(clip)
}

/// A replayed clip: `clip.json` (frame files and times) or, without one, every PNG/JPEG in
/// the folder in name order at `fallback_fps`.
#[derive(Debug)]
pub struct ReplaySource {
    dir: PathBuf,
    frames: Vec<(PathBuf, f64)>,
    next: usize,
    width: usize,
    height: usize,
    failures: u64,
    /// Compressed bytes of the current file, reused.
    bytes: Vec<u8>,
    /// Passes over the clip left after this one (`looped`).
    loops_left: u32,
    /// Passes done: frame indices and times continue from them.
    pass: u32,
}

impl ReplaySource {
    pub fn open(dir: &Path, fallback_fps: f64) -> Result<Self, SourceError> {
        let err = |path: &Path, message: String| SourceError::Replay { path: path.to_path_buf(), message };
        if !dir.is_dir() {
            return Err(err(dir, "is not a folder of frames".into()));
        }
        let clip = dir.join("clip.json");
        let (frames, size) = if clip.is_file() {
            let text = std::fs::read_to_string(&clip).map_err(|e| err(&clip, e.to_string()))?;
            let c = parse_clip(&text).map_err(|e| err(&clip, e))?;
            (c.frames.into_iter().map(|f| (dir.join(f.file), f.time_s)).collect::<Vec<_>>(), Some((c.width, c.height)))
        } else {
            let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(|e| err(dir, e.to_string()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    matches!(
                        p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref(),
                        Some("jpg" | "jpeg" | "png")
                    )
                })
                .collect();
            files.sort();
            let fps = if fallback_fps > 0.0 { fallback_fps } else { 30.0 };
            (files.into_iter().enumerate().map(|(i, p)| (p, i as f64 / fps)).collect(), None)
        };
        if frames.is_empty() {
            return Err(err(dir, "holds no frames (PNG/JPEG files or clip.json)".into()));
        }
        let (width, height) = match size {
            Some(s) => s,
            None => {
                let first = &frames[0].0;
                let (w, h) = image::image_dimensions(first).map_err(|e| err(first, format!("cannot read: {e}")))?;
                (w as usize, h as usize)
            }
        };
        Ok(ReplaySource {
            dir: dir.to_path_buf(),
            frames,
            next: 0,
            width,
            height,
            failures: 0,
            bytes: Vec::new(),
            loops_left: 0,
            pass: 0,
        })
    }

    /// Plays the clip `passes` times (at least once) as one stream: each pass's frame indices
    /// and times follow on from the last, a frame interval after its last frame, so the
    /// pipeline sees time go forward (benchmarks: `egograsp bench --loops`).
    pub fn looped(mut self, passes: u32) -> Self {
        self.loops_left = passes.max(1) - 1;
        self
    }

    /// The stream time one pass adds: the clip's span plus one frame interval.
    fn pass_span_s(&self) -> f64 {
        let n = self.frames.len();
        let (first, last) = (self.frames[0].1, self.frames[n - 1].1);
        let step = if n > 1 { (last - first) / (n - 1) as f64 } else { 1.0 / 30.0 };
        last - first + step
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Every frame's file and stream time, in order.
    pub fn frames(&self) -> &[(PathBuf, f64)] {
        &self.frames
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

impl FrameSource for ReplaySource {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    fn next_frame(&mut self, buf: &mut FrameBuf) -> Result<Option<FrameMeta>, SourceError> {
        use std::io::Read;
        // A pass whose last files do not decode still ends in the next pass's first frame.
        loop {
            if self.next == self.frames.len() {
                if self.loops_left == 0 {
                    return Ok(None);
                }
                self.loops_left -= 1;
                self.pass += 1;
                self.next = 0;
            }
            let (index_base, time_base_s) =
                ((self.pass as usize * self.frames.len()) as u64, f64::from(self.pass) * self.pass_span_s());
            while self.next < self.frames.len() {
                let i = self.next;
                self.next += 1;
                let (path, time_s) = &self.frames[i];
                self.bytes.clear();
                let read = std::fs::File::open(path).and_then(|mut f| f.read_to_end(&mut self.bytes));
                // A decoder panic on a corrupt file (zune-jpeg has one, see pixels::decode_jpeg) is
                // a file that does not decode.
                let bytes = &self.bytes;
                let decoded = read.map_err(|e| e.to_string()).and_then(|_| {
                    std::panic::catch_unwind(|| image::load_from_memory(bytes).map(|img| img.to_rgb8()))
                        .map_err(|_| "the decoder failed on a corrupt stream".to_string())?
                        .map_err(|e| e.to_string())
                });
                match decoded {
                    Ok(img) if img.width() as usize == self.width && img.height() as usize == self.height => {
                        buf.width = self.width;
                        buf.height = self.height;
                        buf.data.clear();
                        buf.data.extend_from_slice(img.as_raw());
                        return Ok(Some(FrameMeta { index: index_base + i as u64, time_s: time_base_s + *time_s }));
                    }
                    Ok(img) => {
                        log::warn!(
                            "{}: skipped, {}x{} instead of {}x{}",
                            path.display(),
                            img.width(),
                            img.height(),
                            self.width,
                            self.height
                        );
                        self.failures += 1;
                    }
                    Err(e) => {
                        log::warn!("{}: skipped, cannot decode: {e}", path.display());
                        self.failures += 1;
                    }
                }
            }
        }
    }

    fn decode_failures(&self) -> u64 {
        self.failures
    }
}

/// A moving test pattern of known size and rate, for benchmarks and soak tests without
/// files: it never contains a hand.
#[derive(Debug)]
pub struct SyntheticSource {
    width: usize,
    height: usize,
    fps: f64,
    frames: u64,
    next: u64,
}

impl SyntheticSource {
    pub fn new(width: usize, height: usize, fps: f64, frames: u64) -> Self {
        SyntheticSource { width, height, fps, frames, next: 0 }
    }
}

impl FrameSource for SyntheticSource {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    fn next_frame(&mut self, buf: &mut FrameBuf) -> Result<Option<FrameMeta>, SourceError> {
        if self.next >= self.frames {
            return Ok(None);
        }
        let t = self.next;
        for y in 0..self.height {
            for x in 0..self.width {
                let i = (y * self.width + x) * 3;
                buf.data[i] = ((x as u64 + 2 * t) % 256) as u8;
                buf.data[i + 1] = ((y as u64 + t) % 256) as u8;
                buf.data[i + 2] = 96;
            }
        }
        self.next += 1;
        Ok(Some(FrameMeta { index: t, time_s: t as f64 / self.fps }))
    }

    fn decode_failures(&self) -> u64 {
        0
    }
}

/// Delivers an inner source's frames no sooner than their timestamps (from the first call),
/// as a camera would: a replay behind a capture thread then shows what a slow pipeline drops.
#[derive(Debug)]
pub struct PacedSource<S> {
    inner: S,
    start: Option<std::time::Instant>,
}

impl<S: FrameSource> PacedSource<S> {
    pub fn new(inner: S) -> Self {
        PacedSource { inner, start: None }
    }
}

impl<S: FrameSource> FrameSource for PacedSource<S> {
    fn size(&self) -> (usize, usize) {
        self.inner.size()
    }

    fn next_frame(&mut self, buf: &mut FrameBuf) -> Result<Option<FrameMeta>, SourceError> {
        let start = *self.start.get_or_insert_with(std::time::Instant::now);
        let got = self.inner.next_frame(buf)?;
        if let Some(meta) = got {
            // A time no Duration holds (only a hand-made source gives one) is not waited for.
            let due = std::time::Duration::try_from_secs_f64(meta.time_s.max(0.0)).unwrap_or_default();
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        Ok(got)
    }

    fn decode_failures(&self) -> u64 {
        self.inner.decode_failures()
    }

    fn dropped(&self) -> u64 {
        self.inner.dropped()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paced_frames_arrive_no_sooner_than_their_time() {
        let mut src = PacedSource::new(SyntheticSource::new(8, 8, 50.0, 6));
        let mut buf = FrameBuf::new(8, 8);
        let t0 = std::time::Instant::now();
        let mut last = None;
        while let Some(meta) = src.next_frame(&mut buf).unwrap() {
            assert!(t0.elapsed().as_secs_f64() + 1e-3 >= meta.time_s, "frame {} early", meta.index);
            last = Some(meta);
        }
        assert_eq!(last.map(|m| m.index), Some(5));
        assert!(t0.elapsed().as_secs_f64() >= 0.1 - 1e-3);
    }

    #[test]
    fn a_looped_replay_continues_indices_and_times_and_skips_a_bad_last_file() {
        let dir = tempfile::tempdir().unwrap();
        for i in 0..3u8 {
            image::RgbImage::from_pixel(4, 2, image::Rgb([i * 40, 0, 0]))
                .save(dir.path().join(format!("{i}.png")))
                .unwrap();
        }
        // Sorted last: every pass ends on a file that does not decode.
        std::fs::write(dir.path().join("9.png"), b"not a png").unwrap();
        let mut src = ReplaySource::open(dir.path(), 10.0).unwrap().looped(3);
        let mut buf = FrameBuf::new(4, 2);
        let mut seen = Vec::new();
        while let Some(m) = src.next_frame(&mut buf).unwrap() {
            seen.push((m.index, (m.time_s * 1e3).round() as i64, buf.data[0]));
        }
        // Four files at 10 fps: a pass spans 0.4 s; the bad file keeps its slot.
        let want: Vec<(u64, i64, u8)> = (0..3u64)
            .flat_map(|p| (0..3u64).map(move |i| (p * 4 + i, (p * 400 + i * 100) as i64, i as u8 * 40)))
            .collect();
        assert_eq!(seen, want);
        assert_eq!(src.decode_failures(), 3);
        // Once is the default: the same clip unlooped ends after its first pass.
        let mut once = ReplaySource::open(dir.path(), 10.0).unwrap();
        let mut n = 0;
        while once.next_frame(&mut buf).unwrap().is_some() {
            n += 1;
        }
        assert_eq!(n, 3);
    }
}
