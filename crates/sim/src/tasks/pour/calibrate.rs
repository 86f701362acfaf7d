//! The kernels' calibration scenes, run by the tests and by `reblend bench-grains`:
//!
//! - **a heap** poured from a funnel onto a steel plate, whose flank stands at the angle
//!   of repose (dry maize: 23–30°);
//! - **a silo** discharging through a round orifice in its flat floor, at the rate
//!   Beverloo's law gives, `W = C ρ_b √g (D − k d)^{5/2}`, whatever the fill height.
//!
//! Both are seeded: the same seed gives the same kernels, step for step.

use glam::{DAffine3, DVec3};

use super::dem::walls::{Ring, cup};
use super::dem::{Bed, Material};
use reblend_maths::rng::Rng;

/// A grain's diameter \[m\] (the mean), the `d` of Beverloo's law.
pub fn grain_diameter(material: &Material) -> f64 {
    2.0 * material.radius
}

/// A fixed plate whose top face is the plane z = 0.
fn plate(half: f64) -> Ring {
    Ring { inner: 0.0, outer: half, bottom: -0.01, top: 0.0 }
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
    /// Substeps simulated.
    pub steps: u64,
    /// The mean wall-clock time of a substep \[s\].
    pub step_s: f64,
}

/// The heap's base: a disc this wide \[m\] (the fixed-base method: the heap stands on its
/// own kernels, and what rolls past the edge falls away).
pub const HEAP_BASE_RADIUS: f64 = 0.06;
/// The disc's top above the floor \[m\].
const HEAP_DISC_AT: f64 = 0.2;

/// Pours `kernels` kernels of `material`, one every 2 ms where there is room, from a
/// funnel's mouth (a disc of radius 6 mm) kept 3 cm above the apex, onto a steel disc of
/// radius [`HEAP_BASE_RADIUS`] with a lip one grain high, standing 0.2 m above the floor; lets the heap settle for 1 s
/// and measures its flank: the surface height in 5 mm rings around the axis, a line fitted
/// through the rings from 5 to 55 mm (see `flank`). Enough kernels overfill
/// the disc, so the cone is whole.
pub fn heap(material: Material, kernels: usize, seed: u64) -> Heap {
    let mut bed = Bed::new(material);
    bed.add_body(vec![plate(0.3)], DAffine3::IDENTITY);
    let disc = Ring { inner: 0.0, outer: HEAP_BASE_RADIUS, bottom: -0.01, top: 0.0 };
    // A lip one grain high keeps the bottom layer on the disc (a fixed base).
    let lip = Ring {
        inner: HEAP_BASE_RADIUS,
        outer: HEAP_BASE_RADIUS + 0.003,
        bottom: -0.01,
        top: grain_diameter(&material),
    };
    bed.add_body(vec![disc, lip], DAffine3::from_translation(DVec3::Z * HEAP_DISC_AT));
    let mut rng = Rng::new(seed);
    let mut apex = HEAP_DISC_AT;
    let started = std::time::Instant::now();
    let mut poured = 0;
    let mut tick = 0u64;
    while poured < kernels {
        let (a, u) = (rng.uniform() * std::f64::consts::TAU, rng.uniform().sqrt() * 0.006);
        let at = DVec3::new(u * a.cos(), u * a.sin(), apex + 0.03);
        let r = bed.radius_at(rng.uniform());
        let room = bed.positions().iter().zip(bed.radii()).rev().take(30).all(|(p, q)| p.distance(at) > r + q);
        if room {
            bed.add(at, DVec3::new(0.0, 0.0, -0.5), r);
            poured += 1;
        }
        bed.advance(0.002);
        tick += 1;
        if tick.is_multiple_of(25) {
            apex = top_near_axis(&bed).max(HEAP_DISC_AT);
        }
    }
    bed.advance(1.0);
    let step_s = started.elapsed().as_secs_f64() / bed.steps as f64;
    let on_disc =
        bed.positions().iter().zip(bed.radii()).map(|(p, r)| *p - DVec3::Z * (HEAP_DISC_AT - r)).filter(|p| p.z > 0.0);
    let (angle_deg, height) = flank(on_disc);
    Heap { kernels, angle_deg, height, steps: bed.steps, step_s }
}

