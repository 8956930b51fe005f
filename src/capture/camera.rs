//! The V4L2 camera source: a UVC (or any V4L2 capture) device in MJPEG or YUYV, size and rate
//! from the board profile, mmap streaming, and reconnection with backoff when the camera
//! disappears or returns errors (USB cameras on a headband do get unplugged).
//!
//! There is no camera on the build machines: the parts that do not touch the kernel (format
//! negotiation, backoff, decoding, orientation) are unit-tested, and opening an absent or
//! non-camera node gives the error the user sees.

use std::path::Path;
use std::time::{Duration, Instant};

use v4l::buffer::{Flags, Type};
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

use crate::board::{CameraProfile, PixelFormat};
use crate::pixels::{Orientation, decode_jpeg, yuyv_to_rgb};
use crate::source::{FrameBuf, FrameMeta, FrameSource, SourceError};

/// Buffers the driver fills while we process (mmap ring).
const DRIVER_BUFFERS: u32 = 4;
/// A stream that delivers nothing for this long is treated as lost.
const FRAME_TIMEOUT: Duration = Duration::from_secs(2);

/// Exponential backoff between reconnection attempts.
#[derive(Debug, Clone)]
pub struct Backoff {
    pub initial: Duration,
    pub max: Duration,
    next: Duration,
}

impl Backoff {
    pub fn new(initial: Duration, max: Duration) -> Self {
        Backoff { initial, max, next: initial }
    }

    /// The wait before the next attempt; doubles up to `max`.
    pub fn next_delay(&mut self) -> Duration {
        let d = self.next;
        self.next = (self.next * 2).min(self.max);
        d
    }

    pub fn reset(&mut self) {
        self.next = self.initial;
    }
}

/// What the camera must deliver, from the board profile.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraConfig {
    pub device: String,
    pub pixel_format: PixelFormat,
    pub width: usize,
    pub height: usize,
    pub fps: u32,
    pub orientation: Orientation,
    /// Give up (and let the supervisor restart us) after the camera has been gone this long.
    pub give_up_after: Duration,
}

impl CameraConfig {
    pub fn from_profile(c: &CameraProfile) -> Self {
        CameraConfig {
            device: c.device.clone(),
            pixel_format: c.pixel_format,
            width: c.width as usize,
            height: c.height as usize,
            fps: c.fps,
            orientation: Orientation {
                rotation_deg: c.rotation_deg,
                flip_horizontal: c.flip_horizontal,
                flip_vertical: c.flip_vertical,
            },
            give_up_after: Duration::from_secs(60),
        }
    }
}

/// Checks what the driver agreed to against what the profile asks: drivers silently pick
/// the nearest size or another format, and decoding a different layout would be garbage.
pub fn check_negotiated(cfg: &CameraConfig, width: u32, height: u32, fourcc: [u8; 4]) -> Result<(), String> {
    let want = cfg.pixel_format.fourcc();
    if fourcc != want || width as usize != cfg.width || height as usize != cfg.height {
        return Err(format!(
            "the camera delivers {}x{} {} where the profile asks for {}x{} {}: change camera.width/height/pixel_format \
             to a mode the camera lists (v4l2-ctl --list-formats-ext)",
            width,
            height,
            String::from_utf8_lossy(&fourcc),
            cfg.width,
            cfg.height,
            String::from_utf8_lossy(&want)
        ));
    }
    Ok(())
}

struct Open {
    stream: Stream<'static>,
    /// Bytes per line of a YUYV frame.
    stride: usize,
    // The device must outlive the stream's buffers; dropped after `stream` (field order).
    _device: Device,
}

