//! Demonstrations made in the physics world (issue 38). The scripted expert's motions are
//! laid on a full-factorial grid of peak tilt and cup B's position, each is executed on
//! the physics world, and each is indexed by what its balance read there. The paper
//! indexes a kinesthetic demonstration the same way, by what it did.
//!
//! **The layout's rule.** The amounts aimed at are [`PHYSICS_AMOUNTS`]: the range of `m`,
//! its ends included, in equal steps. The positions are [`PHYSICS_XS`]: cup B's whole line
//! in equal steps. The expert reads the peak tilt for each amount off a sweep made first
//! ([`physics_sweep`]: the same motion at [`SWEEP_TILTS_DEG`] over cup B at
//! [`SWEEP_X`], each poured once), interpolated where the sweep rises. Each motion is then
//! executed and indexed by what it poured, which the aim only approaches: the manifest
//! lists both. Nothing is chosen from an evaluation of a metric. (The first layout, equal
//! steps of tilt, left 0.12–0.38 kg without an entry: the amount rises steeply between
//! 85° and 100°.)

use std::path::{Path, PathBuf};

use super::demos::demonstration_with;
use super::physics::{self, Fill};
use super::{INITIAL_MASS, M_RANGE, Scene, capacity};
use reblend_maths::trajectory::Trajectory;

/// The amounts the physics demonstrations aim at \[kg\]: [`M_RANGE`] in thirds.
pub const PHYSICS_AMOUNTS: [f64; 4] = [M_RANGE.0, 0.156, 0.268, M_RANGE.1];
/// The peak tilts of the sweep the expert plans from \[°\]: 2.5° apart from the first
/// layout's 70°, which poured 2–12 g, to past its 100°, which poured 0.38–0.39 kg.
pub const SWEEP_TILTS_DEG: [f64; 14] =
    [70.0, 72.5, 75.0, 77.5, 80.0, 82.5, 85.0, 87.5, 90.0, 92.5, 95.0, 97.5, 100.0, 102.5];
/// Cup B's position in the sweep \[m\]: the middle of its line.
pub const SWEEP_X: f64 = 1.1;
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

/// `f` of each of `items` in order, two at a time on two threads: the first half on one,
/// the second on the other, so the result does not depend on how the threads run. An
/// error if a thread panicked.
pub fn two_at_a_time<T: Sync, R: Send>(items: &[T], f: impl Fn(usize, &T) -> R + Sync) -> Result<Vec<R>, String> {
    let half = items.len().div_ceil(2).max(1);
    let mut out: Vec<Option<R>> = std::iter::repeat_with(|| None).take(items.len()).collect();
    let joined: Vec<_> = std::thread::scope(|s| {
        let threads: Vec<_> = out
            .chunks_mut(half)
            .enumerate()
            .map(|(h, slots)| {
                let f = &f;
                s.spawn(move || {
                    for (i, slot) in slots.iter_mut().enumerate() {
                        let k = h * half + i;
                        *slot = Some(f(k, &items[k]));
                    }
                })
            })
            .collect();
        threads.into_iter().map(|t| t.join()).collect()
    });
    if joined.iter().any(|j| j.is_err()) {
        return Err("a pouring thread panicked".into());
    }
    Ok(out.into_iter().map(|r| r.expect("every slot is filled by its thread")).collect())
}

/// The sweep the expert plans from: its motion at each of [`SWEEP_TILTS_DEG`] over cup B at
/// [`SWEEP_X`], executed on `fill` (pour `k` seeded `seed + 100 + k`); each tilt \[rad\]
/// with what the balance read \[kg\].
pub fn physics_sweep(fill: &Fill, seed: u64) -> Result<Vec<(f64, f64)>, String> {
    let tilts: Vec<f64> = SWEEP_TILTS_DEG.iter().map(|t| t.to_radians()).collect();
    two_at_a_time(&tilts, |k, &theta| {
        let d = physics_demo(theta, SWEEP_X, fill, seed.wrapping_add(100 + k as u64))?;
        eprintln!("sweep {k}: peak tilt {:.1}°: the balance read {:.3} kg", theta.to_degrees(), d.balance);
        Ok((theta, d.balance))
    })?
    .into_iter()
    .collect()
}

/// The peak tilt \[rad\] that pours `m` by the sweep: linear between the two sweep points
/// around it, on the sweep made non-decreasing (a dip is the pours' scatter, raised to the
/// reading before it; on a flat stretch the highest tilt of it); the sweep's end tilts for
/// amounts past its ends. An empty sweep or a value not finite is an error.
pub fn tilt_for(m: f64, sweep: &[(f64, f64)]) -> Result<f64, String> {
    if sweep.is_empty() || !m.is_finite() || sweep.iter().any(|(t, p)| !t.is_finite() || !p.is_finite()) {
        return Err(format!("no tilt for {m} kg from the sweep {sweep:?}: it needs finite points"));
    }
    let mut rising: Vec<(f64, f64)> = Vec::with_capacity(sweep.len());
    for &(t, p) in sweep {
        let floor = rising.last().map_or(p, |l| l.1);
        rising.push((t, p.max(floor)));
    }
    Ok(match rising.windows(2).find(|w| m >= w[0].1 && m <= w[1].1 && w[1].1 > w[0].1) {
        Some(w) => w[0].0 + (m - w[0].1) / (w[1].1 - w[0].1) * (w[1].0 - w[0].0),
        None if m < rising[0].1 => rising[0].0,
        None => rising[rising.len() - 1].0,
    })
}

