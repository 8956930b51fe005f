//! An emulated MJPEG camera over a replay clip, with injected faults: the clip's JPEG files
//! are handed over as driver buffers and go through the camera's own decode path
//! (`camera::decode_frame`), after a seeded plan has stalled, cut, torn, flagged or
//! re-timed some of them, or dropped the device for a while. It also loops the clip for
//! soak runs. Frame times keep growing across loops, as a camera's do.

use std::path::Path;
use std::time::Duration;

use crate::board::PixelFormat;
use crate::camera::{CameraConfig, decode_frame};
use crate::pixels::Orientation;
use crate::source::{FrameBuf, FrameMeta, FrameSource, ReplaySource, SourceError};

/// Probabilities per frame of each fault (0 disables it), and their sizes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultPlan {
    pub seed: u64,
    /// The source sleeps this long before the frame (a USB hiccup, a busy bus).
    pub stall: f64,
    pub stall_duration: Duration,
    /// The buffer is cut at a random length (bytesused short of the frame).
    pub short: f64,
    /// The buffer's second half is the previous frame's (a torn DMA transfer).
    pub torn: f64,
    /// The driver flags the buffer as corrupted (V4L2_BUF_FLAG_ERROR).
    pub flagged: f64,
    /// A burst of frames all carrying this frame's timestamp (`FaultCounts::same_time`
    /// counts the delivered frames whose time was replaced).
    pub same_time: f64,
    pub same_time_frames: u32,
    /// The device disappears for this many frames' time and comes back (a reconnect).
    pub disconnect: f64,
    pub disconnect_frames: u32,
}

impl FaultPlan {
    /// No faults: a clean emulated camera.
    pub fn none() -> Self {
        FaultPlan {
            seed: 1,
            stall: 0.0,
            stall_duration: Duration::from_millis(200),
            short: 0.0,
            torn: 0.0,
            flagged: 0.0,
            same_time: 0.0,
            same_time_frames: 5,
            disconnect: 0.0,
            disconnect_frames: 10,
        }
    }

    /// Parses `kind=P[:SIZE],...` (kinds stall (SIZE in ms), short, torn, flagged,
    /// same-time (SIZE frames), disconnect (SIZE frames), and seed=N), e.g.
    /// `short=0.05,torn=0.05,stall=0.02:300,same-time=0.02:5,seed=3`.
    pub fn parse(spec: &str) -> Result<Self, String> {
        let mut plan = FaultPlan::none();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (kind, value) =
                item.split_once('=').ok_or_else(|| format!("fault `{item}`: expected KIND=PROBABILITY[:SIZE]"))?;
            if kind == "seed" {
                plan.seed = value.parse().map_err(|_| format!("fault seed `{value}` is not a whole number"))?;
                continue;
            }
            let (p, size) = match value.split_once(':') {
                Some((p, s)) => (p, Some(s)),
                None => (value, None),
            };
            let p: f64 = p.parse().map_err(|_| format!("fault `{item}`: `{p}` is not a probability"))?;
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("fault `{item}`: the probability must be in 0..=1"));
            }
            let size = size
                .map(|s| s.parse::<u32>().map_err(|_| format!("fault `{item}`: `{s}` is not a whole number")))
                .transpose()?;
            match kind {
                "stall" => {
                    plan.stall = p;
                    if let Some(ms) = size {
                        plan.stall_duration = Duration::from_millis(u64::from(ms));
                    }
                }
                "short" => plan.short = p,
                "torn" => plan.torn = p,
                "flagged" => plan.flagged = p,
                "same-time" => {
                    plan.same_time = p;
                    plan.same_time_frames = size.unwrap_or(plan.same_time_frames).max(1);
                }
                "disconnect" => {
                    plan.disconnect = p;
                    plan.disconnect_frames = size.unwrap_or(plan.disconnect_frames).max(1);
                }
                other => {
                    return Err(format!(
                        "unknown fault `{other}`: use stall, short, torn, flagged, same-time, disconnect or seed"
                    ));
                }
            }
        }
        Ok(plan)
    }
}

/// What the plan did, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultCounts {
    pub stalls: u64,
    pub short: u64,
    pub torn: u64,
    pub flagged: u64,
    pub same_time: u64,
    pub disconnects: u64,
    /// Frames that did not decode (and were skipped, as the V4L2 source skips them).
    pub undecodable: u64,
}

/// splitmix64: a small, seedable generator (the device crate has no `rand`).
#[derive(Debug, Clone)]
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
}

/// The emulated camera (see the module's documentation).
#[derive(Debug)]
pub struct EmulatedCamera {
    cfg: CameraConfig,
    files: Vec<(std::path::PathBuf, f64)>,
    /// The clip's length plus one frame: the time offset of each further loop.
    period_s: f64,
    loops: Option<u64>,
    next: usize,
    loop_index: u64,
    plan: FaultPlan,
    rng: Rng,
    /// This buffer and the previous frame's, reused.
    bytes: Vec<u8>,
    previous: Vec<u8>,
    sensor: FrameBuf,
    index: u64,
    same_time_left: u32,
    same_time_s: f64,
    gone_frames: u32,
    pub counts: FaultCounts,
}

