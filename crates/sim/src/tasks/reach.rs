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
//! basis functions): from the home pose (0, 30, 0, −70, 0, 35, 0)°, still for a moment, up
//! to a via-point about [`VIA_HEIGHT`] above the target, down onto it without stopping at
//! the via-point, and still at the end; 10–14 s long nominally (longer for farther
//! targets). In joint space the motion is the convex blend `(1 − s₁) h + (s₁ − s₂) v + s₂ g`
//! of the home, via and goal poses with two overlapping minimum-jerk ramps `s₁ ≥ s₂`, so it
//! stays inside the joint limits the three poses keep, and its velocity profile has two humps.
//!
//! **Human variability** ([`Variation`], seeded: [`demonstrations`] with [`DEMO_SEED`] writes
//! config/reach/). A teacher who guides the arm by hand does not repeat a movement: each
//! demonstration draws its duration (×0.8–1.2 of the nominal), a time warp of its phase (the
//! peak velocity earlier than half-way, a longer deceleration, as a hand homing onto a spot
//! does), its rests, where the descent starts, its via-point (height 0.12 ± 0.02 m, ±15 mm
//! sideways), and where it ends: a few mm off the intended target (3 mm sd on the table, 1 mm
//! vertically: the flange rests on the table there, so its height is held by the contact).
//! Each entry is indexed by its **measured** outcome — the table position of its last pose's
//! forward kinematics, [`table_position`] — not by the target the teacher aimed at, as the
//! paper's kinesthetic entries were indexed by what they achieved. The magnitudes and why:
//! docs/decisions/0056.

use std::path::Path;

use glam::DVec3;

use reblend_lwr::kinematics::{self, forward, ik_position_within};
use reblend_maths::rng::Rng;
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
    goal_at(target(q)).map_err(|e| format!("table position {q:?}: {e}"))
}

/// Joint pose reaching the base-frame point `t` (see [`goal`]).
pub fn goal_at(t: DVec3) -> Result<[f64; 7], String> {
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
        .ok_or_else(|| format!("base-frame point {t} is out of reach within the joint limits"))
}

/// The table position `(x, y)` \[m\] under a base-frame point: the inverse of [`target`] on
/// the table plane (its height is dropped).
pub fn table_position(p: DVec3) -> [f64; 2] {
    [0.2 - p.x, 0.6 - p.y]
}

/// The table position a final joint pose reached: [`table_position`] of its flange's
/// forward kinematics — what a demonstration is indexed by.
pub fn reached(final_joints: &[f64; 7]) -> [f64; 2] {
    table_position(forward(final_joints).translation)
}

/// Nominal duration \[s\] of the demonstration to `q` (before a [`Variation`]'s speed).
pub fn duration(q: &[f64]) -> f64 {
    10.0 + 4.0 * ((q[0] - 0.6) / 0.4).clamp(0.0, 1.0)
}

/// Nominal height of the via-point above the target \[m\].
pub const VIA_HEIGHT: f64 = 0.12;

/// Seed of the human variability of the committed demonstrations (config/reach/).
pub const DEMO_SEED: u64 = 36;

/// How one demonstration departs from the intended movement (see the module doc; the
/// magnitudes [`Variation::draw`] uses are argued in docs/decisions/0056).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Variation {
    /// Duration ÷ the nominal [`duration`] (0.8–1.2 when drawn).
    pub speed: f64,
    /// Time warp `w(u) = u + k u (1 − u)` of the motion's phase `u ∈ [0, 1]`: `k > 0` moves
    /// the peak velocity earlier and lengthens the deceleration (0–0.5 when drawn; 0 is the
    /// symmetric minimum-jerk profile).
    pub skew: f64,
    /// Rest before the movement starts \[s\] (0.3–0.8 when drawn).
    pub rest_start: f64,
    /// Rest after it ends \[s\] (0.6–1.4 when drawn).
    pub rest_end: f64,
    /// Where in the motion the descent starts, a fraction of it (0.40–0.50 when drawn).
    pub descent_start: f64,
    /// Via-point offset from `VIA_HEIGHT` above the target \[m\] (base frame).
    pub via_offset: [f64; 3],
    /// Where the demonstration ends, from the intended target \[m\] (base frame).
    pub endpoint_offset: [f64; 3],
}

