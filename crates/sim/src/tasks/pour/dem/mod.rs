//! Maize kernels as a soft-sphere discrete-element (DEM) material: the physics pouring
//! world ([`super::physics`]) and its calibration scenes ([`super::calibrate`]) run on it.
//!
//! **Why our own DEM, not a rigid-body engine.** rapier3d 0.36 was tried first (the branch
//! history, docs/decisions/0061): its constraint solver, warm-started static friction and
//! no rolling resistance, locked a packed fill of frictional grains in a tilted cup — a
//! cup of kernels stood with a vertical free face at 90°, at any kernel friction that let
//! a heap stand — while a frictionless fill poured. Granular flow is what DEM is for: the
//! maize studies in the notes calibrate exactly this contact law (springs, Coulomb's
//! friction, rolling resistance) on the angle of repose. This is that law, a few hundred
//! lines, deterministic (one thread, `f64`, every sum in a fixed order: the same inputs
//! give the same state bit for bit).
//!
//! **A kernel** is a sphere of maize's mass and volume ([`MAIZE`]): radius 3.72 mm ± 5 %
//! (seeded; a monodisperse pack crystallises), density 1,300 kg/m³, so 0.28 g on
//! average. Spheres roll where kernels do not: the rolling resistance stands for the
//! kernel's flat shape, and is what the angle of repose calibrates.
//!
//! **The step.** A linear normal spring of [`Material::stiffness`] with the damping of the
//! restitution; the softness is DEM's usual one (a real kernel is ~10⁵ times stiffer): a
//! kernel under 30 others sinks by 0.08 mm, 2 % of its radius. The contact lasts
//! `π √(m*/k)` = 1.2 ms and the step, [`SUBSTEP`], is a fifteenth of it. Contacts are
//! found in a Verlet list (pairs within a skin of each other, rebuilt when a kernel has
//! moved half the skin) over a sorted cell grid.

pub mod contact;
pub mod sleep;
pub mod walls;

use contact::{History, Law, Touch, push};
use glam::{DAffine3, DVec3};
use sleep::{BodyMotion, NONE, WAKE_SPEED};
use walls::{Body, Ring, between};

/// The contact law's inputs for a granular material and its walls.
#[derive(Debug, Clone, Copy)]
pub struct Material {
    /// The mean radius \[m\].
    pub radius: f64,
    /// Radii are uniform in `radius · (1 ± spread)`.
    pub spread: f64,
    /// The grains' density \[kg/m³\].
    pub density: f64,
    /// The normal spring \[N/m\] (tangential: 2/7 of it, so both oscillate alike).
    pub stiffness: f64,
    /// Grain–grain restitution.
    pub restitution: f64,
    /// Grain–grain friction.
    pub friction: f64,
    /// Grain–grain rolling friction.
    pub rolling: f64,
    /// Grain–wall restitution.
    pub wall_restitution: f64,
    /// Grain–wall friction.
    pub wall_friction: f64,
    /// Grain–wall rolling friction.
    pub wall_rolling: f64,
}

/// Dry dent maize (the notes): kernel–kernel restitution 0.318, kernel–steel 0.5 and
/// friction 0.545 (the DEM study's); the kernel–kernel friction and the rolling friction
/// are this sphere model's own, calibrated on the angle of repose (`calibrate`). (The
/// restitution 0.318 is the study's, not an approximation of 1/π.)
#[allow(clippy::approx_constant)]
pub const MAIZE: Material = Material {
    radius: 0.00372,
    spread: 0.05,
    density: 1300.0,
    stiffness: 1000.0,
    restitution: 0.318,
    friction: 0.5,
    rolling: 0.13,
    wall_restitution: 0.5,
    wall_friction: 0.545,
    wall_rolling: 0.13,
};

/// A grain that falls below this height \[m\] is retired where it is: it no longer moves
/// or touches anything (it fell past every wall; the worlds put their floor above it).
pub const RETIRED_BELOW: f64 = -1.0;

/// The integration step \[s\]: 1/12 ms, a fourteenth of two kernels' contact (1.18 ms).
pub const SUBSTEP: f64 = 1.0 / 12_000.0;

