//! The model worker: reads, validates, builds and times models off the RT thread, so the
//! command loop keeps answering while a load runs, and a load that never ends is abandoned.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use iceoryx2::identifiers::UniqueClientId;
use reblend_config::daemon::AlphaS;
use reblend_config::daemon::Config;
use reblend_ipc::{Reply, ReplyCode, Request, Telemetry};
use reblend_maths::blend::{BlendParams, GlideBounds};
use reblend_maths::model::Model;
use reblend_maths::policy::Policy;
use reblend_record::LoadedModel;
use reblend_rt::{PreparedPolicy, RtCommand, RtReply};

use super::cache::ReplyCache;
use super::rt_client::RtClient;
use super::{Active, panic_message, send_reply, status};

/// A model built for this daemon.
pub struct Prepared {
    /// What the RT thread swaps in.
    pub policy: PreparedPolicy,
    /// Its JSON (for recordings).
    pub loaded: LoadedModel,
    /// A warning for the client and the log: see [`Config::limits_warning`].
    pub warning: Option<String>,
}

/// The model worker: reads, validates, builds and times models on a thread of its own, so
/// the command loop keeps answering (stop, status, shutdown) while a load runs, and a load
/// that never ends is abandoned at `models.load_timeout`.
pub(super) struct Loader {
    pub(super) jobs: mpsc::Sender<(u64, PathBuf)>,
    done: mpsc::Receiver<(u64, Result<Prepared, String>)>,
    thread: std::thread::JoinHandle<()>,
}

impl Loader {
    pub(super) fn spawn(cfg: &Config) -> std::io::Result<Self> {
        let (jobs, job_rx) = mpsc::channel::<(u64, PathBuf)>();
        let (done_tx, done) = mpsc::channel();
        let cfg = cfg.clone();
        let thread = std::thread::Builder::new().name("reblendd-loader".into()).spawn(move || {
            while let Ok((id, path)) = job_rx.recv() {
                let result = guarded_load(|| prepare(&path, &cfg));
                if done_tx.send((id, result)).is_err() {
                    return; // abandoned: the command loop has a new worker
                }
            }
        })?;
        Ok(Self { jobs, done, thread })
    }

    /// Gives the worker up: its channels close, so it ends as soon as its load does (its
    /// result is dropped); the handle tells when it has.
    fn abandon(self) -> std::thread::JoinHandle<()> {
        self.thread
    }
}

/// Model workers given up on while their load may still be running: each abandoned load
/// may leave one stuck (a read blocked on a network file system). Only those still running
/// count against [`MAX_ABANDONED`]: one whose load ended late frees its slot again.
#[derive(Default)]
pub(super) struct Abandoned(Vec<std::thread::JoinHandle<()>>);

impl Abandoned {
    /// The abandoned workers still running (those that ended are forgotten).
    pub(super) fn running(&mut self) -> usize {
        self.0.retain(|h| !h.is_finished());
        self.0.len()
    }
}

/// Abandoned model workers tolerated while still running; with this many stuck, loads are
/// refused until one of them ends.
pub(super) const MAX_ABANDONED: usize = 4;

/// Why no load can start now (no model worker), truthfully: stuck workers, or none could
/// be started.
pub(super) fn no_worker_reason(abandoned: &mut Abandoned) -> String {
    match abandoned.running() {
        n if n >= MAX_ABANDONED => format!(
            "no model worker: {n} earlier loads that took longer than models.load_timeout are still running \
             (each holds a worker); a load is possible again as soon as one of them ends"
        ),
        _ => "the model worker could not be started (see the daemon's log)".into(),
    }
}

/// A load in progress: its request waits for the answer.
pub(super) struct PendingLoad {
    pub(super) job: u64,
    pub(super) active: Active,
    pub(super) client: UniqueClientId,
    pub(super) request: Request,
    pub(super) path: PathBuf,
    pub(super) deadline: Instant,
}

