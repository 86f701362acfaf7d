//! reblendd + lwr-sim over FRI 1.x UDP datagrams on loopback, end to end. Timing quality
//! is relaxed in the simulator (`min_quality = "unacceptable"`: CMD never drops for
//! quality): on a 2-core machine the test's own process spawns stall the loop for tens of
//! milliseconds. These tests check the protocol and the behaviour; answer rates are
//! measured in BENCHMARKS.md, not asserted.

mod util;

use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use reblend::ipc::State;
use reblend::learn::init::{InitMethod, initial_metric};
use reblend::tasks::reach_standin;
use util::{Daemon, TempDir};

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

struct Sim(Option<Child>);
impl Drop for Sim {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Sim {
    fn start(dir: &TempDir, port: u16, seconds: f64, misses_to_mon: u32) -> Self {
        let cfg = dir.write(
            "lwr-sim.toml",
            &format!("[fri]\nremote = \"127.0.0.1:{port}\"\nmin_quality = \"unacceptable\"\nmisses_to_mon = {misses_to_mon}\ncycles_to_cmd = 50\n[realtime]\nfifo_priority = 70\n"),
        );
        let out = std::fs::File::create(dir.join("sim.out")).unwrap();
        let err = std::fs::File::create(dir.join("sim.log")).unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_lwr-sim"))
            .args(["--config", cfg.to_str().unwrap(), "--seconds", &seconds.to_string()])
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap();
        Sim(Some(child))
    }

    /// Waits for the simulator to finish (deadline) and returns its summary line.
    fn finish(&mut self, dir: &TempDir, deadline: Duration) -> String {
        let mut c = self.0.take().unwrap();
        let t0 = Instant::now();
        loop {
            if let Ok(Some(st)) = c.try_wait() {
                assert!(
                    st.success(),
                    "lwr-sim failed: {}",
                    std::fs::read_to_string(dir.join("sim.log")).unwrap_or_default()
                );
                break;
            }
            if t0.elapsed() > deadline {
                let _ = c.kill();
                let _ = c.wait();
                panic!("lwr-sim did not finish");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        std::fs::read_to_string(dir.join("sim.out")).unwrap()
    }
}

fn field<'a>(summary: &'a str, key: &str) -> &'a str {
    let mut it = summary.split_whitespace();
    while let Some(k) = it.next() {
        if k == key {
            return it.next().unwrap();
        }
    }
    panic!("{key} not in {summary}");
}

fn model(dir: &TempDir) -> String {
    let mut m = reach_standin::model().unwrap();
    m.metric = initial_metric(&m.db, InitMethod::Mds, 1001).unwrap();
    m.alpha_m = 400.0;
    let p = dir.join("model.json");
    m.save(&p).unwrap();
    p.to_str().unwrap().to_string()
}

fn fri_config(port: u16) -> String {
    format!(
        "[loop]\npacing = \"robot\"\n[robot]\nlink = \"fri-udp\"\nfri_address = \"127.0.0.1:{port}\"\ntimeout = \"50ms\"\n[telemetry]\nrate_hz = 100\n[realtime]\nfifo_priority = 71\n"
    )
}

fn status(d: &Daemon) -> reblend::ipc::Telemetry {
    let o = d.cli(&["status"]);
    assert!(o.status.success(), "{}", util::stderr(&o));
    // Parse the few fields we need from the CLI's text.
    let text = util::stdout(&o);
    let mut t = reblend::ipc::Telemetry::empty();
    let state = text.split_whitespace().nth(1).unwrap();
    t.state = match state {
        "idle" => State::Idle,
        "ready" => State::Ready,
        "running" => State::Running,
        "done" => State::Done,
        "fault" => State::Fault,
        _ => State::Stopping,
    } as u32;
    let alloc = text.split("RT allocations after warm-up: ").nth(1).unwrap().split_whitespace().next().unwrap();
    t.rt_allocations = alloc.parse().unwrap();
    t
}

#[test]
fn reblendd_drives_lwr_sim_over_fri_udp_to_the_end_of_the_movement() {
    let models = TempDir::new("fri-models");
    let port = free_port();
    let d = Daemon::start("fri", &fri_config(port), &["--model", &model(&models)]);
    let mut sim = Sim::start(&d.dir, port, 12.0, 1000);
    d.ok(&["state", "0.85,0.62"]);
    // Command mode is granted after 50 PERFECT (here: BAD-or-better) cycles.
    let t0 = Instant::now();
    loop {
        let o = d.cli(&["start"]);
        if o.status.success() {
            break;
        }
        assert!(util::stderr(&o).contains("command mode"), "{}", util::stderr(&o));
        assert!(t0.elapsed() < Duration::from_secs(10), "the robot never granted command mode");
        std::thread::sleep(Duration::from_millis(100));
    }
    let t0 = Instant::now();
    loop {
        let s = status(&d);
        if s.state == State::Fault as u32 {
            let sim_log = std::fs::read_to_string(d.dir.join("sim.log")).unwrap_or_default();
            panic!("fault during the movement:\n{}\n--- sim:\n{sim_log}\n--- daemon:\n{}", d.ok(&["status"]), d.log());
        }
        if s.state == State::Done as u32 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "never finished");
        std::thread::sleep(Duration::from_millis(100));
    }
    // Measured joints track the setpoint: read both from the daemon's status.
    std::thread::sleep(Duration::from_millis(500)); // let the arm settle on the final pose
    let text = d.ok(&["status"]);
    assert_eq!(status(&d).rt_allocations, 0);
    d.ok(&["shutdown"]);
    let summary = sim.finish(&d.dir, Duration::from_secs(20));
    println!("lwr-sim: {summary}\nreblendd: {text}");
    assert_eq!(field(&summary, "rejected"), "0", "the simulator rejected reblendd's datagrams");
    assert_eq!(field(&summary, "reason"), "Requested", "reblendd's shutdown asks for monitor mode (friStop)");
    // Tracking: the arm settled on the final setpoint (1 mrad: the position loop's
    // steady state; documented in ARCHITECTURE.md).
    let setpoint: Vec<f64> = text
        .split("setpoint [rad] = [")
        .nth(1)
        .unwrap()
        .split(']')
        .next()
        .unwrap()
        .split(", ")
        .map(|v| v.parse().unwrap())
        .collect();
    let joints: Vec<f64> = field(&summary, "joints").split(',').map(|v| v.parse().unwrap()).collect();
    for (j, (s, q)) in setpoint.iter().zip(&joints).enumerate() {
        assert!((s - q).abs() < 1e-3, "joint {j}: measured {q} vs setpoint {s}");
    }
}

