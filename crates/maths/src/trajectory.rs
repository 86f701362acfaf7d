//! Sampled multi-DoF trajectories, resampling, and the trajectory distance of eq. 5.
//!
//! A [`Trajectory`] is a strictly increasing sequence of time stamps \[s\] with `F`
//! positions per stamp, stored row-major (`T × F`). Trajectories of different
//! lengths or durations are compared on a common *normalised phase*: both are
//! resampled to `T` samples evenly spaced over their own `[t_0, t_end]`.

use serde::{Deserialize, Serialize};

/// Why a trajectory could not be built or compared.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named by their messages
pub enum TrajectoryError {
    /// Fewer samples than the operation needs.
    #[error("trajectory has {got} samples; at least {need} are needed")]
    TooShort { got: usize, need: usize },
    /// A trajectory needs at least one degree of freedom.
    #[error("trajectory has no degrees of freedom")]
    NoDofs,
    /// `positions.len()` is not `times.len() × dofs`.
    #[error("{positions} position values do not fill {samples} samples × {dofs} DoF")]
    ShapeMismatch { samples: usize, dofs: usize, positions: usize },
    /// A time stamp or position is NaN or infinite.
    #[error("non-finite value at sample {sample} (column {column})")]
    NonFinite { sample: usize, column: usize },
    /// Time stamps must strictly increase.
    #[error("time does not increase at sample {sample}: {prev} s then {next} s")]
    NonMonotonicTime { sample: usize, prev: f64, next: f64 },
    /// Two trajectories compared with different DoF counts.
    #[error("DoF mismatch: {a} vs {b}")]
    DofMismatch { a: usize, b: usize },
    /// Per-DoF weights `c_n` of the wrong length or not finite and non-negative.
    #[error("{got} DoF weights given for {dofs} DoF, or a weight is negative/non-finite")]
    BadDofWeights { got: usize, dofs: usize },
}

/// A sampled trajectory: `T` strictly increasing time stamps \[s\] and `T × F` positions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    times: Vec<f64>,
    dofs: usize,
    positions: Vec<f64>,
}

impl Trajectory {
    /// Builds a trajectory, checking shape, finiteness and strictly increasing time.
    pub fn new(times: Vec<f64>, dofs: usize, positions: Vec<f64>) -> Result<Self, TrajectoryError> {
        if dofs == 0 {
            return Err(TrajectoryError::NoDofs);
        }
        if times.len() < 2 {
            return Err(TrajectoryError::TooShort { got: times.len(), need: 2 });
        }
        if positions.len() != times.len() * dofs {
            return Err(TrajectoryError::ShapeMismatch { samples: times.len(), dofs, positions: positions.len() });
        }
        for (k, t) in times.iter().enumerate() {
            if !t.is_finite() {
                return Err(TrajectoryError::NonFinite { sample: k, column: 0 });
            }
            if k > 0 && *t <= times[k - 1] {
                return Err(TrajectoryError::NonMonotonicTime { sample: k, prev: times[k - 1], next: *t });
            }
        }
        if let Some(i) = positions.iter().position(|v| !v.is_finite()) {
            return Err(TrajectoryError::NonFinite { sample: i / dofs, column: 1 + i % dofs });
        }
        Ok(Self { times, dofs, positions })
    }

    /// Samples `f(t, out)` at `samples` stamps evenly spaced over `[t0, t1]`.
    pub fn from_fn(
        t0: f64,
        t1: f64,
        samples: usize,
        dofs: usize,
        mut f: impl FnMut(f64, &mut [f64]),
    ) -> Result<Self, TrajectoryError> {
        if samples < 2 {
            return Err(TrajectoryError::TooShort { got: samples, need: 2 });
        }
        let times: Vec<f64> = (0..samples).map(|k| lerp_time(t0, t1, k, samples)).collect();
        let mut positions = vec![0.0; samples * dofs];
        for (k, row) in positions.chunks_exact_mut(dofs.max(1)).enumerate() {
            f(times[k], row);
        }
        Self::new(times, dofs, positions)
    }

    /// Number of samples `T`.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Always false: a trajectory holds at least two samples.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// Degrees of freedom `F`.
    pub fn dofs(&self) -> usize {
        self.dofs
    }

    /// Time stamps \[s\].
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Positions, row-major `T × F`.
    pub fn positions(&self) -> &[f64] {
        &self.positions
    }

    /// The `F` positions of sample `k`.
    pub fn sample(&self, k: usize) -> &[f64] {
        &self.positions[k * self.dofs..(k + 1) * self.dofs]
    }

    /// Duration `t_end − t_0` \[s\].
    pub fn duration(&self) -> f64 {
        self.times[self.times.len() - 1] - self.times[0]
    }

