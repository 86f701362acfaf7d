//! The bridge's latency (issue 40): an environment update published by the Cyclone DDS
//! peer on the other "host" (namespace) → the first setpoint that used it, against the
//! same updates from a local iceoryx2 client. Both read from reblendd's own
//! `env_to_setpoint` histogram (from the update's `stamp_ns` to the tick that sent the
//! first setpoint using it). The bridge stamps each update with its DDS sample's source
//! timestamp (the peer's wall clock at `write`), carried over to CLOCK_MONOTONIC by its
//! age on the bridge's wall clock: both namespaces share the machine's clocks, so the
//! figure includes the peer's DDS write, the veth, RustDDS and the bridge. The local
//! client stamps with CLOCK_MONOTONIC as it publishes.
//!
//! Ignored (a measurement, no assertion on time): `scripts/bench-ros2.sh` runs it once the
//! host is idle and writes `docs/bench/runs/<date>-ros2-bridge/`.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use reblend_ipc::ControllerState;

use super::{Rig, requirements};
use crate::util::Daemon;

/// Rounds of (DDS window, iceoryx2 window), interleaved so drift hits both alike.
const ROUNDS: usize = 3;
/// Updates per window, at [`HZ`] (`REBLEND_ROS2_BENCH_UPDATES` sets fewer, for a check
/// of the harness itself).
const UPDATES: usize = 400;
const HZ: f64 = 50.0;
/// Each gap between updates is lengthened by a uniform draw from 0 to this \[ms\]: a
/// period of whole ticks (20 ms) would put every update at one phase of the robot's 1 ms
/// cycle, and the figure would measure that phase, not the path (the first run did).
const JITTER_MS: f64 = 1.0;
const STATES: [[f64; 2]; 4] = [[0.8, 0.6], [0.75, 0.55], [0.85, 0.65], [0.7, 0.6]];

/// Uniform draws in [0, 1) (SplitMix64).
struct Uniform(u64);

impl Uniform {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) as f64 / (u64::MAX as f64 + 1.0)
    }
}

/// The host's CPU time counters (/proc/stat's first line): (steal, total) in ticks.
fn cpu_ticks() -> (u64, u64) {
    let stat = std::fs::read_to_string("/proc/stat").unwrap();
    let v: Vec<u64> = stat.lines().next().unwrap().split_whitespace().skip(1).map(|x| x.parse().unwrap()).collect();
    (v.get(7).copied().unwrap_or(0), v.iter().take(8).sum())
}

