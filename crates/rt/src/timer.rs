//! Absolute-deadline pacing on CLOCK_MONOTONIC.

use reblend_sys::monotonic_ns;

/// One wake-up of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// The deadline this wake-up served \[ns, CLOCK_MONOTONIC\].
    pub deadline_ns: u64,
    /// When the thread actually woke \[ns\].
    pub woke_ns: u64,
    /// Periods skipped because the previous tick ran late (0 normally).
    pub missed: u64,
}

impl Wake {
    /// Actual − scheduled \[ns\].
    pub fn latency_ns(&self) -> i64 {
        self.woke_ns as i64 - self.deadline_ns as i64
    }
}

/// Fixed-rate pacing with absolute deadlines (`clock_nanosleep(TIMER_ABSTIME)`): the period
/// never drifts by the work's length, and a late tick skips to the next deadline and
/// counts what it missed; it never bursts.
#[derive(Debug, Clone)]
pub struct DeadlineTimer {
    period_ns: u64,
    next_ns: u64,
}

impl DeadlineTimer {
    /// First deadline one period from now.
    pub fn new(period_ns: u64) -> Self {
        let period_ns = period_ns.max(1);
        Self { period_ns, next_ns: monotonic_ns() + period_ns }
    }

    /// The period \[ns\].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Sleeps until the next deadline and returns the wake-up. If that deadline has already
    /// passed by a whole period or more, the missed deadlines are skipped (counted in
    /// `missed`) and the latest passed one is served at once.
    pub fn wait(&mut self) -> Wake {
        let now = monotonic_ns();
        let mut missed = 0;
        if now >= self.next_ns + self.period_ns {
            missed = (now - self.next_ns) / self.period_ns;
            self.next_ns += missed * self.period_ns;
        }
        let deadline = self.next_ns;
        let ts = reblend_sys::timespec(deadline);
        loop {
            // SAFETY: plain syscall with a valid timespec; EINTR restarts it.
            let rc =
                unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
            if rc != libc::EINTR {
                break;
            }
        }
        let woke = monotonic_ns();
        self.next_ns = deadline + self.period_ns;
        Wake { deadline_ns: deadline, woke_ns: woke, missed }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Invariants that hold however the test thread is scheduled (CI runs tests in
    /// parallel on 2 cores, so any wait may be late).
    #[test]
    fn deadlines_are_absolute_and_late_ticks_skip() {
        const P: u64 = 2_000_000;
        let mut t = DeadlineTimer::new(P);
        let mut prev: Option<Wake> = None;
        for k in 0..20 {
            if k == 10 {
                std::thread::sleep(std::time::Duration::from_millis(9));
            }
            let called = monotonic_ns();
            let w = t.wait();
            assert!(w.woke_ns >= w.deadline_ns, "woke early");
            // Never bursts: the deadline served is at most one period older than the call.
            assert!(w.deadline_ns + P > called, "served a deadline {} ns stale", called - w.deadline_ns);
            if let Some(p) = prev {
                // On the grid, exactly (missed + 1) periods after the previous one: no drift.
                assert_eq!(w.deadline_ns - p.deadline_ns, (w.missed + 1) * P);
            }
            if k == 10 {
                assert!(w.missed >= 3, "a 9 ms stall at 2 ms skips at least 3 periods, got {}", w.missed);
            }
            prev = Some(w);
        }
    }
}
