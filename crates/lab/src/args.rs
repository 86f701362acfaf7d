//! Shared argument types and parsers of the research commands.

use std::path::Path;

use anyhow::{Context, Result, bail};
use reblend_maths::model::Model;
use reblend_sim::tasks::obstacle;

pub use reblend_cli::args::Vector;

/// Built-in tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Task {
    /// Synthetic obstacle avoidance of Sec. VI-A (eq. 14).
    Obstacle,
    /// 7-DoF joint-space stand-in for reaching (no kinematics; no reward).
    ReachStandin,
    /// Reaching with the LWR 4+ (Sec. VI-B): reward on the final Cartesian position; fit it from config/reach/manifest.toml.
    Reach,
    /// Pouring corn into cup B (Sec. VI-C): reward 1/|m_des − m_balance| of the pour, in-process or executed on `lwr-sim --world pour`; fit it from config/pour/manifest.toml.
    Pour,
}

impl Task {
    /// The task's name as stored in model files.
    pub fn name(self) -> &'static str {
        match self {
            Task::Obstacle => obstacle::NAME,
            Task::ReachStandin => reblend_sim::tasks::reach_standin::NAME,
            Task::Reach => "reach",
            Task::Pour => "pour",
        }
    }

    /// The task's default model.
    pub fn model(self) -> Result<Model> {
        match self {
            Task::Obstacle => obstacle::model().context("building the obstacle task's database"),
            Task::ReachStandin => {
                reblend_sim::tasks::reach_standin::model().context("building the reaching stand-in's database")
            }
            Task::Reach => {
                anyhow::bail!(
                    "the reaching task is fitted from its demonstrations: reblend fit --demos config/reach/manifest.toml"
                )
            }
            Task::Pour => {
                anyhow::bail!(
                    "the pouring task is fitted from its demonstrations: reblend fit --demos config/pour/manifest.toml --basis 74 --task pour"
                )
            }
        }
    }
}

/// Loads a model file, or builds the task's default model when no file is given.
pub fn load_model(path: Option<&Path>, task: Option<Task>) -> Result<Model> {
    match (path, task) {
        (Some(p), _) => Ok(Model::load(p)?),
        (None, Some(t)) => t.model(),
        (None, None) => Task::Obstacle.model(),
    }
}

/// Checks `q` has the model's state dimension.
pub fn check_dim(name: &str, q: &Vector, model: &Model) -> Result<()> {
    let n = model.db.state_dim();
    if q.0.len() != n {
        bail!("{name} has {} components; the model's environment state has {n}", q.0.len());
    }
    Ok(())
}
