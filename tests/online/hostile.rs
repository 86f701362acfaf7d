//! Hostile input on the command path (RELIABILITY.md: "hostile model paths", "reused
//! request ids", "oversized and overflowing models"), against the real daemon and CLI. Each
//! case was found by hand on an earlier build, and each test failed there.

use std::time::{Duration, Instant};

use crate::util::{Daemon, Raw, TempDir, model_file, reblend, status, stderr, wait_for};
use reblend_ipc::{self as ipc, Command, CommandCode, ControllerState, Open, Reply, ReplyCode, Request, ServiceNames};
use reblend_maths::model::Model;
use reblend_sim::tasks::{generated, reach_standin};

const CONFIG: &str = "[telemetry]\nrate_hz = 100\n";

fn load(raw: &Raw, path: &std::path::Path) -> Reply {
    raw.request(Command::LoadModel(path.to_path_buf()).encode(0).unwrap())
}

fn message(r: &Reply) -> String {
    r.message.get().unwrap_or("?").to_string()
}

fn code(r: &Reply) -> Option<ReplyCode> {
    ReplyCode::from_code(r.code)
}

fn mkfifo(path: &std::path::Path) {
    let c = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo with a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
}

/// A FIFO blocked the command thread in `open()` for ever, `/dev/zero` grew the memory by
/// 320 MB/s: now each is refused at once with the reason, and the daemon goes on.
#[test]
fn hostile_model_paths_are_refused_at_once_and_the_daemon_answers_and_exits_promptly() {
    let dir = TempDir::new("hostile-paths");
    let mut d = Daemon::start("hostile-paths", &format!("{CONFIG}[models]\nmax_file_mib = 1\n"), &[]);
    let raw = Raw::new(&d.instance);
    let fifo = dir.join("model.fifo");
    mkfifo(&fifo);
    let big = dir.join("big.json");
    std::fs::write(&big, vec![b' '; 2 << 20]).unwrap();
    let cases: [(&std::path::Path, &str); 4] = [
        (&fifo, "a FIFO, not a regular file"),
        (std::path::Path::new("/dev/zero"), "a device, not a regular file"),
        (dir.path(), "a directory, not a regular file"),
        (&big, "more than the 1048576 bytes"),
    ];
    for (path, why) in cases {
        let t0 = Instant::now();
        let r = load(&raw, path);
        assert_eq!(code(&r), Some(ReplyCode::Failed), "{}: {}", path.display(), message(&r));
        assert!(message(&r).contains(why), "{}: {}", path.display(), message(&r));
        println!("load {}: refused in {:?}: {}", path.display(), t0.elapsed(), message(&r));
    }
    // Still serving, still ticking, no model.
    let s = status(&d);
    assert_eq!(s.state, ControllerState::Idle as u32);
    let t = s.tick;
    wait_for(&d, "ticks", Duration::from_secs(5), |s| s.tick > t + 50);
    // SIGTERM exits promptly and cleanly.
    assert!(d.signal_and_wait("-TERM", Duration::from_secs(10)).success(), "{}", d.log());
}

