//! The device binary as a user runs it: `--version`, and clear errors with distinct exit codes
//! for a missing model, a malformed model card and a bad board profile.
//!
//! Under cross testing the binary is foreign: CI sets EGOGRASP_TEST_RUNNER (e.g.
//! `qemu-aarch64 -L /usr/aarch64-linux-gnu`) and the binary is started through it.

use std::process::{Command, Output};

fn egograsp(args: &[&str], root: &std::path::Path) -> Output {
    let bin = env!("CARGO_BIN_EXE_egograsp");
    let mut cmd = match std::env::var("EGOGRASP_TEST_RUNNER") {
        Ok(runner) if !runner.trim().is_empty() => {
            let mut parts = runner.split_whitespace();
            let mut c = Command::new(parts.next().unwrap_or_default());
            c.args(parts).arg(bin);
            c
        }
        _ => Command::new(bin),
    };
    cmd.args(args).current_dir(root).env("EGOGRASP_ROOT", root).env("RUST_LOG", "warn");
    cmd.output().expect("start egograsp")
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn version_names_commit_target_and_models() {
    let dir = tempfile::tempdir().unwrap();
    let out = egograsp(&["--version"], dir.path());
    let (stdout, _) = text(&out);
    assert!(out.status.success());
    assert!(stdout.starts_with(&format!("egograsp {}\n", env!("CARGO_PKG_VERSION"))), "{stdout}");
    assert!(stdout.contains(&format!("commit: {}", egograsp::build_info::GIT_DESCRIBE)), "{stdout}");
    assert!(stdout.contains(&format!("target: {}", egograsp::build_info::TARGET)), "{stdout}");
    assert!(stdout.contains("models:"), "{stdout}");
    for (name, sha, _) in egograsp::build_info::MODEL_HASHES {
        assert!(stdout.contains(&format!("{name}  sha256:{sha}")), "{stdout}");
    }
}

#[test]
fn missing_model_is_a_clear_error_with_exit_code_4() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("models")).unwrap();
    let out = egograsp(&[], dir.path());
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("models/edge-int8.onnx: not found"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn malformed_model_card_names_the_card() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    std::fs::create_dir(&models).unwrap();
    std::fs::write(models.join("edge-int8.onnx"), b"x").unwrap();
    std::fs::write(models.join("edge-int8.json"), br#"{"format_version": 1, "name": 3}"#).unwrap();
    let out = egograsp(&[], dir.path());
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("model card ") && stderr.contains("models/edge-int8.json"), "{stderr}");
    assert!(stderr.contains("not a valid model card"), "{stderr}");
}

#[test]
fn bad_profile_names_file_and_field_with_exit_code_3() {
    let dir = tempfile::tempdir().unwrap();
    let good = egograsp::build_info::board_text("generic-aarch64").unwrap();
    let bad = good.replace("exit_confidence = 0.40", "exit_confidence = 0.90");
    assert_ne!(bad, good);
    let path = dir.path().join("mine.toml");
    std::fs::write(&path, bad).unwrap();
    let out = egograsp(&["check", "--board", path.to_str().unwrap()], dir.path());
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("mine.toml") && stderr.contains("`grasp.exit_confidence`"), "{stderr}");

    let out = egograsp(&["check", "--board", "no-such-board"], dir.path());
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("generic-aarch64"), "{stderr}");
}
