//! The statistics files against a hostile local user and a failed start (RELIABILITY.md
//! rows 36–37): a stats directory another user could write in is refused at start, by
//! reblendd and lwr-sim, before anything planted there is followed; a start that fails
//! leaves the last run's files as they were. Each test failed on the build before.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{ChildGuard, TempDir, unique_instance};

/// Links at the fixed temporary names the writer used (`.NAME.hgrm.tmp`), at the final
/// names, and at the start's write probe, all to `victim`.
fn plant(dir: &Path, victim: &Path, stems: &[&str]) {
    let mut names = vec![".reblendd-write-test".to_string()];
    for stem in stems {
        for ext in ["hgrm", "counts"] {
            names.push(format!(".{stem}.{ext}.tmp"));
            names.push(format!(".{stem}_corrected.{ext}.tmp"));
        }
    }
    for n in names {
        std::os::unix::fs::symlink(victim, dir.join(n)).unwrap();
    }
}

/// Runs `c`; gives it `deadline` to exit by itself, then SIGTERM (which made the old
/// build write its statistics) and 10 s more. Returns whether it exited by itself, and its
/// stderr.
fn run(mut c: Command, deadline: Duration) -> (bool, Option<i32>, String) {
    let log = std::env::temp_dir().join(format!("reblend-stats-log-{}-{}", std::process::id(), unique_instance("l")));
    c.stdin(Stdio::null()).stdout(Stdio::null()).stderr(std::fs::File::create(&log).unwrap());
    let mut g = ChildGuard(c.spawn().unwrap());
    let t0 = Instant::now();
    let mut by_itself = true;
    let status = loop {
        if let Some(st) = g.0.try_wait().unwrap() {
            break st;
        }
        if by_itself && t0.elapsed() > deadline {
            by_itself = false;
            // SAFETY: kill on our own child's pid.
            unsafe { libc::kill(g.0.id() as i32, libc::SIGTERM) };
        }
        assert!(t0.elapsed() < deadline + Duration::from_secs(10), "{c:?} did not stop");
        std::thread::sleep(Duration::from_millis(20));
    };
    let err = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    (by_itself, status.code(), err)
}

fn reblendd(dir: &TempDir, stats: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(reblend_tests::bin("reblendd"));
    c.args(["--instance", &unique_instance("stats")]).arg("--stats-dir").arg(stats).args(extra).current_dir(dir.path());
    c
}

fn lwr_sim(dir: &TempDir, stats: &Path) -> Command {
    let mut c = Command::new(reblend_tests::bin("lwr-sim"));
    c.args(["--instance", &unique_instance("simstats"), "--seconds", "0.3"])
        .arg("--stats-dir")
        .arg(stats)
        .current_dir(dir.path());
    c
}

/// A stats directory that others can write in (mode 0777, as any `--stats-dir` under
/// /tmp another user made first), or, as root, one another user owns: reblendd and
/// lwr-sim refuse it at start, naming it, its owner and its mode, and the links planted
/// in it at the writer's old temporary names keep their target's bytes.
#[test]
fn a_stats_directory_another_user_could_write_in_is_refused_at_start() {
    let dir = TempDir::new("stats-hostile");
    let victim = dir.write("victim", "precious\n");
    let mut cases: Vec<(PathBuf, &str)> = Vec::new();
    let open = dir.join("open");
    std::fs::create_dir(&open).unwrap();
    std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
    cases.push((open, "mode 0777"));
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        let theirs = dir.join("theirs");
        std::fs::create_dir(&theirs).unwrap();
        std::fs::set_permissions(&theirs, std::fs::Permissions::from_mode(0o755)).unwrap();
        plant(&theirs, &victim, &["wake_latency", "compute", "env_to_setpoint", "env_to_ingest", "wake", "fri_rtt"]);
        std::os::unix::fs::chown(&theirs, Some(65534), Some(65534)).unwrap();
        cases.push((theirs, "owned by user 65534"));
    }
    for (stats, says) in &cases {
        if !says.contains("65534") {
            plant(stats, &victim, &["wake_latency", "compute", "env_to_setpoint", "env_to_ingest", "wake", "fri_rtt"]);
        }
        for (what, c) in [("reblendd", reblendd(&dir, stats, &[])), ("lwr-sim", lwr_sim(&dir, stats))] {
            let (by_itself, code, err) = run(c, Duration::from_secs(8));
            assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious\n", "{what} wrote through a link: {err}");
            assert!(by_itself && code == Some(1), "{what} ran with {} ({code:?}): {err}", stats.display());
            assert!(err.contains(&format!("refusing stats directory {}", stats.display())), "{what}: {err}");
            assert!(err.contains(says), "{what}: {err}");
        }
    }
    // A directory of this user's, 0755, is taken (and made if missing).
    let mine = dir.join("mine/stats");
    let (by_itself, code, err) = run(lwr_sim(&dir, &mine), Duration::from_secs(20));
    assert!(by_itself && code == Some(0), "lwr-sim with {}: {err}", mine.display());
    assert!(std::fs::read_dir(&mine).unwrap().count() > 0, "{err}");
}

