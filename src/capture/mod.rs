//! Capture: frames from the world into RGB buffers. The sources behind `source::FrameSource`
//! (V4L2 camera, replay, synthetic, the faulted emulated camera), pixel conversion and
//! decoding, and (this file) the capture thread.
//!
//! A capture thread in front of a live source: frames are grabbed and decoded while the
//! previous one is processed, into a fixed set of buffers; when processing falls behind,
//! the newest frame wins and the older ones are dropped and counted.
//!
//! The hand-over is a bounded `heapless::Deque` of buffer indices under a mutex: no
//! allocation after start, and the camera's own ring is never starved by a slow consumer.

pub mod camera;
pub mod faults;
pub mod pixels;
pub mod source;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use heapless::Deque;

use crate::source::{FrameBuf, FrameMeta, FrameSource, SourceError};

/// Frame buffers in flight: one being filled, one ready, one being processed, one spare.
const SLOTS: usize = 4;

#[derive(Default)]
struct Queues {
    /// Filled buffers, oldest first.
    ready: Deque<(usize, FrameMeta), SLOTS>,
    /// Buffers the producer may fill.
    free: Deque<usize, SLOTS>,
    /// Set when the source ended or failed.
    finished: bool,
    error: Option<SourceError>,
}

struct Shared {
    queues: Mutex<Queues>,
    wake: Condvar,
    slots: [Mutex<FrameBuf>; SLOTS],
    stop: AtomicBool,
    dropped: AtomicU64,
    decode_failures: AtomicU64,
}

/// A `FrameSource` whose frames come from a thread that runs the inner source.
pub struct ThreadedSource {
    shared: Arc<Shared>,
    size: (usize, usize),
    /// The slot the consumer holds (returned to `free` at the next call).
    held: Option<usize>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for ThreadedSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ThreadedSource").field("size", &self.size).finish()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic in the other thread must not take the frame loop down with it.
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl ThreadedSource {
    /// Starts the capture thread over `inner`.
    pub fn spawn<S: FrameSource + Send + 'static>(mut inner: S) -> Result<Self, SourceError> {
        let size = inner.size();
        let mut free = Deque::new();
        for i in 0..SLOTS {
            let _ = free.push_back(i);
        }
        let shared = Arc::new(Shared {
            queues: Mutex::new(Queues { free, ..Queues::default() }),
            wake: Condvar::new(),
            slots: std::array::from_fn(|_| Mutex::new(FrameBuf::new(size.0, size.1))),
            stop: AtomicBool::new(false),
            dropped: AtomicU64::new(0),
            decode_failures: AtomicU64::new(0),
        });
        let producer = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("capture".into())
            .spawn(move || produce(&mut inner, &producer))
            .map_err(|e| SourceError::Camera { device: "capture thread".into(), message: e.to_string() })?;
        Ok(ThreadedSource { shared, size, held: None, thread: Some(thread) })
    }
}

fn produce<S: FrameSource>(inner: &mut S, shared: &Shared) {
    loop {
        if shared.stop.load(Ordering::Relaxed) {
            break;
        }
        // A free slot, or else the oldest ready frame, which is now stale: newest wins.
        let slot = {
            let mut q = lock(&shared.queues);
            match q.free.pop_front() {
                Some(s) => s,
                None => match q.ready.pop_front() {
                    Some((s, _)) => {
                        shared.dropped.fetch_add(1, Ordering::Relaxed);
                        s
                    }
                    None => {
                        // Every slot is held by the consumer: cannot happen with SLOTS > 2.
                        drop(q);
                        std::thread::yield_now();
                        continue;
                    }
                },
            }
        };
        let got = {
            let mut buf = lock(&shared.slots[slot]);
            inner.next_frame(&mut buf)
        };
        shared.decode_failures.store(inner.decode_failures(), Ordering::Relaxed);
        let mut q = lock(&shared.queues);
        match got {
            Ok(Some(meta)) => {
                let _ = q.ready.push_back((slot, meta));
            }
            Ok(None) => {
                let _ = q.free.push_back(slot);
                q.finished = true;
            }
            Err(e) => {
                let _ = q.free.push_back(slot);
                q.finished = true;
                q.error = Some(e);
            }
        }
        let done = q.finished;
        drop(q);
        shared.wake.notify_one();
        if done {
            break;
        }
    }
}

