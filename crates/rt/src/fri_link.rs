//! The FRI robot link: reblendd as the FRI *remote* of a KUKA controller (or lwr-sim).
//!
//! The robot is the clock master: [`RobotLink::wait_for_measurement`] blocks for its next
//! 916-byte measurement (`pacing = "robot"`), and every measurement gets one 376-byte answer:
//! the setpoint while the robot is in CMD, the mirrored KRL command
//! (`cmdJntPos + cmdJntPosFriOffset`) otherwise. Command mode is requested through a KRL
//! integer, as the configured [`Handshake`] says (reblend's own by default:
//! `$FRI_FRM_INT[1]`; the KRC's KRL program, or the simulator crate's emulation of it,
//! calls `friStart`), and the robot counts as commanding only in CMD with its program's
//! acknowledgement, if the convention has one.
//!
//! The FRI semantics live once, in [`FriLink`]; how the bytes travel is a [`FrameTransport`]:
//! UDP datagrams ([`UdpTransport`], the real robot's wire) or iceoryx2 blackboard entries
//! ([`crate::board_link`], the same bytes as payload). Both decode with the same codec,
//! so both validate the same way. The RT-thread side of either allocates nothing: fixed
//! buffers, `ppoll` for the timeout (nanosecond resolution; `SO_RCVTIMEO` rounds up to the
//! kernel tick).

use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Duration;

use crate::controller::LinkCounters;
use crate::{LinkError, RobotLink};
use reblend_lwr::fri::{self, Cmd, FriState, Handshake, Msr};
use reblend_sys::{monotonic_ns, wait_readable};

/// Why a frame did not arrive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecvError {
    /// Nothing within the timeout (or, non-blocking, nothing pending).
    Empty,
    /// The transport failed.
    Io,
}

/// Moves FRI frames between the remote and the robot. Implementations used on the RT
/// thread allocate nothing and never wait past the deadline they are given.
pub trait FrameTransport {
    /// Receives one frame into `buf`, returning its length, waiting at most until
    /// `deadline_ns` (CLOCK_MONOTONIC; a deadline already past: only what is pending).
    /// [`RecvError::Empty`] when nothing came by then. Whatever arrives meanwhile — frames
    /// from a stranger, garbage — never moves the deadline.
    fn recv(&mut self, buf: &mut [u8], deadline_ns: u64) -> Result<usize, RecvError>;
    /// Sends one frame to the robot.
    fn send(&mut self, frame: &[u8]) -> Result<(), LinkError>;
    /// How long the remote waits for a measurement per cycle (`robot.timeout`) \[ns\].
    fn timeout_ns(&self) -> u64;
    /// Frames dropped because they were not the robot's (see [`LinkCounters::foreign`]).
    fn foreign(&self) -> u64 {
        0
    }
    /// Peers heard from and allocations set aside for connecting to them (see
    /// [`LinkCounters::peers`]); none but the blackboard link's.
    fn peers(&self) -> (u64, u64) {
        (0, 0)
    }
}

/// The same robot: the same port and IP, an IPv4 address and its IPv4-mapped IPv6 form
/// alike (a socket bound to `[::]` reports the mapped form).
fn same_peer(a: SocketAddr, b: SocketAddr) -> bool {
    a.port() == b.port() && a.ip().to_canonical() == b.ip().to_canonical()
}

/// FRI over UDP datagrams (the real KRC's wire): a non-blocking socket and `ppoll`. It
/// talks to one configured robot (`robot.krc_address`) only: datagrams from any other
/// sender are counted ([`UdpTransport::foreign`]) and dropped, and answers always go to
/// the robot, never to whoever sent last.
pub struct UdpTransport {
    sock: UdpSocket,
    krc: SocketAddr,
    timeout_ns: u64,
    /// Datagrams from a sender other than the robot (dropped).
    pub foreign: u64,
}

