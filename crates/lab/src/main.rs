//! `reblend-lab`: the research commands. `reblend <verb>` runs this binary, so users type
//! `reblend reproduce …` as they always did.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use reblend_lab::{bench, bench_grains, bench_step, blend_cmd, demo, fit_cmd, learn_cmd, reproduce};

/// The research bench of reblend: experiments, the latency harness, the demo, offline tools.
#[derive(Parser)]
#[command(name = "reblend", bin_name = "reblend", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The latency harness: reblendd, lwr-sim and a streaming client against cyclictest's floor, idle and under load.
    ///
    /// Run as root for SCHED_FIFO and mlockall (otherwise every run is SCHED_OTHER and the
    /// summary says so); cyclictest (rt-tests) and stress-ng are installed with apt-get
    /// when missing. Writes one directory per scenario (.hgrm files, logs), plot_*.svg/png
    /// and summary.md into --out. See BENCHMARKS.md for a measured run.
    Bench(bench::BenchArgs),
    /// What one step of the blend costs, dense and pruned (k-d tree, `--prune EPS`), for generated databases of M entries in D dimensions, and how far apart the two are.
    ///
    /// One line per (M, D): step p50 / p99 / max in µs of each, the largest active set, the
    /// largest position difference and the pruned blend's own bound on it. BENCHMARKS.md
    /// gives a run.
    BenchStep(bench_step::BenchStepArgs),
    /// The physics pouring world's maize kernels: a heap's angle of repose, a silo's discharge against Beverloo's law, and pours beside the surrogate's, with what a physics step costs.
    ///
    /// Prints one line per scene (and writes them as JSON with --out); about 2 min on 2
    /// CPUs. BENCHMARKS.md gives a run.
    BenchGrains(bench_grains::BenchGrainsArgs),
    /// Run the whole system once: reblendd driving lwr-sim (a simulated LWR 4+ over FRI; `--robot loopback` runs the daemon alone) with the reaching model, a moving target, live status, a latency summary.
    Demo(demo::DemoArgs),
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
    reblend_cli::process::quiet_sigpipe();
    let result = match Cli::parse().command {
        Command::Bench(a) => bench::run(a),
        Command::BenchStep(a) => bench_step::run(a),
        Command::BenchGrains(a) => bench_grains::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Fit(a) => fit_cmd::run(a),
        Command::Blend(a) => blend_cmd::run(a),
        Command::Learn(a) => learn_cmd::learn(a),
        Command::Eval(a) => learn_cmd::eval(a),
        Command::Reproduce(a) => reproduce::run(a),
    };
    reblend_cli::process::exit_code(result)
}
