//! `reblend reproduce pouring`: the pouring experiment of Sec. VI-C end to end, executed on
//! the simulated LWR 4+ (lwr-sim with its pouring world) through reblendd.
//!
//! 1. The 12 demonstrations of the scripted expert (`reblend_sim::tasks::pour`, the generator of
//!    config/pour/), fitted with the paper's 74 basis functions; the initial metrics MDS and
//!    least squares from the trajectory distances.
//! 2. Disjoint seeded state sets: learning-state candidates, a validation set, the held-out
//!    set that is reported, and validation scenes of a moving cup. Every choice — the
//!    initialisation, σ, the learning states — is made on the validation set with the
//!    in-process pour ([`PourTask`], the same blend and world at 1 kHz); the held-out states
//!    and the reported moving-cup trials are never looked at before.
//! 3. PoWER with the chosen settings (in-process: step 4 measures it against execution).
//! 4. The held-out evaluation, executed: the learned metric, and the nearest neighbour as the
//!    paper ran it — the [`NN_CANDIDATES`] entries nearest to `q` each executed alone at
//!    cup B's position, the best kept; every learned pour is also run in-process with the
//!    same noise seed, and the difference is reported.
//! 5. The moving cup, executed: cup B from 0.9 to 1.3 m while pouring 0.3 kg at three speeds,
//!    its position streamed by lwr-sim at 10 Hz; and the amount changed during a pour.
//!
//! Every executed pour is written to `pours.jsonl` in the output directory as it ends, so a
//! run stopped by Ctrl-C or a fault keeps what it measured.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use crate::pour_execution::{evaluate_held_out, finish, moving_cup, start_robot};
use crate::pour_report::{Candidate, Results, Stats, stats};
use anyhow::{Context, Result, bail};
use reblend_maths::db::TrajectoryDb;
use reblend_maths::learn::init::{self, InitMethod};
use reblend_maths::learn::power::{Observer, PowerConfig, PowerResult, RolloutRecord, power_observed};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_maths::rng::Rng;
use reblend_sim::tasks::pour::{self, PourTask, Scene};

/// Roll-outs per update (the paper's 5).
const ROLLOUTS: usize = 5;
/// The σ candidates.
const SIGMAS: [f64; 3] = [0.3, 1.0, 3.0];
/// Learning-state candidates: each alone (the paper's way), or all of them together, a
/// roll-out's reward then that of the mean error over them ([`pour::PourOver`]).
pub(crate) const Q_RL_CANDIDATES: usize = 6;
/// How many of the candidates are tried alone.
pub(crate) const SINGLE_CANDIDATES: usize = 2;
/// Seed of the learning runs.
const SEED: u64 = 1;
/// The balance's noise seed (`lwr-sim --pour-seed`).
pub(crate) const NOISE_SEED: u64 = 1;
/// Entries the nearest-neighbour baseline executes per state.
pub const NN_CANDIDATES: usize = 3;
/// The amount poured while cup B moves (the paper's 0.3 kg).
pub(crate) const MOVING_M: f64 = 0.3;
/// When cup B starts moving: as the tilt begins \[s\].
pub(crate) const MOVE_AT: f64 = 4.5;
/// The α_s candidates \[1/s\].
const GLIDES: [f64; 8] = [0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0];

/// Settings of `reblend reproduce pouring`.
pub struct PourSettings {
    /// Output directory.
    pub out_dir: PathBuf,
    /// Held-out states.
    pub held_out: usize,
    /// PoWER updates.
    pub updates: usize,
    /// Validation states.
    pub validation: usize,
    /// Robot link of the sessions.
    pub link: reblend_config::LinkKind,
    /// Robots the executions run on at once ([`crate::pool`]); the results do not depend on it.
    pub robots: usize,
}

/// `n` seeded uniform states in the paper's ranges.
pub fn pour_states(seed: u64, n: usize) -> Vec<[f64; 2]> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| [rng.range(pour::M_RANGE.0, pour::M_RANGE.1), rng.range(pour::X_RANGE.0, pour::X_RANGE.1)]).collect()
}

struct Quiet;
impl Observer for Quiet {}

struct Keep(Vec<RolloutRecord>);
impl Observer for Keep {
    fn rollout(&mut self, r: &RolloutRecord) {
        self.0.push(r.clone());
    }
}

