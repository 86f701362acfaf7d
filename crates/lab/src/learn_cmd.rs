//! `reblend learn` and `reblend eval`: refine a model's metric by PoWER, and score
//! blending methods at given states.

use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::robot::Executor;
use anyhow::{Context, Result, bail};
use reblend_maths::learn::power::{Observer, PowerConfig, RolloutRecord, UpdateRecord, power_observed};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_sim::tasks::obstacle::ObstacleTask;

use crate::args::{Task, Vector, check_dim};
use crate::robot_task::{RobotPour, RobotReach};

/// Arguments of `reblend learn`.
#[derive(clap::Args)]
pub struct LearnArgs {
    /// Model whose metric to refine (its metric is the starting point).
    #[arg(long)]
    model: PathBuf,
    /// Task that scores roll-outs.
    #[arg(long)]
    task: Task,
    /// The state at which roll-outs run (not a database state).
    #[arg(long, allow_hyphen_values = true)]
    q_rl: Vector,
    /// PoWER updates.
    #[arg(long, default_value_t = 30)]
    updates: usize,
    /// Roll-outs per update.
    #[arg(long, default_value_t = 8)]
    rollouts: usize,
    /// Best roll-outs of the history per update (importance sampling).
    #[arg(long, default_value_t = 8)]
    n_best: usize,
    /// Exploration standard deviation (parameter units).
    #[arg(long, default_value_t = 0.3, allow_negative_numbers = true)]
    sigma: f64,
    /// Also learn log α_m.
    #[arg(long)]
    learn_alpha: bool,
    /// Seed of the exploration noise (same seed, bit-identical result).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Execute every roll-out on the robot: reblendd and lwr-sim of --instance run it (load
    /// the model, home, set q and the metric, start, wait for Done, read lwr-sim's outcome).
    /// Reaching and pouring (lwr-sim --world pour). Without it the task's shortcut (reaching)
    /// or in-process pour (pouring) scores roll-outs.
    #[arg(long)]
    online: bool,
    /// The reblendd/lwr-sim instance for --online.
    #[arg(long, default_value = "default")]
    instance: String,
    /// CSV of every roll-out: update, roll-out (0 = the mean parameters), θ…, reward
    /// [default: the --out path with .rollouts.csv].
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Where to write the refined model; after every update that beats the best so far it
    /// is rewritten, so an interrupted run (Ctrl-C) leaves the best metric found.
    #[arg(long)]
    out: PathBuf,
}

fn task_for(task: Task, model: &Model) -> Result<Box<dyn reblend_maths::learn::power::Task>> {
    match task {
        Task::Obstacle => Ok(Box::new(ObstacleTask::new(&model.db)?)),
        Task::Reach => {
            Ok(Box::new(reblend_sim::tasks::reach::ReachTask::new(&model.db).map_err(|e| anyhow::anyhow!(e))?))
        }
        Task::Pour => Ok(Box::new(reblend_sim::tasks::pour::PourTask::new(model, 1).map_err(|e| anyhow::anyhow!(e))?)),
        Task::ReachStandin => {
            bail!("the reaching stand-in defines no reward: learning and evaluation need --task obstacle or reach")
        }
    }
}

/// An executor on `instance` whose reblendd has loaded `model` (read from `model_path`).
pub fn loaded_executor(instance: &str, model_path: &Path, model: &Model) -> Result<Executor> {
    let abs = std::fs::canonicalize(model_path).with_context(|| format!("resolving {}", model_path.display()))?;
    let exec = Executor::connect(instance, model.alpha_m)?;
    exec.daemon().load(&abs).with_context(|| format!("loading {} into reblendd '{instance}'", abs.display()))?;
    Ok(exec)
}