impl UdpTransport {
    /// Binds `addr` (e.g. 127.0.0.1:49938) to talk to the robot at `krc`; a cycle waits at
    /// most `timeout` for its measurement.
    /// A socket [`reserve`]d for `addr` is taken instead of binding again.
    pub fn bind(addr: SocketAddr, krc: SocketAddr, timeout: Duration) -> std::io::Result<Self> {
        let sock = match take_reserved(addr) {
            Some(sock) => sock,
            None => UdpSocket::bind(addr)?,
        };
        sock.set_nonblocking(true)?;
        Ok(Self { sock, krc, timeout_ns: timeout.max(Duration::from_micros(100)).as_nanos() as u64, foreign: 0 })
    }
}

/// Sockets bound by [`reserve`] until a [`UdpTransport::bind`] of the same address takes them.
static RESERVED: std::sync::Mutex<Vec<(SocketAddr, UdpSocket)>> = std::sync::Mutex::new(Vec::new());

/// Binds the FRI socket `addr` now, at the start of the process, and keeps it for the
/// [`UdpTransport::bind`] of the same address (the RT thread's, later): nobody can bind it
/// between the start and the link. An address in use is an error that says who holds it
/// (uid and process, from `/proc/net/udp*` and `/proc/*/fd`) and what to check.
pub fn reserve(addr: SocketAddr) -> Result<(), String> {
    match UdpSocket::bind(addr) {
        Ok(sock) => {
            RESERVED.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push((addr, sock));
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => {
            let holders = port_holders(addr.port());
            let held = if holders.is_empty() {
                "by a process this one cannot see".to_string()
            } else {
                format!("by {}", holders.join("; "))
            };
            Err(format!(
                "binding the FRI socket {addr} (robot.fri_address): {e}: the port is held {held}. Whoever holds it \
                 receives the robot's measurements and may answer them. Stop that process (`ss -ulpn 'sport = :{port}'` \
                 shows it), check that no other reblendd, lwr-sim (fri.bind) or KRC tool uses this port, and prefer a \
                 privileged port (< 1024) that no user can take",
                port = addr.port()
            ))
        }
        Err(e) => Err(format!("binding the FRI socket {addr} (robot.fri_address): {e}")),
    }
}

fn take_reserved(addr: SocketAddr) -> Option<UdpSocket> {
    let mut reserved = RESERVED.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let i = reserved.iter().position(|(a, _)| *a == addr)?;
    Some(reserved.swap_remove(i).1)
}

/// Who holds a UDP socket on local port `port`: `uid N (name), pid P (comm)` per socket
/// found in `/proc/net/udp` and `/proc/net/udp6` (the pid only when this process may read
/// the holder's `/proc/P/fd`, as root may).
pub fn port_holders(port: u16) -> Vec<String> {
    let mut sockets: Vec<(String, u32, u64)> = Vec::new(); // (local address, uid, inode)
    for table in ["/proc/net/udp", "/proc/net/udp6"] {
        let Ok(text) = std::fs::read_to_string(table) else { continue };
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            let (Some(local), Some(uid), Some(inode)) = (f.get(1), f.get(7), f.get(9)) else { continue };
            let Some(p) = local.rsplit(':').next().and_then(|p| u16::from_str_radix(p, 16).ok()) else { continue };
            if p == port
                && let (Ok(uid), Ok(inode)) = (uid.parse(), inode.parse())
            {
                sockets.push((local.to_string(), uid, inode));
            }
        }
    }
    sockets
        .iter()
        .map(|(_, uid, inode)| {
            let mut who = format!("uid {uid}");
            if let Some(name) = user_name(*uid) {
                who.push_str(&format!(" ({name})"));
            }
            for (pid, comm) in socket_owners(*inode) {
                who.push_str(&format!(", pid {pid} ({comm})"));
            }
            who
        })
        .collect()
}

/// The processes with a descriptor on socket `inode`.
fn socket_owners(inode: u64) -> Vec<(u32, String)> {
    let want = format!("socket:[{inode}]");
    let mut out = Vec::new();
    let Ok(procs) = std::fs::read_dir("/proc") else { return out };
    for entry in procs.flatten() {
        let Some(pid) = entry.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else { continue };
        let Ok(fds) = std::fs::read_dir(entry.path().join("fd")) else { continue };
        if fds.flatten().any(|fd| std::fs::read_link(fd.path()).is_ok_and(|l| l.as_os_str() == want.as_str())) {
            let comm = std::fs::read_to_string(entry.path().join("comm")).unwrap_or_default();
            out.push((pid, comm.trim().to_string()));
        }
    }
    out
}

