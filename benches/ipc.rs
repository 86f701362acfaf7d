//! The IPC baseline: an FRI-sized exchange (916-byte measurement out, 376-byte command
//! back) ping-ponged between two threads over iceoryx2, UDP loopback and a Unix datagram
//! socket, each waiting by blocking and by polling. Round trips go into HDR histograms
//! (`target/bench-ipc/<transport>.hgrm`) and a markdown table with ratios to UDP.
//!
//! ```sh
//! cargo bench --bench ipc                # 20,000 round trips per transport
//! cargo bench --bench ipc -- --quick     # 2,000
//! ```
//! As root both threads run at SCHED_FIFO 80.

use std::net::UdpSocket;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixDatagram;
use std::time::Duration;

use hdrhistogram::Histogram;
use reblend::ipc::robot::FrameEnd;
use reblend::lwr::fri::{CMD_SIZE, MSR_SIZE};
use reblend::sys::wait_readable;
use reblend::sys::{RtSetup, monotonic_ns};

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

/// iceoryx2: the robot link's own ports and QoS (`FrameEnd`), one instance per run;
/// polling skips the notification and the wait.
struct Iceoryx {
    end: FrameEnd,
    poll: bool,
}
impl Iceoryx {
    /// The "robot" side publishes measurements; the other side commands.
    fn open(instance: &str, robot: bool, poll: bool) -> Self {
        let mut end = FrameEnd::open(&format!("bench-ipc-{}-{robot}", std::process::id()), instance, robot).unwrap();
        end.notify = !poll;
        Self { end, poll }
    }
}
impl End for Iceoryx {
    fn send(&mut self, b: &[u8]) {
        self.end.send(b);
        assert_eq!(self.end.send_errors + self.end.notify_errors, 0);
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

const STOP: [u8; 1] = [0];

/// Runs `n` round trips between an echo thread (made by `pong`) and this thread (`ping`).
fn run(
    n: usize,
    prio: Option<i32>,
    ping: impl FnOnce() -> Box<dyn End>,
    pong: impl FnOnce() -> Box<dyn End> + Send + 'static,
) -> Histogram<u64> {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let echo = std::thread::spawn(move || {
        let _ = RtSetup::apply(prio, false, None);
        let mut end = pong();
        ready_tx.send(()).unwrap();
        let (mut buf, cmd) = ([0u8; 2048], [7u8; CMD_SIZE]);
        loop {
            if end.recv(&mut buf) == STOP.len() {
                break;
            }
            end.send(&cmd);
        }
    });
    let _ = RtSetup::apply(prio, false, None);
    let mut end = ping();
    ready_rx.recv().unwrap();
    std::thread::sleep(Duration::from_millis(50)); // let iceoryx2 connect both ways
    let (mut buf, msr) = ([0u8; 2048], [3u8; MSR_SIZE]);
    let mut h = reblend::stats::histogram();
    for k in 0..n + n / 10 {
        let t0 = monotonic_ns();
        end.send(&msr);
        assert_eq!(end.recv(&mut buf), CMD_SIZE);
        if k >= n / 10 {
            h.saturating_record((monotonic_ns() - t0).max(1)); // the first 10 % warm up
        }
    }
    end.send(&STOP);
    echo.join().unwrap();
    h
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
    let quick = std::env::args().any(|a| a == "--quick");
    let n = if quick { 2_000 } else { 20_000 };
    let prio = (unsafe { libc::geteuid() } == 0).then_some(80);
    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-ipc");
    std::fs::create_dir_all(&out).unwrap();
    let mut rows: Vec<(String, Histogram<u64>)> = Vec::new();
    for poll in [false, true] {
        let mode = if poll { "polling" } else { "blocking" };
        let (a, b) = udp_pair(poll);
        rows.push((format!("UDP loopback, {mode}"), run(n, prio, move || Box::new(a), move || Box::new(b))));
        let (a, b) = unix_pair(poll);
        rows.push((format!("Unix datagram, {mode}"), run(n, prio, move || Box::new(a), move || Box::new(b))));
        let inst = format!("bench-ipc-{}-{mode}", std::process::id());
        let i2 = inst.clone();
        rows.push((
            format!("iceoryx2, {mode}"),
            run(
                n,
                prio,
                move || Box::new(Iceoryx::open(&inst, true, poll)),
                move || Box::new(Iceoryx::open(&i2, false, poll)),
            ),
        ));
    }
    println!(
        "IPC round trip, {MSR_SIZE} B out / {CMD_SIZE} B back, {n} round trips each{}\n",
        if prio.is_some() { ", both threads SCHED_FIFO 80" } else { ", SCHED_OTHER" }
    );
    println!("| transport | p50 | p99 | p99.9 | max | p50 vs UDP (same mode) |");
    println!("|---|---|---|---|---|---|");
    for (i, (name, h)) in rows.iter().enumerate() {
        let udp = &rows[if i < 3 { 0 } else { 3 }].1;
        let us = |v: u64| v as f64 / 1e3;
        println!(
            "| {name} | {:.1} µs | {:.1} µs | {:.1} µs | {:.1} µs | {:.2}× |",
            us(h.value_at_quantile(0.5)),
            us(h.value_at_quantile(0.99)),
            us(h.value_at_quantile(0.999)),
            us(h.max()),
            h.value_at_quantile(0.5) as f64 / udp.value_at_quantile(0.5) as f64
        );
        let file = out.join(format!("{}.hgrm", name.replace([',', ' '], "_").replace("__", "_")));
        std::fs::write(&file, reblend::stats::hgrm::percentile_distribution(h, 1000.0, 5)).unwrap();
    }
    println!("\n.hgrm files (µs): {}", out.display());
}
