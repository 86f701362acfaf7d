//! The target set's query without the tree, most ticks: a cache of the points near where
//! `Zq` was, valid while `Zq` stays within a margin of it.
//!
//! # Why it is exact
//! Around a centre `c` with nearest distance `d_c`, the cache holds every point within
//! `ρ = √((d_c + δ)² + reach) + δ` of `c`. For any `p` with `‖p − c‖ ≤ δ`, `p`'s nearest
//! distance is at most `d_c + ‖p − c‖`, so every point of `p`'s target set
//! (`d² ≤ d_p² + reach`) lies within `ρ` of `c`: the cache holds it, and `p`'s nearest
//! with it. The target set found in the cache is the tree's, point for point, with the
//! same squared distances.
//!
//! # The bound
//! The cached points outside the target set are counted in bands of `reach/4` beyond its
//! radius, each at its nearest. The points outside the cache are the tree's groups (a
//! subtree at its box's distance from `c`, a leaf's far points at the nearest): from `p`
//! none is nearer than `√d2 − ‖p − c‖`.
//!
//! A query outside the margin rebuilds the cache around it (one tree query of radius `ρ`,
//! the cost of about two plain ones); a cache too small for the ball halves the margin, and
//! until one fits, the plain tree query serves.

use crate::kdtree::{Ball, Group, KdTree};

/// The margin `δ` as a fraction of the target set's radius at the centre.
const MARGIN: f64 = 0.4;
/// The smallest margin tried before the cache gives up.
const MIN_MARGIN: f64 = 0.05;
/// Bands of `reach/4` beyond the target set's radius (the last holds every farther point).
const BANDS: usize = 12;
/// Relative slack on distances, against round-off in `‖p − c‖` and the square roots.
const SLACK: f64 = 1e-9;

/// The candidate cache (see the [module](self) documentation).
#[derive(Debug, Clone)]
pub(super) struct Candidates {
    slots: Vec<u32>,
    /// Coordinate `k` of candidate `j` at `cols[k cap + j]`.
    cols: Vec<f64>,
    n: usize,
    /// The tree's answer outside the cache (scratch for the rebuild).
    groups: Vec<Group>,
    /// Those groups in bands of `reach/4` of squared distance beyond `ρ²`: the points'
    /// count and the square root of the nearest's squared distance.
    far: [(f64, f64); BANDS],
    centre: Vec<f64>,
    /// `δ`; NaN while no cache is built.
    margin: f64,
    /// The margin's fraction of the target radius (halved when a cache did not fit).
    fraction: f64,
    /// The `reach` the cache was built for.
    reach: f64,
    d2: Vec<f64>,
    /// Whether this CPU runs the AVX2 build of the distance scan.
    wide: bool,
    /// Caches built.
    pub(super) rebuilds: u64,
}

impl Candidates {
    /// A cache of at most `cap` points in `dim` dimensions (allocates: all of it here).
    pub(super) fn new(dim: usize, cap: usize) -> Self {
        Self {
            slots: vec![0; cap],
            cols: vec![0.0; cap * dim],
            n: 0,
            groups: vec![Group::default(); 1024],
            far: [(0.0, f64::INFINITY); BANDS],
            centre: vec![0.0; dim],
            margin: f64::NAN,
            fraction: MARGIN,
            reach: f64::NAN,
            d2: vec![0.0; cap],
            wide: crate::kernels::wide_available(),
            rebuilds: 0,
        }
    }

    /// Forgets the cache (the parameters changed).
    pub(super) fn clear(&mut self) {
        (self.margin, self.fraction) = (f64::NAN, MARGIN);
    }

