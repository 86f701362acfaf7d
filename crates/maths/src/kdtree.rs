//! A static k-d tree over points in `R^D`, for the pruned blend ([`crate::prune`]): built
//! once (allocates), queried without allocating.
//!
//! Nodes split at the median of their box's widest side; leaves hold at most [`LEAF`]
//! points, stored contiguously in tree order. Queries answer in tree positions
//! ([`KdTree::index`] maps them to the caller's): points near each other in space are near
//! each other in that order, so a caller that stores its own per-point data in it reads
//! a query's answers from a few contiguous runs of memory. Every node keeps its points' bounding box, so
//! a query knows how near any point of a subtree can be and can bound what it leaves out.
//! The tree is balanced: its depth is at most `⌈log₂(n / LEAF)⌉ + 1`, far below the
//! query stack's [`MAX_DEPTH`] for any `n` that fits in memory.

/// Most points in a leaf.
pub const LEAF: usize = 64;
/// The query stack's capacity: the depth of a tree of 2⁶⁰ points.
pub const MAX_DEPTH: usize = 64;

const NONE: u32 = u32::MAX;

#[derive(Debug, Clone, Copy)]
struct Node {
    start: u32,
    end: u32,
    left: u32,
    right: u32,
}

/// What a [`KdTree::around_nearest`] query found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ball {
    /// Points written to the output.
    pub found: usize,
    /// An upper bound on `Σ exp(−α (d_k² − d₀²))` over the points left out (outside the
    /// radius, or beyond the output's capacity), for the query's `α` and `d₀²`.
    pub left_out: f64,
    /// Whether points within the radius were left out because the output was full.
    pub overflowed: bool,
}

/// A k-d tree over `n` points of dimension `dim`.
#[derive(Debug, Clone)]
pub struct KdTree {
    dim: usize,
    /// The points in tree order, leaf by leaf; within a leaf of `len` points starting at
    /// `start`, one coordinate after the other (`cols[start dim + k len + j]`): a leaf is
    /// one contiguous block (a page or two, however large the tree), its distances
    /// contiguous runs the compiler vectorises.
    cols: Vec<f64>,
    /// Whether this CPU runs the AVX2 build of the leaf scan.
    wide: bool,
    /// The caller's index of each point in tree order.
    index: Vec<u32>,
    nodes: Vec<Node>,
    /// Per node, its box: `lo[dim]` then `hi[dim]`.
    boxes: Vec<f64>,
}

impl KdTree {
    /// Builds the tree over `points` (row-major `n × dim`, finite). `None` if `dim` is 0,
    /// the points are not whole rows, there are none, or more than `u32::MAX − 1`.
    pub fn build(dim: usize, points: &[f64]) -> Option<Self> {
        if dim == 0 || points.is_empty() || !points.len().is_multiple_of(dim) {
            return None;
        }
        let n = points.len() / dim;
        if n >= NONE as usize {
            return None;
        }
        let mut order: Vec<u32> = (0..n as u32).collect();
        let mut t = Self {
            dim,
            cols: Vec::new(),
            wide: crate::kernels::wide_available(),
            index: Vec::new(),
            nodes: Vec::new(),
            boxes: Vec::new(),
        };
        t.split(points, &mut order, 0);
        t.cols = Vec::with_capacity(points.len());
        for node in t.nodes.iter().filter(|node| node.left == NONE) {
            let leaf = &order[node.start as usize..node.end as usize];
            for k in 0..dim {
                t.cols.extend(leaf.iter().map(|&i| points[i as usize * dim + k]));
            }
        }
        t.index = order;
        Some(t)
    }

