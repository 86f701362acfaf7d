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
use reblend_sim::host::{PourHost, SimLink, WorldHost, open_board, open_outcomes, serve_outcomes};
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
    /// manifest.toml) into this directory and exit. With --world pour-physics, the expert's
    /// motions on a grid of peak tilt × cup B's position are executed on the physics world
    /// (--kernels, the fill seeded by --pour-seed) and indexed by what they poured there:
    /// about a minute of CPU each, two at a time.
    #[arg(long)]
    write_pouring_demos: Option<PathBuf>,
    /// The world around the robot, "none", "pour", "pour-physics" or "reach-target"
    /// (overrides world.kind). "pour": cup A on the flange, cup B on a line on the table with
    /// a balance under it (reblend_sim::tasks::pour), driven through the outcome service;
    /// while a pour runs, lwr-sim sends cup B's position to reblendd as the environment
    /// state q = (m, x), seen through its camera (the `[camera]` table). "pour" computes the
    /// flow from a formula (the fast surrogate); "pour-physics" simulates 0.45 kg of maize
    /// kernels (about 1,600 grains of a discrete-element model: slower than real time on 2
    /// CPUs, so run it in lockstep). "reach-target": a table target moving on the path a client sets
    /// through the outcome service, streamed to reblendd the same way while the arm moves
    /// (reblend_sim::tasks::reach_target).
    #[arg(long, value_parser = ["none", "pour", "pour-physics", "reach-target"])]
    world: Option<String>,
    /// With --world pour or pour-physics: write each pour's trace (every 10 ms: time, cup B's x, the
    /// spout's x, tilt, caught, spilled, balance) into this directory as `pour-N.csv`, when
    /// the pour is read.
    #[arg(long)]
    pour_trace: Option<PathBuf>,
    /// The pouring world's balance-noise seed (overrides world.pour_seed): the k-th pour
    /// reads noise seeded seed + k, as reblend's in-process pouring task does.
    #[arg(long)]
    pour_seed: Option<u64>,
    /// With --world pour-physics: the kernels in cup A (overrides world.kernels; 10 to
    /// 5000). The default, about 1,600, is the world's 0.45 kg; fewer make a short,
    /// cheap pour for tests.
    #[arg(long)]
    kernels: Option<u64>,
}

