//! The harness's report: markdown tables, the goals evaluated from the measured figures,
//! and one percentile plot per metric.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

use reblend_config::LinkKind;

use super::{Kind, ModelKind, Outcome};

/// The measured quantities, plus the robot's own timer.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Metric {
    Wake,
    Compute,
    EnvToSetpoint,
    EnvToIngest,
    SetpointReceipt,
    RoundTrip,
    RobotWake,
}

pub const METRICS: [Metric; 7] = [
    Metric::Wake,
    Metric::Compute,
    Metric::EnvToSetpoint,
    Metric::EnvToIngest,
    Metric::SetpointReceipt,
    Metric::RoundTrip,
    Metric::RobotWake,
];

impl Metric {
    /// (subdirectory, file stem) of this metric for a scenario kind, if it has it.
    pub fn file(self, kind: &Kind) -> Option<(&'static str, &'static str)> {
        match (self, kind) {
            (Metric::Wake, Kind::Floor) => Some(("floor", "wake_latency")),
            (Metric::Wake, _) => Some(("daemon", "wake_latency")),
            (_, Kind::Floor) => None,
            (Metric::Compute, _) => Some(("daemon", "compute")),
            (Metric::EnvToSetpoint, _) => Some(("daemon", "env_to_setpoint")),
            (Metric::EnvToIngest, _) => Some(("daemon", "env_to_ingest")),
            (Metric::SetpointReceipt, Kind::Robot(_)) => Some(("sim", "setpoint_receipt")),
            (Metric::RoundTrip, Kind::Robot(_)) => Some(("sim", "answer_latency")),
            (Metric::RobotWake, Kind::Robot(_)) => Some(("sim", "wake_latency")),
            _ => None,
        }
    }

    fn title(self) -> &'static str {
        match self {
            Metric::Wake => "1. Loop wake-up latency (actual − scheduled)",
            Metric::Compute => "2. Tick compute time",
            Metric::EnvToSetpoint => "3. Env update → first setpoint that uses it (client stamp → send)",
            Metric::EnvToIngest => {
                "3b. Env update → reblendd's ingest thread (client stamp → receipt: the hop before the RT thread's ring)"
            }
            Metric::SetpointReceipt => "4. Setpoint → robot receipt (reblendd's send stamp → lwr-sim)",
            Metric::RoundTrip => "5. Robot round trip (measurement sent → answer received, lwr-sim's clock)",
            Metric::RobotWake => "lwr-sim's own cycle wake-up (the clock master's timer, actual − scheduled)",
        }
    }

    fn slug(self) -> &'static str {
        match self {
            Metric::Wake => "wake",
            Metric::Compute => "compute",
            Metric::EnvToSetpoint => "env_to_setpoint",
            Metric::EnvToIngest => "env_to_ingest",
            Metric::SetpointReceipt => "setpoint_receipt",
            Metric::RoundTrip => "round_trip",
            Metric::RobotWake => "robot_wake",
        }
    }
}

use reblend_stats::hgrm::value_at as pct;

fn max(rows: &[(f64, f64, u64)]) -> f64 {
    rows.last().map_or(f64::NAN, |r| r.0)
}

fn count(rows: &[(f64, f64, u64)]) -> u64 {
    rows.last().map_or(0, |r| r.2)
}

/// One line for the progress output.
pub fn headline(o: &Outcome) -> String {
    let mut parts = Vec::new();
    for (label, m) in [("wake", Metric::Wake), ("compute", Metric::Compute), ("round trip", Metric::RoundTrip)] {
        if let Some(r) = o.rows(m, false) {
            parts.push(format!("{label} p50 {:.1} / p99 {:.1} / max {:.1} µs", pct(&r, 0.5), pct(&r, 0.99), max(&r)));
        }
    }
    if let Some(rate) = o.sim.get("answer_rate") {
        parts.push(format!("answer rate {rate}"));
    }
    if let Some(steal) = o.counters.get("steal_s") {
        parts.push(format!("host steal {steal:.2} s"));
    }
    parts.join("; ")
}

/// The scenario a load run degrades from: its name without `-load` and `-nofifo`.
fn idle_name(name: &str) -> String {
    name.replace("-load", "").replace("-nofifo", "")
}

/// The floor a scenario's wake-up is compared with: cyclictest under the same load and policy.
fn floor_name(o: &Outcome) -> String {
    let s = &o.scenario;
    format!("floor{}{}", if s.load { "-load" } else { "" }, if s.fifo { "" } else { "-nofifo" })
}