    /// Adds the node for `order[start..start + order.len()]` and its subtree; returns its id.
    fn split(&mut self, points: &[f64], order: &mut [u32], start: usize) -> u32 {
        let d = self.dim;
        let id = self.nodes.len() as u32;
        let (mut lo, mut hi) = (vec![f64::INFINITY; d], vec![f64::NEG_INFINITY; d]);
        for &i in order.iter() {
            for k in 0..d {
                let v = points[i as usize * d + k];
                lo[k] = lo[k].min(v);
                hi[k] = hi[k].max(v);
            }
        }
        let end = start + order.len();
        self.nodes.push(Node { start: start as u32, end: end as u32, left: NONE, right: NONE });
        self.boxes.extend_from_slice(&lo);
        self.boxes.extend_from_slice(&hi);
        if order.len() <= LEAF {
            return id;
        }
        let axis = (0..d).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(0);
        let mid = order.len() / 2;
        order.select_nth_unstable_by(mid, |&a, &b| {
            points[a as usize * d + axis].total_cmp(&points[b as usize * d + axis])
        });
        let (left, right) = order.split_at_mut(mid);
        let l = self.split(points, left, start);
        let r = self.split(points, right, start + mid);
        self.nodes[id as usize].left = l;
        self.nodes[id as usize].right = r;
        id
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// Never empty (built from at least one point).
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Dimension of the points.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The caller's index of the point at each tree position (what the queries return).
    pub fn index(&self) -> &[u32] {
        &self.index
    }

    /// Squared distance from `p` to node `id`'s box.
    #[inline]
    fn box_dist_sq(&self, id: u32, p: &[f64]) -> f64 {
        let d = self.dim;
        let b = &self.boxes[id as usize * 2 * d..(id as usize + 1) * 2 * d];
        let mut s = 0.0;
        for k in 0..d {
            let e = (b[k] - p[k]).max(p[k] - b[d + k]).max(0.0);
            s += e * e;
        }
        s
    }

    /// The squared distances from `p` of leaf `node`'s points, into `out[..len]`.
    #[inline]
    fn leaf_dist_sq(&self, node: Node, p: &[f64], out: &mut [f64; LEAF]) -> usize {
        let (a, b) = (node.start as usize, node.end as usize);
        let len = (b - a).min(LEAF);
        let block = &self.cols[a * self.dim..(a + len) * self.dim];
        crate::kernels::distances(self.wide, block, len, p, &mut out[..len]);
        len
    }

    /// The nearest point to `p` (length `dim`): its tree position and squared distance.
    /// Allocation-free.
    pub fn nearest(&self, p: &[f64]) -> (usize, f64) {
        let mut best = (0usize, f64::INFINITY);
        let mut stack = [(0u32, 0.0f64); MAX_DEPTH];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (id, bd) = stack[sp];
            if bd > best.1 {
                continue;
            }
            let node = self.nodes[id as usize];
            if node.left == NONE {
                let mut d = [0.0; LEAF];
                let len = self.leaf_dist_sq(node, p, &mut d);
                for (j, &d2) in d[..len].iter().enumerate() {
                    let slot = node.start as usize + j;
                    if d2 < best.1 {
                        best = (slot, d2);
                    }
                }
                continue;
            }
            let (dl, dr) = (self.box_dist_sq(node.left, p), self.box_dist_sq(node.right, p));
            // The nearer child is visited first: pushed last.
            let (near, far) =
                if dl <= dr { ((node.left, dl), (node.right, dr)) } else { ((node.right, dr), (node.left, dl)) };
            for c in [far, near] {
                if c.1 <= best.1 && sp < MAX_DEPTH {
                    stack[sp] = c;
                    sp += 1;
                }
            }
        }
        best
    }
}

