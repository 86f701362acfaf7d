//! The iceoryx2 robot-frame ports: the services of the robot link, the bridge that carries
//! frames between them and the RT thread's rings (an IO thread of reblendd: iceoryx2 0.10
//! allocates on publish and on a peer's first sample, so the RT thread never calls it), and
//! [`FrameEnd`], one side's ports for a process that may call iceoryx2 directly (lwr-sim,
//! the IPC benchmark).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::time::Duration;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::payloads::FriFrame;
use super::services::{Iox, ServiceNames, qos, service_name};
use super::wake::EventListener;
use crate::sys::{EventFd, monotonic_ns, poll_readable};

/// A robot frame service (measurements or commands).
pub type FrameService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Iox, FriFrame, ()>;
/// A robot event service.
pub type EventService = iceoryx2::service::port_factory::event::PortFactory<Iox>;

/// The four services of the iceoryx2 robot link (either side may come up first: both
/// open or create with the same QoS).
pub struct RobotServices {
    /// Measurement frames, robot → remote.
    pub msr: FrameService,
    /// Command frames, remote → robot.
    pub cmd: FrameService,
    /// "A measurement was published".
    pub msr_event: EventService,
    /// "A command was published".
    pub cmd_event: EventService,
}

/// Opens (or creates) the robot-link services with reblend's QoS.
pub fn robot_services(node: &Node<Iox>, names: &ServiceNames) -> Result<RobotServices, String> {
    let frames = |name: &str| {
        node.service_builder(&service_name(name)?)
            .publish_subscribe::<FriFrame>()
            .max_publishers(qos::ROBOT_MAX_PUBLISHERS)
            .max_subscribers(qos::ROBOT_MAX_SUBSCRIBERS)
            .max_nodes(qos::ROBOT_MAX_NODES)
            .subscriber_max_buffer_size(qos::ROBOT_BUFFER)
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| format!("{name}: {e:?}"))
    };
    let event = |name: &str| {
        node.service_builder(&service_name(name)?)
            .event()
            .max_notifiers(qos::ROBOT_MAX_EVENT_PORTS)
            .max_listeners(qos::ROBOT_MAX_EVENT_PORTS)
            .max_nodes(qos::ROBOT_MAX_NODES)
            .open_or_create()
            .map_err(|e| format!("{name}: {e:?}"))
    };
    Ok(RobotServices {
        msr: frames(&names.robot_msr)?,
        cmd: frames(&names.robot_cmd)?,
        msr_event: event(&names.robot_msr_event)?,
        cmd_event: event(&names.robot_cmd_event)?,
    })
}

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

/// The bridge's ring ends, made with the RT side by `rt::iox_link::link` (ipc does not import rt); `Send`, so they can move to
/// the bridge thread (iceoryx2's IPC ports are not `Send`: they are opened there).
pub struct BridgeEnds {
    pub(crate) msr_tx: rtrb::Producer<FriFrame>,
    pub(crate) cmd_rx: rtrb::Consumer<FriFrame>,
    pub(crate) msr_ready: Arc<EventFd>,
    pub(crate) cmd_ready: Arc<EventFd>,
    pub(crate) robot_event: Arc<AtomicI32>,
}

/// The bridge: iceoryx2 ports and the rings' other sides. Lives on its own thread.
pub struct Bridge {
    /// The remote's ports: commands out, measurements in.
    port: FrameEnd,
    ends: BridgeEnds,
    counters: Arc<BridgeCounters>,
    spin_ns: u64,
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
        let port = FrameEnd::open(&format!("reblendd-{instance}-robot"), instance, false)?;
        Ok(Self { port, ends, counters: Arc::new(BridgeCounters::default()), spin_ns: spin.as_nanos() as u64 })
    }

    /// Moves frames both ways until `stop` is set (checked at least every 20 ms).
    pub fn run(mut self, stop: &AtomicBool) {
        let listener_fd = self.port.listener().fd();
        self.ends.robot_event.store(listener_fd, Ordering::Relaxed);
        while !stop.load(Ordering::Relaxed) {
            let [robot, rt] = poll_readable([listener_fd, self.ends.cmd_ready.raw()], 20_000_000);
            if robot != 0 && !self.port.listener().clear() {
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
            match self.port.subscriber.receive() {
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
            if self.port.publisher.send_copy(frame).is_ok() {
                self.counters.commands.fetch_add(1, Ordering::Relaxed);
                any = true;
            } else {
                self.counters.errors.fetch_add(1, Ordering::Relaxed);
            }
        }
        if any && self.port.notifier.notify().is_err() {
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
    listener: EventListener,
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
        let node = super::node(node_name)?;
        let sv = robot_services(&node, &ServiceNames::new(instance))?;
        let (out, out_event, inp, inp_event, what) = if robot {
            (&sv.msr, &sv.msr_event, &sv.cmd, &sv.cmd_event, ["measurement", "command"])
        } else {
            (&sv.cmd, &sv.cmd_event, &sv.msr, &sv.msr_event, ["command", "measurement"])
        };
        let publisher = out.publisher_builder().create().map_err(|e| format!("{} publisher: {e:?}", what[0]))?;
        let notifier = out_event.notifier_builder().create().map_err(|e| format!("{} notifier: {e:?}", what[0]))?;
        let subscriber = inp
            .subscriber_builder()
            .buffer_size(qos::ROBOT_BUFFER)
            .create()
            .map_err(|e| format!("{} subscriber: {e:?}", what[1]))?;
        let listener = inp_event.listener_builder().create().map_err(|e| format!("{} listener: {e:?}", what[1]))?;
        let listener = EventListener::new(listener);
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

    /// The listener the peer notifies: wait on it, or `ppoll` its descriptor with others.
    pub fn listener(&self) -> &EventListener {
        &self.listener
    }
}
