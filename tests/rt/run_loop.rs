//! `rt::run_loop`, the loop the daemon's RT thread runs, driven in-process with a loopback
//! robot: commands in at tick boundaries with their replies (and the reply event), env
//! updates applied, telemetry and statistics samples out, a clean stop on shutdown — and
//! the allocation counter armed from the first tick (`warmup_ticks = 0`) counting 0, with
//! a recording on for part of the run.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use reblend_config::daemon::Pacing;
use reblend_ipc::{ControllerState, EnvUpdate, Telemetry};
use reblend_lwr::limits::JointLimits;
use reblend_maths::blend::WeightFilter;
use reblend_rt::{
    Controller, ControllerParams, Garbage, LoopPorts, LoopSettings, LoopbackLink, PreparedPolicy, RecordEvent,
    RecordPorts, RtCommand, RtReply, TickSample, run_loop,
};
use reblend_sim::tasks::reach_standin;
use reblend_sys::EventFd;

/// The `RobotLink` methods a test robot passes to its `inner` loopback unchanged (with
/// `try_send`, that one too).
macro_rules! pass_to_inner {
    () => {
        fn dofs(&self) -> usize {
            self.inner.dofs()
        }
        fn try_measure(&mut self, q: &mut [f64]) -> Result<(), reblend_rt::LinkError> {
            self.inner.try_measure(q)
        }
    };
    (try_send) => {
        pass_to_inner!();
        fn try_send(&mut self, s: &[f64], now: u64) -> Result<(), reblend_rt::LinkError> {
            self.inner.try_send(s, now)
        }
    };
}

struct Ends {
    commands: rtrb::Producer<(u64, RtCommand)>,
    seq: u64,
    replies: rtrb::Consumer<RtReply>,
    reply_ready: Arc<EventFd>,
    garbage: rtrb::Consumer<Garbage>,
    samples: rtrb::Consumer<TickSample>,
    telemetry: rtrb::Consumer<Telemetry>,
    telemetry_ready: Arc<EventFd>,
    env: rtrb::Producer<EnvUpdate>,
    record_on: Arc<AtomicBool>,
    record: rtrb::Consumer<RecordEvent>,
    record_lost: Arc<AtomicU64>,
}

fn ports() -> (LoopPorts, Ends) {
    let (cmd_tx, cmd_rx) = rtrb::RingBuffer::new(8);
    let (rep_tx, rep_rx) = rtrb::RingBuffer::new(8);
    let (g_tx, g_rx) = rtrb::RingBuffer::new(8);
    let (s_tx, s_rx) = rtrb::RingBuffer::new(1 << 14);
    let (t_tx, t_rx) = rtrb::RingBuffer::new(1024);
    let (e_tx, e_rx) = rtrb::RingBuffer::new(64);
    let (r_tx, r_rx) = rtrb::RingBuffer::new(4096);
    let (on, lost) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicU64::new(0)));
    let ready = Arc::new(EventFd::new().unwrap());
    let tel_ready = Arc::new(EventFd::new().unwrap());
    let loop_ports = LoopPorts {
        commands: cmd_rx,
        replies: rep_tx,
        reply_ready: ready.clone(),
        garbage: g_tx,
        samples: s_tx,
        telemetry: t_tx,
        telemetry_ready: tel_ready.clone(),
        env: e_rx,
        env_dropped: Arc::new(std::sync::atomic::AtomicU64::new(0)),
        heartbeat: Arc::new(std::sync::atomic::AtomicU64::new(0)),
        record: Some(RecordPorts { on: on.clone(), events: r_tx, lost: lost.clone() }),
    };
    let ends = Ends {
        commands: cmd_tx,
        replies: rep_rx,
        reply_ready: ready,
        garbage: g_rx,
        samples: s_rx,
        telemetry: t_rx,
        telemetry_ready: tel_ready,
        env: e_tx,
        seq: 0,
        record_on: on,
        record: r_rx,
        record_lost: lost,
    };
    (loop_ports, ends)
}

/// Paced by the robot at a 1 ms period, the allocation counter armed from the first tick.
fn robot_paced() -> LoopSettings {
    LoopSettings {
        pacing: Pacing::Robot,
        period_ns: 1_000_000,
        warmup_ticks: 0,
        telemetry_every: 10,
        stop_within_s: 0.1,
    }
}

/// The controller of the tests that need no model: LWR 4+ limits with 5 rad/s² of
/// acceleration, the first-order filter.
fn plain_params() -> ControllerParams {
    ControllerParams { limits: JointLimits::lwr4(5.0), start_blend: 1.0, filter: WeightFilter::First }
}