/// A draw of `N(0, sd²)` clamped to ±3 sd: no outlier a teacher would have repeated.
fn gauss(rng: &mut Rng, sd: f64) -> f64 {
    (sd * rng.normal()).clamp(-3.0 * sd, 3.0 * sd)
}

impl Variation {
    /// The intended movement, as a perfect teacher would give it.
    pub const NONE: Variation = Variation {
        speed: 1.0,
        skew: 0.0,
        rest_start: 0.5,
        rest_end: 1.0,
        descent_start: 0.45,
        via_offset: [0.0; 3],
        endpoint_offset: [0.0; 3],
    };

    /// One teacher's demonstration: speed ±20 % (uniform), a skew of 0–0.5, rests and the
    /// descent's start varied, the via-point 20 mm sd higher or lower and 15 mm sd sideways,
    /// the endpoint 3 mm sd off the target on the table and 1 mm sd vertically.
    pub fn draw(rng: &mut Rng) -> Self {
        Self {
            speed: rng.range(0.8, 1.2),
            skew: rng.range(0.0, 0.5),
            rest_start: rng.range(0.3, 0.8),
            rest_end: rng.range(0.6, 1.4),
            descent_start: rng.range(0.40, 0.50),
            via_offset: [gauss(rng, 0.015), gauss(rng, 0.015), gauss(rng, 0.02)],
            endpoint_offset: [gauss(rng, 0.003), gauss(rng, 0.003), gauss(rng, 0.001)],
        }
    }
}

/// Joint pose at the via-point `offset` from [`VIA_HEIGHT`] above the base-frame point `t`
/// (IK seeded from `goal`, so the arm comes down onto the target in the same configuration).
fn via_at(t: DVec3, goal: &[f64; 7], offset: [f64; 3]) -> Result<[f64; 7], String> {
    let p = t + DVec3::new(0.0, 0.0, VIA_HEIGHT) + DVec3::from_array(offset);
    let (v, err) = ik_position_within(p, goal, &ik_limits(), 1e-10, 2000);
    if err < 1e-8 { Ok(v) } else { Err(format!("the via-point {p} is out of reach ({err} m)")) }
}

/// Joint pose at the via-point [`VIA_HEIGHT`] above `q`'s target.
pub fn via(q: &[f64]) -> Result<[f64; 7], String> {
    via_at(target(q), &goal(q)?, [0.0; 3]).map_err(|e| format!("table position {q:?}: {e}"))
}

/// The intended demonstration to `q`, without human variability (see the module doc), 200 Hz.
pub fn demonstration(q: &[f64]) -> Result<Trajectory, String> {
    demonstration_with(q, &Variation::NONE)
}

/// The demonstration to `q` as `v` varies it, 200 Hz; its duration is a whole number of
/// 5 ms samples (so the CSV's times are exact).
pub fn demonstration_with(q: &[f64], v: &Variation) -> Result<Trajectory, String> {
    let t_goal = target(q) + DVec3::from_array(v.endpoint_offset);
    let g = goal_at(t_goal).map_err(|e| format!("table position {q:?}: {e}"))?;
    let via = via_at(t_goal, &g, v.via_offset).map_err(|e| format!("table position {q:?}: {e}"))?;
    let h = home();
    let span = duration(q) * v.speed - 1.5;
    let t_end = ((v.rest_start + span + v.rest_end) * 200.0).round() / 200.0;
    // Up to the via-point over the first 65 % of the motion, down from `descent_start` on.
    let (l1, a2) = (0.65, v.descent_start);
    let samples = (t_end * 200.0).round() as usize + 1;
    Trajectory::from_fn(0.0, t_end, samples, 7, |t, out| {
        let u = ((t - v.rest_start) / span).clamp(0.0, 1.0);
        let w = u + v.skew * u * (1.0 - u);
        let s1 = min_jerk((w / l1).clamp(0.0, 1.0));
        let s2 = min_jerk(((w - a2) / (1.0 - a2)).clamp(0.0, 1.0));
        for j in 0..7 {
            out[j] = (1.0 - s1) * h[j] + (s1 - s2) * via[j] + s2 * g[j];
        }
    })
    .map_err(|e| e.to_string())
}

