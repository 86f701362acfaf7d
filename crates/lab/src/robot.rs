//! Executing roll-outs on the robot through reblendd: the outcome service of the robot
//! (lwr-sim's `robot/outcome`), and [`Executor`], which runs one movement from the start
//! pose to Done and reads its outcome — what online learning and the executed evaluation
//! are made of.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use reblend_client::{
    ClientError, Daemon, EnvPublisher, RECOVER_HOLD, RECOVER_HOLD_TICKS, fault_within, node_name, rejection,
    state_name, state_q,
};
use reblend_ipc::{
    self as ipc, ControllerState, FaultCode, Iox, Open, Outcome, OutcomeRequest, OutcomeTask, ReplyCode, ServiceNames,
};
use reblend_maths::metric::Metric;
use reblend_sim::tasks::pour::Scene;

/// How long an outcome request waits for lwr-sim's answer.
pub const OUTCOME_TIMEOUT: Duration = Duration::from_secs(3);

/// A connection to the robot's outcome service.
pub struct RobotOutcomes {
    instance: String,
    _node: iceoryx2::node::Node<Iox>,
    client: iceoryx2::port::client::Client<Iox, OutcomeRequest, (), Outcome, ()>,
}

impl RobotOutcomes {
    /// Opens `instance`'s outcome service (lwr-sim serves it).
    pub fn connect(instance: &str) -> Result<Self, ClientError> {
        ipc::check_instance(instance).map_err(|e| ClientError::BadArgument(format!("--instance: {e}")))?;
        let node = ipc::node(&node_name("outcome")).map_err(ClientError::Ipc)?;
        let service = ipc::outcome_service(&node, &ServiceNames::new(instance), Open::Existing).map_err(|_| {
            ClientError::Ipc(format!(
                "no robot serves outcomes on instance '{instance}' (start `lwr-sim --instance {instance}`)"
            ))
        })?;
        let client = service
            .client_builder()
            .backpressure_strategy(iceoryx2::prelude::BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ClientError::Ipc(format!("outcome client: {e:?}")))?;
        Ok(Self { instance: instance.into(), _node: node, client })
    }

