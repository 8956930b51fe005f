//! Board profiles: `board/<name>/board.toml` says which camera, format, model and thresholds a board uses.
//!
//! This file is also compiled into build.rs (`#[path]`), so the build refuses an invalid
//! profile with exactly the checks the program applies at run time. It therefore uses only
//! std, serde, toml, serde_path_to_error and thiserror.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Camera pixel formats the device decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelFormat {
    /// Motion JPEG (V4L2 `MJPG`).
    Mjpeg,
    /// Packed YUV 4:2:2 (V4L2 `YUYV`).
    Yuyv,
}

impl PixelFormat {
    /// The V4L2 FourCC.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Mjpeg => *b"MJPG",
            PixelFormat::Yuyv => *b"YUYV",
        }
    }
}

/// Which hand the wearer's events are about; the model is trained on right hands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Hand {
    #[default]
    Right,
    Left,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraProfile {
    /// V4L2 device node, e.g. `/dev/video0`.
    pub device: String,
    pub pixel_format: PixelFormat,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// Clockwise rotation applied to each frame: 0, 90, 180 or 270.
    #[serde(default)]
    pub rotation_deg: u32,
    #[serde(default)]
    pub flip_horizontal: bool,
    #[serde(default)]
    pub flip_vertical: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelProfile {
    /// Keypoint model (ONNX, card beside it as `<stem>.json`), relative to the install root.
    pub keypoints: String,
    /// Grasp classifier (ONNX + card).
    pub grasp: String,
    /// Inference threads.
    #[serde(default = "one")]
    pub threads: u32,
}

fn one() -> u32 {
    1
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogProfile {
    /// Folder for the event log and its rotated files.
    pub dir: String,
    /// fsync after each event (the log survives power loss at the cost of a flash write each).
    #[serde(default = "yes")]
    pub fsync_each_event: bool,
    /// Rotate the event log when it reaches this size.
    pub rotate_bytes: u64,
    /// Rotated files kept besides the live one.
    pub keep_files: u32,
}

fn yes() -> bool {
    true
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspProfile {
    #[serde(default)]
    pub hand: Hand,
    /// Mean keypoint confidence below which the hand counts as lost (re-detection).
    pub min_hand_confidence: f32,
    /// Mean keypoint confidence a hand must reach to start a track (on a detector box or a
    /// search window); a track then lasts down to `min_hand_confidence`. Absent: the same as
    /// `min_hand_confidence`. MediaPipe's split of detection and tracking thresholds: clutter
    /// that a detector box lands on gives the keypoint model a low, flat confidence, a hand a
    /// higher one (docs/detector.md, "A take-up confidence").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_takeup_confidence: Option<f32>,
    /// The same for a hand found by the window search (no `[detector]`, or `--no-detector`).
    /// A fixed window rarely frames the hand as a detector's box does, so the keypoint model is
    /// less confident on it. Absent: `min_takeup_confidence`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_window_takeup_confidence: Option<f32>,
    /// Smoothed class probability at which a grasp event starts.
    pub enter_confidence: f32,
    /// Smoothed class probability below which it ends (hysteresis: below `enter_confidence`).
    pub exit_confidence: f32,
    /// Frames a grasp must persist to be logged.
    pub min_event_frames: u32,
    /// Shortest event logged, first to last frame, in seconds: a shorter one is dropped when
    /// it ends and counted. Absent: no minimum. Unlike `min_event_frames`, which also sets how
    /// long a hold outlasts a missing hand, this leaves opening and fault tolerance alone and
    /// does not change with the camera's frame rate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_event_secs: Option<f64>,
    /// Largest share, in [0, 1], of an event's frames whose keypoint confidence may be under
    /// the take-up confidence (`min_takeup_confidence` with a detector, else
    /// `min_window_takeup_confidence`); an event with more is dropped when it ends and counted.
    /// A box on clutter can be taken up on a lucky frame and tracked down to
    /// `min_hand_confidence`, but the keypoint model stays unsure along it. Absent: no limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_weak_event_share: Option<f32>,
}

/// The full-frame hand detector (`detector`): where hands are while none is tracked, and a
/// check every few frames while one is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorProfile {
    /// Detector model (ONNX + card), relative to the install root.
    pub model: String,
    /// Box score (sigmoid of the centre logit) at which a detection is a hand.
    pub min_score: f32,
    /// While a hand is tracked, the detector runs every this many frames to catch a drift
    /// (no hand where the track is) or the other hand.
    pub every_frames: u32,
    /// Box score that confirms a tracked hand at a check (score hysteresis: taking a hand up
    /// needs `min_score`, keeping it a box of this on the track). Absent: `min_score` x
    /// `pipeline::TRACK_SCORE_RATIO`. At most `min_score`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track_min_score: Option<f32>,
}

impl GraspProfile {
    /// The keypoint confidence that starts a track on a detector box (`min_takeup_confidence`,
    /// or `min_hand_confidence`).
    pub fn takeup_confidence(&self) -> f32 {
        self.min_takeup_confidence.unwrap_or(self.min_hand_confidence)
    }

    /// The same for the window search (`min_window_takeup_confidence`, or the box's).
    pub fn window_takeup_confidence(&self) -> f32 {
        self.min_window_takeup_confidence.unwrap_or_else(|| self.takeup_confidence())
    }
}

impl DetectorProfile {
    /// The box score that confirms a track (`track_min_score`, or its default).
    pub fn track_score(&self) -> f32 {
        self.track_min_score.unwrap_or(self.min_score * TRACK_SCORE_RATIO)
    }
}

/// Score hysteresis: a hand is taken up at the profile's `min_score`, and a track is
/// confirmed by a box of this share of it (the keypoint model vouches for the hand too),
/// unless the profile sets `[detector] track_min_score`. Here, not in `pipeline`, because
/// build.rs validates profiles with this module alone.
pub const TRACK_SCORE_RATIO: f32 = 0.5;

/// The take-up score where nothing names one (`egograsp run --detector FILE` on a profile
/// without a `[detector]` section, `egograsp-host grasp eval --detector`): the shipped
/// boards' `min_score` since session 46 (docs/detector.md, "The take-up score at 0.4").
pub const DEFAULT_TAKEUP_SCORE: f32 = 0.4;

/// A whole board profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardProfile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub camera: CameraProfile,
    pub model: ModelProfile,
    pub log: LogProfile,
    pub grasp: GraspProfile,
    /// Without it, hands are searched for by running the keypoint model over fixed windows.
    #[serde(default)]
    pub detector: Option<DetectorProfile>,
}

/// A profile that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    #[error("field `{field}`: {reason}")]
    Field { field: String, reason: String },
    #[error("not valid TOML: {0}")]
    Syntax(String),
}