/// Every physics demonstration of the layout, in order (amount-major), two at a time. The
/// `k`-th pours from `fill` turned by seed `seed + k`, so the result is the same however
/// the threads run. Each comes with the amount it aimed at.
pub fn physics_demos(fill: &Fill, seed: u64, sweep: &[(f64, f64)]) -> Result<Vec<(f64, PhysicsDemo)>, String> {
    let grid: Vec<(f64, f64)> = PHYSICS_AMOUNTS.iter().flat_map(|m| PHYSICS_XS.iter().map(move |x| (*m, *x))).collect();
    two_at_a_time(&grid, |k, &(aim, x)| {
        let theta = tilt_for(aim, sweep)?;
        let d = physics_demo(theta, x, fill, seed.wrapping_add(k as u64))?;
        eprintln!(
            "physics demo {k}: aiming at {aim:.3} kg, peak tilt {:.1}°, x = {x} m: the balance read {:.3} kg (spilled {:.3})",
            theta.to_degrees(),
            d.balance,
            d.spilled
        );
        Ok((aim, d))
    })?
    .into_iter()
    .collect()
}

/// Makes the physics demonstrations ([`physics_demos`]) from a fill of `kernels` settled
/// with `seed`, and writes them as CSVs and `manifest.toml` into `dir`.
pub fn write_physics_demos(dir: &Path, kernels: usize, seed: u64) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    eprintln!("settling cup A's fill of {kernels} kernels (seed {seed})…");
    let fill = physics::settle_fill(seed, kernels);
    eprintln!("the sweep: peak tilts {SWEEP_TILTS_DEG:?}° over cup B at {SWEEP_X} m…");
    let sweep = physics_sweep(&fill, seed)?;
    let mut csv =
        String::from("# peak tilt [deg], balance [kg]: the sweep the physics demonstrations' tilts are read from\n");
    for (t, p) in &sweep {
        csv += &format!("{:.1},{p:.3}\n", t.to_degrees());
    }
    let path = dir.join("sweep.csv");
    std::fs::write(&path, csv).map_err(|e| format!("writing {}: {e}", path.display()))?;
    let mut written = vec![path];
    let demos = physics_demos(&fill, seed, &sweep)?;
    let mut manifest = format!(
        "# Pouring demonstrations made in the physics world ({kernels} kernels, fill seed {seed}), by\n\
         # `lwr-sim --write-pouring-demos DIR --world pour-physics` (crates/sim/src/tasks/pour/physics_demos.rs):\n\
         # the scripted expert's motions aiming at {PHYSICS_AMOUNTS:?} kg × cup B at {PHYSICS_XS:?} m, each\n\
         # peak tilt read off the sweep in sweep.csv, each demonstration indexed by what the balance\n\
         # read after it; q = [m, x].\n\
         # Build the model: reblend fit --demos DIR/manifest.toml --basis 74 --task pour --out pour-physics.json\n"
    );
    for (k, (aim, d)) in demos.iter().enumerate() {
        let name = format!("pour_{k:02}.csv");
        let path = dir.join(&name);
        crate::tasks::write_joint_csv(&path, &d.trajectory)?;
        manifest += &format!(
            "\n[[demo]]\n# aimed at {aim:.3} kg: peak tilt {:.1}°, {:.1} s; caught {:.4} kg, spilled {:.4} kg\ncsv = \"{name}\"\nq = [{:.3}, {}]\n",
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

    /// The tilt for an amount is read off the sweep: between its points, on the sweep made
    /// non-decreasing, and at its ends past them.
    #[test]
    fn the_tilt_for_an_amount_is_interpolated_on_the_rising_sweep() {
        let sweep = [(1.0, 0.05), (1.1, 0.15), (1.2, 0.12), (1.3, 0.35)];
        let at = |m| tilt_for(m, &sweep).unwrap();
        assert!((at(0.10) - 1.05).abs() < 1e-12);
        // 0.12 at 1.2 is a dip: the sweep reads 0.15 there, so 0.25 lies between 1.2 and 1.3.
        assert!((at(0.25) - 1.25).abs() < 1e-12, "{}", at(0.25));
        assert_eq!(at(0.01), 1.0);
        assert_eq!(at(0.4), 1.3);
        assert!(tilt_for(0.1, &[]).is_err());
        assert!(tilt_for(f64::NAN, &sweep).is_err());
        assert!(tilt_for(0.1, &[(1.0, f64::NAN), (1.1, 0.2)]).is_err());
    }

    #[test]
    fn two_at_a_time_keeps_the_order() {
        let v: Vec<usize> = (0..7).collect();
        assert_eq!(two_at_a_time(&v, |k, x| k * 10 + x).unwrap(), vec![0, 11, 22, 33, 44, 55, 66]);
    }
}
