//! The pouring world on a physics engine (`lwr-sim --world pour-physics`): the corn is
//! [`INITIAL_MASS`] of maize kernels, grains of a discrete-element material ([`super::dem`]),
//! not a formula.
//!
//! - **Cup A** is a kinematic body of a base and a wall ([`cup`]) with the
//!   surrogate's dimensions, where [`super::cup_a`] puts it: its axis the flange's x axis,
//!   its base [`super::CUP_A_OFFSET`] out along the flange's z. Its pose is the forward
//!   kinematics of the joints the world is stepped with, at every physics step.
//! - **Cup B** (the surrogate's bowl: [`super::CUP_B_RADIUS`], [`super::CUP_B_HEIGHT`])
//!   stands on a carriage that moves it along its line as the [`Scene`] says: a kinematic
//!   body, so it pushes the kernels in it and is not pushed by them.
//! - **The table** is a fixed plate at z = 0 (the robot base's height).
//! - **The balance** under cup B reads the kernels that *rest* in it (inside the bowl,
//!   moving less than [`RESTING`] relative to it: a grain in flight or bouncing weighs
//!   nothing yet), through the surrogate's lag, noise and 1 g resolution.
//! - **Spilled** is every kernel that is in neither cup and lies below cup B's rim (on the
//!   table, or on the floor past it); kernels above, in neither cup, are in flight.
//!
//! **The fill.** Cup A's kernels are dropped into an upright cup once per world (seeded)
//! and settled; each pour starts from that settled fill turned about cup A's axis by a
//! seeded angle (pour `k`: `seed + k`), a symmetry of the cup, so every pour's grains lie
//! differently and the same seed and number give the same pour, bit for bit.

use glam::{DAffine3, DMat3, DVec3};

use super::dem::sleep::Hold;
use super::dem::walls::{Ring, cup};
use super::dem::{Bed, MAIZE};
use super::{
    CUP_A_HEIGHT, CUP_A_OFFSET, CUP_A_RADIUS, CUP_B_HEIGHT, CUP_B_RADIUS, INITIAL_MASS, Masses, Scene, cup_b_position,
};
use reblend_lwr::kinematics::{JOINTS, forward};
use reblend_maths::rng::Rng;

/// A kernel in cup B moving slower than this relative to it rests there \[m/s\].
pub const RESTING: f64 = 0.05;
/// Kernels sleep in a cup only while it stands within this of upright \[°\]: well short of
/// the angle where a settled fill's flat surface starts to flow (maize's repose, 23–30°).
pub const SLEEP_TILT_DEG: f64 = 15.0;
/// The cups' wall thickness \[m\].
const WALL: f64 = 0.004;
/// The world's step \[s\]: the cups move to their next poses once a step (the grains'
/// own substeps are [`super::dem::SUBSTEP`]).
pub const STEP: f64 = 0.001;

/// The kernels that make [`INITIAL_MASS`] on average.
pub fn kernel_count() -> usize {
    (INITIAL_MASS / MAIZE.mean_mass()).round() as usize
}

/// Cup A's frame at flange pose `flange`: its base centre at the origin, its axis z
/// (the flange's x), its x the flange's y.
pub fn cup_a_frame(flange: &DAffine3) -> DAffine3 {
    let m = flange.matrix3;
    DAffine3 {
        matrix3: DMat3::from_cols(m.y_axis, m.z_axis, m.x_axis),
        translation: flange.translation + CUP_A_OFFSET * m.z_axis,
    }
}

/// Cup B's frame at table position `x`: upright, the top of its base (its floor) one wall
/// above the table, so that the base stands on the table instead of sharing its face.
fn cup_b_frame(x: f64) -> DAffine3 {
    DAffine3::from_translation(cup_b_position(x) + DVec3::Z * WALL)
}

/// Cup B's inner height above its floor: its rim stays at [`CUP_B_HEIGHT`] above the table.
const CUP_B_INNER: f64 = CUP_B_HEIGHT - WALL;