/// The highest grain at rest (slower than 5 cm/s: not one still falling from the funnel)
/// within 1 cm of the axis.
fn top_near_axis(bed: &Bed) -> f64 {
    bed.positions()
        .iter()
        .zip(bed.velocities())
        .filter(|(p, v)| p.truncate().length() < 0.01 && v.length() < 0.05)
        .map(|(p, _)| p.z)
        .fold(f64::NEG_INFINITY, f64::max)
}

/// The flank's angle \[°\] and the apex's height of a heap whose grains' tops are at
/// `points` around the z axis: the surface's height in 5 mm rings (the highest top in
/// each), a line fitted through the rings from 5 mm to 5 mm short of the disc's edge (the
/// apex's ring and the lip's left out).
fn flank(points: impl Iterator<Item = DVec3>) -> (f64, f64) {
    const RING: f64 = 0.005;
    let mut top = vec![f64::NEG_INFINITY; (HEAP_BASE_RADIUS / RING) as usize];
    for p in points {
        let k = (p.truncate().length() / RING) as usize;
        if k < top.len() {
            top[k] = top[k].max(p.z);
        }
    }
    let height = top[0].max(top[1]);
    let rings: Vec<(f64, f64)> = top
        .iter()
        .enumerate()
        .skip(1)
        .take(top.len() - 2)
        .map(|(k, z)| ((k as f64 + 0.5) * RING, *z))
        .filter(|(_, z)| z.is_finite())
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
/// The silo's floor above the catch plate \[m\].
const SILO_AT: f64 = 0.3;

/// What a silo's discharge came to.
#[derive(Debug, Clone)]
pub struct Discharge {
    /// Kernels in the silo at the start.
    pub kernels: usize,
    /// The orifice's diameter \[m\].
    pub orifice: f64,
    /// The fill height when the orifice opened \[m\].
    pub fill_height: f64,
    /// The fill height at the start of each window and at the end \[m\]: the mass still
    /// in the silo over the settled bulk density and the silo's section (the surface
    /// itself is a crater over the orifice).
    pub heights: Vec<f64>,
    /// The mass rate \[kg/s\] over each of the discharge's windows.
    pub rates: Vec<f64>,
    /// The bulk density of the settled fill \[kg/m³\].
    pub bulk_density: f64,
    /// Beverloo's rate at this orifice and bulk density (C = 0.58, k = 1.5) \[kg/s\].
    pub beverloo: f64,
    /// Substeps simulated.
    pub steps: u64,
    /// The mean wall-clock time of a substep \[s\].
    pub step_s: f64,
}

/// A silo (inner radius `radius`) filled with `kernels` kernels settled on a plugged
/// orifice of diameter `orifice`; the plug is pulled and the discharge's mass rate measured
/// over `windows` windows of `window_s` seconds each, after 0.3 s for the flow to set up.
pub fn silo(
    material: Material,
    radius: f64,
    orifice: f64,
    kernels: usize,
    windows: usize,
    window_s: f64,
    seed: u64,
) -> Discharge {
    let mut bed = Bed::new(material);
    bed.add_body(vec![plate(0.5)], DAffine3::IDENTITY);
    let wall = 0.006;
    let floor = Ring { inner: orifice / 2.0, outer: radius + wall, bottom: -wall, top: 0.0 };
    let [_, sleeve] = cup(radius, 0.6, wall);
    let lift = DAffine3::from_translation(DVec3::Z * SILO_AT);
    bed.add_body(vec![floor, sleeve], lift);
    let plug = bed.add_body(vec![Ring { inner: 0.0, outer: orifice / 2.0, bottom: -wall, top: 0.0 }], lift);
    // The kernels on a loose lattice inside the silo, dropped in and settled.
    let mut rng = Rng::new(seed);
    let r_max = material.radius * (1.0 + material.spread);
    let pitch = 2.0 * r_max + 0.0005;
    let per_layer = lattice(radius - r_max, pitch);
    let mut layer = 0;
    while bed.len() < kernels {
        for p in &per_layer {
            if bed.len() == kernels {
                break;
            }
            let at = DVec3::new(p.0, p.1, SILO_AT + pitch * (layer as f64 + 0.5));
            let r = bed.radius_at(rng.uniform());
            bed.add(at, DVec3::ZERO, r);
        }
        layer += 1;
    }
    let started = std::time::Instant::now();
    bed.advance(0.8);
    let fill_height = surface(&bed);
    let volume = std::f64::consts::PI * radius * radius * fill_height;
    let mass_in = |bed: &Bed| -> f64 {
        bed.positions().iter().zip(bed.masses()).filter(|(p, _)| p.z > SILO_AT - 0.02).map(|(_, m)| m).sum()
    };
    let bulk_density = mass_in(&bed) / volume;
    bed.set_active(plug, false);
    bed.advance(0.3);
    let (mut rates, mut heights) = (Vec::with_capacity(windows), Vec::with_capacity(windows));
    let area = std::f64::consts::PI * radius * radius;
    for _ in 0..windows {
        heights.push(mass_in(&bed) / bulk_density / area);
        let before = mass_in(&bed);
        bed.advance(window_s);
        rates.push((before - mass_in(&bed)) / window_s);
    }
    heights.push(mass_in(&bed) / bulk_density / area);
    let step_s = started.elapsed().as_secs_f64() / bed.steps as f64;
    let (c, k) = (super::BEVERLOO_C, super::BEVERLOO_K);
    let d = grain_diameter(&material);
    let beverloo = c * bulk_density * super::G.sqrt() * (orifice - k * d).max(0.0).powf(2.5);
    Discharge { kernels, orifice, fill_height, heights, rates, bulk_density, beverloo, steps: bed.steps, step_s }
}

/// The silo fill's surface above its floor: the 97th percentile of the grains' tops (a few
/// grains resting on it do not raise it).
fn surface(bed: &Bed) -> f64 {
    let mut tops: Vec<f64> =
        bed.positions().iter().zip(bed.radii()).map(|(p, r)| p.z + r - SILO_AT).filter(|z| *z > 0.0).collect();
    if tops.is_empty() {
        return 0.0;
    }
    tops.sort_by(f64::total_cmp);
    tops[(tops.len() - 1) * 97 / 100]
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

#[cfg(test)]
mod tests {
    use super::super::dem::MAIZE;
    use super::*;

    #[test]
    fn the_grain_is_a_maize_kernel() {
        // 0.25–0.35 g (dent corn), 1.25–1.35 g/cm³ (maize's kernel density).
        let m = MAIZE.mean_mass();
        assert!((0.00025..=0.00035).contains(&m), "{m}");
        assert!((1250.0..=1350.0).contains(&MAIZE.density));
    }

    /// Dry maize stands at 23–30° (the notes).
    #[test]
    fn a_poured_heap_stands_at_maizes_angle_of_repose() {
        let h = heap(MAIZE, 1000, 1);
        eprintln!("{h:?}");
        assert!((23.0..=30.0).contains(&h.angle_deg), "{h:?}");
    }

    /// Not a check: the heap's angle over a grid of friction and rolling friction, the
    /// table behind [`MAIZE`]'s two calibrated values (docs/physics.md).
    #[test]
    #[ignore = "a calibration sweep that prints; run with --ignored --nocapture"]
    fn heap_sweep() {
        for mu in [0.4, 0.5] {
            for rolling in [0.1, 0.13, 0.15] {
                let m = Material { friction: mu, rolling, wall_rolling: rolling, ..MAIZE };
                let angles: Vec<String> =
                    (1..=3).map(|seed| format!("{:.1}°", heap(m, 1000, seed).angle_deg)).collect();
                eprintln!("friction {mu} rolling {rolling}: seeds 1–3 {}", angles.join(" "));
            }
        }
    }

    /// Beverloo's law for an orifice 6.5 kernels wide (it holds past about 6) in a silo 2.5
    /// orifices wide: the rate within a fifth of the law's, the same while the fill falls.
    #[test]
    fn a_silo_discharges_at_beverloos_rate_whatever_its_fill_height() {
        let s = silo(MAIZE, SILO_RADIUS, SILO_ORIFICE, 2700, 4, 0.25, 1);
        eprintln!("{s:?}");
        for r in &s.rates {
            assert!((r / s.beverloo - 1.0).abs() < 0.2, "{s:?}");
        }
        let (first, last) = (s.rates[0], s.rates[s.rates.len() - 1]);
        assert!((first / last - 1.0).abs() < 0.1, "the rate changed with the fill height: {s:?}");
        // ... while the fill fell by a third of its height.
        assert!(s.heights[0] - s.heights[s.heights.len() - 1] > s.fill_height / 3.0, "the fill hardly fell: {s:?}");
    }
}
