//! Baselines tuned as carefully as the method, on validation states only: the identity, an
//! initial metric (MDS, least squares) at the best `α_m` of a sweep, and a diagonal metric
//! `diag(a₁ … a_N)` found by a pattern search over `log a_i` from the best isotropic one.
//! `reblend reproduce reaching` reports them beside the learned metric, and `reblend eval`
//! offers them as methods (`identity-tuned`, `init-tuned`, `diagonal-tuned`).
//!
//! **What tuning can see.** A tuner gets a [`Validation`] set and a per-state score
//! `score(q, metric, α_m)` (lower is better) and calls the score only at the validation
//! states: nothing else reaches it. A `Validation` is built against the states that will
//! be scored and refuses any of them ([`Validation::new`]).
//!
//! **Budgets** (validation-set evaluations of a candidate, each over every validation
//! state): a scale sweep tries [`SWEEP`] values of `α_m`, log-spaced over five decades
//! around the database's spacing (`α_m m²` = 0.01 … 1000 for the median nearest-neighbour
//! distance `m` between entries); the diagonal search starts at the isotropic optimum and
//! takes at most [`DIAGONAL_MOVES`] moves per step size, halving the step from half a decade
//! to 1/32 of one, each move scoring the `2N` neighbours.

use anyhow::{Result, bail};
use reblend_maths::metric::Metric;
use serde::Serialize;

/// Values of `α_m` a scale sweep tries: 20 per decade over five decades.
pub const SWEEP: usize = 101;
/// Most moves of the diagonal search at one step size.
pub const DIAGONAL_MOVES: usize = 12;
/// The diagonal search's step sizes in decades of `a_i`, in order.
const STEPS: [f64; 5] = [0.5, 0.25, 0.125, 0.0625, 0.03125];
/// Two states closer than this (per component) are the same state.
const SAME: f64 = 1e-9;

/// The states tuning may use, none of them a scored state.
#[derive(Debug, Clone)]
pub struct Validation {
    states: Vec<Vec<f64>>,
}

impl Validation {
    /// The validation set `states`, refused if it is empty, if dimensions disagree, or if
    /// any state is one of `scored` (the states the tuned methods will be scored at).
    pub fn new(states: Vec<Vec<f64>>, scored: &[Vec<f64>]) -> Result<Self> {
        let Some(n) = states.first().map(Vec::len) else { bail!("the validation set is empty") };
        if let Some(q) = states.iter().chain(scored).find(|q| q.len() != n) {
            bail!("validation and scored states must all have {n} components; {q:?} has {}", q.len());
        }
        for v in &states {
            if let Some(s) = scored.iter().find(|s| s.iter().zip(v).all(|(a, b)| (a - b).abs() <= SAME)) {
                bail!(
                    "validation state {v:?} is the scored state {s:?}: tuning must never see the states it is scored at"
                );
            }
        }
        Ok(Self { states })
    }

    /// How many states.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// Always false (an empty set is refused).
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// The mean of `score` over the states.
    fn loss(&self, metric: &Metric, alpha_m: f64, score: &mut dyn FnMut(&[f64], &Metric, f64) -> f64) -> f64 {
        self.states.iter().map(|q| score(q, metric, alpha_m)).sum::<f64>() / self.states.len() as f64
    }
}

/// A tuned baseline: its metric, `α_m`, what it scored on the validation set and what
/// tuning it cost.
#[derive(Debug, Clone)]
pub struct Tuned {
    /// Its name in tables and on the command line.
    pub name: &'static str,
    /// The metric.
    pub metric: Metric,
    /// Its `α_m`.
    pub alpha_m: f64,
    /// The mean validation score of the choice.
    pub validation_loss: f64,
    /// Validation-set evaluations tuning took.
    pub evaluations: usize,
}

/// A [`Tuned`] as `results.json` holds it.
#[derive(Serialize)]
pub struct TunedRow {
    pub name: &'static str,
    /// `α_m M`, rows.
    pub alpha_m_times_m: Vec<Vec<f64>>,
    pub alpha_m: f64,
    pub validation_loss: f64,
    pub evaluations: usize,
}

