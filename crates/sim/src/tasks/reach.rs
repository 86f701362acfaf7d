//! The reaching task of Sec. VI-B in simulation: joint-space demonstrations to table
//! positions, generated with the LWR 4+ kinematics (position IK plus minimum-jerk joint
//! trajectories), and the paper's reward on the final Cartesian position.
//!
//! **Table frame** (a choice; the paper does not give one): the paper's table positions
//! `q = (x, y) ∈ [0.6, 1.0] × [0.5, 0.7]` m map to the base-frame point
//! `(−(x − 0.2), −(y − 0.6), 0.2)` m in the S11 base frame of [`reblend_lwr::kinematics`]
//! — which is `(x − 0.2, y − 0.6, 0.2)` in the S7/S14/ROS frame (180° about z): 0.4–0.8 m in
//! front of the robot, ±0.1 m to the side, 0.2 m above its base, inside the 0.87 m reach,
//! on the side the home pose leans to.
//!
//! **Demonstrations like kinesthetic ones** (the paper's lasted up to 14 s, fitted with 30
//! basis functions): from the home pose (0, 30, 0, −70, 0, 35, 0)°, still for 0.5 s, up
//! to a via-point [`VIA_HEIGHT`] above the target, down onto it without stopping at the
//! via-point, and still for the last 1 s; 10–14 s long (longer for farther targets). In
//! joint space the motion is the convex blend `(1 − s₁) h + (s₁ − s₂) v + s₂ g` of the home,
//! via and goal poses with two overlapping minimum-jerk ramps `s₁ ≥ s₂`, so it stays
//! inside the joint limits the three poses keep, and its velocity profile has two humps.

use std::path::Path;

use glam::DVec3;

use reblend_lwr::kinematics::{self, forward, ik_position_within};
use reblend_maths::trajectory::{Trajectory, min_jerk};

pub use reblend_lwr::HOME_DEG;

/// The paper's 15 demonstration states.
pub fn demo_states() -> Vec<[f64; 2]> {
    [0.6, 0.7, 0.8, 0.9, 1.0].iter().flat_map(|&x| [0.5, 0.6, 0.7].map(move |y| [x, y])).collect()
}

/// Base-frame target \[m\] of table position `q`.
pub fn target(q: &[f64]) -> DVec3 {
    DVec3::new(-(q[0] - 0.2), -(q[1] - 0.6), 0.2)
}

/// Home pose \[rad\].
pub fn home() -> [f64; 7] {
    HOME_DEG.map(f64::to_radians)
}

/// Joint limits the IK keeps: the LWR 4+'s (facts §3.3) less a 5° margin \[rad\].
pub fn ik_limits() -> [f64; 7] {
    [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0].map(|d: f64| (d - 5.0).to_radians())
}

/// Joint goal for `q` by position IK within the joint limits (error below 1e-9 m), from
/// home and from a pose leaning toward the table; the valid solution nearest home wins.
pub fn goal(q: &[f64]) -> Result<[f64; 7], String> {
    let t = target(q);
    let lean = [0.0, 60.0, 0.0, -60.0, 0.0, 60.0, 0.0].map(|d: f64| d.to_radians());
    let h = home();
    [h, lean]
        .iter()
        .map(|seed| ik_position_within(t, seed, &ik_limits(), 1e-10, 2000))
        .filter(|(_, err)| *err < 1e-8)
        .min_by(|a, b| {
            let d = |g: &[f64; 7]| g.iter().zip(&h).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
            d(&a.0).total_cmp(&d(&b.0))
        })
        .map(|(g, _)| g)
        .ok_or_else(|| format!("table position {q:?} (base-frame {t}) is out of reach within the joint limits"))
}

/// Duration \[s\] of the demonstration to `q`.
pub fn duration(q: &[f64]) -> f64 {
    10.0 + 4.0 * ((q[0] - 0.6) / 0.4).clamp(0.0, 1.0)
}

/// Height of the via-point above the target \[m\].
pub const VIA_HEIGHT: f64 = 0.12;

/// Joint pose at the via-point above `q`'s target (IK seeded from the goal, so the arm
/// comes down onto the target in the same configuration).
pub fn via(q: &[f64]) -> Result<[f64; 7], String> {
    let t = target(q) + DVec3::new(0.0, 0.0, VIA_HEIGHT);
    let (v, err) = ik_position_within(t, &goal(q)?, &ik_limits(), 1e-10, 2000);
    if err < 1e-8 { Ok(v) } else { Err(format!("the via-point above {q:?} is out of reach ({err} m)")) }
}

