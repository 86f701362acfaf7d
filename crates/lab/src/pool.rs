//! A pool of robots for executed roll-outs: `N` [`RobotSession`]s (reblendd + lwr-sim in
//! lockstep, each on an instance and in a directory of its own), each driven by a worker
//! thread that owns its [`Executor`]. A batch of independent jobs goes to the robots as
//! they come free and comes back in the batch's order (decision 0058): with every
//! roll-out self-contained on the robot's side, its result does not depend on which robot
//! ran it or what that robot ran before, so the results are the same whatever `N` is.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use anyhow::{Context, Result, bail};
use reblend_ipc::OutcomeTask;
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_sim::tasks::pour::Scene;

use crate::robot::{Execution, Executor, PourExecution};
use crate::session::RobotSession;

/// One execution for a robot of the pool.
#[derive(Debug, Clone)]
pub enum Job {
    /// A reaching movement: the daemon given `seen` (the state as a camera saw it), the
    /// error measured to the true `q`'s target.
    Reach {
        /// The true state.
        q: Vec<f64>,
        /// The state the daemon is given.
        seen: Vec<f64>,
        /// The metric and its `α_m` (the nearest neighbour: the identity at 1e10).
        metric: Metric,
        /// `α_m`.
        alpha_m: f64,
    },
    /// A pour ([`Executor::execute_pour`]), numbered `number` (the balance's noise seed's
    /// offset): the same number on whichever robot pours it.
    Pour {
        /// The scene.
        scene: Scene,
        /// The daemon's state held here instead of the scene's (one entry executed alone).
        held_q: Option<[f64; 2]>,
        /// The metric and its `α_m`.
        metric: Metric,
        /// `α_m`.
        alpha_m: f64,
        /// Keep the daemon's weights at every poll.
        watch: bool,
        /// The pour's number, from 1.
        number: u64,
    },
}

/// What a job executed.
#[derive(Debug, Clone)]
pub enum Output {
    /// A reaching movement.
    Reach(Execution),
    /// A pour.
    Pour(PourExecution),
}

/// One job's result.
#[derive(Debug, Clone)]
pub struct JobResult {
    /// What it executed, or why it failed (`what: error`, as [`crate::robot_task::retrying`] says).
    pub output: std::result::Result<Output, String>,
    /// The faults it was executed again after, with their causes.
    pub retried: Vec<String>,
    /// The robot (0-based) that ran it.
    pub robot: usize,
    /// That robot's daemon's allocations on its real-time thread after the job (none if
    /// its status could not be read).
    pub rt_allocations: Option<u64>,
}

impl JobResult {
    /// The reaching execution, or the failure.
    pub fn reach(self) -> std::result::Result<Execution, String> {
        match self.output? {
            Output::Reach(x) => Ok(x),
            Output::Pour(_) => Err("a pour came back for a reaching job".into()),
        }
    }

    /// The pour, or the failure.
    pub fn pour(self) -> std::result::Result<PourExecution, String> {
        match self.output? {
            Output::Pour(x) => Ok(x),
            Output::Reach(_) => Err("a reaching movement came back for a pour".into()),
        }
    }
}

struct Worker {
    jobs: Option<Sender<(usize, Job)>>,
    thread: Option<JoinHandle<()>>,
}

/// What starts a pool: the model the daemons load, the link, lwr-sim's arguments and
/// configuration per robot, and the daemons' α_s.
pub struct PoolSpec<'a> {
    /// Robots, at least 1.
    pub robots: usize,
    /// Where each robot's session directory goes (`robot-<i>`).
    pub work: &'a Path,
    /// Instance names are `<base>-<i>`.
    pub instance_base: &'a str,
    /// The model file every daemon loads, and the model it holds.
    pub model_path: &'a Path,
    /// The model.
    pub model: &'a Model,
    /// The robot link.
    pub link: reblend_config::LinkKind,
    /// lwr-sim's extra arguments for robot `i`.
    pub sim_args: &'a dyn Fn(usize) -> Vec<String>,
    /// lwr-sim's configuration changed after the session's own settings.
    pub tune: &'a dyn Fn(&mut reblend_sim::config::Raw),
    /// The daemons' glide rate α_s, if set.
    pub alpha_s: Option<f64>,
}

