//! The typed client of reblendd: what every Rust client uses (the `reblend` CLI, the demo,
//! the latency harness, the tests), and what the Python client mirrors.
//!
//! **The protocol.** Each request carries an id unique across clients
//! ([`next_request_id`]). Without a reply within [`RESEND_AFTER`] the *same* request (same
//! id) goes again: iceoryx2 0.10 drops a request without a reply while the client's
//! response connection is not up yet, and a daemon that restarts loses what it held; the
//! daemon answers a repeated id from its reply cache, so nothing runs twice. After
//! [`ANSWER_TIMEOUT`] without a reply the call fails with [`ClientError::NotAnswering`];
//! with no command service at all it fails at once with [`ClientError::NotRunning`].
//! After each request and each env update the client notifies the daemon's wake-up event,
//! so its threads sleep instead of polling.
//!
//! **Stop.** [`stop`] sends the datagram `stop` to the daemon's stop socket
//! ([`ipc::stop_socket`]), which has no connections anyone could hold; a daemon without
//! one (an older build) is sent the stop on its stop service, which only stops use and the
//! daemon serves first, and one older still on its command service.
//!
//! **A client's own updates.** The telemetry counts every client's env updates together;
//! what the daemon did with *this* client's is its [`EnvAccount`] ([`Daemon::env_account`]):
//! a status request whose text is [`ENV_ACCOUNT_QUERY`] and the publisher's id.
//!
//! ```no_run
//! use reblend_client::Daemon;
//! # fn main() -> Result<(), reblend_client::ClientError> {
//! let d = Daemon::connect("default")?;
//! d.load("/var/lib/reblend/model.json")?;
//! let mut env = d.env_publisher()?;
//! env.send(&[0.8, 0.6])?;
//! d.start()?;
//! println!("{}", reblend_client::describe(&d.status()?));
//! # Ok(())
//! # }
//! ```
#![deny(missing_docs)]

mod show;

pub use show::*;

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use reblend_ipc::{
    self as ipc, Command, ControllerState, EnvUpdate, FaultCause, Iox, Open, RejectReason, Reply, ReplyCode, Request,
    ServiceNames, Telemetry, Waker,
};
use reblend_maths::metric::Metric;
use reblend_sys::monotonic_ns;

/// How long a call waits for the daemon's reply before it says the daemon is not answering.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(3);
/// How long a model load waits for its reply: longer than the daemon's longest
/// `models.load_timeout` (20 s), so the client hears how the load ended.
pub const LOAD_TIMEOUT: Duration = Duration::from_secs(25);
/// How long a request waits for its reply before it is sent again (same id).
pub const RESEND_AFTER: Duration = Duration::from_millis(500);

/// The longest step an [`AwakeClock`] counts between two of its ticks: a longer gap is
/// this process not running (a host that stopped the machine, a stopped process), not
/// the daemon's silence.
pub const AWAKE_STEP_MAX: Duration = Duration::from_millis(50);

/// Time spent waiting while awake: the wall time between ticks, each gap counted at most
/// [`AWAKE_STEP_MAX`]. A client polling every millisecond counts the wall time; one that
/// was not running for seconds (the whole VM paused by its host) counts 50 ms of it, and
/// looks for the reply before it gives up.
#[derive(Debug, Clone, Copy)]
pub struct AwakeClock {
    last: Instant,
    waited: Duration,
}

impl AwakeClock {
    /// A clock at zero.
    pub fn start() -> Self {
        Self { last: Instant::now(), waited: Duration::ZERO }
    }

    /// Counts the time since the last tick (at most [`AWAKE_STEP_MAX`]); the total.
    pub fn tick(&mut self) -> Duration {
        let now = Instant::now();
        self.waited += now.saturating_duration_since(self.last).min(AWAKE_STEP_MAX);
        self.last = now;
        self.waited
    }

    /// The total counted so far.
    pub fn waited(&self) -> Duration {
        self.waited
    }
}

