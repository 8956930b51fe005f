//! Faults behind `FrameSource`: the bundled clip through the emulated MJPEG camera
//! (`egograsp::faults`), looped three times, once clean and once with stalls, cut, torn and
//! driver-flagged buffers, bursts of one timestamp and disconnects. Every scripted grasp of
//! the clean run must come out of the faulted one too, with its class, and no event may run
//! backwards in time.

use std::path::PathBuf;

use egograsp::app::{self, RunOptions, RunSummary};
use egograsp::faults::{EmulatedCamera, FaultCounts, FaultPlan};

fn run(plan: FaultPlan) -> (RunSummary, FaultCounts, Vec<egograsp::events::GraspEvent>) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("events.jsonl");
    let opts = RunOptions {
        events: Some(log.clone()),
        print_events: false,
        stats_every_s: 0.0,
        // The camera path is under test, not a precision: f32 ran the six passes in seconds
        // where int8 took 114 s on an x86 CPU without VNNI (session 28).
        precision: Some(egograsp::contract::Precision::F32),
        ..RunOptions::demo(&root).unwrap()
    };
    let mut camera = EmulatedCamera::open(&root.join(app::DEMO_CLIP), Some(3), plan).unwrap();
    let summary = app::run_source(&opts, &mut camera).unwrap();
    let logged = egograsp::events::read_events(&log).unwrap();
    (summary, camera.counts, logged)
}

#[test]
fn faults_on_the_camera_path_lose_no_event() {
    let (clean, clean_counts, clean_log) = run(FaultPlan::none());
    assert_eq!(clean_counts, FaultCounts::default());
    assert_eq!(clean.time_repairs, 0);
    // Two scripted holds per loop.
    assert_eq!(clean.events.len(), 6, "{:?}", clean.events);
    let plan =
        FaultPlan::parse("short=0.05,torn=0.05,flagged=0.05,same-time=0.05:4,stall=0.03:20,disconnect=0.02:2,seed=4")
            .unwrap();
    let (faulted, counts, logged) = run(plan);
    eprintln!("{counts:?}, {} time repairs, {} frames of {}", faulted.time_repairs, faulted.frames, clean.frames);
    // The plan did what it says: each kind of fault happened, cut and flagged buffers were
    // skipped and counted, repeated times were held.
    assert!(counts.short > 0 && counts.torn > 0 && counts.flagged > 0, "{counts:?}");
    assert!(counts.stalls > 0 && counts.disconnects > 0 && counts.same_time > 0, "{counts:?}");
    assert_eq!(faulted.decode_failures, counts.undecodable);
    assert!(counts.undecodable >= counts.flagged);
    // Every repair is a repeated time (the clip's own times grow); a burst whose first frame
    // was skipped repeats a time no frame had yet, so a few repeated frames need none.
    assert!(faulted.time_repairs <= counts.same_time && faulted.time_repairs * 10 >= counts.same_time * 8);
    assert!(faulted.frames < clean.frames);
    // The log holds what the run returned, and no event runs backwards.
    let same = |a: &[egograsp::events::GraspEvent], b: &[egograsp::events::GraspEvent]| {
        a.len() == b.len()
            && a.iter().zip(b).all(|(a, b)| {
                (a.feix, a.frames) == (b.feix, b.frames)
                    && (a.start - b.start).abs() < 1e-6
                    && (a.end - b.end).abs() < 1e-6
            })
    };
    assert!(same(&logged, &faulted.events), "{logged:?} vs {:?}", faulted.events);
    assert!(same(&clean_log, &clean.events));
    for e in &logged {
        assert!(e.end >= e.start, "{e:?}");
    }
    // Every clean event has a faulted one of its class starting within a second.
    for c in &clean.events {
        let c0 = c.start - clean.epoch_s;
        assert!(
            faulted.events.iter().any(|f| f.feix == c.feix && ((f.start - faulted.epoch_s) - c0).abs() < 1.0),
            "clean event {c:?} lost under faults: {:?}",
            faulted.events
        );
    }
    assert_eq!(faulted.events.len(), clean.events.len(), "{:?}", faulted.events);
}
