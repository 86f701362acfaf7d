//! The `reblend` CLI end to end: fitting, blending, and clear errors with a non-zero
//! exit for every kind of bad input.

use std::process::Command;
use std::time::Duration;

use crate::util::{TempDir, reblend, stderr, stdout};
use reblend_maths::model::Model;

const T: Duration = Duration::from_secs(60);

/// Runs and expects failure whose stderr contains every one of `needles`.
fn fails_with(dir: &TempDir, args: &[&str], needles: &[&str]) {
    let o = reblend(dir.path(), args, T);
    let err = stderr(&o);
    assert!(!o.status.success(), "{args:?} succeeded; stdout: {}", stdout(&o));
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: stderr lacks {n:?}:\n{err}");
    }
}

fn csv(rows: &[(f64, f64, f64)]) -> String {
    let mut s = String::from("t, dof0, dof1\n");
    for (t, a, b) in rows {
        s += &format!("{t}, {a}, {b}\n");
    }
    s
}

fn smooth_demo(scale: f64) -> String {
    csv(&(0..=200)
        .map(|k| {
            let t = k as f64 / 100.0;
            (t, scale * (t * 1.3).sin(), scale * t * t)
        })
        .collect::<Vec<_>>())
}

#[test]
fn fit_task_then_blend_writes_the_trajectory() {
    let d = TempDir::new("fit-blend");
    let o = reblend(d.path(), &["fit", "--task", "obstacle", "--out", "m.json"], T);
    assert!(o.status.success(), "{}", stderr(&o));
    let model = Model::load(&d.join("m.json")).unwrap();
    assert_eq!(model.db.len(), 18);
    assert_eq!(model.task.as_deref(), Some("obstacle"));

    let o = reblend(d.path(), &["blend", "--model", "m.json", "--q", "1.4,5.1", "--csv", "out.csv"], T);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("reward against eq. 14 ground truth"), "{}", stdout(&o));
    let text = std::fs::read_to_string(d.join("out.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,pos0,vel0"));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 4001);
    assert_eq!(rows[4000][0], 4.0);
    // The blended trajectory starts near eq. 14 at (1.4, 5.1): y(0) = 5.1 e^{-0.98} = 1.91.
    assert!((rows[0][1] - 1.91).abs() < 0.3, "{}", rows[0][1]);
}

#[test]
fn blend_with_switch_reports_continuity() {
    let d = TempDir::new("switch");
    for (filter, ok) in [("first", true), ("second", true), ("none", true), ("third", false)] {
        let o = reblend(
            d.path(),
            &[
                "blend",
                "--q",
                "1.4,6.0",
                "--switch-at",
                "1.5",
                "--q2",
                "1.4,7.0",
                "--alpha-s",
                "0.8",
                "--filter",
                filter,
            ],
            T,
        );
        assert_eq!(o.status.success(), ok, "{filter}: {}", stderr(&o));
        if ok {
            assert!(stdout(&o).contains("switch at 1.5 s"), "{}", stdout(&o));
        }
    }
}

#[test]
fn fit_from_demonstrations() {
    let d = TempDir::new("demos");
    d.write("a.csv", &smooth_demo(1.0));
    d.write("b.csv", &smooth_demo(2.0));
    d.write("m.toml", "[[demo]]\ncsv = \"a.csv\"\nq = [0.0]\n\n[[demo]]\ncsv = \"b.csv\"\nq = [1.0]\n");
    let o = reblend(d.path(), &["fit", "--demos", "m.toml", "--basis", "20", "--out", "m.json"], T);
    assert!(o.status.success(), "{}", stderr(&o));
    let m = Model::load(&d.join("m.json")).unwrap();
    assert_eq!((m.db.len(), m.db.dofs(), m.db.basis(), m.db.state_dim()), (2, 2, 20, 1));
    let o = reblend(d.path(), &["blend", "--model", "m.json", "--q", "0.5", "--csv", "o.csv"], T);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read_to_string(d.join("o.csv")).unwrap().starts_with("t,pos0,pos1,vel0,vel1\n"));
}

