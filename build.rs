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

/// The commit this build is made from, as `git describe --always --tags`.
///
/// Only files that exist are watched: cargo reruns a build script on every build while a
/// watched path is missing (a checkout whose refs are loose has no `packed-refs`), and that
/// rebuilds and relinks the device crate each time. The index is not watched either: `git
/// status` rewrites it, so a `--dirty` flag computed here would rebuild after every status.
/// Release packaging says whether the tree is modified through `EGOGRASP_BUILD_DIRTY=1`
/// (packaging/package.sh), which is an input cargo tracks exactly.
fn git_describe(root: &Path) -> String {
    println!("cargo:rerun-if-env-changed=EGOGRASP_BUILD_DIRTY");
    let rev_parse = |arg: &str| {
        Command::new("git")
            .args(["rev-parse", arg])
            .current_dir(root)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()))
    };
    let Some(git_dir) = rev_parse("--absolute-git-dir") else {
        println!("cargo:warning=not a git checkout (or no git): version carries no commit");
        return "unknown".into();
    };
    // Refs live in the common folder (the same as git_dir except in a linked worktree).
    let common = rev_parse("--git-common-dir").map(|c| if c.is_absolute() { c } else { root.join(c) });
    let common = common.unwrap_or_else(|| git_dir.clone());
    for path in watched_git_paths(&git_dir, &common) {
        println!("cargo:rerun-if-changed={}", path.display());
    }
    let described = match Command::new("git").args(["describe", "--always", "--tags"]).current_dir(root).output() {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().to_string(),
        _ => {
            println!("cargo:warning=git describe failed (no commit yet?): version carries no commit");
            return "unknown".into();
        }
    };
    match std::env::var("EGOGRASP_BUILD_DIRTY").as_deref() {
        Ok("1") => format!("{described}-dirty"),
        _ => described,
    }
}

/// HEAD; the folder holding the branch HEAD names (a commit rewrites or creates the loose
/// ref there, and a folder is watched by the files in it, so a ref that is packed now and
/// loose after the next commit is still seen); packed-refs and refs/tags where they exist.
fn watched_git_paths(git_dir: &Path, common: &Path) -> Vec<PathBuf> {
    let mut paths = vec![git_dir.join("HEAD")];
    if let Ok(head) = std::fs::read_to_string(git_dir.join("HEAD"))
        && let Some(r) = head.trim().strip_prefix("ref: ")
        && let Some(folder) = common.join(r).parent()
    {
        paths.push(folder.to_path_buf());
    }
    paths.push(common.join("packed-refs"));
    paths.push(common.join("refs/tags"));
    paths.retain(|p| p.exists());
    paths.dedup();
    paths
}

fn fail(message: &str) -> ! {
    eprintln!("error: {message}");
    println!("cargo:warning={message}");
    std::process::exit(1);
}
