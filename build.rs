//! Device build script: describes the target being built (git describe, target triple, model
//! SHA-256s) and refuses an invalid board profile, naming the file and the field.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use sha2::{Digest, Sha256};

#[allow(dead_code)]
#[path = "src/board.rs"]
mod board;

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into()));
    let mut out = String::new();

    let describe = git_describe(&root);
    writeln!(out, "pub const GIT_DESCRIBE: &str = {describe:?};").ok();
    for (name, var) in [("TARGET", "TARGET"), ("PROFILE", "PROFILE"), ("TARGET_FEATURES", "CARGO_CFG_TARGET_FEATURE")] {
        let v = std::env::var(var).unwrap_or_default();
        writeln!(out, "pub const {name}: &str = {v:?};").ok();
    }

    let models = root.join("models");
    println!("cargo:rerun-if-changed={}", models.display());
    out.push_str("/// (file name, SHA-256 hex, size in bytes) of every file in models/.\n");
    out.push_str("pub const MODEL_HASHES: &[(&str, &str, u64)] = &[\n");
    for (name, path) in model_files(&models) {
        match std::fs::read(&path) {
            Ok(bytes) => {
                let hex: String = Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
                writeln!(out, "    ({name:?}, {hex:?}, {}),", bytes.len()).ok();
            }
            Err(e) => fail(&format!("{}: cannot read: {e}", path.display())),
        }
    }
    out.push_str("];\n");

    let boards = root.join("board");
    println!("cargo:rerun-if-changed={}", boards.display());
    out.push_str("/// (name, board.toml text) of every profile in board/, validated at build time.\n");
    out.push_str("pub const BOARDS: &[(&str, &str)] = &[\n");
    let found =
        board::profile_paths(&boards).unwrap_or_else(|e| fail(&format!("{}: cannot list: {e}", boards.display())));
    if found.is_empty() {
        fail(&format!("{}: no board profile (board/<name>/board.toml)", boards.display()));
    }
    for (name, path) in found {
        // Build scripts run in the package root, so the relative path both reads and reports.
        let shown = path.strip_prefix(&root).unwrap_or(&path);
        if let Err(e) = board::load_profile(&name, shown) {
            fail(&e);
        }
        writeln!(out, "    ({name:?}, include_str!({:?})),", path.display().to_string()).ok();
    }
    out.push_str("];\n");

    let dest = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_else(|_| ".".into())).join("build_info.rs");
    if let Err(e) = std::fs::write(&dest, out) {
        fail(&format!("{}: cannot write: {e}", dest.display()));
    }
}

fn model_files(models: &Path) -> Vec<(String, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(models) else {
        println!("cargo:warning=no models/ folder: the binary ships without a model");
        return Vec::new();
    };
    let mut files: Vec<(String, PathBuf)> = entries
        .filter_map(Result::ok)
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .map(|e| (e.file_name().to_string_lossy().into_owned(), e.path()))
        .filter(|(n, _)| !n.starts_with('.') && n != "README.md")
        .collect();
    files.sort();
    files
}

fn git_describe(root: &Path) -> String {
    let git_dir = Command::new("git")
        .args(["rev-parse", "--absolute-git-dir"])
        .current_dir(root)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()));
    let Some(git_dir) = git_dir else {
        println!("cargo:warning=not a git checkout (or no git): version carries no commit");
        return "unknown".into();
    };
    // HEAD, the branch it names, packed refs and the index (for -dirty) are all git reads.
    println!("cargo:rerun-if-changed={}", git_dir.join("HEAD").display());
    println!("cargo:rerun-if-changed={}", git_dir.join("index").display());
    println!("cargo:rerun-if-changed={}", git_dir.join("packed-refs").display());
    if let Ok(head) = std::fs::read_to_string(git_dir.join("HEAD"))
        && let Some(r) = head.trim().strip_prefix("ref: ")
    {
        println!("cargo:rerun-if-changed={}", git_dir.join(r).display());
    }
    match Command::new("git").args(["describe", "--always", "--dirty", "--tags"]).current_dir(root).output() {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().to_string(),
        _ => {
            println!("cargo:warning=git describe failed (no commit yet?): version carries no commit");
            "unknown".into()
        }
    }
}

fn fail(message: &str) -> ! {
    eprintln!("error: {message}");
    println!("cargo:warning={message}");
    std::process::exit(1);
}
