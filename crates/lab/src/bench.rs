//! `reblend bench`: the latency harness of the whole loop.
//!
//! Every scenario starts its own reblendd (and, for the robot links, its own lwr-sim) on a
//! fresh instance, streams q from a client thread at the scenario's rate, keeps a movement
//! running (start again on Done, reset on Fault, counted), and measures for `--seconds`
//! after a warm-up: `write-stats --reset` opens the window, `write-stats` closes it. The
//! histograms come from the processes themselves (`.hgrm`, raw and corrected for
//! coordinated omission at the 1 ms period); the floor is cyclictest with the same
//! priority, interval and duration, run in the same invocation; the load is
//! `stress-ng --cpu 2` beside the run. Output: one directory per scenario, a percentile plot
//! per metric (SVG + PNG, x = 1/(1−p) on a log axis) and `summary.md`.
//!
//! `--slices N` splits each window into N slices run interleaved (slice 1 of every
//! scenario, slice 2 of every scenario in reverse order, …), each on fresh processes, and
//! adds the slices' lossless histograms (`.counts`) and counters into the scenario's one
//! window: scenarios compared with each other then share the host's minutes slice by slice,
//! not window by window.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use hdrhistogram::Histogram;
use reblend_stats::{self as stats, hgrm};

use reblend_cli::child::spawn_logged;

mod daemon;
mod matrix;
mod report;
mod view;

use matrix::selects;
pub use matrix::{Kind, ModelKind, Scenario, scenarios};

/// Set by SIGINT/SIGTERM: the harness stops after the current scenario's processes are
/// ended, and reports what it has.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Steal time \[s\] in a `/proc/stat` text: the hypervisor kept this VM's runnable vCPUs
/// off a CPU this long, summed over all vCPUs (the `cpu` line's 8th value, in `tick_hz`
/// ticks). `None` if the line is missing or malformed.
pub fn parse_steal(stat: &str, tick_hz: f64) -> Option<f64> {
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let ticks: u64 = line.split_whitespace().nth(8)?.parse().ok()?;
    Some(ticks as f64 / tick_hz)
}

/// This machine's steal time so far [s] (`None` where /proc/stat does not tell).
fn steal_s() -> Option<f64> {
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    parse_steal(&std::fs::read_to_string("/proc/stat").ok()?, if hz > 0 { hz as f64 } else { 100.0 })
}

/// The steal time between two readings, as a counter.
fn steal_between(a: Option<f64>, b: Option<f64>) -> Option<(&'static str, f64)> {
    Some(("steal_s", b? - a?))
}

fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// Arguments of `reblend bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// Measurement window of each scenario [s] (after a warm-up of about 2 s).
    #[arg(long, default_value_t = 60.0, allow_negative_numbers = true)]
    seconds: f64,
    /// 10 s per scenario: proves the harness works end to end; too short to quote tails from.
    #[arg(long, conflicts_with = "seconds")]
    quick: bool,
    /// Output directory (scenario directories, plots, summary.md).
    #[arg(long, default_value = "target/bench-latency")]
    out: PathBuf,
    /// Skip the scenarios under load (stress-ng).
    #[arg(long)]
    no_load: bool,
    /// Run only these scenarios (comma-separated): a scenario's full name selects just it,
    /// any other word every scenario whose name contains it, e.g. `--only floor,loop`.
    /// `--list` shows the names.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// List the scenarios and exit.
    #[arg(long)]
    list: bool,
    /// SCHED_FIFO priority of cyclictest and reblendd's RT thread (lwr-sim runs one below).
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(2..=98))]
    priority: u8,
    /// Run the selection this many times, its order reversed every other round (A B, B A,
    /// A B, …), so that scenarios compared with each other share the host's minutes. Each
    /// round writes `roundK/` with its own summary.md; the top summary.md pairs every
    /// robot link with FRI-UDP and every timer-paced loop with cyclictest, round by round.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
    rounds: u32,
    /// Measure each window as this many slices of `--seconds`/N, interleaved within the round
    /// (slice 1 of every scenario, then slice 2 in reverse order, …), each slice on fresh
    /// processes after its own warm-up; a scenario's figures add up its slices. Each slice
    /// must be at least 1 s. One slice (the default) is one window per scenario.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=60))]
    slices: u32,
}

