//! The pruned blend: [`BlendedPolicy`](crate::blend::BlendedPolicy)'s movement for large
//! databases, at a cost set by the entries that matter, with its difference from the dense
//! blend bounded as it runs.
//!
//! # Two facts make it work
//! - **Every DMP is a linear combination of `B + 2` shared responses.** All DMPs run on one
//!   phase with the same dynamics (`dz/dφ = α_z(β_z(g − y) − z) + f`, `f = a Σ_b ψ_b(φ) w_b`)
//!   and RK4 is linear, so `y_i(φ) = g_i + (y0_i − g_i) R_e(φ) + z0_i R_z(φ) + a_i Σ_b w_ib
//!   R_b(φ)`, with `R_e`, `R_z` the responses to a unit start offset and velocity and `R_b`
//!   the response to basis `b`'s forcing, integrated once per step on the shared phase.
//!   An entry's state is known at any phase without having been stepped: an entry can join
//!   the blend at any time.
//! - **With `M = ZᵀZ` the metric is Euclidean in `Zq`.** A k-d tree ([`crate::kdtree`]) over
//!   the entries' `Z q_i` finds the target set `T = {i : s_i ≥ ε s_max}` (radius
//!   `d² ≤ d_min² + ln(1/ε)/α_m`) and bounds the kernel mass `R` it leaves out (the tree's
//!   boxes bound every subtree it skips).
//!
//! # The active set and the glide
//! Weights are kept only for the active set: the target set, and the entries gliding out of
//! it (eq. 12 or the second-order filter, exactly as the dense blend filters them). An
//! entry entering `T` starts from weight 0: it was outside `T` and below `ε`. An entry
//! whose target is 0, whose weight is below `ε` and is not rising, is dropped.
//!
//! # The bound ([`PrunedPolicy::weight_error_bound`], [`PrunedPolicy::position_error_bound`])
//! `E` bounds `‖w̃ − w‖₁`, the pruned weights against the dense blend's:
//! - targets: normalised over `T`, `‖t̃ − t‖₁ = 2R/(S_T + R) ≤ 2β`, `β = R̂/S_T` with `R̂ ≥ R`
//!   the tree's bound;
//! - first-order filter (linear, contracting by `a = e^{−α_s Δt}` a step):
//!   `E ← a E + (1 − a) 2β + 2δ`, with `δ` the weight dropped in the step (once for the
//!   entry, once for the renormalisation it causes);
//! - second-order filter: its kernel `h(s) = ω² s e^{−ωs}` is non-negative with unit mass.
//!   With `U` the envelope of `2β` decaying at `ω/2` (`U ← max(2β, U e^{−ωΔt/2})`), the
//!   target errors add at most `∫h(s) e^{ωs/2} ds · U = 4U`. A dropped entry's error
//!   `(δ, δ̇)` evolves as `(δ + (δ̇ + ωδ)t)e^{−ωt} ≤ (1.22 δ + 0.74 |δ̇|/ω) e^{−ωt/2}`, so the
//!   drops add a sum `D` decaying at `ω/2`: `E = 4U + D`. The clamp at 0 is 1-Lipschitz;
//!   the renormalisation after it is not covered by this argument, and the bound is
//!   checked by test instead (`tests/rt/prune.rs`: random walks with switches);
//! - no filter: `E = 2β`.
//!
//! The blended duration `τ = Σ w_i τ_i` then differs by at most `½E(τ_max − τ_min)`, so the
//! phase by `Φ ← Φ + Δt ½E(τ_max − τ_min)/τ_min²`, and a position by at most
//! `½ E D_n + Z₁_n Φ` (`D_n`, `Z₁_n`: [`GlideBounds`]' spread and rate). The coefficients
//! are kept as `f32` (half the memory a step reads), which adds `W Σ_b ρ_nb |r_b|`: `W` the
//! weights' sum, `ρ_nb` the largest rounding of coefficient `b` of DoF `n`, `r_b` the
//! shared responses. Plus round-off.
//!
//! Nothing here allocates after [`PrunedPolicy::new`].

