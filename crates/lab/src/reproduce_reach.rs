//! `reblend reproduce reaching`: the reaching experiment of Sec. VI-B end to end, executed
//! on the simulated LWR 4+ through reblendd.
//!
//! 1. The 15 demonstrations (`reblend_sim::tasks::reach`, the generator of config/reach/),
//!    fitted with 30 basis functions; the initial metrics MDS and least squares.
//! 2. Three disjoint seeded sets of table positions: learning-state candidates, a
//!    validation set, and the held-out set that is reported. Every choice — the
//!    initialisation, σ, the learning states (one, as in the paper, or several whose mean
//!    reward is learned) — is made on the validation set with the kinematic shortcut
//!    (`ReachTask`, the pose a run settles to); nothing is tuned on the held-out states.
//! 3. PoWER with the chosen settings, twice on the same seed: offline (shortcut) and online,
//!    every roll-out executed on lwr-sim (lockstep) through reblendd.
//! 4. The held-out evaluation, executed: the online-learned metric against the nearest
//!    neighbour and baselines tuned on the validation set as carefully as the method
//!    ([`crate::baselines`]: the identity, the MDS and the least-squares initial metric at
//!    their best `α_m`, a diagonal metric), each executed at every state; the kinematic
//!    error of the same metric beside each executed one.
//!
//! The demonstrations are a teacher's, not perfect ([`reach::demonstrations`]); every
//! executed roll-out gives the daemon the target as a camera sees it (the true state plus
//! seeded Gaussian noise, `--camera-noise-mm`), while its error is measured to the true one.
//!
//! Every execution of steps 3 and 4 is written to `executions.jsonl` in the output
//! directory as it ends, so a run stopped by Ctrl-C or a fault keeps what it measured.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use reblend_maths::db::TrajectoryDb;
use reblend_maths::learn::init::{self, InitMethod};
use reblend_maths::learn::power::{MeanOver, Observer, PowerConfig, RolloutRecord, UpdateRecord, power_observed};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_maths::rng::Rng;
use reblend_sim::tasks::reach::{self, ReachTask};

use crate::baselines::Validation;
use crate::reach_report::{Candidate, Curve, DemoRow, Method, Results, StateRow, fmt_states, stats, write_outputs};
use crate::robot_task::{JsonLines, RobotReach};

/// The table: `[0.6, 1.0] × [0.5, 0.7]` m.
const TABLE: [[f64; 2]; 2] = [[0.6, 1.0], [0.5, 0.7]];
/// Roll-outs per update (the paper's 5).
const ROLLOUTS: usize = 5;
/// The σ candidates.
const SIGMAS: [f64; 4] = [0.3, 0.6, 1.0, 2.0];
/// Learning-state candidates.
pub(crate) const Q_RL_CANDIDATES: usize = 8;
/// Validation states.
pub(crate) const VALIDATION: usize = 200;
/// Seed of the learning runs.
const SEED: u64 = 1;
/// Every execution, one JSON line each, in the output directory (in execution order, as
/// each batch ends).
const EXECUTIONS_LOG: &str = "executions.jsonl";
/// Held-out states whose executions go to the robots together (and are logged as they end).
const HELD_OUT_BATCH: usize = 10;
/// Seed of the camera's noise.
pub(crate) const CAMERA_SEED: u64 = 4242;
/// Seeds of the learning-state candidates, the validation and the held-out states.
pub(crate) const STATE_SEEDS: [u64; 3] = [7, 2024, 2015];

/// Settings of `reblend reproduce reaching`.
pub struct ReachSettings {
    /// Output directory.
    pub out_dir: PathBuf,
    /// Held-out states.
    pub held_out: usize,
    /// PoWER updates.
    pub updates: usize,
    /// Robot link of the session.
    pub link: reblend_config::LinkKind,
    /// Most learning states one candidate learns at (1: the paper's single state).
    pub max_learning_states: usize,
    /// Standard deviation of the camera's noise on the target, per coordinate \[mm\] (0: exact).
    pub camera_noise_mm: f64,
    /// Robots the executions run on at once ([`crate::pool`]); the results do not depend on it.
    pub robots: usize,
}

