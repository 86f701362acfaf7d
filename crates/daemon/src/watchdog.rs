//! systemd's notifications after `READY=1`, on a thread of its own (so nothing the command
//! thread waits for — a statistics write, a slow RT reply, the answers after a shutdown —
//! can delay them):
//! - `WATCHDOG=1` (`WatchdogSec=`): while running, only while the RT thread's tick count
//!   moves, so a hung loop — not only a hung process — is restarted;
//! - `STOPPING=1` as soon as a shutdown begins (SIGINT, SIGTERM or the `shutdown` command),
//!   with `EXTEND_TIMEOUT_USEC` for the longest clean shutdown ([`SHUTDOWN_BUDGET`]);
//! - during the shutdown, `WATCHDOG=1` on time until the process is about to exit (while the
//!   RT loop brakes and holds, the robot is released and the threads join: the tick count
//!   stops when the loop ends), within [`SHUTDOWN_BUDGET`]; a shutdown that takes longer
//!   gets no more pings, and systemd's stop timeout ends it.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::service::Shared;

/// The longest a clean shutdown takes: braking to a hold (2 s at most), releasing the
/// robot (20 cycles, or two robot timeouts of a silent one: 2 s at most), the command
/// thread's answers after a shutdown (1.2 s), the statistics and a recording in progress
/// written, with margin. Sent as `EXTEND_TIMEOUT_USEC` with `STOPPING=1`, which extends a
/// shorter `TimeoutStopSec=` to it (and leaves a longer one, the unit's 30 s, as it is).
pub const SHUTDOWN_BUDGET: Duration = Duration::from_secs(15);

/// How often the thread looks at the shutdown flag: `STOPPING=1` leaves within this.
const POLL: Duration = Duration::from_millis(10);

/// Whether to ping: the tick count moved since the last ping.
#[derive(Debug, Default)]
struct Evidence {
    last: u64,
}

impl Evidence {
    fn moved(&mut self, heartbeat: u64) -> bool {
        let moved = heartbeat > self.last;
        self.last = self.last.max(heartbeat);
        moved
    }
}

/// What the thread sends at one look: the state it has seen and what it decides.
#[derive(Debug)]
struct Schedule {
    every: Option<Duration>,
    evidence: Evidence,
    next_ping: Instant,
    stopping_since: Option<Instant>,
}

impl Schedule {
    fn new(interval: Option<Duration>, now: Instant) -> Self {
        // Four looks per interval (at most every 500 ms): a ping is never more than a quarter
        // interval late, so even a loaded host keeps the gap well under half the interval.
        let every = interval.map(|i| (i / 4).clamp(POLL, Duration::from_millis(500)));
        Self { every, evidence: Evidence::default(), next_ping: now, stopping_since: None }
    }

    /// The notifications due at `now`, given the shutdown flag and the tick count.
    fn step(&mut self, now: Instant, shutdown: bool, heartbeat: u64) -> Vec<String> {
        let mut out = Vec::new();
        if shutdown && self.stopping_since.is_none() {
            self.stopping_since = Some(now);
            out.push(format!(
                "STOPPING=1\nSTATUS=shutting down: stopping, holding, releasing the robot\nEXTEND_TIMEOUT_USEC={}",
                SHUTDOWN_BUDGET.as_micros()
            ));
        }
        let Some(every) = self.every else { return out };
        if now < self.next_ping {
            return out;
        }
        self.next_ping = now + every;
        let moved = self.evidence.moved(heartbeat);
        let in_budget = self.stopping_since.is_some_and(|t| now.duration_since(t) < SHUTDOWN_BUDGET);
        if moved || in_budget {
            out.push("WATCHDOG=1".into());
        }
        out
    }
}

/// The notifier thread; [`Notifier::finish`] ends it just before the process exits.
pub struct Notifier {
    exiting: Arc<AtomicBool>,
    thread: JoinHandle<()>,
}

impl Notifier {
    /// Stops the notifications (the process is about to exit) and joins the thread.
    pub fn finish(self) {
        self.exiting.store(true, Ordering::SeqCst);
        let _ = self.thread.join();
    }
}

