//! The floor: OS primitives every process and thread may use — the monotonic clock,
//! `ppoll` waits, an eventfd, CPU pinning, real-time thread setup (SCHED_FIFO, `mlockall`,
//! timer slack) and systemd's notification protocol. It imports nothing of ours.
//!
//! Each call here is a plain syscall wrapper that allocates nothing, except
//! [`RtSetup::apply`], which is setup code and reports in strings.
#![deny(missing_docs)]

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};

/// CLOCK_MONOTONIC now \[ns\].
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// `ns` nanoseconds as a `timespec` (a duration, or a CLOCK_MONOTONIC time).
#[inline]
pub fn timespec(ns: u64) -> libc::timespec {
    libc::timespec { tv_sec: (ns / 1_000_000_000) as libc::time_t, tv_nsec: (ns % 1_000_000_000) as libc::c_long }
}

/// Waits until `fd` is readable or `timeout_ns` passes; true if readable.
pub fn wait_readable(fd: RawFd, timeout_ns: u64) -> bool {
    poll_readable([fd], timeout_ns)[0] != 0
}

/// Waits until one of `fds` is readable or `timeout_ns` passes (a negative fd is skipped);
/// returns each one's `revents` (0: nothing; `POLLIN`, or an error such as `POLLNVAL`).
/// Nanosecond timeouts: `SO_RCVTIMEO` would round up to the kernel tick.
pub fn poll_readable<const N: usize>(fds: [RawFd; N], timeout_ns: u64) -> [libc::c_short; N] {
    let mut pfds = fds.map(|fd| libc::pollfd { fd, events: libc::POLLIN, revents: 0 });
    let ts = timespec(timeout_ns);
    // SAFETY: N valid pollfds (ppoll skips a negative fd), a valid timespec, no signal mask.
    let n = unsafe { libc::ppoll(pfds.as_mut_ptr(), N as libc::nfds_t, &ts, std::ptr::null()) };
    pfds.map(|p| if n > 0 { p.revents } else { 0 })
}

/// A non-blocking Linux eventfd: a wake-up signal between two threads without a lock.
/// Signalling is one `write` syscall and allocates nothing, so the RT thread may do it.
#[derive(Debug)]
pub struct EventFd(OwnedFd);

impl EventFd {
    /// A new eventfd (non-blocking, close-on-exec).
    pub fn new() -> std::io::Result<Self> {
        // SAFETY: plain syscall; the result is checked before use.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: `fd` is a fresh descriptor we own.
        Ok(Self(unsafe { OwnedFd::from_raw_fd(fd) }))
    }

    /// Wakes the waiter.
    pub fn signal(&self) {
        let one: u64 = 1;
        // SAFETY: writes 8 bytes from a valid u64 to our descriptor. A full counter
        // (2^64 − 2 signals) cannot happen; the result needs no handling.
        let _ = unsafe { libc::write(self.0.as_raw_fd(), (&one as *const u64).cast(), 8) };
    }

    /// Clears pending signals.
    pub fn clear(&self) {
        self.take();
    }

    /// Clears pending signals and returns how many there were (0: none).
    pub fn take(&self) -> u64 {
        let mut v: u64 = 0;
        // SAFETY: reads 8 bytes into a valid u64; EAGAIN (nothing pending) leaves it 0.
        let n = unsafe { libc::read(self.0.as_raw_fd(), (&mut v as *mut u64).cast(), 8) };
        if n == 8 { v } else { 0 }
    }

    /// Sleeps until signalled or `timeout_ns` passes, then clears; true if signalled.
    pub fn wait(&self, timeout_ns: u64) -> bool {
        let signalled = wait_readable(self.raw(), timeout_ns);
        if signalled {
            self.clear();
        }
        signalled
    }

    /// The descriptor, for `ppoll`.
    pub fn raw(&self) -> RawFd {
        self.0.as_raw_fd()
    }
}

/// What a thread asked for and what it got, to be said loudly at start.
#[derive(Debug, Clone, Default)]
pub struct RtSetup {
    /// One line per request: what was asked, and the result.
    pub report: Vec<String>,
    /// True if any request failed.
    pub failed: bool,
}

impl RtSetup {
    /// Whether the calling thread runs SCHED_FIFO.
    pub fn is_fifo() -> bool {
        // SAFETY: sched_getscheduler on the calling thread.
        unsafe { libc::sched_getscheduler(0) == libc::SCHED_FIFO }
    }

    /// Holds 0 µs if the calling thread runs SCHED_FIFO, as cyclictest holds it; unlike
    /// [`hold_cpu_latency`](Self::hold_cpu_latency) a refusal is reported, not failed: it
    /// was not asked for by name.
    pub fn hold_cpu_latency_with_fifo(&mut self) -> Option<CpuLatencyHold> {
        if !Self::is_fifo() {
            self.skip("CPU wake-up latency (\"auto\": the loop is not SCHED_FIFO)".into());
            return None;
        }
        match CpuLatencyHold::hold(0) {
            Ok(h) => {
                self.note(
                    true,
                    format!("CPU wake-up latency held at 0 µs (\"auto\" with SCHED_FIFO; {})", CpuLatencyHold::PATH),
                );
                Some(h)
            }
            Err(e) => {
                self.skip(format!(
                    "CPU wake-up latency (\"auto\"): {e}; realtime.cpu_dma_latency_us = -1 asks for none"
                ));
                None
            }
        }
    }

