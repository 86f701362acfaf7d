//! The reaching and pouring tasks scored by execution: each roll-out runs on lwr-sim
//! through reblendd ([`crate::robot::Executor`]) on one of a pool's robots
//! ([`crate::pool::RobotPool`]; a batch of roll-outs at once), and its reward is the
//! paper's `1/exp‖e‖` of the final flange error the robot reports (reaching) or
//! `1/|m_des − m_balance|` (pouring).

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;
use serde::Serialize;

use crate::pool::{Job, RobotPool};
use crate::robot::{Execution, Executor};
use reblend_client::ClientError;
use reblend_ipc::Presence;
use reblend_maths::learn::power::{Rollout, Task};
use reblend_maths::metric::Metric;

/// Reaching executed on the robots of a [`RobotPool`].
pub struct RobotReach {
    pool: RobotPool,
    qs: Vec<f64>,
    failure: Option<String>,
    /// Every execution so far, in roll-out order.
    pub executions: Vec<Execution>,
    /// Roll-outs executed again after the daemon faulted during them, with the causes.
    pub retried: Vec<String>,
    /// Where every execution is logged, in roll-out order as each batch ends, if anywhere.
    pub log: Option<JsonLines>,
    /// What the run is doing, as the log's lines name it ("learning", "held-out").
    pub phase: &'static str,
    /// The camera that tells the daemon where the target is: none sends the true state.
    camera: Option<Camera>,
    /// The state the daemon was given in the last roll-out (the camera's view of it).
    pub last_seen: Vec<f64>,
    /// The states the daemon was given in the last batch, in its order.
    pub seen: Vec<Vec<f64>>,
}

/// A camera watching a still target: each roll-out it reports the true state plus seeded
/// Gaussian noise of `sd_m` per coordinate, drawn once per roll-out (a roll-out executed
/// again after a fault sees what its first attempt saw).
struct Camera {
    sd_m: f64,
    rng: reblend_maths::rng::Rng,
}

impl Camera {
    /// One report of a still target at `q`.
    fn see(&mut self, q: &[f64]) -> Vec<f64> {
        q.iter().map(|v| v + self.sd_m * self.rng.normal()).collect()
    }
}

/// One execution of a batch ([`RobotReach::errors`]): the true state, and the metric with
/// its `α_m` (none: the nearest neighbour).
pub type ReachItem<'a> = (&'a [f64], Option<(&'a Metric, f64)>);

/// One line of [`RobotReach::log`].
#[derive(Serialize)]
struct ReachLine<'a> {
    /// Its number, from 1.
    execution: usize,
    /// What the run was doing ("learning", "held-out").
    phase: &'a str,
    q: &'a [f64],
    /// The state the daemon was given: `q` as the camera saw it (`q` without a camera).
    q_seen: &'a [f64],
    /// The metric's `Z` (row-major) and `α_m`; none for the nearest neighbour.
    z: Option<&'a [f64]>,
    alpha_m: Option<f64>,
    /// The final flange error the robot reported, to the true `q`'s target \[m\].
    error_m: f64,
    limited_ticks: u64,
    wall_s: f64,
}

/// A log of executions, one JSON line each, appended as each ends: what a run stopped by
/// Ctrl-C or a fault had executed is kept, whatever it would have written at its end.
pub struct JsonLines {
    path: PathBuf,
    file: std::fs::File,
    lines: usize,
    /// What a line is, singular and plural.
    noun: (&'static str, &'static str),
}

impl JsonLines {
    /// Creates (truncates) the log at `path`, its lines called `noun` (singular, plural).
    pub fn create(path: PathBuf, noun: (&'static str, &'static str)) -> anyhow::Result<Self> {
        let file = std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        Ok(Self { path, file, lines: 0, noun })
    }

    /// Appends one line, written whole in one call and in the file at once (no buffer).
    pub fn push(&mut self, line: &impl Serialize) -> anyhow::Result<()> {
        let mut text = serde_json::to_string(line)?;
        text.push('\n');
        self.file.write_all(text.as_bytes()).with_context(|| format!("writing {}", self.path.display()))?;
        self.lines += 1;
        Ok(())
    }

    /// What it holds, for a run that ends early: "the 3 pours executed before it are in …".
    pub fn kept(&self) -> String {
        let ((one, many), path) = (self.noun, self.path.display());
        match self.lines {
            0 => format!("no {one} had ended before it"),
            1 => format!("the {one} executed before it is in {path}"),
            n => format!("the {n} {many} executed before it are in {path}"),
        }
    }
}

/// How often a roll-out is executed again after a fault before the task fails.
const RETRIES: usize = 3;