/// A reaching task executed through reblendd + lwr-sim of `instance`, with `model` loaded
/// into the daemon.
pub fn robot_task(instance: &str, model_path: &Path, model: &Model, stop: Arc<AtomicBool>) -> Result<RobotReach> {
    if model.db.dofs() != 7 || model.db.state_dim() != 2 {
        bail!("online reaching needs a 7-DoF model with 2-D states");
    }
    let pool = crate::pool::RobotPool::attach(&[instance.to_string()], model_path, model, None, stop)?;
    Ok(RobotReach::new(pool, model.db.qs_flat()))
}

/// The pouring task executed through reblendd + lwr-sim (`--world pour`) of `instance`,
/// with `model` loaded into the daemon.
pub fn robot_pour(instance: &str, model_path: &Path, model: &Model, stop: Arc<AtomicBool>) -> Result<RobotPour> {
    if model.db.dofs() != 7 || model.db.state_dim() != 2 {
        bail!("online pouring needs a 7-DoF model with q = (m, x)");
    }
    let pool = crate::pool::RobotPool::attach(&[instance.to_string()], model_path, model, None, stop)?;
    Ok(RobotPour::new(pool, model.db.qs_flat()))
}

/// Writes the roll-out CSV, drives the progress display and saves the best model so far.
struct LearnObserver<'a> {
    csv: std::io::BufWriter<std::fs::File>,
    bar: Option<indicatif::ProgressBar>,
    model: &'a mut Model,
    out: &'a Path,
    best: f64,
    best_update: usize,
    save_error: Option<anyhow::Error>,
}

impl Observer for LearnObserver<'_> {
    fn rollout(&mut self, r: &RolloutRecord) {
        let theta: Vec<String> = r.theta.iter().map(|t| format!("{t}")).collect();
        let _ = writeln!(self.csv, "{},{},{},{}", r.update, r.rollout, theta.join(","), r.reward);
        let _ = self.csv.flush();
        if let Some(b) = &self.bar {
            b.inc(1);
        }
    }
    fn update(&mut self, r: &UpdateRecord, metric: &Metric, alpha_m: f64) {
        match &self.bar {
            Some(b) => b.set_message(format!("update {}: mean reward {:.5}", r.update, r.mean_reward)),
            None => println!(
                "update {:>3}: mean reward {:.5}, best roll-out {:.5}",
                r.update, r.mean_reward, r.best_rollout
            ),
        }
        if r.mean_reward > self.best {
            self.best = r.mean_reward;
            self.best_update = r.update;
            self.model.metric = metric.clone();
            self.model.alpha_m = alpha_m;
            if let Err(e) = self.model.save(self.out) {
                self.save_error.get_or_insert(e.into());
            }
        }
    }
}

