//! The command thread: serves the clients' requests, and is the worker that reads, parses
//! and builds models (never the RT thread). Requests reach the RT thread as `RtCommand`s at
//! a tick boundary; the reply carries the RT thread's status.

mod cache;
mod models;
mod rt_client;

use std::borrow::Cow;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::identifiers::UniqueClientId;
use reblend_config::daemon::Config;
use reblend_ipc::{self as ipc, Iox, Reply, ReplyCode, Request, Telemetry};
use reblend_rt::{Garbage, Refusal, RtCommand, RtReply};

use crate::record::RecordError;
use crate::service::Shared;
use crate::stats::StatsRequest;
use cache::{Cached, ReplyCache, same_request};
use models::{Abandoned, Loader, PendingLoad, finish_load, no_worker_reason};
pub use models::{Prepared, prepare, rules_of};
pub use rt_client::RtClient;

/// The command thread's longest sleep without a client's command-ready event.
const COMMAND_FALLBACK_POLL: Duration = Duration::from_millis(5);

type Active = ActiveRequest<Iox, Request, (), Reply, ()>;
type Server = iceoryx2::port::server::Server<Iox, Request, (), Reply, ()>;

/// Where requests come in: the command service's server, the clients' command-ready
/// event, and the stop socket ([`ipc::StopSocket`], bound at start).
pub struct Inbound<'a> {
    /// The command service's server.
    pub server: &'a Server,
    /// The clients' command-ready event.
    pub wake: &'a ipc::WakeListener,
    /// The stop socket.
    pub stop_socket: &'a ipc::StopSocket,
}

/// The stop service's server ([`ipc::stop_service`]) and the node that holds it.
struct StopServer {
    _node: ipc::IoxNode,
    server: Server,
}

impl StopServer {
    /// The stop server of `instance`; `None` (logged) if it cannot be made: stops then
    /// come only over the command service, as before it existed.
    fn open(instance: &str) -> Option<Self> {
        let names = ipc::ServiceNames::new(instance);
        let made = ipc::node(&format!("reblendd-{instance}-stop")).and_then(|node| {
            let service = ipc::stop_service(&node, &names, ipc::Open::OrCreate)?;
            let server = service.server_builder().create().map_err(|e| format!("stop server: {e:?}"))?;
            Ok(Self { _node: node, server })
        });
        made.map_err(|e| eprintln!("reblendd: no stop service ({e}); stops come over the command service only")).ok()
    }
}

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

/// The threads the command loop hands work to besides the RT thread.
pub struct Workers {
    /// The statistics thread (write-stats).
    pub stats: mpsc::Sender<StatsRequest>,
    /// The recorder thread.
    pub record: crate::record::Handle,
}

/// Serves requests until shutdown; frees what the RT thread hands back.
pub fn command_loop(
    inbound: &Inbound,
    cfg: &Config,
    rtc: &mut RtClient,
    shared: &Shared,
    workers: &Workers,
    garbage_rx: &mut rtrb::Consumer<Garbage>,
) {
    let stops = Stops { server: StopServer::open(&cfg.instance), socket: inbound.stop_socket };
    let mut s = Serving { cfg, cache: ReplyCache::default(), loads: Loads::new(cfg), junk: 0 };
    let mut batch = Vec::with_capacity(ipc::qos::COMMAND_MAX_CLIENTS * ipc::qos::COMMAND_MAX_ACTIVE_PER_CLIENT);
    let mut turn = 0usize;
    while !shared.shutdown.load(Ordering::SeqCst) {
        while let Ok(g) = garbage_rx.pop() {
            drop(g); // freed here, never on the RT thread
        }
        let l = &mut s.loads;
        finish_load(&mut l.pending, &mut l.loader, &mut l.abandoned, cfg, rtc, &mut s.cache, &workers.record);
        s.serve_stops(&stops, rtc);
        receive_batch(inbound.server, &mut batch);
        if batch.is_empty() {
            // Until a client's command-ready event or a datagram on the stop socket;
            // clients that do not notify are served within COMMAND_FALLBACK_POLL (a
            // load's end too).
            inbound.wake.wait_or_readable(inbound.stop_socket.fd(), COMMAND_FALLBACK_POLL);
            continue;
        }
        // The order rotates: the client answered last tends to miss the next batch.
        let first = turn % batch.len();
        batch.rotate_left(first);
        turn = turn.wrapping_add(1);
        for active in batch.drain(..) {
            // A stop waits for no more than one request of the batch.
            s.serve_stops(&stops, rtc);
            s.serve(active, rtc, shared, workers);
        }
    }
    if let Some(p) = s.loads.pending.take() {
        let msg = format!("{}: the daemon is shutting down; the load was abandoned", p.path.display());
        send_reply(p.active, Reply::new(ReplyCode::Failed, &msg, status(rtc)));
    }
    if s.junk > 0 {
        eprintln!("reblendd: {} datagram(s) on the stop socket were not `stop` (ignored)", s.junk);
    }
    answer_after_shutdown(inbound.server, inbound.wake, &s.cache);
}

