//! `reblend view` end to end (issue 39), seen by Foxglove's own WebSocket protocol client
//! (`@foxglove/ws-protocol`, in Node: tests/view/client.mjs): reblendd drives lwr-sim's
//! pouring world over the blackboard link, the view serves both, and the client sees the
//! advertised channels with Foxglove's schema names, subscribes, and decodes the arm's
//! frames, whose chain ends at the flange where the forward kinematics of the joints in the
//! same telemetry put it.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::fri_e2e::{Link, Sim, fri_config_rt, model, until_commanding, wait_state};
use crate::util::{ChildGuard, Daemon, TempDir};
use reblend_ipc::ControllerState;
use reblend_lwr::kinematics;

/// Where the Node client and its packages are (`npm ci --prefix tests/view`, which .ci/run
/// does).
/// Foxglove's protocol client (`tests/view/client.mjs`) on the view at `port`: it follows
/// `topics` until it has `per_topic` messages of each or `seconds` have passed, and writes
/// one JSON line an event to `out` (standard error piped).
fn ws_client(
    dir: &std::path::Path,
    port: u16,
    seconds: &str,
    per_topic: &str,
    topics: &[&str],
    out: &std::path::Path,
) -> Command {
    let mut node = Command::new("node");
    node.current_dir(dir)
        .arg("client.mjs")
        .arg(format!("ws://127.0.0.1:{port}"))
        .args([seconds, per_topic])
        .args(topics);
    node.stdin(Stdio::null()).stdout(std::fs::File::create(out).unwrap()).stderr(Stdio::piped());
    node
}

fn client_dir() -> std::path::PathBuf {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/view");
    assert!(
        dir.join("node_modules/@foxglove/ws-protocol").is_dir(),
        "Foxglove's protocol client is not installed: run `npm ci --prefix tests/view` (.ci/run does)"
    );
    dir
}

/// Starts `reblend-view` on a free port; returns it and the port it printed.
fn start_view(d: &Daemon) -> (ChildGuard, u16) {
    start_view_for(d, 120)
}

fn start_view_for(d: &Daemon, seconds: u32) -> (ChildGuard, u16) {
    start_view_with(d, seconds, &[])
}

