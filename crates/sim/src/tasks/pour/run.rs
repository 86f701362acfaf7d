//! Pours run in-process: a policy through the world at 1 kHz as reblendd runs it
//! ([`simulate`]), the fast pour of a still scene ([`StaticPour`]), and the pouring tasks
//! PoWER learns on ([`PourTask`], [`PourOver`]).

use glam::DVec3;

use reblend_maths::blend::{BlendOutput, BlendParams, BlendedPolicy};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;

use super::*;

/// One row of a pour's trace.
#[derive(Debug, Clone, Copy)]
pub struct TraceRow {
    /// Time since the pour began \[s\].
    pub t: f64,
    /// Cup B's table position.
    pub cup_b_x: f64,
    /// The spout's position on cup B's line (table coordinate).
    pub spout_x: f64,
    /// Cup A's tilt \[rad\].
    pub tilt: f64,
    /// Corn in cup B \[kg\].
    pub caught: f64,
    /// Corn on the table \[kg\].
    pub spilled: f64,
}

/// A pour's result.
#[derive(Debug, Clone)]
pub struct PourRun {
    /// Where the corn ended.
    pub masses: Masses,
    /// The balance's reading at the end.
    pub balance: f64,
    /// Time to Done \[s\].
    pub duration: f64,
    /// Ticks whose setpoint step exceeded the joint velocity limits (the daemon's limiter
    /// would have changed them).
    pub over_limits: u64,
    /// The trace every 10 ms, with the weights, if asked for.
    pub trace: Vec<(TraceRow, Vec<f64>)>,
}

/// The spout's table coordinate `x` (the inverse of [`cup_b_position`]'s y).
pub fn table_x(p: DVec3) -> f64 {
    1.1 - p.y
}

/// Runs `policy` in-process at 1 kHz the way reblendd runs it through a fresh world
/// (noise seed `seed`; the surrogate, or the physics world from `physics`'s fill):
/// restarted at the scene's first state and sent the state every [`ENV_PERIOD`] if the
/// scene streams it, or held at `held_q` throughout; until Done.
pub fn simulate(
    policy: &mut BlendedPolicy,
    scene: &Scene,
    held_q: Option<&[f64]>,
    seed: u64,
    trace: bool,
    physics: Option<&super::physics::Fill>,
) -> Result<PourRun, String> {
    let dt = 1e-3;
    let q0 = scene.q_at(0.0);
    policy.restart(held_q.unwrap_or(&q0)).map_err(|e| e.to_string())?;
    let mut out: BlendOutput = policy.output();
    policy.evaluate(&mut out).map_err(|e| e.to_string())?;
    let vmax = reblend_lwr::limits::LWR4_VELOCITY_DEG_S.map(f64::to_radians);
    let mut q: [f64; 7] = out.y.as_slice().try_into().map_err(|_| "the pouring model needs 7 DoF".to_string())?;
    let mut world = match physics {
        None => PourWorld::Surrogate(World::new(*scene, seed)),
        Some(fill) => {
            // The fill in cup A where the policy starts, turned by the pour's seed.
            let mut w = super::physics::World::with_fill(*scene, seed, &q, fill.clone());
            w.go_numbered(0);
            PourWorld::Physics(Box::new(w))
        }
    };
    let mut rows = Vec::new();
    let mut over = 0;
    let limit = (policy.duration() * 3.0 + 60.0) / dt;
    let mut k: u64 = 0;
    loop {
        let t = k as f64 * dt;
        if k.is_multiple_of(100) && scene.stream && held_q.is_none() {
            policy.set_target(&scene.q_at(t)).map_err(|e| e.to_string())?;
        }
        world.step(dt, &q);
        policy.step(dt, &mut out).map_err(|e| e.to_string())?;
        if out.dy.iter().zip(&vmax).any(|(v, m)| v.abs() > *m) {
            over += 1;
        }
        q.copy_from_slice(&out.y);
        if trace && k.is_multiple_of(10) {
            let cup = cup_a_at(&q);
            let m = world.masses();
            let row = TraceRow {
                t,
                cup_b_x: world.cup_b_x(),
                spout_x: table_x(cup.spout),
                tilt: cup.tilt,
                caught: m.caught,
                spilled: m.spilled,
            };
            rows.push((row, policy.weights().to_vec()));
        }
        k += 1;
        if policy.is_settled(&out) {
            break;
        }
        if k as f64 > limit {
            return Err(format!("the pour did not come to rest within {:.0} s", limit * dt));
        }
    }
    Ok(PourRun {
        masses: world.masses(),
        balance: world.read_balance(),
        duration: k as f64 * dt,
        over_limits: over,
        trace: rows,
    })
}