/// Whether `p` (in a cup's frame) is inside a cup of `radius` and `height`.
fn inside(p: DVec3, radius: f64, height: f64) -> bool {
    p.z >= -0.001 && p.z <= height && p.truncate().length() <= radius
}

/// A settled fill: each kernel's centre in cup A's frame and its radius.
pub type Fill = std::sync::Arc<Vec<(DVec3, f64)>>;

/// Cup A's settled fill of `count` kernels for `seed`: the kernels (seeded radii) dropped
/// from a loose lattice into the upright cup (its wall raised to hold the column) and
/// settled for 1 s.
pub fn settle_fill(seed: u64, count: usize) -> Fill {
    let mut bed = Bed::new(MAIZE);
    let [base, wall] = cup(CUP_A_RADIUS, 0.6, WALL);
    bed.add_body(vec![base, wall], DAffine3::IDENTITY);
    let mut rng = Rng::new(seed);
    let r_max = MAIZE.radius * (1.0 + MAIZE.spread);
    let pitch = 2.0 * r_max + 0.0005;
    let reach = CUP_A_RADIUS - r_max;
    let n = (reach / pitch).floor() as i64;
    let layer: Vec<(f64, f64)> = (-n..=n)
        .flat_map(|i| (-n..=n).map(move |j| (i as f64 * pitch, j as f64 * pitch)))
        .filter(|(x, y)| x.hypot(*y) <= reach)
        .collect();
    for k in 0..count {
        let (x, y) = layer[k % layer.len()];
        let z = pitch * ((k / layer.len()) as f64 + 0.5);
        let jitter = DVec3::new(rng.range(-2e-4, 2e-4), rng.range(-2e-4, 2e-4), 0.0);
        let r = bed.radius_at(rng.uniform());
        bed.add(DVec3::new(x, y, z) + jitter, DVec3::ZERO, r);
    }
    bed.advance(1.0);
    std::sync::Arc::new(bed.positions().iter().copied().zip(bed.radii().iter().copied()).collect())
}

/// The pouring world on grains; its interface is the surrogate's ([`super::World`]).
pub struct World {
    scene: Scene,
    t: f64,
    bed: Bed,
    cup_a: usize,
    cup_b: usize,
    fill: Fill,
    joints: [f64; JOINTS],
    unstepped: f64,
    balance: f64,
    rng: Rng,
    running: bool,
    seed: u64,
    pours: u64,
    sleeping: bool,
}

impl World {
    /// A world with cup A full (at the arm's `joints`), cup B empty at the scene's start,
    /// running; `seed` drives the fill and the balance's noise as the surrogate's does.
    pub fn new(scene: Scene, seed: u64, joints: &[f64; JOINTS]) -> Self {
        Self::with_fill(scene, seed, joints, settle_fill(seed, kernel_count()))
    }

    /// As [`World::new`], with the settled fill given (see [`settle_fill`]).
    pub fn with_fill(scene: Scene, seed: u64, joints: &[f64; JOINTS], fill: Fill) -> Self {
        let mut w = Self {
            scene,
            t: 0.0,
            bed: Bed::new(MAIZE),
            cup_a: 0,
            cup_b: 0,
            fill,
            joints: *joints,
            unstepped: 0.0,
            balance: 0.0,
            rng: Rng::new(seed),
            running: true,
            seed,
            pours: 0,
            sleeping: false,
        };
        w.build(0.0);
        w
    }

    /// Whether kernels at rest in a cup or on the table sleep ([`super::dem::sleep`]; off by
    /// default, so the committed physics demonstrations regenerate bit for bit), from now
    /// and in every pour after.
    pub fn set_sleeping(&mut self, on: bool) {
        self.sleeping = on;
        self.bed.set_sleeping(on);
    }

