//! `reblend reproduce synthetic`: the paper's synthetic experiment (Sec. VI-A) —
//! Tables I and II, baselines, a generalisation summary over 200 random states, and
//! Figs. 1–3 — written to a directory. `reblend reproduce reaching`: Sec. VI-B executed on
//! lwr-sim through reblendd (`reproduce_reach.rs`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use reblend_maths::blend::WeightFilter;
use reblend_maths::learn::init::{self, InitMethod};
use reblend_maths::learn::power::{PowerConfig, Task as _, power};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_maths::rng::Rng;
use reblend_sim::tasks::obstacle::{self, ObstacleTask};
use serde::Serialize;

use crate::plot;

/// Which experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Experiment {
    /// Sec. VI-A: synthetic obstacle avoidance.
    Synthetic,
    /// Sec. VI-B: reaching, learned and evaluated by executing on lwr-sim through reblendd.
    Reaching,
    /// Sec. VI-C: pouring into a moving cup, executed on lwr-sim's pouring world through reblendd.
    Pouring,
    /// Issue 36: the reaching model executed on lwr-sim's moving table target, seen through
    /// its camera noise-free and with the default noise, latency and drops.
    Camera,
}

/// Arguments of `reblend reproduce`.
#[derive(clap::Args)]
pub struct ReproduceArgs {
    /// The experiment to reproduce.
    experiment: Experiment,
    /// Directory for tables.md, results.json and the figures (created if missing). Reaching
    /// and pouring write each execution as it ends, to executions.jsonl and pours.jsonl.
    #[arg(long)]
    out_dir: PathBuf,
    /// Seeds per RL state (synthetic only: Table I) [default: 10].
    #[arg(long)]
    seeds: Option<u64>,
    /// Held-out states the result is reported on (reaching: default 100; pouring: default 20).
    #[arg(long)]
    held_out: Option<usize>,
    /// PoWER updates (reaching: default 30; pouring: default 20).
    #[arg(long)]
    updates: Option<usize>,
    /// Validation states every choice is made on (pouring only) [default: 60].
    #[arg(long)]
    validation: Option<usize>,
    /// Robot link between reblendd and lwr-sim (reaching, pouring): "iceoryx2-board" (shared
    /// memory) or "fri-udp". In lockstep both give the same results [default: iceoryx2-board].
    #[arg(long, value_enum)]
    link: Option<crate::demo::FriLink>,
    /// Most learning states a candidate may learn at together, 1–8; 1 keeps to the paper's
    /// single state (reaching only). Each roll-out executes once per learning state
    /// [default: 8].
    #[arg(long)]
    max_learning_states: Option<usize>,
    /// Reaching only: the camera's noise on the target the daemon is given, standard
    /// deviation per coordinate in mm (0: the true target); errors are measured to the true
    /// target [default: 2].
    #[arg(long)]
    camera_noise_mm: Option<f64>,
    /// Seeded target paths, each executed through both cameras (camera only) [default: 10].
    #[arg(long)]
    paths: Option<usize>,
    /// Reaching and pouring: robots (reblendd + lwr-sim pairs, each on an instance of its
    /// own) the executions run on at once, at least 1. The results are the same for any
    /// number (each roll-out is self-contained, decision 0058) [default: the cores this
    /// process may use, std::thread::available_parallelism].
    #[arg(long)]
    robots: Option<usize>,
}

impl ReproduceArgs {
    /// The options given that `experiment` does not use (each is ignored there otherwise).
    fn not_applying(&self) -> Vec<&'static str> {
        let given = [
            ("--seeds", self.seeds.is_some(), [true, false, false, false]),
            ("--held-out", self.held_out.is_some(), [false, true, true, false]),
            ("--updates", self.updates.is_some(), [false, true, true, false]),
            ("--validation", self.validation.is_some(), [false, false, true, false]),
            ("--link", self.link.is_some(), [false, true, true, true]),
            ("--max-learning-states", self.max_learning_states.is_some(), [false, true, false, false]),
            ("--paths", self.paths.is_some(), [false, false, false, true]),
            ("--camera-noise-mm", self.camera_noise_mm.is_some(), [false, true, false, false]),
            ("--robots", self.robots.is_some(), [false, true, true, false]),
        ];
        let k = match self.experiment {
            Experiment::Synthetic => 0,
            Experiment::Reaching => 1,
            Experiment::Pouring => 2,
            Experiment::Camera => 3,
        };
        given.iter().filter(|(_, set, applies)| *set && !applies[k]).map(|(name, ..)| *name).collect()
    }
}

