//! The shipped hand detector on the bundled clip: it finds the right hand where the script
//! holds one, names a mirrored frame's hand left, finds nothing on the clip's hand-free
//! frames, and the pipeline it feeds trusts its "no hand".

use std::path::PathBuf;

use egograsp::detector::HandDetector;
use egograsp::preprocess::RgbView;
use egograsp::source::{FrameSource, ReplaySource};
use serde::Deserialize;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[derive(Deserialize)]
struct Scripted {
    start_s: f64,
    end_s: f64,
}

#[derive(Deserialize)]
struct Clip {
    frames: Vec<serde_json::Value>,
    events: Vec<Scripted>,
}

/// The default board's detector, decoding down to the score that confirms a track, and the
/// score that starts one.
fn detector() -> (HandDetector, f32) {
    let board = egograsp::app::load_board(egograsp::app::DEFAULT_BOARD).unwrap();
    let d = board.detector.expect("the default board names a detector");
    let keep = d.track_score();
    (HandDetector::load(&root().join(&d.model), keep).unwrap(), d.min_score)
}

/// The default board on the bundled clip with the f32 pair. These tests are of the pipeline's
/// rules, not of a precision: in int8 a run over the clip took 20 s on an x86 CPU without
/// VNNI (CI's kind; 0.7 s in f32, session 28), and each test runs it three to five times.
/// The int8 pair's run is checked by `replay.rs`, natively and under qemu for aarch64.
fn demo_f32() -> egograsp::app::RunOptions {
    egograsp::app::RunOptions {
        print_events: false,
        stats_every_s: 0.0,
        precision: Some(egograsp::contract::Precision::F32),
        ..egograsp::app::RunOptions::demo(&root()).unwrap()
    }
}

/// Every frame of the bundled clip as (time, RGB).
fn frames() -> (Vec<(f64, Vec<u8>)>, usize, usize) {
    let mut src = ReplaySource::open(&root().join(egograsp::app::DEMO_CLIP), 30.0).unwrap();
    let (w, h) = src.size();
    let mut buf = egograsp::source::FrameBuf::new(w, h);
    let mut out = Vec::new();
    while let Some(meta) = src.next_frame(&mut buf).unwrap() {
        out.push((meta.time_s, buf.data.clone()));
    }
    (out, w, h)
}

#[test]
fn detector_finds_the_held_hand_with_its_side_and_nothing_where_no_hand_is() {
    let clip: Clip = serde_json::from_str(
        &std::fs::read_to_string(root().join(egograsp::app::DEMO_CLIP).join("clip.json")).unwrap(),
    )
    .unwrap();
    assert!(!clip.frames.is_empty());
    let (mut det, acquire) = detector();
    let (frames, w, h) = frames();
    let (mut held, mut held_found, mut held_strong, mut right_side, mut mirrored_left) = (0, 0, 0, 0, 0);
    let (mut free, mut free_found) = (0, 0);
    let mut dets = heapless::Vec::new();
    let mut mirrored = vec![0u8; w * h * 3];
    // The clip's script: holds, and the hand absent (more than 0.8 s from any hold: the
    // approach and release phases sit in between).
    for (t, rgb) in &frames {
        let holding = clip.events.iter().any(|e| *t >= e.start_s + 0.1 && *t <= e.end_s - 0.1);
        let absent = clip.events.iter().all(|e| *t < e.start_s - 0.8 || *t > e.end_s + 0.6);
        if !(holding || absent) {
            continue;
        }
        det.detect(RgbView { data: rgb, width: w, height: h }, &mut dets).unwrap();
        if absent {
            free += 1;
            free_found += usize::from(dets.iter().any(|d| d.score >= acquire));
            continue;
        }
        held += 1;
        if let Some(d) = dets.first() {
            held_found += 1;
            held_strong += usize::from(d.score >= acquire);
            right_side += usize::from(!d.left);
        }
        for y in 0..h {
            for x in 0..w {
                let (a, b) = ((y * w + x) * 3, (y * w + (w - 1 - x)) * 3);
                mirrored[a..a + 3].copy_from_slice(&rgb[b..b + 3]);
            }
        }
        det.detect(RgbView { data: &mirrored, width: w, height: h }, &mut dets).unwrap();
        mirrored_left += usize::from(dets.first().is_some_and(|d| d.left));
    }
    eprintln!(
        "held {held_found}/{held} found ({held_strong} strong enough to start a track), {right_side} right, \
         mirrored {mirrored_left} left; hand-free {free_found}/{free}"
    );
    // The clip is in the classic look (flat skin, procedural backdrop), not the detector's
    // realistic training style. Measured: 28 of 28 held frames found, all strong enough to
    // start a track, all right; mirrored, all left; no hand-free frame.
    assert!(held >= 25 && free >= 15, "{held} held, {free} hand-free frames");
    assert!(held_found as f64 >= 0.95 * held as f64, "found {held_found} of {held}");
    assert!(held_strong as f64 >= 0.9 * held as f64, "strong {held_strong} of {held}");
    assert!(right_side as f64 >= 0.95 * held_found as f64, "right {right_side} of {held_found}");
    assert!(mirrored_left as f64 >= 0.9 * held as f64, "mirrored left {mirrored_left} of {held}");
    assert_eq!(free_found, 0, "hands taken up on {free_found} hand-free frames");
}

