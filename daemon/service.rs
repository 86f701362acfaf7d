//! reblendd's threads: the RT loop, the command server (also the model-loading worker)
//! and the statistics writer. They talk over lock-free SPSC rings (rtrb); only the RT
//! thread touches the controller.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use hdrhistogram::Histogram;
use reblend::ipc::{self, EnvUpdate, MAX_DOF, Reply, ReplyCode, Request, ServiceNames, State, Telemetry};
use reblend::model::Model;
use reblend::rt::{
    self, Controller, ControllerParams, EnvSource, Garbage, LoopbackLink, PreparedPolicy, RobotLink, RtCommand,
};

use crate::config::{Config, Link, Pacing};

/// One tick's numbers for the statistics thread.
#[derive(Debug, Clone, Copy, Default)]
struct TickSample {
    wake_latency_ns: i64,
    compute_ns: u64,
    missed: u64,
    env_age_ns: u64,
}

/// A reply from the RT thread to the command thread.
struct RtReply {
    result: rt::CommandResult,
    status: Telemetry,
}

/// The command thread's longest sleep without a client's command-ready event.
const COMMAND_FALLBACK_POLL: Duration = Duration::from_millis(5);

const RING: usize = 64;
const STATS_RING: usize = 1 << 16;
/// Request ids whose replies the command loop remembers (per daemon, all clients).
const REPLY_CACHE: usize = 256;
const ENV_RING: usize = 1 << 14;

/// Everything shared between threads.
struct Shared {
    shutdown: AtomicBool,
    rt_ready: AtomicBool,
    rt_failed: AtomicBool,
    ingest_ready: AtomicBool,
}

