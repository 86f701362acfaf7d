//! lwr-sim's environment publisher: what a task world sends reblendd as the environment
//! state `q` while the arm moves — through the camera ([`crate::camera`], the default), or
//! exactly every [`ENV_PERIOD`] (`camera.enabled = false`) — and the host of the moving
//! table target world (`world.kind = "reach-target"`).

use std::time::Duration;

use crate::camera::{Camera, CameraSpec};
use crate::tasks::pour::ENV_PERIOD;
use crate::tasks::reach_target::{TargetPath, World};

/// The stream of a world's state to reblendd: the connection (made at the first send), the
/// lockstep wait for reblendd to take each sample, the camera, and what it counted.
pub struct EnvStream {
    /// The instance whose env service gets the state.
    pub instance: String,
    /// What is streamed, for the log ("pouring world: cup B's position").
    pub what: &'static str,
    /// The env publisher, once reblendd is there.
    pub env: Option<reblend_client::EnvPublisher>,
    /// Keeps the publisher's node alive.
    pub daemon: Option<reblend_client::Daemon>,
    /// Sends that failed.
    pub env_errors: u64,
    /// In lockstep: how long each sample waits for reblendd to take it (`world.lockstep_env_wait`).
    pub env_wait: Option<Duration>,
    /// reblendd's env-taken event, once connected (in lockstep).
    pub taken: Option<reblend_ipc::TakenListener>,
    /// Samples sent, and those reblendd did not take within `env_wait`.
    pub env_sent: u64,
    /// See `env_sent`.
    pub env_late: u64,
    /// The camera the state is seen through (`None`: exactly, every [`ENV_PERIOD`]).
    pub camera: Option<Camera>,
}

impl EnvStream {
    /// A stream of `what` to `instance`, seen through a camera with `camera` (seeing the
    /// coordinates marked in `seen`) or, without one, exact.
    pub fn new(instance: &str, what: &'static str, camera: Option<CameraSpec>, seen: &[bool]) -> Self {
        Self {
            instance: instance.into(),
            what,
            env: None,
            daemon: None,
            env_errors: 0,
            env_wait: None,
            taken: None,
            env_sent: 0,
            env_late: 0,
            camera: camera.map(|c| Camera::new(c, seen)),
        }
    }

    /// A movement begins (the `k`-th): the camera's clock restarts, its frames drawn from
    /// its seed + `k`.
    pub fn restart(&mut self, k: u64) {
        if let Some(c) = &mut self.camera {
            c.restart(k);
        }
    }

    /// One robot cycle of a movement: `cycle` cycles of `dt` since it began, at time `t` on
    /// its clock, the true state `truth`. Through the camera, the frame it delivers now (if
    /// any) is sent; exact, the truth every [`ENV_PERIOD`].
    pub fn cycle(&mut self, cycle: u64, dt: f64, t: f64, truth: &[f64]) {
        match &mut self.camera {
            Some(c) => {
                if let Some(f) = c.step(t, truth) {
                    self.send(f.q(), t);
                }
            }
            None => {
                if cycle.is_multiple_of((ENV_PERIOD / dt).round().max(1.0) as u64) {
                    self.send(truth, t);
                }
            }
        }
    }

    /// Sends `q` to reblendd (connecting first if need be); `t` is the movement's time, for
    /// the log.
    pub fn send(&mut self, q: &[f64], t: f64) {
        if self.env.is_none() && !self.connect() {
            return;
        }
        let what = self.what;
        let Some(env) = &mut self.env else { return };
        // In lockstep the next measurement waits until reblendd has the sample, so the tick
        // it starts applies it; otherwise reblendd's env thread would take it a wake-up
        // later, many lockstep ticks on a busy machine.
        let sent = match (&self.taken, self.env_wait) {
            (Some(tk), Some(wait)) => env.send_taken(q, tk, wait).map(|taken| {
                if !taken {
                    if self.env_late < 10 {
                        eprintln!(
                            "lwr-sim: {what} at {t:.1} s: reblendd took it no sooner than {wait:?}: it applies it late (counted)"
                        );
                    }
                    self.env_late += 1;
                }
            }),
            _ => env.send(q),
        };
        match sent {
            Ok(()) => self.env_sent += 1,
            Err(e) => {
                if self.env_errors == 0 {
                    eprintln!("lwr-sim: {what}: sending: {e}");
                }
                self.env_errors += 1;
            }
        }
    }

