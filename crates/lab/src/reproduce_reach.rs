//! `reblend reproduce reaching`: the reaching experiment of Sec. VI-B end to end, executed
//! on the simulated LWR 4+ through reblendd.
//!
//! 1. The 15 demonstrations (`reblend_sim::tasks::reach`, the generator of config/reach/),
//!    fitted with 30 basis functions; the initial metrics MDS and least squares.
//! 2. Three disjoint seeded sets of table positions: learning-state candidates, a
//!    validation set, and the held-out set that is reported. Every choice — the
//!    initialisation, σ, the learning states (one, as in the paper, or several whose mean
//!    reward is learned) — is made on the validation set with the kinematic shortcut
//!    (`ReachTask`, the pose a run settles to); nothing is tuned on the held-out states.
//! 3. PoWER with the chosen settings, twice on the same seed: offline (shortcut) and online,
//!    every roll-out executed on lwr-sim (lockstep) through reblendd.
//! 4. The held-out evaluation, executed: the online-learned metric against the nearest
//!    neighbour, the identity and the initial metric, each executed at every state; the
//!    kinematic error of the same metric beside each executed one.
//!
//! Every execution of steps 3 and 4 is written to `executions.jsonl` in the output
//! directory as it ends, so a run stopped by Ctrl-C or a fault keeps what it measured.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use reblend_maths::db::TrajectoryDb;
use reblend_maths::learn::init::{self, InitMethod};
use reblend_maths::learn::power::{MeanOver, Observer, PowerConfig, RolloutRecord, UpdateRecord, power_observed};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_maths::rng::Rng;
use reblend_sim::tasks::reach::{self, ReachTask};
use serde::Serialize;

use crate::robot_task::{JsonLines, RobotReach};
use crate::session::RobotSession;

/// The table: `[0.6, 1.0] × [0.5, 0.7]` m.
const TABLE: [[f64; 2]; 2] = [[0.6, 1.0], [0.5, 0.7]];
/// Roll-outs per update (the paper's 5).
const ROLLOUTS: usize = 5;
/// The σ candidates.
const SIGMAS: [f64; 4] = [0.3, 0.6, 1.0, 2.0];
/// Learning-state candidates.
const Q_RL_CANDIDATES: usize = 8;
/// Validation states.
const VALIDATION: usize = 200;
/// Seed of the learning runs.
const SEED: u64 = 1;
/// Every execution, one JSON line each as it ends, in the output directory.
const EXECUTIONS_LOG: &str = "executions.jsonl";

/// Settings of `reblend reproduce reaching`.
pub struct ReachSettings {
    /// Output directory.
    pub out_dir: PathBuf,
    /// Held-out states.
    pub held_out: usize,
    /// PoWER updates.
    pub updates: usize,
    /// Robot link of the session.
    pub link: reblend_config::LinkKind,
    /// Most learning states one candidate learns at (1: the paper's single state).
    pub max_learning_states: usize,
}

/// `n` seeded uniform table positions.
pub fn table_states(seed: u64, n: usize) -> Vec<[f64; 2]> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| [rng.range(TABLE[0][0], TABLE[0][1]), rng.range(TABLE[1][0], TABLE[1][1])]).collect()
}

/// Kinematic final error \[m\] of `metric`, `alpha_m` at `q`.
fn kinematic(task: &ReachTask, qs: &[f64], q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
    let mut w = vec![0.0; qs.len() / 2];
    metric.weights(q, qs, alpha_m, &mut w);
    reach::error(q, &task.final_pose(&w))
}

fn kinematic_nearest(task: &ReachTask, qs: &[f64], q: &[f64]) -> f64 {
    kinematic(task, qs, q, &Metric::identity(2), 1e10)
}

#[derive(Serialize, Clone, Copy)]
struct Stats {
    mean_mm: f64,
    sd_mm: f64,
    max_mm: f64,
}