impl KdTree {
    /// In one pass: the nearest point's squared distance `d₀²` to `p`, and every point with
    /// `d² ≤ d₀² + reach` (its tree position) into `out` / `dist` (capacity `out.len()`), with [`Ball::left_out`]
    /// ≥ `Σ exp(−alpha (d_k² − d₀²))` over every point not written. Nearer subtrees are
    /// visited first, so `d₀²` is found early and the radius shrinks to its final value
    /// while the search runs; points collected under a larger radius are moved to the bound
    /// at the end. Allocation-free.
    pub fn around_nearest(&self, p: &[f64], reach: f64, alpha: f64, out: &mut [u32], dist: &mut [f64]) -> (Ball, f64) {
        let cap = out.len().min(dist.len());
        let mut ball = Ball { found: 0, left_out: 0.0, overflowed: false };
        // Pruned subtrees and left-out points, kept as (count, squared distance) minima
        // against the radius of the moment; their terms are taken once d₀² is final.
        let mut d0 = f64::INFINITY;
        let mut pending = [(0.0f64, 0.0f64); MAX_DEPTH * 2];
        let mut n_pending = 0usize;
        // Left-out points in two groups, each counted at its nearest: those within one more
        // `reach` of the radius (terms up to ε), and the rest (terms below ε²).
        let (mut near_count, mut near_d2) = (0.0f64, f64::INFINITY);
        let mut far_count = 0.0f64;
        let mut far_d2 = f64::INFINITY;
        let mut stack = [(0u32, 0.0f64); MAX_DEPTH];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (id, bd) = stack[sp];
            let node = self.nodes[id as usize];
            let count = (node.end - node.start) as f64;
            if bd > d0 + reach {
                // Beyond the radius: its term is at most count · e^{−α(bd − d₀²)}.
                if n_pending < pending.len() {
                    pending[n_pending] = (count, bd);
                    n_pending += 1;
                } else {
                    far_count += count;
                    far_d2 = far_d2.min(bd);
                }
                continue;
            }
            if node.left == NONE {
                let mut d = [0.0; LEAF];
                let len = self.leaf_dist_sq(node, p, &mut d);
                for (j, &d2) in d[..len].iter().enumerate() {
                    let slot = node.start as usize + j;
                    d0 = d0.min(d2);
                    if d2 <= d0 + reach && ball.found < cap {
                        out[ball.found] = slot as u32;
                        dist[ball.found] = d2;
                        ball.found += 1;
                    } else if d2 <= d0 + 2.0 * reach {
                        ball.overflowed |= d2 <= d0 + reach;
                        near_count += 1.0;
                        near_d2 = near_d2.min(d2);
                    } else {
                        far_count += 1.0;
                        far_d2 = far_d2.min(d2);
                    }
                }
                continue;
            }
            let (dl, dr) = (self.box_dist_sq(node.left, p), self.box_dist_sq(node.right, p));
            let (near, far) =
                if dl <= dr { ((node.left, dl), (node.right, dr)) } else { ((node.right, dr), (node.left, dl)) };
            for c in [far, near] {
                if sp < MAX_DEPTH {
                    stack[sp] = c;
                    sp += 1;
                } else {
                    far_count += (self.nodes[c.0 as usize].end - self.nodes[c.0 as usize].start) as f64;
                    far_d2 = far_d2.min(c.1);
                    ball.overflowed = true;
                }
            }
        }
        // The radius is final: points found under a larger one go to the bound.
        let r2 = d0 + reach;
        let mut k = 0;
        while k < ball.found {
            if dist[k] > r2 {
                near_count += 1.0;
                near_d2 = near_d2.min(dist[k]);
                ball.found -= 1;
                out[k] = out[ball.found];
                dist[k] = dist[ball.found];
            } else {
                k += 1;
            }
        }
        let term = |d2: f64| (-alpha * (d2 - d0)).exp();
        for &(count, bd) in &pending[..n_pending] {
            ball.left_out += count * term(bd);
        }
        for (count, d2) in [(near_count, near_d2), (far_count, far_d2)] {
            if count > 0.0 {
                ball.left_out += count * term(d2);
            }
        }
        (ball, d0)
    }
}

/// Points left out of a [`KdTree::within`] query: `count` of them, none nearer to the
/// query than `√d2`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Group {
    /// How many points.
    pub count: f64,
    /// A lower bound on their squared distances to the query.
    pub d2: f64,
}

