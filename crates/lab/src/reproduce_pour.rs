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
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::robot::{Executor, PourExecution};
use anyhow::{Context, Result, bail};
use reblend_maths::db::TrajectoryDb;
use reblend_maths::learn::init::{self, InitMethod};
use reblend_maths::learn::power::{Observer, PowerConfig, RolloutRecord};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_maths::rng::Rng;
use reblend_sim::tasks::pour::{self, PourTask, Scene};
use serde::Serialize;

use crate::robot_task::JsonLines;
use crate::session::RobotSession;

/// Roll-outs per update (the paper's 5).
const ROLLOUTS: usize = 5;
/// The σ candidates.
const SIGMAS: [f64; 3] = [0.3, 1.0, 3.0];
/// Learning-state candidates: each alone (the paper's way), or all of them together, a
/// roll-out's reward then that of the mean error over them ([`pour::PourOver`]).
const Q_RL_CANDIDATES: usize = 6;
/// How many of the candidates are tried alone.
const SINGLE_CANDIDATES: usize = 2;
/// Seed of the learning runs.
const SEED: u64 = 1;
/// The balance's noise seed (`lwr-sim --pour-seed`).
const NOISE_SEED: u64 = 1;
/// Entries the nearest-neighbour baseline executes per state.
pub const NN_CANDIDATES: usize = 3;
/// The amount poured while cup B moves (the paper's 0.3 kg).
const MOVING_M: f64 = 0.3;
/// When cup B starts moving: as the tilt begins \[s\].
const MOVE_AT: f64 = 4.5;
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
    /// Robot link of the session.
    pub link: reblend_config::LinkKind,
}

/// `n` seeded uniform states in the paper's ranges.
pub fn pour_states(seed: u64, n: usize) -> Vec<[f64; 2]> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| [rng.range(pour::M_RANGE.0, pour::M_RANGE.1), rng.range(pour::X_RANGE.0, pour::X_RANGE.1)]).collect()
}

#[derive(Serialize, Clone, Copy)]
struct Stats {
    mean_kg: f64,
    sd_kg: f64,
    max_kg: f64,
}

fn stats(errors: &[f64]) -> Stats {
    let (mean_kg, sd_kg, max_kg) = crate::robot_task::mean_sd_max(errors);
    Stats { mean_kg, sd_kg, max_kg }
}