pub fn learn(a: LearnArgs) -> Result<()> {
    let mut model = Model::load(&a.model)?;
    check_dim("--q-rl", &a.q_rl, &model)?;
    if let Some(k) = model.db.entries().iter().position(|e| e.q == a.q_rl.0) {
        eprintln!(
            "note: --q-rl {:?} is database entry {k}'s state; the paper's q_RL is a state without a \
             demonstration, where the metric decides what is blended",
            a.q_rl.0
        );
    }
    if a.updates == 0 {
        bail!("--updates must be at least 1");
    }
    if a.rollouts == 0 || a.n_best == 0 {
        bail!("--rollouts and --n-best must be at least 1");
    }
    if !(a.sigma.is_finite() && a.sigma > 0.0) {
        bail!("--sigma must be positive, got {}", a.sigma);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let mut task: Box<dyn reblend_maths::learn::power::Task> = if a.online {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
        match a.task {
            Task::Reach => Box::new(robot_task(&a.instance, &a.model, &model, stop.clone())?),
            Task::Pour => Box::new(robot_pour(&a.instance, &a.model, &model, stop.clone())?),
            _ => bail!("--online executes the reaching or the pouring task (--task reach, --task pour)"),
        }
    } else {
        task_for(a.task, &model)?
    };
    let cfg = PowerConfig {
        updates: a.updates,
        rollouts: a.rollouts,
        n_best: a.n_best,
        sigma: a.sigma,
        learn_alpha: a.learn_alpha,
        seed: a.seed,
    };
    let csv_path = a.csv.clone().unwrap_or_else(|| a.out.with_extension("rollouts.csv"));
    let mut csv = std::io::BufWriter::new(
        std::fs::File::create(&csv_path).with_context(|| format!("creating {}", csv_path.display()))?,
    );
    let n = model.db.state_dim();
    let mut header: Vec<String> = (0..n).flat_map(|i| (i..n).map(move |j| format!("z{}{}", i + 1, j + 1))).collect();
    if a.learn_alpha {
        header.push("log_alpha_m".into());
    }
    writeln!(csv, "update,rollout,{},reward", header.join(","))?;
    let total = 1 + a.updates * (a.rollouts + 1);
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(total as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} roll-outs  {elapsed_precise}  {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let start = model.metric.clone();
    let alpha_start = model.alpha_m;
    if model.initial_metric.is_none() {
        model.initial_metric = Some(start.clone());
    }
    let t0 = Instant::now();
    let mut obs = LearnObserver {
        csv,
        bar,
        model: &mut model,
        out: &a.out,
        best: f64::NEG_INFINITY,
        best_update: 0,
        save_error: None,
    };
    let result = power_observed(task.as_mut(), &a.q_rl.0, &start, alpha_start, &cfg, &mut obs);
    if let Some(b) = obs.bar.take() {
        b.finish_and_clear();
    }
    let _ = obs.csv.flush();
    let (best, best_update, save_error) = (obs.best, obs.best_update, obs.save_error.take());
    if let Some(e) = save_error {
        return Err(e.context(format!("saving the best model to {}", a.out.display())));
    }
    let result = match result {
        Ok(r) => r,
        Err(e) => {
            if best_update > 0 {
                eprintln!(
                    "learning stopped ({e}): the best metric so far (update {best_update}, mean reward {best:.5}) is saved in {}; every roll-out is in {}",
                    a.out.display(),
                    csv_path.display()
                );
            } else {
                eprintln!(
                    "learning stopped ({e}) before the first update: nothing saved; roll-outs so far in {}",
                    csv_path.display()
                );
            }
            return Err(e.into());
        }
    };
    let last = result.history.last().map_or(result.initial_reward, |r| r.mean_reward);
    println!(
        "reward at q_rl = {:?}: {:.5} initially, {:.5} after {} updates (best {best:.5} after update {best_update}), {:.1} s",
        a.q_rl.0,
        result.initial_reward,
        last,
        a.updates,
        t0.elapsed().as_secs_f64()
    );
    println!("learned M = {:?}, α_m = {}", result.metric.m_rows(), result.alpha_m);
    if best < result.initial_reward {
        // No update beat the start: keep the start, say so.
        model.metric = start;
        model.alpha_m = alpha_start;
        model.save(&a.out)?;
        println!("no update beat the initial metric: {} keeps it", a.out.display());
    }
    println!("wrote {} (the best mean parameters) and {}", a.out.display(), csv_path.display());
    Ok(())
}

/// A blending method to score.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// The model's (learned) metric.
    Model,
    /// The model's metric before RL (falls back to the model's metric), at α_m = 1.
    Init,
    /// The Euclidean metric at α_m = 1.
    Identity,
    /// The nearest database entry alone.
    Nn,
    /// The Euclidean metric at the α_m that scores best on the validation states (a sweep
    /// of 101 values).
    IdentityTuned,
    /// The model's initial metric (as `init`) at the α_m that scores best on the
    /// validation states.
    InitTuned,
    /// A diagonal metric diag(a_1 … a_N), found on the validation states by a pattern
    /// search over log a_i from the tuned identity.
    DiagonalTuned,
}

impl Method {
    fn tuned(self) -> bool {
        matches!(self, Method::IdentityTuned | Method::InitTuned | Method::DiagonalTuned)
    }
}

/// Arguments of `reblend eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// Model to evaluate.
    #[arg(long)]
    model: PathBuf,
    /// Task that scores executions.
    #[arg(long)]
    task: Task,
    /// States to evaluate at (repeat the option for more).
    #[arg(long, required = true, allow_hyphen_values = true)]
    q: Vec<Vector>,
    /// Methods to compare (repeat or comma-separate) [default: all; the tuned ones only
    /// where there are validation states].
    #[arg(long, value_delimiter = ',')]
    method: Vec<Method>,
    /// Validation states the tuned methods are tuned on (repeat the option for more); none
    /// may be an evaluated --q state. Without it or --validation-csv, the reaching task
    /// tunes on its seeded validation set (--validation-seed, --validation-states).
    #[arg(long, allow_hyphen_values = true)]
    validation_q: Vec<Vector>,
    /// CSV of validation states, one per line, comma-separated (a header line that does
    /// not parse as numbers is skipped).
    #[arg(long)]
    validation_csv: Option<PathBuf>,
    /// Seed of the reaching task's validation set (uniform on the table; 2024 is the one
    /// `reblend reproduce reaching` tunes on).
    #[arg(long, default_value_t = 2024)]
    validation_seed: u64,
    /// Size of the reaching task's seeded validation set.
    #[arg(long, default_value_t = 200)]
    validation_states: usize,
    /// The pouring task's world: "surrogate" (the formula, fast) or "physics" (maize
    /// kernels of the discrete-element model: about a minute of CPU a pour at the full
    /// 0.45 kg). Both in-process; on the physics world the table's pours run two at a time.
    #[arg(long, default_value = "surrogate", value_parser = ["surrogate", "physics"])]
    world: String,
    /// With --world physics: the kernels in cup A (10 to 5000; default 0.45 kg's worth,
    /// about 1,600).
    #[arg(long)]
    kernels: Option<u64>,
    /// With --world physics: the seed of cup A's settled fill.
    #[arg(long, default_value_t = 1)]
    fill_seed: u64,
}

