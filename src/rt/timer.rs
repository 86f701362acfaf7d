//! Absolute-deadline pacing on CLOCK_MONOTONIC and real-time thread setup.

use std::time::Duration;

/// Parses `"1s"`, `"500ms"`, `"250us"`, `"2.5s"`.
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let split = s.find(|c: char| c.is_ascii_alphabetic()).ok_or_else(|| format!("{s:?} has no unit (s, ms, us)"))?;
    let (num, unit) = s.split_at(split);
    let v: f64 = num.trim().parse().map_err(|_| format!("{s:?}: `{num}` is not a number"))?;
    let scale = match unit {
        "s" => 1.0,
        "ms" => 1e-3,
        "us" | "µs" => 1e-6,
        _ => return Err(format!("{s:?}: unknown unit `{unit}` (s, ms, us)")),
    };
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("{s:?} must be a non-negative finite duration"));
    }
    // Found by the config proptest: "99999999999999999999ms" is finite but beyond Duration.
    Duration::try_from_secs_f64(v * scale).map_err(|_| format!("{s:?} is too long a duration"))
}

/// CLOCK_MONOTONIC now \[ns\].
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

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
        let ts = libc::timespec {
            tv_sec: (deadline / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline % 1_000_000_000) as libc::c_long,
        };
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

/// What the RT thread asked for and what it got, to be said loudly at start.
#[derive(Debug, Clone, Default)]
pub struct RtSetup {
    /// One line per request: what was asked, and the result.
    pub report: Vec<String>,
    /// True if any request failed.
    pub failed: bool,
}

impl RtSetup {
    fn note(&mut self, ok: bool, what: String) {
        self.failed |= !ok;
        self.report.push(format!("{} {what}", if ok { "ok:    " } else { "FAILED:" }));
    }

    /// Applies the requested settings to the calling thread: timer slack 1 ns always;
    /// `mlockall`, SCHED_FIFO at `priority` and CPU affinity when asked.
    pub fn apply(fifo_priority: Option<i32>, lock_memory: bool, cpu: Option<usize>) -> Self {
        let mut s = Self::default();
        // SAFETY: prctl/mlockall/sched_* on the calling thread with valid arguments.
        unsafe {
            let ok = libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) == 0;
            s.note(ok, "timer slack 1 ns (PR_SET_TIMERSLACK)".into());
            if lock_memory {
                let ok = libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) == 0;
                s.note(ok, format!("mlockall(MCL_CURRENT | MCL_FUTURE){}", errno_suffix(ok)));
            }
            if let Some(prio) = fifo_priority {
                let param = libc::sched_param { sched_priority: prio };
                let ok = libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0;
                s.note(ok, format!("SCHED_FIFO priority {prio}{}", errno_suffix(ok)));
            }
        }
        if let Some(c) = cpu {
            let ok = pin_to_cpu(c);
            s.note(ok, format!("CPU affinity {c}{}", errno_suffix(ok)));
        }
        s
    }
}

/// Pins the calling thread to CPU `cpu`; false (errno set) if the kernel refused.
pub fn pin_to_cpu(cpu: usize) -> bool {
    // SAFETY: a zeroed cpu_set_t is the empty set; sched_setaffinity on the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// The `realtime.cpu` setting of reblendd and lwr-sim: -1 for any CPU, else a CPU number.
pub fn cpu_setting(raw: i64) -> Result<Option<usize>, String> {
    match raw {
        -1 => Ok(None),
        c if c >= 0 && (c as usize) < 1024 => Ok(Some(c as usize)),
        c => Err(format!("realtime.cpu = {c}: must be -1 (any) or a CPU number")),
    }
}

fn errno_suffix(ok: bool) -> String {
    if ok { String::new() } else { format!(" ({})", std::io::Error::last_os_error()) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_beyond_range_are_an_error_not_a_panic() {
        assert!(parse_duration("99999999999999999999s").unwrap_err().contains("too long"));
        assert!(parse_duration("1e400s").is_err());
        assert_eq!(parse_duration("2.5ms"), Ok(Duration::from_micros(2500)));
    }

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
