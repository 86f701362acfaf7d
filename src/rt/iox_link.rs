//! The iceoryx2 robot link: FRI frames through shared memory, with an IO-thread hop.
//!
//! iceoryx2 0.10 allocates on the send path (an `Arc` per loaned sample) and when a
//! subscriber first sees a new publisher, so the RT thread makes no iceoryx2 call (the
//! rule of [`crate::rt`]). Instead:
//!
//! ```text
//!  lwr-sim ──msr frame + event──▶ Bridge (IO thread) ──SPSC ring + eventfd──▶ RingTransport (RT)
//!  lwr-sim ◀──cmd frame + event── Bridge (IO thread) ◀──SPSC ring + eventfd── RingTransport (RT)
//! ```
//!
//! The RT side ([`RingTransport`], a [`FrameTransport`] for [`FriLink`]) pops and pushes
//! fixed-size frames and waits on an `eventfd` with `ppoll`: no allocation, no lock. The
//! bridge blocks in `ppoll` on the iceoryx2 listener's file descriptor and the command
//! eventfd together, so neither direction polls. The RT side also polls (never reads) the
//! listener's descriptor while it waits for a measurement: the robot's event then wakes
//! both threads at once, and the RT thread spins the few microseconds until the bridge
//! has pushed the frame, instead of sleeping through a second wake-up. The frames are the FRI datagrams' bytes
//! ([`FriFrame`]); the RT side decodes them with the same codec as UDP.

use std::os::fd::RawFd;
use std::sync::Arc;
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::Duration;

use crate::ipc::FriFrame;
use crate::ipc::robot::BridgeEnds;
use crate::rt::LinkError;
use crate::rt::fri_link::{FrameTransport, FriLink, RecvError};
use crate::sys::{EventFd, monotonic_ns, poll_readable};

/// Frames in flight per direction between the RT thread and the bridge.
const RING: usize = 8;

/// How long the RT thread spins for the bridge's hand-off after the robot's event woke
/// them both [ns]: the bridge, awake at the same moment, needs microseconds to forward.
const HANDOFF_SPIN_NS: u64 = 100_000;

/// The RT thread's end of the iceoryx2 robot link.
pub struct RingTransport {
    msr_rx: rtrb::Consumer<FriFrame>,
    cmd_tx: rtrb::Producer<FriFrame>,
    msr_ready: Arc<EventFd>,
    cmd_ready: Arc<EventFd>,
    /// The bridge's iceoryx2 listener descriptor (−1 while it has none): polled, never
    /// read, so the robot's event wakes this thread and the bridge in parallel.
    robot_event: Arc<AtomicI32>,
    timeout_ns: u64,
    /// Frames of a foreign schema version (counted, dropped).
    pub foreign: u64,
    /// Answers dropped because the bridge did not keep up (ring full); the robot counts
    /// them as missing.
    pub dropped: u64,
}

impl FrameTransport for RingTransport {
    fn recv(&mut self, buf: &mut [u8], deadline: u64) -> Result<usize, RecvError> {
        let mut robot_event_used = false;
        loop {
            if let Ok(f) = self.msr_rx.pop() {
                match f.frame() {
                    Ok(bytes) => {
                        let n = bytes.len().min(buf.len());
                        buf[..n].copy_from_slice(&bytes[..n]);
                        return Ok(n);
                    }
                    Err(_) => {
                        self.foreign += 1;
                        if monotonic_ns() >= deadline {
                            return Err(RecvError::Empty);
                        }
                        continue;
                    }
                }
            }
            let now = monotonic_ns();
            if now >= deadline {
                return Err(RecvError::Empty);
            }
            // The bridge pushes, then signals: a frame pushed after our pop leaves the
            // eventfd readable, so this wait cannot miss it. Until the robot's own event
            // has woken us once for this frame, wait on it too: both threads then wake at
            // once instead of one after the other, and the hand-off is a short spin.
            let event = if robot_event_used { -1 } else { self.robot_event.load(Ordering::Relaxed) };
            match wait_either(self.msr_ready.raw(), event, deadline - now) {
                Woke::Ready => self.msr_ready.clear(),
                Woke::RobotEvent => {
                    robot_event_used = true;
                    let until = (monotonic_ns() + HANDOFF_SPIN_NS).min(deadline);
                    while self.msr_rx.is_empty() && monotonic_ns() < until {
                        std::hint::spin_loop();
                    }
                }
                Woke::Timeout => {}
            }
        }
    }

    fn send(&mut self, frame: &[u8]) -> Result<(), LinkError> {
        match self.cmd_tx.push(FriFrame::new(frame)) {
            Ok(()) => {
                self.cmd_ready.signal();
                Ok(())
            }
            Err(_) => {
                // The bridge stalled for RING cycles: this answer is lost, which the robot
                // sees and handles as FRI defines (a missing answer); not a remote fault.
                self.dropped += 1;
                Ok(())
            }
        }
    }

    fn timeout_ns(&self) -> u64 {
        self.timeout_ns
    }

    fn foreign(&self) -> u64 {
        self.foreign
    }
}

/// What ended a [`wait_either`].
enum Woke {
    /// The bridge's eventfd: a frame is in the ring.
    Ready,
    /// Only the robot's iceoryx2 event: the bridge is forwarding a frame.
    RobotEvent,
    Timeout,
}

/// Waits until `ready` or `event` (skipped when negative) is readable, or `timeout_ns`.
fn wait_either(ready: RawFd, event: RawFd, timeout_ns: u64) -> Woke {
    let [ready, event] = poll_readable([ready, event], timeout_ns);
    if ready != 0 {
        Woke::Ready
    } else if event & libc::POLLIN != 0 {
        Woke::RobotEvent
    } else {
        Woke::Timeout // POLLNVAL/POLLERR on the event: treat as nothing; the eventfd still works
    }
}

/// The FRI remote over iceoryx2.
pub type FriIoxLink = FriLink<RingTransport>;

/// Creates the RT side of the iceoryx2 robot link (waiting at most `timeout` per
/// measurement) and the ring ends for its bridge. Allocates; call before the loop.
pub fn link(timeout: Duration) -> Result<(FriIoxLink, BridgeEnds), String> {
    let (msr_tx, msr_rx) = rtrb::RingBuffer::new(RING);
    let (cmd_tx, cmd_rx) = rtrb::RingBuffer::new(RING);
    let msr_ready = Arc::new(EventFd::new().map_err(|e| format!("eventfd: {e}"))?);
    let cmd_ready = Arc::new(EventFd::new().map_err(|e| format!("eventfd: {e}"))?);
    let robot_event = Arc::new(AtomicI32::new(-1));
    let transport = RingTransport {
        msr_rx,
        cmd_tx,
        msr_ready: msr_ready.clone(),
        cmd_ready: cmd_ready.clone(),
        robot_event: robot_event.clone(),
        timeout_ns: timeout.max(Duration::from_micros(100)).as_nanos() as u64,
        foreign: 0,
        dropped: 0,
    };
    Ok((FriLink::new(transport), BridgeEnds { msr_tx, cmd_rx, msr_ready, cmd_ready, robot_event }))
}
