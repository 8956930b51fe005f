//! The grasp event log: JSON Lines, append-only, synced at each event (configurable),
//! rotated by size, repaired on open when power was lost in the middle of a line, and kept
//! in a bounded queue while the disk is full or read-only.
//!
//! Times are seconds since the Unix epoch, taken as the monotonic clock plus the wall-clock
//! epoch read once at start (so an NTP step while running cannot reorder events).

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

/// One grasp event, one line of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspEvent {
    pub start: f64,
    pub end: f64,
    pub feix: u8,
    pub feix_name: String,
    pub cutkosky: u8,
    pub cutkosky_name: String,
    /// Mean class probability over the event's frames.
    pub confidence: f32,
    pub frames: u32,
}

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("event log {}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("event log {}: {count} events could not be written ({reason})", path.display())]
    Unwritten { path: PathBuf, count: usize, reason: String },
}

/// Where and how the log is written.
#[derive(Debug, Clone)]
pub struct LogConfig {
    pub path: PathBuf,
    pub fsync_each_event: bool,
    /// Rotate when the file would exceed this many bytes (0: never).
    pub rotate_bytes: u64,
    /// Rotated files kept: `events.jsonl.1` (newest) .. `events.jsonl.N`.
    pub keep_files: u32,
}

/// Events kept in memory while the log cannot be written (a full disk, a read-only
/// remount); beyond this the oldest queued event is dropped and counted. An event line is
/// about 200 bytes, so the queue is bounded at about 200 KB.
pub const PENDING_EVENTS: usize = 1024;

/// The longest line `repair_tail` accepts as a whole last line: an event line is about 200
/// bytes, so a longer last line is not one of ours (or was torn into garbage).
pub const MAX_LINE_BYTES: u64 = 64 * 1024;

/// A file operation of the log, as seen by a fault-injection hook.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogOp {
    /// Writing one event line.
    Write,
    /// `fsync` of the log file after a line.
    Sync,
    /// Opening (or reopening after a failure) the log file.
    Open,
}

/// What a fault-injection hook makes an operation do.
#[derive(Debug)]
pub enum Fault {
    /// The operation fails with this error before doing anything.
    Fail(std::io::Error),
    /// A write stores only the first bytes of the line, then fails (a disk filling up).
    Partial(usize, std::io::Error),
}

/// Decides, per operation, whether it fails (tests and the fault benchmark; `None` in use).
pub type FaultHook = Box<dyn FnMut(LogOp) -> Option<Fault> + Send>;

/// What became of an appended event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Appended {
    /// Written (and synced when configured), with every event queued before it.
    Written,
    /// Kept in memory with `queued - 1` others: the log cannot be written at the moment.
    Queued { queued: usize },
}

/// An open event log.
///
/// Writing never stops the program: when a write, sync, rotation or reopen fails, the
/// event stays queued (at most `PENDING_EVENTS`), one error line says so, and the queue is
/// written out in order once the file can be written again (retried at the next event and
/// at `flush`, backing off from 1 to 30 s). The file only ever holds whole lines: bytes of a
/// line that failed half-way are cut back to the last whole line before the retry, so
/// nothing already synced is touched and nothing is written twice.
pub struct EventLog {
    cfg: LogConfig,
    /// `None` after a failure: the next attempt reopens the file.
    file: Option<File>,
    /// Bytes of whole lines in the current file.
    size: u64,
    pending: VecDeque<String>,
    /// Set while writing fails: when it started, the first error, and when to retry.
    failing: Option<(Instant, String)>,
    retry_at: Option<Instant>,
    retry_delay: Duration,
    /// Bytes cut from a torn last line when the log was opened.
    pub repaired_bytes: u64,
    /// Events written to the file.
    pub written: u64,
    /// Queued events dropped because the queue was full.
    pub dropped: u64,
    /// Fault injection (see `FaultHook`).
    pub fault: Option<FaultHook>,
}