use crate::blend::{BlendError, BlendOutput, BlendParams, GlideBounds, WeightFilter, check_output, check_state};
use crate::db::TrajectoryDb;
use crate::dmp::{Basis, canonical, rk4_transform};
use crate::glide::{filter_first, second_step};
use crate::kdtree::KdTree;
use crate::kernels::{accumulate, wide_available};
use crate::metric::Metric;

mod candidates;
mod coef;
use candidates::Candidates;
use coef::{transform, transform_all};

/// The most entries a target set holds by default.
pub const DEFAULT_TARGET_CAPACITY: usize = 4096;

const NO_SLOT: u32 = u32::MAX;

/// Counters of what the pruning did since the policy was built.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PruneStats {
    /// Target sets cut short by the capacity (their bound counts what was cut).
    pub overflows: u64,
    /// Entries dropped from the active set after gliding out.
    pub dropped: u64,
    /// Entries evicted from a full active set before reaching `ε` (counted in the bound).
    pub evicted: u64,
    /// The largest active set so far.
    pub max_active: usize,
    /// The largest target set so far.
    pub max_target: usize,
    /// Candidate caches built (a query the cache could not serve rebuilt it; see
    /// `prune/candidates.rs`).
    pub rebuilds: u64,
}

/// A database of DMPs blended by a metric, pruned to the entries whose weights exceed `ε`
/// of the largest (see the [module](self) documentation).
#[derive(Debug, Clone)]
pub struct PrunedPolicy {
    entries: usize,
    dofs: usize,
    state_dim: usize,
    /// `B + 3` coefficients per (entry, DoF): `g`, `y0 − g`, `z0`, `a w_b`.
    width: usize,
    metric: Metric,
    params: BlendParams,
    eps: f64,
    tree: KdTree,
    cache: Candidates,
    /// Per entry, its duration; this and every per-entry array below is in the tree's
    /// order, and the sets hold tree positions ([`KdTree::index`] maps them to entries).
    tau: Vec<f64>,
    tau_range: (f64, f64),
    /// The coefficients, rounded to `f32`: half the memory a step reads. `round[n k + b]`
    /// bounds coefficient `b`'s rounding for DoF `n` over the entries (for the bound).
    coef: Vec<f32>,
    round: Vec<f64>,
    basis: Basis,
    // the shared responses: `ry = [1, R_e, R_z, R_b…]` (positions), `rz` their phase velocities
    phase: f64,
    ry: Vec<f64>,
    rz: Vec<f64>,
    psi0: Vec<f64>,
    psim: Vec<f64>,
    psi1: Vec<f64>,
    psi_phase: f64,
    // the target set of the last query
    found: Vec<u32>,
    found_d2: Vec<f64>,
    n_found: usize,
    beta: f64,
    // the active set
    act: Vec<u32>,
    w: Vec<f64>,
    dw: Vec<f64>,
    t: Vec<f64>,
    /// Per slot, its entry's duration (contiguous, for the blended duration's sum).
    tau_s: Vec<f64>,
    n_act: usize,
    slot: Vec<u32>,
    /// Whether a slot's contribution is in the trail's aggregates (its target is 0).
    trail: Vec<bool>,
    n_trail: usize,
    /// `Σ w_i c_i` and `Σ ẇ_i c_i` over the trail: every entry with target 0 follows the
    /// same linear filter, so its sum follows it too, at a cost independent of its size.
    trail_y: Vec<f64>,
    trail_d: Vec<f64>,
    /// Per slot, the second-order filter's unclamped weight when it was clamped at 0.
    clamped: Vec<f64>,
    tau_blend: f64,
    // the bound
    werr: f64,
    /// The second-order filter's `U`.
    beta_env: f64,
    /// The second-order filter's `D`.
    drops: f64,
    phase_err: f64,
    stats: PruneStats,
    /// Whether this CPU runs [`accumulate`]'s AVX2 build.
    wide: bool,
    // scratch
    zq: Vec<f64>,
    agg_y: Vec<f64>,
    agg_d: Vec<f64>,
}

