//! Temporal smoothing of per-frame grasp probabilities into events, with hysteresis: a class
//! must stay above `enter` for `min_frames` frames to start an event, and the event lasts
//! until its class falls below `exit` (or the hand is gone for longer than `min_frames`
//! frames). A held grasp gives one event, not flicker. Fixed-size state, no allocation.

use crate::taxonomy::NUM_FEIX;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothingConfig {
    pub enter: f32,
    pub exit: f32,
    pub min_frames: u32,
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
        class: usize,
        start: f64,
        last: f64,
        frames: u32,
        sum: f32,
        missing: u32,
    },
}

#[derive(Debug, Clone)]
pub struct GraspSmoother {
    cfg: SmoothingConfig,
    classes: usize,
    ema: [f32; NUM_FEIX],
    have_ema: bool,
    state: State,
}

impl GraspSmoother {
    pub fn new(cfg: SmoothingConfig, classes: usize) -> Self {
        GraspSmoother { cfg, classes: classes.min(NUM_FEIX), ema: [0.0; NUM_FEIX], have_ema: false, state: State::Idle }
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
                    self.promote();
                }
                None
            }
            State::Candidate { class, since, frames, sum } => {
                if lead == class && lead_p >= self.cfg.enter {
                    self.state = State::Candidate { class, since, frames: frames + 1, sum: sum + p[class] };
                    self.promote();
                } else if lead_p >= self.cfg.enter {
                    self.state = State::Candidate { class: lead, since: time, frames: 1, sum: p[lead] };
                    self.promote();
                } else {
                    self.state = State::Idle;
                }
                None
            }
            State::Active { class, start, frames, sum, .. } => {
                if self.ema[class] >= self.cfg.exit {
                    self.state =
                        State::Active { class, start, last: time, frames: frames + 1, sum: sum + p[class], missing: 0 };
                    None
                } else {
                    let ended = self.finish();
                    // The frame that ended it may start the next one.
                    if lead_p >= self.cfg.enter {
                        self.state = State::Candidate { class: lead, since: time, frames: 1, sum: p[lead] };
                        self.promote();
                    }
                    ended
                }
            }
        }
    }

    fn promote(&mut self) {
        if let State::Candidate { class, since, frames, sum } = self.state
            && frames >= self.cfg.min_frames
        {
            self.state = State::Active { class, start: since, last: since, frames, sum, missing: 0 };
        }
    }

    fn no_hand(&mut self, _time: f64) -> Option<SmoothedEvent> {
        self.have_ema = false;
        match self.state {
            State::Active { class, start, last, frames, sum, missing } => {
                if missing + 1 > self.cfg.min_frames {
                    self.finish()
                } else {
                    self.state = State::Active { class, start, last, frames, sum, missing: missing + 1 };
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
            State::Active { class, start, last, frames, sum, .. } => {
                Some(SmoothedEvent { class, start, end: last, confidence: sum / frames.max(1) as f32, frames })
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
        SmoothingConfig { enter: 0.6, exit: 0.4, min_frames: 3, alpha: 0.5 }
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
        for i in 10..17 {
            events.extend(s.update(i as f64, Some(&probs(3, 0.95))));
        }
        events.extend(s.flush());
        let classes: Vec<usize> = events.iter().map(|e| e.class).collect();
        assert_eq!(classes, vec![0, 3], "{events:?}");
    }
}
