//! The latency harness end to end on a small matrix: every scenario starts its own
//! processes on its own instance, and leaves histograms, plots, counters and a summary.
//! No timing is asserted (the machine is shared); what is checked is that each metric was
//! measured and that the counters account for every update.

use std::path::Path;
use std::time::Duration;

use crate::util::TempDir;

fn samples(path: &Path) -> u64 {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    reblend_stats::hgrm::parse(&text).unwrap().last().map_or(0, |r| r.2)
}

/// The cells of the counters table's row for `scenario`.
fn counters_row(summary: &str, scenario: &str) -> Vec<String> {
    let section = summary.split("## Counters over each window").nth(1).expect("counters section");
    let line = section
        .lines()
        .find(|l| l.starts_with(&format!("| {scenario} |")))
        .unwrap_or_else(|| panic!("no counters row for {scenario}"));
    line.trim_matches('|').split('|').map(|c| c.trim().to_string()).collect()
}

/// The robot scenarios: FRI-UDP with the client at 10 kHz (updates superseded within a
/// tick), and the blackboard link with `keep_awake`, so that a host stealing from halted
/// vCPUs does not keep the link from reaching OK quality (as fri_e2e's real-time tests
/// found, `fri_config_rt`); the harness is what is tested here, not the host.
#[test]
fn the_harness_measures_every_metric_on_a_small_matrix() {
    let dir = TempDir::new("bench");
    let out = dir.join("out");
    let o = crate::util::reblend(
        dir.path(),
        &[
            "bench",
            "--seconds",
            "1",
            "--no-load",
            "--only",
            "floor,loop-reach-10hz,fri-udp-10khz,iceoryx2-board-1khz-awake",
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(240),
    );
    let text = crate::util::stdout(&o);
    assert!(o.status.success(), "{text}\n{}", crate::util::stderr(&o));
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    for heading in [
        "## Goals",
        "## 1. Loop wake-up",
        "## 2. Tick compute",
        "## 3. Env update",
        "## 4. Setpoint",
        "## 5. Robot round trip",
    ] {
        assert!(summary.contains(heading), "summary lacks {heading}:\n{summary}");
    }
    // The timer-paced loop: wake-up, compute and env → setpoint (the movement was kept running).
    for f in ["wake_latency", "wake_latency_corrected", "compute", "compute_corrected", "env_to_setpoint"] {
        assert!(samples(&out.join(format!("loop-reach-10hz/daemon/{f}.hgrm"))) > 0, "{f}");
    }
    // The robot runs: the robot's stamps reach the daemon and the daemon's reach the robot,
    // over at least a fifth of the window's 1000 (or 10,000) cycles. Not more: with the host
    // stealing heavily, a bar of 500 daemon wake-ups failed a CI preview, and 1 s of
    // fri-udp-1khz run by hand then had 661 cycles, 82 % answered: the minute, not the code.
    for s in ["fri-udp-10khz", "iceoryx2-board-1khz-awake"] {
        let d = out.join(s);
        assert!(samples(&d.join("daemon/wake_latency.hgrm")) > 200, "{s}: daemon wake-up");
        for f in ["answer_latency", "setpoint_receipt", "setpoint_receipt_corrected", "wake_latency"] {
            assert!(samples(&d.join(format!("sim/{f}.hgrm"))) > 200, "{s}: sim {f}");
        }
        // The window's counters: nothing lost, nothing rejected, no allocation on the RT thread.
        let row = counters_row(&summary, s);
        let n = |i: usize| row[i].parse::<f64>().unwrap_or_else(|_| panic!("{s}: column {i} = {:?}", row[i]));
        let (allocs, sent, received, applied, rejected, superseded) = (n(4), n(5), n(6), n(7), n(8), n(9));
        assert_eq!(allocs, 0.0, "{s}: RT allocations");
        assert_eq!(rejected, 0.0, "{s}: the client's states are inside the model's bounds");
        assert_eq!(received, applied + rejected + superseded, "{s}: {row:?}");
        assert!(sent > 0.0 && (received - sent).abs() <= 0.01 * sent + 20.0, "{s}: sent {sent}, received {received}");
        assert!(n(12) > 0.5, "{s}: answer rate {}", row[12]);
        // The host's steal time over the window (Linux always reports it): at most the
        // window's length on every vCPU.
        let cpus = std::thread::available_parallelism().map_or(1, |c| c.get()) as f64;
        assert!((0.0..=n(1) * cpus + 1.0).contains(&n(14)), "{s}: steal {} s", row[14]);
    }
    // The floor, where cyclictest is installed (.ci/run installs it); else the reason is reported.
    if out.join("floor/floor/wake_latency.hgrm").exists() {
        assert!(samples(&out.join("floor/floor/wake_latency.hgrm")) > 500);
        assert!(summary.contains("÷ floor"));
    } else {
        assert!(summary.contains("- floor: "), "a missing floor must say why:\n{summary}");
    }
    for m in ["wake", "compute", "env_to_setpoint", "setpoint_receipt", "round_trip"] {
        for ext in ["svg", "png"] {
            let p = out.join(format!("plot_{m}.{ext}"));
            assert!(std::fs::metadata(&p).map(|m| m.len() > 1000).unwrap_or(false), "{}", p.display());
        }
    }
}

#[test]
fn bad_arguments_are_refused_with_a_reason() {
    let dir = TempDir::new("bench-args");
    let o = crate::util::reblend(dir.path(), &["bench", "--only", "nonesuch"], Duration::from_secs(30));
    assert!(!o.status.success());
    assert!(crate::util::stderr(&o).contains("no scenario matches --only nonesuch"), "{}", crate::util::stderr(&o));
    let o = crate::util::reblend(dir.path(), &["bench", "--seconds", "0"], Duration::from_secs(30));
    assert!(!o.status.success());
    assert!(crate::util::stderr(&o).contains("--seconds must be between 1 and 3600"), "{}", crate::util::stderr(&o));
    let o = crate::util::reblend(dir.path(), &["bench", "--seconds", "3", "--slices", "4"], Duration::from_secs(30));
    assert!(!o.status.success());
    assert!(
        crate::util::stderr(&o).contains("--slices 4 would make each slice of the 3 s window shorter than 1 s"),
        "{}",
        crate::util::stderr(&o)
    );
    let o = crate::util::reblend(dir.path(), &["bench", "--list"], Duration::from_secs(30));
    assert!(o.status.success() && crate::util::stdout(&o).lines().any(|l| l == "iceoryx2-board-1khz-load-nofifo"));
}

/// `--rounds`: each round in its own directory with its own report, the order reversed
/// in the second, and the top summary pairing the link with FRI-UDP round by round; the
/// `-onecpu` pair pins both ends to one CPU in both processes' configs.
#[test]
fn rounds_alternate_the_order_and_pair_each_link_with_udp() {
    let dir = TempDir::new("bench-rounds");
    let out = dir.join("out");
    let o = crate::util::reblend(
        dir.path(),
        &[
            "bench",
            "--seconds",
            "1",
            "--no-load",
            "--rounds",
            "2",
            "--only",
            "iceoryx2-board-1khz-onecpu,fri-udp-1khz-onecpu",
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(240),
    );
    let text = crate::util::stdout(&o);
    assert!(o.status.success(), "{text}\n{}", crate::util::stderr(&o));
    let order: Vec<&str> = text.lines().filter(|l| l.starts_with('[')).map(|l| l.split(' ').nth(1).unwrap()).collect();
    assert_eq!(
        order,
        ["iceoryx2-board-1khz-onecpu", "fri-udp-1khz-onecpu", "fri-udp-1khz-onecpu", "iceoryx2-board-1khz-onecpu"]
    );
    for round in ["round1", "round2"] {
        let summary = std::fs::read_to_string(out.join(round).join("summary.md")).unwrap();
        assert!(summary.contains("## 5. Robot round trip"), "{round}:\n{summary}");
        for s in ["iceoryx2-board-1khz-onecpu", "fri-udp-1khz-onecpu"] {
            assert!(samples(&out.join(round).join(s).join("sim/answer_latency.hgrm")) > 0, "{round}/{s}");
            for cfg in ["reblendd.toml", "lwr-sim.toml"] {
                let text = std::fs::read_to_string(out.join(round).join(s).join(cfg)).unwrap();
                assert!(text.lines().any(|l| l.starts_with("cpu = ")), "{round}/{s}/{cfg} pins no CPU:\n{text}");
                if cfg == "reblendd.toml" {
                    // Not a `-qos` scenario: it asks for no PM QoS request, whatever the default.
                    assert!(text.lines().any(|l| l == "cpu_dma_latency_us = -1"), "{round}/{s}/{cfg}:\n{text}");
                }
            }
        }
    }
    let top = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(top.contains("## iceoryx2-board-1khz-onecpu against fri-udp-1khz-onecpu: round_trip"), "{top}");
    assert!(top.contains("Over 2 paired rounds"), "{top}");
    assert!(top.contains("| iceoryx2-board-1khz-onecpu | 2 |"), "{top}");
}

/// `--slices`: slice 1 of each scenario, then slice 2 in reverse order, each in its own
/// directory on its own instance; each scenario's window holds the samples of both slices.
#[test]
fn slices_interleave_the_scenarios_and_add_up_to_their_window() {
    let dir = TempDir::new("bench-slices");
    let out = dir.join("out");
    let o = crate::util::reblend(
        dir.path(),
        &[
            "bench",
            "--seconds",
            "2",
            "--slices",
            "2",
            "--only",
            "floor,loop-reach-10hz",
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(240),
    );
    let text = crate::util::stdout(&o);
    assert!(o.status.success(), "{text}\n{}", crate::util::stderr(&o));
    let order: Vec<String> = text
        .lines()
        .filter(|l| l.starts_with('['))
        .map(|l| l.split(' ').skip(1).take(4).collect::<Vec<_>>().join(" "))
        .collect();
    assert_eq!(
        order,
        ["floor (slice 1 of", "loop-reach-10hz (slice 1 of", "loop-reach-10hz (slice 2 of", "floor (slice 2 of"]
    );
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(summary.contains("2 s in 2 interleaved slices of 1 s"), "{summary}");
    let mut runs = vec![("loop-reach-10hz", "daemon")];
    if out.join("floor/slice1/floor/wake_latency.hgrm").exists() {
        runs.push(("floor", "floor"));
    } else {
        assert!(summary.contains("- floor: "), "a missing floor must say why:\n{summary}");
    }
    for (s, sub) in runs {
        let window = samples(&out.join(s).join(sub).join("wake_latency.hgrm"));
        let slices: Vec<u64> = (1..=2)
            .map(|k| samples(&out.join(s).join(format!("slice{k}")).join(sub).join("wake_latency.hgrm")))
            .collect();
        assert!(slices.iter().all(|&n| n > 200), "{s}: {slices:?}");
        assert_eq!(window, slices.iter().sum::<u64>(), "{s}: the window is its slices");
    }
    // Counters add up: two windows of about 1 s.
    let row = counters_row(&summary, "loop-reach-10hz");
    let secs: f64 = row[1].parse().unwrap_or_else(|_| panic!("{row:?}"));
    assert!((1.9..4.0).contains(&secs), "{row:?}");
}

/// Every process whose command line mentions `needle` (from /proc).
fn processes_with(needle: &str) -> Vec<String> {
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        if let Ok(cmd) = std::fs::read(e.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) {
                found.push(cmd);
            }
        }
    }
    found
}

#[test]
fn sigterm_ends_the_run_with_its_processes_and_keeps_the_summary() {
    let dir = TempDir::new("bench-term");
    let out = dir.join("out");
    let mut child = std::process::Command::new(reblend_tests::bin("reblend"))
        .args(["bench", "--seconds", "60", "--no-load", "--only", "fri-udp-10hz", "--out", out.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let instance = format!("bench-{}-", child.id());
    // Until the scenario's processes run (the model fit comes first).
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while processes_with(&instance).len() < 2 {
        assert!(std::time::Instant::now() < deadline, "the scenario's processes never started");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("reblend bench did not end within 30 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(!status.success(), "an interrupted run must not report success");
    assert!(processes_with(&instance).is_empty(), "left behind: {:?}", processes_with(&instance));
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(summary.contains("- fri-udp-10hz: interrupted"), "{summary}");
}