/// `n` seeded uniform table positions.
pub fn table_states(seed: u64, n: usize) -> Vec<[f64; 2]> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| [rng.range(TABLE[0][0], TABLE[0][1]), rng.range(TABLE[1][0], TABLE[1][1])]).collect()
}

/// Kinematic final error \[m\] of `metric`, `alpha_m` at `q`.
fn kinematic(task: &ReachTask, qs: &[f64], q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
    let mut w = vec![0.0; qs.len() / 2];
    metric.weights(q, qs, alpha_m, &mut w);
    reach::error(q, &task.final_pose(&w))
}

/// Kinematic final error \[m\] to `q`'s target of the blend `metric`, `alpha_m` computes
/// for the state `seen` (as the camera saw `q`).
fn kinematic_seen(task: &ReachTask, qs: &[f64], q: &[f64], seen: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
    let mut w = vec![0.0; qs.len() / 2];
    metric.weights(seen, qs, alpha_m, &mut w);
    reach::error(q, &task.final_pose(&w))
}

/// PoWER at one learning state, or at several through [`MeanOver`].
fn learn_at(
    task: &mut dyn reblend_maths::learn::power::Task,
    states: &[[f64; 2]],
    init: &Metric,
    cfg: &PowerConfig,
    observer: &mut dyn Observer,
) -> Result<reblend_maths::learn::power::PowerResult> {
    if let [q] = states {
        return Ok(power_observed(task, q, init, 1.0, cfg, observer)?);
    }
    let mut mean = MeanOver { inner: task, states: states.iter().map(|q| q.to_vec()).collect() };
    Ok(power_observed(&mut mean, &states[0], init, 1.0, cfg, observer)?)
}

struct Curves {
    rollouts: Vec<RolloutRecord>,
}

impl Observer for Curves {
    fn rollout(&mut self, r: &RolloutRecord) {
        self.rollouts.push(r.clone());
    }
}

struct OnlineProgress {
    rollouts: Vec<RolloutRecord>,
    total: usize,
}

impl Observer for OnlineProgress {
    fn rollout(&mut self, r: &RolloutRecord) {
        self.rollouts.push(r.clone());
    }
    fn update(&mut self, r: &UpdateRecord, _: &Metric, _: f64) {
        println!(
            "    online update {:>2}/{}: mean reward {:.5} (final error {:.2} mm)",
            r.update,
            self.total,
            r.mean_reward,
            -1e3 * r.mean_reward.ln()
        );
    }
}