/// Sends a command and waits on the reply event (as the daemon's command thread does).
fn call(e: &mut Ends, cmd: RtCommand) -> RtReply {
    e.seq += 1;
    assert!(e.commands.push((e.seq, cmd)).is_ok());
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Ok(r) = e.replies.pop() {
            assert_eq!(r.seq, e.seq, "the reply answers this command");
            return r;
        }
        assert!(Instant::now() < deadline, "no reply from the loop");
        e.reply_ready.wait(100_000_000);
    }
}

/// The reaching stand-in swapped into a timer-paced loop on its own thread (1 ms, the
/// allocation counter armed from the first tick, loopback robot at home): the loop's ends,
/// its shutdown flag, and the thread, which returns the final telemetry and its own
/// allocation count.
fn reach_loop() -> (Ends, Arc<AtomicBool>, std::thread::JoinHandle<(Telemetry, u64)>) {
    reach_loop_on(LoopbackLink::new)
}

/// The reaching stand-in with its metric, as [`reach_loop`] runs it.
/// As [`reach_loop`], on the robot `robot` makes from the home pose.
fn reach_loop_on<R: reblend_rt::RobotLink + 'static>(
    robot: impl FnOnce(&[f64]) -> R + Send + 'static,
) -> (Ends, Arc<AtomicBool>, std::thread::JoinHandle<(Telemetry, u64)>) {
    let m = crate::standin_model();
    let prepared = PreparedPolicy::from_model(&m, WeightFilter::Second).unwrap();
    let home: Vec<f64> = reach_standin::HOME_DEG.iter().map(|d| d.to_radians()).collect();
    let (mut loop_ports, mut e) = ports();
    let shutdown = Arc::new(AtomicBool::new(false));
    let settings = LoopSettings {
        pacing: Pacing::Timer,
        period_ns: 1_000_000,
        warmup_ticks: 0,
        telemetry_every: 10,
        stop_within_s: 2.0,
    };
    let rt = {
        let shutdown = shutdown.clone();
        std::thread::spawn(move || {
            let params = ControllerParams {
                limits: JointLimits::lwr4(300f64.to_radians()),
                start_blend: 1.0,
                filter: WeightFilter::Second,
            };
            let mut ctl = Controller::new(7, params);
            let mut robot = robot(&home);
            run_loop(&mut ctl, &mut robot, &mut loop_ports, &settings, &shutdown);
            // This thread's own count (the telemetry's is process-wide, and other tests of
            // this binary allocate on purpose while watched).
            (*ctl.telemetry(), reblend_rt::alloc::this_thread_allocations())
        })
    };
    // The model goes in as a prepared object; the (absent) old one would come back as garbage.
    let r = call(&mut e, RtCommand::Swap(Box::new(prepared)));
    assert_eq!(r.result, Ok("model swapped in"));
    (e, shutdown, rt)
}

