//! The synthetic experiment end to end: `reblend reproduce synthetic` meets the bars of
//! the metric-learning issue, and `learn` / `eval` work and refuse bad input.

use std::time::Duration;

use crate::util::{TempDir, reblend, stderr, stdout};

const T: Duration = Duration::from_secs(300);

fn num(v: &serde_json::Value) -> f64 {
    v.as_f64().expect("a number")
}

#[test]
fn reproduce_synthetic_meets_the_tables_and_orders_the_methods() {
    let d = TempDir::new("reproduce");
    let o = reblend(d.path(), &["reproduce", "synthetic", "--out-dir", "out"], T);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/results.json")).unwrap()).unwrap();

    let t1 = r["table1"].as_array().unwrap();
    assert_eq!(t1.len(), 6);
    for row in t1 {
        let (fin, paper) = (num(&row["final_mean"]), num(&row["paper_final"]));
        assert!(fin >= 0.98, "Table I {}: final {fin} < 0.98", row["q"]);
        let u = row["updates_to_paper_final"].as_u64().unwrap_or(u64::MAX);
        assert!(u <= 10, "Table I {}: paper's final {paper} not reached within 10 updates", row["q"]);
    }
    let t2 = r["table2"].as_array().unwrap();
    assert_eq!(t2.len(), 5);
    for row in t2 {
        assert!(
            num(&row["learned"]) >= num(&row["paper"]),
            "Table II {}: {} < paper {}",
            row["q"],
            row["learned"],
            row["paper"]
        );
    }
    let g: Vec<f64> = r["generalisation"].as_array().unwrap().iter().map(|s| num(&s["mean"])).collect();
    let names: Vec<&str> =
        r["generalisation"].as_array().unwrap().iter().map(|s| s["method"].as_str().unwrap()).collect();
    assert_eq!(names, ["nearest neighbour", "identity metric", "initial metric", "learned metric"]);
    assert!(g[0] < g[1] && g[1] < g[2] && g[2] < g[3], "ordering broken: {g:?}");
    assert_eq!(r["random_states"].as_array().unwrap().len(), 200);

    for f in ["tables.md", "fig1.svg", "fig1.png", "fig2.svg", "fig2.png", "fig3.svg", "fig3.png"] {
        let bytes = std::fs::read(d.join(&format!("out/{f}"))).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(bytes.len() > 1000, "{f} is nearly empty");
        if f.ends_with(".png") {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{f} is not a PNG");
        }
        if f.ends_with(".svg") {
            let s = String::from_utf8(bytes).unwrap();
            assert!(s.contains("<svg") && s.contains("Fig."), "{f} lacks its title");
        }
    }
}

#[test]
fn learn_then_eval_improves_the_reward_at_the_learning_state() {
    let d = TempDir::new("learn");
    let ok = |args: &[&str]| {
        let o = reblend(d.path(), args, T);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        stdout(&o)
    };
    ok(&["fit", "--task", "obstacle", "--out", "m.json"]);
    let out = ok(&[
        "learn",
        "--model",
        "m.json",
        "--task",
        "obstacle",
        "--q-rl",
        "1.9,3.1",
        "--updates",
        "10",
        "--seed",
        "2",
        "--out",
        "l.json",
    ]);
    assert!(out.contains("update  10: mean reward"), "one line per update off a terminal: {out}");
    let table = ok(&["eval", "--model", "l.json", "--task", "obstacle", "--q", "1.9,3.1", "--q", "1.4,5.1"]);
    let row: Vec<f64> = table
        .lines()
        .find(|l| l.starts_with("| [1.9, 3.1]"))
        .unwrap()
        .split('|')
        .filter_map(|c| c.trim().parse().ok())
        .collect();
    // columns: model, init, identity, nn
    assert_eq!(row.len(), 4, "{table}");
    assert!(row[0] > row[1] && row[1] > row[2], "learned > initial > identity at q_rl: {row:?}");
    // Same seed, same model file, byte for byte.
    ok(&[
        "learn",
        "--model",
        "m.json",
        "--task",
        "obstacle",
        "--q-rl",
        "1.9,3.1",
        "--updates",
        "10",
        "--seed",
        "2",
        "--out",
        "l2.json",
    ]);
    assert_eq!(std::fs::read(d.join("l.json")).unwrap(), std::fs::read(d.join("l2.json")).unwrap());
}

#[test]
fn learn_and_eval_refuse_bad_input() {
    let d = TempDir::new("learn-bad");
    let o = reblend(d.path(), &["fit", "--task", "obstacle", "--out", "m.json"], T);
    assert!(o.status.success());
    let base = ["learn", "--model", "m.json", "--task", "obstacle", "--out", "l.json"];
    let cases: [(&[&str], &str); 6] = [
        (&["--q-rl", "1.4"], "--q-rl has 1 components"),
        (&["--q-rl", "1.4,nan"], "not finite"),
        (&["--q-rl", "1.4,5.1", "--sigma", "0"], "--sigma"),
        (&["--q-rl", "1.4,5.1", "--sigma", "-0.3"], "--sigma"),
        (&["--q-rl", "1.4,5.1", "--updates", "0"], "--updates"),
        (&["--q-rl", "1.4,5.1", "--rollouts", "0"], "--rollouts"),
    ];
    for (extra, needle) in cases {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        let o = reblend(d.path(), &args, T);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"));
    }
    for (args, needle) in [
        (vec!["learn", "--model", "m.json", "--task", "pouring", "--q-rl", "1,2", "--out", "l.json"], "pouring"),
        (vec!["eval", "--model", "m.json", "--task", "obstacle", "--q", "1,2,3"], "--q has 3"),
        (vec!["eval", "--model", "m.json", "--task", "obstacle", "--q", "1,inf"], "not finite"),
        (vec!["eval", "--model", "m.json", "--task", "reaching", "--q", "1,2"], "reaching"),
        (vec!["eval", "--model", "m.json", "--task", "obstacle"], "--q"),
        (vec!["eval", "--model", "none.json", "--task", "obstacle", "--q", "1,2"], "none.json"),
        // Tuning must never see a scored state; the obstacle task has no seeded validation set.
        (
            vec!["eval", "--model", "m.json", "--task", "obstacle", "--q", "1.4,5.1", "--validation-q", "1.4,5.1"],
            "never see",
        ),
        (
            vec!["eval", "--model", "m.json", "--task", "obstacle", "--q", "1.4,5.1", "--method", "identity-tuned"],
            "--validation-q",
        ),
    ] {
        let o = reblend(d.path(), &args, T);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
    assert!(!d.join("l.json").exists());
}

/// An option the experiment does not use is refused before anything runs, not ignored.
#[test]
fn reproduce_refuses_options_its_experiment_does_not_use() {
    let d = TempDir::new("reproduce-unused");
    for (args, needle) in [
        (
            vec!["reproduce", "synthetic", "--out-dir", "o", "--held-out", "5", "--link", "fri-udp"],
            "--held-out, --link not used by reproduce synthetic",
        ),
        (
            vec!["reproduce", "reaching", "--out-dir", "o", "--seeds", "3", "--validation", "5"],
            "--seeds, --validation not used by reproduce reaching",
        ),
        (
            vec!["reproduce", "pouring", "--out-dir", "o", "--max-learning-states", "2"],
            "--max-learning-states not used by reproduce pouring",
        ),
    ] {
        let o = reblend(d.path(), &args, T);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
    assert!(!d.join("o").exists(), "nothing ran");
}
