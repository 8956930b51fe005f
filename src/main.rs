//! `egograsp`: the device program. Plain `egograsp` runs the bundled defaults.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use egograsp::app::{self, AppError};
use egograsp::build_info;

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
    /// Run the pipeline on a replay clip and log grasp events.
    Run(RunArgs),
    /// Run the pipeline on a replay clip and print the per-stage latency table.
    Bench(RunArgs),
}

#[derive(clap::Args, Clone)]
struct RunArgs {
    #[arg(long, default_value = app::DEFAULT_BOARD)]
    board: String,
    /// A folder of frames with clip.json (default: the bundled clip).
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Camera source, e.g. v4l:/dev/video0.
    #[arg(long)]
    source: Option<String>,
    /// Append events to this JSON Lines file.
    #[arg(long)]
    events: Option<PathBuf>,
    /// Which hand to follow (a left hand is mirrored for the right-hand model).
    #[arg(long, value_enum)]
    hand: Option<HandArg>,
    /// Keypoint model instead of the profile's.
    #[arg(long)]
    model: Option<PathBuf>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum HandArg {
    Left,
    Right,
}

fn options(args: &RunArgs, root: &std::path::Path, print_events: bool) -> Result<app::RunOptions, AppError> {
    if let Some(src) = &args.source {
        let device = src.strip_prefix("v4l:").unwrap_or(src).to_string();
        if !std::path::Path::new(&device).exists() {
            return Err(AppError::Camera { device, reason: "no such device node".into() });
        }
        return Err(AppError::Unavailable("the V4L2 source is not in this build yet; use --replay DIR"));
    }
    Ok(app::RunOptions {
        board: app::load_board(&args.board)?,
        root: root.to_path_buf(),
        replay: args.replay.clone(),
        events: args.events.clone(),
        hand: args.hand.map(|h| match h {
            HandArg::Left => egograsp::board::Hand::Left,
            HandArg::Right => egograsp::board::Hand::Right,
        }),
        keypoint_model: args.model.clone(),
        print_events,
        stats_every_s: 10.0,
    })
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
        s.events.len()
    );
}

fn main() -> ExitCode {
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
            print!("{}", app::check(&profile, &root)?);
        }
        Some(Command::Boards) => {
            for (name, _) in build_info::BOARDS {
                println!("{name}");
            }
        }
        Some(Command::Run(args)) => {
            let opts = options(&args, &root, true)?;
            print_summary(&app::run_replay(&opts)?);
        }
        Some(Command::Bench(args)) => {
            let mut opts = options(&args, &root, false)?;
            opts.stats_every_s = 0.0;
            let s = app::run_replay(&opts)?;
            print_summary(&s);
            println!("{:<32} {:>9} {:>9} {:>8}", "stage", "p50 ms", "p95 ms", "frames");
            for (name, p50, p95, n) in &s.stages {
                println!("{name:<32} {p50:>9.2} {p95:>9.2} {n:>8}");
            }
        }
        None => {
            // The bundled defaults: the default board's models on the bundled replay clip.
            let args = RunArgs {
                board: app::DEFAULT_BOARD.into(),
                replay: None,
                source: None,
                events: None,
                hand: None,
                model: None,
            };
            let opts = options(&args, &root, true)?;
            print_summary(&app::run_replay(&opts)?);
        }
    }
    Ok(())
}