/// Table I states with the paper's initial reward, final reward and updates.
pub const TABLE1: [([f64; 2], f64, f64, usize); 6] = [
    ([0.6, 6.3], 0.42, 0.82, 5),
    ([1.4, 5.1], 0.84, 0.94, 7),
    ([1.4, 6.3], 0.84, 0.91, 9),
    ([1.5, 4.5], 0.64, 0.95, 9),
    ([1.9, 3.1], 0.16, 0.96, 6),
    ([1.9, 6.3], 0.28, 0.92, 9),
];
/// Table II states with the paper's reward (metric learned at (1.4, 5.1)).
pub const TABLE2: [([f64; 2], f64); 5] =
    [([1.4, 5.1], 0.92), ([0.6, 6.3], 0.93), ([0.5, 3.0], 0.83), ([2.5, 7.0], 0.77), ([1.5, 5.5], 0.93)];
const Q_LEARN: [f64; 2] = [1.4, 5.1];
const UPDATES: usize = 30;
const RANDOM_STATES: usize = 200;

#[derive(Serialize)]
struct InitComparison {
    method: InitMethod,
    m: Vec<Vec<f64>>,
    /// On the validation states (where the default is chosen).
    mean_reward_validation: f64,
    /// On the 200 reported states.
    mean_reward_random: f64,
}

#[derive(Serialize)]
struct Table1Row {
    q: [f64; 2],
    paper_initial: f64,
    paper_final: f64,
    paper_updates: usize,
    initial: f64,
    /// Seed-averaged reward of the mean parameters after each update (index 0 = initial).
    curve: Vec<f64>,
    final_mean: f64,
    final_min_seed: f64,
    /// First update at which the seed-averaged reward reaches the paper's final reward.
    updates_to_paper_final: Option<usize>,
    /// Updates until convergence: the first update from which on the seed-averaged reward
    /// stays within [`CONVERGED`] of its final value.
    updates_to_convergence: usize,
}

/// How close to its final value a reward curve must stay to count as converged.
const CONVERGED: f64 = 0.01;

/// The first update from which on `curve` stays within [`CONVERGED`] of its last value.
fn converged_at(curve: &[f64]) -> usize {
    let last = curve.last().copied().unwrap_or(0.0);
    curve.iter().rposition(|c| (c - last).abs() > CONVERGED).map_or(0, |u| u + 1)
}

#[derive(Serialize)]
struct Table2Row {
    q: [f64; 2],
    paper: f64,
    /// Mean over the seeds' metrics learned at (1.4, 5.1).
    learned: f64,
    initial: f64,
    identity: f64,
    nearest: f64,
}

#[derive(Serialize)]
struct Summary {
    method: &'static str,
    mean: f64,
    sd: f64,
    min: f64,
}

#[derive(Serialize)]
struct Results {
    default_init: InitMethod,
    power: PowerConfig,
    seeds: u64,
    inits: Vec<InitComparison>,
    table1: Vec<Table1Row>,
    table2: Vec<Table2Row>,
    random_states: Vec<[f64; 2]>,
    generalisation: Vec<Summary>,
    learned_metrics: Vec<Vec<Vec<f64>>>,
    seconds: f64,
}

fn summary(method: &'static str, r: &[f64]) -> Summary {
    let mean = r.iter().sum::<f64>() / r.len() as f64;
    let sd = (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / r.len() as f64).sqrt();
    Summary { method, mean, sd, min: r.iter().copied().fold(f64::INFINITY, f64::min) }
}

/// The 200 seeded random evaluation states in [0.6, 2.4] × [3.2, 6.8].
pub fn random_states() -> Vec<[f64; 2]> {
    let mut rng = Rng::new(2015);
    (0..RANDOM_STATES).map(|_| [rng.range(0.6, 2.4), rng.range(3.2, 6.8)]).collect()
}

