//! The device program's commands and the one place where errors become exit codes.

use std::path::{Path, PathBuf};

use crate::board::BoardProfile;
use crate::build_info;
use crate::model::{ModelError, load_card};

/// The board profile that plain `egograsp` uses.
pub const DEFAULT_BOARD: &str = "generic-aarch64";

/// Everything that stops the device program, grouped by what the user must fix.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    #[error("board profile {origin}: {message}")]
    Profile { origin: String, message: String },
    #[error("unknown board `{name}`: known boards are {known}; or pass a path to a board.toml")]
    UnknownBoard { name: String, known: String },
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("camera {device}: {reason}")]
    Camera { device: String, reason: String },
    #[error("{0}")]
    Usage(String),
    #[error("replay {message}")]
    Replay { message: String },
    #[error("{message}")]
    Log { message: String },
}

impl AppError {
    /// Exit codes: 2 is clap's usage error; each class of problem has its own code so that a
    /// supervisor (systemd, a deploy script) can tell a missing camera from a broken install.
    pub fn exit_code(&self) -> i32 {
        match self {
            AppError::Profile { .. } | AppError::UnknownBoard { .. } => 3,
            AppError::Model(_) => 4,
            AppError::Camera { .. } => 5,
            AppError::Io { .. } | AppError::Log { .. } => 6,
            AppError::Replay { .. } => 7,
            AppError::Usage(_) => 2,
        }
    }
}

/// Resolves a board argument: the name of an embedded profile or the path of a board.toml.
pub fn load_board(arg: &str) -> Result<BoardProfile, AppError> {
    let path = Path::new(arg);
    if arg.ends_with(".toml") || path.is_file() {
        let text = std::fs::read_to_string(path).map_err(|source| AppError::Io { path: path.into(), source })?;
        return BoardProfile::from_toml(&text)
            .map_err(|e| AppError::Profile { origin: path.display().to_string(), message: e.to_string() });
    }
    let text = build_info::board_text(arg).ok_or_else(|| AppError::UnknownBoard {
        name: arg.to_string(),
        known: build_info::BOARDS.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "),
    })?;
    BoardProfile::from_toml(text)
        .map_err(|e| AppError::Profile { origin: format!("board/{arg}/board.toml"), message: e.to_string() })
}

/// The install root that relative model paths hang from: `--root`, else `$EGOGRASP_ROOT`,
/// else the working directory when it holds models/, else the executable's parent's parent
/// (`/opt/egograsp/bin/egograsp` → `/opt/egograsp`).
pub fn install_root(explicit: Option<&Path>) -> PathBuf {
    if let Some(p) = explicit {
        return p.to_path_buf();
    }
    if let Some(p) = std::env::var_os("EGOGRASP_ROOT") {
        return PathBuf::from(p);
    }
    if Path::new("models").is_dir() {
        return PathBuf::from(".");
    }
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().and_then(Path::parent).map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

/// `egograsp check`: validates a profile, its models and its camera, reporting each line to
/// `report` as it passes, so that a failing camera still shows that profile and models are fine.
pub fn check(board: &BoardProfile, root: &Path, report: &mut dyn FnMut(&str)) -> Result<(), AppError> {
    report(&format!(
        "board {}: {} {}x{} @ {} fps from {}",
        board.name,
        String::from_utf8_lossy(&board.camera.pixel_format.fourcc()),
        board.camera.width,
        board.camera.height,
        board.camera.fps,
        board.camera.device
    ));
    let g = &board.grasp;
    report(&format!(
        "grasp: {:?} hand, take-up at keypoint confidence {:.2} (window search {:.2}), tracked down to {:.2}; \
         events from {:.2} to {:.2}, {} frames and {:.2} s or more, at most {:.0} % of their frames under take-up",
        g.hand,
        g.takeup_confidence(),
        g.window_takeup_confidence(),
        g.min_hand_confidence,
        g.enter_confidence,
        g.exit_confidence,
        g.min_event_frames,
        g.min_event_secs.unwrap_or(0.0),
        g.max_weak_event_share.unwrap_or(1.0) * 100.0
    ));
    if let Some(d) = &board.detector {
        report(&format!(
            "detector: take-up at box score {:.2}, a track confirmed at {:.2}, checked every {} frames",
            d.min_score,
            d.track_score(),
            d.every_frames
        ));
    }
    let detector = board.detector.as_ref().map(|d| &d.model);
    for rel in [Some(&board.model.keypoints), Some(&board.model.grasp), detector].into_iter().flatten() {
        let path = root.join(rel);
        let card = load_card(&path)?;
        report(&format!("model {}: {} ({:?}, {:?})", path.display(), card.name, card.kind, card.precision));
        if let (crate::contract::Precision::Int8, Some(why)) = (card.precision, crate::model::int8_slow_here()) {
            report(&format!("  note: {why}"));
        }
    }
    let device = Path::new(&board.camera.device);
    if !device.exists() {
        return Err(AppError::Camera { device: board.camera.device.clone(), reason: "no such device node".into() });
    }
    report(&format!("camera {}: present", device.display()));
    Ok(())
}

/// The bundled replay clip that plain `egograsp` plays.
pub const DEMO_CLIP: &str = "clips/demo";

/// Where frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A folder of frames with clip.json (or images in name order).
    Replay(PathBuf),
    /// A V4L2 device node; the profile gives format, size and rate.
    Camera(String),
}