fn write_rollouts(path: &std::path::Path, rows: &[RolloutRecord]) -> Result<()> {
    let mut s = String::from("update,rollout,z11,z12,z22,log_alpha_m,reward,final_error_mm\n");
    for r in rows {
        let theta: Vec<String> = r.theta.iter().map(|t| t.to_string()).collect();
        let _ = writeln!(s, "{},{},{},{},{}", r.update, r.rollout, theta.join(","), r.reward, -1e3 * r.reward.ln());
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

pub fn run(a: ReachSettings) -> Result<()> {
    if a.held_out < 2 || a.updates == 0 {
        bail!("--held-out must be at least 2 and --updates at least 1");
    }
    crate::pool::check_robots(a.robots)?;
    if !(1..=Q_RL_CANDIDATES).contains(&a.max_learning_states) {
        bail!("--max-learning-states must be 1 to {Q_RL_CANDIDATES}");
    }
    if !(a.camera_noise_mm.is_finite() && (0.0..=50.0).contains(&a.camera_noise_mm)) {
        bail!("--camera-noise-mm must be 0 to 50, got {}", a.camera_noise_mm);
    }
    let t0 = Instant::now();
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("creating {}", a.out_dir.display()))?;

    println!(
        "1/5 demonstrations: 15 IK reaches through a via-point with a teacher's variability (seed {}), fitted with 30 basis functions",
        reach::DEMO_SEED
    );
    let (db, demos) = fit_demonstrations()?;
    let qs = db.qs_flat();
    let task = ReachTask::new(&db).map_err(|e| anyhow::anyhow!(e))?;
    let d = init::distance_matrix(&db, 1001)?;
    let qm = init::states(&db);
    let inits = [(InitMethod::Mds, init::mds(&d, &qm)?), (InitMethod::Lsq, init::lsq(&d, &qm)?)];

    let q_rl_candidates = table_states(STATE_SEEDS[0], Q_RL_CANDIDATES);
    let validation = table_states(STATE_SEEDS[1], VALIDATION);
    let held_out = table_states(STATE_SEEDS[2], a.held_out);
    let sets = learning_sets(&q_rl_candidates, a.max_learning_states);
    println!(
        "2/5 choosing the initialisation, σ and the learning states on {VALIDATION} validation states ({} candidates, kinematic shortcut), and tuning the baselines there",
        inits.len() * SIGMAS.len() * sets.len()
    );
    let cfg =
        PowerConfig { updates: a.updates, rollouts: ROLLOUTS, n_best: 8, sigma: 1.0, learn_alpha: true, seed: SEED };
    let shortcut = Shortcut { db: &db, task: &task, qs: &qs, validation: &validation };
    let (candidates, chosen) = choose(&shortcut, &inits, &sets, cfg)?;
    let c = &candidates[chosen];
    let (sigma, q_rl) = (c.sigma, c.q_rl.clone());
    let init_metric = inits.iter().find(|(m, _)| *m == c.init).map(|(_, m)| m.clone()).context("init")?;
    println!(
        "    chosen: {:?} initialisation, σ = {sigma}, learning at {}: validation error {:.2} ± {:.2} mm",
        c.init,
        fmt_states(&q_rl),
        c.validation.mean_mm,
        c.validation.sd_mm
    );
    let baselines = tune_baselines(&shortcut, &inits, &held_out)?;

    println!(
        "3/5 learning: offline (kinematic shortcut), then online on lwr-sim through reblendd, same seed ({} executions per roll-out, camera noise {} mm)",
        q_rl.len(),
        a.camera_noise_mm
    );
    let (mut rig, learning) = learn(&a, &db, &q_rl, &init_metric, PowerConfig { sigma, ..cfg })?;

    let methods = eval_methods(&learning, &baselines);
    println!(
        "4/5 the held-out evaluation, executed: {} states × {} methods on lwr-sim through reblendd",
        held_out.len(),
        methods.len()
    );
    let (rows, execution_wall_s) = evaluate_held_out(&mut rig.robot, &shortcut, &held_out, &methods)?;
    let executed = finish(rig, &rows, &methods);

    println!("5/5 tables and figures");
    let identity = Metric::identity(2);
    let strawmen = vec![
        ("identity, α_m = 1", stats(&mean_on(&held_out, &|q| shortcut.error(q, &identity, 1.0)))),
        ("chosen initial metric, α_m = 1", stats(&mean_on(&held_out, &|q| shortcut.error(q, &init_metric, 1.0)))),
    ];
    let results = Results {
        demonstrations: demos.len(),
        demos,
        basis: 30,
        camera_noise_mm: a.camera_noise_mm,
        updates: a.updates,
        rollouts: ROLLOUTS,
        n_best: cfg.n_best,
        seed: SEED,
        candidates,
        chosen,
        baselines: baselines.iter().map(|b| b.row()).collect(),
        strawmen,
        curve: learning.curve,
        curve_max_abs_difference: learning.curve_max,
        learned_m: learning.metric.m_rows(),
        learned_alpha_m: learning.alpha_m,
        learned_m_normalised: learning.normalised,
        nearest_over_learned: executed.methods[1].executed.mean_mm / executed.methods[0].executed.mean_mm,
        methods: executed.methods,
        held_out: rows,
        executions: executed.executions,
        retried: executed.retried,
        limited_ticks: executed.limited_ticks,
        execution_wall_s,
        sim_summary: executed.sim_summary,
        seconds: t0.elapsed().as_secs_f64(),
    };
    let states =
        [("q_rl_candidate", &q_rl_candidates[..]), ("validation", &validation[..]), ("held_out", &held_out[..])];
    write_outputs(&a, &results, &states)
}

/// The 15 demonstrations of [`reach::demonstrations`] (the generator of config/reach/),
/// each indexed by the table position it reached, fitted with 30 basis functions.
fn fit_demonstrations() -> Result<(TrajectoryDb, Vec<DemoRow>)> {
    let demos = reach::demonstrations(reach::DEMO_SEED).map_err(|e| anyhow::anyhow!(e))?;
    let db = TrajectoryDb::fit(&demos.iter().map(|d| (d.q.to_vec(), d.trajectory.clone())).collect::<Vec<_>>(), 30)?;
    let rows = demos
        .iter()
        .map(|d| DemoRow {
            intended: d.intended,
            q: d.q,
            seconds: d.trajectory.duration(),
            speed: d.variation.speed,
            skew: d.variation.skew,
            via_offset_mm: d.variation.via_offset.map(|v| 1e3 * v),
            endpoint_offset_mm: d.variation.endpoint_offset.map(|v| 1e3 * v),
        })
        .collect();
    Ok((db, rows))
}

/// The errors of `f` at each of `states`.
pub(crate) fn mean_on(states: &[[f64; 2]], f: &dyn Fn(&[f64]) -> f64) -> Vec<f64> {
    states.iter().map(|q| f(q)).collect()
}

/// Learning-state sets: each candidate alone, and the first k of them together.
fn learning_sets(q_rl_candidates: &[[f64; 2]], max_learning_states: usize) -> Vec<Vec<[f64; 2]>> {
    let mut sets: Vec<Vec<[f64; 2]>> = q_rl_candidates.iter().map(|q| vec![*q]).collect();
    for k in 2..=max_learning_states {
        sets.push(q_rl_candidates[..k].to_vec());
    }
    sets
}

/// The kinematic shortcut every choice is made with, and the validation states.
pub(crate) struct Shortcut<'a> {
    pub(crate) db: &'a TrajectoryDb,
    pub(crate) task: &'a ReachTask,
    pub(crate) qs: &'a [f64],
    pub(crate) validation: &'a [[f64; 2]],
}