/// 100 seeded validation states in the same box (another seed): the default
/// initialisation is chosen on them, never on the reported states.
pub fn validation_states() -> Vec<[f64; 2]> {
    let mut rng = Rng::new(4051);
    (0..100).map(|_| [rng.range(0.6, 2.4), rng.range(3.2, 6.8)]).collect()
}

pub fn run(a: ReproduceArgs) -> Result<()> {
    let unused = a.not_applying();
    if !unused.is_empty() {
        anyhow::bail!(
            "{} not used by reproduce {} (see reblend reproduce --help)",
            unused.join(", "),
            format!("{:?}", a.experiment).to_lowercase()
        );
    }
    let link = a.link.map_or(reblend_config::LinkKind::Iceoryx2Board, crate::demo::FriLink::kind);
    let robots = crate::pool::check_robots(a.robots.unwrap_or_else(crate::pool::default_robots))?;
    if a.experiment == Experiment::Pouring {
        return crate::reproduce_pour::run(crate::reproduce_pour::PourSettings {
            out_dir: a.out_dir,
            held_out: a.held_out.unwrap_or(20),
            updates: a.updates.unwrap_or(20),
            validation: a.validation.unwrap_or(60),
            link,
            robots,
        });
    }
    if a.experiment == Experiment::Camera {
        return crate::camera_trial::run(crate::camera_trial::CameraSettings {
            out_dir: a.out_dir,
            paths: a.paths.unwrap_or(10),
            link,
        });
    }
    if a.experiment == Experiment::Reaching {
        return crate::reproduce_reach::run(crate::reproduce_reach::ReachSettings {
            out_dir: a.out_dir,
            held_out: a.held_out.unwrap_or(100),
            updates: a.updates.unwrap_or(30),
            link,
            max_learning_states: a.max_learning_states.unwrap_or(8),
            camera_noise_mm: a.camera_noise_mm.unwrap_or(2.0),
            robots,
        });
    }
    let seeds = a.seeds.unwrap_or(10);
    if seeds == 0 {
        anyhow::bail!("--seeds must be at least 1");
    }
    synthetic(&a.out_dir, seeds)
}

/// Sec. VI-A with `seeds` seeds per RL state: tables, figures, results.json and tables.md in `out_dir`.
fn synthetic(out_dir: &Path, seeds: u64) -> Result<()> {
    let t0 = Instant::now();
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let model = obstacle::model()?;
    let task = ObstacleTask::new(&model.db)?;
    let cfg = PowerConfig { updates: UPDATES, ..PowerConfig::default() };
    let mut x = Synthetic { model, task, states: random_states(), cfg, seeds };
    let validation = validation_states();

    let inits = x.compare_inits(&validation)?;
    let (default_init, init_metric) = default_init(&inits)?;
    let (table1, convergence_seeds) = x.table1(&init_metric)?;
    let learned = x.learn_metrics(&init_metric)?;
    let table2 = x.table2(&learned, &init_metric);
    let generalisation = x.generalisation(&learned, &init_metric);
    x.figures(out_dir, &init_metric, &learned, &convergence_seeds)?;

    let results = Results {
        default_init,
        power: cfg,
        seeds,
        inits: inits.into_iter().map(|(c, _)| c).collect(),
        table1,
        table2,
        random_states: x.states.clone(),
        generalisation,
        learned_metrics: learned.iter().map(Metric::m_rows).collect(),
        seconds: t0.elapsed().as_secs_f64(),
    };
    write_results(out_dir, &results, t0)
}

/// What the synthetic experiment's steps share: the obstacle model and task, the reported
/// random states, the PoWER settings and the seeds per RL state.
struct Synthetic {
    model: Model,
    task: ObstacleTask,
    /// The [`RANDOM_STATES`] reported states.
    states: Vec<[f64; 2]>,
    cfg: PowerConfig,
    seeds: u64,
}

impl Synthetic {
    /// `f` at each reported random state, in order.
    fn over_states(&mut self, f: &mut dyn FnMut(&mut ObstacleTask, &[f64]) -> f64) -> Vec<f64> {
        self.states.iter().map(|q| f(&mut self.task, q)).collect()
    }

