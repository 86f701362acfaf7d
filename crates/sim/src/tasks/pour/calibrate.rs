//! The kernels' calibration scenes, run by the tests and by `reblend bench-grains`:
//!
//! - **a heap** poured from a funnel onto a steel plate, whose flank stands at the angle
//!   of repose (dry maize: 23–30°);
//! - **a silo** discharging through a round orifice in its flat floor, at the rate
//!   Beverloo's law gives, `W = C ρ_b √g (D − k d)^{5/2}`, whatever the fill height.
//!
//! Both are seeded: the same seed gives the same kernels, step for step.

use glam::{DQuat, DVec3};
use rapier3d::prelude::{ColliderBuilder, ColliderHandle, Pose, RigidBodyBuilder, SharedShape, Vector};

use super::grains::{self, Bed, STEP};
use reblend_maths::rng::Rng;

/// A kernel's equivalent diameter \[m\]: the sphere of its volume, the `d` of Beverloo's
/// law.
pub fn kernel_diameter() -> f64 {
    (6.0 * grains::kernel_volume() / std::f64::consts::PI).cbrt()
}

/// A uniformly random orientation.
fn orientation(rng: &mut Rng) -> DQuat {
    let (a, b, c) = (rng.normal(), rng.normal(), rng.normal());
    DQuat::from_xyzw(a, b, c, rng.normal()).normalize()
}

/// A fixed plate whose top face is the plane z = 0.
fn plate(bed: &mut Bed, half: f64) {
    let shape = SharedShape::cuboid(half as f32, half as f32, 0.01);
    let at = Pose::from_translation(Vector::new(0.0, 0.0, -0.01));
    bed.add_body(RigidBodyBuilder::fixed(), vec![grains::wall(shape, at)]);
}

/// What a heap came to.
#[derive(Debug, Clone)]
pub struct Heap {
    /// Kernels poured.
    pub kernels: usize,
    /// The flank's angle from the horizontal \[°\] (a line fitted to the surface).
    pub angle_deg: f64,
    /// The apex's height above the disc \[m\].
    pub height: f64,
    /// Steps simulated.
    pub steps: usize,
    /// The mean wall-clock time of a step \[s\].
    pub step_s: f64,
}

/// The heap's base: a disc this wide \[m\] (the fixed-base method: the heap stands on its
/// own kernels, and what rolls past the edge falls away).
pub const HEAP_BASE_RADIUS: f64 = 0.06;

/// Pours `kernels` kernels, one every 2 steps from a funnel kept 3 cm above the apex, onto a
/// steel disc of radius [`HEAP_BASE_RADIUS`] standing 0.2 m above the floor, lets the heap
/// settle for 1 s and measures its flank: the surface height in 5 mm rings around the axis,
/// a line fitted through the rings on the disc between 20 % and 80 % of the apex's height.
/// Enough kernels overfill the disc, so the cone is whole.
pub fn heap(kernels: usize, seed: u64) -> Heap {
    let mut bed = Bed::new();
    plate(&mut bed, 0.3);
    let disc = SharedShape::cylinder(0.005, HEAP_BASE_RADIUS as f32);
    let at = Pose::from_parts(
        Vector::new(0.0, 0.0, 0.195),
        rapier3d::prelude::Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2),
    );
    bed.add_body(RigidBodyBuilder::fixed(), vec![grains::wall(disc, at)]);
    let mut rng = Rng::new(seed);
    let (mut apex, mut steps) = (0.2f64, 0);
    let started = std::time::Instant::now();
    while bed.kernels.len() < kernels || steps < 2 * kernels + 1000 {
        if steps % 2 == 0 && bed.kernels.len() < kernels {
            let jitter = DVec3::new(rng.normal(), rng.normal(), 0.0) * 0.002;
            let o = orientation(&mut rng);
            bed.add_kernel(DVec3::new(0.0, 0.0, apex + 0.03) + jitter, o, DVec3::ZERO);
        }
        bed.step();
        steps += 1;
        if steps % 50 == 0 {
            apex =
                bed.kernel_states().filter(|(p, _)| p.truncate().length() < 0.01).map(|(p, _)| p.z).fold(0.2, f64::max);
        }
    }
    let step_s = started.elapsed().as_secs_f64() / steps as f64;
    let on_disc = bed.kernel_states().map(|(p, _)| p - DVec3::new(0.0, 0.0, 0.2)).filter(|p| p.z > -0.002);
    let (angle_deg, height) = flank(on_disc);
    Heap { kernels, angle_deg, height, steps, step_s }
}

