//! Online subcommands: talk to a running reblendd over iceoryx2.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use reblend::ipc::{
    self, CommandCode, EnvUpdate, RejectReason, Reply, ReplyCode, Request, ServiceNames, State, Telemetry,
};
use reblend::model::Model;
use reblend::rt::monotonic_ns;

use crate::args::Vector;

/// How long a client waits for the daemon before saying it is not running.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(3);
/// How long a request waits for its reply before it is sent again.
const RESEND_AFTER: Duration = Duration::from_millis(500);

/// A request id unique across clients: this process's id and start time, and a counter.
fn next_request_id() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    static BASE: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    let base = *BASE.get_or_init(|| {
        let pid = u64::from(std::process::id());
        (pid << 40) ^ (reblend::rt::monotonic_ns() << 8).rotate_left(17)
    });
    (base ^ N.fetch_add(1, Ordering::Relaxed).wrapping_mul(0x9E37_79B9_7F4A_7C15)) | 1
}

/// `--instance` for every online command.
#[derive(clap::Args, Clone)]
pub struct Target {
    /// reblendd instance to talk to.
    #[arg(long, default_value = "default")]
    pub instance: String,
}

/// Waits until the daemon just started as `child` answers on `target`, at most `within`;
/// fails naming its log when it exits first or stays silent.
pub fn await_daemon(
    target: &Target,
    child: &mut crate::child::Proc,
    within: Duration,
    log: &std::path::Path,
) -> Result<Daemon> {
    let deadline = Instant::now() + within;
    loop {
        if let Ok(d) = Daemon::connect(target)
            && d.status().is_ok()
        {
            return Ok(d);
        }
        if let Some(st) = child.exited() {
            bail!("reblendd exited at start ({st}); see {}", log.display());
        }
        if Instant::now() > deadline {
            bail!("reblendd did not answer within {} s; see {}", within.as_secs(), log.display());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A connection to one daemon instance.
pub struct Daemon {
    instance: String,
    names: ServiceNames,
    node: iceoryx2::node::Node<ipc::Iox>,
    client: iceoryx2::port::client::Client<ipc::Iox, Request, (), Reply, ()>,
    /// Wakes the daemon's command thread after each request.
    wake: ipc::Waker,
}

fn not_running(instance: &str) -> anyhow::Error {
    anyhow!("no reblendd instance '{instance}' is running")
}

impl Daemon {
    /// Opens the instance's command service; fails with "no reblendd instance 'X' is running".
    pub fn connect(t: &Target) -> Result<Self> {
        ipc::check_instance(&t.instance).map_err(|e| anyhow!("--instance: {e}"))?;
        let names = ServiceNames::new(&t.instance);
        let node = ipc::node(&format!("reblend-cli-{}", std::process::id())).map_err(|e| anyhow!(e))?;
        let service = ipc::command_service(&node, &names, false).map_err(|_| not_running(&t.instance))?;
        let client = service.client_builder().create().map_err(|e| anyhow!("command client: {e:?}"))?;
        let wake = ipc::Waker::open(&node, &names.command_ready);
        Ok(Self { instance: t.instance.clone(), names, node, client, wake })
    }

    /// Sends a request and waits for the reply. Without one within [`RESEND_AFTER`] the
    /// same request (same id) goes again: iceoryx2 0.10 drops a request without a reply
    /// when the client's response connection is not up yet (and a daemon restarting loses
    /// what it held); the daemon answers a repeated id from its cache, so nothing runs twice.
    pub fn request(&self, mut req: Request) -> Result<Reply> {
        req.id = next_request_id();
        let deadline = Instant::now() + ANSWER_TIMEOUT;
        while Instant::now() < deadline {
            let pending = self.client.send_copy(req).map_err(|e| anyhow!("sending the request: {e:?}"))?;
            self.wake.wake();
            let resend = Instant::now() + RESEND_AFTER;
            while Instant::now() < resend.min(deadline) {
                match pending.receive() {
                    Ok(Some(r)) => return Ok(*r.payload()),
                    Ok(None) => std::thread::sleep(Duration::from_millis(1)),
                    Err(e) => bail!("receiving the reply: {e:?}"),
                }
            }
        }
        Err(anyhow!("{} (no answer within {} s)", not_running(&self.instance), ANSWER_TIMEOUT.as_secs()))
    }

    /// Sends a request; a reply other than Ok becomes an error carrying the daemon's message.
    pub fn call(&self, req: Request) -> Result<Reply> {
        let r = self.request(req)?;
        let msg = r.message.get().unwrap_or("(unreadable message)").to_string();
        match ReplyCode::from_code(r.code) {
            Some(ReplyCode::Ok) => Ok(r),
            Some(code) => bail!("reblendd refused ({code:?}): {msg}"),
            None => bail!("reblendd answered with unknown code {}: {msg}", r.code),
        }
    }

    /// Current telemetry.
    pub fn status(&self) -> Result<Telemetry> {
        Ok(self.call(Request::new(CommandCode::Status))?.status)
    }

    /// Makes the daemon write its `.hgrm` files (and, with `reset`, empty its histograms);
    /// returns its message naming the files.
    pub fn write_stats(&self, reset: bool) -> Result<String> {
        let mut req = Request::new(CommandCode::WriteStats);
        req.value = if reset { 1.0 } else { 0.0 };
        Ok(self.call(req)?.message.get().unwrap_or("").to_string())
    }

    /// The notifier to wake the daemon's env thread after publishing updates.
    pub fn env_waker(&self) -> ipc::Waker {
        ipc::Waker::open(&self.node, &self.names.env_ready)
    }

    /// The instance's env service (to publish environment updates).
    pub fn env_service(&self) -> Result<ipc::EnvService> {
        ipc::env_service(&self.node, &self.names, false).map_err(|_| not_running(&self.instance))
    }
}

fn state_name(t: &Telemetry) -> &'static str {
    State::from_code(t.state).map_or("unknown", State::name)
}

/// One human-readable status block.
pub fn describe(t: &Telemetry) -> String {
    let q: Vec<String> = t.q[..(t.q_dim as usize).min(ipc::MAX_Q)].iter().map(|v| format!("{v:.3}")).collect();
    let sp: Vec<String> = t.setpoint[..(t.dofs as usize).min(ipc::MAX_DOF)].iter().map(|v| format!("{v:.3}")).collect();
    let top: Vec<String> =
        t.top_index.iter().zip(&t.top_weight).filter(|(_, w)| **w > 0.0).map(|(i, w)| format!("#{i}:{w:.3}")).collect();
    format!(
        "state {}  tick {}  phase {:.3}  model generation {}\n\
         wake latency {:.1} µs (max {:.1})  compute {:.1} µs (max {:.1})  missed periods {}\n\
         env updates: {} received = {} applied + {} rejected + {} superseded (last rejection: {})\n\
         q = [{}]  weights {}\n\
         setpoint [rad] = [{}]\n\
         RT allocations after warm-up: {}  faults: {}  limited ticks: {}  real-time settings: {}",
        state_name(t),
        t.tick,
        t.phase,
        t.model_generation,
        t.wake_latency_ns as f64 / 1e3,
        t.wake_latency_max_ns as f64 / 1e3,
        t.compute_ns as f64 / 1e3,
        t.compute_max_ns as f64 / 1e3,
        t.missed_periods,
        t.env_received,
        t.env_applied,
        t.env_rejected,
        t.env_superseded,
        RejectReason::from_code(t.last_reject).map_or("unknown", RejectReason::describe),
        q.join(", "),
        top.join(" "),
        sp.join(", "),
        t.rt_allocations,
        t.faults,
        t.limited_ticks,
        if t.realtime_ok != 0 { "as requested" } else { "DEGRADED (see the daemon's start-up log)" }
    )
}

/// A simple command with no arguments.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Simple {
    Start,
    Stop,
    Reset,
    Status,
    Shutdown,
}

pub fn simple(cmd: Simple, t: Target) -> Result<()> {
    let d = Daemon::connect(&t)?;
    let code = match cmd {
        Simple::Start => CommandCode::Start,
        Simple::Stop => CommandCode::Stop,
        Simple::Reset => CommandCode::Reset,
        Simple::Status => CommandCode::Status,
        Simple::Shutdown => CommandCode::Shutdown,
    };
    let r = d.call(Request::new(code))?;
    if let Simple::Status = cmd {
        println!("{}", describe(&r.status));
    } else {
        println!("{}", r.message.get().unwrap_or(""));
    }
    Ok(())
}

/// Arguments of `reblend write-stats`.
#[derive(clap::Args)]
pub struct WriteStatsArgs {
    /// After writing, empty the histograms: the next files cover only what follows.
    #[arg(long)]
    reset: bool,
    #[command(flatten)]
    target: Target,
}

pub fn write_stats(a: WriteStatsArgs) -> Result<()> {
    let d = Daemon::connect(&a.target)?;
    println!("{}", d.write_stats(a.reset)?);
    Ok(())
}

/// Arguments of `reblend load`.
#[derive(clap::Args)]
pub struct LoadArgs {
    /// Model file for the daemon to load (the daemon reads it; give a path it can see).
    model: PathBuf,
    #[command(flatten)]
    target: Target,
}

pub fn load(a: LoadArgs) -> Result<()> {
    // Check the file here too, for a clear local error before the daemon is bothered.
    Model::load(&a.model)?;
    let path = std::fs::canonicalize(&a.model).with_context(|| format!("resolving {}", a.model.display()))?;
    let text = path.to_str().ok_or_else(|| anyhow!("{} is not valid UTF-8", path.display()))?;
    if text.len() > ipc::TEXT {
        bail!("the model path is longer than {} bytes", ipc::TEXT);
    }
    let d = Daemon::connect(&a.target)?;
    let mut req = Request::new(CommandCode::LoadModel);
    req.text = ipc::Text::new(text);
    println!("{}", d.call(req)?.message.get().unwrap_or(""));
    Ok(())
}

/// Arguments of `reblend set-alpha-s`.
#[derive(clap::Args)]
pub struct AlphaArgs {
    /// α_s of eq. 12 [1/s].
    #[arg(allow_negative_numbers = true)]
    alpha_s: f64,
    #[command(flatten)]
    target: Target,
}

pub fn set_alpha_s(a: AlphaArgs) -> Result<()> {
    if !(a.alpha_s.is_finite() && a.alpha_s > 0.0) {
        bail!("α_s must be a positive number of 1/s, got {}", a.alpha_s);
    }
    let d = Daemon::connect(&a.target)?;
    let mut req = Request::new(CommandCode::SetAlphaS);
    req.value = a.alpha_s;
    println!("{}", d.call(req)?.message.get().unwrap_or(""));
    Ok(())
}

/// Arguments of `reblend state`.
#[derive(clap::Args)]
pub struct StateArgs {
    /// One environment state, comma-separated (e.g. 0.8,0.6).
    #[arg(allow_hyphen_values = true, conflicts_with = "from", required_unless_present = "from")]
    q: Option<Vector>,
    /// Stream states from a CSV file (one state per row; a header line and `#` comments are skipped).
    #[arg(long)]
    from: Option<PathBuf>,
    /// Rows per second when streaming.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    rate: f64,
    /// Repeat the file this many times.
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    #[command(flatten)]
    target: Target,
}

fn read_states(path: &PathBuf) -> Result<Vec<Vec<f64>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut rows = Vec::new();
    let mut dim = None;
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        match l.parse::<Vector>() {
            Ok(v) => {
                if *dim.get_or_insert(v.0.len()) != v.0.len() {
                    bail!(
                        "{}:{}: {} components, earlier rows have {}",
                        path.display(),
                        i + 1,
                        v.0.len(),
                        dim.unwrap_or(0)
                    );
                }
                if v.0.len() > ipc::MAX_Q {
                    bail!("{}:{}: at most {} components", path.display(), i + 1, ipc::MAX_Q);
                }
                rows.push(v.0);
            }
            Err(e) if rows.is_empty() && dim.is_none() && l.chars().any(|c| c.is_ascii_alphabetic()) => {
                let _ = e; // a header line
            }
            Err(e) => bail!("{}:{}: {e}", path.display(), i + 1),
        }
    }
    if rows.is_empty() {
        bail!("{}: no states", path.display());
    }
    Ok(rows)
}