/// Runs `f` on `exec`. A roll-out is a pure function of (q, metric): one cut short by a
/// daemon fault (a link that stalled on a loaded machine) is executed again once the link
/// holds ([`Executor::recover`]: a robot still stalled is waited for, and uses no try),
/// and one whose call the daemon did not answer (its process alive) once the daemon is at
/// rest ([`Executor::settle`]); at most `RETRIES` times unless `stop` is set, each cause
/// kept in `retried`. Other errors come back as `what: error`.
pub fn retrying<T>(
    exec: &mut Executor,
    stop: &AtomicBool,
    retried: &mut Vec<String>,
    what: &str,
    f: &mut dyn FnMut(&mut Executor) -> Result<T, ClientError>,
) -> Result<T, String> {
    let mut tries = 0;
    loop {
        match f(exec) {
            Ok(x) => return Ok(x),
            Err(e @ ClientError::Faulted { .. }) if tries < RETRIES && !stop.load(Ordering::SeqCst) => {
                tries += 1;
                eprintln!("reblend: {e}; resetting and executing it again ({tries}/{RETRIES})");
                retried.push(e.to_string());
                let t0 = std::time::Instant::now();
                let recovered = exec.recover(stop);
                if stop.load(Ordering::SeqCst) {
                    return Err(format!("{what}: interrupted"));
                }
                let resets = recovered.map_err(|e| format!("{what}: {e}"))?;
                if resets > 1 {
                    eprintln!(
                        "reblend: the robot link held after {resets} resets in {:.1} s",
                        t0.elapsed().as_secs_f64()
                    );
                }
            }
            // A call the daemon did not answer, its process not known gone (a daemon
            // stopped for seconds, a starved host): brought to rest and executed again.
            Err(e @ ClientError::NotAnswering { presence, .. })
                if presence != Presence::Gone && tries < RETRIES && !stop.load(Ordering::SeqCst) =>
            {
                tries += 1;
                eprintln!("reblend: {e}; bringing it to rest and executing it again ({tries}/{RETRIES})");
                retried.push(e.to_string());
                let settled = exec.settle(stop);
                if stop.load(Ordering::SeqCst) {
                    return Err(format!("{what}: interrupted"));
                }
                settled.map_err(|e| format!("{what}: {e}"))?;
            }
            Err(e) => return Err(format!("{what}: {e}")),
        }
    }
}

impl RobotReach {
    /// A task on `pool`'s robots for a database with states `qs` (row-major, 2-D); the
    /// pool's `stop` set (by Ctrl-C) stops every arm and fails the roll-outs in progress as
    /// interrupted, and every later one.
    pub fn new(pool: RobotPool, qs: Vec<f64>) -> Self {
        Self {
            pool,
            qs,
            failure: None,
            executions: Vec::new(),
            retried: Vec::new(),
            log: None,
            phase: "",
            camera: None,
            last_seen: Vec::new(),
            seen: Vec::new(),
        }
    }

    /// Gives the daemon the target as a camera sees it: the true state plus Gaussian noise
    /// of `sd_m` \[m\] per coordinate, seeded by `seed` (0 sends the true state); errors stay
    /// measured to the true target.
    pub fn with_camera(mut self, sd_m: f64, seed: u64) -> anyhow::Result<Self> {
        if !(sd_m.is_finite() && sd_m >= 0.0) {
            anyhow::bail!("the camera's noise must be finite and ≥ 0, got {sd_m} m");
        }
        self.camera = (sd_m > 0.0).then(|| Camera { sd_m, rng: reblend_maths::rng::Rng::new(seed) });
        Ok(self)
    }

    /// The robots it executes on.
    pub fn robots(&self) -> usize {
        self.pool.robots()
    }

    /// The state the camera reports for a still target at `q` this roll-out.
    fn see(&mut self, q: &[f64]) -> Vec<f64> {
        match &mut self.camera {
            Some(c) => c.see(q),
            None => q.to_vec(),
        }
    }

    /// The final flange error \[m\] of executing `metric`, `alpha_m` at `q` (NaN on failure,
    /// with [`Task::failure`] saying why).
    pub fn error(&mut self, q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        self.errors(&[(q, Some((metric, alpha_m)))])[0]
    }

    /// The final error of the nearest neighbour executed (the nearest entry to the state
    /// the daemon is given).
    pub fn error_nearest(&mut self, q: &[f64]) -> f64 {
        self.errors(&[(q, None)])[0]
    }

