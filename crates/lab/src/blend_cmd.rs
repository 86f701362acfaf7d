//! `reblend blend`: run the blended policy offline at a state q, optionally switching
//! to q2 mid-run, and write the trajectory as CSV.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use reblend_maths::blend::WeightFilter;
use reblend_maths::metric::Metric;
use reblend_sim::tasks::obstacle;

use crate::args::{Task, Vector, check_dim, load_model};

/// Which metric to blend with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MetricChoice {
    /// The metric stored in the model.
    Model,
    /// The Euclidean metric M = I.
    Identity,
}

/// Arguments of `reblend blend`.
#[derive(clap::Args)]
pub struct BlendArgs {
    /// Model file; without it the built-in task's database is built in memory with the
    /// identity metric (no learning: fit and learn a model for the paper's blend).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Built-in task to use when no --model is given.
    #[arg(long, conflicts_with = "model", default_value = "obstacle")]
    task: Task,
    /// Environment state, comma-separated (e.g. 1.4,5.1 for the obstacle task: p, h).
    #[arg(long, allow_hyphen_values = true)]
    q: Vector,
    /// Metric used for the weights.
    #[arg(long, value_enum, default_value = "model")]
    metric: MetricChoice,
    /// Time [s] at which the environment state changes to --q2.
    #[arg(long, requires = "q2", allow_negative_numbers = true)]
    switch_at: Option<f64>,
    /// Environment state after the switch.
    #[arg(long, requires = "switch_at", allow_hyphen_values = true)]
    q2: Option<Vector>,
    /// α_s of eq. 12 [1/s] [default: the model's].
    #[arg(long, allow_negative_numbers = true)]
    alpha_s: Option<f64>,
    /// Weight filter at a switch: eq. 12 (first), critically damped (second), or none.
    #[arg(long, default_value = "first")]
    filter: WeightFilter,
    /// Duration [s] [default: the blended duration at q].
    #[arg(long, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Control rate [Hz].
    #[arg(long, default_value_t = 1000.0, allow_negative_numbers = true)]
    rate: f64,
    /// Write t, positions and velocities per control period to this CSV file.
    #[arg(long)]
    csv: Option<PathBuf>,
}

pub fn run(a: BlendArgs) -> Result<()> {
    let mut model = load_model(a.model.as_deref(), Some(a.task))?;
    check_dim("--q", &a.q, &model)?;
    if let Some(q2) = &a.q2 {
        check_dim("--q2", q2, &model)?;
    }
    if !(a.rate.is_finite() && a.rate >= 1.0 && a.rate <= 100_000.0) {
        bail!("--rate must be between 1 and 100000 Hz, got {}", a.rate);
    }
    if let Some(s) = a.alpha_s {
        if !(s.is_finite() && s > 0.0) {
            bail!("--alpha-s must be a positive number of 1/s, got {s}");
        }
        model.alpha_s = s;
    }
    let identity = Metric::identity(model.db.state_dim());
    let metric = match a.metric {
        MetricChoice::Model => &model.metric,
        MetricChoice::Identity => &identity,
    };
    let mut policy = model.policy(Some(metric), a.filter)?;
    policy.restart(&a.q.0)?;
    let duration = a.duration.unwrap_or(policy.duration());
    if !(duration.is_finite() && duration > 0.0 && duration <= 3600.0) {
        bail!("--duration must be positive and at most 3600 s, got {duration}");
    }
    if let Some(s) = a.switch_at
        && !(s.is_finite() && s >= 0.0 && s < duration)
    {
        bail!("--switch-at must lie in [0, {}) s, got {s}", (duration * 1e6).round() / 1e6);
    }
    let dt = 1.0 / a.rate;
    let samples = (duration / dt).round() as usize + 1;
    let switch = a.switch_at.zip(a.q2.as_ref().map(|q| q.0.as_slice()));
    let (pos, vel) = policy.rollout(&a.q.0, (samples - 1) as f64 * dt, samples, switch)?;
    let f = policy.dofs();

    println!(
        "blended {} entries at q = {:?} for {:.3} s at {} Hz ({} samples, {} DoF, filter {:?}, α_s = {} 1/s)",
        policy.entries(),
        a.q.0,
        (samples - 1) as f64 * dt,
        a.rate,
        samples,
        f,
        a.filter,
        model.alpha_s
    );
    let is_obstacle = model.task.as_deref() == Some(obstacle::NAME);
    if is_obstacle && switch.is_none() && samples == obstacle::SAMPLES {
        println!("reward against eq. 14 ground truth: {:.4}", obstacle::reward(&a.q.0, &pos));
    }
    if let Some((at, _)) = switch {
        report_switch(&pos, &vel, f, dt, at);
    }
    if let Some(path) = &a.csv {
        write_csv(path, &pos, &vel, f, dt).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Prints the largest per-period change of position and velocity within 50 ms after the
/// switch next to the largest in the 50 ms before it: what a filter keeps continuous.
fn report_switch(pos: &[f64], vel: &[f64], f: usize, dt: f64, at: f64) {
    let k = (at / dt).round() as usize;
    let win = ((0.05 / dt).round() as usize).max(1);
    let samples = pos.len() / f;
    let max_step = |v: &[f64], from: usize, to: usize| {
        (from.max(1)..to.min(samples))
            .flat_map(|i| (0..f).map(move |n| (v[i * f + n] - v[(i - 1) * f + n]).abs()))
            .fold(0.0f64, f64::max)
    };
    println!("switch at {at} s — largest change per control period (all DoF):");
    println!(
        "  position: {:.3e} before, {:.3e} after    velocity: {:.3e} before, {:.3e} after",
        max_step(pos, k.saturating_sub(win), k + 1),
        max_step(pos, k + 1, k + 1 + win),
        max_step(vel, k.saturating_sub(win), k + 1),
        max_step(vel, k + 1, k + 1 + win)
    );
}

fn write_csv(path: &std::path::Path, pos: &[f64], vel: &[f64], f: usize, dt: f64) -> Result<()> {
    let file = std::fs::File::create(path)?;
    let mut w = std::io::BufWriter::new(file);
    write!(w, "t")?;
    for n in 0..f {
        write!(w, ",pos{n}")?;
    }
    for n in 0..f {
        write!(w, ",vel{n}")?;
    }
    writeln!(w)?;
    for (k, (p, v)) in pos.chunks_exact(f).zip(vel.chunks_exact(f)).enumerate() {
        write!(w, "{}", k as f64 * dt)?;
        for x in p.iter().chain(v) {
            write!(w, ",{x}")?;
        }
        writeln!(w)?;
    }
    w.flush()?;
    Ok(())
}