/// The demonstration to `q` (see the module doc), 200 Hz.
pub fn demonstration(q: &[f64]) -> Result<Trajectory, String> {
    let (h, v, g, t_end) = (home(), via(q)?, goal(q)?, duration(q));
    let (rest_start, rest_end) = (0.5, 1.0);
    let span = t_end - rest_start - rest_end;
    // Up to the via-point over the first 65 % of the motion, down over the last 55 %.
    let (a1, l1) = (rest_start, 0.65 * span);
    let (a2, l2) = (rest_start + 0.45 * span, 0.55 * span);
    let samples = (t_end * 200.0).round() as usize + 1;
    Trajectory::from_fn(0.0, t_end, samples, 7, |t, out| {
        let s1 = min_jerk(((t - a1) / l1).clamp(0.0, 1.0));
        let s2 = min_jerk(((t - a2) / l2).clamp(0.0, 1.0));
        for j in 0..7 {
            out[j] = (1.0 - s1) * h[j] + (s1 - s2) * v[j] + s2 * g[j];
        }
    })
    .map_err(|e| e.to_string())
}

/// The paper's reward `1 / exp‖g_π − g_des‖` of a final joint pose for table position `q`.
pub fn reward(q: &[f64], final_joints: &[f64; 7]) -> f64 {
    (-(forward(final_joints).translation - target(q)).length()).exp()
}

/// Final Cartesian error \[m\] of a final joint pose.
pub fn error(q: &[f64], final_joints: &[f64; 7]) -> f64 {
    (kinematics::forward(final_joints).translation - target(q)).length()
}

/// Writes the 15 demonstrations as CSVs (`t, A1 … A6` in rad) and `manifest.toml` into `dir`.
pub fn write_demos(dir: &Path) -> Result<Vec<std::path::PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let mut manifest = String::from(
        "# Reaching demonstrations for the LWR 4+, generated by `lwr-sim --write-reaching-demos`:\n\
         # position IK to table positions, 10-14 s joint trajectories through a via-point above the target (crates/sim/src/tasks/reach.rs).\n\
         # Build the model: reblend fit --demos config/reach/manifest.toml --basis 30 --out reach.json\n",
    );
    let mut written = Vec::new();
    for (k, q) in demo_states().iter().enumerate() {
        let demo = demonstration(q)?;
        let name = format!("reach_{k:02}.csv");
        let path = dir.join(&name);
        super::write_joint_csv(&path, &demo)?;
        manifest += &format!("\n[[demo]]\ncsv = \"{name}\"\nq = [{}, {}]\n", q[0], q[1]);
        written.push(path);
    }
    let m = dir.join("manifest.toml");
    std::fs::write(&m, manifest).map_err(|e| format!("writing {}: {e}", m.display()))?;
    written.push(m);
    Ok(written)
}

/// The reaching task as a reward for learning and evaluation, the *kinematic shortcut*: at
/// a fixed `q` the blend weights are constant, so the pose an executed run settles to
/// (reblendd's Done waits for it) is `Σ w_i g_i` of the DMPs' goals; the reward is the
/// paper's `1/exp‖g_π − g_des‖` on its forward kinematics. `reblend learn --online` scores
/// the same roll-outs by executing them on lwr-sim; the two agree to the Done tolerance.
pub struct ReachTask {
    qs: Vec<f64>,
    finals: Vec<[f64; 7]>,
}

impl ReachTask {
    /// Takes each DMP's goal: the pose its roll-out settles to.
    pub fn new(db: &reblend_maths::db::TrajectoryDb) -> Result<Self, String> {
        if db.dofs() != 7 || db.state_dim() != 2 {
            return Err(format!(
                "the reaching task needs 7 DoF and 2-D states; the model has {} DoF, {}-D states",
                db.dofs(),
                db.state_dim()
            ));
        }
        let mut finals = Vec::with_capacity(db.len());
        for e in db.entries() {
            finals.push(e.dmp.goal().try_into().map_err(|_| "7 joints".to_string())?);
        }
        Ok(Self { qs: db.qs_flat(), finals })
    }

    /// The blended final pose for `weights`.
    pub fn final_pose(&self, weights: &[f64]) -> [f64; 7] {
        let mut p = [0.0; 7];
        for (w, f) in weights.iter().zip(&self.finals) {
            for j in 0..7 {
                p[j] += w * f[j];
            }
        }
        p
    }
}

impl reblend_maths::learn::power::Task for ReachTask {
    fn state_dim(&self) -> usize {
        2
    }
    fn database_states(&self) -> &[f64] {
        &self.qs
    }
    fn reward_with_weights(&mut self, q: &[f64], weights: &[f64]) -> f64 {
        reward(q, &self.final_pose(weights))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_demonstration_ends_on_its_table_target() {
        for q in demo_states() {
            let d = demonstration(&q).unwrap();
            let last: [f64; 7] = d.sample(d.len() - 1).try_into().unwrap();
            assert!(error(&q, &last) < 1e-8, "{q:?}: {}", error(&q, &last));
            assert!((reward(&q, &last) - 1.0).abs() < 1e-7);
            let first: [f64; 7] = d.sample(0).try_into().unwrap();
            assert!(first.iter().zip(home()).all(|(a, b)| (a - b).abs() < 1e-12));
            // A valid pose all the way: within the joint limits less the margin.
            for k in 0..d.len() {
                for (v, l) in d.sample(k).iter().zip(ik_limits()) {
                    assert!(v.abs() <= l + 1e-12, "{q:?}: sample {k} at {} rad beyond ±{l}", v);
                }
            }
        }
    }
}