/// `--task` with `--demos` names what the demonstrations are of (the pouring manifest's
/// documented command); a task that generates its own database refuses demonstrations.
#[test]
fn fit_from_demonstrations_stores_the_task_they_are_of() {
    let d = TempDir::new("demos-task");
    d.write("a.csv", &smooth_demo(1.0));
    d.write("b.csv", &smooth_demo(2.0));
    d.write("m.toml", "[[demo]]\ncsv = \"a.csv\"\nq = [0.0]\n\n[[demo]]\ncsv = \"b.csv\"\nq = [1.0]\n");
    let o = reblend(d.path(), &["fit", "--demos", "m.toml", "--basis", "20", "--task", "pour", "--out", "m.json"], T);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(Model::load(&d.join("m.json")).unwrap().task.as_deref(), Some("pour"));
    fails_with(&d, &["fit", "--demos", "m.toml", "--task", "obstacle", "--out", "x.json"], &["without --demos"]);
    assert!(!d.join("x.json").exists());
}

#[test]
fn bad_demonstrations_are_named_with_file_and_line() {
    let d = TempDir::new("bad-demos");
    d.write("good.csv", &smooth_demo(1.0));
    let cases: [(&str, String, &[&str]); 6] = [
        ("nan.csv", "t, a\n0, 1\n0.5, NaN\n1, 2\n".into(), &["nan.csv:3", "not finite"]),
        ("word.csv", "t, a\n0, 1\n0.5, x\n1, 2\n".into(), &["word.csv:3", "not a number"]),
        ("time.csv", "t, a\n0, 1\n0.5, 2\n0.5, 3\n".into(), &["time.csv:4", "does not increase"]),
        ("cols.csv", "t, a\n0, 1\n0.5, 2, 3\n1, 2\n".into(), &["cols.csv:3", "columns"]),
        ("header.csv", "a, b\n0, 1\n".into(), &["header.csv:1", "header"]),
        ("short.csv", "t, a\n0, 1\n1, 2\n".into(), &["short.csv", "at least 3"]),
    ];
    for (name, text, needles) in cases {
        d.write(name, &text);
        d.write("m.toml", &format!("[[demo]]\ncsv = \"{name}\"\nq = [0.0]\n"));
        fails_with(&d, &["fit", "--demos", "m.toml", "--out", "m.json"], needles);
    }
    d.write("m.toml", "[[demo]]\ncsv = \"missing.csv\"\nq = [0.0]\n");
    fails_with(&d, &["fit", "--demos", "m.toml", "--out", "m.json"], &["missing.csv"]);
    d.write("m.toml", "[[demo]]\ncsv = \"good.csv\"\nq = [0.0]\n[[demo]]\ncsv = \"good.csv\"\nq = [0.0]\n");
    fails_with(&d, &["fit", "--demos", "m.toml", "--out", "m.json"], &["same q"]);
    d.write("m.toml", "[[demo]]\ncsv = \"good.csv\"\nq = [0.0]\n[[demo]]\ncsv = \"good.csv\"\nq = [1.0, 2.0]\n");
    fails_with(&d, &["fit", "--demos", "m.toml", "--out", "m.json"], &["state dimension"]);
    d.write("one.csv", "t, a\n0, 1\n0.5, 2\n1, 3\n");
    d.write("m.toml", "[[demo]]\ncsv = \"good.csv\"\nq = [0.0]\n[[demo]]\ncsv = \"one.csv\"\nq = [1.0]\n");
    fails_with(&d, &["fit", "--demos", "m.toml", "--out", "m.json"], &["DoF count"]);
    d.write("m.toml", "[[demo]]\ncsv = \"good.csv\"\nq = [0.0]\nspeed = 3\n");
    fails_with(&d, &["fit", "--demos", "m.toml", "--out", "m.json"], &["m.toml", "speed"]);
    fails_with(&d, &["fit", "--demos", "nope.toml", "--out", "m.json"], &["nope.toml"]);
    // The cause once, not once in the message and again as its chained source.
    let o = reblend(d.path(), &["fit", "--demos", "nope.toml", "--out", "m.json"], T);
    assert_eq!(stderr(&o).matches("No such file").count(), 1, "{}", stderr(&o));
    d.write("m.toml", "[[demo]]\ncsv = \"good.csv\"\nq = []\n");
    fails_with(&d, &["fit", "--demos", "m.toml", "--out", "m.json"], &["entry 0", "q is empty"]);
    fails_with(&d, &["fit", "--task", "obstacle", "--basis", "1", "--out", "m.json"], &["basis"]);
    assert!(!d.join("m.json").exists(), "no model may be written on failure");
}