pub fn run(cfg: Config) -> Result<()> {
    let names = ServiceNames::new(&cfg.instance);
    let cleaned = ipc::remove_stale_resources();
    if cleaned > 0 {
        eprintln!("reblendd: removed the stale iceoryx2 resources of {cleaned} dead node(s)");
    }
    let shared = Arc::new(Shared {
        shutdown: AtomicBool::new(false),
        rt_ready: AtomicBool::new(false),
        rt_failed: AtomicBool::new(false),
        ingest_ready: AtomicBool::new(false),
    });
    {
        let s = shared.clone();
        ctrlc::set_handler(move || s.shutdown.store(true, Ordering::SeqCst))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    if let Some(dir) = &cfg.stats_dir {
        crate::config::check_writable(dir)?;
    }

    let awake = if cfg.keep_awake { keep_awake(shared.clone()) } else { Vec::new() };

    // The command server first: a second daemon on the same instance fails here.
    let cmd_node = ipc::node(&format!("reblendd-{}-cmd", cfg.instance)).map_err(|e| anyhow!(e))?;
    let cmd_service =
        ipc::command_service(&cmd_node, &names, true).map_err(|e| anyhow!("opening the command service: {e}"))?;
    let server = cmd_service
        .server_builder()
        .create()
        .map_err(|e| anyhow!("another reblendd already serves instance '{}' ({e:?})", cfg.instance))?;

    let cmd_wake = ipc::WakeListener::open(&cmd_node, &names.command_ready).map_err(|e| anyhow!(e))?;

    let (mut cmd_tx, cmd_rx) = rtrb::RingBuffer::<RtCommand>::new(RING);
    let (reply_tx, mut reply_rx) = rtrb::RingBuffer::<RtReply>::new(RING);
    let (garbage_tx, mut garbage_rx) = rtrb::RingBuffer::<Garbage>::new(RING);
    let (mut stats_tx, mut stats_rx) = rtrb::RingBuffer::<TickSample>::new(STATS_RING);
    let (tel_tx, tel_rx) = rtrb::RingBuffer::<Telemetry>::new(RING);
    let (mut env_tx, mut env_rx) = rtrb::RingBuffer::<EnvUpdate>::new(ENV_RING);
    // Touch every page of the large rings now: otherwise the RT thread takes a page fault
    // each time its writes reach a fresh page (the stats ring is 2 MiB: one fault every
    // 128 ticks for its first 65 s, seen as RSS growing by 31 KiB/s).
    prefault(&mut stats_tx, &mut stats_rx, TickSample::default());
    prefault(&mut env_tx, &mut env_rx, EnvUpdate::new(0, 0, &[]));
    let (write_tx, write_rx) = std::sync::mpsc::channel::<StatsRequest>();

    let stats = {
        let (cfg, shared) = (cfg.clone(), shared.clone());
        std::thread::Builder::new()
            .name("reblendd-stats".into())
            .spawn(move || stats_thread(cfg, shared, stats_rx, write_rx))?
    };
    let rt = {
        let (cfg, shared) = (cfg.clone(), shared.clone());
        std::thread::Builder::new()
            .name("reblendd-rt".into())
            .spawn(move || rt_thread(cfg, shared, cmd_rx, reply_tx, garbage_tx, stats_tx, tel_tx, env_rx))?
    };
    let ingest = {
        let (shared, names, instance, poll) = (shared.clone(), names.clone(), cfg.instance.clone(), cfg.env_poll);
        std::thread::Builder::new()
            .name("reblendd-env".into())
            .spawn(move || ingest_thread(&instance, &names, shared, env_tx, poll))?
    };
    let telemetry = {
        let (shared, names, instance) = (shared.clone(), names.clone(), cfg.instance.clone());
        std::thread::Builder::new()
            .name("reblendd-telemetry".into())
            .spawn(move || telemetry_thread(&instance, &names, shared, tel_rx))?
    };
    let setup_deadline = Instant::now() + Duration::from_secs(10);
    let up = || shared.rt_ready.load(Ordering::SeqCst) && shared.ingest_ready.load(Ordering::SeqCst);
    let failed = || shared.rt_failed.load(Ordering::SeqCst) || ingest.is_finished();
    while !up() && !failed() {
        if Instant::now() > setup_deadline {
            shared.rt_failed.store(true, Ordering::SeqCst);
            eprintln!("reblendd: the RT or env thread did not come up within 10 s");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if ingest.is_finished() && !shared.rt_failed.load(Ordering::SeqCst) {
        shared.rt_failed.store(true, Ordering::SeqCst);
    }
    if shared.rt_failed.load(Ordering::SeqCst) {
        shared.shutdown.store(true, Ordering::SeqCst);
        let _ = stats.join();
        let _ = telemetry.join();
        if let Ok(Err(e)) = ingest.join() {
            return Err(anyhow!("env thread: {e}"));
        }
        return match rt.join() {
            Ok(r) => r,
            Err(_) => Err(anyhow!("the RT thread panicked during setup")),
        };
    }

    let mut rtc = RtClient { tx: &mut cmd_tx, rx: &mut reply_rx };
    if let Some(path) = &cfg.model {
        match prepare(path, &cfg) {
            Ok(p) => match rtc.call(RtCommand::Swap(Box::new(p))) {
                Some(RtReply { result: Ok(_), .. }) => eprintln!("reblendd: loaded model {}", path.display()),
                Some(RtReply { result: Err(e), .. }) => eprintln!("reblendd: model {} refused: {e}", path.display()),
                None => eprintln!("reblendd: the RT thread did not answer the model swap"),
            },
            Err(e) => {
                shared.shutdown.store(true, Ordering::SeqCst);
                let _ = rt.join();
                let _ = stats.join();
                return Err(anyhow!("loading model {}: {e}", path.display()));
            }
        }
    }
    eprintln!(
        "reblendd: instance '{}' running at {} Hz; services under reblend/{}/",
        cfg.instance, cfg.rate_hz, cfg.instance
    );

    // The command loop (this thread is also the worker that parses and builds models).
    // Replies to the last REPLY_CACHE request ids: a client that resends a request it got
    // no answer to gets the first answer again, and nothing runs twice.
    let mut replied: std::collections::VecDeque<(u64, Reply)> = std::collections::VecDeque::with_capacity(REPLY_CACHE);
    let mut batch = Vec::with_capacity(ipc::qos::COMMAND_MAX_CLIENTS * ipc::qos::COMMAND_MAX_ACTIVE_PER_CLIENT);
    let mut turn = 0usize;
    while !shared.shutdown.load(Ordering::SeqCst) {
        while let Ok(g) = garbage_rx.pop() {
            drop(g); // freed here, never on the RT thread
        }
        // Take every pending request first, then serve them in turn. iceoryx2 0.10's
        // `Server::receive` returns the first connection with data in a fixed order, so
        // serving as we receive let the first clients' next requests (sent the instant
        // their replies arrived) come ahead of the others' for as long as they kept
        // sending: under a storm two of four clients got nothing for seconds. A batch
        // holds at most one request per client (each waits for its reply; resends aside).
        // Its order rotates: the client answered last tends to miss the next batch.
        loop {
            match server.receive() {
                Ok(Some(a)) => batch.push(a),
                Ok(None) => break,
                Err(e) => {
                    eprintln!("reblendd: command receive failed: {e:?}");
                    break;
                }
            }
        }
        let served = !batch.is_empty();
        if served {
            let first = turn % batch.len();
            batch.rotate_left(first);
            turn = turn.wrapping_add(1);
        }
        for active in batch.drain(..) {
            let req = *active.payload();
            let cached = replied.iter().find(|(id, _)| req.id != 0 && *id == req.id).map(|(_, r)| *r);
            let reply = match cached {
                Some(first) => first, // a resend: the first answer again, nothing runs twice
                None => {
                    let reply = serve(&req, &cfg, &mut rtc, &shared, &write_tx);
                    if req.id != 0 {
                        if replied.len() == REPLY_CACHE {
                            replied.pop_front();
                        }
                        replied.push_back((req.id, reply));
                    }
                    reply
                }
            };
            match active.loan_uninit() {
                Ok(r) => {
                    if let Err(e) = r.write_payload(reply).send() {
                        eprintln!("reblendd: could not send a reply: {e:?}");
                    }
                }
                Err(e) => eprintln!("reblendd: could not loan a reply: {e:?}"),
            }
        }
        if !served {
            // Until a client's command-ready event; clients that do not notify are served
            // within COMMAND_FALLBACK_POLL.
            cmd_wake.wait(COMMAND_FALLBACK_POLL);
        }
    }
    eprintln!("reblendd: shutting down: stopping, holding, writing statistics");
    let rt_result = rt.join().map_err(|_| anyhow!("the RT thread panicked"))?;
    if let Ok(Err(e)) = telemetry.join() {
        eprintln!("reblendd: telemetry: {e}");
    }
    if let Ok(Err(e)) = ingest.join() {
        eprintln!("reblendd: env thread: {e}");
    }
    while let Ok(g) = garbage_rx.pop() {
        drop(g);
    }
    let stats_result = stats.join().map_err(|_| anyhow!("the statistics thread panicked"))?;
    rt_result?;
    if let Err(e) = stats_result {
        eprintln!("reblendd: {e}");
    }
    for t in awake {
        let _ = t.join();
    }
    eprintln!("reblendd: stopped");
    Ok(())
}

/// `realtime.keep_awake`: one SCHED_IDLE thread pinned to each CPU, spinning until
/// shutdown, so that no vCPU halts between ticks (on a VM, waking a halted vCPU is what
/// a wake-up costs). SCHED_IDLE runs only when no other thread wants the CPU.
fn keep_awake(shared: Arc<Shared>) -> Vec<std::thread::JoinHandle<()>> {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut threads = Vec::new();
    for cpu in 0..cpus {
        let shared = shared.clone();
        let t = std::thread::Builder::new().name(format!("reblendd-awake-{cpu}")).spawn(move || {
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: sched_setscheduler on the calling thread with a valid parameter.
            let ok = rt::pin_to_cpu(cpu) && unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } == 0;
            if !ok {
                eprintln!("reblendd: realtime.keep_awake: CPU {cpu}: {}", std::io::Error::last_os_error());
                return;
            }
            while !shared.shutdown.load(Ordering::Relaxed) {
                std::hint::spin_loop();
            }
        });
        match t {
            Ok(t) => threads.push(t),
            Err(e) => eprintln!("reblendd: realtime.keep_awake: spawning for CPU {cpu}: {e}"),
        }
    }
    eprintln!("reblendd: realtime keep_awake: {} SCHED_IDLE busy thread(s), one per CPU", threads.len());
    threads
}

/// With `REBLENDD_TEST_PANIC_HOOK=1` in the environment, loading this path panics in the
/// command worker (only for the test that proves such a panic is caught).
const PANIC_HOOK_PATH: &str = "@panic";

/// Fills a fresh ring and drains it, so all its memory is resident before the loop starts.
fn prefault<T: Copy>(tx: &mut rtrb::Producer<T>, rx: &mut rtrb::Consumer<T>, v: T) {
    while tx.push(v).is_ok() {}
    while rx.pop().is_ok() {}
}

struct RtClient<'a> {
    tx: &'a mut rtrb::Producer<RtCommand>,
    rx: &'a mut rtrb::Consumer<RtReply>,
}

impl RtClient<'_> {
    /// Hands a command to the RT thread and waits (1 s at most) for its reply.
    fn call(&mut self, cmd: RtCommand) -> Option<RtReply> {
        while self.rx.pop().is_ok() {} // drop stale replies of timed-out calls
        if self.tx.push(cmd).is_err() {
            return None;
        }
        let deadline = Instant::now() + Duration::from_secs(1);
        while Instant::now() < deadline {
            if let Ok(r) = self.rx.pop() {
                return Some(r);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        None
    }
}

fn prepare(path: &Path, cfg: &Config) -> Result<PreparedPolicy, String> {
    let model = Model::load(path).map_err(|e| e.to_string())?;
    if model.db.dofs() != cfg.home.len() {
        return Err(format!("the model has {} DoF; the robot has {}", model.db.dofs(), cfg.home.len()));
    }
    PreparedPolicy::from_model(&model, cfg.filter)
}

/// [`handle`], with a panic while serving one request (a bug) caught: it must not take
/// the daemon down. The RT thread keeps holding, the client gets a Failed reply, the log
/// says what.
fn serve(
    req: &Request,
    cfg: &Config,
    rtc: &mut RtClient,
    shared: &Shared,
    write_tx: &std::sync::mpsc::Sender<StatsRequest>,
) -> Reply {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| handle(req, cfg, rtc, shared, write_tx))).unwrap_or_else(
        |panic| {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic".into());
            eprintln!("reblendd: BUG: serving a request panicked ({what}); the daemon keeps running");
            Reply::new(ReplyCode::Failed, &format!("internal error: {what}"), Telemetry::empty())
        },
    )
}