/// Takes every pending request first, to serve them in turn. iceoryx2 0.10's
/// `Server::receive` returns the first connection with data in a fixed order, so serving as
/// we receive let the first clients' next requests (sent the instant their replies arrived)
/// come ahead of the others' for as long as they kept sending: under a storm two of four
/// clients got nothing for seconds. A batch holds at most one request per client (each
/// waits for its reply; resends aside).
fn receive_batch(server: &Server, batch: &mut Vec<Active>) {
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
}

/// The model worker and the load it is doing.
struct Loads {
    loader: Option<Loader>,
    /// Workers given up on whose load may still run.
    abandoned: Abandoned,
    pending: Option<PendingLoad>,
    /// Loads handed to a worker so far (each load's job number).
    jobs: u64,
}

impl Loads {
    fn new(cfg: &Config) -> Self {
        Self { loader: Loader::spawn(cfg).ok(), abandoned: Abandoned::default(), pending: None, jobs: 0 }
    }
}

/// The two ways a stop comes in besides the command service.
struct Stops<'a> {
    /// The stop service (`None`: it could not be made).
    server: Option<StopServer>,
    /// The stop socket.
    socket: &'a ipc::StopSocket,
}

/// What the command loop keeps between requests.
struct Serving<'a> {
    cfg: &'a Config,
    cache: ReplyCache,
    loads: Loads,
    /// Datagrams on the stop socket that were not `stop`, so far.
    junk: u64,
}

impl Serving<'_> {
    /// Serves the stops waiting: up to [`ipc::STOP_DATAGRAMS_PER_PASS`] datagrams of the
    /// stop socket, then every pending request of the stop service.
    fn serve_stops(&mut self, stops: &Stops, rtc: &mut RtClient) {
        let drained = stops.socket.drain(ipc::STOP_DATAGRAMS_PER_PASS, || {
            let r = stop_now(rtc);
            (ReplyCode::from_code(r.code).unwrap_or(ReplyCode::Failed), reblend_client::message(&r))
        });
        if drained.ignored > 0 {
            let before = self.junk;
            self.junk += drained.ignored as u64;
            // Said at 1, 2, 4, 8, … of them: a flood does not flood the log.
            if (before + 1).next_power_of_two() <= self.junk {
                eprintln!(
                    "reblendd: {} datagram(s) on the stop socket {} were not `stop` (ignored)",
                    self.junk,
                    stops.socket.path().display()
                );
            }
        }
        if let Some(server) = &stops.server {
            self.serve_stop_service(server, rtc);
        }
    }

    /// Serves every pending request of the stop service: a stop (or its resend, from the
    /// cache), anything else refused with where to send it.
    fn serve_stop_service(&mut self, stops: &StopServer, rtc: &mut RtClient) {
        loop {
            let active = match stops.server.receive() {
                Ok(Some(a)) => a,
                Ok(None) => return,
                Err(e) => return eprintln!("reblendd: stop receive failed: {e:?}"),
            };
            let req = *active.payload();
            let client = active.origin();
            let reply = match self.cache.lookup(client, &req) {
                Some(Cached::Resend(first)) => *first,
                Some(Cached::Conflict) => ServeError::BadRequest(format!(
                    "request id {} was already used by this client for a different request: send it with a new id",
                    req.id
                ))
                .reply(status(rtc)),
                None => {
                    let reply = match req.decode() {
                        Ok(ipc::Command::Stop) => stop_now(rtc),
                        Ok(_) => ServeError::BadRequest(
                            "the stop service takes only stop: send other commands to the command service".into(),
                        )
                        .reply(status(rtc)),
                        Err(e) => ServeError::BadRequest(e).reply(status(rtc)),
                    };
                    self.cache.insert(client, req, reply);
                    reply
                }
            };
            send_reply(active, reply);
        }
    }

    /// Serves one request: a resend from the cache, a reused id refused, a load handed to
    /// the model worker, anything else at once.
    fn serve(&mut self, active: Active, rtc: &mut RtClient, shared: &Shared, workers: &Workers) {
        let req = *active.payload();
        let client = active.origin();
        match self.cache.lookup(client, &req) {
            Some(Cached::Resend(first)) => return send_reply(active, *first), // nothing runs twice
            Some(Cached::Conflict) => {
                let e = ServeError::BadRequest(format!(
                    "request id {} was already used by this client for a different request: send it with a new id",
                    req.id
                ));
                return send_reply(active, e.reply(status(rtc)));
            }
            None => {}
        }
        // The load in progress is in no cache yet: a resend of it, or its id reused.
        if let Some(p) = &mut self.loads.pending
            && req.id != 0
            && p.client == client
            && p.request.id == req.id
        {
            if same_request(&p.request, &req) {
                p.active = active; // a resend: the newest copy gets the answer
            } else {
                let e = ServeError::BadRequest(format!(
                    "request id {} is the id of the model load in progress: send this request with a new id",
                    req.id
                ));
                send_reply(active, e.reply(status(rtc)));
            }
            return;
        }
        // Decoded once: loads go to the model worker, everything else is served here.
        match req.decode() {
            Ok(ipc::Command::LoadModel(path)) => self.start_load(active, client, req, path, rtc),
            decoded => {
                let asked = matches!(decoded, Ok(ipc::Command::Status)).then(|| account_query(&req)).flatten();
                let reply = match asked {
                    Some(publisher) => {
                        let line = crate::env::account(publisher).to_line();
                        Reply::new(ReplyCode::Ok, &line, status(rtc))
                    }
                    None => guarded(|| handle(decoded, rtc, shared, workers)),
                };
                self.cache.insert(client, req, reply);
                send_reply(active, reply);
            }
        }
    }

    /// Hands a load to the model worker; its reply waits until the worker is done.
    fn start_load(
        &mut self,
        active: Active,
        client: UniqueClientId,
        request: Request,
        path: PathBuf,
        rtc: &mut RtClient,
    ) {
        let l = &mut self.loads;
        if let Some(p) = &l.pending {
            let e = ServeError::Busy(format!("a model load ({}) is in progress", p.path.display()));
            return send_reply(active, e.reply(status(rtc)));
        }
        let started = l.loader.as_ref().is_some_and(|w| w.jobs.send((l.jobs + 1, path.clone())).is_ok());
        if !started {
            let e = ServeError::Failed(no_worker_reason(&mut l.abandoned));
            return send_reply(active, e.reply(status(rtc)));
        }
        l.jobs += 1;
        let deadline = Instant::now() + self.cfg.models.load_timeout;
        l.pending = Some(PendingLoad { job: l.jobs, active, client, request, path, deadline });
    }
}

