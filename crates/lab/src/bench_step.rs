//! `reblend bench-step`: what one step of the blend costs for a database of any size, dense
//! and pruned side by side on the same walk of `q`, and how far apart they are.
//!
//! The database is generated ([`generated::database`]: states uniform in `[0, 1]^D`), with
//! `α_m = 4 M^{2/D}`: the kernel's width is half the mean spacing `M^{−1/D}`, so a handful
//! of entries share the weight whatever `M` and `D`. Each tick (1 ms) `q` walks (σ 0.002
//! per coordinate), every 1,000 ticks it jumps to a random state, every 2,000 the movement
//! restarts (`--walk sines`: the daemon benchmark's stream instead); the target is set every
//! tick, as an environment stream at 1 kHz does. The two policies run the same walk one
//! after the other, every step timed (`--paced`: one step a millisecond, as in reblendd).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use reblend_maths::blend::{BlendOutput, BlendParams, BlendedPolicy, WeightFilter};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_maths::policy::Policy;
use reblend_maths::prune::{DEFAULT_TARGET_CAPACITY, PrunedPolicy};
use reblend_maths::rng::Rng;
use reblend_sim::tasks::generated;

use crate::args::Vector;

/// The pruned blend's ε benchmarked by default (here and in `reblend bench`'s db100k).
pub const DEFAULT_PRUNE: f64 = 1e-9;
/// The α_s \[1/s\] benchmarked by default.
pub const DEFAULT_ALPHA_S: f64 = 4.0;

/// `α_m = 4 M^{2/D}`: a kernel of half the mean spacing `M^{−1/D}` of `M` states uniform in
/// `[0, 1]^D`.
pub fn kernel_alpha_m(entries: usize, state_dim: usize) -> f64 {
    4.0 * (entries as f64).powf(2.0 / state_dim as f64)
}

/// `db` (generated) as a model for reblendd, with [`kernel_alpha_m`] and `alpha_s`.
pub fn generated_model(db: reblend_maths::db::TrajectoryDb, alpha_s: f64) -> Model {
    let (m, d) = (db.len(), db.state_dim());
    let mut model = Model::new(db, Some(format!("generated-{m}")));
    (model.alpha_m, model.alpha_s) = (kernel_alpha_m(m, d), alpha_s);
    model
}

/// Arguments of `reblend bench-step`.
#[derive(clap::Args)]
pub struct BenchStepArgs {
    /// Database sizes M, comma-separated (one line each, with every --state-dim).
    #[arg(long, default_value = "1000")]
    entries: Vector,
    /// State dimensions D, comma-separated.
    #[arg(long, default_value = "2")]
    state_dim: Vector,
    /// Degrees of freedom of every DMP.
    #[arg(long, default_value_t = 7)]
    dofs: usize,
    /// Basis functions of every DMP.
    #[arg(long, default_value_t = 30)]
    basis: usize,
    /// The pruned blend's ε (entries below ε of the strongest are left out); 0 runs the
    /// dense blend alone.
    #[arg(long, default_value_t = DEFAULT_PRUNE)]
    prune: f64,
    /// Skip the dense blend (no difference is measured): for sizes it cannot step in time.
    #[arg(long)]
    no_dense: bool,
    /// Ticks to run.
    #[arg(long, default_value_t = 3000)]
    ticks: usize,
    /// Weight filter.
    #[arg(long, default_value = "second")]
    filter: WeightFilter,
    /// α_s [1/s].
    #[arg(long, default_value_t = DEFAULT_ALPHA_S)]
    alpha_s: f64,
    /// Seed of the database and the walk.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The path of q: `random` (a random walk with jumps and restarts) or `sines` (the
    /// stream of `reblend bench`'s db100k client: incommensurate sines across the box, the
    /// movement never restarted).
    #[arg(long, default_value = "random")]
    walk: Walk,
    /// Sleep to the next 1 ms boundary between steps, as reblendd's tick does, so each step
    /// runs on the caches an idle period left (the default steps back to back).
    #[arg(long)]
    paced: bool,
    /// Also write the (first) generated database as a model file, with the α_m and α_s
    /// benchmarked, for reblendd.
    #[arg(long)]
    save_model: Option<PathBuf>,
}