/// What one scenario produced.
pub struct Outcome {
    pub scenario: Scenario,
    pub dir: PathBuf,
    /// Why the scenario produced no figures (a tool missing, a process failing).
    pub error: Option<String>,
    /// Counters over the window (daemon telemetry at its end minus at its start).
    pub counters: BTreeMap<&'static str, f64>,
    /// lwr-sim's summary line, key → value.
    pub sim: BTreeMap<String, String>,
}

impl Outcome {
    /// A scenario that produced no figures, and why.
    fn failed(scenario: Scenario, dir: PathBuf, e: &anyhow::Error) -> Self {
        Outcome { scenario, dir, error: Some(format!("{e:#}")), counters: BTreeMap::new(), sim: BTreeMap::new() }
    }

    /// The `.hgrm` rows of a metric, if this scenario has it.
    pub fn rows(&self, m: report::Metric, corrected: bool) -> Option<Vec<(f64, f64, u64)>> {
        let (sub, file) = m.file(&self.scenario.kind)?;
        let name = if corrected { format!("{file}_corrected.hgrm") } else { format!("{file}.hgrm") };
        let text = std::fs::read_to_string(self.dir.join(sub).join(name)).ok()?;
        hgrm::parse(&text).ok().filter(|r| !r.is_empty())
    }
}

fn which(cmd: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?.to_str()?.split(':').map(|d| Path::new(d).join(cmd)).find(|p| p.is_file())
}

/// cyclictest and stress-ng, installed from Debian (rt-tests, stress-ng) when missing and
/// this process is root. Each is its path or why it is unavailable.
#[derive(Clone)]
struct Tools {
    cyclictest: Result<PathBuf, String>,
    stress: Result<PathBuf, String>,
}

