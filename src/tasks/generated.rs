//! Generated databases of any size, for benchmarks and scaling tests: `M` entries with
//! `q` uniform in `[0, 1]^N`, `F` DoF, `B` basis functions, DMP weights and end points
//! from a seeded generator. The trajectories mean nothing; the cost of stepping them is
//! that of a real database of the same shape.

use crate::db::{DbError, Entry, TrajectoryDb};
use crate::dmp::Dmp;
use crate::rng::Rng;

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
                .map_err(|source| DbError::Dmp { entry: k, source })?;
            Ok(Entry { q, dmp })
        })
        .collect::<Result<Vec<_>, DbError>>()?;
    TrajectoryDb::new(entries)
}