/// The flank's angle \[°\] and the apex's height of a heap of kernels at `points` around
/// the z axis.
fn flank(points: impl Iterator<Item = DVec3>) -> (f64, f64) {
    const RING: f64 = 0.005;
    let mut top = vec![f64::NEG_INFINITY; (HEAP_BASE_RADIUS / RING) as usize];
    for p in points {
        let k = (p.truncate().length() / RING) as usize;
        if k < top.len() {
            top[k] = top[k].max(p.z + grains::kernel_thickness() / 2.0);
        }
    }
    let height = top[0].max(top[1]);
    let rings: Vec<(f64, f64)> = top
        .iter()
        .enumerate()
        .map(|(k, z)| ((k as f64 + 0.5) * RING, *z))
        .filter(|(_, z)| *z > 0.2 * height && *z < 0.8 * height)
        .collect();
    let n = rings.len() as f64;
    let (mr, mz) = (rings.iter().map(|r| r.0).sum::<f64>() / n, rings.iter().map(|r| r.1).sum::<f64>() / n);
    let slope = rings.iter().map(|(r, z)| (r - mr) * (z - mz)).sum::<f64>()
        / rings.iter().map(|(r, _)| (r - mr).powi(2)).sum::<f64>();
    ((-slope).atan().to_degrees(), height)
}

/// The calibration silo's inner radius \[m\].
pub const SILO_RADIUS: f64 = 0.06;
/// The calibration silo's orifice \[m\]: 6.5 kernels (Beverloo's law holds past about 6).
pub const SILO_ORIFICE: f64 = 0.048;

/// What a silo's discharge came to.
#[derive(Debug, Clone)]
pub struct Discharge {
    /// Kernels in the silo at the start.
    pub kernels: usize,
    /// The orifice's diameter \[m\].
    pub orifice: f64,
    /// The fill height when the orifice opened \[m\].
    pub fill_height: f64,
    /// The mass rate \[kg/s\] over each of the discharge's windows.
    pub rates: Vec<f64>,
    /// The bulk density of the settled fill \[kg/m³\].
    pub bulk_density: f64,
    /// Beverloo's rate at this orifice and bulk density (C = 0.58, k = 1.5) \[kg/s\].
    pub beverloo: f64,
    /// Steps simulated.
    pub steps: usize,
    /// The mean wall-clock time of a step \[s\].
    pub step_s: f64,
}

/// The floor of a silo of inner radius `radius` with a round orifice of `orifice`
/// diameter: 32 annular sectors (convex prisms), their top faces at z = 0.
fn floor_with_orifice(radius: f64, orifice: f64) -> Vec<ColliderBuilder> {
    let n = 32;
    let (r0, r1) = (orifice / 2.0, radius + 0.01);
    (0..n)
        .map(|k| {
            let (a, b) = (k as f64, k as f64 + 1.0);
            let mut pts = Vec::with_capacity(8);
            for ang in [a, b].map(|x| x * 2.0 * std::f64::consts::PI / n as f64) {
                // The inner edge on the polygon circumscribing the circle (no kernel passes a
                // chord), the outer one past the wall.
                let inner = r0 / (std::f64::consts::PI / n as f64).cos();
                for r in [inner, r1 / (std::f64::consts::PI / n as f64).cos()] {
                    for z in [-0.01, 0.0] {
                        pts.push(Vector::new((r * ang.cos()) as f32, (r * ang.sin()) as f32, z));
                    }
                }
            }
            let shape = SharedShape::convex_hull(&pts).unwrap_or_else(|| SharedShape::ball(0.001));
            grains::wall(shape, Pose::IDENTITY)
        })
        .collect()
}

