//! The blended policy (eq. 2) and the smooth weight switch (eq. 12).
//!
//! `y(t) = Σ_i w_i y_i(t)` with normalised weights `w_i = s_i / Σ s_j` (eq. 3). All `M`
//! DMPs run on one shared normalised phase `φ`; the blended duration is
//! `τ = Σ w_i τ_i` (durations blended with the same weights), so `dφ/dt = 1/τ`. In phase
//! every DMP has the same dynamics whatever its own `τ_i` (see [`crate::dmp`]), so one set
//! of basis activations per RK4 stage serves every DMP, and the forcing at the end of a
//! step is reused as the start of the next.
//!
//! The output velocity is the exact time derivative of the blended position,
//! `ẏ = Σ w_i z_i / τ + Σ ẇ_i y_i`, including the part due to moving weights.
//!
//! Weight filters ([`WeightFilter`]), applied to the normalised weight vectors:
//! - `First` — eq. 12, `w ← w_next + (w − w_next) e^{−α_s Δt}`, exact for any Δt.
//!   Position is continuous at a switch; velocity jumps by `α_s (y_next − y_old)`.
//! - `Second` — a critically damped second-order filter with natural frequency
//!   `ω = 2 α_s` (the same mean delay `1/α_s` as `First`), integrated exactly. Position and
//!   velocity are both continuous at a switch. A weight that would overshoot below 0 is
//!   clamped and the vector renormalised, so the blend stays a convex combination.
//! - `None` — a hard switch (`w = w_next` at once): the jump the filters remove.
//!
//! Nothing here allocates after [`BlendedPolicy::new`].

use crate::db::TrajectoryDb;
use crate::dmp::{Basis, canonical, dot, rk4_transform};

use crate::glide::{filter_first, second_step};
use crate::metric::Metric;

/// How the weights follow their target when `q` changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u32)]
pub enum WeightFilter {
    /// Hard switch.
    None = 0,
    /// Eq. 12 (first order).
    #[default]
    First = 1,
    /// Critically damped second order (continuous velocity).
    Second = 2,
}

impl WeightFilter {
    const ALL: [Self; 3] = [Self::None, Self::First, Self::Second];

    /// Its name in configs, telemetry and recordings: `none`, `first` or `second`.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::First => "first",
            Self::Second => "second",
        }
    }

    /// Its code in telemetry: 0 none, 1 first, 2 second.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The filter of a telemetry code.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.code() == code)
    }
}

impl std::str::FromStr for WeightFilter {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| format!("unknown weight filter '{s}' (expected none, first or second)"))
    }
}

/// What a database's trajectories allow the weight glide, per DoF, in phase units
/// (`φ = t/τ`, all DMPs at one phase, as in the blend): the largest spread of the
/// entries' positions `D` and phase velocities `D_z`, the largest phase velocity `Z₁` and
/// phase acceleration `Z₂` of any entry, and the range of the entries' durations.
///
/// # The bound
/// With the [`WeightFilter::Second`] filter (`ω = 2 α_s`) the weights are the target
/// weights convolved with the non-negative kernel `h(t) = ω² t e^{−ωt}` (∫h = 1), whatever
/// the targets do; so they stay convex and `Σ ẇ_i c_i = ∫ h'(s) Σ u_i(t−s) c_i ds`, where
/// `Σ u_i c_i` lies within the spread of the `c_i` and `∫|h'| = 2ω/e`: `|Σ ẇ_i c_i| ≤ ω·spread/e`
/// for any per-entry values `c_i`. With `y = Σ w_i y_i`, `ẏ_i = z_i/τ`, `τ = Σ w_i τ_i`:
///
/// - `|ẏ| ≤ Z₁/τ_min + ω D/e`
/// - `|ÿ| ≤ Z₂/τ_min² + Z₁ ω (τ_max − τ_min)/(e τ_min²) + 2 ω D_z/(e τ_min) + ω² D (1 + 2/e)`
///
/// (the last term from `ẅ = ω²(u − w) − 2ω ẇ`). This holds for any sequence of targets:
/// jumps, walks, at any rate. It ignores the start fade and is conservative (worst cases
/// of each term at once); [`fastest_alpha_s`](Self::fastest_alpha_s) inverts it.
#[derive(Debug, Clone, PartialEq)]
pub struct GlideBounds {
    /// Largest position spread across entries at one phase, `D` \[unit\].
    pub spread: Vec<f64>,
    /// Largest phase-velocity spread, `D_z` \[unit\].
    pub rate_spread: Vec<f64>,
    /// Largest |phase velocity| of any entry, `Z₁` \[unit\].
    pub rate: Vec<f64>,
    /// Largest |phase acceleration| of any entry, `Z₂` \[unit\].
    pub curvature: Vec<f64>,
    /// Shortest duration `τ_min` \[s\].
    pub tau_min: f64,
    /// Longest duration `τ_max` \[s\].
    pub tau_max: f64,
}