#[test]
fn killing_reblendd_drops_the_robot_to_monitor_mode_and_it_holds() {
    let models = TempDir::new("fri-models");
    let port = free_port();
    let mut d = Daemon::start("fri-kill", &fri_config(port), &["--model", &model(&models)]);
    let mut sim = Sim::start(&d.dir, port, 6.0, 3);
    d.ok(&["state", "1.0,0.7"]);
    let t0 = Instant::now();
    while !d.cli(&["start"]).status.success() {
        assert!(t0.elapsed() < Duration::from_secs(10), "the robot never granted command mode");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(1500)); // mid-movement
    let st = d.signal_and_wait("-KILL", Duration::from_secs(10));
    assert!(!st.success());
    let summary = sim.finish(&d.dir, Duration::from_secs(20));
    println!("lwr-sim: {summary}");
    assert_eq!(field(&summary, "state"), "Mon");
    assert_eq!(field(&summary, "reason"), "Misses", "a run of missing answers dropped CMD to MON");
    // It holds: after the drop the arm only decelerates (≤ v²/(2a) ≈ a few mrad here).
    let moved: f64 = field(&summary, "moved_after_mon_rad").parse().unwrap();
    assert!(moved < 0.01, "the arm moved {moved} rad after dropping to MON");
    let log = std::fs::read_to_string(d.dir.join("sim.log")).unwrap();
    assert!(log.contains("Cmd → Mon (quality") && log.contains("reason Misses"), "{log}");
}
