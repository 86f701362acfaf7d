//! The IPC baseline: an FRI-sized exchange (916-byte measurement out, 376-byte command
//! back) ping-ponged between two threads over iceoryx2 publish-subscribe, iceoryx2's
//! blackboard (one entry per direction, an event with `event_id_max_value(1)` for the
//! wake-up: `ipc::Service`'s socket event drained two ways, and reblend's futex event,
//! `reblend_ipc::futex`), reblend's board link itself (`reblend_ipc::board::BoardEnd`),
//! UDP loopback and a Unix datagram socket, each waiting by blocking and by polling. Round trips go into HDR histograms (`target/bench-ipc/<transport>.hgrm`) and a
//! markdown table with ratios to UDP. The daemon's counting allocator is installed: every
//! transport's allocations per round trip after warm-up are counted on both threads (a
//! transport the RT thread may call directly must show 0).
//!
//! ```sh
//! cargo bench --bench ipc                # 20,000 round trips per transport
//! cargo bench --bench ipc -- --quick     # 2,000
//! cargo bench --bench ipc -- --cpus 0,1  # ping thread on CPU 0, echo thread on CPU 1
//! ```
//! As root both threads run at SCHED_FIFO 80.

use std::net::UdpSocket;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixDatagram;
use std::time::Duration;

use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use reblend_ipc::FriFrame;
use reblend_lwr::fri::{CMD_SIZE, MSR_SIZE};
use reblend_sys::wait_readable;
use reblend_sys::{RtSetup, monotonic_ns};

#[global_allocator]
static GLOBAL: reblend_rt::alloc::CountingAlloc = reblend_rt::alloc::CountingAlloc;

/// One side of a ping-pong.
trait End {
    fn send(&mut self, bytes: &[u8]);
    /// Waits for a message; returns its length.
    fn recv(&mut self, buf: &mut [u8]) -> usize;
}

/// A connected datagram socket of either kind.
trait Datagram: AsRawFd {
    fn send_bytes(&self, b: &[u8]) -> std::io::Result<usize>;
    fn recv_bytes(&self, b: &mut [u8]) -> std::io::Result<usize>;
}
impl Datagram for UdpSocket {
    fn send_bytes(&self, b: &[u8]) -> std::io::Result<usize> {
        self.send(b)
    }
    fn recv_bytes(&self, b: &mut [u8]) -> std::io::Result<usize> {
        self.recv(b)
    }
}
impl Datagram for UnixDatagram {
    fn send_bytes(&self, b: &[u8]) -> std::io::Result<usize> {
        self.send(b)
    }
    fn recv_bytes(&self, b: &mut [u8]) -> std::io::Result<usize> {
        self.recv(b)
    }
}

/// A non-blocking datagram socket that waits in `ppoll` (blocking) or spins (polling).
struct Sock<S: Datagram> {
    sock: S,
    poll: bool,
}
impl<S: Datagram> End for Sock<S> {
    fn send(&mut self, b: &[u8]) {
        self.sock.send_bytes(b).unwrap();
    }
    fn recv(&mut self, buf: &mut [u8]) -> usize {
        loop {
            match self.sock.recv_bytes(buf) {
                Ok(n) => return n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if !self.poll {
                        wait_readable(self.sock.as_raw_fd(), 1_000_000_000);
                    }
                }
                Err(e) => panic!("socket: {e}"),
            }
        }
    }
}

