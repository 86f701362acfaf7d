//! The command thread: serves the clients' requests, and is the worker that reads, parses
//! and builds models (never the RT thread). Requests reach the RT thread as `RtCommand`s at
//! a tick boundary; the reply carries the RT thread's status.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::identifiers::UniqueClientId;
use reblend_config::daemon::Config;
use reblend_ipc::{self as ipc, Iox, Reply, ReplyCode, Request, Telemetry};
use reblend_maths::blend::BlendParams;
use reblend_maths::model::Model;
use reblend_record::LoadedModel;
use reblend_rt::{Garbage, PreparedPolicy, RtCommand, RtReply};
use reblend_sys::EventFd;

use crate::service::Shared;
use crate::stats::StatsRequest;

/// The command thread's longest sleep without a client's command-ready event.
const COMMAND_FALLBACK_POLL: Duration = Duration::from_millis(5);

/// The command thread's side of the RT thread's command and reply rings.
pub struct RtClient {
    pub tx: rtrb::Producer<(u64, RtCommand)>,
    pub rx: rtrb::Consumer<RtReply>,
    /// Signalled by the RT thread after it pushed replies.
    pub ready: Arc<EventFd>,
    /// The last command's sequence number.
    pub seq: u64,
}

impl RtClient {
    /// A client of the RT thread's rings.
    pub fn new(tx: rtrb::Producer<(u64, RtCommand)>, rx: rtrb::Consumer<RtReply>, ready: Arc<EventFd>) -> Self {
        Self { tx, rx, ready, seq: 0 }
    }

    /// Hands a command to the RT thread and sleeps until its reply (1 s at most). A reply
    /// to an earlier command whose caller gave up is recognised by its sequence number and
    /// dropped, never taken for this one's.
    pub fn call(&mut self, cmd: RtCommand) -> Option<RtReply> {
        self.seq += 1;
        let seq = self.seq;
        if self.tx.push((seq, cmd)).is_err() {
            return None;
        }
        let deadline = Instant::now() + Duration::from_secs(1);
        loop {
            while let Ok(r) = self.rx.pop() {
                if r.seq == seq {
                    return Some(r);
                }
            }
            let left = deadline.checked_duration_since(Instant::now())?;
            // The RT thread pushes, then signals: a reply pushed after the pops above
            // leaves the eventfd readable, so this wait cannot miss it.
            self.ready.wait(left.as_nanos() as u64);
        }
    }
}

/// A reply the daemon already sent, with the request it answered.
struct Sent {
    request: Request,
    reply: Reply,
}

/// The last replies of each client, by (client port, request id): a client that resends a
/// request it got no answer to gets the first answer again, and nothing runs twice. A
/// reused id with another request is not a resend: it is refused, never answered from the
/// cache. Kept per client ([`PER_CLIENT`] each, for the [`CLIENTS`] seen last), so one busy
/// client cannot push another's replies out before that one's resend comes (500 ms later).
/// Status requests are not kept: answering one again is harmless.
struct ReplyCache<K = UniqueClientId>(std::collections::VecDeque<(K, std::collections::VecDeque<Sent>)>);

impl<K> Default for ReplyCache<K> {
    fn default() -> Self {
        Self(std::collections::VecDeque::new())
    }
}

/// Replies kept per client (a client has at most 4 requests outstanding).
const PER_CLIENT: usize = 8;
/// Clients whose replies are kept (the ones seen last).
const CLIENTS: usize = 64;

enum Cached<'a> {
    /// The same request again: its first answer.
    Resend(&'a Reply),
    /// The same id for a different request.
    Conflict,
}

/// Two requests are the same if they decode to the same command.
fn same_request(a: &Request, b: &Request) -> bool {
    a.code == b.code && a.decode() == b.decode()
}

impl<K: PartialEq + Copy> ReplyCache<K> {
    fn lookup(&self, client: K, req: &Request) -> Option<Cached<'_>> {
        if req.id == 0 {
            return None;
        }
        let (_, sent) = self.0.iter().find(|(c, _)| *c == client)?;
        let sent = sent.iter().rev().find(|s| s.request.id == req.id)?;
        Some(if same_request(&sent.request, req) { Cached::Resend(&sent.reply) } else { Cached::Conflict })
    }

    fn insert(&mut self, client: K, request: Request, reply: Reply) {
        if request.id == 0 || request.code == ipc::CommandCode::Status as u32 {
            return;
        }
        let mut entry = match self.0.iter().position(|(c, _)| *c == client) {
            Some(i) => self.0.remove(i).expect("a found index"),
            None => (client, std::collections::VecDeque::with_capacity(PER_CLIENT)),
        };
        if entry.1.len() == PER_CLIENT {
            entry.1.pop_front();
        }
        entry.1.push_back(Sent { request, reply });
        self.0.push_back(entry); // the client seen last at the back
        if self.0.len() > CLIENTS {
            self.0.pop_front();
        }
    }
}