/// The pouring error \[kg\] the balance shows, in-process.
fn balance_error(task: &mut PourTask, q: &[f64; 2], metric: &Metric, alpha_m: f64) -> Result<(f64, f64)> {
    let r = task.run(&Scene::still(q[0], q[1]), metric, alpha_m).map_err(|e| anyhow::anyhow!(e))?;
    Ok(((r.balance - q[0]).abs(), r.masses.spilled))
}

/// Demonstrations: each state with its trajectory.
type Demos = Vec<(Vec<f64>, reblend_maths::trajectory::Trajectory)>;
/// A candidate: the initialisation, its metric, σ and the learning states.
type Job = (InitMethod, Metric, f64, Vec<[f64; 2]>);

/// The expert's demonstrations, fitted with 74 basis functions, and the demonstrations.
pub fn fit_model() -> Result<(Model, Demos)> {
    let demos = pour::demo_states()
        .iter()
        .map(|q| pour::demonstration(q).map(|(d, _)| (q.to_vec(), d)))
        .collect::<Result<Vec<_>, String>>()
        .map_err(|e| anyhow::anyhow!(e))?;
    let db = TrajectoryDb::fit(&demos, 74)?;
    Ok((Model::new(db, Some("pour".into())), demos))
}

pub fn run(a: PourSettings) -> Result<()> {
    if a.held_out < 3 || a.updates == 0 || a.validation < 3 {
        bail!("--held-out and --validation must be at least 3 and --updates at least 1");
    }
    crate::pool::check_robots(a.robots)?;
    let t0 = Instant::now();
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("creating {}", a.out_dir.display()))?;

    println!("1/6 demonstrations: the scripted expert pours at 12 states; fitted with 74 basis functions");
    let (mut model, demos) = fit_model()?;
    let durations: Vec<f64> = demos.iter().map(|d| d.1.duration()).collect();
    let db = model.db.clone();
    let d = init::distance_matrix(&db, 1001)?;
    let qm = init::states(&db);
    let fast = std::sync::Arc::new(pour::StaticPour::new(&model.db).map_err(|e| anyhow::anyhow!(e))?);
    let raw_inits = [
        (InitMethod::Mds, init::mds(&d, &qm)?),
        (InitMethod::Lsq, init::lsq(&d, &qm)?),
        (InitMethod::Identity, Metric::identity(2)),
    ];

    let q_rl_candidates = pour_states(7, Q_RL_CANDIDATES);
    let validation = pour_states(2024, a.validation);
    let held_out = pour_states(2015, a.held_out);
    let mut sets: Vec<Vec<[f64; 2]>> = q_rl_candidates.iter().take(SINGLE_CANDIDATES).map(|q| vec![*q]).collect();
    sets.push(q_rl_candidates.clone());
    let cfg =
        PowerConfig { updates: a.updates, rollouts: ROLLOUTS, n_best: 8, sigma: 1.0, learn_alpha: true, seed: SEED };
    let bench = Bench { model: &model, fast: &fast, validation: &validation, cfg };
    let (inits, init_alphas) = scaled_inits(&bench, &raw_inits)?;
    let choice = choose(&bench, &inits, &sets)?;

    println!("3/6 learning with the chosen settings (in-process; step 4 measures it against execution)");
    let c = &choice.candidates[choice.chosen];
    let init_metric = inits.iter().find(|(m, _)| *m == c.init).map(|(_, m)| m.clone()).context("init")?;
    let mut keep = Keep(Vec::new());
    let learned_run = bench.learn(&init_metric, c.sigma, &c.q_rl, &mut keep)?;
    let learned = keep_learned(&a, &mut model, &init_metric, &learned_run, &keep, &choice.metrics[choice.chosen])?;
    let (glide_table, alpha_s) = choose_glide(&model, &learned)?;

    model.alpha_s = alpha_s;
    model.save(&a.out_dir.join("model.json"))?;

    println!("4/6 the held-out evaluation, executed on lwr-sim through reblendd: {} states", held_out.len());
    let mut rig = start_robot(&a, &model, alpha_s)?;
    let held = evaluate_held_out(&mut rig, &db, &held_out, &learned)?;

    println!(
        "5/6 the moving cup and a changed amount, executed (cup B's position streamed by lwr-sim at 10 Hz, α_s = {alpha_s:.2} 1/s)"
    );
    let trials = moving_cup(&a, &mut rig, db.len(), &learned)?;
    let executed = finish(rig)?;

    println!("6/6 tables and figures");
    let (ls, ns, rows) = (held.ls, held.ns, held.rows);
    let results = Results {
        demonstrations: pour::demo_states(),
        demo_seconds: [
            durations.iter().copied().fold(f64::INFINITY, f64::min),
            durations.iter().copied().fold(0.0, f64::max),
        ],
        basis: 74,
        updates: a.updates,
        rollouts: ROLLOUTS,
        seed: SEED,
        candidates: choice.candidates,
        chosen: choice.chosen,
        tuned_identity_alpha: choice.tuned_alpha,
        tuned_identity_validation: choice.tuned_val,
        learned_m: learned.metric.m_rows(),
        learned_alpha_m: learned.alpha_m,
        learned_m_normalised: learned.normalised,
        learning_curve: learned.curve,
        learned: ls,
        learned_max_spilled_kg: rows.iter().map(|r| r.learned_spilled).fold(0.0, f64::max),
        nearest: ns,
        nearest_max_spilled_kg: rows.iter().map(|r| r.nn[r.nn_best].3).fold(0.0, f64::max),
        nearest_over_learned: ns.mean_kg / ls.mean_kg.max(1e-12),
        held_out: rows,
        inprocess_max_abs_caught_difference_kg: held.caught_diff,
        inprocess_balance_mismatches: held.mismatches,
        alpha_s,
        glide_validation: glide_table,
        initial_alpha: init_alphas,
        trials,
        executions: executed.executions,
        retried: executed.retried,
        limited_ticks: executed.limited,
        rt_allocations: executed.rt_allocations,
        execution_wall_s: executed.wall,
        sim_summary: executed.sim_summary,
        seconds: t0.elapsed().as_secs_f64(),
    };
    crate::pour_report::write(&results, &a)
}