    /// A fresh bed: the table, cup B at the scene's start, cup A at the arm's joints with
    /// the fill turned by `turn` about its axis.
    fn build(&mut self, turn: f64) {
        let mut bed = Bed::new(MAIZE);
        let table = bed.add_body(vec![Ring { inner: 0.0, outer: 1.5, bottom: -0.02, top: 0.0 }], DAffine3::IDENTITY);
        let a = cup_a_frame(&forward(&self.joints));
        let cup_a = bed.add_body(cup(CUP_A_RADIUS, CUP_A_HEIGHT, WALL).to_vec(), a);
        let b = cup_b_frame(self.scene.x_at(0.0));
        let cup_b = bed.add_body(cup(CUP_B_RADIUS, CUP_B_INNER, WALL).to_vec(), b);
        // Kernels may sleep inside either cup, and on the table in a layer two kernels deep,
        // while the cup or table is within SLEEP_TILT of upright.
        let hold = |radius, top| Hold { radius, bottom: 0.0, top, max_tilt: SLEEP_TILT_DEG.to_radians() };
        bed.set_hold(table, hold(1.5, 4.0 * MAIZE.radius));
        bed.set_hold(cup_a, hold(CUP_A_RADIUS, CUP_A_HEIGHT));
        bed.set_hold(cup_b, hold(CUP_B_RADIUS, CUP_B_INNER));
        bed.set_sleeping(self.sleeping);
        let spin = DAffine3::from_rotation_z(turn);
        for (p, r) in self.fill.iter() {
            bed.add(a.transform_point3(spin.transform_point3(*p)), DVec3::ZERO, *r);
        }
        (self.bed, self.cup_a, self.cup_b) = (bed, cup_a, cup_b);
    }

    /// Sets up `scene` and pauses (see [`super::World::set_scene`]).
    pub fn set_scene(&mut self, scene: Scene) {
        self.scene = scene;
        self.t = 0.0;
        self.balance = 0.0;
        self.unstepped = 0.0;
        self.running = false;
        let turn = 2.0 * std::f64::consts::PI * Rng::new(self.seed.wrapping_add(self.pours)).uniform();
        self.build(turn);
    }

    /// Refills cup A, empties cup B and starts the clock as pour `pours + 1`.
    pub fn go(&mut self) {
        self.go_numbered(self.pours + 1);
    }

    /// Starts pour `k`: the fill turned by the angle of `seed + k`, the balance's noise
    /// from `seed + k`.
    pub fn go_numbered(&mut self, k: u64) {
        self.pours = k;
        self.set_scene(self.scene);
        self.rng = Rng::new(self.seed.wrapping_add(k));
        self.running = true;
    }

    /// The number of the last pour begun.
    pub fn pours(&self) -> u64 {
        self.pours
    }