fn bad(field: &str, reason: impl Into<String>) -> ProfileError {
    ProfileError::Field { field: field.to_string(), reason: reason.into() }
}

impl BoardProfile {
    /// Parses and validates a profile's text.
    pub fn from_toml(text: &str) -> Result<Self, ProfileError> {
        let de = toml::Deserializer::parse(text).map_err(|e| ProfileError::Syntax(e.to_string()))?;
        let profile: BoardProfile = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            let reason = e.into_inner().message().to_string();
            if field == "." { ProfileError::Syntax(reason) } else { bad(&field, reason) }
        })?;
        profile.validate()?;
        Ok(profile)
    }

    /// Checks ranges and relations that the types cannot express.
    pub fn validate(&self) -> Result<(), ProfileError> {
        let c = &self.camera;
        if self.name.is_empty() || !self.name.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_') {
            return Err(bad("name", "must be non-empty letters, digits, '-' or '_'"));
        }
        if !c.device.starts_with("/dev/") {
            return Err(bad("camera.device", format!("`{}` is not a device node under /dev/", c.device)));
        }
        if !(16..=4096).contains(&c.width) || !c.width.is_multiple_of(2) {
            return Err(bad("camera.width", format!("{} is not an even number in 16..=4096", c.width)));
        }
        if !(16..=4096).contains(&c.height) {
            return Err(bad("camera.height", format!("{} is not in 16..=4096", c.height)));
        }
        if !(1..=240).contains(&c.fps) {
            return Err(bad("camera.fps", format!("{} is not in 1..=240", c.fps)));
        }
        if ![0, 90, 180, 270].contains(&c.rotation_deg) {
            return Err(bad("camera.rotation_deg", format!("{} is not 0, 90, 180 or 270", c.rotation_deg)));
        }
        for (field, path) in [("model.keypoints", &self.model.keypoints), ("model.grasp", &self.model.grasp)] {
            if !path.ends_with(".onnx") {
                return Err(bad(field, format!("`{path}` is not an .onnx file")));
            }
        }
        if !(1..=64).contains(&self.model.threads) {
            return Err(bad("model.threads", format!("{} is not in 1..=64", self.model.threads)));
        }
        if self.log.dir.is_empty() {
            return Err(bad("log.dir", "is empty"));
        }
        if self.log.rotate_bytes < 4096 {
            return Err(bad("log.rotate_bytes", format!("{} is below 4096", self.log.rotate_bytes)));
        }
        if self.log.keep_files > 1000 {
            return Err(bad("log.keep_files", format!("{} is above 1000", self.log.keep_files)));
        }
        let g = &self.grasp;
        for (field, v) in [
            ("grasp.min_hand_confidence", g.min_hand_confidence),
            ("grasp.enter_confidence", g.enter_confidence),
            ("grasp.exit_confidence", g.exit_confidence),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                return Err(bad(field, format!("{v} is not in (0, 1]")));
            }
        }
        for (field, v) in [
            ("grasp.min_takeup_confidence", g.min_takeup_confidence),
            ("grasp.min_window_takeup_confidence", g.min_window_takeup_confidence),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v >= g.min_hand_confidence && v <= 1.0)
            {
                return Err(bad(field, format!("{v} is not in [min_hand_confidence {}, 1]", g.min_hand_confidence)));
            }
        }
        if g.exit_confidence >= g.enter_confidence {
            return Err(bad(
                "grasp.exit_confidence",
                format!("{} must be below enter_confidence {} (hysteresis)", g.exit_confidence, g.enter_confidence),
            ));
        }
        if !(1..=10_000).contains(&g.min_event_frames) {
            return Err(bad("grasp.min_event_frames", format!("{} is not in 1..=10000", g.min_event_frames)));
        }
        if let Some(v) = g.min_event_secs
            && !(v.is_finite() && (0.0..=60.0).contains(&v))
        {
            return Err(bad("grasp.min_event_secs", format!("{v} is not in [0, 60] seconds")));
        }
        if let Some(v) = g.max_weak_event_share
            && !(v.is_finite() && (0.0..=1.0).contains(&v))
        {
            return Err(bad("grasp.max_weak_event_share", format!("{v} is not a share in [0, 1]")));
        }
        if let Some(d) = &self.detector {
            if !d.model.ends_with(".onnx") {
                return Err(bad("detector.model", format!("`{}` is not an .onnx file", d.model)));
            }
            if !(d.min_score.is_finite() && d.min_score > 0.0 && d.min_score < 1.0) {
                return Err(bad("detector.min_score", format!("{} is not in (0, 1)", d.min_score)));
            }
            if !(1..=10_000).contains(&d.every_frames) {
                return Err(bad("detector.every_frames", format!("{} is not in 1..=10000", d.every_frames)));
            }
            if let Some(t) = d.track_min_score
                && !(t.is_finite() && t > 0.0 && t <= d.min_score)
            {
                return Err(bad("detector.track_min_score", format!("{t} is not in (0, min_score {}]", d.min_score)));
            }
        }
        Ok(())
    }
}

