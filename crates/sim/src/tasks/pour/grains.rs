//! Maize kernels as rigid bodies, on rapier3d: the material of the physics pouring world
//! ([`super::physics`]) and of its calibration scenes ([`super::calibrate`]).
//!
//! **A kernel** is a flat clump of three spheres ([`LOBE_RADIUS`], centres 120° apart on
//! a circle of [`LOBE_CIRCLE`]: 10 × 9 × 5 mm, 0.219 cm³) of mass [`KERNEL_MASS`], a dent
//! kernel's flat shape. Its flat sides are what stop it rolling: rapier has no rolling
//! friction. A clump of two spheres, tried first, rolls about its long axis like a
//! rolling pin (a heap of them spread flat, at 1°); a rounded box (`round_cuboid`) packs
//! through itself under load (a silo's fill at 1,360 kg/m³).
//!
//! **Contacts** are rapier's (Coulomb friction, one coefficient; restitution). rapier
//! averages two colliders' coefficients, so the walls carry `2 c_pair − c_kernel`, and a
//! kernel on a wall gets the kernel–steel pair's value: restitution 0.5, friction 0.545
//! (the DEM study in the notes). Kernel on kernel: restitution 0.318, friction
//! [`KERNEL_FRICTION`], the one value calibrated here — on the angle of repose (see
//! [`super::calibrate`]).
//!
//! **Units.** `IntegrationParameters::length_unit` is the kernel's scale (1 cm): with
//! rapier's default (1 m) its contact tolerances are a kernel wide, and the cost grew faster
//! than the count of kernels (the notes' probe).

use glam::{DAffine3, DQuat, DVec3};
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, Pose, RigidBodyBuilder, RigidBodyHandle, Rotation, SharedShape,
    SpringCoefficients, Vector,
};

/// Radius of each of a kernel's three lobes \[m\].
pub const LOBE_RADIUS: f64 = 0.0026;
/// Radius of the circle the lobes' centres lie on, 120° apart \[m\].
pub const LOBE_CIRCLE: f64 = 0.0025;
/// The contacts' stiffness, as rapier's natural frequency \[Hz\] (walls: twice this).
pub const CONTACT_HZ: f64 = 60.0;
/// The contacts' damping ratio (rapier's default).
pub const CONTACT_DAMPING: f64 = 10.0;
/// A kernel's volume \[m³\]: three spheres less the lenses where neighbours overlap.
pub fn kernel_volume() -> f64 {
    let (r, c) = (LOBE_RADIUS, LOBE_CIRCLE * 3f64.sqrt());
    let pi = std::f64::consts::PI;
    let lens = if c < 2.0 * r { pi * (4.0 * r + c) * (2.0 * r - c).powi(2) / 12.0 } else { 0.0 };
    3.0 * 4.0 / 3.0 * pi * r.powi(3) - 3.0 * lens
}
/// The farthest a kernel's surface reaches from its centre \[m\].
pub fn kernel_reach() -> f64 {
    LOBE_CIRCLE + LOBE_RADIUS
}
/// A kernel's thickness \[m\] (across its flat side).
pub fn kernel_thickness() -> f64 {
    2.0 * LOBE_RADIUS
}
/// A kernel's mass \[kg\] (0.25–0.35 g for dent corn; this one's 0.219 cm³ at 1.28 g/cm³).
pub const KERNEL_MASS: f64 = 0.00028;
/// Kernel–kernel friction, calibrated on the angle of repose: 0.5 stands at 22.5–24°,
/// 0.6 at 26.5–26.9°, 0.7 at 25.8–28.4° (`calibrate::heap`; maize 23–30°). The DEM study's
/// 0.182 is for polyhedral kernels, whose corners interlock as three spheres do not.
pub const KERNEL_FRICTION: f64 = 0.6;
/// Kernel–kernel restitution.
pub const KERNEL_RESTITUTION: f64 = 0.318;
/// Kernel–wall (steel) friction.
pub const WALL_PAIR_FRICTION: f64 = 0.545;
/// Kernel–wall (steel) restitution.
pub const WALL_PAIR_RESTITUTION: f64 = 0.5;
/// The physics step \[s\]: a kernel falling 1.5 m/s moves 1.5 mm a step, under its
/// thickness.
pub const STEP: f64 = 0.001;

