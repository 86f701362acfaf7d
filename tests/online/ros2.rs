//! reblend-ros2 across two hosts (issue 40): reblendd, lwr-sim and the bridge in one
//! network namespace, a foreign DDS peer (Eclipse Cyclone DDS's Python binding, the DDS of
//! rmw_cyclonedds_cpp, with the ROS 2 type names) in another, joined by a veth pair. Both
//! namespaces are the test's own: no DDS packet reaches the machine's interfaces.
//!
//! Needs root (`ip netns`) and a Python with `cyclonedds` (`REBLEND_CYCLONEDDS_PYTHON`, or
//! `target/ddsenv/bin/python`, which `.ci/run` makes). Without them the test says why and
//! passes, except under CI (`CI=true`), where it fails.

mod bench;
mod netns;

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use netns::NetPair;
use reblend_ipc::{ControllerState, Telemetry};
use serde_json::Value;

use crate::util::{ChildGuard, Daemon, model_file, status, wait_for};

/// The joint-state rate the bridge is configured with in these tests \[Hz\].
const RATE_HZ: f64 = 200.0;

/// The daemon on the simulated robot over the blackboard, telemetry at the loop's rate.
const DAEMON: &str = "[loop]\npacing = \"robot\"\n[robot]\nlink = \"iceoryx2-board\"\ntimeout = \"500ms\"\n\
                      [telemetry]\nrate_hz = 1000\n[realtime]\nfifo_priority = 71\n";
const SIM: &str = "[fri]\nlink = \"iceoryx2-board\"\ncycles_to_cmd = 50\nmin_quality = \"unacceptable\"\n\
                   start_quality = \"bad\"\n[realtime]\nfifo_priority = 70\n";

/// The Python with cyclonedds, or why the test cannot run (a failure under CI).
fn python() -> Result<PathBuf, String> {
    let p = std::env::var_os("REBLEND_CYCLONEDDS_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/ddsenv/bin/python"));
    let ok = Command::new(&p).args(["-c", "import cyclonedds.idl"]).output().is_ok_and(|o| o.status.success());
    if ok {
        Ok(p)
    } else {
        Err(format!(
            "no Python with cyclonedds at {} (set REBLEND_CYCLONEDDS_PYTHON, or: python3 -m venv target/ddsenv && \
             target/ddsenv/bin/pip install cyclonedds==11.0.1)",
            p.display()
        ))
    }
}

/// The Python, or `None` after saying why the test does not run here; under CI a panic.
fn requirements() -> Option<PathBuf> {
    let why = netns::unavailable().map_or_else(python, Err);
    match why {
        Ok(p) => Some(p),
        Err(why) if std::env::var("CI").is_ok_and(|v| v == "true") => panic!("the ROS 2 bridge test cannot run: {why}"),
        Err(why) => {
            eprintln!("SKIPPED (not under CI): the ROS 2 bridge test cannot run here: {why}");
            None
        }
    }
}

/// The Cyclone DDS peer in namespace `ns`, driven line by line.
struct Peer {
    stdin: ChildStdin,
    lines: Receiver<String>,
    _child: ChildGuard,
}

impl Peer {
    fn start(python: &PathBuf, ns: &str, iface: &str, domain: u16, log: PathBuf) -> Self {
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/online/ros2/peer.py");
        let uri = format!(
            "<CycloneDDS><Domain><General><Interfaces><NetworkInterface name=\"{iface}\"/></Interfaces></General></Domain></CycloneDDS>"
        );
        let mut child = Command::new("ip")
            .args(&NetPair::exec(ns)[1..])
            .arg(python)
            .arg(script)
            .args([domain.to_string().as_str(), "reblend"])
            .env("CYCLONEDDS_URI", uri)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .expect("spawn the Cyclone DDS peer");
        let (stdin, stdout) = (child.stdin.take().unwrap(), child.stdout.take().unwrap());
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut p = Peer { stdin, lines, _child: ChildGuard(child) };
        p.answer(Duration::from_secs(30));
        p
    }