fn stats(errors_m: &[f64]) -> Stats {
    let (mean, sd, max) = crate::robot_task::mean_sd_max(errors_m);
    Stats { mean_mm: 1e3 * mean, sd_mm: 1e3 * sd, max_mm: 1e3 * max }
}

#[derive(Serialize)]
struct Candidate {
    init: InitMethod,
    sigma: f64,
    /// The learning states: one (the paper's way), or the first k candidates, the reward
    /// of a roll-out then the mean over them.
    q_rl: Vec<[f64; 2]>,
    validation: Stats,
}

/// PoWER at one learning state, or at several through [`MeanOver`].
fn learn_at(
    task: &mut dyn reblend_maths::learn::power::Task,
    states: &[[f64; 2]],
    init: &Metric,
    cfg: &PowerConfig,
    observer: &mut dyn Observer,
) -> Result<reblend_maths::learn::power::PowerResult> {
    if let [q] = states {
        return Ok(power_observed(task, q, init, 1.0, cfg, observer)?);
    }
    let mut mean = MeanOver { inner: task, states: states.iter().map(|q| q.to_vec()).collect() };
    Ok(power_observed(&mut mean, &states[0], init, 1.0, cfg, observer)?)
}

fn fmt_states(states: &[[f64; 2]]) -> String {
    states.iter().map(|q| format!("({:.3}, {:.3})", q[0], q[1])).collect::<Vec<_>>().join(" ")
}

#[derive(Serialize)]
struct Method {
    name: &'static str,
    executed: Stats,
    kinematic: Stats,
    /// Largest |executed − kinematic| over the states \[mm\].
    max_abs_difference_mm: f64,
    mean_difference_mm: f64,
}

#[derive(Serialize)]
struct StateRow {
    q: [f64; 2],
    /// Executed error per method \[m\], in the order of `methods`.
    executed_m: Vec<f64>,
    /// Kinematic error per method \[m\].
    kinematic_m: Vec<f64>,
}

#[derive(Serialize)]
struct Curve {
    update: usize,
    offline: f64,
    online: f64,
}

#[derive(Serialize)]
struct Results {
    demonstrations: usize,
    basis: usize,
    demo_seconds: [f64; 2],
    updates: usize,
    rollouts: usize,
    n_best: usize,
    seed: u64,
    candidates: Vec<Candidate>,
    chosen: usize,
    tuned_identity_alpha: f64,
    tuned_identity_validation: Stats,
    curve: Vec<Curve>,
    curve_max_abs_difference: f64,
    learned_m: Vec<Vec<f64>>,
    learned_alpha_m: f64,
    /// `α_m M / (α_m M)_11`, the paper's eq. 15 normalisation.
    learned_m_normalised: Vec<Vec<f64>>,
    methods: Vec<Method>,
    nearest_over_learned: f64,
    held_out: Vec<StateRow>,
    executions: usize,
    /// Roll-outs executed again after a fault cut them short, with the causes.
    retried: Vec<String>,
    limited_ticks: u64,
    execution_wall_s: f64,
    sim_summary: String,
    seconds: f64,
}

struct Curves {
    rollouts: Vec<RolloutRecord>,
}

impl Observer for Curves {
    fn rollout(&mut self, r: &RolloutRecord) {
        self.rollouts.push(r.clone());
    }
}

struct OnlineProgress {
    rollouts: Vec<RolloutRecord>,
    total: usize,
}

impl Observer for OnlineProgress {
    fn rollout(&mut self, r: &RolloutRecord) {
        self.rollouts.push(r.clone());
    }
    fn update(&mut self, r: &UpdateRecord, _: &Metric, _: f64) {
        println!(
            "    online update {:>2}/{}: mean reward {:.5} (final error {:.2} mm)",
            r.update,
            self.total,
            r.mean_reward,
            -1e3 * r.mean_reward.ln()
        );
    }
}