/// rapier's vector from ours.
pub fn v(p: DVec3) -> Vector {
    Vector::new(p.x as f32, p.y as f32, p.z as f32)
}

/// Ours from rapier's.
pub fn d(p: Vector) -> DVec3 {
    DVec3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z))
}

/// rapier's pose from ours (its rotation part must be a rotation).
pub fn pose(t: &DAffine3) -> Pose {
    let q = DQuat::from_mat3(&t.matrix3.into()).normalize();
    Pose::from_parts(v(t.translation), Rotation::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32))
}

/// A kernel at `at`, turned by `orientation` (its long axis is its x), moving at
/// `velocity`: the body and its colliders.
pub fn kernel(at: DVec3, orientation: DQuat, velocity: DVec3) -> (RigidBodyBuilder, Vec<ColliderBuilder>) {
    let q = Rotation::from_xyzw(orientation.x as f32, orientation.y as f32, orientation.z as f32, orientation.w as f32);
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let body = RigidBodyBuilder::dynamic()
        .pose(Pose::from_parts(v(at), q))
        .linvel(v(velocity))
        .angular_damping(env("ANGD").unwrap_or(0.0) as f32);
    let kf = env("KF").unwrap_or(KERNEL_FRICTION);
    if std::env::var("SPHERE").is_ok() {
        let r = (3.0 * kernel_volume() / (4.0 * std::f64::consts::PI)).cbrt();
        let c = ColliderBuilder::ball(r as f32)
            .mass(KERNEL_MASS as f32)
            .friction(kf as f32)
            .restitution(KERNEL_RESTITUTION as f32);
        return (body, vec![c]);
    }
    let shapes: Vec<ColliderBuilder> = (0..3)
        .map(|k| {
            let a = 2.0 * std::f64::consts::PI * k as f64 / 3.0;
            let at = DVec3::new(LOBE_CIRCLE * a.cos(), LOBE_CIRCLE * a.sin(), 0.0);
            ColliderBuilder::ball(LOBE_RADIUS as f32).translation(v(at))
        })
        .collect();
    let n = shapes.len() as f64;
    let shapes = shapes
        .into_iter()
        .map(|c| c.mass((KERNEL_MASS / n) as f32).friction(kf as f32).restitution(KERNEL_RESTITUTION as f32))
        .collect();
    (body, shapes)
}

/// A wall's collider of `shape` at `at` in its body's frame, of the wall material.
pub fn wall(shape: SharedShape, at: Pose) -> ColliderBuilder {
    let wf = std::env::var("WF")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .unwrap_or(2.0 * WALL_PAIR_FRICTION - KERNEL_FRICTION);
    ColliderBuilder::new(shape)
        .position(at)
        .friction(wf as f32)
        .restitution((2.0 * WALL_PAIR_RESTITUTION - KERNEL_RESTITUTION) as f32)
}