fn handle(
    req: &Request,
    cfg: &Config,
    rtc: &mut RtClient,
    shared: &Shared,
    write_tx: &std::sync::mpsc::Sender<StatsRequest>,
) -> Reply {
    let status = |rtc: &mut RtClient| rtc.call(RtCommand::Status).map_or_else(Telemetry::empty, |r| r.status);
    let bad = |rtc: &mut RtClient, msg: &str| Reply::new(ReplyCode::BadRequest, msg, status(rtc));
    let cmd = match req.decode() {
        Ok(c) => c,
        Err(e) => return bad(rtc, &e),
    };
    let rt_cmd = match cmd {
        ipc::Command::Status => RtCommand::Status,
        ipc::Command::Start => RtCommand::Start,
        ipc::Command::Stop => RtCommand::Stop,
        ipc::Command::Reset => RtCommand::Reset,
        ipc::Command::SetAlphaS(a) => RtCommand::SetAlphaS(a),
        ipc::Command::SetMetric(m) => RtCommand::SetMetric(Box::new(m)),
        // Test hook (RELIABILITY.md): proves a worker panic is caught.
        ipc::Command::LoadModel(p) if cfg.test_panic_hook && p.as_os_str() == PANIC_HOOK_PATH => {
            panic!("test hook: {PANIC_HOOK_PATH}")
        }
        ipc::Command::LoadModel(path) => match prepare(&path, cfg) {
            Ok(p) => RtCommand::Swap(Box::new(p)),
            Err(e) => return Reply::new(ReplyCode::Failed, &format!("{}: {e}", path.display()), status(rtc)),
        },
        ipc::Command::WriteStats { reset } => {
            let (tx, rx) = std::sync::mpsc::channel();
            let msg = if write_tx.send(StatsRequest { reset, reply: tx }).is_ok() {
                rx.recv_timeout(Duration::from_secs(5))
                    .unwrap_or_else(|_| Err("the statistics thread did not answer".into()))
            } else {
                Err("the statistics thread is gone".into())
            };
            return match msg {
                Ok(m) => Reply::new(ReplyCode::Ok, &m, status(rtc)),
                Err(e) => Reply::new(ReplyCode::Failed, &e, status(rtc)),
            };
        }
        ipc::Command::Shutdown => {
            shared.shutdown.store(true, Ordering::SeqCst);
            return Reply::new(ReplyCode::Ok, "shutting down", status(rtc));
        }
    };
    match rtc.call(rt_cmd) {
        Some(RtReply { result: Ok(m), status }) => Reply::new(ReplyCode::Ok, m, status),
        Some(RtReply { result: Err(m), status }) => Reply::new(ReplyCode::Refused, m, status),
        None => Reply::new(ReplyCode::Failed, "the RT thread did not answer within 1 s", Telemetry::empty()),
    }
}

