//! systemd's watchdog (`WatchdogSec=`): a thread of its own pings `WATCHDOG=1` only while
//! the RT thread's tick count moves, so a hung loop — not only a hung process — is
//! restarted, and nothing the command thread waits for (a statistics write, a slow RT
//! reply) can starve the pings.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crate::service::Shared;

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

/// Starts the watchdog thread if systemd asked for one (`$WATCHDOG_USEC`). It checks three
/// times per interval: with robot pacing the loop ticks at least once per `robot.timeout`
/// (≤ 1 s), so a 2 s `WatchdogSec` never fires on a loop that runs.
pub fn spawn(shared: Arc<Shared>) -> Option<std::thread::JoinHandle<()>> {
    let interval = reblend_sys::watchdog_interval()?;
    let every = interval / 3;
    let t = std::thread::Builder::new().name("reblendd-watchdog".into()).spawn(move || {
        let mut evidence = Evidence::default();
        while !shared.shutdown.load(Ordering::Relaxed) {
            if evidence.moved(shared.heartbeat.load(Ordering::Relaxed)) {
                reblend_sys::sd_notify("WATCHDOG=1");
            }
            std::thread::sleep(every.min(Duration::from_millis(500)));
        }
    });
    match t {
        Ok(t) => Some(t),
        Err(e) => {
            eprintln!("reblendd: could not start the watchdog thread: {e}");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Evidence;

    #[test]
    fn pings_only_while_the_tick_count_moves() {
        let mut e = Evidence::default();
        let pings: Vec<bool> = [0, 5, 5, 5, 9, 9, 10].iter().map(|&h| e.moved(h)).collect();
        assert_eq!(pings, [false, true, false, false, true, false, true]);
    }
}
