//! Steps 4 and 5 of `reblend reproduce pouring` ([`crate::reproduce_pour`]), executed on
//! lwr-sim through reblendd: the held-out evaluation and the moving cup, every pour logged.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::pour_report::{HeldOutRow, Stats, Trial, stats};
use crate::reproduce_pour::{Learned, MOVE_AT, MOVING_M, NN_CANDIDATES, NOISE_SEED, PourSettings};
use crate::robot::{Executor, PourExecution};
use anyhow::{Context, Result};
use reblend_maths::db::TrajectoryDb;
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_sim::tasks::pour::{self, PourTask, Scene};
use serde::Serialize;

use crate::robot_task::JsonLines;
use crate::session::RobotSession;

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

/// What steps 4 and 5 execute on; the fields drop in this order (the twin, the executor,
/// then the session).
pub(crate) struct Rig {
    /// The in-process twin of the executed pours.
    twin: PourTask,
    robot: Robot,
    session: RobotSession,
    /// The session's working directory, removed at the end.
    work: PathBuf,
    /// Where lwr-sim writes each pour's trace.
    trace_dir: PathBuf,
}

/// lwr-sim with its pouring world and reblendd started on `model`, the executor with
/// `alpha_s` and the Ctrl-C handler, and the in-process twin.
pub(crate) fn start_robot(a: &PourSettings, model: &Model, alpha_s: f64) -> Result<Rig> {
    let work = std::env::temp_dir().join(format!("reblend-reproduce-pouring-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let model_path = work.join("pour.json");
    model.save(&model_path)?;
    let trace_dir = work.join("traces");
    let instance = format!("reproduce-pour-{}", std::process::id());
    // Cup B's position exact, every 100 ms (no camera): what the in-process twin is sent,
    // so the executed pours read what it predicts.
    let session = RobotSession::start_configured(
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
        &|c| c.camera.enabled = Some(false),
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
    let mut exec = crate::learn_cmd::loaded_executor(&instance, &model_path, model)?;
    exec.stop = Some(stop.clone());
    exec.daemon().set_alpha_s(alpha_s)?;
    let log = JsonLines::create(a.out_dir.join(POURS_LOG), ("pour", "pours"))?;
    let robot = Robot { exec, log, limited: 0, wall: 0.0, retried: Vec::new(), stop };
    // The in-process twin: same model, same glide, the k-th pour with the k-th noise seed.
    let mut twin = PourTask::new(model, NOISE_SEED).map_err(|e| anyhow::anyhow!(e))?;
    twin.glide.1 = alpha_s;
    Ok(Rig { twin, robot, session, work, trace_dir })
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

/// Step 4: every held-out state poured with the learned metric (and by the twin) and by
/// the nearest neighbour, executed.
pub(crate) fn evaluate_held_out(
    rig: &mut Rig,
    db: &TrajectoryDb,
    held_out: &[[f64; 2]],
    learned: &Learned,
) -> Result<HeldOut> {
    let robot = &mut rig.robot;
    let mut rows = Vec::new();
    let exec_t0 = Instant::now();
    for (k, q) in held_out.iter().enumerate() {
        let scene = Scene::still(q[0], q[1]);
        let x = robot.pour(
            &format!("held-out state {}: the learned metric", k + 1),
            &scene,
            &learned.metric,
            learned.alpha_m,
            false,
        )?;
        let t = robot.twin(&mut rig.twin, &scene, &learned.metric, learned.alpha_m)?;
        let (nn, nn_best) = nearest_neighbour(robot, db, k, q, &scene)?;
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
    Ok(summarise_held_out(rows))
}

/// The nearest-neighbour candidates of held-out state `k` (entry, its state, the balance,
/// spilled) and the best of them.
type Nearest = (Vec<(usize, [f64; 2], f64, f64)>, usize);

/// The nearest neighbour as the paper ran it at held-out state `k`, executed.
fn nearest_neighbour(robot: &mut Robot, db: &TrajectoryDb, k: usize, q: &[f64; 2], scene: &Scene) -> Result<Nearest> {
    // The nearest neighbour as the paper ran it: the nearest entries (in the state
    // scaled by the paper's ranges) each executed alone, the best kept.
    let mut order: Vec<usize> = (0..db.len()).collect();
    order.sort_by(|&i, &j| range_distance(q, &db.entries()[i].q).total_cmp(&range_distance(q, &db.entries()[j].q)));
    let mut nn = Vec::new();
    for &i in order.iter().take(NN_CANDIDATES) {
        let qi: [f64; 2] = [db.entries()[i].q[0], db.entries()[i].q[1]];
        let y = robot.pour_entry(&format!("held-out state {}: entry {i} alone", k + 1), scene, &qi)?;
        nn.push((i, qi, y.reading.balance, y.reading.spilled));
    }
    let nn_best = (0..nn.len()).min_by(|&i, &j| (nn[i].2 - q[0]).abs().total_cmp(&(nn[j].2 - q[0]).abs())).unwrap_or(0);
    Ok((nn, nn_best))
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

/// Step 5: the moving cup and a changed amount, executed, each trace written with the
/// daemon's weights of the `entries` entries.
pub(crate) fn moving_cup(a: &PourSettings, rig: &mut Rig, entries: usize, learned: &Learned) -> Result<Vec<Trial>> {
    let (robot, twin) = (&mut rig.robot, &mut rig.twin);
    let (learned, learned_alpha) = (&learned.metric, learned.alpha_m);
    let scenes: Vec<(String, Scene)> = vec![
        ("0.9 → 1.3 m in 12 s".into(), Scene::moving(MOVING_M, 0.9, 1.3, MOVE_AT, 0.4 / 12.0)),
        ("0.9 → 1.3 m in 8 s".into(), Scene::moving(MOVING_M, 0.9, 1.3, MOVE_AT, 0.4 / 8.0)),
        ("0.9 → 1.3 m in 4 s".into(), Scene::moving(MOVING_M, 0.9, 1.3, MOVE_AT, 0.4 / 4.0)),
        ("amount 0.15 → 0.3 kg at 6 s, cup B still at 1.1 m".into(), Scene::still(0.15, 1.1).with_change(6.0, 0.3)),
    ];
    let mut trials = Vec::new();
    for (name, scene) in &scenes {
        let x = robot.pour(&format!("trial {}: {name}", trials.len() + 1), scene, learned, learned_alpha, true)?;
        let t = robot.twin(twin, scene, learned, learned_alpha)?;
        let status = robot.exec.daemon().status()?;
        let target = scene.m_at(f64::INFINITY);
        let csv = format!("trial_{}.csv", trials.len() + 1);
        let src = rig.trace_dir.join(format!("pour-{}.csv", robot.exec.pours()));
        let mut trace = std::fs::read_to_string(&src).with_context(|| format!("reading {}", src.display()))?;
        trace = crate::pour_report::merge_weights(&trace, &x, entries);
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

/// Ends the session (the executor first, then reblendd and lwr-sim) and removes its working
/// directory: the executions' totals.
pub(crate) fn finish(rig: Rig) -> Result<Executed> {
    let robot = &rig.robot;
    let rt_allocations = robot.exec.daemon().status()?.rt_allocations;
    let (executions, limited, wall, retried) =
        (robot.exec.pours() as usize, robot.limited, robot.wall, robot.retried.clone());
    drop(rig.robot);
    let sim_summary = rig.session.finish().trim().to_string();
    let _ = std::fs::remove_dir_all(&rig.work);
    Ok(Executed { rt_allocations, executions, limited, wall, retried, sim_summary })
}