/// The physics world's fill `eval --world physics` pours from (`None`: the surrogate).
fn physics_fill(a: &EvalArgs) -> Result<Option<reblend_sim::tasks::pour::physics::Fill>> {
    use reblend_sim::tasks::pour::physics;
    if a.world == "surrogate" {
        if a.kernels.is_some() {
            bail!("--kernels needs --world physics");
        }
        return Ok(None);
    }
    if a.task != Task::Pour {
        bail!("--world physics is the pouring task's (--task pour)");
    }
    let n = match a.kernels {
        None => physics::kernel_count(),
        Some(k) => reblend_sim::config::kernel_count("--kernels", k).map_err(|e| anyhow::anyhow!(e))?,
    };
    eprintln!("eval: settling cup A's fill of {n} kernels (seed {})…", a.fill_seed);
    Ok(Some(physics::settle_fill(a.fill_seed, n)))
}

/// The validation states of `a`: given (--validation-q, --validation-csv) or, for the
/// reaching task, seeded on the table; None when there are none.
fn validation_states(a: &EvalArgs, dim: usize) -> Result<Option<Vec<Vec<f64>>>> {
    let mut states: Vec<Vec<f64>> = a.validation_q.iter().map(|v| v.0.clone()).collect();
    if let Some(p) = &a.validation_csv {
        let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        for (k, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let parsed: Result<Vec<f64>, _> = line.split(',').map(|v| v.trim().parse::<f64>()).collect();
            match parsed {
                Ok(v) if v.len() == dim && v.iter().all(|x| x.is_finite()) => states.push(v),
                Ok(v) => bail!("{} line {}: {} finite values wanted, got {v:?}", p.display(), k + 1, dim),
                Err(_) if k == 0 => {}
                Err(e) => bail!("{} line {}: {e}", p.display(), k + 1),
            }
        }
    }
    for v in &states {
        if v.len() != dim || v.iter().any(|x| !x.is_finite()) {
            bail!("--validation-q {v:?}: {dim} finite components wanted");
        }
    }
    if !states.is_empty() {
        return Ok(Some(states));
    }
    if a.task == Task::Reach {
        if a.validation_states == 0 {
            bail!("--validation-states must be at least 1");
        }
        let seeded = crate::reproduce_reach::table_states(a.validation_seed, a.validation_states);
        return Ok(Some(seeded.iter().map(|q| q.to_vec()).collect()));
    }
    Ok(None)
}