fn run(args: Args) -> Result<()> {
    if let Some(dir) = &args.write_pouring_demos {
        let files = if args.world.as_deref() == Some("pour-physics") {
            let kernels = match args.kernels {
                Some(k) => config::kernel_count("--kernels", k).map_err(|e| anyhow!(e))?,
                None => reblend_sim::tasks::pour::physics::kernel_count(),
            };
            let seed = args.pour_seed.unwrap_or(1);
            reblend_sim::tasks::pour::physics_demos::write_physics_demos(dir, kernels, seed).map_err(|e| anyhow!(e))?
        } else {
            reblend_sim::tasks::pour::write_demos(dir).map_err(|e| anyhow!(e))?
        };
        println!("wrote {} files to {}", files.len(), dir.display());
        return Ok(());
    }
    if let Some(dir) = &args.write_reaching_demos {
        let files = reblend_sim::tasks::reach::write_demos(dir).map_err(|e| anyhow!(e))?;
        println!("wrote {} files to {}", files.len(), dir.display());
        return Ok(());
    }
    let cfg = settings(&args)?;
    if let Some(dir) = &cfg.stats_dir {
        // At start, so that a directory another user owns or can write in stops the
        // simulator before it runs (the write at the end checks it again).
        reblend_stats::prepare_dir(dir).map_err(|e| anyhow!(e))?;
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
    let link = open_link(&cfg, &args.instance, &stop)?;
    let outcomes = open_outcomes(&args.instance);
    let mut world = match cfg.world {
        config::WorldKind::None => None,
        config::WorldKind::Pour | config::WorldKind::PourPhysics => Some(WorldHost::Pour(PourHost::new(
            &args.instance,
            cfg.pour_seed,
            (cfg.world == config::WorldKind::PourPhysics)
                .then(|| cfg.kernels.unwrap_or_else(reblend_sim::tasks::pour::physics::kernel_count)),
            args.pour_trace.clone(),
            cfg.camera,
        ))),
        config::WorldKind::ReachTarget => {
            Some(WorldHost::Target(reblend_sim::stream::TargetHost::new(&args.instance, cfg.camera)))
        }
    };
    if let Some(w) = &mut world
        && cfg.lockstep.is_some()
        && !cfg.lockstep_env_wait.is_zero()
    {
        w.stream_mut().env_wait = Some(cfg.lockstep_env_wait);
    }
    if let Some(dir) = &args.pour_trace {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let setup = sys::RtSetup::apply(cfg.fifo_priority, cfg.fifo_priority.is_some(), cfg.cpu);
    for line in &setup.report {
        eprintln!("lwr-sim: realtime {line}");
    }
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
    let (h, i) = (cfg.params.handshake, cfg.params.handshake.krl_index());
    let ack = if h.ack.is_some() { format!(", acknowledged in $FRI_TO_INT[{i}]") } else { String::new() };
    eprintln!("lwr-sim: emulated KRL program: friStart on $FRI_FRM_INT[{i}] = {}, friStop on {}{ack}", h.cmd, h.mon);
    let end_cycles = args.seconds.map(|s| (s / cfg.params.sample_time).round() as u64);
    // The world's snapshots for viewers, at 50 Hz.
    let world_view =
        reblend_sim::view::WorldPublisher::open(&args.instance, (0.02 / cfg.params.sample_time).round() as u64);
    let mut sim = Sim::new(&cfg, link, outcomes, world, world_view);
    let started = std::time::Instant::now();
    while !stop.load(Ordering::SeqCst) && end_cycles.is_none_or(|n| sim.cycles < n) {
        sim.cycle();
    }
    sim.report(started.elapsed().as_secs_f64());
    if let Some(dir) = &cfg.stats_dir {
        sim.hist.write(dir).map_err(|e| anyhow!(e))?;
    }
    Ok(())
}

/// The configuration: the file's (or the defaults), with the command line's overrides.
fn settings(args: &Args) -> Result<config::Config> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading config {}", p.display()))?;
            config::from_toml(&text).map_err(|e| anyhow!("config {}: {e}", p.display()))?
        }
        None => config::config(Raw::default()).map_err(|e| anyhow!("built-in defaults: {e}"))?,
    };
    if let Some(r) = args.remote {
        cfg.remote = r;
        reblend_sim::config::check_fri_addresses(cfg.bind, cfg.remote).map_err(|e| anyhow!("--remote: {e}"))?;
    }
    if let Some(l) = &args.link {
        cfg.link = link_kind("--link", l).map_err(|e| anyhow!(e))?;
    }
    reblend_ipc::check_instance(&args.instance).map_err(|e| anyhow!("--instance: {e}"))?;
    if args.lockstep && cfg.lockstep.is_none() {
        cfg.lockstep = Some(cfg.lockstep_timeout);
    }
    if let Some(d) = &args.stats_dir {
        cfg.stats_dir = Some(d.clone());
    }
    if let Some(s) = args.seconds
        && !(s.is_finite() && s > 0.0)
    {
        bail!("--seconds must be positive");
    }
    if let Some(w) = &args.world {
        cfg.world = config::world_kind("--world", w).map_err(|e| anyhow!(e))?;
    }
    if let Some(s) = args.pour_seed {
        cfg.pour_seed = s;
    }
    if let Some(k) = args.kernels {
        cfg.kernels = Some(config::kernel_count("--kernels", k).map_err(|e| anyhow!(e))?);
    }
    if cfg.kernels.is_some() && cfg.world != config::WorldKind::PourPhysics {
        bail!("--kernels (world.kernels) needs the physics pouring world (--world pour-physics)");
    }
    if args.pour_trace.is_some() && !matches!(cfg.world, config::WorldKind::Pour | config::WorldKind::PourPhysics) {
        bail!("--pour-trace needs a pouring world (--world pour or pour-physics, or world.kind)");
    }
    Ok(cfg)
}

/// The robot's end of the configured link.
fn open_link(cfg: &config::Config, instance: &str, stop: &Arc<AtomicBool>) -> Result<SimLink> {
    Ok(match cfg.link {
        LinkKind::FriUdp => {
            let sock = UdpSocket::bind(cfg.bind).with_context(|| format!("binding {}", cfg.bind))?;
            sock.set_nonblocking(true).context("making the socket non-blocking")?;
            SimLink::Udp { sock, remote: cfg.remote, foreign: 0 }
        }
        LinkKind::Iceoryx2Board => {
            let end = open_board(instance).map_err(|e| anyhow!(e))?;
            let stop = stop.clone();
            // Before the real-time setup: the watch is no SCHED_FIFO thread.
            reblend_ipc::board::watch_for_older_builds("lwr-sim", instance, move || stop.load(Ordering::Relaxed));
            SimLink::Board(Box::new(end))
        }
    })
}

