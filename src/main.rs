//! `egograsp`: the device program. Plain `egograsp` runs the bundled defaults.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use egograsp::app::{self, AppError};
use egograsp::build_info;

/// Freed blocks are recycled by size class once the models are loaded: the steady state
/// makes no system allocation (see `egograsp::alloc` and tests/alloc.rs).
#[global_allocator]
static ALLOC: egograsp::alloc::PoolAllocator = egograsp::alloc::PoolAllocator::deferred();

#[derive(Parser)]
#[command(name = "egograsp", version = build_info::VERSION, long_version = build_info::long_version(), about)]
struct Cli {
    /// Install root that relative model paths hang from (default: $EGOGRASP_ROOT, the working
    /// directory when it has models/, or the executable's ../).
    #[arg(long, global = true)]
    root: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Validate a board profile, its models and its camera.
    Check {
        /// Embedded profile name (see `egograsp boards`) or a path to a board.toml.
        #[arg(long, default_value = app::DEFAULT_BOARD)]
        board: String,
    },
    /// List the board profiles built into this binary.
    Boards,
    /// Run the pipeline on the board's camera, a V4L2 device or a replay clip; log grasp events.
    Run(RunArgs),
    /// Run the pipeline (default: on the bundled clip) and print the per-stage latency table
    /// and the keypoint model alone; with --models, time those models alone side by side.
    Bench {
        #[command(flatten)]
        args: RunArgs,
        /// Models to time alone, interleaved (e.g. models/edge-int8.onnx,models/edge-f32.onnx);
        /// FILE@tract runs an int8 file with tract's own patch copy and quantisation, not the device's.
        #[arg(long, value_delimiter = ',')]
        models: Vec<PathBuf>,
        /// Rounds of the interleaved model timing (20 runs of each model per round).
        #[arg(long, default_value_t = 10)]
        rounds: usize,
        /// Passes over the replayed clip that are timed, after one warm-up pass that is not
        /// (as dev-tools/mediapipe-bench.py times MediaPipe).
        #[arg(long, default_value_t = 3)]
        loops: u32,
        /// With --models: time every node of each model through tract's evaluation hook and
        /// print the time per operator kind and the slowest nodes.
        #[arg(long)]
        profile: bool,
    },
    /// Loop the replay (default: the bundled clip) through the emulated MJPEG camera for a
    /// given time; print RSS, latency p50/p95 and allocator counts per window and the drift
    /// from the first window to the last.
    Soak {
        #[command(flatten)]
        args: RunArgs,
        /// How long to run (seconds).
        #[arg(long, default_value_t = 3600.0)]
        duration_s: f64,
        /// Length of one reporting window (seconds).
        #[arg(long, default_value_t = 60.0)]
        window_s: f64,
        /// Faults to inject on the camera path, e.g. short=0.05,torn=0.05,stall=0.01:200,seed=2
        /// (kinds: stall, short, torn, flagged, same-time, disconnect).
        #[arg(long, default_value = "")]
        faults: String,
    },
}