/// `N` robots and their workers. Dropped, the workers end first (each executor with its
/// thread), then every session (reblendd and lwr-sim killed and reaped, a post-mortem
/// printed unless [`finish`](Self::finish)ed).
pub struct RobotPool {
    workers: Vec<Worker>,
    results: Receiver<(usize, JobResult)>,
    sessions: Vec<RobotSession>,
    /// Set (by Ctrl-C): every robot's job in progress stops its arm and fails as
    /// interrupted, and no job starts.
    pub stop: Arc<AtomicBool>,
}

/// The pool's lwr-sim summaries as one line: the one robot's as it is, several as
/// `robot 0: … | robot 1: …`.
pub fn summaries(lines: Vec<String>) -> String {
    if lines.len() == 1 {
        return lines.into_iter().next().unwrap_or_default();
    }
    lines.iter().enumerate().map(|(i, l)| format!("robot {i}: {l}")).collect::<Vec<_>>().join(" | ")
}

/// The robots by default: one per core this process may use.
pub fn default_robots() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `--robots`, validated.
pub fn check_robots(n: usize) -> Result<usize> {
    if n == 0 {
        bail!("--robots must be at least 1, got 0");
    }
    Ok(n)
}

impl RobotPool {
    /// Starts `spec.robots` sessions (robot `i` on instance `<base>-<i>`, files in
    /// `<work>/robot-<i>`) and a worker per robot whose executor has the model loaded;
    /// `stop` interrupts them all.
    pub fn start(spec: &PoolSpec, stop: Arc<AtomicBool>) -> Result<Self> {
        check_robots(spec.robots)?;
        let mut sessions = Vec::with_capacity(spec.robots);
        let mut instances = Vec::with_capacity(spec.robots);
        for i in 0..spec.robots {
            let instance = format!("{}-{i}", spec.instance_base);
            let dir = spec.work.join(format!("robot-{i}"));
            let s = RobotSession::start_configured(
                &dir,
                &instance,
                spec.model_path,
                spec.link,
                &(spec.sim_args)(i),
                spec.tune,
            )
            .with_context(|| format!("starting robot {i} of {}", spec.robots))?;
            sessions.push(s);
            instances.push(instance);
        }
        let mut pool = Self::attach(&instances, spec.model_path, spec.model, spec.alpha_s, stop)?;
        pool.sessions = sessions;
        Ok(pool)
    }