/// iceoryx2 publish-subscribe: one frame service and one event per direction, each side a
/// publisher, a notifier, a subscriber and a listener; polling skips the notification and
/// the wait. (The robot link that used these ports was removed; the transport stays here
/// as the baseline it was measured against.)
struct Iceoryx {
    _node: Node<reblend_ipc::Iox>,
    publisher: iceoryx2::port::publisher::Publisher<reblend_ipc::Iox, FriFrame, ()>,
    notifier: iceoryx2::port::notifier::Notifier<reblend_ipc::Iox>,
    subscriber: iceoryx2::port::subscriber::Subscriber<reblend_ipc::Iox, FriFrame, ()>,
    listener: reblend_ipc::EventListener,
    poll: bool,
}
impl Iceoryx {
    /// The "robot" side publishes measurements; the other side commands.
    fn open(instance: &str, robot: bool, poll: bool) -> Self {
        let node = reblend_ipc::node(&format!("bench-ipc-{}-{robot}", std::process::id())).unwrap();
        let frames = |dir: &str| {
            node.service_builder(&ServiceName::new(&format!("reblend/{instance}/bench/{dir}")).unwrap())
                .publish_subscribe::<FriFrame>()
                .subscriber_max_buffer_size(4)
                .subscriber_max_borrowed_samples(1)
                .history_size(0)
                .enable_safe_overflow(true)
                .open_or_create()
                .unwrap()
        };
        let event = |dir: &str| {
            node.service_builder(&ServiceName::new(&format!("reblend/{instance}/bench/{dir}-ready")).unwrap())
                .event()
                .open_or_create()
                .unwrap()
        };
        let (out, inp) = if robot { ("msr", "cmd") } else { ("cmd", "msr") };
        let (out_frames, in_frames) = (frames(out), frames(inp));
        let (out_event, in_event) = (event(out), event(inp));
        Self {
            publisher: out_frames.publisher_builder().create().unwrap(),
            notifier: out_event.notifier_builder().create().unwrap(),
            subscriber: in_frames.subscriber_builder().buffer_size(4).create().unwrap(),
            listener: reblend_ipc::EventListener::new(in_event.listener_builder().create().unwrap()),
            _node: node,
            poll,
        }
    }
}
impl End for Iceoryx {
    fn send(&mut self, b: &[u8]) {
        self.publisher.send_copy(FriFrame::new(b)).unwrap();
        if !self.poll {
            self.notifier.notify().unwrap();
        }
    }
    fn recv(&mut self, buf: &mut [u8]) -> usize {
        loop {
            if let Some(sample) = self.subscriber.receive().unwrap() {
                let bytes = sample.payload().frame().unwrap();
                buf[..bytes.len()].copy_from_slice(bytes);
                return bytes.len();
            }
            if !self.poll {
                self.listener.wait(1_000_000_000);
            }
        }
    }
}

/// A blackboard entry: the frame and a sequence number that tells a new one from the last.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::bench::Slot")]
struct Slot {
    seq: u64,
    frame: FriFrame,
}

use iceoryx2::port::listener::Listener;
use reblend_ipc::futex::BoardIpc;
type Svc = reblend_ipc::Iox;

/// How a blocking [`Board`] waits for its peer's frame.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Wake {
    /// `ipc::Service`'s event (a Unix datagram): `ppoll`, and drain right after each wake-up.
    Socket,
    /// The same event drained by the read that finds nothing, after the answer went
    /// (reblend's board link from 856adbf until the futex event).
    SocketLateDrain,
    /// [`BoardIpc`]'s futex event (`reblend_ipc::futex`), reblend's board link now.
    Futex,
}

/// Sleeps on an `ipc::Service` listener's descriptor (no drain); true if it is readable.
fn socket_wait(l: &Listener<Svc>) -> bool {
    // SAFETY: the listener owns the descriptor while it lives; only polled.
    wait_readable(unsafe { l.file_descriptor().native_handle() }, 1_000_000_000)
}

/// Sleeps on a futex listener and takes what is pending; true if anything was.
fn futex_wait(l: &Listener<BoardIpc>) -> bool {
    reblend_ipc::futex::wait(l, Duration::from_secs(1))
}

/// iceoryx2's blackboard: each side writes its own board's one entry (`update_with_copy`,
/// a store into shared memory) and reads the peer's (`get`, a copy checked by the
/// sequence number); blocking waits on the peer's event listener ([`Wake`]), polling
/// spins on the entry.
struct Board<S: iceoryx2::service::Service> {
    _node: Node<S>,
    _own: iceoryx2::service::port_factory::blackboard::PortFactory<S, u64>,
    _peer: iceoryx2::service::port_factory::blackboard::PortFactory<S, u64>,
    _writer: iceoryx2::port::writer::Writer<S, u64>,
    _reader: iceoryx2::port::reader::Reader<S, u64>,
    out: iceoryx2::port::writer::EntryHandleMut<S, u64, Slot>,
    inp: iceoryx2::port::reader::EntryHandle<S, u64, Slot>,
    notifier: iceoryx2::port::notifier::Notifier<S>,
    listener: Listener<S>,
    /// Sleeps on `listener`: [`socket_wait`] or [`futex_wait`].
    sleep: fn(&Listener<S>) -> bool,
    seq: u64,
    seen: u64,
    poll: bool,
    wake: Wake,
    /// With [`Wake::SocketLateDrain`]: notifications of frames already read may be pending.
    undrained: bool,
}