    /// Linear interpolation of DoF `n` at time `t` (clamped to the end samples).
    pub fn at(&self, t: f64, out: &mut [f64]) {
        let ts = &self.times;
        let last = ts.len() - 1;
        let (k, u) = if t <= ts[0] {
            (0, 0.0)
        } else if t >= ts[last] {
            (last - 1, 1.0)
        } else {
            // partition_point: first index with ts[i] > t; t is inside (ts[0], ts[last]).
            let hi = ts.partition_point(|&x| x <= t);
            let lo = hi - 1;
            (lo, (t - ts[lo]) / (ts[hi] - ts[lo]))
        };
        let a = self.sample(k);
        let b = self.sample(k + 1);
        for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
            *o = a + u * (b - a);
        }
    }

    /// Resamples to `samples` stamps evenly spaced over this trajectory's own
    /// `[t_0, t_end]` (linear interpolation).
    pub fn resample(&self, samples: usize) -> Result<Self, TrajectoryError> {
        let (t0, t1) = (self.times[0], self.times[self.len() - 1]);
        Self::from_fn(t0, t1, samples, self.dofs, |t, row| self.at(t, row))
    }

    /// Finite-difference velocities, row-major `T × F`: central differences inside,
    /// one-sided second-order differences at both ends.
    pub fn velocities(&self) -> Vec<f64> {
        derivative(&self.times, self.dofs, &self.positions)
    }

    /// True if both have the same stamps (to 1e-12 s) so no resampling is needed.
    fn same_time_base(&self, other: &Self) -> bool {
        self.len() == other.len() && self.times.iter().zip(&other.times).all(|(a, b)| (a - b).abs() <= 1e-12)
    }
}

