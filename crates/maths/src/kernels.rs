//! The inner loops of the pruned blend and its tree, each built twice — for the baseline
//! x86-64 and for AVX2 — and chosen at run time by [`wide_available`]. Both builds run the
//! same additions in the same order (no fused multiply-add: Rust does not contract), so
//! their results are bit-identical; only their speed differs.

/// `ay += w c`, `ad += dw c`: the blend's inner loop, one entry's coefficients into the
/// aggregates. Built twice, for the baseline x86-64 and for AVX2, chosen at run time; the
/// same additions in the same order either way (no fused multiply-add: Rust does not
/// contract), so the results are bit-identical.
#[inline]
pub(crate) fn accumulate(wide: bool, ay: &mut [f64], ad: &mut [f64], w: f64, dw: f64, c: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if wide {
        // SAFETY: `wide` is true only where `wide_available` found AVX2 on this CPU.
        unsafe { accumulate_avx2(ay, ad, w, dw, c) };
        return;
    }
    let _ = wide;
    accumulate_plain(ay, ad, w, dw, c);
}

#[inline(always)]
fn accumulate_plain(ay: &mut [f64], ad: &mut [f64], w: f64, dw: f64, c: &[f32]) {
    for ((y, d), &c) in ay.iter_mut().zip(ad.iter_mut()).zip(c) {
        let c = f64::from(c);
        *y += w * c;
        *d += dw * c;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn accumulate_avx2(ay: &mut [f64], ad: &mut [f64], w: f64, dw: f64, c: &[f32]) {
    accumulate_plain(ay, ad, w, dw, c);
}

/// Whether this CPU has AVX2 (for the AVX2 builds of the inner loops).
pub(crate) fn wide_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// `out[j] = Σ_k (cols[k stride + j] − p_k)²`, coordinate by coordinate (a leaf's block,
/// `stride` its length; or the candidate cache's columns).
#[inline]
pub(crate) fn distances(wide: bool, cols: &[f64], stride: usize, p: &[f64], out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if wide {
        // SAFETY: `wide` is true only where `wide_available` found AVX2 on this CPU.
        unsafe { distances_avx2(cols, stride, p, out) };
        return;
    }
    let _ = wide;
    distances_plain(cols, stride, p, out);
}

#[inline(always)]
fn distances_plain(cols: &[f64], stride: usize, p: &[f64], out: &mut [f64]) {
    let len = out.len();
    out.fill(0.0);
    for (k, &pk) in p.iter().enumerate() {
        for (o, &x) in out.iter_mut().zip(&cols[k * stride..k * stride + len]) {
            *o += (x - pk) * (x - pk);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn distances_avx2(cols: &[f64], stride: usize, p: &[f64], out: &mut [f64]) {
    distances_plain(cols, stride, p, out);
}