fn open(cfg: &CameraConfig) -> Result<Open, String> {
    if !Path::new(&cfg.device).exists() {
        return Err("no such device node (is the camera plugged in? `ls /dev/video*`)".into());
    }
    let device = Device::with_path(&cfg.device).map_err(|e| format!("cannot open: {e}"))?;
    let caps = device.query_caps().map_err(|e| format!("is not a V4L2 device: {e}"))?;
    let flags = caps.capabilities;
    if !flags.contains(v4l::capability::Flags::VIDEO_CAPTURE) || !flags.contains(v4l::capability::Flags::STREAMING) {
        return Err(format!(
            "`{}` ({}) is not a streaming video capture device (capabilities {flags})",
            caps.card, caps.driver
        ));
    }
    let mut fmt = device.format().map_err(|e| format!("cannot read the format: {e}"))?;
    fmt.width = cfg.width as u32;
    fmt.height = cfg.height as u32;
    fmt.fourcc = FourCC::new(&cfg.pixel_format.fourcc());
    let got = device.set_format(&fmt).map_err(|e| format!("cannot set the format: {e}"))?;
    check_negotiated(cfg, got.width, got.height, got.fourcc.repr)?;
    match device.set_params(&v4l::video::capture::Parameters::with_fps(cfg.fps)) {
        Ok(p) if p.interval.numerator > 0 => {
            let fps = p.interval.denominator as f64 / p.interval.numerator as f64;
            if (fps - f64::from(cfg.fps)).abs() > 0.5 {
                log::warn!("camera {}: runs at {fps:.1} fps, the profile asks for {}", cfg.device, cfg.fps);
            }
        }
        Ok(_) => {}
        Err(e) => log::warn!("camera {}: cannot set {} fps: {e}", cfg.device, cfg.fps),
    }
    let mut stream = Stream::with_buffers(&device, Type::VideoCapture, DRIVER_BUFFERS)
        .map_err(|e| format!("cannot map streaming buffers: {e}"))?;
    stream.set_timeout(FRAME_TIMEOUT);
    log::info!(
        "camera {}: {} ({}), {}x{} {} at {} fps",
        cfg.device,
        caps.card,
        caps.driver,
        got.width,
        got.height,
        String::from_utf8_lossy(&got.fourcc.repr),
        cfg.fps
    );
    Ok(Open { stream, stride: got.stride as usize, _device: device })
}

/// A live V4L2 camera.
pub struct V4l2Source {
    cfg: CameraConfig,
    open: Option<Open>,
    /// The decoded frame in sensor orientation when the profile rotates or flips.
    sensor: FrameBuf,
    backoff: Backoff,
    lost_since: Option<Instant>,
    start: Instant,
    index: u64,
    failures: u64,
    reconnects: u64,
}

impl std::fmt::Debug for V4l2Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Source").field("cfg", &self.cfg).field("open", &self.open.is_some()).finish()
    }
}

impl V4l2Source {
    /// Opens the camera; an absent or unusable device is an error naming it.
    pub fn open(cfg: CameraConfig) -> Result<Self, SourceError> {
        let open = open(&cfg).map_err(|message| SourceError::Camera { device: cfg.device.clone(), message })?;
        Ok(V4l2Source {
            sensor: FrameBuf::new(cfg.width, cfg.height),
            open: Some(open),
            backoff: Backoff::new(Duration::from_millis(100), Duration::from_secs(5)),
            lost_since: None,
            start: Instant::now(),
            index: 0,
            failures: 0,
            reconnects: 0,
            cfg,
        })
    }

    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }
}

/// One captured buffer into the output frame: YUYV or MJPEG per the profile, then its
/// rotation and flips (through `sensor`, the sensor-orientation frame, when it has any).
/// Everything the driver hands us passes here, so this is what the frame fuzz target runs.
pub fn decode_frame(
    cfg: &CameraConfig,
    stride: usize,
    bytes: &[u8],
    sensor: &mut FrameBuf,
    out: &mut FrameBuf,
) -> Result<(), String> {
    let identity = cfg.orientation.is_identity();
    let target = if identity { &mut *out } else { &mut *sensor };
    target.width = cfg.width;
    target.height = cfg.height;
    match cfg.pixel_format {
        PixelFormat::Yuyv => yuyv_to_rgb(bytes, cfg.width, cfg.height, stride, &mut target.data),
        PixelFormat::Mjpeg => decode_jpeg(bytes, cfg.width, cfg.height, &mut target.data),
    }
    .map_err(|e| e.to_string())?;
    if !identity {
        cfg.orientation.apply(sensor, out);
    }
    Ok(())
}

impl FrameSource for V4l2Source {
    fn size(&self) -> (usize, usize) {
        self.cfg.orientation.output_size(self.cfg.width, self.cfg.height)
    }