impl GlideBounds {
    /// Bounds that allow nothing (every one infinite): where they were not computed, a
    /// glide is never judged safe from them.
    pub fn unknown(dofs: usize) -> Self {
        let inf = vec![f64::INFINITY; dofs];
        Self {
            spread: inf.clone(),
            rate_spread: inf.clone(),
            rate: inf.clone(),
            curvature: inf,
            tau_min: 0.0,
            tau_max: 0.0,
        }
    }

    /// Bounds on `|ẏ_n|` \[unit/s\] and `|ÿ_n|` \[unit/s²\] of DoF `n` with the
    /// second-order filter at `α_s`.
    pub fn motion_bound(&self, n: usize, alpha_s: f64) -> (f64, f64) {
        let (w, e, t) = (2.0 * alpha_s, std::f64::consts::E, self.tau_min);
        let v = self.rate[n] / t + w * self.spread[n] / e;
        let a = self.curvature[n] / (t * t)
            + self.rate[n] * w * (self.tau_max - self.tau_min) / (e * t * t)
            + 2.0 * w * self.rate_spread[n] / (e * t)
            + w * w * self.spread[n] * (1.0 + 2.0 / e);
        (v, a)
    }

    /// The DoF whose trajectories alone (no glide) go furthest past `vel_max` or
    /// `acc_max`, with the bounds' ratios to its velocity and acceleration limits; `None`
    /// if every DoF stays within both. With equal durations the bounds are the largest
    /// velocity and acceleration of any entry (sampled at the phase step of
    /// [`BlendedPolicy::glide_bounds`]); with unequal ones they are conservative.
    pub fn beyond_limits(&self, vel_max: &[f64], acc_max: &[f64]) -> Option<(usize, f64, f64)> {
        let ratios = (0..self.spread.len()).map(|n| {
            let (v, a) = self.motion_bound(n, 0.0);
            (n, v / vel_max[n], a / acc_max[n])
        });
        ratios.filter(|&(_, v, a)| v > 1.0 || a > 1.0).max_by(|x, y| x.1.max(x.2).total_cmp(&y.1.max(y.2)))
    }

    /// The largest `α_s` \[1/s\] (at most `cap`) whose bound keeps every DoF within
    /// `margin` of `vel_max` and `acc_max`; an error naming the DoF whose trajectories
    /// alone (no glide) already exceed that.
    pub fn fastest_alpha_s(&self, vel_max: &[f64], acc_max: &[f64], margin: f64, cap: f64) -> Result<f64, String> {
        let (e, t) = (std::f64::consts::E, self.tau_min);
        let mut omega = 2.0 * cap;
        for n in 0..self.spread.len() {
            let (vm, am) = (margin * vel_max[n], margin * acc_max[n]);
            let (v0, a0) = self.motion_bound(n, 0.0);
            if v0 >= vm || a0 >= am {
                return Err(format!(
                    "DoF {n}: the trajectories alone reach {:.3} of its velocity and {:.3} of its acceleration limit \
                     (bounds {v0:.3} unit/s, {a0:.3} unit/s²), more than the margin {margin}",
                    v0 / vel_max[n],
                    a0 / acc_max[n]
                ));
            }
            if self.spread[n] > 0.0 {
                omega = omega.min(e * (vm - v0) / self.spread[n]);
            }
            // c2 ω² + c1 ω + (a0 − am) ≤ 0
            let c2 = self.spread[n] * (1.0 + 2.0 / e);
            let c1 = self.rate[n] * (self.tau_max - self.tau_min) / (e * t * t) + 2.0 * self.rate_spread[n] / (e * t);
            let c0 = a0 - am;
            let root = if c2 > 0.0 {
                (-c1 + (c1 * c1 - 4.0 * c2 * c0).sqrt()) / (2.0 * c2)
            } else if c1 > 0.0 {
                -c0 / c1
            } else {
                f64::INFINITY
            };
            omega = omega.min(root);
        }
        Ok(0.5 * omega)
    }
}