impl Tuned {
    /// `α_m M`, rows.
    pub fn scaled_m(&self) -> Vec<Vec<f64>> {
        self.metric.m_rows().iter().map(|r| r.iter().map(|v| v * self.alpha_m).collect()).collect()
    }

    /// Its row of `results.json`.
    pub fn row(&self) -> TunedRow {
        TunedRow {
            name: self.name,
            alpha_m_times_m: self.scaled_m(),
            alpha_m: self.alpha_m,
            validation_loss: self.validation_loss,
            evaluations: self.evaluations,
        }
    }
}

/// The median over entries of the squared distance under `metric` to the nearest other
/// entry (`qs` row-major, `n` components): the database's spacing, which sets the range
/// of `α_m` worth trying.
pub fn spacing_sq(metric: &Metric, qs: &[f64], n: usize) -> f64 {
    let rows: Vec<&[f64]> = qs.chunks_exact(n).collect();
    let mut nearest: Vec<f64> = rows
        .iter()
        .enumerate()
        .map(|(i, a)| {
            rows.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, b)| metric.dist_sq(a, b)).fold(f64::MAX, f64::min)
        })
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    nearest.sort_by(f64::total_cmp);
    nearest.get(nearest.len() / 2).copied().unwrap_or(1.0)
}

/// `metric` at the best `α_m` of a log-spaced sweep of [`SWEEP`] values, `α_m m²` from
/// 0.01 to 1000 for the database's [`spacing_sq`] `m²`.
pub fn tune_scale(
    name: &'static str,
    metric: &Metric,
    qs: &[f64],
    validation: &Validation,
    score: &mut dyn FnMut(&[f64], &Metric, f64) -> f64,
) -> Tuned {
    let d2 = spacing_sq(metric, qs, metric.dim());
    let mut best = (f64::INFINITY, 1.0);
    for k in 0..SWEEP {
        let alpha = 10f64.powf(-2.0 + 5.0 * k as f64 / (SWEEP - 1) as f64) / d2;
        let loss = validation.loss(metric, alpha, score);
        if loss < best.0 {
            best = (loss, alpha);
        }
    }
    Tuned { name, metric: metric.clone(), alpha_m: best.1, validation_loss: best.0, evaluations: SWEEP }
}

/// The diagonal metric `diag(a₁ … a_N)` (`α_m` = 1) with the best validation score a
/// pattern search over `log₁₀ a_i` finds, starting from `isotropic` (a tuned identity):
/// at each step size (half a decade down to 1/32 of one), move to the best of the `2N` neighbours `± step` along
/// one axis while it improves (at most [`DIAGONAL_MOVES`] moves), then halve the step.
pub fn tune_diagonal(
    isotropic: &Tuned,
    validation: &Validation,
    score: &mut dyn FnMut(&[f64], &Metric, f64) -> f64,
) -> Result<Tuned> {
    let n = isotropic.metric.dim();
    let diagonal = |u: &[f64]| {
        let mut z = vec![0.0; n * n];
        for (i, ui) in u.iter().enumerate() {
            z[i * n + i] = 10f64.powf(0.5 * ui);
        }
        Metric::from_z(n, &z)
    };
    let mut u = vec![isotropic.alpha_m.log10(); n];
    let mut best = validation.loss(&diagonal(&u)?, 1.0, score);
    let mut evaluations = 1;
    for step in STEPS {
        for _ in 0..DIAGONAL_MOVES {
            let mut found: Option<(f64, Vec<f64>)> = None;
            for i in 0..n {
                for sign in [-1.0, 1.0] {
                    let mut v = u.clone();
                    v[i] += sign * step;
                    let loss = validation.loss(&diagonal(&v)?, 1.0, score);
                    evaluations += 1;
                    if loss < found.as_ref().map_or(best, |f| f.0) {
                        found = Some((loss, v));
                    }
                }
            }
            match found {
                Some((loss, v)) => (best, u) = (loss, v),
                None => break,
            }
        }
    }
    Ok(Tuned { name: "diagonal, tuned", metric: diagonal(&u)?, alpha_m: 1.0, validation_loss: best, evaluations })
}

