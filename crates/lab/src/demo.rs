//! `reblend demo`: start reblendd driving lwr-sim (or, with `--robot loopback`, alone) with a
//! default model,
//! stream a moving environment state at 10 Hz (the paper's update rate), show live status,
//! and end with a latency summary from the daemon's own statistics.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use reblend_ipc::{self as ipc, ControllerState};
use reblend_maths::learn::init::{InitMethod, initial_metric};
use reblend_sim::config::LinkKind;
use reblend_sim::tasks::reach_standin;
use reblend_stats::hgrm;

use crate::configs;
use reblend_cli::child::{Proc, spawn_logged};
use reblend_cli::online::Target;

/// Which robot the demo drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Robot {
    /// lwr-sim: a simulated LWR 4+ behind FRI 1.x (link: --link), with the IK reaching model.
    LwrSim,
    /// A loopback robot (the setpoint is the measurement), with the joint-space stand-in model.
    Loopback,
}

/// How reblendd and lwr-sim exchange FRI frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FriLink {
    /// iceoryx2 blackboard entries the RT thread reads and writes itself (no bridge).
    Iceoryx2Board,
    /// UDP datagrams on 127.0.0.1 (the real KRC's wire).
    FriUdp,
}

impl FriLink {
    /// The link it names (`--link` spells it as the configs do).
    pub fn kind(self) -> LinkKind {
        match self {
            FriLink::Iceoryx2Board => LinkKind::Iceoryx2Board,
            FriLink::FriUdp => LinkKind::FriUdp,
        }
    }
}

/// Arguments of `reblend demo`.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Robot to drive.
    #[arg(long, value_enum, default_value = "lwr-sim")]
    robot: Robot,
    /// FRI link to lwr-sim: FRI frames on iceoryx2 blackboard entries (shared memory), or
    /// FRI-UDP datagrams on loopback
    /// [default: iceoryx2-board].
    #[arg(long, value_enum)]
    link: Option<FriLink>,
    /// lwr-sim with a tolerant FRI policy (command mode after 100 cycles at OK quality,
    /// never left for poor timing, only after 50 missed answers in a row), for a loaded
    /// machine. Default: lwr-sim's own strict policy (100 PERFECT cycles; below OK or 3
    /// missed answers in a row drop it to monitor mode).
    #[arg(long)]
    tolerant: bool,
    /// Instance name for the demo's daemon [default: demo-PID].
    #[arg(long)]
    instance: Option<String>,
    /// Directory for the model, the daemon's log and statistics [default: a new temp dir].
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Longest the reaching demo runs [s], 2 to 3600 and at least --move-seconds: the
    /// movement normally ends (Done) well before (a pour runs to Done).
    #[arg(long, default_value_t = 40.0, allow_negative_numbers = true)]
    seconds: f64,
    /// lwr-sim in lockstep: its next measurement leaves as soon as reblendd answered the
    /// last, so the movement runs faster than real time, unchanged (the target moves on the
    /// robot's clock, as in real time).
    #[arg(long)]
    lockstep: bool,
    /// How long the target moves [s of robot time]; then it holds still, the weights settle on the
    /// static blend at the last q, and the movement ends.
    #[arg(long, default_value_t = 8.0, allow_negative_numbers = true)]
    move_seconds: f64,
    /// The task: "reach" (a moving table target), or "pour" — 0.3 kg of corn poured into
    /// cup B while it moves from 0.9 to 1.3 m in --move-seconds, its position streamed by
    /// lwr-sim's pouring world at 10 Hz (lwr-sim only).
    #[arg(long, value_enum, default_value = "reach")]
    task: DemoTask,
}

/// What the demo does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoTask {
    /// Reaching a moving table target.
    Reach,
    /// Pouring into a moving cup.
    Pour,
}

pub(crate) fn reblendd_path() -> Result<PathBuf> {
    let me = std::env::current_exe().context("locating this executable")?;
    let p = me.with_file_name("reblendd");
    if !p.exists() {
        bail!("{} not found: build it first (cargo build --release)", p.display());
    }
    Ok(p)
}