/// Options of `egograsp run` / `egograsp bench`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub board: BoardProfile,
    pub root: PathBuf,
    pub input: Input,
    /// Replay at the clip's own rate behind the capture thread (frames the pipeline cannot
    /// keep up with are dropped, as from a camera).
    pub realtime: bool,
    pub events: Option<PathBuf>,
    pub hand: Option<crate::board::Hand>,
    pub keypoint_model: Option<PathBuf>,
    /// Detector instead of the profile's; ignored with `no_detector`.
    pub detector_model: Option<PathBuf>,
    /// The window search even where the profile names a detector.
    pub no_detector: bool,
    /// Run the keypoint model and the detector in this precision instead of the profile's:
    /// each model file's `-int8.onnx` / `-f32.onnx` sibling. On x86 CPUs with AVX2 but no
    /// AVX-512 VNNI, tract's int8 kernels run 5-50x slower than its f32 ones (docs/speed.md).
    pub precision: Option<crate::contract::Precision>,
    pub print_events: bool,
    pub stats_every_s: f64,
    /// Passes over a replayed clip whose latencies count (`bench --loops`); at least one.
    pub replay_passes: u32,
    /// Passes before those, run and logged but left out of the latencies (`bench`'s warm-up:
    /// the first runs of a model pay for lazy allocations and cold caches).
    pub warm_up_passes: u32,
}

impl RunOptions {
    /// The bundled defaults: the default board's models on the bundled clip.
    pub fn demo(root: &Path) -> Result<Self, AppError> {
        Ok(RunOptions {
            board: load_board(DEFAULT_BOARD)?,
            root: root.to_path_buf(),
            input: Input::Replay(root.join(DEMO_CLIP)),
            realtime: false,
            events: None,
            hand: None,
            keypoint_model: None,
            detector_model: None,
            no_detector: false,
            precision: None,
            print_events: true,
            stats_every_s: 10.0,
            replay_passes: 1,
            warm_up_passes: 0,
        })
    }
}

/// Events a run keeps in its summary; a long run counts the rest (they are in the log).
pub const MAX_KEPT_EVENTS: usize = 4096;

/// What a finished run reports.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    pub frames: u64,
    pub hand_frames: u64,
    pub detections: u64,
    pub decode_failures: u64,
    pub dropped: u64,
    /// The run's first `MAX_KEPT_EVENTS` events (all of them in any test or clip replay).
    pub events: Vec<crate::events::GraspEvent>,
    /// Every event of the run.
    pub events_total: u64,
    /// Frames whose timestamp was repeated or stepped back (held at the previous time).
    pub time_repairs: u64,
    /// Tracks dropped by a periodic check that found no box on them (`Pipeline::drift_drops`).
    pub drift_drops: u64,
    /// Weak tracks re-seeded from a box on them, and weak tracks dropped for want of one.
    pub weak_reseeds: u64,
    pub weak_drops: u64,
    /// Detector boxes refused because the keypoint confidence on them was under the take-up level.
    pub takeup_refusals: u64,
    /// Events dropped for lasting less than the board's `min_event_secs`.
    pub short_events: u64,
    /// Events dropped for having more than the board's `max_weak_event_share` of their frames
    /// under the take-up confidence.
    pub weak_events: u64,
    pub elapsed_s: f64,
    /// Wall-clock epoch (s) of stream time 0: event times minus this are clip times.
    pub epoch_s: f64,
    /// (stage name, p50 ms, p95 ms, samples)
    pub stages: Vec<(&'static str, f32, f32, usize)>,
}