/// As [`start_view_for`], with more arguments; its log is `view.log` in the daemon's dir.
fn start_view_with(d: &Daemon, seconds: u32, extra: &[&str]) -> (ChildGuard, u16) {
    let log = d.dir.join("view.log");
    let child = Command::new(reblend_tests::bin("reblend-view"))
        .args(["--instance", &d.instance, "--port", "0", "--seconds", &seconds.to_string(), "--config"])
        .arg(d.dir.join("reblendd.toml"))
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let guard = ChildGuard(child);
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if let Some(port) = text.split("on ws://127.0.0.1:").nth(1).and_then(|r| r.split(' ').next()) {
            return (guard, port.parse().unwrap());
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "the view did not start: {text}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits for `child` to exit, at most `deadline`; `what` names the wait in the failure.
fn exit_within(child: &mut ChildGuard, deadline: Duration, what: &str) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.0.try_wait().unwrap() {
            return st;
        }
        assert!(t0.elapsed() < deadline, "{what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn seven(v: &Value) -> [f64; 7] {
    std::array::from_fn(|j| v[j].as_f64().unwrap())
}

#[test]
fn foxgloves_client_sees_the_arm_at_the_forward_kinematics_of_the_telemetrys_joints() {
    let _one = crate::fri_e2e::one_robot_at_a_time();
    let dir = client_dir();
    let models = TempDir::new("view-models");
    let d = Daemon::start("view", &fri_config_rt(Link::Board), &["--model", &model(&models)]);
    let tolerant = "min_quality = \"unacceptable\"\nstart_quality = \"bad\"\nmisses_to_mon = 1000\n";
    let mut sim = Sim::start_with(&d, Link::Board, 120.0, tolerant, "[world]\nkind = \"pour\"\n");
    let (view, port) = start_view(&d);
    d.ok(&["state", "0.85,0.62"]);
    until_commanding(&d, "start", Duration::from_secs(20), || "the robot never granted command mode".into());
    wait_state(&d, ControllerState::Running, Duration::from_secs(10));

    // Its output to a file: a pipe nobody reads until it exits would fill.
    let out_path = d.dir.join("client.out");
    let mut node = ws_client(&dir, port, "40", "60", &["/tf", "/reblend/joints", "/scene"], &out_path);
    let o = crate::util::output_within_child(node.spawn().expect("node (Node.js) on PATH"), Duration::from_secs(60));
    let out = std::fs::read_to_string(&out_path).unwrap();
    assert!(o.status.success(), "the client failed: {}\n{}", out, String::from_utf8_lossy(&o.stderr));
    let lines: Vec<Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();

    // The advertised channels and their schema names.
    let adv = lines.iter().find(|l| l["event"] == "advertise").expect("no advertise");
    let schema_of = |topic: &str| {
        adv["channels"].as_array().unwrap().iter().find(|c| c["topic"] == topic).map(|c| c["schemaName"].clone())
    };
    for (topic, name) in reblend_record::foxglove::TOPICS {
        assert_eq!(schema_of(topic), Some(Value::from(name)), "{adv}");
    }
    assert_eq!(schema_of("/tf"), Some("foxglove.FrameTransforms".into()));
    assert_eq!(schema_of("/scene"), Some("foxglove.SceneUpdate".into()));
    assert_eq!(schema_of("/reblend/log"), Some("foxglove.Log".into()));

    // Every /tf decoded, paired with the joints of the same telemetry (one stamp).
    let msgs = |topic: &str| -> Vec<&Value> {
        lines.iter().filter(|l| l["event"] == "message" && l["topic"] == topic).map(|l| &l["msg"]).collect()
    };
    let joints = msgs("/reblend/joints");
    let (mut pairs, mut worst, mut first, mut moved) = (0, 0.0f64, None, 0.0f64);
    for tf in msgs("/tf") {
        let stamp = &tf["transforms"][0]["timestamp"];
        let Some(j) = joints.iter().find(|j| &j["timestamp"] == stamp) else { continue };
        for (prefix, field) in [("", "measured"), ("cmd/", "setpoint")] {
            let q = seven(&j[field]);
            let flange = reblend_record::foxglove::pose_in_world(tf, &format!("{prefix}lwr_flange"))
                .unwrap_or_else(|| panic!("no chain from {prefix}lwr_flange to world in {tf}"));
            worst = worst.max((flange.translation - kinematics::forward(&q).translation).length());
        }
        let q = seven(&j["measured"]);
        let q0 = *first.get_or_insert(q);
        moved = moved.max((0..7).map(|k| (q[k] - q0[k]).abs()).fold(0.0, f64::max));
        pairs += 1;
    }
    println!(
        "view: {pairs} /tf messages paired with their telemetry's joints; flange within {worst:.2e} m; arm moved {moved:.4} rad"
    );
    assert!(pairs >= 50, "{pairs} pairs");
    assert!(worst < 1e-6, "the flange is {worst} m from the forward kinematics");
    assert!(moved > 1e-3, "the arm must move while the client watches ({moved} rad)");

    // The plots' limits are the daemon's own (its configuration).
    let limits = reblend_config::daemon::Config::load(&d.dir.join("reblendd.toml")).unwrap().limits;
    assert_eq!(seven(&joints[0]["acceleration_limit"]), limits.acc_max[..7]);
    assert_eq!(seven(&joints[0]["velocity_limit"]), limits.vel_max[..7]);

    // The scene: the table, cup A on the flange and cup B, from lwr-sim's pouring world.
    let scene = msgs("/scene");
    let ids: Vec<&str> =
        scene.last().unwrap()["entities"].as_array().unwrap().iter().map(|e| e["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["table", "cup_a", "cup_b"]);

    drop(view);
    d.ok(&["shutdown"]);
    std::thread::sleep(Duration::from_millis(500));
    sim.stop(&d.dir);
}

/// Backpressure: a view that falls behind (here stopped outright for 1.5 s, as a host under
/// load might) never holds the daemon up — its ticks go on at 1 kHz, nothing waits on the
/// view — and the view says what it missed (`view_dropped` on `/reblend/loop`).
#[test]
fn a_stalled_view_never_holds_the_daemon_up_and_says_what_it_missed() {
    let dir = client_dir();
    let d = Daemon::start("view-stall", "[telemetry]\nrate_hz = 50\n", &[]);
    let (view, port) = start_view_for(&d, 60);
    let out_path = d.dir.join("client.out");
    let mut node = ws_client(&dir, port, "30", "200", &["/reblend/loop"], &out_path);
    node.stderr(Stdio::null());
    let mut client = ChildGuard(node.spawn().expect("node (Node.js) on PATH"));
    // Once the client has a loop message (not only the topic's advertisement, which names it
    // too: CI once stopped the view between the two, and the first message then missed 60),
    // stop the view for 1.5 s.
    let t0 = Instant::now();
    let first_loop = "\"event\":\"message\",\"topic\":\"/reblend/loop\"";
    while !std::fs::read_to_string(&out_path).unwrap_or_default().contains(first_loop) {
        assert!(t0.elapsed() < Duration::from_secs(20), "the client saw no /reblend/loop");
        std::thread::sleep(Duration::from_millis(50));
    }
    let pid = view.0.id().to_string();
    let before = crate::util::status(&d).tick;
    assert!(Command::new("kill").args(["-STOP", &pid]).status().unwrap().success());
    std::thread::sleep(Duration::from_millis(1500));
    let during = crate::util::status(&d).tick - before;
    assert!(Command::new("kill").args(["-CONT", &pid]).status().unwrap().success());
    let status = exit_within(&mut client, Duration::from_secs(40), "the client did not finish");
    assert!(status.success(), "the client did not get its 200 messages");
    let loops: Vec<Value> = std::fs::read_to_string(&out_path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|l| l["topic"] == "/reblend/loop")
        .map(|l| l["msg"].clone())
        .collect();
    let dropped = loops.last().unwrap()["view_dropped"].as_u64().unwrap();
    println!("view stalled 1.5 s: the daemon ran {during} ticks meanwhile; the view says it missed {dropped} samples");
    assert!(during >= 500, "the daemon ran only {during} ticks in 1.5 s while the view was stopped");
    // A sample every 20 ticks was published meanwhile; the view's subscriber kept the newest
    // 16 (ipc::qos::TELEMETRY_BUFFER), so it missed the rest (± the samples around the stop).
    let published = during / 20;
    let kept = reblend_ipc::qos::TELEMETRY_BUFFER as u64;
    assert!(dropped + kept + 3 >= published && dropped <= published + 3, "{dropped} missed of {published}");
    assert_eq!(loops.first().unwrap()["view_dropped"].as_u64(), Some(0));
    drop(view);
}

/// Backpressure the other way: a viewer that stops reading (a stalled browser) never holds
/// the daemon or the other viewers up. Foxglove's SDK queues at most `--backlog` messages for
/// it and drops the oldest; the view says so on its log and on `/reblend/log`.
#[test]
fn a_viewer_that_stops_reading_is_dropped_from_and_the_view_says_so() {
    let dir = client_dir();
    let d = Daemon::start("view-slow", "[telemetry]\nrate_hz = 50\n", &[]);
    let (_view, port) = start_view_with(&d, 90, &["--backlog", "16"]);
    let view_log = || std::fs::read_to_string(d.dir.join("view.log")).unwrap_or_default();
    let t0 = Instant::now();
    // A viewer that reads, connected once the view follows the daemon (its first state line
    // is out): the next line on /reblend/log is the warning about the other viewer.
    while !view_log().contains("following reblendd") {
        assert!(t0.elapsed() < Duration::from_secs(20), "the view never found the daemon: {}", view_log());
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    let out_path = d.dir.join("client.out");
    let mut node = ws_client(&dir, port, "60", "1", &["/reblend/log"], &out_path);
    node.stderr(Stdio::null());
    let mut reader = ChildGuard(node.spawn().expect("node (Node.js) on PATH"));
    while !std::fs::read_to_string(&out_path).unwrap_or_default().contains("\"/reblend/log\"") {
        assert!(t0.elapsed() < Duration::from_secs(30), "the reading viewer did not connect");
        std::thread::sleep(Duration::from_millis(50));
    }
    let before = crate::util::status(&d).tick;
    let slow_out = d.dir.join("slow.out");
    let slow = Command::new("python3")
        .arg(dir.join("stalled_client.py"))
        .args([&port.to_string(), "60"])
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&slow_out).unwrap())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("python3 on PATH");
    let _slow = ChildGuard(slow);
    let t1 = Instant::now();
    while !view_log().contains("outbox for client") {
        assert!(
            t1.elapsed() < Duration::from_secs(45),
            "the view never said a viewer's outbox was full; the stalled client: {:?}; the view: {}",
            std::fs::read_to_string(&slow_out),
            view_log()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(std::fs::read_to_string(&slow_out).unwrap().starts_with("subscribed 8"));
    let status = exit_within(&mut reader, Duration::from_secs(30), "the reading viewer got no warning");
    let got = std::fs::read_to_string(&out_path).unwrap();
    assert!(status.success() && got.contains("a viewer reads too slowly"), "the reading viewer got: {got}");
    std::thread::sleep(Duration::from_secs(1));
    assert!(crate::util::status(&d).tick > before + 500, "the daemon stalled");
    let full = view_log().matches("Foxglove SDK INFO: outbox for client").count();
    println!("the view's log says a viewer's outbox was full {full} time(s)");
}

/// A viewer built before the SDK (Lichtblick before 1.22.1, the open-source Foxglove Studio)
/// offers the protocol only as `foxglove.websocket.v1`, which the SDK's server refuses; the
/// view's front door renames it in the handshake, and the viewer gets its channels and
/// messages under the name it asked for.
#[test]
fn a_viewer_that_knows_only_the_protocols_old_name_is_served() {
    let dir = client_dir();
    let d = Daemon::start("view-legacy", "[telemetry]\nrate_hz = 50\n", &[]);
    let (_view, port) = start_view_for(&d, 60);
    let out_path = d.dir.join("client.out");
    let mut node = ws_client(&dir, port, "30", "3", &["/reblend/loop", "/tf"], &out_path);
    node.env("LEGACY", "1");
    let o = crate::util::output_within_child(node.spawn().expect("node (Node.js) on PATH"), Duration::from_secs(40));
    let out = std::fs::read_to_string(&out_path).unwrap();
    assert!(o.status.success(), "the legacy viewer failed: {out}\n{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let open = lines.iter().find(|l| l["event"] == "open").expect("no open");
    assert_eq!(open["protocol"], "foxglove.websocket.v1");
    let adv = lines.iter().find(|l| l["event"] == "advertise").expect("no advertise");
    assert!(adv["channels"].as_array().unwrap().iter().any(|c| c["schemaName"] == "foxglove.FrameTransforms"));
    let loops = lines.iter().filter(|l| l["event"] == "message" && l["topic"] == "/reblend/loop").count();
    assert!(loops >= 3, "{out}");
}