    fn next_frame(&mut self, buf: &mut FrameBuf) -> Result<Option<FrameMeta>, SourceError> {
        loop {
            let Some(open) = self.open.as_mut() else {
                let lost = *self.lost_since.get_or_insert_with(Instant::now);
                if lost.elapsed() > self.cfg.give_up_after {
                    return Err(SourceError::Camera {
                        device: self.cfg.device.clone(),
                        message: format!(
                            "gone for {:.0} s after {} reconnects; giving up",
                            lost.elapsed().as_secs_f64(),
                            self.reconnects
                        ),
                    });
                }
                std::thread::sleep(self.backoff.next_delay());
                match open(&self.cfg) {
                    Ok(o) => {
                        self.reconnects += 1;
                        self.lost_since = None;
                        self.backoff.reset();
                        log::info!("camera {}: reconnected", self.cfg.device);
                        self.open = Some(o);
                    }
                    Err(e) => log::warn!("camera {}: reconnect failed: {e}", self.cfg.device),
                }
                continue;
            };
            let stride = open.stride;
            match open.stream.next() {
                Ok((bytes, meta)) => {
                    let used = (meta.bytesused as usize).min(bytes.len());
                    let decoded = if meta.flags.contains(Flags::ERROR) {
                        Err("the driver marked the buffer corrupted".to_string())
                    } else {
                        decode_frame(&self.cfg, stride, &bytes[..used], &mut self.sensor, buf)
                    };
                    if let Err(e) = decoded {
                        self.failures += 1;
                        log::warn!("camera {}: frame skipped: {e}", self.cfg.device);
                        continue;
                    }
                    let meta = FrameMeta { index: self.index, time_s: self.start.elapsed().as_secs_f64() };
                    self.index += 1;
                    return Ok(Some(meta));
                }
                Err(e) => {
                    log::warn!("camera {}: stream error ({e}); reconnecting", self.cfg.device);
                    self.open = None;
                    self.lost_since = Some(Instant::now());
                }
            }
        }
    }

    fn decode_failures(&self) -> u64 {
        self.failures
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> CameraConfig {
        CameraConfig {
            device: "/dev/video-egograsp-absent".into(),
            pixel_format: PixelFormat::Yuyv,
            width: 640,
            height: 480,
            fps: 30,
            orientation: Orientation::default(),
            give_up_after: Duration::from_secs(1),
        }
    }

    #[test]
    fn backoff_doubles_to_its_cap_and_resets() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_millis(500));
        let got: Vec<u128> = (0..5).map(|_| b.next_delay().as_millis()).collect();
        assert_eq!(got, [100, 200, 400, 500, 500]);
        b.reset();
        assert_eq!(b.next_delay().as_millis(), 100);
    }

    #[test]
    fn negotiation_refuses_another_size_or_format() {
        let c = cfg();
        assert!(check_negotiated(&c, 640, 480, *b"YUYV").is_ok());
        let e = check_negotiated(&c, 320, 240, *b"YUYV").unwrap_err();
        assert!(e.contains("delivers 320x240 YUYV where the profile asks for 640x480 YUYV"), "{e}");
        assert!(check_negotiated(&c, 640, 480, *b"MJPG").is_err());
    }

    #[test]
    fn absent_device_is_an_error_naming_it() {
        let e = V4l2Source::open(cfg()).unwrap_err().to_string();
        assert!(e.starts_with("camera /dev/video-egograsp-absent: no such device node"), "{e}");
    }

    #[test]
    fn a_node_that_is_not_a_camera_is_refused() {
        let mut c = cfg();
        c.device = "/dev/null".into();
        let e = V4l2Source::open(c).unwrap_err().to_string();
        assert!(e.starts_with("camera /dev/null: is not a V4L2 device"), "{e}");
    }

    #[test]
    fn yuyv_frame_decodes_into_the_stream_size() {
        let c = CameraConfig { width: 4, height: 2, ..cfg() };
        let bytes = [235u8, 128, 235, 128].repeat(4);
        let (mut sensor, mut out) = (FrameBuf::new(4, 2), FrameBuf::new(4, 2));
        decode_frame(&c, 8, &bytes, &mut sensor, &mut out).unwrap();
        assert!(out.data.iter().all(|v| *v == 255));
        let short = decode_frame(&c, 8, &bytes[..10], &mut sensor, &mut out).unwrap_err();
        assert!(short.contains("10 bytes, 16 expected"), "{short}");
    }
}
