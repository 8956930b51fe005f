//! The device's frame loop: hand ROI (detection when lost, tracking from the last keypoints),
//! keypoints and 3-D pose, grasp class, temporal smoothing into events, and per-stage
//! latency statistics. Buffers are allocated once, at construction.

use std::time::Instant;

use crate::board::Hand;
use crate::detector::{Detection, HandDetector, MAX_DETECTIONS};
use crate::estimate::{HandEstimate, KeypointEstimator};
use crate::events::GraspEvent;
use crate::grasp::GraspClassifier;
use crate::heatmap::CropTransform;
use crate::model::ModelError;
use crate::smoothing::{GraspSmoother, SmoothingConfig};
use crate::source::{FrameBuf, FrameMeta};
use crate::taxonomy::{Feix, NUM_FEIX};

/// The ROI side over the keypoints' bounding square (training used the same margin).
pub const ROI_MARGIN: f32 = 1.5;

/// A square region of the frame (centre and side, pixel-centre coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Square {
    pub cx: f32,
    pub cy: f32,
    pub side: f32,
}

impl Square {
    pub fn crop(&self, size: usize, mirror: bool) -> CropTransform {
        CropTransform::square(
            self.cx - 0.5 * self.side + 0.5,
            self.cy - 0.5 * self.side + 0.5,
            self.side,
            size as u32,
            mirror,
        )
    }

    /// The bounding square of the keypoints, enlarged by `ROI_MARGIN`.
    pub fn around(est: &HandEstimate, min_side: f32) -> Square {
        let (lo, hi) = keypoint_bounds(est);
        let side = ((hi[0] - lo[0]).max(hi[1] - lo[1]) * ROI_MARGIN).max(min_side);
        Square { cx: 0.5 * (lo[0] + hi[0]), cy: 0.5 * (lo[1] + hi[1]), side }
    }

    /// The square a detection gives: its box's longer side enlarged by `ROI_MARGIN`, as the
    /// keypoints' square is (the box is the joints' bounding box).
    pub fn of_detection(d: &Detection, min_side: f32) -> Square {
        Square { cx: d.cx, cy: d.cy, side: (d.w.max(d.h) * ROI_MARGIN).max(min_side) }
    }

    pub fn contains(&self, x: f32, y: f32) -> bool {
        (x - self.cx).abs() <= 0.5 * self.side && (y - self.cy).abs() <= 0.5 * self.side
    }
}

/// Lowest and highest keypoint coordinates (frame pixels).
fn keypoint_bounds(est: &HandEstimate) -> ([f32; 2], [f32; 2]) {
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for k in &est.keypoints {
        for c in 0..2 {
            lo[c] = lo[c].min(k.xy_px[c]);
            hi[c] = hi[c].max(k.xy_px[c]);
        }
    }
    (lo, hi)
}

/// The keypoints' bounding box (frame pixels) as a detection of score 1: the track's box for
/// the drift check, and what `detector eval --refine` scores.
pub fn keypoint_box(est: &HandEstimate) -> Detection {
    let (lo, hi) = keypoint_bounds(est);
    Detection {
        cx: 0.5 * (lo[0] + hi[0]),
        cy: 0.5 * (lo[1] + hi[1]),
        w: (hi[0] - lo[0]).max(1.0),
        h: (hi[1] - lo[1]).max(1.0),
        score: 1.0,
        left: false,
    }
}

/// The smallest square the keypoint model is run on, as a share of its input side: a crop is
/// never magnified more than 2x, however small a box or a collapsed estimate is.
pub const MIN_SIDE_OVER_INPUT: f32 = 0.5;

/// A detection matches a track when their boxes overlap this much (IoU), or the detection's
/// centre lies inside the track's square.
pub const TRACK_MATCH_IOU: f32 = 0.2;

pub use crate::board::TRACK_SCORE_RATIO;

