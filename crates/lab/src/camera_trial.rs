//! `reblend reproduce camera`: what a camera does to the reaction (issue 36). The reaching
//! model (docs/results/reaching/model.json, the demo's) executes on lwr-sim's moving
//! table target (`--world reach-target`) through reblendd while the target moves along
//! seeded paths, seen through lwr-sim's camera — (a) noise-free, without latency or drops,
//! at the camera's rate; (b) the default camera (config/lwr-sim.toml `[camera]`) — the
//! same paths in both. Per run: the limiter's ticks, the weights' total variation over
//! the movement, the final error to the true final target, and the latency and noise the
//! daemon's applied states show against the truth.
//!
//! **The weights per tick** come from the daemon's recording of each run (MCAP,
//! `reblend record`): it holds every tick with the four strongest weights, every applied
//! environment update with its tick, and the start. The total variation needs all 15
//! weights, so they are re-computed by the blend (`BlendedPolicy`, the controller's own)
//! restarted at the start's state, given each update at the tick that applied it and
//! stepped with each tick's time step; the recorded four are the check: the largest
//! difference to them is reported, and a run whose difference exceeds 1e-9 fails.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use reblend_config::LinkKind;
use reblend_ipc::OutcomeTask;
use reblend_maths::blend::{BlendParams, BlendedPolicy, WeightFilter};
use reblend_maths::model::Model;
use reblend_maths::rng::Rng;
use reblend_sim::camera::CameraSpec;
use reblend_sim::tasks::reach_target::{TargetPath, X_RANGE, Y_RANGE};
use serde_json::Value;

use crate::camera_report::{CameraRun, Condition, write_results};
use crate::session::RobotSession;

/// Settings of `reblend reproduce camera`.
pub struct CameraSettings {
    /// Where tables.md and results.json go.
    pub out_dir: PathBuf,
    /// How many seeded paths.
    pub paths: usize,
    /// The robot link.
    pub link: LinkKind,
}

/// The seed of the paths.
pub const PATH_SEED: u64 = 36;

/// How far a path's target moves at least \[m\].
pub const MIN_TRAVEL: f64 = 0.15;

/// The largest difference allowed between the re-computed weights and the daemon's
/// recorded four strongest.
pub const WEIGHT_CHECK: f64 = 1e-9;

/// `n` seeded paths across the demonstrations' square, each moving at least
/// [`MIN_TRAVEL`] over 5 to 8 s (the movements last 8–16 s: the target moves through the
/// first half of each, then holds, and the movement settles on it).
pub fn paths(n: usize) -> Vec<TargetPath> {
    let mut rng = Rng::new(PATH_SEED);
    let inner = |r: &mut Rng, (lo, hi): (f64, f64)| r.range(lo + 0.02, hi - 0.02);
    (0..n)
        .map(|_| {
            loop {
                let from = [inner(&mut rng, X_RANGE), inner(&mut rng, Y_RANGE)];
                let to = [inner(&mut rng, X_RANGE), inner(&mut rng, Y_RANGE)];
                let move_s = rng.range(5.0, 8.0);
                if (from[0] - to[0]).hypot(from[1] - to[1]) >= MIN_TRAVEL {
                    break TargetPath { from, to, move_s };
                }
            }
        })
        .collect()
}

/// Runs the trial and writes `out_dir/{tables.md, results.json}`.
pub fn run(a: CameraSettings) -> Result<()> {
    if a.paths == 0 {
        bail!("--paths must be at least 1");
    }
    let t0 = Instant::now();
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("creating {}", a.out_dir.display()))?;
    let model = crate::demo::reaching_model()?;
    let paths = paths(a.paths);
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the signal handler")?;
    }
    let camera = CameraSpec::DEFAULT;
    let mut conditions = Vec::new();
    for (name, spec) in [("noise-free", camera.noise_free()), ("camera", camera)] {
        println!(
            "{name}: {} Hz, {} mm noise, {} ms latency, {} % dropped; {} paths",
            spec.rate_hz,
            spec.noise_m * 1e3,
            spec.latency_s * 1e3,
            spec.drop_rate * 100.0,
            paths.len()
        );
        let runs = execute_condition(&a, &model, &paths, name, spec, &stop)?;
        conditions.push(Condition { name: name.into(), camera: spec.into(), runs });
    }
    write_results(&a.out_dir, &paths, &conditions, t0.elapsed().as_secs_f64())
}