    /// The initialisations, compared on the validation and the random states.
    fn compare_inits(&mut self, validation: &[[f64; 2]]) -> Result<Vec<(InitComparison, Metric)>> {
        println!("initial metrics (eq. 5 distances on {} samples):", obstacle::SAMPLES);
        let d = init::distance_matrix(&self.model.db, obstacle::SAMPLES)?;
        let qm = init::states(&self.model.db);
        let mut inits = Vec::new();
        for (method, metric) in [
            (InitMethod::Mds, init::mds(&d, &qm)?),
            (InitMethod::Corner, init::corner(&d, &qm, 0)?),
            (InitMethod::Lsq, init::lsq(&d, &qm)?),
            (InitMethod::Identity, Metric::identity(2)),
        ] {
            let r = self.over_states(&mut |t, q| t.reward(q, &metric, 1.0));
            let mean = r.iter().sum::<f64>() / r.len() as f64;
            let v = validation.iter().map(|q| self.task.reward(q, &metric, 1.0)).sum::<f64>() / validation.len() as f64;
            println!(
                "  {method:?}: M = {:?}, mean reward on {} validation states {v:.4}, on the {RANDOM_STATES} reported states {mean:.4}",
                metric.m_rows(),
                validation.len()
            );
            inits.push((
                InitComparison { method, m: metric.m_rows(), mean_reward_validation: v, mean_reward_random: mean },
                metric,
            ));
        }
        Ok(inits)
    }

    /// Table I: RL at each of its states, every seed; its rows and the reward curves of
    /// each seed at (1.9, 3.1) (Fig. 2).
    fn table1(&mut self, init_metric: &Metric) -> Result<(Vec<Table1Row>, Vec<Vec<f64>>)> {
        let (cfg, seeds) = (self.cfg, self.seeds);
        let mut table1 = Vec::new();
        let mut convergence_seeds = Vec::new();
        for (q, p_init, p_final, p_updates) in TABLE1 {
            let mut curve = vec![0.0; UPDATES + 1];
            let mut finals = Vec::new();
            for seed in 1..=seeds {
                let r = power(&mut self.task, &q, init_metric, 1.0, &PowerConfig { seed, ..cfg }, |_| {})?;
                curve[0] += r.initial_reward;
                for h in &r.history {
                    curve[h.update] += h.mean_reward;
                }
                finals.push(r.history[UPDATES - 1].mean_reward);
                if q == [1.9, 3.1] {
                    convergence_seeds.push(
                        std::iter::once(r.initial_reward)
                            .chain(r.history.iter().map(|h| h.mean_reward))
                            .collect::<Vec<_>>(),
                    );
                }
            }
            for c in &mut curve {
                *c /= seeds as f64;
            }
            let final_mean = curve[UPDATES];
            let updates_to_paper_final = curve.iter().position(|&c| c >= p_final);
            let updates_to_convergence = converged_at(&curve);
            println!(
                "Table I {q:?}: initial {:.3} (paper {p_init}), final {final_mean:.4} (paper {p_final}), converged after {updates_to_convergence} updates (paper {p_updates}), reaches the paper's final after {}",
                curve[0],
                updates_to_paper_final.map_or("never".into(), |u| u.to_string())
            );
            table1.push(Table1Row {
                q,
                paper_initial: p_init,
                paper_final: p_final,
                paper_updates: p_updates,
                initial: curve[0],
                final_mean,
                final_min_seed: finals.iter().copied().fold(f64::INFINITY, f64::min),
                updates_to_paper_final,
                updates_to_convergence,
                curve,
            });
        }
        Ok((table1, convergence_seeds))
    }

    /// Metrics learned at (1.4, 5.1), one per seed: Table II and the generalisation summary.
    fn learn_metrics(&mut self, init_metric: &Metric) -> Result<Vec<Metric>> {
        let cfg = self.cfg;
        Ok((1..=self.seeds)
            .map(|seed| {
                power(&mut self.task, &Q_LEARN, init_metric, 1.0, &PowerConfig { seed, ..cfg }, |_| {})
                    .map(|r| r.metric)
            })
            .collect::<Result<_, _>>()?)
    }

