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
    let exec = loaded_executor(instance, model_path, model)?;
    Ok(RobotReach::new(exec, model.db.qs_flat(), stop))
}

/// The pouring task executed through reblendd + lwr-sim (`--world pour`) of `instance`,
/// with `model` loaded into the daemon.
pub fn robot_pour(instance: &str, model_path: &Path, model: &Model, stop: Arc<AtomicBool>) -> Result<RobotPour> {
    if model.db.dofs() != 7 || model.db.state_dim() != 2 {
        bail!("online pouring needs a 7-DoF model with q = (m, x)");
    }
    let exec = loaded_executor(instance, model_path, model)?;
    Ok(RobotPour::new(exec, model.db.qs_flat(), stop))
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
    /// The model's metric before RL (falls back to the model's metric).
    Init,
    /// The Euclidean metric.
    Identity,
    /// The nearest database entry alone.
    Nn,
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
    /// Methods to compare (repeat or comma-separate) [default: all].
    #[arg(long, value_delimiter = ',')]
    method: Vec<Method>,
}

pub fn eval(a: EvalArgs) -> Result<()> {
    let model = Model::load(&a.model)?;
    for q in &a.q {
        check_dim("--q", q, &model)?;
    }
    let methods =
        if a.method.is_empty() { vec![Method::Model, Method::Init, Method::Identity, Method::Nn] } else { a.method };
    let mut task = task_for(a.task, &model)?;
    let identity = Metric::identity(model.db.state_dim());
    print!("| q |");
    for m in &methods {
        print!(" {m:?} |");
    }
    println!();
    println!("|---|{}", "---|".repeat(methods.len()));
    for q in &a.q {
        print!("| {:?} |", q.0);
        for m in &methods {
            let r = match m {
                Method::Model => task.reward(&q.0, &model.metric, model.alpha_m),
                Method::Init => task.reward(&q.0, model.initial_metric.as_ref().unwrap_or(&model.metric), 1.0),
                Method::Identity => task.reward(&q.0, &identity, 1.0),
                Method::Nn => task.reward_nearest(&q.0),
            };
            print!(" {r:.4} |");
        }
        println!();
    }
    Ok(())
}