/// A failure on the tick path: `Copy`, cheap, no allocation.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named by their messages
pub enum BlendError {
    /// `q` has the wrong dimension.
    #[error("environment state has {got} values; the model's state has {expected}")]
    StateDim { got: usize, expected: usize },
    /// `q` has a NaN or infinite value.
    #[error("environment state component {index} is not finite")]
    NonFiniteState { index: usize },
    /// The output buffer was not made for this policy.
    #[error("output buffer has {got} DoF; the policy has {expected}")]
    OutputShape { got: usize, expected: usize },
    /// `dt` must be positive and finite.
    #[error("time step must be positive and finite")]
    BadDt,
    /// A parameter (α_m, α_s) is negative, zero where it must not be, or non-finite.
    #[error("parameter {0} is out of range")]
    BadParameter(&'static str),
    /// A metric of another dimension was offered.
    #[error("metric has dimension {got}; the model's state has {expected}")]
    MetricDim { got: usize, expected: usize },
    /// The blend produced a non-finite value (only with absurd model parameters).
    #[error("blend output is not finite")]
    NonFiniteOutput,
    /// A pruned blend's index is built for its metric: a new metric needs a new policy.
    #[error("a pruned blend's metric is fixed when it is built: load the model again with the new metric")]
    PrunedMetric,
}

/// A movement is Done once past its nominal end, with the blend within this of the goal
/// its target weights blend \[rad\] (0.1 mm at 1 m)…
pub const DONE_POSITION_TOL: f64 = 1e-4;
/// …slower than this \[rad/s\]…
pub const DONE_VELOCITY_TOL: f64 = 1e-3;
/// …and every weight within this of its target.
pub const DONE_WEIGHT_TOL: f64 = 1e-3;

/// Blend parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlendParams {
    /// `α_m` of eq. 3 (≥ 0).
    pub alpha_m: f64,
    /// `α_s` of eq. 12 \[1/s\] (> 0).
    pub alpha_s: f64,
    /// Which weight filter.
    pub filter: WeightFilter,
}

impl Default for BlendParams {
    fn default() -> Self {
        Self { alpha_m: 1.0, alpha_s: 1.0, filter: WeightFilter::First }
    }
}

/// Caller-owned output of one step: blended positions and velocities, one per DoF.
#[derive(Debug, Clone, PartialEq)]
pub struct BlendOutput {
    /// Positions.
    pub y: Vec<f64>,
    /// Velocities \[unit/s\]: the time derivative of `y`.
    pub dy: Vec<f64>,
}

/// A database of DMPs blended by a metric: owns every DMP's state and all scratch.
#[derive(Debug, Clone)]
pub struct BlendedPolicy {
    entries: usize,
    dofs: usize,
    state_dim: usize,
    qs: Vec<f64>,
    metric: Metric,
    params: BlendParams,
    tau: Vec<f64>,
    y0: Vec<f64>,
    z0: Vec<f64>,
    goal: Vec<f64>,
    amp: Vec<f64>,
    /// DMP weights, *basis-major*: row `b` holds basis `b`'s weight for every
    /// `(entry, DoF)` pair. A forcing evaluation touches only the rows of the active basis
    /// window, each a contiguous run the compiler vectorises.
    dmp_w: Vec<f64>,
    basis: Basis,
    // state
    phase: f64,
    y: Vec<f64>,
    z: Vec<f64>,
    w: Vec<f64>,
    w_next: Vec<f64>,
    dw: Vec<f64>,
    tau_blend: f64,
    // scratch
    psi0: Vec<f64>,
    psim: Vec<f64>,
    psi1: Vec<f64>,
    f_cache: Vec<f64>,
    f_cache_phase: f64,
    fm: Vec<f64>,
    f1: Vec<f64>,
}