/// The path of q (`--walk`).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Walk {
    /// A random walk (σ 0.002 a tick), a jump every 1,000 ticks, a restart every 2,000.
    Random,
    /// `q_k = 0.5 + 0.35 sin(w_k t)`, `w = 0.4, 0.9, 0.55, 1.3, 0.7` (cycled past 5-D).
    Sines,
}

/// The sines walk at `t` \[s\] in `d` dimensions: `reblend bench`'s db100k client streams
/// it too. Incommensurate frequencies \[rad/s\] across most of the unit box, cycled past
/// 5-D: the target set moves on, never still.
pub fn sines(t: f64, d: usize) -> Vec<f64> {
    const W: [f64; 5] = [0.4, 0.9, 0.55, 1.3, 0.7];
    (0..d).map(|j| 0.5 + 0.35 * (W[j % W.len()] * t).sin()).collect()
}

/// One configuration's figures.
struct Figures {
    dense: Option<[f64; 3]>,
    pruned: Option<[f64; 3]>,
    max_diff: f64,
    max_bound: f64,
    max_active: usize,
    /// Candidate caches the pruned blend built.
    rebuilds: u64,
}

/// Runs `reblend bench-step`.
pub fn run(a: BenchStepArgs) -> Result<()> {
    let sizes = whole(&a.entries.0, "--entries")?;
    let dims = whole(&a.state_dim.0, "--state-dim")?;
    if a.dofs == 0 || a.basis < 2 || a.ticks == 0 {
        bail!("--dofs must be ≥ 1, --basis ≥ 2 and --ticks ≥ 1");
    }
    if !(a.prune == 0.0 || (a.prune > 0.0 && a.prune < 1.0)) {
        bail!("--prune must be 0 (dense only) or in (0, 1), got {}", a.prune);
    }
    if a.prune == 0.0 && a.no_dense {
        bail!("--prune 0 with --no-dense leaves nothing to run");
    }
    if !(a.alpha_s.is_finite() && a.alpha_s > 0.0) {
        bail!("--alpha-s must be positive, got {}", a.alpha_s);
    }
    println!(
        "bench-step: {} DoF × {} basis, filter {}, α_s {} 1/s, ε {}, {} ticks of 1 ms; step times in µs (p50 / p99 / max)",
        a.dofs,
        a.basis,
        a.filter.name(),
        a.alpha_s,
        a.prune,
        a.ticks
    );
    let mut saved = a.save_model.is_none();
    for &m in &sizes {
        for &d in &dims {
            eprintln!("bench-step: generating {m} entries in {d}-D…");
            let db = generated::database(m, a.dofs, a.basis, d, a.seed).context("generating the database")?;
            let alpha_m = kernel_alpha_m(m, d);
            let params = BlendParams { alpha_m, alpha_s: a.alpha_s, filter: a.filter };
            if !saved && let Some(path) = &a.save_model {
                generated_model(db.clone(), a.alpha_s)
                    .save(path)
                    .with_context(|| format!("writing {}", path.display()))?;
                eprintln!("bench-step: wrote {}", path.display());
                saved = true;
            }
            let f = measure(&db, params, &a)?;
            let fmt = |t: Option<[f64; 3]>| {
                t.map_or("—".into(), |[p50, p99, max]| format!("{p50:.1} / {p99:.1} / {max:.1}"))
            };
            println!(
                "M {m:>6}  D {d}  α_m {alpha_m:>9.1}  dense {:>22}  pruned {:>20}  active ≤ {:>5}  rebuilds {:>5}  max |Δy| {}  bound {}",
                fmt(f.dense),
                fmt(f.pruned),
                f.max_active,
                f.rebuilds,
                if f.dense.is_some() && f.pruned.is_some() { format!("{:.1e} rad", f.max_diff) } else { "—".into() },
                if f.pruned.is_some() && f.dense.is_some() { format!("{:.1e} rad", f.max_bound) } else { "—".into() },
            );
        }
    }
    Ok(())
}

fn whole(v: &[f64], what: &str) -> Result<Vec<usize>> {
    v.iter()
        .map(|&x| {
            if x >= 1.0 && x.fract() == 0.0 && x <= 1e7 {
                Ok(x as usize)
            } else {
                bail!("{what}: {x} is not a whole number in [1, 10^7]")
            }
        })
        .collect()
}

