//! Online subcommands: talk to a running reblendd over iceoryx2.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use reblend_client::{ANSWER_TIMEOUT, Daemon, describe};
use reblend_ipc::{self as ipc, Command, Telemetry};
use reblend_maths::model::Model;

use crate::args::Vector;

/// `--instance` for every online command.
#[derive(clap::Args, Clone)]
pub struct Target {
    /// reblendd instance to talk to.
    #[arg(long, default_value = "default")]
    pub instance: String,
}

/// Arguments of `reblend status`.
#[derive(clap::Args)]
pub struct StatusArgs {
    /// Print one JSON object (the fields of the Python client's `Status`) instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    target: Target,
}

pub fn status(a: StatusArgs) -> Result<()> {
    let t = Daemon::connect(&a.target.instance)?.status()?;
    if a.json {
        println!("{}", reblend_client::status_json(&t));
    } else {
        println!("{}", describe(&t));
    }
    Ok(())
}

/// Fails if a reblendd already serves `instance`: a tool that starts its own must not
/// drive, and at its end shut down, someone else's.
pub fn refuse_if_served(instance: &str) -> Result<()> {
    if let Ok(d) = Daemon::connect(instance)
        && d.status().is_ok()
    {
        bail!(
            "a reblendd already serves instance '{instance}': this command starts its own; choose another --instance (or leave it out)"
        );
    }
    Ok(())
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
        if let Ok(d) = Daemon::connect(&target.instance)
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

/// A simple command with no arguments.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Simple {
    Start,
    Stop,
    Reset,
    Home,
    Status,
    Shutdown,
}

pub fn simple(cmd: Simple, t: Target) -> Result<()> {
    if let Simple::Stop = cmd {
        // Over the stop service: it gets through while other processes hold every
        // connection of the command service (reblend_client::stop).
        println!("{}", reblend_client::stop(&t.instance)?);
        return Ok(());
    }
    let d = Daemon::connect(&t.instance)?;
    let command = match cmd {
        Simple::Start => Command::Start,
        Simple::Stop => Command::Stop,
        Simple::Reset => Command::Reset,
        Simple::Home => Command::Home,
        Simple::Status => Command::Status,
        Simple::Shutdown => Command::Shutdown,
    };
    let r = d.call(&command)?;
    if let Simple::Status = cmd {
        println!("{}", describe(&r.status));
    } else {
        println!("{}", r.message.get().unwrap_or(""));
    }
    match cmd {
        Simple::Reset => held_after_reset(&d),
        Simple::Shutdown => {
            drop(d);
            exited(&t.instance, SHUTDOWN_WAIT)
        }
        _ => Ok(()),
    }
}

/// How long `reblend shutdown` waits for the daemon to exit (it holds the arm, finishes a
/// recording and writes its statistics first).
const SHUTDOWN_WAIT: Duration = Duration::from_secs(15);

/// A reset is only worth reporting if the fault's cause went: fails when the daemon
/// faults again within [`reblend_client::RECOVER_HOLD`] and its ticks (a robot
/// still gone).
fn held_after_reset(d: &Daemon) -> Result<()> {
    use reblend_client::{RECOVER_HOLD, RECOVER_HOLD_TICKS, fault_within};
    let never = std::sync::atomic::AtomicBool::new(false);
    if let Some(f) = fault_within(d, RECOVER_HOLD, &never)? {
        bail!(
            "the daemon faulted again within {:.1} s and {RECOVER_HOLD_TICKS} ticks of the reset: {}",
            RECOVER_HOLD.as_secs_f64(),
            f.describe()
        );
    }
    Ok(())
}

