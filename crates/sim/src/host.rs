//! What the lwr-sim process serves around the simulated arm: its end of the robot link
//! ([`SimLink`], FRI-UDP or the blackboard), the outcome service ([`serve_outcomes`]), and
//! the worlds' hosts ([`WorldHost`]: the pouring world's [`PourHost`] — the world, its
//! stream of cup B's position to reblendd, its traces — or the moving table target).

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;

/// The simulator's end of the link: the same FRI bytes over UDP or iceoryx2.
pub enum SimLink {
    /// FRI-UDP: answers are taken from `remote` only; `foreign` counts datagrams from
    /// anyone else (dropped).
    Udp {
        /// The socket, bound to `fri.bind`.
        sock: UdpSocket,
        /// The remote (reblendd).
        remote: SocketAddr,
        /// Datagrams from others, dropped.
        foreign: u64,
    },
    /// Blackboard entries of the instance.
    Board(Box<reblend_ipc::board::BoardEnd>),
}

/// Opens the robot's blackboard ends, after cleaning what a crashed predecessor left.
pub fn open_board(instance: &str) -> Result<reblend_ipc::board::BoardEnd, String> {
    let cleaned = reblend_ipc::remove_stale_resources();
    if cleaned > 0 {
        eprintln!("lwr-sim: removed the stale iceoryx2 resources of {cleaned} dead node(s)");
    }
    reblend_ipc::board::BoardEnd::open(&format!("lwr-sim-{instance}-board"), instance, true)
}

/// The outcome service's server.
pub type OutcomeServer =
    iceoryx2::port::server::Server<reblend_ipc::Iox, reblend_ipc::OutcomeRequest, (), reblend_ipc::Outcome, ()>;