fn write_rollouts(path: &std::path::Path, rows: &[RolloutRecord]) -> Result<()> {
    let mut s = String::from("update,rollout,z11,z12,z22,log_alpha_m,reward,final_error_mm\n");
    for r in rows {
        let theta: Vec<String> = r.theta.iter().map(|t| t.to_string()).collect();
        let _ = writeln!(s, "{},{},{},{},{}", r.update, r.rollout, theta.join(","), r.reward, -1e3 * r.reward.ln());
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

pub fn run(a: ReachSettings) -> Result<()> {
    if a.held_out < 10 || a.updates == 0 {
        bail!("--held-out must be at least 10 and --updates at least 1");
    }
    if !(1..=Q_RL_CANDIDATES).contains(&a.max_learning_states) {
        bail!("--max-learning-states must be 1 to {Q_RL_CANDIDATES}");
    }
    let t0 = Instant::now();
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("creating {}", a.out_dir.display()))?;

    println!("1/5 demonstrations: 15 IK reaches through a via-point, 10-14 s, fitted with 30 basis functions");
    let demos = reach::demo_states()
        .iter()
        .map(|q| reach::demonstration(q).map(|d| (q.to_vec(), d)))
        .collect::<Result<Vec<_>, String>>()
        .map_err(|e| anyhow::anyhow!(e))?;
    let db = TrajectoryDb::fit(&demos, 30)?;
    let qs = db.qs_flat();
    let task = ReachTask::new(&db).map_err(|e| anyhow::anyhow!(e))?;
    let d = init::distance_matrix(&db, 1001)?;
    let qm = init::states(&db);
    let inits = [(InitMethod::Mds, init::mds(&d, &qm)?), (InitMethod::Lsq, init::lsq(&d, &qm)?)];

    let q_rl_candidates = table_states(7, Q_RL_CANDIDATES);
    let validation = table_states(2024, VALIDATION);
    let held_out = table_states(2015, a.held_out);
    let mean_on =
        |states: &[[f64; 2]], f: &dyn Fn(&[f64]) -> f64| -> Vec<f64> { states.iter().map(|q| f(q)).collect() };

    // Learning-state sets: each candidate alone, and the first k of them together.
    let mut sets: Vec<Vec<[f64; 2]>> = q_rl_candidates.iter().map(|q| vec![*q]).collect();
    for k in 2..=a.max_learning_states {
        sets.push(q_rl_candidates[..k].to_vec());
    }
    println!(
        "2/5 choosing the initialisation, σ and the learning states on {VALIDATION} validation states ({} candidates, kinematic shortcut)",
        inits.len() * SIGMAS.len() * sets.len()
    );
    let cfg =
        PowerConfig { updates: a.updates, rollouts: ROLLOUTS, n_best: 8, sigma: 1.0, learn_alpha: true, seed: SEED };
    let mut candidates = Vec::new();
    let mut best: Option<(f64, usize, Metric, f64)> = None;
    for (init_method, init_metric) in &inits {
        for &sigma in &SIGMAS {
            for q_rl in &sets {
                let mut t = ReachTask::new(&db).map_err(|e| anyhow::anyhow!(e))?;
                let r = learn_at(
                    &mut t,
                    q_rl,
                    init_metric,
                    &PowerConfig { sigma, ..cfg },
                    &mut Curves { rollouts: Vec::new() },
                )?;
                let errs = mean_on(&validation, &|q| kinematic(&task, &qs, q, &r.metric, r.alpha_m));
                let s = stats(&errs);
                if best.as_ref().is_none_or(|b| s.mean_mm < b.0) {
                    best = Some((s.mean_mm, candidates.len(), r.metric.clone(), r.alpha_m));
                }
                candidates.push(Candidate { init: *init_method, sigma, q_rl: q_rl.clone(), validation: s });
            }
        }
    }
    let (_, chosen, _, _) = best.context("no candidate")?;
    let c = &candidates[chosen];
    let (sigma, q_rl) = (c.sigma, c.q_rl.clone());
    let init_metric = inits.iter().find(|(m, _)| *m == c.init).map(|(_, m)| m.clone()).context("init")?;
    println!(
        "    chosen: {:?} initialisation, σ = {sigma}, learning at {}: validation error {:.2} ± {:.2} mm",
        c.init,
        fmt_states(&q_rl),
        c.validation.mean_mm,
        c.validation.sd_mm
    );
    // The strongest simple baseline, also chosen on the validation set: the identity with
    // the best α_m of a log-spaced sweep (kinematic only).
    let (tuned_alpha, tuned_val) = (0..=60)
        .map(|k| 10f64.powf(k as f64 / 20.0))
        .map(|alpha| (alpha, stats(&mean_on(&validation, &|q| kinematic(&task, &qs, q, &Metric::identity(2), alpha)))))
        .min_by(|x, y| x.1.mean_mm.total_cmp(&y.1.mean_mm))
        .context("sweep")?;

    println!(
        "3/5 learning: offline (kinematic shortcut), then online on lwr-sim through reblendd, same seed ({} executions per roll-out)",
        q_rl.len()
    );
    let learn_cfg = PowerConfig { sigma, ..cfg };
    let mut offline_obs = Curves { rollouts: Vec::new() };
    let mut t = ReachTask::new(&db).map_err(|e| anyhow::anyhow!(e))?;
    let offline = learn_at(&mut t, &q_rl, &init_metric, &learn_cfg, &mut offline_obs)?;
    write_rollouts(&a.out_dir.join("rollouts_offline.csv"), &offline_obs.rollouts)?;

    let mut model = Model::new(db.clone(), Some("reach".into()));
    model.metric = init_metric.clone();
    model.alpha_m = 1.0;
    let work = std::env::temp_dir().join(format!("reblend-reproduce-reaching-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let model_path = work.join("initial.json");
    model.save(&model_path)?;
    let instance = format!("reproduce-{}", std::process::id());
    let session = RobotSession::start(&work.join("session"), &instance, &model_path, a.link)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
    }
    let mut robot: RobotReach = crate::learn_cmd::robot_task(&instance, &model_path, &model, stop.clone())?;
    let log = JsonLines::create(a.out_dir.join(EXECUTIONS_LOG), ("execution", "executions"))?;
    (robot.log, robot.phase) = (Some(log), "learning");
    let mut online_obs = OnlineProgress { rollouts: Vec::new(), total: a.updates };
    let online = learn_at(&mut robot, &q_rl, &init_metric, &learn_cfg, &mut online_obs)?;
    write_rollouts(&a.out_dir.join("rollouts_online.csv"), &online_obs.rollouts)?;
    let mut curve = vec![Curve { update: 0, offline: offline.initial_reward, online: online.initial_reward }];
    for (f, n) in offline.history.iter().zip(&online.history) {
        curve.push(Curve { update: f.update, offline: f.mean_reward, online: n.mean_reward });
    }
    let curve_max = curve.iter().map(|c| (c.offline - c.online).abs()).fold(0.0, f64::max);
    println!(
        "    reward curves: offline {:.5} → {:.5}, online {:.5} → {:.5}; largest difference over the updates {curve_max:.2e}",
        curve[0].offline, curve[a.updates].offline, curve[0].online, curve[a.updates].online
    );
    let (learned, learned_alpha) = (online.metric.clone(), online.alpha_m);
    let mut learned_model = model.clone();
    learned_model.initial_metric = Some(init_metric.clone());
    learned_model.metric = learned.clone();
    learned_model.alpha_m = learned_alpha;
    learned_model.save(&a.out_dir.join("model.json"))?;
    let normalised = crate::robot_task::normalised_m(&learned);
    println!("    {}", crate::robot_task::learned_metric_line(&learned, learned_alpha));

    println!(
        "4/5 the held-out evaluation, executed: {} states × 4 methods on lwr-sim through reblendd",
        held_out.len()
    );
    robot.phase = "held-out";
    let identity = Metric::identity(2);
    let names = ["learned (online)", "nearest neighbour", "identity, α_m = 1", "initial metric, α_m = 1"];
    let exec_t0 = Instant::now();
    let mut rows = Vec::new();
    for (k, q) in held_out.iter().enumerate() {
        let executed = vec![
            robot.error(q, &learned, learned_alpha),
            robot.error_nearest(q),
            robot.error(q, &identity, 1.0),
            robot.error(q, &init_metric, 1.0),
        ];
        if let Some(why) = robot.failed() {
            bail!("{why}");
        }
        let kinematic = vec![
            kinematic(&task, &qs, q, &learned, learned_alpha),
            kinematic_nearest(&task, &qs, q),
            kinematic(&task, &qs, q, &identity, 1.0),
            kinematic(&task, &qs, q, &init_metric, 1.0),
        ];
        if (k + 1) % 10 == 0 || k + 1 == held_out.len() {
            println!(
                "    {:>3}/{} states, {:.0} s: learned {:.2} mm, nearest neighbour {:.2} mm at ({:.3}, {:.3})",
                k + 1,
                held_out.len(),
                exec_t0.elapsed().as_secs_f64(),
                1e3 * executed[0],
                1e3 * executed[1],
                q[0],
                q[1]
            );
        }
        rows.push(StateRow { q: *q, executed_m: executed, kinematic_m: kinematic });
    }
    let execution_wall_s = exec_t0.elapsed().as_secs_f64();
    let executions = robot.executions.len();
    let retried = robot.retried.clone();
    let limited_ticks: u64 = robot.executions.iter().map(|e| e.limited_ticks).sum();
    let methods: Vec<Method> = names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let ex: Vec<f64> = rows.iter().map(|r| r.executed_m[i]).collect();
            let ki: Vec<f64> = rows.iter().map(|r| r.kinematic_m[i]).collect();
            let diffs: Vec<f64> = ex.iter().zip(&ki).map(|(e, k)| 1e3 * (e - k)).collect();
            Method {
                name,
                executed: stats(&ex),
                kinematic: stats(&ki),
                max_abs_difference_mm: diffs.iter().map(|d| d.abs()).fold(0.0, f64::max),
                mean_difference_mm: diffs.iter().sum::<f64>() / diffs.len() as f64,
            }
        })
        .collect();
    drop(robot);
    let sim_summary = session.finish().trim().to_string();
    let _ = std::fs::remove_dir_all(&work);

    println!("5/5 tables and figures");
    let results = Results {
        demonstrations: demos.len(),
        basis: 30,
        demo_seconds: [reach::duration(&[0.6, 0.5]), reach::duration(&[1.0, 0.5])],
        updates: a.updates,
        rollouts: ROLLOUTS,
        n_best: cfg.n_best,
        seed: SEED,
        candidates,
        chosen,
        tuned_identity_alpha: tuned_alpha,
        tuned_identity_validation: tuned_val,
        curve,
        curve_max_abs_difference: curve_max,
        learned_m: learned.m_rows(),
        learned_alpha_m: learned_alpha,
        learned_m_normalised: normalised,
        nearest_over_learned: methods[1].executed.mean_mm / methods[0].executed.mean_mm,
        methods,
        held_out: rows,
        executions,
        retried,
        limited_ticks,
        execution_wall_s,
        sim_summary,
        seconds: t0.elapsed().as_secs_f64(),
    };
    let mut states_csv = String::from("set,x,y\n");
    for (set, states) in [("q_rl_candidate", &q_rl_candidates), ("validation", &validation), ("held_out", &held_out)] {
        for q in states.iter() {
            let _ = writeln!(states_csv, "{set},{},{}", q[0], q[1]);
        }
    }
    std::fs::write(a.out_dir.join("states.csv"), states_csv)?;
    std::fs::write(a.out_dir.join("results.json"), serde_json::to_string_pretty(&results)? + "\n")?;
    std::fs::write(a.out_dir.join("tables.md"), tables_md(&results))?;
    let points = |i: usize| results.held_out.iter().map(|r| (r.q, 1e3 * r.executed_m[i])).collect::<Vec<_>>();
    crate::plot::reach_errors(
        &a.out_dir,
        &[("learned metric (online), executed", points(0)), ("nearest neighbour, executed", points(1))],
        &reach::demo_states(),
    )?;
    crate::plot::reach_learning(
        &a.out_dir,
        &results
            .curve
            .iter()
            .map(|c| (c.update as f64, -1e3 * c.offline.ln(), -1e3 * c.online.ln()))
            .collect::<Vec<_>>(),
    )?;
    println!("{}", summary_line(&results));
    println!(
        "wrote tables.md, results.json, states.csv, model.json, rollouts_*.csv and figures to {}",
        a.out_dir.display()
    );
    Ok(())
}