impl<S: iceoryx2::service::Service> Board<S> {
    fn open(
        config: &Config,
        sleep: fn(&Listener<S>) -> bool,
        instance: &str,
        robot: bool,
        poll: bool,
        wake: Wake,
    ) -> Self {
        let node = NodeBuilder::new()
            .name(&format!("bench-bb-{}-{robot}", std::process::id()).as_str().try_into().unwrap())
            .config(config)
            .create::<S>()
            .unwrap();
        let name = |dir: &str| -> ServiceName { format!("bench-bb/{instance}/{dir}").as_str().try_into().unwrap() };
        let (mine, theirs) = if robot { ("msr", "cmd") } else { ("cmd", "msr") };
        let empty = Slot { seq: 0, frame: FriFrame::new(&[]) };
        let own = node.service_builder(&name(mine)).blackboard_creator::<u64>().add::<Slot>(0, empty).create().unwrap();
        let peer = loop {
            match node.service_builder(&name(theirs)).blackboard_opener::<u64>().open() {
                Ok(p) => break p,
                Err(_) => std::thread::sleep(Duration::from_millis(1)),
            }
        };
        let writer = own.writer_builder().create().unwrap();
        let reader = peer.reader_builder().create().unwrap();
        let out = writer.entry::<Slot>(&0).unwrap();
        let inp = reader.entry::<Slot>(&0).unwrap();
        let event = |dir: &str| {
            node.service_builder(&format!("bench-bb/{instance}/{dir}-ready").as_str().try_into().unwrap())
                .event()
                .event_id_max_value(1)
                .open_or_create()
                .unwrap()
        };
        let notifier = event(mine).notifier_builder().create().unwrap();
        let listener = event(theirs).listener_builder().create().unwrap();
        Self {
            _node: node,
            _own: own,
            _peer: peer,
            _writer: writer,
            _reader: reader,
            out,
            inp,
            notifier,
            listener,
            sleep,
            seq: 0,
            seen: 0,
            poll,
            wake,
            undrained: true,
        }
    }
}

impl<S: iceoryx2::service::Service> End for Board<S> {
    fn send(&mut self, b: &[u8]) {
        self.seq += 1;
        self.out.update_with_copy(Slot { seq: self.seq, frame: FriFrame::new(b) });
        if !self.poll {
            self.notifier.notify().unwrap();
        }
    }
    fn recv(&mut self, buf: &mut [u8]) -> usize {
        loop {
            let v = *self.inp.get();
            if v.seq != self.seen {
                self.seen = v.seq;
                self.undrained = true;
                let f = v.frame.frame().unwrap();
                buf[..f.len()].copy_from_slice(f);
                return f.len();
            }
            if self.poll {
                continue;
            }
            let late = self.wake == Wake::SocketLateDrain;
            if late && std::mem::take(&mut self.undrained) {
                // Nothing new: drain what the frames already read left, then read again.
                let _ = self.listener.try_wait(|_| {});
                continue;
            }
            if (self.sleep)(&self.listener) {
                if late {
                    self.undrained = true;
                } else if self.wake == Wake::Socket {
                    let _ = self.listener.try_wait(|_| {});
                }
            }
        }
    }
}

/// reblend's own end of the blackboard link (`ipc::board::BoardEnd`: its slots, sequence
/// numbers and futex event), as reblendd's RT thread and lwr-sim call it.
struct Link {
    end: reblend_ipc::board::BoardEnd,
    poll: bool,
}

impl Link {
    fn open(instance: &str, robot: bool, poll: bool) -> Self {
        let side = if robot { "robot" } else { "remote" };
        let mut end = reblend_ipc::board::BoardEnd::open(&format!("{instance}-{side}"), instance, robot).unwrap();
        end.notify = !poll;
        Self { end, poll }
    }
}

impl End for Link {
    fn send(&mut self, b: &[u8]) {
        self.end.send(b);
    }
    fn recv(&mut self, buf: &mut [u8]) -> usize {
        loop {
            if let Some(n) = self.end.try_recv(buf) {
                return n;
            }
            if !self.poll {
                self.end.wait(1_000_000_000);
            }
        }
    }
}

/// Makes the ping side's end (on the thread that uses it: iceoryx2 ports are not `Send`).
type Opener = Box<dyn FnOnce() -> Box<dyn End>>;
/// Makes the echo side's end, on the echo thread.
type SendOpener = Box<dyn FnOnce() -> Box<dyn End> + Send>;

/// The two ends of a [`Board`] exchange waiting by `wake` (polling: `poll`).
fn board_pair(instance: String, poll: bool, wake: Wake) -> (Opener, SendOpener) {
    let i2 = instance.clone();
    if wake == Wake::Futex {
        let config = reblend_ipc::futex::board_config().unwrap();
        let c2 = config.clone();
        (
            Box::new(move || Box::new(Board::<BoardIpc>::open(&config, futex_wait, &instance, true, poll, wake))),
            Box::new(move || Box::new(Board::<BoardIpc>::open(&c2, futex_wait, &i2, false, poll, wake))),
        )
    } else {
        let config = Config::default();
        let c2 = config.clone();
        (
            Box::new(move || Box::new(Board::<Svc>::open(&config, socket_wait, &instance, true, poll, wake))),
            Box::new(move || Box::new(Board::<Svc>::open(&c2, socket_wait, &i2, false, poll, wake))),
        )
    }
}