/// The name of `uid` in /etc/passwd.
fn user_name(uid: u32) -> Option<String> {
    let passwd = std::fs::read_to_string("/etc/passwd").ok()?;
    passwd.lines().find_map(|l| {
        let mut f = l.split(':');
        let name = f.next()?;
        (f.nth(1)?.parse::<u32>().ok()? == uid).then(|| name.to_string())
    })
}

impl FrameTransport for UdpTransport {
    fn recv(&mut self, buf: &mut [u8], deadline_ns: u64) -> Result<usize, RecvError> {
        loop {
            match self.sock.recv_from(buf) {
                Ok((n, from)) if same_peer(from, self.krc) => return Ok(n),
                Ok(_) => {
                    // A stranger: dropped. The deadline stands, also while they keep coming.
                    self.foreign += 1;
                    if monotonic_ns() >= deadline_ns {
                        return Err(RecvError::Empty);
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    let now = monotonic_ns();
                    if now >= deadline_ns {
                        return Err(RecvError::Empty);
                    }
                    wait_readable(self.sock.as_raw_fd(), deadline_ns - now);
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(_) => return Err(RecvError::Io),
            }
        }
    }

    fn send(&mut self, frame: &[u8]) -> Result<(), LinkError> {
        self.sock.send_to(frame, self.krc).map(|_| ()).map_err(|_| LinkError::Io)
    }

    fn timeout_ns(&self) -> u64 {
        self.timeout_ns
    }

    fn foreign(&self) -> u64 {
        self.foreign
    }
}

/// Measurements drained after a late wake-up, at most (the robot sends one per cycle).
const MAX_DRAIN: usize = 8;

/// The FRI remote over any transport.
pub struct FriLink<T: FrameTransport> {
    transport: T,
    last: Option<Msr>,
    fresh: bool,
    buf: [u8; 2048],
    out: [u8; fri::CMD_SIZE],
    seq: u16,
    /// The convention with the robot's KRL program.
    handshake: Handshake,
    /// Asking for monitor mode ([`RobotLink::release`]).
    releasing: bool,
    /// Frames rejected by the decoder, by reason.
    pub rejected: fri::RejectCounts,
    /// Measurements received (and decoded).
    pub received: u64,
    /// Measurements skipped because a newer one was already waiting (the answer goes to
    /// the newest: an answer to an old one would arrive after its cycle anyway).
    pub skipped: u64,
    /// The sequence number of the last cycle's measurement.
    prev_seq: Option<u16>,
    /// Measurements between the last cycle's and this one's (see `periods_missed`).
    gap: u64,
    /// The controller executes a movement (sent as [`fri::MOVING_INT`]).
    moving: bool,
    /// The deadline of the measurement waited for \[ns\] (0: no wait in progress).
    cycle_deadline_ns: u64,
}

/// The FRI remote over UDP.
pub type FriUdpLink = FriLink<UdpTransport>;

impl FriLink<UdpTransport> {
    /// Binds `addr` (e.g. 127.0.0.1:49938) to serve the robot at `krc`, waiting at most
    /// `timeout` per measurement.
    pub fn bind(addr: SocketAddr, krc: SocketAddr, timeout: Duration) -> std::io::Result<Self> {
        Ok(Self::new(UdpTransport::bind(addr, krc, timeout)?))
    }

    /// Datagrams dropped because they came from another sender than the robot.
    pub fn foreign(&self) -> u64 {
        self.transport.foreign
    }

    /// The local address (useful with port 0).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.transport.sock.local_addr()
    }
}

impl<T: FrameTransport> FriLink<T> {
    /// A remote on `transport`, asking for command mode.
    pub fn new(transport: T) -> Self {
        Self {
            transport,
            last: None,
            fresh: false,
            buf: [0; 2048],
            out: [0; fri::CMD_SIZE],
            seq: 0,
            handshake: Handshake::default(),
            releasing: false,
            rejected: fri::RejectCounts::default(),
            received: 0,
            skipped: 0,
            prev_seq: None,
            gap: 0,
            moving: false,
            cycle_deadline_ns: 0,
        }
    }

