//! The scripted expert: inverse kinematics to the pouring poses, the tilt profile, the
//! demonstrations that pour exactly `m` into cup B, and their files.

use std::path::Path;

use glam::{DAffine3, DMat3, DVec3};

use reblend_lwr::kinematics::{self, JOINTS, forward};
use reblend_maths::trajectory::{Trajectory, min_jerk};

use super::*;

/// Joint limits the expert keeps: the LWR 4+'s less a 5° margin \[rad\].
pub fn ik_limits() -> [f64; 7] {
    crate::tasks::reach::ik_limits()
}

/// Full-pose damped least-squares IK within the joint limits: from `seed` to flange pose
/// `target`. Returns the joints, or the residual position \[m\] and orientation \[rad\]
/// errors if it did not converge. Not for the RT path.
pub fn ik_pose(target: &DAffine3, seed: &[f64; JOINTS]) -> Result<[f64; JOINTS], (f64, f64)> {
    let limits = ik_limits();
    let mut q = *seed;
    let lambda2 = 1e-4;
    let error = |q: &[f64; JOINTS]| {
        let f = forward(q);
        let ep = target.translation - f.translation;
        let (a, b) = (f.matrix3, target.matrix3);
        let eo = 0.5 * (a.x_axis.cross(b.x_axis) + a.y_axis.cross(b.y_axis) + a.z_axis.cross(b.z_axis));
        (ep, eo)
    };
    for _ in 0..1000 {
        let (ep, eo) = error(&q);
        if ep.length() < 1e-10 && eo.length() < 1e-10 {
            return Ok(q);
        }
        let j = kinematics::jacobian(&q);
        let jm = nalgebra::SMatrix::<f64, 6, JOINTS>::from_fn(|r, c| j[r][c]);
        let e = nalgebra::Vector6::new(ep.x, ep.y, ep.z, eo.x, eo.y, eo.z);
        let a = jm * jm.transpose() + nalgebra::Matrix6::identity() * lambda2;
        let Some(y) = a.lu().solve(&e) else { break };
        let dq = jm.transpose() * y;
        for k in 0..JOINTS {
            q[k] = (q[k] + dq[k]).clamp(-limits[k], limits[k]);
        }
    }
    let (ep, eo) = error(&q);
    if ep.length() < 1e-8 && eo.length() < 1e-8 { Ok(q) } else { Err((ep.length(), eo.length())) }
}

/// The horizontal axis cup A tilts about: the base frame's −y axis (along cup B's line),
/// so the mouth tilts forward, away from the robot.
pub const TILT_AXIS: DVec3 = DVec3::new(0.0, -1.0, 0.0);

/// The flange pose that holds cup A tilted by `theta` about [`TILT_AXIS`] with its spout
/// at `spout`.
pub fn pour_pose(spout: DVec3, theta: f64) -> DAffine3 {
    let d = TILT_AXIS;
    let up = DVec3::Z;
    let u = d.cross(up);
    let rot = DMat3::from_axis_angle(d, theta);
    let (x, y, z) = (rot * up, rot * u, d);
    let flange = spout - rot * (CUP_A_HEIGHT * up + CUP_A_RADIUS * u) - CUP_A_OFFSET * d;
    DAffine3 { matrix3: DMat3::from_cols(x, y, z), translation: flange }
}

/// Where the expert holds the spout for cup B at `x`.
pub fn spout_target(x: f64) -> DVec3 {
    cup_b_position(x) + DVec3::new(0.0, 0.0, CUP_B_HEIGHT + POUR_CLEARANCE)
}

/// The seed of every pouring pose's IK, so that all demonstrations share one arm
/// configuration (elbow up, wrist turned over; found by a search over seeds for one that
/// reaches every `x` of the line and tilts to 115° there).
pub(super) fn seed() -> [f64; 7] {
    [90.0, 60.0, 0.0, -80.0, 0.0, -60.0, -90.0].map(|d: f64| d.to_radians())
}

/// The common start pose: cup A upright, its spout 0.15 m above the middle of the line's
/// pouring height, 0.1 m nearer the robot.
pub fn start_pose() -> Result<[f64; 7], String> {
    let s = spout_target(1.1) + DVec3::new(0.1, 0.0, 0.15);
    ik_chain(&[pour_pose(s, 0.0)], &seed()).map(|v| v[0])
}