/// Checks in a row that find no box on the track before it counts as a drift and is dropped.
pub const DRIFT_MISSES: u32 = 2;

/// A track whose keypoint confidence is under this multiple of `min_hand_confidence` is weak:
/// the keypoint model is barely holding it (a hand moving fast, half out of its square), so
/// the detector runs on that frame instead of waiting for the periodic check, as MediaPipe
/// re-runs its palm detector on a low landmark score. A box on the track then re-seeds the
/// square: the next frame's keypoint run takes the box's square instead of the one the weak
/// keypoints give (so no frame runs the keypoint model twice after a detector pass, and a
/// frame's work stays at one detector pass and one keypoint run). A weak track with no box on
/// it is dropped at once, and the next frame, with no track, runs the detector.
pub const WEAK_TRACK_RATIO: f32 = 1.5;

/// Detection windows evaluated per frame while no hand is tracked. The search is spread over
/// frames (the large windows first) so that a frame without a hand costs a few model runs,
/// not all of them: the frame rate holds while the wearer's hand is out of view.
pub const SEARCH_WINDOWS_PER_FRAME: usize = 1;

/// Windows searched when no hand is tracked: two scales, overlapping, over the frame.
pub fn detection_windows(width: usize, height: usize) -> heapless::Vec<Square, 16> {
    let mut out = heapless::Vec::new();
    let (w, h) = (width as f32, height as f32);
    let short = w.min(h);
    for (scale, nx, ny) in [(1.0f32, 3usize, 1usize), (0.6, 3, 2)] {
        let side = short * scale;
        for iy in 0..ny {
            for ix in 0..nx {
                let fx = if nx > 1 { ix as f32 / (nx - 1) as f32 } else { 0.5 };
                let fy = if ny > 1 { iy as f32 / (ny - 1) as f32 } else { 0.5 };
                let cx = 0.5 * side + fx * (w - side) - 0.5;
                let cy = 0.5 * side + fy * (h - side) - 0.5;
                let _ = out.push(Square { cx, cy, side });
            }
        }
    }
    out
}

/// Finds the hand in a still image as the device does when it has lost it, but over every
/// detection window at once (a still image has no next frame to spread the search over):
/// the most confident window's keypoints give the square the estimate is refined on. The
/// refined estimate is left in `out`; returns its mean confidence.
pub fn detect_still(
    estimator: &mut KeypointEstimator,
    frame: crate::preprocess::RgbView<'_>,
    mirror: bool,
    scratch: &mut HandEstimate,
    out: &mut HandEstimate,
) -> Result<f32, ModelError> {
    let size = estimator.input_size();
    let min_side = size as f32 * MIN_SIDE_OVER_INPUT;
    let mut best: Option<(Square, f32)> = None;
    for w in detection_windows(frame.width, frame.height) {
        estimator.estimate(frame, &w.crop(size, mirror), scratch)?;
        let c = scratch.mean_confidence();
        if best.is_none_or(|(_, b)| c > b) {
            best = Some((Square::around(scratch, min_side), c));
        }
    }
    let Some((roi, _)) = best else { return Ok(0.0) };
    estimator.estimate(frame, &roi.crop(size, mirror), out)?;
    Ok(out.mean_confidence())
}

/// Runs the keypoint model on a detection's square (`Square::of_detection` with the smallest
/// side the tracker uses, mirrored for a left hand), as a hand is taken up; returns the mean
/// keypoint confidence, which the take-up level is compared with.
pub fn estimate_on_detection(
    estimator: &mut KeypointEstimator,
    frame: crate::preprocess::RgbView<'_>,
    d: &Detection,
    out: &mut HandEstimate,
) -> Result<f32, ModelError> {
    let size = estimator.input_size();
    let square = Square::of_detection(d, size as f32 * MIN_SIDE_OVER_INPUT);
    estimator.estimate(frame, &square.crop(size, d.left), out)?;
    Ok(out.mean_confidence())
}