fn find<'a>(all: &'a [Outcome], name: &str) -> Option<&'a Outcome> {
    all.iter().find(|o| o.scenario.name == name && o.error.is_none())
}

fn ratio(a: f64, b: f64) -> String {
    if a.is_finite() && b.is_finite() && b > 0.0 { format!("{:.2}", a / b) } else { "–".into() }
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let commit = match (git(&["rev-parse", "--short", "HEAD"]), git(&["status", "--porcelain", "--untracked-files=no"]))
    {
        (Some(c), Some(dirty)) if !dirty.is_empty() => format!("{c} with uncommitted changes"),
        (Some(c), _) => c,
        (None, _) => "unknown (not a git checkout)".into(),
    };
    format!("{cpu}, {cores} cores, Linux {}, commit {commit}", kernel.trim())
}

/// Each scenario's measured window: its length, and the interleaved slices it was taken in.
#[derive(Clone, Copy, Debug)]
pub struct Window {
    pub seconds: f64,
    pub slices: u32,
}

impl std::fmt::Display for Window {
    /// "60 s", or "60 s in 5 interleaved slices of 12 s".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} s", self.seconds)?;
        if self.slices > 1 {
            write!(
                f,
                " in {} interleaved slices of {} s (slice k of every scenario, then slice k+1 in reverse order; \
                 each on fresh processes after its own warm-up)",
                self.slices,
                self.seconds / f64::from(self.slices)
            )?;
        }
        Ok(())
    }
}

/// Writes `summary.md` and the plots into `out`; returns the markdown.
pub fn write(out: &Path, all: &[Outcome], window: Window, root: bool, quick: bool) -> Result<String> {
    let mut md = String::new();
    let _ = writeln!(md, "# reblend bench: latency of the whole loop\n");
    let _ = writeln!(md, "- Machine: {}", machine());
    let _ = writeln!(
        md,
        "- {} measured per scenario{}; SCHED_FIFO {}",
        window,
        if quick { " (`--quick`: proves the harness works, too short for tails)" } else { "" },
        if root { "available (root)" } else { "unavailable (not root): every row ran SCHED_OTHER" }
    );
    let _ = writeln!(
        md,
        "- Values in µs. Each scenario's window opens after a warm-up (`write-stats --reset`); \"corr.\" is the same \
         histogram corrected for coordinated omission at the 1 ms period."
    );
    let failed: Vec<&Outcome> = all.iter().filter(|o| o.error.is_some()).collect();
    if !failed.is_empty() {
        let _ = writeln!(md, "\nScenarios that produced no figures:");
        for o in failed {
            let _ = writeln!(md, "- {}: {}", o.scenario.name, o.error.as_deref().unwrap_or(""));
        }
    }
    goals(&mut md, all);

    for m in METRICS {
        let rows: Vec<&Outcome> = all.iter().filter(|o| o.error.is_none() && o.rows(m, false).is_some()).collect();
        if rows.is_empty() {
            continue;
        }
        let _ = writeln!(md, "\n## {}\n", m.title());
        match m {
            Metric::Wake => {
                let _ = writeln!(
                    md,
                    "Timer-paced rows (floor, loop-*): actual − scheduled wake-up of a 1 ms absolute timer. Robot-paced \
                     rows: the robot's measurement send stamp → the daemon's tick start (transport plus wake-up). \
                     \"÷ floor\": each percentile over cyclictest's in the same invocation, same load and policy.\n"
                );
                let _ = writeln!(
                    md,
                    "| scenario | p50 | p90 | p99 | p99.9 | max | samples | corr. p99 | corr. max | p50 ÷ floor | p99 ÷ floor | p99.9 ÷ floor | max ÷ floor |"
                );
                let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
            }
            _ => {
                let _ = writeln!(
                    md,
                    "| scenario | p50 | p90 | p99 | p99.9 | max | samples | corr. p99 | corr. p99.9 | corr. max |"
                );
                let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
            }
        }
        for o in &rows {
            let r = o.rows(m, false).unwrap_or_default();
            let c = o.rows(m, true).unwrap_or_default();
            let _ = write!(
                md,
                "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {} |",
                o.scenario.name,
                pct(&r, 0.5),
                pct(&r, 0.9),
                pct(&r, 0.99),
                pct(&r, 0.999),
                max(&r),
                count(&r)
            );
            if m == Metric::Wake {
                let _ = write!(md, " {:.1} | {:.1} |", pct(&c, 0.99), max(&c));
                let f = (o.scenario.kind != Kind::Floor)
                    .then(|| find(all, &floor_name(o)).and_then(|f| f.rows(Metric::Wake, false)))
                    .flatten();
                match f {
                    Some(f) => {
                        let _ = writeln!(
                            md,
                            " {} | {} | {} | {} |",
                            ratio(pct(&r, 0.5), pct(&f, 0.5)),
                            ratio(pct(&r, 0.99), pct(&f, 0.99)),
                            ratio(pct(&r, 0.999), pct(&f, 0.999)),
                            ratio(max(&r), max(&f))
                        );
                    }
                    None => {
                        let _ = writeln!(md, " | | | |");
                    }
                }
            } else {
                let _ = writeln!(md, " {:.1} | {:.1} | {:.1} |", pct(&c, 0.99), pct(&c, 0.999), max(&c));
            }
        }
        let series: Vec<(String, Vec<(f64, f64)>)> =
            rows.iter().map(|o| (o.scenario.name.clone(), curve(&o.rows(m, false).unwrap_or_default()))).collect();
        match plot(out, m, &series) {
            Ok(()) => {
                let _ = writeln!(md, "\n![{}](plot_{}.svg)", m.title(), m.slug());
            }
            Err(e) => {
                let _ = writeln!(md, "\n(plot failed: {e})");
            }
        }
    }

    counters(&mut md, all);
    degradation(&mut md, all);
    std::fs::write(out.join("summary.md"), &md).map_err(|e| anyhow!("writing summary.md: {e}"))?;
    Ok(md)
}

