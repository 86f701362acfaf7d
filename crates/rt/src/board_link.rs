//! The blackboard robot link on the RT thread: [`reblend_ipc::board::BoardEnd`] read and
//! written by the RT thread itself — no bridge thread, no ring, no second wake-up. Waiting
//! for a measurement sleeps on the robot's futex event ([`reblend_ipc::futex`]); a
//! notification that arrives between the read and the wait makes the wait return at once,
//! so it cannot be missed (`BoardEnd::wait`).
//! With `robot.spin` > 0 the thread sleeps only until `spin` before the next measurement
//! is due (the last arrival plus the last interval between arrivals) and busy-waits until
//! `spin` after it, so a punctual measurement is read within microseconds instead of after
//! a wake-up; a later one is waited for asleep.
//!
//! A robot that connects or restarts writes a new slot of the board
//! ([`reblend_ipc::board`]); the notification after its first frame is where iceoryx2 opens
//! the channel to its listener and allocates. That one call's allocations are counted
//! apart ([`crate::alloc::set_aside`]) and reported as
//! [`crate::LinkCounters::connect_allocations`]; every other call is in the RT count.

use std::time::Duration;

use crate::LinkError;
use crate::fri_link::{FrameTransport, FriLink, RecvError};
use reblend_ipc::board::BoardEnd;
use reblend_sys::monotonic_ns;

/// The RT thread's end of the blackboard link.
pub struct BoardTransport {
    end: BoardEnd,
    timeout_ns: u64,
    spin_ns: u64,
    /// When the last measurement was read \[ns\] (0: none yet).
    last_arrival_ns: u64,
    /// The interval between the last two (0: unknown).
    interval_ns: u64,
    /// Allocations set aside in the notifications that connected to a new robot.
    connect_allocations: u64,
}

impl FrameTransport for BoardTransport {
    fn recv(&mut self, buf: &mut [u8], deadline: u64) -> Result<usize, RecvError> {
        // The spin window: `spin` either side of when the measurement is due; a late one is
        // waited for asleep, so a robot that stopped costs no CPU.
        let (spin_from, spin_until) = if self.spin_ns > 0 && self.interval_ns > 0 {
            let due = self.last_arrival_ns + self.interval_ns;
            (due.saturating_sub(self.spin_ns), due.saturating_add(self.spin_ns))
        } else {
            (u64::MAX, 0)
        };
        loop {
            if let Some(n) = self.end.try_recv(buf) {
                let now = monotonic_ns();
                if self.last_arrival_ns > 0 {
                    self.interval_ns = now.saturating_sub(self.last_arrival_ns);
                }
                self.last_arrival_ns = now;
                return Ok(n);
            }
            let now = monotonic_ns();
            if now >= deadline {
                return Err(RecvError::Empty);
            }
            if now >= spin_from && now < spin_until {
                std::hint::spin_loop();
                continue;
            }
            let wake = if now < spin_from { deadline.min(spin_from) } else { deadline };
            self.end.wait(wake - now);
        }
    }

    fn send(&mut self, frame: &[u8]) -> Result<(), LinkError> {
        self.end.write(frame);
        if self.end.take_new_peer() {
            let end = &mut self.end;
            self.connect_allocations += crate::alloc::set_aside(|| end.notify_peer());
        } else {
            self.end.notify_peer();
        }
        Ok(())
    }

    fn timeout_ns(&self) -> u64 {
        self.timeout_ns
    }

    fn foreign(&self) -> u64 {
        self.end.foreign
    }

    fn peers(&self) -> (u64, u64) {
        (self.end.peers, self.connect_allocations)
    }
}

/// The FRI remote over the blackboard.
pub type FriBoardLink = FriLink<BoardTransport>;

/// Opens the remote's end of `instance`'s blackboard link, waiting at most `timeout` per
/// measurement and spinning `spin` before it sleeps. Allocates: call before the loop, on
/// the thread that will run it (the entry handles stay on it).
pub fn link(instance: &str, timeout: Duration, spin: Duration) -> Result<FriBoardLink, String> {
    let end = BoardEnd::open(&format!("reblendd-{instance}-board"), instance, false)?;
    Ok(FriLink::new(BoardTransport {
        end,
        timeout_ns: timeout.max(Duration::from_micros(100)).as_nanos() as u64,
        spin_ns: spin.as_nanos() as u64,
        last_arrival_ns: 0,
        interval_ns: 0,
        connect_allocations: 0,
    }))
}
