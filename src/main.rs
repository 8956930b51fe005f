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
        None => {
            // The bundled defaults: the default board's models on the bundled replay clip.
            let profile = app::load_board(app::DEFAULT_BOARD)?;
            for rel in [&profile.model.keypoints, &profile.model.grasp] {
                egograsp::model::load_card(&root.join(rel))?;
            }
            return Err(AppError::Unavailable(
                "the models are present, but this build has no replay pipeline yet (the device program issue)",
            ));
        }
    }
    Ok(())
}
