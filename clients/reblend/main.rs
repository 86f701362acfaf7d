//! `reblend`: offline tools — fit a model, blend trajectories, learn and evaluate the
//! metric, reproduce the paper's synthetic experiment.

mod args;
mod blend_cmd;
mod fit_cmd;
mod learn_cmd;
mod plot;
mod reproduce;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Reactive, task-specific manipulation by metric-weighted blending of demonstrated
/// movement primitives (Hangl et al., ICAR 2015).
#[derive(Parser)]
#[command(name = "reblend", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Fit a model (database of DMPs + metric) from a built-in task or recorded demonstrations.
    Fit(fit_cmd::FitArgs),
    /// Blend the database at a state q (optionally switching to q2 mid-run) and write the trajectory.
    Blend(blend_cmd::BlendArgs),
    /// Refine a model's metric by PoWER reinforcement learning at one state.
    Learn(learn_cmd::LearnArgs),
    /// Score blending methods (learned, initial, identity metric, nearest neighbour) at states.
    Eval(learn_cmd::EvalArgs),
    /// Reproduce an experiment of the paper: tables, JSON of every number, figures.
    Reproduce(reproduce::ReproduceArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Fit(a) => fit_cmd::run(a),
        Command::Blend(a) => blend_cmd::run(a),
        Command::Learn(a) => learn_cmd::learn(a),
        Command::Eval(a) => learn_cmd::eval(a),
        Command::Reproduce(a) => reproduce::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
