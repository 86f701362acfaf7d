//! Metric initialisation from the database (Sec. IV-A, IV-B).
//!
//! The trajectory distances `d_ij` of eq. 5 are read as *squared* metric distances,
//! `m_ij² = d_ij` (paper-notes: `m_ij = d_ij` makes the metric far too sharp). Three ways
//! from `D` to `M`:
//!
//! - [`mds`] — classical MDS: `B = −½ J D J` (J the centring matrix), its top-N eigenpairs
//!   give `K = U_N Λ_N^{1/2}` (one row `Z q_i` per entry, up to a rotation); with `Q` the
//!   centred states, least squares `K ≈ Q Zᵀ`, then `M = ZᵀZ` (rotation-invariant);
//! - [`corner`] — the paper's literal variant (eqs. 6–9): entry `i` as the origin, rows
//!   `q_j − q_i`; depends on the arbitrary choice of `i`;
//! - [`lsq`] — direct least squares of `d_ij = Δq_ijᵀ M Δq_ij` over all pairs (linear in
//!   M's entries), projected onto the PSD cone.

use nalgebra::{DMatrix, DVector, SymmetricEigen};

use crate::db::{DbError, TrajectoryDb};
use crate::metric::{Metric, MetricError};
use crate::trajectory::distance;

/// Why an initial metric could not be computed.
#[allow(missing_docs)] // variant fields are named by their messages
#[derive(Debug, thiserror::Error)]
pub enum InitError {
    /// Fewer entries than the estimate needs.
    #[error("{what} needs at least {need} database entries, the database has {got}")]
    TooFewEntries { what: &'static str, need: usize, got: usize },
    /// The states do not span the state space (least squares is underdetermined).
    #[error("the database states do not span the {0}-dimensional state space")]
    Degenerate(usize),
    /// Rolling out the database failed.
    #[error(transparent)]
    Db(#[from] DbError),
    /// The result is not a valid metric.
    #[error(transparent)]
    Metric(#[from] MetricError),
}

/// Which initialisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InitMethod {
    /// Classical MDS with the centroid as origin.
    Mds,
    /// The paper's corner variant (entry 0 as origin).
    Corner,
    /// Direct least squares of the squared distances, PSD-projected.
    Lsq,
    /// `M = I`.
    Identity,
}

impl std::str::FromStr for InitMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "mds" => Ok(Self::Mds),
            "corner" => Ok(Self::Corner),
            "lsq" => Ok(Self::Lsq),
            "identity" => Ok(Self::Identity),
            _ => Err(format!("unknown initialisation '{s}' (expected mds, corner, lsq or identity)")),
        }
    }
}

/// The `M × M` matrix of eq. 5 distances between the database's DMP roll-outs (each over
/// its own duration), compared on `samples` stamps of normalised phase.
pub fn distance_matrix(db: &TrajectoryDb, samples: usize) -> Result<DMatrix<f64>, InitError> {
    let rollouts = db.rollouts(samples)?;
    let m = rollouts.len();
    let mut d = DMatrix::zeros(m, m);
    for i in 0..m {
        for j in i + 1..m {
            let v = distance(&rollouts[i], &rollouts[j], None, samples)
                .map_err(|error| DbError::Demo { entry: j, error })?;
            d[(i, j)] = v;
            d[(j, i)] = v;
        }
    }
    Ok(d)
}

/// The database states as a `M × N` matrix.
pub fn states(db: &TrajectoryDb) -> DMatrix<f64> {
    DMatrix::from_row_slice(db.len(), db.state_dim(), &db.qs_flat())
}

/// Projects a symmetric matrix onto the PSD cone (negative eigenvalues set to 0): the
/// nearest PSD matrix in the Frobenius norm.
pub fn project_psd(m: &DMatrix<f64>) -> DMatrix<f64> {
    let sym = (m + m.transpose()) * 0.5;
    let eig = SymmetricEigen::new(sym);
    let clamped = DMatrix::from_diagonal(&eig.eigenvalues.map(|v| v.max(0.0)));
    &eig.eigenvectors * clamped * eig.eigenvectors.transpose()
}

