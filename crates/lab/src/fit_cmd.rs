//! `reblend fit`: build a model from a built-in task or from demonstrations.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use reblend_maths::db::{TrajectoryDb, read_manifest};
use reblend_maths::learn::init::{InitMethod, initial_metric};
use reblend_maths::model::Model;
use reblend_maths::trajectory::distance;

use crate::args::Task;

/// Arguments of `reblend fit`.
#[derive(clap::Args)]
pub struct FitArgs {
    /// Built-in task whose database to generate (eq. 14 ground truth for `obstacle`); with
    /// --demos, the task the demonstrations are of (reach or pour), stored in the model.
    #[arg(long, required_unless_present = "demos")]
    task: Option<Task>,
    /// Manifest TOML listing demonstration CSVs (`t, dof0, …`) and the q of each.
    #[arg(long)]
    demos: Option<PathBuf>,
    /// Basis functions per DMP [default: 16 for the obstacle task, 30 for demonstrations].
    #[arg(long)]
    basis: Option<usize>,
    /// Initial metric from the trajectory distances: mds, lsq, corner (the paper's literal
    /// variant) or identity.
    #[arg(long, default_value = "mds")]
    init: InitMethod,
    /// α_s of eq. 12 stored in the model [1/s].
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    alpha_s: f64,
    /// Where to write the model (JSON).
    #[arg(long)]
    out: PathBuf,
}

fn unreachable_task() -> Result<reblend_maths::db::TrajectoryDb> {
    bail!("the reaching task is fitted from its demonstrations: reblend fit --demos config/reach/manifest.toml")
}

pub fn run(a: FitArgs) -> Result<()> {
    if !(a.alpha_s.is_finite() && a.alpha_s > 0.0) {
        bail!("--alpha-s must be a positive number of 1/s, got {}", a.alpha_s);
    }
    if let Some(b) = a.basis
        && !(2..=reblend_maths::dmp::MAX_BASIS).contains(&b)
    {
        bail!(
            "--basis must be from 2 to {}, got {b} (reblendd loads at most models.max_basis, 500 by default)",
            reblend_maths::dmp::MAX_BASIS
        );
    }
    let mut model = match (&a.task, &a.demos) {
        (Some(task @ (Task::Obstacle | Task::ReachStandin)), Some(_)) => {
            bail!("--task {} generates its own database: give it without --demos", task.name())
        }
        (Some(task), None) => {
            let mut model = task.model()?;
            if let Some(b) = a.basis {
                model.db = match task {
                    Task::Obstacle => reblend_sim::tasks::obstacle::database(b)?,
                    Task::ReachStandin => {
                        bail!(
                            "--basis is fixed at {} for the reaching stand-in",
                            reblend_sim::tasks::reach_standin::BASIS
                        )
                    }
                    Task::Reach | Task::Pour => unreachable_task()?,
                };
            }
            model
        }
        (task, Some(manifest)) => {
            let demos = read_manifest(manifest)?;
            let basis = a.basis.unwrap_or(30);
            let db = TrajectoryDb::fit(&demos, basis).with_context(|| format!("fitting {}", manifest.display()))?;
            let mut worst = (0.0f64, 0usize);
            for (k, ((_, demo), e)) in demos.iter().zip(db.entries()).enumerate() {
                let r = e.dmp.rollout(e.dmp.tau(), demo.len())?;
                let d = distance(&r, demo, None, demo.len())?;
                if d >= worst.0 {
                    worst = (d, k);
                }
            }
            println!(
                "fitted {} demonstrations; worst reproduction: demo {} with mean squared error {:.3e}",
                db.len(),
                worst.1,
                worst.0
            );
            Model::new(db, task.map(|t| t.name().to_string()))
        }
        (None, None) => bail!("give --task or --demos"),
    };
    model.alpha_s = a.alpha_s;
    model.metric = initial_metric(&model.db, a.init, 1001).context("computing the initial metric")?;
    model.save(&a.out)?;
    let db = &model.db;
    println!(
        "wrote {}: {} entries, state dimension {}, {} DoF, {} basis functions, {:?} metric M = {:?}",
        a.out.display(),
        db.len(),
        db.state_dim(),
        db.dofs(),
        db.basis(),
        a.init,
        model.metric.m_rows()
    );
    if let Some(t) = a.task {
        println!("task: {}", t.name());
    }
    Ok(())
}