    /// Whether the scene's clock runs.
    pub fn running(&self) -> bool {
        self.running
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Time since the pour began \[s\].
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Cup B's table position now.
    pub fn cup_b_x(&self) -> f64 {
        self.scene.x_at(self.t)
    }

    /// The environment state now, `(m, x)`.
    pub fn q(&self) -> [f64; 2] {
        self.scene.q_at(self.t)
    }

    /// The balance's lagged mass \[kg\], before noise and rounding.
    pub fn balance_true(&self) -> f64 {
        self.balance
    }

    /// The balance's lagged mass rounded to its resolution, without drawing noise.
    pub fn balance_rounded(&self) -> f64 {
        super::balance_rounded(self.balance)
    }

    /// One reading of the balance \[kg\]: lagged, noisy, rounded to its resolution.
    pub fn read_balance(&mut self) -> f64 {
        super::balance_reading(self.balance, &mut self.rng)
    }

    /// The kernels now: in cup A, in cup B, spilled, and in flight (the last not in
    /// [`Masses`]), with what rests in cup B.
    pub fn census(&self) -> Census {
        // The cups where the bed has them (cup A moves only while a pour runs).
        let a = self.bed.body_pose(self.cup_a).inverse();
        let b_at = *self.bed.body_pose(self.cup_b);
        let b = b_at.inverse();
        let b_vel = b_at.translation - cup_b_frame(self.scene.x_at(self.t - STEP)).translation;
        let b_vel = b_vel / STEP;
        let mut c = Census::default();
        let grains = self.bed.positions().iter().zip(self.bed.velocities()).zip(self.bed.masses());
        for ((p, vel), m) in grains {
            let in_b = b.transform_point3(*p);
            let (count, mass) = if inside(a.transform_point3(*p), CUP_A_RADIUS, CUP_A_HEIGHT) {
                (&mut c.left, &mut c.left_kg)
            } else if inside(in_b, CUP_B_RADIUS, CUP_B_INNER) {
                if (*vel - b_vel).length() < RESTING {
                    c.resting_kg += m;
                }
                (&mut c.caught, &mut c.caught_kg)
            } else if p.z < b_at.translation.z + CUP_B_INNER {
                (&mut c.spilled, &mut c.spilled_kg)
            } else {
                (&mut c.flying, &mut c.flying_kg)
            };
            *count += 1;
            *mass += m;
        }
        c
    }

    /// Where the corn is \[kg\] (a kernel in flight is in none of the three).
    pub fn masses(&self) -> Masses {
        let c = self.census();
        Masses { left: c.left_kg, caught: c.caught_kg, spilled: c.spilled_kg }
    }

    /// Notes the arm's joints while no pour runs (the next pour's fill goes where cup A is).
    pub fn see(&mut self, q: &[f64; JOINTS]) {
        if !self.running {
            self.joints = *q;
        }
    }

    /// Advances the world by `dt` \[s\] with the robot at joints `q`: whole physics steps
    /// of [`STEP`], cup A moving to the flange's pose (at a constant rate over the steps a
    /// long `dt` spans) and cup B to the scene's position.
    pub fn step(&mut self, dt: f64, q: &[f64; JOINTS]) {
        self.joints = *q;
        if !self.running || dt.is_nan() || dt <= 0.0 {
            return;
        }
        self.unstepped += dt;
        let (from, to) = (*self.bed.body_pose(self.cup_a), cup_a_frame(&forward(q)));
        let n = (self.unstepped / STEP + 0.001).floor().max(0.0) as usize;
        for k in 1..=n {
            self.unstepped -= STEP;
            self.t += STEP;
            let a = if k == n { to } else { super::dem::walls::between(&from, &to, k as f64 / n as f64) };
            self.bed.move_body(self.cup_a, a);
            self.bed.move_body(self.cup_b, cup_b_frame(self.scene.x_at(self.t)));
            self.bed.advance(STEP);
            let resting = self.census().resting_kg;
            self.balance = super::balance_lag(self.balance, resting, STEP);
        }
    }

    /// Steps the world along the joint trajectory `traj` at [`STEP`] (interpolated, held at
    /// its end) and on for `settle` \[s\]; the steps taken.
    pub fn follow(&mut self, traj: &reblend_maths::trajectory::Trajectory, settle: f64) -> usize {
        let t0 = traj.times()[0];
        let mut q = [0.0; JOINTS];
        let steps = ((traj.duration() + settle) / STEP).round() as usize;
        for k in 0..=steps {
            traj.at(t0 + (k as f64 * STEP).min(traj.duration()), &mut q);
            self.step(STEP, &q);
        }
        steps + 1
    }

    /// The grains (for tests and views).
    pub fn bed(&self) -> &Bed {
        &self.bed
    }
}

/// Kernels by where they are (see [`World::census`]): counts and masses \[kg\].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Census {
    /// In cup A.
    pub left: usize,
    /// In cup B.
    pub caught: usize,
    /// Below cup B's rim, in neither cup.
    pub spilled: usize,
    /// Above it, in neither cup.
    pub flying: usize,
    /// Their masses.
    pub left_kg: f64,
    /// In cup B.
    pub caught_kg: f64,
    /// Spilled.
    pub spilled_kg: f64,
    /// In flight.
    pub flying_kg: f64,
    /// In cup B and at rest there.
    pub resting_kg: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::pour::{demonstration, start_pose};