    fn answer(&mut self, deadline: Duration) -> Value {
        let line = self.lines.recv_timeout(deadline).expect("the peer did not answer in time (see peer.log)");
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("the peer's answer {line}: {e}"))
    }

    /// Sends `cmd` (a JSON object's text) and waits `deadline` for the answer.
    fn ask(&mut self, cmd: &str, deadline: Duration) -> Value {
        writeln!(self.stdin, "{cmd}").expect("write to the peer");
        self.stdin.flush().unwrap();
        self.answer(deadline)
    }

    /// Joint states received in `seconds`.
    fn count(&mut self, seconds: f64) -> Value {
        self.ask(&format!("{{\"cmd\": \"count\", \"seconds\": {seconds}}}"), Duration::from_secs_f64(seconds + 10.0))
    }
}

/// A program of ours run inside `ns`, killed and reaped on drop.
fn spawn_in(ns: &str, bin: &str, args: &[&str], log: PathBuf) -> ChildGuard {
    let child = Command::new("ip")
        .args(&NetPair::exec(ns)[1..])
        .arg(reblend_tests::bin(bin))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn {bin}: {e}"));
    ChildGuard(child)
}

fn bridge(ns: &str, d: &Daemon, domain: u16, log: &str) -> ChildGuard {
    let rate = RATE_HZ.to_string();
    let domain = domain.to_string();
    let args = ["--instance", &d.instance, "--domain-id", &domain, "--rate", &rate, "--service-mapping", "cyclone"];
    spawn_in(ns, "reblend-ros2", &args, d.dir.join(log))
}