type Active = ActiveRequest<Iox, Request, (), Reply, ()>;

fn send_reply(active: Active, mut reply: Reply) {
    reply.id = active.payload().id;
    match active.loan_uninit() {
        Ok(r) => {
            if let Err(e) = r.write_payload(reply).send() {
                eprintln!("reblendd: could not send a reply: {e:?}");
            }
        }
        Err(e) => eprintln!("reblendd: could not loan a reply: {e:?}"),
    }
}

/// A model built for this daemon.
pub struct Prepared {
    /// What the RT thread swaps in.
    pub policy: PreparedPolicy,
    /// Its JSON (for recordings).
    pub loaded: LoadedModel,
    /// A warning for the client and the log: see [`Config::limits_warning`].
    pub warning: Option<String>,
}

/// The threads the command loop hands work to besides the RT thread.
pub struct Workers {
    /// The statistics thread (write-stats).
    pub stats: mpsc::Sender<StatsRequest>,
    /// The recorder thread.
    pub record: crate::record::Handle,
}

/// The model worker: reads, validates, builds and times models on a thread of its own, so
/// the command loop keeps answering (stop, status, shutdown) while a load runs, and a load
/// that never ends is abandoned at `models.load_timeout`.
struct Loader {
    jobs: mpsc::Sender<(u64, PathBuf)>,
    done: mpsc::Receiver<(u64, Result<Prepared, String>)>,
}

impl Loader {
    fn spawn(cfg: &Config) -> std::io::Result<Self> {
        let (jobs, job_rx) = mpsc::channel::<(u64, PathBuf)>();
        let (done_tx, done) = mpsc::channel();
        let cfg = cfg.clone();
        std::thread::Builder::new().name("reblendd-loader".into()).spawn(move || {
            while let Ok((id, path)) = job_rx.recv() {
                let result = guarded_load(|| prepare(&path, &cfg));
                if done_tx.send((id, result)).is_err() {
                    return; // abandoned: the command loop has a new worker
                }
            }
        })?;
        Ok(Self { jobs, done })
    }
}

/// Stuck model workers tolerated (each abandoned load may leave one behind).
const MAX_ABANDONED: usize = 4;

/// A load in progress: its request waits for the answer.
struct PendingLoad {
    job: u64,
    active: Active,
    client: UniqueClientId,
    request: Request,
    path: PathBuf,
    deadline: Instant,
}

