//! The steady state of the frame loop makes no system allocation: with the device binary's
//! allocator (`egograsp::alloc::PoolAllocator`) counting, 110 frames after a warm-up loop of
//! the bundled clip (hand found and lost, detection passes, grasp events written to a log)
//! take every block from the pool and none from the system, so memory stays where the
//! warm-up left it. The allocator is the binary's: `deferred`, pooling from the end of
//! model loading.

use egograsp::alloc::PoolAllocator;
use egograsp::app::{self, RunOptions};
use egograsp::events::{EventLog, LogConfig};
use egograsp::source::{FrameBuf, FrameMeta, FrameSource, ReplaySource};

#[global_allocator]
static ALLOC: PoolAllocator = PoolAllocator::deferred();

#[test]
fn no_system_allocation_per_frame_after_warm_up() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let opts = RunOptions { print_events: false, stats_every_s: 0.0, ..RunOptions::demo(&root).unwrap() };
    let mut pipeline = app::build_pipeline(&opts, 1.0e9).unwrap();
    // As the binary does: start-up's freed blocks went back to the system, pooling starts.
    egograsp::alloc::begin_steady_state();
    // The clip decoded once, then played in a loop from memory (frame times keep growing).
    let mut replay = ReplaySource::open(&root.join(app::DEMO_CLIP), 10.0).unwrap();
    let (w, h) = replay.size();
    let mut clip = Vec::new();
    let mut buf = FrameBuf::new(w, h);
    while replay.next_frame(&mut buf).unwrap().is_some() {
        clip.push(buf.clone());
    }
    let n = clip.len();
    assert!(n >= 50, "{n} frames");
    let dir = tempfile::tempdir().unwrap();
    let mut log = EventLog::open(LogConfig {
        path: dir.path().join("events.jsonl"),
        fsync_each_event: true,
        rotate_bytes: 1 << 20,
        keep_files: 2,
    })
    .unwrap();
    let mut frame = FrameBuf::new(w, h);
    let mut event = None;
    let mut events = 0;
    let mut step = |i: usize, events: &mut usize| {
        frame.data.copy_from_slice(&clip[i % n].data);
        let meta = FrameMeta { index: i as u64, time_s: i as f64 * 0.1 };
        pipeline.process(&frame, meta, &mut event).unwrap();
        if let Some(e) = event.take() {
            assert_eq!(log.append(&e), egograsp::events::Appended::Written);
            *events += 1;
        }
    };
    for i in 0..n {
        step(i, &mut events);
    }
    let warm_events = events;
    let before = ALLOC.stats();
    // Over 100 frames, covering both scripted holds of the next loop (kept short: CI runs it
    // under qemu too).
    let counted = 110;
    for i in n..n + counted {
        step(i, &mut events);
    }
    let after = ALLOC.stats();
    let calls_per_frame = (after.calls - before.calls) as f64 / counted as f64;
    eprintln!(
        "{counted} frames: {} system allocations, {calls_per_frame:.0} pooled allocator calls per frame \
         (tract's tensors), {} events, pool {:.1} MB",
        after.system - before.system,
        events - warm_events,
        after.pooled_bytes as f64 / 1e6
    );
    assert!(events > warm_events, "the counted frames must include grasp events");
    assert_eq!(after.system - before.system, 0, "system allocations in the steady state");
    assert_eq!(after.pooled_bytes, before.pooled_bytes);
    // The pool is in use (tract allocates per run): the test would pass vacuously otherwise.
    assert!(calls_per_frame >= 1.0);
}