impl Material {
    /// A grain's mass at `radius` \[kg\].
    pub fn mass(&self, radius: f64) -> f64 {
        self.density * 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3)
    }

    /// The mean grain's mass \[kg\].
    pub fn mean_mass(&self) -> f64 {
        // E[r³] for r uniform in R(1 ± s): R³ (1 + s²).
        self.mass(self.radius) * (1.0 + self.spread * self.spread)
    }

    fn law(&self, restitution: f64, friction: f64, rolling: f64) -> Law {
        Law {
            k_n: self.stiffness,
            k_t: self.stiffness * 2.0 / 7.0,
            zeta: Law::zeta_for(restitution),
            mu: friction,
            mu_roll: rolling,
        }
    }
}

/// A bed of grains and the kinematic bodies they touch.
pub struct Bed {
    material: Material,
    grain: Law,
    wall: Law,
    x: Vec<DVec3>,
    v: Vec<DVec3>,
    w: Vec<DVec3>,
    r: Vec<f64>,
    m: Vec<f64>,
    f: Vec<DVec3>,
    tq: Vec<DVec3>,
    /// The neighbour list: pairs `i < j` within the skin when it was built, sorted.
    pairs: Vec<(u32, u32)>,
    hist: Vec<History>,
    spare_pairs: Vec<(u32, u32)>,
    spare_hist: Vec<History>,
    /// The rebuild's bins: each grain's bucket, the buckets' starts, the grains by bucket.
    home: Vec<u32>,
    start: Vec<u32>,
    fill: Vec<u32>,
    order: Vec<u32>,
    anchor: Vec<DVec3>,
    skin: f64,
    bodies: Vec<Body>,
    active: Vec<bool>,
    /// Each grain's history with each ring (grain-major, [`Bed::rings`] per grain).
    wall_hist: Vec<History>,
    rings: usize,
    /// Whether grains may sleep ([`sleep`]), and each body's motion as sleepers see it.
    sleeping: bool,
    motion: Vec<BodyMotion>,
    /// Each grain's body plus one if it sleeps there, 0 if awake; where it lies in that
    /// body's frame; the body's effective gravity when it fell asleep; whether it is to
    /// wake at the substep's end.
    owner: Vec<u32>,
    local: Vec<DVec3>,
    slept_g: Vec<DVec3>,
    wake: Vec<bool>,
    /// Each awake grain's holder this substep ([`NONE`] if none), whether it is calm
    /// there, and for how many substeps it has been.
    holder: Vec<u32>,
    holder_calm: Vec<bool>,
    /// The bodies whose walls touched each grain this substep, a bit each (body 63 stands
    /// for every body past it).
    touched: Vec<u64>,
    calm: Vec<u32>,
    /// Substeps taken.
    pub steps: u64,
    /// Grain-substeps spent asleep (over `steps` × grains, the fraction asleep).
    pub slept: u64,
    /// Neighbour lists built.
    pub rebuilds: u64,
}

impl Bed {
    /// An empty bed of `material`.
    pub fn new(material: Material) -> Self {
        Self {
            material,
            grain: material.law(material.restitution, material.friction, material.rolling),
            wall: material.law(material.wall_restitution, material.wall_friction, material.wall_rolling),
            x: Vec::new(),
            v: Vec::new(),
            w: Vec::new(),
            r: Vec::new(),
            m: Vec::new(),
            f: Vec::new(),
            tq: Vec::new(),
            pairs: Vec::new(),
            hist: Vec::new(),
            spare_pairs: Vec::new(),
            spare_hist: Vec::new(),
            home: Vec::new(),
            start: Vec::new(),
            fill: Vec::new(),
            order: Vec::new(),
            anchor: Vec::new(),
            skin: 0.5 * material.radius,
            bodies: Vec::new(),
            active: Vec::new(),
            wall_hist: Vec::new(),
            rings: 0,
            sleeping: false,
            motion: Vec::new(),
            owner: Vec::new(),
            local: Vec::new(),
            slept_g: Vec::new(),
            wake: Vec::new(),
            holder: Vec::new(),
            holder_calm: Vec::new(),
            touched: Vec::new(),
            calm: Vec::new(),
            steps: 0,
            slept: 0,
            rebuilds: 0,
        }
    }