impl KdTree {
    /// Every point with `d² ≤ r2` from `p`: their tree positions into `out` (in tree order)
    /// and their coordinates into `coords` (coordinate `k` of the `j`-th at
    /// `coords[k out.len() + j]`); every other point into `groups` (a subtree at its box's
    /// distance, a leaf's far points at the nearest of them; a full `groups` merges into
    /// its last). Returns the points written and the groups used, or `None` if `out` was
    /// too small. Allocation-free.
    pub fn within(
        &self,
        p: &[f64],
        r2: f64,
        out: &mut [u32],
        coords: &mut [f64],
        groups: &mut [Group],
    ) -> Option<(usize, usize)> {
        let (cap, d) = (out.len(), self.dim);
        if coords.len() < cap * d || groups.is_empty() {
            return None;
        }
        let (mut found, mut n_groups) = (0usize, 0usize);
        let mut add = |groups: &mut [Group], g: Group| {
            if n_groups < groups.len() {
                groups[n_groups] = g;
                n_groups += 1;
            } else {
                let last = &mut groups[n_groups - 1];
                (last.count, last.d2) = (last.count + g.count, last.d2.min(g.d2));
            }
        };
        let mut stack = [0u32; MAX_DEPTH];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let id = stack[sp];
            let node = self.nodes[id as usize];
            let bd = self.box_dist_sq(id, p);
            if bd > r2 {
                add(groups, Group { count: (node.end - node.start) as f64, d2: bd });
                continue;
            }
            if node.left == NONE {
                let mut dist = [0.0; LEAF];
                let len = self.leaf_dist_sq(node, p, &mut dist);
                let block = &self.cols[node.start as usize * d..(node.start as usize + len) * d];
                let mut far = Group { count: 0.0, d2: f64::INFINITY };
                for (j, &d2) in dist[..len].iter().enumerate() {
                    if d2 > r2 {
                        (far.count, far.d2) = (far.count + 1.0, far.d2.min(d2));
                        continue;
                    }
                    if found == cap {
                        return None;
                    }
                    out[found] = node.start + j as u32;
                    for k in 0..d {
                        coords[k * cap + found] = block[k * len + j];
                    }
                    found += 1;
                }
                if far.count > 0.0 {
                    add(groups, far);
                }
                continue;
            }
            // Left first (pushed last): the points come out in tree order.
            if sp + 2 > MAX_DEPTH {
                return None;
            }
            (stack[sp], stack[sp + 1]) = (node.right, node.left);
            sp += 2;
        }
        Some((found, n_groups))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn cloud(n: usize, dim: usize, seed: u64) -> Vec<f64> {
        let mut rng = Rng::new(seed);
        (0..n * dim).map(|_| rng.uniform()).collect()
    }

    fn brute(points: &[f64], dim: usize, p: &[f64]) -> Vec<f64> {
        points.chunks_exact(dim).map(|q| q.iter().zip(p).map(|(a, b)| (a - b) * (a - b)).sum()).collect()
    }

    #[test]
    fn nearest_agrees_with_brute_force() {
        for (n, dim) in [(1, 1), (17, 2), (1000, 2), (3000, 5)] {
            let pts = cloud(n, dim, 7 + n as u64);
            let tree = KdTree::build(dim, &pts).unwrap();
            let mut rng = Rng::new(3);
            for _ in 0..50 {
                let p: Vec<f64> = (0..dim).map(|_| rng.uniform() * 1.2 - 0.1).collect();
                let d = brute(&pts, dim, &p);
                let (i, d2) = tree.nearest(&p);
                let best = d.iter().copied().fold(f64::INFINITY, f64::min);
                assert_eq!(d2, best);
                assert_eq!(d[tree.index()[i] as usize], best);
            }
        }
    }

    #[test]
    fn the_one_pass_query_finds_what_brute_force_finds() {
        for (n, dim) in [(1, 1), (17, 2), (200, 2), (1000, 2), (3000, 5)] {
            let pts = cloud(n, dim, 11 + n as u64);
            let tree = KdTree::build(dim, &pts).unwrap();
            let mut rng = Rng::new(5);
            for _ in 0..50 {
                let p: Vec<f64> = (0..dim).map(|_| rng.uniform() * 1.2 - 0.1).collect();
                let d = brute(&pts, dim, &p);
                let best = d.iter().copied().fold(f64::INFINITY, f64::min);
                let (reach, alpha) = (0.03, 40.0);
                let (mut out, mut dist) = (vec![0u32; n], vec![0.0; n]);
                let (ball, d0) = tree.around_nearest(&p, reach, alpha, &mut out, &mut dist);
                assert_eq!(d0, best);
                assert!(!ball.overflowed);
                let mut got: Vec<u32> = out[..ball.found].iter().map(|&s| tree.index()[s as usize]).collect();
                got.sort_unstable();
                let want: Vec<u32> = (0..n as u32).filter(|&k| d[k as usize] <= best + reach).collect();
                assert_eq!(got, want);
                let left: f64 = (0..n).filter(|&k| d[k] > best + reach).map(|k| (-alpha * (d[k] - best)).exp()).sum();
                assert!(ball.left_out >= left * (1.0 - 1e-12), "bound {} < {left}", ball.left_out);
            }
        }
    }