/// What the in-process steps share: the model, its static pour, the validation states and
/// the PoWER settings.
struct Bench<'a> {
    model: &'a Model,
    fast: &'a Arc<pour::StaticPour>,
    validation: &'a [[f64; 2]],
    cfg: PowerConfig,
}

impl Bench<'_> {
    /// The model's pour in-process, sharing the static pour.
    fn task(&self) -> Result<PourTask> {
        Ok(PourTask::new(self.model, NOISE_SEED).map_err(|e| anyhow::anyhow!(e))?.sharing(self.fast.clone()))
    }

    /// The validation error of `metric` at `alpha`, in-process, and the most spilled.
    fn evaluate(&self, metric: &Metric, alpha: f64) -> Result<(Stats, f64)> {
        let mut t = self.task()?;
        let mut errs = Vec::new();
        let mut spill: f64 = 0.0;
        for q in self.validation {
            let (e, s) = balance_error(&mut t, q, metric, alpha)?;
            errs.push(e);
            spill = spill.max(s);
        }
        Ok((stats(&errs), spill))
    }

    /// PoWER in-process from `init` with `sigma` at the learning states `q_rl` (their mean
    /// error when several).
    fn learn(&self, init: &Metric, sigma: f64, q_rl: &[[f64; 2]], obs: &mut dyn Observer) -> Result<PowerResult> {
        let mut t = self.task()?;
        let cfg = PowerConfig { sigma, ..self.cfg };
        if let [q] = q_rl {
            return Ok(power_observed(&mut t, q, init, 1.0, &cfg, obs)?);
        }
        let mut over = pour::PourOver { inner: &mut t, states: q_rl.to_vec() };
        Ok(power_observed(&mut over, &q_rl[0], init, 1.0, &cfg, obs)?)
    }
}

/// The initial metrics, each with its α_m of the sweep and validation error.
type ScaledInits = (Vec<(InitMethod, Metric)>, Vec<(InitMethod, f64, f64)>);

/// Each initial metric scaled by the α_m of a sweep best on the validation set.
fn scaled_inits(bench: &Bench, raw_inits: &[(InitMethod, Metric)]) -> Result<ScaledInits> {
    // An initial metric's scale is arbitrary (trajectory distances in rad against states in
    // kg and m): each starts from the α_m of a sweep that is best on the validation set,
    // folded into Z (√α_m Z with α_m = 1), so PoWER refines from there.
    let mut inits = Vec::new();
    let mut init_alphas = Vec::new();
    for (method, z) in raw_inits {
        let mut best: Option<(f64, f64)> = None;
        for k in 0..=10 {
            let alpha = 10f64.powf(k as f64 / 2.0);
            let (v, _) = bench.evaluate(z, alpha)?;
            if best.is_none_or(|b| v.mean_kg < b.1) {
                best = Some((alpha, v.mean_kg));
            }
        }
        let (alpha, v) = best.context("sweep")?;
        println!("    {method:?} initial metric: best α_m of the sweep {alpha:.3} (validation {v:.4} kg)");
        let scaled: Vec<f64> = z.z().iter().map(|x| x * alpha.sqrt()).collect();
        inits.push((*method, Metric::from_z(2, &scaled)?));
        init_alphas.push((*method, alpha, v));
    }
    Ok((inits, init_alphas))
}