pub fn state(a: StateArgs) -> Result<()> {
    let rows = match (&a.q, &a.from) {
        (Some(q), _) => {
            if q.0.len() > ipc::MAX_Q {
                bail!("at most {} components", ipc::MAX_Q);
            }
            vec![q.0.clone()]
        }
        (None, Some(p)) => read_states(p)?,
        (None, None) => bail!("give a state or --from FILE"),
    };
    if !(a.rate.is_finite() && a.rate > 0.0 && a.rate <= 100_000.0) {
        bail!("--rate must be between 0 and 100000 Hz, got {}", a.rate);
    }
    let d = Daemon::connect(&a.target)?;
    let before = d.status()?;
    let env = d.env_service()?;
    let publisher =
        env.publisher_builder().max_loaned_samples(1).create().map_err(|e| anyhow!("env publisher: {e:?}"))?;
    let waker = d.env_waker();
    let period = Duration::from_secs_f64(1.0 / a.rate);
    let start = Instant::now();
    let mut sent = 0u64;
    for _ in 0..a.repeat.max(1) {
        for q in &rows {
            let next = start + period.mul_f64(sent as f64);
            if let Some(wait) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            publisher.send_copy(EnvUpdate::new(sent, monotonic_ns(), q)).map_err(|e| anyhow!("sending: {e:?}"))?;
            waker.wake();
            sent += 1;
        }
    }
    // Wait until the daemon has seen every update (it drains once per tick).
    let deadline = Instant::now() + ANSWER_TIMEOUT;
    let mut after = d.status()?;
    while after.env_received < before.env_received + sent && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
        after = d.status()?;
    }
    let received = after.env_received - before.env_received;
    let rejected = after.env_rejected - before.env_rejected;
    println!(
        "sent {sent} update(s); the daemon received {received}: {} applied, {} superseded, {rejected} rejected",
        after.env_applied - before.env_applied,
        after.env_superseded - before.env_superseded
    );
    if received < sent {
        bail!("the daemon received only {received} of {sent} updates within {} s", ANSWER_TIMEOUT.as_secs());
    }
    if rejected > 0 {
        bail!(
            "{rejected} update(s) rejected: {}",
            RejectReason::from_code(after.last_reject).map_or("unknown reason", RejectReason::describe)
        );
    }
    Ok(())
}