/// Serves requests until shutdown; frees what the RT thread hands back.
pub fn command_loop(
    server: &iceoryx2::port::server::Server<Iox, Request, (), Reply, ()>,
    cmd_wake: &ipc::WakeListener,
    cfg: &Config,
    rtc: &mut RtClient,
    shared: &Shared,
    workers: &Workers,
    garbage_rx: &mut rtrb::Consumer<Garbage>,
) {
    let mut cache = ReplyCache::default();
    let mut batch = Vec::with_capacity(ipc::qos::COMMAND_MAX_CLIENTS * ipc::qos::COMMAND_MAX_ACTIVE_PER_CLIENT);
    let mut turn = 0usize;
    let mut loader = Loader::spawn(cfg).ok();
    let mut abandoned = 0usize;
    let mut pending: Option<PendingLoad> = None;
    let mut jobs = 0u64;
    while !shared.shutdown.load(Ordering::SeqCst) {
        while let Ok(g) = garbage_rx.pop() {
            drop(g); // freed here, never on the RT thread
        }
        finish_load(&mut pending, &mut loader, &mut abandoned, cfg, rtc, &mut cache, &workers.record);
        // Take every pending request first, then serve them in turn. iceoryx2 0.10's
        // `Server::receive` returns the first connection with data in a fixed order, so
        // serving as we receive let the first clients' next requests (sent the instant
        // their replies arrived) come ahead of the others' for as long as they kept
        // sending: under a storm two of four clients got nothing for seconds. A batch
        // holds at most one request per client (each waits for its reply; resends aside).
        // Its order rotates: the client answered last tends to miss the next batch.
        loop {
            match server.receive() {
                Ok(Some(a)) => batch.push(a),
                Ok(None) => break,
                Err(e) => {
                    eprintln!("reblendd: command receive failed: {e:?}");
                    break;
                }
            }
        }
        let served = !batch.is_empty();
        if served {
            let first = turn % batch.len();
            batch.rotate_left(first);
            turn = turn.wrapping_add(1);
        }
        for active in batch.drain(..) {
            let req = *active.payload();
            let client = active.origin();
            match cache.lookup(client, &req) {
                Some(Cached::Resend(first)) => {
                    send_reply(active, *first); // the first answer again, nothing runs twice
                    continue;
                }
                Some(Cached::Conflict) => {
                    let msg = format!(
                        "request id {} was already used by this client for a different request: send it with a new id",
                        req.id
                    );
                    send_reply(active, Reply::new(ReplyCode::BadRequest, &msg, status(rtc)));
                    continue;
                }
                None => {}
            }
            // The load in progress is in no cache yet: a resend of it, or its id reused.
            if let Some(p) = &mut pending
                && req.id != 0
                && p.client == client
                && p.request.id == req.id
            {
                if same_request(&p.request, &req) {
                    p.active = active; // a resend: the newest copy gets the answer
                } else {
                    let msg = format!(
                        "request id {} is the id of the model load in progress: send this request with a new id",
                        req.id
                    );
                    send_reply(active, Reply::new(ReplyCode::BadRequest, &msg, status(rtc)));
                }
                continue;
            }
            // Decoded once: loads go to the model worker, everything else is served here.
            let command = match req.decode() {
                Ok(ipc::Command::LoadModel(path)) => Err(path),
                other => Ok(other),
            };
            if let Err(path) = command {
                match &mut pending {
                    Some(p) => {
                        let msg = format!("a model load ({}) is in progress", p.path.display());
                        send_reply(active, Reply::new(ReplyCode::Busy, &msg, status(rtc)));
                    }
                    None => {
                        let started = loader.as_ref().is_some_and(|l| l.jobs.send((jobs + 1, path.clone())).is_ok());
                        if started {
                            jobs += 1;
                            let deadline = Instant::now() + cfg.models.load_timeout;
                            pending = Some(PendingLoad { job: jobs, active, client, request: req, path, deadline });
                        } else {
                            let msg = if abandoned >= MAX_ABANDONED {
                                "no model worker: earlier loads never finished (restart the daemon)"
                            } else {
                                "the model worker is not running"
                            };
                            let reply = Reply::new(ReplyCode::Failed, msg, status(rtc));
                            send_reply(active, reply);
                        }
                    }
                }
                continue;
            }
            let Ok(decoded) = command else { continue };
            let reply = guarded(|| handle(decoded, rtc, shared, workers));
            cache.insert(client, req, reply);
            send_reply(active, reply);
        }
        if !served {
            // Until a client's command-ready event; clients that do not notify are served
            // within COMMAND_FALLBACK_POLL (a load's end too).
            cmd_wake.wait(COMMAND_FALLBACK_POLL);
        }
    }
    if let Some(p) = pending {
        let msg = format!("{}: the daemon is shutting down; the load was abandoned", p.path.display());
        send_reply(p.active, Reply::new(ReplyCode::Failed, &msg, status(rtc)));
    }
    // A reply iceoryx2 dropped (a client whose response connection was not up yet — the
    // shutdown request's own, typically) is asked for again after the client's resend
    // interval: answer resends from the cache a little longer, and anything new with the
    // reason, so no client is left without an answer by a daemon that just left.
    let grace = Instant::now() + SHUTDOWN_GRACE;
    while Instant::now() < grace {
        while let Ok(Some(active)) = server.receive() {
            let req = *active.payload();
            let reply = match cache.lookup(active.origin(), &req) {
                Some(Cached::Resend(first)) => *first,
                _ => Reply::new(ReplyCode::Refused, "reblendd is shutting down", Telemetry::empty()),
            };
            send_reply(active, reply);
        }
        cmd_wake.wait(Duration::from_millis(20));
    }
}