/// Every `board/<name>/board.toml` under `board_root`, sorted by name. A profile's `name`
/// must equal its folder's name.
pub fn profile_paths(board_root: &Path) -> std::io::Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(board_root)? {
        let entry = entry?;
        let path = entry.path().join("board.toml");
        if entry.file_type()?.is_dir() && path.is_file() {
            out.push((entry.file_name().to_string_lossy().into_owned(), path));
        }
    }
    out.sort();
    Ok(out)
}

/// Reads and validates one profile file, checking its name against its folder.
pub fn load_profile(folder_name: &str, path: &Path) -> Result<BoardProfile, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
    let profile = BoardProfile::from_toml(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    if profile.name != folder_name {
        return Err(format!(
            "{}: field `name`: `{}` must equal its folder's name `{folder_name}`",
            path.display(),
            profile.name
        ));
    }
    Ok(profile)
}

#[cfg(test)]
mod tests {
    use super::*;

    pub const GOOD: &str = r#"
name = "test-board"
[camera]
device = "/dev/video0"
pixel_format = "mjpeg"
width = 640
height = 480
fps = 30
[model]
keypoints = "models/edge-int8.onnx"
grasp = "models/grasp-feix33.onnx"
[log]
dir = "/var/lib/egograsp"
rotate_bytes = 1048576
keep_files = 4
[grasp]
min_hand_confidence = 0.3
enter_confidence = 0.6
exit_confidence = 0.4
min_event_frames = 5
"#;