/// The in-process pour of a *still* scene, fast: at a fixed state the blend's weights are
/// constant, and each DMP evolves in its phase alone, so the blend is `Σ w_i y_i(s)` at
/// phase `s` advancing at `dt / Σ w_i τ_i` — exactly what [`BlendedPolicy::step`] computes
/// (eq. 2), with each `y_i` rolled out once on a phase grid of [`StaticPour::GRID`] steps
/// and interpolated. The pour ends [`StaticPour::SETTLE`] after the phase does (every
/// demonstration ends still for 2.5 s, so nothing flows then). `reblend reproduce pouring`
/// reports its difference to execution.
pub struct StaticPour {
    qs: Vec<f64>,
    taus: Vec<f64>,
    /// Entry-major: entry `i`'s sample `k` at `(i (GRID + 1) + k) 7`.
    y: Vec<f64>,
}

impl StaticPour {
    /// Phase steps of the roll-outs.
    pub const GRID: usize = 40_000;
    /// Time the world runs on after the phase ends \[s\].
    pub const SETTLE: f64 = 0.5;

    /// Rolls out every entry of `db` (7 DoF).
    pub fn new(db: &reblend_maths::db::TrajectoryDb) -> Result<Self, String> {
        if db.dofs() != 7 {
            return Err(format!("the pouring task needs 7 DoF, the model has {}", db.dofs()));
        }
        let mut y = Vec::with_capacity(db.len() * (Self::GRID + 1) * 7);
        for e in db.entries() {
            let r = e.dmp.rollout(e.dmp.tau(), Self::GRID + 1).map_err(|e| e.to_string())?;
            y.extend_from_slice(r.positions());
        }
        Ok(Self { qs: db.qs_flat(), taus: db.entries().iter().map(|e| e.dmp.tau()).collect(), y })
    }

    /// The database states.
    pub fn states(&self) -> &[f64] {
        &self.qs
    }

    /// Pours with the blend `weights` into cup B still at `x`, noise seed `seed`.
    pub fn pour(&self, weights: &[f64], x: f64, seed: u64) -> PourRun {
        let dt = 1e-3;
        let tau: f64 = weights.iter().zip(&self.taus).map(|(w, t)| w * t).sum();
        let active: Vec<(usize, f64)> = weights.iter().copied().enumerate().filter(|(_, w)| *w > 1e-15).collect();
        let n = Self::GRID;
        let at = |phase: f64, q: &mut [f64; 7]| {
            let u = (phase.clamp(0.0, 1.0)) * n as f64;
            let k = (u.floor() as usize).min(n - 1);
            let f = u - k as f64;
            *q = [0.0; 7];
            for &(i, w) in &active {
                let base = (i * (n + 1) + k) * 7;
                let (a, b) = (&self.y[base..base + 7], &self.y[base + 7..base + 14]);
                for j in 0..7 {
                    q[j] += w * (a[j] + f * (b[j] - a[j]));
                }
            }
        };
        let mut world = World::new(Scene::still(0.0, x), seed);
        let mut q = [0.0; 7];
        at(0.0, &mut q);
        let steps = ((tau + Self::SETTLE) / dt).ceil() as u64;
        for k in 0..steps {
            world.step(dt, &q);
            at((k + 1) as f64 * dt / tau, &mut q);
        }
        PourRun {
            masses: world.masses(),
            balance: world.read_balance(),
            duration: steps as f64 * dt,
            over_limits: 0,
            trace: Vec::new(),
        }
    }
}

/// The paper's reward `1/|m_des − m_mes|`, capped at `1/`[`REWARD_FLOOR`].
pub fn reward(m_des: f64, m_mes: f64) -> f64 {
    1.0 / (m_des - m_mes).abs().max(REWARD_FLOOR)
}

/// The pouring task in-process: every roll-out is [`simulate`]d through the world with
/// cup B still. `reblend reproduce pouring` tests it equal to execution on lwr-sim.
pub struct PourTask {
    model: Model,
    qs: Vec<f64>,
    seed: u64,
    /// Pours run so far (the next one reads noise seed `seed + pours + 1`).
    pub pours: u64,
    /// The weight filter and `α_s` \[1/s\] a moving scene glides with (reblendd's: the
    /// second-order filter, `α_s` as the daemon reports it).
    pub glide: (reblend_maths::blend::WeightFilter, f64),
    /// Pour still scenes with [`StaticPour`] (default) rather than stepping the blend.
    pub fast: bool,
    fast_pour: Option<std::sync::Arc<StaticPour>>,
    /// Every run so far.
    pub runs: Vec<PourRun>,
    /// Pour in the physics world from this fill instead of the surrogate (no fast path).
    pub physics: Option<super::physics::Fill>,
}