/// Finds the hand in a still image with the detector, as the device does on a frame where it
/// has lost the hand: the strongest box (of side `prefer_left` if there is one) gives the
/// square, mirrored for a left hand, and the estimate is refined once on its keypoints'
/// square. The estimate is left in `out`; returns the hand's side, or None where the
/// detector finds no hand.
pub fn detect_still_with(
    detector: &mut HandDetector,
    estimator: &mut KeypointEstimator,
    frame: crate::preprocess::RgbView<'_>,
    prefer_left: Option<bool>,
    out: &mut HandEstimate,
) -> Result<Option<bool>, ModelError> {
    let mut dets = heapless::Vec::new();
    detector.detect(frame, &mut dets)?;
    let pick = prefer_left.and_then(|l| dets.iter().find(|d| d.left == l)).or_else(|| dets.first()).copied();
    let Some(d) = pick else { return Ok(None) };
    let size = estimator.input_size();
    let min_side = size as f32 * MIN_SIDE_OVER_INPUT;
    estimate_on_detection(estimator, frame, &d, out)?;
    let refined = Square::around(out, min_side);
    estimator.estimate(frame, &refined.crop(size, d.left), out)?;
    Ok(Some(d.left))
}

/// Stages timed per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Capture = 0,
    Detect = 1,
    Keypoints = 2,
    Grasp = 3,
    Log = 4,
    Total = 5,
    /// The pipeline's own work on a decoded frame (total less capture and log): what a
    /// hand tracker's per-frame call covers.
    Process = 6,
}

const NUM_STAGES: usize = 7;

pub const STAGES: [(&str, Stage); NUM_STAGES] = [
    ("capture+decode", Stage::Capture),
    ("detect (detector pass: lost, weak or a check)", Stage::Detect),
    ("keypoints (crop+model+decode)", Stage::Keypoints),
    ("grasp (classifier+smoothing)", Stage::Grasp),
    ("log", Stage::Log),
    ("process (decoded frame in, grasp out)", Stage::Process),
    ("total", Stage::Total),
];

const WINDOW: usize = 1024;

/// A fixed ring of the last latencies of each stage (milliseconds).
#[derive(Debug, Clone)]
pub struct Latencies {
    ring: [[f32; WINDOW]; NUM_STAGES],
    count: [usize; NUM_STAGES],
    scratch: [f32; WINDOW],
}

impl Default for Latencies {
    fn default() -> Self {
        Latencies { ring: [[0.0; WINDOW]; NUM_STAGES], count: [0; NUM_STAGES], scratch: [0.0; WINDOW] }
    }
}

impl Latencies {
    /// Forgets every sample (the end of a benchmark's warm-up).
    pub fn clear(&mut self) {
        self.count = [0; NUM_STAGES];
    }

    pub fn record(&mut self, stage: Stage, ms: f32) {
        let s = stage as usize;
        self.ring[s][self.count[s] % WINDOW] = ms;
        self.count[s] += 1;
    }

    /// (p50, p95, samples) over the window, sorting a fixed scratch copy.
    pub fn percentiles(&mut self, stage: Stage) -> Option<(f32, f32, usize)> {
        let s = stage as usize;
        let n = self.count[s].min(WINDOW);
        if n == 0 {
            return None;
        }
        self.scratch[..n].copy_from_slice(&self.ring[s][..n]);
        let v = &mut self.scratch[..n];
        v.sort_unstable_by(|a, b| a.total_cmp(b));
        let at = |q: f32| v[((q * (n - 1) as f32).round() as usize).min(n - 1)];
        Some((at(0.5), at(0.95), self.count[s]))
    }
}

