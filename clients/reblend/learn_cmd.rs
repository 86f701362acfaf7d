//! `reblend learn` and `reblend eval`: refine a model's metric by PoWER, and score
//! blending methods at given states.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::{Result, bail};
use reblend::learn::power::{PowerConfig, power};
use reblend::metric::Metric;
use reblend::model::Model;
use reblend::tasks::obstacle::ObstacleTask;

use crate::args::{Task, Vector, check_dim};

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
    /// Where to write the refined model.
    #[arg(long)]
    out: PathBuf,
}

fn task_for(task: Task, model: &Model) -> Result<Box<dyn reblend::learn::power::Task>> {
    match task {
        Task::Obstacle => Ok(Box::new(ObstacleTask::new(&model.db)?)),
        Task::Reach => Ok(Box::new(reblend::tasks::reach::ReachTask::new(&model.db).map_err(|e| anyhow::anyhow!(e))?)),
        Task::ReachStandin => {
            bail!("the reaching stand-in defines no reward: learning and evaluation need --task obstacle or reach")
        }
    }
}

pub fn learn(a: LearnArgs) -> Result<()> {
    let mut model = Model::load(&a.model)?;
    check_dim("--q-rl", &a.q_rl, &model)?;
    if a.updates == 0 {
        bail!("--updates must be at least 1");
    }
    if a.rollouts == 0 || a.n_best == 0 {
        bail!("--rollouts and --n-best must be at least 1");
    }
    if !(a.sigma.is_finite() && a.sigma > 0.0) {
        bail!("--sigma must be positive, got {}", a.sigma);
    }
    let mut task = task_for(a.task, &model)?;
    let cfg = PowerConfig {
        updates: a.updates,
        rollouts: a.rollouts,
        n_best: a.n_best,
        sigma: a.sigma,
        learn_alpha: a.learn_alpha,
        seed: a.seed,
    };
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(a.updates as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} updates  {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let start = model.metric.clone();
    let result = power(task.as_mut(), &a.q_rl.0, &start, model.alpha_m, &cfg, |r| match &bar {
        Some(b) => {
            b.set_message(format!("mean reward {:.4}", r.mean_reward));
            b.inc(1);
        }
        None => {
            println!("update {:>3}: mean reward {:.4}, best roll-out {:.4}", r.update, r.mean_reward, r.best_rollout)
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let last = result.history.last().map_or(result.initial_reward, |r| r.mean_reward);
    println!(
        "reward at q_rl = {:?}: {:.4} initially, {:.4} after {} updates",
        a.q_rl.0, result.initial_reward, last, a.updates
    );
    println!("learned M = {:?}, α_m = {}", result.metric.m_rows(), result.alpha_m);
    if model.initial_metric.is_none() {
        model.initial_metric = Some(start);
    }
    model.metric = result.metric;
    model.alpha_m = result.alpha_m;
    model.save(&a.out)?;
    println!("wrote {}", a.out.display());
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