#[test]
fn the_pipeline_has_no_hand_on_frames_the_detector_finds_none_in() {
    use egograsp::app::build_pipeline;
    let opts = demo_f32();
    let mut pipeline = build_pipeline(&opts, 0.0).unwrap();
    assert!(pipeline.has_detector());
    let mut src = ReplaySource::open(&root().join(egograsp::app::DEMO_CLIP), 30.0).unwrap();
    let (w, h) = src.size();
    let mut buf = egograsp::source::FrameBuf::new(w, h);
    let mut event = None;
    let (mut checked, mut hands, mut was_hand) = (0, 0, false);
    // Time of the frame whose pass dropped a weak track, until the next frame is seen.
    let mut dropped_at: Option<f64> = None;
    let weak_below = opts.board.grasp.min_hand_confidence * egograsp::pipeline::WEAK_TRACK_RATIO;
    while let Some(meta) = src.next_frame(&mut buf).unwrap() {
        let (kp_runs, passes, drops) = (pipeline.keypoint_runs(), pipeline.detections, pipeline.weak_drops);
        let r = pipeline.process(&buf, meta, &mut event).unwrap();
        // A weak track is dropped only where the detector sees no box on it; the clip has one
        // hand, always in view while tracked, so the box it has moved to is taken up at once.
        if let Some(t) = dropped_at.take() {
            assert!(r.hand && r.detected, "the hand was not taken up again after the weak track dropped at {t} s");
        }
        if pipeline.weak_drops > drops {
            assert!(!r.hand, "a dropped weak track still gave a hand at {} s", meta.time_s);
            dropped_at = Some(meta.time_s);
        }
        // A frame's work is bounded: one detector pass and one keypoint run at most (what a
        // pass finds for a track serves the next frame).
        assert!(
            pipeline.keypoint_runs() - kp_runs <= 1,
            "{} keypoint runs at {} s",
            pipeline.keypoint_runs() - kp_runs,
            meta.time_s
        );
        assert!(pipeline.detections - passes <= 1);
        assert_eq!(r.detected, pipeline.detections > passes);
        hands += usize::from(r.hand);
        checked += usize::from(r.detected);
        // A weak track does not wait for the periodic check: the detector runs on its frame
        // (where it does not, the confidence is the track's own).
        assert!(
            !r.hand || r.detected || r.confidence >= weak_below,
            "a weak track (confidence {}) at {} s went on without the detector",
            r.confidence,
            meta.time_s
        );
        // A hand is only ever taken up on a frame where the detector ran and found one.
        if r.hand && !was_hand {
            let strong = pipeline.detections().iter().any(|d| d.score >= pipeline.acquire_score());
            assert!(r.detected && strong, "a hand taken up at {} s without a detection", meta.time_s);
        }
        was_hand = r.hand;
    }
    assert!(checked > 0 && hands > 0, "{checked} detector passes, {hands} hand frames");
    assert_eq!(pipeline.drift_drops, 0, "the clip's single hand is never lost to a drift");
    // Measured with the f32 pair: edge96-soup re-seeded 7 weak tracks during the approaches
    // (2 with the int8 pair, 4 before session 18's one-pass-per-frame rule) and dropped none;
    // edge96-posture re-seeds 4 and drops one at 1.4 s, where the hand has moved off the
    // square taken up at 1.3 s and the detector's box (0.84) lies beside it; the next frame
    // takes the hand up from that box. With edge96-border and session 36's detector (`d7`),
    // and with session 38's (`d12`): 4 re-seeds, no drop; with session 40's (`d13`) and session
    // 41's soup (`d16`): 5 and none; with session 42's `d20` (192x144): 5 and none; with `d21`, 6 and none.
    // No re-seed would mean the weak path no longer runs;
    // more than one drop, that tracks are lost on a hand the detector sees.
    eprintln!("weak tracks: {} re-seeded, {} dropped", pipeline.weak_reseeds, pipeline.weak_drops);
    assert!((1..=10).contains(&pipeline.weak_reseeds), "{} weak tracks re-seeded", pipeline.weak_reseeds);
    assert!(pipeline.weak_drops <= 1, "{} weak tracks dropped on the clip's single hand", pipeline.weak_drops);
    assert!(dropped_at.is_none(), "the clip ended on a dropped weak track");
}