impl PrunedPolicy {
    /// Builds the pruned policy for `db` with threshold `eps` in (0, 1) (all allocation
    /// happens here: the tree, the coefficients, the sets) and starts it at the first
    /// entry's state. `target_capacity` caps a target set (see [`DEFAULT_TARGET_CAPACITY`]);
    /// the active set holds four times that.
    pub fn new(
        db: &TrajectoryDb,
        metric: &Metric,
        params: BlendParams,
        eps: f64,
        target_capacity: usize,
    ) -> Result<Self, BlendError> {
        crate::blend::check_params(&params)?;
        if !(eps > 0.0 && eps < 1.0) {
            return Err(BlendError::BadParameter("prune epsilon"));
        }
        let (m, f, n, b) = (db.len(), db.dofs(), db.state_dim(), db.basis());
        if metric.dim() != n {
            return Err(BlendError::MetricDim { got: metric.dim(), expected: n });
        }
        let zq_all = transform_all(metric, &db.qs_flat());
        let tree = KdTree::build(n, &zq_all).ok_or(BlendError::BadParameter("database states"))?;
        let width = b + 3;
        // Per-entry data in the tree's order: a target set is a few contiguous runs of it.
        let entries: Vec<_> = tree.index().iter().map(|&i| &db.entries()[i as usize]).collect();
        let (coef, round) = coef::rounded(&entries, f, width)?;
        let tau: Vec<f64> = entries.iter().map(|e| e.dmp.tau()).collect();
        let tau_range = (tau.iter().copied().fold(f64::INFINITY, f64::min), tau.iter().copied().fold(0.0, f64::max));
        let cap_t = target_capacity.clamp(1, m);
        let cap_a = (4 * cap_t).min(m);
        let cache = Candidates::new(n, (8 * cap_t).min(m));
        let mut p = Self {
            entries: m,
            dofs: f,
            state_dim: n,
            width,
            metric: metric.clone(),
            params,
            eps,
            tree,
            cache,
            tau,
            tau_range,
            coef,
            round,
            basis: Basis::new(b).map_err(|_| BlendError::BadParameter("basis"))?,
            phase: 0.0,
            ry: vec![0.0; width],
            rz: vec![0.0; width],
            psi0: vec![0.0; b],
            psim: vec![0.0; b],
            psi1: vec![0.0; b],
            psi_phase: f64::NAN,
            found: vec![0; cap_t],
            found_d2: vec![0.0; cap_t],
            n_found: 0,
            beta: 0.0,
            act: vec![0; cap_a],
            w: vec![0.0; cap_a],
            dw: vec![0.0; cap_a],
            t: vec![0.0; cap_a],
            tau_s: vec![0.0; cap_a],
            n_act: 0,
            slot: vec![NO_SLOT; m],
            trail: vec![false; cap_a],
            n_trail: 0,
            trail_y: vec![0.0; f * width],
            trail_d: vec![0.0; f * width],
            clamped: vec![0.0; cap_a],
            tau_blend: 1.0,
            werr: 0.0,
            beta_env: 0.0,
            drops: 0.0,
            phase_err: 0.0,
            stats: PruneStats::default(),
            wide: wide_available(),
            zq: vec![0.0; n],
            agg_y: vec![0.0; f * width],
            agg_d: vec![0.0; f * width],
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

    /// The threshold `ε`.
    pub fn epsilon(&self) -> f64 {
        self.eps
    }

    /// Shared phase `φ`.
    pub fn phase(&self) -> f64 {
        self.phase
    }

    /// Blended duration `τ` \[s\] at the current weights.
    pub fn duration(&self) -> f64 {
        self.tau_blend
    }

    /// True once the phase has reached the nominal end (as the dense blend's).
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

    /// What the pruning did so far.
    pub fn stats(&self) -> PruneStats {
        PruneStats { rebuilds: self.cache.rebuilds, ..self.stats }
    }

    /// Entries in the active set now.
    pub fn active(&self) -> usize {
        self.n_act
    }

    /// The active entries as `(entry, weight, target weight)`; every other entry's weight
    /// and target are 0 here. Allocation-free.
    pub fn weighted(&self) -> impl Iterator<Item = (usize, f64, f64)> + '_ {
        let index = self.tree.index();
        (0..self.n_act).map(move |s| (index[self.act[s] as usize] as usize, self.w[s], self.t[s]))
    }

    /// The bound `E` on `‖w̃ − w‖₁` against the dense blend (see the [module](self)).
    pub fn weight_error_bound(&self) -> f64 {
        self.werr
    }

    /// The bound on `|ỹ_n − y_n|` for DoF `n`: `½ E D_n + Z₁_n Φ + W Σ_b ρ_nb |r_b|`, with
    /// `bounds` the database's [`GlideBounds`], `W = Σ |w̃_i|`, `ρ_nb` the coefficients'
    /// rounding to `f32` and `r_b` the shared responses now.
    pub fn position_error_bound(&self, bounds: &GlideBounds, n: usize) -> f64 {
        let k = self.width;
        let w: f64 = self.w[..self.n_act].iter().map(|w| w.abs()).sum();
        let rounding: f64 = self.round[n * k..(n + 1) * k].iter().zip(&self.ry).map(|(r, y)| r * y.abs()).sum();
        0.5 * self.werr * bounds.spread[n] + bounds.rate[n] * self.phase_err + w * rounding
    }

    /// Changes `α_m`, `α_s` and the filter; the target set is recomputed at the next
    /// [`set_target`](Self::set_target).
    pub fn set_params(&mut self, params: BlendParams) -> Result<(), BlendError> {
        crate::blend::check_params(&params)?;
        self.params = params;
        self.cache.clear();
        Ok(())
    }

    fn check_q(&self, q: &[f64]) -> Result<(), BlendError> {
        check_state(q, self.state_dim)
    }

    /// Restarts at phase 0 for `q`, the weights set directly to their targets.
    pub fn restart(&mut self, q: &[f64]) -> Result<(), BlendError> {
        self.check_q(q)?;
        self.phase = 0.0;
        self.ry.fill(0.0);
        self.rz.fill(0.0);
        (self.ry[0], self.ry[1], self.rz[2]) = (1.0, 1.0, 1.0);
        self.psi_phase = f64::NAN;
        for s in 0..self.n_act {
            self.slot[self.act[s] as usize] = NO_SLOT;
        }
        self.n_act = 0;
        self.clear_trail();
        self.query(q);
        self.apply_targets();
        for s in 0..self.n_act {
            (self.w[s], self.dw[s]) = (self.t[s], 0.0);
        }
        self.werr = 2.0 * self.beta;
        (self.beta_env, self.drops, self.phase_err) = (2.0 * self.beta, 0.0, 0.0);
        self.update_tau();
        Ok(())
    }

    /// Sets a new environment state: finds its target set. Allocation-free.
    pub fn set_target(&mut self, q: &[f64]) -> Result<(), BlendError> {
        self.check_q(q)?;
        self.query(q);
        self.apply_targets();
        self.beta_env = self.beta_env.max(2.0 * self.beta);
        Ok(())
    }

    /// The target set of `q` into `found` (indices; `found_d2` then holds their target
    /// weights), and `beta`.
    fn query(&mut self, q: &[f64]) {
        transform(&self.metric, q, &mut self.zq);
        let alpha = self.params.alpha_m;
        let reach = if alpha > 0.0 { (1.0 / self.eps).ln() / alpha } else { f64::INFINITY };
        let cached = self.cache.around_nearest(&self.tree, &self.zq, reach, alpha, &mut self.found, &mut self.found_d2);
        let (ball, d0) = match cached {
            Some(answer) => answer,
            None => self.tree.around_nearest(&self.zq, reach, alpha, &mut self.found, &mut self.found_d2),
        };
        self.n_found = ball.found;
        self.stats.overflows += ball.overflowed as u64;
        self.stats.max_target = self.stats.max_target.max(ball.found);
        // Weights from the squared distances in `Zq` (the metric's, up to round-off),
        // shifted by the nearest's as the dense blend shifts its logits.
        let mut sum = 0.0;
        for v in &mut self.found_d2[..self.n_found] {
            *v = (-alpha * (*v - d0)).exp();
            sum += *v;
        }
        if !(sum.is_finite() && sum >= 1.0) {
            // Absurd scales only (α_m d² overflowing): all weight to the nearest entry, and
            // no bound worth the name.
            let (nearest, _) = self.tree.nearest(&self.zq);
            (self.found[0], self.found_d2[0], self.n_found) = (nearest as u32, 1.0, 1);
            (sum, self.beta) = (1.0, 1.0);
        } else {
            self.beta = ball.left_out / sum;
        }
        for v in &mut self.found_d2[..self.n_found] {
            *v /= sum;
        }
    }

    /// Every active target to 0, then the target set's targets in, joining the active set.
    fn apply_targets(&mut self) {
        self.t[..self.n_act].fill(0.0);
        for k in 0..self.n_found {
            let (i, t) = (self.found[k] as usize, self.found_d2[k]);
            let s = match self.slot[i] {
                NO_SLOT => match self.join(i) {
                    Some(s) => s,
                    None => {
                        // Unreachable (the active set holds four target sets): counted.
                        self.beta += t;
                        continue;
                    }
                },
                s => s as usize,
            };
            self.t[s] = t;
        }
        for s in 0..self.n_act {
            if (self.t[s] == 0.0) != self.trail[s] {
                self.trail_move(s, !self.trail[s]);
            }
        }
        self.stats.max_active = self.stats.max_active.max(self.n_act);
    }

    /// Slot `s`'s contribution into the trail's aggregates (`into`) or out of them.
    fn trail_move(&mut self, s: usize, into: bool) {
        let (f, k, i) = (self.dofs, self.width, self.act[s] as usize);
        let sign = if into { 1.0 } else { -1.0 };
        let rows = &self.coef[i * f * k..(i + 1) * f * k];
        accumulate(self.wide, &mut self.trail_y, &mut self.trail_d, sign * self.w[s], sign * self.dw[s], rows);
        self.trail[s] = into;
        if into {
            self.n_trail += 1;
        } else {
            self.n_trail -= 1;
            if self.n_trail == 0 {
                self.clear_trail();
            }
        }
    }

    /// An empty trail: its aggregates exactly 0 (no round-off left behind).
    fn clear_trail(&mut self) {
        self.trail_y.fill(0.0);
        self.trail_d.fill(0.0);
        self.n_trail = 0;
    }

    /// A slot for entry `i` at weight 0: a free one, or the weakest gliding-out one's.
    fn join(&mut self, i: usize) -> Option<usize> {
        let s = if self.n_act < self.act.len() {
            self.n_act += 1;
            self.n_act - 1
        } else {
            let weakest =
                (0..self.n_act).filter(|&s| self.t[s] == 0.0).min_by(|&a, &b| self.w[a].total_cmp(&self.w[b]))?;
            self.stats.evicted += 1;
            if self.trail[weakest] {
                self.trail_move(weakest, false);
            }
            self.drops += 2.0 * self.w[weakest];
            self.werr += 2.0 * self.w[weakest];
            self.slot[self.act[weakest] as usize] = NO_SLOT;
            weakest
        };
        (self.act[s], self.w[s], self.dw[s], self.t[s], self.trail[s]) = (i as u32, 0.0, 0.0, 0.0, false);
        self.tau_s[s] = self.tau[i];
        self.slot[i] = s as u32;
        Some(s)
    }

    fn update_tau(&mut self) {
        self.tau_blend = crate::dmp::dot(&self.w[..self.n_act], &self.tau_s[..self.n_act]);
    }

    /// The dense blend's filters, on the active set; then the drops, and the bound's step.
    fn filter_weights(&mut self, dt: f64) {
        #[cfg(target_arch = "x86_64")]
        if self.wide {
            // SAFETY: `wide` is true only where AVX2 was detected on this CPU.
            unsafe { self.filter_weights_avx2(dt) };
            return;
        }
        self.filter_weights_plain(dt);
    }

    /// [`filter_weights`](Self::filter_weights) built for AVX2: the same operations in the
    /// same order.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn filter_weights_avx2(&mut self, dt: f64) {
        self.filter_weights_plain(dt);
    }