/// The run's event log with the board's settings, when `--events` names one.
pub fn open_event_log(opts: &RunOptions) -> Result<Option<crate::events::EventLog>, AppError> {
    let Some(path) = &opts.events else { return Ok(None) };
    crate::events::EventLog::open(crate::events::LogConfig {
        path: path.clone(),
        fsync_each_event: opts.board.log.fsync_each_event,
        rotate_bytes: opts.board.log.rotate_bytes,
        keep_files: opts.board.log.keep_files,
    })
    .map(Some)
    .map_err(|e| AppError::Log { message: e.to_string() })
}

/// Wall-clock seconds since the Unix epoch (0 if the clock is before it).
pub(crate) fn now_epoch_s() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

impl RunOptions {
    /// The detector model, its take-up and track scores and its check period, where the run
    /// uses one.
    pub fn detector(&self) -> Option<DetectorRun> {
        if self.no_detector {
            return None;
        }
        let profile = self.board.detector.as_ref();
        let path = self.detector_model.clone().or_else(|| profile.map(|d| self.root.join(&d.model)))?;
        let path = self.precision.map_or(path.clone(), |p| with_precision(&path, p));
        let min_score = profile.map_or(crate::board::DEFAULT_TAKEUP_SCORE, |d| d.min_score);
        Some(DetectorRun {
            path,
            min_score,
            track_min_score: profile.map_or(min_score * crate::board::TRACK_SCORE_RATIO, |d| d.track_score()),
            every_frames: profile.map_or(10, |d| d.every_frames),
        })
    }

    /// The keypoint model: `--model`, else the profile's, in the asked precision.
    pub fn keypoint_path(&self) -> PathBuf {
        let path = self.keypoint_model.clone().unwrap_or_else(|| self.root.join(&self.board.model.keypoints));
        self.precision.map_or(path.clone(), |p| with_precision(&path, p))
    }
}

/// The detector a run uses (`RunOptions::detector`).
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorRun {
    pub path: PathBuf,
    /// Box score that takes a hand up.
    pub min_score: f32,
    /// Box score that confirms a tracked hand (at most `min_score`).
    pub track_min_score: f32,
    pub every_frames: u32,
}

/// The file of a model in another precision: the shipped models come in pairs named
/// `NAME-int8.onnx` and `NAME-f32.onnx`. A name without either suffix is kept (its card's
/// precision is checked at load, so a mismatch is still refused).
pub fn with_precision(path: &Path, precision: crate::contract::Precision) -> PathBuf {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else { return path.to_path_buf() };
    let Some(stem) = name.strip_suffix("-int8.onnx").or_else(|| name.strip_suffix("-f32.onnx")) else {
        return path.to_path_buf();
    };
    path.with_file_name(format!("{stem}-{}.onnx", precision.name()))
}

/// Refuses a model whose card says another precision than the run asked for.
fn check_precision(opts: &RunOptions, card: &crate::contract::ModelCard, path: &Path) -> Result<(), AppError> {
    match opts.precision {
        Some(p) if card.precision != p => Err(AppError::Usage(format!(
            "{}: --precision {} asked, but its card says {}",
            path.display(),
            p.name(),
            card.precision.name()
        ))),
        _ => Ok(()),
    }
}