    /// A pool of the robots already serving `instances` (no sessions of its own), each
    /// worker's daemon loading `model_path`.
    pub fn attach(
        instances: &[String],
        model_path: &Path,
        model: &Model,
        alpha_s: Option<f64>,
        stop: Arc<AtomicBool>,
    ) -> Result<Self> {
        if instances.is_empty() {
            bail!("a pool needs at least one robot");
        }
        let (result_tx, results) = channel();
        let (ready_tx, ready) = channel();
        let mut workers = Vec::new();
        for (i, instance) in instances.iter().enumerate() {
            let (jobs_tx, jobs) = channel::<(usize, Job)>();
            let (instance, path, model) = (instance.clone(), model_path.to_path_buf(), model.clone());
            let (results, ready, stop) = (result_tx.clone(), ready_tx.clone(), stop.clone());
            let thread = std::thread::Builder::new()
                .name(format!("robot-{i}"))
                .spawn(move || {
                    let exec = connect(&instance, &path, &model, alpha_s, stop.clone());
                    let mut exec = match exec {
                        Ok(e) => {
                            let _ = ready.send((i, Ok(())));
                            e
                        }
                        Err(e) => {
                            let _ = ready.send((i, Err(format!("robot {i} ('{instance}'): {e:#}"))));
                            return;
                        }
                    };
                    drop(ready);
                    while let Ok((k, job)) = jobs.recv() {
                        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                            run_job(&mut exec, i, &job, &stop)
                        }))
                        .unwrap_or_else(|_| JobResult {
                            output: Err(format!("robot {i}'s worker panicked")),
                            retried: Vec::new(),
                            robot: i,
                            rt_allocations: None,
                        });
                        if results.send((k, r)).is_err() {
                            return;
                        }
                    }
                })
                .context("starting a robot's worker thread")?;
            workers.push(Worker { jobs: Some(jobs_tx), thread: Some(thread) });
        }
        drop(ready_tx);
        let mut pool = Self { workers, results, sessions: Vec::new(), stop };
        let mut errors = Vec::new();
        for _ in 0..instances.len() {
            match ready.recv() {
                Ok((_, Ok(()))) => {}
                Ok((_, Err(e))) => errors.push(e),
                Err(_) => errors.push("a robot's worker ended before it connected".into()),
            }
        }
        if !errors.is_empty() {
            pool.end_workers();
            bail!("{}", errors.join("; "));
        }
        Ok(pool)
    }

    /// Robots in the pool.
    pub fn robots(&self) -> usize {
        self.workers.len()
    }

    /// Every job executed, each on the first robot free, the results in `jobs`' order.
    /// After a job fails no other starts (a sequential run would have stopped there): the
    /// ones not started come back as `None`; the ones in progress finish.
    pub fn run(&mut self, jobs: Vec<Job>) -> Vec<Option<JobResult>> {
        let n = jobs.len();
        let mut out: Vec<Option<JobResult>> = (0..n).map(|_| None).collect();
        let mut queue = jobs.into_iter().enumerate();
        let mut busy = 0;
        let mut failed = false;
        for w in &self.workers {
            match queue.next() {
                Some(job) => {
                    if w.jobs.as_ref().is_some_and(|tx| tx.send(job).is_ok()) {
                        busy += 1;
                    }
                }
                None => break,
            }
        }
        while busy > 0 {
            let Ok((k, r)) = self.results.recv() else { break };
            busy -= 1;
            failed |= r.output.is_err();
            let robot = r.robot;
            out[k] = Some(r);
            if failed || self.stop.load(Ordering::SeqCst) {
                continue;
            }
            if let Some(job) = queue.next()
                && self.workers[robot].jobs.as_ref().is_some_and(|tx| tx.send(job).is_ok())
            {
                busy += 1;
            }
        }
        out
    }

    /// Ends the workers (each executor dropped on its thread) and stops every session
    /// (lwr-sim first, then reblendd): each lwr-sim's summary line, in the robots' order.
    pub fn finish(mut self) -> Vec<String> {
        self.end_workers();
        std::mem::take(&mut self.sessions).into_iter().map(|s| s.finish().trim().to_string()).collect()
    }

    fn end_workers(&mut self) {
        for w in &mut self.workers {
            w.jobs = None;
        }
        for w in &mut self.workers {
            if let Some(t) = w.thread.take() {
                let _ = t.join();
            }
        }
    }
}

impl Drop for RobotPool {
    fn drop(&mut self) {
        self.end_workers();
        // The sessions drop after this: each kills and reaps its processes.
    }
}

/// A robot's executor: connected to `instance`, `model` loaded from `path`, `alpha_s` set.
fn connect(
    instance: &str,
    path: &Path,
    model: &Model,
    alpha_s: Option<f64>,
    stop: Arc<AtomicBool>,
) -> Result<Executor> {
    let mut exec = crate::learn_cmd::loaded_executor(instance, path, model)?;
    exec.stop = Some(stop);
    exec.at_rest = true;
    if let Some(a) = alpha_s {
        exec.daemon().set_alpha_s(a)?;
    }
    Ok(exec)
}

/// Runs `job` on robot `robot`'s executor, again after a fault as every executed roll-out
/// is ([`crate::robot_task::retrying`]).
fn run_job(exec: &mut Executor, robot: usize, job: &Job, stop: &AtomicBool) -> JobResult {
    let mut retried = Vec::new();
    let output = if stop.load(Ordering::SeqCst) {
        Err("interrupted".to_string())
    } else {
        match job {
            Job::Reach { q, seen, metric, alpha_m } => {
                let f = &mut |e: &mut Executor| e.execute_seen(OutcomeTask::Reach, q, seen, metric, *alpha_m);
                crate::robot_task::retrying(exec, stop, &mut retried, "executing a roll-out", f).map(Output::Reach)
            }
            Job::Pour { scene, held_q, metric, alpha_m, watch, number } => {
                let f = &mut |e: &mut Executor| {
                    e.set_pour_number(*number);
                    match held_q {
                        Some(q) => e.execute_pour_at(scene, q, metric, *alpha_m),
                        None => e.execute_pour(scene, metric, *alpha_m, *watch),
                    }
                };
                crate::robot_task::retrying(exec, stop, &mut retried, "executing a pour", f).map(Output::Pour)
            }
        }
    };
    let rt_allocations = exec.daemon().status().ok().map(|t| t.rt_allocations);
    JobResult { output, retried, robot, rt_allocations }
}
