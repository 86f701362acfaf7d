//! The pruned blend's per-entry data: the metric's transform `Z q`, and the coefficients of
//! each entry's DMP in the shared responses, rounded to `f32` with the rounding recorded
//! for the position bound.

use crate::blend::BlendError;
use crate::db::Entry;
use crate::metric::Metric;

/// `B + 3` coefficients per (entry, DoF) — `g`, `y0 − g`, `z0`, `a w_b` — as `f32`, entry
/// after entry in the order given, and per (DoF, coefficient) the largest rounding over the
/// entries: `round[n width + b]` (the bound's `ρ_nb`).
pub(super) fn rounded(entries: &[&Entry], dofs: usize, width: usize) -> Result<(Vec<f32>, Vec<f64>), BlendError> {
    let mut coef = Vec::with_capacity(entries.len() * dofs * width);
    let mut round = vec![0.0f64; dofs * width];
    for e in entries {
        let d = &e.dmp;
        for j in 0..dofs {
            let g = d.goal()[j];
            let row = [g, d.y0()[j] - g, d.z0()[j]].into_iter().chain(d.weights(j).iter().map(|w| d.amplitude(j) * w));
            for (x, r) in row.zip(&mut round[j * width..(j + 1) * width]) {
                let x32 = x as f32;
                if !x32.is_finite() {
                    return Err(BlendError::BadParameter("a coefficient beyond f32's range"));
                }
                *r = r.max((x - f64::from(x32)).abs());
                coef.push(x32);
            }
        }
    }
    Ok((coef, round))
}

/// `out = Z q`: the state where the metric is Euclidean. Allocation-free.
pub(super) fn transform(metric: &Metric, q: &[f64], out: &mut [f64]) {
    let (n, z) = (metric.dim(), metric.z());
    for (i, o) in out.iter_mut().enumerate().take(n) {
        *o = (0..n).map(|j| z[i * n + j] * q[j]).sum();
    }
}

/// `Z q_k` for every row of `qs`.
pub(super) fn transform_all(metric: &Metric, qs: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; qs.len()];
    for (q, o) in qs.chunks_exact(metric.dim()).zip(out.chunks_exact_mut(metric.dim())) {
        transform(metric, q, o);
    }
    out
}