/// The simulator's loop state: the arm, its link and world, and what it counts.
struct Sim<'a> {
    cfg: &'a config::Config,
    link: SimLink,
    outcomes: Option<(reblend_ipc::IoxNode, reblend_sim::host::OutcomeServer)>,
    world: Option<WorldHost>,
    /// The world's snapshots for viewers.
    world_view: Option<reblend_sim::view::WorldPublisher>,
    period_ns: u64,
    robot: FriRobot,
    timer: DeadlineTimer,
    rng: Rng,
    buf: [u8; 2048],
    out: [u8; fri::MSR_SIZE],
    hist: HistogramSet,
    answer: Option<(Cmd, f64)>,
    last_state: FriState,
    cycles: u64,
    answers: u64,
    stale: u64,
    /// The measurement window (SIGUSR2 opens a new one): cycles and answers at its start.
    win_cycles: u64,
    win_answers: u64,
    prev_latency: Option<u64>,
    /// The remote's last command, and its largest step (a jump at a fault, reset, start or
    /// model swap shows here).
    prev_cmd: Option<[f32; 7]>,
    max_cmd_step: f64,
    last_quality: Quality,
    faults_on: bool,
    dropped: u64,
    /// The pose at the last CMD → MON drop, and the largest joint motion since (the hold
    /// check).
    mon_pose: Option<[f64; 7]>,
    moved_after_mon: f64,
    /// The injected drives-off window (`faults.drives_off_*`) and the answers during it.
    drives: reblend_sim::drives::DrivesFault,
    /// The last answer's motion flag ([`reblend_lwr::fri::MOVING_INT`]).
    was_moving: bool,
}

impl<'a> Sim<'a> {
    fn new(
        cfg: &'a config::Config,
        link: SimLink,
        outcomes: Option<(reblend_ipc::IoxNode, reblend_sim::host::OutcomeServer)>,
        world: Option<WorldHost>,
        world_view: Option<reblend_sim::view::WorldPublisher>,
    ) -> Self {
        let period_ns = (cfg.params.sample_time * 1e9).round() as u64;
        Self {
            cfg,
            link,
            outcomes,
            world,
            world_view,
            period_ns,
            robot: FriRobot::new(cfg.params.clone()),
            timer: DeadlineTimer::new(period_ns),
            rng: Rng::new(cfg.params.seed ^ 0x5eed),
            buf: [0u8; 2048],
            out: [0u8; fri::MSR_SIZE],
            hist: histograms(period_ns),
            answer: None,
            last_state: FriState::Off,
            cycles: 0,
            answers: 0,
            stale: 0,
            win_cycles: 0,
            win_answers: 0,
            prev_latency: None,
            prev_cmd: None,
            max_cmd_step: 0.0,
            last_quality: Quality::Unacceptable,
            faults_on: cfg.fault_window == FaultWindow::Always,
            dropped: 0,
            mon_pose: None,
            moved_after_mon: 0.0,
            drives: reblend_sim::drives::DrivesFault::new(cfg.drives_off, cfg.params.sample_time),
            was_moving: false,
        }
    }