fn summary(dir: &Path, name: &str) -> Result<String> {
    let path = dir.join(format!("{name}.hgrm"));
    let rows = hgrm::parse(&std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let n = rows.last().map_or(0, |r| r.2);
    Ok(format!(
        "{:>9.1} {:>9.1} {:>9.1} {:>9.1}  µs  ({n} samples)",
        hgrm::value_at(&rows, 0.5),
        hgrm::value_at(&rows, 0.99),
        hgrm::value_at(&rows, 0.999),
        rows.last().map_or(f64::NAN, |r| r.0)
    ))
}

pub fn run(a: DemoArgs) -> Result<()> {
    check_args(&a)?;
    let fri_link = a.link.unwrap_or(FriLink::Iceoryx2Board);
    let instance = a.instance.clone().unwrap_or_else(|| format!("demo-{}", std::process::id()));
    ipc::check_instance(&instance).map_err(|e| anyhow!("--instance: {e}"))?;
    reblend_cli::online::refuse_if_served(&instance)?;
    let dir =
        a.dir.clone().unwrap_or_else(|| std::env::temp_dir().join(format!("reblend-demo-{}", std::process::id())));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let daemon_bin = reblendd_path()?;
    if a.task == DemoTask::Pour && a.robot != Robot::LwrSim {
        bail!("--task pour needs lwr-sim's pouring world (--robot lwr-sim)");
    }
    let demo = Demo { a, fri_link, instance, dir };

    let model = demo_model(demo.a.robot, demo.a.task)?;
    let model_path = demo.dir.join("model.json");
    model.save(&model_path)?;

    let daemon_args = demo.configure()?;
    let (mut guard, mut sim_guard) = demo.spawn(&daemon_bin, &daemon_args, &model_path)?;
    let dir = &demo.dir;
    let target = Target { instance: demo.instance.clone() };
    let daemon =
        reblend_cli::online::await_daemon(&target, &mut guard, Duration::from_secs(10), &dir.join("reblendd.log"))?;
    if let Some(st) = sim_guard.as_mut().and_then(|s| s.exited()) {
        bail!("lwr-sim exited at start ({st}); see {}", dir.join("lwr-sim.log").display());
    }
    if demo.a.task == DemoTask::Pour {
        let s = pour_live(&demo.instance, &model, demo.a.move_seconds)?;
        return finish(daemon, guard, sim_guard, dir, s, None);
    }
    let s = demo.reach_live(&daemon)?;
    finish(daemon, guard, sim_guard, dir, s, Some(&model))
}

/// The checks of the arguments alone: `--seconds`, the lwr-sim options, `--move-seconds`.
fn check_args(a: &DemoArgs) -> Result<()> {
    if !(a.seconds.is_finite() && a.seconds >= 2.0 && a.seconds <= 3600.0) {
        bail!("--seconds must be between 2 and 3600, got {}", a.seconds);
    }
    if a.robot != Robot::LwrSim {
        for (given, flag) in [(a.lockstep, "--lockstep"), (a.link.is_some(), "--link"), (a.tolerant, "--tolerant")] {
            if given {
                bail!("{flag} configures lwr-sim: it needs --robot lwr-sim");
            }
        }
    }
    if !(a.move_seconds.is_finite() && a.move_seconds >= 0.0 && a.move_seconds <= a.seconds) {
        bail!(
            "--move-seconds = {} must be between 0 and --seconds ({}): give a longer --seconds or a shorter --move-seconds",
            a.move_seconds,
            a.seconds
        );
    }
    Ok(())
}

/// Step 1/4: the model the demo runs, for its robot and task.
fn demo_model(robot: Robot, task: DemoTask) -> Result<reblend_maths::model::Model> {
    Ok(match robot {
        Robot::LwrSim if task == DemoTask::Pour => {
            println!(
                "1/4 the pouring model: 12 demonstrations of the scripted expert (17-26 s, 74 basis), its metric learned"
            );
            pouring_model()?
        }
        Robot::LwrSim => {
            println!(
                "1/4 the reaching model: 15 teacher-like demonstrations on the LWR 4+ (8-16 s, 7 DoF, 30 basis), its metric learned on lwr-sim"
            );
            reaching_model()?
        }
        Robot::Loopback => {
            println!(
                "1/4 fitting the default model: {} (15 joint-space demonstrations, 7 DoF, 30 basis)",
                reach_standin::NAME
            );
            let mut model = reach_standin::model()?;
            model.metric = initial_metric(&model.db, InitMethod::Mds, 1001)?;
            // The stand-in has no reward to learn the metric's scale from: choose α_m so that
            // an entry one grid step (0.1 m in x) away weighs e^-1 of one at the query.
            model.alpha_m = 1.0 / model.metric.dist_sq(&[0.1, 0.0], &[0.0, 0.0]);
            println!(
                "    MDS metric M = {:.3?}, α_m = {:.0} (one grid step away weighs e^-1)",
                model.metric.m_rows(),
                model.alpha_m
            );
            model
        }
    })
}

/// What the demo's steps share: its arguments, the FRI link, the instance and the directory.
struct Demo {
    a: DemoArgs,
    fri_link: FriLink,
    instance: String,
    dir: PathBuf,
}

impl Demo {
    /// Step 2/4's configuration: writes the configs (lwr-sim's too) and says what starts;
    /// reblendd's arguments besides the model and the statistics.
    fn configure(&self) -> Result<Vec<String>> {
        let mut daemon_args: Vec<String> = vec!["--instance".into(), self.instance.clone()];
        if self.a.robot == Robot::LwrSim {
            self.configure_lwr_sim()?;
            daemon_args.extend(["--config".into(), self.dir.join("reblendd.toml").display().to_string()]);
            self.explain_lwr_sim();
        } else {
            println!("2/4 starting reblendd (instance '{}', loopback robot, 1 kHz)", self.instance);
        }
        Ok(daemon_args)
    }

    /// Writes reblendd.toml (robot-paced) and lwr-sim.toml (its policy) into the directory.
    fn configure_lwr_sim(&self) -> Result<()> {
        let (a, dir) = (&self.a, &self.dir);
        let ports = configs::free_ports()?;
        let link = self.fri_link.kind();
        let wire = match self.fri_link {
            FriLink::Iceoryx2Board => format!("iceoryx2 blackboard entries on instance '{}'", self.instance),
            FriLink::FriUdp => format!("UDP 127.0.0.1:{}", ports.remote),
        };
        let fifo = if unsafe { libc::geteuid() } == 0 { 80 } else { 0 };
        // keep_awake: on a VM an idle vCPU halts, and waking it costs more than FRI's
        // timing allows (BENCHMARKS.md); the spinners only take idle time.
        let mut daemon_cfg = configs::daemon_on_robot(link, ports, fifo, 0, !a.lockstep);
        // A shared machine stalls for tens of ms now and then: the demo waits that long
        // for a measurement before it calls the link lost (default: 10 ms).
        daemon_cfg.robot.timeout = Some("100ms".into());
        configs::write(&dir.join("reblendd.toml"), &daemon_cfg.to_toml())?;
        let (sim_fifo, stats) = ((fifo - 1).max(0), dir.join("sim-stats"));
        let sim_cfg = if self.tolerant() {
            configs::tolerant_sim(link, ports, sim_fifo, 0, &stats)
        } else {
            configs::strict_sim(link, ports, sim_fifo, &stats)
        };
        configs::write(&dir.join("lwr-sim.toml"), &sim_cfg.to_toml())?;
        let pacing = if a.lockstep { "lockstep: faster than real time" } else { "1 ms" };
        println!("2/4 starting lwr-sim (simulated LWR 4+, FRI 1.x over {wire}, {pacing}) and reblendd (robot-paced)");
        Ok(())
    }

    /// Whether lwr-sim runs the tolerant policy (`--tolerant`, or lockstep).
    fn tolerant(&self) -> bool {
        self.a.tolerant || self.a.lockstep
    }

    /// Prints lwr-sim's FRI policy and reblendd's link timeout.
    fn explain_lwr_sim(&self) {
        let a = &self.a;
        if self.tolerant() {
            println!(
                "    tolerant policy{}: command mode after 100 cycles at OK quality (default: PERFECT); never left",
                if a.lockstep { " (lockstep has no timing to judge)" } else { "" }
            );
            println!("    for poor timing, only after 50 missed answers in a row (defaults: below OK, or 3 in a row)");
        } else {
            println!("    lwr-sim's strict FRI policy: command mode after 100 PERFECT cycles; below OK quality or 3");
            println!(
                "    missed answers in a row drop it to monitor mode (--tolerant relaxes this for a loaded machine)"
            );
        }
        println!(
            "    reblendd calls the link lost after 100 ms without a measurement (default 10 ms){}",
            if a.lockstep { "" } else { "; realtime.keep_awake on" }
        );
    }

    /// Starts reblendd, then lwr-sim if the demo drives it.
    fn spawn(&self, daemon_bin: &Path, daemon_args: &[String], model_path: &Path) -> Result<(Proc, Option<Proc>)> {
        let (a, dir) = (&self.a, &self.dir);
        let guard = spawn_logged(
            Command::new(daemon_bin)
                .args(daemon_args)
                .arg("--model")
                .arg(model_path)
                .arg("--stats-dir")
                .arg(dir.join("stats")),
            None,
            &dir.join("reblendd.log"),
        )?;
        let mut sim_guard = None;
        if a.robot == Robot::LwrSim {
            let mut sim = Command::new(daemon_bin.with_file_name("lwr-sim"));
            sim.arg("--config")
                .arg(dir.join("lwr-sim.toml"))
                .args(["--instance", &self.instance])
                .args(if a.lockstep { vec!["--lockstep"] } else { vec![] })
                .args(if a.task == DemoTask::Pour { vec!["--world", "pour"] } else { vec![] })
                // Lockstep counts simulated seconds, which pass faster: the demo stops it.
                .arg("--seconds")
                .arg(if a.lockstep { "86400".to_string() } else { (a.seconds + 5.0).to_string() });
            sim_guard = Some(spawn_logged(&mut sim, Some(&dir.join("lwr-sim.out")), &dir.join("lwr-sim.log"))?);
        }
        Ok((guard, sim_guard))
    }

    /// Step 3/4 of reaching: streams the moving target, executes until the movement has
    /// settled (restarting after a fault) or `--seconds` passed; the last status.
    fn reach_live(&self, daemon: &reblend_client::Daemon) -> Result<ipc::Telemetry> {
        let a = &self.a;
        println!(
            "3/4 streaming a target that moves for {} s at 10 Hz, then holds, and executing until the movement has settled (live status every 0.5 s)",
            a.move_seconds
        );
        let mut publisher = daemon.env_publisher()?;
        publisher.send(&target_path(0.0))?;
        std::thread::sleep(Duration::from_millis(50));
        start_when_granted(daemon)?;
        // The target moves on the robot's clock (reblendd's ticks, one per lwr-sim sample), so
        // lockstep executes the scenario of real time: the target holds from --move-seconds
        // on, well before the movement's end, and the movement settles at the q it holds. On
        // the wall clock a lockstep movement would end while the target still moved, and a q
        // sent after Done would not be the one the pose settled at.
        let tick0 = daemon.status()?.tick;
        let robot_time = |s: &ipc::Telemetry| s.tick.saturating_sub(tick0) as f64 * SAMPLE_TIME_S;
        // In lockstep the robot's clock runs tens of times faster than the wall's: poll often
        // enough to send at 10 Hz of robot time (a status call takes about 1 ms).
        let poll = Duration::from_millis(if a.lockstep { 1 } else { 100 });
        let t0 = Instant::now();
        let (mut next_send, mut next_print) = (UPDATE_PERIOD_S, 0.5);
        let mut unanswered = 0;
        let mut restarts = 0;
        loop {
            std::thread::sleep(poll);
            // A loaded machine can starve the daemon's command thread for a while (its RT thread
            // runs on): say so and keep going, for a few calls.
            let s = match daemon.status() {
                Ok(s) => {
                    unanswered = 0;
                    s
                }
                Err(e @ reblend_client::ClientError::NotAnswering { .. }) if unanswered < 4 => {
                    unanswered += 1;
                    println!("    (status: {e}; retrying)");
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            let t = robot_time(&s);
            if t >= next_send {
                publisher.send(&target_path(t.min(a.move_seconds)))?;
                next_send = (t / UPDATE_PERIOD_S).floor() * UPDATE_PERIOD_S + UPDATE_PERIOD_S;
            }
            if t >= next_print {
                next_print = t + 0.5;
                print_status(t, &s);
            }
            if ControllerState::from_code(s.state) == Some(ControllerState::Fault) {
                println!("  the movement faulted: {}", s.last_fault.describe());
                if restarts == MAX_RESTARTS {
                    break;
                }
                // What an operator does when the robot dropped to monitor mode: reset and start
                // again; the movement resumes from the measured pose, without a jump.
                restarts += 1;
                println!(
                    "    reset and start again ({restarts} of at most {MAX_RESTARTS}; --tolerant for a loaded machine)"
                );
                let _ = daemon.reset();
                start_when_granted(daemon)?;
                continue;
            }
            if ControllerState::from_code(s.state) == Some(ControllerState::Done)
                || t0.elapsed().as_secs_f64() > a.seconds
            {
                break;
            }
        }
        Ok(daemon.status()?)
    }
}

/// The reaching demo's moving target q at robot time `t` [s].
fn target_path(t: f64) -> [f64; 2] {
    [0.65 + 0.3 * (0.5 - 0.5 * (0.4 * t).cos()), 0.6 + 0.08 * (0.9 * t).sin()]
}

/// The live status line of the reaching demo at robot time `t` [s].
fn print_status(t: f64, s: &ipc::Telemetry) {
    println!(
        "  t = {t:4.1} s  {:<8} phase {:.2}  q = ({:.3}, {:.3})  weight {:.3}→{:.3} (entry {})  joints [rad] {}  wake {:5.1} µs  compute {:4.1} µs",
        ControllerState::from_code(s.state).map_or("?", ControllerState::name),
        s.phase,
        s.q[0],
        s.q[1],
        s.top_weight[0],
        s.top_target[0],
        s.top_index[0],
        s.setpoint[..7].iter().map(|v| format!("{v:+.2}")).collect::<Vec<_>>().join(" "),
        s.wake_latency_ns as f64 / 1e3,
        s.compute_ns as f64 / 1e3
    );
}

/// lwr-sim's sample time, one reblendd tick in robot pacing \[s\] (FRI's 1 ms cycle).
const SAMPLE_TIME_S: f64 = 1e-3;

/// How often the moving target is sent, in robot time \[s\] (10 Hz, the paper's rate).
const UPDATE_PERIOD_S: f64 = 0.1;

/// Restarts after a fault (the robot dropping to monitor mode) before the demo gives up.
const MAX_RESTARTS: u32 = 3;

/// `start` until the robot grants command mode (after 100 cycles of perfect communication
/// on the strict policy), resetting a link fault like an operator; at most 20 s.
fn start_when_granted(daemon: &reblend_client::Daemon) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(20);
    while let Err(e) = daemon.start() {
        if e.to_string().contains("reset first") {
            // The link timed out while the robot was still in monitor mode: reset, like an operator.
            println!("    reblendd reports a robot-link fault before the start: reset");
            let _ = daemon.reset();
        }
        if Instant::now() > deadline {
            return Err(anyhow::Error::new(e).context("the robot did not grant command mode within 20 s"));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

/// Shuts the daemon down and prints the summary: the daemon's counters and latencies, and
/// for reaching (`reach` given) the final error.
fn finish(
    daemon: reblend_client::Daemon,
    mut guard: Proc,
    mut sim_guard: Option<Proc>,
    dir: &Path,
    s: ipc::Telemetry,
    reach: Option<&reblend_maths::model::Model>,
) -> Result<()> {
    daemon.shutdown()?;
    // Signal 0 sends nothing: this only waits for the exit the shutdown asked for.
    let Some(status) = guard.stop(0, Duration::from_secs(10)) else {
        bail!("reblendd did not exit within 10 s of shutdown");
    };
    if !status.success() {
        bail!("reblendd exited with {status}; see {}", dir.join("reblendd.log").display());
    }

    println!("4/4 summary");
    println!(
        "  {} ticks, {} missed periods; env updates {} received = {} applied + {} rejected + {} superseded; {} RT allocations after warm-up",
        s.tick, s.missed_periods, s.env_received, s.env_applied, s.env_rejected, s.env_superseded, s.rt_allocations
    );
    let stats = dir.join("stats");
    println!("  {:<26} {:>9} {:>9} {:>9} {:>9}", "", "p50", "p99", "p99.9", "max");
    for (label, name) in [
        ("wake-up latency", "wake_latency"),
        ("tick compute time", "compute"),
        ("env update → setpoint", "env_to_setpoint"),
    ] {
        println!("  {label:<26} {}", summary(&stats, name)?);
    }
    if let Some(g) = sim_guard.as_mut() {
        // The simulator's own summary names the joints it measured at the end.
        let measured = g.stop(libc::SIGINT, Duration::from_secs(5)).and_then(|_| {
            let summary = configs::sim_summary(&std::fs::read_to_string(dir.join("lwr-sim.out")).ok()?);
            let v: Vec<f64> = summary.get("joints")?.split(',').filter_map(|x| x.parse().ok()).collect();
            <[f64; 7]>::try_from(v).ok()
        });
        if let Some(model) = reach {
            if ControllerState::from_code(s.state) == Some(ControllerState::Done) {
                report_reach_errors(&[s.q[0], s.q[1]], measured, model);
            } else {
                println!("  the movement had not settled (Done) within --seconds: no final error to report");
            }
        }
        drop(sim_guard.take()); // reaped
        for l in std::fs::read_to_string(dir.join("lwr-sim.log"))
            .unwrap_or_default()
            .lines()
            .filter(|l| l.contains("(quality") || l.contains("lockstep:"))
        {
            println!("  {l}");
        }
    }
    println!("  files: {} (model, logs, stats/*.hgrm)", dir.display());
    if reach.is_some() && ControllerState::from_code(s.state) != Some(ControllerState::Done) {
        bail!(
            "the movement did not reach its end: it is {} ({})",
            ControllerState::from_code(s.state).map_or("?", ControllerState::name),
            if ControllerState::from_code(s.state) == Some(ControllerState::Fault) {
                s.last_fault.describe()
            } else {
                "--seconds passed".into()
            }
        );
    }
    Ok(())
}

/// The pouring demo's movement: 0.3 kg into cup B moving from 0.9 to 1.3 m over
/// `move_seconds` as the tilt begins, executed with the live state every 0.5 s.
fn pour_live(instance: &str, model: &reblend_maths::model::Model, move_seconds: f64) -> Result<ipc::Telemetry> {
    use reblend_sim::tasks::pour::Scene;
    let mut exec = crate::robot::Executor::connect(instance, model.alpha_m)?;
    exec.daemon().set_alpha_s(model.alpha_s)?;
    let speed = if move_seconds > 0.0 { 0.4 / move_seconds } else { 0.0 };
    let scene = Scene::moving(0.3, 0.9, 1.3, 4.5, speed);
    println!(
        "3/4 pouring 0.3 kg while cup B moves 0.9 → 1.3 m in {move_seconds} s (lwr-sim streams its position at 10 Hz; α_s = {} 1/s); live status every 0.5 s",
        model.alpha_s
    );
    let t0 = Instant::now();
    let mut last = 0u64;
    let mut show = |s: &ipc::Telemetry| {
        if ControllerState::from_code(s.state) == Some(ControllerState::Running) && s.tick >= last + 500 {
            last = s.tick;
            println!(
                "  {:5.1} s  phase {:.2}  q = ({:.3} kg, {:.3} m)  top weight {:.2} (entry {})  limited ticks {}",
                t0.elapsed().as_secs_f64(),
                s.phase,
                s.q[0],
                s.q[1],
                s.top_weight[0],
                s.top_index[0],
                s.limited_ticks
            );
        }
    };
    // A pour cut short by a fault (the robot dropped to monitor mode) cannot resume where
    // it stopped: the corn already poured or spilled stays. Like every executed pour of
    // `reblend reproduce pouring`, it is reset and poured again from a fresh scene.
    let never = std::sync::atomic::AtomicBool::new(false);
    let mut faults = Vec::new();
    let mut pour =
        |e: &mut crate::robot::Executor| e.execute_pour_showing(&scene, &model.metric, model.alpha_m, &mut show);
    let x = crate::robot_task::retrying(&mut exec, &never, &mut faults, "pouring", &mut pour)
        .map_err(anyhow::Error::msg)?;
    if !faults.is_empty() {
        println!("  poured again after {} fault(s): {}", faults.len(), faults.join("; "));
    }
    println!(
        "  poured {:.3} kg into cup B (target 0.300 kg, error {:.3} kg), spilled {:.3} kg, {:.3} kg left in cup A; {} limited ticks",
        x.reading.balance,
        (x.reading.balance - 0.3).abs(),
        x.reading.spilled,
        x.reading.left,
        x.execution.limited_ticks
    );
    Ok(exec.daemon().status()?)
}

/// The demo's last word, measured: the flange's error to the table target at the final q
/// from the joints the simulator measured, beside the static blend's there (the blended
/// goal: the model's weights at q on its demonstrations' final poses) and nearest
/// neighbour's (the one nearest demonstration's final pose), both by forward kinematics.
fn report_reach_errors(final_q: &[f64; 2], measured: Option<[f64; 7]>, model: &reblend_maths::model::Model) {
    use reblend_maths::learn::power::Task as _;
    let Ok(mut task) = reblend_sim::tasks::reach::ReachTask::new(&model.db) else { return };
    let mm = |reward: f64| -1000.0 * reward.ln();
    let blend = mm(task.reward(final_q, &model.metric, model.alpha_m));
    let nearest = mm(task.reward_nearest(final_q));
    println!("  at the final q = ({:.3}, {:.3}), the flange's error to the table target:", final_q[0], final_q[1]);
    match measured {
        Some(j) => println!(
            "    measured (lwr-sim's joints at the end)  {:6.1} mm",
            1000.0 * reblend_sim::tasks::reach::error(final_q, &j)
        ),
        None => println!("    measured: lwr-sim reported no joints"),
    }
    println!("    the static blend at that q              {blend:6.1} mm");
    println!("    nearest neighbour                       {nearest:6.1} mm");
}

/// The reaching model `reblend reproduce reaching` learned by executing on lwr-sim
/// (docs/results/reaching/model.json, built into the binary): the 15 teacher-like IK demonstrations,
/// fitted with 30 basis functions, and the metric learned with the settings it chose on its
/// validation states.
pub(crate) fn reaching_model() -> Result<reblend_maths::model::Model> {
    const PATH: &str = "docs/results/reaching/model.json";
    let model = reblend_maths::model::Model::from_json(
        include_str!("../../../docs/results/reaching/model.json"),
        std::path::Path::new(PATH),
    )?;
    let m = model.metric.m_rows();
    println!(
        "    {PATH}: α_m M = [[{:.0}, {:.0}], [{:.0}, {:.0}]] m⁻², learned by executed roll-outs (docs/results/reaching/tables.md)",
        model.alpha_m * m[0][0],
        model.alpha_m * m[0][1],
        model.alpha_m * m[1][0],
        model.alpha_m * m[1][1]
    );
    Ok(model)
}

/// The pouring model `reblend reproduce pouring` learned (docs/results/pouring/model.json,
/// built into the binary), with the α_s it chose for a moving cup.
pub(crate) fn pouring_model() -> Result<reblend_maths::model::Model> {
    const PATH: &str = "docs/results/pouring/model.json";
    let model = reblend_maths::model::Model::from_json(
        include_str!("../../../docs/results/pouring/model.json"),
        std::path::Path::new(PATH),
    )?;
    println!(
        "    {PATH}: q = (m [kg], x [m]), α_m M = {:.1?}, α_s = {} 1/s (docs/results/pouring/tables.md)",
        model
            .metric
            .m_rows()
            .iter()
            .map(|r| r.iter().map(|v| v * model.alpha_m).collect::<Vec<_>>())
            .collect::<Vec<_>>(),
        model.alpha_s
    );
    Ok(model)
}