impl std::fmt::Debug for EventLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EventLog")
            .field("path", &self.cfg.path)
            .field("size", &self.size)
            .field("pending", &self.pending.len())
            .field("failing", &self.failing)
            .finish_non_exhaustive()
    }
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> LogError + '_ {
    move |source| LogError::Io { path: path.to_path_buf(), source }
}

/// Truncates `file` after its last newline when the last line is torn (not newline-ended),
/// longer than `MAX_LINE_BYTES` or not valid JSON; returns the bytes removed. Only the last
/// line is ever removed: every byte up to the newline before it is kept.
pub fn repair_tail(file: &mut File) -> std::io::Result<u64> {
    let len = file.metadata()?.len();
    if len == 0 {
        return Ok(0);
    }
    // The last line starts after the last newline before the final byte; it is searched
    // for backwards in chunks, and no further than a line may be long.
    let search_from = len.saturating_sub(MAX_LINE_BYTES + 1);
    let mut buf = vec![0u8; (len - search_from) as usize];
    file.seek(SeekFrom::Start(search_from))?;
    file.read_exact(&mut buf)?;
    let ends_with_newline = buf.last() == Some(&b'\n');
    let body = &buf[..buf.len() - 1];
    let last_start = match body.iter().rposition(|&b| b == b'\n') {
        Some(i) => search_from + i as u64 + 1,
        // No newline: the whole file is one line when it fits, else that line is too long
        // and everything from the search window's start on is garbage.
        None if search_from == 0 => 0,
        None => {
            let keep = find_last_newline_before(file, search_from)?;
            file.set_len(keep)?;
            file.sync_all()?;
            return Ok(len - keep);
        }
    };
    let last = &buf[(last_start - search_from) as usize..];
    let whole = ends_with_newline && serde_json::from_slice::<serde_json::Value>(last).is_ok();
    if whole {
        return Ok(0);
    }
    file.set_len(last_start)?;
    file.sync_all()?;
    Ok(len - last_start)
}

/// The length of the prefix of `file` that ends with the last newline before `end` (0 if
/// none), read backwards in 64 KiB chunks.
fn find_last_newline_before(file: &mut File, end: u64) -> std::io::Result<u64> {
    let mut chunk = vec![0u8; 64 * 1024];
    let mut hi = end;
    while hi > 0 {
        let lo = hi.saturating_sub(chunk.len() as u64);
        let part = &mut chunk[..(hi - lo) as usize];
        file.seek(SeekFrom::Start(lo))?;
        file.read_exact(part)?;
        if let Some(i) = part.iter().rposition(|&b| b == b'\n') {
            return Ok(lo + i as u64 + 1);
        }
        hi = lo;
    }
    Ok(0)
}

/// Whether an error is a state of the storage that may pass (the program keeps running and
/// queues events) rather than a configuration that will not (refused at start).
fn transient(e: &std::io::Error) -> bool {
    use std::io::ErrorKind::{Interrupted, ReadOnlyFilesystem, StorageFull, TimedOut, WouldBlock};
    matches!(e.kind(), StorageFull | ReadOnlyFilesystem | Interrupted | TimedOut | WouldBlock)
        || e.raw_os_error() == Some(5) // EIO: a flaky card or a USB disk going away
}

fn sync_folder(path: &Path) {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && let Ok(d) = File::open(dir)
    {
        // Makes a created or renamed file's name durable; a failure here loses no line.
        let _ = d.sync_all();
    }
}

impl EventLog {
    /// Opens (creating the folder and file) and repairs a torn last line.
    ///
    /// A full or read-only file system is not an error here: the log starts queueing and
    /// says so, as it would if the disk filled later. Anything else (no permission, a path
    /// through a file) is refused, naming the path.
    pub fn open(cfg: LogConfig) -> Result<EventLog, LogError> {
        let mut log = EventLog {
            cfg,
            file: None,
            size: 0,
            pending: VecDeque::with_capacity(PENDING_EVENTS),
            failing: None,
            retry_at: None,
            retry_delay: Duration::from_secs(1),
            repaired_bytes: 0,
            written: 0,
            dropped: 0,
            fault: None,
        };
        match log.open_file(true) {
            Ok(()) => Ok(log),
            Err(e) if transient(&e) => {
                log.fail(&e);
                Ok(log)
            }
            Err(e) => Err(io_err(&log.cfg.path)(e)),
        }
    }