#[test]
fn bad_blend_input_is_a_clear_error() {
    let d = TempDir::new("bad-blend");
    fails_with(&d, &["blend", "--q", "1.4"], &["--q has 1 components", "2"]);
    fails_with(&d, &["blend", "--q", "1.4,nan"], &["not finite"]);
    fails_with(&d, &["blend", "--q", "1.4,inf"], &["not finite"]);
    fails_with(&d, &["blend", "--q", "1.4,abc"], &["not a number"]);
    fails_with(&d, &["blend", "--q", "1,2", "--switch-at", "1.5", "--q2", "1,2,3"], &["--q2 has 3"]);
    fails_with(&d, &["blend", "--q", "1,2", "--switch-at", "9", "--q2", "1,2"], &["--switch-at"]);
    fails_with(&d, &["blend", "--q", "1,2", "--alpha-s", "-1"], &["--alpha-s"]);
    fails_with(&d, &["blend", "--q", "1,2", "--rate", "0"], &["--rate"]);
    fails_with(&d, &["blend", "--model", "missing.json", "--q", "1,2"], &["missing.json"]);
    d.write("garbage.json", "{ not json");
    fails_with(&d, &["blend", "--model", "garbage.json", "--q", "1,2"], &["garbage.json", "not a valid model"]);
    d.write("other.json", r#"{"format": "something-else", "version": 1}"#);
    fails_with(&d, &["blend", "--model", "other.json", "--q", "1,2"], &["format"]);

    // A real model file with its version bumped: a clear version error.
    let o = reblend(d.path(), &["fit", "--task", "obstacle", "--out", "m.json"], T);
    assert!(o.status.success());
    let text = std::fs::read_to_string(d.join("m.json")).unwrap();
    d.write("v9.json", &text.replacen("\"version\": 1", "\"version\": 9", 1));
    fails_with(&d, &["blend", "--model", "v9.json", "--q", "1,2"], &["version 9", "reads version 1"]);
    // A model whose metric is not square.
    let bad = text.replacen("\"z\": [", "\"z\": [[1.0],", 1);
    d.write("badmetric.json", &bad);
    fails_with(&d, &["blend", "--model", "badmetric.json", "--q", "1,2"], &["badmetric.json"]);
}

/// Options out of range are refused before anything is sent, naming the option.
#[test]
fn state_refuses_a_repeat_of_zero() {
    let d = TempDir::new("repeat0");
    d.write("q.csv", "0.8,0.6\n");
    fails_with(&d, &["state", "--from", "q.csv", "--repeat", "0", "--instance", "nobody-here"], &["--repeat"]);
}

/// Piped into a reader that stops early (`| head -1`), a command ends as Unix filters
/// do, not with a panic and a backtrace.
#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    use std::os::unix::process::ExitStatusExt as _;
    use std::process::{Command, Stdio};
    let d = TempDir::new("sigpipe");
    let mut c = Command::new(reblend_tests::bin("reblend"));
    c.args(["fit", "--task", "obstacle", "--out", "m.json"]).current_dir(d.path()).stdin(Stdio::null());
    let mut child = c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    drop(child.stdout.take()); // the reader is gone before the first line
    let o = crate::util::output_within_child(child, T);
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(o.status.signal(), Some(libc::SIGPIPE), "{:?}: {err}", o.status);
}

/// lwr-sim writes one set of demonstrations per call: asked for both, it says so instead of
/// writing one and exiting 0.
#[test]
fn lwr_sim_refuses_two_demonstration_sets_at_once() {
    let d = TempDir::new("sim-demos");
    let mut c = std::process::Command::new(reblend_tests::bin("lwr-sim"));
    c.args(["--write-reaching-demos", "a", "--write-pouring-demos", "b"]).current_dir(d.path());
    let o = crate::util::output_within(c, T);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("cannot be used with"), "{}", stderr(&o));
    assert!(!d.join("a").exists() && !d.join("b").exists());
}

