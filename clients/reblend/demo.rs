//! `reblend demo`: start reblendd with the default robot (loopback) and a default model,
//! stream a moving environment state at 10 Hz (the paper's update rate), show live status,
//! and end with a latency summary from the daemon's own statistics.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use reblend::ipc::{self, CommandCode, EnvUpdate, Request, State};
use reblend::learn::init::{InitMethod, initial_metric};
use reblend::rt::{hgrm, monotonic_ns};
use reblend::tasks::reach_standin;

use crate::online::{Daemon, Target};

/// Arguments of `reblend demo`.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Instance name for the demo's daemon [default: demo-PID].
    #[arg(long)]
    instance: Option<String>,
    /// Directory for the model, the daemon's log and statistics [default: a new temp dir].
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Longest the demo runs [s].
    #[arg(long, default_value_t = 15.0, allow_negative_numbers = true)]
    seconds: f64,
}

/// Kills and reaps the daemon on every exit path.
struct Guard(Option<Child>);

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn reblendd_path() -> Result<PathBuf> {
    let me = std::env::current_exe().context("locating this executable")?;
    let p = me.with_file_name("reblendd");
    if !p.exists() {
        bail!("{} not found: build it first (cargo build --release)", p.display());
    }
    Ok(p)
}

fn percentile(rows: &[(f64, f64, u64)], p: f64) -> f64 {
    rows.iter().find(|r| r.1 >= p).or(rows.last()).map_or(f64::NAN, |r| r.0)
}