#[derive(Serialize)]
struct Candidate {
    init: InitMethod,
    sigma: f64,
    q_rl: Vec<[f64; 2]>,
    validation: Stats,
    validation_max_spill_kg: f64,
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

#[derive(Serialize)]
struct HeldOutRow {
    q: [f64; 2],
    learned_balance: f64,
    learned_caught: f64,
    learned_spilled: f64,
    /// The same pour in-process, same noise seed.
    inprocess_balance: f64,
    inprocess_caught: f64,
    /// The nearest-neighbour candidates: entry, its state, the balance, spilled.
    nn: Vec<(usize, [f64; 2], f64, f64)>,
    nn_best: usize,
}

#[derive(Serialize)]
struct Trial {
    name: String,
    scene: [f64; 8],
    balance: f64,
    caught: f64,
    spilled: f64,
    error_kg: f64,
    limited_ticks: u64,
    rt_allocations: u64,
    inprocess_caught: f64,
    trace_csv: String,
}

#[derive(Serialize)]
struct Results {
    demonstrations: Vec<[f64; 2]>,
    demo_seconds: [f64; 2],
    basis: usize,
    updates: usize,
    rollouts: usize,
    seed: u64,
    candidates: Vec<Candidate>,
    chosen: usize,
    tuned_identity_alpha: f64,
    tuned_identity_validation: Stats,
    learned_m: Vec<Vec<f64>>,
    learned_alpha_m: f64,
    learned_m_normalised: Vec<Vec<f64>>,
    learning_curve: Vec<f64>,
    held_out: Vec<HeldOutRow>,
    learned: Stats,
    learned_max_spilled_kg: f64,
    nearest: Stats,
    nearest_max_spilled_kg: f64,
    nearest_over_learned: f64,
    inprocess_max_abs_caught_difference_kg: f64,
    inprocess_balance_mismatches: usize,
    alpha_s: f64,
    /// α_s candidates on the moving validation scenes: α_s, error, ticks over the velocity limits.
    glide_validation: Vec<(f64, Stats, u64)>,
    /// Each initial metric's α_m from the sweep and its validation error.
    initial_alpha: Vec<(InitMethod, f64, f64)>,
    trials: Vec<Trial>,
    executions: usize,
    /// Pours executed again after a fault cut them short, with the causes.
    retried: Vec<String>,
    limited_ticks: u64,
    rt_allocations: u64,
    execution_wall_s: f64,
    sim_summary: String,
    seconds: f64,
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

/// Every pour executed, one JSON line each as it ends, in the output directory: what a run
/// stopped by Ctrl-C or a fault had measured is kept (`results.json` is written at the end).
const POURS_LOG: &str = "pours.jsonl";

/// One line of [`POURS_LOG`].
#[derive(Serialize)]
struct PourLine<'a> {
    /// Its number ([`Executor::pours`]), the balance's noise seed's offset.
    pour: u64,
    /// Which step executed it, for what.
    what: &'a str,
    /// The scene ([`Scene::encode`]).
    scene: [f64; 8],
    /// The balance and where the corn is, read at Done \[kg\].
    balance: f64,
    caught: f64,
    spilled: f64,
    left: f64,
    limited_ticks: u64,
    wall_s: f64,
}

struct Robot {
    /// Its pour count ([`Executor::pours`]) is the executions', and the last one's number.
    exec: Executor,
    /// Every pour it executed ([`POURS_LOG`]).
    log: JsonLines,
    limited: u64,
    wall: f64,
    /// Pours executed again after a fault cut them short, with the causes.
    retried: Vec<String>,
    /// Set by Ctrl-C: the pour in progress stops the arm and the experiment ends.
    stop: Arc<AtomicBool>,
}

impl Robot {
    /// `scene` poured with the blend of `metric`, logged as `what`.
    fn pour(&mut self, what: &str, scene: &Scene, metric: &Metric, alpha_m: f64, watch: bool) -> Result<PourExecution> {
        self.count(what, scene, &mut |e| e.execute_pour(scene, metric, alpha_m, watch))
    }

    /// Entry `qi` executed alone (the nearest neighbour's candidates) while the world pours
    /// `scene` with cup B where it is: the state held at `qi` (no stream), the metric so
    /// sharp only that entry counts.
    fn pour_entry(&mut self, what: &str, scene: &Scene, qi: &[f64; 2]) -> Result<PourExecution> {
        let held = scene.without_stream();
        self.count(what, &held, &mut |e| e.execute_pour_at(&held, qi, &Metric::identity(2), 1e10))
    }

    /// The last pour executed, run in `twin`: the same scene, metric and balance noise (the
    /// noise seed follows the pour's number).
    fn twin(&self, twin: &mut PourTask, scene: &Scene, metric: &Metric, alpha_m: f64) -> Result<pour::PourRun> {
        twin.pours = self.exec.pours() - 1;
        twin.run(scene, metric, alpha_m).map_err(|e| anyhow::anyhow!(e))
    }

    /// Runs one pour (again after a fault, like every executed roll-out), counts it and
    /// logs it. A pour that fails says where the ones before it are.
    fn count(
        &mut self,
        what: &str,
        scene: &Scene,
        f: &mut dyn FnMut(&mut Executor) -> Result<PourExecution, reblend_client::ClientError>,
    ) -> Result<PourExecution> {
        let x = crate::robot_task::retrying(&mut self.exec, &self.stop, &mut self.retried, "executing a pour", f)
            .map_err(|e| anyhow::anyhow!("{e} ({})", self.log.kept()))?;
        self.limited += x.execution.limited_ticks;
        self.wall += x.execution.wall_s;
        let r = &x.reading;
        self.log.push(&PourLine {
            pour: self.exec.pours(),
            what,
            scene: scene.encode(),
            balance: r.balance,
            caught: r.caught,
            spilled: r.spilled,
            left: r.left,
            limited_ticks: x.execution.limited_ticks,
            wall_s: x.execution.wall_s,
        })?;
        Ok(x)
    }
}

pub fn run(a: PourSettings) -> Result<()> {
    if a.held_out < 3 || a.updates == 0 || a.validation < 3 {
        bail!("--held-out and --validation must be at least 3 and --updates at least 1");
    }
    let t0 = Instant::now();
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("creating {}", a.out_dir.display()))?;