fn summary_line(r: &Results) -> String {
    format!(
        "held-out, executed ({} states): learned {:.2} ± {:.2} mm, nearest neighbour {:.2} ± {:.2} mm ({:.1}×), identity {:.1} mm, initial {:.1} mm; {:.0} s",
        r.held_out.len(),
        r.methods[0].executed.mean_mm,
        r.methods[0].executed.sd_mm,
        r.methods[1].executed.mean_mm,
        r.methods[1].executed.sd_mm,
        r.nearest_over_learned,
        r.methods[2].executed.mean_mm,
        r.methods[3].executed.mean_mm,
        r.seconds
    )
}

fn tables_md(r: &Results) -> String {
    let mut s = String::new();
    let c = &r.candidates[r.chosen];
    let _ = writeln!(s, "# Reaching (Sec. VI-B), executed on the simulated LWR 4+ through reblendd\n");
    let _ = writeln!(
        s,
        "Written by `reblend reproduce reaching --out-dir docs/results/reaching` in {:.0} s ({} executions on lwr-sim in lockstep, {:.0} s of them). \
         {} demonstrations (IK reaches through a via-point {} m above the target, {}–{} s), {} basis functions. PoWER: {} updates × {} roll-outs, \
         n_best = {}, log α_m learned, seed {}. Reward `1/exp‖e‖` on the final flange position; errors below are ‖e‖ in mm.\n",
        r.seconds,
        r.executions,
        r.execution_wall_s,
        r.demonstrations,
        reach::VIA_HEIGHT,
        r.demo_seconds[0],
        r.demo_seconds[1],
        r.basis,
        r.updates,
        r.rollouts,
        r.n_best,
        r.seed
    );
    let _ = writeln!(s, "{}\n", summary_line(r));
    let _ = writeln!(
        s,
        "## Held-out evaluation ({} seeded random table positions, no choice tuned on them)\n\n| method | executed error | kinematic error, same metric | max \\|executed − kinematic\\| |\n|---|---|---|---|",
        r.held_out.len()
    );
    for m in &r.methods {
        let _ = writeln!(
            s,
            "| {} | **{:.2} ± {:.2} mm** (max {:.1}) | {:.2} ± {:.2} mm | {:.3} mm |",
            m.name,
            m.executed.mean_mm,
            m.executed.sd_mm,
            m.executed.max_mm,
            m.kinematic.mean_mm,
            m.kinematic.sd_mm,
            m.max_abs_difference_mm
        );
    }
    let _ = writeln!(
        s,
        "\nPaper (real robot, 83 states): learned 13 ± 9 mm, nearest neighbour 36 ± 17 mm (2.8×). Here: nearest neighbour / learned = **{:.1}×**. \
         Limited ticks over all {} executions (homing included): {}. Roll-outs executed again because the daemon faulted during them: {}{}.\n",
        r.nearest_over_learned,
        r.executions,
        r.limited_ticks,
        r.retried.len(),
        if r.retried.is_empty() { String::new() } else { format!(" ({})", r.retried.join("; ")) }
    );
    let m = &r.learned_m;
    let n = &r.learned_m_normalised;
    let deviation = n[0][1].abs().max((n[1][1] - 1.0).abs());
    let verdict = if deviation <= 0.25 {
        format!(
            "within {deviation:.2} of the identity entry by entry: close to a multiple of the identity, as the paper found"
        )
    } else {
        format!("{deviation:.2} away from the identity in its largest entry: not a multiple of the identity")
    };
    let _ = writeln!(
        s,
        "## Learned metric\n\nM = [[{:.3}, {:.3}], [{:.3}, {:.3}]], α_m = {:.2}; normalised like eq. 15 (÷ M₁₁): **[[1, {:.3}], [{:.3}, {:.3}]]** \
         (paper: [[1, −0.17], [−0.17, 1.17]]) — {verdict}.\n",
        m[0][0], m[0][1], m[1][0], m[1][1], r.learned_alpha_m, n[0][1], n[1][0], n[1][1]
    );
    let _ = writeln!(
        s,
        "## Learning: offline shortcut vs executed, same seed\n\nReward of the mean parameters after each update (with several learning states, the mean of their rewards; \"error\" is −ln of it, in mm). Largest difference: {:.2e}.\n\n| update | offline | online (executed) |\n|---|---|---|",
        r.curve_max_abs_difference
    );
    for c in &r.curve {
        let _ = writeln!(
            s,
            "| {} | {:.6} ({:.3} mm) | {:.6} ({:.3} mm) |",
            c.update,
            c.offline,
            -1e3 * c.offline.ln(),
            c.online,
            -1e3 * c.online.ln()
        );
    }
    let _ = writeln!(
        s,
        "\n## Choices, made on {} validation states (kinematic shortcut)\n\nCandidates: MDS or least-squares initialisation × σ × the learning states — each of {} seeded candidate states alone (the paper's way), or the first k of them together, a roll-out's reward then the mean over the k executions (beyond the paper). \
         Chosen: **{:?}** initialisation, **σ = {}**, learning at **{}**: {:.2} ± {:.2} mm on the validation set. \
         For comparison, the identity with the best α_m of a sweep on the validation set (α_m = {:.0} m⁻²) gives {:.2} ± {:.2} mm there.\n\n| init | σ | learning states | validation error |\n|---|---|---|---|",
        VALIDATION,
        Q_RL_CANDIDATES,
        c.init,
        c.sigma,
        fmt_states(&c.q_rl),
        c.validation.mean_mm,
        c.validation.sd_mm,
        r.tuned_identity_alpha,
        r.tuned_identity_validation.mean_mm,
        r.tuned_identity_validation.sd_mm
    );
    for c in &r.candidates {
        let _ = writeln!(
            s,
            "| {:?} | {} | {} | {:.2} ± {:.2} mm |",
            c.init,
            c.sigma,
            fmt_states(&c.q_rl),
            c.validation.mean_mm,
            c.validation.sd_mm
        );
    }
    let _ = writeln!(
        s,
        "\n## Files\n\n- `states.csv` — the learning-state candidates, the validation and the held-out states (seeds 7, 2024, 2015).\n\
         - `rollouts_offline.csv`, `rollouts_online.csv` — every roll-out: update, roll-out (0 = the mean parameters), θ, reward.\n\
         - `model.json` — the online-learned model.\n\
         - `reach_errors.svg`/`.png` — executed error over the table, learned vs nearest neighbour (crosses: demonstrations).\n\
         - `reach_learning.svg`/`.png` — the offline and the executed learning curve.\n\
         - `results.json` — everything above, and each held-out state's errors."
    );
    s
}
