//! `lwr-sim`: a simulated KUKA LWR 4+ behind FRI 1.x. It is the clock master: one 916-byte
//! measurement per sample time to the remote (reblendd), one 376-byte answer expected back
//! within the cycle. The frames travel as UDP datagrams (`fri-udp`, the real KRC's wire) or
//! on iceoryx2 blackboard entries of `--instance` (`iceoryx2-board`, the default); the bytes
//! are the same. See `reblend_sim::arm` for the robot and the emulated KRL side.

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, anyhow, bail};
use clap::Parser;
use reblend_lwr::fri::{self, Cmd, FriState, Quality};
use reblend_maths::rng::Rng;
use reblend_rt::DeadlineTimer;
use reblend_rt::timer::Wake;
use reblend_sim::arm::FriRobot;
use reblend_sim::config::{self as config, FaultWindow, LinkKind, Raw, link_kind};
use reblend_stats::HistogramSet;
use reblend_sys as sys;

/// A simulated KUKA LWR 4+ behind the Fast Research Interface (FRI 1.x UDP datagrams).
#[derive(Parser)]
#[command(
    name = "lwr-sim",
    version,
    about = "A simulated KUKA LWR 4+ behind the Fast Research Interface (FRI 1.x): FRI frames on iceoryx2 blackboard entries (shared memory) or UDP datagrams",
    long_about = None
)]
struct Args {
    /// Configuration file (TOML); without it the built-in defaults apply (see config/lwr-sim.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Instance name: selects the blackboard robot-link services (`reblend/<instance>/robot/…`),
    /// the same name as reblendd's `--instance`, and names the outcome service
    /// (`…/robot/outcome`) on every link; fri-udp's frames go to the configured addresses.
    #[arg(long, default_value = "default")]
    instance: String,
    /// The link to the remote, "iceoryx2-board" (fri.link's default) or "fri-udp";
    /// overrides fri.link.
    #[arg(long)]
    link: Option<String>,
    /// Where the remote (reblendd) listens, for fri-udp; overrides fri.remote.
    #[arg(long)]
    remote: Option<SocketAddr>,
    /// Lockstep pacing (overrides fri.pacing): the next measurement leaves as soon as the
    /// answer to the last arrived, simulated time one sample time per cycle, so a
    /// robot-paced reblendd runs faster than real time; quality counts only missing answers.
    #[arg(long)]
    lockstep: bool,
    /// Stop after this many seconds (simulated seconds in lockstep; default: until SIGINT/SIGTERM). SIGUSR2 starts a new
    /// measurement window: the histograms and the answer-rate counts restart.
    #[arg(long)]
    seconds: Option<f64>,
    /// Directory for the .hgrm statistics (wake-up, answer round trip and jitter, setpoint
    /// receipt); overrides stats.dir.
    #[arg(long)]
    stats_dir: Option<PathBuf>,
    /// Write the reaching demonstrations (IK + minimum-jerk joint trajectories, CSV +
    /// manifest.toml) into this directory and exit.
    #[arg(long, conflicts_with = "write_pouring_demos")]
    write_reaching_demos: Option<PathBuf>,
    /// Write the pouring demonstrations (the scripted expert of reblend_sim::tasks::pour, CSV +
    /// manifest.toml) into this directory and exit.
    #[arg(long)]
    write_pouring_demos: Option<PathBuf>,
    /// The world around the robot, "none" or "pour" (overrides world.kind): cup A on the
    /// flange, cup B on a line on the table with a balance under it (reblend_sim::tasks::pour),
    /// driven through the outcome service; while a pour runs, lwr-sim sends cup B's position
    /// to reblendd as the environment state q = (m, x) every 100 ms.
    #[arg(long, value_parser = ["none", "pour"])]
    world: Option<String>,
    /// With --world pour: write each pour's trace (every 10 ms: time, cup B's x, the
    /// spout's x, tilt, caught, spilled, balance) into this directory as `pour-N.csv`, when
    /// the pour is read.
    #[arg(long)]
    pour_trace: Option<PathBuf>,
    /// The pouring world's balance-noise seed (overrides world.pour_seed): the k-th pour
    /// reads noise seeded seed + k, as reblend's in-process pouring task does.
    #[arg(long)]
    pour_seed: Option<u64>,
}

