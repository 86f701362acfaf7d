//! The weight glide both blends run, dense ([`crate::blend`]) and pruned
//! ([`crate::prune`]): one implementation, so that the pruned blend's weights follow the
//! dense blend's filters operation for operation.

/// Eq. 12 on weights `w` toward targets `t` over `dt`, exact: `w ← t + (w − t) e^{−α_s Δt}`,
/// renormalised, and `ẇ = α_s (t − w)`. Returns `(e^{−α_s Δt}, the sum renormalised by)`.
#[inline(always)]
pub(crate) fn filter_first(w: &mut [f64], dw: &mut [f64], t: &[f64], alpha_s: f64, dt: f64) -> (f64, f64) {
    let a = (-alpha_s * dt).exp();
    let mut sum = 0.0;
    for (w, &t) in w.iter_mut().zip(t) {
        *w = t + (*w - t) * a;
        sum += *w;
    }
    for ((w, dw), &t) in w.iter_mut().zip(dw.iter_mut()).zip(t) {
        *w /= sum;
        *dw = alpha_s * (t - *w);
    }
    (a, sum)
}

/// One weight's step of the critically damped filter (`ω = 2 α_s`, `e_dt = e^{−ω Δt}`)
/// toward target `t`, exact, clamped at 0 (not yet renormalised); returns the unclamped
/// offset `e1` to the target (`w < 0` before the clamp when `t + e1 < 0`). Each blend runs
/// its own loop over it: a callback in the dense blend's loop kept it from vectorising
/// (a 10⁴-entry step 40 % slower).
#[inline(always)]
pub(crate) fn second_step(w: &mut f64, dw: &mut f64, t: f64, omega: f64, e_dt: f64, dt: f64) -> f64 {
    let (e, v) = (*w - t, *dw);
    let c = v + omega * e;
    let e1 = (e + c * dt) * e_dt;
    *dw = (v - omega * c * dt) * e_dt;
    *w = (t + e1).max(0.0);
    e1
}
