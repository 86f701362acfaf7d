//! The daemon scenarios of `reblend bench`: reblendd (and lwr-sim) on a fresh instance, a
//! streaming client, a movement kept running, and the measured window's counters.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use reblend_client::Daemon;
use reblend_ipc::{ControllerState, Telemetry};

use super::{Ctx, Kind, ModelKind, Outcome, Scenario, interrupted, steal_between, steal_s};
use crate::configs;
use reblend_cli::child::{Proc, spawn_logged};
use reblend_cli::online::Target;

/// The client's q path: inside each model's bounds, never still.
fn q_path(model: ModelKind, t: f64) -> Vec<f64> {
    match model {
        ModelKind::Reach => vec![0.65 + 0.3 * (0.5 - 0.5 * (0.4 * t).cos()), 0.6 + 0.08 * (0.9 * t).sin()],
        ModelKind::Db1000 => vec![0.5 + 0.3 * (0.4 * t).sin(), 0.5 + 0.3 * (0.9 * t).cos()],
        ModelKind::Db100k => crate::bench_step::sines(t, 5),
    }
}

/// Streams q at `rate` until `stop`; `sent` counts updates published.
fn stream(target: Target, model: ModelKind, rate: f64, stop: Arc<AtomicBool>, sent: Arc<AtomicU64>) -> Result<()> {
    let d = Daemon::connect(&target.instance)?;
    let mut publisher = d.env_publisher()?;
    let period = 1.0 / rate;
    let t0 = Instant::now();
    let mut k = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let now = t0.elapsed().as_secs_f64();
        let due = k as f64 * period;
        if now < due {
            std::thread::sleep(Duration::from_secs_f64((due - now).min(0.05)));
            continue;
        }
        publisher.send(&q_path(model, now)).context("sending an env update")?;
        k += 1;
        sent.store(k, Ordering::Relaxed);
    }
    Ok(())
}

pub(super) fn daemon_run(ctx: &Ctx, s: &Scenario, dir: &Path, tag: &str) -> Result<Outcome> {
    let instance = format!("bench-{}-{tag}-{}", std::process::id(), s.name);
    let (model_kind, link) = match s.kind {
        Kind::Loop(m) => (m, None),
        Kind::Robot(l) => (s.model, Some(l)),
        Kind::Floor => unreachable!("floor runs no daemon"),
    };
    let model = match model_kind {
        ModelKind::Reach => &ctx.reach_model,
        ModelKind::Db1000 => &ctx.db1000_model,
        ModelKind::Db100k => {
            ctx.db100k_model.as_ref().ok_or_else(|| anyhow!("the 100,000-entry model was not written"))?
        }
    };
    let ports = configs::free_ports()?;
    let prio = if s.fifo { ctx.priority } else { 0 };
    let mut daemon_cfg = match link {
        Some(l) => configs::daemon_on_robot(l, ports, prio.into(), s.spin_us.into(), s.awake),
        None => configs::daemon_on_timer(prio.into(), s.awake),
    };
    let last_cpu = std::thread::available_parallelism().map_or(0, |n| n.get() - 1) as i64;
    if s.one_cpu {
        daemon_cfg.realtime.cpu = Some(last_cpu);
    }
    // Named either way, so that a scenario measures what its name says whatever the default.
    daemon_cfg.realtime.cpu_dma_latency_us = Some(reblend_config::daemon::RawLatency::Us(if s.qos { 0 } else { -1 }));
    if model_kind == ModelKind::Db100k {
        daemon_cfg.blend.prune = Some(crate::bench_step::DEFAULT_PRUNE);
        daemon_cfg.blend.alpha_s = Some(toml::Value::Float(crate::bench_step::DEFAULT_ALPHA_S));
        daemon_cfg.models.max_entries = Some(100_000);
        daemon_cfg.models.max_file_mib = Some(1024.0);
    }
    configs::write(&dir.join("reblendd.toml"), &daemon_cfg.to_toml())?;
    let live = dir.join("daemon-live");
    let mut daemon = spawn_logged(
        Command::new(ctx.bin_dir.join("reblendd"))
            .arg("--config")
            .arg(dir.join("reblendd.toml"))
            .args(["--instance", &instance, "--model"])
            .arg(model)
            .arg("--stats-dir")
            .arg(&live),
        None,
        &dir.join("reblendd.log"),
    )?;
    let target = Target { instance: instance.clone() };
    let d = reblend_cli::online::await_daemon(
        &target,
        &mut daemon,
        Duration::from_secs(if model_kind == ModelKind::Db100k { 180 } else { 15 }),
        &dir.join("reblendd.log"),
    )?;
    let mut sim = None;
    if let Some(l) = link {
        // The tolerant policy of the demo: the run measures timing, it does not end at the
        // first poor-quality window (misses and resets are counted instead).
        let fifo = if s.fifo { i64::from(prio) - 1 } else { 0 };
        let mut sim_cfg = configs::tolerant_sim(l, ports, fifo, s.spin_us.into(), &dir.join("sim"));
        if s.one_cpu {
            sim_cfg.realtime.cpu = Some(last_cpu);
        }
        configs::write(&dir.join("lwr-sim.toml"), &sim_cfg.to_toml())?;
        sim = Some(spawn_logged(
            Command::new(ctx.bin_dir.join("lwr-sim"))
                .arg("--config")
                .arg(dir.join("lwr-sim.toml"))
                .args(["--instance", &instance]),
            Some(&dir.join("lwr-sim.out")),
            &dir.join("lwr-sim.log"),
        )?);
    }

    let viewer = if s.viewer { Some(super::view::Viewer::start(&ctx.bin_dir, &instance, dir)?) } else { None };
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let streamer = {
        let (t, stop, sent, rate) = (target.clone(), stop.clone(), sent.clone(), s.rate);
        std::thread::Builder::new()
            .name("bench-client".into())
            .spawn(move || stream(t, model_kind, rate, stop, sent))?
    };
    let mut result = measure(ctx, &d, dir, &live, &sent, sim.as_mut(), &mut daemon);
    stop.store(true, Ordering::Relaxed);
    if let Some(v) = viewer {
        let n = v.received.load(Ordering::Relaxed) as f64;
        if let Ok(c) = &mut result {
            c.insert("viewer_messages", n);
        }
        v.finish().context("the Foxglove viewer")?;
    }
    let streamed = streamer.join().map_err(|_| anyhow!("the client thread panicked"))?;
    // End: the robot first (its histograms and summary), then the daemon.
    let mut sim_summary = BTreeMap::new();
    if let Some(mut p) = sim {
        p.stop(libc::SIGINT, Duration::from_secs(5));
        sim_summary = configs::sim_summary(&std::fs::read_to_string(dir.join("lwr-sim.out")).unwrap_or_default());
    }
    let _ = d.shutdown();
    if daemon.stop(0, Duration::from_secs(10)).is_none() {
        eprintln!("    reblendd did not exit within 10 s of shutdown: killed");
    }
    let counters = result?;
    streamed.context("the streaming client")?;
    Ok(Outcome { scenario: s.clone(), dir: dir.to_path_buf(), error: None, counters, sim: sim_summary })
}

