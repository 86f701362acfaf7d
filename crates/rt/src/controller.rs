//! The tick: [`Controller`] — drain environment updates and keep the newest valid one,
//! retarget and filter the weights, step the policy, limit, send to the robot.
//!
//! The controller never reads the clock, allocates, locks, logs, formats or panics: time
//! comes in as arguments, faults come back as `Copy` values, and every buffer is fixed-size
//! or sized before the loop. It talks to the robot through [`RobotLink`] and reads updates
//! through [`EnvSource`], so tests drive it with in-process links.

use reblend_ipc::{
    self as ipc, ControllerState, EnvUpdate, FaultCause, FaultCode, MAX_DOF, MAX_Q, RejectReason, TOP_WEIGHTS,
    Telemetry,
};
use reblend_lwr::limits::JointLimits;
use reblend_maths::blend::{BlendError, WeightFilter};
use reblend_maths::model::StateBounds;

pub use crate::command::{CommandResult, Garbage, PreparedPolicy, Refusal, RtCommand};
pub use crate::link::{EnvSource, LinkCounters, LinkError, LoopbackLink, RobotLink};

pub use reblend_maths::blend::{DONE_POSITION_TOL, DONE_VELOCITY_TOL, DONE_WEIGHT_TOL};

/// Settings of the controller (validated by the daemon's config).
#[derive(Debug, Clone, Copy)]
pub struct ControllerParams {
    /// Joint limits.
    pub limits: JointLimits,
    /// Time over which the start offset (measured pose − blend start) fades out \[s\].
    pub start_blend: f64,
    /// Weight filter.
    pub filter: WeightFilter,
}

/// The fraction of the velocity and acceleration limits a homing movement plans for: its
/// minimum-jerk profile peaks at this much of the tighter of the two on the joint that
/// moves farthest relative to its limits.
pub const HOME_MARGIN: f64 = 0.5;

/// Duration \[s\] of a minimum-jerk move by `delta` \[rad\] per joint that peaks at
/// `HOME_MARGIN` of the limits (peak velocity `15/8 Δ/T`, peak acceleration
/// `10/√3 Δ/T²`), at least 0.1 s.
pub fn home_duration(limits: &JointLimits, delta: &[f64]) -> f64 {
    let mut t = 0.1f64;
    for (j, d) in delta.iter().enumerate() {
        let d = d.abs();
        let (v, a) = (limits.vel_max[j] * HOME_MARGIN, limits.acc_max[j] * HOME_MARGIN);
        if v > 0.0 && a > 0.0 && d.is_finite() {
            t = t.max(1.875 * d / v).max((10.0 / 3f64.sqrt() * d / a).sqrt());
        }
    }
    t
}

/// Why an environment update is rejected, or `None` if it is valid, against the model of
/// state dimension `dim` and accepted states `bounds` (`None`: no model). The checks run
/// in this order: schema, model, dimension, finiteness, bounds. The controller's env phase
/// applies this; reblendd's env thread tells each client the same verdict on its own
/// updates. Allocation-free.
pub fn env_rejection(u: &EnvUpdate, model: Option<(usize, &StateBounds)>) -> Option<RejectReason> {
    if u.schema != ipc::SCHEMA {
        return Some(RejectReason::Schema);
    }
    let Some((dim, bounds)) = model else { return Some(RejectReason::NoModel) };
    let n = u.dim as usize;
    if n != dim || n > MAX_Q {
        Some(RejectReason::Dim)
    } else if u.q[..n].iter().any(|v| !v.is_finite()) {
        Some(RejectReason::NonFinite)
    } else if !bounds.contains(&u.q[..n]) {
        Some(RejectReason::OutOfBounds)
    } else {
        None
    }
}

/// A homing movement: a minimum-jerk path in joint space, after the brake in progress.
#[derive(Debug, Clone, Copy)]
struct HomePath {
    /// From this pose…
    from: [f64; MAX_DOF],
    /// …to this one (the blend's start pose at the current q, within the limits)…
    to: [f64; MAX_DOF],
    /// …in this time \[s\] (elapsed: `t_run`).
    duration: f64,
    /// The brake in progress has not ended yet: the path starts when it does.
    braking: bool,
}