fn metric_from(m: &DMatrix<f64>) -> Result<Metric, InitError> {
    let psd = project_psd(m);
    let rows: Vec<Vec<f64>> = (0..psd.nrows()).map(|i| (0..psd.ncols()).map(|j| psd[(i, j)]).collect()).collect();
    Ok(Metric::from_m_rows(&rows)?)
}

/// `K = U_N Λ_N^{1/2}` of a symmetric Gram matrix `b` (negative eigenvalues clamped).
fn embedding(b: DMatrix<f64>, n: usize) -> DMatrix<f64> {
    let eig = SymmetricEigen::new(b);
    let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    order.sort_by(|&a, &c| eig.eigenvalues[c].total_cmp(&eig.eigenvalues[a]));
    let mut k = DMatrix::zeros(eig.eigenvectors.nrows(), n);
    for (col, &idx) in order.iter().take(n).enumerate() {
        let s = eig.eigenvalues[idx].max(0.0).sqrt();
        k.set_column(col, &(eig.eigenvectors.column(idx) * s));
    }
    k
}

/// `M = ZᵀZ` with `Zᵀ = argmin ‖Q Zᵀ − K‖` (least squares, `Q` of full column rank).
fn metric_from_embedding(q: &DMatrix<f64>, k: &DMatrix<f64>) -> Result<Metric, InitError> {
    let n = q.ncols();
    let svd = q.clone().svd(true, true);
    let tol = 1e-10 * svd.singular_values.max();
    if svd.rank(tol) < n {
        return Err(InitError::Degenerate(n));
    }
    let zt = svd.solve(k, tol).map_err(|_| InitError::Degenerate(n))?; // N × N
    let m = &zt * zt.transpose();
    metric_from(&m)
}