/// The minimum-jerk (quintic smoothstep) profile `s³(10 − 15s + 6s²)` for `s ∈ [0, 1]`:
/// 0 → 1 with zero velocity and acceleration at both ends.
#[inline]
pub fn min_jerk(s: f64) -> f64 {
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// Time stamp `k` of `n` evenly spaced over `[t0, t1]`, exact at both ends.
pub(crate) fn lerp_time(t0: f64, t1: f64, k: usize, n: usize) -> f64 {
    if k + 1 == n { t1 } else { t0 + (t1 - t0) * (k as f64) / ((n - 1) as f64) }
}

/// Finite-difference derivative of row-major `T × F` samples over stamps `t`
/// (non-uniform spacing allowed; second-order accurate everywhere for T ≥ 3).
pub(crate) fn derivative(t: &[f64], dofs: usize, y: &[f64]) -> Vec<f64> {
    let n = t.len();
    let mut d = vec![0.0; y.len()];
    if n < 2 {
        return d;
    }
    if n == 2 {
        for j in 0..dofs {
            let v = (y[dofs + j] - y[j]) / (t[1] - t[0]);
            d[j] = v;
            d[dofs + j] = v;
        }
        return d;
    }
    // Three-point Lagrange derivative at x = t[at] over the stamps t[k0..k0+3].
    let three_point = |k0: usize, at: usize, j: usize| {
        let (x0, x1, x2) = (t[k0], t[k0 + 1], t[k0 + 2]);
        let (y0, y1, y2) = (y[k0 * dofs + j], y[(k0 + 1) * dofs + j], y[(k0 + 2) * dofs + j]);
        let x = t[at];
        y0 * (2.0 * x - x1 - x2) / ((x0 - x1) * (x0 - x2))
            + y1 * (2.0 * x - x0 - x2) / ((x1 - x0) * (x1 - x2))
            + y2 * (2.0 * x - x0 - x1) / ((x2 - x0) * (x2 - x1))
    };
    for j in 0..dofs {
        d[j] = three_point(0, 0, j);
        for k in 1..n - 1 {
            d[k * dofs + j] = three_point(k - 1, k, j);
        }
        d[(n - 1) * dofs + j] = three_point(n - 3, n - 1, j);
    }
    d
}

/// The trajectory distance of eq. 5,
/// `d(a, b) = (1/F) Σ_n (c_n / T) Σ_m (a_m^n − b_m^n)²`,
/// a mean *squared* difference. Both trajectories are compared on `samples` stamps
/// evenly spaced over each one's own duration (normalised phase); when both already
/// share a time base of that length, no resampling happens. `dof_weights` holds
/// `c_n` (`None`: all 1).
pub fn distance(
    a: &Trajectory,
    b: &Trajectory,
    dof_weights: Option<&[f64]>,
    samples: usize,
) -> Result<f64, TrajectoryError> {
    if a.dofs != b.dofs {
        return Err(TrajectoryError::DofMismatch { a: a.dofs, b: b.dofs });
    }
    if let Some(c) = dof_weights
        && (c.len() != a.dofs || c.iter().any(|w| !w.is_finite() || *w < 0.0))
    {
        return Err(TrajectoryError::BadDofWeights { got: c.len(), dofs: a.dofs });
    }
    if samples < 2 {
        return Err(TrajectoryError::TooShort { got: samples, need: 2 });
    }
    let resampled;
    let (a, b) = if a.len() == samples && a.same_time_base(b) {
        (a, b)
    } else {
        resampled = (a.resample(samples)?, b.resample(samples)?);
        (&resampled.0, &resampled.1)
    };
    Ok(distance_same_base(a.positions(), b.positions(), a.dofs, dof_weights))
}

/// Eq. 5 on two row-major `T × F` sample blocks of equal shape that already share a
/// time base. Used by learning code that compares many roll-outs on one base.
pub fn distance_same_base(a: &[f64], b: &[f64], dofs: usize, dof_weights: Option<&[f64]>) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    let samples = a.len() / dofs;
    let mut per_dof_sq = [0.0f64; 64];
    let mut total = 0.0;
    if dofs <= per_dof_sq.len() {
        for (ra, rb) in a.chunks_exact(dofs).zip(b.chunks_exact(dofs)) {
            for n in 0..dofs {
                let e = ra[n] - rb[n];
                per_dof_sq[n] += e * e;
            }
        }
        for (n, s) in per_dof_sq.iter().take(dofs).enumerate() {
            total += dof_weights.map_or(1.0, |c| c[n]) * s;
        }
    } else {
        for (k, (x, y)) in a.iter().zip(b).enumerate() {
            let e = x - y;
            total += dof_weights.map_or(1.0, |c| c[k % dofs]) * e * e;
        }
    }
    total / (dofs as f64 * samples as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(n: usize, slope: f64) -> Trajectory {
        Trajectory::from_fn(0.0, 1.0, n, 1, |t, y| y[0] = slope * t).unwrap()
    }

    #[test]
    fn rejects_bad_input() {
        assert!(matches!(Trajectory::new(vec![0.0], 1, vec![0.0]), Err(TrajectoryError::TooShort { .. })));
        assert!(matches!(Trajectory::new(vec![0.0, 1.0], 2, vec![0.0; 3]), Err(TrajectoryError::ShapeMismatch { .. })));
        assert!(matches!(
            Trajectory::new(vec![0.0, 1.0, 1.0], 1, vec![0.0; 3]),
            Err(TrajectoryError::NonMonotonicTime { sample: 2, .. })
        ));
        assert!(matches!(
            Trajectory::new(vec![0.0, 1.0], 1, vec![0.0, f64::NAN]),
            Err(TrajectoryError::NonFinite { sample: 1, column: 1 })
        ));
    }

    #[test]
    fn distance_of_constant_offset_is_its_square() {
        let a = Trajectory::from_fn(0.0, 2.0, 101, 2, |t, y| {
            y[0] = t.sin();
            y[1] = t;
        })
        .unwrap();
        let b = Trajectory::from_fn(0.0, 2.0, 101, 2, |t, y| {
            y[0] = t.sin() + 0.5;
            y[1] = t - 1.0;
        })
        .unwrap();
        // (1/F) Σ_n c_n·e_n² = (0.25 + 1) / 2
        let d = distance(&a, &b, None, 101).unwrap();
        assert!((d - 0.625).abs() < 1e-12, "{d}");
        let dw = distance(&a, &b, Some(&[2.0, 0.0]), 101).unwrap();
        assert!((dw - 0.25).abs() < 1e-12, "{dw}");
    }

    #[test]
    fn distance_compares_on_normalised_phase() {
        // Same shape over different durations and sample counts: distance 0.
        let a = ramp(11, 1.0);
        let b = Trajectory::from_fn(0.0, 3.0, 31, 1, |t, y| y[0] = t / 3.0).unwrap();
        assert!(distance(&a, &b, None, 50).unwrap() < 1e-24);
        assert!(distance(&ramp(11, 1.0), &ramp(11, 2.0), None, 11).unwrap() > 0.3);
    }

    #[test]
    fn velocities_are_exact_for_quadratics_on_uneven_stamps() {
        let times = vec![0.0, 0.1, 0.35, 0.4, 0.9, 1.0];
        let pos: Vec<f64> = times.iter().map(|t| 3.0 * t * t - t + 2.0).collect();
        let tr = Trajectory::new(times.clone(), 1, pos).unwrap();
        for (v, t) in tr.velocities().iter().zip(&times) {
            assert!((v - (6.0 * t - 1.0)).abs() < 1e-9, "{v} at {t}");
        }
    }

    #[test]
    fn resample_keeps_end_points() {
        let tr = ramp(7, 2.0).resample(13).unwrap();
        assert_eq!(tr.len(), 13);
        assert_eq!(tr.times()[12], 1.0);
        assert!((tr.sample(12)[0] - 2.0).abs() < 1e-15);
    }
}
