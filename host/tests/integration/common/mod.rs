//! What several integration tests share: the host binary run with arguments, and a
//! calibrated synthetic rig session.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `egograsp-host ARGS`: (exit code, stdout, stderr).
pub fn host(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_egograsp-host")).args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// A synthetic rig session of `frames` frames at `width x height` under `d/session`,
/// calibrated by `calib rig` from the renderer's true intrinsics (`d/K_CAMERA.json`):
/// (the session folder, its rig.json).
pub fn calibrated_session(d: &Path, seed: u64, frames: usize, width: u32, height: u32) -> (PathBuf, PathBuf) {
    let session = d.join("session");
    let opts = egograsp_host::synth::run::SynthOptions::rig(session.clone(), seed, frames, width, height);
    egograsp_host::synth::run::synth(&opts, &|| {}).unwrap();
    let frame0: egograsp_host::dataset::egosiam::FrameRecord =
        serde_json::from_str(&std::fs::read_to_string(session.join("frames/000000.json")).unwrap()).unwrap();
    let mut args: Vec<String> = vec!["calib".into(), "rig".into(), session.display().to_string()];
    for name in ["ego", "left", "right"] {
        let p = d.join(format!("K_{name}.json"));
        let file = egograsp_host::calib::IntrinsicsFile::from_intrinsics(&frame0.views[name].camera.intrinsics);
        std::fs::write(&p, serde_json::to_string(&file).unwrap()).unwrap();
        args.extend(["--intrinsics".into(), format!("{name}={}", p.display())]);
    }
    let rig = d.join("rig.json");
    args.extend(["--out".into(), rig.display().to_string()]);
    let (rc, out, err) = host(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(rc, 0, "calib rig: {out}{err}");
    (session, rig)
}