/// The publisher a status request asks the env account of: its text is
/// [`reblend_client::ENV_ACCOUNT_QUERY`] and the publisher's iceoryx2 id in 32 hex digits,
/// what [`reblend_client::Daemon::env_account`] sends. Any other text: a plain status.
fn account_query(req: &Request) -> Option<u128> {
    let hex = req.text.get().ok()?.strip_prefix(reblend_client::ENV_ACCOUNT_QUERY)?;
    (hex.len() == 32).then(|| u128::from_str_radix(hex, 16).ok()).flatten()
}

/// A reply iceoryx2 dropped (a client whose response connection was not up yet — the
/// shutdown request's own, typically) is asked for again after the client's resend
/// interval: answer resends from the cache a little longer, and anything new with the
/// reason, so no client is left without an answer by a daemon that just left.
fn answer_after_shutdown(server: &Server, cmd_wake: &ipc::WakeListener, cache: &ReplyCache) {
    let grace = Instant::now() + SHUTDOWN_GRACE;
    while Instant::now() < grace {
        while let Ok(Some(active)) = server.receive() {
            let req = *active.payload();
            let reply = match cache.lookup(active.origin(), &req) {
                Some(Cached::Resend(first)) => *first,
                _ => ServeError::Refused("reblendd is shutting down".into()).reply(Telemetry::empty()),
            };
            send_reply(active, reply);
        }
        cmd_wake.wait(Duration::from_millis(20));
    }
}

/// Why a request was not done. The kind decides the reply's code; the text is its message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ServeError {
    /// The request did not decode, or its id belongs to another request.
    BadRequest(String),
    /// A model load is in progress.
    Busy(String),
    /// The state does not allow it (the controller's, the recorder's, the daemon's).
    Refused(Cow<'static, str>),
    /// It was tried and failed: a worker, a file, a thread that did not answer.
    Failed(String),
}

impl ServeError {
    /// The reply code a client gets.
    pub fn code(&self) -> ReplyCode {
        match self {
            ServeError::BadRequest(_) => ReplyCode::BadRequest,
            ServeError::Busy(_) => ReplyCode::Busy,
            ServeError::Refused(_) => ReplyCode::Refused,
            ServeError::Failed(_) => ReplyCode::Failed,
        }
    }