#[derive(clap::Args, Clone)]
struct RunArgs {
    #[arg(long, default_value = app::DEFAULT_BOARD)]
    board: String,
    /// A folder of frames with clip.json (default: the bundled clip).
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Camera source, e.g. v4l:/dev/video0 (default for `run`: the board's camera).
    #[arg(long)]
    source: Option<String>,
    /// Play the replay at its own frame rate behind the capture thread, dropping the frames
    /// the pipeline cannot keep up with (as a camera would).
    #[arg(long)]
    realtime: bool,
    /// Append events to this JSON Lines file.
    #[arg(long)]
    events: Option<PathBuf>,
    /// Which hand to follow (a left hand is mirrored for the right-hand model).
    #[arg(long, value_enum)]
    hand: Option<HandArg>,
    /// Keypoint model instead of the profile's.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Hand detector model instead of the profile's `[detector]` one.
    #[arg(long, conflicts_with = "no_detector")]
    detector: Option<PathBuf>,
    /// Search for hands with the keypoint model over fixed windows instead of the detector.
    #[arg(long)]
    no_detector: bool,
    /// Run the keypoint model and the detector in this precision (each model's -int8 / -f32
    /// sibling file). f32 is the fast one on x86 CPUs with AVX2 but no AVX-512 VNNI, where
    /// tract's int8 kernels are slow; int8 uses less memory (docs/speed.md).
    #[arg(long, value_enum)]
    precision: Option<PrecisionArg>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum PrecisionArg {
    Int8,
    F32,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum HandArg {
    Left,
    Right,
}

/// What `run` reads when neither --replay nor --source is given.
#[derive(Clone, Copy, PartialEq)]
enum DefaultInput {
    BoardCamera,
    DemoClip,
}

fn options(
    args: &RunArgs,
    root: &std::path::Path,
    print_events: bool,
    default: DefaultInput,
) -> Result<app::RunOptions, AppError> {
    let board = app::load_board(&args.board)?;
    let input = match (&args.replay, &args.source) {
        (Some(_), Some(_)) => return Err(AppError::Usage("give --replay or --source, not both".into())),
        (Some(dir), None) => app::Input::Replay(dir.clone()),
        (None, Some(src)) => match src.strip_prefix("v4l:") {
            Some(dev) => app::Input::Camera(dev.to_string()),
            None if src.starts_with("/dev/") => app::Input::Camera(src.clone()),
            None => return Err(AppError::Usage(format!("unknown source `{src}`: use v4l:/dev/videoN"))),
        },
        (None, None) => match default {
            DefaultInput::BoardCamera => app::Input::Camera(board.camera.device.clone()),
            DefaultInput::DemoClip => app::Input::Replay(root.join(app::DEMO_CLIP)),
        },
    };
    // A camera run is the service: its events go to the board's log folder unless told.
    let events = match (&args.events, &input) {
        (Some(p), _) => Some(p.clone()),
        (None, app::Input::Camera(_)) => Some(std::path::Path::new(&board.log.dir).join("events.jsonl")),
        (None, app::Input::Replay(_)) => None,
    };
    Ok(app::RunOptions {
        board,
        root: root.to_path_buf(),
        input,
        realtime: args.realtime,
        events,
        hand: args.hand.map(|h| match h {
            HandArg::Left => egograsp::board::Hand::Left,
            HandArg::Right => egograsp::board::Hand::Right,
        }),
        keypoint_model: args.model.clone(),
        detector_model: args.detector.clone(),
        no_detector: args.no_detector,
        precision: args.precision.map(|p| match p {
            PrecisionArg::Int8 => egograsp::contract::Precision::Int8,
            PrecisionArg::F32 => egograsp::contract::Precision::F32,
        }),
        print_events,
        stats_every_s: 10.0,
        replay_passes: 1,
        warm_up_passes: 0,
    })
}

fn print_profile(path: &std::path::Path, rows: &[egograsp::model::NodeTime]) {
    let total: f64 = rows.iter().map(|r| r.median_ms).sum();
    println!("{} (sum of node medians {:.2} ms, {} nodes)", path.display(), total, rows.len());
    let mut by_op: Vec<(String, f64, usize)> = Vec::new();
    for r in rows {
        match by_op.iter_mut().find(|(op, _, _)| *op == r.op) {
            Some(e) => {
                e.1 += r.median_ms;
                e.2 += 1;
            }
            None => by_op.push((r.op.clone(), r.median_ms, 1)),
        }
    }
    by_op.sort_by(|a, b| b.1.total_cmp(&a.1));
    println!("  {:<28} {:>9} {:>7} {:>6}", "operator", "ms", "share", "nodes");
    for (op, ms, n) in &by_op {
        println!("  {:<28} {:>9.3} {:>6.1}% {:>6}", op, ms, 100.0 * ms / total.max(1e-12), n);
    }
    println!("  {:<60} {:<20} {:>9}", "slowest nodes", "operator", "ms");
    for r in rows.iter().take(12) {
        println!("  {:<60} {:<20} {:>9.3}", r.node, r.op, r.median_ms);
    }
}

fn print_summary(s: &app::RunSummary) {
    eprintln!(
        "{} frames in {:.2} s ({:.1} fps): hand in {}, {} detection passes, {} undecodable, {} dropped, {} events",
        s.frames,
        s.elapsed_s,
        s.frames as f64 / s.elapsed_s.max(1e-9),
        s.hand_frames,
        s.detections,
        s.decode_failures,
        s.dropped,
        s.events_total
    );
    if s.drift_drops + s.weak_reseeds + s.weak_drops + s.takeup_refusals > 0 {
        eprintln!(
            "tracking: {} weak tracks re-seeded by the detector, {} weak and {} drifted tracks dropped, {} boxes refused at take-up",
            s.weak_reseeds, s.weak_drops, s.drift_drops, s.takeup_refusals
        );
    }
    if s.short_events > 0 {
        eprintln!("grasp: {} events shorter than the board's min_event_secs dropped", s.short_events);
    }
    if s.weak_events > 0 {
        eprintln!(
            "grasp: {} events with more than the board's max_weak_event_share of their frames under take-up dropped",
            s.weak_events
        );
    }
}

fn main() -> ExitCode {
    egograsp::alloc::fix_system_thresholds();
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("egograsp: error: {e}");
            ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(1))
        }
    }
}