    pub fn path(&self) -> &Path {
        &self.cfg.path
    }

    /// Events waiting in memory for the file to be writable.
    pub fn queued(&self) -> usize {
        self.pending.len()
    }

    /// Whether the last attempt to write failed.
    pub fn is_failing(&self) -> bool {
        self.failing.is_some()
    }

    fn inject(&mut self, op: LogOp) -> Option<Fault> {
        self.fault.as_mut().and_then(|f| f(op))
    }

    /// Opens the file and settles `size`: on the first open by repairing a torn tail, on a
    /// reopen by cutting what a failed write left after the last whole line.
    fn open_file(&mut self, first: bool) -> std::io::Result<()> {
        if let Some(Fault::Fail(e) | Fault::Partial(_, e)) = self.inject(LogOp::Open) {
            return Err(e);
        }
        let path = &self.cfg.path;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        let existed = path.exists();
        let mut file = OpenOptions::new().create(true).read(true).append(true).open(path)?;
        if !existed {
            sync_folder(path);
        }
        let len = file.metadata()?.len();
        if first || len < self.size {
            // First open, or the file is not the one we wrote (rotated away, replaced).
            let repaired = repair_tail(&mut file)?;
            if repaired > 0 {
                log::warn!("{}: removed a torn last line ({repaired} bytes)", path.display());
            }
            if first {
                self.repaired_bytes = repaired;
            }
            self.size = len - repaired;
        } else if len > self.size {
            file.set_len(self.size)?;
            file.sync_all()?;
        }
        self.file = Some(file);
        Ok(())
    }

    /// Appends one event as one line (one write call), syncing when configured; when the
    /// file cannot be written the event is queued (see the type's documentation).
    pub fn append(&mut self, event: &GraspEvent) -> Appended {
        // Serialising plain data into a String cannot fail.
        let mut line = serde_json::to_string(event).unwrap_or_default();
        line.push('\n');
        if self.pending.len() >= PENDING_EVENTS {
            self.pending.pop_front();
            self.dropped += 1;
            log::error!(
                "{}: {PENDING_EVENTS} events already queued; the oldest was dropped ({} so far)",
                self.cfg.path.display(),
                self.dropped
            );
        }
        self.pending.push_back(line);
        self.flush_now(false);
        match self.pending.len() {
            0 => Appended::Written,
            queued => Appended::Queued { queued },
        }
    }

    /// Retries writing the queue when it is due (call it now and then, e.g. once a second;
    /// it does nothing when the queue is empty). Returns the events still queued.
    pub fn flush(&mut self) -> usize {
        self.flush_now(false);
        self.pending.len()
    }

    /// A last attempt at the queue, ignoring the retry delay; an error when events remain.
    pub fn close(&mut self) -> Result<(), LogError> {
        self.flush_now(true);
        match (self.pending.len(), &self.failing) {
            (0, _) => Ok(()),
            (count, failing) => Err(LogError::Unwritten {
                path: self.cfg.path.clone(),
                count,
                reason: failing.as_ref().map(|f| f.1.clone()).unwrap_or_default(),
            }),
        }
    }

    fn flush_now(&mut self, force: bool) {
        if self.pending.is_empty() {
            return;
        }
        if !force && self.retry_at.is_some_and(|t| Instant::now() < t) {
            return;
        }
        match self.write_pending() {
            Ok(()) => {
                if let Some((since, _)) = self.failing.take() {
                    log::info!(
                        "{}: writing again after {:.0} s; the queued events are written",
                        self.cfg.path.display(),
                        since.elapsed().as_secs_f64()
                    );
                }
                self.retry_at = None;
                self.retry_delay = Duration::from_secs(1);
            }
            Err(e) => self.fail(&e),
        }
    }