    fn field(text: &str) -> String {
        match BoardProfile::from_toml(text) {
            Err(ProfileError::Field { field, .. }) => field,
            Err(ProfileError::Syntax(s)) => format!("syntax: {s}"),
            Ok(_) => "ok".into(),
        }
    }

    #[test]
    fn good_profile_parses_with_defaults() {
        let p = BoardProfile::from_toml(GOOD).unwrap();
        assert_eq!(p.camera.pixel_format.fourcc(), *b"MJPG");
        assert_eq!(p.model.threads, 1);
        assert!(p.log.fsync_each_event);
        assert_eq!(p.grasp.hand, Hand::Right);
    }

    #[test]
    fn each_broken_field_is_named() {
        assert_eq!(field(&GOOD.replace("fps = 30", "fps = 0")), "camera.fps");
        assert_eq!(field(&GOOD.replace("fps = 30", "")), "camera");
        assert_eq!(field(&GOOD.replace("\"mjpeg\"", "\"h264\"")), "camera.pixel_format");
        assert_eq!(field(&GOOD.replace("fps = 30", "fps = 30\nfpss = 2")), "camera.fpss");
        assert_eq!(field(&GOOD.replace("width = 640", "width = \"640\"")), "camera.width");
        assert_eq!(field(&GOOD.replace("exit_confidence = 0.4", "exit_confidence = 0.7")), "grasp.exit_confidence");
        assert_eq!(field(&GOOD.replace("\"/dev/video0\"", "\"video0\"")), "camera.device");
        // Both take-up levels: in [min_hand_confidence, 1], finite, absent by default.
        type Level = fn(&GraspProfile) -> Option<f32>;
        let levels: [(&str, Level); 2] = [
            ("min_takeup_confidence", |g| g.min_takeup_confidence),
            ("min_window_takeup_confidence", |g| g.min_window_takeup_confidence),
        ];
        for (key, get) in levels {
            let with =
                |v: &str| GOOD.replace("min_hand_confidence = 0.3", &format!("min_hand_confidence = 0.3\n{key} = {v}"));
            for ok in ["0.45", "0.3", "1"] {
                assert_eq!(field(&with(ok)), "ok", "{key} = {ok}");
            }
            for bad in ["0.29", "1.5", "nan", "inf"] {
                assert_eq!(field(&with(bad)), format!("grasp.{key}"), "{key} = {bad}");
            }
            assert_eq!(get(&BoardProfile::from_toml(&with("0.45")).unwrap().grasp), Some(0.45), "{key}");
            assert_eq!(get(&BoardProfile::from_toml(GOOD).unwrap().grasp), None, "{key}");
        }
        // The effective levels: each inherits the one above it.
        let g = |t: &str| BoardProfile::from_toml(t).unwrap().grasp;
        let (plain, takeup) = (
            g(GOOD),
            g(&GOOD.replace("min_hand_confidence = 0.3", "min_hand_confidence = 0.3\nmin_takeup_confidence = 0.45")),
        );
        assert_eq!((plain.takeup_confidence(), plain.window_takeup_confidence()), (0.3, 0.3));
        assert_eq!((takeup.takeup_confidence(), takeup.window_takeup_confidence()), (0.45, 0.45));
        // The shortest event ([0, 60] s) and the weak share ([0, 1]): finite, absent by default.
        let grasp_line =
            |key: &str, v: &str| GOOD.replace("min_event_frames = 5", &format!("min_event_frames = 5\n{key} = {v}"));
        let ranges: [(&str, &[&str], &[&str]); 2] = [
            ("min_event_secs", &["0", "0.8", "60"], &["-0.1", "61", "nan", "inf", "\"1s\""]),
            ("max_weak_event_share", &["0", "0.5", "1"], &["-0.1", "1.01", "nan", "inf", "\"half\""]),
        ];
        for (key, oks, bads) in ranges {
            for ok in oks {
                assert_eq!(field(&grasp_line(key, ok)), "ok", "{key} = {ok}");
            }
            for bad in bads {
                assert_eq!(field(&grasp_line(key, bad)), format!("grasp.{key}"), "{key} = {bad}");
            }
        }
        let g = |t: &str| BoardProfile::from_toml(t).unwrap().grasp;
        assert_eq!(g(&grasp_line("min_event_secs", "0.8")).min_event_secs, Some(0.8));
        assert_eq!(g(&grasp_line("max_weak_event_share", "0.5")).max_weak_event_share, Some(0.5));
        assert_eq!((g(GOOD).min_event_secs, g(GOOD).max_weak_event_share), (None, None));
        assert_eq!(field(&GOOD.replace("edge-int8.onnx", "edge.bin")), "model.keypoints");
        assert!(field("name = [").starts_with("syntax:"));
        let det =
            format!("{GOOD}[detector]\nmodel = \"models/detector-int8.onnx\"\nmin_score = 0.5\nevery_frames = 10\n");
        assert_eq!(field(&det), "ok");
        assert_eq!(field(&det.replace("min_score = 0.5", "min_score = 1.5")), "detector.min_score");
        assert_eq!(field(&det.replace("every_frames = 10", "every_frames = 0")), "detector.every_frames");
        assert_eq!(field(&det.replace("detector-int8.onnx", "detector.pt")), "detector.model");
        assert_eq!(field(&det.replace("every_frames = 10", "")), "detector");
        // The confirming score: in (0, min_score], finite; absent, the ratio of min_score.
        let track = |v: &str| det.replace("every_frames = 10", &format!("every_frames = 10\ntrack_min_score = {v}"));
        for ok in ["0.3", "0.5", "0.01"] {
            assert_eq!(field(&track(ok)), "ok", "track_min_score = {ok}");
        }
        for bad in ["0.51", "0", "-0.1", "nan", "inf"] {
            assert_eq!(field(&track(bad)), "detector.track_min_score", "track_min_score = {bad}");
        }
        let score = |t: &str| BoardProfile::from_toml(t).unwrap().detector.unwrap().track_score();
        assert_eq!(score(&track("0.3")), 0.3);
        assert_eq!(score(&det), 0.5 * TRACK_SCORE_RATIO);
        let e = BoardProfile::from_toml(&GOOD.replace("fps = 30", "")).unwrap_err().to_string();
        assert!(e.contains("fps"), "{e}");
    }

    #[test]
    fn folder_name_must_match() {
        let dir = std::env::temp_dir().join(format!("egograsp-board-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("test-board")).unwrap();
        std::fs::create_dir_all(dir.join("other")).unwrap();
        std::fs::write(dir.join("test-board/board.toml"), GOOD).unwrap();
        std::fs::write(dir.join("other/board.toml"), GOOD).unwrap();
        let found = profile_paths(&dir).unwrap();
        assert_eq!(found.len(), 2);
        assert!(load_profile(&found[1].0, &found[1].1).is_ok());
        let e = load_profile(&found[0].0, &found[0].1).unwrap_err();
        assert!(e.contains("other/board.toml") && e.contains("`name`"), "{e}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