fn tools(root: bool, need_stress: bool) -> Tools {
    let missing: Vec<&str> = [("cyclictest", "rt-tests"), ("stress-ng", "stress-ng")]
        .iter()
        .filter(|(c, _)| which(c).is_none() && (need_stress || *c == "cyclictest"))
        .map(|(_, p)| *p)
        .collect();
    let mut note = String::new();
    if !missing.is_empty() {
        if root {
            println!("installing {} from Debian (apt-get)…", missing.join(", "));
            let ok = Command::new("apt-get")
                .args(["update", "-qq"])
                .stdout(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
                && Command::new("apt-get")
                    .args(["install", "-y", "-qq"])
                    .args(&missing)
                    .env("DEBIAN_FRONTEND", "noninteractive")
                    .stdout(Stdio::null())
                    .status()
                    .is_ok_and(|s| s.success());
            if !ok {
                note = format!(" (apt-get install {} failed)", missing.join(" "));
            }
        } else {
            note = format!(" (not root: install {} to measure it)", missing.join(" "));
        }
    }
    let find = |c: &str| which(c).ok_or_else(|| format!("{c} not found{note}"));
    Tools {
        cyclictest: find("cyclictest"),
        stress: if need_stress { find("stress-ng") } else { Err("not requested".into()) },
    }
}

/// Everything the scenarios share.
#[derive(Clone)]
struct Ctx {
    bin_dir: PathBuf,
    out: PathBuf,
    /// One measured window (a slice's, with `--slices`) [s].
    seconds: f64,
    priority: u8,
    tools: Tools,
    reach_model: PathBuf,
    db1000_model: PathBuf,
    /// Written only when a chosen scenario runs it (730 MB).
    db100k_model: Option<PathBuf>,
}

pub fn run(a: BenchArgs) -> Result<()> {
    let seconds = if a.quick { 10.0 } else { a.seconds };
    if !(seconds.is_finite() && (1.0..=3600.0).contains(&seconds)) {
        bail!("--seconds must be between 1 and 3600, got {seconds}");
    }
    let slices = a.slices;
    if seconds / f64::from(slices) < 1.0 {
        bail!("--slices {slices} would make each slice of the {seconds} s window shorter than 1 s");
    }
    let all = scenarios();
    if a.list {
        for s in &all {
            println!("{}", s.name);
        }
        return Ok(());
    }
    let chosen = choose(&a, all)?;
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    let me = std::env::current_exe().context("locating this executable")?;
    let bin_dir = me.parent().context("this executable's directory")?.to_path_buf();
    for b in ["reblendd", "lwr-sim"] {
        if !bin_dir.join(b).exists() {
            bail!("{} not found: build it first (cargo build --release)", bin_dir.join(b).display());
        }
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let tools = tools(root, chosen.iter().any(|s| s.load));
    let per_run = seconds + 4.0 * f64::from(slices);
    println!(
        "reblend bench: {} scenarios{} × {seconds} s measured{} (about {:.0} min in all), output in {}",
        chosen.len(),
        if a.rounds > 1 { format!(" × {} rounds", a.rounds) } else { String::new() },
        if slices > 1 { format!(" in {slices} interleaved slices") } else { String::new() },
        (chosen.len() * a.rounds as usize) as f64 * per_run / 60.0,
        a.out.display()
    );
    if !root {
        println!("  not root: every run is SCHED_OTHER without mlockall (the FIFO rows say so)");
    }

    let (reach_model, db1000_model) = write_models(&a.out)?;
    let db100k_model =
        if chosen.iter().any(|s| s.model == ModelKind::Db100k) { Some(write_db100k(&a.out)?) } else { None };

    ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
    let ctx = Ctx {
        bin_dir,
        out: a.out.clone(),
        seconds: seconds / f64::from(slices),
        priority: a.priority,
        tools,
        reach_model,
        db1000_model,
        db100k_model,
    };
    let window = report::Window { seconds, slices };
    let rounds = a.rounds as usize;
    let mut all_rounds: Vec<Vec<Outcome>> = Vec::new();
    for round in 1..=rounds {
        if interrupted() {
            break;
        }
        let out = if rounds == 1 { ctx.out.clone() } else { ctx.out.join(format!("round{round}")) };
        let mut order: Vec<&Scenario> = chosen.iter().collect();
        if round.is_multiple_of(2) {
            order.reverse();
        }
        if rounds > 1 {
            println!("round {round} of {rounds}{}", if round.is_multiple_of(2) { " (reversed order)" } else { "" });
        }
        let outcomes = if slices > 1 {
            run_round_sliced(&ctx, &order, &out, round, root, slices)
        } else {
            run_round(&ctx, &order, &out, round, root)
        };
        if rounds > 1 {
            report::write(&out, &outcomes, window, root, a.quick)?;
        }
        all_rounds.push(outcomes);
    }
    let ran: usize = all_rounds.iter().map(Vec::len).sum();
    let md = if rounds == 1 {
        report::write(&ctx.out, all_rounds.first().map_or(&[][..], Vec::as_slice), window, root, a.quick)?
    } else {
        report::write_rounds(&ctx.out, &all_rounds, window, root)?
    };
    println!("\n{md}");
    println!(
        "wrote {} (summary.md{})",
        ctx.out.display(),
        if rounds == 1 { ", plot_*.svg/png, one directory per scenario" } else { "; roundK/: each round's report" }
    );
    if interrupted() {
        bail!("interrupted: the summary covers the {ran} scenario runs that ran");
    }
    if all_rounds.iter().flatten().all(|o| o.error.is_some()) {
        bail!("every scenario failed");
    }
    Ok(())
}

/// The scenarios `--no-load` and `--only` leave of `all`, in the matrix's order; an error
/// if none.
fn choose(a: &BenchArgs, all: Vec<Scenario>) -> Result<Vec<Scenario>> {
    let names: Vec<String> = all.iter().map(|s| s.name.clone()).collect();
    let chosen: Vec<Scenario> = all
        .into_iter()
        .filter(|s| !(a.no_load && s.load))
        .filter(|s| a.only.is_empty() || a.only.iter().any(|w| selects(w, &s.name, &names)))
        .collect();
    if chosen.is_empty() {
        bail!("no scenario matches --only {} (see reblend bench --list)", a.only.join(","));
    }
    Ok(chosen)
}

/// Writes the 100,000-entry, 5-D database (as `reblend bench-step --entries 100000
/// --state-dim 5` generates it) into `out`; its path.
fn write_db100k(out: &Path) -> Result<PathBuf> {
    println!("  models: a 100,000-entry database in 5-D (about 730 MB)");
    let path = out.join("db100k.json");
    let db = reblend_sim::tasks::generated::database(100_000, 7, 30, 5, 1)?;
    crate::bench_step::generated_model(db, crate::bench_step::DEFAULT_ALPHA_S).save(&path)?;
    Ok(path)
}

/// Writes the daemon scenarios' models into `out`: the reaching model and the generated
/// 1000-entry database; their paths.
fn write_models(out: &Path) -> Result<(PathBuf, PathBuf)> {
    println!("  models: the reaching model (IK demonstrations, PoWER metric) and a 1000-entry database");
    let reach_model = out.join("reach.json");
    crate::demo::reaching_model()?.save(&reach_model)?;
    let db1000_model = out.join("db1000.json");
    let db = reblend_sim::tasks::generated::database(1000, 7, 30, 2, 2)?;
    reblend_maths::model::Model::new(db, Some("generated-1000".into())).save(&db1000_model)?;
    Ok((reach_model, db1000_model))
}

/// One pass over `order`, each scenario in its own directory under `out`.
fn run_round(ctx: &Ctx, order: &[&Scenario], out: &Path, round: usize, root: bool) -> Vec<Outcome> {
    let mut outcomes = Vec::new();
    for (i, s) in order.iter().enumerate() {
        if interrupted() {
            println!("interrupted: {} of {} scenarios ran", outcomes.len(), order.len());
            break;
        }
        let mut s = (*s).clone();
        s.fifo &= root;
        println!("[{}/{}] {} …", i + 1, order.len(), s.name);
        outcomes.push(run_timed(ctx, &s, &out.join(&s.name), &format!("r{round}")));
    }
    outcomes
}

/// `slices` passes over `order`, every other one reversed, each scenario's slice `k` in
/// `out/NAME/sliceK`; then each scenario's slices added into `out/NAME`. A scenario is
/// reported only if every one of its slices ran.
fn run_round_sliced(ctx: &Ctx, order: &[&Scenario], out: &Path, round: usize, root: bool, slices: u32) -> Vec<Outcome> {
    let chosen: Vec<Scenario> = order
        .iter()
        .map(|s| {
            let mut s = (*s).clone();
            s.fifo &= root;
            s
        })
        .collect();
    let mut parts: Vec<Vec<Outcome>> = chosen.iter().map(|_| Vec::new()).collect();
    'slices: for k in 1..=slices {
        let mut idx: Vec<usize> = (0..order.len()).collect();
        if k.is_multiple_of(2) {
            idx.reverse();
        }
        for (j, &i) in idx.iter().enumerate() {
            if interrupted() {
                println!("interrupted in slice {k} of {slices}");
                break 'slices;
            }
            let s = &chosen[i];
            let dir = out.join(&s.name);
            if k == 1 {
                let _ = std::fs::remove_dir_all(&dir);
            }
            println!("[{}/{}] {} (slice {k} of {slices}) …", j + 1, order.len(), s.name);
            parts[i].push(run_timed(ctx, s, &dir.join(format!("slice{k}")), &format!("r{round}s{k}")));
        }
    }
    chosen
        .into_iter()
        .zip(parts)
        .filter(|(_, p)| !p.is_empty())
        .map(|(s, p)| {
            let dir = out.join(&s.name);
            let merged = if p.len() < slices as usize {
                Err(anyhow!("interrupted after {} of {slices} slices", p.len()))
            } else {
                merge_slices(&dir, &p)
            };
            match merged {
                Ok((counters, sim)) => Outcome { scenario: s, dir, error: None, counters, sim },
                Err(e) => Outcome::failed(s, dir, &e),
            }
        })
        .collect()
}

/// One scenario's window in `dir` (emptied first), its processes on instances tagged
/// `tag`; prints its headline or why it failed.
fn run_timed(ctx: &Ctx, s: &Scenario, dir: &Path, tag: &str) -> Outcome {
    let _ = std::fs::remove_dir_all(dir);
    let t0 = Instant::now();
    let o = std::fs::create_dir_all(dir)
        .with_context(|| format!("creating {}", dir.display()))
        .and_then(|()| run_one(ctx, s, dir, tag));
    let o = o.unwrap_or_else(|e| Outcome::failed(s.clone(), dir.to_path_buf(), &e));
    match &o.error {
        Some(e) => println!("    failed after {:.1} s: {e}", t0.elapsed().as_secs_f64()),
        None => println!("    {} ({:.1} s)", report::headline(&o), t0.elapsed().as_secs_f64()),
    }
    o
}

/// The subdirectories whose histograms a window leaves: cyclictest's, reblendd's, lwr-sim's.
const HISTOGRAM_DIRS: [&str; 3] = ["floor", "daemon", "sim"];

/// lwr-sim's summary values that add up over windows; of the others, `*_rad` take the
/// largest, `answer_rate` is computed again from the sums, the rest are the last window's.
const SIM_SUMS: [&str; 8] = ["cycles", "answers", "dropped", "rejected", "sim_s", "wall_s", "env_sent", "env_late"];

type Merged = (BTreeMap<&'static str, f64>, BTreeMap<String, String>);

/// Adds the slices' histograms (their `.counts`) into `dir`'s subdirectories as one
/// window's `.hgrm` and `.counts`, and returns their counters added up and lwr-sim's
/// summary merged. The first failed slice fails the whole.
fn merge_slices(dir: &Path, parts: &[Outcome]) -> Result<Merged> {
    if let Some((k, e)) = parts.iter().enumerate().find_map(|(k, o)| o.error.as_ref().map(|e| (k + 1, e))) {
        bail!("slice {k} of {}: {e}", parts.len());
    }
    for sub in HISTOGRAM_DIRS {
        let mut sums: BTreeMap<String, Histogram<u64>> = BTreeMap::new();
        for o in parts {
            let Ok(entries) = std::fs::read_dir(o.dir.join(sub)) else { continue };
            for e in entries {
                let p = e?.path();
                let Some(stem) = p.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix(".counts")) else {
                    continue;
                };
                let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
                let h = sums.entry(stem.to_string()).or_insert_with(stats::histogram);
                stats::add_counts(h, &text).map_err(|e| anyhow!("{}: {e}", p.display()))?;
            }
        }
        if !sums.is_empty() {
            let out = dir.join(sub);
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            for (stem, h) in &sums {
                stats::write_histogram(&out, stem, h).map_err(|e| anyhow!(e))?;
            }
        }
    }
    let mut counters: BTreeMap<&'static str, f64> = BTreeMap::new();
    for o in parts {
        for (k, v) in &o.counters {
            *counters.entry(k).or_insert(0.0) += v;
        }
    }
    Ok((counters, merge_sim(parts.iter().map(|o| &o.sim))))
}

/// lwr-sim's summaries of several windows as one window's (see [`SIM_SUMS`]).
fn merge_sim<'a>(windows: impl Iterator<Item = &'a BTreeMap<String, String>>) -> BTreeMap<String, String> {
    let mut out: BTreeMap<String, String> = BTreeMap::new();
    for w in windows {
        for (k, v) in w {
            let (old, new) = (out.get(k).and_then(|x| x.parse::<f64>().ok()), v.parse::<f64>().ok());
            let merged = match (old, new) {
                (Some(a), Some(b)) if SIM_SUMS.contains(&k.as_str()) => {
                    if v.contains('.') {
                        format!("{:.6}", a + b)
                    } else {
                        format!("{}", a + b)
                    }
                }
                (Some(a), Some(b)) if k.ends_with("_rad") => format!("{:.6}", a.max(b)),
                _ => v.clone(),
            };
            out.insert(k.clone(), merged);
        }
    }
    let n = |k: &str| out.get(k).and_then(|x| x.parse::<f64>().ok());
    if let (Some(cycles), Some(answers)) = (n("cycles"), n("answers"))
        && cycles > 0.0
    {
        out.insert("answer_rate".into(), format!("{:.6}", answers / cycles));
    }
    out
}