/// IK along a chain of poses, each seeded from the last solution.
pub(super) fn ik_chain(poses: &[DAffine3], seed: &[f64; 7]) -> Result<Vec<[f64; 7]>, String> {
    let mut out = Vec::with_capacity(poses.len());
    let mut s = *seed;
    for (k, p) in poses.iter().enumerate() {
        s = ik_pose(p, &s).map_err(|(ep, eo)| {
            format!("pose {k} of a pouring motion is out of reach: IK residual {ep:.2e} m, {eo:.2e} rad")
        })?;
        out.push(s);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// The expert's demonstrations

/// The 12 demonstration states `(m, x)`, placed non-uniformly like the paper's: two
/// jittered rows along cup B's line (x ≈ 0.95 and 1.25 m), six amounts in each, so that
/// every amount has a neighbour at both ends of the line. A layout chosen before any
/// evaluation of the learned metric, from the in-process sweep recorded in
/// docs/results/pouring (a three-row layout blended worse in `m`).
pub fn demo_states() -> Vec<[f64; 2]> {
    vec![
        [0.045, 0.95],
        [0.11, 0.965],
        [0.175, 0.94],
        [0.24, 0.96],
        [0.31, 0.935],
        [0.375, 0.955],
        [0.05, 1.24],
        [0.115, 1.26],
        [0.18, 1.235],
        [0.245, 1.255],
        [0.305, 1.245],
        [0.37, 1.265],
    ]
}

/// Timing of a demonstration \[s\].
#[derive(Debug, Clone, Copy)]
pub(super) struct Timing {
    rest: f64,
    approach: f64,
    tilt: f64,
    hold: f64,
    untilt: f64,
    settle: f64,
}

impl Timing {
    fn for_amount(m: f64) -> Self {
        let tilt = 4.0 + 8.0 * (m / M_RANGE.1).clamp(0.0, 1.0);
        Self { rest: 0.5, approach: 4.0, tilt, hold: 3.0, untilt: 4.0, settle: 2.5 }
    }
    fn total(&self) -> f64 {
        self.rest + self.approach + self.tilt + self.hold + self.untilt + self.settle
    }
}

/// The demonstration's tilt at `t` for peak tilt `theta_max`.
pub(super) fn tilt_at(t: f64, tm: &Timing, theta_max: f64) -> f64 {
    let t1 = tm.rest + tm.approach;
    let t2 = t1 + tm.tilt;
    let t3 = t2 + tm.hold;
    let t4 = t3 + tm.untilt;
    if t <= t1 || t >= t4 {
        0.0
    } else if t <= t2 {
        theta_max * min_jerk((t - t1) / tm.tilt)
    } else if t <= t3 {
        theta_max
    } else {
        theta_max * (1.0 - min_jerk((t - t3) / tm.untilt))
    }
}

/// Sample rate of the demonstrations \[Hz\].
pub const DEMO_RATE: f64 = 200.0;

/// A demonstration at `x` with peak tilt `theta_max`, 200 Hz.
pub(super) fn demonstration_with(x: f64, m: f64, theta_max: f64) -> Result<Trajectory, String> {
    let tm = Timing::for_amount(m);
    let start = start_pose()?;
    let s = spout_target(x);
    let upright = ik_pose(&pour_pose(s, 0.0), &seed()).map_err(|(ep, eo)| {
        format!("the pouring pose over x = {x} is out of reach (IK residual {ep:.2e} m, {eo:.2e} rad)")
    })?;
    // The arm's pose as a function of the tilt: IK along a 0.1° grid from upright, each
    // step seeded from the last, interpolated between grid points. Tilting back retraces
    // the same poses, so the motion ends where it began.
    let step = 0.1f64.to_radians();
    let n = (theta_max / step).ceil().max(1.0) as usize;
    let grid: Vec<DAffine3> = (0..=n).map(|k| pour_pose(s, theta_max * k as f64 / n as f64)).collect();
    let chain = ik_chain(&grid, &upright)
        .map_err(|e| format!("tilting to {:.1}° over x = {x}: {e}", theta_max.to_degrees()))?;
    let at_tilt = |theta: f64| -> [f64; 7] {
        let u = (theta / theta_max * n as f64).clamp(0.0, n as f64);
        let k = (u.floor() as usize).min(n - 1);
        let f = u - k as f64;
        std::array::from_fn(|j| (1.0 - f) * chain[k][j] + f * chain[k + 1][j])
    };
    let samples = (tm.total() * DEMO_RATE).round() as usize + 1;
    let dt = tm.total() / (samples - 1) as f64;
    let t_pour = tm.rest + tm.approach;
    let mut rows: Vec<[f64; 7]> = Vec::with_capacity(samples);
    for k in 0..samples {
        let t = k as f64 * dt;
        if t < t_pour {
            let s = min_jerk(((t - tm.rest) / tm.approach).clamp(0.0, 1.0));
            rows.push(std::array::from_fn(|j| (1.0 - s) * start[j] + s * upright[j]));
        } else {
            rows.push(at_tilt(tilt_at(t, &tm, theta_max)));
        }
    }
    let times: Vec<f64> = (0..samples).map(|k| k as f64 * dt).collect();
    Trajectory::new(times, 7, rows.concat()).map_err(|e| e.to_string())
}

/// Simulates the world along a joint trajectory sampled at `traj`'s stamps (linear
/// interpolation, 1 kHz) with cup B still at `x`; returns where the corn ended.
pub fn pour_along(traj: &Trajectory, x: f64) -> Masses {
    let mut world = World::new(Scene::still(0.0, x), 0);
    let dt = 1e-3;
    let steps = (traj.duration() / dt).round() as usize;
    let mut q = [0.0; 7];
    for k in 0..=steps {
        traj.at(traj.times()[0] + k as f64 * dt, &mut q);
        world.step(dt, &q);
    }
    world.masses()
}

/// The expert's demonstration for `q = (m, x)` (see the module doc) with its peak tilt.
pub fn demonstration(q: &[f64]) -> Result<(Trajectory, f64), String> {
    let (m, x) = (q[0], q[1]);
    // Quasi-static first guess, then secant steps on the simulated pour.
    let mut th = tilt_holding(INITIAL_MASS - m);
    let poured = |th: f64| -> Result<(f64, Trajectory), String> {
        let d = demonstration_with(x, m, th)?;
        Ok((pour_along(&d, x).caught, d))
    };
    let (mut p, mut d) = poured(th)?;
    let mut prev: Option<(f64, f64)> = None;
    for _ in 0..8 {
        if (p - m).abs() < 1e-5 {
            break;
        }
        let next = match prev {
            Some((th0, p0)) if (p - p0).abs() > 1e-9 => th + (m - p) * (th - th0) / (p - p0),
            _ => th + (m - p) * 2.0, // about 0.5 kg/rad near the pouring tilts
        };
        prev = Some((th, p));
        th = next;
        (p, d) = poured(th)?;
    }
    if (p - m).abs() > 1e-4 {
        return Err(format!("the expert could not pour {m} kg at x = {x}: best {p} kg"));
    }
    Ok((d, th))
}

/// Writes the 12 demonstrations as CSVs (`t, A1 … A6` in rad) and `manifest.toml` into `dir`.
pub fn write_demos(dir: &Path) -> Result<Vec<std::path::PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let mut manifest = String::from(
        "# Pouring demonstrations for the LWR 4+, generated by `lwr-sim --write-pouring-demos` (crates/sim/src/tasks/pour/):\n\
         # a scripted expert pours m kg into cup B at table position x; q = [m, x].\n\
         # Build the model: reblend fit --demos config/pour/manifest.toml --basis 74 --task pour --out pour.json\n",
    );
    let mut written = Vec::new();
    for (k, q) in demo_states().iter().enumerate() {
        let (demo, theta) = demonstration(q)?;
        let name = format!("pour_{k:02}.csv");
        let path = dir.join(&name);
        crate::tasks::write_joint_csv(&path, &demo)?;
        manifest += &format!(
            "\n[[demo]]\n# peak tilt {:.2}°, {:.1} s\ncsv = \"{name}\"\nq = [{}, {}]\n",
            theta.to_degrees(),
            demo.duration(),
            q[0],
            q[1]
        );
        written.push(path);
    }
    let m = dir.join("manifest.toml");
    std::fs::write(&m, manifest).map_err(|e| format!("writing {}: {e}", m.display()))?;
    written.push(m);
    Ok(written)
}

// ---------------------------------------------------------------------------------------
// Executing a blend in-process (the fast path)