    fn connect(&mut self) -> bool {
        let what = self.what;
        match reblend_client::Daemon::connect(&self.instance).and_then(|d| {
            let e = d.env_publisher()?;
            Ok((d, e))
        }) {
            Ok((d, e)) => {
                if self.env_wait.is_some() {
                    match d.env_taken() {
                        Ok(t) => self.taken = Some(t),
                        Err(e) => eprintln!(
                            "lwr-sim: {what}: reblendd announces no env-taken event ({e}): in lockstep the state may reach it late"
                        ),
                    }
                }
                (self.daemon, self.env) = (Some(d), Some(e));
                true
            }
            Err(e) => {
                if self.env_errors == 0 {
                    eprintln!("lwr-sim: {what}: cannot send it to reblendd: {e}");
                }
                self.env_errors += 1;
                false
            }
        }
    }

    /// What the stream did, for the log.
    pub fn describe(&self) -> String {
        let camera = match &self.camera {
            Some(c) => {
                format!("; the camera captured {} frames, dropped {}, delivered {}", c.captured, c.dropped, c.delivered)
            }
            None => String::new(),
        };
        format!(
            "{}: {} samples sent, {} not taken within {:?}, {} send errors{camera}",
            self.what,
            self.env_sent,
            self.env_late,
            self.env_wait.unwrap_or_default(),
            self.env_errors
        )
    }
}

/// How a stream sees the state, for the start line of the log.
pub fn describe_camera(spec: Option<&CameraSpec>) -> String {
    match spec {
        Some(c) => format!(
            "seen through a camera: {} Hz, {} mm noise, {} ms late, {} % of frames dropped, seed {}",
            c.rate_hz,
            c.noise_m * 1e3,
            c.latency_s * 1e3,
            c.drop_rate * 100.0,
            c.seed
        ),
        None => format!("sent exactly every {} ms (camera.enabled = false)", ENV_PERIOD * 1e3),
    }
}

/// The moving table target of `--world reach-target`: the world, and its stream of the
/// target to reblendd while the arm moves.
pub struct TargetHost {
    /// The world.
    pub world: World,
    /// The stream.
    pub stream: EnvStream,
    /// Cycles of the movement so far.
    pub cycle: u64,
}

impl TargetHost {
    /// The world for `instance`, its target seen through `camera` (both coordinates) or
    /// exact.
    pub fn new(instance: &str, camera: Option<CameraSpec>) -> Self {
        eprintln!(
            "lwr-sim: reach-target world: a table target moving on the path a client sets, {}",
            describe_camera(camera.as_ref())
        );
        Self {
            world: World::new(),
            stream: EnvStream::new(instance, "reach-target world: the target", camera, &[true, true]),
            cycle: 0,
        }
    }

    /// A client set `path` (already validated): its clock waits for the movement, and the
    /// camera restarts for it.
    pub fn set_path(&mut self, path: TargetPath) {
        self.world.set_path(path);
        self.stream.restart(self.world.runs());
        self.cycle = 0;
    }

    /// One robot cycle: while the arm executes a movement (`moving`: the command's
    /// [`reblend_lwr::fri::MOVING_INT`]) on an armed path, the path's clock runs and its
    /// target goes to reblendd. Between movements nothing is sent (the client homes the
    /// arm at a state of its own) and the clock stands.
    pub fn step(&mut self, dt: f64, moving: bool) {
        if !self.world.armed() || !moving {
            return;
        }
        let (t, q) = (self.world.time(), self.world.q());
        self.stream.cycle(self.cycle, dt, t, &q);
        self.world.step(dt);
        self.cycle += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host::PourHost;
    use crate::tasks::pour::{Scene, start_pose};

    /// A pour of `seconds` on a world whose stream goes nowhere (no reblendd on the
    /// instance): every send is one failed connection, so the errors count the sends.
    fn sends(camera: Option<CameraSpec>, seconds: f64) -> u64 {
        let instance = format!("camera-unit-{}-{}", std::process::id(), camera.is_some());
        let mut host = PourHost::new(&instance, 1, None, None, camera);
        host.world.set_scene(Scene::moving(0.2, 0.9, 1.3, 0.0, 0.1));
        host.world.go();
        host.answered(reblend_ipc::OutcomeTask::PourGo as u32);
        let joints = start_pose().unwrap();
        host.step(1e-3, &joints, false);
        assert_eq!((host.world.time(), host.stream.env_errors), (0.0, 0), "the clock waits for the movement");
        for _ in 0..(seconds * 1000.0).round() as u64 {
            host.step(1e-3, &joints, true);
        }
        assert_eq!(host.stream.env_sent, 0);
        host.stream.env_errors
    }

    #[test]
    fn the_pouring_world_streams_at_the_cameras_rate_and_exactly_every_100_ms_without_it() {
        assert_eq!(sends(None, 2.0), 20);
        let camera = CameraSpec { rate_hz: 25.0, latency_s: 0.1, drop_rate: 0.0, ..CameraSpec::DEFAULT };
        // 50 frames captured in 2 s, the last 0.1 s of them still in flight.
        assert_eq!(sends(Some(camera), 2.0), 48);
    }
}