    /// Table II: the metrics `learned` at (1.4, 5.1) used at its states, beside the others.
    fn table2(&mut self, learned: &[Metric], init_metric: &Metric) -> Vec<Table2Row> {
        let identity = Metric::identity(2);
        let task = &mut self.task;
        let table2: Vec<Table2Row> = TABLE2
            .iter()
            .map(|&(q, paper)| Table2Row {
                q,
                paper,
                learned: learned_mean(learned, task, &q),
                initial: task.reward(&q, init_metric, 1.0),
                identity: task.reward(&q, &identity, 1.0),
                nearest: task.reward_nearest(&q),
            })
            .collect();
        for r in &table2 {
            println!(
                "Table II {:?}: learned {:.4} (paper {}), initial {:.4}, identity {:.4}, NN {:.4}",
                r.q, r.learned, r.paper, r.initial, r.identity, r.nearest
            );
        }
        table2
    }

    /// The generalisation summary over the random states: nearest neighbour, identity,
    /// initial and learned metric.
    fn generalisation(&mut self, learned: &[Metric], init_metric: &Metric) -> Vec<Summary> {
        let identity = Metric::identity(2);
        let generalisation = vec![
            summary("nearest neighbour", &self.over_states(&mut |t, q| t.reward_nearest(q))),
            summary("identity metric", &self.over_states(&mut |t, q| t.reward(q, &identity, 1.0))),
            summary("initial metric", &self.over_states(&mut |t, q| t.reward(q, init_metric, 1.0))),
            summary("learned metric", &self.over_states(&mut |t, q| learned_mean(learned, t, q))),
        ];
        for s in &generalisation {
            println!("{RANDOM_STATES} random states, {}: mean {:.4} ± {:.4}, min {:.4}", s.method, s.mean, s.sd, s.min);
        }
        generalisation
    }

    /// Figs. 1–3 in `out_dir`, each written as soon as it is computed.
    fn figures(
        &mut self,
        out_dir: &Path,
        init_metric: &Metric,
        learned: &[Metric],
        convergence_seeds: &[Vec<f64>],
    ) -> Result<()> {
        let figs = plot::Figures { dir: out_dir.to_path_buf() };
        let fig1 = self.fig1_rows(init_metric)?;
        figs.fig1(&fig1)?;
        // Fig. 2 as the paper draws it: the trajectory at (1.9, 3.1) before RL and after the
        // first updates (seed 1), against the ground truth; the reward curve beside it.
        let q_fig2 = TABLE1[4].0;
        let after_updates = self.fig2_trajectories(&q_fig2, init_metric)?;
        figs.fig2(convergence_seeds, TABLE1[4].2, obstacle::ground_truth(&q_fig2).positions(), &after_updates)?;
        let switching = self.fig3_rows(learned)?;
        figs.fig3(&switching)
    }

    /// Fig. 1: ground truth, initial metric and after RL (seed 1) at the Table I states.
    fn fig1_rows(&mut self, init_metric: &Metric) -> Result<Vec<plot::Fig1Row>> {
        let cfg = self.cfg;
        let fig1_states: Vec<[f64; 2]> = TABLE1.iter().map(|r| r.0).collect();
        let mut fig1 = Vec::new();
        for q in &fig1_states {
            let gt = obstacle::ground_truth(q).positions().to_vec();
            let mut w = vec![0.0; self.model.db.len()];
            init_metric.weights(q, &self.model.db.qs_flat(), 1.0, &mut w);
            let initial = self.task.blend(&w).to_vec();
            let r = power(&mut self.task, q, init_metric, 1.0, &PowerConfig { seed: 1, ..cfg }, |_| {})?;
            r.metric.weights(q, &self.model.db.qs_flat(), 1.0, &mut w);
            let after = self.task.blend(&w).to_vec();
            fig1.push(plot::Fig1Row { q: *q, ground_truth: gt, initial, learned: after });
        }
        Ok(fig1)
    }