/// The allocation-free controller.
pub struct Controller {
    dofs: usize,
    params: ControllerParams,
    state: ControllerState,
    policy: Option<Box<PreparedPolicy>>,
    measured: [f64; MAX_DOF],
    setpoint: [f64; MAX_DOF],
    velocity: [f64; MAX_DOF],
    target: [f64; MAX_DOF],
    offset: [f64; MAX_DOF],
    /// The homing movement's path, while homing.
    home: HomePath,
    /// The last tick's step \[s\].
    last_dt: f64,
    /// The step over which `velocity` is the command's mean velocity \[s\]: the limiter
    /// bounds the next change of velocity over the time between the two steps' midpoints.
    velocity_dt: f64,
    initialised: bool,
    t_run: f64,
    q: [f64; MAX_Q],
    q_dim: usize,
    has_q: bool,
    /// Sender stamp of the newest applied update not yet used by a setpoint (0 = none).
    pending_stamp_ns: u64,
    robot_commanding: bool,
    /// The robot's drives are powered ([`RobotLink::drives_on`]).
    drives_on: bool,
    telemetry: Telemetry,
}

/// Per-tick facts for the statistics thread.
#[derive(Debug, Clone, Copy, Default)]
pub struct TickReport {
    /// Sender stamp of an env update first used by this tick's setpoint (0 = none).
    pub env_stamp_ns: u64,
    /// True if the controller entered Fault this tick.
    pub faulted: bool,
    /// Why, when it did.
    pub cause: Option<FaultCause>,
    /// The environment update this tick applied (the newest valid one that arrived).
    pub env_applied: Option<EnvUpdate>,
}

impl Controller {
    /// A controller for a robot with `dofs` joints (at most `MAX_DOF`).
    pub fn new(dofs: usize, params: ControllerParams) -> Self {
        let mut telemetry = Telemetry::empty();
        telemetry.dofs = dofs.min(MAX_DOF) as u32;
        Self {
            dofs: dofs.min(MAX_DOF),
            params,
            state: ControllerState::Idle,
            policy: None,
            measured: [0.0; MAX_DOF],
            setpoint: [0.0; MAX_DOF],
            velocity: [0.0; MAX_DOF],
            target: [0.0; MAX_DOF],
            offset: [0.0; MAX_DOF],
            home: HomePath { from: [0.0; MAX_DOF], to: [0.0; MAX_DOF], duration: 0.0, braking: false },
            last_dt: 1e-3,
            velocity_dt: 1e-3,
            initialised: false,
            t_run: 0.0,
            q: [0.0; MAX_Q],
            q_dim: 0,
            has_q: false,
            pending_stamp_ns: 0,
            robot_commanding: false,
            drives_on: true,
            telemetry,
        }
    }

    /// Current state.
    pub fn state(&self) -> ControllerState {
        self.state
    }

    /// The telemetry as of the last tick.
    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    /// Mutable telemetry, for the loop to fill in timing fields.
    pub fn telemetry_mut(&mut self) -> &mut Telemetry {
        &mut self.telemetry
    }

    /// The last setpoint sent.
    pub fn setpoint(&self) -> &[f64] {
        &self.setpoint[..self.dofs]
    }

    /// `α_s` of the policy in force \[1/s\] (0: no model).
    pub fn alpha_s(&self) -> f64 {
        self.policy.as_ref().map_or(0.0, |p| p.policy.params().alpha_s)
    }

    fn hold_at_measured(&mut self) {
        self.setpoint = self.measured;
        self.velocity = [0.0; MAX_DOF];
        // At rest: the next step may change velocity by acc_max·dt, as it always could.
        self.velocity_dt = self.last_dt;
    }