/// Waits until the daemon serving `instance` has exited, at most `within`.
fn exited(instance: &str, within: Duration) -> Result<()> {
    let until = Instant::now() + within;
    while ipc::daemon_alive(instance) {
        if Instant::now() > until {
            bail!("reblendd on instance '{instance}' has not exited {} s after the shutdown request", within.as_secs());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    println!("reblendd on instance '{instance}' exited");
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
    let d = Daemon::connect(&a.target.instance)?;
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
    let d = Daemon::connect(&a.target.instance)?;
    println!("{}", d.load(text)?);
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
    let d = Daemon::connect(&a.target.instance)?;
    println!("{}", d.set_alpha_s(a.alpha_s)?);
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
    /// Rows per second when streaming (with --from) [default: 10].
    #[arg(long, allow_negative_numbers = true)]
    rate: Option<f64>,
    /// Send the file this many times over (at least 1; with --from) [default: 1].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    repeat: Option<u64>,
    #[command(flatten)]
    target: Target,
}

/// The largest CSV `reblend state --from` reads \[bytes\] (64 MiB: a million states of
/// eight components).
pub const MAX_STATES_BYTES: u64 = 64 << 20;

/// Reads `state --from`'s file: a regular file (not a device or FIFO) of at most
/// [`MAX_STATES_BYTES`].
fn read_states_text(path: &PathBuf) -> Result<String> {
    use std::io::Read;
    let f = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let m = f.metadata().with_context(|| format!("reading {}", path.display()))?;
    if !m.is_file() {
        bail!("{}: not a regular file (a device, FIFO or directory): --from reads a CSV file", path.display());
    }
    let too_big = || anyhow::anyhow!("{}: more than the {} MiB --from reads", path.display(), MAX_STATES_BYTES >> 20);
    if m.len() > MAX_STATES_BYTES {
        return Err(too_big());
    }
    let mut bytes = Vec::with_capacity(m.len() as usize);
    f.take(MAX_STATES_BYTES + 1).read_to_end(&mut bytes).with_context(|| format!("reading {}", path.display()))?;
    if bytes.len() as u64 > MAX_STATES_BYTES {
        return Err(too_big());
    }
    String::from_utf8(bytes).map_err(|_| anyhow::anyhow!("{}: not UTF-8 text", path.display()))
}

fn read_states(path: &PathBuf) -> Result<Vec<Vec<f64>>> {
    let text = read_states_text(path)?;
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
    if a.from.is_none() && (a.rate.is_some() || a.repeat.is_some()) {
        bail!("--rate and --repeat pace a stream: they need --from FILE (one state is sent once)");
    }
    let (rate, repeat) = (a.rate.unwrap_or(10.0), a.repeat.unwrap_or(1));
    if !(rate.is_finite() && (0.01..=100_000.0).contains(&rate)) {
        bail!("--rate must be from 0.01 to 100000 Hz, got {rate:?}");
    }
    let d = Daemon::connect(&a.target.instance)?;
    let mut publisher = d.env_publisher()?;
    let period = Duration::from_secs_f64(1.0 / rate);
    let start = Instant::now();
    let mut sent = 0u64;
    for _ in 0..repeat {
        for q in &rows {
            let next = start + period.mul_f64(sent as f64);
            if let Some(wait) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            publisher.send(q)?;
            sent += 1;
        }
    }
    // This publisher's own account, not the telemetry's counters (every client's
    // together: another client's rejection or gap was reported as this one's). Wait until
    // the daemon has read every update of this publisher's, or counted it dropped (lost
    // unread while its ingest thread was starved), and its control loop has taken them.
    let deadline = Instant::now() + ANSWER_TIMEOUT;
    let mut acct = d.env_account(&publisher)?;
    while acct.received + acct.dropped < sent && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
        acct = d.env_account(&publisher)?;
    }
    while acct.received > 0 && d.status()?.env_received < acct.forwarded && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(2));
    }
    let (received, dropped, rejected) = (acct.received, acct.dropped, acct.rejected);
    println!(
        "sent {sent} update(s); the daemon received {received}: {} valid (applied, or superseded within a tick), {rejected} rejected; {dropped} dropped unread",
        acct.valid
    );
    if received + dropped < sent {
        bail!(
            "the daemon accounted for only {} of {sent} updates within {} s",
            received + dropped,
            ANSWER_TIMEOUT.as_secs()
        );
    }
    if dropped > 0 {
        bail!("{dropped} update(s) were dropped before the daemon read them (it was starved of CPU)");
    }
    if rejected > 0 {
        let sent_dim = rows.last().map_or(0, Vec::len);
        bail!("{rejected} update(s) rejected: {}", acct.rejection(sent_dim));
    }
    if acct.unknown > 0 {
        bail!(
            "{} update(s) arrived while the daemon swapped its model: whether they were applied cannot be told (send again)",
            acct.unknown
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
    /// One JSON object per line per refresh (the fields of `reblend status --json`).
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    target: Target,
}

pub fn monitor(a: MonitorArgs) -> Result<()> {
    if !(a.refresh.is_finite() && (0.01..=100.0).contains(&a.refresh)) {
        bail!("--refresh must be from 0.01 to 100 per second, got {:?}", a.refresh);
    }
    if let Some(s) = a.seconds
        && !(s.is_finite() && s > 0.0 && s <= 1e9)
    {
        bail!("--seconds must be positive (and at most 1e9)");
    }
    let d = Daemon::connect(&a.target.instance)?;
    d.status()?; // is it alive?
    let sub = d.telemetry()?;
    let tty = std::io::stdout().is_terminal();
    let end = a.seconds.map(|s| Instant::now() + Duration::from_secs_f64(s));
    let every = Duration::from_secs_f64(1.0 / a.refresh);
    let mut last_print = Instant::now() - every;
    let mut last_seen = Instant::now();
    let mut latest: Option<Telemetry> = None;
    loop {
        if let Some(t) = sub.latest()? {
            latest = Some(t);
            last_seen = Instant::now();
        }
        if last_print.elapsed() >= every
            && let Some(t) = &latest
        {
            let text = describe(t);
            if a.json {
                println!("{}", reblend_client::status_json(t));
            } else if tty {
                print!("\x1b[2J\x1b[H{text}\n(instance '{}'; Ctrl-C to quit)\n", d.instance());
            } else {
                println!("{text}\n");
            }
            let _ = std::io::stdout().flush();
            last_print = Instant::now();
        }
        if last_seen.elapsed() > ANSWER_TIMEOUT {
            bail!(
                "no telemetry from instance '{}' for {} s: the daemon stopped",
                d.instance(),
                ANSWER_TIMEOUT.as_secs()
            );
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
    /// The α_m of the model the daemon runs. The daemon blends with its own model's α_m and
    /// only takes M; with this, the metric goes as √(α_file/α_running)·Z, so the daemon
    /// weighs by α_file·M_file exactly as `reblend load FILE` would. Without it the file's
    /// α_m is not sent (the command says so when it is not 1).
    #[arg(long)]
    alpha_model: Option<f64>,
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
    let metric = match a.alpha_model {
        Some(running) => {
            if !(running.is_finite() && running > 0.0) {
                bail!("--alpha-model must be positive and finite, got {running}");
            }
            metric
                .scaled(m.alpha_m / running)
                .map_err(|e| anyhow!("the metric scaled by {} / {running}: {e}", m.alpha_m))?
        }
        None => metric.clone(),
    };
    let d = Daemon::connect(&a.target.instance)?;
    println!("{}", d.set_metric(&metric)?);
    if a.alpha_model.is_none() && m.alpha_m != 1.0 {
        println!(
            "note: {}'s α_m = {} was not sent: the daemon weighs by its running model's α_m times this M; give \
             --alpha-model (the running model's α_m) to weigh by {}·M, or load the file",
            a.model.display(),
            m.alpha_m,
            m.alpha_m
        );
    }
    Ok(())
}