    #[inline(always)]
    fn filter_weights_plain(&mut self, dt: f64) {
        let (na, alpha_s) = (self.n_act, self.params.alpha_s);
        let (w, dw, t) = (&mut self.w[..na], &mut self.dw[..na], &self.t[..na]);
        match self.params.filter {
            WeightFilter::None => {
                w.copy_from_slice(t);
                dw.fill(0.0);
                self.werr = 2.0 * self.beta;
                // Every trail weight is 0 now.
                self.trail_y.fill(0.0);
                self.trail_d.fill(0.0);
            }
            WeightFilter::First => {
                let (a, sum) = filter_first(w, dw, t, alpha_s, dt);
                self.werr = a * self.werr + (1.0 - a) * 2.0 * self.beta;
                // The trail's weights all went w → w a / sum, ẇ = −α_s w.
                let g = a / sum;
                for (y, d) in self.trail_y.iter_mut().zip(self.trail_d.iter_mut()) {
                    *y *= g;
                    *d = -alpha_s * *y;
                }
            }
            WeightFilter::Second => {
                let omega = 2.0 * alpha_s;
                let e_dt = (-omega * dt).exp();
                let mut sum = 0.0;
                let clamped = &mut self.clamped[..na];
                for (((w, dw), &t), cl) in w.iter_mut().zip(dw.iter_mut()).zip(t).zip(clamped.iter_mut()) {
                    let e1 = second_step(w, dw, t, omega, e_dt, dt);
                    *cl = if t + e1 < 0.0 { e1 } else { 0.0 };
                    sum += *w;
                }
                for w in w.iter_mut() {
                    *w /= sum;
                }
                // The trail's (w, ẇ) all went through the same linear map (target 0)…
                let (a11, a12) = (e_dt * (1.0 + omega * dt) / sum, e_dt * dt / sum);
                let (a21, a22) = (-e_dt * omega * omega * dt, e_dt * (1.0 - omega * dt));
                for (y, d) in self.trail_y.iter_mut().zip(self.trail_d.iter_mut()) {
                    (*y, *d) = (a11 * *y + a12 * *d, a21 * *y + a22 * *d);
                }
                // …except those clamped at 0: their unclamped weight out.
                for s in 0..na {
                    if self.clamped[s] < 0.0 && self.trail[s] {
                        let (f, k, i) = (self.dofs, self.width, self.act[s] as usize);
                        let rows = &self.coef[i * f * k..(i + 1) * f * k];
                        accumulate(self.wide, &mut self.trail_y, &mut self.trail_d, -self.clamped[s] / sum, 0.0, rows);
                    }
                }
                let fade = (-alpha_s * dt).exp();
                self.beta_env = (self.beta_env * fade).max(2.0 * self.beta);
                self.drops *= fade;
                self.werr = 4.0 * self.beta_env + self.drops;
            }
        }
        self.drop_faded();
    }