/// What went wrong talking to reblendd. Each message says what to do.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// No command service: nobody runs this instance.
    #[error("no reblendd instance '{instance}' is running (start one with `reblendd --instance {instance}`)")]
    NotRunning {
        /// The instance asked for.
        instance: String,
    },
    /// The service exists but no reply came in time: the daemon hangs or is overloaded
    /// (its process still holds the instance), or it is gone (exited, killed) and left
    /// the service behind.
    #[error(
        "reblendd instance '{instance}' is not answering: no reply within {} s, {}",
        timeout.as_secs_f64(),
        match presence {
            ipc::Presence::Alive => "though its process still runs (is it overloaded or hung? see its log)",
            ipc::Presence::Gone =>
                "and no reblendd process holds the instance any more (it exited or was killed: see its log)",
            ipc::Presence::Unknown => "and whether its process runs cannot be told (is it overloaded or hung? see its log)",
        }
    )]
    NotAnswering {
        /// The instance asked for.
        instance: String,
        /// How long the call waited.
        timeout: Duration,
        /// Whether a live process holds the daemon's command node ([`ipc::daemon_presence`]).
        presence: ipc::Presence,
    },
    /// The daemon is busy with an earlier request of the same kind (a model load).
    #[error("reblendd is busy: {message} (try again when it has finished)")]
    Busy {
        /// The daemon's message.
        message: String,
    },
    /// The daemon answered, but not Ok.
    #[error("reblendd refused ({code:?}): {message}")]
    Refused {
        /// The reply code (never `Ok`).
        code: ReplyCode,
        /// The daemon's reason.
        message: String,
        /// The telemetry that came with the refusal.
        status: Box<Telemetry>,
    },
    /// The daemon answered with a code this client does not know.
    #[error("reblendd answered with unknown code {code}: {message}")]
    UnknownReply {
        /// The code.
        code: u32,
        /// The daemon's message.
        message: String,
    },
    /// An argument this client cannot send (too long a path, too large a metric, …).
    #[error("{0}")]
    BadArgument(String),
    /// iceoryx2 failed (creating a port, sending).
    #[error("{0}")]
    Ipc(String),
    /// The daemon entered Fault while a client waited for something to finish.
    #[error("reblendd faulted while {during}: {cause}")]
    Faulted {
        /// What the client was waiting for.
        during: String,
        /// The fault's cause, as the daemon reports it.
        cause: String,
    },
    /// The client was asked to stop (Ctrl-C) while it waited; it told the daemon to stop.
    #[error("interrupted while {during}: {stopped}")]
    Interrupted {
        /// What the client was waiting for.
        during: String,
        /// The daemon's answer to the stop request.
        stopped: String,
    },
}

/// A request id unique across clients: this process's id and start time, and a counter.
/// Never 0 (which means "no id").
pub fn next_request_id() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    static BASE: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    let base = *BASE.get_or_init(|| {
        let pid = u64::from(std::process::id());
        (pid << 40) ^ (monotonic_ns() << 8).rotate_left(17)
    });
    (base ^ N.fetch_add(1, Ordering::Relaxed).wrapping_mul(0x9E37_79B9_7F4A_7C15)) | 1
}

/// A unique iceoryx2 node name for a client of this process.
pub fn node_name(role: &str) -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    format!("reblend-{role}-{}-{}", std::process::id(), N.fetch_add(1, Ordering::Relaxed))
}