/// Classical MDS route (the paper-notes' sound reading of eqs. 6–9).
pub fn mds(d: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<Metric, InitError> {
    let (m, n) = (q.nrows(), q.ncols());
    if m < n + 1 {
        return Err(InitError::TooFewEntries { what: "MDS", need: n + 1, got: m });
    }
    let j = DMatrix::<f64>::identity(m, m) - DMatrix::from_element(m, m, 1.0 / m as f64);
    let b = (&j * d * &j) * -0.5;
    let k = embedding(b, n);
    let mean = q.row_mean();
    let qc = DMatrix::from_fn(m, n, |i, c| q[(i, c)] - mean[c]);
    metric_from_embedding(&qc, &k)
}

/// The paper's literal corner variant: entry `origin` is the origin, `B_i[j,k] =
/// ½(d_ij + d_ik − d_jk)` over the other entries, rows `q_j − q_i`.
pub fn corner(d: &DMatrix<f64>, q: &DMatrix<f64>, origin: usize) -> Result<Metric, InitError> {
    let (m, n) = (q.nrows(), q.ncols());
    if m < n + 1 || origin >= m {
        return Err(InitError::TooFewEntries { what: "the corner variant", need: n + 1, got: m });
    }
    let others: Vec<usize> = (0..m).filter(|&j| j != origin).collect();
    let b = DMatrix::from_fn(m - 1, m - 1, |a, c| {
        let (j, k) = (others[a], others[c]);
        0.5 * (d[(origin, j)] + d[(origin, k)] - d[(j, k)])
    });
    let k = embedding(b, n);
    let qd = DMatrix::from_fn(m - 1, n, |a, c| q[(others[a], c)] - q[(origin, c)]);
    metric_from_embedding(&qd, &k)
}

/// Direct least squares of `d_ij = Δq_ijᵀ M Δq_ij` over all pairs `i < j`, unknowns the
/// `N(N+1)/2` entries of symmetric M, then projected onto the PSD cone.
pub fn lsq(d: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<Metric, InitError> {
    let (m, n) = (q.nrows(), q.ncols());
    let unknowns = n * (n + 1) / 2;
    let pairs = m * (m - 1) / 2;
    if pairs < unknowns {
        return Err(InitError::TooFewEntries { what: "least squares", need: unknowns + 1, got: m });
    }
    let mut a = DMatrix::zeros(pairs, unknowns);
    let mut rhs = DVector::zeros(pairs);
    let mut row = 0;
    for i in 0..m {
        for j in i + 1..m {
            let dq: Vec<f64> = (0..n).map(|c| q[(i, c)] - q[(j, c)]).collect();
            let mut col = 0;
            for r in 0..n {
                for c in r..n {
                    a[(row, col)] = if r == c { dq[r] * dq[r] } else { 2.0 * dq[r] * dq[c] };
                    col += 1;
                }
            }
            rhs[row] = d[(i, j)];
            row += 1;
        }
    }
    let svd = a.svd(true, true);
    let tol = 1e-12 * svd.singular_values.max();
    if svd.rank(tol) < unknowns {
        return Err(InitError::Degenerate(n));
    }
    let x = svd.solve(&rhs, tol).map_err(|_| InitError::Degenerate(n))?;
    let mut mm = DMatrix::zeros(n, n);
    let mut col = 0;
    for r in 0..n {
        for c in r..n {
            mm[(r, c)] = x[col];
            mm[(c, r)] = x[col];
            col += 1;
        }
    }
    metric_from(&mm)
}

/// The initial metric of `db` by `method`, from eq. 5 distances on `samples` stamps.
pub fn initial_metric(db: &TrajectoryDb, method: InitMethod, samples: usize) -> Result<Metric, InitError> {
    let from_distances = |f: fn(&DMatrix<f64>, &DMatrix<f64>) -> Result<Metric, InitError>| {
        f(&distance_matrix(db, samples)?, &states(db))
    };
    match method {
        InitMethod::Identity => Ok(Metric::identity(db.state_dim())),
        InitMethod::Mds => from_distances(mds),
        InitMethod::Corner => from_distances(|d, q| corner(d, q, 0)),
        InitMethod::Lsq => from_distances(lsq),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Squared Mahalanobis distances of `q` under `m`.
    fn distances(q: &DMatrix<f64>, m: &DMatrix<f64>) -> DMatrix<f64> {
        let k = q.nrows();
        DMatrix::from_fn(k, k, |i, j| {
            let dq = (q.row(i) - q.row(j)).transpose();
            (dq.transpose() * m * &dq)[(0, 0)]
        })
    }

    fn known() -> (DMatrix<f64>, DMatrix<f64>) {
        let q = DMatrix::from_row_slice(6, 2, &[0.5, 3.0, 0.9, 5.0, 1.3, 7.0, 1.7, 3.0, 2.1, 5.0, 2.5, 7.1]);
        let m = DMatrix::from_row_slice(2, 2, &[2.0, -0.3, -0.3, 0.4]);
        (q, m)
    }

    fn assert_recovers(metric: &Metric, m: &DMatrix<f64>) {
        for (i, v) in metric.m().iter().enumerate() {
            let want = m[(i / 2, i % 2)];
            assert!((v - want).abs() < 1e-9, "M[{i}] = {v}, want {want}");
        }
    }

    #[test]
    fn every_initialisation_recovers_a_known_metric_from_its_distances() {
        let (q, m) = known();
        let d = distances(&q, &m);
        assert_recovers(&mds(&d, &q).unwrap(), &m);
        assert_recovers(&lsq(&d, &q).unwrap(), &m);
        for origin in 0..6 {
            assert_recovers(&corner(&d, &q, origin).unwrap(), &m);
        }
    }

    #[test]
    fn psd_projection_clamps_negative_eigenvalues_only() {
        // eigenvalues 3 and −1 with eigenvectors (1,1)/√2 and (1,−1)/√2
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let p = project_psd(&a);
        for (v, want) in p.iter().zip([1.5, 1.5, 1.5, 1.5]) {
            assert!((v - want).abs() < 1e-12, "{p}");
        }
        let spd = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        assert!((project_psd(&spd) - &spd).norm() < 1e-12);
    }

    #[test]
    fn degenerate_states_are_an_error() {
        let q = DMatrix::from_row_slice(4, 2, &[0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0]); // on a line
        let d = distances(&q, &DMatrix::identity(2, 2));
        assert!(matches!(mds(&d, &q), Err(InitError::Degenerate(2))));
        assert!(matches!(lsq(&d, &q), Err(InitError::Degenerate(2))));
    }
}
