//! Steps 4 and 5 of `reblend reproduce pouring` ([`crate::reproduce_pour`]), executed on
//! lwr-sim through reblendd: the held-out evaluation and the moving cup, every pour logged.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::pool::{Job, RobotPool};
use crate::pour_report::{HeldOutRow, Stats, Trial, stats};
use crate::reproduce_pour::{Learned, MOVE_AT, MOVING_M, NN_CANDIDATES, NOISE_SEED, PourSettings};
use crate::robot::PourExecution;
use anyhow::{Context, Result};
use reblend_maths::db::TrajectoryDb;
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_sim::tasks::pour::{self, PourTask, Scene};
use serde::Serialize;

use crate::robot_task::JsonLines;

/// Every pour executed, one JSON line each as it ends, in the output directory: what a run
/// stopped by Ctrl-C or a fault had measured is kept (`results.json` is written at the end).
const POURS_LOG: &str = "pours.jsonl";

/// One line of [`POURS_LOG`].
#[derive(Serialize)]
struct PourLine<'a> {
    /// Its number, the balance's noise seed's offset (the same on whichever robot).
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

/// One pour of a batch: what it is for (the log's `what`), the scene, the state held
/// instead of the scene's (an entry alone), the metric and `α_m`, whether to keep the weights.
struct PourSpec {
    what: String,
    scene: Scene,
    held_q: Option<[f64; 2]>,
    metric: Metric,
    alpha_m: f64,
    watch: bool,
}

impl PourSpec {
    /// `scene` poured with the blend of `metric`.
    fn blend(what: String, scene: &Scene, metric: &Metric, alpha_m: f64, watch: bool) -> Self {
        Self { what, scene: *scene, held_q: None, metric: metric.clone(), alpha_m, watch }
    }

    /// Entry `qi` executed alone (the nearest neighbour's candidates) while the world pours
    /// `scene` with cup B where it is: the state held at `qi` (no stream), the metric so
    /// sharp only that entry counts.
    fn entry(what: String, scene: &Scene, qi: &[f64; 2]) -> Self {
        let held = scene.without_stream();
        Self { what, scene: held, held_q: Some(*qi), metric: Metric::identity(2), alpha_m: 1e10, watch: false }
    }
}

/// One pour executed: the execution, its number, the robot that poured it and that robot's
/// daemon's real-time allocations after it.
struct Poured {
    x: PourExecution,
    number: u64,
    robot: usize,
    rt_allocations: Option<u64>,
}

struct Robot {
    /// The robots.
    pool: RobotPool,
    /// Every pour executed ([`POURS_LOG`]), in the order they are numbered.
    log: JsonLines,
    /// Pours executed: the next is numbered one past (its balance's noise seed's offset).
    pours: u64,
    limited: u64,
    wall: f64,
    /// Pours executed again after a fault cut them short, with the causes.
    retried: Vec<String>,
    /// The largest real-time allocation count a daemon reported after a pour.
    rt_allocations: u64,
}

impl Robot {
    /// The pours of `specs`, numbered on from the last, on the robots as they come free;
    /// counted and logged in their order. A pour that fails says where the ones before it are.
    fn pour_all(&mut self, specs: Vec<PourSpec>) -> Result<Vec<Poured>> {
        let first = self.pours + 1;
        let jobs = specs
            .iter()
            .enumerate()
            .map(|(i, p)| Job::Pour {
                scene: p.scene,
                held_q: p.held_q,
                metric: p.metric.clone(),
                alpha_m: p.alpha_m,
                watch: p.watch,
                number: first + i as u64,
            })
            .collect();
        let mut out = Vec::with_capacity(specs.len());
        for (i, r) in self.pool.run(jobs).into_iter().enumerate() {
            let r = r.ok_or_else(|| anyhow::anyhow!("executing a pour: not started after an earlier one failed"))?;
            self.retried.extend(r.retried.iter().cloned());
            let (robot, rt) = (r.robot, r.rt_allocations);
            let x = r.pour().map_err(|e| anyhow::anyhow!("{e} ({})", self.log.kept()))?;
            self.pours += 1;
            self.limited += x.execution.limited_ticks;
            self.wall += x.execution.wall_s;
            self.rt_allocations = self.rt_allocations.max(rt.unwrap_or(0));
            let rd = &x.reading;
            self.log.push(&PourLine {
                pour: self.pours,
                what: &specs[i].what,
                scene: specs[i].scene.encode(),
                balance: rd.balance,
                caught: rd.caught,
                spilled: rd.spilled,
                left: rd.left,
                limited_ticks: x.execution.limited_ticks,
                wall_s: x.execution.wall_s,
            })?;
            out.push(Poured { x, number: self.pours, robot, rt_allocations: rt });
        }
        Ok(out)
    }
}

/// Pour number `number`, run in `twin`: the same scene, metric and balance noise (the noise
/// seed follows the pour's number).
fn twin_of(twin: &mut PourTask, number: u64, scene: &Scene, metric: &Metric, alpha_m: f64) -> Result<pour::PourRun> {
    twin.pours = number - 1;
    twin.run(scene, metric, alpha_m).map_err(|e| anyhow::anyhow!(e))
}

