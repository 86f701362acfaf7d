//! Metric reinforcement learning with PoWER (Kober & Peters), Sec. IV-C.
//!
//! The parameters are the upper triangle of a symmetric `Z` (`N(N+1)/2` values, row-major,
//! `i ≤ j`), optionally followed by `log α_m`; `M = ZᵀZ`. Each update draws `K` roll-outs
//! `θ_j = θ + ε_j`, `ε ~ N(0, σ² I)`, at one state `q_rl`, and moves `θ` to the
//! reward-weighted mean of the `n_best` best roll-outs of the *whole history* (importance
//! sampling): `θ ← θ + Σ r_j (θ_j − θ) / Σ r_j`. After every update the reward of the mean
//! parameters is evaluated and reported — not the best roll-out, which hides collapses.
//! Everything is driven by a seeded [`Rng`]: the same seed gives bit-identical results.

use crate::metric::Metric;
use crate::rng::Rng;

/// A task that scores the execution of a blended policy. The same learner serves the
/// synthetic task and, later, simulated or real robot tasks.
pub trait Task {
    /// Dimension `N` of the environment state.
    fn state_dim(&self) -> usize;

    /// The database states `q_k`, row-major `M × N`.
    fn database_states(&self) -> &[f64];

    /// Reward of executing the blend with the normalised `weights` (one per database
    /// entry, fixed over the run) at environment state `q`. Higher is better, ≥ 0.
    fn reward_with_weights(&mut self, q: &[f64], weights: &[f64]) -> f64;

    /// Reward of executing the blend with `metric` and `alpha_m` at `q` (eq. 3 weights).
    fn reward(&mut self, q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        let qs = self.database_states().to_vec();
        let mut w = vec![0.0; qs.len() / self.state_dim()];
        metric.weights(q, &qs, alpha_m, &mut w);
        self.reward_with_weights(q, &w)
    }

    /// Rewards of a batch of independent roll-outs, in the batch's order: `batch[i]` is the
    /// state, metric and `α_m` of roll-out `i`. PoWER hands each update's roll-outs over as
    /// one batch, so a task may execute them at once (on several robots); the result must
    /// be what [`reward`](Self::reward) called on each in order gives. The default does
    /// exactly that, and stops at the first roll-out that fails ([`failure`](Self::failure);
    /// the rest score 0).
    fn rewards(&mut self, batch: &[Rollout<'_>]) -> Vec<f64> {
        let mut out = vec![0.0; batch.len()];
        for (r, b) in out.iter_mut().zip(batch) {
            *r = self.reward(b.q, b.metric, b.alpha_m);
            if self.failure().is_some() {
                break;
            }
        }
        out
    }

    /// Why the task could not score the last roll-out (an execution that failed, an
    /// interruption); PoWER stops with [`PowerError::Task`]. Tasks that cannot fail: `None`.
    fn failure(&mut self) -> Option<String> {
        None
    }

    /// Reward of the nearest-neighbour baseline: the one entry nearest to `q` in the
    /// Euclidean metric, executed alone.
    fn reward_nearest(&mut self, q: &[f64]) -> f64 {
        let n = self.state_dim();
        let qs = self.database_states().to_vec();
        let nearest = qs
            .chunks_exact(n)
            .map(|qk| qk.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum::<f64>())
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(0, |(k, _)| k);
        let mut w = vec![0.0; qs.len() / n];
        w[nearest] = 1.0;
        self.reward_with_weights(q, &w)
    }
}

/// One roll-out of a batch ([`Task::rewards`]): where, and with which metric and `α_m`.
#[derive(Debug, Clone, Copy)]
pub struct Rollout<'a> {
    /// The environment state.
    pub q: &'a [f64],
    /// The metric.
    pub metric: &'a Metric,
    /// Its `α_m`.
    pub alpha_m: f64,
}

/// A task whose reward at any `q` is the mean of `inner`'s rewards at several learning
/// states (learning from several states at once goes beyond the paper, which learned at
/// one). Pass any of them as PoWER's `q_rl`: it is ignored.
pub struct MeanOver<'a> {
    /// The task that scores each state.
    pub inner: &'a mut dyn Task,
    /// The learning states, each of the inner task's dimension.
    pub states: Vec<Vec<f64>>,
}