/// Starts the notifier thread if systemd listens (`$NOTIFY_SOCKET`); it pings the watchdog
/// if systemd asked for one (`$WATCHDOG_USEC`). With robot pacing the loop ticks at least
/// once per `robot.timeout` (≤ 1 s), so a 2 s `WatchdogSec` never fires on a loop that runs.
pub fn spawn(shared: Arc<Shared>) -> Option<Notifier> {
    std::env::var_os("NOTIFY_SOCKET")?;
    let interval = reblend_sys::watchdog_interval();
    let exiting = Arc::new(AtomicBool::new(false));
    let stop = exiting.clone();
    let t = std::thread::Builder::new().name("reblendd-watchdog".into()).spawn(move || {
        let mut schedule = Schedule::new(interval, Instant::now());
        // STOPPING=1 that did not fit a full queue: tried again at each look, for a second.
        let mut stopping: Option<(String, u32)> = None;
        while !stop.load(Ordering::SeqCst) {
            let due = schedule.step(
                Instant::now(),
                shared.shutdown.load(Ordering::SeqCst),
                shared.heartbeat.load(Ordering::Relaxed),
            );
            if let Some((message, tries)) = stopping.take()
                && !reblend_sys::sd_notify(&message)
                && tries < 100
            {
                stopping = Some((message, tries + 1));
            }
            for message in due {
                if !reblend_sys::sd_notify(&message) && message.starts_with("STOPPING=1") {
                    stopping = Some((message, 1));
                }
            }
            std::thread::sleep(POLL);
        }
    });
    match t {
        Ok(thread) => Some(Notifier { exiting, thread }),
        Err(e) => {
            eprintln!("reblendd: could not start the watchdog thread: {e}");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Evidence, SHUTDOWN_BUDGET, Schedule};
    use std::time::{Duration, Instant};

    /// A reader that has stopped reading (a full queue) does not hold the notifier up.
    #[test]
    fn a_full_notify_socket_does_not_block() {
        let dir = std::env::temp_dir().join(format!("reblendd-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("n.sock");
        let _ = std::fs::remove_file(&path);
        let _reader = std::os::unix::net::UnixDatagram::bind(&path).unwrap();
        // SAFETY: no other thread of this test binary reads or writes NOTIFY_SOCKET.
        unsafe { std::env::set_var("NOTIFY_SOCKET", &path) };
        let t0 = Instant::now();
        let sent = (0..2000).filter(|_| reblend_sys::sd_notify("WATCHDOG=1")).count();
        unsafe { std::env::remove_var("NOTIFY_SOCKET") };
        assert!(sent > 0 && sent < 2000, "{sent} sent: the queue never filled");
        assert!(t0.elapsed() < Duration::from_secs(2), "blocked for {:?}", t0.elapsed());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn pings_only_while_the_tick_count_moves() {
        let mut e = Evidence::default();
        let pings: Vec<bool> = [0, 5, 5, 5, 9, 9, 10].iter().map(|&h| e.moved(h)).collect();
        assert_eq!(pings, [false, true, false, false, true, false, true]);
    }

    /// STOPPING=1 goes at the first look after the shutdown began, once; the pings go on
    /// through the shutdown without ticks, every quarter interval, until the budget ends.
    #[test]
    fn a_shutdown_says_stopping_at_once_and_keeps_pinging_within_its_budget() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut s = Schedule::new(Some(Duration::from_millis(300)), t0);
        assert_eq!(s.step(ms(0), false, 1), ["WATCHDOG=1"]);
        assert!(s.step(ms(10), false, 2).is_empty(), "not due yet");
        assert_eq!(s.step(ms(75), false, 3), ["WATCHDOG=1"]);
        assert!(s.step(ms(150), false, 3).is_empty(), "no tick, no ping while running");
        let m = s.step(ms(160), true, 3);
        assert!(m.len() == 1 && m[0].starts_with("STOPPING=1\n") && m[0].contains("EXTEND_TIMEOUT_USEC=15000000"));
        // The loop has ended (the tick count stands): pings on time all the same.
        let mut last = ms(150);
        let mut t = 170;
        while t < 10_000 {
            let m = s.step(ms(t), true, 3);
            assert!(!m.iter().any(|m| m.starts_with("STOPPING")), "STOPPING=1 once");
            if m.iter().any(|m| m == "WATCHDOG=1") {
                assert!(ms(t) - last <= Duration::from_millis(85), "gap {:?}", ms(t) - last);
                last = ms(t);
            }
            t += 10;
        }
        let after = ms(160) + SHUTDOWN_BUDGET + Duration::from_secs(1);
        assert!(s.step(after, true, 3).is_empty(), "a shutdown past its budget gets no pings");
        // Without a watchdog, STOPPING=1 only.
        let mut s = Schedule::new(None, t0);
        assert!(s.step(ms(0), false, 1).is_empty());
        assert_eq!(s.step(ms(10), true, 1).len(), 1);
    }
}