    fn fail(&mut self, e: &std::io::Error) {
        // The next attempt reopens, which also cuts a half-written line.
        self.file = None;
        if self.failing.is_none() {
            log::error!(
                "{}: cannot write ({e}); events are kept in memory (at most {PENDING_EVENTS}) and written when it can",
                self.cfg.path.display()
            );
            self.failing = Some((Instant::now(), e.to_string()));
        } else {
            self.retry_delay = (self.retry_delay * 2).min(Duration::from_secs(30));
        }
        self.retry_at = Some(Instant::now() + self.retry_delay);
    }

    fn write_pending(&mut self) -> std::io::Result<()> {
        if self.file.is_none() {
            self.open_file(false)?;
        }
        while let Some(n) = self.pending.front().map(|l| l.len() as u64) {
            if self.cfg.rotate_bytes > 0 && self.size > 0 && self.size + n > self.cfg.rotate_bytes {
                self.rotate()?;
            }
            self.write_front()?;
            self.size += n;
            self.pending.pop_front();
            self.written += 1;
        }
        Ok(())
    }

    /// Writes (and syncs) the first queued line; a failure leaves it queued.
    fn write_front(&mut self) -> std::io::Result<()> {
        let fault = self.inject(LogOp::Write);
        let sync_fault = if self.cfg.fsync_each_event { self.inject(LogOp::Sync) } else { None };
        let (Some(file), Some(line)) = (self.file.as_mut(), self.pending.front()) else {
            return Err(std::io::Error::other("log file not open"));
        };
        match fault {
            Some(Fault::Fail(e)) => return Err(e),
            Some(Fault::Partial(k, e)) => {
                file.write_all(&line.as_bytes()[..k.min(line.len())])?;
                return Err(e);
            }
            None => file.write_all(line.as_bytes())?,
        }
        if self.cfg.fsync_each_event {
            if let Some(Fault::Fail(e) | Fault::Partial(_, e)) = sync_fault {
                return Err(e);
            }
            file.sync_data()?;
        }
        Ok(())
    }

    /// events.jsonl → events.jsonl.1 → .2 …, dropping the oldest beyond `keep_files`.
    fn rotate(&mut self) -> std::io::Result<()> {
        let base = self.cfg.path.clone();
        if let Some(f) = self.file.as_mut() {
            f.sync_all()?;
        }
        let numbered = |k: u32| PathBuf::from(format!("{}.{k}", base.display()));
        if self.cfg.keep_files == 0 {
            std::fs::remove_file(&base)?;
        } else {
            let oldest = numbered(self.cfg.keep_files);
            if oldest.exists() {
                std::fs::remove_file(&oldest)?;
            }
            for k in (1..self.cfg.keep_files).rev() {
                let from = numbered(k);
                if from.exists() {
                    std::fs::rename(&from, numbered(k + 1))?;
                }
            }
            std::fs::rename(&base, numbered(1))?;
        }
        // From here the base name is free: whatever fails next, the next open starts anew.
        self.file = None;
        self.size = 0;
        sync_folder(&base);
        self.open_file(false)
    }
}