/// While a model loads (on the daemon's model worker), the command loop keeps answering:
/// a status request sent after the load comes back first; a second load is told "busy".
#[test]
fn status_and_stop_are_answered_while_a_model_loads() {
    let dir = TempDir::new("slow-load");
    // About 60 MB of JSON: reading, parsing, building and timing it takes a while.
    let m = Model::new(generated::database(800, 7, 500, 2, 3).unwrap(), Some("generated".into()));
    let path = dir.join("large.json");
    m.save(&path).unwrap();
    let config = format!("{CONFIG}[models]\nmax_file_mib = 256\nmax_entries = 1000\n");
    let d = Daemon::start("slow-load", &config, &[]);
    let instance = d.instance.clone();
    let loading = {
        let path = path.clone();
        std::thread::spawn(move || {
            let t0 = Instant::now();
            let r = load(&Raw::new(&instance), &path);
            (t0.elapsed(), r)
        })
    };
    std::thread::sleep(Duration::from_millis(50)); // the load request is in
    let t0 = Instant::now();
    let r = Raw::new(&d.instance).request(Request::new(CommandCode::Status));
    let status_took = t0.elapsed();
    let busy = load(&Raw::new(&d.instance), &path);
    let stop = Raw::new(&d.instance).request(Request::new(CommandCode::Stop));
    let (load_took, loaded) = loading.join().unwrap();
    println!("load took {load_took:?} ({}); a status meanwhile {status_took:?}", message(&loaded));
    assert_eq!(code(&r), Some(ReplyCode::Ok));
    assert!(status_took < load_took, "status {status_took:?} waited for the load ({load_took:?})");
    assert_eq!(code(&busy), Some(ReplyCode::Busy), "{}", message(&busy));
    assert!(message(&busy).contains("is in progress"), "{}", message(&busy));
    assert_eq!(code(&stop), Some(ReplyCode::Refused), "stop is answered (nothing runs): {}", message(&stop));
    assert!(matches!(code(&loaded), Some(ReplyCode::Ok | ReplyCode::Failed)), "{}", message(&loaded));
}

/// A Stop sent with the id of an earlier Start was answered "running" from the reply cache
/// and never executed. Now the cache is keyed by client and checked against the content.
#[test]
fn a_reused_request_id_with_another_request_is_refused_never_answered_from_the_cache() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("reuse", CONFIG, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.7,0.6"]);
    let client = reblend_client::Daemon::connect(&d.instance).unwrap();
    let start = Request { id: 77, ..Request::new(CommandCode::Start) };
    assert_eq!(code(&client.request_raw(start).unwrap()), Some(ReplyCode::Ok));
    let stop = Request { id: 77, ..Request::new(CommandCode::Stop) };
    let r = client.request_raw(stop).unwrap();
    assert_eq!(code(&r), Some(ReplyCode::BadRequest), "{}", message(&r));
    assert!(message(&r).contains("request id 77 was already used"), "{}", message(&r));
    assert_eq!(status(&d).state, ControllerState::Running as u32, "refused, so not executed: still running");
    // The same id from another client is another request: it runs.
    let other = reblend_client::Daemon::connect(&d.instance).unwrap();
    assert_eq!(code(&other.request_raw(stop).unwrap()), Some(ReplyCode::Ok));
    wait_for(&d, "the stop", Duration::from_secs(10), |s| s.state == ControllerState::Ready as u32);
}

