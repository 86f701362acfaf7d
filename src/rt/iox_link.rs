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

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::ipc::{self, FriFrame, Iox, ServiceNames};
use crate::rt::fri_link::{FrameTransport, FriLink, RecvError, poll_readable, wait_readable};
use crate::rt::{LinkError, monotonic_ns};

/// Frames in flight per direction between the RT thread and the bridge.
const RING: usize = 8;

/// How long the RT thread spins for the bridge's hand-off after the robot's event woke
/// them both [ns]: the bridge, awake at the same moment, needs microseconds to forward.
const HANDOFF_SPIN_NS: u64 = 100_000;

/// A non-blocking Linux eventfd: a wake-up signal between two threads without a lock.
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
        let mut v: u64 = 0;
        // SAFETY: reads 8 bytes into a valid u64; EAGAIN (nothing pending) is fine.
        let _ = unsafe { libc::read(self.0.as_raw_fd(), (&mut v as *mut u64).cast(), 8) };
    }

    /// The descriptor, for `ppoll`.
    pub fn raw(&self) -> RawFd {
        self.0.as_raw_fd()
    }
}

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
    fn recv(&mut self, buf: &mut [u8], block: bool) -> Result<usize, RecvError> {
        let deadline = monotonic_ns() + self.timeout_ns;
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
                        continue;
                    }
                }
            }
            let now = monotonic_ns();
            if !block || now >= deadline {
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
                    let until = monotonic_ns() + HANDOFF_SPIN_NS;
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

/// Counters of the bridge, readable from any thread.
#[derive(Debug, Default)]
pub struct BridgeCounters {
    /// Measurement frames forwarded to the RT thread.
    pub measurements: AtomicU64,
    /// Measurement frames dropped because the RT thread's ring was full (it stalled).
    pub measurements_dropped: AtomicU64,
    /// Command frames published to the robot.
    pub commands: AtomicU64,
    /// iceoryx2 errors (receive, loan/send, notify).
    pub errors: AtomicU64,
}

/// The bridge's ring ends, made with the RT side by [`link`]; `Send`, so they can move to
/// the bridge thread (iceoryx2's IPC ports are not `Send`: they are opened there).
pub struct BridgeEnds {
    msr_tx: rtrb::Producer<FriFrame>,
    cmd_rx: rtrb::Consumer<FriFrame>,
    msr_ready: Arc<EventFd>,
    cmd_ready: Arc<EventFd>,
    robot_event: Arc<AtomicI32>,
}

/// The bridge: iceoryx2 ports and the rings' other sides. Lives on its own thread.
pub struct Bridge {
    _node: Node<Iox>,
    msr_sub: Subscriber<Iox, FriFrame, ()>,
    msr_listener: Listener<Iox>,
    cmd_pub: Publisher<Iox, FriFrame, ()>,
    cmd_notifier: Notifier<Iox>,
    ends: BridgeEnds,
    counters: Arc<BridgeCounters>,
    spin_ns: u64,
}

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

/// Spawns the bridge of `instance` on a thread named `name`, running `setup` first (e.g.
/// a real-time priority), until `stop` is set; `spin` as in [`Bridge::open`]. Returns once the iceoryx2 ports are open,
/// or with the error that kept them from opening.
pub fn spawn_bridge(
    name: &str,
    instance: &str,
    ends: BridgeEnds,
    spin: Duration,
    setup: impl FnOnce() + Send + 'static,
    stop: Arc<AtomicBool>,
) -> Result<(std::thread::JoinHandle<()>, Arc<BridgeCounters>), String> {
    let (tx, rx) = std::sync::mpsc::channel();
    let instance = instance.to_string();
    let handle = std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            setup();
            match Bridge::open(&instance, ends, spin) {
                Ok(b) => {
                    let _ = tx.send(Ok(b.counters.clone()));
                    b.run(&stop);
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                }
            }
        })
        .map_err(|e| format!("spawning the robot bridge thread: {e}"))?;
    match rx.recv() {
        Ok(Ok(counters)) => Ok((handle, counters)),
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(e)
        }
        Err(_) => {
            let _ = handle.join();
            Err("the robot bridge thread ended before opening its ports".into())
        }
    }
}

impl Bridge {
    /// Opens the robot-link services of `instance` (the remote's side). After forwarding a
    /// measurement the bridge busy-waits up to `spin` for the RT thread's answer before it
    /// sleeps (zero: always sleep): the answer is due within microseconds, and a sleeping
    /// thread's wake-up costs this hop tens to hundreds of microseconds on a VM.
    pub fn open(instance: &str, ends: BridgeEnds, spin: Duration) -> Result<Self, String> {
        let names = ServiceNames::new(instance);
        let node = ipc::node(&format!("reblendd-{instance}-robot"))?;
        let services = ipc::robot_services(&node, &names)?;
        let msr_sub = services
            .msr
            .subscriber_builder()
            .buffer_size(ipc::qos::ROBOT_BUFFER)
            .create()
            .map_err(|e| format!("robot measurement subscriber: {e:?}"))?;
        let msr_listener =
            services.msr_event.listener_builder().create().map_err(|e| format!("robot measurement listener: {e:?}"))?;
        let cmd_pub =
            services.cmd.publisher_builder().create().map_err(|e| format!("robot command publisher: {e:?}"))?;
        let cmd_notifier =
            services.cmd_event.notifier_builder().create().map_err(|e| format!("robot command notifier: {e:?}"))?;
        Ok(Self {
            _node: node,
            msr_sub,
            msr_listener,
            cmd_pub,
            cmd_notifier,
            ends,
            counters: Arc::new(BridgeCounters::default()),
            spin_ns: spin.as_nanos() as u64,
        })
    }