    println!("1/6 demonstrations: the scripted expert pours at 12 states; fitted with 74 basis functions");
    let (mut model, demos) = fit_model()?;
    let durations: Vec<f64> = demos.iter().map(|d| d.1.duration()).collect();
    let db = model.db.clone();
    let d = init::distance_matrix(&db, 1001)?;
    let qm = init::states(&db);
    let fast = std::sync::Arc::new(pour::StaticPour::new(&model.db).map_err(|e| anyhow::anyhow!(e))?);
    let task = |m: &Model| -> Result<PourTask> {
        Ok(PourTask::new(m, NOISE_SEED).map_err(|e| anyhow::anyhow!(e))?.sharing(fast.clone()))
    };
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
    let evaluate = |metric: &Metric, alpha: f64| -> Result<(Stats, f64)> {
        let mut t = task(&model)?;
        let mut errs = Vec::new();
        let mut spill: f64 = 0.0;
        for q in &validation {
            let (e, s) = balance_error(&mut t, q, metric, alpha)?;
            errs.push(e);
            spill = spill.max(s);
        }
        Ok((stats(&errs), spill))
    };
    // An initial metric's scale is arbitrary (trajectory distances in rad against states in
    // kg and m): each starts from the α_m of a sweep that is best on the validation set,
    // folded into Z (√α_m Z with α_m = 1), so PoWER refines from there.
    let mut inits = Vec::new();
    let mut init_alphas = Vec::new();
    for (method, z) in &raw_inits {
        let mut best: Option<(f64, f64)> = None;
        for k in 0..=10 {
            let alpha = 10f64.powf(k as f64 / 2.0);
            let (v, _) = evaluate(z, alpha)?;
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
    println!(
        "2/6 choosing the initialisation, σ and the learning states on {} validation states ({} candidates, in-process pours)",
        validation.len(),
        inits.len() * SIGMAS.len() * sets.len()
    );
    let mut jobs: Vec<Job> = Vec::new();
    for (m, z) in &inits {
        for &sigma in &SIGMAS {
            for q in &sets {
                jobs.push((*m, z.clone(), sigma, q.clone()));
            }
        }
    }
    let learn = |init: &Metric,
                 sigma: f64,
                 q_rl: &[[f64; 2]],
                 obs: &mut dyn Observer|
     -> Result<reblend_maths::learn::power::PowerResult> {
        let mut t = task(&model)?;
        let cfg = PowerConfig { sigma, ..cfg };
        if let [q] = q_rl {
            return Ok(reblend_maths::learn::power::power_observed(&mut t, q, init, 1.0, &cfg, obs)?);
        }
        let mut over = pour::PourOver { inner: &mut t, states: q_rl.to_vec() };
        Ok(reblend_maths::learn::power::power_observed(&mut over, &q_rl[0], init, 1.0, &cfg, obs)?)
    };
    // Two workers: the candidates are independent.
    let results: Vec<Result<(Candidate, Metric, f64)>> = std::thread::scope(|s| {
        let chunks: Vec<Vec<(usize, &Job)>> =
            (0..2).map(|w| jobs.iter().enumerate().filter(|(i, _)| i % 2 == w).collect()).collect();
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|chunk| {
                let (learn, evaluate) = (&learn, &evaluate);
                s.spawn(move || {
                    chunk
                        .into_iter()
                        .map(|(i, (init, z, sigma, q_rl))| {
                            let r = learn(z, *sigma, q_rl, &mut Quiet)?;
                            let (v, spill) = evaluate(&r.metric, r.alpha_m)?;
                            println!(
                                "    candidate {:>2}: {init:?}, σ = {sigma}, {} learning state(s): validation {:.4} ± {:.4} kg",
                                i + 1,
                                q_rl.len(),
                                v.mean_kg,
                                v.sd_kg
                            );
                            Ok((i, Candidate { init: *init, sigma: *sigma, q_rl: q_rl.clone(), validation: v, validation_max_spill_kg: spill }, r.metric, r.alpha_m))
                        })
                        .collect::<Vec<Result<_>>>()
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
    let chosen = (0..candidates.len())
        .min_by(|&i, &j| candidates[i].validation.mean_kg.total_cmp(&candidates[j].validation.mean_kg))
        .context("no candidate")?;
    let c = &candidates[chosen];
    println!(
        "    chosen: {:?}, σ = {}, learning at {:?}: validation {:.4} ± {:.4} kg",
        c.init, c.sigma, c.q_rl, c.validation.mean_kg, c.validation.sd_kg
    );
    // The strongest simple baseline, chosen on the validation set too: the identity with
    // the best α_m of a sweep.
    let mut tuned: Option<(f64, Stats)> = None;
    for k in 0..=8 {
        let alpha = 10f64.powf(1.0 + k as f64 / 2.0);
        let (s, _) = evaluate(&Metric::identity(2), alpha)?;
        if tuned.as_ref().is_none_or(|t| s.mean_kg < t.1.mean_kg) {
            tuned = Some((alpha, s));
        }
    }
    let (tuned_alpha, tuned_val) = tuned.context("sweep")?;

    println!("3/6 learning with the chosen settings (in-process; step 4 measures it against execution)");
    let init_metric = inits.iter().find(|(m, _)| *m == c.init).map(|(_, m)| m.clone()).context("init")?;
    let mut keep = Keep(Vec::new());
    let learned_run = learn(&init_metric, c.sigma, &c.q_rl, &mut keep)?;
    let (learned, learned_alpha) = (learned_run.metric.clone(), learned_run.alpha_m);
    assert_eq!((&learned, learned_alpha), (&metrics[chosen].0, metrics[chosen].1), "the learner is deterministic");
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

    // How fast the weights glide when the state moves (eq. 12's α_s), chosen on moving
    // scenes of their own: other amounts, directions and speeds than the reported trials.
    let glide_scenes = [
        Scene::moving(0.2, 1.3, 0.9, MOVE_AT, 0.4 / 10.0),
        Scene::moving(0.35, 1.3, 0.9, MOVE_AT, 0.4 / 5.0),
        Scene::moving(0.25, 0.9, 1.3, 6.0, 0.4 / 6.0),
        Scene::moving(0.1, 1.0, 1.25, 5.0, 0.05),
    ];
    let mut glide_table = Vec::new();
    for alpha_s in GLIDES {
        let mut t = PourTask::new(&model, NOISE_SEED).map_err(|e| anyhow::anyhow!(e))?;
        t.glide.1 = alpha_s;
        let mut errs = Vec::new();
        let mut over = 0;
        for sc in &glide_scenes {
            let r = t.run(sc, &learned, learned_alpha).map_err(|e| anyhow::anyhow!(e))?;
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

    model.alpha_s = alpha_s;
    model.save(&a.out_dir.join("model.json"))?;

    println!("4/6 the held-out evaluation, executed on lwr-sim through reblendd: {} states", held_out.len());
    let work = std::env::temp_dir().join(format!("reblend-reproduce-pouring-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let model_path = work.join("pour.json");
    model.save(&model_path)?;
    let trace_dir = work.join("traces");
    let instance = format!("reproduce-pour-{}", std::process::id());
    let session = RobotSession::start_with(
        &work.join("session"),
        &instance,
        &model_path,
        a.link,
        &[
            "--world".into(),
            "pour".into(),
            "--pour-seed".into(),
            NOISE_SEED.to_string(),
            "--pour-trace".into(),
            trace_dir.display().to_string(),
        ],
    )?;
    // Ctrl-C from here on stops the arm at the next poll and ends the experiment; the
    // session (dropped) then stops reblendd and lwr-sim and keeps their logs. Without the
    // handler a SIGINT ended this process at once, mid-movement (PDEATHSIG then took both
    // down, with nothing said).
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
    }
    let mut exec = crate::learn_cmd::loaded_executor(&instance, &model_path, &model)?;
    exec.stop = Some(stop.clone());
    exec.daemon().set_alpha_s(alpha_s)?;
    let log = JsonLines::create(a.out_dir.join(POURS_LOG), ("pour", "pours"))?;
    let mut robot = Robot { exec, log, limited: 0, wall: 0.0, retried: Vec::new(), stop };
    // The in-process twin: same model, same glide, the k-th pour with the k-th noise seed.
    let mut twin = PourTask::new(&model, NOISE_SEED).map_err(|e| anyhow::anyhow!(e))?;
    twin.glide.1 = alpha_s;
    let norm = |q: &[f64], p: &[f64]| {
        let dm = (q[0] - p[0]) / (pour::M_RANGE.1 - pour::M_RANGE.0);
        let dx = (q[1] - p[1]) / (pour::X_RANGE.1 - pour::X_RANGE.0);
        dm * dm + dx * dx
    };
    let mut rows = Vec::new();
    let exec_t0 = Instant::now();
    for (k, q) in held_out.iter().enumerate() {
        let scene = Scene::still(q[0], q[1]);
        let x = robot.pour(
            &format!("held-out state {}: the learned metric", k + 1),
            &scene,
            &learned,
            learned_alpha,
            false,
        )?;
        let t = robot.twin(&mut twin, &scene, &learned, learned_alpha)?;
        // The nearest neighbour as the paper ran it: the nearest entries (in the state
        // scaled by the paper's ranges) each executed alone, the best kept.
        let mut order: Vec<usize> = (0..db.len()).collect();
        order.sort_by(|&i, &j| norm(q, &db.entries()[i].q).total_cmp(&norm(q, &db.entries()[j].q)));
        let mut nn = Vec::new();
        for &i in order.iter().take(NN_CANDIDATES) {
            let qi: [f64; 2] = [db.entries()[i].q[0], db.entries()[i].q[1]];
            let y = robot.pour_entry(&format!("held-out state {}: entry {i} alone", k + 1), &scene, &qi)?;
            nn.push((i, qi, y.reading.balance, y.reading.spilled));
        }
        let nn_best =
            (0..nn.len()).min_by(|&i, &j| (nn[i].2 - q[0]).abs().total_cmp(&(nn[j].2 - q[0]).abs())).unwrap_or(0);
        println!(
            "    {:>2}/{} ({:.3} kg, {:.3} m), {:.0} s: learned {:.3} kg (spilled {:.3}), nearest neighbour best of {NN_CANDIDATES} {:.3} kg",
            k + 1,
            held_out.len(),
            q[0],
            q[1],
            exec_t0.elapsed().as_secs_f64(),
            x.reading.balance,
            x.reading.spilled,
            nn[nn_best].2
        );
        rows.push(HeldOutRow {
            q: *q,
            learned_balance: x.reading.balance,
            learned_caught: x.reading.caught,
            learned_spilled: x.reading.spilled,
            inprocess_balance: t.balance,
            inprocess_caught: t.masses.caught,
            nn,
            nn_best,
        });
    }
    let learned_errs: Vec<f64> = rows.iter().map(|r| (r.learned_balance - r.q[0]).abs()).collect();
    let nn_errs: Vec<f64> = rows.iter().map(|r| (r.nn[r.nn_best].2 - r.q[0]).abs()).collect();
    let (ls, ns) = (stats(&learned_errs), stats(&nn_errs));
    let caught_diff = rows.iter().map(|r| (r.learned_caught - r.inprocess_caught).abs()).fold(0.0, f64::max);
    let mismatches = rows.iter().filter(|r| r.learned_balance != r.inprocess_balance).count();
    println!(
        "    learned {:.4} ± {:.4} kg, nearest neighbour {:.4} ± {:.4} kg ({:.1}×); executed vs in-process caught mass within {caught_diff:.2e} kg",
        ls.mean_kg,
        ls.sd_kg,
        ns.mean_kg,
        ns.sd_kg,
        ns.mean_kg / ls.mean_kg.max(1e-12)
    );

    println!(
        "5/6 the moving cup and a changed amount, executed (cup B's position streamed by lwr-sim at 10 Hz, α_s = {alpha_s:.2} 1/s)"
    );
    let scenes: Vec<(String, Scene)> = vec![
        ("0.9 → 1.3 m in 12 s".into(), Scene::moving(MOVING_M, 0.9, 1.3, MOVE_AT, 0.4 / 12.0)),
        ("0.9 → 1.3 m in 8 s".into(), Scene::moving(MOVING_M, 0.9, 1.3, MOVE_AT, 0.4 / 8.0)),
        ("0.9 → 1.3 m in 4 s".into(), Scene::moving(MOVING_M, 0.9, 1.3, MOVE_AT, 0.4 / 4.0)),
        ("amount 0.15 → 0.3 kg at 6 s, cup B still at 1.1 m".into(), Scene::still(0.15, 1.1).with_change(6.0, 0.3)),
    ];
    let mut trials = Vec::new();
    for (name, scene) in &scenes {
        let x = robot.pour(&format!("trial {}: {name}", trials.len() + 1), scene, &learned, learned_alpha, true)?;
        let t = robot.twin(&mut twin, scene, &learned, learned_alpha)?;
        let status = robot.exec.daemon().status()?;
        let target = scene.m_at(f64::INFINITY);
        let csv = format!("trial_{}.csv", trials.len() + 1);
        let src = trace_dir.join(format!("pour-{}.csv", robot.exec.pours()));
        let mut trace = std::fs::read_to_string(&src).with_context(|| format!("reading {}", src.display()))?;
        trace = merge_weights(&trace, &x, db.len());
        std::fs::write(a.out_dir.join(&csv), &trace)?;
        println!(
            "    {name}: poured {:.3} kg (target {target} kg), spilled {:.4} kg, {} limited ticks",
            x.reading.balance, x.reading.spilled, x.execution.limited_ticks
        );
        trials.push(Trial {
            name: name.clone(),
            scene: scene.encode(),
            balance: x.reading.balance,
            caught: x.reading.caught,
            spilled: x.reading.spilled,
            error_kg: (x.reading.balance - target).abs(),
            limited_ticks: x.execution.limited_ticks,
            rt_allocations: status.rt_allocations,
            inprocess_caught: t.masses.caught,
            trace_csv: csv,
        });
    }
    let rt_allocations = robot.exec.daemon().status()?.rt_allocations;
    let (executions, limited, wall, retried) =
        (robot.exec.pours() as usize, robot.limited, robot.wall, robot.retried.clone());
    drop(robot);
    let sim_summary = session.finish().trim().to_string();
    let _ = std::fs::remove_dir_all(&work);

    println!("6/6 tables and figures");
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
        candidates,
        chosen,
        tuned_identity_alpha: tuned_alpha,
        tuned_identity_validation: tuned_val,
        learned_m: learned.m_rows(),
        learned_alpha_m: learned_alpha,
        learned_m_normalised: normalised,
        learning_curve: curve,
        learned: ls,
        learned_max_spilled_kg: rows.iter().map(|r| r.learned_spilled).fold(0.0, f64::max),
        nearest: ns,
        nearest_max_spilled_kg: rows.iter().map(|r| r.nn[r.nn_best].3).fold(0.0, f64::max),
        nearest_over_learned: ns.mean_kg / ls.mean_kg.max(1e-12),
        held_out: rows,
        inprocess_max_abs_caught_difference_kg: caught_diff,
        inprocess_balance_mismatches: mismatches,
        alpha_s,
        glide_validation: glide_table,
        initial_alpha: init_alphas,
        trials,
        executions,
        retried,
        limited_ticks: limited,
        rt_allocations,
        execution_wall_s: wall,
        sim_summary,
        seconds: t0.elapsed().as_secs_f64(),
    };
    std::fs::write(a.out_dir.join("results.json"), serde_json::to_string_pretty(&results)?)?;
    std::fs::write(a.out_dir.join("tables.md"), tables(&results, &a))?;
    crate::plot::pour_figures(&a.out_dir, &plot_input(&results, &a.out_dir)?)?;
    println!("wrote {} in {:.0} s", a.out_dir.display(), results.seconds);
    Ok(())
}

/// lwr-sim's trace of a pour with the daemon's weights (every entry, from the top ones it
/// reports) joined on the time since the start.
fn merge_weights(trace: &str, x: &PourExecution, entries: usize) -> String {
    let mut out = String::new();
    let mut lines = trace.lines();
    let header = lines.next().unwrap_or("");
    let _ = write!(out, "{header}");
    for i in 0..entries {
        let _ = write!(out, ", w{i}");
    }
    out.push('\n');
    let mut k = 0;
    for line in lines {
        let t: f64 = line.split(',').next().and_then(|v| v.trim().parse().ok()).unwrap_or(0.0);
        let tick = (t * 1e3).round() as u64;
        while k + 1 < x.weights.len() && x.weights[k + 1].tick <= tick {
            k += 1;
        }
        let _ = write!(out, "{line}");
        let mut w = vec![0.0; entries];
        if let Some(s) = x.weights.get(k) {
            for (i, v) in s.top_index.iter().zip(&s.top_weight) {
                if (*i as usize) < entries {
                    w[*i as usize] = *v;
                }
            }
        }
        for v in w {
            let _ = write!(out, ", {v:.4}");
        }
        out.push('\n');
    }
    out
}

fn plot_input(r: &Results, dir: &std::path::Path) -> Result<crate::plot::PourPlot> {
    let learned = r.held_out.iter().map(|h| (h.q[0], h.learned_balance)).collect();
    let nearest = r.held_out.iter().map(|h| (h.q[0], h.nn[h.nn_best].2)).collect();
    let mut trials = Vec::new();
    for t in &r.trials {
        let text = std::fs::read_to_string(dir.join(&t.trace_csv))?;
        let rows: Vec<Vec<f64>> = text
            .lines()
            .skip(1)
            .map(|l| l.split(',').filter_map(|v| v.trim().parse().ok()).collect())
            .filter(|v: &Vec<f64>| v.len() >= 7)
            .collect();
        trials.push((t.name.clone(), rows));
    }
    Ok(crate::plot::PourPlot { learned, nearest, trials, moving_m: MOVING_M })
}

fn tables(r: &Results, a: &PourSettings) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Pouring (Sec. VI-C), executed on lwr-sim through reblendd\n");
    let _ = writeln!(
        s,
        "Regenerate: `reblend reproduce pouring --out-dir {} --held-out {} --updates {} --validation {} --link {}` \
         ({:.0} s; {} executions, {:.0} s of them).\n",
        a.out_dir.display(),
        a.held_out,
        a.updates,
        a.validation,
        a.link.name(),
        r.seconds,
        r.executions,
        r.execution_wall_s
    );
    let _ = writeln!(
        s,
        "12 demonstrations by the scripted expert (src/tasks/pour.rs), {:.1}–{:.1} s, 74 basis functions. \
         Cup A holds {} kg of corn at the start of every pour. Errors are `|m_des − m_balance|`, the balance read at Done.\n",
        r.demo_seconds[0],
        r.demo_seconds[1],
        pour::INITIAL_MASS
    );
    let _ = writeln!(s, "## Held-out states ({}, seed 2015; no choice was tuned on them)\n", r.held_out.len());
    let _ = writeln!(s, "| method | mean error [kg] | sd | max | most spilled [kg] |");
    let _ = writeln!(s, "|---|---|---|---|---|");
    let _ = writeln!(
        s,
        "| learned metric | **{:.4}** | {:.4} | {:.4} | {:.4} |",
        r.learned.mean_kg, r.learned.sd_kg, r.learned.max_kg, r.learned_max_spilled_kg
    );
    let _ = writeln!(
        s,
        "| nearest neighbour, best of {NN_CANDIDATES} executed | {:.4} | {:.4} | {:.4} | {:.4} |",
        r.nearest.mean_kg, r.nearest.sd_kg, r.nearest.max_kg, r.nearest_max_spilled_kg
    );
    let _ = writeln!(s, "| paper: learned (real robot, 17 states) | 0.0216 | 0.0171 | | 0.003 |");
    let _ = writeln!(s, "| paper: nearest neighbour | 0.0425 | 0.401 | | |\n");
    let _ = writeln!(s, "Nearest neighbour / learned: **{:.1}×**.\n", r.nearest_over_learned);
    let _ = writeln!(
        s,
        "Each learned pour was also run in-process with the same noise seed: caught mass within {:.2e} kg of the executed one; \
         balance readings differ in {} of {} pours.\n",
        r.inprocess_max_abs_caught_difference_kg,
        r.inprocess_balance_mismatches,
        r.held_out.len()
    );
    let _ = writeln!(
        s,
        "| m [kg] | x [m] | learned [kg] | spilled | nearest neighbour candidates (entry: poured, spilled) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for h in &r.held_out {
        let nn: Vec<String> =
            h.nn.iter()
                .enumerate()
                .map(|(i, c)| {
                    let t = format!("{}: {:.3}, {:.3}", c.0, c.2, c.3);
                    if i == h.nn_best { format!("**{t}**") } else { t }
                })
                .collect();
        let _ = writeln!(
            s,
            "| {:.3} | {:.3} | {:.3} | {:.3} | {} |",
            h.q[0],
            h.q[1],
            h.learned_balance,
            h.learned_spilled,
            nn.join("; ")
        );
    }
    let _ = writeln!(
        s,
        "\n## The moving cup and a changed amount (executed, α_s = {:.2} 1/s, chosen on moving validation scenes)\n",
        r.alpha_s
    );
    let _ = writeln!(s, "| trial | poured [kg] | error [kg] | spilled [kg] | limited ticks | RT allocations | trace |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for t in &r.trials {
        let _ = writeln!(
            s,
            "| {} | {:.3} | {:.4} | {:.4} | {} | {} | {} |",
            t.name, t.balance, t.error_kg, t.spilled, t.limited_ticks, t.rt_allocations, t.trace_csv
        );
    }
    let _ = writeln!(
        s,
        "\nCup B starts moving at {MOVE_AT} s, as the tilt begins; its position reaches reblendd from lwr-sim every 100 ms. \
         The paper (3 trials, 0.3 kg, speeds not given): 0.291, 0.295, 0.300 kg.\n"
    );
    let _ = writeln!(
        s,
        "α_s candidates on the moving validation scenes (in-process; error, ticks over the velocity limits):\n"
    );
    let _ = writeln!(s, "| α_s [1/s] | mean error [kg] | max | over-limit ticks |");
    let _ = writeln!(s, "|---|---|---|---|");
    for (a_s, st, over) in &r.glide_validation {
        let _ = writeln!(s, "| {a_s} | {:.4} | {:.4} | {over} |", st.mean_kg, st.max_kg);
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "## How the metric was chosen and learned\n");
    let c = &r.candidates[r.chosen];
    let _ = writeln!(
        s,
        "Candidates (in-process pours, {} validation states, seed 2024; {} updates × {} roll-outs, PoWER seed {}): \
         initialisation (each at the α_m of a sweep best on the validation set) × σ × learning states: one state alone \
         (the paper's way; the first {SINGLE_CANDIDATES} of {Q_RL_CANDIDATES} seeded candidates, seed 7), or all {Q_RL_CANDIDATES} at once, \
         a roll-out's reward then `1/mean |m_des − m_mes|` over them (beyond the paper).\n",
        a.validation, r.updates, r.rollouts, r.seed
    );
    let _ = writeln!(s, "| # | init | σ | learning states | validation mean [kg] | sd | most spilled |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for (i, c) in r.candidates.iter().enumerate() {
        let mark = if i == r.chosen { " **(chosen)**" } else { "" };
        let _ = writeln!(
            s,
            "| {}{mark} | {:?} | {} | {:?} | {:.4} | {:.4} | {:.4} |",
            i + 1,
            c.init,
            c.sigma,
            c.q_rl,
            c.validation.mean_kg,
            c.validation.sd_kg,
            c.validation_max_spill_kg
        );
    }
    let _ = writeln!(
        s,
        "\nChosen: {:?}, σ = {}. The identity metric with the best α_m of a sweep (α_m = {:.0}) scores {:.4} kg on the same validation states. \
         Initial α_m per initialisation (sweep on the validation set): {}.\n",
        c.init,
        c.sigma,
        r.tuned_identity_alpha,
        r.tuned_identity_validation.mean_kg,
        r.initial_alpha.iter().map(|(m, a, v)| format!("{m:?} {a:.1} ({v:.4} kg)")).collect::<Vec<_>>().join(", ")
    );
    let m = &r.learned_m;
    let _ = writeln!(
        s,
        "Learned α_m M = [[{:.1}, {:.1}], [{:.1}, {:.1}]] (q = (m [kg], x [m])); normalised ÷ M₁₁: [[1, {:.4}], [{:.4}, {:.4}]]. \
         Reward of the mean parameters (`1/max(|m_des − m_mes|, 0.001 kg)`) per update: {}.\n",
        m[0][0] * r.learned_alpha_m,
        m[0][1] * r.learned_alpha_m,
        m[1][0] * r.learned_alpha_m,
        m[1][1] * r.learned_alpha_m,
        r.learned_m_normalised[0][1],
        r.learned_m_normalised[1][0],
        r.learned_m_normalised[1][1],
        r.learning_curve.iter().map(|v| format!("{v:.1}")).collect::<Vec<_>>().join(", ")
    );
    let _ = writeln!(
        s,
        "Executions: {} ({} executed again after a daemon fault{}), limited ticks over all of them: {}, RT allocations at the end: {}. lwr-sim: {}",
        r.executions,
        r.retried.len(),
        if r.retried.is_empty() { String::new() } else { format!(": {}", r.retried.join("; ")) },
        r.limited_ticks,
        r.rt_allocations,
        r.sim_summary
    );
    s
}
