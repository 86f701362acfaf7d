//! reblendd + lwr-sim over both FRI links (UDP datagrams on loopback, and the same frames
//! over iceoryx2 shared memory), end to end. Timing quality
//! is relaxed in the simulator (`min_quality = "unacceptable"`: CMD never drops for
//! quality): on a 2-core machine the test's own process spawns stall the loop for tens of
//! milliseconds. These tests check the protocol and the behaviour; answer rates are
//! measured in BENCHMARKS.md, not asserted.

use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod handshake;
mod physics;

use crate::util::{Daemon, TempDir, status, wait_for};
use reblend_ipc::ControllerState;
use reblend_maths::db::TrajectoryDb;
use reblend_maths::learn::init::{InitMethod, initial_metric};
use reblend_maths::model::Model;

/// One robot at a time: six simulators and daemons at SCHED_FIFO on two cores would test
/// the machine's scheduler, not the protocol. Each test holds this for its whole run.
pub(crate) fn one_robot_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// Which link a test runs over.
#[derive(Clone, Copy)]
pub(crate) enum Link {
    /// reblendd's port, lwr-sim's port.
    Udp(u16, u16),
    /// iceoryx2 blackboard entries.
    Board,
}

impl Link {
    pub(crate) fn udp() -> Self {
        // Both bound at once, so the two are different.
        let (a, b) = (UdpSocket::bind("127.0.0.1:0").unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
        Link::Udp(a.local_addr().unwrap().port(), b.local_addr().unwrap().port())
    }
    /// The daemon's `[robot]` lines.
    fn daemon(self) -> String {
        match self {
            Link::Udp(port, krc) => {
                // High test ports: a root reblendd (CI) needs the explicit override.
                format!(
                    "link = \"fri-udp\"\nfri_address = \"127.0.0.1:{port}\"\nkrc_address = \"127.0.0.1:{krc}\"\nallow_unprivileged_port = true\n"
                )
            }
            Link::Board => "link = \"iceoryx2-board\"\n".into(),
        }
    }
    /// The simulator's `[fri]` lines.
    fn sim(self) -> String {
        match self {
            Link::Udp(port, krc) => {
                format!("link = \"fri-udp\"\nremote = \"127.0.0.1:{port}\"\nbind = \"127.0.0.1:{krc}\"\n")
            }
            Link::Board => "link = \"iceoryx2-board\"\n".into(),
        }
    }
}

pub(crate) struct Sim(Option<Child>);
impl Drop for Sim {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Sim {
    fn start(d: &Daemon, link: Link, seconds: f64, misses_to_mon: u32) -> Self {
        // Protocol tests: command mode from BAD quality on (a loaded CI machine rarely gives
        // 50 PERFECT cycles in a row over the two-wake-up iceoryx2 link), never left for quality.
        let tolerant =
            format!("min_quality = \"unacceptable\"\nstart_quality = \"bad\"\nmisses_to_mon = {misses_to_mon}\n");
        Self::start_with(d, link, seconds, &tolerant, "")
    }

    /// `fri` and `rest`: extra lines of the `[fri]` section and further sections.
    pub(crate) fn start_with(d: &Daemon, link: Link, seconds: f64, fri: &str, rest: &str) -> Self {
        Self::start_args(d, link, seconds, fri, rest, &[])
    }

    /// As [`start_with`](Self::start_with), with more command-line arguments.
    fn start_args(d: &Daemon, link: Link, seconds: f64, fri: &str, rest: &str, args: &[&str]) -> Self {
        let dir = &d.dir;
        let cfg = dir.write(
            "lwr-sim.toml",
            &format!("[fri]\n{}cycles_to_cmd = 50\n{fri}[realtime]\nfifo_priority = 70\n{rest}", link.sim()),
        );
        let out = std::fs::File::create(dir.join("sim.out")).unwrap();
        let err = std::fs::File::create(dir.join("sim.log")).unwrap();
        let child = Command::new(reblend_tests::bin("lwr-sim"))
            .args(["--config", cfg.to_str().unwrap(), "--seconds", &seconds.to_string()])
            .args(["--instance", &d.instance])
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap();
        Sim(Some(child))
    }

    fn pid(&self) -> String {
        self.0.as_ref().unwrap().id().to_string()
    }

    /// Sends `sig` (e.g. "-USR1") to the simulator.
    fn signal(&self, sig: &str) {
        assert!(Command::new("kill").args([sig, &self.pid()]).status().unwrap().success());
    }