/// Keeps the arm moving (a Ready or Done daemon is started, a Fault reset) until `stop`:
/// the daemon records env → setpoint only for setpoints of a movement.
fn keeper(instance: String, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<(u64, u64)> {
    std::thread::spawn(move || {
        let d = reblend_client::Daemon::connect(&instance).unwrap();
        let (mut starts, mut resets) = (0, 0);
        while !stop.load(Ordering::SeqCst) {
            match d.status().ok().and_then(|t| ControllerState::from_code(t.state)) {
                Some(ControllerState::Ready | ControllerState::Done) if d.start().is_ok() => starts += 1,
                Some(ControllerState::Fault) => {
                    let _ = d.reset();
                    resets += 1;
                }
                _ => {}
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        (starts, resets)
    })
}

/// The window's env → setpoint samples, added into `into`.
fn window(d: &Daemon, into: &mut Histogram<u64>, send: impl FnOnce()) {
    d.ok(&["write-stats", "--reset"]);
    send();
    std::thread::sleep(Duration::from_millis(200)); // the last update's setpoint
    d.ok(&["write-stats"]);
    let counts = std::fs::read_to_string(d.dir.join("stats/env_to_setpoint.counts")).unwrap();
    reblend_stats::add_counts(into, &counts).unwrap();
}

fn row(name: &str, h: &Histogram<u64>) -> String {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    format!(
        "| {name} | {} | {:.0} | {:.0} | {:.0} | {:.0} |",
        h.len(),
        us(0.5),
        us(0.99),
        us(0.999),
        h.max() as f64 / 1e3
    )
}

fn command_output(program: &str, args: &[&str]) -> String {
    std::process::Command::new(program)
        .args(args)
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default()
}

#[test]
#[ignore = "a measurement: scripts/bench-ros2.sh runs it on an idle host"]
fn ros2_bridge_latency() {
    let Some(python) = requirements() else { return };
    let _one = crate::fri_e2e::one_robot_at_a_time();
    let out = std::env::var_os("REBLEND_ROS2_BENCH_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/ros2-bench"));
    std::fs::create_dir_all(&out).unwrap();
    let load = std::fs::read_to_string("/proc/loadavg").unwrap();
    let mut rig = Rig::start(&python, "ros2-bench");
    let first = rig.peer.ask("{\"cmd\": \"wait_joints\", \"timeout\": 30}", Duration::from_secs(40));
    assert_eq!(first["ok"], true, "{}", rig.logs());
    let stop = Arc::new(AtomicBool::new(false));
    let keep = keeper(rig.d.instance.clone(), stop.clone());
    std::thread::sleep(Duration::from_secs(2));
    let client = reblend_client::Daemon::connect(&rig.d.instance).unwrap();
    let mut local = client.env_publisher().unwrap();
    let updates: usize =
        std::env::var("REBLEND_ROS2_BENCH_UPDATES").ok().and_then(|v| v.parse().ok()).unwrap_or(UPDATES);
    let states: Vec<String> = (0..updates).map(|i| format!("{:?}", STATES[i % STATES.len()])).collect();
    let cmd =
        format!("{{\"cmd\": \"env\", \"hz\": {HZ}, \"jitter_ms\": {JITTER_MS}, \"states\": [{}]}}", states.join(", "));
    let (mut dds, mut iox) = (reblend_stats::histogram(), reblend_stats::histogram());
    let mut jitter = Uniform(0x9E37_79B9_7F4A_7C15);
    let (steal0, total0) = cpu_ticks();
    let (t0, wall0) = (Instant::now(), command_output("date", &["-u", "+%FT%TZ"]));
    for _ in 0..ROUNDS {
        window(&rig.d, &mut dds, || {
            let _ = rig.peer.ask(&cmd, Duration::from_secs(60));
        });
        window(&rig.d, &mut iox, || {
            let mut next = Instant::now();
            for i in 0..updates {
                local.send(&STATES[i % STATES.len()]).unwrap();
                next += Duration::from_secs_f64(1.0 / HZ + jitter.next() * JITTER_MS / 1e3);
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
            }
        });
    }
    let (steal1, total1) = cpu_ticks();
    let secs = t0.elapsed().as_secs_f64();
    stop.store(true, Ordering::SeqCst);
    let (starts, resets) = keep.join().unwrap();
    // The bridge's own account of its stamps, in its exit line.
    let pid = rig.bridge.as_ref().unwrap().0.id().to_string();
    let _ = std::process::Command::new("kill").args(["-TERM", &pid]).status();
    let t = Instant::now();
    while !matches!(rig.bridge.as_mut().unwrap().0.try_wait(), Ok(Some(_))) && t.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let bridge_log = std::fs::read_to_string(rig.d.dir.join("bridge.log")).unwrap_or_default();
    let stamped = bridge_log.lines().find(|l| l.contains("stopped;")).unwrap_or("(no exit line)").to_string();
    let steal = 100.0 * (steal1 - steal0) as f64 / (total1 - total0).max(1) as f64;
    let commit = command_output("git", &["-C", env!("CARGO_MANIFEST_DIR"), "rev-parse", "--short", "HEAD"]);
    let mut md = String::new();
    let _ = writeln!(md, "# ROS 2 bridge: env update → first setpoint using it\n");
    let _ = writeln!(md, "- date: {wall0}, {secs:.0} s; commit {commit} (plus the working tree's changes, if any)");
    let _ = writeln!(md, "- command: `scripts/bench-ros2.sh` (the ignored test `ros2_bridge_latency`)");
    let _ = writeln!(
        md,
        "- host: 2 vCPUs shared; load at start (/proc/loadavg) `{}`; steal over the window {steal:.2} %",
        load.trim()
    );
    let _ = writeln!(
        md,
        "- {ROUNDS} rounds × ({updates} updates at {HZ} Hz, each gap plus a uniform 0–{JITTER_MS} ms, from the Cyclone DDS peer in the other network namespace, over the veth, through reblend-ros2; then {updates} from an iceoryx2 client on the host), the arm kept moving ({starts} starts, {resets} resets)"
    );
    let _ = writeln!(
        md,
        "- reblendd robot-paced by lwr-sim over the blackboard link, 1 kHz; its `env_to_setpoint` histogram (stamp → the tick that sent the first setpoint using the update)"
    );
    let _ = writeln!(md, "- DDS stamps: the bridge's exit line: `{stamped}`\n");
    let _ = writeln!(md, "| path | samples | p50 [µs] | p99 [µs] | p99.9 [µs] | max [µs] |\n|---|---|---|---|---|---|");
    let _ = writeln!(md, "{}", row("Cyclone DDS peer (other namespace) → reblend-ros2 → reblendd", &dds));
    let _ = writeln!(md, "{}", row("iceoryx2 client on the host → reblendd", &iox));
    let p99 = |h: &Histogram<u64>| h.value_at_quantile(0.99) as f64 / 1e3;
    let _ = writeln!(
        md,
        "\nThe bridge adds {:.0} µs at p50 and {:.0} µs at p99.",
        (dds.value_at_quantile(0.5) as f64 - iox.value_at_quantile(0.5) as f64) / 1e3,
        p99(&dds) - p99(&iox)
    );
    std::fs::write(out.join("README.md"), &md).unwrap();
    std::fs::write(out.join("dds.counts"), reblend_stats::counts_text(&dds)).unwrap();
    std::fs::write(out.join("iceoryx2.counts"), reblend_stats::counts_text(&iox)).unwrap();
    println!("{md}");
    assert!(!dds.is_empty() && !iox.is_empty(), "no env → setpoint samples: {}", rig.logs());
}
