//! One blended policy, dense or pruned: what a controller steps without knowing which.
//!
//! [`Policy::Dense`] is [`BlendedPolicy`], every entry stepped every tick: the reference,
//! bit for bit what it has always been. [`Policy::Pruned`] is [`PrunedPolicy`], for large
//! databases: only the entries within `ε` of the strongest, with its difference from the
//! dense blend bounded ([`crate::prune`]).

use crate::blend::{BlendError, BlendOutput, BlendParams, BlendedPolicy};
use crate::metric::Metric;
use crate::prune::PrunedPolicy;

/// A blended policy, dense or pruned.
// The dense variant is the common one; a policy is built once and handed over boxed
// (reblend-rt's `PreparedPolicy`), so its size costs nothing per tick.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Policy {
    /// Every entry, every tick.
    Dense(BlendedPolicy),
    /// The entries that matter ([`crate::prune`]).
    Pruned(Box<PrunedPolicy>),
}

macro_rules! each {
    ($self:expr, $p:ident => $e:expr) => {
        match $self {
            Policy::Dense($p) => $e,
            Policy::Pruned($p) => $e,
        }
    };
}

impl Policy {
    /// A correctly sized output buffer (allocates: make it once, before the loop).
    pub fn output(&self) -> BlendOutput {
        each!(self, p => p.output())
    }

    /// Number of database entries `M`.
    pub fn entries(&self) -> usize {
        each!(self, p => p.entries())
    }

    /// Degrees of freedom `F`.
    pub fn dofs(&self) -> usize {
        each!(self, p => p.dofs())
    }

    /// Environment-state dimension `N`.
    pub fn state_dim(&self) -> usize {
        each!(self, p => p.state_dim())
    }

    /// Shared phase `φ`.
    pub fn phase(&self) -> f64 {
        each!(self, p => p.phase())
    }

    /// Blend parameters in force.
    pub fn params(&self) -> BlendParams {
        each!(self, p => p.params())
    }

    /// Changes `α_m`, `α_s` and the filter.
    pub fn set_params(&mut self, params: BlendParams) -> Result<(), BlendError> {
        each!(self, p => p.set_params(params))
    }

    /// Replaces the metric (the dense blend only: a pruned one's index is built for its
    /// metric, [`BlendError::PrunedMetric`]).
    pub fn set_metric(&mut self, metric: &Metric) -> Result<(), BlendError> {
        match self {
            Self::Dense(p) => p.set_metric(metric),
            Self::Pruned(_) => Err(BlendError::PrunedMetric),
        }
    }

    /// Restarts the movement at phase 0 for `q`.
    pub fn restart(&mut self, q: &[f64]) -> Result<(), BlendError> {
        each!(self, p => p.restart(q))
    }

    /// Sets a new environment state. Allocation-free.
    pub fn set_target(&mut self, q: &[f64]) -> Result<(), BlendError> {
        each!(self, p => p.set_target(q))
    }

    /// Advances the blend by `dt` \[s\]. Allocation-free.
    pub fn step(&mut self, dt: f64, out: &mut BlendOutput) -> Result<(), BlendError> {
        each!(self, p => p.step(dt, out))
    }

    /// Writes the blended position and velocity without stepping. Allocation-free.
    pub fn evaluate(&mut self, out: &mut BlendOutput) -> Result<(), BlendError> {
        each!(self, p => p.evaluate(out))
    }

    /// Whether the movement is over (see [`BlendedPolicy::is_settled`]).
    pub fn is_settled(&self, out: &BlendOutput) -> bool {
        each!(self, p => p.is_settled(out))
    }

    /// Calls `f(entry, weight, target)` for every entry with a weight or a target (the
    /// dense blend: all of them). Allocation-free.
    pub fn for_each_weight(&self, mut f: impl FnMut(usize, f64, f64)) {
        match self {
            Self::Dense(p) => p.weighted().for_each(|(i, w, t)| f(i, w, t)),
            Self::Pruned(p) => p.weighted().for_each(|(i, w, t)| f(i, w, t)),
        }
    }
}