    /// A batch of independent executions, each a state and a metric with its `α_m` (none:
    /// the nearest neighbour), on the pool's robots: their final errors \[m\] in the batch's
    /// order, NaN from the first that failed on ([`Task::failure`] says why). The camera's
    /// reports are drawn in the batch's order before any is dispatched, the executions
    /// logged in that order, and each state the daemon was given kept in
    /// [`seen`](Self::seen).
    pub fn errors(&mut self, batch: &[ReachItem<'_>]) -> Vec<f64> {
        let mut out = vec![f64::NAN; batch.len()];
        self.seen.clear();
        if self.failure.is_some() {
            return out;
        }
        if self.pool.stop.load(Ordering::SeqCst) {
            self.failure = Some("interrupted".into());
            return out;
        }
        let nearest = (Metric::identity(2), 1e10);
        let mut jobs = Vec::with_capacity(batch.len());
        for (q, metric) in batch {
            let seen = self.see(q);
            let (m, a) = metric.map_or((&nearest.0, nearest.1), |(m, a)| (m, a));
            jobs.push(Job::Reach { q: q.to_vec(), seen: seen.clone(), metric: m.clone(), alpha_m: a });
            self.seen.push(seen);
        }
        let results = self.pool.run(jobs);
        for (i, r) in results.into_iter().enumerate() {
            let Some(r) = r else {
                self.fail("executing a roll-out: not started after an earlier one failed".into());
                break;
            };
            self.retried.extend(r.retried.iter().cloned());
            let x = match r.reach() {
                Ok(x) => x,
                Err(e) => {
                    self.fail(e);
                    break;
                }
            };
            self.executions.push(x);
            let (q, metric) = batch[i];
            if let Some(log) = &mut self.log {
                let line = ReachLine {
                    execution: self.executions.len(),
                    phase: self.phase,
                    q,
                    q_seen: &self.seen[i],
                    z: metric.map(|m| m.0.z()),
                    alpha_m: metric.map(|m| m.1),
                    error_m: x.outcome.error_m,
                    limited_ticks: x.limited_ticks,
                    wall_s: x.wall_s,
                };
                if let Err(e) = log.push(&line) {
                    self.failure = Some(format!("{e:#}"));
                    break;
                }
            }
            out[i] = x.outcome.error_m;
        }
        if let Some(last) = self.seen.last() {
            self.last_seen.clone_from(last);
        }
        out
    }

    /// Fails the task with `e`, saying where the executions before it are.
    fn fail(&mut self, e: String) {
        self.failure = Some(match &self.log {
            Some(log) => format!("{e} ({})", log.kept()),
            None => e,
        });
    }

    /// The failure, if any, without clearing it.
    pub fn failed(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// Ends the pool: its robots' lwr-sim summaries.
    pub fn finish(self) -> Vec<String> {
        self.pool.finish()
    }
}

impl Task for RobotReach {
    fn state_dim(&self) -> usize {
        2
    }
    fn database_states(&self) -> &[f64] {
        &self.qs
    }
    /// Arbitrary weights cannot be sent to reblendd (it blends by its metric): learning and
    /// evaluation go through [`Task::reward`] and [`Task::reward_nearest`], which execute.
    fn reward_with_weights(&mut self, _q: &[f64], _weights: &[f64]) -> f64 {
        if self.failure.is_none() {
            self.failure = Some("the executed reaching task scores metrics, not arbitrary weights".into());
        }
        0.0
    }
    fn reward(&mut self, q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        (-self.error(q, metric, alpha_m)).exp()
    }
    /// The batch on the pool's robots at once ([`errors`](Self::errors)).
    fn rewards(&mut self, batch: &[Rollout<'_>]) -> Vec<f64> {
        let items: Vec<ReachItem<'_>> = batch.iter().map(|r| (r.q, Some((r.metric, r.alpha_m)))).collect();
        self.errors(&items).into_iter().map(|e| (-e).exp()).collect()
    }
    fn reward_nearest(&mut self, q: &[f64]) -> f64 {
        (-self.error_nearest(q)).exp()
    }
    fn failure(&mut self) -> Option<String> {
        self.failure.clone()
    }
}

/// Pouring executed on the robot: each roll-out pours into a still cup B at `q = (m, x)`
/// on `lwr-sim --world pour`; its reward is the paper's `1/|m_des − m_balance|` (capped,
/// [`reblend_sim::tasks::pour::reward`]). The pours are numbered in roll-out order, so the
/// `k`-th reads the balance noise of `seed + k` on whichever robot of the pool pours it.
pub struct RobotPour {
    pool: RobotPool,
    qs: Vec<f64>,
    failure: Option<String>,
    /// Every pour so far.
    pub pours: Vec<crate::robot::PourExecution>,
    /// Pours executed again after the daemon faulted during them, with the causes.
    pub retried: Vec<String>,
}

impl RobotPour {
    /// A task on `pool`'s robots for a database with states `qs`; the pool's `stop`
    /// interrupts it.
    pub fn new(pool: RobotPool, qs: Vec<f64>) -> Self {
        Self { pool, qs, failure: None, pours: Vec::new(), retried: Vec::new() }
    }

    /// The batch poured (the nearest neighbour: the identity at 1e10), rewards in order.
    fn pour_all(&mut self, batch: &[(&[f64], &Metric, f64)]) -> Vec<f64> {
        let mut out = vec![0.0; batch.len()];
        if self.failure.is_some() {
            return out;
        }
        if self.pool.stop.load(Ordering::SeqCst) {
            self.failure = Some("interrupted".into());
            return out;
        }
        let first = self.pours.len() as u64 + 1;
        let jobs = batch
            .iter()
            .enumerate()
            .map(|(i, (q, metric, alpha_m))| Job::Pour {
                scene: reblend_sim::tasks::pour::Scene::still(q[0], q[1]),
                held_q: None,
                metric: (*metric).clone(),
                alpha_m: *alpha_m,
                watch: false,
                number: first + i as u64,
            })
            .collect();
        for (i, r) in self.pool.run(jobs).into_iter().enumerate() {
            let Some(r) = r else {
                self.failure = Some("executing a pour: not started after an earlier one failed".into());
                break;
            };
            self.retried.extend(r.retried.iter().cloned());
            match r.pour() {
                Ok(x) => {
                    out[i] = reblend_sim::tasks::pour::reward(batch[i].0[0], x.reading.balance);
                    self.pours.push(x);
                }
                Err(e) => {
                    self.failure = Some(e);
                    break;
                }
            }
        }
        out
    }
}

impl Task for RobotPour {
    fn state_dim(&self) -> usize {
        2
    }
    fn database_states(&self) -> &[f64] {
        &self.qs
    }
    fn reward_with_weights(&mut self, _q: &[f64], _weights: &[f64]) -> f64 {
        if self.failure.is_none() {
            self.failure = Some("the executed pouring task scores metrics, not arbitrary weights".into());
        }
        0.0
    }
    fn reward(&mut self, q: &[f64], metric: &Metric, alpha_m: f64) -> f64 {
        self.pour_all(&[(q, metric, alpha_m)])[0]
    }
    fn rewards(&mut self, batch: &[Rollout<'_>]) -> Vec<f64> {
        let items: Vec<(&[f64], &Metric, f64)> = batch.iter().map(|r| (r.q, r.metric, r.alpha_m)).collect();
        self.pour_all(&items)
    }
    fn reward_nearest(&mut self, q: &[f64]) -> f64 {
        self.pour_all(&[(q, &Metric::identity(2), 1e10)])[0]
    }
    fn failure(&mut self) -> Option<String> {
        self.failure.clone()
    }
}

/// One line describing a learned 2-D metric: α_m·M, and M normalised like the paper's
/// eq. 15 (÷ M₁₁).
pub fn learned_metric_line(metric: &Metric, alpha_m: f64) -> String {
    let scaled: Vec<Vec<f64>> = metric.m_rows().iter().map(|r| r.iter().map(|v| v * alpha_m).collect()).collect();
    let n = normalised_m(metric);
    format!(
        "learned α_m M = {scaled:.2?}, normalised (eq. 15, ÷ M₁₁) [[1, {:.3}], [{:.3}, {:.3}]]",
        n[0][1], n[1][0], n[1][1]
    )
}

/// M's rows divided by M₁₁, as the paper's eq. 15 prints a learned metric.
pub fn normalised_m(metric: &Metric) -> Vec<Vec<f64>> {
    let m = metric.m_rows();
    m.iter().map(|r| r.iter().map(|v| v / m[0][0]).collect()).collect()
}

/// Mean, standard deviation (over n) and maximum of `xs` (zeros when it is empty).
pub fn mean_sd_max(xs: &[f64]) -> (f64, f64, f64) {
    let n = xs.len().max(1) as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let sd = (xs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
    (mean, sd, xs.iter().copied().fold(0.0, f64::max))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_camera_reports_a_still_target_with_seeded_gaussian_noise_of_its_sd() {
        let camera = || Camera { sd_m: 0.002, rng: reblend_maths::rng::Rng::new(4242) };
        let (mut a, mut b) = (camera(), camera());
        let q = [0.8, 0.6];
        let draws: Vec<Vec<f64>> = (0..4000).map(|_| a.see(&q)).collect();
        assert!(draws.iter().all(|d| d == &b.see(&q)), "the same seed, the same reports");
        for i in 0..2 {
            let e: Vec<f64> = draws.iter().map(|d| d[i] - q[i]).collect();
            let (mean, sd, _) = mean_sd_max(&e);
            assert!(mean.abs() < 2e-4 && (sd / 0.002 - 1.0).abs() < 0.05, "coordinate {i}: mean {mean}, sd {sd}");
        }
        assert_ne!(draws[0], draws[1], "a fresh draw per roll-out");
    }
}