    /// The material.
    pub fn material(&self) -> &Material {
        &self.material
    }

    /// Adds a grain of `radius` at `at` moving at `velocity`; its index.
    pub fn add(&mut self, at: DVec3, velocity: DVec3, radius: f64) -> usize {
        self.x.push(at);
        self.v.push(velocity);
        self.w.push(DVec3::ZERO);
        self.r.push(radius);
        self.m.push(self.material.mass(radius));
        self.f.push(DVec3::ZERO);
        self.tq.push(DVec3::ZERO);
        self.wall_hist.extend(std::iter::repeat_n(History::default(), self.rings));
        self.owner.push(0);
        self.local.push(DVec3::ZERO);
        self.slept_g.push(DVec3::ZERO);
        self.wake.push(false);
        self.holder.push(NONE);
        self.holder_calm.push(false);
        self.touched.push(0);
        self.calm.push(0);
        // A grain the list has not seen forces a rebuild at the next step.
        self.anchor.push(DVec3::splat(f64::INFINITY));
        self.x.len() - 1
    }

    /// A radius drawn from the material's spread, from `u` uniform in \[0, 1).
    pub fn radius_at(&self, u: f64) -> f64 {
        self.material.radius * (1.0 + self.material.spread * (2.0 * u - 1.0))
    }

    /// Adds a kinematic body of `rings` at `pose`; its index.
    pub fn add_body(&mut self, rings: Vec<Ring>, pose: DAffine3) -> usize {
        let (old, added) = (self.rings, rings.len());
        self.rings += added;
        let mut hist = Vec::with_capacity(self.x.len() * self.rings);
        for g in 0..self.x.len() {
            hist.extend_from_slice(&self.wall_hist[g * old..(g + 1) * old]);
            hist.extend(std::iter::repeat_n(History::default(), added));
        }
        self.wall_hist = hist;
        self.motion.push(BodyMotion::new(&pose.matrix3));
        self.bodies.push(Body::new(rings, pose));
        self.active.push(true);
        self.bodies.len() - 1
    }

    /// Takes a body out (its walls touch nothing from now on), or puts it back.
    pub fn set_active(&mut self, body: usize, on: bool) {
        self.active[body] = on;
    }

    /// Moves a body to `pose` over the next [`Bed::advance`] (straight, at a constant rate).
    pub fn move_body(&mut self, body: usize, pose: DAffine3) {
        let b = &mut self.bodies[body];
        b.from = b.now;
        b.to = pose;
    }

    /// A body's pose.
    pub fn body_pose(&self, body: usize) -> &DAffine3 {
        self.bodies[body].pose()
    }

    /// The grains' count.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether the bed has no grains.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// The grains' positions \[m\].
    pub fn positions(&self) -> &[DVec3] {
        &self.x
    }

    /// The grains' velocities \[m/s\].
    pub fn velocities(&self) -> &[DVec3] {
        &self.v
    }

    /// The grains' radii \[m\].
    pub fn radii(&self) -> &[f64] {
        &self.r
    }

    /// The grains' masses \[kg\].
    pub fn masses(&self) -> &[f64] {
        &self.m
    }

    /// Advances `duration` \[s\] in whole substeps of [`SUBSTEP`], each moved body going to
    /// its target at a constant rate.
    pub fn advance(&mut self, duration: f64) {
        if duration.is_nan() || duration <= 0.0 {
            return;
        }
        self.track_gravity(duration);
        let n = (duration / SUBSTEP).round().max(1.0) as usize;
        for k in 0..n {
            let s = (k + 1) as f64 / n as f64;
            for b in &mut self.bodies {
                b.next = if b.from == b.to { b.to } else { between(&b.from, &b.to, s) };
            }
            self.substep();
            for b in &mut self.bodies {
                b.now = b.next;
            }
        }
        for b in &mut self.bodies {
            b.from = b.to;
            b.now = b.to;
        }
    }