impl Task for MeanOver<'_> {
    fn state_dim(&self) -> usize {
        self.inner.state_dim()
    }
    fn database_states(&self) -> &[f64] {
        self.inner.database_states()
    }
    fn reward_with_weights(&mut self, _q: &[f64], _weights: &[f64]) -> f64 {
        0.0 // never called: `reward` is overridden
    }
    fn reward(&mut self, _q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        let n = self.states.len().max(1) as f64;
        let mut sum = 0.0;
        for q in &self.states {
            sum += self.inner.reward(q, metric, alpha_m);
            if self.inner.failure().is_some() {
                return 0.0;
            }
        }
        sum / n
    }
    /// Every roll-out at every learning state, as one batch of the inner task's (roll-out
    /// major, in the order [`reward`](Task::reward) executes them), each roll-out's mean
    /// then taken in the same order of additions.
    fn rewards(&mut self, batch: &[Rollout<'_>]) -> Vec<f64> {
        let flat: Vec<Rollout<'_>> = batch
            .iter()
            .flat_map(|b| self.states.iter().map(move |q| Rollout { q, metric: b.metric, alpha_m: b.alpha_m }))
            .collect();
        let rewards = self.inner.rewards(&flat);
        if self.inner.failure().is_some() {
            return vec![0.0; batch.len()];
        }
        let n = self.states.len().max(1) as f64;
        let per = self.states.len();
        (0..batch.len()).map(|i| rewards[i * per..(i + 1) * per].iter().fold(0.0, |s, r| s + r) / n).collect()
    }
    fn failure(&mut self) -> Option<String> {
        self.inner.failure()
    }
}

/// PoWER settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PowerConfig {
    /// Updates to run.
    pub updates: usize,
    /// Roll-outs per update (K).
    pub rollouts: usize,
    /// Best roll-outs of the history used in each update (importance sampling).
    pub n_best: usize,
    /// Exploration standard deviation σ (constant), in parameter units.
    pub sigma: f64,
    /// Also learn `log α_m`.
    pub learn_alpha: bool,
    /// Seed of the exploration noise.
    pub seed: u64,
}

impl Default for PowerConfig {
    fn default() -> Self {
        Self { updates: 30, rollouts: 8, n_best: 8, sigma: 0.3, learn_alpha: false, seed: 1 }
    }
}

/// Why PoWER could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PowerError {
    /// A setting is out of range.
    #[error("{0}")]
    BadConfig(String),
    /// The task could not score a roll-out (see [`Task::failure`]).
    #[error("{0}")]
    Task(String),
    /// `q_rl` does not fit the task.
    #[error("q_rl has {got} components; the task's state has {expected}")]
    StateDim {
        /// Components given.
        got: usize,
        /// Components expected.
        expected: usize,
    },
}

/// One update's record.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct UpdateRecord {
    /// Update number, 1-based.
    pub update: usize,
    /// Reward of the mean parameters after this update.
    pub mean_reward: f64,
    /// Best roll-out reward of this update.
    pub best_rollout: f64,
}

/// One roll-out's record (for a CSV of every roll-out).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RolloutRecord {
    /// Update it belongs to, 1-based (0: the initial parameters).
    pub update: usize,
    /// Roll-out within the update, 1-based; 0 is the evaluation of the mean parameters
    /// after the update (before the first: of the initial parameters).
    pub rollout: usize,
    /// Its parameters θ: the upper triangle of `Z`, then `log α_m` when learned.
    pub theta: Vec<f64>,
    /// Its reward.
    pub reward: f64,
}

/// Watches a PoWER run.
pub trait Observer {
    /// After every roll-out and every evaluation of the mean parameters.
    fn rollout(&mut self, _r: &RolloutRecord) {}
    /// After every update, with the metric and `α_m` of the new mean parameters.
    fn update(&mut self, _r: &UpdateRecord, _metric: &Metric, _alpha_m: f64) {}
}

struct Progress<F>(F);

impl<F: FnMut(&UpdateRecord)> Observer for Progress<F> {
    fn update(&mut self, r: &UpdateRecord, _: &Metric, _: f64) {
        (self.0)(r)
    }
}

/// The metric and `α_m` of parameters `theta` (see the module doc).
pub fn decode_theta(n: usize, theta: &[f64], learn_alpha: bool, alpha_m: f64) -> (Metric, f64) {
    decode(n, theta, learn_alpha, alpha_m)
}