fn kill(mut c: ChildGuard) {
    let _ = c.0.kill();
    let start = Instant::now();
    while !matches!(c.0.try_wait(), Ok(Some(_))) {
        assert!(start.elapsed() < Duration::from_secs(10), "the bridge did not die");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn received(v: &Value) -> (u64, f64) {
    (v["received"].as_u64().unwrap(), v["seconds"].as_f64().unwrap())
}

/// The count is the configured rate's: at least 80 % of it (a loaded 2-core machine
/// stalls the bridge now and then; a missed deadline is skipped, not caught up) and never
/// more (each telemetry sample is published once, on the rate's clock).
fn assert_rate(what: &str, v: &Value) {
    let (n, s) = received(v);
    let expected = RATE_HZ * s;
    println!("{what}: received {n} / expected {expected:.0} joint states in {s:.2} s ({:.1} Hz)", n as f64 / s);
    assert!(n as f64 >= 0.8 * expected && n as f64 <= expected + 2.0, "{what}: {v}");
}

fn env_cmd(states: &[&str]) -> String {
    format!("{{\"cmd\": \"env\", \"hz\": 20, \"states\": [{}]}}", states.join(", "))
}

fn state(t: &Telemetry) -> Option<ControllerState> {
    ControllerState::from_code(t.state)
}

/// reblendd and lwr-sim in namespace `a` with the bridge, the peer in `b`. Dropped in
/// field order: the peer, the bridge, the simulator, the daemon, then the namespaces.
struct Rig {
    peer: Peer,
    bridge: Option<ChildGuard>,
    _sim: ChildGuard,
    d: Daemon,
    _models: crate::util::TempDir,
    model: PathBuf,
    domain: u16,
    net: NetPair,
}

impl Rig {
    fn start(python: &PathBuf, tag: &str) -> Self {
        let net = NetPair::create();
        let models = crate::util::TempDir::new("ros2-model");
        let model = model_file(&models);
        let d = Daemon::start_wrapped(tag, DAEMON, &["--model", model.to_str().unwrap()], &NetPair::exec(&net.a));
        let sim_cfg = d.dir.write("lwr-sim.toml", SIM);
        let sim_args = ["--config", sim_cfg.to_str().unwrap(), "--seconds", "3600", "--instance", &d.instance];
        let sim = spawn_in(&net.a, "lwr-sim", &sim_args, d.dir.join("sim.log"));
        wait_for(&d, "ticks from the robot", Duration::from_secs(20), |t| t.tick > 100);
        let domain = (std::process::id() % 200) as u16 + 1;
        let bridge = Some(bridge(&net.a, &d, domain, "bridge.log"));
        let peer = Peer::start(python, &net.b, &net.if_b, domain, d.dir.join("peer.log"));
        Rig { peer, bridge, _sim: sim, d, _models: models, model, domain, net }
    }

    /// Every process's log, for a failure message.
    fn logs(&self) -> String {
        let read = |f: &str| std::fs::read_to_string(self.d.dir.join(f)).unwrap_or_default();
        format!(
            "--- bridge:\n{}{}\n--- peer:\n{}\n--- sim:\n{}\n--- daemon:\n{}",
            read("bridge.log"),
            read("bridge2.log"),
            read("peer.log"),
            read("sim.log"),
            self.d.log()
        )
    }
}

#[test]
fn a_cyclone_dds_peer_on_another_host_gets_joint_states_sets_the_state_and_survives_a_bridge_restart() {
    let Some(python) = requirements() else { return };
    let _one = crate::fri_e2e::one_robot_at_a_time();
    let mut rig = Rig::start(&python, "ros2");
    let logs = |rig: &Rig| rig.logs();

    // Joint states, across the veth, at the configured rate, named as the URDF names them.
    let first = rig.peer.ask("{\"cmd\": \"wait_joints\", \"timeout\": 30}", Duration::from_secs(40));
    assert_eq!(first["ok"], true, "no joint state reached the peer: {first}\n{}", logs(&rig));
    println!("first joint state {:.2} s after the peer started listening", first["after_s"].as_f64().unwrap());
    let c = rig.peer.count(3.0);
    assert_rate("joint states", &c);
    let names: Vec<String> = (1..=7).map(|j| format!("lwr_joint_{j}")).collect();
    assert_eq!(c["names"], serde_json::json!(names), "{c}");
    assert_eq!(c["positions"].as_array().unwrap().len(), 7, "{c}");

    // Environment states from the peer: the valid ones applied, a wrong dimension and a
    // non-finite value rejected and reported back on ~/env_rejected with the reason.
    let before = status(&rig.d);
    let mut states: Vec<&str> = ["[0.8, 0.6]", "[0.75, 0.55]", "[0.85, 0.65]", "[0.7, 0.6]"].repeat(5);
    states.extend(["[0.8, 0.6, 0.1]", "[0.9, 0.62]", "[NaN, 0.6]", "[0.82, 0.58]"]);
    let sent = rig.peer.ask(&env_cmd(&states), Duration::from_secs(20));
    assert_eq!(sent["sent"].as_u64(), Some(states.len() as u64), "{sent}");
    let after = wait_for(&rig.d, "the peer's updates at the daemon", Duration::from_secs(10), |t| {
        t.env_received - before.env_received >= states.len() as u64
    });
    let applied = after.env_applied - before.env_applied;
    let superseded = after.env_superseded - before.env_superseded;
    let rejected = after.env_rejected - before.env_rejected;
    println!(
        "env states: applied {applied} / sent {} ({} valid; {superseded} superseded), rejected {rejected}",
        states.len(),
        states.len() - 2
    );
    assert_eq!((applied + superseded, rejected), (states.len() as u64 - 2, 2), "{}", logs(&rig));
    let r = rig.peer.ask("{\"cmd\": \"rejections\", \"min\": 2, \"timeout\": 10}", Duration::from_secs(20));
    let texts: Vec<&str> = r["rejections"].as_array().unwrap().iter().filter_map(Value::as_str).collect();
    println!("rejections seen by the peer: {texts:?}");
    assert!(texts.iter().any(|t| t.contains("wrong dimension")), "{r}\n{}", logs(&rig));
    assert!(texts.iter().any(|t| t.contains("non-finite")), "{r}\n{}", logs(&rig));
    std::thread::sleep(Duration::from_millis(500));
    let env_state = rig.peer.ask("{\"cmd\": \"env_state\", \"timeout\": 5}", Duration::from_secs(10));
    println!("~/env_state seen by the peer: {}", env_state["env_state"]);
    assert_eq!(env_state["env_state"], serde_json::json!([0.82, 0.58]), "{env_state}");

    // A PointStamped on ~/env_point, mapped by the default `[point] q = ["x", "y"]`.
    let applied0 = status(&rig.d).env_applied;
    rig.peer.ask("{\"cmd\": \"point\", \"xyz\": [0.78, 0.57, 0.3], \"frame\": \"table\"}", Duration::from_secs(10));
    wait_for(&rig.d, "the point's state", Duration::from_secs(10), |t| {
        t.env_applied > applied0 && reblend_client::state_q(t) == [0.78, 0.57]
    });
    println!("~/env_point (0.78, 0.57, 0.3) applied as q = [0.78, 0.57]");

    // /diagnostics: the daemon's state and counters; ~/weights: rows of (index, weight, target).
    let st = rig.peer.ask("{\"cmd\": \"status\", \"timeout\": 5}", Duration::from_secs(10));
    println!("/diagnostics: {}\n~/weights: {}", st["diagnostics"], st["weights"]);
    let diag = &st["diagnostics"];
    assert_eq!((diag["level"].as_u64(), diag["name"].as_str()), (Some(0), Some("reblend: controller")), "{st}");
    assert_eq!(diag["values"]["state"], "ready", "{st}");
    assert_eq!(diag["values"]["last_fault"], "none", "{st}");
    let w = &st["weights"];
    let rows = w["dims"][0][1].as_u64().unwrap();
    assert!(rows >= 1 && w["dims"][1] == serde_json::json!(["index_weight_target", 3, 3]), "{st}");
    assert_eq!(w["data"].as_array().unwrap().len() as u64, 3 * rows, "{st}");

    // The bridge killed: the daemon goes on (no fault, ticks, the same state); restarted,
    // the peer receives again.
    let s0 = status(&rig.d);
    kill(rig.bridge.take().unwrap());
    std::thread::sleep(Duration::from_secs(1));
    let s1 = status(&rig.d);
    println!(
        "bridge killed: daemon {} → {}, ticks {} → {}, faults {} → {}",
        reblend_client::state_name(&s0),
        reblend_client::state_name(&s1),
        s0.tick,
        s1.tick,
        s0.faults,
        s1.faults
    );
    assert_eq!((state(&s1), s1.faults), (state(&s0), s0.faults), "{}", logs(&rig));
    assert!(s1.tick > s0.tick + 100, "the daemon's loop stalled: {} → {}", s0.tick, s1.tick);
    rig.bridge = Some(bridge(&rig.net.a, &rig.d, rig.domain, "bridge2.log"));
    let again = rig.peer.ask("{\"cmd\": \"wait_joints\", \"timeout\": 30}", Duration::from_secs(40));
    assert_eq!(again["ok"], true, "the peer did not resume: {again}\n{}", logs(&rig));
    println!("restarted bridge: first joint state after {:.2} s", again["after_s"].as_f64().unwrap());
    assert_rate("joint states after the restart", &rig.peer.count(2.0));

    // The model as the parameter `model` (rcl_interfaces/SetParameters): a path the daemon
    // reads loads it (a new generation); a missing one is refused with the daemon's reason.
    let generation = status(&rig.d).model_generation;
    let set = |path: &str| serde_json::json!({"cmd": "param_model", "path": path, "timeout": 30}).to_string();
    let ok = rig.peer.ask(&set(rig.model.to_str().unwrap()), Duration::from_secs(40));
    println!("model parameter set to the model: {ok}");
    assert_eq!(ok["results"][0]["successful"], true, "{ok}\n{}", logs(&rig));
    wait_for(&rig.d, "the new model", Duration::from_secs(5), |t| t.model_generation > generation);
    let bad = rig.peer.ask(&set("/nonexistent/model.json"), Duration::from_secs(40));
    println!("model parameter set to a missing file: {bad}");
    assert_eq!(bad["results"][0]["successful"], false, "{bad}");
    assert!(bad["results"][0]["reason"].as_str().unwrap().contains("/nonexistent/model.json"), "{bad}");

    // A stop from the peer (std_srvs/Trigger over rmw_cyclonedds's mapping) reaches the arm.
    let t0 = Instant::now();
    while rig.d.cli(&["start"]).status.success().then_some(()).is_none() {
        assert!(t0.elapsed() < Duration::from_secs(20), "the daemon never started: {}", logs(&rig));
        std::thread::sleep(Duration::from_millis(200));
    }
    wait_for(&rig.d, "running", Duration::from_secs(5), |t| state(t) == Some(ControllerState::Running));
    let stop = rig.peer.ask("{\"cmd\": \"stop\", \"timeout\": 10}", Duration::from_secs(20));
    println!("~/stop answered: {stop}");
    assert_eq!(
        (stop["answered"].as_bool(), stop["success"].as_bool()),
        (Some(true), Some(true)),
        "{stop}\n{}",
        logs(&rig)
    );
    let held = wait_for(&rig.d, "the hold after ~/stop", Duration::from_secs(10), |t| {
        matches!(state(t), Some(ControllerState::Stopping | ControllerState::Ready | ControllerState::Idle))
    });
    assert_eq!(held.faults, s0.faults, "{}", logs(&rig));
    let _ = rig.peer.ask("{\"cmd\": \"count\", \"seconds\": 0}", Duration::from_secs(5));
}
