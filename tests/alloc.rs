//! The steady state of the frame loop makes no system allocation: with the device binary's
//! allocator (`egograsp::alloc::PoolAllocator`) counting, 110 frames after a warm-up loop of
//! the bundled clip (hand found and lost, detection passes, grasp events written to a log)
//! take every block from the pool and none from the system, so memory stays where the
//! warm-up left it. The allocator is the binary's: `deferred`, pooling from the end of
//! model loading.
//!
//! A test without libtest's harness (`harness = false` in Cargo.toml): the allocator counts
//! every thread, and the harness's monitor thread allocates when a test runs past 60 seconds
//! (as this one does on a CPU where tract's int8 kernels are slow), which CI once saw as one
//! system allocation in the frame loop's count. Here the frame loop is the only thread.

use egograsp::alloc::PoolAllocator;
use egograsp::app::{self, RunOptions};
use egograsp::events::{EventLog, LogConfig};
use egograsp::source::{FrameBuf, FrameMeta, FrameSource, ReplaySource};

#[global_allocator]
static ALLOC: PoolAllocator = PoolAllocator::deferred();

fn main() {
    // Test binaries are run with the harness's flags (`cargo test -- --list`, filters, `--skip`):
    // listing names the one check, a filter that does not match it (or a `--skip` that does)
    // skips it, and the values of the other flags are not filters.
    const NAME: &str = "no_system_allocation_per_frame_after_warm_up";
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--list") {
        println!("{NAME}: test");
        return;
    }
    if !selected(NAME, &args) {
        println!("test {NAME} ... filtered out");
        return;
    }
    // The frame loop's count starts later; nothing of the arguments stays allocated.
    drop(args);
    println!("test {NAME} ...");
    no_system_allocation_per_frame_after_warm_up();
    println!("test {NAME} ... ok");
}

/// libtest's selection: a name filter (substring, or whole with `--exact`) and `--skip`.
fn selected(name: &str, args: &[String]) -> bool {
    let exact = args.iter().any(|a| a == "--exact");
    let (mut filters, mut skipped) = (Vec::new(), false);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--skip" => skipped |= it.next().is_some_and(|s| name.contains(s.as_str())),
            "--test-threads" | "--color" | "--format" | "--logfile" | "-Z" => {
                it.next();
            }
            _ if a.starts_with('-') => {}
            _ => filters.push(a.as_str()),
        }
    }
    let matches = |f: &&str| if exact { name == *f } else { name.contains(*f) };
    !skipped && (filters.is_empty() || filters.iter().any(matches))
}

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
    // A fixed array, not a Vec: a block held through the count would itself be missed by the pool.
    let mut classes_before = [0u64; 64];
    for (size, blocks) in ALLOC.classes() {
        classes_before[size.trailing_zeros() as usize] = blocks;
    }
    // Over 100 frames, covering both scripted holds of the next loop (kept short: CI runs it
    // under qemu too).
    let counted = 110;
    for i in n..n + counted {
        step(i, &mut events);
    }
    let after = ALLOC.stats();
    // Which block sizes the system served, for the failure message: the first clue to the
    // buffer that grew.
    let grown: Vec<String> = ALLOC
        .classes()
        .filter_map(|(size, blocks)| {
            let was = classes_before[size.trailing_zeros() as usize];
            (blocks > was).then(|| format!("{} x {size} B", blocks - was))
        })
        .collect();
    let calls_per_frame = (after.calls - before.calls) as f64 / counted as f64;
    eprintln!(
        "{counted} frames: {} system allocations, {calls_per_frame:.0} pooled allocator calls per frame \
         (tract's tensors), {} events, pool {:.1} MB",
        after.system - before.system,
        events - warm_events,
        after.pooled_bytes as f64 / 1e6
    );
    assert!(events > warm_events, "the counted frames must include grasp events");
    assert_eq!(
        after.system - before.system,
        0,
        "system allocations in the steady state; new blocks by class: {grown:?} (none listed: larger than the classes)"
    );
    assert_eq!(after.pooled_bytes, before.pooled_bytes);
    // The pool is in use (tract allocates per run): the test would pass vacuously otherwise.
    assert!(calls_per_frame >= 1.0);
}