/// What steps 4 and 5 execute on; the fields drop in this order (the twin, the robots,
/// then their directory).
pub(crate) struct Rig {
    /// The in-process twin of the executed pours.
    twin: PourTask,
    robot: Robot,
    /// The sessions' working directory, removed at the end.
    work: PathBuf,
    /// Where each robot's lwr-sim writes each pour's trace.
    trace_dirs: Vec<PathBuf>,
}

/// `a.robots` pairs of lwr-sim with its pouring world and reblendd started on `model`,
/// their daemons at `alpha_s`, the Ctrl-C handler (it stops every arm), and the in-process
/// twin.
pub(crate) fn start_robot(a: &PourSettings, model: &Model, alpha_s: f64) -> Result<Rig> {
    let work = std::env::temp_dir().join(format!("reblend-reproduce-pouring-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let model_path = work.join("pour.json");
    model.save(&model_path)?;
    let trace_dirs: Vec<PathBuf> = (0..a.robots).map(|i| work.join(format!("traces-{i}"))).collect();
    // Ctrl-C from here on stops every arm at the next poll and ends the experiment; the
    // sessions (dropped) then stop reblendd and lwr-sim and keep their logs. Without the
    // handler a SIGINT ended this process at once, mid-movement (PDEATHSIG then took them
    // down, with nothing said).
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
    }
    let sim_args = |i: usize| -> Vec<String> {
        vec![
            "--world".into(),
            "pour".into(),
            "--pour-seed".into(),
            NOISE_SEED.to_string(),
            "--pour-trace".into(),
            trace_dirs[i].display().to_string(),
        ]
    };
    // Cup B's position exact, every 100 ms (no camera): what the in-process twin is sent,
    // so the executed pours read what it predicts.
    let spec = crate::pool::PoolSpec {
        robots: a.robots,
        work: &work,
        instance_base: &format!("reproduce-pour-{}", std::process::id()),
        model_path: &model_path,
        model,
        link: a.link,
        sim_args: &sim_args,
        tune: &|c| c.camera.enabled = Some(false),
        alpha_s: Some(alpha_s),
    };
    let pool = RobotPool::start(&spec, stop)?;
    println!("    on {} robot(s) (reblendd + lwr-sim each)", pool.robots());
    let log = JsonLines::create(a.out_dir.join(POURS_LOG), ("pour", "pours"))?;
    let robot = Robot { pool, log, pours: 0, limited: 0, wall: 0.0, retried: Vec::new(), rt_allocations: 0 };
    // The in-process twin: same model, same glide, the k-th pour with the k-th noise seed.
    let mut twin = PourTask::new(model, NOISE_SEED).map_err(|e| anyhow::anyhow!(e))?;
    twin.glide.1 = alpha_s;
    Ok(Rig { twin, robot, work, trace_dirs })
}

/// The distance of states `q` and `p` scaled by the paper's ranges, squared.
fn range_distance(q: &[f64], p: &[f64]) -> f64 {
    let dm = (q[0] - p[0]) / (pour::M_RANGE.1 - pour::M_RANGE.0);
    let dx = (q[1] - p[1]) / (pour::X_RANGE.1 - pour::X_RANGE.0);
    dm * dm + dx * dx
}

/// Step 4's rows and what they add up to.
pub(crate) struct HeldOut {
    pub(crate) rows: Vec<HeldOutRow>,
    pub(crate) ls: Stats,
    pub(crate) ns: Stats,
    /// Largest |executed − in-process| caught mass \[kg\].
    pub(crate) caught_diff: f64,
    /// Pours whose balance reading differs from the in-process one.
    pub(crate) mismatches: usize,
}

/// Held-out states whose pours go to the robots together (and are logged as they end).
const HELD_OUT_BATCH: usize = 5;

/// Step 4: every held-out state poured with the learned metric (and by the twin) and by
/// the nearest neighbour, executed, in batches of [`HELD_OUT_BATCH`] states numbered in the
/// order a single robot pours them.
pub(crate) fn evaluate_held_out(
    rig: &mut Rig,
    db: &TrajectoryDb,
    held_out: &[[f64; 2]],
    learned: &Learned,
) -> Result<HeldOut> {
    let mut rows = Vec::new();
    let exec_t0 = Instant::now();
    for (c, chunk) in held_out.chunks(HELD_OUT_BATCH).enumerate() {
        let mut specs = Vec::new();
        let mut entries = Vec::new();
        for (i, q) in chunk.iter().enumerate() {
            let k = c * HELD_OUT_BATCH + i;
            let scene = Scene::still(q[0], q[1]);
            let what = format!("held-out state {}: the learned metric", k + 1);
            specs.push(PourSpec::blend(what, &scene, &learned.metric, learned.alpha_m, false));
            let near = nearest_entries(db, q);
            for (e, qi) in &near {
                specs.push(PourSpec::entry(format!("held-out state {}: entry {e} alone", k + 1), &scene, qi));
            }
            entries.push(near);
        }
        let poured = rig.robot.pour_all(specs)?;
        let per = 1 + NN_CANDIDATES;
        for (i, q) in chunk.iter().enumerate() {
            let k = c * HELD_OUT_BATCH + i;
            let scene = Scene::still(q[0], q[1]);
            let learned_pour = &poured[i * per];
            let x = &learned_pour.x;
            let t = twin_of(&mut rig.twin, learned_pour.number, &scene, &learned.metric, learned.alpha_m)?;
            let nn: Vec<(usize, [f64; 2], f64, f64)> = entries[i]
                .iter()
                .zip(&poured[i * per + 1..(i + 1) * per])
                .map(|((e, qi), y)| (*e, *qi, y.x.reading.balance, y.x.reading.spilled))
                .collect();
            let nn_best =
                (0..nn.len()).min_by(|&a, &b| (nn[a].2 - q[0]).abs().total_cmp(&(nn[b].2 - q[0]).abs())).unwrap_or(0);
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
    }
    Ok(summarise_held_out(rows))
}

/// The nearest neighbour as the paper ran it: the [`NN_CANDIDATES`] entries nearest to `q`
/// (in the state scaled by the paper's ranges), each with its state, to be executed alone.
fn nearest_entries(db: &TrajectoryDb, q: &[f64; 2]) -> Vec<(usize, [f64; 2])> {
    let mut order: Vec<usize> = (0..db.len()).collect();
    order.sort_by(|&i, &j| range_distance(q, &db.entries()[i].q).total_cmp(&range_distance(q, &db.entries()[j].q)));
    order.iter().take(NN_CANDIDATES).map(|&i| (i, [db.entries()[i].q[0], db.entries()[i].q[1]])).collect()
}

/// The held-out errors' statistics and the executed-against-in-process differences, printed.
fn summarise_held_out(rows: Vec<HeldOutRow>) -> HeldOut {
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
    HeldOut { rows, ls, ns, caught_diff, mismatches }
}

/// Step 5: the moving cup and a changed amount, executed (one at a time, so on the first
/// robot: its lwr-sim's summary counts the stream of all four), each trace written with
/// the daemon's weights of the `entries` entries.
pub(crate) fn moving_cup(a: &PourSettings, rig: &mut Rig, entries: usize, learned: &Learned) -> Result<Vec<Trial>> {
    let (learned, learned_alpha) = (&learned.metric, learned.alpha_m);
    let scenes: Vec<(String, Scene)> = vec![
        ("0.9 → 1.3 m in 12 s".into(), Scene::moving(MOVING_M, 0.9, 1.3, MOVE_AT, 0.4 / 12.0)),
        ("0.9 → 1.3 m in 8 s".into(), Scene::moving(MOVING_M, 0.9, 1.3, MOVE_AT, 0.4 / 8.0)),
        ("0.9 → 1.3 m in 4 s".into(), Scene::moving(MOVING_M, 0.9, 1.3, MOVE_AT, 0.4 / 4.0)),
        ("amount 0.15 → 0.3 kg at 6 s, cup B still at 1.1 m".into(), Scene::still(0.15, 1.1).with_change(6.0, 0.3)),
    ];
    let mut trials = Vec::new();
    for (name, scene) in &scenes {
        let what = format!("trial {}: {name}", trials.len() + 1);
        let p = rig.robot.pour_all(vec![PourSpec::blend(what, scene, learned, learned_alpha, true)])?.remove(0);
        let x = &p.x;
        let t = twin_of(&mut rig.twin, p.number, scene, learned, learned_alpha)?;
        let target = scene.m_at(f64::INFINITY);
        let csv = format!("trial_{}.csv", trials.len() + 1);
        let src = rig.trace_dirs[p.robot].join(format!("pour-{}.csv", p.number));
        let mut trace = std::fs::read_to_string(&src).with_context(|| format!("reading {}", src.display()))?;
        trace = crate::pour_report::merge_weights(&trace, x, entries);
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
            rt_allocations: p.rt_allocations.context("the daemon's status after the trial")?,
            inprocess_caught: t.masses.caught,
            trace_csv: csv,
        });
    }
    Ok(trials)
}

/// What the executions added up to, and lwr-sim's summary.
pub(crate) struct Executed {
    pub(crate) rt_allocations: u64,
    pub(crate) executions: usize,
    pub(crate) limited: u64,
    pub(crate) wall: f64,
    pub(crate) retried: Vec<String>,
    pub(crate) sim_summary: String,
}

/// Ends the robots (the executors first, then each reblendd and lwr-sim) and removes their
/// working directory: the executions' totals, each lwr-sim's summary (`robot i: …`, joined
/// by ` | `, when there are several).
pub(crate) fn finish(rig: Rig) -> Result<Executed> {
    let robot = rig.robot;
    let (executions, limited, wall, retried, rt_allocations) =
        (robot.pours as usize, robot.limited, robot.wall, robot.retried.clone(), robot.rt_allocations);
    let sim_summary = crate::pool::summaries(robot.pool.finish());
    let _ = std::fs::remove_dir_all(&rig.work);
    Ok(Executed { rt_allocations, executions, limited, wall, retried, sim_summary })
}