    /// The reply: this error's code and message, with `status`.
    pub fn reply(&self, status: Telemetry) -> Reply {
        let msg = match self {
            ServeError::BadRequest(m) | ServeError::Busy(m) | ServeError::Failed(m) => m.as_str(),
            ServeError::Refused(m) => m,
        };
        Reply::new(self.code(), msg, status)
    }
}

impl From<Refusal> for ServeError {
    fn from(r: Refusal) -> Self {
        ServeError::Refused(r.reason().into())
    }
}

impl From<RecordError> for ServeError {
    fn from(e: RecordError) -> Self {
        match e.code() {
            ReplyCode::Refused => ServeError::Refused(e.to_string().into()),
            _ => ServeError::Failed(e.to_string()),
        }
    }
}

/// How long the command thread still answers after shutdown: two of the clients' resend
/// intervals ([`reblend_client::RESEND_AFTER`]) and a margin.
const SHUTDOWN_GRACE: Duration = Duration::from_millis(1200);

/// The RT thread's telemetry now (empty if it does not answer).
fn status(rtc: &mut RtClient) -> Telemetry {
    rtc.call(RtCommand::Status).map_or_else(Telemetry::empty, |r| r.status)
}

/// What a panic carried, for the log and the reply.
pub(super) fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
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
        ServeError::Failed(format!("internal error: {what}")).reply(Telemetry::empty())
    })
}

/// Serves one decoded request (`Err`: why it did not decode) other than a model load,
/// which the command loop hands to the model worker.
fn handle(decoded: Result<ipc::Command, String>, rtc: &mut RtClient, shared: &Shared, workers: &Workers) -> Reply {
    let rt_cmd = match decoded {
        Err(e) => return ServeError::BadRequest(e).reply(status(rtc)),
        Ok(ipc::Command::Status) => RtCommand::Status,
        Ok(ipc::Command::Start) => RtCommand::Start,
        Ok(ipc::Command::Stop) => RtCommand::Stop,
        Ok(ipc::Command::Reset) => RtCommand::Reset,
        Ok(ipc::Command::Home) => RtCommand::Home,
        Ok(ipc::Command::SetAlphaS(a)) => RtCommand::SetAlphaS(a),
        Ok(ipc::Command::SetMetric(m)) => RtCommand::SetMetric(Box::new(m)),
        Ok(other) => {
            let done = serve_off_rt(other, shared, workers);
            let status = status(rtc);
            return match done {
                Ok(m) => Reply::new(ReplyCode::Ok, &m, status),
                Err(e) => e.reply(status),
            };
        }
    };
    rt_reply(rtc.call(rt_cmd))
}

/// Stops the movement (the RT thread brakes to a hold): the one Stop of the stop service
/// and the stop socket.
fn stop_now(rtc: &mut RtClient) -> Reply {
    rt_reply(rtc.call(RtCommand::Stop))
}

/// The reply to a command the RT thread answered (`None`: it did not).
fn rt_reply(answer: Option<RtReply>) -> Reply {
    match answer {
        Some(RtReply { result: Ok(m), status, .. }) => Reply::new(ReplyCode::Ok, m, status),
        Some(RtReply { result: Err(r), status, .. }) => ServeError::from(r).reply(status),
        None => ServeError::Failed("the RT thread did not answer within 1 s".into()).reply(Telemetry::empty()),
    }
}

/// The commands the RT thread has no part in: statistics, recording, shutdown.
fn serve_off_rt(cmd: ipc::Command, shared: &Shared, workers: &Workers) -> Result<String, ServeError> {
    match cmd {
        ipc::Command::WriteStats { reset } => {
            let (tx, rx) = mpsc::channel();
            if workers.stats.send(StatsRequest { reset, reply: tx }).is_err() {
                return Err(ServeError::Failed("the statistics thread is gone".into()));
            }
            rx.recv_timeout(Duration::from_secs(5))
                .unwrap_or_else(|_| Err("the statistics thread did not answer".into()))
                .map_err(ServeError::Failed)
        }
        ipc::Command::RecordStart(path) => Ok(workers.record.start(&path)?),
        ipc::Command::RecordStop => Ok(workers.record.stop()?),
        ipc::Command::Shutdown => {
            shared.shutdown.store(true, Ordering::SeqCst);
            Ok("shutting down".into())
        }
        _ => Err(ServeError::Failed(
            "internal error: a command of the RT thread or the model worker reached the off-RT handler".into(),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