    #[test]
    fn the_fixed_radius_query_finds_what_brute_force_finds_and_groups_the_rest() {
        for (n, dim) in [(1, 1), (17, 2), (1000, 2), (3000, 5)] {
            let pts = cloud(n, dim, 13 + n as u64);
            let tree = KdTree::build(dim, &pts).unwrap();
            let mut rng = Rng::new(9);
            for _ in 0..30 {
                let p: Vec<f64> = (0..dim).map(|_| rng.uniform() * 1.2 - 0.1).collect();
                let d = brute(&pts, dim, &p);
                let r2 = 0.02 + 0.1 * rng.uniform();
                let (mut out, mut coords, mut groups) = (vec![0u32; n], vec![0.0; n * dim], vec![Group::default(); 8]);
                let (found, ng) = tree.within(&p, r2, &mut out, &mut coords, &mut groups).unwrap();
                let got: Vec<u32> = out[..found].to_vec();
                assert!(got.windows(2).all(|w| w[0] < w[1]), "tree order");
                let mut ids: Vec<u32> = got.iter().map(|&s| tree.index()[s as usize]).collect();
                ids.sort_unstable();
                let want: Vec<u32> = (0..n as u32).filter(|&k| d[k as usize] <= r2).collect();
                assert_eq!(ids, want);
                for (j, &s) in got.iter().enumerate() {
                    let i = tree.index()[s as usize] as usize;
                    for k in 0..dim {
                        assert_eq!(coords[k * n + j], pts[i * dim + k]);
                    }
                }
                // The groups hold every other point, none nearer than its group says.
                let left = n - found;
                assert_eq!(groups[..ng].iter().map(|g| g.count).sum::<f64>(), left as f64);
                let nearest_left = (0..n).filter(|&k| d[k] > r2).map(|k| d[k]).fold(f64::INFINITY, f64::min);
                let nearest_group = groups[..ng].iter().map(|g| g.d2).fold(f64::INFINITY, f64::min);
                assert!(nearest_group <= nearest_left && (left == 0 || nearest_group > r2));
            }
            // Too small an output: refused, not truncated.
            let (mut out, mut coords, mut groups) = (vec![0u32; 0], vec![0.0; 0], vec![Group::default(); 8]);
            assert_eq!(tree.within(&pts[..dim], 10.0, &mut out, &mut coords, &mut groups), None);
        }
    }

    #[test]
    fn a_full_output_is_reported_and_counted_in_the_bound() {
        let pts = cloud(500, 2, 1);
        let tree = KdTree::build(2, &pts).unwrap();
        let (mut out, mut dist) = (vec![0u32; 10], vec![0.0; 10]);
        let (ball, _) = tree.around_nearest(&[0.5, 0.5], 10.0, 1.0, &mut out, &mut dist);
        assert_eq!(ball.found, 10);
        assert!(ball.overflowed);
        // 490 points left out, each term ≥ exp(−1 · 0.5) (every point within √0.5 of the
        // query, so d² − d₀² ≤ 0.5).
        assert!(ball.left_out >= 490.0 * (-0.5f64).exp());
    }

    #[test]
    fn malformed_input_builds_no_tree() {
        assert!(KdTree::build(0, &[1.0]).is_none());
        assert!(KdTree::build(2, &[]).is_none());
        assert!(KdTree::build(2, &[1.0, 2.0, 3.0]).is_none());
    }
}