/// Answers the load in progress if the worker finished it, or abandons it past its
/// deadline (the worker may be stuck: a new one takes the next load).
pub(super) fn finish_load(
    pending: &mut Option<PendingLoad>,
    loader: &mut Option<Loader>,
    abandoned: &mut Abandoned,
    cfg: &Config,
    rtc: &mut RtClient,
    cache: &mut ReplyCache,
    record: &crate::record::Handle,
) {
    // A worker for the next load, once fewer than MAX_ABANDONED stuck ones still run.
    if loader.is_none() && pending.is_none() && abandoned.running() < MAX_ABANDONED {
        *loader = Loader::spawn(cfg).map_err(|e| eprintln!("reblendd: could not start a model worker: {e}")).ok();
    }
    let Some(l) = loader.as_ref() else { return };
    let result = match l.done.try_recv() {
        Ok((job, result)) if pending.as_ref().is_some_and(|p| p.job == job) => Some(result),
        Ok(_) => None, // the late result of an abandoned load: dropped here
        Err(mpsc::TryRecvError::Empty) => None,
        Err(mpsc::TryRecvError::Disconnected) => {
            // The worker ended (it cannot panic: loads run guarded); start another.
            *loader = Loader::spawn(cfg).ok();
            Some(Err("the model worker stopped; a new one takes the next load".into()))
        }
    };
    let Some(p) = pending.take_if(|p| result.is_some() || Instant::now() >= p.deadline) else { return };
    let reply = match result {
        Some(Ok(Prepared { policy, loaded, warning })) => {
            record.swapping(&loaded);
            // Updates read during the swap are judged by an unknown model; after it, by
            // the new one (or again the old one, if the RT thread refused it).
            let new_rules = rules_of(&policy);
            let old_rules = crate::env::swap_rules(crate::env::Rules::Unknown);
            let answer = rtc.call(RtCommand::Swap(Box::new(policy)));
            crate::env::set_rules(match &answer {
                Some(RtReply { result: Ok(_), .. }) => new_rules,
                Some(RtReply { result: Err(_), .. }) => old_rules,
                None => crate::env::Rules::Unknown,
            });
            match answer {
                Some(RtReply { result: Ok(m), status, .. }) => {
                    record.swapped(loaded);
                    match warning {
                        Some(w) => Reply::new(ReplyCode::Ok, &format!("{m}; {w}"), status),
                        None => Reply::new(ReplyCode::Ok, m, status),
                    }
                }
                Some(RtReply { result: Err(r), status, .. }) => Reply::new(ReplyCode::Refused, r.reason(), status),
                None => Reply::new(ReplyCode::Failed, "the RT thread did not answer within 1 s", Telemetry::empty()),
            }
        }
        Some(Err(e)) => Reply::new(ReplyCode::Failed, &e, status(rtc)),
        None => {
            let msg = format!(
                "{}: loading took longer than models.load_timeout ({:?}) and was abandoned",
                p.path.display(),
                cfg.models.load_timeout
            );
            eprintln!("reblendd: {msg}");
            // The old worker may never return (a read stuck on a network file system): a
            // new one takes the next load, while fewer than MAX_ABANDONED stuck ones run.
            if let Some(old) = loader.take() {
                abandoned.0.push(old.abandon());
            }
            if abandoned.running() < MAX_ABANDONED {
                *loader = Loader::spawn(cfg).ok();
            }
            Reply::new(ReplyCode::Failed, &msg, status(rtc))
        }
    };
    cache.insert(p.client, p.request, reply);
    send_reply(p.active, reply);
}

/// The rules `policy` judges env updates by, for the clients' own accounts (see
/// [`crate::env::Rules`]).
pub fn rules_of(policy: &PreparedPolicy) -> crate::env::Rules {
    crate::env::Rules::Model { dim: policy.policy.state_dim(), bounds: policy.bounds.clone() }
}

/// Reads, validates, builds and times the model at `path` for this daemon's robot (off the
/// RT thread: on the model worker, or at start). Refused, with the reason: a path that is
/// not a regular file or is too large, a model with more entries or basis functions than
/// `[models]` allows, the wrong DoF, a start or goal outside the joint limits, a step that
/// would not fit `models.tick_budget` of the period.
pub fn prepare(path: &Path, cfg: &Config) -> Result<Prepared, String> {
    // Errors of the file itself name the path already; the others get it here.
    let checked = check_and_build(path, cfg);
    checked.map_err(|(named, e)| if named { e } else { format!("{}: {e}", path.display()) })
}