/// A start that fails (`--model /nonexistent`: the RT loop ran, the model did not load)
/// leaves the statistics of the last run byte for byte, and writes no new file; it says
/// that it did not write them.
#[test]
fn a_failed_start_keeps_the_earlier_statistics() {
    let dir = TempDir::new("stats-failed-start");
    let stats = dir.join("stats");
    std::fs::create_dir(&stats).unwrap();
    let golden = include_str!("../data/golden.hgrm");
    let mut before = Vec::new();
    for stem in ["wake_latency", "wake_latency_corrected", "compute", "compute_corrected"] {
        let hgrm = stats.join(format!("{stem}.hgrm"));
        std::fs::write(&hgrm, golden).unwrap();
        let counts = stats.join(format!("{stem}.counts"));
        std::fs::write(
            &counts,
            "# reblend histogram counts: value_ns count (one line per recorded bucket, 1 samples)\n5 1\n",
        )
        .unwrap();
        before.push((hgrm.clone(), std::fs::read(&hgrm).unwrap()));
        before.push((counts.clone(), std::fs::read(&counts).unwrap()));
    }
    let (by_itself, code, err) = run(reblendd(&dir, &stats, &["--model", "/nonexistent"]), Duration::from_secs(20));
    assert!(by_itself && code == Some(1), "reblendd {code:?}: {err}");
    assert!(err.contains("loading the model"), "{err}");
    for (path, bytes) in &before {
        assert!(&std::fs::read(path).unwrap() == bytes, "{} was rewritten: {err}", path.display());
    }
    let names: Vec<_> = std::fs::read_dir(&stats).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), before.len(), "no new file: {names:?}");
    assert!(err.contains("statistics not written"), "{err}");
}

/// `write-stats` with a 200-character stats directory: the reply (256 bytes at most)
/// still holds the tick and missed-period summary, and names the directory.
#[test]
fn the_write_stats_reply_keeps_its_summary_for_a_long_directory() {
    let outside = TempDir::new("stats-long");
    let pad = 200usize.saturating_sub(outside.path().display().to_string().len() + 1).max(1);
    let stats = outside.join(&"s".repeat(pad));
    let long = stats.display().to_string();
    assert!(long.len() >= 200, "{} characters", long.len());
    let d = crate::util::Daemon::start("stats-long", "[telemetry]\nrate_hz = 100\n", &["--stats-dir", &long]);
    let t = crate::util::status(&d);
    crate::util::wait_for(&d, "some ticks", Duration::from_secs(10), |s| s.tick > t.tick + 50);
    let msg = d.ok(&["write-stats"]);
    assert!(msg.contains(" ticks, ") && msg.contains(" missed periods"), "the summary is kept: {msg}");
    assert!(msg.contains(&long[long.len() - 40..]), "the directory is named: {msg}");
    assert!(std::fs::read_dir(&stats).unwrap().count() >= 16, "{msg}");
}
