//! Output: what leaves the device. The grasp event log (append-only, synced, repaired on
//! start) and systemd's readiness and watchdog notifications.

pub mod events;
pub mod service;
