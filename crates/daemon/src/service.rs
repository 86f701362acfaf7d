//! reblendd's start and stop: it makes the rings, starts the threads — the RT loop
//! (`rt.rs`), the env ingest (`env.rs`), telemetry (`telemetry.rs`), statistics
//! (`stats.rs`), recording (`record.rs`) — and then serves commands on this thread (`commands.rs`). They talk over
//! lock-free SPSC rings (rtrb); only the RT thread touches the controller.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use reblend_config::daemon::Config;
use reblend_ipc::{self as ipc, EnvUpdate, Open, ServiceNames, Telemetry};
use reblend_record::SessionInfo;
use reblend_rt::{Garbage, LoopPorts, RecordEvent, RecordPorts, RtCommand, RtReply, TickSample};
use reblend_sys::EventFd;

use crate::commands::{Prepared, RtClient, prepare};

const RING: usize = 64;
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
        env_dropped: Arc::new(AtomicU64::new(0)),
        heartbeat: Arc::new(AtomicU64::new(0)),
    });
    {
        let s = shared.clone();
        ctrlc::set_handler(move || s.shutdown.store(true, Ordering::SeqCst))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    if let Some(dir) = &cfg.stats_dir {
        reblend_config::daemon::check_writable(dir)?;
    }

    let awake = if cfg.keep_awake { crate::awake::keep_awake(shared.clone()) } else { Vec::new() };

    // The command server first: a second daemon on the same instance fails here.
    let cmd_node = ipc::node(&format!("reblendd-{}-cmd", cfg.instance)).map_err(|e| anyhow!(e))?;
    let cmd_service = ipc::command_service(&cmd_node, &names, Open::OrCreate)
        .map_err(|e| anyhow!("opening the command service: {e}"))?;
    let server = cmd_service
        .server_builder()
        .create()
        .map_err(|e| anyhow!("another reblendd already serves instance '{}' ({e:?})", cfg.instance))?;

    let cmd_wake = ipc::WakeListener::open(&cmd_node, &names.command_ready).map_err(|e| anyhow!(e))?;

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
    let record_on = Arc::new(AtomicBool::new(false));
    let record_lost = Arc::new(AtomicU64::new(0));
    let models = Arc::new(Mutex::new(crate::record::Models::default()));
    let (recorder_tx, recorder_rx) = std::sync::mpsc::channel();
    let recorder = {
        let info = SessionInfo {
            instance: cfg.instance.clone(),
            rate_hz: cfg.rate_hz,
            dofs: cfg.home.len(),
            limits: cfg.limits,
            start_blend_s: cfg.start_blend.as_secs_f64(),
        };
        let (shared, on, lost, models) = (shared.clone(), record_on.clone(), record_lost.clone(), models.clone());
        std::thread::Builder::new()
            .name("reblendd-record".into())
            .spawn(move || crate::record::recorder_thread(info, shared, on, lost, models, recorder_rx, rec_rx))?
    };
    let record = crate::record::Handle { tx: recorder_tx, models };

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
        // From this thread, not the RT one: a thread inherits its creator's SCHED_FIFO.
        let shared = shared.clone();
        reblend_ipc::board::watch_for_older_builds("reblendd", &cfg.instance, move || {
            shared.shutdown.load(Ordering::Relaxed)
        });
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

    let mut rtc = RtClient::new(cmd_tx, reply_rx, reply_ready);
    if let Some(path) = &cfg.model {
        match prepare(path, &cfg) {
            Ok(Prepared { policy, loaded, .. }) => match rtc.call(RtCommand::Swap(Box::new(policy))) {
                Some(RtReply { result: Ok(_), .. }) => {
                    record.swapped(loaded);
                    eprintln!("reblendd: loaded model {}", path.display())
                }
                Some(RtReply { result: Err(e), .. }) => eprintln!("reblendd: model {} refused: {e}", path.display()),
                None => eprintln!("reblendd: the RT thread did not answer the model swap"),
            },
            Err(e) => {
                shared.shutdown.store(true, Ordering::SeqCst);
                let _ = rt.join();
                let _ = stats.join();
                return Err(anyhow!("loading the model: {e}"));
            }
        }
    }
    let pace = match cfg.pacing {
        reblend_config::daemon::Pacing::Timer => format!("running at {} Hz", cfg.rate_hz),
        reblend_config::daemon::Pacing::Robot => "paced by the robot (each tick steps its FRI sample time)".into(),
    };
    eprintln!("reblendd: instance '{}' {pace}; services under reblend/{}/", cfg.instance, cfg.instance);
    // systemd (Type=notify): ready once the RT thread runs and the services are up.
    reblend_sys::sd_notify(&format!("READY=1\nSTATUS=instance '{}' {pace}", cfg.instance));
    let watchdog = crate::watchdog::spawn(shared.clone());

    let workers = crate::commands::Workers { stats: write_tx, record };
    crate::commands::command_loop(&server, &cmd_wake, &cfg, &mut rtc, &shared, &workers, &mut garbage_rx);
    reblend_sys::sd_notify("STOPPING=1");
    let writing = if cfg.stats_dir.is_some() { ", writing statistics" } else { "" };
    eprintln!("reblendd: shutting down: stopping, holding{writing}");
    let rt_result = rt.join().map_err(|_| anyhow!("the RT thread panicked"))?;
    drop(workers); // the recorder finishes a recording in progress and ends
    if recorder.join().is_err() {
        eprintln!("reblendd: the recorder thread panicked");
    }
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
    for t in awake.into_iter().chain(watchdog) {
        let _ = t.join();
    }
    eprintln!("reblendd: stopped");
    Ok(())
}

/// Fills a fresh ring and drains it, so all its memory is resident before the loop starts.
fn prefault<T: Copy>(tx: &mut rtrb::Producer<T>, rx: &mut rtrb::Consumer<T>, v: T) {
    while tx.push(v).is_ok() {}
    while rx.pop().is_ok() {}
}