/// Models that overflow, are too large for the loop, or go beyond the joints: refused at
/// load with the number that decided it; the CLI and the daemon exit with an error, never
/// a panic (a panic at start restart-loops under systemd).
#[test]
fn oversized_and_overflowing_models_are_refused_with_the_reason() {
    let dir = TempDir::new("bad-models");
    // basis = 7⁻¹ mod 2⁶⁴ and one weight: 7 × basis wraps to 1.
    let m = reach_standin::model().unwrap();
    let mut v: serde_json::Value = serde_json::to_value(&m).unwrap();
    for e in v["db"].as_array_mut().unwrap() {
        e["dmp"]["basis"] = serde_json::json!(7905747460161236407u64);
        e["dmp"]["weights"] = serde_json::json!([0.0]);
    }
    let wrap = dir.write("wrap.json", &v.to_string());
    let o =
        reblend(dir.path(), &["blend", "--model", wrap.to_str().unwrap(), "--q", "0.8,0.6"], Duration::from_secs(30));
    assert_eq!(o.status.code(), Some(1), "exit code (101 is a panic): {}", stderr(&o));
    assert!(stderr(&o).contains("basis"), "{}", stderr(&o));
    let o = std::process::Command::new(reblend_tests::bin("reblendd"))
        .args(["--instance", &crate::util::unique_instance("wrap"), "--model", wrap.to_str().unwrap()])
        .arg("--stats-dir")
        .arg(dir.join("stats"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "reblendd exit (101 is a panic): {}", stderr(&o));
    assert!(stderr(&o).contains("basis"), "{}", stderr(&o));

    let d = Daemon::start("bad-models", &format!("{CONFIG}[models]\nmax_entries = 20\n"), &[]);
    let raw = Raw::new(&d.instance);
    // Too many entries.
    let many = dir.join("many.json");
    Model::new(generated::database(21, 7, 10, 2, 1).unwrap(), None).save(&many).unwrap();
    let r = load(&raw, &many);
    assert!(message(&r).contains("21 entries; models.max_entries allows 20"), "{}", message(&r));
    // A goal far outside the joints (finite, so the model file itself is valid).
    let mut far = reach_standin::model().unwrap();
    let mut v = serde_json::to_value(&far).unwrap();
    v["db"][3]["dmp"]["goal"][2] = serde_json::json!(1e300);
    far = Model::from_json(&v.to_string(), std::path::Path::new("far.json")).unwrap();
    let far_path = dir.join("far.json");
    far.save(&far_path).unwrap();
    let r = load(&raw, &far_path);
    assert_eq!(code(&r), Some(ReplyCode::Failed));
    assert!(message(&r).contains("entry 3's goal puts joint 2 at 1e300 rad, outside the limits"), "{}", message(&r));
    // Every refusal left the daemon without a model, running.
    assert_eq!(status(&d).model_generation, 0);
}

/// A model whose demonstrations alone go past the joint limits loads (the limiter holds
/// the robot within them), but the client is told, with the joint and by how much: the
/// reply was "model swapped in" and only the daemon's log said more. A model within the
/// limits gets the plain reply.
#[test]
fn a_model_whose_demonstrations_break_the_joint_limits_loads_with_a_warning() {
    let dir = TempDir::new("fast-demos");
    let within = model_file(&dir);
    let mut v = serde_json::to_value(reach_standin::model().unwrap()).unwrap();
    for e in v["db"].as_array_mut().unwrap() {
        let tau = e["dmp"]["tau"].as_f64().unwrap();
        e["dmp"]["tau"] = serde_json::json!(tau / 20.0); // 20× the velocity, 400× the acceleration
    }
    let fast = dir.write("fast.json", &v.to_string());
    let d = Daemon::start("fast-demos", CONFIG, &[]);
    let raw = Raw::new(&d.instance);
    let r = load(&raw, &within);
    assert_eq!((code(&r), message(&r).as_str()), (Some(ReplyCode::Ok), "model swapped in"));
    let r = load(&raw, &fast);
    assert_eq!(code(&r), Some(ReplyCode::Ok), "{}", message(&r));
    let m = message(&r);
    println!("{m}");
    assert!(m.starts_with("model swapped in; warning: the demonstrations alone take joint "), "{m}");
    assert!(m.contains(" to up to 5.71× its velocity and 89.55× its acceleration limit"), "{m}");
    assert!(m.contains("× its velocity and") && m.contains("the limiter holds the robot within the limits"), "{m}");
    assert!(m.len() < reblend_ipc::TEXT, "the whole warning fits the reply: {m}");
    assert_eq!(status(&d).model_generation, 2);
    assert!(d.log().contains("warning: the demonstrations alone take joint"), "{}", d.log());
    // The CLI prints it.
    let out = d.ok(&["load", fast.to_str().unwrap()]);
    assert!(out.contains("warning: the demonstrations alone"), "{out}");
}

/// The tick budget: a model whose timed trial step exceeds its share of the period is
/// refused with the estimate.
#[test]
fn a_model_whose_step_would_not_fit_the_period_is_refused_with_the_estimate() {
    let dir = TempDir::new("budget");
    let path = dir.join("db.json");
    Model::new(generated::database(400, 7, 30, 2, 5).unwrap(), None).save(&path).unwrap();
    // 1 % of 1 ms = 10 µs; 400 entries take tens of µs per step.
    let d = Daemon::start("budget", &format!("{CONFIG}[models]\ntick_budget = 0.01\n"), &[]);
    let r = load(&Raw::new(&d.instance), &path);
    assert_eq!(code(&r), Some(ReplyCode::Failed), "{}", message(&r));
    assert!(
        message(&r).contains("takes about") && message(&r).contains("models.tick_budget = 0.01"),
        "{}",
        message(&r)
    );
    println!("{}", message(&r));
}

/// A daemon that stopped taking requests (here: a server that never receives) made
/// `reblend` hang inside iceoryx2's blocking send. Now every call has its deadline and says
/// "not answering", distinct from "not running".
#[test]
fn a_daemon_that_takes_no_requests_is_reported_not_answering_within_the_deadline() {
    let instance = crate::util::unique_instance("hung");
    let names = ServiceNames::new(&instance);
    let node = ipc::node(&format!("test-hung-{}", std::process::id())).unwrap();
    let service = ipc::command_service(&node, &names, Open::OrCreate).unwrap();
    let _server = service.server_builder().create().unwrap(); // never receives
    let dir = TempDir::new("hung");
    for k in 0..2 {
        let t0 = Instant::now();
        let o = reblend(dir.path(), &["status", "--instance", &instance], Duration::from_secs(30));
        assert!(!o.status.success());
        assert!(stderr(&o).contains("is not answering"), "call {k}: {}", stderr(&o));
        // The service's only server is this test's node, not a reblendd's.
        assert!(stderr(&o).contains("no reblendd process holds the instance"), "call {k}: {}", stderr(&o));
        println!("call {k}: 'not answering' after {:?}", t0.elapsed());
    }
    let o =
        reblend(dir.path(), &["status", "--instance", &crate::util::unique_instance("none")], Duration::from_secs(30));
    assert!(stderr(&o).contains("is running"), "{}", stderr(&o));
}

/// A daemon that is stopped (SIGSTOP) is "not answering" though its process still runs.
/// A client stopped while it waited, as a host that pauses the whole machine stops both,
/// counts only the time it was awake: let go again with the daemon, it gets its answer.
/// Before, it woke past its 3 s deadline and failed without looking for the reply (CI
/// once failed `reproduce reaching` so).
#[test]
fn a_stopped_daemon_is_not_answering_but_a_machine_paused_for_seconds_is_answered() {
    let d = Daemon::start("paused", CONFIG, &[]);
    let signal = |pid: u32, sig: i32| {
        // SAFETY: kill(2) on a child of this test that has not been reaped.
        assert_eq!(unsafe { libc::kill(pid as i32, sig) }, 0);
    };
    signal(d.pid(), libc::SIGSTOP);
    let o = d.cli(&["status"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("is not answering"), "{}", stderr(&o));
    assert!(stderr(&o).contains("though its process still runs"), "{}", stderr(&o));

    let client = std::process::Command::new(reblend_tests::bin("reblend"))
        .args(["status", "--instance", &d.instance])
        .current_dir(d.dir.path())
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn reblend status");
    let mut client = crate::util::ChildGuard(client);
    // 1 s into its 3 s wait, the client stops too; both stay stopped for 4 s.
    std::thread::sleep(Duration::from_secs(1));
    signal(client.0.id(), libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(4));
    signal(d.pid(), libc::SIGCONT);
    signal(client.0.id(), libc::SIGCONT);
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(st) = client.0.try_wait().unwrap() {
            break st;
        }
        assert!(Instant::now() < deadline, "reblend status still running 30 s after it was let go");
        std::thread::sleep(Duration::from_millis(20));
    };
    let read = |r: Option<&mut dyn std::io::Read>| {
        let mut s = String::new();
        r.map(|r| r.read_to_string(&mut s));
        s
    };
    let out = read(client.0.stdout.as_mut().map(|r| r as &mut dyn std::io::Read));
    let err = read(client.0.stderr.as_mut().map(|r| r as &mut dyn std::io::Read));
    assert!(status.success(), "{err}");
    assert!(out.starts_with("state "), "{out}");
}

/// A missing model file printed its OS error twice.
#[test]
fn a_missing_model_file_is_reported_once() {
    let dir = TempDir::new("missing");
    let o = reblend(dir.path(), &["load", "nope.json", "--instance", "whatever"], Duration::from_secs(30));
    assert!(!o.status.success());
    assert_eq!(stderr(&o).matches("No such file").count(), 1, "{}", stderr(&o));
    let o = std::process::Command::new(reblend_tests::bin("reblendd"))
        .args(["--instance", &crate::util::unique_instance("missing"), "--model", "nope.json"])
        .arg("--stats-dir")
        .arg(dir.join("stats"))
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(stderr(&o).matches("No such file").count(), 1, "{}", stderr(&o));
}

/// `reblend demo --instance X` where a reblendd already serves X refuses before it starts
/// anything: it used to go on with the other daemon (its own failed to start), stream
/// targets to it, start its movements and, at its end, shut it down.
#[test]
fn the_demo_refuses_an_instance_another_daemon_serves_and_leaves_it_running() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let mut d = Daemon::start("taken", CONFIG, &["--model", model.to_str().unwrap()]);
    let run = d.dir.join("demo");
    let o = reblend(
        d.dir.path(),
        &["demo", "--instance", &d.instance, "--lockstep", "--dir", run.to_str().unwrap()],
        Duration::from_secs(60),
    );
    let err = stderr(&o);
    assert!(!o.status.success(), "the demo ran on another daemon's instance");
    assert!(err.contains("already serves instance") && err.contains("--instance"), "{err}");
    assert!(!run.join("reblendd.log").exists(), "the demo started a daemon of its own");
    let t = status(&d);
    assert_eq!(t.state, ControllerState::Ready as u32, "the other daemon was touched: {}", d.log());
    assert!(d.signal_and_wait("-INT", Duration::from_secs(10)).success());
}