    /// Moves frames both ways until `stop` is set (checked at least every 20 ms).
    pub fn run(mut self, stop: &AtomicBool) {
        // SAFETY: the listener owns the descriptor for its whole lifetime, which spans this
        // loop; we only poll it, never close it.
        let listener_fd = unsafe { self.msr_listener.file_descriptor().native_handle() };
        self.ends.robot_event.store(listener_fd, Ordering::Relaxed);
        while !stop.load(Ordering::Relaxed) {
            let [robot, rt] = poll_readable([listener_fd, self.ends.cmd_ready.raw()], 20_000_000);
            if robot != 0 && self.msr_listener.try_wait(|_| {}).is_err() {
                self.counters.errors.fetch_add(1, Ordering::Relaxed);
            }
            let forwarded = self.forward_measurements();
            if rt != 0 {
                self.ends.cmd_ready.clear();
            }
            if forwarded && self.spin_ns > 0 {
                let until = monotonic_ns() + self.spin_ns;
                while self.ends.cmd_rx.is_empty() && monotonic_ns() < until && !stop.load(Ordering::Relaxed) {
                    std::hint::spin_loop();
                }
            }
            self.publish_commands();
        }
        // The listener closes when the bridge drops: the RT side must not poll its number.
        self.ends.robot_event.store(-1, Ordering::Relaxed);
    }

    fn forward_measurements(&mut self) -> bool {
        let mut any = false;
        loop {
            match self.msr_sub.receive() {
                Ok(Some(sample)) => {
                    if self.ends.msr_tx.push(*sample.payload()).is_ok() {
                        self.counters.measurements.fetch_add(1, Ordering::Relaxed);
                        any = true;
                    } else {
                        self.counters.measurements_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    self.counters.errors.fetch_add(1, Ordering::Relaxed);
                    break;
                }
            }
        }
        if any {
            self.ends.msr_ready.signal();
        }
        any
    }

    fn publish_commands(&mut self) {
        let mut any = false;
        while let Ok(frame) = self.ends.cmd_rx.pop() {
            if self.cmd_pub.send_copy(frame).is_ok() {
                self.counters.commands.fetch_add(1, Ordering::Relaxed);
                any = true;
            } else {
                self.counters.errors.fetch_add(1, Ordering::Relaxed);
            }
        }
        if any && self.cmd_notifier.notify().is_err() {
            self.counters.errors.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// One side's iceoryx2 ports for FRI frames, without rings: for a process that may call
/// iceoryx2 directly (lwr-sim, the IPC benchmark). The robot side (`robot = true`)
/// publishes measurements and reads commands; the other side the reverse.
pub struct FrameEnd {
    _node: Node<Iox>,
    publisher: Publisher<Iox, FriFrame, ()>,
    notifier: Notifier<Iox>,
    subscriber: Subscriber<Iox, FriFrame, ()>,
    listener: Listener<Iox>,
    /// Notify the peer after each publish (false: the peer polls).
    pub notify: bool,
    /// Received frames of a foreign schema version (dropped).
    pub foreign: u64,
    /// Publishes that failed.
    pub send_errors: u64,
    /// Notifications that failed.
    pub notify_errors: u64,
}

impl FrameEnd {
    /// Opens the robot-link services of `instance` as node `node_name`.
    pub fn open(node_name: &str, instance: &str, robot: bool) -> Result<Self, String> {
        let node = ipc::node(node_name)?;
        let sv = ipc::robot_services(&node, &ServiceNames::new(instance))?;
        let (out, out_event, inp, inp_event, what) = if robot {
            (&sv.msr, &sv.msr_event, &sv.cmd, &sv.cmd_event, ["measurement", "command"])
        } else {
            (&sv.cmd, &sv.cmd_event, &sv.msr, &sv.msr_event, ["command", "measurement"])
        };
        let publisher = out.publisher_builder().create().map_err(|e| format!("{} publisher: {e:?}", what[0]))?;
        let notifier = out_event.notifier_builder().create().map_err(|e| format!("{} notifier: {e:?}", what[0]))?;
        let subscriber = inp
            .subscriber_builder()
            .buffer_size(ipc::qos::ROBOT_BUFFER)
            .create()
            .map_err(|e| format!("{} subscriber: {e:?}", what[1]))?;
        let listener = inp_event.listener_builder().create().map_err(|e| format!("{} listener: {e:?}", what[1]))?;
        Ok(Self {
            _node: node,
            publisher,
            notifier,
            subscriber,
            listener,
            notify: true,
            foreign: 0,
            send_errors: 0,
            notify_errors: 0,
        })
    }

    /// Publishes one frame (and notifies the peer, if `notify`); failures are counted.
    pub fn send(&mut self, bytes: &[u8]) {
        if self.publisher.send_copy(FriFrame::new(bytes)).is_err() {
            self.send_errors += 1;
        } else if self.notify && self.notifier.notify().is_err() {
            self.notify_errors += 1;
        }
    }

    /// One pending frame's bytes into `buf`, without waiting.
    pub fn try_recv(&mut self, buf: &mut [u8]) -> Option<usize> {
        loop {
            let sample = self.subscriber.receive().ok()??;
            match sample.payload().frame() {
                Ok(bytes) => {
                    let n = bytes.len().min(buf.len());
                    buf[..n].copy_from_slice(&bytes[..n]);
                    return Some(n);
                }
                Err(_) => self.foreign += 1,
            }
        }
    }

    /// Waits until the peer notified or `timeout_ns` passes; true if notified.
    pub fn wait(&mut self, timeout_ns: u64) -> bool {
        // SAFETY: the listener owns the descriptor for as long as `self` lives; only polled.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let woke = wait_readable(fd, timeout_ns);
        if woke {
            let _ = self.listener.try_wait(|_| {});
        }
        woke
    }
}