/// Arguments of `reblend monitor`.
#[derive(clap::Args)]
pub struct MonitorArgs {
    /// Stop after this many seconds (default: until interrupted).
    #[arg(long, allow_negative_numbers = true)]
    seconds: Option<f64>,
    /// Screen refreshes per second.
    #[arg(long, default_value_t = 4.0, allow_negative_numbers = true)]
    refresh: f64,
    #[command(flatten)]
    target: Target,
}

pub fn monitor(a: MonitorArgs) -> Result<()> {
    if !(a.refresh.is_finite() && a.refresh > 0.0 && a.refresh <= 100.0) {
        bail!("--refresh must be between 0 and 100 per second");
    }
    if let Some(s) = a.seconds
        && !(s.is_finite() && s > 0.0 && s <= 1e9)
    {
        bail!("--seconds must be positive (and at most 1e9)");
    }
    let d = Daemon::connect(&a.target)?;
    d.status()?; // is it alive?
    let tel = ipc::telemetry_service(&d.node, &d.names, false).map_err(|_| not_running(&d.instance))?;
    let sub = tel
        .subscriber_builder()
        .buffer_size(ipc::qos::TELEMETRY_BUFFER)
        .create()
        .map_err(|e| anyhow!("telemetry subscriber: {e:?}"))?;
    let tty = std::io::stdout().is_terminal();
    let end = a.seconds.map(|s| Instant::now() + Duration::from_secs_f64(s));
    let every = Duration::from_secs_f64(1.0 / a.refresh);
    let mut last_print = Instant::now() - every;
    let mut last_seen = Instant::now();
    let mut latest: Option<Telemetry> = None;
    loop {
        while let Ok(Some(s)) = sub.receive() {
            latest = Some(*s.payload());
            last_seen = Instant::now();
        }
        if last_print.elapsed() >= every
            && let Some(t) = &latest
        {
            let text = describe(t);
            if tty {
                print!("\x1b[2J\x1b[H{text}\n(instance '{}'; Ctrl-C to quit)\n", d.instance);
            } else {
                println!("{text}\n");
            }
            let _ = std::io::stdout().flush();
            last_print = Instant::now();
        }
        if last_seen.elapsed() > ANSWER_TIMEOUT {
            bail!("no telemetry from instance '{}' for {} s: the daemon stopped", d.instance, ANSWER_TIMEOUT.as_secs());
        }
        if end.is_some_and(|e| Instant::now() >= e) {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Arguments of `reblend set-metric`.
#[derive(clap::Args)]
pub struct MetricArgs {
    /// Model file whose metric to send (e.g. the output of `reblend learn`).
    #[arg(long)]
    model: PathBuf,
    /// Send the model's metric before RL (`initial_metric`) instead.
    #[arg(long)]
    initial: bool,
    #[command(flatten)]
    target: Target,
}

pub fn set_metric(a: MetricArgs) -> Result<()> {
    let m = Model::load(&a.model)?;
    let metric = if a.initial {
        m.initial_metric.as_ref().ok_or_else(|| anyhow!("{} has no initial_metric", a.model.display()))?
    } else {
        &m.metric
    };
    let n = metric.dim();
    if n > ipc::MAX_Q {
        bail!("metric dimension {n} exceeds {}", ipc::MAX_Q);
    }
    let d = Daemon::connect(&a.target)?;
    let mut req = Request::new(CommandCode::SetMetric);
    req.metric_dim = n as u32;
    req.metric[..n * n].copy_from_slice(metric.z());
    println!("{}", d.call(req)?.message.get().unwrap_or(""));
    Ok(())
}