impl Shortcut<'_> {
    /// Kinematic final error \[m\] of `metric`, `alpha_m` at `q`.
    pub(crate) fn error(&self, q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        kinematic(self.task, self.qs, q, metric, alpha_m)
    }
}

/// Step 2: every initialisation × σ × learning states learned with the kinematic shortcut
/// and validated; the candidates and the index of the best.
fn choose(
    sc: &Shortcut,
    inits: &[(InitMethod, Metric)],
    sets: &[Vec<[f64; 2]>],
    cfg: PowerConfig,
) -> Result<(Vec<Candidate>, usize)> {
    let mut candidates = Vec::new();
    let mut best: Option<(f64, usize, Metric, f64)> = None;
    for (init_method, init_metric) in inits {
        for &sigma in &SIGMAS {
            for q_rl in sets {
                let mut t = ReachTask::new(sc.db).map_err(|e| anyhow::anyhow!(e))?;
                let r = learn_at(
                    &mut t,
                    q_rl,
                    init_metric,
                    &PowerConfig { sigma, ..cfg },
                    &mut Curves { rollouts: Vec::new() },
                )?;
                let errs = mean_on(sc.validation, &|q| sc.error(q, &r.metric, r.alpha_m));
                let s = stats(&errs);
                if best.as_ref().is_none_or(|b| s.mean_mm < b.0) {
                    best = Some((s.mean_mm, candidates.len(), r.metric.clone(), r.alpha_m));
                }
                candidates.push(Candidate { init: *init_method, sigma, q_rl: q_rl.clone(), validation: s });
            }
        }
    }
    let (_, chosen, _, _) = best.context("no candidate")?;
    Ok((candidates, chosen))
}