    /// Fig. 2's trajectories at `q_fig2`: before RL and after 1, 3, 10 and 30 updates (seed 1).
    fn fig2_trajectories(&mut self, q_fig2: &[f64; 2], init_metric: &Metric) -> Result<Vec<(&'static str, Vec<f64>)>> {
        let mut after_updates = Vec::new();
        struct Keep<'a>(&'a mut Vec<Metric>);
        impl reblend_maths::learn::power::Observer for Keep<'_> {
            fn update(&mut self, _: &reblend_maths::learn::power::UpdateRecord, m: &Metric, _: f64) {
                self.0.push(m.clone());
            }
        }
        let mut metrics = Vec::new();
        reblend_maths::learn::power::power_observed(
            &mut self.task,
            q_fig2,
            init_metric,
            1.0,
            &PowerConfig { seed: 1, ..self.cfg },
            &mut Keep(&mut metrics),
        )?;
        let mut w = vec![0.0; self.model.db.len()];
        let after = |u: usize| &metrics[u.min(metrics.len()) - 1];
        for (label, m) in [
            ("before RL", init_metric),
            ("after 1 update", after(1)),
            ("after 3", after(3)),
            ("after 10", after(10)),
            ("after 30", after(30)),
        ] {
            m.weights(q_fig2, &self.model.db.qs_flat(), 1.0, &mut w);
            after_updates.push((label, self.task.blend(&w).to_vec()));
        }
        Ok(after_updates)
    }

    /// Fig. 3: switching from (1.4, 6.0) to (1.4, 7.0) at 1.5 s with the first seed's
    /// learned metric, α_s = 0.8, 1.3 and a hard switch.
    fn fig3_rows(&self, learned: &[Metric]) -> Result<Vec<plot::SwitchRow>> {
        let mut switching = Vec::new();
        for (label, filter, alpha_s) in [
            ("α_s = 0.8", WeightFilter::First, 0.8),
            ("α_s = 1.3", WeightFilter::First, 1.3),
            ("hard switch", WeightFilter::None, 1.0),
        ] {
            let mut m = self.model.clone();
            m.alpha_s = alpha_s;
            m.metric = learned[0].clone();
            let mut p = m.policy(None, filter)?;
            let (pos, _) = p.rollout(&[1.4, 6.0], obstacle::DURATION, obstacle::SAMPLES, Some((1.5, &[1.4, 7.0])))?;
            let (a1, _) = p.rollout(&[1.4, 6.0], obstacle::DURATION, obstacle::SAMPLES, None)?;
            let (a2, _) = p.rollout(&[1.4, 7.0], obstacle::DURATION, obstacle::SAMPLES, None)?;
            switching.push(plot::SwitchRow { label, q1: a1, q2: a2, executed: pos });
        }
        Ok(switching)
    }
}

/// The best initialisation on the validation states (the identity aside): the default.
fn default_init(inits: &[(InitComparison, Metric)]) -> Result<(InitMethod, Metric)> {
    let best = inits
        .iter()
        .filter(|(c, _)| c.method != InitMethod::Identity)
        .max_by(|a, b| a.0.mean_reward_validation.total_cmp(&b.0.mean_reward_validation))
        .map(|(c, m)| (c.method, m.clone()))
        .context("no initialisation")?;
    let (default_init, _) = &best;
    println!("  → the default initialisation is {default_init:?} (best on the validation states)");
    Ok(best)
}

/// The mean reward at `q` over the metrics `learned` (one per seed).
fn learned_mean(learned: &[Metric], task: &mut ObstacleTask, q: &[f64]) -> f64 {
    learned.iter().map(|m| task.reward(q, m, 1.0)).sum::<f64>() / learned.len() as f64
}

