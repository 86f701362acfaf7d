//! The FRI-UDP remote's link discipline, in-process on loopback sockets (RELIABILITY.md,
//! "untrusted network on FRI-UDP"): only the configured robot is heard and answered, and a
//! cycle's deadline holds whatever arrives meanwhile.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use reblend_lwr::fri::{CMD_SIZE, Cmd, FriState, MSR_SIZE, Msr};
use reblend_rt::{FriUdpLink, LinkError, RobotLink};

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
    m.krl.int[0] = reblend_lwr::fri::request::CMD; // reblend's KRL program acknowledges the grant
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
/// frames from strangers, from three threads as fast as they can send, so the socket never
/// runs dry: each cycle still ends at its deadline as "lost", while the flood goes on.
#[test]
fn a_flood_never_holds_a_cycle_past_its_deadline() {
    let (robot, robot_addr) = socket();
    let timeout = Duration::from_millis(20);
    let (mut link, addr) = remote(robot_addr, timeout);
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let robot = Arc::new(robot);
    let floods: Vec<_> = (0..3)
        .map(|k| {
            let (stop, sent, robot) = (stop.clone(), sent.clone(), robot.clone());
            std::thread::spawn(move || {
                let (stranger, _) = socket();
                let spoof = measurement(1, 1.0);
                let t0 = std::time::Instant::now();
                while t0.elapsed() < Duration::from_secs(10) && !stop.load(Ordering::Relaxed) {
                    let _ = if k == 0 { robot.send_to(&[0xAB; 16], addr) } else { stranger.send_to(&spoof, addr) };
                    sent.fetch_add(1, Ordering::Relaxed);
                }
            })
        })
        .collect();
    while sent.load(Ordering::Relaxed) < 10_000 {
        std::thread::yield_now();
    }
    let mut longest = Duration::ZERO;
    for cycle in 0..5 {
        let t0 = std::time::Instant::now();
        assert_eq!(link.wait_for_measurement(), Err(LinkError::Lost), "cycle {cycle}");
        longest = longest.max(t0.elapsed());
    }
    let during = sent.load(Ordering::Relaxed);
    stop.store(true, Ordering::SeqCst);
    for f in floods {
        f.join().unwrap();
    }
    let total = sent.load(Ordering::Relaxed);
    assert!(total > during, "the flood was still going when the cycles ended");
    assert!(link.foreign() > 0 && link.rejected.total() > 0, "both kinds of the flood arrived");
    // Held for as long as datagrams came, a cycle would have lasted the flood's 10 s.
    assert!(longest < Duration::from_secs(2), "a cycle took {longest:?} (timeout {timeout:?})");
    println!(
        "flood: 5 cycles ended lost, the longest after {longest:?} (timeout 20 ms); {total} datagrams sent, {} from strangers dropped, {} garbage rejected",
        link.foreign(),
        link.rejected.total()
    );
}

/// A transport that always has a datagram ready, and it is garbage: the worst flood, one
/// the socket never runs dry of. The cycle must still end at its deadline (it used to loop
/// for as long as datagrams kept coming: for ever here).
struct EndlessGarbage {
    received: u64,
}

impl reblend_rt::fri_link::FrameTransport for EndlessGarbage {
    fn recv(&mut self, buf: &mut [u8], _deadline_ns: u64) -> Result<usize, reblend_rt::fri_link::RecvError> {
        self.received += 1;
        buf[..16].fill(0xAB);
        Ok(16)
    }
    fn send(&mut self, _frame: &[u8]) -> Result<(), LinkError> {
        Ok(())
    }
    fn timeout_ns(&self) -> u64 {
        5_000_000
    }
}

#[test]
fn endless_garbage_ends_each_cycle_at_its_deadline() {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut link = reblend_rt::FriLink::new(EndlessGarbage { received: 0 });
        let results: Vec<_> = (0..3).map(|_| link.wait_for_measurement()).collect();
        let _ = tx.send((results, link.rejected.total()));
    });
    let (results, rejected) =
        rx.recv_timeout(Duration::from_secs(30)).expect("a cycle never ended: the deadline did not hold");
    assert_eq!(results, vec![Err(LinkError::Lost); 3]);
    assert!(rejected > 3, "{rejected} garbage datagrams rejected");
    println!("endless garbage: 3 cycles of 5 ms ended lost, {rejected} datagrams rejected meanwhile");
}

/// A robot whose measurements arrive one per cycle, numbered as a script says.
struct Numbered {
    seqs: std::collections::VecDeque<u16>,
    pending: Option<u16>,
}