    fn substep(&mut self) {
        let dt = SUBSTEP;
        let half = self.skin / 2.0;
        let moved = |(x, a): (&DVec3, &DVec3)| x.z >= RETIRED_BELOW && x.distance_squared(*a) > half * half;
        if self.x.iter().zip(&self.anchor).any(moved) {
            self.rebuild();
        }
        self.sleepers_follow(dt);
        let g = DVec3::new(0.0, 0.0, -super::G);
        for i in 0..self.x.len() {
            self.f[i] = g * self.m[i];
            self.tq[i] = DVec3::ZERO;
        }
        self.grain_contacts(dt);
        self.wall_contacts(dt);
        for i in 0..self.x.len() {
            if self.owner[i] != 0 {
                self.slept += 1;
                continue;
            }
            if self.x[i].z < RETIRED_BELOW {
                (self.v[i], self.w[i]) = (DVec3::ZERO, DVec3::ZERO);
                continue;
            }
            self.v[i] += self.f[i] / self.m[i] * dt;
            self.x[i] += self.v[i] * dt;
            let inertia = 0.4 * self.m[i] * self.r[i] * self.r[i];
            self.w[i] += self.tq[i] / inertia * dt;
        }
        self.settle();
        self.steps += 1;
    }

    #[inline(never)]
    fn grain_contacts(&mut self, dt: f64) {
        for (k, &(i, j)) in self.pairs.iter().enumerate() {
            let (i, j) = (i as usize, j as usize);
            let (oi, oj) = (self.owner[i], self.owner[j]);
            if oi != 0 && oi == oj {
                continue; // asleep on the same body: the contact is as it was
            }
            let d = self.x[i] - self.x[j];
            let reach = self.r[i] + self.r[j];
            let dist2 = d.length_squared();
            if dist2 >= reach * reach || dist2 == 0.0 {
                self.hist[k] = History::default();
                continue;
            }
            let dist = dist2.sqrt();
            let n = d / dist;
            let v_rel = (self.v[i] + self.w[i].cross(-self.r[i] * n)) - (self.v[j] + self.w[j].cross(self.r[j] * n));
            let t = Touch {
                n,
                depth: reach - dist,
                v_rel,
                w_rel: self.w[i] - self.w[j],
                mass: self.m[i] * self.m[j] / (self.m[i] + self.m[j]),
                radius: self.r[i] * self.r[j] / reach,
            };
            let p = push(&self.grain, &t, &mut self.hist[k], dt);
            if oi == 0 {
                self.f[i] += p.force;
                self.tq[i] += (-self.r[i] * n).cross(p.friction) + p.roll_torque;
            }
            if oj == 0 {
                self.f[j] -= p.force;
                self.tq[j] += (self.r[j] * n).cross(-p.friction) - p.roll_torque;
            }
            if (oi | oj) != 0 && v_rel.length_squared() > WAKE_SPEED * WAKE_SPEED {
                self.wake[i] |= oi != 0;
                self.wake[j] |= oj != 0;
            }
        }
    }