    /// Drops entries whose target is 0 and whose weight is below `ε` and not rising.
    fn drop_faded(&mut self) {
        let omega = 2.0 * self.params.alpha_s;
        let mut s = 0;
        while s < self.n_act {
            if self.t[s] == 0.0 && self.w[s] < self.eps && self.dw[s] <= 0.0 {
                let cost = match self.params.filter {
                    WeightFilter::Second => 2.0 * (1.22 * self.w[s] + 0.74 * self.dw[s].abs() / omega),
                    _ => 2.0 * self.w[s],
                };
                self.drops += cost;
                self.werr += cost;
                self.stats.dropped += 1;
                if self.trail[s] {
                    self.trail_move(s, false);
                }
                self.slot[self.act[s] as usize] = NO_SLOT;
                let last = self.n_act - 1;
                (self.act[s], self.w[s], self.dw[s], self.t[s], self.trail[s]) =
                    (self.act[last], self.w[last], self.dw[last], self.t[last], self.trail[last]);
                self.tau_s[s] = self.tau_s[last];
                if s < last {
                    self.slot[self.act[s] as usize] = s as u32;
                }
                self.n_act = last;
            } else {
                s += 1;
            }
        }
    }

    /// Advances the blend by `dt` \[s\] and writes the blended position and velocity to
    /// `out` (as [`BlendedPolicy::step`](crate::blend::BlendedPolicy::step)). Allocation-free.
    pub fn step(&mut self, dt: f64, out: &mut BlendOutput) -> Result<(), BlendError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(BlendError::BadDt);
        }
        self.check_out(out)?;
        self.filter_weights(dt);
        self.update_tau();
        let (lo, hi) = self.tau_range;
        self.phase_err += dt * 0.5 * self.werr * (hi - lo) / (lo * lo);
        self.advance_phase(dt / self.tau_blend);
        self.evaluate(out)
    }

    /// Steps the `B + 2` shared responses one phase step `h` (RK4), as the dense blend steps
    /// every DMP.
    fn advance_phase(&mut self, h: f64) {
        let b = self.psi0.len();
        if self.psi_phase != self.phase {
            // Every activation outside the returned window is 0: the responses read them all.
            self.basis.activations(canonical(self.phase), &mut self.psi0);
        }
        self.basis.activations(canonical(self.phase + 0.5 * h), &mut self.psim);
        self.basis.activations(canonical(self.phase + h), &mut self.psi1);
        // R_e and R_z: no forcing.
        for k in 1..3 {
            rk4_transform(&mut self.ry[k], &mut self.rz[k], 0.0, h, 0.0, 0.0, 0.0);
        }
        for bi in 0..b {
            let (f0, fm, f1) = (self.psi0[bi], self.psim[bi], self.psi1[bi]);
            rk4_transform(&mut self.ry[3 + bi], &mut self.rz[3 + bi], 0.0, h, f0, fm, f1);
        }
        std::mem::swap(&mut self.psi0, &mut self.psi1);
        self.phase += h;
        self.psi_phase = self.phase;
    }

    fn check_out(&self, out: &BlendOutput) -> Result<(), BlendError> {
        check_output(out, self.dofs)
    }

    /// Writes the blended position and velocity at the current state. Allocation-free
    /// (`&mut`: it aggregates the active entries' coefficients in scratch).
    pub fn evaluate(&mut self, out: &mut BlendOutput) -> Result<(), BlendError> {
        self.check_out(out)?;
        let (f, k) = (self.dofs, self.width);
        self.agg_y.copy_from_slice(&self.trail_y);
        self.agg_d.copy_from_slice(&self.trail_d);
        // The entries off the trail are the last target set's (those with a slot), found in
        // the tree's order: their coefficients are read in address order, which the
        // hardware prefetches.
        for &i in &self.found[..self.n_found] {
            let (i, s) = (i as usize, self.slot[i as usize]);
            if s == NO_SLOT {
                continue;
            }
            let s = s as usize;
            debug_assert!(!self.trail[s]);
            let rows = &self.coef[i * f * k..(i + 1) * f * k];
            accumulate(self.wide, &mut self.agg_y, &mut self.agg_d, self.w[s], self.dw[s], rows);
        }
        let inv_tau = 1.0 / self.tau_blend;
        for n in 0..f {
            let (ay, ad) = (&self.agg_y[n * k..(n + 1) * k], &self.agg_d[n * k..(n + 1) * k]);
            out.y[n] = crate::dmp::dot(ay, &self.ry);
            out.dy[n] = crate::dmp::dot(ay, &self.rz) * inv_tau + crate::dmp::dot(ad, &self.ry);
        }
        if out.y.iter().chain(&out.dy).all(|v| v.is_finite()) { Ok(()) } else { Err(BlendError::NonFiniteOutput) }
    }

    /// As [`BlendedPolicy::settle_error`](crate::blend::BlendedPolicy::settle_error), over
    /// the active set (every other weight and target is 0). Allocation-free.
    pub fn settle_error(&self, out: &BlendOutput) -> (f64, f64, f64) {
        let (f, k) = (self.dofs, self.width);
        let (mut pos, mut vel) = (0.0f64, 0.0f64);
        for n in 0..f.min(out.y.len()).min(out.dy.len()) {
            let goal: f64 =
                (0..self.n_act).map(|s| self.t[s] * f64::from(self.coef[(self.act[s] as usize * f + n) * k])).sum();
            pos = pos.max((out.y[n] - goal).abs());
            vel = vel.max(out.dy[n].abs());
        }
        let weights = (0..self.n_act).map(|s| (self.w[s] - self.t[s]).abs()).fold(0.0, f64::max);
        (pos, vel, weights)
    }

    /// Whether the movement is over, by the dense blend's rule (the settle error is only
    /// computed past the nominal end: before it the answer is no).
    pub fn is_settled(&self, out: &BlendOutput) -> bool {
        self.is_finished() && crate::blend::settled(true, self.settle_error(out))
    }
}