fn run(args: Args) -> Result<()> {
    if let Some(dir) = &args.write_pouring_demos {
        let files = reblend_sim::tasks::pour::write_demos(dir).map_err(|e| anyhow!(e))?;
        println!("wrote {} files to {}", files.len(), dir.display());
        return Ok(());
    }
    if let Some(dir) = &args.write_reaching_demos {
        let files = reblend_sim::tasks::reach::write_demos(dir).map_err(|e| anyhow!(e))?;
        println!("wrote {} files to {}", files.len(), dir.display());
        return Ok(());
    }
    let mut cfg = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading config {}", p.display()))?;
            config::from_toml(&text).map_err(|e| anyhow!("config {}: {e}", p.display()))?
        }
        None => config::config(Raw::default()).map_err(|e| anyhow!("built-in defaults: {e}"))?,
    };
    if let Some(r) = args.remote {
        cfg.remote = r;
    }
    if let Some(l) = &args.link {
        cfg.link = link_kind("--link", l).map_err(|e| anyhow!(e))?;
    }
    reblend_ipc::check_instance(&args.instance).map_err(|e| anyhow!("--instance: {e}"))?;
    if args.lockstep && cfg.lockstep.is_none() {
        cfg.lockstep = Some(cfg.lockstep_timeout);
    }
    if let Some(d) = args.stats_dir {
        cfg.stats_dir = Some(d);
    }
    if let Some(s) = args.seconds
        && !(s.is_finite() && s > 0.0)
    {
        bail!("--seconds must be positive");
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
    }
    if cfg.fault_window == FaultWindow::Sigusr1 {
        install_handler(libc::SIGUSR1, on_sigusr1);
    }
    install_handler(libc::SIGUSR2, on_sigusr2);
    let mut link = match cfg.link {
        LinkKind::FriUdp => {
            let sock = UdpSocket::bind(cfg.bind).with_context(|| format!("binding {}", cfg.bind))?;
            sock.set_nonblocking(true).context("making the socket non-blocking")?;
            SimLink::Udp { sock, remote: cfg.remote, foreign: 0 }
        }
        LinkKind::Iceoryx2Board => {
            let end = open_board(&args.instance).map_err(|e| anyhow!(e))?;
            let stop = stop.clone();
            // Before the real-time setup below: the watch is no SCHED_FIFO thread.
            reblend_ipc::board::watch_for_older_builds("lwr-sim", &args.instance, move || stop.load(Ordering::Relaxed));
            SimLink::Board(Box::new(end))
        }
    };
    let outcomes = open_outcomes(&args.instance);
    if let Some(w) = &args.world {
        cfg.world = config::world_kind("--world", w).map_err(|e| anyhow!(e))?;
    }
    if let Some(s) = args.pour_seed {
        cfg.pour_seed = s;
    }
    if args.pour_trace.is_some() && cfg.world != config::WorldKind::Pour {
        bail!("--pour-trace needs the pouring world (--world pour or world.kind = \"pour\")");
    }
    let mut pour = (cfg.world == config::WorldKind::Pour)
        .then(|| PourHost::new(&args.instance, cfg.pour_seed, args.pour_trace.clone()));
    if let Some(p) = &mut pour
        && cfg.lockstep.is_some()
        && !cfg.lockstep_env_wait.is_zero()
    {
        p.env_wait = Some(cfg.lockstep_env_wait);
    }
    if let Some(dir) = &args.pour_trace {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let setup = sys::RtSetup::apply(cfg.fifo_priority, cfg.fifo_priority.is_some(), cfg.cpu);
    for line in &setup.report {
        eprintln!("lwr-sim: realtime {line}");
    }
    let period_ns = (cfg.params.sample_time * 1e9).round() as u64;
    let mut robot = FriRobot::new(cfg.params.clone());
    let mut timer = DeadlineTimer::new(period_ns);
    let mut rng = Rng::new(cfg.params.seed ^ 0x5eed);
    let (mut buf, mut out) = ([0u8; 2048], [0u8; fri::MSR_SIZE]);
    let mut hist = histograms(period_ns);
    let mut answer: Option<(Cmd, f64)> = None;
    let (mut last_state, mut cycles, mut answers, mut stale) = (FriState::Off, 0u64, 0u64, 0u64);
    // The measurement window (SIGUSR2 opens a new one): cycles and answers at its start.
    let (mut win_cycles, mut win_answers) = (0u64, 0u64);
    let mut prev_latency: Option<u64> = None;
    // Largest step of the remote's commands (a jump at a fault, reset, start or model swap
    // shows here), and the quality seen last.
    let (mut prev_cmd, mut max_cmd_step): (Option<[f32; 7]>, f64) = (None, 0.0);
    let mut last_quality = Quality::Unacceptable;
    let (mut faults_on, mut dropped) = (cfg.fault_window == FaultWindow::Always, 0u64);
    // Largest joint motion after the last CMD → MON drop (the hold check).
    let (mut mon_pose, mut moved_after_mon): (Option<[f64; 7]>, f64) = (None, 0.0);
    let end_cycles = args.seconds.map(|s| (s / cfg.params.sample_time).round() as u64);
    eprintln!(
        "lwr-sim '{}': sample time {} ms, {}{}",
        args.instance,
        cfg.params.sample_time * 1e3,
        link.describe(),
        match cfg.lockstep {
            Some(t) => format!(", lockstep (an answer missing after {t:?} counts as missed)"),
            None => String::new(),
        }
    );
    let started = std::time::Instant::now();
    while !stop.load(Ordering::SeqCst) && end_cycles.is_none_or(|n| cycles < n) {
        // Lockstep: no clock to wait for; the cycle starts when the last answer is in.
        let wake = if cfg.lockstep.is_some() {
            let now = sys::monotonic_ns();
            Wake { deadline_ns: now, woke_ns: now, missed: 0 }
        } else {
            timer.wait()
        };
        if SIGUSR2.swap(false, Ordering::SeqCst) {
            hist.reset();
            (win_cycles, win_answers, prev_latency) = (cycles, answers, None);
            eprintln!("lwr-sim: cycle {cycles}: statistics reset (a new measurement window)");
        }
        if cfg.lockstep.is_none() {
            hist.record(WAKE, wake.latency_ns().max(1) as u64);
        }
        if cfg.fault_window == FaultWindow::Sigusr1 && SIGUSR1.swap(false, Ordering::SeqCst) {
            faults_on = !faults_on;
            eprintln!("lwr-sim: cycle {cycles}: injected faults {}", if faults_on { "on" } else { "off" });
        }
        let mut msr = robot.cycle(answer.as_ref().map(|(c, l)| (c, *l)));
        if let Some(p) = &mut pour {
            let moving = answer.as_ref().is_some_and(|(c, _)| c.krl.int[reblend_lwr::fri::MOVING_INT] == 1);
            p.step(cfg.params.sample_time, robot.joints(), moving);
        }
        // In CMD: the remote's command against the previous one or, entering CMD, against
        // the measured pose the robot held in MON.
        if msr.state == FriState::Cmd {
            let cmd: [f32; 7] = std::array::from_fn(|j| msr.cmd_jnt_pos[j] + msr.cmd_jnt_pos_fri_offset[j]);
            if let Some(p) = prev_cmd {
                for (a, b) in cmd.iter().zip(&p) {
                    max_cmd_step = max_cmd_step.max(f64::from((a - b).abs()));
                }
            }
            prev_cmd = Some(cmd);
        } else {
            prev_cmd = Some(msr.msr_jnt_pos);
        }
        if msr.quality != last_quality {
            eprintln!("lwr-sim: cycle {cycles}: quality {last_quality:?} → {:?}", msr.quality);
            last_quality = msr.quality;
        }
        if msr.state == FriState::Mon && last_state == FriState::Cmd {
            mon_pose = Some(*robot.joints());
            moved_after_mon = 0.0;
        }
        if let (Some(p), FriState::Mon) = (mon_pose, msr.state) {
            for (q, h) in robot.joints().iter().zip(&p) {
                moved_after_mon = moved_after_mon.max((q - h).abs());
            }
        }
        if msr.state != last_state {
            eprintln!(
                "lwr-sim: cycle {cycles}: {:?} → {:?} (quality {:?}, reason {:?})",
                last_state, msr.state, msr.quality, robot.mon_reason
            );
            if robot.mon_reason == reblend_sim::arm::MonReason::Limits
                && msr.state == FriState::Mon
                && let Some((j, step, allowed)) = robot.limit_detail
            {
                eprintln!("lwr-sim:   joint {j} commanded a step of {step:+.6} rad, {allowed:.6} allowed");
            }
            last_state = msr.state;
        }
        msr.krl.set_stamp(sys::monotonic_ns());
        msr.encode(&mut out);
        let sent = sys::monotonic_ns();
        link.send(&out);
        cycles += 1;
        answer = None;
        if let Some(server) = &outcomes {
            serve_outcomes(server, robot.joints(), cycles, cfg.params.sample_time, pour.as_mut());
        }
        // Collect the answer for one sample time after the measurement actually left
        // (ppoll: nanosecond timeouts; SO_RCVTIMEO would round up to the kernel tick).
        // From the send, not from the nominal deadline: a KRC's clock is exact, so when
        // this process wakes late that is the simulator's delay, and it must not shorten
        // the remote's window. The next measurement then leaves at once (the timer's
        // absolute deadlines catch up; a whole period late counts as missed).
        // Lockstep: the answer may take up to fri.lockstep_timeout of wall time.
        let deadline = match cfg.lockstep {
            Some(t) => sent + t.as_nanos() as u64,
            None => sent.max(wake.deadline_ns) + period_ns,
        };
        let spin_until = sent + cfg.spin_ns;
        while answer.is_none() {
            let Some(n) = link.try_recv(&mut buf) else {
                let now = sys::monotonic_ns();
                if now + 20_000 >= deadline {
                    break;
                }
                if now < spin_until {
                    std::hint::spin_loop(); // busy-wait: no wake-up latency for a prompt answer
                    continue;
                }
                // Woken or not, the checks above decide: a wake-up with nothing new (a
                // notification of a frame already read) waits on to the deadline.
                link.wait(deadline - now - 20_000);
                continue;
            };
            {
                match Cmd::decode(&buf[..n]) {
                    Ok(c) if c.header.refl_seq == robot.last_seq() && answer.is_none() => {
                        let now = sys::monotonic_ns();
                        let lat_ns = now - sent;
                        answers += 1;
                        hist.record(ANSWER_LATENCY, lat_ns);
                        if let Some(p) = prev_latency {
                            hist.record(ANSWER_JITTER, p.abs_diff(lat_ns));
                        }
                        // Setpoint → robot receipt, from the remote's send stamp (reblendd's).
                        if let Some(age) = c.krl.stamp_age_ns(now) {
                            hist.record(RECEIPT, age);
                        }
                        prev_latency = Some(lat_ns);
                        // In lockstep simulated time waits for the answer: it came at once.
                        let lat = if cfg.lockstep.is_some() { 0.0 } else { lat_ns as f64 * 1e-9 };
                        if !faults_on {
                            answer = Some((c, lat));
                        } else if rng.uniform() >= cfg.drop_rate {
                            answer = Some((c, lat + cfg.extra_latency));
                        } else {
                            dropped += 1;
                        }
                    }
                    Ok(_) => stale += 1,
                    Err(e) => robot.rejected.count(e),
                }
            }
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    let sim_s = cycles as f64 * cfg.params.sample_time;
    if cfg.lockstep.is_some() {
        eprintln!(
            "lwr-sim: lockstep: {sim_s:.3} s simulated in {wall_s:.3} s: {:.1}× real time",
            sim_s / wall_s.max(1e-9)
        );
    }
    let (cycles, answers) = (cycles - win_cycles, answers - win_answers);
    let rate = answers as f64 / cycles.max(1) as f64;
    if let SimLink::Udp { foreign, .. } = &link
        && *foreign > 0
    {
        eprintln!("lwr-sim: fri-udp: {foreign} datagrams from senders other than the remote dropped");
    }
    if let SimLink::Board(x) = &link {
        eprintln!(
            "lwr-sim: iceoryx2-board: writing slot {}, {} remote(s) heard from, {} notifications failed, {} foreign frames",
            x.slot, x.peers, x.notify_errors, x.foreign
        );
    }
    eprintln!(
        "lwr-sim: {cycles} cycles, {answers} answers (rate {rate:.4}), {stale} stale, {} rejected datagrams, final state {:?}",
        robot.rejected.total(),
        robot.state()
    );
    // The pouring world's stream: samples sent, and those reblendd took late (lockstep).
    let stream = match &pour {
        Some(p) => {
            eprintln!(
                "lwr-sim: pouring world: {} samples of cup B's position sent, {} not taken within {:?}, {} send errors",
                p.env_sent,
                p.env_late,
                p.env_wait.unwrap_or_default(),
                p.env_errors
            );
            format!(" env_sent {} env_late {}", p.env_sent, p.env_late)
        }
        None => String::new(),
    };
    println!(
        "answer_rate {rate:.6} cycles {cycles} answers {answers} dropped {dropped} rejected {} state {:?} reason {:?} moved_after_mon_rad {moved_after_mon:.6} max_cmd_step_rad {max_cmd_step:.6} sim_s {sim_s:.6} wall_s {wall_s:.6}{stream} joints {}",
        robot.rejected.total(),
        robot.state(),
        robot.mon_reason,
        robot.joints().iter().map(|q| format!("{q:.6}")).collect::<Vec<_>>().join(",")
    );
    if let Some(dir) = &cfg.stats_dir {
        hist.write(dir).map_err(|e| anyhow!(e))?;
    }
    Ok(())
}

/// The simulator's statistics \[ns\], by index; corrected ones for coordinated omission at
/// the sample time.
const WAKE: usize = 0;
const ANSWER_LATENCY: usize = 1;
const ANSWER_JITTER: usize = 2;
const RECEIPT: usize = 3;

fn histograms(period_ns: u64) -> HistogramSet {
    HistogramSet::new(
        period_ns,
        &[
            // The robot's own cycle wake-up, actual − scheduled (the clock master's loop).
            ("wake_latency", true),
            // Measurement sent → matching answer received (answers in time only).
            ("answer_latency", true),
            // |Δ| of consecutive answer latencies.
            ("answer_jitter", false),
            // The answer's send stamp → its receipt here ("setpoint → robot receipt").
            ("setpoint_receipt", true),
        ],
    )
}

static SIGUSR1: AtomicBool = AtomicBool::new(false);
static SIGUSR2: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigusr1(_: libc::c_int) {
    SIGUSR1.store(true, Ordering::SeqCst); // async-signal-safe: one atomic store
}

extern "C" fn on_sigusr2(_: libc::c_int) {
    SIGUSR2.store(true, Ordering::SeqCst);
}

fn install_handler(sig: libc::c_int, handler: extern "C" fn(libc::c_int)) {
    // SAFETY: the handlers only store to an atomic.
    unsafe { libc::signal(sig, handler as *const () as libc::sighandler_t) };
}

/// The simulator's end of the link: the same FRI bytes over UDP or iceoryx2.
enum SimLink {
    /// FRI-UDP: answers are taken from `remote` only; `foreign` counts datagrams from
    /// anyone else (dropped).
    Udp {
        sock: UdpSocket,
        remote: SocketAddr,
        foreign: u64,
    },
    Board(Box<reblend_ipc::board::BoardEnd>),
}

/// Opens the robot's blackboard ends, after cleaning what a crashed predecessor left.
fn open_board(instance: &str) -> Result<reblend_ipc::board::BoardEnd, String> {
    let cleaned = reblend_ipc::remove_stale_resources();
    if cleaned > 0 {
        eprintln!("lwr-sim: removed the stale iceoryx2 resources of {cleaned} dead node(s)");
    }
    reblend_ipc::board::BoardEnd::open(&format!("lwr-sim-{instance}-board"), instance, true)
}

type OutcomeServer =
    iceoryx2::port::server::Server<reblend_ipc::Iox, reblend_ipc::OutcomeRequest, (), reblend_ipc::Outcome, ()>;

/// The outcome service of this instance (`reblend/<instance>/robot/outcome`): clients ask
/// for the measured pose and its error to a target. Without it (another lwr-sim serves the
/// instance) the robot still runs, and says so.
fn open_outcomes(instance: &str) -> Option<(reblend_ipc::IoxNode, OutcomeServer)> {
    use reblend_ipc::{self as ipc, Open, ServiceNames};
    let cleaned = ipc::remove_stale_resources();
    if cleaned > 0 {
        eprintln!("lwr-sim: removed the stale iceoryx2 resources of {cleaned} dead node(s)");
    }
    let open = || -> Result<_, String> {
        let node = ipc::node(&format!("lwr-sim-outcome-{instance}-{}", std::process::id()))?;
        let service = ipc::outcome_service(&node, &ServiceNames::new(instance), Open::OrCreate)?;
        let server = service.server_builder().create().map_err(|e| format!("outcome server: {e:?}"))?;
        Ok((node, server))
    };
    match open() {
        Ok(s) => Some(s),
        Err(e) => {
            eprintln!("lwr-sim: no outcome service on instance '{instance}' ({e}); the robot runs without it");
            None
        }
    }
}

/// Answers every pending outcome request with the pose measured now (and the pouring
/// world's state, acting on it, if there is one).
fn serve_outcomes(
    server: &(reblend_ipc::IoxNode, OutcomeServer),
    joints: &[f64; 7],
    cycles: u64,
    sample_time: f64,
    mut pour: Option<&mut PourHost>,
) {
    while let Ok(Some(active)) = server.1.receive() {
        let req = *active.payload();
        let answer =
            reblend_sim::outcome::answer(&req, joints, cycles, sample_time, pour.as_deref_mut().map(|p| &mut p.world));
        if let Some(p) = pour.as_deref_mut()
            && answer.code == reblend_ipc::ReplyCode::Ok as u32
        {
            p.answered(req.task);
        }
        if let Ok(r) = active.loan_uninit() {
            let _ = r.write_payload(answer).send();
        }
    }
}

/// The pouring world of `--world pour`, its stream of cup B's position to reblendd and its
/// traces.
struct PourHost {
    world: reblend_sim::tasks::pour::World,
    instance: String,
    env: Option<reblend_client::EnvPublisher>,
    /// Keeps the publisher's node alive.
    daemon: Option<reblend_client::Daemon>,
    env_errors: u64,
    /// In lockstep: how long each sample waits for reblendd to take it (`world.lockstep_env_wait`).
    env_wait: Option<std::time::Duration>,
    /// reblendd's env-taken event, once connected (in lockstep).
    taken: Option<reblend_ipc::TakenListener>,
    /// Samples sent, and those reblendd did not take within `env_wait`.
    env_sent: u64,
    env_late: u64,
    trace_dir: Option<PathBuf>,
    trace: String,
    cycle: u64,
    /// A pour's go came, and its clock waits for the movement's first command.
    awaiting_motion: bool,
}

impl PourHost {
    fn new(instance: &str, seed: u64, trace_dir: Option<PathBuf>) -> Self {
        use reblend_sim::tasks::pour::{Scene, World};
        eprintln!(
            "lwr-sim: pouring world: cup A {} kg of corn on the flange, cup B on its line, a balance under it",
            reblend_sim::tasks::pour::INITIAL_MASS
        );
        let mut world = World::new(Scene::still(0.2, 1.1), seed);
        world.set_scene(Scene::still(0.2, 1.1));
        Self {
            world,
            instance: instance.into(),
            env: None,
            daemon: None,
            env_errors: 0,
            env_wait: None,
            taken: None,
            env_sent: 0,
            env_late: 0,
            trace_dir,
            trace: String::new(),
            cycle: 0,
            awaiting_motion: false,
        }
    }

    /// One robot cycle: the world moves on; every 100 ms of a running pour, cup B's
    /// position goes to reblendd. A pour's clock starts at the first command of the
    /// movement (`moving`: the command's [`reblend_lwr::fri::MOVING_INT`]), so the scene's
    /// times are the movement's, as in the in-process pour, whatever the client's requests
    /// between the go and the start took.
    fn step(&mut self, dt: f64, joints: &[f64; 7], moving: bool) {
        if !self.world.running() || (self.awaiting_motion && !moving) {
            return;
        }
        self.awaiting_motion = false;
        self.world.step(dt, joints);
        let every = (reblend_sim::tasks::pour::ENV_PERIOD / dt).round().max(1.0) as u64;
        if self.world.scene().stream && self.cycle.is_multiple_of(every) {
            self.send_env();
        }
        if self.trace_dir.is_some() && self.cycle.is_multiple_of((0.01 / dt).round().max(1.0) as u64) {
            let cup = reblend_sim::tasks::pour::cup_a_at(joints);
            let m = self.world.masses();
            self.trace += &format!(
                "{:.3}, {:.5}, {:.5}, {:.4}, {:.6}, {:.6}, {:.6}\n",
                self.world.time(),
                self.world.cup_b_x(),
                reblend_sim::tasks::pour::table_x(cup.spout),
                cup.tilt.to_degrees(),
                m.caught,
                m.spilled,
                self.world.balance_true()
            );
        }
        self.cycle += 1;
    }

    fn send_env(&mut self) {
        if self.env.is_none() {
            match reblend_client::Daemon::connect(&self.instance).and_then(|d| {
                let e = d.env_publisher()?;
                Ok((d, e))
            }) {
                Ok((d, e)) => {
                    if self.env_wait.is_some() {
                        match d.env_taken() {
                            Ok(t) => self.taken = Some(t),
                            Err(e) => eprintln!(
                                "lwr-sim: pouring world: reblendd announces no env-taken event ({e}): \
                                 in lockstep cup B's position may reach it late"
                            ),
                        }
                    }
                    (self.daemon, self.env) = (Some(d), Some(e));
                }
                Err(e) => {
                    if self.env_errors == 0 {
                        eprintln!("lwr-sim: pouring world: cannot send cup B's position to reblendd: {e}");
                    }
                    self.env_errors += 1;
                    return;
                }
            }
        }
        let q = self.world.q();
        let Some(env) = &mut self.env else { return };
        // In lockstep the next measurement waits until reblendd has the sample, so the tick
        // it starts applies it; otherwise reblendd's env thread would take it a wake-up
        // later, many lockstep ticks on a busy machine.
        let sent = match (&self.taken, self.env_wait) {
            (Some(t), Some(wait)) => env.send_taken(&q, t, wait).map(|taken| {
                if !taken {
                    if self.env_late < 10 {
                        eprintln!(
                            "lwr-sim: pouring world: pour {} at {:.1} s: reblendd took cup B's position no sooner than {wait:?}: it applies it late (counted)",
                            self.world.pours(),
                            self.world.time()
                        );
                    }
                    self.env_late += 1;
                }
            }),
            _ => env.send(&q),
        };
        match sent {
            Ok(()) => self.env_sent += 1,
            Err(e) => {
                if self.env_errors == 0 {
                    eprintln!("lwr-sim: pouring world: sending cup B's position: {e}");
                }
                self.env_errors += 1;
            }
        }
    }

    /// After an accepted outcome request: a new scene pauses, go starts a pour (and its
    /// trace), a reading writes the trace.
    fn answered(&mut self, task: u32) {
        use reblend_ipc::OutcomeTask;
        if task == OutcomeTask::PourGo as u32 {
            self.cycle = 0;
            self.awaiting_motion = true;
            self.trace = String::from("t, cup_b_x, spout_x, tilt_deg, caught, spilled, balance\n");
        } else if task == OutcomeTask::Pour as u32
            && let Some(dir) = &self.trace_dir
            && !self.trace.is_empty()
        {
            // The pour's number (its go's): the in-process pour with the same noise.
            let path = dir.join(format!("pour-{}.csv", self.world.pours()));
            if let Err(e) = std::fs::write(&path, &self.trace) {
                eprintln!("lwr-sim: writing {}: {e}", path.display());
            }
        }
    }
}

impl SimLink {
    fn describe(&self) -> String {
        match self {
            SimLink::Udp { sock, remote, .. } => format!(
                "fri-udp: measurements to {remote}, from {}",
                sock.local_addr().map_or("?".into(), |a| a.to_string())
            ),
            SimLink::Board(_) => "iceoryx2-board: FRI frames on blackboard entries".into(),
        }
    }

    /// Sends one measurement (a lost datagram is the remote's problem, as on the wire).
    fn send(&mut self, frame: &[u8]) {
        match self {
            SimLink::Udp { sock, remote, .. } => {
                let _ = sock.send_to(frame, *remote);
            }
            SimLink::Board(x) => x.send(frame),
        }
    }

    /// One pending answer, without waiting.
    fn try_recv(&mut self, buf: &mut [u8]) -> Option<usize> {
        match self {
            SimLink::Udp { sock, remote, foreign } => loop {
                match sock.recv_from(buf) {
                    Ok((n, from)) if from == *remote => return Some(n),
                    Ok(_) => *foreign += 1, // not the remote: dropped
                    Err(_) => return None,
                }
            },
            SimLink::Board(x) => x.try_recv(buf),
        }
    }

    /// Waits until an answer may be pending or `timeout_ns` passes (which of the two, the
    /// next `try_recv` tells).
    fn wait(&mut self, timeout_ns: u64) {
        use std::os::fd::AsRawFd;
        match self {
            SimLink::Udp { sock, .. } => _ = sys::wait_readable(sock.as_raw_fd(), timeout_ns),
            SimLink::Board(x) => _ = x.wait(timeout_ns),
        }
    }
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lwr-sim: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