/// Sends `req` on `client` and waits for its reply: the protocol of the module's
/// documentation (resends with the same id, every copy listened to, the awake clock).
fn request_on(
    client: &iceoryx2::port::client::Client<Iox, Request, (), Reply, ()>,
    wake: &Waker,
    instance: &str,
    req: Request,
    timeout: Duration,
) -> Result<Reply, ClientError> {
    let mut clock = AwakeClock::start();
    // Every copy sent stays listened to (the daemon may answer the first while the
    // resend waits in its queue), up to the port's limit of outstanding requests.
    let mut copies = std::collections::VecDeque::new();
    while clock.waited() < timeout {
        if copies.len() == reblend_ipc::qos::COMMAND_MAX_ACTIVE_PER_CLIENT - 1 {
            copies.pop_front();
        }
        copies.push_back(client.send_copy(req).map_err(|e| ClientError::Ipc(format!("sending the request: {e:?}")))?);
        wake.wake();
        let resend = clock.waited() + RESEND_AFTER;
        loop {
            for pending in &copies {
                match pending.receive() {
                    // A reply to another request (a late one to an earlier request,
                    // given up on) is not this request's answer: iceoryx2 can hand it
                    // to a later request on the same channel.
                    Ok(Some(r)) if r.payload().id != req.id => {}
                    Ok(Some(r)) => return Ok(*r.payload()),
                    Ok(None) => {}
                    Err(e) => return Err(ClientError::Ipc(format!("receiving the reply: {e:?}"))),
                }
            }
            // Checked after the receive: the first look after a stall is at the replies.
            let waited = clock.tick();
            if waited >= resend.min(timeout) {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let presence = ipc::daemon_presence(instance);
    Err(ClientError::NotAnswering { instance: instance.into(), timeout, presence })
}

/// Stops `instance`'s movement (brakes to a hold); returns the daemon's message. First
/// over its stop socket ([`ipc::stop_socket`]): a datagram needs no connection, so
/// nothing other clients hold can keep it out (the command service has
/// [`ipc::qos::COMMAND_MAX_CLIENTS`] connections and the stop service
/// [`ipc::qos::STOP_MAX_CLIENTS`], and one process can hold them all). Without an answer
/// from the socket within [`ANSWER_TIMEOUT`] (an older daemon has none), over the stop
/// service, on a connection made for this one request; a daemon without a stop service
/// either is sent the stop on its command service.
pub fn stop(instance: &str) -> Result<String, ClientError> {
    ipc::check_instance(instance).map_err(|e| ClientError::BadArgument(format!("--instance: {e}")))?;
    if let Some(reply) = stop_by_datagram(instance) {
        return check(reply).map(|r| message(&r));
    }
    let names = ServiceNames::new(instance);
    let node = ipc::node(&node_name("stop")).map_err(ClientError::Ipc)?;
    let Ok(service) = ipc::stop_service(&node, &names, Open::Existing) else {
        return Daemon::connect(instance)?.stop();
    };
    let client = service
        .client_builder()
        .backpressure_strategy(iceoryx2::prelude::BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| ClientError::Ipc(format!("stop client: {e:?}")))?;
    let wake = Waker::open(&node, &names.command_ready);
    let req = Command::Stop.encode(next_request_id()).map_err(ClientError::BadArgument)?;
    check(request_on(&client, &wake, instance, req, ANSWER_TIMEOUT)?).map(|r| message(&r))
}

/// [`stop`] over the stop socket: the daemon's answer as a reply (without telemetry), or
/// `None` when there is no socket to send to or no answer came within [`ANSWER_TIMEOUT`].
/// The answer comes to an abstract address of this process's, and the socket is connected
/// to the daemon's path, so the kernel takes datagrams from that socket only.
fn stop_by_datagram(instance: &str) -> Option<Reply> {
    use std::io::ErrorKind;
    let path = ipc::stop_socket_path(instance).ok()?;
    let socket = reply_socket()?;
    socket.connect(&path).ok()?; // no such socket, or nobody bound to it: an older daemon, or none
    socket.set_write_timeout(Some(ANSWER_TIMEOUT)).ok()?;
    socket.send(ipc::STOP_DATAGRAM).ok()?;
    socket.set_read_timeout(Some(Duration::from_millis(10))).ok()?;
    let mut clock = AwakeClock::start();
    let mut buf = [0u8; 2 * ipc::TEXT];
    while clock.tick() < ANSWER_TIMEOUT {
        match socket.recv(&mut buf) {
            Ok(n) => {
                let (code, msg) = ipc::stop_socket::decode_answer(&buf[..n])?;
                return Some(Reply::new(code, &msg, Telemetry::empty()));
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted) => {}
            Err(_) => return None,
        }
    }
    None
}

/// A datagram socket bound to a fresh abstract address (`reblend-stop-<pid>-<n>-<ns>`).
fn reply_socket() -> Option<std::os::unix::net::UnixDatagram> {
    use std::os::linux::net::SocketAddrExt as _;
    use std::os::unix::net::{SocketAddr, UnixDatagram};
    use std::sync::atomic::AtomicU64;
    static N: AtomicU64 = AtomicU64::new(0);
    for _ in 0..8 {
        let n = N.fetch_add(1, Ordering::Relaxed);
        let name = format!("reblend-stop-{}-{n}-{:x}", std::process::id(), monotonic_ns());
        let addr = SocketAddr::from_abstract_name(name.as_bytes()).ok()?;
        match UnixDatagram::bind_addr(&addr) {
            Ok(s) => return Some(s),
            Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => continue,
            Err(_) => return None,
        }
    }
    None
}

pub use reblend_ipc::ENV_ACCOUNT_QUERY;

pub use reblend_ipc::EnvAccount;

/// A connection to one daemon instance's command service.
pub struct Daemon {
    instance: String,
    names: ServiceNames,
    node: iceoryx2::node::Node<Iox>,
    client: iceoryx2::port::client::Client<Iox, Request, (), Reply, ()>,
    /// Wakes the daemon's command thread after each request.
    wake: Waker,
}

impl Daemon {
    /// Opens `instance`'s command service; [`ClientError::NotRunning`] if there is none.
    pub fn connect(instance: &str) -> Result<Self, ClientError> {
        ipc::check_instance(instance).map_err(|e| ClientError::BadArgument(format!("--instance: {e}")))?;
        let names = ServiceNames::new(instance);
        let node = ipc::node(&node_name("client")).map_err(ClientError::Ipc)?;
        let service = ipc::command_service(&node, &names, Open::Existing)
            .map_err(|_| ClientError::NotRunning { instance: instance.into() })?;
        // A daemon that stopped taking requests must not block a send: with its request
        // buffer full the request is dropped, the resend and the deadline still apply.
        let client = service
            .client_builder()
            .backpressure_strategy(iceoryx2::prelude::BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ClientError::Ipc(format!("command client: {e:?}")))?;
        let wake = Waker::open(&node, &names.command_ready);
        Ok(Self { instance: instance.into(), names, node, client, wake })
    }

    /// The instance this connection talks to.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// Sends `req` as it is (its id included: give a fresh one with [`next_request_id`],
    /// or repeat one on purpose) and waits for the reply, resending the same request after
    /// [`RESEND_AFTER`], for at most [`ANSWER_TIMEOUT`]. Any reply code is returned; this
    /// is the raw form (tests use it for requests the typed calls would not build).
    pub fn request_raw(&self, req: Request) -> Result<Reply, ClientError> {
        self.request_within(req, ANSWER_TIMEOUT)
    }

    /// [`Daemon::request_raw`] with another deadline than [`ANSWER_TIMEOUT`]. The time
    /// counted is time this client was awake to hear a reply ([`AwakeClock`]): a host that
    /// stops the whole machine for seconds does not make a daemon that answers the moment
    /// it runs again "not answering".
    pub fn request_within(&self, req: Request, timeout: Duration) -> Result<Reply, ClientError> {
        request_on(&self.client, &self.wake, &self.instance, req, timeout)
    }

    /// Sends `cmd` with a fresh id; any reply code is returned.
    pub fn request(&self, cmd: &Command) -> Result<Reply, ClientError> {
        self.request_raw(cmd.encode(next_request_id()).map_err(ClientError::BadArgument)?)
    }

    /// Sends `cmd`; a reply other than Ok is [`ClientError::Refused`] with the daemon's reason.
    pub fn call(&self, cmd: &Command) -> Result<Reply, ClientError> {
        check(self.request(cmd)?)
    }

    /// Current telemetry.
    pub fn status(&self) -> Result<Telemetry, ClientError> {
        Ok(self.call(&Command::Status)?.status)
    }

    /// Starts the movement; returns the daemon's message.
    pub fn start(&self) -> Result<String, ClientError> {
        self.call(&Command::Start).map(|r| message(&r))
    }

    /// Stops (brakes to a hold); returns the daemon's message.
    pub fn stop(&self) -> Result<String, ClientError> {
        self.call(&Command::Stop).map(|r| message(&r))
    }

    /// Leaves Fault or Done; returns the daemon's message.
    pub fn reset(&self) -> Result<String, ClientError> {
        self.call(&Command::Reset).map(|r| message(&r))
    }

    /// Moves the arm to the blend's start pose at the current q (a minimum-jerk move within
    /// the limits); the daemon is Ready when it arrives.
    pub fn home(&self) -> Result<String, ClientError> {
        self.call(&Command::Home).map(|r| message(&r))
    }

    /// Shuts the daemon down; returns its message.
    pub fn shutdown(&self) -> Result<String, ClientError> {
        self.call(&Command::Shutdown).map(|r| message(&r))
    }

    /// Makes the daemon load the model at `path` (a path the daemon can read); waits up to
    /// [`LOAD_TIMEOUT`] for the load to end.
    pub fn load(&self, path: impl AsRef<Path>) -> Result<String, ClientError> {
        let req = Command::LoadModel(path.as_ref().to_path_buf())
            .encode(next_request_id())
            .map_err(ClientError::BadArgument)?;
        check(self.request_within(req, LOAD_TIMEOUT)?).map(|r| message(&r))
    }

    /// Sets α_s \[1/s\].
    pub fn set_alpha_s(&self, alpha_s: f64) -> Result<String, ClientError> {
        self.call(&Command::SetAlphaS(alpha_s)).map(|r| message(&r))
    }

    /// Replaces the metric (swapped in at a tick boundary).
    pub fn set_metric(&self, metric: &Metric) -> Result<String, ClientError> {
        self.call(&Command::SetMetric(metric.clone())).map(|r| message(&r))
    }

    /// Makes the daemon write its `.hgrm` files (and, with `reset`, empty its histograms);
    /// returns its message naming the files.
    pub fn write_stats(&self, reset: bool) -> Result<String, ClientError> {
        self.call(&Command::WriteStats { reset }).map(|r| message(&r))
    }

    /// Starts recording the run to `path` (absolute, a new file the daemon can create).
    pub fn record_start(&self, path: impl AsRef<Path>) -> Result<String, ClientError> {
        self.call(&Command::RecordStart(path.as_ref().to_path_buf())).map(|r| message(&r))
    }

    /// Ends the recording; the daemon's reply counts the messages of every channel.
    pub fn record_stop(&self) -> Result<String, ClientError> {
        self.call(&Command::RecordStop).map(|r| message(&r))
    }

    /// What the daemon did with `publisher`'s updates so far: this client's own result,
    /// whatever other clients send ([`EnvAccount`]).
    pub fn env_account(&self, publisher: &EnvPublisher) -> Result<EnvAccount, ClientError> {
        let mut req = Command::Status.encode(next_request_id()).map_err(ClientError::BadArgument)?;
        req.text = ipc::Text::new(&format!("{ENV_ACCOUNT_QUERY}{:032x}", publisher.id()));
        let r = check(self.request_raw(req)?)?;
        EnvAccount::parse(&message(&r)).map_err(|e| {
            ClientError::Ipc(format!("this reblendd does not report a client's own env updates ({e}): update it"))
        })
    }

    /// A publisher of environment updates on this instance.
    pub fn env_publisher(&self) -> Result<EnvPublisher, ClientError> {
        let service = ipc::env_service(&self.node, &self.names, Open::Existing)
            .map_err(|_| ClientError::NotRunning { instance: self.instance.clone() })?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ClientError::Ipc(format!("env publisher: {e:?}")))?;
        Ok(EnvPublisher { publisher, waker: Waker::open(&self.node, &self.names.env_ready), seq: 0 })
    }

    /// The daemon's env-taken event, to wait until an update published is in the control
    /// loop's hands (see [`EnvPublisher::send_taken`]); [`ClientError::NotRunning`] if this
    /// daemon does not announce it.
    pub fn env_taken(&self) -> Result<ipc::TakenListener, ClientError> {
        ipc::TakenListener::open(&self.node, &self.names.env_taken)
            .map_err(|_| ClientError::NotRunning { instance: self.instance.clone() })
    }

    /// A subscriber to this instance's telemetry.
    pub fn telemetry(&self) -> Result<TelemetryStream, ClientError> {
        let service = ipc::telemetry_service(&self.node, &self.names, Open::Existing)
            .map_err(|_| ClientError::NotRunning { instance: self.instance.clone() })?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(ipc::qos::TELEMETRY_BUFFER)
            .create()
            .map_err(|e| ClientError::Ipc(format!("telemetry subscriber: {e:?}")))?;
        Ok(TelemetryStream { subscriber })
    }
}

/// The reply, or [`ClientError::Refused`] when it is not Ok.
pub fn check(r: Reply) -> Result<Reply, ClientError> {
    let msg = message(&r);
    match ReplyCode::from_code(r.code) {
        Some(ReplyCode::Ok) => Ok(r),
        Some(ReplyCode::Busy) => Err(ClientError::Busy { message: msg }),
        Some(code) => Err(ClientError::Refused { code, message: msg, status: Box::new(r.status) }),
        None => Err(ClientError::UnknownReply { code: r.code, message: msg }),
    }
}

/// The reply's message (unreadable bytes said so).
pub fn message(r: &Reply) -> String {
    r.message.get().unwrap_or("(unreadable message)").to_string()
}

/// Publishes environment updates, numbered and stamped, and wakes the daemon's env thread.
pub struct EnvPublisher {
    publisher: iceoryx2::port::publisher::Publisher<Iox, EnvUpdate, ()>,
    waker: Waker,
    seq: u64,
}

impl EnvPublisher {
    /// Publishes `q` (stamped now, on CLOCK_MONOTONIC) and wakes the daemon.
    pub fn send(&mut self, q: &[f64]) -> Result<(), ClientError> {
        if q.len() > ipc::MAX_Q {
            return Err(ClientError::BadArgument(format!("a state has at most {} components", ipc::MAX_Q)));
        }
        self.send_update(EnvUpdate::new(self.seq, monotonic_ns(), q))
    }

    /// Publishes `u` exactly as given (any bytes: tests send invalid ones) and wakes the daemon.
    pub fn send_update(&mut self, u: EnvUpdate) -> Result<(), ClientError> {
        self.publisher.send_copy(u).map_err(|e| ClientError::Ipc(format!("sending an env update: {e:?}")))?;
        self.waker.wake();
        self.seq += 1;
        Ok(())
    }

    /// Publishes `q` as [`send`](Self::send) does and waits until the daemon's env thread
    /// has taken it (`taken` from [`Daemon::env_taken`]), at most `timeout`: true if it
    /// did, so the control loop applies it at its next tick. With other clients
    /// publishing, another's update may end the wait.
    pub fn send_taken(
        &mut self,
        q: &[f64],
        taken: &ipc::TakenListener,
        timeout: Duration,
    ) -> Result<bool, ClientError> {
        taken.clear();
        self.send(q)?;
        Ok(taken.wait(timeout))
    }

    /// Updates published so far.
    pub fn sent(&self) -> u64 {
        self.seq
    }

    /// This publisher's iceoryx2 id (what its [`EnvAccount`] is kept by).
    pub fn id(&self) -> u128 {
        self.publisher.id().value()
    }
}

/// Telemetry samples as the daemon publishes them (every `telemetry.rate_hz`).
pub struct TelemetryStream {
    subscriber: iceoryx2::port::subscriber::Subscriber<Iox, Telemetry, ()>,
}

impl TelemetryStream {
    /// The next pending sample, without waiting.
    pub fn try_next(&self) -> Result<Option<Telemetry>, ClientError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => Ok(Some(*s.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(ClientError::Ipc(format!("receiving telemetry: {e:?}"))),
        }
    }

    /// The newest pending sample (older ones skipped), without waiting.
    pub fn latest(&self) -> Result<Option<Telemetry>, ClientError> {
        let mut latest = None;
        while let Some(t) = self.try_next()? {
            latest = Some(t);
        }
        Ok(latest)
    }
}

/// How long the daemon must stay out of Fault after a reset before a recovery (the lab's
/// executor, and `reblend reset`) trust the robot link again — and at least [`RECOVER_HOLD_TICKS`]
/// ticks: paced by the robot, a daemon whose robot is still gone runs its next tick only
/// at `robot.timeout` (1 s in the experiments' sessions), and faults there. 0.3 s also
/// rides out a host that stops this VM for a moment.
pub const RECOVER_HOLD: Duration = Duration::from_millis(300);

/// The ticks the daemon must run out of Fault after a reset (see [`RECOVER_HOLD`]): each
/// is a measurement the robot sent, or the timeout that faults.
pub const RECOVER_HOLD_TICKS: u64 = 20;

/// The longest [`fault_within`] waits for its ticks: a daemon that runs fewer in this time
/// is not holding a link (its RT thread is stuck, or its robot.timeout is absurd).
pub const RECOVER_HOLD_CAP: Duration = Duration::from_secs(30);

/// Watches `daemon` for `hold` and at least [`RECOVER_HOLD_TICKS`] of its ticks (or until
/// `stop` is set): the fault's cause if it enters Fault meanwhile, else `None`. Fails if
/// the ticks do not come within [`RECOVER_HOLD_CAP`].
pub fn fault_within(daemon: &Daemon, hold: Duration, stop: &AtomicBool) -> Result<Option<FaultCause>, ClientError> {
    let t0 = Instant::now();
    let first = daemon.status()?.tick;
    while !stop.load(Ordering::SeqCst) {
        let t = daemon.status()?;
        if ControllerState::from_code(t.state) == Some(ControllerState::Fault) {
            return Ok(Some(t.last_fault));
        }
        let ticks = t.tick.saturating_sub(first);
        if t0.elapsed() >= hold && ticks >= RECOVER_HOLD_TICKS {
            break;
        }
        if t0.elapsed() > RECOVER_HOLD_CAP {
            return Err(ClientError::BadArgument(format!(
                "the daemon ran only {ticks} ticks in {} s: its robot link is not holding",
                RECOVER_HOLD_CAP.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A gap longer than AWAKE_STEP_MAX (the process was not running) counts that much; a
    /// short one counts its wall time.
    #[test]
    fn the_awake_clock_counts_a_long_gap_as_one_step() {
        let mut c = AwakeClock::start();
        std::thread::sleep(AWAKE_STEP_MAX * 3);
        assert_eq!(c.tick(), AWAKE_STEP_MAX);
        std::thread::sleep(Duration::from_millis(5));
        let w = c.tick() - AWAKE_STEP_MAX;
        assert!(w >= Duration::from_millis(5) && w <= AWAKE_STEP_MAX, "{w:?}");
        assert_eq!(c.waited(), AWAKE_STEP_MAX + w);
    }
}