impl PourTask {
    /// The task for `model` (7 DoF, `q = (m, x)`); the `k`-th run reads the balance with
    /// noise seed `seed + k`, as the `k`-th pour of `lwr-sim --world pour --pour-seed seed`.
    pub fn new(model: &Model, seed: u64) -> Result<Self, String> {
        if model.db.dofs() != 7 || model.db.state_dim() != 2 {
            return Err(format!(
                "the pouring task needs 7 DoF and q = (m, x); the model has {} DoF, {}-D states",
                model.db.dofs(),
                model.db.state_dim()
            ));
        }
        Ok(Self {
            model: model.clone(),
            qs: model.db.qs_flat(),
            seed,
            pours: 0,
            glide: (reblend_maths::blend::WeightFilter::Second, model.alpha_s),
            fast: true,
            fast_pour: None,
            runs: Vec::new(),
            physics: None,
        })
    }

    /// The same task pouring still scenes with `fast` (rolled out once, shared).
    pub fn sharing(mut self, fast: std::sync::Arc<StaticPour>) -> Self {
        self.fast_pour = Some(fast);
        self
    }

    /// Pours `scene` with `metric` and `alpha_m`.
    pub fn run(&mut self, scene: &Scene, metric: &Metric, alpha_m: f64) -> Result<PourRun, String> {
        self.run_with(scene, None, metric, alpha_m)
    }

    /// Pours `scene` with `metric` and `alpha_m`, the state held at `held_q` if given.
    pub fn run_with(
        &mut self,
        scene: &Scene,
        held_q: Option<&[f64]>,
        metric: &Metric,
        alpha_m: f64,
    ) -> Result<PourRun, String> {
        self.pours += 1;
        let seed = self.seed.wrapping_add(self.pours);
        let still = scene.x0 == scene.x1 && !scene.t_change.is_finite();
        if still && self.fast && self.physics.is_none() {
            let fast = match &self.fast_pour {
                Some(f) => f,
                None => self.fast_pour.insert(std::sync::Arc::new(StaticPour::new(&self.model.db)?)),
            };
            let q0 = scene.q_at(0.0);
            let mut w = vec![0.0; self.model.db.len()];
            metric.weights(held_q.unwrap_or(&q0), fast.states(), alpha_m, &mut w);
            let r = fast.pour(&w, scene.x0, seed);
            self.runs.push(r.clone());
            return Ok(r);
        }
        let params = BlendParams { alpha_m, alpha_s: self.glide.1, filter: self.glide.0 };
        let mut policy = BlendedPolicy::new(&self.model.db, metric, params).map_err(|e| e.to_string())?;
        let r = simulate(&mut policy, scene, held_q, seed, false, self.physics.as_ref())?;
        self.runs.push(r.clone());
        Ok(r)
    }
}

impl reblend_maths::learn::power::Task for PourTask {
    fn state_dim(&self) -> usize {
        2
    }
    fn database_states(&self) -> &[f64] {
        &self.qs
    }
    /// Only metrics are executed (as on the robot): see [`Task::reward`](reblend_maths::learn::power::Task::reward).
    fn reward_with_weights(&mut self, _q: &[f64], _weights: &[f64]) -> f64 {
        0.0
    }
    fn reward(&mut self, q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        match self.run(&Scene::still(q[0], q[1]), metric, alpha_m) {
            Ok(r) => reward(q[0], r.balance),
            Err(_) => 0.0,
        }
    }
    fn reward_nearest(&mut self, q: &[f64]) -> f64 {
        self.reward(q, &Metric::identity(2), 1e10)
    }
}

/// Pouring learned at several states at once: a roll-out pours at each and its reward is
/// the paper's `1/|m_des − m_mes|` of the *mean* error over them (capped like [`reward`]).
/// The mean of the per-state rewards ([`reblend_maths::learn::power::MeanOver`]) would be ruled by
/// the one state a metric happens to pour to the gram; the mean error asks every state to
/// pour well. Beyond the paper, which learned at one state; `reblend reproduce pouring`
/// chooses between the two on its validation set.
pub struct PourOver<'a> {
    /// The task that pours.
    pub inner: &'a mut PourTask,
    /// The learning states.
    pub states: Vec<[f64; 2]>,
}

impl reblend_maths::learn::power::Task for PourOver<'_> {
    fn state_dim(&self) -> usize {
        2
    }
    fn database_states(&self) -> &[f64] {
        &self.inner.qs
    }
    fn reward_with_weights(&mut self, _q: &[f64], _weights: &[f64]) -> f64 {
        0.0
    }
    fn reward(&mut self, _q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        let mut sum = 0.0;
        for q in &self.states {
            match self.inner.run(&Scene::still(q[0], q[1]), metric, alpha_m) {
                Ok(r) => sum += (r.balance - q[0]).abs(),
                Err(_) => return 0.0,
            }
        }
        1.0 / (sum / self.states.len().max(1) as f64).max(REWARD_FLOOR)
    }
}