/// The outcome service of this instance (`reblend/<instance>/robot/outcome`): clients ask
/// for the measured pose and its error to a target. Without it (another lwr-sim serves the
/// instance) the robot still runs, and says so.
pub fn open_outcomes(instance: &str) -> Option<(reblend_ipc::IoxNode, OutcomeServer)> {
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

/// The world lwr-sim hosts around the arm (`world.kind`).
pub enum WorldHost {
    /// The pouring world.
    Pour(PourHost),
    /// The moving table target.
    Target(crate::stream::TargetHost),
}

impl WorldHost {
    /// One robot cycle of the world, the arm at `joints`, executing a movement if `moving`.
    pub fn step(&mut self, dt: f64, joints: &[f64; 7], moving: bool) {
        match self {
            WorldHost::Pour(p) => p.step(dt, joints, moving),
            WorldHost::Target(t) => t.step(dt, moving),
        }
    }

    /// Its stream of the state to reblendd.
    pub fn stream(&self) -> &crate::stream::EnvStream {
        match self {
            WorldHost::Pour(p) => &p.stream,
            WorldHost::Target(t) => &t.stream,
        }
    }

    /// See [`stream`](Self::stream).
    pub fn stream_mut(&mut self) -> &mut crate::stream::EnvStream {
        match self {
            WorldHost::Pour(p) => &mut p.stream,
            WorldHost::Target(t) => &mut t.stream,
        }
    }
}

/// Answers every pending outcome request with the pose measured now (and the world's
/// state, acting on it, if there is one).
pub fn serve_outcomes(
    server: &(reblend_ipc::IoxNode, OutcomeServer),
    joints: &[f64; 7],
    cycles: u64,
    sample_time: f64,
    mut world: Option<&mut WorldHost>,
) {
    while let Ok(Some(active)) = server.1.receive() {
        let req = *active.payload();
        let answer = match world.as_deref_mut() {
            Some(WorldHost::Target(t)) => crate::outcome::answer_target(&req, joints, cycles, sample_time, t),
            Some(WorldHost::Pour(p)) => crate::outcome::answer(&req, joints, cycles, sample_time, Some(&mut p.world)),
            None => crate::outcome::answer(&req, joints, cycles, sample_time, None),
        };
        if let Some(WorldHost::Pour(p)) = world.as_deref_mut()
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
pub struct PourHost {
    /// The world.
    pub world: crate::tasks::pour::PourWorld,
    /// The stream of `q = (m, x)` to reblendd: cup B's position `x` seen through the camera
    /// (the amount `m` is told, not seen), or exact every 100 ms.
    pub stream: crate::stream::EnvStream,
    /// Where each pour's trace goes (`--pour-trace`).
    pub trace_dir: Option<PathBuf>,
    /// The trace of the pour in progress (CSV).
    pub trace: String,
    /// Robot cycles since the world was made.
    pub cycle: u64,
    /// A pour's go came, and its clock waits for the movement's first command.
    pub awaiting_motion: bool,
    /// The pour's movement is under way.
    pub moved: bool,
    /// The pour's movement ended: its clock stands until the next go.
    pub ended: bool,
}

impl PourHost {
    /// A pouring world for `instance` (`physics`: the physics world with that many kernels,
    /// else the surrogate) whose k-th pour reads balance noise seeded `seed + k`,
    /// cup B seen through `camera` (its k-th pour's frames drawn from the camera's seed + k)
    /// or exact.
    pub fn new(
        instance: &str,
        seed: u64,
        physics: Option<usize>,
        trace_dir: Option<PathBuf>,
        camera: Option<crate::camera::CameraSpec>,
    ) -> Self {
        use crate::tasks::pour::{PourWorld, Scene, World, physics as phys};
        let how =
            if let Some(n) = physics { format!("{n} maize kernels (DEM)") } else { "the surrogate's formula".into() };
        eprintln!(
            "lwr-sim: pouring world ({how}): cup A {} kg of corn on the flange, cup B on its line, a balance under it; cup B's position {}",
            crate::tasks::pour::INITIAL_MASS,
            crate::stream::describe_camera(camera.as_ref())
        );
        let scene = Scene::still(0.2, 1.1);
        let mut world = if let Some(n) = physics {
            eprintln!("lwr-sim: settling cup A's fill (1 s of physics)…");
            let home = crate::tasks::pour::start_pose().unwrap_or(reblend_lwr::HOME_DEG.map(f64::to_radians));
            PourWorld::Physics(Box::new(phys::World::with_fill(scene, seed, &home, phys::settle_fill(seed, n))))
        } else {
            PourWorld::Surrogate(World::new(scene, seed))
        };
        world.set_scene(scene);
        Self {
            world,
            stream: crate::stream::EnvStream::new(instance, "pouring world: cup B's position", camera, &[false, true]),
            trace_dir,
            trace: String::new(),
            cycle: 0,
            awaiting_motion: false,
            moved: false,
            ended: false,
        }
    }

    /// One robot cycle: the world moves on; while a pour runs, cup B's position goes to
    /// reblendd (through the camera, at its rate; exact, every 100 ms). A pour's clock
    /// starts at the first command of the movement (`moving`: the command's
    /// [`reblend_lwr::fri::MOVING_INT`]), so the scene's times are the movement's, as in
    /// the in-process pour, whatever the client's requests between the go and the start
    /// took; it stops at the movement's end (the first command without the flag).
    pub fn step(&mut self, dt: f64, joints: &[f64; 7], moving: bool) {
        // Cup A follows the flange even while no pour runs (a pour's fill starts there).
        self.world.see(joints);
        if !self.world.running() || (self.awaiting_motion && !moving) {
            return;
        }
        if self.awaiting_motion {
            self.awaiting_motion = false;
            self.moved = true;
        } else if self.moved && !moving {
            // The movement ended (Done, or a stop): the pour's clock stops with it, so its
            // reading is the world at the movement's end however long the client takes to
            // ask (decision 58).
            self.moved = false;
            self.ended = true;
        }
        if self.ended {
            return;
        }
        self.world.step(dt, joints);
        if self.world.scene().stream {
            self.stream.cycle(self.cycle, dt, self.world.time(), &self.world.q());
        }
        if self.trace_dir.is_some() && self.cycle.is_multiple_of((0.01 / dt).round().max(1.0) as u64) {
            let cup = crate::tasks::pour::cup_a_at(joints);
            let m = self.world.masses();
            self.trace += &format!(
                "{:.3}, {:.5}, {:.5}, {:.4}, {:.6}, {:.6}, {:.6}\n",
                self.world.time(),
                self.world.cup_b_x(),
                crate::tasks::pour::table_x(cup.spout),
                cup.tilt.to_degrees(),
                m.caught,
                m.spilled,
                self.world.balance_true()
            );
        }
        self.cycle += 1;
    }

    /// After an accepted outcome request: a new scene pauses, go starts a pour (and its
    /// trace), a reading writes the trace.
    pub fn answered(&mut self, task: u32) {
        use reblend_ipc::OutcomeTask;
        if task == OutcomeTask::PourGo as u32 {
            self.cycle = 0;
            self.stream.restart(self.world.pours());
            self.awaiting_motion = true;
            (self.moved, self.ended) = (false, false);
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
    /// What the link is, for the start line of the log.
    pub fn describe(&self) -> String {
        match self {
            SimLink::Udp { sock, remote, .. } => format!(
                "fri-udp: measurements to {remote}, from {}",
                sock.local_addr().map_or("?".into(), |a| a.to_string())
            ),
            SimLink::Board(_) => "iceoryx2-board: FRI frames on blackboard entries".into(),
        }
    }

    /// Sends one measurement (a lost datagram is the remote's problem, as on the wire).
    pub fn send(&mut self, frame: &[u8]) {
        match self {
            SimLink::Udp { sock, remote, .. } => {
                let _ = sock.send_to(frame, *remote);
            }
            SimLink::Board(x) => x.send(frame),
        }
    }

    /// One pending answer, without waiting.
    pub fn try_recv(&mut self, buf: &mut [u8]) -> Option<usize> {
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
    pub fn wait(&mut self, timeout_ns: u64) {
        use std::os::fd::AsRawFd;
        match self {
            SimLink::Udp { sock, .. } => _ = reblend_sys::wait_readable(sock.as_raw_fd(), timeout_ns),
            SimLink::Board(x) => _ = x.wait(timeout_ns),
        }
    }
}