/// Every path executed on one lwr-sim whose camera is `spec`.
fn execute_condition(
    a: &CameraSettings,
    model: &Model,
    paths: &[TargetPath],
    name: &str,
    spec: CameraSpec,
    stop: &Arc<AtomicBool>,
) -> Result<Vec<CameraRun>> {
    let work = std::env::temp_dir().join(format!("reblend-reproduce-camera-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let model_path = work.join("reach.json");
    model.save(&model_path)?;
    let instance = format!("reproduce-camera-{}-{name}", std::process::id());
    let tune = move |c: &mut reblend_sim::config::Raw| {
        c.camera.enabled = Some(true);
        c.camera.rate_hz = Some(spec.rate_hz);
        c.camera.noise_mm = Some(spec.noise_m * 1e3);
        c.camera.latency = Some(format!("{}us", (spec.latency_s * 1e6).round()));
        c.camera.drop_rate = Some(spec.drop_rate);
        c.camera.seed = Some(spec.seed);
    };
    let session = RobotSession::start_configured(
        &work.join("session"),
        &instance,
        &model_path,
        a.link,
        &["--world".into(), "reach-target".into()],
        &tune,
    )?;
    let mut exec = crate::learn_cmd::loaded_executor(&instance, &model_path, model)?;
    exec.stop = Some(stop.clone());
    let mut runs = Vec::new();
    for (k, path) in paths.iter().enumerate() {
        let file = session.dir.join(format!("run-{k}.mcap"));
        let _ = std::fs::remove_file(&file);
        exec.outcomes().outcome(OutcomeTask::ReachPath, &path.encode()).map_err(|e| anyhow!("path {k}: {e}"))?;
        exec.daemon().record_start(&file).map_err(|e| anyhow!("recording path {k}: {e}"))?;
        let x = exec.execute(OutcomeTask::Reach, &path.from, &model.metric, model.alpha_m);
        let stopped = exec.daemon().record_stop().map_err(|e| anyhow!("ending the recording of path {k}: {e}"))?;
        let x = x.map_err(|e| anyhow!("{name}, path {k}: {e}"))?;
        if !stopped.contains(" 0 events lost") {
            bail!("{name}, path {k}: the recording lost events ({stopped}): its weights cannot be re-computed");
        }
        let end = exec.outcomes().outcome(OutcomeTask::Reach, &path.to).map_err(|e| anyhow!("path {k}: {e}"))?;
        let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
        let w = analyse(&bytes, model, path).map_err(|e| anyhow!("{name}, path {k}: {}: {e}", file.display()))?;
        let run = CameraRun {
            path: k,
            limited_ticks: x.limited_ticks,
            total_variation: w.tv,
            tv_still: w.tv_still,
            weight_check: w.check,
            final_error_mm: end.error_m * 1e3,
            movement_s: w.movement_s,
            updates: w.updates,
            lag_ms: w.lag_ms,
            noise_mm: w.noise_mm,
            largest_error_mm: w.largest_error_mm,
        };
        println!(
            "  path {k}: {} limited ticks, TV {:.4} ({:.4} after the target stopped), final error {:.2} mm, {:.1} s moving (target {:.1} s), {} updates {:.0} ms late, noise {:.2} mm (weights checked to {:.1e})",
            run.limited_ticks,
            run.total_variation,
            run.tv_still,
            run.final_error_mm,
            run.movement_s,
            path.move_s,
            run.updates,
            run.lag_ms,
            run.noise_mm,
            run.weight_check
        );
        if w.check > WEIGHT_CHECK {
            bail!("{name}, path {k}: the re-computed weights differ from the recorded ones by {:.3e}", w.check);
        }
        if run.movement_s <= path.move_s {
            bail!(
                "{name}, path {k}: the movement ended before the target stopped: the trial would not test a moving target to the end"
            );
        }
        let _ = std::fs::remove_file(&file);
        runs.push(run);
    }
    drop(exec);
    let summary = session.finish();
    println!("  lwr-sim: {}", summary.trim());
    let _ = std::fs::remove_dir_all(&work);
    Ok(runs)
}

/// What one run's recording shows.
#[derive(Debug, Clone)]
pub struct Weights {
    /// Σ_t Σ_i |w_i(t) − w_i(t−1)| over the movement's ticks.
    pub tv: f64,
    /// The part of `tv` after the target stopped (from the tick that sees the world at
    /// the path's end on).
    pub tv_still: f64,
    /// The largest |re-computed − recorded| of the four strongest weights.
    pub check: f64,
    /// Ticks of the movement × their time step \[s\].
    pub movement_s: f64,
    /// Environment updates applied during the movement.
    pub updates: usize,
    /// The delay that best lines the applied states up with the truth \[ms\].
    pub lag_ms: f64,
    /// The RMS of the applied − true state at that delay, per coordinate \[mm\].
    pub noise_mm: f64,
    /// The largest |applied − true at the same tick| \[mm\]: what the daemon is told
    /// against where the target is.
    pub largest_error_mm: f64,
}

/// One tick of a recording.
struct Tick {
    tick: u64,
    dt: f64,
    running: bool,
    index: Vec<usize>,
    weight: Vec<f64>,
}

/// Reads a run's recording (see the module doc) and re-computes its weights with `model`;
/// `path` is the truth.
pub fn analyse(bytes: &[u8], model: &Model, path: &TargetPath) -> Result<Weights, String> {
    let (session, ticks, env, start) = read(bytes)?;
    let env: std::collections::HashMap<u64, Vec<f64>> = env.into_iter().collect();
    let filter: WeightFilter = session["filter"].as_str().ok_or("the session has no filter")?.parse()?;
    let alpha_s = session["alpha_s"].as_f64().ok_or("the session has no alpha_s")?;
    let params = BlendParams { alpha_s, ..model.blend_params(filter) };
    let mut policy = BlendedPolicy::new(&model.db, &model.metric, params).map_err(|e| e.to_string())?;
    let mut out = policy.output();
    let (start_at, start_q) = start.ok_or("no start in the recording")?;
    policy.restart(&start_q).map_err(|e| e.to_string())?;
    let mut prev = policy.weights().to_vec();
    let (mut tv, mut tv_still, mut check, mut moved, mut first) = (0.0, 0.0, 0.0f64, 0.0, None);
    let dt = ticks.first().map_or(1e-3, |t| t.dt);
    let mut applied: Vec<(u64, [f64; 2])> = Vec::new();
    for t in &ticks[start_at..] {
        if let Some(q) = env.get(&t.tick) {
            policy.set_target(q).map_err(|e| e.to_string())?;
            applied.push((t.tick, [q[0], q[1]]));
        }
        if !t.running && first.is_some() {
            break;
        }
        let k0 = *first.get_or_insert(t.tick);
        policy.step(t.dt, &mut out).map_err(|e| e.to_string())?;
        moved += t.dt;
        let w = policy.weights();
        let step: f64 = w.iter().zip(&prev).map(|(a, b)| (a - b).abs()).sum();
        tv += step;
        if (t.tick as f64 - k0 as f64 - 1.0) * dt >= path.move_s {
            tv_still += step;
        }
        prev.copy_from_slice(w);
        for (i, rec) in t.index.iter().zip(&t.weight) {
            check = check.max((w.get(*i).ok_or("a recorded weight of no entry")? - rec).abs());
        }
    }
    let first = first.ok_or("no tick of the movement in the recording")?;
    // The movement's first tick sends the first moving command; lwr-sim's next cycle
    // starts the target's clock and (without latency) the daemon's next tick applies the
    // frame captured then: tick k sees the world at (k − first − 1) ticks.
    let world_t = |k: u64| (k as f64 - first as f64 - 1.0) * dt;
    let during: Vec<_> = applied.iter().filter(|(k, _)| *k > first).collect();
    let residual = |lag: f64| -> f64 {
        let ss: f64 = during
            .iter()
            .map(|(k, q)| {
                let truth = path.at(world_t(*k) - lag);
                (q[0] - truth[0]).powi(2) + (q[1] - truth[1]).powi(2)
            })
            .sum();
        (ss / (2.0 * during.len().max(1) as f64)).sqrt()
    };
    let lag_ticks = (0..=300u32).min_by(|a, b| residual(*a as f64 * dt).total_cmp(&residual(*b as f64 * dt)));
    let lag = lag_ticks.unwrap_or(0) as f64 * dt;
    let largest = during
        .iter()
        .map(|(k, q)| {
            let truth = path.at(world_t(*k));
            (q[0] - truth[0]).hypot(q[1] - truth[1])
        })
        .fold(0.0, f64::max);
    Ok(Weights {
        tv,
        tv_still,
        check,
        movement_s: moved,
        updates: during.len(),
        lag_ms: lag * 1e3,
        noise_mm: residual(lag) * 1e3,
        largest_error_mm: largest * 1e3,
    })
}

/// The recording's session message, its ticks, its applied updates (tick, q) and the last
/// accepted start (how many ticks came before it in the file, and the state it started
/// at: a command is recorded before the tick it preceded).
#[allow(clippy::type_complexity)]
fn read(bytes: &[u8]) -> Result<(Value, Vec<Tick>, Vec<(u64, Vec<f64>)>, Option<(usize, Vec<f64>)>), String> {
    let mut session = Value::Null;
    let (mut ticks, mut env, mut start) = (Vec::new(), Vec::new(), None);
    let mut q: Vec<f64> = Vec::new();
    let stream = mcap::MessageStream::new(bytes).map_err(|e| format!("not an MCAP file: {e}"))?;
    for m in stream {
        let m = m.map_err(|e| format!("reading the recording: {e}"))?;
        let v: Value = serde_json::from_slice(&m.data).map_err(|e| format!("{}: {e}", m.channel.topic))?;
        let tick = || v["tick"].as_u64().ok_or_else(|| format!("{}: no tick", m.channel.topic));
        match m.channel.topic.as_str() {
            "/reblend/session" => {
                q = nums(&v["begin"]["q"]);
                session = v;
            }
            "/reblend/env" => {
                q = nums(&v["q"]);
                env.push((tick()?, q.clone()));
            }
            "/reblend/command" if v["command"] == "start" && v["ok"] == true => start = Some((ticks.len(), q.clone())),
            "/reblend/tick" => ticks.push(Tick {
                tick: tick()?,
                dt: v["dt"].as_f64().ok_or("a tick without dt")?,
                running: v["state"] == "running",
                index: v["weights"]["index"]
                    .as_array()
                    .map_or(vec![], |a| a.iter().filter_map(|x| x.as_u64().map(|i| i as usize)).collect()),
                weight: nums(&v["weights"]["now"]),
            }),
            _ => {}
        }
    }
    Ok((session, ticks, env, start))
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array().map_or(vec![], |a| a.iter().filter_map(Value::as_f64).collect())
}
