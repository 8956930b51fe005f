//! systemd integration without a library: `READY=1` once the models are loaded and the camera
//! streams, and `WATCHDOG=1` from the frame loop at half the unit's `WatchdogSec`, so that a
//! hung camera or model gets the service restarted. Outside systemd every call is a no-op.

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

pub struct Notifier {
    socket: Option<UnixDatagram>,
    interval: Option<Duration>,
    last: Option<Instant>,
}

impl std::fmt::Debug for Notifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Notifier").field("active", &self.socket.is_some()).field("interval", &self.interval).finish()
    }
}

impl Notifier {
    /// From `$NOTIFY_SOCKET` and `$WATCHDOG_USEC` (set by systemd for `Type=notify` units).
    pub fn from_env() -> Self {
        let socket = std::env::var("NOTIFY_SOCKET").ok().and_then(|path| connect(&path));
        let interval = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .filter(|us| *us > 0)
            .map(|us| Duration::from_micros(us / 2));
        Notifier { socket, interval, last: None }
    }

    /// A notifier that sends nothing.
    pub fn disabled() -> Self {
        Notifier { socket: None, interval: None, last: None }
    }

    pub fn is_active(&self) -> bool {
        self.socket.is_some()
    }

    fn send(&self, msg: &[u8]) {
        if let Some(s) = &self.socket
            && let Err(e) = s.send(msg)
        {
            log::warn!("sd_notify: {e}");
        }
    }

    pub fn ready(&mut self) {
        self.send(b"READY=1");
    }

    /// Pets the watchdog when half its period has passed; cheap enough to call per frame.
    pub fn tick(&mut self) {
        let Some(interval) = self.interval else { return };
        if self.last.is_none_or(|t| t.elapsed() >= interval) {
            self.last = Some(Instant::now());
            self.send(b"WATCHDOG=1");
        }
    }

    pub fn stopping(&mut self) {
        self.send(b"STOPPING=1");
    }
}

fn connect(path: &str) -> Option<UnixDatagram> {
    let socket = UnixDatagram::unbound().ok()?;
    let connected = if let Some(name) = path.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt;
        std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).and_then(|a| socket.connect_addr(&a))
    } else {
        socket.connect(path)
    };
    match connected {
        Ok(()) => Some(socket),
        Err(e) => {
            log::warn!("NOTIFY_SOCKET {path}: {e}");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ready_and_watchdog_reach_the_socket_at_the_asked_rate() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let server = UnixDatagram::bind(&path).unwrap();
        server.set_nonblocking(true).unwrap();
        let mut n =
            Notifier { socket: connect(path.to_str().unwrap()), interval: Some(Duration::from_millis(50)), last: None };
        assert!(n.is_active());
        n.ready();
        for _ in 0..10 {
            n.tick(); // only the first of these falls due
        }
        std::thread::sleep(Duration::from_millis(60));
        n.tick();
        let mut got = Vec::new();
        let mut buf = [0u8; 64];
        while let Ok(len) = server.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..len]).to_string());
        }
        assert_eq!(got, ["READY=1", "WATCHDOG=1", "WATCHDOG=1"]);
    }

    #[test]
    fn without_systemd_nothing_is_sent() {
        let mut n = Notifier::disabled();
        n.ready();
        n.tick();
        assert!(!n.is_active());
    }
}