/// The processes of the instance `instance` still running (by their `--instance` argument).
pub(crate) fn processes_of(instance: &str) -> Vec<(i32, String)> {
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|n| n.parse::<i32>().ok()) else { continue };
        if let Ok(cmd) = std::fs::read(e.path().join("cmdline")) {
            let args: Vec<String> = cmd.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
            if args.windows(2).any(|w| w[0] == "--instance" && w[1] == instance) && !args[0].ends_with("reblend") {
                found.push((pid, args.join(" ")));
            }
        }
    }
    found
}

/// A demo killed by SIGTERM (a signal it does not handle) takes its reblendd and lwr-sim
/// with it: they used to run on, lwr-sim in lockstep at 50 % of a CPU each.
#[test]
fn a_demo_killed_by_sigterm_leaves_no_daemon_or_simulator_running() {
    let dir = TempDir::new("demo-term");
    let instance = crate::util::unique_instance("demo-term");
    let mut demo = crate::util::ChildGuard(
        std::process::Command::new(reblend_tests::bin("reblend"))
            .args(["demo", "--instance", &instance, "--lockstep", "--dir", dir.join("run").to_str().unwrap()])
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let t0 = Instant::now();
    while processes_of(&instance).len() < 2 {
        assert!(t0.elapsed() < Duration::from_secs(30), "the demo never started its processes");
        std::thread::sleep(Duration::from_millis(50));
    }
    // SAFETY: kill(2) on our own child, not yet reaped.
    unsafe { libc::kill(demo.0.id() as i32, libc::SIGTERM) };
    let t0 = Instant::now();
    while demo.0.try_wait().unwrap().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(10), "the demo ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    }
    let t0 = Instant::now();
    loop {
        let left = processes_of(&instance);
        if left.is_empty() {
            break;
        }
        if t0.elapsed() > Duration::from_secs(15) {
            for (pid, _) in &left {
                // SAFETY: kill(2); the test's own orphans, found by their unique instance.
                unsafe { libc::kill(*pid, libc::SIGKILL) };
            }
            panic!("left running after the demo ended: {left:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