/// A short demo names both options it is about, the default one the user never set too.
#[test]
fn a_demo_shorter_than_its_movement_says_which_options_clash() {
    let d = TempDir::new("demo-short");
    fails_with(&d, &["demo", "--seconds", "4"], &["--move-seconds = 8", "--seconds (4)", "longer --seconds"]);
    fails_with(&d, &["demo", "--seconds", "1"], &["--seconds must be between 2 and 3600, got 1"]);
}

/// Inputs the hostile pass found accepted or panicking: rates and refreshes so small that
/// their period did not fit a `Duration` (exit 101), an unbounded basis (1.5 GB and
/// growing), and `replay --csv` naming the recording itself (overwritten, exit 0).
#[test]
fn tiny_rates_huge_bases_and_a_csv_over_the_recording_are_refused() {
    let dir = TempDir::new("cli-bounds");
    let nobody = crate::util::unique_instance("nobody");
    let rows = dir.write("rows.csv", "1,1\n");
    let from = rows.to_str().unwrap();
    fails_with(
        &dir,
        &["state", "--from", from, "--rate", "1e-300", "--instance", &nobody],
        &["--rate", "0.01", "1e-300"],
    );
    fails_with(&dir, &["monitor", "--refresh", "1e-300", "--instance", &nobody], &["--refresh", "0.01"]);
    fails_with(&dir, &["monitor", "--refresh", "0", "--instance", &nobody], &["--refresh must be from 0.01"]);
    let out = dir.join("x.json");
    fails_with(
        &dir,
        &["fit", "--task", "obstacle", "--basis", "100000000", "--out", out.to_str().unwrap()],
        &["--basis must be from 2 to 10000", "100000000"],
    );
    assert!(!out.exists());
    let rec = dir.write("run.mcap", "not a recording");
    fails_with(&dir, &["replay", rec.to_str().unwrap(), "--csv", rec.to_str().unwrap()], &["is the recording itself"]);
    assert_eq!(std::fs::read_to_string(&rec).unwrap(), "not a recording");
}

/// Flags that would change nothing are refused, naming what they need: a pace for a single
/// state, lwr-sim's link and policy for the loopback robot. (One address for both FRI ends:
/// `config::daemon::tests::the_robot_is_named_by_its_own_address_…`.)
#[test]
fn flags_that_would_change_nothing_are_refused() {
    let dir = TempDir::new("cli-idle-flags");
    let nobody = crate::util::unique_instance("nobody");
    for flag in [["--rate", "5"], ["--repeat", "3"]] {
        let mut args = vec!["state", "1,1"];
        args.extend(flag);
        args.extend(["--instance", &nobody]);
        fails_with(&dir, &args, &["they need --from FILE"]);
    }
    for flag in [&["--tolerant"][..], &["--link", "fri-udp"], &["--lockstep"]] {
        let mut args = vec!["demo", "--robot", "loopback"];
        args.extend(flag);
        fails_with(&dir, &args, &[flag[0], "needs --robot lwr-sim"]);
    }
}

/// A research verb runs reblend-lab; where it is missing, `reblend` says so and how to get
/// it, instead of an unknown-command error.
#[test]
fn a_research_verb_without_reblend_lab_beside_reblend_says_what_is_missing() {
    let dir = TempDir::new("no-lab");
    let lone = dir.path().join("reblend");
    std::fs::copy(reblend_tests::bin("reblend"), &lone).unwrap();
    let o = Command::new(&lone).args(["fit", "--help"]).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("run by reblend-lab") && err.contains("reblend-lab is missing"), "{err}");
    // Beside it, the same command is the lab's.
    let o = Command::new(reblend_tests::bin("reblend")).args(["fit", "--help"]).output().unwrap();
    assert!(o.status.success() && String::from_utf8_lossy(&o.stdout).contains("Usage: reblend fit"));
}