impl reblend_rt::fri_link::FrameTransport for Numbered {
    fn recv(&mut self, buf: &mut [u8], _deadline_ns: u64) -> Result<usize, reblend_rt::fri_link::RecvError> {
        match self.pending.take() {
            Some(seq) => {
                let m = measurement(u32::from(seq), 0.1);
                buf[..MSR_SIZE].copy_from_slice(&m);
                Ok(MSR_SIZE)
            }
            None => Err(reblend_rt::fri_link::RecvError::Empty),
        }
    }
    fn send(&mut self, _frame: &[u8]) -> Result<(), LinkError> {
        Ok(())
    }
    fn timeout_ns(&self) -> u64 {
        1_000_000
    }
}

/// Under robot pacing a measurement the loop never saw is a period that passed unserved:
/// the robot's sequence numbers say how many (the loop then counts them as missed periods
/// and steps their time; it used to count none).
#[test]
fn gaps_in_the_robots_sequence_numbers_are_periods_missed() {
    let seqs = [1, 2, 5, 6, 65535, 0, 40000].into();
    let mut link = reblend_rt::FriLink::new(Numbered { seqs, pending: None });
    let mut missed = Vec::new();
    while link_transport_next(&mut link).is_some() {
        link.wait_for_measurement().unwrap();
        missed.push(link.periods_missed());
    }
    // 5 after 2: 3 and 4 unseen; 65535 after 6 and 40000 after 0: a robot that restarted
    // its count, not a gap; 0 after 65535: the counter wrapped, none unseen.
    assert_eq!(missed, [0, 0, 2, 0, 0, 0, 0]);
}

/// A robot that sends one frame.
struct OneFrame(Option<[u8; MSR_SIZE]>);

impl reblend_rt::fri_link::FrameTransport for OneFrame {
    fn recv(&mut self, buf: &mut [u8], _deadline_ns: u64) -> Result<usize, reblend_rt::fri_link::RecvError> {
        let m = self.0.take().ok_or(reblend_rt::fri_link::RecvError::Empty)?;
        buf[..MSR_SIZE].copy_from_slice(&m);
        Ok(MSR_SIZE)
    }
    fn send(&mut self, _frame: &[u8]) -> Result<(), LinkError> {
        Ok(())
    }
    fn timeout_ns(&self) -> u64 {
        1_000_000
    }
}

/// The robot's declared cycle, which robot pacing steps: f32 on the wire, read to the µs,
/// and only within FRI's 1–100 ms (anything else declares nothing).
#[test]
fn the_robots_sample_time_is_read_from_its_measurement_within_fris_range() {
    // (A non-finite value never gets this far: the decoder rejects the frame.)
    for (sent, read) in
        [(0.001f32, Some(0.001)), (0.002, Some(0.002)), (0.1, Some(0.1)), (0.0, None), (0.5, None), (-0.002, None)]
    {
        let m = Msr { desired_msr_sample_time: sent, ..Default::default() };
        let mut frame = [0u8; MSR_SIZE];
        m.encode(&mut frame);
        let mut link = reblend_rt::FriLink::new(OneFrame(Some(frame)));
        assert_eq!(link.sample_time_s(), None, "no measurement yet");
        link.wait_for_measurement().unwrap();
        assert_eq!(link.sample_time_s(), read, "sent {sent}");
    }
}

fn link_transport_next(link: &mut reblend_rt::FriLink<Numbered>) -> Option<u16> {
    let t = link.transport_mut();
    let seq = t.seqs.pop_front()?;
    t.pending = Some(seq);
    Some(seq)
}

