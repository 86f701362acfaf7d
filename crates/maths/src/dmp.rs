//! Multi-DoF discrete dynamic movement primitive (Ijspeert et al., 2013).
//!
//! Per degree of freedom, with duration `τ` \[s\]:
//!
//! ```text
//! τ ż = α_z (β_z (g − y) − z) + f(x)      τ ẏ = z      τ ẋ = −α_x x
//! f(x) = Σ ψ_i w_i / Σ ψ_i · x · (g − y0)  ψ_i = exp(−h_i (x − c_i)²)
//! ```
//!
//! with `α_z = 25`, `β_z = α_z / 4` (critically damped), `α_x = ln 100`, centres evenly
//! spaced in time and Schaal's narrow widths `h_i = 1 / (0.55 Δc_i)²`.
//!
//! **Integration in phase.** With the phase `φ = t / τ` the system reads
//! `dz/dφ = α_z(β_z(g − y) − z) + f(x)`, `dy/dφ = z`, `x = exp(−α_x φ)`: the dynamics do not
//! depend on `τ` at all. A step of `dt` is a phase step `dt / τ` (RK4), so changing the
//! duration between steps changes the speed, never the shape. It also lets
//! [`crate::blend::BlendedPolicy`] step all of its DMPs on one shared phase with one set of
//! basis activations.
//!
//! **Amplitude scaling.** A DoF whose demonstration ends within 5 % of its range of motion
//! from where it started (`|g − y0|` small) is fitted *without* the `(g − y0)` factor: with it,
//! the weights would blow up and a goal change would scale the whole motion out of proportion.
//! Such a DoF keeps its shape when the goal moves and still converges to the new goal.

use serde::{Deserialize, Serialize};

use crate::trajectory::{Trajectory, derivative};

/// Gain of the transformation system.
pub const ALPHA_Z: f64 = 25.0;
/// `β_z = α_z / 4`: critically damped.
pub const BETA_Z: f64 = ALPHA_Z / 4.0;
/// Canonical-system decay: `x(τ) = 0.01`.
pub const ALPHA_X: f64 = std::f64::consts::LN_10 * 2.0;
/// Below this fraction of a DoF's range of motion, `|g − y0|` is treated as zero
/// and the DoF is fitted without amplitude scaling.
const AMPLITUDE_FRACTION: f64 = 0.05;