/// Thresholds of the frame loop (from the board profile).
#[derive(Debug, Clone, Copy)]
pub struct PipelineConfig {
    pub hand: Hand,
    pub min_hand_confidence: f32,
    /// The keypoint confidence a new hand must reach to start a track (at least
    /// `min_hand_confidence`; a track then lasts down to that).
    pub min_takeup_confidence: f32,
    /// The same for a hand found by the window search (no detector).
    pub min_window_takeup_confidence: f32,
    pub smoothing: SmoothingConfig,
    /// Wall-clock epoch (s) of stream time 0.
    pub epoch_s: f64,
    /// With a detector: while a hand is tracked, check it every this many frames (0: never).
    pub detect_every: u32,
    /// With a detector: the box score that confirms a track at a check, at most the
    /// detector's take-up score (a larger value is clamped to it).
    pub track_min_score: f32,
}

/// What one frame gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameResult {
    pub hand: bool,
    pub detected: bool,
    pub confidence: f32,
    pub class: Option<usize>,
}

pub struct Pipeline {
    cfg: PipelineConfig,
    estimator: KeypointEstimator,
    detector: Option<HandDetector>,
    dets: heapless::Vec<Detection, MAX_DETECTIONS>,
    /// The tracked hand is a left one (its crops are mirrored).
    track_left: bool,
    /// Frames tracked since the detector last ran.
    since_check: u32,
    /// Checks in a row without a box on the track.
    check_misses: u32,
    /// The detector network's own time on this frame (letterbox, model, decode), ms: the
    /// detect stage; the keypoint runs a detection leads to are the keypoint stage's.
    detector_ms: f32,
    /// The square (and side) the next frame's keypoint run takes instead of the track's: a
    /// weak track's re-seed from the box on it. The keypoint model then runs on it in the next
    /// frame, not a second time in this one.
    next_square: Option<(Square, bool)>,
    /// The score at which a detection starts a track (the profile's `min_score`).
    acquire_score: f32,
    classifier: GraspClassifier,
    smoother: GraspSmoother,
    roi: Option<Square>,
    /// The next detection window of the spread-out search.
    search_cursor: usize,
    estimate: HandEstimate,
    candidate: HandEstimate,
    probs: [f32; NUM_FEIX],
    pub latencies: Latencies,
    pub frames: u64,
    pub hand_frames: u64,
    pub detections: u64,
    /// Frames whose time was not after the previous frame's (a driver repeating or
    /// stepping back its timestamp) or not a number: they get the previous time.
    pub time_repairs: u64,
    /// Detector passes that saw two hands or more.
    pub multi_hand_frames: u64,
    /// Tracks dropped because the detector saw no hand where they were.
    pub drift_drops: u64,
    /// Weak tracks (`WEAK_TRACK_RATIO`) that the detector re-seeded from a box on them.
    pub weak_reseeds: u64,
    /// Weak tracks dropped because the detector saw no hand where they were.
    pub weak_drops: u64,
    /// Detector boxes not taken up because the keypoint model's confidence on them, though at
    /// `min_hand_confidence` or more, stayed under `min_takeup_confidence`.
    pub takeup_refusals: u64,
    last_time_s: f64,
}

impl Pipeline {
    /// A pipeline that searches for hands with the keypoint model over fixed windows.
    pub fn new(cfg: PipelineConfig, estimator: KeypointEstimator, classifier: GraspClassifier) -> Self {
        Self::with_detector(cfg, estimator, None, classifier)
    }

