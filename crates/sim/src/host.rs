//! What the lwr-sim process serves around the simulated arm: its end of the robot link
//! ([`SimLink`], FRI-UDP or the blackboard), the outcome service ([`serve_outcomes`]), and
//! the pouring world's host ([`PourHost`]: the world, its stream of cup B's position to
//! reblendd, its traces).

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

/// Answers every pending outcome request with the pose measured now (and the pouring
/// world's state, acting on it, if there is one).
pub fn serve_outcomes(
    server: &(reblend_ipc::IoxNode, OutcomeServer),
    joints: &[f64; 7],
    cycles: u64,
    sample_time: f64,
    mut pour: Option<&mut PourHost>,
) {
    while let Ok(Some(active)) = server.1.receive() {
        let req = *active.payload();
        let answer =
            crate::outcome::answer(&req, joints, cycles, sample_time, pour.as_deref_mut().map(|p| &mut p.world));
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
pub struct PourHost {
    /// The world.
    pub world: crate::tasks::pour::World,
    /// The instance whose env service gets cup B's position.
    pub instance: String,
    /// The env publisher, once reblendd is there.
    pub env: Option<reblend_client::EnvPublisher>,
    /// Keeps the publisher's node alive.
    pub daemon: Option<reblend_client::Daemon>,
    /// Env sends that failed.
    pub env_errors: u64,
    /// In lockstep: how long each sample waits for reblendd to take it (`world.lockstep_env_wait`).
    pub env_wait: Option<std::time::Duration>,
    /// reblendd's env-taken event, once connected (in lockstep).
    pub taken: Option<reblend_ipc::TakenListener>,
    /// Samples sent, and those reblendd did not take within `env_wait`.
    pub env_sent: u64,
    /// See `env_sent`.
    pub env_late: u64,
    /// Where each pour's trace goes (`--pour-trace`).
    pub trace_dir: Option<PathBuf>,
    /// The trace of the pour in progress (CSV).
    pub trace: String,
    /// Robot cycles since the world was made.
    pub cycle: u64,
    /// A pour's go came, and its clock waits for the movement's first command.
    pub awaiting_motion: bool,
}

impl PourHost {
    /// A pouring world for `instance` whose k-th pour reads balance noise seeded `seed + k`.
    pub fn new(instance: &str, seed: u64, trace_dir: Option<PathBuf>) -> Self {
        use crate::tasks::pour::{Scene, World};
        eprintln!(
            "lwr-sim: pouring world: cup A {} kg of corn on the flange, cup B on its line, a balance under it",
            crate::tasks::pour::INITIAL_MASS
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
    pub fn step(&mut self, dt: f64, joints: &[f64; 7], moving: bool) {
        if !self.world.running() || (self.awaiting_motion && !moving) {
            return;
        }
        self.awaiting_motion = false;
        self.world.step(dt, joints);
        let every = (crate::tasks::pour::ENV_PERIOD / dt).round().max(1.0) as u64;
        if self.world.scene().stream && self.cycle.is_multiple_of(every) {
            self.send_env();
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

    /// Sends cup B's position to reblendd (connecting first if need be).
    pub fn send_env(&mut self) {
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
    pub fn answered(&mut self, task: u32) {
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
