//! The synthetic obstacle-avoidance task of Sec. VI-A.
//!
//! Ground truth (eq. 14): `y(t) = h e^{−(t − p)²/2} + 0.2 h t` for an obstacle of height
//! `h` at `p`, `q = (p, h)`, one DoF, `t ∈ [0, 4]` s sampled at 1 kHz (4001 samples).
//! The database has 18 entries on `{0.5, 0.9, 1.3, 1.7, 2.1, 2.5} × {3, 5, 7}`, DMPs with
//! 16 basis functions. Reward: `r = exp(−d(y, y_gt))`, d of eq. 5 on the 4001 samples.

use crate::db::{DbError, TrajectoryDb};
use crate::model::Model;
use crate::trajectory::{Trajectory, distance_same_base};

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
