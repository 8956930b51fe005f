//! Temporal smoothing of per-frame grasp probabilities into events, with hysteresis: a class
//! must stay above `enter` for `min_frames` frames to start an event, and the event lasts
//! while the leading class stays above `exit` (or the hand is gone for no longer than
//! `min_frames` frames). The event's class is the one with the most probability summed over
//! its frames, so a classifier that wavers between neighbouring types during one hold still
//! gives one event; only a class that leads above `enter` for `SPLIT_FACTOR * min_frames`
//! frames in a row splits it (a re-grasp without release). An event shorter than `min_secs`
//! (first to last frame) is dropped when it ends and counted: a short false track on clutter
//! can lead above `enter` for `min_frames`, a held grasp lasts longer. Fixed-size state, no
//! allocation.

use crate::taxonomy::NUM_FEIX;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothingConfig {
    pub enter: f32,
    pub exit: f32,
    pub min_frames: u32,
    /// Shortest event kept, first to last frame, in seconds (0: all).
    pub min_secs: f64,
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
        sum: f32,
    },
    Active {
        start: f64,
        last: f64,
        frames: u32,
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
        }
    }

    /// Events dropped for lasting less than `min_secs`.
    pub fn short_dropped(&self) -> u32 {
        self.short_dropped
    }

    /// The event, unless it is shorter than `min_secs` (then it is counted).
    fn keep(&mut self, e: SmoothedEvent) -> Option<SmoothedEvent> {
        if e.end - e.start < self.cfg.min_secs {
            self.short_dropped += 1;
            None
        } else {
            Some(e)
        }
    }

    fn leader(&self) -> (usize, f32) {
        self.ema[..self.classes].iter().enumerate().fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b })
    }

    /// Feeds one frame at `time` with class probabilities, or None when no hand is seen.
    /// Returns an event when one ends on this frame.
    pub fn update(&mut self, time: f64, probs: Option<&[f32]>) -> Option<SmoothedEvent> {
        let Some(p) = probs else { return self.no_hand(time) };
        let a = self.cfg.alpha;
        for (e, &v) in self.ema[..self.classes].iter_mut().zip(p) {
            *e = if self.have_ema { a * v + (1.0 - a) * *e } else { v };
        }
        self.have_ema = true;
        let (lead, lead_p) = self.leader();
        match self.state {
            State::Idle => {
                if lead_p >= self.cfg.enter {
                    self.state = State::Candidate { class: lead, since: time, frames: 1, sum: p[lead] };
                    self.promote(time);
                }
                None
            }
            State::Candidate { class, since, frames, sum } => {
                if lead == class && lead_p >= self.cfg.enter {
                    self.state = State::Candidate { class, since, frames: frames + 1, sum: sum + p[class] };
                    self.promote(time);
                } else if lead_p >= self.cfg.enter {
                    self.state = State::Candidate { class: lead, since: time, frames: 1, sum: p[lead] };
                    self.promote(time);
                } else {
                    self.state = State::Idle;
                }
                None
            }
            State::Active { start, frames, mut sums, rival, .. } => {
                if lead_p < self.cfg.exit {
                    let ended = self.finish();
                    if lead_p >= self.cfg.enter {
                        self.state = State::Candidate { class: lead, since: time, frames: 1, sum: p[lead] };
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
                    _ => Rival { class: lead, since: time, prev_last, frames: 0, sums: [0.0; NUM_FEIX] },
                };
                r.frames += 1;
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
                    };
                    self.state = State::Active {
                        start: r.since,
                        last: time,
                        frames: r.frames,
                        sums: r.sums,
                        missing: 0,
                        rival: None,
                    };
                    return self.keep(ended);
                }
                self.state = State::Active { start, last: time, frames: frames + 1, sums, missing: 0, rival };
                None
            }
        }
    }

    /// `time`: the frame that made the candidate an event, its last frame so far.
    fn promote(&mut self, time: f64) {
        if let State::Candidate { class, since, frames, sum } = self.state
            && frames >= self.cfg.min_frames
        {
            // The candidate's frames all led with `class`: its mean stands for their sum.
            let mut sums = [0.0; NUM_FEIX];
            sums[class] = sum;
            self.state = State::Active { start: since, last: time, frames, sums, missing: 0, rival: None };
        }
    }

    fn no_hand(&mut self, _time: f64) -> Option<SmoothedEvent> {
        self.have_ema = false;
        match self.state {
            State::Active { start, last, frames, sums, missing, rival } => {
                if missing + 1 > self.cfg.min_frames {
                    self.finish()
                } else {
                    self.state = State::Active { start, last, frames, sums, missing: missing + 1, rival };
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
            State::Active { start, last, frames, sums, .. } => {
                let class = argmax(&sums[..self.classes]);
                let e =
                    SmoothedEvent { class, start, end: last, confidence: sums[class] / frames.max(1) as f32, frames };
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

    fn cfg() -> SmoothingConfig {
        SmoothingConfig { enter: 0.6, exit: 0.4, min_frames: 3, min_secs: 0.0, alpha: 0.5 }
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
                    events.extend(s.update(f64::from(frame) * 0.1, p.as_ref().map(|p| &p[..])));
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

    #[test]
    fn an_event_that_ends_as_soon_as_it_starts_ends_at_its_last_frame() {
        // Exactly min_frames (3) frames of class 1, then the stream ends: the event spans its
        // three frames (it used to end where it started, at 0.0 s).
        let mut s = GraspSmoother::new(cfg(), 4);
        let mut events = Vec::new();
        for i in 0..3 {
            events.extend(s.update(i as f64 * 0.1, Some(&probs(1, 0.95))));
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
                s.update(t, Some(&probs(2, p)))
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
            events.extend(s.update(i as f64 * 0.1, Some(&probs(c, p))));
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
            events.extend(s.update(i as f64, Some(&probs(1, 0.95))));
        }
        events.extend(s.update(2.0, None));
        assert!(events.is_empty());
        for i in 3..10 {
            events.extend(s.update(i as f64, Some(&probs(0, 0.9))));
        }
        for i in 10..25 {
            events.extend(s.update(i as f64, Some(&probs(3, 0.95))));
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