    /// One sample time: wake, step the arm on the last answer, send the measurement, serve
    /// outcomes, collect the answer.
    fn cycle(&mut self) {
        let cfg = self.cfg;
        // Lockstep: no clock to wait for; the cycle starts when the last answer is in.
        let wake = if cfg.lockstep.is_some() {
            let now = sys::monotonic_ns();
            Wake { deadline_ns: now, woke_ns: now, missed: 0 }
        } else {
            self.timer.wait()
        };
        if SIGUSR2.swap(false, Ordering::SeqCst) {
            self.hist.reset();
            (self.win_cycles, self.win_answers, self.prev_latency) = (self.cycles, self.answers, None);
            eprintln!("lwr-sim: cycle {}: statistics reset (a new measurement window)", self.cycles);
        }
        if cfg.lockstep.is_none() {
            self.hist.record(WAKE, wake.latency_ns().max(1) as u64);
        }
        if cfg.fault_window == FaultWindow::Sigusr1 && SIGUSR1.swap(false, Ordering::SeqCst) {
            self.faults_on = !self.faults_on;
            eprintln!("lwr-sim: cycle {}: injected faults {}", self.cycles, if self.faults_on { "on" } else { "off" });
        }
        if let Some(on) = self.drives.before_cycle(self.answer.as_ref().map(|(c, _)| c), &mut self.robot) {
            eprintln!("lwr-sim: cycle {}: drives {} (injected)", self.cycles, if on { "on" } else { "off" });
        }
        // The KRL variable that flags a movement holds the last command's value, as a KRC's
        // $FRI_FRM_INT does: a cycle without an answer neither ends the movement (which
        // stopped the pouring world's clock for good) nor, on the next answer, starts a new
        // one (which restarted the measurement noise).
        let moving =
            self.answer.as_ref().map_or(self.was_moving, |(c, _)| c.krl.int[reblend_lwr::fri::MOVING_INT] == 1);
        if moving && !self.was_moving {
            // A movement starts: its measurements' noise from the seed and the start pose.
            self.robot.restart_noise();
        }
        self.was_moving = moving;
        let mut msr = self.robot.cycle(self.answer.as_ref().map(|(c, l)| (c, *l)));
        self.drives.after_cycle(&msr);
        if let Some(p) = &mut self.world {
            p.step(cfg.params.sample_time, self.robot.joints(), moving);
        }
        self.watch(&msr);
        msr.krl.set_stamp(sys::monotonic_ns());
        msr.encode(&mut self.out);
        let sent = sys::monotonic_ns();
        self.link.send(&self.out);
        self.cycles += 1;
        self.answer = None;
        if let Some(server) = &self.outcomes {
            serve_outcomes(server, self.robot.joints(), self.cycles, cfg.params.sample_time, self.world.as_mut());
        }
        if let Some(v) = &mut self.world_view {
            v.cycle(self.cycles, self.world.as_ref());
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
            None => sent.max(wake.deadline_ns) + self.period_ns,
        };
        self.collect_answer(sent, deadline);
    }

    /// What the measurement shows, logged and counted: the remote's command step in CMD,
    /// quality and state changes, the motion after a drop to MON.
    fn watch(&mut self, msr: &fri::Msr) {
        let cycles = self.cycles;
        // In CMD: the remote's command against the previous one or, entering CMD, against
        // the measured pose the robot held in MON.
        if msr.state == FriState::Cmd {
            let cmd: [f32; 7] = std::array::from_fn(|j| msr.cmd_jnt_pos[j] + msr.cmd_jnt_pos_fri_offset[j]);
            if let Some(p) = self.prev_cmd {
                for (a, b) in cmd.iter().zip(&p) {
                    self.max_cmd_step = self.max_cmd_step.max(f64::from((a - b).abs()));
                }
            }
            self.prev_cmd = Some(cmd);
        } else {
            self.prev_cmd = Some(msr.msr_jnt_pos);
        }
        if msr.quality != self.last_quality {
            eprintln!("lwr-sim: cycle {cycles}: quality {:?} → {:?}", self.last_quality, msr.quality);
            self.last_quality = msr.quality;
        }
        if let Some(e) = self.robot.krl_event() {
            eprintln!("lwr-sim: cycle {cycles}: KRL: {e}");
        }
        if msr.state == FriState::Mon && self.last_state == FriState::Cmd {
            self.mon_pose = Some(*self.robot.joints());
            self.moved_after_mon = 0.0;
        }
        if let (Some(p), FriState::Mon) = (self.mon_pose, msr.state) {
            for (q, h) in self.robot.joints().iter().zip(&p) {
                self.moved_after_mon = self.moved_after_mon.max((q - h).abs());
            }
        }
        if msr.state != self.last_state {
            let robot = &self.robot;
            eprintln!(
                "lwr-sim: cycle {cycles}: {:?} → {:?} (quality {:?}, reason {:?})",
                self.last_state, msr.state, msr.quality, robot.mon_reason
            );
            if robot.mon_reason == reblend_sim::arm::MonReason::Limits
                && msr.state == FriState::Mon
                && let Some((j, step, allowed)) = robot.limit_detail
            {
                eprintln!("lwr-sim:   joint {j} commanded a step of {step:+.6} rad, {allowed:.6} allowed");
            }
            self.last_state = msr.state;
        }
    }