/// Step 2's outcome: every candidate validated, the chosen one, and the tuned identity.
struct Choice {
    candidates: Vec<Candidate>,
    /// Each candidate's learned metric and α_m.
    metrics: Vec<(Metric, f64)>,
    chosen: usize,
    tuned_alpha: f64,
    tuned_val: Stats,
}

/// Step 2: every initialisation × σ × learning states learned and validated, the best chosen.
fn choose(bench: &Bench, inits: &[(InitMethod, Metric)], sets: &[Vec<[f64; 2]>]) -> Result<Choice> {
    println!(
        "2/6 choosing the initialisation, σ and the learning states on {} validation states ({} candidates, in-process pours)",
        bench.validation.len(),
        inits.len() * SIGMAS.len() * sets.len()
    );
    let mut jobs: Vec<Job> = Vec::new();
    for (m, z) in inits {
        for &sigma in &SIGMAS {
            for q in sets {
                jobs.push((*m, z.clone(), sigma, q.clone()));
            }
        }
    }
    let (candidates, metrics) = learn_candidates(bench, &jobs)?;
    let chosen = (0..candidates.len())
        .min_by(|&i, &j| candidates[i].validation.mean_kg.total_cmp(&candidates[j].validation.mean_kg))
        .context("no candidate")?;
    let c = &candidates[chosen];
    println!(
        "    chosen: {:?}, σ = {}, learning at {:?}: validation {:.4} ± {:.4} kg",
        c.init, c.sigma, c.q_rl, c.validation.mean_kg, c.validation.sd_kg
    );
    let (tuned_alpha, tuned_val) = tuned_identity(bench)?;
    Ok(Choice { candidates, metrics, chosen, tuned_alpha, tuned_val })
}

/// The candidates and their learned metrics and α_m.
type Learnt = (Vec<Candidate>, Vec<(Metric, f64)>);

/// Every job learned and validated on two workers, in the jobs' order.
fn learn_candidates(bench: &Bench, jobs: &[Job]) -> Result<Learnt> {
    // Two workers: the candidates are independent.
    let results: Vec<Result<(Candidate, Metric, f64)>> = std::thread::scope(|s| {
        let chunks: Vec<Vec<(usize, &Job)>> =
            (0..2).map(|w| jobs.iter().enumerate().filter(|(i, _)| i % 2 == w).collect()).collect();
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|chunk| {
                s.spawn(move || {
                    chunk.into_iter().map(|(i, job)| learn_candidate(bench, i, job)).collect::<Vec<Result<_>>>()
                })
            })
            .collect();
        let mut all: Vec<Result<(usize, Candidate, Metric, f64)>> =
            handles.into_iter().flat_map(|h| h.join().expect("a candidate worker panicked")).collect();
        all.sort_by_key(|r| r.as_ref().map_or(usize::MAX, |x| x.0));
        all.into_iter().map(|r| r.map(|(_, c, m, a)| (c, m, a))).collect()
    });
    let mut candidates = Vec::new();
    let mut metrics = Vec::new();
    for r in results {
        let (c, m, al) = r?;
        candidates.push(c);
        metrics.push((m, al));
    }
    Ok((candidates, metrics))
}

/// Candidate `i` (from 0) learned in-process and validated, with its metric and α_m.
fn learn_candidate(bench: &Bench, i: usize, job: &Job) -> Result<(usize, Candidate, Metric, f64)> {
    let (init, z, sigma, q_rl) = job;
    let r = bench.learn(z, *sigma, q_rl, &mut Quiet)?;
    let (v, spill) = bench.evaluate(&r.metric, r.alpha_m)?;
    println!(
        "    candidate {:>2}: {init:?}, σ = {sigma}, {} learning state(s): validation {:.4} ± {:.4} kg",
        i + 1,
        q_rl.len(),
        v.mean_kg,
        v.sd_kg
    );
    Ok((
        i,
        Candidate { init: *init, sigma: *sigma, q_rl: q_rl.clone(), validation: v, validation_max_spill_kg: spill },
        r.metric,
        r.alpha_m,
    ))
}

