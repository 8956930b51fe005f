//! The grasp event log: JSON Lines, append-only, synced at each event (configurable),
//! rotated by size, and repaired on open when power was lost in the middle of a line.
//!
//! Times are seconds since the Unix epoch, taken as the monotonic clock plus the wall-clock
//! epoch read once at start (so an NTP step while running cannot reorder events).

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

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

/// An open event log.
#[derive(Debug)]
pub struct EventLog {
    cfg: LogConfig,
    file: File,
    size: u64,
    line: String,
    /// Bytes cut from a torn last line when the log was opened.
    pub repaired_bytes: u64,
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> LogError + '_ {
    move |source| LogError::Io { path: path.to_path_buf(), source }
}

/// Truncates `file` after its last newline when the last line is torn (not newline-ended)
/// or not valid JSON; returns the bytes removed. Earlier lines are never touched.
pub fn repair_tail(file: &mut File) -> std::io::Result<u64> {
    let len = file.metadata()?.len();
    if len == 0 {
        return Ok(0);
    }
    // Read backwards far enough to find the last two newlines.
    let window = len.min(64 * 1024);
    file.seek(SeekFrom::Start(len - window))?;
    let mut buf = vec![0u8; window as usize];
    file.read_exact(&mut buf)?;
    let ends_with_newline = buf.last() == Some(&b'\n');
    let body = if ends_with_newline { &buf[..buf.len() - 1] } else { &buf[..] };
    let last_start = body.iter().rposition(|&b| b == b'\n').map(|i| i + 1).unwrap_or(0);
    let last = &body[last_start..];
    let valid = ends_with_newline && serde_json::from_slice::<serde_json::Value>(last).is_ok();
    if valid {
        return Ok(0);
    }
    let keep = len - window + last_start as u64;
    if keep == 0 && window < len {
        // A torn line longer than the window: keep everything before the window's start.
        return Ok(0);
    }
    file.set_len(keep)?;
    file.sync_all()?;
    Ok(len - keep)
}

impl EventLog {
    /// Opens (creating the folder and file) and repairs a torn last line.
    pub fn open(cfg: LogConfig) -> Result<EventLog, LogError> {
        if let Some(dir) = cfg.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        }
        let mut file =
            OpenOptions::new().create(true).read(true).append(true).open(&cfg.path).map_err(io_err(&cfg.path))?;
        let repaired_bytes = repair_tail(&mut file).map_err(io_err(&cfg.path))?;
        if repaired_bytes > 0 {
            log::warn!("{}: removed a torn last line ({repaired_bytes} bytes)", cfg.path.display());
        }
        let size = file.metadata().map_err(io_err(&cfg.path))?.len();
        Ok(EventLog { cfg, file, size, line: String::with_capacity(512), repaired_bytes })
    }

    pub fn path(&self) -> &Path {
        &self.cfg.path
    }

    /// Appends one event as one line (one write call), syncing when configured.
    pub fn append(&mut self, event: &GraspEvent) -> Result<(), LogError> {
        self.line.clear();
        // Serialising into a String cannot fail for this type.
        if let Ok(s) = serde_json::to_string(event) {
            self.line.push_str(&s);
        }
        self.line.push('\n');
        let n = self.line.len() as u64;
        if self.cfg.rotate_bytes > 0 && self.size > 0 && self.size + n > self.cfg.rotate_bytes {
            self.rotate()?;
        }
        let path = self.cfg.path.clone();
        self.file.write_all(self.line.as_bytes()).map_err(io_err(&path))?;
        if self.cfg.fsync_each_event {
            self.file.sync_data().map_err(io_err(&path))?;
        }
        self.size += n;
        Ok(())
    }

    /// events.jsonl → events.jsonl.1 → .2 …, dropping the oldest beyond `keep_files`.
    fn rotate(&mut self) -> Result<(), LogError> {
        let base = self.cfg.path.clone();
        self.file.sync_all().map_err(io_err(&base))?;
        let numbered = |k: u32| PathBuf::from(format!("{}.{k}", base.display()));
        if self.cfg.keep_files == 0 {
            std::fs::remove_file(&base).map_err(io_err(&base))?;
        } else {
            let oldest = numbered(self.cfg.keep_files);
            if oldest.exists() {
                std::fs::remove_file(&oldest).map_err(io_err(&oldest))?;
            }
            for k in (1..self.cfg.keep_files).rev() {
                let from = numbered(k);
                if from.exists() {
                    std::fs::rename(&from, numbered(k + 1)).map_err(io_err(&from))?;
                }
            }
            std::fs::rename(&base, numbered(1)).map_err(io_err(&base))?;
        }
        self.file = OpenOptions::new().create(true).read(true).append(true).open(&base).map_err(io_err(&base))?;
        if let Some(dir) = base.parent().filter(|d| !d.as_os_str().is_empty())
            && let Ok(d) = File::open(dir)
        {
            // Make the renames durable too.
            let _ = d.sync_all();
        }
        self.size = 0;
        Ok(())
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
            log.append(&event(0)).unwrap();
            log.append(&event(1)).unwrap();
        }
        let path = dir.path().join("events.jsonl");
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"start\": 1002.0, \"end\"").unwrap();
        drop(f);
        let mut log = EventLog::open(cfg(dir.path(), 0)).unwrap();
        assert_eq!(log.repaired_bytes, 23);
        log.append(&event(2)).unwrap();
        let events = read_events(&path).unwrap();
        assert_eq!(events, vec![event(0), event(1), event(2)]);
    }

    #[test]
    fn rotation_keeps_the_newest_files_and_every_line_whole() {
        let dir = tempfile::tempdir().unwrap();
        let one = serde_json::to_string(&event(0)).unwrap().len() as u64 + 1;
        let mut log = EventLog::open(cfg(dir.path(), 2 * one + 5)).unwrap();
        for i in 0..7 {
            log.append(&event(i)).unwrap();
        }
        let base = dir.path().join("events.jsonl");
        assert_eq!(read_events(&base).unwrap(), vec![event(6)]);
        assert_eq!(read_events(&PathBuf::from(format!("{}.1", base.display()))).unwrap(), vec![event(4), event(5)]);
        assert_eq!(read_events(&PathBuf::from(format!("{}.2", base.display()))).unwrap(), vec![event(2), event(3)]);
        assert!(!PathBuf::from(format!("{}.3", base.display())).exists());
    }
}