/// One demonstration of the database: what the teacher aimed at, how the movement varied,
/// and the state it is indexed by.
pub struct Demo {
    /// The table position the teacher aimed at (a grid point).
    pub intended: [f64; 2],
    /// The table position it reached, [`reached`] of its last pose: its database state.
    pub q: [f64; 2],
    /// How it departed from the intended movement.
    pub variation: Variation,
    /// The joint trajectory.
    pub trajectory: Trajectory,
}

/// The 15 demonstrations on the paper's grid, each varied by a [`Variation`] drawn from
/// `seed` (one generator, in the grid's order) and indexed by its measured endpoint.
pub fn demonstrations(seed: u64) -> Result<Vec<Demo>, String> {
    let mut rng = Rng::new(seed);
    demo_states()
        .into_iter()
        .map(|intended| {
            let variation = Variation::draw(&mut rng);
            let trajectory = demonstration_with(&intended, &variation)?;
            let last: [f64; 7] = trajectory.sample(trajectory.len() - 1).try_into().map_err(|_| "7 joints")?;
            Ok(Demo { intended, q: reached(&last), variation, trajectory })
        })
        .collect()
}

/// The paper's reward `1 / exp‖g_π − g_des‖` of a final joint pose for table position `q`.
pub fn reward(q: &[f64], final_joints: &[f64; 7]) -> f64 {
    (-(forward(final_joints).translation - target(q)).length()).exp()
}

/// Final Cartesian error \[m\] of a final joint pose.
pub fn error(q: &[f64], final_joints: &[f64; 7]) -> f64 {
    (kinematics::forward(final_joints).translation - target(q)).length()
}