/// Warm-up (movement running), the window, the snapshot; counters over the window.
fn measure(
    ctx: &Ctx,
    d: &Daemon,
    dir: &Path,
    live: &Path,
    sent: &AtomicU64,
    mut sim: Option<&mut Proc>,
    daemon: &mut Proc,
) -> Result<BTreeMap<&'static str, f64>> {
    // Warm-up: until the movement runs (the robot grants command mode after its quality
    // window), then one more second.
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut k = Keeper::default();
    while k.keep_moving(d)? != ControllerState::Running {
        if interrupted() {
            bail!("interrupted");
        }
        if let Some(p) = sim.as_deref_mut()
            && let Some(st) = p.exited()
        {
            bail!("lwr-sim exited ({st}); see {}", dir.join("lwr-sim.log").display());
        }
        if Instant::now() > deadline {
            bail!("the movement did not start within 30 s; see {}", dir.join("reblendd.log").display());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(1));
    k = Keeper::default();
    d.write_stats(true).context("opening the window (write-stats --reset)")?;
    if let Some(p) = sim {
        p.signal(libc::SIGUSR2); // the robot opens its window too
    }
    let t0 = Instant::now();
    let steal0 = steal_s();
    let (s0, sent0) = (d.status()?, sent.load(Ordering::Relaxed));
    while t0.elapsed().as_secs_f64() < ctx.seconds {
        if interrupted() {
            bail!("interrupted");
        }
        if let Some(st) = daemon.exited() {
            bail!("reblendd exited during the run ({st}); see {}", dir.join("reblendd.log").display());
        }
        k.keep_moving(d)?;
        std::thread::sleep(Duration::from_millis(100));
    }
    d.write_stats(false).context("closing the window (write-stats)")?;
    let (s1, sent1, secs) = (d.status()?, sent.load(Ordering::Relaxed), t0.elapsed().as_secs_f64());
    let steal = steal_between(steal0, steal_s());
    let out = dir.join("daemon");
    std::fs::create_dir_all(&out)?;
    for e in std::fs::read_dir(live).with_context(|| format!("reading {}", live.display()))? {
        let p = e?.path();
        if p.extension().is_some_and(|x| x == "hgrm" || x == "counts") {
            std::fs::copy(&p, out.join(p.file_name().unwrap_or_default()))?;
        }
    }
    let mut counters = window_counters(&s0, &s1, sent1 - sent0, secs, k.starts, k.resets);
    counters.extend(steal);
    Ok(counters)
}

/// Keeps a movement running: start on Ready or Done, reset a Fault; counts both.
#[derive(Default)]
struct Keeper {
    starts: u64,
    resets: u64,
}

impl Keeper {
    fn keep_moving(&mut self, d: &Daemon) -> Result<ControllerState> {
        let state = ControllerState::from_code(d.status()?.state).unwrap_or(ControllerState::Idle);
        match state {
            ControllerState::Ready | ControllerState::Done if d.start().is_ok() => self.starts += 1,
            ControllerState::Fault => {
                let _ = d.reset();
                self.resets += 1;
            }
            _ => {}
        }
        Ok(state)
    }
}

fn window_counters(
    a: &Telemetry,
    b: &Telemetry,
    sent: u64,
    secs: f64,
    starts: u64,
    resets: u64,
) -> BTreeMap<&'static str, f64> {
    let d = |x: u64, y: u64| y.saturating_sub(x) as f64;
    BTreeMap::from([
        ("seconds", secs),
        ("ticks", d(a.tick, b.tick)),
        ("missed_periods", d(a.missed_periods, b.missed_periods)),
        ("rt_allocations", b.rt_allocations as f64),
        ("env_sent", sent as f64),
        ("env_received", d(a.env_received, b.env_received)),
        ("env_applied", d(a.env_applied, b.env_applied)),
        ("env_rejected", d(a.env_rejected, b.env_rejected)),
        ("env_superseded", d(a.env_superseded, b.env_superseded)),
        ("starts", starts as f64),
        ("resets", resets as f64),
    ])
}
