//! The FRI-UDP remote's link discipline, in-process on loopback sockets (RELIABILITY.md,
//! "untrusted network on FRI-UDP"): only the configured robot is heard and answered, and a
//! cycle's deadline holds whatever arrives meanwhile.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use reblend::lwr::fri::{CMD_SIZE, Cmd, FriState, MSR_SIZE, Msr};
use reblend::rt::{FriUdpLink, LinkError, RobotLink};

fn socket() -> (UdpSocket, SocketAddr) {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let a = s.local_addr().unwrap();
    (s, a)
}

fn measurement(seq: u32, q: f32) -> [u8; MSR_SIZE] {
    let mut m = Msr::default();
    m.header.send_seq = seq as u16;
    m.state = FriState::Cmd;
    m.msr_jnt_pos = [q; 7];
    m.cmd_jnt_pos = [q; 7];
    let mut out = [0u8; MSR_SIZE];
    m.encode(&mut out);
    out
}

/// A remote bound to a free port, serving the robot at `krc`.
fn remote(krc: SocketAddr, timeout: Duration) -> (FriUdpLink, SocketAddr) {
    let link = FriUdpLink::bind("127.0.0.1:0".parse().unwrap(), krc, timeout).unwrap();
    let addr = link.local_addr().unwrap();
    (link, addr)
}

#[test]
fn a_spoofed_measurement_from_another_sender_is_dropped_and_never_answered() {
    let (robot, robot_addr) = socket();
    let (spoofer, _) = socket();
    let (mut link, addr) = remote(robot_addr, Duration::from_millis(200));
    // The spoofer's valid datagram arrives first (1.0 rad everywhere), then the robot's.
    spoofer.send_to(&measurement(7, 1.0), addr).unwrap();
    robot.send_to(&measurement(1, 0.25), addr).unwrap();
    link.wait_for_measurement().unwrap();
    let mut q = [0.0; 7];
    link.try_measure(&mut q).unwrap();
    assert_eq!(q, [0.25; 7], "the measurement is the robot's, not the spoofer's");
    assert_eq!(link.foreign(), 1);
    link.try_send(&[0.25; 7], 0).unwrap();
    // The answer goes to the robot, answering its sequence number; the spoofer hears nothing.
    let mut buf = [0u8; 2048];
    let (n, from) = robot.recv_from(&mut buf).unwrap();
    assert_eq!((n, from), (CMD_SIZE, addr));
    assert_eq!(Cmd::decode(&buf[..n]).unwrap().header.refl_seq, 1);
    assert!(spoofer.recv_from(&mut buf).is_err(), "the spoofer got an answer");
    // A spoof after the robot's, with the robot silent: still not heard, the cycle is lost.
    spoofer.send_to(&measurement(8, 1.0), addr).unwrap();
    assert_eq!(link.wait_for_measurement(), Err(LinkError::Lost));
    assert_eq!(link.foreign(), 2);
}

/// The robot is gone and a flood arrives — garbage from the robot's own address and valid
/// frames from a stranger: each cycle still ends at its deadline as "lost" while the flood
/// goes on, instead of waiting for as long as anything arrives.
#[test]
fn a_flood_never_holds_a_cycle_past_its_deadline() {
    let (robot, robot_addr) = socket();
    let (stranger, _) = socket();
    let (mut link, addr) = remote(robot_addr, Duration::from_millis(20));
    let flooding = Arc::new(AtomicBool::new(true));
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let flood = {
        let (flooding, stop, sent) = (flooding.clone(), stop.clone(), sent.clone());
        std::thread::spawn(move || {
            let t0 = std::time::Instant::now();
            while t0.elapsed() < Duration::from_secs(3) && !stop.load(Ordering::SeqCst) {
                let _ = robot.send_to(&[0xAB; 16], addr);
                let _ = stranger.send_to(&measurement(1, 1.0), addr);
                sent.fetch_add(2, Ordering::Relaxed);
                std::thread::sleep(Duration::from_micros(50));
            }
            flooding.store(false, Ordering::SeqCst);
        })
    };
    while sent.load(Ordering::Relaxed) < 100 {
        std::thread::yield_now();
    }
    for cycle in 0..5 {
        assert_eq!(link.wait_for_measurement(), Err(LinkError::Lost), "cycle {cycle}");
        assert!(flooding.load(Ordering::SeqCst), "cycle {cycle} ended only when the flood did");
    }
    assert!(link.foreign() > 0 && link.rejected.total() > 0, "both kinds of the flood arrived");
    stop.store(true, Ordering::SeqCst);
    flood.join().unwrap();
    println!(
        "flood: 5 cycles of 20 ms each ended lost; {} datagrams sent, {} from the stranger dropped, {} garbage rejected",
        sent.load(Ordering::Relaxed),
        link.foreign(),
        link.rejected.total()
    );
}
