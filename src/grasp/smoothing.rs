//! Temporal smoothing of per-frame grasp probabilities into events, with hysteresis: a class
//! must stay above `enter` for `min_frames` frames to start an event, and the event lasts
//! while the leading class stays above `exit` (or the hand is gone for no longer than
//! `min_frames` frames). The event's class is the one with the most probability summed over
//! its frames, so a classifier that wavers between neighbouring types during one hold still
//! gives one event; only a class that leads above `enter` for `SPLIT_FACTOR * min_frames`
//! frames in a row splits it (a re-grasp without release). An event shorter than `min_secs`
//! (first to last frame) is dropped when it ends and counted: a short false track on clutter
//! can lead above `enter` for `min_frames`, a held grasp lasts longer. An event with more
//! than `max_weak_share` of its frames under the keypoint confidence `weak_below` (the level
//! that takes a hand up) is dropped too and counted: a detector box on clutter can be taken up
//! and tracked, but the keypoint model stays unsure along that track, where along a hand it
//! is sure on most frames (docs/detector.md, "The weak-event rule"). Fixed-size state, no
//! allocation.

use crate::taxonomy::NUM_FEIX;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothingConfig {
    pub enter: f32,
    pub exit: f32,
    pub min_frames: u32,
    /// Shortest event kept, first to last frame, in seconds (0: all).
    pub min_secs: f64,
    /// Keypoint confidence under which a frame is weak.
    pub weak_below: f32,
    /// Largest share of an event's frames that may be weak (1: no limit).
    pub max_weak_share: f32,
    /// Weight of the newest frame in the exponential moving average.
    pub alpha: f32,
}

/// A finished event, in frame times (seconds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothedEvent {
    pub class: usize,
    pub start: f64,
    pub end: f64,
    pub confidence: f32,
    pub frames: u32,
    /// Frames of the event whose keypoint confidence was under `weak_below`.
    pub weak_frames: u32,
}

// The active state carries two fixed class arrays on purpose: boxing them would allocate.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Idle,
    /// A candidate class and since when (time, frames) it has led above `enter`.
    Candidate {
        class: usize,
        since: f64,
        frames: u32,
        weak: u32,
        sum: f32,
    },
    Active {
        start: f64,
        last: f64,
        frames: u32,
        weak: u32,
        sums: [f32; NUM_FEIX],
        missing: u32,
        rival: Option<Rival>,
    },
}

/// Another class leading during an event: where it began and what it gathered since.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rival {
    class: usize,
    since: f64,
    /// The event's last frame time before the rival began.
    prev_last: f64,
    frames: u32,
    weak: u32,
    sums: [f32; NUM_FEIX],
}

/// A rival class splits an event after leading for this many times `min_frames`.
pub const SPLIT_FACTOR: u32 = 3;

fn argmax(v: &[f32]) -> usize {
    v.iter().enumerate().fold((0, f32::MIN), |b, (i, &x)| if x > b.1 { (i, x) } else { b }).0
}

#[derive(Debug, Clone)]
pub struct GraspSmoother {
    cfg: SmoothingConfig,
    classes: usize,
    ema: [f32; NUM_FEIX],
    have_ema: bool,
    state: State,
    short_dropped: u32,
    weak_dropped: u32,
}

impl GraspSmoother {
    pub fn new(cfg: SmoothingConfig, classes: usize) -> Self {
        GraspSmoother {
            cfg,
            classes: classes.min(NUM_FEIX),
            ema: [0.0; NUM_FEIX],
            have_ema: false,
            state: State::Idle,
            short_dropped: 0,
            weak_dropped: 0,
        }
    }

    /// Events dropped for lasting less than `min_secs`.
    pub fn short_dropped(&self) -> u32 {
        self.short_dropped
    }

    /// Events dropped for having more than `max_weak_share` of their frames weak.
    pub fn weak_dropped(&self) -> u32 {
        self.weak_dropped
    }