/// The tuned methods' metrics and α_m, tuned on `validation` by the task's reward (the
/// loss is −reward) and nothing else.
pub fn tuned_methods(
    task: &mut dyn reblend_maths::learn::power::Task,
    model: &Model,
    validation: &crate::baselines::Validation,
) -> Result<[crate::baselines::Tuned; 3]> {
    use crate::baselines::{tune_diagonal, tune_scale};
    let qs = model.db.qs_flat();
    let mut score = |q: &[f64], m: &Metric, a: f64| -task.reward(q, m, a);
    let identity = tune_scale("identity-tuned", &Metric::identity(model.db.state_dim()), &qs, validation, &mut score);
    let init_metric = model.initial_metric.as_ref().unwrap_or(&model.metric);
    let init = tune_scale("init-tuned", init_metric, &qs, validation, &mut score);
    let mut diagonal = tune_diagonal(&identity, validation, &mut score)?;
    diagonal.name = "diagonal-tuned";
    if let Some(e) = task.failure() {
        bail!("tuning: {e}");
    }
    Ok([identity, init, diagonal])
}

pub fn eval(a: EvalArgs) -> Result<()> {
    let model = Model::load(&a.model)?;
    for q in &a.q {
        check_dim("--q", q, &model)?;
    }
    let dim = model.db.state_dim();
    let validation = validation_states(&a, dim)?;
    let methods = if a.method.is_empty() {
        let all = [Method::Model, Method::Init, Method::Identity, Method::Nn];
        let tuned = [Method::IdentityTuned, Method::InitTuned, Method::DiagonalTuned];
        let mut m = all.to_vec();
        if validation.is_some() {
            m.extend(tuned);
        } else {
            eprintln!("note: no validation states (--validation-q, --validation-csv): the tuned methods are left out");
        }
        m
    } else {
        a.method.clone()
    };
    let fill = physics_fill(&a)?;
    let mut task: Box<dyn reblend_maths::learn::power::Task> = match &fill {
        None => task_for(a.task, &model)?,
        Some(f) => {
            let mut t = reblend_sim::tasks::pour::PourTask::new(&model, 1).map_err(|e| anyhow::anyhow!(e))?;
            t.physics = Some(f.clone());
            Box::new(t)
        }
    };
    match &fill {
        Some(f) => println!("scored in-process on the physics world ({} maize kernels, DEM)", f.len()),
        None if a.task == Task::Pour => println!("scored in-process on the surrogate world"),
        None => {}
    }
    let tuned = match (methods.iter().any(|m| m.tuned()), validation) {
        (false, _) => None,
        (true, None) => bail!(
            "the tuned methods need validation states: give --validation-q (repeated) or --validation-csv (the reaching task has a seeded set)"
        ),
        (true, Some(states)) => {
            let scored: Vec<Vec<f64>> = a.q.iter().map(|q| q.0.clone()).collect();
            let v = crate::baselines::Validation::new(states, &scored)?;
            let t = tuned_methods(task.as_mut(), &model, &v)?;
            for x in &t {
                println!(
                    "{}: α_m M = {:.4?}, tuned on {} validation states ({} evaluations; mean validation reward {:.5})",
                    x.name,
                    x.scaled_m(),
                    v.len(),
                    x.evaluations,
                    -x.validation_loss
                );
            }
            Some(t)
        }
    };
    let identity = Metric::identity(model.db.state_dim());
    let mut cells: Vec<(Vec<f64>, Cell)> = Vec::new();
    for q in &a.q {
        for m in &methods {
            let cell = match m {
                Method::Model => Some((model.metric.clone(), model.alpha_m)),
                Method::Init => Some((model.initial_metric.clone().unwrap_or_else(|| model.metric.clone()), 1.0)),
                Method::Identity => Some((identity.clone(), 1.0)),
                Method::Nn => None,
                Method::IdentityTuned | Method::InitTuned | Method::DiagonalTuned => {
                    let t = tuned.as_ref().context("tuned")?;
                    let x = &t[match m {
                        Method::IdentityTuned => 0,
                        Method::InitTuned => 1,
                        _ => 2,
                    }];
                    Some((x.metric.clone(), x.alpha_m))
                }
            };
            cells.push((q.0.clone(), cell));
        }
    }
    let rewards = match &fill {
        Some(f) => score_in_physics(&model, f, &cells)?,
        None => cells.iter().map(|(q, c)| cell_reward(task.as_mut(), q, c)).collect(),
    };
    print!("| q |");
    for m in &methods {
        print!(" {m:?} |");
    }
    println!();
    println!("|---|{}", "---|".repeat(methods.len()));
    for (q, row) in a.q.iter().zip(rewards.chunks(methods.len())) {
        print!("| {:?} |", q.0);
        for r in row {
            print!(" {r:.4} |");
        }
        println!();
    }
    Ok(())
}

