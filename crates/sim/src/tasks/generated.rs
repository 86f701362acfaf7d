//! Generated databases of any size, for benchmarks and scaling tests: `M` entries with
//! `q` uniform in `[0, 1]^N`, `F` DoF, `B` basis functions, DMP weights and end points
//! from a seeded generator. The trajectories mean nothing; the cost of stepping them is
//! that of a real database of the same shape.

use reblend_maths::db::{DbError, Entry, TrajectoryDb};
use reblend_maths::dmp::Dmp;
use reblend_maths::rng::Rng;

/// A database of `entries × dofs × basis` with `state_dim`-dimensional states.
pub fn database(
    entries: usize,
    dofs: usize,
    basis: usize,
    state_dim: usize,
    seed: u64,
) -> Result<TrajectoryDb, DbError> {
    let mut rng = Rng::new(seed);
    let entries = (0..entries)
        .map(|k| {
            let q: Vec<f64> = (0..state_dim).map(|_| rng.uniform()).collect();
            let y0: Vec<f64> = (0..dofs).map(|_| rng.range(-1.0, 1.0)).collect();
            let goal: Vec<f64> = (0..dofs).map(|_| rng.range(-1.0, 1.0)).collect();
            let weights: Vec<f64> = (0..dofs * basis).map(|_| 50.0 * rng.normal()).collect();
            let tau = rng.range(2.0, 14.0);
            let dmp = Dmp::from_parts(tau, y0, vec![0.0; dofs], goal, basis, weights)
                .map_err(|error| DbError::Dmp { entry: k, error })?;
            Ok(Entry { q, dmp })
        })
        .collect::<Result<Vec<_>, DbError>>()?;
    TrajectoryDb::new(entries)
}

/// A pouring-sized model of smooth robot motions, for reaction tests: 12 demonstrations
/// (7 DoF, 74 basis functions, 20–35 s) at non-uniformly spread states
/// `q = (m, x) ∈ [0.044, 0.38] kg × [0.9, 1.3] m`, the paper's pouring ranges. Each goes
/// from the home pose to a pose above `x` (minimum jerk), tilts the wrist in proportion to
/// `m`, holds, untilts and returns. Shaped like the pouring database; it pours nothing.
pub fn pouring_sized() -> Result<reblend_maths::model::Model, DbError> {
    use reblend_maths::trajectory::{Trajectory, min_jerk};
    let mut rng = Rng::new(15);
    let home: Vec<f64> = reblend_lwr::HOME_DEG.iter().map(|d| d.to_radians()).collect();
    let demos: Vec<(Vec<f64>, Trajectory)> = (0..12)
        .map(|k| {
            // Non-uniform: a stratified grid in m, jittered x.
            let m = 0.044 + (0.38 - 0.044) * ((k % 6) as f64 + rng.uniform()) / 6.0;
            let x = 0.9 + 0.4 * ((k / 6) as f64 * 0.5 + 0.5 * rng.uniform());
            let t_end = 20.0 + 15.0 * (m - 0.044) / (0.38 - 0.044);
            let pose = [
                0.3 * (x - 1.1),
                0.4 + 0.8 * (x - 0.9),
                0.1 * (x - 1.1),
                -1.6 + 0.9 * (x - 0.9),
                0.05,
                0.7 - 0.3 * (x - 0.9),
                0.0,
            ];
            let tilt = 0.6 + 1.2 * (m - 0.044) / (0.38 - 0.044);
            let samples = (t_end * 100.0).round() as usize + 1;
            let traj = Trajectory::from_fn(0.0, t_end, samples, 7, |t, out| {
                let s = t / t_end;
                let go = min_jerk((s / 0.25).min(1.0)) - min_jerk(((s - 0.8) / 0.2).clamp(0.0, 1.0));
                let tilting =
                    min_jerk(((s - 0.25) / 0.2).clamp(0.0, 1.0)) - min_jerk(((s - 0.6) / 0.2).clamp(0.0, 1.0));
                for j in 0..7 {
                    out[j] = home[j] + (pose[j] - home[j]) * go;
                }
                out[6] += tilt * tilting;
            })
            .expect("finite, monotonic samples");
            (vec![m, x], traj)
        })
        .collect();
    let db = TrajectoryDb::fit(&demos, 74)?;
    let mut model = reblend_maths::model::Model::new(db, None);
    model.metric = reblend_maths::metric::Metric::from_z(2, &[10.0, 0.0, 0.0, 10.0]).expect("a 2 × 2 Z");
    model.alpha_m = 1.0;
    Ok(model)
}