impl FrameSource for ThreadedSource {
    fn size(&self) -> (usize, usize) {
        self.size
    }

    /// Waits for a frame and swaps it into `buf` (no copy: the buffers trade places).
    fn next_frame(&mut self, buf: &mut FrameBuf) -> Result<Option<FrameMeta>, SourceError> {
        let mut q = lock(&self.shared.queues);
        if let Some(h) = self.held.take() {
            let _ = q.free.push_back(h);
        }
        loop {
            // Newest wins: older ready frames go back to the producer, counted as dropped.
            if let Some((slot, meta)) = q.ready.pop_back() {
                while let Some((old, _)) = q.ready.pop_front() {
                    self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                    let _ = q.free.push_back(old);
                }
                drop(q);
                let mut s = lock(&self.shared.slots[slot]);
                std::mem::swap(&mut *s, buf);
                self.held = Some(slot);
                return Ok(Some(meta));
            }
            if q.finished {
                return match q.error.take() {
                    Some(e) => Err(e),
                    None => Ok(None),
                };
            }
            q = self.shared.wake.wait(q).unwrap_or_else(std::sync::PoisonError::into_inner);
        }
    }

    fn decode_failures(&self) -> u64 {
        self.shared.decode_failures.load(Ordering::Relaxed)
    }

    fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

impl Drop for ThreadedSource {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        // The producer may be blocked in the camera's next frame (2 s timeout at most) or
        // done; either way it sees `stop` and exits.
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    /// Frames numbered in their first byte, produced every `period`.
    struct Numbered {
        n: u64,
        total: u64,
        period: Duration,
    }

    impl FrameSource for Numbered {
        fn size(&self) -> (usize, usize) {
            (4, 2)
        }
        fn next_frame(&mut self, buf: &mut FrameBuf) -> Result<Option<FrameMeta>, SourceError> {
            if self.n == self.total {
                return Ok(None);
            }
            std::thread::sleep(self.period);
            buf.data[0] = self.n as u8;
            self.n += 1;
            Ok(Some(FrameMeta { index: self.n - 1, time_s: self.n as f64 }))
        }
        fn decode_failures(&self) -> u64 {
            0
        }
    }

    #[test]
    fn a_fast_consumer_gets_the_frames_in_order() {
        let mut src = ThreadedSource::spawn(Numbered { n: 0, total: 50, period: Duration::from_millis(5) }).unwrap();
        let mut buf = FrameBuf::new(4, 2);
        let mut seen = Vec::new();
        while let Some(meta) = src.next_frame(&mut buf).unwrap() {
            assert_eq!(u64::from(buf.data[0]), meta.index);
            seen.push(meta.index);
        }
        // A consumer that waits on every frame sees (nearly) all; a scheduling hiccup longer
        // than a frame period on a loaded machine may drop one.
        assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
        assert_eq!(seen.len() as u64 + src.dropped(), 50);
        assert!(src.dropped() <= 5, "{} dropped", src.dropped());
    }

    #[test]
    fn a_slow_consumer_gets_the_newest_frame_and_drops_are_counted() {
        let total = 60;
        let mut src = ThreadedSource::spawn(Numbered { n: 0, total, period: Duration::from_millis(2) }).unwrap();
        let mut buf = FrameBuf::new(4, 2);
        let mut seen = Vec::new();
        while let Some(meta) = src.next_frame(&mut buf).unwrap() {
            assert_eq!(u64::from(buf.data[0]), meta.index, "the buffer holds the frame its meta names");
            seen.push(meta.index);
            std::thread::sleep(Duration::from_millis(10));
        }
        assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
        assert!(seen.len() < 30, "a consumer 5x slower must skip frames: {}", seen.len());
        // Every frame is either seen or counted as dropped.
        assert_eq!(seen.len() as u64 + src.dropped(), total, "{seen:?}");
        assert_eq!(*seen.last().unwrap(), total - 1, "the last frame wins");
    }
}