/// One cell of eval's table: the metric and α_m to pour with, or `None` for the nearest
/// entry alone.
type Cell = Option<(Metric, f64)>;

fn cell_reward(task: &mut dyn reblend_maths::learn::power::Task, q: &[f64], cell: &Cell) -> f64 {
    match cell {
        Some((metric, alpha)) => task.reward(q, metric, *alpha),
        None => task.reward_nearest(q),
    }
}

/// The table's pours on the physics world, two at a time on two threads
/// ([`two_at_a_time`](reblend_sim::tasks::pour::physics_demos::two_at_a_time)).
fn score_in_physics(
    model: &Model,
    fill: &reblend_sim::tasks::pour::physics::Fill,
    cells: &[(Vec<f64>, Cell)],
) -> Result<Vec<f64>> {
    let scored = reblend_sim::tasks::pour::physics_demos::two_at_a_time(cells, |k, cell| {
        let r = physics_cell(model, fill, k, cell);
        if r.is_ok() {
            eprintln!("eval: cell {} of {} poured", k + 1, cells.len());
        }
        r
    })
    .map_err(|e| anyhow::anyhow!(e))?;
    scored.into_iter().collect()
}

/// Cell `k` of the table (in the table's order) poured on the physics world: pour number
/// [`PHYSICS_TABLE_POURS`] + `k` of noise seed 1, whichever thread pours it, so the table
/// does not depend on the threads or on the tuning's pours.
fn physics_cell(
    model: &Model,
    fill: &reblend_sim::tasks::pour::physics::Fill,
    k: usize,
    (q, cell): &(Vec<f64>, Cell),
) -> Result<f64> {
    let mut t = reblend_sim::tasks::pour::PourTask::new(model, 1).map_err(|e| anyhow::anyhow!(e))?;
    t.physics = Some(fill.clone());
    t.pours = PHYSICS_TABLE_POURS + k as u64 - 1;
    Ok(cell_reward(&mut t, q, cell))
}

/// The first pour number of eval's table on the physics world. The tuning's pours come
/// before it, numbered from 1: a tuning of more than 1,000 pours would reuse the table's
/// fills and noise (the 101-value α_m sweep on 10 validation states is that many).
pub const PHYSICS_TABLE_POURS: u64 = 1001;

#[cfg(test)]
mod tests {
    use super::*;
    use reblend_maths::learn::init::{InitMethod, initial_metric};
    use reblend_maths::learn::power::Task as _;
    use reblend_sim::tasks::reach::{self, ReachTask};