    /// As [`KdTree::around_nearest`] (the same points, the same squared distances, a bound
    /// of the same kind), from the cache; `None` where the plain query must serve.
    /// Allocation-free.
    pub(super) fn around_nearest(
        &mut self,
        tree: &KdTree,
        p: &[f64],
        reach: f64,
        alpha: f64,
        out: &mut [u32],
        dist: &mut [f64],
    ) -> Option<(Ball, f64)> {
        if !(reach.is_finite() && alpha > 0.0) || self.fraction < MIN_MARGIN {
            return None;
        }
        let mut shift = distance(p, &self.centre);
        if reach != self.reach || self.margin.is_nan() || shift > self.margin || shift.is_nan() {
            self.rebuild(tree, p, reach)?;
            shift = 0.0;
        }
        let shift = shift * (1.0 + SLACK);
        Some(self.scan(p, reach, alpha, shift, out, dist))
    }

    fn rebuild(&mut self, tree: &KdTree, p: &[f64], reach: f64) -> Option<()> {
        self.margin = f64::NAN;
        let (_, d0) = tree.nearest(p);
        while self.fraction >= MIN_MARGIN {
            let delta = self.fraction * (d0 + reach).sqrt();
            let rho = (((d0.sqrt() + delta).powi(2) + reach).sqrt() + delta) * (1.0 + SLACK);
            match tree.within(p, rho * rho, &mut self.slots, &mut self.cols, &mut self.groups) {
                Some((n, g)) => {
                    self.n = n;
                    self.far = [(0.0, f64::INFINITY); BANDS];
                    let (r2, width) = (rho * rho, reach / 4.0);
                    for group in &self.groups[..g] {
                        let band = (((group.d2 - r2).max(0.0) / width) as usize).min(BANDS - 1);
                        let (count, near) = &mut self.far[band];
                        (*count, *near) = (*count + group.count, near.min(group.d2.sqrt()));
                    }
                    self.centre.copy_from_slice(p);
                    (self.margin, self.reach) = (delta, reach);
                    self.rebuilds += 1;
                    return Some(());
                }
                None => self.fraction *= 0.5,
            }
        }
        None
    }

    fn scan(
        &mut self,
        p: &[f64],
        reach: f64,
        alpha: f64,
        shift: f64,
        out: &mut [u32],
        dist: &mut [f64],
    ) -> (Ball, f64) {
        let (n, cap) = (self.n, self.slots.len());
        let d2 = &mut self.d2[..n];
        crate::kernels::distances(self.wide, &self.cols, cap, p, d2);
        let d0 = d2.iter().copied().fold(f64::INFINITY, f64::min);
        let r2 = d0 + reach;
        let per_band = 4.0 / reach;
        let (mut count, mut near) = ([0.0f64; BANDS], [f64::INFINITY; BANDS]);
        let mut ball = Ball { found: 0, left_out: 0.0, overflowed: false };
        let cap_out = out.len().min(dist.len());
        for (j, &d) in d2.iter().enumerate() {
            if d <= r2 && ball.found < cap_out {
                out[ball.found] = self.slots[j];
                dist[ball.found] = d;
                ball.found += 1;
                continue;
            }
            ball.overflowed |= d <= r2;
            let band = (((d - r2).max(0.0) * per_band) as usize).min(BANDS - 1);
            count[band] += 1.0;
            near[band] = near[band].min(d);
        }
        let term = |d2: f64| (-alpha * (d2 - d0)).exp();
        for (&c, &d) in count.iter().zip(&near) {
            if c > 0.0 {
                ball.left_out += c * term(d);
            }
        }
        for &(c, near) in &self.far {
            if c > 0.0 {
                let lower = (near - shift).max(0.0);
                ball.left_out += c * term(lower * lower);
            }
        }
        (ball, d0)
    }
}

fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn exact_left_out(pts: &[f64], dim: usize, p: &[f64], d0: f64, alpha: f64, found: &[u32], tree: &KdTree) -> f64 {
        let kept: std::collections::HashSet<u32> = found.iter().map(|&s| tree.index()[s as usize]).collect();
        pts.chunks_exact(dim)
            .enumerate()
            .filter(|(i, _)| !kept.contains(&(*i as u32)))
            .map(|(_, x)| {
                let d2: f64 = x.iter().zip(p).map(|(a, b)| (a - b) * (a - b)).sum();
                (-alpha * (d2 - d0)).exp()
            })
            .sum()
    }

    /// The cache against the tree along a walk with small steps and jumps: the same target
    /// sets, the same distances, a bound on what each leaves out; it rebuilds only on
    /// leaving its margin.
    #[test]
    fn the_cache_finds_the_trees_target_sets_and_bounds_the_rest() {
        let (n, dim, alpha) = (3000, 5, 60.0);
        let mut rng = Rng::new(21);
        let pts: Vec<f64> = (0..n * dim).map(|_| rng.uniform()).collect();
        let tree = KdTree::build(dim, &pts).unwrap();
        let reach = (1e9f64).ln() / alpha;
        let mut cache = Candidates::new(dim, n);
        let (mut out_c, mut dist_c) = (vec![0u32; n], vec![0.0; n]);
        let (mut out_t, mut dist_t) = (vec![0u32; n], vec![0.0; n]);
        let mut p: Vec<f64> = (0..dim).map(|_| rng.uniform()).collect();
        for step in 0..400 {
            for v in &mut p {
                *v = if step % 100 == 99 { rng.uniform() } else { (*v + 0.004 * rng.normal()).clamp(0.0, 1.0) };
            }
            let (bc, d0c) = cache.around_nearest(&tree, &p, reach, alpha, &mut out_c, &mut dist_c).unwrap();
            let (bt, d0t) = tree.around_nearest(&p, reach, alpha, &mut out_t, &mut dist_t);
            assert_eq!(d0c, d0t);
            let mut c: Vec<(u32, u64)> = (0..bc.found).map(|k| (out_c[k], dist_c[k].to_bits())).collect();
            let mut t: Vec<(u32, u64)> = (0..bt.found).map(|k| (out_t[k], dist_t[k].to_bits())).collect();
            c.sort_unstable();
            t.sort_unstable();
            assert_eq!(c, t, "step {step}");
            let exact = exact_left_out(&pts, dim, &p, d0c, alpha, &out_c[..bc.found], &tree);
            assert!(bc.left_out >= exact * (1.0 - 1e-12), "step {step}: bound {} < {exact}", bc.left_out);
        }
        // Small steps are served from the cache: a rebuild at the start and at each jump,
        // and a few more as the walk leaves a margin.
        assert!(cache.rebuilds >= 4 && cache.rebuilds < 100, "{} rebuilds", cache.rebuilds);
    }

    /// A cache too small for any ball gives up (the tree serves), and a changed reach is a
    /// new cache.
    #[test]
    fn a_cache_too_small_gives_way_to_the_tree() {
        let (n, dim) = (2000, 2);
        let mut rng = Rng::new(4);
        let pts: Vec<f64> = (0..n * dim).map(|_| rng.uniform()).collect();
        let tree = KdTree::build(dim, &pts).unwrap();
        let (mut out, mut dist) = (vec![0u32; n], vec![0.0; n]);
        let mut tiny = Candidates::new(dim, 3);
        assert!(tiny.around_nearest(&tree, &[0.5, 0.5], 0.05, 100.0, &mut out, &mut dist).is_none());
        assert!(tiny.around_nearest(&tree, &[0.5, 0.5], 0.05, 100.0, &mut out, &mut dist).is_none());
        let mut cache = Candidates::new(dim, n);
        assert!(cache.around_nearest(&tree, &[0.5, 0.5], 0.05, 100.0, &mut out, &mut dist).is_some());
        assert!(cache.around_nearest(&tree, &[0.5, 0.5], 0.05, 100.0, &mut out, &mut dist).is_some());
        assert_eq!(cache.rebuilds, 1);
        assert!(cache.around_nearest(&tree, &[0.5, 0.5], 0.02, 250.0, &mut out, &mut dist).is_some());
        assert_eq!(cache.rebuilds, 2);
        // No kernel (α_m = 0): nothing to prune, the tree serves.
        assert!(cache.around_nearest(&tree, &[0.5, 0.5], f64::INFINITY, 0.0, &mut out, &mut dist).is_none());
    }
}
