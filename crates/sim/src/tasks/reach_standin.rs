//! A joint-space stand-in for the reaching task (Sec. VI-B), so the daemon has a 7-DoF
//! model before the simulator exists: 15 demonstrations on the paper's grid
//! `q = (x, y) ∈ {0.6, 0.7, 0.8, 0.9, 1.0} × {0.5, 0.6, 0.7}` m, each a minimum-jerk joint
//! motion from a home pose to a goal pose that varies smoothly with `q`, with a lift on A3,
//! lasting 3–5 s (durations differ, so the blend's shared phase is exercised).
//!
//! **A fixture, not the reaching task** (that is [`crate::tasks::reach`], with inverse
//! kinematics and a reward): the goal poses are an analytic map, so the database builds in
//! milliseconds with no IK. Tests, the fuzz targets and the loopback demo use it as a
//! realistic 7-DoF model; no reward is defined.

use reblend_maths::db::{DbError, TrajectoryDb};
use reblend_maths::model::Model;
use reblend_maths::trajectory::{Trajectory, min_jerk};

/// The same grid and home pose as the IK reaching task.
pub use crate::tasks::reach::{HOME_DEG, demo_states as database_states};

/// Duration \[s\] of the demonstration to `q`: 3–5 s, longer for farther targets (shorter
/// than the IK task's kinesthetic-like 10–14 s, so the tests that run it stay quick).
pub fn duration(q: &[f64]) -> f64 {
    3.0 + 2.0 * ((q[0] - 0.6) / 0.4).clamp(0.0, 1.0)
}

/// Name on the command line and in model files.
pub const NAME: &str = "reach-standin";
/// Basis functions per DMP (the paper's reaching task used 30).
pub const BASIS: usize = 30;
/// Goal joint pose \[rad\] for a table position `q = (x, y)` \[m\].
pub fn goal(q: &[f64]) -> [f64; 7] {
    let (x, y) = (q[0], q[1]);
    let r = (x * x + (y - 0.6) * (y - 0.6)).sqrt();
    let yaw = (y - 0.6).atan2(x);
    [yaw, 0.35 + 0.9 * (r - 0.6), 0.2 * (y - 0.6), -1.9 + 1.6 * (r - 0.6), 0.1 * x, 0.8 - 0.5 * (r - 0.6), yaw]
}

/// The demonstration at `q`, sampled at 200 Hz.
pub fn demonstration(q: &[f64]) -> Trajectory {
    let home: Vec<f64> = HOME_DEG.iter().map(|d| d.to_radians()).collect();
    let g = goal(q);
    let t_end = duration(q);
    let samples = (t_end * 200.0).round() as usize + 1;
    Trajectory::from_fn(0.0, t_end, samples, 7, |t, out| {
        let s = t / t_end;
        let mj = min_jerk(s);
        for j in 0..7 {
            out[j] = home[j] + (g[j] - home[j]) * mj;
        }
        out[3] += 0.25 * (std::f64::consts::PI * s).sin().powi(2); // lift the elbow mid-way
    })
    .expect("the stand-in demonstrations are finite and monotonic")
}

/// The task's default model (identity metric).
pub fn model() -> Result<Model, DbError> {
    let demos: Vec<(Vec<f64>, Trajectory)> = database_states().iter().map(|q| (q.to_vec(), demonstration(q))).collect();
    Ok(Model::new(TrajectoryDb::fit(&demos, BASIS)?, Some(NAME.into())))
}