/// The blackboard link (#19) in-process: a robot thread writes measurements on its board
/// and waits for each answer; the remote's FriBoardLink — what reblendd's RT thread runs,
/// with no bridge thread — reads, decodes, answers. After warm-up the remote allocates
/// nothing over 5,000 cycles (the daemon's counter), every measurement is answered with its
/// own sequence number, and a robot that falls silent is a lost link at the timeout.
#[test]
fn the_blackboard_link_answers_every_measurement_without_allocating() {
    use reblend_ipc::board::BoardEnd;
    let instance = format!("t{}-board", std::process::id());
    let stop = Arc::new(AtomicBool::new(false));
    let answered = Arc::new(AtomicU64::new(0));
    let mut link = reblend_rt::board_link::link(&instance, Duration::from_millis(500), Duration::ZERO).unwrap();
    let (s, a, inst) = (stop.clone(), answered.clone(), instance.clone());
    let robot = std::thread::spawn(move || {
        let mut end = BoardEnd::open(&format!("{inst}-robot"), &inst, true).unwrap();
        let mut buf = [0u8; 2048];
        let mut seq = 1u32;
        while !s.load(Ordering::SeqCst) && seq <= 6000 {
            end.send(&measurement(seq, 0.001 * seq as f32));
            // Wait for the answer to this measurement (at most 1 s).
            let deadline = std::time::Instant::now() + Duration::from_secs(1);
            loop {
                if let Some(n) = end.try_recv(&mut buf) {
                    let c = Cmd::decode(&buf[..n]).unwrap();
                    assert_eq!(c.header.refl_seq, seq as u16, "an answer to another measurement");
                    a.fetch_add(1, Ordering::SeqCst);
                    break;
                }
                assert!(std::time::Instant::now() < deadline, "no answer to measurement {seq}");
                end.wait(10_000_000);
            }
            seq += 1;
        }
        // Then silence: the remote must call the link lost.
        while !s.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    let mut q = [0.0; 7];
    let mut cycle = |link: &mut reblend_rt::board_link::FriBoardLink| {
        link.wait_for_measurement().unwrap();
        link.try_measure(&mut q).unwrap();
        link.try_send(&q, 0).unwrap();
    };
    for _ in 0..1000 {
        cycle(&mut link);
    }
    let n = reblend_rt::alloc::count_in(|| {
        for _ in 0..5000 {
            cycle(&mut link);
        }
    });
    assert_eq!(n, 0, "{n} allocations in 5,000 cycles of the blackboard link");
    let t0 = std::time::Instant::now();
    while answered.load(Ordering::SeqCst) < 6000 {
        assert!(t0.elapsed() < Duration::from_secs(5), "the last answer did not arrive");
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(link.wait_for_measurement(), Err(LinkError::Lost), "a silent robot is a lost link");
    stop.store(true, Ordering::SeqCst);
    robot.join().unwrap();
    assert_eq!(link.counters().rejected, 0);
}

/// The blackboard's futex event (`ipc::futex`) loses no frame and wakes a wait once per
/// batch of notifications: a frame written while the reader sleeps wakes it; a frame read
/// without waiting (as a spin reads it) leaves its notification pending, which makes the
/// next wait return at once — and the wait after that sleeps to its timeout. Both ends are
/// threads of one process here; across processes, `fri_e2e::reblendd_drives_lwr_sim_over_the_
/// iceoryx2_blackboard_…` runs lockstep, where every wake-up missed would cost a tick the
/// daemon's 50 ms `robot.timeout`: 12 s of movement would take 10 minutes, not its 40 s.
#[test]
fn the_blackboards_futex_event_wakes_a_sleeping_reader_and_loses_no_frame() {
    use reblend_ipc::board::BoardEnd;
    use std::sync::mpsc;
    let inst = format!("t{}-board-futex", std::process::id());
    let mut remote = BoardEnd::open(&format!("{inst}-remote"), &inst, false).unwrap();
    // The robot's end on its own thread, which writes frame k when told `k` (0: stop), after
    // `delay`, so that the remote is asleep in its wait by then.
    let (tell, told) = mpsc::channel::<(u32, Duration)>();
    let (done, wrote) = mpsc::channel::<()>();
    let robot = {
        let inst = inst.clone();
        std::thread::spawn(move || {
            let mut end = BoardEnd::open(&format!("{inst}-robot"), &inst, true).unwrap();
            done.send(()).unwrap();
            while let Ok((k, delay)) = told.recv() {
                if k == 0 {
                    break;
                }
                std::thread::sleep(delay);
                end.send(&measurement(k, 0.1 * k as f32));
                done.send(()).unwrap();
            }
        })
    };
    wrote.recv().unwrap();
    let mut buf = [0u8; 2048];
    let mut read = |end: &mut BoardEnd| end.try_recv(&mut buf).map(|n| Msr::decode(&buf[..n]).unwrap().header.send_seq);
    const LONG: u64 = 10_000_000_000;
    const SHORT: u64 = 20_000_000;
    assert_eq!(read(&mut remote), None);
    for k in 1..=3 {
        // Written 50 ms into a 10 s wait: the notification wakes the sleeper.
        tell.send((k, Duration::from_millis(50))).unwrap();
        let t = std::time::Instant::now();
        assert!(remote.wait(LONG), "frame {k}'s notification did not wake the wait");
        // Not a timing bound: a wake-up the futex missed would end the wait at its timeout.
        assert!(t.elapsed() < Duration::from_nanos(LONG), "the wait for frame {k} slept to its timeout");
        assert_eq!(read(&mut remote), Some(k as u16), "woken, and frame {k} is on the board");
        wrote.recv().unwrap();
        assert_eq!(read(&mut remote), None);
    }
    // A frame read without waiting: its notification is pending, so the next wait returns
    // at once (true) and takes it; the one after sleeps to its timeout (false).
    tell.send((4, Duration::ZERO)).unwrap();
    wrote.recv().unwrap();
    assert_eq!(read(&mut remote), Some(4));
    assert_eq!(read(&mut remote), None);
    assert!(remote.wait(SHORT), "the pending notification of frame 4 was lost");
    assert_eq!(read(&mut remote), None);
    assert!(!remote.wait(SHORT), "a notification taken once woke a second wait");
    tell.send((0, Duration::ZERO)).unwrap();
    robot.join().unwrap();
}

/// The command carries the controller's motion flag in `$FRI_FRM_INT[15]` (decisions 43, 52):
/// lwr-sim's pouring world starts its clock at the first command that sets it.
#[test]
fn the_command_carries_the_motion_flag_in_the_krl_integers() {
    let (robot, robot_addr) = socket();
    let (mut link, addr) = remote(robot_addr, Duration::from_millis(200));
    let mut buf = [0u8; 2048];
    for (seq, moving) in [(1, false), (2, true), (3, false)] {
        robot.send_to(&measurement(seq, 0.25), addr).unwrap();
        link.wait_for_measurement().unwrap();
        link.set_moving(moving);
        link.try_send(&[0.25; 7], 0).unwrap();
        let (n, _) = robot.recv_from(&mut buf).unwrap();
        let c = Cmd::decode(&buf[..n]).unwrap();
        assert_eq!(c.krl.int[reblend_lwr::fri::MOVING_INT], i32::from(moving), "cycle {seq}");
        assert_eq!(c.krl.int[0], reblend_lwr::fri::request::CMD, "the request stays beside it");
    }
}

/// Each handshake preset: the command carries its request (and Piaggio's strategy), the
/// robot in CMD counts as commanding only with its program's acknowledgement, and a
/// commanding robot gets the setpoint while one without the grant gets its own command back.
#[test]
fn the_configured_handshake_is_written_and_only_an_acknowledged_cmd_is_commanded() {
    use reblend_lwr::fri::{MOVING_INT, Preset};
    for p in Preset::ALL {
        let h = p.handshake();
        let (robot, robot_addr) = socket();
        let (link, addr) = remote(robot_addr, Duration::from_millis(200));
        let mut link = link.with_handshake(h);
        let mut buf = [0u8; 2048];
        let i = h.request_index;
        for (seq, ack) in [(1u32, h.ack.map_or(0, |a| a.init)), (2, h.cmd)] {
            let mut m = Msr::decode(&measurement(seq, 0.25)).unwrap();
            m.krl.int = [0; 16];
            m.krl.int[i] = ack;
            let mut bytes = [0u8; MSR_SIZE];
            m.encode(&mut bytes);
            robot.send_to(&bytes, addr).unwrap();
            link.wait_for_measurement().unwrap();
            let granted = h.ack.is_none() || ack == h.cmd;
            assert_eq!(link.is_commanding(), granted, "{} cycle {seq}", p.name());
            link.set_moving(true);
            link.try_send(&[0.5; 7], 0).unwrap();
            let (n, _) = robot.recv_from(&mut buf).unwrap();
            let c = Cmd::decode(&buf[..n]).unwrap();
            assert_eq!(c.krl.int[i], h.cmd, "{}: the request", p.name());
            assert_eq!(c.krl.int[MOVING_INT], 1);
            if let Some((s, v)) = h.strategy {
                assert_eq!(c.krl.int[s], v, "{}: the strategy", p.name());
            }
            assert_eq!(c.jnt_pos, if granted { [0.5; 7] } else { [0.25; 7] }, "{} cycle {seq}", p.name());
        }
    }
}

/// A robot that ends cleanly and is started again (lwr-sim stopped by SIGINT or SIGTERM)
/// takes the slot its predecessor released; the remote still sees a new peer, so the one
/// notification that connects to the new robot's listener is set aside, and the RT count
/// stays 0. It used to count as the same peer: 167 allocations in the RT count per restart.
#[test]
fn a_robot_restarted_cleanly_on_the_blackboard_costs_the_rt_count_nothing() {
    use reblend_ipc::board::BoardEnd;
    let instance = format!("t{}-board-restart", std::process::id());
    let mut link = reblend_rt::board_link::link(&instance, Duration::from_millis(500), Duration::ZERO).unwrap();
    let robot = |inst: String, from: u32| {
        std::thread::spawn(move || {
            let mut end = BoardEnd::open(&format!("{inst}-robot-{from}"), &inst, true).unwrap();
            let slot = end.slot;
            let mut buf = [0u8; 2048];
            for seq in from..from + 300 {
                end.send(&measurement(seq, 0.001 * seq as f32));
                let deadline = std::time::Instant::now() + Duration::from_secs(2);
                while end.try_recv(&mut buf).is_none() {
                    assert!(std::time::Instant::now() < deadline, "no answer to measurement {seq}");
                    end.wait(10_000_000);
                }
            }
            slot // the end drops here: a clean exit
        })
    };
    let mut q = [0.0; 7];
    let mut cycle = |link: &mut reblend_rt::board_link::FriBoardLink| {
        link.wait_for_measurement().unwrap();
        link.try_measure(&mut q).unwrap();
        link.try_send(&q, 0).unwrap();
    };
    let first = robot(instance.clone(), 1);
    for _ in 0..300 {
        cycle(&mut link);
    }
    let slot = first.join().unwrap();
    let second = robot(instance.clone(), 301);
    let n = reblend_rt::alloc::count_in(|| {
        for _ in 0..300 {
            cycle(&mut link);
        }
    });
    assert_eq!(second.join().unwrap(), slot, "the restarted robot took its predecessor's slot");
    assert_eq!(n, 0, "{n} allocations in the RT count across the clean restart");
    let c = link.counters();
    assert_eq!(c.peers, 2, "the restarted robot is a new peer");
    assert!(c.connect_allocations > 0, "the connecting notifications allocate, set aside");
}

/// A wait that comes back early (so the loop can answer commands) keeps its cycle's
/// deadline: with the robot silent, the early returns end in "lost" at the one timeout the
/// cycle began with, never pushed back by the early returns; a measurement that comes
/// after some of them is taken as this cycle's.
#[test]
fn an_early_return_keeps_the_cycles_deadline() {
    use reblend_sys::monotonic_ns;
    let (robot, robot_addr) = socket();
    let timeout = Duration::from_millis(300);
    let (mut link, addr) = remote(robot_addr, timeout);
    let t0 = monotonic_ns();
    let mut early = 0;
    let end = loop {
        match link.wait_for_measurement_until(monotonic_ns() + 5_000_000) {
            Ok(false) => {
                early += 1;
                // 60 slices fit the timeout: a deadline that moved would never end.
                assert!(early < 1000, "the cycle's deadline moves with each early return");
            }
            other => break other,
        }
    };
    let took_ns = monotonic_ns() - t0;
    assert_eq!(end, Err(LinkError::Lost));
    assert!(early >= 2, "{early} early returns");
    assert!(took_ns >= timeout.as_nanos() as u64, "lost after {took_ns} ns, before the timeout");
    // A new cycle; the robot speaks after a few early returns.
    for k in 0.. {
        match link.wait_for_measurement_until(monotonic_ns() + 1_000_000) {
            Ok(false) if k == 3 => robot.send_to(&measurement(5, 0.5), addr).map(|_| ()).unwrap(),
            Ok(false) => {}
            Ok(true) => break,
            Err(e) => panic!("cycle lost: {e:?}"),
        }
    }
    let mut q = [0.0; 7];
    link.try_measure(&mut q).unwrap();
    assert_eq!(q, [0.5; 7]);
}

/// A peer of a build from before the futex event keeps its boards under iceoryx2's default
/// prefix, where this build's ends never look: both would just time out. The boards are
/// found there and named, and this build's own boards are not taken for them.
#[test]
fn boards_under_iceoryx2s_default_prefix_are_named_as_an_older_build() {
    use iceoryx2::prelude::*;
    use reblend_ipc::board::{BoardEnd, older_build_peer};
    let instance = format!("t{}-older-build", std::process::id());
    assert_eq!(older_build_peer(&instance), None, "nothing on this instance yet");
    let ours = BoardEnd::open(&format!("{instance}-new"), &instance, true).unwrap();
    assert_eq!(older_build_peer(&instance), None, "this build's boards are under its own prefix");
    drop(ours);
    // What an older build made: the measurement board as an `ipc::Service` blackboard.
    let node = reblend_ipc::node(&format!("{instance}-old")).unwrap();
    let names = reblend_ipc::ServiceNames::new(&instance);
    let name: ServiceName = names.robot_msr_board.as_str().try_into().unwrap();
    let board = node.service_builder(&name).blackboard_creator::<u64>().add::<u64>(0, 0).create().unwrap();
    let said = older_build_peer(&instance).expect("the older build's board is found");
    assert!(said.contains(&instance) && said.contains("iox2_") && said.contains("rbx2_"), "{said}");
    drop(board);
    assert_eq!(older_build_peer(&instance), None, "gone with its service");
}