    /// Enters Fault for `code` (on joint or entry `index`); the first cause of a fault is
    /// the one recorded.
    fn fault(&mut self, report: &mut TickReport, code: FaultCode, index: Option<usize>) {
        if self.state != ControllerState::Fault {
            self.state = ControllerState::Fault;
            self.telemetry.faults += 1;
            let cause = FaultCause::new(code, index, self.telemetry.tick);
            self.telemetry.last_fault = cause;
            report.faulted = true;
            report.cause = Some(cause);
        }
    }

    /// Applies a command at a tick boundary. Returns what to free off the RT thread. The
    /// telemetry's state is the new one at once: the reply (and a status read before the
    /// next tick) must not show the state the command just left.
    pub fn command(&mut self, cmd: RtCommand) -> (CommandResult, Option<Garbage>) {
        let r = self.apply(cmd);
        self.telemetry.state = self.state as u32;
        r
    }

    fn apply(&mut self, cmd: RtCommand) -> (CommandResult, Option<Garbage>) {
        match cmd {
            RtCommand::Status => (Ok("status"), None),
            RtCommand::Start => (self.start(), None),
            RtCommand::Home => (self.home(), None),
            RtCommand::Stop => match self.state {
                ControllerState::Running | ControllerState::Homing => {
                    self.state = ControllerState::Stopping;
                    (Ok("stopping: decelerating to a hold"), None)
                }
                ControllerState::Stopping => (Ok("already stopping"), None),
                _ => (Err(Refusal::NotRunning), None),
            },
            RtCommand::Reset => match self.state {
                ControllerState::Idle => (Err(Refusal::NoModel), None),
                ControllerState::Running | ControllerState::Stopping | ControllerState::Homing => {
                    (Err(Refusal::RunningStopFirst), None)
                }
                _ if self.robot_commanding => {
                    // The command goes on braking to a hold where it is (the measured pose
                    // lags it: holding that would step back).
                    self.state = ControllerState::Ready;
                    (Ok("ready, holding the commanded pose"), None)
                }
                _ => {
                    self.state = ControllerState::Ready;
                    self.hold_at_measured();
                    (Ok("ready, holding the measured pose"), None)
                }
            },
            RtCommand::SetAlphaS(a) => match self.policy.as_mut() {
                None => (Err(Refusal::NoModel), None),
                Some(p) => {
                    let mut params = p.policy.params();
                    params.alpha_s = a;
                    match p.policy.set_params(params) {
                        Ok(()) => (Ok("alpha_s set"), None),
                        Err(_) => (Err(Refusal::BadAlphaS), None),
                    }
                }
            },
            RtCommand::SetMetric(m) => {
                let r = match self.policy.as_mut() {
                    None => Err(Refusal::NoModel),
                    Some(p) => match p.policy.set_metric(&m) {
                        Ok(()) => {
                            if self.has_q {
                                let _ = p.policy.set_target(&self.q[..self.q_dim]);
                            }
                            Ok("metric set")
                        }
                        Err(BlendError::PrunedMetric) => Err(Refusal::PrunedMetric),
                        Err(_) => Err(Refusal::MetricDimension),
                    },
                };
                (r, Some(Garbage::Metric(m)))
            }
            RtCommand::Swap(new) => {
                if new.policy.dofs() != self.dofs {
                    return (Err(Refusal::ModelDofs), Some(Garbage::Policy(new)));
                }
                let old = self.policy.replace(new);
                self.telemetry.model_generation += 1;
                // A q of another dimension no longer applies.
                if let Some(p) = self.policy.as_mut() {
                    if self.has_q && self.q_dim == p.policy.state_dim() && p.bounds.contains(&self.q[..self.q_dim]) {
                        let _ = p.policy.set_target(&self.q[..self.q_dim]);
                    } else {
                        // Forgotten, so status shows no q rather than one that is not in use.
                        self.has_q = false;
                        self.q_dim = 0;
                    }
                }
                self.state = match self.state {
                    ControllerState::Running | ControllerState::Stopping | ControllerState::Homing => {
                        ControllerState::Stopping
                    }
                    ControllerState::Fault => ControllerState::Fault,
                    _ => ControllerState::Ready,
                };
                (Ok("model swapped in"), old.map(Garbage::Policy))
            }
        }
    }