/// Sends env state `q` and waits until the loop has applied it.
fn apply_env(e: &mut Ends, q: &[f64]) {
    assert!(e.env.push(EnvUpdate::new(0, 1, q)).is_ok());
    let deadline = Instant::now() + Duration::from_secs(10);
    while call(e, RtCommand::Status).status.env_applied == 0 {
        assert!(Instant::now() < deadline, "the update was never applied");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn the_loop_applies_commands_and_updates_publishes_and_stops_without_allocating() {
    let (mut e, shutdown, rt) = reach_loop();
    assert_eq!(call(&mut e, RtCommand::Start).result, Err(reblend_rt::Refusal::NoEnvState));
    apply_env(&mut e, &[0.8, 0.6]);
    e.record_on.store(true, Ordering::Release);
    let r = call(&mut e, RtCommand::Start);
    assert_eq!(r.result, Ok("running"));
    std::thread::sleep(Duration::from_millis(300));
    e.record_on.store(false, Ordering::Release);
    let moving = call(&mut e, RtCommand::Status).status;
    assert_eq!(moving.state, ControllerState::Running as u32);
    assert!(moving.phase > 0.0 && moving.tick > 300 / 2, "phase {} after {} ticks", moving.phase, moving.tick);
    shutdown.store(true, Ordering::SeqCst);
    let (end, allocations) = rt.join().unwrap();
    // Shutdown stopped the movement and braked to a hold before leaving.
    assert_eq!(end.state, ControllerState::Ready as u32, "state {}", end.state);
    assert_eq!(end.env_received, 1);
    assert_eq!(allocations, 0, "the loop allocated with the counter armed from its first tick");
    // One statistics sample per tick; a telemetry snapshot every 10 ticks.
    let samples = e.samples.slots();
    let snapshots = e.telemetry.slots();
    assert_eq!(samples as u64, end.tick);
    assert_eq!(snapshots as u64, end.tick / 10);
    // Each snapshot signalled the telemetry thread's event once (it sleeps on it).
    assert_eq!(e.telemetry_ready.take(), snapshots as u64, "one signal per snapshot");
    assert!(e.garbage.pop().is_err(), "nothing was replaced");
    // The recording: Begin, the start command, ticks, End, in that order, none lost.
    let mut events = Vec::new();
    while let Ok(ev) = e.record.pop() {
        events.push(ev);
    }
    assert_eq!(e.record_lost.load(Ordering::Relaxed), 0);
    assert!(matches!(events.first(), Some(RecordEvent::Begin { .. })), "{:?}", events.first());
    assert!(matches!(events.last(), Some(RecordEvent::End { .. })));
    let started = events.iter().position(|ev| matches!(ev, RecordEvent::Command { ok: true, .. })).unwrap();
    let ticks = events.iter().filter(|ev| matches!(ev, RecordEvent::Tick { .. })).count();
    assert!(started < 3 && ticks > 100, "start at {started}, {ticks} ticks");
}

/// A robot link that allocates once, on the first send.
struct AllocatesOnce {
    inner: LoopbackLink,
    done: bool,
}

impl reblend_rt::RobotLink for AllocatesOnce {
    pass_to_inner!();
    fn try_send(&mut self, s: &[f64], now: u64) -> Result<(), reblend_rt::LinkError> {
        if !self.done {
            self.done = true;
            std::hint::black_box(vec![0u8; 64]);
        }
        self.inner.try_send(s, now)
    }
}

/// `loop.warmup_ticks = 0` must mean "counted from the first tick", not "never counted"
/// (the counter was armed when the tick count *equalled* the warm-up, and it starts at 1,
/// so with 0 it never was, while the log said "0 RT allocations after warm-up").
#[test]
fn with_no_warm_up_the_allocation_counter_sees_the_first_tick() {
    for (warmup, armed_from_start) in [(0, true), (5, false)] {
        let (mut loop_ports, _e) = ports();
        let shutdown = Arc::new(AtomicBool::new(false));
        let settings = LoopSettings {
            pacing: Pacing::Timer,
            period_ns: 1_000_000,
            warmup_ticks: warmup,
            telemetry_every: 10,
            stop_within_s: 0.1,
        };
        let s = shutdown.clone();
        let rt = std::thread::spawn(move || {
            let params = plain_params();
            let mut ctl = Controller::new(7, params);
            let mut robot = AllocatesOnce { inner: LoopbackLink::new(&[0.0; 7]), done: false };
            let end = run_loop(&mut ctl, &mut robot, &mut loop_ports, &settings, &s);
            (end, reblend_rt::alloc::this_thread_allocations())
        });
        std::thread::sleep(Duration::from_millis(30));
        shutdown.store(true, Ordering::SeqCst);
        let (end, allocations) = rt.join().unwrap();
        assert!(end.armed && end.ticks > 5, "{end:?}");
        // The first tick allocates (the first send); the warm-up decides whether it is seen.
        assert_eq!(allocations >= 1, armed_from_start, "warmup {warmup}: {allocations} allocations counted");
    }
}

/// A robot that is its own clock: one measurement every `period`, declaring `declared` as
/// its sample time (FRI's `desiredMsrSampleTime`).
struct ClockedRobot {
    inner: LoopbackLink,
    period: Duration,
    declared: Option<f64>,
}

impl reblend_rt::RobotLink for ClockedRobot {
    pass_to_inner!(try_send);
    fn wait_for_measurement(&mut self) -> Result<(), reblend_rt::LinkError> {
        std::thread::sleep(self.period);
        Ok(())
    }
    fn sample_time_s(&self) -> Option<f64> {
        self.declared
    }
}

/// Paced by the robot, a tick steps the robot's cycle, not `loop.rate_hz`'s period: a
/// robot at 2 ms under the default 1000 Hz moved at half speed, and the joint limiter
/// (working at the assumed 1 ms) let the other mismatch through at twice the velocity limit.
#[test]
fn robot_pacing_steps_the_robots_sample_time_not_the_configured_period() {
    for (declared, expected) in [(Some(0.002), 0.002), (None, 0.001)] {
        let (mut loop_ports, mut e) = ports();
        let shutdown = Arc::new(AtomicBool::new(false));
        let settings = robot_paced();
        let s = shutdown.clone();
        let rt = std::thread::spawn(move || {
            let params = plain_params();
            let mut ctl = Controller::new(7, params);
            let mut robot =
                ClockedRobot { inner: LoopbackLink::new(&[0.0; 7]), period: Duration::from_micros(200), declared };
            run_loop(&mut ctl, &mut robot, &mut loop_ports, &settings, &s)
        });
        e.record_on.store(true, Ordering::Release);
        std::thread::sleep(Duration::from_millis(50));
        e.record_on.store(false, Ordering::Release);
        std::thread::sleep(Duration::from_millis(5));
        shutdown.store(true, Ordering::SeqCst);
        rt.join().unwrap();
        let mut dts = Vec::new();
        while let Ok(ev) = e.record.pop() {
            if let RecordEvent::Tick { dt, .. } = ev {
                dts.push(dt);
            }
        }
        assert!(dts.len() > 10, "{} ticks recorded", dts.len());
        assert!(dts.iter().all(|&dt| dt == expected), "declared {declared:?}: steps {:?}", &dts[..10]);
    }
}

/// A shutdown while running stops the movement before the loop leaves, and a recording
/// that is on holds that stop as a command, so its replay stops where the run did (it
/// used to miss it and diverge by 1e-3 rad).
#[test]
fn a_shutdown_while_recording_records_the_stop_it_performs() {
    let (mut e, shutdown, rt) = reach_loop();
    apply_env(&mut e, &[0.8, 0.6]);
    e.record_on.store(true, Ordering::Release);
    assert_eq!(call(&mut e, RtCommand::Start).result, Ok("running"));
    std::thread::sleep(Duration::from_millis(100));
    shutdown.store(true, Ordering::SeqCst);
    let (end, _) = rt.join().unwrap();
    assert_eq!(end.state, ControllerState::Ready as u32);
    let mut events = Vec::new();
    while let Ok(ev) = e.record.pop() {
        events.push(ev);
    }
    let stop = events.iter().position(|ev| {
        matches!(ev, RecordEvent::Command { what: reblend_rt::record::RecordedCommand::Stop, ok: true, .. })
    });
    let stop = stop.expect("the shutdown's stop is in the recording");
    let ticks_after = events[stop..].iter().filter(|ev| matches!(ev, RecordEvent::Tick { .. })).count();
    assert!(ticks_after > 0, "the stop comes before the ticks that brake");
    assert!(matches!(events.last(), Some(RecordEvent::End { .. })));
}

/// A loopback robot whose next send fails with an I/O error once `fail` is set.
struct FailsASend {
    inner: LoopbackLink,
    fail: Arc<AtomicBool>,
}

impl reblend_rt::RobotLink for FailsASend {
    pass_to_inner!();
    fn try_send(&mut self, s: &[f64], now: u64) -> Result<(), reblend_rt::LinkError> {
        if self.fail.swap(false, Ordering::SeqCst) {
            return Err(reblend_rt::LinkError::Io);
        }
        self.inner.try_send(s, now)
    }
}

/// A recording with a send that failed mid-movement replays bit for bit: each tick keeps
/// its send's result, and the replay fails the same send (it used to succeed there, so the
/// replay stepped on and kept Running where the recording had undone the step and faulted).
#[test]
fn a_recording_with_a_failed_send_replays_bit_for_bit() {
    let fail = Arc::new(AtomicBool::new(false));
    let (mut e, shutdown, rt) = {
        let fail = fail.clone();
        reach_loop_on(move |home| FailsASend { inner: LoopbackLink::new(home), fail })
    };
    apply_env(&mut e, &[0.8, 0.6]);
    e.record_on.store(true, Ordering::Release);
    assert_eq!(call(&mut e, RtCommand::Start).result, Ok("running"));
    std::thread::sleep(Duration::from_millis(150));
    fail.store(true, Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(150));
    assert_eq!(call(&mut e, RtCommand::Status).status.state, ControllerState::Fault as u32);
    e.record_on.store(false, Ordering::Release);
    std::thread::sleep(Duration::from_millis(20));
    shutdown.store(true, Ordering::SeqCst);
    rt.join().unwrap();

    let info = reblend_record::SessionInfo {
        instance: "test".into(),
        rate_hz: 1000.0,
        dofs: 7,
        limits: JointLimits::lwr4(300f64.to_radians()),
        start_blend_s: 1.0,
    };
    let model = reblend_record::LoadedModel {
        path: "reach".into(),
        json: serde_json::to_value(crate::standin_model()).unwrap(),
    };
    let path = std::env::temp_dir().join(format!("reblend-failed-send-{}.mcap", std::process::id()));
    let file = std::fs::File::create(&path).unwrap();
    let mut rec = reblend_record::Recorder::new(file, info, Some(model)).unwrap();
    let mut failed_sends = 0;
    while let Ok(ev) = e.record.pop() {
        if let RecordEvent::Tick { send, .. } = ev {
            failed_sends += usize::from(send != 0);
        }
        rec.write(&ev).unwrap();
    }
    assert_eq!(e.record_lost.load(Ordering::Relaxed), 0);
    assert_eq!(failed_sends, 1, "the one failed send is recorded");
    rec.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    let recording = reblend_record::read(&bytes).unwrap();
    let out = reblend_record::replay(&recording).unwrap();
    let (worst, first) = out.compare();
    assert!(out.ticks.len() > 200, "{} ticks replayed", out.ticks.len());
    assert_eq!(first, None, "the replay differs from the recording (largest {worst:e} rad)");
}

/// A robot that sends nothing until `speak` is set, then one measurement every 200 µs;
/// it counts how often the loop's wait came back early.
struct SilentRobot {
    inner: LoopbackLink,
    speak: Arc<AtomicBool>,
    early: Arc<AtomicU64>,
}

impl reblend_rt::RobotLink for SilentRobot {
    pass_to_inner!(try_send);
    fn wait_for_measurement_until(&mut self, until_ns: u64) -> Result<bool, reblend_rt::LinkError> {
        if self.speak.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_micros(200));
            return Ok(true);
        }
        let left = until_ns.saturating_sub(reblend_sys::monotonic_ns());
        std::thread::sleep(Duration::from_nanos(left));
        self.early.fetch_add(1, Ordering::SeqCst);
        Ok(false)
    }
}

