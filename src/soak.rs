//! `egograsp soak`: the replay looped through the emulated camera for a given time, with
//! resident memory, latency percentiles and allocator counts per window, so a long run
//! shows whether anything grows. Faults can be injected on the way (`faults::FaultPlan`).

use std::time::Instant;

use crate::alloc::AllocStats;
use crate::app::{AppError, RunOptions};
use crate::faults::{EmulatedCamera, FaultCounts, FaultPlan};
use crate::source::{FrameBuf, FrameSource};

/// Frame latencies kept per window; a window with more frames keeps its first ones.
const MAX_SAMPLES: usize = 1 << 17;

/// One window of a soak run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoakWindow {
    /// Seconds since the start of the run at the window's end.
    pub end_s: f64,
    pub frames: u64,
    /// Per-frame latency (capture, decode, pipeline, log) over the window.
    pub p50_ms: f32,
    pub p95_ms: f32,
    /// Resident set size at the window's end (kB, /proc/self/status VmRSS).
    pub rss_kb: u64,
    /// Allocator counters at the window's end (cumulative since the process started).
    pub alloc: AllocStats,
    pub events: u64,
}

/// What a soak run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct SoakReport {
    pub windows: Vec<SoakWindow>,
    pub frames: u64,
    pub events: u64,
    pub decode_failures: u64,
    pub time_repairs: u64,
    pub faults: FaultCounts,
}

impl SoakReport {
    /// (RSS drift kB, p95 drift as a fraction, system allocations) from the start of the
    /// steady state to the end. The first window is the warm-up (model plans, the pool
    /// filling): memory and allocations are measured from its end, latency from the
    /// second window (the first's p95 holds the cold first frames) to the last.
    pub fn drift(&self) -> Option<(i64, f64, u64)> {
        let (first, last) = (self.windows.first()?, self.windows.last()?);
        let base = self.windows.get(1).filter(|_| self.windows.len() > 2).unwrap_or(first);
        let p95 = f64::from(last.p95_ms) / f64::from(base.p95_ms).max(1e-6) - 1.0;
        Some((last.rss_kb as i64 - first.rss_kb as i64, p95, last.alloc.system - first.alloc.system))
    }
}

/// Resident set size in kB (0 where /proc is not there).
pub fn rss_kb() -> u64 {
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else { return 0 };
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// Runs the pipeline on the looped clip of `opts` (a replay) for `duration_s`, reporting
/// each `window_s` window through `on_window` as it ends.
pub fn soak(
    opts: &RunOptions,
    duration_s: f64,
    window_s: f64,
    plan: FaultPlan,
    alloc_stats: &dyn Fn() -> AllocStats,
    on_window: &mut dyn FnMut(&SoakWindow),
) -> Result<SoakReport, AppError> {
    let crate::app::Input::Replay(dir) = &opts.input else {
        return Err(AppError::Usage("soak replays a clip: give --replay DIR (or none for the bundled clip)".into()));
    };
    if !(duration_s > 0.0 && window_s > 0.0) {
        return Err(AppError::Usage("soak: --duration-s and --window-s must be positive".into()));
    }
    let mut camera = EmulatedCamera::open(dir, None, plan).map_err(|e| AppError::Replay { message: e.to_string() })?;
    let epoch_s = crate::app::now_epoch_s();
    let mut pipeline = crate::app::build_pipeline(opts, epoch_s)?;
    crate::alloc::begin_steady_state();
    let mut log = crate::app::open_event_log(opts)?;
    let (w, h) = camera.size();
    let mut frame = FrameBuf::new(w, h);
    let mut samples = vec![0f32; MAX_SAMPLES];
    let mut report = SoakReport {
        windows: Vec::with_capacity((duration_s / window_s).ceil() as usize + 1),
        frames: 0,
        events: 0,
        decode_failures: 0,
        time_repairs: 0,
        faults: FaultCounts::default(),
    };
    let start = Instant::now();
    let mut window_start = start;
    let (mut n, mut window_frames) = (0usize, 0u64);
    let mut event = None;
    loop {
        let t0 = Instant::now();
        let Some(meta) = camera.next_frame(&mut frame).map_err(|e| AppError::Replay { message: e.to_string() })? else {
            break;
        };
        pipeline.process(&frame, meta, &mut event)?;
        if let Some(e) = event.take() {
            report.events += 1;
            if let Some(log) = log.as_mut() {
                log.append(&e);
            }
        }
        if let Some(log) = log.as_mut() {
            log.flush();
        }
        if n < MAX_SAMPLES {
            samples[n] = t0.elapsed().as_secs_f32() * 1e3;
            n += 1;
        }
        window_frames += 1;
        let now = Instant::now();
        let done = (now - start).as_secs_f64() >= duration_s;
        if (now - window_start).as_secs_f64() >= window_s || done {
            let v = &mut samples[..n];
            v.sort_unstable_by(|a, b| a.total_cmp(b));
            let at = |q: f32| v.get(((q * (n.max(1) - 1) as f32).round() as usize).min(n.saturating_sub(1)));
            let window = SoakWindow {
                end_s: (now - start).as_secs_f64(),
                frames: window_frames,
                p50_ms: at(0.5).copied().unwrap_or(0.0),
                p95_ms: at(0.95).copied().unwrap_or(0.0),
                rss_kb: rss_kb(),
                alloc: alloc_stats(),
                events: report.events,
            };
            on_window(&window);
            // Capacity was reserved for every window: no allocation here either.
            report.windows.push(window);
            n = 0;
            window_frames = 0;
            window_start = now;
        }
        if done {
            break;
        }
    }
    if let Some(log) = log.as_mut() {
        log.close().map_err(|e| AppError::Log { message: e.to_string() })?;
    }
    report.frames = pipeline.frames;
    report.decode_failures = camera.decode_failures();
    report.time_repairs = pipeline.time_repairs;
    report.faults = camera.counts;
    Ok(report)
}