    /// A setting not applied that was not asked for by name: said, not failed.
    fn skip(&mut self, what: String) {
        self.report.push(format!("skip:   {what}"));
    }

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

    /// Holds a CPU wake-up latency of at most `us` µs ([`CpuLatencyHold`]), noted as the
    /// other requests are; the hold lasts as long as the returned value.
    pub fn hold_cpu_latency(&mut self, us: u32) -> Option<CpuLatencyHold> {
        match CpuLatencyHold::hold(us) {
            Ok(h) => {
                self.note(true, format!("CPU wake-up latency held at {us} µs ({})", CpuLatencyHold::PATH));
                Some(h)
            }
            Err(e) => {
                self.note(false, format!("CPU wake-up latency {us} µs: {e}"));
                None
            }
        }
    }
}

/// A CPU wake-up latency request held on `/dev/cpu_dma_latency` (the kernel's PM QoS
/// interface, as cyclictest holds it): while the file stays open, the cpuidle governor
/// picks no idle state whose exit latency exceeds the request, on every CPU. Dropping it
/// withdraws the request.
pub struct CpuLatencyHold {
    _file: std::fs::File,
    /// The latency held \[µs\].
    pub us: u32,
}

impl CpuLatencyHold {
    /// The device file.
    pub const PATH: &'static str = "/dev/cpu_dma_latency";

    /// Holds a wake-up latency of at most `us` µs (0: no idle state but polling).
    pub fn hold(us: u32) -> Result<Self, String> {
        use std::io::Write;
        let mut file =
            std::fs::OpenOptions::new().write(true).open(Self::PATH).map_err(|e| format!("{}: {e}", Self::PATH))?;
        let value = i32::try_from(us).map_err(|_| format!("{us} µs is beyond what {} takes", Self::PATH))?;
        file.write_all(&value.to_ne_bytes()).map_err(|e| format!("writing {}: {e}", Self::PATH))?;
        Ok(Self { _file: file, us })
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

/// Makes the calling thread SCHED_IDLE (runs only when no other thread wants the CPU);
/// false (errno set) if the kernel refused.
pub fn set_sched_idle() -> bool {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sched_setscheduler on the calling thread with a valid parameter.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) == 0 }
}

/// Tells systemd something (sd_notify(3): `READY=1`, `WATCHDOG=1`, `STOPPING=1`, `STATUS=…`),
/// without libsystemd: one datagram to `$NOTIFY_SOCKET` (a path, or `@name` for the
/// abstract namespace), without blocking. False when not run by systemd (no socket), or
/// the send failed or would have waited.
pub fn sd_notify(state: &str) -> bool {
    use std::os::linux::net::SocketAddrExt as _;
    use std::os::unix::net::{SocketAddr, UnixDatagram};
    let Some(socket) = std::env::var_os("NOTIFY_SOCKET") else { return false };
    let bytes = std::os::unix::ffi::OsStrExt::as_bytes(socket.as_os_str());
    let addr = match bytes.split_first() {
        Some((b'@', name)) => SocketAddr::from_abstract_name(name),
        Some(_) => SocketAddr::from_pathname(std::path::Path::new(&socket)),
        None => return false,
    };
    let Ok(addr) = addr else { return false };
    // Never waits: a notify socket whose reader is behind (its queue holds
    // `net.unix.max_dgram_qlen` datagrams, 10 by default) would otherwise block the caller
    // (the watchdog's thread, and the exit that joins it). A notification that does not
    // fit is dropped, as systemd would have read it late anyway.
    UnixDatagram::unbound()
        .and_then(|s| {
            s.set_nonblocking(true)?;
            s.send_to_addr(state.as_bytes(), &addr)
        })
        .is_ok()
}

/// The watchdog interval systemd asks this process for (`$WATCHDOG_USEC`, when
/// `$WATCHDOG_PID` is unset or this process): ping at least this often.
pub fn watchdog_interval() -> Option<std::time::Duration> {
    if let Some(pid) = std::env::var_os("WATCHDOG_PID")
        && pid.to_str().and_then(|p| p.parse::<u32>().ok()) != Some(std::process::id())
    {
        return None;
    }
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    (usec > 0).then(|| std::time::Duration::from_micros(usec))
}

fn errno_suffix(ok: bool) -> String {
    if ok { String::new() } else { format!(" ({})", std::io::Error::last_os_error()) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// "auto" asks for nothing on a thread that is not SCHED_FIFO (the test threads are not),
    /// and says so without counting a failed setting.
    #[test]
    fn the_automatic_latency_request_skips_a_thread_that_is_not_fifo() {
        assert!(!RtSetup::is_fifo());
        let mut setup = RtSetup::default();
        assert!(setup.hold_cpu_latency_with_fifo().is_none());
        assert!(!setup.failed);
        assert_eq!(setup.report.len(), 1);
        assert!(
            setup.report[0].starts_with("skip:") && setup.report[0].contains("not SCHED_FIFO"),
            "{:?}",
            setup.report
        );
    }

    #[test]
    fn an_eventfd_wakes_its_waiter_once() {
        let e = EventFd::new().unwrap();
        assert!(!e.wait(1_000_000), "nothing signalled yet");
        e.signal();
        e.signal();
        assert!(e.wait(1_000_000));
        assert!(!e.wait(0), "one wait clears every pending signal");
    }
}