/// Why a DMP could not be fitted or loaded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named by their messages
pub enum DmpError {
    /// Fewer than two basis functions.
    #[error("a DMP needs at least 2 basis functions, got {0}")]
    TooFewBasis(usize),
    /// Finite differences for `ÿ` need three samples.
    #[error("demonstration has {0} samples; fitting needs at least 3")]
    TooFewSamples(usize),
    /// Duration must be positive and finite.
    #[error("duration τ = {0} s is not positive and finite")]
    BadDuration(f64),
    /// A parameter array does not have the length the DoF/basis counts imply.
    #[error("{what} has {got} values, expected {expected}")]
    Shape { what: &'static str, got: usize, expected: usize },
    /// A parameter is NaN or infinite.
    #[error("{0} contains a non-finite value")]
    NonFinite(&'static str),
    /// A count beyond what a DMP may have.
    #[error("{what} = {got} is more than the {max} a DMP may have")]
    TooLarge { what: &'static str, got: usize, max: usize },
}

/// Most basis functions a DMP may have (the paper uses 16–74).
pub const MAX_BASIS: usize = 10_000;
/// Most degrees of freedom a DMP may have.
pub const MAX_DOFS: usize = 64;

/// Gaussian basis over the canonical variable `x`, centres evenly spaced in time.
#[derive(Debug, Clone, PartialEq)]
pub struct Basis {
    centres: Vec<f64>,
    widths: Vec<f64>,
}

impl Basis {
    /// `count ≥ 2` basis functions; centres `c_i = exp(−α_x i / (count − 1))`,
    /// widths `h_i = 1 / (0.55 (c_{i+1} − c_i))²`, the last equal to the one before.
    pub fn new(count: usize) -> Result<Self, DmpError> {
        if count < 2 {
            return Err(DmpError::TooFewBasis(count));
        }
        let centres: Vec<f64> = (0..count).map(|i| (-ALPHA_X * i as f64 / (count - 1) as f64).exp()).collect();
        let mut widths: Vec<f64> = centres
            .windows(2)
            .map(|c| {
                let dc = 0.55 * (c[1] - c[0]);
                1.0 / (dc * dc)
            })
            .collect();
        widths.push(widths[count - 2]);
        Ok(Self { centres, widths })
    }

    /// Number of basis functions.
    pub fn len(&self) -> usize {
        self.centres.len()
    }

    /// Never empty (at least two functions).
    pub fn is_empty(&self) -> bool {
        self.centres.is_empty()
    }

    /// Writes `x · ψ_i(x) / Σ_j ψ_j(x)` into `out` (length `len()`): the factor that
    /// multiplies the weights in the forcing term. Computed max-shifted in the log
    /// domain, so it stays finite and well defined for any `x ≥ 0`, also after the
    /// movement (`x < c_last`), where raw `ψ` underflow.
    ///
    /// Activations below `e^{-40}` (4e-18) of the largest are set to exactly 0: with
    /// narrow widths only a handful of functions are active at any `x`, and the rest
    /// would otherwise be subnormal numbers that slow every multiply by two orders of
    /// magnitude. Returns the window `lo..hi` outside which `out` is zero, so callers
    /// can dot only over it. Allocation-free.
    pub fn activations(&self, x: f64, out: &mut [f64]) -> std::ops::Range<usize> {
        const CUTOFF: f64 = -40.0;
        let mut max = f64::NEG_INFINITY;
        for ((o, &c), &h) in out.iter_mut().zip(&self.centres).zip(&self.widths) {
            let d = x - c;
            *o = -h * d * d;
            max = max.max(*o);
        }
        let (mut lo, mut hi, mut sum) = (out.len(), 0, 0.0);
        for (i, o) in out.iter_mut().enumerate() {
            let l = *o - max;
            if l >= CUTOFF {
                *o = l.exp();
                sum += *o;
                lo = lo.min(i);
                hi = i + 1;
            } else {
                *o = 0.0;
            }
        }
        let scale = x / sum;
        for o in &mut out[lo..hi] {
            *o *= scale;
        }
        lo..hi
    }

    /// Raw (unnormalised) activations `ψ_i(x)`, for fitting.
    fn raw(&self, x: f64, i: usize) -> f64 {
        let d = x - self.centres[i];
        (-self.widths[i] * d * d).exp()
    }
}

/// Canonical variable at phase `φ = t / τ`.
#[inline]
pub fn canonical(phase: f64) -> f64 {
    (-ALPHA_X * phase).exp()
}

/// One RK4 phase step `h` of one DoF's transformation system
/// `dy/dφ = z`, `dz/dφ = α_z(β_z(g − y) − z) + f`, with the forcing `f0`, `fm`, `f1`
/// at the start, middle and end of the step.
#[inline(always)]
pub(crate) fn rk4_transform(y: &mut f64, z: &mut f64, g: f64, h: f64, f0: f64, fm: f64, f1: f64) {
    let acc = |y: f64, z: f64, f: f64| ALPHA_Z * (BETA_Z * (g - y) - z) + f;
    let (y0, z0) = (*y, *z);
    let (k1y, k1z) = (z0, acc(y0, z0, f0));
    let (y2, z2) = (y0 + 0.5 * h * k1y, z0 + 0.5 * h * k1z);
    let (k2y, k2z) = (z2, acc(y2, z2, fm));
    let (y3, z3) = (y0 + 0.5 * h * k2y, z0 + 0.5 * h * k2z);
    let (k3y, k3z) = (z3, acc(y3, z3, fm));
    let (y4, z4) = (y0 + h * k3y, z0 + h * k3z);
    let (k4y, k4z) = (z4, acc(y4, z4, f1));
    *y = y0 + h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y);
    *z = z0 + h / 6.0 * (k1z + 2.0 * k2z + 2.0 * k3z + k4z);
}

/// Dot product written with four independent accumulators so the compiler can keep it
/// in vector registers (a single accumulator forbids reordering float additions).
#[inline(always)]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, ra) = a.split_at(a.len() - a.len() % 4);
    let (cb, rb) = b.split_at(ca.len());
    for (x, y) in ca.chunks_exact(4).zip(cb.chunks_exact(4)) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// DMP parameters: what a demonstration is fitted to and what a model file stores.
/// The integration state lives in [`DmpState`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dmp {
    /// Duration τ \[s\].
    tau: f64,
    /// Number of basis functions per DoF.
    basis: usize,
    /// Start position `y0`, one per DoF.
    y0: Vec<f64>,
    /// Start velocity in phase units, `z0 = τ ẏ(0)` (kept when τ changes, so the
    /// shape is kept).
    z0: Vec<f64>,
    /// Goal `g`, one per DoF.
    goal: Vec<f64>,
    /// Per DoF: whether the forcing term is scaled by `(g − y0)`.
    scaled: Vec<bool>,
    /// Weights, row-major `F × basis`.
    weights: Vec<f64>,
}

/// Integration state of one DMP: phase and, per DoF, position `y` and `z = τ ẏ`.
#[derive(Debug, Clone, PartialEq)]
pub struct DmpState {
    /// Phase `φ = t / τ` (1 at the nominal end).
    pub phase: f64,
    /// Positions, one per DoF.
    pub y: Vec<f64>,
    /// Scaled velocities `z = τ ẏ`, one per DoF.
    pub z: Vec<f64>,
    /// The DMP's basis (built once at [`Dmp::start`]).
    basis: Basis,
    /// Scratch: basis activations at the three RK4 stages.
    psi: Vec<f64>,
}

impl Dmp {
    /// Fits a DMP to a demonstration by locally weighted regression of the forcing
    /// term, with `basis` basis functions. `τ` is the demonstration's duration, `y0`
    /// and `g` its first and last samples, `z0 = τ ẏ(0)`.
    pub fn fit(demo: &Trajectory, basis: usize) -> Result<Self, DmpError> {
        let b = Basis::new(basis)?;
        let n = demo.len();
        if n < 3 {
            return Err(DmpError::TooFewSamples(n));
        }
        let dofs = demo.dofs();
        let tau = demo.duration();
        let t0 = demo.times()[0];
        let yd = demo.velocities();
        let ydd = derivative(demo.times(), dofs, &yd);
        let y = demo.positions();
        let y0 = demo.sample(0).to_vec();
        let goal = demo.sample(n - 1).to_vec();
        let z0: Vec<f64> = yd[..dofs].iter().map(|v| tau * v).collect();
        let xs: Vec<f64> = demo.times().iter().map(|t| canonical((t - t0) / tau)).collect();

        let mut scaled = vec![true; dofs];
        let mut weights = vec![0.0; dofs * basis];
        for j in 0..dofs {
            let (lo, hi) = (0..n)
                .map(|k| y[k * dofs + j])
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(v), h.max(v)));
            let amp = goal[j] - y0[j];
            scaled[j] = amp.abs() > AMPLITUDE_FRACTION * (hi - lo) && amp.abs() > 1e-12;
            let a = if scaled[j] { amp } else { 1.0 };
            for i in 0..basis {
                let (mut num, mut den) = (0.0, 0.0);
                for k in 0..n {
                    let (yk, vk, ak) = (y[k * dofs + j], yd[k * dofs + j], ydd[k * dofs + j]);
                    let f_target = tau * tau * ak - ALPHA_Z * (BETA_Z * (goal[j] - yk) - tau * vk);
                    let s = xs[k] * a;
                    let psi = b.raw(xs[k], i);
                    num += psi * s * f_target;
                    den += psi * s * s;
                }
                weights[j * basis + i] = if den > 1e-300 { num / den } else { 0.0 };
            }
        }
        let dmp = Self { tau, basis, y0, z0, goal, scaled, weights };
        dmp.validate()?;
        Ok(dmp)
    }

    /// Builds a DMP from its parts (for generated databases, tests and benches).
    /// `weights` is row-major `F × basis`; every DoF is amplitude-scaled.
    pub fn from_parts(
        tau: f64,
        y0: Vec<f64>,
        z0: Vec<f64>,
        goal: Vec<f64>,
        basis: usize,
        weights: Vec<f64>,
    ) -> Result<Self, DmpError> {
        let scaled = vec![true; y0.len()];
        let dmp = Self { tau, basis, y0, z0, goal, scaled, weights };
        dmp.validate()?;
        Ok(dmp)
    }

    /// Checks shapes and finiteness: used after deserialising from a file.
    pub fn validate(&self) -> Result<(), DmpError> {
        if !(self.tau.is_finite() && self.tau > 0.0) {
            return Err(DmpError::BadDuration(self.tau));
        }
        if self.basis < 2 {
            return Err(DmpError::TooFewBasis(self.basis));
        }
        if self.basis > MAX_BASIS {
            return Err(DmpError::TooLarge { what: "basis", got: self.basis, max: MAX_BASIS });
        }
        let f = self.y0.len();
        if f == 0 {
            return Err(DmpError::Shape { what: "y0", got: 0, expected: 1 });
        }
        if f > MAX_DOFS {
            return Err(DmpError::TooLarge { what: "DoF", got: f, max: MAX_DOFS });
        }
        // Both factors are capped, so the product cannot wrap (it did, unchecked: a
        // `basis` of 7⁻¹ mod 2⁶⁴ times 7 DoF is 1, and one weight passed).
        let weights =
            f.checked_mul(self.basis).ok_or(DmpError::TooLarge { what: "basis", got: self.basis, max: MAX_BASIS })?;
        for (what, v, expected) in [("z0", &self.z0, f), ("goal", &self.goal, f), ("weights", &self.weights, weights)] {
            if v.len() != expected {
                return Err(DmpError::Shape { what, got: v.len(), expected });
            }
        }
        if self.scaled.len() != f {
            return Err(DmpError::Shape { what: "scaled", got: self.scaled.len(), expected: f });
        }
        for (what, v) in [("y0", &self.y0), ("z0", &self.z0), ("goal", &self.goal), ("weights", &self.weights)] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(DmpError::NonFinite(what));
            }
        }
        Ok(())
    }

    /// Degrees of freedom `F`.
    pub fn dofs(&self) -> usize {
        self.y0.len()
    }

    /// Basis functions per DoF.
    pub fn basis(&self) -> usize {
        self.basis
    }

    /// Duration τ \[s\].
    pub fn tau(&self) -> f64 {
        self.tau
    }

    /// Start positions `y0`.
    pub fn y0(&self) -> &[f64] {
        &self.y0
    }

    /// Phase-unit start velocities `z0 = τ ẏ(0)`.
    pub fn z0(&self) -> &[f64] {
        &self.z0
    }

    /// Goal `g`.
    pub fn goal(&self) -> &[f64] {
        &self.goal
    }

    /// Weights of DoF `n` (length `basis`).
    pub fn weights(&self, n: usize) -> &[f64] {
        &self.weights[n * self.basis..(n + 1) * self.basis]
    }

    /// The forcing-term amplitude of DoF `n`: `g − y0`, or 1 for an unscaled DoF.
    pub fn amplitude(&self, n: usize) -> f64 {
        if self.scaled[n] { self.goal[n] - self.y0[n] } else { 1.0 }
    }

    /// Changes the goal; takes effect at the next step. Non-finite values are refused.
    pub fn set_goal(&mut self, goal: &[f64]) -> Result<(), DmpError> {
        if goal.len() != self.dofs() {
            return Err(DmpError::Shape { what: "goal", got: goal.len(), expected: self.dofs() });
        }
        if goal.iter().any(|g| !g.is_finite()) {
            return Err(DmpError::NonFinite("goal"));
        }
        self.goal.copy_from_slice(goal);
        Ok(())
    }

    /// Changes the duration τ \[s\]; takes effect at the next step (same shape, new speed).
    pub fn set_tau(&mut self, tau: f64) -> Result<(), DmpError> {
        if !(tau.is_finite() && tau > 0.0) {
            return Err(DmpError::BadDuration(tau));
        }
        self.tau = tau;
        Ok(())
    }

    /// A fresh state at the start of the movement (allocates; do it before the loop).
    pub fn start(&self) -> DmpState {
        // validate() guaranteed basis >= 2, so Basis::new cannot fail; fall back to an
        // empty basis (step() then does nothing) rather than panic.
        let basis = Basis::new(self.basis).unwrap_or(Basis { centres: Vec::new(), widths: Vec::new() });
        DmpState { phase: 0.0, y: self.y0.clone(), z: self.z0.clone(), basis, psi: vec![0.0; 3 * self.basis] }
    }

    /// Advances `state` by `dt` \[s\] (a phase step `dt / τ`, RK4). Allocation-free.
    /// A state built by another DMP with a different shape is left untouched.
    pub fn step(&self, state: &mut DmpState, dt: f64) {
        let (b, f) = (self.basis, self.dofs());
        if state.y.len() != f || state.z.len() != f || state.psi.len() != 3 * b || state.basis.len() != b {
            return;
        }
        let h = dt / self.tau;
        let (p0, rest) = state.psi.split_at_mut(b);
        let (pm, p1) = rest.split_at_mut(b);
        let bf = &state.basis;
        let r0 = bf.activations(canonical(state.phase), p0);
        let rm = bf.activations(canonical(state.phase + 0.5 * h), pm);
        let r1 = bf.activations(canonical(state.phase + h), p1);
        for n in 0..f {
            let (w, a) = (self.weights(n), self.amplitude(n));
            let f0 = a * dot(&w[r0.clone()], &p0[r0.clone()]);
            let fm = a * dot(&w[rm.clone()], &pm[rm.clone()]);
            let f1 = a * dot(&w[r1.clone()], &p1[r1.clone()]);
            rk4_transform(&mut state.y[n], &mut state.z[n], self.goal[n], h, f0, fm, f1);
        }
        state.phase += h;
    }

    /// Rolls out from the start for `duration` \[s\], sampled at `samples` evenly spaced
    /// stamps (the first is the initial state). Fails only if the roll-out diverges to a
    /// non-finite value (absurd weights).
    pub fn rollout(&self, duration: f64, samples: usize) -> Result<Trajectory, crate::trajectory::TrajectoryError> {
        let f = self.dofs();
        let samples = samples.max(2);
        let dt = duration / (samples - 1) as f64;
        let mut state = self.start();
        let mut pos = Vec::with_capacity(samples * f);
        pos.extend_from_slice(&state.y);
        for _ in 1..samples {
            self.step(&mut state, dt);
            pos.extend_from_slice(&state.y);
        }
        let times = (0..samples).map(|k| crate::trajectory::lerp_time(0.0, duration, k, samples)).collect();
        Trajectory::new(times, f, pos)
    }
}