fn run_one(ctx: &Ctx, s: &Scenario, dir: &Path, tag: &str) -> Result<Outcome> {
    let mut stress = None;
    if s.load {
        let bin = ctx.tools.stress.as_ref().map_err(|e| anyhow!("{e}"))?;
        let mut cmd = Command::new(bin);
        cmd.args(["--cpu", "2", "--timeout"]).arg(format!("{}s", (ctx.seconds + 60.0).ceil())).arg("--quiet");
        stress = Some(spawn_logged(&mut cmd, None, &dir.join("stress-ng.log"))?);
        std::thread::sleep(Duration::from_millis(500)); // let the load settle
    }
    let result = match s.kind {
        Kind::Floor => floor(ctx, s, dir),
        _ => daemon::daemon_run(ctx, s, dir, tag),
    };
    if let Some(mut p) = stress {
        p.stop(libc::SIGTERM, Duration::from_secs(5));
    }
    result
}

/// cyclictest with the daemon's priority, interval and duration; its histogram (1 µs bins)
/// becomes the same `.hgrm` files as the daemon's.
fn floor(ctx: &Ctx, s: &Scenario, dir: &Path) -> Result<Outcome> {
    let bin = ctx.tools.cyclictest.as_ref().map_err(|e| anyhow!("{e}"))?;
    let hist = dir.join("cyclictest.hist");
    let prio = if s.fifo { ctx.priority } else { 0 };
    let mut cmd = Command::new(bin);
    cmd.args(["-m", "-i", "1000", "-q", "-h", "20000"])
        .arg(format!("-p{prio}"))
        .arg(format!("-D{}", ctx.seconds.ceil() as u64))
        .arg(format!("--histfile={}", hist.display()));
    if !s.qos {
        // cyclictest's own switch for "do not write /dev/cpu_dma_latency".
        cmd.arg("--laptop");
    }
    let steal0 = steal_s();
    let mut p = spawn_logged(&mut cmd, Some(&dir.join("cyclictest.txt")), &dir.join("cyclictest.log"))?;
    let deadline = Instant::now() + Duration::from_secs_f64(ctx.seconds + 30.0);
    let status = loop {
        if let Some(st) = p.exited() {
            break st;
        }
        if interrupted() || Instant::now() > deadline {
            p.stop(libc::SIGINT, Duration::from_secs(2));
            bail!("cyclictest {}", if interrupted() { "interrupted" } else { "did not end in time" });
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    if !status.success() {
        let log = std::fs::read_to_string(dir.join("cyclictest.log")).unwrap_or_default();
        bail!("cyclictest failed ({status}): {}", log.trim());
    }
    let text = std::fs::read_to_string(&hist).with_context(|| format!("reading {}", hist.display()))?;
    let (raw, corrected) = cyclictest_histograms(&text, 1_000_000)?;
    let sub = dir.join("floor");
    std::fs::create_dir_all(&sub)?;
    stats::write_histogram(&sub, "wake_latency", &raw).map_err(|e| anyhow!(e))?;
    stats::write_histogram(&sub, "wake_latency_corrected", &corrected).map_err(|e| anyhow!(e))?;
    let mut counters = BTreeMap::new();
    counters.insert("samples", raw.len() as f64);
    counters.extend(steal_between(steal0, steal_s()));
    Ok(Outcome { scenario: s.clone(), dir: dir.to_path_buf(), error: None, counters, sim: BTreeMap::new() })
}

/// Parses cyclictest's `--histfile` (`µs count…` per line, one column per thread, `#`
/// comments with the overflow count and maximum) into histograms in ns: raw, and corrected
/// for coordinated omission at `interval_ns`. Overflowing samples count at the maximum.
pub fn cyclictest_histograms(text: &str, interval_ns: u64) -> Result<(Histogram<u64>, Histogram<u64>)> {
    let (mut raw, mut corrected) = (stats::histogram(), stats::histogram());
    let sum_after_colon = |l: &str| -> Result<Vec<u64>> {
        let rest = l.split_once(':').map_or("", |x| x.1);
        rest.split_whitespace().map(|x| x.parse::<u64>().map_err(|_| anyhow!("cyclictest: bad number {x:?}"))).collect()
    };
    let (mut overflow, mut max_us) = (0u64, 0u64);
    for line in text.lines() {
        let l = line.trim();
        if l.starts_with("# Histogram Overflows") {
            overflow = sum_after_colon(l)?.iter().sum();
        } else if l.starts_with("# Max Latencies") {
            max_us = sum_after_colon(l)?.into_iter().max().unwrap_or(0);
        }
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let mut f = l.split_whitespace().map(|x| x.parse::<u64>());
        let us = f.next().and_then(|x| x.ok()).ok_or_else(|| anyhow!("cyclictest: bad histogram line {l:?}"))?;
        let n: u64 = f.map(|x| x.unwrap_or(0)).sum();
        if n > 0 {
            let v = (us * 1000).max(1);
            raw.saturating_record_n(v, n);
            corrected.record_n_correct(v, n, interval_ns).map_err(|e| anyhow!("histogram: {e:?}"))?;
        }
    }
    if overflow > 0 {
        let v = (max_us * 1000).max(1);
        raw.saturating_record_n(v, overflow);
        corrected.record_n_correct(v, overflow, interval_ns).map_err(|e| anyhow!("histogram: {e:?}"))?;
    }
    if raw.is_empty() {
        bail!("cyclictest: the histogram holds no samples");
    }
    Ok((raw, corrected))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::configs;

    #[test]
    fn steal_is_the_cpu_lines_eighth_value_in_ticks() {
        let stat = "cpu  2300894 0 227168 2756944 38148 0 22180 761946 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n";
        assert_eq!(parse_steal(stat, 100.0), Some(7619.46));
        assert_eq!(parse_steal("cpu0 1 2 3 4 5 6 7 8\n", 100.0), None, "only the all-CPU line counts");
        assert_eq!(parse_steal("cpu  1 2 3\n", 100.0), None, "a kernel without the column");
        assert_eq!(parse_steal("cpu  1 2 3 4 5 6 7 x\n", 100.0), None);
    }

    #[test]
    fn cyclictest_histogram_file_becomes_hdr_histograms() {
        // Two threads' columns, an overflow counted at the maximum.
        let text = "# comment\n000010 5 5\n000020 0 10\n000030 0 0\n# Total: 000000010 000000015\n# Max Latencies: 00025 25000\n# Histogram Overflows: 00000 00001\n";
        let (raw, corrected) = cyclictest_histograms(text, 1_000_000).unwrap();
        assert_eq!(raw.len(), 21);
        assert_eq!(raw.value_at_quantile(0.4), raw.highest_equivalent(10_000));
        assert_eq!(raw.max(), raw.highest_equivalent(25_000_000));
        // 25 ms at a 1 ms interval stands for 24 more samples (24 ms, 23 ms, … 1 ms).
        assert_eq!(corrected.len(), 21 + 24);
        assert!(cyclictest_histograms("# nothing\n", 1_000_000).is_err());
        assert!(cyclictest_histograms("abc 1\n", 1_000_000).is_err());
    }

    /// Two slices of a robot scenario become one window: histograms bucket for bucket,
    /// counters added, lwr-sim's counts added and its answer rate computed from the sums.
    #[test]
    fn slices_add_up_to_one_window() {
        let root = std::env::temp_dir().join(format!("reblend-bench-slices-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let s = scenarios().into_iter().find(|s| s.name == "fri-udp-1khz").unwrap();
        let mut both = stats::histogram();
        let mut parts = Vec::new();
        for (k, (values, cycles, answers)) in
            [(vec![10_000u64, 20_000], 2000, 1999), (vec![15_000, 900_000], 1000, 1000)].into_iter().enumerate()
        {
            let dir = root.join(format!("slice{}", k + 1));
            let mut h = stats::histogram();
            for v in values {
                h.saturating_record(v);
                both.saturating_record(v);
            }
            for sub in ["daemon", "sim"] {
                std::fs::create_dir_all(dir.join(sub)).unwrap();
                stats::write_histogram(&dir.join(sub), "wake_latency", &h).unwrap();
            }
            let sim = configs::sim_summary(&format!(
                "answer_rate 0.5 cycles {cycles} answers {answers} max_cmd_step_rad 0.00{k} state Cmd wall_s 1.5"
            ));
            let counters = BTreeMap::from([("seconds", 2.0), ("ticks", cycles as f64), ("rt_allocations", 0.0)]);
            parts.push(Outcome { scenario: s.clone(), dir, error: None, counters, sim });
        }
        let (counters, sim) = merge_slices(&root, &parts).unwrap();
        for sub in ["daemon", "sim"] {
            let mut h = stats::histogram();
            stats::add_counts(&mut h, &std::fs::read_to_string(root.join(sub).join("wake_latency.counts")).unwrap())
                .unwrap();
            assert_eq!(h, both, "{sub}");
            let rows =
                hgrm::parse(&std::fs::read_to_string(root.join(sub).join("wake_latency.hgrm")).unwrap()).unwrap();
            assert_eq!(rows.last().unwrap().2, 4, "{sub}: the window's .hgrm counts both slices");
        }
        assert_eq!(counters, BTreeMap::from([("seconds", 4.0), ("ticks", 3000.0), ("rt_allocations", 0.0)]));
        assert_eq!(sim["cycles"], "3000");
        assert_eq!(sim["answers"], "2999");
        assert_eq!(sim["answer_rate"], "0.999667", "from the sums, not from the slices' rates");
        assert_eq!(sim["wall_s"], "3.000000");
        assert_eq!(sim["max_cmd_step_rad"], "0.001000", "the largest");
        assert_eq!(sim["state"], "Cmd");
        // A failed slice fails the window, by number.
        parts[1].error = Some("lwr-sim exited".into());
        let e = merge_slices(&root, &parts).unwrap_err().to_string();
        assert_eq!(e, "slice 2 of 2: lwr-sim exited");
        let _ = std::fs::remove_dir_all(&root);
    }
}