/// The result of a PoWER run.
#[derive(Debug, Clone, PartialEq)]
pub struct PowerResult {
    /// The learned metric (from the final mean parameters).
    pub metric: Metric,
    /// The learned `α_m` (unchanged unless `learn_alpha`).
    pub alpha_m: f64,
    /// Reward of the initial parameters.
    pub initial_reward: f64,
    /// One record per update.
    pub history: Vec<UpdateRecord>,
}

/// The symmetric `Z` (row-major `n × n`) from its upper triangle.
pub fn z_from_upper(n: usize, upper: &[f64]) -> Vec<f64> {
    let mut z = vec![0.0; n * n];
    let mut k = 0;
    for i in 0..n {
        for j in i..n {
            z[i * n + j] = upper[k];
            z[j * n + i] = upper[k];
            k += 1;
        }
    }
    z
}

/// The upper triangle of a (symmetric) `Z`, row-major.
pub fn upper_of(n: usize, z: &[f64]) -> Vec<f64> {
    (0..n).flat_map(|i| (i..n).map(move |j| z[i * n + j])).collect()
}

fn decode(n: usize, theta: &[f64], learn_alpha: bool, alpha_m: f64) -> (Metric, f64) {
    let u = n * (n + 1) / 2;
    let z = z_from_upper(n, &theta[..u]);
    // Z comes from finite parameters: from_z only fails on non-finite input.
    let metric = Metric::from_z(n, &z).unwrap_or_else(|_| Metric::identity(n));
    let alpha = if learn_alpha { theta[u].exp().min(1e12) } else { alpha_m };
    (metric, alpha)
}

/// Runs PoWER at `q_rl` from `initial` (its symmetric square root `Z` is the start).
pub fn power(
    task: &mut dyn Task,
    q_rl: &[f64],
    initial: &Metric,
    alpha_m: f64,
    cfg: &PowerConfig,
    progress: impl FnMut(&UpdateRecord),
) -> Result<PowerResult, PowerError> {
    power_observed(task, q_rl, initial, alpha_m, cfg, &mut Progress(progress))
}