fn check_and_build(path: &Path, cfg: &Config) -> Result<Prepared, (bool, String)> {
    let limits = &cfg.models;
    let model = Model::load_bounded(path, limits.max_file_bytes).map_err(|e| (true, e.to_string()))?;
    let unnamed = |e: String| (false, e);
    check_model(&model, cfg).map_err(unnamed)?;
    // Built once: the glide bounds come from the policy the RT thread will run, and the
    // α_s they decide is set on it (the model's own α_s is valid: checked at load).
    let mut policy = PreparedPolicy::pruned(&model, model.blend_params(cfg.filter), cfg.prune).map_err(unnamed)?;
    let bounds = match (&policy.policy, cfg.alpha_s) {
        (Policy::Dense(p), _) => Some(p.glide_bounds()),
        // The same bounds, from the dense blend built for them: every entry run through
        // its movement once (about 0.3 s per 1000 entries), only where auto needs them.
        (Policy::Pruned(_), AlphaS::Auto) => {
            Some(model.policy(None, cfg.filter).map_err(|e| unnamed(e.to_string()))?.glide_bounds())
        }
        (Policy::Pruned(_), _) => {
            eprintln!(
                "reblendd: {}: pruned blend with a set α_s: the glide bounds (and the warning on demonstrations \
                 beyond the limits) are not computed; the limiter holds every setpoint as always",
                path.display()
            );
            None
        }
    };
    let (alpha_s, how) = match &bounds {
        Some(b) => cfg.alpha_s_for(&model, b),
        None => cfg.alpha_s_for(&model, &GlideBounds::unknown(model.db.dofs())),
    };
    let params = BlendParams { alpha_s, ..model.blend_params(cfg.filter) };
    policy.policy.set_params(params).map_err(|e| unnamed(e.to_string()))?;
    eprintln!("reblendd: {}: {how}", path.display());
    let warning = bounds.as_ref().and_then(|b| cfg.limits_warning(b));
    if let Some(w) = &warning {
        eprintln!("reblendd: {}: {w}", path.display());
    }
    let step_ns = trial_step_ns(&mut policy.policy, &model, cfg).map_err(unnamed)?;
    let budget_ns = limits.tick_budget * cfg.period_ns() as f64;
    if step_ns > budget_ns {
        return Err(unnamed(format!(
            "a step of this model takes about {:.0} µs (timed off the RT thread), more than models.tick_budget = {} of the {:.0} µs period ({:.0} µs)",
            step_ns / 1e3,
            limits.tick_budget,
            cfg.period_ns() as f64 / 1e3,
            budget_ns / 1e3
        )));
    }
    let json = serde_json::to_value(&model).map_err(|e| unnamed(format!("the model does not serialise: {e}")))?;
    Ok(Prepared { policy, loaded: LoadedModel { path: path.display().to_string(), json }, warning })
}

/// The model's shape against `[models]` and the robot, its poses against the joint limits.
fn check_model(model: &Model, cfg: &Config) -> Result<(), String> {
    let limits = &cfg.models;
    let db = &model.db;
    if db.dofs() != cfg.home.len() {
        return Err(format!("the model has {} DoF; the robot has {}", db.dofs(), cfg.home.len()));
    }
    if db.len() > limits.max_entries {
        return Err(format!("the model has {} entries; models.max_entries allows {}", db.len(), limits.max_entries));
    }
    if db.basis() > limits.max_basis {
        return Err(format!(
            "the model's DMPs have {} basis functions; models.max_basis allows {}",
            db.basis(),
            limits.max_basis
        ));
    }
    let jl = &cfg.limits;
    for (k, e) in db.entries().iter().enumerate() {
        for (what, pose) in [("start", e.dmp.y0()), ("goal", e.dmp.goal())] {
            if let Some((j, v)) = pose.iter().enumerate().find(|&(j, v)| !(jl.pos_min[j]..=jl.pos_max[j]).contains(v)) {
                let v = if v.abs() < 1e4 { format!("{v:.4}") } else { format!("{v:e}") };
                return Err(format!(
                    "entry {k}'s {what} puts joint {j} at {v} rad, outside the limits [{:.4}, {:.4}] rad",
                    jl.pos_min[j], jl.pos_max[j]
                ));
            }
        }
    }
    Ok(())
}

/// What one step of `model`'s blend costs \[ns\]: the fastest of three timed batches of
/// 50 steps at the centre of its state bounds (the fastest, so that another process taking
/// the CPU meanwhile does not count against the model).
///
/// `policy` is the one the RT thread will run, and is left where it was built: restarted at
/// the first entry's state.
fn trial_step_ns(policy: &mut Policy, model: &Model, cfg: &Config) -> Result<f64, String> {
    let mut out = policy.output();
    let b = &model.q_bounds;
    let q: Vec<f64> = b.lo.iter().zip(&b.hi).map(|(lo, hi)| 0.5 * (lo + hi)).collect();
    policy.restart(&q).map_err(|e| e.to_string())?;
    let dt = cfg.period_ns() as f64 * 1e-9;
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t0 = Instant::now();
        for _ in 0..50 {
            policy.step(dt, &mut out).map_err(|e| e.to_string())?;
        }
        best = best.min(t0.elapsed().as_nanos() as f64 / 50.0);
    }
    policy.restart(&model.db.entries()[0].q).map_err(|e| e.to_string())?;
    Ok(best)
}

/// [`guarded`](super::guarded) for the model worker: a panic while loading is a Failed load, not a dead
/// worker.
fn guarded_load<T>(f: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let what = panic_message(&panic);
        eprintln!("reblendd: BUG: loading a model panicked ({what}); the daemon keeps running");
        Err(format!("internal error: {what}"))
    })
}
