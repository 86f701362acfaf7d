//! reblendd's start and stop: it makes the rings, starts the threads — the RT loop
//! (`rt.rs`), the env ingest (`env.rs`), telemetry (`telemetry.rs`), statistics
//! (`stats.rs`), recording (`record.rs`) — and then serves commands on this thread (`commands.rs`). They talk over
//! lock-free SPSC rings (rtrb); only the RT thread touches the controller.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use reblend_config::daemon::Config;
use reblend_ipc::{self as ipc, EnvUpdate, Iox, IoxNode, Open, Reply, Request, ServiceNames, Telemetry};
use reblend_record::SessionInfo;
use reblend_rt::{Garbage, LoopPorts, RecordEvent, RecordPorts, RtCommand, RtReply, TickSample};
use reblend_sys::EventFd;

use crate::commands::{Prepared, RtClient, prepare, rules_of};

const RING: usize = 64;

type CommandServer = iceoryx2::port::server::Server<Iox, Request, (), Reply, ()>;
const STATS_RING: usize = 1 << 16;
const ENV_RING: usize = 1 << 14;

/// Everything shared between threads.
pub struct Shared {
    pub shutdown: AtomicBool,
    pub rt_ready: AtomicBool,
    pub rt_failed: AtomicBool,
    pub ingest_ready: AtomicBool,
    /// Env updates the ingest thread found missing (gaps in a publisher's sequence).
    pub env_dropped: Arc<AtomicU64>,
    /// The RT thread's tick count (the watchdog's evidence that the loop runs).
    pub heartbeat: Arc<AtomicU64>,
    /// The daemon came up (the RT loop runs, `--model` loaded): only then are the
    /// statistics written at exit, so a failed start keeps the last run's files.
    pub came_up: AtomicBool,
}

