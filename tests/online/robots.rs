//! Parallel roll-outs (decision 0058): `reblend reproduce reaching` on a pool of one robot
//! and of two gives the same results for its seed, execution by execution, bit for bit.

use std::time::{Duration, Instant};

use crate::util::{TempDir, reblend, stderr, stdout};

/// The small learning of `reproduce reaching` (one update of five roll-outs, two held-out
/// states, six methods: 19 executions) on `robots` robots: results.json, the executions
/// log's lines, the online roll-outs' CSV, and the wall time.
fn small_reaching(dir: &TempDir, robots: usize) -> (serde_json::Value, Vec<serde_json::Value>, String, Duration) {
    let out = dir.join(&format!("out-{robots}"));
    let t0 = Instant::now();
    let o = reblend(
        dir.path(),
        &[
            "reproduce",
            "reaching",
            "--out-dir",
            out.to_str().unwrap(),
            "--held-out",
            "2",
            "--updates",
            "1",
            "--max-learning-states",
            "1",
            "--robots",
            &robots.to_string(),
        ],
        Duration::from_secs(300),
    );
    let wall = t0.elapsed();
    assert!(o.status.success(), "--robots {robots}:\n{}\n{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains(&format!("on {robots} robot(s)")), "{}", stdout(&o));
    let r = serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let log = std::fs::read_to_string(out.join("executions.jsonl")).unwrap();
    let lines = log.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    (r, lines, std::fs::read_to_string(out.join("rollouts_online.csv")).unwrap(), wall)
}

#[test]
fn two_robots_learn_and_evaluate_exactly_as_one() {
    let _one = crate::fri_e2e::one_robot_at_a_time();
    let dir = TempDir::new("robots");
    let (r1, lines1, csv1, wall1) = small_reaching(&dir, 1);
    let (r2, lines2, csv2, wall2) = small_reaching(&dir, 2);
    println!(
        "reproduce reaching, 19 executions: {:.1} s on 1 robot, {:.1} s on 2",
        wall1.as_secs_f64(),
        wall2.as_secs_f64()
    );
    const EXECUTIONS: usize = 1 + 5 + 1 + 2 * 6;
    assert_eq!(lines1.len(), EXECUTIONS);
    assert_eq!(lines2.len(), EXECUTIONS);
    // Every execution: the same number, phase, state seen through the camera, metric and
    // final error, in the same order (each robot of two ran some of them after others
    // than one robot had before them).
    for (k, (a, b)) in lines1.iter().zip(&lines2).enumerate() {
        for key in ["execution", "phase", "q", "q_seen", "z", "alpha_m", "error_m"] {
            assert_eq!(a[key], b[key], "execution {}: {key}", k + 1);
        }
        assert!(a["error_m"].as_f64().is_some_and(|e| e > 0.0 && e < 0.5), "{a}");
    }
    // Every roll-out's parameters and reward, and what was learned.
    assert_eq!(csv1.lines().count(), 1 + EXECUTIONS - 12);
    assert_eq!(csv1, csv2, "the online roll-outs");
    for key in ["learned_m", "learned_alpha_m", "curve", "held_out", "executions"] {
        assert_eq!(r1[key], r2[key], "{key}");
    }
    assert!(r2["sim_summary"].as_str().unwrap().contains("robot 1: "), "{}", r2["sim_summary"]);
}

#[test]
fn robots_must_be_at_least_one() {
    let dir = TempDir::new("robots-zero");
    let o =
        reblend(dir.path(), &["reproduce", "reaching", "--out-dir", "out", "--robots", "0"], Duration::from_secs(30));
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--robots must be at least 1"), "{}", stderr(&o));
    let o =
        reblend(dir.path(), &["reproduce", "synthetic", "--out-dir", "out", "--robots", "2"], Duration::from_secs(30));
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--robots not used by reproduce synthetic"), "{}", stderr(&o));
}
