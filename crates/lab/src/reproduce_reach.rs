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
//!    neighbour, the identity and the initial metric, each executed at every state; the
//!    kinematic error of the same metric beside each executed one.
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

use crate::reach_report::{Candidate, Curve, Method, Results, StateRow, Stats, fmt_states, stats, write_outputs};
use crate::robot_task::{JsonLines, RobotReach};
use crate::session::RobotSession;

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
/// Every execution, one JSON line each as it ends, in the output directory.
const EXECUTIONS_LOG: &str = "executions.jsonl";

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

fn kinematic_nearest(task: &ReachTask, qs: &[f64], q: &[f64]) -> f64 {
    kinematic(task, qs, q, &Metric::identity(2), 1e10)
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
    if a.held_out < 10 || a.updates == 0 {
        bail!("--held-out must be at least 10 and --updates at least 1");
    }
    if !(1..=Q_RL_CANDIDATES).contains(&a.max_learning_states) {
        bail!("--max-learning-states must be 1 to {Q_RL_CANDIDATES}");
    }
    let t0 = Instant::now();
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("creating {}", a.out_dir.display()))?;

    println!("1/5 demonstrations: 15 IK reaches through a via-point, 10-14 s, fitted with 30 basis functions");
    let (db, demonstrations) = fit_demonstrations()?;
    let qs = db.qs_flat();
    let task = ReachTask::new(&db).map_err(|e| anyhow::anyhow!(e))?;
    let d = init::distance_matrix(&db, 1001)?;
    let qm = init::states(&db);
    let inits = [(InitMethod::Mds, init::mds(&d, &qm)?), (InitMethod::Lsq, init::lsq(&d, &qm)?)];

    let q_rl_candidates = table_states(7, Q_RL_CANDIDATES);
    let validation = table_states(2024, VALIDATION);
    let held_out = table_states(2015, a.held_out);
    let sets = learning_sets(&q_rl_candidates, a.max_learning_states);
    println!(
        "2/5 choosing the initialisation, σ and the learning states on {VALIDATION} validation states ({} candidates, kinematic shortcut)",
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
    let (tuned_alpha, tuned_val) = tuned_identity(&shortcut)?;

    println!(
        "3/5 learning: offline (kinematic shortcut), then online on lwr-sim through reblendd, same seed ({} executions per roll-out)",
        q_rl.len()
    );
    let (mut rig, learning) = learn(&a, &db, &q_rl, &init_metric, PowerConfig { sigma, ..cfg })?;

    println!(
        "4/5 the held-out evaluation, executed: {} states × 4 methods on lwr-sim through reblendd",
        held_out.len()
    );
    let (rows, execution_wall_s) = evaluate_held_out(&mut rig.robot, &shortcut, &held_out, &learning, &init_metric)?;
    let executed = finish(rig, &rows);

    println!("5/5 tables and figures");
    let results = Results {
        demonstrations,
        basis: 30,
        demo_seconds: [reach::duration(&[0.6, 0.5]), reach::duration(&[1.0, 0.5])],
        updates: a.updates,
        rollouts: ROLLOUTS,
        n_best: cfg.n_best,
        seed: SEED,
        candidates,
        chosen,
        tuned_identity_alpha: tuned_alpha,
        tuned_identity_validation: tuned_val,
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

/// The 15 demonstrations fitted with 30 basis functions, and how many there are.
fn fit_demonstrations() -> Result<(TrajectoryDb, usize)> {
    let demos = reach::demo_states()
        .iter()
        .map(|q| reach::demonstration(q).map(|d| (q.to_vec(), d)))
        .collect::<Result<Vec<_>, String>>()
        .map_err(|e| anyhow::anyhow!(e))?;
    let db = TrajectoryDb::fit(&demos, 30)?;
    Ok((db, demos.len()))
}

/// The errors of `f` at each of `states`.
fn mean_on(states: &[[f64; 2]], f: &dyn Fn(&[f64]) -> f64) -> Vec<f64> {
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
struct Shortcut<'a> {
    db: &'a TrajectoryDb,
    task: &'a ReachTask,
    qs: &'a [f64],
    validation: &'a [[f64; 2]],
}

impl Shortcut<'_> {
    /// Kinematic final error \[m\] of `metric`, `alpha_m` at `q`.
    fn error(&self, q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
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

/// The strongest simple baseline, also chosen on the validation set: the identity with
/// the best α_m of a log-spaced sweep (kinematic only).
fn tuned_identity(sc: &Shortcut) -> Result<(f64, Stats)> {
    (0..=60)
        .map(|k| 10f64.powf(k as f64 / 20.0))
        .map(|alpha| (alpha, stats(&mean_on(sc.validation, &|q| sc.error(q, &Metric::identity(2), alpha)))))
        .min_by(|x, y| x.1.mean_mm.total_cmp(&y.1.mean_mm))
        .context("sweep")
}

/// The robot session of steps 3 and 4; the executor drops before the session.
struct Rig {
    robot: RobotReach,
    session: RobotSession,
    /// The session's working directory, removed at the end.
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

/// lwr-sim and reblendd started on `model` (the initial metric), the Ctrl-C handler, and the
/// executor logging to [`EXECUTIONS_LOG`] in the learning phase.
fn start_robot(a: &ReachSettings, model: &Model) -> Result<Rig> {
    let work = std::env::temp_dir().join(format!("reblend-reproduce-reaching-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let model_path = work.join("initial.json");
    model.save(&model_path)?;
    let instance = format!("reproduce-{}", std::process::id());
    let session = RobotSession::start(&work.join("session"), &instance, &model_path, a.link)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
    }
    let mut robot: RobotReach = crate::learn_cmd::robot_task(&instance, &model_path, model, stop.clone())?;
    let log = JsonLines::create(a.out_dir.join(EXECUTIONS_LOG), ("execution", "executions"))?;
    (robot.log, robot.phase) = (Some(log), "learning");
    Ok(Rig { robot, session, work })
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

/// The held-out methods, in the order of [`StateRow`]'s errors.
const METHODS: [&str; 4] = ["learned (online)", "nearest neighbour", "identity, α_m = 1", "initial metric, α_m = 1"];

/// Step 4: every held-out state executed with each of [`METHODS`], the kinematic error of
/// the same metric beside; the rows and the seconds it took.
fn evaluate_held_out(
    robot: &mut RobotReach,
    sc: &Shortcut,
    held_out: &[[f64; 2]],
    learning: &Learning,
    init_metric: &Metric,
) -> Result<(Vec<StateRow>, f64)> {
    robot.phase = "held-out";
    let identity = Metric::identity(2);
    let (learned, learned_alpha) = (&learning.metric, learning.alpha_m);
    let exec_t0 = Instant::now();
    let mut rows = Vec::new();
    for (k, q) in held_out.iter().enumerate() {
        let executed = vec![
            robot.error(q, learned, learned_alpha),
            robot.error_nearest(q),
            robot.error(q, &identity, 1.0),
            robot.error(q, init_metric, 1.0),
        ];
        if let Some(why) = robot.failed() {
            bail!("{why}");
        }
        let kinematic = vec![
            sc.error(q, learned, learned_alpha),
            kinematic_nearest(sc.task, sc.qs, q),
            sc.error(q, &identity, 1.0),
            sc.error(q, init_metric, 1.0),
        ];
        if (k + 1) % 10 == 0 || k + 1 == held_out.len() {
            println!(
                "    {:>3}/{} states, {:.0} s: learned {:.2} mm, nearest neighbour {:.2} mm at ({:.3}, {:.3})",
                k + 1,
                held_out.len(),
                exec_t0.elapsed().as_secs_f64(),
                1e3 * executed[0],
                1e3 * executed[1],
                q[0],
                q[1]
            );
        }
        rows.push(StateRow { q: *q, executed_m: executed, kinematic_m: kinematic });
    }
    Ok((rows, exec_t0.elapsed().as_secs_f64()))
}

/// Each of [`METHODS`]' executed and kinematic errors over the held-out rows.
fn methods(rows: &[StateRow]) -> Vec<Method> {
    METHODS
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let ex: Vec<f64> = rows.iter().map(|r| r.executed_m[i]).collect();
            let ki: Vec<f64> = rows.iter().map(|r| r.kinematic_m[i]).collect();
            let diffs: Vec<f64> = ex.iter().zip(&ki).map(|(e, k)| 1e3 * (e - k)).collect();
            Method {
                name,
                executed: stats(&ex),
                kinematic: stats(&ki),
                max_abs_difference_mm: diffs.iter().map(|d| d.abs()).fold(0.0, f64::max),
                mean_difference_mm: diffs.iter().sum::<f64>() / diffs.len() as f64,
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

/// The executions' totals and the methods' errors over `rows`; then the session ended (the
/// executor first) and its working directory removed.
fn finish(rig: Rig, rows: &[StateRow]) -> Executed {
    let executions = rig.robot.executions.len();
    let retried = rig.robot.retried.clone();
    let limited_ticks: u64 = rig.robot.executions.iter().map(|e| e.limited_ticks).sum();
    let methods = methods(rows);
    drop(rig.robot);
    let sim_summary = rig.session.finish().trim().to_string();
    let _ = std::fs::remove_dir_all(&rig.work);
    Executed { executions, retried, limited_ticks, methods, sim_summary }
}