    /// The robot's measured pose now and its error to `task`'s target at `q`. Resends
    /// like the command client (the first request may be dropped while the response
    /// connection is not up yet); requests are idempotent.
    pub fn outcome(&self, task: OutcomeTask, q: &[f64]) -> Result<Outcome, ClientError> {
        let req = OutcomeRequest::new(task, q);
        // Awake time, as the command client counts it: a stalled host is not lwr-sim's silence.
        let mut clock = reblend_client::AwakeClock::start();
        while clock.waited() < OUTCOME_TIMEOUT {
            let pending = self
                .client
                .send_copy(req)
                .map_err(|e| ClientError::Ipc(format!("sending the outcome request: {e:?}")))?;
            let resend = clock.waited() + reblend_client::RESEND_AFTER;
            loop {
                match pending.receive() {
                    Ok(Some(r)) => {
                        let o = *r.payload();
                        if o.code != ReplyCode::Ok as u32 {
                            return Err(ClientError::BadArgument(format!(
                                "lwr-sim refused the outcome request: {}",
                                o.message.get().unwrap_or("(unreadable)")
                            )));
                        }
                        return Ok(o);
                    }
                    Ok(None) => {}
                    Err(e) => return Err(ClientError::Ipc(format!("receiving the outcome: {e:?}"))),
                }
                // Counted after the receive: the first look after a stall is at the reply.
                if clock.tick() >= resend.min(OUTCOME_TIMEOUT) {
                    break;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
        }
        Err(ClientError::Ipc(format!(
            "lwr-sim on instance '{}' did not answer the outcome request within {} s",
            self.instance,
            OUTCOME_TIMEOUT.as_secs_f64()
        )))
    }
}

/// One executed movement.
#[derive(Debug, Clone, Copy)]
pub struct Execution {
    /// What the robot measured when the daemon reported Done.
    pub outcome: Outcome,
    /// Daemon ticks from start to Done.
    pub ticks: u64,
    /// Ticks the limiter changed a moving setpoint (homing and movement).
    pub limited_ticks: u64,
    /// Wall time of the whole roll-out, homing included \[s\].
    pub wall_s: f64,
}

/// The daemon's state at one poll during a pour.
#[derive(Debug, Clone, Copy)]
pub struct WeightSample {
    /// Ticks since the start.
    pub tick: u64,
    /// The environment state applied.
    pub q: [f64; 2],
    /// The entries with the largest weights.
    pub top_index: [u32; ipc::TOP_WEIGHTS],
    /// Their weights.
    pub top_weight: [f64; ipc::TOP_WEIGHTS],
}

/// One executed pour.
#[derive(Debug, Clone)]
pub struct PourExecution {
    /// The movement.
    pub execution: Execution,
    /// The balance and where the corn is, read at Done.
    pub reading: ipc::PourReading,
    /// The daemon's weights over the pour (with `watch`).
    pub weights: Vec<WeightSample>,
}

/// Runs roll-outs on the robot through reblendd: home, set the state and the metric, start,
/// wait for Done, read the outcome.
pub struct Executor {
    daemon: Daemon,
    env: EnvPublisher,
    outcomes: RobotOutcomes,
    /// The loaded model's `α_m`: metrics with another `α_m` are sent as `√(α/α_model) Z`.
    alpha_model: f64,
    /// Longest wall time one phase (homing, the movement) may take.
    pub phase_timeout: Duration,
    /// Set (by a Ctrl-C handler, say): the wait in progress stops the arm and fails with
    /// [`ClientError::Interrupted`] at its next poll.
    pub stop: Option<std::sync::Arc<AtomicBool>>,
    /// Wait for the arm to come to rest before each start and, reaching, before the outcome
    /// (its true joints on the daemon's setpoint as sent, at two measurements of different
    /// cycles): a pool's robots do, so every roll-out is self-contained (decision 58). Off,
    /// the outcome is the pose when the poll saw Done.
    pub at_rest: bool,
    /// Pours completed: the next is numbered one past (the robot draws its balance's noise
    /// from the number, so a pour executed again after a failure reads the same noise).
    pours: u64,
}

/// How often the executor polls the daemon's state.
const POLL: Duration = Duration::from_millis(1);

/// The longest pause between two resets of [`Executor::recover`] (it starts at 20 ms and
/// doubles), so a long stall costs a few resets, not hundreds.
const RECOVER_PAUSE_MAX: Duration = Duration::from_millis(500);

/// How long [`Executor::recover`] waits for a lost link to come back (a robot that is gone
/// for good fails after it, not after the whole phase timeout).
pub const RECOVER_TIMEOUT: Duration = Duration::from_secs(30);

impl Executor {
    /// Connects to the daemon and the robot of `instance`. `alpha_model` is the `α_m` of the
    /// model the daemon has loaded (the model file's).
    pub fn connect(instance: &str, alpha_model: f64) -> Result<Self, ClientError> {
        if !(alpha_model.is_finite() && alpha_model > 0.0) {
            return Err(ClientError::BadArgument(format!("α_m of the model must be positive, got {alpha_model}")));
        }
        let daemon = Daemon::connect(instance)?;
        let env = daemon.env_publisher()?;
        // A robot started a moment ago may not serve outcomes yet: give it a few seconds.
        let deadline = Instant::now() + Duration::from_secs(5);
        let outcomes = loop {
            match RobotOutcomes::connect(instance) {
                Ok(o) => break o,
                Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
                Err(e) => return Err(e),
            }
        };
        Ok(Self {
            daemon,
            env,
            outcomes,
            alpha_model,
            phase_timeout: Duration::from_secs(300),
            stop: None,
            at_rest: false,
            pours: 0,
        })
    }

    /// The daemon connection.
    pub fn daemon(&self) -> &Daemon {
        &self.daemon
    }

    /// The pours this executor completed: the last one's number (see
    /// [`execute_pour`](Self::execute_pour)), and so the robot's trace name for it.
    pub fn pours(&self) -> u64 {
        self.pours
    }

    /// Numbers the next pour `number` (from 1): the robot draws its balance's noise from
    /// the number, so a pool's robots pour the `k`-th pour of a run with the same noise
    /// whichever of them pours it.
    pub fn set_pour_number(&mut self, number: u64) {
        self.pours = number.saturating_sub(1);
    }

    /// The robot's outcome service.
    pub fn outcomes(&self) -> &RobotOutcomes {
        &self.outcomes
    }

    /// Waits until `done` holds for the daemon's telemetry; a fault, or the timeout, fails.
    fn wait_for(&self, what: &str, done: impl Fn(&ipc::Telemetry) -> bool) -> Result<ipc::Telemetry, ClientError> {
        self.wait_watching(what, done, |_| {})
    }

    /// As [`wait_for`](Self::wait_for), showing `watch` every status read.
    fn wait_watching(
        &self,
        what: &str,
        done: impl Fn(&ipc::Telemetry) -> bool,
        mut watch: impl FnMut(&ipc::Telemetry),
    ) -> Result<ipc::Telemetry, ClientError> {
        let deadline = Instant::now() + self.phase_timeout;
        loop {
            self.check_stop(what)?;
            let t = self.daemon.status()?;
            watch(&t);
            if done(&t) {
                return Ok(t);
            }
            if ControllerState::from_code(t.state) == Some(ControllerState::Fault) {
                return Err(ClientError::Faulted { during: what.into(), cause: t.last_fault.describe() });
            }
            if Instant::now() > deadline {
                return Err(ClientError::BadArgument(format!(
                    "{what}: not finished after {} s (daemon state {})",
                    self.phase_timeout.as_secs_f64(),
                    state_name(&t)
                )));
            }
            std::thread::sleep(POLL);
        }
    }

    /// Fails with [`ClientError::Interrupted`] once [`stop`](Self::stop) is set, after
    /// telling the daemon to stop (decelerate to a hold).
    fn check_stop(&self, what: &str) -> Result<(), ClientError> {
        if !self.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst)) {
            return Ok(());
        }
        let stopped = match self.daemon.stop() {
            Ok(m) => format!("the daemon was told to stop ({m})"),
            Err(e) => format!("telling the daemon to stop failed: {e}"),
        };
        Err(ClientError::Interrupted { during: what.into(), stopped })
    }