const STOP: [u8; 1] = [0];

/// How both threads of a run are scheduled.
#[derive(Clone, Copy)]
struct Rt {
    /// SCHED_FIFO priority (None: SCHED_OTHER).
    prio: Option<i32>,
    /// The ping and echo threads' CPUs (None: wherever the kernel puts them).
    cpus: Option<[usize; 2]>,
}

impl Rt {
    /// Schedules the calling thread as side `side` (0: ping, 1: echo). A CPU that cannot be
    /// had ends the bench: its header would say the threads ran where they did not.
    fn apply(self, side: usize) {
        let cpu = self.cpus.map(|c| c[side]);
        let setup = RtSetup::apply(self.prio, false, cpu);
        if cpu.is_some() && setup.failed {
            panic!("--cpus: {}", setup.report.join("; "));
        }
    }
}

/// A run's histogram and each side's allocations after warm-up.
struct Measured {
    hist: Histogram<u64>,
    ping_allocations: u64,
    pong_allocations: u64,
}

/// Runs `n` round trips between an echo thread (made by `pong`) and this thread (`ping`).
fn run(
    n: usize,
    rt: Rt,
    ping: impl FnOnce() -> Box<dyn End>,
    pong: impl FnOnce() -> Box<dyn End> + Send + 'static,
) -> Measured {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let warm = n / 10;
    let echo = std::thread::spawn(move || {
        rt.apply(1);
        let mut end = pong();
        ready_tx.send(()).unwrap();
        let (mut buf, cmd) = ([0u8; 2048], [7u8; CMD_SIZE]);
        let mut k = 0;
        loop {
            if k == warm {
                reblend_rt::alloc::watch_this_thread();
            }
            if end.recv(&mut buf) == STOP.len() {
                break;
            }
            end.send(&cmd);
            k += 1;
        }
        reblend_rt::alloc::unwatch_this_thread();
        let a = reblend_rt::alloc::this_thread_allocations();
        drop(end);
        a
    });
    rt.apply(0);
    let mut end = ping();
    ready_rx.recv().unwrap();
    std::thread::sleep(Duration::from_millis(50)); // let iceoryx2 connect both ways
    let (mut buf, msr) = ([0u8; 2048], [3u8; MSR_SIZE]);
    let mut h = reblend_stats::histogram();
    let before = reblend_rt::alloc::this_thread_allocations();
    for k in 0..n + warm {
        if k == warm {
            reblend_rt::alloc::watch_this_thread(); // the first 10 % warm up
        }
        let t0 = monotonic_ns();
        end.send(&msr);
        assert_eq!(end.recv(&mut buf), CMD_SIZE);
        if k >= warm {
            h.saturating_record((monotonic_ns() - t0).max(1)); // preallocated: no allocation
        }
    }
    reblend_rt::alloc::unwatch_this_thread();
    let ping_allocations = reblend_rt::alloc::this_thread_allocations() - before;
    end.send(&STOP);
    let pong_allocations = echo.join().unwrap();
    Measured { hist: h, ping_allocations, pong_allocations }
}

/// [`run`] between two ends that `open(instance, robot, poll)` makes: the ping side as the
/// robot, the echo side as the remote.
fn run_on<T: End + 'static>(
    n: usize,
    rt: Rt,
    open: fn(&str, bool, bool) -> T,
    instance: String,
    poll: bool,
) -> Measured {
    let i2 = instance.clone();
    run(n, rt, move || Box::new(open(&instance, true, poll)), move || Box::new(open(&i2, false, poll)))
}

fn udp_pair(poll: bool) -> (Sock<UdpSocket>, Sock<UdpSocket>) {
    let a = UdpSocket::bind("127.0.0.1:0").unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").unwrap();
    a.connect(b.local_addr().unwrap()).unwrap();
    b.connect(a.local_addr().unwrap()).unwrap();
    a.set_nonblocking(true).unwrap();
    b.set_nonblocking(true).unwrap();
    (Sock { sock: a, poll }, Sock { sock: b, poll })
}