/// The RT thread's view of environment updates: copies forwarded by the ingest thread.
struct RingEnv {
    rx: rtrb::Consumer<EnvUpdate>,
}

impl EnvSource for RingEnv {
    fn try_next(&mut self) -> Option<EnvUpdate> {
        self.rx.pop().ok()
    }
}

/// Owns the env subscriber and forwards every update to the RT thread. iceoryx2 0.10's
/// `receive()` allocates when a publisher connects (67 allocations for its first sample)
/// or leaves, so it must not run on the RT thread. Sleeps until a client's env-ready event
/// or `poll` (the fallback for clients that do not notify); never drops an update: when the
/// ring is full it waits for the RT thread to drain it. Sleeping instead of polling every
/// 100 µs matters to the RT thread's tail: a thread waking 10,000 times a second beside
/// it more than doubled cyclictest's p99 on this VM (BENCHMARKS.md).
fn ingest_thread(
    instance: &str,
    names: &ServiceNames,
    shared: Arc<Shared>,
    mut tx: rtrb::Producer<EnvUpdate>,
    poll: Duration,
) -> Result<(), String> {
    let _ = rt::RtSetup::apply(None, false, None); // timer slack 1 ns: short, regular polls
    let node = ipc::node(&format!("reblendd-{instance}-env"))?;
    let service = ipc::env_service(&node, names, true)?;
    let sub = service
        .subscriber_builder()
        .buffer_size(ipc::qos::ENV_BUFFER)
        .create()
        .map_err(|e| format!("env subscriber: {e:?}"))?;
    let wake = ipc::WakeListener::open(&node, &names.env_ready)?;
    shared.ingest_ready.store(true, Ordering::SeqCst);
    while !shared.shutdown.load(Ordering::Relaxed) {
        loop {
            match sub.receive() {
                Ok(Some(sample)) => {
                    let mut u = *sample.payload();
                    while let Err(rtrb::PushError::Full(back)) = tx.push(u) {
                        if shared.shutdown.load(Ordering::Relaxed) {
                            return Ok(());
                        }
                        u = back;
                        std::thread::sleep(poll.min(Duration::from_micros(100)));
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    eprintln!("reblendd: env receive failed: {e:?}");
                    break;
                }
            }
        }
        // Until a client's wake-up event (clients that publish notify), at most `poll`.
        wake.wait(poll);
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn rt_thread(
    cfg: Config,
    shared: Arc<Shared>,
    mut cmd_rx: rtrb::Consumer<RtCommand>,
    mut reply_tx: rtrb::Producer<RtReply>,
    mut garbage_tx: rtrb::Producer<Garbage>,
    mut stats_tx: rtrb::Producer<TickSample>,
    mut tel_tx: rtrb::Producer<Telemetry>,
    env_rx: rtrb::Consumer<EnvUpdate>,
) -> Result<()> {
    let fail = |e: anyhow::Error| {
        shared.rt_failed.store(true, Ordering::SeqCst);
        e
    };
    // Setup (allocates freely).
    let setup = rt::RtSetup::apply(cfg.fifo_priority, cfg.lock_memory, cfg.cpu);
    for line in &setup.report {
        eprintln!("reblendd: realtime {line}");
    }
    if setup.failed {
        if cfg.enforce {
            return Err(fail(anyhow!("a requested real-time setting failed and realtime.enforce = true")));
        }
        eprintln!("reblendd: WARNING: running without every requested real-time setting (realtime.enforce = false)");
    }

    // The iceoryx2 link's bridge thread lives exactly as long as this thread's robot link.
    let bridge_stop = Arc::new(AtomicBool::new(false));
    let mut bridge_thread = None;
    let mut robot: Box<dyn RobotLink> = match cfg.link {
        Link::Loopback => Box::new(LoopbackLink::new(&cfg.home)),
        Link::FriUdp => Box::new(
            rt::FriUdpLink::bind(cfg.fri_address, cfg.robot_timeout)
                .map_err(|e| fail(anyhow!("binding the FRI socket {}: {e}", cfg.fri_address)))?,
        ),
        Link::Iceoryx2 => {
            let (link, ends) = rt::iox_link::link(cfg.robot_timeout).map_err(|e| fail(anyhow!(e)))?;
            // The hop is on the loop's critical path: same priority as the RT thread.
            let prio = cfg.fifo_priority;
            let setup = move || {
                let _ = rt::RtSetup::apply(prio, false, None);
            };
            let (t, counters) = rt::iox_link::spawn_bridge(
                "reblendd-robot",
                &cfg.instance,
                ends,
                cfg.robot_spin,
                setup,
                bridge_stop.clone(),
            )
            .map_err(|e| fail(anyhow!("opening the iceoryx2 robot link: {e}")))?;
            bridge_thread = Some((t, counters));
            Box::new(link)
        }
    };
    let params =
        ControllerParams { limits: cfg.limits, start_blend: cfg.start_blend.as_secs_f64(), filter: cfg.filter };
    let mut ctl = Controller::new(robot.dofs().min(MAX_DOF), params);
    ctl.telemetry_mut().realtime_ok = u32::from(!setup.failed);
    let mut timer = rt::DeadlineTimer::new(cfg.period_ns());
    let dt = cfg.period_ns() as f64 * 1e-9;
    let mut env = RingEnv { rx: env_rx };
    shared.rt_ready.store(true, Ordering::SeqCst);

    let mut stopping_since: Option<u64> = None;
    let mut ticks = 0u64;
    let mut last_woke = rt::monotonic_ns();
    loop {
        let wake = match cfg.pacing {
            Pacing::Timer => timer.wait(),
            Pacing::Robot => {
                // The robot's measurement is the clock: the tick was due when the robot
                // sent it (its stamp, on this host's clock, when it has one: lwr-sim),
                // else one period after the previous wake-up. A timeout is a fault (the
                // controller sees no fresh measurement).
                let _ = robot.wait_for_measurement();
                let woke = rt::monotonic_ns();
                let due = match robot.measurement_age_ns(woke) {
                    Some(age) => woke - age,
                    None => (last_woke + cfg.period_ns()).min(woke),
                };
                let w = rt::timer::Wake { deadline_ns: due, woke_ns: woke, missed: 0 };
                last_woke = woke;
                w
            }
        };
        let t0 = rt::monotonic_ns();
        ticks += 1;
        if ticks == cfg.warmup_ticks {
            rt::alloc::watch_this_thread();
        }
        // Commands at the tick boundary.
        while let Ok(cmd) = cmd_rx.pop() {
            let (result, garbage) = ctl.command(cmd);
            if let Some(g) = garbage
                && let Err(rtrb::PushError::Full(g)) = garbage_tx.push(g)
            {
                // The ring is full: keep the object alive rather than free it here.
                std::mem::forget(g);
            }
            let _ = reply_tx.push(RtReply { result, status: *ctl.telemetry() });
        }
        // Step the time that actually passed: after missed periods the movement stays on
        // wall-clock time (eq. 12 and the DMP step are exact for any dt).
        let report = ctl.tick(dt * (wake.missed + 1) as f64, t0, &mut env, robot.as_mut());
        let t1 = rt::monotonic_ns();
        {
            let t = ctl.telemetry_mut();
            t.wake_latency_ns = wake.latency_ns();
            t.wake_latency_max_ns = t.wake_latency_max_ns.max(wake.latency_ns());
            t.compute_ns = t1 - t0;
            t.compute_max_ns = t.compute_max_ns.max(t1 - t0);
            t.missed_periods += wake.missed;
            t.rt_allocations = rt::alloc::watched_allocations();
        }
        if ticks.is_multiple_of(cfg.telemetry_every) {
            // iceoryx2 0.10 allocates an Arc per loaned sample: publishing happens on the
            // telemetry thread; a full ring drops the snapshot (monitors see the next one).
            let _ = tel_tx.push(*ctl.telemetry());
        }
        let env_age_ns = if report.env_stamp_ns != 0 { t1.saturating_sub(report.env_stamp_ns) } else { 0 };
        let _ = stats_tx.push(TickSample {
            wake_latency_ns: wake.latency_ns(),
            compute_ns: t1 - t0,
            missed: wake.missed,
            env_age_ns,
        });

        // Shutdown: stop, hold until still (2 s at most), then leave.
        if shared.shutdown.load(Ordering::Relaxed) {
            let since = *stopping_since.get_or_insert(ticks);
            if ctl.state() == State::Running {
                let _ = ctl.command(RtCommand::Stop);
            }
            let still = ctl.state() != State::Stopping;
            if still || (ticks - since) as f64 * dt > 2.0 {
                break;
            }
        }
    }
    rt::alloc::unwatch_this_thread();
    robot.release();
    bridge_stop.store(true, Ordering::SeqCst);
    if let Some((t, c)) = bridge_thread {
        let _ = t.join();
        let n = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
        eprintln!(
            "reblendd: iceoryx2 robot link: {} measurements forwarded, {} dropped (RT ring full), {} commands published, {} iceoryx2 errors",
            n(&c.measurements),
            n(&c.measurements_dropped),
            n(&c.commands),
            n(&c.errors)
        );
    }
    let final_tel = *ctl.telemetry();
    eprintln!(
        "reblendd: {} ticks, {} missed periods, env updates {} received = {} applied + {} rejected + {} superseded, {} RT allocations after warm-up",
        final_tel.tick,
        final_tel.missed_periods,
        final_tel.env_received,
        final_tel.env_applied,
        final_tel.env_rejected,
        final_tel.env_superseded,
        final_tel.rt_allocations
    );
    Ok(())
}

/// Publishes the RT thread's telemetry snapshots to every monitor.
fn telemetry_thread(
    instance: &str,
    names: &ServiceNames,
    shared: Arc<Shared>,
    mut rx: rtrb::Consumer<Telemetry>,
) -> Result<(), String> {
    let node = ipc::node(&format!("reblendd-{instance}-tel"))?;
    let service = ipc::telemetry_service(&node, names, true)?;
    let publisher = service
        .publisher_builder()
        .max_loaned_samples(2)
        .create()
        .map_err(|e| format!("telemetry publisher: {e:?}"))?;
    loop {
        while let Ok(t) = rx.pop() {
            if let Ok(sample) = publisher.loan_uninit() {
                let _ = sample.write_payload(t).send();
            }
        }
        if shared.shutdown.load(Ordering::SeqCst) && rx.is_abandoned() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The loop's statistics, each raw and corrected for coordinated omission at the period
/// (HdrHistogram's `recordValueWithExpectedInterval`: a sample longer than a period also
/// stands for the samples its delay kept from being taken).
/// A `write-stats` request to the statistics thread.
struct StatsRequest {
    /// Empty the histograms after writing them.
    reset: bool,
    reply: std::sync::mpsc::Sender<Result<String, String>>,
}

struct Histograms {
    wake: Histogram<u64>,
    wake_corrected: Histogram<u64>,
    compute: Histogram<u64>,
    compute_corrected: Histogram<u64>,
    env_age: Histogram<u64>,
    env_age_corrected: Histogram<u64>,
    missed: u64,
}

impl Histograms {
    fn new() -> Result<Self> {
        let h = || Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).map_err(|e| anyhow!("histogram: {e:?}"));
        Ok(Self {
            wake: h()?,
            wake_corrected: h()?,
            compute: h()?,
            compute_corrected: h()?,
            env_age: h()?,
            env_age_corrected: h()?,
            missed: 0,
        })
    }

    /// Empties every histogram: a new measurement window.
    fn reset(&mut self) {
        for h in [
            &mut self.wake,
            &mut self.wake_corrected,
            &mut self.compute,
            &mut self.compute_corrected,
            &mut self.env_age,
            &mut self.env_age_corrected,
        ] {
            h.reset();
        }
        self.missed = 0;
    }

    fn write(&self, dir: &Path) -> Result<String, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
        let mut written = Vec::new();
        for (name, h) in [
            ("wake_latency", &self.wake),
            ("wake_latency_corrected", &self.wake_corrected),
            ("compute", &self.compute),
            ("compute_corrected", &self.compute_corrected),
            ("env_to_setpoint", &self.env_age),
            ("env_to_setpoint_corrected", &self.env_age_corrected),
        ] {
            let path = dir.join(format!("{name}.hgrm"));
            let tmp = dir.join(format!(".{name}.hgrm.tmp"));
            std::fs::write(&tmp, rt::hgrm::percentile_distribution(h, 1000.0, 5))
                .and_then(|()| std::fs::rename(&tmp, &path))
                .map_err(|e| format!("writing {}: {e}", path.display()))?;
            written.push(path.display().to_string());
        }
        Ok(format!(
            "wrote {} ({} ticks, {} missed periods; values in µs)",
            written.join(", "),
            self.wake.len(),
            self.missed
        ))
    }
}

fn stats_thread(
    cfg: Config,
    shared: Arc<Shared>,
    mut rx: rtrb::Consumer<TickSample>,
    write_rx: std::sync::mpsc::Receiver<StatsRequest>,
) -> Result<(), String> {
    let mut h = Histograms::new().map_err(|e| e.to_string())?;
    let period = cfg.period_ns();
    let drain = |h: &mut Histograms, rx: &mut rtrb::Consumer<TickSample>| {
        while let Ok(s) = rx.pop() {
            let wake = s.wake_latency_ns.max(0) as u64;
            h.wake.saturating_record(wake.max(1));
            let _ = h.wake_corrected.record_correct(wake.max(1), period);
            h.compute.saturating_record(s.compute_ns.max(1));
            let _ = h.compute_corrected.record_correct(s.compute_ns.max(1), period);
            if s.env_age_ns > 0 {
                h.env_age.saturating_record(s.env_age_ns);
                let _ = h.env_age_corrected.record_correct(s.env_age_ns, period);
            }
            h.missed += s.missed;
        }
    };
    let dir = cfg.stats_dir.clone();
    loop {
        drain(&mut h, &mut rx);
        while let Ok(StatsRequest { reset, reply }) = write_rx.try_recv() {
            let r = match &dir {
                Some(d) => h.write(d),
                None => Err("statistics are disabled (stats.dir = \"\")".into()),
            };
            let r = match r {
                Ok(m) if reset => {
                    h.reset();
                    Ok(format!("histograms reset (a new window) after this: {m}"))
                }
                other => other,
            };
            if let Err(e) = &r {
                eprintln!("reblendd: {e}");
            }
            let _ = reply.send(r);
        }
        if shared.shutdown.load(Ordering::SeqCst) && rx.is_abandoned() {
            drain(&mut h, &mut rx);
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    match &dir {
        Some(d) => h.write(d).map(|m| {
            eprintln!("reblendd: {m}");
        }),
        None => Ok(()),
    }
}