    /// Brings the daemon out of Fault and waits until the robot link holds: resets, and
    /// if the daemon faults again within [`RECOVER_HOLD`] because the link is still down
    /// (a robot that is stalled: no measurement, or an I/O error), pauses and resets again,
    /// for up to [`RECOVER_TIMEOUT`] (or [`phase_timeout`](Self::phase_timeout), if
    /// shorter). A daemon not in Fault is only watched for the hold. Any other fault after
    /// a reset (a non-finite measurement, say) fails at once, as does `stop` set. Returns
    /// the resets it took; fails with the last fault's cause.
    pub fn recover(&mut self, stop: &AtomicBool) -> Result<u32, ClientError> {
        let t0 = Instant::now();
        let budget = RECOVER_TIMEOUT.min(self.phase_timeout);
        let mut pause = Duration::from_millis(20);
        let mut resets = 0;
        loop {
            if ControllerState::from_code(self.daemon.status()?.state) == Some(ControllerState::Fault) {
                self.daemon.reset()?;
                resets += 1;
            }
            let fault = fault_within(&self.daemon, RECOVER_HOLD, stop)?;
            let why = if stop.load(Ordering::SeqCst) {
                "interrupted".to_string()
            } else if let Some(f) = fault {
                let link_down = matches!(FaultCode::from_code(f.code), Some(FaultCode::RobotLost | FaultCode::LinkIo));
                if !link_down {
                    "the fault is not the link's".to_string()
                } else if t0.elapsed() + pause > budget {
                    format!(
                        "it did not hold for {} s and {RECOVER_HOLD_TICKS} ticks within {} s",
                        RECOVER_HOLD.as_secs_f64(),
                        budget.as_secs_f64()
                    )
                } else {
                    std::thread::sleep(pause);
                    pause = (pause * 2).min(RECOVER_PAUSE_MAX);
                    continue;
                }
            } else {
                return Ok(resets);
            };
            let cause = fault.map_or_else(|| "none".to_string(), |f| f.describe());
            return Err(ClientError::Faulted {
                during: format!(
                    "waiting for the robot link after {resets} resets in {:.1} s ({why})",
                    t0.elapsed().as_secs_f64()
                ),
                cause,
            });
        }
    }