pub(crate) fn check_params(p: &BlendParams) -> Result<(), BlendError> {
    if !(p.alpha_m.is_finite() && p.alpha_m >= 0.0) {
        return Err(BlendError::BadParameter("alpha_m"));
    }
    if !(p.alpha_s.is_finite() && p.alpha_s > 0.0) {
        return Err(BlendError::BadParameter("alpha_s"));
    }
    Ok(())
}

/// `q` has the state's dimension `dim` and is finite.
pub(crate) fn check_state(q: &[f64], dim: usize) -> Result<(), BlendError> {
    if q.len() != dim {
        return Err(BlendError::StateDim { got: q.len(), expected: dim });
    }
    if let Some(index) = q.iter().position(|v| !v.is_finite()) {
        return Err(BlendError::NonFiniteState { index });
    }
    Ok(())
}

/// `out` holds `dofs` positions and velocities.
pub(crate) fn check_output(out: &BlendOutput, dofs: usize) -> Result<(), BlendError> {
    if out.y.len() != dofs || out.dy.len() != dofs {
        return Err(BlendError::OutputShape { got: out.y.len().min(out.dy.len()), expected: dofs });
    }
    Ok(())
}

/// The Done rule on a [`BlendedPolicy::settle_error`]: past the nominal end and within
/// every tolerance.
pub(crate) fn settled(finished: bool, (pos, vel, w): (f64, f64, f64)) -> bool {
    finished && pos <= DONE_POSITION_TOL && vel <= DONE_VELOCITY_TOL && w <= DONE_WEIGHT_TOL
}

/// Forcing terms of every `(entry, DoF)` row at one phase: `out = amp ⊙ Σ_{b ∈ window}
/// psi[b] · W[b, :]`, with `W` basis-major. Contiguous axpys: vectorised, no subnormals.
#[inline]
fn forcing(w: &[f64], amp: &[f64], psi: &[f64], window: std::ops::Range<usize>, out: &mut [f64]) {
    let rows = out.len();
    out.fill(0.0);
    for bi in window {
        let p = psi[bi];
        for (o, &wk) in out.iter_mut().zip(&w[bi * rows..(bi + 1) * rows]) {
            *o += p * wk;
        }
    }
    for (o, &a) in out.iter_mut().zip(amp) {
        *o *= a;
    }
}

impl BlendedPolicy {
    /// Builds the policy (all allocation happens here) and starts it at the first
    /// database entry's state; call [`restart`](Self::restart) with the real `q`.
    pub fn new(db: &TrajectoryDb, metric: &Metric, params: BlendParams) -> Result<Self, BlendError> {
        check_params(&params)?;
        let (m, f, n, b) = (db.len(), db.dofs(), db.state_dim(), db.basis());
        if metric.dim() != n {
            return Err(BlendError::MetricDim { got: metric.dim(), expected: n });
        }
        let mut p = Self {
            entries: m,
            dofs: f,
            state_dim: n,
            qs: db.qs_flat(),
            metric: metric.clone(),
            params,
            tau: db.entries().iter().map(|e| e.dmp.tau()).collect(),
            y0: db.entries().iter().flat_map(|e| e.dmp.y0().iter().copied()).collect(),
            z0: db.entries().iter().flat_map(|e| e.dmp.z0().iter().copied()).collect(),
            goal: db.entries().iter().flat_map(|e| e.dmp.goal().iter().copied()).collect(),
            amp: db.entries().iter().flat_map(|e| (0..f).map(|j| e.dmp.amplitude(j))).collect(),
            dmp_w: (0..b)
                .flat_map(|bi| db.entries().iter().flat_map(move |e| (0..f).map(move |j| e.dmp.weights(j)[bi])))
                .collect(),
            basis: Basis::new(b).map_err(|_| BlendError::BadParameter("basis"))?,
            phase: 0.0,
            y: vec![0.0; m * f],
            z: vec![0.0; m * f],
            w: vec![0.0; m],
            w_next: vec![0.0; m],
            dw: vec![0.0; m],
            tau_blend: 1.0,
            psi0: vec![0.0; b],
            psim: vec![0.0; b],
            psi1: vec![0.0; b],
            f_cache: vec![0.0; m * f],
            f_cache_phase: f64::NAN,
            fm: vec![0.0; m * f],
            f1: vec![0.0; m * f],
        };
        let q0 = db.entries()[0].q.clone();
        p.restart(&q0)?;
        Ok(p)
    }