    /// eval's physics table, poured two at a time, is the table poured one cell after the
    /// other with the same pour numbers, bit for bit (a fill of 40 kernels, to be quick).
    #[test]
    fn the_physics_table_does_not_depend_on_its_threads() {
        let model = Model::from_json(
            include_str!("../../../docs/results/pouring-physics/model.json"),
            std::path::Path::new("model.json"),
        )
        .unwrap();
        let fill = reblend_sim::tasks::pour::physics::settle_fill(3, 40);
        let cells: Vec<(Vec<f64>, Cell)> = vec![
            (vec![0.15, 1.1], Some((model.metric.clone(), 30.0))),
            (vec![0.15, 1.1], None),
            (vec![0.3, 0.9], Some((model.metric.clone(), 30.0))),
        ];
        let threaded = score_in_physics(&model, &fill, &cells).unwrap();
        let one_by_one: Vec<f64> =
            cells.iter().enumerate().map(|(k, cell)| physics_cell(&model, &fill, k, cell).unwrap()).collect();
        assert_eq!(threaded, one_by_one);
        assert!(threaded.iter().all(|r| r.is_finite() && *r > 0.0), "{threaded:?}");
    }

    /// The reaching model as `reblend fit --demos config/reach/manifest.toml` builds it,
    /// with its MDS initial metric at α_m = 1 (where learning starts).
    fn reaching_model() -> Model {
        let demos: Vec<(Vec<f64>, _)> = reach::demonstrations(reach::DEMO_SEED)
            .unwrap()
            .into_iter()
            .map(|d| (d.q.to_vec(), d.trajectory))
            .collect();
        let mut m = Model::new(reblend_maths::db::TrajectoryDb::fit(&demos, 30).unwrap(), Some("reach".into()));
        m.metric = initial_metric(&m.db, InitMethod::Mds, 1001).unwrap();
        m.initial_metric = Some(m.metric.clone());
        m
    }

    /// The reaching task, remembering every state it was asked to score.
    struct Recording {
        inner: ReachTask,
        seen: Vec<Vec<f64>>,
    }

    impl reblend_maths::learn::power::Task for Recording {
        fn state_dim(&self) -> usize {
            2
        }
        fn database_states(&self) -> &[f64] {
            self.inner.database_states()
        }
        fn reward_with_weights(&mut self, q: &[f64], w: &[f64]) -> f64 {
            self.seen.push(q.to_vec());
            self.inner.reward_with_weights(q, w)
        }
    }

    fn mean_error_mm(task: &mut ReachTask, states: &[Vec<f64>], metric: &Metric, alpha: f64) -> f64 {
        states.iter().map(|q| -1e3 * task.reward(q, metric, alpha).ln()).sum::<f64>() / states.len() as f64
    }

