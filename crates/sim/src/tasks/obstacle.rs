//! The synthetic obstacle-avoidance task of Sec. VI-A.
//!
//! Ground truth (eq. 14): `y(t) = h e^{−(t − p)²/2} + 0.2 h t` for an obstacle of height
//! `h` at `p`, `q = (p, h)`, one DoF, `t ∈ [0, 4]` s sampled at 1 kHz (4001 samples).
//! The database has 18 entries on `{0.5, 0.9, 1.3, 1.7, 2.1, 2.5} × {3, 5, 7}`, DMPs with
//! 16 basis functions. Reward: `r = exp(−d(y, y_gt))`, d of eq. 5 on the 4001 samples.

use reblend_maths::db::{DbError, TrajectoryDb};
use reblend_maths::model::Model;
use reblend_maths::trajectory::{Trajectory, distance_same_base};

/// Name of the task in model files and on the command line.
pub const NAME: &str = "obstacle";
/// Duration \[s\].
pub const DURATION: f64 = 4.0;
/// Samples over `[0, DURATION]` at 1 kHz.
pub const SAMPLES: usize = 4001;
/// Control period \[s\].
pub const DT: f64 = DURATION / (SAMPLES - 1) as f64;
/// Basis functions per DMP.
pub const BASIS: usize = 16;
/// Obstacle positions `p` in the database.
pub const P_GRID: [f64; 6] = [0.5, 0.9, 1.3, 1.7, 2.1, 2.5];
/// Obstacle heights `h` in the database.
pub const H_GRID: [f64; 3] = [3.0, 5.0, 7.0];

/// Eq. 14 at time `t` for `q = (p, h)`.
pub fn ground_truth_at(q: &[f64], t: f64) -> f64 {
    let (p, h) = (q[0], q[1]);
    h * (-(t - p) * (t - p) / 2.0).exp() + 0.2 * h * t
}

/// Eq. 14 sampled on the task's time base.
pub fn ground_truth(q: &[f64]) -> Trajectory {
    Trajectory::from_fn(0.0, DURATION, SAMPLES, 1, |t, y| y[0] = ground_truth_at(q, t))
        .expect("eq. 14 is finite for finite q")
}

/// The 18 database states, `p` major.
pub fn database_states() -> Vec<[f64; 2]> {
    P_GRID.iter().flat_map(|&p| H_GRID.iter().map(move |&h| [p, h])).collect()
}

/// The 18-entry database, DMPs with `basis` basis functions fitted to eq. 14.
pub fn database(basis: usize) -> Result<TrajectoryDb, DbError> {
    let demos: Vec<(Vec<f64>, Trajectory)> = database_states().iter().map(|q| (q.to_vec(), ground_truth(q))).collect();
    TrajectoryDb::fit(&demos, basis)
}

/// The task's default model: the database, identity metric, `α_m = 1`.
pub fn model() -> Result<Model, DbError> {
    Ok(Model::new(database(BASIS)?, Some(NAME.into())))
}

/// Reward `exp(−d(y, y_gt(q)))` of positions `y` sampled on the task's time base.
pub fn reward(q: &[f64], y: &[f64]) -> f64 {
    let gt = ground_truth(q);
    (-distance_same_base(y, gt.positions(), 1, None)).exp()
}

/// The obstacle task as a reward for learning. At a fixed `q` the blend weights are
/// constant, and all DMPs share τ = 4 s, so the blended trajectory is exactly
/// `Σ w_i y_i(t)` of the DMPs' own roll-outs: those are integrated once here, and a
/// roll-out costs one weighted sum of `M × 4001` samples instead of `4000` blend steps.
pub struct ObstacleTask {
    qs: Vec<f64>,
    rollouts: Vec<f64>,
    blended: Vec<f64>,
    gt_q: [f64; 2],
    gt: Vec<f64>,
}

/// Why a database does not fit the obstacle task.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    /// Wrong shape.
    #[error("the obstacle task needs a 1-DoF database with 2-D states and τ = 4 s; got {0}")]
    Shape(String),
    /// A roll-out failed.
    #[error(transparent)]
    Db(#[from] DbError),
}

impl ObstacleTask {
    /// Precomputes the roll-outs of `db`'s DMPs on the task's time base.
    pub fn new(db: &TrajectoryDb) -> Result<Self, TaskError> {
        let bad_tau = db.entries().iter().any(|e| (e.dmp.tau() - DURATION).abs() > 1e-9);
        if db.dofs() != 1 || db.state_dim() != 2 || bad_tau {
            return Err(TaskError::Shape(format!(
                "{} DoF, {}-D states{}",
                db.dofs(),
                db.state_dim(),
                if bad_tau { ", a DMP with another duration" } else { "" }
            )));
        }
        let mut rollouts = Vec::with_capacity(db.len() * SAMPLES);
        for t in db.rollouts(SAMPLES)? {
            rollouts.extend_from_slice(t.positions());
        }
        Ok(Self {
            qs: db.qs_flat(),
            rollouts,
            blended: vec![0.0; SAMPLES],
            gt_q: [f64::NAN; 2],
            gt: vec![0.0; SAMPLES],
        })
    }

    /// The blended trajectory (4001 samples) for fixed `weights`.
    pub fn blend(&mut self, weights: &[f64]) -> &[f64] {
        self.blended.fill(0.0);
        for (w, y) in weights.iter().zip(self.rollouts.chunks_exact(SAMPLES)) {
            if *w > 0.0 {
                for (b, v) in self.blended.iter_mut().zip(y) {
                    *b += w * v;
                }
            }
        }
        &self.blended
    }
}

impl reblend_maths::learn::power::Task for ObstacleTask {
    fn state_dim(&self) -> usize {
        2
    }

    fn database_states(&self) -> &[f64] {
        &self.qs
    }

    fn reward_with_weights(&mut self, q: &[f64], weights: &[f64]) -> f64 {
        if self.gt_q != [q[0], q[1]] {
            self.gt_q = [q[0], q[1]];
            for (k, g) in self.gt.iter_mut().enumerate() {
                *g = ground_truth_at(q, k as f64 * DT);
            }
        }
        self.blend(weights);
        (-distance_same_base(&self.blended, &self.gt, 1, None)).exp()
    }
}
