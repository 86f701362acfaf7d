//! The Mahalanobis metric on the environment-state space (eqs. 3–4) and the blend
//! weights it induces.
//!
//! `m(q1, q2)² = (q1 − q2)ᵀ M (q1 − q2)` with `M = ZᵀZ` positive semi-definite. The RL
//! step (Sec. IV-C) searches over a *symmetric* `Z`; a metric built from a given `M` takes
//! its symmetric PSD square root `Z = U Λ^{1/2} Uᵀ`.
//!
//! Weights are `s_i = exp(−α_m m(q, q_i)²)` normalised to sum 1, computed as a
//! max-shifted softmax of `−α_m m²` so a query far from every entry still yields a convex
//! combination (the nearest entries win) instead of `0/0`.

use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

/// Why a metric could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named by their messages
pub enum MetricError {
    /// The metric needs a state dimension of at least 1.
    #[error("metric dimension must be at least 1")]
    Empty,
    /// The matrix is not square `N × N`.
    #[error("matrix must be square: got {rows} rows, a row of length {cols}")]
    NotSquare { rows: usize, cols: usize },
    /// An entry is NaN or infinite.
    #[error("matrix entry ({row}, {col}) is not finite")]
    NonFinite { row: usize, col: usize },
    /// `M` is not symmetric within tolerance.
    #[error("M is not symmetric: M[{row}][{col}] − M[{col}][{row}] = {diff:e}")]
    NotSymmetric { row: usize, col: usize, diff: f64 },
    /// `M` has a clearly negative eigenvalue.
    #[error("M is not positive semi-definite: eigenvalue {eigenvalue:e}")]
    NotPsd { eigenvalue: f64 },
    /// `M = ZᵀZ` overflows: some entry of `Z` is too large.
    #[error("M = ZᵀZ overflows at ({row}, {col}): the entries of Z are too large")]
    Overflow { row: usize, col: usize },
}

/// A Mahalanobis metric `M = ZᵀZ` of dimension `N`. Stores both `Z` and `M`, row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "MetricFile", into = "MetricFile")]
pub struct Metric {
    n: usize,
    z: Vec<f64>,
    m: Vec<f64>,
}

/// On-disk form: `Z` as rows (M is derived).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MetricFile {
    z: Vec<Vec<f64>>,
}

impl TryFrom<MetricFile> for Metric {
    type Error = MetricError;
    fn try_from(f: MetricFile) -> Result<Self, MetricError> {
        Metric::from_z_rows(&f.z)
    }
}

impl From<Metric> for MetricFile {
    fn from(m: Metric) -> Self {
        MetricFile { z: m.z_rows() }
    }
}

fn flatten(rows: &[Vec<f64>]) -> Result<(usize, Vec<f64>), MetricError> {
    let n = rows.len();
    if n == 0 {
        return Err(MetricError::Empty);
    }
    let mut flat = Vec::with_capacity(n * n);
    for (r, row) in rows.iter().enumerate() {
        if row.len() != n {
            return Err(MetricError::NotSquare { rows: n, cols: row.len() });
        }
        if let Some(c) = row.iter().position(|v| !v.is_finite()) {
            return Err(MetricError::NonFinite { row: r, col: c });
        }
        flat.extend_from_slice(row);
    }
    Ok((n, flat))
}

impl Metric {
    /// The Euclidean metric `M = Z = I`.
    pub fn identity(n: usize) -> Self {
        let mut z = vec![0.0; n * n];
        for i in 0..n {
            z[i * n + i] = 1.0;
        }
        Self { n, m: z.clone(), z }
    }