/// Loads the models of a run and builds the pipeline.
pub fn build_pipeline(opts: &RunOptions, epoch_s: f64) -> Result<crate::pipeline::Pipeline, AppError> {
    use crate::estimate::KeypointEstimator;
    use crate::grasp::GraspClassifier;
    use crate::model::LoadedModel;
    let kp = opts.keypoint_path();
    let kp_model = LoadedModel::load(&kp)?;
    check_precision(opts, &kp_model.card, &kp)?;
    if let (crate::contract::Precision::Int8, Some(why)) = (kp_model.card.precision, crate::model::int8_slow_here()) {
        log::warn!("{}: {why}", kp.display());
    }
    let estimator = KeypointEstimator::new(kp_model)?;
    let classifier = GraspClassifier::new(LoadedModel::load(&opts.root.join(&opts.board.model.grasp))?)?;
    let g = &opts.board.grasp;
    let cfg = crate::pipeline::PipelineConfig {
        hand: opts.hand.unwrap_or(g.hand),
        min_hand_confidence: g.min_hand_confidence,
        min_takeup_confidence: g.takeup_confidence(),
        min_window_takeup_confidence: g.window_takeup_confidence(),
        smoothing: crate::smoothing::SmoothingConfig {
            enter: g.enter_confidence,
            exit: g.exit_confidence,
            min_frames: g.min_event_frames,
            min_secs: g.min_event_secs.unwrap_or(0.0),
            // Weak: under the level that took the hand up, the box's or the window search's.
            weak_below: if opts.detector().is_some() { g.takeup_confidence() } else { g.window_takeup_confidence() },
            max_weak_share: g.max_weak_event_share.unwrap_or(1.0),
            alpha: 0.5,
        },
        epoch_s,
        detect_every: opts.detector().map_or(0, |d| d.every_frames),
        track_min_score: opts.detector().map_or(0.0, |d| d.track_min_score),
    };
    let detector = match opts.detector() {
        Some(run) => {
            let d = crate::detector::HandDetector::load(&run.path, run.min_score)?;
            check_precision(opts, d.card(), &run.path)?;
            Some(d)
        }
        None => None,
    };
    Ok(crate::pipeline::Pipeline::with_detector(cfg, estimator, detector, classifier))
}

/// `egograsp run`: models first (a missing model is what a fresh install most needs to hear
/// about), then the source, then the frame loop until the source ends.
pub fn run(opts: &RunOptions) -> Result<RunSummary, AppError> {
    use crate::capture::ThreadedSource;
    use crate::source::{PacedSource, ReplaySource};
    let kp = opts.keypoint_path();
    // Cards first: a missing file, a bad card or a precision the run did not ask for is
    // refused before the source opens.
    check_precision(opts, &load_card(&kp)?, &kp)?;
    load_card(&opts.root.join(&opts.board.model.grasp))?;
    if let Some(DetectorRun { path: det, .. }) = opts.detector() {
        check_precision(opts, &load_card(&det)?, &det)?;
    }
    match &opts.input {
        Input::Replay(dir) => {
            let source = ReplaySource::open(dir, f64::from(opts.board.camera.fps))
                .map_err(source_error)?
                .looped(opts.warm_up_passes + opts.replay_passes.max(1));
            let warm_up_frames = u64::from(opts.warm_up_passes) * source.len() as u64;
            if opts.realtime {
                run_frames(
                    opts,
                    &mut ThreadedSource::spawn(PacedSource::new(source)).map_err(source_error)?,
                    warm_up_frames,
                )
            } else {
                run_frames(opts, &mut { source }, warm_up_frames)
            }
        }
        Input::Camera(device) => {
            let mut cfg = crate::camera::CameraConfig::from_profile(&opts.board.camera);
            cfg.device = device.clone();
            let camera = crate::camera::V4l2Source::open(cfg).map_err(source_error)?;
            run_source(opts, &mut ThreadedSource::spawn(camera).map_err(source_error)?)
        }
    }
}

fn source_error(e: crate::source::SourceError) -> AppError {
    match e {
        crate::source::SourceError::Camera { device, message } => AppError::Camera { device, reason: message },
        other @ crate::source::SourceError::Replay { .. } => AppError::Replay { message: other.to_string() },
    }
}

/// The frame loop over any source until it ends.
pub fn run_source(opts: &RunOptions, source: &mut dyn crate::source::FrameSource) -> Result<RunSummary, AppError> {
    run_frames(opts, source, 0)
}