/// The comparisons a multi-round run makes round by round: (scenario, reference, metric).
/// A robot link is compared with FRI-UDP in the same mode and load (its round trip); a
/// timer-paced loop with cyclictest under the same load and policy (its wake-up). An idle
/// loop that holds no PM QoS request is compared with cyclictest holding none
/// (`floor-noqos`) as well as with cyclictest as it runs by default (`floor`, which holds it).
/// A scenario with a viewer (`-view`) is compared with its twin without one, in wake-up and
/// round trip: the view's cost.
pub fn pairs(chosen: &[&str], kind_of: impl Fn(&str) -> Option<Kind>) -> Vec<(String, String, Metric)> {
    let mut v = Vec::new();
    for &name in chosen {
        if let Some(twin) = name.strip_suffix("-view") {
            if chosen.contains(&twin) {
                v.extend([Metric::Wake, Metric::RoundTrip].map(|m| (name.to_string(), twin.to_string(), m)));
            }
            continue;
        }
        let references = match kind_of(name) {
            Some(Kind::Robot(link)) if link != LinkKind::FriUdp => {
                vec![format!("{}{}", LinkKind::FriUdp.name(), &name[link.name().len()..])]
            }
            Some(Kind::Loop(_)) => {
                let load = name.contains("-load");
                let floor = format!(
                    "floor{}{}",
                    if load { "-load" } else { "" },
                    if name.ends_with("-nofifo") { "-nofifo" } else { "" }
                );
                if load || name.ends_with("-qos") { vec![floor] } else { vec!["floor-noqos".to_string(), floor] }
            }
            _ => continue,
        };
        let metric = if matches!(kind_of(name), Some(Kind::Robot(_))) { Metric::RoundTrip } else { Metric::Wake };
        for reference in references.into_iter().filter(|r| chosen.contains(&r.as_str())) {
            v.push((name.to_string(), reference, metric));
        }
    }
    v
}

