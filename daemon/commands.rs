//! The command thread: serves the clients' requests, and is the worker that reads, parses
//! and builds models (never the RT thread). Requests reach the RT thread as `RtCommand`s at
//! a tick boundary; the reply carries the RT thread's status.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use reblend::config::daemon::Config;
use reblend::ipc::{self, Iox, Reply, ReplyCode, Request, Telemetry};
use reblend::model::Model;
use reblend::rt::{Garbage, PreparedPolicy, RtCommand, RtReply};
use reblend::sys::EventFd;

use crate::service::Shared;
use crate::stats::StatsRequest;

/// The command thread's longest sleep without a client's command-ready event.
const COMMAND_FALLBACK_POLL: Duration = Duration::from_millis(5);
/// Request ids whose replies the command loop remembers (per daemon, all clients).
const REPLY_CACHE: usize = 256;

/// The command thread's side of the RT thread's command and reply rings.
pub struct RtClient {
    pub tx: rtrb::Producer<RtCommand>,
    pub rx: rtrb::Consumer<RtReply>,
    /// Signalled by the RT thread after it pushed replies.
    pub ready: Arc<EventFd>,
}

impl RtClient {
    /// Hands a command to the RT thread and sleeps until its reply (1 s at most).
    pub fn call(&mut self, cmd: RtCommand) -> Option<RtReply> {
        while self.rx.pop().is_ok() {} // drop stale replies of timed-out calls
        self.ready.clear();
        if self.tx.push(cmd).is_err() {
            return None;
        }
        let deadline = Instant::now() + Duration::from_secs(1);
        loop {
            if let Ok(r) = self.rx.pop() {
                return Some(r);
            }
            let left = deadline.checked_duration_since(Instant::now())?;
            // The RT thread pushes, then signals: a reply pushed after the pop above
            // leaves the eventfd readable, so this wait cannot miss it.
            self.ready.wait(left.as_nanos() as u64);
        }
    }
}

/// Serves requests until shutdown; frees what the RT thread hands back.
pub fn command_loop(
    server: &iceoryx2::port::server::Server<Iox, Request, (), Reply, ()>,
    cmd_wake: &ipc::WakeListener,
    cfg: &Config,
    rtc: &mut RtClient,
    shared: &Shared,
    write_tx: &std::sync::mpsc::Sender<StatsRequest>,
    garbage_rx: &mut rtrb::Consumer<Garbage>,
) {
    // The command loop (this thread is also the worker that parses and builds models).
    // Replies to the last REPLY_CACHE request ids: a client that resends a request it got
    // no answer to gets the first answer again, and nothing runs twice.
    let mut replied: std::collections::VecDeque<(u64, Reply)> = std::collections::VecDeque::with_capacity(REPLY_CACHE);
    let mut batch = Vec::with_capacity(ipc::qos::COMMAND_MAX_CLIENTS * ipc::qos::COMMAND_MAX_ACTIVE_PER_CLIENT);
    let mut turn = 0usize;
    while !shared.shutdown.load(Ordering::SeqCst) {
        while let Ok(g) = garbage_rx.pop() {
            drop(g); // freed here, never on the RT thread
        }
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
            let cached = replied.iter().find(|(id, _)| req.id != 0 && *id == req.id).map(|(_, r)| *r);
            let reply = match cached {
                Some(first) => first, // a resend: the first answer again, nothing runs twice
                None => {
                    let reply = serve(&req, cfg, rtc, shared, write_tx);
                    if req.id != 0 {
                        if replied.len() == REPLY_CACHE {
                            replied.pop_front();
                        }
                        replied.push_back((req.id, reply));
                    }
                    reply
                }
            };
            match active.loan_uninit() {
                Ok(r) => {
                    if let Err(e) = r.write_payload(reply).send() {
                        eprintln!("reblendd: could not send a reply: {e:?}");
                    }
                }
                Err(e) => eprintln!("reblendd: could not loan a reply: {e:?}"),
            }
        }
        if !served {
            // Until a client's command-ready event; clients that do not notify are served
            // within COMMAND_FALLBACK_POLL.
            cmd_wake.wait(COMMAND_FALLBACK_POLL);
        }
    }
}

/// Reads, validates and builds the model at `path` for this daemon's robot.
pub fn prepare(path: &Path, cfg: &Config) -> Result<PreparedPolicy, String> {
    let model = Model::load(path).map_err(|e| e.to_string())?;
    if model.db.dofs() != cfg.home.len() {
        return Err(format!("the model has {} DoF; the robot has {}", model.db.dofs(), cfg.home.len()));
    }
    PreparedPolicy::from_model(&model, cfg.filter)
}

/// [`handle`], with a panic while serving one request (a bug) caught: it must not take
/// the daemon down. The RT thread keeps holding, the client gets a Failed reply, the log
/// says what.
fn serve(
    req: &Request,
    cfg: &Config,
    rtc: &mut RtClient,
    shared: &Shared,
    write_tx: &std::sync::mpsc::Sender<StatsRequest>,
) -> Reply {
    guarded(|| handle(req, cfg, rtc, shared, write_tx))
}

/// Runs `f`, turning a panic into a Failed reply ("internal error: …") and a BUG line in
/// the log instead of unwinding out of the command thread.
fn guarded(f: impl FnOnce() -> Reply) -> Reply {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let what = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic".into());
        eprintln!("reblendd: BUG: serving a request panicked ({what}); the daemon keeps running");
        Reply::new(ReplyCode::Failed, &format!("internal error: {what}"), Telemetry::empty())
    })
}

fn handle(
    req: &Request,
    cfg: &Config,
    rtc: &mut RtClient,
    shared: &Shared,
    write_tx: &std::sync::mpsc::Sender<StatsRequest>,
) -> Reply {
    let status = |rtc: &mut RtClient| rtc.call(RtCommand::Status).map_or_else(Telemetry::empty, |r| r.status);
    let bad = |rtc: &mut RtClient, msg: &str| Reply::new(ReplyCode::BadRequest, msg, status(rtc));
    let cmd = match req.decode() {
        Ok(c) => c,
        Err(e) => return bad(rtc, &e),
    };
    let rt_cmd = match cmd {
        ipc::Command::Status => RtCommand::Status,
        ipc::Command::Start => RtCommand::Start,
        ipc::Command::Stop => RtCommand::Stop,
        ipc::Command::Reset => RtCommand::Reset,
        ipc::Command::SetAlphaS(a) => RtCommand::SetAlphaS(a),
        ipc::Command::SetMetric(m) => RtCommand::SetMetric(Box::new(m)),
        ipc::Command::LoadModel(path) => match prepare(&path, cfg) {
            Ok(p) => RtCommand::Swap(Box::new(p)),
            Err(e) => return Reply::new(ReplyCode::Failed, &format!("{}: {e}", path.display()), status(rtc)),
        },
        ipc::Command::WriteStats { reset } => {
            let (tx, rx) = std::sync::mpsc::channel();
            let msg = if write_tx.send(StatsRequest { reset, reply: tx }).is_ok() {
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
        ipc::Command::Shutdown => {
            shared.shutdown.store(true, Ordering::SeqCst);
            return Reply::new(ReplyCode::Ok, "shutting down", status(rtc));
        }
    };
    match rtc.call(rt_cmd) {
        Some(RtReply { result: Ok(m), status }) => Reply::new(ReplyCode::Ok, m, status),
        Some(RtReply { result: Err(m), status }) => Reply::new(ReplyCode::Refused, m, status),
        None => Reply::new(ReplyCode::Failed, "the RT thread did not answer within 1 s", Telemetry::empty()),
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