impl EmulatedCamera {
    /// Over the clip in `dir` (its JPEG frames and clip.json), played `loops` times (`None`:
    /// forever), with `plan`'s faults.
    pub fn open(dir: &Path, loops: Option<u64>, plan: FaultPlan) -> Result<Self, SourceError> {
        let replay = ReplaySource::open(dir, 30.0)?;
        let (width, height) = replay.size();
        let files = replay.frames().to_vec();
        let jpeg = |p: &Path| {
            matches!(
                p.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref(),
                Some("jpg" | "jpeg")
            )
        };
        if let Some((p, _)) = files.iter().find(|(p, _)| !jpeg(p)) {
            return Err(SourceError::Replay {
                path: p.clone(),
                message: "the emulated MJPEG camera replays JPEG frames only".into(),
            });
        }
        let last = files.last().map_or(0.0, |f| f.1);
        let step = if files.len() > 1 { last / (files.len() - 1) as f64 } else { 1.0 / 30.0 };
        Ok(EmulatedCamera {
            cfg: CameraConfig {
                device: format!("emulated:{}", dir.display()),
                pixel_format: PixelFormat::Mjpeg,
                width,
                height,
                fps: 30,
                orientation: Orientation::default(),
                give_up_after: Duration::from_secs(60),
            },
            period_s: last + step.max(1e-3),
            files,
            loops,
            next: 0,
            loop_index: 0,
            rng: Rng(plan.seed),
            plan,
            bytes: Vec::new(),
            previous: Vec::new(),
            sensor: FrameBuf::new(width, height),
            index: 0,
            same_time_left: 0,
            same_time_s: 0.0,
            gone_frames: 0,
            counts: FaultCounts::default(),
        })
    }

    /// Reads the next file of the clip into `bytes` with its stream time; `None` at the end.
    fn next_buffer(&mut self) -> Result<Option<f64>, SourceError> {
        use std::io::Read;
        if self.next == self.files.len() {
            self.loop_index += 1;
            if self.loops.is_some_and(|n| self.loop_index >= n) {
                return Ok(None);
            }
            self.next = 0;
        }
        let (path, time_s) = &self.files[self.next];
        self.next += 1;
        std::mem::swap(&mut self.bytes, &mut self.previous);
        self.bytes.clear();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut self.bytes))
            .map_err(|e| SourceError::Replay { path: path.clone(), message: e.to_string() })?;
        Ok(Some(time_s + self.loop_index as f64 * self.period_s))
    }
}

impl FrameSource for EmulatedCamera {
    fn size(&self) -> (usize, usize) {
        (self.cfg.width, self.cfg.height)
    }

    fn next_frame(&mut self, buf: &mut FrameBuf) -> Result<Option<FrameMeta>, SourceError> {
        loop {
            let Some(mut time_s) = self.next_buffer()? else {
                return Ok(None);
            };
            if self.gone_frames > 0 {
                // The device is away: its frames never arrive.
                self.gone_frames -= 1;
                continue;
            }
            let p = self.plan;
            if self.rng.chance(p.disconnect) {
                self.counts.disconnects += 1;
                log::warn!("camera {}: (injected) stream error; reconnecting", self.cfg.device);
                self.gone_frames = p.disconnect_frames;
                continue;
            }
            if self.rng.chance(p.stall) {
                self.counts.stalls += 1;
                std::thread::sleep(p.stall_duration);
            }
            let mut used = self.bytes.len();
            if self.rng.chance(p.short) && used > 1 {
                self.counts.short += 1;
                used = 1 + (self.rng.next_u64() % (used as u64 - 1)) as usize;
            }
            if self.rng.chance(p.torn) && !self.previous.is_empty() {
                self.counts.torn += 1;
                let half = used / 2;
                let tail = self.previous.len().min(used).saturating_sub(half);
                self.bytes[half..half + tail].copy_from_slice(&self.previous[half..half + tail]);
            }
            let flagged = self.rng.chance(p.flagged);
            let repeated = self.same_time_left > 0;
            if repeated {
                self.same_time_left -= 1;
                time_s = self.same_time_s;
            } else if self.rng.chance(p.same_time) {
                self.same_time_left = p.same_time_frames.saturating_sub(1);
                self.same_time_s = time_s;
            }
            let decoded = if flagged {
                self.counts.flagged += 1;
                Err("the driver marked the buffer corrupted".to_string())
            } else {
                decode_frame(&self.cfg, 0, &self.bytes[..used], &mut self.sensor, buf)
            };
            if let Err(e) = decoded {
                self.counts.undecodable += 1;
                log::debug!("camera {}: frame skipped: {e}", self.cfg.device);
                continue;
            }
            if repeated {
                self.counts.same_time += 1;
            }
            let meta = FrameMeta { index: self.index, time_s };
            self.index += 1;
            return Ok(Some(meta));
        }
    }

    fn decode_failures(&self) -> u64 {
        self.counts.undecodable
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_specs_parse_and_bad_ones_are_named() {
        let p =
            FaultPlan::parse("short=0.05,torn=0.1,stall=0.02:300,same-time=0.5:4,disconnect=0.01:7,seed=9").unwrap();
        assert_eq!((p.short, p.torn, p.stall, p.same_time, p.disconnect, p.seed), (0.05, 0.1, 0.02, 0.5, 0.01, 9));
        assert_eq!((p.stall_duration, p.same_time_frames, p.disconnect_frames), (Duration::from_millis(300), 4, 7));
        assert!(FaultPlan::parse("short=2").unwrap_err().contains("0..=1"));
        assert!(FaultPlan::parse("melt=0.1").unwrap_err().contains("unknown fault `melt`"));
        assert!(FaultPlan::parse("short").unwrap_err().contains("KIND=PROBABILITY"));
        assert_eq!(FaultPlan::parse("").unwrap(), FaultPlan::none());
    }

    #[test]
    fn the_generator_hits_its_rate() {
        let mut r = Rng(5);
        let hits = (0..100_000).filter(|_| r.chance(0.1)).count();
        assert!((9_500..10_500).contains(&hits), "{hits}");
        assert!(!(0..1000).any(|_| r.chance(0.0)));
    }
}
