//! The FRI-UDP robot link: reblendd as the FRI *remote* of a KUKA controller (or lwr-sim).
//! The robot is the clock master: [`RobotLink::wait_for_measurement`] blocks on the socket
//! for its next 916-byte measurement (`pacing = "robot"`), and every measurement gets one
//! 376-byte answer: the setpoint while the robot is in CMD, the mirrored KRL command
//! (`cmdJntPos + cmdJntPosFriOffset`) otherwise. Command mode is requested through
//! `$FRI_FRM_INT[1]` (see [`crate::lwr::sim`] for the emulated KRL side). The receive path
//! allocates nothing: fixed buffers, a read timeout set once.

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use crate::lwr::fri::{self, Cmd, FriState, Msr};
use crate::lwr::sim::request;
use crate::rt::{LinkError, RobotLink};

/// FRI-UDP link state.
pub struct FriUdpLink {
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    last: Option<Msr>,
    fresh: bool,
    buf: [u8; 2048],
    out: [u8; fri::CMD_SIZE],
    seq: u16,
    request: i32,
    /// Datagrams rejected by the decoder, by reason.
    pub rejected: fri::RejectCounts,
    /// Measurements received.
    pub received: u64,
}

impl FriUdpLink {
    /// Binds `addr` (e.g. 127.0.0.1:49938) and waits at most `timeout` per measurement.
    pub fn bind(addr: SocketAddr, timeout: Duration) -> std::io::Result<Self> {
        let sock = UdpSocket::bind(addr)?;
        sock.set_read_timeout(Some(timeout.max(Duration::from_micros(100))))?;
        Ok(Self {
            sock,
            peer: None,
            last: None,
            fresh: false,
            buf: [0; 2048],
            out: [0; fri::CMD_SIZE],
            seq: 0,
            request: request::CMD,
            rejected: fri::RejectCounts::default(),
            received: 0,
        })
    }

    /// The local address (useful with port 0).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.sock.local_addr()
    }

    /// The last measurement.
    pub fn last(&self) -> Option<&Msr> {
        self.last.as_ref()
    }

    fn answer(&mut self, setpoint: Option<&[f64]>) -> Result<(), LinkError> {
        let (Some(m), Some(peer)) = (self.last.as_ref(), self.peer) else { return Err(LinkError::Lost) };
        self.seq = self.seq.wrapping_add(1);
        let mut c =
            Cmd { header: fri::Header { send_seq: self.seq, refl_seq: m.header.send_seq }, ..Default::default() };
        c.krl.int[0] = self.request;
        for j in 0..fri::JOINTS {
            c.jnt_pos[j] = match (m.state, setpoint) {
                (FriState::Cmd, Some(s)) if j < s.len() => s[j] as f32,
                _ => m.cmd_jnt_pos[j] + m.cmd_jnt_pos_fri_offset[j],
            };
        }
        c.encode(&mut self.out);
        self.sock.send_to(&self.out, peer).map(|_| ()).map_err(|_| LinkError::Io)
    }
}

impl RobotLink for FriUdpLink {
    fn dofs(&self) -> usize {
        fri::JOINTS
    }

    fn wait_for_measurement(&mut self) -> Result<(), LinkError> {
        self.fresh = false;
        loop {
            match self.sock.recv_from(&mut self.buf) {
                Ok((n, from)) => match Msr::decode(&self.buf[..n]) {
                    Ok(m) => {
                        self.last = Some(m);
                        self.peer = Some(from);
                        self.fresh = true;
                        self.received += 1;
                        return Ok(());
                    }
                    Err(e) => self.rejected.count(e), // keep waiting for a good one
                },
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                    return Err(LinkError::Lost);
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(_) => return Err(LinkError::Io),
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
        self.last.as_ref().is_some_and(|m| m.state == FriState::Cmd)
    }

    fn release(&mut self) {
        // friStop: ask for monitor mode in the answer to the next measurements.
        self.request = request::MON;
        for _ in 0..20 {
            if self.wait_for_measurement().is_ok() {
                let _ = self.answer(None);
                if !self.is_commanding() {
                    break;
                }
            }
        }
    }
}