pub fn run(cfg: Config) -> Result<()> {
    let names = ServiceNames::new(&cfg.instance);
    let cleaned = ipc::remove_stale_resources();
    if cleaned > 0 {
        eprintln!("reblendd: removed the stale iceoryx2 resources of {cleaned} dead node(s)");
    }
    let shared = Arc::new(Shared::new());
    {
        let s = shared.clone();
        ctrlc::set_handler(move || s.shutdown.store(true, Ordering::SeqCst))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    if let Some(dir) = &cfg.stats_dir {
        // Refuses a directory another user owns or can write in before anything is
        // written there, and probes it under a fresh name (check_writable's fixed probe
        // name would follow a link planted in a sticky directory).
        reblend_stats::prepare_dir(dir).map_err(|e| anyhow!(e))?;
    }

    let awake = if cfg.keep_awake { crate::awake::keep_awake(shared.clone()) } else { Vec::new() };

    // The command server first: a second daemon on the same instance fails here.
    let (_cmd_node, server, cmd_wake) = open_command_server(&cfg.instance, &names)?;
    // Then the stop socket: a socket already at its path is a dead daemon's now.
    let stop_socket = ipc::StopSocket::bind(&cfg.instance).map_err(|e| anyhow!(e))?;

    let (cmd_tx, cmd_rx) = rtrb::RingBuffer::<(u64, RtCommand)>::new(RING);
    let (reply_tx, reply_rx) = rtrb::RingBuffer::<RtReply>::new(RING);
    let reply_ready = Arc::new(EventFd::new().context("creating the reply eventfd")?);
    let (garbage_tx, mut garbage_rx) = rtrb::RingBuffer::<Garbage>::new(RING);
    let (mut stats_tx, mut stats_rx) = rtrb::RingBuffer::<TickSample>::new(STATS_RING);
    let (tel_tx, tel_rx) = rtrb::RingBuffer::<Telemetry>::new(RING);
    let tel_ready = Arc::new(EventFd::new().context("creating the telemetry eventfd")?);
    let (mut env_tx, mut env_rx) = rtrb::RingBuffer::<EnvUpdate>::new(ENV_RING);
    let (hops_tx, hops_rx) = rtrb::RingBuffer::<u64>::new(ENV_RING);
    // Touch every page of the large rings now: otherwise the RT thread takes a page fault
    // each time its writes reach a fresh page (the stats ring is 2 MiB: one fault every
    // 128 ticks for its first 65 s, seen as RSS growing by 31 KiB/s).
    prefault(&mut stats_tx, &mut stats_rx, TickSample::default());
    prefault(&mut env_tx, &mut env_rx, EnvUpdate::new(0, 0, &[]));
    let (write_tx, write_rx) = std::sync::mpsc::channel::<crate::stats::StatsRequest>();
    let (mut rec_tx, mut rec_rx) = rtrb::RingBuffer::<RecordEvent>::new(crate::record::RING);
    prefault(&mut rec_tx, &mut rec_rx, RecordEvent::End { tick: 0 });
    let (record_on, record_lost) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicU64::new(0)));
    let (recorder, record) = spawn_recorder(&cfg, &shared, &record_on, &record_lost, rec_rx)?;

    let stats = {
        let (cfg, shared) = (cfg.clone(), shared.clone());
        std::thread::Builder::new()
            .name("reblendd-stats".into())
            .spawn(move || crate::stats::stats_thread(cfg, shared, stats_rx, hops_rx, write_rx))?
    };
    let rt = {
        let (cfg, shared, ready, tel_ready) = (cfg.clone(), shared.clone(), reply_ready.clone(), tel_ready.clone());
        std::thread::Builder::new().name("reblendd-rt".into()).spawn(move || {
            let ports = LoopPorts {
                commands: cmd_rx,
                replies: reply_tx,
                reply_ready: ready,
                garbage: garbage_tx,
                samples: stats_tx,
                telemetry: tel_tx,
                telemetry_ready: tel_ready,
                env: env_rx,
                env_dropped: shared.env_dropped.clone(),
                heartbeat: shared.heartbeat.clone(),
                record: Some(RecordPorts { on: record_on, events: rec_tx, lost: record_lost }),
            };
            crate::rt::rt_thread(cfg, shared, ports)
        })?
    };
    if cfg.link == reblend_config::daemon::Link::Iceoryx2Board {
        watch_board(&cfg.instance, &shared);
    }
    let ingest = {
        let (shared, names, instance, poll) = (shared.clone(), names.clone(), cfg.instance.clone(), cfg.env_poll);
        std::thread::Builder::new()
            .name("reblendd-env".into())
            .spawn(move || crate::env::ingest_thread(&instance, &names, shared, env_tx, hops_tx, poll))?
    };
    let telemetry = {
        let (shared, names, instance) = (shared.clone(), names.clone(), cfg.instance.clone());
        std::thread::Builder::new()
            .name("reblendd-telemetry".into())
            .spawn(move || crate::telemetry::telemetry_thread(&instance, &names, shared, tel_rx, tel_ready))?
    };
    if !await_setup(&shared, &ingest) {
        shared.shutdown.store(true, Ordering::SeqCst);
        let _ = stats.join();
        let _ = telemetry.join();
        return setup_failure(rt, ingest);
    }

    let mut rtc = RtClient::new(cmd_tx, reply_rx, reply_ready);
    if let Err(e) = load_at_start(&cfg, &mut rtc, &record) {
        shared.shutdown.store(true, Ordering::SeqCst);
        let _ = rt.join();
        let _ = stats.join();
        return Err(e);
    }
    announce_ready(&cfg, &shared);
    // WATCHDOG=1 while the loop ticks; STOPPING=1 as soon as a shutdown begins, and pings
    // through it until the process is about to exit (watchdog.rs).
    let notifier = crate::watchdog::spawn(shared.clone());

    let workers = crate::commands::Workers { stats: write_tx, record };
    let inbound = crate::commands::Inbound { server: &server, wake: &cmd_wake, stop_socket: &stop_socket };
    crate::commands::command_loop(&inbound, &cfg, &mut rtc, &shared, &workers, &mut garbage_rx);
    drop(stop_socket); // removed: a stop from now on finds no daemon to wait for
    let writing = if cfg.stats_dir.is_some() { ", writing statistics" } else { "" };
    eprintln!("reblendd: shutting down: stopping, holding{writing}");
    let threads = Threads { rt, recorder, telemetry, ingest, stats, others: awake };
    let joined = join_all(threads, workers, &mut garbage_rx);
    if let Some(n) = notifier {
        n.finish(); // the last ping: the process exits now
    }
    joined?;
    eprintln!("reblendd: stopped");
    Ok(())
}

