//! The shipped models on the bundled clip with its scripted grasp timeline: the logged
//! events must match the script (precision, recall and class), and the log must be valid
//! JSON Lines. Runs natively and, in CI, for aarch64 under qemu.

use std::path::PathBuf;

use egograsp::app::{self, RunOptions};
use serde::Deserialize;

#[derive(Deserialize)]
struct Scripted {
    start_s: f64,
    end_s: f64,
    feix: u8,
}

#[derive(Deserialize)]
struct Clip {
    events: Vec<Scripted>,
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The bundled clip with the f32 pair, quiet: the fast form on every CPU (docs/speed.md).
fn f32_demo() -> RunOptions {
    RunOptions {
        print_events: false,
        stats_every_s: 0.0,
        precision: Some(egograsp::contract::Precision::F32),
        ..RunOptions::demo(&root()).unwrap()
    }
}

#[test]
fn events_on_the_bundled_clip_match_its_script() {
    script_matches(None);
}

/// The f32 pair (`--precision f32`: `edge96-posture-f32` and `detector-f32`), the fast form on
/// x86 CPUs without AVX-512 VNNI, logs the same two holds. Before weak tracks were re-seeded
/// by the detector it logged a third, spurious 6-frame event (docs/detector.md).
/// `bench`'s protocol: a warm-up pass and timed passes over the clip as one stream. Every
/// pass logs the script's events (time keeps going forward across passes) and only the timed
/// passes' frames are in the latencies. The f32 pair: fast on every CPU (docs/speed.md).
#[test]
fn a_looped_replay_repeats_the_events_and_times_only_the_passes_after_the_warm_up() {
    let opts = RunOptions { warm_up_passes: 1, replay_passes: 2, ..f32_demo() };
    let once = app::run(&RunOptions { warm_up_passes: 0, replay_passes: 1, ..opts.clone() }).unwrap();
    let looped = app::run(&opts).unwrap();
    let n = once.frames;
    assert_eq!(looped.frames, 3 * n);
    assert_eq!(once.events.len(), 2, "{:?}", once.events);
    // The warm-up pass starts cold, the later ones from the end of the clip: each pass has the
    // script's two holds, and every event comes after the one before it.
    assert_eq!(looped.events.len(), 6, "{:?}", looped.events);
    for (e, want) in looped.events.iter().zip(once.events.iter().cycle()) {
        assert_eq!(e.feix, want.feix);
    }
    assert!(looped.events.windows(2).all(|w| w[1].start > w[0].end));
    let timed = |s: &app::RunSummary, stage: &str| s.stages.iter().find(|st| st.0.starts_with(stage)).unwrap().3;
    assert_eq!(timed(&looped, "process"), 2 * n as usize);
    assert_eq!(timed(&once, "process"), n as usize);
}

#[test]
fn the_f32_pair_matches_the_script_too() {
    script_matches(Some(egograsp::contract::Precision::F32));
}

fn script_matches(precision: Option<egograsp::contract::Precision>) {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("events.jsonl");
    let opts = RunOptions {
        events: Some(log.clone()),
        print_events: false,
        stats_every_s: 0.0,
        precision,
        ..RunOptions::demo(&root()).unwrap()
    };
    let summary = app::run(&opts).unwrap();
    let clip: Clip =
        serde_json::from_str(&std::fs::read_to_string(root().join(app::DEMO_CLIP).join("clip.json")).unwrap()).unwrap();
    let logged = egograsp::events::read_events(&log).unwrap();
    // The log holds what the run returned (JSON keeps f64 times to the microsecond and better).
    assert_eq!(logged.len(), summary.events.len());
    for (a, b) in logged.iter().zip(&summary.events) {
        assert_eq!((a.feix, a.frames), (b.feix, b.frames));
        assert!((a.start - b.start).abs() < 1e-6 && (a.end - b.end).abs() < 1e-6, "{a:?} vs {b:?}");
    }
    // An event matches a scripted hold when their spans overlap by half the hold or more.
    let overlaps = |e: &egograsp::events::GraspEvent, s: &Scripted, t0: f64| {
        let (a, b) = (e.start - t0, e.end - t0);
        (b.min(s.end_s) - a.max(s.start_s)) >= 0.5 * (s.end_s - s.start_s)
    };
    let t0 = summary.epoch_s;
    let matched_script = clip.events.iter().filter(|s| logged.iter().any(|e| overlaps(e, s, t0))).count();
    let matched_events = logged.iter().filter(|e| clip.events.iter().any(|s| overlaps(e, s, t0))).count();
    let recall = matched_script as f64 / clip.events.len() as f64;
    let precision = matched_events as f64 / logged.len().max(1) as f64;
    let correct = clip.events.iter().filter(|s| logged.iter().any(|e| overlaps(e, s, t0) && e.feix == s.feix)).count();
    eprintln!("recall {recall}, precision {precision}, class correct {correct}/{}", clip.events.len());
    assert!(recall >= 0.9, "recall {recall}: {logged:?}");
    assert!(precision >= 0.9, "precision {precision}: {logged:?}");
    // Class: the shipped models name both scripted holds, Large Diameter and Palmar Pinch
    // (measured: confidence 0.63 and 0.46); a regression in pose or classifier loses one.
    let accuracy = correct as f64 / clip.events.len() as f64;
    assert!(accuracy >= 0.99, "class accuracy {accuracy}: {logged:?}");
    assert!(
        summary.hand_frames > 0 && summary.hand_frames < summary.frames,
        "{} of {}",
        summary.hand_frames,
        summary.frames
    );
}

/// The board's `min_event_secs` reaches the smoothing: above both scripted holds (1.8-1.9 s)
/// it drops both and counts them; the board's own 0.8 s keeps both (the f32 pair).
#[test]
fn min_event_secs_drops_and_counts_the_shorter_events() {
    let opts = f32_demo();
    assert_eq!(opts.board.grasp.min_event_secs, Some(0.8));
    let kept = app::run(&opts).unwrap();
    assert_eq!((kept.events.len(), kept.short_events), (2, 0), "{:?}", kept.events);
    let mut board = opts.board.clone();
    board.grasp.min_event_secs = Some(10.0);
    let dropped = app::run(&RunOptions { board, ..opts }).unwrap();
    assert_eq!((dropped.events.len(), dropped.short_events, dropped.events_total), (0, 2, 0), "{:?}", dropped.events);
    assert_eq!(dropped.hand_frames, kept.hand_frames);
}

/// The board's `max_weak_event_share` reaches the smoothing: at the board's 0.5 both scripted
/// holds are kept (the int8 pair with session 40's detector: 5 of 22 and 1 of 18 frames under
/// the take-up level 0.55); at 0 every event with one such frame is dropped and counted, and
/// the first hold has several, so at least one goes (the f32 pair).
#[test]
fn max_weak_event_share_drops_and_counts_the_unsure_events() {
    let opts = f32_demo();
    assert_eq!(opts.board.grasp.max_weak_event_share, Some(0.5));
    let kept = app::run(&opts).unwrap();
    assert_eq!((kept.events.len(), kept.weak_events), (2, 0), "{:?}", kept.events);
    let mut board = opts.board.clone();
    board.grasp.max_weak_event_share = Some(0.0);
    let strict = app::run(&RunOptions { board, ..opts }).unwrap();
    eprintln!("at 0: {} kept, {} dropped", strict.events.len(), strict.weak_events);
    assert_eq!(strict.events.len() as u64 + strict.weak_events, 2, "{:?}", strict.events);
    assert!(strict.weak_events >= 1, "{:?}", strict.events);
    // What is kept is one of the two holds, unchanged.
    assert!(strict.events.iter().all(|e| kept.events.iter().any(|k| k.feix == e.feix && k.frames == e.frames)));
    assert_eq!(strict.hand_frames, kept.hand_frames);
}