    /// Waits for the answer to the measurement sent at `sent`, until `deadline`: spinning
    /// `realtime.spin` first, then sleeping on the link.
    fn collect_answer(&mut self, sent: u64, deadline: u64) {
        let spin_until = sent + self.cfg.spin_ns;
        while self.answer.is_none() {
            let Some(n) = self.link.try_recv(&mut self.buf) else {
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
                self.link.wait(deadline - now - 20_000);
                continue;
            };
            self.take_frame(n, sent);
        }
    }

    /// One frame from the remote: the answer to the last measurement (timed, and perhaps
    /// dropped or delayed by the injected faults), a stale one, or a rejected one.
    fn take_frame(&mut self, n: usize, sent: u64) {
        let cfg = self.cfg;
        match Cmd::decode(&self.buf[..n]) {
            Ok(c) if c.header.refl_seq == self.robot.last_seq() && self.answer.is_none() => {
                let now = sys::monotonic_ns();
                let lat_ns = now - sent;
                self.answers += 1;
                self.hist.record(ANSWER_LATENCY, lat_ns);
                if let Some(p) = self.prev_latency {
                    self.hist.record(ANSWER_JITTER, p.abs_diff(lat_ns));
                }
                // Setpoint → robot receipt, from the remote's send stamp (reblendd's).
                if let Some(age) = c.krl.stamp_age_ns(now) {
                    self.hist.record(RECEIPT, age);
                }
                self.prev_latency = Some(lat_ns);
                // In lockstep simulated time waits for the answer: it came at once.
                let lat = if cfg.lockstep.is_some() { 0.0 } else { lat_ns as f64 * 1e-9 };
                if !self.faults_on {
                    self.answer = Some((c, lat));
                } else if self.rng.uniform() >= cfg.drop_rate {
                    self.answer = Some((c, lat + cfg.extra_latency));
                } else {
                    self.dropped += 1;
                }
            }
            Ok(_) => self.stale += 1,
            Err(e) => self.robot.rejected.count(e),
        }
    }

    /// The run's summary: the log's lines, and the one line on stdout the harness and the
    /// tests parse.
    fn report(&self, wall_s: f64) {
        let (cfg, robot) = (self.cfg, &self.robot);
        let sim_s = self.cycles as f64 * cfg.params.sample_time;
        if cfg.lockstep.is_some() {
            eprintln!(
                "lwr-sim: lockstep: {sim_s:.3} s simulated in {wall_s:.3} s: {:.1}× real time",
                sim_s / wall_s.max(1e-9)
            );
        }
        let (cycles, answers) = (self.cycles - self.win_cycles, self.answers - self.win_answers);
        let rate = answers as f64 / cycles.max(1) as f64;
        if let SimLink::Udp { foreign, .. } = &self.link
            && *foreign > 0
        {
            eprintln!("lwr-sim: fri-udp: {foreign} datagrams from senders other than the remote dropped");
        }
        if let SimLink::Board(x) = &self.link {
            eprintln!(
                "lwr-sim: iceoryx2-board: writing slot {}, {} remote(s) heard from, {} notifications failed, {} foreign frames",
                x.slot, x.peers, x.notify_errors, x.foreign
            );
        }
        eprintln!(
            "lwr-sim: {cycles} cycles, {answers} answers (rate {rate:.4}), {} stale, {} rejected datagrams, final state {:?}",
            self.stale,
            robot.rejected.total(),
            robot.state()
        );
        // The world's stream: samples sent, and those reblendd took late (lockstep).
        let stream = match self.world.as_ref().map(WorldHost::stream) {
            Some(p) => {
                eprintln!("lwr-sim: {}", p.describe());
                format!(" env_sent {} env_late {}", p.env_sent, p.env_late)
            }
            None => String::new(),
        };
        let stream = stream + &self.drives.summary();
        println!(
            "answer_rate {rate:.6} cycles {cycles} answers {answers} dropped {} rejected {} state {:?} reason {:?} moved_after_mon_rad {:.6} max_cmd_step_rad {:.6} sim_s {sim_s:.6} wall_s {wall_s:.6}{stream} joints {}",
            self.dropped,
            robot.rejected.total(),
            robot.state(),
            robot.mon_reason,
            self.moved_after_mon,
            self.max_cmd_step,
            robot.joints().iter().map(|q| format!("{q:.6}")).collect::<Vec<_>>().join(",")
        );
    }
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

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lwr-sim: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