    /// What a start and a homing share: a q and a commanding robot, then the blend
    /// restarted at q with its output at phase 0 (its start pose) in `out`.
    fn rewind_at_q(&mut self) -> Result<(), Refusal> {
        if !self.has_q {
            return Err(Refusal::NoEnvState);
        }
        if !self.drives_on {
            return Err(Refusal::DrivesOff);
        }
        if !self.robot_commanding {
            return Err(Refusal::RobotNotCommanding);
        }
        let Some(p) = self.policy.as_mut() else { return Err(Refusal::NoModel) };
        if p.policy.restart(&self.q[..self.q_dim]).is_err() || p.policy.evaluate(&mut p.out).is_err() {
            return Err(Refusal::CannotStartHere);
        }
        Ok(())
    }

    fn start(&mut self) -> CommandResult {
        match self.state {
            ControllerState::Idle => return Err(Refusal::NoModel),
            ControllerState::Fault => return Err(Refusal::InFault),
            ControllerState::Running | ControllerState::Stopping => return Err(Refusal::AlreadyRunning),
            ControllerState::Homing => return Err(Refusal::Homing),
            ControllerState::Ready | ControllerState::Done => {}
        }
        self.rewind_at_q()?;
        let Some(p) = self.policy.as_ref() else { return Err(Refusal::NoModel) };
        // Bumpless: start from the command the robot is tracking now — position *and*
        // velocity (a start right after Done may come while still braking); the offset to
        // the blend's start fades out. (Starting from the measured pose instead would jump
        // by the tracking error, and resetting the velocity would step it: both were
        // caught by the adversarial-state test.) Whenever the robot was not commanded —
        // before the first measurement, in FRI monitor mode — the setpoint mirrors the
        // measured pose, and otherwise is the robot's own command (decision 42), so it is
        // never stale here.
        for j in 0..self.dofs {
            self.offset[j] = self.setpoint[j] - p.out.y[j];
        }
        self.t_run = 0.0;
        self.state = ControllerState::Running;
        Ok("running")
    }

    /// Plans a minimum-jerk move from the setpoint to the blend's start pose at the current
    /// q, within [`HOME_MARGIN`] of the limits, so the next start begins where the
    /// demonstrations did (roll-outs independent of each other).
    fn home(&mut self) -> CommandResult {
        match self.state {
            ControllerState::Idle => return Err(Refusal::NoModel),
            ControllerState::Fault => return Err(Refusal::InFault),
            ControllerState::Running | ControllerState::Stopping => return Err(Refusal::RunningStopFirst),
            ControllerState::Homing => return Ok("already homing"),
            ControllerState::Ready | ControllerState::Done => {}
        }
        self.rewind_at_q()?;
        let Some(p) = self.policy.as_ref() else { return Err(Refusal::NoModel) };
        for j in 0..self.dofs {
            self.home.to[j] = p.out.y[j].clamp(self.params.limits.pos_min[j], self.params.limits.pos_max[j]);
        }
        self.state = ControllerState::Homing;
        let (v, a) = (&self.velocity[..self.dofs], &self.params.limits.acc_max[..self.dofs]);
        // At most one 1 ms step: a tick after missed periods is longer, and would let a
        // larger residual pass as "ending within a tick".
        if v.iter().zip(a).any(|(v, a)| v.abs() > a * self.last_dt.min(1e-3)) {
            // Still braking (a reset mid-brake; a brake that ends within a tick does not
            // count): the path starts where the brake ends. A rest-to-rest path from a
            // moving command would keep the limiter chasing it.
            self.home.braking = true;
            return Ok("homing: braking to a hold first");
        }
        self.begin_home_path();
        Ok("homing")
    }