/// The strongest simple baseline, chosen on the validation set too: the identity with
/// the best α_m of a sweep.
fn tuned_identity(bench: &Bench) -> Result<(f64, Stats)> {
    let mut tuned: Option<(f64, Stats)> = None;
    for k in 0..=8 {
        let alpha = 10f64.powf(1.0 + k as f64 / 2.0);
        let (s, _) = bench.evaluate(&Metric::identity(2), alpha)?;
        if tuned.as_ref().is_none_or(|t| s.mean_kg < t.1.mean_kg) {
            tuned = Some((alpha, s));
        }
    }
    tuned.context("sweep")
}

/// The metric learned with the chosen settings.
pub(crate) struct Learned {
    pub(crate) metric: Metric,
    pub(crate) alpha_m: f64,
    /// The reward of the mean parameters, initially and after each update.
    curve: Vec<f64>,
    /// M ÷ M₁₁.
    normalised: Vec<Vec<f64>>,
}

/// Step 3's learning kept: `rollouts.csv`, the model with the learned metric, its curve.
fn keep_learned(
    a: &PourSettings,
    model: &mut Model,
    init_metric: &Metric,
    learned_run: &PowerResult,
    keep: &Keep,
    chosen: &(Metric, f64),
) -> Result<Learned> {
    let (learned, learned_alpha) = (learned_run.metric.clone(), learned_run.alpha_m);
    assert_eq!((&learned, learned_alpha), (&chosen.0, chosen.1), "the learner is deterministic");
    let mut curve = vec![learned_run.initial_reward];
    curve.extend(learned_run.history.iter().map(|h| h.mean_reward));
    let mut rows_csv = String::from("update,rollout,z11,z12,z22,log_alpha_m,reward\n");
    for r in &keep.0 {
        let th: Vec<String> = r.theta.iter().map(|t| t.to_string()).collect();
        let _ = writeln!(rows_csv, "{},{},{},{}", r.update, r.rollout, th.join(","), r.reward);
    }
    std::fs::write(a.out_dir.join("rollouts.csv"), rows_csv)?;
    model.initial_metric = Some(init_metric.clone());
    model.metric = learned.clone();
    model.alpha_m = learned_alpha;
    model.save(&a.out_dir.join("model.json"))?;
    let normalised = crate::robot_task::normalised_m(&learned);
    println!(
        "    {}; reward {:.1} → {:.1}",
        crate::robot_task::learned_metric_line(&learned, learned_alpha),
        curve[0],
        curve[curve.len() - 1]
    );
    Ok(Learned { metric: learned, alpha_m: learned_alpha, curve, normalised })
}

/// The α_s candidates' table (α_s, error, ticks over the velocity limits) and the chosen α_s.
type Glide = (Vec<(f64, Stats, u64)>, f64);

/// How fast the weights glide when the state moves (eq. 12's α_s), chosen on moving
/// scenes of their own: other amounts, directions and speeds than the reported trials.
fn choose_glide(model: &Model, learned: &Learned) -> Result<Glide> {
    let glide_scenes = [
        Scene::moving(0.2, 1.3, 0.9, MOVE_AT, 0.4 / 10.0),
        Scene::moving(0.35, 1.3, 0.9, MOVE_AT, 0.4 / 5.0),
        Scene::moving(0.25, 0.9, 1.3, 6.0, 0.4 / 6.0),
        Scene::moving(0.1, 1.0, 1.25, 5.0, 0.05),
    ];
    let mut glide_table = Vec::new();
    for alpha_s in GLIDES {
        let mut t = PourTask::new(model, NOISE_SEED).map_err(|e| anyhow::anyhow!(e))?;
        t.glide.1 = alpha_s;
        let mut errs = Vec::new();
        let mut over = 0;
        for sc in &glide_scenes {
            let r = t.run(sc, &learned.metric, learned.alpha_m).map_err(|e| anyhow::anyhow!(e))?;
            errs.push((r.balance - sc.m).abs());
            over += r.over_limits;
        }
        glide_table.push((alpha_s, stats(&errs), over));
    }
    let alpha_s = glide_table
        .iter()
        .filter(|g| g.2 == 0)
        .min_by(|a, b| a.1.mean_kg.total_cmp(&b.1.mean_kg))
        .map(|g| g.0)
        .context("no α_s kept the validation scenes within the velocity limits")?;
    println!(
        "    α_s on {} moving validation scenes: {}; chosen {alpha_s} 1/s",
        glide_scenes.len(),
        glide_table.iter().map(|g| format!("{} → {:.4} kg", g.0, g.1.mean_kg)).collect::<Vec<_>>().join(", ")
    );
    Ok((glide_table, alpha_s))
}