/// Paced by a robot that has gone silent, the loop still answers commands — between
/// ticks, before the robot's next measurement (or its timeout) — and what they did holds
/// at the next tick. Before, a command waited for that tick: with `robot.timeout = 1 s`
/// every status took up to a second, a client's resends queued up behind each other, and
/// a robot killed mid-run made reblendd "not answering" instead of reporting the fault.
#[test]
fn paced_by_a_silent_robot_the_loop_answers_commands_between_ticks() {
    let (mut loop_ports, mut e) = ports();
    let shutdown = Arc::new(AtomicBool::new(false));
    let (speak, early) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicU64::new(0)));
    let settings = robot_paced();
    let (s, sp, ea) = (shutdown.clone(), speak.clone(), early.clone());
    let rt = std::thread::spawn(move || {
        let params = plain_params();
        let mut ctl = Controller::new(7, params);
        let mut robot = SilentRobot { inner: LoopbackLink::new(&[0.0; 7]), speak: sp, early: ea };
        let end = run_loop(&mut ctl, &mut robot, &mut loop_ports, &settings, &s);
        (end, reblend_rt::alloc::this_thread_allocations())
    });
    // No tick has run (the robot never sent a measurement), yet each command is answered,
    // in turn, with what it did.
    let r = call(&mut e, RtCommand::Status);
    assert_eq!(r.status.tick, 0);
    let prepared = PreparedPolicy::from_model(&crate::standin_model(), WeightFilter::First).unwrap();
    let r = call(&mut e, RtCommand::Swap(Box::new(prepared)));
    assert_eq!(r.result, Ok("model swapped in"));
    assert_eq!((r.status.tick, r.status.model_generation), (0, 1));
    let r = call(&mut e, RtCommand::SetAlphaS(2.5));
    assert_eq!((r.result, r.status.tick), (Ok("alpha_s set"), 0));
    assert!(early.load(Ordering::SeqCst) >= 1, "the wait came back early to answer");
    speak.store(true, Ordering::SeqCst);
    let deadline = Instant::now() + Duration::from_secs(30);
    let t = loop {
        let t = call(&mut e, RtCommand::Status).status;
        if t.tick >= 3 {
            break t;
        }
        assert!(Instant::now() < deadline, "no ticks once the robot speaks");
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(t.model_generation, 1, "the swap answered between ticks holds");
    shutdown.store(true, Ordering::SeqCst);
    let (end, allocations) = rt.join().unwrap();
    assert!(end.ticks >= 3);
    assert_eq!(allocations, 0, "answering between ticks allocates nothing");
}