/// The frame loop; the latencies of the first `warm_up_frames` frames are dropped.
fn run_frames(
    opts: &RunOptions,
    source: &mut dyn crate::source::FrameSource,
    warm_up_frames: u64,
) -> Result<RunSummary, AppError> {
    use crate::events::EventLog;
    use crate::pipeline::{STAGES, Stage};
    use crate::source::FrameBuf;
    let epoch_s = now_epoch_s();
    let mut pipeline = build_pipeline(opts, epoch_s)?;
    crate::alloc::begin_steady_state();
    let mut log = open_event_log(opts)?;
    let (w, h) = source.size();
    let mut frame = FrameBuf::new(w, h);
    let mut notifier = crate::service::Notifier::from_env();
    notifier.ready();
    let mut summary = RunSummary::default();
    let start = std::time::Instant::now();
    let mut last_stats = start;
    let mut event = None;
    let emit = |e: crate::events::GraspEvent, log: &mut Option<EventLog>, summary: &mut RunSummary| {
        if let Some(log) = log.as_mut() {
            // A full or read-only disk queues the event (and says so once): never fatal.
            log.append(&e);
        }
        if opts.print_events {
            println!("{}", serde_json::to_string(&e).unwrap_or_default());
        }
        summary.events_total += 1;
        if summary.events.len() < MAX_KEPT_EVENTS {
            summary.events.push(e);
        }
    };
    loop {
        let t0 = std::time::Instant::now();
        notifier.tick();
        let Some(meta) = source.next_frame(&mut frame).map_err(source_error)? else {
            break;
        };
        let t1 = std::time::Instant::now();
        let time_s = meta.time_s;
        let r = pipeline.process(&frame, meta, &mut event)?;
        if log::log_enabled!(log::Level::Trace) {
            // RUST_LOG=egograsp::app=trace: why a hand was or was not taken up, frame by frame
            // (`box`: the best box of the last frame the detector ran on).
            let best = pipeline.detections().first().map_or((0.0, false), |d| (d.score, d.left));
            log::trace!(
                "frame t={time_s:.3} hand={} detected={} conf={:.3} class={:?} box={:.3}{}",
                r.hand,
                r.detected,
                r.confidence,
                r.class,
                best.0,
                if best.1 { "L" } else { "R" }
            );
        }
        let t2 = std::time::Instant::now();
        if let Some(e) = event.take() {
            emit(e, &mut log, &mut summary);
        }
        if let Some(log) = log.as_mut() {
            // Retries a queue left by a full disk when due; nothing to do otherwise.
            log.flush();
        }
        let t3 = std::time::Instant::now();
        let ms = |a: std::time::Instant, b: std::time::Instant| (b - a).as_secs_f32() * 1e3;
        pipeline.latencies.record(Stage::Capture, ms(t0, t1));
        pipeline.latencies.record(Stage::Process, ms(t1, t2));
        pipeline.latencies.record(Stage::Log, ms(t2, t3));
        pipeline.latencies.record(Stage::Total, ms(t0, t3));
        if pipeline.frames == warm_up_frames {
            pipeline.latencies.clear();
        }
        if opts.stats_every_s > 0.0 && last_stats.elapsed().as_secs_f64() >= opts.stats_every_s {
            last_stats = std::time::Instant::now();
            let fps = pipeline.frames as f64 / start.elapsed().as_secs_f64().max(1e-9);
            if let (Some(k), Some(t)) =
                (pipeline.latencies.percentiles(Stage::Keypoints), pipeline.latencies.percentiles(Stage::Total))
            {
                log::info!(
                    "{fps:.1} fps, {} dropped, {} undecodable; keypoints p50 {:.1} ms p95 {:.1} ms; total p50 {:.1} ms p95 {:.1} ms",
                    source.dropped(),
                    source.decode_failures(),
                    k.0,
                    k.1,
                    t.0,
                    t.1
                );
            }
        }
    }
    notifier.stopping();
    if let Some(e) = pipeline.flush() {
        emit(e, &mut log, &mut summary);
    }
    if let Some(log) = log.as_mut() {
        log.close().map_err(|e| AppError::Log { message: e.to_string() })?;
    }
    summary.frames = pipeline.frames;
    summary.hand_frames = pipeline.hand_frames;
    summary.detections = pipeline.detections;
    summary.time_repairs = pipeline.time_repairs;
    summary.drift_drops = pipeline.drift_drops;
    summary.weak_reseeds = pipeline.weak_reseeds;
    summary.weak_drops = pipeline.weak_drops;
    summary.takeup_refusals = pipeline.takeup_refusals;
    summary.short_events = u64::from(pipeline.short_events());
    summary.weak_events = u64::from(pipeline.weak_events());
    summary.decode_failures = source.decode_failures();
    summary.dropped = source.dropped();
    summary.elapsed_s = start.elapsed().as_secs_f64();
    summary.epoch_s = epoch_s;
    for (name, stage) in STAGES {
        if let Some((p50, p95, n)) = pipeline.latencies.percentiles(stage) {
            summary.stages.push((name, p50, p95, n));
        }
    }
    Ok(summary)
}