/// Runs the bundled clip through a pipeline built from `opts`; (hand frames, confidence at each
/// take-up, boxes refused at take-up).
fn take_ups(opts: &egograsp::app::RunOptions) -> (usize, Vec<f32>, u64) {
    let mut pipeline = egograsp::app::build_pipeline(opts, 0.0).unwrap();
    let mut src = ReplaySource::open(&root().join(egograsp::app::DEMO_CLIP), 30.0).unwrap();
    let (w, h) = src.size();
    let mut buf = egograsp::source::FrameBuf::new(w, h);
    let (mut event, mut hands, mut ups, mut was_hand) = (None, 0, Vec::new(), false);
    while let Some(meta) = src.next_frame(&mut buf).unwrap() {
        let r = pipeline.process(&buf, meta, &mut event).unwrap();
        hands += usize::from(r.hand);
        if r.hand && !was_hand {
            ups.push(r.confidence);
        }
        was_hand = r.hand;
    }
    (hands, ups, pipeline.takeup_refusals)
}

#[test]
fn a_hand_is_taken_up_only_at_the_take_up_confidence_and_kept_down_to_the_hand_confidence() {
    use egograsp::app::RunOptions;
    let opts = demo_f32();
    let g = opts.board.grasp.clone();
    let takeup = g.min_takeup_confidence.expect("the default board sets a take-up confidence");
    assert!(takeup > g.min_hand_confidence, "take-up {takeup} must be above the tracking level");
    let (hands, ups, _) = take_ups(&opts);
    // Every take-up reached the take-up level; the track then held on lower confidences.
    assert!(!ups.is_empty() && ups.iter().all(|&c| c >= takeup), "take-ups at {ups:?} under {takeup}");
    // Measured: 48 hand frames of 76 with either pair (the script holds a hand in 54).
    assert!(hands >= 35, "{hands} hand frames");
    // A level no hand on the clip reaches: nothing is taken up, and the refusals are counted.
    let mut strict = opts.clone();
    strict.board.grasp.min_takeup_confidence = Some(0.95);
    let (none, ups, refused) = take_ups(&strict);
    assert_eq!((none, ups.len()), (0, 0), "hands taken up at {ups:?} under a 0.95 take-up level");
    assert!(refused >= 5, "{refused} boxes refused at take-up");
    // The window search (no detector) takes hands up by the same rule, at its own level (`min_window_takeup_confidence`, 0.45 on the boards: a fixed window frames
    // the hand worse than a box, and at the box's 0.5 the soup took the hand up on 11 frames).
    let windows = RunOptions { no_detector: true, ..opts.clone() };
    let window_takeup = g.min_window_takeup_confidence.expect("the default board sets a window take-up level");
    assert!(window_takeup > g.min_hand_confidence && window_takeup < takeup, "window take-up {window_takeup}");
    let (hands, ups, _) = take_ups(&windows);
    assert!(
        !ups.is_empty() && ups.iter().all(|&c| c >= window_takeup),
        "window take-ups at {ups:?} under {window_takeup}"
    );
    // Measured: 35 hand frames with the soup (f32) at 0.45, 11 at 0.5.
    assert!(hands >= 30, "{hands} hand frames with the window search");
    let mut strict = windows.clone();
    strict.board.grasp.min_window_takeup_confidence = Some(0.95);
    assert_eq!(take_ups(&strict).0, 0, "the window search took a hand up under a 0.95 take-up level");
    // Without a level of its own it takes the box's.
    let mut inherit = windows;
    inherit.board.grasp.min_window_takeup_confidence = None;
    inherit.board.grasp.min_takeup_confidence = Some(0.95);
    assert_eq!(take_ups(&inherit).0, 0, "without its own level the window search must take the box's");
}