/// An open cylindrical cup in its own frame (base centre at the origin, axis z, open at
/// `z = height`): a base disc and `staves` flat staves of `thickness`, the inner radius
/// `radius`. (A trimesh would let kernels through its thin triangles; staves are solid.)
pub fn cup(radius: f64, height: f64, thickness: f64, staves: usize) -> Vec<ColliderBuilder> {
    let mut out = Vec::with_capacity(staves + 1);
    let base = SharedShape::cylinder((thickness / 2.0) as f32, (radius + thickness) as f32);
    // rapier's cylinder stands on y: turned onto z, its top face at z = 0.
    let down = Pose::from_parts(
        Vector::new(0.0, 0.0, (-thickness / 2.0) as f32),
        Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2),
    );
    out.push(wall(base, down));
    // Each stave spans its share of the circle at the wall's mid-radius, overlapping a little.
    let mid = radius + thickness / 2.0;
    let half_width = mid * (std::f64::consts::PI / staves as f64).tan() * 1.05;
    let stave = SharedShape::cuboid((thickness / 2.0) as f32, half_width as f32, (height / 2.0) as f32);
    for k in 0..staves {
        let a = 2.0 * std::f64::consts::PI * k as f64 / staves as f64;
        let at = Pose::from_parts(
            Vector::new((mid * a.cos()) as f32, (mid * a.sin()) as f32, (height / 2.0) as f32),
            Rotation::from_rotation_z(a as f32),
        );
        out.push(wall(stave.clone(), at));
    }
    out
}

/// A rapier world with z up, sized for kernels, stepping [`STEP`]; the kernels' bodies
/// kept in the order they were added.
pub struct Bed {
    /// The rapier world.
    pub world: rapier3d::prelude::PhysicsWorld,
    /// The kernels, in the order added.
    pub kernels: Vec<RigidBodyHandle>,
}

impl Default for Bed {
    fn default() -> Self {
        Self::new()
    }
}

impl Bed {
    /// An empty world.
    pub fn new() -> Self {
        let mut world = rapier3d::prelude::PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -super::G as f32);
        world.integration_parameters.dt = STEP as f32;
        world.integration_parameters.length_unit = 0.01;
        // Contacts twice as stiff as rapier's default (30 Hz): at 30 Hz a column of kernels
        // sinks into itself under its own weight (a silo's fill settled at 920–960 kg/m³),
        // at 60 Hz it stands at maize's 720–780. Stiffer still (100–1000 Hz) the heap
        // slumps (16° at 200 Hz), whatever the friction (see `calibrate`).
        let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f32>().ok());
        let (hz, zeta) = (env("HZ").unwrap_or(CONTACT_HZ as f32), env("ZETA").unwrap_or(CONTACT_DAMPING as f32));
        if let Some(it) = env("ITER") {
            world.integration_parameters.num_solver_iterations = it as usize;
        }
        world.integration_parameters.contact_softness = SpringCoefficients::new(hz, zeta);
        world.integration_parameters.static_contact_softness = SpringCoefficients::new(2.0 * hz, zeta);
        Self { world, kernels: Vec::new() }
    }

    /// Adds a kernel (see [`kernel`]).
    pub fn add_kernel(&mut self, at: DVec3, orientation: DQuat, velocity: DVec3) -> RigidBodyHandle {
        let (body, shapes) = kernel(at, orientation, velocity);
        let h = self.world.insert_body(body);
        for s in shapes {
            self.world.insert_collider(s, Some(h));
        }
        self.kernels.push(h);
        h
    }

    /// Adds a body of `parts` (a fixed or kinematic one).
    pub fn add_body(
        &mut self,
        body: RigidBodyBuilder,
        parts: Vec<ColliderBuilder>,
    ) -> (RigidBodyHandle, Vec<ColliderHandle>) {
        let h = self.world.insert_body(body);
        let colliders = parts.into_iter().map(|c| self.world.insert_collider(c, Some(h))).collect();
        (h, colliders)
    }

    /// Where a kinematic body is at the end of the next step.
    pub fn move_to(&mut self, body: RigidBodyHandle, at: &DAffine3) {
        if let Some(b) = self.world.bodies.get_mut(body) {
            b.set_next_kinematic_position(pose(at));
        }
    }

    /// One step of [`STEP`].
    pub fn step(&mut self) {
        self.world.step();
    }

    /// Each kernel's position and velocity, in the order added.
    pub fn kernel_states(&self) -> impl Iterator<Item = (DVec3, DVec3)> + '_ {
        self.kernels.iter().filter_map(|h| self.world.bodies.get(*h)).map(|b| (d(b.translation()), d(b.linvel())))
    }
}