fn run(cli: Cli) -> Result<(), AppError> {
    let root = app::install_root(cli.root.as_deref());
    match cli.command {
        Some(Command::Check { board }) => {
            let profile = app::load_board(&board)?;
            app::check(&profile, &root, &mut |line| println!("{line}"))?;
        }
        Some(Command::Boards) => {
            for (name, _) in build_info::BOARDS {
                println!("{name}");
            }
        }
        Some(Command::Run(args)) => {
            let opts = options(&args, &root, true, DefaultInput::BoardCamera)?;
            print_summary(&app::run(&opts)?);
        }
        Some(Command::Bench { args, models, rounds, loops, profile }) => {
            let opts = options(&args, &root, false, DefaultInput::DemoClip)?;
            if profile {
                if models.is_empty() {
                    return Err(AppError::Usage("--profile needs --models FILE[,FILE...]".into()));
                }
                for (path, rows) in models.iter().zip(app::profile_models(&models, rounds * 20)?) {
                    print_profile(path, &rows);
                }
                return Ok(());
            }
            if !models.is_empty() {
                let timings = app::bench_models(&models, rounds, 20)?;
                println!(
                    "{:<40} {:>9} {:>9} {:>6} {:>9}",
                    "model alone (1 thread)", "p50 ms", "p95 ms", "runs", "vs first"
                );
                for t in &timings {
                    println!(
                        "{:<40} {:>9.2} {:>9.2} {:>6} {:>9.2}",
                        t.path.display().to_string(),
                        t.median_ms,
                        t.p95_ms,
                        t.runs,
                        t.median_ms / timings[0].median_ms
                    );
                }
                return Ok(());
            }
            let mut opts = opts;
            opts.stats_every_s = 0.0;
            if matches!(opts.input, app::Input::Replay(_)) {
                opts.warm_up_passes = 1;
                opts.replay_passes = loops.max(1);
            }
            let s = app::run(&opts)?;
            let kp = opts.keypoint_path();
            let alone = app::bench_models(std::slice::from_ref(&kp), 5, 20)?;
            print_summary(&s);
            if opts.warm_up_passes > 0 {
                println!(
                    "timed: {} passes of the clip after {} warm-up pass (its frames are not in the table)",
                    opts.replay_passes, opts.warm_up_passes
                );
            }
            println!("{:<32} {:>9} {:>9} {:>8}", "stage", "p50 ms", "p95 ms", "frames");
            for (name, p50, p95, n) in &s.stages {
                println!("{name:<32} {p50:>9.2} {p95:>9.2} {n:>8}");
            }
            if let (Some(m), Some(total)) = (alone.first(), s.stages.iter().find(|st| st.0 == "total")) {
                println!(
                    "{:<32} {:>9.2} {:>9.2} {:>8}",
                    "model alone (same input size)", m.median_ms, m.p95_ms, m.runs
                );
                println!("total p50 / model alone p50: {:.2}", f64::from(total.1) / m.median_ms);
            }
        }
        Some(Command::Soak { args, duration_s, window_s, faults }) => {
            let opts = options(&args, &root, false, DefaultInput::DemoClip)?;
            let plan = egograsp::faults::FaultPlan::parse(&faults).map_err(AppError::Usage)?;
            soak(&opts, duration_s, window_s, plan)?;
        }
        None => {
            // The bundled defaults: the default board's models on the bundled replay clip.
            print_summary(&app::run(&app::RunOptions::demo(&root)?)?);
        }
    }
    Ok(())
}

fn soak(
    opts: &app::RunOptions,
    duration_s: f64,
    window_s: f64,
    plan: egograsp::faults::FaultPlan,
) -> Result<(), AppError> {
    println!(
        "{:>8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>12} {:>10} {:>7}",
        "end s", "frames", "p50 ms", "p95 ms", "RSS kB", "pool kB", "alloc calls", "system", "events"
    );
    let mut print = |w: &egograsp::soak::SoakWindow| {
        println!(
            "{:>8.0} {:>8} {:>8.2} {:>8.2} {:>9} {:>9} {:>12} {:>10} {:>7}",
            w.end_s,
            w.frames,
            w.p50_ms,
            w.p95_ms,
            w.rss_kb,
            w.alloc.pooled_bytes / 1024,
            w.alloc.calls,
            w.alloc.system,
            w.events
        );
    };
    let report = egograsp::soak::soak(opts, duration_s, window_s, plan, &|| ALLOC.stats(), &mut print)?;
    println!(
        "{} frames, {} events, {} undecodable, {} repeated times held; faults {:?}",
        report.frames, report.events, report.decode_failures, report.time_repairs, report.faults
    );
    let classes: Vec<String> = ALLOC
        .classes()
        .filter(|&(size, n)| size as u64 * n >= 256 << 10)
        .map(|(size, n)| format!("{n} x {} kB", size >> 10))
        .collect();
    println!("pool blocks of 256 kB or more in all: {}", classes.join(", "));
    if let Some((rss_kb, p95, system)) = report.drift() {
        println!(
            "steady state (after the first window) to the end: RSS {rss_kb:+} kB, p95 {:+.1} % (second window to last), {system} system allocations",
            p95 * 100.0
        );
    }
    Ok(())
}