/// Writes the 15 demonstrations of [`demonstrations`]`(DEMO_SEED)` as CSVs (`t, A1 … A6` in
/// rad) and `manifest.toml` into `dir`, each indexed by the table position it reached.
pub fn write_demos(dir: &Path) -> Result<Vec<std::path::PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let mut manifest = format!(
        "# Reaching demonstrations for the LWR 4+, generated by `lwr-sim --write-reaching-demos`:\n\
         # position IK to table positions, 8-17 s joint trajectories through a via-point above the target, with a\n\
         # teacher's variability (speed, path, endpoint; seed {DEMO_SEED}, crates/sim/src/tasks/reach.rs). Each q is\n\
         # the table position the demonstration reached (forward kinematics of its last pose), not its grid target.\n\
         # Build the model: reblend fit --demos config/reach/manifest.toml --basis 30 --out reach.json\n",
    );
    let mut written = Vec::new();
    for (k, d) in demonstrations(DEMO_SEED)?.iter().enumerate() {
        let name = format!("reach_{k:02}.csv");
        let path = dir.join(&name);
        super::write_joint_csv(&path, &d.trajectory)?;
        let (q, i) = (d.q, d.intended);
        manifest +=
            &format!("\n[[demo]]\n# aimed at ({}, {})\ncsv = \"{name}\"\nq = [{:?}, {:?}]\n", i[0], i[1], q[0], q[1]);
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

    fn last(d: &Trajectory) -> [f64; 7] {
        d.sample(d.len() - 1).try_into().unwrap()
    }

    /// Within the joint limits less the margin, all the way.
    fn assert_within_limits(what: &str, d: &Trajectory) {
        for k in 0..d.len() {
            for (v, l) in d.sample(k).iter().zip(ik_limits()) {
                assert!(v.abs() <= l + 1e-12, "{what}: sample {k} at {v} rad beyond ±{l}");
            }
        }
    }

    #[test]
    fn every_intended_demonstration_ends_on_its_table_target() {
        for q in demo_states() {
            let d = demonstration(&q).unwrap();
            assert!(error(&q, &last(&d)) < 1e-8, "{q:?}: {}", error(&q, &last(&d)));
            assert!((reward(&q, &last(&d)) - 1.0).abs() < 1e-7);
            let first: [f64; 7] = d.sample(0).try_into().unwrap();
            assert!(first.iter().zip(home()).all(|(a, b)| (a - b).abs() < 1e-12));
            assert_within_limits(&format!("{q:?}"), &d);
            assert_eq!(d.duration(), duration(&q));
        }
    }

    #[test]
    fn demonstrations_vary_like_a_teachers_and_are_indexed_by_where_they_ended() {
        let demos = demonstrations(DEMO_SEED).unwrap();
        assert_eq!(demos.len(), 15);
        let mut durations = Vec::new();
        for d in &demos {
            let end = last(&d.trajectory);
            // Indexed by the measured outcome: FK of the last pose, not the grid target.
            let fk = forward(&end).translation;
            assert_eq!(d.q, table_position(fk));
            assert_eq!(d.q, reached(&end));
            let off = ((d.q[0] - d.intended[0]).powi(2) + (d.q[1] - d.intended[1]).powi(2)).sqrt();
            assert!(off > 1e-5 && off < 0.013, "{:?} ended {off} m from its target", d.intended);
            // The endpoint is where the variation put it, to the IK's tolerance.
            let want = target(&d.intended) + DVec3::from_array(d.variation.endpoint_offset);
            assert!((fk - want).length() < 1e-8);
            assert_within_limits(&format!("{:?}", d.intended), &d.trajectory);
            let first: [f64; 7] = d.trajectory.sample(0).try_into().unwrap();
            assert!(first.iter().zip(home()).all(|(a, b)| (a - b).abs() < 1e-12));
            assert!((d.variation.speed - 1.0).abs() <= 0.2 && d.variation.skew >= 0.0);
            durations.push(d.trajectory.duration() / duration(&d.intended));
        }
        let (lo, hi) = durations.iter().fold((f64::MAX, 0.0f64), |(l, h), &x| (l.min(x), h.max(x)));
        assert!(hi - lo > 0.15, "durations ÷ nominal spread only {lo}..{hi}");
        // Seeded: the same seed gives the same demonstrations, another seed others.
        let again = demonstrations(DEMO_SEED).unwrap();
        assert!(demos.iter().zip(&again).all(|(a, b)| a.q == b.q && a.trajectory == b.trajectory));
        let other = demonstrations(DEMO_SEED + 1).unwrap();
        assert!(demos.iter().zip(&other).all(|(a, b)| a.q != b.q && a.variation != b.variation));
    }

    /// config/reach/ is what `lwr-sim --write-reaching-demos` writes: the manifest's states
    /// are the generator's measured endpoints, and each CSV ends on that demonstration's
    /// last pose (to the CSV's 1e-9 rad).
    #[test]
    fn the_committed_demonstrations_are_the_generators() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/reach");
        let db = reblend_maths::db::TrajectoryDb::from_manifest(&dir.join("manifest.toml"), 30).unwrap();
        let demos = demonstrations(DEMO_SEED).unwrap();
        assert_eq!(db.len(), demos.len());
        for (k, (e, d)) in db.entries().iter().zip(&demos).enumerate() {
            assert_eq!(e.q, d.q.to_vec(), "entry {k}: regenerate with lwr-sim --write-reaching-demos config/reach");
            let csv = std::fs::read_to_string(dir.join(format!("reach_{k:02}.csv"))).unwrap();
            let row: Vec<f64> = csv.lines().last().unwrap().split(',').map(|v| v.trim().parse().unwrap()).collect();
            assert!((row[0] - d.trajectory.duration()).abs() < 1e-9, "entry {k}'s duration");
            for (a, b) in row[1..].iter().zip(last(&d.trajectory)) {
                assert!((a - b).abs() <= 5e-10, "entry {k}: {a} vs {b}");
            }
        }
    }
}