    /// From any square `Z` (row-major, `n × n`): `M = ZᵀZ` is PSD by construction.
    pub fn from_z(n: usize, z: &[f64]) -> Result<Self, MetricError> {
        if n == 0 {
            return Err(MetricError::Empty);
        }
        if z.len() != n * n {
            return Err(MetricError::NotSquare { rows: n, cols: z.len() / n.max(1) });
        }
        if let Some(i) = z.iter().position(|v| !v.is_finite()) {
            return Err(MetricError::NonFinite { row: i / n, col: i % n });
        }
        let mut m = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                m[i * n + j] = (0..n).map(|k| z[k * n + i] * z[k * n + j]).sum();
            }
        }
        // Found by the arbitrary-command proptest: finite Z entries of 1e231 give M = inf.
        if let Some(i) = m.iter().position(|v| !v.is_finite()) {
            return Err(MetricError::Overflow { row: i / n, col: i % n });
        }
        Ok(Self { n, z: z.to_vec(), m })
    }

    /// From `Z` given as rows.
    pub fn from_z_rows(rows: &[Vec<f64>]) -> Result<Self, MetricError> {
        let (n, z) = flatten(rows)?;
        Self::from_z(n, &z)
    }

    /// From a given `M` (rows): checks symmetry and positive semi-definiteness (relative
    /// tolerance 1e-9 of the largest eigenvalue), then takes the symmetric PSD square root
    /// `Z = U Λ^{1/2} Uᵀ` (tiny negative eigenvalues from round-off are clamped to 0).
    pub fn from_m_rows(rows: &[Vec<f64>]) -> Result<Self, MetricError> {
        let (n, m) = flatten(rows)?;
        let scale = m.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(f64::MIN_POSITIVE);
        for i in 0..n {
            for j in i + 1..n {
                let diff = m[i * n + j] - m[j * n + i];
                if diff.abs() > 1e-9 * scale {
                    return Err(MetricError::NotSymmetric { row: i, col: j, diff });
                }
            }
        }
        let mat = DMatrix::from_row_slice(n, n, &m);
        let sym = (&mat + mat.transpose()) * 0.5;
        let eig = SymmetricEigen::new(sym);
        let max_ev = eig.eigenvalues.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
        if let Some(&bad) = eig.eigenvalues.iter().find(|&&v| v < -1e-9 * max_ev.max(f64::MIN_POSITIVE)) {
            return Err(MetricError::NotPsd { eigenvalue: bad });
        }
        let sqrt_diag = DMatrix::from_diagonal(&eig.eigenvalues.map(|v| v.max(0.0).sqrt()));
        let z = &eig.eigenvectors * sqrt_diag * eig.eigenvectors.transpose();
        let z_rows: Vec<f64> =
            (0..n).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| 0.5 * (z[(i, j)] + z[(j, i)])).collect();
        Self::from_z(n, &z_rows)
    }

    /// The metric `k M`: `Z` times `√k`, so that `α M` and `(α/k)·(k M)` weigh alike
    /// (what a daemon running `α_model` needs to be sent to weigh by `α M`: `k = α/α_model`).
    pub fn scaled(&self, k: f64) -> Result<Self, MetricError> {
        let s = k.sqrt();
        let z: Vec<f64> = self.z.iter().map(|v| v * s).collect();
        Self::from_z(self.n, &z)
    }

    /// State dimension `N`.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// `Z`, row-major.
    pub fn z(&self) -> &[f64] {
        &self.z
    }

    /// `M = ZᵀZ`, row-major.
    pub fn m(&self) -> &[f64] {
        &self.m
    }

    /// `Z` as rows.
    pub fn z_rows(&self) -> Vec<Vec<f64>> {
        self.z.chunks(self.n).map(<[f64]>::to_vec).collect()
    }

    /// `M` as rows.
    pub fn m_rows(&self) -> Vec<Vec<f64>> {
        self.m.chunks(self.n).map(<[f64]>::to_vec).collect()
    }

    /// Copies another metric of the same dimension into this one without allocating.
    /// Returns false (and changes nothing) if the dimensions differ.
    pub fn assign(&mut self, other: &Metric) -> bool {
        if other.n != self.n {
            return false;
        }
        self.z.copy_from_slice(&other.z);
        self.m.copy_from_slice(&other.m);
        true
    }

    /// Squared distance `(a/s − b/s)ᵀ M (a/s − b/s)` with `inv_s = 1/s`; scaling before the
    /// subtraction keeps it finite for any finite inputs once `s ≥ max(|a|, |b|)`.
    /// Allocation-free; `a`, `b` have length `N`.
    #[inline]
    fn dist_sq_scaled(&self, a: &[f64], b: &[f64], inv_s: f64) -> f64 {
        let n = self.n;
        let mut acc = 0.0;
        for i in 0..n {
            let di = a[i] * inv_s - b[i] * inv_s;
            let row = &self.m[i * n..(i + 1) * n];
            let mut r = 0.0;
            for j in 0..n {
                r += row[j] * (a[j] * inv_s - b[j] * inv_s);
            }
            acc += di * r;
        }
        acc.max(0.0)
    }

    /// Squared distance `m(a, b)² = (a − b)ᵀ M (a − b)` (eq. 4). Allocation-free.
    pub fn dist_sq(&self, a: &[f64], b: &[f64]) -> f64 {
        self.dist_sq_scaled(a, b, 1.0)
    }

    /// Normalised blend weights of eq. 3 for query `q` against the `K = out.len()`
    /// entries `qs` (row-major `K × N`): `w_k ∝ exp(−α_m m(q, q_k)²)`, computed as a
    /// max-shifted softmax. Allocation-free. For any finite `q` and `α_m ≥ 0` the result is
    /// finite, non-negative and sums to 1: if a squared distance overflows f64, the
    /// differences are rescaled and the weight goes to the nearest entries in equal
    /// shares (the limit of the softmax).
    pub fn weights(&self, q: &[f64], qs: &[f64], alpha_m: f64, out: &mut [f64]) {
        let n = self.n;
        let mut max = f64::NEG_INFINITY;
        let mut finite = true;
        for (o, qk) in out.iter_mut().zip(qs.chunks_exact(n)) {
            *o = -alpha_m * self.dist_sq(q, qk);
            finite &= o.is_finite();
            max = max.max(*o);
        }
        if finite && max.is_finite() {
            let mut sum = 0.0;
            for o in out.iter_mut() {
                *o = (*o - max).exp();
                sum += *o;
            }
            // sum ≥ 1: the largest logit contributes exp(0).
            for o in out.iter_mut() {
                *o /= sum;
            }
            return;
        }
        // Overflow: rescale every coordinate to at most 1 in magnitude.
        let big = q.iter().chain(qs).fold(0.0f64, |m, v| m.max(v.abs()));
        let inv_s = if big.is_finite() && big > 0.0 { 1.0 / big } else { 1.0 / f64::MAX };
        let mut min = f64::INFINITY;
        for (o, qk) in out.iter_mut().zip(qs.chunks_exact(n)) {
            *o = self.dist_sq_scaled(q, qk, inv_s);
            min = min.min(*o);
        }
        let mut count = 0usize;
        for o in out.iter_mut() {
            let nearest = *o <= min;
            *o = if nearest { 1.0 } else { 0.0 };
            count += nearest as usize;
        }
        let share = 1.0 / count.max(1) as f64;
        for o in out.iter_mut() {
            *o *= share;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_z_whose_m_overflows_is_refused() {
        // Regression (arbitrary-command proptest): finite Z, infinite M.
        let e = Metric::from_z(2, &[0.0, -4.4e231, 0.0, 0.0]).unwrap_err();
        assert!(matches!(e, MetricError::Overflow { row: 1, col: 1 }), "{e}");
    }

    #[test]
    fn from_m_takes_the_symmetric_square_root() {
        let m = vec![vec![2.0, -0.5], vec![-0.5, 1.0]];
        let metric = Metric::from_m_rows(&m).unwrap();
        let z = metric.z();
        assert!((z[1] - z[2]).abs() < 1e-14, "Z symmetric");
        for (a, b) in metric.m().iter().zip(m.concat()) {
            assert!((a - b).abs() < 1e-12);
        }
    }

    #[test]
    fn from_m_rejects_bad_matrices() {
        assert!(matches!(
            Metric::from_m_rows(&[vec![1.0, 2.0], vec![0.0, 1.0]]),
            Err(MetricError::NotSymmetric { .. })
        ));
        assert!(matches!(Metric::from_m_rows(&[vec![1.0, 2.0], vec![2.0, 1.0]]), Err(MetricError::NotPsd { .. })));
        assert!(matches!(Metric::from_m_rows(&[vec![1.0, 2.0]]), Err(MetricError::NotSquare { .. })));
        assert!(matches!(Metric::from_m_rows(&[vec![f64::NAN]]), Err(MetricError::NonFinite { .. })));
        assert!(matches!(Metric::from_m_rows(&[]), Err(MetricError::Empty)));
    }

    #[test]
    fn distance_is_symmetric_and_mahalanobis() {
        let metric = Metric::from_m_rows(&[vec![4.0, 0.0], vec![0.0, 1.0]]).unwrap();
        assert_eq!(metric.dist_sq(&[1.0, 0.0], &[0.0, 0.0]), 4.0);
        assert_eq!(metric.dist_sq(&[0.0, 3.0], &[0.0, 0.0]), 9.0);
        assert_eq!(metric.dist_sq(&[0.3, 0.1], &[1.0, 2.0]), metric.dist_sq(&[1.0, 2.0], &[0.3, 0.1]));
    }

    #[test]
    fn weights_far_away_and_overflowing_stay_convex() {
        let metric = Metric::identity(2);
        let qs = [0.0, 0.0, 1.0, 0.0, 5.0, 5.0];
        let mut w = [0.0; 3];
        // From (1e6, 0) the entry (5, 5) is nearest: m² = 1e12 − 1e7 + 50 vs 1e12 − 2e6 + 1.
        metric.weights(&[1e6, 0.0], &qs, 1.0, &mut w);
        assert_eq!(w, [0.0, 0.0, 1.0]);
        metric.weights(&[f64::MAX, -f64::MAX], &qs, 1.0, &mut w);
        assert!(w.iter().all(|v| v.is_finite() && *v >= 0.0));
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // Equidistant: equal shares.
        metric.weights(&[0.5, 0.0], &qs[..4], 1.0, &mut w[..2]);
        assert!((w[0] - 0.5).abs() < 1e-15 && (w[1] - 0.5).abs() < 1e-15);
    }

    #[test]
    fn serde_round_trip_rejects_garbage() {
        let metric = Metric::from_m_rows(&[vec![2.0, 0.3], vec![0.3, 1.0]]).unwrap();
        let json = serde_json::to_string(&metric).unwrap();
        let back: Metric = serde_json::from_str(&json).unwrap();
        assert_eq!(back, metric);
        assert!(serde_json::from_str::<Metric>(r#"{"z": [[1.0, 2.0]]}"#).is_err());
    }
}