    #[test]
    fn the_tuned_methods_beat_the_alpha_1_strawmen_and_never_see_the_scored_states() {
        let model = reaching_model();
        let as_vecs = |s: Vec<[f64; 2]>| s.iter().map(|q| q.to_vec()).collect::<Vec<_>>();
        let scored = as_vecs(crate::reproduce_reach::table_states(2015, 40));
        let validation = as_vecs(crate::reproduce_reach::table_states(2024, 100));
        let v = crate::baselines::Validation::new(validation.clone(), &scored).unwrap();
        let mut rec = Recording { inner: ReachTask::new(&model.db).unwrap(), seen: Vec::new() };
        let tuned = tuned_methods(&mut rec, &model, &v).unwrap();
        assert!(!rec.seen.is_empty());
        assert!(rec.seen.iter().all(|q| validation.contains(q) && !scored.contains(q)));

        let mut task = ReachTask::new(&model.db).unwrap();
        let identity = Metric::identity(2);
        let init = model.initial_metric.clone().unwrap();
        let strawman_identity = mean_error_mm(&mut task, &scored, &identity, 1.0);
        let strawman_init = mean_error_mm(&mut task, &scored, &init, 1.0);
        let [ti, tn, td] = tuned.each_ref().map(|t| mean_error_mm(&mut task, &scored, &t.metric, t.alpha_m));
        println!(
            "scored states: identity α_m=1 {strawman_identity:.2} mm, tuned {ti:.2} mm (α_m {:.0}); init α_m=1 {strawman_init:.2} mm, tuned {tn:.2} mm; diagonal {td:.2} mm {:?}",
            tuned[0].alpha_m,
            tuned[2].scaled_m()
        );
        assert!(ti < 0.5 * strawman_identity, "identity-tuned {ti} mm vs α_m = 1 {strawman_identity} mm");
        assert!(tn < 0.5 * strawman_init, "init-tuned {tn} mm vs α_m = 1 {strawman_init} mm");
        assert!(td < 0.5 * strawman_identity, "diagonal-tuned {td} mm vs identity at α_m = 1 {strawman_identity} mm");
        // The diagonal search starts at the tuned identity and only moves to improve.
        assert!(tuned[2].validation_loss <= tuned[0].validation_loss);
        assert_eq!(tuned.map(|t| t.name), ["identity-tuned", "init-tuned", "diagonal-tuned"]);
    }

    fn args(validation_q: Vec<Vector>, csv: Option<PathBuf>, task: Task) -> EvalArgs {
        EvalArgs {
            model: "m.json".into(),
            task,
            q: vec![],
            method: vec![],
            validation_q,
            validation_csv: csv,
            validation_seed: 2024,
            validation_states: 200,
            world: "surrogate".into(),
            kernels: None,
            fill_seed: 1,
        }
    }

    #[test]
    fn the_physics_world_is_the_pouring_tasks_and_kernels_are_checked() {
        let mut a = args(vec![], None, Task::Reach);
        a.world = "physics".into();
        assert!(physics_fill(&a).unwrap_err().to_string().contains("--task pour"));
        a.task = Task::Pour;
        a.kernels = Some(9);
        assert!(physics_fill(&a).unwrap_err().to_string().contains("10 to 5000"));
        a.kernels = Some(20);
        assert_eq!(physics_fill(&a).unwrap().unwrap().len(), 20);
        let mut b = args(vec![], None, Task::Pour);
        b.kernels = Some(20);
        assert!(physics_fill(&b).unwrap_err().to_string().contains("--world physics"));
        assert!(physics_fill(&args(vec![], None, Task::Pour)).unwrap().is_none());
    }

    #[test]
    fn validation_states_come_from_the_options_a_csv_or_the_reaching_tasks_seed() {
        let dir = std::env::temp_dir().join(format!("reblend-eval-validation-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("v.csv");
        std::fs::write(&csv, "x,y\n0.7, 0.55\n\n0.9,0.65\n").unwrap();
        let given = validation_states(&args(vec![Vector(vec![0.8, 0.6])], Some(csv.clone()), Task::Obstacle), 2);
        assert_eq!(given.unwrap(), Some(vec![vec![0.8, 0.6], vec![0.7, 0.55], vec![0.9, 0.65]]));
        let seeded = validation_states(&args(vec![], None, Task::Reach), 2).unwrap().unwrap();
        assert_eq!(seeded.len(), 200);
        assert_eq!(seeded[0], crate::reproduce_reach::table_states(2024, 1)[0].to_vec());
        assert_eq!(validation_states(&args(vec![], None, Task::Obstacle), 2).unwrap(), None);
        std::fs::write(&csv, "0.7,0.55\n0.9\n").unwrap();
        let e = validation_states(&args(vec![], Some(csv), Task::Obstacle), 2).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        let e = validation_states(&args(vec![Vector(vec![1.0])], None, Task::Obstacle), 2).unwrap_err().to_string();
        assert!(e.contains("--validation-q"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
