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

use crate::metric::Metric;

/// How the weights follow their target when `q` changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WeightFilter {
    /// Hard switch.
    None,
    /// Eq. 12 (first order).
    #[default]
    First,
    /// Critically damped second order (continuous velocity).
    Second,
}

impl std::str::FromStr for WeightFilter {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Self::None),
            "first" => Ok(Self::First),
            "second" => Ok(Self::Second),
            _ => Err(format!("unknown weight filter '{s}' (expected none, first or second)")),
        }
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
}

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

fn check_params(p: &BlendParams) -> Result<(), BlendError> {
    if !(p.alpha_m.is_finite() && p.alpha_m >= 0.0) {
        return Err(BlendError::BadParameter("alpha_m"));
    }
    if !(p.alpha_s.is_finite() && p.alpha_s > 0.0) {
        return Err(BlendError::BadParameter("alpha_s"));
    }
    Ok(())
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
        if q.len() != self.state_dim {
            return Err(BlendError::StateDim { got: q.len(), expected: self.state_dim });
        }
        if let Some(index) = q.iter().position(|v| !v.is_finite()) {
            return Err(BlendError::NonFiniteState { index });
        }
        Ok(())
    }

    /// Restarts the movement at phase 0 for state `q`: every DMP at its start, the
    /// weights set directly to their values at `q` (Algorithm 1's initialisation).
    pub fn restart(&mut self, q: &[f64]) -> Result<(), BlendError> {
        self.check_q(q)?;
        self.phase = 0.0;
        self.y.copy_from_slice(&self.y0);
        self.z.copy_from_slice(&self.z0);
        self.metric.weights(q, &self.qs, self.params.alpha_m, &mut self.w_next);
        self.w.copy_from_slice(&self.w_next);
        self.dw.fill(0.0);
        self.f_cache_phase = f64::NAN;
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
                let a = (-alpha_s * dt).exp();
                let mut sum = 0.0;
                for (w, &t) in self.w.iter_mut().zip(&self.w_next) {
                    *w = t + (*w - t) * a;
                    sum += *w;
                }
                for ((w, dw), &t) in self.w.iter_mut().zip(&mut self.dw).zip(&self.w_next) {
                    *w /= sum;
                    *dw = alpha_s * (t - *w);
                }
            }
            WeightFilter::Second => {
                let omega = 2.0 * alpha_s;
                let e_dt = (-omega * dt).exp();
                let mut sum = 0.0;
                for ((w, dw), &t) in self.w.iter_mut().zip(&mut self.dw).zip(&self.w_next) {
                    let (e, v) = (*w - t, *dw);
                    let c = v + omega * e;
                    let e1 = (e + c * dt) * e_dt;
                    *dw = (v - omega * c * dt) * e_dt;
                    *w = (t + e1).max(0.0);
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
        let h = dt / self.tau_blend;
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
        self.evaluate(out)
    }

    fn check_out(&self, out: &BlendOutput) -> Result<(), BlendError> {
        if out.y.len() != self.dofs || out.dy.len() != self.dofs {
            return Err(BlendError::OutputShape { got: out.y.len().min(out.dy.len()), expected: self.dofs });
        }
        Ok(())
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
