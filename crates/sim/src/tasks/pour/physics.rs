//! The pouring world on a physics engine (`lwr-sim --world pour-physics`): the corn is
//! [`INITIAL_MASS`] of maize kernels ([`super::grains`]) in rapier3d, not a formula.
//!
//! - **Cup A** is a kinematic body of a base and staves ([`grains::cup`]) with the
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

use glam::{DAffine3, DMat3, DQuat, DVec3};
use rapier3d::prelude::{RigidBodyBuilder, RigidBodyHandle};

use super::grains::{self, Bed, KERNEL_MASS, STEP};
use super::{
    BALANCE_LAG, BALANCE_NOISE, BALANCE_RESOLUTION, CUP_A_HEIGHT, CUP_A_OFFSET, CUP_A_RADIUS, CUP_B_HEIGHT,
    CUP_B_RADIUS, INITIAL_MASS, Masses, Scene, cup_b_position,
};
use reblend_lwr::kinematics::{JOINTS, forward};
use reblend_maths::rng::Rng;

/// A kernel in cup B moving slower than this relative to it rests there \[m/s\].
pub const RESTING: f64 = 0.05;
/// The cups' wall thickness \[m\].
const WALL: f64 = 0.004;
/// Staves around each cup.
const STAVES: usize = 24;

