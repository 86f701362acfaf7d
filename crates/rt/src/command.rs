//! What the daemon's other threads hand the controller at a tick boundary: commands
//! ([`RtCommand`]), policies built off the RT thread ([`PreparedPolicy`]), and what comes
//! back — the result ([`CommandResult`], a [`Refusal`] when refused) and what the RT thread
//! must not free itself ([`Garbage`]).

use reblend_ipc::{MAX_DOF, MAX_Q};
use reblend_maths::blend::{BlendOutput, BlendParams, BlendedPolicy, WeightFilter};
use reblend_maths::metric::Metric;
use reblend_maths::model::{Model, StateBounds};
use reblend_maths::policy::Policy;
use reblend_maths::prune::{DEFAULT_TARGET_CAPACITY, PrunedPolicy};

/// A policy ready to run: built off the real-time thread, handed over at a tick boundary.
pub struct PreparedPolicy {
    /// The blend, dense or pruned.
    pub policy: Policy,
    /// Its output buffer.
    pub out: BlendOutput,
    /// Accepted environment states.
    pub bounds: StateBounds,
}

impl PreparedPolicy {
    /// Builds from a loaded model with its own `α_m` and `α_s` (allocates: call off the RT
    /// thread).
    pub fn from_model(model: &Model, filter: WeightFilter) -> Result<Self, String> {
        Self::with_params(model, model.blend_params(filter))
    }

    /// Builds from a loaded model with these blend parameters (allocates: call off the RT
    /// thread).
    pub fn with_params(model: &Model, params: BlendParams) -> Result<Self, String> {
        Self::pruned(model, params, 0.0)
    }

    /// As [`with_params`](Self::with_params), pruned to the entries within `prune` of the
    /// strongest when `prune` > 0 ([`reblend_maths::prune`]); dense when it is 0.
    pub fn pruned(model: &Model, params: BlendParams, prune: f64) -> Result<Self, String> {
        if model.db.state_dim() > MAX_Q {
            return Err(format!(
                "the model's state has {} components; at most {MAX_Q} are supported",
                model.db.state_dim()
            ));
        }
        if model.db.dofs() > MAX_DOF {
            return Err(format!("the model has {} DoF; at most {MAX_DOF} are supported", model.db.dofs()));
        }
        let policy = if prune == 0.0 {
            Policy::Dense(BlendedPolicy::new(&model.db, &model.metric, params).map_err(|e| e.to_string())?)
        } else {
            let p = PrunedPolicy::new(&model.db, &model.metric, params, prune, DEFAULT_TARGET_CAPACITY);
            Policy::Pruned(Box::new(p.map_err(|e| e.to_string())?))
        };
        let out = policy.output();
        Ok(Self { policy, out, bounds: model.q_bounds.clone() })
    }
}

/// What a command asked of the controller, decoded (the daemon builds it off the RT thread).
pub enum RtCommand {
    /// Start executing.
    Start,
    /// Decelerate to a hold.
    Stop,
    /// Back to Ready: holding the commanded pose while the robot executes commands (a
    /// brake in progress ends first), else the measured one.
    Reset,
    /// Move to the blend's start pose at the current q, then Ready.
    Home,
    /// New α_s \[1/s\].
    SetAlphaS(f64),
    /// New metric (same dimension).
    SetMetric(Box<Metric>),
    /// Swap in a new policy.
    Swap(Box<PreparedPolicy>),
    /// Only read the status.
    Status,
}

/// Something the RT thread must hand back for freeing off the RT thread.
pub enum Garbage {
    /// A replaced policy.
    Policy(Box<PreparedPolicy>),
    /// A metric already copied in.
    Metric(Box<Metric>),
}

/// Why the controller refused a command: its state does not allow it, or its argument
/// does not fit. `Copy` and without data, so the RT thread answers without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// A stop while not running.
    NotRunning,
    /// No model is loaded.
    NoModel,
    /// The arm is moving: stop it first.
    RunningStopFirst,
    /// Α_s is not positive and finite.
    BadAlphaS,
    /// The metric's dimension is not the model's state dimension.
    MetricDimension,
    /// The model's DoF count is not the robot's.
    ModelDofs,
    /// No environment state has arrived yet.
    NoEnvState,
    /// The robot is not in command mode (yet).
    RobotNotCommanding,
    /// The policy cannot start at the current state.
    CannotStartHere,
    /// In Fault: reset first.
    InFault,
    /// Already running.
    AlreadyRunning,
    /// Homing: wait for Ready.
    Homing,
    /// The robot's drives are off (FRI `power` = 0).
    DrivesOff,
    /// A pruned blend's index is built for its metric: load the model again.
    PrunedMetric,
}

impl Refusal {
    /// The reason, as the reply's message says it.
    pub fn reason(self) -> &'static str {
        match self {
            Refusal::NotRunning => "not running",
            Refusal::NoModel => "no model loaded",
            Refusal::RunningStopFirst => "running: stop first",
            Refusal::BadAlphaS => "alpha_s must be positive and finite",
            Refusal::MetricDimension => "metric dimension differs from the model's state",
            Refusal::PrunedMetric => {
                "a pruned blend's metric is fixed at load (blend.prune > 0): load the model again with it"
            }
            Refusal::ModelDofs => "model DoF count differs from the robot's",
            Refusal::NoEnvState => "no environment state received yet",
            Refusal::RobotNotCommanding => "the robot is not in command mode (yet)",
            Refusal::CannotStartHere => "the policy cannot start at this state",
            Refusal::InFault => "in fault: reset first",
            Refusal::AlreadyRunning => "already running",
            Refusal::Homing => "homing: wait for ready",
            Refusal::DrivesOff => "the robot's drives are off: switch them on first",
        }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.reason())
    }
}

/// Outcome of a command: accepted with what it did, or refused with why.
pub type CommandResult = Result<&'static str, Refusal>;