/// The walk: `(restart, q)` per tick.
fn walk(kind: Walk, d: usize, ticks: usize, seed: u64) -> Vec<(bool, Vec<f64>)> {
    if kind == Walk::Sines {
        return (0..ticks).map(|k| (k == 0, sines(k as f64 * 1e-3, d))).collect();
    }
    let mut rng = Rng::new(seed ^ 0x5eed);
    let mut q: Vec<f64> = (0..d).map(|_| rng.uniform()).collect();
    (0..ticks)
        .map(|k| {
            let restart = k % 2000 == 0;
            if !restart {
                for v in q.iter_mut() {
                    *v = if k % 1000 == 0 { rng.uniform() } else { (*v + 0.002 * rng.normal()).clamp(0.0, 1.0) };
                }
            }
            (restart, q.clone())
        })
        .collect()
}

/// One pass of `policy` over `walk`: the step times \[µs\], and `seen(tick, policy, out)`
/// after each step. One policy at a time, so that neither evicts the other's data from the
/// caches (the dense blend of 10⁵ entries reads 170 MB a step).
fn pass(
    policy: &mut Policy,
    walk: &[(bool, Vec<f64>)],
    paced: bool,
    mut seen: impl FnMut(usize, &Policy, &BlendOutput),
) -> Result<Vec<f64>> {
    let mut out = policy.output();
    let mut times = Vec::with_capacity(walk.len());
    let start = Instant::now();
    for (k, (restart, q)) in walk.iter().enumerate() {
        if paced {
            let due = start + std::time::Duration::from_micros(k as u64 * 1000);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let t0 = Instant::now();
        if *restart {
            policy.restart(q)?;
        } else {
            policy.set_target(q)?;
        }
        policy.step(1e-3, &mut out)?;
        times.push(t0.elapsed().as_nanos() as f64 * 1e-3);
        seen(k, policy, &out);
        if k % 1000 == 999 {
            eprint!("\rbench-step: {}/{} ticks", k + 1, walk.len());
        }
    }
    eprintln!();
    Ok(times)
}

fn measure(db: &reblend_maths::db::TrajectoryDb, params: BlendParams, a: &BenchStepArgs) -> Result<Figures> {
    let (d, f, metric) = (db.state_dim(), a.dofs, Metric::identity(db.state_dim()));
    let walk = walk(a.walk, d, a.ticks, a.seed);
    let mut fig = Figures { dense: None, pruned: None, max_diff: 0.0, max_bound: 0.0, max_active: 0, rebuilds: 0 };
    // The dense pass first, its positions kept for the pruned pass to be compared with.
    let mut dense_y = Vec::new();
    let mut bounds = None;
    if !a.no_dense {
        let dense = BlendedPolicy::new(db, &metric, params)?;
        if a.prune > 0.0 {
            bounds = Some(dense.glide_bounds());
        }
        dense_y.reserve(a.ticks * f);
        let mut t = pass(&mut Policy::Dense(dense), &walk, a.paced, |_, _, out| dense_y.extend_from_slice(&out.y))?;
        fig.dense = percentiles(&mut t);
    }
    if a.prune > 0.0 {
        let pruned = PrunedPolicy::new(db, &metric, params, a.prune, DEFAULT_TARGET_CAPACITY)?;
        let mut policy = Policy::Pruned(Box::new(pruned));
        let mut t = pass(&mut policy, &walk, a.paced, |k, p, out| {
            let Policy::Pruned(p) = p else { return };
            fig.max_active = fig.max_active.max(p.active());
            if let Some(b) = &bounds {
                for n in 0..f {
                    fig.max_diff = fig.max_diff.max((dense_y[k * f + n] - out.y[n]).abs());
                    fig.max_bound = fig.max_bound.max(p.position_error_bound(b, n));
                }
            }
        })?;
        if let Policy::Pruned(p) = &policy {
            let stats = p.stats();
            fig.rebuilds = stats.rebuilds;
            if stats.overflows > 0 {
                eprintln!(
                    "bench-step: {} target sets overflowed their capacity (counted in the bound)",
                    stats.overflows
                );
            }
        }
        fig.pruned = percentiles(&mut t);
    }
    Ok(fig)
}

/// p50, p99 and max of `v` (sorted in place); `None` when empty.
fn percentiles(v: &mut [f64]) -> Option<[f64; 3]> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    Some([at(0.5), at(0.99), v[v.len() - 1]])
}