    /// The homing path from the (resting) command to `home.to`.
    fn begin_home_path(&mut self) {
        let mut delta = [0.0; MAX_DOF];
        for (j, d) in delta.iter_mut().enumerate().take(self.dofs) {
            self.home.from[j] = self.setpoint[j];
            *d = self.home.to[j] - self.setpoint[j];
        }
        self.home.duration = home_duration(&self.params.limits, &delta[..self.dofs]);
        self.home.braking = false;
        self.t_run = 0.0;
    }

    fn take_env(&mut self, env: &mut dyn EnvSource) -> Option<EnvUpdate> {
        let mut newest: Option<EnvUpdate> = None;
        let t = &mut self.telemetry;
        while let Some(u) = env.try_next() {
            t.env_received += 1;
            let reason = env_rejection(&u, self.policy.as_ref().map(|p| (p.policy.state_dim(), &p.bounds)));
            match reason {
                Some(r) => {
                    t.env_rejected += 1;
                    t.last_reject = r as u32;
                }
                None => {
                    if newest.is_some() {
                        t.env_superseded += 1;
                    }
                    newest = Some(u);
                }
            }
        }
        let u = newest?;
        self.telemetry.env_applied += 1;
        let dim = u.dim as usize;
        self.q[..dim].copy_from_slice(&u.q[..dim]);
        self.q_dim = dim;
        self.has_q = true;
        if let Some(p) = self.policy.as_mut() {
            let _ = p.policy.set_target(&self.q[..dim]);
        }
        Some(u)
    }

    /// Brakes every joint toward zero velocity at the acceleration limit.
    fn brake_targets(&mut self, dt: f64) {
        for j in 0..self.dofs {
            let a = self.params.limits.acc_max[j] * dt;
            let v = self.velocity[j];
            let v_new = v - v.clamp(-a, a);
            self.target[j] = self.setpoint[j] + v_new * dt;
        }
    }

    /// One tick of `dt` \[s\] at controller time `now_ns`. Allocation-free; never panics.
    /// Its phases, in order: read the robot, take the newest valid env update, compute the
    /// desired setpoint (the blend, a homing path, or a brake), limit it, send it.
    pub fn tick(&mut self, dt: f64, now_ns: u64, env: &mut dyn EnvSource, robot: &mut dyn RobotLink) -> TickReport {
        let mut report = TickReport::default();
        let dt = if dt.is_finite() && dt > 0.0 { dt.min(0.1) } else { 1e-3 };
        self.last_dt = dt;
        self.telemetry.tick += 1;

        let measured = self.read_robot(robot, &mut report);
        // The brake advances one step per measurement: a robot that stalled (none arrives)
        // resumes from the command it last received, not from one braked on meanwhile.
        let frozen = self.state == ControllerState::Fault && self.robot_commanding && !measured;
        if let Some(u) = self.take_env(env) {
            self.pending_stamp_ns = u.stamp_ns;
            report.env_applied = Some(u);
        }
        if self.state == ControllerState::Idle && self.policy.is_some() {
            self.state = ControllerState::Ready;
        }

        // Desired setpoint.
        let moving = self.step_blend(dt, &mut report) | self.step_homing(dt);
        if !moving && !frozen {
            self.brake_targets(dt);
        }
        if self.state == ControllerState::Stopping && self.at_rest() {
            self.state = ControllerState::Ready;
        }

        // Limit. The command state before this tick's step is kept: a send that fails did
        // not reach the robot, which goes on from the command it last received.
        let before = (self.setpoint, self.velocity, self.velocity_dt);
        let limited = !frozen && self.limit_step(dt);

        // Send (in Fault too: holding is a command as well).
        robot.set_moving(self.state == ControllerState::Running);
        let sent = self.initialised
            && match robot.try_send(&self.setpoint[..self.dofs], now_ns) {
                Ok(()) => true,
                Err(e) => {
                    (self.setpoint, self.velocity, self.velocity_dt) = before;
                    self.fault(&mut report, e.fault_code(), None);
                    false
                }
            };
        // A limited step, and the env → setpoint latency, count for setpoints the robot
        // received; the latency only for updates a moving setpoint uses (one applied while
        // holding is not "used" by the hold).
        if sent && limited && moving {
            self.telemetry.limited_ticks += 1;
        }
        self.telemetry.outside_limits = self.params.limits.outside(&self.setpoint[..self.dofs]);
        if sent && moving {
            report.env_stamp_ns = self.pending_stamp_ns;
        }
        self.pending_stamp_ns = 0;
        self.fill_telemetry();
        report
    }