/// The tuned baselines: the identity and each of `inits` at their best `α_m`, then the
/// diagonal metric from the tuned identity; all on `validation`, through `score` only.
pub fn tune_all(
    inits: &[(&'static str, &Metric)],
    qs: &[f64],
    validation: &Validation,
    score: &mut dyn FnMut(&[f64], &Metric, f64) -> f64,
) -> Result<Vec<Tuned>> {
    let n = validation.states[0].len();
    let identity = tune_scale("identity, tuned α_m", &Metric::identity(n), qs, validation, score);
    let mut out = vec![identity.clone()];
    for (name, m) in inits {
        out.push(tune_scale(name, m, qs, validation, score));
    }
    out.push(tune_diagonal(&identity, validation, score)?);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A toy score: the blend's distance to the best scale `α* I` (known optimum).
    fn toy(q: &[f64], m: &Metric, alpha: f64) -> f64 {
        let a = m.m_rows();
        (alpha * a[0][0] / 300.0).ln().abs() + (alpha * a[1][1] / 30.0).ln().abs() + 1e-6 * q[0]
    }

    fn grid() -> Vec<f64> {
        [0.0, 0.1, 0.2].iter().flat_map(|&x| [0.0, 0.1].map(move |y| [x, y])).flatten().collect()
    }

    #[test]
    fn tuning_calls_the_score_only_at_validation_states() {
        let validation_states: Vec<Vec<f64>> = (0..7).map(|k| vec![0.013 * k as f64, 0.05]).collect();
        let scored: Vec<Vec<f64>> = (0..5).map(|k| vec![0.011 * k as f64 + 0.001, 0.06]).collect();
        let v = Validation::new(validation_states.clone(), &scored).unwrap();
        let mut seen = Vec::new();
        let mut score = |q: &[f64], m: &Metric, a: f64| {
            seen.push(q.to_vec());
            toy(q, m, a)
        };
        let mds = Metric::from_z(2, &[2.0, 0.0, 0.0, 1.0]).unwrap();
        let tuned = tune_all(&[("mds", &mds)], &grid(), &v, &mut score).unwrap();
        assert_eq!(tuned.len(), 3);
        let evaluations: usize = tuned.iter().map(|t| t.evaluations).sum();
        assert_eq!(seen.len(), evaluations * validation_states.len());
        assert!(seen.iter().all(|q| validation_states.contains(q) && !scored.contains(q)));
        // The diagonal search finds the anisotropic optimum the isotropic sweep cannot.
        let d = tuned[2].scaled_m();
        assert!((d[0][0] / 300.0 - 1.0).abs() < 0.08 && (d[1][1] / 30.0 - 1.0).abs() < 0.08, "{d:?}");
        assert!(tuned[2].validation_loss < tuned[0].validation_loss);
        assert!(tuned[2].evaluations > 1 && tuned[0].evaluations == SWEEP);
    }

    #[test]
    fn a_validation_set_refuses_the_scored_states_and_bad_shapes() {
        let scored = vec![vec![0.7, 0.55], vec![0.9, 0.65]];
        let e = Validation::new(vec![vec![0.8, 0.6], vec![0.9, 0.65]], &scored).unwrap_err().to_string();
        assert!(e.contains("[0.9, 0.65]") && e.contains("never see"), "{e}");
        assert!(Validation::new(vec![], &scored).unwrap_err().to_string().contains("empty"));
        assert!(Validation::new(vec![vec![0.8]], &scored).unwrap_err().to_string().contains("components"));
        assert_eq!(Validation::new(vec![vec![0.8, 0.6]], &scored).unwrap().len(), 1);
    }

    #[test]
    fn the_sweep_spans_the_databases_spacing() {
        // Spacing 0.1 on the grid: m² = 0.01, so α_m from 1 to 1e5.
        assert!((spacing_sq(&Metric::identity(2), &grid(), 2) - 0.01).abs() < 1e-12);
        let v = Validation::new(vec![vec![0.05, 0.05]], &[]).unwrap();
        let t = tune_scale("id", &Metric::identity(2), &grid(), &v, &mut |_q, _m, a| (a.ln() - 224f64.ln()).abs());
        assert!((t.alpha_m / 224.0 - 1.0).abs() < 0.07, "{}", t.alpha_m);
    }
}