    #[test]
    fn the_fill_settles_inside_cup_a_and_an_upright_cup_keeps_it() {
        let fill = settle_fill(1, kernel_count());
        assert_eq!(fill.len(), kernel_count());
        let above = fill.iter().filter(|(p, _)| !inside(*p, CUP_A_RADIUS, CUP_A_HEIGHT)).count();
        assert_eq!(above, 0, "kernels outside cup A after settling");
        let home = start_pose().unwrap();
        let mut w = World::with_fill(Scene::still(0.2, 1.1), 1, &home, fill);
        w.go();
        for _ in 0..300 {
            w.step(1e-3, &home);
        }
        let c = w.census();
        assert_eq!((c.left, c.caught, c.spilled, c.flying), (kernel_count(), 0, 0, 0), "{c:?}");
        assert!((c.left_kg / INITIAL_MASS - 1.0).abs() < 0.01, "{c:?}");
    }

    #[test]
    fn a_pour_is_the_same_bit_for_bit_for_the_same_seed_and_number_and_conserves_the_kernels() {
        let fill = settle_fill(3, 300);
        // The deepest pour (0.38 kg of 0.45): the tilt that leaves 0.07 kg in cup A empties
        // most of these 300 kernels (84 g).
        let (traj, _) = demonstration(&[0.38, 1.1]).unwrap();
        let run = |k: u64| {
            let mut w = World::with_fill(Scene::still(0.2, 1.1), 5, &start_pose().unwrap(), fill.clone());
            w.go_numbered(k);
            w.follow(&traj, 1.0);
            (w.census(), w.bed().positions().to_vec())
        };
        let (c1, s1) = run(2);
        let (c2, s2) = run(2);
        assert_eq!(s1, s2);
        assert_eq!(c1, c2);
        assert_eq!(c1.left + c1.caught + c1.spilled + c1.flying, 300, "{c1:?}");
        assert!(c1.caught > 0 && c1.left < 300, "the expert's pour caught nothing: {c1:?}");
        let (_, s3) = run(3);
        assert_ne!(s1, s3, "another pour number, the same grains");
    }
}

/// A diagnostic, not a check: cup A's full fill tilted about its spout at 30°/s to 127°,
/// the kernels still inside printed beside what the surrogate's capacity holds.
#[cfg(test)]
mod probe {
    use super::*;
    #[test]
    #[ignore = "a diagnostic that prints; run with --ignored --nocapture"]
    fn tilt_probe() {
        let fill = settle_fill(3, kernel_count());
        let mass: f64 = fill.iter().map(|(_, r)| MAIZE.mass(*r)).sum();
        let n = fill.len();
        eprintln!("surrogate: {mass:.3} kg held up to tilt {:.1} deg", super::super::tilt_holding(mass).to_degrees());
        // Diagnostic only: the material's friction and rolling friction from MU, MUR, WMU.
        let env = |k: &str, d: f64| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok()).unwrap_or(d);
        let material = super::super::dem::Material {
            friction: env("MU", MAIZE.friction),
            rolling: env("MUR", MAIZE.rolling),
            wall_rolling: env("MUR", MAIZE.rolling),
            wall_friction: env("WMU", MAIZE.wall_friction),
            ..MAIZE
        };
        let mut bed = Bed::new(material);
        let base = DAffine3::from_translation(DVec3::new(0.0, 0.0, 0.5));
        let cup_a = bed.add_body(cup(CUP_A_RADIUS, CUP_A_HEIGHT, WALL).to_vec(), base);
        bed.add_body(vec![Ring { inner: 0.0, outer: 1.0, bottom: -0.02, top: 0.0 }], DAffine3::IDENTITY);
        for (p, r) in fill.iter() {
            bed.add(base.transform_point3(*p), DVec3::ZERO, *r);
        }
        // Tilted at RATE °/s to each angle, held there HOLD s, counted at the hold's end.
        let rate = env("RATE", 30.0).to_radians();
        let hold = env("HOLD", 1.0);
        let spout = DVec3::new(0.0, -CUP_A_RADIUS, CUP_A_HEIGHT + 0.5);
        let at = |th: f64| {
            DAffine3::from_translation(spout)
                * DAffine3::from_rotation_x(-th)
                * DAffine3::from_translation(-spout)
                * base
        };
        let mut out = String::new();
        let started = std::time::Instant::now();
        let mut th = 0.0;
        for stop in [30.0f64, 45.0, 60.0, 75.0, 90.0, 105.0, 120.0] {
            while th < stop.to_radians() {
                th = (th + rate * STEP).min(stop.to_radians());
                bed.move_body(cup_a, at(th));
                bed.advance(STEP);
            }
            bed.advance(hold);
            let inv = at(th).inverse();
            let inside = bed
                .positions()
                .iter()
                .filter(|p| inside(inv.transform_point3(**p), CUP_A_RADIUS, CUP_A_HEIGHT))
                .count();
            let held = (super::super::capacity(th) / MAIZE.mean_mass()).min(n as f64);
            out += &format!(" {stop:.0}°:{inside}/{held:.0}");
        }
        eprintln!("kernels inside after {hold} s at each tilt (physics/surrogate):{out}");
        let ms = bed.steps as f64 * super::super::dem::SUBSTEP * 1e3;
        eprintln!(
            "{:.2} ms a ms; {} rebuilds in {} substeps",
            started.elapsed().as_secs_f64() * 1e3 / ms,
            bed.rebuilds,
            bed.steps
        );
    }
}