/// A fixed input of the card's shape for timing: a smooth ramp in the normalised range rather
/// than zeros, because int8 kernels can take shortcuts on constant input.
fn ramp_input(m: &crate::model::LoadedModel) -> Result<tract_onnx::prelude::Tensor, AppError> {
    let shape = &m.card.input.shape;
    let n: usize = shape.iter().product();
    let data: Vec<f32> = (0..n).map(|i| ((i % 97) as f32 / 48.0) - 1.0).collect();
    Ok(tract_onnx::prelude::Tensor::from_shape(shape, &data)
        .map_err(|e| ModelError::Run { name: m.card.name.clone(), message: format!("{e:#}") })?)
}

/// Where `bench --models` takes a model from: `FILE` as the device loads it, or `FILE@tract`
/// (`FILE@device`) with tract's own (the device's) patch copy and quantisation in the int8
/// graphs, so that the two can be timed side by side in one process (docs/speed.md, "Session
/// 43").
pub fn load_bench_model(spec: &Path) -> Result<crate::model::LoadedModel, AppError> {
    use crate::model::{GraphOps, LoadedModel};
    let text = spec.to_string_lossy();
    let (file, ops) = match text.rsplit_once('@') {
        Some((file, "tract")) => (PathBuf::from(file), GraphOps::Tract),
        Some((file, "device")) => (PathBuf::from(file), GraphOps::Device),
        _ => return Ok(LoadedModel::load(spec)?),
    };
    let card = crate::model::load_card(&file)?;
    Ok(LoadedModel::load_with(&file, card, ops)?)
}

/// The per-node profile of each model (`egograsp bench --models ... --profile`): every node's
/// median time over `runs` runs on the ramp input, slowest first.
pub fn profile_models(paths: &[PathBuf], runs: usize) -> Result<Vec<Vec<crate::model::NodeTime>>, AppError> {
    let mut models = Vec::with_capacity(paths.len());
    for p in paths {
        models.push(load_bench_model(p)?);
    }
    // As the frame loop does (`run_frames`): from here freed blocks are kept for the next run,
    // so tract's per-run tensors cost what they cost on the device (no mmap per run).
    crate::alloc::begin_steady_state();
    models
        .iter_mut()
        .map(|m| {
            let input = ramp_input(m)?;
            Ok(m.profile(&input, runs)?)
        })
        .collect()
}

/// One model's timing in `egograsp bench --models`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelTiming {
    pub path: PathBuf,
    pub median_ms: f64,
    pub p95_ms: f64,
    pub runs: usize,
}

/// Times models alone (one thread, a fixed input of the card's shape), interleaved round by
/// round so that every model sees the same machine load: the medians compare side by side.
pub fn bench_models(paths: &[PathBuf], rounds: usize, runs_per_round: usize) -> Result<Vec<ModelTiming>, AppError> {
    let mut models = Vec::new();
    for p in paths {
        let m = load_bench_model(p)?;
        let input = ramp_input(&m)?;
        models.push((m, input, Vec::with_capacity(rounds * runs_per_round)));
    }
    // As the frame loop does (`run_frames`): tract's per-run tensors come from the pool.
    crate::alloc::begin_steady_state();
    // One warm-up run each (first runs pay for lazy allocations).
    for (m, input, _) in models.iter_mut() {
        m.run(input.clone())?;
    }
    for _ in 0..rounds {
        for (m, input, times) in models.iter_mut() {
            for _ in 0..runs_per_round {
                let t = std::time::Instant::now();
                m.run(input.clone())?;
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
    }
    Ok(models
        .into_iter()
        .zip(paths)
        .map(|((_, _, mut times), path)| {
            times.sort_by(|a, b| a.total_cmp(b));
            let at = |q: f64| times[((q * (times.len() - 1) as f64).round() as usize).min(times.len() - 1)];
            ModelTiming { path: path.clone(), median_ms: at(0.5), p95_ms: at(0.95), runs: times.len() }
        })
        .collect())
}