    /// The tick's first phase: the robot's measurement (a lost link or a non-finite joint
    /// faults; the first one initialises the hold) and whether it executes our commands.
    /// True when a measurement came.
    fn read_robot(&mut self, robot: &mut dyn RobotLink, report: &mut TickReport) -> bool {
        let measurement = robot.try_measure(&mut self.measured[..self.dofs]);
        match measurement {
            Ok(()) => {
                if !self.initialised || self.measured[..self.dofs].iter().any(|v| !v.is_finite()) {
                    match self.measured[..self.dofs].iter().position(|v| !v.is_finite()) {
                        None => {
                            self.hold_at_measured();
                            self.initialised = true;
                        }
                        Some(j) => self.fault(report, FaultCode::NonFiniteMeasurement, Some(j)),
                    }
                }
            }
            // Before the first measurement there is no link to lose: wait, don't fault.
            Err(e) if self.initialised => self.fault(report, e.fault_code(), None),
            Err(_) => {}
        }
        // With the drives off the robot executes nothing, in CMD too (decision 0053).
        self.drives_on = robot.drives_on();
        self.robot_commanding = robot.is_commanding() && self.drives_on;
        if matches!(self.state, ControllerState::Running | ControllerState::Stopping | ControllerState::Homing)
            && !self.robot_commanding
        {
            // FRI dropped to monitor mode under us, or the drives went off.
            let code = if self.drives_on { FaultCode::NotCommanding } else { FaultCode::DrivesOff };
            self.fault(report, code, None);
        }
        // Whenever the robot does not execute our commands (FRI monitor mode), mirror the
        // measured pose (FRI's rule in monitor mode): never command the robot back to a
        // setpoint computed before it was moved in MON. In Fault while it does execute them,
        // brake the command it tracks instead (below): the measured pose lags the command
        // (about 24 ms of travel in lwr-sim's joints, decision 54), so holding it would step the
        // command back by the lag. With the drives off the brakes hold the arm: mirrored
        // from the faulting tick on (a fresh measurement), so that when they come back the
        // command is the held pose at rest and the first step is zero.
        let mirror = !report.faulted || (!self.drives_on && measurement.is_ok());
        if !self.robot_commanding && mirror && self.measured[..self.dofs].iter().all(|v| v.is_finite()) {
            self.hold_at_measured();
        }
        measurement.is_ok()
    }

    /// Running: one step of the blend, faded in from the start offset over `start_blend`;
    /// Done once it converged. True when it moved the target.
    fn step_blend(&mut self, dt: f64, report: &mut TickReport) -> bool {
        if self.state != ControllerState::Running {
            return false;
        }
        let mut stepped = Err(FaultCode::BlendStep);
        if let Some(p) = self.policy.as_mut() {
            if let Err(e) = p.policy.step(dt, &mut p.out) {
                stepped = Err(match e {
                    BlendError::NonFiniteOutput => FaultCode::NonFiniteBlend,
                    _ => FaultCode::BlendStep,
                });
            } else {
                self.t_run += dt;
                let u = (self.t_run / self.params.start_blend.max(1e-9)).min(1.0);
                let fade = 1.0 - reblend_maths::trajectory::min_jerk(u);
                for j in 0..self.dofs {
                    self.target[j] = p.out.y[j] + self.offset[j] * fade;
                }
                // Done when converged, not at phase 1: the weights may still glide (the
                // DMPs hold at their goals meanwhile), and the final pose is the static
                // blend's at the last q.
                stepped = Ok(u >= 1.0 && p.policy.is_settled(&p.out));
            }
        }
        match stepped {
            Ok(finished) => {
                if finished {
                    self.state = ControllerState::Done;
                }
                true
            }
            Err(code) => {
                self.fault(report, code, None);
                false
            }
        }
    }