/// How long the command thread still answers after shutdown: two of the clients' resend
/// intervals ([`reblend_client::RESEND_AFTER`]) and a margin.
const SHUTDOWN_GRACE: Duration = Duration::from_millis(1200);

/// The RT thread's telemetry now (empty if it does not answer).
fn status(rtc: &mut RtClient) -> Telemetry {
    rtc.call(RtCommand::Status).map_or_else(Telemetry::empty, |r| r.status)
}

/// Answers the load in progress if the worker finished it, or abandons it past its
/// deadline (the worker may be stuck: a new one takes the next load).
fn finish_load(
    pending: &mut Option<PendingLoad>,
    loader: &mut Option<Loader>,
    abandoned: &mut usize,
    cfg: &Config,
    rtc: &mut RtClient,
    cache: &mut ReplyCache,
    record: &crate::record::Handle,
) {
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
            match rtc.call(RtCommand::Swap(Box::new(policy))) {
                Some(RtReply { result: Ok(m), status, .. }) => {
                    record.swapped(loaded);
                    match warning {
                        Some(w) => Reply::new(ReplyCode::Ok, &format!("{m}; {w}"), status),
                        None => Reply::new(ReplyCode::Ok, m, status),
                    }
                }
                Some(RtReply { result: Err(m), status, .. }) => Reply::new(ReplyCode::Refused, m, status),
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
            // new one takes the next load, up to MAX_ABANDONED stuck workers.
            *abandoned += 1;
            *loader = if *abandoned < MAX_ABANDONED { Loader::spawn(cfg).ok() } else { None };
            Reply::new(ReplyCode::Failed, &msg, status(rtc))
        }
    };
    cache.insert(p.client, p.request, reply);
    send_reply(p.active, reply);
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
    let mut policy = PreparedPolicy::from_model(&model, cfg.filter).map_err(unnamed)?;
    let bounds = policy.policy.glide_bounds();
    let (alpha_s, how) = cfg.alpha_s_for(&model, &bounds);
    let params = BlendParams { alpha_s, ..model.blend_params(cfg.filter) };
    policy.policy.set_params(params).map_err(|e| unnamed(e.to_string()))?;
    eprintln!("reblendd: {}: {how}", path.display());
    let warning = cfg.limits_warning(&bounds);
    if let Some(w) = &warning {
        eprintln!("reblendd: {}: {w}", path.display());
    }
    let step_ns = trial_step_ns(&model, cfg).map_err(unnamed)?;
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
fn trial_step_ns(model: &Model, cfg: &Config) -> Result<f64, String> {
    let mut policy = model.policy(None, cfg.filter).map_err(|e| e.to_string())?;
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
    Ok(best)
}

/// [`guarded`] for the model worker: a panic while loading is a Failed load, not a dead
/// worker.
fn guarded_load<T>(f: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let what = panic_message(&panic);
        eprintln!("reblendd: BUG: loading a model panicked ({what}); the daemon keeps running");
        Err(format!("internal error: {what}"))
    })
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic".into())
}

/// Runs `f` (serving one request), turning a panic — a bug — into a Failed reply
/// ("internal error: …") and a BUG line in the log instead of unwinding out of the command
/// thread: the daemon keeps serving, and the RT thread, another thread, keeps holding.
fn guarded(f: impl FnOnce() -> Reply) -> Reply {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let what = panic_message(&panic);
        eprintln!("reblendd: BUG: serving a request panicked ({what}); the daemon keeps running");
        Reply::new(ReplyCode::Failed, &format!("internal error: {what}"), Telemetry::empty())
    })
}

