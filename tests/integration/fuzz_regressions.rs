//! The fuzz targets' invariants (fuzz/checks.rs) on stable: every committed seed
//! (fuzz/seeds/<target>/) and every input a fuzzing run found a fault with
//! (fuzz/regressions/<target>/, kept after the fix) must pass.

#[path = "../../fuzz/checks.rs"]
mod checks;

use std::path::Path;

fn replay(target: &str, check: fn(&[u8])) -> usize {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut n = 0;
    for folder in ["seeds", "regressions"] {
        let Ok(entries) = std::fs::read_dir(root.join(folder).join(target)) else { continue };
        let mut files: Vec<_> = entries.filter_map(Result::ok).map(|e| e.path()).collect();
        files.sort();
        for file in files {
            let data = std::fs::read(&file).unwrap();
            let name = file.display().to_string();
            if std::panic::catch_unwind(|| check(&data)).is_err() {
                panic!("{name}: the {target} check failed");
            }
            n += 1;
        }
    }
    n
}

#[test]
fn board_profiles() {
    assert!(replay("board", checks::board) >= 2);
}

#[test]
fn model_cards() {
    assert!(replay("card", checks::card) >= 2);
}

#[test]
fn clip_files() {
    assert!(replay("clip", checks::clip) >= 2);
}

#[test]
fn event_log_repair() {
    assert!(replay("event_log", checks::event_log) >= 4);
}

#[test]
fn jpeg_frames() {
    assert!(replay("jpeg_frame", checks::jpeg_frame) >= 3);
}

#[test]
fn yuyv_frames() {
    assert!(replay("yuyv_frame", checks::yuyv_frame) >= 3);
}

/// The seeds are meant to reach the checks' deeper assertions, not stop at a parse error:
/// each seed of a parser parses.
#[test]
fn the_seeds_are_accepted_inputs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds");
    for f in std::fs::read_dir(root.join("board")).unwrap() {
        let text = std::fs::read_to_string(f.unwrap().path()).unwrap();
        egograsp::board::BoardProfile::from_toml(&text).unwrap();
    }
    for f in std::fs::read_dir(root.join("card")).unwrap() {
        let text = std::fs::read_to_string(f.unwrap().path()).unwrap();
        egograsp::contract::ModelCard::from_json(&text).unwrap();
    }
    for f in std::fs::read_dir(root.join("clip")).unwrap() {
        let text = std::fs::read_to_string(f.unwrap().path()).unwrap();
        egograsp::source::parse_clip(&text).unwrap();
    }
    for (target, decodes) in
        [("jpeg_frame", checks::jpeg_frame_decodes as fn(&[u8]) -> bool), ("yuyv_frame", checks::yuyv_frame_decodes)]
    {
        for f in std::fs::read_dir(root.join(target)).unwrap() {
            let path = f.unwrap().path();
            assert!(decodes(&std::fs::read(&path).unwrap()), "{}: not decoded", path.display());
        }
    }
}