/// The median of `x` (NaN if empty); `x` need not be sorted.
pub fn median(x: &[f64]) -> f64 {
    let mut v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// Writes the top `summary.md` of a multi-round run (each round's own is in `roundK/`):
/// every pair of [`pairs`] round by round, and each robot scenario's answer rate.
pub fn write_rounds(out: &Path, rounds: &[Vec<Outcome>], window: Window, root: bool) -> Result<String> {
    let mut md = String::new();
    let _ = writeln!(md, "# reblend bench: {} rounds, paired\n", rounds.len());
    let _ = writeln!(md, "- Machine: {}", machine());
    let _ = writeln!(
        md,
        "- {window} measured per scenario and round; the order reversed every other round (A B, B A, …); \
         SCHED_FIFO {}. Each round's full report: `roundK/summary.md`. Values in µs; a ratio is the scenario's \
         percentile over its reference's in the same round.",
        if root { "available (root)" } else { "unavailable (not root)" }
    );
    let first: Vec<&str> = rounds.first().map_or(Vec::new(), |r| r.iter().map(|o| o.scenario.name.as_str()).collect());
    let kinds = |n: &str| rounds.iter().flatten().find(|o| o.scenario.name == n).map(|o| o.scenario.kind);
    let failed: Vec<String> = rounds
        .iter()
        .enumerate()
        .flat_map(|(k, r)| {
            r.iter()
                .filter(|o| o.error.is_some())
                .map(move |o| format!("- round {}, {}: {}", k + 1, o.scenario.name, o.error.as_deref().unwrap_or("")))
        })
        .collect();
    if !failed.is_empty() {
        let _ = writeln!(md, "\nScenario runs that produced no figures:\n{}", failed.join("\n"));
    }
    let steal = |o: Option<&Outcome>| {
        o.and_then(|o| o.counters.get("steal_s")).map_or("–".to_string(), |v| format!("{v:.2}"))
    };
    let rate = |o: Option<&Outcome>| o.and_then(|o| o.sim.get("answer_rate")).map_or("–".to_string(), Clone::clone);
    for (name, reference, m) in pairs(&first, kinds) {
        let _ = writeln!(md, "\n## {name} against {reference}: {}\n", m.slug());
        let robot = m == Metric::RoundTrip;
        let _ = writeln!(
            md,
            "| round | p50 | ref. p50 | p50 ratio | p99 | ref. p99 | p99 ratio |{} steal [s] | ref. steal [s] |",
            if robot { " answer rate | ref. answer rate |" } else { "" }
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|{}---|---|", if robot { "---|---|" } else { "" });
        let (mut r50, mut r99) = (Vec::new(), Vec::new());
        for (k, r) in rounds.iter().enumerate() {
            let (a, b) = (find(r, &name), find(r, &reference));
            let (Some(x), Some(y)) = (a.and_then(|o| o.rows(m, false)), b.and_then(|o| o.rows(m, false))) else {
                let _ = writeln!(md, "| {} | not measured in this round |", k + 1);
                continue;
            };
            let (q50, q99) = (pct(&x, 0.5) / pct(&y, 0.5), pct(&x, 0.99) / pct(&y, 0.99));
            r50.push(q50);
            r99.push(q99);
            let _ = write!(
                md,
                "| {} | {:.1} | {:.1} | {q50:.2} | {:.1} | {:.1} | {q99:.2} |",
                k + 1,
                pct(&x, 0.5),
                pct(&y, 0.5),
                pct(&x, 0.99),
                pct(&y, 0.99)
            );
            if robot {
                let _ = write!(md, " {} | {} |", rate(a), rate(b));
            }
            let _ = writeln!(md, " {} | {} |", steal(a), steal(b));
        }
        let at_most = |v: &[f64], bound: f64| v.iter().filter(|&&q| q <= bound).count();
        let bound = if robot { 1.0 } else { 1.2 };
        let _ = writeln!(
            md,
            "\nOver {} paired rounds: p50 ratio median {:.2}, ≤ {bound} in {}; p99 ratio median {:.2}, ≤ {bound} in {}.",
            r50.len(),
            median(&r50),
            at_most(&r50, bound),
            median(&r99),
            at_most(&r99, bound)
        );
    }
    let robots: Vec<&str> = first.iter().copied().filter(|n| matches!(kinds(n), Some(Kind::Robot(_)))).collect();
    if !robots.is_empty() {
        let _ = writeln!(md, "\n## Answer rate and RT allocations, every window\n");
        let _ =
            writeln!(md, "| scenario | windows | answer rate min | median | windows ≥ 0.999 | RT allocations max |");
        let _ = writeln!(md, "|---|---|---|---|---|---|");
        for n in robots {
            let runs: Vec<&Outcome> = rounds.iter().filter_map(|r| find(r, n)).collect();
            let rates: Vec<f64> =
                runs.iter().filter_map(|o| o.sim.get("answer_rate").and_then(|r| r.parse::<f64>().ok())).collect();
            let allocs = runs.iter().filter_map(|o| o.counters.get("rt_allocations")).fold(f64::NAN, |a, &b| a.max(b));
            if rates.is_empty() {
                let _ = writeln!(md, "| {n} | {} | – | – | – | {} |", runs.len(), dash_if_nan(allocs));
                continue;
            }
            let _ = writeln!(
                md,
                "| {n} | {} | {:.4} | {:.4} | {} | {} |",
                runs.len(),
                rates.iter().copied().fold(f64::NAN, f64::min),
                median(&rates),
                rates.iter().filter(|&&r| r >= 0.999).count(),
                dash_if_nan(allocs)
            );
        }
    }
    std::fs::write(out.join("summary.md"), &md).map_err(|e| anyhow!("writing summary.md: {e}"))?;
    Ok(md)
}

/// `x` to the unit, or "–" for NaN (no window measured it).
fn dash_if_nan(x: f64) -> String {
    if x.is_nan() { "–".into() } else { format!("{x:.0}") }
}

fn counters(md: &mut String, all: &[Outcome]) {
    let _ = writeln!(md, "\n## Counters over each window\n");
    let _ = writeln!(
        md,
        "Missed periods: the timer's skipped periods (timer pacing); for robot pacing, the robot's measurements \
         the loop never served (gaps in their sequence numbers), while the cycles that got no answer in time are \
         `unanswered`. Env: sent by the client = received; received = applied + rejected \
         + superseded (several updates within one tick: the newest is applied). Starts: the movement restarted on \
         Done; resets: a Fault (robot in monitor mode) cleared. Steal: the time the hypervisor kept this VM's \
         runnable vCPUs off a CPU during the window, summed over the vCPUs (/proc/stat): a busy host, not this \
         machine, when it is large.\n"
    );
    let _ = writeln!(
        md,
        "| scenario | s | ticks | missed periods | RT allocs | env sent | received | applied | rejected | superseded | starts | resets | answer rate | unanswered | steal [s] |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for o in all.iter().filter(|o| o.error.is_none() && o.scenario.kind != Kind::Floor) {
        let c = |k: &str| o.counters.get(k).map_or("–".into(), |v| format!("{v:.0}"));
        let (rate, unanswered) = match (o.sim.get("answer_rate"), o.sim.get("cycles"), o.sim.get("answers")) {
            (Some(r), Some(c), Some(a)) => (
                r.clone(),
                c.parse::<u64>()
                    .ok()
                    .zip(a.parse::<u64>().ok())
                    .map_or("–".into(), |(c, a)| (c - a.min(c)).to_string()),
            ),
            _ => ("–".into(), "–".into()),
        };
        let _ = writeln!(
            md,
            "| {} | {:.1} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {rate} | {unanswered} | {} |",
            o.scenario.name,
            o.counters.get("seconds").copied().unwrap_or(f64::NAN),
            c("ticks"),
            c("missed_periods"),
            c("rt_allocations"),
            c("env_sent"),
            c("env_received"),
            c("env_applied"),
            c("env_rejected"),
            c("env_superseded"),
            c("starts"),
            c("resets"),
            o.counters.get("steal_s").map_or("–".into(), |v| format!("{v:.2}"))
        );
    }
    for o in all.iter().filter(|o| o.error.is_none() && o.scenario.viewer) {
        let n = o.counters.get("viewer_messages").copied().unwrap_or(f64::NAN);
        let secs = o.counters.get("seconds").copied().unwrap_or(f64::NAN);
        let _ = writeln!(
            md,
            "\n{}: a Foxglove viewer (reblend-view and a client subscribed to every channel) received {n:.0} messages from the view's start to the end of the {secs:.0} s window.",
            o.scenario.name
        );
    }
}

fn degradation(md: &mut String, all: &[Outcome]) {
    let loaded: Vec<&Outcome> = all.iter().filter(|o| o.error.is_none() && o.scenario.load).collect();
    if loaded.is_empty() {
        return;
    }
    let _ = writeln!(md, "\n## Under load (`stress-ng --cpu 2`): each percentile over the idle SCHED_FIFO run's\n");
    let _ = writeln!(md, "| scenario | metric | p50 × | p99 × | p99.9 × | max × |");
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for o in loaded {
        let Some(idle) = find(all, &idle_name(&o.scenario.name)) else { continue };
        for m in [Metric::Wake, Metric::Compute, Metric::EnvToSetpoint, Metric::RoundTrip] {
            if let (Some(a), Some(b)) = (o.rows(m, false), idle.rows(m, false)) {
                let _ = writeln!(
                    md,
                    "| {} | {} | {} | {} | {} | {} |",
                    o.scenario.name,
                    m.slug(),
                    ratio(pct(&a, 0.5), pct(&b, 0.5)),
                    ratio(pct(&a, 0.99), pct(&b, 0.99)),
                    ratio(pct(&a, 0.999), pct(&b, 0.999)),
                    ratio(max(&a), max(&b))
                );
            }
        }
    }
}

fn verdict(ok: bool) -> &'static str {
    if ok { "**met**" } else { "**not met**" }
}

/// The latency issue's goals, evaluated from this run's figures (reported, never asserted).
fn goals(md: &mut String, all: &[Outcome]) {
    let _ = writeln!(md, "\n## Goals (from this run's figures; reported, never asserted)\n");
    // (loop, floor, whether a missing one is reported): each loop with the cyclictest that
    // holds what it holds, and the plain loop with cyclictest's default too.
    for (name, floor_name, always) in [
        ("loop-reach-10hz", "floor", true),
        ("loop-reach-10hz", "floor-noqos", false),
        ("loop-reach-10hz-qos", "floor", false),
        ("loop-reach-10hz-awake", "floor", true),
    ] {
        let floor = find(all, floor_name).and_then(|o| o.rows(Metric::Wake, false));
        let lp = find(all, name).and_then(|o| o.rows(Metric::Wake, false));
        if !always && (floor.is_none() || lp.is_none()) {
            continue;
        }
        match (&floor, &lp) {
            (Some(f), Some(l)) => {
                let (r99, rmax) = (pct(l, 0.99) / pct(f, 0.99), max(l) / max(f));
                let _ = writeln!(
                    md,
                    "- Wake-up p99 within 1.2× of cyclictest's, max within 1.5× ({name} vs {floor_name}): p99 {:.1} vs \
                     {:.1} µs = {r99:.2}× {}; max {:.1} vs {:.1} µs = {rmax:.2}× {}.",
                    pct(l, 0.99),
                    pct(f, 0.99),
                    verdict(r99 <= 1.2),
                    max(l),
                    max(f),
                    verdict(rmax <= 1.5)
                );
            }
            _ => {
                let _ = writeln!(md, "- Wake-up vs cyclictest ({name}): not measured (it or the floor is missing).");
            }
        }
    }
    let rt = |n: &str| find(all, n).and_then(|o| o.rows(Metric::RoundTrip, false));
    match (rt("iceoryx2-1khz"), rt("fri-udp-1khz")) {
        (Some(i), Some(u)) => {
            let r = pct(&u, 0.5) / pct(&i, 0.5);
            let _ = writeln!(
                md,
                "- iceoryx2 round trip p50 at least 5× lower than UDP (whole loop, 1 kHz client): {:.1} vs {:.1} µs, \
                 UDP/iceoryx2 = {r:.2}× {}. (The bare transport comparison is `cargo bench --bench ipc`.)",
                pct(&i, 0.5),
                pct(&u, 0.5),
                verdict(r >= 5.0)
            );
        }
        _ => {
            let _ = writeln!(md, "- iceoryx2 vs UDP round trip: not measured (iceoryx2-1khz or fri-udp-1khz missing).");
        }
    }
    for o in all.iter().filter(|o| o.error.is_none() && !o.scenario.load && matches!(o.scenario.kind, Kind::Robot(_))) {
        if let Some(rate) = o.sim.get("answer_rate").and_then(|r| r.parse::<f64>().ok()) {
            let _ = writeln!(
                md,
                "- {}: robot-side answer rate {rate:.4} ≥ 0.99 (the simulator issue's bar, over {} cycles; host steal {}): {}.",
                o.scenario.name,
                o.sim.get("cycles").map_or("?", String::as_str),
                o.counters.get("steal_s").map_or("unknown".into(), |v| format!("{v:.2} s")),
                verdict(rate >= 0.99)
            );
        }
    }
    for o in all.iter().filter(|o| o.error.is_none() && !o.scenario.load && o.scenario.kind != Kind::Floor) {
        if let (Some(e), Some(w)) = (o.rows(Metric::EnvToSetpoint, false), o.rows(Metric::Wake, false)) {
            let bound = 1000.0 + pct(&w, 0.99);
            let _ = writeln!(
                md,
                "- {}: env → setpoint p99 {:.1} µs ≤ one period + wake-up p99 = {bound:.1} µs: {} ({} samples).",
                o.scenario.name,
                pct(&e, 0.99),
                verdict(pct(&e, 0.99) <= bound),
                count(&e)
            );
        }
    }
    for o in all.iter().filter(|o| o.error.is_none() && !o.scenario.load && o.scenario.kind != Kind::Floor) {
        if let Some(c) = o.rows(Metric::Compute, false) {
            let (limit, what) = match o.scenario.kind {
                Kind::Loop(ModelKind::Db1000) => (250.0, "1000-entry database"),
                _ if o.scenario.model == ModelKind::Db100k => (100.0, "100,000-entry 5-D database, pruned"),
                _ => (10.0, "reaching model"),
            };
            let _ = writeln!(
                md,
                "- {}: tick compute p99 {:.1} µs ≤ {limit} µs ({what}): {}.",
                o.scenario.name,
                pct(&c, 0.99),
                verdict(pct(&c, 0.99) <= limit)
            );
        }
    }
}

/// (1/(1−p), value) points of a percentile distribution, as HdrHistogram's plotter draws
/// it; the 100th percentile sits at the sample count.
pub fn curve(rows: &[(f64, f64, u64)]) -> Vec<(f64, f64)> {
    let n = count(rows).max(1) as f64;
    rows.iter().map(|&(v, p, _)| (if p < 1.0 { (1.0 / (1.0 - p)).min(n) } else { n }, v.max(0.1))).collect()
}

fn plot(out: &Path, m: Metric, series: &[(String, Vec<(f64, f64)>)]) -> Result<()> {
    crate::plot::register_font()?;
    let svg = out.join(format!("plot_{}.svg", m.slug()));
    let png = out.join(format!("plot_{}.png", m.slug()));
    draw(SVGBackend::new(&svg, (1000, 600)).into_drawing_area(), m, series)?;
    draw(BitMapBackend::new(&png, (1000, 600)).into_drawing_area(), m, series)?;
    Ok(())
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    m: Metric,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: &dyn std::fmt::Debug| anyhow!("drawing: {e:?}");
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let pts = series.iter().flat_map(|s| s.1.iter());
    let (xmax, ymin, ymax) =
        pts.fold((10.0f64, f64::INFINITY, 1.0f64), |(x, lo, hi), &(px, py)| (x.max(px), lo.min(py), hi.max(py)));
    let ymin = (ymin.min(ymax) * 0.7).max(0.1);
    let mut chart = ChartBuilder::on(&root)
        .caption(m.title(), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d((1.0..xmax * 1.2).log_scale(), (ymin..ymax * 1.5).log_scale())
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("1/(1 − percentile): 10 = p90, 100 = p99, 1000 = p99.9")
        .y_desc("latency [µs]")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| if *v >= 10.0 { format!("{v:.0}") } else { format!("{v:.1}") })
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|x| e(&x))?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))
            .map_err(|x| e(&x))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(|x| e(&x))?;
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_curve_follow_the_rows() {
        let rows = vec![(1.0, 0.0, 1), (2.0, 0.5, 50), (5.0, 0.99, 99), (9.0, 1.0, 100)];
        assert_eq!(pct(&rows, 0.5), 2.0);
        assert_eq!(pct(&rows, 0.9), 5.0);
        assert_eq!(pct(&rows, 1.0), 9.0);
        assert_eq!(max(&rows), 9.0);
        let c = curve(&rows);
        assert_eq!(c[0], (1.0, 1.0));
        assert_eq!(c[1], (2.0, 2.0));
        assert!((c[2].0 - 100.0).abs() < 1e-9);
        assert_eq!(c[3], (100.0, 9.0));
    }

    #[test]
    fn links_pair_with_udp_and_loops_with_the_floor_when_both_ran() {
        let names = ["floor", "loop-reach-10hz", "iceoryx2-board-1khz", "fri-udp-1khz", "iceoryx2-board-1khz-spin400"];
        let kind = |n: &str| match n {
            n if n.starts_with("floor") => Some(Kind::Floor),
            n if n.starts_with("loop") => Some(Kind::Loop(ModelKind::Reach)),
            n if n.starts_with("iceoryx2-board") => Some(Kind::Robot(LinkKind::Iceoryx2Board)),
            n if n.starts_with("fri-udp") => Some(Kind::Robot(LinkKind::FriUdp)),
            _ => None,
        };
        let p = pairs(&names, kind);
        assert_eq!(
            p,
            vec![
                ("loop-reach-10hz".into(), "floor".into(), Metric::Wake),
                ("iceoryx2-board-1khz".into(), "fri-udp-1khz".into(), Metric::RoundTrip),
            ],
            "the spinning board has no spinning UDP partner in this selection"
        );
        let wake =
            ["floor", "floor-noqos", "loop-reach-10hz", "loop-reach-10hz-qos", "floor-load", "loop-reach-10hz-load"];
        assert_eq!(
            pairs(&wake, kind),
            vec![
                ("loop-reach-10hz".into(), "floor-noqos".into(), Metric::Wake),
                ("loop-reach-10hz".into(), "floor".into(), Metric::Wake),
                ("loop-reach-10hz-qos".into(), "floor".into(), Metric::Wake),
                ("loop-reach-10hz-load".into(), "floor-load".into(), Metric::Wake),
            ],
            "a loop holding no PM QoS request meets cyclictest holding none, and cyclictest's default"
        );
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    /// Two rounds of a board/UDP pair, from histograms on disk: the report's ratios and
    /// counts are the measured ones.
    #[test]
    fn rounds_report_pairs_each_round_and_counts_the_rounds_at_par() {
        use super::super::Scenario;
        let root = std::env::temp_dir().join(format!("reblend-rounds-{}", std::process::id()));
        let outcome = |round: usize, link: LinkKind, p50_us: u64, rate: &str| {
            let name = format!("{}-1khz", link.name());
            let dir = root.join(format!("round{round}")).join(&name);
            std::fs::create_dir_all(dir.join("sim")).unwrap();
            let mut h = reblend_stats::histogram();
            h.record_n(p50_us * 1000, 99).unwrap();
            h.record(4 * p50_us * 1000).unwrap();
            std::fs::write(
                dir.join("sim/answer_latency.hgrm"),
                reblend_stats::hgrm::percentile_distribution(&h, 1000.0, 5),
            )
            .unwrap();
            let scenario = Scenario {
                name,
                kind: Kind::Robot(link),
                model: ModelKind::Reach,
                rate: 1000.0,
                load: false,
                fifo: true,
                spin_us: 0,
                awake: false,
                one_cpu: false,
                qos: false,
                viewer: false,
            };
            Outcome {
                scenario,
                dir,
                error: None,
                counters: [("rt_allocations", 0.0), ("steal_s", 0.5)].into_iter().collect(),
                sim: [("answer_rate".to_string(), rate.to_string())].into_iter().collect(),
            }
        };
        // A scenario interrupted before it measured anything.
        let mut interrupted = outcome(1, LinkKind::Iceoryx2Board, 90, "0.9996");
        interrupted.scenario.name = "iceoryx2-board-1khz-spin400".into();
        interrupted.error = Some("interrupted".into());
        interrupted.counters.clear();
        interrupted.sim.clear();
        let rounds = vec![
            vec![
                outcome(1, LinkKind::Iceoryx2Board, 90, "0.9996"),
                outcome(1, LinkKind::FriUdp, 100, "0.9990"),
                interrupted,
            ],
            vec![outcome(2, LinkKind::FriUdp, 100, "1.0000"), outcome(2, LinkKind::Iceoryx2Board, 120, "0.9980")],
        ];
        let md = write_rounds(&root, &rounds, Window { seconds: 20.0, slices: 1 }, true).unwrap();
        std::fs::remove_dir_all(&root).unwrap();
        assert!(md.contains("## iceoryx2-board-1khz against fri-udp-1khz: round_trip"), "{md}");
        assert!(md.contains("| 1 | 90.0 | 100.0 | 0.90 |"), "{md}");
        assert!(md.contains("| 2 | 120.1 | 100.0 | 1.20 |"), "{md}");
        assert!(md.contains("Over 2 paired rounds: p50 ratio median 1.05, ≤ 1 in 1;"), "{md}");
        assert!(md.contains("| iceoryx2-board-1khz | 2 | 0.9980 | 0.9988 | 1 | 0 |"), "{md}");
        assert!(md.contains("| fri-udp-1khz | 2 | 0.9990 | 0.9995 | 2 | 0 |"), "{md}");
        assert!(md.contains("| iceoryx2-board-1khz-spin400 | 0 | – | – | – | – |"), "{md}");
    }

    #[test]
    fn load_runs_compare_with_their_idle_counterpart() {
        assert_eq!(idle_name("loop-reach-10hz-load-nofifo"), "loop-reach-10hz");
        assert_eq!(idle_name("iceoryx2-1khz-load"), "iceoryx2-1khz");
        assert_eq!(ratio(3.0, 2.0), "1.50");
        assert_eq!(ratio(3.0, 0.0), "–");
    }
}