    /// The same remote, speaking `handshake` with the robot's KRL program (checked by the
    /// configuration: [`Handshake::check`]).
    pub fn with_handshake(mut self, handshake: Handshake) -> Self {
        self.handshake = handshake;
        self
    }

    /// The transport (its counters; a test's scripted one).
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    /// The last measurement.
    pub fn last(&self) -> Option<&Msr> {
        self.last.as_ref()
    }

    /// Receives and decodes one measurement by `deadline_ns`; bad frames are counted and
    /// skipped, and do not move the deadline.
    fn take(&mut self, deadline_ns: u64) -> Result<(), RecvError> {
        loop {
            let n = self.transport.recv(&mut self.buf, deadline_ns)?;
            match Msr::decode(&self.buf[..n]) {
                Ok(m) => {
                    if self.fresh {
                        self.skipped += 1;
                    }
                    self.last = Some(m);
                    self.fresh = true;
                    self.received += 1;
                    return Ok(());
                }
                Err(e) => {
                    // Keep waiting for a good one, until the cycle's deadline.
                    self.rejected.count(e);
                    if monotonic_ns() >= deadline_ns {
                        return Err(RecvError::Empty);
                    }
                }
            }
        }
    }

    fn answer(&mut self, setpoint: Option<&[f64]>) -> Result<(), LinkError> {
        // Mirrored unless commanding with the drives on (facts §2.3; decisions 0052, 0053).
        let commanding = self.is_commanding() && self.drives_on();
        let Some(m) = self.last.as_ref() else { return Err(LinkError::Lost) };
        self.seq = self.seq.wrapping_add(1);
        let mut c =
            Cmd { header: fri::Header { send_seq: self.seq, refl_seq: m.header.send_seq }, ..Default::default() };
        let request = self.handshake.remote_request(!self.releasing, m.state, &m.krl);
        self.handshake.write(&mut c.krl, request);
        c.krl.int[fri::MOVING_INT] = i32::from(self.moving);
        for j in 0..fri::JOINTS {
            c.jnt_pos[j] = match (commanding, setpoint) {
                (true, Some(s)) if j < s.len() => s[j] as f32,
                _ => m.cmd_jnt_pos[j] + m.cmd_jnt_pos_fri_offset[j],
            };
        }
        c.krl.set_stamp(monotonic_ns());
        c.encode(&mut self.out);
        self.transport.send(&self.out)
    }
}

impl<T: FrameTransport> RobotLink for FriLink<T> {
    fn dofs(&self) -> usize {
        fri::JOINTS
    }

    fn wait_for_measurement(&mut self) -> Result<(), LinkError> {
        while !self.wait_for_measurement_until(u64::MAX)? {}
        Ok(())
    }

    fn wait_for_measurement_until(&mut self, until_ns: u64) -> Result<bool, LinkError> {
        if self.cycle_deadline_ns == 0 {
            self.fresh = false;
            // One deadline per cycle, whatever arrives meanwhile and however often the
            // wait returns early: a robot that stops sending valid frames is lost within
            // `robot.timeout`, even under a flood of garbage.
            self.cycle_deadline_ns = monotonic_ns() + self.transport.timeout_ns();
        }
        let deadline = self.cycle_deadline_ns;
        match self.take(deadline.min(until_ns)) {
            Ok(()) => {
                self.cycle_deadline_ns = 0;
                // Answer the newest: drain what queued up while we were late (a few at most:
                // a flood must not hold the thread here either).
                for _ in 0..MAX_DRAIN {
                    if self.take(0).is_err() {
                        break;
                    }
                }
                // The robot numbers its measurements: a jump says how many cycles went by
                // unseen (a large one is a robot that restarted its count, not a gap).
                if let Some(m) = &self.last {
                    let seq = m.header.send_seq;
                    let gap = self.prev_seq.map_or(0, |p| u64::from(seq.wrapping_sub(p).wrapping_sub(1)));
                    self.gap = if gap < 1000 { gap } else { 0 };
                    self.prev_seq = Some(seq);
                }
                Ok(true)
            }
            Err(RecvError::Empty) if monotonic_ns() < deadline => Ok(false),
            Err(RecvError::Empty) => {
                self.cycle_deadline_ns = 0;
                Err(LinkError::Lost)
            }
            Err(RecvError::Io) => {
                self.cycle_deadline_ns = 0;
                Err(LinkError::Io)
            }
        }
    }