    /// Homing: brake to rest, then follow the minimum-jerk path to the start pose; Ready at
    /// its end. True when it moved the target.
    fn step_homing(&mut self, dt: f64) -> bool {
        if self.state != ControllerState::Homing {
            return false;
        }
        if self.home.braking {
            self.brake_targets(dt);
            if self.at_rest() {
                self.begin_home_path();
            }
            return true;
        }
        self.t_run += dt;
        let u = (self.t_run / self.home.duration).min(1.0);
        let s = reblend_maths::trajectory::min_jerk(u);
        for j in 0..self.dofs {
            self.target[j] = self.home.from[j] + (self.home.to[j] - self.home.from[j]) * s;
        }
        if u >= 1.0 && self.at_rest() {
            self.state = ControllerState::Ready;
        }
        true
    }

    /// Every joint's commanded velocity is (numerically) zero.
    fn at_rest(&self) -> bool {
        self.velocity[..self.dofs].iter().all(|v| v.abs() < 1e-9)
    }

    /// Steps the setpoint toward the target within the joint limits; true when a limit
    /// changed the step.
    fn limit_step(&mut self, dt: f64) -> bool {
        let mut limited = false;
        for j in 0..self.dofs {
            let (p, v) =
                self.params.limits.step(j, self.setpoint[j], self.velocity[j], self.target[j], dt, self.velocity_dt);
            limited |= (p - self.target[j]).abs() > 1e-9;
            self.setpoint[j] = p;
            self.velocity[j] = v;
        }
        self.velocity_dt = dt;
        limited
    }

    fn fill_telemetry(&mut self) {
        let t = &mut self.telemetry;
        t.state = self.state as u32;
        t.q_dim = self.q_dim as u32;
        t.q = self.q;
        t.setpoint = self.setpoint;
        t.measured = self.measured;
        // Called once a tick: `t.velocity` is still the last tick's.
        let dt = self.last_dt;
        for j in 0..self.dofs {
            t.acceleration[j] = if dt > 0.0 { (self.velocity[j] - t.velocity[j]) / dt } else { 0.0 };
        }
        t.velocity = self.velocity;
        t.dofs = self.dofs as u32;
        t.top_index = [0; TOP_WEIGHTS];
        t.top_weight = [0.0; TOP_WEIGHTS];
        t.top_target = [0.0; TOP_WEIGHTS];
        if let Some(p) = &self.policy {
            t.phase = p.policy.phase();
            let params = p.policy.params();
            t.alpha_s = params.alpha_s;
            t.filter = params.filter.code();
            // The strongest entries by the larger of their weight and its target, so a
            // glide shows both the entries it leaves and those it goes to.
            let mut rank = [f64::NEG_INFINITY; TOP_WEIGHTS];
            p.policy.for_each_weight(|i, w, target| {
                let r = w.max(target);
                // insertion into the small sorted top list
                let mut k = TOP_WEIGHTS;
                while k > 0 && r > rank[k - 1] {
                    k -= 1;
                }
                if k < TOP_WEIGHTS {
                    for m in (k + 1..TOP_WEIGHTS).rev() {
                        rank[m] = rank[m - 1];
                        t.top_weight[m] = t.top_weight[m - 1];
                        t.top_target[m] = t.top_target[m - 1];
                        t.top_index[m] = t.top_index[m - 1];
                    }
                    rank[k] = r;
                    t.top_weight[k] = w;
                    t.top_target[k] = target;
                    t.top_index[k] = i as u32;
                }
            });
        }
    }
}
