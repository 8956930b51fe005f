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
    Unavailable(&'static str),
}

impl AppError {
    /// Exit codes: 2 is clap's usage error; each class of problem has its own code so that a
    /// supervisor (systemd, a deploy script) can tell a missing camera from a broken install.
    pub fn exit_code(&self) -> i32 {
        match self {
            AppError::Profile { .. } | AppError::UnknownBoard { .. } => 3,
            AppError::Model(_) => 4,
            AppError::Camera { .. } => 5,
            AppError::Io { .. } => 6,
            AppError::Unavailable(_) => 1,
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

/// `egograsp check`: validates a profile, its models and its camera; returns a report.
pub fn check(board: &BoardProfile, root: &Path) -> Result<String, AppError> {
    let mut report = format!(
        "board {}: {} {}x{} @ {} fps from {}\n",
        board.name,
        String::from_utf8_lossy(&board.camera.pixel_format.fourcc()),
        board.camera.width,
        board.camera.height,
        board.camera.fps,
        board.camera.device
    );
    for rel in [&board.model.keypoints, &board.model.grasp] {
        let path = root.join(rel);
        let card = load_card(&path)?;
        report.push_str(&format!("model {}: {} ({:?}, {:?})\n", path.display(), card.name, card.kind, card.precision));
    }
    let device = Path::new(&board.camera.device);
    if !device.exists() {
        return Err(AppError::Camera { device: board.camera.device.clone(), reason: "no such device node".into() });
    }
    report.push_str(&format!("camera {}: present\n", device.display()));
    Ok(report)
}