    /// The event, unless it is shorter than `min_secs` or too many of its frames are weak
    /// (then it is counted, as short if it is both).
    fn keep(&mut self, e: SmoothedEvent) -> Option<SmoothedEvent> {
        if e.end - e.start < self.cfg.min_secs {
            self.short_dropped += 1;
            None
        } else if e.weak_frames as f32 > self.cfg.max_weak_share * e.frames as f32 {
            self.weak_dropped += 1;
            None
        } else {
            Some(e)
        }
    }

    fn leader(&self) -> (usize, f32) {
        self.ema[..self.classes].iter().enumerate().fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b })
    }

    /// Feeds one frame at `time` with class probabilities and the keypoint confidence of the
    /// hand they were read from, or None when no hand is seen. Returns an event when one ends
    /// on this frame.
    pub fn update(&mut self, time: f64, probs: Option<(&[f32], f32)>) -> Option<SmoothedEvent> {
        let Some((p, confidence)) = probs else { return self.no_hand(time) };
        let w = u32::from(confidence < self.cfg.weak_below);
        let a = self.cfg.alpha;
        for (e, &v) in self.ema[..self.classes].iter_mut().zip(p) {
            *e = if self.have_ema { a * v + (1.0 - a) * *e } else { v };
        }
        self.have_ema = true;
        let (lead, lead_p) = self.leader();
        match self.state {
            State::Idle => {
                if lead_p >= self.cfg.enter {
                    self.state = State::Candidate { class: lead, since: time, frames: 1, weak: w, sum: p[lead] };
                    self.promote(time);
                }
                None
            }
            State::Candidate { class, since, frames, weak, sum } => {
                if lead == class && lead_p >= self.cfg.enter {
                    self.state =
                        State::Candidate { class, since, frames: frames + 1, weak: weak + w, sum: sum + p[class] };
                    self.promote(time);
                } else if lead_p >= self.cfg.enter {
                    self.state = State::Candidate { class: lead, since: time, frames: 1, weak: w, sum: p[lead] };
                    self.promote(time);
                } else {
                    self.state = State::Idle;
                }
                None
            }
            State::Active { start, frames, weak, mut sums, rival, .. } => {
                if lead_p < self.cfg.exit {
                    let ended = self.finish();
                    if lead_p >= self.cfg.enter {
                        self.state = State::Candidate { class: lead, since: time, frames: 1, weak: w, sum: p[lead] };
                        self.promote(time);
                    }
                    return ended;
                }
                let n = self.classes;
                for (s, &v) in sums[..n].iter_mut().zip(p) {
                    *s += v;
                }
                let prev_last = match self.state {
                    State::Active { last, .. } => last,
                    _ => time,
                };
                // The leader as a rival of the event's class, that class being judged on the
                // frames before the rival began (else a long rival would become the class).
                let mut r = match rival {
                    Some(r) if r.class == lead => r,
                    _ => Rival { class: lead, since: time, prev_last, frames: 0, weak: 0, sums: [0.0; NUM_FEIX] },
                };
                r.frames += 1;
                r.weak += w;
                for (s, &v) in r.sums[..n].iter_mut().zip(p) {
                    *s += v;
                }
                let mut before = sums;
                for (b, &v) in before[..n].iter_mut().zip(&r.sums[..n]) {
                    *b -= v;
                }
                let base = argmax(&before[..n]);
                let rival = (lead != base && lead_p >= self.cfg.enter && r.frames < frames + 1).then_some(r);
                if let Some(r) = rival
                    && r.frames >= SPLIT_FACTOR * self.cfg.min_frames
                {
                    // A re-grasp: the event ends where the rival began, which goes on as its own.
                    let kept = frames + 1 - r.frames;
                    let ended = SmoothedEvent {
                        class: base,
                        start,
                        end: r.prev_last,
                        confidence: before[base] / kept.max(1) as f32,
                        frames: kept,
                        weak_frames: weak + w - r.weak,
                    };
                    self.state = State::Active {
                        start: r.since,
                        last: time,
                        frames: r.frames,
                        weak: r.weak,
                        sums: r.sums,
                        missing: 0,
                        rival: None,
                    };
                    return self.keep(ended);
                }
                self.state =
                    State::Active { start, last: time, frames: frames + 1, weak: weak + w, sums, missing: 0, rival };
                None
            }
        }
    }

    /// `time`: the frame that made the candidate an event, its last frame so far.
    fn promote(&mut self, time: f64) {
        if let State::Candidate { class, since, frames, weak, sum } = self.state
            && frames >= self.cfg.min_frames
        {
            // The candidate's frames all led with `class`: its mean stands for their sum.
            let mut sums = [0.0; NUM_FEIX];
            sums[class] = sum;
            self.state = State::Active { start: since, last: time, frames, weak, sums, missing: 0, rival: None };
        }
    }

    fn no_hand(&mut self, _time: f64) -> Option<SmoothedEvent> {
        self.have_ema = false;
        match self.state {
            State::Active { start, last, frames, weak, sums, missing, rival } => {
                if missing + 1 > self.cfg.min_frames {
                    self.finish()
                } else {
                    self.state = State::Active { start, last, frames, weak, sums, missing: missing + 1, rival };
                    None
                }
            }
            _ => {
                self.state = State::Idle;
                None
            }
        }
    }

    fn finish(&mut self) -> Option<SmoothedEvent> {
        let s = std::mem::replace(&mut self.state, State::Idle);
        match s {
            State::Active { start, last, frames, weak, sums, .. } => {
                let class = argmax(&sums[..self.classes]);
                let e = SmoothedEvent {
                    class,
                    start,
                    end: last,
                    confidence: sums[class] / frames.max(1) as f32,
                    frames,
                    weak_frames: weak,
                };
                self.keep(e)
            }
            _ => None,
        }
    }

    /// Ends a running event (end of stream or shutdown).
    pub fn flush(&mut self) -> Option<SmoothedEvent> {
        self.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn probs(class: usize, p: f32) -> [f32; 4] {
        let mut v = [(1.0 - p) / 3.0; 4];
        v[class] = p;
        v
    }

    /// Probabilities read from a hand the keypoint model is sure of.
    fn sure(p: &[f32; 4]) -> Option<(&[f32], f32)> {
        Some((&p[..], 0.9))
    }

    fn cfg() -> SmoothingConfig {
        SmoothingConfig {
            enter: 0.6,
            exit: 0.4,
            min_frames: 3,
            min_secs: 0.0,
            weak_below: 0.5,
            max_weak_share: 1.0,
            alpha: 0.5,
        }
    }

    #[test]
    fn an_event_shorter_than_min_secs_is_dropped_and_counted() {
        // At 10 fps: 6 frames of class 1 span 0.5 s, 12 frames of class 2 span 1.1 s, with
        // four frames of no hand between them. At 0.8 s the first is dropped, the second kept.
        let run = |min_secs: f64| {
            let mut s = GraspSmoother::new(SmoothingConfig { min_secs, ..cfg() }, 4);
            let mut events = Vec::new();
            let mut frame = 0u32;
            for (class, frames) in [(Some(1), 6), (None, 4), (Some(2), 12), (None, 5)] {
                for _ in 0..frames {
                    let p = class.map(|c| probs(c, 0.95));
                    // Times from the frame number, so the first event spans exactly 0.5 s.
                    events.extend(s.update(f64::from(frame) * 0.1, p.as_ref().and_then(sure)));
                    frame += 1;
                }
            }
            events.extend(s.flush());
            (events, s.short_dropped())
        };
        let (all, dropped) = run(0.0);
        assert_eq!((all.iter().map(|e| (e.class, e.frames)).collect::<Vec<_>>(), dropped), (vec![(1, 6), (2, 12)], 0));
        let (kept, dropped) = run(0.8);
        assert_eq!((kept.len(), dropped), (1, 1), "{kept:?}");
        assert_eq!(kept[0], all[1]);
        // The limit is inclusive: the event of exactly 0.5 s is kept at 0.5, dropped just above.
        let (kept, dropped) = run(0.5);
        assert_eq!((kept.len(), dropped), (2, 0), "{kept:?}");
        let (kept, dropped) = run(0.5 + 1e-9);
        assert_eq!((kept.len(), dropped), (1, 1), "{kept:?}");
    }

    /// Runs `(class, frames, keypoint confidence)` stretches at 10 fps (class None: no hand)
    /// and returns the events and the weak drops.
    fn weak_run(max_weak_share: f32, parts: &[(Option<usize>, u32, f32)]) -> (Vec<SmoothedEvent>, u32) {
        let mut s = GraspSmoother::new(SmoothingConfig { max_weak_share, ..cfg() }, 4);
        let (mut events, mut frame) = (Vec::new(), 0u32);
        for &(class, frames, conf) in parts {
            for _ in 0..frames {
                let p = class.map(|c| probs(c, 0.95));
                events.extend(s.update(f64::from(frame) * 0.1, p.as_ref().map(|p| (&p[..], conf))));
                frame += 1;
            }
        }
        events.extend(s.flush());
        (events, s.weak_dropped())
    }

    #[test]
    fn an_event_with_too_many_weak_frames_is_dropped_and_counted() {
        // Two holds of 12 frames: the first on 10 frames under weak_below (0.5), as the
        // clutter track of hand-free clip 24, the second on 3, as a real hold's worst.
        let holds = |first: u32, second: u32| {
            vec![
                (Some(1), 12 - first, 0.7),
                (Some(1), first, 0.45),
                (None, 5, 0.0),
                (Some(2), second, 0.45),
                (Some(2), 12 - second, 0.7),
                (None, 5, 0.0),
            ]
        };
        let (all, dropped) = weak_run(1.0, &holds(10, 3));
        assert_eq!(
            all.iter().map(|e| (e.class, e.frames, e.weak_frames)).collect::<Vec<_>>(),
            [(1, 12, 10), (2, 12, 3)]
        );
        assert_eq!(dropped, 0);
        let (kept, dropped) = weak_run(0.5, &holds(10, 3));
        assert_eq!((kept.len(), dropped), (1, 1), "{kept:?}");
        assert_eq!(kept[0], all[1]);
        // "More than" the share: exactly half weak is kept, one frame more is not.
        let (kept, dropped) = weak_run(0.5, &holds(6, 7));
        assert_eq!(kept.iter().map(|e| (e.class, e.weak_frames)).collect::<Vec<_>>(), [(1, 6)]);
        assert_eq!(dropped, 1);
        // No limit at 1 even when every frame is weak; none kept at 0 when one is.
        assert_eq!(weak_run(1.0, &holds(12, 12)).0.len(), 2);
        let (kept, dropped) = weak_run(0.0, &holds(1, 0));
        assert_eq!((kept.iter().map(|e| (e.class, e.weak_frames)).collect::<Vec<_>>(), dropped), (vec![(2, 0)], 1));
    }

    #[test]
    fn a_split_event_counts_its_weak_frames_on_each_side() {
        // A re-grasp without release: class 1 for 15 frames, then class 2 for 15, one of the
        // two weak throughout. The split gives each part its own frames' count.
        for (first, second) in [(0.45, 0.7), (0.7, 0.45)] {
            let parts = [(Some(1), 15, first), (Some(2), 15, second)];
            let (all, _) = weak_run(1.0, &parts);
            assert_eq!(all.iter().map(|e| e.class).collect::<Vec<_>>(), [1, 2], "{all:?}");
            // The first class-2 frame ties the two in the EMA, so class 1 still leads on it:
            // the first part has 16 frames, the second 14, and the switch frame's confidence
            // is the second stretch's.
            let weak = if first < 0.5 { (15, 0) } else { (1, 14) };
            assert_eq!(all.iter().map(|e| (e.frames, e.weak_frames)).collect::<Vec<_>>(), [(16, weak.0), (14, weak.1)]);
            let (kept, dropped) = weak_run(0.5, &parts);
            assert_eq!(dropped, 1, "{kept:?}");
            assert_eq!(kept.iter().map(|e| e.class).collect::<Vec<_>>(), [if first < 0.5 { 2 } else { 1 }]);
        }
    }

    #[test]
    fn an_event_that_ends_as_soon_as_it_starts_ends_at_its_last_frame() {
        // Exactly min_frames (3) frames of class 1, then the stream ends: the event spans its
        // three frames (it used to end where it started, at 0.0 s).
        let mut s = GraspSmoother::new(cfg(), 4);
        let mut events = Vec::new();
        for i in 0..3 {
            events.extend(s.update(i as f64 * 0.1, sure(&probs(1, 0.95))));
        }
        events.extend(s.flush());
        assert_eq!(events.len(), 1, "{events:?}");
        let e = events[0];
        assert_eq!((e.class, e.frames), (1, 3), "{e:?}");
        assert!((e.start - 0.0).abs() < 1e-9 && (e.end - 0.2).abs() < 1e-9, "{e:?}");
    }

    #[test]
    fn a_held_grasp_with_flicker_is_one_event() {
        let mut s = GraspSmoother::new(cfg(), 4);
        let mut events = Vec::new();
        // 20 frames of class 2, every fourth frame a dip to 0.45 and one frame of no hand.
        for i in 0..20 {
            let t = i as f64 * 0.1;
            let e = if i == 10 {
                s.update(t, None)
            } else {
                let p = if i % 4 == 3 { 0.45 } else { 0.9 };
                s.update(t, sure(&probs(2, p)))
            };
            events.extend(e);
        }
        events.extend(s.flush());
        assert_eq!(events.len(), 1, "{events:?}");
        let e = events[0];
        assert_eq!(e.class, 2);
        assert!((e.start - 0.0).abs() < 1e-9 && (e.end - 1.9).abs() < 1e-9, "{e:?}");
        assert_eq!(e.frames, 19);
    }

    #[test]
    fn a_wavering_hold_is_one_event_of_its_dominant_class() {
        let mut s = GraspSmoother::new(cfg(), 4);
        let mut events = Vec::new();
        // 24 frames, class 1 and class 2 leading in turns of 4 frames (shorter than the
        // 3 x 3 frames a split needs); class 1 with more probability overall.
        for i in 0..24 {
            let c = if (i / 4) % 2 == 0 { 1 } else { 2 };
            let p = if c == 1 { 0.9 } else { 0.7 };
            events.extend(s.update(i as f64 * 0.1, sure(&probs(c, p))));
        }
        events.extend(s.flush());
        assert_eq!(events.len(), 1, "{events:?}");
        assert_eq!((events[0].class, events[0].frames), (1, 24), "{events:?}");
    }

    #[test]
    fn short_blips_make_no_event_and_a_switch_makes_two() {
        let mut s = GraspSmoother::new(cfg(), 4);
        let mut events = Vec::new();
        for i in 0..2 {
            events.extend(s.update(i as f64, sure(&probs(1, 0.95))));
        }
        events.extend(s.update(2.0, None));
        assert!(events.is_empty());
        for i in 3..10 {
            events.extend(s.update(i as f64, sure(&probs(0, 0.9))));
        }
        for i in 10..25 {
            events.extend(s.update(i as f64, sure(&probs(3, 0.95))));
        }
        events.extend(s.flush());
        let classes: Vec<usize> = events.iter().map(|e| e.class).collect();
        assert_eq!(classes, vec![0, 3], "{events:?}");
        // The first ends where the second began (class 3 leads from frame 11, as the EMA
        // of frame 10 still favours class 0).
        assert_eq!((events[0].start, events[0].end, events[0].frames), (3.0, 10.0, 8), "{events:?}");
        assert_eq!((events[1].start, events[1].end, events[1].frames), (11.0, 24.0, 14), "{events:?}");
    }
}