    #[inline(never)]
    fn wall_contacts(&mut self, dt: f64) {
        let mut first = 0;
        if self.sleeping {
            self.holder.fill(NONE);
            self.touched.fill(0);
        }
        for b in 0..self.bodies.len() {
            let count = self.bodies[b].rings.len();
            if !self.active[b] {
                for g in 0..self.x.len() {
                    self.wall_hist[g * self.rings + first..g * self.rings + first + count].fill(History::default());
                }
                first += count;
                continue;
            }
            let inv = self.bodies[b].now.inverse();
            let spin = self.motion[b].spin;
            for i in 0..self.x.len() {
                if self.x[i].z < RETIRED_BELOW || self.owner[i] == b as u32 + 1 {
                    continue; // retired, or asleep on this body: its contacts are as they were
                }
                let local = inv.transform_point3(self.x[i]);
                let asleep = self.owner[i] != 0;
                if self.sleeping && !asleep {
                    self.note_holder(i, b, local, dt);
                }
                let body = &self.bodies[b];
                for (s, ring) in body.rings.iter().enumerate() {
                    let h = &mut self.wall_hist[i * self.rings + first + s];
                    let Some(hit) = ring.touch(local, self.r[i]) else {
                        *h = History::default();
                        continue;
                    };
                    if asleep {
                        self.wake[i] = true; // another body's wall: awake from the next substep
                        continue;
                    }
                    if self.sleeping {
                        self.touched[i] |= 1u64 << b.min(63);
                    }
                    let n = body.now.transform_vector3(hit.normal);
                    let wall_v = (body.next.transform_point3(hit.point) - body.now.transform_point3(hit.point)) / dt;
                    let lever = -self.r[i] * n;
                    let t = Touch {
                        n,
                        depth: hit.depth,
                        v_rel: self.v[i] + self.w[i].cross(lever) - wall_v,
                        w_rel: self.w[i] - spin,
                        mass: self.m[i],
                        radius: self.r[i],
                    };
                    let p = push(&self.wall, &t, h, dt);
                    self.f[i] += p.force;
                    self.tq[i] += lever.cross(p.friction) + p.roll_torque;
                }
            }
            first += count;
        }
    }

    /// Rebuilds the neighbour list: every pair within the skin, sorted, each keeping the
    /// history it had in the old list. The grains are binned by a hash of their cell (cells
    /// a grain's reach wide) into [`Bed::buckets`] by a counting sort; each grain looks in
    /// its 27 cells' buckets (a hash collision only adds candidates the distance rejects).
    #[inline(never)]
    fn rebuild(&mut self) {
        let r_max = self.r.iter().copied().fold(0.0, f64::max);
        let cell = 2.0 * r_max + self.skin;
        let n = self.x.len();
        let buckets = (2 * n).next_power_of_two().max(64);
        let cell_of = |p: DVec3| [p.x, p.y, p.z].map(|c| (c / cell).floor().clamp(-1e9, 1e9) as i64);
        let bucket = |c: [i64; 3]| {
            let h = (c[0].wrapping_mul(73_856_093)) ^ (c[1].wrapping_mul(19_349_663)) ^ (c[2].wrapping_mul(83_492_791));
            (h as u64 as usize) & (buckets - 1)
        };
        self.start.clear();
        self.start.resize(buckets + 1, 0);
        self.home.clear();
        self.home.extend(self.x.iter().map(|p| bucket(cell_of(*p)) as u32));
        for &b in &self.home {
            self.start[b as usize + 1] += 1;
        }
        for b in 0..buckets {
            self.start[b + 1] += self.start[b];
        }
        self.order.clear();
        self.order.resize(n, 0);
        self.fill.clear();
        self.fill.extend_from_slice(&self.start[..buckets]);
        for (i, &b) in self.home.iter().enumerate() {
            self.order[self.fill[b as usize] as usize] = i as u32;
            self.fill[b as usize] += 1;
        }
        self.spare_pairs.clear();
        for i in 0..n {
            if self.x[i].z < RETIRED_BELOW {
                continue;
            }
            let c = cell_of(self.x[i]);
            let first = self.spare_pairs.len();
            let mut seen = [usize::MAX; 27];
            for (d, slot) in (0..27i64).zip(0..) {
                let b = bucket([c[0] + d / 9 - 1, c[1] + (d / 3) % 3 - 1, c[2] + d % 3 - 1]);
                // Two of the 27 cells can share a bucket: visit each bucket once.
                if seen[..slot].contains(&b) {
                    continue;
                }
                seen[slot] = b;
                for &j in &self.order[self.start[b] as usize..self.start[b + 1] as usize] {
                    let j = j as usize;
                    let reach = self.r[i] + self.r[j] + self.skin;
                    let near = self.x[i].distance_squared(self.x[j]) < reach * reach;
                    if j > i && near && self.x[j].z >= RETIRED_BELOW {
                        self.spare_pairs.push((i as u32, j as u32));
                    }
                }
            }
            self.spare_pairs[first..].sort_unstable();
        }
        // The histories of pairs in both lists carry over (both are sorted).
        self.spare_hist.clear();
        let mut old = 0;
        for pair in &self.spare_pairs {
            while old < self.pairs.len() && self.pairs[old] < *pair {
                old += 1;
            }
            let kept = old < self.pairs.len() && self.pairs[old] == *pair;
            self.spare_hist.push(if kept { self.hist[old] } else { History::default() });
        }
        std::mem::swap(&mut self.pairs, &mut self.spare_pairs);
        std::mem::swap(&mut self.hist, &mut self.spare_hist);
        self.anchor.copy_from_slice(&self.x);
        self.rebuilds += 1;
    }