/// Watches, from this thread (not the RT one: a thread inherits its creator's SCHED_FIFO),
/// for an older build's blackboards on the instance, and says so.
fn watch_board(instance: &str, shared: &Arc<Shared>) {
    let shared = shared.clone();
    reblend_ipc::board::watch_for_older_builds("reblendd", instance, move || shared.shutdown.load(Ordering::Relaxed));
}

/// The daemon is up: it says so in its log and to systemd (`Type=notify`: ready once the RT
/// thread runs and the services are up), and its statistics are worth writing at exit.
fn announce_ready(cfg: &Config, shared: &Shared) {
    let pace = match cfg.pacing {
        reblend_config::daemon::Pacing::Timer => format!("running at {} Hz", cfg.rate_hz),
        reblend_config::daemon::Pacing::Robot => "paced by the robot (each tick steps its FRI sample time)".into(),
    };
    eprintln!("reblendd: instance '{}' {pace}; services under reblend/{}/", cfg.instance, cfg.instance);
    shared.came_up.store(true, Ordering::SeqCst);
    reblend_sys::sd_notify(&format!("READY=1\nSTATUS=instance '{}' {pace}", cfg.instance));
}

impl Shared {
    fn new() -> Self {
        Self {
            shutdown: AtomicBool::new(false),
            rt_ready: AtomicBool::new(false),
            rt_failed: AtomicBool::new(false),
            ingest_ready: AtomicBool::new(false),
            env_dropped: Arc::new(AtomicU64::new(0)),
            heartbeat: Arc::new(AtomicU64::new(0)),
            came_up: AtomicBool::new(false),
        }
    }
}

/// The command service's server and the clients' command-ready event. Fails if another
/// reblendd serves `instance`.
fn open_command_server(instance: &str, names: &ServiceNames) -> Result<(IoxNode, CommandServer, ipc::WakeListener)> {
    let node = ipc::node(&format!("reblendd-{instance}-cmd")).map_err(|e| anyhow!(e))?;
    let service =
        ipc::command_service(&node, names, Open::OrCreate).map_err(|e| anyhow!("opening the command service: {e}"))?;
    let server = service
        .server_builder()
        .create()
        .map_err(|e| anyhow!("another reblendd already serves instance '{instance}' ({e:?})"))?;
    let wake = ipc::WakeListener::open(&node, &names.command_ready).map_err(|e| anyhow!(e))?;
    Ok((node, server, wake))
}

/// The error of a start whose RT or env thread failed (the env thread's first: the RT
/// thread then only saw the shutdown).
fn setup_failure(rt: JoinHandle<Result<()>>, ingest: JoinHandle<Result<(), String>>) -> Result<()> {
    if let Ok(Err(e)) = ingest.join() {
        return Err(anyhow!("env thread: {e}"));
    }
    match rt.join() {
        Ok(r) => r,
        Err(_) => Err(anyhow!("the RT thread panicked during setup")),
    }
}

/// Starts the recorder thread: it writes the MCAP file of a recording the RT thread's
/// events (`events`) describe, while `on`; `lost` counts the events a full ring dropped.
fn spawn_recorder(
    cfg: &Config,
    shared: &Arc<Shared>,
    on: &Arc<AtomicBool>,
    lost: &Arc<AtomicU64>,
    events: rtrb::Consumer<RecordEvent>,
) -> Result<(JoinHandle<()>, crate::record::Handle)> {
    let models = Arc::new(Mutex::new(crate::record::Models::default()));
    let (tx, rx) = std::sync::mpsc::channel();
    let info = SessionInfo {
        instance: cfg.instance.clone(),
        rate_hz: cfg.rate_hz,
        dofs: cfg.home.len(),
        limits: cfg.limits,
        start_blend_s: cfg.start_blend.as_secs_f64(),
    };
    let (shared, on, lost, m) = (shared.clone(), on.clone(), lost.clone(), models.clone());
    let thread = std::thread::Builder::new()
        .name("reblendd-record".into())
        .spawn(move || crate::record::recorder_thread(info, shared, on, lost, m, rx, events))?;
    Ok((thread, crate::record::Handle { tx, models }))
}