/// A diagnostic, not a check: the expert's pours with the full fill, with and without
/// sleeping kernels, timed, with what each caught.
#[cfg(test)]
mod sleep_probe {
    use super::*;
    use crate::tasks::pour::{demonstration, start_pose};
    #[test]
    #[ignore = "a diagnostic that prints; run with --ignored --nocapture"]
    fn sleep_probe() {
        let n = std::env::var("KERNELS").ok().and_then(|v| v.parse().ok()).unwrap_or(kernel_count());
        let fill = settle_fill(1, n);
        // SLEEP=1 or 0 for one mode only, POURS=k pour numbers 1..=k at the first state.
        let modes: Vec<bool> = match std::env::var("SLEEP").as_deref() {
            Ok("1") => vec![true],
            Ok("0") => vec![false],
            _ => vec![true, false],
        };
        // POURS=k or POURS=a-b: the pour numbers.
        let range = std::env::var("POURS").unwrap_or_else(|_| "1".into());
        let (lo, hi) = match range.split_once('-') {
            Some((a, b)) => (a.parse().unwrap_or(1), b.parse().unwrap_or(1)),
            None => (1, range.parse().unwrap_or(1)),
        };
        let pours: u64 = hi - lo + 1;
        let first =
            match std::env::var("Q").ok().map(|v| v.split(',').filter_map(|x| x.parse().ok()).collect::<Vec<f64>>()) {
                Some(v) if v.len() == 2 => [v[0], v[1]],
                _ => [0.2, 1.1],
            };
        let states: Vec<[f64; 2]> = if pours > 1 { vec![first] } else { vec![first, [0.3, 1.0], [0.1, 1.2]] };
        for (q, k) in states.iter().flat_map(|q| (lo..=hi).map(move |k| (*q, k))) {
            let (traj, _) = demonstration(&q).unwrap();
            for &sleeping in &modes {
                let mut w = World::with_fill(Scene::still(q[0], q[1]), 1, &start_pose().unwrap(), fill.clone());
                w.set_sleeping(sleeping);
                w.go_numbered(k);
                let t = std::time::Instant::now();
                let steps = w.follow(&traj, 1.0);
                let c = w.census();
                let asleep = w.bed().slept as f64 / (w.bed().steps as f64 * n as f64);
                eprintln!(
                    "q {q:?} pour {k} sleeping {sleeping}: caught {:.4} spilled {:.4} left {:.4} balance {:.4}; {:.0} µs a step; {:.0} % asleep",
                    c.caught_kg,
                    c.spilled_kg,
                    c.left_kg,
                    w.balance_rounded(),
                    t.elapsed().as_secs_f64() / steps as f64 * 1e6,
                    asleep * 100.0
                );
            }
        }
    }
}