/// The baselines of [`crate::baselines`], tuned on the validation set with the kinematic
/// shortcut (mean final error): the identity, MDS and least squares at their best `α_m`,
/// and the diagonal metric. The held-out states only go into the [`Validation`]'s check
/// that none of them is a validation state; the tuners never see them.
fn tune_baselines(
    sc: &Shortcut,
    inits: &[(InitMethod, Metric)],
    held_out: &[[f64; 2]],
) -> Result<Vec<crate::baselines::Tuned>> {
    let validation = Validation::new(
        sc.validation.iter().map(|q| q.to_vec()).collect(),
        &held_out.iter().map(|q| q.to_vec()).collect::<Vec<_>>(),
    )?;
    let named: Vec<(&'static str, &Metric)> = inits
        .iter()
        .map(|(k, m)| (if *k == InitMethod::Mds { "initial MDS, tuned α_m" } else { "initial LSQ, tuned α_m" }, m))
        .collect();
    let (task, qs) = (sc.task, sc.qs);
    let tuned = crate::baselines::tune_all(&named, qs, &validation, &mut |q, m, a| kinematic(task, qs, q, m, a))?;
    for t in &tuned {
        println!(
            "    {}: α_m M = {}, validation error {:.2} mm ({} evaluations)",
            t.name,
            crate::reproduce::fmt_2x2(&t.scaled_m(), 1),
            1e3 * t.validation_loss,
            t.evaluations
        );
    }
    Ok(tuned)
}

/// The robots of steps 3 and 4 (their pool ends before their working directory goes).
struct Rig {
    robot: RobotReach,
    /// The sessions' working directory, removed at the end.
    work: PathBuf,
}

/// Step 3's outcome: the online-learned metric and both reward curves.
struct Learning {
    metric: Metric,
    alpha_m: f64,
    /// `α_m M / (α_m M)_11`.
    normalised: Vec<Vec<f64>>,
    curve: Vec<Curve>,
    /// Largest |offline − online| over the curve.
    curve_max: f64,
}

/// Step 3: PoWER offline (shortcut), then online on lwr-sim through reblendd with the same
/// settings; the roll-outs and the learned model written.
fn learn(
    a: &ReachSettings,
    db: &TrajectoryDb,
    q_rl: &[[f64; 2]],
    init_metric: &Metric,
    learn_cfg: PowerConfig,
) -> Result<(Rig, Learning)> {
    let mut offline_obs = Curves { rollouts: Vec::new() };
    let mut t = ReachTask::new(db).map_err(|e| anyhow::anyhow!(e))?;
    let offline = learn_at(&mut t, q_rl, init_metric, &learn_cfg, &mut offline_obs)?;
    write_rollouts(&a.out_dir.join("rollouts_offline.csv"), &offline_obs.rollouts)?;

    let mut model = Model::new(db.clone(), Some("reach".into()));
    model.metric = init_metric.clone();
    model.alpha_m = 1.0;
    let mut rig = start_robot(a, &model)?;
    let mut online_obs = OnlineProgress { rollouts: Vec::new(), total: a.updates };
    let online = learn_at(&mut rig.robot, q_rl, init_metric, &learn_cfg, &mut online_obs)?;
    write_rollouts(&a.out_dir.join("rollouts_online.csv"), &online_obs.rollouts)?;
    let (curve, curve_max) = curves(&offline, &online, a.updates);
    let (learned, learned_alpha) = (online.metric.clone(), online.alpha_m);
    let mut learned_model = model.clone();
    learned_model.initial_metric = Some(init_metric.clone());
    learned_model.metric = learned.clone();
    learned_model.alpha_m = learned_alpha;
    learned_model.save(&a.out_dir.join("model.json"))?;
    let normalised = crate::robot_task::normalised_m(&learned);
    println!("    {}", crate::robot_task::learned_metric_line(&learned, learned_alpha));
    Ok((rig, Learning { metric: learned, alpha_m: learned_alpha, normalised, curve, curve_max }))
}

/// `a.robots` pairs of lwr-sim and reblendd started on `model` (the initial metric), the
/// Ctrl-C handler (it stops every arm), and the task logging to [`EXECUTIONS_LOG`] in the
/// learning phase.
fn start_robot(a: &ReachSettings, model: &Model) -> Result<Rig> {
    let work = std::env::temp_dir().join(format!("reblend-reproduce-reaching-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let model_path = work.join("initial.json");
    model.save(&model_path)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
    }
    let spec = crate::pool::PoolSpec {
        robots: a.robots,
        work: &work,
        instance_base: &format!("reproduce-{}", std::process::id()),
        model_path: &model_path,
        model,
        link: a.link,
        sim_args: &|_| Vec::new(),
        tune: &|_| {},
        alpha_s: None,
    };
    let pool = crate::pool::RobotPool::start(&spec, stop)?;
    println!("    on {} robot(s) (reblendd + lwr-sim each)", pool.robots());
    let mut robot = RobotReach::new(pool, model.db.qs_flat()).with_camera(1e-3 * a.camera_noise_mm, CAMERA_SEED)?;
    let log = JsonLines::create(a.out_dir.join(EXECUTIONS_LOG), ("execution", "executions"))?;
    (robot.log, robot.phase) = (Some(log), "learning");
    Ok(Rig { robot, work })
}

/// The offline and online reward curves side by side and their largest difference, printed.
fn curves(
    offline: &reblend_maths::learn::power::PowerResult,
    online: &reblend_maths::learn::power::PowerResult,
    updates: usize,
) -> (Vec<Curve>, f64) {
    let mut curve = vec![Curve { update: 0, offline: offline.initial_reward, online: online.initial_reward }];
    for (f, n) in offline.history.iter().zip(&online.history) {
        curve.push(Curve { update: f.update, offline: f.mean_reward, online: n.mean_reward });
    }
    let curve_max = curve.iter().map(|c| (c.offline - c.online).abs()).fold(0.0, f64::max);
    println!(
        "    reward curves: offline {:.5} → {:.5}, online {:.5} → {:.5}; largest difference over the updates {curve_max:.2e}",
        curve[0].offline, curve[updates].offline, curve[0].online, curve[updates].online
    );
    (curve, curve_max)
}

/// A method of the held-out evaluation: a metric and its `α_m`, or the nearest neighbour.
pub(crate) struct EvalMethod {
    pub(crate) name: &'static str,
    /// None: the nearest neighbour.
    pub(crate) metric: Option<(Metric, f64)>,
}

/// The held-out methods, in the order of [`StateRow`]'s errors: the learned metric, the
/// nearest neighbour, then the tuned baselines.
fn eval_methods(learning: &Learning, baselines: &[crate::baselines::Tuned]) -> Vec<EvalMethod> {
    let mut m = vec![
        EvalMethod { name: "learned (online)", metric: Some((learning.metric.clone(), learning.alpha_m)) },
        EvalMethod { name: "nearest neighbour", metric: None },
    ];
    m.extend(baselines.iter().map(|b| EvalMethod { name: b.name, metric: Some((b.metric.clone(), b.alpha_m)) }));
    m
}

/// Step 4: every held-out state executed with each of `methods` (the daemon given the
/// target as the camera saw it), the kinematic error of the same metric beside — at the
/// true state and at the one the camera reported; the rows and the seconds it took. The
/// executions go to the robots in batches of [`HELD_OUT_BATCH`] states (all their methods),
/// in the order a single robot would run them.
fn evaluate_held_out(
    robot: &mut RobotReach,
    sc: &Shortcut,
    held_out: &[[f64; 2]],
    methods: &[EvalMethod],
) -> Result<(Vec<StateRow>, f64)> {
    robot.phase = "held-out";
    let nearest = (Metric::identity(2), 1e10);
    let exec_t0 = Instant::now();
    let mut rows = Vec::new();
    for (c, chunk) in held_out.chunks(HELD_OUT_BATCH).enumerate() {
        let batch: Vec<crate::robot_task::ReachItem<'_>> = chunk
            .iter()
            .flat_map(|q| methods.iter().map(move |m| (&q[..], m.metric.as_ref().map(|(m, a)| (m, *a)))))
            .collect();
        let errors = robot.errors(&batch);
        if let Some(why) = robot.failed() {
            bail!("{why}");
        }
        for (i, q) in chunk.iter().enumerate() {
            let k = c * HELD_OUT_BATCH + i;
            let mut row = StateRow { q: *q, ..Default::default() };
            for (j, m) in methods.iter().enumerate() {
                let at = i * methods.len() + j;
                let (metric, alpha) = m.metric.as_ref().map_or((&nearest.0, nearest.1), |(m, a)| (m, *a));
                let seen = [robot.seen[at][0], robot.seen[at][1]];
                row.executed_m.push(errors[at]);
                row.kinematic_m.push(sc.error(q, metric, alpha));
                row.kinematic_seen_m.push(kinematic_seen(sc.task, sc.qs, q, &seen, metric, alpha));
                row.q_seen.push(seen);
            }
            if (k + 1).is_multiple_of(10) || k + 1 == held_out.len() {
                println!(
                    "    {:>3}/{} states, {:.0} s: learned {:.2} mm, nearest neighbour {:.2} mm at ({:.3}, {:.3})",
                    k + 1,
                    held_out.len(),
                    exec_t0.elapsed().as_secs_f64(),
                    1e3 * row.executed_m[0],
                    1e3 * row.executed_m[1],
                    q[0],
                    q[1]
                );
            }
            rows.push(row);
        }
    }
    Ok((rows, exec_t0.elapsed().as_secs_f64()))
}

/// Each method's executed and kinematic errors over the held-out rows.
fn method_stats(rows: &[StateRow], methods: &[EvalMethod]) -> Vec<Method> {
    methods
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let col = |f: fn(&StateRow) -> &Vec<f64>| rows.iter().map(|r| f(r)[i]).collect::<Vec<f64>>();
            let (ex, ki, seen) = (col(|r| &r.executed_m), col(|r| &r.kinematic_m), col(|r| &r.kinematic_seen_m));
            let diffs: Vec<f64> = ex.iter().zip(&ki).map(|(e, k)| 1e3 * (e - k)).collect();
            let robot = ex.iter().zip(&seen).map(|(e, k)| 1e3 * (e - k).abs()).fold(0.0, f64::max);
            Method {
                name: m.name,
                executed: stats(&ex),
                kinematic: stats(&ki),
                kinematic_seen: stats(&seen),
                max_abs_difference_mm: diffs.iter().map(|d| d.abs()).fold(0.0, f64::max),
                mean_difference_mm: diffs.iter().sum::<f64>() / diffs.len().max(1) as f64,
                max_abs_robot_mm: robot,
            }
        })
        .collect()
}

/// What the executions added up to, the methods' errors, and lwr-sim's summary.
struct Executed {
    executions: usize,
    retried: Vec<String>,
    limited_ticks: u64,
    methods: Vec<Method>,
    sim_summary: String,
}

/// The executions' totals and the methods' errors over `rows`; then the robots ended and
/// their working directory removed.
fn finish(rig: Rig, rows: &[StateRow], methods: &[EvalMethod]) -> Executed {
    let executions = rig.robot.executions.len();
    let retried = rig.robot.retried.clone();
    let limited_ticks: u64 = rig.robot.executions.iter().map(|e| e.limited_ticks).sum();
    let methods = method_stats(rows, methods);
    let sim_summary = crate::pool::summaries(rig.robot.finish());
    let _ = std::fs::remove_dir_all(&rig.work);
    Executed { executions, retried, limited_ticks, methods, sim_summary }
}