/// Runs the bundled clip; (hand frames, the lowest box score any pass kept, weak tracks
/// re-seeded, weak tracks dropped).
fn track_scores(opts: &egograsp::app::RunOptions) -> (usize, f32, u64, u64) {
    let mut pipeline = egograsp::app::build_pipeline(opts, 0.0).unwrap();
    let track = pipeline.track_score().expect("a detector");
    assert_eq!(track, opts.board.detector.as_ref().unwrap().track_score());
    let mut src = ReplaySource::open(&root().join(egograsp::app::DEMO_CLIP), 30.0).unwrap();
    let (w, h) = src.size();
    let mut buf = egograsp::source::FrameBuf::new(w, h);
    let (mut event, mut hands, mut lowest) = (None, 0, f32::INFINITY);
    while let Some(meta) = src.next_frame(&mut buf).unwrap() {
        let r = pipeline.process(&buf, meta, &mut event).unwrap();
        hands += usize::from(r.hand);
        if r.detected {
            lowest = pipeline.detections().iter().map(|d| d.score).fold(lowest, f32::min);
        }
    }
    (hands, lowest, pipeline.weak_reseeds, pipeline.weak_drops)
}

#[test]
fn a_track_is_confirmed_at_the_profiles_track_score() {
    let opts = demo_f32();
    let d = opts.board.detector.clone().expect("the default board names a detector");
    let track = d.track_score();
    assert!(track > d.min_score * egograsp::pipeline::TRACK_SCORE_RATIO && track < d.min_score, "track score {track}");
    // The board's level: no pass keeps a box under it.
    let (hands, lowest, _, _) = track_scores(&opts);
    assert!(lowest >= track, "lowest box {lowest}");
    // Measured: 48 hand frames of 76 at every track score from 0.25 to 0.5 (int8 and f32).
    assert!(hands >= 35, "{hands} hand frames");
    // The level decides which weak tracks live: with a high take-up score (0.7 before
    // session 45, `HIGH` below), boxes between 0.35 and it on a weak track re-seed it at a
    // track score of 0.35 and are no boxes at the high level, where the track is dropped. Measured: 3 re-seeds and 0 drops, against 1 and 2
    // (f32; int8: 5 and 0 against 1 and 3) with edge96-posture; 6 re-seeds and 1 drop against 2
    // and 3 with edge96-border (f32, session 35), whose one drop at 0.35 is the weak-track
    // drop the board allows on this clip (`the_pipeline_has_no_hand_on_frames_the_detector_finds_none_in`);
    // with session 36's detector (`d7`), and session 38's (`d12`), 3 and 0 against 2 and 1;
    // with session 40's (`d13`) and session 41's (`d16`), 2 and 0 against 1 and 1 (f32).
    // Session 42's `d20` (192x144) scores the clip's weak tracks higher: in f32 its one weak
    // track is re-seeded by a box over 0.7 at both levels (1 and 0 against 1 and 0, at every
    // take-up score from 0.6 to 0.75), so this part runs the boards' int8 pair, where it gives
    // 6 and 0 against 1 and 2 (`d21`, the shipped soup of four: 6 and 0 against 2 and 1).
    // Session 45's `d22` scores them higher still: at a take-up score of 0.7 both levels give
    // 3 and 0, so the high level is 0.75, where it gives 2 and 0 against 1 and 1 (int8 and
    // f32 alike; at 0.8, 1 and 0 against 0 and 1 in int8). Session 46's `d23`, with the boards'
    // take-up score at 0.4: 6 and 0 against 1 and 2 (int8).
    const HIGH: f32 = 0.75;
    let at = |track_min_score: f32| {
        let mut o = opts.clone();
        o.precision = Some(egograsp::contract::Precision::Int8);
        if let Some(det) = o.board.detector.as_mut() {
            (det.min_score, det.track_min_score) = (HIGH, Some(track_min_score));
        }
        track_scores(&o)
    };
    let (_, lowest, reseeds_low, drops_low) = at(0.35);
    assert!(lowest >= 0.35, "lowest box {lowest} at a track score of 0.35");
    let (_, lowest, reseeds_high, drops_high) = at(HIGH);
    assert!(lowest >= HIGH, "lowest box {lowest} at a track score of {HIGH}");
    eprintln!("track score 0.35: {reseeds_low} re-seeds, {drops_low} drops; {HIGH}: {reseeds_high}, {drops_high}");
    assert!(drops_low <= 1, "{drops_low} weak tracks dropped at a track score of 0.35");
    assert!(drops_high > drops_low, "{drops_high} weak tracks dropped at {HIGH}, {drops_low} at 0.35");
    assert!(reseeds_low > reseeds_high, "re-seeds {reseeds_low} at 0.35, {reseeds_high} at {HIGH}");
    // Without the field the ratio's level holds.
    let mut ratio = opts.clone();
    if let Some(det) = ratio.board.detector.as_mut() {
        det.track_min_score = None;
    }
    let (ratio_hands, ratio_lowest, _, _) = track_scores(&ratio);
    assert!(ratio_lowest >= d.min_score * egograsp::pipeline::TRACK_SCORE_RATIO);
    assert!(ratio_hands >= 35, "{ratio_hands} hand frames without the field");
}