/// A silo (inner radius `radius`) filled with `kernels` kernels settled on a plugged
/// orifice of diameter `orifice`; the plug is pulled and the discharge's mass rate measured
/// over `windows` windows of `window_s` seconds each, after 0.3 s for the flow to set up.
pub fn silo(radius: f64, orifice: f64, kernels: usize, windows: usize, window_s: f64, seed: u64) -> Discharge {
    let mut bed = Bed::new();
    // The floor 0.3 m above a catch plate; the wall 0.5 m high.
    let lift = Pose::from_translation(Vector::new(0.0, 0.0, 0.3));
    let mut parts = floor_with_orifice(radius, orifice);
    let wall = grains::cup(radius, 0.5, 0.006, 40);
    parts.extend(wall.into_iter().skip(1)); // the cup's staves, not its base
    let parts = parts.into_iter().map(|c| reposition(c, lift)).collect();
    bed.add_body(RigidBodyBuilder::fixed(), parts);
    let plug_shape = SharedShape::cylinder(0.005, (orifice / 2.0 + 0.01) as f32);
    let plug_at = Pose::from_parts(
        Vector::new(0.0, 0.0, 0.3 - 0.005),
        rapier3d::prelude::Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2),
    );
    let (_, plug) = bed.add_body(RigidBodyBuilder::fixed(), vec![grains::wall(plug_shape, plug_at)]);
    // The kernels on a loose lattice inside the silo, dropped in and settled.
    let mut rng = Rng::new(seed);
    let pitch = 2.0 * grains::kernel_reach() + 0.0005;
    let per_layer = lattice(radius - grains::kernel_reach(), pitch);
    let mut layer = 0;
    while bed.kernels.len() < kernels {
        for p in &per_layer {
            if bed.kernels.len() == kernels {
                break;
            }
            let at = DVec3::new(p.0, p.1, 0.3 + pitch * (layer as f64 + 0.5));
            let o = orientation(&mut rng);
            bed.add_kernel(at, o, DVec3::ZERO);
        }
        layer += 1;
    }
    let started = std::time::Instant::now();
    let mut steps = 0;
    let mut run = |bed: &mut Bed, seconds: f64| {
        for _ in 0..(seconds / STEP).round() as usize {
            bed.step();
            steps += 1;
        }
    };
    run(&mut bed, 0.6);
    // The fill's surface: the 97th percentile of the kernels' heights (a few kernels
    // resting on top of it do not raise it), plus half a kernel.
    let mut heights: Vec<f64> = bed.kernel_states().map(|(p, _)| p.z - 0.3).collect();
    heights.sort_by(f64::total_cmp);
    let fill_height = heights[(heights.len() - 1) * 97 / 100] + grains::kernel_thickness() / 2.0;
    let volume = std::f64::consts::PI * radius * radius * fill_height;
    let bulk_density = kernels as f64 * grains::KERNEL_MASS / volume;
    remove(&mut bed, plug);
    let below = |bed: &Bed| bed.kernel_states().filter(|(p, _)| p.z < 0.3 - 0.02).count();
    run(&mut bed, 0.3);
    let mut rates = Vec::with_capacity(windows);
    for _ in 0..windows {
        let before = below(&bed);
        run(&mut bed, window_s);
        rates.push((below(&bed) - before) as f64 * grains::KERNEL_MASS / window_s);
    }
    let step_s = started.elapsed().as_secs_f64() / steps as f64;
    let (c, k) = (super::BEVERLOO_C, super::BEVERLOO_K);
    let beverloo = c * bulk_density * super::G.sqrt() * (orifice - k * kernel_diameter()).max(0.0).powf(2.5);
    Discharge { kernels, orifice, fill_height, rates, bulk_density, beverloo, steps, step_s }
}

/// Points on a square grid of `pitch` inside a circle of `radius`.
fn lattice(radius: f64, pitch: f64) -> Vec<(f64, f64)> {
    let n = (radius / pitch).floor() as i64;
    let mut out = Vec::new();
    for i in -n..=n {
        for j in -n..=n {
            let (x, y) = (i as f64 * pitch, j as f64 * pitch);
            if x.hypot(y) <= radius {
                out.push((x, y));
            }
        }
    }
    out
}

/// `c` moved by `by` (its pose in its body's frame composed after `by`).
fn reposition(c: ColliderBuilder, by: Pose) -> ColliderBuilder {
    let at = by * c.position;
    c.position(at)
}

/// Removes a collider from the bed's world.
fn remove(bed: &mut Bed, colliders: Vec<ColliderHandle>) {
    for c in colliders {
        bed.world.remove_collider(c);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kernel_is_a_maize_kernel() {
        let d = kernel_diameter();
        assert!((0.007..0.008).contains(&d), "{d}");
        // 0.25–0.35 g at 1.25–1.35 g/cm³ (maize's kernel density).
        let volume = std::f64::consts::PI * d.powi(3) / 6.0;
        let density = grains::KERNEL_MASS / volume;
        assert!((1250.0..=1350.0).contains(&density), "{density}");
    }

    /// Dry maize stands at 23–30° (the notes).
    #[test]
    fn a_poured_heap_stands_at_maizes_angle_of_repose() {
        let h = heap(1000, 1);
        eprintln!("{h:?}");
        assert!((23.0..=30.0).contains(&h.angle_deg), "{h:?}");
    }

    /// Beverloo's law for an orifice 6.5 kernels wide (it holds past about 6) in a silo 2.5
    /// orifices wide.
    #[test]
    fn a_silo_discharges_at_beverloos_rate_whatever_its_fill_height() {
        let s = silo(SILO_RADIUS, SILO_ORIFICE, 2700, 2, 0.3, 1);
        eprintln!("{s:?}");
        for r in &s.rates {
            assert!((r / s.beverloo - 1.0).abs() < 0.2, "{s:?}");
        }
        let (first, last) = (s.rates[0], s.rates[s.rates.len() - 1]);
        assert!((first / last - 1.0).abs() < 0.1, "the rate changed with the fill height: {s:?}");
    }
}