    /// The grains' kinetic energy \[J\] (translation and rotation).
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.x.len())
            .map(|i| {
                let inertia = 0.4 * self.m[i] * self.r[i] * self.r[i];
                0.5 * self.m[i] * self.v[i].length_squared() + 0.5 * inertia * self.w[i].length_squared()
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two grains that collide head-on part at the restitution's speed, momentum kept. The
    /// pair's contact lasts 19 substeps, and their discretisation takes about a tenth off
    /// the restitution (0.141 for 0.159 at 0.5 m/s each).
    #[test]
    fn a_head_on_collision_keeps_momentum_and_loses_the_restitution() {
        let mut bed = Bed::new(MAIZE);
        let r = MAIZE.radius;
        bed.add(DVec3::new(-r - 0.001, 0.0, 1.0), DVec3::X * 0.5, r);
        bed.add(DVec3::new(r + 0.001, 0.0, 1.0), -DVec3::X * 0.5, r);
        // Gravity acts on both alike and along z; the collision is along x.
        bed.advance(0.02);
        let (a, b) = (bed.velocities()[0].x, bed.velocities()[1].x);
        assert!((a + b).abs() < 1e-12, "{a} {b}");
        assert!((b / (0.5 * MAIZE.restitution) - 1.0).abs() < 0.15, "{b}");
    }

    /// A grain resting on a plate sinks by `m g / k` and stays put; its neighbour list and
    /// histories survive rebuilds.
    #[test]
    fn a_grain_rests_on_a_plate_at_its_weight_over_the_stiffness() {
        let mut bed = Bed::new(MAIZE);
        bed.add_body(vec![Ring { inner: 0.0, outer: 0.1, bottom: -0.01, top: 0.0 }], DAffine3::IDENTITY);
        let r = MAIZE.radius;
        bed.add(DVec3::new(0.0, 0.0, r + 0.002), DVec3::ZERO, r);
        bed.advance(0.5);
        let sink = r - bed.positions()[0].z;
        let expect = bed.masses()[0] * super::super::G / MAIZE.stiffness;
        assert!((sink / expect - 1.0).abs() < 0.01, "{sink} vs {expect}");
        assert!(bed.velocities()[0].length() < 1e-6);
    }

    /// The same bed stepped twice from the same start ends bit for bit the same.
    #[test]
    fn stepping_is_deterministic() {
        let run = || {
            let mut bed = Bed::new(MAIZE);
            bed.add_body(walls::cup(0.03, 0.05, 0.004).to_vec(), DAffine3::IDENTITY);
            let mut rng = reblend_maths::rng::Rng::new(9);
            for layer in 0..3 {
                for (i, j) in (-2..=2).flat_map(|i| (-2..=2).map(move |j| (i, j))) {
                    let jitter = DVec3::new(rng.range(-5e-4, 5e-4), rng.range(-5e-4, 5e-4), 0.0);
                    let at = DVec3::new(i as f64, j as f64, 0.0) * 0.0085 + DVec3::Z * (0.005 + 0.0085 * layer as f64);
                    let r = bed.radius_at(rng.uniform());
                    bed.add(at + jitter, DVec3::ZERO, r);
                }
            }
            bed.advance(0.2);
            bed.positions().to_vec()
        };
        let (a, b) = (run(), run());
        assert_eq!(a, b);
        assert!(a.iter().all(|p| p.z > 0.0 && p.z < 0.06), "grains left the cup");
    }
}
