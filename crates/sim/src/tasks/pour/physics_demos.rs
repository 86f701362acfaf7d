//! Demonstrations made in the physics world (issue 38). The scripted expert's motions are
//! laid on a full-factorial grid of peak tilt and cup B's position, each is executed on
//! the physics world, and each is indexed by what its balance read there. The paper
//! indexes a kinesthetic demonstration the same way, by what it did.
//!
//! **The layout's rule.** The peak tilts are [`PHYSICS_TILTS_DEG`]: the expert's reach, 70°
//! to 115°, in equal steps. The positions are [`PHYSICS_XS`]: cup B's whole line in equal
//! steps. Nothing is chosen from a result. What each motion pours follows from the physics,
//! so the amounts are not evenly spread: the manifest lists them.

use std::path::{Path, PathBuf};

use super::demos::demonstration_with;
use super::physics::{self, Fill};
use super::{INITIAL_MASS, M_RANGE, Scene, capacity};
use reblend_maths::trajectory::Trajectory;

/// The peak tilts of the physics demonstrations \[°\].
pub const PHYSICS_TILTS_DEG: [f64; 4] = [70.0, 85.0, 100.0, 115.0];
/// Cup B's positions of the physics demonstrations \[m\].
pub const PHYSICS_XS: [f64; 3] = [0.9, 1.1, 1.3];
/// How long the world runs on after the motion ends, for the last kernels to land and the
/// balance to settle (five of its lags) \[s\].
const SETTLE: f64 = 1.0;

/// One demonstration executed in physics.
#[derive(Debug, Clone)]
pub struct PhysicsDemo {
    /// The joint trajectory (200 Hz).
    pub trajectory: Trajectory,
    /// Its peak tilt \[rad\].
    pub theta: f64,
    /// Cup B's position \[m\].
    pub x: f64,
    /// What the balance read after it \[kg\]: the entry's `m`.
    pub balance: f64,
    /// What lay in cup B \[kg\].
    pub caught: f64,
    /// What was spilled \[kg\].
    pub spilled: f64,
}

/// The expert's motion to peak tilt `theta` over cup B at `x`, executed on the physics
/// world from `fill` (turned and read with noise seeded `seed`). Its timing is the one the
/// surrogate would give the amount it expects from that tilt.
pub fn physics_demo(theta: f64, x: f64, fill: &Fill, seed: u64) -> Result<PhysicsDemo, String> {
    let expected = (INITIAL_MASS - capacity(theta)).clamp(M_RANGE.0, M_RANGE.1);
    let trajectory = demonstration_with(x, expected, theta)?;
    let mut q = [0.0; 7];
    trajectory.at(trajectory.times()[0], &mut q);
    let mut w = physics::World::with_fill(Scene::still(expected, x), seed, &q, fill.clone());
    w.go_numbered(0);
    w.follow(&trajectory, SETTLE);
    let m = w.masses();
    Ok(PhysicsDemo { trajectory, theta, x, balance: w.read_balance(), caught: m.caught, spilled: m.spilled })
}

/// Every physics demonstration of the layout, in order (tilt-major), two at a time on two
/// threads. The `k`-th pours from `fill` turned by seed `seed + k`, so the result is the
/// same however the threads run.
pub fn physics_demos(fill: &Fill, seed: u64) -> Result<Vec<PhysicsDemo>, String> {
    let grid: Vec<(f64, f64)> =
        PHYSICS_TILTS_DEG.iter().flat_map(|t| PHYSICS_XS.iter().map(move |x| (t.to_radians(), *x))).collect();
    let mut out: Vec<Option<Result<PhysicsDemo, String>>> = vec![None; grid.len()];
    std::thread::scope(|s| {
        for (half, slots) in out.chunks_mut(grid.len().div_ceil(2)).enumerate() {
            let grid = &grid;
            s.spawn(move || {
                let first = half * grid.len().div_ceil(2);
                for (i, slot) in slots.iter_mut().enumerate() {
                    let k = first + i;
                    let (theta, x) = grid[k];
                    let d = physics_demo(theta, x, fill, seed.wrapping_add(k as u64));
                    if let Ok(d) = &d {
                        eprintln!(
                            "physics demo {k}: peak tilt {:.0}°, x = {x} m: the balance read {:.3} kg (spilled {:.3})",
                            theta.to_degrees(),
                            d.balance,
                            d.spilled
                        );
                    }
                    *slot = Some(d);
                }
            });
        }
    });
    out.into_iter().map(|d| d.unwrap_or_else(|| Err("a demonstration was not run".into()))).collect()
}

/// Makes the physics demonstrations ([`physics_demos`]) from a fill of `kernels` settled
/// with `seed`, and writes them as CSVs and `manifest.toml` into `dir`.
pub fn write_physics_demos(dir: &Path, kernels: usize, seed: u64) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    eprintln!("settling cup A's fill of {kernels} kernels (seed {seed})…");
    let fill = physics::settle_fill(seed, kernels);
    let demos = physics_demos(&fill, seed)?;
    let mut manifest = format!(
        "# Pouring demonstrations made in the physics world ({kernels} kernels, fill seed {seed}), by\n\
         # `lwr-sim --write-pouring-demos DIR --world pour-physics` (crates/sim/src/tasks/pour/physics_demos.rs):\n\
         # the scripted expert's motions at peak tilts {PHYSICS_TILTS_DEG:?}° × cup B at {PHYSICS_XS:?} m,\n\
         # each indexed by what the balance read after it; q = [m, x].\n\
         # Build the model: reblend fit --demos DIR/manifest.toml --basis 74 --task pour --out pour-physics.json\n"
    );
    let mut written = Vec::new();
    for (k, d) in demos.iter().enumerate() {
        let name = format!("pour_{k:02}.csv");
        let path = dir.join(&name);
        crate::tasks::write_joint_csv(&path, &d.trajectory)?;
        manifest += &format!(
            "\n[[demo]]\n# peak tilt {:.1}°, {:.1} s; caught {:.4} kg, spilled {:.4} kg\ncsv = \"{name}\"\nq = [{}, {}]\n",
            d.theta.to_degrees(),
            d.trajectory.duration(),
            d.caught,
            d.spilled,
            d.balance,
            d.x
        );
        written.push(path);
    }
    let m = dir.join("manifest.toml");
    std::fs::write(&m, manifest).map_err(|e| format!("writing {}: {e}", m.display()))?;
    written.push(m);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small fill poured at the steepest tilt: what the balance reads is what lies in
    /// cup B, and nothing is lost.
    #[test]
    fn a_physics_demonstration_is_indexed_by_what_its_balance_read() {
        let fill = physics::settle_fill(2, 150);
        let total: f64 = fill.iter().map(|(_, r)| super::super::dem::MAIZE.mass(*r)).sum();
        let d = physics_demo(115f64.to_radians(), 1.1, &fill, 4).unwrap();
        assert!(d.caught > 0.5 * total, "{d:?}");
        assert!((d.balance - d.caught).abs() <= 0.0025, "{d:?}");
        assert!(d.caught + d.spilled <= total + 1e-12);
    }
}