fn unix_pair(poll: bool) -> (Sock<UnixDatagram>, Sock<UnixDatagram>) {
    let (a, b) = UnixDatagram::pair().unwrap();
    a.set_nonblocking(true).unwrap();
    b.set_nonblocking(true).unwrap();
    (Sock { sock: a, poll }, Sock { sock: b, poll })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n = if args.iter().any(|a| a == "--quick") { 2_000 } else { 20_000 };
    let prio = (unsafe { libc::geteuid() } == 0).then_some(80);
    let cpus = args.iter().position(|a| a == "--cpus").map(|i| {
        let v: Vec<usize> = args
            .get(i + 1)
            .and_then(|s| s.split(',').map(|c| c.trim().parse().ok()).collect::<Option<Vec<_>>>())
            .filter(|v| v.len() == 2)
            .unwrap_or_else(|| panic!("--cpus takes two CPU numbers, the ping thread's and the echo thread's: 0,1"));
        [v[0], v[1]]
    });
    let rt = Rt { prio, cpus };
    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-ipc");
    std::fs::create_dir_all(&out).unwrap();
    let mut rows: Vec<(String, Measured)> = Vec::new();
    // Two spinning threads on one CPU would take turns only at the RT throttle.
    let one_cpu = cpus.is_some_and(|[a, b]| a == b);
    for poll in [false, true] {
        if poll && one_cpu {
            println!("--cpus names one CPU: the polling rows are skipped (a spinning thread never yields it)\n");
            continue;
        }
        let mode = if poll { "polling" } else { "blocking" };
        let (a, b) = udp_pair(poll);
        rows.push((format!("UDP loopback, {mode}"), run(n, rt, move || Box::new(a), move || Box::new(b))));
        let (a, b) = unix_pair(poll);
        rows.push((format!("Unix datagram, {mode}"), run(n, rt, move || Box::new(a), move || Box::new(b))));
        let inst = format!("bench-ipc-{}-{mode}", std::process::id());
        rows.push((format!("iceoryx2 publish-subscribe, {mode}"), run_on(n, rt, Iceoryx::open, inst, poll)));
        // Blocking: the three ways of waking (`Wake`); polling: the blackboard alone.
        let wakes: &[Wake] = if poll { &[Wake::Socket] } else { &[Wake::Socket, Wake::SocketLateDrain, Wake::Futex] };
        for &wake in wakes {
            let label = match (poll, wake) {
                (true, _) => "",
                (false, Wake::Socket) => ", socket event drained after each wake-up",
                (false, Wake::SocketLateDrain) => ", socket event drained after the read",
                (false, Wake::Futex) => ", futex event",
            };
            let (ping, pong) = board_pair(format!("bb-{}-{mode}-{wake:?}", std::process::id()), poll, wake);
            rows.push((format!("iceoryx2 blackboard, {mode}{label}"), run(n, rt, ping, pong)));
        }
        let inst = format!("bench-link-{}-{mode}", std::process::id());
        rows.push((format!("reblend's board link (BoardEnd), {mode}"), run_on(n, rt, Link::open, inst, poll)));
    }
    println!(
        "IPC round trip, {MSR_SIZE} B out / {CMD_SIZE} B back, {n} round trips each{}{}\n",
        if prio.is_some() { ", both threads SCHED_FIFO 80" } else { ", SCHED_OTHER" },
        cpus.map_or(String::new(), |[a, b]| format!(", ping on CPU {a}, echo on CPU {b}")),
    );
    println!(
        "| transport | p50 | p99 | p99.9 | max | p50 vs UDP (same mode) | allocations after warm-up (ping / echo) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, m) in &rows {
        let h = &m.hist;
        let mode = if name.contains("polling") { "polling" } else { "blocking" };
        let udp =
            &rows.iter().find(|(n, _)| *n == format!("UDP loopback, {mode}")).expect("UDP runs in each mode").1.hist;
        let us = |v: u64| v as f64 / 1e3;
        println!(
            "| {name} | {:.1} µs | {:.1} µs | {:.1} µs | {:.1} µs | {:.2}× | {} / {} |",
            us(h.value_at_quantile(0.5)),
            us(h.value_at_quantile(0.99)),
            us(h.value_at_quantile(0.999)),
            us(h.max()),
            h.value_at_quantile(0.5) as f64 / udp.value_at_quantile(0.5) as f64,
            m.ping_allocations,
            m.pong_allocations
        );
        let file = out.join(format!("{}.hgrm", name.replace([',', ' '], "_").replace("__", "_")));
        std::fs::write(&file, reblend_stats::hgrm::percentile_distribution(h, 1000.0, 5)).unwrap();
    }
    println!("\n.hgrm files (µs): {}", out.display());
}