    /// A pipeline whose hands come from `detector` (or the window search without one).
    pub fn with_detector(
        cfg: PipelineConfig,
        estimator: KeypointEstimator,
        mut detector: Option<HandDetector>,
        classifier: GraspClassifier,
    ) -> Self {
        let classes = classifier.taxonomy.num_classes();
        // The detector decodes down to the confirming score; taking a hand up needs the full one.
        let acquire_score = detector.as_ref().map_or(1.0, |d| d.min_score);
        if let Some(d) = detector.as_mut() {
            // A config without a valid confirming score (0, NaN) falls back to the ratio.
            let track = if cfg.track_min_score > 0.0 { cfg.track_min_score } else { acquire_score * TRACK_SCORE_RATIO };
            d.min_score = track.min(acquire_score);
        }
        Pipeline {
            smoother: GraspSmoother::new(cfg.smoothing, classes),
            track_left: cfg.hand == Hand::Left,
            cfg,
            estimator,
            detector,
            dets: heapless::Vec::new(),
            since_check: 0,
            check_misses: 0,
            acquire_score,
            multi_hand_frames: 0,
            drift_drops: 0,
            weak_reseeds: 0,
            detector_ms: 0.0,
            next_square: None,
            weak_drops: 0,
            takeup_refusals: 0,
            classifier,
            roi: None,
            search_cursor: 0,
            estimate: HandEstimate::default(),
            candidate: HandEstimate::default(),
            probs: [0.0; NUM_FEIX],
            latencies: Latencies::default(),
            frames: 0,
            hand_frames: 0,
            detections: 0,
            time_repairs: 0,
            last_time_s: f64::NEG_INFINITY,
        }
    }

    fn mirror(&self) -> bool {
        self.cfg.hand == Hand::Left
    }

    /// Keypoint model runs so far (at most one per frame with a detector).
    pub fn keypoint_runs(&self) -> u64 {
        self.estimator.runs()
    }

    /// Whether hands come from a detector.
    pub fn has_detector(&self) -> bool {
        self.detector.is_some()
    }

    /// The detector's boxes of the last frame it ran on (down to the confirming score).
    pub fn detections(&self) -> &[Detection] {
        &self.dets
    }

    /// The score at which a box starts a track.
    pub fn acquire_score(&self) -> f32 {
        self.acquire_score
    }

    /// The score at which a box on a track confirms it (the detector decodes down to it);
    /// `None` without a detector.
    pub fn track_score(&self) -> Option<f32> {
        self.detector.as_ref().map(|d| d.min_score)
    }