    fn try_measure(&mut self, q: &mut [f64]) -> Result<(), LinkError> {
        match (&self.last, self.fresh) {
            (Some(m), true) => {
                for (o, v) in q.iter_mut().zip(&m.msr_jnt_pos) {
                    *o = f64::from(*v);
                }
                Ok(())
            }
            _ => Err(LinkError::Lost),
        }
    }

    fn try_send(&mut self, setpoint: &[f64], _now_ns: u64) -> Result<(), LinkError> {
        if !self.fresh {
            return Err(LinkError::Lost); // one answer per measurement, never unsolicited
        }
        self.fresh = false;
        self.answer(Some(setpoint))
    }

    fn is_commanding(&self) -> bool {
        self.last.as_ref().is_some_and(|m| m.state == FriState::Cmd && self.handshake.granted(&m.krl))
    }

    fn set_moving(&mut self, moving: bool) {
        self.moving = moving;
    }

    fn drives_on(&self) -> bool {
        // Any drive bit: KUKA's sample remote and the other sources test `power != 0`
        // (a simulator of the facts doc's reports 1, not 0x7F, for all on).
        self.last.as_ref().is_none_or(|m| m.power != 0)
    }

    fn measurement_age_ns(&self, now_ns: u64) -> Option<u64> {
        self.last.as_ref()?.krl.stamp_age_ns(now_ns)
    }

    fn sample_time_s(&self) -> Option<f64> {
        // f32 on the wire (0.001 arrives as 0.0010000000475): to the µs, FRI's resolution.
        let t = (f64::from(self.last.as_ref()?.desired_msr_sample_time) * 1e6).round() / 1e6;
        (0.001..=0.1).contains(&t).then_some(t)
    }

    fn periods_missed(&self) -> u64 {
        self.gap
    }

    fn counters(&self) -> LinkCounters {
        let (peers, connect_allocations) = self.transport.peers();
        LinkCounters {
            received: self.received,
            skipped: self.skipped,
            rejected: self.rejected.total(),
            foreign: self.transport.foreign(),
            peers,
            connect_allocations,
        }
    }

    fn release(&mut self) {
        // friStop: ask for monitor mode in the answer to the next measurements.
        self.releasing = true;
        // A robot silent for two whole timeouts in a row is gone: nobody to ask (20
        // timeouts would hold a shutdown for 20 s at robot.timeout = 1 s). One late
        // cycle is not enough to leave a real KRC in command mode without its remote.
        let mut lost = 0;
        for _ in 0..20 {
            if self.wait_for_measurement().is_err() {
                lost += 1;
                if lost == 2 {
                    break;
                }
                continue;
            }
            lost = 0;
            let _ = self.answer(None);
            if !self.is_commanding() {
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reserved FRI socket is the one the link takes later (no second bind to race), and
    /// an address in use is refused naming who holds it.
    #[test]
    fn a_reserved_socket_is_taken_by_the_link_and_a_held_port_names_its_holder() {
        let probe = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = probe.local_addr().unwrap();
        drop(probe);
        reserve(addr).unwrap();
        // Reserved: anybody else's bind of it fails now.
        assert!(UdpSocket::bind(addr).is_err());
        let krc: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let link = FriUdpLink::bind(addr, krc, Duration::from_millis(10)).unwrap();
        assert_eq!(link.local_addr().unwrap(), addr);
        // Held by this process's link: a second reservation says so.
        let e = reserve(addr).unwrap_err();
        let me = format!("pid {}", std::process::id());
        assert!(e.contains(&addr.to_string()) && e.contains("held by uid ") && e.contains(&me), "{e}");
        assert!(e.contains("privileged port"), "{e}");
    }
}