    /// After a call the daemon did not answer (a daemon stopped for seconds, a host that
    /// starved it): brings it to rest and out of Fault, so a roll-out can be executed
    /// again. A movement or homing still in progress is stopped (braked to a hold) and
    /// waited for; then [`recover`](Self::recover). Fails if the daemon still does not
    /// answer, or does not come to rest within the phase timeout.
    pub fn settle(&mut self, stop: &AtomicBool) -> Result<u32, ClientError> {
        let moving = |t: &ipc::Telemetry| {
            matches!(
                ControllerState::from_code(t.state),
                Some(ControllerState::Running | ControllerState::Homing | ControllerState::Stopping)
            )
        };
        // The unanswered request (and its resends) may still wait in the daemon's queue,
        // and the daemon serves one batch of what is queued in a rotating order: a start
        // served after this status would set the arm moving behind our back. Requests
        // are taken in batches and answered before the next batch is taken, and this
        // client sent the old ones before the first status: so the first status is
        // answered in their batch or a later one, and the second is in a later batch
        // still, after they were served.
        self.daemon.status()?;
        let t = self.daemon.status()?;
        if matches!(ControllerState::from_code(t.state), Some(ControllerState::Running | ControllerState::Homing)) {
            match self.daemon.stop() {
                // It may have reached its end between the status and the stop.
                Ok(_) | Err(ClientError::Refused { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        if moving(&t) {
            // A fault on the way is for recover to clear: it ends this wait too.
            let fault = |t: &ipc::Telemetry| ControllerState::from_code(t.state) == Some(ControllerState::Fault);
            self.wait_for("coming to rest", |t| !moving(t) || fault(t))?;
        }
        self.recover(stop)
    }

    /// Brings the arm to the blend's start pose at `q` and waits for Ready. A robot not in
    /// command mode yet (FRI grants it after a run of good cycles) is waited for.
    pub fn home(&mut self, q: &[f64]) -> Result<(), ClientError> {
        self.set_state(q)?;
        let deadline = Instant::now() + self.phase_timeout;
        loop {
            self.check_stop("waiting for command mode to home")?;
            match self.daemon.home() {
                Ok(_) => break,
                Err(ClientError::Refused { message, .. })
                    if message.contains("command mode") && Instant::now() < deadline =>
                {
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => return Err(e),
            }
        }
        self.wait_for("homing", |t| ControllerState::from_code(t.state) == Some(ControllerState::Ready))?;
        Ok(())
    }

    /// Waits until the arm is at rest on the daemon's command (lwr-sim's arm comes to rest
    /// exactly: `reblend_sim::arm::REST_Q`): its true joints equal the setpoint as sent
    /// (f32), at two measurements of different cycles. From rest a movement depends only
    /// on its command, not on what the arm did before, whatever robot it is (decision 58).
    fn settle_arm(&self, what: &str) -> Result<(), ClientError> {
        let deadline = Instant::now() + self.phase_timeout;
        let mut since: Option<u64> = None;
        loop {
            self.check_stop(what)?;
            let t = self.daemon.status()?;
            if ControllerState::from_code(t.state) == Some(ControllerState::Fault) {
                return Err(ClientError::Faulted { during: what.into(), cause: t.last_fault.describe() });
            }
            let o = self.outcomes.outcome(OutcomeTask::Pose, &[])?;
            let dofs = (t.dofs as usize).min(o.joints.len());
            let on = (0..dofs).all(|j| o.joints[j] == f64::from(t.setpoint[j] as f32));
            match (on, since) {
                (true, Some(c)) if o.cycles > c => return Ok(()),
                (true, None) => since = Some(o.cycles),
                (true, Some(_)) => {}
                (false, _) => since = None,
            }
            if Instant::now() > deadline {
                return Err(ClientError::BadArgument(format!(
                    "{what}: the arm did not come to rest on the command within {} s",
                    self.phase_timeout.as_secs_f64()
                )));
            }
            std::thread::sleep(POLL);
        }
    }

    /// Sends `q` and waits until the daemon applied it; fails at once if it rejected it
    /// (a wrong dimension, a state outside the model's `q_bounds`).
    fn set_state(&mut self, q: &[f64]) -> Result<(), ClientError> {
        let rejected = self.daemon.status()?.env_rejected;
        self.env.send(q)?;
        let want: Vec<f64> = q.to_vec();
        let t = self.wait_for("applying the state", |t| state_q(t) == want.as_slice() || t.env_rejected > rejected)?;
        if state_q(&t) != want.as_slice() {
            let why = rejection(&t, q.len());
            return Err(ClientError::BadArgument(format!("the daemon rejected the state {q:?}: {why}")));
        }
        Ok(())
    }

    /// One roll-out: home, state `q`, `metric` with `alpha_m`, start, Done, the outcome of
    /// `task` at `q` (with [`at_rest`](Self::at_rest), the arm at rest before the start
    /// and before the outcome).
    pub fn execute(
        &mut self,
        task: OutcomeTask,
        q: &[f64],
        metric: &Metric,
        alpha_m: f64,
    ) -> Result<Execution, ClientError> {
        self.execute_seen(task, q, q, metric, alpha_m)
    }

    /// As [`execute`](Self::execute) with the daemon given `seen` (the state as a camera
    /// saw it) while the outcome is scored at the true `q`.
    pub fn execute_seen(
        &mut self,
        task: OutcomeTask,
        q: &[f64],
        seen: &[f64],
        metric: &Metric,
        alpha_m: f64,
    ) -> Result<Execution, ClientError> {
        if !(alpha_m.is_finite() && alpha_m > 0.0) {
            return Err(ClientError::BadArgument(format!("α_m must be positive, got {alpha_m}")));
        }
        let t0 = Instant::now();
        let before = self.daemon.status()?;
        self.home(seen)?;
        if self.at_rest {
            self.settle_arm("coming to rest at the start")?;
        }
        self.send_metric(metric, alpha_m)?;
        let started = self.daemon.status()?.tick;
        self.daemon.start()?;
        let done =
            self.wait_for("executing", |t| ControllerState::from_code(t.state) == Some(ControllerState::Done))?;
        // Scored at rest on the final command: the pose the movement ends in, the same
        // however many cycles the client took to ask.
        if self.at_rest {
            self.settle_arm("coming to rest after Done")?;
        }
        let outcome = self.outcomes.outcome(task, q)?;
        Ok(Execution {
            outcome,
            ticks: done.tick.saturating_sub(started),
            limited_ticks: done.limited_ticks.saturating_sub(before.limited_ticks),
            wall_s: t0.elapsed().as_secs_f64(),
        })
    }

    /// One pour on a robot with a pouring world (`lwr-sim --world pour`): set up `scene`
    /// (the world pauses), home at its first state, send `metric` with `alpha_m`, start the
    /// pour (its clock and lwr-sim's stream of cup B's position wait for the movement), start
    /// the movement, wait for Done, read the balance. With `watch`, the daemon's state
    /// (tick, q, top weights) is kept at every poll.
    ///
    /// The pours this executor completes are numbered 1, 2, … and the robot draws the
    /// balance's noise from the number ([`reblend_sim::tasks::pour::World::go_numbered`]): a pour
    /// that failed and is executed again keeps its number, and so the noise of its first
    /// attempt and of the in-process `k`-th pour.
    pub fn execute_pour(
        &mut self,
        scene: &Scene,
        metric: &Metric,
        alpha_m: f64,
        watch: bool,
    ) -> Result<PourExecution, ClientError> {
        self.pour_inner(scene, None, metric, alpha_m, watch, &mut |_| {})
    }

    /// As [`execute_pour`](Self::execute_pour), showing `show` the daemon's telemetry at
    /// every poll of the movement (a live display).
    pub fn execute_pour_showing(
        &mut self,
        scene: &Scene,
        metric: &Metric,
        alpha_m: f64,
        show: &mut dyn FnMut(&ipc::Telemetry),
    ) -> Result<PourExecution, ClientError> {
        self.pour_inner(scene, None, metric, alpha_m, true, show)
    }

    /// As [`execute_pour`](Self::execute_pour) with the daemon's state held at `q` (the
    /// scene should not stream): one entry's trajectory, say, poured where the scene puts
    /// cup B.
    pub fn execute_pour_at(
        &mut self,
        scene: &Scene,
        q: &[f64],
        metric: &Metric,
        alpha_m: f64,
    ) -> Result<PourExecution, ClientError> {
        self.pour_inner(scene, Some(q), metric, alpha_m, false, &mut |_| {})
    }

    fn pour_inner(
        &mut self,
        scene: &Scene,
        held_q: Option<&[f64]>,
        metric: &Metric,
        alpha_m: f64,
        watch: bool,
        show: &mut dyn FnMut(&ipc::Telemetry),
    ) -> Result<PourExecution, ClientError> {
        if !(alpha_m.is_finite() && alpha_m > 0.0) {
            return Err(ClientError::BadArgument(format!("α_m must be positive, got {alpha_m}")));
        }
        let t0 = Instant::now();
        self.outcomes.outcome(OutcomeTask::PourScene, &scene.encode())?;
        let before = self.daemon.status()?;
        let q0 = scene.q_at(0.0);
        self.home(held_q.unwrap_or(&q0))?;
        if self.at_rest {
            self.settle_arm("coming to rest at the start")?;
        }
        self.send_metric(metric, alpha_m)?;
        self.outcomes.outcome(OutcomeTask::PourGo, &[(self.pours + 1) as f64])?;
        let started = self.daemon.status()?.tick;
        self.daemon.start()?;
        let mut trace = Vec::new();
        let done = self.wait_watching(
            "pouring",
            |t| ControllerState::from_code(t.state) == Some(ControllerState::Done),
            |t| {
                show(t);
                if watch && trace.last().is_none_or(|r: &WeightSample| r.tick != t.tick) {
                    trace.push(WeightSample {
                        tick: t.tick.saturating_sub(started),
                        q: [t.q[0], t.q[1]],
                        top_index: t.top_index,
                        top_weight: t.top_weight,
                    });
                }
            },
        )?;
        let outcome = self.outcomes.outcome(OutcomeTask::Pour, &[])?;
        self.pours += 1;
        Ok(PourExecution {
            execution: Execution {
                outcome,
                ticks: done.tick.saturating_sub(started),
                limited_ticks: done.limited_ticks.saturating_sub(before.limited_ticks),
                wall_s: t0.elapsed().as_secs_f64(),
            },
            reading: outcome.pour,
            weights: trace,
        })
    }

    /// Sends `metric` scaled for `alpha_m` as `√(α_m/α_model) Z`.
    fn send_metric(&mut self, metric: &Metric, alpha_m: f64) -> Result<(), ClientError> {
        let scaled =
            metric.scaled(alpha_m / self.alpha_model).map_err(|e| ClientError::BadArgument(format!("metric: {e}")))?;
        self.daemon.set_metric(&scaled)?;
        Ok(())
    }

    /// The nearest-neighbour baseline executed: the identity metric so sharp (`α_m M` =
    /// 1e10 I) that every weight but the nearest entry's is below `e^-100` unless two
    /// entries are within 1e-8 m² of a tie.
    pub fn execute_nearest(&mut self, task: OutcomeTask, q: &[f64]) -> Result<Execution, ClientError> {
        self.execute(task, q, &Metric::identity(q.len()), 1e10)
    }
}