/// Reads every event of a log file (for tests and tools); a line that does not parse is an
/// error naming the line.
pub fn read_events(path: &Path) -> Result<Vec<GraspEvent>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    text.lines()
        .enumerate()
        .map(|(i, l)| serde_json::from_str(l).map_err(|e| format!("{}:{}: {e}", path.display(), i + 1)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(i: u32) -> GraspEvent {
        GraspEvent {
            start: 1000.0 + f64::from(i),
            end: 1000.5 + f64::from(i),
            feix: 1,
            feix_name: "Large Diameter".into(),
            cutkosky: 1,
            cutkosky_name: "x".into(),
            confidence: 0.9,
            frames: 12,
        }
    }

    fn cfg(dir: &Path, rotate: u64) -> LogConfig {
        LogConfig { path: dir.join("events.jsonl"), fsync_each_event: true, rotate_bytes: rotate, keep_files: 2 }
    }

    #[test]
    fn a_torn_last_line_is_cut_and_earlier_events_survive() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut log = EventLog::open(cfg(dir.path(), 0)).unwrap();
            assert_eq!(log.append(&event(0)), Appended::Written);
            assert_eq!(log.append(&event(1)), Appended::Written);
        }
        let path = dir.path().join("events.jsonl");
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"start\": 1002.0, \"end\"").unwrap();
        drop(f);
        let mut log = EventLog::open(cfg(dir.path(), 0)).unwrap();
        assert_eq!(log.repaired_bytes, 23);
        assert_eq!(log.append(&event(2)), Appended::Written);
        let events = read_events(&path).unwrap();
        assert_eq!(events, vec![event(0), event(1), event(2)]);
    }

    #[test]
    fn rotation_keeps_the_newest_files_and_every_line_whole() {
        let dir = tempfile::tempdir().unwrap();
        let one = serde_json::to_string(&event(0)).unwrap().len() as u64 + 1;
        let mut log = EventLog::open(cfg(dir.path(), 2 * one + 5)).unwrap();
        for i in 0..7 {
            assert_eq!(log.append(&event(i)), Appended::Written);
        }
        let base = dir.path().join("events.jsonl");
        assert_eq!(read_events(&base).unwrap(), vec![event(6)]);
        assert_eq!(read_events(&PathBuf::from(format!("{}.1", base.display()))).unwrap(), vec![event(4), event(5)]);
        assert_eq!(read_events(&PathBuf::from(format!("{}.2", base.display()))).unwrap(), vec![event(2), event(3)]);
        assert!(!PathBuf::from(format!("{}.3", base.display())).exists());
    }

    fn no_space() -> std::io::Error {
        std::io::Error::from(std::io::ErrorKind::StorageFull)
    }

    /// A hook that fails every operation while `full` is set, writes of lines half-way.
    fn disk(full: std::sync::Arc<std::sync::atomic::AtomicBool>) -> FaultHook {
        Box::new(move |op| {
            if !full.load(std::sync::atomic::Ordering::SeqCst) {
                return None;
            }
            Some(match op {
                LogOp::Write => Fault::Partial(37, no_space()),
                LogOp::Sync | LogOp::Open => Fault::Fail(no_space()),
            })
        })
    }

    #[test]
    fn a_full_disk_queues_events_and_writes_them_once_in_order_when_space_returns() {
        use std::sync::atomic::{AtomicBool, Ordering};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        let full = std::sync::Arc::new(AtomicBool::new(false));
        let mut log = EventLog::open(cfg(dir.path(), 0)).unwrap();
        log.fault = Some(disk(full.clone()));
        assert_eq!(log.append(&event(0)), Appended::Written);
        let synced = std::fs::read(&path).unwrap();
        full.store(true, Ordering::SeqCst);
        assert_eq!(log.append(&event(1)), Appended::Queued { queued: 1 });
        assert!(log.is_failing());
        // Half a line reached the file; a reader sees it torn, but the synced line is intact.
        assert!(std::fs::read(&path).unwrap().starts_with(&synced));
        // Within the retry delay the next events only queue.
        assert_eq!(log.append(&event(2)), Appended::Queued { queued: 2 });
        assert_eq!(log.flush(), 2);
        full.store(false, Ordering::SeqCst);
        // Still inside the delay: nothing is tried yet, then the forced attempt writes all.
        assert_eq!(log.flush(), 2);
        log.close().unwrap();
        assert!(!log.is_failing());
        assert_eq!(read_events(&path).unwrap(), vec![event(0), event(1), event(2)]);
        assert_eq!((log.written, log.dropped), (3, 0));
    }

    #[test]
    fn the_queue_is_bounded_and_counts_what_it_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = EventLog::open(cfg(dir.path(), 0)).unwrap();
        log.fault = Some(Box::new(|_| Some(Fault::Fail(std::io::Error::from(std::io::ErrorKind::ReadOnlyFilesystem)))));
        for i in 0..(PENDING_EVENTS as u32 + 10) {
            assert!(matches!(log.append(&event(i)), Appended::Queued { .. }));
        }
        assert_eq!(log.queued(), PENDING_EVENTS);
        assert_eq!(log.dropped, 10);
        let err = log.close().unwrap_err().to_string();
        assert!(err.contains("1024 events could not be written"), "{err}");
        assert!(err.contains("read-only"), "{err}");
        // The file is untouched and whole (empty).
        assert_eq!(read_events(log.path()).unwrap(), vec![]);
        // Once writable, the newest PENDING_EVENTS are written in order.
        log.fault = None;
        log.close().unwrap();
        let events = read_events(log.path()).unwrap();
        assert_eq!(events.len(), PENDING_EVENTS);
        assert_eq!(events[0], event(10));
        assert_eq!(events[PENDING_EVENTS - 1], event(PENDING_EVENTS as u32 + 9));
    }

    #[test]
    fn a_log_on_a_read_only_disk_at_start_queues_instead_of_refusing() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = cfg(dir.path(), 0);
        // A path through a regular file is a configuration error: refused at start.
        std::fs::write(dir.path().join("file"), b"x").unwrap();
        c.path = dir.path().join("file/events.jsonl");
        assert!(EventLog::open(c.clone()).is_err());
        // EIO / EROFS / ENOSPC at start are states of the disk: the log starts queueing.
        c.path = dir.path().join("events.jsonl");
        let mut log = EventLog::open(c).unwrap();
        log.fault = Some(Box::new(|_| Some(Fault::Fail(std::io::Error::from_raw_os_error(30)))));
        log.file = None;
        assert_eq!(log.append(&event(0)), Appended::Queued { queued: 1 });
        log.fault = None;
        log.close().unwrap();
        assert_eq!(read_events(log.path()).unwrap(), vec![event(0)]);
    }

    #[test]
    fn a_rotation_that_fails_half_way_loses_no_event_and_leaves_whole_lines() {
        let dir = tempfile::tempdir().unwrap();
        let one = serde_json::to_string(&event(0)).unwrap().len() as u64 + 1;
        let mut log = EventLog::open(cfg(dir.path(), 2 * one + 5)).unwrap();
        for i in 0..2 {
            assert_eq!(log.append(&event(i)), Appended::Written);
        }
        // The third event rotates: the reopen of the fresh file fails once.
        let mut opens = 0;
        log.fault = Some(Box::new(move |op| {
            (op == LogOp::Open && {
                opens += 1;
                opens == 1
            })
            .then(|| Fault::Fail(no_space()))
        }));
        assert_eq!(log.append(&event(2)), Appended::Queued { queued: 1 });
        log.close().unwrap();
        let base = dir.path().join("events.jsonl");
        assert_eq!(read_events(&PathBuf::from(format!("{}.1", base.display()))).unwrap(), vec![event(0), event(1)]);
        assert_eq!(read_events(&base).unwrap(), vec![event(2)]);
    }

    #[test]
    fn repair_cuts_only_the_last_line_and_handles_lines_longer_than_the_search() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        let good = format!("{}\n", serde_json::to_string(&event(0)).unwrap());
        // A whole good log, a torn line, garbage longer than any line, one without newline.
        let cases: Vec<(Vec<u8>, usize)> = vec![
            (good.repeat(3).into_bytes(), 3 * good.len()),
            (format!("{good}{good}{{\"start\": 1").into_bytes(), 2 * good.len()),
            ([good.as_bytes(), &vec![b'x'; 200_000]].concat(), good.len()),
            ([good.as_bytes(), &vec![0u8; 70_000], b"\n"].concat(), good.len()),
            (vec![b'y'; 100], 0),
            (b"{}\n".to_vec(), 3),
        ];
        for (bytes, kept) in cases {
            std::fs::write(&path, &bytes).unwrap();
            let mut f = OpenOptions::new().read(true).write(true).open(&path).unwrap();
            let removed = repair_tail(&mut f).unwrap();
            let after = std::fs::read(&path).unwrap();
            assert_eq!(after.len(), kept, "input of {} bytes", bytes.len());
            assert_eq!(removed as usize, bytes.len() - kept);
            assert_eq!(&after[..], &bytes[..kept]);
        }
    }
}