/// Waits until the RT and env threads are up (true), or one of them failed or 10 s passed
/// (false, with `rt_failed` set).
fn await_setup<T>(shared: &Shared, ingest: &JoinHandle<T>) -> bool {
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
    !shared.rt_failed.load(Ordering::SeqCst)
}

/// Loads `--model`, if given, and swaps it in: a file that does not load is an error (the
/// daemon does not start); a policy the RT thread refuses is logged and the daemon serves.
/// Also sets the rules clients' env updates are judged by (their own accounts, env.rs):
/// the model's once it went in, else none (until then: unknown).
fn load_at_start(cfg: &Config, rtc: &mut RtClient, record: &crate::record::Handle) -> Result<()> {
    let Some(path) = &cfg.model else {
        crate::env::set_rules(crate::env::Rules::NoModel);
        return Ok(());
    };
    let Prepared { policy, loaded, .. } = prepare(path, cfg).map_err(|e| anyhow!("loading the model: {e}"))?;
    let rules = rules_of(&policy);
    match rtc.call(RtCommand::Swap(Box::new(policy))) {
        Some(RtReply { result: Ok(_), .. }) => {
            crate::env::set_rules(rules);
            record.swapped(loaded);
            eprintln!("reblendd: loaded model {}", path.display())
        }
        Some(RtReply { result: Err(e), .. }) => {
            crate::env::set_rules(crate::env::Rules::NoModel);
            eprintln!("reblendd: model {} refused: {e}", path.display())
        }
        None => {
            crate::env::set_rules(crate::env::Rules::NoModel);
            eprintln!("reblendd: the RT thread did not answer the model swap")
        }
    }
    Ok(())
}

/// The threads `run` waits for at the end.
struct Threads {
    rt: JoinHandle<Result<()>>,
    recorder: JoinHandle<()>,
    telemetry: JoinHandle<Result<(), String>>,
    ingest: JoinHandle<Result<(), String>>,
    stats: JoinHandle<Result<(), String>>,
    others: Vec<JoinHandle<()>>,
}

/// Joins every thread once the command loop ended (the RT thread first: it stops the arm
/// and holds), drops the garbage the RT thread handed back, and reports what failed.
fn join_all(t: Threads, workers: crate::commands::Workers, garbage: &mut rtrb::Consumer<Garbage>) -> Result<()> {
    let rt_result = t.rt.join().map_err(|_| anyhow!("the RT thread panicked"))?;
    drop(workers); // the recorder finishes a recording in progress and ends
    if t.recorder.join().is_err() {
        eprintln!("reblendd: the recorder thread panicked");
    }
    if let Ok(Err(e)) = t.telemetry.join() {
        eprintln!("reblendd: telemetry: {e}");
    }
    if let Ok(Err(e)) = t.ingest.join() {
        eprintln!("reblendd: env thread: {e}");
    }
    while let Ok(g) = garbage.pop() {
        drop(g);
    }
    let stats_result = t.stats.join().map_err(|_| anyhow!("the statistics thread panicked"))?;
    rt_result?;
    if let Err(e) = stats_result {
        eprintln!("reblendd: {e}");
    }
    for h in t.others {
        let _ = h.join();
    }
    Ok(())
}

/// Fills a fresh ring and drains it, so all its memory is resident before the loop starts.
fn prefault<T: Copy>(tx: &mut rtrb::Producer<T>, rx: &mut rtrb::Consumer<T>, v: T) {
    while tx.push(v).is_ok() {}
    while rx.pop().is_ok() {}
}
