//! The device binary as a user runs it: `--version`, and clear errors with distinct exit codes
//! for a missing model, a malformed model card and a bad board profile.
//!
//! Under cross testing the binary is foreign: CI sets EGOGRASP_TEST_RUNNER (e.g.
//! `qemu-aarch64 -L /usr/aarch64-linux-gnu`) and the binary is started through it.

use std::process::{Command, Output};

fn egograsp(args: &[&str], root: &std::path::Path) -> Output {
    command(args, root).output().expect("start egograsp")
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
    assert!(stderr.contains("models/edge96-border-int8.onnx: not found"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn malformed_model_card_names_the_card() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    std::fs::create_dir(&models).unwrap();
    std::fs::write(models.join("edge96-border-int8.onnx"), b"x").unwrap();
    std::fs::write(models.join("edge96-border-int8.json"), br#"{"format_version": 1, "name": 3}"#).unwrap();
    let out = egograsp(&[], dir.path());
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("model card ") && stderr.contains("models/edge96-border-int8.json"), "{stderr}");
    assert!(stderr.contains("not a valid model card"), "{stderr}");
}

#[test]
fn bad_profile_names_file_and_field_with_exit_code_3() {
    let dir = tempfile::tempdir().unwrap();
    let good = egograsp::build_info::board_text("generic-aarch64").unwrap();
    // Exit above enter breaks the hysteresis, whatever the shipped values are.
    let bad: String = good
        .lines()
        .map(|l| if l.starts_with("exit_confidence") { "exit_confidence = 0.90" } else { l })
        .collect::<Vec<_>>()
        .join("\n");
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

fn command(args: &[&str], root: &std::path::Path) -> Command {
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
    cmd
}

#[test]
fn kill_9_while_logging_then_restart_keeps_every_synced_event() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("events.jsonl");
    let log_arg = log.to_string_lossy().to_string();
    let mut child = command(&["run", "--replay", "clips/demo", "--events", &log_arg], repo)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start egograsp");
    // Kill as soon as the first event is synced (fsync_each_event in the default profile).
    let started = std::time::Instant::now();
    while started.elapsed().as_secs() < 600 {
        if std::fs::read_to_string(&log).map(|t| t.lines().count()).unwrap_or(0) >= 1 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().expect("kill -9");
    let _ = child.wait();
    // A torn half line, as power loss in the middle of a write leaves it.
    let before = egograsp::events::read_events(&log).unwrap();
    assert!(!before.is_empty(), "no event was logged before the kill");
    use std::io::Write;
    std::fs::OpenOptions::new().append(true).open(&log).unwrap().write_all(b"{\"start\": 17").unwrap();
    let out = command(&["run", "--replay", "clips/demo", "--events", &log_arg], repo).output().expect("restart");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let after = egograsp::events::read_events(&log).expect("valid JSON Lines after restart");
    assert!(after.len() > before.len());
    assert_eq!(&after[..before.len()], &before[..], "synced events survive the kill and the repair");
}

#[test]
fn a_missing_camera_is_exit_code_5_naming_the_device() {
    // In the checkout, so that the models load and the camera is what fails.
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = egograsp(&["run", "--source", "v4l:/dev/video97", "--events", "/dev/null"], repo);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(5), "{stderr}");
    assert!(stderr.contains("camera /dev/video97: no such device node"), "{stderr}");
    // A node that exists but is no camera.
    let out = egograsp(&["run", "--source", "/dev/null", "--events", "/dev/null"], repo);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(5), "{stderr}");
    assert!(stderr.contains("camera /dev/null: is not a V4L2 device"), "{stderr}");
    let out = egograsp(&["run", "--source", "rtsp://cam"], repo);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out).1);
}

#[test]
fn check_reports_the_profiles_levels_before_the_missing_camera() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let board = egograsp::app::load_board(egograsp::app::DEFAULT_BOARD).unwrap();
    let (g, d) = (&board.grasp, board.detector.as_ref().expect("the default board names a detector"));
    let out = egograsp(&["check"], repo);
    let (stdout, stderr) = text(&out);
    // No camera here: the profile and models are reported, then the camera fails.
    assert_eq!(out.status.code(), Some(5), "{stderr}");
    let levels = format!(
        "detector: take-up at box score {:.2}, a track confirmed at {:.2}, checked every {} frames",
        d.min_score,
        d.track_score(),
        d.every_frames
    );
    assert!(stdout.contains(&levels), "{levels} missing:\n{stdout}");
    assert!(
        stdout.contains(&format!("take-up at keypoint confidence {:.2}", g.min_takeup_confidence.unwrap())),
        "{stdout}"
    );
    assert!(stdout.contains(&format!("tracked down to {:.2}", g.min_hand_confidence)), "{stdout}");
    let weak = format!("at most {:.0} % of their frames under take-up", g.max_weak_event_share.unwrap() * 100.0);
    assert!(stdout.contains(&weak), "{weak} missing:\n{stdout}");
}

#[test]
fn bench_profile_prints_the_time_per_operator_and_needs_models() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let models = "models/detector-int8.onnx,models/detector-int8.onnx@tract";
    let out = egograsp(&["bench", "--profile", "--rounds", "1", "--models", models], root);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.starts_with("models/detector-int8.onnx (sum of node medians "), "{stdout}");
    // The device's patch copy and quantisation, then tract's for the same file (`FILE@tract`).
    let second = stdout.find("models/detector-int8.onnx@tract (sum of node medians ").expect(&stdout);
    let (device, tract) = stdout.split_at(second);
    let has = |part: &str, op: &str| part.lines().any(|l| l.trim_start().starts_with(&format!("{op} ")));
    for op in ["TableIm2col", "OptMatMul", "QuantizeU8"] {
        assert!(has(device, op), "{op} missing:\n{stdout}");
    }
    assert!(!has(device, "Im2col") && !has(device, "QuantizeLinearU8"), "{stdout}");
    for op in ["Im2col", "OptMatMul", "QuantizeLinearU8"] {
        assert!(has(tract, op), "{op} missing:\n{stdout}");
    }
    assert!(!has(tract, "TableIm2col") && !has(tract, "QuantizeU8"), "{stdout}");
    let out = egograsp(&["bench", "--profile"], root);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out).1);
    assert!(text(&out).1.contains("--profile needs --models"), "{}", text(&out).1);
}

#[test]
fn precision_takes_each_models_sibling_and_refuses_a_card_that_disagrees() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    std::fs::create_dir(&models).unwrap();
    for f in ["edge96-border-int8", "detector-int8", "grasp-feix33-posture"] {
        for ext in ["onnx", "json"] {
            std::fs::copy(repo.join(format!("models/{f}.{ext}")), models.join(format!("{f}.{ext}"))).unwrap();
        }
    }
    // Only the int8 files are here: --precision f32 names the f32 sibling it looked for.
    let out = egograsp(&["run", "--replay", "nowhere", "--precision", "f32"], dir.path());
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("models/edge96-border-f32.onnx: not found"), "{stderr}");
    // A file without the -int8 / -f32 suffix is kept, and its card's precision is checked.
    std::fs::copy(models.join("edge96-border-int8.onnx"), models.join("mine.onnx")).unwrap();
    let card = std::fs::read_to_string(models.join("edge96-border-int8.json")).unwrap();
    std::fs::write(models.join("mine.json"), card.replace("\"edge96-border-int8.onnx\"", "\"mine.onnx\"")).unwrap();
    let out =
        egograsp(&["run", "--replay", "nowhere", "--model", "models/mine.onnx", "--precision", "f32"], dir.path());
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("models/mine.onnx: --precision f32 asked, but its card says int8"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