/// The kernels that make [`INITIAL_MASS`].
pub fn kernel_count() -> usize {
    if let Some(n) = std::env::var("N").ok().and_then(|v| v.parse().ok()) {
        return n;
    }
    (INITIAL_MASS / KERNEL_MASS).round() as usize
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

/// Cup B's frame at table position `x`: its base centre, upright.
fn cup_b_frame(x: f64) -> DAffine3 {
    DAffine3::from_translation(cup_b_position(x))
}

/// Whether `p` (in a cup's frame) is inside a cup of `radius` and `height`.
fn inside(p: DVec3, radius: f64, height: f64) -> bool {
    p.z >= -0.001 && p.z <= height && p.truncate().length() <= radius
}

/// Cup A's settled fill (kernels' poses in cup A's frame) for `seed`: the kernels dropped
/// from a loose lattice into the upright cup (its wall raised to hold the column) and
/// settled for 1 s.
pub fn settle_fill(seed: u64) -> Vec<(DVec3, DQuat)> {
    let mut bed = Bed::new();
    let sleeve = grains::cup(CUP_A_RADIUS, 0.6, WALL, STAVES);
    bed.add_body(RigidBodyBuilder::fixed(), sleeve);
    let mut rng = Rng::new(seed);
    let pitch = 2.0 * grains::kernel_reach() + 0.0005;
    let reach = CUP_A_RADIUS - grains::kernel_reach();
    let n = (reach / pitch).floor() as i64;
    let layer: Vec<(f64, f64)> = (-n..=n)
        .flat_map(|i| (-n..=n).map(move |j| (i as f64 * pitch, j as f64 * pitch)))
        .filter(|(x, y)| x.hypot(*y) <= reach)
        .collect();
    let total = kernel_count();
    let mut k = 0usize;
    while bed.kernels.len() < total {
        let (x, y) = layer[k % layer.len()];
        let z = pitch * ((k / layer.len()) as f64 + 0.5);
        let o = DQuat::from_xyzw(rng.normal(), rng.normal(), rng.normal(), rng.normal()).normalize();
        bed.add_kernel(DVec3::new(x, y, z), o, DVec3::ZERO);
        k += 1;
    }
    for _ in 0..(1.0 / STEP) as usize {
        bed.step();
    }
    bed.kernels
        .iter()
        .filter_map(|h| bed.world.bodies.get(*h))
        .map(|b| {
            let q = b.rotation();
            (grains::d(b.translation()), DQuat::from_xyzw(q.x.into(), q.y.into(), q.z.into(), q.w.into()))
        })
        .collect()
}

/// The pouring world on rapier3d; its interface is the surrogate's ([`super::World`]).
pub struct World {
    scene: Scene,
    t: f64,
    bed: Bed,
    cup_a: RigidBodyHandle,
    cup_b: RigidBodyHandle,
    fill: std::sync::Arc<Vec<(DVec3, DQuat)>>,
    joints: [f64; JOINTS],
    unstepped: f64,
    balance: f64,
    rng: Rng,
    running: bool,
    seed: u64,
    pours: u64,
}

impl World {
    /// A world with cup A full (at the arm's `joints`), cup B empty at the scene's start,
    /// running; `seed` drives the fill and the balance's noise as the surrogate's does.
    pub fn new(scene: Scene, seed: u64, joints: &[f64; JOINTS]) -> Self {
        Self::with_fill(scene, seed, joints, std::sync::Arc::new(settle_fill(seed)))
    }

    /// As [`World::new`], with the settled fill given (see [`settle_fill`]).
    pub fn with_fill(
        scene: Scene,
        seed: u64,
        joints: &[f64; JOINTS],
        fill: std::sync::Arc<Vec<(DVec3, DQuat)>>,
    ) -> Self {
        let mut w = Self {
            scene,
            t: 0.0,
            bed: Bed::new(),
            cup_a: RigidBodyHandle::invalid(),
            cup_b: RigidBodyHandle::invalid(),
            fill,
            joints: *joints,
            unstepped: 0.0,
            balance: 0.0,
            rng: Rng::new(seed),
            running: true,
            seed,
            pours: 0,
        };
        w.build(0.0);
        w
    }

    /// A fresh bed: the table, cup B at the scene's start, cup A at the arm's joints with
    /// the fill turned by `turn` about its axis.
    fn build(&mut self, turn: f64) {
        let mut bed = Bed::new();
        let table = grains::wall(
            rapier3d::prelude::SharedShape::cuboid(1.5, 1.5, 0.01),
            rapier3d::prelude::Pose::from_translation(rapier3d::prelude::Vector::new(0.0, 0.0, -0.01)),
        );
        bed.add_body(RigidBodyBuilder::fixed(), vec![table]);
        let a = cup_a_frame(&forward(&self.joints));
        let (cup_a, _) = bed.add_body(
            RigidBodyBuilder::kinematic_position_based().pose(grains::pose(&a)),
            grains::cup(CUP_A_RADIUS, CUP_A_HEIGHT, WALL, STAVES),
        );
        let b = cup_b_frame(self.scene.x_at(0.0));
        let (cup_b, _) = bed.add_body(
            RigidBodyBuilder::kinematic_position_based().pose(grains::pose(&b)),
            grains::cup(CUP_B_RADIUS, CUP_B_HEIGHT, WALL, STAVES),
        );
        let spin = DQuat::from_rotation_z(turn);
        let world_q = DQuat::from_mat3(&a.matrix3.into());
        for (p, q) in self.fill.iter() {
            bed.add_kernel(a.transform_point3(spin * *p), world_q * spin * *q, DVec3::ZERO);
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
        (self.balance / BALANCE_RESOLUTION).round() * BALANCE_RESOLUTION
    }

    /// One reading of the balance \[kg\]: lagged, noisy, rounded to its resolution.
    pub fn read_balance(&mut self) -> f64 {
        let noisy = self.balance + BALANCE_NOISE * self.rng.normal();
        (noisy / BALANCE_RESOLUTION).round() * BALANCE_RESOLUTION
    }

    /// The kernels now: in cup A, in cup B, spilled, and in flight (the last not in
    /// [`Masses`]), with what rests in cup B.
    pub fn census(&self) -> Census {
        let a = cup_a_frame(&forward(&self.joints)).inverse();
        let b_at = cup_b_frame(self.cup_b_x());
        let b = b_at.inverse();
        let b_vel = DVec3::new(0.0, -self.scene.dx_at(self.t), 0.0);
        let mut c = Census::default();
        for (p, vel) in self.bed.kernel_states() {
            let in_b = b.transform_point3(p);
            if inside(a.transform_point3(p), CUP_A_RADIUS, CUP_A_HEIGHT) {
                c.left += 1;
            } else if inside(in_b, CUP_B_RADIUS, CUP_B_HEIGHT) {
                c.caught += 1;
                if (vel - b_vel).length() < RESTING {
                    c.resting += 1;
                }
            } else if p.z < b_at.translation.z + CUP_B_HEIGHT {
                c.spilled += 1;
            } else {
                c.flying += 1;
            }
        }
        c
    }

    /// Where the corn is \[kg\] (a kernel in flight is in none of the three).
    pub fn masses(&self) -> Masses {
        let c = self.census();
        let kg = |n: usize| n as f64 * KERNEL_MASS;
        Masses { left: kg(c.left), caught: kg(c.caught), spilled: kg(c.spilled) }
    }

    /// Notes the arm's joints while no pour runs (the next pour's fill goes where cup A is).
    pub fn see(&mut self, q: &[f64; JOINTS]) {
        if !self.running {
            self.joints = *q;
        }
    }

    /// Advances the world by `dt` \[s\] with the robot at joints `q`: whole physics steps
    /// of [`STEP`], cup A moving to the flange's pose and cup B to the scene's position.
    pub fn step(&mut self, dt: f64, q: &[f64; JOINTS]) {
        self.joints = *q;
        if !self.running {
            return;
        }
        self.unstepped += dt;
        let a = cup_a_frame(&forward(q));
        while self.unstepped >= STEP * 0.999 {
            self.unstepped -= STEP;
            self.t += STEP;
            self.bed.move_to(self.cup_a, &a);
            let b = cup_b_frame(self.scene.x_at(self.t));
            self.bed.move_to(self.cup_b, &b);
            self.bed.step();
            let resting = self.census().resting as f64 * KERNEL_MASS;
            self.balance += (resting - self.balance) * (1.0 - (-STEP / BALANCE_LAG).exp());
        }
    }
}

/// Kernels by where they are (see [`World::census`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Census {
    /// In cup A.
    pub left: usize,
    /// In cup B.
    pub caught: usize,
    /// In cup B and at rest there.
    pub resting: usize,
    /// Below cup B's rim, in neither cup.
    pub spilled: usize,
    /// Above it, in neither cup.
    pub flying: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::pour::{demonstration, start_pose};

    /// The lowest `n` kernels of a settled fill: a small world for tests.
    fn small_fill(n: usize) -> std::sync::Arc<Vec<(DVec3, DQuat)>> {
        let mut fill = settle_fill(3);
        fill.sort_by(|a, b| a.0.z.total_cmp(&b.0.z));
        fill.truncate(n);
        std::sync::Arc::new(fill)
    }

    /// Steps `w` along the demonstration `traj` at 1 kHz, then `settle` more seconds.
    fn pour_along(w: &mut World, traj: &reblend_maths::trajectory::Trajectory, settle: f64) {
        let mut q = [0.0; JOINTS];
        let steps = (traj.duration() / 1e-3).round() as usize + (settle / 1e-3) as usize;
        for k in 0..=steps {
            traj.at(traj.times()[0] + (k as f64 * 1e-3).min(traj.duration()), &mut q);
            w.step(1e-3, &q);
        }
    }

    #[test]
    fn the_fill_settles_inside_cup_a_and_an_upright_cup_keeps_it() {
        let fill = settle_fill(1);
        assert_eq!(fill.len(), kernel_count());
        let above = fill.iter().filter(|(p, _)| !inside(*p, CUP_A_RADIUS, CUP_A_HEIGHT)).count();
        assert_eq!(above, 0, "kernels outside cup A after settling");
        let home = start_pose().unwrap();
        let mut w = World::with_fill(Scene::still(0.2, 1.1), 1, &home, std::sync::Arc::new(fill));
        w.go();
        for _ in 0..500 {
            w.step(1e-3, &home);
        }
        let c = w.census();
        assert_eq!((c.left, c.caught, c.spilled, c.flying), (kernel_count(), 0, 0, 0), "{c:?}");
    }

    #[test]
    fn a_pour_is_the_same_bit_for_bit_for_the_same_seed_and_number_and_conserves_the_kernels() {
        let fill = small_fill(300);
        // The deepest pour (0.38 kg of 0.45): the tilt that leaves 0.07 kg in cup A empties
        // most of these 300 kernels (84 g).
        let (traj, _) = demonstration(&[0.38, 1.1]).unwrap();
        let run = |k: u64| {
            let mut w = World::with_fill(Scene::still(0.2, 1.1), 5, &start_pose().unwrap(), fill.clone());
            w.go_numbered(k);
            pour_along(&mut w, &traj, 1.0);
            let states: Vec<(DVec3, DVec3)> = w.bed.kernel_states().collect();
            (w.census(), states)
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
        let mut fill = settle_fill(3);
        fill.sort_by(|a, b| a.0.z.total_cmp(&b.0.z));
        let n = fill.len();
        let mass = n as f64 * KERNEL_MASS;
        eprintln!("surrogate: {mass:.3} kg held up to tilt {:.1} deg", super::super::tilt_holding(mass).to_degrees());
        let mut bed = Bed::new();
        let base = DAffine3::from_translation(DVec3::new(0.0, 0.0, 0.5));
        let (cup, _) = bed.add_body(
            RigidBodyBuilder::kinematic_position_based().pose(grains::pose(&base)),
            grains::cup(CUP_A_RADIUS, CUP_A_HEIGHT, WALL, STAVES),
        );
        for (p, q) in fill.iter() {
            bed.add_kernel(base.transform_point3(*p), *q, DVec3::ZERO);
        }
        let rate = std::env::var("RATE").ok().and_then(|v| v.parse::<f64>().ok()).unwrap_or(30.0).to_radians();
        let every = (7.5f64.to_radians() / rate / STEP).round() as usize;
        let mut out = String::new();
        for k in 0..(130f64.to_radians() / rate / STEP) as usize {
            let th = k as f64 * STEP * rate;
            // Tilt about the x axis through the rim's lowest point (the spout) on -y.
            let spout = DVec3::new(0.0, -CUP_A_RADIUS, CUP_A_HEIGHT + 0.5);
            let t = DAffine3::from_translation(spout)
                * DAffine3::from_rotation_x(-th)
                * DAffine3::from_translation(-spout)
                * base;
            bed.move_to(cup, &t);
            bed.step();
            if k % every == 0 {
                let inv = t.inverse();
                let inside = bed
                    .kernel_states()
                    .filter(|(p, _)| inside(inv.transform_point3(*p), CUP_A_RADIUS, CUP_A_HEIGHT))
                    .count();
                let held = (super::super::capacity(th) / KERNEL_MASS).min(n as f64);
                let actual =
                    bed.world.bodies.get(cup).map(|b| b.rotation().to_axis_angle().1.to_degrees()).unwrap_or(f32::NAN);
                out += &format!(" {:.0}°(body {:.0}°):{}/{:.0}", th.to_degrees(), actual, inside, held);
            }
        }
        eprintln!("kernels inside by tilt (physics/surrogate):{out}");
    }
}