/// [`power`], reporting every roll-out and update to `observer`.
pub fn power_observed(
    task: &mut dyn Task,
    q_rl: &[f64],
    initial: &Metric,
    alpha_m: f64,
    cfg: &PowerConfig,
    observer: &mut dyn Observer,
) -> Result<PowerResult, PowerError> {
    let n = task.state_dim();
    if q_rl.len() != n {
        return Err(PowerError::StateDim { got: q_rl.len(), expected: n });
    }
    if initial.dim() != n {
        return Err(PowerError::BadConfig(format!("initial metric has dimension {}, the task {n}", initial.dim())));
    }
    if cfg.updates == 0 {
        return Err(PowerError::BadConfig("updates must be at least 1".into()));
    }
    if cfg.rollouts == 0 || cfg.n_best == 0 {
        return Err(PowerError::BadConfig("rollouts and n_best must be at least 1".into()));
    }
    if !(cfg.sigma.is_finite() && cfg.sigma > 0.0) {
        return Err(PowerError::BadConfig(format!("sigma must be positive and finite, got {}", cfg.sigma)));
    }
    if !(alpha_m.is_finite() && alpha_m > 0.0) {
        return Err(PowerError::BadConfig(format!("alpha_m must be positive and finite, got {alpha_m}")));
    }
    let mut rng = Rng::new(cfg.seed);
    let mut theta = upper_of(n, initial.z());
    if cfg.learn_alpha {
        theta.push(alpha_m.ln());
    }
    // Each batch of parameters is decoded and scored at once ([`Task::rewards`]), then
    // reported roll-out by roll-out in its order: the samples are drawn in the rng's order
    // first, so the result does not depend on how the task executes the batch.
    let eval = |task: &mut dyn Task,
                thetas: &[Vec<f64>],
                update: usize,
                first: usize,
                observer: &mut dyn Observer|
     -> Result<Vec<f64>, PowerError> {
        let decoded: Vec<(Metric, f64)> = thetas.iter().map(|t| decode(n, t, cfg.learn_alpha, alpha_m)).collect();
        let batch: Vec<Rollout<'_>> =
            decoded.iter().map(|(m, a)| Rollout { q: q_rl, metric: m, alpha_m: *a }).collect();
        let raw = task.rewards(&batch);
        if let Some(why) = task.failure() {
            return Err(PowerError::Task(why));
        }
        let mut out = Vec::with_capacity(thetas.len());
        for (k, (theta, r)) in thetas.iter().zip(raw).enumerate() {
            let r = if r.is_finite() { r.max(0.0) } else { 0.0 };
            let rollout = if first == 0 { 0 } else { first + k };
            observer.rollout(&RolloutRecord { update, rollout, theta: theta.clone(), reward: r });
            out.push(r);
        }
        Ok(out)
    };
    let initial_reward = eval(task, std::slice::from_ref(&theta), 0, 0, observer)?[0];
    let mut history: Vec<(f64, Vec<f64>)> = Vec::with_capacity(cfg.updates * cfg.rollouts);
    let mut records = Vec::with_capacity(cfg.updates);
    for update in 1..=cfg.updates {
        let samples: Vec<Vec<f64>> =
            (0..cfg.rollouts).map(|_| theta.iter().map(|t| t + cfg.sigma * rng.normal()).collect()).collect();
        let rewards = eval(task, &samples, update, 1, observer)?;
        let best_rollout = rewards.iter().fold(0.0f64, |b, r| b.max(*r));
        history.extend(rewards.into_iter().zip(samples));
        // Importance sampling: the n_best highest rewards of the whole history
        // (stable sort: ties keep their order, so runs are reproducible).
        let mut order: Vec<usize> = (0..history.len()).collect();
        order.sort_by(|&a, &b| history[b].0.total_cmp(&history[a].0));
        let best = &order[..cfg.n_best.min(order.len())];
        let total: f64 = best.iter().map(|&k| history[k].0).sum();
        if total > 0.0 {
            let mut step = vec![0.0; theta.len()];
            for &k in best {
                let (r, ref s) = history[k];
                for ((st, si), t) in step.iter_mut().zip(s).zip(&theta) {
                    *st += r * (si - t);
                }
            }
            for (t, st) in theta.iter_mut().zip(&step) {
                *t += st / total;
            }
        }
        let mean_reward = eval(task, std::slice::from_ref(&theta), update, 0, observer)?[0];
        let rec = UpdateRecord { update, mean_reward, best_rollout };
        let (m, a) = decode(n, &theta, cfg.learn_alpha, alpha_m);
        observer.update(&rec, &m, a);
        records.push(rec);
    }
    let (metric, alpha_m) = decode(n, &theta, cfg.learn_alpha, alpha_m);
    Ok(PowerResult { metric, alpha_m, initial_reward, history: records })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A toy task: the reward is high when the weights put all mass on entry 1.
    struct Toy {
        qs: Vec<f64>,
    }

    impl Task for Toy {
        fn state_dim(&self) -> usize {
            2
        }
        fn database_states(&self) -> &[f64] {
            &self.qs
        }
        fn reward_with_weights(&mut self, _q: &[f64], w: &[f64]) -> f64 {
            (-(1.0 - w[1]).powi(2) * 10.0).exp()
        }
    }

    fn toy() -> Toy {
        // q_rl = (0, 0); entry 1 is nearer along y than x: a metric that stretches x wins.
        Toy { qs: vec![1.0, 0.0, 0.0, 1.5, -1.0, 0.2] }
    }

    #[test]
    fn power_improves_a_toy_reward_and_is_reproducible() {
        let cfg = PowerConfig { updates: 25, seed: 3, ..Default::default() };
        let run = || power(&mut toy(), &[0.0, 0.0], &Metric::identity(2), 1.0, &cfg, |_| {}).unwrap();
        let a = run();
        let last = a.history.last().unwrap().mean_reward;
        assert!(last > a.initial_reward + 0.2, "{} -> {last}", a.initial_reward);
        let b = run();
        assert_eq!(a, b, "same seed, bit-identical result");
        let c =
            power(&mut toy(), &[0.0, 0.0], &Metric::identity(2), 1.0, &PowerConfig { seed: 4, ..cfg }, |_| {}).unwrap();
        assert_ne!(a.metric, c.metric, "another seed explores differently");
    }

    /// The toy, scoring each batch in reverse (as robots finishing out of order would) and
    /// putting the rewards back in the batch's order; it keeps every batch's size.
    struct Batching {
        toy: Toy,
        sizes: Vec<usize>,
    }

    impl Task for Batching {
        fn state_dim(&self) -> usize {
            2
        }
        fn database_states(&self) -> &[f64] {
            &self.toy.qs
        }
        fn reward_with_weights(&mut self, q: &[f64], w: &[f64]) -> f64 {
            self.toy.reward_with_weights(q, w)
        }
        fn rewards(&mut self, batch: &[Rollout<'_>]) -> Vec<f64> {
            self.sizes.push(batch.len());
            let mut out = vec![0.0; batch.len()];
            for (i, b) in batch.iter().enumerate().rev() {
                out[i] = self.reward(b.q, b.metric, b.alpha_m);
            }
            out
        }
    }

    struct Order(Vec<(usize, usize, f64)>);
    impl Observer for Order {
        fn rollout(&mut self, r: &RolloutRecord) {
            self.0.push((r.update, r.rollout, r.reward));
        }
    }

    #[test]
    fn an_update_is_one_batch_scored_as_one_roll_out_at_a_time_and_reported_in_order() {
        let cfg = PowerConfig { updates: 6, rollouts: 4, seed: 9, learn_alpha: true, ..Default::default() };
        let (q, id) = ([0.0, 0.0], Metric::identity(2));
        let mut seq = Order(Vec::new());
        let a = power_observed(&mut toy(), &q, &id, 1.0, &cfg, &mut seq).unwrap();
        let mut batching = Batching { toy: toy(), sizes: Vec::new() };
        let mut bat = Order(Vec::new());
        let b = power_observed(&mut batching, &q, &id, 1.0, &cfg, &mut bat).unwrap();
        assert_eq!(a, b, "batched, the same result bit for bit");
        assert_eq!(seq.0, bat.0, "the same roll-outs, rewards and order");
        // The initial parameters, then per update: its roll-outs together, then the mean.
        let mut sizes = vec![1];
        for _ in 0..cfg.updates {
            sizes.extend([cfg.rollouts, 1]);
        }
        assert_eq!(batching.sizes, sizes);
        let order: Vec<(usize, usize)> = bat.0.iter().map(|r| (r.0, r.1)).collect();
        let mut want = vec![(0, 0)];
        for u in 1..=cfg.updates {
            want.extend((1..=cfg.rollouts).map(|k| (u, k)));
            want.push((u, 0));
        }
        assert_eq!(order, want, "reported in roll-out order");
        // Several learning states: each batch holds every roll-out at every state.
        let mut inner = Batching { toy: toy(), sizes: Vec::new() };
        let mut over = MeanOver { inner: &mut inner, states: vec![vec![0.0, 0.0], vec![0.5, 0.1], vec![-0.3, 0.2]] };
        let c = power_observed(&mut over, &q, &id, 1.0, &cfg, &mut Order(Vec::new())).unwrap();
        assert!(inner.sizes.iter().zip(&sizes).all(|(got, k)| *got == 3 * k), "{:?}", inner.sizes);
        let mut plain = toy();
        let mut mean = MeanOver { inner: &mut plain, states: vec![vec![0.0, 0.0], vec![0.5, 0.1], vec![-0.3, 0.2]] };
        let d = power(&mut mean, &q, &id, 1.0, &cfg, |_| {}).unwrap();
        assert_eq!(c, d, "MeanOver batched as it scores one roll-out at a time");
    }

    #[test]
    fn bad_settings_are_refused() {
        let id = Metric::identity(2);
        let bad = |cfg: PowerConfig| power(&mut toy(), &[0.0, 0.0], &id, 1.0, &cfg, |_| {}).is_err();
        assert!(bad(PowerConfig { updates: 0, ..Default::default() }));
        assert!(bad(PowerConfig { sigma: 0.0, ..Default::default() }));
        assert!(bad(PowerConfig { sigma: f64::NAN, ..Default::default() }));
        assert!(bad(PowerConfig { rollouts: 0, ..Default::default() }));
        assert!(power(&mut toy(), &[0.0], &id, 1.0, &PowerConfig::default(), |_| {}).is_err());
    }

    #[test]
    fn upper_triangle_round_trips() {
        let z = z_from_upper(3, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(z, vec![1.0, 2.0, 3.0, 2.0, 4.0, 5.0, 3.0, 5.0, 6.0]);
        assert_eq!(upper_of(3, &z), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }
}