fn summary(dir: &Path, name: &str) -> Result<String> {
    let path = dir.join(format!("{name}.hgrm"));
    let rows = hgrm::parse(&std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let n = rows.last().map_or(0, |r| r.2);
    Ok(format!(
        "{:>9.1} {:>9.1} {:>9.1} {:>9.1}  µs  ({n} samples)",
        percentile(&rows, 0.5),
        percentile(&rows, 0.99),
        percentile(&rows, 0.999),
        rows.last().map_or(f64::NAN, |r| r.0)
    ))
}

pub fn run(a: DemoArgs) -> Result<()> {
    if !(a.seconds.is_finite() && a.seconds >= 2.0 && a.seconds <= 3600.0) {
        bail!("--seconds must be between 2 and 3600");
    }
    let instance = a.instance.unwrap_or_else(|| format!("demo-{}", std::process::id()));
    ipc::check_instance(&instance).map_err(|e| anyhow!("--instance: {e}"))?;
    let dir = a.dir.unwrap_or_else(|| std::env::temp_dir().join(format!("reblend-demo-{}", std::process::id())));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let daemon_bin = reblendd_path()?;

    println!("1/4 fitting the default model: {} (15 joint-space demonstrations, 7 DoF, 30 basis)", reach_standin::NAME);
    let mut model = reach_standin::model()?;
    model.metric = initial_metric(&model.db, InitMethod::Mds, 1001)?;
    // The stand-in has no reward to learn the metric's scale from: choose α_m so that an
    // entry one grid step (0.1 m in x) away weighs e^-1 of one at the query.
    model.alpha_m = 1.0 / model.metric.dist_sq(&[0.1, 0.0], &[0.0, 0.0]);
    println!(
        "    MDS metric M = {:.3?}, α_m = {:.0} (one grid step away weighs e^-1)",
        model.metric.m_rows(),
        model.alpha_m
    );
    let model_path = dir.join("model.json");
    model.save(&model_path)?;

    println!("2/4 starting reblendd (instance '{instance}', loopback robot, 1 kHz)");
    let log = std::fs::File::create(dir.join("reblendd.log"))?;
    let child = Command::new(&daemon_bin)
        .args(["--instance", &instance, "--model"])
        .arg(&model_path)
        .arg("--stats-dir")
        .arg(dir.join("stats"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", daemon_bin.display()))?;
    let mut guard = Guard(Some(child));
    let target = Target { instance: instance.clone() };
    let deadline = Instant::now() + Duration::from_secs(10);
    let daemon = loop {
        if let Ok(d) = Daemon::connect(&target)
            && d.status().is_ok()
        {
            break d;
        }
        if let Some(c) = guard.0.as_mut()
            && let Ok(Some(st)) = c.try_wait()
        {
            bail!("reblendd exited at start ({st}); see {}", dir.join("reblendd.log").display());
        }
        if Instant::now() > deadline {
            bail!("reblendd did not answer within 10 s; see {}", dir.join("reblendd.log").display());
        }
        std::thread::sleep(Duration::from_millis(50));
    };

    println!("3/4 streaming a moving target at 10 Hz and executing (live status every 0.5 s)");
    let env =
        ipc::env_service(&daemon_node(&daemon)?, &ipc::ServiceNames::new(&instance), false).map_err(|e| anyhow!(e))?;
    let publisher = env.publisher_builder().create().map_err(|e| anyhow!("env publisher: {e:?}"))?;
    let path = |t: f64| [0.65 + 0.3 * (0.5 - 0.5 * (0.4 * t).cos()), 0.6 + 0.08 * (0.9 * t).sin()];
    publisher.send_copy(EnvUpdate::new(0, monotonic_ns(), &path(0.0))).map_err(|e| anyhow!("{e:?}"))?;
    std::thread::sleep(Duration::from_millis(50));
    daemon.call(Request::new(CommandCode::Start))?;
    let t0 = Instant::now();
    let (mut seq, mut last_print) = (1u64, Instant::now());
    loop {
        let t = t0.elapsed().as_secs_f64();
        publisher.send_copy(EnvUpdate::new(seq, monotonic_ns(), &path(t))).map_err(|e| anyhow!("{e:?}"))?;
        seq += 1;
        std::thread::sleep(Duration::from_millis(100));
        let s = daemon.status()?;
        if last_print.elapsed() >= Duration::from_millis(500) {
            println!(
                "  t = {t:4.1} s  {:<8} phase {:.2}  q = ({:.3}, {:.3})  joints [rad] {}  wake {:5.1} µs  compute {:4.1} µs",
                State::from_code(s.state).map_or("?", State::name),
                s.phase,
                s.q[0],
                s.q[1],
                s.setpoint[..7].iter().map(|v| format!("{v:+.2}")).collect::<Vec<_>>().join(" "),
                s.wake_latency_ns as f64 / 1e3,
                s.compute_ns as f64 / 1e3
            );
            last_print = Instant::now();
        }
        if State::from_code(s.state) == Some(State::Done) || t > a.seconds {
            break;
        }
    }
    let s = daemon.status()?;
    daemon.call(Request::new(CommandCode::Shutdown))?;
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(c) = guard.0.as_mut()
            && let Ok(Some(st)) = c.try_wait()
        {
            guard.0 = None;
            break st;
        }
        if Instant::now() > deadline {
            bail!("reblendd did not exit within 10 s of shutdown");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    if !status.success() {
        bail!("reblendd exited with {status}; see {}", dir.join("reblendd.log").display());
    }

    println!("4/4 summary");
    println!(
        "  {} ticks, {} missed periods; env updates {} received = {} applied + {} rejected + {} superseded; {} RT allocations after warm-up",
        s.tick, s.missed_periods, s.env_received, s.env_applied, s.env_rejected, s.env_superseded, s.rt_allocations
    );
    let stats = dir.join("stats");
    println!("  {:<26} {:>9} {:>9} {:>9} {:>9}", "", "p50", "p99", "p99.9", "max");
    for (label, name) in [
        ("wake-up latency", "wake_latency"),
        ("tick compute time", "compute"),
        ("env update → setpoint", "env_to_setpoint"),
    ] {
        println!("  {label:<26} {}", summary(&stats, name)?);
    }
    println!("  files: {} (model, reblendd.log, stats/*.hgrm)", dir.display());
    Ok(())
}

fn daemon_node(_d: &Daemon) -> Result<iceoryx2::node::Node<ipc::Iox>> {
    ipc::node(&format!("reblend-demo-{}", std::process::id())).map_err(|e| anyhow!(e))
}