/// Writes results.json and tables.md into `out_dir` and says so, with the time since `t0`.
fn write_results(out_dir: &Path, results: &Results, t0: Instant) -> Result<()> {
    let json_path = out_dir.join("results.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(results)? + "\n")
        .with_context(|| format!("writing {}", json_path.display()))?;
    let md_path = out_dir.join("tables.md");
    std::fs::write(&md_path, tables_md(results)).with_context(|| format!("writing {}", md_path.display()))?;
    println!(
        "wrote {} and {}, figures fig1–fig3 (.svg, .png) in {:.1} s",
        md_path.display(),
        json_path.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn tables_md(r: &Results) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Synthetic experiment (Sec. VI-A), reproduced\n");
    let _ = writeln!(
        s,
        "Written by `reblend reproduce synthetic` in {:.1} s. PoWER: {} updates, {} roll-outs per update, n_best = {}, σ = {}, seeds 1–{}; \
         rewards `exp(−d)` with d of eq. 5 on 4001 samples; the reward after an update is that of the *mean* parameters.\n",
        r.seconds, r.power.updates, r.power.rollouts, r.power.n_best, r.power.sigma, r.seeds
    );
    let _ = writeln!(
        s,
        "## Initial metric\n\n| method | M | mean reward, 100 validation states | mean reward, 200 reported states |\n|---|---|---|---|"
    );
    for c in &r.inits {
        let _ = writeln!(
            s,
            "| {:?} | {} | {:.4} | {:.4} |",
            c.method,
            fmt_2x2(&c.m, 3),
            c.mean_reward_validation,
            c.mean_reward_random
        );
    }
    let _ = writeln!(
        s,
        "\nDefault initialisation (best of MDS, corner, least squares on the validation states, seed 4051 — not the reported ones): **{:?}**.\n",
        r.default_init
    );
    let _ = writeln!(
        s,
        "## Table I — RL at each state\n\n\"Updates until convergence\", as the paper counts them: the first update from which on the seed-averaged reward stays within {CONVERGED} of its final value.\n\n| state | initial (paper) | final, mean of {} seeds (paper) | worst seed | updates until convergence (paper) | updates to reach the paper's final |\n|---|---|---|---|---|---|",
        r.seeds
    );
    for t in &r.table1 {
        let _ = writeln!(
            s,
            "| ({}, {}) | {:.3} ({}) | **{:.4}** ({}) | {:.4} | {} ({}) | {} |",
            t.q[0],
            t.q[1],
            t.initial,
            t.paper_initial,
            t.final_mean,
            t.paper_final,
            t.final_min_seed,
            t.updates_to_convergence,
            t.paper_updates,
            t.updates_to_paper_final.map_or("never".into(), |u| u.to_string()),
        );
    }
    let _ = writeln!(
        s,
        "\n## Table II — metric learned at (1.4, 5.1), used elsewhere\n\n| state | learned, mean of {} seeds (paper) | initial metric | identity | nearest neighbour |\n|---|---|---|---|---|",
        r.seeds
    );
    for t in &r.table2 {
        let _ = writeln!(
            s,
            "| ({}, {}) | **{:.4}** ({}) | {:.4} | {:.4} | {:.4} |",
            t.q[0], t.q[1], t.learned, t.paper, t.initial, t.identity, t.nearest
        );
    }
    let _ = writeln!(
        s,
        "\n## Generalisation — 200 seeded random states in [0.6, 2.4] × [3.2, 6.8]\n\n| method | mean reward | sd | worst | vs nearest neighbour |\n|---|---|---|---|---|"
    );
    let nn = r.generalisation[0].mean;
    for g in &r.generalisation {
        let _ = writeln!(s, "| {} | {:.4} | {:.4} | {:.4} | {:+.4} |", g.method, g.mean, g.sd, g.min, g.mean - nn);
    }
    let _ = writeln!(
        s,
        "\nNotes. Every \"learned\" figure in Table II and in this summary is the mean reward over the {} metrics learned at \
         (1.4, 5.1), one per seed. Our initial rewards are far above the paper's because the trajectory distances are read as \
         *squared* metric distances (`m_ij² = d_ij`, paper-notes.md); an update count of 0 in Table I means the initial metric \
         already beats the paper's final reward. (0.5, 3) and (2.5, 7) are database states on the border of the grid: there the \
         nearest neighbour *is* the demonstration (reward ≈ 1), while any blend mixes in neighbours from one side only.\n",
        r.seeds
    );
    let _ = writeln!(
        s,
        "## Figures\n\n- `fig1.svg`/`.png` — ground truth, initial metric and after RL at the six Table I states (seed 1).\n- `fig2.svg`/`.png` — Fig. 2 as the paper draws it: the trajectory at (1.9, 3.1) before RL and after 1, 3, 10 and 30 updates (seed 1) against the ground truth; beside it the reward of the mean parameters per update, each seed and their mean.\n- `fig3.svg`/`.png` — switching from (1.4, 6.0) to (1.4, 7.0) at 1.5 s with α_s = 0.8, 1.3 and a hard switch."
    );
    s
}

/// A 2 × 2 matrix given by its rows, as `[[a, b], [c, d]]` with `decimals` digits.
pub(crate) fn fmt_2x2(m: &[Vec<f64>], decimals: usize) -> String {
    let d = decimals;
    format!("[[{:.d$}, {:.d$}], [{:.d$}, {:.d$}]]", m[0][0], m[0][1], m[1][0], m[1][1])
}