    /// A correctly sized output buffer (allocates: make it once, before the loop).
    pub fn output(&self) -> BlendOutput {
        BlendOutput { y: vec![0.0; self.dofs], dy: vec![0.0; self.dofs] }
    }

    /// Number of database entries `M`.
    pub fn entries(&self) -> usize {
        self.entries
    }

    /// Degrees of freedom `F`.
    pub fn dofs(&self) -> usize {
        self.dofs
    }

    /// Environment-state dimension `N`.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// Current (filtered) weights, summing to 1.
    pub fn weights(&self) -> &[f64] {
        &self.w
    }

    /// Target weights for the last `q` given.
    pub fn target_weights(&self) -> &[f64] {
        &self.w_next
    }

    /// Every entry as `(entry, weight, target weight)`. Allocation-free.
    pub fn weighted(&self) -> impl Iterator<Item = (usize, f64, f64)> + '_ {
        self.w.iter().zip(&self.w_next).enumerate().map(|(i, (&w, &t))| (i, w, t))
    }

    /// Shared phase `φ` (1 at the blended nominal end; it keeps growing after).
    pub fn phase(&self) -> f64 {
        self.phase
    }

    /// Blended duration `τ = Σ w_i τ_i` \[s\] at the current weights.
    pub fn duration(&self) -> f64 {
        self.tau_blend
    }

    /// True once the phase has reached the nominal end (within 1e-9, so that stepping
    /// exactly τ in many small steps counts despite round-off in the phase sum).
    pub fn is_finished(&self) -> bool {
        self.phase >= 1.0 - 1e-9
    }

    /// How far a movement is from rest at the static blend of its target, from `out` (the
    /// last step's output): the largest `|y_n − Σ_i w*_i g_in|` (position to the goal the
    /// target weights `w*` blend), the largest `|ẏ_n|`, and the largest `|w_i − w*_i|`.
    /// Allocation-free.
    pub fn settle_error(&self, out: &BlendOutput) -> (f64, f64, f64) {
        let f = self.dofs;
        let (mut pos, mut vel) = (0.0f64, 0.0f64);
        for n in 0..f.min(out.y.len()).min(out.dy.len()) {
            let goal: f64 = (0..self.entries).map(|i| self.w_next[i] * self.goal[i * f + n]).sum();
            pos = pos.max((out.y[n] - goal).abs());
            vel = vel.max(out.dy[n].abs());
        }
        let weights = self.w.iter().zip(&self.w_next).map(|(w, t)| (w - t).abs()).fold(0.0, f64::max);
        (pos, vel, weights)
    }

    /// Whether the movement is over: past its nominal end and, by [`settle_error`](Self::settle_error)
    /// of `out`, within [`DONE_POSITION_TOL`], [`DONE_VELOCITY_TOL`] and [`DONE_WEIGHT_TOL`]
    /// (reblendd's Done, and the in-process pours'). Allocation-free.
    pub fn is_settled(&self, out: &BlendOutput) -> bool {
        // Before the nominal end the answer is no: the settle error is not needed.
        self.is_finished() && settled(true, self.settle_error(out))
    }

    /// Blend parameters in force.
    pub fn params(&self) -> BlendParams {
        self.params
    }

    /// The metric in force.
    pub fn metric(&self) -> &Metric {
        &self.metric
    }

    /// Changes `α_m`, `α_s` and the filter; the target weights are recomputed at the
    /// next [`set_target`](Self::set_target).
    pub fn set_params(&mut self, params: BlendParams) -> Result<(), BlendError> {
        check_params(&params)?;
        self.params = params;
        Ok(())
    }

    /// Replaces the metric (same dimension; copied without allocating).
    pub fn set_metric(&mut self, metric: &Metric) -> Result<(), BlendError> {
        if self.metric.assign(metric) {
            Ok(())
        } else {
            Err(BlendError::MetricDim { got: metric.dim(), expected: self.state_dim })
        }
    }

    fn check_q(&self, q: &[f64]) -> Result<(), BlendError> {
        check_state(q, self.state_dim)
    }

    /// Restarts the movement at phase 0 for state `q`: every DMP at its start, the
    /// weights set directly to their values at `q` (Algorithm 1's initialisation).
    pub fn restart(&mut self, q: &[f64]) -> Result<(), BlendError> {
        self.check_q(q)?;
        self.rewind_dmps();
        self.metric.weights(q, &self.qs, self.params.alpha_m, &mut self.w_next);
        self.w.copy_from_slice(&self.w_next);
        self.dw.fill(0.0);
        self.update_tau();
        Ok(())
    }

    /// Sets a new environment state: computes the target weights (eq. 3). The filter
    /// moves the weights toward them from the next step on. Allocation-free.
    pub fn set_target(&mut self, q: &[f64]) -> Result<(), BlendError> {
        self.check_q(q)?;
        self.metric.weights(q, &self.qs, self.params.alpha_m, &mut self.w_next);
        Ok(())
    }

    /// Every DMP back at its start, phase 0.
    fn rewind_dmps(&mut self) {
        self.phase = 0.0;
        self.y.copy_from_slice(&self.y0);
        self.z.copy_from_slice(&self.z0);
        self.f_cache_phase = f64::NAN;
    }

    fn update_tau(&mut self) {
        self.tau_blend = dot(&self.w, &self.tau);
    }

    fn filter_weights(&mut self, dt: f64) {
        let alpha_s = self.params.alpha_s;
        match self.params.filter {
            WeightFilter::None => {
                self.w.copy_from_slice(&self.w_next);
                self.dw.fill(0.0);
            }
            WeightFilter::First => {
                filter_first(&mut self.w, &mut self.dw, &self.w_next, alpha_s, dt);
            }
            WeightFilter::Second => {
                let omega = 2.0 * alpha_s;
                let e_dt = (-omega * dt).exp();
                let mut sum = 0.0;
                for ((w, dw), &t) in self.w.iter_mut().zip(&mut self.dw).zip(&self.w_next) {
                    second_step(w, dw, t, omega, e_dt, dt);
                    sum += *w;
                }
                for w in self.w.iter_mut() {
                    *w /= sum;
                }
            }
        }
    }

    /// Advances the blend by `dt` \[s\] and writes the blended position and velocity to
    /// `out`: filters the weights (eq. 12 or the second-order filter), steps every DMP one
    /// phase step `dt / τ` (RK4) and blends (eq. 2). Allocation-free; never panics.
    pub fn step(&mut self, dt: f64, out: &mut BlendOutput) -> Result<(), BlendError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(BlendError::BadDt);
        }
        self.check_out(out)?;
        self.filter_weights(dt);
        self.update_tau();
        self.advance_phase(dt / self.tau_blend);
        self.evaluate(out)
    }

    /// Steps every DMP one phase step `h` (RK4), sharing the basis activations.
    fn advance_phase(&mut self, h: f64) {
        let use_cache = self.f_cache_phase == self.phase;
        if !use_cache {
            let r0 = self.basis.activations(canonical(self.phase), &mut self.psi0);
            forcing(&self.dmp_w, &self.amp, &self.psi0, r0, &mut self.f_cache);
        }
        let rm = self.basis.activations(canonical(self.phase + 0.5 * h), &mut self.psim);
        forcing(&self.dmp_w, &self.amp, &self.psim, rm, &mut self.fm);
        let r1 = self.basis.activations(canonical(self.phase + h), &mut self.psi1);
        forcing(&self.dmp_w, &self.amp, &self.psi1, r1, &mut self.f1);
        for k in 0..self.entries * self.dofs {
            rk4_transform(&mut self.y[k], &mut self.z[k], self.goal[k], h, self.f_cache[k], self.fm[k], self.f1[k]);
        }
        // The end-of-step forcing is the next step's start value.
        std::mem::swap(&mut self.f_cache, &mut self.f1);
        self.phase += h;
        self.f_cache_phase = self.phase;
    }

    fn check_out(&self, out: &BlendOutput) -> Result<(), BlendError> {
        check_output(out, self.dofs)
    }

    /// Writes the blended position and velocity at the current state without stepping
    /// (the sample at `t = 0`, say). Allocation-free.
    pub fn evaluate(&self, out: &mut BlendOutput) -> Result<(), BlendError> {
        self.check_out(out)?;
        let f = self.dofs;
        out.y.fill(0.0);
        out.dy.fill(0.0);
        let inv_tau = 1.0 / self.tau_blend;
        for i in 0..self.entries {
            let (wi, dwi) = (self.w[i], self.dw[i]);
            let ys = &self.y[i * f..(i + 1) * f];
            let zs = &self.z[i * f..(i + 1) * f];
            for n in 0..f {
                out.y[n] += wi * ys[n];
                out.dy[n] += wi * zs[n] * inv_tau + dwi * ys[n];
            }
        }
        if out.y.iter().chain(&out.dy).all(|v| v.is_finite()) { Ok(()) } else { Err(BlendError::NonFiniteOutput) }
    }

    /// What the database's trajectories allow the weight glide (allocates: off the RT
    /// thread). Every DMP is run through phase `[0, 2]` (1/1000 steps) from its start; see
    /// [`GlideBounds`].
    pub fn glide_bounds(&self) -> GlideBounds {
        const H: f64 = 1e-3;
        const END: f64 = 2.0;
        let (m, f) = (self.entries, self.dofs);
        let mut p = self.clone();
        p.rewind_dmps();
        let mut b = GlideBounds {
            spread: vec![0.0; f],
            rate_spread: vec![0.0; f],
            rate: vec![0.0; f],
            curvature: vec![0.0; f],
            tau_min: self.tau.iter().copied().fold(f64::INFINITY, f64::min),
            tau_max: self.tau.iter().copied().fold(0.0, f64::max),
        };
        let mut z_prev = p.z.clone();
        let mut k = 0;
        loop {
            for n in 0..f {
                let (mut lo, mut hi, mut zlo, mut zhi) =
                    (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
                for i in 0..m {
                    let (y, z) = (p.y[i * f + n], p.z[i * f + n]);
                    (lo, hi, zlo, zhi) = (lo.min(y), hi.max(y), zlo.min(z), zhi.max(z));
                    b.rate[n] = b.rate[n].max(z.abs());
                    if k > 0 {
                        b.curvature[n] = b.curvature[n].max(((z - z_prev[i * f + n]) / H).abs());
                    }
                }
                b.spread[n] = b.spread[n].max(hi - lo);
                b.rate_spread[n] = b.rate_spread[n].max(zhi - zlo);
            }
            if p.phase >= END {
                break;
            }
            z_prev.copy_from_slice(&p.z);
            p.advance_phase(H);
            k += 1;
        }
        b
    }

    /// Convenience for offline use (allocates): restarts at `q`, and returns the blended
    /// positions at `samples` stamps over `[0, duration]`, switching the target to `q2`
    /// at the first stamp at or after `switch.0` when `switch` is given.
    pub fn rollout(
        &mut self,
        q: &[f64],
        duration: f64,
        samples: usize,
        switch: Option<(f64, &[f64])>,
    ) -> Result<(Vec<f64>, Vec<f64>), BlendError> {
        self.restart(q)?;
        let samples = samples.max(2);
        let dt = duration / (samples - 1) as f64;
        let mut out = self.output();
        let (mut pos, mut vel) = (Vec::with_capacity(samples * self.dofs), Vec::with_capacity(samples * self.dofs));
        self.evaluate(&mut out)?;
        pos.extend_from_slice(&out.y);
        vel.extend_from_slice(&out.dy);
        let mut switched = false;
        for k in 1..samples {
            if let Some((at, q2)) = switch
                && !switched
                && (k - 1) as f64 * dt >= at - 1e-12
            {
                self.set_target(q2)?;
                switched = true;
            }
            self.step(dt, &mut out)?;
            pos.extend_from_slice(&out.y);
            vel.extend_from_slice(&out.dy);
        }
        Ok((pos, vel))
    }
}