/// Serves one decoded request (`Err`: why it did not decode) other than a model load,
/// which the command loop hands to the model worker.
fn handle(decoded: Result<ipc::Command, String>, rtc: &mut RtClient, shared: &Shared, workers: &Workers) -> Reply {
    let cmd = match decoded {
        Ok(c) => c,
        Err(e) => return Reply::new(ReplyCode::BadRequest, &e, status(rtc)),
    };
    let rt_cmd = match cmd {
        ipc::Command::Status => RtCommand::Status,
        ipc::Command::Start => RtCommand::Start,
        ipc::Command::Stop => RtCommand::Stop,
        ipc::Command::Reset => RtCommand::Reset,
        ipc::Command::Home => RtCommand::Home,
        ipc::Command::SetAlphaS(a) => RtCommand::SetAlphaS(a),
        ipc::Command::SetMetric(m) => RtCommand::SetMetric(Box::new(m)),
        ipc::Command::LoadModel(_) => {
            return Reply::new(
                ReplyCode::Failed,
                "internal error: a model load reached the synchronous handler",
                status(rtc),
            );
        }
        ipc::Command::WriteStats { reset } => {
            let (tx, rx) = std::sync::mpsc::channel();
            let msg = if workers.stats.send(StatsRequest { reset, reply: tx }).is_ok() {
                rx.recv_timeout(Duration::from_secs(5))
                    .unwrap_or_else(|_| Err("the statistics thread did not answer".into()))
            } else {
                Err("the statistics thread is gone".into())
            };
            return match msg {
                Ok(m) => Reply::new(ReplyCode::Ok, &m, status(rtc)),
                Err(e) => Reply::new(ReplyCode::Failed, &e, status(rtc)),
            };
        }
        ipc::Command::RecordStart(path) => {
            return match workers.record.start(&path) {
                Ok(m) => Reply::new(ReplyCode::Ok, &m, status(rtc)),
                Err(e) => Reply::new(ReplyCode::Failed, &e, status(rtc)),
            };
        }
        ipc::Command::RecordStop => {
            return match workers.record.stop() {
                Ok(m) => Reply::new(ReplyCode::Ok, &m, status(rtc)),
                Err(e) if e == "not recording" => Reply::new(ReplyCode::Refused, &e, status(rtc)),
                Err(e) => Reply::new(ReplyCode::Failed, &e, status(rtc)),
            };
        }
        ipc::Command::Shutdown => {
            shared.shutdown.store(true, Ordering::SeqCst);
            return Reply::new(ReplyCode::Ok, "shutting down", status(rtc));
        }
    };
    match rtc.call(rt_cmd) {
        Some(RtReply { result: Ok(m), status, .. }) => Reply::new(ReplyCode::Ok, m, status),
        Some(RtReply { result: Err(m), status, .. }) => Reply::new(ReplyCode::Refused, m, status),
        None => Reply::new(ReplyCode::Failed, "the RT thread did not answer within 1 s", Telemetry::empty()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_clients_replies_are_kept_apart_and_a_reused_id_is_a_conflict() {
        let mut cache = ReplyCache::<u32>::default();
        let req = |code: ipc::CommandCode, id: u64| Request { id, ..Request::new(code) };
        let ok = |m: &str| Reply::new(ReplyCode::Ok, m, Telemetry::empty());
        cache.insert(1, req(ipc::CommandCode::Start, 7), ok("running"));
        // Another client's many requests do not push client 1's reply out.
        for id in 100..1000 {
            cache.insert(2, req(ipc::CommandCode::Reset, id), ok("ready"));
        }
        assert!(
            matches!(cache.lookup(1, &req(ipc::CommandCode::Start, 7)), Some(Cached::Resend(r)) if r.message.get() == Ok("running"))
        );
        assert!(matches!(cache.lookup(1, &req(ipc::CommandCode::Stop, 7)), Some(Cached::Conflict)));
        // The same id from another client is another request; id 0 and Status are not kept.
        assert!(cache.lookup(3, &req(ipc::CommandCode::Start, 7)).is_none());
        cache.insert(1, req(ipc::CommandCode::Status, 8), ok("status"));
        cache.insert(1, req(ipc::CommandCode::Start, 0), ok("running"));
        assert!(cache.lookup(1, &req(ipc::CommandCode::Status, 8)).is_none());
        assert!(cache.lookup(1, &req(ipc::CommandCode::Start, 0)).is_none());
    }

    /// A bug that panics while a request is served must not take the daemon down: the
    /// client gets "internal error" and the command loop goes on (RELIABILITY.md).
    #[test]
    fn a_panic_while_serving_becomes_a_failed_reply() {
        let r = guarded(|| panic!("boom at {}", 42));
        assert_eq!(ReplyCode::from_code(r.code), Some(ReplyCode::Failed));
        assert_eq!(r.message.get(), Ok("internal error: boom at 42"));
        let r = guarded(|| std::panic::panic_any(7_u8));
        assert_eq!(r.message.get(), Ok("internal error: a panic"));
        let ok = guarded(|| Reply::new(ReplyCode::Ok, "fine", Telemetry::empty()));
        assert_eq!(ok.message.get(), Ok("fine"));
    }
}