    /// Runs one frame; an event that ended on it is written to `event`.
    pub fn process(
        &mut self,
        frame: &FrameBuf,
        mut meta: FrameMeta,
        event: &mut Option<GraspEvent>,
    ) -> Result<FrameResult, ModelError> {
        *event = None;
        self.frames += 1;
        // Event times must never run backwards (an event ending before it starts): a frame
        // time that is not after the last one is held at the last one.
        if meta.time_s.is_nan() || meta.time_s <= self.last_time_s {
            self.time_repairs += 1;
            meta.time_s = if self.last_time_s.is_finite() { self.last_time_s } else { 0.0 };
        }
        self.last_time_s = meta.time_s;
        let size = self.estimator.input_size();
        let min_side = size as f32 * MIN_SIDE_OVER_INPUT;
        let t0 = Instant::now();
        let mut conf = 0.0;
        let mut lost_now = false;
        if let Some(roi) = self.roi {
            self.estimator.estimate(frame.view(), &roi.crop(size, self.track_left), &mut self.estimate)?;
            conf = self.estimate.mean_confidence();
            lost_now = conf < self.cfg.min_hand_confidence;
        }
        let t1 = Instant::now();
        self.detector_ms = 0.0;
        let detected = if self.detector.is_some() {
            // A track lost on this frame is looked for on the next, as MediaPipe does: no frame
            // runs the keypoint model, the detector and the keypoint model again.
            !lost_now && self.find_with_detector(frame, &mut conf, min_side)?
        } else {
            self.find_with_windows(frame, &mut conf, min_side)?
        };
        let t2 = Instant::now();
        let hand = conf >= self.cfg.min_hand_confidence;
        self.roi = hand.then(|| Square::around(&self.estimate, min_side));
        let mut class = None;
        let ended = if hand {
            self.hand_frames += 1;
            let classes = self.classifier.taxonomy.num_classes();
            let ok =
                self.classifier.classify_side(&self.estimate.joints_mm, self.track_left, &mut self.probs[..classes])?;
            if ok {
                class = Some(
                    self.probs[..classes]
                        .iter()
                        .enumerate()
                        .fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b })
                        .0,
                );
                self.smoother.update(meta.time_s, Some((&self.probs[..classes], conf)))
            } else {
                self.smoother.update(meta.time_s, None)
            }
        } else {
            self.smoother.update(meta.time_s, None)
        };
        if let Some(e) = ended {
            *event = self.to_event(e);
        }
        // After this frame's classification, which read the hand with the side its crop had.
        if let Some((square, left)) = self.next_square.take() {
            self.roi = Some(square);
            self.track_left = left;
        }
        let t4 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f32() * 1e3;
        // The detect stage is the detector's pass (with no detector, the window search, which
        // is keypoint runs standing in for one); the keypoint model's runs on what it found
        // (take-up, re-seed) are keypoint time.
        let search_ms = ms(t1, t2);
        let detect_ms = if self.detector.is_some() { self.detector_ms } else { search_ms };
        if detected {
            self.latencies.record(Stage::Detect, detect_ms);
        }
        self.latencies.record(Stage::Keypoints, ms(t0, t1) + if detected { search_ms - detect_ms } else { search_ms });
        self.latencies.record(Stage::Grasp, ms(t2, t4));
        Ok(FrameResult { hand, detected, confidence: conf, class })
    }

    /// The window search (no detector): run when no hand is tracked or the track's
    /// confidence fell; leaves the estimate and its confidence in `conf`.
    fn find_with_windows(&mut self, frame: &FrameBuf, conf: &mut f32, min_side: f32) -> Result<bool, ModelError> {
        if self.roi.is_some() && *conf >= self.cfg.min_hand_confidence {
            return Ok(false);
        }
        let size = self.estimator.input_size();
        let mirror = self.mirror();
        self.track_left = mirror;
        self.detections += 1;
        let mut best: Option<(Square, f32)> = None;
        let windows = detection_windows(frame.width, frame.height);
        if self.roi.is_some() {
            // Just lost: restart the sweep with the large windows.
            self.search_cursor = 0;
        }
        for _ in 0..SEARCH_WINDOWS_PER_FRAME.min(windows.len()) {
            let w = windows[self.search_cursor % windows.len()];
            self.search_cursor = (self.search_cursor + 1) % windows.len();
            self.estimator.estimate(frame.view(), &w.crop(size, mirror), &mut self.candidate)?;
            let c = self.candidate.mean_confidence();
            if best.is_none_or(|(_, b)| c > b) {
                best = Some((Square::around(&self.candidate, min_side), c));
            }
        }
        self.roi = None;
        *conf = 0.0;
        if let Some((roi, c)) = best
            && c >= self.cfg.min_hand_confidence * 0.8
        {
            // Refine on the square the detection's keypoints give.
            self.estimator.estimate(frame.view(), &roi.crop(size, mirror), &mut self.estimate)?;
            *conf = self.estimate.mean_confidence();
        }
        if *conf < self.cfg.min_window_takeup_confidence {
            *conf = 0.0;
        }
        if *conf >= self.cfg.min_hand_confidence {
            self.search_cursor = 0;
        }
        Ok(true)
    }

    /// The detector: run when no hand is tracked, when the track's confidence fell, and every
    /// `detect_every` tracked frames. A hand is taken up only from a box scoring the profile's
    /// `min_score`: where it finds none, the frame has no hand, whatever the keypoint model
    /// says. A track is confirmed by a box on it scoring `track_min_score`; after
    /// `DRIFT_MISSES` checks in a row without one it is dropped (a drift) and the strongest box
    /// taken instead, of the board's side if there is one.
    fn find_with_detector(&mut self, frame: &FrameBuf, conf: &mut f32, min_side: f32) -> Result<bool, ModelError> {
        let tracking = self.roi.is_some() && *conf >= self.cfg.min_hand_confidence;
        let weak = tracking && *conf < self.cfg.min_hand_confidence * WEAK_TRACK_RATIO;
        let check = tracking && self.cfg.detect_every > 0 && self.since_check + 1 >= self.cfg.detect_every;
        if tracking && !check && !weak {
            self.since_check += 1;
            return Ok(false);
        }
        let Some(detector) = self.detector.as_mut() else { return Ok(false) };
        self.detections += 1;
        self.since_check = 0;
        let t = Instant::now();
        detector.detect(frame.view(), &mut self.dets)?;
        self.detector_ms = t.elapsed().as_secs_f32() * 1e3;
        if self.dets.len() >= 2 {
            self.multi_hand_frames += 1;
        }
        if tracking {
            let track = keypoint_box(&self.estimate);
            let roi = self.roi.unwrap_or(Square { cx: track.cx, cy: track.cy, side: 0.0 });
            let on_track = |d: &&Detection| d.iou(&track) >= TRACK_MATCH_IOU || roi.contains(d.cx, d.cy);
            // The boxes are sorted by score: the first on the track is its best.
            if let Some(d) = self.dets.iter().find(on_track).copied() {
                self.check_misses = 0;
                if weak {
                    self.weak_reseeds += 1;
                    self.next_square = Some((Square::of_detection(&d, min_side), d.left));
                }
                return Ok(true);
            }
            self.check_misses += 1;
            if !weak && self.check_misses < DRIFT_MISSES {
                return Ok(true);
            }
            if weak {
                self.weak_drops += 1;
            } else {
                self.drift_drops += 1;
            }
        }
        self.check_misses = 0;
        self.roi = None;
        *conf = 0.0;
        if tracking {
            // This frame ran the keypoint model on the dropped track already: the next frame
            // has no track, so the detector runs on it and takes a hand up there.
            return Ok(true);
        }
        let preferred_left = self.cfg.hand == Hand::Left;
        let strong = |d: &&Detection| d.score >= self.acquire_score;
        let pick = self
            .dets
            .iter()
            .filter(strong)
            .find(|d| d.left == preferred_left)
            .or_else(|| self.dets.iter().find(strong))
            .copied();
        if let Some(d) = pick {
            self.track_left = d.left;
            *conf = estimate_on_detection(&mut self.estimator, frame.view(), &d, &mut self.estimate)?;
            if *conf < self.cfg.min_takeup_confidence {
                if *conf >= self.cfg.min_hand_confidence {
                    self.takeup_refusals += 1;
                }
                *conf = 0.0;
            }
        }
        Ok(true)
    }

    fn to_event(&self, e: crate::smoothing::SmoothedEvent) -> Option<GraspEvent> {
        let feix = match self.classifier.taxonomy {
            crate::taxonomy::Taxonomy::Feix33 => Feix::from_index(e.class).ok()?,
            crate::taxonomy::Taxonomy::Cutkosky17 => return None,
        };
        let ck = feix.cutkosky();
        Some(GraspEvent {
            start: self.cfg.epoch_s + e.start,
            end: self.cfg.epoch_s + e.end,
            feix: feix.number(),
            feix_name: feix.name().to_string(),
            cutkosky: ck.number(),
            cutkosky_name: ck.name().to_string(),
            confidence: e.confidence,
            frames: e.frames,
        })
    }

    /// Events the smoothing dropped for lasting less than `min_secs`.
    pub fn short_events(&self) -> u32 {
        self.smoother.short_dropped()
    }

    /// Events the smoothing dropped for having too many frames under the take-up level.
    pub fn weak_events(&self) -> u32 {
        self.smoother.weak_dropped()
    }

    /// Ends a running event at the end of the stream.
    pub fn flush(&mut self) -> Option<GraspEvent> {
        self.smoother.flush().and_then(|e| self.to_event(e))
    }
}