    /// Asks the simulator to stop (SIGTERM) and returns its summary line.
    pub(crate) fn stop(&mut self, dir: &TempDir) -> String {
        self.signal("-TERM");
        self.finish(dir, Duration::from_secs(20))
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

pub(crate) fn field<'a>(summary: &'a str, key: &str) -> &'a str {
    let mut it = summary.split_whitespace();
    while let Some(k) = it.next() {
        if k == key {
            return it.next().unwrap();
        }
    }
    panic!("{key} not in {summary}");
}

/// The reaching model: the IK demonstrations under `config/reach/`, fitted as
/// `reblend fit --demos config/reach/manifest.toml --basis 30` does.
pub(crate) fn model(dir: &TempDir) -> String {
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/reach/manifest.toml");
    let mut m = Model::new(TrajectoryDb::from_manifest(&manifest, 30).unwrap(), Some("reach".into()));
    m.metric = initial_metric(&m.db, InitMethod::Mds, 1001).unwrap();
    m.alpha_m = 400.0;
    let p = dir.join("model.json");
    m.save(&p).unwrap();
    p.to_str().unwrap().to_string()
}

/// reblendd on the robot in lockstep: `robot.timeout` 50 ms.
pub(crate) fn fri_config(link: Link) -> String {
    daemon_on_robot(link, "50ms", false)
}

/// reblendd on the robot for the real-time protocol tests. `keep_awake`: on this project's
/// VMs an idle vCPU halts and waking it costs hundreds of µs, which the iceoryx2 link's four
/// wake-ups per cycle do not fit into 1 ms (measured: an answer rate of 0.6 on an idle
/// machine, 1.0 with the spinners; BENCHMARKS.md). `robot.timeout` 500 ms: the host stalls a
/// guest for up to ~100 ms at times, which is not what these tests are about.
pub(crate) fn fri_config_rt(link: Link) -> String {
    daemon_on_robot(link, "500ms", true)
}

fn daemon_on_robot(link: Link, timeout: &str, keep_awake: bool) -> String {
    format!(
        "[loop]\npacing = \"robot\"\n[robot]\n{}timeout = \"{timeout}\"\n[telemetry]\nrate_hz = 100\n[realtime]\nfifo_priority = 71\nkeep_awake = {keep_awake}\n",
        link.daemon()
    )
}

#[test]
fn reblendd_drives_lwr_sim_over_fri_udp_to_the_end_of_the_movement() {
    let _one = one_robot_at_a_time();
    drives_to_the_end(Link::udp());
}

/// In lockstep: the link's protocol to the end of a movement, whatever the machine's load
/// (its real-time figures are `reblend bench`'s, BENCHMARKS.md).
#[test]
fn reblendd_drives_lwr_sim_over_the_iceoryx2_blackboard_to_the_end_of_the_movement() {
    let _one = one_robot_at_a_time();
    drives_to_the_end_paced(Link::Board, true);
}

fn drives_to_the_end(link: Link) {
    drives_to_the_end_paced(link, false);
}

fn drives_to_the_end_paced(link: Link, lockstep: bool) {
    let models = TempDir::new("fri-models");
    let config = if lockstep { fri_config(link) } else { fri_config_rt(link) };
    let d = Daemon::start("fri", &config, &["--model", &model(&models)]);
    // The demonstrations last 8–16 s (the paper's 10–14 s, varied like a teacher's); this one about 12 s, plus settling.
    let mut sim = if lockstep {
        Sim::start_with(
            &d,
            link,
            1e9,
            "min_quality = \"unacceptable\"\npacing = \"lockstep\"\nlockstep_timeout = \"1s\"\n",
            "",
        )
    } else {
        Sim::start(&d, link, 50.0, 1000)
    };
    d.ok(&["state", "0.85,0.62"]);
    // Command mode is granted after 50 PERFECT (here: BAD-or-better) cycles.
    until_commanding(&d, "start", Duration::from_secs(10), || "the robot never granted command mode".into());
    let t0 = Instant::now();
    loop {
        let s = status(&d);
        if s.state == ControllerState::Fault as u32 {
            let sim_log = std::fs::read_to_string(d.dir.join("sim.log")).unwrap_or_default();
            panic!("fault during the movement:\n{}\n--- sim:\n{sim_log}\n--- daemon:\n{}", d.ok(&["status"]), d.log());
        }
        if s.state == ControllerState::Done as u32 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(40), "never finished");
        std::thread::sleep(Duration::from_millis(100));
    }
    // Measured joints track the setpoint: read both from the daemon's status.
    std::thread::sleep(Duration::from_millis(500)); // let the arm settle on the final pose
    let last = status(&d);
    assert_eq!(last.rt_allocations, 0);
    d.ok(&["shutdown"]);
    // reblendd's exit asks for monitor mode; then the simulator is stopped (it would run on).
    std::thread::sleep(Duration::from_secs(1));
    let summary = sim.stop(&d.dir);
    println!("lwr-sim: {summary}\nreblendd setpoint [rad]: {:?}", &last.setpoint[..7]);
    assert_eq!(field(&summary, "rejected"), "0", "the simulator rejected reblendd's datagrams");
    // No jump: every command steps within the velocity limit (≤ 3.2 rad/s · 1 ms).
    let step: f64 = field(&summary, "max_cmd_step_rad").parse().unwrap();
    assert!(step > 0.0 && step < 3.2e-3, "largest command step {step} rad");
    assert_eq!(field(&summary, "reason"), "Requested", "reblendd's shutdown asks for monitor mode (friStop)");
    // Tracking: the arm settled on the final setpoint (1 mrad: the position loop's
    // steady state; documented in ARCHITECTURE.md).
    let joints: Vec<f64> = field(&summary, "joints").split(',').map(|v| v.parse().unwrap()).collect();
    for (j, (s, q)) in last.setpoint.iter().zip(&joints).enumerate() {
        assert!((s - q).abs() < 1e-3, "joint {j}: measured {q} vs setpoint {s}");
    }
}

#[test]
fn killing_reblendd_drops_the_robot_to_monitor_mode_and_it_holds() {
    let _one = one_robot_at_a_time();
    let models = TempDir::new("fri-models");
    let link = Link::udp();
    let mut d = Daemon::start("fri-kill", &fri_config_rt(link), &["--model", &model(&models)]);
    let mut sim = Sim::start(&d, link, 6.0, 3);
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

/// Waits (deadline 10 s) until `what` appears in the simulator's log after byte `from`.
pub(crate) fn wait_sim_log(d: &Daemon, from: usize, what: &str) -> usize {
    let t0 = Instant::now();
    loop {
        let log = std::fs::read_to_string(d.dir.join("sim.log")).unwrap_or_default();
        if let Some(i) = log.get(from..).and_then(|l| l.find(what)) {
            return from + i + what.len();
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "lwr-sim never logged {what:?}:\n{log}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub(crate) fn wait_state(d: &Daemon, want: ControllerState, within: Duration) {
    wait_for(d, &format!("{want:?}"), within, |s| s.state == want as u32);
}

/// Sends `verb` until the daemon accepts it; every refusal must say the robot is not in
/// command mode yet. Fails after `within` with `why()`.
pub(crate) fn until_commanding(d: &Daemon, verb: &str, within: Duration, why: impl Fn() -> String) {
    let t0 = Instant::now();
    loop {
        let o = d.cli(&[verb]);
        if o.status.success() {
            return;
        }
        assert!(crate::util::stderr(&o).contains("command mode"), "{}", crate::util::stderr(&o));
        assert!(t0.elapsed() < within, "{}", why());
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `reset` and `start` until the robot grants command mode (deadline 15 s).
pub(crate) fn reset_and_start(d: &Daemon) {
    let t0 = Instant::now();
    loop {
        let _ = d.cli(&["reset"]);
        if d.cli(&["start"]).status.success() {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "start never succeeded:\n{}\n--- sim:\n{}",
            d.log(),
            std::fs::read_to_string(d.dir.join("sim.log")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn injected_drops_and_latency_on_the_blackboard_drop_cmd_to_mon_and_reset_start_resume() {
    let _one = one_robot_at_a_time();
    injected_faults(Link::Board);
}

fn injected_faults(link: Link) {
    let models = TempDir::new("fri-models");
    let mut d = Daemon::start("fri-faults", &fri_config_rt(link), &["--model", &model(&models)]);
    // Strict enough to react to the injected faults (CMD continues down to BAD), lenient
    // enough for a loaded CI machine; a run of 250 misses never happens at 60 % drops, so
    // the drop to MON is the quality's doing.
    let mut sim = Sim::start_with(
        &d,
        link,
        60.0,
        "min_quality = \"bad\"\nstart_quality = \"ok\"\nmisses_to_mon = 250\n",
        "[faults]\nwhen = \"sigusr1\"\ndrop_rate = 0.6\nextra_latency = \"600us\"\n",
    );
    d.ok(&["state", "0.85,0.62"]);
    reset_and_start(&d);
    std::thread::sleep(Duration::from_millis(300));
    let log = std::fs::read_to_string(d.dir.join("sim.log")).unwrap();
    sim.signal("-USR1");
    let on = wait_sim_log(&d, log.len(), "injected faults on");
    // The quality steps down (to UNACCEPTABLE: the answer rate falls to about 0.4; a
    // loaded machine alone flaps between OK and BAD at most), the robot drops to MON for
    // quality, reblendd enters Fault.
    let bad = wait_sim_log(&d, on, "→ Unacceptable");
    wait_sim_log(&d, bad, "Cmd → Mon");
    wait_sim_log(&d, bad, "reason Quality");
    wait_state(&d, ControllerState::Fault, Duration::from_secs(10));
    // The robot dropped to monitor mode under a running movement: that is the cause given.
    let text = d.ok(&["status"]);
    assert!(text.contains("last fault: the robot left command mode while moving"), "{text}");
    sim.signal("-USR1");
    let off = wait_sim_log(&d, on, "injected faults off");
    // The link is good again: reset + start resume from the measured pose.
    reset_and_start(&d);
    wait_sim_log(&d, off, "Mon → Cmd");
    // The movement runs again (a loaded CI machine may fault it later: not asserted here).
    let p0 = status(&d).phase;
    std::thread::sleep(Duration::from_millis(1000));
    let p1 = status(&d).phase;
    assert!(p1 > p0, "the movement did not resume: phase {p0} → {p1}\n{}", d.log());
    d.ok(&["shutdown"]);
    // The daemon brakes, asks for MON (friStop) and exits; then the simulator stops.
    assert!(d.signal_and_wait("-0", Duration::from_secs(15)).success());
    let summary = sim.stop(&d.dir);
    println!("lwr-sim: {summary}");
    assert!(field(&summary, "dropped").parse::<u64>().unwrap() > 10, "{summary}");
    // No jump at the fault, the reset or the restart: every command within the velocity limit.
    let step: f64 = field(&summary, "max_cmd_step_rad").parse().unwrap();
    assert!(step < 3.2e-3, "largest command step {step} rad");
}

fn kill_reblendd_and_restart(link: Link) {
    let models = TempDir::new("fri-models");
    let model = model(&models);
    let mut d = Daemon::start("fri-iox-kill", &fri_config_rt(link), &["--model", &model]);
    // 250 misses: 250 ms without answers is a dead remote, not a VM host's stall (100 ms seen).
    let mut sim = Sim::start(&d, link, 60.0, 250);
    d.ok(&["state", "1.0,0.7"]);
    reset_and_start(&d);
    std::thread::sleep(Duration::from_millis(1000)); // mid-movement
    let st = d.signal_and_wait("-KILL", Duration::from_secs(10));
    assert!(!st.success());
    let at = wait_sim_log(&d, 0, "reason Misses");
    // Restarted on the same instance: the dead node's ports are cleaned, the robot's frames
    // reach the new daemon, and a new movement runs to its end.
    d.restart(&["--model", &model]);
    d.ok(&["state", "0.8,0.6"]);
    reset_and_start(&d);
    wait_sim_log(&d, at, "Mon → Cmd");
    wait_state(&d, ControllerState::Done, Duration::from_secs(20));
    d.ok(&["shutdown"]);
    // The daemon brakes, asks for MON (friStop) and exits; then the simulator stops.
    assert!(d.signal_and_wait("-0", Duration::from_secs(15)).success());
    let summary = sim.stop(&d.dir);
    println!("lwr-sim: {summary}");
    let step: f64 = field(&summary, "max_cmd_step_rad").parse().unwrap();
    assert!(step < 3.2e-3, "largest command step {step} rad");
    assert_eq!(field(&summary, "reason"), "Requested", "the second daemon's shutdown asks for MON");
    if let Link::Board = link {
        let log = std::fs::read_to_string(d.dir.join("sim.log")).unwrap_or_default();
        assert!(log.contains("2 remote(s) heard from"), "the robot never followed the second daemon:\n{log}");
    }
}

/// The blackboard link (#19) with the robot killed: reblendd sees it gone (no new frame
/// within robot.timeout), faults and stays up, holding; a robot restarted on the same
/// instance writes the board's next slot (the killed one's entry handle is never released
/// by iceoryx2 0.10), and reset + start resume — with 0 RT allocations throughout.
#[test]
fn killing_lwr_sim_on_the_blackboard_faults_reblendd_and_a_restarted_sim_resumes() {
    let _one = one_robot_at_a_time();
    kill_sim_and_restart(Link::Board);
}

/// The blackboard link with reblendd killed mid-movement: the robot drops to MON for the
/// missing answers, and a daemon restarted on the same instance writes the command
/// board's next slot, which the robot follows.
#[test]
fn killing_reblendd_on_the_blackboard_drops_to_mon_and_a_restart_on_the_same_instance_reconnects() {
    let _one = one_robot_at_a_time();
    kill_reblendd_and_restart(Link::Board);
}

fn kill_sim_and_restart(link: Link) {
    let models = TempDir::new("fri-models");
    let mut d = Daemon::start("fri-sim-kill", &fri_config_rt(link), &["--model", &model(&models)]);
    let mut sim = Sim::start(&d, link, 60.0, 250);
    d.ok(&["state", "0.9,0.65"]);
    reset_and_start(&d);
    std::thread::sleep(Duration::from_millis(800)); // mid-movement
    let mut child = sim.0.take().unwrap();
    child.kill().unwrap(); // SIGKILL
    let _ = child.wait();
    // No measurements: the link times out (robot.timeout 500 ms) and the daemon faults and
    // stays up, holding (nothing is sent without a measurement to answer).
    wait_state(&d, ControllerState::Fault, Duration::from_secs(10));
    let held = status(&d);
    // `reblend status` says why: the check that failed and the tick.
    let text = d.ok(&["status"]);
    let line =
        format!("last fault: robot link lost: no measurement within robot.timeout (tick {})", held.last_fault.tick);
    assert!(text.contains(&line), "{text}");
    assert!(held.last_fault.tick <= held.tick);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(status(&d).state, ControllerState::Fault as u32, "still in Fault without a robot");
    assert_eq!(held.rt_allocations, 0);
    // A new simulator on the same instance (its dead predecessor's ports are cleaned):
    // reset + start resume from the measured pose, without restarting the daemon.
    let mut sim = Sim::start(&d, link, 60.0, 250);
    reset_and_start(&d);
    let p0 = status(&d).phase;
    std::thread::sleep(Duration::from_millis(800));
    let resumed = status(&d);
    assert!(resumed.phase > p0, "the movement did not resume");
    assert_eq!(resumed.rt_allocations, 0, "RT allocations after the robot came back");
    d.ok(&["shutdown"]);
    // The daemon brakes, asks for MON (friStop) and exits; then the simulator stops.
    assert!(d.signal_and_wait("-0", Duration::from_secs(15)).success());
    if let Link::Board = link {
        // Two robots, the second on the board's next slot; what iceoryx2 allocated to
        // connect to each is reported apart from the RT count, never hidden in it.
        let log = d.log();
        let line = log.lines().find(|l| l.contains("blackboard robot link:")).unwrap_or_default();
        assert!(line.contains(": 2 robot(s) connected"), "{log}");
        println!("{line}");
    }
    let summary = sim.stop(&d.dir);
    println!("lwr-sim (restarted): {summary}");
    let step: f64 = field(&summary, "max_cmd_step_rad").parse().unwrap();
    assert!(step < 3.2e-3, "largest command step {step} rad");
    assert_eq!(field(&summary, "reason"), "Requested");
}

/// RELIABILITY.md, "untrusted network on FRI-UDP": while reblendd drives lwr-sim over UDP,
/// a stranger on the same host sends valid measurements (every joint at 1.0 rad) to
/// reblendd's port. None is heard or answered, and the movement goes on. Then the robot
/// dies and both the stranger and the robot's own port flood garbage: reblendd still faults
/// within its robot timeout and keeps answering.
#[test]
fn a_stranger_on_fri_udp_is_never_heard_and_a_flood_does_not_hide_a_lost_robot() {
    let _one = one_robot_at_a_time();
    let models = TempDir::new("fri-models");
    let link = Link::udp();
    let Link::Udp(remote_port, robot_port) = link else { unreachable!() };
    let remote: std::net::SocketAddr = format!("127.0.0.1:{remote_port}").parse().unwrap();
    let mut d = Daemon::start("fri-spoof", &fri_config_rt(link), &["--model", &model(&models)]);
    let mut sim = Sim::start(&d, link, 60.0, 250);
    d.ok(&["state", "0.9,0.65"]);
    reset_and_start(&d);
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    stranger.set_nonblocking(true).unwrap();
    let mut spoof = reblend_lwr::fri::Msr {
        state: reblend_lwr::fri::FriState::Cmd,
        msr_jnt_pos: [1.0; 7],
        cmd_jnt_pos: [1.0; 7],
        ..Default::default()
    };
    let mut bytes = [0u8; reblend_lwr::fri::MSR_SIZE];
    let (mut sent, mut answered) = (0u32, 0u32);
    let mut buf = [0u8; 2048];
    let mut copied = 0u32;
    for k in 0..1000u32 {
        spoof.header.send_seq = k as u16;
        spoof.encode(&mut bytes);
        stranger.send_to(&bytes, remote).unwrap();
        sent += 1;
        while stranger.recv_from(&mut buf).is_ok() {
            answered += 1;
        }
        if k % 100 == 0 {
            let s = status(&d);
            copied += u32::from(s.setpoint[..7].iter().all(|v| (v - 1.0).abs() < 1e-3));
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    std::thread::sleep(Duration::from_millis(50));
    while stranger.recv_from(&mut buf).is_ok() {
        answered += 1;
    }
    assert_eq!(answered, 0, "the stranger got {answered} answers");
    assert_eq!(copied, 0, "the setpoint copied the spoofed pose");
    println!("spoofed measurements: {sent} sent, {answered} answered, the setpoint never the spoofed pose");

    // The robot dies; garbage floods in from a stranger and from the robot's own port.
    let mut child = sim.0.take().unwrap();
    child.kill().unwrap();
    let _ = child.wait();
    let robot_port_again = UdpSocket::bind(format!("127.0.0.1:{robot_port}")).unwrap();
    let flooding = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let flood = {
        let flooding = flooding.clone();
        std::thread::spawn(move || {
            let mut n = 0u64;
            while flooding.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = stranger.send_to(&[0xAB; 16], remote);
                let _ = robot_port_again.send_to(&[0xCD; 16], remote);
                n += 2;
                std::thread::sleep(Duration::from_micros(300));
            }
            n
        })
    };
    let t0 = Instant::now();
    wait_state(&d, ControllerState::Fault, Duration::from_secs(10));
    let to_fault = t0.elapsed();
    // Robot-paced with the robot gone, the loop ticks at each robot.timeout (500 ms), and
    // answers status in between.
    let a = status(&d);
    std::thread::sleep(Duration::from_millis(1500));
    let b = status(&d);
    flooding.store(false, std::sync::atomic::Ordering::Relaxed);
    let n = flood.join().unwrap();
    assert!(b.tick > a.tick, "the loop stopped ticking under the flood");
    assert!(d.ok(&["status"]).contains("last fault: robot link lost"));
    println!(
        "robot killed under a garbage flood ({n} datagrams): Fault after {to_fault:?} (robot.timeout 500 ms; includes status polling)"
    );
    d.ok(&["shutdown"]);
    assert!(d.signal_and_wait("-0", Duration::from_secs(15)).success());
}

/// A robot of a build from before the futex event keeps the board link under iceoryx2's
/// default prefix and never meets this build's reblendd: the daemon's log says so, instead
/// of both ends only timing out. The older build's board is made here as it made it.
#[test]
fn reblendd_names_a_blackboard_peer_of_an_older_build() {
    use iceoryx2::prelude::*;
    let models = TempDir::new("older-build-models");
    let d = Daemon::start("older-build", &fri_config(Link::Board), &["--model", &model(&models)]);
    let node = reblend_ipc::node(&format!("{}-old-robot", d.instance)).unwrap();
    let names = reblend_ipc::ServiceNames::new(&d.instance);
    let name: ServiceName = names.robot_cmd_board.as_str().try_into().unwrap();
    let _board = node.service_builder(&name).blackboard_creator::<u64>().add::<u64>(0, 0).create().unwrap();
    let t0 = Instant::now();
    while !d.log().contains("default prefix (iox2_)") {
        assert!(t0.elapsed() < Duration::from_secs(10), "not named within 10 s:\n{}", d.log());
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(d.log().contains(&format!("instance '{}'", d.instance)), "{}", d.log());
    d.ok(&["shutdown"]);
}

/// Lockstep (#14): lwr-sim sends the next measurement as soon as the answer to the last is
/// in, so a robot-paced reblendd executes the movement faster than real time, unchanged —
/// one tick per measurement, no missed period (every tick steps exactly one sample time,
/// as in an ideal real-time run), Done at the same static blend.
#[test]
fn lockstep_runs_the_movement_faster_than_real_time_one_tick_per_sample() {
    let _one = one_robot_at_a_time();
    let models = TempDir::new("lockstep-models");
    let d = Daemon::start("lockstep", &fri_config(Link::Board), &["--model", &model(&models)]);
    // Strict quality (PERFECT to start, OK to stay): in lockstep only missing answers count.
    let mut sim = Sim::start_with(&d, Link::Board, 3600.0, "pacing = \"lockstep\"\nlockstep_timeout = \"1s\"\n", "");
    d.ok(&["state", "0.85,0.62"]);
    let t0 = Instant::now();
    while !d.cli(&["start"]).status.success() {
        assert!(t0.elapsed() < Duration::from_secs(10), "the robot never granted command mode");
        std::thread::sleep(Duration::from_millis(20));
    }
    let before = status(&d);
    let started = Instant::now();
    let done = wait_for(&d, "Done", Duration::from_secs(60), |s| {
        assert_ne!(s.state, ControllerState::Fault as u32, "fault in lockstep: {}", d.log());
        s.state == ControllerState::Done as u32
    });
    let wall = started.elapsed().as_secs_f64();
    let simulated = (done.tick - before.tick) as f64 * 1e-3;
    println!("lockstep: {simulated:.2} s of movement in {wall:.2} s of wall time: {:.1}× real time", simulated / wall);
    assert_eq!(done.missed_periods, 0, "a tick that stepped more than one sample time");
    assert_eq!(done.faults, 0);
    assert_eq!(done.limited_ticks, 0);
    d.ok(&["shutdown"]);
    let summary = sim.stop(&d.dir);
    println!("lwr-sim: {summary}");
    let (sim_s, answers): (f64, u64) =
        (field(&summary, "sim_s").parse().unwrap(), field(&summary, "answers").parse().unwrap());
    // Every cycle was answered but the few after reblendd's shutdown (each waits 1 s).
    let cycles: u64 = field(&summary, "cycles").parse().unwrap();
    assert!(cycles - answers <= 3, "{cycles} cycles, {answers} answers");
    assert!(sim_s >= simulated, "simulated {sim_s} s, the movement took {simulated} s");
}

/// `reblend demo` (reblendd driving lwr-sim, the target moving and then still) settles where
/// the static blend at its final q puts the flange, and says so with the three numbers. In
/// lockstep: a loaded CI machine cannot hold FRI's timing long enough for command mode (the
/// real-time demo's figures are in the README), and lockstep executes the same movement.
#[test]
fn the_demo_ends_at_the_static_blend_of_its_final_q_and_prints_the_three_errors() {
    let _one = one_robot_at_a_time();
    let dir = TempDir::new("demo");
    let instance = crate::util::unique_instance("demo");
    let d = dir.join("run");
    let o = crate::util::reblend(
        dir.path(),
        &[
            "demo",
            "--instance",
            &instance,
            "--dir",
            d.to_str().unwrap(),
            "--move-seconds",
            "3",
            "--seconds",
            "40",
            "--lockstep",
        ],
        Duration::from_secs(90),
    );
    let out = crate::util::stdout(&o);
    assert!(o.status.success(), "the demo failed:\n{out}\n{}", crate::util::stderr(&o));
    let mm = |label: &str| -> f64 {
        let line = out
            .lines()
            .find(|l| l.trim_start().starts_with(label))
            .unwrap_or_else(|| panic!("no {label:?} in:\n{out}"));
        line.split_whitespace().rev().nth(1).and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("{line}"))
    };
    let (measured, blend, nearest) = (mm("measured"), mm("the static blend"), mm("nearest neighbour"));
    println!("final error: measured {measured} mm, static blend {blend} mm, nearest neighbour {nearest} mm");
    assert!((measured - blend).abs() <= 1.0, "the executed pose is not the static blend's:\n{out}");
}

/// `reblend demo --task pour` (in lockstep, like the reaching demo's test): the moving-cup
/// pour poured what it was asked, spilled nothing worth counting, needed no limiter.
#[test]
fn the_pouring_demo_pours_0_3_kg_into_the_moving_cup() {
    let _one = one_robot_at_a_time();
    let dir = TempDir::new("demo-pour");
    let instance = crate::util::unique_instance("demo-pour");
    let d = dir.join("run");
    let o = crate::util::reblend(
        dir.path(),
        &[
            "demo",
            "--task",
            "pour",
            "--instance",
            &instance,
            "--dir",
            d.to_str().unwrap(),
            "--move-seconds",
            "4",
            "--lockstep",
        ],
        Duration::from_secs(120),
    );
    let out = crate::util::stdout(&o);
    assert!(o.status.success(), "the pouring demo failed:\n{out}\n{}", crate::util::stderr(&o));
    let line =
        out.lines().find(|l| l.trim_start().starts_with("poured")).unwrap_or_else(|| panic!("no result in:\n{out}"));
    let num = |after: &str| -> f64 {
        let rest = &line[line.find(after).unwrap_or_else(|| panic!("{after:?} in {line}")) + after.len()..];
        rest.split_whitespace().next().and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("{line}"))
    };
    let (poured, spilled) = (num("poured"), num("spilled"));
    assert!((poured - 0.3).abs() <= 0.010, "{line}");
    assert!(spilled <= 0.003, "{line}");
    assert!(line.ends_with("; 0 limited ticks"), "{line}");
    assert!(out.contains("0 RT allocations after warm-up"), "{out}");
}

/// A command the robot did not get in time does not end the movement: the KRL variable that
/// flags it keeps the last command's value, as on a KRC. A real-time run misses some (the
/// demo's on this project's VMs: 3 to 16 a run); before, lwr-sim took the first miss for the
/// movement's end, the pouring world's clock stopped there for good, and the demo poured
/// nothing. Here 2 % of reblendd's answers are dropped from the first cycle on.
#[test]
fn a_real_time_pour_that_misses_commands_runs_its_world_to_the_movements_end() {
    use reblend_sim::tasks::pour::Scene;
    let _one = one_robot_at_a_time();
    // The demo's pour: its learned model and its scene (0.3 kg, cup B from 0.9 m at 4.5 s,
    // 0.05 m/s: at 1.3 m by 12.5 s, as the corn flows).
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/results/pouring/model.json");
    let model = Model::load(&path).unwrap();
    let d = Daemon::start("pour-drops", &fri_config_rt(Link::Board), &["--model", path.to_str().unwrap()]);
    let tolerant = "min_quality = \"unacceptable\"\nstart_quality = \"bad\"\nmisses_to_mon = 1000\n";
    let rest = "[faults]\ndrop_rate = 0.02\n[world]\nkind = \"pour\"\n[camera]\nenabled = false\n";
    let mut sim = Sim::start_with(&d, Link::Board, 300.0, tolerant, rest);
    let mut exec = reblend_lab::robot::Executor::connect(&d.instance, model.alpha_m).unwrap();
    exec.daemon().set_alpha_s(model.alpha_s).unwrap();
    let scene = Scene::moving(0.3, 0.9, 1.3, 4.5, 0.05);
    let x = exec.execute_pour(&scene, &model.metric, model.alpha_m, false).unwrap();
    let summary = sim.stop(&d.dir);
    let dropped: u64 = field(&summary, "dropped").parse().unwrap();
    let r = &x.reading;
    let movement_s = x.execution.ticks as f64 * 1e-3;
    println!("{dropped} answers dropped; the movement {movement_s:.2} s, the world's clock {:.2} s, {r:?}", r.time_s);
    assert!(dropped > 100, "the faults were not injected: {summary}");
    // The world's clock ran from the movement's first command to its last.
    assert!(
        (r.time_s - movement_s).abs() < 0.5,
        "the world stood at {:.2} s of a {movement_s:.2} s movement",
        r.time_s
    );
    assert!((r.cup_b_x - 1.3).abs() < 1e-6, "cup B at {} m", r.cup_b_x);
    assert!((r.balance - 0.3).abs() <= 0.015 && r.spilled <= 0.005, "{r:?}");
}

/// Both runs of `reblend learn` with `base` (its arguments but `--out`): online on `d`'s
/// robot, then in-process; the daemon is shut down and lwr-sim stopped after.
struct Learned {
    /// Rows of the online run's roll-out CSV.
    on: Vec<(usize, usize, Vec<f64>, f64)>,
    /// Rows of the in-process run's.
    off: Vec<(usize, usize, Vec<f64>, f64)>,
    /// The daemon's status before and after the online run.
    before: reblend_ipc::Telemetry,
    after: reblend_ipc::Telemetry,
    /// lwr-sim's summary line.
    summary: String,
    /// Roll-outs the online run executed again (a fault or an unanswered call, on stderr).
    retries: usize,
}

fn learn_online_then_offline(
    dir: &TempDir,
    d: &Daemon,
    sim: &mut Sim,
    base: &[String],
    online_timeout: Duration,
    offline_timeout: Duration,
) -> Learned {
    let args = |out: &str, online: bool| {
        let mut v = base.to_vec();
        v.extend(["--out".into(), dir.join(out).to_str().unwrap().to_string()]);
        if online {
            v.extend(["--online".into(), "--instance".into(), d.instance.clone()]);
        }
        v
    };
    let before = status(d);
    let online = args("online.json", true);
    let o = crate::util::reblend(dir.path(), &online.iter().map(String::as_str).collect::<Vec<_>>(), online_timeout);
    assert!(
        o.status.success(),
        "online learning failed:\n{}\n{}\n{}",
        crate::util::stdout(&o),
        crate::util::stderr(&o),
        d.log()
    );
    let retries = crate::util::stderr(&o).matches("executing it again").count();
    let after = status(d);
    let offline = args("offline.json", false);
    let o = crate::util::reblend(dir.path(), &offline.iter().map(String::as_str).collect::<Vec<_>>(), offline_timeout);
    assert!(o.status.success(), "{}", crate::util::stderr(&o));
    d.ok(&["shutdown"]);
    let summary = sim.stop(&d.dir);
    let (on, off) = (rollouts(&dir.join("online.rollouts.csv")), rollouts(&dir.join("offline.rollouts.csv")));
    Learned { on, off, before, after, summary, retries }
}

/// The reaching model with its initial MDS metric at α_m = 1 (where learning starts).
fn initial_model(dir: &TempDir) -> String {
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/reach/manifest.toml");
    let mut m = Model::new(TrajectoryDb::from_manifest(&manifest, 30).unwrap(), Some("reach".into()));
    m.metric = initial_metric(&m.db, InitMethod::Mds, 1001).unwrap();
    let p = dir.join("initial.json");
    m.save(&p).unwrap();
    p.to_str().unwrap().to_string()
}

/// Rows of a roll-out CSV: (update, roll-out, θ, reward).
fn rollouts(path: &std::path::Path) -> Vec<(usize, usize, Vec<f64>, f64)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .skip(1)
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            let nums: Vec<f64> = v[2..].iter().map(|x| x.parse().unwrap()).collect();
            let (theta, reward) = nums.split_at(nums.len() - 1);
            (v[0].parse().unwrap(), v[1].parse().unwrap(), theta.to_vec(), reward[0])
        })
        .collect()
}

/// Online PoWER (#14): `reblend learn --online` executes every roll-out on lwr-sim (lockstep)
/// through reblendd — home, state, metric, start, Done, the robot's outcome — and gives the
/// offline shortcut's reward curve on the same seed, within what execution adds (the Done
/// tolerance: far below 1e-4 in reward). The daemon's tick count proves the roll-outs ran.
#[test]
fn online_learning_through_reblendd_and_lwr_sim_matches_the_offline_curve_on_the_same_seed() {
    let _one = one_robot_at_a_time();
    let dir = TempDir::new("learn-online");
    let model = initial_model(&dir);
    let d = Daemon::start("learn-online", &fri_config(Link::Board), &["--model", &model]);
    let mut sim = Sim::start_with(&d, Link::Board, 1e9, "pacing = \"lockstep\"\nlockstep_timeout = \"2s\"\n", "");
    let base: Vec<String> = [
        "learn",
        "--model",
        &model,
        "--task",
        "reach",
        "--q-rl",
        "0.654,0.583",
        "--updates",
        "2",
        "--rollouts",
        "3",
        "--sigma",
        "1.0",
        "--learn-alpha",
        "--seed",
        "5",
    ]
    .map(String::from)
    .to_vec();
    let Learned { on, off, before, after, summary, .. } =
        learn_online_then_offline(&dir, &d, &mut sim, &base, Duration::from_secs(240), Duration::from_secs(60));
    assert_eq!(on.len(), 1 + 2 * 4, "the initial evaluation, then 3 roll-outs and the mean per update");
    assert_eq!(on.len(), off.len());
    let mut worst = 0.0f64;
    for (a, b) in on.iter().zip(&off) {
        assert_eq!((a.0, a.1), (b.0, b.1));
        worst = worst.max((a.3 - b.3).abs());
        for (x, y) in a.2.iter().zip(&b.2) {
            assert!((x - y).abs() < 1e-3, "θ diverged: {a:?} vs {b:?}");
        }
    }
    println!(
        "online vs offline: largest reward difference {worst:.2e} over {} roll-outs; lwr-sim: {summary}",
        on.len()
    );
    assert!(worst < 1e-4, "executed rewards differ from the shortcut's by {worst}");
    // Every roll-out executed: at least the 10 s of its demonstrations each, in robot ticks.
    let ticks = after.tick - before.tick;
    assert!(ticks >= 9 * 10_000, "only {ticks} ticks for 9 executed roll-outs");
    assert_eq!(after.faults, 0);
    assert_eq!(after.limited_ticks, before.limited_ticks, "a roll-out or a homing needed the limiter");
    assert_eq!(after.rt_allocations, 0);
    let learned = Model::load(&dir.join("online.json")).unwrap();
    assert!(learned.initial_metric.is_some());
}

/// Ctrl-C during online learning leaves the best metric so far saved, says where, and the
/// CSV holds every roll-out executed.
#[test]
fn interrupting_online_learning_leaves_the_best_metric_so_far() {
    let _one = one_robot_at_a_time();
    let dir = TempDir::new("learn-interrupt");
    let model = initial_model(&dir);
    let d = Daemon::start("learn-int", &fri_config(Link::Board), &["--model", &model]);
    let mut sim = Sim::start_with(&d, Link::Board, 1e9, "pacing = \"lockstep\"\nlockstep_timeout = \"2s\"\n", "");
    let out = dir.join("best.json");
    let mut child = Command::new(reblend_tests::bin("reblend"))
        .args(["learn", "--model", &model, "--task", "reach", "--q-rl", "0.654,0.583", "--updates", "50"])
        .args(["--rollouts", "2", "--sigma", "1.0", "--learn-alpha", "--online", "--instance", &d.instance])
        .arg("--out")
        .arg(&out)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !out.exists() {
        if t0.elapsed() > Duration::from_secs(120) || matches!(child.try_wait(), Ok(Some(_))) {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!("no model saved after the first update:\n{}", String::from_utf8_lossy(&o.stderr));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap().success());
    let t0 = Instant::now();
    while matches!(child.try_wait(), Ok(None)) {
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("learning did not stop on SIGINT");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "an interrupted run must not report success");
    assert!(err.contains("interrupted") && err.contains("best metric so far"), "{err}");
    let saved = Model::load(&out).unwrap();
    assert_eq!(saved.db.len(), 15);
    let rows = rollouts(&dir.join("best.rollouts.csv"));
    assert!(rows.len() >= 4 && rows.len() < 1 + 50 * 3, "{} roll-outs in the CSV", rows.len());
    d.ok(&["shutdown"]);
    sim.stop(&d.dir);
}

/// `reblend reproduce reaching`, short (2 updates, 10 held-out states): the whole pipeline —
/// choices and the tuned baselines on the validation set, learning offline and executed,
/// the executed evaluation of six methods — runs on a clean checkout, and what it writes
/// agrees with itself. The daemon is given each target as the camera saw it (2 mm noise by
/// default): the state it was given differs from the true one, and the executed error of
/// every method is within 1 mm of the kinematic error of the blend at that state (what is
/// left is the arm's tracking at Done). (The full run's figures are in docs/results/reaching.)
#[test]
fn reproduce_reaching_short_runs_end_to_end_and_execution_matches_the_shortcut() {
    let _one = one_robot_at_a_time();
    let dir = TempDir::new("reproduce-reaching");
    let out = dir.join("out");
    let o = crate::util::reblend(
        dir.path(),
        &[
            "reproduce",
            "reaching",
            "--out-dir",
            out.to_str().unwrap(),
            "--held-out",
            "10",
            "--updates",
            "2",
            "--max-learning-states",
            "1",
        ],
        Duration::from_secs(400),
    );
    assert!(o.status.success(), "{}\n{}", crate::util::stdout(&o), crate::util::stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(r["camera_noise_mm"].as_f64(), Some(2.0));
    let rows = r["held_out"].as_array().unwrap();
    assert_eq!(rows.len(), 10);
    const METHODS: usize = 6;
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    for row in rows {
        let (ex, seen) = (row["executed_m"].as_array().unwrap(), row["kinematic_seen_m"].as_array().unwrap());
        assert_eq!(ex.len(), METHODS);
        for (j, (e, k)) in ex.iter().zip(seen).enumerate() {
            assert!(
                (f(e) - f(k)).abs() < 1e-3,
                "method {j}: executed {e} m vs kinematic at the seen q {k} m at {}",
                row["q"]
            );
            let (q, qs) = (&row["q"], &row["q_seen"][j]);
            let d = ((f(&q[0]) - f(&qs[0])).powi(2) + (f(&q[1]) - f(&qs[1])).powi(2)).sqrt();
            assert!(d > 0.0 && d < 0.015, "method {j}: the camera saw {qs} for {q}");
        }
    }
    assert_eq!(r["limited_ticks"].as_u64(), Some(0));
    assert_eq!(r["baselines"].as_array().map(Vec::len), Some(4));
    let executions = 1 + 2 * 6 + 10 * METHODS;
    assert_eq!(r["executions"].as_u64(), Some(executions as u64));
    // Every execution logged as it ended: the learning's, then the evaluation's in the
    // order of the table's methods, each with the state the daemon was given.
    let (log, lines) = json_lines(&out.join("executions.jsonl"));
    assert_eq!(lines.len(), executions, "{log}");
    for (k, line) in lines.iter().enumerate() {
        assert_eq!(line["execution"].as_u64(), Some(k as u64 + 1), "{log}");
        assert_eq!(line["phase"].as_str(), Some(if k < 13 { "learning" } else { "held-out" }), "{log}");
        assert_ne!(line["q_seen"], line["q"], "{log}");
    }
    let last = &rows[9]["executed_m"].as_array().unwrap();
    let state10 = 13 + 9 * METHODS;
    assert_eq!(lines[state10 + 1]["error_m"].as_f64(), last[1].as_f64(), "nearest neighbour, state 10: {log}");
    assert_eq!(lines[state10 + 1]["q_seen"], rows[9]["q_seen"][1], "{log}");
    assert!(lines[state10 + 1]["z"].is_null() && lines[state10]["z"].as_array().is_some_and(|z| z.len() == 4));
    assert_eq!(lines[state10 + 5]["error_m"].as_f64(), last[5].as_f64(), "diagonal, state 10: {log}");
    for f in ["tables.md", "states.csv", "model.json", "rollouts_online.csv", "reach_errors.svg", "reach_errors.png"] {
        assert!(std::fs::metadata(out.join(f)).map(|m| m.len() > 100).unwrap_or(false), "{f} missing or empty");
    }
    Model::load(&out.join("model.json")).unwrap();
}

/// A JSON-lines file (`reblend reproduce`'s execution logs): its text and each line parsed.
fn json_lines(path: &std::path::Path) -> (String, Vec<serde_json::Value>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let lines = text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"))).collect();
    (text, lines)
}

/// A pouring model fitted from config/pour/ with a fixed, reasonable metric.
fn pour_model(dir: &TempDir) -> String {
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/pour/manifest.toml");
    let mut m = Model::new(TrajectoryDb::from_manifest(&manifest, 74).unwrap(), Some("pour".into()));
    m.metric = reblend_maths::metric::Metric::from_z(2, &[28.0, 0.0, 0.0, 7.0]).unwrap();
    let p = dir.join("pour.json");
    m.save(&p).unwrap();
    p.to_str().unwrap().to_string()
}

/// lwr-sim in lockstep over the blackboard with a pouring world (`world_args`), for
/// reblendd `d`.
pub(crate) fn pouring_sim(d: &Daemon, world_args: &[&str]) -> Sim {
    Sim::start_args(
        d,
        Link::Board,
        1e9,
        "pacing = \"lockstep\"\nlockstep_timeout = \"2s\"\n",
        // The default 5 ms is no wait on a machine busy with the other tests, and a sample
        // applied a tick late pours differently. Longer than this daemon's robot.timeout
        // (50 ms): a sample not taken that long faults the link, and the pour is executed
        // again under its number.
        // Cup B's position exact (no camera): what the in-process pour is sent.
        "[world]\nlockstep_env_wait = \"200ms\"\n[camera]\nenabled = false\n",
        world_args,
    )
}

/// `reblend learn --task pour --online` pours every roll-out on lwr-sim's pouring world
/// through reblendd; the in-process pour (`--task pour` without `--online`) with the same
/// seeds reads the same balance: the fast path the experiments learn with is execution.
#[test]
fn online_pouring_through_reblendd_reads_the_balance_the_in_process_pour_predicts() {
    let _one = one_robot_at_a_time();
    let dir = TempDir::new("learn-pour");
    let model = pour_model(&dir);
    let d = Daemon::start("learn-pour", &fri_config(Link::Board), &["--model", &model]);
    let mut sim = pouring_sim(&d, &["--world", "pour", "--pour-seed", "1"]);
    let base: Vec<String> = [
        "learn",
        "--model",
        &model,
        "--task",
        "pour",
        "--q-rl",
        "0.2,1.1",
        "--updates",
        "1",
        "--rollouts",
        "2",
        "--sigma",
        "1.0",
        "--seed",
        "5",
    ]
    .map(String::from)
    .to_vec();
    let Learned { on, off, before, after, summary, retries } =
        learn_online_then_offline(&dir, &d, &mut sim, &base, Duration::from_secs(300), Duration::from_secs(120));
    assert_eq!(on.len(), 1 + 3, "the initial evaluation, then 2 roll-outs and the mean");
    assert_eq!(on.len(), off.len());
    for a in &on {
        assert!(a.3 > 5.0, "a pour that pours within 0.2 kg: reward {}", a.3);
    }
    let ticks = after.tick - before.tick;
    assert!(ticks >= 4 * 17_000, "only {ticks} ticks for 4 executed pours of at least 17 s");
    assert_eq!(after.rt_allocations, 0);
    // A pour executed again (after a fault or an unanswered call) keeps its number, and the
    // robot draws the balance's noise from it: the k-th pour reads the in-process k-th
    // pour's noise however many attempts it took.
    assert!(
        after.faults as usize <= retries,
        "{} faults, {retries} executed again; the last: {:?}",
        after.faults,
        after.last_fault
    );
    // The balance rounds to 1 g: a caught mass within 1e-7 kg of the rounding boundary may
    // read 1 g apart (about one pour in 5000); every other reading is the same.
    let differ = on.iter().zip(&off).filter(|(a, b)| a.3 != b.3).count();
    println!(
        "online vs in-process: {differ} of {} rewards differ, {retries} executed again; lwr-sim: {summary}",
        on.len()
    );
    // A sample of cup B that reblendd took late moves the cup a tick later and changes the
    // roll-out, unless the whole host stalled meanwhile (nothing moved: CI saw env_late 1
    // with every reading the same). With a late sample no reading may differ, so that a
    // difference is not put down to rounding; without one, one may.
    let late: u64 = field(&summary, "env_late").parse().unwrap();
    let allowed = if late == 0 { 1 } else { 0 };
    assert!(
        differ <= allowed,
        "{differ} readings differ, {late} samples of cup B's position applied late: {summary}\n{on:?}\n{off:?}"
    );
    // θ is the same up to and including the row whose reading rounded the other way: the
    // update after it weighs that reward, so from there on θ may differ by right.
    for (a, b) in on.iter().zip(&off) {
        for (x, y) in a.2.iter().zip(&b.2) {
            assert!((x - y).abs() < 1e-9, "θ diverged ({late} samples applied late): {a:?} vs {b:?}");
        }
        if a.3 != b.3 {
            println!("a reading 1 g apart at {a:?} vs {b:?}: θ not compared after it");
            break;
        }
    }
}

/// Ctrl-C while `reblend reproduce pouring` executes on the robot stops the arm, ends the
/// run saying it was interrupted and where the session's files are, and stops its reblendd
/// and lwr-sim. Before, no handler: SIGINT ended the process at once, mid-movement. The
/// pours it had finished are kept, one line each (before, nothing was written before the
/// end of the run; now in order as each batch of pours ends, the interrupted batch's up to
/// the pour interrupted): it is interrupted during its second pour.
#[test]
fn reproduce_pouring_interrupted_mid_pour_stops_the_arm_and_its_processes() {
    let _one = one_robot_at_a_time();
    let dir = TempDir::new("reproduce-pouring-int");
    let out = dir.join("out");
    let err = dir.join("stderr");
    let mut run = crate::util::ChildGuard(
        Command::new(reblend_tests::bin("reblend"))
            .args(["reproduce", "pouring", "--out-dir", out.to_str().unwrap()])
            .args(["--held-out", "3", "--updates", "1", "--validation", "3", "--robots", "1"])
            // The session's files it keeps go under the test's directory.
            .env("TMPDIR", dir.path())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&err).unwrap())
            .spawn()
            .unwrap(),
    );
    // The pool's one robot.
    let instance = format!("reproduce-pour-{}-0", run.0.id());
    // The in-process candidates come first; then the session, then the executed pours.
    let t0 = Instant::now();
    let daemon = loop {
        assert!(run.0.try_wait().unwrap().is_none(), "ended early: {}", std::fs::read_to_string(&err).unwrap());
        assert!(t0.elapsed() < Duration::from_secs(300), "no robot session within 300 s");
        if let Ok(d) = reblend_client::Daemon::connect(&instance)
            && d.status().is_ok()
        {
            break d;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let log = out.join("pours.jsonl");
    // The second pour's movement: Running, then not, then Running again (a batch's pours are
    // logged in order when it ends, so the log cannot tell).
    let t0 = Instant::now();
    let mut movements = 0;
    let mut was_running = false;
    loop {
        assert!(t0.elapsed() < Duration::from_secs(180), "the robot never finished a pour and began the next");
        let running = daemon.status().is_ok_and(|s| s.state == ControllerState::Running as u32);
        movements += usize::from(running && !was_running);
        was_running = running;
        if movements == 2 {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: kill(2) on our own child, not yet reaped.
    unsafe { libc::kill(run.0.id() as i32, libc::SIGINT) };
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = run.0.try_wait().unwrap() {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "still running 30 s after Ctrl-C");
        std::thread::sleep(Duration::from_millis(20));
    };
    let said = std::fs::read_to_string(&err).unwrap();
    assert!(!status.success(), "an interrupted run must not report success");
    assert!(said.contains("interrupted while") && said.contains("stopping"), "the arm was not stopped: {said}");
    let kept = format!("the robot session (files kept in {}", dir.path().display());
    assert!(said.contains(&kept), "expected {kept:?}: {said}");
    assert!(!out.join("results.json").exists(), "no results from an interrupted run");
    let (text, lines) = json_lines(&log);
    assert_eq!(lines.len(), 1, "the first pour, and not the one interrupted: {text}");
    assert_eq!(lines[0]["pour"].as_u64(), Some(1), "{text}");
    assert_eq!(lines[0]["what"].as_str(), Some("held-out state 1: the learned metric"), "{text}");
    // The reading at its Done: corn left cup A, none made (some may still be in the air).
    let mass = |k: &str| lines[0][k].as_f64().unwrap();
    let (caught, spilled, left) = (mass("caught"), mass("spilled"), mass("left"));
    assert!(caught >= 0.0 && spilled >= 0.0 && left < reblend_sim::tasks::pour::INITIAL_MASS, "{text}");
    assert!(caught + spilled + left <= reblend_sim::tasks::pour::INITIAL_MASS + 1e-12, "{text}");
    let named = format!("the pour executed before it is in {}", log.display());
    assert!(said.contains(&named), "expected {named:?}: {said}");
    let t0 = Instant::now();
    while !crate::hostile::processes_of(&instance).is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(15), "left running: {:?}", crate::hostile::processes_of(&instance));
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn reproduce_pouring_short_runs_end_to_end_and_execution_matches_in_process() {
    let _one = one_robot_at_a_time();
    let dir = TempDir::new("reproduce-pouring");
    let out = dir.join("out");
    let o = crate::util::reblend(
        dir.path(),
        &[
            "reproduce",
            "pouring",
            "--out-dir",
            out.to_str().unwrap(),
            "--held-out",
            "3",
            "--updates",
            "1",
            "--validation",
            "3",
        ],
        Duration::from_secs(600),
    );
    assert!(o.status.success(), "{}\n{}", crate::util::stdout(&o), crate::util::stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let rows = r["held_out"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    for row in rows {
        let (ex, inp) = (row["learned_caught"].as_f64().unwrap(), row["inprocess_caught"].as_f64().unwrap());
        assert!((ex - inp).abs() < 1e-4, "executed {ex} kg vs in-process {inp} kg at {}", row["q"]);
        let spilled = row["learned_spilled"].as_f64().unwrap();
        assert!(ex + spilled <= reblend_sim::tasks::pour::INITIAL_MASS + 1e-12);
        assert_eq!(row["nn"].as_array().unwrap().len(), 3);
    }
    let trials = r["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 4);
    // lwr-sim's summary: every sample of cup B's position it sent, and those reblendd did
    // not take within world.lockstep_env_wait (500 ms here), which it applied late.
    let summary = r["sim_summary"].as_str().unwrap();
    let count = |key: &str| -> u64 { field(summary, key).parse().unwrap() };
    let (sent, late) = (count("env_sent"), count("env_late"));
    assert!(sent > 4 * 150, "only {sent} samples of cup B's position streamed: {summary}");
    for t in trials {
        assert_eq!(t["rt_allocations"].as_u64(), Some(0));
        // The in-process twin has no limiter: it predicts a trial the limiter left alone. The
        // world's clock starts with the movement in both (lwr-sim waits for the first moving
        // command), and in lockstep each sample of cup B's position is in reblendd's hands
        // before the next measurement leaves, so the tick that measurement starts applies
        // it however slow the machine: 1.7e-6 kg apart at most here, the same on a loaded
        // machine. (Before lwr-sim waited for env-taken, reblendd's env thread took each
        // sample a wake-up later, a number of lockstep ticks that grew with the host's
        // steal: one trial read 5.4e-4 kg apart in CI.)
        if t["limited_ticks"].as_u64() == Some(0) {
            let (ex, inp) = (t["caught"].as_f64().unwrap(), t["inprocess_caught"].as_f64().unwrap());
            if late == 0 {
                assert!((ex - inp).abs() < 1e-5, "{}: executed {ex} kg vs in-process {inp} kg", t["name"]);
            } else {
                println!(
                    "{late} samples taken late: {}: executed {ex} kg vs in-process {inp} kg not compared",
                    t["name"]
                );
            }
        }
    }
    assert_eq!(r["executions"].as_u64(), Some(3 * 4 + 4));
    // Every pour logged as it ended, numbered in order, the trials last.
    let (log, lines) = json_lines(&out.join("pours.jsonl"));
    assert_eq!(lines.len(), 3 * 4 + 4, "{log}");
    for (k, line) in lines.iter().enumerate() {
        assert_eq!(line["pour"].as_u64(), Some(k as u64 + 1), "{log}");
    }
    assert_eq!(lines[12]["what"].as_str(), Some("trial 1: 0.9 → 1.3 m in 12 s"), "{log}");
    assert_eq!(lines[12]["caught"].as_f64(), trials[0]["caught"].as_f64(), "{log}");
    for f in ["tables.md", "model.json", "rollouts.csv", "pour_accuracy.svg", "pour_moving.png", "trial_1.csv"] {
        assert!(std::fs::metadata(out.join(f)).map(|m| m.len() > 100).unwrap_or(false), "{f} missing or empty");
    }
    Model::load(&out.join("model.json")).unwrap();
}

/// reblendd with the reaching model and lwr-sim in lockstep on the blackboard link, and an
/// executor on them (phase timeout 60 s); the model's directory is kept alive with them.
fn executor_in_lockstep(tag: &str) -> (TempDir, Daemon, Sim, reblend_lab::robot::Executor) {
    let models = TempDir::new(&format!("{tag}-models"));
    let d = Daemon::start(tag, &fri_config(Link::Board), &["--model", &model(&models)]);
    let sim = Sim::start_with(&d, Link::Board, 1e9, "pacing = \"lockstep\"\nlockstep_timeout = \"1s\"\n", "");
    let mut exec = reblend_lab::robot::Executor::connect(&d.instance, 400.0).unwrap();
    exec.phase_timeout = Duration::from_secs(60);
    (models, d, sim, exec)
}

/// Returns once the daemon of `instance` runs the movement (polled every millisecond; 60 s
/// deadline).
fn until_running(instance: &str) {
    let daemon = reblend_client::Daemon::connect(instance).unwrap();
    let t0 = Instant::now();
    while daemon.status().unwrap().state != ControllerState::Running as u32 {
        assert!(t0.elapsed() < Duration::from_secs(60), "the movement never started");
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Stops process `pid` (SIGSTOP: a host that stopped its vCPU) 50 ms after the daemon of
/// `instance` runs the movement, for `stall`; `resumed` is set just before it goes on. In
/// lockstep with the PM QoS request held (decision 48) the 12 s movement takes 0.3 s of
/// wall time, so the stop must come early to fall inside it.
fn stop_once_running(
    instance: &str,
    pid: String,
    stall: Duration,
    resumed: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<()> {
    let instance = instance.to_string();
    std::thread::spawn(move || {
        until_running(&instance);
        std::thread::sleep(Duration::from_millis(50));
        assert!(Command::new("kill").args(["-STOP", &pid]).status().unwrap().success());
        std::thread::sleep(stall);
        resumed.store(true, std::sync::atomic::Ordering::SeqCst);
        assert!(Command::new("kill").args(["-CONT", &pid]).status().unwrap().success());
    })
}

/// A robot that stalls mid-movement (lwr-sim stopped for 0.6 s: a host that stopped its
/// vCPU) faults the execution; `Executor::recover` waits until the link holds again (a
/// reset while the robot is still stopped faults again at once, which it does not count as
/// recovered), and the roll-out then executes to Done. Before, the retry reset at once and
/// spent its tries on the still-stalled robot.
#[test]
fn recovering_from_a_stalled_robot_waits_until_the_link_holds() {
    use reblend_ipc::OutcomeTask;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    let _one = one_robot_at_a_time();
    let (_models, d, mut sim, mut exec) = executor_in_lockstep("recover");
    let q = [0.85, 0.62];
    let metric = reblend_maths::metric::Metric::identity(2);

    // Stops the robot for 0.6 s once the movement runs; `resumed` is set just before it
    // goes on.
    let resumed = Arc::new(AtomicBool::new(false));
    let staller = stop_once_running(&d.instance, sim.pid(), Duration::from_millis(600), resumed.clone());
    let first = exec.execute(OutcomeTask::Pose, &q, &metric, 400.0);
    assert!(!resumed.load(Ordering::SeqCst), "the execution saw the fault only after the stall");
    assert!(
        matches!(first, Err(reblend_client::ClientError::Faulted { .. })),
        "the stall did not fault the execution: {first:?}"
    );
    let never = AtomicBool::new(false);
    let resets = exec.recover(&never).unwrap();
    assert!(resumed.load(Ordering::SeqCst), "recover returned while the robot was still stopped");
    staller.join().unwrap();
    // The first reset came while the robot was stopped, and faulted again.
    assert!(resets >= 2, "recover reset {resets} times");
    let t = status(&d);
    assert_ne!(t.state, ControllerState::Fault as u32, "{}", d.log());
    println!("recovered after {resets} resets ({} faults in all)", t.faults);
    let again = exec.execute(OutcomeTask::Pose, &q, &metric, 400.0).unwrap();
    assert!(again.ticks > 1000, "the movement after recovery ran {} ticks", again.ticks);
    assert_eq!(status(&d).rt_allocations, 0);
    d.ok(&["shutdown"]);
    sim.stop(&d.dir);
}

/// A daemon stopped for 4 s mid-movement (SIGSTOP: a host that starved it) leaves the
/// execution's call unanswered: it fails as "not answering", its process still running.
/// `Executor::settle` brings the daemon to rest — the movement stopped, any fault reset
/// once the link holds — and the roll-out then executes to Done: what the experiments'
/// retry does. Before, such a call failed the whole experiment (CI once did so).
#[test]
fn a_daemon_that_did_not_answer_is_brought_to_rest_and_the_roll_out_runs_again() {
    use reblend_ipc::OutcomeTask;
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;

    let _one = one_robot_at_a_time();
    let (_models, d, mut sim, mut exec) = executor_in_lockstep("unanswered");
    let q = [0.85, 0.62];
    let metric = reblend_maths::metric::Metric::identity(2);
    let stopper =
        stop_once_running(&d.instance, d.pid().to_string(), Duration::from_secs(4), Arc::new(AtomicBool::new(false)));
    let first = exec.execute(OutcomeTask::Pose, &q, &metric, 400.0);
    assert!(
        matches!(first, Err(reblend_client::ClientError::NotAnswering { presence: reblend_ipc::Presence::Alive, .. })),
        "the stopped daemon did not leave the call unanswered: {first:?}"
    );
    let never = AtomicBool::new(false);
    exec.settle(&never).unwrap();
    stopper.join().unwrap();
    let t = status(&d);
    assert!(
        matches!(ControllerState::from_code(t.state), Some(ControllerState::Ready | ControllerState::Done)),
        "not at rest after settle: state {}",
        t.state
    );
    let again = exec.execute(OutcomeTask::Pose, &q, &metric, 400.0).unwrap();
    assert!(again.ticks > 1000, "the movement after settling ran {} ticks", again.ticks);
    d.ok(&["shutdown"]);
    sim.stop(&d.dir);
}

/// A roll-out at a state the daemon rejects fails at once, saying why: the executor used
/// to wait for the state to be applied until the phase timed out (300 s).
#[test]
fn executing_at_a_state_the_daemon_rejects_fails_at_once() {
    let _one = one_robot_at_a_time();
    let (_models, d, mut sim, mut exec) = executor_in_lockstep("rejected");
    let metric = reblend_maths::metric::Metric::identity(2);
    let t0 = Instant::now();
    let e = exec.execute(reblend_ipc::OutcomeTask::Pose, &[0.8], &metric, 400.0).unwrap_err().to_string();
    assert!(e.contains("rejected the state [0.8]") && e.contains("wrong dimension"), "{e}");
    assert!(t0.elapsed() < exec.phase_timeout, "it waited for the phase timeout: {e}");
    d.ok(&["shutdown"]);
    sim.stop(&d.dir);
}

/// `reblend reset` with the robot gone fails naming the cause: the daemon faults again at
/// once (before, it printed the reset's "ok"). With the robot back it succeeds, and
/// `reblend shutdown` returns once the daemon has exited.
#[test]
fn reset_with_the_robot_gone_fails_and_shutdown_returns_once_the_daemon_exited() {
    let _one = one_robot_at_a_time();
    let models = TempDir::new("reset-gone-models");
    let mut d = Daemon::start("reset-gone", &fri_config(Link::Board), &["--model", &model(&models)]);
    let mut sim = Sim::start(&d, Link::Board, 1e9, 1000);
    wait_sim_log(&d, 0, "Off → Mon");
    sim.signal("-KILL");
    let _ = sim.0.take().unwrap().wait();
    wait_state(&d, ControllerState::Fault, Duration::from_secs(10));
    let o = d.cli(&["reset"]);
    let err = crate::util::stderr(&o);
    assert!(!o.status.success(), "reset reported success with the robot gone: {}", crate::util::stdout(&o));
    assert!(err.contains("faulted again") && err.contains("robot link lost"), "{err}");

    let _sim = Sim::start(&d, Link::Board, 1e9, 1000);
    let t0 = Instant::now();
    while !d.cli(&["reset"]).status.success() {
        assert!(t0.elapsed() < Duration::from_secs(15), "reset never held with the robot back:\n{}", d.log());
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = d.ok(&["shutdown"]);
    assert!(out.contains("exited"), "{out}");
    // The CLI saw the daemon's node go: the process has ended (reaped at once here).
    let st = d.signal_and_wait("-0", Duration::from_secs(2));
    assert!(st.success(), "{st}: {}", d.log());
}

/// Ctrl-C (the executor's `stop` set) while a roll-out executes stops the arm and fails the
/// roll-out as interrupted at once. Before, the executor waited for the movement's end (up
/// to its phase timeout, 300 s by default) and only then noticed.
#[test]
fn an_interrupt_during_an_execution_stops_the_arm_and_fails_at_once() {
    use reblend_ipc::OutcomeTask;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    let _one = one_robot_at_a_time();
    let (_models, d, mut sim, mut exec) = executor_in_lockstep("interrupt");
    let stop = Arc::new(AtomicBool::new(false));
    exec.stop = Some(stop.clone());
    let interrupter = {
        let (instance, stop) = (d.instance.clone(), stop.clone());
        std::thread::spawn(move || {
            until_running(&instance);
            stop.store(true, Ordering::SeqCst);
        })
    };
    let metric = reblend_maths::metric::Metric::identity(2);
    let e = exec.execute(OutcomeTask::Reach, &[0.85, 0.62], &metric, 400.0).unwrap_err();
    interrupter.join().unwrap();
    let text = e.to_string();
    assert!(matches!(e, reblend_client::ClientError::Interrupted { .. }) && text.contains("told to stop"), "{text}");
    // The arm decelerates to a hold: Ready, well before the movement's end.
    wait_state(&d, ControllerState::Ready, Duration::from_secs(20));
    let s = status(&d);
    assert!(s.phase < 0.9, "the movement ran on to phase {}", s.phase);
    d.ok(&["shutdown"]);
    sim.stop(&d.dir);
}

/// A second lwr-sim started on an instance whose blackboard another robot writes exits at
/// once, saying so (before: "measurement board writer: ExceedsMaxSupportedWriters"); the
/// first robot and the daemon run on.
#[test]
fn a_second_robot_on_the_blackboard_is_refused_naming_the_other() {
    let _one = one_robot_at_a_time();
    let models = TempDir::new("second-robot-models");
    let d = Daemon::start("second-robot", &fri_config(Link::Board), &["--model", &model(&models)]);
    let mut sim = Sim::start(&d, Link::Board, 1e9, 1000);
    wait_sim_log(&d, 0, "Off → Mon");
    let o = crate::util::output_within(
        {
            let mut c = Command::new(reblend_tests::bin("lwr-sim"));
            c.args(["--config", d.dir.join("lwr-sim.toml").to_str().unwrap(), "--seconds", "5"])
                .args(["--instance", &d.instance])
                .stdin(Stdio::null());
            c
        },
        Duration::from_secs(30),
    );
    let err = crate::util::stderr(&o);
    assert!(!o.status.success(), "the second robot ran: {err}");
    assert!(err.contains("another robot (lwr-sim) already writes the measurement board"), "{err}");
    let before = status(&d).tick;
    wait_for(&d, "ticks", Duration::from_secs(10), |s| s.tick > before + 100 && s.faults == 0);
    d.ok(&["shutdown"]);
    sim.stop(&d.dir);
}
